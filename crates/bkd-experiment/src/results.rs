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

use bkd_distill::objective::Variant;
use bkd_tcp::Preset;
use serde::Serialize;

use super::config::ExperimentConfig;
use super::plan::CellKind;
use super::{CellMetrics, CellRecord, ExperimentError, Result};

mod behaviour;
pub mod floors;
mod plot;
mod selection;

pub use behaviour::{Behaviour, RouteEnds, TypeEnds, behaviours, type_ends};
use behaviour::{behaviour_markdown, eval_view, type_ends_markdown};
pub use plot::plot;
use selection::selection_markdown;

/// The plot's file name.
pub const PLOT: &str = "ds_vs_params.png";

/// Mean and sample standard deviation (n − 1; `None` for one value).
pub fn mean_std(v: &[f64]) -> (f64, Option<f64>) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let s =
        (v.len() > 1).then(|| (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    (m, s)
}

/// The per-route standard error of a mean over routes: sd(x) / sqrt(n)
/// (`bkd_eval::references::standard_error`, the one every closed-loop
/// report uses).
pub fn standard_error(x: &[f64]) -> Option<f64> {
    bkd_eval::references::standard_error(x)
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
    /// The ids of the cells aggregated, in plan order.
    pub cells: Vec<String>,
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
            per.entry(r.id).or_default().push(r.driving_score);
        }
    }
    let route_ds: BTreeMap<usize, f64> =
        per.into_iter().map(|(k, v)| (k, mean_std(&v).0)).collect();
    let rv: Vec<f64> = route_ds.values().copied().collect();
    let mut by_type: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for (_, m) in &ms {
        for r in &m.routes {
            by_type
                .entry(r.scenario.clone())
                .or_default()
                .push(r.driving_score);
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
        cells: ms.iter().map(|(c, _)| c.id.clone()).collect(),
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

/// The seed-level standard error of the difference of two rows' mean DS:
/// √(s_a²/n_a + s_b²/n_b) from each row's per-seed DS spread (the ± of the
/// main table); `None` unless both rows have two seeds or more.
pub fn seed_se(a: &Row, b: &Row) -> Option<f64> {
    let sd = |r: &Row| {
        r.stats
            .get("ds")
            .and_then(|x| x.1)
            .map(|s| (s, r.seeds.len()))
    };
    let ((sa, na), (sb, nb)) = (sd(a)?, sd(b)?);
    (na > 1 && nb > 1).then(|| (sa * sa / na as f64 + sb * sb / nb as f64).sqrt())
}

/// The reading of a paired difference: apart only when |Δ| > 2 route SE
/// (the rule of `docs/experiments.md`, "Results"); where both rows have
/// several seeds, whether the seed spread agrees (|Δ| > 2 seed SE).
fn verdict(a: &str, b: &str, diff: f64, se: Option<f64>, seed: Option<f64>) -> String {
    let seeds = |s: String| match seed {
        None => s,
        Some(x) if diff.abs() > 2.0 * x => {
            format!("{s}, and beyond 2 seed SE ({:.1}) too", 2.0 * x)
        }
        Some(x) => format!(
            "{s}, but within 2 seed SE ({:.1}): the seeds do not settle it",
            2.0 * x
        ),
    };
    match se {
        None => "one route or identical routes: no spread to judge by".into(),
        Some(se) if diff.abs() <= 2.0 * se => format!(
            "**within the per-route noise** (|Δ| = {:.1} ≤ 2 SE = {:.1}): this set cannot tell {a} and {b} apart",
            diff.abs(),
            2.0 * se
        ),
        Some(se) => seeds(format!(
            "{} ahead by more than 2 SE ({:.1} > {:.1})",
            if diff > 0.0 { a } else { b },
            diff.abs(),
            2.0 * se
        )),
    }
}

/// The pairs the noise table compares per student size: the paper's
/// claims (BucketKD over PlanKD over plain training, the full method over
/// each module alone) and the room distillation has (teacher − plain).
const PAIRS: [(Variant, Variant); 5] = [
    (Variant::Bucketkd, Variant::Plankd),
    (Variant::Bucketkd, Variant::None),
    (Variant::Plankd, Variant::None),
    (Variant::Bucketkd, Variant::BucketkdM1),
    (Variant::Bucketkd, Variant::BucketkdM2),
];

/// The `results.md` section "Is the difference larger than the noise?":
/// per student size, the teacher against the plain student and the
/// [`PAIRS`], paired per route ([`paired`]) with the seed SE beside
/// ([`seed_se`]); empty when no pair has both rows.
pub fn noise_markdown(rows: &[Row], sizes: &[Preset]) -> String {
    let find = |size: Preset, v: Variant| student_row(rows, size, v);
    let teacher = rows.iter().find(|r| r.teacher);
    let mut noise = String::new();
    let mut line = |size: Preset, a: &Row, b: &Row, an: &str, bn: &str| {
        if let Some((d, se, n)) = paired(a, b) {
            let seed = seed_se(a, b);
            noise.push_str(&format!(
                "| {size} | {an} − {bn} | {d:+.1} | {} | {} | {n} | {} |\n",
                se.map_or("-".into(), |x| format!("{x:.1}")),
                seed.map_or("-".into(), |x| format!("{x:.1}")),
                verdict(an, bn, d, se, seed)
            ));
        }
    };
    for &size in sizes {
        if let (Some(t), Some(p)) = (teacher, find(size, Variant::None)) {
            line(size, t, p, "teacher", "none");
        }
        for (a, b) in PAIRS {
            if let (Some(ra), Some(rb)) = (find(size, a), find(size, b)) {
                line(size, ra, rb, a.name(), b.name());
            }
        }
    }
    if noise.is_empty() {
        return noise;
    }
    format!(
        "\n## Is the difference larger than the noise?\n\nPaired on the same routes: Δ = mean over routes of (DS of A − DS of B), each route's DS averaged over seeds; route SE = std of the per-route differences / √routes. Two rows are called apart only when |Δ| > 2 route SE. The route SE does not see an offset a training seed gives every route, so where both rows have several seeds the seed SE (√(s_A²/n_A + s_B²/n_B) from the ± of the main table) says whether the seeds agree. The teacher − none row is the room distillation has: what a student that drove as the teacher would gain over plain training (a student may also pass its teacher).\n\n| student | A − B | Δ DS | route SE | seed SE | routes | reading |\n|---|---|---|---|---|---|---|\n{noise}"
    )
}

/// The student row of `size` and `variant`, if any.
fn student_row(rows: &[Row], size: Preset, v: Variant) -> Option<&Row> {
    rows.iter()
        .find(|r| !r.teacher && r.size == size && r.variant == v)
}

/// A row's label in the tables (`tcp-5.4m bucketkd`, `tcp-26.6m (teacher)`).
pub fn label(r: &Row) -> String {
    if r.teacher {
        format!("{} (teacher)", r.size)
    } else {
        format!("{} {}", r.size, r.variant)
    }
}

/// The main table of `results.md` (one row per model: DS, RC, success,
/// collisions and infractions per km, open-loop L2, DS as a share of the
/// teacher's, the route SE) followed, when the references were driven, by
/// the floor and ceiling section ([`floors::markdown`]): what `bkd
/// distill`'s main job prints and writes as `comparison.md`.
pub fn main_table(rows: &[Row], floors: Option<&super::references::Floors>) -> String {
    let teacher_ds = rows
        .iter()
        .find(|r| r.teacher)
        .and_then(|r| r.stats.get("ds"))
        .map(|x| x.0);
    let mut s = String::from(
        "## Main table\n\nMean ± sample standard deviation over seeds (no ± with one seed). DS, RC, success in %, per km of driving; L2 = mean waypoint L2 over the 4 horizons, m. Route SE = standard error of the DS from the per-route spread (std of the per-route DS, averaged over seeds, / √routes).\n\n",
    );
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
        s.push_str(&floors::markdown(rows, f));
    }
    s
}

/// The markdown of `results.md`; `behaviour` is [`behaviours`] of the same
/// records.
pub fn markdown(
    cfg: &ExperimentConfig,
    records: &[CellRecord],
    rows: &[Row],
    behaviour: &[Behaviour],
    by_type: &[TypeEnds],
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
                    super::data::routes_of(cfg, v).len(),
                    v.seed
                ),
                _ => String::new(),
            },
        ));
    }
    if !cfg.teacher.model.is_empty() || !cfg.students.model.is_empty() {
        s.push_str("**The architectures are overridden** (`[teacher.model]` / `[students.model]`): the preset names label rows, the parameter column is the real count.\n\n");
    }
    s.push_str(&main_table(rows, floors));
    // Ablation.
    let find = |size: Preset, v: Variant| student_row(rows, size, v);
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
    s.push_str(&noise_markdown(rows, &sizes));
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
    s.push_str(&type_ends_markdown(by_type, floors));
    s.push_str(&format!(
        "\n## Plot\n\n![DS against student parameters]({PLOT})\n\nDS (mean over seeds, bars: ± std) against parameters per variant; the teacher as a single point.\n"
    ));
    s.push_str("\n## Cells\n\nTraining curves are written by each training run (`runs/<cell>/curves/`). Seconds: wall clock spent on the cell over every invocation of the experiment that worked on it (the count in brackets when more than one).\n\n| cell | steps | DS | open-loop L2 | curves | evaluation | seconds |\n|---|---|---|---|---|---|---|\n");
    for r in records.iter().filter(|r| r.run.is_some()) {
        let run = r.run.clone().unwrap_or_default();
        let m = r.metrics.as_ref();
        let l2 = m
            .and_then(|m| m.open_loop_l2)
            .or_else(|| r.selection.as_ref().and_then(|x| x.ade));
        s.push_str(&format!(
            "| {} | {} | {} | {} | [loss]({run}/curves/loss.png), [val]({run}/curves/val.png) | [{}]({}/eval.md) | {:.0}{} |\n",
            r.id,
            r.steps,
            m.map_or("-".into(), |m| format!("{:.1}", m.driving_score)),
            l2.map_or("-".into(), |x| format!("{x:.3}")),
            r.eval.clone().unwrap_or_default(),
            r.eval.clone().unwrap_or_default(),
            r.seconds,
            if r.invocations > 1 {
                format!(" ({})", r.invocations)
            } else {
                String::new()
            },
        ));
    }
    s
}

