//! The air the vehicle flies through: steady wind, seeded turbulence, a scripted gust, and
//! the drag they cause.

use nalgebra::Vector3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::airframe::Vehicle;

/// A discrete gust with the 1-cosine onset and decay of MIL-F-8785C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gust {
    /// Vehicle time at which the gust starts \[s].
    pub start_s: f64,
    /// Time from calm to full gust (and back) \[s], > 0.
    pub ramp_s: f64,
    /// Time at full strength \[s], >= 0.
    pub hold_s: f64,
    /// Peak gust velocity added to the wind, NED [m/s].
    pub peak_ned_m_s: [f64; 3],
}

impl Gust {
    /// Gust velocity at vehicle time `t_s`, NED [m/s].
    pub fn velocity_ned_m_s(&self, t_s: f64) -> Vector3<f64> {
        let t = t_s - self.start_s;
        let end = 2.0 * self.ramp_s + self.hold_s;
        let shape = if t <= 0.0 || t >= end {
            0.0
        } else if t < self.ramp_s {
            0.5 * (1.0 - (std::f64::consts::PI * t / self.ramp_s).cos())
        } else if t <= self.ramp_s + self.hold_s {
            1.0
        } else {
            0.5 * (1.0
                + (std::f64::consts::PI * (t - self.ramp_s - self.hold_s) / self.ramp_s).cos())
        };
        Vector3::from(self.peak_ned_m_s) * shape
    }
}

/// Wind settings. The default is still air.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindConfig {
    /// Steady wind, the velocity of the air over the ground, NED [m/s].
    pub steady_ned_m_s: [f64; 3],
    /// Standard deviation of the turbulence per axis [m/s], >= 0. Default 0.
    pub turbulence_std_m_s: f64,
    /// Correlation time of the turbulence (first-order Gauss-Markov) \[s], > 0 when
    /// turbulence is on. Default 0 (no turbulence).
    pub turbulence_time_constant_s: f64,
    /// One scripted gust, for disturbance-rejection tests and fault injection.
    pub gust: Option<Gust>,
}

/// Why wind settings were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WindError {
    #[error("wind: {name} must be a finite number {rule}, got {value}")]
    Parameter {
        name: &'static str,
        rule: &'static str,
        value: f64,
    },
}

impl WindConfig {
    /// # Errors
    /// [`WindError`] naming the first setting that is not finite or out of range.
    pub fn validate(&self) -> Result<(), WindError> {
        let check = |name, value: f64, ok: bool, rule| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(WindError::Parameter { name, rule, value })
            }
        };
        for (i, v) in self.steady_ned_m_s.iter().enumerate() {
            check(
                [
                    "steady_ned_m_s[0]",
                    "steady_ned_m_s[1]",
                    "steady_ned_m_s[2]",
                ][i],
                *v,
                true,
                "",
            )?;
        }
        check(
            "turbulence_std_m_s",
            self.turbulence_std_m_s,
            self.turbulence_std_m_s >= 0.0,
            "at or above zero",
        )?;
        if self.turbulence_std_m_s > 0.0 {
            let tau = self.turbulence_time_constant_s;
            check(
                "turbulence_time_constant_s",
                tau,
                tau > 0.0,
                "above zero when turbulence is on",
            )?;
        }
        if let Some(gust) = &self.gust {
            check("gust.start_s", gust.start_s, true, "")?;
            check("gust.ramp_s", gust.ramp_s, gust.ramp_s > 0.0, "above zero")?;
            check(
                "gust.hold_s",
                gust.hold_s,
                gust.hold_s >= 0.0,
                "at or above zero",
            )?;
            for v in gust.peak_ned_m_s {
                check("gust.peak_ned_m_s", v, true, "")?;
            }
        }
        Ok(())
    }
}

/// The wind field's state: the turbulence carries memory from step to step.
#[derive(Debug, Clone)]
pub struct Wind {
    config: WindConfig,
    turbulence_ned_m_s: Vector3<f64>,
    /// Per-step decay `exp(-dt/tau)` and drive `std * sqrt(1 - decay^2)`.
    decay: f64,
    drive_m_s: f64,
}

impl Wind {
    pub fn new(config: WindConfig, dt_s: f64) -> Self {
        let (decay, drive_m_s) = if config.turbulence_std_m_s > 0.0 {
            let decay = (-dt_s / config.turbulence_time_constant_s).exp();
            (
                decay,
                config.turbulence_std_m_s * (1.0 - decay * decay).sqrt(),
            )
        } else {
            (0.0, 0.0)
        };
        Self {
            config,
            turbulence_ned_m_s: Vector3::zeros(),
            decay,
            drive_m_s,
        }
    }

