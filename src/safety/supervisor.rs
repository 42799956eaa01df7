//! The supervisor's state machine: every tick it sees the latest state, the link's health
//! and the controller's command, and either approves the command or hands the vehicle
//! back to the autopilot, counting the interrupt and its cause. It re-engages only after
//! the vehicle has been well inside the envelope (a tighter one: hysteresis) for a while.
//!
//! Pure: times come in as vehicle-clock seconds, nothing is sent from here.

use nalgebra::UnitQuaternion;

use super::{Approved, Envelope, RateCommand, Refusal};
use crate::telemetry::Sample;

/// The flight envelope, relative to where excitation started (the origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub envelope: Envelope,
    /// Largest roll or pitch [rad]. Default 35 deg.
    pub max_tilt_rad: f64,
    /// Largest body rate measured [rad/s]. Default 4.0.
    pub max_measured_rate_rad_s: f64,
    /// Height band above the origin [m]. Default 1.5..30.
    pub min_height_m: f64,
    pub max_height_m: f64,
    /// Largest horizontal distance from the origin [m]. Default 25.
    pub max_distance_m: f64,
    /// Largest speed [m/s]. Default 6.
    pub max_speed_m_s: f64,
    /// Telemetry older than this is stale [s of vehicle time]. Default 0.3.
    pub max_telemetry_age_s: f64,
    /// Re-engage only after this long inside the tighter envelope [s]. Default 2.
    pub recover_after_s: f64,
    /// The tighter envelope for re-engaging, as a fraction of each limit. Default 0.6.
    pub hysteresis: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            envelope: Envelope::default(),
            max_tilt_rad: 35f64.to_radians(),
            max_measured_rate_rad_s: 4.0,
            min_height_m: 1.5,
            max_height_m: 30.0,
            max_distance_m: 25.0,
            max_speed_m_s: 6.0,
            max_telemetry_age_s: 0.3,
            recover_after_s: 2.0,
            hysteresis: 0.6,
        }
    }
}

/// Why the supervisor let go. Stored in the replay as JSON (`{"cause": "tilt",
/// "degrees": 36.2}`), as `--json` prints it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum Cause {
    Tilt {
        degrees: f64,
    },
    Rate {
        rad_s: f64,
    },
    Height {
        metres: f64,
    },
    Distance {
        metres: f64,
    },
    Speed {
        m_s: f64,
    },
    StaleTelemetry {
        age_s: f64,
    },
    LinkLost,
    Command {
        refusal: String,
    },
    /// An interrupt a first release recorded with its cause as text only.
    Described {
        text: String,
    },
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Tilt { degrees } => write!(f, "tilt {degrees:.0} deg"),
            Self::Rate { rad_s } => write!(f, "body rate {rad_s:.2} rad/s"),
            Self::Height { metres } => write!(f, "height {metres:.1} m"),
            Self::Distance { metres } => write!(f, "{metres:.1} m from the origin"),
            Self::Speed { m_s } => write!(f, "speed {m_s:.1} m/s"),
            Self::StaleTelemetry { age_s } => write!(f, "telemetry {age_s:.2} s old"),
            Self::LinkLost => write!(f, "autopilot heartbeat lost"),
            Self::Command { refusal } => write!(f, "command refused: {refusal}"),
            Self::Described { text } => f.write_str(text),
        }
    }
}

/// What to do this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Send this.
    Fly(Approved),
    /// Give the vehicle back to the autopilot now (this tick's interrupt).
    HandBack(Cause),
    /// The autopilot has it; wait for the vehicle to settle.
    Wait,
}

/// An interrupt: when (vehicle time [s]) and why the vehicle was handed back; counted by
/// the supervisor, stored in the replay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Interrupt {
    pub time_s: f64,
    #[serde(flatten)]
    pub cause: Cause,
}

#[derive(Debug, Clone)]
pub struct Supervisor {
    limits: Limits,
    origin_ned_m: nalgebra::Vector3<f64>,
    engaged: bool,
    calm_since_s: Option<f64>,
    interrupts: Vec<Interrupt>,
}

impl Supervisor {
    /// Supervises flight around `origin_ned_m`, starting engaged.
    pub fn new(limits: Limits, origin_ned_m: nalgebra::Vector3<f64>) -> Self {
        Self {
            limits,
            origin_ned_m,
            engaged: true,
            calm_since_s: None,
            interrupts: Vec::new(),
        }
    }

