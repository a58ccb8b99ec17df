//! Delimited text with a header: plain tables (one names row, units in the names such as
//! `Time (s)` or an optional units row; tab, comma, semicolon or white space) and MTS TestSuite
//! exports (`File Path:`/`Test:`/`Date:` preamble, names row, units row, time column anywhere).

use super::blocks::{Assembled, BlockHead, Collector, Fail, truncated_or_fail};
use super::text::{self, Cursor, NumFmt, Sep, Stop, Text, numeric_line, read_rows, split_fields, to_string};
use super::units::{self, Quantity};
use super::{Encoding, Layout};

/// Header fields of a line, decoded; quotes removed; for white-space separated headers a
/// bracketed unit (`Time (s)`) is joined to the name before it.
fn header_fields(line: &[u8], sep: Sep, enc: Encoding) -> Vec<String> {
    let raw: Vec<String> = split_fields(line, sep)
        .into_iter()
        .map(|f| to_string(f, enc).trim().trim_matches('"').trim().to_string())
        .collect();
    if sep != Sep::Whitespace {
        return raw;
    }
    let mut out: Vec<String> = Vec::new();
    let mut open = false;
    for tok in raw {
        if open || ((tok.starts_with('(') || tok.starts_with('[')) && !out.is_empty()) {
            let last = out.last_mut().expect("checked");
            last.push(' ');
            last.push_str(&tok);
            open = !(tok.ends_with(')') || tok.ends_with(']'));
        } else {
            open = (tok.contains('(') && !tok.contains(')')) || (tok.contains('[') && !tok.contains(']'));
            out.push(tok);
        }
    }
    out
}

fn looks_like_units(fields: &[String]) -> bool {
    fields.iter().any(|f| !f.is_empty())
        && fields.iter().all(|f| f.is_empty() || units::lookup(f).quantity != Quantity::Unknown)
}

/// Where the lines under the first look like a table's rows with text fields among the
/// numbers (`9.25,0.00005,"Qualified",,0.00`): the second line's number and its first text
/// field, for the error message.
fn text_among_numbers(hdr: &[(usize, &[u8])], enc: Encoding) -> Option<(usize, String)> {
    let &(line, row) = hdr.get(1)?;
    let sep = [Sep::Tab, Sep::Semicolon, Sep::Comma].into_iter().find(|s| row.iter().any(|&b| s.is_sep(b)))?;
    let fields = split_fields(text::trim(row), sep);
    let number = text::is_number_any_mark;
    if !fields.iter().any(|f| number(f)) {
        return None;
    }
    let (k, field) = fields.iter().enumerate().find(|(_, f)| !f.is_empty() && !number(f))?;
    Some((line, format!("text among their numbers (field {}: `{}`)", k + 1, to_string(field, enc))))
}

