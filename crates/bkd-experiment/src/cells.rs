//! The data cell (clips recorded, the route set fixed) and the model
//! cells (the teacher and the students: trained, then evaluated open and
//! closed loop), with the run config each model cell resolves to.

use std::path::{Path, PathBuf};

use bkd_distill::config::RunConfig;
use bkd_distill::train::files;
use bkd_tcp::TcpConfig;
use tch::Device;

use crate::clock::CellClock;
use crate::keys::{CellKeys, Teacher, data_key, read_key, write_key};
use crate::plan::{self, Cell, CellKind};
use crate::training::train_run;
use crate::{
    CellRecord, Chosen, Ctx, DataRecord, ExperimentConfig, ExperimentError, Result, clear,
    clip_sets, data, evaluate, rel, rel_moved, write_record,
};

pub(crate) fn data_cell(ctx: &mut Ctx, id: &str) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = &ctx.opts.out;
    let key = data_key(cfg);
    if let Some(r) = ctx.current(id, &key)? {
        return Ok(r);
    }
    let clock = CellClock::start(out, id, &key);
    (ctx.log)(&format!("[{id}] recording clips and fixing the route set"));
    let (train_set, val_set) = clip_sets(cfg);
    data::check_clips_disjoint(&train_set, &val_set)?;
    let routes = data::routes_of(cfg, &cfg.routes);
    let mut seeds = train_set.clip_seeds();
    seeds.extend(val_set.clip_seeds());
    data::check_routes_unseen(&routes, &seeds)?;
    let dir = out.join("cells").join(id);
    for (set, sub) in [(&train_set, "train"), (&val_set, "val")] {
        match data::ensure_clips(set, &dir.join(sub), &|_, _, _| {})? {
            data::Recorded::Cached => (ctx.log)(&format!("[{id}] {sub} clips: already recorded")),
            data::Recorded::Fresh(infos) => {
                (ctx.log)(&format!(
                    "[{id}] {sub} clips: {} recorded ({} frames)",
                    infos.len(),
                    infos.iter().map(|i| i.frames).sum::<usize>()
                ));
                let waiting: Vec<&str> = infos
                    .iter()
                    .filter(|i| i.ends_waiting)
                    .map(|i| i.name.as_str())
                    .collect();
                if !waiting.is_empty() {
                    (ctx.log)(&format!(
                        "[{id}] warning: {} {sub} clip(s) end at the frame limit while the expert waits, with no start after the wait (raise [data] frames): {}",
                        waiting.len(),
                        waiting.join(", ")
                    ));
                }
            }
        }
    }
    // The reader's view: every validation clip must give samples, so that
    // the holdout split takes exactly them.
    let probe = cfg.run_config(None, cfg.teacher.seed, 0.2)?;
    let open = |sub: &str| bkd_data::Dataset::open(&dir.join(sub), probe.validation_data());
    let (tr, va) = (open("train")?, open("val")?);
    if va.clips.len() != cfg.data.val_clips {
        return Err(ExperimentError::Refused(format!(
            "{}: the reader indexed {} of {} validation clips (skips: {:?}); record more frames per clip",
            dir.join("val").display(),
            va.clips.len(),
            cfg.data.val_clips,
            va.index_report
        )));
    }
    if tr.clips.is_empty() {
        return Err(ExperimentError::Refused(format!(
            "{}: no training clip gives a sample",
            dir.join("train").display()
        )));
    }
    let names = |ds: &bkd_data::Dataset| -> Vec<String> {
        let mut v: Vec<String> = ds.clips.iter().map(|c| rel(out, &c.dir)).collect();
        v.sort();
        v
    };
    let rec = CellRecord {
        id: id.into(),
        kind: CellKind::Data,
        key,
        data: Some(DataRecord {
            train_clips: names(&tr),
            val_clips: names(&va),
            train_samples: tr.len(),
            val_samples: va.len(),
            holdout: plan::holdout_for(tr.clips.len(), va.clips.len()),
            routes: routes
                .iter()
                .map(|r| (r.id, r.kind.name().to_string(), r.seed))
                .collect(),
        }),
        run: None,
        weights: None,
        eval: None,
        steps: 0,
        train: None,
        metrics: None,
        selection: None,
        seconds: clock.seconds(),
        invocations: clock.invocations(),
    };
    write_record(out, &rec)?;
    ctx.executed.push(id.into());
    Ok(rec)
}

/// The run config of a model cell and whether it distils; a student of a
/// variant that takes a `[[students.select]]` value gets the `chosen` one
/// (refused when its size has none yet).
pub(crate) fn cell_run_config(
    cfg: &ExperimentConfig,
    cell: &Cell,
    holdout: f64,
    chosen: &Chosen,
) -> Result<(RunConfig, bool)> {
    match cell.kind {
        CellKind::Teacher { .. } => Ok((cfg.run_config(None, cfg.teacher.seed, holdout)?, false)),
        CellKind::Select {
            spec,
            size,
            variant,
            seed,
            value,
        } => {
            let sel = cfg.students.select.get(spec).ok_or_else(|| {
                ExperimentError::Refused(format!(
                    "{}: the config has no students.select[{spec}]",
                    cell.id
                ))
            })?;
            Ok((
                cfg.run_config_with(
                    Some((size, variant)),
                    seed,
                    holdout,
                    Some(&sel.override_of(value)),
                )?,
                variant.spec().distill,
            ))
        }
        CellKind::Student {
            size,
            variant,
            seed,
        } => {
            let select = match cfg
                .students
                .select
                .iter()
                .position(|s| s.apply_to.contains(&variant))
            {
                Some(i) => {
                    let sel = &cfg.students.select[i];
                    let k = chosen.get(&(i, size)).ok_or_else(|| {
                        ExperimentError::Refused(format!(
                            "{}: {} for {size} is not chosen yet (the cells of students.select[{i}] are not all done)",
                            cell.id, sel.key
                        ))
                    })?;
                    Some(sel.override_of(*k))
                }
                None => None,
            };
            Ok((
                cfg.run_config_with(Some((size, variant)), seed, holdout, select.as_deref())?,
                variant.spec().distill,
            ))
        }
        CellKind::Data => Err(ExperimentError::Refused(format!(
            "{}: the data cell is not a model cell",
            cell.id
        ))),
    }
}

