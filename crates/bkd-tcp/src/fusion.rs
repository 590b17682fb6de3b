//! Bench2Drive's TCP agent after the network: the fusion of TCP's two
//! branches into one control, then the agent's own limits
//! (`docs/models.md`, "Control: fusion and agent limits"). Upstream:
//! `team_code/tcp_b2d_agent.py` (`run_step`) of Bench2DriveZoo, branch
//! `tcp/admlp`.
//!
//! 1. Fusion ([`FusionMode`]), each component clipped to its range in every
//!    mode: steer to [−1, 1], throttle to [0, [`MAX_THROTTLE`] = 0.75],
//!    brake to [0, 1]:
//!    - `only_traj`: the trajectory controller on the predicted waypoints;
//!    - `only_ctrl`: the table action at the argmax of the control logits
//!      (the table's throttle 1.0 of action 25 becomes 0.75);
//!    - `merge`: `steer = clip(α·steer_traj + (1 − α)·steer_ctrl)`,
//!      `throttle = clip(α·throttle_traj + (1 − α)·throttle_ctrl)` with
//!      α = 0.5 the weight of the **trajectory** branch, and
//!      `brake = max(clip(brake_ctrl), clip(brake_traj))`.
//! 2. Agent limits ([`AgentLimits`], [`PostProcess::Bench2Drive`]): a speed
//!    threshold, a throttle cap, brake made binary; and zero control on the
//!    first frame, before the model or the PIDs run.
//!
//! Stateful: the trajectory controller's PIDs step on every non-warm-up
//! call in every mode (as the reference agent computes both branches each
//! frame), so switching modes mid-route does not start them from a stale
//! window.

use crate::Error;
use crate::actions::{ACTION_TABLE, Action, NUM_ACTIONS};
use crate::controller::{Control, ControllerConfig, TrajectoryController};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The throttle clip every fusion mode applies (`np.clip(throttle, 0,
/// 0.75)` in the agent).
pub const MAX_THROTTLE: f32 = 0.75;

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

impl FusionMode {
    /// The name `FromStr` and serde accept: `only_traj`, `only_ctrl`,
    /// `merge`.
    pub fn name(self) -> &'static str {
        match self {
            FusionMode::OnlyTraj => "only_traj",
            FusionMode::OnlyCtrl => "only_ctrl",
            FusionMode::Merge => "merge",
        }
    }
}

impl fmt::Display for FusionMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FusionMode {
    type Err = Error;

    /// `only_traj`, `only_ctrl`, `merge` (or upstream's `merge_ctrl_traj`).
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "only_traj" => Ok(FusionMode::OnlyTraj),
            "only_ctrl" => Ok(FusionMode::OnlyCtrl),
            "merge" | "merge_ctrl_traj" => Ok(FusionMode::Merge),
            _ => Err(Error::UnknownName {
                what: "fusion mode",
                name: s.to_string(),
                expected: "only_traj, only_ctrl or merge",
            }),
        }
    }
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

/// The control branch's table action, unclipped (what upstream's
/// `process_action` returns; throttle may be 1.0). A reverse entry keeps
/// its throttle and steer; the reverse flag itself is in
/// [`argmax_action`]'s `Action` (the agent never sets CARLA's reverse).
pub fn ctrl_control(logits: &[f32; NUM_ACTIONS]) -> Control {
    let a = argmax_action(logits).1;
    Control {
        throttle: a.throttle,
        steer: a.steer,
        brake: a.brake,
    }
}

/// Clips each component to the range every fusion mode applies: steer to
/// [−1, 1], throttle to [0, [`MAX_THROTTLE`]], brake to [0, 1]. NaN stays
/// NaN (as `np.clip`).
pub fn clip_control(c: Control) -> Control {
    Control {
        throttle: c.throttle.clamp(0.0, MAX_THROTTLE),
        steer: c.steer.clamp(-1.0, 1.0),
        brake: c.brake.clamp(0.0, 1.0),
    }
}

/// Fuses the trajectory controller's control `traj` and the control
/// branch's `ctrl` (both unclipped) by `mode`; α weights the trajectory
/// branch in `merge`. The result is clipped ([`clip_control`]).
pub fn fuse(mode: FusionMode, alpha: f32, traj: Control, ctrl: Control) -> Control {
    match mode {
        FusionMode::OnlyTraj => clip_control(traj),
        FusionMode::OnlyCtrl => clip_control(ctrl),
        FusionMode::Merge => {
            let mixed = Control {
                throttle: alpha * traj.throttle + (1.0 - alpha) * ctrl.throttle,
                steer: alpha * traj.steer + (1.0 - alpha) * ctrl.steer,
                brake: 0.0,
            };
            Control {
                brake: clip_control(ctrl).brake.max(clip_control(traj).brake),
                ..clip_control(mixed)
            }
        }
    }
}

