//! PLACEHOLDER: `bench_kd` is being built; this file is replaced by its owner.

use anyhow::Result;

/// Arguments (placeholder).
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs the command (placeholder).
pub fn run(_a: Args) -> Result<()> {
    anyhow::bail!("bench_kd: not built yet")
}
