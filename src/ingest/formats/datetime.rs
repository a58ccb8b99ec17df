//! Time stamps written as a date and a time of day (LabVIEW's "Write To Measurement File" with
//! absolute time and no header: `2/3/2019  02:25:15.834818`), rewritten as seconds after the first.
//!
//! Only plain tables are looked at: where the data rows hold such stamps and numbers only, every
//! stamp becomes the exact decimal of its nanoseconds after the first one of the file (all time
//! columns share that origin), in the stamps' own decimal mark; lines and all else stay as written.

use super::text;

/// A body whose date-time stamps were rewritten, and what to tell of it.
pub(crate) struct Rewritten {
    pub body: Vec<u8>,
    /// The first stamp, as written.
    pub origin: String,
    /// Stamps rewritten.
    pub stamps: usize,
}

/// One stamp: nanoseconds since 1970-01-01 (proleptic Gregorian, no time zone) and the decimal
/// mark of its seconds' fraction (`None`: whole seconds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Stamp {
    ns: i128,
    dec: Option<u8>,
}

/// The order of the three numbers of a date.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DateOrder {
    /// `2019-02-03`, `2019/02/03`
    Ymd,
    /// `2/3/2019` (LabVIEW on an English system)
    Mdy,
    /// `03.02.2019`, `3/2/2019` where a first number above 12 says so
    Dmy,
}

/// The field separator of a line of stamps (comma where it has no other).
fn separator(line: &[u8]) -> u8 {
    text::row_separator(line).unwrap_or(b',')
}

fn fields(line: &[u8], sep: u8) -> impl Iterator<Item = &[u8]> {
    line.split(move |&b| b == sep)
}

/// Digits at `b[*i..]` (at most `max`), as a number; `None` without any.
fn digits(b: &[u8], i: &mut usize, max: usize) -> Option<u64> {
    let start = *i;
    let mut v = 0u64;
    while *i < b.len() && b[*i].is_ascii_digit() && *i - start < max {
        v = v * 10 + u64::from(b[*i] - b'0');
        *i += 1;
    }
    (*i > start).then_some(v)
}

/// The date's three numbers and its separator, then the time of day: hours, minutes, seconds,
/// the fraction's nanoseconds and decimal mark, and `AM`/`PM` where written.
struct Parts {
    date: [u64; 3],
    first_len: usize,
    date_sep: u8,
    hms: [u64; 3],
    frac_ns: u64,
    dec: Option<u8>,
    pm: Option<bool>,
}

fn parts(field: &[u8]) -> Option<Parts> {
    let b = text::trim(field);
    let mut i = 0;
    let d0 = digits(b, &mut i, 4)?;
    let first_len = i;
    let date_sep = *b.get(i).filter(|c| matches!(c, b'/' | b'.' | b'-'))?;
    i += 1;
    let d1 = digits(b, &mut i, 2)?;
    (b.get(i) == Some(&date_sep)).then_some(())?;
    i += 1;
    let d2 = digits(b, &mut i, 4)?;
    let gap = i;
    while i < b.len() && (b[i] == b' ' || b[i] == b'T') {
        i += 1;
    }
    (i > gap).then_some(())?;
    let h = digits(b, &mut i, 2)?;
    (b.get(i) == Some(&b':')).then_some(())?;
    i += 1;
    let m = digits(b, &mut i, 2)?;
    (b.get(i) == Some(&b':')).then_some(())?;
    i += 1;
    let s = digits(b, &mut i, 2)?;
    let (mut frac_ns, mut dec) = (0u64, None);
    if let Some(&c) = b.get(i).filter(|c| matches!(c, b'.' | b',')) {
        i += 1;
        let start = i;
        let f = digits(b, &mut i, 18)?;
        let n = i - start;
        frac_ns = if n <= 9 { f * 10u64.pow((9 - n) as u32) } else { f / 10u64.pow((n - 9) as u32) };
        dec = Some(c);
    }
    let rest = text::trim(&b[i..]);
    let pm = match rest {
        [] => None,
        r if r.eq_ignore_ascii_case(b"AM") => Some(false),
        r if r.eq_ignore_ascii_case(b"PM") => Some(true),
        _ => return None,
    };
    if h > 23 || m > 59 || s > 60 || (pm.is_some() && !(1..=12).contains(&h)) {
        return None;
    }
    Some(Parts { date: [d0, d1, d2], first_len, date_sep, hms: [h, m, s], frac_ns, dec, pm })
}

