//! Hooks of the [`Trainer`](crate::trainer::Trainer) (docs/training.md,
//! "The trainer and its hooks"): what happens around the training step
//! without being part of it.
//!
//! The step itself (seeding, the forward and backward pass, gradient
//! averaging across ranks, accumulation, the non-finite guard, the
//! optimiser update) and the validation pass stay in the trainer, because
//! bit-identical resume rests on them. Everything that only observes or
//! persists the run is a [`Hook`]: the JSONL log, TensorBoard events, PNG
//! curves, the progress bar and checkpoints. A hook sees the run through a
//! read-only [`Ctx`]; it cannot change the weights, the optimiser or the
//! state a checkpoint records, so adding or removing one never changes what
//! a run computes. [`standard_hooks`] gives the set `bkd train` and `bkd
//! distill` use; a caller of [`Trainer::fit`](crate::trainer::Trainer::fit)
//! may add its own (early stopping that reads [`Ctx::state`], an EMA copy,
//! another sink).

use std::io::IsTerminal;
use std::path::Path;

use tch::Tensor;

use crate::config::RunConfig;
use crate::error::Result;
use crate::log::{LogWriter, StepRecord, ValRecord};
use crate::optim::Optimizer;
use crate::state::{self, CheckpointParts, TrainState};
use crate::train::files;

/// `TrainState::extra` key of the number of ranks that wrote a
/// checkpoint (absent: one); `batch_in_epoch` counts its global batches.
pub(crate) const WORLD_SIZE_KEY: &str = "world_size";

/// What a hook sees of the run, at the moment it is called.
pub struct Ctx<'a> {
    /// The resolved run config.
    pub cfg: &'a RunConfig,
    /// The run folder.
    pub out: &'a Path,
    /// The training state after the event (for [`Hook::on_step`]: with the
    /// step counted).
    pub state: &'a TrainState,
    /// The step budget.
    pub total: u64,
    /// Number of ranks.
    pub world: usize,
    /// Micro-batches of gradient accumulation waiting for their update
    /// (a checkpoint is only consistent when 0).
    pub pending_micro_batches: usize,
    /// The student's named variables (PyTorch keys, sorted).
    pub model_vars: &'a [(String, Tensor)],
    /// The KD modules' named variables (sorted).
    pub kd_vars: &'a [(String, Tensor)],
    /// The optimiser (its state is what a checkpoint saves).
    pub optimizer: &'a Optimizer,
}

/// How [`Trainer::fit`](crate::trainer::Trainer::fit) ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The budget was reached.
    Finished,
    /// `RunOptions::stop_after` steps were run (a smoke run); nothing
    /// beyond the last checkpoint is saved, as after a kill.
    StoppedAfter,
    /// A stop signal, agreed by every rank at the end of a step: the step
    /// reached is checkpointed.
    Signalled,
}

/// Something that happens around the training step. Every method has an
/// empty default; an error stops the run with that error.
pub trait Hook {
    /// After every step (skipped by the guard or not), with its record.
    fn on_step(&mut self, _ctx: &Ctx, _rec: &StepRecord) -> Result<()> {
        Ok(())
    }
    /// After a validation pass (rank 0); `improved`: it is the best so far.
    fn on_validation(&mut self, _ctx: &Ctx, _rec: &ValRecord, _improved: bool) -> Result<()> {
        Ok(())
    }
    /// At the end of an epoch, after its validation (if any); `best`: the
    /// epoch's validation was the best so far.
    fn on_epoch_end(&mut self, _ctx: &Ctx, _best: bool) -> Result<()> {
        Ok(())
    }
    /// Once, when the loop ends, before the final weights are written.
    fn on_finish(&mut self, _ctx: &Ctx, _end: End) -> Result<()> {
        Ok(())
    }
}

