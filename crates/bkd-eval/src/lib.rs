//! `bkd-eval`: evaluation of one trained model (`docs/evaluation.md`):
//! open loop on held-out clips (training's validation metrics, on all
//! frames and on the safety-relevant ones), closed loop on bkd-sim's
//! synthetic route set through [`TcpPolicy`], and cost (parameters, batch-1
//! latency in fp32 and bf16). One call, [`evaluate`], writes
//! `OUT/eval.json` ([`EvalReport`]) and `OUT/eval.md`; [`compare`] and
//! [`compare_png`] put several reports side by side; [`from_run`] takes the
//! model, weights and held-out clips from a training run folder.
//!
//! - [`tcp_policy`]: a bkd-tcp model as a closed-loop [`bkd_sim::eval::Policy`],
//!   and the controller stage ([`tcp_policy::ControlStage`]) every
//!   TCP-style policy drives through.
//! - [`oracle`]: the privileged ceiling policy (perfect waypoints through
//!   TCP's controller), a reference, never a baseline.
//! - [`blind`]: the privileged floor policy (the oracle in a world without
//!   other actors or signals), a reference, never a baseline.
//! - [`references`]: floor and ceiling on a route set, and a model's share
//!   of floor→ceiling.
//! - [`latency`], [`compare`], [`run`]: cost, reports across models, a
//!   training run folder as input.
//!
//! It reads models and drives bkd-sim's world; it does not train
//! (the open loop reuses bkd-distill's validation pass) and knows no
//! experiment plan.
//!
//! Output folder (`OUT/`):
//!
//! | path | what |
//! |---|---|
//! | `eval.json` | the [`EvalReport`] |
//! | `eval.md` | the same as tables |
//! | `closed_loop/` | bkd-sim's evaluation folder (`run.json`, `routes/`, `topdown/`, `results.json`, `results.md`); resumes route by route |
//! | `references/` | the blind floor's and the oracle ceiling's bkd-sim folders (`blind/`, `oracle/`) when [`ClosedLoopSpec::references`] points here (the default of `bkd eval`) |

pub mod blind;
pub mod compare;
pub mod error;
pub mod latency;
pub mod oracle;
pub mod references;
pub mod run;
pub mod tcp_policy;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use bkd_data::{DataConfig, Dataset, Loader, LoaderConfig};
use bkd_distill::metrics::{
    OpenLoop, OpenLoopMetrics, SAFETY_RADIUS_M, STOPPED_SPEED_MPS, safety_frames_for_batch,
    stop_frames,
};
use bkd_sim::eval::{EvalConfig, RunRecord, file_fnv1a64};
use bkd_sim::metrics::{Criteria, RouteResult, Summary as SimSummary};
use bkd_sim::scenario::{RouteSpec, route_set};
use bkd_sim::visuals::VisualsMode;
use bkd_tcp::TcpConfig;
use bkd_tcp::weights::TcpModel;
use serde::{Deserialize, Serialize};
use tch::Device;

pub use error::{Error, Result};
pub use tcp_policy::{ControlOptions, TcpPolicy};

pub use compare::{compare, compare_png};
pub use latency::{FoldedPath, InferencePath, LatencyReport, LatencySpec, LatencyStats, PlainPath};
pub use references::ReferenceReport;
pub use run::{RunModel, from_run};

/// File names inside an evaluation folder.
pub mod files {
    /// The report.
    pub const REPORT: &str = "eval.json";
    /// The report as markdown.
    pub const MARKDOWN: &str = "eval.md";
    /// bkd-sim's closed-loop folder.
    pub const CLOSED_LOOP: &str = "closed_loop";
}

/// Open-loop settings: which clips, read how.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopSpec {
    /// Held-out clip folders (each must exist; at least one).
    pub clips: Vec<PathBuf>,
    /// Reader settings. Its image size is set to the model's input, and
    /// augmentation is turned off, whatever is given here.
    pub data: DataConfig,
    /// Samples per forward pass.
    pub batch_size: usize,
    /// Loader worker threads.
    pub workers: usize,
}

