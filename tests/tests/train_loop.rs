//! The training engine on small models and a few synthetic clips (CPU,
//! seconds each): every mode learns, the teacher stays bit-identical, the
//! teacher cache gives the live teacher's losses, and a NaN in a batch is
//! skipped and counted (`docs/training.md`).

use bkd_data::{Batch, BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};
use bkd_distill::config::RunConfig;
use bkd_distill::objective::Variant;
use bkd_distill::optim::{OptimConfig, Optimizer};
use bkd_distill::step::{Distiller, KdConfig};
use bkd_distill::train::{RunOptions, train};
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, TcpConfig};
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};
use tch::{Device, Kind, Tensor};

/// libtorch's random generator is process-wide and the loop reseeds it per
/// step (`bkd_distill::state::seed_for_step`): the tests of this binary take
/// turns, or one test's draws would land between another's reseed and use.
static GLOBAL_RNG: Mutex<()> = Mutex::new(());

fn rng_turn() -> MutexGuard<'static, ()> {
    GLOBAL_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

const H: i64 = 32;
const W: i64 = 96;

fn tiny(width: i64, hidden: i64) -> TcpConfig {
    TcpConfig {
        resnet_blocks: [1, 1, 1, 1],
        resnet_width: width,
        fc_dim: 64,
        measurement_dim: 16,
        join_dim: 32,
        hidden_dim: hidden,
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

fn small_kd() -> KdConfig {
    let mut kd = KdConfig::default();
    kd.attention.stem_channels = 8;
    kd.attention.stage_channels = vec![8, 16, 16];
    kd.attention.bev_feature = 16;
    kd.attention.query_hidden = vec![32];
    kd.attention.key_hidden = vec![16];
    kd.attention.d = 16;
    kd
}

/// The first 8 samples of synthetic clips, as one fixed batch.
fn fixed_batch(root: &Path) -> anyhow::Result<Batch> {
    bkd_tests::record_clips(root, 2, 34, 5)?;
    let ds = Arc::new(Dataset::open(root, data_cfg())?);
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

fn distiller(variant: Variant) -> anyhow::Result<Distiller> {
    tch::manual_seed(3);
    let teacher = variant
        .spec()
        .distill
        .then(|| TcpModel::new(&tiny(16, 32), Device::Cpu).map(FrozenTcp::new))
        .transpose()?;
    let student = TcpModel::new(&tiny(8, 32), Device::Cpu)?;
    Ok(Distiller::new(
        variant,
        &small_kd(),
        student,
        teacher,
        None,
    )?)
}

fn snapshot(vs: &tch::nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<_> = vs
        .variables()
        .into_iter()
        .map(|(k, t)| (k, t.detach().copy()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Each of the six modes (teacher training = `none` on the teacher's
/// architecture, and the five variants) drives its objective on 8 fixed
/// samples below half its initial value within 60 steps, with one
/// optimiser over student and KD modules; the teacher is bit-identical
/// afterwards.
#[test]
fn every_mode_learns_and_the_teacher_is_untouched() -> anyhow::Result<()> {
    let _turn = rng_turn();
    let dir = tempfile::tempdir()?;
    let b = fixed_batch(dir.path())?;
    let mut modes: Vec<(&str, Distiller)> = vec![(
        "teacher",
        Distiller::new(
            Variant::None,
            &small_kd(),
            TcpModel::new(&tiny(16, 32), Device::Cpu)?,
            None,
            None,
        )?,
    )];
    for v in Variant::ALL {
        modes.push((v.name(), distiller(v)?));
    }
    for (name, d) in &modes {
        let before = d.teacher().map(|t| snapshot(t.vars()));
        let mut opt = Optimizer::new(
            d.parameters(),
            OptimConfig {
                lr: 1e-3,
                ..OptimConfig::default()
            },
        )?;
        let mut first = None;
        let mut best = f64::INFINITY;
        for step in 0..60 {
            tch::manual_seed(step);
            opt.zero_grad();
            let out = d.loss(&b, None, true)?;
            out.objective.total.backward();
            let v = out.objective.parts()?[0].value;
            assert!(v.is_finite(), "{name}: step {step}: loss {v}");
            first.get_or_insert(v);
            best = best.min(v);
            opt.step(1e-3)?;
            if best < 0.5 * first.unwrap_or(f64::INFINITY) {
                break;
            }
        }
        let first = first.unwrap_or(f64::NAN);
        assert!(
            best < 0.5 * first,
            "{name}: loss {first:.4} -> best {best:.4} in 60 steps (needs < half)"
        );
        if let (Some(before), Some(t)) = (before, d.teacher()) {
            for ((k, a), (_, b)) in before.iter().zip(snapshot(t.vars())) {
                assert!(a.equal(&b), "{name}: teacher {k} changed");
            }
        }
    }
    Ok(())
}

/// With the same seed, the objective computed from cached teacher outputs
/// equals the one computed with the live teacher, term by term.
#[test]
fn cached_teacher_outputs_give_the_live_losses() -> anyhow::Result<()> {
    let _turn = rng_turn();
    let dir = tempfile::tempdir()?;
    let b = fixed_batch(dir.path())?;
    for v in [
        Variant::Bucketkd,
        Variant::Plankd,
        Variant::BucketkdM1,
        Variant::BucketkdM2,
    ] {
        let d = distiller(v)?;
        let cached = d.teacher_outputs(&b.tcp_input())?.expect("a teacher");
        // Through the cache's file format and back.
        let cache = bkd_distill::cache::TeacherCache::open(
            &dir.path().join(format!("cache-{v}")),
            &bkd_distill::cache::CacheKey::new(7, &"test")?,
        )?;
        cache.put_batch(&b.ids, &cached.named())?;
        let got = cache
            .get_batch(&b.ids, Device::Cpu)?
            .expect("every sample cached");
        let mut back = bkd_distill::step::TeacherOutputs {
            pred_wp: Tensor::zeros([1], (Kind::Float, Device::Cpu)),
            ib_input: None,
        };
        for (k, t) in got {
            match k.as_str() {
                "pred_wp" => back.pred_wp = t,
                "ib_input" => back.ib_input = Some(t),
                other => panic!("unexpected cached tensor {other}"),
            }
        }
        // The live objective twice (must agree exactly: the seed fixes the
        // dropout and IB draws), then the cached one.
        tch::manual_seed(11);
        let again = d.loss(&b, None, true)?.objective.parts()?;
        tch::manual_seed(11);
        let live = d.loss(&b, None, true)?.objective.parts()?;
        for (l, a) in live.iter().zip(&again) {
            assert_eq!(
                l.value, a.value,
                "{v}: {} live twice: {} vs {}",
                l.name, l.value, a.value
            );
        }
        tch::manual_seed(11);
        let from_cache = d.loss(&b, Some(&back), true)?.objective.parts()?;
        assert_eq!(live.len(), from_cache.len());
        for (l, c) in live.iter().zip(&from_cache) {
            assert_eq!(l.name, c.name);
            assert_eq!(
                l.value, c.value,
                "{v}: {} live {} cached {}",
                l.name, l.value, c.value
            );
        }
    }
    Ok(())
}

const RUN: &str = r#"
variant = "none"
seed = 1
fit_buckets = false
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
dropout = 0.0
image_height = 32
image_width = 96
[data]
strict = true
[data.image]
height = 32
width = 96
[data.bev]
size = 24
resolution = 1.0
[loader]
batch_size = 4
workers = 1
prefetch = 8
[budget]
epochs = 1
[optim]
lr = 1e-3
[validation]
holdout = 0.5
batch_size = 8
[guard]
max_in_a_row = 3
[log]
curves_every_steps = 0
"#;

/// A NaN injected into a batch is caught: the steps whose batch holds it
/// are skipped, counted and named in the log, and the run finishes with
/// finite weights. (The reader rejects non-finite values itself —
/// bkd-data's bad-input tests — so the NaN is injected after it, through
/// `RunOptions::inject_nan_at`.)
#[test]
fn a_nan_in_a_batch_is_skipped_and_counted() -> anyhow::Result<()> {
    let _turn = rng_turn();
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9)?;
    let cfg = RunConfig::from_toml_str(RUN, "test", &[])?;
    let out = dir.path().join("run");
    let res = train(
        &cfg,
        &RunOptions {
            data: data.clone(),
            out: out.clone(),
            teacher: None,
            device: Device::Cpu,
            progress: false,
            stop_after: None,
            inject_nan_at: vec![2],
        },
    );
    let s = res?;
    let log = bkd_distill::log::read_log(&out.join("log.jsonl"))?;
    let skipped: Vec<_> = log.steps().filter(|r| r.skipped).collect();
    assert_eq!(s.skipped_steps, skipped.len());
    assert_eq!(
        skipped.iter().map(|r| r.step).collect::<Vec<_>>(),
        [2],
        "exactly the poisoned step is skipped"
    );
    assert!(skipped.iter().all(|r| r.skip_term.is_some()));
    let w = bkd_core::checkpoint::read_tensors(&out.join("model.safetensors"))?;
    for (k, t) in w {
        if t.is_floating_point() {
            assert!(
                t.isfinite().all().int64_value(&[]) == 1,
                "{k} is not finite"
            );
        }
    }
    Ok(())
}
