//! The tensor Adam/AdamW of `bkd_distill::optim` against `torch.optim.Adam`
//! and `torch.optim.AdamW` (the installed torch, through
//! `bkd_testsupport::python_command`): `scripts/adam_reference.py` draws
//! parameters and a gradient per step, runs PyTorch's optimiser (with
//! `clip_grad_norm_` where asked) and writes every intermediate value; we
//! replay the same gradients and learning rates and compare the parameters
//! after every step, the clip norms and the final moments (max |diff| ≤ 1e-6,
//! fp32).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bkd_distill::optim::{OptimConfig, OptimKind, Optimizer};
use tch::{Kind, Tensor};

const NAMES: [&str; 5] = ["conv.weight", "fc.weight", "fc.bias", "scale", "unused"];

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/adam_reference.py")
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size());
    (a - b).abs().max().double_value(&[])
}

fn run_case(cfg: OptimConfig, lrs: &[f64]) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let case = dir.path().join("case.safetensors");
    let lr_list: Vec<String> = lrs.iter().map(|x| format!("{x:e}")).collect();
    let kind = match cfg.kind {
        OptimKind::Adam => "adam",
        OptimKind::Adamw => "adamw",
    };
    let out = bkd_testsupport::python_command()
        .arg(script())
        .args(["--out", case.to_str().unwrap(), "--kind", kind])
        .args(["--lrs", &lr_list.join(",")])
        .args(["--weight-decay", &format!("{:e}", cfg.weight_decay)])
        .args(["--beta1", &cfg.betas[0].to_string()])
        .args(["--beta2", &cfg.betas[1].to_string()])
        .args(["--eps", &format!("{:e}", cfg.eps)])
        .args(["--clip", &cfg.clip_grad_norm.to_string()])
        .args(["--seed", "3"])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "reference script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want: BTreeMap<String, Tensor> = bkd_core::checkpoint::read_tensors(&case)
        .unwrap()
        .into_iter()
        .collect();
    let params: Vec<(String, Tensor)> = NAMES
        .iter()
        .map(|n| {
            let t = want[&format!("init.{n}")].copy().set_requires_grad(true);
            (n.to_string(), t)
        })
        .collect();
    let clip = cfg.clip_grad_norm;
    let mut opt = Optimizer::new(
        params
            .iter()
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect(),
        cfg,
    )
    .unwrap();
    let mut worst = 0.0f64;
    for (k, &lr) in lrs.iter().enumerate() {
        opt.zero_grad();
        for (n, p) in &params {
            if let Some(g) = want.get(&format!("grad.{k}.{n}")) {
                // ∂/∂p Σ p·g = g exactly.
                (p * g).sum(Kind::Float).backward();
            }
        }
        if clip > 0.0 {
            let norm = opt.clip_grad_norm(clip).unwrap();
            let r = want[&format!("norm.{k}")].double_value(&[]);
            assert!(
                (norm - r).abs() <= 1e-5 * r.max(1.0),
                "step {k}: norm {norm} vs {r}"
            );
        }
        opt.step(lr).unwrap();
        for (n, p) in &params {
            let d = max_diff(p, &want[&format!("param.{k}.{n}")]);
            assert!(d <= 1e-6, "step {k} {n}: max |diff| {d:e}");
            worst = worst.max(d);
        }
    }
    let state: BTreeMap<String, Tensor> = opt.state_tensors().into_iter().collect();
    for n in &NAMES[..4] {
        for m in ["exp_avg", "exp_avg_sq"] {
            let key = format!("{m}.{n}");
            let d = max_diff(&state[&key], &want[&key]);
            assert!(d <= 1e-6, "{key}: max |diff| {d:e}");
        }
        let key = format!("step.{n}");
        assert_eq!(state[&key].int64_value(&[]), want[&key].int64_value(&[]));
    }
    // `unused` never had a gradient: skipped, as PyTorch skips it.
    assert_eq!(state["step.unused"].int64_value(&[]), 0);
    assert!(params[4].1.equal(&want["init.unused"]));
    assert_eq!(opt.steps(), lrs.len() as i64);
    worst
}

#[test]
fn adam_matches_torch_with_l2_decay_and_clipping() {
    let cfg = OptimConfig {
        weight_decay: 1e-2,
        clip_grad_norm: 1.0,
        ..Default::default()
    };
    let worst = run_case(cfg, &[1e-2, 1e-2, 1e-2, 5e-3, 5e-3, 2.5e-3, 2.5e-3]);
    eprintln!("adam: max |diff| over 7 steps {worst:e}");
}

#[test]
fn adam_reference_defaults_match_torch() {
    let worst = run_case(OptimConfig::default(), &[1e-4; 6]);
    eprintln!("adam defaults: max |diff| over 6 steps {worst:e}");
}

#[test]
fn adamw_matches_torch() {
    let cfg = OptimConfig {
        kind: OptimKind::Adamw,
        weight_decay: 0.1,
        betas: [0.8, 0.99],
        eps: 1e-6,
        ..Default::default()
    };
    let worst = run_case(cfg, &[3e-2, 3e-2, 1e-2, 1e-2, 1e-2, 3e-3]);
    eprintln!("adamw: max |diff| over 6 steps {worst:e}");
}
