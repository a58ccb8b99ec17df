//! Where a fit's simulation time goes: the bench model's integration steps counted by fit stage,
//! when the environment variable `BENCHPROC_PROFILE` is set (otherwise nothing is counted).
//!
//! A stage is entered with [`enter`] (the guard restores the stage before it, so stages nest: LM
//! inside a restart counts as LM); the simulator reports its steps with [`count_steps`], saying
//! whether it advanced one simulation alone (4-10x the cost per step of a batch of eight,
//! `cargo bench`), and the output-error fit says how many of them were pre-roll ([`count_preroll`]).
//! The steps are counted by the drive frequency of the take being fitted as well ([`enter_band`]),
//! and each take's fitting time by its configuration, start and band ([`count_take`]).

use std::cell::Cell;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// A stage of the output-error fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Anything not in a stage below (the encoder fit, the report's model curves).
    Other,
    /// The VMI slider shape's grid (free flywheels).
    SliderStart,
    /// The grid in gap and compliance.
    Grid,
    /// The pre-roll a settled motion needs.
    Settle,
    /// Levenberg-Marquardt's residuals at its trial points, with the first columns of the
    /// Jacobian at each simulated beside it.
    LmTrial,
    /// Levenberg-Marquardt's forward-difference Jacobians (the columns not simulated beside
    /// the trial point).
    LmJacobian,
    /// The Nelder-Mead polish.
    Polish,
    /// Standard errors, the converged-step shift and the prediction (`finish`).
    Covariance,
}

impl Stage {
    const ALL: [Stage; 8] = [
        Stage::Other,
        Stage::SliderStart,
        Stage::Grid,
        Stage::Settle,
        Stage::LmTrial,
        Stage::LmJacobian,
        Stage::Polish,
        Stage::Covariance,
    ];

    fn label(self) -> &'static str {
        match self {
            Stage::Other => "other",
            Stage::SliderStart => "slider start grid",
            Stage::Grid => "gap/compliance grid",
            Stage::Settle => "settled pre-roll",
            Stage::LmTrial => "LM trial points",
            Stage::LmJacobian => "LM Jacobians",
            Stage::Polish => "Nelder-Mead polish",
            Stage::Covariance => "covariance + prediction",
        }
    }
}

static STEPS: [AtomicU64; 8] = [const { AtomicU64::new(0) }; 8];
static ALONE: [AtomicU64; 8] = [const { AtomicU64::new(0) }; 8];
static PREROLL: [AtomicU64; 8] = [const { AtomicU64::new(0) }; 8];

/// Upper edges of the drive frequency bands the steps are counted in, Hz (the thesis campaign's
/// frequencies fall between them: 0.05-0.1, 0.2-0.3, 0.4-0.7, 0.8-1, 2, 5 and 10 Hz).
const BAND_EDGES_HZ: [f64; 6] = [0.15, 0.35, 0.75, 1.5, 3.0, 7.0];

/// Bands: one per edge, one above the last, and the steps of no take's fit (the last).
const BANDS: usize = BAND_EDGES_HZ.len() + 2;
const NO_BAND: usize = BANDS - 1;

static BAND_STEPS: [AtomicU64; BANDS] = [const { AtomicU64::new(0) }; BANDS];
static BAND_PREROLL: [AtomicU64; BANDS] = [const { AtomicU64::new(0) }; BANDS];

thread_local! {
    static CURRENT: Cell<Stage> = const { Cell::new(Stage::Other) };
    static CURRENT_BAND: Cell<usize> = const { Cell::new(NO_BAND) };
}

