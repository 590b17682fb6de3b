//! `bkd data ...`: Bench2Drive-format data (docs/data.md): `index` counts
//! clips, frames and samples and checks every sample's files; `dump` writes
//! one sample's tensors as safetensors; `show` draws one sample (camera
//! image with projected expert waypoints, BEV raster with obstacles);
//! `prepare` writes the resized u8 image caches read by `--image-path
//! cached` (`bkd_data::cache`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use bkd_data::{DataConfig, Dataset, ImageConfig, ImagePath, collate};

/// `println!` that returns an error instead of panicking when stdout is
/// closed (`bkd data index ROOT | head -1`); [`run`] turns a broken pipe
/// into a normal exit.
macro_rules! out {
    ($($t:tt)*) => {
        writeln!(std::io::stdout().lock(), $($t)*).context("writing to stdout")?
    };
}

/// Arguments of `bkd data`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Reader options shared by the subcommands.
#[derive(clap::Args, Debug)]
struct Common {
    /// A folder of clips (folders holding anno/), one clip, or a list file.
    root: PathBuf,
    /// Reader options as TOML (`bkd_data::DataConfig`: [image], [bev], …).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Image path: exact (default: the reference's decode and resize), fast
    /// (reduced-DCT decode, opt-in, mean error 0.021 normalised units against
    /// upstream) or cached (`bkd data prepare` files, same tensor as exact;
    /// falls back to exact when a file is missing/stale/corrupt).
    #[arg(long, value_enum)]
    image_path: Option<PathChoice>,
    /// Turn skipped bad input into errors naming the file and field.
    #[arg(long)]
    strict: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum PathChoice {
    Exact,
    Fast,
    Cached,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// Write resized u8 image caches (exact path) to <clip>/cache/rgb_HxW[_front]/.
    Prepare {
        /// A folder of clips, one clip, or a list file.
        root: PathBuf,
        /// Output height.
        #[arg(long, default_value_t = 256)]
        height: usize,
        /// Output width.
        #[arg(long, default_value_t = 900)]
        width: usize,
        /// Whole front camera only, instead of the three-camera join.
        #[arg(long)]
        front_only: bool,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Count clips, frames, samples; check every sample; skips by reason.
    Index(Common),
    /// Write sample K's tensors (image, state, waypoints, …) as safetensors.
    Dump {
        #[command(flatten)]
        common: Common,
        /// Sample number, counted over the clips in sorted order.
        #[arg(long)]
        sample: usize,
        /// Output .safetensors file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw sample K: camera image with projected waypoints beside the BEV.
    Show {
        #[command(flatten)]
        common: Common,
        /// Sample number, counted over the clips in sorted order.
        #[arg(long)]
        sample: usize,
        /// Output .png file.
        #[arg(long)]
        out: PathBuf,
    },
}

fn open(c: &Common) -> Result<Dataset> {
    let mut cfg = match &c.config {
        Some(p) => DataConfig::from_toml_file(p)?,
        None => DataConfig::default(),
    };
    if let Some(p) = c.image_path {
        cfg.image.image_path = match p {
            PathChoice::Exact => ImagePath::Exact,
            PathChoice::Fast => ImagePath::Fast,
            PathChoice::Cached => ImagePath::Cached,
        };
    }
    cfg.strict |= c.strict;
    Ok(Dataset::open(&c.root, cfg)?)
}

/// With `--image-path cached`, says whether the sample's image came from
/// the cache.
fn cache_note(ds: &Dataset, s: &bkd_data::Sample) -> Result<()> {
    if ds.image_source().is_cached() {
        out!("image cache: {}", s.notes.cache);
    }
    Ok(())
}

/// Runs `bkd data`. A closed stdout (a pipe into `head`) ends it quietly
/// with success, as Unix tools do.
pub fn run(a: Args) -> Result<()> {
    match run_inner(a) {
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            Ok(())
        }
        r => r,
    }
}

fn print_report(r: &bkd_data::SkipReport) -> Result<()> {
    for (reason, n) in &r.counts {
        out!("  {reason}: {n}");
        for (p, what) in r.examples.get(reason).into_iter().flatten() {
            out!("    {}: {what}", p.display());
        }
    }
    Ok(())
}

fn run_inner(a: Args) -> Result<()> {
    match a.cmd {
        Cmd::Prepare {
            root,
            height,
            width,
            front_only,
            threads,
        } => {
            let cfg = ImageConfig {
                height,
                width,
                front_only,
                image_path: ImagePath::Exact,
            };
            let mut pool = rayon::ThreadPoolBuilder::new();
            if let Some(n) = threads {
                pool = pool.num_threads(n.max(1));
            }
            let pool = pool.build()?;
            let progress = |done: usize, total: usize| {
                eprint!("\rclips {done}/{total}");
                if done == total {
                    eprintln!();
                }
            };
            let rep = pool.install(|| bkd_data::cache::prepare(&root, &cfg, &progress))?;
            out!(
                "prepared {} ({}×{}{}, {} threads): {} clips, {} frames",
                root.display(),
                height,
                width,
                if front_only { ", front only" } else { "" },
                pool.current_num_threads(),
                rep.clips,
                rep.frames
            );
            out!(
                "written: {}, already valid: {}, skipped: {}",
                rep.written,
                rep.fresh,
                rep.skips.skipped()
            );
            print_report(&rep.skips)?;
            out!(
                "seconds: {:.2} ({:.2} ms per written frame)",
                rep.seconds,
                1e3 * rep.seconds / rep.written.max(1) as f64
            );
            Ok(())
        }
        Cmd::Index(c) => {
            let ds = open(&c)?;
            out!("root: {}", c.root.display());
            out!("clips: {} (indexed)", ds.clips.len());
            out!("frames: {}", ds.frames());
            out!("samples: {}", ds.len());
            let report = ds.check_all()?;
            out!("checked: {} ok, {} skipped", report.ok, report.skipped());
            print_report(&report)?;
            // Counted events that do not skip a sample, per clip: boxes
            // placed by `location`, null speeds, and frames where the
            // trigger-volume test contradicts `affects_ego` (docs/data.md).
            for name in [
                "center_fallback",
                "speed_null",
                "stop_flag_disagrees",
                "light_flag_disagrees",
            ] {
                out!("{name}: {} samples/boxes", report.noted(name));
            }
            for (clip, notes) in &report.clip_notes {
                let parts: Vec<String> = notes.iter().map(|(k, v)| format!("{k} {v}")).collect();
                out!("  {clip}: {}", parts.join(", "));
            }
            Ok(())
        }
        Cmd::Dump {
            common,
            sample,
            out,
        } => {
            let ds = open(&common)?;
            let s = ds.get(sample)?;
            cache_note(&ds, &s)?;
            let b = collate(std::slice::from_ref(&s), ds.cfg.max_obstacles)?;
            let t: Vec<(&str, tch::Tensor)> = vec![
                ("image", b.image.squeeze_dim(0)),
                ("state", b.state.squeeze_dim(0)),
                ("target_point", b.target_point.squeeze_dim(0)),
                ("waypoints", b.waypoints.squeeze_dim(0)),
                ("action_index", b.action_index.squeeze_dim(0)),
                ("future_action_index", b.future_action_index.squeeze_dim(0)),
                ("speed", b.speed.squeeze_dim(0)),
                ("controls", b.controls.squeeze_dim(0)),
                ("has_expert", b.has_expert.squeeze_dim(0)),
                ("expert_value", b.expert_value.squeeze_dim(0)),
                ("obstacle_pos", b.obstacle_pos.squeeze_dim(0)),
                ("obstacle_vel", b.obstacle_vel.squeeze_dim(0)),
                ("obstacle_extent", b.obstacle_extent.squeeze_dim(0)),
                ("obstacle_class", b.obstacle_class.squeeze_dim(0)),
                ("obstacle_mask", b.obstacle_mask.squeeze_dim(0)),
                ("bev", b.bev.squeeze_dim(0)),
            ];
            tch::Tensor::write_safetensors(&t, &out)
                .with_context(|| format!("writing {}", out.display()))?;
            out!(
                "sample {sample} = {} frame {} → {} ({} tensors)",
                s.id.clip,
                s.id.frame,
                out.display(),
                t.len()
            );
            Ok(())
        }
        Cmd::Show {
            common,
            sample,
            out,
        } => {
            let ds = open(&common)?;
            let s = ds.get(sample)?;
            cache_note(&ds, &s)?;
            let (w, h) = ds.camera_size(sample)?;
            bkd_data::viz::write_png(&s, w, h, &out)?;
            out!(
                "sample {sample} = {} frame {}: {} obstacles, projected with {} → {}",
                s.id.clip,
                s.id.frame,
                s.obstacles.len(),
                if s.cameras.is_empty() {
                    "the standard front rig (no sensors matrices in the frame)"
                } else {
                    "the frame's sensors matrices"
                },
                out.display()
            );
            Ok(())
        }
    }
}
