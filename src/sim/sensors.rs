//! Seeded sensor noise, and the state estimate the simulated autopilot flies on.

use nalgebra::{UnitQuaternion, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::dynamics::RigidBodyState;

/// White-noise standard deviations of each sensor. The defaults are those of a PX4 Gazebo
/// vehicle with a well-converged EKF: gyro and accelerometer at 1 kHz, position and velocity
/// as the estimator outputs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Gyro noise per sample [rad/s], >= 0. Default 0.005.
    pub gyro_std_rad_s: f64,
    /// Accelerometer noise per sample [m/s^2], >= 0. Default 0.03.
    pub accel_std_m_s2: f64,
    /// Position estimate noise per axis [m], >= 0. Default 0.01.
    pub position_std_m: f64,
    /// Velocity estimate noise per axis [m/s], >= 0. Default 0.02.
    pub velocity_std_m_s: f64,
    /// Attitude estimate noise per axis [rad], >= 0. Default 0.002.
    pub attitude_std_rad: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        Self {
            gyro_std_rad_s: 0.005,
            accel_std_m_s2: 0.03,
            position_std_m: 0.01,
            velocity_std_m_s: 0.02,
            attitude_std_rad: 0.002,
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

    /// A noisy estimate of the navigation state (position, velocity, attitude); the rates
    /// come from the gyro sample.
    pub fn estimate(&self, x: &RigidBodyState, imu: &ImuSample, rng: &mut ChaCha8Rng) -> Estimate {
        let exact = Estimate::exact(x);
        let tilt = UnitQuaternion::from_scaled_axis(gaussian(rng, self.attitude_std_rad));
        Estimate {
            position_ned_m: exact.position_ned_m + gaussian(rng, self.position_std_m),
            velocity_ned_m_s: exact.velocity_ned_m_s + gaussian(rng, self.velocity_std_m_s),
            attitude: exact.attitude * tilt,
            rates_body_rad_s: imu.gyro_rad_s,
        }
    }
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

    #[test]
    fn refuses_negative_noise() {
        let noise = SensorNoise {
            gyro_std_rad_s: -1.0,
            ..Default::default()
        };
        assert_eq!(noise.validate().unwrap_err().name, "gyro_std_rad_s");
    }
}
