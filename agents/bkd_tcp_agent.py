#!/usr/bin/env python3
"""Bench2Drive leaderboard agent for a folder written by `bkd export`
(model.pt + config.json; docs/carla.md).

Two layers:

* `BkdTcpPolicy` — the per-frame path, no CARLA needed: the training
  image preprocessing (crop front_left [0,1400), front [200,1400),
  front_right [200,1600) columns of 1600-px cameras, join, bilinear resize
  to the model size, truncation to u8, ImageNet normalisation;
  docs/data.md), the 9-d state, the TorchScript forward, and the control
  after it: the trajectory controller, the fusion and Bench2Drive's agent
  limits, mirroring crates/bkd-tcp/src/controller.rs and fusion.rs
  (constants from config.json).
* `BkdTcpAgent` — the leaderboard `AutonomousAgent` (defined only when the
  leaderboard and carla import): Bench2Drive's three front cameras
  (1600×900, fov 70), IMU, GNSS and speedometer, GNSS → map position and
  the route planner of Bench2DriveZoo's team_code (`team_code/planner.py`,
  RoutePlanner(4.0, 50.0)) for the target point and command, as upstream's
  `team_code/tcp_b2d_agent.py` (branch tcp/admlp).

`TEAM_CONFIG` is the exported folder; `BKD_AGENT_DEVICE` overrides the
device model.pt runs on (default: the one it was traced on, config.json's
`torchscript.device`). `PLANNER_TYPE` (only_traj, only_ctrl,
merge_ctrl_traj), when set, overrides config.json's fusion mode, as the
leaderboard scripts set it for TCP agents.
"""
import json
import math
import os
from collections import deque

import torch
import torch.nn.functional as F

try:  # The CARLA side; the per-frame path works without it.
    import carla
    from leaderboard.autoagents import autonomous_agent
    _AgentBase = autonomous_agent.AutonomousAgent
except ImportError:  # pragma: no cover - exercised only outside CARLA
    carla = None
    autonomous_agent = None
    _AgentBase = object

EARTH_RADIUS_EQUA = 6378137.0
_MODES = {"only_traj": "only_traj", "only_ctrl": "only_ctrl",
          "merge": "merge", "merge_ctrl_traj": "merge"}


# ------------------------------------------------------------ controller
class Pid:
    """u = K_P·e + K_I·mean(window) + K_D·(e_t − e_{t−1}); the window starts
    as n zeros (controller.rs `Pid`)."""

    def __init__(self, k, n):
        self.k_p, self.k_i, self.k_d = k
        self.n = max(int(n), 1)
        self.reset()

    def reset(self):
        self.window = deque([0.0] * self.n, maxlen=self.n)

    def step(self, error):
        self.window.append(error)
        if len(self.window) >= 2:
            integral = sum(self.window) / len(self.window)
            derivative = self.window[-1] - self.window[-2]
        else:
            integral = derivative = 0.0
        return self.k_p * error + self.k_i * integral + self.k_d * derivative


def _angle_of(p):
    """deg(π/2 − atan2(forward, right)) / 90 for p = (right, forward)."""
    return math.degrees(math.pi / 2 - math.atan2(p[1], p[0])) / 90.0


def _clamp(v, lo, hi):
    return min(max(v, lo), hi)


class TrajectoryController:
    """Waypoints (x forward, y right, m, 0.5 s apart) + speed (m/s) +
    target point → (throttle, steer, brake) (controller.rs)."""

    def __init__(self, c):
        self.c = c
        self.turn = Pid(c["turn_k"], c["turn_n"])
        self.speed = Pid(c["speed_k"], c["speed_n"])

    def reset(self):
        self.turn.reset()
        self.speed.reset()

    def step(self, waypoints, speed, target):
        c = self.c
        wp = [(float(w[1]), float(w[0])) for w in waypoints]  # (right, forward)
        target = (float(target[1]), float(target[0]))
        pairs = max(len(wp) - 1, 0)
        desired = 0.0
        best = 1e5
        aim = wp[0] if wp else (0.0, 0.0)
        for i in range(pairs):
            d = (wp[i + 1][0] - wp[i][0], wp[i + 1][1] - wp[i][1])
            desired += math.hypot(*d) * 2.0 / pairs
            mid = math.hypot((wp[i + 1][0] + wp[i][0]) / 2.0, (wp[i + 1][1] + wp[i][1]) / 2.0)
            if abs(c["aim_dist"] - best) > abs(c["aim_dist"] - mid):
                aim = wp[i]
                best = mid
        if pairs >= 1:
            a, b = wp[pairs - 1], wp[pairs]
            last = (b[0] - a[0], b[1] - a[1])
        else:
            last = aim
        angle, angle_last, angle_target = _angle_of(aim), _angle_of(last), _angle_of(target)
        aimed = abs(angle_target) < abs(angle) or (
            abs(angle_target - angle_last) > c["angle_thresh"] and target[1] < c["dist_thresh"])
        steer = _clamp(self.turn.step(angle_target if aimed else angle), -1.0, 1.0)
        speed = float(speed)
        # speed / 0 is inf (or NaN at 0/0) in Rust; NaN compares false.
        ratio = speed / desired if desired != 0 else (math.inf if speed > 0 else math.nan)
        brake = desired < c["brake_speed"] or ratio > c["brake_ratio"]
        delta = _clamp(desired - speed, 0.0, c["clip_delta"])
        throttle = _clamp(self.speed.step(delta), 0.0, c["max_throttle"])
        return (0.0 if brake else throttle, steer, 1.0 if brake else 0.0)


