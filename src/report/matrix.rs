//! The run matrix (thesis Tables 4.1-4.5): one grid per configuration and wave, frequency by
//! amplitude, each cell coloured and labelled by the status of its takes, flags keyed by letter.

use std::collections::{BTreeMap, BTreeSet};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::input::{Campaign, FileStatus, FitStatus, ReportInput};
use super::plot::{Colour, FONT, FigureError, SvgFigure, text_width_px};
use crate::runname::{Config, Wave, fmt_number};

/// Status of one cell of the run matrix, worst first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CellStatus {
    /// A file of this run was rejected at ingest.
    Rejected,
    /// The fit failed.
    Failed,
    /// Fitted, with flags.
    Flagged,
    /// Ingested but not fitted (yet).
    NotFitted,
    Ok,
}

impl CellStatus {
    pub fn label(self) -> &'static str {
        match self {
            CellStatus::Rejected => "rejected",
            CellStatus::Failed => "failed",
            CellStatus::Flagged => "flagged",
            CellStatus::NotFitted => "not fitted",
            CellStatus::Ok => "ok",
        }
    }
    fn short(self) -> &'static str {
        match self {
            CellStatus::Rejected => "REJ",
            CellStatus::Failed => "FAIL",
            CellStatus::Flagged => "flag",
            CellStatus::NotFitted => "n/f",
            CellStatus::Ok => "ok",
        }
    }
    /// Light fills from the Okabe-Ito hues, so the black cell text stays readable.
    fn fill(self) -> Colour {
        match self {
            CellStatus::Rejected => Colour(204, 121, 167),
            CellStatus::Failed => Colour(238, 160, 110),
            CellStatus::Flagged => Colour(245, 232, 110),
            CellStatus::NotFitted => Colour(225, 225, 225),
            CellStatus::Ok => Colour(170, 222, 200),
        }
    }
}

/// One cell: a run (configuration, wave, amplitude, frequency) and what became of its takes.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub status: CellStatus,
    /// Number of takes (repeats) of the run.
    pub takes: usize,
    /// Flags of its fits (sorted, distinct).
    pub flags: Vec<String>,
}

/// Key of a grid: configuration and wave.
pub type GridKey = (Config, Wave);
/// Amplitude and frequency in thousandths (exact grid keys).
pub type CellKey = (i64, i64);

/// The run matrix as plain data.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunMatrix {
    pub grids: BTreeMap<GridKey, BTreeMap<CellKey, Cell>>,
    /// Letter key of every flag shown, in letter order.
    pub flag_letters: Vec<(String, String)>,
}

fn milli(v: f64) -> i64 {
    (v * 1000.0).round() as i64
}

/// The thesis table a grid corresponds to.
pub fn thesis_table(key: GridKey) -> Option<&'static str> {
    match key {
        (Config::CF, Wave::Sin) => Some("Table 4.1"),
        (Config::VF, Wave::Sin) => Some("Table 4.2(a)"),
        (Config::VF, Wave::Tri) => Some("Table 4.2(b)"),
        (Config::VFMax, Wave::Sin) => Some("Table 4.3"),
        (Config::VFMin, Wave::Sin) => Some("Table 4.4"),
        (Config::Enco, Wave::Sin) => Some("Table 4.5"),
        _ => None,
    }
}

fn letter(k: usize) -> String {
    let mut s = String::new();
    let mut k = k + 1;
    while k > 0 {
        k -= 1;
        s.insert(0, (b'a' + (k % 26) as u8) as char);
        k /= 26;
    }
    s
}

impl RunMatrix {
    /// Build from the report input: every run seen in takes, fits or the catalog.
    pub fn from_input(input: &ReportInput) -> RunMatrix {
        RunMatrix::from_campaign(&input.campaign())
    }

