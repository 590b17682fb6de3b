//! `bkd bench data`: samples per second per core of the image pipeline
//! (decode three 1600×900 q20 JPEGs, crop, join, resize to 256×900,
//! normalise) for the `exact`, `fast` and `cached` paths (`cached` after
//! `bkd_data::cache::prepare` on the same clip, timed as a one-off cost), and of whole samples
//! (annotations, labels, obstacles, BEV, image). Runs on one thread (a
//! one-thread rayon pool, so the JPEG decoder's own parallelism is off).
//! Without `--root` it writes its own 1600×900 q20 test clip to a temp dir.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use bkd_data::fixtures::{ClipSpec, write_clip};
use bkd_data::image::{CAMERAS, ImageConfig, ImagePath, decode_jpeg};
use bkd_data::{CacheCounters, DataConfig, Dataset, ImageSource};

/// Arguments of `bkd bench data`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Clips to read (default: a generated 1600×900 q20 clip).
    #[arg(long)]
    root: Option<PathBuf>,
    /// Frames timed per path (default 20, at least 1).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    frames: u64,
    /// Write the figures as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// [`Args`] with `frames` as a count.
struct ArgsN {
    root: Option<PathBuf>,
    frames: usize,
    json: Option<PathBuf>,
}

/// The reference figure (docs/performance.md, "Image pipeline"): PIL + numpy + torch, one core.
const REFERENCE_MS: f64 = 43.5;

/// Times `frames` images of `path`; also returns the cache lookups.
fn time_images(
    ds: &Dataset,
    frames: usize,
    path: ImagePath,
) -> Result<((usize, f64), CacheCounters)> {
    let source = ImageSource::new(
        &ImageConfig {
            image_path: path,
            ..ds.cfg.image.clone()
        },
        false,
    );
    let mut counts = CacheCounters::default();
    let mut jobs: Vec<Vec<PathBuf>> = Vec::new();
    for &(ci, f) in ds.index.iter().take(frames) {
        jobs.push(
            CAMERAS
                .iter()
                .map(|c| ds.clips[ci].image_path(c, f))
                .collect(),
        );
    }
    // Warm-up (page cache, allocator).
    for j in jobs.iter().take(2) {
        let r: Vec<&Path> = j.iter().map(PathBuf::as_path).collect();
        source.image(&r, &mut counts)?;
    }
    let t = Instant::now();
    for j in &jobs {
        let r: Vec<&Path> = j.iter().map(PathBuf::as_path).collect();
        std::hint::black_box(source.image(&r, &mut counts)?);
    }
    Ok(((jobs.len(), t.elapsed().as_secs_f64()), counts))
}

/// Decode-only time of the same frames at the path's DCT scale.
fn time_decode(ds: &Dataset, frames: usize, eighths: usize) -> Result<(usize, f64)> {
    let mut files = Vec::new();
    for &(ci, f) in ds.index.iter().take(frames) {
        for c in CAMERAS {
            let p = ds.clips[ci].image_path(c, f);
            files.push((std::fs::read(&p)?, p));
        }
    }
    let t = Instant::now();
    for (b, p) in &files {
        std::hint::black_box(decode_jpeg(b, p, eighths)?);
    }
    Ok((files.len() / 3, t.elapsed().as_secs_f64()))
}

/// Cache preparation: `prepare` on the whole generated clip, or (with
/// `--root`, not to write caches for a whole dataset) on the timed frames
/// only. Returns (frames written or valid, seconds).
fn prepare(ds: &Dataset, frames: usize, whole: bool) -> Result<(usize, f64)> {
    if whole {
        let dirs: Vec<PathBuf> = ds.clips.iter().map(|c| c.dir.clone()).collect();
        let r = bkd_data::cache::prepare_dirs(&dirs, &ds.cfg.image, &|_, _| {})?;
        return Ok((r.written + r.fresh, r.seconds));
    }
    let t = Instant::now();
    let mut n = 0;
    for &(ci, f) in ds.index.iter().take(frames) {
        let cams: Vec<PathBuf> = CAMERAS
            .iter()
            .map(|c| ds.clips[ci].image_path(c, f))
            .collect();
        let r: Vec<&Path> = cams.iter().map(PathBuf::as_path).collect();
        let file = bkd_data::cache::cache_file(&ds.clips[ci].dir, f, &ds.cfg.image);
        bkd_data::cache::write_cache(&r, &ds.cfg.image, &file)?;
        n += 1;
    }
    Ok((n, t.elapsed().as_secs_f64()))
}

