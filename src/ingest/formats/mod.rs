//! Hand-written readers of the lab's file formats (MTS 793, MTS TestSuite, plain delimited text,
//! LabVIEW `.lvm`, headerless encoder text), each turning raw bytes into SI channels.
//!
//! Entry points: [`parse_bytes`] / [`parse_file`]. The layout is decided from content
//! (`detect.rs`), the bytes are decoded once (`text.rs`: UTF-8, UTF-8 with BOM, else cp1252; data
//! rows are parsed straight from the bytes), a layout reader collects blocks (`mts793.rs`,
//! `plain.rs` for plain and TestSuite, `lvm.rs`, `encoder_text.rs`), and `blocks.rs` joins the
//! compatible blocks, assigns roles (`roles.rs`, units from `units.rs`), converts to SI, checks
//! the time column and measures the rate.
//!
//! Throughput of the MTS 793 reader:
//! `cargo test --test integration mts793_throughput -- --ignored --nocapture` (40 MB in memory).

use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

use crate::rig::RigConfig;

mod blocks;
mod datetime;
mod detect;
mod encoder_text;
mod lvm;
mod mts793;
mod plain;
mod roles;
pub mod text;
mod textcols;
pub mod units;

pub use text::LineEnding;

/// Which of the known layouts a file was written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// MTS 793 (MPT / Basic TestWare) export with a locale signature line.
    Mts793,
    /// MTS TestSuite export (`File Path:` / `Test:` header lines).
    TestSuite,
    /// Plain delimited text with one header row.
    Plain,
    /// LabVIEW Measurement File.
    Lvm,
    /// Headerless encoder text (time, angle) from "Write To Spreadsheet File".
    EncoderText,
}

impl Layout {
    pub fn as_str(self) -> &'static str {
        match self {
            Layout::Mts793 => "mts793",
            Layout::TestSuite => "test_suite",
            Layout::Plain => "plain",
            Layout::Lvm => "lvm",
            Layout::EncoderText => "encoder_text",
        }
    }
}

/// Text encoding the file was decoded from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Encoding {
    Utf8,
    Utf8Bom,
    /// Latin-1 / Windows-1252.
    Latin1,
}

/// What a channel is to the bench model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Time since the start of acquisition, s.
    Time,
    /// Measured terminal displacement `S`, m.
    Displacement,
    /// Measured force `F`, N.
    Force,
    /// Command / set-point channel (displacement command in m, or force command in N).
    Command,
    /// Flywheel angle `theta`, rad.
    EncoderAngle,
    /// Anything else (dates, counts, other transducers): kept in the catalog, not used by the model.
    Other,
}

/// One column of a file, converted to SI.
#[derive(Debug, Clone, Serialize)]
pub struct Channel {
    /// Name as written in the file, trailing white space removed.
    pub name: String,
    /// Unit as written in the file (empty when the file gives none).
    pub unit: String,
    pub role: Role,
    /// SI unit of `values` (`s`, `m`, `N`, `rad`, or the original unit for `Other`).
    pub si_unit: String,
    /// Factor that took the original numbers to SI (`values = raw * si_scale`).
    pub si_scale: f64,
    /// The samples, in SI.
    #[serde(skip)]
    pub values: Vec<f64>,
}

/// Everything one file holds, as `benchproc inspect` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct ParsedFile {
    pub layout: Layout,
    pub encoding: Encoding,
    /// `.` or `,`.
    pub decimal_separator: char,
    pub channels: Vec<Channel>,
    /// Number of rows of the time series (all blocks concatenated).
    pub rows: usize,
    /// Number of data blocks (MTS acquisition blocks, LVM segments) that make up the time series.
    pub blocks: usize,
    /// Sample rate measured from the time column, if there is one: the median positive interval,
    /// refined as the mean of the intervals within ±50 % of it (see `text::sample_interval`).
    pub sample_rate_hz: Option<f64>,
    pub t_start_s: Option<f64>,
    pub t_end_s: Option<f64>,
    /// Everything unusual that was handled, each naming the line it concerns.
    pub warnings: Vec<String>,
    /// How the lines end (`crlf`, `lf`, ...).
    pub line_ending: LineEnding,
    /// UI language of an MTS 793 export (`ENU`, `DEU`), when its signature is not masked.
    pub language: Option<String>,
    /// Header entries: MTS signature, TestSuite `Test:`/`Date:` lines, LVM file header keys.
    pub metadata: BTreeMap<String, String>,
    /// The blocks (MTS acquisitions, LVM segments) that make up the time series, in order.
    pub segments: Vec<Segment>,
    /// Blocks recognised but kept out of the time series (peak/valley summaries, other channel sets).
    pub summary_blocks: Vec<SummaryBlock>,
    /// Decisions taken that are not anomalies (angle unit from values, dropped duplicate time
    /// columns, comment column counts, skipped sections).
    pub notes: Vec<String>,
}

