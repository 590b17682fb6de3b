//! Junction types: signalised right and left turns, the T-junction merge,
//! a red-light runner, an unsignalised left turn and a turn onto a road a
//! pedestrian crosses. The adversary cars wait at rest and start when the
//! ego's time to the conflict point falls to 4–5.5 s (or it is within a
//! drawn distance), at the speed that brings them there with the ego
//! ([`super::sync_vehicle`]); lights turn yellow on the ego's approach
//! ([`crate::world::SignalTrigger`]).

use super::{
    APPROACH_LEN, Built, ROUTE_LEN, approach, ego_world, group_of, offset_for_yellow, opposite,
    populate, spawner, sync_vehicle, trigger,
};
use crate::SimError;
use crate::agents::{Trigger, WalkerStart};
use crate::map::{LANE_WIDTH, LaneKind, Layout, Map, ROAD_HALF, SIDEWALK, Turn};
use crate::route::Route;
use crate::world::{SignalTiming, SignalTrigger, World};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Sets the centre junction's cycle so that the group of `lane` is green
/// from t = 0 for `green` s (then yellow 3 s, all-red 2 s).
fn green_for(w: &mut World, lane: usize, green: f64) {
    let g = group_of(&w.map, lane);
    let tm = SignalTiming {
        offset: 0.0,
        green,
        yellow: 3.0,
        all_red: 2.0,
    };
    w.timing[0] = Some(SignalTiming {
        offset: offset_for_yellow(&tm, g, green),
        ..tm
    });
}

/// The perpendicular arms of a cross arm.
fn perpendicular(arm: usize) -> [usize; 2] {
    if arm < 2 { [2, 3] } else { [0, 1] }
}

/// A pedestrian crossing the road the route turns onto, 8–14 m past the
/// junction (`j1`: the route's junction end), from the right sidewalk at
/// 1.6–2.2 m/s; it starts 0.4–1.2 s before it would reach the ego's
/// corridor at its arrival (or when the ego is within 8–12 m) and stands in
/// the ego's lane 3–5 s. Returns the crossing's route arc length.
fn exit_walker(w: &mut World, rng: &mut ChaCha8Rng, route: &Route, j1: f64) -> f64 {
    let s_c = j1 + rng.gen_range(8.0..14.0);
    let c = route.path.point_at(s_c);
    let h = route.path.heading_at(s_c);
    let exit_idx = match w.map.road_lane_at(c) {
        Some((l, _)) => match w.map.lanes[l].kind {
            LaneKind::Road { index, .. } => index,
            _ => 0,
        },
        None => 0,
    };
    let lane_off = (exit_idx as f64 + 0.5) * LANE_WIDTH;
    let walk = ROAD_HALF + SIDEWALK / 2.0;
    let d_start = walk - lane_off;
    let speed = rng.gen_range(1.6..2.2);
    let tr = Trigger {
        point: c,
        dist: rng.gen_range(8.0..12.0),
        time: (d_start - 1.35).max(0.0) / speed + rng.gen_range(0.4..1.2),
    };
    let rn = h.right();
    let wi = w.add_walker(
        vec![c + rn * d_start, c - rn * (walk + lane_off)],
        speed,
        WalkerStart::Ego(tr),
    );
    w.walkers[wi].pause_at = d_start;
    w.walkers[wi].pause_s = rng.gen_range(3.0..5.0);
    s_c
}

/// A right turn from the outer lane at the signalised junction; the ego's
/// light is green from the start and turns yellow when the ego's time to
/// the stop line falls to 3.3–4.2 s (or it is within 20–26 m), so it is
/// red when the ego gets there; cross traffic straight through on the
/// perpendicular arms, from spawners; on the road it turns onto a
/// pedestrian crosses ([`exit_walker`]) (Bench2Drive's
/// SignalizedJunctionRightTurn, `signalized_junction_right_turn.py`).
pub(super) fn signalized_right_turn(
    rng: &mut ChaCha8Rng,
    arm: usize,
    seed: u64,
) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = APPROACH_LEN - rng.gen_range(95.0..105.0);
    let route = Route::follow(&map, lane, s0, &[Turn::Right], &[], ROUTE_LEN)?;
    let g = group_of(&map, lane);
    let stop = (map.lights.iter())
        .find(|l| l.lanes.contains(&lane))
        .map(|l| l.stop_center)
        .ok_or_else(|| SimError::Route(format!("no light for lane {lane}")))?;
    let stop = map.lanes[lane]
        .line
        .point_at(map.lanes[lane].line.project(stop).s);
    let mut w = ego_world(map, lane, s0);
    green_for(&mut w, lane, 20.0);
    let tr = trigger(rng, stop, 3.3..4.2, 20.0..26.0);
    w.signal_triggers.push(SignalTrigger {
        node: 0,
        group: g,
        trigger: tr,
        fired: false,
    });
    // cross traffic on the perpendicular arms, straight through
    let mut r2 = rng.clone();
    for (k, &p) in perpendicular(arm).iter().enumerate() {
        for i in 0..2 {
            let l = approach(&w.map, p, i)?;
            populate(&mut w, &mut r2, l, 40.0, APPROACH_LEN - 20.0, 40.0);
            let sp = spawner(l, (5.0, 10.0), seed, (k * 2 + i) as u64, 3.0);
            w.spawners.push(sp);
        }
    }
    let j = route.next_junction(0.0).unwrap_or((100.0, 120.0));
    let s_c = exit_walker(&mut w, rng, &route, j.1);
    Ok((w, route, (j.0 - 40.0, s_c + 10.0)))
}

