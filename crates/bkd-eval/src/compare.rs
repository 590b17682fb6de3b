//! Reports as markdown ([`report_markdown`] for one `eval.md`, [`compare`]
//! for a table across evaluations) and a bar chart of driving score and
//! collisions per km per model ([`compare_png`], plotters with the embedded
//! DejaVu font as `bkd_distill::curves` draws).

use std::collections::BTreeMap;
use std::path::Path;

use plotters::prelude::*;

use crate::{Error, EvalReport, Result, route_ds_spread};
use bkd_distill::metrics::{OpenLoopMetrics, horizon_s};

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
    refs: &crate::ReferenceReport,
    model: &BTreeMap<String, bkd_sim::metrics::Summary>,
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

/// One bar panel's data: a value per model, an optional error half-width
/// per model, and horizontal reference lines (label, value).
struct Panel<'a> {
    title: &'a str,
    values: Vec<Option<f64>>,
    errors: Vec<Option<f64>>,
    lines: Vec<(String, f64, RGBColor)>,
}

/// `name` cut into lines of at most `width` characters (at spaces or `-`
/// where possible), for labels under narrow bars.
fn wrap(name: &str, width: usize) -> Vec<String> {
    let mut lines = vec![];
    let mut cur = String::new();
    for word in name.split_inclusive([' ', '-', '(']) {
        let len = word.trim_end().chars().count();
        if cur.chars().count() + len > width && !cur.is_empty() {
            lines.push(cur.trim_end().to_string());
            cur = String::new();
        }
        if len > width {
            let chars: Vec<char> = word.trim_end().chars().collect();
            for chunk in chars.chunks(width) {
                lines.push(chunk.iter().collect());
            }
        } else {
            cur.push_str(word);
        }
    }
    if !cur.trim().is_empty() {
        lines.push(cur.trim_end().to_string());
    }
    lines
}

