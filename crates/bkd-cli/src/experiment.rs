//! `bkd experiment`: the paper's comparison and ablation as one resumable
//! plan of cells (`docs/experiments.md`); the library is
//! `bkd_experiment`, this file parses arguments and prints.

use anyhow::{Context, Result};
use bkd_experiment::{self as experiment, ExperimentConfig, Options, plan};
use std::path::PathBuf;

/// Settings of `bkd experiment`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The experiment config (configs/experiments/<name>.toml).
    #[arg(long)]
    config: PathBuf,
    /// The out folder (cells, runs, results.md).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the experiment in --out at its first unfinished cell.
    #[arg(long)]
    resume: bool,
    /// With --resume: accept a config that differs from the one --out was
    /// run with; cells whose inputs changed are redone, the others kept.
    #[arg(long)]
    allow_config_change: bool,
    /// Print the cells and the estimated cost, run nothing.
    #[arg(long)]
    dry_run: bool,
    /// Write results.md from the cells of --out that are done with the
    /// current config, run nothing (a look at a long experiment before it
    /// ends; the cells not done are listed).
    #[arg(long)]
    report: bool,
    /// Device: cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Intra-op threads (0: libtorch's default).
    #[arg(long, default_value_t = 0)]
    threads: i32,
}

/// Runs `bkd experiment`.
pub fn run(a: Args) -> Result<()> {
    let cfg = ExperimentConfig::load(&a.config)?;
    let cells = experiment::cells(&cfg)?;
    if a.dry_run {
        print!("{}", plan::describe(&cfg, &cells));
        if let Some(out) = &a.out {
            for c in &cells {
                let done = experiment::read_record(out, &c.id).is_some();
                if done {
                    println!("  {}: has a done marker in {}", c.id, out.display());
                }
            }
        }
        return Ok(());
    }
    let out = a
        .out
        .clone()
        .context("--out DIR is needed (except with --dry-run)")?;
    if a.report {
        let r = experiment::report(&cfg, &out)?;
        println!(
            "{} of {} cells done with this config; not done: {}",
            r.current.len(),
            cells.len(),
            if r.missing.is_empty() {
                "none".to_string()
            } else {
                r.missing.join(", ")
            }
        );
        println!("{}", std::fs::read_to_string(&r.results)?);
        return Ok(());
    }
    if a.threads > 0 {
        tch::set_num_threads(a.threads);
    }
    let device = crate::device::parse_device(&a.device)?;
    println!(
        "experiment {}: {} cells -> {} (estimated ~{}, an estimate)",
        cfg.name,
        cells.len(),
        out.display(),
        plan::hms(cells.iter().map(|c| c.estimate_s).sum())
    );
    let resume_hint = format!(
        "bkd experiment --config {} --out {} --resume",
        a.config.display(),
        out.display()
    );
    let report = drive(
        &cfg,
        &out,
        a.resume,
        a.allow_config_change,
        device,
        &resume_hint,
    )?;
    println!(
        "done in {}: {} cells run, {} reused; {}",
        plan::hms(report.seconds),
        report.executed.len(),
        report.reused.len(),
        report.results.display()
    );
    println!("{}", std::fs::read_to_string(&report.results)?);
    Ok(())
}

/// Runs (or resumes) `cfg` into `out`, printing one line per cell event;
/// a stop signal between cells exits with the signal's status after
/// printing how to continue (`resume_hint`, a command line).
pub(crate) fn drive(
    cfg: &ExperimentConfig,
    out: &std::path::Path,
    resume: bool,
    allow_config_change: bool,
    device: tch::Device,
    resume_hint: &str,
) -> Result<experiment::RunReport> {
    let report = experiment::run(
        cfg,
        &Options {
            out: out.to_path_buf(),
            resume,
            allow_config_change,
            device,
            progress: true,
        },
        &mut |s| println!("{s}"),
    );
    match report {
        Err(e) if e.stop_signal().is_some() => {
            let sig = e.stop_signal().unwrap_or(bkd_core::stop::Signal::Term);
            eprintln!("{e}\nstopped by {sig}; continue with {resume_hint}");
            std::process::exit(sig.exit_code());
        }
        r => Ok(r?),
    }
}
