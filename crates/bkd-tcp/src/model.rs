//! The TCP model (Wu et al., NeurIPS 2022) in its Bench2Drive variant:
//! perception ResNet, trajectory branch (GRU waypoint decoder), control
//! branch (attention-guided GRU over future actions), with the PyTorch
//! reference's state-dict keys. Data flow: docs/models.md,
//! "TCP forward", steps 1–8 (numbered in [`Tcp::forward_t`]).

use crate::actions::NUM_ACTIONS;
use crate::config::{FEATURE_DIM, TcpConfig};
use crate::input::STATE_DIM;
use crate::layers::{GruCell, Sequential, Spec, as_kind, attention_pool, linear};
use crate::resnet::ResNet;
use crate::{Error, Result};
use tch::{Kind, Tensor, nn};

/// Everything one TCP pass produces. `B` is the batch, `T = pred_len`.
#[derive(Debug)]
pub struct TcpOutput {
    /// Waypoints, ego frame (x forward, y right), metres: B×T×2.
    pub pred_wp: Tensor,
    /// Predicted speed / 12: B×1.
    pub pred_speed: Tensor,
    /// Trajectory-branch value: B×1.
    pub pred_value_traj: Tensor,
    /// Control-branch value: B×1.
    pub pred_value_ctrl: Tensor,
    /// Trajectory-branch expert feature: B×1536.
    pub pred_features_traj: Tensor,
    /// Control-branch expert feature: B×1536.
    pub pred_features_ctrl: Tensor,
    /// Current-step action logits over the 39-entry table: B×39.
    pub action_index: Tensor,
    /// Future action logits: B×T×39.
    pub future_action_index: Tensor,
    /// Future expert features: B×T×1536.
    pub future_feature: Tensor,
    /// Tap: stem output (after max-pool), B×w×H/4×W/4.
    pub stem: Tensor,
    /// Tap: `layer1` map.
    pub layer1: Tensor,
    /// Tap: `layer2` map.
    pub layer2: Tensor,
    /// Tap: `layer3` map.
    pub layer3: Tensor,
    /// Tap: `layer4` map (`cnn_feature`), B×8w×gh×gw.
    pub layer4: Tensor,
    /// Tap: perception `fc` output, B×fc_dim.
    pub feature_emb: Tensor,
    /// Tap: trajectory-branch joint feature, B×hidden.
    pub j_traj: Tensor,
    /// Tap: control-branch joint feature, B×hidden.
    pub j_ctrl: Tensor,
    /// Tap: trajectory GRU hidden states, B×T×hidden.
    pub traj_hidden: Tensor,
    /// Tap: initial attention over the grid, B×(gh·gw).
    pub init_att: Tensor,
}

impl TcpOutput {
    /// The prediction outputs by their reference names (what `bkd predict`
    /// writes and the parity test compares), taps excluded.
    pub fn predictions(&self) -> Vec<(&'static str, &Tensor)> {
        vec![
            ("pred_wp", &self.pred_wp),
            ("pred_speed", &self.pred_speed),
            ("pred_value_traj", &self.pred_value_traj),
            ("pred_value_ctrl", &self.pred_value_ctrl),
            ("pred_features_traj", &self.pred_features_traj),
            ("pred_features_ctrl", &self.pred_features_ctrl),
            ("action_index", &self.action_index),
            ("future_action_index", &self.future_action_index),
            ("future_feature", &self.future_feature),
        ]
    }

    /// The taps by name.
    pub fn taps(&self) -> Vec<(&'static str, &Tensor)> {
        vec![
            ("stem", &self.stem),
            ("layer1", &self.layer1),
            ("layer2", &self.layer2),
            ("layer3", &self.layer3),
            ("layer4", &self.layer4),
            ("feature_emb", &self.feature_emb),
            ("j_traj", &self.j_traj),
            ("j_ctrl", &self.j_ctrl),
            ("traj_hidden", &self.traj_hidden),
            ("init_att", &self.init_att),
        ]
    }
}

