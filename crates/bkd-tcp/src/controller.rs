//! TCP's trajectory controller: predicted waypoints → (throttle, steer,
//! brake) with two PID controllers, as upstream's `TCP.control_pid` and
//! `PIDController` (Bench2DriveZoo `tcp/admlp`, `TCP/model.py`; constants
//! from `TCP/config.py`). Stateful: each PID keeps a window of its last 40
//! errors.

use std::collections::VecDeque;

/// A vehicle control command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Control {
    /// Throttle in [0, 1].
    pub throttle: f32,
    /// Steer in [−1, 1], positive = right.
    pub steer: f32,
    /// Brake in [0, 1].
    pub brake: f32,
}

/// The reference's PID: `u = K_P·e + K_I·mean(window) + K_D·(e_t − e_{t−1})`.
///
/// The window starts full of `n` zeros (as the reference's
/// `deque([0]*n, maxlen=n)`), so the "integral" is the mean of the last `n`
/// errors with zeros before the first step, and the derivative of the first
/// step is `e_0 − 0`.
#[derive(Debug, Clone)]
pub struct Pid {
    /// Proportional gain.
    pub k_p: f64,
    /// Gain on the window mean.
    pub k_i: f64,
    /// Gain on the last difference.
    pub k_d: f64,
    window: VecDeque<f64>,
    n: usize,
}

impl Pid {
    /// A PID with gains and window length `n` (≥ 1).
    pub fn new(k_p: f64, k_i: f64, k_d: f64, n: usize) -> Self {
        let n = n.max(1);
        Pid {
            k_p,
            k_i,
            k_d,
            window: VecDeque::from(vec![0.0; n]),
            n,
        }
    }

    /// Pushes `error` and returns the control.
    pub fn step(&mut self, error: f64) -> f64 {
        if self.window.len() == self.n {
            self.window.pop_front();
        }
        self.window.push_back(error);
        let len = self.window.len();
        let (integral, derivative) = if len >= 2 {
            let mean = self.window.iter().sum::<f64>() / len as f64;
            (mean, self.window[len - 1] - self.window[len - 2])
        } else {
            (0.0, 0.0)
        };
        self.k_p * error + self.k_i * integral + self.k_d * derivative
    }

    /// Empties the history (a new route).
    pub fn reset(&mut self) {
        self.window = VecDeque::from(vec![0.0; self.n]);
    }
}

/// Constants of the controller; defaults are the reference's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Turn PID gains (K_P, K_I, K_D). Default (0.75, 0.75, 0.3).
    pub turn_k: [f64; 3],
    /// Turn PID window. Default 40.
    pub turn_n: usize,
    /// Speed PID gains. Default (5.0, 0.5, 1.0).
    pub speed_k: [f64; 3],
    /// Speed PID window. Default 40.
    pub speed_n: usize,
    /// Distance of the aim point, metres. Default 4.0.
    pub aim_dist: f64,
    /// Angle difference (units of 90°) above which the target is aimed at.
    /// Default 0.3.
    pub angle_thresh: f64,
    /// Target forward distance (m) below which that rule applies. Default 10.
    pub dist_thresh: f64,
    /// Brake when the desired speed (m/s) is below this. Default 0.4.
    pub brake_speed: f64,
    /// Brake when speed / desired speed exceeds this. Default 1.1.
    pub brake_ratio: f64,
    /// Clip of the speed error fed to the speed PID (m/s). Default 0.25.
    pub clip_delta: f64,
    /// Maximum throttle. Default 0.75.
    pub max_throttle: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            turn_k: [0.75, 0.75, 0.3],
            turn_n: 40,
            speed_k: [5.0, 0.5, 1.0],
            speed_n: 40,
            aim_dist: 4.0,
            angle_thresh: 0.3,
            dist_thresh: 10.0,
            brake_speed: 0.4,
            brake_ratio: 1.1,
            clip_delta: 0.25,
            max_throttle: 0.75,
        }
    }
}

/// What the controller computed besides the control (for logs and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerTrace {
    /// Desired speed, m/s: `Σ‖wp[i+1] − wp[i]‖ · 2 / (n − 1)`.
    pub desired_speed: f64,
    /// The steering angle fed to the turn PID (units of 90°).
    pub angle: f64,
    /// Whether the target point was aimed at instead of a waypoint.
    pub aimed_at_target: bool,
}

/// The trajectory controller: waypoints (ego frame, x forward, y right,
/// 0.5 s apart) + speed + target point → control.
#[derive(Debug, Clone)]
pub struct TrajectoryController {
    /// The constants.
    pub cfg: ControllerConfig,
    turn: Pid,
    speed: Pid,
}

