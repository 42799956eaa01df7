//! What the ground trainer reads of the replay and keeps between polls.

use std::collections::VecDeque;
use std::path::Path;

use super::HELD_S;
use crate::replay::{Transition, store};
use crate::service::Ledger;

/// What the ground trainer holds between polls: the books, where it has read the replay
/// to, and the newest flight the daemon flew. Nothing else of the history stays in
/// memory, however long it is.
pub(super) struct Books {
    pub ledger: Ledger,
    /// The replay file read (its inode: a compaction puts a new file in place), and the
    /// offset its good records were read to.
    pub read_to: Option<(u64, u64)>,
    /// The newest transitions the daemon flew, at most [`HELD_S`] of them.
    pub newest: VecDeque<Transition>,
    /// Whether new flight was counted since the flying model last predicted it.
    pub grown: bool,
}

impl Books {
    /// Reads what was appended to the replay since the last call (all of it again after a
    /// compaction); the books count only what they have not counted before.
    pub fn read_on(&mut self, replay: &Path) -> Result<(), store::StoreError> {
        let io_error = |cause| store::StoreError::Io {
            path: replay.to_owned(),
            cause,
        };
        let meta = match std::fs::metadata(replay) {
            Ok(meta) => meta,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(error) => return Err(io_error(error)),
        };
        let inode = std::os::unix::fs::MetadataExt::ino(&meta);
        let from = match self.read_to {
            Some((read, offset)) if read == inode && offset <= meta.len() => offset,
            _ => 0,
        };
        let most = (HELD_S * crate::telemetry::GRID_HZ) as usize;
        // The segment of the transition read last: an interrupt is keyed by it.
        let mut segment = self.ledger.counted.map_or(0, |c| c.segment);
        let scanned = store::scan(replay, from, |found| {
            let t = match found.record {
                store::Record::Transition(t) => t,
                store::Record::Interrupt(interrupt) => {
                    self.grown |= self.ledger.count_interrupt(&interrupt, segment);
                    return;
                }
            };
            segment = t.segment;
            self.grown |= self.ledger.count(&t);
            if t.source != crate::replay::Source::Pilot {
                if self.newest.len() == most {
                    self.newest.pop_front();
                }
                self.newest.push_back(t);
            }
        })?;
        self.read_to = Some((inode, scanned.valid_bytes));
        Ok(())
    }
}

/// Hands every transition of the replay at `path`, in recorded order, to `each`.
pub(super) fn from_replay(path: &Path, each: &mut dyn FnMut(&Transition)) -> anyhow::Result<()> {
    store::scan(path, 0, |found| {
        if let store::Record::Transition(t) = &found.record {
            each(t);
        }
    })?;
    Ok(())
}
