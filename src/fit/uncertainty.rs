//! Standard errors and 95 % intervals of least-squares estimates: covariance from the whitened
//! Jacobian at the optimum with every measured source of variance, and the chi-square tail used
//! by the consistency checks.
//!
//! Where the variance of the fit comes from (measured on the thesis campaign, whose truth is
//! known; the numbers are in the session report):
//! - Force noise, measured in the non-harmonic bins around each harmonic (`spectral`). Distinct
//!   DFT bins of stationary noise are uncorrelated, so harmonic rows whitened by it are
//!   independent: the measured-minus-noise-free harmonics of synthetic takes have 0.65-1.05 of
//!   the predicted variance, and the per-cycle scatter of the noise-free force at the harmonic
//!   bins (cycle-to-cycle variability the noise between harmonics could not see) is 1e-6..0.3
//!   of the noise: not a source there.
//! - Displacement noise, through the model. For the rigid form it is `|Z|^2` times the
//!   displacement noise, part of the whitening. Through the simulation of the output-error fit
//!   (stick-slip, impacts) it is up to 20x that at 0.2-0.5 Hz: measured by rerunning the
//!   simulation with drawn displacement noise ([`harmonic_covariance`]), in the same draws as the
//!   simulation's jitter under small parameter moves ([`simulated_fit_covariance`]).
//! - Model error: the residual beyond what the noise leaves, measured band by band (the misfit
//!   sits at the impacts and reversals, where the inertance gets its information; one global
//!   chi-square factor dilutes it), and, for the output-error fit, the shifts from releasing the
//!   assumed friction split and from a longer simulation pre-roll ([`add_systematic_shifts`]).
//! - The Jacobian of a simulated fit by central secants wider than the simulation's event
//!   jitter ([`central_jacobian`]).
//!
//! Fits in the time domain (`encoder`): residuals of neighbouring samples are strongly
//! correlated (quantisation steps, unmodelled dynamics). There the covariance is scaled by the
//! integrated autocorrelation time `tau = 1 + 2 sum_k w_k rho_k` (Bartlett weights, the
//! Newey-West long-run variance for a location-like parameter), i.e. by `n / n_eff`.

use nalgebra::{DMatrix, DVector};
use rustfft::num_complex::Complex64;

use super::FitError;

/// Two-sided 95 % normal quantile.
pub const Z95: f64 = 1.959_963_984_540_054;

/// A parameter estimate with its standard error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub se: f64,
}

impl Estimate {
    pub fn new(value: f64, se: f64) -> Estimate {
        Estimate { value, se }
    }
    /// Lower end of the 95 % interval.
    pub fn lo95(&self) -> f64 {
        self.value - Z95 * self.se
    }
    /// Upper end of the 95 % interval.
    pub fn hi95(&self) -> f64 {
        self.value + Z95 * self.se
    }
    /// Standard error relative to the value (infinite for a zero value).
    pub fn rel_se(&self) -> f64 {
        if self.value == 0.0 { f64::INFINITY } else { (self.se / self.value).abs() }
    }
    /// Scale value and error by a constant (unit conversions).
    pub fn scaled(&self, k: f64) -> Estimate {
        Estimate { value: self.value * k, se: self.se * k.abs() }
    }
}

/// Covariance of a least-squares solution.
#[derive(Debug, Clone, PartialEq)]
pub struct Covariance {
    /// Parameter covariance, already multiplied by `scale`.
    pub matrix: DMatrix<f64>,
    /// Sum of squared (whitened) residuals.
    pub chi2: f64,
    /// Residual degrees of freedom.
    pub dof: usize,
    /// Factor applied to `(J^T J)^-1` by [`covariance`]: `max(1, chi2/dof)` when residuals are
    /// whitened by a measured noise, `chi2/dof` otherwise, times any autocorrelation factor.
    /// From [`harmonic_covariance`]: the global `max(1, chi2 / E chi2)`, for diagnostics only
    /// (the factors applied are per band).
    pub scale: f64,
}

impl Covariance {
    /// This covariance with each parameter's variance raised to at least `other`'s, the
    /// correlations kept (`D^1/2 C D^1/2`, `D = diag(max(1, other_ii / C_ii))`). Used to combine
    /// the band-by-band model-error factors with the global chi-square factor: the misfit of a
    /// wrong model is coherent across harmonics, and a parameter informed by the clean bands
    /// is still biased by it (on the thesis campaign, band factors alone left the k_e intervals
    /// of the 2 Hz takes covering 7 of 12, the global factor 10 of 12).
    pub fn at_least(mut self, other: &Covariance) -> Covariance {
        let p = self.matrix.nrows();
        let d: Vec<f64> = (0..p)
            .map(|i| {
                let (own, theirs) = (self.matrix[(i, i)], other.matrix[(i, i)]);
                if own > 0.0 && own.is_finite() && theirs.is_finite() { (theirs / own).max(1.0).sqrt() } else { 1.0 }
            })
            .collect();
        for a in 0..p {
            for b in 0..p {
                self.matrix[(a, b)] *= d[a] * d[b];
            }
        }
        self.scale = self.scale.max(other.scale);
        self
    }

    /// Standard error of parameter `i`; infinite when its variance is not a finite number (a
    /// degenerate or non-finite Jacobian: the parameter is not determined).
    pub fn se(&self, i: usize) -> f64 {
        let v = self.matrix[(i, i)];
        if v.is_finite() { v.max(0.0).sqrt() } else { f64::INFINITY }
    }
}