/// `deg(π/2 − atan2(forward, right)) / 90`: 0 straight ahead, positive right.
fn angle_of(p: [f64; 2]) -> f64 {
    (std::f64::consts::FRAC_PI_2 - p[1].atan2(p[0])).to_degrees() / 90.0
}

impl TrajectoryController {
    /// A controller with fresh PIDs.
    pub fn new(cfg: ControllerConfig) -> Self {
        let [tp, ti, td] = cfg.turn_k;
        let [sp, si, sd] = cfg.speed_k;
        TrajectoryController {
            cfg,
            turn: Pid::new(tp, ti, td, cfg.turn_n),
            speed: Pid::new(sp, si, sd, cfg.speed_n),
        }
    }

    /// Resets both PIDs.
    pub fn reset(&mut self) {
        self.turn.reset();
        self.speed.reset();
    }

    /// One control step. `waypoints` (≥ 2) and `target` are (x forward,
    /// y right) in metres; `speed` in m/s.
    pub fn step(
        &mut self,
        waypoints: &[[f32; 2]],
        speed: f32,
        target: [f32; 2],
    ) -> (Control, ControllerTrace) {
        let c = self.cfg;
        // Swap to (right, forward).
        let wp: Vec<[f64; 2]> = waypoints
            .iter()
            .map(|w| [w[1] as f64, w[0] as f64])
            .collect();
        let target = [target[1] as f64, target[0] as f64];
        let norm = |p: [f64; 2]| p[0].hypot(p[1]);
        let pairs = wp.len().saturating_sub(1);
        let mut desired_speed = 0.0;
        let mut best_norm = 1e5;
        let mut aim = wp.first().copied().unwrap_or([0.0, 0.0]);
        for i in 0..pairs {
            let d = [wp[i + 1][0] - wp[i][0], wp[i + 1][1] - wp[i][1]];
            desired_speed += norm(d) * 2.0 / pairs as f64;
            let mid = norm([
                (wp[i + 1][0] + wp[i][0]) / 2.0,
                (wp[i + 1][1] + wp[i][1]) / 2.0,
            ]);
            if (c.aim_dist - best_norm).abs() > (c.aim_dist - mid).abs() {
                aim = wp[i];
                best_norm = mid;
            }
        }
        let last = if pairs >= 1 {
            let (a, b) = (wp[pairs - 1], wp[pairs]);
            [b[0] - a[0], b[1] - a[1]]
        } else {
            aim
        };
        let angle = angle_of(aim);
        let angle_last = angle_of(last);
        let angle_target = angle_of(target);
        let aimed_at_target = angle_target.abs() < angle.abs()
            || ((angle_target - angle_last).abs() > c.angle_thresh && target[1] < c.dist_thresh);
        let angle_final = if aimed_at_target { angle_target } else { angle };
        let steer = self.turn.step(angle_final).clamp(-1.0, 1.0);
        let speed = speed as f64;
        let brake = desired_speed < c.brake_speed || speed / desired_speed > c.brake_ratio;
        let delta = (desired_speed - speed).clamp(0.0, c.clip_delta);
        let throttle = self.speed.step(delta).clamp(0.0, c.max_throttle);
        let control = Control {
            throttle: if brake { 0.0 } else { throttle as f32 },
            steer: steer as f32,
            brake: if brake { 1.0 } else { 0.0 },
        };
        (
            control,
            ControllerTrace {
                desired_speed,
                angle: angle_final,
                aimed_at_target,
            },
        )
    }
}

