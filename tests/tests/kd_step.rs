//! One distillation step of every variant, across all crates, on a batch
//! that the real reader built from synthetic clips: a frozen teacher in
//! eval mode, a student in train mode, the IB module (M1), the waypoint
//! attention and safety kernel (M2), every loss, the composite objective,
//! backward and one optimiser step. It checks where gradients go
//! (`reference/method.md`): none into the teacher, L_IB into the IB module,
//! L_z and L_w into the student, and that the teacher is left bit-identical.

use bkd_buckets::ib::{IbConfig, InformationBottleneck};
use bkd_buckets::spec::PlanningStates;
use bkd_core::losses::ib::{IB_BETA, l_z, vib_loss};
use bkd_core::losses::swd::{Ties, attention_neg_entropy, attention_weighted_l1, ranking_loss};
use bkd_core::losses::task::{TaskLossConfig, TaskOutputs, TaskTargets, task_loss};
use bkd_core::objective::{KdTerms, ObjectiveWeights, Variant, objective};
use bkd_data::{Batch, BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};
use bkd_swd::attention::{WaypointAttention, WaypointAttentionConfig, measurements_from_state};
use bkd_swd::config::SafetyKernelConfig;
use bkd_swd::kernel::{Obstacles, safety_kernel};
use bkd_tcp::config::Preset;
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
    let mut t_vs = nn::VarStore::new(Device::Cpu);
    let teacher = bkd_tcp::model::Tcp::new(
        t_vs.root(),
        &Preset::Tcp10m.config().with_input(H as i64, W as i64),
    )?;
    t_vs.freeze();
    let s_vs = nn::VarStore::new(Device::Cpu);
    let student = bkd_tcp::model::Tcp::new(
        s_vs.root(),
        &Preset::Tcp5m.config().with_input(H as i64, W as i64),
    )?;
    let kd_vs = nn::VarStore::new(Device::Cpu);
    let teacher_before = snapshot(&t_vs);

    let t_out = tch::no_grad(|| teacher.forward_t(&b.image, &b.state, &b.target_point, false));
    let s_out = student.forward_t(&b.image, &b.state, &b.target_point, true);

    let task_cfg = TaskLossConfig {
        waypoints: spec.task_waypoint_term,
        ..TaskLossConfig::default()
    };
    let task = task_loss(
        &TaskOutputs {
            pred_wp: &s_out.pred_wp,
            pred_speed: &s_out.pred_speed,
            value_traj: &s_out.pred_value_traj,
            value_ctrl: &s_out.pred_value_ctrl,
            features_traj: &s_out.pred_features_traj,
            features_ctrl: &s_out.pred_features_ctrl,
            action_logits: &s_out.action_index,
            future_action_logits: &s_out.future_action_index,
            future_features: &s_out.future_feature,
        },
        &TaskTargets {
            waypoints: &b.waypoints,
            speed: &b.speed,
            value: &b.expert_value,
            features: &b.expert_features,
            action_index: &b.action_index,
            future_action_index: &b.future_action_index,
            future_features: &b.future_features,
            has_expert: &b.has_expert,
        },
        &task_cfg,
    )?;
    let mut terms = KdTerms {
        l_task: Some(task.total),
        ..KdTerms::default()
    };

    let mut ib = None;
    if spec.m1 {
        let states = match spec.states {
            Some("plankd") => PlanningStates::plankd(),
            _ => PlanningStates::bucketkd(),
        };
        let labels = states.labels(&b.facts)?;
        let cfg = IbConfig::for_taps(&t_out.layer2.size(), &s_out.layer2.size(), &states)?;
        let module = InformationBottleneck::new(kd_vs.root() / "ib", &cfg)?;
        let pair = module.forward_pair(&t_out.layer2, &s_out.layer2, true)?;
        let vib = vib_loss(
            &pair.teacher.mu,
            &pair.teacher.sigma,
            &pair.teacher.logits,
            &labels,
            IB_BETA,
        )?;
        terms.l_ib = Some(vib.total);
        terms.l_z = Some(l_z(&pair.teacher.z, &pair.student.z)?);
        ib = Some(module);
    }

    if spec.distill {
        let t = b.waypoints.size()[1];
        let a = if spec.uniform_attention {
            Tensor::full(
                [b.len() as i64, t],
                1.0 / t as f64,
                (Kind::Float, Device::Cpu),
            )
        } else {
            let att =
                WaypointAttention::new(kd_vs.root() / "swd", &WaypointAttentionConfig::default())?;
            let (command, speed) = measurements_from_state(&b.state)?;
            att.forward_t(&b.bev, &command, &speed, &b.waypoints, true)?
                .attention
        };
        if spec.m2 {
            let kcfg = match spec.psi_kernel {
                Some("distance") => SafetyKernelConfig::plankd(),
                _ => SafetyKernelConfig::bucketkd(),
            };
            let psi = safety_kernel(
                &b.waypoints,
                Obstacles {
                    pos: &b.obstacle_pos,
                    vel: &b.obstacle_vel,
                    mask: &b.obstacle_mask,
                },
                &kcfg,
            )?;
            assert!(psi.isfinite().all().int64_value(&[]) == 1, "ψ not finite");
            terms.l_rank = Some(ranking_loss(
                &a,
                &psi,
                spec.margin.unwrap_or(0.0),
                Ties::Printed,
            )?);
            terms.l_e = Some(attention_neg_entropy(&a)?);
        }
        terms.l_w = Some(attention_weighted_l1(&a, &s_out.pred_wp, &t_out.pred_wp)?);
        terms.l_w_star = Some(attention_weighted_l1(&a, &s_out.pred_wp, &b.waypoints)?);
    }

    let obj = objective(variant, &ObjectiveWeights::default(), &terms)?;
    let total = obj.total.double_value(&[]);
    assert!(total.is_finite(), "{}: L = {total}", variant.name());

    // One optimiser over the student and the KD modules: each weight is
    // stepped once.
    let mut opt = nn::Adam::default().build(&s_vs, 1e-3)?;
    let mut kd_opt = (!kd_vs.trainable_variables().is_empty())
        .then(|| nn::Adam::default().build(&kd_vs, 1e-3))
        .transpose()?;
    opt.zero_grad();
    if let Some(o) = kd_opt.as_mut() {
        o.zero_grad();
    }
    obj.total.backward();

    // No gradient reaches the teacher.
    for (k, v) in t_vs.variables() {
        assert!(!v.grad().defined(), "teacher {k} got a gradient");
    }
    assert!(
        any_grad(&s_vs),
        "{}: no gradient in the student",
        variant.name()
    );
    if ib.is_some() {
        // L_IB trains the IB module (its decoder has no other source).
        let dec = kd_vs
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
        let swd_grads = kd_vs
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
    for ((k, before), (_, after)) in teacher_before.iter().zip(snapshot(&t_vs)) {
        assert!(before.equal(&after), "teacher {k} changed");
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
