//! Scratch directories for tests: a fresh, empty directory in the temp dir, removed when
//! its test passes and kept (named on stderr) when it fails, for what was left there, so
//! a suite run often does not fill the temp dir. The unit tests compile this file into the
//! library; the integration tests include the same file (`tests/common`).
//!
//! Written here rather than taken from `tempfile`: as a dev-dependency it turns on
//! `fastrand`'s default feature, which burn's build graph also holds, so every plain
//! `cargo build` after `cargo test` built burn again (six minutes of a cold CI run).

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Directories made by this process so far: a part of each name.
static MADE: AtomicUsize = AtomicUsize::new(0);

#[derive(Debug)]
pub struct Scratch(PathBuf);

impl Scratch {
    /// `{prefix}{pid}-{n}` in the temp dir, empty (a stale one of the name is cleared).
    pub fn new(prefix: &str) -> Self {
        let n = MADE.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("{prefix}{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)
            .unwrap_or_else(|e| panic!("cannot make {}: {e}", dir.display()));
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept {} for a look", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<OsStr> for Scratch {
    fn as_ref(&self) -> &OsStr {
        self.0.as_os_str()
    }
}
