//! A training run folder as an evaluation's input ([`from_run`]): the
//! model's architecture and reader settings from `RUN/config.toml`, the
//! held-out clips from `RUN/run.json` (`val_clips`: the clips training
//! validated on, never trained on), and the weights of the best checkpoint
//! (lowest validation loss), else of the newest complete checkpoint, else
//! the final `RUN/model.safetensors` (run folder layout: [`bkd_distill::train`]).

use std::path::{Path, PathBuf};

use bkd_data::DataConfig;
use bkd_tcp::TcpConfig;
use tch::Device;

use bkd_distill::config::RunConfig;
use bkd_distill::state;
use bkd_distill::train::files;

use crate::{Error, EvalRequest, OpenLoopSpec, Result};

/// What an evaluation takes from a run folder.
#[derive(Debug, Clone, PartialEq)]
pub struct RunModel {
    /// The run folder.
    pub run: PathBuf,
    /// A label: the folder's name and the variant, e.g. `student (bucketkd)`.
    pub name: String,
    /// The trained model's architecture.
    pub config: TcpConfig,
    /// The run's reader settings.
    pub data: DataConfig,
    /// The run's validation batch size.
    pub batch_size: usize,
    /// The run's data root (`run.json`'s `data`).
    pub data_root: PathBuf,
    /// The weights chosen.
    pub weights: PathBuf,
    /// Which weights: `best checkpoint (step N)`, `last checkpoint (step N)`
    /// or `final model`.
    pub weights_from: String,
    /// The held-out clips (`run.json`'s `val_clips`; may be empty when the
    /// run held none out).
    pub val_clips: Vec<PathBuf>,
}

fn input(path: &Path, detail: impl Into<String>) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        detail: detail.into(),
    }
}

/// Reads a run folder (see the module docs). Errors name the file: a
/// folder without `config.toml` or `run.json`, a `run.json` without
/// `val_clips`, no weights at all.
pub fn from_run(run: &Path) -> Result<RunModel> {
    if !run.is_dir() {
        return Err(input(run, "run folder not found"));
    }
    let cfg_path = run.join(files::CONFIG);
    if !cfg_path.is_file() {
        return Err(input(
            &cfg_path,
            "not found: not a run folder of `bkd train` / `bkd distill`",
        ));
    }
    let cfg = RunConfig::load(&cfg_path, &[])?;
    let rec_path = run.join(files::RUN);
    let text = std::fs::read_to_string(&rec_path).map_err(|e| Error::io(&rec_path, e))?;
    let rec: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| input(&rec_path, format!("not JSON: {e}")))?;
    let val_clips: Vec<PathBuf> = serde_json::from_value(rec["val_clips"].clone())
        .map_err(|e| input(&rec_path, format!("field 'val_clips': {e}")))?;
    let data_root: PathBuf = serde_json::from_value(rec["data"].clone())
        .map_err(|e| input(&rec_path, format!("field 'data': {e}")))?;
    let step_of = |dir: &Path| -> String {
        std::fs::read_to_string(dir.join(state::STATE_FILE))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["train"]["global_step"].as_u64())
            .map_or_else(|| "?".into(), |s| s.to_string())
    };
    let (weights, weights_from) =
        if let Some(b) = state::best(run).filter(|b| state::verify(b).is_ok()) {
            (
                b.join(state::MODEL_FILE),
                format!("best checkpoint (step {})", step_of(&b)),
            )
        } else if let Some(l) = state::latest_reporting(run, &mut |n| eprintln!("{n}"))? {
            (
                l.join(state::MODEL_FILE),
                format!("last checkpoint (step {})", step_of(&l)),
            )
        } else if run.join(files::MODEL).is_file() {
            (run.join(files::MODEL), "final model".into())
        } else {
            return Err(input(
                run,
                "no weights: no complete checkpoint under checkpoints/ and no model.safetensors",
            ));
        };
    let folder = run
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    Ok(RunModel {
        run: run.to_path_buf(),
        name: format!("{folder} ({})", cfg.variant),
        config: cfg.model.clone(),
        data: cfg.validation_data(),
        batch_size: cfg.validation.batch_size,
        data_root,
        weights,
        weights_from,
        val_clips,
    })
}

impl RunModel {
    /// A request evaluating this run's model open loop on its held-out
    /// clips (none: no open loop), writing to `out`; closed loop and
    /// latency are left for the caller to set.
    pub fn request(&self, out: &Path, device: Device) -> EvalRequest {
        EvalRequest {
            name: self.name.clone(),
            model: self.config.clone(),
            weights: self.weights.clone(),
            open_loop: (!self.val_clips.is_empty()).then(|| OpenLoopSpec {
                clips: self.val_clips.clone(),
                data: self.data.clone(),
                batch_size: self.batch_size,
                workers: 2,
            }),
            closed_loop: None,
            latency: None,
            device,
            out: out.to_path_buf(),
            restart: false,
        }
    }
}
