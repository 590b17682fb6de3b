//! The variational information-bottleneck module of M1 (BPFD;
//! docs/method.md, "Information bottleneck"; the
//! paper's Eq. (2), after Alemi et al.'s deep VIB).
//!
//! - Input X: a tapped backbone map B×C×H×W, averaged over channels and
//!   flattened to B×(H·W) ([`tap_features`]), so teacher and student give
//!   the same size whatever their widths; their taps must have the same H×W
//!   ([`tap_size`] fails otherwise).
//! - Encoder `encoder.{0,2,4}`: X → 512 → 512 → 2·256 with LeakyReLU
//!   between; the first 256 outputs are μ, the last 256 give
//!   σ = softplus(raw − 5).
//! - z = μ + σ·ε with ε ~ N(0, I) in training mode; z = μ in evaluation.
//! - Decoder `decoder.{0,2,4}`: 256 → 512 → 512 → Σ classes with LeakyReLU
//!   between; split into one logit group per planning state.
//!
//! Training (method.md): the module learns from `L_IB`
//! (`crate::loss::vib_loss`) on the *detached* teacher features;
//! z^S is the same encoder on the student's features, and `L_z` must move
//! the student only. [`InformationBottleneck::encode_student`] runs the
//! encoder with detached parameters, so no gradient from `L_z` reaches the
//! IB; [`InformationBottleneck::forward_pair`] does the whole step's IB part
//! the right way round.

use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use crate::spec::PlanningStates;
use crate::{Error, Result};

/// Widths of the IB module. Defaults are docs/method.md's ("Information bottleneck"); `input_dim` and
/// `group_sizes` come from the tap and the planning states
/// ([`IbConfig::for_taps`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IbConfig {
    /// Width of X = H·W of the tapped map (e.g. 32×113 = 3616 for the
    /// `layer2` map of a 256×900 image).
    pub input_dim: i64,
    /// Classes per planning state (the decoder's logit groups).
    pub group_sizes: Vec<i64>,
    /// Encoder hidden widths (default `[512, 512]`).
    #[serde(default = "default_hidden")]
    pub encoder_hidden: Vec<i64>,
    /// Latent size D of μ, σ and z (default 256).
    #[serde(default = "default_latent")]
    pub latent_dim: i64,
    /// Decoder hidden widths (default `[512, 512]`).
    #[serde(default = "default_hidden")]
    pub decoder_hidden: Vec<i64>,
    /// σ = softplus(raw − sigma_offset) (default 5: σ starts small, ≈ 0.0067).
    #[serde(default = "default_sigma_offset")]
    pub sigma_offset: f64,
    /// Negative slope of the LeakyReLUs (default 0.01, PyTorch's default).
    #[serde(default = "default_slope")]
    pub leaky_slope: f64,
}

fn default_hidden() -> Vec<i64> {
    vec![512, 512]
}
fn default_latent() -> i64 {
    256
}
fn default_sigma_offset() -> f64 {
    5.0
}
fn default_slope() -> f64 {
    0.01
}

impl IbConfig {
    /// Default widths for this input width and these logit groups.
    pub fn new(input_dim: i64, group_sizes: Vec<i64>) -> Self {
        Self {
            input_dim,
            group_sizes,
            encoder_hidden: default_hidden(),
            latent_dim: default_latent(),
            decoder_hidden: default_hidden(),
            sigma_offset: default_sigma_offset(),
            leaky_slope: default_slope(),
        }
    }

    /// Default widths for the given tap shapes (B×C×H×W, e.g. the shapes of
    /// one forward pass of each model) and planning states; fails when the
    /// taps differ in H×W.
    pub fn for_taps(teacher: &[i64], student: &[i64], states: &PlanningStates) -> Result<Self> {
        Ok(Self::new(tap_size(teacher, student)?, states.group_sizes()))
    }

