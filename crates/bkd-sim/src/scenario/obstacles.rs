//! Types where the ego's lane is blocked and the route runs through it, as
//! Bench2Drive's routes do (`route_obstacles.py`,
//! `construction_crash_vehicle.py`): no lane-change command is given; the
//! planner must leave the lane on its own and come back (the expert does
//! it from what it perceives, `expert.rs`'s detour).

use super::{Built, ROUTE_LEN, approach, ego_world, leaving, populate};
use crate::SimError;
use crate::geom::Polyline;
use crate::map::{Layout, Map};
use crate::route::Route;
use crate::world::World;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// CARLA's construction cone (`static.prop.constructioncone`), half sizes
/// (length, width, height), metres (approximate).
pub const CONE_HALF: [f64; 3] = [0.2, 0.2, 0.35];
/// The construction warning sign (`static.prop.warningconstruction`), half
/// sizes, metres (approximate).
pub const WARNING_HALF: [f64; 3] = [0.3, 0.9, 0.9];

/// A work zone closing lane `line` (its right lane): a warning sign in the
/// lane centre at `s_sign`, a taper of cones from the right edge to 1.2 m
/// left of the centre ending at `s_zone`, then cones every 3 m along that
/// line for `len` metres.
fn add_work_zone(w: &mut World, line: &Polyline, s_sign: f64, s_zone: f64, len: f64) {
    let at = |s: f64, lat: f64| {
        (
            line.point_at(s) + line.heading_at(s).right() * lat,
            line.heading_at(s).yaw(),
        )
    };
    let (p, yaw) = at(s_sign, 0.0);
    w.add_prop(
        "static.prop.warningconstruction",
        p,
        yaw,
        WARNING_HALF,
        [235, 190, 30],
    );
    let cone = [235, 110, 20];
    for k in 0..4 {
        let u = k as f64 / 3.0;
        let (p, yaw) = at(s_zone - 9.0 + 9.0 * u, 1.5 - 2.7 * u);
        w.add_prop("static.prop.constructioncone", p, yaw, CONE_HALF, cone);
    }
    let mut s = s_zone + 3.0;
    while s <= s_zone + len {
        let (p, yaw) = at(s, -1.2);
        w.add_prop("static.prop.constructioncone", p, yaw, CONE_HALF, cone);
        s += 3.0;
    }
}

/// Traffic common to the blocked-lane types: a car in the free inner lane
/// 45–60 m ahead, both leaving lanes filled.
fn blocked_lane_traffic(
    w: &mut World,
    rng: &mut ChaCha8Rng,
    arm: usize,
    s0: f64,
) -> Result<(), SimError> {
    let l0 = approach(&w.map, arm, 0)?;
    w.add_vehicle(l0, s0 + rng.gen_range(45.0..60.0), 8.0, 8.5, vec![]);
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok(())
}

/// Two parked vehicles (the second 8–10 m before the first) block the
/// outer lane 65–85 m ahead (upstream has one); the route stays in that lane
/// (Bench2Drive's ParkedObstacle, `route_obstacles.py`).
pub(super) fn parked_obstacle(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let s_park = s0 + rng.gen_range(65.0..85.0);
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    let h = line.heading_at(s_park);
    w.add_parked(line.point_at(s_park) + h.right() * 0.3, h.yaw());
    let s2 = s_park - rng.gen_range(8.0..10.0);
    w.add_parked(line.point_at(s2) + h.right() * 0.4, h.yaw() + 0.05);
    blocked_lane_traffic(&mut w, rng, arm, s0)?;
    Ok((w, route, (s_park - s0 - 50.0, s_park - s0 + 10.0)))
}

/// A work zone (a warning sign, a cone taper, 15–25 m of cones) closes the
/// outer lane 70–90 m ahead; the route stays in that lane (Bench2Drive's
/// ConstructionObstacle, `construction_crash_vehicle.py`).
pub(super) fn construction_obstacle(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let s_zone = s0 + rng.gen_range(70.0..90.0);
    let zone_len = rng.gen_range(15.0..25.0);
    let s_sign = s_zone - 12.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    add_work_zone(&mut w, &line, s_sign, s_zone, zone_len);
    blocked_lane_traffic(&mut w, rng, arm, s0)?;
    Ok((
        w,
        route,
        (s_sign - s0 - 50.0, s_zone + zone_len - s0 + 10.0),
    ))
}

/// CARLA's `static.prop.warningaccident` sign, half sizes, metres
/// (approximate).
pub const ACCIDENT_SIGN_HALF: [f64; 3] = [0.3, 0.9, 0.9];

/// An accident in the outer lane 70–90 m ahead: a warning sign, 10 m after
/// it a police car (`vehicle.dodge.charger_police_2020`), then two crashed
/// vehicles 10 m and 16 m beyond, askew (upstream `_first_distance` 10,
/// `_second_distance` 6); the route stays in that lane (Bench2Drive's
/// Accident, `route_obstacles.py`).
pub(super) fn accident(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let s_sign = s0 + rng.gen_range(70.0..90.0);
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    let h = line.heading_at(s_sign);
    w.add_prop(
        "static.prop.warningaccident",
        line.point_at(s_sign),
        h.yaw(),
        ACCIDENT_SIGN_HALF,
        [230, 60, 30],
    );
    let police = s_sign + 10.0;
    w.add_parked_with(
        line.point_at(police) + h.right() * 0.2,
        h.yaw(),
        [2.5, 1.0, 0.75],
        [25, 25, 40],
    );
    let colors = [[150, 40, 40], [200, 200, 210], [40, 90, 60]];
    for (k, ds) in [10.0, 16.0].into_iter().enumerate() {
        let s = police + ds + rng.gen_range(-0.5..0.5);
        let skew = rng.gen_range(0.08..0.25) * if k == 0 { 1.0 } else { -1.0 };
        let c = colors[rng.gen_range(0..colors.len())];
        w.add_parked_with(
            line.point_at(s) + h.right() * 0.3,
            h.yaw() + skew,
            [2.3, 1.0, 0.75],
            c,
        );
    }
    blocked_lane_traffic(&mut w, rng, arm, s0)?;
    Ok((w, route, (s_sign - s0 - 50.0, police + 16.0 - s0 + 15.0)))
}
