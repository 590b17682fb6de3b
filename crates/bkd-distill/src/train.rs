//! The training loop (`docs/training.md`): plain training of any TCP
//! (variant `none`, the teacher included) and every distillation variant,
//! on the bkd-data loader, with validation on held-out clips, checkpoints,
//! bit-identical resume, the non-finite guard, the teacher-output cache,
//! JSONL logs, PNG curves and a run folder that records what is needed to
//! reproduce the run.
//!
//! Run folder (`RUN/`):
//!
//! | path | what |
//! |---|---|
//! | `config.toml` | the fully resolved [`RunConfig`] (resume reads it) |
//! | `run.json` | commit, libtorch version, device, seed, data root, teacher, clips |
//! | `buckets.toml` | the planning states M1 labels with (fitted edges) |
//! | `log.jsonl` | one record per step and per validation (`crate::log`) |
//! | `curves/loss.png`, `curves/val.png` | curves, redrawn as the run goes |
//! | `checkpoints/` | `step-N/` folders, `last`, `best` (`crate::state`) |
//! | `model.safetensors` | the final model weights (PyTorch keys) |
//! | `summary.json` | the final state, best validation, guard and cache counts |
//!
//! Steps: one step is one batch. Its libtorch seed is
//! `seed_for_step(seed, step)` (dropout, the IB's sampling) and the
//! loader's order is a pure function of (seed, epoch), so a resumed run
//! skips the batches its checkpoint had consumed and then draws exactly
//! what an uninterrupted run would. With gradient accumulation over k
//! batches the optimiser updates after every k-th batch, checkpoints are
//! written only between updates, and the learning rate follows the update
//! count.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use bkd_buckets::fit_edges;
use bkd_buckets::spec::PlanningStates;
use bkd_core::objective::{StatePreset, Variant};
use bkd_data::{Batch, Dataset, Loader, LoaderConfig, SampleId};
use bkd_tcp::TcpInput;
use bkd_tcp::weights::TcpModel;
use serde::Serialize;
use tch::{Device, Tensor};

use crate::cache::{CacheKey, TeacherCache};
use crate::config::{Precision, RunConfig};
use crate::dist::{BatchNormMode, Dist};
use crate::error::{Error, Result};
use crate::grad_norms;
use crate::guard::{Decision, NanGuard};
use crate::log::{LogWriter, StepRecord, ValRecord};
use crate::metrics::{OpenLoop, OpenLoopMetrics};
use crate::optim::{Accumulation, Optimizer};
use crate::state::{self, CheckpointParts, TrainState};
use crate::step::{Distiller, TeacherOutputs};

/// File names inside a run folder.
pub mod files {
    /// The resolved config.
    pub const CONFIG: &str = "config.toml";
    /// Provenance.
    pub const RUN: &str = "run.json";
    /// The planning states used.
    pub const BUCKETS: &str = "buckets.toml";
    /// The JSONL log.
    pub const LOG: &str = "log.jsonl";
    /// The curves folder.
    pub const CURVES: &str = "curves";
    /// The final weights.
    pub const MODEL: &str = "model.safetensors";
    /// The summary.
    pub const SUMMARY: &str = "summary.json";
}

/// Where and how to run (what is not part of the config).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Data root (Bench2Drive layout).
    pub data: PathBuf,
    /// The run folder.
    pub out: PathBuf,
    /// The teacher's weights (distillation).
    pub teacher: Option<PathBuf>,
    /// The device.
    pub device: Device,
    /// Show a progress bar (terminal) or print progress lines.
    pub progress: bool,
    /// Run at most this many steps in this invocation, then return as if
    /// interrupted (smoke runs; `--resume` continues); `None`: to the budget.
    pub stop_after: Option<u64>,
    /// Fault injection, for testing the non-finite guard end to end: at
    /// these global steps the batch's `state` is replaced by NaN before the
    /// forward pass (the reader itself never lets a non-finite value
    /// through). Empty in real runs.
    pub inject_nan_at: Vec<u64>,
}

/// What a finished (or stopped) run reports; also `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// The variant.
    pub variant: Variant,
    /// Steps done.
    pub steps: u64,
    /// Epochs completed.
    pub epochs: usize,
    /// Whether the budget was reached (false when stopped early).
    pub finished: bool,
    /// Total objective of this invocation's first non-skipped step.
    pub first_loss: Option<f64>,
    /// Mean total objective over the last ≤ 50 non-skipped steps.
    pub last_loss: Option<f64>,
    /// Best validation loss.
    pub best_val_loss: Option<f64>,
    /// Step of the best validation.
    pub best_step: Option<u64>,
    /// The last validation's metrics (this invocation).
    pub last_val: Option<OpenLoopMetrics>,
    /// Skipped (non-finite) steps of the whole run.
    pub skipped_steps: usize,
    /// Skips by the term that went non-finite.
    pub skipped_by_term: BTreeMap<String, usize>,
    /// Teacher-cache hits: samples whose teacher outputs were read instead
    /// of computed (a partly cached batch runs the teacher on its other
    /// rows only).
    pub cache_hits: u64,
    /// Teacher-cache misses: samples computed live and stored.
    pub cache_misses: u64,
    /// Share of step time spent waiting for data (this invocation).
    pub data_wait_share: f64,
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples.
    pub val_samples: usize,
    /// The final weights file.
    pub model: PathBuf,
    /// Wall-clock seconds of this invocation.
    pub seconds: f64,
}

/// The commit this binary was built from (`git rev-parse HEAD` of the
/// checkout at build time, `-dirty` when tracked files differed from it),
/// or `unknown` when it was built outside a git checkout. Not the current
/// directory's commit: a binary run from elsewhere, or after later commits,
/// still reports its own.
pub fn git_commit() -> String {
    env!("BKD_BUILD_COMMIT").to_string()
}

