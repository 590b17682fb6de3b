//! The Bench2Drive agent's per-frame path (`agents/bkd_tcp_agent.py`,
//! `BkdTcpPolicy`, no CARLA) against bkd-sim's closed-loop `TcpPolicy` on
//! the same recorded synthetic frames (issue #10): a random-init tcp-5.4m
//! at 64×96 is exported (`bkd export`, TorchScript), an expert drive is
//! recorded frame by frame (three cameras, speed, pose, route target and
//! command), `TcpPolicy` drives on each frame in Rust, the agent in Python
//! (`agents/tests/check_frame.py`), for each fusion mode with Bench2Drive's
//! agent limits; controls must agree within 1e-4 and the agent's
//! ego-frame target point (from pose and compass) with bkd-sim's.
//!
//! The images given to Python are the cameras after the JPEG q20 round
//! trip as bkd-data decodes it (what `TcpPolicy` feeds its reader); the
//! agent's own round trip (`_rgb`, OpenCV) needs CARLA's BGRA frames and
//! another encoder, and is not part of this check.

use bkd_core::checkpoint::StorageDtype;
use bkd_eval::tcp_policy::{ControlOptions, ModelPath, TcpPolicy};
use bkd_sim::eval::{EVAL_DT, Policy, RouteInfo, SensorFrame, to_ego};
use bkd_sim::expert::Expert;
use bkd_sim::route::RoutePlanner;
use bkd_sim::scenario::{RouteSpec, Scenario, ScenarioKind};
use bkd_sim::sensors::{Cameras, JPEG_QUALITY, encode_jpeg};
use bkd_tcp::fusion::{FusionMode, PostProcess};
use bkd_tcp::infer::InferOptions;
use bkd_tcp::weights::TcpModel;
use bkd_tcp::{Preset, TcpConfig};
use std::path::{Path, PathBuf};
use tch::Device;

const H: i64 = 64;
const W: i64 = 96;
/// Frames recorded (the first is the agent limits' zero warm-up frame).
const FRAMES: usize = 5;
/// Every fusion mode, with Bench2Drive's agent limits (as exported) and
/// without them (the controller's own output).
const RUNS: [(FusionMode, PostProcess); 6] = [
    (FusionMode::OnlyTraj, PostProcess::BENCH2DRIVE),
    (FusionMode::OnlyCtrl, PostProcess::BENCH2DRIVE),
    (FusionMode::Merge, PostProcess::BENCH2DRIVE),
    (FusionMode::OnlyTraj, PostProcess::None),
    (FusionMode::OnlyCtrl, PostProcess::None),
    (FusionMode::Merge, PostProcess::None),
];

/// Random weights with non-trivial BatchNorm statistics, and a waypoint
/// head that steps 2.6 m ahead per 0.5 s (5.2 m/s) plus a scaled-up random, input-
/// dependent part (a random-init TCP predicts waypoints near the ego, so
/// the controller would only ever brake and steer and throttle would go
/// untested).
fn weights(cfg: &TcpConfig, path: &Path) {
    tch::manual_seed(21);
    let m = TcpModel::new(cfg, Device::Cpu).unwrap();
    tch::no_grad(|| {
        for (k, mut v) in m.vs.variables() {
            if k == "output_traj.bias" {
                v.copy_(&tch::Tensor::from_slice(&[2.6f32, 0.0]));
            } else if k == "output_traj.weight" {
                let x = &v * 8.0;
                v.copy_(&x);
            } else if k.ends_with("running_mean") {
                v.copy_(&((v.rand_like() - 0.5) * 0.4));
            } else if k.ends_with("running_var") {
                v.copy_(&(v.rand_like() + 0.5));
            } else if k.contains("bn") || k.contains("downsample.1") {
                v.copy_(&(v.rand_like() * 0.5 + 0.75));
            }
        }
    });
    m.save(path, StorageDtype::F32).unwrap();
}

/// One camera after the JPEG round trip, as bkd-data decodes it, as PNG.
fn write_png(img: &image::RgbImage, path: &Path) {
    let jpeg = encode_jpeg(img, JPEG_QUALITY).unwrap();
    let rgb = bkd_data::image::decode_jpeg(&jpeg, path, 8).unwrap();
    image::save_buffer(
        path,
        &rgb.data,
        rgb.width as u32,
        rgb.height as u32,
        image::ColorType::Rgb8,
    )
    .unwrap();
}

