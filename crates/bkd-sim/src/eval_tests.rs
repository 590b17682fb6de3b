//! Closed-loop scoring tests with scripted policies on tiny routes: each
//! infraction is detected and penalised exactly, route completion on a
//! half-driven route, the expert's score, failure handling and resume, and
//! byte-identical clips for one seed.

use crate::SimError;
use crate::agents::{Control, EgoParams};
use crate::eval::{EvalConfig, ExpertPolicy, Policy, RouteInfo, SensorFrame, evaluate, run_route};
use crate::geom::V2;
use crate::map::{Layout, Map};
use crate::metrics::{Criteria, EndReason, EventKind, RouteMonitor};
use crate::route::Route;
use crate::scenario::{RouteSpec, ScenarioKind, route_set};
use crate::world::{SignalTiming, World};

/// A world on the cross map with the ego on the west arm's eastbound right
/// lane at arc length `s0`, no drag, and a straight `len` m route.
fn tiny(s0: f64, len: f64) -> (World, Route) {
    let map = Map::build(Layout::Cross, &[]);
    let lane = map.road_lane(0, 0, 1).unwrap();
    let route = Route::follow(&map, lane, s0, &[], &[], len).unwrap();
    let p = map.lanes[lane].line.point_at(s0);
    let mut w = World::new(map, p, 0.0);
    w.ego_params = EgoParams {
        rolling: 0.0,
        drag: 0.0,
        ..Default::default()
    };
    // lights never red for the ego unless a test says so
    w.timing[0] = Some(SignalTiming {
        offset: 0.0,
        green: 1000.0,
        yellow: 3.0,
        all_red: 2.0,
    });
    (w, route)
}

/// Drives `w` with `f(step, world)` until the monitor ends the route.
fn drive(
    w: &mut World,
    route: &Route,
    crit: Criteria,
    f: impl Fn(u64, &World) -> Control,
) -> (RouteMonitor, EndReason) {
    let mut mon = RouteMonitor::new(route, (0.0, 0.0), crit, w.ego.pos);
    for k in 0..5000 {
        let c = f(k, w);
        w.step(&c);
        if let Some(r) = mon.update(w) {
            mon.finish(w);
            return (mon, r);
        }
    }
    panic!("route did not end");
}

const COAST: Control = Control {
    throttle: 0.0,
    steer: 0.0,
    brake: 0.0,
};
const BRAKE: Control = Control {
    throttle: 0.0,
    steer: 0.0,
    brake: 1.0,
};

#[test]
fn route_completion_half_driven() {
    let (mut w, route) = tiny(15.0, 100.0);
    let mut mon = RouteMonitor::new(&route, (0.0, 0.0), Criteria::default(), w.ego.pos);
    let start = w.ego.pos;
    for k in 1..=101 {
        // 0.5 m per step up to 50.5 m along the route
        w.ego.pos = start + V2::new(0.5 * k as f64, 0.0);
        w.ego.speed = 5.0;
        assert!(mon.update(&w).is_none());
    }
    // points every 1 m: the last one passed is at 50 m of 100 m
    assert!((mon.completion - 50.0).abs() < 1e-9, "{}", mon.completion);
}

#[test]
fn vehicle_collision_penalised_once_and_ego_drives_on() {
    let (mut w, route) = tiny(15.0, 100.0);
    let lane = w.map.road_lane(0, 0, 1).unwrap();
    let pc = w.map.lanes[lane].line.point_at(40.0);
    w.add_parked(pc, 0.0);
    w.ego.speed = 8.0;
    let (mon, end) = drive(&mut w, &route, Criteria::default(), |_, _| Control {
        throttle: 0.3,
        ..COAST
    });
    let coll: Vec<_> = mon
        .events
        .iter()
        .filter(|e| e.kind.is_collision())
        .collect();
    // the contact lasts several steps (and > 5 m): Bench2Drive's rule counts
    // it once (same actor within 5 s)
    assert_eq!(coll.len(), 1, "{:?}", mon.events);
    assert_eq!(coll[0].kind, EventKind::CollisionVehicle);
    // the ego's front (2.45 m) met the parked car's rear (2.3 m) 25 m ahead
    let x0 = w.map.lanes[lane].line.point_at(15.0).x;
    assert!((coll[0].x - x0 - 20.25).abs() < 1.0, "{:?}", coll[0]);
    // not frozen: it drives on to the goal
    assert_eq!(end, EndReason::Completed);
    assert_eq!(mon.completion, 100.0);
    assert!((mon.penalty() - 0.6).abs() < 1e-12);
}

