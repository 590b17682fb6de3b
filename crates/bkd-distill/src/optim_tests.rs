//! Tests of the optimiser (beside `optim.rs`).

use super::*;
use tch::Device;

/// A leaf tensor with gradients on (shared with `optim_groups`' tests).
pub(crate) fn param(v: &[f32]) -> Tensor {
    Tensor::from_slice(v).set_requires_grad(true)
}

/// Sets `p`'s gradient to `g`.
pub(crate) fn set_grad(p: &Tensor, g: &[f32]) {
    // d/dp of sum(p * g) is g.
    let mut q = p.shallow_clone();
    q.zero_grad();
    (p * Tensor::from_slice(g)).sum(Kind::Float).backward();
}

/// An optimiser over `params` (shallow clones, by name) with `cfg`.
fn over(params: &[(&str, &Tensor)], cfg: OptimConfig) -> Optimizer {
    Optimizer::new(
        params
            .iter()
            .map(|(n, t)| (n.to_string(), t.shallow_clone()))
            .collect(),
        cfg,
    )
    .unwrap()
}

#[test]
fn first_adam_step_by_hand() {
    // t = 1: m = (1-β1) g, v = (1-β2) g², m̂ = g, v̂ = g²,
    // θ ← θ − η g / (|g| + ε) with g already holding λθ.
    let p = param(&[1.0, -2.0]);
    let cfg = OptimConfig {
        lr: 0.1,
        weight_decay: 0.5,
        ..Default::default()
    };
    let mut o = Optimizer::new(vec![("p".into(), p.shallow_clone())], cfg).unwrap();
    set_grad(&p, &[0.5, 0.25]);
    o.step(0.1).unwrap();
    let g: [f64; 2] = [0.5 + 0.5 * 1.0, 0.25 + 0.5 * -2.0];
    let want = [
        1.0 - 0.1 * g[0] / (g[0].abs() + 1e-8),
        -2.0 - 0.1 * g[1] / (g[1].abs() + 1e-8),
    ];
    let got = Vec::<f32>::try_from(&p).unwrap();
    for (a, b) in got.iter().zip(want) {
        assert!((f64::from(*a) - b).abs() < 1e-6, "{got:?} vs {want:?}");
    }
    assert_eq!(o.steps(), 1);
}

#[test]
fn adamw_decays_the_weight_not_the_gradient() {
    let p = param(&[2.0]);
    let cfg = OptimConfig {
        kind: OptimKind::Adamw,
        weight_decay: 0.5,
        ..Default::default()
    };
    let mut o = Optimizer::new(vec![("p".into(), p.shallow_clone())], cfg).unwrap();
    set_grad(&p, &[1.0]);
    o.step(0.1).unwrap();
    // θ·(1 − 0.05) − 0.1·1/(1 + ε)
    let want = 2.0 * 0.95 - 0.1 / (1.0 + 1e-8);
    assert!((p.double_value(&[0]) - want).abs() < 1e-6);
}

#[test]
fn params_without_grad_are_skipped() {
    let a = param(&[1.0]);
    let b = param(&[3.0]);
    let mut o = over(&[("a", &a), ("b", &b)], OptimConfig::default());
    set_grad(&a, &[1.0]);
    o.step(1e-2).unwrap();
    assert_eq!(b.double_value(&[0]), 3.0);
    assert_ne!(a.double_value(&[0]), 1.0);
    let st: BTreeMap<_, _> = o.state_tensors().into_iter().collect();
    assert_eq!(st["step.a"].int64_value(&[]), 1);
    assert_eq!(st["step.b"].int64_value(&[]), 0);
}

#[test]
fn rejects_bad_params_and_config() {
    let a = param(&[1.0]);
    let e = Optimizer::new(
        vec![
            ("a".into(), a.shallow_clone()),
            ("a".into(), a.shallow_clone()),
        ],
        OptimConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("'a' given twice"), "{e}");
    let frozen = Tensor::from_slice(&[1.0f32]);
    let e = Optimizer::new(vec![("t".into(), frozen)], OptimConfig::default()).unwrap_err();
    assert!(e.to_string().contains("'t' does not require grad"), "{e}");
    let cfg = OptimConfig {
        betas: [0.9, 1.0],
        ..Default::default()
    };
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("optim.betas")
    );
    let cfg: std::result::Result<OptimConfig, _> = toml::from_str("lr = 1e-3\nmomentum = 0.9");
    assert!(cfg.is_err());
    let cfg: OptimConfig = toml::from_str("kind = \"adamw\"\nlr = 1e-3").unwrap();
    assert_eq!(cfg.kind, OptimKind::Adamw);
    assert_eq!(cfg.weight_decay, 1e-7);
}

