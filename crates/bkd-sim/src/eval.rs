//! Closed-loop evaluation on the synthetic route set, scored as Bench2Drive
//! does ([`crate::metrics`]): a [`Policy`] drives each route at 10 Hz; every
//! route's result is written as soon as it finishes
//! (`routes/route_NNN.json`), so an interrupted run resumes by skipping the
//! finished routes (one writer per folder: `bkd_core::lock`); at the end `results.json` and `results.md` hold the
//! aggregate metrics and a per-scenario table, and `topdown/route_NNN.png`
//! shows each drive with its infractions.

use crate::SimError;
use crate::agents::Control;
use crate::expert::Expert;
use crate::geom::V2;
use crate::metrics::{Criteria, EventKind, RouteMonitor, RouteResult, Summary, summarise};
use crate::render::topdown::{Marker, TopDownPlot, track_color};
use crate::route::{Route, RoutePlanner};
use crate::scenario::{RouteSpec, Scenario};
use crate::sensors::Cameras;
use crate::world::World;

use crate::run_record::prepare_run_folder;
pub use crate::run_record::{RunRecord, file_fnv1a64};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Step of the closed loop, seconds: Bench2Drive's leaderboard runs the
/// simulation and the agent at 20 Hz (`leaderboard_evaluator.py`,
/// `frame_rate = 20.0`), while its clips are recorded at 10 Hz.
pub const EVAL_DT: f64 = 0.05;

/// What a policy sees at one step.
#[derive(Debug, Clone)]
pub struct SensorFrame {
    /// (front_left, front, front_right) RGB images; empty (0×0) when the
    /// policy does not want images.
    pub images: [RgbImage; 3],
    /// Forward speed, m/s.
    pub speed: f64,
    /// Target point in the ego frame (x forward, y right), metres.
    pub target_point: [f64; 2],
    /// The target point's command (CARLA RoadOption).
    pub command: i64,
    /// Step number.
    pub frame: u64,
}

/// Route information given at reset.
#[derive(Debug, Clone)]
pub struct RouteInfo {
    /// Route spec.
    pub spec: RouteSpec,
    /// The route (for privileged policies).
    pub route: Route,
}

/// A driving policy evaluated closed loop.
pub trait Policy {
    /// A short name for reports.
    fn name(&self) -> String;
    /// Called before each route.
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError>;
    /// Whether [`SensorFrame::images`] must be rendered (default true).
    fn wants_images(&self) -> bool {
        true
    }
    /// One control. `world` is privileged state: only the expert may read it.
    fn act(&mut self, frame: &SensorFrame, world: &World) -> Result<Control, SimError>;
    /// Per-frame model latency so far, for policies that run a model
    /// (default none).
    fn model_latency(&self) -> Option<ModelLatency> {
        None
    }
}

/// Per-frame model latency of a policy so far: the model call only (input
/// tensors built → waypoints and logits on the host), not the image
/// preparation or the controller. A plain timing record, so that the
/// [`Policy`] trait stays model-agnostic: a policy that runs a model
/// (bkd-eval's `TcpPolicy`) fills it with [`ModelLatency::add`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ModelLatency {
    /// Frames timed.
    pub frames: u64,
    /// Mean milliseconds per frame.
    pub mean_ms: f64,
    /// Largest milliseconds of one frame.
    pub max_ms: f64,
}

impl ModelLatency {
    /// Counts one frame of `ms` milliseconds (running mean and maximum).
    pub fn add(&mut self, ms: f64) {
        self.frames += 1;
        self.mean_ms += (ms - self.mean_ms) / self.frames as f64;
        self.max_ms = self.max_ms.max(ms);
    }
}

/// The privileged expert as a policy.
#[derive(Debug, Clone, Default)]
pub struct ExpertPolicy {
    expert: Expert,
    route: Option<Route>,
}

impl ExpertPolicy {
    /// The expert with `params` instead of the defaults.
    pub fn with_params(params: crate::expert::ExpertParams) -> Self {
        Self {
            expert: Expert::new(params),
            route: None,
        }
    }
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        "expert".into()
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.expert.reset();
        self.route = Some(info.route.clone());
        Ok(())
    }
    fn wants_images(&self) -> bool {
        false
    }
    fn act(&mut self, _frame: &SensorFrame, world: &World) -> Result<Control, SimError> {
        let route = self
            .route
            .as_ref()
            .ok_or_else(|| SimError::Policy("expert used before reset".into()))?;
        Ok(self.expert.act(world, route).control)
    }
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// Output folder.
    pub out: PathBuf,
    /// Camera resolution for policies that want images.
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Criteria thresholds.
    pub criteria: Criteria,
    /// Write a top-down PNG per route.
    pub topdown: bool,
    /// What produces this run, kept in `run.json`: a folder holding another
    /// run is refused unless `restart`.
    pub record: RunRecord,
    /// Discard a run folder's earlier results (routes, top-down images,
    /// results files) instead of resuming.
    pub restart: bool,
}