/// The heads' outputs ([`Tcp::heads_t`]): [`TcpOutput`] without the
/// perception taps. Shapes as there.
#[derive(Debug)]
pub struct HeadOutput {
    /// Waypoints, ego frame (x forward, y right), metres: B×T×2.
    pub pred_wp: Tensor,
    /// Predicted speed / 12: B×1.
    pub pred_speed: Tensor,
    /// Trajectory-branch value: B×1.
    pub pred_value_traj: Tensor,
    /// Control-branch value: B×1.
    pub pred_value_ctrl: Tensor,
    /// Trajectory-branch expert feature: B×1536.
    pub pred_features_traj: Tensor,
    /// Control-branch expert feature: B×1536.
    pub pred_features_ctrl: Tensor,
    /// Current-step action logits over the 39-entry table: B×39.
    pub action_index: Tensor,
    /// Future action logits: B×T×39.
    pub future_action_index: Tensor,
    /// Future expert features: B×T×1536.
    pub future_feature: Tensor,
    /// Tap: trajectory-branch joint feature, B×hidden.
    pub j_traj: Tensor,
    /// Tap: control-branch joint feature, B×hidden.
    pub j_ctrl: Tensor,
    /// Tap: trajectory GRU hidden states, B×T×hidden.
    pub traj_hidden: Tensor,
    /// Tap: initial attention over the grid, B×(gh·gw).
    pub init_att: Tensor,
}

impl HeadOutput {
    /// The prediction outputs by their reference names, as
    /// [`TcpOutput::predictions`].
    pub fn predictions(&self) -> Vec<(&'static str, &Tensor)> {
        vec![
            ("pred_wp", &self.pred_wp),
            ("pred_speed", &self.pred_speed),
            ("pred_value_traj", &self.pred_value_traj),
            ("pred_value_ctrl", &self.pred_value_ctrl),
            ("pred_features_traj", &self.pred_features_traj),
            ("pred_features_ctrl", &self.pred_features_ctrl),
            ("action_index", &self.action_index),
            ("future_action_index", &self.future_action_index),
            ("future_feature", &self.future_feature),
        ]
    }
}

/// What a driving agent reads from one pass ([`Tcp::driving_heads_t`]).
#[derive(Debug)]
pub struct DrivingOutput {
    /// Waypoints, ego frame (x forward, y right), metres: B×T×2.
    pub pred_wp: Tensor,
    /// Current-step action logits over the 39-entry table: B×39.
    pub action_index: Tensor,
}

/// Steps 3–7 (what both [`Tcp::heads_t`] and [`Tcp::driving_heads_t`] need).
struct DrivingStage {
    j_traj: Tensor,
    pred_wp: Tensor,
    hidden: Vec<Tensor>,
    init_att: Tensor,
    j_ctrl: Tensor,
    action_index: Tensor,
    /// `[pred_speed, value_traj, features_traj, value_ctrl, features_ctrl]`
    /// when asked for.
    extras: Option<[Tensor; 5]>,
}

/// TCP with the reference's modules, each on the path of its key.
#[derive(Debug)]
pub struct Tcp {
    cfg: TcpConfig,
    pub(crate) perception: ResNet,
    measurements: Sequential,
    join_traj: Sequential,
    join_ctrl: Sequential,
    speed_branch: Sequential,
    value_branch_traj: Sequential,
    value_branch_ctrl: Sequential,
    feature_branch_traj: Sequential,
    feature_branch_ctrl: Sequential,
    policy_head: Sequential,
    decoder_ctrl: GruCell,
    output_ctrl: Sequential,
    action_head: nn::Linear,
    decoder_traj: GruCell,
    output_traj: nn::Linear,
    init_att: Sequential,
    wp_att: Sequential,
    merge: Sequential,
}

