//! Bringing existing flight logs into the replay: `.tlog` files (QGroundControl, MAVProxy,
//! this daemon; MAVLink 1 and 2), PX4 `.ulg` logs and ArduPilot DataFlash `.bin` logs. Real logs are messy, so this imports
//! what is usable and reports what was skipped and why; it never panics on bad input.

use std::collections::BTreeMap;
use std::path::Path;

use crate::protocol::dialect::{MavLandedState, MavMessage, MavModeFlag};

use super::{Marks, Source, Transition};
use crate::link::Decoder;
use crate::link::tlog::TlogRecords;
use crate::telemetry::{GRID_HZ, GridPoint, Intake, Measured, Sample};

pub mod dataflash;
pub mod ulog;

/// What an import did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ImportReport {
    pub transitions: usize,
    pub segments: usize,
    /// Why grid points were not imported, with counts.
    pub skipped: BTreeMap<String, usize>,
    /// Anything the reader should know (missing streams, undecodable bytes).
    pub notes: Vec<String>,
    /// What the log held from the autopilot, by message name (tlogs and DataFlash logs).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub messages: BTreeMap<String, usize>,
    /// Transitions with part of their state interpolated between slower samples, and
    /// with the actuators at their limit.
    pub marks: Marks,
}

/// Messages that carry part of what ATTITUDE_TARGET would have (what the vehicle was
/// commanded to do), and what each holds: named when a log lacks ATTITUDE_TARGET, so the
/// reader knows what the log does have. None of them is the applied rates *and* thrust, so
/// none is imported as the action.
const ACTION_HINTS: [(&str, &str); 4] = [
    (
        "PID_TUNING",
        "ArduPilot's desired roll/pitch/yaw rates (GCS_PID_MASK), without thrust",
    ),
    ("VFR_HUD", "the throttle in percent, without rates"),
    (
        "SERVO_OUTPUT_RAW",
        "the motor outputs (PWM), from which rates and thrust are not recoverable without the mixer",
    ),
    (
        "RC_CHANNELS",
        "the pilot's sticks, not what the autopilot flew",
    ),
];

/// The same for LOCAL_POSITION_NED: positions without the local frame's origin.
const POSITION_HINTS: [(&str, &str); 2] = [
    (
        "GLOBAL_POSITION_INT",
        "the fused global position, without the local frame's origin",
    ),
    ("GPS_RAW_INT", "the raw GPS fix"),
];

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    // The io error is in the message, not chained as a source: `{:#}` would print it twice.
    #[error("cannot read {path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}: {reason}")]
    Format { path: String, reason: String },
    #[error(
        "{0} has no extension this importer knows: use a .tlog, a .ulg (PX4) or a .bin \
         (ArduPilot DataFlash) file"
    )]
    Kind(String),
}

/// The bytes of the log at `path`, and its name for messages.
///
/// # Errors
/// [`ImportError::Io`] if it cannot be read.
fn read(path: &Path) -> Result<(String, Vec<u8>), ImportError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|cause| ImportError::Io {
        path: name.clone(),
        cause,
    })?;
    Ok((name, bytes))
}

/// Turns grid points into transitions, one segment per unbroken run.
pub(super) struct Builder {
    pending: Option<Sample>,
    segment: u32,
    period_s: f64,
    /// What the log said of its motors' outputs: (time \[s], any at its limit), in order.
    actuators: std::collections::VecDeque<(f64, bool)>,
    /// Transitions whose horizontal position the estimator held still ([`position_held`]).
    held: usize,
    pub(super) out: Vec<Transition>,
    pub(super) report: ImportReport,
}

impl Builder {
    pub(super) fn new(first_segment: u32) -> Self {
        Self {
            pending: None,
            segment: first_segment,
            period_s: 1.0 / GRID_HZ,
            actuators: std::collections::VecDeque::new(),
            held: 0,
            out: Vec::new(),
            report: ImportReport::default(),
        }
    }

    pub(super) fn skip(&mut self, why: &str) {
        *self.report.skipped.entry(why.to_owned()).or_insert(0) += 1;
        if self.pending.take().is_some() {
            self.segment += 1;
        }
    }

    /// The log's motor outputs at `time_s`: whether any was at its limit.
    pub(super) fn actuators(&mut self, time_s: f64, saturated: bool) {
        self.actuators.push_back((time_s, saturated));
    }

    /// Whether a motor was at its limit at any time over `[from, to]` (by the last report
    /// before `from` and every one in it); reports before that are forgotten.
    fn motors_saturated(&mut self, from: f64, to: f64) -> bool {
        while self.actuators.len() > 1 && self.actuators[1].0 <= from {
            self.actuators.pop_front();
        }
        self.actuators
            .iter()
            .take_while(|(t, _)| *t <= to)
            .any(|(_, saturated)| *saturated)
    }

