//! Runs the expert on the default route set and prints each route's result
//! (a development aid; `bkd sim eval --policy expert` is the real command).

use bkd_sim::eval::{EvalConfig, ExpertPolicy, run_route};
use bkd_sim::metrics::Criteria;
use bkd_sim::scenario::route_set;

fn main() {
    let per: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let only: Option<String> = std::env::args().nth(2);
    let cfg = EvalConfig {
        out: "/tmp/x".into(),
        width: 64,
        height: 36,
        criteria: Criteria::default(),
        topdown: false,
    };
    let mut pol = ExpertPolicy::default();
    let mut tot = 0.0;
    let mut n = 0;
    for spec in route_set(per, 0) {
        if only.as_deref().is_some_and(|o| o != spec.kind.name()) {
            continue;
        }
        let (r, _) = run_route(&spec, &mut pol, &cfg);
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
