//! The simulated world at 10 Hz: traffic-light cycles, the ego as a
//! kinematic bicycle, lane-following vehicles with an IDM longitudinal
//! model (they keep distance, obey lights and turn at junctions), walkers
//! on sidewalks and crosswalks, parked vehicles, and contact detection.
//! A stand-in for CARLA's physics and traffic manager, not a replacement.
//! The actors' types (and the ego's bicycle step) are [`crate::agents`]'s;
//! what the cameras see of the world is `render/world_scene.rs`
//! ([`World::render_scene`]).
//!
//! IDM: `a = a_max·(1 − (v/v0)^4 − (s*/s)^2)`, `s* = s0 + v·T + v·Δv/(2√(a_max·b))`
//! (Treiber et al. 2000).

use crate::agents::{
    Behavior, Control, Ego, EgoParams, Parked, Prop, Spawner, Vehicle, Walker, WalkerStart,
};
use crate::geom::{Obb, Polyline, V2};
use crate::map::{LaneKind, Map, Turn};
use crate::render::scene::Rgb;
pub use crate::signals::{LightState, SignalTiming, SignalTrigger};
use crate::visuals::Visuals;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Simulation step of recorded clips, seconds (Bench2Drive records at 10 Hz).
pub const DT: f64 = 0.1;

/// What the ego touched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ContactKind {
    /// A vehicle (moving or parked).
    Vehicle,
    /// A pedestrian.
    Walker,
    /// Static layout (building, pole): CARLA's actor 0.
    Static,
    /// A road-hazard prop (`static.prop.*`: cones, warning signs), an actor
    /// with its own id; scored as a static collision.
    Prop,
}

/// The world.
#[derive(Debug, Clone)]
pub struct World {
    /// The road network.
    pub map: Map,
    /// Signal timing per node (None for unsignalised).
    pub timing: Vec<Option<SignalTiming>>,
    /// Simulation time, seconds.
    pub t: f64,
    /// Step length, seconds: [`DT`] (10 Hz) for clips; the closed loop
    /// runs at 20 Hz as Bench2Drive's leaderboard does
    /// ([`crate::eval::EVAL_DT`]).
    pub dt: f64,
    /// Steps taken.
    pub frame: u64,
    /// The ego.
    pub ego: Ego,
    /// Ego parameters.
    pub ego_params: EgoParams,
    /// Moving vehicles.
    pub vehicles: Vec<Vehicle>,
    /// Parked vehicles.
    pub parked: Vec<Parked>,
    /// Walkers.
    pub walkers: Vec<Walker>,
    /// Road-hazard props.
    pub props: Vec<Prop>,
    /// Traffic sources.
    pub spawners: Vec<Spawner>,
    /// Lights switched by the ego's approach.
    pub signal_triggers: Vec<SignalTrigger>,
    /// The ego's route path, when known ([`crate::scenario::Scenario::build`]
    /// sets it): timed cars measure the ego's distance to their conflict
    /// point along it (a turning ego's arc is longer than the straight line).
    pub ego_route: Option<Polyline>,
    /// While true no ego-triggered start fires (walkers, stops, cut-ins,
    /// pull-outs, timed cars, lights): set on the oracle's roll-out copies,
    /// whose ego is a prediction, not the ego.
    pub triggers_frozen: bool,
    /// Next free actor id.
    pub next_id: u32,
    /// Ids of actors the ego touches after the last step, sorted.
    pub contacts: Vec<(ContactKind, u32)>,
    /// The instance's look (plain unless the scenario drew one), which
    /// also gives actors added later their sizes and colours.
    pub visuals: Visuals,
}

/// Colour of a parked car of the plain look ([`World::add_parked`]).
pub const PARKED_GREY: Rgb = [120, 120, 130];

/// Actor id of the ego.
pub const EGO_ID: u32 = 1;
/// Annotation id of traffic light `i` is `LIGHT_ID_BASE + i`.
pub const LIGHT_ID_BASE: u32 = 90_000;
/// Annotation id of static box `i` is `STATIC_ID_BASE + i`.
pub const STATIC_ID_BASE: u32 = 80_000;

