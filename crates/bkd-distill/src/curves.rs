//! PNG curves from the run's JSONL log (`docs/training.md`, "Logs and
//! curves"), drawn with `plotters` (bitmap backend; text in DejaVu Sans,
//! embedded through the `dejavu` crate, so no system font is needed).
//!
//! - `loss.png`: every objective term's weighted contribution (weight ·
//!   value; they add up to `total`) and `total` per step; skipped
//!   (non-finite) steps are left out. The learning rate is drawn below.
//! - `val.png`: `val_loss`, ADE, FDE and the per-horizon L2 per validation;
//!   action accuracy below.
//!
//! Files are written to a temporary name and renamed over the old ones, so
//! a viewer never sees a half-drawn image.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::log::{LogContents, read_log};
use crate::{Error, Result};

/// Image width, pixels.
pub const WIDTH: u32 = 1200;
/// Image height, pixels.
pub const HEIGHT: u32 = 900;

static FONT: Once = Once::new();

/// Registers the embedded DejaVu Sans as plotters' `sans-serif` once per
/// process (every chart of this crate draws its labels with it).
pub fn register_font() {
    FONT.call_once(|| {
        // The embedded TTF is valid; a failure would only lose the labels.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Series with at most this many points are drawn with point markers.
const SPARSE_POINTS: usize = 30;

/// One named polyline.
type Series = (String, Vec<(f64, f64)>);

fn finite_range(series: &[Series], f: impl Fn(&(f64, f64)) -> f64) -> Option<(f64, f64)> {
    let mut it = series.iter().flat_map(|(_, pts)| pts.iter().map(&f));
    let first = it.next()?;
    let (lo, hi) = it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v)));
    Some(if hi > lo {
        (lo, hi)
    } else {
        // a constant series (a constant learning rate): a range around its
        // value, ±10 % of it (±0.5 around 0), not ±0.5 whatever its size
        let half = if lo != 0.0 { 0.1 * lo.abs() } else { 0.5 };
        (lo - half, hi + half)
    })
}

#[cfg(test)]
mod range_tests {
    use super::*;

    #[test]
    fn a_constant_series_gets_a_range_around_its_value() {
        let lr: Vec<Series> = vec![("lr".into(), vec![(0.0, 3e-4), (10.0, 3e-4)])];
        let (lo, hi) = finite_range(&lr, |p| p.1).unwrap();
        assert!(
            (lo - 2.7e-4).abs() < 1e-12 && (hi - 3.3e-4).abs() < 1e-12,
            "{lo} {hi}"
        );
        let zero: Vec<Series> = vec![("z".into(), vec![(0.0, 0.0)])];
        assert_eq!(finite_range(&zero, |p| p.1), Some((-0.5, 0.5)));
        let ramp: Vec<Series> = vec![("r".into(), vec![(0.0, 1.0), (1.0, 2.0)])];
        assert_eq!(finite_range(&ramp, |p| p.1), Some((1.0, 2.0)));
    }

    #[test]
    fn a_short_run_gets_one_step_label_per_step_at_most() {
        assert_eq!(x_label_count(0.0, 1.0), 2);
        assert_eq!(x_label_count(0.0, 4.0), 5);
        assert_eq!(x_label_count(0.0, 249.0), 10);
        assert_eq!(x_label_count(-0.5, 0.5), 2);
        assert_eq!(x_label_count(0.0, f64::INFINITY), 10);
    }
}

