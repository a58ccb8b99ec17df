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
    /// The model force on the window's samples (simulated cycle, periodically extended).
    pub predicted_force: Vec<f64>,
    /// Simulations run.
    pub evaluations: usize,
    pub reduced_chi2: f64,
}

/// Most harmonics the output-error fit compares.
pub const OE_HARMONICS: usize = 256;

/// Ramp the first pre-roll cycle in (off: start abruptly like the MTS function generator).
const RAMP: bool = false;

/// Number of parameters: b, c, f, C, F0, delta.
const NP: usize = 6;

/// The steady-state simulation of one cycle and its comparison with the measurement.
pub struct PeriodicBench<'a> {
    rig: &'a RigConstants,
    /// Input displacement: pre-roll plus `avg` periods of `points` samples (ramped first period).
    input: Vec<f64>,
    points: usize,
    /// Simulated cycles averaged for the comparison (the impacts at the backlash make the
    /// motion vary from cycle to cycle; the window's harmonics are an average over its cycles).
    avg: usize,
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
        let avg = prep.window.n_cycles.clamp(1, 4);
        let w = &prep.window;
        // Harmonics compared: those of the window, at most OE_HARMONICS (at 0.05 Hz the
        // 200 Hz cut-off would be 4000 harmonics, while the friction and gap transitions of
        // a slow take take a few per cent of the cycle and live in the first hundred).
        let k_max = prep.k_max.min(OE_HARMONICS);
        // Points per cycle: the data rate, but no more than needed to resolve the kept
        // harmonics with margin (the simulator is L-stable and treats modes faster than the
        // step quasi-statically, which is what they are at low speed).
        let per = (w.len as f64 / w.n_cycles as f64).round() as usize;
        let points = per.min(8 * k_max + 8).max(2 * k_max + 2);
        let one = w.one_period(&prep.s_harm, points);
        // Start where the window starts, at an upward crossing, from rest, as the MTS does:
        // with backlash impacts the bench can settle into one of two mirror-image periodic
        // motions (even harmonics of opposite sign), and the start decides which.
        let shift = 0;
        let rotated: Vec<f64> = (0..points).map(|i| one[(i + shift) % points]).collect();
        let mean = rotated.iter().sum::<f64>() / points as f64;
        let total = cycles_pre + avg;
        let mut input = Vec::with_capacity(total * points + 1);
        for cyc in 0..total {
            for (i, &v) in rotated.iter().enumerate() {
                let env = if RAMP && cyc == 0 && cycles_pre > 0 {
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
            avg,
            shift,
            dt_sim: 1.0 / (w.fundamental_hz() * points as f64),
            scale: w.len as f64 / (avg * points) as f64,
            k_max,
            measured: prep.f_harm.clone(),
            noise: prep.f_noise.clone(),
            friction_share,
            evaluations: std::cell::Cell::new(0),
        }
    }

    /// Device parameters of a parameter vector `[b, c, f, C, F0, delta]`.
    pub fn device(&self, p: &[f64]) -> DeviceParams {
        let f = p[2].abs();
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
        // Undo the rotation: sample i of the window's cycle is sample (i - shift) of the last cycles.
        let cycles = self.cycles_force(p);
        let spec = forward(&cycles);
        (0..=self.k_max).map(|k| spec[k * self.avg] * self.scale).collect()
    }

    /// The last `avg` simulated cycles (unrotated: sample 0 = start of a window cycle).
    pub fn cycles_force(&self, p: &[f64]) -> Vec<f64> {
        let r = simulate_bench(&self.device(p), self.rig, self.dt_sim, &self.input);
        let n = self.avg * self.points;
        let last = &r.force_n[r.force_n.len() - n..];
        (0..n).map(|i| last[(i + n - self.shift % n) % n]).collect()
    }

    /// The simulated steady state averaged over `avg` cycles, one cycle long.
    pub fn cycle_force(&self, p: &[f64]) -> Vec<f64> {
        let all = self.cycles_force(p);
        (0..self.points).map(|i| (0..self.avg).map(|c| all[c * self.points + i]).sum::<f64>() / self.avg as f64).collect()
    }

    /// The simulated cycle on `len` window samples of step `dt` (linear interpolation in phase).
    pub fn window_force(&self, p: &[f64], len: usize, dt: f64) -> Vec<f64> {
        let cycle = self.cycle_force(p);
        let per = self.dt_sim * self.points as f64;
        (0..len)
            .map(|n| {
                let u = ((n as f64 * dt) / per).fract() * self.points as f64;
                let i = u.floor() as usize % self.points;
                let a = u - u.floor();
                cycle[i] * (1.0 - a) + cycle[(i + 1) % self.points] * a
            })
            .collect()
    }

    /// Whitened residual rows (measured minus model), odd harmonics only.
    ///
    /// With backlash impacts and light damping the simulated bench settles, depending on
    /// the parameters, into one of two mirror-image periodic motions `F(t)` and
    /// `2 F0 - F(t + T/2)`: their odd harmonics agree, their even harmonics (and the mean)
    /// have opposite signs. Comparing the even harmonics would make the objective jump
    /// between the two and defeat any gradient method, so only the odd harmonics enter; the
    /// offset `F0` is then fixed by the mean force (see [`fit_output_error`]).
    pub fn residuals(&self, p: &[f64]) -> Vec<f64> {
        let h = self.harmonics(p);
        let noise = self.noise.as_deref();
        let mut out = Vec::with_capacity(self.k_max + 1);
        for k in (1..=self.k_max).step_by(2) {
            let d = self.measured[k] - h[k];
            let w = super::linear::row_weight(noise, k);
            out.push(d.re * w);
            out.push(d.im * w);
        }
        out
    }
}

