#!/usr/bin/env python3
"""TorchScript export of an exported TCP folder (run by `bkd export`;
docs/carla.md, "The exported folder").

Builds the plain-PyTorch TCP of scripts/tcp_reference.py from the
architecture in config.json, loads model.safetensors into it with
`load_state_dict(strict=True)`, and traces it in eval mode with
`torch.jit.trace` on an example input at the model's image size. The traced
module takes (image B×3×H×W ImageNet-normalised, state B×9, target_point
B×2) and returns a tuple in the order of config.json's `outputs` (the
reference's output names: pred_wp, pred_speed, ..., future_feature).

Modes:

  --config C --weights W --out model.pt
      strict load, trace, save; then reloads model.pt and checks it against
      the eager module on a batch-2 input (prints the max abs difference).
  --config C --weights W --reference INPUTS OUT
      strict load, eager eval forward on INPUTS (image, state,
      target_point) and writes the outputs to OUT (float32 safetensors):
      used by crates/bkd-cli/tests/export.rs.

  --device cuda   (with --out) traces on that device instead of the CPU.
  --config C --weights W --write-inputs OUT
      writes a batch-2 example input (image, state, target_point; float32
      safetensors) for `bkd predict --inputs`.
  --config C --weights W --compare PT INPUTS OUTPUTS [--device cuda]
      runs the traced PT on INPUTS on --device and prints, per output, the
      max abs difference from OUTPUTS (`bkd predict --out`, the Rust
      forward); exit status 1 when one exceeds --tolerance (default 1e-3).
      scripts/gpu-check.sh checks a CUDA re-trace against the Rust forward
      on CUDA this way.

The trace fixes the device of the two zero tensors the forward creates
(the GRUs' first input and hidden state), so a model.pt runs on the device
it was traced on: `bkd export` traces on the CPU; re-run this script with
--device cuda (same --config/--weights) for a CUDA model.pt.

Only torch is needed (no numpy, no safetensors package).
"""
import argparse
import json
import os
import struct
import sys
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import tcp_reference as ref  # noqa: E402

_FROM_ST = {v: k for k, v in ref._DT.items()}


def read_safetensors(path):
    """{name: tensor} of a safetensors file (little-endian, C order)."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        raise ValueError(f"{path}: not a safetensors file (shorter than 8 bytes)")
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    header.pop("__metadata__", None)
    body = bytearray(data[8 + n:])
    out = {}
    for name, h in header.items():
        dt = _FROM_ST[h["dtype"]]
        a, b = h["data_offsets"]
        count = (b - a) // torch.empty((), dtype=dt).element_size()
        t = torch.frombuffer(body, dtype=dt, offset=a, count=count) if count else torch.empty(0, dtype=dt)
        out[name] = t.reshape(h["shape"]).clone()
    return out


def build_from_config(cfg):
    """The reference TCP for config.json's `architecture` (TcpConfig)."""
    arch = cfg["architecture"]
    if arch["pred_len"] != ref.PRED_LEN:
        raise ValueError(f"config.json: architecture.pred_len {arch['pred_len']}, "
                         f"the reference module has {ref.PRED_LEN}")
    p = dict(blocks=list(arch["resnet_blocks"]), width=arch["resnet_width"],
             fc=arch["fc_dim"], m=arch["measurement_dim"], j=arch["join_dim"],
             h=arch["hidden_dim"])
    return ref.TCP(p, arch["image_height"], arch["image_width"])


def load_strict(cfg, weights):
    model = build_from_config(cfg)
    model.load_state_dict(read_safetensors(weights), strict=True)
    return model.eval()


class Traceable(nn.Module):
    """The reference TCP with its output dict as a tuple in `names` order."""

    def __init__(self, tcp, names):
        super().__init__()
        self.tcp = tcp
        self.names = list(names)

    def forward(self, image, state, target_point):
        out = self.tcp(image, state, target_point)
        return tuple(out[k] for k in self.names)


