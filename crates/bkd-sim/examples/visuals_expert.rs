//! Whether the expert still drives every route in the varied look
//! (`docs/sim.md`, "Visual variety"): its actors' sizes are drawn per
//! instance and the buildings anew, so the geometry it drives through
//! differs from the plain look's. Drives every route of a route set with
//! the expert in both looks (20 Hz, scored as the closed loop scores it)
//! and prints each type's mean driving score and the overall means.
//!
//! `cargo run --release -p bkd-sim --example visuals_expert -- [PER_TYPE] [SEED] [-v] [--cost] [--snap=DIR]`
//!
//! (defaults 5 and 0: the default route set; the experiments' test routes
//! are `3 1000003`). `-v` prints the routes below 100. `--cost` also times
//! a frame (expert step, three cameras, JPEG q20) of `bkd bench sim`'s
//! scene in both looks, side by side (`bkd bench sim --visuals
//! plain,varied` measures the same). `--snap=DIR` writes the front camera
//! of one instance per type in both looks into DIR.

use bkd_sim::eval::EVAL_DT;
use bkd_sim::expert::Expert;
use bkd_sim::metrics::{Criteria, RouteMonitor, RouteResult};
use bkd_sim::scenario::{RouteSpec, Scenario, ScenarioKind, route_set};
use bkd_sim::sensors::{Cameras, JPEG_QUALITY, encode_jpeg};
use bkd_sim::visuals::VisualsMode;
use rayon::prelude::*;
use std::time::Instant;

/// Seconds per frame (expert step + three cameras + JPEG) over `frames`
/// frames of the bench scene in look `mode`.
fn frame_cost(mode: VisualsMode, w: u32, h: u32, frames: usize) -> f64 {
    let sc = Scenario::build_with(ScenarioKind::SignalizedJunctionLeftTurn, 3, mode)
        .expect("bench scene");
    let mut world = sc.world.clone();
    let mut ex = Expert::default();
    let mut cams = Cameras::new(w, h);
    let t0 = Instant::now();
    for _ in 0..frames {
        let c = ex.act(&world, &sc.route).control;
        world.step(&c);
        for img in cams.render(&world) {
            std::hint::black_box(encode_jpeg(&img, JPEG_QUALITY).expect("jpeg"));
        }
    }
    t0.elapsed().as_secs_f64() / frames as f64
}

/// Plain and varied side by side: two passes each, the second in reverse
/// order.
fn cost() {
    for (w, h) in [(464, 261), (400, 225), (1600, 900)] {
        let frames = if w > 1000 { 6 } else { 30 };
        let mut t = [0.0; 2];
        for order in [[0, 1], [1, 0]] {
            for m in order {
                let mode = [VisualsMode::Plain, VisualsMode::Varied][m];
                t[m] += frame_cost(mode, w, h, frames) / 2.0;
            }
        }
        println!(
            "{w}x{h}: plain {:.2} ms, varied {:.2} ms per frame; varied / plain = {:.3}",
            t[0] * 1e3,
            t[1] * 1e3,
            t[1] / t[0]
        );
    }
}

/// The expert on `spec` in the route's own look.
fn drive(spec: &RouteSpec) -> RouteResult {
    let sc = match Scenario::for_route(spec) {
        Ok(s) => s,
        Err(e) => {
            return RouteResult::failed(spec.id, spec.kind.name(), spec.seed, 0.0, e.to_string());
        }
    };
    let mut world = sc.world.clone();
    world.dt = EVAL_DT;
    let mut ex = Expert::default();
    let mut mon = RouteMonitor::new(&sc.route, sc.zone, Criteria::default(), world.ego.pos);
    let end = loop {
        let c = ex.act(&world, &sc.route).control;
        world.step(&c);
        if let Some(r) = mon.update(&world) {
            break r;
        }
    };
    let (rc, pen) = mon.finish(&world);
    let (name, len) = (spec.kind.name(), sc.route.length());
    RouteResult::new(
        spec.id,
        name,
        spec.seed,
        len,
        rc,
        pen,
        end,
        &mon,
        world.frame,
    )
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let verbose = args.iter().any(|a| a == "-v");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    let per: usize = pos.first().and_then(|s| s.parse().ok()).unwrap_or(5);
    let seed: u64 = pos.get(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    if args.iter().any(|a| a == "--cost") {
        cost();
    }
    if let Some(dir) = args.iter().find_map(|a| a.strip_prefix("--snap=")) {
        // the front camera of one instance per type in both looks, as PNGs
        for (k, kind) in ScenarioKind::ALL.iter().enumerate() {
            for mode in [VisualsMode::Plain, VisualsMode::Varied] {
                let sc = Scenario::build_with(*kind, 40 + k as u64, mode).expect("scenario");
                let img = Cameras::new(400, 225).render(&sc.world);
                let name = format!("{dir}/{}_{}_w{}.png", kind.name(), mode.name(), sc.weather);
                img[1].save(&name).expect("png");
            }
        }
    }
    let modes = [VisualsMode::Plain, VisualsMode::Varied];
    let mut table = vec![[0.0f64; 2]; ScenarioKind::ALL.len()];
    let mut counts = vec![0usize; ScenarioKind::ALL.len()];
    let mut all = [0.0f64; 2];
    let routes = route_set(per, seed);
    for (m, mode) in modes.iter().enumerate() {
        let res: Vec<RouteResult> = (routes.par_iter())
            .map(|r| drive(&r.with_visuals(*mode)))
            .collect();
        for (spec, r) in routes.iter().zip(&res) {
            let k = ScenarioKind::ALL
                .iter()
                .position(|&x| x == spec.kind)
                .unwrap_or(0);
            table[k][m] += r.score;
            if m == 0 {
                counts[k] += 1;
            }
            all[m] += r.score;
            if verbose && r.score < 100.0 {
                let ev: Vec<String> = (r.events.iter())
                    .map(|e| format!("{:?}@{}", e.kind, e.frame))
                    .collect();
                println!(
                    "{} route {:3} {:32} {:.1} {:?} {}",
                    mode.name(),
                    r.id,
                    r.scenario,
                    r.score,
                    r.end_reason,
                    ev.join(",")
                );
            }
        }
    }
    println!("| type | expert, plain | expert, varied |");
    println!("|---|---|---|");
    for (k, kind) in ScenarioKind::ALL.iter().enumerate() {
        let n = counts[k].max(1) as f64;
        println!(
            "| {} | {:.1} | {:.1} |",
            kind.name(),
            table[k][0] / n,
            table[k][1] / n
        );
    }
    let n = routes.len().max(1) as f64;
    println!(
        "| **all** ({} routes, seed {seed}) | **{:.2}** | **{:.2}** |",
        routes.len(),
        all[0] / n,
        all[1] / n
    );
}
