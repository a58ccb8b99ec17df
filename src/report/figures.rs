//! The report's figures as functions from plain data to a `PlotFigure`: per take (thesis
//! Figs 4.10/4.11, model overlay, loops, energy), VMI comparisons (4.13/4.14), encoder (4.15/4.16), campaign.

use std::collections::BTreeMap;

use super::input::{BOmegaBin, EncoderAlignment, FitRow, FitStatus};
use super::plot::{
    Axis, Kind, Marker, Panel, PlotFigure, PlotSpec, Region, Series, Shade, Style, palette, plot_columns_px,
};
use super::signal;
use crate::runname::{Config, RunName, Wave, fmt_number};
use crate::store::TakeSeries;

/// Figure width in px; panels of one column use all of it.
pub const WIDTH_PX: u32 = 1100;

/// Legend name of a configuration, as the thesis names the flywheels.
pub fn config_label(c: Config) -> &'static str {
    match c {
        Config::CF => "CF (CMI flywheel)",
        Config::VF => "VF (VMI flywheel)",
        Config::VFMax => "VFMax (VMI, max. MI)",
        Config::VFMin => "VFMin (VMI, min. MI)",
        Config::Enco => "Enco (no flywheel)",
    }
}

/// Colour and marker of a configuration: thesis Fig. 4.14 draws Max red, Min black and VF blue;
/// the markers keep them apart in grey-scale print. (Measured curves are noisy, so they are drawn
/// solid: a dash pattern on a noisy curve turns into thousands of SVG segments.)
pub fn config_style(c: Config) -> Style {
    match c {
        Config::CF => Style { marker: Marker::Circle, ..Style::line(palette::GREEN) },
        Config::VF => Style { marker: Marker::Square, ..Style::line(palette::BLUE) },
        Config::VFMax => Style { marker: Marker::Triangle, ..Style::line(palette::VERMILLION) },
        Config::VFMin => Style { marker: Marker::Diamond, ..Style::line(palette::BLACK) },
        Config::Enco => Style { marker: Marker::Cross, ..Style::line(palette::PURPLE) },
    }
}

/// A file-name-safe form of an id.
pub fn file_safe(id: &str) -> String {
    id.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') { c } else { '_' }).collect()
}

/// The excitation as the thesis writes it, e.g. `0.003 sin(0.1 π t)`.
pub fn excitation_formula(run: &RunName) -> String {
    let a_m = run.amplitude_mm / 1000.0;
    let w = fmt_number((2.0 * run.frequency_hz * 1e6).round() / 1e6);
    // omega = 2 pi f, written as the thesis does: 0.1 pi t, pi t (not 1 pi t), 4 pi t.
    let w = if w == "1" { String::new() } else { format!("{w} ") };
    match run.wave {
        Wave::Sin => format!("x(t) = {} sin({w}π t)", fmt_number(a_m)),
        Wave::Tri => format!("x(t) = {} tri({w}π t)", fmt_number(a_m)),
    }
}

/// Everything a per-take figure needs, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct TakeData<'a> {
    pub take_id: &'a str,
    pub run: RunName,
    pub series: &'a TakeSeries,
    pub model_force_n: Option<&'a [f64]>,
    /// `TakeInput::model_departure_nrmse`.
    pub model_departure_nrmse: Option<f64>,
    /// `TakeInput::analysis_window` (`None`: cut here).
    pub analysis_window: Option<signal::FitWindow>,
    pub fit: Option<&'a FitRow>,
}

fn mm(v: &[f64]) -> Vec<f64> {
    v.iter().map(|x| x * 1000.0).collect()
}

fn one_column(title: String, panels: Vec<Panel>, panel_h: u32) -> PlotSpec {
    PlotSpec { title, width_px: WIDTH_PX, panel_height_px: panel_h, columns: 1, panels }
}

/// Excitation and force against time (thesis Figs 4.10/4.11).
pub fn time_history(d: &TakeData) -> PlotFigure {
    let s = d.series;
    let px = plot_columns_px(WIDTH_PX, 1);
    let mut exc = Panel::new(
        format!("(a) excitation: {}", excitation_formula(&d.run)),
        Axis::new("time t (s)"),
        Axis::new("displacement S (mm)"),
    );
    exc = exc.with(Series::line(
        "measured S",
        signal::decimate_minmax(&s.t_s, &mm(&s.displacement_m), px),
        Style::line(palette::BLUE),
    ));
    if let Some(cmd) = &s.command_m {
        exc = exc.with(Series::line(
            "command",
            signal::decimate_minmax(&s.t_s, &mm(cmd), px),
            Style::dashed(palette::GREY),
        ));
    }
    let force = Panel::new("(b) force F(t)", Axis::new("time t (s)"), Axis::new("force F (N)")).with(Series::line(
        "measured F",
        signal::decimate_minmax(&s.t_s, &s.force_n, px),
        Style::line(palette::BLACK).thin(),
    ));
    PlotFigure {
        file_name: format!("takes/{}-time.svg", file_safe(d.take_id)),
        caption: format!("{}: excitation and force response against time (as thesis Figures 4.10/4.11).", d.take_id),
        spec: one_column(format!("{}: excitation and force", d.take_id), vec![exc, force], 330),
    }
}

