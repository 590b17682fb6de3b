//! `bkd bench models`: per TCP network, batch-1 inference latency of every
//! inference path (eager fp32, eager bf16 channels-last, and bkd-tcp's
//! BatchNorm-folded paths: fp32 contiguous / channels-last / oneDNN, bf16
//! channels-last / oneDNN, and the lean driving pass of the fastest one),
//! the fp32 train step per sample at batch 4, and PyTorch's figures for the
//! same network (`scripts/tcp_reference.py --bench --arch`: eager fp32,
//! bf16 autocast, bf16 channels-last, the same BatchNorm-folded, traced +
//! frozen + optimize_for_inference) with the same thread count in the same
//! run. The paths are timed in interleaved rounds (each round runs every
//! path once), so slow drifts of a shared machine hit all of them alike;
//! the median per path is reported; all networks of one run share the
//! rounds, so `--config` candidates are compared A/B. `--profile` prints each folded path's
//! time per perception stage as shares of its pass (`docs/models.md`,
//! "Inference path"). Timings are printed, never asserted.

use crate::bench_timing::{median_ms, sync};
use crate::models::PresetArg;
use anyhow::{Context, Result};
use bkd_tcp::infer::{InferOptions, InferenceModel, Layout, Precision};
use bkd_tcp::weights::{TcpModel, channels_last, to_channels_last};
use bkd_tcp::{Preset, TcpConfig};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig};

/// Arguments of `bkd bench models`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Presets to measure (comma-separated); default all four (none when
    /// only `--config` is given).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub presets: Vec<PresetArg>,
    /// Extra architectures to measure beside the presets: TOML files of a
    /// `TcpConfig` (the `[config]` table of a model card, as its own file);
    /// labelled by file stem. For A/B runs of candidate layouts.
    #[arg(long = "config")]
    pub configs: Vec<PathBuf>,
    /// Only these paths (comma-separated names as printed, e.g.
    /// `eager-fp32,folded-bf16-cl`); default all.
    #[arg(long, value_delimiter = ',')]
    pub paths: Vec<String>,
    /// Timed rounds (each runs every path once; the median is reported;
    /// train steps use half as many, at least 2).
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Untimed warm-up rounds.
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
    /// Skip the PyTorch baseline.
    #[arg(long)]
    pub no_pytorch: bool,
    /// Skip the train step.
    #[arg(long)]
    pub no_train: bool,
    /// Print per-stage shares of each folded path's pass.
    #[arg(long)]
    pub profile: bool,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Device: cpu, cuda or cuda:N (oneDNN paths are CPU-only and skipped
    /// on CUDA; PyTorch's side runs on the same device).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// PyTorch's side: its train steps only (`bkd bench train`'s rounds).
    #[arg(skip)]
    pub torch_train_only: bool,
    /// PyTorch's side: the train steps' batch size (the table's batch 4
    /// unless `bkd bench train` says otherwise).
    #[arg(skip = 4)]
    pub torch_train_batch: i64,
}

fn inputs(b: i64, h: i64, w: i64, kind: Kind, device: Device) -> (Tensor, Tensor, Tensor) {
    let opts = (kind, device);
    let state = Tensor::zeros([b, 9], opts);
    let _ = state.narrow(1, 3, 1).fill_(1.0);
    (
        Tensor::randn([b, 3, h, w], opts),
        state,
        Tensor::randn([b, 2], opts),
    )
}

/// One inference path, ready to run once per call.
struct PathRun {
    name: String,
    run: Box<dyn Fn() -> Result<()>>,
    /// Folded paths: the model, for `--profile`.
    folded: Option<std::rc::Rc<InferenceModel>>,
}

/// The folded paths measured on `device`, in table order (oneDNN's
/// blocked layout only on the CPU).
fn folded_options(device: Device) -> Vec<InferOptions> {
    let o = |precision, layout| InferOptions {
        precision,
        layout,
        device,
    };
    use Layout::*;
    use Precision::*;
    [
        o(Float, Contiguous),
        o(Float, ChannelsLast),
        o(Float, Mkldnn),
        o(BFloat16, ChannelsLast),
        o(BFloat16, Mkldnn),
    ]
    .into_iter()
    .filter(|o| !(device.is_cuda() && o.layout == Mkldnn))
    .collect()
}

