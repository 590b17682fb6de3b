//! `bkd export`: the exported `model.safetensors` loads strictly into the
//! PyTorch reference TCP and reproduces the Rust forward; `model.pt`
//! (TorchScript) loaded back with `tch::CModule` reproduces it too;
//! `config.json` describes the model; bad input is refused clearly.

use bkd_core::checkpoint::{StorageDtype, read_tensors, save_tensors};
use bkd_tcp::Preset;
use bkd_tcp::weights::TcpModel;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tch::{Device, IValue, Kind, Tensor};

const H: i64 = 64;
const W: i64 = 96;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/export_torchscript.py")
}

/// Random weights for `preset` at H×W with non-trivial BatchNorm
/// statistics (so eval mode is really exercised), saved to `path`.
fn weights(preset: Preset, path: &Path) -> TcpModel {
    tch::manual_seed(3);
    let m = TcpModel::new(&preset.config().with_input(H, W), Device::Cpu).unwrap();
    tch::no_grad(|| {
        for (k, mut v) in m.vs.variables() {
            if k.ends_with("running_mean") {
                v.copy_(&((v.rand_like() - 0.5) * 0.4));
            } else if k.ends_with("running_var") {
                v.copy_(&(v.rand_like() + 0.5));
            } else if k.contains("bn") || k.contains("downsample.1") {
                v.copy_(&(v.rand_like() * 0.5 + 0.75));
            }
        }
    });
    m.save(path, StorageDtype::F32).unwrap();
    m
}

