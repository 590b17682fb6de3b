//! Adam and AdamW on tensors, with a state that is saved in checkpoints
//! (`tch::nn::Optimizer` cannot export its moments, so a resumed run could
//! not continue exactly). See `docs/training.md`, "Optimiser".
//!
//! The update is `torch.optim.Adam` / `torch.optim.AdamW`'s single-tensor
//! path (PyTorch 2.11, `amsgrad = false`), op for op. For parameter θ with
//! gradient g at its t-th update (t counted per parameter, from 1):
//!
//! ```text
//! Adam:   g ← g + λ·θ                       (L2 decay added to the gradient)
//! AdamW:  θ ← θ·(1 − η·λ)                    (decoupled decay)
//! m ← m + (1 − β₁)·(g − m)                  (exp_avg.lerp_(g, 1 − β₁))
//! v ← β₂·v + (1 − β₂)·g²
//! θ ← θ − (η / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)     (ε outside the root)
//! ```
//!
//! Defaults are the reference TCP's (`configure_optimizers`): Adam,
//! η = 1e-4, λ = 1e-7, β = (0.9, 0.999), ε = 1e-8. A parameter whose
//! gradient is undefined (it never took part in a backward pass) is skipped,
//! as PyTorch skips `p.grad is None`; its step count stays 0.
//!
//! `zero_grad` zeroes gradients in place (tch cannot reset a gradient to
//! undefined), i.e. PyTorch's `zero_grad(set_to_none=False)`: a parameter
//! that had a gradient once and takes no part in a later backward is still
//! updated from its moments. In the TCP and KD modules every trainable
//! parameter takes part in every step, so this never differs from the
//! default `set_to_none=True`.
//!
//! Parameter groups ([`ParamGroup`]: `student`, `ib`, `attention`, chosen
//! by the parameter's name): each has its own settings ([`GroupSettings`],
//! `[optim]` for the student, `[optim.ib]`, `[optim.attention]`), its own
//! learning rate (following the schedule or constant) and its own
//! gradient clipping ([`Optimizer::clip_by_group`]). Defaults: the IB is
//! stepped as PlanKD's code steps it (its own `torch.optim.Adam(lr=1e-4)`:
//! λ = 0, no schedule, no clipping), the attention like the student.
//! The saved state is per parameter, so it holds every group's moments and
//! checkpoints of the one-group optimiser load unchanged.
//!
//! Gradient accumulation (k micro-batches per update): the loop scales each
//! micro-batch's loss by 1/k before `backward` (gradients add up in `.grad`),
//! and calls `clip_grad_norm` / `step` / `zero_grad` only when
//! [`Accumulation::micro_step`] says the k-th micro-batch is done. With
//! batch-mean losses this gives the gradient of the mean over the k·B
//! samples. The learning-rate schedule and the global step count updates,
//! not micro-batches.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::{Error, Result, adam_fused};

pub use crate::optim_groups::{
    GroupOptimConfig, GroupSchedule, GroupSettings, PLANKD_IB, ParamGroup,
};

/// Adam (L2 decay in the gradient) or AdamW (decoupled decay).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimKind {
    /// `torch.optim.Adam` (the reference's).
    #[default]
    Adam,
    /// `torch.optim.AdamW`.
    Adamw,
}

