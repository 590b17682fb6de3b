//! `bkd bench models`: per TCP preset, batch-1 inference latency (fp32,
//! bf16, bf16 channels-last) and train-step time per sample at batch 4,
//! against PyTorch eager (`scripts/tcp_reference.py --bench`) in the same
//! run with the same thread count, so the ratios compare like with like.
//! Method of `reference/perf-notes.md` (median of several after warm-up;
//! channels-last via `permute(0,2,3,1).contiguous().permute(0,3,1,2)` on
//! the input and every 4-D weight). Timings are printed, never asserted.

use crate::bench::median_ms;
use crate::models::PresetArg;
use anyhow::{Context, Result};
use bkd_tcp::weights::{TcpModel, channels_last, to_channels_last};
use bkd_tcp::{Preset, Tcp};
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

/// Arguments of `bkd bench models`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Presets to measure (comma-separated); default all four.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub presets: Vec<PresetArg>,
    /// Timed iterations per measurement (the median is reported; train
    /// steps use half as many, at least 2).
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Untimed warm-up iterations.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Intra-op threads for both libtorch here and PyTorch.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    /// Input height.
    #[arg(long, default_value_t = 256)]
    pub height: i64,
    /// Input width.
    #[arg(long, default_value_t = 900)]
    pub width: i64,
    /// Skip the PyTorch-eager baseline.
    #[arg(long)]
    pub no_pytorch: bool,
    /// Also write the results as a JSON array to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

fn inputs(b: i64, h: i64, w: i64, kind: Kind) -> (Tensor, Tensor, Tensor) {
    let opts = (kind, Device::Cpu);
    let state = Tensor::zeros([b, 9], opts);
    let _ = state.narrow(1, 3, 1).fill_(1.0);
    (
        Tensor::randn([b, 3, h, w], opts),
        state,
        Tensor::randn([b, 2], opts),
    )
}

fn infer(m: &Tcp, x: &(Tensor, Tensor, Tensor)) {
    let _ = tch::no_grad(|| m.forward_t(&x.0, &x.1, &x.2, false));
}

/// One preset's figures (milliseconds).
#[derive(Debug, serde::Serialize)]
struct Row {
    preset: String,
    rust_infer_fp32_ms: f64,
    rust_infer_bf16_ms: f64,
    rust_infer_bf16_cl_ms: f64,
    rust_train_per_sample_ms: f64,
    torch: Option<serde_json::Value>,
}

fn bench_rust(p: Preset, a: &Args) -> Result<Row> {
    let cfg = p.config().with_input(a.height, a.width);
    tch::manual_seed(0);
    let mut m = TcpModel::new(&cfg, Device::Cpu)?;
    let x = inputs(1, a.height, a.width, Kind::Float);
    let fp32 = median_ms(Device::Cpu, a.iters, a.warmup, || {
        infer(&m.model, &x);
        Ok(())
    })?;
    m.vs.bfloat16();
    let xb = inputs(1, a.height, a.width, Kind::BFloat16);
    let bf16 = median_ms(Device::Cpu, a.iters, a.warmup, || {
        infer(&m.model, &xb);
        Ok(())
    })?;
    to_channels_last(&m.vs);
    let xc = (
        channels_last(&xb.0),
        xb.1.shallow_clone(),
        xb.2.shallow_clone(),
    );
    let bf16_cl = median_ms(Device::Cpu, a.iters, a.warmup, || {
        infer(&m.model, &xc);
        Ok(())
    })?;
    drop(m);

    // Train step, fp32, batch 4: forward, Σ mean|output| as the loss
    // (the same stand-in loss as the PyTorch side), backward, Adam step.
    let m = TcpModel::new(&cfg, Device::Cpu)?;
    let mut opt = nn::Adam::default().build(&m.vs, 1e-4)?;
    let x4 = inputs(4, a.height, a.width, Kind::Float);
    let step = median_ms(Device::Cpu, (a.iters / 2).max(2), 1, || {
        let o = m.model.forward_t(&x4.0, &x4.1, &x4.2, true);
        let loss = o
            .predictions()
            .into_iter()
            .map(|(_, t)| t.abs().mean(Kind::Float))
            .fold(Tensor::zeros([], (Kind::Float, Device::Cpu)), |s, t| s + t);
        opt.backward_step(&loss);
        Ok(())
    })? / 4.0;
    Ok(Row {
        preset: p.name().into(),
        rust_infer_fp32_ms: fp32,
        rust_infer_bf16_ms: bf16,
        rust_infer_bf16_cl_ms: bf16_cl,
        rust_train_per_sample_ms: step,
        torch: None,
    })
}

