//! `.tlog` recording and reading, the format QGroundControl and MAVProxy write: each frame
//! preceded by its receive time as a big-endian u64 of microseconds since the Unix epoch.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A name for the tlog of a link opened at `now`, as QGroundControl and MAVProxy name
/// theirs by time: `link-2026-12-15_16-55-03.tlog` (UTC) in `dir`, or with `-2`, `-3`,
/// ... when a file of that name exists (two starts in one second).
pub fn fresh_path(dir: &Path, now: SystemTime) -> PathBuf {
    let (year, month, day, hour, minute, second) = utc(now);
    let stem = format!("link-{year:04}-{month:02}-{day:02}_{hour:02}-{minute:02}-{second:02}");
    let mut path = dir.join(format!("{stem}.tlog"));
    let mut n = 1;
    while path.exists() {
        n += 1;
        path = dir.join(format!("{stem}-{n}.tlog"));
    }
    path
}

/// `now` as people read it: `2026-12-15 16:55:03 UTC`.
pub fn utc_text(now: SystemTime) -> String {
    let (year, month, day, hour, minute, second) = utc(now);
    format!("{year:04}-{month:02}-{day:02} {hour:02}:{minute:02}:{second:02} UTC")
}

/// Year, month, day, hour, minute, second of `now` in UTC.
fn utc(now: SystemTime) -> (i64, u32, u32, u64, u64, u64) {
    let seconds = now.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, of_day) = (seconds / 86_400, seconds % 86_400);
    let (year, month, day) = civil_from_days(days as i64);
    (
        year,
        month,
        day,
        of_day / 3600,
        of_day / 60 % 60,
        of_day % 60,
    )
}

/// The proleptic Gregorian (year, month, day) of `days` since 1970-01-01 (Howard Hinnant's
/// `civil_from_days`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// Appends frames to a tlog, flushing at least once a second so a crash loses at most the
/// last second.
#[derive(Debug)]
pub struct TlogWriter {
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
    /// Rotate past this many bytes: the full file becomes `NAME.1.tlog`, `NAME.2.tlog`, ...
    max_bytes: Option<u64>,
    /// The daemon's tlogs in this one's directory together: past this the oldest go.
    total_max_bytes: Option<u64>,
    written: u64,
    rotations: u32,
}

const FLUSH_EVERY: Duration = Duration::from_secs(1);

