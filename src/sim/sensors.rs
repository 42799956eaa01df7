//! Seeded sensor noise, and the state estimate the simulated autopilot flies on.

use nalgebra::{UnitQuaternion, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::dynamics::RigidBodyState;

/// Standard deviations of each sensor's noise. The defaults are those of a PX4 Gazebo
/// vehicle with a well-converged EKF: gyro and accelerometer at 1 kHz, position and velocity
/// as the estimator outputs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Gyro noise per sample [rad/s], >= 0. Default 0.005.
    pub gyro_std_rad_s: f64,
    /// Accelerometer noise per sample [m/s^2], >= 0. Default 0.03.
    pub accel_std_m_s2: f64,
    /// Position estimate noise per axis \[m], >= 0. Default 0.01.
    pub position_std_m: f64,
    /// Velocity estimate noise per axis [m/s], >= 0. Default 0.02.
    pub velocity_std_m_s: f64,
    /// Attitude estimate noise per axis \[rad], >= 0. Default 0.002.
    pub attitude_std_rad: f64,
    /// Time constant of the first-order lag the position and velocity estimates follow
    /// the truth with \[s], >= 0. Default 0 (none).
    pub estimate_lag_s: f64,
    /// Growth of the position estimate's bias, a random walk per axis [m per sqrt(s)],
    /// >= 0. Default 0 (none).
    pub position_bias_walk: f64,
    /// Growth of the velocity estimate's bias, a random walk per axis [m/s per sqrt(s)],
    /// >= 0. Default 0 (none).
    pub velocity_bias_walk: f64,
    /// Correlation time of the position, velocity and attitude noise \[s], >= 0: 0 draws
    /// it afresh at every estimate (white, the default); above 0 it is a first-order
    /// Gauss-Markov process of the same deviation, as an EKF's output error is. An
    /// autopilot flying on white attitude and velocity noise at its loop rate turns it
    /// into rate setpoints that jump from one sample to the next (0.22 rad/s in hover
    /// here, where PX4's own SITL log has 0.001), and a log of those setpoints, sampled
    /// at 50 Hz, no longer says what the vehicle flew.
    pub estimate_noise_time_s: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        Self {
            gyro_std_rad_s: 0.005,
            accel_std_m_s2: 0.03,
            position_std_m: 0.01,
            velocity_std_m_s: 0.02,
            attitude_std_rad: 0.002,
            estimate_lag_s: 0.0,
            position_bias_walk: 0.0,
            velocity_bias_walk: 0.0,
            estimate_noise_time_s: 0.0,
        }
    }
}

impl SensorNoise {
    /// No noise at all, for tests that compare against exact physics.
    pub const NONE: Self = Self {
        gyro_std_rad_s: 0.0,
        accel_std_m_s2: 0.0,
        position_std_m: 0.0,
        velocity_std_m_s: 0.0,
        attitude_std_rad: 0.0,
        estimate_lag_s: 0.0,
        position_bias_walk: 0.0,
        velocity_bias_walk: 0.0,
        estimate_noise_time_s: 0.0,
    };

    /// What a real flight log shows of a vehicle (`sim --sensors real-log`): an EKF's
    /// output behind the truth by 0.1 s with biases that wander (GPS-like: about 0.2 m
    /// over a minute in position), rates read through a frame that vibrates (0.05 rad/s),
    /// and five times the accelerometer and attitude noise of a well-converged Gazebo
    /// EKF, correlated over half a second as a filter's output error is.
    pub const REAL_LOG: Self = Self {
        gyro_std_rad_s: 0.05,
        accel_std_m_s2: 0.3,
        position_std_m: 0.05,
        velocity_std_m_s: 0.05,
        attitude_std_rad: 0.005,
        estimate_lag_s: 0.1,
        position_bias_walk: 0.03,
        velocity_bias_walk: 0.005,
        estimate_noise_time_s: 0.5,
    };

    /// # Errors
    /// [`SensorError`] naming the first deviation that is negative or not finite.
    pub fn validate(&self) -> Result<(), SensorError> {
        let all = [
            ("gyro_std_rad_s", self.gyro_std_rad_s),
            ("accel_std_m_s2", self.accel_std_m_s2),
            ("position_std_m", self.position_std_m),
            ("velocity_std_m_s", self.velocity_std_m_s),
            ("attitude_std_rad", self.attitude_std_rad),
            ("estimate_lag_s", self.estimate_lag_s),
            ("position_bias_walk", self.position_bias_walk),
            ("velocity_bias_walk", self.velocity_bias_walk),
            ("estimate_noise_time_s", self.estimate_noise_time_s),
        ];
        match all.into_iter().find(|(_, v)| !(v.is_finite() && *v >= 0.0)) {
            Some((name, value)) => Err(SensorError { name, value }),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("sensor noise: {name} must be a finite number at or above zero, got {value}")]
pub struct SensorError {
    pub name: &'static str,
    pub value: f64,
}

/// One IMU sample in body FRD.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuSample {
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force (what an accelerometer reads: -g at rest, level) [m/s^2].
    pub accel_m_s2: Vector3<f64>,
}

/// The estimator's output: what the autopilot believes the state is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub position_ned_m: Vector3<f64>,
    pub velocity_ned_m_s: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    pub rates_body_rad_s: Vector3<f64>,
}