/// Finite-difference steps per parameter around `p`, relative to typical magnitudes. The
/// time stepping puts contact and stick-slip events on a grid, which makes the response
/// jitter with backlash (see the tests); the steps are 1e-4 of the typical magnitudes.
fn steps(p: &[f64], typical: &[f64; NP]) -> [f64; NP] {
    let mut h = [0.0; NP];
    for i in 0..NP {
        h[i] = 1e-4 * p[i].abs().max(typical[i]);
    }
    h
}

/// LM problem over the parameters listed in `free`; the others stay at `fixed`.
pub(crate) struct Problem<'a, 'b> {
    bench: &'b PeriodicBench<'a>,
    fixed: [f64; NP],
    free: Vec<usize>,
    p: DVector<f64>,
    r: DVector<f64>,
    typical: [f64; NP],
}

impl Problem<'_, '_> {
    fn full(&self, x: &DVector<f64>) -> [f64; NP] {
        let mut q = self.fixed;
        for (j, &i) in self.free.iter().enumerate() {
            q[i] = x[j];
        }
        q
    }

    fn jacobian_at(&self, x: &DVector<f64>, r: &DVector<f64>) -> DMatrix<f64> {
        let q = self.full(x);
        let h = steps(&q, &self.typical);
        let mut j = DMatrix::zeros(r.len(), self.free.len());
        for (col, &i) in self.free.iter().enumerate() {
            let mut qq = q;
            qq[i] += h[i];
            let rq = DVector::from_vec(self.bench.residuals(&qq));
            j.set_column(col, &((rq - r) / h[i]));
        }
        j
    }

