#!/usr/bin/env python3
"""Loads a safetensors file into the plain-PyTorch reference TCP
(scripts/tcp_reference.py) with load_state_dict(strict=True) and prints
one JSON line: {"keys": number of tensors read, "sum": sum of every value
of the loaded state_dict (float64)}. Exits non-zero when the strict load
fails. Used by crates/bkd-distill/tests/checkpoint.rs to show that a
checkpoint's model.safetensors is a plain PyTorch state dict.

  check_state_dict.py --weights W.safetensors --preset P --height H --width W
"""
import argparse
import json
import os
import struct
import sys
import warnings

warnings.filterwarnings("ignore")
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tcp_reference import build  # noqa: E402

_DT = {"F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
       "F64": torch.float64, "I64": torch.int64, "I32": torch.int32,
       "U8": torch.uint8, "BOOL": torch.bool}


def read_safetensors(path):
    """{name: tensor} of a safetensors file (no numpy or safetensors package)."""
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    base = 8 + n
    out = {}
    for name, v in header.items():
        if name == "__metadata__":
            continue
        s, e = v["data_offsets"]
        dt = _DT[v["dtype"]]
        t = torch.frombuffer(bytearray(data[base + s:base + e]), dtype=dt) if e > s \
            else torch.empty(0, dtype=dt)
        out[name] = t.reshape(v["shape"]).clone()
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True)
    ap.add_argument("--preset", required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--width", type=int, required=True)
    a = ap.parse_args()
    sd = read_safetensors(a.weights)
    model = build(a.preset, a.height, a.width)
    model.load_state_dict(sd, strict=True)
    total = sum(float(t.double().sum()) for k, t in model.state_dict().items()
                if not k.endswith("num_batches_tracked"))
    print(json.dumps({"keys": len(sd), "sum": total}))


if __name__ == "__main__":
    main()