    /// Check every width and value.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, detail: String| Error::BadIbConfig { field, detail };
        if self.input_dim < 1 {
            return Err(bad(
                "input_dim",
                format!("must be >= 1, got {}", self.input_dim),
            ));
        }
        if self.group_sizes.is_empty() || self.group_sizes.iter().any(|&k| k < 2) {
            return Err(bad(
                "group_sizes",
                format!(
                    "need at least one group, each >= 2 classes; got {:?}",
                    self.group_sizes
                ),
            ));
        }
        if self.latent_dim < 1 {
            return Err(bad(
                "latent_dim",
                format!("must be >= 1, got {}", self.latent_dim),
            ));
        }
        for (field, h) in [
            ("encoder_hidden", &self.encoder_hidden),
            ("decoder_hidden", &self.decoder_hidden),
        ] {
            if h.iter().any(|&w| w < 1) {
                return Err(bad(field, format!("widths must be >= 1, got {h:?}")));
            }
        }
        if !self.sigma_offset.is_finite() {
            return Err(bad(
                "sigma_offset",
                format!("must be finite, got {}", self.sigma_offset),
            ));
        }
        if !(0.0..1.0).contains(&self.leaky_slope) {
            return Err(bad(
                "leaky_slope",
                format!("must be in [0, 1), got {}", self.leaky_slope),
            ));
        }
        Ok(())
    }
}

/// The tap adapter: a B×C×H×W map → its channel mean, flattened, B×(H·W).
/// `which` (`teacher` / `student`) names the tap in the error.
pub fn tap_features(map: &Tensor, which: &'static str) -> Result<Tensor> {
    let s = map.size();
    if s.len() != 4 {
        return Err(Error::BadTap { which, shape: s });
    }
    Ok(map.f_mean_dim(1, false, map.kind())?.f_flatten(1, -1)?)
}

/// H·W shared by a teacher and a student tap (B×C×H×W each; B and C may
/// differ); [`Error::TapMismatch`] if their H×W differ.
pub fn tap_size(teacher: &[i64], student: &[i64]) -> Result<i64> {
    if teacher.len() != 4 {
        return Err(Error::BadTap {
            which: "teacher",
            shape: teacher.to_vec(),
        });
    }
    if student.len() != 4 {
        return Err(Error::BadTap {
            which: "student",
            shape: student.to_vec(),
        });
    }
    if teacher[2..] != student[2..] {
        return Err(Error::TapMismatch {
            teacher: teacher.to_vec(),
            student: student.to_vec(),
        });
    }
    Ok(teacher[2] * teacher[3])
}

/// The encoder's posterior for a batch: each B×D.
#[derive(Debug)]
pub struct IbEncoding {
    /// Mean μ.
    pub mu: Tensor,
    /// Standard deviation σ = softplus(raw − 5) > 0.
    pub sigma: Tensor,
    /// The code: μ + σ·ε in training mode, μ in evaluation mode.
    pub z: Tensor,
}

/// Everything the module produces for one batch.
#[derive(Debug)]
pub struct IbOutput {
    /// Mean μ, B×D.
    pub mu: Tensor,
    /// Standard deviation σ, B×D.
    pub sigma: Tensor,
    /// Code z, B×D (sampled in training, μ in evaluation).
    pub z: Tensor,
    /// One B×K_m logit tensor per planning state, in state order.
    pub logits: Vec<Tensor>,
}

/// Teacher and student sides of one distillation step
/// ([`InformationBottleneck::forward_pair`]).
#[derive(Debug)]
pub struct IbPair {
    /// The module on the detached teacher features: feed `mu`, `sigma`,
    /// `logits` to `vib_loss`, and `z` as z^T to `l_z`.
    pub teacher: IbOutput,
    /// The encoder (detached parameters) on the student features: `z` is z^S.
    pub student: IbEncoding,
}

/// The variational IB module (see the module header).
#[derive(Debug)]
pub struct InformationBottleneck {
    encoder: Vec<nn::Linear>,
    decoder: Vec<nn::Linear>,
    cfg: IbConfig,
}

