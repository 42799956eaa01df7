//! The recorder: grid samples in, transitions out, to the replay file and to whoever else
//! taps the stream (the trainers of `run`). A transition is written once the next sample
//! gives its dt; a gap, an interrupt or a re-engagement starts a new segment.
//!
//! Recording never stops the flight. A replay over its budget is compacted on a thread of
//! its own while recording goes on ([`super::compaction`] says what stays); a write that
//! fails (a full disk) stops recording, says so once, and is tried again every
//! `RETRY` while the flight flies on.

use std::sync::mpsc::{SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::store::{Compacted, ReplayWriter, StoreError};
use super::{Source, Transition};
use crate::safety::supervisor::Interrupt;
use crate::telemetry::{GRID_HZ, Sample};

/// What has been recorded so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Recorded {
    pub transitions: u64,
    pub chirp_transitions: u64,
    pub segments: u32,
    /// Transitions a tap's full channel could not take (the recorder never waits for one).
    pub tap_dropped: u64,
    /// Transitions not written because the replay could not be (a full disk).
    pub unwritten: u64,
    /// Times the replay was compacted to its budget.
    pub compactions: u32,
}

/// How often a replay that could not be written is tried again.
const RETRY: Duration = Duration::from_secs(30);
/// A compaction brings the replay down to this share of its budget, so that the next one
/// is hours of flight away.
const COMPACT_TO: f64 = 0.8;

/// The replay's budget and its compaction under way.
#[derive(Debug)]
struct Budget {
    max_bytes: u64,
    /// Not compacted again before the file is this long: the budget, or where a
    /// compaction could not get below it (or failed), another tenth of it later.
    next_at: u64,
    running: Option<JoinHandle<Result<Compacted, StoreError>>>,
}

/// Turns grid samples into transitions.
#[derive(Debug)]
pub struct Recorder {
    writer: ReplayWriter,
    /// The sample waiting for its successor, and who flew it.
    pending: Option<(Sample, Source)>,
    taps: Vec<SyncSender<Transition>>,
    segment: u32,
    /// The segment of the last transition written (to count segments).
    last_written: Option<u32>,
    period_s: f64,
    recorded: Recorded,
    budget: Option<Budget>,
    /// Since when writing has failed.
    failing: Option<Instant>,
    /// What the ground station should hear of the recording (taken by the flight).
    notice: Option<String>,
}

impl Recorder {
    /// Records into `writer` from segment `first_segment` on.
    pub fn new(writer: ReplayWriter, first_segment: u32) -> Self {
        Self {
            writer,
            pending: None,
            taps: Vec::new(),
            segment: first_segment,
            last_written: None,
            period_s: 1.0 / GRID_HZ,
            recorded: Recorded::default(),
            budget: None,
            failing: None,
            notice: None,
        }
    }

    /// Keeps the replay within `max_bytes` by compacting it.
    pub fn with_budget(mut self, max_bytes: u64) -> Self {
        self.budget = Some(Budget {
            max_bytes,
            next_at: max_bytes,
            running: None,
        });
        self
    }

