//! The MAVLink 2 signing key file: 32 bytes, raw or as 64 hex digits, readable by its owner
//! alone.

use std::path::Path;

use super::ConfigError;

/// A MAVLink 2 signing key from `path`.
///
/// # Errors
/// [`ConfigError::SigningKey`] when the file cannot be read, is readable by others than
/// its owner, or is not 32 bytes (raw or 64 hex digits).
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    let fail = |why: String| ConfigError::SigningKey {
        path: path.to_owned(),
        why,
    };
    let metadata = std::fs::metadata(path).map_err(|e| fail(format!("cannot read it ({e})")))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = metadata.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(fail(format!(
                "mode {mode:03o} lets others read the key; `chmod 600` it (owned by the service user)"
            )));
        }
    }
    let bytes = std::fs::read(path).map_err(|e| fail(format!("cannot read it ({e})")))?;
    let text = String::from_utf8_lossy(&bytes);
    let hex = text.trim();
    let key: Vec<u8> = if hex.len() == 64 && hex.chars().all(|c| c.is_ascii_hexdigit()) {
        (0..32)
            .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).expect("checked hex"))
            .collect()
    } else {
        bytes
    };
    <[u8; 32]>::try_from(key.as_slice()).map_err(|_| {
        fail(format!(
            "holds {} bytes; a key is 32 bytes, raw or as 64 hex digits",
            key.len()
        ))
    })
}
