//! `bkd-experiment`: the experiment runner (`bkd experiment`,
//! `docs/experiments.md`): the paper's comparison and ablation as one
//! resumable plan of cells.
//!
//! 1. `00-data`: training and validation clips recorded by bkd-sim with
//!    disjoint clip seeds, and the closed-loop route set, whose route seeds
//!    differ from every clip's (both checked);
//! 2. the teacher, trained once with variant `none` and evaluated;
//! 3. per student size, the `[students.select]` candidates if any: one
//!    variant trained per value and evaluated open loop on the validation
//!    clips only; the best value goes to the variants it applies to
//!    ([`chosen`]);
//! 4. every student size × variant × seed: `none` trains alone, the others
//!    distil from the teacher; each evaluated open loop on the validation
//!    clips and closed loop on the route set through [`bkd_eval`].
//!
//! Out folder (`OUT/`):
//!
//! | path | what |
//! |---|---|
//! | `experiment.toml` | the config it runs (a different one is refused unless allowed) |
//! | `cells/<id>/done.json` | the done marker: written atomically last, holds what the cell produced ([`CellRecord`]) and the key of its inputs |
//! | `cells/00-data/{train,val}/clips/` | the recorded clips |
//! | `cells/<id>/eval/` | the evaluation (`eval.json`, `eval.md`, closed-loop route files) |
//! | `runs/<id>/` | the training run (`bkd_distill::train`'s run folder, curves included) |
//! | `runs/teacher-cache/<key>/` | the teacher-output caches the distillation runs share, one per key |
//! | `results.md`, `results.json`, `ds_vs_params.png` | the tables and plot ([`results`]) |
//!
//! A cell counts as done when its `done.json` exists and its key (a hash of
//! its resolved inputs: run config, upstream keys, evaluation settings)
//! equals the current one. A killed experiment resumes at the first cell
//! without one; a half-finished training run continues through
//! [`bkd_distill::train::resume`] from its newest checkpoint, a finished one is
//! reused, and the closed loop reuses its finished route files.
//!
//! The code: [`config`] (the TOML, its base chain and checks), [`plan`]
//! (the cells and their cost), [`data`] (clips and route sets), the cells
//! themselves (data and model cells, `[[students.select]]` candidates and
//! the choice among them, [`choose`]), each with its training run, its
//! keys ([`INPUTS`]) and its done marker ([`CellRecord`]), [`evaluate`]
//! (one model through bkd-eval), [`references`] (floor and ceiling on the
//! test routes), [`results`] (the tables and the plot) and [`report`] (the
//! results of the cells done so far).

pub mod config;
pub mod data;
pub mod evaluate;
pub mod plan;
pub mod references;
pub mod results;

mod cells;
pub mod clock;
mod error;
mod keys;
mod record;
mod report;
mod select;
mod training;

use std::path::{Path, PathBuf};
use std::time::Instant;

use tch::Device;

pub use config::{ExperimentConfig, SelectMetric, SelectSpec};
pub use error::{ExperimentError, Result};
pub use keys::INPUTS;
pub(crate) use record::write_record;
pub use record::{
    CellMetrics, CellRecord, DONE, DataRecord, RouteScore, SelectionRecord, read_record,
};
pub use report::{PartialReport, report};
pub use select::{Chosen, choose};

use cells::{data_cell, model_cell};
use data::ClipSet;
use keys::Teacher;
use plan::{Cell, CellKind};
use select::select_cell;

/// The config file an out folder records.
pub const EXPERIMENT_TOML: &str = "experiment.toml";

/// Where and how to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// The out folder.
    pub out: PathBuf,
    /// Continue an existing out folder (else an existing one is refused).
    pub resume: bool,
    /// With `resume`: accept a config that differs from the recorded one;
    /// cells whose inputs changed are redone, the others kept.
    pub allow_config_change: bool,
    /// The device of training and evaluation.
    pub device: Device,
    /// Progress output of the training runs.
    pub progress: bool,
}

/// What [`run`] did.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// Cells run (fully or from a partial state) in this invocation.
    pub executed: Vec<String>,
    /// Cells whose done marker was current.
    pub reused: Vec<String>,
    /// `OUT/results.md`.
    pub results: PathBuf,
    /// Its main table with the floor and ceiling section
    /// ([`results::main_table`]).
    pub main_table: String,
    /// Wall-clock seconds.
    pub seconds: f64,
}

