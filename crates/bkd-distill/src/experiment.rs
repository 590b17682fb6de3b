//! The experiment runner (`bkd experiment`, `docs/experiments.md`): the
//! paper's comparison and ablation as one resumable plan of cells.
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
//!    clips and closed loop on the route set through [`crate::eval`].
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
//! [`crate::train::resume`] from its newest checkpoint, a finished one is
//! reused, and the closed loop reuses its finished route files.

pub mod config;
pub mod data;
pub mod evaluate;
pub mod plan;
pub mod references;
pub mod results;

use std::path::{Path, PathBuf};
use std::time::Instant;

use bkd_tcp::TcpConfig;
use serde::{Deserialize, Serialize};
use tch::Device;

use crate::config::RunConfig;
use crate::train::{self, RunOptions, files};
pub use config::{ExperimentConfig, SelectMetric, SelectSpec};
use data::ClipSet;
use plan::{Cell, CellKind};

impl From<crate::Error> for ExperimentError {
    fn from(e: crate::Error) -> Self {
        ExperimentError::Distill(Box::new(e))
    }
}

/// Errors of the experiment runner.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A training-engine or evaluation error (boxed: the engine's error
    /// holds the simulator's, data reader's and model's errors inline).
    #[error(transparent)]
    Distill(Box<crate::Error>),
    /// A simulator error (recording clips).
    #[error(transparent)]
    Sim(#[from] bkd_sim::SimError),
    /// A data-reader error.
    #[error(transparent)]
    Data(#[from] bkd_data::Error),
    /// A model error.
    #[error(transparent)]
    Tcp(#[from] bkd_tcp::Error),
    /// A value of the experiment config.
    #[error("{file}: '{field}': {detail}")]
    Config {
        /// The config file.
        file: String,
        /// The dotted field.
        field: String,
        /// What is wrong.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON file that cannot be parsed or written.
    #[error("{path}: {detail}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The error.
        detail: String,
    },
    /// The runner refuses (an existing out folder, a changed config,
    /// overlapping seeds, a validation clip the reader cannot use).
    #[error("{0}")]
    Refused(String),
    /// Another process writes the experiment folder (`bkd_core::lock`).
    #[error(transparent)]
    Lock(#[from] bkd_core::lock::LockError),
    /// Stopped between cells by a stop signal (`bkd_core::stop`); every
    /// finished cell is recorded and `--resume` continues.
    #[error("stopped by {0} between cells")]
    Stopped(bkd_core::stop::Signal),
}

impl ExperimentError {
    /// The stop signal behind this error, if it is a stop: between cells,
    /// inside a training cell (after its checkpoint) or inside a closed
    /// loop (after the routes in flight).
    pub fn stop_signal(&self) -> Option<bkd_core::stop::Signal> {
        match self {
            ExperimentError::Stopped(s) => Some(*s),
            ExperimentError::Sim(bkd_sim::SimError::Stopped { signal, .. }) => Some(*signal),
            ExperimentError::Distill(e) => e.stop_signal(),
            _ => None,
        }
    }

    fn io(path: &Path, source: std::io::Error) -> Self {
        ExperimentError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    fn json(path: &Path, e: impl std::fmt::Display) -> Self {
        ExperimentError::Json {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }
}

/// `Result` with [`ExperimentError`].
pub type Result<T> = std::result::Result<T, ExperimentError>;

/// The config file an out folder records.
pub const EXPERIMENT_TOML: &str = "experiment.toml";
/// A cell's done marker.
pub const DONE: &str = "done.json";
/// The key of what a training run folder (`runs/<id>/`) or an evaluation
/// folder (`cells/<id>/eval/`) was made from: a folder whose key differs is
/// discarded, one whose key matches is reused or resumed.
pub const INPUTS: &str = "inputs.json";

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

/// One route's score (per-route spread and paired comparisons).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteScore {
    /// Route id in the set.
    pub id: usize,
    /// Scenario type.
    pub scenario: String,
    /// Driving score of the route, 0–100.
    pub score: f64,
}

/// What a model's evaluation gave (from [`crate::eval`]'s report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellMetrics {
    /// Trainable parameters at the experiment's input size.
    pub parameters: i64,
    /// Driving score, 0–100 (mean over routes).
    pub driving_score: f64,
    /// Route completion, percent.
    pub route_completion: f64,
    /// Infraction score (mean penalty), 0–1.
    pub infraction_score: f64,
    /// Share of routes completed without infraction, percent.
    pub success_rate: f64,
    /// Collisions per driven km.
    pub collisions_per_km: f64,
    /// Infractions per driven km.
    pub infractions_per_km: f64,
    /// Every route's driving score, by id.
    pub routes: Vec<RouteScore>,
    /// Open loop on the validation clips: mean waypoint L2 over the
    /// horizons (ADE), metres.
    pub open_loop_l2: Option<f64>,
    /// The same per horizon (waypoint 1 … T, 0.5 s apart), metres; `None`
    /// in done markers written before it was recorded (the report then
    /// reads it from the cell's `eval.json`).
    #[serde(default)]
    pub open_loop_l2_horizons: Option<Vec<f64>>,
    /// Validation samples counted open loop.
    pub open_loop_samples: usize,
    /// The same on the safety-relevant frames only, metres.
    pub safety_l2: Option<f64>,
    /// Safety-relevant frames counted.
    pub safety_frames: usize,
}

/// What the data cell produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataRecord {
    /// Training clip folders (relative to OUT).
    pub train_clips: Vec<String>,
    /// Validation clip folders (relative to OUT).
    pub val_clips: Vec<String>,
    /// Training samples the reader indexed.
    pub train_samples: usize,
    /// Validation samples the reader indexed.
    pub val_samples: usize,
    /// The holdout share that makes the loader hold out exactly the validation clips.
    pub holdout: f64,
    /// The routes: (id, scenario, seed).
    pub routes: Vec<(usize, String, u64)>,
}

/// What a `[[students.select]]` candidate's cell produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionRecord {
    /// The run-config key.
    pub key: String,
    /// The candidate's index in `values`.
    pub index: usize,
    /// The candidate value as TOML text.
    pub value: String,
    /// The metric minimised.
    pub metric: SelectMetric,
    /// Its value on the validation clips (`None` when not finite: a
    /// diverged candidate, never chosen).
    pub score: Option<f64>,
    /// Open-loop ADE on the validation clips, metres (`None` when not finite).
    pub ade: Option<f64>,
    /// Open-loop FDE, metres (`None` when not finite).
    pub fde: Option<f64>,
    /// Waypoint L2 per horizon, metres.
    pub l2: Vec<f64>,
    /// Validation samples counted.
    pub samples: usize,
    /// Driving score on the `[validation_routes]`, 0–100 (`val_ds` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ds: Option<f64>,
    /// Route completion on them, percent (`val_ds` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rc: Option<f64>,
    /// Validation routes driven (`val_ds` only; 0 otherwise).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub routes: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// A cell's done marker (`cells/<id>/done.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellRecord {
    /// The cell id.
    pub id: String,
    /// What the cell is.
    pub kind: CellKind,
    /// Hash of its inputs.
    pub key: String,
    /// The data cell's output.
    pub data: Option<DataRecord>,
    /// The training run folder (relative to OUT).
    pub run: Option<String>,
    /// The evaluated weights (relative to OUT).
    pub weights: Option<String>,
    /// The evaluation folder (relative to OUT).
    pub eval: Option<String>,
    /// Training steps done.
    pub steps: u64,
    /// The training run's `summary.json`.
    pub train: Option<serde_json::Value>,
    /// The evaluation's numbers.
    pub metrics: Option<CellMetrics>,
    /// A `[students.select]` candidate's numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionRecord>,
    /// Wall-clock seconds of the invocation that finished the cell.
    pub seconds: f64,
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
    /// Wall-clock seconds.
    pub seconds: f64,
}

fn key_of(v: &serde_json::Value) -> String {
    format!(
        "{:016x}",
        xxhash_rust::xxh3::xxh3_64(v.to_string().as_bytes())
    )
}

fn rel(out: &Path, p: &Path) -> String {
    p.strip_prefix(out).unwrap_or(p).display().to_string()
}

/// [`rel`] for a clip folder a run recorded, also when the out folder was
/// copied or moved since: a path outside `out` that ends in the data cell's
/// layout `cells/<id>/{train,val}/clips/<clip>` is taken from `cells` on
/// (`/old/out/cells/00-data/val/clips/X` → `cells/00-data/val/clips/X`).
fn rel_moved(out: &Path, p: &Path) -> String {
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

/// Reads a cell's done marker (`None` when absent or unreadable).
pub fn read_record(out: &Path, id: &str) -> Option<CellRecord> {
    let t = std::fs::read(out.join("cells").join(id).join(DONE)).ok()?;
    serde_json::from_slice(&t).ok()
}

fn write_record(out: &Path, r: &CellRecord) -> Result<()> {
    let p = out.join("cells").join(&r.id).join(DONE);
    let text = serde_json::to_string_pretty(r).map_err(|e| ExperimentError::json(&p, e))?;
    crate::state::write_atomic(&p, text.as_bytes())?;
    Ok(())
}

fn clear(dir: &Path) -> Result<()> {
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
/// `allow_config_change`) and records `cfg` in it. Returns the config the
/// folder recorded before, if any.
fn prepare_out(cfg: &ExperimentConfig, opts: &Options) -> Result<Option<ExperimentConfig>> {
    let path = opts.out.join(EXPERIMENT_TOML);
    let mut recorded = None;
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
        recorded = Some(old);
    }
    std::fs::create_dir_all(opts.out.join("cells"))
        .map_err(|e| ExperimentError::io(&opts.out, e))?;
    crate::state::write_atomic(&path, cfg.to_toml()?.as_bytes())?;
    Ok(recorded)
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

/// An out folder written by a runner that kept one key per cell (before
/// training and evaluation inputs had keys of their own): the config it
/// recorded and its done markers, read before this invocation rewrites them.
struct Legacy {
    cfg: ExperimentConfig,
    records: std::collections::HashMap<String, CellRecord>,
}

struct Ctx<'a> {
    cfg: &'a ExperimentConfig,
    opts: &'a Options,
    log: &'a mut dyn FnMut(&str),
    executed: Vec<String>,
    reused: Vec<String>,
    legacy: Option<Legacy>,
}

impl Ctx<'_> {
    /// The cell's current record when its key matches; a stale cell is
    /// refused, or with `allow_config_change` loses its done marker: what
    /// its folders hold is then kept where its own key still matches (the
    /// recorded clips, the training run, the evaluation's route files) and
    /// redone where not.
    fn current(&mut self, id: &str, key: &str) -> Result<Option<CellRecord>> {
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

fn data_cell(ctx: &mut Ctx, id: &str) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = &ctx.opts.out;
    let key = data_key(cfg);
    if let Some(r) = ctx.current(id, &key)? {
        return Ok(r);
    }
    let started = Instant::now();
    (ctx.log)(&format!("[{id}] recording clips and fixing the route set"));
    let (train_set, val_set) = clip_sets(cfg);
    data::check_clips_disjoint(&train_set, &val_set)?;
    let routes = data::routes(cfg.routes.per_type, cfg.routes.seed, cfg.routes.limit);
    let mut seeds = train_set.clip_seeds();
    seeds.extend(val_set.clip_seeds());
    data::check_routes_unseen(&routes, &seeds)?;
    let dir = out.join("cells").join(id);
    for (set, sub) in [(&train_set, "train"), (&val_set, "val")] {
        match data::ensure_clips(set, &dir.join(sub), &|_, _, _| {})? {
            data::Recorded::Cached => (ctx.log)(&format!("[{id}] {sub} clips: already recorded")),
            data::Recorded::Fresh(infos) => {
                (ctx.log)(&format!(
                    "[{id}] {sub} clips: {} recorded ({} frames)",
                    infos.len(),
                    infos.iter().map(|i| i.frames).sum::<usize>()
                ));
                let waiting: Vec<&str> = infos
                    .iter()
                    .filter(|i| i.ends_waiting)
                    .map(|i| i.name.as_str())
                    .collect();
                if !waiting.is_empty() {
                    (ctx.log)(&format!(
                        "[{id}] warning: {} {sub} clip(s) end at the frame limit while the expert waits, with no start after the wait (raise [data] frames): {}",
                        waiting.len(),
                        waiting.join(", ")
                    ));
                }
            }
        }
    }
    // The reader's view: every validation clip must give samples, so that
    // the holdout split takes exactly them.
    let probe = cfg.run_config(None, cfg.teacher.seed, 0.2)?;
    let open = |sub: &str| bkd_data::Dataset::open(&dir.join(sub), probe.validation_data());
    let (tr, va) = (open("train")?, open("val")?);
    if va.clips.len() != cfg.data.val_clips {
        return Err(ExperimentError::Refused(format!(
            "{}: the reader indexed {} of {} validation clips (skips: {:?}); record more frames per clip",
            dir.join("val").display(),
            va.clips.len(),
            cfg.data.val_clips,
            va.index_report
        )));
    }
    if tr.clips.is_empty() {
        return Err(ExperimentError::Refused(format!(
            "{}: no training clip gives a sample",
            dir.join("train").display()
        )));
    }
    let names = |ds: &bkd_data::Dataset| -> Vec<String> {
        let mut v: Vec<String> = ds.clips.iter().map(|c| rel(out, &c.dir)).collect();
        v.sort();
        v
    };
    let rec = CellRecord {
        id: id.into(),
        kind: CellKind::Data,
        key,
        data: Some(DataRecord {
            train_clips: names(&tr),
            val_clips: names(&va),
            train_samples: tr.len(),
            val_samples: va.len(),
            holdout: plan::holdout_for(tr.clips.len(), va.clips.len()),
            routes: routes
                .iter()
                .map(|r| (r.id, r.kind.name().to_string(), r.seed))
                .collect(),
        }),
        run: None,
        weights: None,
        eval: None,
        steps: 0,
        train: None,
        metrics: None,
        selection: None,
        seconds: started.elapsed().as_secs_f64(),
    };
    write_record(out, &rec)?;
    ctx.executed.push(id.into());
    Ok(rec)
}

/// Another folder beside `run_dir` (in `OUT/runs/`) holding a finished run
/// of the same training key and config: a `[[students.select]]` candidate
/// and the student cell that takes its value train the same run.
fn finished_twin(run_dir: &Path, key: &str, config: &str) -> Option<PathBuf> {
    let parent = run_dir.parent()?;
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(parent)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir() && p != run_dir)
        .collect();
    dirs.sort();
    dirs.into_iter().find(|d| {
        read_key(d).as_deref() == Some(key)
            && std::fs::read_to_string(d.join(files::CONFIG))
                .ok()
                .as_deref()
                == Some(config)
            && d.join(files::MODEL).is_file()
            && std::fs::read(d.join(files::SUMMARY))
                .ok()
                .and_then(|t| serde_json::from_slice::<serde_json::Value>(&t).ok())
                .is_some_and(|v| v["finished"].as_bool() == Some(true))
    })
}

/// Copies a finished run folder (without its checkpoints, which only a
/// resume needs) to `to`, the key file last.
fn copy_finished_run(from: &Path, to: &Path) -> Result<()> {
    fn copy_dir(from: &Path, to: &Path, skip: &[&str]) -> Result<()> {
        std::fs::create_dir_all(to).map_err(|e| ExperimentError::io(to, e))?;
        for e in std::fs::read_dir(from).map_err(|e| ExperimentError::io(from, e))? {
            let e = e.map_err(|e| ExperimentError::io(from, e))?;
            let name = e.file_name();
            if skip.iter().any(|s| name == *s) {
                continue;
            }
            let (src, dst) = (e.path(), to.join(&name));
            if src.is_dir() {
                copy_dir(&src, &dst, &[])?;
            } else {
                std::fs::copy(&src, &dst).map_err(|e| ExperimentError::io(&dst, e))?;
            }
        }
        Ok(())
    }
    copy_dir(from, to, &[crate::state::CHECKPOINTS_DIR, INPUTS])?;
    std::fs::copy(from.join(INPUTS), to.join(INPUTS)).map_err(|e| ExperimentError::io(to, e))?;
    Ok(())
}

/// Trains (or resumes, or reuses) the run of `rc` in `run_dir`; returns its
/// summary. A finished run of the same inputs in another folder of
/// `OUT/runs/` is copied instead of trained again.
fn train_run(
    ctx: &mut Ctx,
    id: &str,
    (rc, train_key): (&RunConfig, &str),
    run_dir: &Path,
    data_root: &Path,
    teacher: Option<PathBuf>,
) -> Result<serde_json::Value> {
    let opts = RunOptions {
        data: data_root.to_path_buf(),
        out: run_dir.to_path_buf(),
        teacher,
        device: ctx.opts.device,
        progress: ctx.opts.progress,
        stop_after: None,
        inject_nan_at: Vec::new(),
    };
    let want = rc.to_toml()?;
    let same = std::fs::read_to_string(run_dir.join(files::CONFIG))
        .ok()
        .as_deref()
        == Some(want.as_str())
        && read_key(run_dir).as_deref() == Some(train_key);
    let summary_path = run_dir.join(files::SUMMARY);
    if same
        && run_dir.join(files::MODEL).exists()
        && let Ok(t) = std::fs::read(&summary_path)
        && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&t)
        && v["finished"].as_bool() == Some(true)
    {
        (ctx.log)(&format!("[{id}] training: finished run reused"));
        return Ok(v);
    }
    if !same && let Some(other) = finished_twin(run_dir, train_key, &want) {
        clear(run_dir)?;
        copy_finished_run(&other, run_dir)?;
        (ctx.log)(&format!(
            "[{id}] training: {} finished with the same inputs; copied, not retrained",
            other.display()
        ));
        let t = std::fs::read(&summary_path).map_err(|e| ExperimentError::io(&summary_path, e))?;
        let mut v: serde_json::Value =
            serde_json::from_slice(&t).map_err(|e| ExperimentError::json(&summary_path, e))?;
        v["model"] = serde_json::Value::String(run_dir.join(files::MODEL).display().to_string());
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| ExperimentError::json(&summary_path, e))?;
        crate::state::write_atomic(&summary_path, text.as_bytes())?;
        return Ok(v);
    }
    let s = if same && crate::state::latest(run_dir)?.is_some() {
        (ctx.log)(&format!(
            "[{id}] training: resuming {} from its newest checkpoint",
            run_dir.display()
        ));
        train::resume(&opts)?
    } else {
        clear(run_dir)?;
        write_key(run_dir, train_key)?;
        (ctx.log)(&format!("[{id}] training -> {}", run_dir.display()));
        train::train(rc, &opts)?
    };
    serde_json::to_value(&s).map_err(|e| ExperimentError::json(&summary_path, e))
}

