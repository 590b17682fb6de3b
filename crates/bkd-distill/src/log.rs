//! The run's JSONL log (`docs/training.md`, "Logs and curves"): one JSON object per
//! line, `"kind": "step"` for every training step (skipped ones included)
//! and `"kind": "val"` for every validation, flushed per line, read back
//! for the curves and for resume.
//!
//! JSON has no NaN or ∞; those values (a skipped step's loss) are written as
//! the strings `"NaN"`, `"inf"`, `"-inf"` and read back as such
//! ([`json_f64`]).
//!
//! Resume: [`LogWriter::resume`] keeps the records up to the checkpoint's
//! step and drops the rest (and a line torn by a kill), so the log of a
//! resumed run has the same records, step for step, as an uninterrupted
//! run's (the timing fields `samples_per_s` / `data_wait_ms` measure the
//! machine and naturally differ).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::objective::ObjectivePart;
use serde::{Deserialize, Serialize};

use crate::metrics::OpenLoopMetrics;
use crate::{Error, Result};

pub use crate::json_f64;

/// One training step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepRecord {
    /// 0-based global step (every attempted update counts, skipped or not).
    pub step: u64,
    /// 0-based epoch.
    pub epoch: usize,
    /// 0-based batch index within the epoch.
    pub batch: usize,
    /// Unweighted value of every objective term, `total` included.
    #[serde(with = "json_f64::map")]
    pub terms: BTreeMap<String, f64>,
    /// Weight of every term in the total (1 or α).
    pub weights: BTreeMap<String, f64>,
    /// Learning rate of the step.
    pub lr: f64,
    /// Global gradient L2 norm before clipping.
    #[serde(with = "json_f64")]
    pub grad_norm: f64,
    /// Samples per second of the step (data wait included).
    pub samples_per_s: f64,
    /// Milliseconds the step waited for its batch.
    pub data_wait_ms: f64,
    /// The step was skipped by the NaN guard.
    pub skipped: bool,
    /// The term that went non-finite, for a skipped step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skip_term: Option<String>,
    /// Per objective term, the L2 norm of its weighted gradient on each
    /// parameter set (`backbone`, `heads`, `ib`, `attention`;
    /// `crate::grad_norms`), on the steps `log.grad_norms_every_steps`
    /// selects; absent on the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grad_norms: Option<BTreeMap<String, GradNormSet>>,
}

/// One term's gradient norms per parameter set (non-finite values as in
/// [`json_f64`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct GradNormSet(#[serde(with = "json_f64::map")] pub BTreeMap<String, f64>);

impl StepRecord {
    /// A record with the terms of `parts` and, when given, the per-term
    /// gradient norms (`crate::grad_norms::term_grad_norms`); see the field
    /// docs for the rest.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        step: u64,
        epoch: usize,
        batch: usize,
        parts: &[ObjectivePart],
        lr: f64,
        grad_norm: f64,
        samples_per_s: f64,
        data_wait_ms: f64,
        skip_term: Option<String>,
        grad_norms: Option<crate::grad_norms::TermGradNorms>,
    ) -> Self {
        StepRecord {
            step,
            epoch,
            batch,
            terms: parts
                .iter()
                .map(|p| (p.name.to_string(), p.value))
                .collect(),
            weights: parts
                .iter()
                .map(|p| (p.name.to_string(), p.weight))
                .collect(),
            lr,
            grad_norm,
            samples_per_s,
            data_wait_ms,
            skipped: skip_term.is_some(),
            skip_term,
            grad_norms: grad_norms
                .map(|n| n.into_iter().map(|(k, v)| (k, GradNormSet(v))).collect()),
        }
    }
}

/// One validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValRecord {
    /// Global steps completed when validation ran.
    pub step: u64,
    /// 0-based epoch just finished.
    pub epoch: usize,
    /// The metrics.
    pub metrics: OpenLoopMetrics,
}

/// A line of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Record {
    /// A training step.
    Step(StepRecord),
    /// A validation.
    Val(ValRecord),
}

impl Record {
    /// The record's step.
    pub fn step(&self) -> u64 {
        match self {
            Record::Step(r) => r.step,
            Record::Val(r) => r.step,
        }
    }
}

/// What [`read_log`] found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogContents {
    /// Every complete record, in file order.
    pub records: Vec<Record>,
    /// A last line without its newline that did not parse (a write torn by
    /// a kill) was dropped.
    pub torn_tail: bool,
}

impl LogContents {
    /// The step records.
    pub fn steps(&self) -> impl Iterator<Item = &StepRecord> {
        self.records.iter().filter_map(|r| match r {
            Record::Step(s) => Some(s),
            _ => None,
        })
    }

    /// The validation records.
    pub fn vals(&self) -> impl Iterator<Item = &ValRecord> {
        self.records.iter().filter_map(|r| match r {
            Record::Val(v) => Some(v),
            _ => None,
        })
    }
}

/// Reads a JSONL log. A line that does not parse is an error naming the
/// file and line, except an unterminated last line (torn by a kill), which
/// is dropped and reported in [`LogContents::torn_tail`]. A missing file
/// reads as empty.
pub fn read_log(path: &Path) -> Result<LogContents> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(LogContents::default()),
        Err(e) => return Err(Error::io(path, e)),
    };
    let mut out = LogContents::default();
    let terminated = text.ends_with('\n');
    let lines: Vec<&str> = text.split_terminator('\n').collect();
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Record>(line) {
            Ok(r) => out.records.push(r),
            Err(_) if i + 1 == lines.len() && !terminated => out.torn_tail = true,
            Err(e) => {
                return Err(Error::Log {
                    path: path.to_path_buf(),
                    line: i + 1,
                    detail: e.to_string(),
                });
            }
        }
    }
    Ok(out)
}