/// Standard error of a function of the parameters by the delta method: `sqrt(g^T C g)` for its
/// gradient `grad` and the parameters' covariance `cov(a, b)`. A parameter the function does not
/// depend on (a zero gradient entry) adds nothing, whatever its variance: the speeds of VMI
/// sliders that never leave the inner stop have an infinite one (a zero Jacobian column, see
/// [`normal_inverse`]), and `0 * inf` had made the whole variance NaN, which `f64::max` turned
/// into a standard error of zero (thesis campaigns, seeds 1-6: 3 VF takes reported `b_se` 0). A
/// variance that is still not a number is an undetermined direction the function depends on:
/// infinite.
pub fn propagated_se(grad: &[f64], cov: impl Fn(usize, usize) -> f64) -> f64 {
    let mut var = 0.0;
    for (a, &ga) in grad.iter().enumerate().filter(|(_, g)| **g != 0.0) {
        for (b, &gb) in grad.iter().enumerate().filter(|(_, g)| **g != 0.0) {
            var += ga * gb * cov(a, b);
        }
    }
    if var.is_nan() { f64::INFINITY } else { var.max(0.0).sqrt() }
}

/// How the residuals were scaled before the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Whitening {
    /// Residuals divided by a measured noise level: `chi2/dof ~ 1` for a right model.
    MeasuredNoise,
    /// Residuals in physical units: the noise level is estimated from them.
    Unknown,
}

/// `(J^T J)^-1` by SVD with column equilibration (parameters of wildly different units).
/// Rank-deficient directions give (near) infinite variance.
pub fn normal_inverse(j: &DMatrix<f64>) -> Result<DMatrix<f64>, FitError> {
    let p = j.ncols();
    let norms: Vec<f64> = (0..p).map(|c| j.column(c).norm().max(f64::MIN_POSITIVE)).collect();
    let mut js = j.clone();
    for (c, n) in norms.iter().enumerate() {
        js.column_mut(c).scale_mut(1.0 / n);
    }
    let svd = js.svd(false, true);
    let v_t = svd.v_t.as_ref().ok_or_else(|| FitError::Singular("SVD failed".into()))?;
    let smax = svd.singular_values.max();
    let mut inv = DMatrix::<f64>::zeros(p, p);
    for (i, &s) in svd.singular_values.iter().enumerate() {
        let w = if s > 1e-12 * smax { 1.0 / (s * s) } else { 1e300 };
        let v = v_t.row(i).transpose();
        inv += &v * v.transpose() * w;
    }
    for a in 0..p {
        for b in 0..p {
            inv[(a, b)] /= norms[a] * norms[b];
        }
    }
    Ok(inv)
}

/// `(J^T J)^-1` and the scaled covariance (see [`Covariance::scale`]).
pub fn covariance(
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    whitening: Whitening,
    extra_scale: f64,
) -> Result<Covariance, FitError> {
    let (m, p) = j.shape();
    if m <= p {
        return Err(FitError::Singular(format!("{m} residuals for {p} parameters")));
    }
    let inv = normal_inverse(j)?;
    let chi2 = r.norm_squared();
    let dof = m - p;
    let red = chi2 / dof as f64;
    let base = match whitening {
        Whitening::MeasuredNoise => red.max(1.0),
        Whitening::Unknown => red,
    };
    let scale = base * extra_scale.max(1.0);
    Ok(Covariance { matrix: inv * scale, chi2, dof, scale })
}

/// Harmonics pooled into one band when the residual is compared with the noise (the same
/// pooling as the noise estimate itself, `spectral::noise_power`: 24 bins, 48 real degrees of
/// freedom, so that a band's ratio is known to ~20 %).
pub const MODEL_ERROR_BAND: usize = 24;

/// Draws of the displacement noise propagated through a simulated model (`harmonic_covariance`):
/// 32 draws estimate that variance to 25 % (its standard error to 12 %).
pub const DISPLACEMENT_DRAWS: usize = 32;

/// What a harmonic-domain least-squares fit knows about the noise in its whitened residual rows.
#[derive(Debug, Clone, Copy)]
pub struct RowNoise<'a> {
    /// Variance of each row due to the output (force) noise, in whitened units (1 when the rows
    /// are whitened by exactly that noise).
    pub output_var: &'a [f64],
    /// Harmonic of each row; the rows of one harmonic are consecutive, harmonics ascending.
    pub harmonic: &'a [usize],
    /// Independent variance components measured by draws, each a set of changes of the
    /// residual vector (averaged within its set): the model driven by the measured input plus a
    /// draw of the input's own noise, and the simulation's jitter (independent components may
    /// share one set, each draw the sum of one of each). Empty when the input noise is already
    /// in `output_var` and the model is smooth.
    pub draws: &'a [&'a [DVector<f64>]],
}