/// Optimiser settings (TOML table `[optim]`; every key optional). The
/// top-level keys are the student's group (and the attention's, unless
/// `[optim.attention]` says otherwise); `[optim.ib]` and
/// `[optim.attention]` are [`GroupOptimConfig`]s.
///
/// ```text
/// kind = "adam"          # or "adamw"
/// lr = 1e-4              # base learning rate η (the schedule scales it)
/// weight_decay = 1e-7    # λ
/// betas = [0.9, 0.999]
/// eps = 1e-8
/// clip_grad_norm = 0.0   # max L2 norm of the group's gradients; 0 = off
/// accumulate = 1         # micro-batches per update
/// [optim.ib]             # default: PlanKD's IB optimiser, Adam lr 1e-4,
///                        # weight_decay 0, schedule "constant", no clipping
/// [optim.attention]      # default: the student's settings
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Adam or AdamW (default Adam).
    pub kind: OptimKind,
    /// Base learning rate η (default 1e-4).
    pub lr: f64,
    /// Weight decay λ (default 1e-7).
    pub weight_decay: f64,
    /// (β₁, β₂) (default (0.9, 0.999)).
    pub betas: [f64; 2],
    /// ε, added outside the square root (default 1e-8).
    pub eps: f64,
    /// Clip the L2 norm of the student group's gradients to this value
    /// before each update (`torch.nn.utils.clip_grad_norm_` over the
    /// group); 0 turns clipping off (default).
    pub clip_grad_norm: f64,
    /// Gradient accumulation: micro-batches per update (default 1).
    pub accumulate: usize,
    /// The IB module's group (`kd.ib.…`); unset keys: PlanKD's IB optimiser.
    pub ib: GroupOptimConfig,
    /// The waypoint attention's group (`kd.swd.…`); unset keys: the
    /// student's.
    pub attention: GroupOptimConfig,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            kind: OptimKind::Adam,
            lr: 1e-4,
            weight_decay: 1e-7,
            betas: [0.9, 0.999],
            eps: 1e-8,
            clip_grad_norm: 0.0,
            accumulate: 1,
            ib: GroupOptimConfig::default(),
            attention: GroupOptimConfig::default(),
        }
    }
}

/// Counts micro-batches for gradient accumulation (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accumulation {
    every: usize,
    seen: usize,
}

impl Accumulation {
    /// `every` micro-batches per update (values below 1 count as 1).
    pub fn new(every: usize) -> Self {
        Accumulation {
            every: every.max(1),
            seen: 0,
        }
    }

    /// The factor 1/k each micro-batch's loss is multiplied by.
    pub fn loss_scale(&self) -> f64 {
        1.0 / self.every as f64
    }

    /// Records one finished micro-batch (after its `backward`); `true` when
    /// it was the k-th, i.e. the optimiser steps now (the count restarts).
    pub fn micro_step(&mut self) -> bool {
        self.seen += 1;
        if self.seen == self.every {
            self.seen = 0;
            true
        } else {
            false
        }
    }

    /// Micro-batches accumulated since the last update.
    pub fn pending(&self) -> usize {
        self.seen
    }

    /// Forgets accumulated micro-batches (after a skipped step).
    pub fn reset(&mut self) {
        self.seen = 0;
    }
}

#[derive(Debug)]
struct ParamState {
    name: String,
    group: ParamGroup,
    param: Tensor,
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    /// Updates this parameter has had (PyTorch's per-parameter `step`).
    step: i64,
}

/// One parameter's update at its t-th step: the group's settings and
/// learning rate, as the op-by-op path and the fused pass both use them.
struct Update {
    kind: OptimKind,
    lr: f64,
    wd: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    bias_correction1: f64,
    bias_correction2_sqrt: f64,
}

impl Update {
    fn of(g: &GroupSettings, lr: f64, step: i64) -> Self {
        let [beta1, beta2] = g.betas;
        let t = step as f64;
        Update {
            kind: g.kind,
            lr,
            wd: g.weight_decay,
            beta1,
            beta2,
            eps: g.eps,
            bias_correction1: 1.0 - beta1.powf(t),
            bias_correction2_sqrt: (1.0 - beta2.powf(t)).powf(0.5),
        }
    }

    /// The scalars of [`adam_fused::step`], rounded to f32 as libtorch
    /// rounds a `Scalar` for an f32 tensor.
    fn scalars(&self) -> adam_fused::Scalars {
        let decay = self.wd != 0.0;
        adam_fused::Scalars {
            decoupled: (decay && self.kind == OptimKind::Adamw)
                .then_some((1.0 - self.lr * self.wd) as f32),
            l2: (decay && self.kind == OptimKind::Adam).then_some(self.wd as f32),
            one_minus_beta1: (1.0 - self.beta1) as f32,
            beta2: self.beta2 as f32,
            one_minus_beta2: (1.0 - self.beta2) as f32,
            bias_correction2_sqrt: self.bias_correction2_sqrt as f32,
            eps: self.eps as f32,
            neg_step_size: (-(self.lr / self.bias_correction1)) as f32,
        }
    }