/// The value each `[[students.select]]` (by index) chose per student size
/// (its index in `values`), for those whose candidates are all done.
pub type Chosen = std::collections::BTreeMap<(usize, bkd_tcp::Preset), usize>;

/// The candidate the `spec`-th selection `sel` chooses among the done
/// `records` of `size`'s candidate cells: the best finite score (the
/// lowest, or the highest for a maximised metric), the first on a tie. `None` while a candidate is not done; refused when none
/// has a finite score.
pub fn choose(
    spec: usize,
    sel: &SelectSpec,
    size: bkd_tcp::Preset,
    records: &[CellRecord],
) -> Result<Option<usize>> {
    let mut scores = vec![None; sel.values.len()];
    for r in records {
        if let (
            CellKind::Select {
                spec: i,
                size: s,
                value,
                ..
            },
            Some(x),
        ) = (r.kind, &r.selection)
            && (i, s) == (spec, size)
            && value < scores.len()
        {
            scores[value] = Some(x.score);
        }
    }
    if scores.iter().any(Option::is_none) {
        return Ok(None);
    }
    let mut best: Option<(usize, f64)> = None;
    for (k, v) in scores.into_iter().enumerate() {
        if let Some(Some(v)) = v
            && v.is_finite()
            && best.is_none_or(|(_, b)| if sel.metric.maximised() { v > b } else { v < b })
        {
            best = Some((k, v));
        }
    }
    match best {
        Some((k, _)) => Ok(Some(k)),
        None => Err(ExperimentError::Refused(format!(
            "students.select[{spec}] for {size}: no candidate of {} has a finite validation {}",
            sel.key,
            sel.metric.name()
        ))),
    }
}

