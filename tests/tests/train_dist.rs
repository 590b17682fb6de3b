//! The data-parallel loop over c10d/Gloo on localhost (`docs/distributed.md`):
//! two ranks with batch b end with the weights of one process with batch
//! 2b (BatchNorm frozen or synchronised, no dropout), a rank that dies makes the other fail
//! within the timeout, and a two-rank checkpoint resumes on one rank.
//!
//! The test process re-runs its own binary as the ranks (through
//! `bkd_dist::launch`, `BKD_TRAIN_DIST_ROLE` set); the `worker` test does
//! nothing unless started that way.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use bkd_distill::config::RunConfig;
use bkd_distill::dist::Dist;
use bkd_distill::train::{RunOptions, resume_dist, train_dist};
use tch::Device;

const ROLE: &str = "BKD_TRAIN_DIST_ROLE";

const RUN: &str = r#"
variant = "none"
seed = 3
fit_buckets = false
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
dropout = 0.0
image_height = 32
image_width = 96
[data]
strict = true
[data.image]
height = 32
width = 96
[data.bev]
size = 24
resolution = 1.0
[loader]
batch_size = 2
workers = 1
prefetch = 8
[budget]
max_steps = 4
[optim]
lr = 1e-3
[validation]
holdout = 0.0
[checkpoint]
every_steps = 2
[log]
curves_every_steps = 0
"#;

/// Appended to [`RUN`] for distillation (with `--set variant=...`): the
/// teacher's architecture (that of the model) and small KD modules.
const KD: &str = r#"
[teacher]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
dropout = 0.0
image_height = 32
image_width = 96
[kd.attention]
stem_channels = 8
stage_channels = [8, 16, 16]
bev_feature = 16
query_hidden = [32]
key_hidden = [16]
d = 16
"#;