#[test]
fn collision_rule_radius_time_and_speed() {
    use crate::world::ContactKind;
    let (mut w, route) = tiny(15.0, 200.0);
    let mut mon = RouteMonitor::new(&route, (0.0, 0.0), Criteria::default(), w.ego.pos);
    let start = w.ego.pos;
    let count =
        |mon: &mut RouteMonitor, w: &mut World, x: f64, t: f64, c: Vec<(ContactKind, u32)>| {
            w.ego.pos = start + V2::new(x, 0.0);
            w.t = t;
            w.contacts = c;
            mon.update(w);
            mon.events.iter().filter(|e| e.kind.is_collision()).count()
        };
    w.ego.speed = 5.0;
    let a = vec![(ContactKind::Vehicle, 7)];
    let b = vec![(ContactKind::Vehicle, 8)];
    assert_eq!(count(&mut mon, &mut w, 1.0, 0.1, a.clone()), 1);
    // another actor within 5 m of the last counted collision: not counted
    assert_eq!(count(&mut mon, &mut w, 4.0, 0.2, b.clone()), 1);
    // the same actor 10 m on but within 5 s: not counted
    assert_eq!(count(&mut mon, &mut w, 11.0, 1.0, a.clone()), 1);
    // another actor 10 m on: counted
    assert_eq!(count(&mut mon, &mut w, 12.0, 1.1, b.clone()), 2);
    // the first actor again after 5 s and 5 m: counted
    assert_eq!(count(&mut mon, &mut w, 20.0, 6.5, a.clone()), 3);
    // standing still (< 0.1 m/s): not the ego's fault, not counted
    w.ego.speed = 0.05;
    assert_eq!(count(&mut mon, &mut w, 40.0, 20.0, b.clone()), 3);
    // static layout (CARLA's actor 0) never blocks by id: counted once the
    // ego is 5 m from the last collision
    w.ego.speed = 5.0;
    let s = vec![(ContactKind::Static, crate::world::STATIC_ID_BASE)];
    assert_eq!(count(&mut mon, &mut w, 50.0, 21.0, s.clone()), 4);
    assert_eq!(count(&mut mon, &mut w, 60.0, 21.5, s.clone()), 5);
    let kinds: Vec<_> = mon.events.iter().map(|e| e.kind).collect();
    assert_eq!(kinds[4], EventKind::CollisionStatic);
}

#[test]
fn red_light_run_penalised() {
    // start 40 m before the junction box; route straight across it
    let (mut w, route) = tiny(148.0, 90.0);
    // the ego's group (0) is red for the first 105 s
    w.timing[0] = Some(SignalTiming {
        offset: 105.0,
        green: 100.0,
        yellow: 3.0,
        all_red: 2.0,
    });
    assert_eq!(w.light_state(0), crate::world::LightState::Red);
    w.ego.speed = 8.0;
    let (mon, end) = drive(&mut w, &route, Criteria::default(), |_, _| COAST);
    assert_eq!(end, EndReason::Completed);
    let kinds: Vec<_> = mon.events.iter().map(|e| e.kind).collect();
    assert_eq!(kinds, vec![EventKind::RedLight], "{:?}", mon.events);
    assert!((mon.penalty() - 0.7).abs() < 1e-12);
    assert_eq!(mon.completion, 100.0);
}

#[test]
fn off_road_share_penalised_exactly() {
    // the ego drives parallel to a 100 m route, 6 m to its right (on the grass)
    let (mut w, route) = tiny(15.0, 100.0);
    w.ego.pos = w.ego.pos + V2::new(0.0, 6.0);
    w.ego.speed = 10.0;
    let crit = Criteria {
        blocked_s: 1.0,
        ..Default::default()
    };
    let (mon, end) = drive(
        &mut w,
        &route,
        crit,
        |k, _| if k < 30 { COAST } else { BRAKE },
    );
    assert_eq!(end, EndReason::AgentBlocked);
    // 30 steps of 1 m, then v = 10 − 0.8 k for k = 0..12 at 0.1 s each
    let braking: f64 = (0..13).map(|k| (10.0 - 0.8 * k as f64) * 0.1).sum();
    let driven = 30.0 + braking;
    assert!(
        (mon.outside_distance - driven).abs() < 1e-9,
        "{} vs {driven}",
        mon.outside_distance
    );
    let ev = mon
        .events
        .iter()
        .find(|e| e.kind == EventKind::OutsideRouteLanes)
        .unwrap();
    assert!((ev.value.unwrap() - driven).abs() < 1e-9);
    assert!((mon.penalty() - (1.0 - driven / 100.0)).abs() < 1e-9);
    assert!((mon.completion - driven.floor()).abs() < 1e-9);
}