/// The model figure's sentence on an overlay that draws the fitter's settled cycle over the
/// window (`TakeInput::model_departure_nrmse`), with how far the bench simulated from rest
/// departs from it there; where that is more than [`SENSITIVE_DEPARTURE`] times the fit's NRMSE,
/// that the model's motion at this drive is sensitive to its start or its drive.
fn overlay_of_the_settled_cycle(departure: f64, fit_nrmse: Option<f64>) -> String {
    let mut text = format!(
        ". Over that window the overlay is that prediction, the model's settled cycle on the window's periodic drive. Before and after it, the overlay is the same model (b, c, f and its split, the compliance and the dead band the force saw, reported or not) simulated from rest on the low-passed measured displacement. Inside the window that simulation departs from the settled cycle by NRMSE {}",
        sig(departure, 3)
    );
    if fit_nrmse.is_some_and(|fit| departure > SENSITIVE_DEPARTURE * fit) {
        text.push_str(&format!(
            ", more than {SENSITIVE_DEPARTURE} times the fit's NRMSE: at this drive the model's motion is sensitive to how it starts or to small differences in its drive (a start-up transient that outlasts the cycles before the window, more than one periodic motion, or none that the bench settles into), so the simulation from rest is no test of the fit"
        ));
    }
    text
}

/// Departure of the simulation from rest from the settled cycle, as a multiple of the fit's
/// NRMSE, past which the model figure calls the drive's motion sensitive. On the thesis
/// campaign (seed 1), 41 of 269 takes are past it: 16 VF, VFMax and VFMin sines at 3-8 mm and
/// 0.2-1 Hz, 17 of the 22 VF triangles (the measured drive's corners against the window's
/// band-limited periodic one), and 8 CF and Enco sines at 5-10 Hz, where the displacement noise
/// drives the stiff spring. On the shipped sample campaign (`data/`) 7 of 9: its 1 Hz takes have
/// four cycles and analyse the last two, where the start-up's ringing has not died out, and
/// CF-sin15-5 is one of the 5-10 Hz kind.
const SENSITIVE_DEPARTURE: f64 = 2.0;

/// Measured force with the fitted model overlaid, and the residual. The residual panel states
/// its r.m.s. and NRMSE over the fitter's analysis window (shaded), the samples over which the
/// table's NRMSE is computed, beside that NRMSE; the caption gives the whole-record r.m.s.,
/// start and stop transients included.
pub fn model_overlay(d: &TakeData) -> Option<PlotFigure> {
    let model = d.model_force_n?;
    let s = d.series;
    let px = plot_columns_px(WIDTH_PX, 1);
    let resid: Vec<f64> = s.force_n.iter().zip(model).map(|(f, m)| f - m).collect();
    let (rms_all, _) = signal::rms_and_nrmse(&s.force_n, &resid, 0..resid.len());
    let fit_note = d
        .fit
        .map(|f| {
            let parts: Vec<String> =
                [f.nrmse.map(|v| format!("NRMSE {}", sig(v, 3))), f.r2.map(|v| format!("R² {}", sig(v, 4)))]
                    .into_iter()
                    .flatten()
                    .collect();
            if parts.is_empty() { String::new() } else { format!(" (fit: {})", parts.join(", ")) }
        })
        .unwrap_or_default();
    let window = d
        .analysis_window
        .or_else(|| signal::fit_window(&d.run, d.take_id, s).ok())
        .filter(|w| w.start + w.len <= resid.len());
    let a = Panel::new("(a) measured force and fitted bench model", Axis::new("time t (s)"), Axis::new("force F (N)"))
        .with(Series::line(
            "measured F",
            signal::decimate_minmax(&s.t_s, &s.force_n, px),
            Style::line(palette::BLACK).thin(),
        ))
        .with(Series::line(
            "model F (fit)",
            signal::decimate_minmax(&s.t_s, model, px),
            Style::dashed(palette::VERMILLION),
        ));
    let b_title = match window {
        Some(w) => {
            let (rms, nrmse) = signal::rms_and_nrmse(&s.force_n, &resid, w.range());
            format!(
                "(b) residual F - F_model in the fit window: RMS {} N, NRMSE {}{fit_note}",
                sig(rms, 3),
                sig(nrmse, 3)
            )
        }
        None => format!("(b) residual F - F_model, whole record: RMS {} N{fit_note}", sig(rms_all, 3)),
    };
    let mut b = Panel::new(b_title, Axis::new("time t (s)"), Axis::new("residual F - F_model (N)")).with(Series::line(
        "measured - model",
        signal::decimate_minmax(&s.t_s, &resid, px),
        Style::line(palette::BLUE).thin(),
    ));
    let window_note = match window {
        Some(w) => {
            let (t0, t1) = (s.t_s[w.start], s.t_s[w.start + w.len - 1]);
            b.regions.push(Region {
                shade: Shade::XSpan(t0, t1),
                colour: palette::ORANGE,
                opacity: 0.2,
                label: format!("fit window, {} cycles", w.cycles),
            });
            // The fitter's count, when it differs, means the fit was cut with other options.
            let other = d.fit.and_then(|f| f.n_samples).filter(|n| *n != w.len as u64);
            format!(
                " The shaded span ({} to {} s, {} whole cycles after the warm-up) is the fitter's analysis window{}. (b) states this overlay's RMS and NRMSE = RMS / std(F) over it; the fit's NRMSE is over the same samples but of the fitter's own steady-state prediction{}. Over the whole record, start and stop transients included, the overlay's residual RMS is {} N.",
                sig(t0, 4),
                sig(t1, 4),
                w.cycles,
                other.map(|n| format!(" as default fit options cut it (the fit used {n} samples)")).unwrap_or_default(),
                if let Some(departure) = d.model_departure_nrmse {
                    overlay_of_the_settled_cycle(departure, d.fit.and_then(|f| f.nrmse))
                } else if d.fit.is_some_and(|f| f.model.b_kg.is_some()) {
                    ". The overlay is the model of that prediction (b, c, f and its split, the compliance and the dead band the force saw, reported or not), simulated from rest on the low-passed measured displacement".to_string()
                } else {
                    ". The overlay draws the reported parameters (friction at the motor, an undetermined k_e as rigid, an undetermined backlash as zero), simulated from rest on the low-passed measured displacement, so the two can differ".to_string()
                },
                sig(rms_all, 3)
            )
        }
        None => " The fitter found no analysis window in this take, so (b) states the RMS over the whole record."
            .to_string(),
    };
    Some(PlotFigure {
        file_name: format!("takes/{}-model.svg", file_safe(d.take_id)),
        caption: format!(
            "{}: measured force with the fitted model overlaid (a) and the residual (b).{window_note}",
            d.take_id
        ),
        spec: one_column(format!("{}: model against measurement", d.take_id), vec![a, b], 330),
    })
}

