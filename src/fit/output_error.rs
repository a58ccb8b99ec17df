//! The full model of model.md (series stiffness, friction, offset, backlash) by output-error
//! least squares: simulate the bench against the measured displacement, compare forces,
//! minimise with Levenberg-Marquardt (`levenberg-marquardt` crate), start from rigid form R.
//!
//! Where the comparison happens. The take is periodic, so its steady state is one cycle: the
//! band-limited periodic displacement of the window (its harmonics `0..=K`, noise-free) is
//! resampled exactly onto `P` points per cycle, the simulator runs a few cycles from rest
//! (the first cycle ramps the motion in, starting at the displacement minimum where the
//! velocity is zero, so the start-up transient is small) until the series resonance has
//! decayed, and the force of the last cycle is compared with the measured force harmonic by
//! harmonic, each weighted by the force noise measured around it. This is the output error of
//! the whole window at the cost of simulating a few cycles, its residuals are independent
//! (see `uncertainty`), and the measurement noise of `S` does not enter the simulated force
//! (a raw `S` would put `k_e` times its noise into it).
//!
//! Parameters: `b, c, f, C = 1/k_e, F0, delta`; `C` and `delta` enter as absolute values (the
//! physical range is `>= 0` and LM may step across zero). The compliance `C` is used instead
//! of `k_e` because the rigid limit is `C = 0`, a regular point. The Jacobian is by forward
//! differences of the simulation (the simulator is not differentiable in closed form at the
//! contact events; the steps are checked against central differences in the tests).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use rustfft::num_complex::Complex64;

use super::linear::stack_rows;
use super::spectral::forward;
use super::uncertainty::{Estimate, Whitening, covariance};
use super::{FitError, FitOptions, Prepared};
use crate::model::{DeviceParams, simulate_bench};
use crate::rig::RigConstants;

/// Result of the output-error fit.
#[derive(Debug, Clone)]
pub struct OutputErrorFit {
    pub b: Estimate,
    pub c: Estimate,
    pub f: Estimate,
    /// `None` when the compliance is zero within its error (rigid).
    pub k_e: Option<Estimate>,
    pub f0: Estimate,
    /// Full dead band `2 delta`, m.
    pub backlash_band: Estimate,
    /// Model force harmonics of the window (`0..=K`, window normalisation).
    pub predicted: Vec<Complex64>,
    /// Simulations run.
    pub evaluations: usize,
    pub reduced_chi2: f64,
}

/// Number of parameters: b, c, f, C, F0, delta.
const NP: usize = 6;

/// The steady-state simulation of one cycle and its comparison with the measurement.
pub struct PeriodicBench<'a> {
    rig: &'a RigConstants,
    /// Input displacement: `cycles` periods of `points` samples (ramped first period).
    input: Vec<f64>,
    points: usize,
    /// Rotation of the period (input starts `shift` samples into the window's cycle).
    shift: usize,
    dt_sim: f64,
    /// Window length over period points: converts one-period bins to window bins.
    scale: f64,
    k_max: usize,
    measured: Vec<Complex64>,
    noise: Option<Vec<f64>>,
    friction_share: f64,
    pub evaluations: std::cell::Cell<usize>,
}

