//! ArduPilot DataFlash import (`.bin`, what every ArduPilot vehicle writes to its SD card):
//! the rate controller's input as the action (RATE's RDes/PDes/YDes with CTUN's ThO), the
//! AHRS attitude (ATT) with the rates the controller saw (RATE's R/P/Y), and the EKF's
//! position and velocity (XKF1 of the first core, or the older NKF1), resampled onto the
//! model grid like telemetry. ARM and EV say when the vehicle was disarmed or on the
//! ground; those stretches are skipped and named, and MODE says what the pilot flew.

mod format;

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{UnitQuaternion, Vector3};

use super::{Builder, ImportError, ImportReport};
use crate::replay::Transition;
use crate::telemetry::{Action, GridPoint, Intake, Observation, Rank};
pub use format::Reader;

/// EV ids (ArduPilot's `LogEvent`) for arming and landing.
const EV_ARMED: f64 = 10.0;
const EV_DISARMED: f64 = 11.0;
const EV_LAND_COMPLETE: f64 = 18.0;
const EV_NOT_LANDED: f64 = 28.0;

/// ArduCopter's mode names by number (`Mode::Number`), for the report.
fn copter_mode(number: u32) -> String {
    let name = match number {
        0 => "STABILIZE",
        1 => "ACRO",
        2 => "ALT_HOLD",
        3 => "AUTO",
        4 => "GUIDED",
        5 => "LOITER",
        6 => "RTL",
        7 => "CIRCLE",
        9 => "LAND",
        11 => "DRIFT",
        13 => "SPORT",
        14 => "FLIP",
        15 => "AUTOTUNE",
        16 => "POSHOLD",
        17 => "BRAKE",
        18 => "THROW",
        20 => "GUIDED_NOGPS",
        21 => "SMART_RTL",
        22 => "FLOWHOLD",
        23 => "FOLLOW",
        24 => "ZIGZAG",
        25 => "SYSTEMID",
        27 => "AUTO_RTL",
        _ => return format!("mode {number}"),
    };
    name.to_owned()
}

/// Whether the vehicle was armed, and whether it was on the ground, at each moment: what
/// ARM and EV said, and before the first of each, the opposite of what it said first (a
/// log that first says NOT_LANDED was on the ground before it).
#[derive(Debug, Default)]
struct Phases {
    /// (time \[us], armed) and (time \[us], landed), in order.
    armed: Vec<(f64, bool)>,
    landed: Vec<(f64, bool)>,
    /// The firmware, as the log's first MSG (or VER) names it: "ArduCopter V4.6.2 (...)".
    firmware: Option<String>,
    /// The parameters that say which RCOU channels are motors and what PWM is full output.
    params: BTreeMap<String, f64>,
}

impl Phases {
    fn of(bytes: &[u8]) -> Self {
        let mut phases = Self::default();
        let mut reader = Reader::new(bytes);
        while let Some(message) = reader.next() {
            if message.name() == "PARM"
                && let (Some(name), Some(value)) = (message.text("Name"), message.get("Value"))
            {
                phases.params.insert(name, value);
            }
            let Some(time_us) = message.get("TimeUS") else {
                continue;
            };
            match message.name() {
                "MSG" | "VER" if phases.firmware.is_none() => {
                    phases.firmware = message
                        .text("Message")
                        .or_else(|| message.text("FWS"))
                        .filter(|text| text.starts_with("Ardu"));
                }
                "ARM" => {
                    if let Some(state) = message.get("ArmState") {
                        phases.armed.push((time_us, state != 0.0));
                    }
                }
                "EV" => match message.get("Id") {
                    Some(EV_ARMED) => phases.armed.push((time_us, true)),
                    Some(EV_DISARMED) => phases.armed.push((time_us, false)),
                    Some(EV_LAND_COMPLETE) => phases.landed.push((time_us, true)),
                    Some(EV_NOT_LANDED) => phases.landed.push((time_us, false)),
                    _ => {}
                },
                _ => {}
            }
        }
        phases
    }

    fn at(changes: &[(f64, bool)], time_us: f64) -> Option<bool> {
        let first = changes.first()?;
        Some(
            changes
                .iter()
                .take_while(|(t, _)| *t <= time_us)
                .last()
                .map_or(!first.1, |(_, state)| *state),
        )
    }

