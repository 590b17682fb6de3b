//! The `[[students.select]]` section of `results.md`: each candidate's
//! validation numbers and the value chosen per student size.

use crate::CellRecord;
use crate::config::ExperimentConfig;
use crate::plan::CellKind;

/// The `[students.select]` section: every candidate's validation numbers
/// and the value chosen per student size (empty without a selection).
pub(super) fn selection_markdown(cfg: &ExperimentConfig, records: &[CellRecord]) -> String {
    let mut s = String::new();
    if !cfg.students.select.is_empty() {
        s.push_str(if cfg.students.select.iter().any(|x| x.metric.drives()) {
            "\n## Chosen on the validation clips and routes\n"
        } else {
            "\n## Chosen on the validation clips\n"
        });
    }
    for (spec, sel) in cfg.students.select.iter().enumerate() {
        s.push_str(&selection_table(cfg, spec, sel, records));
    }
    s
}

/// One `[[students.select]]`'s table.
fn selection_table(
    cfg: &ExperimentConfig,
    spec: usize,
    sel: &crate::SelectSpec,
    records: &[CellRecord],
) -> String {
    let apply_to = sel
        .apply_to
        .iter()
        .map(|v| v.name())
        .collect::<Vec<_>>()
        .join(", ");
    let driven = match (&cfg.validation_routes, sel.metric.drives()) {
        (Some(v), true) => Some(v),
        _ => None,
    };
    let mut s = match driven {
        None => format!(
            "\n`{}` for {apply_to}: {} seed {} trained once per value (the students' budget), evaluated open loop on the validation clips only (never driven on the routes); the lowest validation {} (the first on a tie) is set in every cell of {apply_to}. L2 per horizon in m.\n\n| student | {} | ADE | FDE | L2 per horizon | samples | chosen |\n|---|---|---|---|---|---|---|\n",
            sel.key,
            sel.variant,
            sel.seed,
            sel.metric.name().to_uppercase(),
            sel.key,
        ),
        Some(v) => format!(
            "\n`{}` for {apply_to}: {} seed {} trained once per value (the students' budget), evaluated open loop on the validation clips and driven on the validation routes (seed {}, {} per type; never on the test routes); the highest validation-route DS (the first on a tie) is set in every cell of {apply_to}. L2 per horizon in m.\n\n| student | {} | validation-route DS | RC | routes | ADE | FDE | L2 per horizon | samples | chosen |\n|---|---|---|---|---|---|---|---|---|---|\n",
            sel.key, sel.variant, sel.seed, v.seed, v.per_type, sel.key,
        ),
    };
    let mut sizes = cfg.students.sizes.clone();
    sizes.sort();
    sizes.dedup();
    for size in sizes {
        let chosen = crate::choose(spec, sel, size, records).ok().flatten();
        for r in records {
            let (
                CellKind::Select {
                    spec: i,
                    size: sz,
                    value,
                    ..
                },
                Some(x),
            ) = (r.kind, &r.selection)
            else {
                continue;
            };
            if (i, sz) != (spec, size) {
                continue;
            }
            let f = |v: Option<f64>| v.map_or("not finite".into(), |v| format!("{v:.3}"));
            let drive = if driven.is_some() {
                let g = |v: Option<f64>| v.map_or("not finite".into(), |v| format!("{v:.1}"));
                format!("{} | {} | {} | ", g(x.ds), g(x.rc), x.routes)
            } else {
                String::new()
            };
            s.push_str(&format!(
                "| {size} | {} | {drive}{} | {} | {} | {} | {} |\n",
                x.value,
                f(x.ade),
                f(x.fde),
                x.l2.iter()
                    .map(|v| format!("{v:.3}"))
                    .collect::<Vec<_>>()
                    .join(" / "),
                x.samples,
                if chosen == Some(value) { "**yes**" } else { "" },
            ));
        }
        if chosen.is_none() {
            s.push_str(&format!(
                "\n{size}: not chosen yet (a candidate is not done).\n"
            ));
        }
    }
    s
}
