//! Cost: batch-1 latency of a forward pass, fp32 and bf16, through a
//! pluggable [`InferencePath`] (the plain model here; a faster path, e.g.
//! BatchNorm folded into the convolutions and channels-last weights, plugs
//! in by implementing the trait).
//!
//! Each measurement runs `warmup` untimed forwards, then `iters` timed
//! ones, each timed alone (`std::time::Instant`; on CUDA the device is
//! synchronised after every forward so the time is the kernel time, not the
//! launch). Reported: median, p90 (nearest rank: the ⌈0.9·n⌉-th smallest),
//! mean and minimum, in milliseconds.
//!
//! bf16: tch's autocast has no CPU path, so a *copy* of the model's
//! variables is converted to bf16 and fed bf16 inputs (every op then runs
//! in bf16, a little stricter than autocast, which keeps some ops in fp32).
//! When the device cannot run the model in bf16 (an op without a bf16
//! kernel), the bf16 entry is `null` with the reason.

use std::panic::AssertUnwindSafe;
use std::time::Instant;

use bkd_tcp::TcpConfig;
use bkd_tcp::input::STATE_DIM;
use bkd_tcp::weights::TcpModel;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::{Error, Result};
use bkd_distill::json_f64;

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LatencySpec {
    /// Timed forwards (≥ 1).
    pub iters: usize,
    /// Untimed forwards first.
    pub warmup: usize,
    /// Also measure bf16.
    pub bf16: bool,
}

impl Default for LatencySpec {
    /// 50 timed forwards after 10 warm-up ones, bf16 too.
    fn default() -> Self {
        LatencySpec {
            iters: 50,
            warmup: 10,
            bf16: true,
        }
    }
}

/// Timings of one precision, milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    /// Timed forwards.
    pub iters: usize,
    /// Median.
    #[serde(with = "json_f64")]
    pub median_ms: f64,
    /// 90th percentile (nearest rank).
    #[serde(with = "json_f64")]
    pub p90_ms: f64,
    /// Mean.
    #[serde(with = "json_f64")]
    pub mean_ms: f64,
    /// Fastest.
    #[serde(with = "json_f64")]
    pub min_ms: f64,
}

impl LatencyStats {
    /// Statistics of per-forward times in milliseconds (non-empty).
    pub fn from_times(times_ms: &[f64]) -> Result<Self> {
        if times_ms.is_empty() {
            return Err(Error::config("latency.iters", "must be >= 1"));
        }
        let mut t = times_ms.to_vec();
        t.sort_by(f64::total_cmp);
        let n = t.len();
        let rank = |p: f64| t[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        let median = if n % 2 == 1 {
            t[n / 2]
        } else {
            0.5 * (t[n / 2 - 1] + t[n / 2])
        };
        Ok(LatencyStats {
            iters: n,
            median_ms: median,
            p90_ms: rank(0.9),
            mean_ms: t.iter().sum::<f64>() / n as f64,
            min_ms: t[0],
        })
    }
}

/// The latency report (`eval.json`'s `latency`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    /// The inference path's name.
    pub path: String,
    /// The device, as `tch` names it.
    pub device: String,
    /// libtorch's intra-op threads at measurement.
    pub threads: i32,
    /// Warm-up forwards.
    pub warmup: usize,
    /// fp32.
    pub fp32: LatencyStats,
    /// bf16 (`None` when not asked or not usable; see `bf16_unavailable`).
    pub bf16: Option<LatencyStats>,
    /// Why bf16 was not measured, if it was not.
    pub bf16_unavailable: Option<String>,
}

impl LatencyReport {
    /// e.g. `fp32 median 3.10 ms (p90 3.40), bf16 median 2.0 ms (p90 2.2) [plain, Cpu]`.
    pub fn one_line(&self) -> String {
        let b = match (&self.bf16, &self.bf16_unavailable) {
            (Some(s), _) => format!("bf16 median {:.2} ms (p90 {:.2})", s.median_ms, s.p90_ms),
            (None, Some(r)) => format!("bf16 n/a ({r})"),
            (None, None) => "bf16 not measured".into(),
        };
        format!(
            "fp32 median {:.2} ms (p90 {:.2}), {b} [{}, {}]",
            self.fp32.median_ms, self.fp32.p90_ms, self.path, self.device
        )
    }
}

/// One forward, ready to be timed.
pub type Forward<'a> = Box<dyn FnMut() -> Result<()> + 'a>;

/// A way to run a model's batch-1 forward pass, for latency.
pub trait InferencePath {
    /// A short name for reports (e.g. `plain`).
    fn name(&self) -> String;
    /// A batch-1 forward of `model` (architecture `cfg`) on `device` at
    /// `kind` (`Kind::Float` or `Kind::BFloat16`), its inputs prepared
    /// once; `Err(reason)` when this path cannot run at that precision on
    /// the device (reported, not fatal).
    fn prepare<'a>(
        &self,
        model: &'a TcpModel,
        cfg: &TcpConfig,
        kind: Kind,
        device: Device,
    ) -> std::result::Result<Forward<'a>, String>;
}