/// The hooks `bkd train` and `bkd distill` run, in this order: TensorBoard
/// events, the JSONL log, the progress bar, checkpoints, curves. Rank 0
/// gets all of them; the other ranks none (they write nothing). On a
/// resumed run the log is cut back to the checkpoint's step and the events
/// after it are superseded (docs/training.md, "TensorBoard").
pub fn standard_hooks(
    cfg: &RunConfig,
    out: &Path,
    st: &TrainState,
    resuming: bool,
    main: bool,
    progress: bool,
    total: u64,
) -> Result<Vec<Box<dyn Hook>>> {
    if !main {
        return Ok(Vec::new());
    }
    let log_path = out.join(files::LOG);
    let (tb, log) = if resuming {
        let val_done = st.last_val_step == Some(st.global_step);
        (
            crate::tb::TbWriter::create(out, Some(st.global_step))?,
            LogWriter::resume(&log_path, st.global_step, val_done)?.0,
        )
    } else {
        let mut w = crate::tb::TbWriter::create(out, None)?;
        w.text("config", 0, &format!("```toml\n{}\n```", cfg.to_toml()?))?;
        w.hparams(&crate::tb::run_hparams(cfg), crate::tb::HPARAM_METRICS)?;
        w.flush()?;
        (w, LogWriter::create(&log_path)?)
    };
    Ok(vec![
        Box::new(Tensorboard(tb)),
        Box::new(JsonlLog(Some(log))),
        Box::new(Progress::new(
            progress,
            total,
            st.global_step,
            cfg.log.print_every_steps,
        )),
        Box::new(Checkpoints {
            last_saved: resuming.then_some(st.global_step),
        }),
        Box::new(Curves),
    ])
}

/// TensorBoard events (`RUN/tb/`, `crate::tb`): every step record, every
/// validation, flushed every `log.print_every_steps` steps, at each
/// validation and at the end.
pub struct Tensorboard(pub crate::tb::TbWriter);

impl Hook for Tensorboard {
    fn on_step(&mut self, ctx: &Ctx, rec: &StepRecord) -> Result<()> {
        self.0.step_record(rec)?;
        let every = ctx.cfg.log.print_every_steps;
        if every > 0 && ctx.state.global_step.is_multiple_of(every) {
            self.0.flush()?;
        }
        Ok(())
    }
    fn on_validation(&mut self, _ctx: &Ctx, rec: &ValRecord, _improved: bool) -> Result<()> {
        self.0.val_record(rec)
    }
    fn on_finish(&mut self, _ctx: &Ctx, _end: End) -> Result<()> {
        self.0.flush()
    }
}

/// The JSONL log (`RUN/log.jsonl`, `crate::log`), one line per step and
/// per validation, flushed per line; closed at the end.
pub struct JsonlLog(pub Option<LogWriter>);

impl Hook for JsonlLog {
    fn on_step(&mut self, _ctx: &Ctx, rec: &StepRecord) -> Result<()> {
        match self.0.as_mut() {
            Some(l) => l.step(rec.clone()),
            None => Ok(()),
        }
    }
    fn on_validation(&mut self, _ctx: &Ctx, rec: &ValRecord, _improved: bool) -> Result<()> {
        match self.0.as_mut() {
            Some(l) => l.val(rec.clone()),
            None => Ok(()),
        }
    }
    fn on_finish(&mut self, _ctx: &Ctx, _end: End) -> Result<()> {
        self.0 = None;
        Ok(())
    }
}

/// PNG curves (`RUN/curves/`, `crate::curves`), redrawn from the log every
/// `log.curves_every_steps` steps, after each validation and at the end.
pub struct Curves;

impl Curves {
    fn refresh(ctx: &Ctx) -> Result<()> {
        crate::curves::refresh(&ctx.out.join(files::LOG), &ctx.out.join(files::CURVES)).map(|_| ())
    }
}

impl Hook for Curves {
    fn on_step(&mut self, ctx: &Ctx, _rec: &StepRecord) -> Result<()> {
        let every = ctx.cfg.log.curves_every_steps;
        if every > 0 && ctx.state.global_step.is_multiple_of(every) {
            Self::refresh(ctx)?;
        }
        Ok(())
    }
    fn on_validation(&mut self, ctx: &Ctx, _rec: &ValRecord, _improved: bool) -> Result<()> {
        Self::refresh(ctx)
    }
    fn on_finish(&mut self, ctx: &Ctx, end: End) -> Result<()> {
        match end {
            End::StoppedAfter => Ok(()),
            End::Finished | End::Signalled => Self::refresh(ctx),
        }
    }
}

