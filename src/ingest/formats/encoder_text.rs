//! Headerless encoder logs from LabVIEW "Write To Spreadsheet File": two numeric columns, time in
//! seconds and the flywheel angle as cumulative counts or degrees (rig setting or the values decide).

use crate::rig::RigConfig;

use super::Layout;
use super::blocks::{Assembled, BlockHead, Collector, Fail, truncated_or_fail};
use super::roles::{AngleUnit, decide_angle_unit};
use super::text::{self, Cursor, NumFmt, Stop, Text, numeric_line, read_rows};

/// Read a headerless (time, angle) log.
pub(crate) fn parse(t: &Text<'_>, rig: &RigConfig) -> Result<Assembled, Fail> {
    let buf: &[u8] = &t.body;
    let mut cur = Cursor::new(buf);
    cur.skip_blank();
    let (first, _) = cur.peek().ok_or_else(|| Fail::file("empty file"))?;
    let (sep, dec0, ncols) = numeric_line(first).ok_or_else(|| Fail::at(cur.line, "expected a row of numbers"))?;
    if ncols != 2 {
        return Err(Fail::at(
            cur.line,
            format!(
                "headerless numeric text with {ncols} column{}: expected 2 (time in s, encoder angle in counts or degrees) \
                 separated by {}, or a header row naming the channels",
                if ncols == 1 { "" } else { "s" },
                sep.describe()
            ),
        ));
    }
    let dec = {
        let mut c = Cursor { buf, pos: cur.pos, line: 0 };
        let sample: Vec<&[u8]> = std::iter::from_fn(|| c.next_line().map(|l| l.1)).take(200).collect();
        text::infer_decimal(sample.into_iter(), sep).unwrap_or(dec0)
    };
    let fmt = NumFmt { sep, dec };
    let mut a = Assembled::new(Layout::EncoderText, dec);
    let mut col = Collector::default();
    let est = text::estimate_rows(buf.len() - cur.pos, first.len(), 2);
    let names = vec!["Time".to_string(), "Angle".to_string()];
    let target = col.begin(
        BlockHead { line: cur.line, label: "data", names, units: vec!["s".into(), String::new()], declared_rows: None },
        None,
        est,
    );
    let table = col.table(target);
    table.anchor(cur.line);
    loop {
        match read_rows(&mut cur, fmt, &mut table.cols) {
            Ok(Stop::End) => break,
            Ok(Stop::NotData) => {
                let (l, _) = cur.peek().expect("NotData stops on a line");
                if text::is_blank(l) {
                    cur.skip_blank();
                    if cur.at_end() {
                        break;
                    }
                    table.anchor(cur.line);
                    continue;
                }
                if let Some(m) = text::bad_first_field(l, fmt, 2) {
                    return Err(Fail::at(cur.line, m));
                }
                return Err(Fail::at(
                    cur.line,
                    format!("expected a data row of 2 numeric fields {}, found `{}`", fmt.describe(), text::show(l)),
                ));
            }
            Err(fault) => {
                truncated_or_fail(&mut cur, fault, fmt, 2, &mut a.warnings)?;
                break;
            }
        }
    }
    let (series, _) = col.finish();
    let mut series = series.ok_or_else(|| Fail::file("no data rows"))?;
    let angle = series.cols.get(1).map_or(&[][..], Vec::as_slice);
    let unit = match decide_angle_unit(angle, rig, "column 2 (angle)", &mut a.notes) {
        AngleUnit::Counts => "counts",
        AngleUnit::Degrees => "deg",
    };
    if let Some(u) = series.units.get_mut(1) {
        *u = unit.to_string();
    }
    a.series = series;
    Ok(a)
}

#[cfg(test)]
mod tests {
    use crate::ingest::formats::{Layout, Role, parse_bytes};
    use crate::rig::{EncoderAngleUnit, RigConfig};
    use std::f64::consts::TAU;
    use std::path::Path;

    #[test]
    fn counts_degrees_and_the_rig_setting() {
        let rig = RigConfig::default();
        let p = parse_bytes(Path::new("e.txt"), b"0.000\t0\n0.003\t1\n0.007\t3\n", &rig).unwrap();
        assert_eq!(p.layout, Layout::EncoderText);
        let th = p.channel(Role::EncoderAngle).unwrap();
        assert_eq!(th.unit, "counts");
        assert_eq!(th.values[2], 3.0 * TAU / 1024.0);
        let p = parse_bytes(Path::new("e.txt"), b"0\t0.3515625\n1\t0.703125\n", &rig).unwrap();
        assert_eq!(p.channel(Role::EncoderAngle).unwrap().unit, "deg");
        let rig = RigConfig { encoder_angle_unit: EncoderAngleUnit::Degrees, ..Default::default() };
        let p = parse_bytes(Path::new("e.txt"), b"0\t1\n1\t2\n", &rig).unwrap();
        assert_eq!(p.channel(Role::EncoderAngle).unwrap().values[1], 2.0_f64.to_radians());
        let e = parse_bytes(Path::new("e.txt"), b"0\t1\t2\n", &RigConfig::default()).unwrap_err();
        assert!(e.message.contains("3 columns: expected 2"), "{}", e.message);
    }
}