/// Covariance of a weighted least-squares fit in the harmonic domain: output noise, input noise
/// carried through the model, and model error where the residual shows it.
///
/// Input noise (errors in variables). A model driven by the measured displacement turns the
/// displacement noise into force errors. Where the model is linear in `S` (the rigid form) that
/// is `|Z(i w_k)|^2` times the displacement noise and is part of the row whitening
/// ([`super::Prepared::effective_noise`]). Through the simulation it is not: while the motor
/// sticks the force follows `k_e S` itself, and the impacts move with `S`; measured on the
/// thesis campaign, this term is up to 20x the linear estimate at 0.2-0.5 Hz. So it is measured:
/// `input_draws` are the residual changes for draws `dS_m` of the measured displacement noise,
/// and with `A = (J^T J)^-1 J^T` the covariance is
///
/// `Cov = A diag(s_i v_i) A^T + 1/M sum_m (A S^1/2 u_m)(A S^1/2 u_m)^T`.
///
/// Model error. The residual the noise alone would leave, `E r_i^2 = [(I - H) Sigma (I - H)]_ii`,
/// is compared with the actual residual band by band ([`MODEL_ERROR_BAND`] harmonics around each
/// harmonic): a band where the residual exceeds it carries model error, and its rows get the
/// factor `s_i = max(1, sum r^2 / sum E r^2)` (a measured variance, never a shrink below the
/// noise). A single global chi-square factor is not enough because the misfit is concentrated:
/// at the backlash impacts and friction reversals, where the inertance and friction get their
/// information, while most harmonics fit to the noise (the global factor dilutes it there).
/// With a right model every `s_i` is ~1 (the max of 48-dof ratios costs ~3 % of SE).
///
/// `Covariance::scale` holds the global ratio `max(1, chi2 / E chi2)` for diagnostics.
pub fn harmonic_covariance(j: &DMatrix<f64>, r: &DVector<f64>, noise: &RowNoise) -> Result<Covariance, FitError> {
    let (m, p) = j.shape();
    if m <= p {
        return Err(FitError::Singular(format!("{m} residuals for {p} parameters")));
    }
    let v = noise.output_var;
    assert!(
        v.len() == m && noise.harmonic.len() == m && noise.draws.iter().all(|set| set.iter().all(|u| u.len() == m)),
        "rows"
    );
    let inv = normal_inverse(j)?;
    let a = &inv * j.transpose(); // p x m
    // Expected squared residual of each row: output part v_i (1 - 2 h_ii) + J_i C J_i^T with
    // C = inv (J^T diag(v) J) inv, plus the input draws after the fit, (I - H) u_m.
    let mut b = DMatrix::<f64>::zeros(p, p);
    for (ji, &vi) in j.row_iter().zip(v) {
        b += ji.transpose() * ji * vi;
    }
    let c = &inv * b * &inv;
    // Each draw with its set's weight 1/M, and after the fit, (I - H) u.
    let weighted: Vec<(f64, &DVector<f64>)> =
        noise.draws.iter().flat_map(|set| set.iter().map(move |u| (1.0 / set.len() as f64, u))).collect();
    let after: Vec<(f64, DVector<f64>)> = weighted.iter().map(|(w, u)| (*w, *u - j * (&a * *u))).collect();
    let expected: Vec<f64> = (0..m)
        .map(|i| {
            let ji = j.row(i);
            let h: f64 = ji.iter().zip(a.column(i).iter()).map(|(x, y)| x * y).sum();
            let out = v[i] * (1.0 - 2.0 * h) + (ji * &c * ji.transpose())[(0, 0)];
            out.max(0.0) + after.iter().map(|(w, u)| w * u[i] * u[i]).sum::<f64>()
        })
        .collect();
    // Per harmonic: observed and expected residual power; then band ratios.
    let mut groups: Vec<(usize, f64, f64)> = Vec::new(); // (first row, observed, expected)
    let mut group_of = vec![0usize; m];
    for i in 0..m {
        if i == 0 || noise.harmonic[i] != noise.harmonic[i - 1] {
            groups.push((i, 0.0, 0.0));
        }
        let g = groups.len() - 1;
        group_of[i] = g;
        groups[g].1 += r[i] * r[i];
        groups[g].2 += expected[i];
    }
    let n = groups.len();
    let width = MODEL_ERROR_BAND.min(n);
    let band_factor: Vec<f64> = (0..n)
        .map(|g| {
            let lo = g.saturating_sub(width / 2).min(n - width);
            let (obs, exp) = groups[lo..lo + width].iter().fold((0.0, 0.0), |(o, e), x| (o + x.1, e + x.2));
            if exp > 0.0 { (obs / exp).max(1.0) } else { 1.0 }
        })
        .collect();
    let s: Vec<f64> = (0..m).map(|i| band_factor[group_of[i]]).collect();
    let mut cov = DMatrix::<f64>::zeros(p, p);
    for (i, col) in a.column_iter().enumerate() {
        cov += col * col.transpose() * (v[i] * s[i]);
    }
    for (w, u) in &weighted {
        let scaled = DVector::from_iterator(m, u.iter().zip(&s).map(|(x, f)| x * f.sqrt()));
        let d = &a * scaled;
        cov += &d * d.transpose() * *w;
    }
    let chi2 = r.norm_squared();
    let total: f64 = expected.iter().sum();
    let scale = if total > 0.0 { (chi2 / total).max(1.0) } else { 1.0 };
    Ok(Covariance { matrix: cov, chi2, dof: m - p, scale })
}

/// The residuals at `q` and their Jacobian in the parameters `free` of `q`, by central secants
/// of half-width `rel_step * max(|q_i|, typical_i)`. For a simulated model with events on its
/// time grid (stick-slip, impacts) the response jitters at a small scale: a secant wider than
/// the jitter measures the response's trend, a narrow forward difference partly the jitter (see
/// `output_error`).
/// `residuals_many` evaluates a batch of parameter vectors: `q` and its `2 free.len()` moves at
/// once (a simulated fit's `q` then runs beside them rather than alone).
pub fn central_jacobian(
    residuals_many: &ResidualsMany,
    q: &[f64],
    free: &[usize],
    typical: &[f64],
    rel_step: f64,
) -> (DVector<f64>, DMatrix<f64>) {
    let steps: Vec<f64> = free.iter().map(|&i| rel_step * q[i].abs().max(typical[i])).collect();
    let mut points = Vec::with_capacity(2 * free.len() + 1);
    points.push(q.to_vec());
    for (&i, &h) in free.iter().zip(&steps) {
        let (mut up, mut down) = (q.to_vec(), q.to_vec());
        up[i] += h;
        down[i] -= h;
        points.push(up);
        points.push(down);
    }
    let mut r = residuals_many(&points);
    let moved = r.split_off(1);
    let cols: Vec<DVector<f64>> = steps
        .iter()
        .enumerate()
        .map(|(c, &h)| {
            let (ru, rd) = (&moved[2 * c], &moved[2 * c + 1]);
            DVector::from_iterator(ru.len(), ru.iter().zip(rd).map(|(a, b)| (a - b) / (2.0 * h)))
        })
        .collect();
    (DVector::from_vec(r.remove(0)), DMatrix::from_columns(&cols))
}