/// How many step labels the x axis of `x0..x1` gets: 10, or one per step
/// of a shorter range (plotters then picks a tick every whole step or more).
fn x_label_count(x0: f64, x1: f64) -> usize {
    let span = (x1 - x0).abs();
    if span.is_finite() {
        (span.floor() as usize + 1).clamp(2, 10)
    } else {
        10
    }
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
) -> std::result::Result<(), String> {
    let (Some((x0, x1)), Some((y0, y1))) =
        (finite_range(series, |p| p.0), finite_range(series, |p| p.1))
    else {
        area.titled(&format!("{title} (no data yet)"), ("sans-serif", 22))
            .map_err(|e| e.to_string())?;
        return Ok(());
    };
    let pad = 0.05 * (y1 - y0);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc(y_label)
        // steps are whole numbers: at most one label per step, so a short
        // run is not labelled 0 0 0 1 1 1
        .x_labels(x_label_count(x0, x1))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| {
            if *y == 0.0 || (0.01..1e4).contains(&y.abs()) {
                format!("{y:.3}")
            } else {
                format!("{y:.2e}")
            }
        })
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        // A sparse series (validation once per epoch, one point after the
        // first epoch) gets its points marked: a line needs two of them.
        if pts.len() <= SPARSE_POINTS {
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(|e| e.to_string())?;
        }
        let line = chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
            .map_err(|e| e.to_string())?;
        line.label(name.clone()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
        });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

fn render(path: &Path, panels: &[(&str, &str, Vec<Series>)]) -> Result<()> {
    register_font();
    let plot_err = |detail: String| Error::Plot {
        path: path.to_path_buf(),
        detail,
    };
    let draw = |tmp: &Path| -> Result<()> {
        let root = BitMapBackend::new(tmp, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(e.to_string()))?;
        let heights: Vec<u32> = match panels.len() {
            1 => vec![HEIGHT],
            _ => vec![HEIGHT * 2 / 3, HEIGHT - HEIGHT * 2 / 3],
        };
        let mut rest = root.clone();
        for (k, (title, y, series)) in panels.iter().enumerate() {
            let (top, bottom) = if k + 1 < panels.len() {
                rest.split_vertically(heights[k.min(heights.len() - 1)])
            } else {
                (rest.clone(), rest.clone())
            };
            draw_panel(&top, title, y, series).map_err(&plot_err)?;
            rest = bottom;
        }
        root.present().map_err(|e| plot_err(e.to_string()))
    };
    bkd_core::atomic::write_with(path, draw, |p, e| Error::io(p, e))
}

/// The loss series of a log: weighted contribution of every term (and
/// `total`) per non-skipped step, and the learning rate.
pub fn loss_series(log: &LogContents) -> (Vec<Series>, Vec<Series>) {
    let mut names: Vec<String> = Vec::new();
    for s in log.steps() {
        for k in s.terms.keys() {
            if !names.contains(k) {
                names.push(k.clone());
            }
        }
    }
    // `total` first.
    names.sort_by_key(|n| (n != "total", n.clone()));
    let terms = names
        .iter()
        .map(|n| {
            let pts = log
                .steps()
                .filter(|s| !s.skipped)
                .filter_map(|s| {
                    let v = s.terms.get(n)? * s.weights.get(n).copied().unwrap_or(1.0);
                    v.is_finite().then_some((s.step as f64, v))
                })
                .collect();
            let label = if n == "total" {
                n.clone()
            } else {
                format!("{n} (weighted)")
            };
            (label, pts)
        })
        .collect();
    let lr = vec![(
        "lr".to_string(),
        log.steps().map(|s| (s.step as f64, s.lr)).collect(),
    )];
    (terms, lr)
}

/// The gradient-norm series of a log (steps with `grad_norms`): per
/// parameter set of `crate::grad_norms::SETS`, one series per term of
/// log10 of its weighted gradient's norm there (a zero norm is left out).
pub fn grad_series(log: &LogContents) -> Vec<(&'static str, Vec<Series>)> {
    crate::grad_norms::SETS
        .iter()
        .map(|set| {
            let mut series: Vec<Series> = Vec::new();
            for s in log.steps().filter(|s| !s.skipped) {
                let Some(norms) = &s.grad_norms else {
                    continue;
                };
                for (term, per_set) in norms {
                    let Some(v) = per_set.0.get(*set).copied() else {
                        continue;
                    };
                    if !(v.is_finite() && v > 0.0) {
                        continue;
                    }
                    match series.iter_mut().find(|(n, _)| n == term) {
                        Some((_, pts)) => pts.push((s.step as f64, v.log10())),
                        None => series.push((term.clone(), vec![(s.step as f64, v.log10())])),
                    }
                }
            }
            (*set, series)
        })
        .filter(|(_, series)| !series.is_empty())
        .collect()
}

