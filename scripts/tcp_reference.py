#!/usr/bin/env python3
"""Plain-PyTorch TCP (Bench2Drive variant) after upstream's TCP/model.py
(Bench2DriveZoo, branch tcp/admlp), parametrised by preset and input size,
with upstream's state-dict keys (torchvision ResNet layout written out here:
torchvision is not needed). Its head modules are checked against upstream's
own by crates/bkd-tcp/tests/upstream.rs (docs/models.md, "Parity with PyTorch").

Used by bkd-tcp's parity test and by `bkd bench models` as the PyTorch-eager
baseline. Modes:

  --parity OUT_DIR --preset P --height H --width W [--seed S] [--batch B]
      builds the preset at H×W with a fixed seed, randomises BatchNorm
      statistics, writes OUT_DIR/weights.safetensors (state_dict),
      OUT_DIR/inputs.safetensors (image, state, target_point) and
      OUT_DIR/outputs.safetensors (eval-mode outputs, float32).
  --bench --preset P [--iters N] [--warmup N] [--threads T] [--height H --width W]
      prints one JSON line: median batch-1 eval latency (eager fp32, bf16
      autocast, bf16 channels-last; the same with BatchNorm folded into the
      convs; traced + torch.jit.freeze + optimize_for_inference in fp32 and
      bf16 channels-last; infer_eager_best_ms = the fastest eager one) and
      train-step time per sample at batch 4.
  --count --preset P   prints the parameter count.
  --arch JSON (with any mode) replaces preset P's architecture (keys of
      PRESETS), so any config can be built; P then only names it.
  --modules --preset P prints the heads' leaf modules (perception excluded)
      as a JSON list of [name, repr], for comparison with upstream's
      (crates/bkd-tcp/tests/upstream.rs).

Presets mirror crates/bkd-tcp/src/config.rs.
"""
import argparse
import ctypes
import json
import math
import os
import statistics
import struct
import sys
import time
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

PRESETS = {
    "tcp-26.6m": dict(blocks=[3, 4, 6, 3], width=64, fc=1000, m=128, j=512, h=256),
    "tcp-16.6m": dict(blocks=[2, 2, 2, 2], width=64, fc=1000, m=128, j=512, h=256),
    "tcp-10.3m": dict(blocks=[1, 1, 1, 1], width=64, fc=1000, m=128, j=512, h=256),
    "tcp-5.4m": dict(blocks=[2, 2, 2, 2], width=32, fc=256, m=96, j=384, h=192),
}
FEATURE_DIM = 1536
NUM_ACTIONS = 39
PRED_LEN = 4


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x):
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        s = x if self.downsample is None else self.downsample(x)
        return self.relu(y + s)


class ResNet(nn.Module):
    """torchvision ResNet (BasicBlock) keys; forward returns (fc, layer4)."""

    def __init__(self, blocks, width, fc):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = width
        for s, n in enumerate(blocks):
            c = width * 2**s
            layers = []
            for i in range(n):
                layers.append(BasicBlock(cin, c, 2 if (s > 0 and i == 0) else 1))
                cin = c
            setattr(self, f"layer{s + 1}", nn.Sequential(*layers))
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(cin, fc)

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1)), x


def relu_mlp(*dims):
    mods = []
    for a, b in zip(dims[:-1], dims[1:]):
        mods += [nn.Linear(a, b), nn.ReLU(inplace=True)]
    return nn.Sequential(*mods)


