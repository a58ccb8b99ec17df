//! Encoder takes: align the flywheel-angle log (DAQ clock) with the MTS file (time offset and
//! clock-rate difference), then identify the backlash as the dead band between the motor-side
//! displacement `x_n = S - (F - F0)/k_e` and the flywheel, `theta / G` (model.md).
//!
//! The flywheel of an encoder take is the bare shaft: at each reversal the motor side turns
//! back while the shaft, nearly at rest, stays until the far face of the gap reaches it. That
//! is the play (backlash) operator `y = clamp(y_prev, x_n - delta, x_n + delta)`. The model
//! `theta = theta0 + g G play_delta(x_n)(t_m(t_d))` with `t_m = tau + r (t_d - t_mid)` is
//! fitted by Levenberg-Marquardt in `(tau, r, delta, theta0, g)` (and the compliance `1/k_e`
//! when no prior is given); `g` absorbs the encoder direction and a transmission ratio
//! that differs from the nominal `G`. The clock ratio starts from the ratio of the drive
//! frequencies seen on the two clocks and the offset from a cross-correlation. Fitting
//! `delta` jointly with the alignment matters: a phase fit alone would absorb part of the
//! dead band into the offset (the dead band shifts the angle's fundamental by ~`4 delta/(pi A)` rad).
//!
//! Standard errors: time-domain residuals (quantisation, unmodelled shaft dynamics) are
//! correlated, so the covariance is scaled by their integrated autocorrelation time.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};

use super::preprocess::{find_cycles, uniform_dt};
use super::spectral::{forward, inverse_real};
use super::uncertainty::{Estimate, Whitening, autocorrelation_time, covariance};
use super::{FitError, FitOptions};
use crate::rig::RigConstants;
use crate::store::{EncoderSeries, TakeSeries};
use rustfft::num_complex::Complex64;

/// Result of the encoder analysis of one take.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderFit {
    /// MTS time of the encoder log's mid time, minus that mid time: `t_m = t_d + offset` at mid log.
    pub offset_s: f64,
    /// Clock-rate difference `r - 1` in parts per million (`t_m = tau + r (t_d - t_mid)`).
    pub rate_ppm: f64,
    /// Full dead band `2 delta`, m of terminal displacement.
    pub backlash_band: Estimate,
    /// Angle scale relative to `G` (sign = encoder direction).
    pub angle_scale: f64,
    /// Series compliance used (fixed from the prior or fitted), m/N.
    pub compliance_m_per_n: f64,
    /// Mid time of the analysed encoder samples on the DAQ clock, s.
    pub mid_log_s: f64,
    /// Standard error of the rate, ppm.
    pub rate_se_ppm: f64,
}

/// Linear interpolation of a uniformly sampled series at time `t` (clamped at the ends).
fn interp(x: &[f64], t0: f64, dt: f64, t: f64) -> f64 {
    let u = ((t - t0) / dt).clamp(0.0, (x.len() - 1) as f64);
    let i = (u.floor() as usize).min(x.len() - 2);
    let a = u - i as f64;
    x[i] * (1.0 - a) + x[i + 1] * a
}

/// The play operator with half-width `delta`, starting engaged on the face given by `dir`.
pub fn play(x: &[f64], delta: f64, dir: f64) -> Vec<f64> {
    let mut y = x.first().map(|v| v - delta * dir).unwrap_or(0.0);
    x.iter()
        .map(|&xi| {
            y = y.clamp(xi - delta, xi + delta);
            y
        })
        .collect()
}

struct Data<'a> {
    s: &'a [f64],
    f: &'a [f64],
    t0: f64,
    dt: f64,
    f0: f64,
    t_d: Vec<f64>,
    theta: Vec<f64>,
    t_mid: f64,
    g: f64,
    /// Fixed compliance, or None when fitted (then it is parameter 5).
    compliance: Option<f64>,
}

