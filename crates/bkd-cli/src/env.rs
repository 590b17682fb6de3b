//! `bkd env`: what this binary runs on, for bug reports.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Arguments of `bkd env`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Also run a small forward/backward pass on every device seen.
    #[arg(long)]
    pub check: bool,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The facts `bkd env` reports.
#[derive(Debug, serde::Serialize)]
pub struct EnvReport {
    /// `bkd` version.
    pub bkd_version: String,
    /// libtorch version read from the loaded library's folder.
    pub libtorch_version: String,
    /// Folder of the libtorch that is actually loaded.
    pub libtorch_lib: String,
    /// Whether the loaded libtorch is a CUDA build (libtorch_cuda.so beside it).
    pub cuda_build: bool,
    /// Number of CUDA devices seen.
    pub cuda_devices: i64,
    /// cuDNN available and its version (0 when absent).
    pub cudnn: Option<i64>,
    /// c10d backends this build of bkd-dist has (`gloo`, and `nccl` when it
    /// was built with the CUDA and NCCL headers).
    pub c10d_backends: Vec<String>,
    /// Intra-op threads.
    pub threads: i32,
    /// MKL / oneDNN / OpenMP present in this libtorch.
    pub mkl: bool,
    /// oneDNN (MKL-DNN) present.
    pub mkldnn: bool,
    /// OpenMP present.
    pub openmp: bool,
    /// CPU model name.
    pub cpu: String,
    /// AVX-512 foundation instructions.
    pub avx512f: bool,
    /// AVX-512 BF16.
    pub avx512_bf16: bool,
    /// AMX with BF16 tiles.
    pub amx_bf16: bool,
}

/// Gathers the report.
pub fn report() -> EnvReport {
    let lib = loaded_libtorch_dir();
    // Touch CUDA first so that its lazy initialisation has run before we ask.
    let cuda_devices = tch::Cuda::device_count();
    let libtorch_version = lib
        .as_deref()
        .and_then(|l| l.parent())
        .and_then(read_libtorch_version)
        .unwrap_or_else(|| "unknown".into());
    let (cpu, flags) = cpu_info();
    EnvReport {
        bkd_version: env!("CARGO_PKG_VERSION").to_string(),
        libtorch_version,
        libtorch_lib: lib
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "unknown".into()),
        cuda_build: lib
            .as_deref()
            .is_some_and(|l| l.join("libtorch_cuda.so").exists()),
        cuda_devices,
        cudnn: tch::Cuda::cudnn_is_available().then(tch::utils::version_cudnn),
        c10d_backends: std::iter::once("gloo")
            .chain(bkd_dist::has_nccl().then_some("nccl"))
            .map(String::from)
            .collect(),
        threads: tch::get_num_threads(),
        mkl: tch::utils::has_mkl(),
        mkldnn: tch::utils::has_mkldnn(),
        openmp: tch::utils::has_openmp(),
        cpu,
        avx512f: flags.iter().any(|f| f == "avx512f"),
        avx512_bf16: flags.iter().any(|f| f == "avx512_bf16"),
        amx_bf16: flags.iter().any(|f| f == "amx_bf16"),
    }
}

/// Runs `bkd env`.
pub fn run(a: Args) -> Result<()> {
    let r = report();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("bkd {}", r.bkd_version);
        println!("libtorch {} ({})", r.libtorch_version, r.libtorch_lib);
        println!(
            "devices: cpu{}",
            (0..r.cuda_devices)
                .map(|i| format!(", cuda:{i}"))
                .collect::<String>()
        );
        println!(
            "cuda: build {}, {} device(s), cudnn {}",
            if r.cuda_build { "yes" } else { "no" },
            r.cuda_devices,
            r.cudnn.map_or("absent".to_string(), |v| v.to_string())
        );
        println!("c10d: {}", r.c10d_backends.join(", "));
        println!(
            "threads: {} (mkl {}, onednn {}, openmp {})",
            r.threads, r.mkl, r.mkldnn, r.openmp
        );
        println!(
            "cpu: {} (avx512f {}, avx512_bf16 {}, amx_bf16 {})",
            r.cpu, r.avx512f, r.avx512_bf16, r.amx_bf16
        );
    }
    if a.check {
        let mut devices = vec![tch::Device::Cpu];
        devices.extend((0..r.cuda_devices.max(0) as usize).map(tch::Device::Cuda));
        for d in devices {
            let (ok, msg) = forward_backward_check(d)?;
            println!("check {d:?}: {} ({msg})", if ok { "ok" } else { "FAILED" });
            anyhow::ensure!(ok, "forward/backward check failed on {d:?}: {msg}");
        }
        let mut backends = vec![bkd_dist::Backend::Gloo];
        if bkd_dist::has_nccl() {
            backends.extend((0..r.cuda_devices.max(0) as usize).map(bkd_dist::Backend::Nccl));
        }
        for b in backends {
            let msg = one_rank_group_check(b)?;
            println!("check c10d {b:?}: ok ({msg})");
        }
    }
    Ok(())
}