pub(crate) fn rel(out: &Path, p: &Path) -> String {
    p.strip_prefix(out).unwrap_or(p).display().to_string()
}

/// [`rel`] for a clip folder a run recorded, also when the out folder was
/// copied or moved since: a path outside `out` that ends in the data cell's
/// layout `cells/<id>/{train,val}/clips/<clip>` is taken from `cells` on
/// (`/old/out/cells/00-data/val/clips/X` → `cells/00-data/val/clips/X`).
pub(crate) fn rel_moved(out: &Path, p: &Path) -> String {
    if let Ok(r) = p.strip_prefix(out) {
        return r.display().to_string();
    }
    let parts: Vec<_> = p.components().collect();
    let n = parts.len();
    if n >= 5 && parts[n - 5].as_os_str() == "cells" && parts[n - 2].as_os_str() == "clips" {
        return parts[n - 5..]
            .iter()
            .collect::<PathBuf>()
            .display()
            .to_string();
    }
    p.display().to_string()
}

pub(crate) fn clear(dir: &Path) -> Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    }
    Ok(())
}

/// The top-level tables other than `[cost]` in which two configs differ.
fn differing_tables(a: &ExperimentConfig, b: &ExperimentConfig) -> Vec<String> {
    let (Ok(a), Ok(b)) = (serde_json::to_value(a), serde_json::to_value(b)) else {
        return vec!["-".into()];
    };
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return vec!["-".into()];
    };
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| *k != "cost" && a.get(*k) != b.get(*k))
        .cloned()
        .collect()
}

/// Whether two configs run the same cells: equal in everything but
/// `[cost]`, which only the dry run's estimate reads (so refitting its
/// constants does not make `--resume` need `--allow-config-change`).
fn same_but_cost(a: &ExperimentConfig, b: &ExperimentConfig) -> bool {
    let mut b = b.clone();
    b.cost = a.cost.clone();
    *a == b
}

/// Checks the out folder against `cfg` (refusing an existing one without
/// `resume`, a changed config other than in `[cost]` without
/// `allow_config_change`) and records `cfg` in it.
fn prepare_out(cfg: &ExperimentConfig, opts: &Options) -> Result<()> {
    let path = opts.out.join(EXPERIMENT_TOML);
    if path.exists() {
        if !opts.resume {
            return Err(ExperimentError::Refused(format!(
                "{} already holds an experiment; pass --resume to continue it or choose another --out",
                opts.out.display()
            )));
        }
        let old = ExperimentConfig::load(&path)?;
        if !same_but_cost(&old, cfg) {
            let d = differing_tables(&old, cfg);
            if !opts.allow_config_change {
                return Err(ExperimentError::Refused(format!(
                    "{} was run with another config (differs in: {}); pass --allow-config-change to redo the cells whose inputs changed, or choose another --out",
                    path.display(),
                    d.join(", ")
                )));
            }
        }
    }
    std::fs::create_dir_all(opts.out.join("cells"))
        .map_err(|e| ExperimentError::io(&opts.out, e))?;
    bkd_core::atomic::write(&path, cfg.to_toml()?.as_bytes())?;
    Ok(())
}

/// The training clip set and the validation clip set of `cfg`.
pub fn clip_sets(cfg: &ExperimentConfig) -> (ClipSet, ClipSet) {
    let d = &cfg.data;
    let set = |clips, frames, seed| ClipSet {
        clips,
        frames,
        width: d.camera_width,
        height: d.camera_height,
        seed,
        visuals: d.visuals,
    };
    (
        set(d.train_clips, d.frames, d.train_seed),
        set(d.val_clips, d.val_frames(), d.val_seed),
    )
}

/// The plan's cells (nominal step counts and cost estimates).
pub fn cells(cfg: &ExperimentConfig) -> Result<Vec<Cell>> {
    plan::plan(cfg)
}

/// What the cells of one invocation share: the config, the options, the
/// log, and the cells run and reused so far.
pub(crate) struct Ctx<'a> {
    pub(crate) cfg: &'a ExperimentConfig,
    pub(crate) opts: &'a Options,
    pub(crate) log: &'a mut dyn FnMut(&str),
    pub(crate) executed: Vec<String>,
    pub(crate) reused: Vec<String>,
}

