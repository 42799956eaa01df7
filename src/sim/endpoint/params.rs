//! The parameters that change the SITL's behaviour, served over the PARAM protocol with
//! each autopilot's own encoding.

use crate::protocol::dialect::{MavMessage, MavParamType, PARAM_VALUE_DATA};

use crate::protocol::Flavour;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Param {
    name: &'static str,
    value: f64,
    integer: bool,
    min: f64,
    max: f64,
}

const fn real(name: &'static str, value: f64, min: f64, max: f64) -> Param {
    Param {
        name,
        value,
        integer: false,
        min,
        max,
    }
}

const fn int(name: &'static str, value: f64, min: f64, max: f64) -> Param {
    Param {
        name,
        value,
        integer: true,
        min,
        max,
    }
}

/// PX4's parameters, with PX4's defaults except COM_OBL_RC_ACT, which is Hold (5) here so
/// that losing the offboard stream without an RC link keeps the vehicle in place.
const PX4: &[Param] = &[
    real("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
    int("COM_OBL_RC_ACT", 5.0, 0.0, 7.0),
    real("COM_DISARM_LAND", 2.0, -1.0, 20.0),
    real("COM_DISARM_PRFLT", 10.0, -1.0, 20.0),
    real("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0),
    real("MPC_TKO_SPEED", 1.5, 0.6, 5.0),
    real("MPC_LAND_SPEED", 0.7, 0.6, 5.0),
    real("MPC_THR_HOVER", 0.5, 0.1, 0.8),
    // The rate controller's setpoint limits [deg/s]; offboard rate setpoints are clamped too.
    real("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0),
    real("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0),
    real("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0),
    int("MAV_SYS_ID", 1.0, 1.0, 250.0),
    // TELEM2 as a vehicle leaves the factory: no MAVLink on it yet.
    int("MAV_1_CONFIG", 0.0, 0.0, 1000.0),
    int("MAV_1_MODE", 0.0, 0.0, 13.0),
    int("MAV_1_RATE", 0.0, 0.0, 1e7),
    int("MAV_1_FORWARD", 0.0, 0.0, 1.0),
    int("SER_TEL2_BAUD", 57_600.0, 0.0, 3e6),
];

/// ArduCopter's parameters (speeds in cm/s, as ArduCopter keeps them).
const ARDUPILOT: &[Param] = &[
    int("GUID_OPTIONS", 0.0, 0.0, 255.0),
    real("GUID_TIMEOUT", 3.0, 0.1, 5.0),
    real("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0),
    real("WPNAV_SPEED_DN", 150.0, 10.0, 500.0),
    real("LAND_SPEED", 50.0, 30.0, 200.0),
    real("DISARM_DELAY", 10.0, 0.0, 127.0),
    real("MOT_THST_HOVER", 0.5, 0.125, 0.6875),
    // Angular velocity limits [deg/s]. ArduCopter ships 0 (no limit) and its tuning guide
    // asks for them to be set; the SITL sets them so that a wild rate target cannot spin
    // the model, to ArduCopter's ACRO rates (ACRO_RP_RATE, ACRO_Y_RATE). 0 still means none.
    real("ATC_RATE_R_MAX", 360.0, 0.0, 1080.0),
    real("ATC_RATE_P_MAX", 360.0, 0.0, 1080.0),
    real("ATC_RATE_Y_MAX", 202.5, 0.0, 1080.0),
    int("SYSID_THISMAV", 1.0, 1.0, 255.0),
    // SERIAL2 (TELEM2) with ArduCopter's defaults.
    int("SERIAL2_PROTOCOL", 2.0, -1.0, 50.0),
    int("SERIAL2_BAUD", 57.0, 1.0, 2000.0),
    int("SR2_EXTRA1", 4.0, 0.0, 400.0),
    int("SR2_POSITION", 2.0, 0.0, 400.0),
];

/// Why a PARAM_SET was not applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter {0}")]
    Unknown(String),
    #[error("{name} = {value} is out of range {min}..{max}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    personality: Flavour,
    entries: Vec<Param>,
}

impl Params {
    pub fn new(personality: Flavour) -> Self {
        let entries = match personality {
            Flavour::Px4 => PX4,
            Flavour::Ardupilot => ARDUPILOT,
        };
        Self {
            personality,
            entries: entries.to_vec(),
        }
    }

    /// The value of `name`.
    ///
    /// # Panics
    /// If `name` is not one of this personality's parameters: callers name them in code.
    pub fn get(&self, name: &str) -> f64 {
        self.entries
            .iter()
            .find(|p| p.name == name)
            .unwrap_or_else(|| panic!("no parameter {name}"))
            .value
    }

    pub fn count(&self) -> usize {
        self.entries.len()
    }

    /// Sets `name` from the value a PARAM_SET carried; returns its index.
    ///
    /// # Errors
    /// [`ParamError`] for an unknown name or a value out of range; nothing changes.
    pub fn set(&mut self, name: &str, wire_value: f32) -> Result<usize, ParamError> {
        let encoding = self.personality;
        let (index, param) = self
            .entries
            .iter_mut()
            .enumerate()
            .find(|(_, p)| p.name == name)
            .ok_or_else(|| ParamError::Unknown(name.to_owned()))?;
        let value = decode(encoding, param.integer, wire_value);
        if !(value.is_finite() && (param.min..=param.max).contains(&value)) {
            return Err(ParamError::OutOfRange {
                name: param.name,
                value,
                min: param.min,
                max: param.max,
            });
        }
        param.value = if param.integer { value.round() } else { value };
        Ok(index)
    }

    /// The index of `name`, if this personality has it.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.entries.iter().position(|p| p.name == name)
    }

    /// PARAM_VALUE for the parameter at `index`.
    pub fn value_message(&self, index: usize) -> Option<MavMessage> {
        let param = self.entries.get(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: encode(self.personality, param.integer, param.value),
            param_count: self.entries.len() as u16,
            param_index: index as u16,
            param_id: param.name.into(),
            param_type: if param.integer {
                MavParamType::MAV_PARAM_TYPE_INT32
            } else {
                MavParamType::MAV_PARAM_TYPE_REAL32
            },
        }))
    }
}

/// PX4 puts an integer's bytes into the float field (MAVLink's byte-wise encoding);
/// ArduPilot casts it (C-cast encoding).
fn encode(personality: Flavour, integer: bool, value: f64) -> f32 {
    match (personality, integer) {
        (Flavour::Px4, true) => f32::from_bits((value as i32) as u32),
        _ => value as f32,
    }
}

fn decode(personality: Flavour, integer: bool, wire: f32) -> f64 {
    match (personality, integer) {
        (Flavour::Px4, true) => f64::from(wire.to_bits() as i32),
        _ => f64::from(wire),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_integers_travel_bytewise_and_ardupilot_integers_as_floats() {
        let px4 = Params::new(Flavour::Px4);
        let Some(MavMessage::PARAM_VALUE(value)) =
            px4.value_message(px4.index_of("COM_OBL_RC_ACT").unwrap())
        else {
            panic!()
        };
        assert_eq!(value.param_value.to_bits(), 5);
        let ardupilot = Params::new(Flavour::Ardupilot);
        let Some(MavMessage::PARAM_VALUE(value)) = ardupilot.value_message(0) else {
            panic!()
        };
        assert_eq!(value.param_value, 0.0);
        assert_eq!(value.param_count as usize, ardupilot.count());
    }

    #[test]
    fn set_applies_in_range_values_and_refuses_others() {
        let mut params = Params::new(Flavour::Ardupilot);
        params.set("GUID_OPTIONS", 8.0).unwrap();
        assert_eq!(params.get("GUID_OPTIONS"), 8.0);
        assert!(matches!(
            params.set("GUID_TIMEOUT", 99.0),
            Err(ParamError::OutOfRange { .. })
        ));
        assert!(matches!(
            params.set("NO_SUCH", 1.0),
            Err(ParamError::Unknown(_))
        ));
        let mut px4 = Params::new(Flavour::Px4);
        px4.set("COM_OBL_RC_ACT", f32::from_bits(4)).unwrap();
        assert_eq!(px4.get("COM_OBL_RC_ACT"), 4.0);
    }
}
