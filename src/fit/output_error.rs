//! The full model of model.md (series stiffness, friction, offset, backlash) by output-error
//! least squares: simulate the bench against the measured displacement, compare forces,
//! minimise with Levenberg-Marquardt (`levenberg-marquardt` crate), start from rigid form R.
//!
//! Where the comparison happens. The take is periodic, so its steady state is one cycle: the
//! band-limited periodic displacement of the window (its harmonics `0..=K`, noise-free) is
//! resampled exactly onto `P` points per cycle (a power of two: the simulated cycle's
//! transform is then a radix-2 FFT), the simulator runs from rest, starting where the window
//! starts, until the start-up transient of the series resonance has decayed (see
//! [`preroll_cycles`]), and the force of the last one or two cycles, averaged, is compared
//! with the measured force harmonic by harmonic, each weighted by the force noise measured
//! around it. This is the output error of the whole window at the cost of simulating a few
//! cycles, its residuals are independent (see `uncertainty`), and the measurement noise of
//! `S` does not enter the simulated force (a raw `S` would put `k_e` times its noise into it).
//!
//! Parameters: `b, c, f, C = 1/k_e, F0, delta` and the friction split `f_w / f`, and for a
//! free VMI flywheel (VF) the sliders' shape of `vmi::VmiShape` (stages 0 and 6 of
//! [`fit_output_error`]); `C` and `delta` enter as absolute values (the
//! physical range is `>= 0` and LM may step across zero). The compliance `C` is used instead
//! of `k_e` because the rigid limit is `C = 0`, a regular point. The Jacobian is by forward
//! differences of the simulation (the simulator is not differentiable in closed form at the
//! contact events; the steps are checked against central differences in the tests).

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use rustfft::num_complex::Complex64;

use super::uncertainty::{Estimate, RerunCase, SimulatedFit};
use super::vmi::{SliderStops, VmiShape};
use super::{FitError, FitOptions, InertancePoint, Prepared};
use crate::model::{
    BenchOptions, BenchState, DeviceParams, integration_step_s, lanes_side_by_side, simulate_bench_force_with,
    simulate_bench_forces_from, simulate_bench_with,
};
use crate::profile::{self, Stage};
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
    /// Fitted share `f_w / f` of the friction at the flywheel bearing (`None`: held at the
    /// assumed one, the flywheel having no inertia to tell).
    pub flywheel_friction_share: Option<Estimate>,
    /// Model force harmonics of the window (`0..=K`, window normalisation).
    pub predicted: Vec<Complex64>,
    /// The model force on the window's samples (simulated cycle, periodically extended).
    pub predicted_force: Vec<f64>,
    /// That simulated cycle: the settled periodic motion the fit compared, on the plan's equally
    /// spaced phases from the window's start (F0 included; see [`cycle_on_samples`]).
    pub predicted_cycle: Vec<f64>,
    /// Free VMI flywheels: the quasi-static `b(omega)` at the speed nodes, and its time average
    /// over the window (the take's effective inertance; `b` is then the one at the inner stop).
    pub b_omega: Option<(Vec<InertancePoint>, Estimate)>,
    /// The fitted slider shape, where the force needed the sliders (`None`: held at the inner stop).
    pub sliders: Option<VmiShape>,
    /// Simulations run.
    pub evaluations: usize,
    pub reduced_chi2: f64,
}

/// Simulated points per period of the highest compared harmonic (before rounding up to a
/// power of two, and at most the data rate): 2 would be Nyquist; the friction and contact
/// events fall between the points and are located by interpolation.
const POINTS_PER_HARMONIC: usize = 6;

/// Integration steps of a triangle take's fine simulation (LM, the settled pre-roll, the standard
/// errors; not the grid's and the polish's ranking) per step the simulator picks for a sine
/// ([`step_refinement`]). At a triangle's reversal the velocity jumps, the flywheel crosses the
/// backlash gap and strikes the other face hard, and the simulator restarts with a first-order
/// step after each contact: with the sines' step that error left the VF triangle takes of the
/// thesis campaigns at reduced chi-squares of 10-750 (Enco-tri10-0.5: 22), a model error that no
/// search removed, and about a third of them flagged `model_misfit`. Seeds 1-6, with half the
/// step: ok takes 1045 -> 1075 (4-8 VF triangles a seed flagged -> ok, one the other way), b's
/// p90 error 0.27-0.31 -> 0.22-0.29 %, f's 0.44-0.84 -> 0.47-0.75 %; the fit's simulated steps
/// +3.3 % (seed 1). Halved in the ranking as well: ok 1077, steps +8.3 %; a quarter of the step
/// everywhere: ok 1080, steps +25 %.
pub const TRIANGLE_STEP_REFINEMENT: usize = 2;

/// Integration steps per simulator-picked step for a take driven by `wave`.
fn step_refinement(wave: crate::runname::Wave) -> usize {
    if wave == crate::runname::Wave::Tri { TRIANGLE_STEP_REFINEMENT } else { 1 }
}

/// Fewest integration steps per cycle of the simulation LM and the standard errors use (the
/// grid's ranking keeps the plan's points). At 5-10 Hz the plan has 128-256 points per cycle,
/// and a backlash contact at 0.2-0.3 m/s closes the 0.2 mm gap within one step: on the thesis
/// campaign the reduced chi-square at the plan step's optimum was 900-8000 with the step cut
/// eightfold, and the takes that the frame followed ended `model_misfit` (CF-sin3-10,
/// CF-sin8-5, CF-sin5-10, CF-sin10-5: 58-227) although the search had found the truth's basin.
/// With 1024 steps (the 2 Hz takes' resolution) they reach 1-18 and are `ok`; the fit's time
/// stays the same (fewer takes need a second search).
const FINE_STEPS_PER_CYCLE: usize = 1024;

/// Most sampled phases a cycle of the fine simulation takes (`SimPlan::on_window_phases`).
const WINDOW_PHASES_CAP: usize = 2048;

/// Most harmonics the output-error fit compares.
pub const OE_HARMONICS: usize = 256;

/// Number of parameters: b, c, f, C, F0, delta, the share `f_w / f` of the friction at the
/// flywheel bearing, and the shape of a free VMI flywheel (`vmi::VmiShape`: `b_max - b_min`,
/// `w_on`, `w_full - w_on`, `c_s / k_s`; `b` is then the inertance at the inner stop). The shape
/// enters only on a bench with sliders (`PeriodicBench::with_sliders`) and stays zero elsewhere.
const NP: usize = 7 + super::vmi::SHAPE_LEN;

/// Index of the first VMI shape entry in the parameter vector.
const SHAPE: usize = 7;

/// How one evaluation simulates the steady state: `points` samples per cycle (a power of
/// two, so that the cycle's transform is a radix-2 FFT), `pre` cycles of pre-roll from rest,
/// then `avg` cycles whose average is compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimPlan {
    pub points: usize,
    pub pre: usize,
    pub avg: usize,
    /// Fewest integration steps per cycle (substeps between the points where `points` is
    /// fewer; the simulator may take more, see `model::bench::substeps_per_sample`).
    pub min_steps: usize,
}

impl SimPlan {
    /// The plan for a window whose compared harmonics go up to `k_max`: `oversampling`
    /// points per period of the highest harmonic, rounded up to a power of two, but never
    /// more than the data rate rounded up to one (the simulator is L-stable and treats modes
    /// faster than its step quasi-statically, which is what they are at low speed).
    pub fn new(prep: &Prepared, k_max: usize, oversampling: usize, pre: usize, avg: usize) -> SimPlan {
        let w = &prep.window;
        let per = (w.len as f64 / w.n_cycles as f64).round() as usize;
        let points = (oversampling * (k_max + 1)).min(per).max(2 * k_max + 2).next_power_of_two();
        SimPlan { points, pre, avg: avg.clamp(1, w.n_cycles.max(1)), min_steps: points }
    }

    /// The same plan with at least `steps` integration steps per cycle.
    pub fn with_min_steps(self, steps: usize) -> SimPlan {
        SimPlan { min_steps: steps, ..self }
    }

    /// The same plan simulated at the phases of the cycle on which the window's samples fall,
    /// where there are at most `cap` of them (else unchanged).
    ///
    /// The force is point-sampled, without an anti-alias filter, so a harmonic `h` of the bench's
    /// periodic force shows in the window's harmonic bin `k` wherever `h = k (mod P)`, with
    /// `P = len / gcd(len, n_cycles)` the number of distinct phases sampled (P = 1024 at 10 Hz,
    /// 204.8 samples a cycle; 2048 at 5 Hz): the others fall between the harmonic bins. A
    /// simulated cycle of `points` samples folds `h = k (mod points)` instead. The backlash
    /// contacts of a fast take have harmonics up to the kHz, so a plan of fewer points than `P`
    /// compared the data with another model: CF-sin3-10 of the thesis campaign, started from
    /// the truth with 128 points, ended at a reduced chi-square of 17.6 and f -16 %; at its
    /// 1024 phases 0.53 and f -2.4 %. With the window's phases the model's harmonics alias as
    /// the measurement's do, exactly; past `cap` (a measured, non-commensurate period; the
    /// slow takes, whose force has no such harmonics) the plan keeps its points.
    pub fn on_window_phases(self, prep: &Prepared, cap: usize) -> SimPlan {
        let phases = prep.window.sampled_phases();
        let commensurate = prep.mismatch == 0.0;
        if commensurate && phases <= cap && phases > 2 * compared_harmonics(prep) {
            SimPlan { points: phases, ..self }
        } else {
            self
        }
    }

    /// Simulated steps per evaluation.
    pub fn steps(&self) -> usize {
        (self.pre + self.avg) * self.points
    }
}

/// The steady-state simulation of one cycle and its comparison with the measurement.
#[derive(Clone)]
pub struct PeriodicBench<'a> {
    rig: &'a RigConstants,
    /// Input displacement: `pre + avg` periods of `points` samples, starting where the
    /// window starts (an upward crossing), from rest, as the MTS does: with backlash impacts
    /// the bench can settle into one of two mirror-image periodic motions (even harmonics of
    /// opposite sign), and the start decides which.
    input: Vec<f64>,
    plan: SimPlan,
    dt_sim: f64,
    /// Window length over period points: converts one-period bins to window bins.
    scale: f64,
    k_max: usize,
    measured: Vec<Complex64>,
    pub noise: Option<Vec<f64>>,
    friction_share: f64,
    /// Longest integration step, s (zero: the simulator's choice for the plan's points).
    max_step_s: f64,
    /// Integration steps per plan point for every parameter vector (zero: each its own, see
    /// [`PeriodicBench::on_one_grid`]).
    substeps: usize,
    /// Slider stops of a free VMI flywheel (configuration `VF`): the shape entries of the
    /// parameter vector then describe its sliders.
    stops: Option<SliderStops>,
    /// Integration steps per step the simulator would pick (`model::BenchOptions::refinement`).
    refinement: usize,
    pub evaluations: std::cell::Cell<usize>,
}

/// One period of the window's band-limited displacement on `points` equally spaced phases:
/// the inverse transform of its harmonics below the simulation's Nyquist frequency (exact
/// resampling of a band-limited periodic signal; harmonics above `points / 2` cannot be
/// represented on the simulation grid and are left out rather than aliased).
fn one_period(prep: &Prepared, s_harm: &[Complex64], points: usize) -> Vec<f64> {
    let ratio = points as f64 / prep.window.len as f64;
    let k_top = input_harmonics(prep, points);
    let mut half = vec![Complex64::new(0.0, 0.0); points / 2 + 1];
    half[0] = Complex64::new(s_harm[0].re * ratio, 0.0);
    for k in 1..=k_top {
        half[k] = s_harm[k] * ratio;
    }
    super::spectral::inverse_half(half, points)
}

/// The highest harmonic of the window's displacement that [`one_period`] puts on `points` phases.
fn input_harmonics(prep: &Prepared, points: usize) -> usize {
    prep.k_max.min(points / 2 - 1)
}

/// The input of a run resumed at the end of a cycle of `one`: its last sample, then `cycles`
/// periods.
fn resumed(one: &[f64], cycles: usize) -> Vec<f64> {
    cycles_after(&one[one.len() - 1..], one, cycles)
}

/// `lead` (the samples of `one` from where a run resumes), then `cycles` periods of `one`.
fn cycles_after(lead: &[f64], one: &[f64], cycles: usize) -> Vec<f64> {
    let mut input = Vec::with_capacity(cycles * one.len() + lead.len());
    input.extend_from_slice(lead);
    for _ in 0..cycles {
        input.extend_from_slice(one);
    }
    input
}

/// `pre + avg` periods of `one`, the simulation's input.
fn repeated(one: &[f64], plan: &SimPlan) -> Vec<f64> {
    let mut input = Vec::with_capacity(plan.steps() + 1);
    for _ in 0..plan.pre + plan.avg {
        input.extend_from_slice(one);
    }
    input
}

impl<'a> PeriodicBench<'a> {
    /// Set up for a window with the given simulation plan.
    pub fn new(prep: &Prepared, rig: &'a RigConstants, plan: SimPlan, friction_share: f64) -> PeriodicBench<'a> {
        let w = &prep.window;
        let k_max = compared_harmonics(prep);
        assert!(plan.points > 2 * k_max, "simulation grid too coarse for the compared harmonics");
        let input = repeated(&one_period(prep, &prep.s_harm, plan.points), &plan);
        let period_s = 1.0 / w.fundamental_hz();
        PeriodicBench {
            rig,
            input,
            plan,
            dt_sim: 1.0 / (w.fundamental_hz() * plan.points as f64),
            scale: w.len as f64 / plan.points as f64,
            k_max,
            measured: prep.f_harm.clone(),
            noise: prep.f_noise.clone(),
            friction_share,
            max_step_s: if plan.min_steps > plan.points { period_s / plan.min_steps as f64 } else { 0.0 },
            substeps: 0,
            stops: None,
            refinement: 1,
            evaluations: std::cell::Cell::new(0),
        }
    }

    /// One period of the input (the first of its `pre + avg`).
    fn one_input_period(&self) -> &[f64] {
        &self.input[..self.plan.points]
    }

    /// The same bench with `pre` cycles of pre-roll.
    fn set_preroll(&mut self, pre: usize) {
        self.plan.pre = pre;
        self.input = repeated(self.one_input_period(), &self.plan);
    }

    /// The same bench with free VMI sliders between `stops`.
    pub fn with_sliders(mut self, stops: Option<SliderStops>) -> PeriodicBench<'a> {
        self.stops = stops;
        self
    }