/// The ego frame of a world point (x forward, y right), as the TCP reader does.
pub fn to_ego(world: &World, p: V2) -> [f64; 2] {
    let d = p - world.ego.pos;
    let f = V2::from_yaw(world.ego.yaw);
    [d.dot(f), d.dot(f.right())]
}

/// Tracks of a drive, for the top-down plot.
#[derive(Debug, Clone, Default)]
pub struct Tracks {
    /// Ego positions.
    pub ego: Vec<[f32; 2]>,
    /// Other agents' positions by (class, id).
    pub others: BTreeMap<(String, u32), Vec<[f32; 2]>>,
}

impl Tracks {
    fn record(&mut self, w: &World) {
        self.ego.push(w.ego.pos.f32());
        for v in &w.vehicles {
            self.others
                .entry(("vehicle".into(), v.id))
                .or_default()
                .push(w.vehicle_pose(v).0.f32());
        }
        for wk in &w.walkers {
            self.others
                .entry(("walker".into(), wk.id))
                .or_default()
                .push(wk.pos().f32());
        }
    }
}

/// Drives one route with `policy`; never fails: a policy error or NaN
/// control ends the route with score 0 and the reason.
pub fn run_route(
    spec: &RouteSpec,
    policy: &mut dyn Policy,
    cfg: &EvalConfig,
) -> (RouteResult, Option<(World, Route, Tracks)>) {
    // every way a route can fail to run ends here: score 0, the reason kept
    let failed = |length_m: f64, frames: u64, reason: String| {
        let mut r = RouteResult::failed(spec.id, spec.kind.name(), spec.seed, length_m, reason);
        r.frames = frames;
        r
    };
    let sc = match Scenario::for_route(spec) {
        Ok(s) => s,
        Err(e) => return (failed(0.0, 0, e.to_string()), None),
    };
    let route = sc.route.clone();
    let mut world = sc.world.clone();
    world.dt = EVAL_DT;
    let name = spec.kind.name();
    if let Err(e) = policy.reset(&RouteInfo {
        spec: *spec,
        route: route.clone(),
    }) {
        return (failed(route.length(), 0, format!("reset: {e}")), None);
    }
    let mut mon = RouteMonitor::new(&route, sc.zone, cfg.criteria, world.ego.pos);
    let mut far = RoutePlanner::new(&route.plan, 4.0, 50.0);
    let mut cams = policy
        .wants_images()
        .then(|| Cameras::new(cfg.width, cfg.height));
    let mut tracks = Tracks::default();
    tracks.record(&world);
    let empty = || RgbImage::new(0, 0);
    let end = loop {
        let (tp, cmd) = far.run_step(world.ego.pos);
        let images = match cams.as_mut() {
            Some(c) => c.render(&world),
            None => [empty(), empty(), empty()],
        };
        let frame = SensorFrame {
            images,
            speed: world.ego.speed,
            target_point: to_ego(&world, tp),
            command: cmd,
            frame: world.frame,
        };
        let control = match policy.act(&frame, &world) {
            Ok(c) if c.is_finite() => c,
            outcome => {
                let reason = match outcome {
                    Ok(c) => format!("non-finite control {c:?} at frame {}", world.frame),
                    Err(e) => format!("frame {}: {e}", world.frame),
                };
                let r = failed(route.length(), world.frame, reason);
                return (r, Some((world, route, tracks)));
            }
        };
        world.step(&control);
        tracks.record(&world);
        if let Some(r) = mon.update(&world) {
            break r;
        }
    };
    let (rc, pen) = mon.finish(&world);
    let res = RouteResult::new(
        spec.id,
        name,
        spec.seed,
        route.length(),
        rc,
        pen,
        end,
        &mon,
        world.frame,
    );
    (res, Some((world, route, tracks)))
}

