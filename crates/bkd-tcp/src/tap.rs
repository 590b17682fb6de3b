//! The model's inputs as one value ([`TcpInput`], defined in [`crate::input`]), the named feature taps a
//! distillation module can read ([`Tap`]), with each tap's shape computed
//! from the [`TcpConfig`] alone (no dummy forward), and the view of a
//! [`TcpOutput`] that the task loss takes ([`TcpOutput::task_outputs`]).

use crate::config::TcpConfig;
use crate::loss::TaskOutputs;
use crate::model::TcpOutput;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use tch::Tensor;

pub use crate::input::TcpInput;

/// A named intermediate feature of TCP that distillation can tap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tap {
    /// Stem output after the max-pool: `w × ⌈H/4⌉ × ⌈W/4⌉`.
    Stem,
    /// `layer1`: `w × ⌈H/4⌉ × ⌈W/4⌉`.
    Layer1,
    /// `layer2`: `2w × ⌈H/8⌉ × ⌈W/8⌉` (BucketKD's M1 tap).
    Layer2,
    /// `layer3`: `4w × ⌈H/16⌉ × ⌈W/16⌉`.
    Layer3,
    /// `layer4` (`cnn_feature`): `8w × ⌈H/32⌉ × ⌈W/32⌉`.
    Layer4,
    /// The perception `fc` output: `fc_dim`.
    FeatureEmb,
    /// Trajectory-branch joint feature: `hidden_dim`.
    JTraj,
    /// Control-branch joint feature: `hidden_dim`.
    JCtrl,
}

impl Tap {
    /// Every tap, in forward order.
    pub const ALL: [Tap; 8] = [
        Tap::Stem,
        Tap::Layer1,
        Tap::Layer2,
        Tap::Layer3,
        Tap::Layer4,
        Tap::FeatureEmb,
        Tap::JTraj,
        Tap::JCtrl,
    ];

    /// The config name (`stem`, `layer1`, …, `feature_emb`, `j_traj`, `j_ctrl`).
    pub fn name(self) -> &'static str {
        match self {
            Tap::Stem => "stem",
            Tap::Layer1 => "layer1",
            Tap::Layer2 => "layer2",
            Tap::Layer3 => "layer3",
            Tap::Layer4 => "layer4",
            Tap::FeatureEmb => "feature_emb",
            Tap::JTraj => "j_traj",
            Tap::JCtrl => "j_ctrl",
        }
    }

    /// The tap's shape for one sample (without the batch dimension),
    /// computed from the architecture and image size: every stride-2 layer
    /// (the 7×7 stem conv, the max-pool, each stage's first 3×3 conv) maps
    /// a side `s` to `⌈s/2⌉`, as in PyTorch.
    pub fn shape(self, cfg: &TcpConfig) -> Vec<i64> {
        let half = |s: i64| (s + 1) / 2;
        let (h4, w4) = (half(half(cfg.image_height)), half(half(cfg.image_width)));
        let map = |stage: u32| {
            let (mut h, mut w) = (h4, w4);
            for _ in 1..stage {
                h = half(h);
                w = half(w);
            }
            vec![cfg.resnet_width << stage.saturating_sub(1), h, w]
        };
        match self {
            Tap::Stem => vec![cfg.resnet_width, h4, w4],
            Tap::Layer1 => map(1),
            Tap::Layer2 => map(2),
            Tap::Layer3 => map(3),
            Tap::Layer4 => map(4),
            Tap::FeatureEmb => vec![cfg.fc_dim],
            Tap::JTraj | Tap::JCtrl => vec![cfg.hidden_dim],
        }
    }

    /// The tap's shape for a batch of `b`: `[b, …shape]`.
    pub fn batch_shape(self, cfg: &TcpConfig, b: i64) -> Vec<i64> {
        let mut s = vec![b];
        s.extend(self.shape(cfg));
        s
    }

    /// The tapped tensor of one pass.
    pub fn get(self, out: &TcpOutput) -> &Tensor {
        match self {
            Tap::Stem => &out.stem,
            Tap::Layer1 => &out.layer1,
            Tap::Layer2 => &out.layer2,
            Tap::Layer3 => &out.layer3,
            Tap::Layer4 => &out.layer4,
            Tap::FeatureEmb => &out.feature_emb,
            Tap::JTraj => &out.j_traj,
            Tap::JCtrl => &out.j_ctrl,
        }
    }
}

impl fmt::Display for Tap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Tap {
    type Err = crate::Error;

    fn from_str(s: &str) -> crate::Result<Self> {
        Tap::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| crate::Error::Input {
                name: "tap",
                reason: format!(
                    "unknown tap {s:?}; expected one of {:?}",
                    Tap::ALL.map(Tap::name)
                ),
            })
    }
}

impl TcpOutput {
    /// The outputs the TCP task loss reads, by its field names.
    pub fn task_outputs(&self) -> TaskOutputs<'_> {
        TaskOutputs {
            pred_wp: &self.pred_wp,
            pred_speed: &self.pred_speed,
            value_traj: &self.pred_value_traj,
            value_ctrl: &self.pred_value_ctrl,
            features_traj: &self.pred_features_traj,
            features_ctrl: &self.pred_features_ctrl,
            action_logits: &self.action_index,
            future_action_logits: &self.future_action_index,
            future_features: &self.future_feature,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;
    use crate::weights::TcpModel;
    use tch::{Device, Kind};

    #[test]
    fn tap_shapes_match_a_forward() {
        // Odd sizes exercise the ceil rounding (900 = the reference width).
        for (preset, h, w) in [(Preset::Tcp5m, 64, 224), (Preset::Tcp10m, 70, 100)] {
            let cfg = preset.config().with_input(h, w);
            let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
            let x = TcpInput {
                image: Tensor::randn([2, 3, h, w], (Kind::Float, Device::Cpu)),
                state: Tensor::zeros([2, 9], (Kind::Float, Device::Cpu)),
                target_point: Tensor::zeros([2, 2], (Kind::Float, Device::Cpu)),
            };
            assert_eq!(x.len(), 2);
            let out = tch::no_grad(|| m.model.forward(&x, false));
            for tap in Tap::ALL {
                assert_eq!(
                    tap.get(&out).size(),
                    tap.batch_shape(&cfg, 2),
                    "{preset:?} {tap} at {h}x{w}"
                );
                assert_eq!(tap.name().parse::<Tap>().unwrap(), tap);
            }
        }
        // The reference input: layer2 of 256×900 is 32×113.
        assert_eq!(Tap::Layer2.shape(&Preset::Tcp26m.config()), [128, 32, 113]);
        assert_eq!(Tap::Layer4.shape(&Preset::Tcp26m.config()), [512, 8, 29]);
        assert!("layer9".parse::<Tap>().is_err());
    }
}
