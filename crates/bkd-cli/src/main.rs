//! `bkd`: the command-line front of bucketkd-rs.
//!
//! One subcommand per job; every library concern lives in the `bkd-*`
//! crates, this binary only parses arguments, picks the device and prints
//! reports.

mod bench;
mod bench_data;
mod bench_kd;
mod bench_models;
mod bench_sim;
mod bench_timing;
mod bench_train;
mod data;
mod demo;
mod device;
mod env;
mod eval;
mod experiment;
mod export;
mod main_job;
mod models;
mod predict;
mod python;
mod sim;
mod train;

use clap::{Parser, Subcommand};

/// TCP driving planners on Bench2Drive-format data: the model zoo, the data
/// reader, training and distillation, the synthetic world with closed-loop
/// scoring, and benchmarks.
#[derive(Parser, Debug)]
#[command(name = "bkd", version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Print libtorch, devices, threads and CPU features (for bug reports).
    Env(env::Args),
    /// List the TCP model zoo presets (parameter counts from built models).
    Models(models::Args),
    /// Eval-mode TCP forward on tensors from a safetensors file (parity checks).
    Predict(predict::Args),
    /// Evaluate a trained model (open loop, closed loop, cost); `eval compare` tabulates several.
    Eval(Box<eval::Args>),
    /// Export weights for PyTorch and a Bench2Drive agent (safetensors, TorchScript, config.json).
    Export(export::Args),
    /// Bench2Drive-format data: index, dump and show samples.
    Data(data::Args),
    /// The synthetic world: generate clips, evaluate planners closed loop.
    Sim(sim::Args),
    /// Benchmarks (models, data, KD modules, simulator).
    Bench(bench::Args),
    /// End-to-end demo on the synthetic world: record, read, forward, evaluate.
    Demo(demo::Args),
    /// Train a TCP on expert labels (variant none; the teacher too).
    Train(train::TrainArgs),
    /// Distil a student from a teacher (any variant); with no arguments,
    /// the main job: synthetic data, teacher, bucketkd vs none, comparison.
    Distill(train::DistillArgs),
    /// The paper's comparison and ablation: data, teacher, students × variants × seeds, evaluation, results.md (resumable).
    Experiment(experiment::Args),
}

/// Exit status of a process whose standard output was closed under it, as
/// a shell reports a process killed by SIGPIPE (128 + 13).
const BROKEN_PIPE_EXIT: i32 = 141;

/// Rust ignores SIGPIPE, so `println!` into a closed pipe (`bkd … | head`)
/// panics with "failed printing to stdout: Broken pipe". This hook turns
/// that one panic into a quiet exit with [`BROKEN_PIPE_EXIT`]; any other
/// panic goes to the default hook. (Work already written stays: checkpoints
/// and result files are written atomically, and a run resumes.)
fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to std") && msg.contains("Broken pipe") {
            std::process::exit(BROKEN_PIPE_EXIT);
        }
        default(info)
    }));
}

fn main() -> anyhow::Result<()> {
    quiet_broken_pipe();
    let cli = Cli::parse();
    // Long jobs stop at their next safe point on SIGTERM / SIGINT / SIGUSR1
    // (a second signal exits at once; docs/training.md, "Stopping and
    // resuming on a cluster").
    if matches!(
        cli.cmd,
        Cmd::Train(_) | Cmd::Distill(_) | Cmd::Experiment(_) | Cmd::Eval(_) | Cmd::Sim(_)
    ) {
        bkd_core::stop::install()?;
    }
    let r = match cli.cmd {
        Cmd::Env(a) => env::run(a),
        Cmd::Models(a) => models::run(a),
        Cmd::Predict(a) => predict::run(a),
        Cmd::Eval(a) => eval::run(*a),
        Cmd::Export(a) => export::run(a),
        Cmd::Data(a) => data::run(a),
        Cmd::Sim(a) => sim::run(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Demo(a) => demo::run(a),
        Cmd::Train(a) => train::run_train(a),
        Cmd::Distill(a) => train::run_distill(a),
        Cmd::Experiment(a) => experiment::run(a),
    };
    // A stop on a signal that reached here (the main job, say): its
    // message, and 128 + the signal as the exit status.
    if let Err(e) = &r
        && let Some(sig) = stop_signal(e)
    {
        eprintln!("{e:#}");
        std::process::exit(sig.exit_code());
    }
    r
}

/// The stop signal behind an error, if it is a stop (`bkd_core::stop`).
fn stop_signal(e: &anyhow::Error) -> Option<bkd_core::stop::Signal> {
    e.chain().find_map(|c| {
        c.downcast_ref::<bkd_distill::Error>()
            .and_then(bkd_distill::Error::stop_signal)
            .or_else(|| {
                c.downcast_ref::<bkd_eval::Error>()
                    .and_then(bkd_eval::Error::stop_signal)
            })
            .or_else(|| {
                c.downcast_ref::<bkd_experiment::ExperimentError>()
                    .and_then(|x| x.stop_signal())
            })
            .or_else(|| match c.downcast_ref::<bkd_sim::SimError>() {
                Some(bkd_sim::SimError::Stopped { signal, .. }) => Some(*signal),
                _ => None,
            })
    })
}