/// Residuals of a batch of parameter vectors, in order.
pub type ResidualsMany<'a> = dyn Fn(&[Vec<f64>]) -> Vec<Vec<f64>> + 'a;

/// Add to `cov` the shifts of the estimate that releasing a fixed modelling choice would cause,
/// as measured systematic errors (`cov += d d^T` for each shift `d`):
/// - `nuisance`: Jacobian columns of model parameters held at an assumed value (the friction
///   split): `d` is the parameter part of the joint Gauss-Newton step in `(theta, nuisance)`
///   from the optimum. With a right assumption `E d d^T` is the variance the release would add
///   (so the sum is the variance with the nuisance free); with a wrong one it is the bias.
/// - `refinements`: the residual change at the optimum under a more accurate numerical setting
///   (a longer pre-roll of the simulation, a converged integration step): `d = -A u`, the
///   estimate's numerical error.
pub fn add_systematic_shifts(
    cov: &mut Covariance,
    j: &DMatrix<f64>,
    r: &DVector<f64>,
    nuisance: &[DVector<f64>],
    refinements: &[DVector<f64>],
) -> Result<(), FitError> {
    let p = j.ncols();
    if !nuisance.is_empty() {
        let mut cols: Vec<DVector<f64>> = j.column_iter().map(|c| c.into_owned()).collect();
        cols.extend(nuisance.iter().cloned());
        let jf = DMatrix::from_columns(&cols);
        let step = -(normal_inverse(&jf)? * (jf.transpose() * r));
        let d = step.rows(0, p).into_owned();
        cov.matrix += &d * d.transpose();
    }
    if !refinements.is_empty() {
        let a = normal_inverse(j)? * j.transpose();
        for u in refinements {
            let d = -(&a * u);
            cov.matrix += &d * d.transpose();
        }
    }
    Ok(())
}

/// One rerun of a simulated fit: other displacement harmonics (`None`: the measured ones), a
/// pre-roll in cycles, a friction split and a parameter vector. (`output_error` resumes reruns
/// where the simulation of the optimum ended: one with the fit's pre-roll with a shorter one, one
/// with a longer pre-roll as the continuation of that simulation to as many cycles.)
pub struct RerunCase<'a> {
    pub s_harm: Option<&'a [Complex64]>,
    pub pre_roll: usize,
    pub share: f64,
    pub q: &'a [f64],
}

/// Whitened residuals of a batch of reruns, in order.
pub type Rerun<'a> = dyn Fn(&[RerunCase]) -> Vec<Vec<f64>> + 'a;

/// A fit by simulation (`output_error`) at its optimum, as [`simulated_fit_covariance`] needs it.
pub struct SimulatedFit<'a> {
    /// Full parameter vector at the optimum, the indices fitted, and their typical magnitudes.
    pub q: &'a [f64],
    pub free: &'a [usize],
    pub typical: &'a [f64],
    /// Harmonic of each residual row.
    pub rows: &'a [usize],
    /// Noise power the rows are whitened by (per harmonic), `None` when unknown.
    pub weight_noise: Option<&'a [f64]>,
    /// Whitened residuals at a batch of parameter vectors.
    pub residuals_many: &'a ResidualsMany<'a>,
    pub rerun: &'a Rerun<'a>,
    /// Whitened residuals at a parameter vector with the integration step halved (see
    /// [`converged_step_change`]).
    pub halved_step_residuals: &'a dyn Fn(&[f64]) -> Vec<f64>,
    /// Whitened residuals at `q` simulated from rest with the fit's pre-roll (those the fit
    /// minimised): the chi-square, the nuisance step and the rerun with a longer pre-roll are
    /// taken from them. The Jacobian's runs, the noise draws and the halved step may resume from
    /// that simulation's end; they are compared with the Jacobian's residuals at `q`.
    pub from_rest: &'a [f64],
    /// Pre-roll cycles and friction split (`f_w / f`) the fit used, and whether the split is
    /// one of the fitted parameters (else it is released as a systematic shift).
    pub pre_roll: usize,
    pub friction_share: f64,
    pub share_free: bool,
    /// Highest displacement harmonic the reruns' inputs carry (the noise draws stop there).
    pub input_harmonics: usize,
    /// Seed of the draws (`FitOptions::draw_seed`; 0 the default).
    pub draw_seed: u64,
}

/// Relative half-width of the Jacobian's central secants for simulated fits: the contact and
/// stick-slip events on the time grid make the response jitter at ~1e-4 of the parameters
/// (see `output_error`); measured on the thesis campaign, forward differences at 1e-4 put the
/// standard errors off by 1.5-4x on one take in ten, central secants at 1e-3 and 1e-4 agree in
/// the median (1.00) and the response is linear over that range.
pub const SIMULATED_JACOBIAN_STEP: f64 = 1e-3;

/// Half-width of the secant in the friction split when it is released, `f_w / f`.
pub const FRICTION_SHARE_STEP: f64 = 0.02;