impl Data<'_> {
    fn n_params(&self) -> usize {
        if self.compliance.is_some() { 5 } else { 6 }
    }

    /// Residuals `theta - model` for `q = [tau, r, delta, theta0, scale, (C)]`.
    fn residuals(&self, q: &[f64]) -> Vec<f64> {
        let c = self.compliance.unwrap_or_else(|| q[5].abs());
        let x: Vec<f64> = self
            .t_d
            .iter()
            .map(|&td| {
                let tm = q[0] + q[1] * (td - self.t_mid);
                let s = interp(self.s, self.t0, self.dt, tm);
                let f = interp(self.f, self.t0, self.dt, tm);
                s - (f - self.f0) * c
            })
            .collect();
        let dir = if x.len() > 1 && x[1] < x[0] { -1.0 } else { 1.0 };
        let y = play(&x, q[2].abs(), dir);
        self.theta.iter().zip(&y).map(|(th, yi)| th - (q[3] + q[4] * self.g * yi)).collect()
    }

    fn steps(&self, q: &[f64]) -> Vec<f64> {
        let mut h = vec![1e-4 * self.dt.max(1e-5) * 10.0, 1e-7, 1e-7, 1e-4, 1e-6];
        if self.compliance.is_none() {
            h.push(1e-3 * q[5].abs().max(1e-9));
        }
        h
    }

    fn jacobian(&self, q: &[f64], r: &[f64]) -> DMatrix<f64> {
        let h = self.steps(q);
        let p = self.n_params();
        let mut j = DMatrix::zeros(r.len(), p);
        for i in 0..p {
            let mut qq = q.to_vec();
            qq[i] += h[i];
            let rq = self.residuals(&qq);
            for (row, (a, b)) in rq.iter().zip(r).enumerate() {
                j[(row, i)] = (a - b) / h[i];
            }
        }
        j
    }
}

struct Problem<'a, 'b> {
    data: &'b Data<'a>,
    q: DVector<f64>,
    r: DVector<f64>,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;
    fn set_params(&mut self, x: &DVector<f64>) {
        self.q = x.clone();
        self.r = DVector::from_vec(self.data.residuals(x.as_slice()));
    }
    fn params(&self) -> DVector<f64> {
        self.q.clone()
    }
    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.r.clone())
    }
    fn jacobian(&self) -> Option<DMatrix<f64>> {
        Some(self.data.jacobian(self.q.as_slice(), self.r.as_slice()))
    }
}

/// Lag (s) maximising the normalised cross-covariance of `a` (later series) against `b`,
/// both on grids of step `h` starting at `a0` and `b0`; returns (lag, sign of correlation).
fn coarse_offset(a: &[f64], a0: f64, b: &[f64], b0: f64, h: f64, min_overlap: usize) -> Option<(f64, f64)> {
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let (ma, mb) = (mean(a), mean(b));
    let l = (a.len() + b.len()).next_power_of_two();
    let pad = |x: &[f64], m: f64| {
        let mut v: Vec<f64> = x.iter().map(|v| v - m).collect();
        v.resize(l, 0.0);
        v
    };
    let fa = forward(&pad(a, ma));
    let fb = forward(&pad(b, mb));
    let prod: Vec<Complex64> = fa.iter().zip(&fb).map(|(x, y)| x * y.conj()).collect();
    let xc = inverse_real(&prod);
    // xc[k] = sum_i a[i + k] b[i] (circular): a shifted by k samples matches b.
    let mut best: Option<(f64, f64, f64)> = None;
    for (k, &v) in xc.iter().enumerate() {
        let lag = if k < l / 2 { k as isize } else { k as isize - l as isize };
        // overlap of a[i + lag] and b[i]
        let lo = 0isize.max(-lag);
        let hi = (b.len() as isize).min(a.len() as isize - lag);
        let overlap = (hi - lo).max(0) as usize;
        if overlap < min_overlap {
            continue;
        }
        let score = v / overlap as f64;
        if best.is_none_or(|bst| score.abs() > bst.0) {
            best = Some((score.abs(), lag as f64, score.signum()));
        }
    }
    // a[i + lag] at time a0 + (i + lag) h corresponds to b[i] at b0 + i h:
    // t_b = t_a + (b0 - a0) - lag h.
    best.map(|(_, lag, sign)| ((b0 - a0) - lag * h, sign))
}

