//! The two privileged references every closed-loop report shows beside a
//! model (`docs/evaluation.md`, "Floor and ceiling"): the **blind floor**
//! ([`crate::blind::BlindPolicy`], what following the route alone earns)
//! and the **oracle ceiling** ([`crate::oracle::OraclePolicy`], what
//! perfect waypoints earn through the same controller), driven on the same
//! routes with the model's controller options, and a model's position
//! between them.
//!
//! A model's **share** of the perception-dependent score is
//! (DS − floor) / (ceiling − floor): 0 at the floor, 1 at the ceiling. Its
//! noise is given as the per-route paired standard error of DS − floor
//! (the routes are the same, so route difficulty cancels).
//!
//! [`report`] places one evaluated model between the two
//! ([`ReferenceReport`], part of its `eval.json`).

pub mod report;

pub use report::{ReferenceReport, load_references, read_references, references};

use crate::blind::BlindPolicy;
use crate::oracle::OraclePolicy;
use crate::tcp_policy::ControlOptions;
use bkd_sim::SimError;
use bkd_sim::eval::{EvalConfig, EvalResults, Policy, RunRecord, evaluate_pool};
use bkd_sim::metrics::{Criteria, RouteResult};
use bkd_sim::scenario::RouteSpec;
use bkd_sim::visuals::VisualsMode;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Sub-folder of the references' folder holding the floor's bkd-sim run.
pub const FLOOR_DIR: &str = "blind";
/// Sub-folder holding the ceiling's bkd-sim run.
pub const CEILING_DIR: &str = "oracle";

/// The floor's and the ceiling's runs on one route set.
#[derive(Debug, Clone)]
pub struct References {
    /// The blind floor's results (`<dir>/blind`).
    pub floor: EvalResults,
    /// The oracle ceiling's results (`<dir>/oracle`).
    pub ceiling: EvalResults,
}

/// Where a model stands between floor and ceiling on the routes all three
/// drove (matched by route id).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Position {
    /// Routes compared.
    pub routes: usize,
    /// The model's mean DS on them, 0..100.
    pub ds: f64,
    /// The blind floor's mean DS on them.
    pub floor: f64,
    /// The oracle ceiling's mean DS on them.
    pub ceiling: f64,
    /// (ds − floor) / (ceiling − floor); `None` when the ceiling is not
    /// above the floor (no perception-dependent score to share).
    pub share: Option<f64>,
    /// Mean per-route DS − floor.
    pub above_floor: f64,
    /// Its paired standard error, sd(d) / √n; `None` with one route.
    pub above_floor_se: Option<f64>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The standard error of the mean of `x`: its sample standard deviation
/// (n − 1) / √n; `None` with fewer than two values. Of per-route
/// differences, the paired SE every closed-loop report quotes.
pub fn standard_error(x: &[f64]) -> Option<f64> {
    let n = x.len();
    (n > 1).then(|| {
        let m = mean(x);
        let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n as f64 - 1.0);
        (var / n as f64).sqrt()
    })
}

/// Per-route driving scores by route id.
pub fn route_scores(routes: &[RouteResult]) -> BTreeMap<usize, f64> {
    routes.iter().map(|r| (r.id, r.score)).collect()
}

/// The position of a model with per-route scores `model` (route id → DS)
/// between `floor` and `ceiling` (the same maps for the references), on the
/// routes present in all three. Errors when no route is shared.
pub fn position(
    model: &BTreeMap<usize, f64>,
    floor: &BTreeMap<usize, f64>,
    ceiling: &BTreeMap<usize, f64>,
) -> Result<Position, SimError> {
    let mut m = vec![];
    let mut f = vec![];
    let mut c = vec![];
    for (id, ds) in model {
        if let (Some(fl), Some(ce)) = (floor.get(id), ceiling.get(id)) {
            m.push(*ds);
            f.push(*fl);
            c.push(*ce);
        }
    }
    let n = m.len();
    if n == 0 {
        return Err(SimError::Config(
            "no route is shared by the model and the floor/ceiling runs".into(),
        ));
    }
    let (ds, floor, ceiling) = (mean(&m), mean(&f), mean(&c));
    let d: Vec<f64> = m.iter().zip(&f).map(|(a, b)| a - b).collect();
    let (above, se) = (mean(&d), standard_error(&d));
    Ok(Position {
        routes: n,
        ds,
        floor,
        ceiling,
        share: (ceiling - floor > 1e-9).then(|| (ds - floor) / (ceiling - floor)),
        above_floor: above,
        above_floor_se: se,
    })
}

impl Position {
    /// `share 0.42 (DS − floor +12.3, SE 2.1)`, for reports.
    pub fn one_line(&self) -> String {
        let share = self
            .share
            .map_or("n/a (ceiling not above floor)".into(), |s| {
                format!("{s:.2}")
            });
        let se = self
            .above_floor_se
            .map_or(String::new(), |s| format!(", SE {s:.1}"));
        format!(
            "share of floor→ceiling {share} (DS − floor {:+.1}{se}; floor {:.1}, ceiling {:.1}, {} routes)",
            self.above_floor, self.floor, self.ceiling, self.routes
        )
    }
}

