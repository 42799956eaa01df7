//! The in-memory ring and its sampler.

use std::collections::VecDeque;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::Transition;
use super::stats::Normaliser;

/// A fixed-length run of consecutive transitions from one segment.
pub type Sequence = Vec<Transition>;

/// Share of each batch drawn from the newest data (DreamerV3's online queue).
const RECENT_FRACTION: f64 = 0.5;
/// "Newest" means starts within this many sequence lengths of the end.
const RECENT_WINDOW_SEQUENCES: usize = 4;
/// A step this much longer than the segment's period is a hole, even inside a segment.
const GAP_FACTOR: f64 = 1.5;

/// Why a transition was not stored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "transition at t = {0:.3} s has a non-finite value (a NaN from a model or a bad sample); it was not stored"
    )]
    NonFinite(f64),
}

/// Where a run of the replay begins and ends: the first and last transitions' segment and
/// vehicle time (what a trainer's buffer held, to find in the replay file again).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stretch {
    pub first: (u32, f64),
    pub last: (u32, f64),
}

impl Stretch {
    /// The transitions of `all` from this stretch's first to its last, or `None` when
    /// either is not there (the replay was replaced since).
    pub fn cut(&self, all: Vec<Transition>) -> Option<Vec<Transition>> {
        let at = |(segment, time_s): (u32, f64)| {
            all.iter()
                .position(|t| t.segment == segment && t.time_s == time_s)
        };
        let (first, last) = (at(self.first)?, at(self.last)?);
        (first <= last).then(|| all.into_iter().take(last + 1).skip(first).collect())
    }
}

/// Fixed-capacity ring of transitions; the oldest go first.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    capacity: usize,
    ring: VecDeque<Transition>,
    normaliser: Normaliser,
}