# ---------------------------------------------------------------- fusion
MAX_THROTTLE = 0.75


def _clip(t, s, b):
    return _clamp(t, 0.0, MAX_THROTTLE), _clamp(s, -1.0, 1.0), _clamp(b, 0.0, 1.0)


def argmax_action(logits):
    """Index of the largest logit, the first on ties, NaN never wins."""
    best = 0
    for i, v in enumerate(logits):
        if v > logits[best] or (math.isnan(logits[best]) and not math.isnan(v)):
            best = i
    return best


def fuse(mode, alpha, traj, ctrl):
    """(throttle, steer, brake) of both branches → the clipped fusion."""
    if mode == "only_traj":
        return _clip(*traj)
    if mode == "only_ctrl":
        return _clip(*ctrl)
    t, s, _ = _clip(alpha * traj[0] + (1 - alpha) * ctrl[0],
                    alpha * traj[1] + (1 - alpha) * ctrl[1], 0.0)
    return t, s, max(_clip(*ctrl)[2], _clip(*traj)[2])


def apply_limits(lim, control, speed):
    """Bench2Drive's agent limits after fusion (fusion.rs `AgentLimits`)."""
    t, s, b = control
    threshold = lim["turn_speed"] if abs(s) > lim["turn_steer"] else lim["straight_speed"]
    cap = lim["fast_throttle"] if speed > threshold else lim["slow_throttle"]
    t = _clamp(t, 0.0, cap)
    if b > 0.0:
        b = 1.0
    if b > 0.5:
        t = 0.0
    return t, s, b


# ---------------------------------------------------------------- policy
def crop_columns(width, crops_1600):
    """The 1600-px crops scaled to a camera `width` (rounded half up)."""
    s = lambda c: int(math.floor(c * width / 1600.0 + 0.5))  # noqa: E731
    return [(s(a), s(b)) for a, b in crops_1600]


def ego_target(pos, compass, point):
    """A world point (CARLA x, y, m) in the ego frame (x forward, y right,
    m) of an ego at `pos` with IMU compass `compass` (rad; CARLA's compass
    is yaw + π/2, as the data's `theta`): ψ = compass − π/2,
    (cos ψ·dx + sin ψ·dy, −sin ψ·dx + cos ψ·dy) (docs/data.md, "The ego frame")."""
    theta = compass - math.pi / 2
    dx, dy = point[0] - pos[0], point[1] - pos[1]
    return (math.cos(theta) * dx + math.sin(theta) * dy,
            -math.sin(theta) * dx + math.cos(theta) * dy)


