//! Units as written by MTS and LabVIEW exports: which physical quantity a unit string stands for
//! and the factor that takes its numbers to SI (s, m, N, rad).

/// The physical quantity of a unit, as far as the bench model cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Seconds and multiples (s, Sec, sec, ms, min, h).
    Time,
    /// Days (`d`): an MTS date column, not a time axis.
    Days,
    /// Length (mm, m, in, µm, ...).
    Length,
    /// Force (N, kN, kgf, lbf, ...).
    Force,
    /// Plane angle (deg, rad, rev).
    Angle,
    /// Encoder counts (counts, cnt): an angle once the counts per revolution are known.
    EncoderCounts,
    /// Event counts of the controller (segments, cycles): no physical unit.
    EventCount,
    /// A known unit of some other quantity (V, g, MPa, °C, ml, m/s^2, ...).
    Other,
    /// No unit given.
    None,
    /// A unit string this table does not know.
    Unknown,
}

/// What a unit string means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitInfo {
    pub quantity: Quantity,
    /// Factor to the SI unit below (`si = raw * si_scale`); 1 for `Other`/`Unknown`.
    pub si_scale: f64,
    /// `s`, `m`, `N`, `rad`; empty when the unit keeps its own name.
    pub si_unit: &'static str,
}

const fn u(quantity: Quantity, si_scale: f64, si_unit: &'static str) -> UnitInfo {
    UnitInfo { quantity, si_scale, si_unit }
}

/// Standard gravity, the kilogram-force (and kilopond) in newtons.
pub const KGF_N: f64 = 9.80665;
/// The pound-force in newtons (avoirdupois pound times standard gravity).
pub const LBF_N: f64 = 4.448_221_615_260_5;

/// Look a unit up. Case matters only where it must (`mN` vs `MN`); brackets and white space around
/// the unit are ignored.
pub fn lookup(unit: &str) -> UnitInfo {
    use Quantity::*;
    let t = unit.trim().trim_start_matches(['(', '[']).trim_end_matches([')', ']']).trim();
    if t.is_empty() {
        return u(None, 1.0, "");
    }
    // case-sensitive first
    match t {
        "mN" => return u(Force, 1e-3, "N"),
        "MN" => return u(Force, 1e6, "N"),
        "Mm" => return u(Unknown, 1.0, ""),
        "µm" | "μm" => return u(Length, 1e-6, "m"),
        "µs" | "μs" => return u(Time, 1e-6, "s"),
        "°" => return u(Angle, std::f64::consts::PI / 180.0, "rad"),
        "°C" | "ºC" | "°F" | "K" => return u(Other, 1.0, ""),
        _ => {}
    }
    let l = t.to_ascii_lowercase();
    match l.as_str() {
        // time
        "s" | "sec" | "secs" | "second" | "seconds" | "sek" | "seg" | "sekunden" | "segundos" => u(Time, 1.0, "s"),
        "ms" | "msec" => u(Time, 1e-3, "s"),
        "us" => u(Time, 1e-6, "s"),
        "min" | "mins" | "minute" | "minutes" => u(Time, 60.0, "s"),
        "h" | "hr" | "hrs" | "hour" | "hours" => u(Time, 3600.0, "s"),
        "d" | "day" | "days" | "tage" => u(Days, 1.0, ""),
        // length
        "m" | "meter" | "meters" | "metre" | "metres" => u(Length, 1.0, "m"),
        "mm" | "millimeter" | "millimeters" => u(Length, 1e-3, "m"),
        "cm" => u(Length, 1e-2, "m"),
        "um" | "micron" | "microns" => u(Length, 1e-6, "m"),
        "in" | "inch" | "inches" => u(Length, 0.0254, "m"),
        "ft" => u(Length, 0.3048, "m"),
        // force
        "n" | "newton" | "newtons" => u(Force, 1.0, "N"),
        "kn" | "kilonewton" | "kilonewtons" => u(Force, 1e3, "N"),
        "kgf" | "kp" => u(Force, KGF_N, "N"),
        "lbf" | "lb" | "lbs" => u(Force, LBF_N, "N"),
        "kip" | "kips" | "klbf" => u(Force, 1e3 * LBF_N, "N"),
        // angle
        "deg" | "degree" | "degrees" | "grad" => u(Angle, std::f64::consts::PI / 180.0, "rad"),
        "rad" | "radian" | "radians" => u(Angle, 1.0, "rad"),
        "rev" | "revs" | "revolution" | "revolutions" | "turns" => u(Angle, std::f64::consts::TAU, "rad"),
        "counts" | "count" | "cnt" | "cnts" | "cts" | "ticks" | "pulses" | "inc" | "increments" => {
            u(EncoderCounts, 1.0, "")
        }
        "segments" | "segment" | "cycles" | "cycle" | "zyklen" | "segmente" | "ciclos" | "segmentos" => {
            u(EventCount, 1.0, "")
        }
        // known other quantities, kept as written
        "v" | "mv" | "volt" | "volts" | "a" | "ma" | "ohm" | "hz" | "khz" | "%" | "g" | "m/s^2" | "m/s2" | "m/s²"
        | "mm/s" | "m/s" | "in/s" | "mm/min" | "n/s" | "kn/s" | "mpa" | "kpa" | "pa" | "gpa" | "bar" | "psi"
        | "ksi" | "degc" | "degf" | "ml" | "l" | "kg" | "rpm" | "rad/s" | "deg/s" | "nm" | "n*m" | "n-m" | "n.m"
        | "mm/mm" | "m/m" | "in/in" | "µε" | "ue" | "strain" | "1" | "-" | "none" | "deg c" | "deg f" | "celsius"
        | "gpm" | "lpm" | "slpm" | "l/min" | "sccm" | "na" | "n/a" => u(Other, 1.0, ""),
        _ => u(Unknown, 1.0, ""),
    }
}

