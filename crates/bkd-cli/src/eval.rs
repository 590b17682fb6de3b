//! `bkd eval`: how good a trained model is (docs/evaluation.md): open loop
//! on held-out clips (all and safety-relevant frames), closed loop on the
//! synthetic route set, parameters and batch-1 latency; writes
//! `OUT/eval.json` and `OUT/eval.md`. `bkd eval compare DIR…` puts several
//! evaluations in one table and a bar chart. The work is
//! `bkd_eval`; this file parses arguments and prints.

use anyhow::{Context, Result, bail};
use bkd_data::{DataConfig, Dataset};
use bkd_eval::tcp_policy::ControlOptions;
use bkd_eval::{
    ClosedLoopSpec, EvalReport, EvalRequest, LatencySpec, OpenLoopSpec, camera_for_input, compare,
    compare_png, evaluate, from_run,
};
use bkd_sim::metrics::Criteria;
use bkd_tcp::{FusionMode, PostProcess};
use bkd_tcp::{Preset, TcpConfig};
use std::path::{Path, PathBuf};

/// Arguments of `bkd eval`.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    cmd: Option<Sub>,
    #[command(flatten)]
    eval: EvalArgs,
}

#[derive(clap::Subcommand, Debug)]
enum Sub {
    /// One markdown table across evaluation folders, and a bar chart PNG of
    /// driving score and collisions/km per model.
    Compare(CompareArgs),
}

#[derive(clap::Args, Debug)]
struct CompareArgs {
    /// Evaluation folders (each holding eval.json) or eval.json files.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// The bar chart PNG (the table is also written beside it, as .md).
    #[arg(long, default_value = "eval-compare.png")]
    out: PathBuf,
    /// A folder of references already driven on the models' routes (its
    /// `blind/` and `oracle/` bkd-sim folders, e.g. an experiment's
    /// `references/`): every evaluation without floor and ceiling of its
    /// own is placed between these (the experiment's cells carry none).
    #[arg(long)]
    references: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// A training run folder: model, weights (best checkpoint, else the
    /// newest, else model.safetensors) and held-out clips from it.
    #[arg(long, conflicts_with_all = ["model", "weights", "input"])]
    run: Option<PathBuf>,
    /// Model preset (tcp-26.6m, tcp-16.6m, tcp-10.3m, tcp-5.4m), without --run.
    #[arg(long)]
    model: Option<String>,
    /// The model's input size HxW (default: the preset's, 256x900).
    #[arg(long)]
    input: Option<String>,
    /// Weights (safetensors, PyTorch keys), without --run.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Label in reports (default: the preset, or the run folder and variant).
    #[arg(long)]
    name: Option<String>,
    /// Data root (Bench2Drive layout). With --run: where the run's held-out
    /// clips are looked up by name (default: the paths run.json records).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Open-loop clips: `val` (the held-out clips: with --run those of the
    /// run, else the last --holdout share of ROOT's clips by name, the rule
    /// training uses), `all` (every clip of ROOT), or a list file of clip
    /// folders.
    #[arg(long, default_value = "val")]
    split: String,
    /// Held-out share for `--split val` without --run (training's default
    /// validation.holdout).
    #[arg(long, default_value_t = 0.2)]
    holdout: f64,
    /// Skip the open loop.
    #[arg(long)]
    no_open_loop: bool,
    /// Open-loop batch size (default: the run's validation batch size, else 32).
    #[arg(long)]
    batch_size: Option<usize>,
    /// Reader threads.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Run the closed loop on the synthetic route set.
    #[arg(long)]
    closed_loop: bool,
    /// Route-set seed (the default differs from `bkd sim gen`'s clip seeds).
    #[arg(long, default_value_t = 1_000_003)]
    routes_seed: u64,
    /// Route instances per scenario type (16 types).
    #[arg(long, default_value_t = 5)]
    per_type: usize,
    /// Run only the first N routes of the set.
    #[arg(long)]
    routes: Option<usize>,
    /// Output fusion: only_traj, only_ctrl or merge.
    #[arg(long, default_value = "only_traj")]
    fusion: FusionMode,
    /// After fusion: none, or bench2drive (the Bench2Drive agent's limits).
    #[arg(long, default_value = "none")]
    agent_limits: PostProcess,
    /// Camera size WxH rendered for the closed loop (default: the camera of
    /// the open-loop clips, or of --run's held-out clips, read from the
    /// first front JPEG; with no such clip, the smallest 16:9 camera whose
    /// crop and join covers the model input).
    #[arg(long)]
    camera: Option<String>,
    /// Skip the top-down PNGs.
    #[arg(long)]
    no_topdown: bool,
    /// Cap every route at this many simulated seconds (smoke runs; the
    /// default is Bench2Drive's route timeout).
    #[arg(long)]
    route_timeout: Option<f64>,
    /// Routes driven at once, each by its own copy of the model on its own
    /// thread; the model's --threads are shared among them (at least one
    /// each). On a CPU, 2 routes on 2 cores run about twice as fast as 1.
    #[arg(long, default_value_t = 1)]
    route_workers: usize,
    /// Do not drive the blind floor and the oracle ceiling on the same
    /// routes (into OUT/references/), nor report the model's share of
    /// floor→ceiling (docs/evaluation.md, "Floor and ceiling").
    #[arg(long)]
    no_references: bool,
    /// The look of the closed loop's worlds: `plain`, or `varied` (as
    /// `bkd sim gen --visuals`; docs/sim.md, "Visual variety"). Give the
    /// look the model's clips were recorded in; the references drive the
    /// same worlds.
    #[arg(long, default_value = "plain", value_parser = parse_visuals)]
    visuals: bkd_sim::visuals::VisualsMode,
    /// Skip the latency measurement.
    #[arg(long)]
    no_latency: bool,
    /// Timed forwards per precision.
    #[arg(long, default_value_t = 50)]
    latency_iters: usize,
    /// Untimed forwards first.
    #[arg(long, default_value_t = 10)]
    latency_warmup: usize,
    /// Skip the bf16 latency.
    #[arg(long)]
    no_bf16: bool,
    /// Device: cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Intra-op threads (0: libtorch's default).
    #[arg(long, default_value_t = 0)]
    threads: i32,
    /// Output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Discard closed-loop results already in --out instead of resuming.
    #[arg(long)]
    restart: bool,
}

