//! Where a fit's simulation time goes: the bench model's integration steps counted by fit stage,
//! when the environment variable `BENCHPROC_PROFILE` is set (otherwise nothing is counted).
//!
//! A stage is entered with [`enter`] (the guard restores the stage before it, so stages nest: LM
//! inside a restart counts as LM); the simulator reports its steps with [`count_steps`], saying
//! whether it advanced one simulation alone (1.1-1.5x the cost per step of a batch, `cargo bench`).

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
    /// Levenberg-Marquardt's residuals at its trial points.
    LmTrial,
    /// Levenberg-Marquardt's forward-difference Jacobians.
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

thread_local! {
    static CURRENT: Cell<Stage> = const { Cell::new(Stage::Other) };
}

/// Whether steps are counted (`BENCHPROC_PROFILE` set, and neither empty nor `0`).
pub fn enabled() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("BENCHPROC_PROFILE").is_some_and(|v| !v.is_empty() && v != "0"))
}

/// Restores the stage that was current before [`enter`] when dropped.
#[must_use = "the stage ends when the guard is dropped"]
pub struct StageGuard {
    previous: Stage,
}

impl Drop for StageGuard {
    fn drop(&mut self) {
        CURRENT.with(|c| c.set(self.previous));
    }
}

/// Count this thread's simulations under `stage` until the guard is dropped.
pub fn enter(stage: Stage) -> StageGuard {
    StageGuard { previous: CURRENT.with(|c| c.replace(stage)) }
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
}

/// The counts so far as a table, or `None` when not counting.
pub fn table() -> Option<String> {
    if !enabled() {
        return None;
    }
    let rows: Vec<(Stage, u64, u64)> = Stage::ALL
        .iter()
        .map(|&s| (s, STEPS[s as usize].load(Ordering::Relaxed), ALONE[s as usize].load(Ordering::Relaxed)))
        .collect();
    Some(format_table(&rows))
}

fn format_table(rows: &[(Stage, u64, u64)]) -> String {
    let total: u64 = rows.iter().map(|r| r.1).sum();
    let share = |v: u64| if total > 0 { 100.0 * v as f64 / total as f64 } else { 0.0 };
    let mut out = String::from("simulated integration steps by fit stage (BENCHPROC_PROFILE):\n");
    out.push_str(&format!("{:<24} {:>10} {:>7} {:>14}\n", "stage", "steps", "share", "of which alone"));
    for &(stage, steps, alone) in rows.iter().filter(|r| r.1 > 0) {
        let alone_pct = 100.0 * alone as f64 / steps as f64;
        out.push_str(&format!(
            "{:<24} {:>10.3e} {:>6.1}% {:>13.0}%\n",
            stage.label(),
            steps as f64,
            share(steps),
            alone_pct
        ));
    }
    out.push_str(&format!("{:<24} {:>10.3e}\n", "total", total as f64));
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
    fn the_table_gives_each_stages_share_of_the_steps() {
        let rows = [(Stage::Grid, 300, 0), (Stage::Polish, 100, 100), (Stage::Settle, 0, 0)];
        let t = format_table(&rows);
        let grid = t.lines().find(|l| l.starts_with("gap/compliance grid")).expect("grid row");
        assert!(grid.contains("75.0%") && grid.ends_with(" 0%"), "{grid}");
        let polish = t.lines().find(|l| l.starts_with("Nelder-Mead polish")).expect("polish row");
        assert!(polish.contains("25.0%") && polish.ends_with("100%"), "{polish}");
        assert!(!t.contains("settled pre-roll"), "stages without steps are left out:\n{t}");
        assert!(t.lines().last().expect("total").contains("4.000e2"), "{t}");
    }
}