/// Closed-loop settings: the route set and how the model drives.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopSpec {
    /// Route-set seed (`bkd_sim::scenario::route_set`).
    pub route_seed: u64,
    /// Instances per scenario type.
    pub per_type: usize,
    /// Run only the first `n` routes of the set (`None`: all).
    pub routes: Option<usize>,
    /// Camera width, pixels (see [`camera_for_input`]).
    pub width: u32,
    /// Camera height, pixels.
    pub height: u32,
    /// Fusion mode and agent limits.
    pub control: ControlOptions,
    /// Write a top-down PNG per route.
    pub topdown: bool,
    /// Scoring thresholds (default: Bench2Drive's, as `bkd sim eval`;
    /// tests shorten the timeouts).
    pub criteria: Criteria,
    /// Routes driven at once (≥ 1), each by its own copy of the model on
    /// its own thread (`bkd_sim::eval::evaluate_pool`). With more than one,
    /// each copy runs on `intra-op threads / workers` threads (at least
    /// one) for the closed loop: on a CPU most of a frame (rendering, JPEG,
    /// input build) is single-threaded, so two routes on two cores run
    /// about twice as fast as one route whose model call alone uses both.
    pub workers: usize,
    /// Where the blind floor and the oracle ceiling are driven on the same
    /// routes with the same controller options
    /// ([`references::references`]; resumed route by route, so models on
    /// one route set can share a folder); `None`: not driven, and the
    /// report has no floor, ceiling or share.
    pub references: Option<PathBuf>,
    /// The look of the worlds driven (`bkd_sim::visuals`, docs/sim.md,
    /// "Visual variety"): the look the model's clips were recorded in, so
    /// that the closed loop shows it the world it was trained on; the
    /// references drive the same worlds.
    pub visuals: VisualsMode,
}

impl ClosedLoopSpec {
    /// The routes this spec runs.
    pub fn route_specs(&self) -> Result<Vec<RouteSpec>> {
        if self.per_type == 0 {
            return Err(Error::config("closed_loop.per_type", "must be >= 1"));
        }
        let mut r: Vec<RouteSpec> = route_set(self.per_type, self.route_seed)
            .into_iter()
            .map(|r| r.with_visuals(self.visuals))
            .collect();
        if let Some(n) = self.routes {
            if n == 0 || n > r.len() {
                return Err(Error::config(
                    "closed_loop.routes",
                    format!("{n}: the set has {} routes (give 1..={})", r.len(), r.len()),
                ));
            }
            r.truncate(n);
        }
        Ok(r)
    }
}

/// Everything one evaluation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRequest {
    /// A label for reports (e.g. `tcp-5.4m bucketkd`).
    pub name: String,
    /// The architecture (preset and input size).
    pub model: TcpConfig,
    /// The weights (safetensors, PyTorch keys, loaded strictly).
    pub weights: PathBuf,
    /// Open loop (`None`: skipped).
    pub open_loop: Option<OpenLoopSpec>,
    /// Closed loop (`None`: skipped).
    pub closed_loop: Option<ClosedLoopSpec>,
    /// Latency (`None`: skipped; the parameter count is always reported).
    pub latency: Option<LatencySpec>,
    /// The device of every forward pass.
    pub device: Device,
    /// The output folder.
    pub out: PathBuf,
    /// Discard closed-loop results already in `out` (of another run)
    /// instead of resuming.
    pub restart: bool,
}

/// The model evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// The request's label.
    pub name: String,
    /// The architecture.
    pub config: TcpConfig,
    /// Trainable parameters (BatchNorm statistics not counted).
    pub parameters: i64,
    /// The weights file as given.
    pub weights: PathBuf,
    /// FNV-1a 64 of the weights file (hex), as bkd-sim's run records.
    pub weights_fnv1a64: String,
}

/// Open-loop results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopReport {
    /// The clips read.
    pub clips: Vec<PathBuf>,
    /// Samples the reader skipped (bad input), by reason.
    pub skipped: BTreeMap<String, usize>,
    /// Every frame.
    pub all: OpenLoopMetrics,
    /// Safety-relevant frames only (`docs/evaluation.md`).
    pub safety: OpenLoopMetrics,
    /// The radius of the agent rule, metres.
    pub safety_radius_m: f64,
    /// Frames with a walker or vehicle within the radius of the predicted path.
    pub frames_near_agent: usize,
    /// Frames with a red light affecting the ego.
    pub frames_red_light: usize,
    /// Stopped frames: does the model move off when the expert does?
    /// (`None` in reports written before it existed.)
    #[serde(default)]
    pub start_from_stop: Option<StartFromStop>,
}

