//! The privileged references as policies (moved with them from bkd-sim's
//! closed-loop tests): the oracle drives a route through TCP's controller
//! and its waypoints are the expert's roll-out in the ego frame; the blind
//! floor's world keeps only the road and the ego, and its waypoints ignore
//! what the oracle stops for.

use bkd_sim::agents::EgoParams;
use bkd_sim::eval::{EvalConfig, Policy, RouteInfo, run_route};
use bkd_sim::map::{Layout, Map};
use bkd_sim::metrics::{Criteria, EndReason};
use bkd_sim::route::Route;
use bkd_sim::scenario::{ScenarioKind, route_set};
use bkd_sim::world::{SignalTiming, World};

use crate::blind::BlindPolicy;
use crate::oracle::OraclePolicy;
use crate::tcp_policy::ControlOptions;

/// A world on the cross map with the ego on the west arm's eastbound right
/// lane at arc length `s0`, no drag, and a straight `len` m route (as
/// bkd-sim's closed-loop tests build it).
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

fn cfg(dir: &std::path::Path) -> EvalConfig {
    EvalConfig {
        out: dir.to_path_buf(),
        width: 32,
        height: 18,
        criteria: Criteria::default(),
        topdown: false,
        record: bkd_sim::eval::RunRecord::plain("test", 0, 1, 2, 32, 18),
        restart: false,
    }
}

#[test]
fn oracle_drives_a_route_through_the_controller() {
    let set = route_set(1, 0);
    let spec = set
        .iter()
        .find(|s| s.kind == ScenarioKind::LaneFollowing)
        .unwrap();
    let mut pol = OraclePolicy::new(ControlOptions::default());
    assert!(pol.name().contains("privileged reference"));
    let dir = tempfile::tempdir().unwrap();
    let (r, _) = run_route(spec, &mut pol, &cfg(dir.path()));
    assert_eq!(r.end_reason, EndReason::Completed, "{r:?}");
    assert!(r.score >= 90.0, "{r:?}");
    assert!(r.events.iter().all(|e| !e.kind.is_collision()), "{r:?}");
}

#[test]
fn oracle_waypoints_are_the_expert_rollout_in_the_ego_frame() {
    let (mut w, route) = tiny(15.0, 100.0);
    w.ego.speed = 8.0;
    let mut pol = OraclePolicy::new(ControlOptions::default());
    pol.reset(&RouteInfo {
        spec: route_set(1, 0)[0],
        route: route.clone(),
    })
    .unwrap();
    let wps = pol.waypoints(&w, &route);
    // straight road, about 8 m/s: 4, 8, 12, 16 m ahead, on the lane centre
    for (k, p) in wps.iter().enumerate() {
        let ahead = 4.0 * (k + 1) as f32;
        assert!((p[0] - ahead).abs() < 1.0, "{wps:?}");
        assert!(p[1].abs() < 0.05, "{wps:?}");
    }
    // the roll-out ran on a copy: the world did not move
    assert_eq!(w.frame, 0);
}

#[test]
fn road_only_keeps_the_road_and_the_ego() {
    let set = route_set(1, 0);
    for spec in &set {
        let sc = bkd_sim::scenario::Scenario::build(spec.kind, spec.seed).unwrap();
        let v = crate::blind::road_only(&sc.world);
        assert!(v.vehicles.is_empty() && v.parked.is_empty() && v.walkers.is_empty());
        assert!(v.props.is_empty() && v.spawners.is_empty() && v.map.lights.is_empty());
        assert!(v.signal_triggers.is_empty());
        assert_eq!(v.ego.pos, sc.world.ego.pos);
        assert_eq!(v.map.lanes.len(), sc.world.map.lanes.len());
        assert_eq!(v.map.statics.len(), sc.world.map.statics.len());
    }
}

#[test]
fn blind_waypoints_ignore_what_the_oracle_stops_for() {
    let (mut w, route) = tiny(15.0, 100.0);
    w.ego.speed = 8.0;
    // a parked car in the ego's lane 14 m ahead, the lane to its left clear
    let lane = w.map.road_lane(0, 0, 1).unwrap();
    let line = w.map.lanes[lane].line.clone();
    w.add_parked(line.point_at(29.0), line.heading_at(29.0).yaw());
    let info = RouteInfo {
        spec: route_set(1, 0)[0],
        route: route.clone(),
    };
    let mut oracle = OraclePolicy::new(ControlOptions::default());
    let mut blind = BlindPolicy::new(ControlOptions::default());
    oracle.reset(&info).unwrap();
    blind.reset(&info).unwrap();
    assert!(blind.name().contains("blind floor (privileged reference"));
    let o = oracle.waypoints(&w, &route);
    let b = blind.waypoints(&w, &route);
    // the oracle leaves the lane to pass the car (the expert changes to
    // the lane on its left, y < 0); the blind follower drives on through
    // it on the lane centre at about 8 m/s, as on an empty road
    assert!(o[3][1] < -1.5, "oracle {o:?}");
    assert!((b[3][0] - 16.0).abs() < 1.0, "blind {b:?}");
    assert!(b.iter().all(|p| p[1].abs() < 0.05), "blind {b:?}");
    // the world was not changed by either roll-out
    assert_eq!(w.parked.len(), 1);
    assert_eq!(w.frame, 0);
}
