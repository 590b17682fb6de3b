//! Types with pedestrians crossing the ego's lane: a crossing in the open
//! (PedestrianCrossing), one from behind a roadside object
//! (DynamicObjectCrossing) and one from between parked cars
//! (ParkingCrossingPedestrian). Each walker starts when the ego's time to
//! the crossing point falls below the walker's time to the ego's corridor
//! plus a margin drawn per instance (or the ego is within a drawn
//! distance), as scenario_runner's `InTimeToArrivalToLocation` /
//! `InTriggerDistanceToLocation` pair does, and stands in the ego's lane
//! for a few seconds, so it meets the ego whatever its speed.

use super::{Built, ROUTE_LEN, approach, ego_world, leaving, populate};
use crate::SimError;
use crate::agents::{Trigger, WalkerStart};
use crate::geom::V2;
use crate::map::{LANE_WIDTH, Layout, Map, ROAD_HALF, SIDEWALK};
use crate::route::Route;
use crate::world::World;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Half the width of the band around the ego's path a walker must reach
/// to be hit: the ego's half width (1.05 m) and the walker's (0.3 m).
const BAND: f64 = 1.35;

/// How a walker crosses: from `d_start` m on side `side` (+1: from the
/// ego's right) of the crossing point `c` on the ego's lane centre, across
/// to `d_end` m on the other side, at `speed`, standing `hold` s at `c`.
struct Crossing {
    c: V2,
    heading: V2,
    side: f64,
    d_start: f64,
    d_end: f64,
    speed: f64,
    margin: f64,
    dist: f64,
    hold: f64,
}

/// Adds the walker of `x`; it starts when the ego's time to `x.c` falls to
/// its time to the band plus `x.margin`, or the ego is within `x.dist`.
fn add_crossing(w: &mut World, x: &Crossing) -> usize {
    let rn = x.heading.right();
    let from = x.c + rn * (x.side * x.d_start);
    let to = x.c - rn * (x.side * x.d_end);
    let trigger = Trigger {
        point: x.c,
        dist: x.dist,
        time: (x.d_start - BAND).max(0.0) / x.speed + x.margin,
    };
    let wi = w.add_walker(vec![from, to], x.speed, WalkerStart::Ego(trigger));
    w.walkers[wi].pause_at = x.d_start;
    w.walkers[wi].pause_s = x.hold;
    wi
}

/// Pedestrians crossing 65–90 m ahead: 1–3 at a mid-block crosswalk, or
/// (30 %) one jaywalker with no crosswalk, from a random side at
/// 1.2–1.6 m/s; they start 0.3–1.2 s before they would reach the ego's
/// corridor at its arrival (or when it is within 10–14 m) and stand in its
/// lane for 2–4 s; background walkers on the sidewalk (Bench2Drive's
/// PedestrianCrossing, `pedestrian_crossing.py`).
pub(super) fn pedestrian_crossing(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let jay = rng.gen_bool(0.3);
    let idx = rng.gen_range(0..2usize);
    let s0 = 15.0;
    let s_cw = s0 + rng.gen_range(65.0..90.0);
    // a mid-block crosswalk at the lane's s_cw: convert to road distance from node a
    let probe = Map::build(Layout::Cross, &[]);
    let lane = approach(&probe, arm, idx)?;
    let p_cw = probe.lanes[lane].line.point_at(s_cw);
    let road = &probe.roads[arm];
    let d_from_a = (p_cw - probe.nodes[road.a].pos).dot(road.dir);
    let map = if jay {
        probe
    } else {
        Map::build(Layout::Cross, &[(arm, d_from_a)])
    };
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    let h = line.heading_at(s_cw);
    let rn = h.right();
    let n = if jay { 1 } else { rng.gen_range(1..4usize) };
    let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    let walk = ROAD_HALF + SIDEWALK / 2.0;
    // the ego's lane centre lies (idx + 0.5) lanes right of the road centre
    let lane_off = (idx as f64 + 0.5) * LANE_WIDTH;
    let margin = rng.gen_range(0.3..1.2);
    let dist = rng.gen_range(10.0..14.0);
    let hold = rng.gen_range(2.0..4.0);
    for i in 0..n {
        let c = line.point_at(s_cw) + h * (i as f64 * 1.0 - 1.0);
        add_crossing(
            &mut w,
            &Crossing {
                c,
                heading: h,
                side,
                d_start: walk - side * lane_off,
                d_end: walk + side * lane_off,
                speed: rng.gen_range(1.2..1.6),
                margin,
                dist,
                hold,
            },
        );
    }
    // background walkers along the sidewalks
    for k in 0..3 {
        let a = line.point_at(s0 + 20.0 + 40.0 * k as f64) + rn * (ROAD_HALF / 2.0 + walk);
        w.add_walker(vec![a, a + h * 60.0], 1.3, WalkerStart::At(0.0));
    }
    let mut r2 = rng.clone();
    let ol = leaving(&w.map, arm, 0)?;
    populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    Ok((w, route, (s_cw - s0 - 40.0, s_cw - s0 + 10.0)))
}

