//! Training runs (`docs/training.md`): plain training of any TCP
//! (variant `none`, the teacher included) and every distillation variant,
//! on the bkd-data loader, with validation on held-out clips, checkpoints,
//! bit-identical resume, the non-finite guard, the teacher-output cache,
//! JSONL logs, PNG curves and a run folder that records what is needed to
//! reproduce the run. [`train`] and [`resume`] set a run up as a
//! [`Trainer`] and fit it with the standard hooks (`crate::hooks`).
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
use std::path::{Path, PathBuf};

use crate::objective::Variant;
use bkd_data::{Batch, Dataset, Loader};
use bkd_tcp::weights::TcpModel;
use serde::Serialize;
use tch::Device;

use crate::cache::CacheKey;
use crate::config::RunConfig;
use crate::dist::Dist;
use crate::error::Result;
use crate::metrics::{OpenLoop, OpenLoopMetrics};
use crate::trainer::Trainer;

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

/// Starts a new run in `opts.out` (which must not hold a run yet).
pub fn train(cfg: &RunConfig, opts: &RunOptions) -> Result<Summary> {
    train_dist(cfg, opts, &Dist::single())
}

/// [`train`] as one rank of a data-parallel job (`crate::dist`,
/// docs/distributed.md); with [`Dist::single`] it is [`train`]. Only rank
/// 0 writes the run folder.
pub fn train_dist(cfg: &RunConfig, opts: &RunOptions, dist: &Dist) -> Result<Summary> {
    Trainer::start(cfg, opts, dist)?.fit_with_standard_hooks()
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
    Trainer::resume(opts, dist)?.fit_with_standard_hooks()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cache::TeacherCache;
    use bkd_data::SampleId;
    use tch::{Kind, Tensor};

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
