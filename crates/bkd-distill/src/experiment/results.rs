//! `results.md`, `results.json` and `ds_vs_params.png` from the cells'
//! done markers (`docs/experiments.md`, "Results"): the main table (per
//! size and variant, mean ± sample standard deviation over seeds), the
//! ablation table (Full / M1-only / M2-only), the teacher's row, the share
//! of the teacher's DS each student keeps, the per-route spread and paired
//! per-route comparisons, how each cell drives (start from stop on the
//! validation clips, how its routes ended), links to every run's training
//! curves.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bkd_core::objective::Variant;
use bkd_tcp::Preset;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::ExperimentConfig;
use super::plan::CellKind;
use super::{CellMetrics, CellRecord, ExperimentError, Result};

/// The plot's file name.
pub const PLOT: &str = "ds_vs_params.png";

/// The parts of a cell's `eval.json` ([`crate::eval::EvalReport`]) that the
/// report reads back; other fields are ignored.
#[derive(Debug, Deserialize)]
struct EvalView {
    open_loop: Option<OpenLoopView>,
}

#[derive(Debug, Deserialize)]
struct OpenLoopView {
    all: L2View,
    #[serde(default)]
    start_from_stop: Option<StopView>,
}

#[derive(Debug, Deserialize)]
struct L2View {
    l2: Vec<f64>,
}

#[derive(Debug, Deserialize)]
struct StopView {
    start_frames: usize,
    #[serde(with = "crate::log::json_f64")]
    start_recall: f64,
    hold_frames: usize,
    #[serde(with = "crate::log::json_f64")]
    hold_rate: f64,
}

fn eval_view(eval_json: &Path) -> Option<EvalView> {
    let text = std::fs::read_to_string(eval_json).ok()?;
    serde_json::from_str(&text).ok()
}

/// How one cell drives (`docs/evaluation.md`, "Start from stop"; bkd-sim's
/// route results): read back from its `eval.json` and its closed loop's
/// `results.json`; a part whose file is missing or unreadable is `None`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Behaviour {
    /// The cell id.
    pub cell: String,
    /// Stopped validation frames whose expert moves off, and the share on
    /// which the model also moves off (0–1).
    pub start: Option<(usize, f64)>,
    /// Stopped validation frames whose expert stays, and the share on which
    /// the model also stays (0–1).
    pub hold: Option<(usize, f64)>,
    /// The closed loop's routes by how they ended.
    pub routes: Option<RouteEnds>,
}

/// A closed loop's routes by how they ended, and its infraction counts.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RouteEnds {
    /// Routes driven.
    pub routes: usize,
    /// Reached the goal.
    pub completed: usize,
    /// Ended "agent blocked" (below 0.1 m/s for 60 s).
    pub blocked: usize,
    /// Ended in a route time-out.
    pub timed_out: usize,
    /// Ended otherwise (route deviation, policy error).
    pub other: usize,
    /// Red lights run.
    pub red_lights: usize,
    /// Scenario time-outs (over 60 s in a scenario's zone).
    pub scenario_timeouts: usize,
    /// Counted collisions of any kind.
    pub collisions: usize,
    /// Simulation steps driven over all routes (20 Hz).
    pub frames: u64,
}

impl RouteEnds {
    /// Counts `res`'s routes.
    pub fn of(res: &bkd_sim::eval::EvalResults) -> Self {
        use bkd_sim::metrics::{EndReason, EventKind};
        let mut e = RouteEnds::default();
        for r in &res.routes {
            e.routes += 1;
            e.frames += r.frames;
            match r.end_reason {
                EndReason::Completed => e.completed += 1,
                EndReason::AgentBlocked => e.blocked += 1,
                EndReason::RouteTimeout => e.timed_out += 1,
                _ => e.other += 1,
            }
            for ev in &r.events {
                match ev.kind {
                    EventKind::RedLight => e.red_lights += 1,
                    EventKind::ScenarioTimeout => e.scenario_timeouts += 1,
                    k if k.is_collision() => e.collisions += 1,
                    _ => {}
                }
            }
        }
        e
    }
}