fn time_samples(ds: &Dataset, frames: usize) -> Result<(usize, f64)> {
    let n = frames.min(ds.len());
    let _ = ds.get(0)?;
    let t = Instant::now();
    for k in 0..n {
        std::hint::black_box(ds.get(k)?);
    }
    Ok((n, t.elapsed().as_secs_f64()))
}

/// Runs `bkd bench data`.
pub fn run(a: Args) -> Result<()> {
    let a = ArgsN {
        root: a.root,
        frames: a.frames as usize,
        json: a.json,
    };
    let _tmp;
    let root = match &a.root {
        Some(r) => r.clone(),
        None => {
            let t = tempfile::tempdir()?;
            let frames = a.frames.max(1);
            println!("writing a 1600×900 q20 test clip ({frames} image frames) …");
            write_clip(
                t.path(),
                "BenchClip_Town01_Route0_Weather0",
                &ClipSpec {
                    frames: frames + 26,
                    width: 1600,
                    height: 900,
                    image_frames: Some(frames),
                    quality: 20,
                    seed: 1,
                    ..Default::default()
                },
            )?;
            let r = t.path().to_path_buf();
            _tmp = t;
            r
        }
    };
    let ds = Dataset::open(&root, DataConfig::default())
        .with_context(|| format!("opening {}", root.display()))?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let (exact, fast, prep, cached, whole, dec_full, dec_half) =
        pool.install(|| -> Result<_> {
            let (exact, _) = time_images(&ds, a.frames, ImagePath::Exact)?;
            let (fast, _) = time_images(&ds, a.frames, ImagePath::Fast)?;
            let prep = prepare(&ds, a.frames, a.root.is_none())?;
            let (cached, counts) = time_images(&ds, a.frames, ImagePath::Cached)?;
            let fallbacks = counts.fallbacks();
            if fallbacks > 0 {
                anyhow::bail!("{fallbacks} cached reads fell back to exact after prepare");
            }
            Ok((
                exact,
                fast,
                prep,
                cached,
                time_samples(&ds, a.frames)?,
                time_decode(&ds, a.frames, 8)?,
                time_decode(&ds, a.frames, 4)?,
            ))
        })?;
    let ms = |(n, s): (usize, f64)| 1e3 * s / n.max(1) as f64;
    let (me, mf, mw, mc) = (ms(exact), ms(fast), ms(whole), ms(cached));
    let mp = ms((prep.0, prep.1));
    println!("image pipeline, 3×1600×900 q20 JPEGs → 3×256×900, 1 thread:");
    println!(
        "  exact: {:7.2} ms/sample  {:6.1} samples/s per core",
        me,
        1e3 / me
    );
    println!(
        "  fast:  {:7.2} ms/sample  {:6.1} samples/s per core",
        mf,
        1e3 / mf
    );
    println!(
        "  cached:{:7.2} ms/sample  {:6.1} samples/s per core  (read 3×H×W u8 + normalise)",
        mc,
        1e3 / mc
    );
    println!(
        "  of which JPEG decode (3 files, from memory): full {:.2} ms, 1/2 scale {:.2} ms",
        ms(dec_full),
        ms(dec_half)
    );
    println!(
        "  speed ratio vs exact: fast {:.2}×, cached {:.2}×",
        me / mf,
        me / mc
    );
    println!(
        "  vs the reference's {REFERENCE_MS} ms (docs/performance.md, PIL+numpy+torch): exact {:.2}×, fast {:.2}×, cached {:.2}×",
        REFERENCE_MS / me,
        REFERENCE_MS / mf,
        REFERENCE_MS / mc
    );
    println!(
        "  cache prepare (one-off, 1 thread, exact path + write): {:.2} ms per frame ({} frames)",
        mp, prep.0
    );
    println!(
        "whole sample (default exact image + annotations, labels, obstacles, BEV): {:7.2} ms, {:6.1} samples/s per core",
        mw,
        1e3 / mw
    );
    if let Some(p) = &a.json {
        let j = serde_json::json!({
            "frames": exact.0,
            "exact_ms": me, "fast_ms": mf, "cached_ms": mc, "sample_ms": mw,
            "prepare_ms_per_frame": mp, "cached_over_exact": me / mc,
            "decode_full_ms": ms(dec_full), "decode_half_ms": ms(dec_half),
            "exact_per_s": 1e3 / me, "fast_per_s": 1e3 / mf, "cached_per_s": 1e3 / mc, "sample_per_s": 1e3 / mw,
            "fast_over_exact": me / mf, "reference_ms": REFERENCE_MS,
        });
        std::fs::write(p, serde_json::to_string_pretty(&j)?)?;
    }
    Ok(())
}