    /// The same bench simulating with `refinement` integration steps per step the simulator
    /// picks (see [`TRIANGLE_STEP_REFINEMENT`]).
    fn with_refinement(mut self, refinement: usize) -> PeriodicBench<'a> {
        self.refinement = refinement;
        self
    }

    fn options(&self) -> BenchOptions {
        BenchOptions {
            max_step_s: self.max_step_s,
            substeps: self.substeps,
            refinement: self.refinement,
            ..BenchOptions::default()
        }
    }

    /// The same bench simulating every parameter vector with `substeps` integration steps per
    /// point (its evaluations counted apart): LM's trial and the moved points beside it take the
    /// trial's ([`PeriodicBench::substeps_of`]), the polish's points one ([`POLISH_SUBSTEPS`]).
    /// With each point's own step, the polish's points whose compliance crossed a step count ran
    /// alone beside the others' lanes (9 % of the polish's steps, at ten times a lane's cost per
    /// step) and their cost jumped with it (thesis campaigns, seeds 1-6, with the start's step
    /// for all: fit 0.5-4 % faster, ok takes 1037 as before, median and p90 errors of b, c, f
    /// and k_e within the seeds' spread of each other).
    fn on_one_grid(&self, substeps: usize) -> PeriodicBench<'a> {
        let mut one = self.clone();
        one.substeps = substeps;
        one.evaluations.set(0);
        one
    }

    /// [`PeriodicBench::options`] for a simulation on `len` input samples, recording the forces
    /// of the compared cycles only (the last `avg`, all that [`PeriodicBench::cycle_of`] reads).
    fn options_for(&self, len: usize) -> BenchOptions {
        BenchOptions { record_from_sample: len.saturating_sub(self.plan.avg * self.plan.points), ..self.options() }
    }

    /// The time average of the inertance over the compared cycles of `p`'s simulation from rest
    /// (the plan's pre-roll), kg: a free VMI flywheel's sliders lag the speed, so this is not the
    /// average of the quasi-static law `b(omega)` over the speeds (see [`vmi_inertance`]).
    fn mean_inertance_kg(&self, p: &[f64]) -> f64 {
        self.evaluations.set(self.evaluations.get() + 1);
        let response = simulate_bench_with(&self.device(p), self.rig, self.dt_sim, &self.input, &self.options(), None);
        mean_of(&response.inertance_kg[self.input.len().saturating_sub(self.plan.avg * self.plan.points)..])
    }

    /// The integration step the simulation of `p` takes, s.
    pub fn integration_step_s(&self, p: &[f64]) -> f64 {
        integration_step_s(&self.device(p), self.rig, self.dt_sim, &self.options())
    }

    /// Device parameters of a parameter vector `[b, c, f, C, F0, delta, f_w / f, shape..]`
    /// (without the share, the one this bench was set up with; without the shape, no sliders).
    pub fn device(&self, p: &[f64]) -> DeviceParams {
        let f = p[2].abs();
        // Like `C` and `delta`, the share and the inertance enter as their absolute values, so
        // that LM stepping across zero comes back (clamped at zero it stalled there, with the
        // gradient gone).
        let share = friction_share_of(p.get(6).copied().unwrap_or(self.friction_share));
        let compliance = p[3].abs();
        DeviceParams {
            inertance_kg: p[0].abs(),
            damping_ns_per_m: p[1].max(0.0),
            motor_friction_n: f * (1.0 - share),
            flywheel_friction_n: f * share,
            series_stiffness_n_per_m: if compliance > 0.0 { 1.0 / compliance } else { 1e15 },
            backlash_half_m: p[5].abs(),
            load_cell_offset_n: p[4],
            vmi: self.stops.and_then(|stops| {
                let shape = p.get(SHAPE..SHAPE + super::vmi::SHAPE_LEN)?;
                VmiShape::from_vector(p[0], shape).to_params(self.rig.transmission_rad_per_m(), &stops)
            }),
        }
    }

    /// Force harmonics `0..=K` of the simulated steady-state cycle, in window normalisation.
    /// (The transform of the average of the last `avg` cycles: its bin `k` is bin `k avg`
    /// of their concatenation over `avg`, at a quarter of the cost or less.)
    pub fn harmonics(&self, p: &[f64]) -> Vec<Complex64> {
        self.evaluations.set(self.evaluations.get() + 1);
        self.harmonics_of_cycle(&self.cycle_force(p))
    }

    /// Harmonics `0..=K` of one simulated cycle, in window normalisation.
    pub fn harmonics_of_cycle(&self, cycle: &[f64]) -> Vec<Complex64> {
        super::spectral::lower_bins(cycle, self.k_max + 1, self.scale)
    }

    /// The simulated steady state averaged over the last `avg` cycles, one cycle long
    /// (sample 0 = start of a window cycle).
    pub fn cycle_force(&self, p: &[f64]) -> Vec<f64> {
        self.count_preroll(self.input.len(), p);
        let options = self.options_for(self.input.len());
        self.cycle_of(&simulate_bench_force_with(&self.device(p), self.rig, self.dt_sim, &self.input, &options))
    }

    /// Count the pre-roll steps of a simulation of `p` on `len` input samples, all but the
    /// compared cycles' (`BENCHPROC_PROFILE`, see `profile::count_preroll`).
    fn count_preroll(&self, len: usize, p: &[f64]) {
        if profile::enabled() {
            let substeps = self.substeps_of(p);
            let compared = self.plan.avg * self.plan.points;
            profile::count_preroll((len.saturating_sub(compared + 1) * substeps) as u64);
        }
    }

    /// The average of the last `avg` cycles of a simulated force (recorded from them on, or from
    /// the start).
    fn cycle_of(&self, force: &[f64]) -> Vec<f64> {
        let (points, avg) = (self.plan.points, self.plan.avg);
        let last = &force[force.len() - avg * points..];
        let mut cycle = last[..points].to_vec();
        for c in 1..avg {
            for (acc, v) in cycle.iter_mut().zip(&last[c * points..(c + 1) * points]) {
                *acc += v;
            }
        }
        // One cycle is its own average; over a power of two (two cycles, or four) the product with
        // the reciprocal is the quotient exactly (both are `v` scaled by a power of two, rounded
        // once), at a fraction of a division's cost: this ran once per simulation, 2 % of a fit.
        if avg.is_power_of_two() {
            if avg > 1 {
                let inv = 1.0 / avg as f64;
                cycle.iter_mut().for_each(|v| *v *= inv);
            }
        } else {
            cycle.iter_mut().for_each(|v| *v /= avg as f64);
        }
        cycle
    }

    /// The simulated cycle on `len` window samples of step `dt` (linear interpolation in phase).
    pub fn window_force(&self, p: &[f64], len: usize, dt: f64) -> Vec<f64> {
        self.window_force_of_cycle(&self.cycle_force(p), len, dt)
    }

    /// One simulated cycle on `len` window samples of step `dt`.
    pub fn window_force_of_cycle(&self, cycle: &[f64], len: usize, dt: f64) -> Vec<f64> {
        let points = self.plan.points;
        cycle_on_samples(&cycle[..points], self.dt_sim * points as f64, len, dt)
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
        self.residuals_of(&self.harmonics(p))
    }

    /// [`PeriodicBench::residuals`] of several parameter vectors, simulated together in batches
    /// of [`BATCH`] (see `model::bench::simulate_bench_forces`; the same numbers).
    pub fn residuals_many(&self, ps: &[[f64; NP]]) -> Vec<Vec<f64>> {
        self.residuals_on_input(ps, &self.input, None)
    }

    /// [`PeriodicBench::residuals_many`] on `input` (`pre + avg` cycles, and a sample before
    /// them where the runs resume from `start`).
    fn residuals_on_input(&self, ps: &[[f64; NP]], input: &[f64], start: Option<&BenchState>) -> Vec<Vec<f64>> {
        self.residuals_and_ends(ps, input, start, self.substeps).0
    }

    /// [`PeriodicBench::residuals_on_input`] with `substeps` integration steps per point for all
    /// (see [`PeriodicBench::simulated_on_input`]), and the states where the simulations ended.
    fn residuals_and_ends(
        &self,
        ps: &[[f64; NP]],
        input: &[f64],
        start: Option<&BenchState>,
        substeps: usize,
    ) -> (Vec<Vec<f64>>, Vec<BenchState>) {
        let (cycles, ends) = self.simulated_on_input(ps, input, start, substeps);
        (cycles.iter().map(|c| self.residuals_of_cycle(c)).collect(), ends)
    }

    /// The integration steps per point that the simulation of `p` takes.
    fn substeps_of(&self, p: &[f64]) -> usize {
        (self.dt_sim / self.integration_step_s(p)).round() as usize
    }

    /// An LM trial at `q` with the moved points `companions` of its next Jacobian beside it in the
    /// lanes, all with the integration step of `q` (see `Problem::set_params`): residuals, `q`'s
    /// first, and where the runs ended.
    fn trial_runs(
        &self,
        q: &[f64; NP],
        companions: &[[f64; NP]],
        input: &[f64],
        start: Option<&BenchState>,
    ) -> (Vec<Vec<f64>>, Vec<BenchState>) {
        let points: Vec<[f64; NP]> = std::iter::once(*q).chain(companions.iter().copied()).collect();
        self.residuals_and_ends(&points, input, start, self.substeps_of(q))
    }

    /// The simulated cycles ([`PeriodicBench::cycle_force`]) of several parameter vectors,
    /// simulated together in batches of [`BATCH`].
    pub fn cycles_many(&self, ps: &[[f64; NP]]) -> Vec<Vec<f64>> {
        self.cycles_on_input(ps, &self.input, None)
    }

    /// [`PeriodicBench::cycles_many`] on `input` (see [`PeriodicBench::residuals_on_input`]).
    fn cycles_on_input(&self, ps: &[[f64; NP]], input: &[f64], start: Option<&BenchState>) -> Vec<Vec<f64>> {
        self.simulated_on_input(ps, input, start, self.substeps).0
    }

    /// [`PeriodicBench::cycles_on_input`] with `substeps` integration steps per point for all
    /// (zero: each vector's own, see [`PeriodicBench::on_one_grid`]), and the states where the
    /// simulations ended.
    fn simulated_on_input(
        &self,
        ps: &[[f64; NP]],
        input: &[f64],
        start: Option<&BenchState>,
        substeps: usize,
    ) -> (Vec<Vec<f64>>, Vec<BenchState>) {
        self.evaluations.set(self.evaluations.get() + ps.len());
        let devices: Vec<DeviceParams> = ps.iter().map(|p| self.device(p)).collect();
        let options = BenchOptions { substeps, ..self.options_for(input.len()) };
        let mut out: Vec<Vec<f64>> = vec![Vec::new(); ps.len()];
        let mut out_ends: Vec<Option<BenchState>> = vec![None; ps.len()];
        for chunk in self.by_substeps(&devices, (0..ps.len()).collect()).chunks(BATCH) {
            chunk.iter().for_each(|&i| self.count_preroll(input.len(), &ps[i]));
            let batch: Vec<DeviceParams> = chunk.iter().map(|&i| devices[i].clone()).collect();
            let inputs = vec![input; chunk.len()];
            let starts = start.map(|s| vec![*s; chunk.len()]);
            let (forces, ends) =
                simulate_bench_forces_from(&batch, &inputs, starts.as_deref(), self.rig, self.dt_sim, &options);
            for ((&i, force), end) in chunk.iter().zip(&forces).zip(ends) {
                out[i] = self.cycle_of(force);
                out_ends[i] = Some(end);
            }
        }
        (out, out_ends.into_iter().map(|e| e.expect("every vector simulated")).collect())
    }

    /// `members` (indices of `devices`) ordered by the integration step each takes, stably, so
    /// that the batches cut from them advance together: `simulate_bench_forces` splits a batch
    /// by substeps, and a grid's points differ in compliance and so in substeps (a batch of eight
    /// in arrival order fell apart into groups of one to three, a sixth of the grid's steps alone,
    /// at about four times the cost per step of a lane).
    fn by_substeps(&self, devices: &[DeviceParams], mut members: Vec<usize>) -> Vec<usize> {
        let options = self.options();
        let step: Vec<f64> = devices.iter().map(|d| integration_step_s(d, self.rig, self.dt_sim, &options)).collect();
        members.sort_by(|&a, &b| step[a].total_cmp(&step[b]));
        members
    }

    /// The averaged cycles ([`PeriodicBench::cycle_of`]) of runs on inputs of their own (one
    /// plan's points per cycle; runs with inputs of one length are simulated together, in batches
    /// of [`BATCH`]), in order; from rest, or all resumed from `start` (their inputs then begin
    /// with the sample before the first cycle).
    fn cycles_on(&self, runs: &[(Vec<f64>, [f64; NP])], start: Option<&BenchState>) -> Vec<Vec<f64>> {
        self.evaluations.set(self.evaluations.get() + runs.len());
        let mut out: Vec<Vec<f64>> = vec![Vec::new(); runs.len()];
        let mut lengths: Vec<usize> = runs.iter().map(|(input, _)| input.len()).collect();
        lengths.sort_unstable();
        lengths.dedup();
        let all: Vec<DeviceParams> = runs.iter().map(|(_, q)| self.device(q)).collect();
        for len in lengths {
            let members: Vec<usize> = (0..runs.len()).filter(|&i| runs[i].0.len() == len).collect();
            for chunk in self.by_substeps(&all, members).chunks(BATCH) {
                chunk.iter().for_each(|&i| self.count_preroll(len, &runs[i].1));
                let devices: Vec<DeviceParams> = chunk.iter().map(|&i| all[i].clone()).collect();
                let inputs: Vec<&[f64]> = chunk.iter().map(|&i| runs[i].0.as_slice()).collect();
                let starts = start.map(|s| vec![*s; chunk.len()]);
                let (forces, _) = simulate_bench_forces_from(
                    &devices,
                    &inputs,
                    starts.as_deref(),
                    self.rig,
                    self.dt_sim,
                    &self.options_for(len),
                );
                for (&i, force) in chunk.iter().zip(&forces) {
                    out[i] = self.cycle_of(force);
                }
            }
        }
        out
    }

    /// Whitened residual rows of a simulated cycle.
    pub fn residuals_of_cycle(&self, cycle: &[f64]) -> Vec<f64> {
        self.residuals_of(&self.harmonics_of_cycle(cycle))
    }

    /// Whitened residual rows of simulated force harmonics `h`.
    fn residuals_of(&self, h: &[Complex64]) -> Vec<f64> {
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

    /// Sum of squared whitened differences of a simulated cycle's even harmonics `2..=K` from the
    /// measured ones (those the fit leaves out, see [`PeriodicBench::residuals`]).
    fn even_cost(&self, cycle: &[f64]) -> f64 {
        let h = self.harmonics_of_cycle(cycle);
        let noise = self.noise.as_deref();
        (2..=self.k_max)
            .step_by(2)
            .map(|k| ((self.measured[k] - h[k]) * super::linear::row_weight(noise, k)).norm_sqr())
            .sum()
    }

    /// Number of whitened residual rows: real and imaginary parts of the odd harmonics.
    pub fn rows(&self) -> usize {
        2 * (1..=self.k_max).step_by(2).count()
    }

    /// Sums of squared whitened residuals (infinite where the simulation is not finite) of
    /// several parameter vectors, simulated together in batches.
    pub fn costs(&self, ps: &[[f64; NP]]) -> Vec<f64> {
        self.residuals_many(ps).iter().map(|r| cost_of(r)).collect()
    }

    /// The cost at `p` from rest (one simulation alone) and the state where it ended, the last
    /// sample of a cycle, to resume others from ([`PeriodicBench::costs_resumed`]).
    fn cost_and_end(&self, p: &[f64; NP]) -> (f64, BenchState) {
        let (r, ends) = self.residuals_and_ends(std::slice::from_ref(p), &self.input, None, self.substeps);
        (cost_of(&r[0]), ends[0])
    }

    /// The input of a run resumed where another ended: the last sample of a cycle, then
    /// `pre + avg` cycles.
    fn resumed_input(&self, pre: usize) -> Vec<f64> {
        resumed(self.one_input_period(), pre + self.plan.avg)
    }

    /// [`PeriodicBench::costs`] of runs resumed from `start` (see `model::BenchState`) with `pre`
    /// cycles of pre-roll, in batches of [`BATCH`].
    fn costs_resumed(&self, ps: &[[f64; NP]], start: &BenchState, pre: usize) -> Vec<f64> {
        self.residuals_on_input(ps, &self.resumed_input(pre), Some(start)).iter().map(|r| cost_of(r)).collect()
    }
}

/// Sum of squares of whitened residuals, infinite when not finite.
fn cost_of(r: &[f64]) -> f64 {
    let c: f64 = r.iter().map(|v| v * v).sum();
    if c.is_finite() { c } else { f64::INFINITY }
}

/// The friction split `f_w / f` of parameter entry `p`: its absolute value reflected at 1 (a
/// triangle wave in `p`), so that LM stepping beyond either end of `[0, 1]` comes back (clamped,
/// the gradient was gone there: a VF take's LM ended with the entry at 1.6e7).
pub fn friction_share_of(p: f64) -> f64 {
    let s = p.abs() % 2.0;
    if s > 1.0 { 2.0 - s } else { s }
}

/// The periodic series of one cycle `cycle` (its points equally spaced over `per` seconds)
/// on `len` samples `dt` apart, by linear interpolation in phase.
pub fn cycle_on_samples(cycle: &[f64], per: f64, len: usize, dt: f64) -> Vec<f64> {
    let points = cycle.len();
    // The phase's whole and fractional parts by conversions to integers, which equal `trunc` and
    // `floor` for these non-negative values below 2^52 (without SSE4.1 those two are software
    // calls, three a sample: 0.9 % of a campaign fit's CPU); `u` is below `points`, or equal to
    // it by rounding.
    (0..len)
        .map(|n| {
            let cycles = (n as f64 * dt) / per;
            let u = (cycles - (cycles as u64) as f64) * points as f64;
            let whole = u as usize;
            let a = u - whole as f64;
            let i = if whole == points { 0 } else { whole };
            let next = if i + 1 == points { 0 } else { i + 1 };
            cycle[i] * (1.0 - a) + cycle[next] * a
        })
        .collect()
}

