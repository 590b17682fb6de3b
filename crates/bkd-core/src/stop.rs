//! Stopping on a scheduler's signal (`docs/training.md`, "Stopping and
//! resuming on a cluster"): SIGTERM (what SLURM and Kubernetes send before
//! killing a job, and what torchrun forwards), SIGINT (Ctrl-C) and SIGUSR1
//! (SLURM's `--signal=USR1@…`).
//!
//! [`install`] makes the first of these signals only *ask* for a stop: the
//! long-running loops (training steps, experiment cells, closed-loop
//! routes) poll [`requested`] at their next safe point, finish the current
//! step or route, write their checkpoint or results, and return an error
//! that the binary turns into exit status 128 + the signal. A second signal
//! of any of the three exits at once with 128 + its number (the work already
//! written is atomic, so nothing half-written is left).

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};

/// A stop signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Signal {
    /// SIGTERM (15).
    Term,
    /// SIGINT (2).
    Int,
    /// SIGUSR1 (10 on Linux).
    Usr1,
}

impl Signal {
    /// All stop signals, in the order [`Signal::index`] numbers them.
    pub const ALL: [Signal; 3] = [Signal::Term, Signal::Int, Signal::Usr1];

    /// The signal's number.
    pub fn number(self) -> i32 {
        match self {
            Signal::Term => SIGTERM,
            Signal::Int => SIGINT,
            Signal::Usr1 => SIGUSR1,
        }
    }

    /// `SIGTERM`, `SIGINT`, `SIGUSR1`.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Term => "SIGTERM",
            Signal::Int => "SIGINT",
            Signal::Usr1 => "SIGUSR1",
        }
    }

    /// The exit status a process stopped by this signal returns: 128 + its
    /// number, as a shell reports a process killed by it.
    pub fn exit_code(self) -> i32 {
        128 + self.number()
    }

    /// Position in [`Signal::ALL`] (for exchanging a stop between ranks).
    pub fn index(self) -> usize {
        Signal::ALL.iter().position(|s| *s == self).unwrap_or(0)
    }

    fn from_number(n: usize) -> Option<Signal> {
        Signal::ALL.into_iter().find(|s| s.number() as usize == n)
    }
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

struct State {
    armed: Arc<AtomicBool>,
    which: Arc<AtomicUsize>,
}

static STATE: OnceLock<State> = OnceLock::new();
/// A stop asked for in-process (tests, [`request`]).
static REQUESTED: AtomicUsize = AtomicUsize::new(0);

/// Installs the handlers (once per process; later calls do nothing). After
/// it, the first SIGTERM / SIGINT / SIGUSR1 sets the flag [`requested`]
/// reads, and a second one exits at once with 128 + its number.
pub fn install() -> std::io::Result<()> {
    if STATE.get().is_some() {
        return Ok(());
    }
    let state = State {
        armed: Arc::new(AtomicBool::new(false)),
        which: Arc::new(AtomicUsize::new(0)),
    };
    for s in Signal::ALL {
        let n = s.number();
        // the shutdown first: on the first signal the flag is still false
        signal_hook::flag::register_conditional_shutdown(n, 128 + n, Arc::clone(&state.armed))?;
        signal_hook::flag::register_usize(n, Arc::clone(&state.which), n as usize)?;
        signal_hook::flag::register(n, Arc::clone(&state.armed))?;
    }
    let _ = STATE.set(state);
    Ok(())
}

/// The stop signal received so far, if any (the first one's kind is kept
/// unless another arrives before it is read).
pub fn requested() -> Option<Signal> {
    let local = REQUESTED.load(Ordering::SeqCst);
    if local != 0 {
        return Signal::from_number(local);
    }
    let st = STATE.get()?;
    if st.armed.load(Ordering::SeqCst) {
        Signal::from_number(st.which.load(Ordering::SeqCst))
    } else {
        None
    }
}

/// Asks for a stop as if `sig` had arrived (for tests and embedders that
/// have their own signal handling); `None` withdraws an in-process request.
pub fn request(sig: Option<Signal>) {
    REQUESTED.store(sig.map_or(0, |s| s.number() as usize), Ordering::SeqCst);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_names_and_exit_codes() {
        assert_eq!(Signal::Term.number(), 15);
        assert_eq!(Signal::Int.number(), 2);
        assert_eq!(Signal::Term.exit_code(), 143);
        assert_eq!(Signal::Int.exit_code(), 130);
        assert_eq!(Signal::Usr1.name(), "SIGUSR1");
        for s in Signal::ALL {
            assert_eq!(Signal::ALL[s.index()], s);
        }
    }

    #[test]
    fn an_in_process_request_is_seen_and_withdrawn() {
        request(Some(Signal::Usr1));
        assert_eq!(requested(), Some(Signal::Usr1));
        request(None);
        assert_eq!(requested(), None);
    }
}
