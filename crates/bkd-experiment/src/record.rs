//! What a cell leaves behind: its done marker (`cells/<id>/done.json`,
//! [`CellRecord`]) with the numbers of its data, training, evaluation or
//! selection, read back by the resume logic and the results.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::plan::CellKind;
use crate::{ExperimentError, Result, SelectMetric};

/// A cell's done marker.
pub const DONE: &str = "done.json";

/// One route's score (per-route spread and paired comparisons): bkd-eval's.
pub use bkd_eval::RouteScore;

/// What a model's evaluation gave (from [`bkd_eval`]'s report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellMetrics {
    /// Trainable parameters at the experiment's input size.
    pub parameters: i64,
    /// Driving score, 0–100 (mean over routes).
    pub driving_score: f64,
    /// Route completion, percent.
    pub route_completion: f64,
    /// Infraction score (mean penalty), 0–1.
    pub infraction_score: f64,
    /// Share of routes completed without infraction, percent.
    pub success_rate: f64,
    /// Collisions per driven km.
    pub collisions_per_km: f64,
    /// Infractions per driven km.
    pub infractions_per_km: f64,
    /// Every route's driving score, by id.
    pub routes: Vec<RouteScore>,
    /// Open loop on the validation clips: mean waypoint L2 over the
    /// horizons (ADE), metres.
    pub open_loop_l2: Option<f64>,
    /// The same per horizon (waypoint 1 … T, 0.5 s apart), metres; `None`
    /// in done markers written before it was recorded (the report then
    /// reads it from the cell's `eval.json`).
    #[serde(default)]
    pub open_loop_l2_horizons: Option<Vec<f64>>,
    /// Validation samples counted open loop.
    pub open_loop_samples: usize,
    /// The same on the safety-relevant frames only, metres.
    pub safety_l2: Option<f64>,
    /// Safety-relevant frames counted.
    pub safety_frames: usize,
}

/// What the data cell produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataRecord {
    /// Training clip folders (relative to OUT).
    pub train_clips: Vec<String>,
    /// Validation clip folders (relative to OUT).
    pub val_clips: Vec<String>,
    /// Training samples the reader indexed.
    pub train_samples: usize,
    /// Validation samples the reader indexed.
    pub val_samples: usize,
    /// The holdout share that makes the loader hold out exactly the validation clips.
    pub holdout: f64,
    /// The routes: (id, scenario, seed).
    pub routes: Vec<(usize, String, u64)>,
}

/// What a `[[students.select]]` candidate's cell produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionRecord {
    /// The run-config key.
    pub key: String,
    /// The candidate's index in `values`.
    pub index: usize,
    /// The candidate value as TOML text.
    pub value: String,
    /// The metric minimised.
    pub metric: SelectMetric,
    /// Its value on the validation clips (`None` when not finite: a
    /// diverged candidate, never chosen).
    pub score: Option<f64>,
    /// Open-loop ADE on the validation clips, metres (`None` when not finite).
    pub ade: Option<f64>,
    /// Open-loop FDE, metres (`None` when not finite).
    pub fde: Option<f64>,
    /// Waypoint L2 per horizon, metres.
    pub l2: Vec<f64>,
    /// Validation samples counted.
    pub samples: usize,
    /// Driving score on the `[validation_routes]`, 0–100 (`val_ds` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ds: Option<f64>,
    /// Route completion on them, percent (`val_ds` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rc: Option<f64>,
    /// Validation routes driven (`val_ds` only; 0 otherwise).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub routes: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// A cell's done marker (`cells/<id>/done.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellRecord {
    /// The cell id.
    pub id: String,
    /// What the cell is.
    pub kind: CellKind,
    /// Hash of its inputs.
    pub key: String,
    /// The data cell's output.
    pub data: Option<DataRecord>,
    /// The training run folder (relative to OUT).
    pub run: Option<String>,
    /// The evaluated weights (relative to OUT).
    pub weights: Option<String>,
    /// The evaluation folder (relative to OUT).
    pub eval: Option<String>,
    /// Training steps done.
    pub steps: u64,
    /// The training run's `summary.json`.
    pub train: Option<serde_json::Value>,
    /// The evaluation's numbers.
    pub metrics: Option<CellMetrics>,
    /// A `[students.select]` candidate's numbers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionRecord>,
    /// Wall-clock seconds spent on the cell, summed over the invocations
    /// that worked on it ([`crate::clock`]; a killed one loses at most its
    /// last 30 s). Markers written before this was summed hold the last
    /// invocation's seconds alone.
    pub seconds: f64,
    /// Invocations that worked on the cell (1 when it ran in one go; 1 in
    /// markers written before this was counted).
    #[serde(default = "one")]
    pub invocations: u32,
}

fn one() -> u32 {
    1
}

/// Reads a cell's done marker (`None` when absent or unreadable).
pub fn read_record(out: &Path, id: &str) -> Option<CellRecord> {
    let t = std::fs::read(out.join("cells").join(id).join(DONE)).ok()?;
    serde_json::from_slice(&t).ok()
}

pub(crate) fn write_record(out: &Path, r: &CellRecord) -> Result<()> {
    let p = out.join("cells").join(&r.id).join(DONE);
    let text = serde_json::to_string_pretty(r).map_err(|e| ExperimentError::json(&p, e))?;
    bkd_core::atomic::write(&p, text.as_bytes())?;
    Ok(())
}
