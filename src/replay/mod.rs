//! The replay buffer: transitions (state, action, dt, source, segment) in a fixed-capacity
//! ring, sampled as fixed-length contiguous sequences that never cross a gap, a segment or
//! an interrupt, with normalisation statistics; and an append-only store on disk that a
//! `kill -9` can cut short but never corrupt.
//!
//! The buffer is pure; only [`store`] touches files.

mod buffer;
pub mod compaction;
pub mod csv;
pub mod import;
pub mod pace;
pub mod parquet;
pub mod recorder;
mod stats;
pub mod store;

pub use buffer::{ReplayBuffer, Sequence, Stretch};
pub use stats::{Coverage, Normaliser, SPEED_BINS_M_S, TILT_BINS_DEG, cell};

use std::path::Path;

use crate::dynamics::EulerState;
use crate::telemetry::{Action, Measured, Sample};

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
    /// The pilot, before handing the vehicle to the daemon (training data too).
    Pilot,
}

impl Source {
    /// As the exports and `replay info` write it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Chirp => "chirp",
            Self::Policy => "policy",
            Self::Autopilot => "autopilot",
            Self::Pilot => "pilot",
        }
    }

    fn code(self) -> u8 {
        match self {
            Self::Chirp => 0,
            Self::Policy => 1,
            Self::Autopilot => 2,
            Self::Pilot => 3,
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Chirp),
            1 => Some(Self::Policy),
            2 => Some(Self::Autopilot),
            3 => Some(Self::Pilot),
            _ => None,
        }
    }
}

/// The exports' numeric columns, in order: vehicle time, the 12-D state, the 4-D action,
/// dt ([`Transition::values`]); `source` and `segment` follow them.
pub const VALUE_COLUMNS: [&str; 18] = [
    "time_s", "n", "e", "d", "u", "v", "w", "roll", "pitch", "yaw", "p", "q", "r", "p_sp", "q_sp",
    "r_sp", "thrust", "dt_s",
];

/// The exports' flag columns, after `source` and `segment` ([`Transition::flags`]).
pub const FLAG_COLUMNS: [&str; 5] = [
    "position_measured",
    "velocity_measured",
    "attitude_measured",
    "rates_measured",
    "saturated",
];

/// One step of recorded flight: the state, the action applied from it, and the time to the
/// next state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// Vehicle time of `state` \[s].
    pub time_s: f64,
    /// The paper's 12-D state.
    pub state: [f64; 12],
    /// Body rates [rad/s] and thrust.
    pub action: [f64; 4],
    /// Time to the next transition \[s] (the grid period when nothing was missed).
    pub dt_s: f64,
    pub source: Source,
    /// Contiguous stretch this transition belongs to; a new segment starts at every gap,
    /// interrupt and reboot. A change of source (chirp to return) is not a cut: the
    /// flight went on and the action is the one applied either way.
    pub segment: u32,
    /// What of `state` was measured at `time_s` rather than interpolated between slower
    /// samples: losses and scores leave the rest out.
    pub measured: Measured,
    /// The actuators had no authority to spare over the step (collective thrust at its
    /// limit, or a motor at full output where the log says so): the rate loop could not
    /// follow its setpoint, so identification leaves the step out.
    pub saturated: bool,
}

/// How many transitions carry each mark: a state part not measured (interpolated, or
/// held by the estimator), or the actuators at their limit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Marks {
    pub position_unmeasured: usize,
    pub attitude_unmeasured: usize,
    pub rates_unmeasured: usize,
    pub saturated: usize,
}

impl Marks {
    pub fn of(transitions: &[Transition]) -> Self {
        let count = |mark: fn(&Transition) -> bool| transitions.iter().filter(|t| mark(t)).count();
        Self {
            position_unmeasured: count(|t| !t.measured.all_of(Measured::POSITION)),
            attitude_unmeasured: count(|t| !t.measured.all_of(Measured::ATTITUDE)),
            rates_unmeasured: count(|t| !t.measured.all_of(Measured::RATES)),
            saturated: count(|t| t.saturated),
        }
    }

