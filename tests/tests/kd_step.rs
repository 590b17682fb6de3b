//! One distillation step of every variant, across all crates, on a batch
//! that the real reader built from synthetic clips, through the library's
//! step (`bkd_distill::step::Distiller`): a frozen teacher in eval mode, a
//! student in train mode, the IB module (M1), the waypoint attention and
//! safety kernel (M2), every loss, the composite objective, backward and
//! one optimiser step. It checks where gradients go
//! (docs/method.md, "Roles" and "Information bottleneck"): none into the teacher, L_IB into the IB module,
//! L_z and L_w into the student, and that the teacher is left bit-identical.

use bkd_data::{Batch, BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};
use bkd_distill::objective::Variant;
use bkd_distill::step::{Distiller, KdConfig};
use bkd_tcp::FrozenTcp;
use bkd_tcp::config::Preset;
use bkd_tcp::weights::TcpModel;
use std::sync::Arc;
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor, nn};

const H: usize = 64;
const W: usize = 224;

fn batch() -> anyhow::Result<Batch> {
    let dir = tempfile::tempdir()?;
    bkd_tests::record_clips(dir.path(), 2, 34, 21)?;
    let cfg = DataConfig {
        image: ImageConfig {
            height: H,
            width: W,
            ..ImageConfig::default()
        },
        bev: BevConfig {
            size: 40,
            resolution: 1.0,
            ..BevConfig::default()
        },
        strict: true,
        ..DataConfig::default()
    };
    let ds = Arc::new(Dataset::open(dir.path(), cfg)?);
    let loader = Loader::new(
        ds,
        LoaderConfig {
            batch_size: 4,
            shuffle: true,
            ..LoaderConfig::default()
        },
    )?;
    let b = loader
        .epoch(0)
        .next()
        .ok_or_else(|| anyhow::anyhow!("no batch"))??;
    Ok(b)
}

fn snapshot(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<_> = vs
        .variables()
        .into_iter()
        .map(|(k, t)| (k, t.detach().copy()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn any_grad(vs: &nn::VarStore) -> bool {
    vs.trainable_variables().iter().any(|t| {
        let g = t.grad();
        g.defined() && g.abs().sum(Kind::Float).double_value(&[]) > 0.0
    })
}

fn step(variant: Variant, b: &Batch) -> anyhow::Result<()> {
    let spec = variant.spec();
    tch::manual_seed(7);
    // Teacher: a frozen TCP in eval mode (a 10.3M keeps the test fast; the
    // 26.6M has the same structure and layer2 width).
    let teacher = spec
        .distill
        .then(|| {
            TcpModel::new(
                &Preset::Tcp10m.config().with_input(H as i64, W as i64),
                Device::Cpu,
            )
            .map(FrozenTcp::new)
        })
        .transpose()?;
    let student = TcpModel::new(
        &Preset::Tcp5m.config().with_input(H as i64, W as i64),
        Device::Cpu,
    )?;
    let d = Distiller::new(variant, &KdConfig::default(), student, teacher, None)?;
    let teacher_before = d.teacher().map(|t| snapshot(t.vars()));

    let out = d.loss(b, None, true)?;
    let parts = out.objective.parts()?;
    let total = parts[0].value;
    assert!(total.is_finite(), "{}: L = {total}", variant.name());
    let names: Vec<_> = parts.iter().skip(1).map(|p| p.name).collect();
    let want: Vec<&str> = [
        ("l_w", spec.distill),
        ("l_w_star", spec.distill),
        ("l_ib", spec.m1),
        ("l_z", spec.m1),
        ("l_rank", spec.m2),
        ("l_e", spec.m2),
        ("l_task", true),
    ]
    .into_iter()
    .filter_map(|(n, on)| on.then_some(n))
    .collect();
    assert_eq!(names, want, "{variant}");

    // One optimiser over the student and the KD modules: each weight is
    // stepped once.
    let params = d.parameters();
    let mut opt = nn::Adam::default().build(&d.student.vs, 1e-3)?;
    let mut kd_opt = (!d.kd.vs.trainable_variables().is_empty())
        .then(|| nn::Adam::default().build(&d.kd.vs, 1e-3))
        .transpose()?;
    opt.zero_grad();
    if let Some(o) = kd_opt.as_mut() {
        o.zero_grad();
    }
    out.objective.total.backward();

    // No gradient reaches the teacher.
    if let Some(t) = d.teacher() {
        for (k, v) in t.vars().variables() {
            assert!(!v.grad().defined(), "teacher {k} got a gradient");
            assert!(!v.requires_grad(), "teacher {k} is not frozen");
        }
    }
    assert!(
        any_grad(&d.student.vs),
        "{}: no gradient in the student",
        variant.name()
    );
    assert!(
        params
            .iter()
            .all(|(k, _)| k.starts_with("student.") || k.starts_with("kd."))
    );
    if d.kd.ib.is_some() {
        // L_IB trains the IB module (its decoder has no other source).
        let dec =
            d.kd.vs
                .variables()
                .into_iter()
                .filter(|(k, _)| k.starts_with("ib.") && k.contains("decoder"))
                .collect::<Vec<_>>();
        assert!(!dec.is_empty(), "no IB decoder variables found");
        assert!(
            dec.iter().all(|(_, v)| v.grad().defined()),
            "IB decoder got no gradient from L_IB"
        );
    }
    if spec.m2 && !spec.uniform_attention {
        let swd_grads =
            d.kd.vs
                .variables()
                .into_iter()
                .filter(|(k, _)| k.starts_with("swd."))
                .any(|(_, v)| v.grad().defined());
        assert!(swd_grads, "attention module got no gradient");
    }
    opt.step();
    if let Some(o) = kd_opt.as_mut() {
        o.step();
    }

    // The frozen, eval-mode teacher is untouched (weights and BN statistics).
    if let (Some(before), Some(t)) = (teacher_before, d.teacher()) {
        for ((k, before), (_, after)) in before.iter().zip(snapshot(t.vars())) {
            assert!(before.equal(&after), "teacher {k} changed");
        }
    }
    Ok(())
}

#[test]
fn every_variant_takes_one_step() -> anyhow::Result<()> {
    let b = batch()?;
    assert_eq!(b.image.size(), [4, 3, H as i64, W as i64]);
    for v in Variant::ALL {
        step(v, &b)?;
    }
    Ok(())
}