class BkdTcpPolicy:
    """The exported model and the control after it, one frame at a time."""

    def __init__(self, folder, device=None, fusion=None):
        """`device`: where model.pt runs (default: the one it was traced
        on, config.json's torchscript.device)."""
        with open(os.path.join(folder, "config.json")) as f:
            self.cfg = json.load(f)
        if self.cfg.get("format") != "bkd-export/1":
            raise ValueError(f"{folder}/config.json: format {self.cfg.get('format')!r}, "
                             "expected 'bkd-export/1'")
        if not self.cfg.get("torchscript"):
            raise ValueError(f"{folder}: no model.pt (exported with --no-torchscript)")
        self.device = torch.device(device or self.cfg["torchscript"].get("device", "cpu"))
        self.module = torch.jit.load(os.path.join(folder, "model.pt"), map_location=self.device).eval()
        self.outputs = self.cfg["outputs"]
        img = self.cfg["image"]
        self.size = (img["height"], img["width"])
        self.crops = img["crop_columns_1600"]
        n = self.cfg["normalisation"]
        self.mean = torch.tensor(n["mean"], device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(n["std"], device=self.device).view(1, 3, 1, 1)
        mode = fusion or self.cfg["fusion"]["mode"]
        if mode not in _MODES:
            raise ValueError(f"fusion mode {mode!r}: use only_traj, only_ctrl or merge")
        self.mode = _MODES[mode]
        self.alpha = self.cfg["fusion"]["alpha"]
        post = self.cfg["post_process"]
        self.limits = post["limits"] if post["name"] == "bench2drive" else None
        self.warmup = self.limits["warmup_frames"] if self.limits else 0
        self.actions = self.cfg["action_table"]
        self.controller = TrajectoryController(self.cfg["controller"])
        self.frame = 0
        self.last = {}

    def reset(self):
        self.controller.reset()
        self.frame = 0

    def preprocess(self, front_left, front, front_right):
        """Three H×W×3 uint8 RGB camera images (numpy or torch) → the
        1×3×h×w ImageNet-normalised model input."""
        parts = []
        for im, (a, b) in zip((front_left, front, front_right),
                              crop_columns(front.shape[1], self.crops)):
            im = torch.as_tensor(im)
            parts.append(im[:, a:b, :3])
        joined = torch.cat(parts, 1).permute(2, 0, 1).unsqueeze(0).float()
        x = F.interpolate(joined, size=self.size, mode="bilinear", align_corners=False)
        x = x.to(torch.uint8).float().to(self.device) / 255.0
        return (x - self.mean) / self.std

    @staticmethod
    def state_vector(speed, target, command):
        """[speed/12, target_x, target_y, one-hot(command − 1)]; VOID → 4."""
        c = 4 if command < 0 else int(command)
        if not 1 <= c <= 6:
            raise ValueError(f"command {command}: not a CARLA RoadOption 1..6 (or VOID)")
        s = [0.0] * 9
        s[0], s[1], s[2] = speed / 12.0, float(target[0]), float(target[1])
        s[2 + c] = 1.0
        return s

    def in_warmup(self):
        return self.frame < self.warmup

    @torch.no_grad()
    def step(self, image, speed, target, command):
        """One frame: the model input from `preprocess`, speed (m/s), the
        ego-frame target point (m, x forward, y right), the RoadOption
        command → (throttle, steer, brake). Warm-up frames return zeros
        without running the model or the PIDs."""
        if self.in_warmup():
            self.frame += 1
            return 0.0, 0.0, 0.0
        self.frame += 1
        state = torch.tensor([self.state_vector(speed, target, command)], device=self.device)
        tp = state[:, 1:3].clone()
        out = dict(zip(self.outputs, self.module(image, state, tp)))
        wp = out["pred_wp"][0].float().cpu().tolist()
        logits = out["action_index"][0].float().cpu().tolist()
        traj = self.controller.step(wp, speed, target)
        a = self.actions[argmax_action(logits)]
        fused = fuse(self.mode, self.alpha, traj, (a[0], a[1], a[2]))
        self.last = {"pred_wp": wp, "traj": traj, "ctrl": tuple(a[:3]), "fused": fused}
        return apply_limits(self.limits, fused, speed) if self.limits else fused


# ----------------------------------------------------------------- agent
def get_entry_point():
    return "BkdTcpAgent"


class BkdTcpAgent(_AgentBase):
    """Bench2Drive SENSORS-track agent around `BkdTcpPolicy`."""

    def setup(self, path_to_conf_file):
        if autonomous_agent is None:
            raise RuntimeError("BkdTcpAgent needs CARLA's leaderboard on PYTHONPATH")
        self.track = autonomous_agent.Track.SENSORS
        # Bench2Drive passes "config+save_name" when IS_BENCH2DRIVE is set.
        folder = path_to_conf_file.split("+")[0]
        # model.pt runs on the device it was traced on (bkd export: the
        # CPU; scripts/export_torchscript.py --device cuda for a CUDA one).
        self.policy = BkdTcpPolicy(folder, os.environ.get("BKD_AGENT_DEVICE"),
                                   os.environ.get("PLANNER_TYPE") or None)
        self.initialized = False

    def _init(self):
        from scipy.optimize import fsolve
        from team_code.planner import RoutePlanner
        locx = self._global_plan_world_coord[0][0].location.x
        locy = self._global_plan_world_coord[0][0].location.y
        lon, lat = self._global_plan[0][0]["lon"], self._global_plan[0][0]["lat"]
        E = EARTH_RADIUS_EQUA

        def equations(v):  # the map's reference latitude/longitude
            x, y = v
            return [lon * math.cos(x * math.pi / 180) - (locx * x * 180) / (math.pi * E)
                    - math.cos(x * math.pi / 180) * y,
                    math.log(math.tan((lat + 90) * math.pi / 360)) * E * math.cos(x * math.pi / 180)
                    + locy - math.cos(x * math.pi / 180) * E * math.log(math.tan((90 + x) * math.pi / 360))]

        self.lat_ref, self.lon_ref = fsolve(equations, [0, 0])
        self._route_planner = RoutePlanner(4.0, 50.0, lat_ref=self.lat_ref, lon_ref=self.lon_ref)
        self._route_planner.set_route(self._global_plan, True)
        self.policy.reset()
        self.initialized = True

    def sensors(self):
        cam = lambda x, y, yaw, i: {  # noqa: E731
            "type": "sensor.camera.rgb", "x": x, "y": y, "z": 1.60,
            "roll": 0.0, "pitch": 0.0, "yaw": yaw, "width": 1600, "height": 900,
            "fov": 70, "id": i}
        return [
            cam(0.80, 0.0, 0.0, "CAM_FRONT"),
            cam(0.27, -0.55, -55.0, "CAM_FRONT_LEFT"),
            cam(0.27, 0.55, 55.0, "CAM_FRONT_RIGHT"),
            {"type": "sensor.other.imu", "x": -1.4, "y": 0.0, "z": 0.0, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "sensor_tick": 0.05, "id": "IMU"},
            {"type": "sensor.other.gnss", "x": -1.4, "y": 0.0, "z": 0.0, "roll": 0.0,
             "pitch": 0.0, "yaw": 0.0, "sensor_tick": 0.01, "id": "GPS"},
            {"type": "sensor.speedometer", "reading_frequency": 20, "id": "SPEED"},
        ]

    def _gps_to_location(self, gps):
        lat, lon = gps
        scale = math.cos(self.lat_ref * math.pi / 180.0)
        my = math.log(math.tan((lat + 90) * math.pi / 360.0)) * (EARTH_RADIUS_EQUA * scale)
        mx = (lon * (math.pi * EARTH_RADIUS_EQUA * scale)) / 180.0
        y = scale * EARTH_RADIUS_EQUA * math.log(math.tan((90.0 + self.lat_ref) * math.pi / 360.0)) - my
        x = mx - scale * self.lon_ref * math.pi * EARTH_RADIUS_EQUA / 180.0
        return x, y

    @staticmethod
    def _rgb(input_data, key):
        """BGRA camera → RGB after a JPEG round trip at quality 20, as the
        dataset's images (and upstream's agent) are."""
        import cv2
        im = input_data[key][1][:, :, :3]
        _, buf = cv2.imencode(".jpg", im, [int(cv2.IMWRITE_JPEG_QUALITY), 20])
        return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def run_step(self, input_data, timestamp):
        if not self.initialized:
            self._init()
        gps = input_data["GPS"][1][:2]
        speed = float(input_data["SPEED"][1]["speed"])
        compass = input_data["IMU"][1][-1]
        if math.isnan(compass):  # the compass can be NaN for a few frames
            compass = 0.0
        pos = self._gps_to_location(gps)
        next_wp, next_cmd = self._route_planner.run_step(pos)
        target = ego_target(pos, compass, next_wp)
        control = carla.VehicleControl()
        if self.policy.in_warmup():
            t, s, b = self.policy.step(None, speed, target, next_cmd.value)
        else:
            image = self.policy.preprocess(self._rgb(input_data, "CAM_FRONT_LEFT"),
                                           self._rgb(input_data, "CAM_FRONT"),
                                           self._rgb(input_data, "CAM_FRONT_RIGHT"))
            t, s, b = self.policy.step(image, speed, target, next_cmd.value)
        control.throttle, control.steer, control.brake = float(t), float(s), float(b)
        return control

    def destroy(self):
        self.policy = None
        torch.cuda.empty_cache()