pub(crate) fn parameters(m: &TcpConfig) -> Result<i64> {
    let model = bkd_tcp::weights::TcpModel::new(m, Device::Cpu)?;
    Ok(bkd_tcp::model::parameter_count(&model.vs))
}

/// The teacher a cell learns from: `None` when it does not distil; refused
/// when it distils and the plan has none.
pub(crate) fn teacher_of<'a>(
    cell: &Cell,
    distil: bool,
    teacher: Option<&'a Teacher>,
) -> Result<Option<&'a Teacher>> {
    match (distil, teacher) {
        (false, _) => Ok(None),
        (true, Some(t)) => Ok(Some(t)),
        (true, None) => Err(ExperimentError::Refused(format!(
            "{} distils but the plan has no teacher",
            cell.id
        ))),
    }
}

/// Refuses a training run whose loader did not hold out exactly the
/// validation clips of the data cell.
pub(crate) fn check_held_out(out: &Path, run_dir: &Path, d: &DataRecord) -> Result<()> {
    let run_json = run_dir.join(files::RUN);
    let run: serde_json::Value = std::fs::read(&run_json)
        .ok()
        .and_then(|t| serde_json::from_slice(&t).ok())
        .ok_or_else(|| ExperimentError::json(&run_json, "missing or not JSON"))?;
    let mut held: Vec<String> = run["val_clips"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str())
                .map(|s| rel_moved(out, Path::new(s)))
                .collect()
        })
        .unwrap_or_default();
    held.sort();
    if held != d.val_clips {
        return Err(ExperimentError::Refused(format!(
            "{}: the run held out {held:?}, not the validation clips {:?}",
            run_json.display(),
            d.val_clips
        )));
    }
    Ok(())
}

/// A training cell: the teacher (`teacher = None`) or a student.
pub(crate) fn model_cell(
    ctx: &mut Ctx,
    cell: &Cell,
    data: &CellRecord,
    teacher: Option<&Teacher>,
    chosen: &Chosen,
) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = ctx.opts.out.clone();
    let d = data
        .data
        .as_ref()
        .ok_or_else(|| ExperimentError::Refused("the data cell's record has no data".into()))?;
    let (rc, distil) = cell_run_config(cfg, cell, d.holdout, chosen)?;
    let teacher = teacher_of(cell, distil, teacher)?;
    let keys = CellKeys::new(cfg, &rc, teacher)?;
    if let Some(r) = ctx.current(&cell.id, &keys.cell)? {
        return Ok(r);
    }
    let clock = CellClock::start(&out, &cell.id, &keys.cell);
    let run_dir = out.join("runs").join(&cell.id);
    let data_root = out.join("cells").join(&data.id);
    let eval_dir = out.join("cells").join(&cell.id).join("eval");
    let summary = train_run(
        ctx,
        &cell.id,
        (&rc, &keys.train),
        &run_dir,
        &data_root,
        teacher.map(|t| t.weights.clone()),
    )?;
    check_held_out(&out, &run_dir, d)?;
    let weights = run_dir.join(files::MODEL);
    // The evaluation folder is kept only when it was made from these
    // weights and closed-loop settings: its route files are then reused,
    // also when the route set grew (a larger `per_type` or `limit` extends
    // the same set).
    if read_key(&eval_dir) != Some(keys.eval.clone()) {
        clear(&eval_dir)?;
        write_key(&eval_dir, &keys.eval)?;
    }
    (ctx.log)(&format!(
        "[{}] evaluating -> {}",
        cell.id,
        eval_dir.display()
    ));
    let val_clips: Vec<PathBuf> = d.val_clips.iter().map(|c| out.join(c)).collect();
    let routes = data::routes_of(cfg, &cfg.routes);
    let mut metrics = evaluate::evaluate_model(
        &evaluate::ModelEval {
            routes: &routes,
            ..evaluate::ModelEval::of_run(
                cfg,
                &rc,
                &cell.id,
                &weights,
                &val_clips,
                ctx.opts.device,
                &eval_dir,
            )
        },
        ctx.log,
    )?;
    if metrics.parameters <= 0 {
        metrics.parameters = parameters(&rc.model)?;
    }
    let rec = CellRecord {
        id: cell.id.clone(),
        kind: cell.kind,
        key: keys.cell,
        data: None,
        run: Some(rel(&out, &run_dir)),
        weights: Some(rel(&out, &weights)),
        eval: Some(rel(&out, &eval_dir)),
        steps: summary["steps"].as_u64().unwrap_or(0),
        train: Some(summary),
        metrics: Some(metrics),
        selection: None,
        seconds: clock.seconds(),
        invocations: clock.invocations(),
    };
    write_record(&out, &rec)?;
    ctx.executed.push(cell.id.clone());
    (ctx.log)(&format!(
        "[{}] done in {:.0} s{}: DS {:.2}",
        cell.id,
        rec.seconds,
        invocations_note(rec.invocations),
        rec.metrics.as_ref().map_or(0.0, |m| m.driving_score)
    ));
    Ok(rec)
}

/// `" over N invocations"` when a cell took more than one, for the log.
pub(crate) fn invocations_note(n: u32) -> String {
    if n > 1 {
        format!(" over {n} invocations")
    } else {
        String::new()
    }
}