/// Sample range used for loops: skip the first cycle when there are enough (warm-up), show two.
fn loop_window(s_m: &[f64]) -> (usize, usize, String) {
    let starts = signal::cycle_starts(s_m);
    match starts.len() {
        0 | 1 => (0, s_m.len(), "whole record".into()),
        2 => (starts[0], starts[1], "cycle 1".into()),
        3 => (starts[1], starts[2], "cycle 2".into()),
        _ => (starts[1], starts[3], "cycles 2-3".into()),
    }
}

/// Force-displacement and force-velocity loops, measured and model.
pub fn loops(d: &TakeData) -> PlotFigure {
    let s = d.series;
    let (i0, i1, which) = loop_window(&s.displacement_m);
    let h = signal::velocity_half_span(&s.t_s, d.run.frequency_hz);
    let v_mm_s: Vec<f64> = signal::velocity(&s.t_s, &s.displacement_m, h).iter().map(|v| v * 1000.0).collect();
    let disp = mm(&s.displacement_m);
    let px = plot_columns_px(WIDTH_PX, 2);
    let r = i0..i1;
    let mut fd = Panel::new(
        format!("(a) force-displacement loop, {which}"),
        Axis::new("displacement S (mm)"),
        Axis::new("force F (N)"),
    )
    .with(Series::line(
        "measured",
        signal::decimate_loop(&disp[r.clone()], &s.force_n[r.clone()], px),
        Style::line(palette::BLACK).thin(),
    ));
    let mut fv = Panel::new(
        format!("(b) force-velocity loop, {which}"),
        Axis::new("velocity dS/dt (mm/s)"),
        Axis::new("force F (N)"),
    )
    .with(Series::line(
        "measured",
        signal::decimate_loop(&v_mm_s[r.clone()], &s.force_n[r.clone()], px),
        Style::line(palette::BLACK).thin(),
    ));
    if let Some(m) = d.model_force_n {
        fd = fd.with(Series::line(
            "model (fit)",
            signal::decimate_loop(&disp[r.clone()], &m[r.clone()], px),
            Style::dashed(palette::VERMILLION),
        ));
        fv = fv.with(Series::line(
            "model (fit)",
            signal::decimate_loop(&v_mm_s[r.clone()], &m[r.clone()], px),
            Style::dashed(palette::VERMILLION),
        ));
    }
    PlotFigure {
        file_name: format!("takes/{}-loops.svg", file_safe(d.take_id)),
        caption: format!(
            "{}: force against displacement (a) and against velocity (b), {which}, with the fitted model.",
            d.take_id
        ),
        spec: PlotSpec {
            title: format!("{}: hysteresis loops", d.take_id),
            width_px: WIDTH_PX,
            panel_height_px: 460,
            columns: 2,
            panels: vec![fd, fv],
        },
    }
}

/// Energy dissipated per cycle, `closed integral F dS`, measured and model.
pub fn energy(d: &TakeData) -> Option<PlotFigure> {
    let s = d.series;
    let e = signal::energy_per_cycle(&s.displacement_m, &s.force_n);
    if e.is_empty() {
        return None;
    }
    let pts: Vec<(f64, f64)> = e.iter().map(|&(k, v)| (k as f64, v)).collect();
    let mut p = Panel::new(
        "energy dissipated per cycle, E = ∮ F dS",
        Axis::integer("cycle number"),
        Axis::new("energy per cycle E (J)"),
    )
    .with(Series::points("measured", pts, Style::points(palette::BLUE, Marker::Circle)).with_kind(Kind::LinePoints));
    if let Some(m) = d.model_force_n {
        let em: Vec<(f64, f64)> =
            signal::energy_per_cycle(&s.displacement_m, m).iter().map(|&(k, v)| (k as f64, v)).collect();
        p = p.with(
            Series::points("model (fit)", em, Style { marker: Marker::Triangle, ..Style::dashed(palette::VERMILLION) })
                .with_kind(Kind::LinePoints),
        );
    }
    let n = e.len() as f64;
    p.x.range = Some((0.0, n + 1.0));
    Some(PlotFigure {
        file_name: format!("takes/{}-energy.svg", file_safe(d.take_id)),
        caption: format!(
            "{}: energy dissipated in each complete excitation cycle (warm-up shows as the first cycles).",
            d.take_id
        ),
        spec: one_column(format!("{}: energy per cycle", d.take_id), vec![p], 360),
    })
}