impl Estimate {
    /// The estimate as a rigid-body state (velocity in body axes).
    pub fn rigid_body(&self) -> RigidBodyState {
        RigidBodyState {
            position_ned_m: self.position_ned_m,
            velocity_body_m_s: self
                .attitude
                .inverse_transform_vector(&self.velocity_ned_m_s),
            attitude: *self.attitude.quaternion(),
            rates_body_rad_s: self.rates_body_rad_s,
        }
    }

    /// The truth, without noise.
    pub fn exact(x: &RigidBodyState) -> Self {
        Self {
            position_ned_m: x.position_ned_m,
            velocity_ned_m_s: x.velocity_ned_m_s(),
            attitude: x.attitude_unit(),
            rates_body_rad_s: x.rates_body_rad_s,
        }
    }
}

fn gaussian(rng: &mut ChaCha8Rng, std: f64) -> Vector3<f64> {
    if std == 0.0 {
        return Vector3::zeros();
    }
    Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal) * std)
}

impl SensorNoise {
    /// An IMU reading of the true rates and specific force.
    pub fn imu(
        &self,
        rates_rad_s: &Vector3<f64>,
        specific_force_m_s2: &Vector3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> ImuSample {
        ImuSample {
            gyro_rad_s: rates_rad_s + gaussian(rng, self.gyro_std_rad_s),
            accel_m_s2: specific_force_m_s2 + gaussian(rng, self.accel_std_m_s2),
        }
    }

    /// A noisy estimate of the navigation state (position, velocity, attitude) at vehicle
    /// time `time_s`, carried on from `state` (the lag and the biases); the rates come from
    /// the gyro sample.
    pub fn estimate(
        &self,
        x: &RigidBodyState,
        imu: &ImuSample,
        time_s: f64,
        state: &mut EstimatorState,
        rng: &mut ChaCha8Rng,
    ) -> Estimate {
        let exact = Estimate::exact(x);
        let dt = state.time_s.map_or(0.0, |t| (time_s - t).max(0.0));
        state.time_s = Some(time_s);
        let (position, velocity) = match state.lagged {
            Some((p, v)) if self.estimate_lag_s > 0.0 => {
                let follow = 1.0 - (-dt / self.estimate_lag_s).exp();
                (
                    p + (exact.position_ned_m - p) * follow,
                    v + (exact.velocity_ned_m_s - v) * follow,
                )
            }
            _ => (exact.position_ned_m, exact.velocity_ned_m_s),
        };
        state.lagged = Some((position, velocity));
        if dt > 0.0 {
            state.position_bias_m += gaussian(rng, self.position_bias_walk * dt.sqrt());
            state.velocity_bias_m_s += gaussian(rng, self.velocity_bias_walk * dt.sqrt());
        }
        let tilt = self.noise(&mut state.attitude_noise, self.attitude_std_rad, dt, rng);
        let position_noise = self.noise(&mut state.position_noise, self.position_std_m, dt, rng);
        let velocity_noise = self.noise(&mut state.velocity_noise, self.velocity_std_m_s, dt, rng);
        Estimate {
            position_ned_m: position + state.position_bias_m + position_noise,
            velocity_ned_m_s: velocity + state.velocity_bias_m_s + velocity_noise,
            attitude: exact.attitude * UnitQuaternion::from_scaled_axis(tilt),
            rates_body_rad_s: imu.gyro_rad_s,
        }
    }

    /// The next value of one noise term of deviation `std`, `dt` after the last: white,
    /// or carried on from `last` as a Gauss-Markov process ([`Self::estimate_noise_time_s`]).
    fn noise(
        &self,
        last: &mut Option<Vector3<f64>>,
        std: f64,
        dt: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vector3<f64> {
        let next = match *last {
            Some(n) if self.estimate_noise_time_s > 0.0 => {
                let keep = (-dt / self.estimate_noise_time_s).exp();
                n * keep + gaussian(rng, std * (1.0 - keep * keep).sqrt())
            }
            _ => gaussian(rng, std),
        };
        *last = Some(next);
        next
    }
}

/// What an estimator carries from one estimate to the next: the lagged position and
/// velocity, the biases as they have wandered, and the last noise drawn.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EstimatorState {
    time_s: Option<f64>,
    lagged: Option<(Vector3<f64>, Vector3<f64>)>,
    position_bias_m: Vector3<f64>,
    velocity_bias_m_s: Vector3<f64>,
    position_noise: Option<Vector3<f64>>,
    velocity_noise: Option<Vector3<f64>>,
    attitude_noise: Option<Vector3<f64>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn same_seed_gives_the_same_readings() {
        let read = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            SensorNoise::default().imu(&Vector3::zeros(), &Vector3::zeros(), &mut rng)
        };
        assert_eq!(read(1), read(1));
        assert_ne!(read(1), read(2));
    }