impl Default for TrajectoryController {
    fn default() -> Self {
        Self::new(ControllerConfig::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn pid_window_is_mean_with_zero_prefill() {
        // K = (1, 1, 1), n = 4. Step e=2: window [0,0,0,2], mean 0.5, diff 2
        // → 2 + 0.5 + 2 = 4.5. Step e=2 again: [0,0,2,2], mean 1, diff 0 → 3.
        let mut p = Pid::new(1.0, 1.0, 1.0, 4);
        assert!(close(p.step(2.0), 4.5));
        assert!(close(p.step(2.0), 3.0));
        // Three more 2s: window [2,2,2,2]: 2 + 2 + 0 = 4 (old values fall out).
        p.step(2.0);
        p.step(2.0);
        assert!(close(p.step(2.0), 4.0));
    }

    #[test]
    fn straight_road() {
        // Waypoints 1 m apart straight ahead: (1,0) (2,0) (3,0) (4,0).
        // desired = 3 pairs · 1 m · 2 / 3 = 2.0 m/s. Angles are all 0; the
        // target (20, 0) too → steer = 0.75·0 + … = 0.
        // speed 1.0: no brake (1/2 = 0.5 ≤ 1.1, 2 ≥ 0.4);
        // delta = clip(2 − 1, 0, 0.25) = 0.25; window [0…0, 0.25] (40):
        // throttle = 5·0.25 + 0.5·0.25/40 + 1·0.25 = 1.503125 → clip 0.75.
        let mut c = TrajectoryController::default();
        let wps = [[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]];
        let (u, t) = c.step(&wps, 1.0, [20.0, 0.0]);
        assert!(close(t.desired_speed, 2.0));
        assert_eq!(
            u,
            Control {
                throttle: 0.75,
                steer: 0.0,
                brake: 0.0
            }
        );
        // At 1.9 m/s: delta = 0.1; window [0…, 0.25, 0.1]: mean 0.35/40 =
        // 0.00875; diff = −0.15 → 0.5 + 0.004375 − 0.15 = 0.354375.
        let (u, _) = c.step(&wps, 1.9, [20.0, 0.0]);
        assert!(close(u.throttle as f64, 0.354375), "{}", u.throttle);
    }

    #[test]
    fn right_turn() {
        // Waypoints (x fwd, y right): (2,0) (4,0.5) (5.5,2) (6.5,4).
        // Swapped (right, fwd): (0,2) (0.5,4) (2,5.5) (4,6.5).
        // Segment lengths: √(0.25+4)=2.06155, √(2.25+2.25)=2.12132,
        // √(4+1)=2.23607; desired = 2·6.41894/3 = 4.279294 m/s.
        // Midpoint norms: (0.25,3)→3.01040, (1.25,4.75)→4.91172,
        // (3,6)→6.70820. |4−3.0104| = 0.9896 < |4−4.9117| = 0.9117? No:
        // 0.9117 < 0.9896, so the aim is wp[1] = (0.5, 4):
        // angle = deg(π/2 − atan2(4, 0.5))/90 = deg(0.124355)/90 = 0.079166.
        // Target (30, 10) → swapped (10, 30): angle_target =
        // deg(π/2 − atan2(30,10))/90 = deg(0.321751)/90 = 0.204833 > angle,
        // and target forward 30 ≥ 10 → aim at the waypoint.
        // steer = 0.75·a + 0.75·a/40 + 0.3·a = 1.06875·a = 0.084609.
        // speed 4: 4/4.27929 = 0.93473 ≤ 1.1 → no brake;
        // delta = clip(0.27929, 0, 0.25) = 0.25 → throttle 0.75 (clipped).
        let mut c = TrajectoryController::default();
        let wps = [[2.0, 0.0], [4.0, 0.5], [5.5, 2.0], [6.5, 4.0]];
        let (u, t) = c.step(&wps, 4.0, [30.0, 10.0]);
        assert!(close(t.desired_speed, 4.279294), "{}", t.desired_speed);
        assert!(!t.aimed_at_target);
        assert!(close(t.angle, 0.079166), "{}", t.angle);
        assert!(close(u.steer as f64, 0.084609), "{}", u.steer);
        assert_eq!((u.throttle, u.brake), (0.75, 0.0));
    }

    #[test]
    fn stop() {
        // All waypoints within 5 cm: desired = 2·(0.02+0.02+0.01)/3 =
        // 0.03333 < 0.4 → brake 1, throttle 0. Aim: midpoints ≈ 0.01…0.045,
        // the last (≈0.045) nearest 4 → aim wp[2] = (0, 0.04) swapped,
        // angle 0. Target (0, −5) (left, beside): angle_target = deg(π/2 −
        // atan2(0, −5))/90 = deg(π/2 − π)/90 = −1.0; |−1| > 0 and the last
        // segment's angle is 0, |−1 − 0| > 0.3 with forward 0 < 10 → aim at
        // the target: steer = −1.06875 → clipped to −1.
        let mut c = TrajectoryController::default();
        let wps = [[0.0, 0.0], [0.02, 0.0], [0.04, 0.0], [0.05, 0.0]];
        let (u, t) = c.step(&wps, 3.0, [0.0, -5.0]);
        assert!(close(t.desired_speed, 0.1 / 3.0));
        assert!(t.aimed_at_target);
        assert_eq!(
            u,
            Control {
                throttle: 0.0,
                steer: -1.0,
                brake: 1.0
            }
        );
    }
}
