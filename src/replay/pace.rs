//! A lockstep run paced by its training, so that a seed gives the same run on any machine.
//!
//! A lockstep vehicle that flew on at wall-clock speed would leave each trainer whatever
//! had been recorded when it looked: which transitions an update saw, which world model
//! the policy imagined in and when the flight swapped in a new actor would hang on thread
//! timing, and two runs with one seed would differ. So the vehicle's clock waits for the
//! trainers. Each trainer says how many
//! transitions its next update needs ([`Pacer::hold`]); the flight records at most `lag`
//! more than the slowest trainer's need ([`Pace::admit`]); and a trainer takes exactly the
//! transitions its update is due ([`Feed`]): the `k`-th update after the first trains on
//! the first `start + k * per_update` transitions the recorder sent, never one more. What
//! a trainer releases to the flight (an actor) carries the count of transitions from which
//! the flight may use it ([`Releases`]), a count the flight cannot reach before it exists.
//! A real vehicle never waits: it flies unpaced, and its trainers take what has arrived.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use super::{ReplayBuffer, Transition};

/// How long a trainer waiting for transitions sleeps between looks at its stop token.
const POLL: Duration = Duration::from_millis(100);

/// One trainer's hold on the flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Slot {
    /// The flight may record fewer transitions than this; `None` holds nothing yet.
    credit: Option<u64>,
    done: bool,
}

/// The flight's end: how far the trainers let it record.
#[derive(Debug, Clone)]
pub struct Pace {
    slots: Arc<tokio::sync::watch::Sender<Vec<Slot>>>,
    lag: u64,
}

/// What [`Pace::admit`] says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// Fly on.
    Go,
    /// Every trainer is done and the flight has recorded what the last of them allowed:
    /// the run's flight is over.
    Finished,
}

impl Pace {
    /// A pace that lets the flight record `lag` transitions past what the slowest trainer
    /// has asked for (slack, so that flight and training overlap).
    pub fn new(lag: u64) -> Self {
        Self {
            slots: Arc::new(tokio::sync::watch::Sender::new(Vec::new())),
            lag,
        }
    }

    /// A trainer that holds the flight to `first_need` transitions (plus the lag) until it
    /// says more; `None` holds nothing until its first [`Pacer::hold`]. Register every
    /// trainer before the flight starts.
    pub fn trainer(&self, first_need: Option<u64>) -> Pacer {
        let lag = self.lag;
        let mut index = 0;
        self.slots.send_modify(|slots| {
            index = slots.len();
            slots.push(Slot {
                credit: first_need.map(|n| n + lag),
                done: false,
            });
        });
        Pacer {
            slots: self.slots.clone(),
            index,
            lag,
        }
    }

    /// Waits until the flight, having recorded `recorded` transitions, may record more.
    pub async fn admit(&self, recorded: u64) -> Admit {
        let mut slots = self.slots.subscribe();
        let mut decision = None;
        // The sender lives in `self`: the wait cannot fail.
        let _ = slots
            .wait_for(|slots| {
                decision = decide(slots, recorded);
                decision.is_some()
            })
            .await;
        decision.unwrap_or(Admit::Go)
    }
}

/// `None`: wait for a trainer.
fn decide(slots: &[Slot], recorded: u64) -> Option<Admit> {
    let credits = |done: bool| {
        slots
            .iter()
            .filter(move |s| s.done == done)
            .filter_map(|s| s.credit)
    };
    if slots.iter().any(|s| !s.done) {
        let limit = credits(false).min().unwrap_or(u64::MAX);
        return (recorded < limit).then_some(Admit::Go);
    }
    if slots.is_empty() {
        return Some(Admit::Go);
    }
    let last = credits(true).max().unwrap_or(0);
    Some(if recorded < last {
        Admit::Go
    } else {
        Admit::Finished
    })
}

/// A trainer's end of the [`Pace`]: dropped (however the trainer ends), it holds the
/// flight no more.
#[derive(Debug)]
pub struct Pacer {
    slots: Arc<tokio::sync::watch::Sender<Vec<Slot>>>,
    index: usize,
    lag: u64,
}

impl Pacer {
    /// The trainer's next step needs `need` transitions: the flight may record up to
    /// `need + lag` (never less than before).
    pub fn hold(&self, need: u64) {
        self.slots.send_if_modified(|slots| {
            let slot = &mut slots[self.index];
            let credit = (need + self.lag).max(slot.credit.unwrap_or(0));
            let changed = slot.credit != Some(credit);
            slot.credit = Some(credit);
            changed
        });
    }

    /// The count the flight cannot have reached while this trainer holds it where it is:
    /// what something released now is due from.
    pub fn release_point(&self) -> u64 {
        self.slots.borrow()[self.index].credit.unwrap_or(0)
    }
}

impl Drop for Pacer {
    fn drop(&mut self) {
        self.slots
            .send_modify(|slots| slots[self.index].done = true);
    }
}

