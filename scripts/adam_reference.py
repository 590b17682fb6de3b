#!/usr/bin/env python3
"""Reference trajectory of torch.optim.Adam / AdamW for bkd-distill's
optimiser parity test (crates/bkd-distill/tests/optim_parity.rs).

  adam_reference.py --out CASE.safetensors --kind adam|adamw --lrs 1e-3,1e-3,5e-4,...
      [--weight-decay W] [--beta1 B1] [--beta2 B2] [--eps E] [--clip C] [--seed S]

Builds a few float32 parameters with a fixed seed (one of them, `unused`,
never gets a gradient), draws one gradient per step, optionally clips the
global norm with torch.nn.utils.clip_grad_norm_, steps the optimiser at the
given learning rate of each step (len(--lrs) steps), and writes:

  init.<p>          the parameters before the first step
  grad.<k>.<p>      the raw gradient of step k (before clipping)
  param.<k>.<p>     the parameters after step k
  norm.<k>          clip_grad_norm_'s return value at step k (when --clip > 0)
  exp_avg.<p>, exp_avg_sq.<p>, step.<p>   the final optimiser state
"""
import argparse
import os
import sys
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tcp_reference import write_safetensors  # noqa: E402

SHAPES = {"conv.weight": (4, 3, 3, 3), "fc.weight": (5, 7), "fc.bias": (5,), "scale": (1,)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--kind", choices=["adam", "adamw"], default="adam")
    ap.add_argument("--lrs", required=True, help="comma-separated learning rate per step")
    ap.add_argument("--weight-decay", type=float, default=1e-7)
    ap.add_argument("--beta1", type=float, default=0.9)
    ap.add_argument("--beta2", type=float, default=0.999)
    ap.add_argument("--eps", type=float, default=1e-8)
    ap.add_argument("--clip", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    lrs = [float(x) for x in a.lrs.split(",")]
    torch.manual_seed(a.seed)
    params = {k: torch.randn(*s).requires_grad_(True) for k, s in SHAPES.items()}
    params["unused"] = torch.randn(3).requires_grad_(True)
    out = {f"init.{k}": p.detach().clone() for k, p in params.items()}
    cls = torch.optim.Adam if a.kind == "adam" else torch.optim.AdamW
    opt = cls(list(params.values()), lr=lrs[0], betas=(a.beta1, a.beta2), eps=a.eps,
              weight_decay=a.weight_decay, foreach=False)
    for k, lr in enumerate(lrs):
        opt.zero_grad(set_to_none=False)
        for name, p in params.items():
            if name == "unused":
                continue
            # Gradients of varied magnitude, some elements exactly zero.
            g = torch.randn(p.shape) * (10.0 ** (k % 3 - 1))
            g[g.abs() < 0.1] = 0.0
            p.grad = g.clone()
            out[f"grad.{k}.{name}"] = g
        if a.clip > 0:
            out[f"norm.{k}"] = torch.nn.utils.clip_grad_norm_(list(params.values()), a.clip)
        for group in opt.param_groups:
            group["lr"] = lr
        opt.step()
        for name, p in params.items():
            out[f"param.{k}.{name}"] = p.detach().clone()
    for name, p in params.items():
        st = opt.state.get(p, {})
        if st:
            out[f"exp_avg.{name}"] = st["exp_avg"].clone()
            out[f"exp_avg_sq.{name}"] = st["exp_avg_sq"].clone()
            out[f"step.{name}"] = st["step"].to(torch.int64).reshape(())
    write_safetensors(out, a.out)


if __name__ == "__main__":
    main()
