//! TCP configuration and the four model-zoo presets (`docs/models.md`;
//! the students are derived as PlanKD does: a smaller ResNet and hidden widths
//! divided by a ratio, keeping the head structure and key scheme).
//!
//! | preset | backbone | heads (m / join / hidden) | parameters at 256×900 |
//! |---|---|---|---|
//! | `tcp-26.6m` | ResNet-34, width 64 | 128 / 512 / 256 | 26,593,444 |
//! | `tcp-16.6m` | ResNet-18, width 64 | 128 / 512 / 256 | 16,485,284 |
//! | `tcp-10.3m` | ResNet-10, width 64 | 128 / 512 / 256 | 10,214,564 |
//! | `tcp-5.4m`  | ResNet-18, width 32, fc 256 | 96 / 384 / 192 (÷4/3) | 5,361,084 |
//!
//! The 1536-d feature heads ([`FEATURE_DIM`]), the 39 actions
//! ([`crate::actions::NUM_ACTIONS`]) and the 9-d state are fixed by the data.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// Length of the expert feature the feature heads regress (Bench2Drive's
/// Think2Drive expert); fixed by the data.
pub const FEATURE_DIM: i64 = bkd_core::tcp_io::FEATURE_DIM as i64;

/// Total stride of the ResNet (stem 4 × three stride-2 stages).
pub const BACKBONE_STRIDE: i64 = 32;

/// Architecture of one TCP model. Every field has a default: the 26.6M
/// teacher at 256×900 (`TcpConfig::default() == TcpConfig::teacher_26m()`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TcpConfig {
    /// BasicBlocks per ResNet stage `layer1..layer4`. Default `[3, 4, 6, 3]`
    /// (ResNet-34); `[2, 2, 2, 2]` is ResNet-18, `[1, 1, 1, 1]` ResNet-10.
    pub resnet_blocks: [i64; 4],
    /// Channels of the stem and `layer1`; stage `s` has `width · 2^s`.
    /// Default 64 (torchvision). `layer4` has `8 · width` channels.
    pub resnet_width: i64,
    /// Output size of the perception's `fc` (`feature_emb`). Default 1000.
    pub fc_dim: i64,
    /// Width of the `measurements` MLP (`m`). Default 128.
    pub measurement_dim: i64,
    /// Hidden width of `join_traj`, `join_ctrl` and `merge`. Default 512.
    pub join_dim: i64,
    /// Width of `j_traj`, `j_ctrl`, both GRU hidden states and the branch
    /// MLPs. Default 256.
    pub hidden_dim: i64,
    /// Number of future steps (waypoints and future actions). Default 4.
    pub pred_len: i64,
    /// Dropout probability in the speed, value and policy heads. Default 0.5.
    pub dropout: f64,
    /// Input image height in pixels. Default 256.
    pub image_height: i64,
    /// Input image width in pixels. Default 900 (three cameras joined).
    pub image_width: i64,
}

impl Default for TcpConfig {
    fn default() -> Self {
        Self::teacher_26m()
    }
}

impl TcpConfig {
    /// The Bench2Drive TCP teacher: ResNet-34, 26,593,444 parameters.
    pub fn teacher_26m() -> Self {
        TcpConfig {
            resnet_blocks: [3, 4, 6, 3],
            resnet_width: 64,
            fc_dim: 1000,
            measurement_dim: 128,
            join_dim: 512,
            hidden_dim: 256,
            pred_len: 4,
            dropout: 0.5,
            image_height: 256,
            image_width: 900,
        }
    }

    /// Student on ResNet-18, teacher heads: 16,485,284 parameters.
    pub fn student_16m() -> Self {
        TcpConfig {
            resnet_blocks: [2, 2, 2, 2],
            ..Self::teacher_26m()
        }
    }

