//! `bkd demo`: the end-to-end smoke on a machine with no data — the
//! synthetic world records expert clips in the Bench2Drive layout, the real
//! reader indexes and batches them, the teacher and a student run an
//! eval-mode forward on a batch (their open-loop L2 is that of untrained,
//! randomly initialised weights until `distill` exists), and the expert is
//! scored closed loop with Bench2Drive's metrics. Everything it writes goes
//! under `--out`, with a `demo.json` summary.

use anyhow::{Context, Result};
use bkd_data::{DataConfig, Dataset, Loader, LoaderConfig};
use bkd_sim::clip::{GenConfig, generate};
use bkd_sim::eval::{EvalConfig, ExpertPolicy, evaluate};
use bkd_sim::metrics::Criteria;
use bkd_sim::scenario::route_set;
use bkd_tcp::config::Preset;
use bkd_tcp::weights::TcpModel;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use tch::Kind;

/// Arguments of `bkd demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder (clips, evaluation, demo.json).
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Clips to record (clip k has scenario type k mod 16, `ScenarioKind::ALL`).
    #[arg(long, default_value_t = 4)]
    clips: usize,
    /// Frames per clip (the reader needs at least 27 for one sample).
    #[arg(long, default_value_t = 120)]
    frames: usize,
    /// Camera width of the recorded clips.
    #[arg(long, default_value_t = 400)]
    width: u32,
    /// Camera height of the recorded clips.
    #[arg(long, default_value_t = 225)]
    height: u32,
    /// Routes of the closed-loop set to run with the expert (one per
    /// scenario type for 9).
    #[arg(long, default_value_t = 9)]
    routes: usize,
    /// Seed of the recorded clips and the route set.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Device for the model forward (cpu, cuda, cuda:N, auto).
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Runs `bkd demo`.
pub fn run(a: Args) -> Result<()> {
    let device = crate::device::parse_device(&a.device)?;
    let env = crate::env::report();
    println!(
        "[1/4] libtorch {} on {:?} ({} threads, {} CUDA device(s))",
        env.libtorch_version, device, env.threads, env.cuda_devices
    );

    let clips_dir = a.out.join("clips");
    let t = Instant::now();
    let gen_cfg = GenConfig {
        out: clips_dir.clone(),
        clips: a.clips,
        seed: a.seed,
        width: a.width,
        height: a.height,
        max_frames: Some(a.frames),
    };
    let infos = generate(&gen_cfg, &|done, total, info| {
        eprintln!(
            "  clip {done}/{total}: {} ({} frames)",
            info.name, info.frames
        )
    })?;
    let frames: usize = infos.iter().map(|i| i.frames).sum();
    println!(
        "[2/4] recorded {} clips, {frames} frames at {}x{} in {:.1} s -> {}",
        infos.len(),
        a.width,
        a.height,
        t.elapsed().as_secs_f64(),
        clips_dir.display()
    );

    let ds = Arc::new(Dataset::open(&clips_dir, DataConfig::default())?);
    let report = ds.check_all()?;
    println!(
        "[3/4] reader: {} samples from {} frames, {} skipped",
        ds.len(),
        ds.frames(),
        report.skipped()
    );
    let loader = Loader::new(
        Arc::clone(&ds),
        LoaderConfig {
            batch_size: 4,
            ..LoaderConfig::default()
        },
    )?;
    let batch = loader
        .epoch(0)
        .next()
        .context("the recorded clips gave no sample")??
        .to_device(device);
    let mut models = vec![];
    for preset in [Preset::Tcp26m, Preset::Tcp5m] {
        tch::manual_seed(a.seed as i64);
        let m = TcpModel::new(&preset.config(), device)?;
        let t = Instant::now();
        let out = tch::no_grad(|| {
            m.model
                .forward_t(&batch.image, &batch.state, &batch.target_point, false)
        });
        let l2 = (&out.pred_wp - &batch.waypoints)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .sqrt()
            .mean(Kind::Float)
            .double_value(&[]);
        let params = bkd_tcp::model::parameter_count(&m.vs);
        println!(
            "      {}: {params} parameters, forward of {} samples {:?} in {:.0} ms, \
             open-loop L2 {l2:.2} m (untrained weights)",
            preset.name(),
            batch.len(),
            batch.image.size(),
            t.elapsed().as_secs_f64() * 1e3
        );
        models.push(serde_json::json!({
            "preset": preset.name(), "parameters": params, "open_loop_l2_untrained": l2,
        }));
    }

    let routes: Vec<_> = route_set(5, a.seed).into_iter().take(a.routes).collect();
    let eval_dir = a.out.join("eval_expert");
    let cfg = EvalConfig {
        out: eval_dir.clone(),
        width: a.width,
        height: a.height,
        criteria: Criteria::default(),
        topdown: true,
        // the demo records fresh clips each time: its evaluation starts over too
        record: bkd_sim::eval::RunRecord::plain(
            "expert",
            a.seed,
            5,
            routes.len(),
            a.width,
            a.height,
        ),
        restart: true,
    };
    let t = Instant::now();
    let res = evaluate(
        &routes,
        &mut ExpertPolicy::default(),
        &cfg,
        &mut |_, _, _, _| {},
    )?;
    let s = &res.summary;
    println!(
        "[4/4] expert closed loop on {} routes in {:.1} s: {} -> {}",
        routes.len(),
        t.elapsed().as_secs_f64(),
        s.one_line(),
        eval_dir.join("results.json").display()
    );
    let summary = serde_json::json!({
        "libtorch": env.libtorch_version,
        "device": format!("{device:?}"),
        "clips": infos.len(), "frames": frames,
        "samples": ds.len(), "skipped": report.skipped(),
        "batch_image_shape": batch.image.size(),
        "models": models,
        "expert_eval": serde_json::to_value(s)?,
    });
    let path = a.out.join("demo.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!("summary -> {}", path.display());
    Ok(())
}
