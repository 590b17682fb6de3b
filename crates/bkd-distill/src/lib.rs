//! `bkd-distill`: the training engine of bucketkd-rs.
//!
//! One loop trains a TCP alone (variant `none`, the teacher included) or
//! distils a student with any variant (`plankd`, `bucketkd`, `bucketkd-m1`,
//! `bucketkd-m2`); see `docs/training.md`.
//!
//! - [`step`]: one step of every variant as library code (student, KD
//!   modules, frozen teacher → the objective's terms).
//! - [`config`]: [`config::RunConfig`], the run's TOML with `--set` overrides.
//! - [`train`]: the loop (budgets, validation, checkpoints, resume, logging).
//! - [`optim`], [`schedule`]: Adam/AdamW on tensors with saved state; StepLR,
//!   cosine with warm-up.
//! - [`state`]: checkpoints and the run state (atomic writes, resume).
//! - [`log`], [`curves`], [`tb`]: JSONL logs, PNG curves and TensorBoard event files;
//!   [`json_f64`]: the serde of their non-finite numbers.
//! - [`readings`]: the `[kd.m1]`/`[kd.m2]` readings of the method (literal
//!   or PlanKD's code / the paper's text).
//! - [`grad_norms`]: per-term gradient norms on the student and KD modules.
//! - [`build`]: the run's models, seeded so that a student's initial
//!   weights depend only on (seed, architecture).
//! - [`guard`]: the non-finite loss/gradient guard.
//! - [`cache`]: the teacher-output cache.
//! - [`metrics`]: open-loop validation metrics (and the safety-relevant
//!   frame mask).
//! - [`dist`]: data-parallel training on c10d (`docs/distributed.md`).
//!
//! Evaluating a trained model is `bkd-eval`'s, the experiment runner
//! `bkd-experiment`'s; the engine knows neither, nor the simulator.

mod adam_fused;
pub mod build;
pub mod cache;
pub mod config;
pub mod curves;
pub mod dist;
pub mod error;
pub mod grad_norms;
pub mod guard;
pub mod hooks;
pub mod json_f64;
pub mod log;
pub mod metrics;
pub mod objective;
pub mod optim;
pub mod optim_groups;
pub mod readings;
pub mod schedule;
pub mod state;
pub mod step;
pub mod tb;
pub mod teacher_rows;
pub mod train;
pub mod trainer;

pub use error::{Error, Result};