/// The run config of a model cell and whether it distils; a student of a
/// variant that takes a `[[students.select]]` value gets the `chosen` one
/// (refused when its size has none yet).
fn cell_run_config(
    cfg: &ExperimentConfig,
    cell: &Cell,
    holdout: f64,
    chosen: &Chosen,
) -> Result<(RunConfig, bool)> {
    match cell.kind {
        CellKind::Teacher { .. } => Ok((cfg.run_config(None, cfg.teacher.seed, holdout)?, false)),
        CellKind::Select {
            spec,
            size,
            variant,
            seed,
            value,
        } => {
            let sel = cfg.students.select.get(spec).ok_or_else(|| {
                ExperimentError::Refused(format!(
                    "{}: the config has no students.select[{spec}]",
                    cell.id
                ))
            })?;
            Ok((
                cfg.run_config_with(
                    Some((size, variant)),
                    seed,
                    holdout,
                    Some(&sel.override_of(value)),
                )?,
                variant.spec().distill,
            ))
        }
        CellKind::Student {
            size,
            variant,
            seed,
        } => {
            let select = match cfg
                .students
                .select
                .iter()
                .position(|s| s.apply_to.contains(&variant))
            {
                Some(i) => {
                    let sel = &cfg.students.select[i];
                    let k = chosen.get(&(i, size)).ok_or_else(|| {
                        ExperimentError::Refused(format!(
                            "{}: {} for {size} is not chosen yet (the cells of students.select[{i}] are not all done)",
                            cell.id, sel.key
                        ))
                    })?;
                    Some(sel.override_of(*k))
                }
                None => None,
            };
            Ok((
                cfg.run_config_with(Some((size, variant)), seed, holdout, select.as_deref())?,
                variant.spec().distill,
            ))
        }
        CellKind::Data => Err(ExperimentError::Refused(format!(
            "{}: the data cell is not a model cell",
            cell.id
        ))),
    }
}

