#!/usr/bin/env python3
"""Runs the agent's per-frame path (agents/bkd_tcp_agent.py, no CARLA) on
recorded frames and prints its controls as JSON, for the Rust test
crates/bkd-cli/tests/agent.rs, which runs bkd-sim's TcpPolicy on the same
frames and compares.

    check_frame.py EXPORTED_DIR FRAMES_JSON RUN...

RUN: `FUSION/POST` (e.g. `merge/bench2drive`): the fusion mode (only_traj,
only_ctrl, merge) and what follows it, `bench2drive` (config.json's agent
limits, as exported) or `none` (the policy's limits and warm-up turned off,
to see the controller's own output).

FRAMES_JSON: {"frames": [{"images": [front_left.png, front.png,
front_right.png], "speed": m/s, "command": RoadOption, "pose": [x, y,
compass], "target_world": [x, y], "target_point": [x, y]}, ...]}; images
are 8-bit RGB PNGs (the JPEG round trip already applied, as the agent's
`_rgb` does before `preprocess`). Frames run in order through one policy
(its PIDs and warm-up carry over). Output: {"controls": [[throttle, steer,
brake], ...], "targets": [[x, y], ...]} per RUN, under "runs", with each
target computed by the agent from the pose (`ego_target`), which is the one
fed to the model.
"""
import json
import os
import struct
import sys
import zlib

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import bkd_tcp_agent  # noqa: E402


def read_png(path):
    """8-bit RGB, non-interlaced PNG → H×W×3 uint8 tensor (stdlib only)."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            w, h, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if (depth, color, interlace) != (8, 2, 0):
                raise ValueError(f"{path}: need 8-bit RGB non-interlaced, got "
                                 f"depth {depth} color {color} interlace {interlace}")
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
    raw = zlib.decompress(idat)
    stride = w * 3
    out = bytearray(h * stride)
    prev = bytearray(stride)
    for y in range(h):
        ft = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - 3] if i >= 3 else 0
            b = prev[i]
            c = prev[i - 3] if i >= 3 else 0
            if ft == 1:
                line[i] = (line[i] + a) & 255
            elif ft == 2:
                line[i] = (line[i] + b) & 255
            elif ft == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif ft == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[i] = (line[i] + pr) & 255
            elif ft != 0:
                raise ValueError(f"{path}: bad filter {ft}")
        out[y * stride:(y + 1) * stride] = line
        prev = line
    return torch.frombuffer(out, dtype=torch.uint8).view(h, w, 3).clone()


def run(folder, frames, base, fusion, post):
    policy = bkd_tcp_agent.BkdTcpPolicy(folder, "cpu", fusion)
    if post == "none":
        policy.limits, policy.warmup = None, 0
    elif post != "bench2drive":
        raise ValueError(f"post {post!r}: use bench2drive or none")
    elif policy.limits is None:
        raise ValueError(f"{folder}: exported without agent limits (--post none)")
    policy.reset()
    controls, targets = [], []
    for fr in frames:
        x, y, compass = fr["pose"]
        target = bkd_tcp_agent.ego_target((x, y), compass, fr["target_world"])
        targets.append(list(target))
        image = None
        if not policy.in_warmup():
            image = policy.preprocess(*[read_png(os.path.join(base, p)) for p in fr["images"]])
        controls.append(list(policy.step(image, fr["speed"], target, fr["command"])))
    return {"controls": controls, "targets": targets}


def main():
    folder, frames_json = sys.argv[1], sys.argv[2]
    with open(frames_json) as f:
        frames = json.load(f)["frames"]
    base = os.path.dirname(os.path.abspath(frames_json))
    runs = {}
    for spec in sys.argv[3:]:
        fusion, post = spec.split("/")
        runs[spec] = run(folder, frames, base, fusion, post)
    json.dump({"runs": runs}, sys.stdout)


if __name__ == "__main__":
    main()
