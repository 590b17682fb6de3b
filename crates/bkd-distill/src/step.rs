//! One training step of every variant as library code: a [`Distiller`] owns
//! the student, the KD modules (the IB of M1 and the waypoint attention of
//! M2, in their own `VarStore`) and the frozen teacher, and computes the
//! objective's terms for a batch (`docs/training.md`, "The step";
//! the objective: `crate::objective`).
//!
//! Gradient routing (method.md), with the default (literal) readings:
//! nothing reaches the teacher (it is a [`FrozenTcp`]); `L_IB` trains the
//! IB module on the detached teacher tap; `L_z` moves the student only (the
//! IB encoder runs with detached parameters on the student's tap);
//! `L_rank`, `L_e` and, through the attention, `L_w`/`L_w*` train the
//! attention module; `L_w`, `L_w*`, `L_floor` and `L_task` train the
//! student. `[kd.m1]` and `[kd.m2]` ([`crate::readings`]) change the
//! routing: `ib_on_student` adds the VIB loss of the detached student tap
//! to `L_IB`, `l_z_trains_encoder` lets `L_z` reach the IB encoder,
//! `attention_trained_by = "rank_and_entropy"` detaches `a` inside `L_w`
//! and `L_w*`.
//!
//! The teacher's contribution is a [`TeacherOutputs`] (its waypoints and
//! the adapted IB tap), so a cached copy can replace the live forward
//! ([`Distiller::loss`] with `Some(cached)`) and give the same losses.

use crate::objective::{KdTerms, Objective, ObjectiveWeights, Variant, VariantSpec, objective};
use bkd_buckets::ib::{IbConfig, InformationBottleneck, tap_features};
use bkd_buckets::loss::{IB_BETA, l_z_with, vib_loss};
use bkd_buckets::spec::PlanningStates;
use bkd_data::Batch;
use bkd_swd::attention::{WaypointAttention, WaypointAttentionConfig, measurements_from_state};
use bkd_swd::config::SafetyKernelConfig;
use bkd_swd::kernel::{Obstacles, safety_kernel};
use bkd_swd::loss::{Ties, attention_neg_entropy, attention_weighted_l1, ranking_loss};
use bkd_tcp::loss::{TaskLossConfig, task_loss};
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, Tap, TcpConfig, TcpInput, TcpOutput};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

use crate::error::{Error, Result};
use crate::readings::{AttentionTraining, M1Reading, M2Reading};

/// What the step computes beyond the variant: weights, tap, module
/// architectures, kernel constants. Every field has docs/method.md's default.
///
/// TOML (the `[kd]` table of a run config; all optional):
/// ```text
/// tap = "layer2"
/// ties = "printed"
/// [kd.weights]   alpha_z = 0.1, alpha_r = 0.1, alpha_e = 0.005, …
///                (crate::objective::ObjectiveWeights)
/// [kd.m1]        (crate::readings::M1Reading)
/// [kd.m2]        (crate::readings::M2Reading)
/// [kd.task]      (bkd_tcp::loss::TaskLossConfig)
/// [kd.attention] (bkd_swd::attention::WaypointAttentionConfig)
/// [kd.kernel]    (bkd_swd::config::SafetyKernelConfig; default: the variant's)
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KdConfig {
    /// The teacher and student tap the IB reads (default `layer2`).
    pub tap: Tap,
    /// The ranking loss's treatment of equal ψ (default `printed`).
    pub ties: Ties,
    /// α_z, α_r, α_e and the other terms' weights.
    pub weights: ObjectiveWeights,
    /// M1's gradient routing and `L_z` distance (default: literal).
    pub m1: M1Reading,
    /// M2's gradient routing (default: literal).
    pub m2: M2Reading,
    /// The TCP task loss's weights (its waypoint term is switched by the
    /// variant, [`VariantSpec::task_waypoint_term`]).
    pub task: TaskLossConfig,
    /// The waypoint-attention module of M2.
    pub attention: WaypointAttentionConfig,
    /// The safety kernel's constants; `None`: the variant's kernel with its
    /// defaults ([`SafetyKernelConfig::for_kernel`]).
    pub kernel: Option<SafetyKernelConfig>,
}