    /// PyTorch's single-tensor update, op for op (the module docs).
    fn by_ops(&self, p: &mut ParamState, grad: Tensor) -> Result<()> {
        let grad = if self.wd != 0.0 {
            match self.kind {
                OptimKind::Adamw => {
                    let _ = p.param.f_mul_scalar_(1.0 - self.lr * self.wd)?;
                    grad
                }
                OptimKind::Adam => grad.f_add(&p.param.f_mul_scalar(self.wd)?)?,
            }
        } else {
            grad
        };
        let _ = p.exp_avg.f_lerp_(&grad, 1.0 - self.beta1)?;
        // v·β₂ + 1·((1 − β₂)·g)·g: the same products as PyTorch's
        // addcmul_(g, g, value = 1 − β₂).
        let _ = p.exp_avg_sq.f_mul_scalar_(self.beta2)?;
        let _ = p
            .exp_avg_sq
            .f_addcmul_(&grad.f_mul_scalar(1.0 - self.beta2)?, &grad)?;
        let step_size = self.lr / self.bias_correction1;
        let mut denom = p
            .exp_avg_sq
            .f_sqrt()?
            .f_div_scalar(self.bias_correction2_sqrt)?;
        let _ = denom.f_add_scalar_(self.eps)?;
        let _ = p
            .param
            .f_addcdiv_(&p.exp_avg.f_mul_scalar(-step_size)?, &denom)?;
        Ok(())
    }
}

/// Key of the update counter in [`Optimizer::state_tensors`].
pub const STEPS_KEY: &str = "optimizer.steps";

/// Adam / AdamW over named trainable tensors, in groups.
#[derive(Debug)]
pub struct Optimizer {
    cfg: OptimConfig,
    groups: [GroupSettings; 3],
    params: Vec<ParamState>,
    steps: i64,
    /// Whether [`adam_fused`] updates the tensors it applies to.
    fused: bool,
    /// The fused update's buffer for √v (as large as the largest parameter
    /// it updated; not state: never saved).
    scratch: Option<Tensor>,
}

impl Optimizer {
    /// An optimiser over `params` (names unique, each a floating-point
    /// tensor that requires grad, e.g. `VarStore::trainable_variables` with
    /// their names), each in the group its name gives ([`ParamGroup::of`]).
    /// Moments start at zero (as PyTorch's lazily created ones).
    pub fn new(params: Vec<(String, Tensor)>, cfg: OptimConfig) -> Result<Self> {
        cfg.validate()?;
        let mut seen = BTreeSet::new();
        let mut out = Vec::with_capacity(params.len());
        for (name, param) in params {
            if !seen.insert(name.clone()) {
                return Err(Error::Optim(format!("parameter '{name}' given twice")));
            }
            if !param.is_floating_point() {
                return Err(Error::Optim(format!(
                    "parameter '{name}' is not floating point ({:?})",
                    param.kind()
                )));
            }
            if !param.requires_grad() {
                return Err(Error::Optim(format!(
                    "parameter '{name}' does not require grad (frozen tensors must not be \
                     given to the optimizer)"
                )));
            }
            let exp_avg = tch::no_grad(|| param.f_zeros_like())?;
            let exp_avg_sq = tch::no_grad(|| param.f_zeros_like())?;
            out.push(ParamState {
                group: ParamGroup::of(&name),
                name,
                param,
                exp_avg,
                exp_avg_sq,
                step: 0,
            });
        }
        let groups = ParamGroup::ALL.map(|g| cfg.group(g));
        Ok(Optimizer {
            cfg,
            groups,
            params: out,
            steps: 0,
            fused: true,
            scratch: None,
        })
    }

