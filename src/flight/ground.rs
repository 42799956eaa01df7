//! The daemon's face to a ground station, through the autopilot's MAVLink forwarding: its
//! own parameters over the PARAM protocol, so an operator can read and steer it from
//! QGroundControl or MAVProxy (`param show FC_*` with the companion as the target), and
//! its figures as NAMED_VALUE_FLOAT for their graphs. Pure: requests in, messages out.

use mavlink::dialects::common::{
    MavMessage, MavParamType, NAMED_VALUE_FLOAT_DATA, PARAM_VALUE_DATA,
};

use crate::controller::schedule::Schedule;
use crate::safety::Limits;

/// One parameter: its range, and whether a ground station may set it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Def {
    name: &'static str,
    min: f32,
    max: f32,
    writable: bool,
}

const fn def(name: &'static str, min: f32, max: f32) -> Def {
    Def {
        name,
        min,
        max,
        writable: true,
    }
}

/// Where each parameter sits in [`DEFS`] (and in `OwnParams::values`).
mod at {
    pub const ENGAGED: usize = 0;
    /// Roll, pitch, yaw at CHIRP, CHIRP + 1, CHIRP + 2.
    pub const CHIRP: usize = 1;
    pub const MAX_TILT: usize = 4;
    pub const MAX_RATE: usize = 5;
    pub const MIN_HGT: usize = 6;
    pub const MAX_HGT: usize = 7;
    pub const MAX_DIST: usize = 8;
    pub const MAX_SPEED: usize = 9;
}

/// The ranges are the configuration file's (`deploy/config.toml`).
const DEFS: [Def; 10] = [
    // 1 while the supervisor lets the excitation fly, 0 while the autopilot has it.
    Def {
        name: "FC_ENGAGED",
        min: 0.0,
        max: 1.0,
        writable: false,
    },
    def("FC_CHIRP_P", 0.0, 180.0),
    def("FC_CHIRP_Q", 0.0, 180.0),
    def("FC_CHIRP_R", 0.0, 180.0),
    def("FC_MAX_TILT", 5.0, 80.0),
    def("FC_MAX_RATE", 10.0, 720.0),
    def("FC_MIN_HGT", 0.5, 120.0),
    def("FC_MAX_HGT", 1.0, 120.0),
    def("FC_MAX_DIST", 1.0, 500.0),
    def("FC_MAX_SPEED", 0.5, 30.0),
];

/// The daemon's parameters (angles in degrees, as people tune them).
#[derive(Debug, Clone, PartialEq)]
pub struct OwnParams {
    values: [f32; DEFS.len()],
    /// PARAM_SETs refused because the sender is not a configured ground station.
    pub refused_senders: u64,
}

/// What a request asks of the flight.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Answer {
    /// PARAM_VALUE messages to send back.
    pub replies: Vec<PARAM_VALUE_DATA>,
    /// Why a PARAM_SET was refused (for a STATUSTEXT).
    pub refused: Option<String>,
    /// A value changed: the schedule and limits should be read again.
    pub changed: bool,
}

impl OwnParams {
    pub fn new(schedule: &Schedule, limits: &Limits) -> Self {
        let a = schedule
            .chirp
            .amplitude_rad_s
            .map(|v| v.to_degrees() as f32);
        Self {
            values: [
                1.0,
                a[0],
                a[1],
                a[2],
                limits.max_tilt_rad.to_degrees() as f32,
                limits.envelope.max_rate_rad_s.to_degrees() as f32,
                limits.min_height_m as f32,
                limits.max_height_m as f32,
                limits.max_distance_m as f32,
                limits.max_speed_m_s as f32,
            ],
            refused_senders: 0,
        }
    }

    fn index(name: &str) -> Option<usize> {
        DEFS.iter().position(|d| d.name == name)
    }

    pub fn set_engaged(&mut self, engaged: bool) {
        self.values[at::ENGAGED] = f32::from(u8::from(engaged));
    }

    fn value_message(&self, index: usize) -> PARAM_VALUE_DATA {
        PARAM_VALUE_DATA {
            param_value: self.values[index],
            param_count: DEFS.len() as u16,
            param_index: index as u16,
            param_id: DEFS[index].name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }
    }

