//! What a generation learns from and is judged on, chosen from a replay of any length
//! within a bounded memory. Pure: the replay is read through a function the caller gives.

use crate::replay::compaction::{Chunker, keep};
use crate::replay::{ReplayBuffer, Transition};

/// The most transitions a generation trains on (some 4 hours of flight, 48 MB): beyond
/// it the replay's flight is chosen by coverage, as compaction chooses.
pub const TRAINED_MOST: usize = 300_000;
/// The most held-out transitions a generation is judged on: the newest 20 minutes.
pub const JUDGED_MOST: usize = 24_000;

/// The flight a generation trains on and is judged on.
pub struct Gathered {
    pub seen: ReplayBuffer,
    pub held_out: ReplayBuffer,
}

/// Chooses, in two passes over `read` (which hands every transition of the replay to its
/// argument, in recorded order), what a generation trains on: the flight outside the
/// held-out share, within [`TRAINED_MOST`] transitions chosen by coverage as compaction
/// chooses; and what it is judged on: the newest [`JUDGED_MOST`] of the held-out share.
/// The memory it takes is bounded by those, not by the history.
///
/// # Errors
/// What `read` returned.
pub fn gather<E>(
    read: impl Fn(&mut dyn FnMut(&Transition)) -> Result<(), E>,
) -> Result<Gathered, E> {
    let mut chunker = Chunker::default();
    read(&mut |t| {
        chunker.add(t);
    })?;
    let chunks = chunker.finish();
    let (held, trained): (Vec<usize>, Vec<usize>) =
        (0..chunks.len()).partition(|&i| chunks[i].held_out);
    let kept_trained = keep(
        &trained.iter().map(|&i| chunks[i]).collect::<Vec<_>>(),
        TRAINED_MOST,
    );
    let mut chosen = vec![false; chunks.len()];
    for (&i, &kept) in trained.iter().zip(&kept_trained) {
        chosen[i] = kept;
    }
    let mut judged = 0;
    for &i in held.iter().rev() {
        judged += chunks[i].transitions;
        chosen[i] = judged <= JUDGED_MOST;
    }
    let of = |held: bool| -> usize {
        (0..chunks.len())
            .filter(|&i| chosen[i] && chunks[i].held_out == held)
            .map(|i| chunks[i].transitions)
            .sum()
    };
    let mut gathered = Gathered {
        seen: ReplayBuffer::new(of(false)),
        held_out: ReplayBuffer::new(of(true)),
    };
    let mut chunker = Chunker::default();
    read(&mut |t| {
        let i = chunker.add(t);
        if chosen.get(i).copied().unwrap_or(false) {
            let into = match chunks[i].held_out {
                true => &mut gathered.held_out,
                false => &mut gathered.seen,
            };
            // A refusal is the buffer's own rule (nothing non-finite); the rest is kept.
            let _ = into.push(*t);
        }
    })?;
    Ok(gathered)
}
