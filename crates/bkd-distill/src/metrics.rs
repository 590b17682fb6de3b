//! Open-loop validation metrics (`docs/training.md`, "Validation metrics"),
//! accumulated over batches, optionally over a subset of samples (a mask,
//! e.g. safety-relevant frames).
//!
//! Per sample `i` (T horizons, 0.5 s apart; `p` predicted, `w` expert
//! waypoints; `a = argmax` of the current action logits, `(θ̂, σ̂, β̂)` the
//! throttle, steer and brake of table entry `a`, `(θ, σ, β)` the recorded
//! controls, `k` the expert action index):
//!
//! ```text
//! wp_l1_i   = mean over t, xy of |p_it − w_it|
//! l2_it     = ‖p_it − w_it‖₂                      (t = 1..T: 0.5, 1, 1.5, 2 s)
//! val_loss  = mean_i wp_l1_i + mean_i |θ̂−θ| + 5·mean_i |σ̂−σ| + mean_i |β̂−β|
//! ADE       = mean_i mean_t l2_it,   FDE = mean_i l2_iT
//! accuracy  = mean_i [a_i = k_i]
//! ```
//!
//! `val_loss` is the reference's (Bench2DriveZoo `TCP/train.py`,
//! `validation_step`: the waypoint L1 plus the L1 of the controls of the
//! argmax action of the control branch, steer weighted 5; Lightning
//! averages the per-batch values weighted by batch size, i.e. a mean over
//! samples, which is what is accumulated here).

use bkd_data::loader::Batch;
use bkd_tcp::actions::{ACTION_TABLE, NUM_ACTIONS};
use bkd_tcp::model::TcpOutput;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::json_f64;
use crate::{Error, Result};

/// Horizon of waypoint `t` (0-based), seconds: 0.5·(t + 1).
pub fn horizon_s(t: usize) -> f64 {
    0.5 * (t + 1) as f64
}

/// The metrics over the samples seen (NaN when none was).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenLoopMetrics {
    /// Samples counted (after the mask).
    pub samples: usize,
    /// The reference's validation loss (lower is better; picks `best`).
    #[serde(with = "json_f64")]
    pub val_loss: f64,
    /// Waypoint L1, mean over samples, horizons and x/y, metres.
    #[serde(with = "json_f64")]
    pub wp_l1: f64,
    /// Waypoint L2 at each horizon (0.5, 1, 1.5, 2 s), metres.
    #[serde(with = "json_f64::vec")]
    pub l2: Vec<f64>,
    /// Mean L2 over horizons, metres.
    #[serde(with = "json_f64")]
    pub ade: f64,
    /// L2 at the last horizon, metres.
    #[serde(with = "json_f64")]
    pub fde: f64,
    /// Share of samples whose argmax action is the expert's action index.
    #[serde(with = "json_f64")]
    pub action_accuracy: f64,
    /// |throttle of the argmax action − recorded throttle|, mean.
    #[serde(with = "json_f64")]
    pub throttle_l1: f64,
    /// |steer of the argmax action − recorded steer|, mean.
    #[serde(with = "json_f64")]
    pub steer_l1: f64,
    /// |brake of the argmax action − recorded brake|, mean.
    #[serde(with = "json_f64")]
    pub brake_l1: f64,
}

impl OpenLoopMetrics {
    /// Metrics of zero samples over `horizons` horizons (all NaN).
    pub fn empty(horizons: usize) -> Self {
        OpenLoopMetrics {
            samples: 0,
            val_loss: f64::NAN,
            wp_l1: f64::NAN,
            l2: vec![f64::NAN; horizons],
            ade: f64::NAN,
            fde: f64::NAN,
            action_accuracy: f64::NAN,
            throttle_l1: f64::NAN,
            steer_l1: f64::NAN,
            brake_l1: f64::NAN,
        }
    }
}

/// Sums over samples; see the module docs.
#[derive(Debug, Clone, Default)]
pub struct OpenLoop {
    samples: usize,
    horizons: Option<usize>,
    wp_l1: f64,
    l2: Vec<f64>,
    correct: f64,
    ctrl: [f64; 3],
}

