//! MTS 793 (MPT / Basic TestWare) text exports: locale signature line, operator-information
//! sections, acquisition blocks (tag line, `Points:`, names, units, tab-separated rows).
//!
//! A block is introduced by a tag line: its first field names the acquisition process
//! (`Data Acquisition`, `Cyclic Acquisition`, `Datenerfassung`, `Adquisición cíclica`, or a
//! user-defined name) and it carries a time label (`Time:`, `Zeit:`, `Tiempo:`...) followed by the
//! block's write time. Unknown process names are recognised structurally: a tag line is followed
//! within a few lines by a names row and a units row, then data.

use crate::rig::RigConfig;

use super::blocks::{Assembled, BlockHead, Collector, Fail, Target, truncated_or_fail};
use super::text::{self, Cursor, NumFmt, Sep, Stop, Text, read_rows, split_fields, to_string};
use super::{Encoding, Layout};

/// Time labels of tag lines in the UI languages of MTS 793.
const TIME_LABELS: &[&str] =
    &["time:", "zeit:", "tiempo:", "temps:", "tempo:", "tijd:", "czas:", "tid:", "čas:", "aika:"];

/// Words that make a first field an acquisition tag by itself.
const TAG_WORDS: &[&str] =
    &["acquisition", "erfassung", "adquisición", "adquisicion", "acquisizione", "aquisição", "aquisicao", "akwizycja"];

/// Suffixes that close an operator-information section (`Bediener Information Ende`).
const SECTION_ENDS: &[&str] = &["end", "ende", "fin", "fim", "fine", "einde", "koniec"];

/// At most this many lines between a tag line and the first data row (optional lines, names, units).
const MAX_HEADER_LINES: usize = 8;

fn first_field(line: &[u8]) -> &[u8] {
    text::trim(line.split(|&b| b == b'\t').next().unwrap_or(b""))
}

fn first_field_is_number(line: &[u8]) -> bool {
    let f = first_field(line);
    text::parse_field(f, b'.').is_some() || text::parse_field(f, b',').is_some()
}

/// Does a line look like a data row rather than a header row? Its first field is a number and so
/// are most of its fields (a names row may start with a transducer serial number, `2157`).
fn looks_like_data(line: &[u8]) -> bool {
    if !first_field_is_number(line) {
        return false;
    }
    let f = split_fields(line, Sep::Tab);
    let numeric =
        f.iter().filter(|x| text::parse_field(x, b'.').is_some() || text::parse_field(x, b',').is_some()).count();
    2 * numeric > f.len()
}

fn has_time_label(line: &[u8], enc: Encoding) -> bool {
    line.split(|&b| b == b'\t').any(|f| {
        let f = text::trim(f);
        f.len() <= 12 && f.ends_with(b":") && TIME_LABELS.contains(&to_string(f, enc).to_lowercase().as_str())
    })
}

/// Header lines (non-blank, first field not a number) following `pos`, up to the data, a blank
/// line or the end; `None` if they do not look like `[optional lines] names units`.
fn block_structure(buf: &[u8], pos: usize) -> Option<usize> {
    let mut cur = Cursor { buf, pos, line: 0 };
    let mut hdr: Vec<&[u8]> = Vec::new();
    let mut data_follows = false;
    while let Some((_, l)) = cur.next_line() {
        if text::is_blank(l) {
            break;
        }
        if looks_like_data(l) {
            data_follows = true;
            break;
        }
        hdr.push(l);
        if hdr.len() > MAX_HEADER_LINES {
            return None;
        }
    }
    if hdr.len() < 2 {
        return None;
    }
    let names = split_fields(hdr[hdr.len() - 2], Sep::Tab).len();
    let units = split_fields(hdr[hdr.len() - 1], Sep::Tab).len();
    let ok = names >= 1 && units <= names && (data_follows || units == names);
    ok.then_some(hdr.len())
}

/// The label of a tag line at `pos`, if it is one.
fn tag_label(buf: &[u8], pos: usize, enc: Encoding) -> Option<String> {
    let (line, next) = text::line_at(buf, pos);
    let ff = first_field(line);
    if ff.is_empty() || first_field_is_number(line) {
        return None;
    }
    let label = to_string(ff, enc);
    let lower = label.to_lowercase();
    let known = TAG_WORDS.iter().any(|w| lower.contains(w));
    if known || (has_time_label(line, enc) && block_structure(buf, next).is_some()) { Some(label) } else { None }
}