/// Start from stop (`docs/evaluation.md`): on the frames where the ego is
/// stopped, whether the model's trajectory asks the controller to move
/// when the expert's does (start frames) and to stay when the expert's
/// does (hold frames). "Asks to move" is the controller's own rule: desired
/// speed (mean waypoint step × 2) at or above its brake speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartFromStop {
    /// Speed below which the ego counts as stopped, m/s.
    pub stopped_speed_mps: f64,
    /// The controller's brake speed, m/s.
    pub brake_speed_mps: f64,
    /// Stopped frames whose expert moves off.
    pub start_frames: usize,
    /// Of those, the share on which the model also moves off, 0–1 (NaN when
    /// there is none).
    #[serde(with = "bkd_distill::json_f64")]
    pub start_recall: f64,
    /// Stopped frames whose expert stays.
    pub hold_frames: usize,
    /// Of those, the share on which the model also stays, 0–1 (NaN when
    /// there is none).
    #[serde(with = "bkd_distill::json_f64")]
    pub hold_rate: f64,
    /// The usual metrics on the start frames.
    pub start: OpenLoopMetrics,
}

/// One route's scores, the one per-route record of the workspace: in
/// `eval.json`, in the floor and ceiling report, and in an experiment
/// cell's done marker (per-route spread and paired comparisons). Done
/// markers written before the runner kept this record held only `id`,
/// `scenario` and the DS (as `score`); they read with the other fields
/// `None`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RouteScore {
    /// Route id in the set.
    pub id: usize,
    /// Scenario type.
    pub scenario: String,
    /// Instance seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Driving score (RC × IS), 0..100.
    #[serde(alias = "score")]
    pub driving_score: f64,
    /// Route completion, %.
    #[serde(default)]
    pub route_completion: Option<f64>,
    /// Infraction penalty (the route's IS), 0..1.
    #[serde(default)]
    pub infraction_penalty: Option<f64>,
    /// Reached the goal without a collision etc. (bkd-sim's success).
    #[serde(default)]
    pub success: Option<bool>,
    /// Why the route failed outright (scored 0), if it did.
    #[serde(default)]
    pub error: Option<String>,
}

impl From<&RouteResult> for RouteScore {
    fn from(r: &RouteResult) -> Self {
        RouteScore {
            id: r.id,
            scenario: r.scenario.clone(),
            seed: Some(r.seed),
            driving_score: r.score,
            route_completion: Some(r.route_completion),
            infraction_penalty: Some(r.infraction_penalty),
            success: Some(r.success),
            error: r.error.clone(),
        }
    }
}

/// Closed-loop results (bkd-sim's metrics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopReport {
    /// bkd-sim's folder (routes, top-down PNGs, results).
    pub dir: PathBuf,
    /// Camera `[width, height]` rendered.
    pub camera: [u32; 2],
    /// Fusion mode and agent limits, e.g. `only_traj, agent limits none`.
    pub control: String,
    /// Route-set seed.
    pub route_seed: u64,
    /// Instances per scenario type.
    pub per_type: usize,
    /// DS, RC, IS, success rate, collisions/km, infractions/km over all routes.
    pub summary: SimSummary,
    /// The same per scenario type.
    pub per_scenario: BTreeMap<String, SimSummary>,
    /// Every route.
    pub routes: Vec<RouteScore>,
    /// The blind floor and the oracle ceiling on the same routes, and the
    /// model's share of floor→ceiling (`None` when not driven).
    #[serde(default)]
    pub references: Option<ReferenceReport>,
}

