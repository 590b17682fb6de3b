//! A cell's training run (`OUT/runs/<id>/`): trained, resumed from its
//! newest checkpoint, reused when finished with the same inputs, or copied
//! from a finished twin of the same inputs beside it.

use std::path::{Path, PathBuf};

use bkd_distill::config::RunConfig;
use bkd_distill::train::{self, RunOptions, files};

use crate::keys::{read_key, write_key};
use crate::{Ctx, ExperimentError, INPUTS, Result, clear};

/// Another folder beside `run_dir` (in `OUT/runs/`) holding a finished run
/// of the same training key and config: a `[[students.select]]` candidate
/// and the student cell that takes its value train the same run.
fn finished_twin(run_dir: &Path, key: &str, config: &str) -> Option<PathBuf> {
    let parent = run_dir.parent()?;
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(parent)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir() && p != run_dir)
        .collect();
    dirs.sort();
    dirs.into_iter().find(|d| {
        read_key(d).as_deref() == Some(key)
            && std::fs::read_to_string(d.join(files::CONFIG))
                .ok()
                .as_deref()
                == Some(config)
            && d.join(files::MODEL).is_file()
            && std::fs::read(d.join(files::SUMMARY))
                .ok()
                .and_then(|t| serde_json::from_slice::<serde_json::Value>(&t).ok())
                .is_some_and(|v| v["finished"].as_bool() == Some(true))
    })
}

/// Copies a finished run folder (without its checkpoints, which only a
/// resume needs) to `to`, the key file last.
fn copy_finished_run(from: &Path, to: &Path) -> Result<()> {
    fn copy_dir(from: &Path, to: &Path, skip: &[&str]) -> Result<()> {
        std::fs::create_dir_all(to).map_err(|e| ExperimentError::io(to, e))?;
        for e in std::fs::read_dir(from).map_err(|e| ExperimentError::io(from, e))? {
            let e = e.map_err(|e| ExperimentError::io(from, e))?;
            let name = e.file_name();
            if skip.iter().any(|s| name == *s) {
                continue;
            }
            let (src, dst) = (e.path(), to.join(&name));
            if src.is_dir() {
                copy_dir(&src, &dst, &[])?;
            } else {
                std::fs::copy(&src, &dst).map_err(|e| ExperimentError::io(&dst, e))?;
            }
        }
        Ok(())
    }
    copy_dir(from, to, &[bkd_distill::state::CHECKPOINTS_DIR, INPUTS])?;
    std::fs::copy(from.join(INPUTS), to.join(INPUTS)).map_err(|e| ExperimentError::io(to, e))?;
    Ok(())
}

/// Trains (or resumes, or reuses) the run of `rc` in `run_dir`; returns its
/// summary. A finished run of the same inputs in another folder of
/// `OUT/runs/` is copied instead of trained again.
pub(crate) fn train_run(
    ctx: &mut Ctx,
    id: &str,
    (rc, train_key): (&RunConfig, &str),
    run_dir: &Path,
    data_root: &Path,
    teacher: Option<PathBuf>,
) -> Result<serde_json::Value> {
    let opts = RunOptions {
        data: data_root.to_path_buf(),
        out: run_dir.to_path_buf(),
        teacher,
        device: ctx.opts.device,
        progress: ctx.opts.progress,
        stop_after: None,
        inject_nan_at: Vec::new(),
    };
    let want = rc.to_toml()?;
    let same = std::fs::read_to_string(run_dir.join(files::CONFIG))
        .ok()
        .as_deref()
        == Some(want.as_str())
        && read_key(run_dir).as_deref() == Some(train_key);
    let summary_path = run_dir.join(files::SUMMARY);
    if same
        && run_dir.join(files::MODEL).exists()
        && let Ok(t) = std::fs::read(&summary_path)
        && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&t)
        && v["finished"].as_bool() == Some(true)
    {
        (ctx.log)(&format!("[{id}] training: finished run reused"));
        return Ok(v);
    }
    if !same && let Some(other) = finished_twin(run_dir, train_key, &want) {
        clear(run_dir)?;
        copy_finished_run(&other, run_dir)?;
        (ctx.log)(&format!(
            "[{id}] training: {} finished with the same inputs; copied, not retrained",
            other.display()
        ));
        let t = std::fs::read(&summary_path).map_err(|e| ExperimentError::io(&summary_path, e))?;
        let mut v: serde_json::Value =
            serde_json::from_slice(&t).map_err(|e| ExperimentError::json(&summary_path, e))?;
        v["model"] = serde_json::Value::String(run_dir.join(files::MODEL).display().to_string());
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| ExperimentError::json(&summary_path, e))?;
        bkd_core::atomic::write(&summary_path, text.as_bytes())?;
        return Ok(v);
    }
    let s = if same && bkd_distill::state::latest(run_dir)?.is_some() {
        (ctx.log)(&format!(
            "[{id}] training: resuming {} from its newest checkpoint",
            run_dir.display()
        ));
        train::resume(&opts)?
    } else {
        clear(run_dir)?;
        write_key(run_dir, train_key)?;
        (ctx.log)(&format!("[{id}] training -> {}", run_dir.display()));
        train::train(rc, &opts)?
    };
    serde_json::to_value(&s).map_err(|e| ExperimentError::json(&summary_path, e))
}
