//! TCP's own training objective (docs/models.md, "TCP training
//! objective"), the `L_task` of the BucketKD objective
//! (docs/method.md, "Task terms"):
//!
//! ```text
//! L_task = CE(action_logits, a)                                  (current action)
//!        + 0.05  · L1(pred_speed, speed / 12)
//!        + 0.001 · [MSE(value_traj, v) + MSE(value_ctrl, v)]         (expert only)
//!        + 0.05  · [MSE(features_traj, f) + MSE(features_ctrl, f)]   (expert only)
//!        + 1     · L1(pred_wp, w*)                     (off while distilling: L_w*)
//!        + 1     · mean_t CE(future_action_logits_t, a_t)
//!        + 0.05  · mean_t MSE(future_features_t, f_t)                (expert only)
//! ```
//!
//! The future-feature weight 0.05 is the reference's (it reuses its
//! features weight for them). Unlike the reference loop, the current-step
//! action loss is kept, not overwritten by the last future step's.
//! "Expert only" terms are averaged over the samples whose `has_expert` is 1
//! and are zero for a batch with none. All terms are batch means.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use bkd_core::{Error, Result};

/// Weights of the task terms. Defaults are the reference's; TOML keys are
/// the field names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskLossConfig {
    /// Weight of the current-action cross-entropy (default 1).
    pub action_weight: f64,
    /// Weight of `L1(pred_speed, speed / speed_scale)` (default 0.05).
    pub speed_weight: f64,
    /// Weight of each value MSE, trajectory and control branch (default 0.001).
    pub value_weight: f64,
    /// Weight of each expert-feature MSE, trajectory and control branch
    /// (default 0.05).
    pub features_weight: f64,
    /// Include the waypoint L1 (default true). Distillation turns it off,
    /// because the attention-weighted `L_w*` replaces it.
    pub waypoints: bool,
    /// Weight of the waypoint L1 when it is on (default 1).
    pub waypoint_weight: f64,
    /// Weight of the future-action cross-entropy, averaged over the future
    /// steps (default 1).
    pub future_action_weight: f64,
    /// Weight of the future-feature MSE, averaged over the future steps
    /// (default 0.05, the reference's features weight).
    pub future_features_weight: f64,
    /// Speed normalisation: the speed branch predicts `speed / speed_scale`
    /// (default 12, [`bkd_core::tcp_io::SPEED_SCALE`]).
    pub speed_scale: f64,
}

impl Default for TaskLossConfig {
    fn default() -> Self {
        Self {
            action_weight: 1.0,
            speed_weight: 0.05,
            value_weight: 0.001,
            features_weight: 0.05,
            waypoints: true,
            waypoint_weight: 1.0,
            future_action_weight: 1.0,
            future_features_weight: 0.05,
            speed_scale: bkd_core::tcp_io::SPEED_SCALE as f64,
        }
    }
}

impl TaskLossConfig {
    /// The student's task terms while distilling: the defaults without the
    /// waypoint L1 (docs/method.md, "Objective and variants": `L_w*` replaces it).
    pub fn distill() -> Self {
        Self {
            waypoints: false,
            ..Self::default()
        }
    }
}

/// What TCP predicted (B = batch, T = future steps, 4 in TCP; F = feature
/// width, 1536; A = actions, 39). Float tensors on one device.
#[derive(Debug, Clone, Copy)]
pub struct TaskOutputs<'a> {
    /// Waypoints, B×T×2, metres (ego frame).
    pub pred_wp: &'a Tensor,
    /// Speed branch, B×1 (normalised: speed / 12).
    pub pred_speed: &'a Tensor,
    /// Value of the trajectory branch, B×1.
    pub value_traj: &'a Tensor,
    /// Value of the control branch, B×1.
    pub value_ctrl: &'a Tensor,
    /// Expert-feature prediction of the trajectory branch, B×F.
    pub features_traj: &'a Tensor,
    /// Expert-feature prediction of the control branch, B×F.
    pub features_ctrl: &'a Tensor,
    /// Current action logits, B×A.
    pub action_logits: &'a Tensor,
    /// Future action logits, B×T×A.
    pub future_action_logits: &'a Tensor,
    /// Future expert-feature predictions, B×T×F.
    pub future_features: &'a Tensor,
}

