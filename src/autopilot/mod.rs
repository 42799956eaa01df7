//! The autopilot hides the flavour: PX4 OFFBOARD or ArduCopter GUIDED, mode numbers, arming,
//! the mode to hand back to, and each flavour's quirks. It turns heartbeats into a
//! [`VehicleStatus`] and tracks commands until they are acknowledged and confirmed.
//!
//! It never sends a setpoint: that is the safety supervisor's alone.

pub mod check;
mod command;
pub mod param_file;
pub mod session;

pub use crate::protocol::{Flavour, Mode};
pub use command::{CommandError, CommandTracker, Outcome};

use crate::protocol::dialect::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavType};
use crate::protocol::{ComponentId, SystemId};

/// What the latest heartbeat of the autopilot said.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct VehicleStatus {
    pub flavour: Flavour,
    pub system_id: SystemId,
    pub component_id: ComponentId,
    pub custom_mode: u32,
    /// The mode, if it is one this daemon knows.
    #[serde(skip)]
    pub mode: Option<Mode>,
    pub mode_name: &'static str,
    pub armed: bool,
}

/// Why a heartbeat does not come from an autopilot we can fly.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("system {system_id} component {component_id} is a {kind:?}, not a flight controller")]
    NotAnAutopilot {
        system_id: SystemId,
        component_id: ComponentId,
        kind: MavType,
    },
    #[error(
        "system {system_id} component {component_id} is autopilot {autopilot:?}, neither PX4 nor ArduPilot; falcon-companion flies only those"
    )]
    Unsupported {
        system_id: SystemId,
        component_id: ComponentId,
        autopilot: MavAutopilot,
    },
}

impl VehicleStatus {
    /// Reads a heartbeat from `system_id`/`component_id`.
    ///
    /// # Errors
    /// [`IdentifyError`] for heartbeats of ground stations, companions, gimbals, or
    /// autopilots other than PX4 and ArduPilot.
    pub fn from_heartbeat(
        system_id: SystemId,
        component_id: ComponentId,
        heartbeat: &HEARTBEAT_DATA,
    ) -> Result<Self, IdentifyError> {
        let flavour = match heartbeat.autopilot {
            MavAutopilot::MAV_AUTOPILOT_PX4 => Flavour::Px4,
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Flavour::Ardupilot,
            MavAutopilot::MAV_AUTOPILOT_INVALID => {
                return Err(IdentifyError::NotAnAutopilot {
                    system_id,
                    component_id,
                    kind: heartbeat.mavtype,
                });
            }
            autopilot => {
                return Err(IdentifyError::Unsupported {
                    system_id,
                    component_id,
                    autopilot,
                });
            }
        };
        if matches!(
            heartbeat.mavtype,
            MavType::MAV_TYPE_GCS
                | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                | MavType::MAV_TYPE_GIMBAL
                | MavType::MAV_TYPE_CAMERA
        ) {
            return Err(IdentifyError::NotAnAutopilot {
                system_id,
                component_id,
                kind: heartbeat.mavtype,
            });
        }
        let mode = flavour.mode_from_custom(heartbeat.custom_mode);
        Ok(Self {
            flavour,
            system_id,
            component_id,
            custom_mode: heartbeat.custom_mode,
            mode,
            mode_name: mode.map_or("unknown", |m| m.name()),
            armed: heartbeat
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        })
    }
}

impl Flavour {
    /// The mode that flies companion setpoints: PX4 OFFBOARD, ArduCopter GUIDED.
    pub fn offboard_mode(self) -> Mode {
        match self {
            Self::Px4 => Mode::Offboard,
            Self::Ardupilot => Mode::Guided,
        }
    }

    /// The mode the vehicle goes back to when the daemon lets go: the autopilot's own
    /// position hold (PX4 Hold, ArduCopter LOITER).
    pub fn fallback_mode(self) -> Mode {
        Mode::Hold
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifies_px4_and_ardupilot_and_refuses_ground_stations() {
        let px4 = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            custom_mode: 6 << 16,
            ..Default::default()
        };
        let status = VehicleStatus::from_heartbeat(SystemId(1), ComponentId(1), &px4).unwrap();
        assert_eq!(
            (status.flavour, status.mode),
            (Flavour::Px4, Some(Mode::Offboard))
        );
        let copter = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            custom_mode: 5,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            ..Default::default()
        };
        let status = VehicleStatus::from_heartbeat(SystemId(1), ComponentId(1), &copter).unwrap();
        assert_eq!(
            (status.flavour, status.mode, status.armed),
            (Flavour::Ardupilot, Some(Mode::Hold), true)
        );
        let gcs = HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        };
        assert!(matches!(
            VehicleStatus::from_heartbeat(SystemId(255), ComponentId(190), &gcs),
            Err(IdentifyError::NotAnAutopilot { .. })
        ));
    }
}
