//! Writers of the lab's file formats for synthetic takes: MTS 793 and TestSuite exports, plain
//! delimited text, and LabVIEW `.lvm` encoder logs, byte for byte like the real files.

use serde::{Deserialize, Serialize};

use crate::synth::clock::civil;
use crate::synth::params::XColumns;

/// Layout of the MTS force/displacement files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MtsLayout {
    /// MTS 793 (MPT / Basic TestWare) export: signature line, `Data Acquisition` block, CRLF.
    Mts793,
    /// MTS TestSuite export: UTF-8 BOM, `File Path:` header, time column last, LF.
    Testsuite,
    /// One header row `Time (s)`, `Displacement (mm)`, ..., tab separated, LF.
    Plain,
}

/// The MTS channels of one take, in SI (time on the MTS clock from 0).
pub struct MtsChannels<'a> {
    pub dt_s: f64,
    pub displacement_m: &'a [f64],
    pub force_n: &'a [f64],
    pub command_m: &'a [f64],
}

/// Append `x` as C's `%.{sig}g` would print it (shortest of fixed / exponent form, trailing
/// zeros removed). Rounding is done in binary floating point, so a decimal tie may round the
/// other way than printf; the output is deterministic.
pub fn push_g(buf: &mut Vec<u8>, x: f64, sig: u32) {
    if x == 0.0 || !x.is_finite() {
        if x.is_nan() {
            buf.extend_from_slice(b"nan");
        } else if x.is_infinite() {
            buf.extend_from_slice(if x > 0.0 { b"inf" } else { b"-inf" });
        } else {
            buf.push(b'0');
        }
        return;
    }
    if x < 0.0 {
        buf.push(b'-');
    }
    let a = x.abs();
    let mut e = a.log10().floor() as i32;
    let digits = |e: i32| -> f64 {
        let s = sig as i32 - 1 - e;
        if s >= 0 { (a * 10f64.powi(s)).round() } else { (a / 10f64.powi(-s)).round() }
    };
    let top = 10f64.powi(sig as i32);
    let mut m = digits(e);
    if m >= top {
        e += 1;
        m = digits(e);
    } else if m < top / 10.0 {
        e -= 1;
        m = digits(e);
    }
    if m >= top {
        // rounding carried into a new digit (e.g. 9.9999999 -> 10.000000)
        e += 1;
        m = (m / 10.0).round();
    }
    let mut d = [0u8; 20];
    let mut mm = m as u64;
    for i in (0..sig as usize).rev() {
        d[i] = b'0' + (mm % 10) as u8;
        mm /= 10;
    }
    let mut len = sig as usize;
    if e < -4 || e >= sig as i32 {
        while len > 1 && d[len - 1] == b'0' {
            len -= 1;
        }
        buf.push(d[0]);
        if len > 1 {
            buf.push(b'.');
            buf.extend_from_slice(&d[1..len]);
        }
        buf.push(b'e');
        buf.push(if e < 0 { b'-' } else { b'+' });
        let ea = e.unsigned_abs();
        if ea < 10 {
            buf.push(b'0');
        }
        push_uint(buf, ea as u64);
    } else if e >= 0 {
        let int_len = e as usize + 1;
        let mut end = len;
        while end > int_len && d[end - 1] == b'0' {
            end -= 1;
        }
        buf.extend_from_slice(&d[..int_len]);
        if end > int_len {
            buf.push(b'.');
            buf.extend_from_slice(&d[int_len..end]);
        }
    } else {
        while len > 1 && d[len - 1] == b'0' {
            len -= 1;
        }
        buf.extend_from_slice(b"0.");
        for _ in 0..(-e - 1) {
            buf.push(b'0');
        }
        buf.extend_from_slice(&d[..len]);
    }
}

/// `x` rounded to float32 and printed with 8 significant digits, as MTS 793 exports print.
pub fn push_f32(buf: &mut Vec<u8>, x: f64) {
    push_g(buf, x as f32 as f64, 8);
}