/// The Bench2Drive TCP agent's limits after fusion (`run_step` in
/// `tcp_b2d_agent.py`), applied in this order to the fused control at
/// speed `v` (m/s, the speedometer, as fed to the controller):
///
/// 1. `threshold = turn_speed` (1.0 m/s) if `|steer| > turn_steer` (0.07),
///    else `straight_speed` (1.5 m/s);
/// 2. `throttle = clip(throttle, 0, fast_throttle)` (0.05) if
///    `v > threshold`, else `clip(throttle, 0, slow_throttle)` (0.5);
/// 3. `brake > 0` → `brake = 1`;
/// 4. `brake > 0.5` → `throttle = 0`.
///
/// Steer is unchanged. Besides, the agent returns zero control for its
/// first `warmup_frames` frames (1: upstream's `step < seq_len` with
/// `seq_len = 1`) without running the model or the PIDs; that part is
/// stateful and lives in [`ControlFusion`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentLimits {
    /// |steer| above which the vehicle counts as turning. Default 0.07.
    pub turn_steer: f32,
    /// Speed threshold while turning, m/s. Default 1.0.
    pub turn_speed: f32,
    /// Speed threshold otherwise, m/s. Default 1.5.
    pub straight_speed: f32,
    /// Throttle cap above the threshold. Default 0.05.
    pub fast_throttle: f32,
    /// Throttle cap at or below the threshold. Default 0.5.
    pub slow_throttle: f32,
    /// Frames at the start of a route that get zero control. Default 1.
    pub warmup_frames: u32,
}

impl AgentLimits {
    /// Upstream's constants.
    pub const BENCH2DRIVE: AgentLimits = AgentLimits {
        turn_steer: 0.07,
        turn_speed: 1.0,
        straight_speed: 1.5,
        fast_throttle: 0.05,
        slow_throttle: 0.5,
        warmup_frames: 1,
    };

    /// Steps 1–4 above on a fused control at speed `speed_mps` (no warm-up:
    /// see [`ControlFusion::step`]).
    pub fn apply(&self, control: Control, speed_mps: f32) -> Control {
        let threshold = if control.steer.abs() > self.turn_steer {
            self.turn_speed
        } else {
            self.straight_speed
        };
        let cap = if speed_mps > threshold {
            self.fast_throttle
        } else {
            self.slow_throttle
        };
        let mut c = control;
        c.throttle = c.throttle.clamp(0.0, cap);
        if c.brake > 0.0 {
            c.brake = 1.0;
        }
        if c.brake > 0.5 {
            c.throttle = 0.0;
        }
        c
    }
}

impl Default for AgentLimits {
    fn default() -> Self {
        Self::BENCH2DRIVE
    }
}

/// What happens after fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PostProcess {
    /// Nothing: the clipped fusion is the control, from the first frame.
    None,
    /// The Bench2Drive agent's limits and warm-up ([`AgentLimits`]).
    Bench2Drive(AgentLimits),
}

impl PostProcess {
    /// The Bench2Drive agent with upstream's constants.
    pub const BENCH2DRIVE: PostProcess = PostProcess::Bench2Drive(AgentLimits::BENCH2DRIVE);

    /// The name `FromStr` accepts: `none` or `bench2drive` (the latter with
    /// upstream's constants).
    pub fn name(&self) -> &'static str {
        match self {
            PostProcess::None => "none",
            PostProcess::Bench2Drive(_) => "bench2drive",
        }
    }

    fn warmup_frames(&self) -> u64 {
        match self {
            PostProcess::None => 0,
            PostProcess::Bench2Drive(l) => l.warmup_frames as u64,
        }
    }
}

impl Default for PostProcess {
    /// The reference agent: [`PostProcess::BENCH2DRIVE`].
    fn default() -> Self {
        Self::BENCH2DRIVE
    }
}

impl fmt::Display for PostProcess {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PostProcess {
    type Err = Error;

    /// `none` or `bench2drive`.
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "none" => Ok(PostProcess::None),
            "bench2drive" => Ok(PostProcess::BENCH2DRIVE),
            _ => Err(Error::UnknownName {
                what: "post-process",
                name: s.to_string(),
                expected: "none or bench2drive",
            }),
        }
    }
}