/// The labels for [`TaskOutputs`], same B, T, F, A.
#[derive(Debug, Clone, Copy)]
pub struct TaskTargets<'a> {
    /// Expert waypoints, B×T×2, metres.
    pub waypoints: &'a Tensor,
    /// Ego speed, B, m/s (not normalised).
    pub speed: &'a Tensor,
    /// The expert's value, B.
    pub value: &'a Tensor,
    /// The expert's feature, B×F.
    pub features: &'a Tensor,
    /// Current action class, B, i64 in 0..A.
    pub action_index: &'a Tensor,
    /// Future action classes, B×T, i64.
    pub future_action_index: &'a Tensor,
    /// The expert's future features, B×T×F.
    pub future_features: &'a Tensor,
    /// 1.0 where the sample has the expert's assessment (value and
    /// features), 0.0 where not; B, f32.
    pub has_expert: &'a Tensor,
}

/// Every task term, already multiplied by its weight, and their sum. Scalar
/// tensors (log with `.double_value(&[])`).
#[derive(Debug)]
pub struct TaskLoss {
    /// Sum of the terms below.
    pub total: Tensor,
    /// Current-action cross-entropy.
    pub action: Tensor,
    /// Speed L1.
    pub speed: Tensor,
    /// Value MSEs (trajectory + control), masked.
    pub value: Tensor,
    /// Expert-feature MSEs (trajectory + control), masked.
    pub features: Tensor,
    /// Waypoint L1 (zero when switched off).
    pub waypoints: Tensor,
    /// Future-action cross-entropy, mean over steps.
    pub future_action: Tensor,
    /// Future-feature MSE, mean over steps, masked.
    pub future_features: Tensor,
}

fn check(term: &'static str, name: &str, t: &Tensor, want: &[i64]) -> Result<()> {
    let got = t.size();
    if got != want {
        return Err(Error::BadLossInput {
            term,
            detail: format!("{name}: expected shape {want:?}, got {got:?}"),
        });
    }
    Ok(())
}

fn check_int(term: &'static str, name: &str, t: &Tensor) -> Result<()> {
    if t.kind() != Kind::Int64 {
        return Err(Error::BadLossInput {
            term,
            detail: format!("{name}: expected i64 class indices, got {:?}", t.kind()),
        });
    }
    Ok(())
}

/// Mean of the per-sample values `x` (B) over the samples whose mask is set;
/// 0 when none is. Masked-out samples are selected away, so even a NaN in
/// them cannot reach the result or the gradient.
fn masked_mean(x: &Tensor, mask: &Tensor) -> Tensor {
    let keep = mask.gt(0.5);
    let kept = x.where_self(&keep, &x.zeros_like());
    let n = keep.to_kind(Kind::Float).sum(Kind::Float).clamp_min(1.0);
    kept.sum(Kind::Float) / n
}

