//! The [`Trainer`] (docs/training.md, "The trainer and its hooks"): a run
//! built from its config ([`Trainer::new`]: data, models, planning states,
//! optimiser, state fresh or resumed from the newest checkpoint, teacher
//! cache) and [`Trainer::fit`], the loop over steps that calls its
//! [`Hook`]s. The shape follows burn's `Learner` and Lightning's `Trainer`.
//!
//! What stays in the loop, because bit-identical resume rests on it: the
//! per-step seed `seed_for_step(seed, step)`, the loader's order (a pure
//! function of seed and epoch, skipped to the checkpoint's batch), the
//! teacher outputs (cached or live), the forward and backward pass,
//! gradient and objective averaging across ranks, gradient accumulation,
//! the non-finite guard, clipping and the optimiser update, the
//! stop-signal agreement, and the validation pass (whose best loss the
//! checkpoint records). Everything else is a hook.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use bkd_buckets::spec::PlanningStates;
use bkd_buckets::spec::StatePreset;
use bkd_data::{Dataset, Loader, LoaderConfig};
use tch::Tensor;

use crate::cache::{CacheKey, TeacherCache};
use crate::config::{Precision, RunConfig};
use crate::dist::{BatchNormMode, Dist};
use crate::error::{Error, Result};
use crate::grad_norms;
use crate::guard::{Decision, NanGuard};
use crate::hooks::{Ctx, End, Hook, WORLD_SIZE_KEY};
use crate::log::{StepRecord, ValRecord};
use crate::metrics::OpenLoopMetrics;
use crate::optim::{Accumulation, Optimizer};
use crate::state::{self, TrainState};
use crate::step::Distiller;
use crate::teacher_rows::teacher_for_batch;
use crate::train::{
    RunOptions, Summary, default_cache_dir, files, git_commit, libtorch_version, split_clips,
    validate,
};

/// A training run, set up and ready to [`fit`](Trainer::fit): plain
/// training of any TCP (variant `none`) or a distillation variant, on one
/// rank of `dist` ([`Dist::single`] for one process).
pub struct Trainer<'d> {
    cfg: RunConfig,
    opts: RunOptions,
    dist: &'d Dist,
    resuming: bool,
    started: Instant,
    train_dirs: Vec<PathBuf>,
    val_dirs: Vec<PathBuf>,
    train_ds: Arc<Dataset>,
    val_ds: Option<Arc<Dataset>>,
    lcfg: LoaderConfig,
    train_loader: Loader,
    val_loader: Option<Loader>,
    per_epoch: usize,
    total: u64,
    d: Distiller,
    opt: Optimizer,
    model_vars: Vec<(String, Tensor)>,
    kd_vars: Vec<(String, Tensor)>,
    st: TrainState,
    cache: Option<TeacherCache>,
    // The run folder's writer lock (rank 0), held until the trainer is
    // dropped.
    _lock: Option<bkd_core::lock::FolderLock>,
    // Synchronised BatchNorm: every training-mode BatchNorm forward on this
    // thread goes through the process group while the trainer lives.
    _bn_sync: Option<bkd_nn::BatchNormSyncGuard>,
}

/// Restores named tensors into `vars` (same names and shapes), in place.
fn restore(
    vars: &[(String, Tensor)],
    saved: Vec<(String, Tensor)>,
    what: &std::path::Path,
) -> Result<()> {
    let saved: std::collections::BTreeMap<String, Tensor> = saved.into_iter().collect();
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
    let (fitted, _) = bkd_buckets::fit_edges(states, &facts)?;
    Ok(fitted)
}

impl<'d> Trainer<'d> {
    /// Starts a new run of `cfg` in `opts.out`, which must not hold a run
    /// yet: rank 0 takes the folder's writer lock (of two runs started
    /// together on one folder, the second fails naming the first), writes
    /// the resolved config (`config.toml`), then [`new`](Trainer::new).
    pub fn start(cfg: &RunConfig, opts: &RunOptions, dist: &'d Dist) -> Result<Self> {
        cfg.validate()?;
        if !dist.is_main() {
            return Self::new(cfg, opts, false, dist);
        }
        let lock = bkd_core::lock::FolderLock::acquire(&opts.out)?;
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
        state::write_atomic(&opts.out.join(files::CONFIG), cfg.to_toml()?.as_bytes())?;
        let mut t = Self::new(cfg, opts, false, dist)?;
        t._lock = Some(lock);
        Ok(t)
    }

