//! End to end on a tiny real run: two synthetic clips, one epoch of plain
//! training of a tiny TCP (32×96 input), then the evaluation of its run
//! folder (open loop on the held-out clip, one short closed-loop route,
//! latency with two forwards), the comparison, and the bad inputs.

use super::*;
use bkd_distill::config::RunConfig;
use bkd_distill::train::{RunOptions, train};
use bkd_sim::clip::GenConfig;

const RUN: &str = r#"
variant = "none"
seed = 3
fit_buckets = false
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
dropout = 0.0
image_height = 32
image_width = 96
[data]
strict = true
[data.image]
height = 32
width = 96
[data.bev]
size = 24
resolution = 1.0
[loader]
batch_size = 4
workers = 1
prefetch = 8
[budget]
epochs = 1
[validation]
holdout = 0.5
batch_size = 8
[log]
curves_every_steps = 0
"#;

/// A tiny run folder trained on six recorded clips (one per scenario
/// type 0..6; the last three by name held out); returns its path.
fn tiny_run(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    let (w, h) = camera_for_input(32, 96, false);
    bkd_sim::clip::generate(
        &GenConfig {
            out: data.clone(),
            clips: 6,
            seed: 5,
            width: w,
            height: h,
            // 20 s: the signalised clips reach their light, which turns
            // red as the ego approaches, and wait at it
            max_frames: Some(200),
        },
        &|_, _, _| {},
    )
    .unwrap();
    let cfg = RunConfig::from_toml_str(RUN, "test", &[]).unwrap();
    let run = dir.join("run");
    train(
        &cfg,
        &RunOptions {
            data,
            out: run.clone(),
            teacher: None,
            device: Device::Cpu,
            progress: false,
            stop_after: None,
            inject_nan_at: Vec::new(),
        },
    )
    .unwrap();
    run
}

fn short_routes(cam: (u32, u32)) -> ClosedLoopSpec {
    ClosedLoopSpec {
        route_seed: 1_000_003,
        per_type: 1,
        routes: Some(1),
        width: cam.0,
        height: cam.1,
        control: ControlOptions::default(),
        topdown: true,
        // 1.5 s of driving at most: a test of the plumbing, not of driving.
        criteria: Criteria {
            timeout_base: 1.5,
            timeout_per_m: 0.0,
            blocked_s: 1.5,
            ..Criteria::default()
        },
        workers: 1,
        references: None,
        visuals: bkd_sim::visuals::VisualsMode::Plain,
    }
}

#[test]
fn camera_covers_the_input_without_enlarging() {
    assert_eq!(camera_for_input(256, 900, false), (464, 261));
    assert_eq!(camera_for_input(64, 224, false), (128, 72));
    assert_eq!(camera_for_input(32, 96, false), (64, 36));
    assert_eq!(camera_for_input(256, 256, true), (464, 261));
    for (h, w) in [(256, 900), (64, 224), (100, 1000), (40, 33)] {
        let (cw, ch) = camera_for_input(h, w, false);
        let joined: usize = bkd_data::image::crop_columns(cw as usize)
            .iter()
            .map(|(a, b)| b - a)
            .sum();
        assert!(joined as i64 >= w && ch as i64 >= h);
        // and 16 px narrower would not do
        let n = cw as usize - 16;
        let joined: usize = bkd_data::image::crop_columns(n)
            .iter()
            .map(|(a, b)| b - a)
            .sum();
        assert!((joined as i64) < w || ((n * 9 / 16) as i64) < h);
    }
}