/// The data cell's key: `[data]` and `[routes]`.
fn data_key(cfg: &ExperimentConfig) -> String {
    key_of(&serde_json::json!({"data": cfg.data, "routes": cfg.routes}))
}

/// The teacher the distilled students learn from: its weights file and
/// that file's content hash (FNV-1a 64, part of every distilled student's
/// training key), hashed once per invocation rather than once per student.
struct Teacher {
    weights: PathBuf,
    fnv1a64: String,
}

impl Teacher {
    /// The teacher of the done marker `rec` (its weights relative to `out`).
    fn of(out: &Path, rec: &CellRecord) -> Result<Self> {
        let w = rec.weights.as_deref().ok_or_else(|| {
            ExperimentError::Refused(format!("the teacher cell {} recorded no weights", rec.id))
        })?;
        let weights = out.join(w);
        let fnv1a64 = bkd_sim::eval::file_fnv1a64(&weights)?;
        Ok(Teacher { weights, fnv1a64 })
    }
}

/// A model cell's three keys, each a hash of what one of its products is
/// made from, so that a config change redoes only what it touches.
struct CellKeys {
    /// The training run: the recorded clips (`[data]`), the run config and,
    /// for a distilled student, the teacher's weights by content.
    train: String,
    /// The evaluation folder: the training key, the route seed, the
    /// closed-loop settings and the evaluation's version. Not the route
    /// count: a larger set extends the same one, and the route files
    /// already driven are reused.
    eval: String,
    /// The done marker: the evaluation key and the route set.
    cell: String,
}