/// Runs `bkd eval`.
pub fn run(a: Args) -> Result<()> {
    match a.cmd {
        Some(Sub::Compare(c)) => run_compare(c),
        None => run_eval(a.eval),
    }
}

/// `WxH` or `HxW` text → (first, second), both positive (`bkd eval
/// --input`, `bkd bench sim --input`).
pub(crate) fn pair(s: &str, what: &str) -> Result<(i64, i64)> {
    let (a, b) = s
        .split_once(['x', 'X', '×'])
        .with_context(|| format!("{what} '{s}': expected two numbers like 64x224"))?;
    let p = |t: &str| -> Result<i64> {
        let v: i64 = t
            .trim()
            .parse()
            .with_context(|| format!("{what} '{s}': '{t}' is not a whole number"))?;
        if v <= 0 {
            bail!("{what} '{s}': sizes must be positive");
        }
        Ok(v)
    };
    Ok((p(a)?, p(b)?))
}

/// The clip folders of `root` (a data root or a list file).
fn clips_of(root: &Path, data: &DataConfig) -> Result<Vec<PathBuf>> {
    if !root.exists() {
        bail!("{}: data root not found", root.display());
    }
    let ds = Dataset::open(root, data.clone())
        .with_context(|| format!("reading the clips of {}", root.display()))?;
    Ok(ds.clips.iter().map(|c| c.dir.clone()).collect())
}