/// One rank (or the single process): `BKD_TD_*` say what to run; the
/// outcome goes to `OUT/rank-R.txt` ("ok" or "err <message>").
#[test]
fn worker() {
    if std::env::var(ROLE).is_err() {
        return;
    }
    let get = |k: &str| std::env::var(k).unwrap();
    let timeout = Duration::from_secs(get("BKD_TD_TIMEOUT_S").parse().unwrap());
    let out = PathBuf::from(get("BKD_TD_OUT"));
    let sets: Vec<String> = get("BKD_TD_SET")
        .split(';')
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect();
    let dist = Dist::from_env(timeout).unwrap();
    let rank = dist.rank();
    let die_after: Option<u64> = std::env::var("BKD_TD_DIE_AFTER")
        .ok()
        .map(|v| v.parse().unwrap());
    let opts = RunOptions {
        data: PathBuf::from(get("BKD_TD_DATA")),
        out: out.clone(),
        teacher: std::env::var("BKD_TD_TEACHER").ok().map(PathBuf::from),
        device: Device::Cpu,
        progress: false,
        stop_after: die_after.filter(|_| rank == 1),
        inject_nan_at: Vec::new(),
    };
    // Rank 1 alone asks for a stop (as if SIGUSR1 had reached it only) once
    // rank 0's log holds that many steps.
    if let (Ok(n), 1) = (std::env::var("BKD_TD_STOP_RANK1_AT"), rank) {
        let n: usize = n.parse().unwrap();
        let log = out.join("log.jsonl");
        std::thread::spawn(move || {
            loop {
                let steps = std::fs::read_to_string(&log)
                    .map(|t| {
                        t.lines()
                            .filter(|l| l.contains("\"kind\":\"step\""))
                            .count()
                    })
                    .unwrap_or(0);
                if steps >= n {
                    bkd_core::stop::request(Some(bkd_core::stop::Signal::Usr1));
                    return;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
    }
    let t0 = Instant::now();
    let res = if get("BKD_TD_MODE") == "resume" {
        resume_dist(&opts, &dist)
    } else {
        let text = if std::env::var("BKD_TD_TEACHER").is_ok() {
            format!("{RUN}{KD}")
        } else {
            RUN.to_string()
        };
        let cfg = RunConfig::from_toml_str(&text, "test", &sets).unwrap();
        train_dist(&cfg, &opts, &dist)
    };
    if die_after.is_some() && rank == 1 {
        // Gone without a word: no shutdown, sockets closed by the OS.
        std::process::exit(7);
    }
    let text = match res {
        Ok(s) => format!("ok {} {}", s.steps, t0.elapsed().as_secs_f64()),
        Err(e) => format!("err {:.3} {e}", t0.elapsed().as_secs_f64()),
    };
    std::fs::write(
        out.parent().unwrap().join(format!(
            "{}-rank-{rank}.txt",
            out.file_name().unwrap().to_string_lossy()
        )),
        text,
    )
    .unwrap();
}

struct Job<'a> {
    data: &'a Path,
    teacher: Option<&'a Path>,
    out: &'a Path,
    nproc: usize,
    set: &'a [&'a str],
    mode: &'a str,
    die_after: Option<u64>,
    stop_rank1_at: Option<usize>,
    timeout_s: u64,
}

/// Runs the worker in `nproc` processes; the exit codes and each rank's
/// outcome line.
fn run(job: Job<'_>) -> (Vec<Option<i32>>, Vec<String>) {
    let exe = std::env::current_exe().unwrap();
    let args: Vec<OsString> = ["--exact", "worker", "--nocapture", "--test-threads=1"]
        .iter()
        .map(OsString::from)
        .collect();
    let mut env = vec![
        (ROLE.to_string(), "1".to_string()),
        ("BKD_TD_DATA".into(), job.data.display().to_string()),
        ("BKD_TD_OUT".into(), job.out.display().to_string()),
        ("BKD_TD_SET".into(), job.set.join(";")),
        ("BKD_TD_MODE".into(), job.mode.into()),
        ("BKD_TD_TIMEOUT_S".into(), job.timeout_s.to_string()),
        // One intra-op thread per rank: the two ranks share the machine.
        ("OMP_NUM_THREADS".into(), "1".into()),
    ];
    if let Some(t) = job.teacher {
        env.push(("BKD_TD_TEACHER".into(), t.display().to_string()));
    }
    if let Some(n) = job.die_after {
        env.push(("BKD_TD_DIE_AFTER".into(), n.to_string()));
    }
    if let Some(n) = job.stop_rank1_at {
        env.push(("BKD_TD_STOP_RANK1_AT".into(), n.to_string()));
    }
    let port = bkd_dist::free_port().unwrap();
    let report =
        bkd_dist::launch(&exe, &args, job.nproc, port, &env, Duration::from_secs(120)).unwrap();
    let name = job.out.file_name().unwrap().to_string_lossy().to_string();
    let lines = (0..job.nproc)
        .map(|r| {
            std::fs::read_to_string(
                job.out
                    .parent()
                    .unwrap()
                    .join(format!("{name}-rank-{r}.txt")),
            )
            .unwrap_or_else(|_| "missing".into())
        })
        .collect();
    (report.codes, lines)
}

fn train_job<'a>(data: &'a Path, out: &'a Path, nproc: usize, set: &'a [&'a str]) -> Job<'a> {
    Job {
        data,
        teacher: None,
        out,
        nproc,
        set,
        mode: "train",
        die_after: None,
        stop_rank1_at: None,
        timeout_s: 60,
    }
}

fn weights(run: &Path) -> Vec<(String, tch::Tensor)> {
    let mut w = bkd_core::checkpoint::read_tensors(&run.join("model.safetensors")).unwrap();
    w.sort_by(|a, b| a.0.cmp(&b.0));
    w
}

fn max_diff(a: &[(String, tch::Tensor)], b: &[(String, tch::Tensor)]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|((ka, ta), (kb, tb))| {
            assert_eq!(ka, kb);
            (ta - tb).abs().max().double_value(&[])
        })
        .fold(0.0, f64::max)
}

fn ok(codes: &[Option<i32>], lines: &[String]) {
    assert!(codes.iter().all(|c| *c == Some(0)), "{codes:?} {lines:?}");
    assert!(lines.iter().all(|l| l.starts_with("ok")), "{lines:?}");
}

/// The logged objective of run `a` equals run `b`'s step for step (4
/// steps), within `rel` relative: the global batch's objective.
fn same_losses(a: &Path, b: &Path, rel: f64) {
    let la = bkd_distill::log::read_log(&a.join("log.jsonl")).unwrap();
    let lb = bkd_distill::log::read_log(&b.join("log.jsonl")).unwrap();
    let (sa, sb): (Vec<_>, Vec<_>) = (la.steps().collect(), lb.steps().collect());
    assert_eq!(sa.len(), 4);
    assert_eq!(sb.len(), 4);
    for (x, y) in sa.iter().zip(&sb) {
        let (u, v) = (x.terms["total"], y.terms["total"]);
        assert!(
            (u - v).abs() <= rel * v.abs().max(1.0),
            "step {}: {u} vs {v}",
            x.step
        );
    }
}

/// Rank 1 of a two-rank run with `set` vanishes after its first step; rank
/// 0 must fail with an error containing `expect` well within the timeout.
fn dead_rank(set: &[&str], expect: &str) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    let out = dir.path().join("run");
    let (codes, lines) = run(Job {
        data: &data,
        teacher: None,
        out: &out,
        nproc: 2,
        set,
        mode: "train",
        die_after: Some(1),
        stop_rank1_at: None,
        timeout_s: 20,
    });
    assert_eq!(codes[1], Some(7), "{codes:?}");
    let l = &lines[0];
    assert!(l.starts_with("err "), "rank 0: {l}");
    assert!(l.contains(expect), "{l}");
    let secs: f64 = l.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(secs < 20.0 + 10.0, "rank 0 failed only after {secs} s");
}

/// Two ranks × batch 2 = one process × batch 4, step for step (BatchNorm
/// frozen, no dropout), while one process × batch 2 ends elsewhere.
#[test]
fn two_ranks_equal_one_process_with_the_global_batch() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    const FROZEN: &str = "dist.batch_norm=\"frozen\"";
    let job = |out, nproc, set| train_job(&data, out, nproc, set);
    let two = dir.path().join("two");
    let (c, l) = run(job(&two, 2, &[FROZEN]));
    ok(&c, &l);
    let one = dir.path().join("one");
    let (c, l) = run(job(&one, 1, &[FROZEN, "loader.batch_size=4"]));
    ok(&c, &l);
    let small = dir.path().join("small");
    let (c, l) = run(job(&small, 1, &[FROZEN]));
    ok(&c, &l);
    let (w2, w1, ws) = (weights(&two), weights(&one), weights(&small));
    let d = max_diff(&w2, &w1);
    let d_small = max_diff(&ws, &w1);
    eprintln!("max |Δw|: 2 ranks × 2 vs 1 × 4: {d:e}; 1 × 2 vs 1 × 4: {d_small:e}");
    assert!(d < 1e-5, "2 ranks × 2 vs 1 × 4: max |Δw| = {d}");
    assert!(
        d_small > 100.0 * d.max(1e-7),
        "the check cannot tell batches apart: {d_small} vs {d}"
    );
    // The logged objective is the global batch's.
    same_losses(&two, &one, 1e-5);
}