/// The validation series of a log: (`val_loss`, ADE, FDE, L2 per horizon)
/// and action accuracy, per validation.
pub fn val_series(log: &LogContents) -> (Vec<Series>, Vec<Series>) {
    let mut main: Vec<Series> = vec![
        ("val_loss".into(), Vec::new()),
        ("ADE".into(), Vec::new()),
        ("FDE".into(), Vec::new()),
    ];
    let mut acc: Vec<Series> = vec![("action accuracy".into(), Vec::new())];
    let ok = |v: f64| v.is_finite();
    for v in log.vals() {
        let x = v.step as f64;
        let m = &v.metrics;
        for (i, y) in [m.val_loss, m.ade, m.fde].into_iter().enumerate() {
            if ok(y) {
                main[i].1.push((x, y));
            }
        }
        for (t, y) in m.l2.iter().enumerate() {
            let name = format!("L2 @ {} s", crate::metrics::horizon_s(t));
            if !main.iter().any(|(n, _)| *n == name) {
                main.push((name.clone(), Vec::new()));
            }
            if ok(*y) {
                let s = main
                    .iter_mut()
                    .find(|(n, _)| *n == name)
                    .expect("just added");
                s.1.push((x, *y));
            }
        }
        if ok(m.action_accuracy) {
            acc[0].1.push((x, m.action_accuracy));
        }
    }
    (main, acc)
}

/// Draws `loss.png` and `val.png` into `out_dir` from a log already read,
/// and `grads.png` (per-term gradient norms per parameter set,
/// [`grad_series`]) when the log has any.
pub fn draw(log: &LogContents, out_dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let (terms, lr) = loss_series(log);
    let loss = out_dir.join("loss.png");
    render(
        &loss,
        &[
            ("training objective", "loss", terms),
            ("learning rate", "lr", lr),
        ],
    )?;
    let (main, acc) = val_series(log);
    let val = out_dir.join("val.png");
    render(
        &val,
        &[
            ("validation (open loop)", "metres / val_loss", main),
            ("action accuracy", "share", acc),
        ],
    )?;
    let mut files = vec![loss, val];
    let grads = grad_series(log);
    if !grads.is_empty() {
        let titles: Vec<String> = grads
            .iter()
            .map(|(set, _)| format!("gradient norm on {set}, per weighted term"))
            .collect();
        let panels: Vec<(&str, &str, Vec<Series>)> = grads
            .into_iter()
            .zip(&titles)
            .map(|((_, series), title)| (title.as_str(), "log10 norm", series))
            .collect();
        let path = out_dir.join("grads.png");
        render(&path, &panels)?;
        files.push(path);
    }
    Ok(files)
}

