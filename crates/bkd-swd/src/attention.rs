//! The waypoint-attention module of SWD (docs/method.md,
//! "Waypoint attention"; paper Eq. (4) `Q = f_bev(B̃), K = f_w(T), A = softmax(QK/√d_k)`).
//!
//! - `f_bev`: a small ResNet on the BEV raster B̃ (`B×C×H×W`; default C = 6:
//!   vehicles, walkers, ego, route/target, x-coordinate (m), y-coordinate
//!   (m); 180×180 at 0.25 m/px): conv 7×7 stride 2 → 64, BN, ReLU, max-pool
//!   3×3 stride 1, three stages of BasicBlocks (64; 128 stride 2; 256
//!   stride 4, the stride on the stage's first block), global average pool,
//!   fc → 256. Its output is concatenated with `[command one-hot(6), speed]`
//!   (263) and passed through 263 → 512 → 256 (ReLU) → `W_q` (256 → d).
//! - `f_w`: per waypoint 2 → 128 → 64 (ReLU) → `W_k` (64 → d).
//! - `a_i = softmax_i(Q·K_i / √d)`, d = 128, over the T waypoints.
//!
//! The waypoints given to `f_w` are the expert's (ground-truth) ones. The
//! module is a KD module: trained with the student, not part of it.
//!
//! Parameter names (PyTorch style, `.`-joined): `bev_encoder.conv1`,
//! `bev_encoder.bn1`, `bev_encoder.layer{1,2,3}.{k}.{conv1,bn1,conv2,bn2,
//! downsample.0,downsample.1}`, `bev_encoder.fc`, `bev_mlp.{0,2}`, `w_q`,
//! `wp_encoder.{0,2}`, `w_k`.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

use crate::error::{Error, Result};

use bkd_core::tcp_io::{NUM_COMMANDS, SPEED_SCALE, STATE_COMMAND, STATE_DIM, STATE_SPEED};

/// Architecture of [`WaypointAttention`]; defaults are docs/method.md's ("Waypoint attention").
///
/// TOML (all optional):
/// ```text
/// bev_channels = 6
/// num_commands = 6
/// d = 128
/// stem_channels = 64
/// stage_channels = [64, 128, 256]
/// stage_strides = [1, 2, 4]
/// blocks_per_stage = 1
/// bev_feature = 256
/// query_hidden = [512, 256]
/// key_hidden = [128, 64]
/// precision = "f32"          # or "bf16"
/// pool_stride = 1            # 2: the cheaper encoder (docs/method.md, "Cost of the KD modules")
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaypointAttentionConfig {
    /// Channels C of the BEV raster (default 6).
    pub bev_channels: i64,
    /// Length of the command one-hot (default 6, TCP's commands).
    pub num_commands: i64,
    /// Dimension d of Q and K (default 128).
    pub d: i64,
    /// Output channels of the 7×7 stride-2 stem (default 64).
    pub stem_channels: i64,
    /// Channels of each ResNet stage (default `[64, 128, 256]`).
    pub stage_channels: Vec<i64>,
    /// Stride of each stage's first block (default `[1, 2, 4]`).
    pub stage_strides: Vec<i64>,
    /// BasicBlocks per stage (default 1; the paper does not say, docs/method.md "Waypoint attention", and a
    /// "small ResNet" of 3 one-block stages is the smallest that fits).
    pub blocks_per_stage: i64,
    /// Width of `f_bev`'s fc output (default 256).
    pub bev_feature: i64,
    /// Hidden widths of the query MLP after the concat (default `[512, 256]`).
    pub query_hidden: Vec<i64>,
    /// Hidden widths of the waypoint encoder (default `[128, 64]`).
    pub key_hidden: Vec<i64>,
    /// Arithmetic of `f_bev`'s convolutions (default `f32`). `bf16`: a
    /// hand-made autocast — parameters stay f32, each conv casts its input
    /// and weight to bf16 (channels-last) and BatchNorm, residuals and
    /// everything after the pool run in f32. Much faster on CPUs with
    /// AMX-BF16 and on GPUs; attention weights change in the 3rd digit.
    pub precision: Precision,
    /// Stride of the 3×3 max-pool after the stem (default 1, the encoder
    /// of docs/method.md, "Waypoint attention"). 2 is a cheaper encoder
    /// beside it, not the paper's: every stage then works on a quarter of
    /// the positions (no parameter changes; the BEV feature is still
    /// global-average-pooled). Not written when 1, so configs and cell keys
    /// made before it existed are unchanged.
    #[serde(skip_serializing_if = "is_one")]
    pub pool_stride: i64,
}