impl TlogWriter {
    /// Creates (or truncates) `path`.
    ///
    /// # Errors
    /// The I/O error from creating the file.
    pub fn create(path: &Path) -> io::Result<Self> {
        let file = File::create(path)?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
            last_flush: Instant::now(),
            max_bytes: None,
            total_max_bytes: None,
            written: 0,
            rotations: 0,
        })
    }

    /// Creates `path`, which must not exist yet (nothing recorded is ever truncated), and
    /// rotates it once it passes `max_bytes`: the full file becomes `NAME.1.tlog`,
    /// `NAME.2.tlog`, ... (the next number no file has), and recording goes on at `path`.
    ///
    /// # Errors
    /// The I/O error from creating the file ([`io::ErrorKind::AlreadyExists`] if it exists).
    pub fn create_rotating(path: &Path, max_bytes: u64) -> io::Result<Self> {
        let file = OpenOptions::new().write(true).create_new(true).open(path)?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
            last_flush: Instant::now(),
            max_bytes: Some(max_bytes),
            total_max_bytes: None,
            written: 0,
            rotations: 0,
        })
    }

    /// Keeps the daemon's tlogs in this one's directory (`link-*.tlog`, rotated ones
    /// among them) within `max_bytes` together: now and at every rotation the oldest are
    /// deleted until the rest leave room for the one being written to grow to its
    /// rotation size.
    pub fn within_total(mut self, max_bytes: u64) -> Self {
        self.total_max_bytes = Some(max_bytes);
        self.prune();
        self
    }

    fn prune(&self) {
        let (Some(max), Some(dir)) = (self.total_max_bytes, self.path.parent()) else {
            return;
        };
        let room = self.max_bytes.unwrap_or(0);
        match prune(dir, max.saturating_sub(room), &self.path) {
            Ok(deleted) if !deleted.is_empty() => tracing::info!(
                deleted = deleted.len(),
                oldest = %deleted[0].display(),
                "the tlogs were over their total of {max} bytes: the oldest were deleted"
            ),
            Ok(_) => {}
            Err(error) => tracing::warn!(%error, dir = %dir.display(), "cannot prune the tlogs"),
        }
    }

    /// Where the `n`th rotated file goes.
    pub fn rotated_path(&self, n: u32) -> PathBuf {
        let stem = self
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.path.with_file_name(format!("{stem}.{n}.tlog"))
    }

    fn rotate(&mut self) -> io::Result<()> {
        self.out.flush()?;
        self.rotations += 1;
        while self.rotated_path(self.rotations).exists() {
            self.rotations += 1;
        }
        std::fs::rename(&self.path, self.rotated_path(self.rotations))?;
        self.out = BufWriter::new(
            OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&self.path)?,
        );
        self.written = 0;
        tracing::info!(path = %self.path.display(), rotated = self.rotations, "tlog rotated");
        self.prune();
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records one frame stamped with the present wall-clock time.
    ///
    /// # Errors
    /// The I/O error from writing.
    pub fn record(&mut self, frame: &[u8]) -> io::Result<()> {
        let stamp_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        if self
            .max_bytes
            .is_some_and(|max| self.written > 0 && self.written + 8 + frame.len() as u64 > max)
        {
            self.rotate()?;
        }
        self.out.write_all(&stamp_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.written += 8 + frame.len() as u64;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    /// # Errors
    /// The I/O error from flushing.
    pub fn flush(&mut self) -> io::Result<()> {
        self.last_flush = Instant::now();
        self.out.flush()
    }
}

impl Drop for TlogWriter {
    fn drop(&mut self) {
        if let Err(error) = self.out.flush() {
            tracing::error!(path = %self.path.display(), %error, "could not flush the tlog");
        }
    }
}

/// Deletes the oldest of the daemon's tlogs in `dir` (by modification time, then name)
/// until they take at most `max_bytes` together, never `current`; returns what it deleted.
///
/// # Errors
/// The I/O error from listing `dir` or deleting a file.
pub fn prune(dir: &Path, max_bytes: u64, current: &Path) -> io::Result<Vec<PathBuf>> {
    let mut tlogs = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with("link-") && name.ends_with(".tlog") {
            let meta = entry.metadata()?;
            tlogs.push((meta.modified()?, entry.path(), meta.len()));
        }
    }
    tlogs.sort();
    let mut total: u64 = tlogs.iter().map(|t| t.2).sum();
    let mut deleted = Vec::new();
    for (_, path, bytes) in tlogs {
        if total <= max_bytes {
            break;
        }
        if path != current {
            std::fs::remove_file(&path)?;
            total -= bytes;
            deleted.push(path);
        }
    }
    Ok(deleted)
}

/// One record of a tlog: the recorder's wall-clock stamp [us since the Unix epoch] and the
/// bytes of the one frame it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TlogRecord<'a> {
    pub stamp_us: u64,
    pub frame: &'a [u8],
}

/// A tlog's records, read by its own framing: an 8-byte stamp, then one MAVLink frame whose
/// length its header gives. Scanning the whole file for start markers instead would try
/// every 0xFD or 0xFE inside a stamp as a frame and report CRC failures a clean file does
/// not have. Where the framing breaks (a cut-off or corrupt record), the reader moves on
/// byte by byte to the next place a record can start and counts what it passed over.
#[derive(Debug, Clone)]
pub struct TlogRecords<'a> {
    bytes: &'a [u8],
    at: usize,
    skipped_bytes: u64,
}

const STAMP: usize = 8;

/// The length of the frame starting at `frame[0]`, if it starts with a MAVLink marker and
/// its header is there.
fn frame_len(frame: &[u8]) -> Option<usize> {
    match *frame {
        [0xFE, len, ..] => Some(6 + usize::from(len) + 2),
        [0xFD, len, incompat, ..] => {
            Some(10 + usize::from(len) + 2 + if incompat & 1 != 0 { 13 } else { 0 })
        }
        _ => None,
    }
}

impl<'a> TlogRecords<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            at: 0,
            skipped_bytes: 0,
        }
    }

    /// Bytes that were not part of any whole record.
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped_bytes
    }
}

impl<'a> Iterator for TlogRecords<'a> {
    type Item = TlogRecord<'a>;

