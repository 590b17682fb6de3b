//! The optimiser's parameter groups (`docs/training.md`, "Optimiser";
//! docs/method.md, "Optimiser groups"): `student`, `ib`, `attention`, chosen
//! by the parameter's name, each with its own settings (`[optim]` for the
//! student, `[optim.ib]`, `[optim.attention]`), learning rate (following
//! the schedule or constant) and clipping. Defaults: the IB as PlanKD's
//! code steps it ([`PLANKD_IB`]), the attention like the student. Used by
//! [`crate::optim`], which re-exports these types.

use serde::{Deserialize, Serialize};

use crate::optim::{OptimConfig, OptimKind};
use crate::{Error, Result};

/// The optimiser groups. A parameter's group is chosen by its name
/// ([`ParamGroup::of`]), as `bkd_distill::step::Distiller::parameters`
/// names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamGroup {
    /// The student (and any name outside the KD modules).
    Student,
    /// The IB module of M1 (`kd.ib.…`).
    Ib,
    /// The waypoint attention of M2 (`kd.swd.…`).
    Attention,
}

impl ParamGroup {
    /// Every group, in order.
    pub const ALL: [ParamGroup; 3] = [ParamGroup::Student, ParamGroup::Ib, ParamGroup::Attention];

    /// The group of a parameter named as the distiller names it.
    pub fn of(name: &str) -> Self {
        if name.starts_with("kd.ib.") {
            ParamGroup::Ib
        } else if name.starts_with("kd.swd.") {
            ParamGroup::Attention
        } else {
            ParamGroup::Student
        }
    }

    /// The config / log name (`student`, `ib`, `attention`).
    pub fn name(self) -> &'static str {
        match self {
            ParamGroup::Student => "student",
            ParamGroup::Ib => "ib",
            ParamGroup::Attention => "attention",
        }
    }
}

/// How a group's learning rate moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroupSchedule {
    /// The run's schedule scales the group's rate as it scales the
    /// student's: `η_g · η(t)/η`.
    Follow,
    /// The group's rate stays `η_g` (PlanKD's IB optimiser has no
    /// scheduler).
    Constant,
}

/// One group's settings in the TOML (`[optim.ib]`, `[optim.attention]`);
/// every key optional, an unset key takes the group's default
/// ([`OptimConfig::group`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroupOptimConfig {
    /// Adam or AdamW.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<OptimKind>,
    /// Base learning rate η_g.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
    /// Weight decay λ.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f64>,
    /// (β₁, β₂).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub betas: Option<[f64; 2]>,
    /// ε.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eps: Option<f64>,
    /// Clip the group's gradient norm to this value; 0 = off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clip_grad_norm: Option<f64>,
    /// `follow` the run's schedule or stay `constant`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<GroupSchedule>,
}

/// One group's resolved settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupSettings {
    /// Adam or AdamW.
    pub kind: OptimKind,
    /// Base learning rate η_g.
    pub lr: f64,
    /// Weight decay λ.
    pub weight_decay: f64,
    /// (β₁, β₂).
    pub betas: [f64; 2],
    /// ε.
    pub eps: f64,
    /// Max gradient norm of the group; 0 = off.
    pub clip_grad_norm: f64,
    /// How the rate moves.
    pub schedule: GroupSchedule,
}

/// PlanKD's IB optimiser (`interfuser/plankd.py`, `PlanKD.__init__`:
/// `torch.optim.Adam(self.IB.parameters(), lr = 1e-4)`, PyTorch's defaults
/// otherwise; stepped in `train_IB` with no scheduler and no clipping).
pub const PLANKD_IB: GroupSettings = GroupSettings {
    kind: OptimKind::Adam,
    lr: 1e-4,
    weight_decay: 0.0,
    betas: [0.9, 0.999],
    eps: 1e-8,
    clip_grad_norm: 0.0,
    schedule: GroupSchedule::Constant,
};

