//! `bkd bench train`: the cost of one full training step of the engine
//! (`bkd_distill::step::Distiller` loss, backward, `bkd_distill::optim`
//! Adam update), per sample.
//!
//! 1. Every TCP preset at 256×900, batch 4, trained alone (variant `none`,
//!    the real TCP objective): fp32, and bf16 autocast where the device has
//!    it (CUDA; tch's autocast has no CPU path), beside PyTorch eager's
//!    train step of the same preset (`scripts/tcp_reference.py --bench`,
//!    through `bench models`' runner, same threads, same run) with the same
//!    objective: TCP's task loss on random labels of the same shapes
//!    (`task_loss` there, `bkd_tcp::loss::task_loss` here), PyTorch's Adam.
//!    The script's stand-in step (Σ mean|output| as the loss) is reported
//!    beside it in the JSON.
//! 2. Distillation against plain training of the student: `bucketkd` with
//!    cached teacher outputs and with the live teacher, against `none`
//!    (issue 9 §5's goal: ≤ 1.15× with the cache).
//!
//! Timings are medians after warm-up; part 1 runs in `--rounds` (our step,
//! then PyTorch's in a fresh process) and its ratio is the median over
//! rounds of the two in the same round. Printed (and optionally written as
//! JSON), never asserted.

use crate::bench_timing::{median, median_ms, median_ratio};
use crate::models::PresetArg;
use anyhow::{Context, Result};
use bkd_data::Batch;
use bkd_distill::objective::Variant;
use bkd_distill::optim::{OptimConfig, Optimizer};
use bkd_distill::step::{Distiller, KdConfig};
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{FrozenTcp, Preset};
use std::path::PathBuf;
use tch::Device;

/// Arguments of `bkd bench train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Presets of part 1 (comma-separated); default all four.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub presets: Vec<PresetArg>,
    /// Batch size.
    #[arg(long, default_value_t = 4)]
    pub batch: i64,
    /// Timed iterations per measurement (the median is reported).
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Untimed warm-up iterations.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Intra-op threads for libtorch here and for PyTorch.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    /// Camera input height.
    #[arg(long, default_value_t = 256)]
    pub height: i64,
    /// Camera input width.
    #[arg(long, default_value_t = 900)]
    pub width: i64,
    /// Student of part 2.
    #[arg(long, default_value = "tcp-5.4m")]
    pub student: String,
    /// Teacher of part 2.
    #[arg(long, default_value = "tcp-26.6m")]
    pub teacher: String,
    /// Device: cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Skip the PyTorch-eager baseline.
    #[arg(long)]
    pub no_pytorch: bool,
    /// Rounds of part 1: each times our step (`--iters` runs) and then
    /// PyTorch's (a fresh process, its train steps only); the ratio is the
    /// median over rounds of ours / PyTorch's in the same round.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Skip part 2 (distillation against plain training).
    #[arg(long)]
    pub no_kd: bool,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One preset's figures, milliseconds per sample.
#[derive(Debug, serde::Serialize)]
struct PresetRow {
    preset: String,
    ours_fp32_ms: f64,
    /// The same step with every parameter's Adam update op by op (CPU
    /// only: elsewhere the update is op by op anyway).
    ours_fp32_ops_adam_ms: Option<f64>,
    /// The Adam update alone, fused / op by op, ms per step (not per
    /// sample; CPU only).
    adam_step_ms: Option<[f64; 2]>,
    ours_bf16_ms: Option<f64>,
    /// PyTorch eager with TCP's objective.
    torch_fp32_ms: Option<f64>,
    /// PyTorch eager with the stand-in loss Σ mean|output|.
    torch_standin_fp32_ms: Option<f64>,
    /// Ours, ms per sample, each round.
    ours_per_round_ms: Vec<f64>,
    /// PyTorch with TCP's objective, ms per sample, each round.
    torch_per_round_ms: Vec<f64>,
    /// The median over rounds of ours / PyTorch's.
    ratio: Option<f64>,
}

/// Part 2, milliseconds per sample.
#[derive(Debug, serde::Serialize)]
struct KdRow {
    student: String,
    teacher: String,
    plain_ms: f64,
    kd_cached_ms: f64,
    kd_live_ms: f64,
    ratio_cached: f64,
    ratio_live: f64,
}

#[derive(Debug, serde::Serialize)]
struct Report {
    device: String,
    batch: i64,
    threads: i32,
    height: i64,
    width: i64,
    presets: Vec<PresetRow>,
    kd: Option<KdRow>,
}