/// Align the encoder log and identify the backlash dead band.
///
/// `window_s` is the MTS time span of the analysed (post-warm-up) cycles, `frequency_hz`
/// the drive frequency on the MTS clock, `f0_n` the load-cell offset, `stiffness` the
/// series stiffness (when known: fixed; otherwise fitted).
#[allow(clippy::too_many_arguments)]
pub fn backlash_from_encoder(
    series: &TakeSeries,
    enc: &EncoderSeries,
    rig: &RigConstants,
    window_s: (f64, f64),
    frequency_hz: f64,
    f0_n: f64,
    stiffness: Option<Estimate>,
    _opts: &FitOptions,
) -> Result<EncoderFit, FitError> {
    if enc.t_s.len() != enc.theta_rad.len() {
        return Err(FitError::Encoder("time and angle have different lengths".into()));
    }
    let dt_e = uniform_dt(&enc.t_s).map_err(|e| FitError::Encoder(e.to_string()))?;
    let dt_m = uniform_dt(&series.t_s)?;
    let enc_cycles = find_cycles(&enc.theta_rad, dt_e, frequency_hz)
        .or_else(|_| {
            let neg: Vec<f64> = enc.theta_rad.iter().map(|v| -v).collect();
            find_cycles(&neg, dt_e, frequency_hz)
        })
        .map_err(|e| FitError::Encoder(format!("no cycles in the angle: {e}")))?;
    let r0 = enc_cycles.frequency_hz / frequency_hz;
    let g = rig.transmission_rad_per_m();
    let compliance0 = stiffness.map(|k| 1.0 / k.value).unwrap_or(0.0);
    let t0 = series.t_s[0];

    // Coarse offset on a common 200 Hz grid in MTS time (encoder time scaled by r0).
    let h = 1.0 / 200.0;
    let xg: Vec<f64> = {
        let n = ((window_s.1 - window_s.0) / h) as usize;
        (0..n)
            .map(|i| {
                let t = window_s.0 + i as f64 * h;
                interp(&series.displacement_m, t0, dt_m, t)
                    - (interp(&series.force_n, t0, dt_m, t) - f0_n) * compliance0
            })
            .collect()
    };
    let te0 = enc.t_s[0];
    let span_e = (enc.t_s[enc.t_s.len() - 1] - te0) * r0;
    let thg: Vec<f64> = (0..(span_e / h) as usize)
        .map(|i| interp(&enc.theta_rad, te0, dt_e, te0 + i as f64 * h / r0))
        .collect();
    let min_overlap = ((2.0 / frequency_hz / h) as usize).min(xg.len().min(thg.len()) / 2).max(8);
    // t_mts = t_enc_scaled + lag: thg index i is at scaled time r0 * (te0 + i h / r0) = r0 te0 + i h.
    let (lag, sign) = coarse_offset(&thg, r0 * te0, &xg, window_s.0, h, min_overlap)
        .ok_or_else(|| FitError::Encoder("the encoder log does not overlap the analysed cycles".into()))?;
    // t_m = lag + r0 * t_d  =>  tau (at t_mid) = lag + r0 t_mid
    let period = 1.0 / frequency_hz;
    let margin = 0.05 * period;
    let in_window = |td: f64| {
        let tm = lag + r0 * td;
        tm >= window_s.0 + margin && tm <= window_s.1 - margin
    };
    let idx: Vec<usize> = (0..enc.t_s.len()).filter(|&i| in_window(enc.t_s[i])).collect();
    if idx.len() < 50 {
        return Err(FitError::Encoder(format!("only {} encoder samples inside the analysed cycles", idx.len())));
    }
    let t_d: Vec<f64> = idx.iter().map(|&i| enc.t_s[i]).collect();
    let theta: Vec<f64> = idx.iter().map(|&i| enc.theta_rad[i]).collect();
    let t_mid = 0.5 * (t_d[0] + t_d[t_d.len() - 1]);
    let data = Data {
        s: &series.displacement_m,
        f: &series.force_n,
        t0,
        dt: dt_m,
        f0: f0_n,
        t_d,
        theta,
        t_mid,
        g,
        compliance: stiffness.map(|_| compliance0),
    };
    let theta_mean = data.theta.iter().sum::<f64>() / data.theta.len() as f64;
    let x_mean = xg.iter().sum::<f64>() / xg.len() as f64;
    let mut q0 = vec![lag + r0 * t_mid, r0, 0.0, theta_mean - sign * g * x_mean, sign];
    if stiffness.is_none() {
        q0.push(1e-7);
    }
    // Start the gap from a few sizes and keep the best (the play operator makes the cost
    // non-convex in delta for large steps).
    let mut best: Option<(Problem, f64)> = None;
    for delta0 in [0.01e-3, 0.05e-3, 0.2e-3] {
        let mut q = q0.clone();
        q[2] = delta0;
        let mut p = Problem { data: &data, q: DVector::zeros(q.len()), r: DVector::zeros(1) };
        p.set_params(&DVector::from_vec(q));
        let (solved, _report) = LevenbergMarquardt::new().with_patience(20).minimize(p);
        let cost = solved.r.norm_squared();
        if best.as_ref().is_none_or(|b| cost < b.1) {
            best = Some((solved, cost));
        }
    }
    let (solved, _) = best.expect("three starts");
    let q = solved.q.as_slice().to_vec();
    let r = solved.r.as_slice().to_vec();
    let j = data.jacobian(&q, &r);
    let tau = autocorrelation_time(&r);
    let cov = covariance(&j, &DVector::from_vec(r.clone()), Whitening::Unknown, tau)?;
    let mut se_delta = cov.se(2);
    // A fixed stiffness prior is uncertain too: propagate its error into delta by refitting
    // delta alone with the compliance moved by one standard error.
    if let Some(k) = stiffness {
        let dc = k.se / (k.value * k.value);
        if dc.is_finite() && dc > 0.0 {
            let shifted = Data { compliance: Some(compliance0 + dc), ..data_clone(&data) };
            let mut p = Problem { data: &shifted, q: DVector::zeros(q.len()), r: DVector::zeros(1) };
            p.set_params(&DVector::from_vec(q.clone()));
            let (s2, _) = LevenbergMarquardt::new().with_patience(10).minimize(p);
            let dd = (s2.q[2].abs() - q[2].abs()).abs();
            se_delta = se_delta.hypot(dd);
        }
    }
    Ok(EncoderFit {
        offset_s: q[0] - t_mid,
        rate_ppm: (q[1] - 1.0) * 1e6,
        backlash_band: Estimate::new(2.0 * q[2].abs(), 2.0 * se_delta),
        angle_scale: q[4],
        compliance_m_per_n: data.compliance.unwrap_or_else(|| q[5].abs()),
        mid_log_s: t_mid,
        rate_se_ppm: cov.se(1) * 1e6,
    })
}

