//! Distillation that reaches the student (issue 35; docs/method.md,
//! "Gradient shares"), on tiny models and 8 fixed samples of synthetic
//! clips, CPU, seconds each:
//!
//! - with the task terms off (`alpha_task = 0`, `alpha_w_star = 0`) and only
//!   the KD terms on, every distillation variant moves the student's
//!   waypoints toward the frozen teacher's: their mean distance on the
//!   fixed samples is at least halved within [`STEPS`] steps, under the
//!   literal reading and under the new one;
//! - every KD term reaches what it should train, and only that: `L_w` and
//!   `L_z` the student's backbone, `L_IB` the IB, `L_rank` and `L_e` the
//!   attention (never the student);
//! - M1 alone (`L_IB` + `L_z`, no waypoint term) moves the student's tap
//!   toward the teacher's, and under the literal reading its gradient on
//!   the student's backbone is a small share of the plain objective's,
//!   which the new reading (`relative_l1`) raises.

use bkd_buckets::loss::ZDistance;
use bkd_data::{Batch, BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};
use bkd_distill::grad_norms::term_grad_norms;
use bkd_distill::objective::Variant;
use bkd_distill::optim::{OptimConfig, Optimizer};
use bkd_distill::readings::{AttentionTraining, M1Reading};
use bkd_distill::step::{Distiller, KdConfig};
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, TcpConfig};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use tch::{Device, Kind};

/// The tests reseed libtorch's process-wide generator: they take turns.
static GLOBAL_RNG: Mutex<()> = Mutex::new(());

fn rng_turn() -> MutexGuard<'static, ()> {
    GLOBAL_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

const H: i64 = 32;
const W: i64 = 96;
/// Steps each waypoint transfer gets.
const STEPS: i64 = 12;
/// Steps the M1-only transfer gets (features move more slowly than
/// waypoints under `L_w`).
const M1_STEPS: i64 = 20;
const LR: f64 = 3e-3;

fn tiny(width: i64) -> TcpConfig {
    TcpConfig {
        resnet_blocks: [1, 1, 1, 1],
        resnet_width: width,
        fc_dim: 64,
        measurement_dim: 16,
        join_dim: 32,
        hidden_dim: 32,
        pred_len: 4,
        dropout: 0.0,
        image_height: H,
        image_width: W,
    }
}

fn data_cfg() -> DataConfig {
    DataConfig {
        image: ImageConfig {
            height: H as usize,
            width: W as usize,
            ..ImageConfig::default()
        },
        bev: BevConfig {
            size: 24,
            resolution: 1.0,
            ..BevConfig::default()
        },
        strict: true,
        ..DataConfig::default()
    }
}

/// Small attention, and only the KD terms: no task terms, no expert term.
fn kd_only() -> KdConfig {
    let mut kd = KdConfig::default();
    kd.attention.stem_channels = 8;
    kd.attention.stage_channels = vec![8, 16, 16];
    kd.attention.bev_feature = 16;
    kd.attention.query_hidden = vec![32];
    kd.attention.key_hidden = vec![16];
    kd.attention.d = 16;
    kd.weights.alpha_task = 0.0;
    kd.weights.alpha_w_star = 0.0;
    kd
}

/// The new reading (docs/method.md, "Objective as implemented"): PlanKD's
/// M1 routing with the relative L1, the attention trained by `L_rank` and
/// `L_e` only.
fn new_reading(mut kd: KdConfig) -> KdConfig {
    kd.m1 = M1Reading {
        l_z_distance: ZDistance::RelativeL1,
        ..M1Reading::plankd()
    };
    kd.m2.attention_trained_by = AttentionTraining::RankAndEntropy;
    kd
}

/// The synthetic clips of every test of this binary, recorded once (the
/// folder lives as long as the process).
fn clips() -> anyhow::Result<&'static Path> {
    static DIR: OnceLock<Result<tempfile::TempDir, String>> = OnceLock::new();
    let dir = DIR.get_or_init(|| {
        let d = tempfile::tempdir().map_err(|e| e.to_string())?;
        bkd_tests::record_clips(d.path(), 2, 34, 5).map_err(|e| e.to_string())?;
        Ok(d)
    });
    match dir {
        Ok(d) => Ok(d.path()),
        Err(e) => Err(anyhow::anyhow!("recording the clips: {e}")),
    }
}

