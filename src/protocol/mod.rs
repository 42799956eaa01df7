//! The MAVLink vocabulary the daemon and the built-in SITL both speak: autopilot flavours,
//! their modes and custom_mode encodings, component ids, and the bits of the masks and
//! options the numbers depend on (ARCHITECTURE.md, "Protocol facts").
//!
//! A leaf: it depends on the `mavlink` crate (and serde) alone and never on another module of this
//! crate, so the daemon's layers and the simulator can share it without importing each
//! other.

mod modes;

pub use modes::{Flavour, Mode, UnknownFlavour};

/// The MAVLink dialect every link, the SITL and the importers speak: ArduPilot's
/// `ardupilotmega`, which includes `common` whole, so PX4's messages are all there and an
/// ArduPilot log's AHRS2, PID_TUNING or EKF_STATUS_REPORT decode instead of counting as
/// unknown ids. One name, so the whole crate changes dialect in one place.
pub use mavlink::dialects::ardupilotmega as dialect;

use dialect::{AttitudeTargetTypemask, PositionTargetTypemask};

/// A MAVLink system id: which vehicle (or ground station) a frame is from or for. A
/// companion computer shares its autopilot's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(transparent)]
pub struct SystemId(pub u8);

/// A MAVLink component id: which part of a system (the autopilot 1, a companion 191). Its
/// own type, so that a system and a component cannot be passed in each other's place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(transparent)]
pub struct ComponentId(pub u8);

impl std::fmt::Display for SystemId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl std::fmt::Display for ComponentId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// MAV_COMP_ID_ONBOARD_COMPUTER: the component a companion computer sends as.
pub const COMPANION_COMPONENT_ID: u8 = 191;

/// MAV_COMP_ID_AUTOPILOT1: the autopilot's component.
pub const AUTOPILOT_COMPONENT_ID: u8 = 1;

/// SET_ATTITUDE_TARGET that flies body rates and thrust: the attitude is ignored (128),
/// every rate and the thrust are used.
pub const BODY_RATES_MASK: AttitudeTargetTypemask =
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;

/// SET_POSITION_TARGET_LOCAL_NED with a position and a heading only: velocity (8, 16, 32),
/// acceleration (64, 128, 256) and yaw rate (2048) ignored.
pub const POSITION_ONLY_MASK: PositionTargetTypemask =
    PositionTargetTypemask::from_bits_truncate(0b1001_1111_1000);

/// SET_POSITION_TARGET_LOCAL_NED with a velocity and a heading only: position (1, 2, 4),
/// acceleration (64, 128, 256) and yaw rate (2048) ignored.
pub const VELOCITY_ONLY_MASK: PositionTargetTypemask =
    PositionTargetTypemask::from_bits_truncate(0b1001_1100_0111);

/// ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
pub const GUID_OPTIONS_THRUST_IS_THRUST: u32 = 8;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masks_have_the_documented_bits() {
        assert_eq!(BODY_RATES_MASK.bits(), 128);
        assert_eq!(
            POSITION_ONLY_MASK.bits(),
            8 | 16 | 32 | 64 | 128 | 256 | 2048
        );
        assert_eq!(VELOCITY_ONLY_MASK.bits(), 1 | 2 | 4 | 64 | 128 | 256 | 2048);
    }

    #[test]
    fn flavours_parse_from_their_names() {
        assert_eq!("px4".parse(), Ok(Flavour::Px4));
        assert_eq!("ArduPilot".parse(), Ok(Flavour::Ardupilot));
        assert!("inav".parse::<Flavour>().is_err());
    }
}