    /// Answers a PARAM_REQUEST_LIST, PARAM_REQUEST_READ or PARAM_SET; `may_set` is
    /// `Err(system)` when the sender is not one of the configured ground stations (it may
    /// read, not set).
    pub fn answer(&mut self, request: &MavMessage, may_set: Result<(), u8>) -> Answer {
        let mut answer = Answer::default();
        match request {
            MavMessage::PARAM_REQUEST_LIST(_) => {
                answer.replies = (0..DEFS.len()).map(|i| self.value_message(i)).collect();
            }
            MavMessage::PARAM_REQUEST_READ(read) => {
                let name = read.param_id.to_str().unwrap_or_default();
                let index = if read.param_index >= 0 {
                    Some(read.param_index as usize).filter(|&i| i < DEFS.len())
                } else {
                    Self::index(name)
                };
                answer.replies.extend(index.map(|i| self.value_message(i)));
            }
            MavMessage::PARAM_SET(set) => {
                let name = set.param_id.to_str().unwrap_or_default().to_owned();
                let Some(index) = Self::index(&name) else {
                    return answer;
                };
                let d = DEFS[index];
                let value = set.param_value;
                let other_height_ok = match index {
                    at::MIN_HGT => value < self.values[at::MAX_HGT],
                    at::MAX_HGT => value > self.values[at::MIN_HGT],
                    _ => true,
                };
                if let Err(system) = may_set {
                    self.refused_senders += 1;
                    answer.refused =
                        Some(format!("{name}: system {system} may not set parameters"));
                } else if !d.writable {
                    answer.refused = Some(format!("{name} is read-only"));
                } else if !(value.is_finite()
                    && (d.min..=d.max).contains(&value)
                    && other_height_ok)
                {
                    answer.refused = Some(format!("{name} {value} refused: {}..{}", d.min, d.max));
                } else {
                    answer.changed = self.values[index] != value;
                    self.values[index] = value;
                }
                // The echo carries the value in force, so a refused set shows the old one.
                answer.replies.push(self.value_message(index));
            }
            _ => {}
        }
        answer
    }

    /// `schedule` with the chirp amplitudes set here.
    pub fn schedule(&self, schedule: &Schedule) -> Schedule {
        let mut out = *schedule;
        out.chirp.amplitude_rad_s =
            std::array::from_fn(|axis| f64::from(self.values[at::CHIRP + axis]).to_radians());
        out
    }

    /// `limits` with the envelope set here.
    pub fn limits(&self, limits: &Limits) -> Limits {
        let v = |i: usize| f64::from(self.values[i]);
        let mut out = *limits;
        out.max_tilt_rad = v(at::MAX_TILT).to_radians();
        out.envelope.max_rate_rad_s = v(at::MAX_RATE).to_radians();
        out.min_height_m = v(at::MIN_HGT);
        out.max_height_m = v(at::MAX_HGT);
        out.max_distance_m = v(at::MAX_DIST);
        out.max_speed_m_s = v(at::MAX_SPEED);
        out
    }
}

/// A figure for the ground station's graphs (`name` at most 10 characters).
pub fn named_value(time_boot_ms: u32, name: &str, value: f64) -> NAMED_VALUE_FLOAT_DATA {
    NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        name: name.chars().take(10).collect::<String>().as_str().into(),
        value: value as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{PARAM_REQUEST_LIST_DATA, PARAM_SET_DATA};

    fn set(name: &str, value: f32) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 191,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    impl OwnParams {
        fn answer_as_gcs(&mut self, request: &MavMessage) -> Answer {
            self.answer(request, Ok(()))
        }
    }

    #[test]
    fn only_configured_ground_stations_may_set() {
        let mut params = OwnParams::new(&Schedule::default(), &Limits::default());
        let answer = params.answer(&set("FC_MAX_TILT", 25.0), Err(42));
        assert!(!answer.changed);
        assert!(answer.refused.unwrap().contains("system 42"));
        assert_eq!(params.refused_senders, 1);
        // Reading is for anyone.
        let read = params.answer(
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 191,
            }),
            Err(42),
        );
        assert_eq!(read.replies.len(), DEFS.len());
    }

    #[test]
    fn a_set_in_range_changes_the_limits_and_one_out_of_range_is_refused() {
        let (schedule, limits) = (Schedule::default(), Limits::default());
        let mut params = OwnParams::new(&schedule, &limits);
        let list = params.answer_as_gcs(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 191,
        }));
        assert_eq!(list.replies.len(), DEFS.len());

        let ok = params.answer_as_gcs(&set("FC_MAX_TILT", 25.0));
        assert!(ok.changed && ok.refused.is_none());
        assert!((params.limits(&limits).max_tilt_rad - 25f64.to_radians()).abs() < 1e-6);

        let refused = params.answer_as_gcs(&set("FC_MAX_TILT", 95.0));
        assert!(!refused.changed);
        assert!(refused.refused.unwrap().contains("5..80"));
        let echo = &refused.replies[0];
        assert_eq!(echo.param_value, 25.0, "the echo shows the value in force");

        assert!(
            params
                .answer_as_gcs(&set("FC_ENGAGED", 0.0))
                .refused
                .unwrap()
                .contains("read-only")
        );
        assert!(
            params
                .answer_as_gcs(&set("FC_MIN_HGT", 40.0))
                .refused
                .is_some(),
            "min below max"
        );
        let amp = params.answer_as_gcs(&set("FC_CHIRP_P", 10.0));
        assert!(amp.changed);
        assert!(
            (params.schedule(&schedule).chirp.amplitude_rad_s[0] - 10f64.to_radians()).abs() < 1e-6
        );
        assert!(
            params
                .answer_as_gcs(&set("NOT_OURS", 1.0))
                .replies
                .is_empty()
        );
    }
}
