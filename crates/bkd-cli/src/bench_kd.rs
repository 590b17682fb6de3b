//! `bkd bench kd`: what distillation adds to a training step, through the
//! library's step (`bkd_distill::step::Distiller`), on one synthetic batch
//! (default 8 samples at 256×900, a 6×180×180 BEV, 32 obstacles).
//!
//! Times zero-grad + forward + objective + backward of
//! - the student trained alone (variant `none`, 5.4M by default);
//! - the student distilled with `bucketkd` from cached teacher outputs
//!   (what the loop does with the teacher cache), with f32 and with bf16
//!   BEV convolutions in the waypoint attention;
//! - the same with the live 26.6M teacher forward (no cache).
//!
//! The goal (issue 9, §5) is a distillation step ≤ 1.15× the plain student
//! step with the cache. Timings are medians after warm-up, printed (and
//! optionally written as JSON), never asserted.

use crate::bench::median_ms;
use anyhow::{Context, Result};
use bkd_buckets::facts::SceneFacts;
use bkd_core::objective::Variant;
use bkd_data::{Batch, SampleId};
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
    kd_live_f32_ms: f64,
    ratio_cached_f32: f64,
    ratio_cached_bf16: f64,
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
    let batch = synthetic_batch(&a, device);
    let step_ms = |d: &Distiller, cached: bool| -> Result<f64> {
        let teacher = if cached {
            d.teacher_outputs(&batch.tcp_input())?
        } else {
            None
        };
        let params: Vec<Tensor> = d.parameters().into_iter().map(|(_, t)| t).collect();
        median_ms(device, a.iters, a.warmup, || {
            for p in &params {
                let mut g = p.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            d.loss(&batch, teacher.as_ref(), true)?
                .objective
                .total
                .backward();
            Ok(())
        })
    };
    let plain = Distiller::plain(TcpModel::new(&s_cfg, device)?)?;
    let student_ms = step_ms(&plain, false)?;
    let kd = |precision: Precision| -> Result<Distiller> {
        let mut cfg = KdConfig::default();
        cfg.attention.precision = precision;
        Ok(Distiller::new(
            Variant::Bucketkd,
            &cfg,
            TcpModel::new(&s_cfg, device)?,
            Some(FrozenTcp::new(TcpModel::new(&t_cfg, device)?)),
            None,
        )?)
    };
    let d32 = kd(Precision::F32)?;
    let cached_f32 = step_ms(&d32, true)?;
    let live_f32 = step_ms(&d32, false)?;
    drop(d32);
    let cached_bf16 = step_ms(&kd(Precision::Bf16)?, true)?;
    let r = Report {
        device: format!("{device:?}"),
        batch: a.batch,
        student: sp.name().into(),
        teacher: tp.name().into(),
        student_step_ms: student_ms,
        kd_cached_f32_ms: cached_f32,
        kd_cached_bf16_ms: cached_bf16,
        kd_live_f32_ms: live_f32,
        ratio_cached_f32: cached_f32 / student_ms,
        ratio_cached_bf16: cached_bf16 / student_ms,
        ratio_live_f32: live_f32 / student_ms,
    };
    let verdict = |x: f64| if x <= 1.15 { "met" } else { "NOT met" };
    println!(
        "bench kd: device {}, batch {}, {} threads, {}x{}, median of {} after {} warm-up",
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
        "  bucketkd, live {} teacher, f32:                {:9.1} ms  x{:.3}",
        r.teacher, live_f32, r.ratio_live_f32
    );
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
