//! Plot specifications as plain data (panels, series, shaded regions) and their rendering to a
//! deterministic SVG string with plotters' SVG backend; the `SvgFigure` trait every figure implements.

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// Font family written into the SVG. Without a plotters font feature, text layout uses
/// plotters' built-in width estimate (no font files read), and the browser draws the glyphs.
pub const FONT: &str = "sans-serif";
/// Tick labels, axis titles, panel titles, figure title (px).
/// (plotters writes `font-size` = size / 1.24, so 17 here is 13.7 px in the SVG.)
pub const TICK_PX: u32 = 17;
pub const AXIS_PX: u32 = 19;
pub const PANEL_TITLE_PX: u32 = 20;
pub const FIGURE_TITLE_PX: u32 = 24;

/// A figure of the report: a file name, a caption, and an SVG string made from plain data.
pub trait SvgFigure: Send + Sync {
    /// Path relative to the report directory, e.g. `takes/CF-sin3-0.05-time.svg`.
    fn file_name(&self) -> &str;
    /// One sentence for the HTML page: what the figure shows.
    fn caption(&self) -> &str;
    /// Render to a complete SVG document.
    fn render_svg(&self) -> Result<String, FigureError>;
}

/// A figure could not be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("figure {figure}: {message}")]
pub struct FigureError {
    pub figure: String,
    pub message: String,
}

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Colour(pub u8, pub u8, pub u8);

impl Colour {
    fn rgb(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// Okabe & Ito's colour-blind-safe palette (plus a grey); pair it with dashes and markers so
/// curves stay distinct in grey-scale print.
pub mod palette {
    use super::Colour;
    pub const BLACK: Colour = Colour(0, 0, 0);
    pub const ORANGE: Colour = Colour(230, 159, 0);
    pub const SKY_BLUE: Colour = Colour(86, 180, 233);
    pub const GREEN: Colour = Colour(0, 158, 115);
    pub const YELLOW: Colour = Colour(240, 228, 66);
    pub const BLUE: Colour = Colour(0, 114, 178);
    pub const VERMILLION: Colour = Colour(213, 94, 0);
    pub const PURPLE: Colour = Colour(204, 121, 167);
    pub const GREY: Colour = Colour(120, 120, 120);
    /// A cycle for series without a fixed meaning.
    pub const CYCLE: [Colour; 7] = [BLUE, VERMILLION, BLACK, GREEN, PURPLE, ORANGE, SKY_BLUE];
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    Solid,
    Dashed,
    Dotted,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    None,
    Circle,
    Square,
    Triangle,
    Diamond,
    Cross,
}

/// How one series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    pub colour: Colour,
    pub dash: Dash,
    pub marker: Marker,
    pub width: u32,
    /// Filled markers (hollow when false).
    pub filled: bool,
}

impl Style {
    pub const fn line(colour: Colour) -> Style {
        Style { colour, dash: Dash::Solid, marker: Marker::None, width: 2, filled: true }
    }
    pub const fn dashed(colour: Colour) -> Style {
        Style { colour, dash: Dash::Dashed, marker: Marker::None, width: 2, filled: true }
    }
    pub const fn dotted(colour: Colour) -> Style {
        Style { colour, dash: Dash::Dotted, marker: Marker::None, width: 2, filled: true }
    }
    pub const fn points(colour: Colour, marker: Marker) -> Style {
        Style { colour, dash: Dash::Solid, marker, width: 2, filled: true }
    }
    pub const fn thin(self) -> Style {
        Style { width: 1, ..self }
    }
    pub const fn hollow(self) -> Style {
        Style { filled: false, ..self }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Line,
    Points,
    LinePoints,
}

/// One curve or point set in a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text; empty for no legend entry.
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    pub kind: Kind,
    /// Error bar `(low, high)` per point (same length as `points`).
    pub y_err: Option<Vec<(f64, f64)>>,
    /// Draw a marker only on every n-th point (0 or 1: on every point); for long curves that
    /// need markers to stay distinct in grey-scale print.
    pub marker_stride: usize,
    /// Index of the first marker when `marker_stride` > 1.
    pub marker_offset: usize,
}

impl Series {
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>, style: Style) -> Series {
        Series { name: name.into(), points, style, kind: Kind::Line, y_err: None, marker_stride: 0, marker_offset: 0 }
    }
    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>, style: Style) -> Series {
        Series { name: name.into(), points, style, kind: Kind::Points, y_err: None, marker_stride: 0, marker_offset: 0 }
    }
    pub fn with_kind(mut self, kind: Kind) -> Series {
        self.kind = kind;
        self
    }
    /// Line with about `n` markers spread along it; overlaid curve `slot` of `slots` puts its
    /// markers at its own offset, so markers of coinciding curves do not hide each other.
    pub fn with_markers(mut self, n: usize, slot: usize, slots: usize) -> Series {
        self.kind = Kind::LinePoints;
        self.marker_stride = (self.points.len() / n.max(1)).max(1);
        self.marker_offset = self.marker_stride * (slot + 1) / (slots + 1);
        self
    }
    pub fn with_errors(mut self, y_err: Vec<(f64, f64)>) -> Series {
        self.y_err = Some(y_err);
        self
    }
}