/// Read a plain table or a TestSuite export (`layout` says which, detection decided it).
pub(crate) fn parse(t: &Text<'_>, layout: Layout) -> Result<Assembled, Fail> {
    let buf: &[u8] = &t.body;
    let enc = t.encoding;
    let mut cur = Cursor::new(buf);
    let mut hdr: Vec<(usize, &[u8])> = Vec::new();
    while let Some((l, _)) = cur.peek() {
        if text::is_blank(l) {
            cur.next_line();
            continue;
        }
        if numeric_line(l).is_some() {
            break;
        }
        if hdr.len() >= 200 {
            return Err(match text_among_numbers(&hdr, enc) {
                Some((line, hint)) => Fail::at(
                    line,
                    format!(
                        "no row of numbers alone within the first 200 lines: the rows hold {hint}, and text columns are not read: expected a header row, then rows of numbers"
                    ),
                ),
                None => Fail::at(
                    cur.line,
                    "no numeric data within the first 200 lines: expected a header row, then rows of numbers",
                ),
            });
        }
        hdr.push(cur.next_line().expect("peeked"));
    }
    let Some((first_data, _)) = cur.peek() else {
        let last = hdr.last().map_or(1, |h| h.0);
        return Err(Fail::at(last, "no data rows: expected rows of numbers after the header"));
    };
    let data_line = cur.line;
    let (sep, dec0, ncols) = numeric_line(first_data).expect("checked numeric");
    let Some(&(names_line_no, names_line)) = hdr.last() else {
        return Err(Fail::at(data_line, "expected a header row of channel names before the data"));
    };
    let dec = if sep == Sep::Comma {
        b'.'
    } else {
        let mut c = Cursor { buf, pos: cur.pos, line: 0 };
        let mut sample = Vec::new();
        while let Some((_, l)) = c.next_line() {
            sample.push(l);
            if sample.len() >= 200 {
                break;
            }
        }
        text::infer_decimal(sample.into_iter(), sep).unwrap_or(dec0)
    };
    let fmt = NumFmt { sep, dec };

    // names row, optional units row, preamble
    let mut a = Assembled::new(layout, dec);
    let last_fields = header_fields(names_line, sep, enc);
    let (names_idx, names, units_row) = if hdr.len() >= 2 && looks_like_units(&last_fields) {
        let prev = header_fields(hdr[hdr.len() - 2].1, sep, enc);
        if prev.len() >= last_fields.len() && !looks_like_units(&prev) {
            (hdr.len() - 2, prev, Some(last_fields))
        } else {
            (hdr.len() - 1, last_fields, None)
        }
    } else {
        (hdr.len() - 1, last_fields, None)
    };
    let names_line_no = if units_row.is_some() { hdr[names_idx].0 } else { names_line_no };
    if names.len() != ncols {
        return Err(Fail::at(
            names_line_no,
            format!(
                "the header has {} name{} but the first data row (line {data_line}) has {ncols} field{} separated by {}",
                names.len(),
                if names.len() == 1 { "" } else { "s" },
                if ncols == 1 { "" } else { "s" },
                sep.describe()
            ),
        ));
    }
    // Preamble lines: `key: value` (TestSuite) or `key;value;unit` in the table's separator
    // (Instron Bluehill) become metadata; the others are skipped, and said so.
    let mut skipped: Vec<(usize, &[u8])> = Vec::new();
    for &(n, l) in &hdr[..names_idx] {
        let s = to_string(text::trim(l), enc);
        let fields = header_fields(l, sep, enc);
        match s.split_once(':') {
            Some((k, v)) if !k.trim().is_empty() && k.len() <= 40 => {
                a.metadata.entry(k.trim().to_string()).or_insert_with(|| v.trim().to_string());
            }
            _ if sep != Sep::Whitespace
                && fields.len() >= 2
                && !fields[0].is_empty()
                && fields[0].chars().count() <= 60
                && text::parse_field(fields[0].as_bytes(), dec).is_none() =>
            {
                let value: Vec<&str> = fields[1..].iter().map(|f| f.as_str()).filter(|f| !f.is_empty()).collect();
                a.metadata.entry(fields[0].clone()).or_insert_with(|| value.join(" "));
            }
            _ => skipped.push((n, l)),
        }
    }
    match skipped.as_slice() {
        [] => {}
        [(n, l)] => a.notes.push(format!("line {n}: preamble line `{}` skipped", text::show(l))),
        [(first, l), .., (last, _)] => a.notes.push(format!(
            "lines {first}-{last}: {} preamble lines skipped, the first `{}`",
            skipped.len(),
            text::show(l)
        )),
    }
    let units: Vec<String> = match units_row {
        Some(mut u) => {
            u.resize(ncols, String::new());
            u
        }
        None => names.iter().map(|n| units::split_name_unit(n).1).collect(),
    };
    let names: Vec<String> = names
        .into_iter()
        .enumerate()
        .map(|(k, n)| if n.is_empty() { format!("column {}", k + 1) } else { n })
        .collect();

    let mut col = Collector::default();
    let est = text::estimate_rows(buf.len() - cur.pos, first_data.len(), ncols);
    let target = col.begin(
        BlockHead {
            line: names_line_no,
            label: "data",
            names: names.clone(),
            units: units.clone(),
            declared_rows: None,
        },
        None,
        est,
    );
    let table = col.table(target);
    table.anchor(cur.line);
    loop {
        let fault = match read_rows(&mut cur, fmt, &mut table.cols) {
            Ok(Stop::End) => break,
            Ok(Stop::NotData) => None,
            Err(f) => Some(f),
        };
        let (l, _) = cur.peek().expect("rows stop on a line");
        if fault.is_none() && text::is_blank(l) {
            let at = cur.line;
            cur.skip_blank();
            if cur.at_end() {
                break;
            }
            a.notes.push(format!("line {at}: blank line inside the data skipped"));
            table.anchor(cur.line);
            continue;
        }
        let f = header_fields(l, sep, enc);
        if f == names || units_row_eq(&f, &units) {
            // a repeated header
            cur.next_line();
            table.anchor(cur.line);
            continue;
        }
        if let Some(fault) = fault {
            truncated_or_fail(&mut cur, fault, fmt, ncols, &mut a.warnings)?;
            break;
        }
        if let Some(m) = text::bad_first_field(l, fmt, ncols) {
            return Err(Fail::at(cur.line, m));
        }
        return Err(Fail::at(
            cur.line,
            format!("expected a data row of {ncols} numeric fields {}, found `{}`", fmt.describe(), text::show(l)),
        ));
    }
    let (series, kept) = col.finish();
    a.series = series.unwrap_or_default();
    a.kept_out = kept;
    Ok(a)
}

