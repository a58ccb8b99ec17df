//! Identifiability: when the data of a take cannot determine a parameter, it is left empty
//! and flagged (never a confident wrong number). Each test is a signal-to-noise argument.
//!
//! - `b`: the inertial force of the take, `b A w^2`, must stand well above the force noise
//!   (at 3 mm / 0.05 Hz it is ~0.1 N, far below the load cell's noise), and the estimate
//!   must be determined to a useful relative precision.
//! - `k_e`: series stiffness changes the force by the factor `1/(1 - b w^2 / k_e)`; when
//!   `b w^2 / k_e` is tiny the take holds no information about `k_e`, whatever LM returns.
//! - backlash: must be resolved to a fraction of the accuracy the lab needs (0.02 mm).
//!
//! The tests are written `!(x >= limit)` on purpose: a NaN fails them (is not identified).
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::FitOptions;
use super::uncertainty::Estimate;

/// Why a parameter is left empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Identified,
    /// The parameter's effect on the force is below the noise.
    BelowNoise,
    /// The estimate's relative standard error is too large to be useful.
    Imprecise,
}

impl Verdict {
    pub fn ok(self) -> bool {
        self == Verdict::Identified
    }
}

/// Peak inertial force `b A w^2` of a take, N.
pub fn peak_inertial_force_n(b_kg: f64, amplitude_m: f64, omega_rad_s: f64) -> f64 {
    (b_kg * amplitude_m * omega_rad_s * omega_rad_s).abs()
}

/// Is `b` determined? `peak_inertial / force_noise >= opts.inertial_snr_min` and relative
/// standard error below `opts.b_rel_se_max`.
pub fn inertance(b: &Estimate, peak_inertial_n: f64, force_noise_n: f64, opts: &FitOptions) -> Verdict {
    if !(peak_inertial_n >= opts.inertial_snr_min * force_noise_n) {
        Verdict::BelowNoise
    } else if !(b.rel_se() <= opts.b_rel_se_max) || b.value <= 0.0 {
        Verdict::Imprecise
    } else {
        Verdict::Identified
    }
}

/// `b w^2 / k_e`: the share of the force's dynamics that series stiffness explains.
pub fn stiffness_ratio(b_kg: f64, omega_rad_s: f64, k_e_n_per_m: f64) -> f64 {
    (b_kg * omega_rad_s * omega_rad_s / k_e_n_per_m).abs()
}

/// Is `k_e` determined? Ratio above `opts.stiffness_ratio_min`, relative se below `opts.k_e_rel_se_max`.
pub fn series_stiffness(k_e: &Estimate, ratio: f64, opts: &FitOptions) -> Verdict {
    if !(ratio >= opts.stiffness_ratio_min) {
        Verdict::BelowNoise
    } else if !(k_e.rel_se() <= opts.k_e_rel_se_max) || k_e.value <= 0.0 {
        Verdict::Imprecise
    } else {
        Verdict::Identified
    }
}

/// Is the backlash (full band, m) determined? Standard error at most `opts.backlash_se_max_m`.
pub fn backlash(band: &Estimate, opts: &FitOptions) -> Verdict {
    if !(band.se.is_finite() && band.se <= opts.backlash_se_max_m) { Verdict::Imprecise } else { Verdict::Identified }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inertance_at_the_grid_corners() {
        let o = FitOptions::default();
        let w = |f: f64| 2.0 * std::f64::consts::PI * f;
        // 3 mm, 0.05 Hz, 365 kg: 0.108 N of inertial force against 2 N of noise.
        let pi = peak_inertial_force_n(365.0, 0.003, w(0.05));
        assert!((pi - 0.1081).abs() < 1e-3, "{pi}");
        assert_eq!(inertance(&Estimate::new(365.0, 1.0), pi, 2.0, &o), Verdict::BelowNoise);
        // 10 mm, 1 Hz: 144 N.
        let pi = peak_inertial_force_n(365.0, 0.010, w(1.0));
        assert_eq!(inertance(&Estimate::new(365.0, 1.0), pi, 2.0, &o), Verdict::Identified);
        assert_eq!(inertance(&Estimate::new(365.0, 300.0), pi, 2.0, &o), Verdict::Imprecise);
        // b w^2 / k_e at 2 Hz with k_e = 1e6: 0.0576.
        assert!((stiffness_ratio(365.0, w(2.0), 1e6) - 0.05764).abs() < 1e-4);
    }
}