/// Line number (1-based) of the first tag line among the first `max_lines` lines.
pub(crate) fn find_tag_line(buf: &[u8], enc: Encoding, max_lines: usize) -> Option<usize> {
    let mut cur = Cursor::new(buf);
    while cur.line <= max_lines {
        let pos = cur.pos;
        let (n, l) = cur.next_line()?;
        if !text::is_blank(l) && has_time_label(l, enc) && tag_label(buf, pos, enc).is_some() {
            return Some(n);
        }
    }
    None
}

/// If an operator-information section starts at the cursor, the number of lines it spans.
fn operator_section_len(cur: &Cursor<'_>, enc: Encoding) -> Option<usize> {
    let (line, _) = cur.peek()?;
    let title = to_string(first_field(line), enc).to_lowercase();
    if title.is_empty() {
        return None;
    }
    let mut probe = Cursor { buf: cur.buf, pos: cur.pos, line: 0 };
    probe.next_line();
    for k in 1..=500 {
        let (_, l) = probe.next_line()?;
        let t = to_string(text::trim(l), enc).to_lowercase();
        if let Some(rest) = t.strip_prefix(&title)
            && SECTION_ENDS.contains(&rest.trim())
        {
            return Some(k + 1);
        }
    }
    None
}

/// Decode the fields of a names or units row.
fn decode_fields(line: &[u8], enc: Encoding) -> Vec<String> {
    split_fields(line, Sep::Tab).into_iter().map(|f| to_string(f, enc)).collect()
}

/// Read an MTS 793 export.
pub(crate) fn parse(t: &Text<'_>, rig: &RigConfig) -> Result<Assembled, Fail> {
    let buf: &[u8] = &t.body;
    let enc = t.encoding;
    let mut cur = Cursor::new(buf);
    cur.skip_blank();

    // signature: MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A (field 3 language, field 6 decimal separator)
    let mut declared_dec = None;
    let mut language = None;
    let mut signature = None;
    if let Some((l, _)) = cur.peek() {
        let l = text::trim(l);
        if l.starts_with(b"MTS") && l.contains(&b'|') {
            let s = to_string(l, enc);
            let f: Vec<&str> = s.split('|').map(str::trim).collect();
            language = f.get(2).filter(|x| !x.is_empty() && !x.contains('*')).map(|x| x.to_string());
            declared_dec = match f.get(5).copied() {
                Some(".") => Some(b'.'),
                Some(",") => Some(b','),
                _ => None,
            };
            signature = Some(s);
            cur.next_line();
        }
    }

    // the numbers decide the decimal separator; the signature only when they cannot
    let sample = {
        let mut c = Cursor { buf, pos: cur.pos, line: 0 };
        let mut v = Vec::new();
        while let Some((_, l)) = c.next_line() {
            if first_field_is_number(l) {
                v.push(l);
                if v.len() >= 200 {
                    break;
                }
            }
        }
        v
    };
    let inferred = text::infer_decimal(sample.into_iter(), Sep::Tab);
    let mut a = Assembled::new(Layout::Mts793, b'.');
    let dec = match (declared_dec, inferred) {
        (Some(d), Some(i)) if d != i => {
            a.warnings.push(format!(
                "line 1: the signature declares decimal separator `{}` but the numbers use `{}`; using `{}`",
                d as char, i as char, i as char
            ));
            i
        }
        (Some(d), _) => d,
        (None, Some(i)) => {
            a.notes.push(format!(
                "signature masked or without a decimal separator: `{}` inferred from the numbers",
                i as char
            ));
            i
        }
        (None, None) => b'.',
    };
    a.decimal_separator = dec;
    a.language = language;
    if let Some(s) = signature {
        a.metadata.insert("signature".into(), s);
    }
    let fmt = NumFmt { sep: Sep::Tab, dec };

    let mut col = Collector::default();
    let time_override = rig.channels.time.as_deref();
    loop {
        cur.skip_blank();
        if cur.at_end() {
            break;
        }
        let line_no = cur.line;
        let (line, _) = cur.peek().expect("not at end");
        if let Some(n) = operator_section_len(&cur, enc)
            && !is_tag_word(line, enc)
        {
            a.notes.push(format!(
                "lines {line_no}-{}: section `{}` read into the metadata, not the data",
                line_no + n - 1,
                to_string(first_field(line), enc)
            ));
            cur.next_line();
            for _ in 1..n.saturating_sub(1) {
                let (_, l) = cur.next_line().expect("section lines counted");
                let f = split_fields(l, Sep::Tab);
                let key = to_string(f.first().copied().unwrap_or(b""), enc);
                let key = key.trim().trim_end_matches(':').trim();
                let value: Vec<String> = f.iter().skip(1).map(|v| to_string(v, enc)).collect();
                if !key.is_empty() {
                    a.metadata.entry(key.to_string()).or_insert_with(|| value.join(" ").trim().to_string());
                }
            }
            cur.next_line();
            continue;
        }
        let Some(label) = tag_label(buf, cur.pos, enc) else {
            return Err(Fail::at(
                line_no,
                format!(
                    "expected a block tag line (`Data Acquisition`, `Cyclic Acquisition`, `Datenerfassung`... with `Time:`) \
                     or an operator-information section, found `{}`",
                    text::show(line)
                ),
            ));
        };
        read_block(&mut cur, &label, enc, fmt, time_override, &mut col, &mut a)?;
    }
    if col.is_empty() {
        return Err(Fail::file("no acquisition block found: expected a tag line, a names row, a units row and data"));
    }
    let (series, kept_out) = col.finish();
    a.series = series.unwrap_or_default();
    a.kept_out = kept_out;
    Ok(a)
}