/// Each evaluated cell's [`Behaviour`], in plan order.
pub fn behaviours(out: &Path, records: &[CellRecord]) -> Vec<Behaviour> {
    records
        .iter()
        .filter(|r| r.metrics.is_some())
        .filter_map(|r| {
            let eval = out.join(r.eval.as_deref()?);
            let stop = eval_view(&eval.join("eval.json"))
                .and_then(|v| v.open_loop)
                .and_then(|o| o.start_from_stop);
            let routes = std::fs::read_to_string(eval.join("closed_loop").join("results.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<bkd_sim::eval::EvalResults>(&t).ok())
                .map(|res| RouteEnds::of(&res));
            Some(Behaviour {
                cell: r.id.clone(),
                start: stop.as_ref().map(|s| (s.start_frames, s.start_recall)),
                hold: stop.as_ref().map(|s| (s.hold_frames, s.hold_rate)),
                routes,
            })
        })
        .collect()
}

/// `share` (0–1) as a percentage with its frame count, `-` where there is
/// none.
fn share(x: Option<(usize, f64)>) -> String {
    match x {
        Some((n, v)) if n > 0 && v.is_finite() => format!("{:.1} % of {n}", 100.0 * v),
        Some((0, _)) => "no frames".into(),
        _ => "-".into(),
    }
}

/// The "How each cell drives" section.
fn behaviour_markdown(b: &[Behaviour]) -> String {
    let mut s = String::from(
        "\n## How each cell drives\n\nOpen loop on the validation clips, on the frames where the ego is stopped: the share on which the model's trajectory moves off when the expert's does, and stays when the expert's stays (the controller's rule: desired speed at or above its brake speed; `docs/evaluation.md`, \"Start from stop\"). Closed loop: how the routes ended, red lights run, scenario time-outs (over 60 s in a scenario's zone), counted collisions, and the simulation steps driven (20 Hz; a blocked route runs to its time-out).\n\n| cell | stopped, expert moves off: moves | stopped, expert stays: stays | completed | blocked | route time-out | other end | red lights | scenario time-outs | collisions | steps |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for x in b {
        let r = x.routes.as_ref();
        let n = |f: fn(&RouteEnds) -> usize| r.map_or("-".into(), |r| f(r).to_string());
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            x.cell,
            share(x.start),
            share(x.hold),
            n(|r| r.completed),
            n(|r| r.blocked),
            n(|r| r.timed_out),
            n(|r| r.other),
            n(|r| r.red_lights),
            n(|r| r.scenario_timeouts),
            n(|r| r.collisions),
            r.map_or("-".into(), |r| r.frames.to_string()),
        ));
    }
    s
}

/// Mean and sample standard deviation (n − 1; `None` for one value).
pub fn mean_std(v: &[f64]) -> (f64, Option<f64>) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let s =
        (v.len() > 1).then(|| (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    (m, s)
}

/// The per-route standard error of a mean over routes: sd(x) / sqrt(n)
/// (`bkd_sim::references::standard_error`, the one every closed-loop
/// report uses).
pub fn standard_error(x: &[f64]) -> Option<f64> {
    bkd_sim::references::standard_error(x)
}

/// A row's aggregated numbers.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Preset.
    pub size: Preset,
    /// Variant (`none` for the teacher).
    pub variant: Variant,
    /// Whether this is the teacher.
    pub teacher: bool,
    /// Seeds aggregated.
    pub seeds: Vec<u64>,
    /// Parameters.
    pub parameters: i64,
    /// (mean, std) of DS, RC, success, collisions/km, infractions/km,
    /// open-loop L2, safety-frame L2, by name.
    pub stats: BTreeMap<String, (f64, Option<f64>)>,
    /// Per-route DS averaged over the seeds, by route id.
    pub route_ds: BTreeMap<usize, f64>,
    /// Standard error of the row's DS from the per-route spread.
    pub route_se: Option<f64>,
    /// Open-loop L2 per horizon (waypoint 1 … T), mean over the seeds
    /// that recorded it, metres.
    pub horizons: Option<Vec<f64>>,
    /// DS per scenario type: mean over its routes and the seeds.
    pub scenario_ds: BTreeMap<String, f64>,
}

const COLS: [&str; 7] = [
    "ds",
    "rc",
    "success",
    "collisions_km",
    "infractions_km",
    "l2",
    "safety_l2",
];

fn values(m: &CellMetrics) -> [Option<f64>; 7] {
    [
        Some(m.driving_score),
        Some(m.route_completion),
        Some(m.success_rate),
        Some(m.collisions_per_km),
        Some(m.infractions_per_km),
        m.open_loop_l2,
        m.safety_l2,
    ]
}