/// A shaded area behind the series.
#[derive(Debug, Clone, PartialEq)]
pub enum Shade {
    /// A vertical strip `x0..x1` over the whole height.
    XSpan(f64, f64),
    /// A horizontal strip `y0..y1` over the whole width.
    YSpan(f64, f64),
    /// A polygon in data coordinates.
    Polygon(Vec<(f64, f64)>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    pub shade: Shade,
    pub colour: Colour,
    /// Fill opacity, 0..1.
    pub opacity: f64,
    /// Legend text (empty: none); for an `XSpan` also written at its top.
    pub label: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Quantity and unit, e.g. `force F (N)`.
    pub label: String,
    pub log: bool,
    /// Ticks only at whole numbers (counts such as a cycle number).
    pub integer: bool,
    /// Fixed range; `None` fits the data with 4 % padding.
    pub range: Option<(f64, f64)>,
}

impl Axis {
    pub fn new(label: impl Into<String>) -> Axis {
        Axis { label: label.into(), log: false, integer: false, range: None }
    }
    pub fn log(label: impl Into<String>) -> Axis {
        Axis { label: label.into(), log: true, integer: false, range: None }
    }
    pub fn integer(label: impl Into<String>) -> Axis {
        Axis { label: label.into(), log: false, integer: true, range: None }
    }
    pub fn range(mut self, lo: f64, hi: f64) -> Axis {
        self.range = Some((lo, hi));
        self
    }
}

/// Where a panel's legend goes. `Above` (the default) is a strip between the title and the plot,
/// so it never hides data; the others are boxes inside the plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Legend {
    None,
    Above,
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
    UpperMiddle,
}

/// One chart: title, two axes, series, shaded regions and text notes (data coordinates).
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x: Axis,
    pub y: Axis,
    pub series: Vec<Series>,
    pub regions: Vec<Region>,
    pub notes: Vec<(f64, f64, String)>,
    pub legend: Legend,
}

impl Panel {
    pub fn new(title: impl Into<String>, x: Axis, y: Axis) -> Panel {
        Panel {
            title: title.into(),
            x,
            y,
            series: Vec::new(),
            regions: Vec::new(),
            notes: Vec::new(),
            legend: Legend::Above,
        }
    }
    pub fn with(mut self, s: Series) -> Panel {
        self.series.push(s);
        self
    }
    pub fn legend(mut self, l: Legend) -> Panel {
        self.legend = l;
        self
    }
}

/// A whole figure: panels on a grid of `columns` columns, row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotSpec {
    pub title: String,
    pub width_px: u32,
    pub panel_height_px: u32,
    pub columns: usize,
    pub panels: Vec<Panel>,
}

/// A figure drawn from a `PlotSpec`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotFigure {
    pub file_name: String,
    pub caption: String,
    pub spec: PlotSpec,
}