fn is_tag_word(line: &[u8], enc: Encoding) -> bool {
    let lower = to_string(first_field(line), enc).to_lowercase();
    TAG_WORDS.iter().any(|w| lower.contains(w))
}

/// One block: tag line, optional lines (`Points:`, `Stored at:`), names, units, rows.
fn read_block(
    cur: &mut Cursor<'_>,
    label: &str,
    enc: Encoding,
    fmt: NumFmt,
    time_override: Option<&str>,
    col: &mut Collector,
    a: &mut Assembled,
) -> Result<(), Fail> {
    let buf = cur.buf;
    let (tag_line, _) = cur.next_line().expect("tag line present");
    let mut hdr: Vec<(usize, &[u8])> = Vec::new();
    while let Some((l, _)) = cur.peek() {
        if text::is_blank(l) || looks_like_data(l) {
            break;
        }
        if hdr.len() >= MAX_HEADER_LINES {
            return Err(Fail::at(
                cur.line,
                format!(
                    "block `{label}` (line {tag_line}): expected data rows after a names and a units row, found more header lines: `{}`",
                    text::show(l)
                ),
            ));
        }
        hdr.push(cur.next_line().expect("peeked"));
    }
    if hdr.len() < 2 {
        return Err(Fail::at(
            tag_line,
            format!(
                "block `{label}`: expected a names row and a units row after the tag line, found {} header line{}",
                hdr.len(),
                if hdr.len() == 1 { "" } else { "s" }
            ),
        ));
    }
    let (names_line, names_raw) = hdr[hdr.len() - 2];
    let (units_line, units_raw) = hdr[hdr.len() - 1];
    let mut declared_rows = None;
    for &(_, l) in &hdr[..hdr.len() - 2] {
        let f = split_fields(l, Sep::Tab);
        let key = to_string(f.first().copied().unwrap_or(b""), enc).to_lowercase();
        let key = key.trim_end_matches(':').trim();
        if matches!(key, "points" | "punkte" | "puntos" | "pontos" | "punti") {
            declared_rows = f.get(1).and_then(|v| text::parse_field(v, b'.')).map(|v| v as usize);
        }
    }
    let mut names = decode_fields(names_raw, enc);
    let mut units = decode_fields(units_raw, enc);
    if names.is_empty() {
        return Err(Fail::at(
            names_line,
            format!("block `{label}`: expected a row of channel names, found an empty row"),
        ));
    }
    if units.len() > names.len() {
        return Err(Fail::at(
            units_line,
            format!(
                "block `{label}`: the units row has {} fields but the names row (line {names_line}) has {}",
                units.len(),
                names.len()
            ),
        ));
    }
    units.resize(names.len(), String::new());
    for (k, n) in names.iter_mut().enumerate() {
        if n.is_empty() {
            *n = format!("column {}", k + 1);
        }
    }
    let ncols = names.len();
    let (first_data, _) = cur.peek().unwrap_or((b"", 0));
    let remaining = buf.len() - cur.pos;
    let est = text::estimate_rows(remaining, first_data.len(), ncols);
    let target = col.begin(
        BlockHead { line: tag_line, label, names: names.clone(), units: units.clone(), declared_rows },
        time_override,
        est,
    );
    let table = col.table(target);
    table.anchor(cur.line);
    loop {
        let fault = match read_rows(cur, fmt, &mut table.cols) {
            Ok(Stop::End) => break,
            Ok(Stop::NotData) => None,
            Err(f) => Some(f),
        };
        // the cursor is at the line that stopped the rows
        let (l, _) = cur.peek().expect("rows stop on a line");
        if fault.is_none() && text::is_blank(l) {
            break;
        }
        let fields = decode_fields(l, enc);
        if fields == names || fields == units {
            // a repeated header inside the block
            cur.next_line();
            if fields == names
                && let Some((u, _)) = cur.peek()
                && decode_fields(u, enc) == units
            {
                cur.next_line();
            }
            table.anchor(cur.line);
            continue;
        }
        if let Some(f) = fault {
            truncated_or_fail(cur, f, fmt, ncols, &mut a.warnings)?;
            break;
        }
        if tag_label(buf, cur.pos, enc).is_some() {
            break;
        }
        if let Some(m) = text::bad_first_field(l, fmt, ncols) {
            return Err(Fail::at(cur.line, m));
        }
        return Err(Fail::at(
            cur.line,
            format!(
                "block `{label}`: expected a data row of {ncols} numeric fields {}, a blank line or a new block, found `{}`",
                fmt.describe(),
                text::show(l)
            ),
        ));
    }
    if target != Target::Series && table.rows() == 0 && declared_rows.is_none() {
        a.notes.push(format!("line {tag_line}: block `{label}` holds no rows"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::formats::{Layout, Role, parse_bytes};
    use std::path::Path;

    fn parse_str(s: &str) -> Result<crate::ingest::formats::ParsedFile, crate::ingest::formats::ParseError> {
        parse_bytes(Path::new("t.dat"), s.as_bytes(), &RigConfig::default())
    }

    const HEAD: &str =
        "MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A\r\n\r\nData Acquisition\t\t\t\t\t\tTime:\t1.5\tSec\t1/1/2024 10:00:00\r\n";

    #[test]
    fn repeated_header_inside_a_block() {
        let s = format!(
            "{HEAD}Time\tDisplacement\tForce\r\nSec\tmm\tkN\r\n0\t1\t2\t\t\r\n0.5\t1.5\t2.5\r\nTime\tDisplacement\tForce\r\nSec\tmm\tkN\r\n1\t2\t3\r\n"
        );
        let p = parse_str(&s).unwrap();
        assert_eq!(p.rows, 3);
        assert_eq!(p.blocks, 1);
        let f = p.channel(Role::Force).unwrap();
        assert_eq!(f.values, vec![2000.0, 2500.0, 3000.0]);
        assert_eq!(p.channel(Role::Displacement).unwrap().values, vec![0.001, 0.0015, 0.002]);
        assert_eq!(p.sample_rate_hz, Some(2.0));
    }

    #[test]
    fn bad_row_after_repeated_header_names_its_line() {
        let s = format!("{HEAD}Time\tA\r\nSec\tmm\r\n0\t1\r\nTime\tA\r\nSec\tmm\r\n1\t2\r\n2\tx\r\n3\t4\r\n");
        let e = parse_str(&s).unwrap_err();
        assert_eq!(e.line, Some(10));
        assert!(e.message.contains("found `x` in field 2"), "{}", e.message);
    }

    #[test]
    fn structural_tag_line_with_unknown_process_name() {
        let s = "MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A\nMy DAQ 3\tTime:\t12.0\tSec\t1/1/2024\nTime\tLoad\nSec\tlbf\n0\t1\n0.25\t2\n";
        let p = parse_str(s).unwrap();
        assert_eq!(p.segments[0].label, "My DAQ 3");
        assert_eq!(
            p.channel(Role::Force).unwrap().values,
            vec![crate::ingest::formats::units::LBF_N, 2.0 * crate::ingest::formats::units::LBF_N]
        );
    }

    #[test]
    fn time_backwards_inside_a_block_is_an_error_between_blocks_a_warning() {
        let s = format!("{HEAD}Time\tA\nSec\tmm\n0\t1\n1\t2\n0.5\t3\n");
        let e = parse_str(&s).unwrap_err();
        assert_eq!(e.line, Some(8));
        assert!(e.message.contains("time goes backwards"), "{}", e.message);
        let s = format!(
            "{HEAD}Time\tA\nSec\tmm\n0\t1\n1\t2\n\nData Acquisition\tTime:\t2\tSec\nTime\tA\nSec\tmm\n0\t3\n1\t4\n"
        );
        let p = parse_str(&s).unwrap();
        assert_eq!((p.rows, p.blocks), (4, 2));
        assert!(p.warnings.iter().any(|w| w.starts_with("line 12: time restarts at 0 s")), "{:?}", p.warnings);
    }

    #[test]
    fn truncated_last_row_is_dropped_with_a_warning() {
        let s = format!("{HEAD}Time\tA\tB\nSec\tmm\tN\n0\t1\t2\n1\t2\t3\n2\t3");
        let p = parse_str(&s).unwrap();
        assert_eq!(p.rows, 2);
        assert!(p.warnings.iter().any(|w| w.starts_with("line 8: last row is incomplete")), "{:?}", p.warnings);
        let s = format!("{HEAD}Time\tA\tB\nSec\tmm\tN\n0\t1\t2\n1\t2\n2\t3\t4\n");
        let e = parse_str(&s).unwrap_err();
        assert_eq!(e.line, Some(7));
        assert_eq!(e.message, "expected 3 numeric fields separated by tabs, decimal point, found 2: `1\\t2`");
    }

    #[test]
    fn spanish_latin1_cyclic_blocks_with_repeating_time() {
        let mut b: Vec<u8> = b"MTS793|MPT|ESP|1|0|,|/|:|1|0|0|A\r\n\r\n".to_vec();
        b.extend_from_slice(b"Informaci\xF3n del operador\t\t\tTiempo:\t1,0\tSeg\r\nOperador : \tJos\xE9\r\nInformaci\xF3n del operador Fin\r\n\r\n");
        for (k, t0) in [(0, "0,5"), (1, "1,0")] {
            b.extend_from_slice(b"Adquisici\xF3n c\xEDclica\t\t\tTiempo:\t2,0\tSeg\t1/1/2024\r\nPuntos: \t2\r\n");
            b.extend_from_slice(b"Tiempo\tAxial Desplazamiento\tAxial Fuerza\tAxial Cuenta\r\nSeg\tmm\tkN\tciclos\r\n");
            let t1 = if k == 0 { "1,0" } else { "1,5" };
            b.extend_from_slice(format!("{t0}\t0,1\t-2,5e-1\t{k}\r\n{t1}\t0,2\t1,5E+0\t{k}\r\n\r\n").as_bytes());
        }
        let p = parse_bytes(Path::new("es.dat"), &b, &RigConfig::default()).unwrap();
        assert_eq!(p.encoding, crate::ingest::formats::Encoding::Latin1);
        assert_eq!(p.language.as_deref(), Some("ESP"));
        assert_eq!(p.metadata["Operador"], "José");
        assert_eq!((p.rows, p.blocks), (4, 2));
        assert_eq!(p.segments[1].label, "Adquisición cíclica");
        let roles: Vec<Role> = p.channels.iter().map(|c| c.role).collect();
        assert_eq!(roles, [Role::Time, Role::Displacement, Role::Force, Role::Other]);
        assert_eq!(p.channel(Role::Force).unwrap().values, vec![-250.0, 1500.0, -250.0, 1500.0]);
        assert!(p.warnings.iter().any(|w| w.starts_with("line 18: time repeats 1 s")), "{:?}", p.warnings);
        assert!(!p.warnings.iter().any(|w| w.contains("declares")), "Puntos: 2 matches");
    }

    #[test]
    fn english_operator_section_and_no_signature_line() {
        let s = "Operator Information\tTime:\t3.5\tSec\nName :\tAnn\nOperator Information End\n\nData Acquisition\tTime:\t4\tSec\nTime\tPosition\tLoad\nms\tin\tlbf\n0\t1\t2\n500\t2\t3\n";
        let p = parse_str(s).unwrap();
        assert_eq!(p.layout, Layout::Mts793);
        assert_eq!(p.metadata["Name"], "Ann");
        assert_eq!(p.decimal_separator, '.');
        assert_eq!(p.channel(Role::Time).unwrap().values, vec![0.0, 0.5]);
        assert_eq!(p.channel(Role::Displacement).unwrap().values, vec![0.0254, 0.0508]);
        assert_eq!(p.sample_rate_hz, Some(2.0));
    }

    #[test]
    fn names_row_starting_with_a_serial_number() {
        let s =
            format!("{HEAD}2157\tTime\tForce\r\nmm\ts\tN\r\n1\t0\t5\r\n2157\tTime\tForce\r\nmm\ts\tN\r\n2\t1\t6\r\n");
        let p = parse_str(&s).unwrap();
        assert_eq!(p.rows, 2);
        let names: Vec<&str> = p.channels.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["2157", "Time", "Force"]);
        assert_eq!(p.channel(Role::Time).unwrap().values, vec![0.0, 1.0]);
        assert_eq!(p.channel(Role::Displacement).unwrap().values, vec![0.001, 0.002]);
    }
}