    pub(super) fn sample(&mut self, sample: Sample) {
        if let Some(previous) = self.pending.take() {
            let dt = sample.time_s - previous.time_s;
            if dt > 0.0 && dt <= 1.5 * self.period_s {
                let mut transition =
                    Transition::between(&previous, &sample, Source::Autopilot, self.segment);
                transition.saturated |= self.motors_saturated(previous.time_s, sample.time_s);
                if position_held(&previous, &sample) {
                    transition.measured.set(Measured::HORIZONTAL, false);
                    self.held += 1;
                }
                if transition.is_finite() {
                    self.out.push(transition);
                } else {
                    *self
                        .report
                        .skipped
                        .entry("non-finite values".to_owned())
                        .or_insert(0) += 1;
                }
            } else {
                self.segment += 1;
            }
        }
        self.pending = Some(sample);
    }

    pub(super) fn point(&mut self, point: GridPoint) {
        match point {
            GridPoint::Sample(sample) => self.sample(sample),
            GridPoint::Gap { missing, .. } => {
                self.skip(&format!("gap: no {missing:?} near the grid point").to_lowercase())
            }
            GridPoint::ClockReset { .. } => self.skip("autopilot reboot"),
        }
    }

    pub(super) fn finish(mut self) -> (Vec<Transition>, ImportReport) {
        let mut segments: Vec<u32> = self.out.iter().map(|t| t.segment).collect();
        segments.dedup();
        self.report.transitions = self.out.len();
        self.report.segments = segments.len();
        self.report.marks = Marks::of(&self.out);
        if self.held > 0 {
            self.report.notes.push(format!(
                "the estimator held the horizontal position still while its velocity moved, \
                 at {} transitions (an EKF without GPS or another position source): that \
                 position is no measurement and is left out of the losses and scores",
                self.held
            ));
        }
        (self.out, self.report)
    }
}

/// Whether the estimator held the horizontal position still from `from` to `to` while
/// its velocity said the vehicle moved (over a millimetre): ArduPilot's EKF without GPS
/// logs its horizontal position as exactly 0 throughout, and PX4's local position stays
/// put when it has no horizontal aiding. A real fix never repeats to the last bit.
fn position_held(from: &Sample, to: &Sample) -> bool {
    let (a, b) = (&from.state, &to.state);
    let still =
        a.position_ned_m.x == b.position_ned_m.x && a.position_ned_m.y == b.position_ned_m.y;
    let speed = a.velocity_body_m_s.norm().max(b.velocity_body_m_s.norm());
    still && speed * (to.time_s - from.time_s) > 1e-3
}