fn row(size: Preset, variant: Variant, teacher: bool, cells: &[&CellRecord]) -> Option<Row> {
    let ms: Vec<(&CellRecord, &CellMetrics)> = cells
        .iter()
        .filter_map(|c| c.metrics.as_ref().map(|m| (*c, m)))
        .collect();
    if ms.is_empty() {
        return None;
    }
    let mut stats = BTreeMap::new();
    for (k, name) in COLS.iter().enumerate() {
        let v: Vec<f64> = ms.iter().filter_map(|(_, m)| values(m)[k]).collect();
        if !v.is_empty() {
            stats.insert(name.to_string(), mean_std(&v));
        }
    }
    let mut per: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for (_, m) in &ms {
        for r in &m.routes {
            per.entry(r.id).or_default().push(r.score);
        }
    }
    let route_ds: BTreeMap<usize, f64> =
        per.into_iter().map(|(k, v)| (k, mean_std(&v).0)).collect();
    let rv: Vec<f64> = route_ds.values().copied().collect();
    let mut by_type: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (_, m) in &ms {
        for r in &m.routes {
            by_type.entry(r.scenario.clone()).or_default().push(r.score);
        }
    }
    let hs: Vec<&Vec<f64>> = ms
        .iter()
        .filter_map(|(_, m)| m.open_loop_l2_horizons.as_ref())
        .collect();
    let horizons = match hs.first() {
        Some(first) if hs.iter().all(|h| h.len() == first.len()) => Some(
            (0..first.len())
                .map(|k| hs.iter().map(|h| h[k]).sum::<f64>() / hs.len() as f64)
                .collect(),
        ),
        _ => None,
    };
    Some(Row {
        size,
        variant,
        teacher,
        seeds: ms
            .iter()
            .filter_map(|(c, _)| match c.kind {
                CellKind::Student { seed, .. } => Some(seed),
                _ => None,
            })
            .collect(),
        parameters: ms[0].1.parameters,
        stats,
        route_ds,
        route_se: standard_error(&rv),
        horizons,
        scenario_ds: by_type
            .into_iter()
            .map(|(k, v)| (k, mean_std(&v).0))
            .collect(),
    })
}

/// Every row: the teacher first, then students by size (largest first) and
/// variant (config order).
pub fn rows(cfg: &ExperimentConfig, records: &[CellRecord]) -> Vec<Row> {
    let mut out = Vec::new();
    let teacher: Vec<&CellRecord> = records
        .iter()
        .filter(|r| matches!(r.kind, CellKind::Teacher { .. }))
        .collect();
    if let Some(r) = row(cfg.teacher.preset, Variant::None, true, &teacher) {
        out.push(r);
    }
    let mut sizes = cfg.students.sizes.clone();
    sizes.sort();
    sizes.dedup();
    for size in sizes {
        for run in &cfg.students.runs {
            let cells: Vec<&CellRecord> = records
                .iter()
                .filter(|r| {
                    matches!(r.kind, CellKind::Student { size: s, variant: v, .. } if s == size && v == run.variant)
                })
                .collect();
            if let Some(r) = row(size, run.variant, false, &cells) {
                out.push(r);
            }
        }
    }
    out
}

fn pm(s: Option<&(f64, Option<f64>)>, digits: usize) -> String {
    match s {
        None => "-".into(),
        Some((m, None)) => format!("{m:.digits$}"),
        Some((m, Some(sd))) => format!("{m:.digits$} ± {sd:.digits$}"),
    }
}

/// A paired per-route comparison of two rows on the routes both drove:
/// (mean difference a − b, its standard error, routes).
pub fn paired(a: &Row, b: &Row) -> Option<(f64, Option<f64>, usize)> {
    let d: Vec<f64> = a
        .route_ds
        .iter()
        .filter_map(|(k, x)| b.route_ds.get(k).map(|y| x - y))
        .collect();
    if d.is_empty() {
        return None;
    }
    let (m, _) = mean_std(&d);
    Some((m, standard_error(&d), d.len()))
}

fn verdict(a: &str, b: &str, diff: f64, se: Option<f64>) -> String {
    match se {
        None => "one route or identical routes: no spread to judge by".into(),
        Some(se) if diff.abs() <= 2.0 * se => format!(
            "**within the per-route noise** (|Δ| = {:.1} ≤ 2 SE = {:.1}): this set cannot tell {a} and {b} apart",
            diff.abs(),
            2.0 * se
        ),
        Some(se) => format!(
            "{} ahead by more than 2 SE ({:.1} > {:.1})",
            if diff > 0.0 { a } else { b },
            diff.abs(),
            2.0 * se
        ),
    }
}

/// A row's label in the tables (`tcp-5.4m bucketkd`, `tcp-26.6m (teacher)`).
pub fn label(r: &Row) -> String {
    if r.teacher {
        format!("{} (teacher)", r.size)
    } else {
        format!("{} {}", r.size, r.variant)
    }
}