    /// Why a grid point at `time_us` whose throttle over its period was `thrust` is not
    /// flight, if it is not. A log that says nothing of arming (one cut before its first
    /// ARM) still tells a vehicle at zero throttle: its motors are stopped.
    fn not_flight(&self, time_us: f64, thrust: f64) -> Option<&'static str> {
        if Self::at(&self.armed, time_us) == Some(false) {
            Some("disarmed")
        } else if Self::at(&self.landed, time_us) == Some(true) {
            Some("on the ground")
        } else if thrust <= 0.0 {
            Some("throttle at zero (disarmed, or the motors stopped)")
        } else {
            None
        }
    }

    /// Hands `points` to `builder`, the samples that are not flight as skipped.
    fn take(&self, points: Vec<GridPoint>, builder: &mut Builder) {
        for point in points {
            match point {
                GridPoint::Sample(sample) => {
                    let thrust = sample.period_action.thrust;
                    match self.not_flight(sample.time_s * 1e6, thrust) {
                        Some(why) => builder.skip(why),
                        None => builder.sample(sample),
                    }
                }
                point => builder.point(point),
            }
        }
    }

    /// The RCOU channels that drive motors (`SERVOn_FUNCTION` Motor1..12; C1..C4 when the
    /// log holds no parameters), and the PWM at full output: what `MOT_SPIN_MAX` makes of
    /// `MOT_PWM_MIN..MOT_PWM_MAX` (or RC3's range, which ArduCopter uses when those are 0).
    fn motors(&self) -> Motors {
        let param = |name: &str| self.params.get(name).copied();
        let mut channels: Vec<String> = (1..=16)
            .filter(|n| {
                param(&format!("SERVO{n}_FUNCTION"))
                    .is_some_and(|f| (33.0..=40.0).contains(&f) || (82.0..=85.0).contains(&f))
            })
            .map(|n| format!("C{n}"))
            .collect();
        if channels.is_empty() {
            channels = (1..=4).map(|n| format!("C{n}")).collect();
        }
        let (mut low, mut high) = (param("MOT_PWM_MIN"), param("MOT_PWM_MAX"));
        if low.is_none_or(|v| v <= 0.0) || high.is_none_or(|v| v <= 0.0) {
            (low, high) = (param("RC3_MIN"), param("RC3_MAX"));
        }
        let (low, high) = (low.unwrap_or(1000.0), high.unwrap_or(2000.0));
        let spin_max = param("MOT_SPIN_MAX").unwrap_or(0.95);
        Motors {
            channels,
            full_pwm: low + spin_max * (high - low) - 1.0,
        }
    }

    /// Whether the log is a multicopter's (ArduCopter's, or one that does not say).
    fn copter(&self) -> bool {
        self.firmware
            .as_deref()
            .is_none_or(|f| f.starts_with("ArduCopter"))
    }
}

/// Which RCOU channels are motors, and the PWM at or above which one is at full output.
#[derive(Debug)]
struct Motors {
    channels: Vec<String>,
    full_pwm: f64,
}

impl Motors {
    /// Whether an RCOU message has a motor at full output.
    fn saturated(&self, rcou: &format::Message) -> bool {
        self.channels
            .iter()
            .filter_map(|c| rcou.get(c))
            .any(|pwm| pwm >= self.full_pwm)
    }
}

/// State carried between messages while converting to observations.
#[derive(Default)]
struct Converter {
    /// The rate setpoint (RATE) and throttle (CTUN) last logged: each message brings one
    /// half of the action, and the action changes when either does.
    rates_sp: Option<Vector3<f64>>,
    thrust: Option<f64>,
    /// When a half of the action last changed: the action is said once the log's clock
    /// moves on, so two halves logged at one instant make one action, not two.
    changed_at: Option<f64>,
    /// The EKF core whose estimate is read (XKF1's C; the first one logged).
    core: Option<f64>,
}

impl Converter {
    fn observations(&mut self, message: &format::Message, time_s: f64) -> Vec<Observation> {
        let mut out: Vec<Observation> = match self.changed_at {
            Some(at) if time_s > at => self.applied().into_iter().collect(),
            _ => Vec::new(),
        };
        let f = |name: &str| message.get(name);
        let radians = |name: &str| f(name).map(f64::to_radians);
        match message.name() {
            "ATT" => {
                if let (Some(roll), Some(pitch), Some(yaw)) =
                    (radians("Roll"), radians("Pitch"), radians("Yaw"))
                {
                    out.push(Observation::Orientation {
                        time_s,
                        attitude: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
                        rank: Rank::Best,
                    });
                }
            }
            "CTUN" => {
                if let Some(thrust) = f("ThO") {
                    self.thrust = Some(thrust);
                    self.changed_at = Some(time_s);
                }
            }
            "RATE" => {
                if let (Some(p), Some(q), Some(r)) = (radians("R"), radians("P"), radians("Y")) {
                    out.push(Observation::Rates {
                        time_s,
                        rates_rad_s: Vector3::new(p, q, r),
                        rank: Rank::Best,
                    });
                }
                if let (Some(p), Some(q), Some(r)) =
                    (radians("RDes"), radians("PDes"), radians("YDes"))
                {
                    self.rates_sp = Some(Vector3::new(p, q, r));
                    self.changed_at = Some(time_s);
                }
            }
            name @ ("XKF1" | "NKF1") => {
                let core = f("C").unwrap_or(0.0);
                if name == "NKF1" || *self.core.get_or_insert(core) == core {
                    out.extend(position(message, time_s));
                }
            }
            _ => {}
        }
        out
    }