/// Split a header such as `Time (s)`, `Force [kN]` or `Kraft/kN` into name and unit.
/// A header without a recognisable unit comes back whole with an empty unit.
pub fn split_name_unit(header: &str) -> (String, String) {
    let h = header.trim();
    for (open, close) in [('(', ')'), ('[', ']')] {
        if h.ends_with(close)
            && let Some(i) = h.rfind(open)
        {
            let name = h[..i].trim();
            let unit = h[i + 1..h.len() - 1].trim();
            if !name.is_empty() {
                return (name.to_string(), unit.to_string());
            }
        }
    }
    if let Some(i) = h.rfind('/') {
        let (name, unit) = (h[..i].trim(), h[i + 1..].trim());
        if !name.is_empty() && !matches!(lookup(unit).quantity, Quantity::Unknown | Quantity::None) {
            return (name.to_string(), unit.to_string());
        }
    }
    (h.to_string(), String::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_of_the_real_files() {
        assert_eq!(lookup("kgf"), UnitInfo { quantity: Quantity::Force, si_scale: 9.80665, si_unit: "N" });
        assert_eq!(lookup("kN").si_scale, 1000.0);
        assert_eq!(lookup("N").quantity, Quantity::Force);
        assert_eq!(lookup("Newtons").quantity, Quantity::Force);
        assert_eq!(lookup("lbf").si_scale, 4.4482216152605);
        assert_eq!(lookup("mm").si_scale, 1e-3);
        assert_eq!(lookup("in").si_scale, 0.0254);
        assert_eq!(lookup("µm").si_scale, 1e-6);
        for t in ["s", "Sec", "sec"] {
            assert_eq!(lookup(t), UnitInfo { quantity: Quantity::Time, si_scale: 1.0, si_unit: "s" }, "{t}");
        }
        assert_eq!(lookup("ms").si_scale, 1e-3);
        assert_eq!(lookup("min").si_scale, 60.0);
        assert_eq!(lookup("d").quantity, Quantity::Days);
        assert_eq!(lookup("deg").si_scale, std::f64::consts::PI / 180.0);
        assert_eq!(lookup("rad").quantity, Quantity::Angle);
        assert_eq!(lookup("counts").quantity, Quantity::EncoderCounts);
        assert_eq!(lookup("cnt").quantity, Quantity::EncoderCounts);
        assert_eq!(lookup("segments").quantity, Quantity::EventCount);
        assert_eq!(lookup("V").quantity, Quantity::Other);
        assert_eq!(lookup("Volts").quantity, Quantity::Other);
        assert_eq!(lookup("m/s^2").quantity, Quantity::Other);
        assert_eq!(lookup("°C").quantity, Quantity::Other);
        // a LabVIEW thermocouple and flow log's `Y_Unit_Label`s
        for t in ["Deg C", "gpm", "SLPM", "NA"] {
            assert_eq!(lookup(t).quantity, Quantity::Other, "{t}");
        }
        assert_eq!(lookup("").quantity, Quantity::None);
        assert_eq!(lookup("furlong").quantity, Quantity::Unknown);
        assert_eq!(lookup("mN").si_scale, 1e-3);
        assert_eq!(lookup("MN").si_scale, 1e6);
    }

    #[test]
    fn units_in_names() {
        assert_eq!(split_name_unit("Time (s)"), ("Time".into(), "s".into()));
        assert_eq!(split_name_unit("Force [kN] "), ("Force".into(), "kN".into()));
        assert_eq!(split_name_unit("Kraft/kN"), ("Kraft".into(), "kN".into()));
        assert_eq!(split_name_unit("Excitation (Trigger)"), ("Excitation".into(), "Trigger".into()));
        assert_eq!(split_name_unit("Axial Force"), ("Axial Force".into(), "".into()));
        assert_eq!(split_name_unit("a/b"), ("a/b".into(), "".into()));
    }
}