impl CellKeys {
    fn new(cfg: &ExperimentConfig, rc: &RunConfig, teacher: Option<&Teacher>) -> Result<Self> {
        let teacher = teacher.map(|t| &t.fnv1a64);
        let train = key_of(&serde_json::json!({
            "data": cfg.data, "run": rc.to_toml()?, "teacher_weights_fnv1a64": teacher,
        }));
        let eval = key_of(&serde_json::json!({
            "train": train, "route_seed": cfg.routes.seed,
            "closed_loop": cfg.closed_loop, "evaluation": evaluate::VERSION,
        }));
        let cell = key_of(&serde_json::json!({"eval": eval, "routes": cfg.routes}));
        Ok(CellKeys { train, eval, cell })
    }
}

fn read_key(dir: &Path) -> Option<String> {
    let t = std::fs::read(dir.join(INPUTS)).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&t).ok()?;
    v["key"].as_str().map(str::to_string)
}

fn write_key(dir: &Path, key: &str) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    let text = serde_json::json!({ "key": key }).to_string();
    crate::state::write_atomic(&dir.join(INPUTS), text.as_bytes())?;
    Ok(())
}

/// The done-marker key of a model cell as the runner computed it before
/// training and evaluation had keys of their own: one hash of the data
/// cell's key, the teacher cell's key (distilled students), the run config,
/// the closed-loop settings and the evaluation's version.
fn legacy_key(old: &Legacy, cell: &Cell) -> Option<String> {
    let data = old.records.values().find(|r| r.kind == CellKind::Data)?;
    let (rc, distil) =
        cell_run_config(&old.cfg, cell, data.data.as_ref()?.holdout, &Chosen::new()).ok()?;
    let upstream = if distil {
        Some(
            old.records
                .values()
                .find(|r| matches!(r.kind, CellKind::Teacher { .. }))?
                .key
                .clone(),
        )
    } else {
        None
    };
    Some(key_of(&serde_json::json!({
        "data": data.key, "teacher": upstream, "run": rc.to_toml().ok()?,
        "closed_loop": old.cfg.closed_loop, "evaluation": evaluate::VERSION,
    })))
}

/// Gives the training run and evaluation folders that an older runner
/// finished (no key files) their keys, before any cell runs, where the done
/// marker proves they were made from the same inputs: the marker's key is
/// the old formula over the config the folder recorded (and over the done
/// markers as they were, read before this invocation rewrites any), and
/// that config's `[data]` equals the current one. A distilled student's
/// training key takes the teacher's weights as they are now, so if the
/// teacher is retrained after all, the student is too. The evaluation
/// folder is adopted only when the route seed and the closed-loop settings
/// are also unchanged. Anything else is left without keys and so redone.
fn adopt_legacy(ctx: &mut Ctx, cells: &[Cell]) -> Result<()> {
    let Some(old) = &ctx.legacy else {
        return Ok(());
    };
    let out = &ctx.opts.out;
    let Some(holdout) = old
        .records
        .values()
        .find(|r| r.kind == CellKind::Data)
        .and_then(|r| r.data.as_ref())
        .map(|d| d.holdout)
    else {
        return Ok(());
    };
    if old.cfg.data != ctx.cfg.data {
        return Ok(());
    }
    let teacher = match old
        .records
        .values()
        .find(|r| matches!(r.kind, CellKind::Teacher { .. }))
    {
        Some(t) if t.weights.as_deref().is_some_and(|w| out.join(w).is_file()) => {
            Some(Teacher::of(out, t)?)
        }
        _ => None,
    };
    let eval_same =
        old.cfg.routes.seed == ctx.cfg.routes.seed && old.cfg.closed_loop == ctx.cfg.closed_loop;
    let mut adopted = Vec::new();
    for cell in cells.iter().filter(|c| c.kind != CellKind::Data) {
        let run_dir = out.join("runs").join(&cell.id);
        let eval_dir = out.join("cells").join(&cell.id).join("eval");
        if run_dir.join(INPUTS).exists() || !run_dir.join(files::CONFIG).exists() {
            continue;
        }
        let Some(rec) = old.records.get(&cell.id) else {
            continue;
        };
        if legacy_key(old, cell).as_deref() != Some(rec.key.as_str()) {
            continue;
        }
        // an older runner had no [students.select]: a cell whose config
        // depends on a choice not made yet is not adopted
        let Ok((rc, distil)) = cell_run_config(ctx.cfg, cell, holdout, &Chosen::new()) else {
            continue;
        };
        let keys = match (distil, &teacher) {
            (false, _) => CellKeys::new(ctx.cfg, &rc, None)?,
            (true, Some(t)) => CellKeys::new(ctx.cfg, &rc, Some(t))?,
            (true, None) => continue,
        };
        write_key(&run_dir, &keys.train)?;
        if eval_same && eval_dir.is_dir() && !eval_dir.join(INPUTS).exists() {
            write_key(&eval_dir, &keys.eval)?;
        }
        adopted.push(cell.id.clone());
    }
    if !adopted.is_empty() {
        (ctx.log)(&format!(
            "folders of an earlier runner adopted (their done markers match their inputs): {}",
            adopted.join(", ")
        ));
    }
    Ok(())
}

fn parameters(m: &TcpConfig) -> Result<i64> {
    let model = bkd_tcp::weights::TcpModel::new(m, Device::Cpu)?;
    Ok(bkd_tcp::model::parameter_count(&model.vs))
}

/// The teacher a cell learns from: `None` when it does not distil; refused
/// when it distils and the plan has none.
fn teacher_of<'a>(
    cell: &Cell,
    distil: bool,
    teacher: Option<&'a Teacher>,
) -> Result<Option<&'a Teacher>> {
    match (distil, teacher) {
        (false, _) => Ok(None),
        (true, Some(t)) => Ok(Some(t)),
        (true, None) => Err(ExperimentError::Refused(format!(
            "{} distils but the plan has no teacher",
            cell.id
        ))),
    }
}