/// The batch of `bench kd` (random inputs with the loader's shapes, a
/// 180×180 BEV and 32 obstacles).
fn batch(a: &Args, device: Device) -> Batch {
    let kd_args = crate::bench_kd::Args {
        batch: a.batch,
        student: a.student.clone(),
        teacher: a.teacher.clone(),
        iters: a.iters,
        warmup: a.warmup,
        threads: a.threads,
        height: a.height,
        width: a.width,
        bev: 180,
        obstacles: 32,
        device: a.device.clone(),
        json: None,
        shares: Default::default(),
    };
    crate::bench_kd::synthetic_batch(&kd_args, device)
}

/// Median ms of one full step (zero-grad, loss, backward, Adam update at the
/// reference's settings, `OptimConfig::default()`) of `d`, optionally on
/// cached teacher outputs, optionally under autocast.
fn step_ms(a: &Args, d: &Distiller, b: &Batch, cached: bool, autocast: bool) -> Result<f64> {
    step_ms_with(a, d, b, cached, autocast, true)
}

/// [`step_ms`] with the optimiser's fused update on or off
/// ([`Optimizer::set_fused`]: off, every parameter is updated op by op).
fn step_ms_with(
    a: &Args,
    d: &Distiller,
    b: &Batch,
    cached: bool,
    autocast: bool,
    fused: bool,
) -> Result<f64> {
    let device = d.device();
    let teacher = if cached {
        d.teacher_outputs(&b.tcp_input())?
    } else {
        None
    };
    let mut opt = Optimizer::new(d.parameters(), OptimConfig::default())?;
    opt.set_fused(fused);
    let lr = opt.config().lr;
    median_ms(device, a.iters, a.warmup, || {
        opt.zero_grad();
        let out = tch::autocast(autocast, || d.loss(b, teacher.as_ref(), true))?;
        out.objective.total.backward();
        opt.step(lr)?;
        Ok(())
    })
}

/// Median ms of the Adam update alone (`Optimizer::step` over every
/// parameter of `d`, gradients from one backward), fused or op by op.
fn adam_ms(a: &Args, d: &Distiller, b: &Batch, fused: bool) -> Result<f64> {
    let mut opt = Optimizer::new(d.parameters(), OptimConfig::default())?;
    opt.set_fused(fused);
    let lr = opt.config().lr;
    d.loss(b, None, true)?.objective.total.backward();
    median_ms(d.device(), a.iters, a.warmup, || {
        opt.step(lr)?;
        Ok(())
    })
}

/// PyTorch eager's train step per sample, ms: (TCP's objective, the
/// stand-in loss).
fn torch_train_ms(p: Preset, a: &Args) -> Result<(f64, f64)> {
    let m = crate::bench_models::Args {
        presets: Vec::new(),
        configs: Vec::new(),
        paths: Vec::new(),
        no_train: false,
        profile: false,
        iters: (2 * a.iters).max(2),
        warmup: a.warmup,
        threads: a.threads,
        height: a.height,
        width: a.width,
        no_pytorch: false,
        json: None,
        device: a.device.clone(),
        torch_train_only: true,
        torch_train_batch: a.batch,
    };
    let v = crate::bench_models::bench_torch(p, &m)?;
    let get = |k: &str| {
        v[k].as_f64()
            .with_context(|| format!("tcp_reference.py --bench: no {k}"))
    };
    Ok((
        get("train_step_task_per_sample_ms")?,
        get("train_step_per_sample_ms")?,
    ))
}

