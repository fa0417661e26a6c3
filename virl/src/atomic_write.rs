//! [`write_atomic`]: the crate's one way to write a file that a reader may open at any time.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Result, VirlError};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder (named after the
/// file and this process), flushed to disk, then renamed over `path`; a reader sees the old
/// file or the new one, never half of one, and a failed write leaves no temporary file.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file_name =
        path.file_name().ok_or_else(|| VirlError::input(format!("{} is not a file path", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp: PathBuf = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|source| {
        let _ = std::fs::remove_file(&tmp);
        VirlError::Io { path: path.to_path_buf(), source }
    })
}
