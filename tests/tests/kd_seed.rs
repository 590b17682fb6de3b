//! Same seed, same start (issue 35; docs/method.md, "Same seed, same
//! start"): the shipped `none` and `bucketkd` configs of one student give
//! byte-identical initial `model.safetensors` files when their models are
//! built as the training loop builds them (`bkd_distill::build`), the
//! distilled one with a teacher loaded from a weights file.

use bkd_core::checkpoint::StorageDtype;
use bkd_distill::build::build_models;
use bkd_distill::config::RunConfig;
use bkd_tcp::weights::TcpModel;
use std::path::{Path, PathBuf};
use tch::Device;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A shipped config at a small input (the architecture is the preset's).
fn load(rel: &str) -> anyhow::Result<RunConfig> {
    let small: Vec<String> = [
        "model.image_height=64",
        "model.image_width=224",
        "data.image.height=64",
        "data.image.width=224",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut set = small.clone();
    if rel.contains("distill") {
        set.extend(
            ["teacher.image_height=64", "teacher.image_width=224"]
                .iter()
                .map(|s| s.to_string()),
        );
    }
    Ok(RunConfig::load(&root().join(rel), &set)?)
}

fn initial_weights(cfg: &RunConfig, teacher: Option<&Path>, out: &Path) -> anyhow::Result<Vec<u8>> {
    let t = match (teacher, &cfg.teacher) {
        (Some(p), Some(tc)) => Some((tc, p)),
        _ => None,
    };
    let (student, teacher) = build_models(cfg.seed, &cfg.model, t, Device::Cpu)?;
    assert_eq!(teacher.is_some(), t.is_some());
    student.save(out, StorageDtype::F32)?;
    Ok(std::fs::read(out)?)
}

#[test]
fn plain_and_distilled_students_of_a_seed_start_alike() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let plain = load("configs/train/tcp-5.4m.toml")?;
    let distilled = load("configs/distill/tcp-5.4m.toml")?;
    assert_eq!(plain.seed, distilled.seed);
    assert_eq!(plain.model, distilled.model);
    // A teacher weights file (any weights: only their loading matters).
    let tpath = dir.path().join("teacher.safetensors");
    let tcfg = distilled.teacher.clone().expect("a teacher architecture");
    tch::manual_seed(12345);
    TcpModel::new(&tcfg, Device::Cpu)?.save(&tpath, StorageDtype::F32)?;

    let a = initial_weights(&plain, None, &dir.path().join("none.safetensors"))?;
    let b = initial_weights(
        &distilled,
        Some(&tpath),
        &dir.path().join("bucketkd.safetensors"),
    )?;
    assert!(
        a == b,
        "the initial model.safetensors differ between none and bucketkd"
    );
    // Another seed gives another start (the test can fail).
    let mut other = plain.clone();
    other.seed += 1;
    let c = initial_weights(&other, None, &dir.path().join("other.safetensors"))?;
    assert!(a != c, "seed {} and {} start alike", plain.seed, other.seed);
    Ok(())
}