    /// Continues the run in `opts.out` from its newest complete checkpoint
    /// with the config it was started with (`config.toml`); the number of
    /// ranks may differ from the run's so far. Rank 0 takes the folder's
    /// writer lock first.
    pub fn resume(opts: &RunOptions, dist: &'d Dist) -> Result<Self> {
        let lock = dist
            .is_main()
            .then(|| bkd_core::lock::FolderLock::acquire(&opts.out))
            .transpose()?;
        let cfg = RunConfig::load(&opts.out.join(files::CONFIG), &[])?;
        let mut t = Self::new(&cfg, opts, true, dist)?;
        t._lock = lock;
        Ok(t)
    }

    /// [`fit`](Trainer::fit) with [`standard_hooks`](Trainer::standard_hooks).
    pub fn fit_with_standard_hooks(self) -> Result<Summary> {
        let mut hooks = self.standard_hooks()?;
        self.fit(&mut hooks)
    }

    /// Sets up the run of `cfg` in `opts.out` without taking the folder's
    /// lock or writing its config ([`start`](Trainer::start) and
    /// [`resume`](Trainer::resume) do both, then call this): the data split (the last clips in name
    /// order held out for validation), the student and teacher (the
    /// student's weights a function of (seed, preset)), the planning states
    /// (fitted on the training clips, or read back when `resuming`), the
    /// optimiser; with `resuming`, weights, optimiser and state from the
    /// newest complete checkpoint (another number of ranks continues at the
    /// same sample of the epoch); provenance (`run.json`) on a fresh run;
    /// the teacher cache. Only rank 0 writes.
    pub fn new(cfg: &RunConfig, opts: &RunOptions, resuming: bool, dist: &'d Dist) -> Result<Self> {
        let started = Instant::now();
        let device = opts.device;
        let world = dist.world_size();
        let main = dist.is_main();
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
            Some(_) if resuming && buckets_path.exists() => {
                Some(PlanningStates::load(&buckets_path)?)
            }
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
        let bn_sync = (cfg.dist.batch_norm == BatchNormMode::Sync)
            .then(|| dist.batch_norm_sync())
            .flatten()
            .map(bkd_nn::install_batch_norm_sync);

        // State: fresh, or from the newest complete checkpoint.
        let mut st = TrainState {
            seed: cfg.seed,
            ..TrainState::default()
        };
        if resuming {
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
        } else if main {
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
            state::write_atomic(
                &out.join(files::RUN),
                serde_json::to_string_pretty(&run)
                    .unwrap_or_default()
                    .as_bytes(),
            )?;
        }
        // Every rank starts from rank 0's weights (they agree already when
        // seeded alike; this makes it a guarantee).
        if world > 1 {
            let all: Vec<Tensor> = model_vars
                .iter()
                .chain(kd_vars.iter())
                .map(|(_, t)| t.shallow_clone())
                .collect();
            dist.broadcast_from_main(&all, cfg.dist.bucket_bytes())?;
        }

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
            // Shared by the ranks: rank 0 opens it first (writing or
            // checking its key), the others after it, so none sees a
            // half-made folder.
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
        Ok(Self {
            cfg: cfg.clone(),
            opts: opts.clone(),
            dist,
            resuming,
            started,
            train_dirs,
            val_dirs,
            train_ds,
            val_ds,
            lcfg,
            train_loader,
            val_loader,
            per_epoch,
            total,
            d,
            opt,
            model_vars,
            kd_vars,
            st,
            cache,
            _lock: None,
            _bn_sync: bn_sync,
        })
    }

    /// The training state (after [`new`](Trainer::new): fresh or the
    /// checkpoint's).
    pub fn state(&self) -> &TrainState {
        &self.st
    }

    /// The step budget.
    pub fn total_steps(&self) -> u64 {
        self.total
    }

    /// Whether the run continues from a checkpoint.
    pub fn resuming(&self) -> bool {
        self.resuming
    }

    /// The training and validation clip folders.
    pub fn clips(&self) -> (&[PathBuf], &[PathBuf]) {
        (&self.train_dirs, &self.val_dirs)
    }

    /// The standard hooks for this run (`crate::hooks::standard_hooks`).
    pub fn standard_hooks(&self) -> Result<Vec<Box<dyn Hook>>> {
        crate::hooks::standard_hooks(
            &self.cfg,
            &self.opts.out,
            &self.st,
            self.resuming,
            self.dist.is_main(),
            self.opts.progress,
            self.total,
        )
    }