#[test]
fn clip_and_norm_follow_pytorch() {
    let a = param(&[0.0, 0.0]);
    let b = param(&[0.0]);
    let mut o = over(&[("a", &a), ("b", &b)], OptimConfig::default());
    set_grad(&a, &[3.0, 0.0]);
    set_grad(&b, &[4.0]);
    assert!((o.grad_norm().unwrap() - 5.0).abs() < 1e-6);
    let before = o.clip_grad_norm(1.0).unwrap();
    assert!((before - 5.0).abs() < 1e-6);
    let coef = 1.0 / (5.0 + 1e-6);
    assert!((a.grad().double_value(&[0]) - 3.0 * coef).abs() < 1e-6);
    assert!((o.grad_norm().unwrap() - 1.0).abs() < 1e-5);
    // Below the limit: unchanged (coefficient clamped to 1).
    let n = o.clip_grad_norm(10.0).unwrap();
    assert!((o.grad_norm().unwrap() - n).abs() < 1e-7);
    assert!(o.grads_finite().unwrap());
    set_grad(&b, &[f32::NAN]);
    assert!(!o.grads_finite().unwrap());
    assert_eq!(o.non_finite_grads().unwrap(), vec!["b".to_string()]);
    assert!(o.grad_norm().unwrap().is_nan());
}

#[test]
fn state_round_trip_continues_identically() {
    let make = || {
        let p = Tensor::from_slice(&[0.5f32, -1.5, 2.0]).set_requires_grad(true);
        let o = Optimizer::new(
            vec![("w".into(), p.shallow_clone())],
            OptimConfig::default(),
        )
        .unwrap();
        (p, o)
    };
    let grads = [
        [0.1f32, -0.2, 0.3],
        [0.3, 0.1, -0.5],
        [-0.2, 0.4, 0.1],
        [0.05, 0.0, 0.2],
    ];
    let (p1, mut o1) = make();
    for g in &grads {
        set_grad(&p1, g);
        o1.step(1e-2).unwrap();
    }
    let (p2, mut o2) = make();
    for g in &grads[..2] {
        set_grad(&p2, g);
        o2.step(1e-2).unwrap();
    }
    let saved: Vec<(String, Tensor)> = o2
        .state_tensors()
        .into_iter()
        .map(|(k, t)| (k, t.copy()))
        .collect();
    let w = p2.copy();
    let (p3, mut o3) = make();
    tch::no_grad(|| p3.shallow_clone().copy_(&w));
    o3.load_state_tensors(saved).unwrap();
    assert_eq!(o3.steps(), 2);
    for g in &grads[2..] {
        set_grad(&p3, g);
        o3.step(1e-2).unwrap();
    }
    assert!(p1.equal(&p3), "{p1} vs {p3}");
}