/// Encoder take: excitation, force and flywheel angle, each on its own clock (thesis Fig. 4.15).
pub fn encoder_history(d: &TakeData) -> Option<PlotFigure> {
    let s = d.series;
    let enc = s.encoder.as_ref()?;
    let px = plot_columns_px(WIDTH_PX, 1);
    let theta_deg: Vec<f64> = enc.theta_rad.iter().map(|v| v.to_degrees()).collect();
    let a = Panel::new(
        format!("(a) excitation: {}", excitation_formula(&d.run)),
        Axis::new("MTS time t (s)"),
        Axis::new("displacement S (mm)"),
    )
    .with(Series::line(
        "measured S",
        signal::decimate_minmax(&s.t_s, &mm(&s.displacement_m), px),
        Style::line(palette::BLUE),
    ));
    let b = Panel::new("(b) force F(t)", Axis::new("MTS time t (s)"), Axis::new("force F (N)")).with(Series::line(
        "measured F",
        signal::decimate_minmax(&s.t_s, &s.force_n, px),
        Style::line(palette::BLACK).thin(),
    ));
    let c = Panel::new(
        "(c) flywheel angle θ(t), encoder log on its own clock",
        Axis::new("encoder (DAQ) time (s)"),
        Axis::new("angle θ (deg)"),
    )
    .with(Series::line(
        "encoder θ",
        signal::decimate_minmax(&enc.t_s, &theta_deg, px),
        Style::line(palette::VERMILLION),
    ));
    Some(PlotFigure {
        file_name: format!("takes/{}-encoder.svg", file_safe(d.take_id)),
        caption: format!(
            "{}: excitation (a), force (b) and encoder angle (c), as thesis Figure 4.15; the encoder log starts at an unrelated time.",
            d.take_id
        ),
        spec: one_column(format!("{}: encoder take", d.take_id), vec![a, b, c], 300),
    })
}