/// Draws a route's top-down PNG: ground, the route, the ego's path, other
/// agents' tracks and a marker per infraction.
pub fn save_topdown(
    path: &Path,
    world: &World,
    route: &Route,
    tracks: &Tracks,
    res: &RouteResult,
) -> Result<(), SimError> {
    let pts: Vec<[f32; 2]> = route
        .path
        .pts
        .iter()
        .map(|p| p.f32())
        .chain(tracks.ego.iter().copied())
        .collect();
    let bounds = TopDownPlot::bounds_of(&pts, 25.0);
    let mut plot = TopDownPlot::new(bounds, 4.0).map_err(|source| SimError::Render {
        path: path.into(),
        source,
    })?;
    let scene = world.render_scene(true);
    plot.ground(&scene);
    let rp: Vec<[f32; 2]> = route.path.pts.iter().map(|p| p.f32()).collect();
    plot.path(&rp, [150, 200, 150], 5.0);
    for ((class, _), tr) in &tracks.others {
        plot.path(tr, track_color(class), 1.5);
    }
    plot.footprints(&scene);
    plot.path(&tracks.ego, track_color("ego_vehicle"), 2.5);
    plot.marker(rp[0], Marker::Start);
    plot.marker(*rp.last().unwrap_or(&rp[0]), Marker::Goal);
    for e in &res.events {
        let m = match e.kind {
            k if k.is_collision() => Marker::Collision,
            EventKind::RedLight => Marker::RedLight,
            EventKind::StopSign => Marker::StopSign,
            EventKind::OutsideRouteLanes => Marker::OffRoad,
            _ => Marker::Custom('!', [60, 60, 60]),
        };
        plot.marker([e.x as f32, e.y as f32], m);
    }
    let numbers = format!(
        "route {}  RC {:.1}  score {:.1}",
        res.id, res.route_completion, res.score
    );
    plot.caption(&[res.scenario.as_str(), numbers.as_str()], true, 2);
    plot.caption(
        &[
            "green: route  blue: ego  S start  G goal",
            "C collision  R red light  X stop sign  O off route",
        ],
        false,
        1,
    );
    plot.save_png(path).map_err(|source| SimError::Render {
        path: path.into(),
        source,
    })
}

/// The aggregate results file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalResults {
    /// Policy name.
    pub policy: String,
    /// Aggregates.
    #[serde(flatten)]
    pub summary: Summary,
    /// Per-scenario aggregates.
    pub per_scenario: BTreeMap<String, Summary>,
    /// Every route's result, by id.
    pub routes: Vec<RouteResult>,
}

fn route_file(out: &Path, id: usize) -> PathBuf {
    out.join("routes").join(format!("route_{id:03}.json"))
}

/// Runs `routes` with `policy` (skipping routes with a result file already
/// in `cfg.out/routes/`), then writes `results.json` and `results.md`.
/// The folder's `run.json` must match `cfg.record` (else an error, unless
/// `cfg.restart`). Route files hold exact values (serde_json's
/// shortest round-trip floats, parsed back exactly), so a resumed run writes
/// a `results.json` byte-identical to an uninterrupted one.
/// `progress(done, total, result, resumed)` is called per route.
pub fn evaluate(
    routes: &[RouteSpec],
    policy: &mut dyn Policy,
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize, &RouteResult, bool),
) -> Result<EvalResults, SimError> {
    let _lock = bkd_core::lock::FolderLock::acquire(&cfg.out)?;
    let (mut results, pending) = resume_routes(routes, cfg, progress)?;
    let mut done = routes.len() - pending.len();
    for k in pending {
        if let Some(signal) = bkd_core::stop::requested() {
            return Err(stopped(signal, &results, cfg));
        }
        let res = drive_and_save(&routes[k], policy, cfg)?;
        done += 1;
        progress(done, routes.len(), &res, false);
        results[k] = Some(res);
    }
    finish(routes, results, policy.name(), cfg)
}