/// Fuses the two TCP branches into one control per frame, then applies the
/// post-process. One instance per route ([`ControlFusion::reset`] between
/// routes).
#[derive(Debug, Clone)]
pub struct ControlFusion {
    /// The mode.
    pub mode: FusionMode,
    /// Weight of the **trajectory** branch in `merge`. Default 0.5.
    pub alpha: f32,
    /// After fusion. Default [`PostProcess::BENCH2DRIVE`].
    pub post: PostProcess,
    controller: TrajectoryController,
    frame: u64,
}

impl ControlFusion {
    /// The reference agent: `mode`, α = 0.5, the reference controller
    /// constants and [`PostProcess::BENCH2DRIVE`] (limits and a zero first
    /// frame).
    pub fn new(mode: FusionMode) -> Self {
        Self::with_post(mode, PostProcess::BENCH2DRIVE)
    }

    /// `mode` with α = 0.5, the reference controller and `post`.
    pub fn with_post(mode: FusionMode, post: PostProcess) -> Self {
        Self::with_config(mode, 0.5, ControllerConfig::default(), post)
    }

    /// A fusion with explicit α (weight of the trajectory branch),
    /// controller constants and post-process.
    pub fn with_config(
        mode: FusionMode,
        alpha: f32,
        cfg: ControllerConfig,
        post: PostProcess,
    ) -> Self {
        ControlFusion {
            mode,
            alpha,
            post,
            controller: TrajectoryController::new(cfg),
            frame: 0,
        }
    }

    /// Resets the controller's PIDs and the frame count (a new route).
    pub fn reset(&mut self) {
        self.controller.reset();
        self.frame = 0;
    }

    /// Frames stepped since the last reset (warm-up frames included).
    pub fn frame(&self) -> u64 {
        self.frame
    }

    /// Whether the next [`ControlFusion::step`] is a warm-up frame: it
    /// returns zero control without looking at its arguments, so a caller
    /// may skip the model pass (as the reference agent does) and use
    /// [`ControlFusion::warmup_step`].
    pub fn in_warmup(&self) -> bool {
        self.frame < self.post.warmup_frames()
    }

    /// Counts a warm-up frame and returns zero control, or `None` (and
    /// counts nothing) when the next frame is not a warm-up frame.
    pub fn warmup_step(&mut self) -> Option<Control> {
        if self.in_warmup() {
            self.frame += 1;
            Some(Control::default())
        } else {
            None
        }
    }

    /// One frame: predicted waypoints (x forward, y right, metres), current
    /// action logits, speed (m/s), target point (metres) → control. On a
    /// warm-up frame: zero control, the PIDs untouched. Otherwise the
    /// trajectory controller steps, the branches are fused ([`fuse`]) and
    /// the post-process applied.
    pub fn step(
        &mut self,
        waypoints: &[[f32; 2]],
        action_logits: &[f32; NUM_ACTIONS],
        speed: f32,
        target: [f32; 2],
    ) -> Control {
        if let Some(c) = self.warmup_step() {
            return c;
        }
        self.frame += 1;
        let traj = self.controller.step(waypoints, speed, target).0;
        let ctrl = ctrl_control(action_logits);
        let fused = fuse(self.mode, self.alpha, traj, ctrl);
        match self.post {
            PostProcess::None => fused,
            PostProcess::Bench2Drive(limits) => limits.apply(fused, speed),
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

    fn c(throttle: f32, steer: f32, brake: f32) -> Control {
        Control {
            throttle,
            steer,
            brake,
        }
    }

    fn close(a: Control, b: Control) -> bool {
        (a.throttle - b.throttle).abs() < 1e-6
            && (a.steer - b.steer).abs() < 1e-6
            && (a.brake - b.brake).abs() < 1e-6
    }

    const WPS: [[f32; 2]; 4] = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]];

    #[test]
    fn modes_without_post_process() {
        // Straight waypoints at 1 m/s: traj = (0.75, 0, 0) (see the
        // controller's straight-road test). Action 9 = (0.7, 0.5, 0).
        let l = logits_for(9);
        let mut f = ControlFusion::with_post(FusionMode::OnlyTraj, PostProcess::None);
        assert_eq!(f.step(&WPS, &l, 1.0, [20.0, 0.0]), c(0.75, 0.0, 0.0));
        let mut f = ControlFusion::with_post(FusionMode::OnlyCtrl, PostProcess::None);
        assert_eq!(f.step(&WPS, &l, 1.0, [20.0, 0.0]), c(0.7, 0.5, 0.0));
        // merge: throttle 0.5·0.75 + 0.5·0.7 = 0.725, steer 0.25, brake 0.
        let mut f = ControlFusion::with_post(FusionMode::Merge, PostProcess::None);
        let u = f.step(&WPS, &l, 1.0, [20.0, 0.0]);
        assert!(close(u, c(0.725, 0.25, 0.0)), "{u:?}");
        // Action 0 brakes: brake = max(1, 0) = 1.
        let mut f = ControlFusion::with_post(FusionMode::Merge, PostProcess::None);
        assert_eq!(f.step(&WPS, &logits_for(0), 1.0, [20.0, 0.0]).brake, 1.0);
    }

