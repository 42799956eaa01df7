//! What changes about the vehicle during a flight, as scripted: a payload picked up, one
//! motor wearing out, a step loss of efficiency, a battery sagging, the wind turning.
//!
//! Each change is a function of vehicle time alone, so a seeded flight with changes is as
//! repeatable as one without. The autopilot is not told: its controllers keep the
//! configured airframe's mass and inertia, as PX4's and ArduPilot's do, and meet a change
//! through their integrators, as a real vehicle's do.

use nalgebra::{Matrix3, Vector3};

use crate::dynamics::{DynamicsError, RigidBody};

/// A payload picked up at `at_s`: a point mass at `offset_m` from the vehicle's centre of
/// gravity, so mass, inertia and the centre of gravity all change with it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Payload {
    /// Vehicle time it is picked up \[s].
    pub at_s: f64,
    /// Its mass as a share of the vehicle's, above 0 and at most 1 (+30 % is 0.3).
    pub mass_fraction: f64,
    /// Where it hangs, body FRD from the vehicle's centre of gravity \[m]. Default: at it.
    #[serde(default)]
    pub offset_m: [f64; 3],
}

/// One motor wearing out: its thrust per command falls linearly from 1 to
/// `thrust_fraction` over `ramp_s` from `start_s`, and stays there.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorWear {
    pub start_s: f64,
    /// Above zero \[s].
    pub ramp_s: f64,
    /// Which motor, 1..=4 in PX4's quad-X numbering.
    pub motor: usize,
    /// What it keeps at the end, 0..=1.
    pub thrust_fraction: f64,
}

/// Every motor losing efficiency at once (icing, a bent propeller set, a wrong prop size).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencyLoss {
    pub at_s: f64,
    /// Thrust per command each motor keeps, 0..=1.
    pub thrust_fraction: f64,
}

/// A battery sagging: every motor's thrust per command falls by `thrust_loss_per_min` of
/// its nominal each minute from `start_s`, down to `min_thrust_fraction` (a pack's voltage
/// falls through a flight, and a rotor's thrust at a given command with it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatterySag {
    #[serde(default)]
    pub start_s: f64,
    /// Share of the nominal thrust lost per minute, 0..=1.
    pub thrust_loss_per_min: f64,
    /// Where the sag stops, 0..=1. Default 0.7.
    #[serde(default = "sag_floor")]
    pub min_thrust_fraction: f64,
}

fn sag_floor() -> f64 {
    0.7
}

/// The steady wind changing to `steady_ned_m_s` at `at_s`, at once or over `ramp_s`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindChange {
    pub at_s: f64,
    /// The new steady wind, NED [m/s].
    pub steady_ned_m_s: [f64; 3],
    /// From the old wind to the new \[s], at or above zero. Default 0 (a step).
    #[serde(default)]
    pub ramp_s: f64,
}

/// The changes a flight scripts. The default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Changes {
    pub payload: Option<Payload>,
    pub motor_wear: Option<MotorWear>,
    pub efficiency_loss: Option<EfficiencyLoss>,
    pub battery_sag: Option<BatterySag>,
    pub wind_change: Option<WindChange>,
}

/// Why a change was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChangeError {
    #[error("{name} must be a finite number {rule}, got {value}")]
    Parameter {
        name: &'static str,
        rule: &'static str,
        value: f64,
    },
    #[error("motor_wear.motor must be 1..=4, got {0}")]
    Motor(usize),
    #[error("the payload makes the vehicle's mass or inertia impossible: {0}")]
    Body(#[from] DynamicsError),
}

/// `value` is finite and `ok`, or the error naming it.
fn check(name: &'static str, value: f64, ok: bool, rule: &'static str) -> Result<(), ChangeError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ChangeError::Parameter { name, rule, value })
    }
}

fn fraction(name: &'static str, value: f64) -> Result<(), ChangeError> {
    check(name, value, (0.0..=1.0).contains(&value), "within 0..=1")
}