/// libtorch's version from the `build-version` file of the `LIBTORCH`
/// folder (as `bkd env` reports it), or `unknown`.
pub fn libtorch_version() -> String {
    std::env::var("LIBTORCH")
        .ok()
        .map(PathBuf::from)
        .and_then(|p| std::fs::read_to_string(p.join("build-version")).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// Splits the clips of `ds` into training and held-out validation clip
/// folders: the last `ceil(holdout · n)` clips in name order (at least one
/// when `holdout > 0` and n ≥ 2, never all), the rest for training.
pub fn split_clips(ds: &Dataset, holdout: f64) -> (Vec<PathBuf>, Vec<PathBuf>) {
    let mut dirs: Vec<PathBuf> = ds.clips.iter().map(|c| c.dir.clone()).collect();
    dirs.sort();
    let n = dirs.len();
    let n_val = if holdout > 0.0 && n >= 2 {
        ((holdout * n as f64).ceil() as usize).clamp(1, n - 1)
    } else {
        0
    };
    let val = dirs.split_off(n - n_val);
    (dirs, val)
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    state::write_atomic(path, text.as_bytes())
}

/// Restores named tensors into `vars` (same names and shapes), in place.
fn restore(vars: &[(String, Tensor)], saved: Vec<(String, Tensor)>, what: &Path) -> Result<()> {
    let saved: BTreeMap<String, Tensor> = saved.into_iter().collect();
    let bad = |detail: String| Error::Checkpoint {
        path: what.to_path_buf(),
        detail,
    };
    if saved.len() != vars.len() {
        return Err(bad(format!(
            "{} tensors saved, the model has {}",
            saved.len(),
            vars.len()
        )));
    }
    tch::no_grad(|| -> Result<()> {
        for (k, v) in vars {
            let s = saved
                .get(k)
                .ok_or_else(|| bad(format!("no tensor '{k}'")))?;
            if s.size() != v.size() {
                return Err(bad(format!(
                    "'{k}': shape {:?}, the model has {:?}",
                    s.size(),
                    v.size()
                )));
            }
            let mut v = v.shallow_clone();
            v.f_copy_(&s.f_to_device(v.device())?.f_to_kind(v.kind())?)?;
        }
        Ok(())
    })
}

/// The named variables of a store (PyTorch keys), sorted.
fn named(vs: &tch::nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<_> = vs.variables().into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Collects the scene facts of every training sample (one pass of the
/// reader) and fits the planning states' bucket edges to them.
fn fit_states(loader: &Loader, states: &PlanningStates) -> Result<PlanningStates> {
    let mut facts = Vec::new();
    for b in loader.epoch(0) {
        facts.extend(b?.facts);
    }
    let (fitted, _) = fit_edges(states, &facts)?;
    Ok(fitted)
}

/// Starts a new run in `opts.out` (which must not hold a run yet).
pub fn train(cfg: &RunConfig, opts: &RunOptions) -> Result<Summary> {
    train_dist(cfg, opts, &Dist::single())
}

/// [`train`] as one rank of a data-parallel job (`crate::dist`,
/// docs/distributed.md); with [`Dist::single`] it is [`train`]. Only rank
/// 0 writes the run folder.
pub fn train_dist(cfg: &RunConfig, opts: &RunOptions, dist: &Dist) -> Result<Summary> {
    cfg.validate()?;
    if !dist.is_main() {
        return run_loop(cfg, opts, false, dist);
    }
    // One writer per run folder, taken before anything is looked at or
    // written: of two runs started together on one folder, the second fails
    // here naming the first.
    let _lock = bkd_core::lock::FolderLock::acquire(&opts.out)?;
    if opts.out.join(files::CONFIG).exists() {
        return Err(Error::config(
            "out",
            format!(
                "{} already holds a run; pass --resume to continue it or choose another folder",
                opts.out.display()
            ),
        ));
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
    write_file(&opts.out.join(files::CONFIG), &cfg.to_toml()?)?;
    run_loop(cfg, opts, false, dist)
}

/// Continues the run in `opts.out` from its newest complete checkpoint,
/// with the config it was started with (`RUN/config.toml`).
pub fn resume(opts: &RunOptions) -> Result<Summary> {
    resume_dist(opts, &Dist::single())
}

/// [`resume`] as one rank of a data-parallel job; the number of ranks may
/// differ from the run's so far (docs/distributed.md, "Resuming"). Every
/// rank reads the run folder (shared storage across machines).
pub fn resume_dist(opts: &RunOptions, dist: &Dist) -> Result<Summary> {
    let _lock = dist
        .is_main()
        .then(|| bkd_core::lock::FolderLock::acquire(&opts.out))
        .transpose()?;
    let cfg = RunConfig::load(&opts.out.join(files::CONFIG), &[])?;
    run_loop(&cfg, opts, true, dist)
}

/// `TrainState::extra` key of the number of ranks that wrote a
/// checkpoint (absent: one); `batch_in_epoch` counts its global batches.
const WORLD_SIZE_KEY: &str = "world_size";

struct Progress {
    bar: Option<indicatif::ProgressBar>,
    every: u64,
    enabled: bool,
}

impl Progress {
    fn new(enabled: bool, total: u64, done: u64, every: u64) -> Self {
        let bar = (enabled && std::io::stdout().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} steps, ETA {eta} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_position(done);
            b
        });
        Self {
            bar,
            every,
            enabled,
        }
    }

    fn step(&self, step: u64, total: u64, loss: f64, sps: f64) {
        match &self.bar {
            Some(b) => {
                b.set_position(step);
                b.set_message(format!("loss {loss:.4}, {sps:.1} samples/s"));
            }
            None if self.enabled && (step.is_multiple_of(self.every) || step == total) => {
                println!("step {step}/{total}: loss {loss:.4}, {sps:.1} samples/s");
            }
            None => {}
        }
    }

    fn line(&self, s: &str) {
        match &self.bar {
            Some(b) => b.println(s),
            None if self.enabled => println!("{s}"),
            None => {}
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// The validation pass: the model in eval mode over the held-out loader.
pub fn validate(model: &TcpModel, loader: &Loader, device: Device) -> Result<OpenLoopMetrics> {
    let mut acc = OpenLoop::new();
    validate_with(model, loader, device, &mut |out, b| {
        acc.update(out, b, None)
    })?;
    Ok(acc.finish())
}

/// The validation pass with a hook: the model in eval mode (no grad) over
/// one epoch of `loader` (its order), each batch moved to `device`, and
/// `each(output, batch)` called per batch (e.g. several
/// [`OpenLoop`] accumulators with different masks, `bkd_eval`).
/// Returns the epoch's skip report (samples the reader skipped).
pub fn validate_with(
    model: &TcpModel,
    loader: &Loader,
    device: Device,
    each: &mut dyn FnMut(&bkd_tcp::model::TcpOutput, &Batch) -> Result<()>,
) -> Result<bkd_data::SkipReport> {
    let mut it = loader.epoch(0);
    for b in it.by_ref() {
        let b = b?.to_device(device);
        let out = tch::no_grad(|| model.model.forward(&b.tcp_input(), false));
        each(&out, &b)?;
    }
    Ok(it.report().clone())
}

/// The teacher's outputs for a batch from the cache, or computed live
/// and stored; `None` without a cache (the step runs the teacher itself).
fn teacher_for_batch(
    d: &Distiller,
    cache: Option<&TeacherCache>,
    b: &Batch,
) -> Result<Option<TeacherOutputs>> {
    let Some(cache) = cache else {
        return Ok(None);
    };
    teacher_from_cache(d, cache, &b.ids, &b.tcp_input())
}

/// The teacher cache's folder when `[cache] dir` is not set: one folder per
/// key under `teacher-cache/` beside the run folder
/// (`teacher-cache/<first 16 hex digits of the key's digest>`), so runs on
/// the same teacher and data share entries, and runs whose outputs differ
/// (with and without M1's IB tap input, another teacher) keep theirs
/// instead of emptying each other's folder.
pub fn default_cache_dir(out: &Path, key: &CacheKey) -> PathBuf {
    let digest = format!("{:032x}", key.digest());
    out.parent()
        .unwrap_or(Path::new("."))
        .join("teacher-cache")
        .join(&digest[..16])
}

/// Selects rows `idx` (dimension 0) of every tensor of a TCP input.
fn select_rows(x: &TcpInput, idx: &Tensor) -> Result<TcpInput> {
    Ok(TcpInput {
        image: x.image.f_index_select(0, idx)?,
        state: x.state.f_index_select(0, idx)?,
        target_point: x.target_point.f_index_select(0, idx)?,
    })
}

/// The teacher's outputs for the batch `ids` / `x` with the cache: rows the
/// cache holds are read, the teacher runs only on the others (rows of `x`
/// selected with `index_select`), those are stored, and the outputs are
/// assembled in the batch's row order. With no row held it is one forward
/// on the whole batch, as without a cache.
///
/// The teacher runs in evaluation mode (BatchNorm running statistics, no
/// dropout), so a row's outputs do not depend on the other rows of its
/// batch: the assembled outputs can differ from a whole-batch forward only
/// by the floating-point reduction order of kernels whose blocking depends
/// on the batch size (as cached outputs, computed in another batch, always
/// could).
///
/// Cached rows whose names do not match the variant's, or whose shapes or
/// dtypes do not match the fresh rows', are withdrawn
/// ([`TeacherCache::reject`]: counted corrupt, deleted) and the whole batch
/// is computed live. `None` when `d` has no teacher.
fn teacher_from_cache(
    d: &Distiller,
    cache: &TeacherCache,
    ids: &[SampleId],
    x: &TcpInput,
) -> Result<Option<TeacherOutputs>> {
    let rows = cache.get_rows(ids, x.image.device())?;
    let names = TeacherOutputs::names(d.variant().spec().m1);
    let names_ok = rows.hit.is_empty()
        || rows
            .tensors
            .iter()
            .map(|(n, _)| n.as_str())
            .eq(names.iter().copied());
    if names_ok && !rows.hit.is_empty() {
        if rows.missing.is_empty() {
            return Ok(Some(TeacherOutputs::from_named(rows.tensors)));
        }
        let as_index = |v: &[usize]| {
            Tensor::from_slice(&v.iter().map(|&i| i as i64).collect::<Vec<_>>())
                .to_device(x.image.device())
        };
        let (hit_idx, miss_idx) = (as_index(&rows.hit), as_index(&rows.missing));
        let Some(fresh) = d.teacher_outputs(&select_rows(x, &miss_idx)?)? else {
            return Ok(None);
        };
        let fresh_named = fresh.named();
        let consistent = fresh_named.len() == rows.tensors.len()
            && fresh_named
                .iter()
                .zip(&rows.tensors)
                .all(|((_, f), (_, c))| f.kind() == c.kind() && f.size()[1..] == c.size()[1..]);
        if consistent {
            let miss_ids: Vec<SampleId> = rows.missing.iter().map(|&i| ids[i].clone()).collect();
            cache.put_batch(&miss_ids, &fresh_named)?;
            let mut out = Vec::with_capacity(fresh_named.len());
            for ((name, f), (_, c)) in fresh_named.iter().zip(&rows.tensors) {
                let mut size = f.size();
                size[0] = ids.len() as i64;
                let t = Tensor::f_empty(&size, (f.kind(), f.device()))?
                    .f_index_copy(0, &miss_idx, f)?
                    .f_index_copy(0, &hit_idx, &c.f_to_device(f.device())?)?;
                out.push((name.to_string(), t));
            }
            return Ok(Some(TeacherOutputs::from_named(out)));
        }
    }
    if !rows.hit.is_empty() {
        // Held rows that do not fit this teacher's outputs: withdraw them.
        let hit_ids: Vec<SampleId> = rows.hit.iter().map(|&i| ids[i].clone()).collect();
        cache.reject(&hit_ids);
    }
    let live = d.teacher_outputs(x)?;
    if let Some(t) = &live {
        cache.put_batch(ids, &t.named())?;
    }
    Ok(live)
}

fn run_loop(cfg: &RunConfig, opts: &RunOptions, resuming: bool, dist: &Dist) -> Result<Summary> {
    let started = Instant::now();
    let device = opts.device;
    let (rank, world) = (dist.rank(), dist.world_size());
    let main = dist.is_main();
    let bucket_bytes = cfg.dist.bucket_bytes();
    let train_mode = cfg.dist.batch_norm != BatchNormMode::Frozen;
    if cfg.precision == Precision::Bf16 && !device.is_cuda() {
        return Err(Error::config(
            "precision",
            "bf16 autocast needs a CUDA device (tch's autocast has no CPU path); use f32 on CPU",
        ));
    }
    let out = &opts.out;
    let spec = cfg.variant.spec();

    // Data: held-out clips for validation, the rest for training.
    // Augmentation (if on) only for the training clips.
    let all = Dataset::open(&opts.data, cfg.validation_data())?;
    let (train_dirs, val_dirs) = split_clips(&all, cfg.validation.holdout);
    let train_data = cfg.training_data();
    let augmented = train_data.augment.enabled;
    let train_ds = Arc::new(Dataset::from_dirs(&train_dirs, train_data)?);
    let val_ds = (!val_dirs.is_empty())
        .then(|| all.subset(&val_dirs).map(Arc::new))
        .transpose()?;
    let lcfg = LoaderConfig {
        batch_size: cfg.loader.batch_size,
        workers: cfg.loader.workers,
        prefetch: cfg.loader.prefetch,
        shuffle: true,
        seed: cfg.seed,
        drop_last: true,
    };
    let train_loader = Loader::new(Arc::clone(&train_ds), lcfg.clone())?;
    let val_loader = val_ds
        .as_ref()
        .map(|ds| {
            Loader::new(
                Arc::clone(ds),
                LoaderConfig {
                    batch_size: cfg.validation.batch_size,
                    shuffle: false,
                    drop_last: false,
                    ..lcfg.clone()
                },
            )
        })
        .transpose()?;
    // One step: a global batch of `world` ranks × `batch_size` samples.
    let global_batch = cfg.loader.batch_size * world;
    let per_epoch = train_ds.len() / global_batch;
    if per_epoch == 0 {
        return Err(Error::config(
            "loader.batch_size",
            format!(
                "the training clips give {} samples, fewer than one batch of {}{}",
                train_ds.len(),
                global_batch,
                if world > 1 {
                    format!(" ({world} ranks × {})", cfg.loader.batch_size)
                } else {
                    String::new()
                }
            ),
        ));
    }
    let total = cfg.total_steps(per_epoch);

    // Models: the student first, its weights a function of (seed, arch).
    let teacher = if spec.distill {
        let path = opts.teacher.as_ref().ok_or_else(|| {
            Error::config(
                "teacher",
                format!("variant {} needs --teacher WEIGHTS", cfg.variant),
            )
        })?;
        let tcfg = cfg
            .teacher
            .as_ref()
            .ok_or_else(|| Error::config("teacher", "missing [teacher]"))?;
        Some((tcfg, path.as_path()))
    } else {
        None
    };
    let (student, teacher) = crate::build::build_models(cfg.seed, &cfg.model, teacher, device)?;

    // Planning states: the preset, with edges fitted on the training set.
    let buckets_path = out.join(files::BUCKETS);
    let states = match spec.states {
        None => None,
        Some(_) if resuming && buckets_path.exists() => Some(PlanningStates::load(&buckets_path)?),
        Some(preset) => {
            let base = PlanningStates::for_preset(preset);
            let st = if cfg.fit_buckets && preset == StatePreset::Bucketkd {
                fit_states(&train_loader, &base)?
            } else {
                base
            };
            if main {
                st.save(&buckets_path)?;
            }
            Some(st)
        }
    };
    let d = Distiller::new(cfg.variant, &cfg.kd, student, teacher, states)?;
    let mut opt = Optimizer::new(d.parameters(), cfg.optim.clone())?;
    let model_vars = named(&d.student.vs);
    let kd_vars = named(&d.kd.vs);
    // Synchronised BatchNorm: every training-mode BatchNorm forward on this
    // thread goes through the process group until the loop returns.
    let _bn_sync = (cfg.dist.batch_norm == BatchNormMode::Sync)
        .then(|| dist.batch_norm_sync())
        .flatten()
        .map(bkd_nn::install_batch_norm_sync);
    let (params, gn_every) = (d.parameters(), cfg.log.grad_norms_every_steps);
    let dist_params = if world > 1 {
        d.parameters()
    } else {
        Vec::new()
    };

    // State: fresh, or from the newest complete checkpoint.
    let mut st = TrainState {
        seed: cfg.seed,
        ..TrainState::default()
    };
    let log_path = out.join(files::LOG);
    // TensorBoard events beside the JSONL log (rank 0; docs/training.md,
    // "TensorBoard").
    let mut tb: Option<crate::tb::TbWriter> = None;
    let mut log = if resuming {
        let loaded = state::load_reporting(out, &mut |n| {
            if main {
                eprintln!("resume: {n}");
            }
        })?;
        if loaded.schedule != cfg.schedule {
            return Err(Error::Checkpoint {
                path: loaded.path.clone(),
                detail: "its schedule differs from config.toml's".into(),
            });
        }
        restore(
            &model_vars,
            loaded.model,
            &loaded.path.join(state::MODEL_FILE),
        )?;
        restore(&kd_vars, loaded.kd, &loaded.path.join(state::KD_FILE))?;
        opt.load_state_tensors(loaded.optim)?;
        st = loaded.train;
        // A checkpoint of another number of ranks: its batch_in_epoch
        // counts global batches of its own size; continue at the same
        // sample position of the epoch (rounded down to a whole batch).
        let saved_world = st
            .extra
            .remove(WORLD_SIZE_KEY)
            .and_then(|v| v.as_u64())
            .unwrap_or(1) as usize;
        if saved_world != world {
            let pos = st.batch_in_epoch * saved_world * cfg.loader.batch_size;
            st.batch_in_epoch = pos / global_batch;
            if main {
                println!(
                    "resume: checkpoint of {saved_world} rank(s), now {world}: epoch {} continues at sample {} of its order{}",
                    st.epoch,
                    st.batch_in_epoch * global_batch,
                    if !pos.is_multiple_of(global_batch) {
                        format!(" ({} samples read again)", pos % global_batch)
                    } else {
                        String::new()
                    }
                );
            }
        }
        let val_done = st.last_val_step == Some(st.global_step);
        if main {
            tb = Some(crate::tb::TbWriter::create(out, Some(st.global_step))?);
            Some(LogWriter::resume(&log_path, st.global_step, val_done)?.0)
        } else {
            None
        }
    } else if !main {
        None
    } else {
        let run = serde_json::json!({
            "commit": git_commit(),
            "libtorch": libtorch_version(),
            "tch": "0.24.0",
            "device": format!("{device:?}"),
            "seed": cfg.seed,
            "variant": cfg.variant,
            "data": opts.data,
            "teacher": opts.teacher,
            "train_clips": train_dirs,
            "val_clips": val_dirs,
            "train_samples": train_ds.len(),
            "val_samples": val_ds.as_ref().map_or(0, |d| d.len()),
            "threads": tch::get_num_threads(),
            "world_size": world,
            "started_unix_s": std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
        });
        write_file(
            &out.join(files::RUN),
            &serde_json::to_string_pretty(&run).unwrap_or_default(),
        )?;
        let mut w = crate::tb::TbWriter::create(out, None)?;
        w.text("config", 0, &format!("```toml\n{}\n```", cfg.to_toml()?))?;
        w.hparams(&crate::tb::run_hparams(cfg), crate::tb::HPARAM_METRICS)?;
        w.flush()?;
        tb = Some(w);
        Some(LogWriter::create(&log_path)?)
    };
    // Every rank starts from rank 0's weights (they agree already when
    // seeded alike; this makes it a guarantee).
    if world > 1 {
        let all: Vec<Tensor> = model_vars
            .iter()
            .chain(kd_vars.iter())
            .map(|(_, t)| t.shallow_clone())
            .collect();
        dist.broadcast_from_main(&all, bucket_bytes)?;
    }
    let mut guard = NanGuard::with_state(cfg.guard.clone(), st.guard.clone());

    // Teacher cache (distillation with deterministic inputs).
    let cache = if spec.distill && cfg.cache.enabled && !augmented {
        let teacher_path = opts
            .teacher
            .as_ref()
            .ok_or_else(|| Error::config("teacher", "missing --teacher"))?;
        let key = CacheKey::for_teacher_file(
            teacher_path,
            &serde_json::json!({
                "data": cfg.data, "tap": cfg.kd.tap, "teacher": cfg.teacher,
                "m1": spec.m1, "data_root": opts.data,
            }),
        )?;
        let dir = cfg
            .cache
            .dir
            .clone()
            .unwrap_or_else(|| default_cache_dir(out, &key));
        // Shared by the ranks: rank 0 opens it first (writing or checking
        // its key), the others after it, so none sees a half-made folder.
        if world > 1 && !main {
            dist.barrier()?;
        }
        let c = TeacherCache::open(&dir, &key)?;
        if world > 1 && main {
            dist.barrier()?;
        }
        Some(c)
    } else {
        None
    };

    let progress = Progress::new(
        opts.progress && main,
        total,
        st.global_step,
        cfg.log.print_every_steps,
    );
    let k = cfg.optim.accumulate as u64;
    let mut acc = Accumulation::new(cfg.optim.accumulate);
    let updates_total = total.div_ceil(k);
    let mut first_loss = None;
    let mut recent: Vec<f64> = Vec::new();
    let (mut wait_total, mut step_total) = (0f64, 0f64);
    let mut last_val: Option<OpenLoopMetrics> = None;
    let mut stopped = false;
    let mut signalled: Option<bkd_core::stop::Signal> = None;
    let steps_at_start = st.global_step;
    let mut last_saved = resuming.then_some(st.global_step);
    let save = |st: &TrainState, opt: &Optimizer, best: bool| -> Result<()> {
        if !main {
            return Ok(());
        }
        let optim = opt.state_tensors();
        let mut with_world;
        let train = if world > 1 {
            with_world = st.clone();
            with_world
                .extra
                .insert(WORLD_SIZE_KEY.into(), serde_json::json!(world));
            &with_world
        } else {
            st
        };
        state::save(
            out,
            &CheckpointParts {
                model: &model_vars,
                kd: &kd_vars,
                optim: &optim,
                train,
                schedule: &cfg.schedule,
            },
            best,
            cfg.checkpoint.keep_last,
        )
        .map(|_| ())
    };
    let budget_epochs = cfg.budget.epochs.unwrap_or(usize::MAX);

    'epochs: while st.epoch < budget_epochs && st.global_step < total {
        let mut it = if world > 1 {
            let order = bkd_data::loader::epoch_order(train_ds.len(), &lcfg, st.epoch as u64);
            train_loader.epoch_with_order(
                st.epoch as u64,
                dist.shard(&order, per_epoch, cfg.loader.batch_size),
            )
        } else {
            train_loader.epoch(st.epoch as u64)
        };
        // Skip the batches a checkpoint had consumed (same order: a pure
        // function of seed and epoch).
        for _ in 0..st.batch_in_epoch {
            match it.next() {
                Some(b) => drop(b?),
                None => break,
            }
        }
        let mut exhausted = false;
        loop {
            if st.global_step >= total {
                break;
            }
            if opts
                .stop_after
                .is_some_and(|n| st.global_step - steps_at_start >= n)
            {
                stopped = true;
                break 'epochs;
            }
            let t0 = Instant::now();
            let Some(b) = it.next() else {
                exhausted = true;
                break;
            };
            let mut b = b?.to_device(device);
            let wait_s = t0.elapsed().as_secs_f64();
            if opts.inject_nan_at.contains(&st.global_step) {
                b.state = b.state.full_like(f64::NAN);
            }
            // Rank r > 0 draws its own dropout/IB noise (rank 0, and a
            // single process, draw the run's).
            let seed = if rank == 0 {
                cfg.seed
            } else {
                cfg.seed ^ (rank as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            };
            tch::manual_seed(state::seed_for_step(seed, st.global_step));
            let cached = teacher_for_batch(&d, cache.as_ref(), &b)?;
            let out_step = tch::autocast(cfg.precision == Precision::Bf16, || {
                d.loss(&b, cached.as_ref(), train_mode)
            });
            if let Some(msg) = bkd_nn::take_batch_norm_sync_error() {
                return Err(Error::Dist(bkd_dist::Error::C10d(msg)));
            }
            let out_step = out_step?;
            let norms = grad_norms::if_due(gn_every, st.global_step, &out_step.objective, &params)?;
            let scale = acc.loss_scale();
            // f_backward: a synchronised BatchNorm's all-reduce in backward
            // that fails (a peer gone) comes back as an error.
            if scale == 1.0 {
                out_step.objective.total.f_backward()?;
            } else {
                out_step.objective.total.f_mul_scalar(scale)?.f_backward()?;
            }
            let mut parts = out_step.objective.parts()?;
            if world > 1 {
                // The global batch's gradient and objective: every rank
                // then takes the same (guarded) step.
                dist.average_gradients(&dist_params, bucket_bytes)?;
                dist.average_parts(&mut parts)?;
            }
            let grads_ok = opt.grads_finite()?;
            let decision = guard.check(&parts, grads_ok)?;
            let lr = cfg
                .schedule
                .lr(cfg.optim.lr, st.epoch, st.global_step / k, updates_total);
            let mut grad_norm = f64::NAN;
            let skip_term = match decision {
                Decision::Step => {
                    if acc.micro_step() {
                        grad_norm = opt.clip_by_group()?;
                        opt.step(lr)?;
                        opt.zero_grad();
                    }
                    None
                }
                Decision::Skip { term } => {
                    // Drop this batch's (and pending micro-batches')
                    // gradients: nothing non-finite reaches the weights.
                    opt.zero_grad();
                    acc.reset();
                    progress.line(&format!(
                        "step {}: non-finite {term}, step skipped ({} so far)",
                        st.global_step,
                        guard.state().total
                    ));
                    Some(term)
                }
            };
            let step_s = t0.elapsed().as_secs_f64();
            wait_total += wait_s;
            step_total += step_s;
            let sps = (b.len() * world) as f64 / step_s.max(1e-9);
            let total_loss = parts[0].value;
            if skip_term.is_none() {
                first_loss.get_or_insert(total_loss);
                recent.push(total_loss);
                if recent.len() > 50 {
                    recent.remove(0);
                }
            }
            if let Some(log) = log.as_mut() {
                let rec = StepRecord::new(
                    st.global_step,
                    st.epoch,
                    st.batch_in_epoch,
                    &parts,
                    lr,
                    grad_norm,
                    sps,
                    wait_s * 1e3,
                    skip_term,
                    norms,
                );
                if let Some(tb) = tb.as_mut() {
                    tb.step_record(&rec)?;
                    if cfg.log.print_every_steps > 0
                        && (st.global_step + 1).is_multiple_of(cfg.log.print_every_steps)
                    {
                        tb.flush()?;
                    }
                }
                log.step(rec)?;
            }
            st.global_step += 1;
            st.batch_in_epoch += 1;
            st.samples_seen += (b.len() * world) as u64;
            st.guard = guard.state().clone();
            progress.step(st.global_step, total, total_loss, sps);
            if cfg.checkpoint.due(st.global_step) && acc.pending() == 0 {
                save(&st, &opt, false)?;
                last_saved = Some(st.global_step);
            }
            if main
                && cfg.log.curves_every_steps > 0
                && st.global_step.is_multiple_of(cfg.log.curves_every_steps)
            {
                crate::curves::refresh(&log_path, &out.join(files::CURVES))?;
            }
            // A stop signal: at the end of a step (no micro-batch pending),
            // agreed by every rank, so that all stop at the same step. (At
            // the end, not the start: a step's first collective stays the
            // one its forward pass makes.)
            if acc.pending() == 0
                && let Some(sig) = dist.stop_requested()?
            {
                stopped = true;
                signalled = Some(sig);
                break 'epochs;
            }
        }
        if !exhausted && st.batch_in_epoch < per_epoch {
            // The step budget ended inside the epoch.
            break;
        }
        // End of the epoch.
        st.epoch += 1;
        st.batch_in_epoch = 0;
        let mut best = false;
        if let Some(vl) = &val_loader
            && main
            && cfg.validation.every_epochs > 0
            && st.epoch.is_multiple_of(cfg.validation.every_epochs)
        {
            let m = validate(&d.student, vl, device)?;
            progress.line(&format!(
                "epoch {}: val_loss {:.4}, ADE {:.3} m, FDE {:.3} m, action accuracy {:.3}",
                st.epoch, m.val_loss, m.ade, m.fde, m.action_accuracy
            ));
            if let Some(log) = log.as_mut() {
                let rec = ValRecord {
                    step: st.global_step,
                    epoch: st.epoch - 1,
                    metrics: m.clone(),
                };
                if let Some(tb) = tb.as_mut() {
                    tb.val_record(&rec)?;
                }
                log.val(rec)?;
            }
            st.last_val_step = Some(st.global_step);
            if m.val_loss.is_finite() && st.best_val_loss.is_none_or(|b| m.val_loss < b) {
                st.best_val_loss = Some(m.val_loss);
                st.best_step = Some(st.global_step);
                best = true;
            }
            last_val = Some(m);
            crate::curves::refresh(&log_path, &out.join(files::CURVES))?;
        }
        if acc.pending() == 0 {
            save(&st, &opt, best)?;
            last_saved = Some(st.global_step);
        }
    }
    progress.finish();
    if let Some(tb) = tb.as_mut() {
        tb.flush()?;
    }
    if let Some(signal) = signalled {
        // Checkpoint the step reached (unless it just was), flush the log,
        // and report the stop: the binary exits with 128 + the signal.
        if main && last_saved != Some(st.global_step) {
            save(&st, &opt, false)?;
        }
        drop(log);
        if let Some(tb) = tb.as_mut() {
            tb.flush()?;
        }
        if main {
            crate::curves::refresh(&log_path, &out.join(files::CURVES))?;
        }
        return Err(Error::Stopped {
            signal,
            step: st.global_step,
            out: out.clone(),
        });
    }
    let finished = !stopped;
    if finished && main {
        if acc.pending() == 0 && last_saved != Some(st.global_step) {
            save(&st, &opt, false)?;
        }
        bkd_core::checkpoint::save_varstore(
            &d.student.vs,
            &out.join(files::MODEL),
            bkd_core::checkpoint::StorageDtype::F32,
        )?;
        crate::curves::refresh(&log_path, &out.join(files::CURVES))?;
    }
    let stats = cache.as_ref().map(|c| c.stats());
    let summary = Summary {
        variant: cfg.variant,
        steps: st.global_step,
        epochs: st.epoch,
        finished,
        first_loss,
        last_loss: (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64),
        best_val_loss: st.best_val_loss,
        best_step: st.best_step,
        last_val,
        skipped_steps: guard.state().total,
        skipped_by_term: guard.state().by_term.clone(),
        cache_hits: stats.map_or(0, |s| s.hits),
        cache_misses: stats.map_or(0, |s| s.misses),
        data_wait_share: if step_total > 0.0 {
            wait_total / step_total
        } else {
            0.0
        },
        train_samples: train_ds.len(),
        val_samples: val_ds.as_ref().map_or(0, |d| d.len()),
        model: out.join(files::MODEL),
        seconds: started.elapsed().as_secs_f64(),
    };
    if finished && main {
        write_file(
            &out.join(files::SUMMARY),
            &serde_json::to_string_pretty(&summary).unwrap_or_default(),
        )?;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::step::KdConfig;
    use bkd_tcp::{FrozenTcp, TcpConfig};
    use tch::Kind;

    /// Runs with and without M1 on one teacher get their own default cache
    /// folders, so opening one does not empty the other's entries; the same
    /// key always maps to the same folder.
    #[test]
    fn cache_keys_get_their_own_default_folders() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("runs").join("05-plankd-s0");
        let key = |m1: bool| CacheKey::new(7, &serde_json::json!({ "m1": m1 })).unwrap();
        let (with_ib, wp_only) = (
            default_cache_dir(&out, &key(true)),
            default_cache_dir(&out, &key(false)),
        );
        assert_ne!(with_ib, wp_only);
        assert_eq!(
            with_ib,
            default_cache_dir(&root.path().join("runs").join("other"), &key(true))
        );
        assert!(with_ib.starts_with(root.path().join("runs").join("teacher-cache")));
        let id = SampleId {
            clip: "clip_a".into(),
            frame: 3,
        };
        let a = TeacherCache::open(&with_ib, &key(true)).unwrap();
        a.put(
            &id,
            &[("pred_wp", &Tensor::ones([4, 2], (Kind::Float, Device::Cpu)))],
        )
        .unwrap();
        let b = TeacherCache::open(&wp_only, &key(false)).unwrap();
        assert_eq!(b.stats().stale, 0);
        let a = TeacherCache::open(&with_ib, &key(true)).unwrap();
        assert!(
            a.get(&id).unwrap().is_some(),
            "the M1 folder kept its entry"
        );
    }

    /// A PlanKD distiller (M1: the cache holds `pred_wp` and `ib_input`)
    /// with a tcp-5.4m student and a randomly initialised tcp-5.4m teacher
    /// at 64×96, and a 4-row input.
    fn tiny() -> (Distiller, Vec<SampleId>, TcpInput) {
        tch::manual_seed(42);
        let cfg = TcpConfig::student_5m().with_input(64, 96);
        let teacher = FrozenTcp::new(TcpModel::new(&cfg, Device::Cpu).unwrap());
        let student = TcpModel::new(&cfg, Device::Cpu).unwrap();
        let d = Distiller::new(
            Variant::Plankd,
            &KdConfig::default(),
            student,
            Some(teacher),
            None,
        )
        .unwrap();
        let ids = (0..4)
            .map(|f| SampleId {
                clip: "clip".into(),
                frame: f,
            })
            .collect();
        let opts = (Kind::Float, Device::Cpu);
        let x = TcpInput {
            image: Tensor::randn([4, 3, 64, 96], opts),
            state: Tensor::randn([4, 9], opts),
            target_point: Tensor::randn([4, 2], opts),
        };
        (d, ids, x)
    }

    fn key() -> CacheKey {
        CacheKey::new(1, &"partial").unwrap()
    }

    /// Stores rows `rows` of the full-batch outputs `full`.
    fn store_rows(c: &TeacherCache, ids: &[SampleId], full: &TeacherOutputs, rows: &[i64]) {
        let idx = Tensor::from_slice(rows);
        let sel: Vec<(&str, Tensor)> = full
            .named()
            .into_iter()
            .map(|(n, t)| (n, t.index_select(0, &idx)))
            .collect();
        let named: Vec<(&str, &Tensor)> = sel.iter().map(|(n, t)| (*n, t)).collect();
        let row_ids: Vec<SampleId> = rows.iter().map(|&i| ids[i as usize].clone()).collect();
        c.put_batch(&row_ids, &named).unwrap();
    }

    /// Row-wise closeness. The teacher runs in eval mode, so a row's output
    /// does not depend on the other rows, but a forward on 2 rows need not
    /// be bit-identical to the same rows of a 4-row forward: oneDNN may
    /// block or reduce differently for another batch size. 1e-5 relative
    /// to the values' scale admits that and nothing more.
    fn assert_close(a: &Tensor, b: &Tensor, what: &str) {
        assert_eq!(a.size(), b.size(), "{what}");
        let diff = (a - b).abs().max().double_value(&[]);
        let scale = 1.0 + b.abs().max().double_value(&[]);
        assert!(diff <= 1e-5 * scale, "{what}: max |diff| {diff}");
    }

    fn assert_outputs_close(got: &TeacherOutputs, want: &TeacherOutputs) {
        assert_close(&got.pred_wp, &want.pred_wp, "pred_wp");
        assert_close(
            got.ib_input.as_ref().unwrap(),
            want.ib_input.as_ref().unwrap(),
            "ib_input",
        );
    }

    fn counts(c: &TeacherCache) -> (u64, u64, u64, u64) {
        let s = c.stats();
        (s.hits, s.misses, s.written, s.corrupt)
    }

    /// Rows 0 and 2 of 4 cached: the teacher runs on rows 1 and 3 only,
    /// they are stored, and the assembled outputs are the full batch's row
    /// by row; the counters count samples (2 hits, 2 misses). Then the
    /// batch is wholly cached: read without the teacher (nothing written),
    /// equal to the stored tensors exactly.
    #[test]
    fn partly_cached_batch_runs_the_teacher_on_the_missing_rows() {
        let (d, ids, x) = tiny();
        let full = d.teacher_outputs(&x).unwrap().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        store_rows(&c, &ids, &full, &[0, 2]);
        assert_eq!(counts(&c), (0, 0, 2, 0));

        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (2, 2, 4, 0));
        assert_outputs_close(&got, &full);
        // The cached rows are the stored ones, bit for bit.
        for r in [0, 2] {
            assert!(got.pred_wp.get(r).equal(&full.pred_wp.get(r)));
        }
        // Rows 1 and 3 are now stored, as computed.
        for r in [1usize, 3] {
            let e = c.get(&ids[r]).unwrap().expect("stored");
            assert_eq!((e[0].0.as_str(), e[1].0.as_str()), ("pred_wp", "ib_input"));
            assert!(e[0].1.equal(&got.pred_wp.get(r as i64)));
            assert!(e[1].1.equal(&got.ib_input.as_ref().unwrap().get(r as i64)));
        }
        assert_eq!(counts(&c), (4, 2, 4, 0));

        // (b) Wholly cached: no teacher (nothing written), the stored rows.
        let again = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (8, 2, 4, 0));
        assert!(again.pred_wp.equal(&got.pred_wp));
        assert!(
            again
                .ib_input
                .unwrap()
                .equal(got.ib_input.as_ref().unwrap())
        );
    }

    /// (c) A cached row inconsistent with the others (another shape) is
    /// counted corrupt, deleted and recomputed; a lone cached row that does
    /// not fit the live rows, and a wholly cached batch without the
    /// variant's `ib_input`, are withdrawn and the batch computed live.
    #[test]
    fn inconsistent_cached_rows_are_recomputed() {
        let (d, ids, x) = tiny();
        let full = d.teacher_outputs(&x).unwrap().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        store_rows(&c, &ids, &full, &[0, 1, 2]);
        let bad_wp = Tensor::zeros([5, 2], (Kind::Float, Device::Cpu));
        let ib3 = full.ib_input.as_ref().unwrap().get(3);
        c.put(&ids[3], &[("pred_wp", &bad_wp), ("ib_input", &ib3)])
            .unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (3, 1, 5, 1));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[3]).unwrap().unwrap()[0].1.size(), [4, 2]);

        // A lone cached row of the wrong shape: withdrawn, batch live.
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        let ib0 = full.ib_input.as_ref().unwrap().get(0);
        c.put(&ids[0], &[("pred_wp", &bad_wp), ("ib_input", &ib0)])
            .unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (0, 4, 5, 1));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[0]).unwrap().unwrap()[0].1.size(), [4, 2]);

        // Wholly cached without `ib_input`: withdrawn, batch live.
        let dir = tempfile::tempdir().unwrap();
        let c = TeacherCache::open(dir.path(), &key()).unwrap();
        c.put_batch(&ids, &[("pred_wp", &full.pred_wp)]).unwrap();
        let got = teacher_from_cache(&d, &c, &ids, &x).unwrap().unwrap();
        assert_eq!(counts(&c), (0, 4, 8, 4));
        assert_outputs_close(&got, &full);
        assert_eq!(c.get(&ids[2]).unwrap().unwrap().len(), 2);
    }

    /// The recorded commit is the checkout's HEAD the test binary was
    /// built from (build.rs re-runs when HEAD moves), not a guess.
    #[test]
    fn build_commit_is_the_checkouts_head() {
        let c = super::git_commit();
        let head = std::process::Command::new("git")
            .args(["rev-parse", "HEAD"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        match head {
            Some(h) => {
                assert_eq!(c.strip_suffix("-dirty").unwrap_or(&c), h);
                assert_eq!(h.len(), 40);
            }
            None => assert_eq!(c, "unknown"),
        }
    }
}