class TCP(nn.Module):
    def __init__(self, p, height, width):
        super().__init__()
        m, j, h, fc = p["m"], p["j"], p["h"], p["fc"]
        c4 = p["width"] * 8
        self.gh, self.gw = math.ceil(height / 32), math.ceil(width / 32)
        g = self.gh * self.gw
        self.h = h
        self.perception = ResNet(p["blocks"], p["width"], fc)
        self.measurements = relu_mlp(9, m, m)
        self.join_traj = relu_mlp(fc + m, j, j, h)
        self.join_ctrl = relu_mlp(c4 + m, j, j, h)

        def branch(i):
            return nn.Sequential(
                nn.Linear(i, h), nn.ReLU(inplace=True), nn.Linear(h, h),
                nn.Dropout(p=0.5),
                nn.ReLU(inplace=True), nn.Linear(h, 1),
            )

        self.speed_branch = branch(fc)
        self.value_branch_traj = branch(h)
        self.value_branch_ctrl = branch(h)
        self.feature_branch_traj = relu_mlp(h, FEATURE_DIM)
        self.feature_branch_ctrl = relu_mlp(h, FEATURE_DIM)
        self.policy_head = nn.Sequential(
            nn.Linear(h, h), nn.ReLU(inplace=True), nn.Linear(h, h),
            nn.Dropout(p=0.5), nn.ReLU(inplace=True),
        )
        self.decoder_ctrl = nn.GRUCell(h + NUM_ACTIONS, h)
        self.output_ctrl = relu_mlp(h, h, h)
        self.action_head = nn.Linear(h, NUM_ACTIONS)
        self.decoder_traj = nn.GRUCell(4, h)
        self.output_traj = nn.Linear(h, 2)
        self.init_att = nn.Sequential(
            nn.Linear(m, h), nn.ReLU(inplace=True), nn.Linear(h, g), nn.Softmax(1)
        )
        self.wp_att = nn.Sequential(
            nn.Linear(2 * h, h), nn.ReLU(inplace=True), nn.Linear(h, g), nn.Softmax(1)
        )
        # Linear, ReLU, Linear: no ReLU after the last Linear (upstream
        # TCP/model.py; checked by tests/fixtures/upstream_tcp.json).
        self.merge = nn.Sequential(
            nn.Linear(h + c4, j), nn.ReLU(inplace=True), nn.Linear(j, h)
        )

    def forward(self, img, state, target_point):
        out = {}
        feature_emb, cnn = self.perception(img)
        out["pred_speed"] = self.speed_branch(feature_emb)
        mf = self.measurements(state)
        j_traj = self.join_traj(torch.cat([feature_emb, mf], 1))
        out["pred_value_traj"] = self.value_branch_traj(j_traj)
        out["pred_features_traj"] = self.feature_branch_traj(j_traj)
        z = j_traj
        x = torch.zeros(z.shape[0], 2, dtype=z.dtype, device=z.device)
        wps, hidden = [], []
        for _ in range(PRED_LEN):
            z = self.decoder_traj(torch.cat([x, target_point], 1), z)
            hidden.append(z)
            x = x + self.output_traj(z)
            wps.append(x)
        out["pred_wp"] = torch.stack(wps, 1)
        att = self.init_att(mf).view(-1, 1, self.gh, self.gw)
        pooled = torch.sum(cnn * att, dim=(2, 3))
        j_ctrl = self.join_ctrl(torch.cat([pooled, mf], 1))
        out["pred_value_ctrl"] = self.value_branch_ctrl(j_ctrl)
        out["pred_features_ctrl"] = self.feature_branch_ctrl(j_ctrl)
        logits = self.action_head(self.policy_head(j_ctrl))
        out["action_index"] = logits
        x = j_ctrl
        hc = torch.zeros(x.shape[0], self.h, dtype=x.dtype, device=x.device)
        fl, ff = [], []
        for t in range(PRED_LEN):
            hc = self.decoder_ctrl(torch.cat([x, logits], 1), hc)
            att = self.wp_att(torch.cat([hc, hidden[t]], 1)).view(-1, 1, self.gh, self.gw)
            pooled = torch.sum(cnn * att, dim=(2, 3))
            x = x + self.output_ctrl(self.merge(torch.cat([hc, pooled], 1)))
            logits = self.action_head(self.policy_head(x))
            ff.append(self.feature_branch_ctrl(x))
            fl.append(logits)
        out["future_action_index"] = torch.stack(fl, 1)
        out["future_feature"] = torch.stack(ff, 1)
        return out