impl Default for KdConfig {
    fn default() -> Self {
        Self {
            tap: Tap::Layer2,
            ties: Ties::Printed,
            weights: ObjectiveWeights::default(),
            m1: M1Reading::default(),
            m2: M2Reading::default(),
            task: TaskLossConfig::default(),
            attention: WaypointAttentionConfig::default(),
            kernel: None,
        }
    }
}

impl KdConfig {
    /// Checks the weights, the attention and the kernel config.
    pub fn validate(&self) -> Result<()> {
        self.weights.validate()?;
        self.attention.validate()?;
        if let Some(k) = &self.kernel {
            k.validate()?;
        }
        Ok(())
    }
}

/// The teacher outputs the objective uses, for one batch: what the cache
/// stores per sample.
#[derive(Debug)]
pub struct TeacherOutputs {
    /// The teacher's waypoints, B×T×2 (for `L_w`).
    pub pred_wp: Tensor,
    /// The IB input X^T: the teacher's tap averaged over channels and
    /// flattened, B×(H·W) (`bkd_buckets::ib::tap_features`); `None`
    /// without M1.
    pub ib_input: Option<Tensor>,
}

impl TeacherOutputs {
    /// The names [`TeacherOutputs::named`] gives, in order, for a variant
    /// with (`m1`) or without M1's IB input.
    pub fn names(m1: bool) -> &'static [&'static str] {
        if m1 {
            &["pred_wp", "ib_input"]
        } else {
            &["pred_wp"]
        }
    }

    /// The named tensors, for the cache (`pred_wp`, `ib_input`).
    pub fn named(&self) -> Vec<(&'static str, &Tensor)> {
        let names = Self::names(self.ib_input.is_some());
        let mut v = vec![(names[0], &self.pred_wp)];
        if let Some(t) = &self.ib_input {
            v.push((names[1], t));
        }
        v
    }

    /// The inverse of [`TeacherOutputs::named`]: `named` must hold one of
    /// [`TeacherOutputs::names`]' lists, in its order (the caller checks
    /// the names).
    pub(crate) fn from_named(mut named: Vec<(String, Tensor)>) -> Self {
        let ib_input = (named.len() > 1).then(|| named.remove(1).1);
        TeacherOutputs {
            pred_wp: named.remove(0).1,
            ib_input,
        }
    }
}

/// The KD modules of a variant, in their own store (keys `ib.…`, `swd.…`).
#[derive(Debug)]
pub struct KdModules {
    /// The modules' variables.
    pub vs: nn::VarStore,
    /// M1's information bottleneck.
    pub ib: Option<InformationBottleneck>,
    /// M2's waypoint attention.
    pub attention: Option<WaypointAttention>,
}

/// One step's results: the objective (its `total` to call backward on, its
/// parts to log) and the student's outputs.
#[derive(Debug)]
pub struct StepOutput {
    /// The assembled objective.
    pub objective: Objective,
    /// The student's pass.
    pub student: TcpOutput,
}

/// Student, KD modules and frozen teacher of one variant.
#[derive(Debug)]
pub struct Distiller {
    variant: Variant,
    spec: VariantSpec,
    cfg: KdConfig,
    states: Option<PlanningStates>,
    kernel: Option<SafetyKernelConfig>,
    /// The student (trained).
    pub student: TcpModel,
    /// The KD modules (trained with the student).
    pub kd: KdModules,
    teacher: Option<FrozenTcp>,
}

impl Distiller {
    /// A student trained alone (variant `none`, default settings): no
    /// teacher, no KD modules.
    pub fn plain(student: TcpModel) -> Result<Self> {
        Self::new(Variant::None, &KdConfig::default(), student, None, None)
    }

