//! `bkd bench sim`: frames per second per core of the synthetic world —
//! one simulation step (expert + traffic) plus rendering the three front
//! cameras and JPEG-encoding them at quality 20 — at Bench2Drive's
//! 1600×900 and at the demo resolution. Single-threaded, so the figure is
//! per core.
//!
//! Then the per-frame cost of closed-loop evaluation with a TCP policy
//! (`--model`, weights from `--weights` or random for timing): the policy
//! drives the ego car (a real closed loop: its control steps the world, the
//! route planner gives target point and command as `bkd sim eval` does), split
//! into sim step, render of the three cameras at `--loop-size` (eval's
//! default 1600×900), JPEG encode, decode + input build at the model's
//! input size, model, controller, once per model path (`--loop-paths`),
//! with `--threads` intra-op threads for the model and each of
//! `--image-threads` rayon threads for the cameras (render, JPEG encode and
//! decode of the three cameras run in parallel; 1 is the sequential loop).
//! Each (path, image threads) row is driven twice, the second time in the
//! reverse order of rows, and averaged. Timings are printed and written as
//! JSON; nothing asserts them.
//!
//! The world part runs once per look of `--visuals` (default plain and
//! varied, side by side: two passes each, the second in reverse order, so
//! that a machine whose load drifts weighs on both alike) and prints the
//! varied/plain ratio of the per-frame cost; the closed loop drives in
//! `--loop-visuals`.

use anyhow::{Context, Result};
use bkd_eval::tcp_policy::{ControlOptions, FrameTiming, ModelPath, TcpPolicy};
use bkd_sim::eval::{EVAL_DT, RouteInfo, SensorFrame, to_ego};
use bkd_sim::expert::Expert;
use bkd_sim::route::RoutePlanner;
use bkd_sim::scenario::{Scenario, ScenarioKind, route_set};
use bkd_sim::sensors::{Cameras, JPEG_QUALITY, encode_jpeg};
use bkd_sim::visuals::VisualsMode;
use bkd_tcp::infer::{InferOptions, Layout, Precision};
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
    /// Closed-loop frames per model path (0 skips the closed-loop part).
    #[arg(long, default_value_t = 20)]
    loop_frames: usize,
    /// Model preset of the closed-loop part.
    #[arg(long, default_value = "tcp-5.4m")]
    model: String,
    /// Its weights (safetensors); default: random weights (timing only).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Camera size of the closed-loop part, WxH (`bkd sim eval`'s default).
    #[arg(long, default_value = "1600x900")]
    loop_size: String,
    /// Model paths of the closed-loop part: `eager`, `fastest`, or a folded
    /// path's name (`folded-fp32`, `folded-fp32-cl`, `folded-bf16-cl`,
    /// `folded-bf16-mkldnn`, …).
    #[arg(long, value_delimiter = ',', default_values_t = vec!["eager".to_string(), "fastest".to_string()])]
    loop_paths: Vec<String>,
    /// Intra-op threads of the model.
    #[arg(long, default_value_t = 2)]
    threads: i32,
    /// Threads for the cameras' render, JPEG encode and decode in the
    /// closed-loop part, one row each (1: one camera after the other).
    #[arg(long, value_delimiter = ',', default_values_t = vec![1usize, 2])]
    image_threads: Vec<usize>,
    /// The model's input image, HxW (default: the preset's, 256x900 for
    /// the zoo); e.g. `64x224` for the experiment configs' reduced input.
    #[arg(long)]
    input: Option<String>,
    /// Looks of the world part, side by side: `plain`, `varied`.
    #[arg(long, value_delimiter = ',', default_values_t = vec!["plain".to_string(), "varied".to_string()])]
    visuals: Vec<String>,
    /// Look of the closed-loop part.
    #[arg(long, default_value = "varied")]
    loop_visuals: String,
}

fn parse_visuals(s: &str) -> Result<VisualsMode> {
    VisualsMode::from_name(s).with_context(|| format!("visuals '{s}': use plain or varied"))
}

/// Seconds of (sim, render, JPEG) and JPEG bytes over `frames` frames of
/// the bench scene in look `mode`.
fn world_pass(mode: VisualsMode, w: u32, h: u32, frames: usize) -> Result<[f64; 4]> {
    let sc = Scenario::build_with(ScenarioKind::SignalizedJunctionLeftTurn, 3, mode)?;
    let mut world = sc.world.clone();
    let mut expert = Expert::default();
    let mut cams = Cameras::new(w, h);
    let mut t = [0.0; 4];
    for _ in 0..frames {
        let t0 = Instant::now();
        let out = expert.act(&world, &sc.route);
        world.step(&out.control);
        let t1 = Instant::now();
        let imgs = cams.render(&world);
        let t2 = Instant::now();
        for img in &imgs {
            t[3] += encode_jpeg(img, JPEG_QUALITY)?.len() as f64;
        }
        let t3 = Instant::now();
        t[0] += (t1 - t0).as_secs_f64();
        t[1] += (t2 - t1).as_secs_f64();
        t[2] += (t3 - t2).as_secs_f64();
    }
    Ok(t)
}