/// Refuses a training run whose loader did not hold out exactly the
/// validation clips of the data cell.
fn check_held_out(out: &Path, run_dir: &Path, d: &DataRecord) -> Result<()> {
    let run_json = run_dir.join(files::RUN);
    let run: serde_json::Value = std::fs::read(&run_json)
        .ok()
        .and_then(|t| serde_json::from_slice(&t).ok())
        .ok_or_else(|| ExperimentError::json(&run_json, "missing or not JSON"))?;
    let mut held: Vec<String> = run["val_clips"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str())
                .map(|s| rel_moved(out, Path::new(s)))
                .collect()
        })
        .unwrap_or_default();
    held.sort();
    if held != d.val_clips {
        return Err(ExperimentError::Refused(format!(
            "{}: the run held out {held:?}, not the validation clips {:?}",
            run_json.display(),
            d.val_clips
        )));
    }
    Ok(())
}

/// The done-marker key of a `[[students.select]]` candidate: its training
/// key, the metric and the evaluation's version, and for a metric that
/// drives, the validation routes, the closed-loop settings and the camera
/// (an open-loop metric's key names no route set: it is never driven).
fn select_key(cfg: &ExperimentConfig, metric: SelectMetric, train: &str) -> String {
    if metric.drives() {
        return key_of(&serde_json::json!({
            "train": train,
            "metric": metric,
            "evaluation": evaluate::VERSION,
            "validation_routes": cfg.validation_routes,
            "closed_loop": cfg.closed_loop,
            "camera": [cfg.data.camera_width, cfg.data.camera_height],
        }));
    }
    key_of(&serde_json::json!({
        "train": train,
        "metric": metric,
        "evaluation": evaluate::VERSION,
    }))
}

/// A `[[students.select]]` candidate: trained like a student, evaluated
/// open loop on the validation clips, and for `val_ds` driven on the
/// `[validation_routes]` (never on the test routes).
fn select_cell(
    ctx: &mut Ctx,
    cell: &Cell,
    data: &CellRecord,
    teacher: Option<&Teacher>,
) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = ctx.opts.out.clone();
    let CellKind::Select { spec, value, .. } = cell.kind else {
        return Err(ExperimentError::Refused(format!(
            "{}: not a [[students.select]] cell",
            cell.id
        )));
    };
    let sel = cfg.students.select.get(spec).ok_or_else(|| {
        ExperimentError::Refused(format!("{}: no students.select[{spec}]", cell.id))
    })?;
    let d = data
        .data
        .as_ref()
        .ok_or_else(|| ExperimentError::Refused("the data cell's record has no data".into()))?;
    let (rc, distil) = cell_run_config(cfg, cell, d.holdout, &Chosen::new())?;
    let teacher = teacher_of(cell, distil, teacher)?;
    let keys = CellKeys::new(cfg, &rc, teacher)?;
    let key = select_key(cfg, sel.metric, &keys.train);
    if let Some(r) = ctx.current(&cell.id, &key)? {
        return Ok(r);
    }
    let started = Instant::now();
    let run_dir = out.join("runs").join(&cell.id);
    let data_root = out.join("cells").join(&data.id);
    let eval_dir = out.join("cells").join(&cell.id).join("eval");
    let summary = train_run(
        ctx,
        &cell.id,
        (&rc, &keys.train),
        &run_dir,
        &data_root,
        teacher.map(|t| t.weights.clone()),
    )?;
    check_held_out(&out, &run_dir, d)?;
    let weights = run_dir.join(files::MODEL);
    let eval_key = if sel.metric.drives() {
        // the closed loop resumes route by route under this key
        key_of(&serde_json::json!({"train": keys.train, "validation_routes": key}))
    } else {
        key_of(&serde_json::json!({"train": keys.train, "open_loop_only": evaluate::VERSION}))
    };
    if read_key(&eval_dir) != Some(eval_key.clone()) {
        clear(&eval_dir)?;
        write_key(&eval_dir, &eval_key)?;
    }
    let val_clips: Vec<PathBuf> = d.val_clips.iter().map(|c| out.join(c)).collect();
    let val_routes = match &cfg.validation_routes {
        Some(v) if sel.metric.drives() => data::routes(v.per_type, v.seed, v.limit),
        _ => Vec::new(),
    };
    let mut m = evaluate::ModelEval::of_run(
        cfg,
        &rc,
        &cell.id,
        &weights,
        &val_clips,
        ctx.opts.device,
        &eval_dir,
    );
    let (o, driven) = match (sel.metric.drives(), &cfg.validation_routes) {
        (false, _) => {
            (ctx.log)(&format!(
                "[{}] evaluating on the validation clips -> {}",
                cell.id,
                eval_dir.display()
            ));
            (evaluate::evaluate_open_loop(&m, ctx.log)?, None)
        }
        (true, None) => {
            return Err(ExperimentError::Refused(format!(
                "{}: {} drives on [validation_routes], which the config lacks",
                cell.id,
                sel.metric.name()
            )));
        }
        (true, Some(v)) => {
            (ctx.log)(&format!(
                "[{}] evaluating on the validation clips and {} validation routes (seed {}) -> {}",
                cell.id,
                val_routes.len(),
                v.seed,
                eval_dir.display()
            ));
            m.routes = &val_routes;
            m.route_seed = v.seed;
            m.per_type = v.per_type;
            m.limit = v.limit;
            let c = evaluate::evaluate_model(&m, ctx.log)?;
            let l2 = c.open_loop_l2_horizons.clone().unwrap_or_default();
            let o = evaluate::OpenLoopNumbers {
                ade: c.open_loop_l2.unwrap_or(f64::NAN),
                fde: l2.last().copied().unwrap_or(f64::NAN),
                l2,
                samples: c.open_loop_samples,
            };
            (o, Some(c))
        }
    };
    let finite = |x: f64| x.is_finite().then_some(x);
    let score = match sel.metric {
        SelectMetric::Ade => o.ade,
        SelectMetric::Fde => o.fde,
        SelectMetric::ValDs => driven.as_ref().map_or(f64::NAN, |c| c.driving_score),
    };
    let rec = CellRecord {
        id: cell.id.clone(),
        kind: cell.kind,
        key,
        data: None,
        run: Some(rel(&out, &run_dir)),
        weights: Some(rel(&out, &weights)),
        eval: Some(rel(&out, &eval_dir)),
        steps: summary["steps"].as_u64().unwrap_or(0),
        train: Some(summary),
        metrics: None,
        selection: Some(SelectionRecord {
            key: sel.key.clone(),
            index: value,
            value: sel.values[value].to_string(),
            metric: sel.metric,
            score: finite(score),
            ade: finite(o.ade),
            fde: finite(o.fde),
            l2: o.l2,
            samples: o.samples,
            ds: driven.as_ref().and_then(|c| finite(c.driving_score)),
            rc: driven.as_ref().and_then(|c| finite(c.route_completion)),
            routes: driven.as_ref().map_or(0, |c| c.routes.len()),
        }),
        seconds: started.elapsed().as_secs_f64(),
    };
    write_record(&out, &rec)?;
    ctx.executed.push(cell.id.clone());
    (ctx.log)(&format!(
        "[{}] done in {:.0} s: validation {} {}",
        cell.id,
        rec.seconds,
        sel.metric.name(),
        rec.selection
            .as_ref()
            .and_then(|x| x.score)
            .map_or("not finite".into(), |v| if sel.metric.maximised() {
                format!("{v:.2}")
            } else {
                format!("{v:.4} m")
            })
    ));
    Ok(rec)
}