    /// Student on ResNet-10 (one BasicBlock a stage), teacher heads:
    /// 10,214,564 parameters.
    pub fn student_10m() -> Self {
        TcpConfig {
            resnet_blocks: [1, 1, 1, 1],
            ..Self::teacher_26m()
        }
    }

    /// Student on a ResNet-18 of width 32 (half of torchvision's; every
    /// channel count a multiple of 16, oneDNN's AVX-512 block) with an fc
    /// of 256 and every hidden width of the heads divided by 4/3:
    /// 5,361,084 parameters (`models/tcp-5.4m.toml` has the derivation).
    pub fn student_5m() -> Self {
        TcpConfig {
            resnet_blocks: [2, 2, 2, 2],
            resnet_width: 32,
            fc_dim: 256,
            measurement_dim: 96,
            join_dim: 384,
            hidden_dim: 192,
            ..Self::teacher_26m()
        }
    }

    /// Channels of the `layer4` map (`cnn_feature`).
    pub fn layer4_channels(&self) -> i64 {
        self.resnet_width * 8
    }

    /// The attention grid (rows, columns): the `layer4` map's size. Every
    /// stride-2 layer maps a side `s` to `ceil(s / 2)`, so it is
    /// `ceil(side / 32)`: 8×29 at 256×900.
    pub fn attention_grid(&self) -> (i64, i64) {
        let c = |s: i64| (s + BACKBONE_STRIDE - 1) / BACKBONE_STRIDE;
        (c(self.image_height), c(self.image_width))
    }

    /// Same architecture at another input size.
    pub fn with_input(&self, height: i64, width: i64) -> Self {
        TcpConfig {
            image_height: height,
            image_width: width,
            ..self.clone()
        }
    }

    /// Checks every field; the error names the field.
    ///
    /// Input sides must be at least 32 px. A multiple of 32 gives an
    /// exactly strided map; the reference's 900-px width (not a multiple)
    /// is accepted too, its grid being `ceil(900 / 32) = 29` as in PyTorch.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, reason: String| Err(Error::Config { field, reason });
        if let Some(b) = self.resnet_blocks.iter().find(|b| **b < 1) {
            return bad(
                "resnet_blocks",
                format!("every stage needs ≥ 1 block, got {b}"),
            );
        }
        for (field, v) in [
            ("resnet_width", self.resnet_width),
            ("fc_dim", self.fc_dim),
            ("measurement_dim", self.measurement_dim),
            ("join_dim", self.join_dim),
            ("hidden_dim", self.hidden_dim),
            ("pred_len", self.pred_len),
        ] {
            if v < 1 {
                return bad(field, format!("must be ≥ 1, got {v}"));
            }
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(
                "dropout",
                format!("must be in [0, 1), got {}", self.dropout),
            );
        }
        for (field, v) in [
            ("image_height", self.image_height),
            ("image_width", self.image_width),
        ] {
            if v < BACKBONE_STRIDE {
                return bad(
                    field,
                    format!("must be ≥ {BACKBONE_STRIDE} px (the ResNet stride), got {v}"),
                );
            }
            if v > 16384 {
                return bad(field, format!("must be ≤ 16384 px, got {v}"));
            }
        }
        Ok(())
    }

    /// Parses a TOML file holding a `TcpConfig` (unknown fields rejected).
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let cfg: TcpConfig = bkd_core::read_toml(path)?;
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The four named model-zoo presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Preset {
    /// `tcp-26.6m`: the Bench2Drive TCP teacher (ResNet-34).
    #[serde(rename = "tcp-26.6m")]
    Tcp26m,
    /// `tcp-16.6m`: ResNet-18 student.
    #[serde(rename = "tcp-16.6m")]
    Tcp16m,
    /// `tcp-10.3m`: ResNet-10 student.
    #[serde(rename = "tcp-10.3m")]
    Tcp10m,
    /// `tcp-5.4m`: narrow ResNet-18 student with ÷4 heads.
    #[serde(rename = "tcp-5.4m")]
    Tcp5m,
}

