//! The recorder: grid samples in, transitions out, to the replay file and to whoever else
//! taps the stream (the trainers of `run`). A transition is written once the next sample
//! gives its dt; a gap, an interrupt or a re-engagement starts a new segment.

use std::sync::mpsc::{SyncSender, TrySendError};

use super::store::{ReplayWriter, StoreError};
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
        }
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

    /// Records `sample`, flown by `source`.
    ///
    /// # Errors
    /// [`StoreError`] if the replay cannot be written.
    pub fn record(&mut self, sample: Sample, source: Source) -> Result<(), StoreError> {
        if let Some((previous, previous_source)) = self.pending.take() {
            let dt = sample.time_s - previous.time_s;
            // A change of who flies (chirp to return) does not cut the segment: the vehicle
            // flew on continuously and the action is what the autopilot applied either
            // way, so a model's rollout may run across it. Interrupts and gaps do cut.
            if dt > 0.0 && dt <= 1.5 * self.period_s {
                let transition =
                    Transition::between(&previous, &sample, previous_source, self.segment);
                if transition.is_finite() {
                    self.writer.append(&transition)?;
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
                    self.recorded.chirp_transitions +=
                        u64::from(transition.source == Source::Chirp);
                    if self.last_written != Some(self.segment) {
                        self.recorded.segments += 1;
                        self.last_written = Some(self.segment);
                    }
                }
            } else {
                self.segment += 1;
            }
        }
        self.pending = Some((sample, source));
        Ok(())
    }

    /// Records an interrupt (and cuts the segment).
    ///
    /// # Errors
    /// [`StoreError`] if the replay cannot be written.
    pub fn interrupt(&mut self, interrupt: &Interrupt) -> Result<(), StoreError> {
        self.cut();
        self.writer.append_interrupt(interrupt)
    }

    /// Hands what was written to the OS.
    ///
    /// # Errors
    /// [`StoreError`] if the write fails.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.writer.flush()
    }
}
