//! Resume after a kill: a `bkd train` run killed with SIGKILL in the middle
//! of an epoch and resumed with `--resume` ends with the same weights, bit
//! for bit, as the same run left alone (CPU, one thread), and its log has
//! the same step losses. Stopped by SIGTERM instead, it checkpoints the step
//! it reached, exits with 143, and resumes the same way with no step of its
//! log lost or repeated; and of two runs started together on one folder,
//! the second fails at once, naming the first.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const BKD: &str = env!("CARGO_BIN_EXE_bkd");

const CONFIG: &str = r#"
variant = "none"
seed = 3
[model]
resnet_blocks = [1, 1, 1, 1]
resnet_width = 8
fc_dim = 64
measurement_dim = 16
join_dim = 32
hidden_dim = 32
image_height = 64
image_width = 128
[data.image]
height = 64
width = 128
[data.bev]
size = 32
resolution = 1.0
[loader]
batch_size = 4
workers = 2
prefetch = 8
[budget]
epochs = 3
[optim]
lr = 1e-3
[schedule]
kind = "step"
step_epochs = 1
gamma = 0.5
[validation]
holdout = 0.3
batch_size = 8
[checkpoint]
every_steps = 3
keep_last = 2
[log]
curves_every_steps = 0
"#;

fn to_refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn bkd(args: &[&str]) -> Command {
    let mut c = Command::new(BKD);
    c.args(args).args(["--threads", "1"]);
    c
}

fn step_lines(log: &Path) -> usize {
    std::fs::read_to_string(log)
        .map(|t| {
            t.lines()
                .filter(|l| l.contains("\"kind\":\"step\""))
                .count()
        })
        .unwrap_or(0)
}

fn step_losses(log: &Path) -> Vec<String> {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("\"kind\":\"step\""))
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            format!("{} {}", v["step"], v["terms"]["total"])
        })
        .collect()
}

/// Records 3 clips under `dir/data` and writes the run config.
fn setup(dir: &Path) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf)> {
    let data = dir.join("data");
    let st = Command::new(BKD)
        .args(["sim", "gen", "--out"])
        .arg(&data)
        .args([
            "--clips", "3", "--frames", "60", "--width", "160", "--height", "90",
        ])
        .status()?;
    assert!(st.success(), "bkd sim gen failed");
    let cfg = dir.join("run.toml");
    std::fs::write(&cfg, CONFIG)?;
    Ok((data, cfg))
}

