//! Standard errors and 95 % intervals of least-squares estimates: covariance from the
//! (whitened) Jacobian at the optimum scaled by the residual variance, corrected for residual
//! autocorrelation, and the chi-square tail used by the consistency checks.
//!
//! Two situations occur in `fit`:
//! - Fits in the harmonic domain (`linear`, `output_error`, `vf`): every residual is one
//!   harmonic bin, whitened by the noise power measured in the non-harmonic bins around it.
//!   Distinct DFT bins of stationary noise are uncorrelated (exactly for white noise, to
//!   O(1/M) for coloured noise), so the whitening *is* the autocorrelation correction: a
//!   coloured noise that would make time-domain residuals correlated simply gives its
//!   harmonics a smaller weight. What remains is model error, which shows as a reduced
//!   chi-square above one; the covariance is then inflated by it (never deflated below the
//!   measured noise).
//! - Fits in the time domain (`encoder`): residuals of neighbouring samples are strongly
//!   correlated (quantisation steps, unmodelled dynamics). There the covariance is scaled by
//!   the integrated autocorrelation time `tau = 1 + 2 sum_k w_k rho_k` (Bartlett weights,
//!   the Newey-West long-run variance for a location-like parameter), i.e. by `n / n_eff`.

use nalgebra::{DMatrix, DVector};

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
    /// Factor applied to `(J^T J)^-1`: `max(1, chi2/dof)` when residuals are whitened by a
    /// measured noise, `chi2/dof` otherwise, times any autocorrelation factor.
    pub scale: f64,
}

impl Covariance {
    pub fn se(&self, i: usize) -> f64 {
        self.matrix[(i, i)].max(0.0).sqrt()
    }
}

/// How the residuals were scaled before the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Whitening {
    /// Residuals divided by a measured noise level: `chi2/dof ~ 1` for a right model.
    MeasuredNoise,
    /// Residuals in physical units: the noise level is estimated from them.
    Unknown,
}

/// `(J^T J)^-1` by SVD with column equilibration (parameters of wildly different units),
/// and the scaled covariance. Rank-deficient directions give infinite variance.
pub fn covariance(j: &DMatrix<f64>, r: &DVector<f64>, whitening: Whitening, extra_scale: f64) -> Result<Covariance, FitError> {
    let (m, p) = j.shape();
    if m <= p {
        return Err(FitError::Singular(format!("{m} residuals for {p} parameters")));
    }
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