impl SvgFigure for PlotFigure {
    fn file_name(&self) -> &str {
        &self.file_name
    }
    fn caption(&self) -> &str {
        &self.caption
    }
    fn render_svg(&self) -> Result<String, FigureError> {
        render_plot(&self.spec).map_err(|message| FigureError { figure: self.file_name.clone(), message })
    }
}

/// Plot-area width in pixels of a panel of a spec, used to size decimation.
pub fn plot_columns_px(width_px: u32, columns: usize) -> usize {
    ((width_px as usize / columns.max(1)).saturating_sub(110)).max(50)
}

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// Render a spec to an SVG document.
pub fn render_plot(spec: &PlotSpec) -> Result<String, String> {
    if spec.panels.is_empty() {
        return Err("no panels".into());
    }
    let cols = spec.columns.max(1);
    let rows = spec.panels.len().div_ceil(cols);
    let title_h = if spec.title.is_empty() { 0 } else { 40 };
    let height = title_h + rows as u32 * spec.panel_height_px;
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (spec.width_px, height)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let body = if spec.title.is_empty() {
            root.clone()
        } else {
            let (top, rest) = root.split_vertically(title_h);
            top.draw(&Text::new(
                spec.title.clone(),
                (12, 10),
                (FONT, FIGURE_TITLE_PX).into_font().style(FontStyle::Bold).color(&BLACK),
            ))
            .map_err(err)?;
            rest
        };
        let areas = body.split_evenly((rows, cols));
        for (panel, area) in spec.panels.iter().zip(areas.iter()) {
            draw_panel_any(area, panel)?;
        }
        root.present().map_err(err)?;
    }
    Ok(buf)
}

/// Data range of a panel's axis: fixed, or fitted to the data (and regions) with padding.
fn axis_range(axis: &Axis, values: impl Iterator<Item = f64>) -> (f64, f64) {
    if let Some(r) = axis.range {
        return r;
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values {
        if v.is_finite() && (!axis.log || v > 0.0) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !lo.is_finite() {
        return if axis.log { (0.1, 10.0) } else { (0.0, 1.0) };
    }
    if axis.log {
        let (l, h) = (lo.log10(), hi.log10());
        let pad = ((h - l) * 0.06).max(0.05);
        return (10f64.powf(l - pad), 10f64.powf(h + pad));
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return (lo - d, hi + d);
    }
    let pad = (hi - lo) * 0.04;
    (lo - pad, hi + pad)
}

fn panel_values_x(p: &Panel) -> Vec<f64> {
    let mut v: Vec<f64> = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0)).collect();
    for r in &p.regions {
        match &r.shade {
            Shade::XSpan(a, b) => v.extend([*a, *b]),
            Shade::Polygon(pts) if p.series.is_empty() => v.extend(pts.iter().map(|q| q.0)),
            _ => {}
        }
    }
    v
}

fn panel_values_y(p: &Panel) -> Vec<f64> {
    let mut v: Vec<f64> = Vec::new();
    for s in &p.series {
        v.extend(s.points.iter().map(|q| q.1));
        if let Some(e) = &s.y_err {
            v.extend(e.iter().flat_map(|(a, b)| [*a, *b]));
        }
    }
    for r in &p.regions {
        if let Shade::YSpan(a, b) = &r.shade {
            v.extend([*a, *b]);
        }
    }
    v
}

fn draw_panel_any(area: &DrawingArea<SVGBackend, Shift>, p: &Panel) -> Result<(), String> {
    let xr = axis_range(&p.x, panel_values_x(p).into_iter());
    let yr = axis_range(&p.y, panel_values_y(p).into_iter());
    match (p.x.log, p.y.log) {
        (false, false) => draw_panel(area, p, xr.0..xr.1, yr.0..yr.1, xr, yr),
        (true, false) => {
            draw_panel(area, p, (xr.0..xr.1).log_scale().with_key_points(log_ticks(xr)), yr.0..yr.1, xr, yr)
        }
        (false, true) => {
            draw_panel(area, p, xr.0..xr.1, (yr.0..yr.1).log_scale().with_key_points(log_ticks(yr)), xr, yr)
        }
        (true, true) => draw_panel(
            area,
            p,
            (xr.0..xr.1).log_scale().with_key_points(log_ticks(xr)),
            (yr.0..yr.1).log_scale().with_key_points(log_ticks(yr)),
            xr,
            yr,
        ),
    }
}