/// Days from 1970-01-01 to a proleptic Gregorian date (Howard Hinnant's `days_from_civil`).
fn days_from_civil(y: i64, m: u64, d: u64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m as i64 + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

fn stamp(p: &Parts, order: DateOrder) -> Option<Stamp> {
    let [a, b, c] = p.date;
    let (y, m, d) = match order {
        DateOrder::Ymd => (a, b, c),
        DateOrder::Mdy => (c, a, b),
        DateOrder::Dmy => (c, b, a),
    };
    let y = if y < 100 { y + 2000 } else { y };
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return None;
    }
    let h = match p.pm {
        None => p.hms[0],
        Some(pm) => p.hms[0] % 12 + if pm { 12 } else { 0 },
    };
    let secs = days_from_civil(y as i64, m, d) as i128 * 86_400 + (h * 3600 + p.hms[1] * 60 + p.hms[2]) as i128;
    Some(Stamp { ns: secs * 1_000_000_000 + p.frac_ns as i128, dec: p.dec })
}

/// The date order of a file's stamps: year first where its first number has four digits;
/// `.` day first; `/` and `-` month first unless a first number above 12 says day first.
fn date_order(all: &[Parts]) -> DateOrder {
    let Some(first) = all.first() else { return DateOrder::Mdy };
    if first.first_len == 4 {
        DateOrder::Ymd
    } else if first.date_sep == b'.' || all.iter().any(|p| p.date[0] > 12) {
        DateOrder::Dmy
    } else {
        DateOrder::Mdy
    }
}

/// Is the field a number (or empty)?
fn is_number_or_empty(f: &[u8]) -> bool {
    let t = text::trim(f);
    t.is_empty() || text::is_number_any_mark(t)
}

/// How many of the first lines that hold a digit are looked at for stamps.
const PROBE_LINES: usize = 20;