/// Takes fitted and their fitting time, s, by configuration (`CF`, `VF`, ...), start (from a
/// campaign hint or by the take's own search) and band of drive frequency.
type TakeTimes = std::collections::BTreeMap<(&'static str, bool, usize), (u64, f64)>;

static TAKE_TIMES: std::sync::Mutex<TakeTimes> = std::sync::Mutex::new(std::collections::BTreeMap::new());

/// Count one take's fit of `seconds` (on its thread: with one worker a core, its CPU time) under
/// its configuration `config`, its start (`hinted`) and the band of its drive frequency.
pub fn count_take(config: &'static str, hinted: bool, frequency_hz: f64, seconds: f64) {
    if enabled() {
        let mut times = TAKE_TIMES.lock().unwrap_or_else(|e| e.into_inner());
        let entry = times.entry((config, hinted, band_of(frequency_hz))).or_insert((0, 0.0));
        *entry = (entry.0 + 1, entry.1 + seconds);
    }
}

/// The band of drive frequency `hz`: the number of band edges at or below it.
fn band_of(hz: f64) -> usize {
    if hz.is_finite() { BAND_EDGES_HZ.iter().filter(|&&e| e <= hz).count() } else { NO_BAND }
}

/// Label of band `i`.
fn band_label(i: usize) -> String {
    match i {
        NO_BAND => "no take".to_string(),
        0 => format!("< {} Hz", BAND_EDGES_HZ[0]),
        i if i == BAND_EDGES_HZ.len() => format!(">= {} Hz", BAND_EDGES_HZ[i - 1]),
        i => format!("{}-{} Hz", BAND_EDGES_HZ[i - 1], BAND_EDGES_HZ[i]),
    }
}

/// Restores the value a thread-local counting key (the stage, the band) had before it was set,
/// when dropped: the keys nest.
#[must_use = "the stage or band ends when the guard is dropped"]
pub struct Guard<T: Copy + 'static> {
    key: &'static std::thread::LocalKey<Cell<T>>,
    previous: T,
}

impl<T: Copy + 'static> Guard<T> {
    fn set(key: &'static std::thread::LocalKey<Cell<T>>, value: T) -> Guard<T> {
        Guard { key, previous: key.with(|c| c.replace(value)) }
    }
}

impl<T: Copy + 'static> Drop for Guard<T> {
    fn drop(&mut self) {
        self.key.with(|c| c.set(self.previous));
    }
}

/// Count this thread's simulations under the band of a take driven at `frequency_hz` until the
/// guard is dropped.
pub fn enter_band(frequency_hz: f64) -> Guard<usize> {
    Guard::set(&CURRENT_BAND, band_of(frequency_hz))
}

/// Whether steps are counted (`BENCHPROC_PROFILE` set, and neither empty nor `0`).
pub fn enabled() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("BENCHPROC_PROFILE").is_some_and(|v| !v.is_empty() && v != "0"))
}

/// Count this thread's simulations under `stage` until the guard is dropped.
pub fn enter(stage: Stage) -> Guard<Stage> {
    Guard::set(&CURRENT, stage)
}

/// The stage this thread counts under.
pub fn current() -> Stage {
    CURRENT.with(|c| c.get())
}

/// Add `steps` integration steps to the current stage (`alone`: one simulation by itself).
#[inline]
pub fn count_steps(steps: u64, alone: bool) {
    if !enabled() {
        return;
    }
    let i = current() as usize;
    STEPS[i].fetch_add(steps, Ordering::Relaxed);
    if alone {
        ALONE[i].fetch_add(steps, Ordering::Relaxed);
    }
    BAND_STEPS[CURRENT_BAND.with(|c| c.get())].fetch_add(steps, Ordering::Relaxed);
}

/// Count `steps` of the current stage's steps as pre-roll: simulated before the cycles the
/// evaluation compares (the start-up transient's decay), whose force is thrown away.
#[inline]
pub fn count_preroll(steps: u64) {
    if enabled() {
        PREROLL[current() as usize].fetch_add(steps, Ordering::Relaxed);
        BAND_PREROLL[CURRENT_BAND.with(|c| c.get())].fetch_add(steps, Ordering::Relaxed);
    }
}

/// One stage's counts: all its steps, those of simulations alone, those of pre-roll.
#[derive(Debug, Clone, Copy)]
struct Row {
    stage: Stage,
    steps: u64,
    alone: u64,
    preroll: u64,
}

