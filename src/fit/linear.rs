//! The rigid form R of model.md, `F = b S'' + c S' + f sgn(S') + F0`, by weighted linear
//! least squares on the harmonics of a whole-cycle window (the start for the nonlinear fit).
//!
//! The equation is linear, so it holds harmonic by harmonic: `F_k = b (i w_k)^2 S_k +
//! c (i w_k) S_k + f Sgn_k + F0 M [k = 0]`, where `Sgn_k` is the harmonic of `sgn(S')`
//! computed in the time domain from the noise-free periodic velocity. Each harmonic is
//! weighted by the force noise measured around it (see `spectral::noise_power`).

use nalgebra::{DMatrix, DVector};
use rustfft::num_complex::Complex64;

use super::FitError;
use super::spectral::{CycleWindow, differentiate};
use super::uncertainty::{Covariance, RowNoise, Whitening, covariance, harmonic_covariance};

/// A linear least-squares problem on harmonics `0..=K`: target, regressor columns, noise.
#[derive(Debug, Clone)]
pub struct HarmonicProblem {
    pub target: Vec<Complex64>,
    pub columns: Vec<Vec<Complex64>>,
    /// Noise power `E|X_k|^2` at each harmonic; `None` when unknown (then unit weights and
    /// the residual variance is estimated from the fit).
    pub noise: Option<Vec<f64>>,
}

/// Solution of a [`HarmonicProblem`].
#[derive(Debug, Clone)]
pub struct HarmonicSolution {
    pub theta: Vec<f64>,
    pub cov: Covariance,
    /// Model harmonics `sum_p theta_p X_p,k`.
    pub predicted: Vec<Complex64>,
}

/// Whitening factor of harmonic `k`: real and imaginary parts of a bin carry half its noise
/// power each, the (real) DC bin all of it.
pub fn row_weight(noise: Option<&[f64]>, k: usize) -> f64 {
    match noise {
        Some(p) => {
            if k == 0 {
                (1.0 / p[0]).sqrt()
            } else {
                (2.0 / p[k]).sqrt()
            }
        }
        None => 1.0,
    }
}

/// Real residual rows of complex harmonic equations: DC real part, then (re, im) for k >= 1.
pub fn stack_rows(values: &[Complex64], noise: Option<&[f64]>) -> Vec<f64> {
    let mut out = Vec::with_capacity(2 * values.len());
    for (k, v) in values.iter().enumerate() {
        let w = row_weight(noise, k);
        out.push(v.re * w);
        if k > 0 {
            out.push(v.im * w);
        }
    }
    out
}

/// Harmonic of each row of [`stack_rows`] for harmonics `0..n`.
pub fn row_harmonics(n: usize) -> Vec<usize> {
    (0..n).flat_map(|k| std::iter::repeat_n(k, if k == 0 { 1 } else { 2 })).collect()
}

/// Coefficients of a weighted least-squares solve, with its design matrix and target.
pub type Weighted = (Vec<f64>, DMatrix<f64>, DVector<f64>);

impl HarmonicProblem {
    pub fn solve(&self) -> Result<HarmonicSolution, FitError> {
        let (theta, a, y) = self.estimate()?;
        let noise = self.noise.as_deref();
        let m = y.len();
        let r = &y - &a * DVector::from_vec(theta.clone());
        // Rows whitened by the measured noise (force plus displacement through the rigid
        // form's stiffness, exact for a model linear in S): unit variance each, and the model
        // error measured band by band (`uncertainty::harmonic_covariance`).
        let cov = match noise {
            Some(_) => {
                let rows = row_harmonics(self.target.len());
                let global = covariance(&a, &r, Whitening::MeasuredNoise, 1.0)?;
                harmonic_covariance(&a, &r, &RowNoise { output_var: &vec![1.0; m], harmonic: &rows, draws: &[] })?
                    .at_least(&global)
            }
            None => covariance(&a, &r, Whitening::Unknown, 1.0)?,
        };
        let predicted = (0..self.target.len())
            .map(|k| self.columns.iter().zip(&theta).map(|(col, t)| col[k] * *t).sum::<Complex64>())
            .collect();
        Ok(HarmonicSolution { theta, cov, predicted })
    }

