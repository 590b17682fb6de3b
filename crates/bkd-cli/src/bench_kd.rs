//! `bkd bench kd`: what the KD modules add to a distillation step.
//!
//! Times, at one batch size (default 8), zero-grad + forward + loss +
//! backward of
//! - M2 (SWD): the waypoint-attention module on a BEV raster (default
//!   6×180×180), the safety kernel ψ (32 obstacles), `L_rank`, `L_e`, `L_w`
//!   and `L_w*` (`bkd_swd`, `bkd_core::losses::swd`);
//! - M1 (BPFD): the IB module on `layer2`-tap-sized teacher and student maps
//!   (H/8 × W/8), `L_IB` and `L_z` (`bkd_buckets::InformationBottleneck`,
//!   `bkd_core::losses::ib`);
//! - both together through `bkd_core::objective` (variant `bucketkd`),
//!
//! against the student's own train step (5.4M TCP by default, 256×900:
//! forward, `L_task`, backward). The goal (issue 5) is KD ≤ 15 % of the
//! student step. Timings are medians after warm-up, printed (and optionally
//! written as JSON), never asserted. The teacher's forward pass, which
//! distillation also needs, is not part of "the KD modules" and not timed.

use crate::bench::median_ms;
use anyhow::{Context, Result};
use bkd_buckets::{IbConfig, InformationBottleneck, PlanningStates};
use bkd_core::losses::ib::{IB_BETA, l_z, vib_loss};
use bkd_core::losses::swd::{Ties, attention_neg_entropy, attention_weighted_l1, ranking_loss};
use bkd_core::losses::task::{TaskLossConfig, TaskOutputs, TaskTargets, task_loss};
use bkd_core::objective::{KdTerms, ObjectiveWeights, Variant, objective};
use bkd_swd::{
    Obstacles, Precision, SafetyKernelConfig, WaypointAttention, WaypointAttentionConfig,
    safety_kernel,
};
use bkd_tcp::{Preset, Tcp};
use std::path::PathBuf;
use std::time::Instant;
use tch::{Kind, Tensor, nn};

/// Arguments of `bkd bench kd`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Batch size of every measurement.
    #[arg(long, default_value_t = 8)]
    pub batch: i64,
    /// The student preset (`tcp-5.4m`, `tcp-10.3m`, `tcp-16.6m`, `tcp-26.6m`).
    #[arg(long, default_value = "tcp-5.4m")]
    pub student: String,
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
    /// Teacher `layer2` channels (ResNet-34 w64: 128).
    #[arg(long, default_value_t = 128)]
    pub teacher_tap_channels: i64,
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
    student_step_ms_before: f64,
    student_step_ms_after: f64,
    m2_swd_f32_ms: f64,
    m2_swd_bf16_ms: f64,
    m1_ib_ms: f64,
    kd_total_f32_ms: f64,
    kd_total_bf16_ms: f64,
    kd_ratio_f32: f64,
    kd_ratio_bf16: f64,
    ib_input_dim: i64,
}