/// Covariance of an output-error fit: the force noise, the displacement noise propagated through
/// the simulation ([`DISPLACEMENT_DRAWS`] draws), model error band by band
/// ([`harmonic_covariance`]), and as measured systematic errors ([`add_systematic_shifts`]) the
/// shift from releasing the assumed friction split and from a longer pre-roll (twice the cycles
/// plus two: a start-up transient not yet decayed shows as a change).
///
/// Also returns the shift of the free parameters to the optimum of the model simulated with a
/// converged integration step (`-A u` for the residual change `u` from halving the step, a
/// Gauss-Newton step from the optimum: `J^T r = 0` there); the covariance carries it as well.
pub fn simulated_fit_covariance(
    prep: &super::Prepared,
    fit: &SimulatedFit,
) -> Result<(Covariance, DVector<f64>), FitError> {
    // The residuals the fit minimised, and those at `q` of the runs compared with each other.
    let (reference, j) = central_jacobian(fit.residuals_many, fit.q, fit.free, fit.typical, SIMULATED_JACOBIAN_STEP);
    let r = DVector::from_column_slice(fit.from_rest);
    let converged = converged_step_change(&(DVector::from_vec((fit.halved_step_residuals)(fit.q)) - &reference));
    let to_converged = shift_of_optimum(&j, &converged)?;
    let (Some(force_noise), Some(weights)) = (prep.f_noise.as_ref(), fit.weight_noise) else {
        return Ok((covariance(&j, &r, Whitening::Unknown, 1.0)?, to_converged));
    };
    let output_var: Vec<f64> =
        fit.rows.iter().map(|&k| if weights[k].is_finite() { force_noise[k] / weights[k] } else { 0.0 }).collect();
    let rerun =
        |cases: &[RerunCase]| -> Vec<DVector<f64>> { (fit.rerun)(cases).into_iter().map(DVector::from_vec).collect() };
    // Each draw carries both random parts at once, the residual change for a draw of the
    // displacement noise and for small random parameter moves less what the Jacobian explains:
    // the simulation's jitter, zero for a smooth model; with impacts and stick-slip on the time
    // grid the cost is rugged at that scale and the optimum lands anywhere in its ripples, as if
    // the jitter were noise in the data. The two are independent and of zero mean, so the draws'
    // mean outer product is the sum of theirs (drawn apart, they cost twice the simulations: 64
    // of a hinted fit's ~100).
    let seed = prep.window.len as u64 ^ draw_seed_mix(fit.draw_seed);
    let mut rng = crate::model::measurement::NoiseRng::new(seed ^ 0x6a17);
    let inputs = prep.displacement_noise_draws(DISPLACEMENT_DRAWS, seed, fit.input_harmonics);
    let mut moves: Vec<(Vec<f64>, DVector<f64>)> = Vec::with_capacity(inputs.len());
    for _ in &inputs {
        let mut q = fit.q.to_vec();
        let mut d = DVector::<f64>::zeros(fit.free.len());
        for (c, &i) in fit.free.iter().enumerate() {
            d[c] = SIMULATED_JACOBIAN_STEP * fit.q[i].abs().max(fit.typical[i]) * rng.normal();
            q[i] += d[c];
        }
        moves.push((q, d));
    }
    let cases: Vec<RerunCase> = inputs
        .iter()
        .zip(&moves)
        .map(|(s, (q, _))| RerunCase { s_harm: Some(s), pre_roll: fit.pre_roll, share: fit.friction_share, q })
        .collect();
    let draws: Vec<DVector<f64>> =
        rerun(&cases).into_iter().zip(&moves).map(|(rq, (_, d))| rq - &reference - &j * d).collect();
    let global = covariance(&j, &r, Whitening::MeasuredNoise, 1.0)?;
    let mut cov =
        harmonic_covariance(&j, &r, &RowNoise { output_var: &output_var, harmonic: fit.rows, draws: &[&draws] })?
            .at_least(&global);
    // The friction split, where it is held at an assumed value, as a measured systematic shift,
    // and a longer pre-roll.
    let at = |pre_roll: usize, share: f64| RerunCase { s_harm: None, pre_roll, share, q: fit.q };
    let mut cases = vec![at(2 * fit.pre_roll + 2, fit.friction_share)];
    let (lo, hi) =
        ((fit.friction_share - FRICTION_SHARE_STEP).max(0.0), (fit.friction_share + FRICTION_SHARE_STEP).min(1.0));
    if !fit.share_free {
        cases.extend([at(fit.pre_roll, hi), at(fit.pre_roll, lo)]);
    }
    let reruns = rerun(&cases);
    let longer = &reruns[0] - &r;
    let split: Vec<DVector<f64>> =
        if fit.share_free { Vec::new() } else { vec![(&reruns[1] - &reruns[2]) / (hi - lo)] };
    add_systematic_shifts(&mut cov, &j, &r, &split, &[longer, converged])?;
    Ok((cov, to_converged))
}