/// Ticks of a log axis: 1-2-5 per decade (1-2-3-5 when the range is short, 1 per decade when long).
pub fn log_ticks((lo, hi): (f64, f64)) -> Vec<f64> {
    let within = |mant: &[f64]| -> Vec<f64> {
        let mut v = Vec::new();
        let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        for k in k0..=k1 {
            for m in mant {
                let t = m * 10f64.powi(k);
                // Round to the decimal the label shows, so 0.30000000000000004 becomes 0.3.
                let t: f64 = fmt_tick(t).parse().unwrap_or(t);
                if t >= lo && t <= hi {
                    v.push(t);
                }
            }
        }
        v
    };
    let v = within(&[1.0, 2.0, 5.0]);
    if v.len() > 10 {
        return within(&[1.0]);
    }
    if v.len() < 4 {
        return within(&[1.0, 1.5, 2.0, 3.0, 5.0, 7.0]);
    }
    v
}

/// Tick label: at most 4 significant digits, no trailing zeros, exponent for very large/small.
pub fn fmt_tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.2e}");
        // 2.50e6 -> 2.5e6
        if let Some((m, e)) = s.split_once('e') {
            let m = trim_zeros(m);
            return format!("{m}e{e}");
        }
        return s;
    }
    let digits = (3 - a.log10().floor() as i32).max(0) as usize;
    trim_zeros(&format!("{v:.digits$}")).to_string()
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { s }
}

fn shape(style: &Style) -> ShapeStyle {
    let c = style.colour.rgb();
    ShapeStyle { color: c.to_rgba(), filled: false, stroke_width: style.width }
}

fn dash_pattern(d: Dash) -> Option<(u32, u32)> {
    match d {
        Dash::Solid => None,
        Dash::Dashed => Some((9, 5)),
        Dash::Dotted => Some((2, 4)),
    }
}

