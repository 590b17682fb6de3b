//! The scenario types, modelled on Bench2Drive's (lane following in
//! traffic, a signalised turn meeting a red light, an unprotected left turn
//! against oncoming flow, a pedestrian crossing, a parked obstacle needing
//! a lane change, a cut-in, a hard-braking leader, a T-junction merge, a
//! work zone of cones closing the lane), each instanced from a seed, and the
//! default route set (5 routes per type).

use crate::SimError;
use crate::agents::{Behavior, Spawner, WalkerStart};
use crate::geom::V2;
use crate::map::{JUNCTION_HALF, Layout, Map, ROAD_HALF, SIDEWALK, Turn};
use crate::route::{LaneChange, Route};
use crate::world::{SignalTiming, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A scenario type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ScenarioKind {
    /// Lane following behind and beside traffic, oncoming flow.
    LaneFollowing,
    /// Right turn at a signalised junction whose light turns red on arrival.
    SignalizedJunctionRightTurn,
    /// Unprotected (permissive green) left turn across oncoming flow.
    SignalizedJunctionLeftTurn,
    /// Pedestrians crossing ahead (at a crosswalk, or not).
    PedestrianCrossing,
    /// A parked vehicle blocks the lane: change lane left around it.
    ParkedObstacle,
    /// A faster vehicle cuts in from the left lane and slows down.
    HighwayCutIn,
    /// The leader brakes hard to a stop.
    HardBreakRoute,
    /// Turn from the stem of a T junction into main-road traffic.
    TJunctionMerge,
    /// A work zone of cones and a warning sign closes the lane (Bench2Drive's
    /// ConstructionObstacle): change lane left around it.
    ConstructionObstacle,
}

impl ScenarioKind {
    /// All types, in route-set order.
    pub const ALL: [ScenarioKind; 9] = [
        ScenarioKind::LaneFollowing,
        ScenarioKind::SignalizedJunctionRightTurn,
        ScenarioKind::SignalizedJunctionLeftTurn,
        ScenarioKind::PedestrianCrossing,
        ScenarioKind::ParkedObstacle,
        ScenarioKind::HighwayCutIn,
        ScenarioKind::HardBreakRoute,
        ScenarioKind::TJunctionMerge,
        ScenarioKind::ConstructionObstacle,
    ];
    /// The name used in clip folders and reports (no underscores).
    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::LaneFollowing => "LaneFollowing",
            ScenarioKind::SignalizedJunctionRightTurn => "SignalizedJunctionRightTurn",
            ScenarioKind::SignalizedJunctionLeftTurn => "SignalizedJunctionLeftTurn",
            ScenarioKind::PedestrianCrossing => "PedestrianCrossing",
            ScenarioKind::ParkedObstacle => "ParkedObstacle",
            ScenarioKind::HighwayCutIn => "HighwayCutIn",
            ScenarioKind::HardBreakRoute => "HardBreakRoute",
            ScenarioKind::TJunctionMerge => "TJunctionMerge",
            ScenarioKind::ConstructionObstacle => "ConstructionObstacle",
        }
    }
    /// Parses a name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|k| k.name() == s)
    }
}

/// A ready-to-run scenario instance.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Type.
    pub kind: ScenarioKind,
    /// Instance seed.
    pub seed: u64,
    /// Town name (map layout).
    pub town: &'static str,
    /// Weather id (annotation only: the renderer has one look).
    pub weather: u32,
    /// The initial world.
    pub world: World,
    /// The route.
    pub route: Route,
    /// Arc-length span of the route where the scenario happens.
    pub zone: (f64, f64),
}

/// Nominal route length, metres.
pub const ROUTE_LEN: f64 = 150.0;

fn rng_for(kind: ScenarioKind, seed: u64) -> ChaCha8Rng {
    let k = ScenarioKind::ALL
        .iter()
        .position(|&x| x == kind)
        .unwrap_or(0) as u64;
    ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(k * 7919 + 1))
}

