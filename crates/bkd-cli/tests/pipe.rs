//! Standard output closed under the process (`bkd … | head`): a quiet exit
//! with status 141, as a shell reports SIGPIPE, and no panic message.

use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_is_a_quiet_exit() {
    let dir = tempfile::tempdir().unwrap();
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/experiments/paper.toml"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_bkd"))
        .args(["experiment", "--config", config, "--dry-run", "--out"])
        .arg(dir.path().join("x"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // close the reading end before the process (still loading libtorch)
    // prints its plan of 47 cells
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
