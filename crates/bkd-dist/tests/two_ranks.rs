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
    let (report, dir, _) = run_ranks("worker_collectives", 60);
    assert_eq!(report.codes, vec![Some(0), Some(0)], "{report:?}");
    for r in 0..2 {
        assert!(
            dir.join(format!("ok-{r}")).exists(),
            "rank {r} did not finish"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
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