fn data_clone<'a>(d: &Data<'a>) -> Data<'a> {
    Data {
        s: d.s,
        f: d.f,
        t0: d.t0,
        dt: d.dt,
        f0: d.f0,
        t_d: d.t_d.clone(),
        theta: d.theta.clone(),
        t_mid: d.t_mid,
        g: d.g,
        compliance: d.compliance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn play_operator_dead_band() {
        let x: Vec<f64> = (0..400).map(|i| (2.0 * PI * i as f64 / 200.0).sin()).collect();
        let y = play(&x, 0.1, 1.0);
        let d: Vec<f64> = x.iter().zip(&y).map(|(a, b)| a - b).collect();
        let hi = d.iter().cloned().fold(f64::MIN, f64::max);
        let lo = d.iter().cloned().fold(f64::MAX, f64::min);
        assert!((hi - 0.1).abs() < 1e-12 && (lo + 0.1).abs() < 1e-12, "{lo} {hi}");
    }

    #[test]
    fn aligns_a_shifted_drifting_quantised_log_and_measures_the_dead_band() {
        // MTS: 8 mm, 0.5 Hz sine at 2048 Hz with a friction-like force; the flywheel is the
        // play operator of x_n = S - F/k_e with delta = 0.06 mm. Encoder: 300 Hz on a clock
        // running 80 ppm fast, starting 3.7 s after the MTS, quantised to 1024 counts/rev,
        // direction reversed, zero at an arbitrary angle.
        let rig = RigConstants::default();
        let g = rig.transmission_rad_per_m();
        let fs = 2048.0;
        let (amp, freq) = (0.008, 0.5);
        let n = (24.0 * fs) as usize;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
        let s: Vec<f64> = t.iter().map(|t| amp * (2.0 * PI * freq * t).sin()).collect();
        let force: Vec<f64> = t
            .iter()
            .map(|t| {
                let v = amp * 2.0 * PI * freq * (2.0 * PI * freq * t).cos();
                150.0 * v.signum() + 3000.0 * v + 10.0
            })
            .collect();
        let (k_e, delta) = (2.0e6, 0.06e-3);
        let x: Vec<f64> = s.iter().zip(&force).map(|(s, f)| s - (f - 10.0) / k_e).collect();
        let y = play(&x, delta, 1.0);
        let rate = 1.0 + 80e-6;
        let start = 3.7;
        let count = 2.0 * PI / 1024.0;
        let mut te = Vec::new();
        let mut th = Vec::new();
        let mut i = 0;
        loop {
            let td = i as f64 / 300.0;
            let tm = start + td / rate;
            if tm > 23.9 {
                break;
            }
            let yy = interp(&y, 0.0, 1.0 / fs, tm);
            th.push(((5.0 - g * yy) / count).round() * count);
            te.push(td);
            i += 1;
        }
        let series = TakeSeries { t_s: t, displacement_m: s, force_n: force, command_m: None, encoder: None };
        let enc = EncoderSeries { t_s: te, theta_rad: th };
        let k = Estimate::new(k_e, 0.02 * k_e);
        let fit = backlash_from_encoder(&series, &enc, &rig, (6.0, 22.0), freq, 10.0, Some(k), &FitOptions::default())
            .unwrap();
        assert!((fit.backlash_band.value - 2.0 * delta).abs() < 0.005e-3, "{:?}", fit);
        assert!(fit.backlash_band.se < 0.01e-3 && fit.backlash_band.se > 0.0, "{:?}", fit);
        // t_m = start + t_d / rate: rate difference 1/rate - 1 = -80 ppm in our convention.
        assert!((fit.rate_ppm + 80.0).abs() < 4.0 * fit.rate_se_ppm.max(1.0), "{fit:?}");
        // A periodic record fixes the offset only modulo half a period, with the angle's sign:
        // t_m(t_mid) = start + t_mid / rate, up to whole half-periods (sign flips per half).
        let expect = start + fit.mid_log_s / rate;
        let got = fit.offset_s + fit.mid_log_s;
        let halves = (got - expect) / (0.5 / freq);
        assert!((halves - halves.round()).abs() * (0.5 / freq) < 2e-4, "offset {got} vs {expect}");
        let sign = if (halves.round() as i64).rem_euclid(2) == 0 { -1.0 } else { 1.0 };
        assert!((fit.angle_scale - sign).abs() < 1e-3, "{fit:?}");
    }
}
