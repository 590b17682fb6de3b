//! Runs the expert (or the oracle) on the route set and prints each route's
//! result (a development aid; `bkd sim eval` is the real command).
//!
//! `cargo run --release -p bkd-eval --example expert_eval -- [PER_TYPE] [SEED] [expert|oracle] [SCENARIO]`

use bkd_eval::oracle::OraclePolicy;
use bkd_eval::tcp_policy::ControlOptions;
use bkd_sim::eval::{EvalConfig, ExpertPolicy, Policy, RunRecord, run_route};
use bkd_sim::metrics::Criteria;
use bkd_sim::scenario::route_set;

fn main() {
    let arg = |i: usize| std::env::args().nth(i);
    let per: usize = arg(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let seed: u64 = arg(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let oracle = arg(3).as_deref().is_some_and(|p| p.starts_with("oracle"));
    // "oracle+limits": with the Bench2Drive agent limits after fusion
    let limits = arg(3).as_deref() == Some("oracle+limits");
    let only: Option<String> = arg(4);
    let cfg = EvalConfig {
        out: "/tmp/x".into(),
        width: 64,
        height: 36,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("dev", seed, per, 0, 64, 36),
        restart: false,
    };
    let mut pol: Box<dyn Policy> = if oracle {
        Box::new(OraclePolicy::new(ControlOptions {
            post: if limits {
                bkd_tcp::fusion::PostProcess::BENCH2DRIVE
            } else {
                bkd_tcp::fusion::PostProcess::None
            },
            ..ControlOptions::default()
        }))
    } else {
        Box::new(ExpertPolicy::default())
    };
    let mut tot = 0.0;
    let mut n = 0;
    for spec in route_set(per, seed) {
        if only.as_deref().is_some_and(|o| o != spec.kind.name()) {
            continue;
        }
        let (r, _) = run_route(&spec, pol.as_mut(), &cfg);
        tot += r.score;
        n += 1;
        let ev: Vec<String> = r
            .events
            .iter()
            .map(|e| {
                format!(
                    "{:?}@{}({:.1},{:.1}){}",
                    e.kind,
                    e.frame,
                    e.x,
                    e.y,
                    e.value.map(|v| format!("={v:.2}")).unwrap_or_default()
                )
            })
            .collect();
        println!(
            "{:3} {:28} RC {:6.2} pen {:.3} {:?} frames {} {:?} {:?}",
            r.id,
            r.scenario,
            r.route_completion,
            r.infraction_penalty,
            r.end_reason,
            r.frames,
            ev,
            r.error
        );
    }
    println!("mean score {:.2} over {n}", tot / n as f64);
}
