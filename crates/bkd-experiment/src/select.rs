//! `[[students.select]]`: a candidate cell per value, trained like a
//! student and scored on validation data only ([`select_cell`]), and the
//! choice among the done candidates ([`choose`]).

use std::path::PathBuf;

use bkd_distill::train::files;

use crate::cells::{cell_run_config, check_held_out, teacher_of};
use crate::keys::{CellKeys, Teacher, key_of, read_key, select_key, write_key};
use crate::plan::{Cell, CellKind};
use crate::training::train_run;
use crate::{
    CellRecord, Ctx, ExperimentError, Result, SelectMetric, SelectSpec, SelectionRecord, clear,
    data, evaluate, rel, write_record,
};

/// The value each `[[students.select]]` (by index) chose per student size
/// (its index in `values`), for those whose candidates are all done.
pub type Chosen = std::collections::BTreeMap<(usize, bkd_tcp::Preset), usize>;

/// The candidate the `spec`-th selection `sel` chooses among the done
/// `records` of `size`'s candidate cells: the best finite score (the
/// lowest, or the highest for a maximised metric), the first on a tie. `None` while a candidate is not done; refused when none
/// has a finite score.
pub fn choose(
    spec: usize,
    sel: &SelectSpec,
    size: bkd_tcp::Preset,
    records: &[CellRecord],
) -> Result<Option<usize>> {
    let mut scores = vec![None; sel.values.len()];
    for r in records {
        if let (
            CellKind::Select {
                spec: i,
                size: s,
                value,
                ..
            },
            Some(x),
        ) = (r.kind, &r.selection)
            && (i, s) == (spec, size)
            && value < scores.len()
        {
            scores[value] = Some(x.score);
        }
    }
    if scores.iter().any(Option::is_none) {
        return Ok(None);
    }
    let mut best: Option<(usize, f64)> = None;
    for (k, v) in scores.into_iter().enumerate() {
        if let Some(Some(v)) = v
            && v.is_finite()
            && best.is_none_or(|(_, b)| if sel.metric.maximised() { v > b } else { v < b })
        {
            best = Some((k, v));
        }
    }
    match best {
        Some((k, _)) => Ok(Some(k)),
        None => Err(ExperimentError::Refused(format!(
            "students.select[{spec}] for {size}: no candidate of {} has a finite validation {}",
            sel.key,
            sel.metric.name()
        ))),
    }
}

