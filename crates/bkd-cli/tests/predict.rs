//! `bkd predict` on good and bad input: each bad case must exit non-zero
//! with a message naming the file and what is wrong, and write no output.

use bkd_core::checkpoint::{StorageDtype, read_tensors, save_tensors};
use bkd_tcp::Preset;
use bkd_tcp::weights::TcpModel;
use std::path::{Path, PathBuf};
use std::process::Command;
use tch::{Device, Kind, Tensor};

const PRESET: Preset = Preset::Tcp5m;

struct Case {
    dir: tempfile::TempDir,
}

impl Case {
    /// Weights for the smallest preset at `h`×`w` and inputs at the same size.
    fn new(h: i64, w: i64) -> Case {
        let dir = tempfile::tempdir().unwrap();
        let m = TcpModel::new(&PRESET.config().with_input(h, w), Device::Cpu).unwrap();
        m.save(&dir.path().join("w.safetensors"), StorageDtype::F32)
            .unwrap();
        let c = Case { dir };
        c.write_inputs(&c.path("in.safetensors"), h, w, |_| {});
        c
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn write_inputs(
        &self,
        p: &Path,
        h: i64,
        w: i64,
        edit: impl FnOnce(&mut Vec<(String, Tensor)>),
    ) {
        tch::manual_seed(0);
        let state = Tensor::zeros([1, 9], (Kind::Float, Device::Cpu));
        let _ = state.get(0).get(3).fill_(1.0);
        let mut t = vec![
            (
                "image".to_string(),
                Tensor::randn([1, 3, h, w], (Kind::Float, Device::Cpu)),
            ),
            ("state".to_string(), state),
            (
                "target_point".to_string(),
                Tensor::from_slice(&[5.0f32, 1.0]).view([1, 2]),
            ),
        ];
        edit(&mut t);
        save_tensors(&t, p, StorageDtype::F32).unwrap();
    }

    /// Rewrites the weights with `edit` applied to key `key`.
    fn edit_weight(&self, key: &str, edit: impl FnOnce(&Tensor) -> Tensor) -> PathBuf {
        let mut t = read_tensors(&self.path("w.safetensors")).unwrap();
        let entry = t.iter_mut().find(|(k, _)| k == key).unwrap();
        entry.1 = edit(&entry.1);
        let p = self.path("bad.safetensors");
        save_tensors(&t, &p, StorageDtype::F32).unwrap();
        p
    }

    /// Runs `bkd predict`; returns (success, stderr).
    fn predict(&self, weights: &Path, inputs: &Path, out: &Path) -> (bool, String) {
        let o = Command::new(env!("CARGO_BIN_EXE_bkd"))
            .args(["predict", "--model", PRESET.name(), "--weights"])
            .arg(weights)
            .arg("--inputs")
            .arg(inputs)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    }

    /// Expects failure with every needle in stderr and no output written.
    fn fails(&self, weights: &Path, inputs: &Path, needles: &[&str]) {
        let out = self.path("out.safetensors");
        let (ok, err) = self.predict(weights, inputs, &out);
        assert!(!ok, "predict succeeded");
        for n in needles {
            assert!(err.contains(n), "'{n}' not in:\n{err}");
        }
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "output written");
    }
}

#[test]
fn good_inputs_give_finite_outputs() {
    let c = Case::new(64, 96);
    let out = c.path("out.safetensors");
    let (ok, err) = c.predict(&c.path("w.safetensors"), &c.path("in.safetensors"), &out);
    assert!(ok, "{err}");
    let o = read_tensors(&out).unwrap();
    assert_eq!(o.len(), 9);
    for (k, t) in o {
        assert!(t.isfinite().all().int64_value(&[]) != 0, "{k}");
    }
}

#[test]
fn non_finite_inputs_name_the_tensor() {
    let c = Case::new(64, 96);
    let p = c.path("nan.safetensors");
    c.write_inputs(&p, 64, 96, |t| {
        t[1].1 =
            Tensor::from_slice(&[f32::NAN, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).view([1, 9]);
    });
    c.fails(
        &c.path("w.safetensors"),
        &p,
        &[
            "nan.safetensors",
            "'state'",
            "1 NaN and 0 infinite of 9 values",
        ],
    );
    c.write_inputs(&p, 64, 96, |t| {
        let _ = t[0].1.get(0).get(2).get(5).get(7).fill_(f64::INFINITY);
    });
    c.fails(
        &c.path("w.safetensors"),
        &p,
        &["'image'", "0 NaN and 1 infinite"],
    );
}

#[test]
fn weights_for_another_image_size_name_both_sizes() {
    // Weights at 64×96 (grid 2×3 = 6 cells), inputs at 128×96 (4×3 = 12).
    let c = Case::new(64, 96);
    let p = c.path("big.safetensors");
    c.write_inputs(&p, 128, 96, |_| {});
    c.fails(
        &c.path("w.safetensors"),
        &p,
        &[
            "w.safetensors: weights are for a 6-cell attention grid",
            "2×3 (image H 33–64 × W 65–96 px)",
            "built for a 128×96 image, whose grid is 4×3 = 12 cells",
            "init_att.2.bias",
        ],
    );
}

#[test]
fn bad_weight_values_name_the_key() {
    let c = Case::new(64, 96);
    let inputs = c.path("in.safetensors");
    let p = c.edit_weight("join_ctrl.2.weight", |t| {
        let t = t.copy();
        let _ = t.get(0).get(0).fill_(f64::NAN);
        t
    });
    c.fails(
        &p,
        &inputs,
        &["bad.safetensors", "join_ctrl.2.weight: 1 NaN"],
    );
    let p = c.edit_weight("perception.bn1.running_var", |t| t.neg());
    c.fails(
        &p,
        &inputs,
        &[
            "perception.bn1.running_var",
            "a BatchNorm variance must be >= 0",
        ],
    );
    let p = c.edit_weight("output_traj.bias", |t| t.to_kind(Kind::Int64));
    c.fails(
        &p,
        &inputs,
        &["output_traj.bias: dtype Int64 in the file, the model's is Float (not cast)"],
    );
}

#[test]
fn malformed_files_say_what_is_wrong() {
    let c = Case::new(64, 96);
    let inputs = c.path("in.safetensors");
    let bytes = std::fs::read(c.path("w.safetensors")).unwrap();
    let p = c.path("cut.safetensors");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    c.fails(
        &p,
        &inputs,
        &[
            "cut.safetensors: not a valid safetensors file",
            "missing: truncated",
        ],
    );
    std::fs::write(&p, b"not weights").unwrap();
    c.fails(
        &p,
        &inputs,
        &["cut.safetensors: not a valid safetensors file"],
    );
    let bytes = std::fs::read(&inputs).unwrap();
    let p = c.path("cut_in.safetensors");
    std::fs::write(&p, &bytes[..20]).unwrap();
    c.fails(
        &c.path("w.safetensors"),
        &p,
        &[
            "cut_in.safetensors: not a valid safetensors file",
            "header says",
        ],
    );
}

#[test]
fn missing_out_folder_is_named() {
    let c = Case::new(64, 96);
    let out = c.path("no/such/out.safetensors");
    let (ok, err) = c.predict(&c.path("w.safetensors"), &c.path("in.safetensors"), &out);
    assert!(!ok);
    assert!(err.contains("no/such' does not exist"), "{err}");
    assert!(!err.contains(".tmp-"), "{err}");
}
