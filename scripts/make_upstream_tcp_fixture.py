#!/usr/bin/env python3
"""Writes the upstream-TCP fixture that bkd-tcp's `upstream` test checks
against: made by running UPSTREAM's own model code (Bench2DriveZoo, branch
tcp/admlp, TCP/model.py + TCP/resnet.py), not our reading of it. No upstream
code is committed; this script only imports it from a checkout given on the
command line.

    git clone -b tcp/admlp https://github.com/Thinklab-SJTU/Bench2DriveZoo UP
    python3 scripts/make_upstream_tcp_fixture.py --upstream UP \
        --out crates/bkd-tcp/tests/fixtures/upstream_tcp

(PYTHONPATH must reach a torch; numpy is not needed: upstream's model.py
imports it only for its controller, so a stub is put in its place if it is
missing.) It writes two files:

  modules.json   upstream commit; the state_dict in order as
                 [key, shape, dtype]; every leaf module of the TCP heads
                 (perception excluded) as [name, repr], e.g.
                 ["merge.1", "ReLU(inplace=True)"], so layer types and
                 activations are recorded, not only keys.
  outputs.safetensors
                 upstream's eval-mode outputs at 256x900 (the only size
                 upstream's 8x29 attention grid allows), batch 1, for
                 weights and an image given by a closed formula
                 (formula_weights / formula_image below, re-implemented in
                 crates/bkd-tcp/tests/upstream.rs), plus the state and
                 target point fed. future_* lists are stacked on dim 1.

The formula: an integer hash, so both sides compute the same float32
values bit for bit. For the sorted state_dict keys (num_batches_tracked
skipped; i = index in that order, n = numel, k = 0..n-1), all mod 2^32:
    x = k + (i + 1) * 0x9E3779B9
    x ^= x >> 16; x *= 0x045D9F3B; x ^= x >> 16; x *= 0x045D9F3B; x ^= x >> 16
    u = 2 * (x >> 8) / 2^24 - 1                      (in [-1, 1), exact)
    running_var: 1 + 0.5 u;  running_mean: 0.1 u
    1-D weight (BatchNorm gamma): 0.5 + 0.2 u;  other 1-D (bias): 0.05 u
    else (fan_in = n / shape[0]): sqrt(6 / fan_in) * u   (Kaiming uniform)
computed in float64, then rounded to float32. The image (1x3x256x900, flat
index k) is 1.5 u with the stream i = 1000000.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import types
import warnings

warnings.filterwarnings("ignore")
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tcp_reference import write_safetensors  # noqa: E402

HEIGHT, WIDTH = 256, 900


M32 = 0xFFFFFFFF
HASH_MUL = 0x045D9F3B
IMAGE_STREAM = 1000000


def hash_uniform(n, i):
    """u in [-1, 1) for k = 0..n-1 of stream i (float64, exact)."""
    x = (torch.arange(n, dtype=torch.int64) + (i + 1) * 0x9E3779B9) & M32
    x = x ^ (x >> 16)
    x = (x * HASH_MUL) & M32
    x = x ^ (x >> 16)
    x = (x * HASH_MUL) & M32
    x = x ^ (x >> 16)
    return (x >> 8).to(torch.float64) * (2.0 / 2**24) - 1.0


def formula_value(key, shape, i):
    n = math.prod(shape)
    u = hash_uniform(n, i)
    if key.endswith("running_var"):
        v = 1.0 + 0.5 * u
    elif key.endswith("running_mean"):
        v = 0.1 * u
    elif len(shape) == 1 and key.endswith("weight"):
        v = 0.5 + 0.2 * u
    elif len(shape) == 1:
        v = 0.05 * u
    else:
        v = math.sqrt(6.0 / (n // shape[0])) * u
    return v.to(torch.float32).reshape(shape)


def formula_weights(sd):
    keys = sorted(k for k in sd if not k.endswith("num_batches_tracked"))
    return {k: formula_value(k, list(sd[k].shape), i) for i, k in enumerate(keys)}


def formula_image():
    v = 1.5 * hash_uniform(3 * HEIGHT * WIDTH, IMAGE_STREAM)
    return v.to(torch.float32).reshape(1, 3, HEIGHT, WIDTH)


def load_upstream(root):
    try:
        import numpy  # noqa: F401
    except ImportError:
        sys.modules["numpy"] = types.ModuleType("numpy")
    sys.path.insert(0, root)
    import TCP.resnet as up_resnet

    # resnet34(pretrained=True) would download ImageNet weights; every value
    # is replaced by the formula anyway, so hand it a fresh ResNet-34's.
    up_resnet.load_state_dict_from_url = lambda *a, **k: up_resnet.ResNet(
        up_resnet.BasicBlock, [3, 4, 6, 3]).state_dict()
    from TCP.config import GlobalConfig
    from TCP.model import TCP

    return TCP(GlobalConfig())


def to_json_lines(meta):
    """JSON with one list entry a line (diffable)."""
    parts = []
    for k, v in meta.items():
        if isinstance(v, list) and v and isinstance(v[0], list):
            rows = ",\n  ".join(json.dumps(r) for r in v)
            parts.append(f"{json.dumps(k)}: [\n  {rows}\n]")
        else:
            parts.append(f"{json.dumps(k)}: {json.dumps(v)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--upstream", required=True, help="Bench2DriveZoo checkout (tcp/admlp)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--commit", help="upstream commit (default: git rev-parse HEAD there)")
    a = ap.parse_args()
    root = os.path.abspath(a.upstream)
    commit = a.commit or subprocess.run(["git", "-C", root, "rev-parse", "HEAD"],
                                        capture_output=True, text=True).stdout.strip() or None
    model = load_upstream(root)
    sd = model.state_dict()
    with torch.no_grad():
        for k, v in formula_weights(sd).items():
            sd[k].copy_(v)
    model.eval()
    img = formula_image()
    # speed 3 m/s / 12, target 6 m ahead and 2.5 m left, command 4 (lane
    # follow) → one-hot index 3, as the agent builds it.
    state = torch.zeros(1, 9)
    state[0, 0] = 0.25
    state[0, 1:3] = torch.tensor([6.0, -2.5])
    state[0, 3 + 3] = 1.0
    tp = state[:, 1:3].clone()
    with torch.no_grad():
        out = model(img, state, tp)
    tensors = {k: v for k, v in out.items() if isinstance(v, torch.Tensor)}
    tensors["future_action_index"] = torch.stack(out["future_action_index"], 1)
    tensors["future_feature"] = torch.stack(out["future_feature"], 1)
    tensors["state"] = state
    tensors["target_point"] = tp
    os.makedirs(a.out, exist_ok=True)
    write_safetensors({k: v.contiguous() for k, v in tensors.items()},
                      os.path.join(a.out, "outputs.safetensors"))
    heads = [[n, repr(m)] for n, m in model.named_modules()
             if n and not n.startswith("perception") and not list(m.children())]
    meta = {
        "made_by": "scripts/make_upstream_tcp_fixture.py",
        "upstream": {"repo": "Thinklab-SJTU/Bench2DriveZoo", "branch": "tcp/admlp",
                     "commit": commit, "files": ["TCP/model.py", "TCP/resnet.py",
                                                 "TCP/config.py"]},
        "torch": torch.__version__,
        "input": [HEIGHT, WIDTH],
        "state_dict": [[k, list(v.shape), str(v.dtype).replace("torch.", "")]
                       for k, v in sd.items()],
        "modules": heads,
    }
    with open(os.path.join(a.out, "modules.json"), "w") as f:
        f.write(to_json_lines(meta))
    for k, v in sorted(tensors.items()):
        print(k, list(v.shape), f"max|x| {v.abs().max().item():.4g}")


if __name__ == "__main__":
    sys.exit(main())