/// Synchronised BatchNorm in training mode: two ranks × batch 2 = one
/// process × batch 4 with plain BatchNorm (batch statistics of all 4, the
/// same running statistics), step for step; per-rank BatchNorm on two
/// ranks does not.
#[test]
fn synchronised_batch_norm_makes_two_ranks_one_batch() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    let job = |out, nproc, set| train_job(&data, out, nproc, set);
    let sync = dir.path().join("sync");
    let (c, l) = run(job(&sync, 2, &["dist.batch_norm=\"sync\""]));
    ok(&c, &l);
    let one = dir.path().join("one");
    let (c, l) = run(job(&one, 1, &["loader.batch_size=4"]));
    ok(&c, &l);
    let per_rank = dir.path().join("per_rank");
    let (c, l) = run(job(&per_rank, 2, &[]));
    ok(&c, &l);
    let (w2, w1, wp) = (weights(&sync), weights(&one), weights(&per_rank));
    assert!(
        w1.iter().any(|(k, _)| k.ends_with("running_var")),
        "the comparison covers the running statistics"
    );
    let d = max_diff(&w2, &w1);
    let d_per_rank = max_diff(&wp, &w1);
    eprintln!("max |Δw| vs 1 × 4: 2 ranks sync {d:e}; 2 ranks per-rank {d_per_rank:e}");
    assert!(d < 1e-4, "2 ranks × 2 (sync) vs 1 × 4: max |Δw| = {d}");
    assert!(
        d_per_rank > 100.0 * d.max(1e-7),
        "the check cannot tell per-rank from synchronised BatchNorm: {d_per_rank} vs {d}"
    );
    same_losses(&sync, &one, 1e-4);
}

/// With synchronised BatchNorm the first collective of a step is inside
/// the forward pass: rank 1 vanishing after its first step still makes
/// rank 0 fail with c10d's error, not hang or panic.
#[test]
fn a_dead_rank_stops_a_synchronised_batch_norm_run() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    dead_rank(&["dist.batch_norm=\"sync\""], "c10d sync batch norm");
}

/// Rank 1 vanishes after its first step; rank 0 fails with c10d's error
/// well within the timeout instead of hanging.
#[test]
fn a_dead_rank_stops_the_other_with_an_error() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    dead_rank(&[], "c10d allreduce");
}

