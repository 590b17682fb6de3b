//! The scenario types, modelled on Bench2Drive's and named as it names
//! them, each instanced from a seed, and the default route set (5 routes
//! per type). Hazards start when the ego sets off a [`Trigger`] (distance
//! or time to arrival at the conflict point, drawn per instance, as
//! scenario_runner's trigger conditions), and the route runs through
//! blocked lanes without a lane-change command, as Bench2Drive's does
//! (`docs/sim.md`, "Scenarios and routes"). The types are built in one
//! file per group: `lanes` (traffic in the ego's lane), `obstacles`
//! (blocked lanes), `walkers` (pedestrians) and `junctions`.

use crate::SimError;
use crate::agents::{Behavior, Spawner, Trigger};
use crate::geom::{Polyline, V2};
use crate::map::{JUNCTION_HALF, Map};
use crate::route::Route;
use crate::visuals::{Visuals, VisualsMode};
use crate::world::{SignalTiming, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod junctions;
mod lanes;
mod obstacles;
mod walkers;

pub use obstacles::{CONE_HALF, WARNING_HALF};

/// A scenario type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ScenarioKind {
    /// Lane following in stop-and-go traffic: the cars ahead stop when the
    /// ego closes in.
    LaneFollowing,
    /// Right turn at a signalised junction whose light turns yellow as the
    /// ego arrives, with cross traffic.
    SignalizedJunctionRightTurn,
    /// Unprotected (permissive green) left turn across oncoming flow and an
    /// oncoming car that does not yield.
    SignalizedJunctionLeftTurn,
    /// Pedestrians crossing ahead (at a crosswalk, or not), started by the
    /// ego's approach; they stop in its lane for a while.
    PedestrianCrossing,
    /// Parked vehicles block the ego's lane: pass them in the lane to the
    /// left (no lane-change command).
    ParkedObstacle,
    /// A faster vehicle cuts in from the left lane and slows down.
    HighwayCutIn,
    /// The cars ahead brake hard to a stop as the ego closes in.
    HardBreakRoute,
    /// Turn from the stem of a T junction into main-road traffic, one car
    /// of which arrives with the ego.
    TJunctionMerge,
    /// A work zone of cones and a warning sign closes the lane: pass it in
    /// the lane to the left (no lane-change command).
    ConstructionObstacle,
    /// An accident (a police car and two crashed vehicles behind a warning
    /// sign) blocks the lane: pass it on the left.
    Accident,
    /// A pedestrian steps out from behind a vending machine on the
    /// sidewalk as the ego arrives (occluded until then).
    DynamicObjectCrossing,
    /// A pedestrian steps out from between cars parked in the lane to the
    /// ego's right as it arrives (occluded until then).
    ParkingCrossingPedestrian,
    /// A car parked in the lane to the right pulls out in front of the ego.
    ParkingCutIn,
    /// Straight through a signalised junction on green while a crossing car
    /// runs its red light, timed to meet the ego.
    OppositeVehicleRunningRedLight,
    /// Left turn at the unsignalised T junction across an oncoming car that
    /// does not yield.
    NonSignalizedJunctionLeftTurn,
    /// A turn at the junction on green, then a pedestrian crossing the road
    /// the ego turns into.
    VehicleTurningRoute,
}