/// Theoretical angle `G S` against the measured angle with the backlash dead band (thesis Fig. 4.16).
pub fn backlash(d: &TakeData, g_rad_per_m: f64, alignment: Option<EncoderAlignment>) -> Option<PlotFigure> {
    let s = d.series;
    let enc = s.encoder.as_ref()?;
    let gs_rad: Vec<f64> = s.displacement_m.iter().map(|x| g_rad_per_m * x).collect();
    let (al, how) = match alignment {
        Some(a) => (a, "clock alignment from the fit"),
        None => (
            signal::align_encoder_offset(&s.t_s, &gs_rad, &enc.t_s, &enc.theta_rad)?,
            "clock offset estimated by the report",
        ),
    };
    let k_e = d.fit.and_then(|f| f.k_e_n_per_m).filter(|k| *k > 0.0);
    // Encoder samples on the MTS clock, with G S (and G (S - F/k_e)) interpolated there.
    let mut t = Vec::new();
    let mut theta = Vec::new();
    let mut gs = Vec::new();
    let mut gsk = Vec::new();
    for (&te, &th) in enc.t_s.iter().zip(&enc.theta_rad) {
        let tm = al.to_mts_s(te);
        let (Some(x), Some(f)) =
            (signal::interp(&s.t_s, &s.displacement_m, tm), signal::interp(&s.t_s, &s.force_n, tm))
        else {
            continue;
        };
        t.push(tm);
        theta.push(th.to_degrees());
        gs.push((g_rad_per_m * x).to_degrees());
        if let Some(k) = k_e {
            gsk.push((g_rad_per_m * (x - f / k)).to_degrees());
        }
    }
    if t.len() < 10 {
        return None;
    }
    // The encoder has its own zero: centre theta on the theoretical angle.
    let offset = mean(theta.iter().zip(&gs).map(|(a, b)| a - b));
    let theta: Vec<f64> = theta.iter().map(|v| v - offset).collect();
    let half_band = d.fit.and_then(|f| f.backlash_deg).map(|b| 0.5 * b);
    let px = plot_columns_px(WIDTH_PX, 1);

    let a = Panel::new(
        format!("(a) theoretical G S and measured θ against time ({how})"),
        Axis::new("MTS time t (s)"),
        Axis::new("angle (deg)"),
    )
    .with(Series::line("theoretical G S", signal::decimate_minmax(&t, &gs, px), Style::dashed(palette::BLACK)))
    .with(Series::line("measured θ", signal::decimate_minmax(&t, &theta, px), Style::line(palette::BLUE)));

    let px2 = plot_columns_px(WIDTH_PX, 2);
    // (b) theta against G S, zoomed on the upper reversal, where the dead band shows as the
    // flat step between the rising line theta = G S - delta G and the falling one theta = G S + delta G.
    let gs_max = gs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let gs_min = gs.iter().copied().fold(f64::INFINITY, f64::min);
    let zoom = half_band.map_or(0.05 * (gs_max - gs_min), |hb| 8.0 * hb).max(1e-9);
    let (x0, x1) = (gs_max - zoom, gs_max + 0.15 * zoom);
    let (y0, y1) =
        (gs_max - zoom - half_band.unwrap_or(0.0) * 1.5, gs_max + 0.15 * zoom + half_band.unwrap_or(0.0) * 1.5);
    let mut b = Panel::new(
        "(b) measured θ against theoretical G S at the upper reversal",
        Axis::new("theoretical angle G S (deg)").range(x0, x1),
        Axis::new("measured angle θ (deg)").range(y0, y1),
    );
    let mut first = true;
    let mut seg: Vec<(f64, f64)> = Vec::new();
    let mut flush = |seg: &mut Vec<(f64, f64)>, b: &mut Panel| {
        if seg.len() >= 2 {
            let name = if first { "θ against G S" } else { "" };
            first = false;
            b.series.push(Series::line(name, std::mem::take(seg), Style::line(palette::BLUE)));
        }
        seg.clear();
    };
    for (&x, &y) in gs.iter().zip(&theta) {
        if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
            seg.push((x, y));
        } else {
            flush(&mut seg, &mut b);
        }
    }
    flush(&mut seg, &mut b);
    b.series.push(Series::line(
        "θ = G S",
        vec![(x0.max(y0), x0.max(y0)), (x1.min(y1), x1.min(y1))],
        Style::dashed(palette::GREY),
    ));
    let dev: Vec<f64> = theta.iter().zip(&gs).map(|(a, b)| a - b).collect();
    let mut c =
        Panel::new("(c) θ − G S against time", Axis::new("MTS time t (s)"), Axis::new("angle difference (deg)"))
            .with(Series::line("θ − G S", signal::decimate_minmax(&t, &dev, px2), Style::line(palette::BLUE).thin()));
    if !gsk.is_empty() {
        let devk: Vec<f64> = theta.iter().zip(&gsk).map(|(a, b)| a - b).collect();
        let offk = mean(devk.iter().copied());
        let devk: Vec<f64> = devk.iter().map(|v| v - offk).collect();
        c = c.with(Series::line(
            "θ − G (S − F/k_e)",
            signal::decimate_minmax(&t, &devk, px2),
            Style::line(palette::VERMILLION).thin(),
        ));
    }
    if let Some(hb) = half_band {
        let label = format!("dead band 2δG = {} deg (fit)", sig(2.0 * hb, 3));
        // The band |theta - G S| <= delta G; the zoom window was sized to contain it.
        b.regions.push(Region {
            shade: Shade::Polygon(vec![(x0, x0 - hb), (x1, x1 - hb), (x1, x1 + hb), (x0, x0 + hb)]),
            colour: palette::ORANGE,
            opacity: 0.3,
            label: label.clone(),
        });
        c.regions.push(Region { shade: Shade::YSpan(-hb, hb), colour: palette::ORANGE, opacity: 0.3, label });
    }
    let spec = PlotSpec {
        title: format!("{}: theoretical and measured flywheel angle", d.take_id),
        width_px: WIDTH_PX,
        panel_height_px: 380,
        columns: 1,
        panels: vec![a, b, c],
    };
    Some(PlotFigure {
        file_name: format!("takes/{}-backlash.svg", file_safe(d.take_id)),
        caption: format!(
            "{}: theoretical angle G S against the measured encoder angle (thesis Figure 4.16); the shaded band is the fitted backlash dead band.",
            d.take_id
        ),
        spec,
    })
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.filter(|x| x.is_finite()).fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

/// `v` with `n` significant digits, trailing zeros trimmed.
pub fn sig(v: f64, n: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = n as i32 - 1 - v.abs().log10().floor() as i32;
    if digits < 0 {
        // Round to n significant digits left of the point: 1959964 -> 2000000 at n = 2.
        let p = 10f64.powi(-digits);
        return format!("{}", (v / p).round() * p);
    }
    let digits = digits as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s }
}

/// One take's force and excitation against excitation phase (deg) over a window of cycles.
struct PhaseTrace {
    config: Config,
    phase_deg: Vec<f64>,
    s_mm: Vec<f64>,
    f_n: Vec<f64>,
}

fn phase_trace(config: Config, d: &TakeData) -> Option<PhaseTrace> {
    let s = d.series;
    let f = d.run.frequency_hz;
    let phi = signal::excitation_phase_rad(&s.t_s, &s.displacement_m, f)?;
    let cycles = |t: f64| (2.0 * std::f64::consts::PI * f * t + phi) / (2.0 * std::f64::consts::PI);
    let (c0, c1) = (cycles(*s.t_s.first()?), cycles(*s.t_s.last()?));
    let full = (c1.floor() - c0.ceil()) as i64;
    if full < 1 {
        return None;
    }
    let skip = if full >= 3 { 1.0 } else { 0.0 };
    let start = c0.ceil() + skip;
    let n_show = (full as f64 - skip).min(2.0);
    let mut tr = PhaseTrace { config, phase_deg: Vec::new(), s_mm: Vec::new(), f_n: Vec::new() };
    for i in 0..s.t_s.len() {
        let c = cycles(s.t_s[i]) - start;
        if (0.0..n_show).contains(&c) {
            tr.phase_deg.push(c * 360.0);
            tr.s_mm.push(s.displacement_m[i] * 1000.0);
            tr.f_n.push(s.force_n[i]);
        }
    }
    (tr.phase_deg.len() > 10).then_some(tr)
}

