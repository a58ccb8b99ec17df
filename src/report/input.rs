//! What the report is made from, as plain in-memory data: takes with their series and model
//! overlay, fit rows (design.md columns), catalog rows and the `b(omega)` bins of VF takes.

use std::borrow::Cow;

use crate::rig::RigConstants;
use crate::runname::{Config, RunName, Wave};
use crate::store::{TakeRecord, TakeSeries};

/// Everything `run_report` needs; the loader from the store fills it:
///
/// - `takes`: for each `rec` of `store.takes()`, `series = store.read_take(&rec)`, and
///   `model_force_n` = `crate::model::bench::simulate_bench(params of its fit row, rig, dt,
///   &series.displacement_m).force_n` (same length as `series.t_s`; over the analysis window
///   the fitter's settled cycle where the store has it), `None` without a fit;
///   `encoder_alignment` from the fitter when it exports one (else the report estimates an offset).
/// - `fits`: the rows of `fits.parquet` (or the `fit` CSV through `read_fit_csv`).
/// - `catalog`: one `CatalogRow` per catalog entry (file, parsed run and take, status, message).
/// - `b_omega`: the rows of `b_omega.parquet`.
///
/// Nothing here depends on time or machine: `generated_note` is the only free text.
#[derive(Debug, Clone, Default)]
pub struct ReportInput {
    /// Heading of the report, e.g. the campaign directory name.
    pub title: String,
    /// Free text shown under the heading (e.g. a date passed in by `nightly`); never generated here,
    /// so identical inputs give identical bytes.
    pub generated_note: Option<String>,
    /// Rig constants (for `G` in the encoder figures).
    pub rig: RigConstants,
    /// Ingested takes with their series.
    pub takes: Vec<TakeInput>,
    /// One row per fitted take, columns as in design.md (`fits.parquet`).
    pub fits: Vec<FitRow>,
    /// One row per input file seen by ingest (`catalog.parquet`).
    pub catalog: Vec<CatalogRow>,
    /// `b(omega)` bins of VF takes (`b_omega.parquet`).
    pub b_omega: Vec<BOmegaBin>,
}

impl ReportInput {
    /// The campaign-level view of this input (every take's record, no series).
    pub fn campaign(&self) -> Campaign<'_> {
        Campaign {
            title: &self.title,
            generated_note: self.generated_note.as_deref(),
            rig: &self.rig,
            records: self.takes.iter().map(|t| &t.record).collect(),
            fits: &self.fits,
            catalog: &self.catalog,
            b_omega: &self.b_omega,
        }
    }
}

/// What the campaign-level parts of the report (index, run matrix, parameter figures, tables)
/// need: every take's record but none of the series, which a `TakeSource` hands out one at a time.
#[derive(Debug, Clone)]
pub struct Campaign<'a> {
    pub title: &'a str,
    pub generated_note: Option<&'a str>,
    pub rig: &'a RigConstants,
    /// Every ingested take, in the source's order (`TakeSource::take(i)` is `records[i]`).
    pub records: Vec<&'a TakeRecord>,
    pub fits: &'a [FitRow],
    pub catalog: &'a [CatalogRow],
    pub b_omega: &'a [BOmegaBin],
}

/// Where the takes' series come from, one take at a time, so the report holds only the takes it
/// is drawing (an in-memory `ReportInput` lends them; the store reads them on demand).
pub trait TakeSource: Sync {
    /// The take of `Campaign::records[i]`, with its series and model overlay.
    fn take(&self, i: usize) -> Result<Cow<'_, TakeInput>, super::ReportError>;
}

impl TakeSource for ReportInput {
    fn take(&self, i: usize) -> Result<Cow<'_, TakeInput>, super::ReportError> {
        Ok(Cow::Borrowed(&self.takes[i]))
    }
}