impl Changes {
    /// # Errors
    /// [`ChangeError`] naming the first setting out of range.
    pub fn validate(&self) -> Result<(), ChangeError> {
        if let Some(p) = self.payload {
            check("payload.at_s", p.at_s, true, "")?;
            check(
                "payload.mass_fraction",
                p.mass_fraction,
                p.mass_fraction > 0.0 && p.mass_fraction <= 1.0,
                "above 0 and at most 1",
            )?;
            for v in p.offset_m {
                check("payload.offset_m", v, v.abs() <= 1.0, "within 1 m")?;
            }
        }
        if let Some(w) = self.motor_wear {
            check("motor_wear.start_s", w.start_s, true, "")?;
            check("motor_wear.ramp_s", w.ramp_s, w.ramp_s > 0.0, "above zero")?;
            fraction("motor_wear.thrust_fraction", w.thrust_fraction)?;
            if !(1..=4).contains(&w.motor) {
                return Err(ChangeError::Motor(w.motor));
            }
        }
        if let Some(l) = self.efficiency_loss {
            check("efficiency_loss.at_s", l.at_s, true, "")?;
            fraction("efficiency_loss.thrust_fraction", l.thrust_fraction)?;
        }
        if let Some(s) = self.battery_sag {
            check("battery_sag.start_s", s.start_s, true, "")?;
            fraction("battery_sag.thrust_loss_per_min", s.thrust_loss_per_min)?;
            fraction("battery_sag.min_thrust_fraction", s.min_thrust_fraction)?;
        }
        if let Some(w) = self.wind_change {
            check("wind_change.at_s", w.at_s, true, "")?;
            check(
                "wind_change.ramp_s",
                w.ramp_s,
                w.ramp_s >= 0.0,
                "at or above zero",
            )?;
            for v in w.steady_ned_m_s {
                check("wind_change.steady_ned_m_s", v, true, "")?;
            }
        }
        Ok(())
    }

    /// Each motor's thrust per command at `t_s`, a share of its nominal.
    pub fn motor_efficiency(&self, t_s: f64) -> [f64; 4] {
        let mut all = 1.0;
        if let Some(l) = self.efficiency_loss.filter(|l| t_s >= l.at_s) {
            all *= l.thrust_fraction;
        }
        if let Some(s) = self.battery_sag {
            let minutes = (t_s - s.start_s).max(0.0) / 60.0;
            all *= (1.0 - s.thrust_loss_per_min * minutes).max(s.min_thrust_fraction);
        }
        let mut each = [all; 4];
        if let Some(w) = self.motor_wear {
            let progress = ((t_s - w.start_s) / w.ramp_s).clamp(0.0, 1.0);
            each[w.motor - 1] *= 1.0 - progress * (1.0 - w.thrust_fraction);
        }
        each
    }

    /// The steady wind at `t_s`, NED [m/s], from `configured` before any change.
    pub fn steady_wind_ned_m_s(&self, t_s: f64, configured: [f64; 3]) -> [f64; 3] {
        let Some(w) = self.wind_change else {
            return configured;
        };
        let progress = if w.ramp_s > 0.0 {
            ((t_s - w.at_s) / w.ramp_s).clamp(0.0, 1.0)
        } else if t_s >= w.at_s {
            1.0
        } else {
            0.0
        };
        std::array::from_fn(|i| configured[i] + progress * (w.steady_ned_m_s[i] - configured[i]))
    }

    /// Whether the payload is on board at `t_s`.
    pub fn payload_on(&self, t_s: f64) -> bool {
        self.payload.is_some_and(|p| t_s >= p.at_s)
    }
}