    pub fn engaged(&self) -> bool {
        self.engaged
    }

    /// New limits (a ground station retuned the envelope); the next check uses them.
    pub fn set_limits(&mut self, limits: Limits) {
        self.limits = limits;
    }

    pub fn interrupts(&self) -> &[Interrupt] {
        &self.interrupts
    }

    pub fn origin_ned_m(&self) -> nalgebra::Vector3<f64> {
        self.origin_ned_m
    }

    /// A position hold at the origin, flown by the autopilot's position controller: inside
    /// the envelope by construction.
    pub fn hold_origin(&self, yaw_rad: f64) -> Approved {
        Approved {
            setpoint: super::Approval::Position {
                ned_m: self.origin_ned_m,
                yaw_rad,
            },
        }
    }

    /// The first limit `sample` breaks, with limits scaled by `scale` (1 = the envelope,
    /// below 1 = the tighter re-engage envelope).
    fn violation(&self, sample: &Sample, scale: f64) -> Option<Cause> {
        let l = &self.limits;
        let s = &sample.state;
        let tilt = s.euler_rad.x.abs().max(s.euler_rad.y.abs());
        if tilt > l.max_tilt_rad * scale {
            return Some(Cause::Tilt {
                degrees: tilt.to_degrees(),
            });
        }
        let rate = s.rates_body_rad_s.abs().max();
        if rate > l.max_measured_rate_rad_s * scale {
            return Some(Cause::Rate { rad_s: rate });
        }
        let offset = s.position_ned_m - self.origin_ned_m;
        let height = -s.position_ned_m.z;
        // The height band shrinks by a fixed margin (2.5 m at scale 0), not in proportion:
        // a proportional shrink of a 1.5..30 m band would exclude every sensible hover.
        let band = 2.5 * (1.0 - scale);
        if height < l.min_height_m + band || height > l.max_height_m - band {
            return Some(Cause::Height { metres: height });
        }
        let distance = offset.xy().norm();
        if distance > l.max_distance_m * scale {
            return Some(Cause::Distance { metres: distance });
        }
        let attitude =
            UnitQuaternion::from_euler_angles(s.euler_rad.x, s.euler_rad.y, s.euler_rad.z);
        let speed = (attitude * s.velocity_body_m_s).norm();
        if speed > l.max_speed_m_s * scale {
            return Some(Cause::Speed { m_s: speed });
        }
        None
    }