fn draw_panel<XS, YS>(
    area: &DrawingArea<SVGBackend, Shift>,
    p: &Panel,
    xs: XS,
    ys: YS,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<(), String>
where
    XS: AsRangedCoord<Value = f64>,
    YS: AsRangedCoord<Value = f64>,
    XS::CoordDescType: ValueFormatter<f64>,
    YS::CoordDescType: ValueFormatter<f64>,
{
    let entries = legend_entries(p);
    let (aw, _) = area.dim_in_pixel();
    let strip_w = aw as i32 - (8 + 84 + 22);
    let strip_rows = if p.legend == Legend::Above { strip_layout(&entries, strip_w).len() as i32 } else { 0 };
    // Title at the top, then the legend strip, then the plot (the title is drawn here rather
    // than as a plotters caption so the strip can sit between the two).
    let title_h = if p.title.is_empty() { 0 } else { PANEL_TITLE_PX as i32 + 8 };
    if !p.title.is_empty() {
        area.draw(&Text::new(
            p.title.clone(),
            (aw as i32 / 2, 6),
            (FONT, PANEL_TITLE_PX).into_font().color(&BLACK).pos(Pos::new(HPos::Center, VPos::Top)),
        ))
        .map_err(err)?;
    }
    let mut chart = ChartBuilder::on(area)
        .margin_left(8)
        .margin_right(22)
        .margin_top((8 + title_h + strip_rows * STRIP_ROW_PX) as u32)
        .margin_bottom(6)
        .x_label_area_size(52)
        .y_label_area_size(84)
        .build_cartesian_2d(xs, ys)
        .map_err(err)?;
    let integer_x = p.x.integer;
    let fx = move |v: &f64| {
        if integer_x && v.fract().abs() > 1e-9 { String::new() } else { fmt_tick(*v) }
    };
    // On a count axis ask for no more labels than whole numbers in range, so steps stay whole.
    let x_labels = if integer_x { (((xr.1 - xr.0).floor() as usize) + 1).clamp(2, 8) } else { 7 };
    let fy = |v: &f64| fmt_tick(*v);
    chart
        .configure_mesh()
        .x_desc(p.x.label.clone())
        .y_desc(p.y.label.clone())
        .label_style((FONT, TICK_PX))
        .axis_desc_style((FONT, AXIS_PX))
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .x_labels(x_labels)
        .y_labels(6)
        .max_light_lines(2)
        .x_max_light_lines(if integer_x { 1 } else { 2 })
        .light_line_style(RGBColor(242, 242, 242))
        .bold_line_style(RGBColor(214, 214, 214))
        .draw()
        .map_err(err)?;

    // Regions first, behind the data.
    for r in &p.regions {
        let fill = r.colour.rgb().mix(r.opacity).filled();
        let poly: Vec<(f64, f64)> = match &r.shade {
            Shade::XSpan(a, b) => vec![(*a, yr.0), (*b, yr.0), (*b, yr.1), (*a, yr.1)],
            Shade::YSpan(a, b) => vec![(xr.0, *a), (xr.1, *a), (xr.1, *b), (xr.0, *b)],
            Shade::Polygon(pts) => pts.clone(),
        };
        chart.draw_series(std::iter::once(Polygon::new(poly, fill))).map_err(err)?;
        if let Shade::XSpan(a, _) = &r.shade
            && !r.label.is_empty()
        {
            let short = r.label.split(':').next().unwrap_or("").to_string();
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((*a, yr.1)) + Text::new(short, (3, 4), (FONT, TICK_PX).into_font().color(&BLACK)),
                ))
                .map_err(err)?;
        }
    }

    for s in &p.series {
        let st = shape(&s.style);
        let colour = s.style.colour.rgb();
        let pts = s.points.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite());
        let drew_line = matches!(s.kind, Kind::Line | Kind::LinePoints) && s.points.len() >= 2;
        if drew_line {
            match dash_pattern(s.style.dash) {
                None => chart.draw_series(LineSeries::new(pts.clone(), st)).map_err(err)?,
                Some((on, off)) => chart.draw_series(DashedLineSeries::new(pts.clone(), on, off, st)).map_err(err)?,
            };
        }
        if matches!(s.kind, Kind::Points | Kind::LinePoints) && s.style.marker != Marker::None {
            let (m, filled) = (s.style.marker, s.style.filled);
            let mst = ShapeStyle { color: colour.to_rgba(), filled, stroke_width: 2 };
            let stride = s.marker_stride.max(1);
            let pts: Vec<(f64, f64)> = pts.skip(if stride > 1 { s.marker_offset } else { 0 }).step_by(stride).collect();
            let at = |p: &(f64, f64)| EmptyElement::at(*p);
            match m {
                Marker::None => {}
                Marker::Circle => {
                    chart.draw_series(pts.iter().map(|p| at(p) + Circle::new((0, 0), 4, mst))).map_err(err)?;
                }
                Marker::Square => {
                    chart
                        .draw_series(pts.iter().map(|p| at(p) + Rectangle::new([(-4, -4), (4, 4)], mst)))
                        .map_err(err)?;
                }
                Marker::Triangle | Marker::Diamond => {
                    let shape_pts: Vec<(i32, i32)> = if m == Marker::Triangle {
                        vec![(0, -6), (5, 4), (-5, 4)]
                    } else {
                        vec![(0, -6), (5, 0), (0, 6), (-5, 0)]
                    };
                    if filled {
                        chart
                            .draw_series(pts.iter().map(|p| at(p) + Polygon::new(shape_pts.clone(), mst)))
                            .map_err(err)?;
                    } else {
                        let mut closed = shape_pts.clone();
                        closed.push(shape_pts[0]);
                        chart
                            .draw_series(pts.iter().map(|p| at(p) + PathElement::new(closed.clone(), mst)))
                            .map_err(err)?;
                    }
                }
                Marker::Cross => {
                    chart
                        .draw_series(pts.iter().map(|p| {
                            at(p)
                                + PathElement::new(vec![(-4, -4), (4, 4)], mst)
                                + PathElement::new(vec![(-4, 4), (4, -4)], mst)
                        }))
                        .map_err(err)?;
                }
            }
        }
        if let Some(errs) = &s.y_err {
            let est = ShapeStyle { color: colour.to_rgba(), filled: false, stroke_width: 1 };
            for (&(x, _), &(lo, hi)) in s.points.iter().zip(errs) {
                if !(x.is_finite() && lo.is_finite() && hi.is_finite()) {
                    continue;
                }
                chart.draw_series(std::iter::once(PathElement::new(vec![(x, lo), (x, hi)], est))).map_err(err)?;
                chart
                    .draw_series(
                        [lo, hi].map(|yv| EmptyElement::at((x, yv)) + PathElement::new(vec![(-4, 0), (4, 0)], est)),
                    )
                    .map_err(err)?;
            }
        }
    }

    for (x, y, text) in &p.notes {
        chart
            .draw_series(std::iter::once(
                EmptyElement::at((*x, *y))
                    + Text::new(text.clone(), (4, -18), (FONT, TICK_PX).into_font().color(&BLACK)),
            ))
            .map_err(err)?;
    }

    if p.legend != Legend::None && !entries.is_empty() {
        let (ax, ay) = area.get_base_pixel();
        let (px, py) = chart.plotting_area().get_base_pixel();
        let (pw, ph) = chart.plotting_area().dim_in_pixel();
        let rect = (px - ax, py - ay, pw as i32, ph as i32);
        if p.legend == Legend::Above {
            draw_legend_strip(area, rect, &entries)?;
        } else {
            draw_legend(area, rect, &entries, p.legend)?;
        }
    }
    Ok(())
}

