//! Held-out check: fit the take's linear model (rigid form R, or `b(omega)` for VF) on the
//! first cycles of the window, predict the force of the remaining cycles from their
//! measured displacement, and report the normalised r.m.s. prediction error.
//!
//! An over-fitted model (or one that a transient or drift fools) predicts new cycles worse
//! than it fits its own; comparing `holdout_nrmse` with `nrmse` shows it. The linear model
//! is used (not the output-error one) because it is cheap and its prediction needs no
//! simulation; on the held-out part it is tested on the same footing for every take.

use super::spectral::CycleWindow;
use super::{FitOptions, Prepared, vf};
use crate::rig::RigConstants;
use crate::runname::{Config, RunName};

/// Split a prepared window after its first `n_fit` cycles into two prepared windows.
fn split(prep: &Prepared, n_fit: usize, cutoff_hz: f64) -> Option<(Prepared, Prepared)> {
    let w = prep.window;
    let per = w.len as f64 / w.n_cycles as f64;
    let cut = (n_fit as f64 * per).round() as usize;
    if n_fit == 0 || n_fit >= w.n_cycles {
        return None;
    }
    let rest_len = w.len - cut;
    let w1 = CycleWindow { len: cut, n_cycles: n_fit, dt_s: w.dt_s };
    let w2 = CycleWindow { len: rest_len, n_cycles: w.n_cycles - n_fit, dt_s: w.dt_s };
    let m1 = cut as f64 - n_fit as f64 * per_exact(prep);
    let m2 = prep.mismatch - m1;
    let a =
        Prepared::new(w1, prep.start, prep.displacement_m[..cut].to_vec(), prep.force_n[..cut].to_vec(), m1, cutoff_hz);
    let b = Prepared::new(
        w2,
        prep.start + cut,
        prep.displacement_m[cut..].to_vec(),
        prep.force_n[cut..].to_vec(),
        m2,
        cutoff_hz,
    );
    let (mut a, mut b) = (a, b);
    a.excluded = prep.excluded.clone();
    b.excluded = prep.excluded.clone();
    Some((a, b))
}

/// Exact cycle length of a prepared window, samples.
fn per_exact(prep: &Prepared) -> f64 {
    (prep.window.len as f64 - prep.mismatch) / prep.window.n_cycles as f64
}

/// Normalised r.m.s. error of the held-out cycles (`None` for fewer than two cycles).
pub fn holdout_nrmse(prep: &Prepared, run: &RunName, rig: &RigConstants, opts: &FitOptions) -> Option<f64> {
    let n = prep.window.n_cycles;
    if n < 2 {
        return None;
    }
    let n_fit = n.div_ceil(2);
    let (fit_part, test_part) = split(prep, n_fit, opts.cutoff_hz)?;
    let theta = if run.config == Config::VF {
        // b(omega) nodes scale with the take's top speed: predict the held-out cycles through
        // the rigid equivalent (effective b) of the fit part.
        let v = vf::fit_vf(&fit_part, rig, opts).ok()??;
        vec![v.b_effective.value, v.c.value, v.f.value, v.f0.value]
    } else {
        super::linear::fit_rigid_prepared(&fit_part).ok()?.solution.theta
    };
    let predicted = test_part.rigid_force(&theta);
    let (nrmse, _) = test_part.goodness(&predicted);
    Some(nrmse)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::linear::sign;
    use crate::runname::Wave;
    use std::f64::consts::PI;

    #[test]
    fn a_right_model_predicts_held_out_cycles_to_the_noise() {
        let fs = 2048.0;
        let freq = 2.0;
        let n_cycles = 8;
        let len = (n_cycles as f64 * fs / freq) as usize;
        let w = CycleWindow { len, n_cycles, dt_s: 1.0 / fs };
        let om = 2.0 * PI * freq;
        let mut state = 3u64;
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        // Phase offset 0.3 rad: no reversal falls exactly on a sample (where the sign of a
        // velocity of 1e-17 m/s would decide a friction jump of 80 N).
        let s: Vec<f64> = (0..len).map(|n| 0.008 * (om * n as f64 / fs + 0.3).sin()).collect();
        let force: Vec<f64> = (0..len)
            .map(|n| {
                let t = n as f64 / fs + 0.3 / om;
                let v = 0.008 * om * (om * t).cos();
                let a = -0.008 * om * om * (om * t).sin();
                365.0 * a + 2000.0 * v + 40.0 * sign(v) + 2.0 * noise()
            })
            .collect();
        let std_f = {
            let m = force.iter().sum::<f64>() / len as f64;
            (force.iter().map(|x| (x - m).powi(2)).sum::<f64>() / len as f64).sqrt()
        };
        let prep = Prepared::new(w, 0, s, force, 0.0, 200.0);
        let run = RunName { config: Config::CF, wave: Wave::Sin, amplitude_mm: 8.0, frequency_hz: 2.0 };
        let e = holdout_nrmse(&prep, &run, &RigConstants::default(), &FitOptions::default()).unwrap();
        // noise r.m.s. = 2/sqrt(12) = 0.577 N
        let floor = 0.577 / std_f;
        assert!(e < 1.3 * floor && e > 0.8 * floor, "{e} vs noise floor {floor}");
    }
}
