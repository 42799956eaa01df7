//! The daemon's face to a ground station, through the autopilot's MAVLink forwarding: its
//! own parameters over the PARAM protocol, so an operator can read and steer it from
//! QGroundControl or MAVProxy (`param show FC_*` with the companion as the target), and
//! its figures as NAMED_VALUE_FLOAT for their graphs. Pure: requests in, messages out.
//!
//! The parameters are the tunables of `config::tunables` that name one, in that table's
//! order after `FC_ENGAGED`, with its ranges: what the config file refuses, PARAM_SET
//! refuses too. Values are in the file's units (degrees, metres).

use crate::protocol::dialect::{
    MavMessage, MavParamType, NAMED_VALUE_FLOAT_DATA, PARAM_VALUE_DATA,
};

use crate::config::Config;
use crate::config::tunables::{self, Tunable};
use crate::protocol::SystemId;

/// 1 while the supervisor lets the controller fly, 0 while the autopilot has the vehicle.
/// Read-only, and not a tunable: it is the flight's state.
const ENGAGED: &str = "FC_ENGAGED";
/// The ground station's hand-over: set to 1 to hand the vehicle to the daemon (it enters
/// Offboard/GUIDED itself once the vehicle is ready), to 0 to take it back.
const ENGAGE: &str = "FC_ENGAGE";
/// The parameters before the tunables.
const OWN: usize = 2;

/// The daemon's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnParams {
    /// The settings in force, as the ground station has tuned them.
    settings: Config,
    engaged: bool,
    /// The ground station's FC_ENGAGE.
    engage: bool,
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
    /// FC_ENGAGE was set: hand the vehicle over (`true`) or take it back.
    pub engage: Option<bool>,
}

/// The parameters in index order: `FC_ENGAGED`, `FC_ENGAGE`, then the table's.
fn count() -> usize {
    OWN + tunables::params().count()
}

fn tunable_at(index: usize) -> Option<&'static Tunable> {
    index
        .checked_sub(OWN)
        .and_then(|i| tunables::params().nth(i))
}

fn index_of(name: &str) -> Option<usize> {
    match name {
        ENGAGED => Some(0),
        ENGAGE => Some(1),
        _ => tunables::params()
            .position(|t| t.param == Some(name))
            .map(|i| i + OWN),
    }
}

impl OwnParams {
    pub fn new(settings: &Config) -> Self {
        Self {
            settings: settings.clone(),
            engaged: false,
            engage: false,
            refused_senders: 0,
        }
    }

    /// The settings in force.
    pub fn settings(&self) -> &Config {
        &self.settings
    }

    pub fn set_engaged(&mut self, engaged: bool) {
        self.engaged = engaged;
    }

    /// Whether the ground station has handed the vehicle over (FC_ENGAGE = 1).
    pub fn engage_requested(&self) -> bool {
        self.engage
    }

    /// The hand-over is void (the pilot took the vehicle): FC_ENGAGE reads 0 again.
    pub fn withdraw_engage(&mut self) {
        self.engage = false;
    }

    fn value_message(&self, index: usize) -> PARAM_VALUE_DATA {
        let (name, value) = match tunable_at(index) {
            Some(t) => (
                t.param.expect("params() name one"),
                t.get(&self.settings) as f32,
            ),
            None if index == 1 => (ENGAGE, f32::from(u8::from(self.engage))),
            None => (ENGAGED, f32::from(u8::from(self.engaged))),
        };
        PARAM_VALUE_DATA {
            param_value: value,
            param_count: count() as u16,
            param_index: index as u16,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }
    }

    /// Answers `request` from `system`: anyone may read, only the configured ground
    /// stations (`link.ground_system_ids`) may set.
    pub fn answer_from(&mut self, system: SystemId, request: &MavMessage) -> Answer {
        let allowed = self.settings.link.ground_system_ids.contains(&system.0);
        self.answer(request, allowed.then_some(()).ok_or(system.0))
    }

    /// Answers a PARAM_REQUEST_LIST, PARAM_REQUEST_READ or PARAM_SET; `may_set` is
    /// `Err(system)` when the sender is not one of the configured ground stations (it may
    /// read, not set).
    pub fn answer(&mut self, request: &MavMessage, may_set: Result<(), u8>) -> Answer {
        let mut answer = Answer::default();
        match request {
            MavMessage::PARAM_REQUEST_LIST(_) => {
                answer.replies = (0..count()).map(|i| self.value_message(i)).collect();
            }
            MavMessage::PARAM_REQUEST_READ(read) => {
                let name = read.param_id.to_str().unwrap_or_default();
                let index = if read.param_index >= 0 {
                    Some(read.param_index as usize).filter(|&i| i < count())
                } else {
                    index_of(name)
                };
                answer.replies.extend(index.map(|i| self.value_message(i)));
            }
            MavMessage::PARAM_SET(set) => {
                let name = set.param_id.to_str().unwrap_or_default().to_owned();
                let Some(index) = index_of(&name) else {
                    return answer;
                };
                if let Err(system) = may_set {
                    self.refused_senders += 1;
                    answer.refused =
                        Some(format!("{name}: system {system} may not set parameters"));
                } else {
                    match tunable_at(index) {
                        None if index == 1 => self.set_engage(set.param_value, &mut answer),
                        None => answer.refused = Some(format!("{name} is read-only")),
                        Some(tunable) => self.set(tunable, &name, set.param_value, &mut answer),
                    }
                }
                // The echo carries the value in force, so a refused set shows the old one.
                answer.replies.push(self.value_message(index));
            }
            _ => {}
        }
        answer
    }

    fn set_engage(&mut self, value: f32, answer: &mut Answer) {
        if value == 0.0 || value == 1.0 {
            self.engage = value == 1.0;
            answer.engage = Some(self.engage);
        } else {
            answer.refused = Some(format!("{ENGAGE} {value} refused: 0 or 1"));
        }
    }

    /// Sets `tunable` to `value` if the table's range (and its relation to other keys)
    /// allows it.
    fn set(&mut self, tunable: &Tunable, name: &str, value: f32, answer: &mut Answer) {
        let value = f64::from(value);
        let mut next = self.settings.clone();
        tunable.set(&mut next, value);
        if tunable.range.contains(value) && tunables::check(&next).is_ok() {
            answer.changed = tunable.get(&self.settings) != value;
            self.settings = next;
        } else {
            answer.refused = Some(format!("{name} {value} refused: {}", tunable.range));
        }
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
    use crate::protocol::dialect::{PARAM_REQUEST_LIST_DATA, PARAM_SET_DATA};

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
        let mut params = OwnParams::new(&Config::default());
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
        assert_eq!(read.replies.len(), count());
    }

    #[test]
    fn a_set_in_range_changes_the_limits_and_one_out_of_range_is_refused() {
        let mut params = OwnParams::new(&Config::default());
        let list = params.answer_as_gcs(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 191,
        }));
        assert_eq!(list.replies.len(), count());

        let ok = params.answer_as_gcs(&set("FC_MAX_TILT", 25.0));
        assert!(ok.changed && ok.refused.is_none());
        assert!((params.settings().limits().max_tilt_rad - 25f64.to_radians()).abs() < 1e-6);

        let refused = params.answer_as_gcs(&set("FC_MAX_TILT", 95.0));
        assert!(!refused.changed);
        assert!(refused.refused.unwrap().contains("5..=80"));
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
        assert!((params.settings().chirp().amplitude_rad_s[0] - 10f64.to_radians()).abs() < 1e-6);
        assert!(
            params
                .answer_as_gcs(&set("NOT_OURS", 1.0))
                .replies
                .is_empty()
        );
    }
}