    /// What the ground station should hear of the recording, once.
    pub fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }

    /// Offers every transition written from now on to `tap` as well, never waiting: what
    /// a full channel cannot take is dropped and counted.
    pub fn tap(&mut self, tap: SyncSender<Transition>) {
        self.taps.push(tap);
    }

    pub fn recorded(&self) -> Recorded {
        self.recorded
    }

    pub fn writer(&self) -> &ReplayWriter {
        &self.writer
    }

    /// Starts a new segment at the next sample (interrupt, re-engagement).
    pub fn cut(&mut self) {
        self.pending = None;
        self.segment += 1;
    }

    /// Records `sample`, flown by `source`; returns the transition it completed, if any,
    /// whether or not the disk took it (what is learnt in flight goes on when recording
    /// cannot).
    pub fn record(&mut self, sample: Sample, source: Source) -> Option<Transition> {
        let mut made = None;
        if let Some((previous, previous_source)) = self.pending.take() {
            let dt = sample.time_s - previous.time_s;
            // A change of who flies (chirp to return) does not cut the segment: the vehicle
            // flew on continuously and the action is what the autopilot applied either
            // way, so a model's rollout may run across it. Interrupts and gaps do cut.
            if dt > 0.0 && dt <= 1.5 * self.period_s {
                let transition =
                    Transition::between(&previous, &sample, previous_source, self.segment);
                if transition.is_finite() {
                    self.write(transition);
                    made = Some(transition);
                }
            } else {
                self.segment += 1;
            }
        }
        self.pending = Some((sample, source));
        self.keep_within_budget();
        made
    }

    /// Writes `transition` and offers it to the taps; only what was written is offered,
    /// so that a trainer's buffer always lies in the file.
    fn write(&mut self, transition: Transition) {
        if !self.written(|writer| writer.append(&transition)) {
            self.recorded.unwritten += 1;
            return;
        }
        let dropped = &mut self.recorded.tap_dropped;
        // A trainer that has finished has dropped its receiver; that is fine.
        self.taps.retain(|tap| match tap.try_send(transition) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                *dropped += 1;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
        self.recorded.transitions += 1;
        self.recorded.chirp_transitions += u64::from(transition.source == Source::Chirp);
        if self.last_written != Some(self.segment) {
            self.recorded.segments += 1;
            self.last_written = Some(self.segment);
        }
    }

    /// Records an interrupt (and cuts the segment).
    pub fn interrupt(&mut self, interrupt: &Interrupt) {
        self.cut();
        self.written(|writer| writer.append_interrupt(interrupt));
    }

    /// Runs `write` unless writing is failing and not yet due to be tried again; whether
    /// it was written. A failure stops recording (said once, to the log and the ground
    /// station); the first flush that succeeds after one resumes it, in a new segment.
    fn written(&mut self, write: impl FnOnce(&mut ReplayWriter) -> Result<(), StoreError>) -> bool {
        if let Some(since) = self.failing {
            if since.elapsed() < RETRY {
                return false;
            }
            if let Err(error) = self.writer.flush() {
                tracing::debug!(%error, "the replay still cannot be written");
                self.failing = Some(Instant::now());
                return false;
            }
            self.failing = None;
            self.cut();
            tracing::warn!(unwritten = self.recorded.unwritten, "recording resumed");
            self.notice = Some("recording resumed".to_owned());
            return false;
        }
        match write(&mut self.writer) {
            Ok(()) => true,
            Err(error) => {
                tracing::error!(
                    "{error}; recording stops while the flight flies on, and is tried again \
                     every {} s: free space in the data directory",
                    RETRY.as_secs()
                );
                self.notice = Some("recording stopped: cannot write the replay".to_owned());
                self.failing = Some(Instant::now());
                false
            }
        }
    }

    /// Waits for a compaction under way and puts its copy in place (before the service
    /// stops, so that no half-made copy is left beside the replay).
    pub fn settle(&mut self) {
        if let Some(running) = self.budget.as_mut().and_then(|b| b.running.take()) {
            self.put_in_place(running);
        }
    }

    /// Starts compacting the replay once it is over its budget, and puts the compacted
    /// copy in its place once it is made.
    fn keep_within_budget(&mut self) {
        let finished = self
            .budget
            .as_mut()
            .and_then(|b| b.running.take_if(|r| r.is_finished()));
        if let Some(running) = finished {
            self.put_in_place(running);
            return;
        }
        let Some(budget) = &mut self.budget else {
            return;
        };
        if budget.running.is_some() || self.writer.bytes() <= budget.next_at {
            return;
        }
        if let Err(error) = self.writer.flush() {
            tracing::warn!("{error}; the replay is compacted later");
            return;
        }
        let path = self.writer.path().to_owned();
        let up_to = self.writer.bytes();
        let target = (budget.max_bytes as f64 * COMPACT_TO) as u64;
        let started = std::thread::Builder::new()
            .name("replay-compaction".to_owned())
            .spawn(move || super::store::compact(&path, up_to, target));
        match started {
            Ok(handle) => budget.running = Some(handle),
            Err(error) => tracing::warn!(%error, "cannot start the replay's compaction"),
        }
    }

    /// Waits for `running` and puts the copy it made in the replay's place.
    fn put_in_place(&mut self, running: JoinHandle<Result<Compacted, StoreError>>) {
        let swapped = running
            .join()
            .unwrap_or(Err(StoreError::Panicked))
            .and_then(|compacted| self.writer.swap_in(&compacted).map(|()| compacted));
        let Some(budget) = &mut self.budget else {
            return;
        };
        match swapped {
            Ok(compacted) => {
                self.recorded.compactions += 1;
                tracing::info!(
                    kept = compacted.kept,
                    dropped = compacted.dropped,
                    bytes = self.writer.bytes(),
                    "the replay was over its budget of {} bytes: compacted, keeping the \
                     held-out share and the least flown speeds and tilts",
                    budget.max_bytes
                );
                if compacted.damage_left_out > 0 {
                    tracing::warn!(
                        stretches = compacted.damage_left_out,
                        "damaged stretches of the replay (no good record in them) were left \
                         out of the compacted copy"
                    );
                }
            }
            Err(error) => tracing::warn!("{error}; the replay is compacted again later"),
        }
        let bytes = self.writer.bytes();
        budget.next_at = match bytes < budget.max_bytes {
            true => budget.max_bytes,
            false => bytes + budget.max_bytes / 10,
        };
    }

    /// Hands what was written to the OS.
    ///
    /// # Errors
    /// [`StoreError`] if the write fails.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.writer.flush()
    }
}

#[cfg(test)]
mod tests;