/// Zones of Fig. 4.14 on the reference trace: peak, zero crossing, valley (deg windows).
fn zones(tr: &PhaseTrace) -> Option<[(f64, f64); 3]> {
    let n = tr.phase_deg.len();
    let per_deg = n as f64 / tr.phase_deg.last()?.max(1.0);
    let sm = signal::moving_average(&tr.f_n, (per_deg * 1.0).round() as usize);
    let first: Vec<usize> = (0..n).filter(|&i| tr.phase_deg[i] < 360.0).collect();
    let imax = *first.iter().max_by(|&&a, &&b| sm[a].total_cmp(&sm[b]))?;
    let imin = *first.iter().min_by(|&&a, &&b| sm[a].total_cmp(&sm[b]))?;
    let pk = tr.phase_deg[imax];
    let vl = tr.phase_deg[imin];
    let izero = (imax + 1..n).find(|&i| sm[i - 1] >= 0.0 && sm[i] < 0.0).unwrap_or(imax);
    let zc = tr.phase_deg[izero];
    Some([(pk - 20.0, pk + 20.0), (zc - 10.0, zc + 10.0), (vl - 20.0, vl + 20.0)])
}

/// VF, VFMax and VFMin forces overlaid on the excitation phase (Fig. 4.13) and close-ups of the
/// peak, zero crossing and valley (Fig. 4.14). `takes` holds one take per configuration.
pub fn vmi_comparison(
    wave: Wave,
    amplitude_mm: f64,
    frequency_hz: f64,
    takes: &[(Config, TakeData)],
) -> Vec<PlotFigure> {
    // Draw order VFMax, VFMin, then VF on top (the thesis's subject).
    let order = |c: Config| match c {
        Config::VFMax => 0,
        Config::VFMin => 1,
        _ => 2,
    };
    let mut traces: Vec<PhaseTrace> = takes.iter().filter_map(|(c, d)| phase_trace(*c, d)).collect();
    traces.sort_by_key(|t| order(t.config));
    let nt = traces.len();
    // The configurations present, as the title names them.
    let present = traces.iter().map(|t| t.config.as_str()).collect::<Vec<_>>().join(", ");
    if traces.len() < 2 {
        return Vec::new();
    }
    let key = format!("{}{}-{}", wave, fmt_number(amplitude_mm), fmt_number(frequency_hz));
    let run = RunName { config: Config::VF, wave, amplitude_mm, frequency_hz };
    let names: Vec<String> = takes.iter().map(|(_, d)| d.take_id.to_string()).collect();
    let px = plot_columns_px(WIDTH_PX, 1);
    let xaxis = || Axis::new("excitation phase (deg, 0 = upward zero crossing of S)");
    let mut a = Panel::new(
        format!("(a) excitation, {}", excitation_formula(&run).replace("x(t)", "x")),
        xaxis(),
        Axis::new("displacement S (mm)"),
    );
    let mut b = Panel::new("(b) force responses overlaid", xaxis(), Axis::new("force F (N)"));
    for (k, tr) in traces.iter().enumerate() {
        let st = config_style(tr.config);
        a = a.with(
            Series::line(config_label(tr.config), signal::decimate_minmax(&tr.phase_deg, &tr.s_mm, px), st)
                .with_markers(16, k, nt),
        );
        b = b.with(
            Series::line(config_label(tr.config), signal::decimate_minmax(&tr.phase_deg, &tr.f_n, px), st)
                .with_markers(16, k, nt),
        );
    }
    let reference = traces.iter().find(|t| t.config == Config::VF).unwrap_or(&traces[0]);
    let zs = zones(reference);
    let zone_names = ["I: peak", "II: zero crossing", "III: valley"];
    if let Some(zs) = zs {
        for (z, name) in zs.iter().zip(zone_names) {
            b.regions.push(Region {
                shade: Shade::XSpan(z.0, z.1),
                colour: palette::SKY_BLUE,
                opacity: 0.25,
                label: name.to_string(),
            });
        }
    }
    let mut figs = vec![PlotFigure {
        file_name: format!("compare/vmi-{}.svg", file_safe(&key)),
        caption: format!(
            "{key}: force responses of {} aligned on the excitation phase (as thesis Figure 4.13 a4-l4); shaded: the zones enlarged in the close-up.",
            names.join(", ")
        ),
        spec: one_column(format!("{present} at {key}"), vec![a, b], 360),
    }];
    if let Some(zs) = zs {
        let px3 = plot_columns_px(WIDTH_PX, 3);
        let titles = ["(I) peak", "(II) zero crossing", "(III) valley"];
        let panels = zs
            .iter()
            .zip(titles)
            .map(|(z, title)| {
                let mut p =
                    Panel::new(title, Axis::new("excitation phase (deg)").range(z.0, z.1), Axis::new("force F (N)"));
                for (k, tr) in traces.iter().enumerate() {
                    let idx: Vec<usize> =
                        (0..tr.phase_deg.len()).filter(|&i| tr.phase_deg[i] >= z.0 && tr.phase_deg[i] <= z.1).collect();
                    let x: Vec<f64> = idx.iter().map(|&i| tr.phase_deg[i]).collect();
                    let y: Vec<f64> = idx.iter().map(|&i| tr.f_n[i]).collect();
                    let st = config_style(tr.config);
                    p = p.with(
                        Series::line(tr.config.as_str(), signal::decimate_minmax(&x, &y, px3), st)
                            .with_markers(6, k, nt),
                    );
                }
                p
            })
            .collect::<Vec<_>>();
        figs.push(PlotFigure {
            file_name: format!("compare/vmi-{}-closeup.svg", file_safe(&key)),
            caption: format!("{key}: close-ups of the peak (I), zero crossing (II) and valley (III) zones, as thesis Figure 4.14 (b)-(d)."),
            spec: PlotSpec { title: format!("Close-ups at {key}: {present}"), width_px: WIDTH_PX, panel_height_px: 420, columns: 3, panels },
        });
    }
    figs
}

