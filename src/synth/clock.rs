//! Wall-clock times for file headers: a minimal proleptic-Gregorian calendar (no time zones),
//! enough to stamp a campaign's takes in sequence.

/// Seconds since 1970-01-01 00:00:00 of `YYYY-MM-DD HH:MM:SS`.
pub fn parse_datetime(s: &str) -> Result<f64, String> {
    let bad = || "expected `YYYY-MM-DD HH:MM:SS`".to_string();
    let (date, time) = s.trim().split_once(' ').ok_or_else(bad)?;
    let d: Vec<&str> = date.split('-').collect();
    let t: Vec<&str> = time.split(':').collect();
    if d.len() != 3 || t.len() != 3 {
        return Err(bad());
    }
    let num = |x: &str| x.parse::<i64>().map_err(|_| bad());
    let (y, m, day) = (num(d[0])?, num(d[1])?, num(d[2])?);
    let (hh, mm) = (num(t[0])?, num(t[1])?);
    let ss: f64 = t[2].parse().map_err(|_| bad())?;
    if !(1..=12).contains(&m)
        || !(1..=31).contains(&day)
        || !(0..24).contains(&hh)
        || !(0..60).contains(&mm)
        || !(0.0..60.0).contains(&ss)
    {
        return Err(bad());
    }
    Ok((days_from_civil(y, m, day) * 86400 + hh * 3600 + mm * 60) as f64 + ss)
}

/// Calendar fields of a time in seconds since 1970: (year, month, day, hour, minute, second).
pub fn civil(t: f64) -> (i64, i64, i64, i64, i64, f64) {
    let whole = t.floor() as i64;
    let frac = t - whole as f64;
    let days = whole.div_euclid(86400);
    let secs = whole.rem_euclid(86400);
    let (y, m, d) = civil_from_days(days);
    (y, m, d, secs / 3600, (secs / 60) % 60, (secs % 60) as f64 + frac)
}

/// Days since 1970-01-01 (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146097 + doe - 719468
}

fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719468;
    let era = z.div_euclid(146097);
    let doe = z - era * 146097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + if m <= 2 { 1 } else { 0 }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calendar_round_trip() {
        let t = parse_datetime("2014-03-14 09:00:00").unwrap();
        assert_eq!(t, 1_394_787_600.0); // date -u -d '2014-03-14 09:00:00' +%s
        assert_eq!(civil(t + 86400.0 * 18.0 + 3.5), (2014, 4, 1, 9, 0, 3.5));
        assert_eq!(civil(parse_datetime("2016-02-29 23:59:59").unwrap() + 1.0), (2016, 3, 1, 0, 0, 0.0));
        assert!(parse_datetime("2014-13-01 00:00:00").is_err());
    }
}