/// Approach lane on arm road `r` of the cross toward the centre node 0.
fn approach(map: &Map, r: usize, index: usize) -> Result<usize, SimError> {
    map.road_lane(r, 0, index)
        .ok_or_else(|| SimError::Route(format!("no lane {index} on road {r}")))
}

/// The lane leaving the centre on road `r`.
fn leaving(map: &Map, r: usize, index: usize) -> Result<usize, SimError> {
    let road = &map.roads[r];
    let far = if road.a == 0 { road.b } else { road.a };
    map.road_lane(r, far, index)
        .ok_or_else(|| SimError::Route(format!("no lane {index} on road {r}")))
}

/// The opposite arm of a cross arm (W0↔E1, N2↔S3).
fn opposite(r: usize) -> usize {
    [1, 0, 3, 2][r]
}

fn group_of(map: &Map, lane: usize) -> u8 {
    map.lights
        .iter()
        .find(|l| l.lanes.contains(&lane))
        .map_or(0, |l| l.group)
}

/// Offset so that `group` turns yellow at time `t_y`.
fn offset_for_yellow(tm: &SignalTiming, group: u8, t_y: f64) -> f64 {
    let half = tm.green + tm.yellow + tm.all_red;
    (tm.green + group as f64 * half - t_y).rem_euclid(2.0 * half)
}

fn ego_world(map: Map, lane: usize, s: f64) -> World {
    let line = &map.lanes[lane].line;
    let (p, yaw) = (line.point_at(s), line.heading_at(s).yaw());
    World::new(map, p, yaw)
}

fn spawner(lane: usize, headway: (f64, f64), seed: u64, k: u64, start: f64) -> Spawner {
    Spawner {
        lane,
        headway,
        speed: (7.0, 9.0),
        turns: vec![],
        next: start,
        rng: World::spawner_rng(seed, k),
    }
}

/// Fills lane `lane` from `s0` to `s1` with vehicles `gap` ± 30 % apart.
fn populate(world: &mut World, rng: &mut ChaCha8Rng, lane: usize, s0: f64, s1: f64, gap: f64) {
    let mut s = s0 + rng.gen_range(0.0..gap * 0.5);
    while s < s1 {
        let v0 = rng.gen_range(7.0..9.0);
        world.add_vehicle(lane, s, v0 * 0.8, v0, vec![]);
        s += gap * rng.gen_range(0.7..1.3);
    }
}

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
fn add_work_zone(w: &mut World, line: &crate::geom::Polyline, s_sign: f64, s_zone: f64, len: f64) {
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

/// Length of a cross arm's approach lane (the 200 m arm less the junction),
/// metres.
const APPROACH_LEN: f64 = 200.0 - JUNCTION_HALF;

/// What a scenario type's step builds: the initial world, the ego's route
/// and the arc-length span of the route where the scenario happens.
type Built = (World, Route, (f64, f64));

/// Lane following: the ego on a random approach lane of a random arm behind
/// a slower leader 22–35 m ahead; the other approach lane and both leaving
/// lanes filled with traffic.
fn lane_following(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let idx = rng.gen_range(0..2usize);
    let lane = approach(&map, arm, idx)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let lead = s0 + rng.gen_range(22.0..35.0);
    let v0 = rng.gen_range(6.0..8.0);
    w.add_vehicle(lane, lead, v0, v0, vec![]);
    let other = approach(&w.map, arm, 1 - idx)?;
    let mut r2 = rng.clone();
    populate(&mut w, &mut r2, other, s0 + 15.0, APPROACH_LEN - 30.0, 35.0);
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        let ll = w.map.lanes[ol].line.length();
        populate(&mut w, &mut r2, ol, 0.0, ll - 40.0, 45.0);
    }
    Ok((w, route, (0.0, ROUTE_LEN)))
}

