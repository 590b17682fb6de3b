//! The ceiling policy (`bkd sim eval --policy oracle`): a **privileged
//! reference, never a baseline**. It answers "how well can a planner that
//! predicts perfect waypoints drive these routes through TCP's controller?",
//! so that a model's closed-loop score can be read as a share of what the
//! controller and the dynamics allow.
//!
//! At every step it rolls the expert out on a copy of the world for
//! [`ORACLE_HORIZON`] steps of 0.1 s (the clips' 10 Hz) and takes the ego's
//! positions at +5, +10, +15 and +20 steps (0.5 s apart, TCP's four
//! waypoints), in the current ego
//! frame (x forward, y right) exactly as the data pipeline builds the
//! waypoint labels from a clip's future frames. The control branch gets a
//! one-hot logit at the action-table entry nearest the expert's current
//! control (as `nearest_action` labels a clip without an expert file).
//! Both go through the same [`ControlStage`] as [`crate::tcp_policy::TcpPolicy`]:
//! bkd-tcp's trajectory controller, the fusion mode and the optional
//! Bench2Drive agent limits.

use crate::tcp_policy::{ControlOptions, ControlStage};
use bkd_sim::SimError;
use bkd_sim::agents::Control;
use bkd_sim::eval::{Policy, RouteInfo, SensorFrame, to_ego};
use bkd_sim::expert::Expert;
use bkd_sim::route::Route;
use bkd_sim::world::World;
use bkd_tcp::actions::{NUM_ACTIONS, nearest_action};

/// Waypoint spacing, steps (0.5 s at 10 Hz, as TCP's labels).
pub const ORACLE_STEP: usize = 5;
/// Number of waypoints (TCP's `pred_len`).
pub const ORACLE_WAYPOINTS: usize = 4;
/// Roll-out length, steps.
pub const ORACLE_HORIZON: usize = ORACLE_STEP * ORACLE_WAYPOINTS;

/// Perfect future waypoints from a privileged expert roll-out, driven
/// through TCP's controller and fusion.
#[derive(Debug, Clone)]
pub struct OraclePolicy {
    expert: Expert,
    route: Option<Route>,
    stage: ControlStage,
    options: ControlOptions,
}

impl OraclePolicy {
    /// An oracle with the given controller / fusion / post-processing options.
    pub fn new(options: ControlOptions) -> Self {
        Self {
            expert: Expert::default(),
            route: None,
            stage: ControlStage::new(options),
            options,
        }
    }

    /// The expert's future ego positions at +5, +10, +15, +20 steps in the
    /// current ego frame (x forward, y right, metres), from a roll-out on a
    /// copy of `world` (other agents react to the rolled-out ego, as they
    /// would to an ego that drove like the expert).
    pub fn waypoints(&self, world: &World, route: &Route) -> [[f32; 2]; ORACLE_WAYPOINTS] {
        // the roll-out steps at the clips' 10 Hz whatever the loop's rate,
        // so +5 steps is 0.5 s as in the labels
        let mut w = world.clone();
        w.dt = bkd_sim::world::DT;
        // hazards the real ego has not set off stay dormant in the roll-out:
        // the roll-out ego cannot start them, or the oracle would stop
        // short of a trigger it foresees and never set it off
        w.triggers_frozen = true;
        let mut e = self.expert.clone();
        let mut out = [[0.0f32; 2]; ORACLE_WAYPOINTS];
        for k in 1..=ORACLE_HORIZON {
            let c = e.act(&w, route).control;
            w.step(&c);
            if k % ORACLE_STEP == 0 {
                let p = to_ego(world, w.ego.pos);
                out[k / ORACLE_STEP - 1] = [p[0] as f32, p[1] as f32];
            }
        }
        out
    }
}

impl Policy for OraclePolicy {
    fn name(&self) -> String {
        format!("oracle (privileged reference, {})", self.options.describe())
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.expert.reset();
        self.route = Some(info.route.clone());
        self.stage.reset();
        Ok(())
    }
    fn wants_images(&self) -> bool {
        false
    }
    fn act(&mut self, frame: &SensorFrame, world: &World) -> Result<Control, SimError> {
        let route = self
            .route
            .as_ref()
            .ok_or_else(|| SimError::Policy("oracle used before reset".into()))?;
        // the expert's decision now: keeps its route progress on the real
        // ego and gives the control branch's label
        let now = self.expert.act(world, route).control;
        let wps = self.waypoints(world, route);
        let mut logits = [0.0f32; NUM_ACTIONS];
        logits[nearest_action(
            now.throttle as f32,
            now.steer as f32,
            now.brake as f32,
            false,
        )] = 1.0;
        let tp = [frame.target_point[0] as f32, frame.target_point[1] as f32];
        Ok(self.stage.control(&wps, &logits, frame.speed as f32, tp))
    }
}
