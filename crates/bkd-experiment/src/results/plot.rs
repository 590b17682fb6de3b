//! `ds_vs_params.png`: driving score against parameters, one line per
//! variant, the teacher as a point, the blind floor and the oracle ceiling
//! as dashed lines where driven (plotters with the embedded DejaVu font, as
//! bkd-distill's curves draw).

use std::path::Path;

use plotters::prelude::*;

use super::Row;
use crate::{ExperimentError, Result};
use bkd_distill::objective::Variant;

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    bkd_distill::Error::Plot {
        path: path.to_path_buf(),
        detail: e.to_string(),
    }
    .into()
}

/// Draws DS (mean ± std over seeds) against parameters (millions), one
/// line per variant, the teacher as a point, and `floors` (the blind
/// floor's and the oracle ceiling's DS on the same routes) as dashed
/// lines. Variants of one size are set apart by 1 % of the axis each, so
/// that their points do not hide one another; the legend sits in the upper
/// left, above the ceiling and left of the presets' sizes.
pub fn plot(rows: &[Row], floors: Option<(f64, f64)>, path: &Path) -> Result<()> {
    bkd_distill::curves::register_font();
    let draw = |tmp: &Path| -> Result<()> {
        let root = BitMapBackend::new(tmp, (1000, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
        let xs: Vec<f64> = rows.iter().map(|r| r.parameters as f64 / 1e6).collect();
        let x1 = xs.iter().cloned().fold(1.0f64, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&root)
            .caption("Driving score against parameters", ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x1, 0.0..105.0)
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("parameters (millions)")
            .y_desc("driving score")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| plot_err(path, e))?;
        let mut variants: Vec<Variant> = Vec::new();
        for r in rows.iter().filter(|r| !r.teacher) {
            if !variants.contains(&r.variant) {
                variants.push(r.variant);
            }
        }
        if let Some((floor, ceiling)) = floors {
            for (label, y, color) in [
                ("oracle ceiling", ceiling, RGBColor(30, 120, 30)),
                ("blind floor", floor, RGBColor(190, 40, 40)),
            ] {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(0.0, y), (x1, y)],
                        6,
                        4,
                        color.stroke_width(2),
                    ))
                    .map_err(|e| plot_err(path, e))?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("{label} {y:.1}"),
                        (x1 * 0.80, y + 1.0),
                        ("sans-serif", 14).into_font().color(&color),
                    )))
                    .map_err(|e| plot_err(path, e))?;
            }
        }
        let mut series: Vec<(String, Vec<&Row>, RGBAColor)> = variants
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let mut pts: Vec<&Row> = rows
                    .iter()
                    .filter(|r| !r.teacher && r.variant == *v)
                    .collect();
                pts.sort_by_key(|r| r.parameters);
                (v.name().to_string(), pts, Palette99::pick(k).to_rgba())
            })
            .collect();
        if let Some(t) = rows.iter().find(|r| r.teacher) {
            series.push((format!("teacher {}", t.size), vec![t], BLACK.to_rgba()));
        }
        let n_series = series.len();
        for (k, (name, pts, color)) in series.iter().enumerate() {
            // the k-th series 1 % of the axis right of the previous one,
            // the whole set centred on the true size
            let dx = (k as f64 - (n_series as f64 - 1.0) / 2.0) * 0.01 * x1;
            let xy: Vec<(f64, f64)> = pts
                .iter()
                .filter_map(|r| {
                    r.stats
                        .get("ds")
                        .map(|d| (r.parameters as f64 / 1e6 + dx, d.0))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(xy.clone(), color.stroke_width(2)))
                .map_err(|e| plot_err(path, e))?
                .label(name.clone())
                .legend({
                    let c = *color;
                    move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            chart
                .draw_series(xy.iter().map(|p| Circle::new(*p, 5, color.filled())))
                .map_err(|e| plot_err(path, e))?;
            for r in pts {
                if let Some((m, Some(sd))) = r.stats.get("ds") {
                    let x = r.parameters as f64 / 1e6 + dx;
                    chart
                        .draw_series(std::iter::once(PathElement::new(
                            vec![(x, m - sd), (x, m + sd)],
                            color.stroke_width(2),
                        )))
                        .map_err(|e| plot_err(path, e))?;
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        root.present().map_err(|e| plot_err(path, e))
    };
    bkd_core::atomic::write_with(path, draw, ExperimentError::io)
}
