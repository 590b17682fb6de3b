//! `bkd export`: the hand-off of trained weights to PyTorch and to a
//! Bench2Drive agent in CARLA (`docs/carla.md`, "The exported folder").
//!
//! `bkd export --model P --weights W --out DIR` loads `W` strictly into
//! preset `P` at the chosen image size, then writes into `DIR`:
//!
//! - `model.safetensors`: every tensor under the PyTorch reference's
//!   state-dict keys (`scripts/tcp_reference.py`), plus the BatchNorm
//!   `num_batches_tracked` counters PyTorch expects (int64 scalars, 0), so
//!   that `TCP.load_state_dict(..., strict=True)` accepts it; float32;
//! - `config.json` ([`ExportConfig`]): preset, architecture, image size and
//!   preprocessing, normalisation, input/output layout, controller
//!   constants, fusion mode and post-process, SHA-256 of the weights;
//! - `model.pt` (unless `--no-torchscript`): TorchScript traced by
//!   `scripts/export_torchscript.py` with the installed torch, reloaded
//!   here with `tch::CModule` and compared with this crate's eval forward
//!   (what `bkd predict` computes) on a seeded batch: the max relative error
//!   (max |Δ| / max(max |ref|, 1), per output) must be ≤ 1e-4, and is
//!   recorded in `config.json`.

use crate::models::PresetArg;
use anyhow::{Context, Result, bail};
use bkd_core::checkpoint::{self, StorageDtype};
use bkd_tcp::TcpConfig;
use bkd_tcp::controller::ControllerConfig;
use bkd_tcp::fusion::{AgentLimits, FusionMode, PostProcess};
use bkd_tcp::weights::TcpModel;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use tch::{Device, IValue, Kind, Tensor};

/// Version tag of the folder layout, `config.json`'s `format`.
pub const FORMAT: &str = "bkd-export/1";

/// Largest accepted relative error of `model.pt` against the Rust model.
pub const MAX_REL_ERROR: f64 = 1e-4;

/// Arguments of `bkd export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model preset.
    #[arg(long, value_enum)]
    pub model: PresetArg,
    /// Weights (safetensors, reference key names; loaded strictly).
    #[arg(long)]
    pub weights: PathBuf,
    /// Output folder (created if missing; its three files are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Input image height the weights were trained at (default: the
    /// preset's, 256).
    #[arg(long)]
    pub height: Option<i64>,
    /// Input image width (default: the preset's, 900).
    #[arg(long)]
    pub width: Option<i64>,
    /// Fusion mode the agent should use: only_traj, only_ctrl or merge.
    #[arg(long, default_value = "only_traj")]
    pub fusion: String,
    /// Weight of the trajectory branch in `merge`.
    #[arg(long, default_value_t = 0.5)]
    pub alpha: f32,
    /// After fusion: bench2drive (the agent's limits and zero first
    /// frame) or none.
    #[arg(long, default_value = "bench2drive")]
    pub post: String,
    /// Do not make model.pt (no Python / torch needed).
    #[arg(long)]
    pub no_torchscript: bool,
}

/// The image the model takes and how a camera frame becomes it
/// (`docs/data.md`, "The camera image").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageSpec {
    /// Input height, px.
    pub height: i64,
    /// Input width, px.
    pub width: i64,
    /// Cameras joined left to right.
    pub cameras: Vec<String>,
    /// Column ranges `[start, end)` cropped from each 1600-px-wide camera
    /// before joining (front_left, front, front_right).
    pub crop_columns_1600: Vec<[usize; 2]>,
    /// The resize of the joined image to height × width.
    pub resize: String,
    /// Layout of the `image` input.
    pub layout: String,
}

/// `x_c = (v / 255 − mean_c) / std_c` per RGB channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalisation {
    /// Per-channel mean of v/255 (RGB).
    pub mean: [f32; 3],
    /// Per-channel std (RGB).
    pub std: [f32; 3],
}

/// The fusion of the two branches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusionSpec {
    /// only_traj, only_ctrl or merge.
    pub mode: FusionMode,
    /// Weight of the trajectory branch in `merge`.
    pub alpha: f32,
}

/// What follows fusion ([`PostProcess`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PostSpec {
    /// `none` or `bench2drive`.
    pub name: String,
    /// The Bench2Drive agent's limits and warm-up (absent for `none`).
    pub limits: Option<AgentLimits>,
}