/// A training cell: the teacher (`teacher = None`) or a student.
fn model_cell(
    ctx: &mut Ctx,
    cell: &Cell,
    data: &CellRecord,
    teacher: Option<&Teacher>,
    chosen: &Chosen,
) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = ctx.opts.out.clone();
    let d = data
        .data
        .as_ref()
        .ok_or_else(|| ExperimentError::Refused("the data cell's record has no data".into()))?;
    let (rc, distil) = cell_run_config(cfg, cell, d.holdout, chosen)?;
    let teacher = teacher_of(cell, distil, teacher)?;
    let keys = CellKeys::new(cfg, &rc, teacher)?;
    if let Some(r) = ctx.current(&cell.id, &keys.cell)? {
        return Ok(r);
    }
    let started = Instant::now();
    let run_dir = out.join("runs").join(&cell.id);
    let data_root = out.join("cells").join(&data.id);
    let eval_dir = out.join("cells").join(&cell.id).join("eval");
    let summary = train_run(
        ctx,
        &cell.id,
        (&rc, &keys.train),
        &run_dir,
        &data_root,
        teacher.map(|t| t.weights.clone()),
    )?;
    check_held_out(&out, &run_dir, d)?;
    let weights = run_dir.join(files::MODEL);
    // The evaluation folder is kept only when it was made from these
    // weights and closed-loop settings: its route files are then reused,
    // also when the route set grew (a larger `per_type` or `limit` extends
    // the same set).
    if read_key(&eval_dir) != Some(keys.eval.clone()) {
        clear(&eval_dir)?;
        write_key(&eval_dir, &keys.eval)?;
    }
    (ctx.log)(&format!(
        "[{}] evaluating -> {}",
        cell.id,
        eval_dir.display()
    ));
    let val_clips: Vec<PathBuf> = d.val_clips.iter().map(|c| out.join(c)).collect();
    let routes = data::routes(cfg.routes.per_type, cfg.routes.seed, cfg.routes.limit);
    let mut metrics = evaluate::evaluate_model(
        &evaluate::ModelEval {
            routes: &routes,
            ..evaluate::ModelEval::of_run(
                cfg,
                &rc,
                &cell.id,
                &weights,
                &val_clips,
                ctx.opts.device,
                &eval_dir,
            )
        },
        ctx.log,
    )?;
    if metrics.parameters <= 0 {
        metrics.parameters = parameters(&rc.model)?;
    }
    let rec = CellRecord {
        id: cell.id.clone(),
        kind: cell.kind,
        key: keys.cell,
        data: None,
        run: Some(rel(&out, &run_dir)),
        weights: Some(rel(&out, &weights)),
        eval: Some(rel(&out, &eval_dir)),
        steps: summary["steps"].as_u64().unwrap_or(0),
        train: Some(summary),
        metrics: Some(metrics),
        selection: None,
        seconds: started.elapsed().as_secs_f64(),
    };
    write_record(&out, &rec)?;
    ctx.executed.push(cell.id.clone());
    (ctx.log)(&format!(
        "[{}] done in {:.0} s: DS {:.2}",
        cell.id,
        rec.seconds,
        rec.metrics.as_ref().map_or(0.0, |m| m.driving_score)
    ));
    Ok(rec)
}

/// What [`report`] found.
#[derive(Debug, Clone)]
pub struct PartialReport {
    /// Cells whose done marker holds the current key, in plan order.
    pub current: Vec<String>,
    /// Cells without one (never run, unfinished, or done with other inputs).
    pub missing: Vec<String>,
    /// `OUT/results.md`.
    pub results: PathBuf,
}

