//! The replay buffer: transitions (state, action, dt, source, segment) in a fixed-capacity
//! ring, sampled as fixed-length contiguous sequences that never cross a gap, a segment or
//! an interrupt, with normalisation statistics; and an append-only store on disk that a
//! `kill -9` can cut short but never corrupt.
//!
//! The buffer is pure; only [`store`] touches files.

mod buffer;
pub mod import;
pub mod parquet;
pub mod recorder;
mod stats;
pub mod store;

pub use buffer::{ReplayBuffer, Sequence};
pub use stats::{Coverage, Normaliser};

use std::path::Path;

use anyhow::Context;

use crate::dynamics::EulerState;
use crate::telemetry::{Action, Sample};

/// Who was flying when a transition was recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The excitation (chirp over a trim).
    Chirp,
    /// The learned policy.
    Policy,
    /// The autopilot's own controller (between chirps, after a fallback).
    Autopilot,
}

impl Source {
    fn code(self) -> u8 {
        match self {
            Self::Chirp => 0,
            Self::Policy => 1,
            Self::Autopilot => 2,
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Chirp),
            1 => Some(Self::Policy),
            2 => Some(Self::Autopilot),
            _ => None,
        }
    }
}

/// One step of recorded flight: the state, the action applied from it, and the time to the
/// next state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Vehicle time of `state` [s].
    pub time_s: f64,
    /// The paper's 12-D state.
    pub state: [f64; 12],
    /// Body rates [rad/s] and thrust.
    pub action: [f64; 4],
    /// Time to the next transition [s] (the grid period when nothing was missed).
    pub dt_s: f64,
    pub source: Source,
    /// Contiguous stretch this transition belongs to; a new segment starts at every gap,
    /// interrupt and reboot. A change of source (chirp to return) is not a cut: the
    /// flight went on and the action is the one applied either way.
    pub segment: u32,
}

impl Transition {
    /// From a grid sample.
    pub fn from_sample(sample: &Sample, dt_s: f64, source: Source, segment: u32) -> Self {
        let Action {
            rates_rad_s: r,
            thrust,
        } = sample.action;
        Self {
            time_s: sample.time_s,
            state: state_array(&sample.state),
            action: [r.x, r.y, r.z, thrust],
            dt_s,
            source,
            segment,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.time_s.is_finite()
            && self.dt_s.is_finite()
            && self.state.iter().chain(&self.action).all(|v| v.is_finite())
    }
}

fn state_array(state: &EulerState) -> [f64; 12] {
    state.to_array()
}

/// The transitions recorded at `source`: a data directory (its replay), a replay file, or
/// a flight log (`.tlog`, `.ulg`, imported on the model grid).
///
/// # Errors
/// A message naming the file and what to do when there is nothing to read.
pub fn read_recorded(source: &Path) -> anyhow::Result<Vec<Transition>> {
    if source
        .extension()
        .is_some_and(|e| e == "tlog" || e == "ulg")
    {
        let (transitions, report) = import::import(source, 0)
            .with_context(|| format!("cannot read {}", source.display()))?;
        tracing::info!(?report, "imported {}", source.display());
        return Ok(transitions);
    }
    let file = if source.is_dir() {
        source.join(store::REPLAY_FILE)
    } else {
        source.to_owned()
    };
    if !file.exists() {
        anyhow::bail!(
            "no recorded data at {}; record some with `falcon-companion collect`, or pass --from DIR|FILE",
            file.display()
        );
    }
    let loaded =
        store::load(&file).with_context(|| format!("cannot read the replay {}", file.display()))?;
    if loaded.corrupt_tail_bytes > 0 {
        tracing::warn!(
            bytes = loaded.corrupt_tail_bytes,
            "the replay ends in a torn record; it is ignored"
        );
    }
    Ok(loaded.transitions)
}