    /// The action in force since the last change, once both halves have been logged (and
    /// then said).
    fn applied(&mut self) -> Option<Observation> {
        let time_s = self.changed_at.take()?;
        Some(Observation::Applied {
            time_s,
            action: Action {
                rates_rad_s: self.rates_sp?,
                thrust: self.thrust?,
            },
        })
    }
}

/// The EKF's position and velocity (NED) an XKF1 or NKF1 carries.
fn position(message: &format::Message, time_s: f64) -> Option<Observation> {
    let f = |name: &str| message.get(name);
    Some(Observation::Position {
        time_s,
        position_ned_m: Vector3::new(f("PN")?, f("PE")?, f("PD")?),
        velocity_ned_m_s: Vector3::new(f("VN")?, f("VE")?, f("VD")?),
        rank: Rank::Best,
    })
}

/// Reads a DataFlash log into transitions.
///
/// # Errors
/// [`ImportError`] if the file cannot be read or is not a DataFlash log.
pub fn import(
    path: &Path,
    first_segment: u32,
) -> Result<(Vec<Transition>, ImportReport), ImportError> {
    let (name, bytes) = super::read(path)?;
    if !Reader::looks_like(&bytes) {
        let reason = if bytes.starts_with(crate::replay::store::FILE_MAGIC) {
            "a falcon-companion replay file, not a DataFlash log: train on it with \
             `train --from FILE`, or use its directory as --data-dir"
        } else {
            "not an ArduPilot DataFlash log (it does not start with an FMT message); a .bin \
             from the SD card or Mission Planner's log download is one"
        };
        return Err(ImportError::Format {
            path: name,
            reason: reason.to_owned(),
        });
    }
    let phases = Phases::of(&bytes);
    let motors = phases.motors();
    let mut converter = Converter::default();
    let mut intake = Intake::new();
    let mut builder = Builder::new(first_segment);
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut modes: BTreeMap<String, f64> = BTreeMap::new();
    let mut mode: Option<(String, f64)> = None;
    let mut last_us = 0.0f64;
    let mut reader = Reader::new(&bytes);
    while let Some(message) = reader.next() {
        *seen.entry(message.name().to_owned()).or_insert(0) += 1;
        let Some(time_us) = message.get("TimeUS") else {
            continue;
        };
        last_us = last_us.max(time_us);
        if message.name() == "MODE"
            && let Some(number) = message.get("Mode")
        {
            if let Some((name, since)) = mode.take() {
                *modes.entry(name).or_insert(0.0) += (time_us - since) * 1e-6;
            }
            let name = if phases.copter() {
                copter_mode(number as u32)
            } else {
                format!("mode {number}")
            };
            mode = Some((name, time_us));
        }
        if message.name() == "RCOU" {
            builder.actuators(time_us * 1e-6, motors.saturated(&message));
        }
        for observation in converter.observations(&message, time_us * 1e-6) {
            phases.take(intake.observation(observation), &mut builder);
        }
    }
    if let Some(observation) = converter.applied() {
        phases.take(intake.observation(observation), &mut builder);
    }
    if let Some((name, since)) = mode {
        *modes.entry(name).or_insert(0.0) += (last_us - since) * 1e-6;
    }
    let (skipped_bytes, truncated) = (reader.skipped_bytes, reader.truncated);
    let report = &mut builder.report;
    if let Some(firmware) = &phases.firmware {
        report.notes.push(format!("firmware: {firmware}"));
        if !phases.copter() {
            report.notes.push(
                "not an ArduCopter log: the world models are a multirotor's, so learn from \
                 it only if the vehicle flew as one"
                    .to_owned(),
            );
        }
    }
    for (needed, what) in [
        ("RATE", "the rate controller's input and the body rates"),
        ("CTUN", "the throttle"),
        ("ATT", "the attitude"),
    ] {
        if !seen.contains_key(needed) {
            report.notes.push(format!(
                "no {needed} in the log, so {what} are unknown and nothing could be imported; \
                 log it (LOG_BITMASK: ATTITUDE_FAST or ATTITUDE_MED, and CTUN)"
            ));
        }
    }
    if !seen.contains_key("XKF1") && !seen.contains_key("NKF1") {
        report.notes.push(
            "no XKF1 or NKF1 in the log, so position and velocity are unknown and nothing \
             could be imported; log the EKF (LOG_BITMASK: NTUN or the EKF's own bit)"
                .to_owned(),
        );
    }
    if !modes.is_empty() {
        let flown: Vec<String> = modes
            .iter()
            .map(|(name, seconds)| format!("{name} {seconds:.1} s"))
            .collect();
        report.notes.push(format!("modes: {}", flown.join(", ")));
    }
    if skipped_bytes > 0 {
        report.notes.push(format!(
            "{skipped_bytes} bytes were not messages of a described type (a corrupt stretch, \
             or the end of an old log); the messages around them were read"
        ));
    }
    if truncated {
        report
            .notes
            .push("the log ends in a cut-off message; everything before it was read".to_owned());
    }
    report.messages = seen;
    Ok(builder.finish())
}
