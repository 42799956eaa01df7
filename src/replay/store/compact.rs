//! Rewriting the replay within its budget ([`crate::replay::compaction`] says what stays),
//! beside the file being appended to, so that recording never waits for it.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use super::transition::TRANSITION_V2_BYTES;
use super::{FILE_MAGIC, FORMAT_VERSION, Record, ReplayWriter, StoreError, scan};
use crate::replay::compaction::{Chunker, keep};

/// A transition record of this format: header, payload, checksum \[bytes].
pub const TRANSITION_RECORD_BYTES: u64 = 9 + TRANSITION_V2_BYTES as u64 + 3 + 8;

/// A compacted copy of the replay, not yet in its place.
#[derive(Debug)]
pub struct Compacted {
    /// Where the copy is (`replay.bin.compacting`).
    pub path: PathBuf,
    /// What of the replay it stands for: the bytes before this offset.
    pub up_to: u64,
    pub kept: usize,
    pub dropped: usize,
    /// Damaged stretches of the replay that the copy leaves out (they held no good record).
    pub damage_left_out: usize,
}

/// Writes beside `path` a replay that holds every interrupt of its first `up_to` bytes and
/// the transitions [`keep`] keeps of them within `budget_bytes`, and syncs it. `path` is
/// only read: [`ReplayWriter::swap_in`] puts the copy in its place with what was appended
/// meanwhile.
///
/// # Errors
/// [`StoreError`] if the replay cannot be read or the copy cannot be written (the copy is
/// removed then).
pub fn compact(path: &Path, up_to: u64, budget_bytes: u64) -> Result<Compacted, StoreError> {
    let mut chunker = Chunker::default();
    let mut interrupt_bytes = 0;
    scan(path, 0, |found| {
        if found.offset < up_to {
            match &found.record {
                Record::Transition(t) => {
                    chunker.add(t);
                }
                Record::Interrupt(_) => interrupt_bytes += found.bytes.len() as u64,
            }
        }
    })?;
    let chunks = chunker.finish();
    let room = budget_bytes.saturating_sub(12 + interrupt_bytes) / TRANSITION_RECORD_BYTES;
    let kept = keep(&chunks, usize::try_from(room).unwrap_or(usize::MAX));
    let copy = path.with_extension("bin.compacting");
    let written = write_kept(path, &copy, up_to, &kept);
    match written {
        Ok((kept, dropped, damage_left_out)) => Ok(Compacted {
            path: copy,
            up_to,
            kept,
            dropped,
            damage_left_out,
        }),
        Err(error) => {
            let _ = std::fs::remove_file(&copy);
            Err(error)
        }
    }
}

/// The second pass: the records of `path` before `up_to` whose chunk is `kept`, into
/// `copy`. Returns the transitions kept and dropped, and the damage left out.
fn write_kept(
    path: &Path,
    copy: &Path,
    up_to: u64,
    kept: &[bool],
) -> Result<(usize, usize, usize), StoreError> {
    let io_error = |cause| StoreError::Io {
        path: copy.to_owned(),
        cause,
    };
    let mut out = BufWriter::new(File::create(copy).map_err(io_error)?);
    out.write_all(FILE_MAGIC)
        .and_then(|()| out.write_all(&FORMAT_VERSION.to_le_bytes()))
        .map_err(io_error)?;
    let mut chunker = Chunker::default();
    let (mut kept_count, mut dropped) = (0, 0);
    let mut failed: Option<io::Error> = None;
    let scanned = scan(path, 0, |found| {
        if found.offset >= up_to || failed.is_some() {
            return;
        }
        let keep = match &found.record {
            Record::Transition(t) => {
                let keep = kept.get(chunker.add(t)).copied().unwrap_or(true);
                kept_count += usize::from(keep);
                dropped += usize::from(!keep);
                keep
            }
            Record::Interrupt(_) => true,
        };
        if keep && let Err(error) = out.write_all(found.bytes) {
            failed = Some(error);
        }
    })?;
    if let Some(error) = failed {
        return Err(io_error(error));
    }
    let file = out.into_inner().map_err(|e| io_error(e.into_error()))?;
    file.sync_all().map_err(io_error)?;
    let damage = scanned.damaged.iter().filter(|d| d.offset < up_to).count();
    Ok((kept_count, dropped, damage))
}

impl ReplayWriter {
    /// Puts `compacted` in the replay's place, with everything appended since it was made,
    /// and appends to it from now on. On failure the replay is as it was and the copy is
    /// removed.
    ///
    /// # Errors
    /// [`StoreError::Io`] if the copy cannot be completed or renamed.
    pub fn swap_in(&mut self, compacted: &Compacted) -> Result<(), StoreError> {
        self.flush()?;
        let swapped = (|| {
            let mut copy = OpenOptions::new().append(true).open(&compacted.path)?;
            let mut replay = File::open(&self.path)?;
            replay.seek(io::SeekFrom::Start(compacted.up_to))?;
            io::copy(&mut replay, &mut copy)?;
            copy.sync_all()?;
            std::fs::rename(&compacted.path, &self.path)?;
            let dir = match self.path.parent() {
                Some(dir) if !dir.as_os_str().is_empty() => dir,
                _ => Path::new("."),
            };
            File::open(dir)?.sync_all()?;
            Ok::<_, io::Error>(copy)
        })();
        match swapped {
            Ok(copy) => {
                self.bytes = copy.metadata().map_or(self.bytes, |m| m.len());
                self.out = BufWriter::new(copy);
                Ok(())
            }
            Err(cause) => {
                let _ = std::fs::remove_file(&compacted.path);
                Err(StoreError::Io {
                    path: self.path.clone(),
                    cause,
                })
            }
        }
    }
}