impl From<PostProcess> for PostSpec {
    fn from(p: PostProcess) -> Self {
        PostSpec {
            name: p.name().to_string(),
            limits: match p {
                PostProcess::None => None,
                PostProcess::Bench2Drive(l) => Some(l),
            },
        }
    }
}

/// The weights file and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightsSpec {
    /// File name in the folder (`model.safetensors`).
    pub file: String,
    /// SHA-256 (hex) of that file.
    pub sha256: String,
    /// The `--weights` given to `bkd export`.
    pub source: String,
    /// SHA-256 (hex) of the source file.
    pub source_sha256: String,
}

/// `model.pt` and its check against the Rust model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TorchScriptSpec {
    /// File name in the folder (`model.pt`).
    pub file: String,
    /// torch version that traced it.
    pub torch: String,
    /// Device it was traced on, the one it runs on (`cpu`).
    pub device: String,
    /// Max relative error vs the Rust eval forward on a seeded batch of 2.
    pub max_rel_error_vs_rust: f64,
}

/// `config.json` of an exported folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportConfig {
    /// [`FORMAT`].
    pub format: String,
    /// Preset name (`tcp-5.4m`, ...).
    pub preset: String,
    /// The full architecture (input size included).
    pub architecture: TcpConfig,
    /// The image input and its preprocessing.
    pub image: ImageSpec,
    /// ImageNet normalisation.
    pub normalisation: Normalisation,
    /// The three inputs, in call order, with their meaning.
    pub inputs: Vec<[String; 2]>,
    /// Output names in the order of `model.pt`'s tuple.
    pub outputs: Vec<String>,
    /// Trajectory controller constants.
    pub controller: ControllerConfig,
    /// The control branch's discrete actions, index → [throttle, steer,
    /// brake, reverse (0/1)] (`bkd_tcp::actions::ACTION_TABLE`).
    pub action_table: Vec<[f32; 4]>,
    /// Fusion mode and α.
    pub fusion: FusionSpec,
    /// After fusion.
    pub post_process: PostSpec,
    /// The weights.
    pub weights: WeightsSpec,
    /// `model.pt`, absent with `--no-torchscript`.
    pub torchscript: Option<TorchScriptSpec>,
}

