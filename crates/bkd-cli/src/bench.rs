//! `bkd bench ...`: benchmark commands. Timings are printed and written as
//! JSON; tests never assert a timing.

use anyhow::Result;
use std::time::Instant;
use tch::Device;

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

/// Waits for queued CUDA work on `device` (a no-op on the CPU), so that a
/// timer around GPU work measures the work and not its launch.
pub fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// Median wall time of `f` in milliseconds over `iters` timed runs (at
/// least one) after `warmup` untimed ones, synchronising `device` around
/// each run.
pub fn median_ms(
    device: Device,
    iters: usize,
    warmup: usize,
    mut f: impl FnMut() -> Result<()>,
) -> Result<f64> {
    for _ in 0..warmup {
        f()?;
    }
    sync(device);
    let mut ts = Vec::with_capacity(iters.max(1));
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        f()?;
        sync(device);
        ts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ts.sort_by(|a, b| a.total_cmp(b));
    let n = ts.len();
    Ok(if n % 2 == 1 {
        ts[n / 2]
    } else {
        0.5 * (ts[n / 2 - 1] + ts[n / 2])
    })
}