#[test]
fn on_lane_driving_is_not_outside() {
    let (mut w, route) = tiny(15.0, 60.0);
    w.ego.speed = 8.0;
    let (mon, end) = drive(&mut w, &route, Criteria::default(), |_, _| COAST);
    assert_eq!(end, EndReason::Completed);
    assert!(mon.events.is_empty(), "{:?}", mon.events);
    assert_eq!(mon.penalty(), 1.0);
}

fn cfg(dir: &std::path::Path) -> EvalConfig {
    EvalConfig {
        out: dir.to_path_buf(),
        width: 32,
        height: 18,
        criteria: Criteria::default(),
        topdown: false,
        record: crate::eval::RunRecord::plain("test", 0, 1, 2, 32, 18),
        restart: false,
    }
}

#[test]
fn expert_scores_high_on_short_routes() {
    let set = route_set(1, 0);
    let mut pol = ExpertPolicy::default();
    let dir = tempfile::tempdir().unwrap();
    for kind in [
        ScenarioKind::SignalizedJunctionLeftTurn,
        ScenarioKind::PedestrianCrossing,
        ScenarioKind::HighwayCutIn,
    ] {
        let spec = set.iter().find(|s| s.kind == kind).unwrap();
        let (r, _) = run_route(spec, &mut pol, &cfg(dir.path()));
        assert!(r.score >= 90.0, "{}: {:?}", kind.name(), r);
        assert!(r.events.iter().all(|e| !e.kind.is_collision()));
    }
}

/// Returns NaN on route 0 and errors on route 1; coasts otherwise.
struct Faulty {
    route: usize,
}

impl Policy for Faulty {
    fn name(&self) -> String {
        "faulty".into()
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.route = info.spec.id;
        Ok(())
    }
    fn wants_images(&self) -> bool {
        true
    }
    fn act(&mut self, f: &SensorFrame, _w: &World) -> Result<Control, SimError> {
        assert_eq!(f.images[1].width(), 32);
        match self.route {
            0 => Ok(Control {
                throttle: f64::NAN,
                ..COAST
            }),
            1 if f.frame == 3 => Err(SimError::Policy("boom".into())),
            _ => Ok(BRAKE),
        }
    }
}

/// Fails the test if it is ever asked to drive.
struct MustNotRun;

impl Policy for MustNotRun {
    fn name(&self) -> String {
        "must-not-run".into()
    }
    fn reset(&mut self, _: &RouteInfo) -> Result<(), SimError> {
        Err(SimError::Policy("a finished route was run again".into()))
    }
    fn act(&mut self, _: &SensorFrame, _: &World) -> Result<Control, SimError> {
        Err(SimError::Policy("a finished route was run again".into()))
    }
}

#[test]
fn failures_score_zero_and_runs_resume() {
    let dir = tempfile::tempdir().unwrap();
    let routes: Vec<RouteSpec> = route_set(1, 0).into_iter().take(2).collect();
    let c = Criteria {
        blocked_s: 0.5,
        ..Default::default()
    };
    let cfg = EvalConfig {
        criteria: c,
        ..cfg(dir.path())
    };
    let res = evaluate(
        &routes,
        &mut Faulty { route: 0 },
        &cfg,
        &mut |_, _, _, _| {},
    )
    .unwrap();
    assert_eq!(res.routes.len(), 2);
    assert!(
        res.routes
            .iter()
            .all(|r| r.score == 0.0 && r.end_reason == EndReason::PolicyError)
    );
    assert!(res.routes[0].error.as_ref().unwrap().contains("non-finite"));
    assert!(res.routes[1].error.as_ref().unwrap().contains("boom"));
    assert_eq!(res.summary.driving_score, 0.0);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("results.json")).unwrap()).unwrap();
    for k in [
        "driving_score",
        "route_completion",
        "infraction_score",
        "success_rate",
        "collisions_per_km",
        "infractions_per_km",
        "routes",
    ] {
        assert!(json.get(k).is_some(), "results.json lacks {k}");
    }
    let mut resumed = 0;
    let again = evaluate(&routes, &mut MustNotRun, &cfg, &mut |_, _, _, r| {
        resumed += r as usize
    })
    .unwrap();
    assert_eq!(resumed, 2);
    assert_eq!(again.routes, res.routes);
}

