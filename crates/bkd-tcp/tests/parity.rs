//! Strong parity with a plain-PyTorch TCP: `scripts/tcp_reference.py
//! --parity` builds the reference model from docs/models.md at a small input
//! with a fixed seed (random BatchNorm statistics), saves its state_dict,
//! inputs and eval-mode outputs; our model loads the state_dict strictly
//! and must reproduce every output. This checks the keys, the GRU gate
//! order, the attention grid and pooling, the head wiring and eval mode.

use bkd_tcp::Preset;
use bkd_tcp::weights::TcpModel;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/tcp_reference.py")
}

fn read(p: &Path) -> HashMap<String, Tensor> {
    bkd_core::checkpoint::read_tensors(p)
        .unwrap()
        .into_iter()
        .collect()
}

fn parity(preset: Preset, h: i64, w: i64) {
    let dir = tempfile::tempdir().unwrap();
    let out = bkd_testsupport::python_command()
        .arg(script())
        .args([
            "--parity",
            dir.path().to_str().unwrap(),
            "--preset",
            preset.name(),
        ])
        .args([
            "--height",
            &h.to_string(),
            "--width",
            &w.to_string(),
            "--seed",
            "7",
            "--batch",
            "2",
        ])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "reference script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cfg = preset.config().with_input(h, w);
    let m = TcpModel::load(&cfg, Device::Cpu, &dir.path().join("weights.safetensors")).unwrap();
    let inputs = read(&dir.path().join("inputs.safetensors"));
    let want = read(&dir.path().join("outputs.safetensors"));
    let got = tch::no_grad(|| {
        m.model.forward_t(
            &inputs["image"],
            &inputs["state"],
            &inputs["target_point"],
            false,
        )
    });
    let preds = got.predictions();
    assert_eq!(preds.len(), want.len());
    for (name, t) in preds {
        let r = &want[name];
        assert_eq!(t.size(), r.size(), "{preset} {name}");
        let scale = r.abs().max().double_value(&[]).max(1.0);
        let diff = (t - r).abs().max().double_value(&[]);
        assert!(
            diff <= 1e-4 * scale,
            "{preset} {name}: max |diff| {diff:e} (scale {scale})"
        );
    }
}

#[test]
fn teacher_matches_pytorch_reference() {
    parity(Preset::Tcp26m, 64, 128);
}

#[test]
fn smallest_student_matches_pytorch_reference() {
    // 96 px wide: a 2×3 grid (not square), odd strides exercised.
    parity(Preset::Tcp5m, 64, 96);
}
