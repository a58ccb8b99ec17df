//! Held-out check: fit the rigid form R on the first cycles of the window, predict the force
//! of the remaining cycles from their displacement, and report the normalised r.m.s. error.
//!
//! An over-fitted model (or one that a transient or drift fools) predicts new cycles worse
//! than it fits its own; comparing `holdout_nrmse` with `nrmse` shows it. The linear model
//! is used (not the output-error one) because it is cheap and its prediction needs no
//! simulation; on the held-out part it is tested on the same footing for every take (VF takes
//! too: their rigid form is the effective inertance of the cycle).
//!
//! The fit is least squares in time over the fit part's samples, with the window's
//! band-limited velocity and acceleration as regressors: they are derived from the measured
//! displacement only (never from the held-out force), so the test part stays unseen. The fit
//! part's own spectrum is not needed, which spares the two half-window transforms per signal
//! that a harmonic fit of each part would cost (11 % of the thesis campaign's fit time).

use nalgebra::{Matrix4, Vector4};

use super::Prepared;
use super::linear::sign;

/// Normalised r.m.s. error of the held-out cycles: the second half (rounded down) of the
/// window's cycles, predicted by the rigid form fitted on the first. `None` for fewer than two
/// cycles, or where the fit part does not determine the four coefficients.
pub fn holdout_nrmse(prep: &Prepared) -> Option<f64> {
    let w = prep.window;
    let n = w.n_cycles;
    if n < 2 {
        return None;
    }
    let n_fit = n.div_ceil(2);
    let per = (w.len as f64 - prep.mismatch) / n as f64;
    let cut = (n_fit as f64 * per).round() as usize;
    if cut == 0 || cut >= w.len {
        return None;
    }
    let acc = prep.acceleration();
    let vel = &prep.velocity_m_s;
    let row = |i: usize| Vector4::new(acc[i], vel[i], sign(vel[i]), 1.0);
    // Columns scaled to unit r.m.s. over the fit part: the normal matrix is then well
    // conditioned (the four regressors of a periodic motion are nearly orthogonal).
    let mut scale = Vector4::zeros();
    for i in 0..cut {
        scale += row(i).map(|x| x * x);
    }
    let scale = scale.map(|s| if s > 0.0 { (cut as f64 / s).sqrt() } else { 0.0 });
    // The normal matrix's upper triangle, mirrored after (`r_i r_j` is `r_j r_i`, bit for bit:
    // the full outer product's sums).
    let (mut ata, mut aty) = (Matrix4::zeros(), Vector4::zeros());
    for i in 0..cut {
        let r = row(i).component_mul(&scale);
        for a in 0..4 {
            for b in a..4 {
                ata[(a, b)] += r[a] * r[b];
            }
        }
        aty += r * prep.force_n[i];
    }
    ata.fill_lower_triangle_with_upper_triangle();
    let theta = ata.cholesky()?.solve(&aty).component_mul(&scale);
    let test = &prep.force_n[cut..];
    let mean = test.iter().sum::<f64>() / test.len() as f64;
    let ss_tot: f64 = test.iter().map(|v| (v - mean).powi(2)).sum();
    let ss_res: f64 = test.iter().enumerate().map(|(j, v)| (v - row(cut + j).dot(&theta)).powi(2)).sum();
    (ss_tot > 0.0).then(|| (ss_res / ss_tot).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::spectral::CycleWindow;
    use std::f64::consts::PI;

    const FS: f64 = 2048.0;
    const FREQ: f64 = 2.0;
    const AMP: f64 = 0.008;

    /// An 8 mm / 2 Hz take of eight cycles of the rigid form (b 365 kg, f 40 N) with uniform
    /// noise of 2 N peak to peak, and the damping `c_second` over the last four cycles
    /// (`c_first` before); with its force's standard deviation.
    fn take(c_first: f64, c_second: f64) -> (Prepared, f64) {
        let n_cycles = 8;
        let len = (n_cycles as f64 * FS / FREQ) as usize;
        let w = CycleWindow { len, n_cycles, dt_s: 1.0 / FS };
        let om = 2.0 * PI * FREQ;
        let mut state = 3u64;
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        // Phase offset 0.3 rad: no reversal falls exactly on a sample (where the sign of a
        // velocity of 1e-17 m/s would decide a friction jump of 80 N).
        let s: Vec<f64> = (0..len).map(|n| AMP * (om * n as f64 / FS + 0.3).sin()).collect();
        let force: Vec<f64> = (0..len)
            .map(|n| {
                let t = n as f64 / FS + 0.3 / om;
                let v = AMP * om * (om * t).cos();
                let a = -AMP * om * om * (om * t).sin();
                let c = if n < len / 2 { c_first } else { c_second };
                365.0 * a + c * v + 40.0 * sign(v) + 2.0 * noise()
            })
            .collect();
        let m = force.iter().sum::<f64>() / len as f64;
        let std_f = (force.iter().map(|x| (x - m).powi(2)).sum::<f64>() / len as f64).sqrt();
        (Prepared::new(w, 0, s, force, 0.0, 200.0), std_f)
    }

    #[test]
    fn a_right_model_predicts_held_out_cycles_to_the_noise() {
        let (prep, std_f) = take(2000.0, 2000.0);
        let e = holdout_nrmse(&prep).unwrap();
        // noise r.m.s. = 2/sqrt(12) = 0.577 N
        let floor = 0.577 / std_f;
        assert!(e < 1.3 * floor && e > 0.8 * floor, "{e} vs noise floor {floor}");
    }

    #[test]
    fn damping_that_drifts_after_the_fit_cycles_shows_in_the_held_out_error() {
        // Fitted on the first four cycles (c 2000), the last four (c 2500) are predicted with
        // the velocity force 500 v short: r.m.s. 500 A w / sqrt(2) = 17.8 N, with the noise's
        // 0.58 N in quadrature, over the standard deviation of the held-out force.
        let (prep, _) = take(2000.0, 2500.0);
        let e = holdout_nrmse(&prep).unwrap();
        let held_out = &prep.force_n[prep.window.len / 2..];
        let m = held_out.iter().sum::<f64>() / held_out.len() as f64;
        let std_f = (held_out.iter().map(|x| (x - m).powi(2)).sum::<f64>() / held_out.len() as f64).sqrt();
        let missing = 500.0 * AMP * 2.0 * PI * FREQ / 2f64.sqrt();
        let expected = (missing * missing + 0.577f64.powi(2)).sqrt() / std_f;
        assert!((e / expected - 1.0).abs() < 0.02, "{e} vs {expected}");
    }
}