/// [`evaluate`] with several policies driving routes at once, one thread
/// per policy: each thread takes the next unfinished route (in set order)
/// until none is left. Every route is driven by one policy from its reset
/// to its end, so a route's result does not depend on which thread drove
/// it or on what the others do, as long as the policies are the same
/// model computed the same way (a TCP policy's result can depend on its
/// intra-op thread count; the caller fixes it). Route files, resume and
/// `results.json` are as in [`evaluate`]; `progress` is called on this
/// thread as routes finish, so `done` counts finished routes, in the order
/// they finished. The first error stops the hand-out of routes, lets the
/// routes in flight finish (their files are kept) and is returned.
pub fn evaluate_pool(
    routes: &[RouteSpec],
    policies: &mut [Box<dyn Policy + Send>],
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize, &RouteResult, bool),
) -> Result<EvalResults, SimError> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let Some(first) = policies.first() else {
        return Err(SimError::Config(
            "evaluate_pool needs at least one policy".into(),
        ));
    };
    let name = first.name();
    // one writer per run folder
    let _lock = bkd_core::lock::FolderLock::acquire(&cfg.out)?;
    let (mut results, pending) = resume_routes(routes, cfg, progress)?;
    let mut done = routes.len() - pending.len();
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut first_err = None;
    // Each worker's camera work (render, JPEG encode and decode, in parallel
    // within a frame) runs on a pool of its share of the cores: with as many
    // workers as cores, one thread each, so the workers do not contend for
    // one global pool (measured: 2 workers on 2 cores sharing it drove 8
    // routes 10-20 % slower). Images are the same on any thread count.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let image_threads = (cores / policies.len()).max(1);
    let pools = (0..policies.len())
        .map(|_| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(image_threads)
                .build()
                .map_err(|e| SimError::Config(format!("a route worker's thread pool: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<RouteResult, SimError>)>();
        for (policy, pool) in policies.iter_mut().zip(&pools) {
            let tx = tx.clone();
            let (next, stop, pending) = (&next, &stop, &pending);
            scope.spawn(move || {
                pool.install(|| {
                    // a stop signal: no new route; those in flight finish
                    while !stop.load(Ordering::SeqCst) && bkd_core::stop::requested().is_none() {
                        let Some(&k) = pending.get(next.fetch_add(1, Ordering::SeqCst)) else {
                            break;
                        };
                        let r = drive_and_save(&routes[k], policy.as_mut(), cfg);
                        let failed = r.is_err();
                        if tx.send((k, r)).is_err() || failed {
                            break;
                        }
                    }
                })
            });
        }
        drop(tx);
        for (k, r) in rx {
            match r {
                Ok(res) => {
                    done += 1;
                    progress(done, routes.len(), &res, false);
                    results[k] = Some(res);
                }
                Err(e) => {
                    stop.store(true, Ordering::SeqCst);
                    first_err.get_or_insert(e);
                }
            }
        }
    });
    if let Some(e) = first_err {
        return Err(e);
    }
    if results.iter().any(Option::is_none)
        && let Some(signal) = bkd_core::stop::requested()
    {
        return Err(stopped(signal, &results, cfg));
    }
    finish(routes, results, name, cfg)
}

fn stopped(
    signal: bkd_core::stop::Signal,
    results: &[Option<RouteResult>],
    cfg: &EvalConfig,
) -> SimError {
    SimError::Stopped {
        signal,
        done: results.iter().filter(|r| r.is_some()).count(),
        total: results.len(),
        out: cfg.out.clone(),
    }
}

/// Prepares the run folder and reads back the routes that already have a
/// matching result file (calling `progress` for each): the results so far
/// by position in `routes`, and the positions still to drive.
#[allow(clippy::type_complexity)]
fn resume_routes(
    routes: &[RouteSpec],
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize, &RouteResult, bool),
) -> Result<(Vec<Option<RouteResult>>, Vec<usize>), SimError> {
    if let Some(r) = routes.iter().find(|r| r.visuals != cfg.record.visuals) {
        return Err(SimError::Config(format!(
            "route {} is drawn {}, but the run record says {}: one look per run folder",
            r.id,
            r.visuals.name(),
            cfg.record.visuals.name()
        )));
    }
    prepare_run_folder(cfg)?;
    let rdir = cfg.out.join("routes");
    std::fs::create_dir_all(&rdir).map_err(|e| SimError::io(&rdir, e))?;
    if cfg.topdown {
        let t = cfg.out.join("topdown");
        std::fs::create_dir_all(&t).map_err(|e| SimError::io(&t, e))?;
    }
    let mut results = vec![None; routes.len()];
    let mut pending = vec![];
    let mut done = 0;
    for (k, spec) in routes.iter().enumerate() {
        let f = route_file(&cfg.out, spec.id);
        if let Ok(text) = std::fs::read(&f)
            && let Ok(r) = serde_json::from_slice::<RouteResult>(&text)
            && r.id == spec.id
            && r.seed == spec.seed
            && r.scenario == spec.kind.name()
        {
            done += 1;
            progress(done, routes.len(), &r, true);
            results[k] = Some(r);
        } else {
            pending.push(k);
        }
    }
    Ok((results, pending))
}