#[test]
fn same_seed_same_bytes() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let spec = crate::clip::clip_spec(3, 42);
    let ia = crate::clip::write_clip(&spec, a.path(), 48, 27, Some(30)).unwrap();
    let ib = crate::clip::write_clip(&spec, b.path(), 48, 27, Some(30)).unwrap();
    assert_eq!(ia, ib);
    assert_eq!(ia.frames, 30);
    let mut files = vec![];
    fn walk(d: &std::path::Path, base: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        let mut es: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        es.sort();
        for p in es {
            if p.is_dir() {
                walk(&p, base, out);
            } else {
                out.push(p.strip_prefix(base).unwrap().to_path_buf());
            }
        }
    }
    walk(a.path(), a.path(), &mut files);
    assert_eq!(files.len(), 30 * 4 + 1);
    for f in &files {
        assert_eq!(
            std::fs::read(a.path().join(f)).unwrap(),
            std::fs::read(b.path().join(f)).unwrap(),
            "{}",
            f.display()
        );
    }
    // a frame's annotation has the fields a Bench2Drive reader uses
    let dir = a.path().join(&ia.name);
    let gz = std::fs::read(dir.join("anno/00010.json.gz")).unwrap();
    let mut text = String::new();
    std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&gz[..]), &mut text).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for k in [
        "x",
        "y",
        "theta",
        "speed",
        "throttle",
        "steer",
        "brake",
        "x_target",
        "y_target",
        "next_command",
        "command_near",
        "command_far",
        "sensors",
        "junction",
    ] {
        assert!(v.get(k).is_some(), "annotation lacks {k}");
    }
    assert_eq!(v["bounding_boxes"][0]["class"], "ego_vehicle");
    assert!(
        v["sensors"]["CAM_FRONT"]["intrinsic"][0][0]
            .as_f64()
            .unwrap()
            > 0.0
    );
    let walkers: Vec<_> = v["bounding_boxes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["class"] == "walker")
        .collect();
    assert!(!walkers.is_empty() && walkers.iter().all(|b| b["speed"] == 0.0));
}

#[test]
fn run_folder_records_its_run_and_resumes_byte_identically() {
    let routes: Vec<RouteSpec> = route_set(1, 0).into_iter().take(2).collect();
    let full = tempfile::tempdir().unwrap();
    let c_full = cfg(full.path());
    evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &c_full,
        &mut |_, _, _, _| {},
    )
    .unwrap();
    // interrupted after route 0: only its file exists, then resumed
    let part = tempfile::tempdir().unwrap();
    let c_part = cfg(part.path());
    evaluate(
        &routes[..1],
        &mut ExpertPolicy::default(),
        &c_part,
        &mut |_, _, _, _| {},
    )
    .unwrap();
    std::fs::remove_file(part.path().join("results.json")).unwrap();
    let mut resumed = 0;
    evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &c_part,
        &mut |_, _, _, r| resumed += r as usize,
    )
    .unwrap();
    assert_eq!(resumed, 1);
    let a = std::fs::read(full.path().join("results.json")).unwrap();
    let b = std::fs::read(part.path().join("results.json")).unwrap();
    assert!(
        a == b,
        "resumed results.json differs from the uninterrupted one"
    );
    // another run into the same folder is refused, naming what differs
    let other = EvalConfig {
        record: crate::eval::RunRecord {
            policy: "tcp".into(),
            route_seed: 3,
            ..c_full.record.clone()
        },
        ..cfg(full.path())
    };
    let err = evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &other,
        &mut |_, _, _, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("run.json")
            && err.contains("policy")
            && err.contains("route_seed")
            && err.contains("--restart"),
        "{err}"
    );
    // ... unless asked to start over: every route runs again
    let restart = EvalConfig {
        restart: true,
        ..other
    };
    let mut resumed = 0;
    evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &restart,
        &mut |_, _, _, r| resumed += r as usize,
    )
    .unwrap();
    assert_eq!(resumed, 0);
    // route results without a run.json (unknown origin) are refused too
    std::fs::remove_file(full.path().join("run.json")).unwrap();
    let err = evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &c_full,
        &mut |_, _, _, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("no run.json"), "{err}");
}