fn export(weights: &Path, out: &Path, extra: &[&str], python: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bkd"));
    c.args(["export", "--model", "tcp-5.4m", "--weights"])
        .arg(weights)
        .arg("--out")
        .arg(out)
        .args(extra);
    if let Some(py) = python {
        c.env("BKD_PYTHON", py);
    }
    c.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn inputs(batch: i64) -> (Tensor, Tensor, Tensor) {
    tch::manual_seed(11);
    let image = Tensor::randn([batch, 3, H, W], (Kind::Float, Device::Cpu));
    let state = Tensor::zeros([batch, 9], (Kind::Float, Device::Cpu));
    for b in 0..batch {
        let _ = state.get(b).get(0).fill_(0.05 + 0.2 * b as f64);
        let _ = state.get(b).get(1).fill_(4.0 + 3.0 * b as f64);
        let _ = state.get(b).get(2).fill_(2.0 - 1.5 * b as f64);
        let _ = state.get(b).get(3 + (2 * b) % 6).fill_(1.0);
    }
    let tp = state.narrow(1, 1, 2).copy();
    (image, state, tp)
}

/// max |got − want| / max(max |want|, 1), asserted ≤ 1e-4 for one output.
fn close(what: &str, name: &str, got: &Tensor, want: &Tensor) {
    assert_eq!(got.size(), want.size(), "{what} {name}");
    let scale = want.abs().max().double_value(&[]).max(1.0);
    let diff = (got - want).abs().max().double_value(&[]);
    assert!(
        diff <= 1e-4 * scale,
        "{what} {name}: max |diff| {diff:e} (scale {scale})"
    );
}

#[test]
fn export_loads_in_pytorch_strictly_and_torchscript_matches_rust() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w.safetensors");
    let m = weights(Preset::Tcp5m, &w);
    let out = dir.path().join("exported");
    let o = export(&w, &out, &["--height", "64", "--width", "96"], None);
    assert!(o.status.success(), "{}", stderr(&o));

    // config.json
    let cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["format"], "bkd-export/1");
    assert_eq!(cfg["preset"], "tcp-5.4m");
    assert_eq!(cfg["architecture"]["image_height"], 64);
    assert_eq!(cfg["architecture"]["image_width"], 96);
    assert_eq!(cfg["architecture"]["hidden_dim"], 192);
    assert_eq!(cfg["architecture"]["resnet_width"], 32);
    assert_eq!(
        cfg["image"]["crop_columns_1600"][1],
        serde_json::json!([200, 1400])
    );
    assert_eq!(
        cfg["normalisation"]["std"][0].as_f64().unwrap() as f32,
        0.229
    );
    assert_eq!(
        cfg["controller"]["turn_k"],
        serde_json::json!([0.75, 0.75, 0.3])
    );
    assert_eq!(cfg["fusion"]["mode"], "only_traj");
    assert_eq!(cfg["action_table"].as_array().unwrap().len(), 39);
    assert_eq!(
        cfg["action_table"][0],
        serde_json::json!([0.0, 0.0, 1.0, 0.0])
    );
    assert_eq!(cfg["post_process"]["name"], "bench2drive");
    assert_eq!(
        cfg["post_process"]["limits"]["fast_throttle"]
            .as_f64()
            .unwrap() as f32,
        0.05
    );
    let st = out.join("model.safetensors");
    let sha: String = Sha256::digest(std::fs::read(&st).unwrap())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(cfg["weights"]["sha256"], sha.as_str());
    assert_eq!(cfg["torchscript"]["device"], "cpu");
    let rel = cfg["torchscript"]["max_rel_error_vs_rust"]
        .as_f64()
        .unwrap();
    assert!(rel <= 1e-4, "{rel}");

    // model.safetensors: the model's tensors unchanged, plus the counters.
    let saved: HashMap<String, Tensor> = read_tensors(&st).unwrap().into_iter().collect();
    let vars = m.vs.variables();
    let counters = saved
        .keys()
        .filter(|k| k.ends_with("num_batches_tracked"))
        .count();
    assert_eq!(
        counters,
        vars.keys().filter(|k| k.ends_with("running_mean")).count()
    );
    assert_eq!(saved.len(), vars.len() + counters);
    for (k, v) in &vars {
        assert!(saved[k].equal(v), "{k}");
    }

    // Strict load into the PyTorch reference, eager forward.
    let (image, state, tp) = inputs(3);
    let want = tch::no_grad(|| m.model.forward_t(&image, &state, &tp, false));
    let x = dir.path().join("x.safetensors");
    save_tensors(
        &[
            ("image".into(), image.shallow_clone()),
            ("state".into(), state.shallow_clone()),
            ("target_point".into(), tp.shallow_clone()),
        ],
        &x,
        StorageDtype::F32,
    )
    .unwrap();
    let y = dir.path().join("y.safetensors");
    let o = bkd_testsupport::python_command()
        .arg(script())
        .arg("--config")
        .arg(out.join("config.json"))
        .arg("--weights")
        .arg(&st)
        .arg("--reference")
        .arg(&x)
        .arg(&y)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let eager: HashMap<String, Tensor> = read_tensors(&y).unwrap().into_iter().collect();
    assert_eq!(eager.len(), 9);
    for (name, t) in want.predictions() {
        close("pytorch eager", name, &eager[name], t);
    }

    // model.pt through tch::CModule at batch 3 (traced at batch 1).
    let mut module = tch::CModule::load(out.join("model.pt")).unwrap();
    module.set_eval();
    let got = tch::no_grad(|| {
        module.forward_is(&[
            IValue::Tensor(image.shallow_clone()),
            IValue::Tensor(state.shallow_clone()),
            IValue::Tensor(tp.shallow_clone()),
        ])
    })
    .unwrap();
    let IValue::Tuple(items) = got else {
        panic!("not a tuple: {got:?}")
    };
    let names: Vec<&str> = cfg["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let preds = want.predictions();
    assert_eq!(names, preds.iter().map(|p| p.0).collect::<Vec<_>>());
    assert_eq!(items.len(), preds.len());
    for (item, (name, t)) in items.iter().zip(&preds) {
        let IValue::Tensor(g) = item else {
            panic!("{name} not a tensor")
        };
        close("torchscript", name, g, t);
    }
}