/// What [`evaluate`] reports; `eval.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The model.
    pub model: ModelInfo,
    /// The device, as `tch` names it.
    pub device: String,
    /// The repository commit (`git rev-parse HEAD`, or `unknown`).
    pub commit: String,
    /// Open loop, if run.
    pub open_loop: Option<OpenLoopReport>,
    /// Closed loop, if run.
    pub closed_loop: Option<ClosedLoopReport>,
    /// Latency, if measured.
    pub latency: Option<LatencyReport>,
}

impl EvalReport {
    /// Reads an `eval.json` (a file, or a folder holding one).
    pub fn load(path: &Path) -> Result<Self> {
        let f = if path.is_dir() {
            path.join(files::REPORT)
        } else {
            path.to_path_buf()
        };
        if path.is_dir() && !f.exists() && path.join("results.json").is_file() {
            return Err(Error::Input {
                path: path.to_path_buf(),
                detail: "a bkd-sim route folder (results.json) of the expert or a privileged reference, not a model evaluation: compare reads eval.json, which `bkd eval`, `bkd sim eval --policy tcp` and the experiment cells write (the floor and the ceiling come with a model's evaluation)".into(),
            });
        }
        let text = std::fs::read_to_string(&f).map_err(|e| Error::io(&f, e))?;
        serde_json::from_str(&text).map_err(|e| Error::Input {
            path: f.clone(),
            detail: format!("not an evaluation report: {e}"),
        })
    }
}

/// The camera rendered for a model of input `height × width` (pixels):
/// the smallest 16:9 camera (width a multiple of 16) whose three-camera
/// crop and join (`bkd_data::image::crop_columns`, 2.5 camera widths wide)
/// is at least the input's width and whose height is at least the input's
/// height, so the reader's resize never enlarges. Returns `(width,
/// height)`: 464×261 for 256×900, 128×72 for 64×224. `front_only` models
/// use the whole front camera (1 camera width).
pub fn camera_for_input(height: i64, width: i64, front_only: bool) -> (u32, u32) {
    let mut w: u32 = 16;
    loop {
        let h = w * 9 / 16;
        let joined: usize = if front_only {
            w as usize
        } else {
            bkd_data::image::crop_columns(w as usize)
                .iter()
                .map(|(a, b)| b - a)
                .sum()
        };
        if joined as i64 >= width && h as i64 >= height {
            return (w, h);
        }
        w += 16;
    }
}

/// Runs the evaluation `req` asks for, its latency on the path the closed
/// loop drives with ([`FoldedPath`]; [`evaluate_with`] takes another, e.g.
/// [`PlainPath`], the eager model), and writes `eval.json` and `eval.md` into `req.out`.
/// `progress` gets one line per stage and per closed-loop route.
pub fn evaluate(req: &EvalRequest, progress: &mut dyn FnMut(&str)) -> Result<EvalReport> {
    evaluate_with(req, &FoldedPath, progress)
}