impl Payload {
    /// The vehicle `body` with this payload on board, and how far its centre of gravity
    /// moved, body FRD \[m]: the combined mass, and the inertia about the new centre
    /// (parallel-axis theorem for the point mass and the shifted body).
    ///
    /// # Errors
    /// [`DynamicsError`] where the result is no rigid body (it always is for a valid
    /// payload on a valid body).
    pub fn loaded(&self, body: &RigidBody) -> Result<(RigidBody, Vector3<f64>), ChangeError> {
        let m = body.mass_kg();
        let payload = m * self.mass_fraction;
        let total = m + payload;
        let r = Vector3::from(self.offset_m);
        let shift = r * (payload / total);
        let about = |mass: f64, d: Vector3<f64>| {
            (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * mass
        };
        // Both parts about the new centre: the body sits at -shift from it, the payload
        // at r - shift.
        let inertia = body.inertia_kg_m2() + about(m, -shift) + about(payload, r - shift);
        Ok((RigidBody::new(total, inertia)?, shift))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_changes_file_reads_its_sections_and_refuses_what_cannot_be() {
        let text = "[payload]\nat_s = 30\nmass_fraction = 0.3\n\
                    [motor_wear]\nstart_s = 10\nramp_s = 60\nmotor = 2\nthrust_fraction = 0.7\n\
                    [wind_change]\nat_s = 20\nsteady_ned_m_s = [5, 0, 0]\n";
        let changes: Changes = toml::from_str(text).unwrap();
        changes.validate().unwrap();
        assert_eq!(changes.payload.unwrap().offset_m, [0.0; 3]);
        assert_eq!(changes.motor_wear.unwrap().motor, 2);
        assert!(toml::from_str::<Changes>("[payload]\nat_s = 1\nmass = 0.3\n").is_err());
        let refused = |changes: Changes| changes.validate().unwrap_err().to_string();
        let heavy = Changes {
            payload: Some(Payload {
                mass_fraction: 1.5,
                ..changes.payload.unwrap()
            }),
            ..Changes::default()
        };
        assert!(refused(heavy).contains("payload.mass_fraction"));
        let fifth = Changes {
            motor_wear: Some(MotorWear {
                motor: 5,
                ..changes.motor_wear.unwrap()
            }),
            ..Changes::default()
        };
        assert!(refused(fifth).contains("1..=4"));
        let sag = Changes {
            battery_sag: Some(BatterySag {
                start_s: 0.0,
                thrust_loss_per_min: f64::NAN,
                min_thrust_fraction: 0.7,
            }),
            ..Changes::default()
        };
        assert!(refused(sag).contains("thrust_loss_per_min"));
    }

    #[test]
    fn wear_ramps_sag_falls_to_its_floor_and_a_loss_steps() {
        let changes = Changes {
            motor_wear: Some(MotorWear {
                start_s: 10.0,
                ramp_s: 60.0,
                motor: 3,
                thrust_fraction: 0.7,
            }),
            battery_sag: Some(BatterySag {
                start_s: 0.0,
                thrust_loss_per_min: 0.1,
                min_thrust_fraction: 0.8,
            }),
            efficiency_loss: Some(EfficiencyLoss {
                at_s: 100.0,
                thrust_fraction: 0.5,
            }),
            ..Changes::default()
        };
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert_eq!(changes.motor_efficiency(0.0), [1.0; 4]);
        // Half a minute of sag, half the wear's ramp.
        let mid = changes.motor_efficiency(40.0);
        let sag = 1.0 - 0.1 * 40.0 / 60.0;
        assert!(close(mid[0], sag) && close(mid[1], sag) && close(mid[3], sag));
        assert!(close(mid[2], sag * 0.85), "{mid:?}");
        // The sag stops at its floor; the loss multiplies the rest.
        let late = changes.motor_efficiency(1000.0);
        assert!(
            close(late[0], 0.8 * 0.5) && close(late[2], 0.8 * 0.5 * 0.7),
            "{late:?}"
        );
    }

    #[test]
    fn the_wind_turns_at_once_or_over_its_ramp() {
        let step = Changes {
            wind_change: Some(WindChange {
                at_s: 5.0,
                steady_ned_m_s: [5.0, 0.0, 0.0],
                ramp_s: 0.0,
            }),
            ..Changes::default()
        };
        let before = [0.0, 2.0, 0.0];
        assert_eq!(step.steady_wind_ned_m_s(4.999, before), before);
        assert_eq!(step.steady_wind_ned_m_s(5.0, before), [5.0, 0.0, 0.0]);
        let mut ramp = step;
        ramp.wind_change.as_mut().unwrap().ramp_s = 10.0;
        assert_eq!(ramp.steady_wind_ned_m_s(10.0, before), [2.5, 1.0, 0.0]);
        assert_eq!(Changes::default().steady_wind_ned_m_s(9.0, before), before);
    }

    #[test]
    fn a_payload_below_the_centre_adds_its_mass_and_its_lever_arm() {
        let body =
            RigidBody::new(1.0, Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.02))).unwrap();
        let payload = Payload {
            at_s: 0.0,
            mass_fraction: 0.25,
            offset_m: [0.0, 0.0, 0.1],
        };
        let (loaded, shift) = payload.loaded(&body).unwrap();
        assert!((loaded.mass_kg() - 1.25).abs() < 1e-12);
        assert!((shift.z - 0.02).abs() < 1e-12, "{shift}");
        // Roll and pitch gain m M/(m + M) d^2 = 0.2 * 0.01; yaw, about the line
        // through both, nothing.
        let j = loaded.inertia_kg_m2();
        assert!((j[(0, 0)] - 0.012).abs() < 1e-12 && (j[(1, 1)] - 0.012).abs() < 1e-12);
        assert!((j[(2, 2)] - 0.02).abs() < 1e-12, "{j}");
    }
}
