//! The actors of the synthetic world, as data: the ego (a kinematic bicycle
//! after CARLA's Lincoln MKZ, [`Ego::step`]) and its [`Control`], scripted
//! lane-following vehicles, parked vehicles, walkers, road-hazard props and
//! traffic sources. How they move together (IDM, lights, contacts) is
//! [`crate::world`]'s.

use crate::geom::{Obb, Polyline, V2, wrap_angle};
use crate::map::Turn;
use crate::render::scene::Rgb;
use rand_chacha::ChaCha8Rng;

/// A control command, as CARLA's `VehicleControl`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Control {
    /// Throttle in `[0, 1]`.
    pub throttle: f64,
    /// Steering in `[−1, 1]`, positive to the right.
    pub steer: f64,
    /// Brake in `[0, 1]`.
    pub brake: f64,
}

impl Control {
    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        self.throttle.is_finite() && self.steer.is_finite() && self.brake.is_finite()
    }
}

/// Ego vehicle parameters, after CARLA's `vehicle.lincoln.mkz_2020`
/// (Bench2Drive's ego; `docs/sim.md`, "Ego dynamics", says where each value
/// comes from and what is approximated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoParams {
    /// Wheelbase `L`, metres (the Lincoln MKZ's 2.85 m).
    pub wheelbase: f64,
    /// Front-wheel angle at `steer = ±1`, degrees: CARLA's wheel
    /// `max_steer_angle` (70°, the default of `carla.WheelPhysicsControl`);
    /// CARLA maps steer linearly onto it.
    pub max_steer_deg: f64,
    /// Lateral acceleration the tyres can hold, m/s²: the yaw rate is capped
    /// at `a_lat / v` (the kinematic model has no slip; at full lock and
    /// speed a real car slides instead of turning tighter).
    pub max_lat_accel: f64,
    /// Acceleration at full throttle, m/s².
    pub max_accel: f64,
    /// Deceleration at full brake, m/s².
    pub max_brake: f64,
    /// Rolling resistance deceleration, m/s² (only while moving).
    pub rolling: f64,
    /// Aerodynamic drag coefficient: deceleration `c·v²`.
    pub drag: f64,
    /// Half sizes (length, width, height), metres.
    pub half: [f64; 3],
}

impl Default for EgoParams {
    fn default() -> Self {
        Self {
            wheelbase: 2.85,
            max_steer_deg: 70.0,
            max_lat_accel: 8.0,
            max_accel: 4.0,
            max_brake: 8.0,
            rolling: 0.1,
            drag: 0.002,
            half: [2.45, 1.05, 0.75],
        }
    }
}

/// The ego state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Ego {
    /// Box centre on the ground, world metres.
    pub pos: V2,
    /// Heading, radians.
    pub yaw: f64,
    /// Forward speed, m/s (never negative: no reverse).
    pub speed: f64,
    /// Longitudinal acceleration of the last step, m/s².
    pub accel: f64,
    /// Yaw rate of the last step, rad/s (positive clockwise from above).
    pub yaw_rate: f64,
    /// The last applied control (clamped).
    pub control: Control,
}

impl Ego {
    /// One kinematic-bicycle step: wheel angle `δ = steer·δ_max`; yaw rate
    /// `ω = v tan δ / L`, capped at `|ω| ≤ a_lat / v`; position and heading
    /// advance with the speed at the start of the step
    /// (`x += v cos ψ dt`, `y += v sin ψ dt`, `ψ += ω dt`), then
    /// `v ← max(0, v + (throttle·a_max − brake·b_max − drag(v)) dt)` with
    /// `drag(v) = rolling + c·v²` while moving.
    pub fn step(&mut self, c: &Control, p: &EgoParams, dt: f64) {
        let c = Control {
            throttle: c.throttle.clamp(0.0, 1.0),
            steer: c.steer.clamp(-1.0, 1.0),
            brake: c.brake.clamp(0.0, 1.0),
        };
        let delta = c.steer * p.max_steer_deg.to_radians();
        let v = self.speed;
        self.pos = self.pos + V2::from_yaw(self.yaw) * (v * dt);
        let w = v * delta.tan() / p.wheelbase;
        let w_max = if v > 1e-9 {
            p.max_lat_accel / v
        } else {
            f64::INFINITY
        };
        self.yaw_rate = w.clamp(-w_max, w_max);
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt);
        let drag = if v > 0.0 {
            p.rolling + p.drag * v * v
        } else {
            0.0
        };
        let a = c.throttle * p.max_accel - c.brake * p.max_brake - drag;
        let nv = (v + a * dt).max(0.0);
        self.accel = (nv - v) / dt;
        self.speed = nv;
        self.control = c;
    }
    /// The footprint.
    pub fn obb(&self, p: &EgoParams) -> Obb {
        Obb {
            c: self.pos,
            yaw: self.yaw,
            half: [p.half[0], p.half[1]],
        }
    }
}