    /// Sets the steady wind, NED [m/s] (a scripted change of it).
    pub fn set_steady(&mut self, steady_ned_m_s: [f64; 3]) {
        self.config.steady_ned_m_s = steady_ned_m_s;
    }

    /// Advances the turbulence one step and returns the wind at vehicle time `t_s`, NED [m/s].
    pub fn step(&mut self, t_s: f64, rng: &mut ChaCha8Rng) -> Vector3<f64> {
        if self.drive_m_s > 0.0 {
            let noise = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
            self.turbulence_ned_m_s = self.turbulence_ned_m_s * self.decay + noise * self.drive_m_s;
        }
        let gust = self
            .config
            .gust
            .map_or_else(Vector3::zeros, |g| g.velocity_ned_m_s(t_s));
        Vector3::from(self.config.steady_ned_m_s) + self.turbulence_ned_m_s + gust
    }
}

/// Aerodynamic drag in body FRD \[N] for the air-relative velocity `airspeed_body_m_s`
/// (vehicle velocity minus wind, in body axes) at the given rotor speeds.
///
/// Two terms: rotor drag, linear in airspeed and in the sum of rotor speeds, acting in the
/// rotor plane (blade flapping and induced drag, the dominant term for small multirotors);
/// and quadratic parasitic drag of the frame per body axis.
pub fn drag_body_n(
    vehicle: &Vehicle,
    airspeed_body_m_s: &Vector3<f64>,
    rotor_speeds_rad_s: &[f64; 4],
) -> Vector3<f64> {
    let a = &vehicle.airframe;
    let speed_sum: f64 = rotor_speeds_rad_s.iter().sum();
    let rotor = -a.rotor_drag_coefficient
        * speed_sum
        * Vector3::new(airspeed_body_m_s.x, airspeed_body_m_s.y, 0.0);
    let magnitude = airspeed_body_m_s.norm();
    let parasitic = -0.5
        * a.air_density_kg_m3
        * magnitude
        * Vector3::from(a.drag_area_m2).component_mul(airspeed_body_m_s);
    rotor + parasitic
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gust_rises_holds_and_dies_away() {
        let gust = Gust {
            start_s: 1.0,
            ramp_s: 0.5,
            hold_s: 2.0,
            peak_ned_m_s: [3.0, 0.0, 0.0],
        };
        assert_eq!(gust.velocity_ned_m_s(0.5).x, 0.0);
        assert!((gust.velocity_ned_m_s(1.25).x - 1.5).abs() < 1e-12);
        assert_eq!(gust.velocity_ned_m_s(2.0).x, 3.0);
        assert!((gust.velocity_ned_m_s(3.75).x - 1.5).abs() < 1e-12);
        assert_eq!(gust.velocity_ned_m_s(4.5).x, 0.0);
    }

    #[test]
    fn turbulence_has_the_configured_spread_and_is_seeded() {
        let config = WindConfig {
            turbulence_std_m_s: 1.5,
            turbulence_time_constant_s: 0.05,
            ..Default::default()
        };
        let sample = |seed| {
            let mut wind = Wind::new(config, 1e-3);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..200_000)
                .map(|i| wind.step(i as f64 * 1e-3, &mut rng).x)
                .collect::<Vec<_>>()
        };
        let a = sample(7);
        assert_eq!(a, sample(7));
        let std = (a.iter().map(|v| v * v).sum::<f64>() / a.len() as f64).sqrt();
        assert!((std - 1.5).abs() < 0.15, "{std}");
    }

    #[test]
    fn drag_opposes_airspeed_and_grows_with_it() {
        let vehicle = super::super::airframe::Airframe::default()
            .validate()
            .unwrap();
        let rotors = [780.0; 4];
        let slow = drag_body_n(&vehicle, &Vector3::new(2.0, 0.0, 0.0), &rotors);
        let fast = drag_body_n(&vehicle, &Vector3::new(5.0, 0.0, 0.0), &rotors);
        assert!(slow.x < 0.0 && fast.x < 2.5 * slow.x);
    }

    #[test]
    fn refuses_nan_wind() {
        let config = WindConfig {
            steady_ned_m_s: [f64::NAN, 0.0, 0.0],
            ..Default::default()
        };
        assert!(config.validate().is_err());
    }
}