    pub(crate) fn cost(&self) -> f64 {
        self.r.norm_squared()
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.p = x.clone();
        let q = self.full(x);
        self.r = DVector::from_vec(self.bench.residuals(&q));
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

/// Minimise over `free` from `start`; returns the solved problem.
pub(crate) fn solve<'a, 'b>(
    bench: &'b PeriodicBench<'a>,
    start: [f64; NP],
    free: &[usize],
    typical: [f64; NP],
    patience: usize,
) -> Problem<'a, 'b> {
    let mut problem = Problem { bench, fixed: start, free: free.to_vec(), p: DVector::zeros(free.len()), r: DVector::zeros(1), typical };
    let x0 = DVector::from_iterator(free.len(), free.iter().map(|&i| start[i]));
    problem.set_params(&x0);
    let (mut solved, _report) =
        LevenbergMarquardt::new().with_ftol(1e-8).with_xtol(1e-8).with_patience(patience).minimize(problem);
    // LM may end on a rejected trial point: make sure the stored state is the parameters.
    let p = solved.p.clone();
    solved.set_params(&p);
    solved.fixed = solved.full(&p);
    solved
}

/// Nelder-Mead minimisation of `f` over `n` coordinates from the origin, initial simplex
/// edge `step`, at most `max_evals` evaluations. Returns the best point and value.
pub fn nelder_mead(f: &dyn Fn(&[f64]) -> f64, n: usize, step: f64, max_evals: usize) -> (Vec<f64>, f64) {
    let mut pts: Vec<Vec<f64>> = (0..=n)
        .map(|i| {
            let mut x = vec![0.0; n];
            if i > 0 {
                x[i - 1] = step;
            }
            x
        })
        .collect();
    let mut vals: Vec<f64> = pts.iter().map(|x| f(x)).collect();
    let mut evals = n + 1;
    while evals < max_evals {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        pts = order.iter().map(|&i| pts[i].clone()).collect();
        vals = order.iter().map(|&i| vals[i]).collect();
        if (vals[n] - vals[0]).abs() <= 1e-9 * vals[0].abs().max(1e-300) {
            break;
        }
        let centroid: Vec<f64> = (0..n).map(|j| pts[..n].iter().map(|p| p[j]).sum::<f64>() / n as f64).collect();
        let along = |t: f64| -> Vec<f64> { (0..n).map(|j| centroid[j] + t * (pts[n][j] - centroid[j])).collect() };
        let xr = along(-1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            evals += 1;
            if fe < fr { (pts[n], vals[n]) = (xe, fe) } else { (pts[n], vals[n]) = (xr, fr) }
        } else if fr < vals[n - 1] {
            (pts[n], vals[n]) = (xr, fr);
        } else {
            let xc = if fr < vals[n] { along(-0.5) } else { along(0.5) };
            let fc = f(&xc);
            evals += 1;
            if fc < vals[n].min(fr) {
                (pts[n], vals[n]) = (xc, fc);
            } else {
                for i in 1..=n {
                    pts[i] = (0..n).map(|j| pts[0][j] + 0.5 * (pts[i][j] - pts[0][j])).collect();
                    vals[i] = f(&pts[i]);
                    evals += 1;
                }
            }
        }
    }
    let i = (0..=n).min_by(|&a, &b| vals[a].total_cmp(&vals[b])).unwrap_or(0);
    (pts[i].clone(), vals[i])
}

/// Series resonance `w_e` (rad/s) from the rigid form's residual: the odd harmonic (from
/// the third up) with the largest noise-weighted misfit, if it stands out (10x the noise power).
fn resonance_from_rigid_residual(prep: &Prepared, start: &DeviceParams, bench: &PeriodicBench) -> Option<f64> {
    let w = &prep.window;
    let k_max = bench.k_max;
    let cols = super::linear::rigid_columns(w, &prep.s_harm[..=k_max], &prep.velocity_m_s);
    let theta = [start.inertance_kg, start.damping_ns_per_m, start.motor_friction_n + start.flywheel_friction_n, start.load_cell_offset_n];
    let noise = bench.noise.as_ref()?;
    let mut best: Option<(f64, usize)> = None;
    for k in (3..=k_max).step_by(2) {
        let model: Complex64 = cols.iter().zip(&theta).map(|(c, t)| c[k] * *t).sum();
        let score = (prep.f_harm[k] - model).norm_sqr() / noise[k];
        if best.is_none_or(|b| score > b.0) {
            best = Some((score, k));
        }
    }
    best.filter(|b| b.0 > 10.0).map(|(_, k)| w.omega(k))
}

/// `|Z|^2` of the series connection of `k_e` with `b s^2 + c s` at `s = i w`.
pub fn series_stiffness2(b: f64, c: f64, k: f64, w: f64) -> f64 {
    let z = Complex64::new(-b * w * w, c * w);
    (z * k / (z + k)).norm_sqr()
}

/// Pre-roll cycles so that the series resonance (decay rate `c / 2b`) has died out.
pub fn preroll_cycles(b: f64, c: f64, frequency_hz: f64) -> usize {
    let tau = if c > 0.0 { 2.0 * b / c } else { f64::INFINITY };
    ((4.0 * tau * frequency_hz).ceil() as usize).clamp(1, 30)
}

/// Half-gaps tried when the backlash search starts, m.
const DELTA_GRID_M: [f64; 14] =
    [0.005e-3, 0.01e-3, 0.02e-3, 0.03e-3, 0.04e-3, 0.05e-3, 0.06e-3, 0.08e-3, 0.1e-3, 0.12e-3, 0.15e-3, 0.2e-3, 0.25e-3, 0.3e-3];

/// Fit the full model, starting from `start` (usually the rigid-form solution).
///
/// Backlash impacts make the simulated response an erratic function of the parameters far
/// from the optimum (the impact velocity depends on the ringing left by the previous impact),
/// so the fit is staged: (1) `b, c, f, C` without backlash, a smooth problem; (2) for each
/// half-gap of a grid, a short refit of `b, c, f, C`, keeping the best; (3) all five from
/// there, inside the optimum's smooth basin. `F0` (which does not enter the odd harmonics)
/// is the mean force minus the model's mean.
///
/// `fit_inertance = false` keeps `b` at the start value (a take whose inertial force is
/// below the noise still shows friction, damping and the elastic and gap transitions).
pub fn fit_output_error(
    prep: &Prepared,
    rig: &RigConstants,
    start: &DeviceParams,
    fit_inertance: bool,
    opts: &FitOptions,
) -> Result<OutputErrorFit, FitError> {
    let f = prep.window.fundamental_hz();
    let omega = prep.omega();
    let b0 = start.inertance_kg.max(1e-3);
    let pre = preroll_cycles(b0, start.damping_ns_per_m, f);
    let mut bench = PeriodicBench::new(prep, rig, pre, opts.flywheel_friction_share);
    // Effective noise (displacement noise through the dynamic stiffness), first with the
    // rigid-form stiffness, after the grid with the series spring of the best grid point.
    let (b_r, c_r) = (start.inertance_kg, start.damping_ns_per_m);
    bench.noise = prep.effective_noise(|w| super::linear::rigid_stiffness2(b_r, c_r, w));
    let c_start = 0.01 / (b0 * omega * omega);
    // The rigid form confuses friction with damping when a dead band is present (its f can
    // even come out negative): start friction at least at 5 % of the force amplitude.
    let force_amplitude = 2.0 * prep.f_harm.get(1).map(|c| c.norm()).unwrap_or(0.0) / prep.window.len as f64;
    let f_start = (start.motor_friction_n + start.flywheel_friction_n).abs().max(0.05 * force_amplitude);
    let noise_n = prep.force_noise_std().unwrap_or(1.0).max(1e-6);
    let typical = [
        b0,
        start.damping_ns_per_m.abs().max(1.0),
        f_start.abs().max(1.0),
        c_start,
        noise_n,
        0.01 * prep.amplitude_m.max(1e-4),
    ];
    // Stage 1: a grid in (half-gap, compliance) with b, c, f of the start (the response is
    // too erratic in these two far from the optimum for a gradient method). The compliance
    // sets the series resonance `w_e = sqrt(k_e / b)`, which the friction reversals and the
    // impacts ring at: the harmonic where the rigid form's residual peaks locates it, and a
    // fine grid around that value (the basin is narrow in `C`) joins a coarse one.
    let mut compliances: Vec<f64> =
        [0.003, 0.01, 0.02, 0.04, 0.07, 0.12, 0.2, 0.35].iter().map(|r| r / (b0 * omega * omega)).collect();
    if let Some(w_e) = resonance_from_rigid_residual(prep, start, &bench) {
        let c_e = 1.0 / (b0 * w_e * w_e);
        compliances.extend([0.6, 0.7, 0.8, 0.9, 1.0, 1.12, 1.25, 1.4, 1.6].iter().map(|m| m * c_e));
    }
    let free: Vec<usize> = if fit_inertance { vec![0, 1, 2, 3, 5] } else { vec![1, 2, 3, 5] };
    let col_of = |i: usize| free.iter().position(|&x| x == i);
    let grid_search = |bench: &PeriodicBench, bcf: [f64; 3]| -> Vec<(f64, [f64; NP])> {
        let mut grid: Vec<(f64, [f64; NP])> = Vec::new();
        for &delta in std::iter::once(&0.0).chain(DELTA_GRID_M.iter()) {
            if delta > 0.5 * prep.amplitude_m {
                break;
            }
            for &compliance in &compliances {
                let q = [bcf[0], bcf[1], bcf[2], compliance, 0.0, delta];
                let cost: f64 = bench.residuals(&q).iter().map(|v| v * v).sum();
                if cost.is_finite() {
                    grid.push((cost, q));
                }
            }
        }
        grid.sort_by(|a, b| a.0.total_cmp(&b.0));
        grid
    };
    // Stage 2: LM in all five from the best few grid points; keep the best end point. Then
    // once more: a grid with the improved b, c, f (the rigid form's c and f are biased by
    // the dead band, and the grid's basin depends on them), and LM from its best points.
    let mut best: Option<([f64; NP], f64)> = None;
    let mut bcf = [start.inertance_kg, start.damping_ns_per_m, f_start];
    for round in 0..2 {
        let grid = grid_search(&bench, bcf);
        if let (0, Some((_, q))) = (round, grid.first()) {
            let (b, c, k) = (q[0], q[1], 1.0 / q[3].abs().max(1e-30));
            bench.noise = prep.effective_noise(|w| series_stiffness2(b, c, k, w));
        }
        for (_, q) in grid.iter().take(3) {
            let mut q = *q;
            if q[5] == 0.0 {
                q[5] = 1e-3 * DELTA_GRID_M[0];
            }
            let solved = solve(&bench, q, &free, typical, 8);
            if best.as_ref().is_none_or(|b| solved.cost() < b.1) {
                best = Some((solved.fixed, solved.cost()));
            }
        }
        if let Some((q, _)) = &best {
            bcf = [q[0], q[1], q[2]];
        }
    }
    let bench = bench;
    let (best, best_cost) = best.ok_or_else(|| FitError::Singular("output-error fit: no finite start".into()))?;
    // Stage 3: a derivative-free polish (Nelder-Mead), which the event jitter of the
    // simulation cannot stall the way it can stall LM's finite differences.
    let (mut best, mut best_cost) = (best, best_cost);
    for _restart in 0..2 {
        let cost_of = |x: &[f64]| -> f64 {
            let mut q = best;
            for (j, &i) in free.iter().enumerate() {
                q[i] = best[i] + x[j] * typical[i].max(best[i].abs()) ;
            }
            let c: f64 = bench.residuals(&q).iter().map(|v| v * v).sum();
            if c.is_finite() { c } else { f64::INFINITY }
        };
        let (x, c) = nelder_mead(&cost_of, free.len(), 0.02, 60 * free.len());
        if c < best_cost {
            let mut q = best;
            for (j, &i) in free.iter().enumerate() {
                q[i] = best[i] + x[j] * typical[i].max(best[i].abs());
            }
            let solved = solve(&bench, q, &free, typical, 4);
            (best, best_cost) = if solved.cost() < c { (solved.fixed, solved.cost()) } else { (q, c) };
        } else {
            break;
        }
    }
    let q = best;
    let r = {
        let mut again = Problem { bench: &bench, fixed: q, free: free.to_vec(), p: DVector::zeros(free.len()), r: DVector::zeros(1), typical };
        again.set_params(&DVector::from_iterator(free.len(), free.iter().map(|&i| q[i])));
        again.r.clone()
    };
    let _ = best_cost;
    let x = DVector::from_iterator(free.len(), free.iter().map(|&i| q[i]));
    let jp = Problem { bench: &bench, fixed: q, free: free.to_vec(), p: x.clone(), r: r.clone(), typical };
    let j = jp.jacobian_at(&x, &r);
    let whitening = if prep.f_noise.is_some() { Whitening::MeasuredNoise } else { Whitening::Unknown };
    let cov = covariance(&j, &r, whitening, 1.0)?;
    // F0 from the mean force: the model's mean with F0 = 0 against the measured mean.
    let mut q0 = q;
    q0[4] = 0.0;
    let h0 = bench.harmonics(&q0);
    let m = prep.window.len as f64;
    let f0 = (prep.f_harm[0].re - h0[0].re) / m;
    let f0_se = prep.f_noise.as_ref().map(|p| p[0].sqrt() / m).unwrap_or(noise_n / m.sqrt());
    let mut qf = q;
    qf[4] = f0;
    let predicted = bench.harmonics(&qf);
    let predicted_force = bench.window_force(&qf, prep.window.len, prep.window.dt_s);
    let se = |i: usize| col_of(i).map(|c| cov.se(c)).unwrap_or(f64::INFINITY);
    let compliance = Estimate::new(q[3].abs(), se(3));
    let k_e = if compliance.value > 0.0 {
        let k = 1.0 / compliance.value;
        Some(Estimate::new(k, compliance.se * k * k))
    } else {
        None
    };
    Ok(OutputErrorFit {
        b: Estimate::new(q[0], se(0)),
        c: Estimate::new(q[1], se(1)),
        f: Estimate::new(q[2].abs(), se(2)),
        k_e,
        f0: Estimate::new(f0, f0_se),
        backlash_band: Estimate::new(2.0 * q[5].abs(), 2.0 * se(5)),
        predicted,
        predicted_force,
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
        // Friction split as the fit assumes (15 % at the bearing); with all friction at the
        // motor instead, f comes out ~11 % high on this take (the split acts in the gap).
        DeviceParams {
            inertance_kg: 420.0,
            damping_ns_per_m: 2600.0,
            motor_friction_n: 51.0,
            flywheel_friction_n: 9.0,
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
        let n = ((cycles as f64 + pre) * per).round() as usize + 1;
        let s: Vec<f64> = (0..n).map(|i| amp * (2.0 * std::f64::consts::PI * freq * i as f64 / fs).sin()).collect();
        let r = simulate_bench(p, &rig, 1.0 / fs, &s);
        let mut g = crate::fit::testutil::gauss(seed);
        let force: Vec<f64> = r.force_n.iter().map(|f| f + noise * g()).collect();
        let start = (pre * per).round() as usize;
        let len = (cycles as f64 * per).round() as usize;
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / fs };
        Prepared::new(w, start, s[start..start + len].to_vec(), force[start..start + len].to_vec(), 0.0, 200.0)
    }

    #[test]
    fn recovers_stiffness_and_backlash_from_a_simulated_take() {
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 6, 2.0, 11);
        let rig = RigConstants::default();
        // Start where the pipeline starts: the rigid-form linear fit of the same window.
        let rigid = crate::fit::linear::fit_rigid(&prep.window, &prep.s_harm, &prep.velocity_m_s, &prep.f_harm, prep.f_noise.clone()).unwrap();
        let start = DeviceParams {
            inertance_kg: rigid.b(),
            damping_ns_per_m: rigid.c(),
            motor_friction_n: rigid.f(),
            flywheel_friction_n: 0.0,
            series_stiffness_n_per_m: f64::INFINITY,
            backlash_half_m: 0.0,
            load_cell_offset_n: rigid.f0(),
            vmi: None,
        };
        eprintln!("rigid start {start:?}");
        let fit = fit_output_error(&prep, &rig, &start, true, &FitOptions::default()).unwrap();
        let k = fit.k_e.unwrap();
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 0.02, "b {:?}", fit.b);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.05, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.1, "f {:?}", fit.f);
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 0.15, "k_e {k:?}");
        assert!((fit.backlash_band.value - 2.0 * p.backlash_half_m).abs() < 0.02e-3, "{:?}", fit.backlash_band);
        assert!((fit.f0.value - p.load_cell_offset_n).abs() < 1.0, "{:?}", fit.f0);
        // Budget: two rounds of the (gap, compliance) grid (15 x 17), six LM polishes and two
        // Nelder-Mead restarts of at most 300 simulations each.
        assert!(fit.evaluations < 2000, "{} simulations", fit.evaluations);
    }

    #[test]
    fn forward_difference_jacobian_agrees_with_central_differences() {
        // Without backlash the simulated response is smooth in b, c, f and the forward
        // differences of the LM agree with central ones. (With backlash impacts it jitters at
        // the 1e-4 scale; that is why the fit grids the gap and compliance before LM. The
        // compliance sets how long the motor sticks at each reversal, an event on the time
        // grid: its forward and central differences differ by ~10 %, measured, not asserted.)
        let p = DeviceParams { backlash_half_m: 0.0, ..truth() };
        let prep = take(&p, 0.008, 1.0, 3, 1.0, 5);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, 3, 0.0);
        let x = [p.inertance_kg, p.damping_ns_per_m, p.motor_friction_n, 1.0 / p.series_stiffness_n_per_m, -6.0, 0.0];
        let typical = [400.0, 2000.0, 50.0, 1e-6, 1.0, 1e-5];
        let free = vec![0usize, 1, 2];
        let xv = DVector::from_iterator(3, free.iter().map(|&i| x[i]));
        let r = DVector::from_vec(bench.residuals(&x));
        let problem = Problem { bench: &bench, fixed: x, free: free.clone(), p: xv.clone(), r: r.clone(), typical };
        let j = problem.jacobian_at(&xv, &r);
        let h = steps(&x, &typical);
        for (col, &i) in free.iter().enumerate() {
            let (mut a, mut b) = (x, x);
            a[i] += h[i];
            b[i] -= h[i];
            let ra = bench.residuals(&a);
            let rb = bench.residuals(&b);
            let central: Vec<f64> = ra.iter().zip(&rb).map(|(u, v)| (u - v) / (2.0 * h[i])).collect();
            let num: f64 = central.iter().zip(j.column(col).iter()).map(|(c, f)| (c - f).powi(2)).sum::<f64>().sqrt();
            let den: f64 = central.iter().map(|c| c * c).sum::<f64>().sqrt();
            assert!(num <= 0.02 * den, "parameter {i}: |J_fd - J_cd| = {num} of {den}");
        }
    }
}
