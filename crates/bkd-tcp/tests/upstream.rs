//! Parity with UPSTREAM's own model code, independent of our reading of it.
//!
//! `tests/fixtures/upstream_tcp/` was written by
//! `scripts/make_upstream_tcp_fixture.py`, which imports Bench2DriveZoo's
//! `TCP/model.py` (branch `tcp/admlp`, commit in `modules.json`) from a
//! checkout and records: its state_dict (key, shape, dtype, in order), every
//! leaf module of its heads (`repr`, so activations are recorded), and its
//! eval-mode outputs at 256×900 for weights and an image given by a closed
//! integer-hash formula (re-implemented here, bit-exact). This test checks
//! that our teacher has exactly those keys and shapes and reproduces those
//! outputs, and that `scripts/tcp_reference.py` (which the student parity
//! tests use) has the same head modules.

use bkd_tcp::Preset;
use bkd_tcp::weights::{TcpModel, key_shapes};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/upstream_tcp")
        .join(name)
}

fn meta() -> serde_json::Value {
    let text = std::fs::read_to_string(fixture("modules.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

const M32: u64 = 0xFFFF_FFFF;
const HASH_MUL: u64 = 0x045D_9F3B;
const IMAGE_STREAM: u64 = 1_000_000;

/// `hash_uniform` of the fixture script: u in [−1, 1) for k = 0..n−1 of
/// stream `i`, exact in f64.
fn hash_uniform(n: usize, i: u64) -> impl Iterator<Item = f64> {
    let base = (i + 1) * 0x9E37_79B9;
    (0..n as u64).map(move |k| {
        let mut x = (k + base) & M32;
        x ^= x >> 16;
        x = (x * HASH_MUL) & M32;
        x ^= x >> 16;
        x = (x * HASH_MUL) & M32;
        x ^= x >> 16;
        (x >> 8) as f64 * (2.0 / (1u64 << 24) as f64) - 1.0
    })
}

/// `formula_value` of the fixture script.
fn formula_value(key: &str, shape: &[i64], i: u64) -> Tensor {
    let n: i64 = shape.iter().product();
    let u = hash_uniform(n as usize, i);
    let v: Vec<f32> = if key.ends_with("running_var") {
        u.map(|u| (1.0 + 0.5 * u) as f32).collect()
    } else if key.ends_with("running_mean") {
        u.map(|u| (0.1 * u) as f32).collect()
    } else if shape.len() == 1 && key.ends_with("weight") {
        u.map(|u| (0.5 + 0.2 * u) as f32).collect()
    } else if shape.len() == 1 {
        u.map(|u| (0.05 * u) as f32).collect()
    } else {
        let s = (6.0 / (n / shape[0]) as f64).sqrt();
        u.map(|u| (s * u) as f32).collect()
    };
    Tensor::from_slice(&v).view(shape)
}

#[test]
fn teacher_keys_and_shapes_are_upstreams() {
    let m = meta();
    let want: Vec<(String, Vec<i64>)> = m["state_dict"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| !r[0].as_str().unwrap().ends_with("num_batches_tracked"))
        .map(|r| {
            assert_eq!(r[2], "float32", "{r}");
            let shape = r[1].as_array().unwrap().iter();
            (
                r[0].as_str().unwrap().to_string(),
                shape.map(|d| d.as_i64().unwrap()).collect(),
            )
        })
        .collect();
    let ours = TcpModel::new(&Preset::Tcp26m.config(), Device::Cpu).unwrap();
    let got = key_shapes(&ours.vs);
    let want_map: std::collections::BTreeMap<_, _> = want.iter().cloned().collect();
    assert_eq!(want_map.len(), want.len(), "duplicate upstream keys");
    let missing: Vec<_> = want_map.keys().filter(|k| !got.contains_key(*k)).collect();
    let extra: Vec<_> = got.keys().filter(|k| !want_map.contains_key(*k)).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "missing {missing:?}, extra {extra:?}"
    );
    for (k, s) in &want_map {
        assert_eq!(&got[k], s, "{k}");
    }
    assert_eq!(m["input"], serde_json::json!([256, 900]));
}

#[test]
fn teacher_reproduces_upstream_outputs() {
    let cfg = Preset::Tcp26m.config();
    let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
    tch::no_grad(|| {
        let keys = key_shapes(&m.vs);
        let keys = keys
            .iter()
            .filter(|(k, _)| !k.ends_with("num_batches_tracked"));
        for (i, (k, shape)) in keys.enumerate() {
            let mut v = m.vs.variables()[k].shallow_clone();
            v.copy_(&formula_value(k, shape, i as u64));
        }
    });
    let image: Vec<f32> = hash_uniform(3 * 256 * 900, IMAGE_STREAM)
        .map(|u| (1.5 * u) as f32)
        .collect();
    let image = Tensor::from_slice(&image).view([1, 3, 256, 900]);
    let want: HashMap<String, Tensor> =
        bkd_core::checkpoint::read_tensors(&fixture("outputs.safetensors"))
            .unwrap()
            .into_iter()
            .collect();
    let got = tch::no_grad(|| {
        m.model
            .forward_t(&image, &want["state"], &want["target_point"], false)
    });
    let preds = got.predictions();
    assert_eq!(preds.len() + 2, want.len());
    for (name, t) in preds {
        let r = &want[name];
        assert_eq!(t.size(), r.size(), "{name}");
        let scale = r.abs().max().double_value(&[]).max(1.0);
        let diff = (t - r).abs().max().double_value(&[]);
        assert!(
            diff <= 1e-4 * scale,
            "{name}: max |diff| {diff:e} (scale {scale})"
        );
    }
}

/// The head modules of `scripts/tcp_reference.py`'s teacher equal
/// upstream's, layer type and activation included. torch's `Dropout2d` on
/// a B×C input drops elements like `Dropout` (and both are off in eval), so
/// the two names are taken as one.
#[test]
fn python_reference_heads_are_upstreams() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/tcp_reference.py");
    let out = bkd_testsupport::python_command()
        .arg(script)
        .args(["--modules", "--preset", "tcp-26.6m"])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "reference script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let norm = |v: &serde_json::Value| -> Vec<(String, String)> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r[0].as_str().unwrap().to_string(),
                    r[1].as_str().unwrap().replace("Dropout2d(", "Dropout("),
                )
            })
            .collect()
    };
    let want = norm(&meta()["modules"]);
    let mut got = norm(&ours);
    // Compare as a set keyed by name: the order of registration may differ.
    got.sort();
    let mut want_sorted = want.clone();
    want_sorted.sort();
    assert_eq!(got, want_sorted);
    assert!(want.contains(&(
        "merge.2".into(),
        "Linear(in_features=512, out_features=256, bias=True)".into()
    )));
    assert!(!want.iter().any(|(n, _)| n == "merge.3"));
}
