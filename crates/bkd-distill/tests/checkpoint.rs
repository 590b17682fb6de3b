//! Checkpoints beyond the unit tests of `state.rs`:
//!
//! - a checkpointing process killed with SIGKILL at random moments (often
//!   in the middle of a save) always leaves a complete, verified checkpoint
//!   whose contents are those of its step;
//! - a checkpoint's `model.safetensors` of a real TCP is a plain PyTorch
//!   state dict: the reference TCP (`scripts/tcp_reference.py`) loads it
//!   with `load_state_dict(strict=True)` (`scripts/check_state_dict.py`).

use std::path::Path;
use std::time::{Duration, Instant};

use bkd_distill::schedule::ScheduleConfig;
use bkd_distill::state::{self, CheckpointParts, TrainState};
use tch::{Device, Kind, Tensor};

/// Big enough that a save takes a while, so kills land inside saves.
const NUMEL: i64 = 1 << 20;

type Named = Vec<(String, Tensor)>;

fn parts_for(step: u64) -> (Named, Named, TrainState) {
    let model = vec![
        (
            "w".to_string(),
            Tensor::full([NUMEL], step as f64, (Kind::Float, Device::Cpu)),
        ),
        (
            "b".to_string(),
            Tensor::full([4], -(step as f64), (Kind::Float, Device::Cpu)),
        ),
    ];
    let optim = vec![("optimizer.steps".to_string(), Tensor::from(step as i64))];
    let train = TrainState {
        global_step: step,
        seed: 1,
        ..Default::default()
    };
    (model, optim, train)
}

fn child_loop(run: &Path) -> ! {
    let start = state::latest(run)
        .unwrap()
        .map(|p| state::load(&p).unwrap().train.global_step + 1)
        .unwrap_or(1);
    for step in start.. {
        let (model, optim, train) = parts_for(step);
        let parts = CheckpointParts {
            model: &model,
            kd: &[],
            optim: &optim,
            train: &train,
            schedule: &ScheduleConfig::default(),
        };
        state::save(run, &parts, step % 3 == 0, 2).unwrap();
    }
    unreachable!()
}

fn check_consistent(run: &Path) -> u64 {
    let latest = state::latest(run).unwrap().expect("a complete checkpoint");
    let l = state::load(&latest).unwrap();
    let step = l.train.global_step;
    for (k, t) in &l.model {
        let want = if k == "w" {
            step as f64
        } else {
            -(step as f64)
        };
        let (lo, hi) = (t.min().double_value(&[]), t.max().double_value(&[]));
        assert!(lo == want && hi == want, "{k} of step {step}: [{lo}, {hi}]");
    }
    assert_eq!(l.optim[0].1.int64_value(&[]), step as i64);
    step
}

fn tmp_folders(run: &Path) -> usize {
    std::fs::read_dir(run.join(state::CHECKPOINTS_DIR))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with(".tmp-")
        })
        .count()
}

#[test]
fn sigkill_during_saves_leaves_a_complete_checkpoint() {
    if let Some(dir) = std::env::var_os("BKD_CHECKPOINT_CHILD") {
        child_loop(Path::new(&dir));
    }
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path();
    let mut last = 0;
    // Different delays after the first complete checkpoint of each round.
    for (round, delay_ms) in [37u64, 180, 5, 420].into_iter().enumerate() {
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "sigkill_during_saves_leaves_a_complete_checkpoint",
                "--test-threads=1",
                "--nocapture",
            ])
            .env("BKD_CHECKPOINT_CHILD", run)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        loop {
            let newest = state::latest(run)
                .ok()
                .flatten()
                .and_then(|p| state::load(&p).ok())
                .map(|l| l.train.global_step)
                .unwrap_or(0);
            if newest > last {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "round {round}: no new checkpoint"
            );
            assert!(child.try_wait().unwrap().is_none(), "child exited early");
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let step = check_consistent(run);
        eprintln!(
            "round {round}: killed {delay_ms} ms after step {last}; newest complete step {step}, \
             unfinished temporary folders {}",
            tmp_folders(run)
        );
        assert!(step > last, "round {round}: step {step} after {last}");
        last = step;
    }
    // Saves after a killed one clean up and keep working.
    let (model, optim, train) = parts_for(last + 1);
    let parts = CheckpointParts {
        model: &model,
        kd: &[],
        optim: &optim,
        train: &train,
        schedule: &ScheduleConfig::default(),
    };
    state::save(run, &parts, false, 2).unwrap();
    assert_eq!(check_consistent(run), last + 1);
    assert_eq!(tmp_folders(run), 0);
}

#[test]
fn model_file_loads_strictly_into_the_pytorch_reference() {
    let (h, w) = (64, 96);
    let preset = bkd_tcp::Preset::Tcp5m;
    let cfg = preset.config().with_input(h, w);
    let m = bkd_tcp::weights::TcpModel::new(&cfg, Device::Cpu).unwrap();
    let mut model: Vec<(String, Tensor)> = m.vs.variables().into_iter().collect();
    model.sort_by(|a, b| a.0.cmp(&b.0));
    let dir = tempfile::tempdir().unwrap();
    let train = TrainState::default();
    let parts = CheckpointParts {
        model: &model,
        kd: &[],
        optim: &[],
        train: &train,
        schedule: &ScheduleConfig::default(),
    };
    let ck = state::save(dir.path(), &parts, true, 1).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/check_state_dict.py");
    let out = bkd_testsupport::python_command()
        .arg(script)
        .args(["--weights", ck.join(state::MODEL_FILE).to_str().unwrap()])
        .args([
            "--preset",
            preset.name(),
            "--height",
            &h.to_string(),
            "--width",
            &w.to_string(),
        ])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "strict load failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["keys"].as_u64().unwrap() as usize, model.len());
    let ours: f64 = model
        .iter()
        .filter(|(k, _)| !bkd_core::checkpoint::is_ignored_key(k))
        .map(|(_, t)| t.to_kind(Kind::Double).sum(Kind::Double).double_value(&[]))
        .sum();
    let theirs = v["sum"].as_f64().unwrap();
    assert!(
        (ours - theirs).abs() <= 1e-6 * ours.abs().max(1.0),
        "sum {ours} vs {theirs}"
    );
}
