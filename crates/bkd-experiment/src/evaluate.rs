//! One cell's evaluation through [`bkd_eval`] (open loop on the
//! validation clips, all frames and the safety-relevant ones; closed loop
//! on the route set), reduced to the numbers the tables need
//! ([`CellMetrics`]). No metric is computed here.

use std::path::{Path, PathBuf};

use bkd_data::DataConfig;
use bkd_sim::scenario::RouteSpec;
use bkd_sim::visuals::VisualsMode;
use bkd_tcp::TcpConfig;
use tch::Device;

use crate::config::{ClosedLoopSettings, control_options};
use crate::{CellMetrics, ExperimentConfig, ExperimentError, Result};
use bkd_distill::config::RunConfig;
use bkd_eval::{self as eval, ClosedLoopSpec, EvalRequest, OpenLoopSpec};

/// Bumped when what a cell's evaluation measures changes (part of every
/// model cell's key, so old done markers are redone).
pub const VERSION: u32 = 1;

/// What to evaluate.
pub struct ModelEval<'a> {
    /// Label (the cell id).
    pub name: &'a str,
    /// The architecture.
    pub model: &'a TcpConfig,
    /// The weights.
    pub weights: &'a Path,
    /// Reader settings of the validation clips (the run's).
    pub data: DataConfig,
    /// Validation batch size.
    pub batch_size: usize,
    /// The validation clips.
    pub val_clips: &'a [PathBuf],
    /// The routes the data cell fixed (checked against the spec's).
    pub routes: &'a [RouteSpec],
    /// Route-set seed.
    pub route_seed: u64,
    /// Instances per type.
    pub per_type: usize,
    /// First N routes only.
    pub limit: Option<usize>,
    /// Camera (width, height) of the closed loop: the recordings' camera, so
    /// the model sees the images it was trained on.
    pub camera: (u32, u32),
    /// Fusion, agent limits, top-down.
    pub closed_loop: &'a ClosedLoopSettings,
    /// The look of the closed loop's worlds (the clips').
    pub visuals: VisualsMode,
    /// The device.
    pub device: Device,
    /// The evaluation folder.
    pub out: &'a Path,
}

impl<'a> ModelEval<'a> {
    /// The evaluation of run `rc`'s `weights` as the experiment `cfg` sets
    /// it: the run's reader settings and validation batch size, the
    /// config's route set, camera and closed-loop settings. `routes` (the
    /// data cell's route list, checked by [`evaluate_model`]) starts empty,
    /// which is all [`evaluate_open_loop`] needs.
    pub fn of_run(
        cfg: &'a ExperimentConfig,
        rc: &'a RunConfig,
        name: &'a str,
        weights: &'a Path,
        val_clips: &'a [PathBuf],
        device: Device,
        out: &'a Path,
    ) -> Self {
        ModelEval {
            name,
            model: &rc.model,
            weights,
            data: rc.validation_data(),
            batch_size: rc.validation.batch_size,
            val_clips,
            routes: &[],
            route_seed: cfg.routes.seed,
            per_type: cfg.routes.per_type,
            limit: cfg.routes.limit,
            camera: (cfg.data.camera_width, cfg.data.camera_height),
            closed_loop: &cfg.closed_loop,
            visuals: cfg.data.visuals,
            device,
            out,
        }
    }
}

/// Runs [`eval::evaluate`] on `m`: open loop on the validation clips, and
/// the closed loop `closed_loop` when given; progress lines prefixed with
/// the cell id.
fn run_eval(
    m: &ModelEval,
    closed_loop: Option<ClosedLoopSpec>,
    log: &mut dyn FnMut(&str),
) -> Result<eval::EvalReport> {
    let req = EvalRequest {
        name: m.name.to_string(),
        model: m.model.clone(),
        weights: m.weights.to_path_buf(),
        open_loop: Some(OpenLoopSpec {
            clips: m.val_clips.to_vec(),
            data: m.data.clone(),
            batch_size: m.batch_size,
            workers: 2,
        }),
        closed_loop,
        latency: None,
        device: m.device,
        out: m.out.to_path_buf(),
        restart: false,
    };
    let mut prefixed = |s: &str| log(&format!("[{}]   {s}", m.name));
    Ok(eval::evaluate(&req, &mut prefixed)?)
}

