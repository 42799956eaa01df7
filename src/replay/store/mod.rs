//! The replay on disk: an append-only file of checksummed records.
//!
//! Why a store of its own rather than rebuilding from the tlog: the tlog keeps every byte
//! of the link (the truth of what was said), but a transition also carries what only the
//! daemon knows (the grid, the source, the segment and interrupt boundaries). Records are
//! `magic | kind | length | payload | FNV-1a 64 of kind+length+payload`, flushed to the OS
//! at least once a second, so a `kill -9` loses at most the last second. A record that
//! fails its checksum is skipped and reported, and reading resumes at the next good one,
//! so one bad sector costs only the records on it. Only what follows the last good record
//! is cut before anything is appended, and then only after it was copied aside unless it
//! is plainly one record a write cut short: nothing good is ever destroyed.

use crate::safety::supervisor::{Cause, Interrupt};
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::Transition;

/// The first bytes of a replay file.
pub const FILE_MAGIC: &[u8; 8] = b"FALCONRB";
/// Version 2 added typed interrupts (record kind 3); version 3 marks at the end of each
/// transition (what was not measured, and saturation). An older file is read as it
/// is (its transitions fully measured, unsaturated) and marked with this version before
/// anything is appended to it, so that an older release refuses the file (naming the
/// version) instead of reading records it does not know as a torn tail and cutting them
/// off.
const FORMAT_VERSION: u32 = 3;
const RECORD_MAGIC: u32 = 0xFA1C_0DE5;
const KIND_TRANSITION: u8 = 1;
/// An interrupt whose cause is text (what the first releases wrote); read, never written.
const KIND_INTERRUPT_TEXT: u8 = 2;
/// An interrupt: vehicle time, then its typed cause as JSON (`{"cause": "tilt", ...}`).
const KIND_INTERRUPT: u8 = 3;
mod compact;
mod scan;
mod transition;
pub use compact::{Compacted, TRANSITION_RECORD_BYTES, compact};
pub use scan::{Found, Scanned, scan};
use transition::{decode_transition, encode_transition};

const FLUSH_EVERY: Duration = Duration::from_secs(1);
/// No record is anywhere near this long; a longer length field is corruption.
const MAX_PAYLOAD: u32 = 4096;

/// The replay file inside a data directory.
pub const REPLAY_FILE: &str = "replay.bin";

/// Everything a replay file held.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Loaded {
    pub transitions: Vec<Transition>,
    pub interrupts: Vec<Interrupt>,
    /// Where the good records end: the file up to here is kept.
    pub valid_bytes: u64,
    /// Bytes after the last good record; 0 for a clean file.
    pub corrupt_tail_bytes: u64,
    /// The tail is one record a write cut short (a crash, a `kill -9`), not damage.
    pub torn_tail: bool,
    /// Stretches between good records that hold none: skipped, left in the file.
    pub damaged: Vec<Damage>,
}

/// Bytes between good records that hold no good record: a bad sector, a flipped bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Damage {
    /// Where it starts in the file \[bytes].
    pub offset: u64,
    pub bytes: u64,
    /// Records that began in it (by their start marker; at least one).
    pub records: u64,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} damaged bytes at offset {} ({} record{} skipped)",
            self.bytes,
            self.offset,
            self.records,
            if self.records == 1 { "" } else { "s" }
        )
    }
}

