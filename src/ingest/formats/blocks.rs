//! Blocks of rows and how they become one time series: compatible blocks (same channels) are
//! concatenated, others (peak/valley summaries) kept out; then roles, SI, time checks and rate.

use std::collections::BTreeMap;

use crate::rig::RigConfig;

use super::roles::{self, RawChannel};
use super::text::{self, Cursor, LineEnding, NumFmt, RowFault, sample_interval};
use super::units::{self, Quantity};
use super::{Encoding, Layout, ParsedFile, Role, Segment, SummaryBlock, SummaryChannel};

/// A file that cannot be read: line (1-based) and message; the path is added by `parse_bytes`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Fail {
    pub line: Option<usize>,
    pub message: String,
}

impl Fail {
    pub fn at(line: usize, message: impl Into<String>) -> Fail {
        Fail { line: Some(line), message: message.into() }
    }
    pub fn file(message: impl Into<String>) -> Fail {
        Fail { line: None, message: message.into() }
    }
}

/// A bad data row: dropped with a warning when it is the file's last line and looks cut short
/// (the complete rows before it are kept), otherwise the error for the whole file.
pub(crate) fn truncated_or_fail(
    cur: &mut Cursor<'_>,
    fault: RowFault,
    fmt: NumFmt,
    ncols: usize,
    warnings: &mut Vec<String>,
) -> Result<(), Fail> {
    let buf = cur.buf;
    if cur.rest_is_blank_from(fault.next) && fault.looks_truncated(buf, fmt) {
        warnings.push(format!(
            "line {}: last row is incomplete (`{}`): dropped, the complete rows before it kept",
            fault.line,
            text::show(&buf[fault.line_start..fault.line_end])
        ));
        cur.pos = buf.len();
        return Ok(());
    }
    Err(Fail::at(fault.line, fault.message(buf, ncols, fmt)))
}

/// Where a block starts inside a [`Table`].
#[derive(Debug, Clone)]
pub(crate) struct SegStart {
    /// Line of the block's tag line (or its first header line).
    pub line: usize,
    pub label: String,
    pub first_row: usize,
    /// Rows the block header announces (`Points:`, `Samples`).
    pub declared_rows: Option<usize>,
}

/// Columns of one channel set, possibly from several blocks.
#[derive(Debug, Clone, Default)]
pub(crate) struct Table {
    pub names: Vec<String>,
    pub units: Vec<String>,
    pub cols: Vec<Vec<f64>>,
    /// `(row, line)`: row `row` sits on line `line`, and following rows on following lines,
    /// up to the next anchor.
    pub anchors: Vec<(usize, usize)>,
    pub segments: Vec<SegStart>,
    pub has_time: bool,
}

impl Table {
    pub fn new(names: Vec<String>, units: Vec<String>, reserve_rows: usize) -> Table {
        let cols = (0..names.len()).map(|_| Vec::with_capacity(reserve_rows)).collect();
        let has_time = units.iter().any(|u| units::lookup(u).quantity == Quantity::Time);
        Table { names, units, cols, anchors: Vec::new(), segments: Vec::new(), has_time }
    }

    pub fn rows(&self) -> usize {
        self.cols.first().map_or(0, Vec::len)
    }

    /// Note that the next row read comes from `line`.
    pub fn anchor(&mut self, line: usize) {
        let r = self.rows();
        match self.anchors.last_mut() {
            Some(a) if a.0 == r => a.1 = line,
            _ => self.anchors.push((r, line)),
        }
    }

    /// The line a row was read from.
    #[cfg(test)]
    pub fn line_of_row(&self, row: usize) -> usize {
        line_of_row(&self.anchors, row)
    }

    fn same_channels(&self, names: &[String], units: &[String]) -> bool {
        self.names == names && self.units == units
    }

    fn append(&mut self, other: Table) {
        let off = self.rows();
        for (c, o) in self.cols.iter_mut().zip(other.cols) {
            c.extend(o);
        }
        self.anchors.extend(other.anchors.into_iter().map(|(r, l)| (r + off, l)));
        self.segments.extend(other.segments.into_iter().map(|mut s| {
            s.first_row += off;
            s
        }));
    }
}

/// The line a row was read from, given a table's anchors.
fn line_of_row(anchors: &[(usize, usize)], row: usize) -> usize {
    let i = anchors.partition_point(|a| a.0 <= row);
    match i {
        0 => row + 1,
        _ => {
            let (r0, l0) = anchors[i - 1];
            l0 + (row - r0)
        }
    }
}

/// Which table a block's rows go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Target {
    Series,
    KeptOut(usize),
}

/// Collects blocks: the first block with a time column fixes the channel set of the time series;
/// later blocks with that set join it, all others are kept out.
#[derive(Debug, Default)]
pub(crate) struct Collector {
    series: Option<Table>,
    kept_out: Vec<Table>,
}