# ---------------------------------------------------------------- safetensors
_DT = {
    torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16",
    torch.float64: "F64", torch.int64: "I64", torch.int32: "I32",
    torch.int16: "I16", torch.int8: "I8", torch.uint8: "U8", torch.bool: "BOOL",
}


def tensor_bytes(t):
    """Raw little-endian bytes of a contiguous CPU tensor (no numpy needed)."""
    t = t.detach().cpu().contiguous()
    n = t.numel() * t.element_size()
    return ctypes.string_at(t.data_ptr(), n) if n else b""


def write_safetensors(tensors, path):
    """Writes {name: tensor} in the safetensors format: u64-LE header length,
    JSON header {name: {dtype, shape, data_offsets}}, then the raw bytes
    (little-endian, C order). Atomic: temp file, fsync, rename."""
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        t = tensors[name]
        raw = tensor_bytes(t)
        header[name] = {"dtype": _DT[t.dtype], "shape": list(t.shape),
                        "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    tmp = os.path.join(os.path.dirname(os.path.abspath(path)),
                       f".{os.path.basename(path)}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def build(preset, height, width):
    return TCP(PRESETS[preset], height, width)


def parity(a):
    torch.manual_seed(a.seed)
    model = build(a.preset, a.height, a.width)
    # Non-trivial BatchNorm statistics, so eval mode is really tested.
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.2, 0.2)
                mod.running_var.uniform_(0.5, 1.5)
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.2, 0.2)
    model.eval()
    b = a.batch
    img = torch.randn(b, 3, a.height, a.width)
    state = torch.zeros(b, 9)
    state[:, 0] = torch.rand(b)
    state[:, 1:3] = torch.randn(b, 2) * 5
    state[torch.arange(b), 3 + torch.randint(0, 6, (b,))] = 1.0
    tp = state[:, 1:3].clone()
    with torch.no_grad():
        out = model(img, state, tp)
    os.makedirs(a.parity, exist_ok=True)
    write_safetensors(model.state_dict(), os.path.join(a.parity, "weights.safetensors"))
    write_safetensors({"image": img, "state": state, "target_point": tp},
                               os.path.join(a.parity, "inputs.safetensors"))
    write_safetensors(out, os.path.join(a.parity, "outputs.safetensors"))