/// A right turn from the outer lane at the signalised junction, whose light
/// turns yellow 5–8 s in (red on arrival); cross traffic straight through on
/// the perpendicular arms, from spawners.
fn signalized_right_turn(rng: &mut ChaCha8Rng, arm: usize, seed: u64) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = APPROACH_LEN - rng.gen_range(95.0..105.0);
    let route = Route::follow(&map, lane, s0, &[Turn::Right], &[], ROUTE_LEN)?;
    let g = group_of(&map, lane);
    let mut w = ego_world(map, lane, s0);
    let tm = SignalTiming {
        offset: 0.0,
        green: 12.0,
        yellow: 3.0,
        all_red: 2.0,
    };
    let t_y = rng.gen_range(5.0..8.0);
    w.timing[0] = Some(SignalTiming {
        offset: offset_for_yellow(&tm, g, t_y),
        ..tm
    });
    // cross traffic on the perpendicular arms, straight through
    let perp = if arm < 2 { [2usize, 3] } else { [0, 1] };
    let mut r2 = rng.clone();
    for (k, &p) in perp.iter().enumerate() {
        for i in 0..2 {
            let l = approach(&w.map, p, i)?;
            populate(&mut w, &mut r2, l, 40.0, APPROACH_LEN - 20.0, 40.0);
            let sp = spawner(l, (5.0, 10.0), seed, (k * 2 + i) as u64, 3.0);
            w.spawners.push(sp);
        }
    }
    let j = route.next_junction(0.0).unwrap_or((100.0, 120.0));
    Ok((w, route, (j.0 - 40.0, j.1 + 10.0)))
}

/// An unprotected left turn from the inner lane on a long green (about
/// t = 2–32 s) across oncoming flow on the opposite arm.
fn signalized_left_turn(rng: &mut ChaCha8Rng, arm: usize, seed: u64) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 0)?;
    let s0 = APPROACH_LEN - rng.gen_range(85.0..95.0);
    let route = Route::follow(&map, lane, s0, &[Turn::Left], &[], ROUTE_LEN)?;
    let g = group_of(&map, lane);
    let mut w = ego_world(map, lane, s0);
    let tm = SignalTiming {
        offset: 0.0,
        green: 30.0,
        yellow: 3.0,
        all_red: 2.0,
    };
    // green from about t = 2 s to 32 s for the ego's approach
    w.timing[0] = Some(SignalTiming {
        offset: offset_for_yellow(&tm, g, 32.0),
        ..tm
    });
    let opp = opposite(arm);
    let mut r2 = rng.clone();
    let l0 = approach(&w.map, opp, 0)?;
    populate(&mut w, &mut r2, l0, 60.0, APPROACH_LEN - 15.0, 45.0);
    let sp = spawner(l0, (6.0, 11.0), seed, 1, 2.0);
    w.spawners.push(sp);
    let l1 = approach(&w.map, opp, 1)?;
    populate(&mut w, &mut r2, l1, 90.0, APPROACH_LEN - 15.0, 70.0);
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    Ok((w, route, (j.0 - 40.0, j.1 + 10.0)))
}