fn is_one(v: &i64) -> bool {
    *v == 1
}

/// Arithmetic of the BEV encoder's convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// Plain f32.
    #[default]
    F32,
    /// bf16 convolutions on f32 master weights, channels-last.
    Bf16,
}

impl Default for WaypointAttentionConfig {
    fn default() -> Self {
        Self {
            bev_channels: 6,
            num_commands: 6,
            d: 128,
            stem_channels: 64,
            stage_channels: vec![64, 128, 256],
            stage_strides: vec![1, 2, 4],
            blocks_per_stage: 1,
            bev_feature: 256,
            query_hidden: vec![512, 256],
            key_hidden: vec![128, 64],
            precision: Precision::F32,
            pool_stride: 1,
        }
    }
}

impl WaypointAttentionConfig {
    /// Checks that every width, stride and count is positive and that the
    /// stage lists have equal, non-zero lengths.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, message: String| Err(Error::Config { field, message });
        for (field, v) in [
            ("bev_channels", self.bev_channels),
            ("num_commands", self.num_commands),
            ("d", self.d),
            ("stem_channels", self.stem_channels),
            ("blocks_per_stage", self.blocks_per_stage),
            ("bev_feature", self.bev_feature),
            ("pool_stride", self.pool_stride),
        ] {
            if v <= 0 {
                return bad(field, format!("must be > 0, got {v}"));
            }
        }
        for (field, v) in [
            ("stage_channels", &self.stage_channels),
            ("stage_strides", &self.stage_strides),
            ("query_hidden", &self.query_hidden),
            ("key_hidden", &self.key_hidden),
        ] {
            if v.iter().any(|&x| x <= 0) {
                return bad(field, format!("every entry must be > 0, got {v:?}"));
            }
        }
        if self.stage_channels.is_empty() || self.stage_channels.len() != self.stage_strides.len() {
            return bad(
                "stage_strides",
                format!(
                    "needs one stride per stage: {} channels, {} strides",
                    self.stage_channels.len(),
                    self.stage_strides.len()
                ),
            );
        }
        Ok(())
    }
}

/// The output of [`WaypointAttention::forward_t`].
#[derive(Debug)]
pub struct AttentionOutput {
    /// Attention weights `a`, `B×T`, each row summing to 1.
    pub attention: Tensor,
    /// Pre-softmax scores `Q·K_i / √d`, `B×T`.
    pub logits: Tensor,
    /// The query `Q = f_bev(B̃, command, speed)`, `B×d`.
    pub query: Tensor,
    /// The keys `K = f_w(T)`, `B×T×d`.
    pub keys: Tensor,
}

/// A bias-free 2-D convolution that can run in bf16 ([`Precision`]).
#[derive(Debug)]
struct Conv {
    conv: nn::Conv2D,
    stride: i64,
    padding: i64,
}

fn conv(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64) -> Conv {
    Conv {
        conv: bkd_nn::conv2d(
            p,
            bkd_nn::ConvSpec::no_bias(c_in, c_out, k, stride, padding),
        ),
        stride,
        padding,
    }
}