/// Drives one route, saves its top-down PNG (when asked) and writes its
/// result file atomically.
fn drive_and_save(
    spec: &RouteSpec,
    policy: &mut dyn Policy,
    cfg: &EvalConfig,
) -> Result<RouteResult, SimError> {
    let (res, drive) = run_route(spec, policy, cfg);
    if cfg.topdown
        && let Some((w, route, tracks)) = &drive
    {
        let p = cfg
            .out
            .join("topdown")
            .join(format!("route_{:03}.png", spec.id));
        save_topdown(&p, w, route, tracks, &res)?;
    }
    let f = route_file(&cfg.out, spec.id);
    let text = serde_json::to_vec_pretty(&res).map_err(|e| SimError::json(&f, e))?;
    bkd_core::atomic::write(&f, &text).map_err(|e| SimError::io(&e.path, e.source))?;
    Ok(res)
}

/// Aggregates the routes' results (in set order) and writes `results.json`
/// and `results.md`.
fn finish(
    routes: &[RouteSpec],
    results: Vec<Option<RouteResult>>,
    policy: String,
    cfg: &EvalConfig,
) -> Result<EvalResults, SimError> {
    let results: Vec<RouteResult> = results
        .into_iter()
        .zip(routes)
        .map(|(r, spec)| {
            r.ok_or_else(|| SimError::Config(format!("route {} was not driven", spec.id)))
        })
        .collect::<Result<_, _>>()?;
    let summary = summarise(&results, routes.len());
    let mut per: BTreeMap<String, Vec<RouteResult>> = BTreeMap::new();
    for (spec, r) in routes.iter().zip(&results) {
        per.entry(spec.kind.name().to_string())
            .or_default()
            .push(r.clone());
    }
    let per_scenario = per
        .iter()
        .map(|(k, v)| (k.clone(), summarise(v, v.len())))
        .collect();
    let out = EvalResults {
        policy,
        summary,
        per_scenario,
        routes: results,
    };
    let f = cfg.out.join("results.json");
    let text = serde_json::to_vec_pretty(&out).map_err(|e| SimError::json(&f, e))?;
    std::fs::write(&f, text).map_err(|e| SimError::io(&f, e))?;
    let f = cfg.out.join("results.md");
    std::fs::write(&f, results_markdown(&out)).map_err(|e| SimError::io(&f, e))?;
    Ok(out)
}

/// The human-readable report.
pub fn results_markdown(r: &EvalResults) -> String {
    let s = &r.summary;
    let mut t = format!(
        "# Closed-loop results: {}\n\nSynthetic bkd-sim route set (a stand-in for CARLA/Bench2Drive, not the official benchmark).\n\n\
| metric | value |\n|---|---|\n| driving score | {:.2} |\n| route completion | {:.2} |\n| infraction score | {:.3} |\n\
| success rate | {:.1} % |\n| collisions / km | {:.3} |\n| infractions / km | {:.3} |\n| km driven | {:.3} |\n| routes run | {} / {} |\n\n\
## Per scenario\n\n| scenario | DS | RC | IS | success % | coll/km | infr/km |\n|---|---|---|---|---|---|---|\n",
        r.policy,
        s.driving_score,
        s.route_completion,
        s.infraction_score,
        s.success_rate,
        s.collisions_per_km,
        s.infractions_per_km,
        s.km_driven,
        s.routes_run,
        s.routes_total
    );
    for (k, v) in &r.per_scenario {
        t += &format!(
            "| {k} | {:.2} | {:.2} | {:.3} | {:.1} | {:.3} | {:.3} |\n",
            v.driving_score,
            v.route_completion,
            v.infraction_score,
            v.success_rate,
            v.collisions_per_km,
            v.infractions_per_km
        );
    }
    t += "\n## Routes\n\n| id | scenario | RC | penalty | score | end | events |\n|---|---|---|---|---|---|---|\n";
    for x in &r.routes {
        let ev: Vec<String> = x.events.iter().map(|e| format!("{:?}", e.kind)).collect();
        t += &format!(
            "| {} | {} | {:.1} | {:.3} | {:.1} | {:?} | {}{} |\n",
            x.id,
            x.scenario,
            x.route_completion,
            x.infraction_penalty,
            x.score,
            x.end_reason,
            ev.join(", "),
            x.error
                .as_ref()
                .map(|e| format!(" error: {e}"))
                .unwrap_or_default()
        );
    }
    t
}