    /// Build from the campaign view (takes' records, fits, catalog; no series needed).
    pub fn from_campaign(input: &Campaign) -> RunMatrix {
        let mut m = RunMatrix::default();
        fn cell<'m>(m: &'m mut RunMatrix, run: &crate::runname::RunName) -> &'m mut Cell {
            m.grids
                .entry((run.config, run.wave))
                .or_default()
                .entry((milli(run.amplitude_mm), milli(run.frequency_hz)))
                .or_insert(Cell { status: CellStatus::NotFitted, takes: 0, flags: Vec::new() })
        }
        let mut takes_per_run: BTreeMap<(Config, Wave, i64, i64), BTreeSet<u32>> = BTreeMap::new();
        for rec in &input.records {
            cell(&mut m, &rec.run);
            let r = rec.run;
            takes_per_run
                .entry((r.config, r.wave, milli(r.amplitude_mm), milli(r.frequency_hz)))
                .or_default()
                .insert(rec.take);
        }
        let mut fitted: BTreeMap<(Config, Wave, i64, i64), Vec<CellStatus>> = BTreeMap::new();
        for f in input.fits {
            let run = f.run();
            let c = cell(&mut m, &run);
            for fl in &f.flags {
                if !c.flags.contains(fl) {
                    c.flags.push(fl.clone());
                }
            }
            let st = match f.status {
                FitStatus::Ok => CellStatus::Ok,
                FitStatus::Flagged => CellStatus::Flagged,
                FitStatus::Failed => CellStatus::Failed,
            };
            let k = (run.config, run.wave, milli(run.amplitude_mm), milli(run.frequency_hz));
            fitted.entry(k).or_default().push(st);
            takes_per_run.entry(k).or_default().insert(f.take);
        }
        let mut rejected = BTreeSet::new();
        for c in input.catalog {
            if let Some(run) = &c.run {
                cell(&mut m, run);
                let k = (run.config, run.wave, milli(run.amplitude_mm), milli(run.frequency_hz));
                if c.status == FileStatus::Rejected {
                    rejected.insert(k);
                } else {
                    takes_per_run.entry(k).or_default().insert(c.take);
                }
            }
        }
        for ((config, wave), grid) in m.grids.iter_mut() {
            for ((a, f), c) in grid.iter_mut() {
                let k = (*config, *wave, *a, *f);
                c.takes = takes_per_run.get(&k).map_or(0, |s| s.len());
                c.flags.sort();
                c.status = if rejected.contains(&k) {
                    CellStatus::Rejected
                } else {
                    fitted.get(&k).and_then(|v| v.iter().min().copied()).unwrap_or(CellStatus::NotFitted)
                };
            }
        }
        let all: BTreeSet<String> =
            m.grids.values().flat_map(|g| g.values().flat_map(|c| c.flags.iter().cloned())).collect();
        m.flag_letters = all.into_iter().enumerate().map(|(k, f)| (letter(k), f)).collect();
        m
    }

    fn letters_of(&self, flags: &[String]) -> String {
        let v: Vec<&str> = flags
            .iter()
            .filter_map(|f| self.flag_letters.iter().find(|(_, g)| g == f).map(|(l, _)| l.as_str()))
            .collect();
        v.join(",")
    }
}

/// The run-matrix figure.
#[derive(Debug, Clone, PartialEq)]
pub struct MatrixFigure {
    pub matrix: RunMatrix,
    pub file_name: String,
    pub caption: String,
}

const CELL_W: i32 = 76;
const CELL_H: i32 = 24;
const HEAD_W: i32 = 64;
const TEXT_PX: u32 = 14;

impl MatrixFigure {
    pub fn new(matrix: RunMatrix) -> MatrixFigure {
        MatrixFigure {
            matrix,
            file_name: "campaign/run-matrix.svg".into(),
            caption: "The run matrix as thesis Tables 4.1-4.5: one cell per run (rows: frequency, columns: amplitude), coloured and labelled by status; letters are fit flags (key below the grids, reasons in the list of flagged and rejected takes).".into(),
        }
    }