/// One take: its record, its series, and the model force for the overlay.
#[derive(Debug, Clone)]
pub struct TakeInput {
    pub record: TakeRecord,
    pub series: TakeSeries,
    /// Force of the fitted bench model at each sample of `series.t_s`, N
    /// (`crate::model::bench::simulate_bench(..).force_n`, over the analysis window the fitter's
    /// settled cycle where the store has it, see `load::overlay_force`); `None` when there is no fit.
    pub model_force_n: Option<Vec<f64>>,
    /// Where `model_force_n` draws the fitter's settled cycle over the analysis window: the
    /// NRMSE (against the measured force's spread) by which the bench simulated from rest departs
    /// from that cycle there.
    pub model_departure_nrmse: Option<f64>,
    /// The fitter's analysis window (`signal::fit_window`), where the loader found it; the
    /// figures cut it themselves otherwise.
    pub analysis_window: Option<super::signal::FitWindow>,
    /// How the encoder's DAQ clock maps onto the MTS clock, as found by the fitter; `None` lets the
    /// report estimate a pure offset itself by cross-correlation.
    pub encoder_alignment: Option<EncoderAlignment>,
}

/// `t_mts = offset_s + rate_ratio * t_daq`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderAlignment {
    pub offset_s: f64,
    pub rate_ratio: f64,
}

impl EncoderAlignment {
    pub fn to_mts_s(&self, t_daq_s: f64) -> f64 {
        self.offset_s + self.rate_ratio * t_daq_s
    }
}

/// Fit status of a take (design.md, `status` column).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum FitStatus {
    Ok,
    Flagged,
    Failed,
}

impl FitStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            FitStatus::Ok => "ok",
            FitStatus::Flagged => "flagged",
            FitStatus::Failed => "failed",
        }
    }

    pub fn parse(s: &str) -> Option<FitStatus> {
        match s.trim().to_ascii_lowercase().as_str() {
            "ok" => Some(FitStatus::Ok),
            "flagged" => Some(FitStatus::Flagged),
            "failed" => Some(FitStatus::Failed),
            _ => None,
        }
    }
}

/// One row of `fits.parquet` / the `fit` CSV, in design.md's column order; empty cells are `None`.
#[derive(Debug, Clone, PartialEq)]
pub struct FitRow {
    pub run_id: String,
    pub take: u32,
    pub config: Config,
    pub wave: Wave,
    pub amplitude_mm: f64,
    pub frequency_hz: f64,
    pub status: FitStatus,
    pub b_kg: Option<f64>,
    pub b_se: Option<f64>,
    pub c_ns_per_m: Option<f64>,
    pub c_se: Option<f64>,
    pub f_n: Option<f64>,
    pub f_se: Option<f64>,
    pub k_e_n_per_m: Option<f64>,
    pub k_e_se: Option<f64>,
    pub f0_n: Option<f64>,
    pub backlash_mm: Option<f64>,
    pub backlash_se: Option<f64>,
    pub backlash_deg: Option<f64>,
    pub j_kg_m2: Option<f64>,
    pub nrmse: Option<f64>,
    pub r2: Option<f64>,
    pub n_samples: Option<u64>,
    pub cycles_used: Option<u32>,
    /// The `;`-separated `flags` column, split.
    pub flags: Vec<String>,
    /// The model the fitter's own prediction used (fits.parquet only; empty from a CSV).
    pub model: FittedModel,
    /// The encoder log's clock as the fitter aligned it (fits.parquet only, encoder takes).
    pub encoder_clock: Option<FittedClock>,
    /// One period of that model's settled force, N, on equally spaced phases from the first
    /// sample of the analysis window: the cycle the fit's prediction and `nrmse` come from
    /// (fits.parquet only, where the output-error stage ran; single precision as stored).
    pub model_cycle_n: Option<Vec<f32>>,
}

/// The encoder's DAQ clock as the fitter aligned it (`fit::encoder::EncoderFit`):
/// `t_mts = offset_s + mid_log_s + (1 + rate_ppm 1e-6) (t_daq - mid_log_s)`, the angle
/// `angle_scale G S` (plus a constant and the dead band).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FittedClock {
    pub offset_s: f64,
    pub rate_ppm: f64,
    pub mid_log_s: f64,
    pub angle_scale: f64,
}

