//! The blind floor and the oracle ceiling on the experiment's test routes
//! (`docs/experiments.md`, "Results"): driven once per route set
//! into `OUT/references/` (resumed route by route like any bkd-sim folder;
//! neither reference renders a camera); every row's position between them
//! in `results.md` is [`crate::results::floors`]'s.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bkd_eval::references::{ReferenceConfig, run_references};
use serde::Serialize;

use super::config::ExperimentConfig;
use super::config::control_options;
use super::results::RouteEnds;
use super::{Result, data};

/// The references' folder inside an experiment folder.
pub const DIR: &str = "references";

/// Floor and ceiling on the test routes, as `results.md` reads them.
#[derive(Debug, Clone, Serialize)]
pub struct Floors {
    /// The folder (relative to the experiment folder).
    pub dir: PathBuf,
    /// Mean DS of the blind floor over the routes.
    pub floor_ds: f64,
    /// Mean DS of the oracle ceiling over the routes.
    pub ceiling_ds: f64,
    /// The floor's DS per route id.
    pub floor: BTreeMap<usize, f64>,
    /// The ceiling's DS per route id.
    pub ceiling: BTreeMap<usize, f64>,
    /// The floor's mean DS per scenario type.
    pub floor_scenario: BTreeMap<String, f64>,
    /// The ceiling's mean DS per scenario type.
    pub ceiling_scenario: BTreeMap<String, f64>,
    /// The floor's routes by how they ended, per scenario type.
    pub floor_ends: BTreeMap<String, RouteEnds>,
    /// The ceiling's routes by how they ended, per scenario type.
    pub ceiling_ends: BTreeMap<String, RouteEnds>,
}

/// Drives the floor and the ceiling on `cfg`'s test routes (with its
/// closed-loop controller options) into `out/references/`.
pub fn run(cfg: &ExperimentConfig, out: &Path, log: &mut dyn FnMut(&str)) -> Result<Floors> {
    let routes = data::routes_of(cfg, &cfg.routes);
    let rel = PathBuf::from(DIR);
    log(&format!(
        "[references] blind floor and oracle ceiling on the {} test routes -> {}",
        routes.len(),
        out.join(&rel).display()
    ));
    let refs = run_references(
        &routes,
        &ReferenceConfig {
            dir: out.join(&rel),
            control: control_options(&cfg.closed_loop)?,
            route_seed: cfg.routes.seed,
            per_type: cfg.routes.per_type,
            criteria: bkd_sim::metrics::Criteria::default(),
            topdown: cfg.closed_loop.topdown,
            workers: cfg.closed_loop.workers,
            restart: false,
        },
        &mut |_, _, _, _, _| {},
    )?;
    log(&format!(
        "[references] blind floor DS {:.1}, oracle ceiling DS {:.1}",
        refs.floor.summary.driving_score, refs.ceiling.summary.driving_score
    ));
    Ok(floors_of(rel, &refs))
}

/// The floor and ceiling already driven in `out/references/` (both
/// `results.json` present and readable), for `bkd experiment --report`,
/// which drives nothing; `None` otherwise.
pub fn load(out: &Path) -> Option<Floors> {
    let refs = bkd_eval::references::read_references(&out.join(DIR)).ok()?;
    Some(floors_of(PathBuf::from(DIR), &refs))
}

fn floors_of(rel: PathBuf, refs: &bkd_eval::references::References) -> Floors {
    let per = |m: &BTreeMap<String, bkd_sim::metrics::Summary>| {
        m.iter()
            .map(|(k, v)| (k.clone(), v.driving_score))
            .collect::<BTreeMap<_, _>>()
    };
    Floors {
        dir: rel,
        floor_ds: refs.floor.summary.driving_score,
        ceiling_ds: refs.ceiling.summary.driving_score,
        floor: bkd_eval::references::route_scores(&refs.floor.routes),
        ceiling: bkd_eval::references::route_scores(&refs.ceiling.routes),
        floor_scenario: per(&refs.floor.per_scenario),
        ceiling_scenario: per(&refs.ceiling.per_scenario),
        floor_ends: RouteEnds::by_type(&refs.floor),
        ceiling_ends: RouteEnds::by_type(&refs.ceiling),
    }
}