/// The body with its date-time stamps as seconds after the first, where its data rows are
/// stamps and numbers (at least one stamp a row); `None` where they are not.
pub(crate) fn rewrite(body: &[u8]) -> Option<Rewritten> {
    // The first lines with a digit: a header row has none, or is not all stamps and numbers.
    let probe: Vec<&[u8]> = text::lines_with_ends(body)
        .map(|(l, _)| l)
        .filter(|l| l.iter().any(u8::is_ascii_digit))
        .take(PROBE_LINES)
        .collect();
    let first_row = probe.iter().position(|l| {
        let f: Vec<&[u8]> = fields(l, separator(l)).collect();
        f.iter().any(|x| parts(x).is_some()) && f.iter().all(|x| parts(x).is_some() || is_number_or_empty(x))
    })?;
    let sep = separator(probe[first_row]);
    // Every stamp of the file, parsed once for the date order, and the first as written.
    let mut found: Vec<Parts> = Vec::new();
    let mut origin = String::new();
    for (l, _) in text::lines_with_ends(body) {
        for f in fields(l, sep) {
            if let Some(p) = parts(f) {
                if found.is_empty() {
                    origin = String::from_utf8_lossy(text::trim(f)).into_owned();
                }
                found.push(p);
            }
        }
    }
    let order = date_order(&found);
    let stamps: Vec<Stamp> = found.iter().map(|p| stamp(p, order)).collect::<Option<_>>()?;
    let origin_ns = stamps.first()?.ns;
    let mut out = Vec::with_capacity(body.len());
    let mut next = stamps.iter();
    for (l, end) in text::lines_with_ends(body) {
        for (k, f) in fields(l, sep).enumerate() {
            if k > 0 {
                out.push(sep);
            }
            if parts(f).is_some() {
                let s = next.next().expect("one stamp per parsed field");
                let d = s.ns - origin_ns;
                let (sign, d) = if d < 0 { ("-", -d) } else { ("", d) };
                let whole = d / 1_000_000_000;
                let frac = d % 1_000_000_000;
                let mark = s.dec.unwrap_or(b'.') as char;
                out.extend_from_slice(format!("{sign}{whole}{mark}{frac:09}").as_bytes());
            } else {
                out.extend_from_slice(f);
            }
        }
        out.extend_from_slice(end);
    }
    Some(Rewritten { body: out, origin, stamps: stamps.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(s: &str, order: DateOrder) -> Option<i128> {
        parts(s.as_bytes()).and_then(|p| stamp(&p, order)).map(|s| s.ns)
    }

    #[test]
    fn stamps_against_hand_counted_seconds() {
        // 2019-02-03 is 17930 days after 1970-01-01 (49 years of 365 days, 12 leap days, 31 + 2)
        let day = 17_930i128 * 86_400 * 1_000_000_000;
        let t = (2 * 3600 + 25 * 60 + 15) as i128 * 1_000_000_000 + 834_818_000;
        assert_eq!(one("2/3/2019  02:25:15.834818", DateOrder::Mdy), Some(day + t));
        assert_eq!(one("03.02.2019 02:25:15,834818", DateOrder::Dmy), Some(day + t));
        assert_eq!(one("2019-02-03T02:25:15.834818", DateOrder::Ymd), Some(day + t));
        assert_eq!(one("2/3/2019 2:25:15.834818 AM", DateOrder::Mdy), Some(day + t));
        assert_eq!(one("2/3/2019 2:25:15.834818 PM", DateOrder::Mdy), Some(day + t + 12 * 3600 * 1_000_000_000));
        assert_eq!(one("1/1/1970 00:00:00", DateOrder::Mdy), Some(0));
        // 2000-03-01 after a leap day: 11017 days
        assert_eq!(one("2000-03-01 00:00:01", DateOrder::Ymd), Some((11_017 * 86_400 + 1) * 1_000_000_000));
        for bad in ["2/3/2019", "02:25:15", "2/3/2019 25:00:00", "13/13/2019 00:00:00", "2/3/2019 02:25:15 x", "1.5"] {
            assert_eq!(parts(bad.as_bytes()).and_then(|p| stamp(&p, DateOrder::Mdy)), None, "{bad}");
        }
    }

    #[test]
    fn a_headerless_labview_log_with_absolute_time_columns() {
        let body = b"Time\tai0\tTime\tai1\r\n\
            2/3/2019  02:25:15.834818\t2.261074E-2\t2/3/2019  02:25:15.834831\t3.402004E-2\r\n\
            2/3/2019  02:25:15.868152\t5.977246E-2\t2/3/2019  02:25:15.868164\t8.943663E-2\r\n\
            2/3/2019  02:25:16.001\t9.595623E-2\t2/3/2019  02:25:16.001012\t1.448532E-1";
        let r = rewrite(body).expect("stamps");
        assert_eq!(r.stamps, 6);
        assert_eq!(r.origin, "2/3/2019  02:25:15.834818");
        assert_eq!(
            String::from_utf8(r.body).unwrap(),
            "Time\tai0\tTime\tai1\r\n\
             0.000000000\t2.261074E-2\t0.000013000\t3.402004E-2\r\n\
             0.033334000\t5.977246E-2\t0.033346000\t8.943663E-2\r\n\
             0.166182000\t9.595623E-2\t0.166194000\t1.448532E-1"
        );
        // day first where a first number says so; across midnight
        let r = rewrite(b"t;x\n31/12/2019 23:59:59,5;1\n1/1/2020 00:00:00,25;2\n").expect("stamps");
        assert_eq!(String::from_utf8(r.body).unwrap(), "t;x\n0,000000000;1\n0,750000000;2\n");
        // numbers only, or text beside a stamp: not touched
        assert!(rewrite(b"t\tx\n0\t1\n0.5\t2\n").is_none());
        assert!(rewrite(b"t\tx\n2/3/2019 02:25:15\tok\n").is_none());
    }
}