/// An ego-triggered start, as scenario_runner's trigger conditions
/// (`InTriggerDistanceToLocation` or `InTimeToArrivalToLocation`, in
/// parallel, first one wins): it fires once the ego is within `dist` metres
/// of `point` or, moving, would reach it within `time` seconds at its
/// current speed. Drawn per instance, so the hazard meets the ego whatever
/// its speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trigger {
    /// The conflict point the ego approaches, world metres.
    pub point: V2,
    /// Distance trigger, metres.
    pub dist: f64,
    /// Time-to-arrival trigger, seconds.
    pub time: f64,
}

impl Trigger {
    /// True when the ego at `pos` with forward speed `speed` sets it off.
    /// Only an ego still short of the point counts (it moves toward it).
    pub fn fires(&self, pos: V2, yaw: f64, speed: f64) -> bool {
        let rel = self.point - pos;
        let d = rel.norm();
        if d <= self.dist {
            return true;
        }
        let toward = rel.dot(V2::from_yaw(yaw)) > 0.0;
        toward && speed > 0.1 && d / speed <= self.time
    }
}

/// Special behaviour of a scripted vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Behavior {
    /// Plain lane following.
    Normal,
    /// Changes into `target_lane` over `duration` s once it is `gap` m
    /// ahead of the ego, then slows to `after_v0` (m/s).
    CutIn {
        /// Lane to cut into.
        target_lane: usize,
        /// Longitudinal lead over the ego that triggers it, metres.
        gap: f64,
        /// Lane-change duration, seconds.
        duration: f64,
        /// Desired speed once the change has started, m/s.
        after_v0: f64,
    },
    /// Brakes at `decel` m/s² to a stop once the ego, behind it, is within
    /// `within` metres of vehicle `watch` (itself, or the last car of its
    /// platoon, so that the whole platoon stops at once as
    /// scenario_runner's `StopFrontVehicles` does), waits `hold` s, then
    /// drives on.
    HardBrake {
        /// Actor id of the vehicle whose distance to the ego triggers it.
        watch: u32,
        /// Trigger distance, metres (centre to centre).
        within: f64,
        /// Deceleration, m/s².
        decel: f64,
        /// Standstill time, seconds.
        hold: f64,
    },
    /// Stands parked (at rest, offset from `target_lane`) until `trigger`
    /// fires, then pulls out into `target_lane` over `duration` s while
    /// accelerating to its desired speed (Bench2Drive's ParkingCutIn).
    PullOut {
        /// Lane it pulls into.
        target_lane: usize,
        /// What starts it.
        trigger: Trigger,
        /// Lane-change duration, seconds.
        duration: f64,
    },
    /// Waits at rest until `trigger` fires, then drives at the speed that
    /// brings it to the trigger's point when the ego would get there at its
    /// speed then (scenario_runner's `SyncArrival` idea), clamped to
    /// `v_max`; with `run_red` it ignores traffic lights
    /// (OppositeVehicleRunningRedLight), else it obeys them.
    SyncArrival {
        /// The ego's trigger; its point is the conflict point.
        trigger: Trigger,
        /// Distance from the vehicle's spawn to the conflict point along
        /// its path, metres.
        to_conflict: f64,
        /// Highest speed, m/s.
        v_max: f64,
        /// Runs red lights.
        run_red: bool,
    },
}

/// A lane-following vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    /// Actor id.
    pub id: u32,
    /// Current lane.
    pub lane: usize,
    /// Arc length on the lane.
    pub s: f64,
    /// Lateral offset from the lane centre (lane changes), metres.
    pub offset: f64,
    /// Rate of change of `offset`, m/s.
    pub offset_rate: f64,
    /// Speed, m/s.
    pub speed: f64,
    /// Desired speed, m/s.
    pub v0: f64,
    /// Half sizes, metres.
    pub half: [f64; 3],
    /// Colour.
    pub color: Rgb,
    /// Turns to take at the next junctions (default straight / first).
    pub turns: Vec<Turn>,
    /// True while braking.
    pub braking: bool,
    /// Scripted behaviour.
    pub behavior: Behavior,
    /// Time the scripted behaviour started (cut-in, stop, pull-out, sync
    /// start), if it has.
    pub change_start: Option<f64>,
    /// Lateral offset from the target lane when the lane change started,
    /// metres.
    pub change_from: f64,
    /// Last acceleration, m/s².
    pub accel: f64,
}

/// A parked (static) vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parked {
    /// Actor id.
    pub id: u32,
    /// Footprint.
    pub obb: Obb,
    /// Half height.
    pub half_z: f64,
    /// Colour.
    pub color: Rgb,
}

/// When a walker starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WalkerStart {
    /// At simulation time `t`.
    At(f64),
    /// When the ego comes within `r` metres of the walker.
    EgoWithin(f64),
    /// When the ego sets off a [`Trigger`] (its point: where the walker
    /// meets the ego's path).
    Ego(Trigger),
}