/// The markdown of `results.md`; `behaviour` is [`behaviours`] of the same
/// records.
pub fn markdown(
    cfg: &ExperimentConfig,
    records: &[CellRecord],
    rows: &[Row],
    behaviour: &[Behaviour],
    floors: Option<&super::references::Floors>,
) -> String {
    let mut s = format!("# Experiment `{}`\n\n", cfg.name);
    let data = records.iter().find_map(|r| r.data.as_ref());
    if let Some(d) = data {
        s.push_str(&format!(
            "Input {}×{}; {} training clips ({} samples, seed {}), {} validation clips ({} samples, seed {}); {} closed-loop routes (seed {}, no route seed equals a clip seed). Open-loop columns are on the validation clips; closed-loop columns on the routes. Hyper-parameters come from the config and were chosen on the validation clips{} only.\n\n",
            cfg.image.height,
            cfg.image.width,
            d.train_clips.len(),
            d.train_samples,
            cfg.data.train_seed,
            d.val_clips.len(),
            d.val_samples,
            cfg.data.val_seed,
            d.routes.len(),
            cfg.routes.seed,
            match &cfg.validation_routes {
                Some(v) if cfg.students.select.iter().any(|x| x.metric.drives()) => format!(
                    " and on {} validation routes (seed {}, none of them a test route)",
                    super::data::routes(v.per_type, v.seed, v.limit).len(),
                    v.seed
                ),
                _ => String::new(),
            },
        ));
    }
    if !cfg.teacher.model.is_empty() || !cfg.students.model.is_empty() {
        s.push_str("**The architectures are overridden** (`[teacher.model]` / `[students.model]`): the preset names label rows, the parameter column is the real count.\n\n");
    }
    let teacher_ds = rows
        .iter()
        .find(|r| r.teacher)
        .and_then(|r| r.stats.get("ds"))
        .map(|x| x.0);
    s.push_str("## Main table\n\nMean ± sample standard deviation over seeds (no ± with one seed). DS, RC, success in %, per km of driving; L2 = mean waypoint L2 over the 4 horizons, m. Route SE = standard error of the DS from the per-route spread (std of the per-route DS, averaged over seeds, / √routes).\n\n");
    s.push_str("| model | seeds | params | DS | RC | success | collisions/km | infractions/km | open-loop L2 | safety-frame L2 | DS / teacher DS | route SE |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let ds = r.stats.get("ds").map(|x| x.0);
        let share = match (ds, teacher_ds) {
            (Some(d), Some(t)) if t > 0.0 => format!("{:.0} %", 100.0 * d / t),
            _ => "-".into(),
        };
        s.push_str(&format!(
            "| {} | {} | {:.2}M | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            label(r),
            if r.teacher {
                "-".into()
            } else {
                r.seeds.len().to_string()
            },
            r.parameters as f64 / 1e6,
            pm(r.stats.get("ds"), 1),
            pm(r.stats.get("rc"), 1),
            pm(r.stats.get("success"), 1),
            pm(r.stats.get("collisions_km"), 2),
            pm(r.stats.get("infractions_km"), 2),
            pm(r.stats.get("l2"), 3),
            pm(r.stats.get("safety_l2"), 3),
            share,
            r.route_se.map_or("-".into(), |x| format!("{x:.1}")),
        ));
    }
    if let Some(f) = floors {
        s.push_str(&super::references::markdown(rows, f));
    }
    // Ablation.
    let find = |size: Preset, v: Variant| {
        rows.iter()
            .find(|r| !r.teacher && r.size == size && r.variant == v)
    };
    let mut sizes: Vec<Preset> = rows.iter().filter(|r| !r.teacher).map(|r| r.size).collect();
    sizes.dedup();
    let mut abl = String::new();
    for &size in &sizes {
        for (name, v) in [
            ("Full (M1 + M2)", Variant::Bucketkd),
            ("M1 only", Variant::BucketkdM1),
            ("M2 only", Variant::BucketkdM2),
        ] {
            if let Some(r) = find(size, v) {
                abl.push_str(&format!(
                    "| {size} | {name} | {} | {} | {} | {} | {} | {} | {} |\n",
                    r.seeds.len(),
                    pm(r.stats.get("ds"), 1),
                    pm(r.stats.get("rc"), 1),
                    pm(r.stats.get("success"), 1),
                    pm(r.stats.get("collisions_km"), 2),
                    pm(r.stats.get("l2"), 3),
                    pm(r.stats.get("safety_l2"), 3),
                ));
            }
        }
    }
    if !abl.is_empty() {
        s.push_str("\n## Ablation\n\n| student | modules | seeds | DS | RC | success | collisions/km | open-loop L2 | safety-frame L2 |\n|---|---|---|---|---|---|---|---|---|\n");
        s.push_str(&abl);
    }
    s.push_str(&selection_markdown(cfg, records));
    // Noise: paired per-route comparisons.
    let pairs = [
        (Variant::Bucketkd, Variant::Plankd),
        (Variant::Bucketkd, Variant::None),
        (Variant::Plankd, Variant::None),
        (Variant::Bucketkd, Variant::BucketkdM1),
        (Variant::Bucketkd, Variant::BucketkdM2),
    ];
    let mut noise = String::new();
    for &size in &sizes {
        for (a, b) in pairs {
            if let (Some(ra), Some(rb)) = (find(size, a), find(size, b))
                && let Some((d, se, n)) = paired(ra, rb)
            {
                noise.push_str(&format!(
                    "| {size} | {a} − {b} | {d:+.1} | {} | {n} | {} |\n",
                    se.map_or("-".into(), |x| format!("{x:.1}")),
                    verdict(a.name(), b.name(), d, se)
                ));
            }
        }
    }
    if !noise.is_empty() {
        s.push_str("\n## Is the difference larger than the noise?\n\nPaired on the same routes: Δ = mean over routes of (DS of A − DS of B), each route's DS averaged over seeds; SE = std of the per-route differences / √routes. Two rows are called apart only when |Δ| > 2 SE. Seed-to-seed spread is the ± of the main table.\n\n| student | A − B | Δ DS | SE | routes | reading |\n|---|---|---|---|---|---|\n");
        s.push_str(&noise);
    }
    if !behaviour.is_empty() {
        s.push_str(&behaviour_markdown(behaviour));
    }
    // Open loop per horizon: a student that learns only its first
    // waypoints shows here, not in the mean.
    if rows.iter().any(|r| r.horizons.is_some()) {
        let n = rows
            .iter()
            .filter_map(|r| r.horizons.as_ref().map(Vec::len))
            .max()
            .unwrap_or(0);
        s.push_str("\n## Open loop per horizon\n\nWaypoint L2 on the validation clips at each predicted waypoint (0.5 s apart), m, mean over the seeds.\n\n| model |");
        for k in 1..=n {
            s.push_str(&format!(" wp {k} ({:.1} s) |", 0.5 * k as f64));
        }
        s.push_str(&format!("\n|---|{}\n", "---|".repeat(n)));
        for r in rows {
            s.push_str(&format!("| {} |", label(r)));
            for k in 0..n {
                let v = r.horizons.as_ref().and_then(|h| h.get(k));
                s.push_str(&v.map_or(" - |".into(), |x| format!(" {x:.3} |")));
            }
            s.push('\n');
        }
    }
    // Where the points go: DS per scenario type.
    let types: std::collections::BTreeSet<&String> =
        rows.iter().flat_map(|r| r.scenario_ds.keys()).collect();
    if !types.is_empty() {
        s.push_str("\n## DS per scenario type\n\nMean DS over the routes of each scenario type and the seeds.\n\n| model |");
        for t in &types {
            s.push_str(&format!(" {t} |"));
        }
        s.push_str(&format!("\n|---|{}\n", "---|".repeat(types.len())));
        let reference = |name: &str, m: &BTreeMap<String, f64>| {
            let mut line = format!("| {name} (privileged reference) |");
            for t in &types {
                let v = m.get(*t);
                line.push_str(&v.map_or(" - |".into(), |x| format!(" {x:.1} |")));
            }
            line + "\n"
        };
        if let Some(f) = floors {
            s.push_str(&reference("blind floor", &f.floor_scenario));
        }
        for r in rows {
            s.push_str(&format!("| {} |", label(r)));
            for t in &types {
                let v = r.scenario_ds.get(*t);
                s.push_str(&v.map_or(" - |".into(), |x| format!(" {x:.1} |")));
            }
            s.push('\n');
        }
        if let Some(f) = floors {
            s.push_str(&reference("oracle ceiling", &f.ceiling_scenario));
        }
    }
    s.push_str(&format!(
        "\n## Plot\n\n![DS against student parameters]({PLOT})\n\nDS (mean over seeds, bars: ± std) against parameters per variant; the teacher as a single point.\n"
    ));
    s.push_str("\n## Cells\n\nTraining curves are written by each training run (`runs/<cell>/curves/`).\n\n| cell | steps | DS | open-loop L2 | curves | evaluation | seconds |\n|---|---|---|---|---|---|---|\n");
    for r in records.iter().filter(|r| r.run.is_some()) {
        let run = r.run.clone().unwrap_or_default();
        let m = r.metrics.as_ref();
        let l2 = m
            .and_then(|m| m.open_loop_l2)
            .or_else(|| r.selection.as_ref().and_then(|x| x.ade));
        s.push_str(&format!(
            "| {} | {} | {} | {} | [loss]({run}/curves/loss.png), [val]({run}/curves/val.png) | [{}]({}/eval.md) | {:.0} |\n",
            r.id,
            r.steps,
            m.map_or("-".into(), |m| format!("{:.1}", m.driving_score)),
            l2.map_or("-".into(), |x| format!("{x:.3}")),
            r.eval.clone().unwrap_or_default(),
            r.eval.clone().unwrap_or_default(),
            r.seconds,
        ));
    }
    s
}