    fn grid_size(grid: &BTreeMap<CellKey, Cell>) -> (Vec<i64>, Vec<i64>, i32, i32) {
        let amps: Vec<i64> = grid.keys().map(|k| k.0).collect::<BTreeSet<_>>().into_iter().collect();
        let freqs: Vec<i64> = grid.keys().map(|k| k.1).collect::<BTreeSet<_>>().into_iter().collect();
        let w = HEAD_W + CELL_W * amps.len() as i32;
        let h = 28 + CELL_H * (freqs.len() as i32 + 1);
        (amps, freqs, w, h)
    }

    fn render(&self) -> Result<String, String> {
        let err = |e: DrawingAreaErrorKind<std::io::Error>| format!("{e:?}");
        let width = 1100i32;
        let gap = 28;
        // Flow layout of grids, left to right, wrapping.
        let mut placed = Vec::new();
        let (mut x, mut y, mut row_h) = (12, 12, 0);
        for (key, grid) in &self.matrix.grids {
            let (amps, freqs, w, h) = Self::grid_size(grid);
            if x + w > width - 12 && x > 12 {
                x = 12;
                y += row_h + gap;
                row_h = 0;
            }
            placed.push((key, grid, amps, freqs, x, y));
            x += w + gap;
            row_h = row_h.max(h);
        }
        let key_top = y + row_h + gap;
        let key_lines = 1 + self.matrix.flag_letters.len().div_ceil(2) as i32;
        let height = key_top + 30 * key_lines + 20;
        let mut buf = String::new();
        {
            let root = SVGBackend::with_string(&mut buf, (width as u32, height as u32)).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            let text = |s: &str, at: (i32, i32), h: HPos, bold: bool| {
                let mut f = (FONT, TEXT_PX).into_font();
                if bold {
                    f = f.style(FontStyle::Bold);
                }
                Text::new(s.to_string(), at, f.color(&BLACK).pos(Pos::new(h, VPos::Center)))
            };
            for (key, grid, amps, freqs, gx, gy) in &placed {
                let title = match thesis_table(**key) {
                    Some(t) => format!("{t}: {} {}", key.0, key.1),
                    None => format!("{} {}", key.0, key.1),
                };
                root.draw(&text(&title, (*gx, gy + 10), HPos::Left, true)).map_err(err)?;
                let top = gy + 28;
                root.draw(&text("f (Hz) \\ A (mm)", (*gx, top + CELL_H / 2), HPos::Left, false)).map_err(err)?;
                for (j, a) in amps.iter().enumerate() {
                    let cx = gx + HEAD_W + CELL_W * j as i32 + CELL_W / 2;
                    root.draw(&text(&fmt_number(*a as f64 / 1000.0), (cx, top + CELL_H / 2), HPos::Center, true))
                        .map_err(err)?;
                }
                for (i, f) in freqs.iter().enumerate() {
                    let ry = top + CELL_H * (i as i32 + 1);
                    root.draw(&text(
                        &fmt_number(*f as f64 / 1000.0),
                        (gx + HEAD_W - 8, ry + CELL_H / 2),
                        HPos::Right,
                        true,
                    ))
                    .map_err(err)?;
                    for (j, a) in amps.iter().enumerate() {
                        let cx = gx + HEAD_W + CELL_W * j as i32;
                        let rect = [(cx, ry), (cx + CELL_W, ry + CELL_H)];
                        if let Some(c) = grid.get(&(*a, *f)) {
                            let fill = c.status.fill();
                            root.draw(&Rectangle::new(rect, RGBColor(fill.0, fill.1, fill.2).filled())).map_err(err)?;
                            let mut label = c.status.short().to_string();
                            let letters = self.matrix.letters_of(&c.flags);
                            if !letters.is_empty() {
                                label = format!("{label} {letters}");
                            }
                            if c.takes > 1 {
                                label = format!("{label} x{}", c.takes);
                            }
                            root.draw(&text(&label, (cx + CELL_W / 2, ry + CELL_H / 2), HPos::Center, false))
                                .map_err(err)?;
                        }
                        root.draw(&Rectangle::new(rect, RGBColor(120, 120, 120).stroke_width(1))).map_err(err)?;
                    }
                }
            }
            // Key: statuses, then flag letters.
            let mut kx = 12;
            for st in
                [CellStatus::Ok, CellStatus::Flagged, CellStatus::Failed, CellStatus::Rejected, CellStatus::NotFitted]
            {
                let f = st.fill();
                root.draw(&Rectangle::new([(kx, key_top), (kx + 40, key_top + 20)], RGBColor(f.0, f.1, f.2).filled()))
                    .map_err(err)?;
                root.draw(&Rectangle::new(
                    [(kx, key_top), (kx + 40, key_top + 20)],
                    RGBColor(120, 120, 120).stroke_width(1),
                ))
                .map_err(err)?;
                root.draw(&text(st.short(), (kx + 20, key_top + 10), HPos::Center, false)).map_err(err)?;
                let l = st.label();
                root.draw(&text(l, (kx + 46, key_top + 10), HPos::Left, false)).map_err(err)?;
                kx += 46 + text_width_px(l, TEXT_PX) + 24;
            }
            root.draw(&text("blank: no such run;  xN: N takes of the run", (kx, key_top + 10), HPos::Left, false))
                .map_err(err)?;
            for (k, (l, flag)) in self.matrix.flag_letters.iter().enumerate() {
                let col = (k % 2) as i32;
                let row = (k / 2) as i32 + 1;
                root.draw(&text(
                    &format!("{l} = {flag}"),
                    (12 + col * 540, key_top + 10 + 30 * row),
                    HPos::Left,
                    false,
                ))
                .map_err(err)?;
            }
            root.present().map_err(err)?;
        }
        Ok(buf)
    }
}

