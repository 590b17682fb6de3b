//! `bkd train` and `bkd distill`: the training engine's commands
//! (`docs/training.md`). `bkd distill` without arguments runs the main job
//! (`crate::main_job`).

use anyhow::{Context, Result, bail};
use bkd_distill::config::RunConfig;
use bkd_distill::dist::Dist;
use bkd_distill::train::{RunOptions, Summary, files, resume_dist, train_dist};
use std::path::PathBuf;

/// Arguments shared by `bkd train` and `bkd distill`.
#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The run config (TOML; `configs/train/*.toml`, `configs/distill/*.toml`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Data root (Bench2Drive layout; `bkd sim generate` writes one).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The run folder (created; with --resume, the run to continue).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its newest checkpoint (with the
    /// config it was started with).
    #[arg(long)]
    pub resume: bool,
    /// Override a config value: `--set optim.lr=3e-4 --set model.hidden_dim=32`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Device: cpu, cuda, cuda:N or auto.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Intra-op threads (0: libtorch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: i32,
    /// Stop after this many steps of this invocation (a smoke run; resume
    /// continues it).
    #[arg(long)]
    pub stop_after: Option<u64>,
    /// Data-parallel on this machine: start N worker processes (ranks) of
    /// this command over c10d/Gloo (docs/distributed.md). Ignored inside a
    /// job that a launcher started (WORLD_SIZE set: torchrun, SLURM).
    #[arg(long, default_value_t = 1)]
    pub nproc: usize,
    /// Distributed runs: a rank that does not answer a collective (or the
    /// rendezvous) within this many seconds makes the others fail.
    #[arg(long, default_value_t = 1800)]
    pub dist_timeout: u64,
    /// Distributed runs: the c10d backend. `auto`: NCCL when the ranks run
    /// on CUDA and this build has NCCL, else Gloo.
    #[arg(long, default_value = "auto", value_parser = ["auto", "gloo", "nccl"])]
    pub dist_backend: String,
}

/// `--nproc N` outside a launched job: starts the N ranks (this program,
/// same arguments, torchrun's environment) and waits for them. `None`:
/// this process is a rank itself (or a single process) and runs.
fn launch_ranks(a: &RunArgs) -> Result<Option<()>> {
    if a.nproc <= 1 || std::env::var_os(bkd_dist::vars::WORLD_SIZE).is_some() {
        return Ok(None);
    }
    let exe = std::env::current_exe().context("locating the bkd executable")?;
    let args: Vec<std::ffi::OsString> = std::env::args_os().skip(1).collect();
    let port = match std::env::var(bkd_dist::vars::MASTER_PORT) {
        Ok(p) => p
            .parse()
            .with_context(|| format!("MASTER_PORT={p:?} is not a port"))?,
        Err(_) => bkd_dist::free_port()?,
    };
    println!("launching {} ranks (c10d, 127.0.0.1:{port})", a.nproc);
    let report = bkd_dist::launch(
        &exe,
        &args,
        a.nproc,
        port,
        &[],
        std::time::Duration::from_secs(a.dist_timeout.min(60) + 5),
    )?;
    if let Some(r) = report.first_failed {
        bail!(
            "rank {r} failed first (exit {}); exit codes per rank (None: ended by a signal, or stopped by the launcher): {:?}",
            report.codes[r].map_or("by signal".into(), |c| c.to_string()),
            report.codes
        );
    }
    if report.codes.iter().any(|c| *c != Some(0)) {
        bail!("ranks ended with exit codes {:?}", report.codes);
    }
    Ok(Some(()))
}

/// Arguments of `bkd train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    run: RunArgs,
}

/// Arguments of `bkd distill`.
#[derive(clap::Args, Debug)]
pub struct DistillArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The teacher's weights (safetensors, PyTorch keys; `bkd train` writes
    /// `RUN/model.safetensors`).
    #[arg(long)]
    teacher: Option<PathBuf>,
    /// Settings of the main job (used only when no other argument is given).
    #[command(flatten)]
    main: crate::main_job::Args,
}

fn print_summary(s: &Summary) {
    println!(
        "{}: {} steps, {} epochs{}; loss {} -> {}; best val_loss {}; {} skipped steps; weights -> {}",
        s.variant,
        s.steps,
        s.epochs,
        if s.finished { "" } else { " (stopped early)" },
        s.first_loss.map_or("-".into(), |v| format!("{v:.4}")),
        s.last_loss.map_or("-".into(), |v| format!("{v:.4}")),
        s.best_val_loss.map_or("-".into(), |v| format!("{v:.4}")),
        s.skipped_steps,
        s.model.display()
    );
}

