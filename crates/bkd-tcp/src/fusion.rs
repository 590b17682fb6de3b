//! Bench2Drive's fusion of TCP's two branches into one control
//! (`reference/tcp-b2d.md`, "Bench2Drive agent modes"):
//!
//! - `only_traj`: the trajectory controller on the predicted waypoints;
//! - `only_ctrl`: the table action at the argmax of the control logits;
//! - `merge`: `α·ctrl + (1 − α)·traj` for throttle and steer with α = 0.5,
//!   brake = max of the two.
//!
//! Stateful: the trajectory controller's PIDs step on every call in every
//! mode (as the reference agent computes both branches each frame), so
//! switching modes mid-route does not start them from a stale window.

use crate::actions::{ACTION_TABLE, Action, NUM_ACTIONS};
use crate::controller::{Control, ControllerConfig, TrajectoryController};
use serde::{Deserialize, Serialize};

/// Which branch drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionMode {
    /// The trajectory controller (Bench2Drive's best TCP variant, TCP-traj).
    #[default]
    OnlyTraj,
    /// The control branch's argmax action.
    OnlyCtrl,
    /// α-average of both, brake = max (`merge_ctrl_traj` in Bench2Drive).
    #[serde(alias = "merge_ctrl_traj")]
    Merge,
}

/// Index and entry of the largest logit (the first on ties; NaN never wins).
pub fn argmax_action(logits: &[f32; NUM_ACTIONS]) -> (usize, Action) {
    let mut best = 0;
    for (i, v) in logits.iter().enumerate() {
        if *v > logits[best] || (logits[best].is_nan() && !v.is_nan()) {
            best = i;
        }
    }
    (best, ACTION_TABLE[best])
}

/// The control of the control branch alone. A reverse entry keeps its
/// throttle and steer; the reverse flag itself is in
/// [`argmax_action`]'s `Action`.
pub fn ctrl_control(logits: &[f32; NUM_ACTIONS]) -> Control {
    let a = argmax_action(logits).1;
    Control {
        throttle: a.throttle,
        steer: a.steer,
        brake: a.brake,
    }
}

/// Fuses the two TCP branches into one control per frame.
#[derive(Debug, Clone)]
pub struct ControlFusion {
    /// The mode.
    pub mode: FusionMode,
    /// Weight of the control branch in `merge`. Default 0.5.
    pub alpha: f32,
    controller: TrajectoryController,
}

impl ControlFusion {
    /// A fusion with the reference controller constants and α = 0.5.
    pub fn new(mode: FusionMode) -> Self {
        Self::with_config(mode, 0.5, ControllerConfig::default())
    }

    /// A fusion with explicit α and controller constants.
    pub fn with_config(mode: FusionMode, alpha: f32, cfg: ControllerConfig) -> Self {
        ControlFusion {
            mode,
            alpha,
            controller: TrajectoryController::new(cfg),
        }
    }

    /// Resets the controller's PIDs (a new route).
    pub fn reset(&mut self) {
        self.controller.reset();
    }

    /// One frame: predicted waypoints (x forward, y right, metres), current
    /// action logits, speed (m/s), target point (metres) → control.
    pub fn step(
        &mut self,
        waypoints: &[[f32; 2]],
        action_logits: &[f32; NUM_ACTIONS],
        speed: f32,
        target: [f32; 2],
    ) -> Control {
        let traj = self.controller.step(waypoints, speed, target).0;
        let ctrl = ctrl_control(action_logits);
        match self.mode {
            FusionMode::OnlyTraj => traj,
            FusionMode::OnlyCtrl => ctrl,
            FusionMode::Merge => {
                let a = self.alpha;
                Control {
                    throttle: a * ctrl.throttle + (1.0 - a) * traj.throttle,
                    steer: (a * ctrl.steer + (1.0 - a) * traj.steer).clamp(-1.0, 1.0),
                    brake: ctrl.brake.max(traj.brake),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logits_for(i: usize) -> [f32; NUM_ACTIONS] {
        let mut l = [0.0; NUM_ACTIONS];
        l[i] = 3.0;
        l
    }

    #[test]
    fn modes() {
        // Straight waypoints at 1 m/s: traj = (0.75, 0, 0) (see the
        // controller's straight-road test). Action 9 = (0.7, 0.5, 0).
        let wps = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]];
        let l = logits_for(9);
        let mut f = ControlFusion::new(FusionMode::OnlyTraj);
        assert_eq!(
            f.step(&wps, &l, 1.0, [20.0, 0.0]),
            Control {
                throttle: 0.75,
                steer: 0.0,
                brake: 0.0
            }
        );
        let mut f = ControlFusion::new(FusionMode::OnlyCtrl);
        assert_eq!(
            f.step(&wps, &l, 1.0, [20.0, 0.0]),
            Control {
                throttle: 0.7,
                steer: 0.5,
                brake: 0.0
            }
        );
        // merge: throttle 0.5·0.7 + 0.5·0.75 = 0.725, steer 0.25, brake 0.
        let mut f = ControlFusion::new(FusionMode::Merge);
        let u = f.step(&wps, &l, 1.0, [20.0, 0.0]);
        assert!(
            (u.throttle - 0.725).abs() < 1e-6 && (u.steer - 0.25).abs() < 1e-6 && u.brake == 0.0
        );
        // Action 0 brakes: brake = max(1, 0) = 1.
        let mut f = ControlFusion::new(FusionMode::Merge);
        assert_eq!(f.step(&wps, &logits_for(0), 1.0, [20.0, 0.0]).brake, 1.0);
    }

    #[test]
    fn argmax_first_on_ties_and_skips_nan() {
        let mut l = [1.0; NUM_ACTIONS];
        assert_eq!(argmax_action(&l).0, 0);
        l[0] = f32::NAN;
        assert_eq!(argmax_action(&l).0, 1);
        assert!(serde_json::from_str::<FusionMode>("\"merge_ctrl_traj\"").is_ok());
    }
}