/// A `[[students.select]]` candidate: trained like a student, evaluated
/// open loop on the validation clips, and for `val_ds` driven on the
/// `[validation_routes]` (never on the test routes).
pub(crate) fn select_cell(
    ctx: &mut Ctx,
    cell: &Cell,
    data: &CellRecord,
    teacher: Option<&Teacher>,
) -> Result<CellRecord> {
    let cfg = ctx.cfg;
    let out = ctx.opts.out.clone();
    let CellKind::Select { spec, value, .. } = cell.kind else {
        return Err(ExperimentError::Refused(format!(
            "{}: not a [[students.select]] cell",
            cell.id
        )));
    };
    let sel = cfg.students.select.get(spec).ok_or_else(|| {
        ExperimentError::Refused(format!("{}: no students.select[{spec}]", cell.id))
    })?;
    let d = data
        .data
        .as_ref()
        .ok_or_else(|| ExperimentError::Refused("the data cell's record has no data".into()))?;
    let (rc, distil) = cell_run_config(cfg, cell, d.holdout, &Chosen::new())?;
    let teacher = teacher_of(cell, distil, teacher)?;
    let keys = CellKeys::new(cfg, &rc, teacher)?;
    let key = select_key(cfg, sel.metric, &keys.train);
    if let Some(r) = ctx.current(&cell.id, &key)? {
        return Ok(r);
    }
    let clock = crate::clock::CellClock::start(&out, &cell.id, &key);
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
    let eval_key = if sel.metric.drives() {
        // the closed loop resumes route by route under this key
        key_of(&serde_json::json!({"train": keys.train, "validation_routes": key}))
    } else {
        key_of(&serde_json::json!({"train": keys.train, "open_loop_only": evaluate::VERSION}))
    };
    if read_key(&eval_dir) != Some(eval_key.clone()) {
        clear(&eval_dir)?;
        write_key(&eval_dir, &eval_key)?;
    }
    let val_clips: Vec<PathBuf> = d.val_clips.iter().map(|c| out.join(c)).collect();
    let val_routes = match &cfg.validation_routes {
        Some(v) if sel.metric.drives() => data::routes_of(cfg, v),
        _ => Vec::new(),
    };
    let mut m = evaluate::ModelEval::of_run(
        cfg,
        &rc,
        &cell.id,
        &weights,
        &val_clips,
        ctx.opts.device,
        &eval_dir,
    );
    let (o, driven) = match (sel.metric.drives(), &cfg.validation_routes) {
        (false, _) => {
            (ctx.log)(&format!(
                "[{}] evaluating on the validation clips -> {}",
                cell.id,
                eval_dir.display()
            ));
            (evaluate::evaluate_open_loop(&m, ctx.log)?, None)
        }
        (true, None) => {
            return Err(ExperimentError::Refused(format!(
                "{}: {} drives on [validation_routes], which the config lacks",
                cell.id,
                sel.metric.name()
            )));
        }
        (true, Some(v)) => {
            (ctx.log)(&format!(
                "[{}] evaluating on the validation clips and {} validation routes (seed {}) -> {}",
                cell.id,
                val_routes.len(),
                v.seed,
                eval_dir.display()
            ));
            m.routes = &val_routes;
            m.route_seed = v.seed;
            m.per_type = v.per_type;
            m.limit = v.limit;
            let c = evaluate::evaluate_model(&m, ctx.log)?;
            let l2 = c.open_loop_l2_horizons.clone().unwrap_or_default();
            let o = evaluate::OpenLoopNumbers {
                ade: c.open_loop_l2.unwrap_or(f64::NAN),
                fde: l2.last().copied().unwrap_or(f64::NAN),
                l2,
                samples: c.open_loop_samples,
            };
            (o, Some(c))
        }
    };
    let finite = |x: f64| x.is_finite().then_some(x);
    let score = match sel.metric {
        SelectMetric::Ade => o.ade,
        SelectMetric::Fde => o.fde,
        SelectMetric::ValDs => driven.as_ref().map_or(f64::NAN, |c| c.driving_score),
    };
    let rec = CellRecord {
        id: cell.id.clone(),
        kind: cell.kind,
        key,
        data: None,
        run: Some(rel(&out, &run_dir)),
        weights: Some(rel(&out, &weights)),
        eval: Some(rel(&out, &eval_dir)),
        steps: summary["steps"].as_u64().unwrap_or(0),
        train: Some(summary),
        metrics: None,
        selection: Some(SelectionRecord {
            key: sel.key.clone(),
            index: value,
            value: sel.values[value].to_string(),
            metric: sel.metric,
            score: finite(score),
            ade: finite(o.ade),
            fde: finite(o.fde),
            l2: o.l2,
            samples: o.samples,
            ds: driven.as_ref().and_then(|c| finite(c.driving_score)),
            rc: driven.as_ref().and_then(|c| finite(c.route_completion)),
            routes: driven.as_ref().map_or(0, |c| c.routes.len()),
        }),
        seconds: clock.seconds(),
        invocations: clock.invocations(),
    };
    write_record(&out, &rec)?;
    ctx.executed.push(cell.id.clone());
    (ctx.log)(&format!(
        "[{}] done in {:.0} s{}: validation {} {}",
        cell.id,
        rec.seconds,
        crate::cells::invocations_note(rec.invocations),
        sel.metric.name(),
        rec.selection
            .as_ref()
            .and_then(|x| x.score)
            .map_or("not finite".into(), |v| if sel.metric.maximised() {
                format!("{v:.2}")
            } else {
                format!("{v:.4} m")
            })
    ));
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(size: bkd_tcp::Preset, value: usize, score: Option<f64>) -> CellRecord {
        CellRecord {
            id: format!("c{value}"),
            kind: CellKind::Select {
                spec: 0,
                size,
                variant: bkd_distill::objective::Variant::Bucketkd,
                seed: 0,
                value,
            },
            key: "k".into(),
            data: None,
            run: None,
            weights: None,
            eval: None,
            steps: 1,
            train: None,
            metrics: None,
            selection: Some(SelectionRecord {
                key: "kd.weights.alpha_e".into(),
                index: value,
                value: value.to_string(),
                metric: SelectMetric::Ade,
                score,
                ade: score,
                fde: score,
                l2: vec![],
                samples: 1,
                ds: None,
                rc: None,
                routes: 0,
            }),
            seconds: 0.0,
            invocations: 1,
        }
    }

    #[test]
    fn the_lowest_finite_score_is_chosen_once_every_candidate_is_done() {
        use bkd_tcp::Preset::{Tcp5m, Tcp10m};
        let sel: SelectSpec = toml::from_str(
            "key = \"kd.weights.alpha_e\"\nvalues = [0.1, 0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]",
        )
        .unwrap();
        let mut recs = vec![candidate(Tcp5m, 0, Some(1.2)), candidate(Tcp5m, 1, None)];
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), None, "one not done");
        recs.push(candidate(Tcp5m, 2, Some(1.2)));
        // the diverged one is never chosen; a tie goes to the first value
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(0));
        recs.push(candidate(Tcp10m, 0, Some(0.1)));
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(0), "per size");
        recs[2] = candidate(Tcp5m, 2, Some(0.9));
        assert_eq!(choose(0, &sel, Tcp5m, &recs).unwrap(), Some(2));
        let diverged: Vec<CellRecord> = (0..3).map(|k| candidate(Tcp5m, k, None)).collect();
        assert!(choose(0, &sel, Tcp5m, &diverged).is_err());
    }

    #[test]
    fn a_driving_score_is_maximised() {
        use bkd_tcp::Preset::Tcp5m;
        let sel: SelectSpec = toml::from_str(
            "key = \"kd.weights.alpha_e\"\nvalues = [0.1, 0.5, 2.0]\nvariant = \"bucketkd\"\napply_to = [\"bucketkd\"]\nmetric = \"val_ds\"",
        )
        .unwrap();
        let recs = vec![
            candidate(Tcp5m, 0, Some(80.0)),
            candidate(Tcp5m, 1, Some(91.5)),
            candidate(Tcp5m, 2, Some(91.5)),
        ];
        assert_eq!(
            choose(0, &sel, Tcp5m, &recs).unwrap(),
            Some(1),
            "highest, first on a tie"
        );
        let ade = SelectSpec {
            metric: SelectMetric::Ade,
            ..sel
        };
        assert_eq!(choose(0, &ade, Tcp5m, &recs).unwrap(), Some(0), "lowest");
    }
}