/// The counts so far as a table, or `None` when not counting.
pub fn table() -> Option<String> {
    if !enabled() {
        return None;
    }
    let load = |counts: &[AtomicU64; 8], s: Stage| counts[s as usize].load(Ordering::Relaxed);
    let rows: Vec<Row> = Stage::ALL
        .iter()
        .map(|&stage| Row {
            stage,
            steps: load(&STEPS, stage),
            alone: load(&ALONE, stage),
            preroll: load(&PREROLL, stage),
        })
        .collect();
    let bands: Vec<(u64, u64)> =
        (0..BANDS).map(|i| (BAND_STEPS[i].load(Ordering::Relaxed), BAND_PREROLL[i].load(Ordering::Relaxed))).collect();
    let takes = TAKE_TIMES.lock().unwrap_or_else(|e| e.into_inner()).clone();
    Some(format_table(&rows) + &format_bands(&bands) + &format_takes(&takes))
}

/// The takes' fitting times by group, the costliest group first.
fn format_takes(takes: &TakeTimes) -> String {
    let total: f64 = takes.values().map(|t| t.1).sum();
    let mut groups: Vec<_> = takes.iter().collect();
    groups.sort_by(|a, b| b.1.1.total_cmp(&a.1.1));
    let mut out = String::from("fitting time of the takes (on their threads) by configuration, start and band:\n");
    out.push_str(&format!(
        "{:<8} {:<8} {:<13} {:>6} {:>9} {:>7} {:>9}\n",
        "config", "start", "band", "takes", "time s", "share", "ms/take"
    ));
    for (&(config, hinted, band), &(count, seconds)) in groups {
        out.push_str(&format!(
            "{:<8} {:<8} {:<13} {:>6} {:>9.3} {:>6.1}% {:>9.1}\n",
            config,
            if hinted { "hint" } else { "own" },
            band_label(band),
            count,
            seconds,
            if total > 0.0 { 100.0 * seconds / total } else { 0.0 },
            1e3 * seconds / count.max(1) as f64
        ));
    }
    out
}

/// The steps and pre-roll by band (`(steps, pre-roll)` per band, in band order).
fn format_bands(bands: &[(u64, u64)]) -> String {
    let total: u64 = bands.iter().map(|b| b.0).sum();
    let pct = |part: u64, of: u64| if of > 0 { 100.0 * part as f64 / of as f64 } else { 0.0 };
    let mut out = String::from("by drive frequency of the take:\n");
    out.push_str(&format!("{:<24} {:>10} {:>7} {:>9}\n", "band", "steps", "share", "pre-roll"));
    for (i, &(steps, preroll)) in bands.iter().enumerate().filter(|(_, b)| b.0 > 0) {
        out.push_str(&format!(
            "{:<24} {:>10.3e} {:>6.1}% {:>8.0}%\n",
            band_label(i),
            steps as f64,
            pct(steps, total),
            pct(preroll, steps)
        ));
    }
    out
}