/// Reads the log at `log_path` and redraws the curves into `out_dir`.
pub fn refresh(log_path: &Path, out_dir: &Path) -> Result<Vec<PathBuf>> {
    draw(&read_log(log_path)?, out_dir)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::{LogWriter, StepRecord, ValRecord};
    use crate::metrics::OpenLoopMetrics;
    use crate::objective::ObjectivePart;

    #[test]
    fn draws_pngs_from_a_log() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("log.jsonl");
        let mut w = LogWriter::create(&log).unwrap();
        for k in 0..40u64 {
            let v = 2.0 / (1.0 + k as f64 * 0.1);
            let parts = [
                ObjectivePart {
                    name: "total",
                    weight: 1.0,
                    value: if k == 7 { f64::NAN } else { v + 0.1 },
                },
                ObjectivePart {
                    name: "l_task",
                    weight: 1.0,
                    value: v,
                },
                ObjectivePart {
                    name: "l_z",
                    weight: 0.1,
                    value: 1.0,
                },
            ];
            let skip = (k == 7).then(|| "total".to_string());
            let norms = (k % 5 == 0).then(|| {
                let set = |b: f64| {
                    [("backbone".to_string(), b), ("heads".to_string(), 2.0 * b)]
                        .into_iter()
                        .collect()
                };
                [
                    ("l_task".to_string(), set(1.0)),
                    ("l_z".to_string(), set(0.0)),
                ]
                .into_iter()
                .collect()
            });
            w.step(StepRecord::new(
                k,
                (k / 10) as usize,
                (k % 10) as usize,
                &parts,
                1e-4,
                1.0,
                50.0,
                2.0,
                skip,
                norms,
            ))
            .unwrap();
            if k % 10 == 9 {
                let mut m = OpenLoopMetrics::empty(4);
                m.samples = 8;
                m.val_loss = v;
                m.ade = v / 2.0;
                m.fde = v;
                m.l2 = vec![v / 4.0, v / 3.0, v / 2.0, v];
                m.action_accuracy = 0.5;
                w.val(ValRecord {
                    step: k + 1,
                    epoch: (k / 10) as usize,
                    metrics: m,
                })
                .unwrap();
            }
        }
        let files = refresh(&log, &dir.path().join("curves")).unwrap();
        for f in &files {
            let bytes = std::fs::read(f).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{}", f.display());
            let img = image::load_from_memory(&bytes).unwrap();
            assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
            // Something other than the white background was drawn.
            let rgb = img.to_rgb8();
            let inked = rgb.pixels().filter(|p| p.0 != [255, 255, 255]).count();
            assert!(inked > 10_000, "{}: {inked} inked pixels", f.display());
        }
        let (terms, _) = loss_series(&read_log(&log).unwrap());
        assert_eq!(terms[0].0, "total");
        // The skipped step is left out of every term.
        assert!(terms.iter().all(|(_, p)| p.iter().all(|(x, _)| *x != 7.0)));
        let z = terms.iter().find(|(n, _)| n.starts_with("l_z")).unwrap();
        assert!((z.1[0].1 - 0.1).abs() < 1e-12);
        // No leftovers.
        let names: Vec<String> = std::fs::read_dir(dir.path().join("curves"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 3, "{names:?}");
        // Gradient norms: log10, zero norms left out, one panel per set.
        let g = grad_series(&read_log(&log).unwrap());
        assert_eq!(
            g.iter().map(|(s, _)| *s).collect::<Vec<_>>(),
            ["backbone", "heads"]
        );
        let heads = &g[1].1;
        assert_eq!(heads.len(), 1, "l_z's zero norm is left out");
        assert_eq!(heads[0].1.len(), 8);
        assert!((heads[0].1[0].1 - 2f64.log10()).abs() < 1e-12);
        // An empty log draws placeholders, no error.
        draw(&LogContents::default(), &dir.path().join("empty")).unwrap();
    }

    /// One validation (a run after its first epoch) is drawn as a marker:
    /// the series' colour appears in the validation panel.
    #[test]
    fn a_single_validation_point_is_visible() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("log.jsonl");
        let mut w = LogWriter::create(&log).unwrap();
        let mut m = OpenLoopMetrics::empty(4);
        m.samples = 8;
        (m.val_loss, m.ade, m.fde, m.action_accuracy) = (0.8, 0.4, 0.9, 0.5);
        m.l2 = vec![0.1, 0.2, 0.3, 0.4];
        w.val(ValRecord {
            step: 858,
            epoch: 0,
            metrics: m,
        })
        .unwrap();
        let files = refresh(&log, &dir.path().join("curves")).unwrap();
        let val = files.iter().find(|f| f.ends_with("val.png")).unwrap();
        let img = image::open(val).unwrap().to_rgb8();
        let first = Palette99::pick(0).to_rgba();
        let want = [first.0, first.1, first.2];
        // outside the legend (its right-hand 20 %): the plotted point
        let marked = img
            .enumerate_pixels()
            .filter(|(x, _, p)| *x < WIDTH * 4 / 5 && p.0 == want)
            .count();
        assert!(marked >= 20, "{marked} pixels of the series' colour");
    }
}