/// An identified parameter the campaign figures show.
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    pub key: &'static str,
    pub axis: &'static str,
    pub scale: f64,
    pub value: fn(&FitRow) -> Option<f64>,
    pub se: fn(&FitRow) -> Option<f64>,
}

pub const PARAMS: [ParamSpec; 5] = [
    ParamSpec { key: "b_kg", axis: "inertance b (kg)", scale: 1.0, value: |r| r.b_kg, se: |r| r.b_se },
    ParamSpec {
        key: "c_ns_per_m",
        axis: "viscous damping c (N s/m)",
        scale: 1.0,
        value: |r| r.c_ns_per_m,
        se: |r| r.c_se,
    },
    ParamSpec { key: "f_n", axis: "Coulomb friction f (N)", scale: 1.0, value: |r| r.f_n, se: |r| r.f_se },
    ParamSpec {
        key: "k_e_n_per_m",
        axis: "series stiffness k_e (MN/m)",
        scale: 1e-6,
        value: |r| r.k_e_n_per_m,
        se: |r| r.k_e_se,
    },
    ParamSpec {
        key: "backlash_mm",
        axis: "backlash 2δ (mm)",
        scale: 1.0,
        value: |r| r.backlash_mm,
        se: |r| r.backlash_se,
    },
];

/// Two-sided 95 % normal quantile for the error bars.
pub const Z95: f64 = 1.959964;

/// One identified parameter against frequency and against amplitude, per configuration, with
/// 95 % error bars (value +- 1.96 se). Hollow markers: flagged fits.
pub fn parameter_figure(p: &ParamSpec, fits: &[FitRow]) -> Option<PlotFigure> {
    let rows: Vec<&FitRow> =
        fits.iter().filter(|r| r.status != FitStatus::Failed && (p.value)(r).is_some_and(f64::is_finite)).collect();
    if rows.is_empty() {
        return None;
    }
    let mut vs_f =
        Panel::new("(a) against excitation frequency", Axis::log("excitation frequency f (Hz)"), Axis::new(p.axis));
    let mut vs_a =
        Panel::new("(b) against excitation amplitude", Axis::new("excitation amplitude A (mm)"), Axis::new(p.axis));
    let configs: Vec<Config> = Config::ALL.into_iter().filter(|c| rows.iter().any(|r| r.config == *c)).collect();
    let nc = configs.len() as f64;
    let mut any_flagged = false;
    for (k, c) in configs.iter().enumerate() {
        // Small horizontal dodge per configuration so error bars do not cover each other.
        let dodge = k as f64 - (nc - 1.0) / 2.0;
        for flagged in [false, true] {
            let sel: Vec<&&FitRow> =
                rows.iter().filter(|r| r.config == *c && (r.status == FitStatus::Flagged) == flagged).collect();
            if sel.is_empty() {
                continue;
            }
            any_flagged |= flagged;
            let st = Style { dash: super::plot::Dash::Solid, ..config_style(*c) };
            let st = if flagged { st.hollow() } else { st };
            let name = if flagged { String::new() } else { config_label(*c).to_string() };
            let val = |r: &FitRow| (p.value)(r).unwrap() * p.scale;
            let err = |r: &FitRow| match (p.se)(r) {
                Some(se) if se.is_finite() => (val(r) - Z95 * se * p.scale, val(r) + Z95 * se * p.scale),
                _ => (f64::NAN, f64::NAN),
            };
            let pf: Vec<(f64, f64)> = sel.iter().map(|r| (r.frequency_hz * 1.04f64.powf(dodge), val(r))).collect();
            let pa: Vec<(f64, f64)> = sel.iter().map(|r| (r.amplitude_mm + 0.15 * dodge, val(r))).collect();
            let e: Vec<(f64, f64)> = sel.iter().map(|r| err(r)).collect();
            vs_f = vs_f.with(Series::points(name.clone(), pf, st).with_errors(e.clone()));
            vs_a = vs_a.with(Series::points(name, pa, st).with_errors(e));
        }
    }
    if any_flagged {
        vs_f = vs_f.with(Series::points(
            "hollow: flagged fit",
            Vec::new(),
            Style::points(palette::GREY, Marker::Circle).hollow(),
        ));
    }
    Some(PlotFigure {
        file_name: format!("campaign/param-{}.svg", p.key),
        caption: format!(
            "{} identified per take against frequency (a) and amplitude (b), per configuration; bars: 95 % confidence (±1.96 se); points dodged sideways per configuration.",
            p.axis
        ),
        spec: PlotSpec {
            title: format!("Identified {}", p.axis),
            width_px: WIDTH_PX,
            panel_height_px: 480,
            columns: 2,
            panels: vec![vs_f, vs_a],
        },
    })
}