/// Reads a `.tlog`: frames from the first autopilot heard, resampled onto the grid, with
/// stretches where it was disarmed left out.
///
/// # Errors
/// [`ImportError::Io`] if the file cannot be read.
pub fn tlog(
    path: &Path,
    first_segment: u32,
) -> Result<(Vec<Transition>, ImportReport), ImportError> {
    let (_, bytes) = read(path)?;
    // Read by the tlog's framing, one frame per record; the vehicle's own clock comes from
    // the messages, not from the recorder's stamps.
    let mut records = TlogRecords::new(&bytes);
    let mut decoder = Decoder::new(false);
    let mut intake = Intake::new();
    let mut builder = Builder::new(first_segment);
    let mut autopilot: Option<(u32, u8)> = None;
    let mut armed = false;
    let mut on_ground = false;
    let mut seen = BTreeMap::new();
    let frames = records.by_ref().flat_map(|record| {
        decoder.push(record.frame);
        let frame = decoder.next_frame();
        decoder.clear_partial();
        frame
    });
    for frame in frames {
        let from = (frame.header.system_id, frame.header.component_id);
        if let MavMessage::HEARTBEAT(hb) = &frame.message {
            let is_autopilot = !matches!(
                hb.autopilot,
                crate::protocol::dialect::MavAutopilot::MAV_AUTOPILOT_INVALID
            );
            if autopilot.is_none() && is_autopilot {
                autopilot = Some(from);
            }
            if autopilot == Some(from) {
                armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            continue;
        }
        if autopilot != Some(from) {
            continue;
        }
        *seen
            .entry(mavlink::Message::message_name(&frame.message))
            .or_insert(0usize) += 1;
        if let MavMessage::EXTENDED_SYS_STATE(state) = &frame.message {
            on_ground = state.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND;
        }
        for point in intake.message(&frame.message) {
            match point {
                GridPoint::Sample(_) if !armed => builder.skip("disarmed"),
                // Armed on the ground (before takeoff, after touchdown) is not flight.
                GridPoint::Sample(_) if on_ground => builder.skip("on the ground"),
                point => builder.point(point),
            }
        }
    }
    let stats = decoder.stats();
    let skipped_bytes = records.skipped_bytes();
    if autopilot.is_none() {
        builder
            .report
            .notes
            .push("no autopilot heartbeat in the log: nothing to import".to_owned());
    }
    for (needed, what) in [
        ("ATTITUDE_TARGET", "the applied rates and thrust"),
        ("LOCAL_POSITION_NED", "position and velocity"),
    ] {
        let carried = seen.contains_key(needed)
            || (needed == "LOCAL_POSITION_NED" && seen.contains_key("ODOMETRY"));
        if !carried {
            let mut note = format!(
                "no {needed} in the log, so {what} are unknown and nothing could be imported; stream it (SET_MESSAGE_INTERVAL) when recording"
            );
            let hints: &[(&str, &str)] = match needed {
                "ATTITUDE_TARGET" => &ACTION_HINTS,
                _ => &POSITION_HINTS,
            };
            let present: Vec<String> = hints
                .iter()
                .filter_map(|(name, holds)| {
                    seen.get(*name).map(|n| format!("{n} {name} ({holds})"))
                })
                .collect();
            if !present.is_empty() {
                note.push_str(&format!(". The log has {}", present.join(", ")));
            }
            builder.report.notes.push(note);
        }
    }
    builder.report.messages = seen
        .into_iter()
        .map(|(name, n)| (name.to_owned(), n))
        .collect();
    if stats.bad_crc + stats.malformed + stats.unknown_message > 0 {
        builder.report.notes.push(format!("{} frames failed their CRC, {} did not parse and {} had unknown ids; they were skipped", stats.bad_crc, stats.malformed, stats.unknown_message));
    }
    if skipped_bytes > 0 {
        builder.report.notes.push(format!("{skipped_bytes} bytes were not whole tlog records (a cut-off or corrupt stretch); the records around them were read"));
    }
    Ok(builder.finish())
}

/// Whether `path` is a flight log [`import`] reads (by its extension; a `.bin` by its
/// first bytes too, since this daemon's own replay files are `.bin` as well).
pub fn is_log(path: &Path) -> bool {
    match extension(path).as_deref() {
        Some("tlog" | "ulg") => true,
        Some("bin") => {
            let mut head = [0u8; 3];
            std::fs::File::open(path)
                .and_then(|mut file| std::io::Read::read_exact(&mut file, &mut head))
                .is_ok_and(|()| dataflash::Reader::looks_like(&head))
        }
        _ => false,
    }
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

/// Imports `path` by its extension.
///
/// # Errors
/// [`ImportError`] for unreadable files, unknown kinds, or a `.ulg` or `.bin` that is not
/// what its extension says.
pub fn import(
    path: &Path,
    first_segment: u32,
) -> Result<(Vec<Transition>, ImportReport), ImportError> {
    match extension(path).as_deref() {
        Some("tlog") => tlog(path, first_segment),
        Some("ulg") => ulog::import(path, first_segment),
        Some("bin") => dataflash::import(path, first_segment),
        _ => Err(ImportError::Kind(path.display().to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::EulerState;
    use crate::telemetry::Action;
    use nalgebra::Vector3;

    /// Grid samples of a vehicle flying north at 1 m/s, whose logged position moves with
    /// it or (`held`) stays at the origin.
    fn flown(held: bool) -> Vec<Transition> {
        let mut builder = Builder::new(0);
        for k in 0..10 {
            let time_s = f64::from(k) / GRID_HZ;
            let state = EulerState {
                position_ned_m: Vector3::new(if held { 0.0 } else { time_s }, 0.0, -5.0),
                velocity_body_m_s: Vector3::new(1.0, 0.0, 0.0),
                euler_rad: Vector3::zeros(),
                rates_body_rad_s: Vector3::zeros(),
            };
            let action = Action {
                rates_rad_s: Vector3::zeros(),
                thrust: 0.5,
            };
            builder.sample(Sample::held(time_s, state, action));
        }
        let (transitions, report) = builder.finish();
        assert_eq!(report.notes.is_empty(), !held, "{report:?}");
        transitions
    }

    #[test]
    fn a_horizontal_position_the_estimator_held_still_is_no_measurement() {
        for t in flown(true) {
            assert!(!t.measured.component(0) && !t.measured.component(1));
            // Its height and velocity are the estimator's, and counted.
            assert!(t.measured.component(2) && t.measured.all_of(Measured::VELOCITY));
        }
        assert!(flown(false).iter().all(|t| t.measured == Measured::ALL));
    }
}