    /// How far behind the truth the estimate of a vehicle flying north at 1 m/s is, at
    /// every tenth of a second for `seconds`.
    fn behind(noise: SensorNoise, seconds: usize) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut state = EstimatorState::default();
        (0..=seconds * 10)
            .map(|k| {
                let t = 0.1 * k as f64;
                let x = RigidBodyState {
                    position_ned_m: Vector3::new(t, 0.0, 0.0),
                    velocity_body_m_s: Vector3::new(1.0, 0.0, 0.0),
                    ..RigidBodyState::default()
                };
                let estimate = noise.estimate(&x, &ImuSample::default(), t, &mut state, &mut rng);
                t - estimate.position_ned_m.x
            })
            .collect()
    }

    #[test]
    fn a_real_log_s_estimate_lags_the_truth_and_wanders_off_it() {
        let lag_only = SensorNoise {
            estimate_lag_s: SensorNoise::REAL_LOG.estimate_lag_s,
            ..SensorNoise::NONE
        };
        let lagging = behind(lag_only, 10);
        assert_eq!(lagging[0], 0.0, "starts on the truth");
        // A first-order lag of 0.1 s updated every 0.1 s trails a 1 m/s ramp by
        // 0.1 (1 - f) / f with f = 1 - e^-1: 0.058 m.
        let f = 1.0 - (-1.0f64).exp();
        let expected = 0.1 * (1.0 - f) / f;
        assert!((lagging[100] - expected).abs() < 1e-6, "{}", lagging[100]);
        // The bias wanders as a random walk: its squared change over a second is the
        // walk's squared rate, on average.
        let walk_only = SensorNoise {
            position_bias_walk: SensorNoise::REAL_LOG.position_bias_walk,
            ..SensorNoise::NONE
        };
        let wandering = behind(walk_only, 2000);
        let steps: Vec<f64> = wandering
            .iter()
            .step_by(10)
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| w[1] - w[0])
            .collect();
        let mean_square = steps.iter().map(|d| d * d).sum::<f64>() / steps.len() as f64;
        let rate = SensorNoise::REAL_LOG.position_bias_walk.powi(2);
        assert!(
            (0.8 * rate..1.2 * rate).contains(&mean_square),
            "{mean_square} against {rate}"
        );
        // Without either it is the truth.
        assert!(behind(SensorNoise::NONE, 3).iter().all(|b| *b == 0.0));
    }

    /// The position noise of an estimate taken every 10 ms for 2000 s, with `time_s` as
    /// its correlation time: its deviation and its correlation from one estimate to the next.
    fn position_noise(time_s: f64) -> (f64, f64) {
        let noise = SensorNoise {
            position_std_m: 0.05,
            estimate_noise_time_s: time_s,
            ..SensorNoise::NONE
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut state = EstimatorState::default();
        let x = RigidBodyState::default();
        let read: Vec<f64> = (0..200_000)
            .map(|k| {
                let t = 0.01 * f64::from(k);
                let e = noise.estimate(&x, &ImuSample::default(), t, &mut state, &mut rng);
                e.position_ned_m.x
            })
            .collect();
        let n = read.len() as f64;
        let variance = read.iter().map(|v| v * v).sum::<f64>() / n;
        let lagged = read.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (n - 1.0);
        (variance.sqrt(), lagged / variance)
    }

    #[test]
    fn an_ekf_s_noise_keeps_its_deviation_and_changes_slowly() {
        let (std, correlation) = position_noise(0.0);
        assert!((0.049..0.051).contains(&std), "{std}");
        assert!(correlation.abs() < 0.01, "white: {correlation}");
        // Gauss-Markov over 0.5 s: e^(-0.01 / 0.5) = 0.980 from one estimate to the next.
        let (std, correlation) = position_noise(0.5);
        assert!((0.045..0.055).contains(&std), "{std}");
        assert!((0.975..0.985).contains(&correlation), "{correlation}");
    }

    #[test]
    fn refuses_negative_noise() {
        let noise = SensorNoise {
            gyro_std_rad_s: -1.0,
            ..Default::default()
        };
        assert_eq!(noise.validate().unwrap_err().name, "gyro_std_rad_s");
    }
}
