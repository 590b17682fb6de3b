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
    Ok(median(&ts))
}

/// The median of `v` (the mean of the two middle values for an even
/// count; NaN for none).
pub fn median(v: &[f64]) -> f64 {
    let mut ts = v.to_vec();
    ts.sort_by(|a, b| a.total_cmp(b));
    let n = ts.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => ts[n / 2],
        _ => 0.5 * (ts[n / 2 - 1] + ts[n / 2]),
    }
}

/// Interleaved timing: after `warmup` untimed rounds, each of `iters`
/// rounds (at least one) runs every function of `fs` once, in order, and
/// times it, synchronising `device` around each run. Returns each
/// function's times in milliseconds, in round order, so that a ratio can be
/// taken round by round ([`median_ratio`]): a machine whose speed drifts
/// over a run moves both sides of a round alike.
pub fn interleaved_ms(
    device: Device,
    iters: usize,
    warmup: usize,
    fs: &mut [&mut dyn FnMut() -> Result<()>],
) -> Result<Vec<Vec<f64>>> {
    for _ in 0..warmup {
        for f in fs.iter_mut() {
            f()?;
        }
    }
    sync(device);
    let mut ts = vec![Vec::with_capacity(iters.max(1)); fs.len()];
    for _ in 0..iters.max(1) {
        for (f, t) in fs.iter_mut().zip(ts.iter_mut()) {
            let start = Instant::now();
            f()?;
            sync(device);
            t.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(ts)
}

/// The median over rounds of `a[k] / b[k]` (the shorter length).
pub fn median_ratio(a: &[f64], b: &[f64]) -> f64 {
    let r: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
    median(&r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaved_rounds_time_each_function_once_a_round() {
        let (mut a, mut b) = (0, 0);
        let ts = interleaved_ms(
            Device::Cpu,
            3,
            2,
            &mut [
                &mut || {
                    a += 1;
                    Ok(())
                },
                &mut || {
                    b += 1;
                    std::thread::sleep(std::time::Duration::from_millis(2));
                    Ok(())
                },
            ],
        )
        .unwrap();
        assert_eq!((a, b), (5, 5), "2 warm-up rounds and 3 timed");
        assert_eq!((ts[0].len(), ts[1].len()), (3, 3));
        assert!(ts[1].iter().all(|&t| t >= 2.0), "{ts:?}");
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
        assert_eq!(median_ratio(&[2.0, 9.0, 4.0], &[1.0, 3.0, 4.0]), 2.0);
    }
}
