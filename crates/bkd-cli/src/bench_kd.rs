//! `bkd bench kd`: what distillation adds to a training step, through the
//! library's step (`bkd_distill::step::Distiller`), on one synthetic batch
//! (default 8 samples at 256×900, a 6×180×180 BEV, 32 obstacles).
//!
//! Times zero-grad + forward + objective + backward of
//! - the student trained alone (variant `none`, 5.4M by default);
//! - the student distilled with `bucketkd` from cached teacher outputs
//!   (what the loop does with the teacher cache), with f32 and with bf16
//!   BEV convolutions in the waypoint attention, and with the cheaper BEV
//!   encoder (`[kd.attention] pool_stride = 2`, not the paper's);
//! - the same with the live 26.6M teacher forward (no cache).
//!
//! The goal (issue 9, §5) is a distillation step ≤ 1.15× the plain student
//! step with the cache. The six steps are timed in interleaved rounds
//! (`bench_timing::interleaved_ms`: each round runs each once), so a
//! machine whose speed drifts moves every step of a round alike; the
//! times are medians over the rounds, the ratios the median over rounds of
//! a step's time over the plain step's in the same round. Printed (and
//! optionally written as JSON), never asserted.
//!
//! `--shares` prints, instead of timings, every objective term's gradient
//! norm on the student's backbone and heads and on the KD modules at
//! initialisation (`bkd_distill::grad_norms`), for every distillation
//! variant under each reading of [`readings`] (docs/method.md, "Gradient
//! shares"), on the synthetic batch or, with `--data ROOT`, on the first
//! batch of the clips under ROOT (read at the bench's input and BEV size).

use crate::bench_timing::{interleaved_ms, median, median_ratio};
use anyhow::{Context, Result};
use bkd_buckets::facts::SceneFacts;
use bkd_buckets::loss::ZDistance;
use bkd_core::checkpoint::StorageDtype;
use bkd_data::{Batch, SampleId};
use bkd_distill::objective::Variant;
use bkd_distill::readings::{AttentionTraining, M1Reading};
use bkd_distill::step::{Distiller, KdConfig};
use bkd_swd::Precision;
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, Preset};
use std::path::PathBuf;
use tch::{Device, Kind, Tensor};

/// Arguments of `bkd bench kd`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Batch size of every measurement.
    #[arg(long, default_value_t = 8)]
    pub batch: i64,
    /// The student preset (`tcp-5.4m`, `tcp-10.3m`, `tcp-16.6m`, `tcp-26.6m`).
    #[arg(long, default_value = "tcp-5.4m")]
    pub student: String,
    /// The teacher preset.
    #[arg(long, default_value = "tcp-26.6m")]
    pub teacher: String,
    /// Timed iterations per measurement (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Untimed warm-up iterations.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Intra-op threads (CPU).
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    /// Camera input height.
    #[arg(long, default_value_t = 256)]
    pub height: i64,
    /// Camera input width.
    #[arg(long, default_value_t = 900)]
    pub width: i64,
    /// BEV raster side (pixels; 180 = 45 m at 0.25 m/px).
    #[arg(long, default_value_t = 180)]
    pub bev: i64,
    /// Obstacles per sample (padded count).
    #[arg(long, default_value_t = 32)]
    pub obstacles: i64,
    /// Device: cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// `--shares` and its options.
    #[command(flatten)]
    pub shares: SharesArgs,
}