impl<'a> PeriodicBench<'a> {
    /// Set up for a window; `cycles_pre` cycles of pre-roll before the compared one.
    pub fn new(prep: &Prepared, rig: &'a RigConstants, cycles_pre: usize, friction_share: f64) -> PeriodicBench<'a> {
        let w = &prep.window;
        let k_max = prep.k_max;
        // Points per cycle: the data rate, and enough for the harmonics kept.
        let per = (w.len as f64 / w.n_cycles as f64).round() as usize;
        let points = per.max(2 * k_max + 2);
        let one = w.one_period(&prep.s_harm, points);
        // Start at the minimum (zero velocity).
        let shift = one.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i).unwrap_or(0);
        let rotated: Vec<f64> = (0..points).map(|i| one[(i + shift) % points]).collect();
        let mean = rotated.iter().sum::<f64>() / points as f64;
        let total = cycles_pre + 1;
        let mut input = Vec::with_capacity(total * points + 1);
        for cyc in 0..total {
            for (i, &v) in rotated.iter().enumerate() {
                let env = if cyc == 0 && cycles_pre > 0 {
                    let u = i as f64 / points as f64;
                    0.5 - 0.5 * (std::f64::consts::PI * u).cos()
                } else {
                    1.0
                };
                input.push(mean + env * (v - mean));
            }
        }
        PeriodicBench {
            rig,
            input,
            points,
            shift,
            dt_sim: 1.0 / (w.fundamental_hz() * points as f64),
            scale: w.len as f64 / points as f64,
            k_max,
            measured: prep.f_harm.clone(),
            noise: prep.f_noise.clone(),
            friction_share,
            evaluations: std::cell::Cell::new(0),
        }
    }

    /// Device parameters of a parameter vector `[b, c, f, C, F0, delta]`.
    pub fn device(&self, p: &[f64]) -> DeviceParams {
        let f = p[2].max(0.0);
        let compliance = p[3].abs();
        DeviceParams {
            inertance_kg: p[0].max(0.0),
            damping_ns_per_m: p[1].max(0.0),
            motor_friction_n: f * (1.0 - self.friction_share),
            flywheel_friction_n: f * self.friction_share,
            series_stiffness_n_per_m: if compliance > 0.0 { 1.0 / compliance } else { 1e15 },
            backlash_half_m: p[5].abs(),
            load_cell_offset_n: p[4],
            vmi: None,
        }
    }

    /// Force harmonics `0..=K` of the simulated steady-state cycle, in window normalisation.
    pub fn harmonics(&self, p: &[f64]) -> Vec<Complex64> {
        self.evaluations.set(self.evaluations.get() + 1);
        let r = simulate_bench(&self.device(p), self.rig, self.dt_sim, &self.input);
        let last = &r.force_n[r.force_n.len() - self.points..];
        // Undo the rotation: sample i of the window's cycle is sample (i - shift) of `last`.
        let cycle: Vec<f64> =
            (0..self.points).map(|i| last[(i + self.points - self.shift % self.points) % self.points]).collect();
        let spec = forward(&cycle);
        (0..=self.k_max).map(|k| spec[k] * self.scale).collect()
    }

    /// Whitened residual rows (measured minus model).
    pub fn residuals(&self, p: &[f64]) -> Vec<f64> {
        let h = self.harmonics(p);
        let diff: Vec<Complex64> = self.measured.iter().zip(&h).map(|(a, b)| a - b).collect();
        stack_rows(&diff, self.noise.as_deref())
    }
}

/// Finite-difference steps per parameter around `p`, relative to typical magnitudes.
fn steps(p: &[f64], typical: &[f64; NP]) -> [f64; NP] {
    let mut h = [0.0; NP];
    for i in 0..NP {
        h[i] = 1e-4 * p[i].abs().max(typical[i]);
    }
    h
}

struct Problem<'a, 'b> {
    bench: &'b PeriodicBench<'a>,
    p: DVector<f64>,
    r: DVector<f64>,
    typical: [f64; NP],
}

impl Problem<'_, '_> {
    fn jacobian_at(&self, p: &DVector<f64>, r: &DVector<f64>) -> DMatrix<f64> {
        let h = steps(p.as_slice(), &self.typical);
        let m = r.len();
        let mut j = DMatrix::zeros(m, NP);
        for i in 0..NP {
            let mut q = p.clone();
            q[i] += h[i];
            let rq = DVector::from_vec(self.bench.residuals(q.as_slice()));
            // residual = measured - model, so d(residual)/dp = (rq - r)/h
            j.set_column(i, &((rq - r) / h[i]));
        }
        j
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.p = x.clone();
        self.r = DVector::from_vec(self.bench.residuals(x.as_slice()));
    }

