//! Resume after a kill: a `bkd train` run killed with SIGKILL in the middle
//! of an epoch and resumed with `--resume` ends with the same weights, bit
//! for bit, as the same run left alone (CPU, one thread), and its log has
//! the same step losses.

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

#[test]
fn killed_and_resumed_equals_uninterrupted() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let data = dir.path().join("data");
    let st = Command::new(BKD)
        .args(["sim", "gen", "--out"])
        .arg(&data)
        .args([
            "--clips", "3", "--frames", "60", "--width", "160", "--height", "90",
        ])
        .status()?;
    assert!(st.success(), "bkd sim gen failed");
    let cfg = dir.path().join("run.toml");
    std::fs::write(&cfg, CONFIG)?;
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    let args = |out: &Path| {
        vec![
            "train".to_string(),
            "--config".into(),
            cfg.display().to_string(),
            "--data".into(),
            data.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ]
    };

    // A: uninterrupted.
    let aa = args(&a);
    let st = bkd(&to_refs(&aa)).status()?;
    assert!(st.success(), "run A failed");
    let total_steps = step_lines(&a.join("log.jsonl"));
    assert!(
        total_steps >= 12,
        "too few steps ({total_steps}) for a mid-epoch kill"
    );

    // B: killed after the 7th step (past the checkpoint at step 6, inside
    // an epoch), then resumed.
    let bb = args(&b);
    let mut child = bkd(&to_refs(&bb))
        .stdout(std::process::Stdio::null())
        .spawn()?;
    let t = Instant::now();
    loop {
        if step_lines(&b.join("log.jsonl")) >= 7 {
            break;
        }
        if let Some(s) = child.try_wait()? {
            panic!("run B ended ({s}) before it could be killed");
        }
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "run B made no progress"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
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