const IDM_A: f64 = 2.0;
const IDM_B: f64 = 3.0;
const IDM_S0: f64 = 2.5;
const IDM_T: f64 = 1.2;

/// IDM acceleration toward desired speed `v0` behind a leader at bumper
/// gap `gap` closing at `dv` (own speed − leader speed).
pub fn idm(v: f64, v0: f64, gap: Option<(f64, f64)>) -> f64 {
    let free = 1.0 - (v / v0.max(0.1)).powi(4);
    match gap {
        None => IDM_A * free,
        Some((s, dv)) => {
            let ss = IDM_S0 + (v * IDM_T + v * dv / (2.0 * (IDM_A * IDM_B).sqrt())).max(0.0);
            IDM_A * (free - (ss / s.max(0.1)).powi(2))
        }
    }
}

impl World {
    /// An empty world on a map with the ego at `pos`, heading `yaw`.
    pub fn new(map: Map, pos: V2, yaw: f64) -> World {
        let n = map.nodes.len();
        World {
            timing: map
                .nodes
                .iter()
                .map(|nd| {
                    nd.signalised.then_some(SignalTiming {
                        offset: 0.0,
                        green: 12.0,
                        yellow: 3.0,
                        all_red: 2.0,
                    })
                })
                .collect(),
            map,
            t: 0.0,
            dt: DT,
            frame: 0,
            ego: Ego {
                pos,
                yaw,
                ..Default::default()
            },
            ego_params: EgoParams::default(),
            vehicles: vec![],
            parked: vec![],
            walkers: vec![],
            props: vec![],
            spawners: vec![],
            signal_triggers: vec![],
            triggers_frozen: false,
            ego_route: None,
            next_id: 100,
            contacts: vec![],
            visuals: Visuals::plain(),
        }
        .with_nodes(n)
    }

    fn with_nodes(self, _n: usize) -> World {
        self
    }

    /// A fresh actor id.
    pub fn alloc_id(&mut self) -> u32 {
        self.next_id += 1;
        self.next_id
    }

    /// State of traffic light `i` now.
    pub fn light_state(&self, i: usize) -> LightState {
        let l = &self.map.lights[i];
        match self.timing[l.node] {
            Some(tm) => tm.state(l.group, self.t),
            None => LightState::Green,
        }
    }

    /// Adds a vehicle on `lane` at `s`.
    pub fn add_vehicle(
        &mut self,
        lane: usize,
        s: f64,
        speed: f64,
        v0: f64,
        turns: Vec<Turn>,
    ) -> usize {
        let id = self.alloc_id();
        let colors: [Rgb; 6] = [
            [180, 30, 30],
            [30, 60, 160],
            [200, 200, 200],
            [30, 30, 30],
            [200, 160, 40],
            [60, 130, 80],
        ];
        self.vehicles.push(Vehicle {
            id,
            lane,
            s,
            offset: 0.0,
            offset_rate: 0.0,
            speed,
            v0,
            half: [2.3, 1.0, 0.75],
            color: colors[id as usize % colors.len()],
            turns,
            braking: false,
            behavior: Behavior::Normal,
            change_start: None,
            change_from: 0.0,
            accel: 0.0,
        });
        if let (Some((half, color)), Some(v)) =
            (self.visuals.vehicle_look(id), self.vehicles.last_mut())
        {
            (v.half, v.color) = (half, color);
        }
        self.vehicles.len() - 1
    }

    /// Adds a parked vehicle.
    pub fn add_parked(&mut self, c: V2, yaw: f64) {
        let id = self.alloc_id();
        self.parked.push(Parked {
            id,
            obb: Obb {
                c,
                yaw,
                half: [2.3, 1.0],
            },
            half_z: 0.75,
            color: PARKED_GREY,
        });
        if let (Some((half, color)), Some(p)) =
            (self.visuals.vehicle_look(id), self.parked.last_mut())
        {
            (p.obb.half, p.half_z, p.color) = ([half[0], half[1]], half[2], color);
        }
    }