def example_inputs(cfg, batch, seed):
    g = torch.Generator().manual_seed(seed)
    h, w = cfg["image"]["height"], cfg["image"]["width"]
    img = torch.randn(batch, 3, h, w, generator=g)
    state = torch.zeros(batch, 9)
    state[:, 0] = torch.rand(batch, generator=g) * 5
    state[:, 1:3] = torch.randn(batch, 2, generator=g) * 5
    state[torch.arange(batch), 3 + torch.randint(0, 6, (batch,), generator=g)] = 1.0
    return img, state, state[:, 1:3].clone()


def export(a, cfg):
    dev = torch.device(a.device)
    model = Traceable(load_strict(cfg, a.weights), cfg["outputs"]).eval().to(dev)
    to = lambda xs: tuple(x.to(dev) for x in xs)  # noqa: E731
    with torch.no_grad():
        traced = torch.jit.trace(model, to(example_inputs(cfg, 1, 0)))
    tmp = os.path.join(os.path.dirname(os.path.abspath(a.out)),
                       f".{os.path.basename(a.out)}.tmp-{os.getpid()}")
    torch.jit.save(traced, tmp)
    # Reload and check at another batch size than the trace's.
    back = torch.jit.load(tmp, map_location=dev)
    x = to(example_inputs(cfg, 2, 1))
    with torch.no_grad():
        want, got = model(*x), back(*x)
    diff = max(float((g - w).abs().max()) for g, w in zip(got, want))
    if not diff <= 1e-4:
        os.remove(tmp)
        raise RuntimeError(f"{a.out}: the reloaded trace differs from the eager module by {diff:e}")
    os.replace(tmp, a.out)
    print(json.dumps({"out": a.out, "torch": torch.__version__, "device": str(dev),
                      "max_abs_diff_vs_eager": diff}))


def reference(a, cfg):
    model = load_strict(cfg, a.weights)
    x = read_safetensors(a.reference[0])
    with torch.no_grad():
        out = model(x["image"], x["state"], x["target_point"])
    ref.write_safetensors({k: v.float() for k, v in out.items()}, a.reference[1])


def write_inputs(a, cfg):
    img, state, tp = example_inputs(cfg, 2, 7)
    ref.write_safetensors({"image": img, "state": state, "target_point": tp}, a.write_inputs)


def compare(a, cfg):
    dev = torch.device(a.device)
    pt, inputs, outputs = a.compare
    traced = torch.jit.load(pt, map_location=dev)
    x = read_safetensors(inputs)
    want = read_safetensors(outputs)
    with torch.no_grad():
        got = traced(x["image"].to(dev), x["state"].to(dev), x["target_point"].to(dev))
    diffs = {}
    for name, g in zip(cfg["outputs"], got):
        if name not in want:
            raise KeyError(f"{outputs}: no output {name!r} (has {sorted(want)})")
        w = want[name].to(dev).float()
        g = g.float()
        if tuple(g.shape) != tuple(w.shape):
            raise ValueError(f"{name}: traced shape {tuple(g.shape)}, Rust {tuple(w.shape)}")
        diffs[name] = float((g - w).abs().max()) if g.numel() else 0.0
    worst = max(diffs.values())
    ok = worst <= a.tolerance
    print(json.dumps({"pt": pt, "device": str(dev), "torch": torch.__version__,
                      "max_abs_diff": diffs, "worst": worst, "tolerance": a.tolerance, "ok": ok}))
    return 0 if ok else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--out")
    ap.add_argument("--reference", nargs=2, metavar=("INPUTS", "OUT"))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--write-inputs", metavar="OUT")
    ap.add_argument("--compare", nargs=3, metavar=("PT", "INPUTS", "OUTPUTS"))
    ap.add_argument("--tolerance", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    with open(a.config) as f:
        cfg = json.load(f)
    if a.reference:
        reference(a, cfg)
    elif a.write_inputs:
        write_inputs(a, cfg)
    elif a.compare:
        return compare(a, cfg)
    elif a.out:
        export(a, cfg)
    else:
        ap.error("give --out, --reference, --write-inputs or --compare")


if __name__ == "__main__":
    sys.exit(main())