impl ReplayBuffer {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            ring: VecDeque::with_capacity(capacity.min(1 << 20)),
            normaliser: Normaliser::default(),
        }
    }

    /// A buffer holding `transitions` (the non-finite ones refused), with room for at
    /// least 65536 (an hour at 20 Hz) so that training can add to it.
    pub fn holding(transitions: Vec<Transition>) -> Self {
        let mut buffer = Self::new(transitions.len().max(1 << 16));
        for t in transitions {
            // A refusal is the buffer's own rule; the rest is kept.
            let _ = buffer.push(t);
        }
        buffer
    }

    pub fn len(&self) -> usize {
        self.ring.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = &Transition> {
        self.ring.iter()
    }

    /// Where what it holds begins and ends; `None` when empty.
    pub fn stretch(&self) -> Option<Stretch> {
        let key = |t: &Transition| (t.segment, t.time_s);
        Some(Stretch {
            first: key(self.ring.front()?),
            last: key(self.ring.back()?),
        })
    }

    /// Mean and spread of states (12) then actions (4) over everything ever pushed.
    pub fn normaliser(&self) -> &Normaliser {
        &self.normaliser
    }

    /// Stores `transition`, evicting the oldest when full.
    ///
    /// # Errors
    /// `ReplayError::NonFinite`: nothing non-finite is ever stored.
    pub fn push(&mut self, transition: Transition) -> Result<(), ReplayError> {
        if !transition.is_finite() {
            return Err(ReplayError::NonFinite(transition.time_s));
        }
        if self.ring.len() == self.capacity {
            self.ring.pop_front();
        }
        let mut values = transition.state.to_vec();
        values.extend_from_slice(&transition.action);
        self.normaliser.add(&values);
        self.ring.push_back(transition);
        Ok(())
    }

    /// Distinct segments held.
    pub fn segments(&self) -> usize {
        let mut count = 0;
        let mut last = None;
        for t in &self.ring {
            if last != Some(t.segment) {
                count += 1;
                last = Some(t.segment);
            }
        }
        count
    }

    /// Start indices of every window of `length` consecutive transitions that stays in one
    /// segment with no hole.
    fn valid_starts(&self, length: usize) -> Vec<usize> {
        let mut starts = Vec::new();
        if length == 0 || self.ring.len() < length {
            return starts;
        }
        // Length of the clean run ending at each index.
        let mut run = 0usize;
        for i in 0..self.ring.len() {
            let clean = i > 0 && {
                let (a, b) = (&self.ring[i - 1], &self.ring[i]);
                a.segment == b.segment && b.time_s - a.time_s <= GAP_FACTOR * a.dt_s
            };
            run = if clean { run + 1 } else { 1 };
            if run >= length {
                starts.push(i + 1 - length);
            }
        }
        starts
    }

    /// The earliest window of `length` consecutive transitions, if any.
    pub fn first_window(&self, length: usize) -> Option<Sequence> {
        let start = *self.valid_starts(length).first()?;
        Some(self.window_at(start, length))
    }

    /// Every window of `length` consecutive transitions (none crossing a segment or a
    /// hole), oldest first.
    pub fn windows(&self, length: usize) -> impl Iterator<Item = Sequence> + '_ {
        self.valid_starts(length)
            .into_iter()
            .map(move |start| self.window_at(start, length))
    }

    fn window_at(&self, start: usize, length: usize) -> Sequence {
        self.ring.range(start..start + length).copied().collect()
    }

    /// `batch` sequences of `length`, half uniform over all the data and half from the
    /// newest, never crossing a segment boundary or a hole. Fewer (or none) when the data
    /// does not hold that many windows.
    pub fn sample(&self, length: usize, batch: usize, rng: &mut ChaCha8Rng) -> Vec<Sequence> {
        self.sample_with(length, batch, RECENT_FRACTION, rng)
    }

    /// `batch` sequences of `length` from what this flight recorded at or after vehicle
    /// time `since_s` (the vehicle since it changed), or from the newest data while no
    /// window of that exists yet.
    pub fn sample_since(
        &self,
        length: usize,
        batch: usize,
        since_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Sequence> {
        let starts = self.valid_starts(length);
        // Newest first, back to the change: vehicle time runs forward within a flight.
        let after = starts
            .iter()
            .rev()
            .take_while(|&&start| self.ring[start].time_s >= since_s)
            .count();
        let from = if after > 0 {
            starts.len() - after
        } else {
            starts
                .len()
                .saturating_sub(RECENT_WINDOW_SEQUENCES * length)
        };
        let pool = &starts[from..];
        if pool.is_empty() {
            return Vec::new();
        }
        (0..batch).map(|_| self.draw(pool, length, rng)).collect()
    }

    /// A window of `length` from a start drawn uniformly from `pool` (not empty).
    fn draw(&self, pool: &[usize], length: usize, rng: &mut ChaCha8Rng) -> Sequence {
        let start = pool[rng.random_range(0..pool.len())];
        self.ring.range(start..start + length).copied().collect()
    }

    /// As [`ReplayBuffer::sample`], uniform over all the data (what an evaluation wants).
    pub fn sample_uniform(
        &self,
        length: usize,
        batch: usize,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Sequence> {
        self.sample_with(length, batch, 0.0, rng)
    }

    fn sample_with(
        &self,
        length: usize,
        batch: usize,
        recent_fraction: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Sequence> {
        let starts = self.valid_starts(length);
        if starts.is_empty() {
            return Vec::new();
        }
        let recent_from = starts
            .len()
            .saturating_sub(RECENT_WINDOW_SEQUENCES * length);
        let recent = (batch as f64 * recent_fraction).round() as usize;
        (0..batch)
            .map(|k| {
                let pool = if k < recent {
                    &starts[recent_from..]
                } else {
                    &starts[..]
                };
                self.draw(pool, length, rng)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::Source;
    use rand::SeedableRng;

    fn transition(i: usize, segment: u32) -> Transition {
        Transition {
            time_s: i as f64 * 0.05,
            state: [i as f64; 12],
            action: [0.0, 0.0, 0.0, 0.5],
            dt_s: 0.05,
            source: Source::Chirp,
            segment,
            measured: crate::telemetry::Measured::ALL,
            saturated: false,
        }
    }

    #[test]
    fn a_full_ring_s_stretch_cuts_what_it_holds_out_of_the_whole_replay() {
        let replay: Vec<Transition> = (0..300).map(|i| transition(i, (i / 100) as u32)).collect();
        // A ring of 120 fed the first 250: it holds 130..250.
        let mut buffer = ReplayBuffer::new(120);
        for t in &replay[..250] {
            buffer.push(*t).unwrap();
        }
        let stretch = buffer.stretch().unwrap();
        let cut = stretch.cut(replay.clone()).unwrap();
        assert_eq!(cut, buffer.iter().copied().collect::<Vec<_>>());
        assert_eq!((cut[0].state[0], cut.len()), (130.0, 120));
        // A replay without those transitions (replaced since) has no such stretch.
        assert_eq!(stretch.cut(replay[..200].to_vec()), None);
        assert_eq!(ReplayBuffer::new(10).stretch(), None);
    }

    #[test]
    fn since_a_change_only_what_was_recorded_after_it_is_drawn() {
        let mut buffer = ReplayBuffer::new(1000);
        for i in 0..400 {
            buffer.push(transition(i, 0)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // From t = 15 s: transitions 300.. start every window drawn.
        let drawn = buffer.sample_since(10, 64, 15.0, &mut rng);
        assert_eq!(drawn.len(), 64);
        assert!(drawn.iter().all(|s| s[0].time_s >= 15.0 - 1e-9));
        assert!(drawn.iter().any(|s| s[0].time_s < 16.0));
        // Too soon after the change for a window: the newest data.
        let soon = buffer.sample_since(10, 64, 19.8, &mut rng);
        assert_eq!(soon.len(), 64);
        let newest = 400 - 4 * 10 - 10;
        assert!(
            soon.iter()
                .all(|s| s[0].time_s >= newest as f64 * 0.05 - 1e-9)
        );
    }

    #[test]
    fn sequences_never_cross_segments_or_holes() {
        let mut buffer = ReplayBuffer::new(1000);
        for i in 0..300 {
            // Segments change at 100 and 200; a hole (missing 150..155) inside segment 1.
            if (150..155).contains(&i) {
                continue;
            }
            buffer.push(transition(i, (i / 100) as u32)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let sequences = buffer.sample(20, 200, &mut rng);
        assert_eq!(sequences.len(), 200);
        for s in &sequences {
            assert_eq!(s.len(), 20);
            assert!(s.iter().all(|t| t.segment == s[0].segment));
            for pair in s.windows(2) {
                assert!(
                    (pair[1].time_s - pair[0].time_s - 0.05).abs() < 1e-9,
                    "hole crossed"
                );
            }
        }
        assert_eq!(buffer.segments(), 3);
    }

    #[test]
    fn half_the_batch_comes_from_the_newest_data() {
        let mut buffer = ReplayBuffer::new(10_000);
        for i in 0..5000 {
            buffer.push(transition(i, 0)).unwrap();
        }
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let sequences = buffer.sample(10, 100, &mut rng);
        let newest = sequences.iter().filter(|s| s[0].state[0] >= 4950.0).count();
        assert!(newest >= 50, "{newest} of 100 from the newest windows");
    }

    #[test]
    fn the_ring_keeps_only_the_newest_and_refuses_nan() {
        let mut buffer = ReplayBuffer::new(10);
        for i in 0..25 {
            buffer.push(transition(i, 0)).unwrap();
        }
        assert_eq!(buffer.len(), 10);
        assert_eq!(buffer.iter().next().unwrap().state[0], 15.0);
        let mut bad = transition(30, 0);
        bad.action[3] = f64::NAN;
        assert!(matches!(buffer.push(bad), Err(ReplayError::NonFinite(_))));
        assert_eq!(buffer.len(), 10);
        assert_eq!(buffer.normaliser().count, 25);
    }

    #[test]
    fn too_little_data_gives_no_sequences_rather_than_short_ones() {
        let mut buffer = ReplayBuffer::new(100);
        for i in 0..5 {
            buffer.push(transition(i, 0)).unwrap();
        }
        assert!(
            buffer
                .sample(10, 4, &mut ChaCha8Rng::seed_from_u64(0))
                .is_empty()
        );
    }
}
