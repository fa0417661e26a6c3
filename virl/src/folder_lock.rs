//! [`FolderLock`]: the advisory lock a job takes on the folder it writes (a dataset, a
//! pretraining run), so that two processes never write one folder at once.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::error::{Result, VirlError};

/// The lock file's name inside the locked folder. It stays after the lock is released (removing
/// it would race with a process about to lock it); readers of the folder skip dot files.
pub const LOCK_FILE: &str = ".lock";

/// An exclusive advisory lock (`flock` on Unix, `LockFileEx` on Windows) on `folder/.lock`, held
/// until the value is dropped. The operating system releases it when the process dies, so a
/// killed job never leaves a stale lock. The file holds the holder's process id, for the message
/// a second writer gets.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    folder: PathBuf,
}

impl FolderLock {
    /// Creates `folder` if needed and locks it, or fails at once with [`VirlError::Busy`]
    /// naming the folder and the process holding it; `what` says what the folder is (for the
    /// message: "dataset", "pretraining run").
    pub fn acquire(folder: &Path, what: &str) -> Result<Self> {
        let io = |source| VirlError::Io { path: folder.join(LOCK_FILE), source };
        std::fs::create_dir_all(folder).map_err(|source| VirlError::Io { path: folder.to_path_buf(), source })?;
        let mut file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(folder.join(LOCK_FILE))
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {
                file.set_len(0).map_err(io)?;
                file.rewind().map_err(io)?;
                write!(file, "{}", std::process::id()).map_err(io)?;
                file.flush().map_err(io)?;
                Ok(Self { _file: file, folder: folder.to_path_buf() })
            }
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let by = if holder.is_empty() { String::new() } else { format!(" (process {holder})") };
                Err(VirlError::Busy(format!(
                    "the {what} {} is being written by another process{by}: wait for it to finish, \
                     or write to another folder",
                    folder.display()
                )))
            }
            Err(TryLockError::Error(source)) => Err(io(source)),
        }
    }

    /// The locked folder.
    pub fn folder(&self) -> &Path {
        &self.folder
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_a_folder_fails_until_the_first_is_dropped() {
        let dir = std::env::temp_dir().join(format!("virl-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let first = FolderLock::acquire(&dir, "dataset").unwrap();
        // A second open file description conflicts even within one process (flock semantics).
        let err = FolderLock::acquire(&dir, "dataset").unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, VirlError::Busy(_)), "{msg}");
        assert!(msg.contains(&dir.display().to_string()) && msg.contains(&std::process::id().to_string()), "{msg}");
        drop(first);
        let again = FolderLock::acquire(&dir, "dataset").unwrap();
        assert_eq!(again.folder(), dir.as_path());
        drop(again);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