fn build_paths(cfg: &TcpConfig, a: &Args, device: Device) -> Result<Vec<PathRun>> {
    let want = |n: &str| a.paths.is_empty() || a.paths.iter().any(|p| p == n);
    tch::manual_seed(0);
    let m32 = std::rc::Rc::new(TcpModel::new(cfg, device)?);
    let x = std::rc::Rc::new(inputs(1, a.height, a.width, Kind::Float, device));
    let mut out = Vec::new();
    if want("eager-fp32") {
        let (m, x) = (m32.clone(), x.clone());
        out.push(PathRun {
            name: "eager-fp32".into(),
            run: Box::new(move || {
                let _ = tch::no_grad(|| m.model.forward_t(&x.0, &x.1, &x.2, false));
                Ok(())
            }),
            folded: None,
        });
    }
    if want("eager-bf16-cl") {
        // The eager model in bf16 with every 4-D weight and the input
        // re-strided channels-last (`weights::to_channels_last`).
        let mut mb = TcpModel::new(cfg, device)?;
        mb.vs.copy(&m32.vs)?;
        mb.vs.bfloat16();
        to_channels_last(&mb.vs);
        let xb = (
            channels_last(&x.0.to_kind(Kind::BFloat16)),
            x.1.to_kind(Kind::BFloat16),
            x.2.to_kind(Kind::BFloat16),
        );
        out.push(PathRun {
            name: "eager-bf16-cl".into(),
            run: Box::new(move || {
                let _ = tch::no_grad(|| mb.model.forward_t(&xb.0, &xb.1, &xb.2, false));
                Ok(())
            }),
            folded: None,
        });
    }
    for o in folded_options(device) {
        if !want(&o.name()) {
            continue;
        }
        let im = std::rc::Rc::new(InferenceModel::new(&m32, o)?);
        let (m, x) = (im.clone(), x.clone());
        out.push(PathRun {
            name: o.name(),
            run: Box::new(move || {
                m.forward(&x.0, &x.1, &x.2)?;
                Ok(())
            }),
            folded: Some(im),
        });
    }
    let fast = InferOptions::fastest(device);
    let name = format!("drive-{}", fast.name());
    if want(&name) {
        let im = std::rc::Rc::new(InferenceModel::new(&m32, fast)?);
        let (m, x) = (im.clone(), x.clone());
        out.push(PathRun {
            name,
            run: Box::new(move || {
                m.drive(&x.0, &x.1, &x.2)?;
                Ok(())
            }),
            folded: Some(im),
        });
    }
    Ok(out)
}