const STRIP_ROW_PX: i32 = 24;
const GLYPH_W: i32 = 28;

/// Legend entries of a panel: shaded regions, then named series.
fn legend_entries(p: &Panel) -> Vec<(String, Glyph)> {
    let mut v = Vec::new();
    for r in &p.regions {
        if !r.label.is_empty() {
            v.push((r.label.clone(), Glyph::Swatch(r.colour, r.opacity.max(0.3))));
        }
    }
    for s in &p.series {
        if !s.name.is_empty() {
            let line = matches!(s.kind, Kind::Line | Kind::LinePoints) && s.points.len() >= 2;
            let marker = if s.kind == Kind::Line { Marker::None } else { s.style.marker };
            v.push((
                s.name.clone(),
                Glyph::Series(Style { marker, ..s.style }, line || (s.points.is_empty() && s.kind != Kind::Points)),
            ));
        }
    }
    v
}

/// Entries of a legend strip, row by row, with their x offsets, fitting `width` px.
fn strip_layout(entries: &[(String, Glyph)], width: i32) -> Vec<Vec<(usize, i32)>> {
    let mut rows: Vec<Vec<(usize, i32)>> = Vec::new();
    let mut x = 0;
    for (k, (label, _)) in entries.iter().enumerate() {
        let w = GLYPH_W + 6 + text_width_px(label, TICK_PX) + 22;
        if rows.is_empty() || (x + w > width && x > 0) {
            rows.push(Vec::new());
            x = 0;
        }
        rows.last_mut().unwrap().push((k, x));
        x += w;
    }
    rows
}

