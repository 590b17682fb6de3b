//! Two Gloo ranks over localhost: the collectives' values, and a rank that
//! dies making the other fail within the timeout instead of hanging.
//!
//! The test process re-runs its own binary as the ranks (through
//! `bkd_dist::launch`, with `BKD_DIST_TEST_ROLE` naming the worker); the
//! `worker_*` tests do nothing unless started that way.

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use bkd_dist::{DistEnv, GroupConfig, ProcessGroup, free_port, launch};
use tch::{Kind, Tensor};

const ROLE: &str = "BKD_DIST_TEST_ROLE";
const OUT: &str = "BKD_DIST_TEST_OUT";

fn run_ranks(worker: &str, timeout_s: u64) -> (bkd_dist::LaunchReport, PathBuf, Duration) {
    let dir = tempfile::tempdir().unwrap().keep();
    let exe = std::env::current_exe().unwrap();
    let args: Vec<OsString> = ["--exact", worker, "--nocapture", "--test-threads=1"]
        .iter()
        .map(OsString::from)
        .collect();
    let env = vec![
        (ROLE.to_string(), worker.to_string()),
        (OUT.to_string(), dir.display().to_string()),
        ("BKD_DIST_TEST_TIMEOUT_S".to_string(), timeout_s.to_string()),
    ];
    let t0 = Instant::now();
    let report = launch(
        &exe,
        &args,
        2,
        free_port().unwrap(),
        &env,
        Duration::from_secs(120),
    )
    .unwrap();
    (report, dir, t0.elapsed())
}

fn my_role() -> Option<(DistEnv, ProcessGroup, PathBuf)> {
    let role = std::env::var(ROLE).ok()?;
    let _ = role;
    let env = DistEnv::from_env()
        .unwrap()
        .expect("launched without WORLD_SIZE");
    let timeout: u64 = std::env::var("BKD_DIST_TEST_TIMEOUT_S")
        .unwrap()
        .parse()
        .unwrap();
    let pg =
        ProcessGroup::new_gloo(&GroupConfig::from_env(&env, Duration::from_secs(timeout))).unwrap();
    Some((env, pg, PathBuf::from(std::env::var(OUT).unwrap())))
}