/// Writes `results.md`, `results.json` and the plot of `cfg` in `out` from
/// the done markers that hold the current key — what a finished run of
/// the same config would report for those cells — and runs nothing: for
/// looking at a long experiment before it ends. Cells without a current
/// marker are left out and listed at the end of `results.md`. Nothing else
/// in `out` is written.
pub fn report(cfg: &ExperimentConfig, out: &Path) -> Result<PartialReport> {
    let cells = plan::plan(cfg)?;
    let data = read_record(out, &cells[0].id).filter(|r| r.key == data_key(cfg));
    let holdout = data
        .as_ref()
        .and_then(|d| d.data.as_ref())
        .map(|d| d.holdout);
    let mut records = Vec::new();
    let mut missing = Vec::new();
    // The current teacher (plan cell 1, before every student), once found.
    let mut teacher: Option<Teacher> = None;
    let mut chosen = Chosen::new();
    for (k, cell) in cells.iter().enumerate() {
        if let CellKind::Student { size, .. } = cell.kind {
            for (i, sel) in cfg.students.select.iter().enumerate() {
                if !chosen.contains_key(&(i, size))
                    && let Ok(Some(v)) = choose(i, sel, size, &records)
                {
                    chosen.insert((i, size), v);
                }
            }
        }
        let rec = match (k, holdout) {
            (0, _) => data.clone(),
            (_, None) => None,
            (_, Some(holdout)) => {
                // a student whose chosen value is not known yet is not done
                let resolved = cell_run_config(cfg, cell, holdout, &chosen).ok();
                let keys = match (resolved, &teacher) {
                    (None, _) => None,
                    (Some((rc, false)), _) => Some(CellKeys::new(cfg, &rc, None)?),
                    (Some((rc, true)), Some(t)) => Some(CellKeys::new(cfg, &rc, Some(t))?),
                    (Some((_, true)), None) => None,
                };
                let want = keys.map(|keys| match cell.kind {
                    CellKind::Select { spec, .. } => select_key(
                        cfg,
                        cfg.students
                            .select
                            .get(spec)
                            .map_or_else(Default::default, |s| s.metric),
                        &keys.train,
                    ),
                    _ => keys.cell,
                });
                let rec =
                    want.and_then(|want| read_record(out, &cell.id).filter(|r| r.key == want));
                if let (Some(r), CellKind::Teacher { .. }) = (&rec, cell.kind) {
                    teacher = Some(Teacher::of(out, r)?);
                }
                rec
            }
        };
        match rec {
            Some(r) => records.push(r),
            None => missing.push(cell.id.clone()),
        }
    }
    let floors = references::load(out);
    let results = results::write(cfg, out, &records, floors.as_ref())?;
    if !missing.is_empty() {
        let mut md =
            std::fs::read_to_string(&results).map_err(|e| ExperimentError::io(&results, e))?;
        md.push_str(&format!(
            "\n## Not done\n\nWritten by `bkd experiment --report` from the cells done so far; these cells of the plan have no current done marker and are not in the tables above: {}.\n",
            missing.join(", ")
        ));
        crate::state::write_atomic(&results, md.as_bytes())?;
    }
    Ok(PartialReport {
        current: records.iter().map(|r| r.id.clone()).collect(),
        missing,
        results,
    })
}

/// Runs (or resumes) the experiment `cfg` in `opts.out`, then writes
/// `results.md`, `results.json` and `ds_vs_params.png` from the cells' done
/// markers. `log` gets one line per cell event.
pub fn run(cfg: &ExperimentConfig, opts: &Options, log: &mut dyn FnMut(&str)) -> Result<RunReport> {
    let started = Instant::now();
    // One writer per experiment folder (its cells' run folders are locked
    // by the training loop in turn).
    let _lock = bkd_core::lock::FolderLock::acquire(&opts.out)?;
    let recorded = prepare_out(cfg, opts)?;
    let cells = plan::plan(cfg)?;
    let legacy = recorded.map(|old| Legacy {
        records: cells
            .iter()
            .filter_map(|c| read_record(&opts.out, &c.id).map(|r| (c.id.clone(), r)))
            .collect(),
        cfg: old,
    });
    let mut ctx = Ctx {
        cfg,
        opts,
        log,
        executed: Vec::new(),
        reused: Vec::new(),
        legacy,
    };
    adopt_legacy(&mut ctx, &cells)?;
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
    let results = results::write(cfg, &opts.out, &records, Some(&floors))?;
    Ok(RunReport {
        executed: ctx.executed,
        reused: ctx.reused,
        results,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(size: bkd_tcp::Preset, value: usize, score: Option<f64>) -> CellRecord {
        CellRecord {
            id: format!("c{value}"),
            kind: CellKind::Select {
                spec: 0,
                size,
                variant: bkd_core::objective::Variant::Bucketkd,
                seed: 0,
                value,
            },
            key: "k".into(),
            data: None,
            run: None,
            weights: None,
            eval: None,
            steps: 1,
            train: None,
            metrics: None,
            selection: Some(SelectionRecord {
                key: "kd.weights.alpha_e".into(),
                index: value,
                value: value.to_string(),
                metric: SelectMetric::Ade,
                score,
                ade: score,
                fde: score,
                l2: vec![],
                samples: 1,
                ds: None,
                rc: None,
                routes: 0,
            }),
            seconds: 0.0,
        }
    }

    #[test]
    fn the_lowest_finite_score_is_chosen_once_every_candidate_is_done() {
        use bkd_tcp::Preset::{Tcp5m, Tcp10m};
        let sel: SelectSpec = toml::from_str(
            "key = \"kd.weights.alpha_e\"\nvalues = [0.1, 0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]",
        )
        .unwrap();
        let mut recs = vec![candidate(Tcp5m, 0, Some(1.2)), candidate(Tcp5m, 1, None)];
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), None, "one not done");
        recs.push(candidate(Tcp5m, 2, Some(1.2)));
        // the diverged one is never chosen; a tie goes to the first value
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(0));
        recs.push(candidate(Tcp10m, 0, Some(0.1)));
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(0), "per size");
        recs[2] = candidate(Tcp5m, 2, Some(0.9));
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(2));
        let diverged: Vec<CellRecord> = (0..3).map(|k| candidate(Tcp5m, k, None)).collect();
        assert!(choose(0, &sel, Tcp5m, &diverged).is_err());
    }

    #[test]
    fn a_driving_score_is_maximised() {
        use bkd_tcp::Preset::Tcp5m;
        let sel: SelectSpec = toml::from_str(
            "key = \"kd.weights.alpha_e\"\nvalues = [0.1, 0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]\nmetric = \"val_ds\"",
        )
        .unwrap();
        let recs = vec![
            candidate(Tcp5m, 0, Some(80.0)),
            candidate(Tcp5m, 1, Some(91.5)),
            candidate(Tcp5m, 2, Some(91.5)),
        ];
        assert_eq!(
            choose(0, &sel, Tcp5m, &recs).unwrap(),
            Some(1),
            "highest, first on a tie"
        );
        let ade = SelectSpec {
            metric: SelectMetric::Ade,
            ..sel
        };
        assert_eq!(choose(0, &ade, Tcp5m, &recs).unwrap(), Some(0), "lowest");
    }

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
