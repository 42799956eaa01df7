//! What the replay keeps when it is over its budget, pure: coverage first.
//!
//! Flight is kept or dropped in chunks of a few seconds, each counted in the speed x tilt
//! cell most of it was flown in; a dropped chunk leaves a time gap that the sampler treats
//! as a hole, so no training window spans it. The held-out share ([`held_out`]) is what
//! new models are judged on: it is kept whole while it fits in half the budget, and only
//! beyond that loses its oldest. Of the rest, the cells least flown keep everything and
//! the over-flown ones lose their oldest chunks, down to one cap common to all cells
//! (water filling): hovering for a month never pushes out the one fast turn.

use super::Transition;
use super::stats::{SPEED_BINS_M_S, TILT_BINS_DEG, cell};

/// A chunk's most transitions (5 s at 20 Hz).
pub const CHUNK: usize = 100;
const CELLS: usize = SPEED_BINS_M_S.len() * TILT_BINS_DEG.len();
const HELD_OUT_BLOCK_S: f64 = 20.0;
const HELD_OUT_EVERY: i64 = 5;

/// Whether `t` is in the held-out share: every fifth 20 s block of vehicle time. By time
/// rather than by place in the file, so that compaction, which drops transitions, never
/// moves one into or out of it; 20 s holds the longest training window many times over.
pub fn held_out(t: &Transition) -> bool {
    ((t.time_s / HELD_OUT_BLOCK_S).floor() as i64).rem_euclid(HELD_OUT_EVERY) == HELD_OUT_EVERY - 1
}

/// A run of consecutive transitions kept or dropped together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Chunk {
    /// The speed x tilt cell most of it was flown in (speed bin x 6 + tilt bin).
    pub cell: usize,
    pub held_out: bool,
    pub transitions: usize,
}

/// The chunk being filled.
#[derive(Debug)]
struct Open {
    segment: u32,
    held_out: bool,
    /// When the next transition is due \[s], and the latest it may come.
    due_by_s: f64,
    transitions: usize,
    cells: [u32; CELLS],
}

/// Cuts transitions, fed in recorded order, into chunks: at most [`CHUNK`] long, each in
/// one segment, one side of the held-out line, and without a gap. The same transitions
/// fed again give the same chunks, so a second pass over a file finds each one's chunk.
#[derive(Debug, Default)]
pub struct Chunker {
    chunks: Vec<Chunk>,
    open: Option<Open>,
}

impl Chunker {
    /// Adds `t` and returns the index of its chunk.
    pub fn add(&mut self, t: &Transition) -> usize {
        let held = held_out(t);
        let continues = self.open.as_ref().is_some_and(|open| {
            open.transitions < CHUNK
                && open.segment == t.segment
                && open.held_out == held
                && t.time_s <= open.due_by_s
        });
        if !continues {
            self.close();
            self.open = Some(Open {
                segment: t.segment,
                held_out: held,
                due_by_s: 0.0,
                transitions: 0,
                cells: [0; CELLS],
            });
        }
        let open = self.open.as_mut().expect("opened");
        let (speed, tilt) = cell(t);
        open.cells[speed * TILT_BINS_DEG.len() + tilt] += 1;
        open.transitions += 1;
        open.due_by_s = t.time_s + 1.5 * t.dt_s;
        self.chunks.len()
    }

    fn close(&mut self) {
        if let Some(open) = self.open.take() {
            let cell = (0..CELLS)
                .max_by_key(|&c| (open.cells[c], std::cmp::Reverse(c)))
                .expect("cells");
            self.chunks.push(Chunk {
                cell,
                held_out: open.held_out,
                transitions: open.transitions,
            });
        }
    }

    pub fn finish(mut self) -> Vec<Chunk> {
        self.close();
        self.chunks
    }
}

/// Which of `chunks` (recorded order) to keep so that at most `budget` transitions remain:
/// see the module's rules. Everything is kept when it fits.
pub fn keep(chunks: &[Chunk], budget: usize) -> Vec<bool> {
    let mut kept = vec![true; chunks.len()];
    if chunks.iter().map(|c| c.transitions).sum::<usize>() <= budget {
        return kept;
    }
    let newest_first = |held: bool| -> Vec<usize> {
        (0..chunks.len())
            .rev()
            .filter(|&i| chunks[i].held_out == held)
            .collect()
    };
    let held = keep_newest(chunks, &newest_first(true), budget / 2, &mut kept);
    let mut cells = vec![Vec::new(); CELLS];
    for i in newest_first(false) {
        cells[chunks[i].cell].push(i);
    }
    let room = budget - held;
    let fits = |cap: usize| -> usize {
        cells
            .iter()
            .map(|ids| newest_within(chunks, ids, cap))
            .sum()
    };
    // The largest cap per cell whose total fits the room (what fits grows with the cap).
    let (mut low, mut high) = (0, room);
    while low < high {
        let cap = (low + high).div_ceil(2);
        if fits(cap) <= room {
            low = cap;
        } else {
            high = cap - 1;
        }
    }
    for ids in &cells {
        keep_newest(chunks, ids, low, &mut kept);
    }
    kept
}

/// Transitions in the newest of `ids` (newest first) that fit within `cap`, stopping at
/// the first that does not.
fn newest_within(chunks: &[Chunk], ids: &[usize], cap: usize) -> usize {
    let mut sum = 0;
    for &i in ids {
        if sum + chunks[i].transitions > cap {
            break;
        }
        sum += chunks[i].transitions;
    }
    sum
}

/// Keeps the newest of `ids` within `cap` and drops the rest; returns what it kept.
fn keep_newest(chunks: &[Chunk], ids: &[usize], cap: usize, kept: &mut [bool]) -> usize {
    let within = newest_within(chunks, ids, cap);
    let mut sum = 0;
    for &i in ids {
        sum += chunks[i].transitions;
        kept[i] = sum <= within;
    }
    within
}

#[cfg(test)]
mod tests;