fn script() -> PathBuf {
    // The binary may run from anywhere in the checkout; fall back to the
    // path relative to this crate's sources.
    let here = Path::new("scripts/tcp_reference.py");
    if here.exists() {
        here.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/tcp_reference.py")
    }
}

pub(crate) fn bench_torch(p: Preset, a: &Args) -> Result<serde_json::Value> {
    let out = bkd_testsupport::python_command()
        .arg(script())
        .args(["--bench", "--preset", p.name()])
        .args([
            "--iters",
            &a.iters.to_string(),
            "--warmup",
            &a.warmup.to_string(),
        ])
        .args(["--threads", &a.threads.to_string()])
        .args([
            "--height",
            &a.height.to_string(),
            "--width",
            &a.width.to_string(),
        ])
        .output()
        .context("running scripts/tcp_reference.py --bench")?;
    if !out.status.success() {
        anyhow::bail!(
            "tcp_reference.py --bench failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .context("no JSON line")?;
    Ok(serde_json::from_str(line)?)
}

/// Runs `bkd bench models`.
pub fn run(a: Args) -> Result<()> {
    tch::set_num_threads(a.threads);
    let presets: Vec<Preset> = if a.presets.is_empty() {
        Preset::ALL.to_vec()
    } else {
        a.presets.iter().map(|p| p.0).collect()
    };
    println!(
        "bench models: {}×{}, {} threads, median of {} after {} warm-up (train: batch 4, per sample)",
        a.height, a.width, a.threads, a.iters, a.warmup
    );
    let mut rows = Vec::new();
    for p in presets {
        let mut row = bench_rust(p, &a)?;
        if !a.no_pytorch {
            row.torch = Some(bench_torch(p, &a)?);
        }
        rows.push(row);
    }
    let t = |r: &Row, k: &str| {
        r.torch
            .as_ref()
            .and_then(|v| v[k].as_f64())
            .unwrap_or(f64::NAN)
    };
    println!(
        "{:<10} | {:>9} {:>9} {:>6} | {:>9} {:>9} {:>7} {:>9} | {:>9} {:>9} {:>6}",
        "preset",
        "fp32 ms",
        "torch",
        "t/r",
        "bf16 ms",
        "bf16-cl",
        "fp32/cl",
        "torch-cl",
        "train ms",
        "torch",
        "t/r"
    );
    for r in &rows {
        let (tf, tcl, ttr) = (
            t(r, "infer_fp32_ms"),
            t(r, "infer_bf16_cl_ms"),
            t(r, "train_step_per_sample_ms"),
        );
        println!(
            "{:<10} | {:>9.1} {:>9.1} {:>6.2} | {:>9.1} {:>9.1} {:>7.2} {:>9.1} | {:>9.1} {:>9.1} {:>6.2}",
            r.preset,
            r.rust_infer_fp32_ms,
            tf,
            tf / r.rust_infer_fp32_ms,
            r.rust_infer_bf16_ms,
            r.rust_infer_bf16_cl_ms,
            r.rust_infer_fp32_ms / r.rust_infer_bf16_cl_ms,
            tcl,
            r.rust_train_per_sample_ms,
            ttr,
            ttr / r.rust_train_per_sample_ms,
        );
    }
    println!(
        "t/r = PyTorch eager time / ours (> 1: we are faster); fp32/cl = our fp32 / our bf16 channels-last"
    );
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