    fn next(&mut self) -> Option<Self::Item> {
        while self.at + STAMP < self.bytes.len() {
            let rest = &self.bytes[self.at..];
            let frame = &rest[STAMP..];
            match frame_len(frame) {
                Some(len) if len <= frame.len() => {
                    let stamp = <[u8; STAMP]>::try_from(&rest[..STAMP]).expect("8 bytes");
                    self.at += STAMP + len;
                    return Some(TlogRecord {
                        stamp_us: u64::from_be_bytes(stamp),
                        frame: &frame[..len],
                    });
                }
                _ => {
                    self.at += 1;
                    self.skipped_bytes += 1;
                }
            }
        }
        self.skipped_bytes += (self.bytes.len() - self.at.min(self.bytes.len())) as u64;
        self.at = self.bytes.len();
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_read_by_their_framing_even_when_stamps_hold_markers() {
        // Stamps full of 0xFD and 0xFE: a marker scan would try each as a frame.
        let v2 = [0xFD, 2, 0, 0, 7, 1, 1, 0, 0, 0, 0xAA, 0xBB, 0x11, 0x22];
        let v1 = [0xFE, 1, 3, 1, 1, 0, 0x55, 0x33, 0x44];
        let mut file = Vec::new();
        file.extend(0xFDFE_FDFE_FDFE_FDFEu64.to_be_bytes());
        file.extend(v2);
        file.extend(0xFEFE_FEFE_0000_0001u64.to_be_bytes());
        file.extend(v1);
        let mut records = TlogRecords::new(&file);
        assert_eq!(
            records.next(),
            Some(TlogRecord {
                stamp_us: 0xFDFE_FDFE_FDFE_FDFE,
                frame: &v2
            })
        );
        assert_eq!(records.next().unwrap().frame, &v1);
        assert_eq!(records.next(), None);
        assert_eq!(records.skipped_bytes(), 0);

        // A record cut off at the end, and garbage between two records, are passed over
        // and counted; the records around them survive.
        let mut broken = vec![0x00, 0x01, 0x02];
        broken.extend(&file);
        broken.extend(&file[..12]);
        let mut records = TlogRecords::new(&broken);
        assert_eq!(records.by_ref().count(), 2);
        assert_eq!(records.skipped_bytes(), 3 + 12);
    }

    #[test]
    fn names_follow_the_utc_start_time_and_never_reuse_one() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_802), (2026, 12, 15));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        let scratch = crate::scratch::Scratch::new("falcon-tlog-names-");
        let dir = scratch.path();
        let at = UNIX_EPOCH + Duration::from_secs(20_802 * 86_400 + 16 * 3600 + 55 * 60 + 3);
        let first = fresh_path(dir, at);
        assert_eq!(first.file_name().unwrap(), "link-2026-12-15_16-55-03.tlog");
        drop(TlogWriter::create_rotating(&first, 1 << 20).unwrap());
        let second = fresh_path(dir, at);
        assert_eq!(
            second.file_name().unwrap(),
            "link-2026-12-15_16-55-03-2.tlog"
        );
        assert!(
            TlogWriter::create_rotating(&first, 1 << 20).is_err(),
            "never truncated"
        );
    }

    #[test]
    fn rotates_by_size_and_keeps_every_record() {
        let scratch = crate::scratch::Scratch::new("falcon-tlog-");
        let dir = scratch.path();
        let path = dir.join("link.tlog");
        let mut tlog = TlogWriter::create_rotating(&path, 100).unwrap();
        for _ in 0..10 {
            tlog.record(&[0xFD; 22]).unwrap();
        }
        tlog.flush().unwrap();
        let rotated = tlog.rotated_path(1);
        drop(tlog);
        let total: u64 = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len())
            .sum();
        assert_eq!(total, 10 * 30);
        assert!(rotated.exists());
        assert!(std::fs::metadata(&path).unwrap().len() <= 100);
    }

    #[test]
    fn the_oldest_tlogs_go_once_they_are_over_their_total() {
        let scratch = crate::scratch::Scratch::new("falcon-tlogs-");
        let dir = scratch.path();
        let old = dir.join("link-2026-01-01_00-00-00.tlog");
        std::fs::write(&old, [0; 100]).unwrap();
        let other = dir.join("flight.tlog");
        std::fs::write(&other, [0; 500]).unwrap();
        let path = dir.join("link-2026-01-02_00-00-00.tlog");
        let mut tlog = TlogWriter::create_rotating(&path, 100)
            .unwrap()
            .within_total(250);
        assert!(old.exists(), "within the total: kept");
        for _ in 0..10 {
            tlog.record(&[0xFD; 22]).unwrap();
        }
        tlog.flush().unwrap();
        assert!(!old.exists(), "the oldest went first");
        assert!(
            other.exists(),
            "a tlog the daemon did not write is not its to delete"
        );
        let ours: u64 = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap())
            .filter(|e| e.file_name().to_string_lossy().starts_with("link-"))
            .map(|e| e.metadata().unwrap().len())
            .sum();
        assert!(ours <= 250, "{ours}");
        assert!(path.exists(), "the one being written stays");
    }
}