    fn call(
        &self,
        hooks: &mut [Box<dyn Hook>],
        pending: usize,
        f: &mut dyn FnMut(&mut dyn Hook, &Ctx) -> Result<()>,
    ) -> Result<()> {
        let ctx = Ctx {
            cfg: &self.cfg,
            out: &self.opts.out,
            state: &self.st,
            total: self.total,
            world: self.dist.world_size(),
            pending_micro_batches: pending,
            model_vars: &self.model_vars,
            kd_vars: &self.kd_vars,
            optimizer: &self.opt,
        };
        for h in hooks.iter_mut() {
            f(h.as_mut(), &ctx)?;
        }
        Ok(())
    }

    /// Trains to the budget (or `RunOptions::stop_after` steps, or a stop
    /// signal), calling `hooks` in order at each event; then writes the
    /// final weights (`model.safetensors`) and `summary.json` (rank 0, a
    /// finished run). A stop signal ends with [`Error::Stopped`] after the
    /// hooks have checkpointed the step reached.
    pub fn fit(mut self, hooks: &mut [Box<dyn Hook>]) -> Result<Summary> {
        let cfg = self.cfg.clone();
        let (device, dist) = (self.opts.device, self.dist);
        let (rank, world, main) = (dist.rank(), dist.world_size(), dist.is_main());
        let bucket_bytes = cfg.dist.bucket_bytes();
        let train_mode = cfg.dist.batch_norm != BatchNormMode::Frozen;
        let (params, gn_every) = (self.d.parameters(), cfg.log.grad_norms_every_steps);
        let dist_params = if world > 1 {
            self.d.parameters()
        } else {
            Vec::new()
        };
        let mut guard = NanGuard::with_state(cfg.guard.clone(), self.st.guard.clone());
        let total = self.total;
        let k = cfg.optim.accumulate as u64;
        let mut acc = Accumulation::new(cfg.optim.accumulate);
        let updates_total = total.div_ceil(k);
        let mut first_loss = None;
        let mut recent: Vec<f64> = Vec::new();
        let (mut wait_total, mut step_total) = (0f64, 0f64);
        let mut last_val: Option<OpenLoopMetrics> = None;
        let mut end = End::Finished;
        let mut signalled: Option<bkd_core::stop::Signal> = None;
        let steps_at_start = self.st.global_step;
        let budget_epochs = cfg.budget.epochs.unwrap_or(usize::MAX);

        'epochs: while self.st.epoch < budget_epochs && self.st.global_step < total {
            let mut it = if world > 1 {
                let order = bkd_data::loader::epoch_order(
                    self.train_ds.len(),
                    &self.lcfg,
                    self.st.epoch as u64,
                );
                self.train_loader.epoch_with_order(
                    self.st.epoch as u64,
                    dist.shard(&order, self.per_epoch, cfg.loader.batch_size),
                )
            } else {
                self.train_loader.epoch(self.st.epoch as u64)
            };
            // Skip the batches a checkpoint had consumed (same order: a
            // pure function of seed and epoch).
            for _ in 0..self.st.batch_in_epoch {
                match it.next() {
                    Some(b) => drop(b?),
                    None => break,
                }
            }
            let mut exhausted = false;
            loop {
                if self.st.global_step >= total {
                    break;
                }
                if self
                    .opts
                    .stop_after
                    .is_some_and(|n| self.st.global_step - steps_at_start >= n)
                {
                    end = End::StoppedAfter;
                    break 'epochs;
                }
                let t0 = Instant::now();
                let Some(b) = it.next() else {
                    exhausted = true;
                    break;
                };
                let mut b = b?.to_device(device);
                let wait_s = t0.elapsed().as_secs_f64();
                if self.opts.inject_nan_at.contains(&self.st.global_step) {
                    b.state = b.state.full_like(f64::NAN);
                }
                // Rank r > 0 draws its own dropout/IB noise (rank 0, and a
                // single process, draw the run's).
                let seed = if rank == 0 {
                    cfg.seed
                } else {
                    cfg.seed ^ (rank as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                };
                tch::manual_seed(state::seed_for_step(seed, self.st.global_step));
                let cached = teacher_for_batch(&self.d, self.cache.as_ref(), &b)?;
                let out_step = tch::autocast(cfg.precision == Precision::Bf16, || {
                    self.d.loss(&b, cached.as_ref(), train_mode)
                });
                if let Some(msg) = bkd_nn::take_batch_norm_sync_error() {
                    return Err(Error::Dist(bkd_dist::Error::C10d(msg)));
                }
                let out_step = out_step?;
                let norms = grad_norms::if_due(
                    gn_every,
                    self.st.global_step,
                    &out_step.objective,
                    &params,
                )?;
                let scale = acc.loss_scale();
                // f_backward: a synchronised BatchNorm's all-reduce in
                // backward that fails (a peer gone) comes back as an error.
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
                let grads_ok = self.opt.grads_finite()?;
                let decision = guard.check(&parts, grads_ok)?;
                let lr = cfg.schedule.lr(
                    cfg.optim.lr,
                    self.st.epoch,
                    self.st.global_step / k,
                    updates_total,
                );
                let mut grad_norm = f64::NAN;
                let skip_term = match decision {
                    Decision::Step => {
                        if acc.micro_step() {
                            grad_norm = self.opt.clip_by_group()?;
                            self.opt.step(lr)?;
                            self.opt.zero_grad();
                        }
                        None
                    }
                    Decision::Skip { term } => {
                        // Drop this batch's (and pending micro-batches')
                        // gradients: nothing non-finite reaches the weights.
                        self.opt.zero_grad();
                        acc.reset();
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
                let rec = StepRecord::new(
                    self.st.global_step,
                    self.st.epoch,
                    self.st.batch_in_epoch,
                    &parts,
                    lr,
                    grad_norm,
                    sps,
                    wait_s * 1e3,
                    skip_term,
                    norms,
                );
                self.st.global_step += 1;
                self.st.batch_in_epoch += 1;
                self.st.samples_seen += (b.len() * world) as u64;
                self.st.guard = guard.state().clone();
                self.call(hooks, acc.pending(), &mut |h, ctx| h.on_step(ctx, &rec))?;
                // A stop signal: at the end of a step (no micro-batch
                // pending), agreed by every rank, so that all stop at the
                // same step. (At the end, not the start: a step's first
                // collective stays the one its forward pass makes.)
                if acc.pending() == 0
                    && let Some(sig) = dist.stop_requested()?
                {
                    end = End::Signalled;
                    signalled = Some(sig);
                    break 'epochs;
                }
            }
            if !exhausted && self.st.batch_in_epoch < self.per_epoch {
                // The step budget ended inside the epoch.
                break;
            }
            // End of the epoch.
            self.st.epoch += 1;
            self.st.batch_in_epoch = 0;
            let mut best = false;
            if let Some(vl) = &self.val_loader
                && main
                && cfg.validation.every_epochs > 0
                && self.st.epoch.is_multiple_of(cfg.validation.every_epochs)
            {
                let m = validate(&self.d.student, vl, device)?;
                self.st.last_val_step = Some(self.st.global_step);
                if m.val_loss.is_finite() && self.st.best_val_loss.is_none_or(|b| m.val_loss < b) {
                    self.st.best_val_loss = Some(m.val_loss);
                    self.st.best_step = Some(self.st.global_step);
                    best = true;
                }
                let rec = ValRecord {
                    step: self.st.global_step,
                    epoch: self.st.epoch - 1,
                    metrics: m.clone(),
                };
                last_val = Some(m);
                self.call(hooks, acc.pending(), &mut |h, ctx| {
                    h.on_validation(ctx, &rec, best)
                })?;
            }
            self.call(hooks, acc.pending(), &mut |h, ctx| {
                h.on_epoch_end(ctx, best)
            })?;
        }
        self.call(hooks, acc.pending(), &mut |h, ctx| h.on_finish(ctx, end))?;
        let out = &self.opts.out;
        if let Some(signal) = signalled {
            // The hooks checkpointed the step reached and flushed the logs;
            // the binary exits with 128 + the signal.
            return Err(Error::Stopped {
                signal,
                step: self.st.global_step,
                out: out.clone(),
            });
        }
        let finished = end == End::Finished;
        if finished && main {
            bkd_core::checkpoint::save_varstore(
                &self.d.student.vs,
                &out.join(files::MODEL),
                bkd_core::checkpoint::StorageDtype::F32,
            )?;
        }
        let stats = self.cache.as_ref().map(|c| c.stats());
        let summary = Summary {
            variant: cfg.variant,
            steps: self.st.global_step,
            epochs: self.st.epoch,
            finished,
            first_loss,
            last_loss: (!recent.is_empty())
                .then(|| recent.iter().sum::<f64>() / recent.len() as f64),
            best_val_loss: self.st.best_val_loss,
            best_step: self.st.best_step,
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
            train_samples: self.train_ds.len(),
            val_samples: self.val_ds.as_ref().map_or(0, |d| d.len()),
            model: out.join(files::MODEL),
            seconds: self.started.elapsed().as_secs_f64(),
        };
        if finished && main {
            state::write_atomic(
                &out.join(files::SUMMARY),
                serde_json::to_string_pretty(&summary)
                    .unwrap_or_default()
                    .as_bytes(),
            )?;
        }
        Ok(summary)
    }
}