impl SvgFigure for MatrixFigure {
    fn file_name(&self) -> &str {
        &self.file_name
    }
    fn caption(&self) -> &str {
        &self.caption
    }
    fn render_svg(&self) -> Result<String, FigureError> {
        if self.matrix.grids.is_empty() {
            return Err(FigureError { figure: self.file_name.clone(), message: "no runs".into() });
        }
        self.render().map_err(|message| FigureError { figure: self.file_name.clone(), message })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letters_run_past_z() {
        assert_eq!(letter(0), "a");
        assert_eq!(letter(25), "z");
        assert_eq!(letter(26), "aa");
    }
}

#[cfg(test)]
mod cell_tests {
    use super::*;
    use crate::report::input::{CatalogRow, FitRow};
    use crate::runname::parse_stem;

    #[test]
    fn worst_status_of_a_cell_wins() {
        let run = parse_stem("CF-sin3-0.05").unwrap().run;
        let mut ok = FitRow::empty(&run, 1, FitStatus::Ok);
        ok.b_kg = Some(365.0);
        let mut flagged = FitRow::empty(&run, 2, FitStatus::Flagged);
        flagged.flags = vec!["warmup_excluded".into()];
        let other = parse_stem("CF-sin5-0.05").unwrap().run;
        let input = ReportInput {
            fits: vec![ok, flagged],
            catalog: vec![CatalogRow {
                file: "x".into(),
                run: Some(other),
                take: 1,
                status: FileStatus::Rejected,
                message: "bad".into(),
            }],
            ..Default::default()
        };
        let m = RunMatrix::from_input(&input);
        let grid = &m.grids[&(Config::CF, Wave::Sin)];
        let c = &grid[&(3000, 50)];
        assert_eq!((c.status, c.takes, c.flags.clone()), (CellStatus::Flagged, 2, vec!["warmup_excluded".to_string()]));
        assert_eq!(grid[&(5000, 50)].status, CellStatus::Rejected);
        assert_eq!(m.flag_letters, vec![("a".to_string(), "warmup_excluded".to_string())]);
    }
}