/// An unprotected left turn from the inner lane on a long green (t = 0 to
/// 30 s) across oncoming flow on the opposite arm's inner lane, and one
/// oncoming car in its outer lane that goes straight without yielding,
/// timed to meet the ego; on the road it turns onto a pedestrian crosses
/// ([`exit_walker`]) (Bench2Drive's SignalizedJunctionLeftTurn,
/// `signalized_junction_left_turn.py`).
pub(super) fn signalized_left_turn(
    rng: &mut ChaCha8Rng,
    arm: usize,
    seed: u64,
) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 0)?;
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let route = Route::follow(&map, lane, s0, &[Turn::Left], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    green_for(&mut w, lane, 30.0);
    let opp = opposite(arm);
    let mut r2 = rng.clone();
    let l0 = approach(&w.map, opp, 0)?;
    populate(&mut w, &mut r2, l0, 60.0, APPROACH_LEN - 15.0, 45.0);
    let sp = spawner(l0, (6.0, 11.0), seed, 1, 2.0);
    w.spawners.push(sp);
    let l1 = approach(&w.map, opp, 1)?;
    sync_vehicle(&mut w, rng, &route, l1, 9.0, false, 15.0..22.0)?;
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    let s_c = exit_walker(&mut w, rng, &route, j.1);
    Ok((w, route, (j.0 - 40.0, s_c + 10.0)))
}

/// From the stem of the T-junction, a right or left turn into the main
/// road's traffic in both directions (from spawners sparse enough that a
/// gap opens within the 60 s timeout); one eastbound car in the outer lane
/// is timed to arrive with the ego and does not yield, and a pedestrian
/// crosses the main road after the turn ([`exit_walker`]).
pub(super) fn t_junction_merge(rng: &mut ChaCha8Rng, seed: u64) -> Result<Built, SimError> {
    let map = Map::build(Layout::Tee, &[]);
    let right = rng.gen_bool(0.5);
    // stem road 2 (south → centre)
    let lane = map
        .road_lane(2, 0, if right { 1 } else { 0 })
        .ok_or_else(|| SimError::Route("no stem lane".into()))?;
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let turn = if right { Turn::Right } else { Turn::Left };
    let route = Route::follow(&map, lane, s0, &[turn], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let mut r2 = rng.clone();
    // main road flows: eastbound on road 0 toward 0, westbound on road 1
    // toward 0; the eastbound outer lane carries the timed car instead
    for (k, (road, idx)) in [(1usize, 1usize), (0, 0), (1, 0)].into_iter().enumerate() {
        let l = w
            .map
            .road_lane(road, 0, idx)
            .ok_or_else(|| SimError::Route("no main lane".into()))?;
        let gap = if idx == 1 { 45.0 } else { 80.0 };
        populate(&mut w, &mut r2, l, 20.0, APPROACH_LEN - 10.0, gap);
        let sp = spawner(
            l,
            // sparse enough that a gap for the merge opens within
            // the scenario timeout (60 s)
            if idx == 1 { (7.0, 12.0) } else { (12.0, 20.0) },
            seed,
            k as u64,
            3.0,
        );
        w.spawners.push(sp);
    }
    let east = (w.map.road_lane(0, 0, 1)).ok_or_else(|| SimError::Route("no main lane".into()))?;
    sync_vehicle(&mut w, rng, &route, east, 9.0, false, 15.0..22.0)?;
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    let s_c = exit_walker(&mut w, rng, &route, j.1);
    Ok((w, route, (j.0 - 40.0, s_c + 10.0)))
}

/// Straight through the signalised junction on a long green (t = 0 to
/// 40 s) while a car in the outer lane of each perpendicular arm runs its
/// red light, starting when the ego's time to its conflict point falls to
/// 4–5.5 s and timed to meet it (upstream has one runner; two make the
/// blind follower's floor lower); the inner perpendicular lanes queue at
/// their red (Bench2Drive's
/// OppositeVehicleRunningRedLight, `opposite_vehicle_taking_priority.py`).
pub(super) fn opposite_vehicle_running_red_light(
    rng: &mut ChaCha8Rng,
    arm: usize,
    seed: u64,
) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let idx = rng.gen_range(0..2usize);
    let lane = approach(&map, arm, idx)?;
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    green_for(&mut w, lane, 40.0);
    let perp = perpendicular(arm);
    let mut r2 = rng.clone();
    for &p in perp.iter() {
        let l = approach(&w.map, p, 0)?;
        populate(&mut w, &mut r2, l, 60.0, APPROACH_LEN - 10.0, 30.0);
    }
    // a runner in the outer lane of each perpendicular arm (their conflict
    // points are 10.5 m apart on the ego's path)
    for &p in perp.iter() {
        let runner = approach(&w.map, p, 1)?;
        let v = rng.gen_range(9.0..11.0);
        sync_vehicle(&mut w, rng, &route, runner, v, true, 10.0..14.0)?;
    }
    // oncoming traffic straight through on green
    let opp = approach(&w.map, opposite(arm), 1)?;
    let sp = spawner(opp, (6.0, 11.0), seed, 2, 2.0);
    w.spawners.push(sp);
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    Ok((w, route, (j.0 - 40.0, j.1 + 10.0)))
}