/// Runs `worker` on two ranks; both must exit 0 having written `ok-R`.
fn both_ranks_finish(worker: &str) {
    let (report, dir, _) = run_ranks(worker, 60);
    assert_eq!(report.codes, vec![Some(0), Some(0)], "{report:?}");
    for r in 0..2 {
        assert!(
            dir.join(format!("ok-{r}")).exists(),
            "rank {r} did not finish"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

fn is_role(name: &str) -> bool {
    std::env::var(ROLE).is_ok_and(|r| r == name)
}

#[test]
fn worker_collectives() {
    if !is_role("worker_collectives") {
        return;
    }
    let (env, pg, out) = my_role().unwrap();
    let r = env.rank as f64;
    assert_eq!(pg.world_size(), 2);
    // Sum: rank r holds (r+1)·[1, 2, 3].
    let mut t = Tensor::from_slice(&[1f32, 2., 3.]) * (r + 1.0);
    pg.all_reduce_sum_(&mut t).unwrap();
    assert_eq!(Vec::<f32>::try_from(&t).unwrap(), vec![3., 6., 9.]);
    // Broadcast from rank 0 (rank 1 starts from other values).
    let mut b = Tensor::arange(5, (Kind::Float, tch::Device::Cpu)) + 10.0 * r;
    pg.broadcast_(&mut b, 0).unwrap();
    assert_eq!(Vec::<f32>::try_from(&b).unwrap(), vec![0., 1., 2., 3., 4.]);
    pg.barrier().unwrap();
    // Bucketed mean over tensors of several shapes and two dtypes, with
    // buckets so small that some tensors get their own.
    let ts = [
        Tensor::full([3, 4], r, (Kind::Float, tch::Device::Cpu)),
        Tensor::full([7], 2.0 * r, (Kind::Float, tch::Device::Cpu)),
        Tensor::full([2, 2], 4.0 * r, (Kind::Double, tch::Device::Cpu)),
        Tensor::full([5], 1.0 + r, (Kind::Float, tch::Device::Cpu)),
    ];
    pg.all_reduce_mean_(&ts, 40).unwrap();
    let mean = |t: &Tensor| Vec::<f64>::try_from(&t.to_kind(Kind::Double).reshape([-1])).unwrap();
    assert!(mean(&ts[0]).iter().all(|v| *v == 0.5));
    assert!(mean(&ts[1]).iter().all(|v| *v == 1.0));
    assert!(mean(&ts[2]).iter().all(|v| *v == 2.0));
    assert!(mean(&ts[3]).iter().all(|v| *v == 1.5));
    // Broadcast of a list (rank 0's values everywhere).
    let ws = [
        Tensor::full([6], r, (Kind::Float, tch::Device::Cpu)),
        Tensor::full([2, 3], 3.0 + r, (Kind::Float, tch::Device::Cpu)),
    ];
    pg.broadcast_all_(&ws, 0, 16).unwrap();
    assert!(mean(&ws[0]).iter().all(|v| *v == 0.0));
    assert!(mean(&ws[1]).iter().all(|v| *v == 3.0));
    pg.shutdown().unwrap();
    std::fs::write(out.join(format!("ok-{}", env.rank)), "ok").unwrap();
}

#[test]
fn two_ranks_all_reduce_broadcast_barrier() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    both_ranks_finish("worker_collectives");
}

#[test]
fn worker_dies() {
    if !is_role("worker_dies") {
        return;
    }
    let (env, pg, out) = my_role().unwrap();
    let mut t = Tensor::ones([4], (Kind::Float, tch::Device::Cpu));
    pg.all_reduce_sum_(&mut t).unwrap();
    if env.rank == 1 {
        // Dies without shutting the group down.
        std::process::exit(3);
    }
    let t0 = Instant::now();
    let mut failed = None;
    for _ in 0..100 {
        if let Err(e) = pg.all_reduce_sum_(&mut t) {
            failed = Some(e);
            break;
        }
    }
    let e = failed.expect("collectives kept succeeding with rank 1 gone");
    std::fs::write(
        out.join("rank0-error"),
        format!("{:.3}\n{e}", t0.elapsed().as_secs_f64()),
    )
    .unwrap();
}

#[test]
fn a_dead_rank_makes_the_other_fail_within_the_timeout() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let (report, dir, elapsed) = run_ranks("worker_dies", 10);
    assert_eq!(report.codes[1], Some(3), "{report:?}");
    assert_eq!(
        report.codes[0],
        Some(0),
        "rank 0 did not report the failure: {report:?}"
    );
    let text = std::fs::read_to_string(dir.join("rank0-error")).unwrap();
    let (secs, msg) = text.split_once('\n').unwrap();
    let secs: f64 = secs.parse().unwrap();
    assert!(
        secs <= 10.0 + 5.0,
        "rank 0 failed only after {secs} s: {msg}"
    );
    assert!(elapsed < Duration::from_secs(100), "{elapsed:?}");
    assert!(msg.contains("allreduce"), "{msg}");
    eprintln!("rank 0 saw after {secs} s: {msg}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn worker_stalls() {
    if !is_role("worker_stalls") {
        return;
    }
    let (env, pg, out) = my_role().unwrap();
    if env.rank == 1 {
        // Alive, sockets open, but never joins the collective.
        std::thread::sleep(Duration::from_secs(5));
        return;
    }
    let t0 = Instant::now();
    let mut t = Tensor::ones([4], (Kind::Float, tch::Device::Cpu));
    let e = pg
        .all_reduce_sum_(&mut t)
        .expect_err("all-reduce without rank 1 succeeded");
    std::fs::write(
        out.join("rank0-error"),
        format!("{:.3}\n{e}", t0.elapsed().as_secs_f64()),
    )
    .unwrap();
}

#[test]
fn a_stalled_rank_makes_the_other_time_out() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let (report, dir, _) = run_ranks("worker_stalls", 2);
    assert_eq!(report.codes, vec![Some(0), Some(0)], "{report:?}");
    let text = std::fs::read_to_string(dir.join("rank0-error")).unwrap();
    let (secs, msg) = text.split_once('\n').unwrap();
    let secs: f64 = secs.parse().unwrap();
    assert!(
        (1.5..=5.0).contains(&secs),
        "rank 0 failed after {secs} s (timeout 2 s): {msg}"
    );
    eprintln!("rank 0 saw after {secs} s: {msg}");
    let _ = std::fs::remove_dir_all(dir);
}

/// The whole batch both ranks hold: 6 samples × 3 channels × 2 × 5, rank r
/// takes samples 3r..3r+3; seeded, so both ranks build the same one.
fn sync_bn_batch() -> (Tensor, Tensor, Tensor, Tensor) {
    tch::manual_seed(11);
    let opts = (Kind::Float, tch::Device::Cpu);
    let x = Tensor::randn([6, 3, 2, 5], opts) * 2.0 + 0.5;
    let gamma = Tensor::from_slice(&[0.5f32, 1.5, -1.0]);
    let beta = Tensor::from_slice(&[0.1f32, -0.2, 0.3]);
    // A loss that weights every output differently, so the input gradient
    // is not trivially zero.
    let w = Tensor::randn([6, 3, 2, 5], opts);
    (x, gamma, beta, w)
}

#[test]
fn worker_sync_batch_norm() {
    if !is_role("worker_sync_batch_norm") {
        return;
    }
    let (env, pg, out) = my_role().unwrap();
    let r = env.rank as i64;
    let (x, gamma, beta, w) = sync_bn_batch();
    let opts = (Kind::Float, tch::Device::Cpu);
    // Reference: plain BatchNorm on the whole batch in this process.
    let xr = x.copy().set_requires_grad(true);
    let (gr, br) = (
        gamma.copy().set_requires_grad(true),
        beta.copy().set_requires_grad(true),
    );
    let (rm_ref, rv_ref) = (Tensor::zeros([3], opts), Tensor::ones([3], opts));
    let yr = Tensor::batch_norm(
        &xr,
        Some(&gr),
        Some(&br),
        Some(&rm_ref),
        Some(&rv_ref),
        true,
        0.1,
        1e-5,
        false,
    );
    (&yr * &w).sum(Kind::Float).backward();
    // This rank's half through the synchronised op.
    let xs = x.narrow(0, 3 * r, 3).copy().set_requires_grad(true);
    let (gs, bs) = (
        gamma.copy().set_requires_grad(true),
        beta.copy().set_requires_grad(true),
    );
    let (rm, rv) = (Tensor::zeros([3], opts), Tensor::ones([3], opts));
    let ys = pg
        .sync_batch_norm(&xs, Some(&gs), Some(&bs), Some(&rm), Some(&rv), 0.1, 1e-5)
        .unwrap();
    (&ys * w.narrow(0, 3 * r, 3)).sum(Kind::Float).backward();
    let close = |a: &Tensor, b: &Tensor, what: &str| {
        let d = (a - b).abs().max().double_value(&[]);
        assert!(d < 1e-5, "{what}: max |Δ| = {d}");
    };
    close(&ys, &yr.narrow(0, 3 * r, 3), "output");
    close(&rm, &rm_ref, "running mean");
    close(&rv, &rv_ref, "running var (unbiased over both ranks)");
    close(&xs.grad(), &xr.grad().narrow(0, 3 * r, 3), "input gradient");
    // γ, β: this rank's own sums; over the ranks they add up to the whole
    // batch's gradient.
    let (mut dg, mut db) = (gs.grad(), bs.grad());
    pg.all_reduce_sum_(&mut dg).unwrap();
    pg.all_reduce_sum_(&mut db).unwrap();
    close(&dg, &gr.grad(), "γ gradient");
    close(&db, &br.grad(), "β gradient");
    // Per-rank statistics would differ (the check can tell).
    let local = Tensor::batch_norm(
        &xs.detach(),
        Some(&gamma),
        Some(&beta),
        None::<&Tensor>,
        None::<&Tensor>,
        true,
        0.1,
        1e-5,
        false,
    );
    let d = (&local - &ys.detach()).abs().max().double_value(&[]);
    assert!(d > 1e-3, "per-rank and synchronised outputs agree: {d}");
    pg.shutdown().unwrap();
    std::fs::write(out.join(format!("ok-{}", env.rank)), "ok").unwrap();
}

/// Two ranks × 3 samples through the synchronised BatchNorm equal one
/// process's BatchNorm on all 6: output, running statistics, input
/// gradient and (summed over the ranks) γ and β gradients.
#[test]
fn sync_batch_norm_over_two_ranks_equals_one_batch() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    both_ranks_finish("worker_sync_batch_norm");
}