/// Mean and 1.96 x standard deviation of the inertance of one configuration's usable fits.
pub fn config_b_band(fits: &[FitRow], c: Config) -> Option<(f64, f64, usize)> {
    let v: Vec<f64> = fits
        .iter()
        .filter(|r| r.config == c && r.status == FitStatus::Ok)
        .filter_map(|r| r.b_kg)
        .filter(|b| b.is_finite())
        .collect();
    if v.is_empty() {
        return None;
    }
    let n = v.len();
    let m = v.iter().sum::<f64>() / n as f64;
    let half = if n >= 2 {
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
        Z95 * var.sqrt()
    } else {
        let se = fits
            .iter()
            .find(|r| r.config == c && r.status == FitStatus::Ok && r.b_kg.is_some())
            .and_then(|r| r.b_se)
            .unwrap_or(0.0);
        Z95 * se
    };
    Some((m, half, n))
}

/// `b(omega)` of the VF takes between the VFMin and VFMax bands.
pub fn b_omega_figure(bins: &[BOmegaBin], fits: &[FitRow]) -> Option<PlotFigure> {
    if bins.is_empty() {
        return None;
    }
    // Group bins by wave and amplitude of their run.
    let run_of: BTreeMap<(String, u32), &FitRow> = fits.iter().map(|r| ((r.run_id.clone(), r.take), r)).collect();
    let mut groups: BTreeMap<(Wave, i64), Vec<&BOmegaBin>> = BTreeMap::new();
    for b in bins {
        let (wave, amp) = match run_of.get(&(b.run_id.clone(), b.take)) {
            Some(r) => (r.wave, r.amplitude_mm),
            None => match crate::runname::parse_stem(&b.run_id) {
                Ok(p) => (p.run.wave, p.run.amplitude_mm),
                Err(_) => (Wave::Sin, f64::NAN),
            },
        };
        groups.entry((wave, (amp * 1000.0).round() as i64)).or_default().push(b);
    }
    let mut p = Panel::new(
        "VF inertance against flywheel speed",
        Axis::new("flywheel speed ω (rad/s)"),
        Axis::new("inertance b (kg)"),
    );
    for (cfg, colour) in [(Config::VFMin, palette::BLACK), (Config::VFMax, palette::VERMILLION)] {
        if let Some((m, h, n)) = config_b_band(fits, cfg) {
            p.regions.push(Region {
                shade: Shade::YSpan(m - h, m + h),
                colour,
                opacity: 0.18,
                label: if n >= 2 {
                    format!("{cfg}: b = {} ± {} kg (mean ± 1.96 sd, {n} takes)", sig(m, 4), sig(h, 2))
                } else {
                    format!("{cfg}: b = {} ± {} kg (± 1.96 se, 1 take)", sig(m, 4), sig(h, 2))
                },
            });
        }
    }
    let markers = [Marker::Square, Marker::Circle, Marker::Triangle, Marker::Diamond, Marker::Cross];
    for (k, ((wave, amp_um), bs)) in groups.iter().enumerate() {
        let colour = palette::CYCLE[k % palette::CYCLE.len()];
        let st = Style::points(
            if colour == palette::BLACK || colour == palette::VERMILLION {
                palette::CYCLE[(k + 3) % 7]
            } else {
                colour
            },
            markers[k % markers.len()],
        );
        let pts: Vec<(f64, f64)> = bs.iter().map(|b| (b.omega_rad_per_s, b.b_kg)).collect();
        let err: Vec<(f64, f64)> = bs
            .iter()
            .map(|b| match b.b_se {
                Some(se) => (b.b_kg - Z95 * se, b.b_kg + Z95 * se),
                None => (f64::NAN, f64::NAN),
            })
            .collect();
        let name = format!("VF {} {} mm", wave, fmt_number(*amp_um as f64 / 1000.0));
        p = p.with(Series::points(name, pts, st).with_errors(err));
    }
    Some(PlotFigure {
        file_name: "campaign/b-omega.svg".into(),
        caption: "Inertance b(ω) of the VMI flywheel with free sliders (VF) against flywheel speed, with 95 % bars, between the bands of the locked VFMin and VFMax flywheels.".into(),
        spec: one_column("b(ω) of VF between VFMin and VFMax".into(), vec![p], 560),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sig_digits() {
        assert_eq!(sig(12.3456, 3), "12.3");
        assert_eq!(sig(0.0012345, 2), "0.0012");
        assert_eq!(sig(469.0, 4), "469");
        assert_eq!(sig(1959964.0, 2), "2000000");
        assert_eq!(sig(-12345.0, 3), "-12300");
    }

    #[test]
    fn formula_as_thesis() {
        let run = crate::runname::parse_stem("CF-sin3-0.05").unwrap().run;
        assert_eq!(excitation_formula(&run), "x(t) = 0.003 sin(0.1 π t)");
        let run = crate::runname::parse_stem("VF-tri10-0.5").unwrap().run;
        assert_eq!(excitation_formula(&run), "x(t) = 0.01 tri(π t)");
    }
}
