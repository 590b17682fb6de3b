//! One writer per folder (`docs/training.md`, "Stopping and resuming on a
//! cluster"): an advisory lock (`flock`, through `std::fs::File::try_lock`)
//! on `FOLDER/.lock`, held by any process writing a run, experiment or
//! evaluation folder for as long as it writes. A second writer fails at
//! once with the holder's pid and command line (which the holder writes
//! into the lock file). The lock dies with its process, so a stale lock
//! file left by a killed run never blocks.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The lock file's name inside a locked folder.
pub const LOCK_FILE: &str = ".lock";

/// Why a folder could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another live process holds the lock.
    #[error(
        "{folder} is being written by another process (pid {pid}: {command}); wait for it to finish or stop it first (its lock: {lock})",
        folder = folder.display(),
        lock = lock.display()
    )]
    Held {
        /// The folder.
        folder: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// The holder's pid, as it wrote it (`?` when unreadable).
        pid: String,
        /// The holder's command line, as it wrote it.
        command: String,
    },
    /// The lock file could not be created, locked or written.
    #[error("cannot lock {}: {source}", path.display())]
    Io {
        /// The lock file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// A held folder lock; released when dropped (or when the process ends).
#[derive(Debug)]
pub struct FolderLock {
    file: File,
    path: PathBuf,
}

impl FolderLock {
    /// Locks `folder` (created if missing) for this process, or fails at
    /// once with the holder named. The lock file then holds this process's
    /// pid and command line.
    pub fn acquire(folder: &Path) -> Result<FolderLock, LockError> {
        let path = folder.join(LOCK_FILE);
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(folder).map_err(io)?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let mut lines = text.lines();
                let pid = lines.next().unwrap_or("?").trim().to_string();
                let command = lines.next().unwrap_or("").trim().to_string();
                return Err(LockError::Held {
                    folder: folder.to_path_buf(),
                    lock: path,
                    pid: if pid.is_empty() { "?".into() } else { pid },
                    command,
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        let command: Vec<String> = std::env::args().collect();
        let text = format!("{}\n{}\n", std::process::id(), command.join(" "));
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(text.as_bytes()).map_err(io)?;
        file.flush().map_err(io)?;
        Ok(FolderLock { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_names_the_holder_and_a_released_one_is_taken_again() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("run");
        let held = FolderLock::acquire(&folder).unwrap();
        // flock locks belong to the open file description: a second open in
        // the same process conflicts like another process would
        let e = FolderLock::acquire(&folder).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(msg.contains("being written by another process"), "{msg}");
        drop(held);
        let again = FolderLock::acquire(&folder).unwrap();
        assert!(again.path().ends_with(LOCK_FILE));
    }
}