impl ScenarioKind {
    /// All types, in route-set order.
    pub const ALL: [ScenarioKind; 16] = [
        ScenarioKind::LaneFollowing,
        ScenarioKind::SignalizedJunctionRightTurn,
        ScenarioKind::SignalizedJunctionLeftTurn,
        ScenarioKind::PedestrianCrossing,
        ScenarioKind::ParkedObstacle,
        ScenarioKind::HighwayCutIn,
        ScenarioKind::HardBreakRoute,
        ScenarioKind::TJunctionMerge,
        ScenarioKind::ConstructionObstacle,
        ScenarioKind::Accident,
        ScenarioKind::DynamicObjectCrossing,
        ScenarioKind::ParkingCrossingPedestrian,
        ScenarioKind::ParkingCutIn,
        ScenarioKind::OppositeVehicleRunningRedLight,
        ScenarioKind::NonSignalizedJunctionLeftTurn,
        ScenarioKind::VehicleTurningRoute,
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
            ScenarioKind::Accident => "Accident",
            ScenarioKind::DynamicObjectCrossing => "DynamicObjectCrossing",
            ScenarioKind::ParkingCrossingPedestrian => "ParkingCrossingPedestrian",
            ScenarioKind::ParkingCutIn => "ParkingCutIn",
            ScenarioKind::OppositeVehicleRunningRedLight => "OppositeVehicleRunningRedLight",
            ScenarioKind::NonSignalizedJunctionLeftTurn => "NonSignalizedJunctionLeftTurn",
            ScenarioKind::VehicleTurningRoute => "VehicleTurningRoute",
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
    /// Weather id, CARLA's preset order
    /// ([`crate::visuals::WEATHER_PRESETS`]): what the cameras show in the
    /// varied look, annotation only in the plain one.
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

/// Length of a cross arm's approach lane (the 200 m arm less the junction),
/// metres.
const APPROACH_LEN: f64 = 200.0 - JUNCTION_HALF;

/// What a scenario type's step builds: the initial world, the ego's route
/// and the arc-length span of the route where the scenario happens.
type Built = (World, Route, (f64, f64));

/// A trigger at `point` with a time to arrival drawn from `time` and a
/// distance drawn from `dist`.
fn trigger(
    rng: &mut ChaCha8Rng,
    point: V2,
    time: std::ops::Range<f64>,
    dist: std::ops::Range<f64>,
) -> Trigger {
    Trigger {
        point,
        time: rng.gen_range(time),
        dist: rng.gen_range(dist),
    }
}

/// The first point of `other` (sampled every 0.5 m) within `tol` m of the
/// route's path: `(arc length on other, point on the route)`.
fn first_conflict(route: &Route, other: &Polyline, tol: f64) -> Option<(f64, V2)> {
    let mut s = 0.0;
    while s <= other.length() {
        let p = other.point_at(s);
        let pr = route.path.project(p);
        if pr.dist < tol {
            return Some((s, route.path.point_at(pr.s)));
        }
        s += 0.5;
    }
    None
}

/// Adds a car on `lane` that waits at rest until the ego's time to the
/// conflict point (where the car's path first meets the route) falls to
/// 4–5.5 s (or it is within a distance drawn from `dist`), then drives at the speed that brings
/// it there with the ego (scenario_runner's `SyncArrival`); it stands
/// `v_nom` × that time before the conflict point. Returns its index.
fn sync_vehicle(
    w: &mut World,
    rng: &mut ChaCha8Rng,
    route: &Route,
    lane: usize,
    v_nom: f64,
    run_red: bool,
    dist: std::ops::Range<f64>,
) -> Result<usize, SimError> {
    let vi = w.add_vehicle(lane, 0.0, 0.0, v_nom, vec![]);
    let path = w.vehicle_path(&w.vehicles[vi], 250.0);
    let (s_c, point) = first_conflict(route, &path, 1.2)
        .ok_or_else(|| SimError::Route(format!("lane {lane} does not meet the route")))?;
    let tr = trigger(rng, point, 4.0..5.5, dist);
    let d = (v_nom * tr.time).min(s_c);
    let v = &mut w.vehicles[vi];
    v.s = s_c - d;
    v.behavior = Behavior::SyncArrival {
        trigger: tr,
        to_conflict: d,
        v_max: 14.0,
        run_red,
    };
    Ok(vi)
}

impl Scenario {
    /// Instances a scenario type from a seed: the scenario's random stream
    /// draws the weather and the arm the ego starts on, then the type's own
    /// step (one function per type) builds the map, the ego's route, the
    /// other actors and the scenario zone.
    ///
    /// The plain look ([`VisualsMode::Plain`]); [`Scenario::build_with`]
    /// draws the varied one, [`Scenario::for_route`] the route's.
    pub fn build(kind: ScenarioKind, seed: u64) -> Result<Scenario, SimError> {
        Self::build_with(kind, seed, VisualsMode::Plain)
    }

    /// The instance of `route` (its type, seed and look).
    pub fn for_route(route: &RouteSpec) -> Result<Scenario, SimError> {
        Self::build_with(route.kind, route.seed, route.visuals)
    }

    /// [`Scenario::build`] in the look `visuals`: the same scenario (the
    /// look has a random stream of its own, so every draw of the scenario's
    /// stays), then, when varied, [`World::apply_visuals`] with the look
    /// drawn from the type, the seed and the weather id.
    pub fn build_with(
        kind: ScenarioKind,
        seed: u64,
        visuals: VisualsMode,
    ) -> Result<Scenario, SimError> {
        let mut rng = rng_for(kind, seed);
        let weather = rng.gen_range(0..14u32);
        let arm = rng.gen_range(0..4usize);
        let r = &mut rng;
        let (world, route, zone) = match kind {
            ScenarioKind::LaneFollowing => lanes::lane_following(r, arm)?,
            ScenarioKind::SignalizedJunctionRightTurn => {
                junctions::signalized_right_turn(r, arm, seed)?
            }
            ScenarioKind::SignalizedJunctionLeftTurn => {
                junctions::signalized_left_turn(r, arm, seed)?
            }
            ScenarioKind::PedestrianCrossing => walkers::pedestrian_crossing(r, arm)?,
            ScenarioKind::ParkedObstacle => obstacles::parked_obstacle(r, arm)?,
            ScenarioKind::ConstructionObstacle => obstacles::construction_obstacle(r, arm)?,
            ScenarioKind::HighwayCutIn => lanes::highway_cut_in(r, arm)?,
            ScenarioKind::HardBreakRoute => lanes::hard_brake(r, arm)?,
            ScenarioKind::TJunctionMerge => junctions::t_junction_merge(r, seed)?,
            ScenarioKind::Accident => obstacles::accident(r, arm)?,
            ScenarioKind::DynamicObjectCrossing => walkers::dynamic_object_crossing(r, arm)?,
            ScenarioKind::ParkingCrossingPedestrian => {
                walkers::parking_crossing_pedestrian(r, arm)?
            }
            ScenarioKind::ParkingCutIn => lanes::parking_cut_in(r, arm)?,
            ScenarioKind::OppositeVehicleRunningRedLight => {
                junctions::opposite_vehicle_running_red_light(r, arm, seed)?
            }
            ScenarioKind::NonSignalizedJunctionLeftTurn => {
                junctions::non_signalized_left_turn(r, seed)?
            }
            ScenarioKind::VehicleTurningRoute => junctions::vehicle_turning_route(r, arm, seed)?,
        };
        let mut world = world;
        world.ego_route = Some(route.path.clone());
        let k = ScenarioKind::ALL
            .iter()
            .position(|&x| x == kind)
            .unwrap_or(0);
        world.apply_visuals(Visuals::draw(visuals, k as u64, seed, weather));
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
    /// The look it is drawn in (not written when plain).
    #[serde(skip_serializing_if = "VisualsMode::is_plain")]
    pub visuals: VisualsMode,
}

impl RouteSpec {
    /// The same route in the look `visuals`.
    pub fn with_visuals(self, visuals: VisualsMode) -> Self {
        RouteSpec { visuals, ..self }
    }
}

fn ser_kind<S: serde::Serializer>(k: &ScenarioKind, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(k.name())
}

/// The default route set: `per_type` instances of every type, interleaved
/// (route `i` has type `i mod 16`, instance `i / 16`), seeded from `seed`,
/// in the plain look ([`RouteSpec::with_visuals`] for another).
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
                visuals: VisualsMode::Plain,
            });
        }
    }
    out
}

/// The walkers' crossing point helper for tests: where the route meets `p`.
pub fn along_route(route: &Route, p: V2) -> f64 {
    route.path.project(p).s
}

#[cfg(test)]
mod tests;