    /// Whether the update runs as one fused pass per parameter where it
    /// applies (contiguous f32 CPU tensors; the default) or op by op
    /// everywhere. Both give the same bits (`optim_tests.rs`); the switch is
    /// for that test and for `bkd bench train`.
    pub fn set_fused(&mut self, on: bool) {
        self.fused = on;
    }

    /// The settings.
    pub fn config(&self) -> &OptimConfig {
        &self.cfg
    }

    /// The resolved settings of a group.
    pub fn group_settings(&self, g: ParamGroup) -> &GroupSettings {
        &self.groups[g as usize]
    }

    /// The learning rate each group steps with when the run's schedule
    /// gives `lr` for the student (whose base rate is `optim.lr`):
    /// `follow` groups `η_g · lr/η` (exactly `lr` when `η_g = η`),
    /// `constant` groups `η_g`.
    pub fn group_lr(&self, g: ParamGroup, lr: f64) -> f64 {
        let s = &self.groups[g as usize];
        match s.schedule {
            GroupSchedule::Constant => s.lr,
            GroupSchedule::Follow if s.lr == self.cfg.lr => lr,
            GroupSchedule::Follow => s.lr * (lr / self.cfg.lr),
        }
    }

    /// The parameter names, in the order given to [`Optimizer::new`].
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.params.iter().map(|p| p.name.as_str())
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// `true` when no parameter was given.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Number of elements over all parameters.
    pub fn numel(&self) -> usize {
        self.params.iter().map(|p| p.param.numel()).sum()
    }

    /// Updates done so far ([`Optimizer::step`] calls).
    pub fn steps(&self) -> i64 {
        self.steps
    }