    /// Builds the KD modules for `variant` around `student` and `teacher`
    /// on the student's device. `states` overrides the variant's planning
    /// states (e.g. with edges fitted on the training set); it must have
    /// the variant's preset's classes. A distillation variant needs a
    /// teacher; `none` must have none. The IB is sized from the tap's shape
    /// ([`Tap::shape`]), which must have one H×W for teacher and student.
    pub fn new(
        variant: Variant,
        cfg: &KdConfig,
        student: TcpModel,
        teacher: Option<FrozenTcp>,
        states: Option<PlanningStates>,
    ) -> Result<Self> {
        cfg.validate()?;
        let spec = variant.spec();
        match (&teacher, spec.distill) {
            (None, true) => {
                return Err(Error::config(
                    "teacher",
                    format!("variant {variant} needs a teacher"),
                ));
            }
            (Some(_), false) => {
                return Err(Error::config(
                    "teacher",
                    format!("variant {variant} trains without a teacher"),
                ));
            }
            _ => {}
        }
        let device = student.vs.device();
        let vs = nn::VarStore::new(device);
        let states = spec
            .states
            .map(|preset| states.unwrap_or_else(|| PlanningStates::for_preset(preset)));
        let mut ib = None;
        if let (Some(st), Some(t)) = (&states, &teacher) {
            let s_cfg = student.model.config();
            let t_shape = cfg.tap.batch_shape(t.config(), 1);
            let s_shape = cfg.tap.batch_shape(s_cfg, 1);
            if t_shape.len() != 4 {
                return Err(Error::config(
                    "kd.tap",
                    format!(
                        "the IB needs a spatial tap (stem, layer1–4), got {}",
                        cfg.tap
                    ),
                ));
            }
            let ib_cfg = IbConfig::for_taps(&t_shape, &s_shape, st)?;
            ib = Some(InformationBottleneck::new(vs.root() / "ib", &ib_cfg)?);
        }
        let attention = (spec.m2 && !spec.uniform_attention)
            .then(|| WaypointAttention::new(vs.root() / "swd", &cfg.attention))
            .transpose()?;
        let kernel = spec.psi_kernel.map(|k| {
            cfg.kernel
                .unwrap_or_else(|| SafetyKernelConfig::for_kernel(k))
        });
        Ok(Self {
            variant,
            spec,
            cfg: cfg.clone(),
            states,
            kernel,
            student,
            kd: KdModules { vs, ib, attention },
            teacher,
        })
    }

    /// The variant.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The planning states M1 labels with (`None` without M1).
    pub fn states(&self) -> Option<&PlanningStates> {
        self.states.as_ref()
    }

    /// The frozen teacher, if the variant has one.
    pub fn teacher(&self) -> Option<&FrozenTcp> {
        self.teacher.as_ref()
    }

    /// The student's architecture.
    pub fn student_config(&self) -> &TcpConfig {
        self.student.model.config()
    }

    /// The device of the student and the KD modules.
    pub fn device(&self) -> Device {
        self.student.vs.device()
    }