/// The closed-loop model's architecture: the preset at `--input`'s size.
fn loop_config(a: &Args) -> Result<bkd_tcp::TcpConfig> {
    let p: bkd_tcp::Preset = a.model.parse()?;
    let cfg = p.config();
    Ok(match &a.input {
        None => cfg,
        Some(s) => {
            let (h, w) = crate::eval::pair(s, "--input")?;
            cfg.with_input(h, w)
        }
    })
}

fn parse_path(s: &str) -> Result<ModelPath> {
    if s == "eager" {
        return Ok(ModelPath::Eager);
    }
    if s == "fastest" {
        return Ok(ModelPath::fastest(tch::Device::Cpu));
    }
    for precision in [Precision::Float, Precision::BFloat16] {
        for layout in [Layout::Contiguous, Layout::ChannelsLast, Layout::Mkldnn] {
            let o = InferOptions {
                precision,
                layout,
                device: tch::Device::Cpu,
            };
            if o.name() == s {
                return Ok(ModelPath::Folded(o));
            }
        }
    }
    anyhow::bail!("--loop-paths '{s}': use eager, fastest or folded-{{fp32,bf16}}[-cl|-mkldnn]")
}

/// Mean milliseconds per closed-loop frame by step.
#[derive(Debug, Default, serde::Serialize)]
struct LoopRow {
    path: String,
    image_threads: usize,
    frames: usize,
    sim_ms: f64,
    render_ms: f64,
    encode_ms: f64,
    decode_ms: f64,
    model_ms: f64,
    control_ms: f64,
}

fn closed_loop(
    a: &Args,
    model: &bkd_tcp::TcpConfig,
    path: ModelPath,
    weights: &std::path::Path,
) -> Result<LoopRow> {
    let (w, h) = parse_size(&a.loop_size)?;
    let mut pol = TcpPolicy::from_config(
        model,
        weights,
        ControlOptions::default(),
        tch::Device::Cpu,
        &a.model,
    )?;
    pol.set_model_path(path)?;
    let spec = route_set(1, 3)
        .into_iter()
        .find(|r| r.kind == ScenarioKind::SignalizedJunctionLeftTurn)
        .context("route set has no SignalizedJunctionLeftTurn")?;
    let spec = spec.with_visuals(parse_visuals(&a.loop_visuals)?);
    let sc = Scenario::for_route(&spec)?;
    let mut world = sc.world.clone();
    world.dt = EVAL_DT;
    bkd_sim::eval::Policy::reset(
        &mut pol,
        &RouteInfo {
            spec,
            route: sc.route.clone(),
        },
    )?;
    let mut far = RoutePlanner::new(&sc.route.plan, 4.0, 50.0);
    let mut cams = Cameras::new(w, h);
    let mut row = LoopRow {
        path: path.name(),
        image_threads: rayon::current_num_threads(),
        ..Default::default()
    };
    // one untimed warm-up frame (first-call allocations, oneDNN primitives)
    for i in 0..=a.loop_frames {
        let t0 = Instant::now();
        let (tp, cmd) = far.run_step(world.ego.pos);
        let images = cams.render(&world);
        let t1 = Instant::now();
        let frame = SensorFrame {
            images,
            speed: world.ego.speed,
            target_point: to_ego(&world, tp),
            command: cmd,
            frame: world.frame,
        };
        let (c, t): (_, FrameTiming) = pol.act_timed(&frame)?;
        let t2 = Instant::now();
        world.step(&c);
        let t3 = Instant::now();
        if i > 0 {
            row.frames += 1;
            row.render_ms += (t1 - t0).as_secs_f64() * 1e3;
            row.sim_ms += (t3 - t2).as_secs_f64() * 1e3;
            row.encode_ms += t.encode_ms;
            row.decode_ms += t.decode_ms;
            row.model_ms += t.model_ms;
            row.control_ms += t.control_ms;
        }
    }
    let n = row.frames.max(1) as f64;
    for v in [
        &mut row.sim_ms,
        &mut row.render_ms,
        &mut row.encode_ms,
        &mut row.decode_ms,
        &mut row.model_ms,
        &mut row.control_ms,
    ] {
        *v /= n;
    }
    Ok(row)
}