impl Tcp {
    /// Builds the model on `p` (its device and dtype are the model's).
    /// Fails on an invalid config (the error names the field).
    pub fn new(p: nn::Path, cfg: &TcpConfig) -> Result<Tcp> {
        cfg.validate()?;
        let (m, j, h, fc, q) = (
            cfg.measurement_dim,
            cfg.join_dim,
            cfg.hidden_dim,
            cfg.fc_dim,
            cfg.dropout,
        );
        let c4 = cfg.layer4_channels();
        let (gh, gw) = cfg.attention_grid();
        let grid = gh * gw;
        let a = NUM_ACTIONS as i64;
        use Spec::{Dropout, Linear as L, Relu, Softmax};
        let value = |name: &str| {
            Sequential::new(
                &p / name,
                &[L(h, h), Relu, L(h, h), Dropout(q), Relu, L(h, 1)],
            )
        };
        Ok(Tcp {
            cfg: cfg.clone(),
            perception: ResNet::new(&p / "perception", cfg.resnet_blocks, cfg.resnet_width, fc),
            measurements: Sequential::relu_mlp(&p / "measurements", &[STATE_DIM as i64, m, m]),
            join_traj: Sequential::relu_mlp(&p / "join_traj", &[fc + m, j, j, h]),
            join_ctrl: Sequential::relu_mlp(&p / "join_ctrl", &[c4 + m, j, j, h]),
            speed_branch: Sequential::new(
                &p / "speed_branch",
                &[L(fc, h), Relu, L(h, h), Dropout(q), Relu, L(h, 1)],
            ),
            value_branch_traj: value("value_branch_traj"),
            value_branch_ctrl: value("value_branch_ctrl"),
            feature_branch_traj: Sequential::relu_mlp(
                &p / "feature_branch_traj",
                &[h, FEATURE_DIM],
            ),
            feature_branch_ctrl: Sequential::relu_mlp(
                &p / "feature_branch_ctrl",
                &[h, FEATURE_DIM],
            ),
            policy_head: Sequential::new(
                &p / "policy_head",
                &[L(h, h), Relu, L(h, h), Dropout(q), Relu],
            ),
            decoder_ctrl: GruCell::new(&p / "decoder_ctrl", h + a, h),
            output_ctrl: Sequential::relu_mlp(&p / "output_ctrl", &[h, h, h]),
            action_head: linear(&p / "action_head", h, a),
            decoder_traj: GruCell::new(&p / "decoder_traj", 4, h),
            output_traj: linear(&p / "output_traj", h, 2),
            init_att: Sequential::new(&p / "init_att", &[L(m, h), Relu, L(h, grid), Softmax]),
            wp_att: Sequential::new(&p / "wp_att", &[L(2 * h, h), Relu, L(h, grid), Softmax]),
            // No ReLU after the last Linear (upstream `TCP/model.py`).
            merge: Sequential::new(&p / "merge", &[L(h + c4, j), Relu, L(j, h)]),
        })
    }

    /// The model's configuration.
    pub fn config(&self) -> &TcpConfig {
        &self.cfg
    }

    /// Checks input shapes against the config (for callers at a boundary;
    /// [`Tcp::forward_t`] itself does not check).
    pub fn check_inputs(
        &self,
        image: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
    ) -> Result<()> {
        let bad = |name, reason: String| Err(Error::Input { name, reason });
        let is = image.size();
        let want = [3, self.cfg.image_height, self.cfg.image_width];
        if is.len() != 4 || is[1..] != want {
            return bad(
                "image",
                format!("expected B×{}×{}×{}, got {is:?}", want[0], want[1], want[2]),
            );
        }
        let b = is[0];
        if state.size() != [b, STATE_DIM as i64] {
            return bad(
                "state",
                format!("expected {b}×{STATE_DIM}, got {:?}", state.size()),
            );
        }
        if target_point.size() != [b, 2] {
            return bad(
                "target_point",
                format!("expected {b}×2, got {:?}", target_point.size()),
            );
        }
        for (name, t) in [
            ("image", image),
            ("state", state),
            ("target_point", target_point),
        ] {
            if !t.is_floating_point() {
                return bad(
                    name,
                    format!("expected a floating-point tensor, got {:?}", t.kind()),
                );
            }
        }
        Ok(())
    }

    /// One pass on a [`TcpInput`] (see [`Tcp::forward_t`]).
    pub fn forward(&self, x: &crate::input::TcpInput, train: bool) -> TcpOutput {
        self.forward_t(&x.image, &x.state, &x.target_point, train)
    }