fn train_args(cfg: &Path, data: &Path, out: &Path) -> Vec<String> {
    vec![
        "train".to_string(),
        "--config".into(),
        cfg.display().to_string(),
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

/// Waits until `log` has `n` step lines (the child still running).
fn wait_for_steps(child: &mut std::process::Child, log: &Path, n: usize) -> anyhow::Result<()> {
    let t = Instant::now();
    while step_lines(log) < n {
        if let Some(s) = child.try_wait()? {
            panic!("the run ended ({s}) before it could be stopped");
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "the run made no progress"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}

#[test]
fn sigterm_checkpoints_and_resumed_equals_uninterrupted() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (data, cfg) = setup(dir.path())?;
    let (a, c) = (dir.path().join("a"), dir.path().join("c"));
    let st = bkd(&to_refs(&train_args(&cfg, &data, &a))).status()?;
    assert!(st.success(), "run A failed");
    let total = step_lines(&a.join("log.jsonl"));
    let mut child = bkd(&to_refs(&train_args(&cfg, &data, &c)))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()?;
    // past the checkpoint at step 6, inside an epoch
    wait_for_steps(&mut child, &c.join("log.jsonl"), 7)?;
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()?;
    assert!(st.success());
    let out = child.wait_with_output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(143), "{err}");
    let stopped_at = step_lines(&c.join("log.jsonl"));
    assert!(
        stopped_at >= 7 && stopped_at < total,
        "{stopped_at} of {total}"
    );
    assert!(
        err.contains(&format!(
            "stopped at step {stopped_at} by SIGTERM; continue with bkd train --resume --out {}",
            c.display()
        )),
        "{err}"
    );
    // the step it reached is checkpointed: nothing after the checkpoint
    let last = std::fs::read_link(c.join("checkpoints/last"))?;
    assert_eq!(
        last.to_string_lossy(),
        format!("step-{stopped_at:09}"),
        "{err}"
    );
    assert!(!c.join("model.safetensors").exists());
    let st = bkd(&["train", "--out", &c.display().to_string(), "--resume"]).status()?;
    assert!(st.success(), "resume of C failed");
    assert!(
        std::fs::read(a.join("model.safetensors"))? == std::fs::read(c.join("model.safetensors"))?,
        "weights differ after SIGTERM + resume"
    );
    let (la, lc) = (
        step_losses(&a.join("log.jsonl")),
        step_losses(&c.join("log.jsonl")),
    );
    assert_eq!(la, lc);
    let steps: Vec<&str> = lc.iter().map(|l| l.split(' ').next().unwrap()).collect();
    let want: Vec<String> = (0..total).map(|k| k.to_string()).collect();
    assert_eq!(steps, want, "a step duplicated or missing in the log");
    Ok(())
}

#[test]
fn a_second_writer_on_one_folder_fails_at_once_naming_the_first() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (data, cfg) = setup(dir.path())?;
    let r = dir.path().join("r");
    let args = train_args(&cfg, &data, &r);
    let spawn = || {
        bkd(&to_refs(&args))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
    };
    let (first, second) = (spawn()?, spawn()?);
    let t = Instant::now();
    let outs = [first.wait_with_output()?, second.wait_with_output()?];
    let ok: Vec<_> = outs.iter().filter(|o| o.status.success()).collect();
    assert_eq!(ok.len(), 1, "exactly one of the two runs trains");
    let failed = outs.iter().find(|o| !o.status.success()).unwrap();
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(
        err.contains("is being written by another process (pid ") && err.contains("bkd train"),
        "{err}"
    );
    assert!(t.elapsed() < Duration::from_secs(300));
    // the winner's log is whole: every line parses, one line per step
    let text = std::fs::read_to_string(r.join("log.jsonl"))?;
    for l in text.lines() {
        serde_json::from_str::<serde_json::Value>(l)?;
    }
    let steps = step_losses(&r.join("log.jsonl"));
    let mut uniq = steps.clone();
    uniq.dedup();
    assert_eq!(steps, uniq);
    Ok(())
}

#[test]
fn killed_and_resumed_equals_uninterrupted() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (data, cfg) = setup(dir.path())?;
    let a = dir.path().join("a");
    let b = dir.path().join("b");

    // A: uninterrupted.
    let st = bkd(&to_refs(&train_args(&cfg, &data, &a))).status()?;
    assert!(st.success(), "run A failed");
    let total_steps = step_lines(&a.join("log.jsonl"));
    assert!(
        total_steps >= 12,
        "too few steps ({total_steps}) for a mid-epoch kill"
    );

    // B: killed after the 7th step (past the checkpoint at step 6, inside
    // an epoch), then resumed.
    let mut child = bkd(&to_refs(&train_args(&cfg, &data, &b)))
        .stdout(std::process::Stdio::null())
        .spawn()?;
    wait_for_steps(&mut child, &b.join("log.jsonl"), 7)?;
    child.kill()?; // SIGKILL on Unix
    let status = child.wait()?;
    assert!(!status.success(), "run B was not killed");
    assert!(
        step_lines(&b.join("log.jsonl")) < total_steps,
        "run B had finished before the kill"
    );
    assert!(!b.join("model.safetensors").exists());
    let st = bkd(&["train", "--out", &b.display().to_string(), "--resume"]).status()?;
    assert!(st.success(), "resume of B failed");

    let wa = std::fs::read(a.join("model.safetensors"))?;
    let wb = std::fs::read(b.join("model.safetensors"))?;
    assert!(wa == wb, "weights differ after kill + resume");
    assert_eq!(
        step_losses(&a.join("log.jsonl")),
        step_losses(&b.join("log.jsonl"))
    );
    Ok(())
}