    /// What the marks mean for learning, one line each (none for a log with no mark).
    pub fn lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        for (part, count) in [
            ("position", self.position_unmeasured),
            ("attitude", self.attitude_unmeasured),
            ("body rates", self.rates_unmeasured),
        ] {
            if count > 0 {
                lines.push(format!(
                    "{part} not measured at {count} transitions (interpolated between samples \
                     logged slower than the {} Hz grid, or held by the estimator): kept, left \
                     out of the losses and scores",
                    crate::telemetry::GRID_HZ
                ));
            }
        }
        if self.saturated > 0 {
            lines.push(format!(
                "actuators at their limit at {} transitions: kept for training, left out of \
                 identification",
                self.saturated
            ));
        }
        lines
    }
}

/// Collective thrust at or above this is at its limit.
pub const SATURATED_THRUST: f64 = 0.99;

impl Transition {
    /// The numbers of [`VALUE_COLUMNS`], in that order.
    pub fn values(&self) -> [f64; 18] {
        let mut values = [0.0; 18];
        values[0] = self.time_s;
        values[1..13].copy_from_slice(&self.state);
        values[13..17].copy_from_slice(&self.action);
        values[17] = self.dt_s;
        values
    }

    /// The marks of [`FLAG_COLUMNS`], in that order.
    pub fn flags(&self) -> [bool; 5] {
        let measured = |part| self.measured.all_of(part);
        [
            measured(Measured::POSITION),
            measured(Measured::VELOCITY),
            measured(Measured::ATTITUDE),
            measured(Measured::RATES),
            self.saturated,
        ]
    }

    /// The transition from grid sample `from` to the next, `to`: `from`'s state, and the
    /// action flown between them ([`Sample::period_action`] of `to`).
    pub fn between(from: &Sample, to: &Sample, source: Source, segment: u32) -> Self {
        let Action {
            rates_rad_s: r,
            thrust,
        } = to.period_action;
        Self {
            time_s: from.time_s,
            state: state_array(&from.state),
            action: [r.x, r.y, r.z, thrust],
            dt_s: to.time_s - from.time_s,
            source,
            segment,
            measured: from.measured,
            saturated: thrust >= SATURATED_THRUST,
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

/// Why recorded flight could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {}", path.display())]
    Log {
        path: std::path::PathBuf,
        source: import::ImportError,
    },
    #[error(
        "no recorded data at {}; record some with `falcon-companion collect`, or bring a \
         flight log in with `falcon-companion replay import FILE`",
        path.display()
    )]
    Nothing { path: std::path::PathBuf },
    #[error("cannot read the replay {}", path.display())]
    Replay {
        path: std::path::PathBuf,
        source: store::StoreError,
    },
}

/// The transitions recorded at `source`: a data directory (its replay), a replay file, or
/// a flight log (`.tlog`, `.ulg`, DataFlash `.bin`, imported on the model grid).
///
/// # Errors
/// [`ReadError`], naming the file, and what to do when there is nothing to read.
pub fn read_recorded(source: &Path) -> Result<Vec<Transition>, ReadError> {
    if import::is_log(source) {
        let (transitions, report) = import::import(source, 0).map_err(|e| ReadError::Log {
            path: source.to_owned(),
            source: e,
        })?;
        tracing::info!(?report, "imported {}", source.display());
        return Ok(transitions);
    }
    let file = if source.is_dir() {
        source.join(store::REPLAY_FILE)
    } else {
        source.to_owned()
    };
    if !file.exists() {
        return Err(ReadError::Nothing { path: file });
    }
    let loaded = store::load(&file).map_err(|e| ReadError::Replay {
        path: file.clone(),
        source: e,
    })?;
    warn_of_damage(&file, &loaded.scanned());
    Ok(loaded.transitions)
}

/// Says what of the replay at `path` could not be read (on stderr, as a warning).
pub fn warn_of_damage(path: &Path, loaded: &store::Scanned) {
    for damage in &loaded.damaged {
        tracing::warn!(path = %path.display(), "{damage}; the records around it were read");
    }
    if loaded.corrupt_tail_bytes > 0 {
        let what = if loaded.torn_tail {
            "a torn record (a write cut short)"
        } else {
            "damaged bytes"
        };
        tracing::warn!(
            path = %path.display(),
            bytes = loaded.corrupt_tail_bytes,
            "the replay ends in {what}; it is ignored"
        );
    }
}