/// A one-rank c10d group of `backend` on loopback: its all-reduce and
/// broadcast leave a tensor as it is (one rank), and the barrier returns.
/// The transport is real (the store, the rendezvous, NCCL's communicator on
/// its CUDA device), so a build or driver that cannot run the backend fails
/// here with the backend's own error.
fn one_rank_group_check(backend: bkd_dist::Backend) -> Result<String> {
    use tch::{Kind, Tensor};
    let cfg = bkd_dist::GroupConfig {
        master_addr: "127.0.0.1".into(),
        master_port: bkd_dist::free_port()?,
        rank: 0,
        world_size: 1,
        timeout: std::time::Duration::from_secs(60),
        socket_ifname: None,
        socket_host: Some("127.0.0.1".into()),
        threads: 0,
    };
    let t0 = std::time::Instant::now();
    let group = match backend {
        bkd_dist::Backend::Gloo => bkd_dist::ProcessGroup::new_gloo(&cfg),
        bkd_dist::Backend::Nccl(d) => bkd_dist::ProcessGroup::new_nccl(&cfg, d),
    }
    .with_context(|| format!("joining a one-rank {backend:?} group"))?;
    let want = Tensor::from_slice(&[1.0f32, -2.0, 3.5]);
    let mut t = want.copy();
    group.all_reduce_sum_(&mut t)?;
    group.broadcast_(&mut t, 0)?;
    group.barrier()?;
    group.shutdown()?;
    anyhow::ensure!(
        t.size() == want.size() && t.kind() == Kind::Float && t.equal(&want),
        "{backend:?}: a one-rank all-reduce and broadcast changed the tensor: {:?} into {:?}",
        Vec::<f32>::try_from(&want).unwrap_or_default(),
        Vec::<f32>::try_from(&t.to_kind(Kind::Float)).unwrap_or_default()
    );
    Ok(format!(
        "one rank: all-reduce, broadcast, barrier in {:.2} s",
        t0.elapsed().as_secs_f64()
    ))
}

/// A conv + linear forward and backward on `d`, compared against the CPU.
fn forward_backward_check(d: tch::Device) -> Result<(bool, String)> {
    use tch::{Kind, Tensor};
    tch::manual_seed(0);
    let x = Tensor::randn([2, 3, 32, 32], (Kind::Float, tch::Device::Cpu));
    let w = Tensor::randn([8, 3, 3, 3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
    let run = |dev: tch::Device| -> (Tensor, Tensor) {
        let wd = w.to_device(dev).detach().set_requires_grad(true);
        let y = x
            .to_device(dev)
            .conv2d(&wd, None::<Tensor>, [1, 1], [1, 1], [1, 1], 1);
        let loss = y.relu().mean(Kind::Float);
        loss.backward();
        (
            loss.to_device(tch::Device::Cpu),
            wd.grad().to_device(tch::Device::Cpu),
        )
    };
    let (l0, g0) = run(tch::Device::Cpu);
    let (l1, g1) = run(d);
    let dl = (l0 - l1).abs().double_value(&[]);
    let dg = (g0 - g1).abs().max().double_value(&[]);
    Ok((
        dl < 1e-4 && dg < 1e-4,
        format!("|dloss| {dl:.2e}, max|dgrad| {dg:.2e}"),
    ))
}

/// The folder of the libtorch_cpu.so mapped into this process.
fn loaded_libtorch_dir() -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .find(|p| p.ends_with("/libtorch_cpu.so"))
        .and_then(|p| Path::new(p).parent().map(Path::to_path_buf))
        .or_else(|| option_env!("BKD_LIBTORCH_LIB").map(PathBuf::from))
}

/// Reads `build-version` (libtorch zips) or `version.py` (Python wheels).
fn read_libtorch_version(dir: &Path) -> Option<String> {
    if let Ok(s) = std::fs::read_to_string(dir.join("build-version")) {
        return Some(s.trim().to_string());
    }
    let py = std::fs::read_to_string(dir.join("version.py")).ok()?;
    py.lines()
        .find_map(|l| l.strip_prefix("__version__ = "))
        .map(|v| v.trim().trim_matches(|c| c == '\'' || c == '"').to_string())
}

/// CPU model name and feature flags from /proc/cpuinfo.
fn cpu_info() -> (String, Vec<String>) {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let flags = field("flags")
        .map(|f| f.split_whitespace().map(str::to_string).collect())
        .unwrap_or_default();
    (model, flags)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_sees_libtorch_2_11() {
        let r = report();
        assert!(
            r.libtorch_version.starts_with("2.11.0"),
            "loaded libtorch is {} from {}",
            r.libtorch_version,
            r.libtorch_lib
        );
        assert!(r.threads >= 1);
    }

    #[test]
    fn cpu_check_passes() {
        let (ok, msg) = forward_backward_check(tch::Device::Cpu).unwrap();
        assert!(ok, "{msg}");
    }

    #[test]
    fn a_one_rank_gloo_group_runs_its_collectives() {
        let msg = one_rank_group_check(bkd_dist::Backend::Gloo).unwrap();
        assert!(msg.contains("all-reduce, broadcast, barrier"), "{msg}");
    }

    #[test]
    fn a_one_rank_nccl_group_without_its_device_fails_with_an_error() {
        // No CUDA device here (or one without NCCL in this build): an
        // error naming the group, never an abort.
        if tch::Cuda::device_count() > 0 && bkd_dist::has_nccl() {
            one_rank_group_check(bkd_dist::Backend::Nccl(0)).unwrap();
        } else {
            let e = one_rank_group_check(bkd_dist::Backend::Nccl(0)).unwrap_err();
            assert!(format!("{e:#}").contains("one-rank Nccl(0) group"), "{e:#}");
        }
    }
}