/// `0..n`, then `n-1..=0`: rows timed in two passes, the second in reverse
/// order, so that a machine whose load drifts weighs on every row alike.
fn there_and_back(n: usize) -> impl Iterator<Item = usize> {
    (0..n).chain((0..n).rev())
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
    let pool = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build()
            .context("building a rayon pool")
    };
    // The world part is per core: the three cameras one after the other.
    let one_thread = pool(1)?;
    println!(
        "bkd bench sim: world part on 1 thread, scenario SignalizedJunctionLeftTurn (junction, traffic), {} frames per size and look (2 passes of {})",
        2 * a.frames,
        a.frames
    );
    let modes = a
        .visuals
        .iter()
        .map(|s| parse_visuals(s))
        .collect::<Result<Vec<_>>>()?;
    for size in &a.sizes {
        let (w, h) = parse_size(size)?;
        let mut sums = vec![[0.0f64; 4]; modes.len()];
        for k in there_and_back(modes.len()) {
            let t = one_thread.install(|| world_pass(modes[k], w, h, a.frames))?;
            for (s, v) in sums[k].iter_mut().zip(t) {
                *s += v;
            }
        }
        let n = 2.0 * a.frames.max(1) as f64;
        let mut per_frame = vec![];
        for (mode, [t_sim, t_render, t_jpeg, bytes]) in modes.iter().zip(&sums) {
            let total = t_sim + t_render + t_jpeg;
            let fps = n / total.max(1e-12);
            per_frame.push(total / n * 1e3);
            println!(
                "{w}x{h} {:<6}: {fps:8.1} frames/s/core  (per frame: sim {:.2} ms, render 3 cams {:.2} ms, jpeg q20 {:.2} ms; {:.0} KiB/frame)",
                mode.name(),
                t_sim / n * 1e3,
                t_render / n * 1e3,
                t_jpeg / n * 1e3,
                bytes / n / 1024.0
            );
            rows.push(serde_json::json!({
                "width": w, "height": h, "visuals": mode.name(), "frames": 2 * a.frames,
                "fps_per_core": fps, "sim_ms": t_sim / n * 1e3, "render_ms": t_render / n * 1e3,
                "jpeg_ms": t_jpeg / n * 1e3, "frame_ms": total / n * 1e3,
            }));
        }
        if let (Some(p), Some(v)) = (
            modes.iter().position(|m| m.is_plain()),
            modes.iter().position(|m| !m.is_plain()),
        ) {
            println!(
                "{w}x{h}: varied / plain per frame = {:.3}",
                per_frame[v] / per_frame[p].max(1e-12)
            );
        }
    }
    let mut loops = vec![];
    if a.loop_frames > 0 {
        tch::set_num_threads(a.threads);
        let paths = a
            .loop_paths
            .iter()
            .map(|s| parse_path(s))
            .collect::<Result<Vec<_>>>()?;
        let dir = tempfile::tempdir()?;
        let c = loop_config(&a)?;
        let weights = match &a.weights {
            Some(w) => w.clone(),
            None => {
                let w = dir.path().join("random.safetensors");
                tch::manual_seed(0);
                bkd_tcp::weights::TcpModel::new(&c, tch::Device::Cpu)?
                    .save(&w, bkd_core::checkpoint::StorageDtype::F32)?;
                w
            }
        };
        println!(
            "closed loop: {} at {}x{} driving (fusion only_traj), cameras {} ({} look), {} frames after 1 warm-up, model on {} threads{}",
            a.model,
            c.image_height,
            c.image_width,
            a.loop_size,
            a.loop_visuals,
            a.loop_frames,
            a.threads,
            if a.weights.is_none() {
                ", random weights"
            } else {
                ""
            }
        );
        println!(
            "  {:<20} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>8}",
            "path",
            "img",
            "sim",
            "render",
            "encode",
            "decode",
            "model",
            "control",
            "total ms",
            "frames/s"
        );
        let combos: Vec<(ModelPath, usize)> = paths
            .iter()
            .flat_map(|p| a.image_threads.iter().map(move |&n| (*p, n.max(1))))
            .collect();
        let pools = a
            .image_threads
            .iter()
            .map(|&n| Ok((n.max(1), pool(n)?)))
            .collect::<Result<std::collections::BTreeMap<_, _>>>()?;
        let mut sums: Vec<Option<LoopRow>> = (0..combos.len()).map(|_| None).collect();
        for k in there_and_back(combos.len()) {
            let (p, n) = combos[k];
            let r = pools[&n].install(|| closed_loop(&a, &c, p, &weights))?;
            sums[k] = Some(match sums[k].take() {
                None => r,
                Some(s) => LoopRow {
                    frames: s.frames + r.frames,
                    sim_ms: (s.sim_ms + r.sim_ms) / 2.0,
                    render_ms: (s.render_ms + r.render_ms) / 2.0,
                    encode_ms: (s.encode_ms + r.encode_ms) / 2.0,
                    decode_ms: (s.decode_ms + r.decode_ms) / 2.0,
                    model_ms: (s.model_ms + r.model_ms) / 2.0,
                    control_ms: (s.control_ms + r.control_ms) / 2.0,
                    ..s
                },
            });
        }
        for r in sums.into_iter().flatten() {
            let total =
                r.sim_ms + r.render_ms + r.encode_ms + r.decode_ms + r.model_ms + r.control_ms;
            println!(
                "  {:<20} {:>6} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.3} {:>9.2} {:>8.1}",
                r.path,
                r.image_threads,
                r.sim_ms,
                r.render_ms,
                r.encode_ms,
                r.decode_ms,
                r.model_ms,
                r.control_ms,
                total,
                1e3 / total.max(1e-9)
            );
            loops.push(r);
        }
        println!(
            "  (per frame, ms, the mean of two drives; img: rayon threads of the cameras' render, encode and decode; sim on one thread; bkd sim eval adds the route monitor)"
        );
    }
    if let Some(p) = &a.json {
        let v = serde_json::json!({"world": rows, "closed_loop": loops});
        std::fs::write(p, serde_json::to_vec_pretty(&v)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