/// Median ms per path over interleaved rounds.
fn time_interleaved(paths: &[&PathRun], a: &Args, device: Device) -> Result<Vec<f64>> {
    let mut ts = vec![Vec::new(); paths.len()];
    for round in 0..a.warmup + a.iters.max(1) {
        for (i, p) in paths.iter().enumerate() {
            let t = Instant::now();
            (p.run)()?;
            sync(device);
            if round >= a.warmup {
                ts[i].push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    Ok(ts.into_iter().map(median).collect())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Per-stage time of `m.drive_marked` summed over `iters` passes, as
/// (stage, share of the pass) in pass order.
fn profile(m: &InferenceModel, a: &Args, device: Device) -> Result<Vec<(String, f64)>> {
    let x = inputs(1, a.height, a.width, Kind::Float, device);
    let mut acc: BTreeMap<String, (usize, f64)> = BTreeMap::new();
    for it in 0..a.warmup + a.iters.max(1) {
        let mut last = Instant::now();
        let mut order = 0usize;
        m.drive_marked(&x.0, &x.1, &x.2, &mut |stage, _| {
            let now = Instant::now();
            if it >= a.warmup {
                let e = acc.entry(stage.to_string()).or_insert((order, 0.0));
                e.1 += (now - last).as_secs_f64();
            }
            order += 1;
            last = now;
        })?;
    }
    let total: f64 = acc.values().map(|v| v.1).sum();
    let mut v: Vec<(usize, String, f64)> = acc
        .into_iter()
        .map(|(k, (o, t))| (o, k, t / total.max(1e-12)))
        .collect();
    v.sort_by_key(|e| e.0);
    Ok(v.into_iter().map(|(_, k, s)| (k, s)).collect())
}

fn train_step_ms(cfg: &TcpConfig, a: &Args, device: Device) -> Result<f64> {
    // fp32, batch 4: forward, Σ mean|output| as the loss (the same stand-in
    // loss as the PyTorch side), backward, Adam step.
    let m = TcpModel::new(cfg, device)?;
    let mut opt = nn::Adam::default().build(&m.vs, 1e-4)?;
    let x4 = inputs(4, a.height, a.width, Kind::Float, device);
    Ok(median_ms(device, (a.iters / 2).max(2), 1, || {
        let o = m.model.forward_t(&x4.0, &x4.1, &x4.2, true);
        let loss = o
            .predictions()
            .into_iter()
            .map(|(_, t)| t.abs().mean(Kind::Float))
            .fold(Tensor::zeros([], (Kind::Float, device)), |s, t| s + t);
        opt.backward_step(&loss);
        Ok(())
    })? / 4.0)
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

/// The `--arch` JSON of `scripts/tcp_reference.py` for `cfg`.
fn arch_json(cfg: &TcpConfig) -> String {
    serde_json::json!({
        "blocks": cfg.resnet_blocks, "width": cfg.resnet_width, "fc": cfg.fc_dim,
        "m": cfg.measurement_dim, "j": cfg.join_dim, "h": cfg.hidden_dim,
    })
    .to_string()
}

/// `scripts/tcp_reference.py --bench` for preset `p` at `a`'s input size.
pub(crate) fn bench_torch(p: Preset, a: &Args) -> Result<serde_json::Value> {
    bench_torch_cfg(&p.config().with_input(a.height, a.width), a)
}

fn bench_torch_cfg(cfg: &TcpConfig, a: &Args) -> Result<serde_json::Value> {
    let mut cmd = crate::python::python_command();
    cmd.arg(script())
        .args(["--bench", "--preset", "tcp-5.4m", "--arch", &arch_json(cfg)])
        .args(["--iters", &a.iters.to_string()])
        .args(["--warmup", &a.warmup.to_string()])
        .args(["--threads", &a.threads.to_string()])
        .args(["--height", &a.height.to_string()])
        .args(["--width", &a.width.to_string()])
        .args(["--device", &a.device])
        .args(["--train-batch", &a.torch_train_batch.to_string()]);
    if a.torch_train_only {
        cmd.arg("--train-only");
    }
    if cfg.pred_len != 4 {
        anyhow::bail!(
            "tcp_reference.py builds pred_len 4 only, this config has {}",
            cfg.pred_len
        );
    }
    let out = cmd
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

/// PyTorch keys printed beside ours, with their labels.
const TORCH_KEYS: [(&str, &str); 7] = [
    ("infer_fp32_ms", "eager fp32"),
    ("infer_bf16_autocast_ms", "eager bf16 autocast"),
    ("infer_bf16_cl_ms", "eager bf16-cl"),
    ("infer_fp32_folded_ms", "eager fp32, BN folded"),
    ("infer_bf16_cl_folded_ms", "eager bf16-cl, BN folded"),
    ("infer_jit_frozen_fp32_ms", "jit frozen fp32"),
    ("infer_jit_frozen_bf16_cl_ms", "jit frozen bf16-cl"),
];

/// Runs `bkd bench models`.
pub fn run(a: Args) -> Result<()> {
    tch::set_num_threads(a.threads);
    let device = crate::device::parse_device(&a.device)?;
    let mut models: Vec<(String, TcpConfig)> = if a.presets.is_empty() && a.configs.is_empty() {
        Preset::ALL
            .iter()
            .map(|p| (p.name().to_string(), p.config()))
            .collect()
    } else {
        a.presets
            .iter()
            .map(|p| (p.0.name().to_string(), p.0.config()))
            .collect()
    };
    for f in &a.configs {
        let cfg = TcpConfig::from_toml_file(f)?;
        let label = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| f.display().to_string());
        models.push((label, cfg));
    }
    println!(
        "bench models: device {device:?}, {}×{}, {} threads, batch 1, median of {} interleaved rounds after {} warm-up (train: batch 4, per sample)",
        a.height, a.width, a.threads, a.iters, a.warmup
    );
    // Every path of every network first, then timed in one interleaved
    // series of rounds, so that networks compared A/B see the same machine.
    let mut built = Vec::new();
    for (label, cfg) in models {
        let cfg = cfg.with_input(a.height, a.width);
        let params = bkd_tcp::parameter_count(&TcpModel::new(&cfg, Device::Cpu)?.vs);
        let paths = build_paths(&cfg, &a, device)?;
        built.push((label, cfg, params, paths));
    }
    let flat: Vec<&PathRun> = built.iter().flat_map(|b| b.3.iter()).collect();
    let mut all_ms = time_interleaved(&flat, &a, device)?.into_iter();
    let mut report = Vec::new();
    for (label, cfg, params, paths) in built {
        let ms: Vec<f64> = all_ms.by_ref().take(paths.len()).collect();
        let torch = if a.no_pytorch {
            None
        } else {
            Some(bench_torch_cfg(&cfg, &a)?)
        };
        let tk = |k: &str| {
            torch
                .as_ref()
                .and_then(|v| v[k].as_f64())
                .unwrap_or(f64::NAN)
        };
        let (t32, tbest) = (tk("infer_fp32_ms"), tk("infer_eager_best_ms"));
        println!(
            "\n{label} ({params} parameters, width {}, blocks {:?})",
            cfg.resnet_width, cfg.resnet_blocks
        );
        println!(
            "  {:<26} {:>9} {:>14} {:>16}",
            "path", "ms", "torch fp32/us", "torch best/us"
        );
        let mut rows = Vec::new();
        for (p, t) in paths.iter().zip(&ms) {
            println!(
                "  {:<26} {:>9.2} {:>14.2} {:>16.2}",
                p.name,
                t,
                t32 / t,
                tbest / t
            );
            rows.push(serde_json::json!({"path": p.name, "ms": t}));
        }
        if let Some(v) = &torch {
            for (k, l) in TORCH_KEYS {
                match v[k].as_f64() {
                    Some(t) => println!("  {:<26} {:>9.2}", format!("torch {l}"), t),
                    None => {
                        let err = k.replace("_ms", "_error");
                        if let Some(e) = v[&err].as_str() {
                            println!("  torch {l}: failed ({e})");
                        }
                    }
                }
            }
            println!("  {:<26} {:>9.2}", "torch eager best", tbest);
        }
        let train = if a.no_train {
            None
        } else {
            let t = train_step_ms(&cfg, &a, device)?;
            let tt = tk("train_step_per_sample_ms");
            println!(
                "  train step per sample (batch 4, fp32): ours {t:.1} ms, torch {tt:.1} ms, torch/us {:.2}",
                tt / t
            );
            Some(t)
        };
        let mut profiles = serde_json::Map::new();
        if a.profile {
            let folded: Vec<&PathRun> = paths.iter().filter(|p| p.folded.is_some()).collect();
            let mut table: Vec<(String, Vec<f64>)> = Vec::new();
            for (j, p) in folded.iter().enumerate() {
                let prof = profile(p.folded.as_ref().expect("folded"), &a, device)?;
                for (stage, share) in &prof {
                    match table.iter_mut().find(|r| &r.0 == stage) {
                        Some(r) => r.1[j] = *share,
                        None => {
                            let mut v = vec![f64::NAN; folded.len()];
                            v[j] = *share;
                            table.push((stage.clone(), v));
                        }
                    }
                }
                profiles.insert(p.name.clone(), serde_json::json!(prof));
            }
            println!("  per-stage share of the driving pass (sums to 100% per column):");
            print!("  {:<10}", "stage");
            for p in &folded {
                print!(" {:>18}", p.name);
            }
            println!();
            for (stage, v) in &table {
                print!("  {stage:<10}");
                for s in v {
                    print!(" {:>17.1}%", 100.0 * s);
                }
                println!();
            }
        }
        report.push(serde_json::json!({
            "model": label, "device": format!("{device:?}"), "parameters": params, "config": cfg,
            "paths": rows, "train_step_per_sample_ms": train,
            "torch": torch, "profile": profiles,
        }));
    }
    println!(
        "\ntorch X/us = PyTorch time / ours (> 1: we are faster); torch best = the fastest PyTorch eager path \
         (fp32, bf16 autocast, bf16-cl, each with or without BN folded); drive-* = waypoints + current action only"
    );
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