/// The first 8 samples of the clips, as one fixed batch.
fn fixed_batch() -> anyhow::Result<Batch> {
    let root: PathBuf = clips()?.to_path_buf();
    let ds = Arc::new(Dataset::open(&root, data_cfg())?);
    let loader = Loader::new(
        ds,
        LoaderConfig {
            batch_size: 8,
            shuffle: false,
            ..LoaderConfig::default()
        },
    )?;
    Ok(loader
        .epoch(0)
        .next()
        .ok_or_else(|| anyhow::anyhow!("no batch"))??)
}

fn distiller(variant: Variant, kd: &KdConfig) -> anyhow::Result<Distiller> {
    tch::manual_seed(3);
    let student = TcpModel::new(&tiny(8), Device::Cpu)?;
    let teacher = FrozenTcp::new(TcpModel::new(&tiny(16), Device::Cpu)?);
    Ok(Distiller::new(variant, kd, student, Some(teacher), None)?)
}

/// Mean L2 distance (m) between the student's and the teacher's waypoints
/// on `b`, both in evaluation mode.
fn wp_distance(d: &Distiller, b: &Batch) -> anyhow::Result<f64> {
    let x = b.tcp_input();
    let t = d.teacher_outputs(&x)?.expect("a teacher").pred_wp;
    let s = tch::no_grad(|| d.student.model.forward(&x, false).pred_wp);
    Ok((s - t)
        .square()
        .sum_dim_intlist(-1, false, Kind::Float)
        .sqrt()
        .mean(Kind::Float)
        .double_value(&[]))
}

/// Relative distance of the student's IB input to the teacher's:
/// `‖X^S − X^T‖ / ‖X^T‖` (the layer2 taps averaged over channels).
fn tap_distance(d: &Distiller, b: &Batch) -> anyhow::Result<f64> {
    let x = b.tcp_input();
    let xt = d
        .teacher_outputs(&x)?
        .expect("a teacher")
        .ib_input
        .expect("an M1 variant");
    let s = tch::no_grad(|| d.student.model.forward(&x, false));
    let xs = bkd_buckets::ib::tap_features(&s.layer2, "student")?;
    Ok(((xs - &xt).norm() / xt.norm()).double_value(&[]))
}

/// `steps` steps of the run's optimiser (default groups, student rate LR).
fn train(d: &Distiller, b: &Batch, steps: i64) -> anyhow::Result<()> {
    let mut opt = Optimizer::new(
        d.parameters(),
        OptimConfig {
            lr: LR,
            ..OptimConfig::default()
        },
    )?;
    for step in 0..steps {
        tch::manual_seed(step);
        opt.zero_grad();
        let out = d.loss(b, None, true)?;
        out.objective.total.backward();
        let v = out.objective.parts()?[0].value;
        anyhow::ensure!(v.is_finite(), "step {step}: objective {v}");
        opt.step(LR)?;
    }
    Ok(())
}

const DISTILLING: [Variant; 4] = [
    Variant::Plankd,
    Variant::Bucketkd,
    Variant::BucketkdM1,
    Variant::BucketkdM2,
];

/// With only its KD terms, `variant` halves the distance of the student's
/// waypoints to the teacher's within [`STEPS`] steps, under both readings.
fn moves_the_student_toward_the_teacher(v: Variant) -> anyhow::Result<()> {
    let _turn = rng_turn();
    let b = fixed_batch()?;
    for (reading, kd) in [("literal", kd_only()), ("new", new_reading(kd_only()))] {
        let d = distiller(v, &kd)?;
        let before = wp_distance(&d, &b)?;
        train(&d, &b, STEPS)?;
        let after = wp_distance(&d, &b)?;
        println!("{v}/{reading}: {before:.4} -> {after:.4} m");
        assert!(
            after <= 0.5 * before,
            "{v} ({reading}): the KD terms moved the student's waypoints from \
             {before:.4} m to {after:.4} m of the teacher's in {STEPS} steps \
             (needs at most half)"
        );
    }
    Ok(())
}

#[test]
fn plankd_moves_the_student_toward_the_teacher() -> anyhow::Result<()> {
    moves_the_student_toward_the_teacher(Variant::Plankd)
}

#[test]
fn bucketkd_moves_the_student_toward_the_teacher() -> anyhow::Result<()> {
    moves_the_student_toward_the_teacher(Variant::Bucketkd)
}

#[test]
fn bucketkd_m1_moves_the_student_toward_the_teacher() -> anyhow::Result<()> {
    moves_the_student_toward_the_teacher(Variant::BucketkdM1)
}

#[test]
fn bucketkd_m2_moves_the_student_toward_the_teacher() -> anyhow::Result<()> {
    moves_the_student_toward_the_teacher(Variant::BucketkdM2)
}