    /// One pass. `image` B×3×H×W (ImageNet-normalised), `state` B×9,
    /// `target_point` B×2 (metres, ego frame); inputs are cast to the
    /// model's dtype. `train = false` freezes BatchNorm statistics and turns
    /// dropout off.
    pub fn forward_t(
        &self,
        image: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
        train: bool,
    ) -> TcpOutput {
        let kind = self.perception_kind();
        let image = as_kind(image, kind);
        // 1. perception: feature_emb (B×fc) and cnn_feature (layer4).
        let r = self.perception.forward_t(&image, train);
        let h = self.heads_t(&r.fc, &r.layers[3], state, target_point, train);
        let [layer1, layer2, layer3, layer4] = r.layers;
        TcpOutput {
            pred_wp: h.pred_wp,
            pred_speed: h.pred_speed,
            pred_value_traj: h.pred_value_traj,
            pred_value_ctrl: h.pred_value_ctrl,
            pred_features_traj: h.pred_features_traj,
            pred_features_ctrl: h.pred_features_ctrl,
            action_index: h.action_index,
            future_action_index: h.future_action_index,
            future_feature: h.future_feature,
            stem: r.stem,
            layer1,
            layer2,
            layer3,
            layer4,
            feature_emb: r.fc,
            j_traj: h.j_traj,
            j_ctrl: h.j_ctrl,
            traj_hidden: h.traj_hidden,
            init_att: h.init_att,
        }
    }

    /// Steps 2–8 of [`Tcp::forward_t`] from the perception's outputs:
    /// `feature_emb` B×fc_dim and `cnn` (layer4) B×8w×gh×gw, in any dtype
    /// and memory layout; `state`, `target_point` and both features are
    /// cast to the heads' dtype. What [`crate::infer::InferenceModel`]
    /// runs after its own (BatchNorm-folded) perception.
    pub fn heads_t(
        &self,
        feature_emb: &Tensor,
        cnn: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
        train: bool,
    ) -> HeadOutput {
        let d = self.driving_t(feature_emb, cnn, state, target_point, train, true);
        let kind = self.perception_kind();
        let cnn = as_kind(cnn, kind);
        let DrivingStage {
            j_traj,
            pred_wp,
            hidden,
            init_att,
            j_ctrl,
            action_index,
            extras,
        } = d;
        let [
            pred_speed,
            pred_value_traj,
            pred_features_traj,
            pred_value_ctrl,
            pred_features_ctrl,
        ] = extras.expect("driving_t(full = true) computes the extras");
        let b = j_ctrl.size()[0];
        // 8. control GRU: x = j_ctrl, h = 0.
        let mut x = j_ctrl.shallow_clone();
        let mut h = Tensor::zeros([b, self.cfg.hidden_dim], (kind, j_ctrl.device()));
        let mut logits = action_index.shallow_clone();
        let (mut fut_logits, mut fut_feat) = (Vec::new(), Vec::new());
        for zt in &hidden {
            h = self.decoder_ctrl.step(&Tensor::cat(&[&x, &logits], 1), &h);
            let att = self.wp_att.forward_t(&Tensor::cat(&[&h, zt], 1), train);
            let pooled = attention_pool(&cnn, &att);
            let merged = self.merge.forward_t(&Tensor::cat(&[&h, &pooled], 1), train);
            x = &x + self.output_ctrl.forward_t(&merged, train);
            logits = self
                .policy_head
                .forward_t(&x, train)
                .apply(&self.action_head);
            fut_feat.push(self.feature_branch_ctrl.forward_t(&x, train));
            fut_logits.push(logits.shallow_clone());
        }
        HeadOutput {
            pred_wp,
            pred_speed,
            pred_value_traj,
            pred_value_ctrl,
            pred_features_traj,
            pred_features_ctrl,
            action_index,
            future_action_index: Tensor::stack(&fut_logits, 1),
            future_feature: Tensor::stack(&fut_feat, 1),
            j_traj,
            j_ctrl,
            traj_hidden: Tensor::stack(&hidden, 1),
            init_att,
        }
    }

