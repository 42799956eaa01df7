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
    /// Largest roll or pitch \[rad]. Default 35 deg.
    pub max_tilt_rad: f64,
    /// Largest body rate measured [rad/s]. Default 4.0.
    pub max_measured_rate_rad_s: f64,
    /// Height band above the origin \[m]. Default 1.5..30.
    pub min_height_m: f64,
    pub max_height_m: f64,
    /// Largest horizontal distance from the origin \[m]. Default 25.
    pub max_distance_m: f64,
    /// Largest speed [m/s]. Default 6.
    pub max_speed_m_s: f64,
    /// Telemetry older than this is stale [s of vehicle time]. Default 0.3.
    pub max_telemetry_age_s: f64,
    /// Re-engage only after this long inside the tighter envelope \[s]. Default 2.
    pub recover_after_s: f64,
    /// The tighter envelope for re-engaging, as a fraction of each limit. Default 0.6.
    pub hysteresis: f64,
    /// Hand back when the world model's members disagree more than this about the next
    /// step under the controller's command ([`crate::model::query::OneStep`]'s
    /// disagreement, a share of the residual's bound). 0, the default: off. While only
    /// chirps fly it stays off: excitation is *meant* to go where the model does not know.
    pub max_model_disagreement: f64,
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
            max_model_disagreement: 0.0,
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
    /// The world model's members disagreed about the next step past
    /// [`Limits::max_model_disagreement`].
    ModelUncertain {
        disagreement: f64,
    },
    Command {
        refusal: String,
    },
    /// The pilot (or the ground station) took the vehicle: a mode the daemon did not ask
    /// for, or a stick moved past the deadband.
    Pilot {
        what: String,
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
            Self::ModelUncertain { disagreement } => {
                write!(f, "world model uncertain (disagreement {disagreement:.3})")
            }
            Self::Command { refusal } => write!(f, "command refused: {refusal}"),
            Self::Pilot { what } => write!(f, "pilot took over: {what}"),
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

/// An interrupt: when (vehicle time \[s]) and why the vehicle was handed back; counted by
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
    /// The world model's disagreement about this tick's command, when one was asked.
    disagreement: Option<f64>,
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
            disagreement: None,
        }
    }

    pub fn engaged(&self) -> bool {
        self.engaged
    }

    /// New limits (a ground station retuned the envelope); the next check uses them.
    pub fn set_limits(&mut self, limits: Limits) {
        self.limits = limits;
    }

    /// Lets go at `now_s` for `cause` that the supervisor did not see (the pilot took the
    /// vehicle): counted as an interrupt like its own.
    pub fn release(&mut self, now_s: f64, cause: Cause) -> Interrupt {
        let interrupt = Interrupt {
            time_s: now_s,
            cause,
        };
        self.engaged = false;
        self.calm_since_s = None;
        self.interrupts.push(interrupt.clone());
        interrupt
    }

    /// What the world model says of the command the next [`Supervisor::check`] judges
    /// (its members' disagreement), or `None` where none was asked.
    pub fn consider_model(&mut self, disagreement: Option<f64>) {
        self.disagreement = disagreement;
    }

    pub fn interrupts(&self) -> &[Interrupt] {
        &self.interrupts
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

    /// A position hold at `at_ned_m` (a point on the way back to the origin), flown by the
    /// autopilot's position controller; the origin instead where the point is outside the
    /// envelope's distance or height band.
    pub fn hold_at(&self, at_ned_m: nalgebra::Vector3<f64>, yaw_rad: f64) -> Approved {
        let l = &self.limits;
        let height = -at_ned_m.z;
        let inside = at_ned_m.iter().all(|v| v.is_finite())
            && (at_ned_m - self.origin_ned_m).xy().norm() <= l.max_distance_m
            && (l.min_height_m..=l.max_height_m).contains(&height);
        Approved {
            setpoint: super::Approval::Position {
                ned_m: if inside { at_ned_m } else { self.origin_ned_m },
                yaw_rad,
            },
        }
    }

    /// A velocity for the autopilot's velocity controller, its speed capped at the
    /// envelope's (zero if it is not finite).
    pub fn velocity(&self, ned_m_s: nalgebra::Vector3<f64>, yaw_rad: f64) -> Approved {
        let cap = self.limits.max_speed_m_s;
        let ned_m_s = if ned_m_s.iter().all(|v| v.is_finite()) {
            ned_m_s * (cap / ned_m_s.norm().max(cap))
        } else {
            nalgebra::Vector3::zeros()
        };
        Approved {
            setpoint: super::Approval::Velocity { ned_m_s, yaw_rad },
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
        let limit = self.limits.max_model_disagreement;
        let disagreement = self.disagreement.take();
        if self.engaged {
            // NaN counts as past the limit: a model that cannot say is not a model that
            // agrees.
            let cause = cause.or_else(|| {
                disagreement
                    .filter(|d| limit > 0.0 && (d.is_nan() || *d > limit))
                    .map(|disagreement| Cause::ModelUncertain { disagreement })
            });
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
