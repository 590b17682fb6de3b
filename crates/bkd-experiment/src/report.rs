//! `bkd experiment --report`: the results of the cells done so far, from
//! their done markers, without running anything.

use std::path::{Path, PathBuf};

use crate::cells::cell_run_config;
use crate::keys::{CellKeys, Teacher, data_key, select_key};
use crate::plan::{self, CellKind};
use crate::{
    Chosen, ExperimentConfig, ExperimentError, Result, choose, read_record, references, results,
};

/// What [`report`] found.
#[derive(Debug, Clone)]
pub struct PartialReport {
    /// Cells whose done marker holds the current key, in plan order.
    pub current: Vec<String>,
    /// Cells without one (never run, unfinished, or done with other inputs).
    pub missing: Vec<String>,
    /// `OUT/results.md`.
    pub results: PathBuf,
}

/// Writes `results.md`, `results.json` and the plot of `cfg` in `out` from
/// the done markers that hold the current key — what a finished run of
/// the same config would report for those cells — and runs nothing: for
/// looking at a long experiment before it ends. Cells without a current
/// marker are left out and listed at the end of `results.md`. Nothing else
/// in `out` is written.
pub fn report(cfg: &ExperimentConfig, out: &Path) -> Result<PartialReport> {
    let cells = plan::plan(cfg)?;
    let data = read_record(out, &cells[0].id).filter(|r| r.key == data_key(cfg));
    let holdout = data
        .as_ref()
        .and_then(|d| d.data.as_ref())
        .map(|d| d.holdout);
    let mut records = Vec::new();
    let mut missing = Vec::new();
    // The current teacher (plan cell 1, before every student), once found.
    let mut teacher: Option<Teacher> = None;
    let mut chosen = Chosen::new();
    for (k, cell) in cells.iter().enumerate() {
        if let CellKind::Student { size, .. } = cell.kind {
            for (i, sel) in cfg.students.select.iter().enumerate() {
                if !chosen.contains_key(&(i, size))
                    && let Ok(Some(v)) = choose(i, sel, size, &records)
                {
                    chosen.insert((i, size), v);
                }
            }
        }
        let rec = match (k, holdout) {
            (0, _) => data.clone(),
            (_, None) => None,
            (_, Some(holdout)) => {
                // a student whose chosen value is not known yet is not done
                let resolved = cell_run_config(cfg, cell, holdout, &chosen).ok();
                let keys = match (resolved, &teacher) {
                    (None, _) => None,
                    (Some((rc, false)), _) => Some(CellKeys::new(cfg, &rc, None)?),
                    (Some((rc, true)), Some(t)) => Some(CellKeys::new(cfg, &rc, Some(t))?),
                    (Some((_, true)), None) => None,
                };
                let want = keys.map(|keys| match cell.kind {
                    CellKind::Select { spec, .. } => select_key(
                        cfg,
                        cfg.students
                            .select
                            .get(spec)
                            .map_or_else(Default::default, |s| s.metric),
                        &keys.train,
                    ),
                    _ => keys.cell,
                });
                let rec =
                    want.and_then(|want| read_record(out, &cell.id).filter(|r| r.key == want));
                if let (Some(r), CellKind::Teacher { .. }) = (&rec, cell.kind) {
                    teacher = Some(Teacher::of(out, r)?);
                }
                rec
            }
        };
        match rec {
            Some(r) => records.push(r),
            None => missing.push(cell.id.clone()),
        }
    }
    let floors = references::load(out);
    let results = results::write(cfg, out, &records, floors.as_ref())?.path;
    if !missing.is_empty() {
        let mut md =
            std::fs::read_to_string(&results).map_err(|e| ExperimentError::io(&results, e))?;
        md.push_str(&format!(
            "\n## Not done\n\nWritten by `bkd experiment --report` from the cells done so far; these cells of the plan have no current done marker and are not in the tables above: {}.\n",
            missing.join(", ")
        ));
        bkd_core::atomic::write(&results, md.as_bytes())?;
    }
    Ok(PartialReport {
        current: records.iter().map(|r| r.id.clone()).collect(),
        missing,
        results,
    })
}