/// Runs `bkd bench train`.
pub fn run(a: Args) -> Result<()> {
    tch::set_num_threads(a.threads);
    let device = crate::device::parse_device(&a.device)?;
    let presets: Vec<Preset> = if a.presets.is_empty() {
        Preset::ALL.to_vec()
    } else {
        a.presets.iter().map(|p| p.0).collect()
    };
    let has_autocast = device.is_cuda();
    let b = batch(&a, device);
    let per = |ms: f64| ms / a.batch as f64;
    println!(
        "bench train: device {device:?}, batch {}, {} threads, {}x{}, median of {} after {} warm-up, {} rounds of ours then PyTorch's, ms per sample",
        a.batch,
        a.threads,
        a.height,
        a.width,
        a.iters,
        a.warmup,
        a.rounds.max(1)
    );
    let mut rows = Vec::new();
    for p in presets {
        let cfg = p.config().with_input(a.height, a.width);
        tch::manual_seed(0);
        let d = Distiller::plain(TcpModel::new(&cfg, device)?)?;
        let (mut ours, mut torch_task, mut torch_standin) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..a.rounds.max(1) {
            ours.push(per(step_ms(&a, &d, &b, false, false)?));
            if !a.no_pytorch {
                let (task, standin) = torch_train_ms(p, &a)?;
                torch_task.push(task);
                torch_standin.push(standin);
            }
        }
        let fp32 = median(&ours);
        let (ops_adam, adam) = if device == Device::Cpu {
            (
                Some(per(step_ms_with(&a, &d, &b, false, false, false)?)),
                Some([adam_ms(&a, &d, &b, true)?, adam_ms(&a, &d, &b, false)?]),
            )
        } else {
            (None, None)
        };
        let bf16 = if has_autocast {
            Some(per(step_ms(&a, &d, &b, false, true)?))
        } else {
            None
        };
        drop(d);
        let torch = (!a.no_pytorch).then(|| (median(&torch_task), median(&torch_standin)));
        let ratio = (!a.no_pytorch).then(|| median_ratio(&ours, &torch_task));
        let row = PresetRow {
            preset: p.name().into(),
            ours_fp32_ms: fp32,
            ours_fp32_ops_adam_ms: ops_adam,
            adam_step_ms: adam,
            ours_bf16_ms: bf16,
            torch_fp32_ms: torch.map(|t| t.0),
            torch_standin_fp32_ms: torch.map(|t| t.1),
            ours_per_round_ms: ours,
            torch_per_round_ms: torch_task,
            ratio,
        };
        let f = |x: Option<f64>| x.map_or("n/a".to_string(), |v| format!("{v:.1}"));
        println!(
            "  {:<10} ours fp32 {:>8.1} (op-by-op Adam {:>8})  ours bf16 {:>8}  torch fp32 {:>8} (stand-in loss {:>8})  ours/torch {}",
            row.preset,
            row.ours_fp32_ms,
            f(row.ours_fp32_ops_adam_ms),
            f(row.ours_bf16_ms),
            f(row.torch_fp32_ms),
            f(row.torch_standin_fp32_ms),
            row.ratio.map_or("n/a".to_string(), |r| format!(
                "{r:.2} (median over {} rounds; goal <= 1.0)",
                row.ours_per_round_ms.len()
            ))
        );
        if let Some([fused, ops]) = row.adam_step_ms {
            println!(
                "  {:<10} Adam update alone, ms per step: fused {fused:.1}, op by op {ops:.1}",
                ""
            );
        }
        rows.push(row);
    }
    if !has_autocast {
        println!("  (bf16: tch's autocast has no CPU path; run with --device cuda for bf16)");
    }
    let kd = if a.no_kd {
        None
    } else {
        let sp: Preset = a.student.parse().context("--student")?;
        let tp: Preset = a.teacher.parse().context("--teacher")?;
        let s_cfg = sp.config().with_input(a.height, a.width);
        let t_cfg = tp.config().with_input(a.height, a.width);
        tch::manual_seed(0);
        let plain = Distiller::plain(TcpModel::new(&s_cfg, device)?)?;
        let plain_ms = per(step_ms(&a, &plain, &b, false, false)?);
        drop(plain);
        let d = Distiller::new(
            Variant::Bucketkd,
            &KdConfig::default(),
            TcpModel::new(&s_cfg, device)?,
            Some(FrozenTcp::new(TcpModel::new(&t_cfg, device)?)),
            None,
        )?;
        let cached = per(step_ms(&a, &d, &b, true, false)?);
        let live = per(step_ms(&a, &d, &b, false, false)?);
        let r = KdRow {
            student: sp.name().into(),
            teacher: tp.name().into(),
            plain_ms,
            kd_cached_ms: cached,
            kd_live_ms: live,
            ratio_cached: cached / plain_ms,
            ratio_live: live / plain_ms,
        };
        println!(
            "  {} alone (none):                       {:>8.1}",
            r.student, r.plain_ms
        );
        println!(
            "  bucketkd, cached teacher outputs:           {:>8.1}  x{:.3} (goal <= 1.15)",
            r.kd_cached_ms, r.ratio_cached
        );
        println!(
            "  bucketkd, live {} teacher:           {:>8.1}  x{:.3}",
            r.teacher, r.kd_live_ms, r.ratio_live
        );
        Some(r)
    };
    if let Some(p) = &a.json {
        let rep = Report {
            device: format!("{device:?}"),
            batch: a.batch,
            threads: a.threads,
            height: a.height,
            width: a.width,
            presets: rows,
            kd,
        };
        std::fs::write(p, serde_json::to_string_pretty(&rep)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
