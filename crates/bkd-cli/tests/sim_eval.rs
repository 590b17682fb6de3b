//! `bkd sim eval --route-workers N`: several routes at once give the same
//! route files and `results.json` as one at a time (the expert policy, which
//! has no model threads), and bad counts are refused. (`--policy tcp` writes
//! bkd-eval's folder, `eval.json`; `crates/bkd-cli/tests/eval.rs` covers
//! that format.)

use std::path::Path;
use std::process::Output;

mod common;
use common::{bkd, p, text};

fn sim_eval(out: &Path, workers: &str) -> Output {
    sim_eval_with(out, workers, "expert")
}

fn sim_eval_with(out: &Path, workers: &str, policy: &str) -> Output {
    bkd(&[
        "sim",
        "eval",
        "--policy",
        policy,
        "--per-type",
        "1",
        "--routes",
        "3",
        "--no-topdown",
        "--route-workers",
        workers,
        "--out",
        p(out),
    ])
}

#[test]
fn routes_at_once_match_one_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    let o = sim_eval(&one, "1");
    assert!(o.status.success(), "{}", text(&o));
    let o = sim_eval(&two, "2");
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("(3 routes)"), "{}", text(&o));
    let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
    assert_eq!(read(&one, "results.json"), read(&two, "results.json"));
    let mut files: Vec<_> = std::fs::read_dir(one.join("routes"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3, "{files:?}");
    for f in &files {
        let f = Path::new("routes").join(f);
        assert_eq!(
            read(&one, f.to_str().unwrap()),
            read(&two, f.to_str().unwrap()),
            "{}",
            f.display()
        );
    }
    // resumed with another count: the expert has no model threads, so the
    // finished routes are reused
    let o = sim_eval(&two, "1");
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(read(&one, "results.json"), read(&two, "results.json"));
    // an expert's route folder is not a model evaluation: compare says so
    // (and names the folder) instead of a missing eval.json
    let o = bkd(&[
        "eval",
        "compare",
        p(&one),
        "--out",
        p(&dir.path().join("c.png")),
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("bkd-sim route folder") && t.contains(p(&one)) && t.contains("eval.json"),
        "{t}"
    );
}

#[test]
fn zero_route_workers_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = sim_eval(&dir.path().join("x"), "0");
    assert!(!o.status.success());
    assert!(text(&o).contains("--route-workers 0"), "{}", text(&o));
}

#[test]
fn the_blind_floor_is_a_policy_and_scores_below_the_oracle_ceiling() {
    let dir = tempfile::tempdir().unwrap();
    let (blind, oracle) = (dir.path().join("blind"), dir.path().join("oracle"));
    let o = sim_eval_with(&blind, "2", "blind");
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("blind floor (privileged reference"),
        "{}",
        text(&o)
    );
    let o = sim_eval_with(&oracle, "2", "oracle");
    assert!(o.status.success(), "{}", text(&o));
    let ds = |d: &Path| -> f64 {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("results.json")).unwrap())
                .unwrap();
        r["driving_score"].as_f64().unwrap()
    };
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(blind.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["policy"], "blind");
    // both drive the same three routes; the blind one cannot do better
    assert!(
        ds(&blind) <= ds(&oracle),
        "{} > {}",
        ds(&blind),
        ds(&oracle)
    );
}

#[test]
fn sigterm_stops_between_routes_and_the_same_command_resumes() {
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let (out, whole) = (dir.path().join("stopped"), dir.path().join("whole"));
    let args = |o: &Path| -> Vec<String> {
        [
            "sim",
            "eval",
            "--policy",
            "expert",
            "--per-type",
            "2",
            "--no-topdown",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([p(o).to_string()])
        .collect()
    };
    let bin = env!("CARGO_BIN_EXE_bkd");
    let mut child = std::process::Command::new(bin)
        .args(args(&out))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let routes = out.join("routes");
    let count = || std::fs::read_dir(&routes).map_or(0, |d| d.count());
    let t = Instant::now();
    while count() < 2 {
        assert!(child.try_wait().unwrap().is_none(), "ended before the stop");
        assert!(t.elapsed() < Duration::from_secs(120), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    let st = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(143), "{err}");
    assert!(err.contains("stopped by SIGTERM after"), "{err}");
    let done = count();
    let total = 2 * bkd_sim::scenario::ScenarioKind::ALL.len();
    assert!((2..total).contains(&done), "{done} routes of {total}");
    assert!(!out.join("results.json").exists());
    // the same command resumes; the result equals an uninterrupted run's
    let a = args(&out);
    let o = bkd(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o));
    let b = args(&whole);
    let o = bkd(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(out.join("results.json")).unwrap(),
        std::fs::read(whole.join("results.json")).unwrap()
    );
}