/// The legend as rows of entries just above the plot rectangle.
fn draw_legend_strip(
    area: &DrawingArea<SVGBackend, Shift>,
    rect: (i32, i32, i32, i32),
    entries: &[(String, Glyph)],
) -> Result<(), String> {
    let (rx, ry, rw, _) = rect;
    let rows = strip_layout(entries, rw);
    let n = rows.len() as i32;
    for (i, row) in rows.iter().enumerate() {
        let cy = ry - STRIP_ROW_PX * (n - i as i32) + STRIP_ROW_PX / 2 - 2;
        for &(k, x) in row {
            let (label, glyph) = &entries[k];
            draw_glyph(area, (rx + x, cy), *glyph)?;
            area.draw(&Text::new(
                label.clone(),
                (rx + x + GLYPH_W + 6, cy),
                (FONT, TICK_PX).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center)),
            ))
            .map_err(err)?;
        }
    }
    Ok(())
}

fn draw_glyph(area: &DrawingArea<SVGBackend, Shift>, (gx, cy): (i32, i32), glyph: Glyph) -> Result<(), String> {
    match glyph {
        Glyph::Swatch(c, op) => {
            area.draw(&Rectangle::new([(gx, cy - 7), (gx + GLYPH_W, cy + 7)], c.rgb().mix(op).filled()))
                .map_err(err)?;
        }
        Glyph::Series(style, line) => {
            let st = shape(&style);
            if line {
                match dash_pattern(style.dash) {
                    None => area.draw(&PathElement::new(vec![(gx, cy), (gx + GLYPH_W, cy)], st)).map_err(err)?,
                    Some((on, off)) => {
                        let mut x = 0;
                        while x < GLYPH_W {
                            let e = (x + on as i32).min(GLYPH_W);
                            area.draw(&PathElement::new(vec![(gx + x, cy), (gx + e, cy)], st)).map_err(err)?;
                            x += (on + off) as i32;
                        }
                    }
                }
            }
            draw_marker_px(area, (gx + GLYPH_W / 2, cy), style.marker, style.filled, style.colour)?;
        }
    }
    Ok(())
}

/// What a legend entry shows.
#[derive(Debug, Clone, Copy)]
enum Glyph {
    /// A series: its line (when drawn as a line) and its marker.
    Series(Style, bool),
    /// A shaded region: a filled swatch.
    Swatch(Colour, f64),
}

/// Estimated text width in px of plotters text of size `px` (drawn at `px / 1.24`), for an
/// average sans-serif glyph of ~0.56 em.
pub fn text_width_px(text: &str, px: u32) -> i32 {
    (text.chars().count() as f64 * px as f64 / 1.24 * 0.56).ceil() as i32
}

