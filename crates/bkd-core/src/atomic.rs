//! The one atomic file write of the workspace: a temporary sibling of the
//! target, fsync, rename over the target, fsync of the folder. A reader
//! sees the old file or the new one, never a part; a crash leaves at most a
//! `.NAME.tmp-PID-N` file beside it. Every crate writes its results,
//! markers, caches, pictures and checkpoints through [`write`] or
//! [`write_with`].

use std::io::Write;
use std::path::{Path, PathBuf};

/// The folder of `path` (`.` for a bare file name).
fn folder(path: &Path) -> &Path {
    path.parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// The temporary sibling of `path` that a write from this thread uses
/// (`.NAME.tmp-PID-TID.EXT`: unique per process and thread, so concurrent
/// writers never share one, and keeping the extension, which image encoders
/// read the format from).
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    let thread = format!("{:?}", std::thread::current().id());
    let thread: String = thread.chars().filter(char::is_ascii_digit).collect();
    folder(path).join(format!(".{name}.tmp-{}-{thread}{ext}", std::process::id()))
}

/// fsyncs a folder, which persists a rename in it (best effort: not every
/// platform can open a folder).
pub fn fsync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `path` atomically: `fill` writes the temporary file it is given
/// ([`temp_path`]; a PNG encoder, a safetensors writer), which is then
/// fsynced and renamed over `path`, and the folder fsynced. On any error the
/// temporary file is removed and `path` is untouched. The folder must exist.
/// `E` is the caller's error type; an I/O error of the sync or rename is
/// given to `io` with the path it concerns.
pub fn write_with<E>(
    path: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
    io: impl Fn(&Path, std::io::Error) -> E,
) -> Result<(), E> {
    replace(path, fill, io, true)
}

/// Writes `bytes` to `path` atomically ([`write_with`]); the error says
/// which file (`path`, or its temporary sibling) failed.
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    write_bytes(path, bytes, true)
}

/// [`write`] without the two fsyncs: atomic against readers (they see the
/// old file or the new one) but not durable across a power cut. For cache
/// entries, which are checked on reading and recomputed when damaged, and
/// are written too often for an fsync each.
pub fn write_no_sync(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    write_bytes(path, bytes, false)
}

fn write_bytes(path: &Path, bytes: &[u8], durable: bool) -> Result<(), AtomicWriteError> {
    let err = |p: &Path, source| AtomicWriteError {
        path: p.to_path_buf(),
        source,
    };
    replace(
        path,
        |tmp| {
            std::fs::File::create(tmp)
                .and_then(|mut f| f.write_all(bytes))
                .map_err(|e| err(tmp, e))
        },
        err,
        durable,
    )
}

/// The one implementation: `fill` the temporary sibling, (fsync it,) rename
/// it over `path`, (fsync the folder); the temporary is removed on error.
fn replace<E>(
    path: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
    io: impl Fn(&Path, std::io::Error) -> E,
    durable: bool,
) -> Result<(), E> {
    let tmp = temp_path(path);
    let res = fill(&tmp).and_then(|()| {
        if durable {
            std::fs::File::open(&tmp)
                .and_then(|f| f.sync_all())
                .map_err(|e| io(&tmp, e))?;
        }
        std::fs::rename(&tmp, path).map_err(|e| io(path, e))
    });
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return res;
    }
    if durable {
        fsync_dir(folder(path));
    }
    Ok(())
}

/// An I/O error of [`write`], with the file it concerns.
#[derive(Debug, thiserror::Error)]
#[error("writing {}: {source}", path.display())]
pub struct AtomicWriteError {
    /// The file (the target or its temporary sibling).
    pub path: PathBuf,
    /// The OS error.
    #[source]
    pub source: std::io::Error,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.json");
        write(&p, b"one").unwrap();
        write(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")]);
    }

    #[test]
    fn a_failed_fill_keeps_the_old_file_and_removes_the_temporary() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.bin");
        write(&p, b"old").unwrap();
        let r: Result<(), String> = write_with(
            &p,
            |tmp| {
                std::fs::write(tmp, b"half").unwrap();
                Err("encoder failed".into())
            },
            |p, e| format!("{}: {e}", p.display()),
        );
        assert_eq!(r.unwrap_err(), "encoder failed");
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn an_unsynced_write_replaces_the_file_too() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("e.bin");
        write_no_sync(&p, b"one").unwrap();
        write_no_sync(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        assert!(write_no_sync(&d.path().join("no/e.bin"), b"x").is_err());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_missing_folder_is_an_error_naming_the_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("no/such/folder/a.json");
        let e = write(&p, b"x").unwrap_err();
        assert!(e.to_string().contains("no/such/folder"), "{e}");
    }

    #[test]
    fn temporaries_are_unique_per_thread() {
        let p = Path::new("x/y.png");
        let other = std::thread::spawn(|| temp_path(Path::new("x/y.png")))
            .join()
            .unwrap();
        assert_ne!(temp_path(p), other);
        assert_eq!(temp_path(p), temp_path(p));
        let t = temp_path(p);
        assert!(t.starts_with("x"), "{}", t.display());
        assert_eq!(t.extension().unwrap(), "png");
        assert!(
            t.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".y.png.tmp-")
        );
    }
}
