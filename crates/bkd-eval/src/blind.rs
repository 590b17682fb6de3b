//! The floor policy (`bkd sim eval --policy blind`): a **privileged
//! reference, never a baseline**. It answers "what does a planner that sees
//! nothing score on these routes?", so that a model's closed-loop score can
//! be read as its position between what following the route alone earns
//! (this floor) and what perfect waypoints earn (the oracle ceiling,
//! [`crate::oracle`]).
//!
//! It is the oracle driven on a view of the world that holds only the road
//! and the ego ([`road_only`]): every other vehicle (moving or parked),
//! walker, prop and traffic source is removed and the traffic lights are
//! taken off the map. At every step the expert's roll-out on that view
//! gives TCP's four waypoints and the control branch's one-hot label, and
//! both go through the same [`crate::tcp_policy::ControlStage`] as the
//! oracle and [`crate::tcp_policy::TcpPolicy`]. The route, the target point
//! and its command (CHANGELANELEFT around an obstacle included) are the
//! ones a model gets; the score is taken in the real world, with every
//! actor there.

use crate::oracle::OraclePolicy;
use crate::tcp_policy::ControlOptions;
use bkd_sim::SimError;
use bkd_sim::agents::Control;
use bkd_sim::eval::{Policy, RouteInfo, SensorFrame};
use bkd_sim::world::World;

/// A copy of `world` holding only the road, the static layout (buildings,
/// poles) and the ego: no other vehicle, parked car, walker, prop, traffic
/// source, traffic light or light trigger. The ego's state, the clock and the step length
/// are kept.
pub fn road_only(world: &World) -> World {
    let mut w = world.clone();
    w.vehicles.clear();
    w.parked.clear();
    w.walkers.clear();
    w.props.clear();
    w.spawners.clear();
    w.signal_triggers.clear();
    w.contacts.clear();
    w.map.lights.clear();
    w
}

/// Perfect future waypoints in a world without other actors or signals,
/// driven through TCP's controller and fusion: the blind floor.
#[derive(Debug, Clone)]
pub struct BlindPolicy {
    oracle: OraclePolicy,
    options: ControlOptions,
}

impl BlindPolicy {
    /// A blind follower with the given controller / fusion / post-processing
    /// options (use the model's, as for the oracle).
    pub fn new(options: ControlOptions) -> Self {
        Self {
            oracle: OraclePolicy::new(options),
            options,
        }
    }

    /// The waypoints it drives to: the expert's future ego positions at +5,
    /// +10, +15, +20 steps in the current ego frame, from a roll-out on
    /// [`road_only`] of `world` ([`OraclePolicy::waypoints`] on that view).
    pub fn waypoints(
        &self,
        world: &World,
        route: &bkd_sim::route::Route,
    ) -> [[f32; 2]; crate::oracle::ORACLE_WAYPOINTS] {
        self.oracle.waypoints(&road_only(world), route)
    }
}

impl Policy for BlindPolicy {
    fn name(&self) -> String {
        format!(
            "blind floor (privileged reference, {})",
            self.options.describe()
        )
    }
    fn reset(&mut self, info: &RouteInfo) -> Result<(), SimError> {
        self.oracle.reset(info)
    }
    fn wants_images(&self) -> bool {
        false
    }
    fn act(&mut self, frame: &SensorFrame, world: &World) -> Result<Control, SimError> {
        self.oracle.act(frame, &road_only(world))
    }
}
