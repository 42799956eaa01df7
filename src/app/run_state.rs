//! Where `run` stands, kept in the data directory (`run.json`, replaced atomically at each
//! change of phase), so that a daemon restarted by systemd, by a reboot or by hand picks
//! up the ground-side work where it stopped instead of starting over.
//!
//! What a restart resumes, by phase: `flying` and `training` train on from the replay this
//! run recorded and from its newest checkpoints (the vehicle is flown again only once it
//! is handed over again); `evaluating` evaluates the checkpoints the trainers finished
//! with; `done` is not redone: the run's report is shown again. The flying side keeps no
//! state at all on purpose: whatever the daemon was doing with the vehicle before, after a
//! restart it is the pilot's until the pilot hands it over anew.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::model::worker::TrainSummary;

/// The file under the data directory.
pub(super) const STATE_FILE: &str = "run.json";
/// The finished run's report (`run --json`'s object), beside it.
pub(super) const REPORT_FILE: &str = "run-report.json";
const FORMAT: u32 = 1;

/// What `run.json` holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(super) struct RunState {
    format: u32,
    /// When the run began [Unix ms, rounded down]: checkpoints written since are its own.
    pub started_unix_ms: u64,
    /// The first replay segment this run recorded: its data is that segment and later.
    pub first_segment: u32,
    #[serde(flatten)]
    pub phase: Phase,
}

/// The run's phase.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "phase", rename_all = "snake_case")]
pub(super) enum Phase {
    /// Filling the replay, then training while the vehicle flies on (or waits to be
    /// handed over).
    Flying,
    /// The vehicle is handed back; the trainers finish.
    Training,
    /// Every trainer has finished with these checkpoints; evaluating them.
    Evaluating { training: Vec<TrainSummary> },
    /// Finished; the report is in `run-report.json`.
    Done { finished_unix_ms: u64 },
}

impl Phase {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Flying => "flying",
            Self::Training => "training",
            Self::Evaluating { .. } => "evaluating",
            Self::Done { .. } => "done",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub(super) enum StateError {
    #[error("cannot write the run state {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "the run state {path} is unreadable ({why}); `run --new` starts a new run beside the \
         recorded data (the replay and checkpoints are kept)"
    )]
    Read { path: PathBuf, why: String },
}

/// The run state of `data_dir`, where it keeps one.
///
/// # Errors
/// [`StateError::Read`] when the file exists but is not a run state this build reads.
pub(super) fn load(data_dir: &Path) -> Result<Option<RunState>, StateError> {
    let path = data_dir.join(STATE_FILE);
    let bytes = match std::fs::read(&path) {
        Ok(bytes) => bytes,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(error) => {
            return Err(StateError::Read {
                path,
                why: error.to_string(),
            });
        }
    };
    let state: RunState = serde_json::from_slice(&bytes).map_err(|e| StateError::Read {
        path: path.clone(),
        why: e.to_string(),
    })?;
    if state.format != FORMAT {
        return Err(StateError::Read {
            path,
            why: format!("format {} (this build reads {FORMAT})", state.format),
        });
    }
    Ok(Some(state))
}

impl RunState {
    /// A run beginning now, recording from `first_segment`.
    pub fn begin(first_segment: u32) -> Self {
        Self {
            format: FORMAT,
            started_unix_ms: unix_ms(SystemTime::now()),
            first_segment,
            phase: Phase::Flying,
        }
    }

    /// When the run began.
    pub fn started(&self) -> SystemTime {
        UNIX_EPOCH + std::time::Duration::from_millis(self.started_unix_ms)
    }

    /// Moves to `phase` and keeps it in `data_dir`.
    ///
    /// # Errors
    /// [`StateError::Write`]; the previous state is then still the one on disk.
    pub fn enter(&mut self, phase: Phase, data_dir: &Path) -> Result<(), StateError> {
        self.phase = phase;
        let json = serde_json::to_vec_pretty(self).expect("the run state serialises");
        write_atomically(&data_dir.join(STATE_FILE), &json)
    }
}

/// Replaces `path` with `bytes` so that a crash leaves either the old file or the new one,
/// whole: written beside it, synced, renamed over it, the directory synced.
///
/// # Errors
/// [`StateError::Write`] naming the file.
pub(super) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), StateError> {
    crate::durable::replace(path, bytes).map_err(|source| StateError::Write {
        path: path.to_owned(),
        source,
    })
}

/// Milliseconds since the Unix epoch, rounded down (integers survive JSON exactly).
pub(super) fn unix_ms(time: SystemTime) -> u64 {
    time.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> crate::scratch::Scratch {
        crate::scratch::Scratch::new(&format!("falcon-state-{name}-"))
    }

    #[test]
    fn each_phase_reads_back_as_it_was_kept() {
        let scratch = temp("phases");
        let dir = scratch.path();
        assert_eq!(load(dir).unwrap(), None, "no run yet");
        let mut state = RunState::begin(4);
        for phase in [
            Phase::Flying,
            Phase::Training,
            Phase::Evaluating {
                training: Vec::new(),
            },
            Phase::Done {
                finished_unix_ms: 12_500,
            },
        ] {
            state.enter(phase, dir).unwrap();
            assert_eq!(load(dir).unwrap().as_ref(), Some(&state));
        }
        let names: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, [STATE_FILE], "no partial file is left behind");
    }

    #[test]
    fn a_damaged_state_is_refused_with_what_to_do_and_a_half_written_one_is_never_read() {
        let scratch = temp("damaged");
        let dir = scratch.path();
        let mut state = RunState::begin(0);
        state.enter(Phase::Training, dir).unwrap();
        // A crash between the write and the rename leaves the partial file; the state
        // read is the one before it.
        std::fs::write(dir.join("run.json.partial"), b"{\"format\": 1, \"sta").unwrap();
        assert_eq!(load(dir).unwrap().unwrap().phase, Phase::Training);
        std::fs::write(dir.join(STATE_FILE), b"{\"format\": 1, \"sta").unwrap();
        let error = load(dir).unwrap_err().to_string();
        assert!(error.contains("run.json is unreadable"), "{error}");
        assert!(error.contains("run --new"), "{error}");
    }
}
