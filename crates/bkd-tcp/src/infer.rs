//! An inference path built once from a trained model (`docs/models.md`,
//! "Inference path"): every convolution + BatchNorm pair of the perception
//! folded into one convolution with a bias, the folded weights converted
//! once to the chosen precision and memory layout, and the heads run
//! unchanged (fp32, bkd-tcp's own [`Tcp::heads_t`] code) on the perception's
//! outputs. Dropout is the identity in evaluation mode and the heads call it
//! as such.
//!
//! Folding (eval-mode BatchNorm, ε = 1e-5 as `nn.BatchNorm2d`): with
//! s = γ / √(σ² + ε) per output channel, `BN(conv(x, w)) = conv(x, w') + b'`
//! where `w' = w · s` (per output channel) and `b' = β − μ · s`. The fold is
//! computed in f64 from the fp32 weights, then cast.
//!
//! Paths ([`InferOptions`]): fp32 or bf16 weights, laid out contiguous
//! (NCHW), channels-last (NHWC strides, which oneDNN takes without a
//! reorder of the activations) or as oneDNN's own blocked tensors
//! (`Layout::Mkldnn`: weights reordered once for the model's input size,
//! activations kept in oneDNN's format between layers; CPU only). Per call,
//! only the input image is converted (to the weights' dtype and layout),
//! and `layer4` (small) back to fp32 for the heads.

use crate::config::TcpConfig;
use crate::model::{DrivingOutput, HeadOutput, Tcp};
use crate::resnet::{BasicBlock, ResNet};
use crate::weights::TcpModel;
use crate::{Error, Result};
use tch::{Device, Kind, Tensor, nn};

/// `nn.BatchNorm2d`'s ε, as `bkd_nn::batch_norm2d` builds it.
pub const BN_EPS: f64 = 1e-5;

/// The perception's arithmetic precision (the heads always run in fp32).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// fp32 weights and activations.
    Float,
    /// bf16 weights and activations (fp32 accumulation inside oneDNN /
    /// cuDNN); uses AMX on CPUs that have it.
    BFloat16,
}

/// Memory layout of the perception's weights and activations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// NCHW contiguous, as the eager model.
    Contiguous,
    /// NCHW shape with NHWC strides (`weights::channels_last`).
    ChannelsLast,
    /// oneDNN blocked tensors (`to_mkldnn`, `mkldnn_reorder_conv2d_weight`,
    /// `mkldnn_convolution`); CPU only.
    Mkldnn,
}

/// Which inference path [`InferenceModel::new`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InferOptions {
    /// Perception precision.
    pub precision: Precision,
    /// Perception layout.
    pub layout: Layout,
    /// Device of the weights (inputs are moved there).
    pub device: Device,
}

impl InferOptions {
    /// fp32, contiguous, on `device`.
    pub fn fp32(device: Device) -> Self {
        InferOptions {
            precision: Precision::Float,
            layout: Layout::Contiguous,
            device,
        }
    }

    /// bf16, channels-last, on `device`.
    pub fn bf16_channels_last(device: Device) -> Self {
        InferOptions {
            precision: Precision::BFloat16,
            layout: Layout::ChannelsLast,
            device,
        }
    }

    /// The fastest path that stays accurate (errors in `docs/models.md`,
    /// "Inference path") for `device`: on CPUs with AMX-BF16 (`amx_bf16` in
    /// `/proc/cpuinfo`) bf16 in oneDNN's blocked layout (prepacked weights;
    /// the fastest row of `bkd bench models` there, `docs/models.md`,
    /// "Speed"), on CUDA bf16 channels-last (oneDNN is CPU-only), fp32
    /// channels-last otherwise.
    pub fn fastest(device: Device) -> Self {
        if device.is_cuda() {
            Self::bf16_channels_last(device)
        } else if cpu_has_amx_bf16() {
            InferOptions {
                precision: Precision::BFloat16,
                layout: Layout::Mkldnn,
                device,
            }
        } else {
            InferOptions {
                precision: Precision::Float,
                layout: Layout::ChannelsLast,
                device,
            }
        }
    }

    /// A short name for tables and logs: `folded-fp32`, `folded-fp32-cl`,
    /// `folded-bf16-cl`, `folded-bf16-mkldnn`, ….
    pub fn name(&self) -> String {
        let p = match self.precision {
            Precision::Float => "fp32",
            Precision::BFloat16 => "bf16",
        };
        let l = match self.layout {
            Layout::Contiguous => "",
            Layout::ChannelsLast => "-cl",
            Layout::Mkldnn => "-mkldnn",
        };
        format!("folded-{p}{l}")
    }