impl GroupOptimConfig {
    /// The settings with every unset key taken from `base`.
    pub fn resolve(&self, base: GroupSettings) -> GroupSettings {
        GroupSettings {
            kind: self.kind.unwrap_or(base.kind),
            lr: self.lr.unwrap_or(base.lr),
            weight_decay: self.weight_decay.unwrap_or(base.weight_decay),
            betas: self.betas.unwrap_or(base.betas),
            eps: self.eps.unwrap_or(base.eps),
            clip_grad_norm: self.clip_grad_norm.unwrap_or(base.clip_grad_norm),
            schedule: self.schedule.unwrap_or(base.schedule),
        }
    }
}

impl OptimConfig {
    /// The resolved settings of a group: the top-level keys for the
    /// student; `[optim.ib]` over [`PLANKD_IB`]; `[optim.attention]` over
    /// the student's.
    pub fn group(&self, g: ParamGroup) -> GroupSettings {
        let student = GroupSettings {
            kind: self.kind,
            lr: self.lr,
            weight_decay: self.weight_decay,
            betas: self.betas,
            eps: self.eps,
            clip_grad_norm: self.clip_grad_norm,
            schedule: GroupSchedule::Follow,
        };
        match g {
            ParamGroup::Student => student,
            ParamGroup::Ib => self.ib.resolve(PLANKD_IB),
            ParamGroup::Attention => self.attention.resolve(student),
        }
    }

    /// Checks ranges of every group: η > 0, λ ≥ 0, 0 ≤ β < 1, ε > 0,
    /// clip ≥ 0, all finite, and k ≥ 1; the error names the field
    /// (`optim.lr`, `optim.ib.lr`, …).
    pub fn validate(&self) -> Result<()> {
        for g in ParamGroup::ALL {
            let prefix = match g {
                ParamGroup::Student => "optim".to_string(),
                _ => format!("optim.{}", g.name()),
            };
            validate_group(&prefix, &self.group(g))?;
        }
        if self.accumulate == 0 {
            return Err(Error::config("optim.accumulate", "must be >= 1"));
        }
        Ok(())
    }
}

