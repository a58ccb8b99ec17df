//! LabVIEW Measurement Files (`.lvm`): file header keys, segments with their own header
//! (`Channels`, `Samples`, `Y_Unit_Label`, `X0`, `Delta_X`), a names row ending in `Comment`, data.
//!
//! `X_Columns` `No`: the x column is empty and time is `X0 + i * Delta_X`; `One`: one time column;
//! `Multi`: one time column per channel (the first is the time, identical copies are dropped).

use crate::rig::RigConfig;

use super::blocks::{Assembled, BlockHead, Collector, Fail};
use super::text::{self, Cursor, Sep, Text, to_string};
use super::{Encoding, Layout};

const END_OF_HEADER: &[u8] = b"***End_of_Header***";
const START_SPECIAL: &[u8] = b"***Start_Special***";
const END_SPECIAL: &[u8] = b"***End_Special***";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum XColumns {
    No,
    One,
    Multi,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Col {
    X,
    Y(usize),
    Comment,
}

fn split(line: &[u8], sep: Sep) -> Vec<&[u8]> {
    let c = if sep == Sep::Comma { b',' } else { b'\t' };
    line.split(|&b| b == c).map(text::trim).collect()
}

fn key_value(line: &[u8], enc: Encoding) -> (String, String) {
    let t = text::trim(line);
    let i = t.iter().position(|&b| b == b'\t' || b == b',').unwrap_or(t.len());
    let k = to_string(text::trim(&t[..i]), enc);
    let v = if i < t.len() { to_string(text::trim(&t[i + 1..]), enc) } else { String::new() };
    // a value followed by tab padding
    let v = v.split('\t').next().unwrap_or("").trim().to_string();
    (k, v)
}

fn is_number(f: &[u8], dec: u8) -> bool {
    text::parse_field(f, dec).is_some()
}

/// A header number written with either separator (LVM 0.92 mixes them).
fn header_number(s: &str, dec: u8) -> Option<f64> {
    let other = if dec == b'.' { b',' } else { b'.' };
    text::parse_field(s.as_bytes(), dec).or_else(|| text::parse_field(s.as_bytes(), other))
}

/// Is this line a data row (first field a number, or empty with a number after it)?
fn is_data_row(fields: &[&[u8]], dec: u8) -> bool {
    match fields {
        [first, ..] if is_number(first, dec) => true,
        [[], second, ..] => is_number(second, dec),
        _ => false,
    }
}

/// A line of white space and separators only (a comma-separated LVM writes `,` for a blank line).
fn is_blank_row(line: &[u8], sep: Sep) -> bool {
    let c = if sep == Sep::Comma { b',' } else { b'\t' };
    line.iter().all(|&b| b == c || b.is_ascii_whitespace())
}

/// One segment's header entries: key and the values after it, by position.
struct SegHeader {
    entries: Vec<(String, Vec<String>)>,
}

impl SegHeader {
    fn values(&self, key: &str) -> Option<&[String]> {
        self.entries.iter().find(|(k, _)| k.eq_ignore_ascii_case(key)).map(|(_, v)| v.as_slice())
    }
    /// The value of `key` for channel `k` (Multi: every second field), falling back to the first.
    fn get(&self, key: &str, k: usize, x: XColumns) -> Option<&str> {
        let v = self.values(key)?;
        // With an x column per channel a value stands before its blank (LabVIEW: `Volts`, ``,
        // `g`), or after it, over its channel's data column (NI Multisim: ``, `V`, ``, `V`).
        let after_blank = v.first().is_some_and(|s| s.is_empty()) && v.get(1).is_some_and(|s| !s.is_empty());
        let idx = if x == XColumns::Multi { 2 * k + usize::from(after_blank) } else { k };
        v.get(idx).filter(|s| !s.is_empty()).or_else(|| v.iter().find(|s| !s.is_empty())).map(String::as_str)
    }
}

/// Read an LVM file.
pub(crate) fn parse(t: &Text<'_>, _rig: &RigConfig) -> Result<Assembled, Fail> {
    let buf: &[u8] = &t.body;
    let enc = t.encoding;
    let mut cur = Cursor::new(buf);
    cur.skip_blank();
    let (first_line, _) = cur.next_line().ok_or_else(|| Fail::file("empty file"))?;
    let mut a = Assembled::new(Layout::Lvm, b'.');
    let mut closed = false;
    while let Some((_, l)) = cur.next_line() {
        let tl = text::trim(l);
        if tl.starts_with(END_OF_HEADER) {
            closed = true;
            break;
        }
        if tl.is_empty() {
            continue;
        }
        let (k, v) = key_value(l, enc);
        a.metadata.entry(k).or_insert(v);
    }
    if !closed {
        return Err(Fail::at(first_line, "LVM file header is not closed: expected a line `***End_of_Header***`"));
    }
    let meta = |k: &str| a.metadata.get(k).map(String::as_str);
    let sep = match meta("Separator") {
        None | Some("Tab") => Sep::Tab,
        Some("Comma") => Sep::Comma,
        Some(other) => return Err(Fail::file(format!("LVM header: Separator `{other}`: expected `Tab` or `Comma`"))),
    };
    let xcols = match meta("X_Columns") {
        None | Some("One") => XColumns::One,
        Some("No") => XColumns::No,
        Some("Multi") => XColumns::Multi,
        Some(other) => {
            return Err(Fail::file(format!("LVM header: X_Columns `{other}`: expected `No`, `One` or `Multi`")));
        }
    };
    let declared_dec = match meta("Decimal_Separator") {
        None => None,
        Some(".") => Some(b'.'),
        Some(",") => Some(b','),
        Some(other) => return Err(Fail::file(format!("LVM header: Decimal_Separator `{other}`: expected `.` or `,`"))),
    };
    let writer = meta("Writer_Version").unwrap_or("?").to_string();
    // data rows decide the decimal separator when the header does not (old writers)
    let inferred = {
        let mut c = Cursor { buf, pos: cur.pos, line: 0 };
        let mut sample = Vec::new();
        while let Some((_, l)) = c.next_line() {
            let f = split(l, sep);
            if is_data_row(&f, b'.') || is_data_row(&f, b',') {
                sample.push(l);
                if sample.len() >= 200 {
                    break;
                }
            }
        }
        text::infer_decimal(sample.into_iter(), sep)
    };
    let dec = match (declared_dec, inferred) {
        (Some(d), Some(i)) if d != i => {
            a.warnings.push(format!(
                "LVM header declares Decimal_Separator `{}` but the data use `{}`; using `{}`",
                d as char, i as char, i as char
            ));
            i
        }
        (Some(d), _) => d,
        (None, i) => {
            let d = i.unwrap_or(b'.');
            a.notes.push(format!(
                "no Decimal_Separator key (LVM writer version {writer}): `{}` inferred from the data rows",
                d as char
            ));
            d
        }
    };
    a.decimal_separator = dec;

    let mut col = Collector::default();
    let mut seg_no = 0;
    let mut specials = 0;
    loop {
        while cur.peek().is_some_and(|(l, _)| is_blank_row(l, sep)) {
            cur.next_line();
        }
        if cur.at_end() {
            break;
        }
        // A special block (NI Multisim writes its page and graph titles in them): no data.
        if cur.peek().is_some_and(|(l, _)| text::trim(l).starts_with(START_SPECIAL)) {
            let start = cur.line;
            cur.next_line();
            loop {
                let Some((_, l)) = cur.next_line() else {
                    return Err(Fail::at(start, "special block not closed: expected `***End_Special***`".to_string()));
                };
                if text::trim(l).starts_with(END_SPECIAL) {
                    break;
                }
            }
            specials += 1;
            continue;
        }
        seg_no += 1;
        let seg_line = cur.line;
        let label = format!("segment {seg_no}");
        // segment header
        let mut hdr = SegHeader { entries: Vec::new() };
        loop {
            let Some((n, l)) = cur.next_line() else {
                return Err(Fail::at(seg_line, format!("{label}: header not closed: expected `***End_of_Header***`")));
            };
            if text::trim(l).starts_with(END_OF_HEADER) {
                break;
            }
            if is_blank_row(l, sep) {
                continue;
            }
            let f = split(l, sep);
            if hdr.entries.is_empty() && (is_data_row(&f, dec) || f[0].is_empty()) {
                return Err(Fail::at(
                    n,
                    format!(
                        "expected a segment header (`Channels`, `Samples`, ... `***End_of_Header***`), found `{}`",
                        text::show(l)
                    ),
                ));
            }
            hdr.entries.push((to_string(f[0], enc), f[1..].iter().map(|v| to_string(v, enc)).collect()));
        }
        let nch: usize = hdr.get("Channels", 0, XColumns::One).and_then(|v| v.parse().ok()).ok_or_else(|| {
            Fail::at(seg_line, format!("{label}: expected `Channels` with a count in the segment header"))
        })?;

        // names row (optional)
        let mut names_row: Option<(usize, Vec<String>)> = None;
        if let Some((l, _)) = cur.peek() {
            let f = split(l, sep);
            if !is_blank_row(l, sep) && !is_data_row(&f, dec) && !f[0].eq_ignore_ascii_case(b"Channels") {
                let n = cur.line;
                cur.next_line();
                let mut names: Vec<String> = f.iter().map(|v| to_string(v, enc)).collect();
                while names.last().is_some_and(|s| s.is_empty()) {
                    names.pop();
                }
                names_row = Some((n, names));
            }
        }
        let (layout, y_names): (Vec<Col>, Vec<String>) = match &names_row {
            Some((_, names)) => {
                let mut lay = Vec::new();
                let mut ys = Vec::new();
                for (i, n) in names.iter().enumerate() {
                    if i + 1 == names.len() && n.eq_ignore_ascii_case("Comment") {
                        lay.push(Col::Comment);
                    } else if is_x_name(n) {
                        lay.push(Col::X);
                    } else {
                        lay.push(Col::Y(ys.len()));
                        ys.push(n.clone());
                    }
                }
                (lay, ys)
            }
            None => {
                let mut lay = Vec::new();
                let mut ys = Vec::new();
                for k in 0..nch {
                    if xcols == XColumns::Multi || k == 0 {
                        lay.push(Col::X);
                    }
                    lay.push(Col::Y(k));
                    ys.push(format!("Untitled {}", k + 1));
                }
                (lay, ys)
            }
        };
        let ny = y_names.len();
        if ny != nch {
            a.warnings.push(format!("line {seg_line}: {label} declares {nch} channels but its names row lists {ny}"));
        }
        let nx = layout.iter().filter(|c| **c == Col::X).count();
        if xcols != XColumns::No && nx == 0 {
            return Err(Fail::at(
                seg_line,
                format!("{label}: X_Columns {xcols:?} but no `X_Value` column in the names row"),
            ));
        }

        // rows
        let first_row_line = cur.line;
        let mut ys: Vec<Vec<f64>> = vec![Vec::new(); ny];
        let mut xs: Vec<Vec<f64>> = vec![Vec::new(); nx];
        let mut comments: Vec<String> = Vec::new();
        // Empty fields of each y channel: how many, and the line of the first. LabVIEW leaves a
        // channel's field empty where it has no sample (a channel of fewer `Samples` than the
        // segment's rows, or none at all).
        let mut empty: Vec<(usize, usize)> = vec![(0, 0); ny];
        let needed = layout.iter().rposition(|c| !matches!(c, Col::Comment)).map_or(0, |i| i + 1);
        while let Some((l, _)) = cur.peek() {
            if is_blank_row(l, sep) {
                break;
            }
            let f = split(l, sep);
            if !is_data_row(&f, dec) {
                break;
            }
            let n = cur.line;
            let (_, next) = cur.peek().expect("peeked");
            if f.len() < needed {
                if cur.rest_is_blank_from(next) {
                    a.warnings.push(format!(
                        "line {n}: last row is incomplete (`{}`): dropped, the complete rows before it kept",
                        text::show(l)
                    ));
                    cur.pos = buf.len();
                    break;
                }
                return Err(Fail::at(
                    n,
                    format!(
                        "expected {needed} fields separated by {}, found {}: `{}`",
                        sep.describe(),
                        f.len(),
                        text::show(l)
                    ),
                ));
            }
            let mut row_y: Vec<f64> = Vec::with_capacity(ny);
            let mut row_x: Vec<f64> = Vec::with_capacity(nx);
            for (ci, kind) in layout.iter().enumerate() {
                let field = f.get(ci).copied().unwrap_or(b"");
                let what = match kind {
                    Col::Comment => {
                        if !field.is_empty() {
                            comments.push(to_string(field, enc));
                        }
                        continue;
                    }
                    Col::X if xcols == XColumns::No => continue,
                    // the time column of a channel without a sample there (`X_Columns Multi`)
                    Col::X if field.is_empty() && !row_x.is_empty() => {
                        row_x.push(f64::NAN);
                        continue;
                    }
                    Col::X => "X_Value".to_string(),
                    Col::Y(k) if field.is_empty() => {
                        let e = &mut empty[*k];
                        if e.0 == 0 {
                            e.1 = n;
                        }
                        e.0 += 1;
                        row_y.push(f64::NAN);
                        continue;
                    }
                    Col::Y(k) => y_names[*k].clone(),
                };
                let Some(v) = text::parse_field(field, dec) else {
                    let dname = if dec == b',' { "decimal comma" } else { "decimal point" };
                    return Err(Fail::at(
                        n,
                        format!(
                            "expected a number ({dname}) in field {} (`{what}`), found `{}`",
                            ci + 1,
                            text::show(field)
                        ),
                    ));
                };
                match kind {
                    Col::X => row_x.push(v),
                    _ => row_y.push(v),
                }
            }
            for (c, v) in ys.iter_mut().zip(row_y) {
                c.push(v);
            }
            for (c, v) in xs.iter_mut().zip(row_x) {
                c.push(v);
            }
            cur.next_line();
        }
        let rows = ys.first().map_or(0, Vec::len).max(xs.first().map_or(0, Vec::len));

        // time column
        let x_dim = hdr.get("X_Dimension", 0, xcols).unwrap_or("Time");
        let x_is_time = x_dim.eq_ignore_ascii_case("time");
        let time: Vec<f64> = if xcols == XColumns::No {
            let x0 = hdr.get("X0", 0, xcols).and_then(|s| header_number(s, dec));
            let dx = hdr.get("Delta_X", 0, xcols).and_then(|s| header_number(s, dec));
            let (Some(x0), Some(dx)) = (x0, dx) else {
                return Err(Fail::at(
                    seg_line,
                    format!("{label}: X_Columns No needs numeric `X0` and `Delta_X` in the segment header"),
                ));
            };
            // time = X0 + i * Delta_X (LVM format, X_Columns No)
            (0..rows).map(|i| x0 + i as f64 * dx).collect()
        } else {
            xs.first().cloned().unwrap_or_default()
        };
        let mut names = vec!["X_Value".to_string()];
        let mut units = vec![if x_is_time { "s".to_string() } else { String::new() }];
        let mut values = vec![time];
        for (k, (name, v)) in y_names.iter().zip(ys).enumerate() {
            let (blank, first_blank) = empty[k];
            if blank > 0 && blank == rows {
                a.notes
                    .push(format!("{label}: channel `{name}` has no samples (its {rows} fields are empty): left out"));
                continue;
            }
            if blank > 0 {
                a.warnings.push(format!(
                    "line {first_blank}: {label}: channel `{name}` has {blank} empty fields of {rows} rows \
                     (no sample there): read as missing (NaN)"
                ));
            }
            let unit = hdr
                .get("Y_Unit_Label", k, xcols)
                .map(str::to_string)
                .unwrap_or_else(|| super::units::split_name_unit(name).1);
            names.push(name.clone());
            units.push(unit);
            values.push(v);
        }
        if xs.len() > 1 {
            let mut dropped = 0;
            for (j, x) in xs.iter().enumerate().skip(1) {
                // where its channel has samples (empty fields elsewhere, see `empty`)
                let same = x.iter().zip(&xs[0]).all(|(a, b)| a.is_nan() || a == b);
                if same {
                    dropped += 1;
                } else {
                    let of = y_names.get(j).map_or(String::new(), |n| format!(" ({n})"));
                    a.warnings.push(format!(
                        "line {first_row_line}: {label}: time column {} differs from the first; kept as a separate channel",
                        j + 1
                    ));
                    names.push(format!("X_Value{of}"));
                    units.push(units[0].clone());
                    values.push(x.clone());
                }
            }
            if dropped > 0 {
                a.notes.push(format!(
                    "{label}: X_Columns Multi: {dropped} time column{} identical to the first dropped",
                    if dropped == 1 { "" } else { "s" }
                ));
            }
        }
        if !comments.is_empty() {
            let mut distinct: Vec<(String, usize)> = Vec::new();
            for c in &comments {
                match distinct.iter_mut().find(|d| &d.0 == c) {
                    Some(d) => d.1 += 1,
                    None => distinct.push((c.clone(), 1)),
                }
            }
            let list: Vec<String> = distinct.iter().take(5).map(|(c, n)| format!("`{c}` x{n}")).collect();
            a.notes.push(format!(
                "{label}: `Comment` column holds text on {} of {rows} rows (ignored): {}",
                comments.len(),
                list.join(", ")
            ));
        }
        if rows == 0 {
            a.notes.push(format!("line {seg_line}: {label} holds no rows"));
        }
        let declared = hdr.get("Samples", 0, xcols).and_then(|s| s.parse::<usize>().ok());
        let target =
            col.begin(BlockHead { line: seg_line, label: &label, names, units, declared_rows: declared }, None, rows);
        let table = col.table(target);
        table.anchor(first_row_line);
        for (c, v) in table.cols.iter_mut().zip(values) {
            c.extend(v);
        }
    }
    if col.is_empty() {
        return Err(Fail::file("LVM file without any segment: expected a segment header after the file header"));
    }
    if specials > 0 {
        a.notes.push(format!("{specials} special block(s) (`***Start_Special***` ... `***End_Special***`) skipped"));
    }
    let (series, kept) = col.finish();
    a.series = series.unwrap_or_default();
    a.kept_out = kept;
    Ok(a)
}

/// Is `name` an x column's in a names row: `X_Value`, or numbered as NI Multisim writes its
/// LVM exports (`X_Value_1`, `X_Value_2`)?
fn is_x_name(name: &str) -> bool {
    let Some(head) = name.get(..7).filter(|h| h.eq_ignore_ascii_case("X_Value")) else { return false };
    let rest = &name[head.len()..];
    rest.is_empty() || rest.strip_prefix('_').is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

#[cfg(test)]
mod tests {
    use crate::ingest::formats::{Layout, ParseError, ParsedFile, Role, parse_bytes};
    use crate::rig::RigConfig;
    use std::path::Path;

    fn parse_str(s: &str) -> Result<ParsedFile, ParseError> {
        parse_bytes(Path::new("e.lvm"), s.as_bytes(), &RigConfig::default())
    }

    const HEAD_COMMA: &str = "LabVIEW Measurement,\nWriter_Version,2\nSeparator,Comma\nDecimal_Separator,.\nX_Columns,One\n***End_of_Header***,\n\n";

    fn seg_comma(channel: &str, unit: &str, rows: &[(f64, f64)]) -> String {
        let mut s = format!(
            "Channels,1,\nSamples,{},\nY_Unit_Label,{unit},\nX_Dimension,Time,\nX0,0.0,\nDelta_X,0.00333,\n***End_of_Header***,,\nX_Value,{channel},Comment\n",
            rows.len()
        );
        for (t, v) in rows {
            s.push_str(&format!("{t},{v}\n"));
        }
        s
    }

    #[test]
    fn multisim_special_blocks_and_numbered_x_columns() {
        // the shape of NI Multisim's LVM export: special blocks before the segment, `X_Value_1`,
        // `X_Value_2` (X_Columns Multi), `---` comments, no Decimal_Separator key, CRLF
        let s = "LabVIEW Measurement\t\r\nWriter_Version\t0.92\r\nReader_Version\t1\r\nSeparator\tTab\r\n\
            Multi_Headings\tYes\r\nX_Columns\tMulti\r\nTime_Pref\tRelative\r\n***End_of_Header***\t\r\n\r\n\r\n\
            ***Start_Special***\r\nPage_tab_name\tTransient\r\n***End_Special***\r\n\
            ***Start_Special***\r\nGraph name\tTransient\r\nLeft Axis\tLINEAR\tLabel=Voltage (V)\r\n***End_Special***\r\n\r\n\
            Channels\t2\t\t\r\nSamples\t\t2\t\t2\t\r\nY_Unit_Label\t\tmm\t\tN\t\r\nX_Dimension\t\tTime\t\tTime\t\r\n\
            X0\t\t0\t\t0\t\r\nDelta_X\t\t0.5\t\t0.5\t\r\n***End_of_Header***\t\r\n\
            X_Value_1\tTrace_1(V(1) | V(PR1))\tX_Value_2\tTrace_2(V(2))\tComment\r\n\
            0.000000e+00\t1.5\t0.000000e+00\t-2\t---\r\n5.000000e-01\t2.5\t5.000000e-01\t-3\t---\r\n";
        let p = parse_str(s).unwrap();
        assert_eq!((p.layout, p.rows, p.blocks), (Layout::Lvm, 2, 1));
        assert_eq!(p.channel(Role::Time).unwrap().values, [0.0, 0.5]);
        assert_eq!(p.channel(Role::Displacement).unwrap().values, [1.5e-3, 2.5e-3]);
        assert_eq!(p.channel(Role::Force).unwrap().values, [-2.0, -3.0]);
        assert!(p.notes.iter().any(|n| n.starts_with("2 special block(s)")), "{:?}", p.notes);
        let e = parse_str(&s.replace("***End_Special***\r\n\r\n", "\r\n")).unwrap_err();
        assert!(e.message.contains("special block not closed"), "{e}");
        assert!(super::is_x_name("x_value_12") && !super::is_x_name("X_Value_") && !super::is_x_name("X_Values"));
    }

    #[test]
    fn comma_separated_unitless_winkel_in_degrees() {
        let s = format!("{HEAD_COMMA}{}", seg_comma("Winkel", "", &[(0.0, 0.0), (0.5, 0.3515625), (1.0, 0.703125)]));
        let p = parse_str(&s).unwrap();
        assert_eq!(p.layout, Layout::Lvm);
        let th = p.channel(Role::EncoderAngle).unwrap();
        assert_eq!(th.name, "Winkel");
        assert_eq!(th.values[2], 0.703125 * (std::f64::consts::PI / 180.0));
        assert!(p.notes.iter().any(|n| n.contains("fractional values => degrees")), "{:?}", p.notes);
        assert_eq!(p.sample_rate_hz, Some(2.0));
    }

    #[test]
    fn segments_with_other_channels_are_kept_out_and_time_restarts_warn() {
        let s = format!(
            "{HEAD_COMMA}{}\n{}\n{}",
            seg_comma("Encoder", "counts", &[(0.0, 0.0), (1.0, 4.0)]),
            seg_comma("Encoder", "counts", &[(0.0, 8.0), (1.0, 12.0)]),
            seg_comma("Volt", "V", &[(0.0, 1.5)])
        );
        let p = parse_str(&s).unwrap();
        assert_eq!((p.rows, p.blocks), (4, 2));
        assert_eq!(p.summary_blocks.len(), 1);
        assert_eq!(p.summary_blocks[0].label, "segment 3");
        assert!(p.warnings.iter().any(|w| w.starts_with("line 27: time restarts at 0 s")), "{:?}", p.warnings);
        assert!(
            p.warnings.iter().any(|w| w.contains("block `segment 3`") && w.contains("channels differ")),
            "{:?}",
            p.warnings
        );
    }

    /// A segment as LabVIEW writes channels of other lengths beside each other (the file header
    /// once, `Multi_Headings No`): the fields of a channel without a sample in a row are empty,
    /// all of them for a channel of `Samples 0`.
    const UNEVEN: &str = "LabVIEW Measurement\t\nWriter_Version\t2\nSeparator\tTab\nDecimal_Separator\t.\n\
        X_Columns\tOne\n***End_of_Header***\t\n\t\nChannels\t3\nSamples\t4\t0\t1\n\
        Y_Unit_Label\tN\tV\tDeg C\nX_Dimension\tTime\tTime\tTime\nX0\t0\t0\t0\n\
        Delta_X\t0.5\t1\t2\n***End_of_Header***\t\nX_Value\tForce\tUntitled\tTemp\tComment\n\
        0.000000\t1.5\t\t20.25\tfirst\n0.500000\t2.5\t\t\t\n1.000000\t3.5\t\t\t\n\
        1.500000\t4.5\t\t21.5\tfirst\n";

    #[test]
    fn empty_fields_are_missing_samples_and_empty_channels_left_out() {
        let p = parse_str(UNEVEN).unwrap();
        assert_eq!(p.rows, 4);
        let names: Vec<&str> = p.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["X_Value", "Force", "Temp"]);
        assert_eq!(p.channel(Role::Force).unwrap().values, [1.5, 2.5, 3.5, 4.5]);
        let temp = &p.channels[2].values;
        assert_eq!((temp[0], temp[3]), (20.25, 21.5));
        assert!(temp[1].is_nan() && temp[2].is_nan(), "{temp:?}");
        assert!(
            p.warnings.iter().any(|w| w
                == "line 17: segment 1: channel `Temp` has 2 empty fields of 4 rows (no sample there): read as missing (NaN)"),
            "{:?}",
            p.warnings
        );
        assert!(!p.warnings.iter().any(|w| w.contains("Deg C")), "{:?}", p.warnings);
        assert!(
            p.notes
                .iter()
                .any(|n| n == "segment 1: channel `Untitled` has no samples (its 4 fields are empty): left out"),
            "{:?}",
            p.notes
        );
        // an empty time field is still an error, naming the line
        let e = parse_str(&UNEVEN.replace("1.000000\t3.5", "\t3.5")).unwrap_err();
        assert_eq!(e.line, Some(18));
    }

    #[test]
    fn the_only_unnamed_channel_of_a_log_is_the_encoder() {
        // LabVIEW's default name and no unit: the angle, in counts by its values
        let s = format!("{HEAD_COMMA}{}", seg_comma("Untitled", "", &[(0.0, 0.0), (0.5, 4.0), (1.0, 9.0)]));
        let p = parse_str(&s).unwrap();
        let th = p.channel(Role::EncoderAngle).expect("the angle");
        assert_eq!(th.name, "Untitled");
        assert_eq!(th.values[2], 9.0 * std::f64::consts::TAU / 1024.0);
        assert!(p.notes.iter().any(|n| n.contains("the file's only data channel")), "{:?}", p.notes);
        // two such channels: neither (which would it be?)
        let two = s
            .replace("Channels,1,", "Channels,2,")
            .replace("X_Value,Untitled,Comment", "X_Value,Untitled,Untitled 1,Comment");
        let two = two.replace("0,0\n", "0,0,1\n").replace("0.5,4\n", "0.5,4,1\n").replace("1,9\n", "1,9,1\n");
        let p = parse_str(&two).unwrap();
        assert!(p.channel(Role::EncoderAngle).is_none(), "{:?}", p.channels);
    }

    #[test]
    fn comma_separated_blank_lines_are_blank() {
        // a comma-separated LVM writes its blank line after the file header as `,`
        let s = HEAD_COMMA.replace("***End_of_Header***,\n\n", "***End_of_Header***,\n,\n")
            + &seg_comma("Encoder", "counts", &[(0.0, 0.0), (1.0, 4.0)])
            + ",\n";
        assert!(s.contains("***End_of_Header***,\n,\nChannels"), "{s}");
        let p = parse_str(&s).unwrap();
        assert_eq!((p.rows, p.blocks), (2, 1));
    }

    #[test]
    fn bad_value_names_line_and_field() {
        let s = format!("{HEAD_COMMA}{}", seg_comma("Encoder", "counts", &[(0.0, 0.0), (1.0, 4.0)]))
            .replace("1,4\n", "1,4x\n");
        let e = parse_str(&s).unwrap_err();
        assert_eq!(e.line, Some(17));
        assert_eq!(e.message, "expected a number (decimal point) in field 2 (`Encoder`), found `4x`");
        let e = parse_str("LabVIEW Measurement\t\nWriter_Version\t2\n").unwrap_err();
        assert!(e.message.contains("header is not closed"), "{}", e.message);
    }
}
