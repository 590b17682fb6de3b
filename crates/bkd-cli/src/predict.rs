//! `bkd predict`: one eval-mode TCP forward on tensors read from a
//! safetensors file, outputs written with the reference's names (for parity
//! checks against PyTorch; `docs/models.md`, "Bad input" for what is refused).

use crate::models::PresetArg;
use anyhow::{Context, Result, bail};
use bkd_core::checkpoint::{self, StorageDtype};
use bkd_tcp::weights::TcpModel;
use std::collections::HashMap;
use std::path::PathBuf;
use tch::Tensor;

/// Arguments of `bkd predict`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model preset.
    #[arg(long, value_enum)]
    pub model: PresetArg,
    /// Weights (safetensors, reference key names; loaded strictly).
    #[arg(long)]
    pub weights: PathBuf,
    /// Inputs: `image` B×3×H×W (ImageNet-normalised), `state` B×9,
    /// `target_point` B×2. The input size H×W is taken from `image`.
    #[arg(long)]
    pub inputs: PathBuf,
    /// Output safetensors: pred_wp, pred_speed, pred_value_traj,
    /// pred_value_ctrl, pred_features_traj, pred_features_ctrl,
    /// action_index, future_action_index, future_feature (float32).
    #[arg(long)]
    pub out: PathBuf,
    /// cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

/// Runs `bkd predict`. Refused, before any output is written: a missing
/// `--out` folder, a malformed inputs or weights file, inputs of the wrong
/// shape or with NaN / infinite values (the tensor named), weights made for
/// another image size (both sizes named), bad weight values.
pub fn run(a: Args) -> Result<()> {
    let device = crate::device::parse_device(&a.device)?;
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        bail!(
            "--out {}: folder '{}' does not exist",
            a.out.display(),
            dir.display()
        );
    }
    let mut inputs: HashMap<String, Tensor> =
        checkpoint::read_tensors(&a.inputs)?.into_iter().collect();
    let mut take = |name: &str| {
        inputs.remove(name).with_context(|| {
            format!(
                "{}: no tensor '{name}' (need image, state, target_point)",
                a.inputs.display()
            )
        })
    };
    let (image, state, tp) = (take("image")?, take("state")?, take("target_point")?);
    let size = image.size();
    if size.len() != 4 {
        bail!(
            "{}: 'image' must be B×3×H×W, got {size:?}",
            a.inputs.display()
        );
    }
    let cfg = a.model.0.config().with_input(size[2], size[3]);
    let m = TcpModel::load(&cfg, device, &a.weights).with_context(|| {
        format!(
            "--weights for {} with the {}×{} image of {}",
            a.model.0,
            size[2],
            size[3],
            a.inputs.display()
        )
    })?;
    m.model
        .check_inputs(&image, &state, &tp)
        .with_context(|| a.inputs.display().to_string())?;
    for (name, t) in [("image", &image), ("state", &state), ("target_point", &tp)] {
        bkd_tcp::checks::check_finite(name, t).with_context(|| a.inputs.display().to_string())?;
    }
    let (image, state, tp) = (
        image.to_device(device),
        state.to_device(device),
        tp.to_device(device),
    );
    let out = tch::no_grad(|| m.model.forward_t(&image, &state, &tp, false));
    let named: Vec<(String, Tensor)> = out
        .predictions()
        .into_iter()
        .map(|(k, t)| (k.to_string(), t.shallow_clone()))
        .collect();
    checkpoint::save_tensors(&named, &a.out, StorageDtype::F32)?;
    println!(
        "{}: {} at {}×{} on {device:?}, batch {} → {}",
        a.model.0,
        a.weights.display(),
        size[2],
        size[3],
        size[0],
        a.out.display()
    );
    Ok(())
}
