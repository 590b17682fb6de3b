//! The blind floor and the oracle ceiling beside a model's closed loop
//! (`docs/evaluation.md`, "Floor and ceiling"): both references driven on
//! the model's routes with its controller options
//! ([`super::run_references`]), and the model's position between them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bkd_sim::metrics::Summary as SimSummary;
use bkd_sim::scenario::RouteSpec;
use serde::{Deserialize, Serialize};

use super::{CEILING_DIR, FLOOR_DIR, Position, ReferenceConfig, References, run_references};
use crate::{ClosedLoopSpec, Error, Result, RouteScore};
use bkd_sim::eval::EvalResults;

/// Floor and ceiling on a model's route set, and where the model stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceReport {
    /// The folder of the two bkd-sim runs (`blind/`, `oracle/`).
    pub dir: PathBuf,
    /// The blind floor over all routes.
    pub floor: SimSummary,
    /// The oracle ceiling over all routes.
    pub ceiling: SimSummary,
    /// The floor per scenario type.
    pub floor_per_scenario: BTreeMap<String, SimSummary>,
    /// The ceiling per scenario type.
    pub ceiling_per_scenario: BTreeMap<String, SimSummary>,
    /// The floor's routes.
    pub floor_routes: Vec<RouteScore>,
    /// The ceiling's routes.
    pub ceiling_routes: Vec<RouteScore>,
    /// The model between them (share of floor→ceiling, DS − floor and its
    /// paired SE).
    pub position: Position,
}

/// Drives the references on `routes` (those of `spec`) into `dir` with
/// `spec`'s controller options, criteria, top-down setting and workers
/// (resumed route by route, so several models on one route set share one
/// folder) and places the model whose per-route scores are `model` between
/// them.
pub fn references(
    dir: &Path,
    spec: &ClosedLoopSpec,
    routes: &[RouteSpec],
    restart: bool,
    model: &[RouteScore],
    progress: &mut dyn FnMut(&str),
) -> Result<ReferenceReport> {
    let refs = run_references(
        routes,
        &ReferenceConfig {
            dir: dir.to_path_buf(),
            control: spec.control,
            route_seed: spec.route_seed,
            per_type: spec.per_type,
            criteria: spec.criteria,
            topdown: spec.topdown,
            workers: spec.workers,
            restart,
        },
        &mut |name, done, total, r, resumed| {
            progress(&format!(
                "{name}: {}",
                r.progress_line(done, total, resumed)
            ))
        },
    )?;
    let report = report_of(dir, refs, model)?;
    progress(&format!(
        "blind floor (privileged reference): {}",
        report.floor.one_line()
    ));
    progress(&format!(
        "oracle ceiling (privileged reference): {}",
        report.ceiling.one_line()
    ));
    progress(&format!("model: {}", report.position.one_line()));
    Ok(report)
}

/// The references driven into `dir` and the model whose per-route scores
/// are `model` placed between them.
fn report_of(dir: &Path, refs: References, model: &[RouteScore]) -> Result<ReferenceReport> {
    let scores = |v: &[RouteScore]| -> BTreeMap<usize, f64> {
        v.iter().map(|r| (r.id, r.driving_score)).collect()
    };
    let floor_routes: Vec<RouteScore> = refs.floor.routes.iter().map(RouteScore::from).collect();
    let ceiling_routes: Vec<RouteScore> =
        refs.ceiling.routes.iter().map(RouteScore::from).collect();
    let position = super::position(
        &scores(model),
        &scores(&floor_routes),
        &scores(&ceiling_routes),
    )?;
    Ok(ReferenceReport {
        dir: dir.to_path_buf(),
        floor: refs.floor.summary,
        ceiling: refs.ceiling.summary,
        floor_per_scenario: refs.floor.per_scenario,
        ceiling_per_scenario: refs.ceiling.per_scenario,
        floor_routes,
        ceiling_routes,
        position,
    })
}

/// The references already driven into `dir` (the `results.json` of its
/// `blind/` and `oracle/` bkd-sim folders), driving nothing; an error
/// ([`Error::Input`] or I/O) names the file that is missing or unreadable.
pub fn read_references(dir: &Path) -> Result<References> {
    let read = |sub: &str| -> Result<EvalResults> {
        let f = dir.join(sub).join("results.json");
        let text = std::fs::read_to_string(&f).map_err(|e| Error::io(&f, e))?;
        serde_json::from_str(&text).map_err(|e| Error::Input {
            path: f.clone(),
            detail: format!("not a bkd-sim results file: {e}"),
        })
    };
    Ok(References {
        floor: read(FLOOR_DIR)?,
        ceiling: read(CEILING_DIR)?,
    })
}

/// Reads the references already driven into `dir` (its `blind/` and
/// `oracle/` bkd-sim folders, as [`references`] and an experiment's
/// `references/` folder leave them) and places the model whose per-route
/// scores are `model` between them, without driving anything.
///
/// Errors ([`Error::Input`], naming the file) when a results file is
/// missing or unreadable, and when a route of `model` is not among the
/// references' (other routes, not the same route set).
pub fn load_references(dir: &Path, model: &[RouteScore]) -> Result<ReferenceReport> {
    let refs = read_references(dir)?;
    for (sub, r) in [(FLOOR_DIR, &refs.floor), (CEILING_DIR, &refs.ceiling)] {
        let ids: std::collections::BTreeSet<usize> = r.routes.iter().map(|r| r.id).collect();
        let missing: Vec<usize> = model
            .iter()
            .map(|r| r.id)
            .filter(|id| !ids.contains(id))
            .collect();
        if !missing.is_empty() || model.is_empty() {
            return Err(Error::Input {
                path: dir.join(sub).join("results.json"),
                detail: format!(
                    "does not hold the model's routes (missing ids {missing:?} of {}): the references must be driven on the model's route set",
                    model.len()
                ),
            });
        }
    }
    report_of(dir, refs, model)
}