#[test]
fn load_is_strict() {
    let p = Tensor::zeros([2, 3], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let mut o = Optimizer::new(vec![("w".into(), p)], OptimConfig::default()).unwrap();
    let mut st = o.state_tensors();
    st.retain(|(k, _)| k != "exp_avg_sq.w");
    st.push((
        "exp_avg.w".into(),
        Tensor::zeros([3, 2], (Kind::Float, Device::Cpu)),
    ));
    st.push((
        "exp_avg.v".into(),
        Tensor::zeros([1], (Kind::Float, Device::Cpu)),
    ));
    let e = o.load_state_tensors(st).unwrap_err().to_string();
    for needle in [
        "missing 'exp_avg_sq.w'",
        "'exp_avg.w' has shape [3, 2]",
        "unexpected 'exp_avg.v'",
    ] {
        assert!(e.contains(needle), "{needle} not in {e}");
    }
}

#[test]
fn accumulation_counts_micro_batches() {
    let mut a = Accumulation::new(3);
    assert!((a.loss_scale() - 1.0 / 3.0).abs() < 1e-15);
    let steps: Vec<bool> = (0..6).map(|_| a.micro_step()).collect();
    assert_eq!(steps, [false, false, true, false, false, true]);
    a.micro_step();
    assert_eq!(a.pending(), 1);
    a.reset();
    assert_eq!(a.pending(), 0);
}

/// The fused pass and the op-by-op update give the same bits: Adam with
/// and without L2 decay, AdamW, over lengths that leave every vector tail
/// (1 … 67 elements) and three larger ones, for several steps at a changing rate.
#[test]
fn fused_update_is_the_op_by_op_update_bit_for_bit() {
    let sizes: Vec<usize> = (1..68).chain([1000, 70_001, 300_007]).collect();
    for (kind, wd) in [
        (OptimKind::Adam, 1e-7),
        (OptimKind::Adam, 0.0),
        (OptimKind::Adamw, 1e-2),
        (OptimKind::Adam, 0.3),
    ] {
        tch::manual_seed(7);
        let inits: Vec<Tensor> = sizes
            .iter()
            .map(|&n| Tensor::randn([n as i64], (Kind::Float, Device::Cpu)))
            .collect();
        let grads: Vec<Vec<Tensor>> = (0..4)
            .map(|_| {
                sizes
                    .iter()
                    .map(|&n| Tensor::randn([n as i64], (Kind::Float, Device::Cpu)) * 3.0)
                    .collect()
            })
            .collect();
        let cfg = OptimConfig {
            kind,
            weight_decay: wd,
            ..OptimConfig::default()
        };
        let run = |fused: bool| {
            let params: Vec<(String, Tensor)> = inits
                .iter()
                .enumerate()
                .map(|(k, t)| (format!("p{k}"), t.copy().set_requires_grad(true)))
                .collect();
            let named: Vec<(&str, &Tensor)> = params.iter().map(|(n, t)| (n.as_str(), t)).collect();
            let mut opt = over(&named, cfg.clone());
            opt.set_fused(fused);
            for (step, gs) in grads.iter().enumerate() {
                for ((_, p), g) in params.iter().zip(gs) {
                    let mut q = p.shallow_clone();
                    q.zero_grad();
                    (p * g).sum(Kind::Float).backward();
                }
                opt.step(1e-3 / (1.0 + step as f64)).unwrap();
            }
            (params, opt.state_tensors())
        };
        let (a, sa) = run(true);
        let (b, sb) = run(false);
        for ((n, x), (_, y)) in a.iter().zip(&b) {
            assert!(
                x.equal(y),
                "{kind:?} wd {wd}: {n} ({} elements) differs",
                x.numel()
            );
        }
        for ((n, x), (_, y)) in sa.iter().zip(&sb) {
            assert!(x.equal(y), "{kind:?} wd {wd}: state {n} differs");
        }
    }
}

/// A parameter the fused pass does not apply to (not contiguous) is
/// updated op by op, and a fused update bumps the version counter as an
/// in-place op does (autograd sees the change).
#[test]
fn fused_update_falls_back_and_bumps_the_version() {
    let base = Tensor::randn([4, 6], (Kind::Float, Device::Cpu));
    let strided = base.copy().tr().set_requires_grad(true);
    assert!(!strided.is_contiguous());
    let flat = Tensor::randn([24], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let mut opt = over(&[("t", &strided), ("f", &flat)], OptimConfig::default());
    let before = flat.copy();
    let out = (&strided * 2.0).sum(Kind::Float) + (&flat * &flat).sum(Kind::Float);
    out.backward();
    // A graph that saved `flat` (for flat²'s backward) must see the update.
    let held = &flat * &flat;
    opt.step(1e-2).unwrap();
    assert!(!flat.equal(&before), "updated");
    // The strided one went op by op: as an optimiser that never fuses.
    let again = base.copy().tr().set_requires_grad(true);
    let mut ops = over(&[("t", &again)], OptimConfig::default());
    ops.set_fused(false);
    (&again * 2.0).sum(Kind::Float).backward();
    ops.step(1e-2).unwrap();
    assert!(
        strided.equal(&again),
        "the strided parameter is updated op by op"
    );
    assert!(!strided.equal(&base.tr()), "and updated (a copy of base)");
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        held.sum(Kind::Float).f_backward()
    }));
    assert!(
        matches!(r, Ok(Err(_)) | Err(_)),
        "backward through a graph that saved the old parameter must fail"
    );
}
