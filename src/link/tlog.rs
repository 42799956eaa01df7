//! `.tlog` recording, the format QGroundControl and MAVProxy write: each frame preceded by
//! its receive time as a big-endian u64 of microseconds since the Unix epoch.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Appends frames to a tlog, flushing at least once a second so a crash loses at most the
/// last second.
#[derive(Debug)]
pub struct TlogWriter {
    path: PathBuf,
    out: BufWriter<File>,
    last_flush: Instant,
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
        })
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
        self.out.write_all(&stamp_us.to_be_bytes())?;
        self.out.write_all(frame)?;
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
