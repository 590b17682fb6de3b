//! Reports as markdown ([`report_markdown`] for one `eval.md`, [`compare`]
//! for a table across evaluations) and a bar chart of driving score and
//! collisions per km per model ([`compare_png`], plotters with the embedded
//! DejaVu font as `crate::curves` draws).

use std::path::Path;

use plotters::prelude::*;

use super::{EvalReport, route_ds_spread};
use crate::metrics::{OpenLoopMetrics, horizon_s};
use crate::{Error, Result};

fn f(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "-".into()
    }
}

fn metrics_rows(t: &mut String, name: &str, m: &OpenLoopMetrics) {
    let l2: Vec<String> = m.l2.iter().map(|x| f(*x, 3)).collect();
    t.push_str(&format!(
        "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
        m.samples,
        f(m.val_loss, 4),
        f(m.wp_l1, 3),
        l2.join(" / "),
        f(m.ade, 3),
        f(m.fde, 3),
        f(m.action_accuracy, 3),
        f(m.throttle_l1, 3),
        f(m.steer_l1, 3),
        f(m.brake_l1, 3),
    ));
}

/// One report as markdown (`eval.md`).
pub fn report_markdown(r: &EvalReport) -> String {
    let m = &r.model;
    let mut t = format!(
        "# Evaluation: {}\n\n| | |\n|---|---|\n| parameters | {} |\n| input | {}×{} |\n| weights | `{}` (FNV-1a {}) |\n| device | {} |\n| commit | {} |\n\n",
        m.name,
        m.parameters,
        m.config.image_height,
        m.config.image_width,
        m.weights.display(),
        m.weights_fnv1a64,
        r.device,
        r.commit
    );
    if let Some(o) = &r.open_loop {
        let h: Vec<String> = o
            .all
            .l2
            .iter()
            .enumerate()
            .map(|(i, _)| format!("{} s", horizon_s(i)))
            .collect();
        t.push_str(&format!(
            "## Open loop ({} clips)\n\nSafety-relevant frames: a walker or vehicle within {} m of the predicted path ({} frames) or a red light affecting the ego ({} frames).\n\n\
| frames | samples | val_loss | wp L1 m | L2 m ({}) | ADE m | FDE m | action acc | throttle L1 | steer L1 | brake L1 |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
            o.clips.len(),
            o.safety_radius_m,
            o.frames_near_agent,
            o.frames_red_light,
            h.join(" / ")
        ));
        metrics_rows(&mut t, "all", &o.all);
        metrics_rows(&mut t, "safety-relevant", &o.safety);
        if let Some(st) = &o.start_from_stop {
            metrics_rows(&mut t, "start from stop", &st.start);
            let pct = |v: f64| {
                if v.is_finite() {
                    format!("{:.1} %", 100.0 * v)
                } else {
                    "-".into()
                }
            };
            t.push_str(&format!(
                "
Start from stop (ego below {} m/s; \"moves\" = the trajectory's desired speed ≥ the controller's brake speed {} m/s): the expert moves off on {} frames and the model with it on **{}** of them; the expert stays on {} frames and the model stays on {} of them.
",
                st.stopped_speed_mps,
                st.brake_speed_mps,
                st.start_frames,
                pct(st.start_recall),
                st.hold_frames,
                pct(st.hold_rate)
            ));
        }
        if !o.skipped.is_empty() {
            let s: Vec<String> = o.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
            t.push_str(&format!("\nSkipped by the reader: {}.\n", s.join(", ")));
        }
        t.push('\n');
    }
    if let Some(c) = &r.closed_loop {
        let s = &c.summary;
        let spread = route_ds_spread(c)
            .map(|(_, sd)| format!(" (± {sd:.2} across routes)"))
            .unwrap_or_default();
        t.push_str(&format!(
            "## Closed loop (synthetic bkd-sim routes, not CARLA)\n\nCamera {}×{}, {}, route seed {}, {} per type; folder `{}`.\n\n\
| metric | value |\n|---|---|\n| driving score | {}{spread} |\n| route completion | {} |\n| infraction score | {} |\n| success rate | {} % |\n| collisions / km | {} |\n| infractions / km | {} |\n| km driven | {} |\n| routes | {} / {} |\n\n\
| scenario | DS | RC | IS | success % | coll/km | infr/km |\n|---|---|---|---|---|---|---|\n",
            c.camera[0],
            c.camera[1],
            c.control,
            c.route_seed,
            c.per_type,
            c.dir.display(),
            f(s.driving_score, 2),
            f(s.route_completion, 2),
            f(s.infraction_score, 3),
            f(s.success_rate, 1),
            f(s.collisions_per_km, 3),
            f(s.infractions_per_km, 3),
            f(s.km_driven, 3),
            s.routes_run,
            s.routes_total
        ));
        for (k, v) in &c.per_scenario {
            t.push_str(&format!(
                "| {k} | {} | {} | {} | {} | {} | {} |\n",
                f(v.driving_score, 2),
                f(v.route_completion, 2),
                f(v.infraction_score, 3),
                f(v.success_rate, 1),
                f(v.collisions_per_km, 3),
                f(v.infractions_per_km, 3)
            ));
        }
        if let Some(refs) = &c.references {
            t.push_str(&references_markdown(refs, &c.per_scenario));
        }
        let failed: Vec<String> = c
            .routes
            .iter()
            .filter_map(|x| x.error.as_ref().map(|e| format!("route {}: {e}", x.id)))
            .collect();
        if !failed.is_empty() {
            t.push_str(&format!(
                "\nRoutes scored 0 because they failed: {}.\n",
                failed.join("; ")
            ));
        }
        t.push('\n');
    }
    if let Some(l) = &r.latency {
        let b = |x: Option<f64>| x.map_or("-".to_string(), |v| f(v, 2));
        t.push_str(&format!(
            "## Cost (batch 1, {} path, {}, {} threads)\n\n| precision | median ms | p90 ms | iters |\n|---|---|---|---|\n| fp32 | {} | {} | {} |\n| bf16 | {} | {} | {} |\n",
            l.path,
            l.device,
            l.threads,
            f(l.fp32.median_ms, 2),
            f(l.fp32.p90_ms, 2),
            l.fp32.iters,
            b(l.bf16.as_ref().map(|s| s.median_ms)),
            b(l.bf16.as_ref().map(|s| s.p90_ms)),
            l.bf16.as_ref().map_or("-".into(), |s| s.iters.to_string()),
        ));
        if let Some(why) = &l.bf16_unavailable {
            t.push_str(&format!("\nbf16 not measured: {why}.\n"));
        }
    }
    t
}

/// The floor/ceiling section of `eval.md`: the model's share of
/// floor→ceiling with its paired SE, and DS per scenario type beside both
/// references.
fn references_markdown(
    refs: &super::ReferenceReport,
    model: &std::collections::BTreeMap<String, bkd_sim::metrics::Summary>,
) -> String {
    let p = &refs.position;
    let share = p
        .share
        .map_or("n/a (ceiling not above floor)".into(), |x| f(x, 3));
    let se = p.above_floor_se.map_or("-".into(), |x| f(x, 2));
    let mut t = format!(
        "\n### Between the blind floor and the oracle ceiling (privileged references, same routes and controller)\n\n| | DS |\n|---|---|\n| blind floor | {} |\n| oracle ceiling | {} |\n| this model | {} |\n| DS − floor (paired SE) | {} ({se}) |\n| share of floor→ceiling | {share} |\n\n| scenario | blind floor DS | model DS | oracle ceiling DS |\n|---|---|---|---|\n",
        f(p.floor, 2),
        f(p.ceiling, 2),
        f(p.ds, 2),
        f(p.above_floor, 2),
    );
    for (k, fl) in &refs.floor_per_scenario {
        let m = model.get(k).map_or("-".into(), |v| f(v.driving_score, 2));
        let c = refs
            .ceiling_per_scenario
            .get(k)
            .map_or("-".into(), |v| f(v.driving_score, 2));
        t.push_str(&format!(
            "| {k} | {} | {m} | {c} |\n",
            f(fl.driving_score, 2)
        ));
    }
    t
}

/// One markdown table across evaluations, a row per `(label, report)`:
/// parameters, open-loop val_loss / ADE / FDE / action accuracy on all and
/// on safety-relevant frames, closed-loop DS (± spread across routes), its
/// share of the blind floor → oracle ceiling (where driven), RC,
/// IS, success, collisions/km, infractions/km, fp32 / bf16 median latency.
/// Missing parts show as `-`.
pub fn compare(reports: &[(String, EvalReport)]) -> String {
    let mut t = String::from(
        "| model | params | val_loss | ADE m | FDE m | action acc | safety val_loss | safety ADE m | safety FDE m | DS | share floor→ceiling | RC | IS | success % | coll/km | infr/km | fp32 ms | bf16 ms |\n\
|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let dash = || "-".to_string();
    for (name, r) in reports {
        let ol = r.open_loop.as_ref();
        let a = |g: fn(&OpenLoopMetrics) -> f64, d| ol.map_or_else(dash, |o| f(g(&o.all), d));
        let s = |g: fn(&OpenLoopMetrics) -> f64, d| ol.map_or_else(dash, |o| f(g(&o.safety), d));
        let cl = r.closed_loop.as_ref();
        let c = |g: fn(&bkd_sim::metrics::Summary) -> f64, d| {
            cl.map_or_else(dash, |c| f(g(&c.summary), d))
        };
        let ds = cl.map_or_else(dash, |c| match route_ds_spread(c) {
            Some((_, sd)) if c.routes.len() > 1 => {
                format!("{} ± {}", f(c.summary.driving_score, 2), f(sd, 2))
            }
            _ => f(c.summary.driving_score, 2),
        });
        let share = cl
            .and_then(|c| c.references.as_ref())
            .and_then(|r| r.position.share)
            .map_or_else(dash, |x| f(x, 3));
        let lat = r.latency.as_ref();
        t.push_str(&format!(
            "| {name} | {:.2}M | {} | {} | {} | {} | {} | {} | {} | {ds} | {share} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.model.parameters as f64 / 1e6,
            a(|m| m.val_loss, 4),
            a(|m| m.ade, 3),
            a(|m| m.fde, 3),
            a(|m| m.action_accuracy, 3),
            s(|m| m.val_loss, 4),
            s(|m| m.ade, 3),
            s(|m| m.fde, 3),
            c(|m| m.route_completion, 2),
            c(|m| m.infraction_score, 3),
            c(|m| m.success_rate, 1),
            c(|m| m.collisions_per_km, 3),
            c(|m| m.infractions_per_km, 3),
            lat.map_or_else(dash, |l| f(l.fp32.median_ms, 2)),
            lat.and_then(|l| l.bf16.as_ref())
                .map_or_else(dash, |b| f(b.median_ms, 2)),
        ));
    }
    t
}

fn bars<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    names: &[String],
    values: &[Option<f64>],
) -> std::result::Result<(), String> {
    let top = values
        .iter()
        .flatten()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top * 1.15 } else { 1.0 };
    let n = names.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..n as f64, 0f64..top)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_label_formatter(&|y| format!("{y:.2}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (name, v)) in names.iter().zip(values).enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let x0 = i as f64 + 0.15;
        let x1 = i as f64 + 0.85;
        let label = match v {
            Some(v) if v.is_finite() => {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0, 0.0), (x1, *v)],
                        color.filled(),
                    )))
                    .map_err(|e| e.to_string())?;
                format!("{name}: {v:.2}")
            }
            _ => format!("{name}: -"),
        };
        chart
            .draw_series(std::iter::once(Text::new(
                label,
                (x0, top * 0.97),
                ("sans-serif", 14).into_font().color(&BLACK),
            )))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A PNG with two bar panels: closed-loop driving score and collisions per
/// km, one bar per `(label, report)` (a report without closed loop shows
/// `-`). Written to a temporary name and renamed.
pub fn compare_png(reports: &[(String, EvalReport)], path: &Path) -> Result<()> {
    crate::curves::register_font();
    let names: Vec<String> = reports.iter().map(|(n, _)| n.clone()).collect();
    let get = |g: fn(&bkd_sim::metrics::Summary) -> f64| -> Vec<Option<f64>> {
        reports
            .iter()
            .map(|(_, r)| r.closed_loop.as_ref().map(|c| g(&c.summary)))
            .collect()
    };
    let ds = get(|s| s.driving_score);
    let coll = get(|s| s.collisions_per_km);
    let width = (240 * reports.len().max(2)) as u32;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}.png", std::process::id()));
    let err = |detail: String| Error::Plot {
        path: path.to_path_buf(),
        detail,
    };
    {
        let root = BitMapBackend::new(&tmp, (width, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let (a, b) = root.split_vertically(400);
        bars(&a, "driving score (closed loop, synthetic)", &names, &ds).map_err(err)?;
        bars(&b, "collisions / km", &names, &coll).map_err(err)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