/// One block of the time series.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segment {
    /// Line of the block's tag line / segment header (1-based).
    pub line: usize,
    /// Tag of the block (`Cyclic Acquisition`, `Datenerfassung`, `segment 1`, ...).
    pub label: String,
    /// Index of the block's first row in the time series.
    pub first_row: usize,
    pub rows: usize,
    pub t_start_s: Option<f64>,
    pub t_end_s: Option<f64>,
}

/// A block kept out of the time series, with its values as written (not converted to SI).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SummaryBlock {
    pub line: usize,
    pub label: String,
    /// Why it is not part of the time series.
    pub reason: String,
    pub rows: usize,
    pub channels: Vec<SummaryChannel>,
}

/// A column of a [`SummaryBlock`], raw values in the file's unit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SummaryChannel {
    pub name: String,
    pub unit: String,
    /// Shown in JSON only for short blocks (peak/valley summaries), not for long kept-out blocks.
    #[serde(skip_serializing_if = "more_than_a_summary")]
    pub values: Vec<f64>,
}

fn more_than_a_summary(v: &[f64]) -> bool {
    v.len() > 16
}

/// A file that cannot be read, with the line and what was expected there.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct ParseError {
    pub path: String,
    /// 1-based line number, when the problem is on one line.
    pub line: Option<usize>,
    pub message: String,
}

impl ParsedFile {
    /// The channel with the given role, if any (the first one).
    pub fn channel(&self, role: Role) -> Option<&Channel> {
        self.channels.iter().find(|c| c.role == role)
    }
}

/// Read one file of any known layout. The layout is decided by content, not by extension.
///
/// Never panics; a file that cannot be read gives a [`ParseError`] naming the line and what was
/// expected there.
pub fn parse_bytes(path: &Path, bytes: &[u8], rig: &RigConfig) -> Result<ParsedFile, ParseError> {
    let err = |f: blocks::Fail| ParseError { path: path.display().to_string(), line: f.line, message: f.message };
    let mut text = text::decode(bytes);
    let mut layout = detect::detect(&text).map_err(err)?;
    // A plain table whose time is written as dates and times of day (see `datetime`).
    let mut stamped_note = None;
    if layout == Layout::Plain
        && let Some(r) = datetime::rewrite(&text.body)
    {
        stamped_note = Some(format!(
            "{} date-time stamps read as seconds after the first, `{}` (no time zone)",
            r.stamps, r.origin
        ));
        text.body = std::borrow::Cow::Owned(r.body);
        layout = detect::detect(&text).map_err(err)?;
    }
    let assembled = match layout {
        Layout::Mts793 => mts793::parse(&text, rig),
        Layout::TestSuite => plain::parse(&text, Layout::TestSuite),
        Layout::Plain => plain::parse(&text, Layout::Plain),
        Layout::Lvm => lvm::parse(&text, rig),
        Layout::EncoderText => encoder_text::parse(&text, rig),
    };
    // A plain table that could not be read, once more without its text columns (see `textcols`).
    let mut text_columns_note = None;
    let assembled = match assembled {
        Err(_)
            if layout == Layout::Plain
                && let Some(r) = textcols::rewrite(&text.body) =>
        {
            text_columns_note = Some(text_columns_note_of(&r));
            text.body = std::borrow::Cow::Owned(r.body);
            plain::parse(&text, Layout::Plain)
        }
        other => other,
    }
    .map_err(err)?;
    let mut assembled = assembled;
    assembled.notes.extend(text_columns_note);
    assembled.notes.extend(stamped_note);
    if text.unquoted {
        assembled
            .notes
            .push("the fields are in double quotes (a TestSuite or Bluehill CSV export): quotes removed".into());
    }
    blocks::finish(assembled, text.encoding, text.line_ending, rig).map_err(err)
}

/// The note of a table read without its text columns.
fn text_columns_note_of(r: &textcols::Rewritten) -> String {
    let list = |names: &[String]| names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ");
    let mut note = format!("the rows hold text among their numbers: text columns {} left out", list(&r.text_columns));
    if !r.empty_columns.is_empty() {
        note.push_str(&format!(", and the empty columns {}", list(&r.empty_columns)));
    }
    note
}

/// Read one file from disk.
pub fn parse_file(path: &Path, rig: &RigConfig) -> Result<ParsedFile, ParseError> {
    let bytes = std::fs::read(path).map_err(|e| ParseError {
        path: path.display().to_string(),
        line: None,
        message: format!("cannot read file: {e}"),
    })?;
    parse_bytes(path, &bytes, rig)
}