/// `t` with NHWC strides, still logically NCHW (what oneDNN picks up).
fn channels_last(t: &Tensor) -> Tensor {
    t.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

impl Conv {
    /// The convolution; its output is f32 whatever the precision.
    fn forward(&self, xs: &Tensor, precision: Precision) -> Tensor {
        match precision {
            Precision::F32 => xs.apply(&self.conv),
            Precision::Bf16 => {
                let w = channels_last(&self.conv.ws.to_kind(Kind::BFloat16));
                let x = if xs.kind() == Kind::BFloat16 {
                    xs.shallow_clone()
                } else {
                    channels_last(&xs.to_kind(Kind::BFloat16))
                };
                x.conv2d(
                    &w,
                    None::<Tensor>,
                    [self.stride, self.stride],
                    [self.padding, self.padding],
                    [1, 1],
                    1,
                )
                .to_kind(Kind::Float)
            }
        }
    }
}

/// A ResNet BasicBlock: two 3×3 convs with BN, identity or 1×1 projection.
#[derive(Debug)]
struct BasicBlock {
    conv1: Conv,
    bn1: bkd_nn::BatchNorm2d,
    conv2: Conv,
    bn2: bkd_nn::BatchNorm2d,
    downsample: Option<(Conv, bkd_nn::BatchNorm2d)>,
}

impl BasicBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, stride: i64) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            let d = &p / "downsample";
            (
                conv(&d / "0", c_in, c_out, 1, stride, 0),
                bkd_nn::batch_norm2d(&d / "1", c_out),
            )
        });
        Self {
            conv1: conv(&p / "conv1", c_in, c_out, 3, stride, 1),
            bn1: bkd_nn::batch_norm2d(&p / "bn1", c_out),
            conv2: conv(&p / "conv2", c_out, c_out, 3, 1, 1),
            bn2: bkd_nn::batch_norm2d(&p / "bn2", c_out),
            downsample,
        }
    }

    fn forward_t(&self, xs: &Tensor, train: bool, pr: Precision) -> Tensor {
        let h = self.conv1.forward(xs, pr).apply_t(&self.bn1, train).relu();
        let ys = self.conv2.forward(&h, pr).apply_t(&self.bn2, train);
        let short = match &self.downsample {
            Some((c, bn)) => c.forward(xs, pr).apply_t(bn, train),
            None => xs.shallow_clone(),
        };
        (ys + short).relu()
    }
}

/// `f_bev`'s convolutional part: stem, stages, global average pool, fc.
#[derive(Debug)]
struct BevEncoder {
    precision: Precision,
    pool_stride: i64,
    conv1: Conv,
    bn1: bkd_nn::BatchNorm2d,
    stages: Vec<Vec<BasicBlock>>,
    fc: nn::Linear,
}

impl BevEncoder {
    fn new(p: nn::Path, cfg: &WaypointAttentionConfig) -> Self {
        let conv1 = conv(&p / "conv1", cfg.bev_channels, cfg.stem_channels, 7, 2, 3);
        let bn1 = bkd_nn::batch_norm2d(&p / "bn1", cfg.stem_channels);
        let mut c_in = cfg.stem_channels;
        let mut stages = Vec::new();
        for (s, (&c, &stride)) in cfg
            .stage_channels
            .iter()
            .zip(&cfg.stage_strides)
            .enumerate()
        {
            let sp = &p / format!("layer{}", s + 1);
            let blocks = (0..cfg.blocks_per_stage)
                .map(|k| {
                    let b = BasicBlock::new(&sp / k, c_in, c, if k == 0 { stride } else { 1 });
                    c_in = c;
                    b
                })
                .collect();
            stages.push(blocks);
        }
        let fc = bkd_nn::linear(&p / "fc", c_in, cfg.bev_feature);
        Self {
            precision: cfg.precision,
            pool_stride: cfg.pool_stride,
            conv1,
            bn1,
            stages,
            fc,
        }
    }