/// NCCL: without a CUDA device (or in a build without NCCL) joining an
/// NCCL group is an error that says why, not an abort; with one, a
/// one-rank group all-reduces, broadcasts and passes a barrier on it.
#[test]
fn nccl_group_errors_without_a_gpu_and_works_with_one() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let cfg = GroupConfig {
        master_addr: "127.0.0.1".into(),
        master_port: free_port().unwrap(),
        rank: 0,
        world_size: 1,
        timeout: Duration::from_secs(30),
        socket_ifname: None,
        socket_host: None,
        threads: 0,
    };
    let gpus = tch::Cuda::device_count();
    match ProcessGroup::new_nccl(&cfg, 0) {
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("c10d nccl init"), "{msg}");
            if bkd_dist::has_nccl() {
                assert_eq!(gpus, 0, "NCCL failed with {gpus} GPU(s): {msg}");
                assert!(msg.contains("sees 0 CUDA device"), "{msg}");
            } else {
                assert!(msg.contains("has no NCCL"), "{msg}");
            }
            eprintln!("as expected without a GPU: {msg}");
        }
        Ok(pg) => {
            assert!(bkd_dist::has_nccl() && gpus > 0);
            assert_eq!(pg.backend(), bkd_dist::Backend::Nccl(0));
            let mut t = Tensor::from_slice(&[1f32, 2., 3.]).to_device(tch::Device::Cuda(0));
            pg.all_reduce_sum_(&mut t).unwrap();
            assert_eq!(
                Vec::<f32>::try_from(&t.to_device(tch::Device::Cpu)).unwrap(),
                vec![1., 2., 3.]
            );
            // A CPU tensor is staged through the device and copied back.
            let mut c = Tensor::from_slice(&[4f64, 5.]);
            pg.broadcast_(&mut c, 0).unwrap();
            assert_eq!(Vec::<f64>::try_from(&c).unwrap(), vec![4., 5.]);
            pg.barrier().unwrap();
            pg.shutdown().unwrap();
        }
    }
}