/// The `[students.select]` section: every candidate's validation numbers
/// and the value chosen per student size (empty without a selection).
fn selection_markdown(cfg: &ExperimentConfig, records: &[CellRecord]) -> String {
    let mut s = String::new();
    if !cfg.students.select.is_empty() {
        s.push_str(if cfg.students.select.iter().any(|x| x.metric.drives()) {
            "\n## Chosen on the validation clips and routes\n"
        } else {
            "\n## Chosen on the validation clips\n"
        });
    }
    for (spec, sel) in cfg.students.select.iter().enumerate() {
        s.push_str(&selection_table(cfg, spec, sel, records));
    }
    s
}

/// One `[[students.select]]`'s table.
fn selection_table(
    cfg: &ExperimentConfig,
    spec: usize,
    sel: &super::SelectSpec,
    records: &[CellRecord],
) -> String {
    let apply_to = sel
        .apply_to
        .iter()
        .map(|v| v.name())
        .collect::<Vec<_>>()
        .join(", ");
    let driven = match (&cfg.validation_routes, sel.metric.drives()) {
        (Some(v), true) => Some(v),
        _ => None,
    };
    let mut s = match driven {
        None => format!(
            "\n`{}` for {apply_to}: {} seed {} trained once per value (the students' budget), evaluated open loop on the validation clips only (never driven on the routes); the lowest validation {} (the first on a tie) is set in every cell of {apply_to}. L2 per horizon in m.\n\n| student | {} | ADE | FDE | L2 per horizon | samples | chosen |\n|---|---|---|---|---|---|---|\n",
            sel.key,
            sel.variant,
            sel.seed,
            sel.metric.name().to_uppercase(),
            sel.key,
        ),
        Some(v) => format!(
            "\n`{}` for {apply_to}: {} seed {} trained once per value (the students' budget), evaluated open loop on the validation clips and driven on the validation routes (seed {}, {} per type; never on the test routes); the highest validation-route DS (the first on a tie) is set in every cell of {apply_to}. L2 per horizon in m.\n\n| student | {} | validation-route DS | RC | routes | ADE | FDE | L2 per horizon | samples | chosen |\n|---|---|---|---|---|---|---|---|---|---|\n",
            sel.key, sel.variant, sel.seed, v.seed, v.per_type, sel.key,
        ),
    };
    let mut sizes = cfg.students.sizes.clone();
    sizes.sort();
    sizes.dedup();
    for size in sizes {
        let chosen = super::choose(spec, sel, size, records).ok().flatten();
        for r in records {
            let (
                CellKind::Select {
                    spec: i,
                    size: sz,
                    value,
                    ..
                },
                Some(x),
            ) = (r.kind, &r.selection)
            else {
                continue;
            };
            if (i, sz) != (spec, size) {
                continue;
            }
            let f = |v: Option<f64>| v.map_or("not finite".into(), |v| format!("{v:.3}"));
            let drive = if driven.is_some() {
                let g = |v: Option<f64>| v.map_or("not finite".into(), |v| format!("{v:.1}"));
                format!("{} | {} | {} | ", g(x.ds), g(x.rc), x.routes)
            } else {
                String::new()
            };
            s.push_str(&format!(
                "| {size} | {} | {drive}{} | {} | {} | {} | {} |\n",
                x.value,
                f(x.ade),
                f(x.fde),
                x.l2.iter()
                    .map(|v| format!("{v:.3}"))
                    .collect::<Vec<_>>()
                    .join(" / "),
                x.samples,
                if chosen == Some(value) { "**yes**" } else { "" },
            ));
        }
        if chosen.is_none() {
            s.push_str(&format!(
                "\n{size}: not chosen yet (a candidate is not done).\n"
            ));
        }
    }
    s
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    crate::Error::Plot {
        path: path.to_path_buf(),
        detail: e.to_string(),
    }
    .into()
}