#[test]
fn weights_for_another_preset_or_size_are_refused_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w16.safetensors");
    weights(Preset::Tcp16m, &w);
    let out = dir.path().join("out");
    let o = export(
        &w,
        &out,
        &["--height", "64", "--width", "96", "--no-torchscript"],
        None,
    );
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("--weights for tcp-5.4m at 64×96"), "{err}");
    assert!(err.contains("w16.safetensors"), "{err}");
    assert!(err.contains("perception.conv1.weight"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists());

    let w = dir.path().join("w5.safetensors");
    weights(Preset::Tcp5m, &w);
    // No --height/--width: the preset's 256×900, whose grid is 8×29.
    let o = export(&w, &out, &["--no-torchscript"], None);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("weights are for a 6-cell attention grid"),
        "{err}"
    );
    assert!(err.contains("256×900"), "{err}");
    assert!(!out.exists());

    let o = export(
        &w,
        &out,
        &["--height", "64", "--width", "96", "--fusion", "both"],
        None,
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--fusion"), "{}", stderr(&o));
}

#[test]
fn missing_python_or_torch_says_model_pt_could_not_be_made() {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w.safetensors");
    weights(Preset::Tcp5m, &w);
    let size = ["--height", "64", "--width", "96"];
    for (python, needle) in [
        ("/no/such/python3", "cannot run python3"),
        // The system Python has no torch on this project's machines;
        // elsewhere it may, and then the export succeeds.
        ("python3", "No module named 'torch'"),
    ] {
        let out = dir.path().join(format!("out-{}", needle.len()));
        let o = export(&w, &out, &size, Some(python));
        if o.status.success() && python == "python3" {
            continue;
        }
        assert!(!o.status.success(), "{python}");
        let err = stderr(&o);
        assert!(err.contains("model.pt could not be made"), "{err}");
        assert!(err.contains("--no-torchscript"), "{err}");
        assert!(err.contains(needle), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(out.join("model.safetensors").exists());
        assert!(out.join("config.json").exists());
        assert!(!out.join("model.pt").exists());
    }
    let out = dir.path().join("plain");
    let mut args = size.to_vec();
    args.push("--no-torchscript");
    let o = export(&w, &out, &args, Some("/no/such/python3"));
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert!(cfg["torchscript"].is_null());
    assert!(!out.join("model.pt").exists());
}

/// The agent's per-frame path (agents/bkd_tcp_agent.py, `BkdTcpPolicy`) on
/// a synthetic camera frame rendered by bkd-sim and JPEG-compressed at q20
/// as `TcpPolicy` does: its preprocessing must give bkd-data's exact-path
/// image, and its control over three frames (merge fusion, Bench2Drive
/// limits, the first a warm-up) must equal `ControlFusion` on the Rust
/// model's outputs for the same inputs.
#[test]
fn agent_per_frame_path_matches_rust_fusion() {
    use bkd_data::image::{ImageConfig, ImagePath, build_image, decode_jpeg};
    use bkd_sim::scenario::{Scenario, ScenarioKind};
    use bkd_tcp::actions::NUM_ACTIONS;
    use bkd_tcp::controller::ControllerConfig;
    use bkd_tcp::{ControlFusion, FusionMode, PostProcess};

    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("w.safetensors");
    let m = weights(Preset::Tcp5m, &w);
    let out = dir.path().join("exported");
    let o = export(
        &w,
        &out,
        &["--height", "64", "--width", "96", "--fusion", "merge"],
        None,
    );
    assert!(o.status.success(), "{}", stderr(&o));

    // A synthetic frame: three 320×180 cameras, JPEG q20, decoded.
    let sc = Scenario::build(ScenarioKind::LaneFollowing, 1).unwrap();
    let mut cams = bkd_sim::sensors::Cameras::new(320, 180);
    let images = cams.render(&sc.world);
    let mut paths = Vec::new();
    let mut frame: Vec<(String, Tensor)> = Vec::new();
    for (i, img) in images.iter().enumerate() {
        let jpg = bkd_sim::sensors::encode_jpeg(img, 20).unwrap();
        let p = dir.path().join(format!("cam{i}.jpg"));
        std::fs::write(&p, &jpg).unwrap();
        let rgb = decode_jpeg(&jpg, &p, 8).unwrap();
        let t = Tensor::from_slice(&rgb.data).view([rgb.height as i64, rgb.width as i64, 3]);
        frame.push((format!("cam{i}"), t));
        paths.push(p);
    }
    // (speed m/s, target x, y, command) per frame.
    let steps: [(f32, [f32; 2], i64); 3] = [
        (0.0, [8.0, 0.5], 4),
        (1.2, [7.0, 1.5], 3),
        (2.5, [5.0, -2.0], 1),
    ];
    let x = dir.path().join("frame.safetensors");
    save_tensors(&frame, &x, StorageDtype::F32).unwrap();
    let y = dir.path().join("agent.safetensors");
    let steps_json =
        serde_json::to_string(&steps.iter().map(|(s, t, c)| (s, t, c)).collect::<Vec<_>>())
            .unwrap();
    let agents = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../agents");
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts");
    let code = format!(
        r#"
import json, sys, torch
sys.path[:0] = [{agents:?}, {scripts:?}]
import bkd_tcp_agent as a
from export_torchscript import read_safetensors
from tcp_reference import write_safetensors
cams = read_safetensors({x:?})
p = a.BkdTcpPolicy({out:?})
img = p.preprocess(cams["cam0"], cams["cam1"], cams["cam2"])
ctrl = [p.step(img, s, t, c) for s, t, c in json.loads({steps_json:?})]
write_safetensors({{"image": img, "control": torch.tensor(ctrl, dtype=torch.float32)}}, {y:?})
"#,
        agents = agents.to_str().unwrap(),
        scripts = scripts.to_str().unwrap(),
        x = x.to_str().unwrap(),
        out = out.to_str().unwrap(),
        y = y.to_str().unwrap(),
    );
    let o = bkd_testsupport::python_command()
        .args(["-c", &code])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let got: HashMap<String, Tensor> = read_tensors(&y).unwrap().into_iter().collect();

    let cfg = ImageConfig {
        height: H as usize,
        width: W as usize,
        image_path: ImagePath::Exact,
        ..Default::default()
    };
    let refs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
    let image = Tensor::from_slice(&build_image(&refs, &cfg).unwrap()).view([1, 3, H, W]);
    // Equal up to libtorch's FMA rounding, which can move a resized value
    // by one grey level (docs/data.md, "Exact and fast image paths").
    let diff = (&got["image"] - &image).abs();
    let d = diff.max().double_value(&[]);
    let level = 1.0 / 255.0 / 0.224 + 1e-5;
    let off = diff.gt(1e-5).sum(Kind::Int64).int64_value(&[]);
    assert!(
        d <= level && off * 1000 <= diff.numel() as i64,
        "agent image vs bkd-data: max |diff| {d:e}, {off} of {} values differ",
        diff.numel()
    );

    let mut fusion = ControlFusion::with_config(
        FusionMode::Merge,
        0.5,
        ControllerConfig::default(),
        PostProcess::BENCH2DRIVE,
    );
    for (i, (speed, tp, cmd)) in steps.iter().enumerate() {
        let state = bkd_tcp::input::state_vector(*speed, *tp, *cmd).unwrap();
        let state = Tensor::from_slice(&state).view([1, 9]);
        let tpt = Tensor::from_slice(tp).view([1, 2]);
        let o = tch::no_grad(|| m.model.forward_t(&image, &state, &tpt, false));
        let wp: Vec<f32> = Vec::try_from(o.pred_wp.view([-1])).unwrap();
        let wps: Vec<[f32; 2]> = wp.chunks(2).map(|c| [c[0], c[1]]).collect();
        let lg: Vec<f32> = Vec::try_from(o.action_index.view([-1])).unwrap();
        let logits: [f32; NUM_ACTIONS] = lg.try_into().unwrap();
        let c = fusion.step(&wps, &logits, *speed, *tp);
        let row: Vec<f32> = Vec::try_from(got["control"].get(i as i64)).unwrap();
        for (name, a, b) in [
            ("throttle", row[0], c.throttle),
            ("steer", row[1], c.steer),
            ("brake", row[2], c.brake),
        ] {
            assert!(
                (a - b).abs() <= 1e-4,
                "frame {i} {name}: agent {a}, Rust {b}"
            );
        }
    }
}