impl Preset {
    /// All presets, largest first.
    pub const ALL: [Preset; 4] = [
        Preset::Tcp26m,
        Preset::Tcp16m,
        Preset::Tcp10m,
        Preset::Tcp5m,
    ];

    /// The preset's name, e.g. `tcp-26.6m`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tcp26m => "tcp-26.6m",
            Preset::Tcp16m => "tcp-16.6m",
            Preset::Tcp10m => "tcp-10.3m",
            Preset::Tcp5m => "tcp-5.4m",
        }
    }

    /// The nominal size in parameters (the name's number).
    pub fn nominal_parameters(self) -> i64 {
        match self {
            Preset::Tcp26m => 26_600_000,
            Preset::Tcp16m => 16_600_000,
            Preset::Tcp10m => 10_300_000,
            Preset::Tcp5m => 5_400_000,
        }
    }

    /// A short description of the backbone, e.g. `ResNet-34 (w64)`.
    pub fn backbone(self) -> &'static str {
        match self {
            Preset::Tcp26m => "ResNet-34 (w64)",
            Preset::Tcp16m => "ResNet-18 (w64)",
            Preset::Tcp10m => "ResNet-10 (w64)",
            Preset::Tcp5m => "ResNet-18 (w32, fc 256), heads ÷4/3",
        }
    }

    /// The preset's configuration at 256×900.
    pub fn config(self) -> TcpConfig {
        match self {
            Preset::Tcp26m => TcpConfig::teacher_26m(),
            Preset::Tcp16m => TcpConfig::student_16m(),
            Preset::Tcp10m => TcpConfig::student_10m(),
            Preset::Tcp5m => TcpConfig::student_5m(),
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let t = s.trim().to_ascii_lowercase();
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == t)
            .ok_or_else(|| Error::UnknownPreset(s.into()))
    }
}

/// A model-zoo entry as written in `models/<preset>.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// The preset name.
    pub name: Preset,
    /// One-line description of the architecture.
    pub architecture: String,
    /// Exact trainable-parameter count at the config's input size.
    pub parameters: i64,
    /// How the student was derived from the teacher (widths, ratio, count).
    pub derivation: String,
    /// Where weights for it come from.
    pub weights: String,
    /// The full configuration.
    pub config: TcpConfig,
}

impl ModelCard {
    /// Parses a model card TOML (unknown fields rejected, the error names
    /// the file and field).
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let card: ModelCard = bkd_core::read_toml(path)?;
        card.config.validate()?;
        Ok(card)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_follows_input() {
        assert_eq!(TcpConfig::default().attention_grid(), (8, 29));
        assert_eq!(
            TcpConfig::default().with_input(64, 128).attention_grid(),
            (2, 4)
        );
    }

    #[test]
    fn validation_names_field() {
        let e = TcpConfig::default()
            .with_input(16, 900)
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("image_height"), "{e}");
        let e = TcpConfig {
            dropout: 1.5,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("dropout"), "{e}");
        let e = TcpConfig {
            resnet_blocks: [1, 0, 1, 1],
            ..Default::default()
        }
        .validate();
        assert!(e.unwrap_err().to_string().contains("resnet_blocks"));
    }

    #[test]
    fn presets_parse_and_serde() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
            p.config().validate().unwrap();
        }
        assert!("tcp-1m".parse::<Preset>().is_err());
        let t = toml::to_string(&TcpConfig::student_5m()).unwrap();
        assert_eq!(
            toml::from_str::<TcpConfig>(&t).unwrap(),
            TcpConfig::student_5m()
        );
        assert!(toml::from_str::<TcpConfig>("hidden = 3").is_err());
        let c: TcpConfig = toml::from_str("resnet_blocks = [2, 2, 2, 2]").unwrap();
        assert_eq!(c, TcpConfig::student_16m());
    }
}