    fn kind(&self) -> Kind {
        match self.precision {
            Precision::Float => Kind::Float,
            Precision::BFloat16 => Kind::BFloat16,
        }
    }
}

/// Whether this CPU reports AMX-BF16 (Linux: the `amx_bf16` flag of
/// `/proc/cpuinfo`; false elsewhere or when the file cannot be read).
pub fn cpu_has_amx_bf16() -> bool {
    std::fs::read_to_string("/proc/cpuinfo")
        .map(|s| {
            s.lines()
                .filter(|l| l.starts_with("flags"))
                .any(|l| l.split_whitespace().any(|f| f == "amx_bf16"))
        })
        .unwrap_or(false)
}

/// One folded convolution: `conv(x, w') + b'`.
#[derive(Debug)]
struct FoldedConv {
    w: Tensor,
    b: Tensor,
    stride: i64,
    padding: i64,
    layout: Layout,
}

impl FoldedConv {
    /// Folds `bn` into `conv` (no bias) and converts the result to `o`.
    /// `input_hw` is the spatial size this conv sees at the model's input
    /// size (for the oneDNN weight reorder).
    fn new(
        conv: &nn::Conv2D,
        bn: &nn::BatchNorm,
        stride: i64,
        padding: i64,
        input_hw: (i64, i64),
        o: &InferOptions,
    ) -> Result<Self> {
        let d = (Kind::Double, Device::Cpu);
        let w = conv.ws.to_device(Device::Cpu).to_kind(Kind::Double);
        let c = w.size()[0];
        let gamma = match &bn.ws {
            Some(g) => g.to_device(Device::Cpu).to_kind(Kind::Double),
            None => Tensor::ones([c], d),
        };
        let beta = match &bn.bs {
            Some(b) => b.to_device(Device::Cpu).to_kind(Kind::Double),
            None => Tensor::zeros([c], d),
        };
        let mean = bn.running_mean.to_device(Device::Cpu).to_kind(Kind::Double);
        let var = bn.running_var.to_device(Device::Cpu).to_kind(Kind::Double);
        let scale = gamma / (var + BN_EPS).sqrt();
        let mut bias = beta - &mean * &scale;
        if let Some(cb) = &conv.bs {
            bias += cb.to_device(Device::Cpu).to_kind(Kind::Double) * &scale;
        }
        let w = w * scale.view([c, 1, 1, 1]);
        let kind = o.kind();
        let (w, b) = match o.layout {
            Layout::Contiguous => (
                w.to_kind(kind).to_device(o.device).contiguous(),
                bias.to_kind(kind).to_device(o.device),
            ),
            Layout::ChannelsLast => (
                crate::weights::channels_last(&w.to_kind(kind).to_device(o.device)),
                bias.to_kind(kind).to_device(o.device),
            ),
            Layout::Mkldnn => {
                if o.device != Device::Cpu {
                    return Err(Error::Input {
                        name: "layout",
                        reason: format!(
                            "the oneDNN (mkldnn) layout is CPU-only, not {:?}",
                            o.device
                        ),
                    });
                }
                let wm = w
                    .to_kind(Kind::Float)
                    .f_to_mkldnn(kind)?
                    .f_mkldnn_reorder_conv2d_weight(
                        [padding, padding],
                        [stride, stride],
                        [1, 1],
                        1,
                        Some([1, w.size()[1], input_hw.0, input_hw.1].as_slice()),
                    )?;
                (wm, bias.to_kind(Kind::Float).f_to_mkldnn(Kind::Float)?)
            }
        };
        Ok(FoldedConv {
            w,
            b,
            stride,
            padding,
            layout: o.layout,
        })
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let (s, p) = ([self.stride; 2], [self.padding; 2]);
        match self.layout {
            Layout::Mkldnn => x.mkldnn_convolution(&self.w, Some(&self.b), p, s, [1, 1], 1),
            _ => x.conv2d(&self.w, Some(&self.b), s, p, [1, 1], 1),
        }
    }

    /// Output spatial size for input `hw` (PyTorch's formula, dilation 1).
    fn out_hw(&self, hw: (i64, i64), k: i64) -> (i64, i64) {
        let f = |n: i64| (n + 2 * self.padding - k) / self.stride + 1;
        (f(hw.0), f(hw.1))
    }
}

/// A BasicBlock with both BatchNorms (and the shortcut's) folded.
#[derive(Debug)]
struct FoldedBlock {
    conv1: FoldedConv,
    conv2: FoldedConv,
    downsample: Option<FoldedConv>,
}