    /// The least-squares coefficients alone (no covariance), with the weighted design matrix and
    /// target they solve.
    pub fn estimate(&self) -> Result<Weighted, FitError> {
        let p = self.columns.len();
        let noise = self.noise.as_deref();
        let y = DVector::from_vec(stack_rows(&self.target, noise));
        let cols: Vec<Vec<f64>> = self.columns.iter().map(|c| stack_rows(c, noise)).collect();
        let m = y.len();
        let a = DMatrix::from_fn(m, p, |r, c| cols[c][r]);
        // Column-equilibrated SVD solve: the regressors differ by many orders of magnitude.
        let norms: Vec<f64> = (0..p).map(|c| a.column(c).norm().max(f64::MIN_POSITIVE)).collect();
        let mut an = a.clone();
        for (c, n) in norms.iter().enumerate() {
            an.column_mut(c).scale_mut(1.0 / n);
        }
        let svd = an.svd(true, true);
        let sol = svd.solve(&y, 1e-12 * svd.singular_values.max()).map_err(|e| FitError::Singular(e.to_string()))?;
        let theta: Vec<f64> = (0..p).map(|c| sol[c] / norms[c]).collect();
        Ok((theta, a, y))
    }
}

/// Harmonic regressors of the rigid form for a window: columns for `b, c, f, F0`.
pub fn rigid_columns(w: &CycleWindow, s_harm: &[Complex64], velocity: &[f64]) -> Vec<Vec<Complex64>> {
    let k_max = s_harm.len() - 1;
    let accel = differentiate(w, s_harm, 2);
    let vel = differentiate(w, s_harm, 1);
    let sgn: Vec<f64> = velocity.iter().map(|v| sign(*v)).collect();
    let sgn_h = w.harmonics_of(&sgn, k_max);
    let mut dc = vec![Complex64::new(0.0, 0.0); k_max + 1];
    dc[0] = Complex64::new(w.len as f64, 0.0);
    vec![accel, vel, sgn_h, dc]
}

/// `sgn` with `sgn(0) = 0`.
pub fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Result of the rigid fit: `theta = [b, c, f, F0]` with covariance.
#[derive(Debug, Clone)]
pub struct RigidFit {
    pub solution: HarmonicSolution,
}

impl RigidFit {
    pub fn b(&self) -> f64 {
        self.solution.theta[0]
    }
    pub fn c(&self) -> f64 {
        self.solution.theta[1]
    }
    pub fn f(&self) -> f64 {
        self.solution.theta[2]
    }
    pub fn f0(&self) -> f64 {
        self.solution.theta[3]
    }
}

/// Fit the rigid form to harmonics of displacement and force of one window.
pub fn fit_rigid(
    w: &CycleWindow,
    s_harm: &[Complex64],
    velocity: &[f64],
    f_harm: &[Complex64],
    noise: Option<Vec<f64>>,
) -> Result<RigidFit, FitError> {
    let problem = HarmonicProblem { target: f_harm.to_vec(), columns: rigid_columns(w, s_harm, velocity), noise };
    Ok(RigidFit { solution: problem.solve()? })
}

/// `|b (i w)^2 + c (i w)|^2`, the squared dynamic stiffness of the rigid form.
pub fn rigid_stiffness2(b: f64, c: f64, omega: f64) -> f64 {
    (b * omega * omega).powi(2) + (c * omega).powi(2)
}

