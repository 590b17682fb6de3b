//! The local launcher: `--nproc N` runs N copies of the current program.

use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use crate::env::vars;
use crate::error::{Error, Result};

/// How the launched ranks ended.
#[derive(Debug, Clone)]
pub struct LaunchReport {
    /// Exit code per rank (`None`: killed by a signal, or by the launcher
    /// after another rank failed).
    pub codes: Vec<Option<i32>>,
    /// The first rank that failed, if any.
    pub first_failed: Option<usize>,
}

/// A free TCP port on 127.0.0.1 (bound and released; the store binds it
/// again a moment later).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| Error::Launch {
        program: PathBuf::from("127.0.0.1:0"),
        detail: format!("cannot bind a free port: {e}"),
    })?;
    let port = l
        .local_addr()
        .map_err(|e| Error::Launch {
            program: PathBuf::from("127.0.0.1:0"),
            detail: e.to_string(),
        })?
        .port();
    Ok(port)
}

/// Starts `nproc` copies of `program args…` on this machine with the
/// torchrun environment (`MASTER_ADDR=127.0.0.1`, `MASTER_PORT=port`,
/// `RANK=LOCAL_RANK=i`, `WORLD_SIZE=nproc`) plus `extra_env`, and waits
/// for all. When one rank exits with a failure the others are killed
/// after `grace` (time to report their own error first). Returns the
/// exit codes; the caller decides what a failure means.
pub fn launch(
    program: &std::path::Path,
    args: &[OsString],
    nproc: usize,
    port: u16,
    extra_env: &[(String, String)],
    grace: Duration,
) -> Result<LaunchReport> {
    let err = |detail: String| Error::Launch {
        program: program.to_path_buf(),
        detail,
    };
    if nproc == 0 {
        return Err(err("--nproc must be at least 1".into()));
    }
    let mut children: Vec<Option<Child>> = Vec::with_capacity(nproc);
    for rank in 0..nproc {
        let mut cmd = Command::new(program);
        cmd.args(args)
            .env(vars::MASTER_ADDR, "127.0.0.1")
            .env(vars::MASTER_PORT, port.to_string())
            .env(vars::RANK, rank.to_string())
            .env(vars::LOCAL_RANK, rank.to_string())
            .env(vars::WORLD_SIZE, nproc.to_string())
            .env("LOCAL_WORLD_SIZE", nproc.to_string());
        for (k, v) in extra_env {
            cmd.env(k, v);
        }
        match cmd.spawn() {
            Ok(c) => children.push(Some(c)),
            Err(e) => {
                for c in children.iter_mut().flatten() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                return Err(err(format!("cannot start rank {rank}: {e}")));
            }
        }
    }
    let mut codes: Vec<Option<i32>> = vec![None; nproc];
    let mut done = vec![false; nproc];
    let mut first_failed = None;
    let mut failed_at: Option<Instant> = None;
    loop {
        for (i, slot) in children.iter_mut().enumerate() {
            if done[i] {
                continue;
            }
            let Some(c) = slot.as_mut() else { continue };
            match c.try_wait() {
                Ok(Some(status)) => {
                    done[i] = true;
                    codes[i] = status.code();
                    if !status.success() && first_failed.is_none() {
                        first_failed = Some(i);
                        failed_at = Some(Instant::now());
                    }
                }
                Ok(None) => {}
                Err(e) => return Err(err(format!("waiting for rank {i}: {e}"))),
            }
        }
        if done.iter().all(|d| *d) {
            break;
        }
        if failed_at.is_some_and(|t| t.elapsed() >= grace) {
            for (i, slot) in children.iter_mut().enumerate() {
                if !done[i]
                    && let Some(c) = slot.as_mut()
                {
                    let _ = c.kill();
                    let _ = c.wait();
                    done[i] = true;
                }
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(LaunchReport {
        codes,
        first_failed,
    })
}
