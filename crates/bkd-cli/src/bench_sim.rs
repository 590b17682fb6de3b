//! `bkd bench sim`: frames per second per core of the synthetic world —
//! one simulation step (expert + traffic) plus rendering the three front
//! cameras and JPEG-encoding them at quality 20 — at Bench2Drive's
//! 1600×900 and at the demo resolution. Single-threaded, so the figure is
//! per core. Timings are printed and written as JSON; nothing asserts them.

use anyhow::{Context, Result};
use bkd_sim::expert::Expert;
use bkd_sim::scenario::{Scenario, ScenarioKind};
use bkd_sim::sensors::{Cameras, JPEG_QUALITY, encode_jpeg};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `bkd bench sim`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Frames per resolution.
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Resolutions as WxH (default: 1600x900 and 400x225).
    #[arg(long, value_delimiter = ',', default_values_t = vec!["1600x900".to_string(), "400x225".to_string()])]
    sizes: Vec<String>,
    /// Write the timings here as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .with_context(|| format!("size '{s}' is not WxH"))?;
    Ok((
        w.parse().with_context(|| format!("width in '{s}'"))?,
        h.parse().with_context(|| format!("height in '{s}'"))?,
    ))
}

/// Runs `bkd bench sim`.
pub fn run(a: Args) -> Result<()> {
    let mut rows = vec![];
    println!(
        "bkd bench sim: 1 thread, scenario SignalizedJunctionLeftTurn (junction, traffic), {} frames per size",
        a.frames
    );
    for size in &a.sizes {
        let (w, h) = parse_size(size)?;
        let sc = Scenario::build(ScenarioKind::SignalizedJunctionLeftTurn, 3)?;
        let mut world = sc.world.clone();
        let mut expert = Expert::default();
        let mut cams = Cameras::new(w, h);
        let (mut t_sim, mut t_render, mut t_jpeg, mut bytes) = (0.0, 0.0, 0.0, 0usize);
        for _ in 0..a.frames {
            let t0 = Instant::now();
            let out = expert.act(&world, &sc.route);
            world.step(&out.control);
            let t1 = Instant::now();
            let imgs = cams.render(&world);
            let t2 = Instant::now();
            for img in &imgs {
                bytes += encode_jpeg(img, JPEG_QUALITY)?.len();
            }
            let t3 = Instant::now();
            t_sim += (t1 - t0).as_secs_f64();
            t_render += (t2 - t1).as_secs_f64();
            t_jpeg += (t3 - t2).as_secs_f64();
        }
        let n = a.frames.max(1) as f64;
        let total = t_sim + t_render + t_jpeg;
        let fps = n / total.max(1e-12);
        println!(
            "{w}x{h}: {fps:8.1} frames/s/core  (per frame: sim {:.2} ms, render 3 cams {:.2} ms, jpeg q20 {:.2} ms; {:.0} KiB/frame)",
            t_sim / n * 1e3,
            t_render / n * 1e3,
            t_jpeg / n * 1e3,
            bytes as f64 / n / 1024.0
        );
        rows.push(serde_json::json!({
            "width": w, "height": h, "frames": a.frames, "fps_per_core": fps,
            "sim_ms": t_sim / n * 1e3, "render_ms": t_render / n * 1e3, "jpeg_ms": t_jpeg / n * 1e3,
        }));
    }
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_vec_pretty(&rows)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
