//! TensorBoard event files read back by TensorBoard's own reader
//! (`scripts/tb_events.py`, `event_accumulator`, installed by `cargo xtask
//! setup`): every step's objective terms, learning rate and gradient norm,
//! every validation metric, the config as text and the hparams, equal to
//! the JSONL log; and a run stopped and resumed reads as the uninterrupted
//! one. The test fails, not skips, when the reader is missing.

use std::collections::BTreeMap;
use std::path::Path;

mod common;

use bkd_distill::config::RunConfig;
use bkd_distill::train::{resume, train};
use common::{CONFIG, opts, record_clips};

type Dump = serde_json::Value;

fn read_events(tb: &Path) -> Dump {
    let site = bkd_testsupport::tensorboard_site()
        .filter(|s| s.join("tensorboard").is_dir())
        .unwrap_or_else(|| {
            panic!(
                "TensorBoard's reader is not installed (expected under {:?}); run `cargo xtask setup`",
                bkd_testsupport::tensorboard_site()
            )
        });
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/tb_events.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(tb)
        .env("PYTHONPATH", &site)
        .env("PYTHONNOUSERSITE", "1")
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `tag -> [(step, value)]` of the tags that do not measure time.
fn deterministic(d: &Dump) -> BTreeMap<String, Vec<(u64, f32)>> {
    d["scalars"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| !k.contains("samples_per_s") && !k.contains("data_wait"))
        .map(|(k, v)| {
            let pts = v
                .as_array()
                .unwrap()
                .iter()
                .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap() as f32))
                .collect();
            (k.clone(), pts)
        })
        .collect()
}

#[test]
fn tensorboard_reads_what_the_log_says_and_a_resumed_run_reads_as_one() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    record_clips(&data, 4);
    let cfg = RunConfig::from_toml_str(CONFIG, "tensorboard test", &[]).unwrap();
    let a = dir.path().join("a");
    train(&cfg, &opts(&data, a.clone(), None)).unwrap();
    let got = read_events(&a.join("tb"));
    let scalars = deterministic(&got);
    // every step record of the JSONL log, term by term
    let log = std::fs::read_to_string(a.join("log.jsonl")).unwrap();
    let (mut steps, mut vals) = (0, 0);
    for line in log.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        let step = r["step"].as_u64().unwrap();
        let at = |tag: &str| -> f32 {
            let pts = scalars.get(tag).unwrap_or_else(|| panic!("no tag {tag}"));
            pts.iter()
                .find(|p| p.0 == step)
                .unwrap_or_else(|| panic!("{tag}: no step {step}"))
                .1
        };
        if r["kind"] == "step" {
            steps += 1;
            for (term, v) in r["terms"].as_object().unwrap() {
                assert_eq!(at(&format!("loss/{term}")), v.as_f64().unwrap() as f32);
            }
            assert_eq!(at("train/lr"), r["lr"].as_f64().unwrap() as f32);
            assert_eq!(
                at("train/grad_norm"),
                r["grad_norm"].as_f64().unwrap() as f32
            );
        } else {
            vals += 1;
            for k in ["val_loss", "ade", "fde", "action_accuracy"] {
                assert_eq!(
                    at(&format!("val/{k}")),
                    r["metrics"][k].as_f64().unwrap() as f32,
                    "{k}"
                );
            }
        }
    }
    assert!(steps >= 6 && vals == 2, "{steps} steps, {vals} validations");
    assert_eq!(scalars["loss/total"].len(), steps, "one point per step");
    assert!(
        got["scalars"]["train/samples_per_s"]
            .as_array()
            .unwrap()
            .len()
            == steps
    );
    assert_eq!(got["hparams"]["variant"], "none");
    assert_eq!(got["hparams"]["seed"], 5.0);
    assert!(
        got["metrics"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m == "val/val_loss")
    );
    let text = got["text"]["config"][0][1].as_str().unwrap();
    assert!(text.contains("variant = \"none\""), "{text}");

    // stopped after 5 steps (last checkpoint at step 3), then resumed
    let b = dir.path().join("b");
    train(&cfg, &opts(&data, b.clone(), Some(5))).unwrap();
    resume(&opts(&data, b.clone(), None)).unwrap();
    assert!(
        std::fs::read_dir(b.join("tb")).unwrap().count() == 2,
        "one event file per process"
    );
    assert_eq!(deterministic(&read_events(&b.join("tb"))), scalars);
}
