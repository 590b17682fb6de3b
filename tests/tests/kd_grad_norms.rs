//! Per-term gradient norms in the training loop (issue 35; docs/method.md,
//! "Gradient shares"): a distillation run with `log.grad_norms_every_steps`
//! on ends with the same weights, byte for byte, as the same run with it
//! off (the measurement adds nothing to the gradients and draws no random
//! number), its log holds the norms on the selected steps only, and the
//! curves get `grads.png`.

use bkd_core::checkpoint::StorageDtype;
use bkd_distill::config::RunConfig;
use bkd_distill::train::{RunOptions, train};
use bkd_tcp::weights::TcpModel;
use std::path::Path;
use tch::Device;

const RUN: &str = r#"
variant = "bucketkd"
seed = 4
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
[teacher]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 16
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
max_steps = 4
[optim]
lr = 1e-3
clip_grad_norm = 1.0
[validation]
holdout = 0.0
[cache]
enabled = false
[log]
curves_every_steps = 0
[kd.attention]
stem_channels = 8
stage_channels = [8, 16, 16]
bev_feature = 16
query_hidden = [32]
key_hidden = [16]
d = 16
"#;

fn run(data: &Path, teacher: &Path, out: &Path, every: u64) -> anyhow::Result<Vec<u8>> {
    let cfg = RunConfig::from_toml_str(
        RUN,
        "test",
        &[format!("log.grad_norms_every_steps={every}")],
    )?;
    train(
        &cfg,
        &RunOptions {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            teacher: Some(teacher.to_path_buf()),
            device: Device::Cpu,
            progress: false,
            stop_after: None,
            inject_nan_at: vec![],
        },
    )?;
    Ok(std::fs::read(out.join("model.safetensors"))?)
}

#[test]
fn measuring_gradient_norms_changes_no_weight() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 34, 13)?;
    let cfg = RunConfig::from_toml_str(RUN, "test", &[])?;
    let teacher = dir.path().join("teacher.safetensors");
    tch::manual_seed(77);
    TcpModel::new(cfg.teacher.as_ref().expect("a teacher"), Device::Cpu)?
        .save(&teacher, StorageDtype::F32)?;

    let off = run(&data, &teacher, &dir.path().join("off"), 0)?;
    let on = run(&data, &teacher, &dir.path().join("on"), 2)?;
    assert!(off == on, "the final weights differ with gradient norms on");

    let log = bkd_distill::log::read_log(&dir.path().join("on/log.jsonl"))?;
    let with: Vec<u64> = log
        .steps()
        .filter(|r| r.grad_norms.is_some())
        .map(|r| r.step)
        .collect();
    assert_eq!(with, [0, 2]);
    let first = log.steps().next().expect("a step");
    let norms = first.grad_norms.as_ref().expect("norms at step 0");
    for term in ["l_w", "l_w_star", "l_ib", "l_z", "l_rank", "l_e", "l_task"] {
        assert!(norms.contains_key(term), "{term} missing: {norms:?}");
    }
    assert!(norms["l_task"].0["backbone"] > 0.0);
    assert!(norms["l_rank"].0["attention"] > 0.0);
    assert_eq!(norms["l_ib"].0["backbone"], 0.0);
    let off_log = bkd_distill::log::read_log(&dir.path().join("off/log.jsonl"))?;
    assert!(off_log.steps().all(|r| r.grad_norms.is_none()));
    let drawn = bkd_distill::curves::refresh(
        &dir.path().join("on/log.jsonl"),
        &dir.path().join("on/curves"),
    )?;
    assert!(drawn.iter().any(|p| p.ends_with("grads.png")), "{drawn:?}");
    Ok(())
}