fn mlp(p: &nn::Path, input: i64, hidden: &[i64], output: i64) -> Vec<nn::Linear> {
    let mut widths = vec![input];
    widths.extend_from_slice(hidden);
    widths.push(output);
    widths
        .windows(2)
        .enumerate()
        // Sequential indices of Linear, LeakyReLU, Linear, …: 0, 2, 4, …
        // PyTorch's default nn.Linear initialisation (the project's layer kit).
        .map(|(i, w)| bkd_nn::linear(p / (2 * i).to_string(), w[0], w[1]))
        .collect()
}

impl InformationBottleneck {
    /// Build the module on `p` (its device is the module's). Variables:
    /// `encoder.{0,2,4}.{weight,bias}`, `decoder.{0,2,4}.{weight,bias}`.
    pub fn new(p: nn::Path, cfg: &IbConfig) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.latent_dim;
        let encoder = mlp(&(&p / "encoder"), cfg.input_dim, &cfg.encoder_hidden, 2 * d);
        let total: i64 = cfg.group_sizes.iter().sum();
        let decoder = mlp(&(&p / "decoder"), d, &cfg.decoder_hidden, total);
        Ok(Self {
            encoder,
            decoder,
            cfg: cfg.clone(),
        })
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &IbConfig {
        &self.cfg
    }

    fn check_input(&self, x: &Tensor) -> Result<()> {
        let s = x.size();
        if s.len() != 2 || s[1] != self.cfg.input_dim {
            return Err(Error::IbInput {
                expected: self.cfg.input_dim,
                shape: s,
            });
        }
        Ok(())
    }

    fn run_mlp(&self, layers: &[nn::Linear], x: &Tensor, detach_params: bool) -> Tensor {
        let mut h = x.shallow_clone();
        for (i, l) in layers.iter().enumerate() {
            h = if detach_params {
                let b = l.bs.as_ref().map(Tensor::detach);
                h.linear(&l.ws.detach(), b.as_ref())
            } else {
                h.linear(&l.ws, l.bs.as_ref())
            };
            if i + 1 < layers.len() {
                h = h.maximum(&(&h * self.cfg.leaky_slope));
            }
        }
        h
    }

    fn encode_impl(&self, x: &Tensor, train: bool, detach_params: bool) -> Result<IbEncoding> {
        self.check_input(x)?;
        let raw = self.run_mlp(&self.encoder, x, detach_params);
        let d = self.cfg.latent_dim;
        let mu = raw.narrow(1, 0, d);
        let sigma = (raw.narrow(1, d, d) - self.cfg.sigma_offset).softplus();
        let z = if train {
            &mu + &sigma * sigma.randn_like()
        } else {
            mu.shallow_clone()
        };
        Ok(IbEncoding { mu, sigma, z })
    }

    /// Encode X (B×input_dim): μ, σ and z (sampled when `train`).
    pub fn encode(&self, x: &Tensor, train: bool) -> Result<IbEncoding> {
        self.encode_impl(x, train, false)
    }

    /// The same encoder on the student's X, with its parameters detached:
    /// gradients of anything computed from the result (`L_z`) reach `x`
    /// (the student) but never the IB's weights.
    pub fn encode_student(&self, x: &Tensor, train: bool) -> Result<IbEncoding> {
        self.encode_impl(x, train, true)
    }

    /// Decode z (B×D) into one logit group per planning state.
    pub fn decode(&self, z: &Tensor) -> Vec<Tensor> {
        let logits = self.run_mlp(&self.decoder, z, false);
        logits.split_with_sizes(&self.cfg.group_sizes, 1)
    }

