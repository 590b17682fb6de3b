//! Types about traffic in the ego's lane: stop-and-go lane following, a
//! braking platoon (HardBreakRoute), a highway cut-in and a parked car
//! pulling out (ParkingCutIn).

use super::{Built, ROUTE_LEN, approach, ego_world, leaving, populate, trigger};
use crate::SimError;
use crate::agents::Behavior;
use crate::map::{Layout, Map};
use crate::route::Route;
use crate::world::World;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A platoon of `n` cars on `lane`, the last (nearest the ego) at `s_last`,
/// 16–22 m apart, desired speed `v0`; all of them stop at `decel` when the
/// ego comes within `within` m of the last one, hold `hold` s, and drive on.
#[allow(clippy::too_many_arguments)]
fn platoon(
    w: &mut World,
    rng: &mut ChaCha8Rng,
    lane: usize,
    s_last: f64,
    n: usize,
    v0: f64,
    within: f64,
    hold: f64,
) {
    let mut s = s_last;
    let mut ids = vec![];
    for _ in 0..n {
        ids.push(w.add_vehicle(lane, s, v0, v0, vec![]));
        s += rng.gen_range(16.0..22.0);
    }
    let watch = w.vehicles[ids[0]].id;
    let decel = rng.gen_range(5.5..7.0);
    for vi in ids {
        w.vehicles[vi].behavior = Behavior::HardBrake {
            watch,
            within,
            decel,
            hold,
        };
    }
}

/// Lane following in stop-and-go traffic: the ego on a random approach lane
/// behind 2–3 slower cars (22–35 m ahead, 5.5–7 m/s) that stop for 2–4 s
/// when the ego closes to 20–26 m of the nearest one; the other approach
/// lane and both leaving lanes filled with traffic.
pub(super) fn lane_following(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let idx = rng.gen_range(0..2usize);
    let lane = approach(&map, arm, idx)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let lead = s0 + rng.gen_range(22.0..35.0);
    let v0 = rng.gen_range(5.5..7.0);
    let within = rng.gen_range(20.0..26.0);
    let hold = rng.gen_range(2.0..4.0);
    let n = rng.gen_range(2..4usize);
    platoon(&mut w, rng, lane, lead, n, v0, within, hold);
    let other = approach(&w.map, arm, 1 - idx)?;
    let mut r2 = rng.clone();
    populate(
        &mut w,
        &mut r2,
        other,
        s0 + 15.0,
        super::APPROACH_LEN - 30.0,
        35.0,
    );
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        let ll = w.map.lanes[ol].line.length();
        populate(&mut w, &mut r2, ol, 0.0, ll - 40.0, 45.0);
    }
    Ok((w, route, (0.0, ROUTE_LEN)))
}

/// A faster vehicle in the inner lane beside the ego cuts into the ego's
/// lane once 8–12 m ahead, over 2–3 s, then slows to 4–5.5 m/s, joining
/// slow traffic (a car at 3.5–4.5 m/s 35–45 m ahead of the ego's start)
/// (Bench2Drive's HighwayCutIn, `highway_cut_in.py`).
pub(super) fn highway_cut_in(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let l0 = approach(&w.map, arm, 0)?;
    let vi = w.add_vehicle(
        l0,
        s0 + rng.gen_range(-5.0..5.0),
        6.0,
        rng.gen_range(10.0..11.5),
        vec![],
    );
    w.vehicles[vi].behavior = Behavior::CutIn {
        target_lane: lane,
        gap: rng.gen_range(8.0..12.0),
        duration: rng.gen_range(2.0..3.0),
        after_v0: rng.gen_range(4.0..5.5),
    };
    // slow traffic ahead in the ego's lane, which the cut-in joins
    let slow = rng.gen_range(3.5..4.5);
    w.add_vehicle(lane, s0 + rng.gen_range(35.0..45.0), slow, slow, vec![]);
    let mut r2 = rng.clone();
    let ol = leaving(&w.map, arm, 1)?;
    populate(&mut w, &mut r2, ol, 0.0, 150.0, 45.0);
    Ok((w, route, (0.0, 110.0)))
}

/// A platoon of 2–3 cars ahead (the last 20–30 m ahead) brakes hard
/// (5.5–7 m/s²) to a stop when the ego comes within 20–26 m of its last
/// car, waits 6–10 s and drives on (Bench2Drive's HardBreakRoute,
/// `hard_break.py`: `StopFrontVehicles`, `Idle(10)`, `StartFrontVehicles`).
pub(super) fn hard_brake(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let idx = rng.gen_range(0..2usize);
    let lane = approach(&map, arm, idx)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let n = rng.gen_range(2..4usize);
    let lead = s0 + rng.gen_range(20.0..30.0);
    let within = rng.gen_range(20.0..26.0);
    let hold = rng.gen_range(6.0..10.0);
    platoon(&mut w, rng, lane, lead, n, 7.0, within, hold);
    let mut r2 = rng.clone();
    let ol = leaving(&w.map, arm, 0)?;
    populate(&mut w, &mut r2, ol, 0.0, 150.0, 45.0);
    Ok((w, route, (0.0, 130.0)))
}

/// The ego in the inner lane passes 5–6 cars parked in the outer lane
/// (0.6 m toward the kerb), 60–80 m ahead; the second and one of the
/// fourth to sixth pull out into the ego's lane over 2–3 s when the ego's
/// time to reach them falls to 3–4 s (or it is within 12–16 m),
/// accelerating to 6–8 m/s (Bench2Drive's ParkingCutIn,
/// `parking_cut_in.py`, has one).
pub(super) fn parking_cut_in(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 0)?;
    let outer = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let line = map.lanes[outer].line.clone();
    let mut w = ego_world(map, lane, s0);
    let s_cut = s0 + rng.gen_range(60.0..80.0);
    let n = rng.gen_range(5..7usize);
    let k_cut = 1;
    let k_cut2 = rng.gen_range(3..n);
    let mut s = s_cut - k_cut as f64 * 6.5;
    for k in 0..n {
        if k == k_cut || k == k_cut2 {
            let vi = w.add_vehicle(outer, s, 0.0, rng.gen_range(6.0..8.0), vec![]);
            w.vehicles[vi].offset = 0.6;
            let p = w.map.lanes[lane].line.point_at(s);
            let tr = trigger(rng, p, 3.0..4.0, 12.0..16.0);
            w.vehicles[vi].behavior = Behavior::PullOut {
                target_lane: lane,
                trigger: tr,
                duration: rng.gen_range(2.0..3.0),
            };
        } else {
            let h = line.heading_at(s);
            let p = line.point_at(s) + h.right() * 0.6;
            w.add_parked(p, h.yaw() + rng.gen_range(-0.03..0.03));
        }
        s += rng.gen_range(6.3..7.0);
    }
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok((w, route, (s_cut - s0 - 45.0, s_cut - s0 + 15.0)))
}