/// CARLA's `static.prop.vendingmachine`, half sizes, metres (approximate).
pub const VENDING_HALF: [f64; 3] = [0.45, 0.55, 1.0];

/// The ego in the outer lane; 60–85 m ahead a vending machine stands at the
/// sidewalk's edge and a pedestrian hidden behind it steps out across the
/// road at 2 m/s (upstream's `_adversary_speed`), 1–1.6 s before it would
/// reach the ego's corridor at its arrival (upstream's reaction time
/// 2.1 s) or when the ego is within 6 m (upstream's `_min_trigger_dist`),
/// and stands in the lane 2–4 s (Bench2Drive's DynamicObjectCrossing,
/// `object_crash_vehicle.py`, blocker `static.prop.vendingmachine`).
pub(super) fn dynamic_object_crossing(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    let s_c = s0 + rng.gen_range(60.0..85.0);
    let h = line.heading_at(s_c);
    let rn = h.right();
    let edge = LANE_WIDTH / 2.0;
    let d_start = edge + 1.0;
    let c = line.point_at(s_c);
    // the blocker between the walker and the approaching ego
    w.add_prop(
        "static.prop.vendingmachine",
        c - h * 1.1 + rn * d_start,
        h.yaw() + std::f64::consts::FRAC_PI_2,
        VENDING_HALF,
        [170, 30, 40],
    );
    add_crossing(
        &mut w,
        &Crossing {
            c,
            heading: h,
            side: 1.0,
            d_start,
            d_end: 2.0 * ROAD_HALF - edge + 1.5,
            speed: 2.0,
            margin: rng.gen_range(1.0..1.6),
            dist: 6.0,
            hold: rng.gen_range(2.0..4.0),
        },
    );
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok((w, route, (s_c - s0 - 40.0, s_c - s0 + 10.0)))
}

/// The ego in the inner lane passes 5–6 cars parked in the outer lane
/// 60–85 m ahead; a pedestrian steps out from the gap after the first car
/// and another from a gap 2–4 cars further (upstream has one), each at
/// 2 m/s, 0.9–1.4 s before it would reach the ego's corridor at its
/// arrival (upstream's reaction time 2.15 s) or when the ego is within
/// 6 m, and stands in the ego's lane 2–4 s (Bench2Drive's
/// ParkingCrossingPedestrian, `object_crash_vehicle.py`).
pub(super) fn parking_crossing_pedestrian(
    rng: &mut ChaCha8Rng,
    arm: usize,
) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 0)?;
    let outer = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let oline = map.lanes[outer].line.clone();
    let mut w = ego_world(map, lane, s0);
    let s_c = s0 + rng.gen_range(55.0..70.0);
    let n = rng.gen_range(5..7usize);
    let k_gap = 1;
    let k_gap2 = rng.gen_range(3..n);
    let gap = 2.4;
    let mut s = s_c - 2.3 - gap / 2.0 - (k_gap - 1) as f64 * 6.8;
    let mut gaps = vec![];
    for k in 0..n {
        if k == k_gap || k == k_gap2 {
            gaps.push(s - 6.8 + 2.3 + gap / 2.0);
            s += gap + 4.6 - 6.8;
        }
        let hh = oline.heading_at(s);
        w.add_parked(
            oline.point_at(s) + hh.right() * 0.6,
            hh.yaw() + rng.gen_range(-0.03..0.03),
        );
        s += 6.8;
    }
    let last = gaps.last().copied().unwrap_or(s_c);
    for sg in gaps {
        let h = line.heading_at(sg);
        add_crossing(
            &mut w,
            &Crossing {
                c: line.point_at(sg),
                heading: h,
                side: 1.0,
                d_start: LANE_WIDTH + 0.6,
                d_end: LANE_WIDTH / 2.0 + 3.0,
                speed: 2.0,
                margin: rng.gen_range(0.9..1.4),
                dist: 6.0,
                hold: rng.gen_range(2.0..4.0),
            },
        );
    }
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok((w, route, (s_c - s0 - 40.0, last - s0 + 10.0)))
}