    fn forward_t(&self, bev: &Tensor, train: bool) -> Tensor {
        let pr = self.precision;
        let mut x = self
            .conv1
            .forward(bev, pr)
            .apply_t(&self.bn1, train)
            .relu()
            .max_pool2d(
                [3, 3],
                [self.pool_stride, self.pool_stride],
                [1, 1],
                [1, 1],
                false,
            );
        for stage in &self.stages {
            for block in stage {
                x = block.forward_t(&x, train, pr);
            }
        }
        x.adaptive_avg_pool2d([1, 1]).flatten(1, -1).apply(&self.fc)
    }
}

/// An MLP of `nn::Linear` layers at indices 0, 2, 4, … (PyTorch
/// `Sequential(Linear, ReLU, Linear, ReLU, …)` naming), ReLU after each.
#[derive(Debug)]
struct ReluMlp {
    layers: Vec<nn::Linear>,
}

impl ReluMlp {
    fn new(p: nn::Path, c_in: i64, widths: &[i64]) -> Self {
        let mut c = c_in;
        let layers = widths
            .iter()
            .enumerate()
            .map(|(k, &w)| {
                let l = bkd_nn::linear(&p / (2 * k), c, w);
                c = w;
                l
            })
            .collect();
        Self { layers }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.layers
            .iter()
            .fold(x.shallow_clone(), |x, l| x.apply(l).relu())
    }
}

/// The waypoint-attention module: `a = softmax_i(f_bev(B̃)·f_w(w_i) / √d)`.
#[derive(Debug)]
pub struct WaypointAttention {
    cfg: WaypointAttentionConfig,
    bev_encoder: BevEncoder,
    bev_mlp: ReluMlp,
    w_q: nn::Linear,
    wp_encoder: ReluMlp,
    w_k: nn::Linear,
}

impl WaypointAttention {
    /// Builds the module on `p` (its device is the module's).
    pub fn new(p: nn::Path, cfg: &WaypointAttentionConfig) -> Result<Self> {
        cfg.validate()?;
        let bev_encoder = BevEncoder::new(&p / "bev_encoder", cfg);
        let q_in = cfg.bev_feature + cfg.num_commands + 1;
        let bev_mlp = ReluMlp::new(&p / "bev_mlp", q_in, &cfg.query_hidden);
        let q_last = *cfg.query_hidden.last().unwrap_or(&q_in);
        let w_q = bkd_nn::linear(&p / "w_q", q_last, cfg.d);
        let wp_encoder = ReluMlp::new(&p / "wp_encoder", 2, &cfg.key_hidden);
        let k_last = *cfg.key_hidden.last().unwrap_or(&2);
        let w_k = bkd_nn::linear(&p / "w_k", k_last, cfg.d);
        Ok(Self {
            cfg: cfg.clone(),
            bev_encoder,
            bev_mlp,
            w_q,
            wp_encoder,
            w_k,
        })
    }

    /// The configuration the module was built with.
    pub fn config(&self) -> &WaypointAttentionConfig {
        &self.cfg
    }

