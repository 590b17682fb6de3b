//! `bkd sim ...`: the synthetic world (a stand-in for CARLA, see
//! docs/sim.md): `gen` records expert drives as Bench2Drive-layout clips,
//! `eval` scores a policy closed loop on the route set with Bench2Drive's
//! metrics.

use anyhow::{Context, Result, bail};
use bkd_sim::clip::{ClipInfo, GenConfig, generate_with};
use bkd_sim::eval::{EvalConfig, ExpertPolicy, Policy, RunRecord, evaluate_pool};
use bkd_sim::metrics::{Criteria, RouteResult};
use bkd_sim::scenario::route_set;
use bkd_sim::visuals::VisualsMode;
use bkd_tcp::{FusionMode, PostProcess};
use std::io::IsTerminal;
use std::path::PathBuf;

/// Arguments of `bkd sim`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// Record expert drives as Bench2Drive-layout clips.
    Gen(GenArgs),
    /// Evaluate a policy closed loop on the synthetic route set.
    Eval(EvalArgs),
}

#[derive(clap::Args, Debug)]
struct GenArgs {
    /// Output folder (one sub-folder per clip).
    #[arg(long)]
    out: PathBuf,
    /// Number of clips (clip k has scenario type k mod 16, `ScenarioKind::ALL`).
    #[arg(long, default_value_t = 8)]
    clips: usize,
    /// Master seed (same seed → same bytes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image width (Bench2Drive: 1600).
    #[arg(long, default_value_t = 400)]
    width: u32,
    /// Image height (Bench2Drive: 900).
    #[arg(long, default_value_t = 225)]
    height: u32,
    /// Frame cap per clip (default: until the route ends).
    #[arg(long)]
    frames: Option<usize>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// The clips' look: `plain` (one look, the clips of before visual
    /// variety, byte for byte) or `varied` (weather and time of day from
    /// the weather id, actor sizes and colours, marking wear and buildings
    /// per instance; docs/sim.md, "Visual variety"). Plain by default
    /// while `bkd sim eval` and the experiments drive the plain look only.
    #[arg(long, default_value = "plain", value_parser = parse_visuals)]
    visuals: VisualsMode,
}