fn run_eval(a: EvalArgs) -> Result<()> {
    if a.threads > 0 {
        tch::set_num_threads(a.threads);
    }
    let device = crate::device::parse_device(&a.device)
        .with_context(|| format!("--device '{}'", a.device))?;
    let out = a.out.clone().context("--out DIR is required")?;
    // model, weights, reader settings and the run's held-out clips
    let (name, model, weights, mut data, run_val, run_root, batch): (
        String,
        TcpConfig,
        PathBuf,
        DataConfig,
        Option<Vec<PathBuf>>,
        Option<PathBuf>,
        usize,
    ) = match &a.run {
        Some(run) => {
            let rm = from_run(run)?;
            println!("{}: weights from the {}", rm.name, rm.weights_from);
            (
                rm.name,
                rm.config,
                rm.weights,
                rm.data,
                Some(rm.val_clips),
                Some(rm.data_root),
                rm.batch_size,
            )
        }
        None => {
            let preset = a
                .model
                .as_deref()
                .context("give --run RUN, or --model PRESET --weights FILE")?;
            let p: Preset = preset.parse()?;
            let mut cfg = p.config();
            if let Some(s) = &a.input {
                let (h, w) = pair(s, "--input")?;
                cfg = cfg.with_input(h, w);
            }
            let weights = a.weights.clone().context("--model needs --weights FILE")?;
            (
                p.name().to_string(),
                cfg,
                weights,
                DataConfig::default(),
                None,
                None,
                32,
            )
        }
    };
    data.image.height = model.image_height as usize;
    data.image.width = model.image_width as usize;
    let name = a.name.clone().unwrap_or(name);

    let open_loop = if a.no_open_loop {
        None
    } else {
        let clips = match (a.split.as_str(), &run_val) {
            ("val", Some(v)) => match &a.data {
                // the run's held-out clips, looked up by name under --data
                Some(root) => v
                    .iter()
                    .map(|c| root.join(c.file_name().unwrap_or(c.as_os_str())))
                    .collect(),
                None => v.clone(),
            },
            ("val", None) => {
                let root = a
                    .data
                    .as_deref()
                    .context("--split val needs --data ROOT (or --run RUN, or --no-open-loop)")?;
                let all = Dataset::open(root, data.clone())
                    .with_context(|| format!("reading the clips of {}", root.display()))?;
                let (_, val) = bkd_distill::train::split_clips(&all, a.holdout);
                if val.is_empty() {
                    bail!(
                        "--split val: {} has {} clip(s), none held out at --holdout {} (training holds out none either); use --split all",
                        root.display(),
                        all.clips.len(),
                        a.holdout
                    );
                }
                val
            }
            ("all", _) => {
                let root = a
                    .data
                    .clone()
                    .or(run_root)
                    .context("--split all needs --data ROOT")?;
                clips_of(&root, &data)?
            }
            (file, _) if Path::new(file).is_file() => clips_of(Path::new(file), &data)?,
            (other, _) => bail!(
                "--split '{other}': use val, all, or a list file of clip folders (no such file)"
            ),
        };
        if clips.is_empty() {
            bail!(
                "--split {}: no held-out clips (the run held none out); use --split all --data ROOT, or --no-open-loop",
                a.split
            );
        }
        Some(OpenLoopSpec {
            clips,
            data,
            batch_size: a.batch_size.unwrap_or(batch),
            workers: a.workers,
        })
    };

    let closed_loop = if a.closed_loop {
        let (width, height) = match &a.camera {
            Some(s) => {
                let (w, h) = pair(s, "--camera")?;
                (
                    u32::try_from(w).context("--camera width")?,
                    u32::try_from(h).context("--camera height")?,
                )
            }
            // the open-loop clips, else the run's held-out clips
            None => match open_loop
                .as_ref()
                .map(|o| o.clips.as_slice())
                .or(run_val.as_deref())
                .and_then(clips_camera)
            {
                Some((w, h, from)) => {
                    eprintln!(
                        "closed loop: camera {w}x{h}, the clips' ({}); --camera WxH to change",
                        from.display()
                    );
                    (w, h)
                }
                None => {
                    let (w, h) = camera_for_input(model.image_height, model.image_width, false);
                    eprintln!(
                        "closed loop: camera {w}x{h}, the smallest 16:9 one that covers the {}x{} input (no clip to take it from); --camera WxH to change",
                        model.image_height, model.image_width
                    );
                    (w, h)
                }
            },
        };
        Some(ClosedLoopSpec {
            route_seed: a.routes_seed,
            per_type: a.per_type,
            routes: a.routes,
            width,
            height,
            control: ControlOptions {
                mode: a.fusion,
                post: a.agent_limits,
            },
            topdown: !a.no_topdown,
            criteria: match a.route_timeout {
                None => Criteria::default(),
                Some(t) if t.is_finite() && t > 0.0 => Criteria {
                    timeout_base: t,
                    timeout_per_m: 0.0,
                    blocked_s: Criteria::default().blocked_s.min(t),
                    ..Criteria::default()
                },
                Some(t) => bail!("--route-timeout {t}: must be a positive number of seconds"),
            },
            workers: a.route_workers,
            references: (!a.no_references).then(|| out.join("references")),
            visuals: a.visuals,
        })
    } else {
        None
    };
    let latency = (!a.no_latency).then_some(LatencySpec {
        iters: a.latency_iters,
        warmup: a.latency_warmup,
        bf16: !a.no_bf16,
    });
    let req = EvalRequest {
        name,
        model,
        weights,
        open_loop,
        closed_loop,
        latency,
        device,
        out: out.clone(),
        restart: a.restart,
    };
    // a stop between routes reaches main's stop handler (exit 128 + signal)
    let r = evaluate(&req, &mut |s| eprintln!("{s}"))?;
    println!("{}", bkd_eval::compare::report_markdown(&r));
    println!(
        "wrote {} and {}",
        out.join(bkd_eval::files::REPORT).display(),
        out.join(bkd_eval::files::MARKDOWN).display()
    );
    Ok(())
}