/// Draw a legend box inside the plot rectangle `(x, y, w, h)` (pixels of `area`).
fn draw_legend(
    area: &DrawingArea<SVGBackend, Shift>,
    rect: (i32, i32, i32, i32),
    entries: &[(String, Glyph)],
    pos: Legend,
) -> Result<(), String> {
    let row_h = TICK_PX as i32 + 7;
    let pad = 7;
    let text_w = entries.iter().map(|(t, _)| text_width_px(t, TICK_PX)).max().unwrap_or(0);
    let w = pad + GLYPH_W + 6 + text_w + pad;
    let h = pad + row_h * entries.len() as i32 + pad - 6;
    let (rx, ry, rw, rh) = rect;
    let m = 8;
    let (x0, y0) = match pos {
        Legend::UpperLeft => (rx + m, ry + m),
        Legend::UpperRight | Legend::None | Legend::Above => (rx + rw - w - m, ry + m),
        Legend::LowerLeft => (rx + m, ry + rh - h - m),
        Legend::LowerRight => (rx + rw - w - m, ry + rh - h - m),
        Legend::UpperMiddle => (rx + (rw - w) / 2, ry + m),
    };
    area.draw(&Rectangle::new([(x0, y0), (x0 + w, y0 + h)], WHITE.mix(0.9).filled())).map_err(err)?;
    area.draw(&Rectangle::new([(x0, y0), (x0 + w, y0 + h)], RGBColor(150, 150, 150).stroke_width(1))).map_err(err)?;
    for (k, (label, glyph)) in entries.iter().enumerate() {
        let cy = y0 + pad + row_h * k as i32 + row_h / 2 - 3;
        let gx = x0 + pad;
        draw_glyph(area, (gx, cy), *glyph)?;
        area.draw(&Text::new(
            label.clone(),
            (gx + GLYPH_W + 6, cy),
            (FONT, TICK_PX).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center)),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// A marker at a pixel position of `area`.
fn draw_marker_px(
    area: &DrawingArea<SVGBackend, Shift>,
    (x, y): (i32, i32),
    m: Marker,
    filled: bool,
    colour: Colour,
) -> Result<(), String> {
    let st = ShapeStyle { color: colour.rgb().to_rgba(), filled, stroke_width: 2 };
    let poly = |pts: Vec<(i32, i32)>| -> Result<(), String> {
        if filled {
            area.draw(&Polygon::new(pts, st)).map_err(err)
        } else {
            let mut c = pts.clone();
            c.push(pts[0]);
            area.draw(&PathElement::new(c, st)).map_err(err)
        }
    };
    match m {
        Marker::None => Ok(()),
        Marker::Circle => area.draw(&Circle::new((x, y), 4, st)).map_err(err),
        Marker::Square => area.draw(&Rectangle::new([(x - 4, y - 4), (x + 4, y + 4)], st)).map_err(err),
        Marker::Triangle => poly(vec![(x, y - 6), (x + 5, y + 4), (x - 5, y + 4)]),
        Marker::Diamond => poly(vec![(x, y - 6), (x + 5, y), (x, y + 6), (x - 5, y)]),
        Marker::Cross => {
            area.draw(&PathElement::new(vec![(x - 4, y - 4), (x + 4, y + 4)], st)).map_err(err)?;
            area.draw(&PathElement::new(vec![(x - 4, y + 4), (x + 4, y - 4)], st)).map_err(err)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels() {
        assert_eq!(fmt_tick(0.05), "0.05");
        assert_eq!(fmt_tick(2.0), "2");
        assert_eq!(fmt_tick(-12.5), "-12.5");
        assert_eq!(fmt_tick(2.5e7), "2.5e7");
        assert_eq!(fmt_tick(0.1 + 0.2), "0.3");
    }

    #[test]
    fn log_ticks_are_1_2_5() {
        assert_eq!(log_ticks((0.04, 12.0)), vec![0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0]);
        assert_eq!(log_ticks((0.18, 5.5)), vec![0.2, 0.5, 1.0, 2.0, 5.0]);
    }

    #[test]
    fn renders_well_formed_svg_with_labels_and_legend() {
        let line: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, (i as f64 / 5.0).sin())).collect();
        let spec = PlotSpec {
            title: "T & <test>".into(),
            width_px: 800,
            panel_height_px: 300,
            columns: 2,
            panels: vec![
                Panel::new("(a) lin", Axis::new("time t (s)"), Axis::new("force F (N)"))
                    .with(Series::line("measured", line.clone(), Style::line(palette::BLUE)))
                    .with(Series::line("model", line.clone(), Style::dashed(palette::VERMILLION))),
                Panel::new("(b) log", Axis::log("frequency f (Hz)"), Axis::new("b (kg)")).with(
                    Series::points(
                        "CF",
                        vec![(0.1, 360.0), (1.0, 365.0)],
                        Style::points(palette::GREEN, Marker::Circle),
                    )
                    .with_errors(vec![(355.0, 365.0), (360.0, 370.0)]),
                ),
            ],
        };
        let svg = render_plot(&spec).unwrap();
        let s = super::super::xml::check(&svg).unwrap();
        assert_eq!(s.root, "svg");
        for t in [
            "T & <test>",
            "(a) lin",
            "time t (s)",
            "force F (N)",
            "measured",
            "model",
            "frequency f (Hz)",
            "CF",
            "0.1",
            "1",
        ] {
            assert!(s.has_text(t), "no `{t}` in {:?}", s.texts);
        }
        // Two points with markers in the plot plus one in the legend.
        assert_eq!(s.count("circle"), 3);
        // Byte-identical when drawn again.
        assert_eq!(svg, render_plot(&spec).unwrap());
    }
}
