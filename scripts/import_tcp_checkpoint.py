#!/usr/bin/env python3
"""Converts a PyTorch / Lightning TCP checkpoint to a safetensors file that
`bkd` loads strictly (keys as the Bench2Drive reference names them).

    python3 scripts/import_tcp_checkpoint.py IN.ckpt OUT.safetensors [--allow-pickle] [--dtype f32|keep]

Steps: torch.load(map_location='cpu', weights_only=True) (with
--allow-pickle, weights_only=False: only for checkpoints you trust, e.g.
Lightning files holding pickled hyper-parameters); take ckpt['state_dict']
when present (Lightning), else the dict itself; strip the 'model.' prefix
the Lightning module adds; drop 'num_batches_tracked' buffers (no weights);
cast floating tensors to float32 (unless --dtype keep); refuse NaN /
infinite values (also those a cast to float32 makes) and negative
running_var, naming the key (integer tensors are written as they are, and
bkd's loader refuses one where the model has a float); write safetensors
atomically. Prints the number of tensors and parameters written.
"""
import argparse
import os
import sys
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tcp_reference import write_safetensors  # noqa: E402


def convert(ckpt, keep_dtype=False):
    sd = ckpt.get("state_dict", ckpt) if isinstance(ckpt, dict) else None
    if not isinstance(sd, dict):
        raise SystemExit("checkpoint holds no state_dict (a dict of tensors)")
    out = {}
    for k, v in sd.items():
        if not torch.is_tensor(v):
            raise SystemExit(f"state_dict entry '{k}' is not a tensor ({type(v).__name__})")
        if k.startswith("model."):
            k = k[len("model."):]
        if k.endswith("num_batches_tracked"):
            continue
        if k in out:
            raise SystemExit(f"key '{k}' appears twice after stripping 'model.'")
        if v.is_floating_point() and not keep_dtype:
            v = v.float()
        if v.is_floating_point():
            bad = int((~torch.isfinite(v)).sum())
            if bad:
                raise SystemExit(f"state_dict entry '{k}': {bad} of {v.numel()} values are "
                                 f"NaN or infinite (as {str(v.dtype).replace('torch.', '')})")
            if k.endswith("running_var") and bool((v < 0).any()):
                raise SystemExit(f"state_dict entry '{k}': negative BatchNorm variance")
        out[k] = v.contiguous()
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--allow-pickle", action="store_true",
                    help="torch.load(weights_only=False); only for trusted files")
    ap.add_argument("--dtype", choices=["f32", "keep"], default="f32")
    a = ap.parse_args()
    try:
        ckpt = torch.load(a.input, map_location="cpu", weights_only=not a.allow_pickle)
    except FileNotFoundError:
        raise SystemExit(f"{a.input}: no such file")
    except Exception as e:  # noqa: BLE001 - report any unpickling failure plainly
        hint = "" if a.allow_pickle else " (a trusted Lightning file may need --allow-pickle)"
        raise SystemExit(f"{a.input}: cannot load: {e}{hint}")
    sd = convert(ckpt, keep_dtype=a.dtype == "keep")
    write_safetensors(sd, a.output)
    n = sum(v.numel() for k, v in sd.items() if "running_" not in k)
    print(f"wrote {a.output}: {len(sd)} tensors, {n} parameters")


if __name__ == "__main__":
    main()