    /// Adds a parked vehicle with half sizes `half` (length, width,
    /// height) and colour `color`.
    pub fn add_parked_with(&mut self, c: V2, yaw: f64, half: [f64; 3], color: Rgb) {
        let id = self.alloc_id();
        self.parked.push(Parked {
            id,
            obb: Obb {
                c,
                yaw,
                half: [half[0], half[1]],
            },
            half_z: half[2],
            color,
        });
    }

    /// Adds a road-hazard prop of blueprint `type_id` with half sizes
    /// `half` (length, width, height), metres.
    pub fn add_prop(&mut self, type_id: &'static str, c: V2, yaw: f64, half: [f64; 3], color: Rgb) {
        let id = self.alloc_id();
        self.props.push(Prop {
            id,
            type_id,
            obb: Obb {
                c,
                yaw,
                half: [half[0], half[1]],
            },
            half_z: half[2],
            color,
        });
    }

    /// Adds a walker; returns its index.
    pub fn add_walker(&mut self, path: Vec<V2>, walk_speed: f64, start: WalkerStart) -> usize {
        let id = self.alloc_id();
        self.walkers.push(Walker {
            id,
            path: Polyline::new(path),
            s: 0.0,
            walk_speed,
            start,
            started: false,
            speed: 0.0,
            pause_at: f64::INFINITY,
            pause_s: 0.0,
            paused: 0.0,
            look: self.visuals.walker_look(id),
        });
        self.walkers.len() - 1
    }

    /// Pose of a vehicle: centre and yaw.
    pub fn vehicle_pose(&self, v: &Vehicle) -> (V2, f64) {
        let line = &self.map.lanes[v.lane].line;
        let h = line.heading_at(v.s);
        let p = line.point_at(v.s) + h.right() * v.offset;
        let yaw = h.yaw() + (v.offset_rate / v.speed.max(1.0)).atan();
        (p, yaw)
    }

    /// Footprint of a vehicle.
    pub fn vehicle_obb(&self, v: &Vehicle) -> Obb {
        let (c, yaw) = self.vehicle_pose(v);
        Obb {
            c,
            yaw,
            half: [v.half[0], v.half[1]],
        }
    }

    /// The lane after `lane` for a vehicle preferring `turns[k]`.
    pub fn next_lane(&self, lane: usize, turn: Option<Turn>) -> Option<usize> {
        let l = &self.map.lanes[lane];
        if l.succ.is_empty() {
            return None;
        }
        if let Some(t) = turn
            && let Some(n) = self.map.successor_with(lane, t)
        {
            return Some(n);
        }
        self.map
            .successor_with(lane, Turn::Straight)
            .or_else(|| l.succ.first().copied())
    }

    /// The path of vehicle `vi` ahead, up to `horizon` m, as a polyline
    /// starting at its current position.
    pub fn vehicle_path(&self, v: &Vehicle, horizon: f64) -> Polyline {
        let mut pts = vec![];
        let (p, _) = self.vehicle_pose(v);
        pts.push(p);
        let mut lane = v.lane;
        let mut s = v.s;
        let mut acc = 0.0;
        let mut k = 0;
        loop {
            let line = &self.map.lanes[lane].line;
            for (i, &q) in line.pts.iter().enumerate() {
                if line.cum[i] > s + 0.5 {
                    pts.push(q);
                }
            }
            acc += line.length() - s;
            if acc > horizon {
                break;
            }
            let is_junction = matches!(self.map.lanes[lane].kind, LaneKind::Junction { .. });
            let turn = if is_junction {
                None
            } else {
                v.turns.get(k).copied()
            };
            match self.next_lane(lane, turn) {
                Some(n) => {
                    if !is_junction && matches!(self.map.lanes[n].kind, LaneKind::Junction { .. }) {
                        k += 1;
                    }
                    lane = n;
                    s = 0.0;
                }
                None => break,
            }
        }
        Polyline::new(pts)
    }