/// A pedestrian walking a polyline.
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    /// Actor id.
    pub id: u32,
    /// The path.
    pub path: Polyline,
    /// Progress, metres.
    pub s: f64,
    /// Walking speed, m/s.
    pub walk_speed: f64,
    /// Trigger.
    pub start: WalkerStart,
    /// Started walking.
    pub started: bool,
    /// Current speed, m/s.
    pub speed: f64,
    /// Where on its path it stands still for a while, metres (infinite:
    /// nowhere), e.g. a pedestrian who stops in the ego's lane.
    pub pause_at: f64,
    /// How long it stands there, seconds.
    pub pause_s: f64,
    /// Time spent standing there so far, seconds.
    pub paused: f64,
    /// Its own size and clothing ([`crate::visuals`]); `None`: the plain
    /// look (footprint 0.6 × 0.6 m, 1.8 m tall).
    pub look: Option<crate::visuals::WalkerLook>,
}

impl Walker {
    /// Position.
    pub fn pos(&self) -> V2 {
        self.path.point_at(self.s.min(self.path.length()))
    }
    /// Heading, radians.
    pub fn yaw(&self) -> f64 {
        self.path.heading_at(self.s.min(self.path.length())).yaw()
    }
    /// Footprint.
    pub fn obb(&self) -> Obb {
        Obb {
            c: self.pos(),
            yaw: self.yaw(),
            half: self.look.map_or([0.3, 0.3], |l| [l.half[0], l.half[1]]),
        }
    }
    /// Velocity, m/s.
    pub fn velocity(&self) -> V2 {
        self.path.heading_at(self.s.min(self.path.length())) * self.speed
    }
}

/// Injects vehicles at a lane start with random headways.
#[derive(Debug, Clone)]
pub struct Spawner {
    /// Lane to spawn on (at s = 0).
    pub lane: usize,
    /// Headway range, seconds.
    pub headway: (f64, f64),
    /// Desired-speed range, m/s.
    pub speed: (f64, f64),
    /// Turn preferences at junctions for spawned vehicles.
    pub turns: Vec<Turn>,
    /// Next spawn time.
    pub next: f64,
    /// Its random stream.
    pub rng: ChaCha8Rng,
}

/// A road-hazard prop (a cone, a warning sign) standing on the road, as
/// Bench2Drive's construction and hazard scenarios place them; annotated as
/// a `traffic_sign` box with its `static.prop.*` type id.
#[derive(Debug, Clone, PartialEq)]
pub struct Prop {
    /// Actor id.
    pub id: u32,
    /// CARLA blueprint id, e.g. `static.prop.constructioncone`.
    pub type_id: &'static str,
    /// Footprint.
    pub obb: Obb,
    /// Half height, metres.
    pub half_z: f64,
    /// Colour.
    pub color: Rgb,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bicycle_straight_and_circle() {
        let p = EgoParams {
            rolling: 0.0,
            drag: 0.0,
            ..Default::default()
        };
        let mut e = Ego {
            speed: 10.0,
            ..Default::default()
        };
        for _ in 0..10 {
            e.step(&Control::default(), &p, 0.1);
        }
        assert!((e.pos.x - 10.0).abs() < 1e-9 && e.pos.y.abs() < 1e-12 && e.speed == 10.0);
        // right steer 0.5 at 5 m/s: yaw rate v·tan(35°)/2.85, clockwise (toward +y)
        let mut e = Ego {
            speed: 5.0,
            ..Default::default()
        };
        e.step(
            &Control {
                steer: 0.5,
                ..Default::default()
            },
            &p,
            0.1,
        );
        let w = 5.0 * 35f64.to_radians().tan() / 2.85;
        assert!((e.yaw_rate - w).abs() < 1e-12 && (e.yaw - 0.1 * w).abs() < 1e-12);
        assert!((e.pos.x - 0.5).abs() < 1e-12);
        e.step(&Control::default(), &p, 0.1);
        assert!(e.pos.y > 0.0, "turning right moves toward +y (south)");
        // full lock at 10 m/s: the yaw rate is capped by the lateral grip
        let mut e = Ego {
            speed: 10.0,
            ..Default::default()
        };
        let full = Control {
            steer: -1.0,
            ..Default::default()
        };
        e.step(&full, &p, 0.1);
        assert!((e.yaw_rate + p.max_lat_accel / 10.0).abs() < 1e-12);
        // at 1 m/s the kinematic rate tan(70°)/2.85 is below the cap
        let mut e = Ego {
            speed: 1.0,
            ..Default::default()
        };
        e.step(&full, &p, 0.1);
        assert!((e.yaw_rate + 70f64.to_radians().tan() / 2.85).abs() < 1e-12);
        // throttle from rest: v = 0.4 after one step, no motion yet
        let mut e = Ego::default();
        e.step(
            &Control {
                throttle: 1.0,
                ..Default::default()
            },
            &p,
            0.1,
        );
        assert!((e.speed - 0.4).abs() < 1e-12 && e.pos.x == 0.0);
        // braking never reverses
        e.step(
            &Control {
                brake: 1.0,
                ..Default::default()
            },
            &p,
            0.1,
        );
        assert_eq!(e.speed, 0.0);
        // drag: 10 m/s coasting with defaults loses (0.1 + 0.002·100)·0.1 m/s
        let mut e = Ego {
            speed: 10.0,
            ..Default::default()
        };
        e.step(&Control::default(), &EgoParams::default(), 0.1);
        assert!((e.speed - (10.0 - 0.03)).abs() < 1e-12);
    }
}
