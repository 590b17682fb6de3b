//! Helpers shared by the CLI tests: run the `bkd` binary, read its output.

use std::path::Path;
use std::process::{Command, Output};

/// Runs `bkd` with `args` and waits for it.
pub fn bkd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bkd"))
        .args(args)
        .output()
        .unwrap()
}

/// Standard output, then standard error, as text.
pub fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A path as the `&str` argument of a command line.
pub fn p(x: &Path) -> &str {
    x.to_str().unwrap()
}
