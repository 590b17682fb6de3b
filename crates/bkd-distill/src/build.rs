//! The run's models, built in an order that makes a student's initial
//! weights a function of (seed, architecture) alone (docs/training.md,
//! "Randomness and resume").
//!
//! `FrozenTcp::load` builds a randomly initialised TCP before it loads the
//! teacher's weights over it, which draws from libtorch's global generator.
//! Built before the student (as the loop did until issue 35), it shifted
//! the student's draws: a plain and a distilled student of one seed started
//! from different weights. [`build_models`] seeds the generator, builds the
//! student first and only then the teacher (and the caller the KD modules),
//! so `none` and every distillation variant of a seed start from the same
//! student, byte for byte (tested in `tests/tests/kd_seed.rs`, a binary of
//! its own: libtorch's generator is process-wide, and the parallel unit
//! tests of this crate would draw from it between the seeding and the
//! build).

use std::path::Path;

use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, TcpConfig};
use tch::Device;

use crate::error::Result;
use crate::state;

/// The generator seed of the models' initialisation for a run seed
/// (`seed_for_step(seed, u64::MAX)`, a position no training step has).
pub fn init_seed(seed: u64) -> i64 {
    state::seed_for_step(seed, u64::MAX)
}

/// Seeds libtorch with [`init_seed`]`(seed)`, builds the student `model`
/// on `device`, then, when `teacher` is given (its architecture and weights
/// file), loads the frozen teacher. The student's weights depend on
/// (`seed`, `model`) only.
pub fn build_models(
    seed: u64,
    model: &TcpConfig,
    teacher: Option<(&TcpConfig, &Path)>,
    device: Device,
) -> Result<(TcpModel, Option<FrozenTcp>)> {
    tch::manual_seed(init_seed(seed));
    let student = TcpModel::new(model, device)?;
    let teacher = teacher
        .map(|(cfg, path)| FrozenTcp::load(cfg, device, path))
        .transpose()?;
    Ok((student, teacher))
}