impl FoldedBlock {
    fn new(b: &BasicBlock, hw: (i64, i64), o: &InferOptions) -> Result<(Self, (i64, i64))> {
        let conv1 = FoldedConv::new(&b.conv1, &b.bn1, b.stride, 1, hw, o)?;
        let hw2 = conv1.out_hw(hw, 3);
        let conv2 = FoldedConv::new(&b.conv2, &b.bn2, 1, 1, hw2, o)?;
        let downsample = match &b.downsample {
            Some((c, bn)) => Some(FoldedConv::new(c, bn, b.stride, 0, hw, o)?),
            None => None,
        };
        Ok((
            FoldedBlock {
                conv1,
                conv2,
                downsample,
            },
            hw2,
        ))
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let mut y = self.conv1.forward(x);
        let _ = y.relu_();
        let mut y = self.conv2.forward(&y);
        match &self.downsample {
            Some(d) => y += d.forward(x),
            None => y += x,
        }
        let _ = y.relu_();
        y
    }
}

/// Everything [`InferenceModel::forward`] returns: the heads' outputs (all
/// fp32) and the two perception outputs they read.
#[derive(Debug)]
pub struct InferOutput {
    /// The heads' outputs (predictions and head taps), fp32.
    pub heads: HeadOutput,
    /// Perception `fc` output, B×fc_dim, fp32.
    pub feature_emb: Tensor,
    /// `layer4` (`cnn_feature`), B×8w×gh×gw, fp32 contiguous.
    pub layer4: Tensor,
}

/// A trained TCP prepared for inference (see the module docs).
#[derive(Debug)]
pub struct InferenceModel {
    opts: InferOptions,
    stem: FoldedConv,
    stages: Vec<Vec<FoldedBlock>>,
    /// fp32 store of the heads (and the perception `fc`); the perception's
    /// convolution and BatchNorm variables are emptied after folding.
    _vs: nn::VarStore,
    tcp: Tcp,
}

impl InferenceModel {
    /// Builds the path `opts` from `model`'s variables (read, not changed),
    /// as if the model were in evaluation mode: BatchNorm running
    /// statistics are folded in. Fails with [`Error::Input`] naming
    /// `layout` for the oneDNN layout on a non-CPU device, and with
    /// [`Error::Torch`] if libtorch refuses a conversion.
    pub fn new(model: &TcpModel, opts: InferOptions) -> Result<Self> {
        Self::from_vars(&model.vs, model.model.config(), opts)
    }

    /// As [`InferenceModel::new`] from a store whose keys are `cfg`'s
    /// (e.g. a [`crate::FrozenTcp`]'s `vars()`).
    pub fn from_vars(src: &nn::VarStore, cfg: &TcpConfig, opts: InferOptions) -> Result<Self> {
        let mut vs = nn::VarStore::new(opts.device);
        let tcp = Tcp::new(vs.root(), cfg)?;
        vs.copy(src)?;
        vs.freeze();
        let (stem, stages) = tch::no_grad(|| fold_resnet(&tcp.perception, cfg, &opts))?;
        // The folded copies replace the perception's own convolutions and
        // BatchNorms: free them (the fc stays, the heads read it).
        tch::no_grad(|| {
            for (k, mut v) in vs.variables() {
                if k.starts_with("perception.") && !k.starts_with("perception.fc.") {
                    v.set_data(&Tensor::empty([0], (Kind::Float, opts.device)));
                }
            }
        });
        Ok(InferenceModel {
            opts,
            stem,
            stages,
            _vs: vs,
            tcp,
        })
    }

    /// The options this path was built with.
    pub fn options(&self) -> InferOptions {
        self.opts
    }

    /// The architecture.
    pub fn config(&self) -> &TcpConfig {
        self.tcp.config()
    }

    /// The image (B×3×H×W, ImageNet-normalised, any float dtype / device)
    /// in the perception's dtype, layout and device: the one per-call
    /// conversion (a single copy for channels-last).
    fn prepare(&self, image: &Tensor) -> Tensor {
        let kind = self.opts.kind();
        let x = image.to_device(self.opts.device);
        match self.opts.layout {
            Layout::Contiguous => {
                if x.kind() == kind {
                    x.contiguous()
                } else {
                    x.to_kind(kind).contiguous()
                }
            }
            Layout::ChannelsLast => {
                let s = x.size();
                let out = Tensor::empty([s[0], s[2], s[3], s[1]], (kind, self.opts.device));
                let mut o2 = out.shallow_clone();
                o2.copy_(&x.permute([0, 2, 3, 1]));
                out.permute([0, 3, 1, 2])
            }
            Layout::Mkldnn => x
                .to_kind(Kind::Float)
                .contiguous()
                .f_to_mkldnn(kind)
                .expect("to_mkldnn of a dense CPU float tensor"),
        }
    }

