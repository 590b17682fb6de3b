//! The wall-clock time spent on a cell over every invocation of `bkd
//! experiment` that worked on it (`docs/experiments.md`, "Out folder and resume"): a cell
//! that a killed run leaves half done is finished by the next `--resume`,
//! and its done marker's `seconds` is the sum of both invocations' time, not
//! the last one's alone.
//!
//! While a cell runs, a background thread writes the time so far to
//! `cells/<id>/spent.json` every [`EVERY`] (with the cell's key, so a cell
//! redone for a changed config starts from zero); the next invocation adds
//! its own time to what it finds there. A killed invocation loses at most
//! its last [`EVERY`]. The time is the wall clock: a process stopped with
//! SIGSTOP keeps counting, a machine that is off does not.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// The file in a cell's folder.
pub const SPENT: &str = "spent.json";

/// How often the time so far is written.
pub const EVERY: Duration = Duration::from_secs(30);

/// What `spent.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct Spent {
    /// The cell's key when the time was spent.
    key: String,
    /// Seconds over every invocation so far.
    seconds: f64,
    /// Invocations that worked on the cell, this one included.
    invocations: u32,
}

/// The running clock of one cell (see the module docs). Dropping it writes
/// the final time and stops its thread.
#[derive(Debug)]
pub struct CellClock {
    path: PathBuf,
    key: String,
    started: Instant,
    before: f64,
    invocations: u32,
    stop: Arc<(Mutex<bool>, Condvar)>,
    writer: Option<JoinHandle<()>>,
}

impl CellClock {
    /// Starts the clock of cell `id` with key `key` in experiment folder
    /// `out`, counting on from `cells/<id>/spent.json` when it was written
    /// for the same key (an unreadable or other-key file counts as none).
    pub fn start(out: &Path, id: &str, key: &str) -> CellClock {
        Self::start_writing_every(out, id, key, EVERY)
    }

    /// [`CellClock::start`] writing every `every` (tests).
    fn start_writing_every(out: &Path, id: &str, key: &str, every: Duration) -> CellClock {
        let path = out.join("cells").join(id).join(SPENT);
        let prior = std::fs::read(&path)
            .ok()
            .and_then(|t| serde_json::from_slice::<Spent>(&t).ok())
            .filter(|s| s.key == key && s.seconds.is_finite() && s.seconds >= 0.0);
        let (before, invocations) = prior.map_or((0.0, 1), |s| (s.seconds, s.invocations + 1));
        let stop = Arc::new((Mutex::new(false), Condvar::new()));
        let started = Instant::now();
        let writer = {
            let (stop, path, key) = (stop.clone(), path.clone(), key.to_string());
            std::thread::Builder::new()
                .name(format!("clock-{id}"))
                .spawn(move || {
                    let (lock, cv) = &*stop;
                    let mut stopped = lock.lock().unwrap_or_else(|e| e.into_inner());
                    // Checked before each wait: a stop set before this
                    // thread first took the lock is not missed.
                    while !*stopped {
                        let (s, timeout) = cv
                            .wait_timeout(stopped, every)
                            .unwrap_or_else(|e| e.into_inner());
                        stopped = s;
                        if *stopped || !timeout.timed_out() {
                            continue;
                        }
                        write(
                            &path,
                            &key,
                            before + started.elapsed().as_secs_f64(),
                            invocations,
                        );
                    }
                })
                .ok()
        };
        CellClock {
            path,
            key: key.to_string(),
            started,
            before,
            invocations,
            stop,
            writer,
        }
    }

    /// Seconds spent on the cell: the earlier invocations' and this one's.
    pub fn seconds(&self) -> f64 {
        self.before + self.started.elapsed().as_secs_f64()
    }

    /// Invocations that worked on the cell, this one included.
    pub fn invocations(&self) -> u32 {
        self.invocations
    }
}

impl Drop for CellClock {
    fn drop(&mut self) {
        let (lock, cv) = &*self.stop;
        *lock.lock().unwrap_or_else(|e| e.into_inner()) = true;
        cv.notify_all();
        if let Some(h) = self.writer.take() {
            let _ = h.join();
        }
        write(&self.path, &self.key, self.seconds(), self.invocations);
    }
}

/// Writes `spent.json` atomically; a failure only costs the record of the
/// time (the cell's work is elsewhere), so it is ignored.
fn write(path: &Path, key: &str, seconds: f64, invocations: u32) {
    let s = Spent {
        key: key.to_string(),
        seconds,
        invocations,
    };
    if let (Some(dir), Ok(text)) = (path.parent(), serde_json::to_vec_pretty(&s)) {
        let _ = std::fs::create_dir_all(dir);
        let _ = bkd_core::atomic::write(path, &text);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_adds_up_over_invocations_of_the_same_key() {
        let dir = tempfile::tempdir().unwrap();
        let first = CellClock::start(dir.path(), "c", "k1");
        assert_eq!(first.invocations(), 1);
        std::thread::sleep(Duration::from_millis(30));
        drop(first); // as a finished or failed invocation leaves it
        let path = dir.path().join("cells/c").join(SPENT);
        let s: Spent = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert!(
            s.seconds >= 0.03 && s.key == "k1" && s.invocations == 1,
            "{s:?}"
        );

        let second = CellClock::start(dir.path(), "c", "k1");
        assert_eq!(second.invocations(), 2);
        assert!(second.seconds() >= s.seconds, "counts on from the file");
        drop(second);

        let other = CellClock::start(dir.path(), "c", "k2");
        assert_eq!(other.invocations(), 1, "another key starts from zero");
        assert!(other.seconds() < s.seconds);
        drop(other);

        std::fs::write(&path, b"not json").unwrap();
        let bad = CellClock::start(dir.path(), "c", "k2");
        assert_eq!(bad.invocations(), 1, "an unreadable file counts as none");
    }

    #[test]
    fn a_running_clock_writes_its_time_before_it_ends() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cells/c").join(SPENT);
        let clock = CellClock::start_writing_every(dir.path(), "c", "k", Duration::from_millis(10));
        let deadline = Instant::now() + Duration::from_secs(10);
        let seen = loop {
            if let Some(s) = std::fs::read(&path)
                .ok()
                .and_then(|t| serde_json::from_slice::<Spent>(&t).ok())
            {
                break s;
            }
            assert!(Instant::now() < deadline, "no spent.json while running");
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!((seen.key.as_str(), seen.invocations), ("k", 1));
        // What a killed invocation leaves is what the next one counts on from.
        std::mem::forget(clock);
        let next = CellClock::start(dir.path(), "c", "k");
        assert_eq!(next.invocations(), 2);
        assert!(next.seconds() >= seen.seconds);
    }
}
