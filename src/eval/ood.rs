//! The out-of-distribution test sequence: a hover-to-forward-flight transition, which no
//! chirp collection contains. With the built-in SITL, the simulator flies it
//! (`sim::transition`) and the command wiring hands the result here; for a real vehicle,
//! record the same manoeuvre (a tlog or a PX4 log) and pass it with `eval --ood FILE`.

use std::path::Path;

use nalgebra::Vector3;

use crate::dynamics::EulerState;
use crate::replay::{Sequence, Source, Transition};

/// The model grid's period \[s].
pub const PERIOD_S: f64 = 1.0 / crate::telemetry::GRID_HZ;

/// A flown sequence (time, state, applied action per grid step) as a test rollout.
pub fn sequence(flown: impl IntoIterator<Item = (f64, EulerState, [f64; 4])>) -> Sequence {
    flown
        .into_iter()
        .map(|(time_s, state, action)| Transition {
            time_s,
            state: state.to_array(),
            action,
            dt_s: PERIOD_S,
            source: Source::Autopilot,
            segment: 0,
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
        })
        .collect()
}

/// Why a recorded test flight cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum TestFlightError {
    #[error("the test flight")]
    Read(#[from] crate::replay::ReadError),
    #[error(
        "{} holds no contiguous stretch of {steps} steps ({seconds:.1} s){inside} for the test rollout",
        path.display()
    )]
    TooShort {
        path: std::path::PathBuf,
        steps: usize,
        seconds: f64,
        inside: String,
    },
}

/// The test window of a recorded flight, `history + steps + 1` transitions in one piece:
/// the first one inside `within` (vehicle time \[s], from and to) when given, else the
/// manoeuvre, the window over which the speed changes most (a log that starts on the
/// ground scores its transition, not its climb). Returns it and the vehicle time it spans.
///
/// # Errors
/// [`TestFlightError`]: the file could not be read, or holds no such window (inside
/// `within`).
pub fn from_log(
    path: &Path,
    history: usize,
    steps: usize,
    within: Option<[f64; 2]>,
) -> Result<(Sequence, [f64; 2]), TestFlightError> {
    let transitions = crate::replay::read_recorded(path)?;
    let length = history + steps + 1;
    let buffer = crate::replay::ReplayBuffer::holding(transitions);
    let chosen = match within {
        Some([from, to]) => buffer
            .windows(length)
            .find(|w| w[0].time_s >= from && w.last().is_some_and(|t| t.time_s <= to)),
        // The earliest of the windows with the largest change: a manoeuvre's start.
        None => buffer
            .windows(length)
            .map(|w| (speed_change(&w, history), w))
            .fold(
                None,
                |best: Option<(f64, Sequence)>, (change, w)| match best {
                    Some((most, _)) if most >= change => best,
                    _ => Some((change, w)),
                },
            )
            .map(|(_, w)| w),
    };
    let window = chosen.ok_or_else(|| TestFlightError::TooShort {
        path: path.to_owned(),
        steps: length,
        seconds: length as f64 * PERIOD_S,
        inside: within
            .map(|[from, to]| format!(" between {from} s and {to} s"))
            .unwrap_or_default(),
    })?;
    let span = [window[history].time_s, window[length - 1].time_s];
    Ok((window, span))
}

/// How much the speed changes over the scored part of `window` (after its history).
fn speed_change(window: &Sequence, history: usize) -> f64 {
    let speed =
        |t: &crate::replay::Transition| Vector3::new(t.state[3], t.state[4], t.state[5]).norm();
    let start = speed(&window[history]);
    window[history..]
        .iter()
        .map(|t| (speed(t) - start).abs())
        .fold(0.0, f64::max)
}

/// Peak forward speed of a test sequence [m/s] (the report says what was flown).
pub fn peak_speed_m_s(sequence: &Sequence) -> f64 {
    sequence
        .iter()
        .map(|t| Vector3::new(t.state[3], t.state[4], t.state[5]).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::store::ReplayWriter;
    use crate::replay::{Source, Transition};

    /// 10 s of climbing at 1 m/s from the ground, 10 s of hover, 10 s accelerating to
    /// 5 m/s forward, then cruise.
    fn log_with_a_climb_then_a_transition(path: &Path) {
        let (mut writer, _) = ReplayWriter::open(path).unwrap();
        for k in 0..800 {
            let t = k as f64 * PERIOD_S;
            let mut state = [0.0; 12];
            state[5] = if t < 10.0 { -1.0 } else { 0.0 };
            state[3] = ((t - 20.0) / 2.0).clamp(0.0, 5.0);
            writer
                .append(&Transition {
                    time_s: t,
                    state,
                    action: [0.0, 0.0, 0.0, 0.5],
                    dt_s: PERIOD_S,
                    source: Source::Pilot,
                    segment: 0,
                    measured: crate::telemetry::Measured::ALL,
                    saturated: false,
                })
                .unwrap();
        }
        writer.flush().unwrap();
    }

    #[test]
    fn the_manoeuvre_is_found_in_a_log_that_starts_on_the_ground_or_the_window_given_is_taken() {
        let scratch = crate::scratch::Scratch::new("falcon-ood-window-");
        let dir = scratch.path();
        let path = dir.join("flight.bin");
        log_with_a_climb_then_a_transition(&path);
        let (window, [from, to]) = from_log(&path, 10, 50, None).unwrap();
        assert_eq!(window.len(), 61);
        assert!(
            (from - 20.0).abs() < 1e-6 && to > from,
            "scored {from}..{to} s: the acceleration from its start, not the climb"
        );
        let (_, [from, to]) = from_log(&path, 10, 50, Some([0.0, 8.0])).unwrap();
        assert!((from - 0.5).abs() < 1e-9 && to <= 8.0, "{from}..{to}");
        let error = from_log(&path, 10, 50, Some([0.0, 2.0])).unwrap_err();
        assert!(error.to_string().contains("between 0 s and 2 s"), "{error}");
    }
}