fn parse_visuals(s: &str) -> Result<VisualsMode, String> {
    VisualsMode::from_name(s).ok_or_else(|| format!("'{s}': use plain or varied"))
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum PolicyKind {
    /// The privileged rule-based expert.
    Expert,
    /// A TCP model from bkd-tcp.
    Tcp,
    /// Privileged ceiling (a reference, never a baseline): perfect future
    /// waypoints from an expert roll-out through TCP's controller and fusion.
    Oracle,
    /// Privileged floor (a reference, never a baseline): the oracle's
    /// roll-out in a world without other actors, props or signals.
    Blind,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Which policy drives.
    #[arg(long, value_enum, default_value_t = PolicyKind::Expert)]
    policy: PolicyKind,
    /// TCP model preset (with --policy tcp).
    #[arg(long)]
    model: Option<String>,
    /// TCP weights, safetensors (with --policy tcp).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// TCP output fusion (tcp, oracle, blind): only_traj, only_ctrl or merge.
    #[arg(long, default_value = "only_traj")]
    fusion: FusionMode,
    /// After fusion (tcp, oracle, blind): `none`, or `bench2drive` for the
    /// Bench2Drive agent's limits (throttle cap, binary brake, zero first
    /// frame), as the agent runs in CARLA. The synthetic loop's default is
    /// none (docs/sim.md, "Agent limits").
    #[arg(long, default_value = "none")]
    agent_limits: PostProcess,
    /// Number of routes of the set to run (default: all, 16 × --per-type: 80 at the default 5).
    #[arg(long)]
    routes: Option<usize>,
    /// Instances per scenario type in the route set.
    #[arg(long, default_value_t = 5)]
    per_type: usize,
    /// Route-set seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (resumes: finished routes are skipped).
    #[arg(long)]
    out: PathBuf,
    /// Camera width for image policies.
    #[arg(long, default_value_t = 1600)]
    width: u32,
    /// Camera height for image policies.
    #[arg(long, default_value_t = 900)]
    height: u32,
    /// Skip the top-down PNGs.
    #[arg(long)]
    no_topdown: bool,
    /// Device for learned policies (cpu, cuda, cuda:N); checked for every policy.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Discard the results already in --out (of another run) and start over.
    #[arg(long)]
    restart: bool,
    /// Routes driven at once, each by its own copy of the policy on its own
    /// thread (as `bkd eval --route-workers`); a TCP policy's libtorch
    /// threads are shared among the copies (at least one each), and a
    /// folder driven at one count of model threads is not resumed at
    /// another (`run.json`, `model_threads`).
    #[arg(long, default_value_t = 1)]
    route_workers: usize,
    /// With --policy tcp: do not also drive the blind floor and the oracle
    /// ceiling on the same routes (into `OUT/references/`) nor report the
    /// model's share of floor→ceiling.
    #[arg(long)]
    no_references: bool,
    /// The look of the worlds driven (docs/sim.md, "Visual variety"):
    /// `plain`, or `varied` (weather, time of day, actor looks, marking
    /// wear, buildings drawn per route instance), as `bkd sim gen
    /// --visuals`. A model is evaluated in the look its clips were
    /// recorded in; the references drive the same worlds.
    #[arg(long, default_value = "plain", value_parser = parse_visuals)]
    visuals: VisualsMode,
}

/// Runs `bkd sim`.
pub fn run(a: Args) -> Result<()> {
    match a.cmd {
        Cmd::Gen(g) => run_gen(g),
        Cmd::Eval(e) => run_eval(e),
    }
}

fn run_gen(g: GenArgs) -> Result<()> {
    if g.width == 0 || g.height == 0 {
        bail!("--width and --height must be positive");
    }
    if g.clips == 0 {
        bail!("--clips 0: nothing to record (give at least 1)");
    }
    if g.frames == Some(0) {
        bail!(
            "--frames 0: a clip needs at least one frame (leave --frames out to record until the route ends)"
        );
    }
    let cfg = GenConfig {
        out: g.out.clone(),
        clips: g.clips,
        seed: g.seed,
        width: g.width,
        height: g.height,
        max_frames: g.frames,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(g.threads.unwrap_or(0))
        .build()
        .context("thread pool")?;
    let tty = std::io::stderr().is_terminal();
    let bar = tty.then(|| {
        let b = indicatif::ProgressBar::new(g.clips as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} clips {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let report = |done: usize, total: usize, info: &ClipInfo| {
        if info.replaced {
            let msg = format!(
                "replaced the older clip {} (its frames were removed, not mixed with the new ones)",
                g.out.join(&info.name).display()
            );
            match &bar {
                Some(b) => b.println(msg),
                None => eprintln!("{msg}"),
            }
        }
        match &bar {
            Some(b) => {
                b.set_position(done as u64);
                b.set_message(info.name.clone());
            }
            None => eprintln!(
                "clip {done}/{total}: {} ({} frames, RC {:.1})",
                info.name, info.frames, info.route_completion
            ),
        }
        if info.ends_waiting {
            let msg = format!(
                "warning: {} ends at the frame limit while the expert waits (no start after the wait; raise --frames)",
                info.name
            );
            match &bar {
                Some(b) => b.println(msg),
                None => eprintln!("{msg}"),
            }
        }
    };
    let t0 = std::time::Instant::now();
    let infos = pool.install(|| generate_with(&cfg, g.visuals, &report))?;
    if let Some(b) = &bar {
        b.finish();
    }
    let frames: usize = infos.iter().map(|i| i.frames).sum();
    println!(
        "wrote {} clips, {} frames ({}×{}) to {} in {:.1} s",
        infos.len(),
        frames,
        g.width,
        g.height,
        g.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn make_policy(e: &EvalArgs) -> Result<Box<dyn Policy + Send>> {
    let options = bkd_eval::tcp_policy::ControlOptions {
        mode: e.fusion,
        post: e.agent_limits,
    };
    match e.policy {
        PolicyKind::Expert => Ok(Box::new(ExpertPolicy::default())),
        PolicyKind::Oracle => Ok(Box::new(bkd_eval::oracle::OraclePolicy::new(options))),
        PolicyKind::Blind => Ok(Box::new(bkd_eval::blind::BlindPolicy::new(options))),
        PolicyKind::Tcp => bail!("--policy tcp drives through bkd-eval (run_tcp_eval)"),
    }
}

/// What produced this run (the expert or a privileged reference), for
/// `run.json`.
fn run_record(e: &EvalArgs, routes: usize) -> Result<RunRecord> {
    let name = match e.policy {
        PolicyKind::Expert => "expert",
        PolicyKind::Tcp => "tcp",
        PolicyKind::Oracle => "oracle",
        PolicyKind::Blind => "blind",
    };
    let mut r = RunRecord::plain(name, e.seed, e.per_type, routes, e.width, e.height)
        .with_visuals(e.visuals);
    if e.policy != PolicyKind::Expert {
        r.fusion = Some(e.fusion.name().into());
        r.agent_limits = Some(e.agent_limits.name().into());
    }
    Ok(r)
}

fn run_eval(e: EvalArgs) -> Result<()> {
    if e.per_type == 0 {
        bail!("--per-type 0: the route set would be empty (give at least 1)");
    }
    if e.routes == Some(0) {
        bail!(
            "--routes 0: nothing to evaluate (give at least 1, or leave it out for the whole set)"
        );
    }
    if e.width == 0 || e.height == 0 {
        bail!("--width and --height must be positive");
    }
    if e.route_workers == 0 {
        bail!("--route-workers 0: give at least 1");
    }
    // the device is checked for every policy, also those that do not use it
    crate::device::parse_device(&e.device).with_context(|| format!("--device '{}'", e.device))?;
    let mut routes: Vec<_> = route_set(e.per_type, e.seed)
        .into_iter()
        .map(|r| r.with_visuals(e.visuals))
        .collect();
    if let Some(n) = e.routes {
        if n > routes.len() {
            bail!(
                "--routes {n}: the set has {} routes ({} per type × {} types)",
                routes.len(),
                e.per_type,
                routes.len() / e.per_type
            );
        }
        routes.truncate(n);
    }
    if e.policy == PolicyKind::Tcp {
        return run_tcp_eval(&e);
    }
    let mut policies = (0..e.route_workers)
        .map(|_| make_policy(&e))
        .collect::<Result<Vec<_>>>()?;
    let cfg = EvalConfig {
        out: e.out.clone(),
        width: e.width,
        height: e.height,
        criteria: Criteria::default(),
        topdown: !e.no_topdown,
        record: run_record(&e, routes.len())?,
        restart: e.restart,
    };
    let mut progress = |done: usize, total: usize, r: &RouteResult, resumed: bool| {
        eprintln!("{}", r.progress_line(done, total, resumed));
    };
    // a stop between routes reaches main's stop handler (exit 128 + signal)
    let res = evaluate_pool(&routes, &mut policies, &cfg, &mut progress)?;
    let s = &res.summary;
    println!(
        "{}: {}  ({} routes) → {}",
        res.policy,
        s.one_line(),
        s.routes_total,
        e.out.join("results.json").display()
    );
    Ok(())
}

/// `--policy tcp`: the model's closed loop through bkd-eval, so that its
/// folder is every model evaluation's (`OUT/eval.json`, `OUT/eval.md`,
/// bkd-sim's route files in `OUT/closed_loop/`, the floor and ceiling in
/// `OUT/references/`), which `bkd eval compare` reads.
fn run_tcp_eval(e: &EvalArgs) -> Result<()> {
    let preset = e
        .model
        .as_deref()
        .context("--policy tcp needs --model PRESET")?;
    let weights = e
        .weights
        .clone()
        .context("--policy tcp needs --weights FILE")?;
    let model = preset
        .parse::<bkd_tcp::Preset>()
        .map_err(|err| anyhow::anyhow!("--model {preset}: {err}"))?
        .config();
    let control = bkd_eval::tcp_policy::ControlOptions {
        mode: e.fusion,
        post: e.agent_limits,
    };
    let req = bkd_eval::EvalRequest {
        name: preset.to_string(),
        model,
        weights,
        open_loop: None,
        closed_loop: Some(bkd_eval::ClosedLoopSpec {
            route_seed: e.seed,
            per_type: e.per_type,
            routes: e.routes,
            width: e.width,
            height: e.height,
            control,
            topdown: !e.no_topdown,
            criteria: Criteria::default(),
            workers: e.route_workers,
            references: (!e.no_references).then(|| e.out.join("references")),
            visuals: e.visuals,
        }),
        latency: None,
        device: crate::device::parse_device(&e.device)?,
        out: e.out.clone(),
        restart: e.restart,
    };
    let report = bkd_eval::evaluate(&req, &mut |line| eprintln!("{line}"))?;
    let c = report
        .closed_loop
        .as_ref()
        .context("the evaluation ran no closed loop")?;
    println!(
        "tcp {preset}: {}  ({} routes) → {}",
        c.summary.one_line(),
        c.summary.routes_total,
        e.out.join(bkd_eval::files::REPORT).display()
    );
    if let Some(r) = &c.references {
        println!("blind floor (privileged reference): {}", r.floor.one_line());
        println!(
            "oracle ceiling (privileged reference): {}",
            r.ceiling.one_line()
        );
        println!("tcp {preset}: {}", r.position.one_line());
    }
    Ok(())
}