fn zero_grads(vars: &[Tensor]) {
    for v in vars {
        let mut g = v.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

/// The stand-in inputs of the KD part of one step.
struct KdInputs {
    bev: Tensor,
    command: Tensor,
    speed: Tensor,
    expert_wp: Tensor,
    teacher_wp: Tensor,
    student_wp: Tensor,
    obs_pos: Tensor,
    obs_vel: Tensor,
    obs_mask: Tensor,
    teacher_tap: Tensor,
    student_tap: Tensor,
    labels: Tensor,
}

/// Runs `bkd bench kd`.
pub fn run(a: Args) -> Result<()> {
    tch::set_num_threads(a.threads);
    let device = bkd_core::device::parse_device(&a.device)?;
    let preset: Preset = a.student.parse().context("--student")?;
    let b = a.batch;
    let f = (Kind::Float, device);

    // --- Student train step: forward, L_task (with its waypoint term), backward.
    let vs_s = nn::VarStore::new(device);
    let cfg = preset.config().with_input(a.height, a.width);
    let student = Tcp::new(vs_s.root(), &cfg)?;
    let t_len = cfg.pred_len;
    let image = Tensor::randn([b, 3, a.height, a.width], f);
    let state = Tensor::zeros([b, 9], f);
    let _ = state.narrow(1, 3 + 3, 1).fill_(1.0); // LANEFOLLOW
    let _ = state.narrow(1, 0, 1).fill_(0.5);
    let target = Tensor::randn([b, 2], f) * 10.0;
    let feat = 1536;
    let tgt_wp = Tensor::randn([b, t_len, 2], f);
    let tgt_speed = Tensor::full([b], 6.0, f);
    let tgt_value = Tensor::randn([b], f);
    let tgt_feat = Tensor::randn([b, feat], f);
    let tgt_action = Tensor::randint(39, [b], (Kind::Int64, device));
    let tgt_future_action = Tensor::randint(39, [b, t_len], (Kind::Int64, device));
    let tgt_future_feat = Tensor::randn([b, t_len, feat], f);
    let has_expert = Tensor::ones([b], f);
    let task_cfg = TaskLossConfig::default();
    let svars = vs_s.trainable_variables();
    let layer2_shape = tch::no_grad(|| {
        let o = student.forward_t(
            &image.narrow(0, 0, 1),
            &state.narrow(0, 0, 1),
            &target.narrow(0, 0, 1),
            false,
        );
        o.layer2.size()
    });
    let student_once = || -> Result<()> {
        {
            zero_grads(&svars);
            let o = student.forward_t(&image, &state, &target, true);
            let out = TaskOutputs {
                pred_wp: &o.pred_wp,
                pred_speed: &o.pred_speed,
                value_traj: &o.pred_value_traj,
                value_ctrl: &o.pred_value_ctrl,
                features_traj: &o.pred_features_traj,
                features_ctrl: &o.pred_features_ctrl,
                action_logits: &o.action_index,
                future_action_logits: &o.future_action_index,
                future_features: &o.future_feature,
            };
            let tgt = TaskTargets {
                waypoints: &tgt_wp,
                speed: &tgt_speed,
                value: &tgt_value,
                features: &tgt_feat,
                action_index: &tgt_action,
                future_action_index: &tgt_future_action,
                future_features: &tgt_future_feat,
                has_expert: &has_expert,
            };
            task_loss(&out, &tgt, &task_cfg)?.total.backward();
            Ok(())
        }
    };
    let student_step = || median_ms(device, a.iters, a.warmup, student_once);
    let student_before = student_step()?;
    let (s_ch, tap_h, tap_w) = match layer2_shape.as_slice() {
        &[_, c, h, w] => (c, h, w),
        s => anyhow::bail!("student layer2 tap has shape {s:?}, expected B×C×H×W"),
    };

    // --- KD modules: attention in f32 and with bf16 BEV convolutions.
    let vs_kd = nn::VarStore::new(device);
    let attn_f32 = WaypointAttention::new(
        vs_kd.root() / "wp_attention",
        &WaypointAttentionConfig::default(),
    )?;
    let attn_bf16 = WaypointAttention::new(
        vs_kd.root() / "wp_attention_bf16",
        &WaypointAttentionConfig {
            precision: Precision::Bf16,
            ..Default::default()
        },
    )?;
    let states = PlanningStates::bucketkd();
    let ib_cfg = IbConfig::new(tap_h * tap_w, states.group_sizes());
    let ib = InformationBottleneck::new(vs_kd.root() / "ib", &ib_cfg)?;
    let kvars = vs_kd.trainable_variables();
    let j = a.obstacles;
    let x = KdInputs {
        bev: Tensor::rand([b, 6, a.bev, a.bev], f),
        command: Tensor::zeros([b, 6], f).index_fill(
            1,
            &Tensor::from_slice(&[3i64]).to_device(device),
            1.0,
        ),
        speed: Tensor::full([b], 6.0, f),
        expert_wp: Tensor::randn([b, t_len, 2], f)
            + Tensor::from_slice(&[2.0f32, 0.0]).to_device(device),
        teacher_wp: Tensor::randn([b, t_len, 2], f),
        student_wp: Tensor::randn([b, t_len, 2], f).set_requires_grad(true),
        obs_pos: Tensor::randn([b, j, 2], f) * 10.0,
        obs_vel: Tensor::randn([b, j, 2], f) * 3.0,
        obs_mask: Tensor::rand([b, j], f).gt(0.3).to_kind(Kind::Float),
        teacher_tap: Tensor::randn([b, a.teacher_tap_channels, tap_h, tap_w], f),
        student_tap: Tensor::randn([b, s_ch, tap_h, tap_w], f).set_requires_grad(true),
        labels: Tensor::zeros(
            [b, states.group_sizes().len() as i64],
            (Kind::Int64, device),
        ),
    };
    let psi_cfg = SafetyKernelConfig::bucketkd();
    let weights = ObjectiveWeights::default();
    let zero = Tensor::zeros([], f);

    let m2_terms = |attn: &WaypointAttention, x: &KdInputs| -> Result<[Tensor; 4]> {
        let att = attn.forward_t(&x.bev, &x.command, &x.speed, &x.expert_wp, true)?;
        let obs = Obstacles {
            pos: &x.obs_pos,
            vel: &x.obs_vel,
            mask: &x.obs_mask,
        };
        let psi = safety_kernel(&x.expert_wp, obs, &psi_cfg)?;
        let a = &att.attention;
        Ok([
            attention_weighted_l1(a, &x.student_wp, &x.teacher_wp)?,
            attention_weighted_l1(a, &x.student_wp, &x.expert_wp)?,
            ranking_loss(a, &psi, 0.0, Ties::Printed)?,
            attention_neg_entropy(a)?,
        ])
    };
    let m1_terms = |x: &KdInputs| -> Result<[Tensor; 2]> {
        let pair = ib.forward_pair(&x.teacher_tap, &x.student_tap, true)?;
        let t = &pair.teacher;
        let vib = vib_loss(&t.mu, &t.sigma, &t.logits, &x.labels, IB_BETA)?;
        Ok([vib.total, l_z(&t.z, &pair.student.z)?])
    };
    let reset = |x: &KdInputs| {
        zero_grads(&kvars);
        zero_grads(&[x.student_wp.shallow_clone(), x.student_tap.shallow_clone()]);
    };
    let m2_ms = |attn: &WaypointAttention| {
        median_ms(device, a.iters, a.warmup, || {
            reset(&x);
            let [lw, lws, lr, le] = m2_terms(attn, &x)?;
            (lw + lws + lr * weights.alpha_r + le * weights.alpha_e).backward();
            Ok(())
        })
    };
    let kd_once = |attn: &WaypointAttention| -> Result<()> {
        {
            reset(&x);
            let [lw, lws, lr, le] = m2_terms(attn, &x)?;
            let [lib, lz] = m1_terms(&x)?;
            let terms = KdTerms {
                l_w: Some(lw),
                l_w_star: Some(lws),
                l_ib: Some(lib),
                l_z: Some(lz),
                l_rank: Some(lr),
                l_e: Some(le),
                l_task: Some(zero.shallow_clone()),
            };
            objective(Variant::Bucketkd, &weights, &terms)?
                .total
                .backward();
            Ok(())
        }
    };
    let kd_ms = |attn: &WaypointAttention| median_ms(device, a.iters, a.warmup, || kd_once(attn));
    let m2_f32 = m2_ms(&attn_f32)?;
    let m2_bf16 = m2_ms(&attn_bf16)?;
    let m1 = median_ms(device, a.iters, a.warmup, || {
        reset(&x);
        let [lib, lz] = m1_terms(&x)?;
        (lib + lz * weights.alpha_z).backward();
        Ok(())
    })?;
    let kd_f32 = kd_ms(&attn_f32)?;
    let kd_bf16 = kd_ms(&attn_bf16)?;
    // The student again, to bracket the machine's drift.
    let student_after = student_step()?;
    let student_ms = 0.5 * (student_before + student_after);
    // Interleaved rounds (student, KD f32, KD bf16): the ratio of each round
    // sees the same machine load; the reported ratios are their medians.
    let once = |f: &dyn Fn() -> Result<()>| -> Result<f64> {
        let t = Instant::now();
        f()?;
        crate::bench::sync(device);
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    let (mut r32, mut r16) = (Vec::new(), Vec::new());
    for _ in 0..a.iters.max(1) {
        let s = once(&student_once)?;
        r32.push(once(&|| kd_once(&attn_f32))? / s);
        r16.push(once(&|| kd_once(&attn_bf16))? / s);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };

    let r = Report {
        device: format!("{device:?}"),
        batch: b,
        student: preset.name().to_string(),
        student_step_ms_before: student_before,
        student_step_ms_after: student_after,
        m2_swd_f32_ms: m2_f32,
        m2_swd_bf16_ms: m2_bf16,
        m1_ib_ms: m1,
        kd_total_f32_ms: kd_f32,
        kd_total_bf16_ms: kd_bf16,
        kd_ratio_f32: median(r32),
        kd_ratio_bf16: median(r16),
        ib_input_dim: tap_h * tap_w,
    };
    let pct = |ms: f64| 100.0 * ms / student_ms;
    let verdict = |ratio: f64| if ratio <= 0.15 { "met" } else { "NOT met" };
    println!(
        "bench kd: device {}, batch {}, {} threads, median of {} after {} warm-up",
        r.device, b, a.threads, a.iters, a.warmup
    );
    println!(
        "  (percentages: of the mean student step; ratios: median of {} interleaved rounds)",
        a.iters.max(1)
    );
    println!(
        "  student {} f32 train step ({}x{}, fwd + L_task + bwd): {:.1} ms before, {:.1} ms after",
        r.student, a.height, a.width, student_before, student_after
    );
    println!(
        "  M2 SWD, f32   (attention {0}x{0} BEV + psi + L_w, L_w*, L_rank, L_e): {1:9.1} ms ({2:5.1} %)",
        a.bev,
        m2_f32,
        pct(m2_f32)
    );
    println!(
        "  M2 SWD, bf16 BEV convs (f32 master weights):                    {:9.1} ms ({:5.1} %)",
        m2_bf16,
        pct(m2_bf16)
    );
    println!(
        "  M1 IB (input {}x{} = {}, L_IB + L_z):                          {:9.1} ms ({:5.1} %)",
        tap_h,
        tap_w,
        r.ib_input_dim,
        m1,
        pct(m1)
    );
    println!(
        "  KD modules together, f32  (objective bucketkd):                 {:9.1} ms ratio {:.3} (goal <= 0.15: {})",
        kd_f32,
        r.kd_ratio_f32,
        verdict(r.kd_ratio_f32)
    );
    println!(
        "  KD modules together, bf16 BEV convs:                            {:9.1} ms ratio {:.3} (goal <= 0.15: {})",
        kd_bf16,
        r.kd_ratio_bf16,
        verdict(r.kd_ratio_bf16)
    );
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
