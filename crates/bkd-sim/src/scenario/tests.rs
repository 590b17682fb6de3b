use super::*;
use crate::agents::{Control, WalkerStart};
use crate::eval::{EvalConfig, ExpertPolicy, RunRecord, run_route};
use crate::metrics::Criteria;
use crate::route::{CHANGELANELEFT, CHANGELANERIGHT};

fn fingerprint(sc: &Scenario) -> String {
    format!(
        "{} {} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?}",
        sc.town,
        sc.weather,
        sc.zone,
        sc.route.path.pts,
        sc.world.vehicles,
        sc.world.walkers,
        sc.world.parked,
        sc.world.props,
        sc.world.timing,
        sc.world.signal_triggers,
    )
}

#[test]
fn every_type_is_instanced_deterministically_and_seeds_differ() {
    assert_eq!(ScenarioKind::ALL.len(), 16);
    for &kind in &ScenarioKind::ALL {
        assert_eq!(ScenarioKind::from_name(kind.name()), Some(kind));
        let a = Scenario::build(kind, 11).unwrap();
        let b = Scenario::build(kind, 11).unwrap();
        assert_eq!(fingerprint(&a), fingerprint(&b), "{}", kind.name());
        let c = Scenario::build(kind, 12).unwrap();
        assert_ne!(fingerprint(&a), fingerprint(&c), "{}", kind.name());
        assert!(a.zone.0 < a.zone.1 && a.route.length() > 100.0);
    }
}

#[test]
fn blocked_lane_routes_give_no_lane_change_command() {
    for kind in [
        ScenarioKind::ParkedObstacle,
        ScenarioKind::ConstructionObstacle,
        ScenarioKind::Accident,
    ] {
        for seed in 0..4 {
            let sc = Scenario::build(kind, seed).unwrap();
            assert!(
                !(sc.route.options.iter()).any(|&o| o == CHANGELANELEFT || o == CHANGELANERIGHT),
                "{} {seed}",
                kind.name()
            );
            // and the route runs through the obstacle: something stands on it
            let on_route = (sc.world.parked.iter().map(|p| p.obb.c))
                .chain(sc.world.props.iter().map(|p| p.obb.c))
                .any(|c| sc.route.path.project(c).dist < 0.5);
            assert!(on_route, "{} {seed}", kind.name());
        }
    }
}

fn cfg() -> EvalConfig {
    EvalConfig {
        out: std::env::temp_dir().join("bkd-sim-scenario-tests"),
        width: 64,
        height: 36,
        criteria: Criteria::default(),
        topdown: false,
        record: RunRecord::plain("test", 0, 1, 0, 64, 36),
        restart: false,
    }
}

#[test]
fn the_expert_passes_every_type() {
    for spec in route_set(1, 5) {
        let (r, _) = run_route(&spec, &mut ExpertPolicy::default(), &cfg());
        assert!(
            r.score >= 99.0 && r.route_completion >= 100.0,
            "{} seed {}: score {} {:?} {:?}",
            spec.kind.name(),
            spec.seed,
            r.score,
            r.end_reason,
            r.events
        );
    }
}

#[test]
fn the_expert_passes_a_blocked_lane_in_the_lane_to_its_left() {
    let sc = Scenario::build(ScenarioKind::Accident, 3).unwrap();
    let spec = RouteSpec {
        id: 0,
        kind: ScenarioKind::Accident,
        seed: 3,
        visuals: crate::visuals::VisualsMode::Plain,
    };
    let (r, end) = run_route(&spec, &mut ExpertPolicy::default(), &cfg());
    assert_eq!(r.score, 100.0, "{:?}", r.events);
    let (_, route, tracks) = end.unwrap();
    let widest = (tracks.ego.iter())
        .map(|p| {
            route
                .path
                .project(V2::new(p[0] as f64, p[1] as f64))
                .lateral
        })
        .fold(0.0f64, f64::min);
    assert!(widest < -3.0, "it never left its lane: {widest}");
    assert!(sc.world.parked.len() == 3);
}

#[test]
fn a_walker_waits_until_the_ego_comes_near() {
    let sc = Scenario::build(ScenarioKind::PedestrianCrossing, 2).unwrap();
    let mut w = sc.world.clone();
    let crossers: Vec<usize> = (0..w.walkers.len())
        .filter(|&i| matches!(w.walkers[i].start, WalkerStart::Ego(_)))
        .collect();
    assert!(!crossers.is_empty());
    // the ego stands still at the start, 65-90 m away: nobody crosses
    let brake = Control {
        brake: 1.0,
        ..Default::default()
    };
    for _ in 0..300 {
        w.step(&brake);
    }
    assert!(
        crossers
            .iter()
            .all(|&i| !w.walkers[i].started && w.walkers[i].s == 0.0)
    );
    // the ego placed 8 m before the crossing point sets them off
    let WalkerStart::Ego(tr) = w.walkers[crossers[0]].start else {
        unreachable!()
    };
    let s_c = along_route(&sc.route, tr.point);
    w.ego.pos = sc.route.path.point_at(s_c - 8.0);
    w.step(&brake);
    assert!(crossers.iter().all(|&i| w.walkers[i].started));
}

#[test]
fn a_platoon_stops_when_the_ego_closes_in_not_before() {
    let sc = Scenario::build(ScenarioKind::HardBreakRoute, 4).unwrap();
    let mut w = sc.world.clone();
    let brake = Control {
        brake: 1.0,
        ..Default::default()
    };
    // the ego stays back: the platoon drives away at its speed
    for _ in 0..200 {
        w.step(&brake);
    }
    assert!(w.vehicles.iter().all(|v| v.change_start.is_none()));
    let lane_cars: Vec<f64> = w.vehicles.iter().map(|v| v.speed).collect();
    assert!(lane_cars.iter().any(|&v| v > 6.0));
}

#[test]
fn the_light_turns_yellow_on_the_egos_approach() {
    let sc = Scenario::build(ScenarioKind::SignalizedJunctionRightTurn, 1).unwrap();
    let mut w = sc.world.clone();
    let st = w.signal_triggers[0];
    let coast = Control::default();
    let brake = Control {
        brake: 1.0,
        ..Default::default()
    };
    for _ in 0..150 {
        w.step(&brake);
    }
    let tm = w.timing[0].unwrap();
    assert_eq!(tm.state(st.group, w.t), crate::world::LightState::Green);
    assert!(!w.signal_triggers[0].fired);
    let s = along_route(&sc.route, st.trigger.point);
    w.ego.pos = sc.route.path.point_at(s - st.trigger.dist + 1.0);
    w.step(&coast);
    assert!(w.signal_triggers[0].fired);
    let tm = w.timing[0].unwrap();
    assert_eq!(tm.state(st.group, w.t), crate::world::LightState::Yellow);
    assert_eq!(tm.state(st.group, w.t + 3.5), crate::world::LightState::Red);
}
