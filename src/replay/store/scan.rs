//! Reading a replay file front to back in pieces of a mebibyte, so that a file of any
//! size costs no more memory than what the caller keeps of it.

use std::fs::File;
use std::io::{self, Read, Seek};
use std::path::Path;

use super::{
    Damage, FILE_MAGIC, FORMAT_VERSION, MAX_PAYLOAD, RECORD_MAGIC, Record, StoreError, decode,
    parse,
};

/// The longest record: header, the longest payload, checksum.
const MAX_RECORD: usize = 9 + MAX_PAYLOAD as usize + 8;
const PIECE: usize = 1 << 20;

/// One good record as it lies in the file.
#[derive(Debug)]
pub struct Found<'a> {
    pub record: Record,
    /// Where it starts in the file \[bytes].
    pub offset: u64,
    /// All of its bytes, header and checksum included.
    pub bytes: &'a [u8],
}

/// What a scan found besides the records.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scanned {
    /// Where the good records end (the end of the file when it ends in one).
    pub valid_bytes: u64,
    /// Bytes after the last good record; 0 for a clean file.
    pub corrupt_tail_bytes: u64,
    /// The tail is one record a write cut short (a crash, a `kill -9`, or a write still
    /// under way), not damage.
    pub torn_tail: bool,
    /// Stretches between good records that hold none: skipped.
    pub damaged: Vec<Damage>,
}

/// Bytes that hold no good record, while reading through them.
struct Bad {
    from: u64,
    records: u64,
    /// Its first bytes, enough for a record's header.
    head: Vec<u8>,
}

/// Hands every good record of `path` from byte `from` on (at least the header's end) to
/// `found`, in file order. A stretch that holds no good record between good ones is
/// damage: it is skipped and reported, and reading goes on at the next record whose
/// checksum holds. Only what follows the last good record is a tail.
///
/// # Errors
/// [`StoreError`] if the file cannot be read or is not a replay of this format.
pub fn scan(
    path: &Path,
    from: u64,
    mut found: impl FnMut(Found<'_>),
) -> Result<Scanned, StoreError> {
    let io_error = |cause| StoreError::Io {
        path: path.to_owned(),
        cause,
    };
    let mut file = File::open(path).map_err(io_error)?;
    let mut header = Vec::with_capacity(12);
    (&mut file)
        .take(12)
        .read_to_end(&mut header)
        .map_err(io_error)?;
    if header.len() < 12 || &header[..8] != FILE_MAGIC {
        return Err(StoreError::NotAReplay {
            path: path.to_owned(),
            magic: "FALCONRB",
        });
    }
    let version = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
    if !(1..=FORMAT_VERSION).contains(&version) {
        return Err(StoreError::Version {
            path: path.to_owned(),
            found: version,
        });
    }
    // The file offset of `piece[0]`.
    let mut base = from.max(12);
    file.seek(io::SeekFrom::Start(base)).map_err(io_error)?;
    let mut piece = Vec::with_capacity(PIECE + MAX_RECORD);
    let (mut at, mut ended) = (0, false);
    let mut scanned = Scanned::default();
    let mut bad: Option<Bad> = None;
    loop {
        if !ended && piece.len() - at < MAX_RECORD {
            piece.drain(..at);
            base += at as u64;
            at = 0;
            let want = (PIECE + MAX_RECORD - piece.len()) as u64;
            let read = (&mut file)
                .take(want)
                .read_to_end(&mut piece)
                .map_err(io_error)?;
            ended = (read as u64) < want;
        }
        if at >= piece.len() {
            break;
        }
        let good = parse(&piece, at)
            .and_then(|(kind, payload, next)| Some((decode(kind, payload)?, next)));
        match good {
            Some((record, next)) => {
                let offset = base + at as u64;
                if let Some(stretch) = bad.take() {
                    scanned.damaged.push(Damage {
                        offset: stretch.from,
                        bytes: offset - stretch.from,
                        records: stretch.records.max(1),
                    });
                }
                found(Found {
                    record,
                    offset,
                    bytes: &piece[at..next],
                });
                at = next;
            }
            // Resynchronise: the next good record may start at any byte.
            None => {
                let stretch = bad.get_or_insert_with(|| Bad {
                    from: base + at as u64,
                    records: 0,
                    head: piece[at..piece.len().min(at + 9)].to_vec(),
                });
                stretch.records += u64::from(piece[at..].starts_with(&RECORD_MAGIC.to_le_bytes()));
                at += 1;
            }
        }
    }
    let end = base + at as u64;
    match bad {
        Some(stretch) => {
            scanned.valid_bytes = stretch.from;
            scanned.corrupt_tail_bytes = end - stretch.from;
            scanned.torn_tail = is_torn(&stretch.head, scanned.corrupt_tail_bytes);
        }
        None => scanned.valid_bytes = end,
    }
    Ok(scanned)
}

/// Whether a tail of `len` bytes that begins with `head` (what follows the last good
/// record) is the start of one record that a write cut short, rather than damage: it is
/// shorter than the record its header declares.
fn is_torn(head: &[u8], len: u64) -> bool {
    let magic = RECORD_MAGIC.to_le_bytes();
    if len == 0 {
        return false;
    }
    if len < 9 {
        return magic.starts_with(&head[..head.len().min(4)]);
    }
    let declared = u32::from_le_bytes(head[5..9].try_into().expect("4 bytes"));
    head[..4] == magic && declared <= MAX_PAYLOAD && len < 9 + u64::from(declared) + 8
}
