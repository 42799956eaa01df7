//! The out-of-distribution test sequence: a hover-to-forward-flight transition, which no
//! chirp collection contains. With the built-in SITL, the simulator flies it
//! (`sim::transition`) and the command wiring hands the result here; for a real vehicle,
//! record the same manoeuvre (a tlog or a PX4 log) and pass it with `eval --ood FILE`.

use std::path::Path;

use nalgebra::Vector3;

use crate::dynamics::EulerState;
use crate::replay::{Sequence, Source, Transition};

/// The model grid's period [s].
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
        })
        .collect()
}

/// The test sequence from a recorded flight (`.tlog`, `.ulg`, or this daemon's replay
/// file): the first stretch long enough, from its start.
///
/// # Errors
/// A message naming the file and what is missing.
pub fn from_log(path: &Path, history: usize, steps: usize) -> anyhow::Result<Sequence> {
    use anyhow::Context;
    let transitions = crate::replay::read_recorded(path).context("the test flight")?;
    let length = history + steps + 1;
    let buffer = crate::replay::ReplayBuffer::holding(transitions);
    buffer.first_window(length).with_context(|| {
        format!(
            "{} holds no contiguous stretch of {length} steps ({:.1} s) for the test rollout",
            path.display(),
            length as f64 * PERIOD_S
        )
    })
}

/// Peak forward speed of a test sequence [m/s] (the report says what was flown).
pub fn peak_speed_m_s(sequence: &Sequence) -> f64 {
    sequence
        .iter()
        .map(|t| Vector3::new(t.state[3], t.state[4], t.state[5]).norm())
        .fold(0.0, f64::max)
}