    /// Zeroes every defined gradient in place (see the module docs).
    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.param.zero_grad();
        }
    }

    fn grads(&self) -> Vec<Tensor> {
        self.params
            .iter()
            .map(|p| p.param.grad())
            .filter(|g| g.defined())
            .collect()
    }

    fn total_norm(grads: &[Tensor]) -> Result<Option<Tensor>> {
        let Some(first) = grads.first() else {
            return Ok(None);
        };
        let device = first.device();
        let norms = grads
            .iter()
            .map(|g| g.f_norm()?.f_to_device(device))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        Ok(Some(Tensor::f_stack(&norms, 0)?.f_norm()?))
    }

    /// The global L2 norm of all defined gradients, `‖(‖g₁‖, …, ‖gₙ‖)‖₂`
    /// (0 when none is defined; NaN/∞ when a gradient is not finite).
    pub fn grad_norm(&self) -> Result<f64> {
        let grads = self.grads();
        tch::no_grad(|| match Self::total_norm(&grads)? {
            None => Ok(0.0),
            Some(n) => Ok(n.f_double_value(&[])?),
        })
    }

    /// `torch.nn.utils.clip_grad_norm_(params, max_norm)`: multiplies every
    /// gradient by `min(1, max_norm / (‖g‖ + 1e-6))` and returns the norm
    /// before clipping. A non-finite norm is returned as is (the gradients
    /// are then scaled by NaN/0, as PyTorch does; check
    /// [`Optimizer::grads_finite`] first and skip the step).
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> Result<f64> {
        let grads = self.grads();
        tch::no_grad(|| {
            let Some(total) = Self::total_norm(&grads)? else {
                return Ok(0.0);
            };
            // PyTorch: clip_coef = max_norm / (total + 1e-6), computed as
            // reciprocal(total + 1e-6) * max_norm (Tensor.__rtruediv__).
            let coef = total
                .f_add_scalar(1e-6)?
                .f_reciprocal()?
                .f_mul_scalar(max_norm)?
                .f_clamp_max(1.0)?;
            for g in &grads {
                let mut g = g.shallow_clone();
                let c = coef.f_to_device(g.device())?;
                let _ = g.f_mul_(&c)?;
            }
            Ok(total.f_double_value(&[])?)
        })
    }

    /// Clips each group's gradients on the group's own norm with its own
    /// `clip_grad_norm` (groups with 0 are not clipped), as
    /// `clip_grad_norm_` over that group's parameters; returns the global
    /// norm of all gradients before clipping (for the log).
    pub fn clip_by_group(&mut self) -> Result<f64> {
        let total = self.grad_norm()?;
        for g in ParamGroup::ALL {
            let max_norm = self.groups[g as usize].clip_grad_norm;
            if max_norm <= 0.0 {
                continue;
            }
            let grads: Vec<Tensor> = self
                .params
                .iter()
                .filter(|p| p.group == g)
                .map(|p| p.param.grad())
                .filter(|t| t.defined())
                .collect();
            tch::no_grad(|| -> Result<()> {
                let Some(norm) = Self::total_norm(&grads)? else {
                    return Ok(());
                };
                let coef = norm
                    .f_add_scalar(1e-6)?
                    .f_reciprocal()?
                    .f_mul_scalar(max_norm)?
                    .f_clamp_max(1.0)?;
                for t in &grads {
                    let mut t = t.shallow_clone();
                    let c = coef.f_to_device(t.device())?;
                    let _ = t.f_mul_(&c)?;
                }
                Ok(())
            })?;
        }
        Ok(total)
    }

    /// Whether every defined gradient is finite (one device sync).
    pub fn grads_finite(&self) -> Result<bool> {
        let grads = self.grads();
        if grads.is_empty() {
            return Ok(true);
        }
        tch::no_grad(|| {
            let device = grads[0].device();
            let flags = grads
                .iter()
                .map(|g| g.f_isfinite()?.f_all()?.f_to_device(device))
                .collect::<std::result::Result<Vec<_>, _>>()?;
            Ok(Tensor::f_stack(&flags, 0)?.f_all()?.f_int64_value(&[])? != 0)
        })
    }

    /// Names of the parameters whose gradient holds a NaN or ∞ (for logs).
    pub fn non_finite_grads(&self) -> Result<Vec<String>> {
        let mut out = Vec::new();
        tch::no_grad(|| -> Result<()> {
            for p in &self.params {
                let g = p.param.grad();
                if g.defined() && g.f_isfinite()?.f_all()?.f_int64_value(&[])? == 0 {
                    out.push(p.name.clone());
                }
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// One Adam/AdamW update of every parameter with a defined gradient, in
    /// place, under `no_grad`: `lr` is the schedule's value for the student
    /// group; every group steps with its own settings at
    /// [`Optimizer::group_lr`].
    pub fn step(&mut self, lr: f64) -> Result<()> {
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(Error::Optim(format!(
                "learning rate must be finite and >= 0, got {lr}"
            )));
        }
        let lrs = ParamGroup::ALL.map(|g| self.group_lr(g, lr));
        let groups = self.groups;
        let fused = self.fused;
        let scratch = &mut self.scratch;
        tch::no_grad(|| -> Result<()> {
            for p in &mut self.params {
                let grad = p.param.grad();
                if !grad.defined() {
                    continue;
                }
                let g = &groups[p.group as usize];
                p.step += 1;
                let u = Update::of(g, lrs[p.group as usize], p.step);
                if fused && adam_fused::applies(&p.param, &grad, &p.exp_avg, &p.exp_avg_sq) {
                    let n = p.param.numel();
                    if scratch.as_ref().is_none_or(|t| t.numel() < n) {
                        let size = [n as i64];
                        *scratch = Some(Tensor::f_empty(size, (Kind::Float, tch::Device::Cpu))?);
                    }
                    let r = scratch.as_ref().expect("scratch set above");
                    adam_fused::step(&p.param, &grad, &p.exp_avg, &p.exp_avg_sq, r, u.scalars())?;
                } else {
                    u.by_ops(p, grad)?;
                }
            }
            Ok(())
        })?;
        self.steps += 1;
        Ok(())
    }

    /// The optimiser state as named tensors (shallow: they share storage
    /// with the optimiser): `exp_avg.<param>`, `exp_avg_sq.<param>` (the
    /// parameter's shape and dtype), `step.<param>` (i64 scalar) for every
    /// parameter, and [`STEPS_KEY`] (i64 scalar).
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(3 * self.params.len() + 1);
        for p in &self.params {
            out.push((format!("exp_avg.{}", p.name), p.exp_avg.shallow_clone()));
            out.push((
                format!("exp_avg_sq.{}", p.name),
                p.exp_avg_sq.shallow_clone(),
            ));
            out.push((format!("step.{}", p.name), Tensor::from(p.step)));
        }
        out.push((STEPS_KEY.to_string(), Tensor::from(self.steps)));
        out
    }

    /// Restores a state written by [`Optimizer::state_tensors`], strictly:
    /// every moment and step of every parameter must be present with the
    /// parameter's shape, and nothing else; all problems are listed in one
    /// error and nothing is changed unless everything fits.
    pub fn load_state_tensors(&mut self, state: Vec<(String, Tensor)>) -> Result<()> {
        let mut file: BTreeMap<String, Tensor> = state.into_iter().collect();
        let mut problems = Vec::new();
        let mut expected: Vec<(String, Option<Vec<i64>>)> = Vec::new();
        for p in &self.params {
            let shape = p.param.size();
            expected.push((format!("exp_avg.{}", p.name), Some(shape.clone())));
            expected.push((format!("exp_avg_sq.{}", p.name), Some(shape)));
            expected.push((format!("step.{}", p.name), None));
        }
        expected.push((STEPS_KEY.to_string(), None));
        for (key, shape) in &expected {
            match (file.get(key), shape) {
                (None, _) => problems.push(format!("missing '{key}'")),
                (Some(t), Some(s)) if &t.size() != s => problems.push(format!(
                    "'{key}' has shape {:?}, the parameter {:?}",
                    t.size(),
                    s
                )),
                (Some(t), None) if t.numel() != 1 || t.is_floating_point() => {
                    problems.push(format!(
                        "'{key}' must be an integer scalar, got {:?} {:?}",
                        t.kind(),
                        t.size()
                    ))
                }
                _ => {}
            }
        }
        let known: BTreeSet<&str> = expected.iter().map(|(k, _)| k.as_str()).collect();
        for k in file.keys().filter(|k| !known.contains(k.as_str())) {
            problems.push(format!("unexpected '{k}'"));
        }
        if !problems.is_empty() {
            return Err(Error::Optim(format!(
                "state does not fit the parameters: {}",
                problems.join("; ")
            )));
        }
        let int = |t: &Tensor| -> Result<i64> { Ok(t.f_to_kind(Kind::Int64)?.f_int64_value(&[])?) };
        let mut steps = Vec::with_capacity(self.params.len());
        for p in &self.params {
            let s = int(&file[&format!("step.{}", p.name)])?;
            if s < 0 {
                return Err(Error::Optim(format!("'step.{}' is negative ({s})", p.name)));
            }
            steps.push(s);
        }
        let total = int(&file[STEPS_KEY])?;
        tch::no_grad(|| -> Result<()> {
            for p in &mut self.params {
                for (prefix, dst) in [
                    ("exp_avg", &mut p.exp_avg),
                    ("exp_avg_sq", &mut p.exp_avg_sq),
                ] {
                    let src = file
                        .remove(&format!("{prefix}.{}", p.name))
                        .expect("checked above");
                    let src = src.f_to_device(dst.device())?.f_to_kind(dst.kind())?;
                    dst.f_copy_(&src)?;
                }
            }
            Ok(())
        })?;
        for (p, s) in self.params.iter_mut().zip(steps) {
            p.step = s;
        }
        self.steps = total;
        Ok(())
    }
}

#[cfg(test)]
#[path = "optim_tests.rs"]
pub(crate) mod tests;