fn units_row_eq(f: &[String], units: &[String]) -> bool {
    !f.is_empty() && f.len() <= units.len() && f.iter().zip(units).all(|(a, b)| a == b) && looks_like_units(f)
}

#[cfg(test)]
mod tests {
    use crate::ingest::formats::{Layout, ParseError, ParsedFile, Role, parse_bytes};
    use crate::rig::RigConfig;
    use std::path::Path;

    fn parse_str(s: &str) -> Result<ParsedFile, ParseError> {
        parse_bytes(Path::new("t.csv"), s.as_bytes(), &RigConfig::default())
    }

    #[test]
    fn separators_and_decimal_commas() {
        for (s, dec) in [
            ("Time (s)\tForce [kN]\n0\t1.5\n0.5\t2\n", '.'),
            ("Time (s);Force [kN]\n0;1,5\n0,5;2\n", ','),
            ("Time (s),Force [kN]\n0,1.5\n0.5,2\n", '.'),
            ("Time (s)   Force [kN]\n 0   1.5\n 0.5 2\n", '.'),
            ("\"Time (s)\",\"Force [kN]\"\r\n0,1.5\r\n0.5,2\r\n", '.'),
            ("Time/s Kraft/kN\n0 1,5\n0,5 2\n", ','),
        ] {
            let p = parse_str(s).unwrap_or_else(|e| panic!("{s:?}: {e}"));
            assert_eq!(p.layout, Layout::Plain);
            assert_eq!(p.decimal_separator, dec, "{s:?}");
            assert_eq!(p.rows, 2);
            assert_eq!(p.channel(Role::Force).unwrap().values, vec![1500.0, 2000.0], "{s:?}");
            assert_eq!(p.channel(Role::Time).unwrap().unit, "s");
            assert_eq!(p.sample_rate_hz, Some(2.0));
        }
    }

    /// The shape of a German TestSuite CSV export: every field quoted, even the empty lines,
    /// `;` between fields, decimal commas, a separator inside the quoted file path.
    const QUOTED_TESTSUITE: &str = "\"Dateipfad: C:\\MTS TestSuite\\Data Files\\Run 5\\Zeit; Kraft.csv   \"\n\
        \"Test: E_Modul 2\"\n\"Testlauf: Test Run 5\"\n\"Datum: 19.03.2024 10:33:42\"\n\"\"\n\"\"\n\
        \"Zeit \";\"Ch 1 Kraft \";\"Ch 1 Weg \"\n\"sec\";\"kN\";\"mm\"\n\
        \"296,5\";\"-40,25\";\"21,0004355758429\"\n\"297\";\"-40,5\";\"21,25E-01\"\n";