fn action_controls(device: Device) -> Tensor {
    let v: Vec<f32> = ACTION_TABLE
        .iter()
        .flat_map(|a| {
            [
                a.throttle.clamp(0.0, 1.0),
                a.steer.clamp(-1.0, 1.0),
                a.brake.clamp(0.0, 1.0),
            ]
        })
        .collect();
    Tensor::from_slice(&v)
        .reshape([NUM_ACTIONS as i64, 3])
        .to_device(device)
}

impl OpenLoop {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a batch from a TCP output and the batch it was run on. `mask`
    /// (B, bool or 0/1) keeps only the samples where it is non-zero.
    pub fn update(&mut self, pred: &TcpOutput, batch: &Batch, mask: Option<&Tensor>) -> Result<()> {
        self.update_tensors(
            &pred.pred_wp,
            &pred.action_index,
            &batch.waypoints,
            &batch.controls,
            &batch.action_index,
            mask,
        )
    }

    /// Adds a batch from plain tensors: `pred_wp` and `waypoints` B×T×2
    /// (metres), `action_logits` B×39, `controls` B×3 (throttle, steer,
    /// brake), `action_index` B (i64), `mask` B (optional).
    pub fn update_tensors(
        &mut self,
        pred_wp: &Tensor,
        action_logits: &Tensor,
        waypoints: &Tensor,
        controls: &Tensor,
        action_index: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<()> {
        let s = pred_wp.size();
        let bad = |what: &str, t: &Tensor, want: String| {
            Err(Error::Metrics(format!(
                "{what}: expected {want}, got {:?}",
                t.size()
            )))
        };
        if s.len() != 3 || s[2] != 2 || s[1] == 0 {
            return bad("pred_wp", pred_wp, "B×T×2".into());
        }
        let (b, t) = (s[0], s[1]);
        if waypoints.size() != s {
            return bad("waypoints", waypoints, format!("{s:?}"));
        }
        if action_logits.size() != [b, NUM_ACTIONS as i64] {
            return bad(
                "action_logits",
                action_logits,
                format!("[{b}, {NUM_ACTIONS}]"),
            );
        }
        if controls.size() != [b, 3] {
            return bad("controls", controls, format!("[{b}, 3]"));
        }
        if action_index.size() != [b] {
            return bad("action_index", action_index, format!("[{b}]"));
        }
        if let Some(m) = mask
            && m.size() != [b]
        {
            return bad("mask", m, format!("[{b}]"));
        }
        match self.horizons {
            Some(h) if h != t as usize => {
                return Err(Error::Metrics(format!(
                    "pred_wp has {t} horizons, earlier batches {h}"
                )));
            }
            _ => self.horizons = Some(t as usize),
        }
        if b == 0 {
            return Ok(());
        }
        let rows = tch::no_grad(|| -> Result<Vec<f64>> {
            let device = pred_wp.device();
            let p = pred_wp.f_to_kind(Kind::Float)?;
            let w = waypoints.f_to_device(device)?.f_to_kind(Kind::Float)?;
            let d = p.f_sub(&w)?;
            let wp_l1 = d.f_abs()?.f_mean_dim(&[1i64, 2][..], false, Kind::Float)?; // B
            let l2 = d
                .f_square()?
                .f_sum_dim_intlist(&[2i64][..], false, Kind::Float)?
                .f_sqrt()?; // B×T
            let a = action_logits.f_argmax(1, false)?; // B
            let k = action_index.f_to_device(device)?.f_to_kind(Kind::Int64)?;
            let correct = a.f_eq_tensor(&k)?.f_to_kind(Kind::Float)?;
            let ctrl = action_controls(device).f_index_select(0, &a)?; // B×3
            let c = controls.f_to_device(device)?.f_to_kind(Kind::Float)?;
            let ctrl_l1 = ctrl.f_sub(&c)?.f_abs()?;
            let all = Tensor::f_cat(
                &[wp_l1.f_unsqueeze(1)?, l2, correct.f_unsqueeze(1)?, ctrl_l1],
                1,
            )?
            .f_to_kind(Kind::Double)?
            .f_to_device(Device::Cpu)?
            .f_contiguous()?
            .f_view([-1])?;
            Ok(Vec::<f64>::try_from(&all)?)
        })?;
        let keep: Vec<bool> = match mask {
            None => vec![true; b as usize],
            Some(m) => Vec::<f64>::try_from(&m.f_to_kind(Kind::Double)?.f_to_device(Device::Cpu)?)?
                .into_iter()
                .map(|x| x != 0.0)
                .collect(),
        };
        let t = t as usize;
        let width = t + 5;
        if self.l2.len() != t {
            self.l2 = vec![0.0; t];
        }
        for (i, row) in rows.chunks_exact(width).enumerate() {
            if !keep[i] {
                continue;
            }
            self.samples += 1;
            self.wp_l1 += row[0];
            for (acc, v) in self.l2.iter_mut().zip(&row[1..=t]) {
                *acc += v;
            }
            self.correct += row[t + 1];
            for (acc, v) in self.ctrl.iter_mut().zip(&row[t + 2..]) {
                *acc += v;
            }
        }
        Ok(())
    }

    /// Samples counted so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// The means (NaN everywhere when no sample was counted).
    pub fn finish(&self) -> OpenLoopMetrics {
        let horizons = self.horizons.unwrap_or(4);
        if self.samples == 0 {
            return OpenLoopMetrics::empty(horizons);
        }
        let n = self.samples as f64;
        let l2: Vec<f64> = self.l2.iter().map(|x| x / n).collect();
        let [thr, steer, brake] = self.ctrl.map(|x| x / n);
        let wp_l1 = self.wp_l1 / n;
        OpenLoopMetrics {
            samples: self.samples,
            val_loss: wp_l1 + thr + 5.0 * steer + brake,
            wp_l1,
            ade: l2.iter().sum::<f64>() / l2.len() as f64,
            fde: *l2.last().expect("T ≥ 1 checked in update"),
            l2,
            action_accuracy: self.correct / n,
            throttle_l1: thr,
            steer_l1: steer,
            brake_l1: brake,
        }
    }
}

/// Radius of the safety-relevant frame rule, metres: a walker or vehicle
/// centre within this distance of the predicted path.
pub const SAFETY_RADIUS_M: f64 = 10.0;

/// Which rule made each frame of a batch safety-relevant (B bool tensors
/// on the prediction's device); [`SafetyFrames::mask`] is their union.
#[derive(Debug)]
pub struct SafetyFrames {
    /// A walker or vehicle centre within the radius of the predicted path.
    pub near_agent: Tensor,
    /// A red light affects the ego.
    pub red_light: Tensor,
}

impl SafetyFrames {
    /// `near_agent ∨ red_light`, B bool.
    pub fn mask(&self) -> Result<Tensor> {
        Ok(self.near_agent.f_logical_or(&self.red_light)?)
    }
}

/// Safety-relevant frames (`docs/evaluation.md`, "Safety-relevant
/// frames"), from plain tensors, all in the ego frame of the current
/// frame (x forward, y right, metres):
///
/// - `pred_wp` B×T×2: the predicted waypoints; the predicted path is the
///   polyline `(0, 0) → p₁ → … → p_T` from the ego origin;
/// - `agents` B×O×2: walker and vehicle centres, `agent_valid` B×O
///   (non-zero = a real agent, zero = padding);
/// - `red_light` B (non-zero = a red light affects the ego).
///
/// A frame is near an agent when `min_k dist(a, [p_{k−1}, p_k]) ≤ radius`
/// for a valid agent `a` (point-to-segment distance; a zero-length segment
/// is its point). `O` may be 0.
pub fn safety_frames(
    pred_wp: &Tensor,
    agents: &Tensor,
    agent_valid: &Tensor,
    red_light: &Tensor,
    radius: f64,
) -> Result<SafetyFrames> {
    let s = pred_wp.size();
    if s.len() != 3 || s[2] != 2 || s[1] == 0 {
        return Err(Error::Metrics(format!(
            "pred_wp: expected B×T×2, got {s:?}"
        )));
    }
    let b = s[0];
    let a = agents.size();
    if a.len() != 3 || a[0] != b || a[2] != 2 {
        return Err(Error::Metrics(format!(
            "agents: expected [{b}, O, 2], got {a:?}"
        )));
    }
    if agent_valid.size() != [b, a[1]] {
        return Err(Error::Metrics(format!(
            "agent_valid: expected [{b}, {}], got {:?}",
            a[1],
            agent_valid.size()
        )));
    }
    if red_light.size() != [b] {
        return Err(Error::Metrics(format!(
            "red_light: expected [{b}], got {:?}",
            red_light.size()
        )));
    }
    if !radius.is_finite() || radius < 0.0 {
        return Err(Error::Metrics(format!(
            "radius {radius}: must be finite and ≥ 0"
        )));
    }
    let device = pred_wp.device();
    tch::no_grad(|| -> Result<SafetyFrames> {
        let red = red_light.f_to_device(device)?.f_ne(0)?;
        if a[1] == 0 || b == 0 {
            return Ok(SafetyFrames {
                near_agent: Tensor::f_zeros([b], (Kind::Bool, device))?,
                red_light: red,
            });
        }
        let p = pred_wp.f_to_kind(Kind::Double)?;
        let origin = Tensor::f_zeros([b, 1, 2], (Kind::Double, device))?;
        let path = Tensor::f_cat(&[origin, p], 1)?; // B×(T+1)×2
        let t = s[1];
        let start = path.f_narrow(1, 0, t)?.f_unsqueeze(1)?; // B×1×T×2
        let seg = path.f_narrow(1, 1, t)?.f_unsqueeze(1)?.f_sub(&start)?; // B×1×T×2
        let q = agents
            .f_to_device(device)?
            .f_to_kind(Kind::Double)?
            .f_unsqueeze(2)?; // B×O×1×2
        let rel = q.f_sub(&start)?; // B×O×T×2
        let num = rel
            .f_mul(&seg)?
            .f_sum_dim_intlist(&[3i64][..], false, Kind::Double)?;
        let den = seg
            .f_square()?
            .f_sum_dim_intlist(&[3i64][..], false, Kind::Double)?; // B×1×T
        let frac = num
            .f_div(&den.f_clamp_min(1e-12)?)?
            .f_clamp(0.0, 1.0)?
            .f_mul(&den.f_gt(0.0)?.f_to_kind(Kind::Double)?)?; // B×O×T
        let closest = seg.f_mul(&frac.f_unsqueeze(3)?)?; // relative to start
        let dist = rel
            .f_sub(&closest)?
            .f_square()?
            .f_sum_dim_intlist(&[3i64][..], false, Kind::Double)?
            .f_sqrt()?; // B×O×T
        let (dmin, _) = dist.f_min_dim(2, false)?; // B×O
        let valid = agent_valid.f_to_device(device)?.f_ne(0)?;
        let near = dmin
            .f_le(radius)?
            .f_logical_and(&valid)?
            .f_any_dim(1, false)?;
        Ok(SafetyFrames {
            near_agent: near,
            red_light: red,
        })
    })
}

/// [`safety_frames`] for a batch: the agents are every walker and vehicle
/// centre of each sample's scene facts (`Batch::facts`: all annotated
/// agents, not only the reader's nearest obstacles within its radius, so
/// the end of a long predicted path is covered too), the light is
/// `facts.traffic_light == Some(Red)` (the light affecting the ego; see
/// `docs/data.md`, step 7). `pred_wp` B×T×2 is the model's prediction.
pub fn safety_frames_for_batch(
    pred_wp: &Tensor,
    facts: &[bkd_buckets::facts::SceneFacts],
    radius: f64,
) -> Result<SafetyFrames> {
    let b = facts.len();
    if pred_wp.size().first() != Some(&(b as i64)) {
        return Err(Error::Metrics(format!(
            "pred_wp {:?} for {b} samples' facts",
            pred_wp.size()
        )));
    }
    let o = facts
        .iter()
        .map(|f| f.vehicles.len() + f.walkers.len())
        .max()
        .unwrap_or(0);
    let mut pos = vec![0f32; b * o * 2];
    let mut valid = vec![0f32; b * o];
    let mut red = vec![0f32; b];
    for (i, f) in facts.iter().enumerate() {
        for (j, c) in f.vehicles.iter().chain(&f.walkers).enumerate() {
            pos[(i * o + j) * 2] = c[0];
            pos[(i * o + j) * 2 + 1] = c[1];
            valid[i * o + j] = 1.0;
        }
        red[i] = (f.traffic_light == Some(bkd_buckets::facts::LightState::Red)) as u8 as f32;
    }
    let (b, o) = (b as i64, o as i64);
    safety_frames(
        pred_wp,
        &Tensor::from_slice(&pos).view([b, o, 2]),
        &Tensor::from_slice(&valid).view([b, o]),
        &Tensor::from_slice(&red),
        radius,
    )
}

/// Ego speed below which a frame counts as stopped, m/s.
pub const STOPPED_SPEED_MPS: f64 = 0.1;

/// The speed the controller is asked for by each trajectory (B×T×2 →
/// B, m/s): the mean length of the steps between consecutive waypoints,
/// 0.5 s apart, × 2, as `bkd_tcp::controller` computes its desired speed.
pub fn desired_speed(wp: &Tensor) -> Result<Tensor> {
    let s = wp.size();
    if s.len() != 3 || s[2] != 2 || s[1] < 2 {
        return Err(Error::Metrics(format!(
            "waypoints: expected B×T×2 with T ≥ 2, got {s:?}"
        )));
    }
    let t = s[1];
    tch::no_grad(|| -> Result<Tensor> {
        let w = wp.f_to_kind(Kind::Double)?;
        let step = w.f_narrow(1, 1, t - 1)?.f_sub(&w.f_narrow(1, 0, t - 1)?)?;
        Ok(step
            .f_square()?
            .f_sum_dim_intlist(&[2i64][..], false, Kind::Double)?
            .f_sqrt()?
            .f_mean_dim(&[1i64][..], false, Kind::Double)?
            .f_mul_scalar(2.0)?)
    })
}

/// The stopped frames of a batch, split by what the expert does next.
#[derive(Debug)]
pub struct StopFrames {
    /// Stopped (`speed < STOPPED_SPEED_MPS`) and the expert's trajectory
    /// asks the controller to move (desired speed ≥ the brake speed): the
    /// expert moves off. B bool.
    pub start: Tensor,
    /// Stopped and the expert's trajectory asks to stay (desired speed
    /// below the brake speed). B bool.
    pub hold: Tensor,
    /// The model's trajectory asks to move. B bool.
    pub pred_moves: Tensor,
}

/// Start-from-stop frames (`docs/evaluation.md`, "Start from stop"): from
/// the predicted and the expert waypoints (B×T×2, metres, ego frame) and
/// the ego speed (B, m/s). `brake_speed` is the controller's: below it a
/// desired speed brakes (`bkd_tcp::controller::ControllerConfig`, 0.4 m/s).
/// A planner that has learned "stopped stays stopped" (the inertia of
/// speed-conditioned imitation) moves on few start frames.
pub fn stop_frames(
    pred_wp: &Tensor,
    waypoints: &Tensor,
    speed: &Tensor,
    brake_speed: f64,
) -> Result<StopFrames> {
    let b = pred_wp.size().first().copied().unwrap_or(0);
    if waypoints.size() != pred_wp.size() {
        return Err(Error::Metrics(format!(
            "waypoints {:?}: expected the prediction's {:?}",
            waypoints.size(),
            pred_wp.size()
        )));
    }
    if speed.size() != [b] {
        return Err(Error::Metrics(format!(
            "speed: expected [{b}], got {:?}",
            speed.size()
        )));
    }
    let device = pred_wp.device();
    let expert = desired_speed(&waypoints.f_to_device(device)?)?;
    let pred = desired_speed(pred_wp)?;
    let stopped = speed.f_to_device(device)?.f_lt(STOPPED_SPEED_MPS)?;
    let expert_moves = expert.f_ge(brake_speed)?;
    Ok(StopFrames {
        start: stopped.f_logical_and(&expert_moves)?,
        hold: stopped.f_logical_and(&expert_moves.f_logical_not()?)?,
        pred_moves: pred.f_ge(brake_speed)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logits_for(idx: &[i64]) -> Tensor {
        let mut v = vec![0f32; idx.len() * NUM_ACTIONS];
        for (i, &k) in idx.iter().enumerate() {
            v[i * NUM_ACTIONS + k as usize] = 5.0;
        }
        Tensor::from_slice(&v).reshape([idx.len() as i64, NUM_ACTIONS as i64])
    }

    #[test]
    fn hand_worked_batch() {
        // Two samples, T = 2. Sample 0 off by (3, 4) at both horizons (L2 5,
        // L1 mean 3.5); sample 1 exact.
        let w = Tensor::from_slice(&[1f32, 0., 2., 0., 1., 1., 2., 2.]).reshape([2, 2, 2]);
        let p = &w + Tensor::from_slice(&[3f32, 4., 3., 4., 0., 0., 0., 0.]).reshape([2, 2, 2]);
        // Sample 0 predicts action 0 (brake 1), expert controls (0.5, 0.2, 0)
        // and index 5; sample 1 predicts 25 (full throttle), controls
        // (1, 0, 0), index 25.
        let logits = logits_for(&[0, 25]);
        let controls = Tensor::from_slice(&[0.5f32, 0.2, 0.0, 1.0, 0.0, 0.0]).reshape([2, 3]);
        let k = Tensor::from_slice(&[5i64, 25]);
        let mut m = OpenLoop::new();
        m.update_tensors(&p, &logits, &w, &controls, &k, None)
            .unwrap();
        let r = m.finish();
        let c = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert_eq!(r.samples, 2);
        assert!(c(r.wp_l1, 3.5 / 2.0));
        assert!(c(r.l2[0], 2.5) && c(r.l2[1], 2.5) && c(r.ade, 2.5) && c(r.fde, 2.5));
        assert!(c(r.action_accuracy, 0.5));
        // throttle |0 − 0.5| / 2, steer |0 − 0.2| / 2, brake |1 − 0| / 2.
        assert!(c(r.throttle_l1, 0.25) && c(r.steer_l1, 0.1) && c(r.brake_l1, 0.5));
        assert!(c(r.val_loss, 1.75 + 0.25 + 5.0 * 0.1 + 0.5));
        // A mask keeping sample 1 only: everything exact.
        let mut m = OpenLoop::new();
        let mask = Tensor::from_slice(&[false, true]);
        m.update_tensors(&p, &logits, &w, &controls, &k, Some(&mask))
            .unwrap();
        let r = m.finish();
        assert_eq!(r.samples, 1);
        assert!(c(r.val_loss, 0.0) && c(r.action_accuracy, 1.0));
    }

    #[test]
    fn batches_accumulate_as_one() {
        tch::manual_seed(1);
        let p = Tensor::randn([6, 4, 2], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([6, 4, 2], (Kind::Float, Device::Cpu));
        let logits = Tensor::randn([6, 39], (Kind::Float, Device::Cpu));
        let controls = Tensor::rand([6, 3], (Kind::Float, Device::Cpu));
        let k = Tensor::from_slice(&[0i64, 1, 2, 3, 4, 5]);
        let mut one = OpenLoop::new();
        one.update_tensors(&p, &logits, &w, &controls, &k, None)
            .unwrap();
        let mut two = OpenLoop::new();
        for (a, b) in [(0, 2), (2, 6)] {
            two.update_tensors(
                &p.narrow(0, a, b - a),
                &logits.narrow(0, a, b - a),
                &w.narrow(0, a, b - a),
                &controls.narrow(0, a, b - a),
                &k.narrow(0, a, b - a),
                None,
            )
            .unwrap();
        }
        let (x, y) = (one.finish(), two.finish());
        assert_eq!(x.samples, 6);
        assert!((x.val_loss - y.val_loss).abs() < 1e-9 && (x.ade - y.ade).abs() < 1e-9);
        let json = serde_json::to_string(&x).unwrap();
        assert_eq!(serde_json::from_str::<OpenLoopMetrics>(&json).unwrap(), x);
    }

    #[test]
    fn rejects_bad_shapes_and_empty_is_nan() {
        let mut m = OpenLoop::new();
        let z = |s: &[i64]| Tensor::zeros(s, (Kind::Float, Device::Cpu));
        let e = m
            .update_tensors(
                &z(&[2, 4, 2]),
                &z(&[2, 38]),
                &z(&[2, 4, 2]),
                &z(&[2, 3]),
                &Tensor::zeros([2], (Kind::Int64, Device::Cpu)),
                None,
            )
            .unwrap_err();
        assert!(e.to_string().contains("action_logits"), "{e}");
        let r = m.finish();
        assert_eq!(r.samples, 0);
        assert!(r.val_loss.is_nan());
    }
    fn bools(t: &Tensor) -> Vec<bool> {
        Vec::<i64>::try_from(&t.to_kind(Kind::Int64))
            .unwrap()
            .into_iter()
            .map(|x| x != 0)
            .collect()
    }

    #[test]
    fn safety_frame_rules_one_in_one_out() {
        // Both frames predict a straight path to (20, 0) in 4 steps.
        let wp = Tensor::from_slice(&[5f32, 0., 10., 0., 15., 0., 20., 0.])
            .view([1, 4, 2])
            .repeat([2, 1, 1]);
        let none = Tensor::zeros([2], (Kind::Float, Device::Cpu));
        // Agent rule: frame 0 has an agent 9.5 m to the side of the path's
        // middle (in); frame 1 one 10.5 m from the path (out), plus a
        // padded entry at the origin that must not count.
        let agents = Tensor::from_slice(&[12f32, 9.5, 0., 0., 12., -10.5, 0., 0.]).view([2, 2, 2]);
        let valid = Tensor::from_slice(&[1f32, 0., 1., 0.]).view([2, 2]);
        let s = safety_frames(&wp, &agents, &valid, &none, SAFETY_RADIUS_M).unwrap();
        assert_eq!(bools(&s.near_agent), [true, false]);
        assert_eq!(bools(&s.mask().unwrap()), [true, false]);
        // Beyond the path's end: 9 m past (20, 0) is in, 11 m is out; and
        // behind the ego origin (the first segment starts at 0, 0).
        let agents = Tensor::from_slice(&[29f32, 0., 31., 0.]).view([2, 1, 2]);
        let valid = Tensor::ones([2, 1], (Kind::Float, Device::Cpu));
        let s = safety_frames(&wp, &agents, &valid, &none, SAFETY_RADIUS_M).unwrap();
        assert_eq!(bools(&s.near_agent), [true, false]);
        let agents = Tensor::from_slice(&[-9f32, 0., -11., 0.]).view([2, 1, 2]);
        let s = safety_frames(&wp, &agents, &valid, &none, SAFETY_RADIUS_M).unwrap();
        assert_eq!(bools(&s.near_agent), [true, false]);
        // A curved path: the agent is far from the chord but near the path.
        let curve = Tensor::from_slice(&[0f32, 10., 10., 20., 20., 10., 20., 0.]).view([1, 4, 2]);
        let agents = Tensor::from_slice(&[10f32, 28.]).view([1, 1, 2]);
        let s = safety_frames(
            &curve,
            &agents,
            &Tensor::ones([1, 1], (Kind::Float, Device::Cpu)),
            &Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            SAFETY_RADIUS_M,
        )
        .unwrap();
        assert_eq!(bools(&s.near_agent), [true]);
        // Red-light rule, no agents (O = 0): frame 1 in, frame 0 out.
        let red = Tensor::from_slice(&[0f32, 1.]);
        let s = safety_frames(
            &wp,
            &Tensor::zeros([2, 0, 2], (Kind::Float, Device::Cpu)),
            &Tensor::zeros([2, 0], (Kind::Float, Device::Cpu)),
            &red,
            SAFETY_RADIUS_M,
        )
        .unwrap();
        assert_eq!(bools(&s.near_agent), [false, false]);
        assert_eq!(bools(&s.mask().unwrap()), [false, true]);
        // Bad shapes are named.
        let e = safety_frames(&wp, &agents, &valid, &red, 10.0).unwrap_err();
        assert!(e.to_string().contains("agents"), "{e}");
    }

    #[test]
    fn safety_frames_from_scene_facts() {
        use bkd_buckets::facts::{LightState, SceneFacts};
        let wp = Tensor::from_slice(&[2f32, 0., 4., 0., 6., 0., 8., 0.])
            .view([1, 4, 2])
            .repeat([4, 1, 1]);
        let f = |vehicles: Vec<[f32; 2]>, walkers: Vec<[f32; 2]>, light| SceneFacts {
            vehicles,
            walkers,
            traffic_light: light,
            ..SceneFacts::default()
        };
        let facts = [
            f(vec![[30.0, 0.0]], vec![[5.0, 3.0]], None), // walker near: in
            f(vec![[5.0, 12.0]], vec![], Some(LightState::Green)), // out
            f(vec![], vec![], Some(LightState::Red)),     // red: in
            f(vec![[8.0, -9.0]], vec![], Some(LightState::Yellow)), // vehicle near: in
        ];
        let s = safety_frames_for_batch(&wp, &facts, SAFETY_RADIUS_M).unwrap();
        assert_eq!(bools(&s.near_agent), [true, false, false, true]);
        assert_eq!(bools(&s.red_light), [false, false, true, false]);
        assert_eq!(bools(&s.mask().unwrap()), [true, false, true, true]);
        assert!(safety_frames_for_batch(&wp, &facts[..2], 10.0).is_err());
    }

    #[test]
    fn start_from_stop_frames_follow_the_controller_rule() {
        // T = 3 waypoints per sample; desired speed = mean step length × 2.
        // 0: stopped, expert steps 1 m (2 m/s) → start; model steps 0.1 m
        //    (0.2 m/s < 0.4) → does not move.
        // 1: stopped, expert steps 0.1 m → hold; model steps 0.5 m → moves.
        // 2: moving (5 m/s): neither start nor hold.
        // 3: stopped, expert and model both step 0.3 m (0.6 m/s) → start, moves.
        let traj = |d: f32| vec![d, 0., 2. * d, 0., 3. * d, 0.];
        let cat = |ds: &[f32]| {
            let v: Vec<f32> = ds.iter().flat_map(|&d| traj(d)).collect();
            Tensor::from_slice(&v).reshape([ds.len() as i64, 3, 2])
        };
        let expert = cat(&[1.0, 0.1, 1.0, 0.3]);
        let pred = cat(&[0.1, 0.5, 1.0, 0.3]);
        let speed = Tensor::from_slice(&[0.0f32, 0.05, 5.0, 0.0]);
        let ds = desired_speed(&expert).unwrap();
        assert!((ds.double_value(&[0]) - 2.0).abs() < 1e-9);
        assert!((ds.double_value(&[3]) - 0.6).abs() < 1e-6);
        // the same number as the controller's own desired speed, on a bent,
        // uneven trajectory
        let bent = [[0.3f32, 0.1], [1.1, -0.2], [1.4, 0.6], [2.9, 1.0]];
        let flat: Vec<f32> = bent.iter().flatten().copied().collect();
        let ours = desired_speed(&Tensor::from_slice(&flat).reshape([1, 4, 2]))
            .unwrap()
            .double_value(&[0]);
        let mut ctl = bkd_tcp::controller::TrajectoryController::new(Default::default());
        let (_, trace) = ctl.step(&bent, 0.0, [10.0, 0.0]);
        assert!(
            (ours - trace.desired_speed).abs() < 1e-6,
            "{ours} vs {}",
            trace.desired_speed
        );
        let f = stop_frames(&pred, &expert, &speed, 0.4).unwrap();
        let v = |t: &Tensor| Vec::<bool>::try_from(t).unwrap();
        assert_eq!(v(&f.start), [true, false, false, true]);
        assert_eq!(v(&f.hold), [false, true, false, false]);
        assert_eq!(v(&f.pred_moves), [false, true, true, true]);
        // bad shapes name the tensor
        let e = stop_frames(
            &pred,
            &expert,
            &Tensor::zeros([3], (Kind::Float, Device::Cpu)),
            0.4,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("speed"), "{e}");
        let e = desired_speed(&Tensor::zeros([2, 1, 2], (Kind::Float, Device::Cpu)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("T ≥ 2"), "{e}");
    }
}
