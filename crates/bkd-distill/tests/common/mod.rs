//! What the engine's integration tests share: a tiny plain run (a stand-in
//! TCP at 64×128, two epochs, checkpoints every 3 steps), its run options,
//! and the synthetic clips it trains on.

use std::path::{Path, PathBuf};

use bkd_distill::train::RunOptions;
use tch::Device;

/// The tiny run's config (`RunConfig::from_toml_str`).
pub const CONFIG: &str = r#"
variant = "none"
seed = 5
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
image_height = 64
image_width = 128
[data.image]
height = 64
width = 128
[data.bev]
size = 32
resolution = 1.0
[loader]
batch_size = 4
workers = 1
prefetch = 4
[budget]
epochs = 2
[optim]
lr = 1e-3
[validation]
holdout = 0.3
batch_size = 8
[checkpoint]
every_steps = 3
keep_last = 2
[log]
curves_every_steps = 0
print_every_steps = 2
"#;

/// Options of a CPU run of `data` into `out`, stopping after `stop_after`
/// steps when given.
pub fn opts(data: &Path, out: PathBuf, stop_after: Option<u64>) -> RunOptions {
    RunOptions {
        data: data.to_path_buf(),
        out,
        teacher: None,
        device: Device::Cpu,
        progress: false,
        stop_after,
        inject_nan_at: vec![],
    }
}

/// Records 3 synthetic clips of 60 frames at 160×90 (seed `seed`) into
/// `out`.
pub fn record_clips(out: &Path, seed: u64) {
    bkd_sim::clip::generate(
        &bkd_sim::clip::GenConfig {
            out: out.to_path_buf(),
            clips: 3,
            seed,
            width: 160,
            height: 90,
            max_frames: Some(60),
        },
        &|_, _, _| {},
    )
    .unwrap();
}
