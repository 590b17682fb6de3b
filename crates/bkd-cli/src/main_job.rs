//! The main job: `bkd distill` with no arguments (`cargo xtask distill`).
//!
//! It runs the experiment `configs/experiments/main.toml` (embedded in the
//! binary) through the experiment runner into `--root` (default
//! `runs/main`): synthetic clips, the 26.6M teacher trained briefly, a 5.4M
//! student distilled with `bucketkd` and one trained with `none` beside it,
//! each evaluated open loop on the validation clips and closed loop on
//! routes whose seeds differ from every clip's, with the blind floor and the
//! oracle ceiling on the same routes (docs/training.md, "The main job").
//! Being an experiment it is resumable for free: a second run reuses every
//! cell whose inputs are unchanged, a killed one continues where it
//! stopped. Beside the runner's `results.md` / `results.json` it writes the
//! main table as `comparison.md` and `comparison.json`.

use anyhow::{Context, Result};
use bkd_experiment::{ExperimentConfig, plan};
use std::path::PathBuf;
use std::time::Instant;

/// The embedded experiment config.
pub const MAIN_TOML: &str = include_str!("../../../configs/experiments/main.toml");
/// Where [`MAIN_TOML`] lives in the source tree (named in errors).
pub const MAIN_ORIGIN: &str = "configs/experiments/main.toml (embedded)";

/// Settings of the main job.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder of everything the main job writes (the experiment's cells,
    /// runs, results and the comparison).
    #[arg(long, default_value = "runs/main")]
    root: PathBuf,
    /// Override a key of the embedded experiment config, as dotted TOML
    /// paths: `train.budget.epochs=2` (every run), `routes.limit=3`,
    /// `data.train_clips=12` (repeatable). Cells whose inputs change are
    /// redone, the others reused.
    #[arg(long = "main-set", value_name = "KEY=VALUE")]
    main_set: Vec<String>,
}

/// The main job's experiment config with `overrides` applied.
pub fn config(overrides: &[String]) -> Result<ExperimentConfig> {
    let mut table: toml::Table = toml::from_str(MAIN_TOML).context(MAIN_ORIGIN)?;
    bkd_distill::config::apply_overrides(&mut table, overrides)?;
    let text = toml::to_string(&table)?;
    let origin = if overrides.is_empty() {
        MAIN_ORIGIN.to_string()
    } else {
        format!("{MAIN_ORIGIN} with --main-set {}", overrides.join(" "))
    };
    Ok(ExperimentConfig::from_toml_str(&text, &origin)?)
}

/// Runs the main job.
pub fn run(a: &Args, device: &str, threads: i32) -> Result<()> {
    let cfg = config(&a.main_set)?;
    if threads > 0 {
        tch::set_num_threads(threads);
    }
    let device = crate::device::parse_device(device)?;
    let started = Instant::now();
    let cells = bkd_experiment::cells(&cfg)?;
    println!(
        "main job: {} cells -> {} (estimated ~{} on 2 cores, an estimate)",
        cells.len(),
        a.root.display(),
        plan::hms(cells.iter().map(|c| c.estimate_s).sum())
    );
    let mut hint = String::from("bkd distill");
    if a.root != std::path::Path::new("runs/main") {
        hint.push_str(&format!(" --root {}", a.root.display()));
    }
    for o in &a.main_set {
        hint.push_str(&format!(" --main-set {o}"));
    }
    let report = crate::experiment::drive(&cfg, &a.root, true, true, device, &hint)?;

    let md = format!(
        "# The main job\n\n{} cells run, {} reused, {:.0} s; every table of the experiment is in results.md.\n\n{}",
        report.executed.len(),
        report.reused.len(),
        report.seconds,
        report.main_table
    );
    let md_path = a.root.join("comparison.md");
    bkd_core::atomic::write(&md_path, md.as_bytes())?;
    let results_path = a.root.join("results.json");
    let results: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&results_path)
            .with_context(|| format!("reading {}", results_path.display()))?,
    )
    .with_context(|| format!("parsing {}", results_path.display()))?;
    let json = serde_json::json!({
        "experiment": cfg.name,
        "rows": results["rows"],
        "references": results["references"],
        "executed": report.executed,
        "reused": report.reused,
        "seconds": started.elapsed().as_secs_f64(),
    });
    bkd_core::atomic::write(
        &a.root.join("comparison.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    println!("{}", report.main_table);
    println!(
        "done in {:.0} s; curves: {}/runs/*/curves/*.png, tables: {} and {}",
        started.elapsed().as_secs_f64(),
        a.root.display(),
        md_path.display(),
        report.results.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_config_is_the_file_and_takes_overrides() -> Result<()> {
        let path =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/experiments/main.toml");
        assert_eq!(config(&[])?, ExperimentConfig::load(&path)?);
        let c = config(&["train.budget.epochs=2".into(), "routes.limit=3".into()])?;
        assert_eq!(c.routes.limit, Some(3));
        assert_eq!(c.train["budget"]["epochs"].as_integer(), Some(2));
        let e = config(&["routes.nonsense=1".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("nonsense"), "{e:#}");
        Ok(())
    }
}