/// Draws DS (mean ± std over seeds) against parameters (millions), one
/// line per variant, the teacher as a point.
pub fn plot(rows: &[Row], path: &Path) -> Result<()> {
    crate::curves::register_font();
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}.png", std::process::id()));
    {
        let root = BitMapBackend::new(&tmp, (1000, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let xs: Vec<f64> = rows.iter().map(|r| r.parameters as f64 / 1e6).collect();
        let x1 = xs.iter().cloned().fold(1.0f64, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .caption("Driving score against parameters", ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x1, 0.0..105.0)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("parameters (millions)")
            .y_desc("driving score")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        let mut variants: Vec<Variant> = Vec::new();
        for r in rows.iter().filter(|r| !r.teacher) {
            if !variants.contains(&r.variant) {
                variants.push(r.variant);
            }
        }
        let mut series: Vec<(String, Vec<&Row>, RGBAColor)> = variants
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let mut pts: Vec<&Row> = rows
                    .iter()
                    .filter(|r| !r.teacher && r.variant == *v)
                    .collect();
                pts.sort_by_key(|r| r.parameters);
                (v.name().to_string(), pts, Palette99::pick(k).to_rgba())
            })
            .collect();
        if let Some(t) = rows.iter().find(|r| r.teacher) {
            series.push((format!("teacher {}", t.size), vec![t], BLACK.to_rgba()));
        }
        for (name, pts, color) in &series {
            let xy: Vec<(f64, f64)> = pts
                .iter()
                .filter_map(|r| r.stats.get("ds").map(|d| (r.parameters as f64 / 1e6, d.0)))
                .collect();
            chart
                .draw_series(LineSeries::new(xy.clone(), color.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label(name.clone())
                .legend({
                    let c = *color;
                    move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            chart
                .draw_series(xy.iter().map(|p| Circle::new(*p, 5, color.filled())))
                .map_err(|e| plot_err(path, e))?;
            for r in pts {
                if let Some((m, Some(sd))) = r.stats.get("ds") {
                    let x = r.parameters as f64 / 1e6;
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(x, m - sd), (x, m + sd)],
                            color.stroke_width(2),
                        )))
                        .map_err(|e| plot_err(path, e))?;
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| ExperimentError::io(path, e))?;
    Ok(())
}

/// Writes `results.md`, `results.json` and the plot into `out`; returns
/// the path of `results.md`.
pub fn write(
    cfg: &ExperimentConfig,
    out: &Path,
    records: &[CellRecord],
    floors: Option<&super::references::Floors>,
) -> Result<PathBuf> {
    let records = with_horizons(out, records);
    let records = &records[..];
    let rows = rows(cfg, records);
    let behaviour = behaviours(out, records);
    let md = markdown(cfg, records, &rows, &behaviour, floors);
    let path = out.join("results.md");
    crate::state::write_atomic(&path, md.as_bytes())?;
    let json = out.join("results.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "experiment": cfg.name, "rows": rows, "cells": records,
        "behaviour": behaviour, "references": floors,
    }))
    .map_err(|e| ExperimentError::json(&json, e))?;
    crate::state::write_atomic(&json, text.as_bytes())?;
    if !rows.is_empty() {
        plot(&rows, &out.join(PLOT))?;
    }
    Ok(path)
}

/// `records` with the per-horizon open-loop L2 filled in from each cell's
/// `eval.json` where its done marker predates that field (a marker stays
/// as written; an unreadable `eval.json` leaves the field empty).
fn with_horizons(out: &Path, records: &[CellRecord]) -> Vec<CellRecord> {
    records
        .iter()
        .cloned()
        .map(|mut r| {
            if let (Some(m), Some(eval)) = (r.metrics.as_mut(), r.eval.as_deref())
                && m.open_loop_l2_horizons.is_none()
            {
                m.open_loop_l2_horizons = horizons_of(&out.join(eval).join("eval.json"));
            }
            r
        })
        .collect()
}

fn horizons_of(eval_json: &Path) -> Option<Vec<f64>> {
    let h = eval_view(eval_json)?.open_loop?.all.l2;
    (!h.is_empty()).then_some(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_and_standard_error() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12);
        assert!((s.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(mean_std(&[4.0]).1, None);
        assert!((standard_error(&[1.0, 2.0, 3.0]).unwrap() - 1.0 / 3f64.sqrt()).abs() < 1e-12);
    }

    fn record(
        id: &str,
        seed: u64,
        horizons: Option<Vec<f64>>,
        routes: &[(&str, f64)],
    ) -> CellRecord {
        CellRecord {
            id: id.into(),
            kind: CellKind::Student {
                size: Preset::Tcp5m,
                variant: Variant::Bucketkd,
                seed,
            },
            key: "k".into(),
            data: None,
            run: None,
            weights: None,
            eval: Some(format!("cells/{id}/eval")),
            steps: 1,
            train: None,
            metrics: Some(CellMetrics {
                parameters: 10,
                driving_score: 50.0,
                route_completion: 90.0,
                infraction_score: 0.5,
                success_rate: 0.0,
                collisions_per_km: 0.0,
                infractions_per_km: 0.0,
                routes: routes
                    .iter()
                    .enumerate()
                    .map(|(k, (t, d))| super::super::RouteScore {
                        id: k,
                        scenario: (*t).into(),
                        score: *d,
                    })
                    .collect(),
                open_loop_l2: Some(1.0),
                open_loop_l2_horizons: horizons,
                open_loop_samples: 1,
                safety_l2: None,
                safety_frames: 0,
            }),
            selection: None,
            seconds: 0.0,
        }
    }

    #[test]
    fn horizons_are_read_back_for_old_markers_and_tabulated() {
        let dir = tempfile::tempdir().unwrap();
        let eval = dir.path().join("cells/a/eval");
        std::fs::create_dir_all(&eval).unwrap();
        std::fs::write(
            eval.join("eval.json"),
            r#"{"open_loop": {"all": {"l2": [0.5, 1.0, 2.0, 4.0]}}}"#,
        )
        .unwrap();
        let old = record("a", 0, None, &[("X", 40.0), ("Y", 100.0), ("X", 60.0)]);
        let new = record(
            "b",
            1,
            Some(vec![0.5, 1.0, 1.0, 2.0]),
            &[("X", 20.0), ("Y", 80.0)],
        );
        let no_file = record("c", 2, None, &[]);
        let filled = with_horizons(dir.path(), &[old, new, no_file]);
        let h = |k: usize| {
            filled[k]
                .metrics
                .as_ref()
                .unwrap()
                .open_loop_l2_horizons
                .clone()
        };
        assert_eq!(h(0), Some(vec![0.5, 1.0, 2.0, 4.0]), "read from eval.json");
        assert_eq!(
            h(1),
            Some(vec![0.5, 1.0, 1.0, 2.0]),
            "the marker's own kept"
        );
        assert_eq!(h(2), None, "no eval.json: left empty");
        let r = row(
            Preset::Tcp5m,
            Variant::Bucketkd,
            false,
            &[&filled[0], &filled[1]],
        )
        .unwrap();
        assert_eq!(r.horizons, Some(vec![0.5, 1.0, 1.5, 3.0]));
        // X: 40, 60 (seed 0) and 20 (seed 1); Y: 100 and 80.
        assert_eq!(r.scenario_ds["X"], 40.0);
        assert_eq!(r.scenario_ds["Y"], 90.0);
    }

    fn route(
        id: usize,
        end: bkd_sim::metrics::EndReason,
        events: &[bkd_sim::metrics::EventKind],
    ) -> bkd_sim::metrics::RouteResult {
        bkd_sim::metrics::RouteResult {
            id,
            scenario: "X".into(),
            seed: 0,
            length_m: 100.0,
            route_completion: 100.0,
            infraction_penalty: 1.0,
            score: 100.0,
            success: true,
            end_reason: end,
            events: events
                .iter()
                .map(|&kind| bkd_sim::metrics::Event {
                    kind,
                    frame: 1,
                    x: 0.0,
                    y: 0.0,
                    actor: None,
                    value: None,
                    detail: String::new(),
                })
                .collect(),
            frames: 100 * (id as u64 + 1),
            outside_m: 0.0,
            error: None,
        }
    }

    #[test]
    fn behaviour_is_read_back_from_the_cells_files() {
        use bkd_sim::metrics::{EndReason as E, EventKind as K};
        let dir = tempfile::tempdir().unwrap();
        let eval = dir.path().join("cells/a/eval");
        std::fs::create_dir_all(eval.join("closed_loop")).unwrap();
        std::fs::write(
            eval.join("eval.json"),
            r#"{"open_loop": {"all": {"l2": [1.0]}, "start_from_stop": {"stopped_speed_mps": 0.1, "brake_speed_mps": 0.4, "start_frames": 40, "start_recall": 0.75, "hold_frames": 0, "hold_rate": "NaN", "start": {}}}}"#,
        )
        .unwrap();
        let routes = vec![
            route(0, E::Completed, &[K::RedLight, K::CollisionVehicle]),
            route(1, E::AgentBlocked, &[K::ScenarioTimeout, K::AgentBlocked]),
            route(2, E::RouteTimeout, &[K::CollisionStatic, K::RedLight]),
            route(3, E::RouteDeviation, &[]),
        ];
        let res = bkd_sim::eval::EvalResults {
            policy: "tcp".into(),
            summary: bkd_sim::metrics::summarise(&routes, 4),
            per_scenario: BTreeMap::new(),
            routes,
        };
        std::fs::write(
            eval.join("closed_loop/results.json"),
            serde_json::to_string(&res).unwrap(),
        )
        .unwrap();
        // an evaluated cell with nothing on disk, and one without evaluation
        let missing = record("b", 1, None, &[]);
        let mut unevaluated = record("c", 2, None, &[]);
        unevaluated.eval = None;
        let b = behaviours(
            dir.path(),
            &[record("a", 0, None, &[]), missing, unevaluated],
        );
        assert_eq!(b.len(), 2);
        assert_eq!(b[0].start, Some((40, 0.75)));
        assert_eq!(b[0].hold.map(|h| h.0), Some(0));
        assert_eq!(
            b[0].routes,
            Some(RouteEnds {
                routes: 4,
                completed: 1,
                blocked: 1,
                timed_out: 1,
                other: 1,
                red_lights: 2,
                scenario_timeouts: 1,
                collisions: 2,
                frames: 1000,
            })
        );
        assert_eq!((b[1].start, b[1].routes.as_ref()), (None, None));
        let md = behaviour_markdown(&b);
        assert!(
            md.contains("| a | 75.0 % of 40 | no frames | 1 | 1 | 1 | 1 | 2 | 1 | 2 | 1000 |"),
            "{md}"
        );
        assert!(
            md.contains("| b | - | - | - | - | - | - | - | - | - | - |"),
            "{md}"
        );
    }

    #[test]
    fn verdict_calls_within_noise() {
        assert!(verdict("a", "b", 1.0, Some(1.0)).contains("within"));
        assert!(verdict("a", "b", -3.0, Some(1.0)).starts_with("b ahead"));
    }
}