/// Checkpoints (`RUN/checkpoints/`, `crate::state`): every
/// `checkpoint.every_steps` steps and at every epoch end (marked best when
/// the epoch's validation was), never with micro-batches pending; at a stop
/// signal and at the end of the budget, the step reached unless it was just
/// saved.
pub struct Checkpoints {
    /// The step of the newest checkpoint written (or resumed from).
    pub last_saved: Option<u64>,
}

impl Checkpoints {
    fn save(&mut self, ctx: &Ctx, best: bool) -> Result<()> {
        let optim = ctx.optimizer.state_tensors();
        let mut with_world;
        let train = if ctx.world > 1 {
            with_world = ctx.state.clone();
            with_world
                .extra
                .insert(WORLD_SIZE_KEY.into(), serde_json::json!(ctx.world));
            &with_world
        } else {
            ctx.state
        };
        state::save(
            ctx.out,
            &CheckpointParts {
                model: ctx.model_vars,
                kd: ctx.kd_vars,
                optim: &optim,
                train,
                schedule: &ctx.cfg.schedule,
            },
            best,
            ctx.cfg.checkpoint.keep_last,
        )?;
        self.last_saved = Some(ctx.state.global_step);
        Ok(())
    }
}

impl Hook for Checkpoints {
    fn on_step(&mut self, ctx: &Ctx, _rec: &StepRecord) -> Result<()> {
        if ctx.cfg.checkpoint.due(ctx.state.global_step) && ctx.pending_micro_batches == 0 {
            self.save(ctx, false)?;
        }
        Ok(())
    }
    fn on_epoch_end(&mut self, ctx: &Ctx, best: bool) -> Result<()> {
        if ctx.pending_micro_batches == 0 {
            self.save(ctx, best)?;
        }
        Ok(())
    }
    fn on_finish(&mut self, ctx: &Ctx, end: End) -> Result<()> {
        let unsaved = self.last_saved != Some(ctx.state.global_step);
        match end {
            End::Signalled if unsaved => self.save(ctx, false),
            End::Finished if unsaved && ctx.pending_micro_batches == 0 => self.save(ctx, false),
            _ => Ok(()),
        }
    }
}

/// The progress bar on a terminal, or a line every `log.print_every_steps`
/// steps otherwise; validation results and skipped steps as lines.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    every: u64,
    enabled: bool,
}

impl Progress {
    /// A bar over `total` steps at `done`, or lines every `every` steps;
    /// silent when not `enabled`.
    pub fn new(enabled: bool, total: u64, done: u64, every: u64) -> Self {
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

    fn line(&self, s: &str) {
        match &self.bar {
            Some(b) => b.println(s),
            None if self.enabled => println!("{s}"),
            None => {}
        }
    }
}

impl Hook for Progress {
    fn on_step(&mut self, ctx: &Ctx, rec: &StepRecord) -> Result<()> {
        if let Some(term) = &rec.skip_term {
            self.line(&format!(
                "step {}: non-finite {term}, step skipped ({} so far)",
                rec.step, ctx.state.guard.total
            ));
        }
        let (step, total) = (ctx.state.global_step, ctx.total);
        let loss = rec.terms.get("total").copied().unwrap_or(f64::NAN);
        let sps = rec.samples_per_s;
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
        Ok(())
    }
    fn on_validation(&mut self, _ctx: &Ctx, rec: &ValRecord, _improved: bool) -> Result<()> {
        let m = &rec.metrics;
        self.line(&format!(
            "epoch {}: val_loss {:.4}, ADE {:.3} m, FDE {:.3} m, action accuracy {:.3}",
            rec.epoch + 1,
            m.val_loss,
            m.ade,
            m.fde,
            m.action_accuracy
        ));
        Ok(())
    }
    fn on_finish(&mut self, _ctx: &Ctx, _end: End) -> Result<()> {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
        Ok(())
    }
}