/// [`evaluate`] with another inference path for the latency measurement
/// (e.g. a BN-folded, channels-last forward); open and closed loop always
/// run the plain model.
pub fn evaluate_with(
    req: &EvalRequest,
    path: &dyn InferencePath,
    progress: &mut dyn FnMut(&str),
) -> Result<EvalReport> {
    req.model.validate()?;
    if !req.weights.is_file() {
        return Err(Error::Input {
            path: req.weights.clone(),
            detail: "weights file not found".into(),
        });
    }
    std::fs::create_dir_all(&req.out).map_err(|e| Error::io(&req.out, e))?;
    // One writer per evaluation folder.
    let _lock = bkd_core::lock::FolderLock::acquire(&req.out)?;
    // The loader's error names the file and every mismatched key (or the
    // input size when only that differs).
    let model = TcpModel::load(&req.model, req.device, &req.weights)?;
    let info = ModelInfo {
        name: req.name.clone(),
        config: req.model.clone(),
        parameters: bkd_tcp::model::parameter_count(&model.vs),
        weights: req.weights.clone(),
        weights_fnv1a64: file_fnv1a64(&req.weights)?,
    };
    progress(&format!(
        "{}: {} parameters, weights {}",
        info.name,
        info.parameters,
        req.weights.display()
    ));
    let open_loop = match &req.open_loop {
        Some(spec) => {
            let r = open_loop(&model, &req.model, spec, req.device)?;
            progress(&format!(
                "open loop: {} samples, val_loss {:.4}, ADE {:.3} m; safety-relevant {} samples, val_loss {:.4}",
                r.all.samples, r.all.val_loss, r.all.ade, r.safety.samples, r.safety.val_loss
            ));
            if let Some(st) = &r.start_from_stop {
                progress(&format!(
                    "start from stop: moves off with the expert on {:.1} % of {} frames, stays with it on {:.1} % of {}",
                    100.0 * st.start_recall,
                    st.start_frames,
                    100.0 * st.hold_rate,
                    st.hold_frames
                ));
            }
            Some(r)
        }
        None => None,
    };
    let latency = match &req.latency {
        Some(spec) => {
            let r = latency::measure(path, &model, &req.model, spec, req.device)?;
            progress(&format!("latency: {}", r.one_line()));
            Some(r)
        }
        None => None,
    };
    drop(model);
    let closed_loop = match &req.closed_loop {
        Some(spec) => Some(closed_loop(req, &info, spec, progress)?),
        None => None,
    };
    if let Some(c) = &closed_loop {
        closed_loop_events(&req.out, c)?;
    }
    let report = EvalReport {
        model: info,
        device: format!("{:?}", req.device),
        commit: bkd_distill::train::git_commit(),
        open_loop,
        closed_loop,
        latency,
    };
    let json = serde_json::to_string_pretty(&report)
        .map_err(|e| Error::config("eval.json", e.to_string()))?;
    bkd_core::atomic::write(&req.out.join(files::REPORT), json.as_bytes())?;
    bkd_core::atomic::write(
        &req.out.join(files::MARKDOWN),
        compare::report_markdown(&report).as_bytes(),
    )?;
    Ok(report)
}

/// Open loop over `spec.clips` through training's validation pass
/// ([`bkd_distill::train::validate_with`]): one [`OpenLoop`] over every frame and
/// one masked to the safety-relevant frames.
pub fn open_loop(
    model: &TcpModel,
    cfg: &TcpConfig,
    spec: &OpenLoopSpec,
    device: Device,
) -> Result<OpenLoopReport> {
    if spec.clips.is_empty() {
        return Err(Error::config(
            "open_loop.clips",
            "no clip to evaluate (give at least one held-out clip folder)",
        ));
    }
    for c in &spec.clips {
        if !c.is_dir() {
            return Err(Error::Input {
                path: c.clone(),
                detail: "clip folder not found".into(),
            });
        }
    }
    if spec.batch_size == 0 {
        return Err(Error::config("open_loop.batch_size", "must be >= 1"));
    }
    let mut data = spec.data.clone();
    data.image.height = cfg.image_height as usize;
    data.image.width = cfg.image_width as usize;
    data.augment.enabled = false;
    let ds = Arc::new(Dataset::from_dirs(&spec.clips, data)?);
    if ds.is_empty() {
        return Err(Error::Input {
            path: spec.clips[0].clone(),
            detail: format!(
                "the {} clip(s) give no sample ({})",
                spec.clips.len(),
                ds.index_report.to_string().trim_end()
            ),
        });
    }
    let loader = Loader::new(
        Arc::clone(&ds),
        LoaderConfig {
            batch_size: spec.batch_size,
            workers: spec.workers.max(1),
            shuffle: false,
            drop_last: false,
            seed: 0,
            ..LoaderConfig::default()
        },
    )?;
    let (mut all, mut safety, mut start) = (OpenLoop::new(), OpenLoop::new(), OpenLoop::new());
    let (mut near, mut red) = (0usize, 0usize);
    let brake_speed = bkd_tcp::controller::ControllerConfig::default().brake_speed;
    // start frames, of which the model moved; hold frames, of which it stayed
    let mut stops = [0usize; 4];
    let epoch_skips = bkd_distill::train::validate_with(model, &loader, device, &mut |out, b| {
        all.update(out, b, None)?;
        let s = safety_frames_for_batch(&out.pred_wp, &b.facts, SAFETY_RADIUS_M)?;
        near += count_true(&s.near_agent)?;
        red += count_true(&s.red_light)?;
        safety.update(out, b, Some(&s.mask()?))?;
        let f = stop_frames(&out.pred_wp, &b.waypoints, &b.speed, brake_speed)?;
        stops[0] += count_true(&f.start)?;
        stops[1] += count_true(&f.start.f_logical_and(&f.pred_moves)?)?;
        stops[2] += count_true(&f.hold)?;
        stops[3] += count_true(&f.hold.f_logical_and(&f.pred_moves.f_logical_not()?)?)?;
        start.update(out, b, Some(&f.start))
    })?;
    let share = |k: usize, n: usize| {
        if n == 0 {
            f64::NAN
        } else {
            k as f64 / n as f64
        }
    };
    Ok(OpenLoopReport {
        clips: spec.clips.clone(),
        skipped: skip_counts(&ds.index_report, &epoch_skips),
        all: all.finish(),
        safety: safety.finish(),
        safety_radius_m: SAFETY_RADIUS_M,
        frames_near_agent: near,
        frames_red_light: red,
        start_from_stop: Some(StartFromStop {
            stopped_speed_mps: STOPPED_SPEED_MPS,
            brake_speed_mps: brake_speed,
            start_frames: stops[0],
            start_recall: share(stops[1], stops[0]),
            hold_frames: stops[2],
            hold_rate: share(stops[3], stops[2]),
            start: start.finish(),
        }),
    })
}