    /// One tick at vehicle time `now_s` with the newest `sample` (if any), whether the
    /// autopilot's heartbeat is alive, and what the controller wants.
    pub fn check(
        &mut self,
        now_s: f64,
        sample: Option<&Sample>,
        link_alive: bool,
        command: RateCommand,
    ) -> Verdict {
        let cause = if !link_alive {
            Some(Cause::LinkLost)
        } else {
            match sample {
                None => Some(Cause::StaleTelemetry {
                    age_s: f64::INFINITY,
                }),
                Some(s) if now_s - s.time_s > self.limits.max_telemetry_age_s => {
                    Some(Cause::StaleTelemetry {
                        age_s: now_s - s.time_s,
                    })
                }
                Some(s) => self.violation(
                    s,
                    if self.engaged {
                        1.0
                    } else {
                        self.limits.hysteresis
                    },
                ),
            }
        };
        if self.engaged {
            let verdict = match cause {
                Some(cause) => Err(cause),
                None => {
                    self.limits
                        .envelope
                        .approve(command)
                        .map_err(|r: Refusal| Cause::Command {
                            refusal: r.to_string(),
                        })
                }
            };
            return match verdict {
                Ok(approved) => Verdict::Fly(approved),
                Err(cause) => {
                    self.engaged = false;
                    self.calm_since_s = None;
                    self.interrupts.push(Interrupt {
                        time_s: now_s,
                        cause: cause.clone(),
                    });
                    Verdict::HandBack(cause)
                }
            };
        }
        // Handed back: re-engage once calm (inside the tighter envelope) for long enough.
        if cause.is_some() {
            self.calm_since_s = None;
            return Verdict::Wait;
        }
        let since = *self.calm_since_s.get_or_insert(now_s);
        if now_s - since >= self.limits.recover_after_s {
            self.engaged = true;
            self.calm_since_s = None;
            if let Ok(approved) = self.limits.envelope.approve(command) {
                return Verdict::Fly(approved);
            }
        }
        Verdict::Wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::EulerState;
    use crate::telemetry::Action;
    use nalgebra::Vector3;

    fn sample(time_s: f64, roll: f64) -> Sample {
        Sample {
            time_s,
            state: EulerState {
                position_ned_m: Vector3::new(0.0, 0.0, -5.0),
                velocity_body_m_s: Vector3::zeros(),
                euler_rad: Vector3::new(roll, 0.0, 0.0),
                rates_body_rad_s: Vector3::zeros(),
            },
            action: Action {
                rates_rad_s: Vector3::zeros(),
                thrust: 0.5,
            },
        }
    }

    fn hover() -> RateCommand {
        RateCommand {
            rates_rad_s: Vector3::zeros(),
            thrust: 0.5,
        }
    }

    fn supervisor() -> Supervisor {
        Supervisor::new(Limits::default(), Vector3::new(0.0, 0.0, -5.0))
    }

    #[test]
    fn falls_back_when_roll_exceeds_the_limit_and_counts_it_once() {
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.1)), true, hover()),
            Verdict::Fly(_)
        ));
        assert!(matches!(
            s.check(0.05, Some(&sample(0.05, 0.8)), true, hover()),
            Verdict::HandBack(Cause::Tilt { .. })
        ));
        assert_eq!(
            s.check(0.1, Some(&sample(0.1, 0.9)), true, hover()),
            Verdict::Wait
        );
        assert_eq!(s.interrupts().len(), 1);
    }

    #[test]
    fn re_engages_only_after_being_calm_inside_the_tighter_envelope() {
        let mut s = supervisor();
        s.check(0.0, Some(&sample(0.0, 0.8)), true, hover());
        // 30 deg: inside the 35 deg limit but outside the 0.6 x 35 = 21 deg re-engage band.
        for i in 0..100 {
            let t = 0.05 * f64::from(i);
            assert_eq!(
                s.check(t, Some(&sample(t, 30f64.to_radians())), true, hover()),
                Verdict::Wait,
                "no chatter at {t}"
            );
        }
        let mut t = 5.0;
        while !matches!(
            s.check(t, Some(&sample(t, 0.05)), true, hover()),
            Verdict::Fly(_)
        ) {
            t += 0.05;
            assert!(t < 10.0, "never re-engaged");
        }
        assert!(
            (t - 5.0 - Limits::default().recover_after_s).abs() < 0.06,
            "re-engaged after {} s calm",
            t - 5.0
        );
    }

    #[test]
    fn stale_telemetry_a_lost_link_and_nan_commands_all_hand_back() {
        let mut s = supervisor();
        assert!(matches!(
            s.check(1.0, Some(&sample(0.5, 0.0)), true, hover()),
            Verdict::HandBack(Cause::StaleTelemetry { .. })
        ));
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.0)), false, hover()),
            Verdict::HandBack(Cause::LinkLost)
        ));
        let mut s = supervisor();
        let nan = RateCommand {
            thrust: f64::NAN,
            ..hover()
        };
        assert!(matches!(
            s.check(0.0, Some(&sample(0.0, 0.0)), true, nan),
            Verdict::HandBack(Cause::Command { .. })
        ));
        let mut s = supervisor();
        assert!(matches!(
            s.check(0.0, None, true, hover()),
            Verdict::HandBack(Cause::StaleTelemetry { .. })
        ));
    }

    #[test]
    fn leaving_the_geofence_or_flying_too_fast_hands_back() {
        let mut s = supervisor();
        let mut far = sample(0.0, 0.0);
        far.state.position_ned_m.x = 30.0;
        assert!(matches!(
            s.check(0.0, Some(&far), true, hover()),
            Verdict::HandBack(Cause::Distance { .. })
        ));
        let mut s = supervisor();
        let mut low = sample(0.0, 0.0);
        low.state.position_ned_m.z = -0.5;
        assert!(matches!(
            s.check(0.0, Some(&low), true, hover()),
            Verdict::HandBack(Cause::Height { .. })
        ));
        let mut s = supervisor();
        let mut fast = sample(0.0, 0.0);
        fast.state.velocity_body_m_s.x = 8.0;
        assert!(matches!(
            s.check(0.0, Some(&fast), true, hover()),
            Verdict::HandBack(Cause::Speed { .. })
        ));
    }
}
