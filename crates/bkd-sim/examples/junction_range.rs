//! How far down the cross road the expert's junction gap rule has to look.
//!
//! Drives the privileged expert ([`bkd_sim::expert::Expert`]) over six
//! route sets (3 instances of each of the 9 scenario types per seed: the
//! seeds of the experiment's training clips, validation clips and routes,
//! and three others), once per `ExpertParams::conflict_range` given on the
//! command line, and prints, per range, the mean DS, the routes it does not
//! complete, the collisions and the mean length of a T-junction merge route
//! in 20 Hz steps. `docs/sim.md` ("Junction gap acceptance") quotes its
//! output.
//!
//! ```sh
//! cargo run --release -p bkd-sim --example junction_range -- 90 60 50 40 30
//! ```

use bkd_sim::eval::{EvalConfig, ExpertPolicy, RunRecord, run_route};
use bkd_sim::expert::ExpertParams;
use bkd_sim::metrics::{Criteria, EndReason, EventKind};
use bkd_sim::scenario::route_set;

/// Training clips, validation clips, routes (configs/experiments/cpu-small.toml),
/// and three seeds no config uses.
const SEEDS: [u64; 6] = [0, 500_009, 1_000_003, 17, 23, 31];

fn main() -> Result<(), String> {
    let ranges: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().map_err(|e| format!("range '{a}': {e}")))
        .collect::<Result<_, _>>()?;
    if ranges.is_empty() {
        return Err("usage: junction_range RANGE_M [RANGE_M ...]".into());
    }
    let cfg = EvalConfig {
        out: std::env::temp_dir().join("bkd-junction-range"),
        width: 16,
        height: 9,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("expert", 0, 3, 27, 16, 9),
        restart: true,
    };
    println!(
        "| conflict range (m) | routes | DS | not completed | collisions | T-junction route steps (mean) |"
    );
    println!("|---|---|---|---|---|---|");
    for &range in &ranges {
        let params = ExpertParams {
            conflict_range: range,
            ..ExpertParams::default()
        };
        let (mut ds, mut n, mut collisions) = (0.0, 0usize, 0usize);
        let (mut tj_steps, mut tj_n) = (0u64, 0u64);
        let mut failed = vec![];
        for &seed in &SEEDS {
            for spec in route_set(3, seed) {
                let mut policy = ExpertPolicy::with_params(params);
                let (r, _) = run_route(&spec, &mut policy, &cfg);
                ds += r.score;
                n += 1;
                collisions += r
                    .events
                    .iter()
                    .filter(|e| {
                        matches!(
                            e.kind,
                            EventKind::CollisionVehicle
                                | EventKind::CollisionPedestrian
                                | EventKind::CollisionStatic
                        )
                    })
                    .count();
                if r.end_reason != EndReason::Completed {
                    failed.push(format!(
                        "{} (seed {seed}, {:?}, DS {:.0})",
                        r.scenario, r.end_reason, r.score
                    ));
                }
                if spec.kind.name() == "TJunctionMerge" {
                    tj_steps += r.frames;
                    tj_n += 1;
                }
            }
        }
        println!(
            "| {range} | {n} | {:.2} | {} | {collisions} | {:.0} |",
            ds / n as f64,
            if failed.is_empty() {
                "none".to_string()
            } else {
                format!("{}: {}", failed.len(), failed.join(", "))
            },
            tj_steps as f64 / tj_n.max(1) as f64
        );
    }
    Ok(())
}