/// `L_task` of one batch (see the module header for the formula).
///
/// Shapes are checked against each other (B, T, F, A taken from the
/// outputs); a mismatch is an [`Error::BadLossInput`] naming the tensor.
pub fn task_loss(
    out: &TaskOutputs<'_>,
    tgt: &TaskTargets<'_>,
    cfg: &TaskLossConfig,
) -> Result<TaskLoss> {
    let ws = out.pred_wp.size();
    if ws.len() != 3 || ws[2] != 2 {
        return Err(Error::BadLossInput {
            term: "task",
            detail: format!("pred_wp: expected B×T×2, got {ws:?}"),
        });
    }
    let (b, t) = (ws[0], ws[1]);
    let f = *out.features_traj.size().last().unwrap_or(&0);
    let a = *out.action_logits.size().last().unwrap_or(&0);
    check("task", "pred_speed", out.pred_speed, &[b, 1])?;
    check("task", "value_traj", out.value_traj, &[b, 1])?;
    check("task", "value_ctrl", out.value_ctrl, &[b, 1])?;
    check("task", "features_traj", out.features_traj, &[b, f])?;
    check("task", "features_ctrl", out.features_ctrl, &[b, f])?;
    check("task", "action_logits", out.action_logits, &[b, a])?;
    check(
        "task",
        "future_action_logits",
        out.future_action_logits,
        &[b, t, a],
    )?;
    check(
        "task",
        "future_features (output)",
        out.future_features,
        &[b, t, f],
    )?;
    check("task", "waypoints", tgt.waypoints, &[b, t, 2])?;
    check("task", "speed", tgt.speed, &[b])?;
    check("task", "value", tgt.value, &[b])?;
    check("task", "features", tgt.features, &[b, f])?;
    check("task", "action_index", tgt.action_index, &[b])?;
    check(
        "task",
        "future_action_index",
        tgt.future_action_index,
        &[b, t],
    )?;
    check(
        "task",
        "future_features (target)",
        tgt.future_features,
        &[b, t, f],
    )?;
    check("task", "has_expert", tgt.has_expert, &[b])?;
    check_int("task", "action_index", tgt.action_index)?;
    check_int("task", "future_action_index", tgt.future_action_index)?;
    if cfg.speed_scale <= 0.0 || !cfg.speed_scale.is_finite() {
        return Err(Error::BadLossInput {
            term: "task",
            detail: format!("speed_scale must be > 0, got {}", cfg.speed_scale),
        });
    }

    let action = out
        .action_logits
        .f_log_softmax(-1, Kind::Float)?
        .f_nll_loss(tgt.action_index, None::<Tensor>, tch::Reduction::Mean, -100)?
        * cfg.action_weight;

    let speed = (out.pred_speed.view([-1]) - tgt.speed / cfg.speed_scale)
        .abs()
        .mean(Kind::Float)
        * cfg.speed_weight;

    let mask = tgt.has_expert;
    let value_se = |p: &Tensor| (p.view([-1]) - tgt.value).square();
    let value = (masked_mean(&value_se(out.value_traj), mask)
        + masked_mean(&value_se(out.value_ctrl), mask))
        * cfg.value_weight;

    let feat_se = |p: &Tensor| (p - tgt.features).square().mean_dim(-1, false, Kind::Float);
    let features = (masked_mean(&feat_se(out.features_traj), mask)
        + masked_mean(&feat_se(out.features_ctrl), mask))
        * cfg.features_weight;

    let waypoints = if cfg.waypoints {
        (out.pred_wp - tgt.waypoints).abs().mean(Kind::Float) * cfg.waypoint_weight
    } else {
        Tensor::zeros([], (Kind::Float, out.pred_wp.device()))
    };

    // Mean over steps of the per-step batch means = mean over all B·T pairs.
    let future_action = out
        .future_action_logits
        .reshape([b * t, a])
        .f_log_softmax(-1, Kind::Float)?
        .f_nll_loss(
            &tgt.future_action_index.reshape([b * t]),
            None::<Tensor>,
            tch::Reduction::Mean,
            -100,
        )?
        * cfg.future_action_weight;

    // Per sample: mean over steps and feature dims; then the masked batch mean.
    let ff_se = (out.future_features - tgt.future_features)
        .square()
        .mean_dim(&[1i64, 2][..], false, Kind::Float);
    let future_features = masked_mean(&ff_se, mask) * cfg.future_features_weight;

    let total =
        &action + &speed + &value + &features + &waypoints + &future_action + &future_features;
    Ok(TaskLoss {
        total,
        action,
        speed,
        value,
        features,
        waypoints,
        future_action,
        future_features,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32], shape: &[i64]) -> Tensor {
        Tensor::from_slice(v).view(shape)
    }

    fn close(a: &Tensor, b: f64) {
        let a = a.double_value(&[]);
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }

    /// B = 2, T = 2, F = 2, A = 3; sample 1 has no expert assessment.
    struct Batch {
        pred_wp: Tensor,
        pred_speed: Tensor,
        value_traj: Tensor,
        value_ctrl: Tensor,
        features_traj: Tensor,
        features_ctrl: Tensor,
        action_logits: Tensor,
        future_action_logits: Tensor,
        future_features: Tensor,
        waypoints: Tensor,
        speed: Tensor,
        value: Tensor,
        features: Tensor,
        action_index: Tensor,
        future_action_index: Tensor,
        future_features_t: Tensor,
        has_expert: Tensor,
    }

    fn batch() -> Batch {
        let l2 = 2f32.ln();
        Batch {
            pred_wp: t(&[1., 0., 2., 0., 0., 0., 0., 0.], &[2, 2, 2]),
            pred_speed: t(&[0.5, 1.0], &[2, 1]),
            value_traj: t(&[1.0, 5.0], &[2, 1]).set_requires_grad(true),
            value_ctrl: t(&[2.0, 7.0], &[2, 1]),
            features_traj: t(&[1., 1., 9., 9.], &[2, 2]),
            features_ctrl: t(&[0., 2., 9., 9.], &[2, 2]),
            action_logits: Tensor::zeros([2, 3], tch::kind::FLOAT_CPU),
            future_action_logits: t(
                &[l2, 0., 0., l2, 0., 0., l2, 0., 0., l2, 0., 0.],
                &[2, 2, 3],
            ),
            future_features: t(&[1., 1., 3., 3., 8., 8., 8., 8.], &[2, 2, 2]),
            waypoints: Tensor::zeros([2, 2, 2], tch::kind::FLOAT_CPU),
            speed: t(&[6.0, 6.0], &[2]),
            value: t(&[0.0, 3.0], &[2]),
            features: Tensor::zeros([2, 2], tch::kind::FLOAT_CPU),
            action_index: Tensor::from_slice(&[0i64, 2]),
            future_action_index: Tensor::zeros([2, 2], (Kind::Int64, tch::Device::Cpu)),
            future_features_t: Tensor::zeros([2, 2, 2], tch::kind::FLOAT_CPU),
            has_expert: t(&[1.0, 0.0], &[2]),
        }
    }

    fn run(x: &Batch, cfg: &TaskLossConfig) -> Result<TaskLoss> {
        let out = TaskOutputs {
            pred_wp: &x.pred_wp,
            pred_speed: &x.pred_speed,
            value_traj: &x.value_traj,
            value_ctrl: &x.value_ctrl,
            features_traj: &x.features_traj,
            features_ctrl: &x.features_ctrl,
            action_logits: &x.action_logits,
            future_action_logits: &x.future_action_logits,
            future_features: &x.future_features,
        };
        let tgt = TaskTargets {
            waypoints: &x.waypoints,
            speed: &x.speed,
            value: &x.value,
            features: &x.features,
            action_index: &x.action_index,
            future_action_index: &x.future_action_index,
            future_features: &x.future_features_t,
            has_expert: &x.has_expert,
        };
        task_loss(&out, &tgt, cfg)
    }

    #[test]
    fn every_term_by_hand_with_a_masked_sample() {
        let x = batch();
        let l = run(&x, &TaskLossConfig::default()).unwrap();
        let ln3 = 3f64.ln();
        let ln2 = 2f64.ln();
        close(&l.action, ln3); // uniform over 3 classes
        close(&l.speed, 0.05 * (0.0 + 0.5) / 2.0); // |0.5−0.5|, |1−0.5|
        close(&l.value, 0.001 * (1.0 + 4.0)); // sample 0 only: 1², 2²
        close(&l.features, 0.05 * (1.0 + 2.0)); // mean(1,1)=1, mean(0,4)=2
        close(&l.waypoints, 3.0 / 8.0);
        // Future logits (ln 2, 0, 0), label 0 → p = 1/2: the current action
        // term (ln 3) is kept, not overwritten by the future one.
        close(&l.future_action, ln2);
        close(&l.future_features, 0.05 * (1.0 + 1.0 + 9.0 + 9.0) / 4.0);
        let sum = ln3 + 0.0125 + 0.005 + 0.15 + 0.375 + ln2 + 0.25;
        close(&l.total, sum);
        // The masked sample gets no gradient from the value term.
        l.total.backward();
        let g = x.value_traj.grad();
        assert!((g.double_value(&[0, 0]) - 0.001 * 2.0).abs() < 1e-7);
        assert_eq!(g.double_value(&[1, 0]), 0.0);
    }

    #[test]
    fn waypoints_off_and_no_expert_in_batch() {
        let mut x = batch();
        x.has_expert = Tensor::zeros([2], tch::kind::FLOAT_CPU);
        let l = run(&x, &TaskLossConfig::distill()).unwrap();
        close(&l.waypoints, 0.0);
        close(&l.value, 0.0);
        close(&l.features, 0.0);
        close(&l.future_features, 0.0);
        close(&l.total, 3f64.ln() + 0.0125 + 2f64.ln());
    }

    #[test]
    fn shape_and_dtype_errors_name_the_tensor() {
        let mut x = batch();
        x.features = Tensor::zeros([2, 3], tch::kind::FLOAT_CPU);
        let e = run(&x, &TaskLossConfig::default()).unwrap_err().to_string();
        assert!(e.contains("features"), "{e}");
        let mut x = batch();
        x.action_index = t(&[0.0, 1.0], &[2]);
        let e = run(&x, &TaskLossConfig::default()).unwrap_err().to_string();
        assert!(e.contains("action_index"), "{e}");
    }

    #[test]
    fn config_defaults_and_unknown_keys() {
        // bkd-core has no TOML dependency; serde's map deserializer checks
        // the defaults and `deny_unknown_fields` all the same.
        use serde::de::IntoDeserializer;
        use serde::de::value::{Error as DeError, MapDeserializer};
        let de = |key: &'static str| {
            MapDeserializer::<_, DeError>::new(std::iter::once((key, false.into_deserializer())))
        };
        let c = TaskLossConfig::deserialize(de("waypoints")).unwrap();
        assert!(!c.waypoints);
        assert_eq!(c.speed_weight, 0.05);
        assert_eq!(TaskLossConfig::distill(), c);
        assert!(TaskLossConfig::deserialize(de("waypoint")).is_err());
    }
}