#[test]
fn agent_per_frame_path_matches_tcp_policy() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Preset::Tcp5m.config().with_input(H, W);
    let w = dir.path().join("w.safetensors");
    weights(&cfg, &w);
    let exported = dir.path().join("exported");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_bkd"))
        .args([
            "export", "--model", "tcp-5.4m", "--height", "64", "--width", "96",
        ])
        .arg("--weights")
        .arg(&w)
        .arg("--out")
        .arg(&exported)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "bkd export: {}",
        String::from_utf8_lossy(&o.stderr)
    );

    // Rust: one TcpPolicy per fusion mode, Bench2Drive's agent limits. The
    // agent runs the exported fp32 TorchScript, so the policy runs an fp32
    // path too (its default is bf16 on AMX CPUs, whose rounding moves the
    // controls by ~1e-3, more than this test's tolerance).
    let mut policies: Vec<TcpPolicy> = RUNS
        .iter()
        .map(|&(mode, post)| {
            let o = ControlOptions { mode, post };
            let mut p = TcpPolicy::from_config(&cfg, &w, o, Device::Cpu, "agent-check").unwrap();
            p.set_model_path(ModelPath::Folded(InferOptions::fp32(Device::Cpu)))
                .unwrap();
            p
        })
        .collect();
    // An expert drive through a signalised left turn; frames recorded once
    // the ego moves, so speed and the PIDs matter.
    let spec = RouteSpec {
        id: 0,
        kind: ScenarioKind::SignalizedJunctionLeftTurn,
        seed: 17,
        visuals: bkd_sim::visuals::VisualsMode::Plain,
    };
    let sc = Scenario::build(spec.kind, spec.seed).unwrap();
    let (route, mut world) = (sc.route.clone(), sc.world.clone());
    world.dt = EVAL_DT;
    for p in &mut policies {
        p.reset(&RouteInfo {
            spec,
            route: route.clone(),
        })
        .unwrap();
    }
    let mut expert = Expert::default();
    let mut planner = RoutePlanner::new(&route.plan, 4.0, 50.0);
    let (cw, ch) = bkd_eval::camera_for_input(H, W, false);
    let mut cams = Cameras::new(cw, ch);
    let frames_dir = dir.path().join("frames");
    std::fs::create_dir_all(&frames_dir).unwrap();
    let mut frames = Vec::new();
    let mut rust: Vec<Vec<[f64; 3]>> = vec![Vec::new(); RUNS.len()];
    let mut rust_targets = Vec::new();
    let (mut step, mut last) = (0usize, 0usize);
    while frames.len() < FRAMES {
        assert!(
            step < 4000,
            "the drive found only {} turning frames",
            frames.len()
        );
        let (tp, cmd) = planner.run_step(world.ego.pos);
        let target = to_ego(&world, tp);
        // frames in a turn (the target off the ego's axis), so the turn
        // controller has work; the first one is the warm-up frame
        let wanted = step >= last + 3
            && world.ego.speed > 1.0
            && (frames.is_empty() || target[1].abs() > 0.3);
        if wanted {
            last = step;
            let images = cams.render(&world);
            let k = frames.len();
            let names: Vec<String> = ["front_left", "front", "front_right"]
                .iter()
                .map(|c| format!("{k}_{c}.png"))
                .collect();
            for (img, n) in images.iter().zip(&names) {
                write_png(img, &frames_dir.join(n));
            }
            let frame = SensorFrame {
                images,
                speed: world.ego.speed,
                target_point: target,
                command: cmd,
                frame: world.frame,
            };
            for (p, out) in policies.iter_mut().zip(&mut rust) {
                let c = p.act(&frame, &world).unwrap();
                out.push([c.throttle, c.steer, c.brake]);
            }
            rust_targets.push(target);
            frames.push(serde_json::json!({
                "images": names,
                "speed": world.ego.speed,
                "command": cmd,
                // the compass, as the data's theta: yaw + π/2
                "pose": [world.ego.pos.x, world.ego.pos.y, world.ego.yaw + std::f64::consts::FRAC_PI_2],
                "target_world": [tp.x, tp.y],
                "target_point": target,
            }));
        }
        let c = expert.act(&world, &route).control;
        world.step(&c);
        step += 1;
    }
    let frames_json = frames_dir.join("frames.json");
    std::fs::write(
        &frames_json,
        serde_json::to_string(&serde_json::json!({ "frames": frames })).unwrap(),
    )
    .unwrap();

    let script: PathBuf =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../agents/tests/check_frame.py");
    let names: Vec<String> = RUNS
        .iter()
        .map(|(m, p)| format!("{}/{}", m.name(), p.name()))
        .collect();
    let o = bkd_testsupport::python_command()
        .arg(&script)
        .arg(&exported)
        .arg(&frames_json)
        .args(&names)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "check_frame.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let mut moving = 0;
    for ((name, (_, post)), rust) in names.iter().zip(&RUNS).zip(&rust) {
        let got = &py["runs"][name];
        let controls: Vec<[f64; 3]> = serde_json::from_value(got["controls"].clone()).unwrap();
        let targets: Vec<[f64; 2]> = serde_json::from_value(got["targets"].clone()).unwrap();
        assert_eq!(controls.len(), FRAMES, "{name}");
        if *post != PostProcess::None {
            assert_eq!(controls[0], [0.0, 0.0, 0.0], "{name}: warm-up frame");
        }
        for (k, (r, p)) in rust.iter().zip(&controls).enumerate() {
            for (i, c) in ["throttle", "steer", "brake"].iter().enumerate() {
                assert!(
                    (r[i] - p[i]).abs() <= 1e-4,
                    "{name}, frame {k}, {c}: TcpPolicy {r:?}, agent {p:?}"
                );
            }
            moving += (r[0] > 0.0 && r[1] != 0.0) as usize;
        }
        for (r, p) in rust_targets.iter().zip(&targets) {
            assert!(
                (r[0] - p[0]).abs() < 1e-9 && (r[1] - p[1]).abs() < 1e-9,
                "target point: bkd-sim {r:?}, agent {p:?}"
            );
        }
        eprintln!("{name}: rust {rust:?}\n{name}: agent {controls:?}");
    }
    // Not a trivial agreement: some frames throttle and steer.
    assert!(moving > 0, "every control was a pure brake or straight");
}