    /// Only what a driving agent reads (`pred_wp`, `action_index`), from the
    /// perception's outputs as in [`Tcp::heads_t`]: steps 3, 4 (join),
    /// 5, 6 and 7 up to the action head; the speed, value and feature heads
    /// and the control GRU (step 8, which only feeds the future-action
    /// outputs) are skipped. The values equal [`Tcp::heads_t`]'s.
    pub fn driving_heads_t(
        &self,
        feature_emb: &Tensor,
        cnn: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
    ) -> DrivingOutput {
        let d = self.driving_t(feature_emb, cnn, state, target_point, false, false);
        DrivingOutput {
            pred_wp: d.pred_wp,
            action_index: d.action_index,
        }
    }

    /// Steps 2–7; with `full` also the speed, value and feature heads, in
    /// the reference's order (so dropout draws in training mode follow it).
    fn driving_t(
        &self,
        feature_emb: &Tensor,
        cnn: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
        train: bool,
        full: bool,
    ) -> DrivingStage {
        let kind = self.perception_kind();
        let feature_emb = as_kind(feature_emb, kind);
        let cnn = as_kind(cnn, kind);
        let state = as_kind(state, kind);
        let tp = as_kind(target_point, kind);
        let b = feature_emb.size()[0];
        let t_len = self.cfg.pred_len;
        // 2. speed; 3. measurements.
        let pred_speed = full.then(|| self.speed_branch.forward_t(&feature_emb, train));
        let m = self.measurements.forward_t(&state, train);
        // 4. trajectory branch heads.
        let j_traj = self
            .join_traj
            .forward_t(&Tensor::cat(&[&feature_emb, &m], 1), train);
        let traj_extras = full.then(|| {
            (
                self.value_branch_traj.forward_t(&j_traj, train),
                self.feature_branch_traj.forward_t(&j_traj, train),
            )
        });
        // 5. trajectory GRU: z = j_traj, x = 0; z = GRU([x, tp], z); x += output_traj(z).
        let mut z = j_traj.shallow_clone();
        let mut x = Tensor::zeros([b, 2], (kind, feature_emb.device()));
        let (mut wps, mut hidden) = (Vec::new(), Vec::new());
        for _ in 0..t_len {
            z = self.decoder_traj.step(&Tensor::cat(&[&x, &tp], 1), &z);
            x = &x + z.apply(&self.output_traj);
            hidden.push(z.shallow_clone());
            wps.push(x.shallow_clone());
        }
        let pred_wp = Tensor::stack(&wps, 1);
        // 6. initial attention from the measurements, pooled over layer4.
        let init_att = self.init_att.forward_t(&m, train);
        let pooled = attention_pool(&cnn, &init_att);
        // 7. control branch heads.
        let j_ctrl = self
            .join_ctrl
            .forward_t(&Tensor::cat(&[&pooled, &m], 1), train);
        let ctrl_extras = full.then(|| {
            (
                self.value_branch_ctrl.forward_t(&j_ctrl, train),
                self.feature_branch_ctrl.forward_t(&j_ctrl, train),
            )
        });
        let action_index = self
            .policy_head
            .forward_t(&j_ctrl, train)
            .apply(&self.action_head);
        let extras = match (pred_speed, traj_extras, ctrl_extras) {
            (Some(s), Some((vt, ft)), Some((vc, fc))) => Some([s, vt, ft, vc, fc]),
            _ => None,
        };
        DrivingStage {
            j_traj,
            pred_wp,
            hidden,
            init_att,
            j_ctrl,
            action_index,
            extras,
        }
    }

    fn perception_kind(&self) -> Kind {
        self.output_traj.ws.kind()
    }
}

/// Whether a state-dict key is a buffer (BatchNorm running statistics),
/// not a parameter.
pub fn is_buffer_key(key: &str) -> bool {
    ["running_mean", "running_var", "num_batches_tracked"]
        .iter()
        .any(|s| key.ends_with(s))
}

/// Number of parameters in a store, as PyTorch's `parameters()` counts
/// them: BatchNorm running statistics are buffers and not counted; frozen
/// parameters are.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.variables()
        .iter()
        .filter(|(k, _)| !is_buffer_key(k))
        .map(|(_, t)| t.numel() as i64)
        .sum()
}