def _sync(dev):
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _median_time(fn, iters, warmup, dev=torch.device("cpu")):
    for _ in range(warmup):
        fn()
    _sync(dev)
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        _sync(dev)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def fold_bn(model):
    """Folds each conv + BatchNorm pair of the perception (eval mode) and
    replaces the BatchNorm by an identity; returns the model."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval
    r = model.perception
    r.conv1, r.bn1 = fuse_conv_bn_eval(r.conv1, r.bn1), nn.Identity()
    for s in range(1, 5):
        for b in getattr(r, f"layer{s}"):
            b.conv1, b.bn1 = fuse_conv_bn_eval(b.conv1, b.bn1), nn.Identity()
            b.conv2, b.bn2 = fuse_conv_bn_eval(b.conv2, b.bn2), nn.Identity()
            if b.downsample is not None:
                b.downsample = nn.Sequential(fuse_conv_bn_eval(b.downsample[0], b.downsample[1]))
    return model


def task_targets(b, t, f, n_actions):
    """Random labels with the shapes of `bkd bench kd`'s synthetic batch
    (every sample with the expert's assessment)."""
    return {
        "waypoints": torch.randn(b, t, 2) * 3,
        "speed": torch.full((b,), 6.0),
        "value": torch.randn(b),
        "features": torch.randn(b, f),
        "action_index": torch.randint(0, n_actions, (b,)),
        "future_action_index": torch.randint(0, n_actions, (b, t)),
        "future_features": torch.randn(b, t, f),
        "has_expert": torch.ones(b),
    }


def _masked_mean(x, mask):
    keep = mask > 0.5
    return torch.where(keep, x, torch.zeros_like(x)).sum() / keep.float().sum().clamp_min(1.0)


def task_loss(out, tgt, speed_scale=12.0):
    """TCP's objective as bkd_tcp::loss::task_loss computes it with its
    default weights (docs/models.md, "TCP training objective"): action CE,
    0.05 speed L1, 0.001 value MSEs, 0.05 feature MSEs, waypoint L1, future
    action CE, 0.05 future feature MSE; expert terms masked by has_expert."""
    m = tgt["has_expert"]
    b, t, _ = out["pred_wp"].shape
    action = F.cross_entropy(out["action_index"], tgt["action_index"])
    speed = 0.05 * (out["pred_speed"].view(-1) - tgt["speed"] / speed_scale).abs().mean()
    vse = lambda p: (p.view(-1) - tgt["value"]) ** 2
    value = 0.001 * (_masked_mean(vse(out["pred_value_traj"]), m) + _masked_mean(vse(out["pred_value_ctrl"]), m))
    fse = lambda p: ((p - tgt["features"]) ** 2).mean(-1)
    features = 0.05 * (_masked_mean(fse(out["pred_features_traj"]), m)
                       + _masked_mean(fse(out["pred_features_ctrl"]), m))
    waypoints = (out["pred_wp"] - tgt["waypoints"]).abs().mean()
    fl = out["future_action_index"]
    future_action = F.cross_entropy(fl.reshape(b * t, fl.shape[-1]), tgt["future_action_index"].reshape(b * t))
    ff = ((out["future_feature"] - tgt["future_features"]) ** 2).mean((1, 2))
    future_features = 0.05 * _masked_mean(ff, m)
    return action + speed + value + features + waypoints + future_action + future_features


def bench(a):
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    dev = torch.device(a.device)
    model = build(a.preset, a.height, a.width).to(dev)
    res = {"preset": a.preset, "threads": torch.get_num_threads(),
           "torch": torch.__version__, "device": str(dev)}

    def inputs(b, dtype=torch.float32):
        s = torch.zeros(b, 9, dtype=dtype)
        s[:, 3] = 1
        return (torch.randn(b, 3, a.height, a.width, dtype=dtype).to(dev), s.to(dev),
                torch.randn(b, 2, dtype=dtype).to(dev))

    def timed(fn, iters=a.iters, warmup=a.warmup):
        return 1e3 * _median_time(fn, iters, warmup, dev)

    if not a.train_only:  # `bkd bench train` times the train step alone
        model.eval()
        x1 = inputs(1)
        with torch.no_grad():
            res["infer_fp32_ms"] = timed(lambda: model(*x1))
            with torch.autocast(dev.type, dtype=torch.bfloat16):
                res["infer_bf16_autocast_ms"] = timed(lambda: model(*x1))
            mb = build(a.preset, a.height, a.width).to(dev).eval().to(torch.bfloat16)
            mb = mb.to(memory_format=torch.channels_last)
            xb = inputs(1, torch.bfloat16)
            xb = (xb[0].contiguous(memory_format=torch.channels_last),) + xb[1:]
            res["infer_bf16_cl_ms"] = timed(lambda: mb(*xb))
            del mb
            # The same eager paths with every conv + BatchNorm pair folded
            # (torch.nn.utils.fusion.fuse_conv_bn_eval), PyTorch's own version
            # of what bkd's inference path does.
            mf = fold_bn(build(a.preset, a.height, a.width).to(dev).eval())
            res["infer_fp32_folded_ms"] = timed(lambda: mf(*x1))
            mf = mf.to(torch.bfloat16).to(memory_format=torch.channels_last)
            res["infer_bf16_cl_folded_ms"] = timed(lambda: mf(*xb))
            del mf
            # Beyond eager: traced, frozen (folds BatchNorm, inlines weights) and
            # optimize_for_inference (oneDNN weight prepacking and fusions).
            for name, mk, xin in (("fp32", lambda m: m, x1),
                                  ("bf16_cl", lambda m: m.to(torch.bfloat16).to(memory_format=torch.channels_last), xb)):
                try:
                    mj = mk(build(a.preset, a.height, a.width).to(dev).eval())
                    mj = torch.jit.trace(mj, xin, strict=False, check_trace=False)
                    mj = torch.jit.optimize_for_inference(torch.jit.freeze(mj))
                    res[f"infer_jit_frozen_{name}_ms"] = timed(lambda: mj(*xin))
                    del mj
                except Exception as e:  # reported, not fatal: the eager figures stand
                    res[f"infer_jit_frozen_{name}_error"] = f"{type(e).__name__}: {e}"[:300]
        eager = [res[k] for k in ("infer_fp32_ms", "infer_bf16_autocast_ms", "infer_bf16_cl_ms",
                                  "infer_fp32_folded_ms", "infer_bf16_cl_folded_ms")]
        res["infer_eager_best_ms"] = min(eager)
    model.train()
    # The reference's optimiser (TCP's configure_optimizers: Adam, lr 1e-4,
    # weight decay 1e-7), as `bkd bench train` steps ours (OptimConfig's
    # defaults); PyTorch's default implementation on the CPU (single-tensor).
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-7)
    nb = a.train_batch
    x4 = inputs(nb)

    def step():
        out = model(*x4)
        loss = sum(v.float().abs().mean() for v in out.values())
        opt.zero_grad()
        loss.backward()
        opt.step()

    res["train_step_per_sample_ms"] = timed(step, max(a.iters // 2, 2), 1) / nb

    # The same step with TCP's own objective (bkd_tcp::loss::task_loss, the
    # one `bkd bench train` times on our side) on random labels of the
    # shapes `bench kd`'s synthetic batch has: like for like.
    tgt = {k: v.to(dev) for k, v in task_targets(nb, PRED_LEN, FEATURE_DIM, NUM_ACTIONS).items()}

    def step_task():
        out = model(*x4)
        loss = task_loss(out, tgt)
        opt.zero_grad()
        loss.backward()
        opt.step()

    res["train_step_task_per_sample_ms"] = timed(step_task, max(a.iters // 2, 2), 1) / nb
    print(json.dumps(res))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="tcp-26.6m", choices=sorted(PRESETS))
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=900)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--parity", metavar="OUT_DIR")
    ap.add_argument("--bench", action="store_true")
    ap.add_argument("--count", action="store_true")
    ap.add_argument("--modules", action="store_true")
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", help="--bench on this torch device (cpu, cuda, cuda:N)")
    ap.add_argument("--train-only", action="store_true", help="--bench: the train steps only")
    ap.add_argument("--train-batch", type=int, default=4, help="--bench: the train steps' batch size")
    ap.add_argument("--arch", metavar="JSON",
                    help="override the preset's architecture: a JSON object with the PRESETS keys "
                         "(blocks, width, fc, m, j, h), e.g. from `bkd bench models --config`")
    a = ap.parse_args()
    if a.arch:
        arch = json.loads(a.arch)
        if sorted(arch) != sorted(PRESETS[a.preset]):
            ap.error(f"--arch needs exactly the keys {sorted(PRESETS[a.preset])}, got {sorted(arch)}")
        PRESETS[a.preset] = arch
    if a.parity:
        torch.set_num_threads(a.threads)
        parity(a)
    elif a.bench:
        bench(a)
    elif a.modules:
        m = build(a.preset, a.height, a.width)
        print(json.dumps([[n, repr(x)] for n, x in m.named_modules()
                          if n and not n.startswith("perception") and not list(x.children())]))
    elif a.count:
        print(sum(p.numel() for p in build(a.preset, a.height, a.width).parameters()))
    else:
        ap.error("give --parity, --bench, --count or --modules")


if __name__ == "__main__":
    sys.exit(main())