#[test]
fn evaluates_a_run_folder_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let rm = from_run(&run).unwrap();
    assert!(rm.weights_from.starts_with("best checkpoint"), "{rm:?}");
    assert_eq!(rm.val_clips.len(), 3);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();

    let out = dir.path().join("eval");
    let mut req = rm.request(&out, Device::Cpu);
    let cam = camera_for_input(rm.config.image_height, rm.config.image_width, false);
    req.closed_loop = Some(short_routes(cam));
    req.latency = Some(LatencySpec {
        iters: 2,
        warmup: 0,
        bf16: true,
    });
    let mut lines = Vec::new();
    let r = evaluate(&req, &mut |s| lines.push(s.to_string())).unwrap();

    // Open loop: training's validation pass on the same clip and weights
    // (the best checkpoint is the last validation's) gives the same numbers.
    let o = r.open_loop.as_ref().unwrap();
    let last_val = &summary["last_val"];
    assert_eq!(o.all.samples as u64, last_val["samples"].as_u64().unwrap());
    let v = last_val["val_loss"].as_f64().unwrap();
    assert!(
        (o.all.val_loss - v).abs() <= 1e-6 * v.abs().max(1.0),
        "{} vs {v}",
        o.all.val_loss
    );
    // The safety subset: the union of the two rules.
    let s = o.safety.samples;
    assert!(s <= o.all.samples);
    assert!(s >= o.frames_near_agent.max(o.frames_red_light));
    assert!(s <= o.frames_near_agent + o.frames_red_light);
    assert_eq!(o.safety_radius_m, 10.0);
    // The two signalised-junction clips wait at a red light: a real, strict
    // subset.
    assert!(o.frames_red_light > 0 && s < o.all.samples, "{o:?}");
    // Start from stop: the expert waits at that light, so there are stopped
    // frames, each either a start or a hold frame.
    let st = o.start_from_stop.as_ref().unwrap();
    assert!(st.start_frames + st.hold_frames > 0, "{st:?}");
    assert!(st.start_frames + st.hold_frames <= o.all.samples);
    assert_eq!(st.start.samples, st.start_frames);
    assert_eq!(st.brake_speed_mps, 0.4);

    // Closed loop: bkd-sim's folder and metrics, one route kept per route.
    let c = r.closed_loop.as_ref().unwrap();
    assert_eq!(c.camera, [64, 36]);
    assert_eq!(c.routes.len(), 1);
    assert_eq!(c.per_scenario.len(), 1);
    assert!(c.dir.join("results.json").is_file());
    assert!(c.dir.join("topdown/route_000.png").is_file());
    assert_eq!(c.summary.routes_run, 1);
    assert!(route_ds_spread(c).is_some());

    // Cost.
    let l = r.latency.as_ref().unwrap();
    assert_eq!(l.fp32.iters, 2);
    assert_eq!(l.bf16.is_some(), l.bf16_unavailable.is_none());
    assert!(r.model.parameters > 0);

    // eval.json reads back as written; eval.md has every part.
    let back = EvalReport::load(&out).unwrap();
    assert_eq!(
        serde_json::to_value(&back).unwrap(),
        serde_json::to_value(&r).unwrap()
    );
    let md = std::fs::read_to_string(out.join(files::MARKDOWN)).unwrap();
    for part in [
        "## Open loop",
        "safety-relevant",
        "Start from stop",
        "## Closed loop",
        "## Cost",
    ] {
        assert!(md.contains(part), "{part} missing from eval.md:\n{md}");
    }
    assert!(
        lines.iter().any(|l| l.starts_with("route 1/1")),
        "{lines:?}"
    );

    // Again into the same folder: the closed loop resumes its route.
    let mut lines = Vec::new();
    let again = evaluate(&req, &mut |s| lines.push(s.to_string())).unwrap();
    assert!(lines.iter().any(|l| l.contains("[resumed]")), "{lines:?}");
    assert_eq!(
        serde_json::to_value(&again.closed_loop).unwrap(),
        serde_json::to_value(&r.closed_loop).unwrap()
    );

    // Comparison table and bar chart.
    let mut other = r.clone();
    other.closed_loop = None;
    other.latency = None;
    let two = [
        ("run a".to_string(), r.clone()),
        ("run b".to_string(), other),
    ];
    let table = compare(&two);
    assert_eq!(table.lines().count(), 4, "{table}");
    assert!(table.lines().nth(3).unwrap().starts_with("| run b |"));
    assert!(table.lines().nth(3).unwrap().contains("| - |"));
    let png = dir.path().join("cmp.png");
    compare_png(&two, &png).unwrap();
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (780, 880));

    // Bad input.
    // Weights of another architecture: the loader's error, naming the file.
    let mut bad = req.clone();
    bad.model = bkd_tcp::Preset::Tcp5m.config().with_input(32, 96);
    bad.closed_loop = None;
    let e = evaluate(&bad, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    // A missing clip folder is named.
    let mut bad = req.clone();
    bad.closed_loop = None;
    bad.latency = None;
    let gone = dir.path().join("data/no-such-clip");
    bad.open_loop.as_mut().unwrap().clips.push(gone.clone());
    let e = evaluate(&bad, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("no-such-clip") && e.contains("not found"), "{e}");
    // Missing weights, a folder that is not a run.
    let mut bad = req.clone();
    bad.weights = dir.path().join("none.safetensors");
    let e = evaluate(&bad, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("none.safetensors"), "{e}");
    let e = from_run(&dir.path().join("data")).unwrap_err().to_string();
    assert!(e.contains("config.toml"), "{e}");
}