/// Pedestrians crossing 65–90 m ahead: 1–3 at a mid-block crosswalk, or
/// (30 %) one jaywalker with no crosswalk; each starts when the ego comes
/// within 26–34 m; background walkers on the sidewalk.
fn pedestrian_crossing(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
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
    let center = line.point_at(s_cw) - rn * ((idx as f64 + 0.5) * crate::map::LANE_WIDTH);
    let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    let walk = ROAD_HALF + SIDEWALK / 2.0;
    for i in 0..n {
        let c = center + h * (i as f64 * 1.0 - 1.0);
        let from = c + rn * (side * walk);
        let to = c - rn * (side * walk);
        let r = rng.gen_range(26.0..34.0);
        w.add_walker(
            vec![from, to],
            rng.gen_range(1.2..1.6),
            WalkerStart::EgoWithin(r),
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

/// One or two parked vehicles block the outer lane 65–85 m ahead; the route
/// changes lane left 32 m before them, past a vehicle in that lane.
fn parked_obstacle(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let s_park = s0 + rng.gen_range(65.0..85.0);
    let ch = LaneChange {
        lane,
        s: s_park - 32.0,
        left: true,
    };
    let route = Route::follow(&map, lane, s0, &[], &[ch], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    let p = line.point_at(s_park) + line.heading_at(s_park).right() * 0.3;
    w.add_parked(p, line.heading_at(s_park).yaw());
    if rng.gen_bool(0.5) {
        let p2 = line.point_at(s_park - 8.0) + line.heading_at(s_park).right() * 0.4;
        w.add_parked(p2, line.heading_at(s_park).yaw() + 0.05);
    }
    let l0 = approach(&w.map, arm, 0)?;
    w.add_vehicle(l0, s0 + rng.gen_range(45.0..60.0), 8.0, 8.5, vec![]);
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok((w, route, (s_park - s0 - 50.0, s_park - s0 + 10.0)))
}

/// A work zone (a warning sign, a cone taper, 15–25 m of cones) closes the
/// outer lane 70–90 m ahead; the route changes lane left 30 m before the
/// sign.
fn construction_obstacle(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let lane = approach(&map, arm, 1)?;
    let s0 = 15.0;
    let s_zone = s0 + rng.gen_range(70.0..90.0);
    let zone_len = rng.gen_range(15.0..25.0);
    let s_sign = s_zone - 12.0;
    let ch = LaneChange {
        lane,
        s: s_sign - 30.0,
        left: true,
    };
    let route = Route::follow(&map, lane, s0, &[], &[ch], ROUTE_LEN)?;
    let line = map.lanes[lane].line.clone();
    let mut w = ego_world(map, lane, s0);
    add_work_zone(&mut w, &line, s_sign, s_zone, zone_len);
    let l0 = approach(&w.map, arm, 0)?;
    w.add_vehicle(l0, s0 + rng.gen_range(45.0..60.0), 8.0, 8.5, vec![]);
    let mut r2 = rng.clone();
    for i in 0..2 {
        let ol = leaving(&w.map, arm, i)?;
        populate(&mut w, &mut r2, ol, 0.0, 150.0, 50.0);
    }
    Ok((
        w,
        route,
        (s_sign - s0 - 50.0, s_zone + zone_len - s0 + 10.0),
    ))
}

/// A faster vehicle in the inner lane beside the ego cuts into the ego's
/// lane once 11–15 m ahead, over 2–3 s.
fn highway_cut_in(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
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
        gap: rng.gen_range(11.0..15.0),
        duration: rng.gen_range(2.0..3.0),
    };
    let mut r2 = rng.clone();
    let ol = leaving(&w.map, arm, 1)?;
    populate(&mut w, &mut r2, ol, 0.0, 150.0, 45.0);
    Ok((w, route, (0.0, 100.0)))
}

/// A leader 20–30 m ahead brakes hard (5.5–7 m/s²) to a stop at
/// t = 7–10 s and waits 3 s.
fn hard_brake(rng: &mut ChaCha8Rng, arm: usize) -> Result<Built, SimError> {
    let map = Map::build(Layout::Cross, &[]);
    let idx = rng.gen_range(0..2usize);
    let lane = approach(&map, arm, idx)?;
    let s0 = 15.0;
    let route = Route::follow(&map, lane, s0, &[], &[], ROUTE_LEN)?;
    let mut w = ego_world(map, lane, s0);
    let vi = w.add_vehicle(lane, s0 + rng.gen_range(20.0..30.0), 5.0, 8.0, vec![]);
    w.vehicles[vi].behavior = Behavior::HardBrake {
        at: rng.gen_range(7.0..10.0),
        decel: rng.gen_range(5.5..7.0),
        hold: 3.0,
    };
    let mut r2 = rng.clone();
    let ol = leaving(&w.map, arm, 0)?;
    populate(&mut w, &mut r2, ol, 0.0, 150.0, 45.0);
    Ok((w, route, (0.0, 120.0)))
}

/// From the stem of the T-junction, a right or left turn into the main
/// road's traffic in both directions (from spawners sparse enough that a
/// gap opens within the 60 s timeout).
fn t_junction_merge(rng: &mut ChaCha8Rng, seed: u64) -> Result<Built, SimError> {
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
    // main road flows: eastbound on road 0 toward 0, westbound on road 1 toward 0
    for (k, (road, idx)) in [(0usize, 1usize), (1, 1), (0, 0), (1, 0)]
        .into_iter()
        .enumerate()
    {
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
    let j = route.next_junction(0.0).unwrap_or((90.0, 120.0));
    Ok((w, route, (j.0 - 40.0, j.1 + 10.0)))
}

impl Scenario {
    /// Instances a scenario type from a seed: the scenario's random stream
    /// draws the weather and the arm the ego starts on, then the type's own
    /// step (one function per type) builds the map, the ego's route, the
    /// other actors and the scenario zone.
    pub fn build(kind: ScenarioKind, seed: u64) -> Result<Scenario, SimError> {
        let mut rng = rng_for(kind, seed);
        let weather = rng.gen_range(0..14u32);
        let arm = rng.gen_range(0..4usize);
        let (world, route, zone) = match kind {
            ScenarioKind::LaneFollowing => lane_following(&mut rng, arm)?,
            ScenarioKind::SignalizedJunctionRightTurn => {
                signalized_right_turn(&mut rng, arm, seed)?
            }
            ScenarioKind::SignalizedJunctionLeftTurn => signalized_left_turn(&mut rng, arm, seed)?,
            ScenarioKind::PedestrianCrossing => pedestrian_crossing(&mut rng, arm)?,
            ScenarioKind::ParkedObstacle => parked_obstacle(&mut rng, arm)?,
            ScenarioKind::ConstructionObstacle => construction_obstacle(&mut rng, arm)?,
            ScenarioKind::HighwayCutIn => highway_cut_in(&mut rng, arm)?,
            ScenarioKind::HardBreakRoute => hard_brake(&mut rng, arm)?,
            ScenarioKind::TJunctionMerge => t_junction_merge(&mut rng, seed)?,
        };
        let town = world.map.layout.town();
        Ok(Scenario {
            kind,
            seed,
            town,
            weather,
            world,
            route,
            zone,
        })
    }

    /// A clip-style name: `{Scenario}_{TownXX}_Route{N}_Weather{M}`.
    pub fn folder_name(&self, route_no: usize) -> String {
        format!(
            "{}_{}_Route{}_Weather{}",
            self.kind.name(),
            self.town,
            route_no,
            self.weather
        )
    }
}

/// One entry of a route set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct RouteSpec {
    /// Route number (position in the set).
    pub id: usize,
    /// Scenario type.
    #[serde(serialize_with = "ser_kind")]
    pub kind: ScenarioKind,
    /// Instance seed.
    pub seed: u64,
}

fn ser_kind<S: serde::Serializer>(k: &ScenarioKind, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(k.name())
}

/// The default route set: `per_type` instances of every type, interleaved
/// (route `i` has type `i mod 9`, instance `i / 9`), seeded from `seed`.
pub fn route_set(per_type: usize, seed: u64) -> Vec<RouteSpec> {
    let n = ScenarioKind::ALL.len();
    let mut out = vec![];
    for inst in 0..per_type {
        for (k, &kind) in ScenarioKind::ALL.iter().enumerate() {
            out.push(RouteSpec {
                id: out.len(),
                kind,
                seed: seed
                    .wrapping_mul(7_654_321)
                    .wrapping_add((inst * n + k) as u64 + 1000),
            });
        }
    }
    out
}

/// The walkers' crossing point helper for tests: where the route meets `p`.
pub fn along_route(route: &Route, p: V2) -> f64 {
    route.path.project(p).s
}
