//! `bkd bench ...`: benchmark commands. Timings are printed and written as
//! JSON; tests never assert a timing.

use anyhow::Result;

/// Arguments of `bkd bench`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand, Debug)]
enum What {
    /// TCP presets: inference latency and train-step time, fp32 and bf16.
    Models(crate::bench_models::Args),
    /// Sample building: samples/s per core for the exact and fast paths.
    Data(crate::bench_data::Args),
    /// KD modules' forward+backward cost against a student train step.
    Kd(crate::bench_kd::Args),
    /// Simulator + camera rendering frames per second per core.
    Sim(crate::bench_sim::Args),
    /// Full training steps per preset against PyTorch eager, and a
    /// distillation step against a plain student step.
    Train(crate::bench_train::Args),
}

/// Runs `bkd bench`.
pub fn run(a: Args) -> Result<()> {
    match a.what {
        What::Models(a) => crate::bench_models::run(a),
        What::Data(a) => crate::bench_data::run(a),
        What::Kd(a) => crate::bench_kd::run(a),
        What::Sim(a) => crate::bench_sim::run(a),
        What::Train(a) => crate::bench_train::run(a),
    }
}