/// A two-rank run stopped after 2 steps (checkpoint at step 2) resumes on
/// one rank: it continues at the same sample of the epoch and finishes.
#[test]
fn a_two_rank_checkpoint_resumes_on_one_rank() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    let out = dir.path().join("run");
    let (c, l) = run(Job {
        data: &data,
        teacher: None,
        out: &out,
        nproc: 2,
        set: &["checkpoint.every_steps=2", "budget.max_steps=6"],
        mode: "train",
        die_after: None,
        stop_rank1_at: None,
        timeout_s: 60,
    });
    ok(&c, &l);
    // Stop the finished run's story at step 2: drop later checkpoints and
    // the final files, as if it had been killed after step 2.
    let ck = out.join("checkpoints");
    let st2 = bkd_distill::state::load(&ck.join("step-000000002")).unwrap();
    assert_eq!(
        st2.train.extra.get("world_size"),
        Some(&serde_json::json!(2))
    );
    assert_eq!(st2.train.samples_seen, 8);
    for e in std::fs::read_dir(&ck).unwrap() {
        let p = e.unwrap().path();
        if p.file_name().unwrap() != "step-000000002" {
            if p.is_dir() && !p.is_symlink() {
                std::fs::remove_dir_all(&p).unwrap();
            } else {
                std::fs::remove_file(&p).unwrap();
            }
        }
    }
    for f in ["model.safetensors", "summary.json"] {
        std::fs::remove_file(out.join(f)).unwrap();
    }
    let (c, l) = run(Job {
        data: &data,
        teacher: None,
        out: &out,
        nproc: 1,
        set: &[],
        mode: "resume",
        die_after: None,
        stop_rank1_at: None,
        timeout_s: 60,
    });
    ok(&c, &l);
    assert!(l[0].starts_with("ok 6 "), "{l:?}");
    let last = bkd_distill::state::load(&out).unwrap();
    assert_eq!(last.train.global_step, 6);
    // 2 steps × (2 ranks × 2) + 4 steps × 2 samples.
    assert_eq!(last.train.samples_seen, 16);
    assert!(!last.train.extra.contains_key("world_size"));
    let log = bkd_distill::log::read_log(&out.join("log.jsonl")).unwrap();
    let steps: Vec<u64> = log.steps().map(|r| r.step).collect();
    assert_eq!(steps, (0..6).collect::<Vec<_>>());
}

/// Two ranks distil (BucketKD, teacher cache on) from a teacher trained by
/// two ranks: both finish, and the shared cache holds one entry per sample
/// the two ranks read.
#[test]
fn two_ranks_distil_with_a_shared_teacher_cache() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    let teacher_run = dir.path().join("teacher");
    let (c, l) = run(train_job(&data, &teacher_run, 2, &["budget.max_steps=2"]));
    ok(&c, &l);
    let student = dir.path().join("student");
    let teacher = teacher_run.join("model.safetensors");
    let (c, l) = run(Job {
        teacher: Some(&teacher),
        ..train_job(
            &data,
            &student,
            2,
            &["variant=\"bucketkd\"", "budget.max_steps=3"],
        )
    });
    ok(&c, &l);
    assert!(l[0].starts_with("ok 3 "), "{l:?}");
    // one key, so one cache folder under teacher-cache/
    let caches: Vec<_> = std::fs::read_dir(dir.path().join("teacher-cache"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(caches.len(), 1, "{caches:?}");
    let entries = walk_files(&caches[0].join("entries"));
    // 3 steps × 2 ranks × 2 samples, all distinct (disjoint shards).
    assert_eq!(entries, 12);
}

fn walk_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            if p.is_dir() {
                walk_files(&p)
            } else {
                usize::from(p.extension().is_some_and(|x| x == "bkdc"))
            }
        })
        .sum()
}

/// A stop that reaches rank 1 only (SIGUSR1, say) stops both ranks at the
/// same step; rank 0 checkpoints it, and the run resumed on two ranks ends
/// with the weights of an uninterrupted two-rank run.
#[test]
fn a_stop_on_one_rank_stops_both_at_the_same_step_and_resumes() {
    if std::env::var(ROLE).is_ok() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    bkd_tests::record_clips(&data, 2, 40, 9).unwrap();
    const SET: [&str; 2] = ["budget.max_steps=10", "checkpoint.every_steps=4"];
    let whole = dir.path().join("whole");
    let (c, l) = run(train_job(&data, &whole, 2, &SET));
    ok(&c, &l);
    let out = dir.path().join("run");
    let (_, l) = run(Job {
        stop_rank1_at: Some(2),
        ..train_job(&data, &out, 2, &SET)
    });
    let step_of = |line: &str| -> u64 {
        let rest = line
            .split("stopped at step ")
            .nth(1)
            .unwrap_or_else(|| panic!("{line}"));
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    assert!(l.iter().all(|x| x.contains("by SIGUSR1")), "{l:?}");
    let n = step_of(&l[0]);
    assert_eq!(step_of(&l[1]), n, "{l:?}");
    assert!((2..10).contains(&n), "{l:?}");
    let ck = bkd_distill::state::load(&out).unwrap();
    assert_eq!(ck.train.global_step, n);
    assert_eq!(
        ck.train.extra.get("world_size"),
        Some(&serde_json::json!(2))
    );
    let (c, l) = run(Job {
        mode: "resume",
        ..train_job(&data, &out, 2, &[])
    });
    ok(&c, &l);
    let d = max_diff(&weights(&whole), &weights(&out));
    assert!(
        d == 0.0,
        "stopped + resumed vs uninterrupted: max |Δw| = {d}"
    );
}