    #[test]
    fn only_ctrl_clips_the_tables_full_throttle() {
        // Action 25 = (throttle 1.0, steer 0, brake 0) → throttle 0.75.
        assert_eq!(ctrl_control(&logits_for(25)).throttle, 1.0);
        let mut f = ControlFusion::with_post(FusionMode::OnlyCtrl, PostProcess::None);
        assert_eq!(
            f.step(&WPS, &logits_for(25), 1.0, [20.0, 0.0]),
            c(0.75, 0.0, 0.0)
        );
        assert_eq!(
            fuse(
                FusionMode::OnlyCtrl,
                0.5,
                c(0.0, 0.0, 0.0),
                c(1.0, -1.4, 2.0)
            ),
            c(0.75, -1.0, 1.0)
        );
        assert_eq!(
            fuse(
                FusionMode::OnlyTraj,
                0.5,
                c(0.9, 1.3, -0.5),
                c(0.0, 0.0, 0.0)
            ),
            c(0.75, 1.0, 0.0)
        );
    }

    #[test]
    fn merge_weights_the_trajectory_by_alpha_and_clips() {
        // α = 0.8, traj = (0.75, 0.2, 0), ctrl = action 25 = (1.0, 0, 0):
        // throttle = 0.8·0.75 + 0.2·1.0 = 0.8 → clipped to 0.75;
        // steer = 0.8·0.2 + 0.2·0 = 0.16; brake = max(0, 0) = 0.
        let traj = c(0.75, 0.2, 0.0);
        let ctrl = ctrl_control(&logits_for(25));
        assert!(close(
            fuse(FusionMode::Merge, 0.8, traj, ctrl),
            c(0.75, 0.16, 0.0)
        ));
        // α = 0.25, traj = (0.4, −0.8, 0), ctrl = action 20 = (0.3, 0.7, 0):
        // throttle = 0.25·0.4 + 0.75·0.3 = 0.325;
        // steer = 0.25·(−0.8) + 0.75·0.7 = 0.325.
        let u = fuse(
            FusionMode::Merge,
            0.25,
            c(0.4, -0.8, 0.0),
            ctrl_control(&logits_for(20)),
        );
        assert!(close(u, c(0.325, 0.325, 0.0)), "{u:?}");
        // Steer clipped after mixing: α = 0.5, steers 1.0 and 1.0 → 1.0;
        // an out-of-range traj steer 3 with ctrl 1 → 2 → 1. Brake clipped
        // before the max: traj 0, ctrl 0 → 0; traj 1 (braking) → 1.
        let u = fuse(FusionMode::Merge, 0.5, c(0.0, 3.0, 1.0), c(0.0, 1.0, 0.0));
        assert_eq!(u, c(0.0, 1.0, 1.0));
        // Through ControlFusion: straight traj (0.75, 0, 0), action 25,
        // α = 0.8 → throttle clip(0.8) = 0.75 (no post-process).
        let mut f = ControlFusion::with_config(
            FusionMode::Merge,
            0.8,
            ControllerConfig::default(),
            PostProcess::None,
        );
        assert_eq!(
            f.step(&WPS, &logits_for(25), 1.0, [20.0, 0.0]),
            c(0.75, 0.0, 0.0)
        );
    }

