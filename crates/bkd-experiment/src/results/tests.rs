//! Tests of the results: the statistics, the rows and tables from done
//! markers, the plot.

use super::*;

#[test]
fn mean_std_and_standard_error() {
    let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
    assert!((m - 2.0).abs() < 1e-12);
    assert!((s.unwrap() - 1.0).abs() < 1e-12);
    assert_eq!(mean_std(&[4.0]).1, None);
    assert!((standard_error(&[1.0, 2.0, 3.0]).unwrap() - 1.0 / 3f64.sqrt()).abs() < 1e-12);
}

/// Route scores with ids 0, 1, … of (scenario type, DS).
fn scores(routes: &[(&str, f64)]) -> Vec<super::super::RouteScore> {
    routes
        .iter()
        .enumerate()
        .map(|(k, (t, d))| super::super::RouteScore {
            id: k,
            scenario: (*t).into(),
            seed: None,
            driving_score: *d,
            route_completion: None,
            infraction_penalty: None,
            success: None,
            error: None,
        })
        .collect()
}

fn record(id: &str, seed: u64, horizons: Option<Vec<f64>>, routes: &[(&str, f64)]) -> CellRecord {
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
            routes: scores(routes),
            open_loop_l2: Some(1.0),
            open_loop_l2_horizons: horizons,
            open_loop_samples: 1,
            safety_l2: None,
            safety_frames: 0,
        }),
        selection: None,
        seconds: 0.0,
        invocations: 1,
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
fn routes_by_type_are_summed_over_seeds_beside_the_references() {
    use bkd_sim::metrics::{EndReason as E, EventKind as K};
    let dir = tempfile::tempdir().unwrap();
    let typed = |id: usize, ty: &str, end: E, ev: &[K]| {
        let mut r = route(id, end, ev);
        r.scenario = ty.into();
        r
    };
    let results = |routes: Vec<bkd_sim::metrics::RouteResult>| bkd_sim::eval::EvalResults {
        policy: "tcp".into(),
        summary: bkd_sim::metrics::summarise(&routes, 2),
        per_scenario: BTreeMap::new(),
        routes,
    };
    let seeds = [
        results(vec![
            typed(0, "A", E::Completed, &[K::CollisionVehicle]),
            typed(1, "B", E::AgentBlocked, &[K::AgentBlocked]),
        ]),
        results(vec![
            typed(0, "A", E::Completed, &[]),
            typed(
                1,
                "B",
                E::Completed,
                &[K::CollisionStatic, K::CollisionVehicle],
            ),
        ]),
    ];
    for (k, res) in seeds.iter().enumerate() {
        let cl = dir.path().join(format!("cells/s{k}/eval/closed_loop"));
        std::fs::create_dir_all(&cl).unwrap();
        std::fs::write(cl.join("results.json"), serde_json::to_string(res).unwrap()).unwrap();
    }
    let recs = [
        record("s0", 0, None, &[("A", 100.0), ("B", 0.0)]),
        record("s1", 1, None, &[("A", 100.0), ("B", 50.0)]),
        record("s2", 2, None, &[("A", 100.0), ("B", 50.0)]), // no closed loop on disk
    ];
    let r = row(
        Preset::Tcp5m,
        Variant::Bucketkd,
        false,
        &recs.iter().collect::<Vec<_>>(),
    )
    .unwrap();
    assert_eq!(r.cells, ["s0", "s1", "s2"]);
    let t = type_ends(&behaviours(dir.path(), &recs), std::slice::from_ref(&r));
    assert_eq!(t.len(), 1);
    assert_eq!((t[0].model.as_str(), t[0].cells), ("tcp-5.4m bucketkd", 2));
    let a = &t[0].by_type["A"];
    assert_eq!(
        (a.routes, a.completed, a.blocked, a.collisions),
        (2, 2, 0, 1)
    );
    let b = &t[0].by_type["B"];
    assert_eq!(
        (b.routes, b.completed, b.blocked, b.collisions),
        (2, 1, 1, 2)
    );
    let floor = results(vec![
        typed(0, "A", E::AgentBlocked, &[]),
        typed(1, "B", E::Completed, &[K::CollisionPedestrian]),
    ]);
    let ceiling = results(vec![
        typed(0, "A", E::Completed, &[]),
        typed(1, "B", E::Completed, &[]),
    ]);
    let f = crate::references::Floors {
        dir: "references".into(),
        floor_ds: 0.0,
        ceiling_ds: 100.0,
        floor: BTreeMap::new(),
        ceiling: BTreeMap::new(),
        floor_scenario: BTreeMap::new(),
        ceiling_scenario: BTreeMap::new(),
        floor_ends: RouteEnds::by_type(&floor),
        ceiling_ends: RouteEnds::by_type(&ceiling),
    };
    let md = type_ends_markdown(&t, Some(&f));
    assert!(
        md.contains("| type | blind floor | tcp-5.4m bucketkd (2 seeds) | oracle ceiling |"),
        "{md}"
    );
    assert!(
        md.contains("| A (1) | 0 · 1 · 0 | 2 · 0 · 1 | 1 · 0 · 0 |"),
        "{md}"
    );
    assert!(
        md.contains("| B (1) | 1 · 0 · 1 | 1 · 1 · 2 | 1 · 0 · 0 |"),
        "{md}"
    );
    assert_eq!(
        type_ends_markdown(&[], Some(&f)),
        "",
        "nothing driven: no section"
    );
}