impl Loaded {
    /// The segment id that follows everything held, so appended data never joins an old
    /// segment.
    pub fn next_segment(&self) -> u32 {
        self.transitions
            .iter()
            .map(|t| t.segment + 1)
            .max()
            .unwrap_or(0)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    // The io error is in the message, not chained as a source: `{:#}` would print it twice.
    #[error("cannot read or write the replay {path}: {cause}")]
    Io { path: PathBuf, cause: io::Error },
    #[error(
        "{path} is not a falcon-companion replay file (its first bytes are not {magic:?}); point --data-dir at the daemon's data directory"
    )]
    NotAReplay { path: PathBuf, magic: &'static str },
    #[error("the replay's compaction stopped on a bug (a panic); the replay is as it was")]
    Panicked,
    #[error(
        "{path} is replay format {found}; this build reads formats 1 to {FORMAT_VERSION} (a newer falcon-companion wrote it: upgrade to read it)"
    )]
    Version { path: PathBuf, found: u32 },
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, &b| {
        (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn record(kind: u8, payload: &[u8]) -> Vec<u8> {
    let mut body = vec![kind];
    body.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    body.extend_from_slice(payload);
    let mut out = RECORD_MAGIC.to_le_bytes().to_vec();
    out.extend_from_slice(&body);
    out.extend_from_slice(&fnv1a(&body).to_le_bytes());
    out
}

/// A complete record at `at` whose checksum holds: its kind, payload and where the next
/// record starts.
fn parse(bytes: &[u8], at: usize) -> Option<(u8, &[u8], usize)> {
    let head = bytes.get(at..at + 9)?;
    if u32::from_le_bytes(head[..4].try_into().expect("4 bytes")) != RECORD_MAGIC {
        return None;
    }
    let len = u32::from_le_bytes(head[5..9].try_into().expect("4 bytes"));
    if len > MAX_PAYLOAD {
        return None;
    }
    let end = at + 9 + len as usize;
    let sum = bytes.get(end..end + 8)?;
    (fnv1a(&bytes[at + 4..end]) == u64::from_le_bytes(sum.try_into().expect("8 bytes")))
        .then(|| (head[4], &bytes[at + 9..end], end + 8))
}

/// A record this build reads.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Transition(Transition),
    Interrupt(Interrupt),
}

/// A checksummed record's content (`None` for one that holds nothing this build reads).
fn decode(kind: u8, payload: &[u8]) -> Option<Record> {
    match kind {
        KIND_TRANSITION => decode_transition(payload).map(Record::Transition),
        KIND_INTERRUPT | KIND_INTERRUPT_TEXT if payload.len() >= 8 => {
            let time_s = f64::from_le_bytes(payload[..8].try_into().expect("8 bytes"));
            let text = String::from_utf8_lossy(&payload[8..]).into_owned();
            let cause = match kind {
                KIND_INTERRUPT => serde_json::from_str(&text).ok()?,
                _ => Cause::Described { text },
            };
            Some(Record::Interrupt(Interrupt { time_s, cause }))
        }
        _ => None,
    }
}

/// Reads all of `path` into memory ([`scan`] reads it piece by piece).
///
/// # Errors
/// [`StoreError`] if the file cannot be read or is not a replay of this format.
pub fn load(path: &Path) -> Result<Loaded, StoreError> {
    let mut loaded = Loaded::default();
    let scanned = scan(path, 0, |found| loaded.keep(found.record))?;
    loaded.set(scanned);
    Ok(loaded)
}

impl Loaded {
    fn keep(&mut self, record: Record) {
        match record {
            Record::Transition(t) => self.transitions.push(t),
            Record::Interrupt(i) => self.interrupts.push(i),
        }
    }

    /// What the scan found besides the records.
    pub fn scanned(&self) -> Scanned {
        Scanned {
            valid_bytes: self.valid_bytes,
            corrupt_tail_bytes: self.corrupt_tail_bytes,
            torn_tail: self.torn_tail,
            damaged: self.damaged.clone(),
        }
    }

    fn set(&mut self, scanned: Scanned) {
        self.valid_bytes = scanned.valid_bytes;
        self.corrupt_tail_bytes = scanned.corrupt_tail_bytes;
        self.torn_tail = scanned.torn_tail;
        self.damaged = scanned.damaged;
    }
}

/// Appends to a replay file.
#[derive(Debug)]
pub struct ReplayWriter {
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
    /// How long the file is with everything written (buffered or not) \[bytes].
    bytes: u64,
}

/// Copies the bytes of `path` from `from` on to `path.damaged-<unix seconds>` (a new file;
/// `-2`, `-3`, ... if that name is taken) and returns its path.
fn set_aside(path: &Path, from: u64) -> io::Result<PathBuf> {
    let mut source = File::open(path)?;
    io::Seek::seek(&mut source, io::SeekFrom::Start(from))?;
    let seconds = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = format!("{}.damaged-{seconds}", path.display());
    for attempt in 1.. {
        let aside = match attempt {
            1 => PathBuf::from(&base),
            n => PathBuf::from(format!("{base}-{n}")),
        };
        match OpenOptions::new().write(true).create_new(true).open(&aside) {
            Ok(mut copy) => {
                io::copy(&mut source, &mut copy)?;
                copy.sync_all()?;
                return Ok(aside);
            }
            Err(error) if error.kind() == io::ErrorKind::AlreadyExists => {}
            Err(error) => return Err(error),
        }
    }
    unreachable!("some name is free")
}

impl ReplayWriter {
    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// From now on every write reaches a full disk (`/dev/full`).
    #[cfg(test)]
    pub(crate) fn fill_the_disk(&mut self) {
        let full = OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .expect("/dev/full");
        self.out = BufWriter::new(full);
    }

    /// How long the file is with everything written so far \[bytes].
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Opens `path` for appending, creating it if needed. What it already holds is loaded
    /// and returned; damage between good records stays where it is (and is reported); a
    /// tail after the last good record is cut off first, copied aside first unless it is
    /// one record a write cut short (both reported in the returned value).
    ///
    /// # Errors
    /// [`StoreError`] for I/O failures or a file that is not a replay.
    pub fn open(path: &Path) -> Result<(Self, Loaded), StoreError> {
        let mut loaded = Loaded::default();
        let (writer, scanned) = Self::open_with(path, |record| loaded.keep(record))?;
        loaded.set(scanned);
        Ok((writer, loaded))
    }

    /// [`Self::open`], handing each record it holds to `found` instead of keeping them
    /// all: what a long history is opened with.
    ///
    /// # Errors
    /// [`StoreError`] for I/O failures or a file that is not a replay.
    pub fn open_with(
        path: &Path,
        mut found: impl FnMut(Record),
    ) -> Result<(Self, Scanned), StoreError> {
        let io_error = |source| StoreError::Io {
            path: path.to_owned(),
            cause: source,
        };
        let loaded = if path.exists() && std::fs::metadata(path).map_err(io_error)?.len() > 0 {
            scan(path, 0, |f| found(f.record))?
        } else {
            let mut file = File::create(path).map_err(io_error)?;
            file.write_all(FILE_MAGIC)
                .and_then(|()| file.write_all(&FORMAT_VERSION.to_le_bytes()))
                .map_err(io_error)?;
            Scanned {
                valid_bytes: 12,
                ..Scanned::default()
            }
        };
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io_error)?;
        for damage in &loaded.damaged {
            tracing::warn!(path = %path.display(), "replay: {damage}; the records around it are kept");
        }
        if loaded.corrupt_tail_bytes > 0 {
            if loaded.torn_tail {
                tracing::warn!(path = %path.display(), bytes = loaded.corrupt_tail_bytes, "replay had a torn tail (a write cut short); cutting it off");
            } else {
                let aside = set_aside(path, loaded.valid_bytes).map_err(io_error)?;
                tracing::warn!(path = %path.display(), bytes = loaded.corrupt_tail_bytes, copy = %aside.display(), "replay ended in damaged bytes; copied them aside before cutting them off");
            }
        }
        file.set_len(loaded.valid_bytes).map_err(io_error)?;
        std::io::Seek::seek(&mut &file, io::SeekFrom::Start(8)).map_err(io_error)?;
        (&file)
            .write_all(&FORMAT_VERSION.to_le_bytes())
            .map_err(io_error)?;
        let mut out = BufWriter::new(file);
        std::io::Seek::seek(out.get_mut(), io::SeekFrom::End(0)).map_err(io_error)?;
        Ok((
            Self {
                path: path.to_owned(),
                out,
                last_flush: Instant::now(),
                bytes: loaded.valid_bytes,
            },
            loaded,
        ))
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), StoreError> {
        self.out.write_all(bytes).map_err(|source| StoreError::Io {
            path: self.path.clone(),
            cause: source,
        })?;
        self.bytes += bytes.len() as u64;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// # Errors
    /// [`StoreError::Io`] if the write fails.
    pub fn append(&mut self, transition: &Transition) -> Result<(), StoreError> {
        self.write(&record(KIND_TRANSITION, &encode_transition(transition)))
    }

    /// # Errors
    /// [`StoreError::Io`] if the write fails.
    pub fn append_interrupt(&mut self, interrupt: &Interrupt) -> Result<(), StoreError> {
        let mut payload = interrupt.time_s.to_le_bytes().to_vec();
        let cause = serde_json::to_vec(&interrupt.cause).expect("a cause serialises to JSON");
        payload.extend_from_slice(&cause);
        self.write(&record(KIND_INTERRUPT, &payload))
    }

    /// Hands everything written to the OS (which keeps it through a process kill).
    ///
    /// # Errors
    /// [`StoreError::Io`] if the flush fails.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.last_flush = Instant::now();
        self.out.flush().map_err(|source| StoreError::Io {
            path: self.path.clone(),
            cause: source,
        })
    }
}

impl Drop for ReplayWriter {
    fn drop(&mut self) {
        if let Err(error) = self.out.flush() {
            tracing::error!(path = %self.path.display(), %error, "could not flush the replay");
        }
    }
}

#[cfg(test)]
mod tests;