/// Checks one group's resolved settings; errors name `{prefix}.{field}`.
pub(crate) fn validate_group(prefix: &str, g: &GroupSettings) -> Result<()> {
    let bad = |f: &str, d: String| Err(Error::config(format!("{prefix}.{f}"), d));
    if !(g.lr.is_finite() && g.lr > 0.0) {
        return bad("lr", format!("must be finite and > 0, got {}", g.lr));
    }
    if !(g.weight_decay.is_finite() && g.weight_decay >= 0.0) {
        return bad(
            "weight_decay",
            format!("must be finite and >= 0, got {}", g.weight_decay),
        );
    }
    for (i, b) in g.betas.iter().enumerate() {
        if !(b.is_finite() && (0.0..1.0).contains(b)) {
            return bad("betas", format!("beta{} must be in [0, 1), got {b}", i + 1));
        }
    }
    if !(g.eps.is_finite() && g.eps > 0.0) {
        return bad("eps", format!("must be finite and > 0, got {}", g.eps));
    }
    if !(g.clip_grad_norm.is_finite() && g.clip_grad_norm >= 0.0) {
        return bad(
            "clip_grad_norm",
            format!(
                "must be finite and >= 0 (0 = off), got {}",
                g.clip_grad_norm
            ),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::Optimizer;
    use crate::optim::tests::{param, set_grad};
    use tch::Tensor;

    #[test]
    fn groups_default_to_plankds_ib_and_the_students_attention() {
        let cfg: OptimConfig =
            toml::from_str("lr = 3e-4\nweight_decay = 0.01\nclip_grad_norm = 5.0").unwrap();
        let ib = cfg.group(ParamGroup::Ib);
        assert_eq!(ib, PLANKD_IB);
        let att = cfg.group(ParamGroup::Attention);
        assert_eq!(
            (att.lr, att.weight_decay, att.clip_grad_norm),
            (3e-4, 0.01, 5.0)
        );
        assert_eq!(att.schedule, GroupSchedule::Follow);
        let cfg: OptimConfig = toml::from_str(
            "lr = 3e-4\n[ib]\nlr = 1e-3\nschedule = \"follow\"\n[attention]\nkind = \"adamw\"",
        )
        .unwrap();
        assert_eq!(cfg.group(ParamGroup::Ib).lr, 1e-3);
        assert_eq!(cfg.group(ParamGroup::Attention).kind, OptimKind::Adamw);
        let e = toml::from_str::<OptimConfig>("[ib]\nmomentum = 0.9").unwrap_err();
        assert!(e.to_string().contains("momentum"), "{e}");
        let bad: OptimConfig = toml::from_str("[ib]\nlr = -1.0").unwrap();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("optim.ib.lr"), "{e}");
        // The resolved config round-trips through TOML.
        let back: OptimConfig = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        assert_eq!(ParamGroup::of("kd.ib.encoder.0.weight"), ParamGroup::Ib);
        assert_eq!(ParamGroup::of("kd.swd.w_q.weight"), ParamGroup::Attention);
        assert_eq!(
            ParamGroup::of("student.perception.conv1.weight"),
            ParamGroup::Student
        );
    }

    #[test]
    fn each_group_steps_and_clips_on_its_own() {
        let s = param(&[0.0, 0.0]);
        let ib = param(&[0.0]);
        let cfg = OptimConfig {
            lr: 0.1,
            clip_grad_norm: 1.0,
            ..Default::default()
        };
        let mut o = Optimizer::new(
            vec![
                ("student.w".into(), s.shallow_clone()),
                ("kd.ib.w".into(), ib.shallow_clone()),
            ],
            cfg,
        )
        .unwrap();
        set_grad(&s, &[3.0, 4.0]);
        set_grad(&ib, &[12.0]);
        // Global norm 13 before clipping; the student clipped to 1 on its
        // own norm 5; the IB (clipping off by default) untouched.
        let n = o.clip_by_group().unwrap();
        assert!((n - 13.0).abs() < 1e-5, "{n}");
        assert!((s.grad().double_value(&[0]) - 3.0 / (5.0 + 1e-6)).abs() < 1e-6);
        assert_eq!(ib.grad().double_value(&[0]), 12.0);
        // The schedule halves the student's rate; the IB's stays 1e-4.
        assert_eq!(o.group_lr(ParamGroup::Student, 0.05), 0.05);
        assert_eq!(o.group_lr(ParamGroup::Ib, 0.05), 1e-4);
        o.step(0.05).unwrap();
        // First Adam step moves each element by its rate (λ = 0 for the IB).
        assert!((ib.double_value(&[0]) + 1e-4).abs() < 1e-9);
        assert!((s.double_value(&[0]) + 0.05).abs() < 1e-6);
    }

    #[test]
    fn one_group_checkpoints_load_into_groups() {
        // The state is per parameter: a state saved before groups existed
        // (same names) loads unchanged.
        let make = |cfg: OptimConfig| {
            let a = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
            let b = Tensor::from_slice(&[2.0f32]).set_requires_grad(true);
            let o = Optimizer::new(
                vec![
                    ("student.a".into(), a.shallow_clone()),
                    ("kd.ib.b".into(), b.shallow_clone()),
                ],
                cfg,
            )
            .unwrap();
            (a, b, o)
        };
        let old_like = OptimConfig {
            ib: GroupOptimConfig {
                lr: Some(1e-4),
                weight_decay: Some(1e-7),
                schedule: Some(GroupSchedule::Follow),
                ..Default::default()
            },
            ..Default::default()
        };
        let (a, b, mut o) = make(old_like);
        set_grad(&a, &[1.0]);
        set_grad(&b, &[1.0]);
        o.step(1e-4).unwrap();
        let saved: Vec<(String, Tensor)> = o
            .state_tensors()
            .into_iter()
            .map(|(k, t)| (k, t.copy()))
            .collect();
        let (_, _, mut grouped) = make(OptimConfig::default());
        grouped.load_state_tensors(saved).unwrap();
        assert_eq!(grouped.steps(), 1);
    }
}
