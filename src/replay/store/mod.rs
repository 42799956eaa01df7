//! The replay on disk: an append-only file of checksummed records.
//!
//! Why a store of its own rather than rebuilding from the tlog: the tlog keeps every byte
//! of the link (the truth of what was said), but a transition also carries what only the
//! daemon knows (the grid, the source, the segment and interrupt boundaries). Records are
//! `magic | kind | length | payload | FNV-1a 64 of kind+length+payload`, flushed to the OS
//! at least once a second, so a `kill -9` loses at most the last second. On open, reading
//! stops at the first record that is short or fails its checksum; that tail is reported
//! and cut before anything is appended, so it is never read as data.

use crate::safety::supervisor::{Cause, Interrupt};
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::{Source, Transition};

const FILE_MAGIC: &[u8; 8] = b"FALCONRB";
/// Version 2 added typed interrupts (record kind 3). A version-1 file is read as it is and
/// marked version 2 before anything is appended to it, so that a first release refuses
/// the file (naming the version) instead of reading a kind it does not know as a torn
/// tail and cutting it off.
const FORMAT_VERSION: u32 = 2;
const RECORD_MAGIC: u32 = 0xFA1C_0DE5;
const KIND_TRANSITION: u8 = 1;
/// An interrupt whose cause is text (what the first releases wrote); read, never written.
const KIND_INTERRUPT_TEXT: u8 = 2;
/// An interrupt: vehicle time, then its typed cause as JSON (`{"cause": "tilt", ...}`).
const KIND_INTERRUPT: u8 = 3;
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
    /// Bytes of the file that held good records.
    pub valid_bytes: u64,
    /// Bytes after the last good record (a write cut short); 0 for a clean file.
    pub corrupt_tail_bytes: u64,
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

fn encode_transition(t: &Transition) -> Vec<u8> {
    let mut out = Vec::with_capacity(160);
    for v in [t.time_s]
        .iter()
        .chain(&t.state)
        .chain(&t.action)
        .chain([t.dt_s].iter())
    {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.push(t.source.code());
    out.extend_from_slice(&t.segment.to_le_bytes());
    out
}

fn decode_transition(payload: &[u8]) -> Option<Transition> {
    if payload.len() != 18 * 8 + 1 + 4 {
        return None;
    }
    let f = |i: usize| f64::from_le_bytes(payload[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
    let mut state = [0.0; 12];
    let mut action = [0.0; 4];
    for (i, s) in state.iter_mut().enumerate() {
        *s = f(1 + i);
    }
    for (i, a) in action.iter_mut().enumerate() {
        *a = f(13 + i);
    }
    let source = Source::from_code(payload[144])?;
    let segment = u32::from_le_bytes(payload[145..149].try_into().expect("4 bytes"));
    Some(Transition {
        time_s: f(0),
        state,
        action,
        dt_s: f(17),
        source,
        segment,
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

/// Reads `path`, stopping at the first bad record.
///
/// # Errors
/// [`StoreError`] if the file cannot be read or is not a replay of this format.
pub fn load(path: &Path) -> Result<Loaded, StoreError> {
    let io_error = |source| StoreError::Io {
        path: path.to_owned(),
        cause: source,
    };
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_error)?;
    if bytes.len() < 12 || &bytes[..8] != FILE_MAGIC {
        return Err(StoreError::NotAReplay {
            path: path.to_owned(),
            magic: "FALCONRB",
        });
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if !(1..=FORMAT_VERSION).contains(&version) {
        return Err(StoreError::Version {
            path: path.to_owned(),
            found: version,
        });
    }
    let mut loaded = Loaded::default();
    let mut at = 12;
    while let Some(head) = bytes.get(at..at + 9) {
        if u32::from_le_bytes(head[..4].try_into().expect("4 bytes")) != RECORD_MAGIC {
            break;
        }
        let kind = head[4];
        let len = u32::from_le_bytes(head[5..9].try_into().expect("4 bytes"));
        if len > MAX_PAYLOAD {
            break;
        }
        let end = at + 9 + len as usize;
        let Some(sum) = bytes.get(end..end + 8) else {
            break;
        };
        if fnv1a(&bytes[at + 4..end]) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
            break;
        }
        let payload = &bytes[at + 9..end];
        match kind {
            KIND_TRANSITION => match decode_transition(payload) {
                Some(t) => loaded.transitions.push(t),
                None => break,
            },
            KIND_INTERRUPT | KIND_INTERRUPT_TEXT if payload.len() >= 8 => {
                let time_s = f64::from_le_bytes(payload[..8].try_into().expect("8 bytes"));
                let text = String::from_utf8_lossy(&payload[8..]).into_owned();
                let cause = match kind {
                    KIND_INTERRUPT => match serde_json::from_str(&text) {
                        Ok(cause) => cause,
                        Err(_) => break,
                    },
                    _ => Cause::Described { text },
                };
                loaded.interrupts.push(Interrupt { time_s, cause });
            }
            _ => break,
        }
        at = end + 8;
    }
    loaded.valid_bytes = at as u64;
    loaded.corrupt_tail_bytes = (bytes.len() - at) as u64;
    Ok(loaded)
}

/// Appends to a replay file.
#[derive(Debug)]
pub struct ReplayWriter {
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
}

impl ReplayWriter {
    /// The file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Opens `path` for appending, creating it if needed. What it already holds is loaded
    /// and returned; a corrupt tail is cut off first (and reported in the returned value).
    ///
    /// # Errors
    /// [`StoreError`] for I/O failures or a file that is not a replay.
    pub fn open(path: &Path) -> Result<(Self, Loaded), StoreError> {
        let io_error = |source| StoreError::Io {
            path: path.to_owned(),
            cause: source,
        };
        let loaded = if path.exists() && std::fs::metadata(path).map_err(io_error)?.len() > 0 {
            load(path)?
        } else {
            let mut file = File::create(path).map_err(io_error)?;
            file.write_all(FILE_MAGIC)
                .and_then(|()| file.write_all(&FORMAT_VERSION.to_le_bytes()))
                .map_err(io_error)?;
            Loaded {
                valid_bytes: 12,
                ..Loaded::default()
            }
        };
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io_error)?;
        if loaded.corrupt_tail_bytes > 0 {
            tracing::warn!(path = %path.display(), bytes = loaded.corrupt_tail_bytes, "replay had a torn tail (a write cut short); cutting it off");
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
            },
            loaded,
        ))
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), StoreError> {
        self.out.write_all(bytes).map_err(|source| StoreError::Io {
            path: self.path.clone(),
            cause: source,
        })?;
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