/// Inside training's validation hook, whose errors are the engine's.
fn count_true(t: &tch::Tensor) -> bkd_distill::Result<usize> {
    Ok(t.f_to_kind(tch::Kind::Int64)?
        .f_sum(tch::Kind::Int64)?
        .int64_value(&[]) as usize)
}

fn skip_counts(
    index: &bkd_data::SkipReport,
    epoch: &bkd_data::SkipReport,
) -> BTreeMap<String, usize> {
    let mut out: BTreeMap<String, usize> = BTreeMap::new();
    for r in [index, epoch] {
        for (k, v) in &r.counts {
            *out.entry(k.name().to_string()).or_default() += v;
        }
    }
    out
}

/// Closed loop through bkd-sim's evaluator with a [`TcpPolicy`] built from
/// the request's config and weights; bkd-sim scores a failing route 0 with
/// its reason and resumes an interrupted run route by route.
fn closed_loop(
    req: &EvalRequest,
    info: &ModelInfo,
    spec: &ClosedLoopSpec,
    progress: &mut dyn FnMut(&str),
) -> Result<ClosedLoopReport> {
    let routes = spec.route_specs()?;
    if spec.width == 0 || spec.height == 0 {
        return Err(Error::config(
            "closed_loop.width",
            "camera width and height must be positive",
        ));
    }
    if spec.workers == 0 {
        return Err(Error::config("closed_loop.workers", "must be >= 1"));
    }
    let mut policies = Vec::with_capacity(spec.workers);
    for _ in 0..spec.workers {
        let p = TcpPolicy::from_config(
            &req.model,
            &req.weights,
            spec.control,
            req.device,
            &req.name,
        )?;
        policies.push(Box::new(p) as Box<dyn bkd_sim::eval::Policy + Send>);
    }
    let (threads, model_threads) = tcp_policy::threads_per_copy(spec.workers);
    let dir = req.out.join(files::CLOSED_LOOP);
    let mut record = RunRecord::plain(
        "tcp",
        spec.route_seed,
        spec.per_type,
        routes.len(),
        spec.width,
        spec.height,
    )
    .with_visuals(spec.visuals);
    record.model = Some(format!(
        "{} ({})",
        info.name,
        serde_json::to_string(&req.model).unwrap_or_default()
    ));
    record.weights = Some(req.weights.display().to_string());
    record.weights_fnv1a64 = Some(info.weights_fnv1a64.clone());
    record.fusion = Some(spec.control.mode.name().into());
    record.agent_limits = Some(spec.control.post.name().into());
    record.model_path = Some(tcp_policy::ModelPath::fastest(req.device).name());
    record.model_threads = (req.device == Device::Cpu).then_some(model_threads);
    let cfg = EvalConfig {
        out: dir.clone(),
        width: spec.width,
        height: spec.height,
        criteria: spec.criteria,
        topdown: spec.topdown,
        record,
        restart: req.restart,
    };
    let res = tcp_policy::with_threads(threads, model_threads, || {
        bkd_sim::eval::evaluate_pool(
            &routes,
            &mut policies,
            &cfg,
            &mut |done, total, r, resumed| progress(&r.progress_line(done, total, resumed)),
        )
    })?;
    progress(&format!("closed loop: {}", res.summary.one_line()));
    let scores: Vec<RouteScore> = res.routes.iter().map(RouteScore::from).collect();
    let references = match &spec.references {
        Some(rdir) => Some(references::references(
            rdir,
            spec,
            &routes,
            // a folder of the evaluation's own is restarted with it; a
            // shared one (an experiment's) is only ever resumed
            req.restart && rdir.starts_with(&req.out),
            &scores,
            progress,
        )?),
        None => None,
    };
    Ok(ClosedLoopReport {
        dir,
        camera: [spec.width, spec.height],
        control: spec.control.describe(),
        route_seed: spec.route_seed,
        per_type: spec.per_type,
        summary: res.summary,
        per_scenario: res.per_scenario,
        routes: scores,
        references,
    })
}

