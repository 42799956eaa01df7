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
    /// Rotate past this many bytes: the full file becomes `NAME.1.tlog`, `NAME.2.tlog`, ...
    max_bytes: Option<u64>,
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
            written: 0,
            rotations: 0,
        })
    }

    /// Like [`TlogWriter::create`], rotating the file once it passes `max_bytes`.
    ///
    /// # Errors
    /// The I/O error from creating the file.
    pub fn create_rotating(path: &Path, max_bytes: u64) -> io::Result<Self> {
        let mut writer = Self::create(path)?;
        writer.max_bytes = Some(max_bytes);
        Ok(writer)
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
        std::fs::rename(&self.path, self.rotated_path(self.rotations))?;
        self.out = BufWriter::new(File::create(&self.path)?);
        self.written = 0;
        tracing::info!(path = %self.path.display(), rotated = self.rotations, "tlog rotated");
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotates_by_size_and_keeps_every_record() {
        let dir = std::env::temp_dir().join(format!("falcon-tlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("link.tlog");
        let mut tlog = TlogWriter::create_rotating(&path, 100).unwrap();
        for _ in 0..10 {
            tlog.record(&[0xFD; 22]).unwrap();
        }
        tlog.flush().unwrap();
        let rotated = tlog.rotated_path(1);
        drop(tlog);
        let total: u64 = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len())
            .sum();
        assert_eq!(total, 10 * 30);
        assert!(rotated.exists());
        assert!(std::fs::metadata(&path).unwrap().len() <= 100);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
