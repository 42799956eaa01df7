//! Writes that a crash or a power cut leaves whole: the old file or the new one, never a
//! torn mixture. The one way this crate replaces a file it will read again (the books,
//! the run's phase and report, checkpoints, plots).

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to a new file at `path` and syncs them to the disk.
///
/// # Errors
/// The I/O failure.
pub fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut file = std::fs::File::create(path)?;
    file.write_all(bytes)?;
    file.sync_all()
}

/// Makes a rename or a new entry in `dir` durable. A filesystem that cannot sync a
/// directory still has the files' bytes synced, so its failure is not one.
pub fn sync_dir(dir: &Path) {
    if let Ok(dir) = std::fs::File::open(dir) {
        let _ = dir.sync_all();
    }
}

/// Replaces `path` with `bytes` all or nothing: written beside it (`NAME.partial`),
/// synced, renamed over it, the directory synced. Creates the directory if need be.
///
/// # Errors
/// The I/O failure (the old file, if any, is untouched).
pub fn replace(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir)?;
    }
    let mut partial = path.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    write_synced(&partial, bytes)?;
    std::fs::rename(&partial, path)?;
    sync_dir(dir.unwrap_or(Path::new(".")));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replaced_file_holds_the_new_bytes_and_nothing_is_left_beside_it() {
        let scratch = crate::scratch::Scratch::new("falcon-durable-");
        let path = scratch.path().join("books").join("service.json");
        replace(&path, b"old").unwrap();
        replace(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["service.json"]);
    }

    #[test]
    fn a_failed_replacement_leaves_the_old_file() {
        let scratch = crate::scratch::Scratch::new("falcon-durable-");
        let path = scratch.path().join("run.json");
        replace(&path, b"old").unwrap();
        // The partial file's place is taken by a directory: the write fails before the
        // rename.
        std::fs::create_dir(scratch.path().join("run.json.partial")).unwrap();
        assert!(replace(&path, b"new").is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
    }
}