    /// Every actor's footprint but the ego's, as `(kind, id, footprint,
    /// velocity)`: moving vehicles, parked vehicles (kind `Vehicle`, at
    /// rest), props, walkers, in that order. The one list both the traffic
    /// ([`World::leader_on_path`]) and the ego's contacts
    /// ([`World::ego_contacts`]) look through.
    fn actor_footprints(&self) -> impl Iterator<Item = (ContactKind, u32, Obb, V2)> + '_ {
        let moving = self.vehicles.iter().map(|v| {
            let (_, yaw) = self.vehicle_pose(v);
            let vel = V2::from_yaw(yaw) * v.speed;
            (ContactKind::Vehicle, v.id, self.vehicle_obb(v), vel)
        });
        let parked =
            (self.parked.iter()).map(|p| (ContactKind::Vehicle, p.id, p.obb, V2::default()));
        let props = (self.props.iter()).map(|p| (ContactKind::Prop, p.id, p.obb, V2::default()));
        let walkers =
            (self.walkers.iter()).map(|w| (ContactKind::Walker, w.id, w.obb(), w.velocity()));
        moving.chain(parked).chain(props).chain(walkers)
    }

    /// Every obstacle footprint, the ego's included, except actor `skip`
    /// (by id), with velocity.
    fn obstacles(&self, skip: u32) -> Vec<(Obb, V2)> {
        let ego = (
            self.ego.obb(&self.ego_params),
            V2::from_yaw(self.ego.yaw) * self.ego.speed,
        );
        let others = self.actor_footprints().filter(|a| a.1 != skip);
        std::iter::once(ego)
            .filter(|_| skip != EGO_ID)
            .chain(others.map(|(_, _, obb, vel)| (obb, vel)))
            .collect()
    }

    /// Gap to the nearest stop line with a red (or stoppable yellow) light
    /// on `path`, metres along the path, for a vehicle at speed `v`.
    pub fn red_light_gap(&self, path: &Polyline, v: f64, horizon: f64) -> Option<f64> {
        let mut best: Option<f64> = None;
        for (i, l) in self.map.lights.iter().enumerate() {
            let st = self.light_state(i);
            if st == LightState::Green {
                continue;
            }
            let pr = path.project(l.stop_center);
            if pr.dist > crate::map::ROAD_HALF / 2.0 + 0.5 || pr.s <= 0.0 || pr.s > horizon {
                continue;
            }
            if path.heading_at(pr.s).dot(l.heading) < 0.7 {
                continue;
            }
            if st == LightState::Yellow && pr.s < v * v / (2.0 * 3.5) + 2.0 {
                continue;
            }
            best = Some(best.map_or(pr.s, |b: f64| b.min(pr.s)));
        }
        best
    }

    /// Nearest obstacle ahead along `path` within `corridor` m of it:
    /// `(along-path distance of its centre, its speed along the path)`.
    pub fn leader_on_path(
        &self,
        path: &Polyline,
        skip: u32,
        corridor: f64,
        horizon: f64,
    ) -> Option<(f64, f64)> {
        self.leader_among(self.obstacles(skip), path, corridor, horizon)
    }

    fn leader_among(
        &self,
        obstacles: Vec<(Obb, V2)>,
        path: &Polyline,
        corridor: f64,
        horizon: f64,
    ) -> Option<(f64, f64)> {
        let mut best: Option<(f64, f64)> = None;
        for (obb, vel) in obstacles {
            let mut hit: Option<f64> = None;
            for c in std::iter::once(obb.c).chain(obb.corners()) {
                let pr = path.project(c);
                if pr.s > 0.05
                    && pr.s < horizon
                    && pr.lateral.abs() < corridor
                    && pr.dist < corridor + 0.01
                {
                    hit = Some(hit.map_or(pr.s, |h: f64| h.min(pr.s)));
                }
            }
            if let Some(s) = hit {
                let h = path.heading_at(s);
                if best.is_none_or(|b| s < b.0) {
                    best = Some((s, vel.dot(h)));
                }
            }
        }
        best
    }

    fn step_vehicles(&mut self) {
        let dt = self.dt;
        let ego_pos = self.ego.pos;
        let ego_yaw = self.ego.yaw;
        let ego_speed = self.ego.speed;
        let ego_fwd = V2::from_yaw(self.ego.yaw);
        let mut accels = Vec::with_capacity(self.vehicles.len());
        for v in &self.vehicles {
            let started = v.change_start.is_some();
            // an aggressive adversary (SyncArrival) does not give way to the ego
            let (blind_to_ego, run_red, held) = match v.behavior {
                Behavior::SyncArrival { run_red, .. } => (started, run_red && started, !started),
                Behavior::PullOut { .. } => (false, false, !started),
                _ => (false, false, false),
            };
            if held {
                accels.push(-9.0);
                continue;
            }
            let path = self.vehicle_path(v, 60.0);
            let mut obstacles = self.obstacles(v.id);
            if blind_to_ego && !obstacles.is_empty() {
                obstacles.remove(0);
            }
            let mut a = match self.leader_among(obstacles, &path, v.half[1] + 0.6, 60.0) {
                Some((s, vl)) => idm(
                    v.speed,
                    v.v0,
                    Some(((s - v.half[0]).max(0.1), v.speed - vl)),
                ),
                None => idm(v.speed, v.v0, None),
            };
            if !run_red && let Some(g) = self.red_light_gap(&path, v.speed, 60.0) {
                a = a.min(idm(
                    v.speed,
                    v.v0,
                    Some(((g - v.half[0] - 0.5).max(0.1), v.speed)),
                ));
            }
            if let Behavior::CutIn { .. } = v.behavior
                && started
            {
                // it slows to its new speed at a moderate rate
                a = a.max(-3.5);
            }
            if let Behavior::HardBrake { decel, hold, .. } = v.behavior
                && let Some(t0) = v.change_start
                && self.t < t0 + v.v0 / decel + hold
            {
                a = a.min(-decel);
            }
            accels.push(a.max(-9.0));
        }
        let t = self.t;
        let frozen = self.triggers_frozen;
        let poses: Vec<(u32, V2)> = (self.vehicles.iter())
            .map(|v| (v.id, self.vehicle_pose(v).0))
            .collect();
        // the ego's distance to each timed car's conflict point, along its
        // route where it is known
        let ego_s = (self.ego_route.as_ref()).map(|r| r.project(ego_pos).s);
        let to_point: Vec<f64> = (self.vehicles.iter())
            .map(|v| match (v.behavior, &self.ego_route, ego_s) {
                (Behavior::SyncArrival { trigger, .. }, Some(r), Some(se)) => {
                    (r.project(trigger.point).s - se).max(trigger.point.dist(ego_pos))
                }
                (Behavior::SyncArrival { trigger, .. }, ..) => trigger.point.dist(ego_pos),
                _ => 0.0,
            })
            .collect();
        let mut keep = vec![true; self.vehicles.len()];
        for (i, a) in accels.into_iter().enumerate() {
            let d_ego = to_point[i];
            let (pose, _) = self.vehicle_pose(&self.vehicles[i]);
            let v = &mut self.vehicles[i];
            // ego-triggered starts
            match v.behavior {
                _ if frozen => {}
                Behavior::HardBrake { watch, within, .. } if v.change_start.is_none() => {
                    let near = poses.iter().any(|&(id, p)| {
                        id == watch && p.dist(ego_pos) <= within && (p - ego_pos).dot(ego_fwd) > 0.0
                    });
                    if near {
                        v.change_start = Some(t);
                    }
                }
                Behavior::SyncArrival {
                    trigger,
                    to_conflict,
                    v_max,
                    ..
                } if v.change_start.is_none()
                    && (trigger.fires(ego_pos, ego_yaw, ego_speed)
                        || (ego_speed > 0.1 && d_ego / ego_speed <= trigger.time)) =>
                {
                    let t_ego = d_ego / ego_speed.max(1.0);
                    let vs = (to_conflict / t_ego.max(0.1)).clamp(3.0, v_max.max(3.0));
                    v.change_start = Some(t);
                    v.speed = vs;
                    v.v0 = vs;
                }
                Behavior::SyncArrival { trigger, v_max, .. }
                    if v.change_start.is_some()
                        && ego_speed > 2.0
                        && trigger.point.dist(ego_pos) > 15.0 =>
                {
                    // keeps the meeting: slows (never speeds up) while the
                    // ego, moving and not yet near the conflict point (where
                    // it may have committed to cross), would get there
                    // later than it
                    let rel = trigger.point - pose;
                    if rel.dot(V2::from_yaw(
                        self.map.lanes[v.lane].line.heading_at(v.s).yaw(),
                    )) > 2.0
                    {
                        let t_ego = d_ego / ego_speed;
                        let vs = (rel.norm() / t_ego.max(0.1)).clamp(3.0, v_max.max(3.0));
                        if vs < v.v0 {
                            v.v0 = vs;
                        }
                    }
                }
                _ => {}
            }
            // lane changes: a cut-in once ahead of the ego, a pull-out on its trigger
            let change = match v.behavior {
                Behavior::CutIn {
                    target_lane,
                    gap,
                    duration,
                    after_v0,
                } => {
                    let go =
                        !frozen && v.change_start.is_none() && (pose - ego_pos).dot(ego_fwd) > gap;
                    if go {
                        v.v0 = after_v0;
                    }
                    Some((target_lane, duration, go))
                }
                Behavior::PullOut {
                    target_lane,
                    trigger,
                    duration,
                } => {
                    // it waits while another car is beside it or just ahead
                    let busy = (poses.iter()).any(|&(id, p)| id != v.id && p.dist(pose) < 9.0);
                    let go = !frozen
                        && !busy
                        && v.change_start.is_none()
                        && trigger.fires(ego_pos, ego_yaw, ego_speed);
                    Some((target_lane, duration, go))
                }
                _ => None,
            };
            if let Some((target_lane, duration, go)) = change {
                if go {
                    v.change_start = Some(t);
                    // lateral offset of the current position relative to the target lane
                    let line = &self.map.lanes[target_lane].line;
                    let pr = line.project(pose);
                    v.lane = target_lane;
                    v.s = pr.s;
                    v.offset = pr.lateral;
                    v.change_from = pr.lateral;
                }
                if let Some(t0) = v.change_start {
                    let u = ((t - t0) / duration).clamp(0.0, 1.0);
                    let w = 1.0 - (3.0 * u * u - 2.0 * u * u * u);
                    let before = v.offset;
                    v.offset = if u >= 1.0 { 0.0 } else { v.change_from * w };
                    v.offset_rate = (v.offset - before) / dt;
                    if u >= 1.0 {
                        v.offset_rate = 0.0;
                    }
                }
            }
            let nv = (v.speed + a * dt).max(0.0);
            v.accel = (nv - v.speed) / dt;
            v.braking = a < -0.5;
            v.s += v.speed * dt;
            v.speed = nv;
            let mut guard = 0;
            while v.s > self.map.lanes[v.lane].line.length() && guard < 4 {
                guard += 1;
                let is_j = matches!(self.map.lanes[v.lane].kind, LaneKind::Junction { .. });
                let turn = if is_j { None } else { v.turns.first().copied() };
                let nl = {
                    let l = &self.map.lanes[v.lane];
                    if l.succ.is_empty() {
                        None
                    } else {
                        turn.and_then(|t| self.map.successor_with(v.lane, t))
                            .or_else(|| self.map.successor_with(v.lane, Turn::Straight))
                            .or_else(|| l.succ.first().copied())
                    }
                };
                match nl {
                    Some(n) => {
                        v.s -= self.map.lanes[v.lane].line.length();
                        if !is_j
                            && matches!(self.map.lanes[n].kind, LaneKind::Junction { .. })
                            && !v.turns.is_empty()
                        {
                            v.turns.remove(0);
                        }
                        v.lane = n;
                    }
                    None => {
                        keep[i] = false;
                        break;
                    }
                }
            }
        }
        let mut k = 0;
        self.vehicles.retain(|_| {
            k += 1;
            keep[k - 1]
        });
    }

    fn step_spawners(&mut self) {
        for si in 0..self.spawners.len() {
            if self.t < self.spawners[si].next {
                continue;
            }
            let lane = self.spawners[si].lane;
            // keep the entry clear
            let blocked = self.vehicles.iter().any(|v| v.lane == lane && v.s < 12.0);
            let sp = &mut self.spawners[si];
            if blocked {
                sp.next = self.t + 0.5;
                continue;
            }
            let (h0, h1) = sp.headway;
            let (v0a, v0b) = sp.speed;
            sp.next = self.t + sp.rng.gen_range(h0..h1);
            let v0 = sp.rng.gen_range(v0a..v0b);
            let turns = sp.turns.clone();
            self.add_vehicle(lane, 0.0, v0, v0, turns);
        }
    }

    fn step_walkers(&mut self) {
        let ego = self.ego;
        let frozen = self.triggers_frozen;
        let t = self.t;
        let dt = self.dt;
        for w in &mut self.walkers {
            if !w.started && (!frozen || matches!(w.start, WalkerStart::At(_))) {
                w.started = match w.start {
                    WalkerStart::At(t0) => t >= t0,
                    WalkerStart::EgoWithin(r) => w.pos().dist(ego.pos) <= r,
                    WalkerStart::Ego(tr) => tr.fires(ego.pos, ego.yaw, ego.speed),
                };
            }
            let pausing = w.s >= w.pause_at && w.paused < w.pause_s;
            if pausing && w.started {
                w.paused += dt;
                w.speed = 0.0;
            } else if w.started && w.s < w.path.length() {
                w.speed = w.walk_speed;
                w.s = (w.s + w.speed * dt).min(if w.paused < w.pause_s {
                    w.pause_at
                } else {
                    f64::INFINITY
                });
            } else {
                w.speed = 0.0;
            }
        }
    }

    /// Advances the world by one step of `self.dt` with the ego control `c`.
    pub fn step(&mut self, c: &Control) {
        let p = self.ego_params;
        self.ego.step(c, &p, self.dt);
        self.step_signal_triggers();
        self.step_vehicles();
        self.step_walkers();
        self.t += self.dt;
        self.frame += 1;
        self.step_spawners();
        // contacts are reported (and penalised by the route monitor) but do
        // not stop the ego: in CARLA a car that touches something can drive on
        self.contacts = self.ego_contacts();
    }

    /// Actors whose footprint overlaps the ego's, sorted.
    pub fn ego_contacts(&self) -> Vec<(ContactKind, u32)> {
        let e = self.ego.obb(&self.ego_params);
        let mut out: Vec<(ContactKind, u32)> = self
            .actor_footprints()
            .filter(|a| e.overlaps(&a.2))
            .map(|(kind, id, _, _)| (kind, id))
            .collect();
        for (i, s) in self.map.statics.iter().enumerate() {
            if e.overlaps(&s.obb) {
                out.push((ContactKind::Static, STATIC_ID_BASE + i as u32));
            }
        }
        out.sort();
        out
    }

    /// A deterministic random stream for a spawner.
    pub fn spawner_rng(seed: u64, k: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idm_free_and_following() {
        assert!((idm(0.0, 8.0, None) - IDM_A).abs() < 1e-12);
        assert!(idm(8.0, 8.0, None).abs() < 1e-12);
        assert!(idm(8.0, 8.0, Some((5.0, 4.0))) < -5.0);
    }
}