/// The camera `(width, height, file)` the clips were recorded with: the
/// size of the front camera's first JPEG in the first clip that has one
/// (docs/evaluation.md, "Camera resolution"). `None` when no clip has a
/// readable one (the open loop, if it runs, reports those clips itself).
fn clips_camera(clips: &[PathBuf]) -> Option<(u32, u32, PathBuf)> {
    clips.iter().find_map(|dir| {
        let clip = bkd_data::clip::Clip::open(dir).ok()?;
        let frame = *clip.present.first()?;
        let (w, h) = clip.camera_size(frame).ok()?;
        let path = clip.image_path(bkd_data::image::CAMERAS[1], frame);
        Some((u32::try_from(w).ok()?, u32::try_from(h).ok()?, path))
    })
}

fn parse_visuals(s: &str) -> std::result::Result<bkd_sim::visuals::VisualsMode, String> {
    bkd_sim::visuals::VisualsMode::from_name(s).ok_or_else(|| format!("'{s}': use plain or varied"))
}

fn run_compare(c: CompareArgs) -> Result<()> {
    let mut reports: Vec<(String, EvalReport)> = Vec::new();
    for d in &c.dirs {
        let mut r = EvalReport::load(d)?;
        if let (Some(dir), Some(cl)) = (&c.references, r.closed_loop.as_mut())
            && cl.references.is_none()
        {
            let refs = bkd_eval::references::load_references(dir, &cl.routes)?;
            eprintln!(
                "{}: placed between the references in {}: {}",
                d.display(),
                dir.display(),
                refs.position.one_line()
            );
            cl.references = Some(refs);
        }
        let mut label = r.model.name.clone();
        if reports.iter().any(|(l, _)| *l == label) {
            label = format!("{label} [{}]", d.display());
        }
        reports.push((label, r));
    }
    let table = compare(&reports);
    println!("{table}");
    if let Some(parent) = c.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    compare_png(&reports, &c.out)?;
    let md = c.out.with_extension("md");
    std::fs::write(&md, &table).with_context(|| format!("writing {}", md.display()))?;
    println!("wrote {} and {}", c.out.display(), md.display());
    Ok(())
}