fn format_table(rows: &[Row]) -> String {
    let total: u64 = rows.iter().map(|r| r.steps).sum();
    let preroll: u64 = rows.iter().map(|r| r.preroll).sum();
    let pct = |part: u64, of: u64| if of > 0 { 100.0 * part as f64 / of as f64 } else { 0.0 };
    let mut out = String::from("simulated integration steps by fit stage (BENCHPROC_PROFILE):\n");
    out.push_str(&format!(
        "{:<24} {:>10} {:>7} {:>14} {:>9}\n",
        "stage", "steps", "share", "of which alone", "pre-roll"
    ));
    for r in rows.iter().filter(|r| r.steps > 0) {
        out.push_str(&format!(
            "{:<24} {:>10.3e} {:>6.1}% {:>13.0}% {:>8.0}%\n",
            r.stage.label(),
            r.steps as f64,
            pct(r.steps, total),
            pct(r.alone, r.steps),
            pct(r.preroll, r.steps)
        ));
    }
    out.push_str(&format!("{:<24} {:>10.3e} {:>38.0}%\n", "total", total as f64, pct(preroll, total)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_nest_and_the_guard_restores_the_outer_one() {
        assert_eq!(current(), Stage::Other);
        {
            let _outer = enter(Stage::Polish);
            assert_eq!(current(), Stage::Polish);
            {
                let _inner = enter(Stage::LmJacobian);
                assert_eq!(current(), Stage::LmJacobian);
            }
            assert_eq!(current(), Stage::Polish);
        }
        assert_eq!(current(), Stage::Other);
    }

    #[test]
    fn the_takes_times_are_listed_by_group_costliest_first_with_their_shares() {
        let mut takes = TakeTimes::new();
        takes.insert(("CF", false, band_of(1.0)), (2, 0.1));
        takes.insert(("VF", true, band_of(0.5)), (3, 0.3));
        let table = format_takes(&takes);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 4, "{table}");
        // 0.3 s of 0.4 s over three takes: 75 %, 100 ms a take; then 25 %, 50 ms a take.
        let words = |l: &str| l.split_whitespace().map(str::to_string).collect::<Vec<_>>();
        assert_eq!(words(lines[2]), ["VF", "hint", "0.35-0.75", "Hz", "3", "0.300", "75.0%", "100.0"]);
        assert_eq!(words(lines[3]), ["CF", "own", "0.75-1.5", "Hz", "2", "0.100", "25.0%", "50.0"]);
    }

    #[test]
    fn a_takes_band_is_the_number_of_edges_at_or_below_its_frequency() {
        assert_eq!(band_of(0.05), 0);
        assert_eq!(band_of(0.15), 1);
        assert_eq!(band_of(1.0), 3);
        assert_eq!(band_of(10.0), 6);
        assert_eq!(band_of(f64::NAN), NO_BAND);
        assert_eq!(band_label(0), "< 0.15 Hz");
        assert_eq!(band_label(3), "0.75-1.5 Hz");
        assert_eq!(band_label(6), ">= 7 Hz");
        {
            let _band = enter_band(2.0);
            assert_eq!(CURRENT_BAND.with(|c| c.get()), 4);
        }
        assert_eq!(CURRENT_BAND.with(|c| c.get()), NO_BAND);
    }

    #[test]
    fn the_band_table_gives_each_bands_share_and_pre_roll() {
        let mut bands = vec![(0, 0); BANDS];
        bands[1] = (300, 60);
        bands[3] = (100, 100);
        let t = format_bands(&bands);
        let row = |label: &str| -> Vec<String> {
            let l = t.lines().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("{label} in {t}"));
            l.split_whitespace().rev().take(2).map(str::to_string).collect()
        };
        assert_eq!(row("0.15-0.35 Hz"), ["20%", "75.0%"]);
        assert_eq!(row("0.75-1.5 Hz"), ["100%", "25.0%"]);
        assert!(!t.contains("< 0.15 Hz"), "empty bands are left out: {t}");
    }

    #[test]
    fn the_table_gives_each_stages_share_of_the_steps() {
        let row = |stage, steps, alone, preroll| Row { stage, steps, alone, preroll };
        let rows = [row(Stage::Grid, 300, 0, 150), row(Stage::Polish, 100, 100, 75), row(Stage::Settle, 0, 0, 0)];
        let t = format_table(&rows);
        fn cells(l: &str) -> Vec<&str> {
            l.split_whitespace().rev().take(3).collect()
        }
        let grid = t.lines().find(|l| l.starts_with("gap/compliance grid")).expect("grid row");
        assert_eq!(cells(grid), ["50%", "0%", "75.0%"], "{grid}");
        let polish = t.lines().find(|l| l.starts_with("Nelder-Mead polish")).expect("polish row");
        assert_eq!(cells(polish), ["75%", "100%", "25.0%"], "{polish}");
        assert!(!t.contains("settled pre-roll"), "stages without steps are left out:\n{t}");
        let total = t.lines().last().expect("total");
        // (150 + 75) of 400 steps were pre-roll.
        assert!(total.contains("4.000e2") && total.ends_with(" 56%"), "{total}");
    }
}