/// Settings of a reference run.
#[derive(Debug, Clone)]
pub struct ReferenceConfig {
    /// The folder; the floor runs in `<dir>/blind`, the ceiling in
    /// `<dir>/oracle` (each a bkd-sim run folder, resumed route by route).
    pub dir: PathBuf,
    /// The model's controller options (fusion, agent limits).
    pub control: ControlOptions,
    /// Route-set seed and instances per type (for `run.json`).
    pub route_seed: u64,
    /// See `route_seed`.
    pub per_type: usize,
    /// Scoring thresholds.
    pub criteria: Criteria,
    /// Write a top-down PNG per route.
    pub topdown: bool,
    /// Routes driven at once (≥ 1).
    pub workers: usize,
    /// Discard earlier results in the folders.
    pub restart: bool,
}

/// Drives the blind floor and the oracle ceiling on `routes` (neither
/// renders a camera, so this costs a small part of a model's closed loop).
/// `progress(reference, done, total, result, resumed)` is called per route.
pub fn run_references(
    routes: &[RouteSpec],
    cfg: &ReferenceConfig,
    progress: &mut dyn FnMut(&str, usize, usize, &RouteResult, bool),
) -> Result<References, SimError> {
    if cfg.workers == 0 {
        return Err(SimError::Config("reference workers must be >= 1".into()));
    }
    let run = |name: &str,
               sub: &str,
               make: &dyn Fn() -> Box<dyn Policy + Send>,
               progress: &mut dyn FnMut(&str, usize, usize, &RouteResult, bool)|
     -> Result<EvalResults, SimError> {
        let mut policies: Vec<_> = (0..cfg.workers).map(|_| make()).collect();
        // the references drive the routes' worlds, in the routes' look
        let visuals = routes.first().map_or(VisualsMode::Plain, |r| r.visuals);
        let mut record = RunRecord::plain(name, cfg.route_seed, cfg.per_type, routes.len(), 0, 0)
            .with_visuals(visuals);
        record.fusion = Some(cfg.control.mode.name().into());
        record.agent_limits = Some(cfg.control.post.name().into());
        let ec = EvalConfig {
            out: cfg.dir.join(sub),
            width: 0,
            height: 0,
            criteria: cfg.criteria,
            topdown: cfg.topdown,
            record,
            restart: cfg.restart,
        };
        evaluate_pool(routes, &mut policies, &ec, &mut |d, t, r, res| {
            progress(name, d, t, r, res)
        })
    };
    let control = cfg.control;
    let floor = run(
        "blind",
        FLOOR_DIR,
        &|| Box::new(BlindPolicy::new(control)),
        progress,
    )?;
    let ceiling = run(
        "oracle",
        CEILING_DIR,
        &|| Box::new(OraclePolicy::new(control)),
        progress,
    )?;
    Ok(References { floor, ceiling })
}

impl References {
    /// The position of a model's per-route results between floor and
    /// ceiling.
    pub fn position_of(&self, model: &[RouteResult]) -> Result<Position, SimError> {
        position(
            &route_scores(model),
            &route_scores(&self.floor.routes),
            &route_scores(&self.ceiling.routes),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(v: &[(usize, f64)]) -> BTreeMap<usize, f64> {
        v.iter().copied().collect()
    }

    #[test]
    fn share_and_paired_se() {
        let floor = map(&[(0, 20.0), (1, 40.0), (2, 30.0)]);
        let ceiling = map(&[(0, 100.0), (1, 100.0), (2, 100.0)]);
        let model = map(&[(0, 60.0), (1, 70.0), (2, 50.0), (9, 0.0)]);
        let p = position(&model, &floor, &ceiling).unwrap();
        assert_eq!(p.routes, 3);
        assert!((p.ds - 60.0).abs() < 1e-12);
        assert!((p.floor - 30.0).abs() < 1e-12);
        assert!((p.share.unwrap() - 30.0 / 70.0).abs() < 1e-12);
        // d = 40, 30, 20: mean 30, sd 10, SE 10/√3
        assert!((p.above_floor - 30.0).abs() < 1e-12);
        assert!((p.above_floor_se.unwrap() - 10.0 / 3f64.sqrt()).abs() < 1e-12);
        assert!(p.one_line().contains("0.43"), "{}", p.one_line());
    }

    #[test]
    fn no_share_without_room_and_no_shared_route_is_an_error() {
        let r = map(&[(0, 90.0)]);
        let p = position(&r, &r, &r).unwrap();
        assert_eq!(p.share, None);
        assert_eq!(p.above_floor_se, None);
        assert!(position(&map(&[(5, 1.0)]), &r, &r).is_err());
    }
}