    /// Encode and decode X (B×input_dim).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<IbOutput> {
        let IbEncoding { mu, sigma, z } = self.encode(x, train)?;
        let logits = self.decode(&z);
        Ok(IbOutput {
            mu,
            sigma,
            z,
            logits,
        })
    }

    /// The IB part of one distillation step from the two tapped maps
    /// (B×C×H×W each): adapts both taps (checking H×W agree and match
    /// `input_dim`), runs the module on the **detached** teacher features
    /// and [`encode_student`](Self::encode_student) on the student's.
    pub fn forward_pair(
        &self,
        teacher_map: &Tensor,
        student_map: &Tensor,
        train: bool,
    ) -> Result<IbPair> {
        tap_size(&teacher_map.size(), &student_map.size())?;
        let xt = tap_features(&teacher_map.detach(), "teacher")?;
        let xs = tap_features(student_map, "student")?;
        Ok(IbPair {
            teacher: self.forward_t(&xt, train)?,
            student: self.encode_student(&xs, train)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::{IB_BETA, l_z, vib_loss};
    use tch::{Device, Kind, nn::OptimizerConfig};

    fn small_cfg(input: i64, groups: Vec<i64>) -> IbConfig {
        IbConfig {
            encoder_hidden: vec![16, 16],
            latent_dim: 8,
            decoder_hidden: vec![16],
            ..IbConfig::new(input, groups)
        }
    }

    #[test]
    fn default_widths_and_variable_names() {
        let vs = nn::VarStore::new(Device::Cpu);
        let states = PlanningStates::bucketkd();
        let cfg = IbConfig::for_taps(&[2, 128, 32, 113], &[2, 64, 32, 113], &states).unwrap();
        assert_eq!(cfg.input_dim, 32 * 113);
        let ib = InformationBottleneck::new(vs.root() / "ib", &cfg).unwrap();
        let mut names: Vec<(String, Vec<i64>)> = vs
            .variables()
            .into_iter()
            .map(|(k, v)| (k, v.size()))
            .collect();
        names.sort();
        let want = [
            ("ib.decoder.0.bias", vec![512]),
            ("ib.decoder.0.weight", vec![512, 256]),
            ("ib.decoder.2.bias", vec![512]),
            ("ib.decoder.2.weight", vec![512, 512]),
            ("ib.decoder.4.bias", vec![26]),
            ("ib.decoder.4.weight", vec![26, 512]),
            ("ib.encoder.0.bias", vec![512]),
            ("ib.encoder.0.weight", vec![512, 3616]),
            ("ib.encoder.2.bias", vec![512]),
            ("ib.encoder.2.weight", vec![512, 512]),
            ("ib.encoder.4.bias", vec![512]),
            ("ib.encoder.4.weight", vec![512, 512]),
        ];
        let want: Vec<(String, Vec<i64>)> = want
            .iter()
            .map(|(k, s)| (k.to_string(), s.clone()))
            .collect();
        assert_eq!(names, want);
        assert_eq!(ib.config().latent_dim, 256);
    }

    #[test]
    fn shapes_sigma_and_eval_mode() {
        let vs = nn::VarStore::new(Device::Cpu);
        let ib = InformationBottleneck::new(vs.root(), &small_cfg(12, vec![4, 3, 2])).unwrap();
        let map = Tensor::randn([5, 7, 3, 4], tch::kind::FLOAT_CPU);
        let x = tap_features(&map, "teacher").unwrap();
        assert_eq!(x.size(), vec![5, 12]);
        // Channel mean: element (b, h·4 + w) = mean_c map[b, c, h, w].
        let want = map
            .get(1)
            .select(1, 2)
            .select(1, 3)
            .mean(Kind::Float)
            .double_value(&[]);
        assert!((x.double_value(&[1, 11]) - want).abs() < 1e-6);
        let out = ib.forward_t(&x, true).unwrap();
        assert_eq!(out.mu.size(), vec![5, 8]);
        assert_eq!(out.sigma.size(), vec![5, 8]);
        assert_eq!(out.z.size(), vec![5, 8]);
        let sizes: Vec<Vec<i64>> = out.logits.iter().map(Tensor::size).collect();
        assert_eq!(sizes, vec![vec![5, 4], vec![5, 3], vec![5, 2]]);
        assert!(out.sigma.min().double_value(&[]) > 0.0);
        // Training samples z ≠ μ; evaluation gives z = μ exactly.
        assert!((&out.z - &out.mu).abs().max().double_value(&[]) > 0.0);
        let ev = ib.forward_t(&x, false).unwrap();
        assert_eq!((&ev.z - &ev.mu).abs().max().double_value(&[]), 0.0);
        // Wrong width and wrong rank are errors, not panics.
        assert!(matches!(
            ib.forward_t(&Tensor::zeros([5, 11], tch::kind::FLOAT_CPU), false),
            Err(Error::IbInput { .. })
        ));
        assert!(matches!(
            tap_features(&x, "student"),
            Err(Error::BadTap { .. })
        ));
    }

    #[test]
    fn tap_size_mismatch_is_a_clear_error() {
        let e = tap_size(&[2, 128, 32, 113], &[2, 64, 16, 57]).unwrap_err();
        assert!(matches!(e, Error::TapMismatch { .. }));
        assert!(e.to_string().contains("[2, 64, 16, 57]"), "{e}");
        assert!(matches!(
            tap_size(&[2, 128, 32], &[2, 64, 32, 113]),
            Err(Error::BadTap {
                which: "teacher",
                ..
            })
        ));
        assert_eq!(tap_size(&[2, 128, 8, 29], &[4, 64, 8, 29]).unwrap(), 232);
        let vs = nn::VarStore::new(Device::Cpu);
        let ib = InformationBottleneck::new(vs.root(), &small_cfg(12, vec![2])).unwrap();
        let t = Tensor::zeros([1, 4, 3, 4], tch::kind::FLOAT_CPU);
        let s = Tensor::zeros([1, 4, 4, 3], tch::kind::FLOAT_CPU);
        assert!(matches!(
            ib.forward_pair(&t, &s, false),
            Err(Error::TapMismatch { .. })
        ));
        assert!(IbConfig::new(0, vec![2]).validate().is_err());
        assert!(IbConfig::new(4, vec![1]).validate().is_err());
    }

    #[test]
    fn l_z_moves_the_student_only_and_l_ib_the_module_only() {
        let vs = nn::VarStore::new(Device::Cpu);
        let ib = InformationBottleneck::new(vs.root(), &small_cfg(12, vec![3, 2])).unwrap();
        // "Teacher" and "student" maps, both leaves that would take gradient.
        let tmap = Tensor::randn([4, 6, 3, 4], tch::kind::FLOAT_CPU).set_requires_grad(true);
        let smap = Tensor::randn([4, 5, 3, 4], tch::kind::FLOAT_CPU).set_requires_grad(true);
        let pair = ib.forward_pair(&tmap, &smap, true).unwrap();

        let lz = l_z(&pair.teacher.z, &pair.student.z).unwrap();
        lz.backward();
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(
                !g.defined() || g.abs().sum(Kind::Float).double_value(&[]) == 0.0,
                "{name} got gradient from L_z"
            );
        }
        assert!(!tmap.grad().defined(), "teacher map got gradient");
        let gs = smap.grad();
        assert!(gs.defined() && gs.abs().sum(Kind::Float).double_value(&[]) > 0.0);

        // L_IB trains the module and never the teacher.
        let labels = Tensor::from_slice(&[0i64, 1, 2, 0, 1, 1, 0, 1]).view([4, 2]);
        let t = &pair.teacher;
        let lib = vib_loss(&t.mu, &t.sigma, &t.logits, &labels, IB_BETA).unwrap();
        lib.total.backward();
        let enc0 = vs.variables()["encoder.0.weight"].grad();
        assert!(enc0.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        assert!(!tmap.grad().defined());
    }

    #[test]
    fn ib_learns_labels_on_a_toy_problem() {
        // State 0's class is the sign of X's first entry: a few Adam steps of
        // L_IB must lower its cross-entropy well below chance (1 bit).
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let ib = InformationBottleneck::new(vs.root(), &small_cfg(4, vec![2])).unwrap();
        let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
        let x = Tensor::randn([64, 4], tch::kind::FLOAT_CPU);
        let y = x.select(1, 0).gt(0.0).to_kind(Kind::Int64).view([64, 1]);
        let mut last = f64::INFINITY;
        for _ in 0..150 {
            let out = ib.forward_t(&x, true).unwrap();
            let l = vib_loss(&out.mu, &out.sigma, &out.logits, &y, IB_BETA).unwrap();
            opt.backward_step(&l.total);
            last = l.ce_bits[0].double_value(&[]);
        }
        assert!(last < 0.3, "CE stayed at {last} bits");
    }
}
