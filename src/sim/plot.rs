//! SVG figures of a quarter-car study in the style of thesis Figures 3.14-3.27: metrics against body
//! mass with CMI and VMI on the same axes, and time responses side by side.
//!
//! Text: plotters is built without its `ttf` / `ab_glyph` features, so it measures text with its
//! fixed "naive" estimate and the SVG backend writes `<text>` elements that the viewer renders
//! with its own sans-serif font. Output bytes then depend only on the data, not on the fonts
//! installed on the machine that ran benchproc.

use super::Study;
use super::quarter_car::{RoadInput, Trace};
use anyhow::anyhow;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

type DynResult<T> = Result<T, Box<dyn std::error::Error>>;
/// (file key, title, axis label, accessor) of one metric figure.
type MetricSpec<R> = (&'static str, &'static str, &'static str, fn(&R) -> f64);

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 90, 180),
    RGBColor(200, 40, 40),
    RGBColor(40, 140, 60),
    RGBColor(150, 80, 170),
    RGBColor(220, 130, 0),
    RGBColor(90, 90, 90),
];

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo { 0.08 * (hi - lo) } else { 0.1 * hi.abs().max(1e-9) };
    (lo - pad, hi + pad)
}

/// Metric against body mass, one line per configuration (Figures 3.15, 3.18, 3.21-3.27).
fn metric_figure(path: &Path, title: &str, y_desc: &str, series: &[(String, Vec<(f64, f64)>)]) -> DynResult<()> {
    let root = SVGBackend::new(path, (640, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let (x0, x1) = range_of(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)));
    let (y0, y1) = range_of(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("vehicle body mass m2 (kg)")
        .y_desc(y_desc)
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.9)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

/// Body displacement, body acceleration and the device's inertance `b(t)` (rows), one column per
/// configuration (Figures 3.14, 3.17, 3.20, plus the inertance the VMI flywheel presented).
fn response_figure(path: &Path, title: &str, traces: &[(&str, &Trace)]) -> DynResult<()> {
    let cols = traces.len().max(1);
    let root = SVGBackend::new(path, (420 * cols as u32, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 17))?;
    let panels = root.split_evenly((3, cols));
    let t_max = traces.iter().filter_map(|(_, t)| t.time_s.last().copied()).fold(0.0, f64::max).max(1e-6);
    let disp_range = range_of(traces.iter().flat_map(|(_, t)| t.body_displacement_m.iter().copied()));
    let acc_range = range_of(traces.iter().flat_map(|(_, t)| t.body_accel_m_per_s2.iter().copied()));
    let b_range = range_of(traces.iter().flat_map(|(_, t)| t.inertance_kg.iter().copied()));
    for (j, (name, tr)) in traces.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        for (row, (ys, (lo, hi), desc)) in [
            (&tr.body_displacement_m, disp_range, "body displacement x2 (m)"),
            (&tr.body_accel_m_per_s2, acc_range, "body acceleration (m/s^2)"),
            (&tr.inertance_kg, b_range, "inertance b (kg)"),
        ]
        .into_iter()
        .enumerate()
        {
            let letter = ["a", "b", "c", "d", "e", "f", "g", "h", "i", "j", "k", "l"][(row * cols + j) % 12];
            let mut chart = ChartBuilder::on(&panels[row * cols + j])
                .caption(format!("({letter}) {name}"), ("sans-serif", 14))
                .margin(8)
                .x_label_area_size(35)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_max, lo..hi)?;
            chart.configure_mesh().x_desc("time (s)").y_desc(desc).light_line_style(WHITE.mix(0.0)).draw()?;
            chart.draw_series(LineSeries::new(
                tr.time_s.iter().copied().zip(ys.iter().copied()),
                color.stroke_width(1),
            ))?;
        }
    }
    root.present()?;
    Ok(())
}

/// Write every figure of the study into `dir`; returns the files written.
pub fn write_figures(dir: &Path, study: &Study, inputs: &[RoadInput]) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut configs: Vec<String> = Vec::new();
    for r in &study.rows {
        if !configs.contains(&r.config) {
            configs.push(r.config.clone());
        }
    }
    let metrics: [MetricSpec<super::MetricRow>; 3] = [
        ("a_w", "weighted r.m.s. body acceleration a_w", "a_w (m/s^2)", |r| r.metrics.body_accel_rms_m_per_s2),
        ("eta_w", "weighted road handling index eta_w", "eta_w", |r| r.metrics.road_handling_rms),
        ("d_w", "weighted suspension deflection D_w", "D_w (m)", |r| r.metrics.deflection_rms_m),
    ];
    for input in inputs {
        for (key, title, y_desc, get) in &metrics {
            let series: Vec<(String, Vec<(f64, f64)>)> = configs
                .iter()
                .map(|c| {
                    let mut pts: Vec<(f64, f64)> = study
                        .rows
                        .iter()
                        .filter(|r| &r.config == c && r.input == input.name())
                        .map(|r| (r.m2_kg, get(r)))
                        .collect();
                    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                    (c.clone(), pts)
                })
                .collect();
            let path = dir.join(format!("{key}_{}.svg", input.name()));
            metric_figure(&path, &format!("{title}, {} input", input.name()), y_desc, &series)
                .map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))?;
            written.push(path);
        }
        let traces: Vec<(&str, &Trace)> =
            study.traces.iter().filter(|(_, i, _)| i == input.name()).map(|(c, _, t)| (c.as_str(), t)).collect();
        if !traces.is_empty() {
            let path = dir.join(format!("response_{}.svg", input.name()));
            response_figure(&path, &format!("{} input response", input.name()), &traces)
                .map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))?;
            written.push(path);
        }
    }
    let combined: [MetricSpec<super::CombinedRow>; 3] = [
        ("j1", "ride comfort J1 over the inputs", "J1 (m/s^2)", |r| r.j1_m_per_s2),
        ("j2", "road handling J2 over the inputs", "J2", |r| r.j2),
        ("j3", "suspension deflection J3 over the inputs", "J3 (m)", |r| r.j3_m),
    ];
    for (key, title, y_desc, get) in &combined {
        let series: Vec<(String, Vec<(f64, f64)>)> = configs
            .iter()
            .map(|c| (c.clone(), study.combined.iter().filter(|r| &r.config == c).map(|r| (r.m2_kg, get(r))).collect()))
            .collect();
        let path = dir.join(format!("{key}.svg"));
        metric_figure(&path, title, y_desc, &series).map_err(|e| anyhow!("cannot draw {}: {e}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}