impl FittedClock {
    /// This clock as `t_mts = offset_s + rate_ratio t_daq`, for an angle that counts as `G S`
    /// does. A periodic record fixes the fitter's offset only modulo half a drive period, the
    /// angle's sign flipping with each half (a sine or triangle `S` is odd over half a period):
    /// where the scale came out negative the offset moves by `half_period_s`, towards where the
    /// log `daq_s` (first and last time) overlaps the MTS record `mts_s` more. (A genuinely
    /// reversed encoder is drawn half a period off, as the report's own estimate draws it.)
    pub fn alignment(&self, half_period_s: f64, mts_s: (f64, f64), daq_s: (f64, f64)) -> EncoderAlignment {
        let rate_ratio = 1.0 + self.rate_ppm * 1e-6;
        let at_zero = self.offset_s + self.mid_log_s - rate_ratio * self.mid_log_s;
        let aligned = |offset_s: f64| EncoderAlignment { offset_s, rate_ratio };
        if self.angle_scale >= 0.0 {
            return aligned(at_zero);
        }
        let overlap = |a: &EncoderAlignment| a.to_mts_s(daq_s.1).min(mts_s.1) - a.to_mts_s(daq_s.0).max(mts_s.0);
        let (later, earlier) = (aligned(at_zero + half_period_s), aligned(at_zero - half_period_s));
        if overlap(&earlier) > overlap(&later) { earlier } else { later }
    }
}

/// The parameters of the model behind the fitter's prediction and `nrmse`, reported or not
/// (fits.parquet diagnostic columns; all `None` where the output-error stage did not run, or
/// in a store written before those columns existed).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FittedModel {
    pub b_kg: Option<f64>,
    pub c_ns_per_m: Option<f64>,
    pub f_n: Option<f64>,
    /// Share `f_w / f` of the friction at the flywheel bearing.
    pub flywheel_friction_share: Option<f64>,
    /// `None`: rigid (zero compliance).
    pub k_e_n_per_m: Option<f64>,
    /// Full dead band as the force sees it, mm.
    pub backlash_force_mm: Option<f64>,
    /// The VMI sliders' shape, where the fitter's model has free sliders (`b_min_kg` is `b_kg`).
    pub sliders: Option<crate::fit::vmi::VmiShape>,
}

/// design.md's `fit` CSV header, in order (the fitter's own).
pub use crate::fit::table::COLUMNS as FIT_COLUMNS;

impl FitRow {
    /// A row with every parameter empty (the fitter's "failed" shape); handy for loaders and tests.
    pub fn empty(run: &RunName, take: u32, status: FitStatus) -> FitRow {
        FitRow {
            run_id: run.id(),
            take,
            config: run.config,
            wave: run.wave,
            amplitude_mm: run.amplitude_mm,
            frequency_hz: run.frequency_hz,
            status,
            b_kg: None,
            b_se: None,
            c_ns_per_m: None,
            c_se: None,
            f_n: None,
            f_se: None,
            k_e_n_per_m: None,
            k_e_se: None,
            f0_n: None,
            backlash_mm: None,
            backlash_se: None,
            backlash_deg: None,
            j_kg_m2: None,
            nrmse: None,
            r2: None,
            n_samples: None,
            cycles_used: None,
            flags: Vec::new(),
            model: FittedModel::default(),
            encoder_clock: None,
            model_cycle_n: None,
        }
    }

    /// The take id the store uses: `run_id`, plus `_take{n}` for repeats beyond the first.
    pub fn take_id(&self) -> String {
        take_id(&self.run_id, self.take)
    }

    pub fn run(&self) -> RunName {
        RunName {
            config: self.config,
            wave: self.wave,
            amplitude_mm: self.amplitude_mm,
            frequency_hz: self.frequency_hz,
        }
    }

    /// The row's cells as text, in `FIT_COLUMNS` order (empty cell for `None`).
    pub fn cells(&self) -> Vec<String> {
        let o = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        vec![
            self.run_id.clone(),
            self.take.to_string(),
            self.config.to_string(),
            self.wave.to_string(),
            format!("{}", self.amplitude_mm),
            format!("{}", self.frequency_hz),
            self.status.as_str().to_string(),
            o(self.b_kg),
            o(self.b_se),
            o(self.c_ns_per_m),
            o(self.c_se),
            o(self.f_n),
            o(self.f_se),
            o(self.k_e_n_per_m),
            o(self.k_e_se),
            o(self.f0_n),
            o(self.backlash_mm),
            o(self.backlash_se),
            o(self.backlash_deg),
            o(self.j_kg_m2),
            o(self.nrmse),
            o(self.r2),
            self.n_samples.map(|n| n.to_string()).unwrap_or_default(),
            self.cycles_used.map(|n| n.to_string()).unwrap_or_default(),
            self.flags.join(";"),
        ]
    }
}