/// The header of a block: where it starts, its tag, its channels and the rows it announces.
#[derive(Debug, Clone)]
pub(crate) struct BlockHead<'a> {
    pub line: usize,
    pub label: &'a str,
    pub names: Vec<String>,
    pub units: Vec<String>,
    pub declared_rows: Option<usize>,
}

impl Collector {
    /// Start a block; `time_override` is the rig's time channel name (makes a block a time
    /// series even without a time unit); `reserve_rows` sizes a new series table.
    pub fn begin(&mut self, head: BlockHead<'_>, time_override: Option<&str>, reserve_rows: usize) -> Target {
        let BlockHead { line, label, names, units, declared_rows } = head;
        let seg = |first_row| SegStart { line, label: label.to_string(), first_row, declared_rows };
        if let Some(s) = self.series.as_mut()
            && s.same_channels(&names, &units)
        {
            let r = s.rows();
            s.segments.push(seg(r));
            return Target::Series;
        }
        let mut t = Table::new(names, units, 0);
        if let Some(name) = time_override {
            t.has_time |= t.names.iter().any(|n| n.trim() == name.trim());
        }
        t.segments.push(seg(0));
        if self.series.is_none() && t.has_time {
            for c in t.cols.iter_mut() {
                c.reserve(reserve_rows);
            }
            self.series = Some(t);
            Target::Series
        } else {
            for c in t.cols.iter_mut() {
                c.reserve(declared_rows.unwrap_or(8).min(reserve_rows.max(8)));
            }
            self.kept_out.push(t);
            Target::KeptOut(self.kept_out.len() - 1)
        }
    }

    pub fn table(&mut self, t: Target) -> &mut Table {
        match t {
            Target::Series => self.series.as_mut().expect("series table exists once targeted"),
            Target::KeptOut(i) => &mut self.kept_out[i],
        }
    }

    pub fn is_empty(&self) -> bool {
        self.series.is_none() && self.kept_out.is_empty()
    }

    /// The time series and the blocks kept out of it. Without any block with a time column,
    /// the first block (and the later ones with its channels) is the series.
    pub fn finish(mut self) -> (Option<Table>, Vec<Table>) {
        if self.series.is_none() && !self.kept_out.is_empty() {
            let mut series = self.kept_out.remove(0);
            let mut rest = Vec::new();
            for t in self.kept_out.drain(..) {
                if series.same_channels(&t.names, &t.units) {
                    series.append(t);
                } else {
                    rest.push(t);
                }
            }
            return (Some(series), rest);
        }
        (self.series, self.kept_out)
    }
}

/// What a layout reader hands to [`finish`].
#[derive(Debug)]
pub(crate) struct Assembled {
    pub layout: Layout,
    pub decimal_separator: u8,
    pub series: Table,
    pub kept_out: Vec<Table>,
    pub warnings: Vec<String>,
    pub notes: Vec<String>,
    pub metadata: BTreeMap<String, String>,
    pub language: Option<String>,
}

impl Assembled {
    pub fn new(layout: Layout, decimal_separator: u8) -> Assembled {
        Assembled {
            layout,
            decimal_separator,
            series: Table::default(),
            kept_out: Vec::new(),
            warnings: Vec::new(),
            notes: Vec::new(),
            metadata: BTreeMap::new(),
            language: None,
        }
    }
}

fn list_names(names: &[String]) -> String {
    names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
}