    /// Attention over the expert waypoints.
    ///
    /// - `bev`: `B×C×H×W`, the BEV raster B̃ (any H, W ≥ 1).
    /// - `command`: `B×num_commands`, the command one-hot (TCP's
    ///   `state[3..9]`; see [`measurements_from_state`]).
    /// - `speed`: `B` or `B×1`, the ego speed in m/s (`state[0]·12`).
    /// - `waypoints`: `B×T×2`, the expert waypoints (ego frame, metres).
    /// - `train`: BatchNorm in training mode.
    pub fn forward_t(
        &self,
        bev: &Tensor,
        command: &Tensor,
        speed: &Tensor,
        waypoints: &Tensor,
        train: bool,
    ) -> Result<AttentionOutput> {
        let b = match bev.size().as_slice() {
            &[b, c, h, w] if c == self.cfg.bev_channels && h > 0 && w > 0 => b,
            _ => {
                return Err(Error::Shape {
                    name: "bev",
                    expected: format!("B×{}×H×W", self.cfg.bev_channels),
                    got: bev.size(),
                });
            }
        };
        if command.size() != [b, self.cfg.num_commands] {
            return Err(Error::Shape {
                name: "command",
                expected: format!("{b}×{}", self.cfg.num_commands),
                got: command.size(),
            });
        }
        let speed = match speed.size().as_slice() {
            [sb] if *sb == b => speed.unsqueeze(1),
            [sb, 1] if *sb == b => speed.shallow_clone(),
            _ => {
                return Err(Error::Shape {
                    name: "speed",
                    expected: format!("{b} or {b}×1"),
                    got: speed.size(),
                });
            }
        };
        let t = match waypoints.size().as_slice() {
            &[wb, t, 2] if wb == b => t,
            _ => {
                return Err(Error::Shape {
                    name: "waypoints",
                    expected: format!("{b}×T×2"),
                    got: waypoints.size(),
                });
            }
        };
        let kind = bev.kind();
        let feat = self.bev_encoder.forward_t(bev, train);
        let q_in = Tensor::f_cat(&[feat, command.f_to_kind(kind)?, speed.f_to_kind(kind)?], 1)?;
        let query = self.bev_mlp.forward(&q_in).apply(&self.w_q); // B×d
        let keys = self
            .wp_encoder
            .forward(&waypoints.f_to_kind(kind)?.reshape([b * t, 2]))
            .apply(&self.w_k)
            .reshape([b, t, self.cfg.d]); // B×T×d
        let logits = keys
            .matmul(&query.unsqueeze(-1))
            .squeeze_dim(-1)
            .f_div_scalar((self.cfg.d as f64).sqrt())?; // B×T
        let attention = logits.softmax(-1, Kind::Float).to_kind(logits.kind());
        Ok(AttentionOutput {
            attention,
            logits,
            query,
            keys,
        })
    }
}

