//! The timers every `bkd bench` command uses (the medians of several runs
//! after warm-up, with the device synchronised around each run); the
//! commands themselves are `bench_*.rs`, dispatched by `bench.rs`.

use anyhow::Result;
use std::time::Instant;
use tch::Device;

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