/// The store's take id convention (`TakeRecord::take_id`).
pub fn take_id(run_id: &str, take: u32) -> String {
    if take <= 1 { run_id.to_string() } else { format!("{run_id}_take{take}") }
}

/// What ingest made of one input file (the store's status).
pub use crate::store::FileStatus;

/// One row of the catalog as the report needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct CatalogRow {
    /// Input file path as recorded (relative to the campaign directory).
    pub file: String,
    /// The run and take, when the file name could be parsed.
    pub run: Option<RunName>,
    pub take: u32,
    pub status: FileStatus,
    /// Why it was rejected or warned about (file, line and what was expected); empty when ok.
    pub message: String,
}

/// One speed bin of the VF inertance `b(omega)` of a take.
#[derive(Debug, Clone, PartialEq)]
pub struct BOmegaBin {
    pub run_id: String,
    pub take: u32,
    /// Bin centre: flywheel speed `omega = G |y'|`, rad/s.
    pub omega_rad_per_s: f64,
    pub b_kg: f64,
    /// Standard error of `b_kg` in the bin, when the fitter gave one.
    pub b_se: Option<f64>,
}

/// A `fit` CSV (design.md columns) that could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}, line {line}: {message}")]
pub struct FitCsvError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

/// Read the `fit` CSV (design.md's header, any column order) into fit rows; `file` names the
/// source in errors. Empty cells are `None`; `flags` is split on `;`.
pub fn read_fit_csv(text: &str, file: &str) -> Result<Vec<FitRow>, FitCsvError> {
    let err = |line: usize, message: String| FitCsvError { file: file.to_string(), line, message };
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| err(1, "empty file, expected the header `run_id,take,...`".into()))?;
    let names: Vec<&str> = header.trim_start_matches('\u{feff}').split(',').map(str::trim).collect();
    let mut col = [0usize; 25];
    for (k, want) in FIT_COLUMNS.iter().enumerate() {
        col[k] =
            names.iter().position(|n| n == want).ok_or_else(|| err(1, format!("no column `{want}` in the header")))?;
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let n = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(err(n, format!("{} cells, the header has {}", cells.len(), names.len())));
        }
        let cell = |k: usize| cells[col[k]];
        let num = |k: usize| -> Result<Option<f64>, FitCsvError> {
            let c = cell(k);
            if c.is_empty() {
                return Ok(None);
            }
            c.parse::<f64>()
                .map(Some)
                .map_err(|_| err(n, format!("column `{}`: `{c}` is not a number", FIT_COLUMNS[k])))
        };
        let int = |k: usize| -> Result<Option<u64>, FitCsvError> {
            let c = cell(k);
            if c.is_empty() {
                return Ok(None);
            }
            c.parse::<u64>()
                .map(Some)
                .map_err(|_| err(n, format!("column `{}`: `{c}` is not a whole number", FIT_COLUMNS[k])))
        };
        let config = Config::parse(cell(2))
            .ok_or_else(|| err(n, format!("column `config`: `{}` is not CF, VF, VFMax, VFMin or Enco", cell(2))))?;
        let wave =
            Wave::parse(cell(3)).ok_or_else(|| err(n, format!("column `wave`: `{}` is not sin or tri", cell(3))))?;
        let status = FitStatus::parse(cell(6))
            .ok_or_else(|| err(n, format!("column `status`: `{}` is not ok, flagged or failed", cell(6))))?;
        let take = int(1)?.ok_or_else(|| err(n, "column `take` is empty".into()))? as u32;
        let amplitude_mm = num(4)?.ok_or_else(|| err(n, "column `amplitude_mm` is empty".into()))?;
        let frequency_hz = num(5)?.ok_or_else(|| err(n, "column `frequency_hz` is empty".into()))?;
        rows.push(FitRow {
            run_id: cell(0).to_string(),
            take,
            config,
            wave,
            amplitude_mm,
            frequency_hz,
            status,
            b_kg: num(7)?,
            b_se: num(8)?,
            c_ns_per_m: num(9)?,
            c_se: num(10)?,
            f_n: num(11)?,
            f_se: num(12)?,
            k_e_n_per_m: num(13)?,
            k_e_se: num(14)?,
            f0_n: num(15)?,
            backlash_mm: num(16)?,
            backlash_se: num(17)?,
            backlash_deg: num(18)?,
            j_kg_m2: num(19)?,
            nrmse: num(20)?,
            r2: num(21)?,
            n_samples: int(22)?,
            cycles_used: int(23)?.map(|v| v as u32),
            flags: cell(24).split(';').map(str::trim).filter(|f| !f.is_empty()).map(String::from).collect(),
            model: FittedModel::default(),
            encoder_clock: None,
            model_cycle_n: None,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fitted_clock_maps_the_log_as_the_fitter_did() {
        // By hand: 50 ppm fast, the log's mid time 30 s at MTS 30.2 s: A = 0.2 + 30 - 1.00005 * 30
        // = 0.1985 s. A negative angle scale moves A by half a period (0.25 s at 2 Hz) towards
        // the larger overlap: the log's 0-41 s against the record's 0-40 s overlap 39.55 s at
        // A = 0.4485 s and 40 s at A = -0.0515 s.
        let clock = FittedClock { offset_s: 0.2, rate_ppm: 50.0, mid_log_s: 30.0, angle_scale: 1.0 };
        let al = clock.alignment(0.25, (0.0, 40.0), (0.0, 41.0));
        assert!((al.offset_s - 0.1985).abs() < 1e-12 && (al.rate_ratio - 1.00005).abs() < 1e-15, "{al:?}");
        assert!((al.to_mts_s(30.0) - 30.2).abs() < 1e-12);
        let reversed = FittedClock { angle_scale: -0.98, ..clock };
        let al = reversed.alignment(0.25, (0.0, 40.0), (0.0, 41.0));
        assert!((al.offset_s + 0.0515).abs() < 1e-12, "{al:?}");
        // With the log late in the record the later half period overlaps more.
        let al = reversed.alignment(0.25, (0.0, 40.0), (-1.0, 39.0));
        assert!((al.offset_s - 0.4485).abs() < 1e-12, "{al:?}");
    }

    #[test]
    fn fit_csv_reads_back_what_the_report_writes() {
        let run = crate::runname::parse_stem("VF-sin8-2").unwrap().run;
        let mut a = FitRow::empty(&run, 1, FitStatus::Flagged);
        a.b_kg = Some(501.25);
        a.b_se = Some(2.5);
        a.n_samples = Some(4096);
        a.cycles_used = Some(3);
        a.flags = vec!["tracking_error".into(), "warmup_excluded".into()];
        let b = FitRow::empty(&crate::runname::parse_stem("CF-sin3-0.05").unwrap().run, 2, FitStatus::Failed);
        let csv = crate::report::html::parameters_csv(&[a.clone(), b.clone()]);
        let back = read_fit_csv(&csv, "fits.csv").unwrap();
        // parameters_csv sorts by configuration: CF first.
        assert_eq!(back, vec![b, a]);
    }

    #[test]
    fn fit_csv_errors_name_line_and_column() {
        let head = FIT_COLUMNS.join(",");
        let bad = format!("{head}\nCF-sin3-0.05,1,CF,sin,3,0.05,ok,abc,,,,,,,,,,,,,,,,,\n");
        let e = read_fit_csv(&bad, "fits.csv").unwrap_err();
        assert_eq!(e.to_string(), "fits.csv, line 2: column `b_kg`: `abc` is not a number");
        let e = read_fit_csv("run_id,take\n", "fits.csv").unwrap_err();
        assert_eq!(e.to_string(), "fits.csv, line 1: no column `config` in the header");
    }
}