fn push_uint(buf: &mut Vec<u8>, mut v: u64) {
    let mut tmp = [0u8; 20];
    let mut i = tmp.len();
    loop {
        i -= 1;
        tmp[i] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    buf.extend_from_slice(&tmp[i..]);
}

/// `D/M/YYYY H:MM:SS` as in the ENU MTS 793 block lines.
fn mts_wall(t: f64) -> String {
    let (y, mo, d, h, mi, s) = civil(t);
    format!("{d}/{mo}/{y} {h}:{mi:02}:{:02}", s.floor() as i64)
}

/// MTS 793 export: one `Data Acquisition` block, CRLF line ends, float32 numbers.
pub fn mts793(ch: &MtsChannels, wall_start_s: f64) -> Vec<u8> {
    let n = ch.displacement_m.len();
    let mut b = Vec::with_capacity(64 * n + 512);
    let duration = (n.saturating_sub(1)) as f64 * ch.dt_s;
    b.extend_from_slice(b"MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A\r\n\r\n");
    b.extend_from_slice(b"Data Acquisition\t\t\t\t\t\tTime:\t");
    push_f32(&mut b, duration);
    b.extend_from_slice(b"\tSec\t");
    b.extend_from_slice(mts_wall(wall_start_s + duration).as_bytes());
    b.extend_from_slice(b"\r\n");
    b.extend_from_slice(b"Time\tAxial Displacement\tAxial Force\tAxial Displacement Command\r\n");
    b.extend_from_slice(b"Sec\tmm\tkN\tmm\r\n");
    for i in 0..n {
        push_f32(&mut b, i as f64 * ch.dt_s);
        b.push(b'\t');
        push_f32(&mut b, ch.displacement_m[i] * 1e3);
        b.push(b'\t');
        push_f32(&mut b, ch.force_n[i] * 1e-3);
        b.push(b'\t');
        push_f32(&mut b, ch.command_m[i] * 1e3);
        b.extend_from_slice(b"\r\n");
    }
    b
}

/// MTS TestSuite export: BOM, header lines, two blank lines, names (trailing spaces) and units
/// with the time column last, LF line ends, double-precision numbers (15 digits).
pub fn testsuite(ch: &MtsChannels, wall_start_s: f64, file_stem: &str, take_index: usize) -> Vec<u8> {
    let n = ch.displacement_m.len();
    let mut b = Vec::with_capacity(90 * n + 512);
    let (y, mo, d, h, mi, s) = civil(wall_start_s);
    let (h12, ampm) = match h {
        0 => (12, "AM"),
        1..=11 => (h, "AM"),
        12 => (12, "PM"),
        _ => (h - 12, "PM"),
    };
    b.extend_from_slice("\u{feff}".as_bytes());
    b.extend_from_slice(
        format!(
            "File Path: C:\\MTS TestSuite\\Projects\\Inerter\\Test Run {} {mo}-{d}-{y} {h12} {mi:02} {:02} {ampm}\\DAQ- Axial Displacement, Axial Force - {file_stem}.txt   \n",
            take_index + 1,
            s.floor() as i64
        )
        .as_bytes(),
    );
    b.extend_from_slice(b"Test: Inerter one-DOF sine and triangle\n");
    b.extend_from_slice(format!("Test Run: Test Run {}\n", take_index + 1).as_bytes());
    b.extend_from_slice(format!("Date: {mo}/{d}/{y} {h12}:{mi:02}:{:02} {ampm}\n\n\n", s.floor() as i64).as_bytes());
    b.extend_from_slice(b"Axial Displacement \tAxial Force \tAxial Displacement Command \tTime \n");
    b.extend_from_slice(b"mm\tN\tmm\tsec\n");
    for i in 0..n {
        push_g(&mut b, ch.displacement_m[i] * 1e3, 15);
        b.push(b'\t');
        push_g(&mut b, ch.force_n[i], 15);
        b.push(b'\t');
        push_g(&mut b, ch.command_m[i] * 1e3, 15);
        b.push(b'\t');
        push_g(&mut b, i as f64 * ch.dt_s, 15);
        b.push(b'\n');
    }
    b
}

/// Plain delimited text: one header row with units in the names, tab separated, LF.
pub fn plain(ch: &MtsChannels) -> Vec<u8> {
    let n = ch.displacement_m.len();
    let mut b = Vec::with_capacity(64 * n + 128);
    b.extend_from_slice(b"Time (s)\tDisplacement (mm)\tForce (N)\tCommand (mm)\n");
    for i in 0..n {
        push_g(&mut b, i as f64 * ch.dt_s, 10);
        b.push(b'\t');
        push_f32(&mut b, ch.displacement_m[i] * 1e3);
        b.push(b'\t');
        push_f32(&mut b, ch.force_n[i]);
        b.push(b'\t');
        push_f32(&mut b, ch.command_m[i] * 1e3);
        b.push(b'\n');
    }
    b
}

/// `YYYY/MM/DD` and `HH:MM:SS.ffffff` as LabVIEW writes them.
fn lvm_wall(t: f64) -> (String, String) {
    let (y, mo, d, h, mi, s) = civil(t);
    (format!("{y}/{mo:02}/{d:02}"), format!("{h:02}:{mi:02}:{:09.6}", s))
}

/// `Delta_X` as LabVIEW prints it: `3.333333E-3`.
fn lvm_exp(x: f64) -> String {
    let s = format!("{x:.6E}");
    // Rust prints `3.333333E-3` already; keep it explicit for the positive-exponent case
    s.replace("E+", "E")
}

/// LabVIEW Measurement File (Writer_Version 2): one segment, one channel `Encoder` in counts.
pub fn lvm(counts: &[i64], delta_x_s: f64, wall_start_s: f64, x_columns: XColumns) -> Vec<u8> {
    let n = counts.len();
    let mut b = Vec::with_capacity(20 * n + 1024);
    let (date, time) = lvm_wall(wall_start_s);
    let xcol = match x_columns {
        XColumns::One => "One",
        XColumns::No => "No",
    };
    let head = format!(
        "LabVIEW Measurement\t\nWriter_Version\t2\nReader_Version\t2\nSeparator\tTab\nDecimal_Separator\t.\n\
         Multi_Headings\tNo\nX_Columns\t{xcol}\nTime_Pref\tAbsolute\nOperator\tInerter bench\nDate\t{date}\nTime\t{time}\n\
         ***End_of_Header***\t\n\t\nChannels\t1\t\nSamples\t{n}\t\nDate\t{date}\t\nTime\t{time}\t\n\
         Y_Unit_Label\tcounts\t\nX_Dimension\tTime\t\nX0\t0.0000000000000000E+0\t\nDelta_X\t{}\t\n\
         ***End_of_Header***\t\t\nX_Value\tEncoder\tComment\n",
        lvm_exp(delta_x_s)
    );
    b.extend_from_slice(head.as_bytes());
    for (k, c) in counts.iter().enumerate() {
        if x_columns == XColumns::One {
            let t = k as f64 * delta_x_s;
            b.extend_from_slice(format!("{t:.6}").as_bytes());
        }
        b.push(b'\t');
        if *c < 0 {
            b.push(b'-');
        }
        push_uint(&mut b, c.unsigned_abs());
        b.extend_from_slice(b".000000\n");
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(x: f64, sig: u32) -> String {
        let mut b = Vec::new();
        push_g(&mut b, x, sig);
        String::from_utf8(b).unwrap()
    }

    #[test]
    fn printf_g_forms() {
        // values of the real MTS export (read off mts793-cyclic-ENU-decimal-comma.dat)
        assert_eq!(g(10.002768, 8), "10.002768");
        assert_eq!(g(-0.15401678, 8), "-0.15401678");
        assert_eq!(g(1.4942721e-05, 8), "1.4942721e-05");
        assert_eq!(g(198.0, 8), "198");
        assert_eq!(g(100.08285, 8), "100.08285");
        assert_eq!(g(0.0, 8), "0");
        assert_eq!(g(0.00048828125, 8), "0.00048828125");
        assert_eq!(g(123456789.0, 8), "1.2345679e+08");
        assert_eq!(g(9.99999999, 8), "10");
        assert_eq!(g(-2.53648171201348, 15), "-2.53648171201348");
        assert_eq!(g(0.0001, 8), "0.0001");
        assert_eq!(g(1e-5, 8), "1e-05");
    }

    #[test]
    fn float32_printing_stalls_like_the_real_exports() {
        // at 2048 Hz, t = 100 s + i/2048 in float32 (ulp 7.6e-6) printed with 8 digits
        let mut b = Vec::new();
        push_f32(&mut b, 100.0 + 1.0 / 2048.0);
        assert_eq!(String::from_utf8(b).unwrap(), "100.00049");
    }

    #[test]
    fn lvm_header_fields() {
        let text = String::from_utf8(lvm(&[0, 1, -2], 1.0 / 300.0, 1_394_787_600.5, XColumns::One)).unwrap();
        assert!(text.starts_with("LabVIEW Measurement\t\nWriter_Version\t2\n"));
        assert!(text.contains("Delta_X\t3.333333E-3\t\n"));
        assert!(text.contains("Date\t2014/03/14\nTime\t09:00:00.500000\n"));
        assert!(
            text.ends_with("X_Value\tEncoder\tComment\n0.000000\t0.000000\n0.003333\t1.000000\n0.006667\t-2.000000\n")
        );
        let no = String::from_utf8(lvm(&[5], 1.0 / 300.0, 0.0, XColumns::No)).unwrap();
        assert!(no.ends_with("Comment\n\t5.000000\n"));
    }
}