    /// Every trainable parameter, named `student.<PyTorch key>` and
    /// `kd.<key>`, sorted by name: what the one optimiser steps (BatchNorm
    /// running statistics are buffers and not included).
    pub fn parameters(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [("student", &self.student.vs), ("kd", &self.kd.vs)] {
            for (k, t) in vs.variables() {
                if t.requires_grad() {
                    v.push((format!("{prefix}.{k}"), t));
                }
            }
        }
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Every variable of student and KD modules (parameters and buffers),
    /// named as in [`Distiller::parameters`]: what a checkpoint holds.
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [("student", &self.student.vs), ("kd", &self.kd.vs)] {
            for (k, t) in vs.variables() {
                v.push((format!("{prefix}.{k}"), t));
            }
        }
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// The live teacher's outputs for `x` (eval mode, no grad); `None` for
    /// `none`.
    pub fn teacher_outputs(&self, x: &TcpInput) -> Result<Option<TeacherOutputs>> {
        let Some(t) = &self.teacher else {
            return Ok(None);
        };
        let out = t.forward(x);
        let ib_input = if self.spec.m1 {
            Some(tap_features(self.cfg.tap.get(&out), "teacher")?)
        } else {
            None
        };
        Ok(Some(TeacherOutputs {
            pred_wp: out.pred_wp,
            ib_input,
        }))
    }

    /// The objective for a batch (on the student's device). `cached`
    /// replaces the live teacher forward; `train` runs student and KD
    /// modules in training mode (dropout, batch statistics, sampled z).
    pub fn loss(
        &self,
        b: &Batch,
        cached: Option<&TeacherOutputs>,
        train: bool,
    ) -> Result<StepOutput> {
        let x = b.tcp_input();
        let live;
        let teacher = match cached {
            Some(c) => Some(c),
            None => {
                live = self.teacher_outputs(&x)?;
                live.as_ref()
            }
        };
        let s_out = self.student.model.forward(&x, train);
        let task_cfg = TaskLossConfig {
            waypoints: self.spec.task_waypoint_term,
            ..self.cfg.task.clone()
        };
        let task = task_loss(&s_out.task_outputs(), &b.task_targets(), &task_cfg)?;
        let mut terms = KdTerms {
            l_task: Some(task.total),
            ..KdTerms::default()
        };
        if self.spec.distill {
            let t = teacher.ok_or_else(|| {
                Error::config(
                    "teacher",
                    format!("variant {} needs teacher outputs", self.variant),
                )
            })?;
            if let (Some(ib), Some(states)) = (&self.kd.ib, &self.states) {
                let xt = t.ib_input.as_ref().ok_or_else(|| {
                    Error::config("teacher", "the teacher outputs have no IB input")
                })?;
                let labels = states.labels(&b.facts)?.to_device(self.device());
                let xs = tap_features(self.cfg.tap.get(&s_out), "student")?;
                let m1 = self.cfg.m1;
                let tr = ib.forward_t(&xt.detach(), train)?;
                // The literal reading draws exactly as before issue 35:
                // the teacher pass, then the student encoding.
                let st = (!m1.l_z_trains_encoder)
                    .then(|| ib.encode_student(&xs, train))
                    .transpose()?;
                let l_ib_t = vib_loss(&tr.mu, &tr.sigma, &tr.logits, &labels, IB_BETA)?.total;
                let l_ib = if m1.ib_on_student {
                    let sr = ib.forward_t(&xs.detach(), train)?;
                    l_ib_t + vib_loss(&sr.mu, &sr.sigma, &sr.logits, &labels, IB_BETA)?.total
                } else {
                    l_ib_t
                };
                terms.l_ib = Some(l_ib);
                terms.l_z = Some(match st {
                    Some(st) => l_z_with(&tr.z, &st.z, m1.l_z_distance, true)?,
                    None => {
                        // PlanKD's code: fresh encoder passes on both taps
                        // with live parameters (`z_real`, `z_fake`).
                        let zt = ib.encode(&xt.detach(), train)?.z;
                        let zs = ib.encode(&xs, train)?.z;
                        l_z_with(&zt, &zs, m1.l_z_distance, false)?
                    }
                });
            }
            let n_wp = b.waypoints.size()[1];
            let a = match &self.kd.attention {
                Some(att) if !self.spec.uniform_attention => {
                    let (command, speed) = measurements_from_state(&b.state)?;
                    att.forward_t(&b.bev, &command, &speed, &b.waypoints, train)?
                        .attention
                }
                _ => Tensor::full(
                    [b.len() as i64, n_wp],
                    1.0 / n_wp as f64,
                    (Kind::Float, self.device()),
                ),
            };
            if let Some(kcfg) = &self.kernel {
                let psi = safety_kernel(
                    &b.waypoints,
                    Obstacles {
                        pos: &b.obstacle_pos,
                        vel: &b.obstacle_vel,
                        mask: &b.obstacle_mask,
                    },
                    kcfg,
                )?;
                terms.l_rank = Some(ranking_loss(
                    &a,
                    &psi,
                    self.spec.margin.unwrap_or(0.0),
                    self.cfg.ties,
                )?);
                terms.l_e = Some(attention_neg_entropy(&a)?);
            }
            let a_w = match self.cfg.m2.attention_trained_by {
                AttentionTraining::AllTerms => a.shallow_clone(),
                AttentionTraining::RankAndEntropy => a.detach(),
            };
            terms.l_w = Some(attention_weighted_l1(&a_w, &s_out.pred_wp, &t.pred_wp)?);
            terms.l_w_star = Some(attention_weighted_l1(&a_w, &s_out.pred_wp, &b.waypoints)?);
            if self.cfg.weights.alpha_floor > 0.0 {
                let uniform = Tensor::full(
                    [b.len() as i64, n_wp],
                    1.0 / n_wp as f64,
                    (Kind::Float, self.device()),
                );
                terms.l_floor = Some(attention_weighted_l1(
                    &uniform,
                    &s_out.pred_wp,
                    &b.waypoints,
                )?);
            }
        }
        let objective = objective(self.variant, &self.cfg.weights, &terms)?;
        Ok(StepOutput {
            objective,
            student: s_out,
        })
    }
}