/// Roles, SI conversion, time checks, rate, segments: the final [`ParsedFile`].
pub(crate) fn finish(
    a: Assembled,
    encoding: Encoding,
    line_ending: LineEnding,
    rig: &RigConfig,
) -> Result<ParsedFile, Fail> {
    let Assembled { layout, decimal_separator, series, kept_out, mut warnings, mut notes, metadata, language } = a;

    // blocks kept out of the time series
    let mut summary_blocks = Vec::new();
    for t in kept_out {
        let seg = t.segments.first().cloned().unwrap_or(SegStart {
            line: 0,
            label: String::new(),
            first_row: 0,
            declared_rows: None,
        });
        let reason = if t.has_time {
            "its channels differ from the time series'".to_string()
        } else {
            "no time column: a peak/valley summary".to_string()
        };
        warnings.push(format!(
            "line {}: block `{}` ({} channels: {}; {} rows) kept out of the time series ({reason})",
            seg.line,
            seg.label,
            t.names.len(),
            list_names(&t.names),
            t.rows()
        ));
        let rows = t.rows();
        summary_blocks.push(SummaryBlock {
            line: seg.line,
            label: seg.label,
            reason,
            rows,
            channels: t
                .names
                .into_iter()
                .zip(t.units)
                .zip(t.cols)
                .map(|((name, unit), values)| SummaryChannel { name, unit, values })
                .collect(),
        });
    }

    let rows = series.rows();
    let Table { names, units, cols, anchors, segments: seg_starts, .. } = series;
    let line_of = |row: usize| line_of_row(&anchors, row);
    let raw: Vec<RawChannel> = names
        .into_iter()
        .zip(units)
        .zip(cols)
        .map(|((name, unit), values)| RawChannel { name, unit, values })
        .collect();
    let channels = roles::assign_with(raw, rig, &mut warnings, &mut notes, layout == Layout::Lvm);

    // segments of the series
    let mut segments: Vec<Segment> = Vec::with_capacity(seg_starts.len());
    for (k, s) in seg_starts.iter().enumerate() {
        let end = seg_starts.get(k + 1).map_or(rows, |n| n.first_row);
        let n = end.saturating_sub(s.first_row);
        if let Some(d) = s.declared_rows
            && d != n
        {
            warnings.push(format!(
                "line {}: block `{}` declares {d} rows (`Points`/`Samples`) but holds {n}",
                s.line, s.label
            ));
        }
        segments.push(Segment {
            line: s.line,
            label: s.label.clone(),
            first_row: s.first_row,
            rows: n,
            t_start_s: None,
            t_end_s: None,
        });
    }

    let time = channels.iter().find(|c| c.role == Role::Time);
    let mut sample_rate_hz = None;
    let (mut t_start_s, mut t_end_s) = (None, None);
    if let Some(tc) = time {
        let t = &tc.values;
        if let Some(r) = t.iter().position(|v| !v.is_finite()) {
            return Err(Fail::at(
                line_of(r),
                format!("time column `{}` holds `{}`: expected a finite time", tc.name, t[r]),
            ));
        }
        for seg in segments.iter_mut() {
            let range = seg.first_row..seg.first_row + seg.rows;
            if seg.rows > 0 {
                seg.t_start_s = Some(t[range.start]);
                seg.t_end_s = Some(t[range.end - 1]);
            }
            for r in range.start + 1..range.end {
                if t[r] < t[r - 1] {
                    return Err(Fail::at(
                        line_of(r),
                        format!(
                            "time goes backwards inside block `{}`: {} s after {} s (column `{}`); expected non-decreasing time",
                            seg.label,
                            t[r],
                            t[r - 1],
                            tc.name
                        ),
                    ));
                }
            }
        }
        let dt = sample_interval(t);
        sample_rate_hz = dt.map(|d| 1.0 / d);
        // between blocks: restarts, repeats, gaps
        let mut gaps = Vec::new();
        let mut prev_end: Option<f64> = None;
        for seg in segments.iter().filter(|s| s.rows > 0) {
            let first = t[seg.first_row];
            if let Some(pe) = prev_end {
                let line = line_of(seg.first_row);
                if first < pe {
                    warnings.push(format!(
                        "line {line}: time restarts at {first} s in block `{}` (the previous block ended at {pe} s); rows kept",
                        seg.label
                    ));
                } else if first == pe {
                    warnings.push(format!(
                        "line {line}: time repeats {first} s at the start of block `{}`; rows kept",
                        seg.label
                    ));
                } else if let Some(d) = dt
                    && first - pe > 1.5 * d
                {
                    gaps.push((first - pe, line));
                }
            }
            prev_end = seg.t_end_s;
        }
        if !gaps.is_empty() {
            let (largest, at) = gaps.iter().copied().fold((0.0, 0), |m, g| if g.0 > m.0 { g } else { m });
            warnings.push(format!(
                "line {}: the time series is not contiguous: {} gap{} between blocks (largest {largest:.6} s, at line {at})",
                gaps[0].1,
                gaps.len(),
                if gaps.len() == 1 { "" } else { "s" }
            ));
        }
        if rows > 0 {
            t_start_s = Some(t[0]);
            t_end_s = Some(t[rows - 1]);
        }
    } else if rows > 0 {
        warnings.push("no time column found: no sample rate".to_string());
    }

    Ok(ParsedFile {
        layout,
        encoding,
        decimal_separator: decimal_separator as char,
        channels,
        rows,
        blocks: segments.len(),
        sample_rate_hz,
        t_start_s,
        t_end_s,
        warnings,
        line_ending,
        language,
        metadata,
        segments,
        summary_blocks,
        notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_of_row_follows_anchors() {
        let mut t = Table::new(vec!["a".into()], vec!["s".into()], 0);
        t.anchor(8);
        t.cols[0].extend([1.0, 2.0, 3.0]);
        t.anchor(14); // a repeated header took lines 11-13
        t.cols[0].extend([4.0, 5.0]);
        assert_eq!((t.line_of_row(0), t.line_of_row(2), t.line_of_row(3), t.line_of_row(4)), (8, 10, 14, 15));
    }
}