    fn params(&self) -> DVector<f64> {
        self.p.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        if self.r.iter().all(|v| v.is_finite()) { Some(self.r.clone()) } else { None }
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        Some(self.jacobian_at(&self.p, &self.r))
    }
}

/// Pre-roll cycles so that the series resonance (decay rate `c / 2b`) has died out.
pub fn preroll_cycles(b: f64, c: f64, frequency_hz: f64) -> usize {
    let tau = if c > 0.0 { 2.0 * b / c } else { f64::INFINITY };
    ((4.0 * tau * frequency_hz).ceil() as usize).clamp(1, 30)
}

/// Fit the full model, starting from `start` (usually the rigid-form solution).
pub fn fit_output_error(prep: &Prepared, rig: &RigConstants, start: &DeviceParams, opts: &FitOptions) -> Result<OutputErrorFit, FitError> {
    let f = prep.window.fundamental_hz();
    let omega = prep.omega();
    let b0 = start.inertance_kg.max(1e-3);
    let pre = preroll_cycles(b0, start.damping_ns_per_m, f);
    let bench = PeriodicBench::new(prep, rig, pre, opts.flywheel_friction_share);
    // Start: the rigid solution with a little compliance (b w^2 C = 0.01) and a small gap,
    // both away from the |.| kink at zero.
    let c_start = 0.01 / (b0 * omega * omega);
    let p0 = vec![
        start.inertance_kg,
        start.damping_ns_per_m,
        start.motor_friction_n + start.flywheel_friction_n,
        c_start,
        start.load_cell_offset_n,
        0.01 * prep.amplitude_m.max(1e-4),
    ];
    let noise_n = prep.force_noise_std().unwrap_or(1.0).max(1e-6);
    let typical = [
        b0,
        start.damping_ns_per_m.abs().max(1.0),
        (start.motor_friction_n + start.flywheel_friction_n).abs().max(1.0),
        c_start,
        noise_n,
        0.01 * prep.amplitude_m.max(1e-4),
    ];
    let mut problem = Problem { bench: &bench, p: DVector::zeros(NP), r: DVector::zeros(1), typical };
    problem.set_params(&DVector::from_vec(p0));
    let (solved, report) = LevenbergMarquardt::new().with_ftol(1e-8).with_xtol(1e-8).with_patience(8).minimize(problem);
    if report.termination.was_usage_issue() {
        return Err(FitError::Singular(format!("output-error fit: {:?}", report.termination)));
    }
    let p = solved.p.clone();
    let r = solved.r.clone();
    let j = solved.jacobian_at(&p, &r);
    let whitening = if prep.f_noise.is_some() { Whitening::MeasuredNoise } else { Whitening::Unknown };
    let cov = covariance(&j, &r, whitening, 1.0)?;
    let predicted = bench.harmonics(p.as_slice());
    let est = |i: usize| Estimate::new(p[i], cov.se(i));
    let compliance = Estimate::new(p[3].abs(), cov.se(3));
    let k_e = if compliance.value > 0.0 {
        let k = 1.0 / compliance.value;
        Some(Estimate::new(k, compliance.se * k * k))
    } else {
        None
    };
    Ok(OutputErrorFit {
        b: est(0),
        c: est(1),
        f: est(2),
        k_e,
        f0: est(4),
        backlash_band: Estimate::new(2.0 * p[5].abs(), 2.0 * cov.se(5)),
        predicted,
        evaluations: bench.evaluations.get(),
        reduced_chi2: cov.chi2 / cov.dof as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::spectral::CycleWindow;
    use crate::model::simulate_bench;

    fn truth() -> DeviceParams {
        DeviceParams {
            inertance_kg: 420.0,
            damping_ns_per_m: 2600.0,
            motor_friction_n: 60.0,
            flywheel_friction_n: 0.0,
            series_stiffness_n_per_m: 1.6e6,
            backlash_half_m: 0.04e-3,
            load_cell_offset_n: -6.0,
            vmi: None,
        }
    }

    /// A take simulated by the model itself (noise added to the force), cut to whole cycles.
    fn take(p: &DeviceParams, amp: f64, freq: f64, cycles: usize, noise: f64, seed: u64) -> Prepared {
        let fs = 2048.0;
        let rig = RigConstants::default();
        let per = fs / freq;
        let pre = 6.0f64.max((3.0 * freq).ceil());
        let n = ((cycles as f64 + pre) * per).round() as usize;
        let s: Vec<f64> = (0..n).map(|i| amp * (2.0 * std::f64::consts::PI * freq * i as f64 / fs).sin()).collect();
        let r = simulate_bench(p, &rig, 1.0 / fs, &s);
        let mut g = crate::fit::testutil::gauss(seed);
        let force: Vec<f64> = r.force_n.iter().map(|f| f + noise * g()).collect();
        let start = (pre * per).round() as usize;
        let len = (cycles as f64 * per).round() as usize;
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / fs };
        Prepared::new(w, start, s[start..start + len].to_vec(), force[start..start + len].to_vec(), 200.0)
    }

    #[test]
    fn recovers_stiffness_and_backlash_from_a_simulated_take() {
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 6, 2.0, 11);
        let rig = RigConstants::default();
        // Start from deliberately wrong rigid values (as the linear stage would give them).
        let start = DeviceParams {
            inertance_kg: 470.0,
            damping_ns_per_m: 2400.0,
            motor_friction_n: 55.0,
            series_stiffness_n_per_m: f64::INFINITY,
            backlash_half_m: 0.0,
            load_cell_offset_n: -5.0,
            ..p.clone()
        };
        let fit = fit_output_error(&prep, &rig, &start, &FitOptions::default()).unwrap();
        let k = fit.k_e.unwrap();
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 0.02, "b {:?}", fit.b);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.05, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.1, "f {:?}", fit.f);
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 0.15, "k_e {k:?}");
        assert!((fit.backlash_band.value - 2.0 * p.backlash_half_m).abs() < 0.02e-3, "{:?}", fit.backlash_band);
        assert!((fit.f0.value - p.load_cell_offset_n).abs() < 1.0, "{:?}", fit.f0);
        assert!(fit.evaluations < 120, "{} simulations", fit.evaluations);
    }

    #[test]
    fn forward_difference_jacobian_agrees_with_central_differences() {
        let p = truth();
        let prep = take(&p, 0.008, 1.0, 3, 1.0, 5);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, 3, 0.0);
        let x = [p.inertance_kg, p.damping_ns_per_m, p.motor_friction_n, 1.0 / p.series_stiffness_n_per_m, -6.0, p.backlash_half_m];
        let typical = [400.0, 2000.0, 50.0, 1e-6, 1.0, 1e-5];
        let problem = Problem { bench: &bench, p: DVector::from_row_slice(&x), r: DVector::from_vec(bench.residuals(&x)), typical };
        let j = problem.jacobian_at(&problem.p, &problem.r);
        let h = steps(&x, &typical);
        for i in [0usize, 1, 3, 4] {
            let (mut a, mut b) = (x, x);
            a[i] += h[i];
            b[i] -= h[i];
            let ra = bench.residuals(&a);
            let rb = bench.residuals(&b);
            let central: Vec<f64> = ra.iter().zip(&rb).map(|(u, v)| (u - v) / (2.0 * h[i])).collect();
            let num: f64 = central.iter().zip(j.column(i).iter()).map(|(c, f)| (c - f).powi(2)).sum::<f64>().sqrt();
            let den: f64 = central.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!(num <= 0.02 * den, "parameter {i}: |J_fd - J_cd| = {num} of {den}");
        }
    }
}