/// The bits a draw seed (`FitOptions::draw_seed`) flips in a take's own seeds: none for 0, so that
/// the default reproduces the draws of a fit without one.
fn draw_seed_mix(draw_seed: u64) -> u64 {
    draw_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// The residual change from the integration step `h` to a converged one, from the change when
/// it is halved: the integrator is second order, `r(h) = r(0) + C h^2`, so
/// `r(0) - r(h) = 4/3 (r(h/2) - r(h))`.
pub fn converged_step_change(halved_step_change: &DVector<f64>) -> DVector<f64> {
    halved_step_change * CONVERGED_PER_HALVED
}

/// [`converged_step_change`] of one quantity.
pub fn converged_step_change_of(halved_step_change: f64) -> f64 {
    halved_step_change * CONVERGED_PER_HALVED
}

/// `r(0) - r(h)` per `r(h/2) - r(h)` for a second-order integrator.
const CONVERGED_PER_HALVED: f64 = 4.0 / 3.0;

/// The variance of a quantity of a simulated fit's model (its mean force, which F0 is the
/// measured mean less) beyond the force noise: the mean square of its changes over the
/// displacement-noise draws (`draws`, each with its random parameter move, see
/// [`simulated_fit_covariance`]) and the square of each measured systematic change
/// (`systematic`: a longer pre-roll, a converged step), as the parameters carry theirs
/// ([`add_systematic_shifts`]). A NaN (a run that failed) leaves it unknown: zero.
pub fn offset_model_variance(draws: &[f64], systematic: &[f64]) -> f64 {
    let noise = if draws.is_empty() { 0.0 } else { draws.iter().map(|d| d * d).sum::<f64>() / draws.len() as f64 };
    let total = noise + systematic.iter().map(|d| d * d).sum::<f64>();
    if total.is_nan() { 0.0 } else { total }
}

/// The shift of the least-squares optimum (`J^T r = 0`, residual Jacobian `J`) when the residuals
/// change by `u` at fixed parameters: one Gauss-Newton step, `-(J^T J)^-1 J^T u` (exact for a
/// model linear in the parameters).
pub fn shift_of_optimum(j: &DMatrix<f64>, u: &DVector<f64>) -> Result<DVector<f64>, FitError> {
    Ok(-(normal_inverse(j)? * (j.transpose() * u)))
}

/// Integrated autocorrelation time of a residual series, `tau = 1 + 2 sum_{k<=L} (1 - k/(L+1)) rho_k`
/// with the Bartlett (Newey-West) weights and `L ~ 4 (n/100)^(2/9)` widened to the first
/// lag where the autocorrelation has died out. `n / tau` is the effective sample size.
pub fn autocorrelation_time(res: &[f64]) -> f64 {
    let n = res.len();
    if n < 8 {
        return 1.0;
    }
    let mean = res.iter().sum::<f64>() / n as f64;
    let d: Vec<f64> = res.iter().map(|v| v - mean).collect();
    let c0 = d.iter().map(|v| v * v).sum::<f64>();
    if c0 <= 0.0 {
        return 1.0;
    }
    let rho = |k: usize| d[..n - k].iter().zip(&d[k..]).map(|(a, b)| a * b).sum::<f64>() / c0;
    // Bandwidth: three times the first lag where rho has fallen below 0.05 (so the Bartlett
    // taper costs little of the sum), at least the Newey-West rule, capped at n/4.
    let cap = (n / 4).max(1);
    let mut first = 1;
    while first < cap && rho(first) > 0.05 {
        first += 1;
    }
    let lag = (3 * first).max((4.0 * (n as f64 / 100.0).powf(2.0 / 9.0)).ceil() as usize).min(cap);
    let mut tau = 1.0;
    for k in 1..=lag.min(n - 1) {
        tau += 2.0 * (1.0 - k as f64 / (lag + 1) as f64) * rho(k);
    }
    tau.max(1.0)
}

/// Upper tail `P(X > x)` of the chi-square distribution with `dof` degrees of freedom
/// (regularised incomplete gamma `Q(dof/2, x/2)`).
pub fn chi2_sf(x: f64, dof: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    gamma_q(0.5 * dof, 0.5 * x)
}

fn ln_gamma(x: f64) -> f64 {
    // Lanczos approximation (g = 7, n = 9), accurate to ~1e-15 for x > 0.
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

fn gamma_q(a: f64, x: f64) -> f64 {
    if x < a + 1.0 {
        // Series for P, then Q = 1 - P.
        let mut sum = 1.0 / a;
        let mut term = sum;
        let mut ap = a;
        for _ in 0..1000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-15 {
                break;
            }
        }
        1.0 - sum * (-x + a * x.ln() - ln_gamma(a)).exp()
    } else {
        // Continued fraction (modified Lentz).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-15 {
                break;
            }
        }
        (-x + a * x.ln() - ln_gamma(a)).exp() * h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_tail_matches_tables() {
        // Textbook quantiles: P(chi2_1 > 3.841) = 0.05, P(chi2_10 > 18.307) = 0.05,
        // P(chi2_2 > x) = exp(-x/2) exactly.
        assert!((chi2_sf(3.841_458_8, 1.0) - 0.05).abs() < 1e-6);
        assert!((chi2_sf(18.307_038, 10.0) - 0.05).abs() < 1e-6);
        assert!((chi2_sf(5.0, 2.0) - (-2.5f64).exp()).abs() < 1e-12);
        assert!((chi2_sf(0.5, 30.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn covariance_of_a_straight_line_fit() {
        // y = a + b x with unit noise whitening: cov = (X^T X)^-1 exactly when chi2/dof <= 1.
        let xs: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let j = DMatrix::from_fn(10, 2, |r, c| if c == 0 { 1.0 } else { xs[r] });
        let r = DVector::from_element(10, 0.1);
        let cov = covariance(&j, &r, Whitening::MeasuredNoise, 1.0).unwrap();
        // Sxx = 82.5, var(b) = 1/Sxx, var(a) = sum x^2 / (n Sxx) = 285/825
        assert!((cov.matrix[(1, 1)] - 1.0 / 82.5).abs() < 1e-12);
        assert!((cov.matrix[(0, 0)] - 285.0 / 825.0).abs() < 1e-12);
        assert_eq!(cov.scale, 1.0);
        // Unknown noise: scaled by chi2/dof = 0.1/8.
        let cov = covariance(&j, &r, Whitening::Unknown, 1.0).unwrap();
        assert!((cov.scale - 0.1 / 8.0).abs() < 1e-12);
    }

    /// Straight line through the origin, `y = beta x`, with noise on `y` (sd `sy`) and on the
    /// measured regressor `x` (sd `sx`): the errors-in-variables variance of the LS slope is
    /// `(sy^2 + beta^2 sx^2) / sum x^2` (regression dilution is negligible for this spread of x).
    fn line_trial(seed: u64, sy: f64, sx: f64, beta: f64, draws: usize) -> (f64, Covariance) {
        let mut g = crate::fit::testutil::gauss(seed);
        let n = 200;
        let x_true: Vec<f64> = (0..n).map(|i| -50.0 + 100.0 * i as f64 / (n - 1) as f64).collect();
        let y: Vec<f64> = x_true.iter().map(|x| beta * x + sy * g()).collect();
        let x: Vec<f64> = x_true.iter().map(|x| x + sx * g()).collect();
        let sxx: f64 = x.iter().map(|v| v * v).sum();
        let b = x.iter().zip(&y).map(|(a, c)| a * c).sum::<f64>() / sxx;
        let resid =
            |theta: f64, xs: &[f64]| DVector::from_iterator(n, xs.iter().zip(&y).map(|(a, c)| (c - theta * a) / sy));
        let r = resid(b, &x);
        let j = DMatrix::from_fn(n, 1, |i, _| -x[i] / sy);
        let u: Vec<DVector<f64>> = (0..draws)
            .map(|_| {
                let xd: Vec<f64> = x.iter().map(|v| v + sx * g()).collect();
                resid(b, &xd) - &r
            })
            .collect();
        let harmonic: Vec<usize> = (0..n).collect();
        let noise = RowNoise { output_var: &vec![1.0; n], harmonic: &harmonic, draws: &[&u] };
        (b, harmonic_covariance(&j, &r, &noise).unwrap())
    }

    #[test]
    fn input_noise_draws_give_the_errors_in_variables_variance() {
        let (sy, sx, beta) = (0.1, 0.1, 2.0);
        let sxx_true: f64 = (0..200).map(|i| (-50.0 + 100.0 * i as f64 / 199.0f64).powi(2)).sum();
        let closed = ((sy * sy + beta * beta * sx * sx) / sxx_true).sqrt();
        let output_only = (sy * sy / sxx_true).sqrt();
        let (mut hits, mut hits_output_only, mut se_sum) = (0, 0, 0.0);
        let trials = 200;
        for seed in 0..trials {
            let (b, cov) = line_trial(seed + 100, sy, sx, beta, 64);
            // The right model leaves the noise's residual: no model-error factor to speak of.
            assert!(cov.scale < 1.3, "scale {}", cov.scale);
            se_sum += cov.se(0);
            hits += ((b - beta).abs() <= Z95 * cov.se(0)) as usize;
            hits_output_only += ((b - beta).abs() <= Z95 * output_only) as usize;
        }
        let se_mean = se_sum / trials as f64;
        // 64 draws give the variance to ~18 %; averaged over the trials, within a few per cent
        // (plus the ~3 % the band factors' max(1, .) adds).
        assert!((se_mean / closed - 1.0).abs() < 0.06, "mean se {se_mean} vs closed form {closed}");
        // 95 % intervals: binomial(200, 0.95) is below 180 with probability < 1e-3.
        assert!(hits >= 180, "coverage {hits}/{trials}");
        // The output noise alone (sqrt(5) too small here) would not cover.
        assert!(hits_output_only < 150, "output-only coverage {hits_output_only}/{trials}");
    }

    #[test]
    fn halved_step_change_gives_the_optimum_of_the_converged_model() {
        // Data from the converged model `X theta`; the model the fit simulates carries a
        // second-order integrator error `e h^2` (a fixed pattern, as the contact events give).
        // Fitted with step h, the optimum is biased; the shift from the residual change when the
        // step is halved is the optimum of the converged model, in closed form.
        let n = 120;
        let x = DMatrix::from_fn(n, 2, |i, c| if c == 0 { 1.0 } else { (i as f64 * 0.21).sin() });
        let mut g = crate::fit::testutil::gauss(3);
        let y = &x * DVector::from_vec(vec![2.0, -0.7]) + DVector::from_fn(n, |_, _| 0.05 * g());
        let e = DVector::from_fn(n, |i, _| 0.2 + 0.3 * (i as f64 * 0.05).cos());
        let inv = normal_inverse(&x).unwrap();
        let fit_with = |err: &DVector<f64>| &inv * (x.transpose() * (&y - err));
        let theta_h = fit_with(&e);
        let theta_converged = fit_with(&DVector::zeros(n));
        let residual = |err_scale: f64| &y - &x * &theta_h - &e * err_scale;
        let change = residual(0.25) - residual(1.0);
        let j = -&x; // residuals y - X theta - e: Jacobian -X
        let shift = shift_of_optimum(&j, &converged_step_change(&change)).unwrap();
        let moved = &theta_h + &shift;
        assert!((&theta_h - &theta_converged).norm() > 0.05, "the step's error biases the fit");
        assert!((&moved - &theta_converged).norm() < 1e-12, "{moved} vs {theta_converged}");
    }

    #[test]
    fn the_offsets_model_variance_adds_the_draws_and_the_systematic_changes() {
        // By hand: the draws' mean square (1 + 1 + 4 + 0) / 4 = 1.5, the systematic changes
        // 9 + 0.25; without draws, the systematic alone; a NaN leaves nothing.
        assert!((offset_model_variance(&[1.0, -1.0, 2.0, 0.0], &[3.0, -0.5]) - 10.75).abs() < 1e-12);
        assert!((offset_model_variance(&[], &[3.0]) - 9.0).abs() < 1e-12);
        assert_eq!(offset_model_variance(&[f64::NAN], &[1.0]), 0.0);
    }

    #[test]
    fn a_propagated_error_ignores_the_parameters_the_function_does_not_depend_on() {
        // The covariance of an inertance (variance 4) beside a slider speed the data never saw,
        // infinite as `normal_inverse` gives it for a zero Jacobian column. By hand: g = (1, 0):
        // sqrt(4) = 2; g = (2, 0): 4 (the old sum made `0 * 0 * inf` NaN, and then a zero).
        let cov = [[4.0, 0.0], [0.0, f64::INFINITY]];
        let at = |a: usize, b: usize| cov[a][b];
        assert!((propagated_se(&[1.0, 0.0], at) - 2.0).abs() < 1e-12);
        assert!((propagated_se(&[2.0, 0.0], at) - 4.0).abs() < 1e-12);
        assert_eq!(propagated_se(&[0.0, 0.0], at), 0.0);
        // Depending on the undetermined speed: infinite.
        assert_eq!(propagated_se(&[1.0, 1e-3], at), f64::INFINITY);
        // Correlated, by hand: g = (1, 1), C = [[4, -1], [-1, 1]]: 4 - 2 + 1 = 3.
        let finite = [[4.0, -1.0], [-1.0, 1.0]];
        assert!((propagated_se(&[1.0, 1.0], |a, b| finite[a][b]) - 3f64.sqrt()).abs() < 1e-12);
        // A variance that is not a number where the function depends on it: not known, infinite.
        let nan = [[4.0, f64::NAN], [f64::NAN, 1.0]];
        assert_eq!(propagated_se(&[1.0, 1.0], |a, b| nan[a][b]), f64::INFINITY);
    }

    #[test]
    fn model_error_is_measured_where_it_sits() {
        // Two parameters on 200 harmonics (one row each): an offset seen by every harmonic and a
        // parameter seen only by harmonics 120..180, where a model error of 4x the noise's
        // standard deviation sits (random in sign from trial to trial, as an unmodelled effect
        // is from take to take). The band factor covers the local parameter; one global
        // chi-square factor (~5.5, 2.3x in SE) would give it 0.6 of the needed error. (The misfit
        // spans more than a band: at its edges a band is diluted by the good harmonics.)
        let n = 200;
        let local = |i: usize| (120..180).contains(&i);
        let j = DMatrix::from_fn(n, 2, |i, c| if c == 0 || local(i) { 1.0 } else { 0.0 });
        let harmonic: Vec<usize> = (0..n).collect();
        let (mut hits, mut hits_global, mut hits_offset) = (0, 0, 0);
        let trials = 200;
        for seed in 0..trials {
            let mut g = crate::fit::testutil::gauss(seed + 1);
            let e: Vec<f64> = (0..n).map(|i| g() * if local(i) { 4.0 } else { 1.0 }).collect();
            // LS for y = e (truth zero): theta = (J^T J)^-1 J^T e.
            let y = DVector::from_vec(e);
            let inv = normal_inverse(&j).unwrap();
            let theta = &inv * (j.transpose() * &y);
            let r = &y - &j * &theta;
            let cov =
                harmonic_covariance(&j, &r, &RowNoise { output_var: &vec![1.0; n], harmonic: &harmonic, draws: &[] })
                    .unwrap();
            hits += (theta[1].abs() <= Z95 * cov.se(1)) as usize;
            hits_offset += (theta[0].abs() <= Z95 * cov.se(0)) as usize;
            let global = covariance(&j, &r, Whitening::MeasuredNoise, 1.0).unwrap();
            hits_global += (theta[1].abs() <= Z95 * global.se(1)) as usize;
            assert!(cov.scale > 1.0, "global ratio {}", cov.scale);
        }
        assert!(hits >= 180, "local parameter coverage {hits}/{trials}");
        assert!(hits_offset >= 180, "offset coverage {hits_offset}/{trials}");
        assert!(hits_global < 160, "global-factor coverage {hits_global}/{trials}");
    }

    #[test]
    fn systematic_shift_of_a_released_nuisance_is_its_bias() {
        // y = a + n z exactly (no noise), fitted with n held at 0: the released step moves `a`
        // by the whole bias, so the shift is exactly the error.
        let m = 50;
        let z: Vec<f64> = (0..m).map(|i| (i as f64 / 7.0).sin() + 0.3).collect();
        let (a_true, n_true) = (2.0, 0.5);
        let y: Vec<f64> = z.iter().map(|zi| a_true + n_true * zi).collect();
        let a_hat = y.iter().sum::<f64>() / m as f64; // fit of a alone
        let r = DVector::from_iterator(m, y.iter().map(|v| v - a_hat));
        // residual = y - model: d r / d a = -1, d r / d n = -z
        let j = DMatrix::from_element(m, 1, -1.0);
        let jn = DVector::from_iterator(m, z.iter().map(|v| -v));
        let mut cov = Covariance { matrix: DMatrix::zeros(1, 1), chi2: 0.0, dof: m - 1, scale: 1.0 };
        add_systematic_shifts(&mut cov, &j, &r, &[jn], &[]).unwrap();
        assert!((cov.se(0) - (a_hat - a_true).abs()).abs() < 1e-9, "{} vs {}", cov.se(0), a_hat - a_true);
        // A refinement whose residual change is u shifts the estimate by -A u = mean(u).
        let u = DVector::from_element(m, 0.25);
        let mut cov = Covariance { matrix: DMatrix::zeros(1, 1), chi2: 0.0, dof: m - 1, scale: 1.0 };
        add_systematic_shifts(&mut cov, &j, &r, &[], &[u]).unwrap();
        assert!((cov.se(0) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn central_jacobian_of_a_quadratic_is_exact() {
        let f = |qs: &[Vec<f64>]| qs.iter().map(|q| vec![q[0] * q[0] + 3.0 * q[1], q[0] * q[1]]).collect();
        let (at, jac) = central_jacobian(&f, &[2.0, -1.0], &[0, 1], &[1.0, 1.0], 1e-3);
        assert_eq!(at.as_slice(), &[1.0, -2.0]);
        let exact = [[4.0, 3.0], [-1.0, 2.0]];
        for r in 0..2 {
            for c in 0..2 {
                assert!((jac[(r, c)] - exact[r][c]).abs() < 1e-9, "{r} {c}: {}", jac[(r, c)]);
            }
        }
    }

    #[test]
    fn autocorrelation_time_of_ar1_noise() {
        // AR(1) with phi = 0.8 has tau = (1 + phi)/(1 - phi) = 9.
        let mut state = 99u64;
        let mut gauss = || {
            let mut s = 0.0;
            for _ in 0..12 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        };
        let mut x = 0.0;
        let res: Vec<f64> = (0..200_000)
            .map(|_| {
                x = 0.8 * x + gauss();
                x
            })
            .collect();
        let tau = autocorrelation_time(&res);
        assert!((tau - 9.0).abs() < 1.5, "{tau}");
        let white: Vec<f64> = (0..20_000).map(|_| gauss()).collect();
        assert!(autocorrelation_time(&white) < 1.2);
    }
}