    #[test]
    fn agent_limits_hand_worked() {
        let l = AgentLimits::BENCH2DRIVE;
        // Straight (|steer| 0.05 ≤ 0.07): threshold 1.5. At 1.5 m/s (not
        // above): cap 0.5; at 1.6: cap 0.05.
        assert_eq!(l.apply(c(0.75, 0.05, 0.0), 1.5), c(0.5, 0.05, 0.0));
        assert_eq!(l.apply(c(0.75, 0.05, 0.0), 1.6), c(0.05, 0.05, 0.0));
        assert_eq!(l.apply(c(0.3, 0.05, 0.0), 1.0), c(0.3, 0.05, 0.0));
        // Turning (|steer| 0.1 > 0.07): threshold 1.0. At 1.2 m/s: cap 0.05.
        assert_eq!(l.apply(c(0.75, -0.1, 0.0), 1.2), c(0.05, -0.1, 0.0));
        assert_eq!(l.apply(c(0.75, -0.1, 0.0), 1.0), c(0.5, -0.1, 0.0));
        // |steer| exactly 0.07 is not turning: at 1.2 m/s the cap is 0.5.
        assert_eq!(l.apply(c(0.75, 0.07, 0.0), 1.2), c(0.5, 0.07, 0.0));
        // Any brake → 1 and then throttle 0 (brake 0.3 > 0 → 1 > 0.5).
        assert_eq!(l.apply(c(0.4, 0.0, 0.3), 0.0), c(0.0, 0.0, 1.0));
        assert_eq!(l.apply(c(0.4, 0.0, 1.0), 0.0), c(0.0, 0.0, 1.0));
    }

    #[test]
    fn first_frame_is_zero_and_does_not_step_the_pids() {
        // With the reference agent the first frame is zero whatever the
        // inputs; the second frame equals the first frame of a fusion
        // without warm-up (the PIDs were not stepped), then limited:
        // only_traj straight at 1 m/s → (0.75, 0, 0) → cap 0.5 (1 ≤ 1.5).
        let mut f = ControlFusion::new(FusionMode::OnlyTraj);
        assert!(f.in_warmup());
        assert_eq!(
            f.step(&WPS, &logits_for(25), 1.0, [20.0, 0.0]),
            Control::default()
        );
        assert!(!f.in_warmup());
        assert_eq!(f.frame(), 1);
        let mut raw = ControlFusion::with_post(FusionMode::OnlyTraj, PostProcess::None);
        let want =
            AgentLimits::BENCH2DRIVE.apply(raw.step(&WPS, &logits_for(25), 1.0, [20.0, 0.0]), 1.0);
        assert_eq!(want, c(0.5, 0.0, 0.0));
        assert_eq!(f.step(&WPS, &logits_for(25), 1.0, [20.0, 0.0]), want);
        // The third frames agree too (same PID history).
        let want =
            AgentLimits::BENCH2DRIVE.apply(raw.step(&WPS, &logits_for(25), 1.9, [20.0, 0.0]), 1.9);
        assert_eq!(f.step(&WPS, &logits_for(25), 1.9, [20.0, 0.0]), want);
        // reset → warm-up again; warmup_step counts it without inputs.
        f.reset();
        assert_eq!(f.warmup_step(), Some(Control::default()));
        assert_eq!(f.warmup_step(), None);
        assert_eq!(f.frame(), 1);
        // No post-process: no warm-up.
        let f = ControlFusion::with_post(FusionMode::Merge, PostProcess::None);
        assert!(!f.in_warmup());
    }

    #[test]
    fn names_parse() {
        for m in [
            FusionMode::OnlyTraj,
            FusionMode::OnlyCtrl,
            FusionMode::Merge,
        ] {
            assert_eq!(m.name().parse::<FusionMode>().unwrap(), m);
            let j = serde_json::to_string(&m).unwrap();
            assert_eq!(j, format!("\"{}\"", m.name()));
            assert_eq!(serde_json::from_str::<FusionMode>(&j).unwrap(), m);
        }
        assert_eq!(
            "merge_ctrl_traj".parse::<FusionMode>().unwrap(),
            FusionMode::Merge
        );
        assert!(serde_json::from_str::<FusionMode>("\"merge_ctrl_traj\"").is_ok());
        let e = "fast".parse::<FusionMode>().unwrap_err().to_string();
        assert!(
            e.contains("'fast'") && e.contains("only_traj, only_ctrl or merge"),
            "{e}"
        );
        assert_eq!("none".parse::<PostProcess>().unwrap(), PostProcess::None);
        assert_eq!(
            "bench2drive".parse::<PostProcess>().unwrap(),
            PostProcess::BENCH2DRIVE
        );
        assert!("carla".parse::<PostProcess>().is_err());
        let j = serde_json::to_string(&PostProcess::BENCH2DRIVE).unwrap();
        assert_eq!(
            serde_json::from_str::<PostProcess>(&j).unwrap(),
            PostProcess::BENCH2DRIVE
        );
    }

    #[test]
    fn argmax_first_on_ties_and_skips_nan() {
        let mut l = [1.0; NUM_ACTIONS];
        assert_eq!(argmax_action(&l).0, 0);
        l[0] = f32::NAN;
        assert_eq!(argmax_action(&l).0, 1);
    }
}