impl Ctx<'_> {
    /// The cell's current record when its key matches; a stale cell is
    /// refused, or with `allow_config_change` loses its done marker: what
    /// its folders hold is then kept where its own key still matches (the
    /// recorded clips, the training run, the evaluation's route files) and
    /// redone where not.
    pub(crate) fn current(&mut self, id: &str, key: &str) -> Result<Option<CellRecord>> {
        let marker = self.opts.out.join("cells").join(id).join(DONE);
        match read_record(&self.opts.out, id) {
            Some(r) if r.key == key => {
                (self.log)(&format!("[{id}] done (reused)"));
                self.reused.push(id.into());
                Ok(Some(r))
            }
            Some(_) if !self.opts.allow_config_change => Err(ExperimentError::Refused(format!(
                "cell {id}: its resolved inputs differ from those its done marker was written with (a changed default or evaluation); pass --allow-config-change to redo it"
            ))),
            Some(_) => {
                (self.log)(&format!("[{id}] inputs changed: redoing what they touch"));
                std::fs::remove_file(&marker).map_err(|e| ExperimentError::io(&marker, e))?;
                Ok(None)
            }
            None => Ok(None),
        }
    }
}

/// Runs (or resumes) the experiment `cfg` in `opts.out`, then writes
/// `results.md`, `results.json` and `ds_vs_params.png` from the cells' done
/// markers. `log` gets one line per cell event.
pub fn run(cfg: &ExperimentConfig, opts: &Options, log: &mut dyn FnMut(&str)) -> Result<RunReport> {
    let started = Instant::now();
    // One writer per experiment folder (its cells' run folders are locked
    // by the training loop in turn).
    let _lock = bkd_core::lock::FolderLock::acquire(&opts.out)?;
    prepare_out(cfg, opts)?;
    let cells = plan::plan(cfg)?;
    let mut ctx = Ctx {
        cfg,
        opts,
        log,
        executed: Vec::new(),
        reused: Vec::new(),
    };
    let data = data_cell(&mut ctx, &cells[0].id)?;
    let teacher = model_cell(&mut ctx, &cells[1], &data, None, &Chosen::new())?;
    let any_distils = cells[2..].iter().any(|c| match c.kind {
        CellKind::Student { variant, .. } | CellKind::Select { variant, .. } => {
            variant.spec().distill
        }
        _ => false,
    });
    let from = any_distils
        .then(|| Teacher::of(&opts.out, &teacher))
        .transpose()?;
    let mut records = vec![data.clone(), teacher];
    let mut chosen = Chosen::new();
    for cell in &cells[2..] {
        if let Some(sig) = bkd_core::stop::requested() {
            return Err(ExperimentError::Stopped(sig));
        }
        let rec = match cell.kind {
            CellKind::Select { .. } => select_cell(&mut ctx, cell, &data, from.as_ref())?,
            CellKind::Student { size, .. } => {
                for (i, sel) in cfg.students.select.iter().enumerate() {
                    if !chosen.contains_key(&(i, size))
                        && let Some(k) = choose(i, sel, size, &records)?
                    {
                        (ctx.log)(&format!(
                            "[students.select[{i}]] {size}: {} chosen on the validation {} (for {})",
                            sel.override_of(k),
                            if sel.metric.drives() {
                                "clips and routes, by DS"
                            } else {
                                "clips"
                            },
                            sel.apply_to
                                .iter()
                                .map(|v| v.name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ));
                        chosen.insert((i, size), k);
                    }
                }
                model_cell(&mut ctx, cell, &data, from.as_ref(), &chosen)?
            }
            _ => {
                return Err(ExperimentError::Refused(format!(
                    "{}: a data or teacher cell after the teacher",
                    cell.id
                )));
            }
        };
        records.push(rec);
    }
    let floors = references::run(cfg, &opts.out, ctx.log)?;
    let written = results::write(cfg, &opts.out, &records, Some(&floors))?;
    Ok(RunReport {
        executed: ctx.executed,
        reused: ctx.reused,
        results: written.path,
        main_table: written.main_table,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_clip_paths_survive_a_moved_out_folder() {
        let out = Path::new("/new/out");
        let clip = "cells/00-data/val/clips/LaneFollowing_Town01_Route0_Weather13";
        assert_eq!(rel_moved(out, &out.join(clip)), clip);
        assert_eq!(rel_moved(out, &Path::new("/old/out").join(clip)), clip);
        // anything else stays as recorded, so the held-out check fails on it
        assert_eq!(
            rel_moved(out, Path::new("/old/out/x/clips/a")),
            "/old/out/x/clips/a"
        );
    }
}