/// The plain model: `Tcp::forward_t` in eval mode under `no_grad`, bf16
/// on a converted copy of the variables.
#[derive(Debug, Clone, Copy, Default)]
pub struct PlainPath;

/// Batch-1 inputs of `cfg`'s size (seeded, so every path sees the same):
/// image 1×3×H×W, state 1×9, target point 1×2.
pub fn inputs(cfg: &TcpConfig, kind: Kind, device: Device) -> [Tensor; 3] {
    let g = Tensor::randn(
        [1, 3, cfg.image_height, cfg.image_width],
        (Kind::Float, Device::Cpu),
    );
    let state = Tensor::from_slice(&[0.3f32, 10.0, 0.5, 0., 0., 0., 1., 0., 0.])
        .view([1, STATE_DIM as i64]);
    let tp = Tensor::from_slice(&[10.0f32, 0.5]).view([1, 2]);
    [g, state, tp].map(|t| t.to_kind(kind).to_device(device))
}

fn panic_text(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "forward failed".into())
        .lines()
        .next()
        .unwrap_or_default()
        .to_string()
}

impl InferencePath for PlainPath {
    fn name(&self) -> String {
        "plain".into()
    }

    fn prepare<'a>(
        &self,
        model: &'a TcpModel,
        cfg: &TcpConfig,
        kind: Kind,
        device: Device,
    ) -> std::result::Result<Forward<'a>, String> {
        let [img, state, tp] = inputs(cfg, kind, device);
        if kind == Kind::Float {
            return Ok(Box::new(move || {
                tch::no_grad(|| model.model.forward_t(&img, &state, &tp, false));
                Ok(())
            }));
        }
        let mut copy = TcpModel::new(cfg, device).map_err(|e| e.to_string())?;
        copy.vs.copy(&model.vs).map_err(|e| e.to_string())?;
        copy.vs.set_kind(kind);
        // One trial forward: a missing kernel is a reason, not a crash.
        let trial = std::panic::catch_unwind(AssertUnwindSafe(|| {
            tch::no_grad(|| copy.model.forward_t(&img, &state, &tp, false))
        }));
        match trial {
            Err(p) => Err(format!("{kind:?} forward on {device:?}: {}", panic_text(p))),
            Ok(out) if out.pred_wp.kind() != kind => Err(format!(
                "{kind:?} forward on {device:?} returned {:?}",
                out.pred_wp.kind()
            )),
            Ok(_) => Ok(Box::new(move || {
                tch::no_grad(|| copy.model.forward_t(&img, &state, &tp, false));
                Ok(())
            })),
        }
    }
}

/// What the closed loop runs (`TcpPolicy`'s default): bkd-tcp's
/// inference path, BatchNorm folded into the convolutions, weights
/// converted once at the measured precision to oneDNN's blocked layout on
/// a CPU (`folded-fp32-mkldnn`, `folded-bf16-mkldnn`) or channels-last on
/// CUDA (`folded-*-cl`), and only the driving outputs
/// (`InferenceModel::drive`: waypoints and the current action).
#[derive(Debug, Clone, Copy, Default)]
pub struct FoldedPath;

impl InferencePath for FoldedPath {
    fn name(&self) -> String {
        "folded-drive (oneDNN layout on CPU, channels-last on CUDA)".into()
    }

    fn prepare<'a>(
        &self,
        model: &'a TcpModel,
        cfg: &TcpConfig,
        kind: Kind,
        device: Device,
    ) -> std::result::Result<Forward<'a>, String> {
        use bkd_tcp::infer::{InferOptions, InferenceModel, Layout, Precision};
        let precision = match kind {
            Kind::Float => Precision::Float,
            Kind::BFloat16 => Precision::BFloat16,
            k => return Err(format!("no folded path at {k:?}")),
        };
        let layout = if device.is_cuda() {
            Layout::ChannelsLast
        } else {
            Layout::Mkldnn
        };
        let opts = InferOptions {
            precision,
            layout,
            device,
        };
        let m = InferenceModel::new(model, opts).map_err(|e| e.to_string())?;
        // fp32 inputs: the path converts the image once per call itself.
        let [img, state, tp] = inputs(cfg, Kind::Float, device);
        m.drive(&img, &state, &tp).map_err(|e| e.to_string())?;
        Ok(Box::new(move || {
            m.drive(&img, &state, &tp)?;
            Ok(())
        }))
    }
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// Times `forward`: `warmup` untimed calls, then `iters` timed ones.
pub fn time_forward(
    forward: &mut dyn FnMut() -> Result<()>,
    warmup: usize,
    iters: usize,
    device: Device,
) -> Result<LatencyStats> {
    for _ in 0..warmup {
        forward()?;
    }
    sync(device);
    let mut times = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t0 = Instant::now();
        forward()?;
        sync(device);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    LatencyStats::from_times(&times)
}