/// Runs `bkd export`. Refused before anything is written: an unknown fusion
/// mode or post-process, an invalid image size, weights that do not load
/// strictly into the preset at that size (bkd-tcp's error: every key, or
/// both image sizes). A failed TorchScript step (no Python / torch, a trace
/// error, a mismatch with the Rust model) is an error naming the cause;
/// the other two files are then already written.
pub fn run(a: Args) -> Result<()> {
    let mode: FusionMode = a.fusion.parse().context("--fusion")?;
    let post: PostProcess = a.post.parse().context("--post")?;
    if !(0.0..=1.0).contains(&a.alpha) {
        bail!("--alpha {}: must be in [0, 1]", a.alpha);
    }
    let preset = a.model.0;
    let base = preset.config();
    let cfg = base.with_input(
        a.height.unwrap_or(base.image_height),
        a.width.unwrap_or(base.image_width),
    );
    cfg.validate().context("--height / --width")?;
    let m = TcpModel::load(&cfg, Device::Cpu, &a.weights).with_context(|| {
        format!(
            "--weights for {preset} at {}×{} (give --height/--width if trained at another size)",
            cfg.image_height, cfg.image_width
        )
    })?;
    if a.out.is_file() {
        bail!("--out {}: is a file, not a folder", a.out.display());
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot create the folder", a.out.display()))?;

    let st = a.out.join("model.safetensors");
    checkpoint::save_tensors(&state_dict(&m), &st, StorageDtype::F32)?;
    let mut config = ExportConfig {
        format: FORMAT.to_string(),
        preset: preset.name().to_string(),
        architecture: cfg.clone(),
        image: ImageSpec {
            height: cfg.image_height,
            width: cfg.image_width,
            cameras: bkd_data::image::CAMERAS
                .iter()
                .map(|s| s.to_string())
                .collect(),
            crop_columns_1600: bkd_data::image::crop_columns(1600)
                .iter()
                .map(|&(s, e)| [s, e])
                .collect(),
            resize: "bilinear, align_corners=False, antialias=False (PyTorch F.interpolate) of the joined u8 image"
                .to_string(),
            layout: "float32 B×3×H×W, RGB".to_string(),
        },
        normalisation: Normalisation {
            mean: bkd_data::image::IMAGENET_MEAN,
            std: bkd_data::image::IMAGENET_STD,
        },
        inputs: vec![
            [
                "image".into(),
                "B×3×H×W, (v/255 − mean)/std".into(),
            ],
            [
                "state".into(),
                "B×9: [speed m/s ÷ 12, target_x m (forward), target_y m (right), one-hot(command − 1) over 6 RoadOptions, VOID → LANEFOLLOW]".into(),
            ],
            [
                "target_point".into(),
                "B×2: ego-frame target point, m (= state[1:3])".into(),
            ],
        ],
        outputs: OUTPUT_NAMES.iter().map(|s| s.to_string()).collect(),
        controller: ControllerConfig::default(),
        action_table: bkd_tcp::actions::ACTION_TABLE
            .iter()
            .map(|a| [a.throttle, a.steer, a.brake, f32::from(u8::from(a.reverse))])
            .collect(),
        fusion: FusionSpec {
            mode,
            alpha: a.alpha,
        },
        post_process: post.into(),
        weights: WeightsSpec {
            file: "model.safetensors".into(),
            sha256: sha256_file(&st)?,
            source: a.weights.display().to_string(),
            source_sha256: sha256_file(&a.weights)?,
        },
        torchscript: None,
    };
    let json_path = a.out.join("config.json");
    // Remove a model.pt of an earlier export so the folder never pairs it
    // with these weights.
    let pt = a.out.join("model.pt");
    if pt.exists() {
        std::fs::remove_file(&pt).with_context(|| format!("removing old {}", pt.display()))?;
    }
    write_json(&json_path, &config)?;
    if !a.no_torchscript {
        let ts = torchscript(&m, &json_path, &st, &pt).with_context(|| {
            format!(
                "model.pt could not be made ({} and config.json are written; \
                 rerun with --no-torchscript to skip model.pt)",
                st.display()
            )
        })?;
        config.torchscript = Some(ts);
        write_json(&json_path, &config)?;
    }
    println!(
        "{preset} at {}×{}: {} → {}{}",
        cfg.image_height,
        cfg.image_width,
        a.weights.display(),
        a.out.display(),
        match &config.torchscript {
            Some(t) => format!(
                " (model.pt max rel. error vs Rust {:.1e})",
                t.max_rel_error_vs_rust
            ),
            None => " (no model.pt)".to_string(),
        }
    );
    Ok(())
}

/// Output names of the TCP forward, in `model.pt`'s tuple order.
pub const OUTPUT_NAMES: [&str; 9] = [
    "pred_wp",
    "pred_speed",
    "pred_value_traj",
    "pred_value_ctrl",
    "pred_features_traj",
    "pred_features_ctrl",
    "action_index",
    "future_action_index",
    "future_feature",
];

/// The model's tensors under PyTorch's state-dict keys, sorted, with a
/// `num_batches_tracked` (int64 scalar 0) beside every BatchNorm's
/// `running_mean` — the buffer PyTorch's strict load requires and this
/// crate does not keep.
pub fn state_dict(m: &TcpModel) -> Vec<(String, Tensor)> {
    let mut named: Vec<(String, Tensor)> = m.vs.variables().into_iter().collect();
    let counters: Vec<(String, Tensor)> = named
        .iter()
        .filter_map(|(k, _)| k.strip_suffix(".running_mean"))
        .map(|p| {
            (
                format!("{p}.{}", checkpoint::IGNORED_SUFFIX),
                Tensor::from(0i64),
            )
        })
        .collect();
    named.extend(counters);
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named
}

/// Seeded example inputs at the model's size: (image B×3×H×W, state B×9,
/// target_point B×2).
pub fn example_inputs(cfg: &TcpConfig, batch: i64, seed: i64) -> (Tensor, Tensor, Tensor) {
    tch::manual_seed(seed);
    let opts = (Kind::Float, Device::Cpu);
    let image = Tensor::randn([batch, 3, cfg.image_height, cfg.image_width], opts);
    let state = Tensor::zeros([batch, 9], opts);
    for b in 0..batch {
        let _ = state.get(b).get(0).fill_(0.1 + 0.3 * b as f64);
        let _ = state.get(b).get(1).fill_(6.0 + 2.0 * b as f64);
        let _ = state.get(b).get(2).fill_(-1.5 + b as f64);
        let _ = state.get(b).get(3 + (b % 6)).fill_(1.0);
    }
    let tp = state.narrow(1, 1, 2).copy();
    (image, state, tp)
}

/// Runs a TorchScript TCP (`model.pt`) on the three inputs; its outputs in
/// [`OUTPUT_NAMES`] order.
pub fn run_torchscript(
    module: &tch::CModule,
    image: &Tensor,
    state: &Tensor,
    tp: &Tensor,
) -> Result<Vec<Tensor>> {
    let out = tch::no_grad(|| {
        module.forward_is(&[
            IValue::Tensor(image.shallow_clone()),
            IValue::Tensor(state.shallow_clone()),
            IValue::Tensor(tp.shallow_clone()),
        ])
    })?;
    let IValue::Tuple(items) = out else {
        bail!("model.pt returned {out:?}, not a tuple");
    };
    if items.len() != OUTPUT_NAMES.len() {
        bail!(
            "model.pt returned {} outputs, expected {}",
            items.len(),
            OUTPUT_NAMES.len()
        );
    }
    items
        .into_iter()
        .zip(OUTPUT_NAMES)
        .map(|(v, name)| match v {
            IValue::Tensor(t) => Ok(t),
            other => bail!("model.pt output '{name}' is {other:?}, not a tensor"),
        })
        .collect()
}

/// Max over outputs of max |got − want| / max(max |want|, 1); errors on a
/// shape mismatch (naming the output).
pub fn max_rel_error(got: &[Tensor], want: &[(&str, &Tensor)]) -> Result<f64> {
    let mut worst = 0f64;
    for (g, (name, w)) in got.iter().zip(want) {
        if g.size() != w.size() {
            bail!(
                "output '{name}': shape {:?}, expected {:?}",
                g.size(),
                w.size()
            );
        }
        let scale = w.abs().max().double_value(&[]).max(1.0);
        let diff = (g.to_kind(Kind::Float) - *w).abs().max().double_value(&[]);
        if !diff.is_finite() {
            bail!("output '{name}': non-finite difference");
        }
        worst = worst.max(diff / scale);
    }
    Ok(worst)
}

fn torchscript(m: &TcpModel, config: &Path, weights: &Path, pt: &Path) -> Result<TorchScriptSpec> {
    let script = script()?;
    let out = crate::python::python_command()
        .arg(&script)
        .arg("--config")
        .arg(config)
        .arg("--weights")
        .arg(weights)
        .arg("--out")
        .arg(pt)
        .output()
        .context("cannot run python3 (set BKD_PYTHON to a Python with torch)")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(6).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!(
            "{} failed ({}):\n{}",
            script.display(),
            out.status,
            tail.join("\n")
        );
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("{}: unreadable report on stdout", script.display()))?;
    let torch = report["torch"].as_str().unwrap_or("unknown").to_string();
    let device = report["device"].as_str().unwrap_or("cpu").to_string();
    let mut module = tch::CModule::load(pt).with_context(|| format!("loading {}", pt.display()))?;
    module.set_eval();
    let (image, state, tp) = example_inputs(m.model.config(), 2, 17);
    let want = tch::no_grad(|| m.model.forward_t(&image, &state, &tp, false));
    let got = run_torchscript(&module, &image, &state, &tp)
        .with_context(|| format!("running {}", pt.display()))?;
    let err = max_rel_error(&got, &want.predictions())
        .with_context(|| format!("{} vs the Rust model", pt.display()))?;
    if err > MAX_REL_ERROR {
        let _ = std::fs::remove_file(pt);
        bail!(
            "{}: max relative error {err:e} vs the Rust model exceeds {MAX_REL_ERROR:e} (removed)",
            pt.display()
        );
    }
    Ok(TorchScriptSpec {
        file: "model.pt".into(),
        torch,
        device,
        max_rel_error_vs_rust: err,
    })
}

fn script() -> Result<PathBuf> {
    // From the checkout root, else relative to this crate's sources.
    let here = Path::new("scripts/export_torchscript.py");
    let p = if here.exists() {
        here.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/export_torchscript.py")
    };
    if !p.exists() {
        bail!("scripts/export_torchscript.py not found (run from the bucketkd-rs checkout)");
    }
    Ok(p)
}

/// SHA-256 (lower-case hex) of a file.
pub fn sha256_file(p: &Path) -> Result<String> {
    let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn write_json(p: &Path, v: &ExportConfig) -> Result<()> {
    Ok(bkd_core::atomic::write(
        p,
        (serde_json::to_string_pretty(v)? + "\n").as_bytes(),
    )?)
}