/// A trainer's end of the recorder's feed: unpaced it takes whatever has arrived; paced it
/// takes, before its `k`-th update, exactly the first `start + floor(k * per_update)`
/// transitions (holding the flight to that), however early or late it asks.
#[derive(Debug)]
pub struct Feed {
    incoming: Receiver<Transition>,
    /// Arrived, not yet taken (paced: so that the channel never fills and drops one).
    waiting: VecDeque<Transition>,
    taken: u64,
    /// Disconnected: the flight has ended, and nothing more will come.
    ended: bool,
    pacing: Option<Pacing>,
    /// Counts each look while waiting, for a watchdog.
    turns: Arc<AtomicU64>,
}

#[derive(Debug)]
struct Pacing {
    pacer: Pacer,
    /// Transitions each update is due.
    per_update: f64,
    /// Taken before the first update, and updates begun since.
    start: Option<(u64, u64)>,
}

impl Feed {
    /// Takes what has arrived before each update.
    pub fn unpaced(incoming: Receiver<Transition>) -> Self {
        Self {
            incoming,
            waiting: VecDeque::new(),
            taken: 0,
            ended: false,
            pacing: None,
            turns: Arc::default(),
        }
    }

    /// Takes `per_update` transitions an update, holding the flight through `pacer`.
    pub fn paced(incoming: Receiver<Transition>, pacer: Pacer, per_update: f64) -> Self {
        Self {
            pacing: Some(Pacing {
                pacer,
                per_update,
                start: None,
            }),
            ..Self::unpaced(incoming)
        }
    }

    /// Counts every look while waiting on `turns` (a watchdog's).
    pub fn with_turns(self, turns: Arc<AtomicU64>) -> Self {
        Self { turns, ..self }
    }

    /// Transitions taken into a buffer so far.
    pub fn taken(&self) -> u64 {
        self.taken
    }

    /// The pacer, when paced.
    pub fn pacer(&self) -> Option<&Pacer> {
        self.pacing.as_ref().map(|p| &p.pacer)
    }

    /// What a release made now is due from: [`Pacer::release_point`], paced; unpaced, at
    /// once (0).
    pub fn release_point(&self) -> u64 {
        self.pacer().map_or(0, Pacer::release_point)
    }

    /// Moves what has arrived into the waiting queue, without blocking.
    pub fn drain(&mut self) {
        loop {
            match self.incoming.try_recv() {
                Ok(t) => self.waiting.push_back(t),
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => {
                    self.ended = true;
                    return;
                }
            }
        }
    }

    /// Takes into `buffer` until this feed has taken `count` (holding the flight to it
    /// when paced), waiting for what has not arrived. Returns early, with what there is,
    /// when the flight ends or `stop` is cancelled.
    pub fn take_to(&mut self, buffer: &mut ReplayBuffer, count: u64, stop: &CancellationToken) {
        if let Some(pacing) = &self.pacing {
            pacing.pacer.hold(count);
        }
        while self.taken < count {
            if let Some(t) = self.waiting.pop_front() {
                push(buffer, t);
                self.taken += 1;
                continue;
            }
            if self.ended || stop.is_cancelled() {
                return;
            }
            self.turns.fetch_add(1, Ordering::Relaxed);
            match self.incoming.recv_timeout(POLL) {
                Ok(t) => self.waiting.push_back(t),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => self.ended = true,
            }
        }
        self.drain();
    }

    /// Takes what the next update is due: unpaced, all that has arrived; paced, up to the
    /// update's count.
    pub fn next_update(&mut self, buffer: &mut ReplayBuffer, stop: &CancellationToken) {
        let Some(pacing) = &mut self.pacing else {
            self.drain();
            while let Some(t) = self.waiting.pop_front() {
                push(buffer, t);
                self.taken += 1;
            }
            return;
        };
        let (start, begun) = *pacing.start.get_or_insert((self.taken, 0));
        let count = start + (begun as f64 * pacing.per_update).floor() as u64;
        pacing.start = Some((start, begun + 1));
        self.take_to(buffer, count, stop);
    }
}

/// Only finite transitions are ever fed to a trainer (the recorder writes no others), so
/// the buffer cannot refuse one; if it ever did, the transition is skipped, not trained on.
pub fn push(buffer: &mut ReplayBuffer, transition: Transition) {
    if let Err(error) = buffer.push(transition) {
        tracing::warn!(%error, "a transition fed to a trainer was skipped");
    }
}

/// What a trainer has released to the flight, each with the count of recorded
/// transitions from which the flight may use it (0: at once).
#[derive(Debug)]
pub struct Releases<T>(Vec<(u64, Arc<T>)>);

impl<T> Default for Releases<T> {
    fn default() -> Self {
        Self(Vec::new())
    }
}

impl<T> Releases<T> {
    /// One release, usable at once.
    pub fn at_once(value: Arc<T>) -> Self {
        Self(vec![(0, value)])
    }

    /// Adds `value`, due once `from` transitions are recorded.
    pub fn push(&mut self, from: u64, value: Arc<T>) {
        self.0.push((from, value));
    }

    /// The newest release due with `recorded` transitions recorded.
    pub fn due(&self, recorded: u64) -> Option<&Arc<T>> {
        self.0
            .iter()
            .rev()
            .find(|(from, _)| *from <= recorded)
            .map(|(_, value)| value)
    }
}

#[cfg(test)]
mod tests;