    #[test]
    fn a_quoted_testsuite_csv_export() {
        let p = parse_str(QUOTED_TESTSUITE).unwrap();
        assert_eq!(p.layout, Layout::TestSuite);
        assert_eq!(p.decimal_separator, ',');
        let names: Vec<&str> = p.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["Zeit", "Ch 1 Kraft", "Ch 1 Weg"]);
        assert_eq!(p.channel(Role::Time).unwrap().values, [296.5, 297.0]);
        assert_eq!(p.channel(Role::Force).unwrap().values, [-40250.0, -40500.0]);
        let s = &p.channel(Role::Displacement).unwrap().values;
        assert!((s[0] - 0.0210004355758429).abs() < 1e-17 && (s[1] - 2.125e-3).abs() < 1e-17, "{s:?}");
        assert_eq!(p.metadata["Testlauf"], "Test Run 5");
        assert_eq!(p.metadata["Dateipfad"], "C:\\MTS TestSuite\\Data Files\\Run 5\\Zeit; Kraft.csv");
        assert!(p.notes.iter().any(|n| n.contains("double quotes")), "{:?}", p.notes);
        // a bad value is reported on its line of the file
        let e = parse_str(&QUOTED_TESTSUITE.replace("\"-40,5\"", "\"-40,5x\"")).unwrap_err();
        assert_eq!(e.line, Some(10), "{e}");
    }

    #[test]
    fn a_table_with_text_columns_is_read_without_them() {
        let mut s = String::from("\"Stress Mpa\",\"Strain\",\"Qual State\",\"Elapsed Time (s)\"\n");
        for i in 0..200 {
            s.push_str(&format!("9.25,0.00005,\"Qualified\",{i}.5\n"));
        }
        let p = parse_str(&s).unwrap();
        assert_eq!((p.layout, p.rows), (Layout::Plain, 200));
        let names: Vec<&str> = p.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["Stress Mpa", "Strain", "Elapsed Time (s)"]);
        assert_eq!(p.channel(Role::Time).unwrap().values[..2], [0.5, 1.5]);
        assert!(
            p.notes.iter().any(|n| n == "the rows hold text among their numbers: text columns `Qual State` left out"),
            "{:?}",
            p.notes
        );
        // a text field later in a kept column is an error on its line
        let e = parse_str(&s.replace("9.25,0.00005,\"Qualified\",7.5", "9.25,n/a,\"Qualified\",7.5")).unwrap_err();
        assert_eq!(e.line, Some(9), "{e}");
        // one column of numbers beside the text: not a table, named for its text
        let mut s = String::from("\"Label\",\"Time (s)\"\n");
        for i in 0..200 {
            s.push_str(&format!("\"Qualified\",{i}.5\n"));
        }
        let e = parse_str(&s).unwrap_err();
        assert_eq!(e.line, Some(2), "{e}");
        assert!(e.message.contains("the rows hold text among their numbers (field 1: `\"Qualified\"`)"), "{e}");
    }

    #[test]
    fn quoted_data_rows_under_an_unquoted_header() {
        // the shape of Instron Bluehill's raw data CSV (Russian UI): key;value preamble lines,
        // some values quoted, a names row, a units row in parentheses, quoted rows, CRLF
        let s = "\u{414}\u{43b}\u{438}\u{43d}\u{430};\"30,00000\";mm\r\nGeometry;0\r\n\r\n\
            Time;Extension;Load\r\n(s);(mm);(N)\r\n\
            \"0,00000\";\"0,00000\";\"0,03241\"\r\n\"0,10000\";\"0,00578\";\"0,30490\"\r\n\
            \"0,20000\";\"0,03069\";\"2,77361\"\r\n";
        let p = parse_str(s).unwrap();
        assert_eq!((p.layout, p.decimal_separator, p.rows), (Layout::Plain, ',', 3));
        assert_eq!(p.channel(Role::Time).unwrap().values, [0.0, 0.1, 0.2]);
        assert_eq!(p.channel(Role::Force).unwrap().values, [0.03241, 0.3049, 2.77361]);
        let x = &p.channel(Role::Displacement).unwrap().values;
        assert!(x.iter().zip([0.0, 5.78e-6, 3.069e-5]).all(|(a, b)| (a - b).abs() < 1e-18), "{x:?}");
        assert!(p.notes.iter().any(|n| n.contains("double quotes")), "{:?}", p.notes);
        // its `key;value;unit` preamble is metadata
        assert_eq!(p.metadata["\u{414}\u{43b}\u{438}\u{43d}\u{430}"], "30,00000 mm");
        assert_eq!(p.metadata["Geometry"], "0");
        assert!(!p.notes.iter().any(|n| n.contains("preamble")), "{:?}", p.notes);
    }

    #[test]
    fn free_text_preamble_lines_are_skipped_in_one_note() {
        let one = parse_str("Tensile test\nTime (s)\tForce [kN]\n0\t1.5\n0.5\t2\n").unwrap();
        assert_eq!(one.notes, ["line 1: preamble line `Tensile test` skipped"]);
        let four =
            parse_str("Tensile test\nplate 4\n\nsecond run\nlast\nTime (s)\tForce [kN]\n0\t1.5\n0.5\t2\n").unwrap();
        assert_eq!(four.notes, ["lines 1-5: 4 preamble lines skipped, the first `Tensile test`"]);
    }

    #[test]
    fn absolute_date_time_stamps_become_seconds() {
        // LabVIEW's "Write To Measurement File" without its header, absolute time per channel
        let s = "Time\tEncoder\tTime\tVolt\r\n\
            2/3/2019  02:25:15.834818\t0\t2/3/2019  02:25:15.834831\t1.5\r\n\
            2/3/2019  02:25:15.838151\t4\t2/3/2019  02:25:15.838164\t1.25\r\n\
            2/3/2019  02:25:15.841484\t8\t2/3/2019  02:25:15.841497\t1\r\n";
        let p = parse_bytes(Path::new("e.lvm"), s.as_bytes(), &RigConfig::default()).unwrap();
        assert_eq!(p.layout, Layout::Plain);
        let t = &p.channel(Role::Time).unwrap().values;
        assert_eq!(t, &[0.0, 0.003333, 0.006666]);
        assert_eq!(p.channel(Role::EncoderAngle).unwrap().name, "Encoder");
        assert!(
            p.notes.iter().any(|n| n
                == "6 date-time stamps read as seconds after the first, `2/3/2019  02:25:15.834818` (no time zone)"),
            "{:?}",
            p.notes
        );
    }

    #[test]
    fn header_count_mismatch_is_reported() {
        let e = parse_str("Time (s)\tForce (kN)\tX\n0\t1\n").unwrap_err();
        assert_eq!(e.line, Some(1));
        assert!(e.message.contains("3 names but the first data row (line 2) has 2 fields"), "{}", e.message);
    }
}