/// What [`write`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// `OUT/results.md`.
    pub path: PathBuf,
    /// Its main table with the floor and ceiling section ([`main_table`]).
    pub main_table: String,
}

/// Writes `results.md`, `results.json` and the plot into `out`.
pub fn write(
    cfg: &ExperimentConfig,
    out: &Path,
    records: &[CellRecord],
    floors: Option<&super::references::Floors>,
) -> Result<Written> {
    let records = with_horizons(out, records);
    let records = &records[..];
    let rows = rows(cfg, records);
    let behaviour = behaviours(out, records);
    let by_type = type_ends(&behaviour, &rows);
    let md = markdown(cfg, records, &rows, &behaviour, &by_type, floors);
    let path = out.join("results.md");
    bkd_core::atomic::write(&path, md.as_bytes())?;
    let json = out.join("results.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "experiment": cfg.name, "rows": rows, "cells": records,
        "behaviour": behaviour, "behaviour_by_type": by_type, "references": floors,
    }))
    .map_err(|e| ExperimentError::json(&json, e))?;
    bkd_core::atomic::write(&json, text.as_bytes())?;
    if !rows.is_empty() {
        plot(
            &rows,
            floors.map(|f| (f.floor_ds, f.ceiling_ds)),
            &out.join(PLOT),
        )?;
    }
    Ok(Written {
        path,
        main_table: main_table(&rows, floors),
    })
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
mod tests;