#[test]
fn each_kd_term_reaches_what_it_trains() -> anyhow::Result<()> {
    let _turn = rng_turn();
    let b = fixed_batch()?;
    for v in DISTILLING {
        let spec = v.spec();
        for (reading, kd) in [("literal", kd_only()), ("new", new_reading(kd_only()))] {
            let d = distiller(v, &kd)?;
            tch::manual_seed(0);
            let out = d.loss(&b, None, true)?;
            let n = term_grad_norms(&out.objective, &d.parameters())?;
            let at = |term: &str, set: &str| n[term].get(set).copied().unwrap_or(0.0);
            let ctx = format!("{v} ({reading}): {n:?}");
            // L_w moves the student (backbone and heads).
            assert!(
                at("l_w", "backbone") > 0.0 && at("l_w", "heads") > 0.0,
                "{ctx}"
            );
            if spec.m1 {
                assert!(
                    at("l_z", "backbone") > 0.0,
                    "L_z must reach the backbone: {ctx}"
                );
                assert_eq!(at("l_z", "heads"), 0.0, "{ctx}");
                assert_eq!(
                    at("l_ib", "backbone"),
                    0.0,
                    "L_IB reads detached taps: {ctx}"
                );
                assert!(at("l_ib", "ib") > 0.0, "{ctx}");
                // The literal reading keeps L_z away from the IB; PlanKD's
                // routing (the new reading) lets it train the encoder.
                let on_ib = at("l_z", "ib");
                match reading {
                    "literal" => assert_eq!(on_ib, 0.0, "{ctx}"),
                    _ => assert!(on_ib > 0.0, "{ctx}"),
                }
            }
            if spec.m2 {
                for t in ["l_rank", "l_e"] {
                    assert!(
                        at(t, "attention") > 0.0,
                        "{t} must train the attention: {ctx}"
                    );
                    assert_eq!(at(t, "backbone") + at(t, "heads"), 0.0, "{ctx}");
                }
                // L_w trains the attention only under the literal reading.
                let on_att = at("l_w", "attention");
                match reading {
                    "literal" => assert!(on_att > 0.0, "{ctx}"),
                    _ => assert_eq!(on_att, 0.0, "{ctx}"),
                }
            }
        }
    }
    Ok(())
}

#[test]
fn m1_alone_moves_the_students_tap_and_the_literal_share_is_small() -> anyhow::Result<()> {
    let _turn = rng_turn();
    let b = fixed_batch()?;
    let m1_only = |mut kd: KdConfig| {
        kd.weights.alpha_w = 0.0;
        kd
    };
    let mut shares = Vec::new();
    for (reading, kd) in [
        ("literal", m1_only(kd_only())),
        ("new", m1_only(new_reading(kd_only()))),
    ] {
        // The share of α_z L_z in the backbone gradient of the full
        // default objective (task terms on), at initialisation.
        let mut full = kd.clone();
        full.weights = KdConfig::default().weights;
        let d = distiller(Variant::BucketkdM1, &full)?;
        tch::manual_seed(0);
        let out = d.loss(&b, None, true)?;
        let n = term_grad_norms(&out.objective, &d.parameters())?;
        let bb = |t: &str| n[t].get("backbone").copied().unwrap_or(0.0);
        let total: f64 = n.keys().map(|t| bb(t)).sum();
        shares.push(bb("l_z") / total);

        let d = distiller(Variant::BucketkdM1, &kd)?;
        let before = tap_distance(&d, &b)?;
        let wp_before = wp_distance(&d, &b)?;
        train(&d, &b, M1_STEPS)?;
        let after = tap_distance(&d, &b)?;
        println!(
            "bucketkd-m1/{reading}: L_z share of the backbone gradient {:.4}; \
             tap distance {before:.4} -> {after:.4}; waypoints {wp_before:.4} -> {:.4} m",
            shares.last().unwrap(),
            wp_distance(&d, &b)?
        );
        assert!(
            after <= 0.5 * before,
            "{reading}: M1 alone moved the student's tap from {before:.4} to {after:.4} \
             (relative to the teacher's) in {M1_STEPS} steps (needs at most half)"
        );
    }
    let (literal, new) = (shares[0], shares[1]);
    assert!(
        literal < 0.05,
        "literal reading: L_z has {literal:.4} of the backbone gradient (expected < 5 %)"
    );
    assert!(
        new > 2.0 * literal,
        "new reading: L_z share {new:.4} is not above twice the literal {literal:.4}"
    );
    Ok(())
}