/// Command one-hot `B×6` and speed `B` (m/s) from TCP's state vector
/// `B×9 = [speed/12, target_x, target_y, one-hot(6)]`: `state[:, 3..9]` and
/// `state[:, 0]·12`.
pub fn measurements_from_state(state: &Tensor) -> Result<(Tensor, Tensor)> {
    match state.size().as_slice() {
        &[_, n] if n == STATE_DIM as i64 => Ok((
            state.f_narrow(1, STATE_COMMAND.start as i64, NUM_COMMANDS as i64)?,
            state
                .f_select(1, STATE_SPEED as i64)?
                .f_mul_scalar(SPEED_SCALE as f64)?,
        )),
        _ => Err(Error::Shape {
            name: "state",
            expected: format!("B×{STATE_DIM}"),
            got: state.size(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn small_cfg() -> WaypointAttentionConfig {
        WaypointAttentionConfig {
            stem_channels: 8,
            stage_channels: vec![8, 16, 32],
            bev_feature: 32,
            query_hidden: vec![64, 32],
            key_hidden: vec![16, 8],
            d: 16,
            ..Default::default()
        }
    }

    #[test]
    fn shapes_and_softmax() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let m = WaypointAttention::new(vs.root(), &small_cfg()).unwrap();
        let (b, t) = (3, 4);
        let bev = Tensor::randn([b, 6, 36, 36], (Kind::Float, Device::Cpu));
        let state = Tensor::zeros([b, 9], (Kind::Float, Device::Cpu));
        let _ = state.narrow(1, 0, 1).fill_(0.5);
        let _ = state.narrow(1, 6, 1).fill_(1.0);
        let (cmd, speed) = measurements_from_state(&state).unwrap();
        assert_eq!(Vec::<f32>::try_from(&speed).unwrap(), vec![6.0; 3]);
        let wp = Tensor::randn([b, t, 2], (Kind::Float, Device::Cpu)) * 5.0;
        let out = m.forward_t(&bev, &cmd, &speed, &wp, true).unwrap();
        assert_eq!(out.attention.size(), vec![b, t]);
        assert_eq!(out.logits.size(), vec![b, t]);
        assert_eq!(out.query.size(), vec![b, 16]);
        assert_eq!(out.keys.size(), vec![b, t, 16]);
        let sums = Vec::<f32>::try_from(out.attention.sum_dim_intlist(-1, false, None)).unwrap();
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-5), "{sums:?}");
        assert!(
            Vec::<f32>::try_from(out.attention.flatten(0, -1))
                .unwrap()
                .iter()
                .all(|&a| a > 0.0)
        );
        // Gradient reaches both encoders.
        let loss = (out.attention * Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0])).sum(Kind::Float);
        loss.backward();
        for name in [
            "bev_encoder.conv1.weight",
            "w_q.weight",
            "wp_encoder.0.weight",
            "w_k.weight",
        ] {
            let g = vs.variables()[name].grad();
            assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name}");
        }
        // Eval mode works on a single sample too.
        let one = m
            .forward_t(
                &bev.narrow(0, 0, 1),
                &cmd.narrow(0, 0, 1),
                &speed.narrow(0, 0, 1),
                &wp.narrow(0, 0, 1),
                false,
            )
            .unwrap();
        assert_eq!(one.attention.size(), vec![1, t]);
    }

    #[test]
    fn bf16_convs_match_f32() {
        tch::manual_seed(1);
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = small_cfg();
        let m32 = WaypointAttention::new(vs.root(), &cfg).unwrap();
        let m16 = WaypointAttention {
            bev_encoder: BevEncoder {
                precision: Precision::Bf16,
                ..BevEncoder::new(vs.root() / "unused" / "bev_encoder", &cfg)
            },
            ..WaypointAttention::new(vs.root() / "unused2", &cfg).unwrap()
        };
        // Same weights: copy m32's into m16 through the VarStore paths.
        tch::no_grad(|| {
            let vars = vs.variables();
            for (k, v) in &vars {
                let src = k
                    .strip_prefix("unused2.")
                    .or_else(|| k.strip_prefix("unused."));
                if let Some(src) = src {
                    v.shallow_clone().copy_(&vars[src]);
                }
            }
        });
        let bev = Tensor::rand([2, 6, 24, 24], (Kind::Float, Device::Cpu));
        let cmd = Tensor::zeros([2, 6], (Kind::Float, Device::Cpu));
        let speed = Tensor::ones([2], (Kind::Float, Device::Cpu));
        let wp = Tensor::randn([2, 4, 2], (Kind::Float, Device::Cpu));
        let a = m32
            .forward_t(&bev, &cmd, &speed, &wp, false)
            .unwrap()
            .attention;
        let b = m16.forward_t(&bev, &cmd, &speed, &wp, false).unwrap();
        assert_eq!(b.attention.kind(), Kind::Float);
        let d = (a - &b.attention).abs().max().double_value(&[]);
        assert!(d < 2e-2, "bf16 attention differs by {d}");
        b.attention.sum(Kind::Float).backward();
        let g = vs.variables()["unused.bev_encoder.conv1.weight"].grad();
        assert_eq!(g.kind(), Kind::Float);
    }

    #[test]
    fn parameter_names_and_default_sizes() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _m = WaypointAttention::new(vs.root(), &WaypointAttentionConfig::default()).unwrap();
        let vars = vs.variables();
        let shape = |k: &str| {
            vars.get(k)
                .map(|t| t.size())
                .unwrap_or_else(|| panic!("missing {k}"))
        };
        assert_eq!(shape("bev_encoder.conv1.weight"), vec![64, 6, 7, 7]);
        assert_eq!(
            shape("bev_encoder.layer1.0.conv1.weight"),
            vec![64, 64, 3, 3]
        );
        assert!(!vars.contains_key("bev_encoder.layer1.0.downsample.0.weight"));
        assert_eq!(
            shape("bev_encoder.layer3.0.downsample.0.weight"),
            vec![256, 128, 1, 1]
        );
        assert_eq!(shape("bev_encoder.fc.weight"), vec![256, 256]);
        assert_eq!(shape("bev_mlp.0.weight"), vec![512, 263]);
        assert_eq!(shape("bev_mlp.2.weight"), vec![256, 512]);
        assert_eq!(shape("w_q.weight"), vec![128, 256]);
        assert_eq!(shape("wp_encoder.0.weight"), vec![128, 2]);
        assert_eq!(shape("wp_encoder.2.weight"), vec![64, 128]);
        assert_eq!(shape("w_k.weight"), vec![128, 64]);
        assert!(vars.keys().all(|k| !k.contains("__")), "duplicate path");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = WaypointAttention::new(vs.root(), &small_cfg()).unwrap();
        let z = |s: &[i64]| Tensor::zeros(s, (Kind::Float, Device::Cpu));
        let e = m.forward_t(
            &z(&[2, 5, 16, 16]),
            &z(&[2, 6]),
            &z(&[2]),
            &z(&[2, 4, 2]),
            false,
        );
        assert!(e.unwrap_err().to_string().contains("bev"));
        let e = m.forward_t(
            &z(&[2, 6, 16, 16]),
            &z(&[2, 6]),
            &z(&[3]),
            &z(&[2, 4, 2]),
            false,
        );
        assert!(e.unwrap_err().to_string().contains("speed"));
        let e = m.forward_t(
            &z(&[2, 6, 16, 16]),
            &z(&[2, 6]),
            &z(&[2]),
            &z(&[2, 4, 3]),
            false,
        );
        assert!(e.unwrap_err().to_string().contains("waypoints"));
        let cfg = WaypointAttentionConfig {
            stage_strides: vec![1, 2],
            ..Default::default()
        };
        let e = WaypointAttention::new(vs.root() / "x", &cfg).unwrap_err();
        assert!(e.to_string().contains("stage_strides"), "{e}");
        assert!(measurements_from_state(&z(&[2, 8])).is_err());
    }

    #[test]
    fn pool_stride_two_is_a_cheaper_encoder_with_the_same_parameters() {
        let base = small_cfg();
        assert!(!toml::to_string(&base).unwrap().contains("pool_stride"));
        let cheap = WaypointAttentionConfig {
            pool_stride: 2,
            ..small_cfg()
        };
        assert!(toml::to_string(&cheap).unwrap().contains("pool_stride = 2"));
        let bad = WaypointAttentionConfig {
            pool_stride: 0,
            ..small_cfg()
        };
        assert!(bad.validate().is_err());
        let run = |cfg: &WaypointAttentionConfig| {
            tch::manual_seed(0);
            let vs = nn::VarStore::new(Device::Cpu);
            let m = WaypointAttention::new(vs.root(), cfg).unwrap();
            let names: Vec<String> = {
                let mut v: Vec<String> = vs.variables().into_keys().collect();
                v.sort();
                v
            };
            let bev = Tensor::randn([2, 6, 36, 36], (Kind::Float, Device::Cpu));
            let state = Tensor::zeros([2, 9], (Kind::Float, Device::Cpu));
            let _ = state.narrow(1, 6, 1).fill_(1.0);
            let (cmd, speed) = measurements_from_state(&state).unwrap();
            let wp = Tensor::randn([2, 4, 2], (Kind::Float, Device::Cpu));
            let feat = m.bev_encoder.forward_t(&bev, false);
            let out = m.forward_t(&bev, &cmd, &speed, &wp, false).unwrap();
            (names, feat, out.attention)
        };
        let (n1, f1, a1) = run(&base);
        let (n2, f2, a2) = run(&cheap);
        assert_eq!(n1, n2, "the same parameters");
        assert_eq!(f1.size(), f2.size());
        assert_eq!(a1.size(), a2.size());
        assert!(
            !f1.allclose(&f2, 1e-6, 1e-6, false),
            "the pool's stride takes effect"
        );
    }
}
