//! Run names of the thesis's scheme, `<config>-<wave><amplitude_mm>-<frequency_hz>`.
//! Parsed case-insensitively into typed fields, human slips normalised with a warning, repeats kept apart.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Flywheel configuration, the first field of a run name (thesis Tables 4.1-4.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Config {
    /// Constant moment of inertia flywheel.
    CF,
    /// Variable moment of inertia flywheel, sliders free.
    VF,
    /// VMI flywheel with the sliders locked at the outer stop.
    VFMax,
    /// VMI flywheel with the sliders locked at the inner stop.
    VFMin,
    /// No flywheel, encoder on the bare shaft.
    Enco,
}

impl Config {
    pub const ALL: [Config; 5] = [Config::CF, Config::VF, Config::VFMax, Config::VFMin, Config::Enco];

    /// Canonical spelling, as in the thesis.
    pub fn as_str(self) -> &'static str {
        match self {
            Config::CF => "CF",
            Config::VF => "VF",
            Config::VFMax => "VFMax",
            Config::VFMin => "VFMin",
            Config::Enco => "Enco",
        }
    }

    pub fn parse(s: &str) -> Option<Config> {
        Config::ALL.into_iter().find(|c| c.as_str().eq_ignore_ascii_case(s))
    }
}

impl fmt::Display for Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Excitation wave form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Wave {
    Sin,
    Tri,
}

impl Wave {
    pub fn as_str(self) -> &'static str {
        match self {
            Wave::Sin => "sin",
            Wave::Tri => "tri",
        }
    }

    pub fn parse(s: &str) -> Option<Wave> {
        match s.to_ascii_lowercase().as_str() {
            "sin" => Some(Wave::Sin),
            "tri" => Some(Wave::Tri),
            _ => None,
        }
    }
}

impl fmt::Display for Wave {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One test run: one excitation on one flywheel configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunName {
    pub config: Config,
    pub wave: Wave,
    pub amplitude_mm: f64,
    pub frequency_hz: f64,
}

impl RunName {
    /// Canonical run id, e.g. `CF-sin3-0.05`.
    pub fn id(&self) -> String {
        format!("{}-{}{}-{}", self.config, self.wave, fmt_number(self.amplitude_mm), fmt_number(self.frequency_hz))
    }
}

impl fmt::Display for RunName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.id())
    }
}

/// A run name as read from a file name: the run, which take (repeat) of it, and any slips fixed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParsedName {
    pub run: RunName,
    /// 1 for the first take, 2 for `... (2)` or `..._rep2`, and so on.
    pub take: u32,
    /// Human slips that were normalised (empty when the name was canonical).
    pub warnings: Vec<String>,
}

/// Why a file name could not be understood as a run name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{name}` is not a run name (<config>-<wave><amplitude_mm>-<frequency_hz>, e.g. CF-sin3-0.05): {reason}")]
pub struct NameError {
    pub name: String,
    pub reason: String,
}

/// Shortest decimal spelling of a grid value (`3`, `0.05`, `2.5`).
pub fn fmt_number(x: f64) -> String {
    format!("{x}")
}

/// Parse a file stem (no extension) into a run name and take number.
pub fn parse_stem(stem: &str) -> Result<ParsedName, NameError> {
    let err = |reason: &str| NameError { name: stem.to_string(), reason: reason.to_string() };
    let mut warnings = Vec::new();
    let mut s = stem.trim();
    if s.len() != stem.len() {
        warnings.push(format!("surrounding white space removed from `{stem}`"));
    }

    // Repeats: `name (2)`, `name_rep2`, `name-rep2`, `name rep2`.
    let mut take = 1u32;
    if let Some(open) = s.rfind('(') {
        let inner = &s[open + 1..];
        if let Some(num) = inner.strip_suffix(')') {
            take = num.trim().parse().map_err(|_| err("the part in parentheses is not a take number"))?;
            s = s[..open].trim_end();
        }
    }
    let lower = s.to_ascii_lowercase();
    if let Some(pos) = lower.rfind("rep") {
        let digits = &s[pos + 3..];
        let sep_ok = pos > 0 && matches!(s.as_bytes()[pos - 1], b'_' | b'-' | b' ');
        if sep_ok && !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
            take = digits.parse().map_err(|_| err("repeat number too large"))?;
            s = &s[..pos - 1];
        }
    }
    if take == 0 {
        return Err(err("take number 0 (takes count from 1)"));
    }

    let parts: Vec<&str> = s.split('-').collect();
    if parts.len() < 3 {
        return Err(err("expected three fields separated by `-`"));
    }
    if parts.len() > 3 {
        return Err(err("more than three `-`-separated fields (negative numbers are not allowed)"));
    }
    let config = Config::parse(parts[0].trim())
        .ok_or_else(|| err(&format!("unknown configuration `{}` (expected CF, VF, VFMax, VFMin or Enco)", parts[0])))?;
    if parts[0] != config.as_str() {
        warnings.push(format!("configuration `{}` written as `{}`", parts[0], config.as_str()));
    }
    let wave_amp = parts[1].trim();
    if wave_amp.len() < 4 || !wave_amp.is_char_boundary(3) {
        return Err(err("expected a wave (sin or tri) followed by the amplitude in mm"));
    }
    let (w, amp) = wave_amp.split_at(3);
    let wave = Wave::parse(w).ok_or_else(|| err(&format!("unknown wave `{w}` (expected sin or tri)")))?;
    if w != wave.as_str() {
        warnings.push(format!("wave `{w}` written as `{}`", wave.as_str()));
    }
    let amplitude_mm = parse_grid_number(amp, "amplitude", &mut warnings).map_err(|r| err(&r))?;
    let frequency_hz = parse_grid_number(parts[2].trim(), "frequency", &mut warnings).map_err(|r| err(&r))?;
    Ok(ParsedName { run: RunName { config, wave, amplitude_mm, frequency_hz }, take, warnings })
}

