//! Times the camera renderer on the bench junction scene
//! (`bkd_sim::render::bench_scene`) from Bench2Drive's three front cameras.
//!
//! ```text
//! cargo run --release -p bkd-sim --example render_bench [-- OUT_DIR]
//! ```
//! Prints milliseconds per image at 400×225 and 1600×900, for a
//! [`Renderer`] that reuses its ground index (the world's case) and for
//! `render_camera`, which indexes the ground on every call. With `OUT_DIR`,
//! also writes the three views at both sizes and a top-down plot as PNGs.

use std::time::Instant;

use bkd_sim::render::bench::{BENCH_EGO_XY, BENCH_EGO_YAW};
use bkd_sim::render::camera::{Renderer, render_camera};
use bkd_sim::render::rig::{BENCH2DRIVE_RIG, bench2drive_rig};
use bkd_sim::render::scene::RenderScene;
use bkd_sim::render::topdown::{EGO_PATH, Marker, TopDownPlot};
use bkd_sim::render::{RenderError, bench_scene};

/// This thread's CPU time so far, seconds (Linux `schedstat`; `None`
/// elsewhere). On a shared machine it is steadier than wall time.
fn thread_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

/// Runs `f` `n` times; (wall, CPU) milliseconds per call.
fn time(n: usize, mut f: impl FnMut(usize)) -> (f64, f64) {
    let (t, c) = (Instant::now(), thread_cpu_s());
    for k in 0..n {
        f(k);
    }
    let wall = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    let cpu = match (c, thread_cpu_s()) {
        (Some(a), Some(b)) => (b - a) * 1e3 / n as f64,
        _ => f64::NAN,
    };
    (wall, cpu)
}

fn main() -> Result<(), RenderError> {
    let out = std::env::args().nth(1);
    let scene = bench_scene();
    let rig = bench2drive_rig(BENCH_EGO_XY, BENCH_EGO_YAW);
    let mut renderer = Renderer::default();
    // Where the time goes: the same views with ground only, and with
    // boxes only (no ground polygons).
    let ground_only = RenderScene {
        ground: scene.ground.clone(),
        ..Default::default()
    };
    let boxes_only = RenderScene {
        ground: Vec::new(),
        ..scene.clone()
    };
    println!("ms per image, wall / thread CPU:");
    for (w, h, frames) in [(400u32, 225u32, 300usize), (1600, 900, 20)] {
        // Warm up (and build the ground index once).
        for cam in &rig {
            std::hint::black_box(renderer.render(&scene, cam, w, h));
        }
        let (wall, cpu) = time(3 * frames, |k| {
            // Move the ego a little so no frame repeats.
            let xy = [BENCH_EGO_XY[0] + 0.1 * (k / 3) as f32, BENCH_EGO_XY[1]];
            let cam = bench2drive_rig(xy, BENCH_EGO_YAW)[k % 3];
            std::hint::black_box(renderer.render(&scene, &cam, w, h));
        });
        println!(
            "{w}x{h}: {wall:.2} / {cpu:.2}  Renderer (cached ground index) -> {:.1} rig frames/s/core (CPU)",
            1e3 / (3.0 * cpu)
        );
        let (wall, cpu) = time(frames.min(30), |_| {
            std::hint::black_box(render_camera(&scene, &rig[1], w, h));
        });
        println!("{w}x{h}: {wall:.2} / {cpu:.2}  render_camera (ground indexed per call), FRONT");
        for (what, s) in [
            ("ground only", &ground_only),
            ("boxes+lights only", &boxes_only),
        ] {
            let mut r = Renderer::default();
            std::hint::black_box(r.render(s, &rig[1], w, h));
            let (wall, cpu) = time(3 * frames.min(60), |k| {
                std::hint::black_box(r.render(s, &rig[k % 3], w, h));
            });
            println!("{w}x{h}: {wall:.2} / {cpu:.2}    {what}");
        }
    }
    if let Some(dir) = out {
        for (w, h) in [(400u32, 225u32), (1600, 900)] {
            for (cam, spec) in rig.iter().zip(BENCH2DRIVE_RIG) {
                let path = format!("{dir}/render_{}_{w}x{h}.png", spec.name.to_lowercase());
                let img = renderer.render(&scene, cam, w, h);
                img.save(&path).map_err(|source| RenderError::Write {
                    path: path.clone().into(),
                    source,
                })?;
            }
        }
        // 35 m before the ego's (red) light, as the planner sees it.
        let near = bench2drive_rig([-26.5, BENCH_EGO_XY[1]], BENCH_EGO_YAW)[1];
        let path = format!("{dir}/render_cam_front_light35m_400x225.png");
        renderer
            .render(&scene, &near, 400, 225)
            .save(&path)
            .map_err(|source| RenderError::Write {
                path: path.clone().into(),
                source,
            })?;
        // The same after a JPEG quality-20 round trip, as the dataset stores it.
        let img = renderer.render(&scene, &near, 400, 225);
        let mut jpg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpg, 20)
            .encode(img.as_raw(), 400, 225, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| RenderError::InvalidPlot {
                field: "jpeg",
                reason: e.to_string(),
            })?;
        let path = format!("{dir}/render_cam_front_light35m_400x225_q20.png");
        let back = image::load_from_memory(&jpg).map_err(|source| RenderError::Write {
            path: path.clone().into(),
            source,
        })?;
        back.to_rgb8()
            .save(&path)
            .map_err(|source| RenderError::Write {
                path: path.clone().into(),
                source,
            })?;
        let mut plot = TopDownPlot::new([-70.0, -70.0, 70.0, 70.0], 4.0)?;
        plot.ground(&scene).footprints(&scene);
        plot.path(
            &[
                [-60.0, 1.75],
                BENCH_EGO_XY,
                [-4.0, 1.75],
                [1.75, -5.0],
                [1.75, -60.0],
            ],
            EGO_PATH,
            3.0,
        );
        plot.marker([-60.0, 1.75], Marker::Start)
            .marker([1.75, -60.0], Marker::Goal)
            .marker([-9.0, 1.75], Marker::RedLight)
            .label([-68.0, -68.0], "BENCH SCENE", [0, 0, 0], 2);
        plot.save_png(format!("{dir}/render_topdown.png"))?;
        println!("wrote PNGs to {dir}");
    }
    Ok(())
}