#[test]
fn a_corrupt_run_record_is_refused_with_its_parse_error_as_source() {
    use std::error::Error as _;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("run.json"), b"{ not json").unwrap();
    let err = evaluate(&[], &mut MustNotRun, &cfg(dir.path()), &mut |_, _, _, _| {}).unwrap_err();
    match &err {
        SimError::RunRecord { path, .. } => assert!(path.ends_with("run.json"), "{path:?}"),
        e => panic!("expected SimError::RunRecord, got {e:?}"),
    }
    let source = err.source().expect("the JSON error is kept");
    assert!(source.is::<serde_json::Error>(), "{source:?}");
    assert!(err.to_string().contains("--restart"), "{err}");
}

#[test]
fn a_wider_route_set_extends_the_narrower_one_and_reuses_its_routes() {
    // route_set(k, seed) begins with route_set(j, seed) for j < k ...
    for (j, k) in [(1, 2), (1, 5), (2, 4)] {
        let a = route_set(j, 7);
        let b = route_set(k, 7);
        assert_eq!(b.len(), ScenarioKind::ALL.len() * k);
        assert_eq!(
            &b[..a.len()],
            &a[..],
            "route_set({k}) does not begin with route_set({j})"
        );
    }
    // ... so a run folder of the narrower set resumes into the wider one:
    // its route files are reused, only the new routes are driven.
    let narrow: Vec<RouteSpec> = route_set(1, 0).into_iter().take(2).collect();
    let wide: Vec<RouteSpec> = route_set(2, 0).into_iter().take(3).collect();
    let dir = tempfile::tempdir().unwrap();
    evaluate(
        &narrow,
        &mut ExpertPolicy::default(),
        &cfg(dir.path()),
        &mut |_, _, _, _| {},
    )
    .unwrap();
    let wider = EvalConfig {
        record: crate::eval::RunRecord::plain("test", 0, 2, 3, 32, 18),
        ..cfg(dir.path())
    };
    let mut resumed = 0;
    let r = evaluate(
        &wide,
        &mut ExpertPolicy::default(),
        &wider,
        &mut |_, _, _, r| resumed += r as usize,
    )
    .unwrap();
    assert_eq!(resumed, 2);
    assert_eq!(r.routes.len(), 3);
    // another route seed is still refused
    let other = EvalConfig {
        record: crate::eval::RunRecord::plain("test", 1, 2, 3, 32, 18),
        ..cfg(dir.path())
    };
    let err = evaluate(
        &wide,
        &mut ExpertPolicy::default(),
        &other,
        &mut |_, _, _, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("route_seed"), "{err}");
}

/// 3 s of driving per route: enough to tell routes apart, quick to run.
fn short(dir: &std::path::Path) -> EvalConfig {
    EvalConfig {
        criteria: Criteria {
            timeout_base: 3.0,
            timeout_per_m: 0.0,
            ..Criteria::default()
        },
        ..cfg(dir)
    }
}