/// A positive decimal number; a stray trailing dot (`1.`) or a decimal comma is a slip, fixed with a warning.
fn parse_grid_number(text: &str, what: &str, warnings: &mut Vec<String>) -> Result<f64, String> {
    let mut t = text.to_string();
    if t.ends_with('.') {
        warnings.push(format!("stray trailing dot in {what} `{text}`"));
        t.pop();
    }
    if t.contains(',') && !t.contains('.') {
        warnings.push(format!("decimal comma in {what} `{text}`"));
        t = t.replace(',', ".");
    }
    if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit() || b == b'.') {
        return Err(format!("{what} `{text}` is not a positive decimal number"));
    }
    let v: f64 = t.parse().map_err(|_| format!("{what} `{text}` is not a number"))?;
    if v <= 0.0 || !v.is_finite() {
        return Err(format!("{what} `{text}` must be positive"));
    }
    Ok(v)
}

/// Parse a path's file name (extension removed) as a run name.
pub fn parse_path(path: &std::path::Path) -> Result<ParsedName, NameError> {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    parse_stem(&stem)
}

/// The run matrix of the thesis's campaign (Tables 4.1-4.5): 267 runs.
pub fn thesis_grid() -> Vec<RunName> {
    const AMPS: [f64; 5] = [3.0, 5.0, 8.0, 10.0, 15.0];
    // Tables 4.1 and 4.5 (CF, Enco): 0.05-10 Hz; Tables 4.2-4.4 (VF, VFMax, VFMin): 0.1-2 Hz.
    const WIDE: [f64; 8] = [0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0];
    const VMI: [f64; 11] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 2.0];
    let mut out = Vec::new();
    let mut table = |config, wave, amps: &[f64], freqs: &[f64]| {
        for &frequency_hz in freqs {
            for &amplitude_mm in amps {
                out.push(RunName { config, wave, amplitude_mm, frequency_hz });
            }
        }
    };
    table(Config::CF, Wave::Sin, &AMPS, &WIDE);
    table(Config::VF, Wave::Sin, &AMPS, &VMI);
    table(Config::VF, Wave::Tri, &[10.0, 15.0], &VMI);
    table(Config::VFMax, Wave::Sin, &AMPS, &VMI);
    table(Config::VFMin, Wave::Sin, &AMPS, &VMI);
    table(Config::Enco, Wave::Sin, &AMPS, &WIDE);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_grid_has_the_tables_runs() {
        let g = thesis_grid();
        // 40 CF + 55 VF sin + 22 VF tri + 55 VFMax + 55 VFMin + 40 Enco.
        assert_eq!(g.len(), 267);
        let ids: Vec<String> = g.iter().map(RunName::id).collect();
        for id in ["CF-sin3-0.05", "VF-tri15-0.5", "VFMax-sin8-2", "Enco-sin10-0.2", "Enco-sin8-1"] {
            assert!(ids.contains(&id.to_string()), "{id}");
        }
    }

    #[test]
    fn canonical_names() {
        let p = parse_stem("CF-sin3-0.05").unwrap();
        assert_eq!(p.run.config, Config::CF);
        assert_eq!(p.run.wave, Wave::Sin);
        assert_eq!(p.run.amplitude_mm, 3.0);
        assert_eq!(p.run.frequency_hz, 0.05);
        assert_eq!(p.take, 1);
        assert!(p.warnings.is_empty());
        assert_eq!(p.run.id(), "CF-sin3-0.05");
        assert_eq!(parse_stem("VFMax-sin8-2").unwrap().run.id(), "VFMax-sin8-2");
        assert_eq!(parse_stem("VF-tri15-0.5").unwrap().run.wave, Wave::Tri);
    }

    #[test]
    fn slips_and_repeats() {
        let p = parse_stem("Enco-sin8-1.").unwrap();
        assert_eq!(p.run.id(), "Enco-sin8-1");
        assert_eq!(p.warnings.len(), 1);
        let p = parse_stem("vfmin-SIN10-0.2").unwrap();
        assert_eq!(p.run.id(), "VFMin-sin10-0.2");
        assert_eq!(p.warnings.len(), 2);
        assert_eq!(parse_stem("CF-sin3-0.05 (2)").unwrap().take, 2);
        assert_eq!(parse_stem("CF-sin3-0.05_rep3").unwrap().take, 3);
        assert_eq!(parse_stem("CF-sin2.5-0,5").unwrap().run.id(), "CF-sin2.5-0.5");
    }

    #[test]
    fn rejects_with_reason() {
        for bad in
            ["CF-sin-1", "XF-sin3-1", "CF-saw3-1", "CF-sin3", "CF-sin3-0", "CF-sin3--1", "notes", "CF-sin3-1 (x)"]
        {
            let e = parse_stem(bad).unwrap_err();
            assert!(!e.reason.is_empty(), "{bad}");
        }
    }
}