fn bars<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    p: &Panel<'_>,
    names: &[String],
) -> std::result::Result<(), String> {
    let top = p
        .values
        .iter()
        .zip(&p.errors)
        .filter_map(|(v, e)| v.map(|v| v + e.unwrap_or(0.0)))
        .chain(p.lines.iter().map(|l| l.1))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top * 1.18 } else { 1.0 };
    let n = names.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(p.title, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(70)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..n as f64, 0f64..top)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_label_formatter(&|y| format!("{y:.1}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (k, (label, y, color)) in p.lines.iter().enumerate() {
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, *y), (n as f64, *y)],
                6,
                4,
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?;
        // the first line's label above it, the next ones' below, so two
        // close lines keep readable labels
        let dy = if k == 0 { 0.05 } else { -0.01 };
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{label} {y:.1}"),
                (0.02, *y + top * dy),
                ("sans-serif", 13).into_font().color(color),
            )))
            .map_err(|e| e.to_string())?;
    }
    for (i, v) in p.values.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let (x0, x1) = (i as f64 + 0.2, i as f64 + 0.8);
        let xm = i as f64 + 0.5;
        let label = match v {
            Some(v) if v.is_finite() => {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0, 0.0), (x1, *v)],
                        color.filled(),
                    )))
                    .map_err(|e| e.to_string())?;
                if let Some(e) = p.errors[i].filter(|e| e.is_finite() && *e > 0.0) {
                    let (lo, hi) = ((v - e).max(0.0), v + e);
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(xm, lo), (xm, hi)],
                            BLACK.stroke_width(2),
                        )))
                        .map_err(|e| e.to_string())?;
                    for y in [lo, hi] {
                        chart
                            .draw_series(std::iter::once(PathElement::new(
                                vec![(xm - 0.08, y), (xm + 0.08, y)],
                                BLACK.stroke_width(2),
                            )))
                            .map_err(|e| e.to_string())?;
                    }
                }
                format!("{v:.2}")
            }
            _ => "-".into(),
        };
        chart
            .draw_series(std::iter::once(Text::new(
                label,
                (x0, v.filter(|v| v.is_finite()).unwrap_or(0.0) + top * 0.02),
                ("sans-serif", 14).into_font().color(&BLACK),
            )))
            .map_err(|e| e.to_string())?;
    }
    // model names under their bars, wrapped to the bar's width
    // (the plotting area's pixel range is in the backend's coordinates,
    // `area`'s drawing in its own: subtract its origin)
    let plot = chart.plotting_area();
    let (px0, ys) = plot.get_pixel_range();
    let (ax, ay) = area.get_base_pixel();
    let per = (px0.end - px0.start) as f64 / n as f64;
    let chars = ((per / 7.5) as usize).max(6);
    for (i, name) in names.iter().enumerate() {
        for (k, line) in wrap(name, chars).iter().take(4).enumerate() {
            area.draw(&Text::new(
                line.clone(),
                (
                    px0.start - ax + (per * i as f64 + 4.0) as i32,
                    ys.end - ay + 6 + 15 * k as i32,
                ),
                ("sans-serif", 13).into_font().color(&BLACK),
            ))
            .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// Paired SE of each report's per-route DS minus the first report's, on
/// the routes both drove (`None` for the first, and where fewer than two
/// routes are shared).
fn paired_se_against_first(reports: &[(String, EvalReport)]) -> Vec<Option<f64>> {
    let scores = |r: &EvalReport| -> BTreeMap<usize, f64> {
        r.closed_loop
            .as_ref()
            .map(|c| c.routes.iter().map(|x| (x.id, x.driving_score)).collect())
            .unwrap_or_default()
    };
    let Some((_, first)) = reports.first() else {
        return vec![];
    };
    let base = scores(first);
    reports
        .iter()
        .enumerate()
        .map(|(i, (_, r))| {
            if i == 0 {
                return None;
            }
            let d: Vec<f64> = scores(r)
                .iter()
                .filter_map(|(k, v)| base.get(k).map(|b| v - b))
                .collect();
            crate::references::standard_error(&d)
        })
        .collect()
}

/// A PNG with two bar panels: closed-loop driving score and collisions per
/// km, one bar per `(label, report)` (a report without closed loop shows
/// `-`), the model names wrapped under their bars. The DS bars carry the
/// paired per-route SE of each model's DS minus the first model's as error
/// bars, and the blind floor and the oracle ceiling of the first report
/// that has them are drawn as dashed lines. Written to a temporary name and
/// renamed.
pub fn compare_png(reports: &[(String, EvalReport)], path: &Path) -> Result<()> {
    bkd_distill::curves::register_font();
    let names: Vec<String> = reports.iter().map(|(n, _)| n.clone()).collect();
    let get = |g: fn(&bkd_sim::metrics::Summary) -> f64| -> Vec<Option<f64>> {
        reports
            .iter()
            .map(|(_, r)| r.closed_loop.as_ref().map(|c| g(&c.summary)))
            .collect()
    };
    let refs = reports
        .iter()
        .find_map(|(_, r)| r.closed_loop.as_ref().and_then(|c| c.references.as_ref()));
    let mut lines = vec![];
    if let Some(r) = refs {
        lines.push((
            "oracle ceiling".to_string(),
            r.ceiling.driving_score,
            RGBColor(30, 120, 30),
        ));
        lines.push((
            "blind floor".to_string(),
            r.floor.driving_score,
            RGBColor(190, 40, 40),
        ));
    }
    let ds = Panel {
        title: "driving score (closed loop, synthetic; bars: paired SE vs the first model)",
        values: get(|s| s.driving_score),
        errors: paired_se_against_first(reports),
        lines,
    };
    let coll = Panel {
        title: "collisions / km",
        values: get(|s| s.collisions_per_km),
        errors: vec![None; reports.len()],
        lines: vec![],
    };
    let width = (260 * reports.len().max(3)) as u32;
    let err = |detail: String| Error::Plot {
        path: path.to_path_buf(),
        detail,
    };
    bkd_core::atomic::write_with(
        path,
        |tmp| {
            let root = BitMapBackend::new(tmp, (width, 880)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
            let (a, b) = root.split_vertically(440);
            bars(&a, &ds, &names).map_err(err)?;
            bars(&b, &coll, &names).map_err(err)?;
            root.present().map_err(|e| err(e.to_string()))
        },
        |p, e| Error::io(p, e),
    )
}

#[cfg(test)]
mod tests {
    use super::wrap;

    #[test]
    fn labels_wrap_to_the_bar_width_and_keep_every_character() {
        let name = "student-bucketkd (bucketkd): tcp-5.4m seed 2";
        let lines = wrap(name, 12);
        assert!(lines.iter().all(|l| l.chars().count() <= 12), "{lines:?}");
        let joined: String = lines.concat().split_whitespace().collect();
        let want: String = name.split_whitespace().collect();
        assert_eq!(joined, want);
        assert_eq!(wrap("short", 12), ["short"]);
        assert_eq!(wrap("abcdefghij", 4), ["abcd", "efgh", "ij"]);
        assert_eq!(wrap("abcd efgh", 4), ["abcd", "efgh"]);
    }
}