/// Rigid fit of a prepared window, weighting each harmonic by its effective noise (force
/// noise plus displacement noise through the fitted dynamic stiffness), iterated from the
/// force-noise-only weights until the weights settle.
pub fn fit_rigid_prepared(prep: &super::Prepared) -> Result<RigidFit, FitError> {
    // Start from weights for a generously large device (1e4 kg, 1e5 N s/m): the first fit
    // then leans on the low harmonics, where the displacement noise is negligible, and is
    // nearly unbiased; starting from the force noise alone can lock onto b ~ 0 (the diluted
    // fit and its own weights agree with each other).
    // The regressors do not depend on the weights: one set for every reweighting.
    let columns = rigid_columns(&prep.window, &prep.s_harm, &prep.velocity_m_s);
    let problem =
        |noise: Option<Vec<f64>>| HarmonicProblem { target: prep.f_harm.clone(), columns: columns.clone(), noise };
    // The reweighting needs the coefficients only; the covariance is that of the last weights.
    let mut noise = prep.effective_noise(|w| rigid_stiffness2(1e4, 1e5, w));
    let mut theta = problem(noise.clone()).estimate()?.0;
    for _ in 0..6 {
        let (b, c) = (theta[0], theta[1]);
        noise = prep.effective_noise(|w| rigid_stiffness2(b, c, w));
        let next = problem(noise.clone()).estimate()?.0;
        let settled = (next[0] - b).abs() <= 1e-4 * b.abs().max(1e-9);
        theta = next;
        if settled {
            break;
        }
    }
    Ok(RigidFit { solution: problem(noise).solve()? })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::spectral::{forward_half, noise_power};
    use std::f64::consts::PI;

    /// Gaussian-ish deterministic noise (sum of 12 uniforms).
    pub(crate) fn noise_source(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            let mut s = 0.0;
            for _ in 0..12 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        }
    }

    #[test]
    fn rigid_fit_recovers_closed_form_parameters_with_honest_errors() {
        // F = b S'' + c S' + f sgn(S') + F0 + noise, for S = A sin(w t), evaluated exactly.
        let (b, c, f, f0) = (412.0, 2300.0, 85.0, -12.0);
        let fs = 2048.0;
        let freq = 1.3;
        let amp = 0.01;
        let n_cycles = 6;
        let len = (n_cycles as f64 * fs / freq).round() as usize;
        let w = CycleWindow { len, n_cycles, dt_s: 1.0 / fs };
        let om = 2.0 * PI * w.fundamental_hz();
        let mut hits = 0;
        let trials = 40;
        for seed in 0..trials {
            let mut g = noise_source(seed + 1);
            let s: Vec<f64> = (0..len).map(|n| amp * (om * n as f64 / fs).sin()).collect();
            let force: Vec<f64> = (0..len)
                .map(|n| {
                    let t = n as f64 / fs;
                    let v = amp * om * (om * t).cos();
                    let a = -amp * om * om * (om * t).sin();
                    b * a + c * v + f * sign(v) + f0 + 5.0 * g()
                })
                .collect();
            let k_max = w.harmonic_limit(300.0);
            let sh = w.harmonics(&forward_half(&s), k_max);
            let vel = w.derivative(&s, k_max, 1);
            let fspec = forward_half(&force);
            let fh = w.harmonics(&fspec, k_max);
            let noise = noise_power(&w, &fspec, k_max);
            let fit = fit_rigid(&w, &sh, &vel, &fh, noise).unwrap();
            assert!((fit.b() / b - 1.0).abs() < 0.01, "b {}", fit.b());
            assert!((fit.c() / c - 1.0).abs() < 0.01, "c {}", fit.c());
            assert!((fit.f() / f - 1.0).abs() < 0.02, "f {}", fit.f());
            assert!((fit.f0() - f0).abs() < 0.5, "F0 {}", fit.f0());
            let se_b = fit.solution.cov.se(0);
            if (fit.b() - b).abs() <= 1.96 * se_b {
                hits += 1;
            }
        }
        // 95 % intervals: at least 32 of 40 cover (binomial 5th percentile is 35).
        assert!(hits >= 32, "coverage {hits}/{trials}");
    }
}
