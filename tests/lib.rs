//! Shared helpers of the cross-crate tests in `tests/tests/`.

use std::path::Path;

/// Records `clips` short expert clips from the synthetic world into `root`
/// at a small camera resolution (160×90), at most `frames` frames each.
pub fn record_clips(root: &Path, clips: usize, frames: usize, seed: u64) -> anyhow::Result<()> {
    let cfg = bkd_sim::clip::GenConfig {
        out: root.to_path_buf(),
        clips,
        seed,
        width: 160,
        height: 90,
        max_frames: Some(frames),
    };
    bkd_sim::clip::generate(&cfg, &|_, _, _| {})?;
    Ok(())
}

/// Reads `x`, `y`, `theta` of one gzip-JSON annotation without the reader
/// under test (an independent check of its ego-frame transform).
pub fn raw_pose(anno: &Path) -> anyhow::Result<(f64, f64, f64)> {
    use std::io::Read;
    let mut s = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(anno)?).read_to_string(&mut s)?;
    let v: serde_json::Value = serde_json::from_str(&s)?;
    let f = |k: &str| {
        v[k].as_f64()
            .ok_or_else(|| anyhow::anyhow!("{}: no number at {k}", anno.display()))
    };
    Ok((f("x")?, f("y")?, f("theta")?))
}