/// The options of `bkd bench kd --shares`.
#[derive(clap::Args, Debug, Default)]
pub struct SharesArgs {
    /// Print per-term gradient norms and shares at initialisation instead
    /// of timings.
    #[arg(long = "shares")]
    pub on: bool,
    /// With `--shares`: read the batch from the clips under this folder
    /// (first batch, unshuffled) instead of making a synthetic one.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// With `--data`: BEV resolution in m/px (the bench's `--bev` is its side).
    #[arg(long, default_value_t = 0.25)]
    pub bev_resolution: f32,
    /// With `--shares`: the run seed the models are initialised from.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The readings `--shares` compares: name and the `[kd]` config.
pub fn readings() -> Vec<(&'static str, KdConfig)> {
    let literal = KdConfig::default();
    let plankd_code = KdConfig {
        m1: M1Reading::plankd(),
        ..KdConfig::default()
    };
    let mut new = plankd_code.clone();
    new.m1.l_z_distance = ZDistance::RelativeL1;
    new.m2.attention_trained_by = AttentionTraining::RankAndEntropy;
    new.weights.alpha_floor = 1.0;
    vec![
        ("literal", literal),
        ("plankd-code", plankd_code),
        ("new", new),
    ]
}

fn data_batch(a: &Args, root: &std::path::Path, device: Device) -> Result<Batch> {
    use bkd_data::{BevConfig, DataConfig, Dataset, ImageConfig, Loader, LoaderConfig};
    let cfg = DataConfig {
        image: ImageConfig {
            height: a.height as usize,
            width: a.width as usize,
            ..ImageConfig::default()
        },
        bev: BevConfig {
            size: a.bev as usize,
            resolution: a.shares.bev_resolution,
            ..BevConfig::default()
        },
        ..DataConfig::default()
    };
    let ds = std::sync::Arc::new(Dataset::open(root, cfg)?);
    let loader = Loader::new(
        ds,
        LoaderConfig {
            batch_size: a.batch as usize,
            shuffle: false,
            drop_last: true,
            ..LoaderConfig::default()
        },
    )?;
    let b = loader
        .epoch(0)
        .next()
        .with_context(|| format!("{}: fewer samples than one batch", root.display()))??;
    Ok(b.to_device(device))
}

fn shares(
    a: &Args,
    s_cfg: &bkd_tcp::TcpConfig,
    t_cfg: &bkd_tcp::TcpConfig,
    device: Device,
) -> Result<()> {
    use bkd_distill::grad_norms::{SETS, term_grad_norms};
    let batch = match &a.shares.data {
        Some(root) => data_batch(a, root, device)?,
        None => synthetic_batch(a, device),
    };
    let teacher_file = tempfile::NamedTempFile::new()?;
    tch::manual_seed(a.shares.seed as i64 ^ 0x7eac);
    TcpModel::new(t_cfg, device)?.save(teacher_file.path(), StorageDtype::F32)?;
    println!(
        "bench kd --shares: {} from {}, batch {} at {}x{}, BEV {}, {}; seed {}",
        a.student,
        a.teacher,
        a.batch,
        a.height,
        a.width,
        a.bev,
        a.shares
            .data
            .as_ref()
            .map_or("synthetic batch".to_string(), |p| p.display().to_string()),
        a.shares.seed
    );
    println!(
        "  norms: L2 of each weighted term's gradient; share: of the summed norms on that set"
    );
    let mut all = serde_json::Map::new();
    for v in [
        Variant::Plankd,
        Variant::Bucketkd,
        Variant::BucketkdM1,
        Variant::BucketkdM2,
    ] {
        for (reading, kd) in readings() {
            let (student, teacher) = bkd_distill::build::build_models(
                a.shares.seed,
                s_cfg,
                Some((t_cfg, teacher_file.path())),
                device,
            )?;
            let d = Distiller::new(v, &kd, student, teacher, None)?;
            tch::manual_seed(bkd_distill::state::seed_for_step(a.shares.seed, 0));
            let out = d.loss(&batch, None, true)?;
            let norms = term_grad_norms(&out.objective, &d.parameters())?;
            println!("  {v} / {reading}:");
            println!(
                "    {:<9} {:>10} {:>10} {:>10} {:>10}   {:>7} {:>7}",
                "term", SETS[0], SETS[1], SETS[2], SETS[3], "bb %", "heads %"
            );
            let sum = |set: &str| -> f64 { norms.values().filter_map(|m| m.get(set)).sum() };
            let (sb, sh) = (sum("backbone"), sum("heads"));
            for (term, m) in &norms {
                let g = |set: &str| m.get(set).copied();
                let cell = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3e}"));
                let pct = |x: Option<f64>, tot: f64| {
                    if tot > 0.0 {
                        format!("{:.2}", 100.0 * x.unwrap_or(0.0) / tot)
                    } else {
                        "-".into()
                    }
                };
                println!(
                    "    {:<9} {:>10} {:>10} {:>10} {:>10}   {:>7} {:>7}",
                    term,
                    cell(g("backbone")),
                    cell(g("heads")),
                    cell(g("ib")),
                    cell(g("attention")),
                    pct(g("backbone"), sb),
                    pct(g("heads"), sh)
                );
            }
            all.insert(format!("{v}/{reading}"), serde_json::to_value(&norms)?);
        }
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&all)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// The figures (milliseconds per step at `batch`).
#[derive(Debug, serde::Serialize)]
struct Report {
    device: String,
    batch: i64,
    student: String,
    teacher: String,
    student_step_ms: f64,
    kd_cached_f32_ms: f64,
    kd_cached_bf16_ms: f64,
    /// `[kd.attention] pool_stride = 2`, the cheaper BEV encoder.
    kd_cached_pool2_ms: f64,
    /// Both cheaper options at once: bf16 BEV convolutions, pool stride 2.
    kd_cached_bf16_pool2_ms: f64,
    kd_live_f32_ms: f64,
    ratio_cached_f32: f64,
    ratio_cached_bf16: f64,
    ratio_cached_pool2: f64,
    ratio_cached_bf16_pool2: f64,
    ratio_live_f32: f64,
}

/// A batch of random inputs with the loader's shapes.
pub(crate) fn synthetic_batch(a: &Args, device: Device) -> Batch {
    let (b, t, j) = (a.batch, 4, a.obstacles);
    let f = (Kind::Float, device);
    let state = Tensor::zeros([b, 9], f);
    let _ = state.narrow(1, 3 + 3, 1).fill_(1.0); // LANEFOLLOW
    let _ = state.narrow(1, 0, 1).fill_(0.5);
    let waypoints =
        Tensor::randn([b, t, 2], f) + Tensor::from_slice(&[2.0f32, 0.0]).to_device(device);
    Batch {
        image: Tensor::randn([b, 3, a.height, a.width], f),
        state,
        target_point: Tensor::randn([b, 2], f) * 10.0,
        waypoints,
        speed: Tensor::full([b], 6.0, f),
        controls: Tensor::zeros([b, 3], f),
        action_index: Tensor::randint(39, [b], (Kind::Int64, device)),
        future_action_index: Tensor::randint(39, [b, t], (Kind::Int64, device)),
        has_expert: Tensor::ones([b], f),
        expert_value: Tensor::randn([b], f),
        expert_features: Tensor::randn([b, 1536], f),
        future_features: Tensor::randn([b, t, 1536], f),
        obstacle_pos: Tensor::randn([b, j, 2], f) * 10.0,
        obstacle_vel: Tensor::randn([b, j, 2], f) * 3.0,
        obstacle_extent: Tensor::ones([b, j, 2], f),
        obstacle_class: Tensor::zeros([b, j], (Kind::Int64, device)),
        obstacle_mask: Tensor::rand([b, j], f).gt(0.3).to_kind(Kind::Float),
        bev: Tensor::rand([b, 6, a.bev, a.bev], f),
        facts: vec![SceneFacts::default(); b as usize],
        ids: (0..b as usize)
            .map(|frame| SampleId {
                clip: "bench".into(),
                frame,
            })
            .collect(),
    }
}

/// Runs `bkd bench kd`.
pub fn run(a: Args) -> Result<()> {
    tch::set_num_threads(a.threads);
    let device = crate::device::parse_device(&a.device)?;
    let sp: Preset = a.student.parse().context("--student")?;
    let tp: Preset = a.teacher.parse().context("--teacher")?;
    let s_cfg = sp.config().with_input(a.height, a.width);
    let t_cfg = tp.config().with_input(a.height, a.width);
    if a.shares.on {
        return shares(&a, &s_cfg, &t_cfg, device);
    }
    let batch = synthetic_batch(&a, device);
    let kd = |precision: Precision, pool_stride: i64| -> Result<Distiller> {
        let mut cfg = KdConfig::default();
        cfg.attention.precision = precision;
        cfg.attention.pool_stride = pool_stride;
        Ok(Distiller::new(
            Variant::Bucketkd,
            &cfg,
            TcpModel::new(&s_cfg, device)?,
            Some(FrozenTcp::new(TcpModel::new(&t_cfg, device)?)),
            None,
        )?)
    };
    // The plain student, then BucketKD with f32, bf16 BEV convolutions, pool
    // stride 2 and both; each step times (distiller, with cached teacher
    // outputs), the last the f32 distiller with its live teacher.
    let distillers = [
        Distiller::plain(TcpModel::new(&s_cfg, device)?)?,
        kd(Precision::F32, 1)?,
        kd(Precision::Bf16, 1)?,
        kd(Precision::F32, 2)?,
        kd(Precision::Bf16, 2)?,
    ];
    let steps = [
        (0, false),
        (1, true),
        (2, true),
        (3, true),
        (4, true),
        (1, false),
    ];
    let teachers = steps
        .iter()
        .map(|&(i, cached)| {
            if cached {
                distillers[i].teacher_outputs(&batch.tcp_input())
            } else {
                Ok(None)
            }
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let params: Vec<Vec<Tensor>> = distillers
        .iter()
        .map(|d| d.parameters().into_iter().map(|(_, t)| t).collect())
        .collect();
    let mut fs: Vec<Box<dyn FnMut() -> Result<()> + '_>> = steps
        .iter()
        .zip(&teachers)
        .map(|(&(i, _), teacher)| {
            let (d, params, batch) = (&distillers[i], &params[i], &batch);
            Box::new(move || {
                for p in params {
                    let mut g = p.grad();
                    if g.defined() {
                        let _ = g.zero_();
                    }
                }
                d.loss(batch, teacher.as_ref(), true)?
                    .objective
                    .total
                    .backward();
                Ok(())
            }) as Box<dyn FnMut() -> Result<()> + '_>
        })
        .collect();
    let mut refs: Vec<&mut dyn FnMut() -> Result<()>> =
        fs.iter_mut().map(|f| f.as_mut() as _).collect();
    let ts = interleaved_ms(device, a.iters, a.warmup, &mut refs)?;
    let ms: Vec<f64> = ts.iter().map(|t| median(t)).collect();
    let ratio = |k: usize| median_ratio(&ts[k], &ts[0]);
    let (student_ms, cached_f32, cached_bf16, cached_pool2, cached_bf16_pool2, live_f32) =
        (ms[0], ms[1], ms[2], ms[3], ms[4], ms[5]);
    let r = Report {
        device: format!("{device:?}"),
        batch: a.batch,
        student: sp.name().into(),
        teacher: tp.name().into(),
        student_step_ms: student_ms,
        kd_cached_f32_ms: cached_f32,
        kd_cached_bf16_ms: cached_bf16,
        kd_cached_pool2_ms: cached_pool2,
        kd_cached_bf16_pool2_ms: cached_bf16_pool2,
        kd_live_f32_ms: live_f32,
        ratio_cached_f32: ratio(1),
        ratio_cached_bf16: ratio(2),
        ratio_cached_pool2: ratio(3),
        ratio_cached_bf16_pool2: ratio(4),
        ratio_live_f32: ratio(5),
    };
    let verdict = |x: f64| if x <= 1.15 { "met" } else { "NOT met" };
    println!(
        "bench kd: device {}, batch {}, {} threads, {}x{}, {} interleaved rounds after {} warm-up (ms: medians; x: median over rounds of the step / the plain step of the same round)",
        r.device, a.batch, a.threads, a.height, a.width, a.iters, a.warmup
    );
    println!(
        "  {} alone (none: fwd + L_task + bwd):                 {:9.1} ms",
        r.student, student_ms
    );
    println!(
        "  bucketkd, cached teacher, f32 attention:              {:9.1} ms  x{:.3} (goal <= 1.15: {})",
        cached_f32,
        r.ratio_cached_f32,
        verdict(r.ratio_cached_f32)
    );
    println!(
        "  bucketkd, cached teacher, bf16 BEV convolutions:      {:9.1} ms  x{:.3} (goal <= 1.15: {})",
        cached_bf16,
        r.ratio_cached_bf16,
        verdict(r.ratio_cached_bf16)
    );
    println!(
        "  bucketkd, cached teacher, f32, BEV pool stride 2:     {:9.1} ms  x{:.3} (goal <= 1.15: {}; not the paper's encoder)",
        cached_pool2,
        r.ratio_cached_pool2,
        verdict(r.ratio_cached_pool2)
    );
    println!(
        "  bucketkd, cached teacher, bf16 BEV, pool stride 2:    {:9.1} ms  x{:.3} (goal <= 1.15: {}; not the paper's encoder)",
        cached_bf16_pool2,
        r.ratio_cached_bf16_pool2,
        verdict(r.ratio_cached_bf16_pool2)
    );
    println!(
        "  bucketkd, live {} teacher, f32:                {:9.1} ms  x{:.3}",
        r.teacher, live_f32, r.ratio_live_f32
    );
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