fn route_files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir.join("routes"))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_pool_of_policies_scores_every_route_as_one_policy_does() {
    use crate::eval::evaluate_pool;
    let (one, pool) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let routes: Vec<RouteSpec> = route_set(1, 0).into_iter().take(5).collect();
    let seq = evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &short(one.path()),
        &mut |_, _, _, _| {},
    )
    .unwrap();
    let mut policies: Vec<Box<dyn Policy + Send>> = (0..2)
        .map(|_| Box::new(ExpertPolicy::default()) as Box<dyn Policy + Send>)
        .collect();
    let mut seen = vec![];
    let par = evaluate_pool(
        &routes,
        &mut policies,
        &short(pool.path()),
        &mut |d, t, r, res| {
            assert!(!res);
            assert_eq!(t, 5);
            seen.push((d, r.id));
        },
    )
    .unwrap();
    // every route once, `done` counting up; the results in set order
    assert_eq!(
        seen.iter().map(|s| s.0).collect::<Vec<_>>(),
        vec![1, 2, 3, 4, 5]
    );
    let mut ids: Vec<usize> = seen.iter().map(|s| s.1).collect();
    ids.sort();
    assert_eq!(ids, routes.iter().map(|r| r.id).collect::<Vec<_>>());
    assert_eq!(par.routes, seq.routes);
    assert!(seq.routes.iter().any(|r| r.frames > 0));
    assert_eq!(route_files(pool.path()), route_files(one.path()));
    for f in ["results.json", "results.md"] {
        assert_eq!(
            std::fs::read(pool.path().join(f)).unwrap(),
            std::fs::read(one.path().join(f)).unwrap(),
            "{f}"
        );
    }
    // a finished folder resumes without driving
    let mut idle: Vec<Box<dyn Policy + Send>> = vec![Box::new(MustNotRun), Box::new(MustNotRun)];
    let mut resumed = 0;
    let again = evaluate_pool(
        &routes,
        &mut idle,
        &short(pool.path()),
        &mut |_, _, _, r| resumed += r as usize,
    )
    .unwrap();
    assert_eq!((resumed, again.routes), (5, seq.routes));
    // no policy: an error, not a hang
    assert!(evaluate_pool(&routes, &mut [], &short(pool.path()), &mut |_, _, _, _| {}).is_err());
}

#[test]
fn a_pool_returns_the_first_error_and_keeps_the_routes_it_finished() {
    use crate::eval::evaluate_pool;
    let dir = tempfile::tempdir().unwrap();
    let routes: Vec<RouteSpec> = route_set(1, 0).into_iter().take(3).collect();
    // route 1's result cannot be written: its file is a folder, which the
    // atomic write cannot rename over
    let blocker = dir.path().join("routes").join("route_001.json");
    std::fs::create_dir_all(blocker.join("x")).unwrap();
    let c = short(dir.path());
    std::fs::write(
        dir.path().join("run.json"),
        serde_json::to_vec(&c.record).unwrap(),
    )
    .unwrap();
    let mut policies: Vec<Box<dyn Policy + Send>> = (0..2)
        .map(|_| Box::new(ExpertPolicy::default()) as Box<dyn Policy + Send>)
        .collect();
    let err = evaluate_pool(&routes, &mut policies, &c, &mut |_, _, _, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("route_001.json"), "{err}");
    assert!(!dir.path().join("results.json").exists());
    // route 0 was handed out first and finished: its file is kept
    assert!(dir.path().join("routes").join("route_000.json").is_file());
}

#[test]
fn a_run_folder_has_one_look_and_records_it() {
    use crate::visuals::VisualsMode;
    let dir = tempfile::tempdir().unwrap();
    let varied: Vec<_> = route_set(1, 0)
        .into_iter()
        .take(1)
        .map(|r| r.with_visuals(VisualsMode::Varied))
        .collect();
    // routes in one look, a record of the other: refused before driving
    let e = evaluate(
        &varied,
        &mut ExpertPolicy::default(),
        &cfg(dir.path()),
        &mut |_, _, _, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("route 0 is drawn varied") && e.contains("says plain"),
        "{e}"
    );
    assert!(!dir.path().join("run.json").exists());
    // the plain look is not written (run.json as before the field); the
    // varied one is, and a plain run is not resumed into its folder
    let plain = serde_json::to_value(&cfg(dir.path()).record).unwrap();
    assert!(plain.get("visuals").is_none(), "{plain}");
    let back: crate::eval::RunRecord = serde_json::from_value(plain).unwrap();
    assert_eq!(back.visuals, VisualsMode::Plain);
    let rec = cfg(dir.path()).record.with_visuals(VisualsMode::Varied);
    assert_eq!(serde_json::to_value(&rec).unwrap()["visuals"], "varied");
    let d = cfg(dir.path()).record.differences(&rec);
    assert_eq!(d, ["visuals: plain there, varied now"]);
    let d = rec.differences(&cfg(dir.path()).record);
    assert_eq!(d, ["visuals: varied there, plain now"]);
}