#[test]
fn verdict_calls_within_noise() {
    assert!(verdict("a", "b", 1.0, Some(1.0), None).contains("within"));
    assert!(verdict("a", "b", -3.0, Some(1.0), None).starts_with("b ahead"));
    let v = verdict("a", "b", 3.0, Some(1.0), Some(2.0));
    assert!(
        v.starts_with("a ahead") && v.contains("do not settle"),
        "{v}"
    );
    let v = verdict("a", "b", 3.0, Some(1.0), Some(1.0));
    assert!(v.contains("beyond 2 seed SE (2.0) too"), "{v}");
    let v = verdict("a", "b", 1.0, Some(1.0), Some(0.1));
    assert!(
        v.contains("within the per-route noise"),
        "route SE decides: {v}"
    );
}

/// A row of `variant` over `seeds` (each a list of per-route DS).
fn noise_row(variant: Variant, teacher: bool, seeds: &[&[f64]]) -> Row {
    let cells: Vec<CellRecord> = seeds
        .iter()
        .enumerate()
        .map(|(s, ds)| {
            let mut c = record(&format!("c{s}"), s as u64, None, &[]);
            let m = c.metrics.as_mut().unwrap();
            m.driving_score = ds.iter().sum::<f64>() / ds.len() as f64;
            let typed: Vec<(&str, f64)> = ds.iter().map(|&d| ("X", d)).collect();
            m.routes = scores(&typed);
            c
        })
        .collect();
    let refs: Vec<&CellRecord> = cells.iter().collect();
    let size = if teacher {
        Preset::Tcp26m
    } else {
        Preset::Tcp5m
    };
    row(size, variant, teacher, &refs).unwrap()
}

#[test]
fn noise_table_pairs_routes_and_gives_the_seed_se() {
    let teacher = noise_row(Variant::None, true, &[&[90.0, 80.0, 70.0]]);
    let none = noise_row(
        Variant::None,
        false,
        &[&[50.0, 40.0, 30.0], &[60.0, 50.0, 40.0]],
    );
    let bkd = noise_row(
        Variant::Bucketkd,
        false,
        &[&[62.0, 50.0, 41.0], &[70.0, 61.0, 50.0]],
    );
    // bucketkd − none per route (seed means): 11, 10.5, 10.5 -> mean 10.667,
    // route SE = std(11, 10.5, 10.5) / sqrt(3) = 0.2887 / 1.732 = 0.1667.
    let (d, se, n) = paired(&bkd, &none).unwrap();
    assert!((d - 32.0 / 3.0).abs() < 1e-9 && n == 3);
    assert!((se.unwrap() - (1.0f64 / 12.0).sqrt() / 3f64.sqrt()).abs() < 1e-9);
    // Seed means: none 40, 50 (sd 7.071); bucketkd 51, 60.333 (sd 6.600).
    let s = seed_se(&bkd, &none).unwrap();
    let sd_b = ((51.0f64 - 55.666_666_666_666_67).powi(2) * 2.0).sqrt();
    let want = (50.0 / 2.0 + sd_b * sd_b / 2.0).sqrt();
    assert!((s - want).abs() < 1e-9, "{s} vs {want}");
    assert_eq!(
        seed_se(&teacher, &none),
        None,
        "one teacher seed: no seed SE"
    );
    let rows = vec![teacher, none, bkd];
    let md = noise_markdown(&rows, &[Preset::Tcp5m]);
    let lines: Vec<&str> = md.lines().filter(|l| l.starts_with("| tcp-5.4m")).collect();
    assert_eq!(lines.len(), 2, "teacher − none and bucketkd − none: {md}");
    assert!(
        lines[0].contains("teacher − none | +35.0 |"),
        "{}",
        lines[0]
    );
    assert!(lines[0].contains("| - | 3 |"), "no seed SE: {}", lines[0]);
    assert!(
        lines[1].contains("bucketkd − none | +10.7 | 0.2 | 6.8 | 3 |"),
        "{}",
        lines[1]
    );
    assert!(lines[1].contains("do not settle"), "{}", lines[1]);
    assert_eq!(
        noise_markdown(&rows[..1], &[Preset::Tcp5m]),
        "",
        "no pair: no section"
    );
}
