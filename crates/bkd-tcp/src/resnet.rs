//! TCP's `perception`: a torchvision-layout ResNet of BasicBlocks
//! (docs/models.md, "State-dict keys and shapes"; He et al. 2016). Keys:
//! `conv1`, `bn1`, `layer{1..4}.{i}.{conv1,bn1,conv2,bn2}`,
//! `layer{2..4}.0.downsample.{0,1}`, `fc`; convolutions have no bias.
//! Returns the `fc` output (`feature_emb`) and every stage's map.

use tch::{Tensor, nn, nn::ModuleT};

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    // torchvision: kaiming_normal_(mode="fan_out", nonlinearity="relu").
    bkd_nn::conv2d_torchvision(p, bkd_nn::ConvSpec::no_bias(i, o, k, stride, padding))
}

fn bn(p: nn::Path, c: i64) -> bkd_nn::BatchNorm2d {
    bkd_nn::batch_norm2d(p, c)
}

/// torchvision's `BasicBlock`: two 3×3 convs with BatchNorm, identity or
/// `downsample` (1×1 conv + BN) shortcut.
#[derive(Debug)]
pub struct BasicBlock {
    pub(crate) conv1: nn::Conv2D,
    pub(crate) bn1: bkd_nn::BatchNorm2d,
    pub(crate) conv2: nn::Conv2D,
    pub(crate) bn2: bkd_nn::BatchNorm2d,
    pub(crate) downsample: Option<(nn::Conv2D, bkd_nn::BatchNorm2d)>,
    /// Stride of `conv1` and of the `downsample` conv (1 or 2).
    pub(crate) stride: i64,
}

impl BasicBlock {
    fn new(p: nn::Path, i: i64, o: i64, stride: i64) -> Self {
        let downsample = (stride != 1 || i != o).then(|| {
            (
                conv(&p / "downsample" / 0, i, o, 1, stride, 0),
                bn(&p / "downsample" / 1, o),
            )
        });
        BasicBlock {
            conv1: conv(&p / "conv1", i, o, 3, stride, 1),
            bn1: bn(&p / "bn1", o),
            conv2: conv(&p / "conv2", o, o, 3, 1, 1),
            bn2: bn(&p / "bn2", o),
            downsample,
            stride,
        }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let y = x.apply(&self.conv1).apply_t(&self.bn1, train).relu();
        let y = y.apply(&self.conv2).apply_t(&self.bn2, train);
        let s = match &self.downsample {
            Some((c, b)) => x.apply(c).apply_t(b, train),
            None => x.shallow_clone(),
        };
        (y + s).relu()
    }
}

/// Every tap of one perception pass.
#[derive(Debug)]
pub struct ResNetOutput {
    /// After conv1 → bn1 → ReLU → max-pool: B×w×H/4×W/4.
    pub stem: Tensor,
    /// `layer1..layer4` outputs; `layers[3]` is TCP's `cnn_feature`
    /// (B×8w×ceil(H/32)×ceil(W/32)).
    pub layers: [Tensor; 4],
    /// `fc(avgpool(layer4))`: B×fc_dim (`feature_emb`).
    pub fc: Tensor,
}

/// A ResNet of BasicBlocks with torchvision key names.
#[derive(Debug)]
pub struct ResNet {
    pub(crate) conv1: nn::Conv2D,
    pub(crate) bn1: bkd_nn::BatchNorm2d,
    pub(crate) stages: Vec<Vec<BasicBlock>>,
    pub(crate) fc: nn::Linear,
}

impl ResNet {
    /// `blocks[s]` BasicBlocks in stage `s`, width `w · 2^s`, a `fc` of
    /// `fc_dim` outputs.
    pub fn new(p: nn::Path, blocks: [i64; 4], width: i64, fc_dim: i64) -> Self {
        let mut cin = width;
        let stages = blocks
            .iter()
            .enumerate()
            .map(|(s, &n)| {
                let c = width << s;
                let sp = &p / format!("layer{}", s + 1);
                (0..n)
                    .map(|i| {
                        let stride = if s > 0 && i == 0 { 2 } else { 1 };
                        let b = BasicBlock::new(&sp / i, cin, c, stride);
                        cin = c;
                        b
                    })
                    .collect()
            })
            .collect();
        ResNet {
            conv1: conv(&p / "conv1", 3, width, 7, 2, 3),
            bn1: bn(&p / "bn1", width),
            stages,
            fc: crate::layers::linear(&p / "fc", width * 8, fc_dim),
        }
    }

    /// The pass on a B×3×H×W image; BatchNorm uses batch statistics (and
    /// updates its running ones) only when `train`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> ResNetOutput {
        let stem = x
            .apply(&self.conv1)
            .apply_t(&self.bn1, train)
            .relu()
            .max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        let mut y = stem.shallow_clone();
        let layers: Vec<Tensor> = self
            .stages
            .iter()
            .map(|st| {
                for b in st {
                    y = b.forward_t(&y, train);
                }
                y.shallow_clone()
            })
            .collect();
        let fc = layers[3]
            .adaptive_avg_pool2d([1, 1])
            .flatten(1, -1)
            .apply(&self.fc);
        let layers: [Tensor; 4] = layers.try_into().expect("four stages");
        ResNetOutput { stem, layers, fc }
    }
}

impl ModuleT for ResNet {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        ResNet::forward_t(self, xs, train).fc
    }
}