/// Measures `model` through `path`: fp32 (must work), and bf16 when asked
/// (`null` with the reason when the path cannot run it).
pub fn measure(
    path: &dyn InferencePath,
    model: &TcpModel,
    cfg: &TcpConfig,
    spec: &LatencySpec,
    device: Device,
) -> Result<LatencyReport> {
    if spec.iters == 0 {
        return Err(Error::config("latency.iters", "must be >= 1"));
    }
    let mut f = path
        .prepare(model, cfg, Kind::Float, device)
        .map_err(|r| Error::config("latency", format!("fp32 forward: {r}")))?;
    let fp32 = time_forward(&mut f, spec.warmup, spec.iters, device)?;
    drop(f);
    let (bf16, bf16_unavailable) = if spec.bf16 {
        match path.prepare(model, cfg, Kind::BFloat16, device) {
            Ok(mut f) => (
                Some(time_forward(&mut f, spec.warmup, spec.iters, device)?),
                None,
            ),
            Err(r) => (None, Some(reason(&r))),
        }
    } else {
        (None, Some("not asked".into()))
    };
    Ok(LatencyReport {
        path: path.name(),
        device: format!("{device:?}"),
        threads: tch::get_num_threads(),
        warmup: spec.warmup,
        fp32,
        bf16,
        bf16_unavailable,
    })
}

/// The first line of an error text: libtorch's messages go on with the C++
/// backtrace ("Exception raised from … frame #0: …"), which no report needs.
fn reason(e: &str) -> String {
    e.lines().next().unwrap_or("").trim().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_libtorch_reason_keeps_its_message_not_its_backtrace() {
        let e = "libtorch: Internal torch error: bf16 path needs avx512bw\nException raised from x at y.cpp:1\nframe #0: c10::Error::Error";
        assert_eq!(
            reason(e),
            "libtorch: Internal torch error: bf16 path needs avx512bw"
        );
        assert_eq!(reason("no bf16 here"), "no bf16 here");
    }

    #[test]
    fn stats_are_nearest_rank() {
        let t: Vec<f64> = (1..=10).map(|x| x as f64).rev().collect();
        let s = LatencyStats::from_times(&t).unwrap();
        assert_eq!((s.median_ms, s.p90_ms, s.min_ms), (5.5, 9.0, 1.0));
        assert_eq!(s.mean_ms, 5.5);
        let s = LatencyStats::from_times(&[2.0, 1.0, 3.0]).unwrap();
        assert_eq!((s.median_ms, s.p90_ms), (2.0, 3.0));
        assert!(LatencyStats::from_times(&[]).is_err());
    }

    /// A path with no bf16, to check that plumbing.
    struct NoBf16;
    impl InferencePath for NoBf16 {
        fn name(&self) -> String {
            "no-bf16".into()
        }
        fn prepare<'a>(
            &self,
            _m: &'a TcpModel,
            _c: &TcpConfig,
            kind: Kind,
            _d: Device,
        ) -> std::result::Result<Forward<'a>, String> {
            if kind == Kind::BFloat16 {
                return Err("no bf16 here".into());
            }
            Ok(Box::new(|| Ok(())))
        }
    }

    #[test]
    fn plain_path_fp32_and_bf16_on_cpu() {
        let cfg = bkd_tcp::Preset::Tcp5m.config().with_input(64, 96);
        let m = TcpModel::new(&cfg, Device::Cpu).unwrap();
        let spec = LatencySpec {
            iters: 2,
            warmup: 1,
            bf16: true,
        };
        let r = measure(&PlainPath, &m, &cfg, &spec, Device::Cpu).unwrap();
        assert_eq!(r.fp32.iters, 2);
        assert!(r.fp32.median_ms > 0.0);
        // bf16 either ran or says why not; never both, never neither.
        assert_eq!(r.bf16.is_some(), r.bf16_unavailable.is_none(), "{r:?}");
        let r = measure(&FoldedPath, &m, &cfg, &spec, Device::Cpu).unwrap();
        assert!(r.path.starts_with("folded"), "{r:?}");
        assert!(r.fp32.median_ms > 0.0, "{r:?}");
        // bf16 oneDNN needs AVX-512 BW/VL/DQ (or AVX-NE-CONVERT) on a CPU:
        // on other CPUs the report says why instead.
        assert_eq!(r.bf16.is_some(), r.bf16_unavailable.is_none(), "{r:?}");
        let r = measure(&NoBf16, &m, &cfg, &spec, Device::Cpu).unwrap();
        assert_eq!(r.path, "no-bf16");
        assert_eq!(r.bf16_unavailable.as_deref(), Some("no bf16 here"));
        assert!(r.one_line().contains("no bf16 here"));
    }
}