/// The closed loop's summary as TensorBoard events in `out/tb/`
/// (`closed_loop/driving_score`, `route_completion`, `infraction_score`,
/// `collisions_per_km`, `infractions_per_km`; the floor, the ceiling and
/// the share where driven) and the top-down PNGs of the three worst routes
/// as images (`closed_loop/worst/route_NNN`).
fn closed_loop_events(out: &Path, c: &ClosedLoopReport) -> Result<()> {
    let mut tb = bkd_distill::tb::TbWriter::create(out, None)?;
    let s = &c.summary;
    for (k, v) in [
        ("driving_score", s.driving_score),
        ("route_completion", s.route_completion),
        ("infraction_score", s.infraction_score),
        ("collisions_per_km", s.collisions_per_km),
        ("infractions_per_km", s.infractions_per_km),
    ] {
        tb.scalar(&format!("closed_loop/{k}"), 0, v)?;
    }
    if let Some(r) = &c.references {
        tb.scalar("closed_loop/blind_floor", 0, r.floor.driving_score)?;
        tb.scalar("closed_loop/oracle_ceiling", 0, r.ceiling.driving_score)?;
        if let Some(x) = r.position.share {
            tb.scalar("closed_loop/share_floor_to_ceiling", 0, x)?;
        }
    }
    let mut worst: Vec<&RouteScore> = c.routes.iter().collect();
    worst.sort_by(|a, b| a.driving_score.total_cmp(&b.driving_score));
    for r in worst.into_iter().take(3) {
        let png = c.dir.join("topdown").join(format!("route_{:03}.png", r.id));
        if let Ok(bytes) = std::fs::read(&png)
            && let Some((w, h)) = png_size(&bytes)
        {
            tb.png(
                &format!("closed_loop/worst/route_{:03}", r.id),
                0,
                &bytes,
                w,
                h,
            )?;
        }
    }
    Ok(tb.flush()?)
}

/// Width and height from a PNG's IHDR chunk (the first chunk, fixed
/// offsets), `None` if `bytes` is not a PNG.
fn png_size(bytes: &[u8]) -> Option<(u32, u32)> {
    const SIG: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    if bytes.len() < 24 || bytes[..8] != SIG || &bytes[12..16] != b"IHDR" {
        return None;
    }
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    Some((be(16), be(20)))
}

/// Mean and (population) standard deviation of the per-route driving
/// scores, for a spread across routes; `None` without routes.
pub fn route_ds_spread(r: &ClosedLoopReport) -> Option<(f64, f64)> {
    let n = r.routes.len();
    if n == 0 {
        return None;
    }
    let mean = r.routes.iter().map(|x| x.driving_score).sum::<f64>() / n as f64;
    let var = r
        .routes
        .iter()
        .map(|x| (x.driving_score - mean).powi(2))
        .sum::<f64>()
        / n as f64;
    Some((mean, var.sqrt()))
}

#[cfg(test)]
mod privileged_tests;
#[cfg(test)]
mod tests;
