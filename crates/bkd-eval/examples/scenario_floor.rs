//! How much of each scenario type perception decides: drives every route of
//! a route set with the expert, the oracle (`bkd sim eval --policy oracle`'s
//! defaults: reference controller, `only_traj`, no agent limits) and a
//! **blind floor** (`bkd_eval::blind::BlindPolicy`: the oracle whose expert
//! roll-out runs on `road_only`, a copy of the world stripped of every
//! other actor, prop and signal; it follows the route at the expert's
//! speeds and sees nothing), and prints each type's mean driving score for
//! the three and the overall means.
//!
//! `cargo run --release -p bkd-eval --example scenario_floor -- [PER_TYPE] [SEED] [TYPE] [-v]`
//!
//! (defaults 5 and 0: the default route set; the experiments' test routes
//! are `3 1000003`). `TYPE` (a scenario name) keeps one type; `-v` prints
//! each route's events. `bkd sim eval --policy expert|oracle|blind` gives
//! the same scores one policy at a time.

use bkd_eval::blind::BlindPolicy;
use bkd_eval::oracle::OraclePolicy;
use bkd_eval::tcp_policy::ControlOptions;
use bkd_sim::eval::{EvalConfig, ExpertPolicy, RunRecord, run_route};
use bkd_sim::metrics::{Criteria, RouteResult};
use bkd_sim::scenario::{RouteSpec, ScenarioKind, route_set};
use rayon::prelude::*;
use std::collections::BTreeMap;

fn events(r: &RouteResult) -> String {
    let ev: Vec<String> = (r.events.iter())
        .map(|e| format!("{:?}@{}", e.kind, e.frame))
        .collect();
    format!("{:.1} {:?} {}", r.score, r.end_reason, ev.join(","))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let verbose = args.iter().any(|a| a == "-v");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    let per: usize = pos.first().and_then(|s| s.parse().ok()).unwrap_or(5);
    let seed: u64 = pos.get(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let only = pos.get(2).map(|s| s.to_string());
    if only
        .as_deref()
        .is_some_and(|o| ScenarioKind::from_name(o).is_none())
    {
        eprintln!("unknown scenario type {only:?}");
        std::process::exit(2);
    }
    let cfg = EvalConfig {
        out: std::env::temp_dir().join("scenario_floor"),
        width: 64,
        height: 36,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("floor", seed, per, 0, 64, 36),
        restart: false,
    };
    let routes: Vec<RouteSpec> = route_set(per, seed)
        .into_iter()
        .filter(|s| only.as_deref().is_none_or(|o| o == s.kind.name()))
        .collect();
    let rows: Vec<(RouteSpec, [RouteResult; 3])> = routes
        .par_iter()
        .map(|spec| {
            let mut e = ExpertPolicy::default();
            let mut o = OraclePolicy::new(ControlOptions::default());
            let mut b = BlindPolicy::new(ControlOptions::default());
            let r = [
                run_route(spec, &mut e, &cfg).0,
                run_route(spec, &mut o, &cfg).0,
                run_route(spec, &mut b, &cfg).0,
            ];
            (*spec, r)
        })
        .collect();
    let mut by_type: BTreeMap<usize, (&str, [f64; 3], usize)> = BTreeMap::new();
    for (spec, r) in &rows {
        if verbose {
            println!(
                "{:3} {:32} expert {} | oracle {} | blind {}",
                spec.id,
                spec.kind.name(),
                events(&r[0]),
                events(&r[1]),
                events(&r[2])
            );
        }
        let k = ScenarioKind::ALL
            .iter()
            .position(|&x| x == spec.kind)
            .unwrap_or(0);
        let e = by_type.entry(k).or_insert((spec.kind.name(), [0.0; 3], 0));
        for (i, x) in r.iter().enumerate() {
            e.1[i] += x.score;
        }
        e.2 += 1;
    }
    println!(
        "route set: seed {seed}, {per} per type, {} routes",
        rows.len()
    );
    println!("| type | routes | expert DS | oracle DS | blind DS |");
    println!("|---|---|---|---|---|");
    let mut tot = [0.0; 3];
    for (name, s, n) in by_type.values() {
        let m = |i: usize| s[i] / *n as f64;
        println!("| {name} | {n} | {:.1} | {:.1} | {:.1} |", m(0), m(1), m(2));
        for (i, t) in tot.iter_mut().enumerate() {
            *t += s[i];
        }
    }
    let n = rows.len().max(1) as f64;
    println!(
        "| **all** | {} | {:.1} | {:.1} | {:.1} |",
        rows.len(),
        tot[0] / n,
        tot[1] / n,
        tot[2] / n
    );
}