/// Harmonics the output-error fit compares: those of the window, at most [`OE_HARMONICS`]
/// (at 0.05 Hz the 200 Hz cut-off would be 4000 harmonics, while the friction and gap
/// transitions of a slow take take a few per cent of the cycle and live in the first hundred).
pub fn compared_harmonics(prep: &Prepared) -> usize {
    prep.k_max.min(OE_HARMONICS)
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

/// The points of a forward-difference Jacobian at `q`: `q` moved by its step in each of `free`.
fn moved_points(q: &[f64; NP], free: &[usize], typical: &[f64; NP]) -> Vec<[f64; NP]> {
    let h = steps(q, typical);
    free.iter()
        .map(|&i| {
            let mut qq = *q;
            qq[i] += h[i];
            qq
        })
        .collect()
}

/// Forward-difference Jacobian of the residuals `r` at `q` in the parameters `free`; the residuals
/// at the first `known.len()` moved points are given (simulated beside the trial of `q`, see
/// [`Problem::set_params`]), the others are simulated here, on `input` from `start` as `q` was,
/// with the integration step of `q`.
fn fd_jacobian(
    bench: &PeriodicBench,
    q: &[f64; NP],
    free: &[usize],
    typical: &[f64; NP],
    r: &DVector<f64>,
    known: &[Vec<f64>],
    (input, start): (&[f64], Option<&BenchState>),
) -> DMatrix<f64> {
    let _stage = profile::enter(Stage::LmJacobian);
    let h = steps(q, typical);
    let moved = moved_points(q, free, typical);
    let rest = bench.residuals_and_ends(&moved[known.len()..], input, start, bench.substeps_of(q)).0;
    let mut j = DMatrix::zeros(r.len(), free.len());
    for ((col, &i), rq) in free.iter().enumerate().zip(known.iter().cloned().chain(rest)) {
        j.set_column(col, &((DVector::from_vec(rq) - r) / h[i]));
    }
    j
}

/// Moved points of the next Jacobian simulated beside each LM trial point (see
/// [`Problem::set_params`]): as many as fill the lanes that advance at about the cost of one
/// simulation (seven of eight where the processor has AVX2, three of four elsewhere).
fn speculated_columns() -> usize {
    lanes_side_by_side() - 1
}

/// LM problem over the parameters listed in `free`; the others stay at `fixed`. It declines
/// a Jacobian (which ends the minimisation) once `max_jacobians` have been computed: each
/// costs one simulation per free parameter. (Broyden's secant updates instead of most
/// finite-difference Jacobians were tried: a third fewer simulations, but LM then stalled in
/// worse basins on a quarter of the thesis campaign's 2 Hz takes.)
pub(crate) struct Problem<'a, 'b> {
    bench: &'b PeriodicBench<'a>,
    fixed: [f64; NP],
    free: Vec<usize>,
    p: DVector<f64>,
    r: DVector<f64>,
    typical: [f64; NP],
    jacobians: std::cell::Cell<usize>,
    max_jacobians: usize,
    /// The point of lowest cost evaluated.
    best: Option<Evaluated>,
    /// Residuals at the first moved points of the Jacobian at the current point, simulated with
    /// it (empty where the point was not simulated anew).
    speculated: Vec<Vec<f64>>,
    /// The input of the runs resumed from the best point's end (`None`: every run from rest).
    resumed_input: Option<Vec<f64>>,
    /// Where the current point's simulation started (`None`: from rest).
    p_start: Option<BenchState>,
    /// The first trial, simulated already ([`settle`]).
    first: Option<FirstTrial>,
}

impl<'a, 'b> Problem<'a, 'b> {
    /// `resume`: LM's later points resumed where the best one's ended, where [`lm_resumes`].
    /// `first`: the trial at `start`, where it was simulated already (used where it is that
    /// trial: its point and its moved points those of `start`, `free` and `typical`).
    fn new(
        bench: &'b PeriodicBench<'a>,
        start: [f64; NP],
        free: &[usize],
        typical: [f64; NP],
        max_jacobians: usize,
        resume: bool,
        first: Option<FirstTrial>,
    ) -> Self {
        let mut problem = Problem {
            bench,
            fixed: start,
            free: free.to_vec(),
            p: DVector::zeros(free.len()),
            r: DVector::zeros(1),
            typical,
            jacobians: std::cell::Cell::new(0),
            max_jacobians,
            best: None,
            speculated: Vec::new(),
            resumed_input: (resume && lm_resumes(bench)).then(|| bench.resumed_input(0)),
            p_start: None,
            first: first.filter(|f| f.q == start && f.moved == trial_companions(&start, free, &typical)),
        };
        let x0 = DVector::from_iterator(free.len(), free.iter().map(|&i| start[i]));
        problem.set_params(&x0);
        problem
    }

    fn full(&self, x: &DVector<f64>) -> [f64; NP] {
        let mut q = self.fixed;
        for (j, &i) in self.free.iter().enumerate() {
            q[i] = x[j];
        }
        q
    }

    fn jacobian_at(&self, x: &DVector<f64>, r: &DVector<f64>) -> DMatrix<f64> {
        let known: &[Vec<f64>] = if *x == self.p { &self.speculated } else { &[] };
        fd_jacobian(
            self.bench,
            &self.full(x),
            &self.free,
            &self.typical,
            r,
            known,
            self.run_from(self.p_start.as_ref()),
        )
    }

    /// The input and start of a run resumed from `start`, or from rest (the bench's input) where
    /// there is none or the runs are not resumed.
    fn run_from<'s>(&'s self, start: Option<&'s BenchState>) -> (&'s [f64], Option<&'s BenchState>) {
        match (start, &self.resumed_input) {
            (Some(start), Some(input)) => (input.as_slice(), Some(start)),
            _ => (self.bench.input.as_slice(), None),
        }
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    /// The residuals at `x`. A trial point is simulated together with the first
    /// [`speculated_columns`] moved points of the Jacobian at it, which LM asks for where it
    /// accepts the trial (about every second one): eight lanes side by side in AVX2 or AVX-512
    /// registers cost about what one simulation alone does (see `model::bench::simulate_bench_forces`),
    /// and the lanes give each simulation's numbers as alone, so the Jacobian is the same.
    ///
    /// The moved points take the trial's integration step, as the Jacobian's other columns do
    /// ([`fd_jacobian`]) and the standard errors' Jacobian does ([`finish`]): a moved point whose step
    /// rounded to another substep count ran alone beside the others' lanes, and its secant measured
    /// the jump of the time grid as well (the polish's points already took one step, see
    /// [`PeriodicBench::on_one_grid`]). Thesis campaigns, seeds 1-6: ok takes 1049 against 1045
    /// (four VF takes flagged before, none the other way), geometric mean of the error ratios f
    /// 0.977, b and c 0.998; coverage c 97.4 -> 97.8 %, f 97.6 -> 98.0 %; LM's steps alone 1 -> 0 %.
    fn set_params(&mut self, x: &DVector<f64>) {
        let q = self.full(x);
        self.speculated.clear();
        // LM re-sets the accepted point after a rejected final trial: no new simulation.
        let mut end = None;
        let r = match &self.best {
            Some(best) if best.q == q => {
                self.p_start = best.start;
                best.r.clone()
            }
            _ => {
                let _stage = profile::enter(Stage::LmTrial);
                // The first point from rest, the others resumed where the best one's run ended (on
                // the benches of `lm_resumes`).
                let start = self.best.as_ref().filter(|_| self.resumed_input.is_some()).map(|b| b.end);
                let (all, end_of_q) = match self.first.take().filter(|f| f.q == q) {
                    Some(first) => (first.residuals, first.end),
                    None => {
                        let (input, from) = self.run_from(start.as_ref());
                        let companions = trial_companions(&q, &self.free, &self.typical);
                        let (all, ends) = self.bench.trial_runs(&q, &companions, input, from);
                        (all, ends[0])
                    }
                };
                self.p_start = start;
                end = Some(end_of_q);
                let mut all = all.into_iter();
                let r = DVector::from_vec(all.next().expect("the trial's residuals"));
                self.speculated = all.collect();
                r
            }
        };
        let cost = r.norm_squared();
        if let Some(end) = end
            && cost.is_finite()
            && self.best.as_ref().is_none_or(|b| cost < b.cost)
        {
            self.best = Some(Evaluated { cost, q, r: r.clone(), end, start: self.p_start });
        }
        self.p = x.clone();
        self.r = r;
    }

    fn params(&self) -> DVector<f64> {
        self.p.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        if self.r.iter().all(|v| v.is_finite()) { Some(self.r.clone()) } else { None }
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let n = self.jacobians.get();
        if n >= self.max_jacobians {
            return None;
        }
        self.jacobians.set(n + 1);
        Some(self.jacobian_at(&self.p, &self.r))
    }
}

/// A point LM evaluated: cost, parameters, whitened residuals, where its simulation ended and
/// where it started (`None`: from rest).
struct Evaluated {
    cost: f64,
    q: [f64; NP],
    r: DVector<f64>,
    end: BenchState,
    start: Option<BenchState>,
}

/// A local optimum: parameters, cost and whitened residuals.
#[derive(Debug, Clone)]
struct Solved {
    q: [f64; NP],
    cost: f64,
    /// The whitened residuals at `q`, and where that simulation ended (see `model::BenchState`):
    /// the standard errors' runs resume from there ([`finish`]).
    residuals: Vec<f64>,
    end: BenchState,
    /// Whether `residuals` and `end` are of a run from rest, else of one resumed ([`lm_resumes`]):
    /// [`finish`] then simulates `q` from rest again.
    from_rest: bool,
}

/// Minimise over `free` from `start` with at most `max_jacobians` LM iterations; the lowest
/// point evaluated is returned (LM may end on a rejected trial point).
fn solve(
    bench: &PeriodicBench,
    start: [f64; NP],
    free: &[usize],
    typical: [f64; NP],
    max_jacobians: usize,
) -> Option<Solved> {
    solve_resuming(bench, start, free, typical, max_jacobians, true, None)
}

/// [`solve`], its later points resumed where the best one's run ended where `resume` and
/// [`lm_resumes`], else all from rest; its first trial `first` where simulated already.
fn solve_resuming(
    bench: &PeriodicBench,
    start: [f64; NP],
    free: &[usize],
    typical: [f64; NP],
    max_jacobians: usize,
    resume: bool,
    first: Option<FirstTrial>,
) -> Option<Solved> {
    let problem = Problem::new(bench, start, free, typical, max_jacobians, resume, first);
    // Tolerances: a relative change of 1e-5 in the cost is a hundredth of a chi-square unit
    // at the costs met here (1e2..1e5), and 1e-5 in the parameters is far below their errors.
    let (solved, _report) =
        LevenbergMarquardt::new().with_ftol(1e-5).with_xtol(1e-5).with_patience(max_jacobians + 2).minimize(problem);
    solved.best.map(|b| Solved {
        q: b.q,
        cost: b.cost,
        residuals: b.r.as_slice().to_vec(),
        end: b.end,
        from_rest: b.start.is_none(),
    })
}

/// Nelder-Mead evaluations per free parameter in the polish. Halved from 40 (three synthetic
/// campaigns: the fit 8-12 % faster; coverage and the done-criterion counts within a take of
/// each other; skipping the polish where LM had reached a reduced chi-square of 3 lost fits),
/// then from 20 to 16 (thesis campaigns, seeds 1-3: simulated steps -7/-11/-13 %; ok 520 takes
/// against 521, coverage 94.1 % against 93.6 %, p90 errors of c and f 0.35 % and 0.70 %
/// against 0.42 % and 0.77 %, the same done-criterion counts). At 14 the steps went down by
/// 16-18 %, but the p90 error of f rose to 0.89 % and the p90 reduced chi-square from 10.2 to 11.0.
const NELDER_MEAD_EVALUATIONS: usize = 16;

/// Most that the ranking bench's cost may exceed the fine bench's (or the residual rows, whichever
/// is more) at the start of the Nelder-Mead polish, which ranks on the former. Beyond, the two
/// see different landscapes: the 5-10 Hz takes' ranking plan has 128 points a cycle where the
/// fine one samples the window's 1024 phases (see [`SimPlan::on_window_phases`]), and at 1-2 Hz
/// its pre-roll of six e-folds leaves a ringing of newtons (a whitened cost of 1e4-1e6 against
/// the fine bench's 1e2). On the thesis campaign (seed 1) 49 of 278 polishes started beyond ten
/// times; four of them led to a better fine cost, by 0.5-7.6 chi-square units in 20-256 rows.
/// Skipping them saved 2.7 % of the fit's simulated steps.
const POLISH_RANKING_AGREEMENT: f64 = 10.0;

/// Integration steps per point of the ranking plan (six a compared harmonic) in the polish's
/// simulations: one, whatever the series resonance and the spring's time constant ask of the
/// fine bench (`model::substeps_per_sample`: several at 0.05-0.5 Hz). The polish only ranks points 2 %
/// apart for the basin LM then finishes in on the fine bench (kept only where it fits better
/// there), and the coarse step's error is nearly the same at neighbouring points. Thesis
/// campaigns, seeds 1-6, against the start's own step: simulated steps -20 to -21 % (the
/// polish's -73 %), no status changed, p90 errors of b, c, f 0.244 / 0.333 / 0.541 ->
/// 0.248 / 0.326 / 0.526 %, coverage 97.8 / 97.9 / 98.1 -> 97.6 / 97.8 / 97.8 %; with half or
/// a quarter of the own step's substeps: -8 to -11 % and -17 to -19 %, errors and coverage alike.
const POLISH_SUBSTEPS: usize = 1;

/// Pre-roll cycles of the polish's simulations, resumed from where the simulation of its start
/// ended (`model::BenchState`): none, the compared cycle follows at once. The polish only ranks
/// points 2 % apart, and a point's periodic motion is near its start's (the damping, friction and
/// gap's part of the difference is gone within a cycle, the inertia and stiffness's decays by
/// ~0.85 a cycle with the flywheel's place in the gap, see the model's tests), where from rest
/// each point took the start's settled pre-roll again. Thesis campaigns against pre-rolls from
/// rest: seeds 1-3, simulated steps -23 to -26 %, per take as often better as worse (geometric mean
/// error ratios b 0.93, c 1.01, f 1.00, k_e 1.02), as with 1, 2 or 3 resumed cycles (3: more steps
/// than from rest); seeds 4-6 (not used for tuning), steps -26 to -29 %, errors lower (ratios
/// b 0.99, c 0.92, f 0.92; p90 of c 0.48 -> 0.38 %, f 0.90 -> 0.74 %). Ok takes 517 and 505
/// against 520 and 511: VF triangle takes at the misfit limit in both (reduced chi-square 20-100),
/// and Enco-sin3-5, whose LM from the CF hint ends in a wrong gap in both and which the polish
/// and LM from its end led out of that basin or not (now the hinted restart does, see
/// [`HINT_SCAN_POINTS`]).
const RESUMED_PREROLL: usize = 0;

/// Pre-roll cycles of the standard errors' runs (the Jacobian's secants, the noise draws, the
/// friction split and the halved step), resumed from where the simulation of the optimum from
/// rest ended: half the fit's. Their points are 1e-3 from the optimum, so each starts near its own
/// periodic motion, and half the pre-roll's e-folds of that small difference are left (the
/// secants agree with those from rest, see the tests). The chi-square, the nuisance step and the
/// longer pre-roll's check stay those of the run from rest (`uncertainty::SimulatedFit::from_rest`).
/// Thesis campaigns, seeds 1-6: the covariance's simulated steps -19 % (seed 1), the fit 0-6 %
/// faster, ok takes 1045 against 1037 (all the changes VF takes at the misfit limit, both ways),
/// coverage of b, c, f, k_e within a per cent of before. A quarter of the pre-roll saved 7 % more
/// of the steps, with the ok takes 1036.
fn covariance_resumed_preroll(pre: usize) -> usize {
    pre.div_ceil(2)
}

/// Whether LM's points after its first are simulated from where the best point's run ended,
/// without pre-roll (the compared cycle at once, as the polish's points are, see
/// [`RESUMED_PREROLL`]), instead of from rest: on the quiet benches, which compare one cycle
/// because the ringing decays by twelve e-folds within half a cycle ([`compared_cycles`]), so
/// that a start near the point's own periodic motion is forgotten early in the compared cycle,
/// and where no sliders carry a state of their own (their relaxation is not in that criterion).
/// The optimum's residuals are simulated from rest again for the standard errors ([`finish`]).
/// Thesis campaigns, seeds 1-6: the fit's simulated steps -6 % (seed 1), its CPU -1.8 % (A/B);
/// ok takes 1045 as before, no status changed, geometric means of the error ratios b 0.987,
/// c 0.984, f 0.999. With the sliders' benches as well: three VF triangle takes at the misfit
/// limit flagged (ok 1042). On the other benches a start from a neighbour's state is not
/// forgotten within the pre-roll it would save: resumed with half of it, 15 takes went from ok
/// to flagged (five times VFMax-sin5-0.5 or VF-tri10-0.5 of different seeds) and 10 back.
fn lm_resumes(bench: &PeriodicBench) -> bool {
    bench.plan.avg == 1 && bench.stops.is_none()
}

/// LM iterations (Jacobians) per start.
const LM_ITERATIONS: usize = 8;

/// The initial simplex of [`nelder_mead`] over `n` coordinates: the origin first, then a step
/// `step` along each coordinate.
pub fn initial_simplex(n: usize, step: f64) -> Vec<Vec<f64>> {
    (0..=n)
        .map(|i| {
            let mut x = vec![0.0; n];
            if i > 0 {
                x[i - 1] = step;
            }
            x
        })
        .collect()
}

/// Nelder-Mead minimisation of a function from an initial simplex (`pts`, the origin first, see
/// [`initial_simplex`]) and its values `vals`, at most `max_evals` evaluations (the simplex's
/// among them). Returns the best point and value, and the value at the origin. `f_many`
/// evaluates the function at several points at once (each step's candidates, a shrink: their
/// points are independent, simulated together, see [`PeriodicBench::costs`]).
///
/// The points keep their places in `pts` (the worst is replaced in its place) and each centroid
/// sums them in that order, so that the candidates of the next step can be computed before this
/// step's values are known: see [`nm_candidates`].
pub fn nelder_mead(
    f_many: &dyn Fn(&[Vec<f64>]) -> Vec<f64>,
    pts: Vec<Vec<f64>>,
    vals: Vec<f64>,
    max_evals: usize,
) -> (Vec<f64>, f64, f64) {
    // Speculate where eight lanes advance side by side: the four free ones cost little.
    nelder_mead_ahead(f_many, pts, vals, max_evals, lanes_side_by_side() >= 8)
}

/// [`nelder_mead`], simulating the next step's candidates with each step's where `speculate`
/// (the same points and values either way).
fn nelder_mead_ahead(
    f_many: &dyn Fn(&[Vec<f64>]) -> Vec<f64>,
    mut pts: Vec<Vec<f64>>,
    mut vals: Vec<f64>,
    max_evals: usize,
    speculate: bool,
) -> (Vec<f64>, f64, f64) {
    let n = pts.len() - 1;
    assert_eq!(vals.len(), n + 1, "one value per point of the simplex");
    let at_origin = vals[0];
    let mut evals = n + 1;
    // The next step's candidates and values, simulated with this step's (see below).
    let mut ahead: Option<([Vec<f64>; 4], Vec<f64>)> = None;
    while evals < max_evals {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        let (best, second, worst) = (order[0], order[n - 1], order[n]);
        if (vals[worst] - vals[best]).abs() <= 1e-9 * vals[best].abs().max(1e-300) {
            break;
        }
        let candidates = nm_candidates(&pts, worst);
        let values = match ahead.take() {
            Some((points, values)) if points == candidates => values,
            _ if speculate => {
                // The inside contraction kept, not the new worst, is the most common outcome of
                // a step (51 % of the thesis campaign's polish steps, seed 1; the reflection 30 %,
                // the outside contraction 11 %): the next step's candidates under that outcome
                // are simulated with this step's, and used where it came true. Thesis campaigns,
                // seeds 1-6: the fit 2.5-3 % faster (CPU); over the six, median and p90 errors of
                // b, c, f, k_e as before or lower (f p90 0.78 -> 0.68 %), coverage within 0.5 %,
                // ok takes 1039 against 1045 (six VF takes at the misfit limit, whose search the
                // centroids' other rounding led elsewhere).
                let mut guess = pts.clone();
                guess[worst] = candidates[3].clone();
                let next = nm_candidates(&guess, second);
                let all: Vec<Vec<f64>> = candidates.iter().chain(&next).cloned().collect();
                let mut values = f_many(&all);
                ahead = Some((next, values.split_off(4)));
                values
            }
            _ => f_many(&candidates),
        };
        let [xr, xe, xoc, xic] = candidates;
        let fr = values[0];
        evals += 1;
        if fr < vals[best] {
            let fe = values[1];
            evals += 1;
            if fe < fr { (pts[worst], vals[worst]) = (xe, fe) } else { (pts[worst], vals[worst]) = (xr, fr) }
        } else if fr < vals[second] {
            (pts[worst], vals[worst]) = (xr, fr);
        } else {
            let (xc, fc) = if fr < vals[worst] { (xoc, values[2]) } else { (xic, values[3]) };
            evals += 1;
            if fc < vals[worst].min(fr) {
                (pts[worst], vals[worst]) = (xc, fc);
            } else {
                let others: Vec<usize> = (0..=n).filter(|&i| i != best).collect();
                for &i in &others {
                    pts[i] = (0..n).map(|j| pts[best][j] + 0.5 * (pts[i][j] - pts[best][j])).collect();
                }
                let shrunk = f_many(&others.iter().map(|&i| pts[i].clone()).collect::<Vec<_>>());
                for (&i, v) in others.iter().zip(shrunk) {
                    vals[i] = v;
                }
                evals += n;
            }
        }
    }
    let i = (0..=n).min_by(|&a, &b| vals[a].total_cmp(&vals[b])).unwrap_or(0);
    (pts[i].clone(), vals[i], at_origin)
}

/// The candidates of a Nelder-Mead step that replaces the point `worst` of `pts`: the reflection
/// through the centroid of the others (summed in their order in `pts`), the expansion and the
/// outside and inside contractions. The four are simulated as one batch, side by side: four cost
/// 0.8-2 times what one alone does (micro bench, AVX2), against 1.5 on average for the one or
/// two the method uses. The decisions, and the count of evaluations against `max_evals`, are the
/// sequential method's.
fn nm_candidates(pts: &[Vec<f64>], worst: usize) -> [Vec<f64>; 4] {
    let n = pts.len() - 1;
    let mut centroid = vec![0.0; n];
    for p in pts.iter().enumerate().filter(|(i, _)| *i != worst).map(|(_, p)| p) {
        for (c, v) in centroid.iter_mut().zip(p) {
            *c += v;
        }
    }
    centroid.iter_mut().for_each(|c| *c /= n as f64);
    let along = |t: f64| -> Vec<f64> { (0..n).map(|j| centroid[j] + t * (pts[worst][j] - centroid[j])).collect() };
    [along(-1.0), along(-2.0), along(-0.5), along(0.5)]
}

/// Series resonance `w_e` (rad/s) from the rigid form's residual: the odd harmonic (from
/// the third up) with the largest misfit against the effective noise `noise`, if it stands
/// out (10x the noise power). A rough locator: the peak sits up to ~40 % below the resonance
/// (the effective noise grows with frequency), and where the gap transitions dominate the
/// residual it is not the resonance at all, which is why the grid keeps coarse stiffness
/// ratios beside the points around it.
fn resonance_from_rigid_residual(
    prep: &Prepared,
    start: &DeviceParams,
    k_max: usize,
    noise: Option<&[f64]>,
) -> Option<f64> {
    let w = &prep.window;
    let noise = noise?;
    let cols = super::linear::rigid_columns(w, &prep.s_harm[..=k_max], &prep.velocity_m_s);
    let theta = [
        start.inertance_kg,
        start.damping_ns_per_m,
        start.motor_friction_n + start.flywheel_friction_n,
        start.load_cell_offset_n,
    ];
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

/// Pre-roll cycles for the start-up transient to decay by `e^-e_folds`. Starting from rest
/// at an upward crossing (full speed), the flywheel is set in motion through the series
/// spring and rings at `w_e` with amplitude ~ `v sqrt(k_e b)` (kN at 2 Hz), decaying at the
/// rate `c / 2b`; twelve e-folds bring a 4 kN transient to 25 mN, below the noise of one
/// harmonic (the force noise over the square root of the window's samples).
pub fn preroll_cycles(b: f64, c: f64, frequency_hz: f64, e_folds: f64) -> usize {
    // Without inertia nothing rings (the massless motor side follows its spring at once).
    let tau = if b <= 0.0 {
        0.0
    } else if c > 0.0 {
        2.0 * b / c
    } else {
        f64::INFINITY
    };
    let cycles = e_folds * tau * frequency_hz;
    if cycles.is_finite() { (cycles.ceil() as usize).clamp(1, MAX_PREROLL) } else { MAX_PREROLL }
}

/// Most pre-roll cycles (the cap of [`preroll_cycles`] as well).
const MAX_PREROLL: usize = 40;

/// Simulated cycles whose average is compared with the window: two where the flywheel has
/// inertia and rings for long enough to carry a difference from one cycle into the next (its
/// impacts at the gap can then make the motion alternate from cycle to cycle); one where the
/// ringing has decayed by [`QUIET_HALF_CYCLE_E_FOLDS`] within half a cycle (the slow takes: at
/// each reversal the flywheel stops in the gap and is picked up by the other face, so a half cycle
/// starts engaged whatever came before), and one without inertia, where the massless device is
/// periodic from the first reversal on (the pre-roll cycle holds that reversal).
pub fn compared_cycles(b: f64, c: f64, frequency_hz: f64) -> usize {
    if b <= 0.0 {
        return 1;
    }
    let half_cycle_s = 0.5 / frequency_hz;
    let tau = if c > 0.0 { 2.0 * b / c } else { f64::INFINITY };
    if half_cycle_s >= QUIET_HALF_CYCLE_E_FOLDS * tau { 1 } else { 2 }
}

/// E-folds of the ringing (rate `c / 2b`) within half a cycle past which one simulated cycle is
/// compared instead of two ([`compared_cycles`]): the fine plan's pre-roll e-folds.
const QUIET_HALF_CYCLE_E_FOLDS: f64 = 12.0;

/// Change of the whitened residuals, per row, below which a longer pre-roll leaves the
/// compared cycles as they are (a twentieth of a chi-square unit per row).
const SETTLED_CHI2_PER_ROW: f64 = 0.05;

/// Least decrease of the residual change per doubling of the pre-roll for a motion that settles.
const SETTLING_RATIO: f64 = 0.25;

/// Pre-roll cycles after which the bench at `q` has settled: the plan's, doubled (plus two)
/// until twice as many change the whitened residuals by less than [`SETTLED_CHI2_PER_ROW`] a
/// row, at most [`MAX_PREROLL`]. The ringing decays at `c / 2b` ([`preroll_cycles`]), but the
/// flywheel's place in the gap can settle far more slowly: on the thesis campaign's CF-sin5-2
/// (5 mm / 2 Hz) the measured cycles approach their final form by a factor of ~0.83 a cycle,
/// and with the plan's 3 cycles the fit ended at a reduced chi-square of 19.5 with k_e 1.2 % low
/// (z -6.7); with 25 cycles at 1.06, k_e 0.08 % off. Each longer pre-roll is simulated as the
/// continuation of the last run (against a run from rest each: the check's steps -40 %, thesis
/// campaigns, seeds 1-6; the same statuses on four seeds, one take more flagged on two).
///
/// The run from rest with the plan's pre-roll is simulated with the points `beside` (the moved
/// points of LM's first Jacobian at `q`, see [`FirstTrial`]); their residuals and the run's are
/// returned with where it ended.
fn settled_preroll(bench: &PeriodicBench, q: &[f64; NP], beside: &[[f64; NP]]) -> (usize, Vec<Vec<f64>>, BenchState) {
    let one = bench.one_input_period();
    let (start, avg) = (bench.plan.pre, bench.plan.avg);
    let mut pre = start;
    let mut last_change = f64::INFINITY;
    // The run from rest with the plan's pre-roll, then each longer pre-roll as its continuation
    // from where the last run ended (which was `avg` cycles past its pre-roll): the same motion,
    // without simulating its first cycles again.
    let alone = |input: &[f64], from: Option<&BenchState>| {
        let (mut r, ends) = bench.residuals_and_ends(std::slice::from_ref(q), input, from, bench.substeps);
        (r.remove(0), ends[0])
    };
    let (first, first_ends) = bench.trial_runs(q, beside, &bench.input, None);
    let settled = |pre: usize| (pre, first.clone(), first_ends[0]);
    let (mut r_pre, mut end) = (first[0].clone(), first_ends[0]);
    while pre < MAX_PREROLL {
        let longer = (2 * pre + 2).min(MAX_PREROLL);
        let (r_longer, longer_end) = alone(&resumed(one, (longer - pre).max(avg)), Some(&end));
        let change: f64 = r_pre.iter().zip(&r_longer).map(|(a, b)| (a - b).powi(2)).sum();
        if change.is_nan() || change <= SETTLED_CHI2_PER_ROW * r_pre.len() as f64 {
            return settled(pre);
        }
        // A motion that does not settle (irregular impacts: the change stays as large with
        // twice the pre-roll) gains nothing from a longer one.
        if change > SETTLING_RATIO * last_change {
            return settled(start);
        }
        last_change = change;
        (pre, r_pre, end) = (longer, r_longer, longer_end);
    }
    settled(start)
}

/// LM's first trial at a start `q` with the moved points of its first Jacobian (the first
/// [`speculated_columns`] of `free`), simulated before LM by [`settle`], whose run from rest at
/// `q` it is: their residuals, and where the run of `q` ended.
struct FirstTrial {
    q: [f64; NP],
    moved: Vec<[f64; NP]>,
    residuals: Vec<Vec<f64>>,
    end: BenchState,
}

/// The moved points of LM's first Jacobian at `q` simulated beside its trial ([`Problem::set_params`]).
fn trial_companions(q: &[f64; NP], free: &[usize], typical: &[f64; NP]) -> Vec<[f64; NP]> {
    moved_points(q, &free[..free.len().min(speculated_columns())], typical)
}

/// Both benches with the pre-roll the fine one needs to settle at `q` (see
/// [`settled_preroll`]); nothing where the flywheel has no inertia (nothing rings or drifts).
///
/// Where the pre-roll stays, also LM's first trial from `q` over `free` ([`FirstTrial`]): the
/// check's run from rest at `q` is that trial's, and the trial's moved points beside it in the
/// lanes cost about nothing more (a run alone costs about what eight lanes do). Thesis campaign,
/// seed 1: the check's steps alone 8.7e6 -> 5.6e6, the fits the same.
fn settle(
    bench: &mut PeriodicBench,
    coarse: &mut PeriodicBench,
    q: &[f64; NP],
    free: &[usize],
    typical: &[f64; NP],
) -> Option<FirstTrial> {
    if q[0] <= 0.0 {
        return None;
    }
    let _stage = profile::enter(Stage::Settle);
    let moved = trial_companions(q, free, typical);
    let (pre, residuals, ends) = settled_preroll(bench, q, &moved);
    if pre > bench.plan.pre {
        bench.set_preroll(pre);
        coarse.set_preroll(pre.max(coarse.plan.pre));
        return None;
    }
    Some(FirstTrial { q: *q, moved, residuals, end: ends })
}

/// Half-gaps tried when the backlash search starts, m.
const DELTA_GRID_M: [f64; 14] = [
    0.005e-3, 0.01e-3, 0.02e-3, 0.03e-3, 0.04e-3, 0.05e-3, 0.06e-3, 0.08e-3, 0.1e-3, 0.12e-3, 0.15e-3, 0.2e-3, 0.25e-3,
    0.3e-3,
];

/// Compliances around the one of the series resonance found in the rigid residual (the
/// basin of the optimum is a few per cent wide in `C`).
const RESONANCE_GRID: [f64; 9] = [0.6, 0.7, 0.8, 0.9, 1.0, 1.12, 1.25, 1.4, 1.6];

/// Stiffness ratios `b w^2 / k_e` tried besides, from barely visible to dominant.
const RATIO_GRID: [f64; 8] = [0.003, 0.01, 0.02, 0.04, 0.07, 0.12, 0.2, 0.35];

/// Friction ramps `2 f C` (m) tried: at each reversal the motor sticks while the spring force
/// swings from `+f` to `-f`, over this much travel; with the gap it shapes the reversal,
/// which holds the friction's upper harmonics (see [`fit_output_error`]).
const RAMP_GRID_M: [f64; 3] = [0.0, 0.01e-3, 0.04e-3];

/// Simulations advanced together by [`PeriodicBench::residuals_many`]: past a handful the gain
/// is flat (measured 1.4x from two to twelve) and the batch's memory grows.
const BATCH: usize = 8;

/// Points of the grid search with their costs, best first.
fn grid_search(
    bench: &PeriodicBench,
    bcf: [f64; 3],
    share: f64,
    shape: &[f64],
    compliances: &[f64],
    deltas: &[f64],
) -> Vec<(f64, [f64; NP])> {
    let _stage = profile::enter(Stage::Grid);
    let mut points: Vec<[f64; NP]> = Vec::with_capacity(compliances.len() * deltas.len());
    for &delta in deltas {
        for &compliance in compliances {
            let mut q = [0.0; NP];
            q[..7].copy_from_slice(&[bcf[0], bcf[1], bcf[2], compliance, 0.0, delta, share]);
            q[SHAPE..].copy_from_slice(shape);
            points.push(q);
        }
    }
    let mut grid: Vec<(f64, [f64; NP])> =
        bench.costs(&points).into_iter().zip(points).filter(|(cost, _)| cost.is_finite()).collect();
    grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    grid
}

/// Fit the full model, starting from `start` (usually the rigid-form solution).
///
/// Backlash impacts make the simulated response an erratic function of the gap and the
/// compliance far from the optimum (the impact velocity depends on the ringing left by the
/// previous impact; the optimum's basin is a few per cent wide in both), and LM's finite
/// differences jitter with the events on the time grid, so the fit is staged:
/// 0. a free VMI flywheel (`start.vmi` set: its stops; VF takes) only: the slider shape to
///    start from, a grid on the take's speed scale (`slider_start`), zero where none gains;
/// 1. a grid in (half-gap, compliance) with `b, c, f` of the start;
/// 2. Levenberg-Marquardt in all free parameters from the best three grid points;
/// 3. where LM moved `b`, `c` or `f` by more than 10 % (the rigid form's `c` and `f` are
///    biased by the dead band, and the grid's ranking depends on them), the grid once more
///    with the improved values, and LM from its best point outside the current basin;
/// 4. a Nelder-Mead polish, which the jitter cannot stall, and LM from its end point (where the
///    ranking bench agrees with the fine one at the start, see [`POLISH_RANKING_AGREEMENT`]); its
///    points are simulated from where the start's simulation ended ([`RESUMED_PREROLL`]);
/// 5. where the reduced chi-square is still high, LM from further grid points (the restart),
///    and with a hint from its device at the best of a scan of inertances;
/// 6. where stage 0 found a shape, LM with the shape free.
///
/// The grid and Nelder-Mead only rank points, and do so on a cheaper simulation (half the
/// pre-roll e-folds, one compared cycle instead of two; checked on the thesis campaign:
/// the grid's best points are the same); LM and the standard errors use the full one.
/// `F0` (which does not enter the odd harmonics) is the mean force minus the model's mean.
///
/// `fit_inertance = false`: the take's inertial force is below the noise, or `b` is
/// imprecise. The inertia still shapes the force through the flywheel's coasting in the gap
/// (it lasts `b v / f_w` at the reversal speed `v`) and the ringing after each contact, far
/// above the noise: held at a wrong value it was the whole model error of the slow takes
/// (thesis campaign, 0.05-0.3 Hz: the rigid form's `b` of 0-340 kg for 365-530 kg, reduced
/// chi-squares of 100-7000, `c` up to 44 % and `f` up to 130 % off). With a campaign hint
/// (`FitOptions::start_hint`, the device of the take's configuration) `b` therefore starts
/// from the hint's and is free, a nuisance parameter whose uncertainty enters that of `c` and
/// `f` (the take's `b` is not reported: see `fit_take_inner`); the same takes then reached
/// reduced chi-squares of 1-4 and `c`, `f` within 0.2 % (median). A hint without an inertance
/// (the encoder takes') starts `b` from the rigid form's, see [`nuisance_inertance_start`].
/// Without a hint `b` is held
/// at the rigid form's value made physical (`>= 0`; a negative inertance is no device: the
/// rigid `b` at 0.05 Hz is noise, -1e3 kg and worse).
///
/// The compliance is fitted in every case, not only for `k_e` (which needs `b w^2 / k_e`
/// to be reported) but for the friction: at each reversal the motor sticks while the spring
/// force swings from `+f` to `-f`, over `2 f / k_e` of travel (20 um on the thesis device),
/// and together with the gap that ramp shapes the reversal, whose upper harmonics are what
/// tells friction from damping (both are in phase with the velocity at the fundamental).
/// With a rigid spring `c` and `f` came out 10-20 % off at 0.05-0.1 Hz on synthetic takes,
/// within 1-3 % with the compliance free. Its grid holds friction ramps for that, and,
/// where `b > 0`, stiffness ratios and the resonance found in the rigid residual.
pub fn fit_output_error(
    prep: &Prepared,
    rig: &RigConstants,
    start: &DeviceParams,
    fit_inertance: bool,
    opts: &FitOptions,
) -> Result<OutputErrorFit, FitError> {
    let f_hz = prep.window.fundamental_hz();
    let _band = profile::enter_band(f_hz);
    let omega = prep.omega();
    let k_max = compared_harmonics(prep);
    // The rigid form confuses friction with damping when a dead band is present (its f can
    // even come out negative): start friction at least at 5 % of the force amplitude.
    let force_amplitude = 2.0 * prep.f_harm.get(1).map(|c| c.norm()).unwrap_or(0.0) / prep.window.len as f64;
    let f_start = (start.motor_friction_n + start.flywheel_friction_n).abs().max(0.05 * force_amplitude).max(1e-3);
    let c_start = start.damping_ns_per_m.max(0.0);
    let noise_n = prep.force_noise_std().unwrap_or(1.0).max(1e-6);
    let b0 = if start.inertance_kg.is_finite() { start.inertance_kg.max(0.0) } else { 0.0 };
    // Where the take cannot measure b, the campaign's device inertance as a free nuisance start,
    // or, where the hint knows no inertance (the encoder takes' bare shaft), a start from the rigid
    // form's (see `nuisance_inertance_start`).
    let hint_b = opts.start_hint.as_ref().map(|h| h.inertance_kg).filter(|b| b.is_finite() && *b > 0.0);
    let corrected_b = opts.start_hint.as_ref().and_then(|h| {
        let hidden = noise_n / (prep.amplitude_m * omega * omega).max(1e-12);
        nuisance_inertance_start(start.inertance_kg, c_start, h.series_stiffness_n_per_m, hidden)
    });
    let (b0, fit_b) = match (hint_b, corrected_b) {
        (Some(hint), _) if !fit_inertance => (hint, true),
        (None, Some(corrected)) if !fit_inertance => (corrected, true),
        _ => (b0, fit_inertance && b0 > 0.0),
    };
    // Gaps up to half the amplitude (a larger one would never close).
    let deltas: Vec<f64> =
        std::iter::once(0.0).chain(DELTA_GRID_M.iter().copied()).filter(|&d| d <= 0.5 * prep.amplitude_m).collect();
    // Pre-roll for the slowest decay among the starts (a rigid c is too high at 5-10 Hz). A rigid
    // c that is not positive is no start (LM starts from the hint's): counted, it made the decay
    // endless and the pre-roll its cap of 40 cycles (CF-sin3-0.05_take2 of the thesis campaign,
    // rigid b -1.2e4 kg: 2.1 s of simulation for one take, against 0.17 s for its first take).
    let (b_decay, c_decay) = match opts.start_hint.as_ref() {
        Some(h) if b0 > 0.0 => {
            let c_hint = h.damping_ns_per_m.max(1.0);
            (b0.max(h.inertance_kg), if c_start > 0.0 { c_start.min(c_hint) } else { c_hint })
        }
        _ => (b0, c_start),
    };
    let compared = compared_cycles(b_decay, c_decay, f_hz);
    let fine = SimPlan::new(prep, k_max, POINTS_PER_HARMONIC, preroll_cycles(b_decay, c_decay, f_hz, 12.0), compared)
        .with_min_steps(FINE_STEPS_PER_CYCLE)
        .on_window_phases(prep, WINDOW_PHASES_CAP);
    let ranking = SimPlan::new(prep, k_max, POINTS_PER_HARMONIC, preroll_cycles(b_decay, c_decay, f_hz, 6.0), 1);
    let stops = start.vmi.as_ref().map(SliderStops::of);
    let mut bench = PeriodicBench::new(prep, rig, fine, opts.flywheel_friction_share)
        .with_sliders(stops)
        .with_refinement(step_refinement(prep.wave));
    let mut coarse = PeriodicBench::new(prep, rig, ranking, opts.flywheel_friction_share).with_sliders(stops);
    // Effective noise (displacement noise through the dynamic stiffness), first with the
    // rigid-form stiffness, after the grid with the series spring of the best grid point.
    bench.noise = prep.effective_noise(|w| super::linear::rigid_stiffness2(b0, c_start, w));
    coarse.noise = bench.noise.clone();
    let mut compliances: Vec<f64> = RAMP_GRID_M.iter().map(|r| r / (2.0 * f_start)).collect();
    if b0 > 0.0 {
        // The compliance sets the series resonance `w_e = sqrt(k_e / b)`, which the
        // friction reversals and the impacts ring at: stiffness ratios from barely visible
        // to dominant, and a fine grid around the resonance the rigid residual points at.
        compliances.extend(RATIO_GRID.iter().map(|r| r / (b0 * omega * omega)));
        if let Some(w_e) = resonance_from_rigid_residual(prep, start, k_max, bench.noise.as_deref()) {
            compliances.extend(RESONANCE_GRID.iter().map(|m| m / (b0 * w_e * w_e)));
        }
        // The three sets overlap: one point per 8 % (the basin is a few per cent wide,
        // the resonance set's spacing is 10-15 %).
        compliances.sort_by(f64::total_cmp);
        let mut kept: Vec<f64> = Vec::with_capacity(compliances.len());
        for c in compliances {
            if kept.last().is_none_or(|&l| l == 0.0 || c > 1.08 * l) {
                kept.push(c);
            }
        }
        compliances = kept;
    }
    let c_typical = if b0 > 0.0 { 0.01 / (b0 * omega * omega) } else { RAMP_GRID_M[1] / (2.0 * f_start) };
    // Peak flywheel speed of the take while engaged (the VMI shape's speeds are on its scale).
    let omega_peak =
        rig.transmission_rad_per_m() * prep.velocity_m_s.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-9);
    let typical = [
        b0.max(1.0),
        c_start.max(1.0),
        f_start.max(1.0),
        c_typical,
        noise_n,
        0.01 * prep.amplitude_m.max(1e-4),
        0.1,
        0.1 * b0.max(1.0),
        omega_peak,
        omega_peak,
        0.05,
    ];
    // The friction split acts where the flywheel moves on its own (coasting in the gap, decelerated
    // by its bearing friction alone): free wherever the flywheel has inertia. Held at the assumed
    // share, it was the largest model error on the thesis campaign's 0.2-0.5 Hz takes (the force
    // at the truth with a split of 15 % instead of the true 16.7 %: reduced chi-square 600-2200;
    // with the true split, 0.3-2), and b came out 2-8 % low with a confident interval.
    let mut free: Vec<usize> = if fit_b { vec![0, 1, 2, 3, 5] } else { vec![1, 2, 3, 5] };
    if b0 > 0.0 {
        free.push(6);
    }
    // LM from the first `starts` points of `grid`, the first trial of the first `first` where
    // simulated already ([`settle`]).
    let lm_from = |bench: &PeriodicBench,
                   grid: &[(f64, [f64; NP])],
                   starts: usize,
                   mut first: Option<FirstTrial>|
     -> Option<Solved> {
        let mut best: Option<Solved> = None;
        for (_, q) in grid.iter().take(starts) {
            let mut q = *q;
            if q[5] == 0.0 {
                q[5] = 1e-3 * DELTA_GRID_M[0];
            }
            if let Some(s) = solve_resuming(bench, q, &free, typical, LM_ITERATIONS, true, first.take())
                && best.as_ref().is_none_or(|b| s.cost < b.cost)
            {
                best = Some(s);
            }
        }
        best
    };
    // Stage 0, free VMI flywheels only: the slider shape the search starts from (see
    // `slider_start`); zero, the sliders locked at the inner stop, where none gains.
    // With a campaign hint that knows the sliders' increment (VFMax - VFMin), from the hint.
    let hint_increment = opts.start_hint.as_ref().and_then(|h| h.vmi.as_ref()).map(|v| {
        let g = rig.transmission_rad_per_m();
        (v.inertia_kg_m2(v.gamma_max_m) - v.inertia_kg_m2(v.gamma_min_m)) * g * g
    });
    // The hint's device as a parameter vector (no sliders).
    let hint_base = opts.start_hint.as_ref().map(|h| {
        let f = h.friction_n();
        let k = h.series_stiffness_n_per_m;
        let mut q = [0.0; NP];
        q[..7].copy_from_slice(&[
            h.inertance_kg,
            h.damping_ns_per_m.max(1.0),
            f,
            if k.is_finite() && k > 0.0 { 1.0 / k } else { 0.0 },
            0.0,
            h.backlash_half_m,
            if f > 0.0 { h.flywheel_friction_n / f } else { opts.flywheel_friction_share },
        ]);
        q
    });
    let shape0 = match (stops, hint_base, opts.slider_shape_hint) {
        // The law the campaign's VF takes agree on (`cli::fit_campaign`), with the hint's
        // increment; the sliders locked where the take's peak speed stays below its `w_on`.
        (Some(_), Some(_), Some(law)) if fit_b && b0 > 0.0 => {
            if omega_peak < law.omega_on_rad_s {
                [0.0; super::vmi::SHAPE_LEN]
            } else {
                [
                    hint_increment.unwrap_or(law.increment_kg),
                    law.omega_on_rad_s,
                    law.omega_full_rad_s - law.omega_on_rad_s,
                    law.lag_s,
                ]
            }
        }
        (Some(_), Some(q), _) if fit_b && b0 > 0.0 => {
            let incs: Vec<f64> = match hint_increment {
                Some(i) => vec![i],
                None => SLIDER_INCREMENT.iter().map(|r| r * b0).collect(),
            };
            // Without a pooled backlash in the hint, two gaps as without a hint.
            let deltas: &[f64] = if q[5] > 0.0 { &[q[5]] } else { &SLIDER_DELTAS_M };
            slider_start(&coarse, &q, deltas, &incs, 0.0, omega_peak, hint_increment.is_some())
        }
        (Some(_), None, _) if fit_b => {
            let mut q = [0.0; NP];
            let compliance = 0.02 / (b0.max(1.0) * omega * omega);
            q[..7].copy_from_slice(&[b0, c_start, f_start, compliance, 0.0, 0.0, opts.flywheel_friction_share]);
            let incs: Vec<f64> = SLIDER_INCREMENT.iter().map(|r| r * b0).collect();
            slider_start(&coarse, &q, &SLIDER_DELTAS_M, &incs, 0.3, omega_peak, false)
        }
        _ => [0.0; super::vmi::SHAPE_LEN],
    };
    // The campaign's refit of a take the search missed (`FitOptions::start_hint`): LM from the
    // pooled device of its configuration instead of the grid, then the polish.
    let hint_q = hint_base.filter(|_| b0 > 0.0).map(|mut q| {
        if !fit_b || hint_b.is_none() {
            q[0] = b0;
        }
        q[5] = q[5].max(1e-3 * DELTA_GRID_M[0]);
        q[SHAPE..].copy_from_slice(&shape0);
        q
    });
    let (starts, polish) = if b0 > 0.0 { (3, NELDER_MEAD_EVALUATIONS) } else { (2, NELDER_MEAD_EVALUATIONS / 2) };
    let mut best = if let Some(q) = hint_q {
        let (b, c, k) = (q[0], q[1], if q[3] > 0.0 { 1.0 / q[3] } else { f64::INFINITY });
        bench.noise = prep.effective_noise(|w| {
            if k.is_finite() { series_stiffness2(b, c, k, w) } else { super::linear::rigid_stiffness2(b, c, w) }
        });
        coarse.noise = bench.noise.clone();
        let first = settle(&mut bench, &mut coarse, &q, &free, &typical);
        // A free VMI flywheel whose force needs the sliders goes from the hint to stage 6 at once:
        // LM here would move b, c, f, C, the gap and the split at the hint's slider shape, and
        // stage 6's LM in all parameters moves them all again (thesis campaigns, seeds 1-6, with
        // LM skipped there: ok takes 1045 against 1043, geometric mean of the error ratios b and c
        // 0.97, f 0.98, k_e 0.92; the fit's simulated steps -2.7 %, seed 1). The start is
        // evaluated all the same.
        let iterations = if shape0[1] > 0.0 { 0 } else { 2 * LM_ITERATIONS };
        solve_resuming(&bench, q, &free, typical, iterations, true, first)
            .ok_or_else(|| FitError::Singular("output-error fit: the hint is not a finite start".into()))?
    } else {
        // Stages 1 and 2.
        let bcf0 = [b0, c_start, f_start];
        let grid = grid_search(&coarse, bcf0, opts.flywheel_friction_share, &shape0, &compliances, &deltas);
        if let Some((_, q)) = grid.first()
            && q[3] > 0.0
        {
            let (b, c, k) = (q[0], q[1], 1.0 / q[3]);
            bench.noise = prep.effective_noise(|w| series_stiffness2(b, c, k, w));
            coarse.noise = bench.noise.clone();
        }
        let first = grid.first().and_then(|(_, q)| settle(&mut bench, &mut coarse, q, &free, &typical));
        // Without inertia the landscape has fewer basins (no ringing whose phase the gap and the
        // compliance set): two LM starts and a shorter polish there (`starts`, `polish` above).
        let mut best = lm_from(&bench, &grid, starts, first)
            .ok_or_else(|| FitError::Singular("output-error fit: no finite start".into()))?;
        // Stage 3.
        let moved = (0..3).any(|i| (best.q[i] - bcf0[i]).abs() > 0.1 * bcf0[i].abs().max(typical[i]));
        if moved {
            let bcf = [best.q[0], best.q[1], best.q[2]];
            let mut grid = grid_search(&coarse, bcf, best.q[6], &best.q[SHAPE..], &compliances, &deltas);
            // A grid point in the current optimum's basin (within 10 % in gap and compliance)
            // would lead LM back there: only new basins are worth the simulations.
            let (d, c) = (best.q[5].abs(), best.q[3].abs());
            grid.retain(|(_, q)| !((q[5] - d).abs() <= 0.1 * d.max(DELTA_GRID_M[0]) && (q[3] - c).abs() <= 0.1 * c));
            if let Some(s) = lm_from(&bench, &grid, 1, None)
                && s.cost < best.cost
            {
                best = s;
            }
        }
        best
    };
    // Stage 4, with steps relative to the parameters (2 % of each to start with).
    // Not where stage 6 follows (a free VMI flywheel whose force needed the sliders): its LM in
    // all parameters, the shape included, moves every parameter, so the polish would rank points
    // around one that is left (thesis campaigns, seeds 1-6, with it skipped there: ok takes 1039
    // against 1038, the geometric mean of the error ratios c 0.99, f 0.99, b 0.99; the VF takes'
    // polish was a fifth of their simulated steps).
    if shape0[1] <= 0.0 {
        let base = best.q;
        let at = |x: &[f64]| -> [f64; NP] {
            let mut q = base;
            for (j, &i) in free.iter().enumerate() {
                q[i] = base[i] + x[j] * typical[i].max(base[i].abs());
            }
            q
        };
        let polishing = profile::enter(Stage::Polish);
        // The simplex's origin is the start, whose ranking cost decides whether the polish runs. The
        // polish's points are simulated from where the start's simulation ended (see
        // `model::BenchState`), with a short pre-roll, and all on one time grid
        // ([`PeriodicBench::on_one_grid`], [`POLISH_SUBSTEPS`]).
        let ranking = coarse.on_one_grid(POLISH_SUBSTEPS);
        let (origin_cost, origin_end) = ranking.cost_and_end(&base);
        let ranks_alike = origin_cost <= POLISH_RANKING_AGREEMENT * best.cost.max(bench.rows() as f64);
        let ranking_costs = |xs: &[Vec<f64>]| {
            ranking.costs_resumed(&xs.iter().map(|x| at(x)).collect::<Vec<_>>(), &origin_end, RESUMED_PREROLL)
        };
        let polished = ranks_alike.then(|| {
            let simplex = initial_simplex(free.len(), 0.02);
            let simplex_costs = ranking_costs(&simplex);
            nelder_mead(&ranking_costs, simplex, simplex_costs, polish * free.len())
        });
        drop(polishing);
        coarse.evaluations.set(coarse.evaluations.get() + ranking.evaluations.get());
        if let Some((x, c, start_cost)) = polished
            && c < start_cost
            && let Some(s) = solve(&bench, at(&x), &free, typical, 4)
            && s.cost < best.cost
        {
            best = s;
        }
    }
    // Stage 5, only where the search missed: a model that found its optimum reproduces the
    // force to a reduced chi-square of ~1-5 (thesis campaign, <= 2 Hz), a missed basin leaves
    // 1e2-1e6. Then LM once more from the grid's next best points, and from grids with the
    // inertance scaled (the rigid start's b is biased by the dead band at low speed); a hinted
    // take also from the hint's device at the best of its inertances scanned
    // ([`HINT_SCAN_POINTS`]). Only where that inertance is a nuisance: a take that measures b
    // gets its own search in the campaign (`fit::cli`) where the hinted fit stays above the
    // restart chi-square, and a restarted hinted fit just below it skipped that search
    // (VFMin-sin5-0.6 of the thesis campaign: 15.6 against its own search's 3.8). And not for a
    // free VMI flywheel: the VF triangle takes are fitted at reduced chi-squares of 20-100 by
    // every search (a model error, not a missed basin).
    let dof = (bench.rows().saturating_sub(free.len())).max(1) as f64;
    if (hint_q.is_none() || (stops.is_none() && !fit_inertance)) && best.cost / dof > RESTART_CHI2 {
        let mut starts: Vec<(f64, [f64; NP])> = grid_search(
            &coarse,
            [best.q[0], best.q[1], best.q[2]],
            friction_share_of(best.q[6]),
            &best.q[SHAPE..],
            &compliances,
            &deltas,
        )
        .into_iter()
        .take(RESTART_STARTS)
        .collect();
        if fit_b {
            for scale in RESTART_INERTANCE_SCALES {
                starts.extend(
                    grid_search(
                        &coarse,
                        [scale * b0, c_start, f_start],
                        opts.flywheel_friction_share,
                        &shape0,
                        &compliances,
                        &deltas,
                    )
                    .into_iter()
                    .take(1),
                );
            }
        }
        if let Some(q) = hint_q {
            let scan: Vec<[f64; NP]> = (0..HINT_SCAN_POINTS)
                .map(|k| {
                    let mut qq = q;
                    qq[0] = b0 * HINT_SCAN_LOW * HINT_SCAN_RATIO.powi(k as i32);
                    qq
                })
                .collect();
            let scanned = coarse.costs(&scan).into_iter().zip(scan).filter(|(c, _)| c.is_finite());
            starts.extend(scanned.min_by(|a, b| a.0.total_cmp(&b.0)));
        }
        starts.sort_by(|a, b| a.0.total_cmp(&b.0));
        if let Some(s) = lm_from(&bench, &starts, RESTART_STARTS, None)
            && s.cost < best.cost
        {
            best = s;
        }
    }
    // Stage 6, free VMI flywheels whose force needed the sliders: LM in all parameters, the
    // shape included. Where the best start does not reach the outer stop, the increment
    // `b_max - b_min` and `w_full` are one curvature of `b(omega)`: the increment is held.
    if shape0[1] > 0.0 {
        let mut vfree = free.clone();
        if best.q[SHAPE + 1].abs() + best.q[SHAPE + 2].abs() < 0.9 * omega_peak {
            vfree.push(SHAPE);
        }
        vfree.extend([SHAPE + 1, SHAPE + 2, SHAPE + 3]);
        // From a grid's shape, first the shape's speeds and lag with damping and friction (the
        // inertia's own parameters), then everything: in one go LM wandered off to sliders that
        // never move (w_on 12x the truth on a 15 mm / 2 Hz take, with the constant inertia of the
        // mean). From the campaign's law, everything at once: the law is the shape of the
        // campaign's fast VF sines (thesis campaigns, seeds 1-6: simulated steps -1.7 to -2.7 %,
        // no status changed, the VF takes' coverage of b, c, f 97.8 / 98.0 / 98.0 ->
        // 97.3 / 98.5 / 98.7 %, the p90 errors of all takes' b, c, f 0.245 / 0.338 / 0.541 ->
        // 0.244 / 0.333 / 0.541 %).
        let shape_first = [1, 2, SHAPE + 1, SHAPE + 2, SHAPE + 3];
        let first = if opts.slider_shape_hint.is_some() {
            None
        } else {
            solve(&bench, best.q, &shape_first, typical, LM_ITERATIONS).filter(|s| s.cost <= best.cost)
        }
        .unwrap_or_else(|| best.clone());
        let s = solve(&bench, first.q, &vfree, typical, 2 * LM_ITERATIONS)
            .filter(|s| s.cost <= first.cost)
            .unwrap_or(first);
        // Where the hint was not improved on at all, the LM skipped above after all.
        let s = if hint_q.is_some() && s.cost >= best.cost {
            solve(&bench, best.q, &free, typical, 2 * LM_ITERATIONS).filter(|t| t.cost < s.cost).unwrap_or(s)
        } else {
            s
        };
        // A shape the covariance cannot resolve (the Jacobian singular) is held as found.
        let other = coarse.evaluations.get();
        match finish(prep, &bench, s.clone(), &vfree, typical, other, opts) {
            Err(FitError::Singular(_)) => best = s,
            done => return done,
        }
    }
    finish(prep, &bench, best, &free, typical, coarse.evaluations.get(), opts)
}

/// The start of a nuisance inertance where the campaign knows the series stiffness `k_e` but no
/// inertance (the encoder takes' bare shaft), or `None` to hold `b` at zero. Through the spring the
/// rigid form sees `b - c^2 / k_e` (thesis device: -7 kg for the bare shaft's 5 kg, with a bias of
/// 12 kg), so the start is the rigid `b` plus that bias, at least the smaller of the bias and the
/// inertance `hidden_kg` whose inertial force is one noise deviation (the rigid `b` is noisy
/// there: -13 to -43 kg at 1 Hz). Only where a `b` of the bias's size moves the force by a tenth
/// of the noise or more: below that (0.05-0.1 Hz) the free `b` wandered (-54 to 15 kg) and took
/// the precision of `c` with it. On three synthetic campaigns the encoder takes' median reduced
/// chi-square went from 47-96 to 1.2-1.3 (max 4e5 -> 860-8000), their b came out 5.1-5.3 kg.
pub fn nuisance_inertance_start(rigid_b_kg: f64, c_ns_per_m: f64, k_e_n_per_m: f64, hidden_kg: f64) -> Option<f64> {
    if !(k_e_n_per_m.is_finite() && k_e_n_per_m > 0.0 && rigid_b_kg.is_finite()) {
        return None;
    }
    let bias = c_ns_per_m * c_ns_per_m / k_e_n_per_m;
    (hidden_kg <= 10.0 * bias).then(|| (rigid_b_kg + bias).max(hidden_kg.min(bias))).filter(|b| *b > 0.0)
}

/// Reduced chi-square above which the search is taken to have missed the optimum's basin.
pub(crate) const RESTART_CHI2: f64 = 20.0;

/// LM starts of the restart, and the inertance scales of its extra grids.
const RESTART_STARTS: usize = 4;
const RESTART_INERTANCE_SCALES: [f64; 3] = [0.7, 0.85, 1.2];

/// Inertances of a hinted take's restart: the hint's device (spring, gap, damping, friction) at
/// `HINT_SCAN_LOW` times the start's `b` and up in steps of `HINT_SCAN_RATIO` (0.5-2x, 2 %
/// apart), ranked on the ranking bench; LM starts from the best besides the grids' points.
/// The encoder takes' nuisance `b` starts from the rigid form's corrected for the spring
/// ([`nuisance_inertance_start`]), 30 % low at 2 Hz, and where the bare shaft's flywheel coasts
/// through the gap at each reversal (5 N of bearing friction, 5.2 kg) its basin is 2 % wide:
/// on the thesis campaign's Enco-sin8-2 the cost at the hint's device is 6.7e3 at 1.01 times the
/// true b, 3.5e4 and 1.2e5 at 0.98 and 1.04 (1.9e2 at the truth, 100 rows). LM from the hint ended
/// in other basins on Enco-sin8-2 and Enco-sin10-2 of all six thesis campaigns (reduced
/// chi-squares 130-720), Enco-sin3-5 of three and Enco-tri10-0.5 of two; the grids' restart
/// alone fixed 3 of these 8 on seeds 1-3, with the scan all 8, and 8 of 9 on seeds 4-6 (ok takes
/// 517 -> 524 and 505 -> 513, simulated steps +1 to +3 %). It needs a hint near the device: with
/// damping 3 % and friction 5 % off, the hint's valley in `b` moves with them (the coasting lasts
/// `b v / f_w`) and LM from its best point missed.
const HINT_SCAN_POINTS: usize = 71;
const HINT_SCAN_LOW: f64 = 0.5;
const HINT_SCAN_RATIO: f64 = 1.02;

/// Slider starts of stage 0, as fractions of the take's peak flywheel speed (`w_on`, `w_full -
/// w_on`), of the inertance (`b_max - b_min`), and lags `c_s / k_s` (s).
const SLIDER_ON: [f64; 4] = [0.15, 0.35, 0.6, 0.85];
const SLIDER_SPAN: [f64; 2] = [0.5, 1.5];
const SLIDER_INCREMENT: [f64; 2] = [0.05, 0.15];
const SLIDER_LAG_S: [f64; 2] = [0.02, 0.1];
/// Half-gaps of the slider grid where none is known, m.
const SLIDER_DELTAS_M: [f64; 2] = [0.02e-3, 0.1e-3];
/// The finer grid where the increment is known (campaign hint): one increment instead of two and
/// one gap, so four times the points in the speeds and the lag for the same simulations.
const SLIDER_ON_FINE: [f64; 8] = [0.1, 0.17, 0.25, 0.33, 0.42, 0.52, 0.65, 0.8];
const SLIDER_SPAN_FINE: [f64; 4] = [0.3, 0.6, 1.0, 1.6];
const SLIDER_LAG_FINE_S: [f64; 3] = [0.02, 0.06, 0.15];

/// Reduced chi-squares (of the locked sliders) a slider shape must gain to be the start.
const SLIDER_GAIN_CHI2: f64 = 25.0;

/// Stage 0 of [`fit_output_error`] on a free VMI flywheel: the slider shape to start the search
/// from. A grid of shapes on the take's speed scale, at the start's `b, c, f` (the rigid form's,
/// or the campaign hint's) and its half-gaps `deltas`, against the sliders locked at the inner stop at the same points;
/// the best shape where it gains [`SLIDER_GAIN_CHI2`] reduced chi-squares or more, else zero (the
/// sliders locked). Where they never leave the inner stop within the take's speeds (most slow
/// takes), no shape gains and the take is fitted with a constant inertia, which is its `b(omega)`
/// over the speeds it reached. (Fitted first with locked sliders and freed at the end instead, a
/// 10 mm / 2 Hz take lost its friction in the constant-inertia search: f 1e-6 N for 30.)
fn slider_start(
    coarse: &PeriodicBench,
    base: &[f64; NP],
    deltas: &[f64],
    increments_kg: &[f64],
    b_lift: f64,
    omega_peak: f64,
    fine: bool,
) -> [f64; 4] {
    let _stage = profile::enter(Stage::SliderStart);
    let b = base[0].max(1.0);
    let (ons, spans, lags): (&[f64], &[f64], &[f64]) = if fine {
        (&SLIDER_ON_FINE, &SLIDER_SPAN_FINE, &SLIDER_LAG_FINE_S)
    } else {
        (&SLIDER_ON, &SLIDER_SPAN, &SLIDER_LAG_S)
    };
    let mut locked = f64::INFINITY;
    let mut best = (f64::INFINITY, [0.0; super::vmi::SHAPE_LEN]);
    let mut dof = 1.0;
    for &delta in deltas {
        let mut q = *base;
        q[5] = delta;
        q[SHAPE..].fill(0.0);
        let r = coarse.residuals(&q);
        dof = r.len().max(1) as f64;
        let c: f64 = r.iter().map(|v| v * v).sum();
        if c.is_finite() {
            locked = locked.min(c);
        }
        let mut points: Vec<[f64; NP]> = Vec::new();
        for &on in ons {
            for &span in spans {
                for &inc in increments_kg {
                    for &lag in lags {
                        let mut qs = q;
                        qs[SHAPE..].copy_from_slice(&[inc, on * omega_peak, span * omega_peak, lag]);
                        // The sliders that move lift the cycle's mean inertance above b_min.
                        qs[0] = b - b_lift * inc;
                        points.push(qs);
                    }
                }
            }
        }
        for (cost, qs) in coarse.costs(&points).into_iter().zip(&points) {
            if cost < best.0 {
                best = (cost, qs[SHAPE..].try_into().expect("the shape's entries"));
            }
        }
    }
    let gate = SLIDER_GAIN_CHI2 * (locked / dof).max(1.0);
    if best.0 < locked - gate { best.1 } else { [0.0; super::vmi::SHAPE_LEN] }
}

/// Standard errors at the optimum, the offset from the mean force, and the prediction.
/// `other_evaluations`: simulations run on other benches (the grid's), for the count;
/// `opts`: the speed nodes of the `b(omega)` of a bench with sliders (`vf_nodes`) and the seed of
/// the standard errors' draws (`draw_seed`).
fn finish(
    prep: &Prepared,
    bench: &PeriodicBench,
    best: Solved,
    free: &[usize],
    typical: [f64; NP],
    other_evaluations: usize,
    opts: &FitOptions,
) -> Result<OutputErrorFit, FitError> {
    let _stage = profile::enter(Stage::Covariance);
    let q = best.q;
    // The optimum from rest, where LM found it resumed ([`lm_resumes`]).
    let best = if best.from_rest {
        best
    } else {
        let (mut r, ends) = bench.residuals_and_ends(&[q], &bench.input, None, bench.substeps);
        Solved { residuals: r.remove(0), end: ends[0], from_rest: true, ..best }
    };
    // The runs below resume where the simulation of the optimum from rest ended (`best.end`),
    // with a shorter pre-roll ([`covariance_resumed_preroll`]).
    let (plan, end) = (bench.plan, best.end);
    let resumed_pre = covariance_resumed_preroll(plan.pre);
    // The model's mean force in the standard errors' runs, for F0's (see [`ModelMeans`]).
    let model_means = std::cell::RefCell::new(ModelMeans::default());
    // Covariance: see `uncertainty::simulated_fit_covariance` (the bench rerun with drawn
    // displacement noise, small parameter moves for the simulation's jitter, a longer
    // pre-roll and, where it is held, another friction split). A longer pre-roll than the fit's
    // continues the optimum's simulation (which ran `pre + avg` cycles) to that many before the
    // compared cycles.
    let rerun = |cases: &[RerunCase]| -> Vec<Vec<f64>> {
        let runs: Vec<(Vec<f64>, [f64; NP])> = cases
            .iter()
            .map(|case| {
                let one = one_period(prep, case.s_harm.unwrap_or(&prep.s_harm), plan.points);
                let pre = if case.pre_roll > plan.pre {
                    case.pre_roll.saturating_sub(plan.pre + plan.avg)
                } else {
                    resumed_pre
                };
                let mut p: [f64; NP] = case.q.try_into().expect("a full parameter vector");
                p[6] = case.share;
                (resumed(&one, pre + plan.avg), p)
            })
            .collect();
        let cycles = bench.cycles_on(&runs, Some(&end));
        let mut means = model_means.borrow_mut();
        for (case, cycle) in cases.iter().zip(&cycles) {
            let mean = mean_of(cycle);
            if case.s_harm.is_some() {
                means.draws.push(mean);
            } else if case.pre_roll > plan.pre && means.longer_preroll.is_none() {
                means.longer_preroll = Some(mean);
            }
        }
        cycles.iter().map(|c| bench.residuals_of_cycle(c)).collect()
    };
    let rows: Vec<usize> = (1..=bench.k_max).step_by(2).flat_map(|k| [k, k]).collect();
    // The simulated cycle at the optimum, from the first batch (the Jacobian's, centred there).
    let at_optimum: std::cell::RefCell<Option<Vec<f64>>> = std::cell::RefCell::new(None);
    let jacobian_input = bench.resumed_input(resumed_pre);
    let residuals_many = |ps: &[Vec<f64>]| -> Vec<Vec<f64>> {
        let qs: Vec<[f64; NP]> = ps.iter().map(|p| p.as_slice().try_into().expect("a full parameter vector")).collect();
        // On the optimum's time grid, as LM's Jacobians (see `Problem::set_params`).
        let cycles = bench.simulated_on_input(&qs, &jacobian_input, Some(&end), bench.substeps_of(&q)).0;
        if qs.first() == Some(&q) && at_optimum.borrow().is_none() {
            *at_optimum.borrow_mut() = Some(cycles[0].clone());
            model_means.borrow_mut().optimum = Some(mean_of(&cycles[0]));
        }
        cycles.iter().map(|c| bench.residuals_of_cycle(c)).collect()
    };
    // The integrator's error at the optimum, from the residual change when the integration step
    // is halved (`uncertainty::converged_step_change`). It repeats every cycle, so the estimate
    // carries it as a bias; on a campaign simulated with a converged step, the thesis device's
    // k_e came out 0.1-1 % off with intervals 10x narrower than that.
    let mut halved = bench.clone();
    halved.max_step_s = 0.5 * bench.integration_step_s(&q);
    let halved_input = halved.resumed_input(resumed_pre);
    let halved_step_residuals = |p: &[f64]| {
        bench.evaluations.set(bench.evaluations.get() + 1);
        let p: [f64; NP] = p.try_into().expect("a full parameter vector");
        let cycle = halved.cycles_on_input(&[p], &halved_input, Some(&end)).remove(0);
        model_means.borrow_mut().halved_step = Some(mean_of(&cycle));
        halved.residuals_of_cycle(&cycle)
    };
    let sim = SimulatedFit {
        q: &q,
        free,
        typical: &typical,
        rows: &rows,
        weight_noise: bench.noise.as_deref(),
        residuals_many: &residuals_many,
        rerun: &rerun,
        halved_step_residuals: &halved_step_residuals,
        from_rest: &best.residuals,
        pre_roll: bench.plan.pre,
        friction_share: friction_share_of(q[6]),
        share_free: free.contains(&6),
        input_harmonics: input_harmonics(prep, plan.points),
        draw_seed: opts.draw_seed,
    };
    let (cov, mut to_converged) = super::uncertainty::simulated_fit_covariance(prep, &sim)?;
    // A shift that is not finite, or that leaves the region where one Gauss-Newton step can be
    // trusted (a direction the Jacobian barely sees, such as the speeds of sliders that hardly
    // move), leaves the estimates at the plan step's optimum; its size stays in the covariance.
    if !shift_is_local(&to_converged, &q, free, &typical) {
        to_converged.fill(0.0);
    }
    // F0 from the mean force: the model's mean with F0 = 0 against the measured mean. The
    // offset adds to the simulated force, so the cycle at the optimum less its offset gives it,
    // and the prediction as well.
    let cycle0: Vec<f64> = match at_optimum.take() {
        Some(cycle) => cycle.iter().map(|v| v - q[4]).collect(),
        None => {
            let mut q0 = q;
            q0[4] = 0.0;
            bench.evaluations.set(bench.evaluations.get() + 1);
            bench.cycle_force(&q0)
        }
    };
    // The odd harmonics do not tell the motion from its mirror image; the measured even ones do.
    // Thesis campaigns, seeds 1-6: 50 of 1614 takes predicted by the mirror image, no status
    // changed, NRMSE lower on 46 of them (VFMax-sin3-0.5 of seed 2 0.381 -> 0.060), F0 nearer
    // the truth (there -0.52 -> -0.07 N, with a standard error of 0.006 N; the p90 error of all
    // takes' F0 0.024-0.032 -> 0.023-0.029 N).
    let cycle0 = match mirror_cycle(bench, &q, &end, resumed_pre) {
        Some(mirror) if bench.even_cost(&mirror) < MIRROR_GAIN * bench.even_cost(&cycle0) => mirror,
        _ => cycle0,
    };
    let m = prep.window.len as f64;
    let f0 = prep.f_harm[0].re / m - mean_of(&cycle0);
    let noise_n = prep.force_noise_std().unwrap_or(1.0).max(1e-6);
    let f0_noise_se = prep.f_noise.as_ref().map(|p| p[0].sqrt() / m).unwrap_or(noise_n / m.sqrt());
    let f0_se = (f0_noise_se.powi(2) + model_means.take().variance()).sqrt();
    let cycle: Vec<f64> = cycle0.iter().map(|v| v + f0).collect();
    let predicted = bench.harmonics_of_cycle(&cycle);
    let predicted_force = bench.window_force_of_cycle(&cycle, prep.window.len, prep.window.dt_s);
    let col_of = |i: usize| free.iter().position(|&x| x == i);
    let se = |i: usize| col_of(i).map(|c| cov.se(c)).unwrap_or(f64::INFINITY);
    // The estimates extrapolated to a converged integration step: the optimum found with the
    // plan's step moved by the measured shift (its size stays in the covariance). On a campaign
    // simulated with a converged step, every k_e of the thesis device came out 0.05-1 % high
    // without it (pooled: z 4). The prediction and F0 stay those of the simulated model.
    let mut q = q;
    for (c, &i) in free.iter().enumerate() {
        q[i] += to_converged[c];
    }
    let compliance = Estimate::new(q[3].abs(), se(3));
    let k_e = if compliance.value > 0.0 {
        let k = 1.0 / compliance.value;
        Some(Estimate::new(k, compliance.se * k * k))
    } else {
        None
    };
    let b_omega = bench.stops.map(|stops| {
        let (points, law_mean) = vmi_inertance(prep, bench.rig, &q, free, &cov.matrix, &stops, opts.vf_nodes);
        // The take's b: the simulated inertance's time average, with the law's average's error.
        // Thesis campaigns, seeds 1-6, against the law's average: the VF sines at 1.5-3 Hz 1.0 %
        // -> 0.006 % from the truth's time average (coverage 20 -> 100 %), b's coverage over all
        // takes 88-90 -> 95.5-100 %; only VF b_kg changed, no status.
        (points, Estimate::new(bench.mean_inertance_kg(&q), law_mean.se))
    });
    let sliders = free.contains(&(SHAPE + 1)).then(|| VmiShape::from_vector(q[0], &q[SHAPE..]));
    Ok(OutputErrorFit {
        b: Estimate::new(q[0].abs(), se(0)),
        c: Estimate::new(q[1], se(1)),
        f: Estimate::new(q[2].abs(), se(2)),
        k_e,
        f0: Estimate::new(f0, f0_se),
        backlash_band: Estimate::new(2.0 * q[5].abs(), 2.0 * se(5)),
        flywheel_friction_share: col_of(6).map(|c| Estimate::new(friction_share_of(q[6]), cov.se(c))),
        predicted,
        predicted_force,
        predicted_cycle: cycle,
        b_omega,
        sliders,
        evaluations: bench.evaluations.get() + other_evaluations,
        reduced_chi2: cov.chi2 / cov.dof as f64,
    })
}

/// The model's mean force (with its offset) in the runs of the standard errors ([`finish`]),
/// from which F0's uncertainty beyond the force noise comes: F0 is the measured mean less the
/// model's, and the model's mean moves with the displacement noise that drives it, with the
/// parameters, and with the pre-roll and the integration step. Thesis campaigns, seeds 1-6: with
/// the noise's part alone F0's 95 % interval covered the truth on 71 % of the takes (at the drives
/// where the bench has several periodic motions, down to 62 % for VFMax), with these 96 % (95-97 %
/// in each configuration), the median |error| / se 0.59 (0.67 for a normal error).
///
/// The parameters' part `g^T C g` (the mean's gradient from the Jacobian's secants, the
/// parameters' covariance) was tried as well: at those drives the secants of the mean jump with
/// the motion, and it made F0's standard error 10-300 times its actual error on the VF
/// triangles and on VFMax at 3 mm (up to 2.3 N for 0.003 N). The draws' random parameter moves
/// (of the secants' size) carry the mean's response to the parameters instead.
#[derive(Default)]
struct ModelMeans {
    /// The optimum resumed as the Jacobian's runs are (the cycle F0 is taken from).
    optimum: Option<f64>,
    /// The displacement-noise draws, each with its random parameter move.
    draws: Vec<f64>,
    /// The optimum with a longer pre-roll and with the integration step halved.
    longer_preroll: Option<f64>,
    halved_step: Option<f64>,
}

impl ModelMeans {
    /// The variance of the model's mean force at the optimum (see
    /// [`super::uncertainty::offset_model_variance`]); zero where the optimum's run is missing.
    fn variance(&self) -> f64 {
        let Some(optimum) = self.optimum else {
            return 0.0;
        };
        let draws: Vec<f64> = self.draws.iter().map(|m| m - optimum).collect();
        // The converged step's change is 4/3 of the halved step's (second order, as the residuals').
        let systematic: Vec<f64> = [
            self.longer_preroll.map(|m| m - optimum),
            self.halved_step.map(|m| super::uncertainty::converged_step_change_of(m - optimum)),
        ]
        .into_iter()
        .flatten()
        .collect();
        super::uncertainty::offset_model_variance(&draws, &systematic)
    }
}

/// The mean of a series' samples (zero for none).
fn mean_of(samples: &[f64]) -> f64 {
    samples.iter().sum::<f64>() / samples.len().max(1) as f64
}

/// Most that the measured even harmonics' misfit of the optimum's mirror-image motion may be,
/// as a share of the motion's own, for the prediction to be the mirror image.
const MIRROR_GAIN: f64 = 0.5;

/// The optimum's mirror-image motion (see [`PeriodicBench::residuals`]), its averaged cycle less
/// the offset: `q` simulated from the mirrored state where the optimum's run ended (`end`, the
/// last sample of a cycle), half a period on, with `pre` cycles of pre-roll. `None` without a
/// gap (one motion) or on an odd number of points a cycle.
fn mirror_cycle(bench: &PeriodicBench, q: &[f64; NP], end: &BenchState, pre: usize) -> Option<Vec<f64>> {
    let one = bench.one_input_period();
    let half = one.len() / 2;
    if q[5] == 0.0 || !one.len().is_multiple_of(2) {
        return None;
    }
    let input = cycles_after(&one[half - 1..], one, pre + bench.plan.avg);
    let (cycles, _) = bench.simulated_on_input(&[*q], &input, Some(&end.mirrored()), bench.substeps_of(q));
    Some(cycles[0].iter().map(|v| v - q[4]).collect())
}

/// Whether the converged-step shift `shift` of the `free` parameters of `q` is finite and
/// leaves each magnitude (b, c, f, the compliance, the gap, the sliders' increment, speeds and
/// lag) on its side of zero: no more than its size (at least its typical size, `typical`).
/// The offset and the friction split's parameter take any value. The integrator's bias at the
/// fine plan's step is a per cent or so of a parameter (thesis campaign, seed 1: the largest
/// shift of each take has a median of 0.7 % and a p90 of 7 %); a shift past zero lies outside
/// the region where one Gauss-Newton step describes the model. On a single free-slider take
/// (8 mm / 2 Hz, no campaign hint) the step moved the inertance at the inner stop from 456 to
/// -4437 kg and the sliders' speeds by thousands of rad/s, which zeroed the reported b(omega).
fn shift_is_local(shift: &DVector<f64>, q: &[f64; NP], free: &[usize], typical: &[f64; NP]) -> bool {
    free.iter()
        .zip(shift.iter())
        .all(|(&i, d)| d.is_finite() && (i == 4 || i == 6 || d.abs() <= q[i].abs().max(typical[i])))
}

/// `b(omega)` of a free VMI flywheel at `nodes` speeds equally spaced up to the take's peak
/// flywheel speed (the quasi-static law of the fitted shape, `vmi::VmiShape::inertance_at`), and
/// its average over the window's speeds (whose standard error [`finish`] gives the take's `b`,
/// the simulated inertance's time average, see [`PeriodicBench::mean_inertance_kg`]: the sliders
/// lag the speed, and at 15 mm / 2 Hz on the thesis device the law's average was 1.5 % below the
/// true time average, 16 standard errors), each with its standard error from the covariance
/// `cov` of the `free` parameters (delta method, central differences of the closed-form law).
/// Shape entries not free (the sliders not needed, or the increment held) count as exact.
fn vmi_inertance(
    prep: &Prepared,
    rig: &RigConstants,
    q: &[f64; NP],
    free: &[usize],
    cov: &DMatrix<f64>,
    stops: &SliderStops,
    nodes: usize,
) -> (Vec<InertancePoint>, Estimate) {
    let g = rig.transmission_rad_per_m();
    let nodes = nodes.max(2);
    let speeds: Vec<f64> = prep.velocity_m_s.iter().map(|v| g * v.abs()).collect();
    let top = speeds.iter().fold(0.0f64, |m, w| m.max(*w));
    let law_of = |p: &[f64; NP]| VmiShape::from_vector(p[0], &p[SHAPE..]).inertance_law(stops);
    let law = |p: &[f64; NP], w: f64| law_of(p).at(w);
    let mean = |p: &[f64; NP]| {
        let law = law_of(p);
        speeds.iter().map(|&w| law.at(w)).sum::<f64>() / speeds.len().max(1) as f64
    };
    let relevant: Vec<(usize, usize)> =
        free.iter().enumerate().filter(|(_, i)| **i == 0 || **i >= SHAPE).map(|(c, &i)| (c, i)).collect();
    let estimate = |value: &dyn Fn(&[f64; NP]) -> f64| {
        let grad: Vec<f64> = relevant
            .iter()
            .map(|&(_, i)| {
                let h = 1e-6 * q[i].abs().max(1e-3);
                let (mut up, mut down) = (*q, *q);
                up[i] += h;
                down[i] -= h;
                (value(&up) - value(&down)) / (2.0 * h)
            })
            .collect();
        Estimate::new(value(q), super::uncertainty::propagated_se(&grad, |a, b| cov[(relevant[a].0, relevant[b].0)]))
    };
    let points = (0..nodes)
        .map(|j| {
            let w = top * j as f64 / (nodes - 1) as f64;
            InertancePoint { omega_rad_s: w, b: estimate(&|p| law(p, w)) }
        })
        .collect();
    (points, estimate(&mean))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::spectral::CycleWindow;

    /// Typical magnitudes of the parameter vector for the thesis device (LM's and the Jacobians'
    /// steps): b, c, f, C, F0, the half-gap, the split and the VMI shape.
    const TYPICAL: [f64; NP] = [400.0, 2000.0, 50.0, 1e-6, 1.0, 1e-5, 0.1, 40.0, 50.0, 50.0, 0.05];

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

    /// The parameter vector of a device without sliders: `[b, c, f, C, F0, delta, f_w / f]`.
    fn point_of(p: &DeviceParams) -> [f64; NP] {
        let f = p.friction_n();
        let mut x = [0.0; NP];
        x[..7].copy_from_slice(&[
            p.inertance_kg,
            p.damping_ns_per_m,
            f,
            1.0 / p.series_stiffness_n_per_m,
            p.load_cell_offset_n,
            p.backlash_half_m,
            p.flywheel_friction_n / f,
        ]);
        x
    }

    /// The data rate of the tests' takes, Hz.
    const FS: f64 = 2048.0;

    /// A sine drive of `pre` cycles and then `cycles` more at [`FS`], from zero: its samples, and
    /// where the window of the last `cycles` starts and how long it is.
    fn sine_drive(amp: f64, freq: f64, cycles: usize, pre: f64) -> (Vec<f64>, usize, usize) {
        let per = FS / freq;
        let n = ((cycles as f64 + pre) * per).round() as usize + 1;
        let s = (0..n).map(|i| amp * (2.0 * std::f64::consts::PI * freq * i as f64 / FS).sin()).collect();
        (s, (pre * per).round() as usize, (cycles as f64 * per).round() as usize)
    }

    /// A take simulated by the model itself (noise added to the force), cut to whole cycles.
    fn take(p: &DeviceParams, amp: f64, freq: f64, cycles: usize, noise: f64, seed: u64) -> Prepared {
        take_after(p, amp, freq, cycles, noise, seed, 6.0f64.max((3.0 * freq).ceil()))
    }

    #[test]
    fn a_converged_step_shift_is_applied_only_where_it_keeps_each_magnitude_on_its_side_of_zero() {
        let q = point_of(&truth());
        let typical = [1.0; NP];
        let free = [0, 1, 4, 6];
        let shift = |d: [f64; 4]| DVector::from_row_slice(&d);
        // A per-cent shift of each, and any shift of the offset and the split's parameter.
        assert!(shift_is_local(&shift([0.01 * q[0], -0.01 * q[1], 1e3, -50.0]), &q, &free, &typical));
        // The inertance carried past zero (its whole size and a little more), a damping shift
        // beyond its size, or a shift that is not finite: none is applied.
        assert!(!shift_is_local(&shift([-1.01 * q[0], 0.0, 0.0, 0.0]), &q, &free, &typical));
        assert!(!shift_is_local(&shift([0.0, 1.01 * q[1], 0.0, 0.0]), &q, &free, &typical));
        assert!(!shift_is_local(&shift([0.0, 0.0, f64::NAN, 0.0]), &q, &free, &typical));
        // Where a magnitude is below its typical size, that size is the scale.
        let small = [0.5; NP];
        assert!(shift_is_local(&shift([0.9, 0.9, 0.0, 0.0]), &small, &free, &typical));
    }

    #[test]
    fn one_grid_takes_the_step_of_its_point_for_all() {
        // One time grid for all, that of a point (as LM's trial and its moved points take): every
        // vector with the step of that point, its numbers as on the bench itself (a stiffer spring
        // alone would take more substeps).
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 3, 1.0, 7);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 6, 3, 1), 0.15);
        let x = point_of(&p);
        let mut stiffer = x;
        stiffer[3] *= 0.5;
        assert!(bench.integration_step_s(&stiffer) < bench.integration_step_s(&x), "the stiffer spring's own step");
        let ranking = bench.on_one_grid(bench.substeps_of(&x));
        assert_eq!(ranking.integration_step_s(&stiffer), bench.integration_step_s(&x));
        assert_eq!(ranking.costs(&[x]), bench.costs(&[x]));
        assert_ne!(ranking.costs(&[stiffer]), bench.costs(&[stiffer]));
        assert_eq!(ranking.evaluations.get(), 2);
    }

    #[test]
    fn lm_takes_its_trials_moved_points_with_the_trials_step() {
        // A point just stiffer than a substep boundary: its compliance's forward step crosses it,
        // so that moved point alone would take one substep fewer a point.
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 3, 1.0, 7);
        let rig = RigConstants::default();
        let plan = SimPlan::new(&prep, compared_harmonics(&prep), POINTS_PER_HARMONIC, 3, 1)
            .with_min_steps(FINE_STEPS_PER_CYCLE)
            .on_window_phases(&prep, WINDOW_PHASES_CAP);
        let bench = PeriodicBench::new(&prep, &rig, plan, 0.15);
        let typical = TYPICAL;
        let free = [0usize, 1, 2, 3, 5, 6];
        let mut q = point_of(&p);
        let (mut stiff, mut soft) = (0.05 * q[3], 20.0 * q[3]);
        let with = |c: f64| {
            let mut x = q;
            x[3] = c;
            bench.substeps_of(&x)
        };
        assert!(with(stiff) > with(soft), "premise: the compliance sets the substeps");
        while soft - stiff > 1e-7 * soft {
            let mid = 0.5 * (stiff + soft);
            if with(mid) > with(soft) { stiff = mid } else { soft = mid }
        }
        q[3] = stiff;
        let moved = trial_companions(&q, &free, &typical);
        let column = free.iter().position(|&i| i == 3).expect("the compliance is free");
        assert!(bench.substeps_of(&moved[column]) < bench.substeps_of(&q), "premise: the step crosses");
        let problem = Problem::new(&bench, q, &free, typical, 1, false, None);
        let on_trials_grid = bench.on_one_grid(bench.substeps_of(&q)).residuals_many(&moved);
        let own_grids = bench.residuals_many(&moved);
        assert_eq!(problem.speculated, on_trials_grid);
        assert_ne!(problem.speculated[column], own_grids[column]);
        // The settle check's batch, handed to LM as its first trial, is that trial's too.
        let (mut settled, mut settled_coarse) = (bench.clone(), bench.clone());
        // (The first check may lengthen the pre-roll; the second keeps it.)
        let _ = settle(&mut settled, &mut settled_coarse, &q, &free, &typical);
        let first = settle(&mut settled, &mut settled_coarse, &q, &free, &typical).expect("the pre-roll stays");
        let anew = Problem::new(&settled, q, &free, typical, 1, false, None);
        assert_eq!(first.residuals[1..], anew.speculated[..]);
        // The trial itself as on the bench, and the other columns of its Jacobian on its grid too.
        assert_eq!(problem.r.as_slice(), bench.residuals(&q).as_slice());
        let r = DVector::from_vec(bench.residuals(&q));
        let all = fd_jacobian(&bench, &q, &free, &typical, &r, &[], (bench.input.as_slice(), None));
        let from_trial =
            fd_jacobian(&bench, &q, &free, &typical, &r, &problem.speculated, (bench.input.as_slice(), None));
        assert_eq!(all, from_trial);
    }

    #[test]
    fn resumed_secants_are_those_from_rest() {
        // The standard errors' Jacobian from runs resumed at the optimum's end with half the
        // pre-roll (`covariance_resumed_preroll`), against one from rest with 40 cycles: as close
        // as the one from rest with the fit's pre-roll. 1 Hz without the gap (its impacts make
        // any secant jitter, see `forward_difference_jacobian_agrees_with_central_differences`).
        let p = DeviceParams { backlash_half_m: 0.0, ..truth() };
        let prep = take(&p, 0.008, 1.0, 3, 1.0, 5);
        let rig = RigConstants::default();
        let pre = preroll_cycles(p.inertance_kg, p.damping_ns_per_m, 1.0, 12.0);
        let on = |pre: usize| {
            PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 8, pre, 2), 0.15)
        };
        let (bench, long) = (on(pre), on(MAX_PREROLL));
        let x = point_of(&p);
        let end = bench.simulated_on_input(&[x], &bench.input, None, bench.substeps).1[0];
        let input = bench.resumed_input(covariance_resumed_preroll(pre));
        assert!(input.len() < bench.input.len(), "a shorter run: {} of {} samples", input.len(), bench.input.len());
        let points =
            |ps: &[Vec<f64>]| -> Vec<[f64; NP]> { ps.iter().map(|v| v.as_slice().try_into().unwrap()).collect() };
        let resumed = |ps: &[Vec<f64>]| bench.residuals_on_input(&points(ps), &input, Some(&end));
        let from_rest = |ps: &[Vec<f64>]| bench.residuals_many(&points(ps));
        let settled = |ps: &[Vec<f64>]| long.residuals_many(&points(ps));
        let typical = TYPICAL;
        let free = [0usize, 1, 2, 3];
        let jacobian = |f: &crate::fit::uncertainty::ResidualsMany| {
            use crate::fit::uncertainty::{SIMULATED_JACOBIAN_STEP, central_jacobian};
            central_jacobian(f, &x, &free, &typical, SIMULATED_JACOBIAN_STEP)
        };
        let ((r_rest, j_rest), (r_resumed, j_resumed), (_, j_settled)) =
            (jacobian(&from_rest), jacobian(&resumed), jacobian(&settled));
        // The resumed runs have settled longer: their residuals differ from those from rest by what
        // the settle check lets a longer pre-roll change.
        let change = (&r_resumed - &r_rest).norm_squared();
        assert!(change <= SETTLED_CHI2_PER_ROW * bench.rows() as f64, "residuals changed by {change} (squared)");
        for (c, i) in free.iter().enumerate() {
            let off = |j: &DMatrix<f64>| (j.column(c) - j_settled.column(c)).norm() / j_settled.column(c).norm();
            println!("parameter {i}: secants off by {:.1e} resumed, {:.1e} from rest", off(&j_resumed), off(&j_rest));
            assert!(off(&j_resumed) <= 1e-3 && off(&j_rest) <= 1e-3, "parameter {i}");
        }
    }

    /// [`take`] with the window starting `pre` cycles after the drive.
    fn take_after(p: &DeviceParams, amp: f64, freq: f64, cycles: usize, noise: f64, seed: u64, pre: f64) -> Prepared {
        let (s, start, len) = sine_drive(amp, freq, cycles, pre);
        let rig = RigConstants::default();
        let force = simulate_bench_force_with(p, &rig, 1.0 / FS, &s, &crate::synth::take::synthetic_bench_options());
        let mut g = crate::fit::testutil::gauss(seed);
        let force: Vec<f64> = force.iter().map(|f| f + noise * g()).collect();
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / FS };
        Prepared::new(w, start, s[start..start + len].to_vec(), force[start..start + len].to_vec(), 0.0, 200.0)
    }

    #[test]
    fn recovers_stiffness_and_backlash_from_a_simulated_take() {
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 6, 2.0, 11);
        let rig = RigConstants::default();
        // Start where the pipeline starts: the rigid-form linear fit of the same window.
        let start = rigid_start(&prep);
        eprintln!("rigid start {start:?}");
        let fit = fit_output_error(&prep, &rig, &start, true, &FitOptions::default()).unwrap();
        let k = fit.k_e.unwrap();
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 0.02, "b {:?}", fit.b);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.05, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.1, "f {:?}", fit.f);
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 0.15, "k_e {k:?}");
        assert!((fit.backlash_band.value - 2.0 * p.backlash_half_m).abs() < 0.02e-3, "{:?}", fit.backlash_band);
        assert!((fit.f0.value - p.load_cell_offset_n).abs() < 1.0, "{:?}", fit.f0);
        // Budget: two rounds of the (gap, compliance) grid (15 x 17 here), four LM runs of at
        // most 8 iterations, a Nelder-Mead polish of `NELDER_MEAD_EVALUATIONS` per free
        // parameter (40 when the budget was set, 16 now) and the standard errors (was 2000;
        // 950 before the friction split was freed: one more simulation per Jacobian; 1100 before
        // the step-halving of the standard errors and this take's converged synthesis, 1104 after;
        // 1227 since the polish simulates the next step's candidates beside each step's, in lanes
        // that advanced anyway: `nelder_mead`).
        eprintln!("{} simulations", fit.evaluations);
        assert!(fit.evaluations < 1280, "{} simulations", fit.evaluations);
    }

    /// The rigid-form start of the pipeline for a prepared take.
    fn rigid_start(prep: &Prepared) -> DeviceParams {
        let rigid = crate::fit::linear::fit_rigid(
            &prep.window,
            &prep.s_harm,
            &prep.velocity_m_s,
            &prep.f_harm,
            prep.f_noise.clone(),
        )
        .unwrap();
        DeviceParams {
            inertance_kg: rigid.b().max(0.0),
            damping_ns_per_m: rigid.c(),
            motor_friction_n: rigid.f(),
            flywheel_friction_n: 0.0,
            series_stiffness_n_per_m: f64::INFINITY,
            backlash_half_m: 0.0,
            load_cell_offset_n: rigid.f0(),
            vmi: None,
        }
    }

    #[test]
    fn recovers_damping_and_friction_at_low_frequency_where_b_is_below_the_noise() {
        // 0.1 Hz, 12 mm: the peak inertial force b A w^2 = 2.0 N is below three noise
        // standard deviations (2 N), so b is not identified; c and f still are.
        let p = truth();
        let (amp, freq, noise) = (0.012, 0.1, 2.0);
        let inertial = p.inertance_kg * amp * (2.0 * std::f64::consts::PI * freq).powi(2);
        assert!(inertial < 3.0 * noise, "premise: inertial force {inertial} N below the noise");
        let prep = take(&p, amp, freq, 3, noise, 23);
        let rig = RigConstants::default();
        let start = rigid_start(&prep);
        eprintln!("rigid start {start:?}");
        let fit = fit_output_error(&prep, &rig, &start, false, &FitOptions::default()).unwrap();
        eprintln!("{} simulations; c {:?} f {:?}", fit.evaluations, fit.c, fit.f);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.05, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.1, "f {:?}", fit.f);
        assert!((fit.f0.value - p.load_cell_offset_n).abs() < 1.0, "{:?}", fit.f0);
        // The model force follows the measured one to near the noise (the force's r.m.s.
        // is ~50 N, the noise 2 N): not the ~1.0 of a fit that lost the force.
        let (nrmse, _) = prep.goodness(&fit.predicted_force);
        assert!(nrmse < 0.1, "nrmse {nrmse}");
        // 614 since the polish simulates its next step's candidates beside each step's (590 before,
        // see `nelder_mead`).
        assert!(fit.evaluations < 640, "{} simulations", fit.evaluations);
    }

    /// A second device (the second synthetic campaign's: friction split 0.2, gap 0.14 mm).
    fn second_device() -> DeviceParams {
        DeviceParams {
            inertance_kg: 410.0,
            damping_ns_per_m: 4500.0,
            motor_friction_n: 35.2,
            flywheel_friction_n: 8.8,
            series_stiffness_n_per_m: 2.2e6,
            backlash_half_m: 0.07e-3,
            load_cell_offset_n: 3.0,
            vmi: None,
        }
    }

    /// Fit options with a campaign hint off the truth `p` as an anchors' device would be: `b`
    /// and `k_e` scaled as given, `c` 3 % high, `f` 5 % low.
    fn hinted_near(p: &DeviceParams, b_scale: f64, k_scale: f64) -> FitOptions {
        let hint = DeviceParams {
            inertance_kg: b_scale * p.inertance_kg,
            damping_ns_per_m: 1.03 * p.damping_ns_per_m,
            motor_friction_n: 0.95 * p.motor_friction_n,
            flywheel_friction_n: 0.95 * p.flywheel_friction_n,
            series_stiffness_n_per_m: k_scale * p.series_stiffness_n_per_m,
            ..p.clone()
        };
        FitOptions { start_hint: Some(hint), ..FitOptions::default() }
    }

    #[test]
    fn a_slow_take_fits_the_inertance_it_cannot_measure_from_the_campaign_hint() {
        // 5 mm / 0.2 Hz: the peak inertial force b A w^2 = 3.2 N is near the noise (1.5 N), yet
        // the inertia sets how long the flywheel coasts in the gap after each reversal. Held at
        // the rigid form's value (noise, -300..340 kg on such takes) it biased c and f and left a
        // reduced chi-square of 1e2-1e4 on the thesis campaign; free from the hint, the fit
        // reaches the noise.
        let p = second_device();
        let prep = take(&p, 0.005, 0.2, 3, 1.5, 41);
        let rig = RigConstants::default();
        let start = rigid_start(&prep);
        let opts = hinted_near(&p, 1.01, 1.1);
        let fit = fit_output_error(&prep, &rig, &start, false, &opts).unwrap();
        eprintln!(
            "{} simulations; chi2 {} b {:?} c {:?} f {:?}",
            fit.evaluations, fit.reduced_chi2, fit.b, fit.c, fit.f
        );
        assert!(fit.reduced_chi2 < 3.0, "reduced chi-square {}", fit.reduced_chi2);
        for (name, e, truth) in [("c", fit.c, p.damping_ns_per_m), ("f", fit.f, p.friction_n())] {
            assert!((e.value / truth - 1.0).abs() < 0.01, "{name} {e:?} for {truth}");
            assert!((e.value - truth).abs() <= 1.96 * e.se, "{name} {e:?}: interval misses {truth}");
        }
    }

    #[test]
    fn a_5_hz_take_with_backlash_contacts_is_reproduced_to_the_noise() {
        // 8 mm / 5 Hz: a contact at 0.25 m/s closes the 0.14 mm gap in about one step of the
        // plan's 256 points per cycle; with 1024 integration steps per cycle the fit from the
        // campaign hint (as the second pass fits a 5 Hz take) reproduces the force (at the
        // plan's step: reduced chi-square 118 on CF-sin8-5 of the thesis campaign).
        let p = second_device();
        let prep = take(&p, 0.008, 5.0, 10, 1.5, 43);
        let rig = RigConstants::default();
        let opts = hinted_near(&p, 1.003, 1.02);
        let fit = fit_output_error(&prep, &rig, &rigid_start(&prep), true, &opts).unwrap();
        eprintln!(
            "{} simulations; chi2 {} b {:?} c {:?} f {:?} k {:?}",
            fit.evaluations, fit.reduced_chi2, fit.b, fit.c, fit.f, fit.k_e
        );
        assert!(fit.reduced_chi2 < 5.0, "reduced chi-square {}", fit.reduced_chi2);
        let k = fit.k_e.unwrap();
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 0.002, "b {:?}", fit.b);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.01, "c {:?}", fit.c);
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 0.01, "k_e {k:?}");
    }

    #[test]
    fn the_fine_plan_samples_the_cycle_at_the_phases_of_the_windows_samples() {
        // 20 cycles of 204.8 samples (10 Hz at 2048 Hz) fall on 4096 / gcd(4096, 20) = 1024
        // phases of the cycle; 10 cycles of 409.6 (5 Hz) on 2048; 6 of 1024 (2 Hz) on 1024.
        let p = DeviceParams::thesis_default(crate::runname::Config::CF, &RigConstants::default());
        for (freq, cycles, phases) in [(10.0, 20, 1024), (5.0, 10, 2048), (2.0, 6, 1024)] {
            let prep = take(&p, 0.003, freq, cycles, 1.5, 3);
            let plan = SimPlan::new(&prep, compared_harmonics(&prep), POINTS_PER_HARMONIC, 3, 4);
            assert_eq!(plan.on_window_phases(&prep, WINDOW_PHASES_CAP).points, phases, "{freq} Hz");
            // Past the cap, or on a window whose length is not a whole number of periods (a
            // measured period), the plan keeps its points.
            assert_eq!(plan.on_window_phases(&prep, phases - 1), plan, "{freq} Hz");
            let off = Prepared { mismatch: 0.3, ..prep.clone() };
            assert_eq!(plan.on_window_phases(&off, WINDOW_PHASES_CAP), plan, "{freq} Hz");
        }
    }

    #[test]
    fn a_3_mm_10_hz_take_near_the_series_resonance_gives_its_friction() {
        // The thesis device at 3 mm / 10 Hz (series resonance 14 Hz): its backlash contacts put
        // harmonics up to the kHz into the force, which the 2048 Hz samples fold onto the
        // window's harmonic bins as a cycle of 1024 points does. Simulated on the plan's 128
        // points a cycle, the fit from the campaign hint ended at a reduced chi-square of 17
        // and f -16 % (CF-sin3-10 of the thesis campaign; this take: 11 and f -5 %, against 1.5
        // and -4 % now).
        let p = DeviceParams::thesis_default(crate::runname::Config::CF, &RigConstants::default());
        let prep = take(&p, 0.003, 10.0, 20, 1.5, 17);
        let rig = RigConstants::default();
        let opts = hinted_near(&p, 1.003, 1.02);
        let fit = fit_output_error(&prep, &rig, &rigid_start(&prep), true, &opts).unwrap();
        eprintln!("chi2 {} b {:?} c {:?} f {:?} k {:?}", fit.reduced_chi2, fit.b, fit.c, fit.f, fit.k_e);
        assert!(fit.reduced_chi2 < 3.0, "reduced chi-square {}", fit.reduced_chi2);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.10, "f {:?}", fit.f);
        let k = fit.k_e.unwrap();
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 0.02, "k_e {k:?}");
    }

    #[test]
    fn a_take_whose_gap_motion_settles_slowly_is_fitted_at_its_settled_cycle() {
        // The thesis device at 5 mm / 2 Hz, measured 40 cycles after the drive started: its
        // flywheel's place in the gap settles by a factor of ~0.83 a cycle, far slower than the
        // ringing the plan's pre-roll allows for (3 cycles). The fit's pre-roll is lengthened
        // until the compared cycles no longer change; with the plan's it ended at a reduced
        // chi-square of 134, b -0.23 %, k_e -0.57 % (here 3.6: the plan's integration step, see
        // `FINE_STEPS_PER_CYCLE`; b and k_e to 0.01 %).
        let p = DeviceParams::thesis_default(crate::runname::Config::CF, &RigConstants::default());
        let prep = take_after(&p, 0.005, 2.0, 20, 1.5, 23, 40.0);
        let rig = RigConstants::default();
        let opts = hinted_near(&p, 1.003, 1.02);
        let fit = fit_output_error(&prep, &rig, &rigid_start(&prep), true, &opts).unwrap();
        eprintln!("chi2 {} b {:?} c {:?} f {:?} k {:?}", fit.reduced_chi2, fit.b, fit.c, fit.f, fit.k_e);
        assert!(fit.reduced_chi2 < 10.0, "reduced chi-square {}", fit.reduced_chi2);
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 1e-3, "b {:?}", fit.b);
        let k = fit.k_e.unwrap();
        assert!((k.value / p.series_stiffness_n_per_m - 1.0).abs() < 1e-3, "k_e {k:?}");
    }

    #[test]
    fn a_slow_take_repeats_from_cycle_to_cycle_so_one_cycle_is_compared() {
        // Thesis device: the ringing decays at c / 2b = 8.2 /s, twelve e-folds in 1.46 s, half a
        // cycle below 1 / (24 tau) = c / 48 b = 0.342 Hz.
        let rig = RigConstants::default();
        let p = DeviceParams::thesis_default(crate::runname::Config::CF, &rig);
        let (b, c) = (p.inertance_kg, p.damping_ns_per_m);
        assert!((c / (48.0 * b) - 0.3425).abs() < 1e-3, "premise: the thesis device, {b} kg, {c} N s/m");
        assert_eq!(compared_cycles(b, c, 0.3), 1);
        assert_eq!(compared_cycles(b, c, 0.4), 2);
        assert_eq!(compared_cycles(0.0, c, 10.0), 1, "no inertia, nothing rings");
        assert_eq!(compared_cycles(b, 0.0, 0.05), 2, "no damping, the ringing never decays");
        // The premise: from rest, with the gap, 3 mm at the data rate, the third and fourth cycles
        // are the same motion where one cycle is compared (0.3 Hz: the ringing is gone and at each
        // reversal the flywheel stops in the gap and is picked up by the other face; the second
        // cycle still differs by 12 mN, what the pre-roll and its check are for), not where two are
        // (2 Hz: the flywheel's place in the gap carries over from cycle to cycle, by 25 N).
        let cycle_change = |freq: f64| {
            let per = (2048.0 / freq).round() as usize;
            let s: Vec<f64> =
                (0..4 * per).map(|i| 0.003 * (2.0 * std::f64::consts::PI * i as f64 / per as f64).sin()).collect();
            let force = crate::model::simulate_bench_force(&p, &rig, 1.0 / 2048.0, &s);
            force[2 * per..3 * per].iter().zip(&force[3 * per..]).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
        };
        let (slow, fast) = (cycle_change(0.3), cycle_change(2.0));
        assert!(slow < 1e-6, "0.3 Hz: cycles 3 and 4 differ by {slow} N");
        assert!(fast > 1.0, "2 Hz: cycles 3 and 4 differ by {fast} N");
    }

    #[test]
    fn lm_on_a_quiet_take_resumed_from_its_best_points_finds_the_optimum_from_rest() {
        // 0.1 Hz, 8 mm, with the gap: the ringing (c / 2b = 3.1 /s) decays by twelve e-folds within
        // half a cycle, so one cycle is compared and LM resumes its points (`lm_resumes`).
        let p = truth();
        let (b, c, freq) = (p.inertance_kg, p.damping_ns_per_m, 0.1);
        let prep = take(&p, 0.008, freq, 3, 1.0, 11);
        let rig = RigConstants::default();
        let plan =
            SimPlan::new(&prep, compared_harmonics(&prep), POINTS_PER_HARMONIC, preroll_cycles(b, c, freq, 12.0), 1);
        assert_eq!(compared_cycles(b, c, freq), 1, "premise: a quiet take");
        let bench = PeriodicBench::new(&prep, &rig, plan, 0.15);
        assert!(lm_resumes(&bench));
        let typical = TYPICAL;
        let free = [0usize, 1, 2, 3, 5];
        // From 5 % off in c and f, 10 % in the compliance.
        let mut start = point_of(&p);
        (start[1], start[2], start[3]) = (1.05 * start[1], 0.95 * start[2], 1.1 * start[3]);
        let resumed = solve_resuming(&bench, start, &free, typical, LM_ITERATIONS, true, None).unwrap();
        let from_rest = solve_resuming(&bench, start, &free, typical, LM_ITERATIONS, false, None).unwrap();
        assert!(!resumed.from_rest && from_rest.from_rest, "premise: LM moved and resumed its points");
        // The two optima agree far within the estimates' standard errors (the whitened residuals'
        // Jacobian at the optimum from rest, unit noise): to a tenth of one.
        let r = DVector::from_vec(from_rest.residuals.clone());
        let j = fd_jacobian(&bench, &from_rest.q, &free, &typical, &r, &[], (bench.input.as_slice(), None));
        let cov = (j.transpose() * &j).try_inverse().unwrap();
        for (col, &i) in free.iter().enumerate() {
            let (d, se) = (resumed.q[i] - from_rest.q[i], cov[(col, col)].sqrt());
            assert!(d.abs() < 0.1 * se, "parameter {i}: {} against {} (se {se})", resumed.q[i], from_rest.q[i]);
        }
        // And the resumed cost is the cost from rest at its point, to the settled criterion.
        let cost_from_rest = bench.costs(&[resumed.q])[0];
        let settled = SETTLED_CHI2_PER_ROW * bench.rows() as f64;
        assert!((resumed.cost - cost_from_rest).abs() < settled, "{} against {cost_from_rest}", resumed.cost);
    }

    #[test]
    fn lm_takes_its_first_trial_from_the_settle_check_where_the_pre_roll_stays() {
        let p = truth();
        let (b, c, freq) = (p.inertance_kg, p.damping_ns_per_m, 1.0);
        let prep = take(&p, 0.008, freq, 4, 1.0, 5);
        let rig = RigConstants::default();
        let plan = |pre| SimPlan::new(&prep, compared_harmonics(&prep), POINTS_PER_HARMONIC, pre, 2);
        let typical = TYPICAL;
        let free = [0usize, 1, 2, 3, 5, 6];
        let start = point_of(&p);
        let settled = preroll_cycles(b, c, freq, 12.0).max(
            settled_preroll(
                &PeriodicBench::new(&prep, &rig, plan(preroll_cycles(b, c, freq, 12.0)), 0.15),
                &start,
                &[],
            )
            .0,
        );
        // At the settled pre-roll the check keeps it and hands LM its first trial: LM's first
        // residuals are those of a trial simulated anew, and it simulates no first trial itself.
        let mut bench = PeriodicBench::new(&prep, &rig, plan(settled), 0.15);
        let mut coarse = bench.clone();
        let first = settle(&mut bench, &mut coarse, &start, &free, &typical).expect("the pre-roll stays");
        assert_eq!(bench.plan.pre, settled);
        assert_eq!(first.moved.len(), free.len(), "the trial's lanes: its point and six moved points");
        let before = bench.evaluations.get();
        let given = Problem::new(&bench, start, &free, typical, 1, true, Some(first));
        assert_eq!(bench.evaluations.get(), before, "no simulation for the first trial");
        let anew = Problem::new(&bench, start, &free, typical, 1, true, None);
        let bits = |v: &DVector<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&given.r), bits(&anew.r));
        assert_eq!(given.speculated, anew.speculated);
        // Another point's trial, or another set of free parameters, is simulated as before.
        let other = settle(&mut bench, &mut coarse, &start, &free, &typical).unwrap();
        let before = bench.evaluations.get();
        let mut moved = start;
        moved[1] *= 1.01;
        let _ = Problem::new(&bench, moved, &free, typical, 1, true, Some(other));
        assert_eq!(bench.evaluations.get(), before + 1 + free.len());
        let other = settle(&mut bench, &mut coarse, &start, &free, &typical).unwrap();
        let before = bench.evaluations.get();
        let _ = Problem::new(&bench, start, &free[..5], typical, 1, true, Some(other));
        assert_eq!(bench.evaluations.get(), before + 6);
        // Where the check lengthens the pre-roll, there is no trial to hand on.
        let mut short = PeriodicBench::new(&prep, &rig, plan(1), 0.15);
        let mut short_coarse = short.clone();
        assert!(settled > 1, "premise: the gap motion settles over more than a cycle");
        assert!(settle(&mut short, &mut short_coarse, &start, &free, &typical).is_none());
        assert_eq!(short.plan.pre, settled);
    }

    #[test]
    fn the_nuisance_inertance_starts_from_the_rigid_form_corrected_for_the_spring() {
        // Thesis device, bias c^2 / k_e = 6000^2 / 3e6 = 12 kg.
        let start = |rigid, hidden| nuisance_inertance_start(rigid, 6000.0, 3.0e6, hidden);
        assert!((start(-7.0, 1.0).unwrap() - 5.0).abs() < 1e-12);
        // A rigid b too noisy to correct: the smaller of the bias and the hidden inertance.
        assert!((start(-40.0, 3.8).unwrap() - 3.8).abs() < 1e-12);
        assert!((start(-40.0, 100.0).unwrap() - 12.0).abs() < 1e-12);
        // A b of the bias's size below a tenth of the noise, or no spring known: held at zero.
        assert_eq!(start(-7.0, 121.0), None);
        assert_eq!(nuisance_inertance_start(-7.0, 6000.0, f64::INFINITY, 1.0), None);
    }

    #[test]
    fn a_negative_inertance_step_is_reflected_not_clamped() {
        // The inertance enters as its absolute value, as C, delta and the share do: clamped at
        // zero, an LM step below it had no gradient to come back by, and the standard errors
        // conditioned on b = 0 (data/'s Enco-tri10-0.5 ended at b -2.1 kg with c and f at z 12).
        let p = DeviceParams { inertance_kg: 5.2, ..second_device() };
        let prep = take(&p, 0.008, 2.0, 4, 1.5, 5);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 6, 3, 2), 0.0);
        let mut x = [0.0; NP];
        x[..7].copy_from_slice(&[5.2, 4500.0, 44.0, 1.0 / 2.2e6, 3.0, 0.07e-3, 0.2]);
        let mut neg = x;
        neg[0] = -5.2;
        assert_eq!(bench.residuals(&x), bench.residuals(&neg));
        let mut zero = x;
        zero[0] = 0.0;
        assert_ne!(bench.residuals(&zero), bench.residuals(&neg));
    }

    #[test]
    fn a_batchs_cycles_are_each_points_and_the_offset_only_adds_to_them() {
        // The covariance takes the optimum's cycle from its Jacobian's batch, and the cycle without
        // the load-cell offset (for F0) from it less the offset: the simulator adds the offset to
        // the force it simulated, so the two differ by rounding only.
        let p = truth();
        let prep = take(&p, 0.008, 2.0, 3, 1.0, 5);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 6, 3, 2), 0.15);
        let q = point_of(&p);
        let mut moved = q;
        moved[1] *= 1.01;
        let cycles = bench.cycles_many(&[q, moved]);
        assert_eq!(cycles, vec![bench.cycle_force(&q), bench.cycle_force(&moved)]);
        assert_eq!(bench.residuals_of_cycle(&cycles[0]), bench.residuals(&q));
        let mut q0 = q;
        q0[4] = 0.0;
        let without = bench.cycle_force(&q0);
        let worst = cycles[0].iter().zip(&without).fold(0.0f64, |m, (a, b)| m.max((a - q[4] - b).abs()));
        assert!(worst < 1e-9, "cycle less its offset {worst} N off the cycle without it");
        assert!(cycles[0].iter().zip(&cycles[1]).any(|(a, b)| a != b), "premise: the points differ");
    }

    #[test]
    fn the_residual_rows_are_counted_without_a_simulation() {
        let p = second_device();
        let prep = take(&p, 0.008, 2.0, 4, 1.5, 5);
        let rig = RigConstants::default();
        let bench = PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 6, 1, 1), 0.0);
        let mut x = [0.0; NP];
        x[..7].copy_from_slice(&[p.inertance_kg, 4500.0, 44.0, 1.0 / 2.2e6, 0.0, 0.07e-3, 0.2]);
        assert_eq!(bench.rows(), bench.residuals(&x).len());
    }

    #[test]
    fn a_cycle_on_the_samples_is_the_floor_and_fract_interpolation() {
        // The reference: the phase's fractional part and its floor as f64 functions.
        let reference = |cycle: &[f64], per: f64, len: usize, dt: f64| -> Vec<f64> {
            let points = cycle.len();
            (0..len)
                .map(|n| {
                    let u = ((n as f64 * dt) / per).fract() * points as f64;
                    let i = u.floor() as usize % points;
                    let a = u - u.floor();
                    cycle[i] * (1.0 - a) + cycle[(i + 1) % points] * a
                })
                .collect()
        };
        let mut rng = crate::model::measurement::NoiseRng::new(5);
        for (points, per, dt, len) in [
            (2048, 0.5, 1.0 / 2048.0, 20480),
            (1000, 3.3, 1.0 / 2048.0, 30000),
            (7, 1.0, 0.1, 1000),
            (128, 0.1, 1.0 / 2048.0, 9000),
        ] {
            let cycle: Vec<f64> = (0..points).map(|_| rng.normal()).collect();
            assert_eq!(cycle_on_samples(&cycle, per, len, dt), reference(&cycle, per, len, dt), "{points} points");
        }
    }

    #[test]
    fn nelder_mead_ahead_takes_the_same_steps_in_fewer_batches() {
        // A tilted bowl over four coordinates: the speculated steps' values are the function's at
        // the same points, so the search is the same; where the guess holds it saves a batch.
        let f = |x: &[f64]| {
            (x[0] - 0.3).powi(2) + 4.0 * (x[1] + 0.2).powi(2) + 9.0 * (x[2] - 0.1).powi(2) + x[3].powi(2) + x[0] * x[3]
        };
        let batches = std::cell::Cell::new(0);
        let many = |xs: &[Vec<f64>]| {
            batches.set(batches.get() + 1);
            xs.iter().map(|x| f(x)).collect::<Vec<f64>>()
        };
        let simplex = initial_simplex(4, 0.1);
        let values: Vec<f64> = simplex.iter().map(|x| f(x)).collect();
        let plain = nelder_mead_ahead(&many, simplex.clone(), values.clone(), 200, false);
        let plain_batches = batches.replace(0);
        let ahead = nelder_mead_ahead(&many, simplex, values, 200, true);
        assert_eq!(ahead, plain);
        assert!(batches.get() < plain_batches, "{} batches against {plain_batches}", batches.get());
        assert!(plain.1 < 1e-4, "minimum value {}", plain.1);
    }

    #[test]
    fn nelder_mead_finds_a_quadratics_minimum_evaluating_batches_as_single_points() {
        // A bowl with its minimum at (0.3, -0.2, 0.1), from the closed form.
        let f = |x: &[f64]| (x[0] - 0.3).powi(2) + 4.0 * (x[1] + 0.2).powi(2) + 9.0 * (x[2] - 0.1).powi(2);
        let many = |xs: &[Vec<f64>]| xs.iter().map(|x| f(x)).collect::<Vec<f64>>();
        let simplex = initial_simplex(3, 0.1);
        let values = many(&simplex);
        let (x, v, at_origin) = nelder_mead(&many, simplex, values, 600);
        assert_eq!(at_origin, f(&[0.0; 3]));
        assert!(v < 1e-8, "minimum value {v}");
        for (got, want) in x.iter().zip([0.3, -0.2, 0.1]) {
            assert!((got - want).abs() < 1e-3, "{x:?}");
        }
    }

    /// The start of an encoder take as the pipeline gives it: the rigid form's, with its `b` as
    /// it comes (unweighted), negative for the bare shaft.
    fn encoder_start(prep: &Prepared) -> DeviceParams {
        let rigid =
            crate::fit::linear::fit_rigid(&prep.window, &prep.s_harm, &prep.velocity_m_s, &prep.f_harm, None).unwrap();
        DeviceParams { inertance_kg: rigid.b(), ..rigid_start(prep) }
    }

    #[test]
    fn an_encoder_take_fits_the_bare_shaft_as_a_nuisance() {
        // 8 mm / 5 Hz on the bare shaft (5.2 kg): the rigid form sees b - c^2 / k_e < 0, so the
        // take cannot report b, and held at zero the model left reduced chi-squares of 1e4-4e5
        // on the thesis campaign's encoder takes, with f 6-7 % low. The hint is the CF device's
        // spring, damping and friction without an inertance, as the campaign gives it.
        let p = DeviceParams { inertance_kg: 5.2, ..second_device() };
        let prep = take(&p, 0.008, 5.0, 10, 1.5, 47);
        let rig = RigConstants::default();
        let start = encoder_start(&prep);
        assert!(start.inertance_kg < 0.0, "premise: the rigid form's b {} is negative", start.inertance_kg);
        let mut opts = hinted_near(&p, 1.0, 1.05);
        opts.start_hint.as_mut().unwrap().inertance_kg = f64::NAN;
        let fit = fit_output_error(&prep, &rig, &start, false, &opts).unwrap();
        eprintln!(
            "{} simulations; chi2 {} b {:?} c {:?} f {:?}",
            fit.evaluations, fit.reduced_chi2, fit.b, fit.c, fit.f
        );
        assert!(fit.reduced_chi2 < 5.0, "reduced chi-square {}", fit.reduced_chi2);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.005, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.02, "f {:?}", fit.f);
    }

    #[test]
    fn an_encoder_take_whose_shaft_coasts_through_the_gap_finds_its_narrow_inertance_basin() {
        // The thesis campaign's bare shaft at 8 mm / 2 Hz: with 5 N of bearing friction the
        // 5.2 kg flywheel coasts through the 0.2 mm gap at each reversal, and the force is within
        // the noise only for b within about 2 % (at the truth a cost of 190 on 100 rows; 3 % off,
        // 3.5e4 and 1.2e5). LM from the nuisance start (about 30 % low) ended in another basin on
        // all six thesis campaigns (reduced chi-squares of 330-430) before the hinted restart.
        let p = DeviceParams {
            inertance_kg: 5.2064,
            damping_ns_per_m: 6000.0,
            motor_friction_n: 25.0,
            flywheel_friction_n: 5.0,
            series_stiffness_n_per_m: 3.0e6,
            backlash_half_m: 0.1e-3,
            load_cell_offset_n: 6.3,
            vmi: None,
        };
        let prep = take(&p, 0.008, 2.0, 10, 1.5, 53);
        let rig = RigConstants::default();
        let start = encoder_start(&prep);
        // The hint as the campaign's pooled CF device gives it: spring, gap, damping and friction
        // within 0.1-0.2 % (the thesis campaigns'), no inertance.
        let hint = DeviceParams {
            inertance_kg: f64::NAN,
            damping_ns_per_m: 1.001 * p.damping_ns_per_m,
            motor_friction_n: 0.998 * p.motor_friction_n,
            flywheel_friction_n: 0.998 * p.flywheel_friction_n,
            ..p.clone()
        };
        let opts = FitOptions { start_hint: Some(hint), ..FitOptions::default() };
        let fit = fit_output_error(&prep, &rig, &start, false, &opts).unwrap();
        eprintln!(
            "rigid b {}; {} simulations; chi2 {} b {:?} c {:?} f {:?}",
            start.inertance_kg, fit.evaluations, fit.reduced_chi2, fit.b, fit.c, fit.f
        );
        assert!(fit.reduced_chi2 < 5.0, "reduced chi-square {}", fit.reduced_chi2);
        assert!((fit.b.value / p.inertance_kg - 1.0).abs() < 0.02, "b {:?}", fit.b);
        assert!((fit.c.value / p.damping_ns_per_m - 1.0).abs() < 0.005, "c {:?}", fit.c);
        assert!((fit.f.value / p.friction_n() - 1.0).abs() < 0.02, "f {:?}", fit.f);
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
        let bench = PeriodicBench::new(&prep, &rig, SimPlan::new(&prep, compared_harmonics(&prep), 8, 3, 4), 0.0);
        let mut x = [0.0; NP];
        x[..7].copy_from_slice(&[
            p.inertance_kg,
            p.damping_ns_per_m,
            p.motor_friction_n,
            1.0 / p.series_stiffness_n_per_m,
            -6.0,
            0.0,
            0.0,
        ]);
        let typical = TYPICAL;
        let free = vec![0usize, 1, 2];
        let xv = DVector::from_iterator(3, free.iter().map(|&i| x[i]));
        let problem = Problem::new(&bench, x, &free, typical, 1, false, None);
        let j = problem.jacobian_at(&xv, &problem.r);
        // The columns simulated beside the trial point are those simulated on their own.
        let free4 = vec![0usize, 1, 2, 3];
        let x4 = DVector::from_iterator(4, free4.iter().map(|&i| x[i]));
        let problem4 = Problem::new(&bench, x, &free4, typical, 1, false, None);
        assert_eq!(problem4.speculated.len(), speculated_columns().min(4));
        let from_rest = (bench.input.as_slice(), None);
        assert_eq!(
            problem4.jacobian_at(&x4, &problem4.r),
            fd_jacobian(&bench, &x, &free4, &typical, &problem4.r, &[], from_rest)
        );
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

    /// Free VMI flywheels (VF takes).
    mod sliders {
        use super::*;

        /// The thesis VF device: sliders leaving the inner stop at 20 rad/s, at the outer one from
        /// 60 rad/s (b 464 -> 529 kg), lag c_s / k_s = 0.08 s.
        fn vf_truth() -> DeviceParams {
            DeviceParams::thesis_default(crate::runname::Config::VF, &RigConstants::default())
        }

        fn truth_shape(p: &DeviceParams) -> VmiShape {
            let v = p.vmi.as_ref().unwrap();
            let g = RigConstants::default().transmission_rad_per_m();
            let b = |gamma: f64| v.inertia_kg_m2(gamma) * g * g;
            let m = v.slider_mass_total_kg / 4.0;
            // The speeds of the stop equilibria (k - m w^2) gamma = k gamma_0, by hand.
            let on = (v.spring_n_per_m * (1.0 - v.spring_rest_m / v.gamma_min_m) / m).sqrt();
            let full = (v.spring_n_per_m * (1.0 - v.spring_rest_m / v.gamma_max_m) / m).sqrt();
            VmiShape {
                b_min_kg: b(v.gamma_min_m),
                increment_kg: b(v.gamma_max_m) - b(v.gamma_min_m),
                omega_on_rad_s: on,
                omega_full_rad_s: full,
                lag_s: v.slider_damping_ns_per_m / v.spring_n_per_m,
            }
        }

        /// The campaign's start for a VF take: the locked flywheel (VFMin) with small errors, the
        /// sliders' increment `b(VFMax) - b(VFMin)`, nothing about their speeds or lag.
        fn campaign_hint(shape: &VmiShape, stops: &SliderStops) -> DeviceParams {
            let rig = RigConstants::default();
            DeviceParams {
                inertance_kg: shape.b_min_kg * 1.003,
                damping_ns_per_m: 6100.0,
                motor_friction_n: 24.0,
                flywheel_friction_n: 5.2,
                series_stiffness_n_per_m: 3.01e6,
                backlash_half_m: 1.01e-4,
                load_cell_offset_n: 0.0,
                vmi: VmiShape { omega_on_rad_s: 1.0, omega_full_rad_s: 2.0, ..*shape }
                    .to_params(rig.transmission_rad_per_m(), stops),
            }
        }

        /// VF takes simulated by the model with free sliders: from the campaign hint the fit finds the
        /// sliders, reproduces the force to the noise, and recovers c, f (intervals covering the
        /// truth) and b(omega) against the quasi-static law of the true sliders. Where the sliders
        /// move over the whole range (15 mm / 2 Hz: 464 -> 529 kg) and where they reach part of it
        /// (10 mm / 1 Hz). Measured 30 cycles after the drive started: 6 cycles after it, the
        /// 1 Hz take had not settled, and a fit with the settled pre-roll put the sliders' speeds
        /// out of reach (b(36 rad/s) 460 kg for a law of 474).
        #[test]
        fn vf_takes_recover_the_sliders_damping_and_friction_from_the_campaign_hint() {
            let p = vf_truth();
            let rig = RigConstants::default();
            let shape = truth_shape(&p);
            let stops = SliderStops::of(p.vmi.as_ref().unwrap());
            for (amp, hz) in [(0.015, 2.0), (0.010, 1.0)] {
                let prep = take_after(&p, amp, hz, 6, 1.5, 3, 30.0);
                let mut start = rigid_start(&prep);
                start.vmi = p.vmi.clone();
                let opts = FitOptions { start_hint: Some(campaign_hint(&shape, &stops)), ..FitOptions::default() };
                let fit = fit_output_error(&prep, &rig, &start, true, &opts).unwrap();
                let at = format!("{amp} m / {hz} Hz: {fit:?}");
                assert!(fit.sliders.is_some(), "{at}");
                assert!(fit.reduced_chi2 < 3.0, "{at}");
                let covers = |e: &Estimate, truth: f64| (e.value - truth).abs() <= 1.96 * e.se;
                assert!((fit.c.value / 6000.0 - 1.0).abs() < 0.01 && covers(&fit.c, 6000.0), "c {at}");
                assert!((fit.f.value / 30.0 - 1.0).abs() < 0.05 && covers(&fit.f, 30.0), "f {at}");
                let (points, effective) = fit.b_omega.clone().unwrap();
                for pt in &points {
                    let truth = shape.inertance_at(pt.omega_rad_s, &stops);
                    assert!(
                        (pt.b.value / truth - 1.0).abs() < 0.02,
                        "b({}) = {:?}, law {truth}: {at}",
                        pt.omega_rad_s,
                        pt.b
                    );
                }
                let (lo, hi) = (shape.b_min_kg, shape.b_min_kg + shape.increment_kg);
                assert!(effective.value > lo && effective.value < hi, "{effective:?}");
                // The take's b is the time average of the true inertance over the window, which
                // the sliders' lag keeps above the average of the quasi-static law over the speeds.
                let mean = true_mean_inertance(&p, amp, hz, 6, 30.0);
                eprintln!("{amp} m / {hz} Hz: b {effective:?}, true time average {mean}");
                assert!(
                    (effective.value / mean - 1.0).abs() < 1e-3 && covers(&effective, mean),
                    "{effective:?} vs {mean}: {at}"
                );
            }
        }

        /// The time average of the inertance over the window of [`take_after`]'s take, from the
        /// simulation of the truth at the data rate with the synthetic campaign's step.
        fn true_mean_inertance(p: &DeviceParams, amp: f64, freq: f64, cycles: usize, pre: f64) -> f64 {
            let (s, start, len) = sine_drive(amp, freq, cycles, pre);
            let options = crate::synth::take::synthetic_bench_options();
            let response = crate::model::simulate_bench_with(p, &RigConstants::default(), 1.0 / FS, &s, &options, None);
            mean_of(&response.inertance_kg[start..start + len])
        }

        /// A VF take too slow for the sliders to leave the inner stop (3 mm / 1 Hz: 14 rad/s peak
        /// against w_on = 20 rad/s), fitted on its own: no slider shape gains, b(omega) is flat at the
        /// inner stop's inertance, and c and f are those of the device.
        #[test]
        fn slow_vf_take_keeps_the_sliders_at_the_inner_stop() {
            let p = vf_truth();
            let rig = RigConstants::default();
            let shape = truth_shape(&p);
            let prep = take(&p, 0.003, 1.0, 6, 1.5, 5);
            let mut start = rigid_start(&prep);
            start.vmi = p.vmi.clone();
            let fit = fit_output_error(&prep, &rig, &start, true, &FitOptions::default()).unwrap();
            let at = format!("{fit:?}");
            assert!(fit.sliders.is_none(), "{at}");
            let (points, effective) = fit.b_omega.clone().unwrap();
            for pt in &points {
                assert!((pt.b.value / shape.b_min_kg - 1.0).abs() < 0.02, "{:?}: {at}", pt.b);
            }
            assert!((effective.value / shape.b_min_kg - 1.0).abs() < 0.02, "{at}");
            assert!((fit.c.value / 6000.0 - 1.0).abs() < 0.02, "c {at}");
            assert!((fit.f.value / 30.0 - 1.0).abs() < 0.1, "f {at}");
        }
    }
}