/// Appends records to a JSONL log, one line each, flushed per line.
#[derive(Debug)]
pub struct LogWriter {
    path: PathBuf,
    file: File,
}

impl LogWriter {
    /// Starts a new log at `path` (an existing one is replaced).
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        Ok(LogWriter {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Continues the log of a run resumed from a checkpoint taken after
    /// `steps_done` steps: keeps the step records with `step < steps_done`
    /// and the validation records with `step < steps_done`, or
    /// `step == steps_done` when `val_done` (the checkpoint was written after
    /// that validation); drops everything after the first record past that
    /// point and any torn last line. The kept lines are rewritten atomically
    /// (temp file, fsync, rename). Returns the writer and the records kept.
    pub fn resume(path: &Path, steps_done: u64, val_done: bool) -> Result<(Self, Vec<Record>)> {
        let contents = read_log(path)?;
        let mut kept = Vec::new();
        for r in contents.records {
            let keep = match &r {
                Record::Step(s) => s.step < steps_done,
                Record::Val(v) => v.step < steps_done || (val_done && v.step == steps_done),
            };
            if !keep {
                break;
            }
            kept.push(r);
        }
        let mut text = String::new();
        for r in &kept {
            text.push_str(&serde_json::to_string(r).map_err(|e| Error::Log {
                path: path.to_path_buf(),
                line: 0,
                detail: e.to_string(),
            })?);
            text.push('\n');
        }
        crate::state::write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        Ok((
            LogWriter {
                path: path.to_path_buf(),
                file,
            },
            kept,
        ))
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one record as a line and flushes it.
    pub fn write(&mut self, r: &Record) -> Result<()> {
        let mut line = serde_json::to_string(r).map_err(|e| Error::Log {
            path: self.path.clone(),
            line: 0,
            detail: e.to_string(),
        })?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(|e| Error::io(&self.path, e))
    }

    /// Appends a step record.
    pub fn step(&mut self, r: StepRecord) -> Result<()> {
        self.write(&Record::Step(r))
    }

    /// Appends a validation record.
    pub fn val(&mut self, r: ValRecord) -> Result<()> {
        self.write(&Record::Val(r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(k: u64, total: f64) -> StepRecord {
        let parts = [
            ObjectivePart {
                name: "total",
                weight: 1.0,
                value: total,
            },
            ObjectivePart {
                name: "l_z",
                weight: 0.1,
                value: 2.0,
            },
        ];
        let skip = (!total.is_finite()).then(|| "total".to_string());
        StepRecord::new(k, 0, k as usize, &parts, 1e-4, 0.5, 100.0, 1.5, skip, None)
    }

    fn val(k: u64) -> ValRecord {
        ValRecord {
            step: k,
            epoch: 0,
            metrics: OpenLoopMetrics::empty(4),
        }
    }

    #[test]
    fn round_trip_with_non_finite_values() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.jsonl");
        let mut w = LogWriter::create(&p).unwrap();
        w.step(step(0, 1.0)).unwrap();
        w.step(step(1, f64::NAN)).unwrap();
        w.val(val(2)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(text.contains("\"total\":\"NaN\""), "{text}");
        let back = read_log(&p).unwrap();
        assert!(!back.torn_tail);
        let steps: Vec<_> = back.steps().collect();
        assert_eq!(steps[0], &step(0, 1.0));
        assert!(steps[1].terms["total"].is_nan() && steps[1].skipped);
        assert_eq!(steps[1].skip_term.as_deref(), Some("total"));
        assert_eq!(steps[0].weights["l_z"], 0.1);
        assert_eq!(back.vals().count(), 1);
        assert!(back.vals().next().unwrap().metrics.val_loss.is_nan());
    }

    #[test]
    fn resume_truncates_to_the_checkpoint_and_drops_torn_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.jsonl");
        let mut w = LogWriter::create(&p).unwrap();
        for k in 0..4 {
            w.step(step(k, 1.0)).unwrap();
        }
        w.val(val(4)).unwrap();
        for k in 4..7 {
            w.step(step(k, 1.0)).unwrap();
        }
        drop(w);
        // A write torn by a kill.
        let mut f = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"kind\":\"step\",\"step\":7,\"ep").unwrap();
        drop(f);
        assert!(read_log(&p).unwrap().torn_tail);

        // Checkpoint after step 3 and its validation: 0..4 and val(4) kept.
        let (mut w, kept) = LogWriter::resume(&p, 4, true).unwrap();
        assert_eq!(kept.len(), 5);
        w.step(step(4, 1.0)).unwrap();
        let back = read_log(&p).unwrap();
        assert!(!back.torn_tail);
        let steps: Vec<u64> = back.records.iter().map(Record::step).collect();
        assert_eq!(steps, [0, 1, 2, 3, 4, 4]);
        // Checkpoint at step 4 written before its validation: val dropped.
        let (_, kept) = LogWriter::resume(&p, 4, false).unwrap();
        assert_eq!(kept.len(), 4);
    }

    #[test]
    fn bad_line_names_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("log.jsonl");
        std::fs::write(&p, "{\"kind\":\"val\"}\n\n{}\n").unwrap();
        let e = read_log(&p).unwrap_err().to_string();
        assert!(e.contains("log.jsonl:1:"), "{e}");
        assert!(
            read_log(&dir.path().join("none.jsonl"))
                .unwrap()
                .records
                .is_empty()
        );
    }
}
