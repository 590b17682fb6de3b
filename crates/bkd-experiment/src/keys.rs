//! The keys that decide what is reused: a hash of the resolved inputs of
//! each product (the data cell, a training run folder, an evaluation
//! folder, a done marker), kept in the done marker or in the folder's
//! `inputs.json` ([`INPUTS`]).

use std::path::{Path, PathBuf};

use bkd_distill::config::RunConfig;

use crate::{CellRecord, ExperimentConfig, ExperimentError, Result, SelectMetric, evaluate};

/// The key of what a training run folder (`runs/<id>/`) or an evaluation
/// folder (`cells/<id>/eval/`) was made from: a folder whose key differs is
/// discarded, one whose key matches is reused or resumed.
pub const INPUTS: &str = "inputs.json";

pub(crate) fn key_of(v: &serde_json::Value) -> String {
    format!(
        "{:016x}",
        xxhash_rust::xxh3::xxh3_64(v.to_string().as_bytes())
    )
}

/// The data cell's key: `[data]` and `[routes]`.
pub(crate) fn data_key(cfg: &ExperimentConfig) -> String {
    key_of(&serde_json::json!({"data": cfg.data, "routes": cfg.routes}))
}

/// The teacher the distilled students learn from: its weights file and
/// that file's content hash (FNV-1a 64, part of every distilled student's
/// training key), hashed once per invocation rather than once per student.
pub(crate) struct Teacher {
    pub(crate) weights: PathBuf,
    pub(crate) fnv1a64: String,
}

impl Teacher {
    /// The teacher of the done marker `rec` (its weights relative to `out`).
    pub(crate) fn of(out: &Path, rec: &CellRecord) -> Result<Self> {
        let w = rec.weights.as_deref().ok_or_else(|| {
            ExperimentError::Refused(format!("the teacher cell {} recorded no weights", rec.id))
        })?;
        let weights = out.join(w);
        let fnv1a64 = bkd_sim::eval::file_fnv1a64(&weights)?;
        Ok(Teacher { weights, fnv1a64 })
    }
}

/// A model cell's three keys, each a hash of what one of its products is
/// made from, so that a config change redoes only what it touches.
pub(crate) struct CellKeys {
    /// The training run: the recorded clips (`[data]`), the run config and,
    /// for a distilled student, the teacher's weights by content.
    pub(crate) train: String,
    /// The evaluation folder: the training key, the route seed, the
    /// closed-loop settings and the evaluation's version. Not the route
    /// count: a larger set extends the same one, and the route files
    /// already driven are reused.
    pub(crate) eval: String,
    /// The done marker: the evaluation key and the route set.
    pub(crate) cell: String,
}

impl CellKeys {
    pub(crate) fn new(
        cfg: &ExperimentConfig,
        rc: &RunConfig,
        teacher: Option<&Teacher>,
    ) -> Result<Self> {
        let teacher = teacher.map(|t| &t.fnv1a64);
        let train = key_of(&serde_json::json!({
            "data": cfg.data, "run": rc.to_toml()?, "teacher_weights_fnv1a64": teacher,
        }));
        let eval = key_of(&serde_json::json!({
            "train": train, "route_seed": cfg.routes.seed,
            "closed_loop": cfg.closed_loop, "evaluation": evaluate::VERSION,
        }));
        let cell = key_of(&serde_json::json!({"eval": eval, "routes": cfg.routes}));
        Ok(CellKeys { train, eval, cell })
    }
}

pub(crate) fn read_key(dir: &Path) -> Option<String> {
    let t = std::fs::read(dir.join(INPUTS)).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&t).ok()?;
    v["key"].as_str().map(str::to_string)
}

pub(crate) fn write_key(dir: &Path, key: &str) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::io(dir, e))?;
    let text = serde_json::json!({ "key": key }).to_string();
    bkd_core::atomic::write(&dir.join(INPUTS), text.as_bytes())?;
    Ok(())
}

/// The done-marker key of a `[[students.select]]` candidate: its training
/// key, the metric and the evaluation's version, and for a metric that
/// drives, the validation routes, the closed-loop settings and the camera
/// (an open-loop metric's key names no route set: it is never driven).
pub(crate) fn select_key(cfg: &ExperimentConfig, metric: SelectMetric, train: &str) -> String {
    if metric.drives() {
        return key_of(&serde_json::json!({
            "train": train,
            "metric": metric,
            "evaluation": evaluate::VERSION,
            "validation_routes": cfg.validation_routes,
            "closed_loop": cfg.closed_loop,
            "camera": [cfg.data.camera_width, cfg.data.camera_height],
        }));
    }
    key_of(&serde_json::json!({
        "train": train,
        "metric": metric,
        "evaluation": evaluate::VERSION,
    }))
}