/// Evaluates one model and returns its numbers; `eval.json` and `eval.md`
/// land in `m.out` (the closed loop resumes route by route there).
pub fn evaluate_model(m: &ModelEval, log: &mut dyn FnMut(&str)) -> Result<CellMetrics> {
    let spec = ClosedLoopSpec {
        route_seed: m.route_seed,
        per_type: m.per_type,
        routes: m.limit,
        width: m.camera.0,
        height: m.camera.1,
        control: control_options(m.closed_loop)?,
        topdown: m.closed_loop.topdown,
        criteria: bkd_sim::metrics::Criteria::default(),
        workers: m.closed_loop.workers,
        // driven once per route set by the runner (experiment::references)
        references: None,
        visuals: m.visuals,
    };
    let key = |r: &RouteSpec| (r.id, r.seed, r.visuals);
    let want: Vec<_> = spec.route_specs()?.iter().map(key).collect();
    let have: Vec<_> = m.routes.iter().map(key).collect();
    if want != have {
        return Err(ExperimentError::Refused(format!(
            "{}: the evaluation's route set differs from the data cell's",
            m.name
        )));
    }
    let report = run_eval(m, Some(spec), log)?;
    let cl = report.closed_loop.as_ref().ok_or_else(|| {
        ExperimentError::Refused(format!("{}: the evaluation ran no closed loop", m.name))
    })?;
    let ol = report.open_loop.as_ref();
    let s = &cl.summary;
    Ok(CellMetrics {
        parameters: report.model.parameters,
        driving_score: s.driving_score,
        route_completion: s.route_completion,
        infraction_score: s.infraction_score,
        success_rate: s.success_rate,
        collisions_per_km: s.collisions_per_km,
        infractions_per_km: s.infractions_per_km,
        routes: cl.routes.clone(),
        open_loop_l2: ol.map(|o| o.all.ade).filter(|v| v.is_finite()),
        open_loop_l2_horizons: ol
            .map(|o| o.all.l2.clone())
            .filter(|v| !v.is_empty() && v.iter().all(|x| x.is_finite())),
        open_loop_samples: ol.map_or(0, |o| o.all.samples),
        safety_l2: ol.map(|o| o.safety.ade).filter(|v| v.is_finite()),
        safety_frames: ol.map_or(0, |o| o.safety.samples),
    })
}

/// What a `[students.select]` candidate's evaluation gave: the open loop of
/// its final weights on the validation clips (all frames).
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopNumbers {
    /// Mean waypoint L2 over the horizons (ADE), metres.
    pub ade: f64,
    /// Waypoint L2 at the last horizon (FDE), metres.
    pub fde: f64,
    /// Waypoint L2 per horizon, metres.
    pub l2: Vec<f64>,
    /// Validation samples counted.
    pub samples: usize,
}

/// Evaluates one model open loop only (no closed loop: a candidate is never
/// driven on the route set); `eval.json` and `eval.md` land in `m.out`.
/// `m`'s route and closed-loop fields are not used.
pub fn evaluate_open_loop(m: &ModelEval, log: &mut dyn FnMut(&str)) -> Result<OpenLoopNumbers> {
    let report = run_eval(m, None, log)?;
    let o = report.open_loop.as_ref().ok_or_else(|| {
        ExperimentError::Refused(format!("{}: the evaluation ran no open loop", m.name))
    })?;
    Ok(OpenLoopNumbers {
        ade: o.all.ade,
        fde: o.all.fde,
        l2: o.all.l2.clone(),
        samples: o.all.samples,
    })
}
