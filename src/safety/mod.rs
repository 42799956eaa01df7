//! The safety supervisor is the only path to the link for setpoints. A setpoint that is
//! not finite or leaves the envelope cannot be constructed past it: the link sends
//! SET_ATTITUDE_TARGET and SET_POSITION_TARGET_* only from [`Approved`] values, and only
//! this module makes them, through [`Supervisor::check`].
//!
//! Outside this module an approval can be neither written out nor taken from the envelope
//! directly; both of these fail to compile:
//!
//! ```compile_fail
//! use falcon_companion::safety::{Approved, RateCommand, Envelope};
//! let hover = RateCommand { rates_rad_s: nalgebra::Vector3::zeros(), thrust: 0.5 };
//! let approved: Approved = Envelope::default().approve(hover).unwrap();
//! ```
//!
//! ```compile_fail
//! use falcon_companion::safety::Approved;
//! let approved = Approved { setpoint: unreachable!() };
//! ```
//!
//! The one way in is the supervisor, which judges the vehicle's state as well:
//!
//! ```
//! use falcon_companion::dynamics::EulerState;
//! use falcon_companion::safety::{RateCommand, Limits, Supervisor, Verdict};
//! use falcon_companion::telemetry::{Action, Sample};
//! use nalgebra::Vector3;
//!
//! let hovering = Sample::held(
//!     10.0,
//!     EulerState {
//!         position_ned_m: Vector3::new(0.0, 0.0, -5.0),
//!         velocity_body_m_s: Vector3::zeros(),
//!         euler_rad: Vector3::zeros(),
//!         rates_body_rad_s: Vector3::zeros(),
//!     },
//!     Action { rates_rad_s: Vector3::zeros(), thrust: 0.5 },
//! );
//! let mut supervisor = Supervisor::new(Limits::default(), hovering.state.position_ned_m);
//! let hover = RateCommand { rates_rad_s: Vector3::zeros(), thrust: 0.5 };
//! let Verdict::Fly(approved) = supervisor.check(10.0, Some(&hovering), true, hover) else {
//!     panic!("a level hover at 5 m is inside the envelope");
//! };
//! assert_eq!(approved.command(), Some(hover));
//! ```

pub mod supervisor;

pub use supervisor::{Cause, Limits, Supervisor, Verdict};

use crate::protocol::dialect::{
    MavFrame, MavMessage, SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use nalgebra::Vector3;

use crate::protocol::{BODY_RATES_MASK, POSITION_ONLY_MASK, VELOCITY_ONLY_MASK};

/// What a controller asks for: body rates [rad/s] and collective thrust (0..1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateCommand {
    pub rates_rad_s: Vector3<f64>,
    pub thrust: f64,
}

/// The limits every command must respect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Largest body rate on any axis [rad/s]. Default 3.0 (172 deg/s).
    pub max_rate_rad_s: f64,
    /// Collective thrust range. Default 0.1..0.9: never idle the motors in the air, never
    /// leave the autopilot no headroom.
    pub min_thrust: f64,
    pub max_thrust: f64,
}

impl Default for Envelope {
    fn default() -> Self {
        Self {
            max_rate_rad_s: 3.0,
            min_thrust: 0.1,
            max_thrust: 0.9,
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("command is not finite: rates {rates:?}, thrust {thrust}")]
    NonFinite { rates: [f64; 3], thrust: f64 },
    #[error("body rate {rate_rad_s:.2} rad/s exceeds the envelope's {limit_rad_s:.2} rad/s")]
    Rate { rate_rad_s: f64, limit_rad_s: f64 },
    #[error("thrust {thrust:.3} is outside the envelope's {min:.2}..{max:.2}")]
    Thrust { thrust: f64, min: f64, max: f64 },
}

/// A setpoint that passed the supervisor: the only thing the link will send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approved {
    setpoint: Approval,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Approval {
    /// Body rates and thrust inside the envelope.
    Rates(RateCommand),
    /// Hold a position through the autopilot's own position controller (used between
    /// chirps to bring the vehicle back to where excitation started).
    Position { ned_m: Vector3<f64>, yaw_rad: f64 },
    /// Fly a velocity through the autopilot's own velocity controller (the baseline the
    /// policy is compared with).
    Velocity { ned_m_s: Vector3<f64>, yaw_rad: f64 },
}

impl Approved {
    /// The rate command, if this is one.
    pub fn command(&self) -> Option<RateCommand> {
        match self.setpoint {
            Approval::Rates(command) => Some(command),
            Approval::Position { .. } | Approval::Velocity { .. } => None,
        }
    }

    /// SET_ATTITUDE_TARGET with body rates and thrust (type_mask 128: attitude ignored), or
    /// SET_POSITION_TARGET_LOCAL_NED with a position (or a velocity) and heading only.
    pub(crate) fn to_message(
        self,
        target_system: u8,
        target_component: u8,
        time_boot_ms: u32,
    ) -> MavMessage {
        match self.setpoint {
            Approval::Rates(command) => {
                let r = command.rates_rad_s;
                MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                    time_boot_ms,
                    q: [1.0, 0.0, 0.0, 0.0],
                    body_roll_rate: r.x as f32,
                    body_pitch_rate: r.y as f32,
                    body_yaw_rate: r.z as f32,
                    thrust: command.thrust as f32,
                    target_system,
                    target_component,
                    type_mask: BODY_RATES_MASK,
                })
            }
            Approval::Position { ned_m, yaw_rad } => {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms,
                    x: ned_m.x as f32,
                    y: ned_m.y as f32,
                    z: ned_m.z as f32,
                    yaw: yaw_rad as f32,
                    type_mask: POSITION_ONLY_MASK,
                    target_system,
                    target_component,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                })
            }
            Approval::Velocity { ned_m_s, yaw_rad } => {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms,
                    vx: ned_m_s.x as f32,
                    vy: ned_m_s.y as f32,
                    vz: ned_m_s.z as f32,
                    yaw: yaw_rad as f32,
                    type_mask: VELOCITY_ONLY_MASK,
                    target_system,
                    target_component,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                })
            }
        }
    }
}

impl Envelope {
    /// Private to `safety`: outside it, only the supervisor approves (it checks the state
    /// as well as the command).
    ///
    /// # Errors
    /// [`Refusal`] for a non-finite command or one outside the envelope.
    fn approve(&self, command: RateCommand) -> Result<Approved, Refusal> {
        let r = command.rates_rad_s;
        if !(r.iter().all(|v| v.is_finite()) && command.thrust.is_finite()) {
            return Err(Refusal::NonFinite {
                rates: [r.x, r.y, r.z],
                thrust: command.thrust,
            });
        }
        let fastest = r.abs().max();
        if fastest > self.max_rate_rad_s {
            return Err(Refusal::Rate {
                rate_rad_s: fastest,
                limit_rad_s: self.max_rate_rad_s,
            });
        }
        if !(self.min_thrust..=self.max_thrust).contains(&command.thrust) {
            return Err(Refusal::Thrust {
                thrust: command.thrust,
                min: self.min_thrust,
                max: self.max_thrust,
            });
        }
        Ok(Approved {
            setpoint: Approval::Rates(command),
        })
    }
}

#[cfg(test)]
mod tests;