    /// Perception with a callback after each stage (for profiles): `stem`,
    /// `layer{s}.{i}`, `pool+fc`. Returns `(feature_emb, layer4)`, fp32.
    fn perception(&self, image: &Tensor, mark: &mut dyn FnMut(&str, &Tensor)) -> (Tensor, Tensor) {
        let x = self.prepare(image);
        let mut y = self.stem.forward(&x);
        let _ = y.relu_();
        let mut y = y.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        mark("stem", &y);
        for (s, st) in self.stages.iter().enumerate() {
            for (i, b) in st.iter().enumerate() {
                y = b.forward(&y);
                mark(&format!("layer{}.{i}", s + 1), &y);
            }
        }
        let l4 = if self.opts.layout == Layout::Mkldnn {
            y.to_dense(None, false)
        } else {
            y
        };
        let l4 = l4.to_kind(Kind::Float).contiguous();
        let fe = l4
            .adaptive_avg_pool2d([1, 1])
            .flatten(1, -1)
            .apply(&self.tcp.perception.fc);
        mark("pool+fc", &fe);
        (fe, l4)
    }

    /// The full pass (every output of the eval-mode model, fp32). Inputs
    /// as [`Tcp::forward_t`]: `image` B×3×H×W, `state` B×9,
    /// `target_point` B×2 (metres), any float dtype; moved to the device.
    /// Shapes are checked first ([`Tcp::check_inputs`]: an
    /// [`Error::Input`] naming the input).
    pub fn forward(
        &self,
        image: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
    ) -> Result<InferOutput> {
        self.tcp.check_inputs(image, state, target_point)?;
        Ok(tch::no_grad(|| {
            let (fe, l4) = self.perception(image, &mut |_, _| {});
            let (s, t) = self.small_inputs(state, target_point);
            let heads = self.tcp.heads_t(&fe, &l4, &s, &t, false);
            InferOutput {
                heads,
                feature_emb: fe,
                layer4: l4,
            }
        }))
    }

    /// Only what a driving agent reads (waypoints, current action logits):
    /// perception and the heads of [`Tcp::driving_heads_t`]. Inputs and
    /// errors as [`InferenceModel::forward`].
    pub fn drive(
        &self,
        image: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
    ) -> Result<DrivingOutput> {
        self.drive_marked(image, state, target_point, &mut |_, _| {})
    }

    /// [`InferenceModel::drive`] calling `mark(stage, output)` after each
    /// perception stage (`stem`, `layer1.0`, …, `pool+fc`) and after the
    /// heads (`heads`), so a caller can time stages (on CUDA, synchronise in
    /// `mark`). Results are the same as `drive`'s.
    pub fn drive_marked(
        &self,
        image: &Tensor,
        state: &Tensor,
        target_point: &Tensor,
        mark: &mut dyn FnMut(&str, &Tensor),
    ) -> Result<DrivingOutput> {
        self.tcp.check_inputs(image, state, target_point)?;
        Ok(tch::no_grad(|| {
            let (fe, l4) = self.perception(image, mark);
            let (s, t) = self.small_inputs(state, target_point);
            let d = self.tcp.driving_heads_t(&fe, &l4, &s, &t);
            mark("heads", &d.action_index);
            d
        }))
    }

    fn small_inputs(&self, state: &Tensor, tp: &Tensor) -> (Tensor, Tensor) {
        let f = |t: &Tensor| t.to_device(self.opts.device).to_kind(Kind::Float);
        (f(state), f(tp))
    }
}

type Folded = (FoldedConv, Vec<Vec<FoldedBlock>>);

fn fold_resnet(r: &ResNet, cfg: &TcpConfig, o: &InferOptions) -> Result<Folded> {
    let hw = (cfg.image_height, cfg.image_width);
    let stem = FoldedConv::new(&r.conv1, &r.bn1, 2, 3, hw, o)?;
    let hw = stem.out_hw(hw, 7);
    // max-pool 3×3, stride 2, padding 1.
    let mut hw = ((hw.0 + 2 - 3) / 2 + 1, (hw.1 + 2 - 3) / 2 + 1);
    let mut stages = Vec::new();
    for st in &r.stages {
        let mut blocks = Vec::new();
        for b in st {
            let (fb, hw2) = FoldedBlock::new(b, hw, o)?;
            hw = hw2;
            blocks.push(fb);
        }
        stages.push(blocks);
    }
    Ok((stem, stages))
}

#[cfg(test)]
#[path = "infer_tests.rs"]
mod tests;