fn run(a: &RunArgs, teacher: Option<PathBuf>, command: &str) -> Result<Option<Summary>> {
    if launch_ranks(a)?.is_some() {
        return Ok(None);
    }
    let env = bkd_dist::DistEnv::from_env()?;
    let world = env.as_ref().map_or(1, |e| e.world_size);
    let local = env.as_ref().map_or(0, |e| e.local_rank);
    if a.threads > 0 {
        tch::set_num_threads(a.threads);
    } else if world > 1 {
        // Ranks on one machine share its cores.
        let local_world = std::env::var("LOCAL_WORLD_SIZE")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .unwrap_or(world)
            .max(1);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        tch::set_num_threads((cores / local_world).max(1) as i32);
    }
    let mut device = crate::device::parse_device(&a.device)?;
    if world > 1
        && device == tch::Device::Cuda(0)
        && !a.device.trim().eq_ignore_ascii_case("cuda:0")
    {
        // `cuda` / `auto` in a job: one GPU per local rank.
        device = tch::Device::Cuda(local);
    }
    let backend = match (a.dist_backend.as_str(), device) {
        ("nccl", tch::Device::Cuda(d)) => bkd_dist::Backend::Nccl(d),
        ("nccl", _) => bail!("--dist-backend nccl needs --device cuda (NCCL moves CUDA tensors)"),
        ("auto", tch::Device::Cuda(d)) if bkd_dist::has_nccl() => bkd_dist::Backend::Nccl(d),
        _ => bkd_dist::Backend::Gloo,
    };
    let dist = Dist::from_env_with(std::time::Duration::from_secs(a.dist_timeout), backend)?;
    let rank = dist.rank();
    let out = a.out.clone().context("--out RUN is required")?;
    let data = match &a.data {
        Some(d) => d.clone(),
        None if a.resume => {
            // The run folder records its data root.
            let run: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(out.join(files::RUN))
                    .with_context(|| format!("reading {}", out.join(files::RUN).display()))?,
            )?;
            PathBuf::from(run["data"].as_str().context("run.json has no data root")?)
        }
        None => bail!("--data ROOT is required"),
    };
    let teacher = match teacher {
        Some(t) => Some(t),
        None if a.resume => std::fs::read_to_string(out.join(files::RUN))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["teacher"].as_str().map(PathBuf::from)),
        None => None,
    };
    let opts = RunOptions {
        data,
        out,
        teacher,
        device,
        progress: true,
        stop_after: a.stop_after,
        inject_nan_at: Vec::new(),
    };
    let summary = if a.resume {
        if a.config.is_some() || !a.set.is_empty() {
            bail!("--resume continues with RUN/config.toml; drop --config and --set");
        }
        stopped(resume_dist(&opts, &dist), command)?
    } else {
        let path = a
            .config
            .as_ref()
            .with_context(|| format!("bkd {command} needs --config FILE"))?;
        let cfg = RunConfig::load(path, &a.set)?;
        if command == "train" && cfg.variant.spec().distill {
            bail!(
                "{}: variant {} distils; use bkd distill --teacher W",
                path.display(),
                cfg.variant
            );
        }
        stopped(train_dist(&cfg, &opts, &dist), command)?
    }
    .with_context(|| rank_of(rank, world))?;
    if rank == 0 {
        print_summary(&summary);
    }
    Ok(Some(summary))
}

/// A run stopped by a signal (`bkd_distill::Error::Stopped`, after its
/// checkpoint): says where it stopped and how to continue, and exits with
/// 128 + the signal, as a shell reports a process killed by it; other
/// results pass through.
fn stopped(r: bkd_distill::Result<Summary>, command: &str) -> Result<bkd_distill::Result<Summary>> {
    if let Err(bkd_distill::Error::Stopped { signal, step, out }) = &r {
        eprintln!(
            "stopped at step {step} by {signal}; continue with bkd {command} --resume --out {}",
            out.display()
        );
        std::process::exit(signal.exit_code());
    }
    Ok(r)
}

fn rank_of(rank: usize, world: usize) -> String {
    if world > 1 {
        format!("rank {rank} of {world}")
    } else {
        "training".into()
    }
}

/// Runs `bkd train`.
pub fn run_train(a: TrainArgs) -> Result<()> {
    run(&a.run, None, "train").map(|_| ())
}

/// Runs `bkd distill` (the main job when no run argument is given).
pub fn run_distill(a: DistillArgs) -> Result<()> {
    let r = &a.run;
    let bare = r.config.is_none()
        && r.data.is_none()
        && r.out.is_none()
        && !r.resume
        && r.set.is_empty()
        && a.teacher.is_none();
    if bare && r.nproc <= 1 {
        return crate::main_job::run(&a.main, &r.device, r.threads);
    }
    run(r, a.teacher.clone(), "distill").map(|_| ())
}