/// On the unsignalised T junction (Town02) the ego comes from the east on
/// the main road's inner lane and turns left into the stem across the
/// eastbound lanes: an eastbound car in the inner lane goes straight
/// without yielding, timed to meet the ego; flow in the outer lane
/// (Bench2Drive's NonSignalizedJunctionLeftTurn,
/// `signalized_junction_left_turn.py`).
pub(super) fn non_signalized_left_turn(rng: &mut ChaCha8Rng, seed: u64) -> Result<Built, SimError> {
    let map = Map::build(Layout::Tee, &[]);
    let lane = (map.road_lane(1, 0, 0)).ok_or_else(|| SimError::Route("no main lane".into()))?;
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let route = Route::follow(&map, lane, s0, &[Turn::Left], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let e0 = (w.map.road_lane(0, 0, 0)).ok_or_else(|| SimError::Route("no main lane".into()))?;
    let e1 = (w.map.road_lane(0, 0, 1)).ok_or_else(|| SimError::Route("no main lane".into()))?;
    let mut r2 = rng.clone();
    populate(&mut w, &mut r2, e1, 20.0, APPROACH_LEN - 10.0, 60.0);
    w.spawners.push(spawner(e1, (9.0, 15.0), seed, 0, 3.0));
    let v = rng.gen_range(8.0..10.0);
    sync_vehicle(&mut w, rng, &route, e0, v, false, 15.0..22.0)?;
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    Ok((w, route, (j.0 - 40.0, j.1 + 10.0)))
}

/// A right (outer lane) or left (inner lane) turn at the signalised
/// junction on a long green; 8–14 m into the road it turns onto, a
/// pedestrian crosses from the right sidewalk at 1.6–2.2 m/s, starting
/// 0.4–1.2 s before it would reach the ego's corridor at its arrival (or
/// when the ego is within 8–12 m), and stands in its lane 2–4 s; cross
/// traffic queues at its red (Bench2Drive's VehicleTurningRoute /
/// VehicleTurningRoutePedestrian, `object_crash_intersection.py`; there the
/// crosser is a cyclist or a walker).
pub(super) fn vehicle_turning_route(
    rng: &mut ChaCha8Rng,
    arm: usize,
    _seed: u64,
) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let right = rng.gen_bool(0.5);
    let lane = approach(&map, arm, if right { 1 } else { 0 })?;
    let turn = if right { Turn::Right } else { Turn::Left };
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let route = Route::follow(&map, lane, s0, &[turn], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    green_for(&mut w, lane, 40.0);
    let (_, j1) = route
        .next_junction(0.0)
        .ok_or_else(|| SimError::Route("the turn has no junction".into()))?;
    let s_c = exit_walker(&mut w, rng, &route, j1);
    // cross traffic queued at its red on the perpendicular arms
    let mut r2 = rng.clone();
    for &p in perpendicular(arm).iter() {
        for i in 0..2 {
            let l = approach(&w.map, p, i)?;
            populate(&mut w, &mut r2, l, 60.0, APPROACH_LEN - 10.0, 35.0);
        }
    }
    Ok((w, route, (j1 - 50.0, s_c + 10.0)))
}
