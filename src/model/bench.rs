//! The one-degree-of-freedom bench of model.md as a time-stepping simulator: series stiffness,
//! massless motor side with damping and Coulomb friction, backlash gap, flywheel (constant or VMI).
//!
//! # Equations (model.md, "States and equations"; thesis eq. 3.17-3.19, 4.17-4.18)
//!
//! ```text
//! F = k_e (S - x_n)                        series spring
//! F = c x_n' + f_m sgn(x_n') + N           massless motor side
//! d(b y')/dt = N - f_w sgn(y')             flywheel, angular-momentum form (b = J(gamma) G^2)
//! |x_n - y| <= delta, N = 0 inside the gap; inelastic contact; separation when N would change sign
//! ```
//!
//! # Integrator and step choice
//!
//! The engaged system is a mass `b` driven through the spring `k_e`, with the series resonance
//! `w_e = sqrt(k_e / b)`; in the gap the massless motor side is a first-order lag with rate
//! `lambda = k_e / c`. With `k_e` up to 1e12 N/m both are far above the 2048 Hz sampling rate, so an
//! explicit scheme would need absurdly small steps. We use BDF2 (second-order backward
//! differentiation), restarted with one backward-Euler step after every contact or separation:
//!
//! * it is L-stable: a mode far above the step rate is damped to its quasi-static limit instead of
//!   ringing at the Nyquist frequency (the trapezoidal rule, A-stable only, rings for `k_e -> inf`),
//!   so `F -> b S'' + c S' + f sgn(S')` as `k_e -> inf` with no special case;
//! * it is second order, and its numerical damping of a resolved oscillation is of order
//!   `(w h)^3 / 8` in damping ratio, negligible against the physical `c / (2 sqrt(k_e b))`;
//! * every step is one linear scalar equation `a v + f sigma = r` with `sigma in Sgn(v)`, solved in
//!   closed form (stick if `|r| <= f`, else `v = (r - f sgn r) / a`): Coulomb friction as a
//!   set-valued law (Moreau's time stepping), with exact sticking and no regularisation.
//!
//! Substeps per sample: `m = max(m_osc, m_real)` with `m_osc = ceil(w_e dt / 0.25)` and
//! `m_real = ceil(lambda dt / 0.5)`, each taken as 1 when it would exceed 16 — a mode faster than
//! `~3 / dt` (above the sampling Nyquist frequency) cannot be seen in the data and is represented
//! by its quasi-static limit, which the L-stable scheme delivers. The thesis defaults give
//! `m = 1..2`. Between samples the displacement is the Catmull-Rom cubic through the samples.
//!
//! Contacts and separations are located inside a step by linear interpolation (of the gap for a
//! contact, of the contact force for a separation) and the rest of the step is taken in the new
//! mode, so the dead band is resolved to second order, not to one step of relative travel.
//! The VMI sliders are advanced first in each step (backward Euler, with the flywheel speed of the
//! start of the step in the centrifugal term, hard stops inelastic), then the flywheel with the new
//! `b`: the slider motion is slow (its time constant ~ c_s / k_s ~ 0.1 s) against the step.

use crate::model::params::{DeviceParams, VmiParams};
use crate::rig::RigConstants;

/// Response of the device to an imposed terminal displacement.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchResponse {
    /// `F = k_e (S - x_n) + F0` (load-cell offset included), N, at each input sample.
    pub force_n: Vec<f64>,
    /// Motor-side displacement `x_n`, m.
    pub motor_m: Vec<f64>,
    /// Flywheel position `y`, m of terminal displacement (`theta = G y`).
    pub flywheel_m: Vec<f64>,
    /// Inertance `b(t) = J(gamma(t)) G^2`, kg; constant unless VF.
    pub inertance_kg: Vec<f64>,
    /// Slider radius `gamma`, m, for a free VMI flywheel (VF).
    pub gamma_m: Option<Vec<f64>>,
}

/// Energy book-keeping of a simulation, for checks of the integrator (one value per sample).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BenchEnergy {
    /// Energy dissipated since the start (damping, friction, slider damping and stops), J.
    pub dissipated_j: Vec<f64>,
    /// Energy stored at each sample: spring `F^2 / 2k_e`, flywheel `p^2 / 2b`, sliders, J.
    pub stored_j: Vec<f64>,
    /// Coupling state at each sample: 0 in the gap, +1 / -1 engaged on that face.
    pub contact: Vec<i8>,
}

/// Extra, non-model effects a synthetic take may carry (the model itself has none of them).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BenchOptions {
    /// Cold-start excess of the motor-side damping and friction: both are multiplied by
    /// `1 + warm_up_excess * exp(-t / warm_up_time_s)` (the abnormal first cycles of thesis
    /// Figure 4.10 a2). Zero (the default) for the model of model.md.
    pub warm_up_excess: f64,
    /// Decay time of the warm-up excess, s.
    pub warm_up_time_s: f64,
    /// Longest integration step, s (zero: as [`substeps_per_sample`] picks). The integrator is
    /// second order, and its error repeats identically every cycle (at the backlash contacts
    /// above all), so averaging cycles does not remove it: at the data rate it is an r.m.s.
    /// 2.0 N on the thesis device at 5 mm / 5 Hz, 0.48 N at 10 mm / 2 Hz, each halving of the
    /// step dividing it by ~4.
    pub max_step_s: f64,
    /// First sample whose values the simulation returns (zero: all of them). A fitter that
    /// compares only the last cycles skips the pre-roll's forces (half of a campaign fit's
    /// steps), which it would throw away: the same numbers from there on, fewer of them kept.
    pub record_from_sample: usize,
    /// Integration steps per input sample for every device (zero: as [`substeps_per_sample`] and
    /// `max_step_s` pick). A search that ranks nearby points on one time grid sets it, so that the
    /// points advance side by side and the ranking does not jump where a point's own pick would.
    pub substeps: usize,
    /// Integration steps per step that [`substeps_per_sample`] and `max_step_s` pick (zero or
    /// one: that step); not with `substeps`, which is the count itself. The backlash impacts at a
    /// triangle's reversals, where the velocity jumps, need a finer step than a sine's gentle
    /// ones (see `fit::output_error::TRIANGLE_STEP_REFINEMENT`).
    pub refinement: usize,
}

/// Simulate the one-DOF bench (model.md) for displacement samples at a uniform step dt_s,
/// starting from rest (x_n = y = S[0], flywheel centred in the backlash gap, sliders at rest).
///
/// Parameters outside their physical range are clamped to it (negative damping, friction,
/// inertance or backlash to 0, `k_e` to at least 1 N/m) so that a fitter probing the boundary
/// gets a finite answer; a fitter should bound its parameters itself.
///
/// The force responds to the displacement as the device does: above the series resonance
/// `sqrt(k_e / b)` white noise in `S` comes through as `k_e` times that noise, so measured
/// displacements are best low-passed before they are fed in.
///
/// # Panics
/// If `dt_s` is not a positive finite number.
pub fn simulate_bench(params: &DeviceParams, rig: &RigConstants, dt_s: f64, displacement_m: &[f64]) -> BenchResponse {
    run::<true>(params, rig, dt_s, displacement_m, &BenchOptions::default(), None)
}

/// The force of [`simulate_bench`] alone (the same numbers, `force_n`), without the other
/// records: what a fitter needs, at three quarters of the cost per step on a fast drive.
pub fn simulate_bench_force(params: &DeviceParams, rig: &RigConstants, dt_s: f64, displacement_m: &[f64]) -> Vec<f64> {
    run::<false>(params, rig, dt_s, displacement_m, &BenchOptions::default(), None).force_n
}

/// [`simulate_bench_force`] with non-model options (a longest step, a warm-up excess).
pub fn simulate_bench_force_with(
    params: &DeviceParams,
    rig: &RigConstants,
    dt_s: f64,
    displacement_m: &[f64],
    options: &BenchOptions,
) -> Vec<f64> {
    run::<false>(params, rig, dt_s, displacement_m, options, None).force_n
}

/// The integration step the simulation of samples `dt_s` apart takes: `dt_s` over the substeps
/// (see the module doc), at most `options.max_step_s`.
pub fn integration_step_s(params: &DeviceParams, rig: &RigConstants, dt_s: f64, options: &BenchOptions) -> f64 {
    dt_s / substeps(params, rig, dt_s, options) as f64
}

fn substeps(params: &DeviceParams, rig: &RigConstants, dt_s: f64, options: &BenchOptions) -> usize {
    if options.substeps > 0 {
        return options.substeps;
    }
    let by_step = if options.max_step_s > 0.0 { (dt_s / options.max_step_s).ceil().max(1.0) as usize } else { 1 };
    substeps_per_sample(params, rig, dt_s).max(by_step) * options.refinement.max(1)
}

/// [`simulate_bench`] with non-model options and, if asked, the energy book-keeping.
pub fn simulate_bench_with(
    params: &DeviceParams,
    rig: &RigConstants,
    dt_s: f64,
    displacement_m: &[f64],
    options: &BenchOptions,
    energy: Option<&mut BenchEnergy>,
) -> BenchResponse {
    run::<true>(params, rig, dt_s, displacement_m, options, energy)
}

/// Substeps per input sample for the given parameters and sample interval (see the module doc).
pub fn substeps_per_sample(params: &DeviceParams, rig: &RigConstants, dt_s: f64) -> usize {
    let k = params.series_stiffness_n_per_m.max(1.0);
    let c = params.damping_ns_per_m.max(0.0);
    let g2 = rig.transmission_rad_per_m().powi(2);
    let b_min = match &params.vmi {
        Some(v) => v.inertia_kg_m2(v.gamma_min_m.max(0.0)) * g2,
        None => params.inertance_kg,
    }
    .max(0.0);
    let pick = |rate: f64, per_step: f64| -> usize {
        if !rate.is_finite() {
            return 1;
        }
        let m = (rate * dt_s / per_step).ceil();
        if !(1.0..=16.0).contains(&m) { 1 } else { m as usize }
    };
    let w_e = if b_min > 0.0 { (k / b_min).sqrt() } else { f64::INFINITY };
    let lambda = if c > 0.0 { k / c } else { f64::INFINITY };
    pick(w_e, 0.25).max(pick(lambda, 0.5))
}

/// Coupling between motor side and flywheel.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// No backlash: always coupled, contact force of either sign.
    Locked,
    /// Flywheel coasting inside the gap.
    Gap,
    /// In contact on the face `side` (+1: `x_n - y = +delta`, motor pushes the flywheel in +).
    Engaged(f64),
}

/// Sliders of a free VMI flywheel (per-slider quantities).
#[derive(Debug, Clone, Copy)]
struct Sliders {
    j0: f64,
    mass_total: f64,
    m: f64,
    ks: f64,
    cs: f64,
    rest: f64,
    gmin: f64,
    gmax: f64,
    gamma: f64,
    rate: f64,
    // BDF2 history: position, rate and flywheel speed one step back, that step's length, and
    // whether it is usable (not across a stop or a change of step).
    gamma_prev: f64,
    rate_prev: f64,
    omega_prev: f64,
    h_prev: f64,
    hist: bool,
}

impl Sliders {
    fn new(v: &VmiParams) -> Sliders {
        let gmin = v.gamma_min_m.max(0.0);
        let gmax = v.gamma_max_m.max(gmin);
        Sliders {
            j0: v.j0_kg_m2.max(0.0),
            mass_total: v.slider_mass_total_kg.max(0.0),
            m: v.slider_mass_total_kg.max(0.0) / 4.0,
            ks: v.spring_n_per_m.max(0.0),
            cs: v.slider_damping_ns_per_m.max(0.0),
            rest: v.spring_rest_m,
            gmin,
            gmax,
            gamma: v.spring_rest_m.clamp(gmin, gmax),
            rate: 0.0,
            gamma_prev: 0.0,
            rate_prev: 0.0,
            omega_prev: 0.0,
            h_prev: 0.0,
            hist: false,
        }
    }

    /// `J(gamma) = J_0 + M_s gamma^2` (eq. 4.17-4.18).
    fn inertia(&self) -> f64 {
        self.j0 + self.mass_total * self.gamma * self.gamma
    }

    /// One step of `m gamma'' = m gamma w^2 - k_s (gamma - gamma_0) - c_s gamma'` with hard stops,
    /// given the flywheel speed `omega` at the start of the step; returns the slider kinetic energy
    /// lost at a stop (all four sliders). BDF2 like the rest of the bench, with the speed
    /// extrapolated linearly to the end of the step; backward Euler with the start's speed on the
    /// first step, after a stop and where the step length changes (a contact located inside a
    /// step). (Backward Euler throughout made the sliders the bench's largest integration error,
    /// of first order: on a 15 mm / 2 Hz VF take the force at the fit's step was 10x further from
    /// the converged one than with the sliders locked.)
    fn step(&mut self, h: f64, omega: f64) -> f64 {
        let m = self.m;
        let uniform = self.hist && (h - self.h_prev).abs() <= 1e-9 * h;
        let (beta, hist_gamma, hist_rate, w) = if uniform {
            (
                2.0 * h * ONE_THIRD,
                (4.0 * self.gamma - self.gamma_prev) * ONE_THIRD,
                (4.0 * self.rate - self.rate_prev) * ONE_THIRD,
                2.0 * omega - self.omega_prev,
            )
        } else {
            (h, self.gamma, self.rate, omega)
        };
        self.gamma_prev = self.gamma;
        self.rate_prev = self.rate;
        self.omega_prev = omega;
        self.h_prev = h;
        self.hist = true;
        let stiff = m * w * w - self.ks;
        let den = (m + beta * self.cs - beta * beta * stiff).max(1e-12);
        let mut u = (m * hist_rate + beta * (stiff * hist_gamma + self.ks * self.rest)) / den;
        let mut g = hist_gamma + beta * u;
        let mut lost = 0.0;
        if g <= self.gmin {
            g = self.gmin;
            self.hist = false;
            if u < 0.0 {
                lost = 0.5 * self.mass_total * u * u;
                u = 0.0;
            }
        } else if g >= self.gmax {
            g = self.gmax;
            self.hist = false;
            if u > 0.0 {
                lost = 0.5 * self.mass_total * u * u;
                u = 0.0;
            }
        }
        self.gamma = g;
        self.rate = u;
        lost
    }

    /// Radial kinetic plus spring energy of the four sliders.
    fn energy(&self) -> f64 {
        let d = self.gamma - self.rest;
        0.5 * self.mass_total * self.rate * self.rate + 2.0 * self.ks * d * d
    }
}

/// Set-valued Coulomb solve of `a v + f sigma = r`, `sigma in Sgn(v)`, `a > 0`, given
/// `inv_a = 1 / a`: `(v, stuck)`. (The reciprocal, not a division: it does not depend on the
/// state, so it is computed off the step-to-step dependency chain, which a division on it
/// would lengthen by ~15 cycles; three of them made up most of a step's time.)
#[inline(always)]
fn coulomb(inv_a: f64, r: f64, f: f64) -> (f64, bool) {
    if r.abs() <= f { (0.0, true) } else { ((r - f.copysign(r)) * inv_a, false) }
}

/// Engaged step of stiffness `k` and total friction `friction` from history values `hx`, `hp`
/// (BDF2 or BE, as `m` was made for) to `s1`, inertance `b1`: `x' = v`,
/// `(b v)' = k (S - x) - c v - f sgn v`. `Core::step` and the scalar lanes take it; the packed
/// lanes do the same operations (`packed::engaged_step`).
#[inline(always)]
fn engaged_step(m: &StepMatrix, k: f64, friction: f64, hx: f64, hp: f64, s1: f64, b1: f64) -> Engaged {
    let bh = m.bh;
    let drive = k * (s1 - hx);
    let (v, stuck) = coulomb(m.inv_a_engaged, hp * m.inv_bh + drive, friction);
    Engaged { x: hx + bh * v, p: b1 * v, v, force: drive - bh * k * v, stuck }
}

/// Gap step: motor `c w + f_m sgn w = k (S - x)`, flywheel `p' = -f_w sgn v` (motor friction
/// `fm`, flywheel friction `fw`). `Core::step` and the scalar lanes take it; the packed lanes do
/// the same operations (`packed::coast_step`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn coast_step(m: &StepMatrix, k: f64, fm: f64, fw: f64, hx: f64, hy: f64, hp: f64, s1: f64, b1: f64) -> Coast {
    let bh = m.bh;
    let drive = k * (s1 - hx);
    let (w, _) = coulomb(m.inv_a_coast, drive, fm);
    let lim = bh * fw;
    let p = if hp.abs() <= lim { 0.0 } else { hp - lim.copysign(hp) };
    let v = if b1 > 0.0 { p * m.inv_b } else { 0.0 };
    Coast { x: hx + bh * w, w, y: hy + bh * v, p, v, force: drive - bh * k * w }
}

/// Whether an engaged step on face `side` separates: a stuck motor's spring force pulling away
/// by more than its friction `fm`, or a slipping one's contact force `n1` changing sign.
#[inline(always)]
fn separates(side: f64, stuck: bool, force: f64, n1: f64, fm: f64) -> bool {
    if stuck { side * force < -fm } else { side * n1 < 0.0 }
}

/// One third, for the BDF2 history `(4 q_n - q_n-1) / 3` as a product.
const ONE_THIRD: f64 = 1.0 / 3.0;

/// The BDF2 history `(4 q_n - q_n-1) / 3` of a state `q`.
#[inline(always)]
fn bdf2_history(q: f64, q_prev: f64) -> f64 {
    (4.0 * q - q_prev) * ONE_THIRD
}

/// Result of one engaged step.
#[derive(Debug, Clone, Copy)]
struct Engaged {
    x: f64,
    p: f64,
    v: f64,
    force: f64,
    stuck: bool,
}

/// Result of one gap step.
#[derive(Debug, Clone, Copy)]
struct Coast {
    x: f64,
    w: f64,
    y: f64,
    p: f64,
    v: f64,
    force: f64,
}

/// The reciprocals of one step of length `h` and scheme `beta` (BDF2 `2/3`, backward Euler 1)
/// for inertance `b1` and damping `c`, with the key they were computed for: they do not depend on
/// the state, and four divisions a step cost more than the rest of its arithmetic.
#[derive(Debug, Clone, Copy)]
struct StepMatrix {
    h: f64,
    b1: f64,
    c: f64,
    bh: f64,
    inv_bh: f64,
    /// `1 / (b1 / (beta h) + c + beta h k)`: the engaged step's Coulomb solve.
    inv_a_engaged: f64,
    /// `1 / (c + beta h k)`: the motor side's Coulomb solve in the gap.
    inv_a_coast: f64,
    inv_b: f64,
}

impl StepMatrix {
    #[inline(always)]
    fn new(h: f64, beta: f64, b1: f64, c: f64, k: f64) -> StepMatrix {
        let bh = beta * h;
        let inv_bh = 1.0 / bh;
        StepMatrix {
            h,
            b1,
            c,
            bh,
            inv_bh,
            inv_a_engaged: 1.0 / (b1 * inv_bh + c + bh * k),
            inv_a_coast: 1.0 / (c + bh * k),
            inv_b: 1.0 / b1,
        }
    }

    /// No step yet (NaN keys match nothing).
    const EMPTY: StepMatrix = StepMatrix {
        h: f64::NAN,
        b1: f64::NAN,
        c: f64::NAN,
        bh: f64::NAN,
        inv_bh: f64::NAN,
        inv_a_engaged: f64::NAN,
        inv_a_coast: f64::NAN,
        inv_b: f64::NAN,
    };
}

#[derive(Clone)]
struct Core {
    /// Reciprocals of the regular step, backward Euler (0) and BDF2 (1).
    matrices: [StepMatrix; 2],
    k: f64,
    c: f64,
    fm: f64,
    fw: f64,
    delta: f64,
    g_ratio: f64,
    b: f64,
    sliders: Option<Sliders>,
    warm: BenchOptions,
    // state at the current time
    t: f64,
    x: f64,
    y: f64,
    p: f64,
    v: f64,
    force: f64,
    mode: Mode,
    // BDF2 history (values one step back) and whether it is usable
    x_prev: f64,
    y_prev: f64,
    p_prev: f64,
    hist: bool,
    /// Contact force of the last engaged step, for locating a separation.
    n_last: Option<f64>,
    // energy book-keeping
    power_last: f64,
    dissipated: f64,
}

/// Where a simulation ended, to start another from ([`simulate_bench_forces_from`]): the spring
/// force, the flywheel's place in the gap and its speed, the face of contact and the sliders. A
/// device of other parameters takes it over as such (its spring compressed to that force, the
/// flywheel at that place within its own gap, or on the face, at that speed), so that a
/// simulation of a nearby device starts near its periodic motion instead of from rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchState {
    /// `k_e (S - x_n)`, N (without the load-cell offset).
    spring_force_n: f64,
    /// `x_n - y`, m.
    gap_m: f64,
    /// Flywheel speed `y'`, m/s.
    flywheel_speed_m_s: f64,
    /// `+1` / `-1` engaged on that face, 0 in the gap or without backlash.
    face: f64,
    /// Slider radius and its rate, m and m/s (free VMI flywheels).
    sliders: Option<(f64, f64)>,
}

impl BenchState {
    /// The mirror image of this state: spring force, place in the gap, flywheel speed and face of
    /// the other sign, the sliders' radius and rate as they are. Under a drive with
    /// `S(t + T/2) = -S(t)` the bench's periodic motions come in pairs `F(t)`, `-F(t + T/2)`
    /// (load-cell offset aside); this is the state of the other of the pair half a period on.
    pub fn mirrored(&self) -> BenchState {
        BenchState {
            spring_force_n: -self.spring_force_n,
            gap_m: -self.gap_m,
            flywheel_speed_m_s: -self.flywheel_speed_m_s,
            face: -self.face,
            sliders: self.sliders,
        }
    }
}

impl Core {
    /// The bench at rest at displacement `s0` (model.md's start: `x_n = y = S[0]`, the flywheel
    /// centred in the gap).
    fn at_rest(params: &DeviceParams, rig: &RigConstants, s0: f64, options: &BenchOptions) -> Core {
        let delta = params.backlash_half_m.max(0.0);
        Core {
            matrices: [StepMatrix::EMPTY; 2],
            k: params.series_stiffness_n_per_m.max(1.0),
            c: params.damping_ns_per_m.max(0.0),
            fm: params.motor_friction_n.max(0.0),
            fw: params.flywheel_friction_n.max(0.0),
            delta,
            g_ratio: rig.transmission_rad_per_m(),
            b: params.inertance_kg.max(0.0),
            sliders: params.vmi.as_ref().map(Sliders::new),
            warm: BenchOptions { warm_up_excess: options.warm_up_excess.max(0.0), ..*options },
            t: 0.0,
            x: s0,
            y: s0,
            p: 0.0,
            v: 0.0,
            force: 0.0,
            mode: if delta > 0.0 { Mode::Gap } else { Mode::Locked },
            x_prev: 0.0,
            y_prev: 0.0,
            p_prev: 0.0,
            hist: false,
            n_last: None,
            power_last: 0.0,
            dissipated: 0.0,
        }
    }

    /// The bench of `params` at displacement `s0` in the state `from` (see [`BenchState`]; the
    /// first step backward Euler, as from rest).
    fn resumed(params: &DeviceParams, rig: &RigConstants, s0: f64, options: &BenchOptions, from: &BenchState) -> Core {
        let mut core = Core::at_rest(params, rig, s0, options);
        core.x = s0 - from.spring_force_n / core.k;
        core.force = from.spring_force_n;
        (core.mode, core.y) = if core.delta == 0.0 {
            (Mode::Locked, core.x)
        } else if from.face != 0.0 {
            (Mode::Engaged(from.face), core.x - from.face * core.delta)
        } else {
            (Mode::Gap, core.x - from.gap_m.clamp(-core.delta, core.delta))
        };
        if let (Some(sl), Some((gamma, rate))) = (core.sliders.as_mut(), from.sliders) {
            sl.gamma = gamma.clamp(sl.gmin, sl.gmax);
            sl.rate = rate;
        }
        core.v = from.flywheel_speed_m_s;
        core.p = core.inertance() * core.v;
        core
    }

    /// Where this core is (see [`BenchState`]).
    fn state(&self) -> BenchState {
        BenchState {
            spring_force_n: self.force,
            gap_m: self.x - self.y,
            flywheel_speed_m_s: self.v,
            face: self.face(),
            sliders: self.sliders.as_ref().map(|sl| (sl.gamma, sl.rate)),
        }
    }

    /// Motor-side damping and friction, scaled by the warm-up excess at time `t`.
    #[inline(always)]
    fn motor_losses(&self, t: f64) -> (f64, f64) {
        if self.warm.warm_up_excess == 0.0 {
            return (self.c, self.fm);
        }
        let s = 1.0 + self.warm.warm_up_excess * (-t / self.warm.warm_up_time_s.max(1e-9)).exp();
        (self.c * s, self.fm * s)
    }

    #[inline(always)]
    fn history(&self, q: f64, q_prev: f64) -> f64 {
        if self.hist { bdf2_history(q, q_prev) } else { q }
    }

    /// Engaged step from history values `hx`, `hp` (BDF2 or BE, as `m` was made for) to `s1`,
    /// inertance `b1` ([`engaged_step`]).
    #[inline(always)]
    fn engaged(&self, m: &StepMatrix, hx: f64, hp: f64, s1: f64, b1: f64, fm: f64) -> Engaged {
        engaged_step(m, self.k, fm + self.fw, hx, hp, s1, b1)
    }

    /// Gap step ([`coast_step`]).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn coast(&self, m: &StepMatrix, hx: f64, hy: f64, hp: f64, s1: f64, b1: f64, fm: f64) -> Coast {
        coast_step(m, self.k, fm, self.fw, hx, hy, hp, s1, b1)
    }

    /// The reciprocals of the regular step `h` (BDF2 where the history is usable, else backward
    /// Euler), computed again only where the step, the inertance or the damping changed: on a
    /// constant flywheel without warm-up, once per simulation and scheme.
    #[inline(always)]
    fn regular_matrix(&mut self, h: f64, b1: f64, c: f64) -> StepMatrix {
        let slot = usize::from(self.hist);
        let cached = &self.matrices[slot];
        if cached.h == h && cached.b1 == b1 && cached.c == c {
            return *cached;
        }
        let beta = if self.hist { 2.0 / 3.0 } else { 1.0 };
        let m = StepMatrix::new(h, beta, b1, c, self.k);
        self.matrices[slot] = m;
        m
    }

    /// Contact force on the flywheel in an engaged (slipping) state.
    #[inline(always)]
    fn contact_force(force: f64, v: f64, c: f64, fm: f64) -> f64 {
        force - c * v - if v == 0.0 { 0.0 } else { fm.copysign(v) }
    }

    fn commit_hist(&mut self, x: f64, y: f64, p: f64, keep_hist: bool) {
        self.x_prev = self.x;
        self.y_prev = self.y;
        self.p_prev = self.p;
        self.x = x;
        self.y = y;
        self.p = p;
        self.hist = keep_hist;
    }

    /// [`Core::step`] as a call of its own: a single simulation is latency-bound, and the inlined
    /// step in its loop measured 10 % slower.
    #[inline(never)]
    fn step_alone(&mut self, h: f64, s1: f64) -> f64 {
        self.step(h, s1)
    }

    /// Advance by `h` to the displacement `s1`; returns the dissipated power at the end of the step.
    /// Inlined into [`run_lanes`], which takes the steps with events (and the others where its
    /// lanes are in different modes) here.
    #[inline(always)]
    fn step(&mut self, h: f64, s1: f64) -> f64 {
        let t1 = self.t + h;
        let (c, fm) = self.motor_losses(t1);
        let mut slider_loss = 0.0;
        let b1 = match self.sliders.as_mut() {
            Some(sl) => {
                slider_loss = sl.step(h, self.g_ratio * self.v);
                sl.inertia() * self.g_ratio * self.g_ratio
            }
            None => self.b,
        };
        let mat = self.regular_matrix(h, b1, c);
        let power;
        match self.mode {
            Mode::Locked => {
                let hx = self.history(self.x, self.x_prev);
                let hp = self.history(self.p, self.p_prev);
                let e = self.engaged(&mat, hx, hp, s1, b1, fm);
                self.commit_hist(e.x, e.x, e.p, true);
                self.v = e.v;
                self.force = e.force;
                power = c * e.v * e.v + (fm + self.fw) * e.v.abs();
            }
            Mode::Engaged(side) => {
                let hx = self.history(self.x, self.x_prev);
                let hp = self.history(self.p, self.p_prev);
                let e = self.engaged(&mat, hx, hp, s1, b1, fm);
                let n1 = Self::contact_force(e.force, e.v, c, fm);
                if !separates(side, e.stuck, e.force, n1, fm) {
                    self.commit_hist(e.x, e.x - side * self.delta, e.p, true);
                    self.v = e.v;
                    self.force = e.force;
                    self.n_last = Some(n1);
                    power = c * e.v * e.v + (fm + self.fw) * e.v.abs();
                } else {
                    // Separation inside the step, where the contact force crosses zero.
                    let theta = match (self.n_last, e.stuck) {
                        (Some(n0), false) if side * n0 > 0.0 => (n0 / (n0 - n1)).clamp(0.0, 1.0),
                        _ => 0.0,
                    };
                    let x0 = self.x + theta * (e.x - self.x);
                    let p0 = self.p + theta * (e.p - self.p);
                    let y0 = x0 - side * self.delta;
                    let hr = (1.0 - theta) * h;
                    let g = if hr > 0.0 {
                        self.coast(&StepMatrix::new(hr, 1.0, b1, c, self.k), x0, y0, p0, s1, b1, fm)
                    } else {
                        Coast { x: x0, w: e.v, y: y0, p: p0, v: e.v, force: e.force }
                    };
                    // The flywheel cannot pass the motor inside one step: keep it in the gap.
                    let y1 = g.y.clamp(g.x - self.delta, g.x + self.delta);
                    self.commit_hist(g.x, y1, g.p, false);
                    self.v = g.v;
                    self.force = g.force;
                    self.mode = Mode::Gap;
                    self.n_last = None;
                    power = c * g.w * g.w + fm * g.w.abs() + self.fw * g.v.abs();
                }
            }
            Mode::Gap => {
                let hx = self.history(self.x, self.x_prev);
                let hy = self.history(self.y, self.y_prev);
                let hp = self.history(self.p, self.p_prev);
                let g = self.coast(&mat, hx, hy, hp, s1, b1, fm);
                let gap1 = g.x - g.y;
                if gap1.abs() <= self.delta {
                    self.commit_hist(g.x, g.y, g.p, true);
                    self.v = g.v;
                    self.force = g.force;
                    power = c * g.w * g.w + fm * g.w.abs() + self.fw * g.v.abs();
                } else {
                    // Contact inside the step, where the gap reaches the face.
                    let side = gap1.signum();
                    let gap0 = self.x - self.y;
                    let theta = ((side * self.delta - gap0) / (gap1 - gap0)).clamp(0.0, 1.0);
                    let x0 = self.x + theta * (g.x - self.x);
                    let p0 = self.p + theta * (g.p - self.p);
                    let hr = (1.0 - theta) * h;
                    let e = if hr > 0.0 {
                        self.engaged(&StepMatrix::new(hr, 1.0, b1, c, self.k), x0, p0, s1, b1, fm)
                    } else {
                        Engaged { x: x0, p: p0, v: if b1 > 0.0 { p0 / b1 } else { 0.0 }, force: g.force, stuck: false }
                    };
                    self.commit_hist(e.x, e.x - side * self.delta, e.p, false);
                    self.v = e.v;
                    self.force = e.force;
                    self.mode = Mode::Engaged(side);
                    self.n_last = if e.stuck { None } else { Some(Self::contact_force(e.force, e.v, c, fm)) };
                    power = c * e.v * e.v + (fm + self.fw) * e.v.abs();
                }
            }
        }
        self.t = t1;
        power + slider_loss / h + self.slider_damping_power()
    }

    fn slider_damping_power(&self) -> f64 {
        match &self.sliders {
            Some(sl) => 4.0 * sl.cs * sl.rate * sl.rate,
            None => 0.0,
        }
    }

    /// Face of contact (`+1` / `-1` where engaged; 0 in the gap or without backlash).
    #[inline(always)]
    fn face(&self) -> f64 {
        match self.mode {
            Mode::Engaged(side) => side,
            _ => 0.0,
        }
    }

    fn inertance(&self) -> f64 {
        match &self.sliders {
            Some(sl) => sl.inertia() * self.g_ratio * self.g_ratio,
            None => self.b,
        }
    }

    fn stored_energy(&self) -> f64 {
        let b = self.inertance();
        let kinetic = if b > 0.0 { 0.5 * self.p * self.p / b } else { 0.0 };
        let spring = 0.5 * self.force * self.force / self.k;
        kinetic + spring + self.sliders.as_ref().map_or(0.0, |s| s.energy())
    }
}

/// Where the next step of a simulation goes: sample `i` (of `n`), substep `j` of `m`.
#[derive(Debug, Clone, Copy)]
struct Clock {
    i: usize,
    j: usize,
    m: usize,
    /// First sample recorded (`BenchOptions::record_from_sample`).
    from: usize,
}

impl Clock {
    /// The displacement at the end of the next step, on input `s`: the sample, or the
    /// Catmull-Rom cubic between samples.
    #[inline(always)]
    fn input(&self, s: &[f64]) -> f64 {
        if self.j == self.m { s[self.i] } else { catmull_rom(s, self.i - 1, self.j as f64 / self.m as f64) }
    }

    /// A clock at the first step of `m` per sample, recording from sample `from`.
    fn start(m: usize, from: usize) -> Clock {
        Clock { i: 1, j: 1, m, from }
    }

    /// Count the step just taken; true where it ended on a sample that is recorded.
    #[inline(always)]
    fn tick_recorded(&mut self) -> bool {
        self.tick() && self.i > self.from
    }

    /// Count the step just taken; true where it ended on a sample.
    #[inline(always)]
    fn tick(&mut self) -> bool {
        if self.j == self.m {
            self.i += 1;
            self.j = 1;
            true
        } else {
            self.j += 1;
            false
        }
    }
}

/// What kind of regular step a core takes next, where [`run_lanes`] can take it: a constant
/// flywheel without warm-up, on the BDF2 scheme, its step's reciprocals made for `h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LaneKind {
    Coupled,
    Gap,
    /// A free VMI flywheel's, whose inertia moves with its sliders each step ([`slider_lanes`]).
    SlidersCoupled,
    SlidersGap,
}

impl Core {
    #[inline(always)]
    fn lane_kind(&self, h: f64) -> Option<LaneKind> {
        let m = &self.matrices[1];
        if !self.hist || self.warm.warm_up_excess != 0.0 {
            return None;
        }
        if self.sliders.is_some() {
            return Some(match self.mode {
                Mode::Gap => LaneKind::SlidersGap,
                Mode::Locked | Mode::Engaged(_) => LaneKind::SlidersCoupled,
            });
        }
        if m.h != h || m.b1 != self.b || m.c != self.c {
            return None;
        }
        Some(match self.mode {
            Mode::Gap => LaneKind::Gap,
            Mode::Locked | Mode::Engaged(_) => LaneKind::Coupled,
        })
    }
}

/// Simulate `N` cores on their inputs (all of one length) with `m` substeps of `h` per sample;
/// the forces at the samples, without the load-cell offset. The same numbers as [`Core::step`]
/// on each core in turn. Four or eight constant flywheels without warm-up on a processor with
/// AVX2 run to the end in `packed::constant_lanes`, eight in AVX-512 registers where it has
/// them and `avx512`, each lane's events taken alone. Otherwise, where all `N` are in the same
/// mode, on the BDF2 scheme, their steps are taken side by side with the states held in locals
/// ([`coupled_lanes`], [`gap_lanes`], and [`slider_lanes`] for free VMI flywheels, four or
/// eight of which step in packed registers as well) until one of them meets an event (a
/// separation, a contact), which `Core::step` then takes for all. Per step of one device (micro
/// bench, CF 0.1 Hz / VF 0.5 Hz): alone 12.2 / 17.2 ns, four in AVX2 3.0 / 6.2, eight in two
/// AVX2 registers 1.8 / 4.2, eight in AVX-512 1.2 / 3.6. (Stepped one core after another
/// through `Core::step`, eight together ran no faster than one alone; four in AVX2 registers
/// ran 1.8-2.4x faster than four in locals.)
fn run_lanes<const N: usize>(
    cores: &mut [Core; N],
    inputs: [&[f64]; N],
    h: f64,
    clock: Clock,
    avx512: bool,
) -> [Vec<f64>; N] {
    let n = inputs[0].len();
    let mut run = LaneRun {
        forces: std::array::from_fn(|l| initial_forces(cores[l].force, n, &clock)),
        shared: inputs.iter().all(|s| std::ptr::eq(*s, inputs[0])),
        inputs,
        h,
        clock,
        avx512,
    };
    #[cfg(target_arch = "x86_64")]
    if cores.iter().all(|c| c.sliders.is_none() && c.warm.warm_up_excess == 0.0)
        && packed::constant(cores, run.packed())
    {
        return run.forces;
    }
    while run.clock.i < n {
        let kinds: [Option<LaneKind>; N] = std::array::from_fn(|l| cores[l].lane_kind(h));
        let kind = kinds[0];
        if kind.is_some() && kinds.iter().all(|&k| k == kind) {
            match kind {
                Some(LaneKind::Coupled) => coupled_lanes(cores, &mut run),
                Some(LaneKind::Gap) => gap_lanes(cores, &mut run),
                Some(LaneKind::SlidersCoupled) => slider_lanes::<N, true>(cores, &mut run),
                _ => slider_lanes::<N, false>(cores, &mut run),
            }
            if run.clock.i >= n {
                break;
            }
        } else if kinds.iter().all(|k| matches!(k, Some(LaneKind::SlidersCoupled | LaneKind::SlidersGap))) {
            mixed_slider_lanes(cores, &mut run);
            if run.clock.i >= n {
                break;
            }
        }
        for (core, s) in cores.iter_mut().zip(&run.inputs) {
            core.step(h, run.clock.input(s));
        }
        run.sample_end(cores.iter().map(|c| c.force));
    }
    run.forces
}

/// The inputs, step, clock and forces of [`run_lanes`].
struct LaneRun<'a, const N: usize> {
    inputs: [&'a [f64]; N],
    /// All lanes on one input (a Jacobian's or a grid's): its values once per step.
    shared: bool,
    h: f64,
    clock: Clock,
    forces: [Vec<f64>; N],
    /// Eight lanes in an AVX-512 register where the processor has one (else in two AVX2 ones).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    avx512: bool,
}

impl<'a, const N: usize> LaneRun<'a, N> {
    /// The lanes' inputs at the end of the next step.
    #[inline(always)]
    fn next_inputs(&self) -> [f64; N] {
        if self.shared {
            [self.clock.input(self.inputs[0]); N]
        } else {
            std::array::from_fn(|l| self.clock.input(self.inputs[l]))
        }
    }

    /// The run for the packed lanes (`packed`).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn packed(&mut self) -> packed::Run<'_, 'a> {
        packed::Run {
            inputs: &self.inputs[..],
            shared: self.shared,
            h: self.h,
            clock: &mut self.clock,
            forces: &mut self.forces[..],
            avx512: self.avx512,
        }
    }

    /// Count the step just taken, and where it ended on a sample record the lanes' forces.
    #[inline(always)]
    fn sample_end(&mut self, forces: impl Iterator<Item = f64>) {
        if self.clock.tick_recorded() {
            for (f, force) in self.forces.iter_mut().zip(forces) {
                f.push(force);
            }
        }
    }
}

/// [`run_lanes`] for one core: step by step through `Core::step_alone`, which is faster alone
/// than the lanes' loop (one step's dependency chain is all there is to overlap).
fn run_alone(core: &mut Core, input: &[f64], h: f64, mut clock: Clock) -> Vec<f64> {
    let n = input.len();
    let mut forces = initial_forces(core.force, n, &clock);
    while clock.i < n {
        core.step_alone(h, clock.input(input));
        if clock.tick_recorded() {
            forces.push(core.force);
        }
    }
    forces
}

/// The forces of a run of `n` samples before its first step: the force at rest, where sample 0
/// is recorded.
fn initial_forces(at_rest: f64, n: usize, clock: &Clock) -> Vec<f64> {
    let mut forces = Vec::with_capacity(n.saturating_sub(clock.from));
    if clock.from == 0 {
        forces.push(at_rest);
    }
    forces
}

/// The BDF2 states of `N` cores, held in locals while they step side by side.
#[derive(Debug, Clone, Copy)]
struct LaneState<const N: usize> {
    x: [f64; N],
    x_prev: [f64; N],
    y: [f64; N],
    y_prev: [f64; N],
    p: [f64; N],
    p_prev: [f64; N],
    v: [f64; N],
    force: [f64; N],
    t: [f64; N],
}

/// The end of one side-by-side step: motor side, flywheel, momentum, speed and force per lane.
#[derive(Debug, Clone, Copy)]
struct LaneStep<const N: usize> {
    x: [f64; N],
    y: [f64; N],
    p: [f64; N],
    v: [f64; N],
    force: [f64; N],
}

/// Step `N` cores side by side with their states in locals while `step` (the new values from
/// the state and the inputs) finds no event, then write the states back: `Core::commit_hist`'s
/// book-keeping, with `Core::step`'s time.
#[inline(always)]
fn drive_lanes<const N: usize>(
    cores: &mut [Core; N],
    run: &mut LaneRun<N>,
    mut step: impl FnMut(&LaneState<N>, &[f64; N]) -> Option<LaneStep<N>>,
) {
    use std::array::from_fn;
    let n = run.inputs[0].len();
    let mut st = LaneState {
        x: from_fn(|l| cores[l].x),
        x_prev: from_fn(|l| cores[l].x_prev),
        y: from_fn(|l| cores[l].y),
        y_prev: from_fn(|l| cores[l].y_prev),
        p: from_fn(|l| cores[l].p),
        p_prev: from_fn(|l| cores[l].p_prev),
        v: from_fn(|l| cores[l].v),
        force: from_fn(|l| cores[l].force),
        t: from_fn(|l| cores[l].t),
    };
    let mut taken = 0usize;
    while run.clock.i < n {
        let Some(next) = step(&st, &run.next_inputs()) else { break };
        (st.x_prev, st.y_prev, st.p_prev) = (st.x, st.y, st.p);
        (st.x, st.y, st.p, st.v, st.force) = (next.x, next.y, next.p, next.v, next.force);
        for t in st.t.iter_mut() {
            *t += run.h;
        }
        taken += 1;
        run.sample_end(st.force.into_iter());
    }
    if taken > 0 {
        for (l, c) in cores.iter_mut().enumerate() {
            (c.x, c.x_prev, c.y, c.y_prev) = (st.x[l], st.x_prev[l], st.y[l], st.y_prev[l]);
            (c.p, c.p_prev, c.v, c.force, c.t) = (st.p[l], st.p_prev[l], st.v[l], st.force[l], st.t[l]);
        }
    }
}

/// Coupled BDF2 steps of `N` cores (each engaged on a face or without backlash) while none
/// separates. `Core::step`'s arithmetic, lane by lane with the constants hoisted and without
/// branches, so that the lanes' steps overlap.
#[inline(always)]
fn coupled_lanes<const N: usize>(cores: &mut [Core; N], run: &mut LaneRun<N>) {
    use std::array::from_fn;
    let k: [f64; N] = from_fn(|l| cores[l].k);
    let c: [f64; N] = from_fn(|l| cores[l].c);
    let b: [f64; N] = from_fn(|l| cores[l].b);
    let fm: [f64; N] = from_fn(|l| cores[l].fm);
    let friction: [f64; N] = from_fn(|l| cores[l].fm + cores[l].fw);
    let m: [StepMatrix; N] = from_fn(|l| cores[l].matrices[1]);
    // Face of contact (0: no backlash, never separates), and the flywheel's offset from it.
    let side: [f64; N] = from_fn(|l| cores[l].face());
    let engaged: [bool; N] = from_fn(|l| side[l] != 0.0);
    let offset: [f64; N] = from_fn(|l| side[l] * cores[l].delta);
    // The contact forces of the last step taken, for locating a separation later.
    let mut contact: Option<[f64; N]> = None;
    drive_lanes(cores, run, |st, s1| {
        let mut next = LaneStep { x: [0.0; N], y: [0.0; N], p: [0.0; N], v: [0.0; N], force: [0.0; N] };
        let mut n1 = [0.0; N];
        let mut apart = [false; N];
        for l in 0..N {
            let hx = bdf2_history(st.x[l], st.x_prev[l]);
            let hp = bdf2_history(st.p[l], st.p_prev[l]);
            let e = engaged_step(&m[l], k[l], friction[l], hx, hp, s1[l], b[l]);
            n1[l] = Core::contact_force(e.force, e.v, c[l], fm[l]);
            (next.x[l], next.y[l], next.p[l], next.v[l], next.force[l]) = (e.x, e.x - offset[l], e.p, e.v, e.force);
            apart[l] = engaged[l] & separates(side[l], e.stuck, e.force, n1[l], fm[l]);
        }
        if apart.iter().any(|&s| s) {
            return None;
        }
        contact = Some(n1);
        Some(next)
    });
    if let Some(contact) = contact {
        for (core, (&n, &engaged)) in cores.iter_mut().zip(contact.iter().zip(&engaged)) {
            if engaged {
                core.n_last = Some(n);
            }
        }
    }
}

/// Gap BDF2 steps of `N` cores while none reaches a face. `Core::step`'s arithmetic, lane by
/// lane as in [`coupled_lanes`].
#[inline(always)]
fn gap_lanes<const N: usize>(cores: &mut [Core; N], run: &mut LaneRun<N>) {
    use std::array::from_fn;
    let k: [f64; N] = from_fn(|l| cores[l].k);
    let fm: [f64; N] = from_fn(|l| cores[l].fm);
    let fw: [f64; N] = from_fn(|l| cores[l].fw);
    let b: [f64; N] = from_fn(|l| cores[l].b);
    let delta: [f64; N] = from_fn(|l| cores[l].delta);
    let m: [StepMatrix; N] = from_fn(|l| cores[l].matrices[1]);
    drive_lanes(cores, run, |st, s1| {
        let mut next = LaneStep { x: [0.0; N], y: [0.0; N], p: [0.0; N], v: [0.0; N], force: [0.0; N] };
        let mut contact = [false; N];
        for l in 0..N {
            let hx = bdf2_history(st.x[l], st.x_prev[l]);
            let hy = bdf2_history(st.y[l], st.y_prev[l]);
            let hp = bdf2_history(st.p[l], st.p_prev[l]);
            let g = coast_step(&m[l], k[l], fm[l], fw[l], hx, hy, hp, s1[l], b[l]);
            (next.x[l], next.y[l], next.p[l], next.v[l], next.force[l]) = (g.x, g.y, g.p, g.v, g.force);
            contact[l] = (g.x - g.y).abs() > delta[l];
        }
        if contact.iter().any(|&c| c) { None } else { Some(next) }
    });
}

/// BDF2 steps of four or eight free VMI flywheels (AVX2 or AVX-512), some coupled and the
/// others in the gap, while none meets its event (a separation or a contact): each lane's step
/// is taken both ways in packed registers and its own mode's kept, so each gets the numbers of
/// [`slider_lanes`]. Elsewhere (two lanes, or no such instructions) no step is taken here and
/// the lanes step through `Core::step`. Its caller has all of them with sliders.
#[inline(always)]
fn mixed_slider_lanes<const N: usize>(cores: &mut [Core; N], run: &mut LaneRun<N>) {
    #[cfg(target_arch = "x86_64")]
    packed::sliders::<N, false, true>(cores, run.packed());
}

/// BDF2 steps of `N` free VMI flywheels side by side, all coupled (`COUPLED`) or all in the
/// gap, while none meets an event. `Core::step`'s arithmetic, lane by lane: the sliders first
/// (`Sliders::step` on a copy, kept where the step is taken), then the step's reciprocals for
/// the new inertia (`StepMatrix::new`, as `Core::regular_matrix` computes them), then the
/// coupled or gap step of [`coupled_lanes`] or [`gap_lanes`] with them. The slider step and the
/// reciprocals are divisions on each lane's dependency chain: side by side they overlap.
#[inline(always)]
fn slider_lanes<const N: usize, const COUPLED: bool>(cores: &mut [Core; N], run: &mut LaneRun<N>) {
    use std::array::from_fn;
    if cores.iter().any(|core| core.sliders.is_none()) {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if packed::sliders::<N, COUPLED, false>(cores, run.packed()) {
        return;
    }
    let mut sliders: [Sliders; N] = from_fn(|l| cores[l].sliders.expect("every lane has sliders"));
    let k: [f64; N] = from_fn(|l| cores[l].k);
    let c: [f64; N] = from_fn(|l| cores[l].c);
    let fm: [f64; N] = from_fn(|l| cores[l].fm);
    let fw: [f64; N] = from_fn(|l| cores[l].fw);
    let delta: [f64; N] = from_fn(|l| cores[l].delta);
    let g_ratio: [f64; N] = from_fn(|l| cores[l].g_ratio);
    let side: [f64; N] = from_fn(|l| cores[l].face());
    let engaged: [bool; N] = from_fn(|l| side[l] != 0.0);
    let offset: [f64; N] = from_fn(|l| side[l] * cores[l].delta);
    let h = run.h;
    let mut contact: Option<[f64; N]> = None;
    drive_lanes(cores, run, |st, s1| {
        let mut next = LaneStep { x: [0.0; N], y: [0.0; N], p: [0.0; N], v: [0.0; N], force: [0.0; N] };
        let mut moved = sliders;
        let mut n1 = [0.0; N];
        let mut event = [false; N];
        for l in 0..N {
            moved[l].step(h, g_ratio[l] * st.v[l]);
            let b1 = moved[l].inertia() * g_ratio[l] * g_ratio[l];
            let m = StepMatrix::new(h, 2.0 / 3.0, b1, c[l], k[l]);
            let hx = bdf2_history(st.x[l], st.x_prev[l]);
            let hp = bdf2_history(st.p[l], st.p_prev[l]);
            if COUPLED {
                let e = engaged_step(&m, k[l], fm[l] + fw[l], hx, hp, s1[l], b1);
                n1[l] = Core::contact_force(e.force, e.v, c[l], fm[l]);
                (next.x[l], next.y[l], next.p[l], next.v[l], next.force[l]) = (e.x, e.x - offset[l], e.p, e.v, e.force);
                event[l] = engaged[l] & separates(side[l], e.stuck, e.force, n1[l], fm[l]);
            } else {
                let hy = bdf2_history(st.y[l], st.y_prev[l]);
                let g = coast_step(&m, k[l], fm[l], fw[l], hx, hy, hp, s1[l], b1);
                (next.x[l], next.y[l], next.p[l], next.v[l], next.force[l]) = (g.x, g.y, g.p, g.v, g.force);
                event[l] = (g.x - g.y).abs() > delta[l];
            }
        }
        if event.iter().any(|&e| e) {
            return None;
        }
        sliders = moved;
        if COUPLED {
            contact = Some(n1);
        }
        Some(next)
    });
    for (core, sl) in cores.iter_mut().zip(sliders) {
        core.sliders = Some(sl);
    }
    if let Some(contact) = contact {
        for (core, (&n, &engaged)) in cores.iter_mut().zip(contact.iter().zip(&engaged)) {
            if engaged {
                core.n_last = Some(n);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod packed;

/// Catmull-Rom cubic through `s[i-1..=i+2]` at fraction `u` of the interval `[i, i+1]`.
#[inline(always)]
pub(crate) fn catmull_rom(s: &[f64], i: usize, u: f64) -> f64 {
    let n = s.len();
    let p1 = s[i];
    let p2 = s[(i + 1).min(n - 1)];
    let p0 = if i > 0 { s[i - 1] } else { 2.0 * p1 - p2 };
    let p3 = if i + 2 < n { s[i + 2] } else { 2.0 * p2 - p1 };
    let u2 = u * u;
    let u3 = u2 * u;
    0.5 * (2.0 * p1 + (p2 - p0) * u + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u2 + (3.0 * p1 - p0 - 3.0 * p2 + p3) * u3)
}

/// The forces of [`simulate_bench_force_with`] for several devices on one input, the same
/// numbers: four (or two) at a time side by side ([`run_lanes`]), so that the processor overlaps
/// their independent dependency chains. A fitter's finite-difference Jacobian, grid and noise
/// draws are such batches.
pub fn simulate_bench_forces(
    params: &[DeviceParams],
    rig: &RigConstants,
    dt_s: f64,
    s: &[f64],
    options: &BenchOptions,
) -> Vec<Vec<f64>> {
    let inputs = vec![s; params.len()];
    simulate_bench_forces_on(params, &inputs, rig, dt_s, options)
}

/// [`simulate_bench_forces`] with an input of its own for each device (all of one length).
pub fn simulate_bench_forces_on(
    params: &[DeviceParams],
    inputs: &[&[f64]],
    rig: &RigConstants,
    dt_s: f64,
    options: &BenchOptions,
) -> Vec<Vec<f64>> {
    simulate_bench_forces_from(params, inputs, None, rig, dt_s, options).0
}

/// [`simulate_bench_forces_on`] from the states `starts` (one per device; `None`: from rest),
/// with the states where the simulations ended.
pub fn simulate_bench_forces_from(
    params: &[DeviceParams],
    inputs: &[&[f64]],
    starts: Option<&[BenchState]>,
    rig: &RigConstants,
    dt_s: f64,
    options: &BenchOptions,
) -> (Vec<Vec<f64>>, Vec<BenchState>) {
    simulate_in_lanes(params, inputs, starts, rig, dt_s, options, Lanes::of_processor())
}

/// How many simulations of one substep count [`simulate_bench_forces`] advances side by side
/// at about the cost of one alone: eight where the processor has AVX2 (in one AVX-512
/// register, or two AVX2 ones), else four.
pub fn lanes_side_by_side() -> usize {
    Lanes::of_processor().widest
}

/// How [`simulate_in_lanes`] lays a batch out side by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Lanes {
    /// At most this many lanes (4 or 8; `run_lanes` takes either on any processor).
    widest: usize,
    /// Eight lanes in an AVX-512 register where the processor has one, else in two AVX2 ones.
    avx512: bool,
}

impl Lanes {
    /// Eight where they run packed, else four; AVX-512 where there is.
    fn of_processor() -> Lanes {
        Lanes { widest: if packed_lanes(8) { 8 } else { 4 }, avx512: true }
    }
}

/// [`simulate_bench_forces_from`] laid out in `lanes`.
fn simulate_in_lanes(
    params: &[DeviceParams],
    inputs: &[&[f64]],
    starts: Option<&[BenchState]>,
    rig: &RigConstants,
    dt_s: f64,
    options: &BenchOptions,
    lanes: Lanes,
) -> (Vec<Vec<f64>>, Vec<BenchState>) {
    assert_eq!(params.len(), inputs.len(), "one input per device");
    assert!(starts.is_none_or(|s| s.len() == params.len()), "one start per device");
    let n = inputs.first().map_or(0, |s| s.len());
    assert!(inputs.iter().all(|s| s.len() == n), "inputs of one length");
    assert!(dt_s > 0.0 && dt_s.is_finite(), "simulate_bench: sample interval dt_s = {dt_s} must be positive");
    let mut out: Vec<Vec<f64>> = params.iter().map(|_| Vec::with_capacity(n)).collect();
    let mut ends: Vec<Option<BenchState>> = vec![None; params.len()];
    let core_of = |i: usize| {
        let s0 = inputs[i].first().copied().unwrap_or(0.0);
        match starts {
            Some(from) => Core::resumed(&params[i], rig, s0, options, &from[i]),
            None => Core::at_rest(&params[i], rig, s0, options),
        }
    };
    if n == 0 {
        return (out, (0..params.len()).map(|i| core_of(i).state()).collect());
    }
    // Devices with the same substeps advance together.
    let substeps_of: Vec<usize> = params.iter().map(|p| substeps(p, rig, dt_s, options)).collect();
    let mut groups = substeps_of.clone();
    groups.sort_unstable();
    groups.dedup();
    for m in groups {
        let members: Vec<usize> = (0..params.len()).filter(|&i| substeps_of[i] == m).collect();
        let mut cores: Vec<Core> = members.iter().map(|&i| core_of(i)).collect();
        let h = dt_s / m as f64;
        let clock = Clock::start(m, options.record_from_sample);
        // `widest` at a time side by side (`run_lanes`), then four, two, one. With eight, five to
        // seven go as eight; three go as four; the last of them more than once (its copies'
        // forces dropped): eight lanes in AVX-512 or four in AVX2 cost about what one core alone
        // does, and two lanes and one alone together twice that (micro bench, CF device). Where
        // lanes pack (`eight`), two go as four as well: two in locals took 21.8 ns a step against
        // 16.8 for four packed (CF 10 mm / 0.1 Hz; VF 0.5 Hz 40 against 36), the same numbers.
        let (eight, avx512) = (lanes.widest == 8, lanes.avx512);
        let mut at = 0;
        while at < members.len() {
            let left = members.len() - at;
            let (width, padded) = match left {
                8.. if eight => (8, 8),
                5.. if eight => (left, 8),
                4.. => (4, 4),
                3 => (3, 4),
                2 if eight => (2, 4),
                2 => (2, 2),
                _ => (1, 1),
            };
            crate::profile::count_steps(((n - 1) * m * width) as u64, width == 1);
            let chunk = &members[at..at + width];
            let side_by_side = &mut cores[at..at + width];
            let input = |l: usize| inputs[chunk[l.min(width - 1)]];
            let forces: Vec<Vec<f64>> = match padded {
                8 => padded_lanes::<8>(side_by_side, std::array::from_fn(input), h, clock, avx512),
                4 => padded_lanes::<4>(side_by_side, std::array::from_fn(input), h, clock, avx512),
                2 => {
                    let two = (&mut *side_by_side).try_into().expect("two");
                    run_lanes::<2>(two, std::array::from_fn(input), h, clock, avx512).into()
                }
                _ => vec![run_alone(&mut side_by_side[0], inputs[chunk[0]], h, clock)],
            };
            for ((f, &k), core) in forces.into_iter().zip(chunk).zip(side_by_side.iter()) {
                let offset = params[k].load_cell_offset_n;
                out[k] = f.into_iter().map(|v| v + offset).collect();
                ends[k] = Some(core.state());
            }
            at += width;
        }
    }
    (out, ends.into_iter().map(|e| e.expect("every device simulated")).collect())
}

/// [`run_lanes`] of `W` lanes for `lanes` (at most `W`), the last of them repeated to fill the
/// others (their forces dropped); `inputs` one per lane, the filling ones the last's.
fn padded_lanes<const W: usize>(
    lanes: &mut [Core],
    inputs: [&[f64]; W],
    h: f64,
    clock: Clock,
    avx512: bool,
) -> Vec<Vec<f64>> {
    let width = lanes.len();
    if width == W {
        return run_lanes::<W>(lanes.try_into().expect("W lanes"), inputs, h, clock, avx512).into();
    }
    let mut full: Vec<Core> = lanes.to_vec();
    full.resize(W, lanes[width - 1].clone());
    let mut forces: Vec<Vec<f64>> =
        run_lanes::<W>((&mut full[..]).try_into().expect("W lanes"), inputs, h, clock, avx512).into();
    lanes.clone_from_slice(&full[..width]);
    forces.truncate(width);
    forces
}

/// Whether `w` lanes run packed on this processor (`packed::supported`).
fn packed_lanes(w: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    return packed::supported(w);
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// The simulation; `ALL`: record the motor, flywheel and inertance as well as the force.
fn run<const ALL: bool>(
    params: &DeviceParams,
    rig: &RigConstants,
    dt_s: f64,
    s: &[f64],
    options: &BenchOptions,
    mut energy: Option<&mut BenchEnergy>,
) -> BenchResponse {
    let n = s.len();
    let mut core = Core::at_rest(params, rig, s.first().copied().unwrap_or(0.0), options);
    let f0 = params.load_cell_offset_n;
    let mut out = BenchResponse {
        force_n: Vec::with_capacity(n),
        motor_m: Vec::with_capacity(if ALL { n } else { 0 }),
        flywheel_m: Vec::with_capacity(if ALL { n } else { 0 }),
        inertance_kg: Vec::with_capacity(if ALL { n } else { 0 }),
        gamma_m: core.sliders.as_ref().filter(|_| ALL).map(|_| Vec::with_capacity(n)),
    };
    if let Some(e) = energy.as_deref_mut() {
        e.dissipated_j.clear();
        e.stored_j.clear();
        e.contact.clear();
        e.dissipated_j.reserve(n);
        e.stored_j.reserve(n);
        e.contact.reserve(n);
    }
    assert!(dt_s > 0.0 && dt_s.is_finite(), "simulate_bench: sample interval dt_s = {dt_s} must be positive");
    if n == 0 {
        return out;
    }
    let m = substeps(params, rig, dt_s, options);
    let h = dt_s / m as f64;
    crate::profile::count_steps(((n - 1) * m) as u64, true);
    for i in 0..n {
        if i > 0 {
            for j in 1..=m {
                let s1 = if j == m { s[i] } else { catmull_rom(s, i - 1, j as f64 / m as f64) };
                let power = core.step_alone(h, s1);
                if ALL {
                    core.dissipated += 0.5 * h * (core.power_last + power);
                    core.power_last = power;
                }
            }
        }
        if i < options.record_from_sample {
            continue;
        }
        out.force_n.push(core.force + f0);
        if !ALL {
            continue;
        }
        out.motor_m.push(core.x);
        out.flywheel_m.push(core.y);
        out.inertance_kg.push(core.inertance());
        if let (Some(g), Some(sl)) = (out.gamma_m.as_mut(), core.sliders.as_ref()) {
            g.push(sl.gamma);
        }
        if let Some(e) = energy.as_deref_mut() {
            e.dissipated_j.push(core.dissipated);
            e.stored_j.push(core.stored_energy());
            e.contact.push(match core.mode {
                Mode::Gap => 0,
                Mode::Engaged(side) => side as i8,
                Mode::Locked => 1,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulations_advanced_together_give_the_same_numbers_as_one_at_a_time() {
        // A batch as a fitter makes it: one device and small moves of it (different substeps
        // for the stiffer ones), a free VMI flywheel, and inputs of their own.
        let rig = RigConstants::default();
        let dt = 1.0 / 1024.0;
        let s = sine(0.008, 2.0, dt, 3 * 512);
        let other = sine(0.006, 2.0, dt, 3 * 512);
        let mut devices: Vec<DeviceParams> =
            (0..5).map(|j| DeviceParams { series_stiffness_n_per_m: 3e6 * 4f64.powi(j), ..cf() }).collect();
        devices.push(DeviceParams { vmi: Some(VmiParams::thesis_default()), ..cf() });
        let options = BenchOptions::default();
        let one_at_a_time: Vec<Vec<f64>> =
            devices.iter().map(|p| simulate_bench_force_with(p, &rig, dt, &s, &options)).collect();
        assert_eq!(simulate_bench_forces(&devices, &rig, dt, &s, &options), one_at_a_time);
        let inputs: Vec<&[f64]> = (0..devices.len()).map(|j| if j % 2 == 0 { &s[..] } else { &other[..] }).collect();
        let own: Vec<Vec<f64>> =
            devices.iter().zip(&inputs).map(|(p, x)| simulate_bench_force_with(p, &rig, dt, x, &options)).collect();
        assert_eq!(simulate_bench_forces_on(&devices, &inputs, &rig, dt, &options), own);
        let substeps: Vec<usize> = devices.iter().map(|p| substeps_per_sample(p, &rig, dt)).collect();
        assert!(
            substeps.iter().any(|&m| m != substeps[0]),
            "premise: the batch holds several substep counts {substeps:?}"
        );
        // Batches whose last group of lanes is two or three (they run as four where lanes pack) or
        // five to seven (as eight), the last lane repeated: small moves of one device, as a
        // Jacobian's columns.
        for n in [2usize, 3, 5, 7] {
            let moves: Vec<DeviceParams> = (0..n)
                .map(|j| DeviceParams { damping_ns_per_m: cf().damping_ns_per_m * (1.0 + 1e-3 * j as f64), ..cf() })
                .collect();
            let substeps: Vec<usize> = moves.iter().map(|p| substeps_per_sample(p, &rig, dt)).collect();
            assert!(substeps.iter().all(|&m| m == substeps[0]), "premise: one group {substeps:?}");
            let inputs: Vec<&[f64]> = (0..n).map(|j| if j % 3 == 1 { &other[..] } else { &s[..] }).collect();
            let own: Vec<Vec<f64>> =
                moves.iter().zip(&inputs).map(|(p, x)| simulate_bench_force_with(p, &rig, dt, x, &options)).collect();
            assert_eq!(simulate_bench_forces_on(&moves, &inputs, &rig, dt, &options), own, "{n} together");
            for lanes in every_layout() {
                let together = simulate_in_lanes(&moves, &inputs, None, &rig, dt, &options, lanes).0;
                assert_eq!(together, own, "{n} together in {lanes:?}");
            }
        }
    }

    /// Premise: `devices` have one substep count (so they run in chunks of four, two and one).
    /// Then [`together_as_one_at_a_time`].
    fn one_group_together_as_one_at_a_time(
        devices: &[DeviceParams],
        rig: &RigConstants,
        dt: f64,
        s: &[f64],
        other: &[f64],
    ) {
        let substeps: Vec<usize> = devices.iter().map(|p| substeps_per_sample(p, rig, dt)).collect();
        assert!(substeps.iter().all(|&m| m == substeps[0]), "premise: one group {substeps:?}");
        together_as_one_at_a_time(devices, rig, dt, s, other, &BenchOptions::default());
    }

    /// Simulated together with `options` on `s`, and on inputs of their own (`other` for every
    /// third), `devices` give one at a time's forces.
    fn together_as_one_at_a_time(
        devices: &[DeviceParams],
        rig: &RigConstants,
        dt: f64,
        s: &[f64],
        other: &[f64],
        options: &BenchOptions,
    ) {
        let one_at_a_time: Vec<Vec<f64>> =
            devices.iter().map(|p| simulate_bench_force_with(p, rig, dt, s, options)).collect();
        assert_eq!(simulate_bench_forces(devices, rig, dt, s, options), one_at_a_time, "together, {options:?}");
        let inputs: Vec<&[f64]> = (0..devices.len()).map(|j| if j % 3 == 0 { other } else { s }).collect();
        let own: Vec<Vec<f64>> =
            devices.iter().zip(&inputs).map(|(p, x)| simulate_bench_force_with(p, rig, dt, x, options)).collect();
        assert_eq!(simulate_bench_forces_on(devices, &inputs, rig, dt, options), own, "own inputs, {options:?}");
        for lanes in every_layout() {
            let shared = vec![s; devices.len()];
            let together = simulate_in_lanes(devices, &shared, None, rig, dt, options, lanes).0;
            assert_eq!(together, one_at_a_time, "together in {lanes:?}, {options:?}");
            let together = simulate_in_lanes(devices, &inputs, None, rig, dt, options, lanes).0;
            assert_eq!(together, own, "own inputs in {lanes:?}, {options:?}");
        }
    }

    /// Every layout of the lanes: at most four, and eight in AVX2 registers and in AVX-512 ones
    /// (each on this processor's instructions, in locals where it has not them).
    fn every_layout() -> [Lanes; 3] {
        [Lanes { widest: 4, avx512: false }, Lanes { widest: 8, avx512: false }, Lanes { widest: 8, avx512: true }]
    }

    /// The coupling state at each sample of a simulation (0 in the gap, +1 / -1 engaged).
    fn contact_record(p: &DeviceParams, rig: &RigConstants, dt: f64, s: &[f64]) -> Vec<i8> {
        let mut e = BenchEnergy::default();
        simulate_bench_with(p, rig, dt, s, &BenchOptions::default(), Some(&mut e));
        e.contact
    }

    /// Samples at which some of the simulations (their [`contact_record`]s) are in the gap and
    /// others coupled.
    fn samples_in_mixed_modes(records: &[Vec<i8>]) -> usize {
        let n = records.first().map_or(0, Vec::len);
        (0..n).filter(|&i| records.iter().any(|c| c[i] == 0) && records.iter().any(|c| c[i] != 0)).count()
    }

    #[test]
    fn four_lanes_coasting_in_the_gap_together_give_one_at_a_times_numbers() {
        // Four devices with a wide gap (1 mm each way at 5 mm / 1 Hz) and different friction and
        // damping: after each reversal all four coast in the gap for many steps side by side (the
        // gap lanes), reaching the far face at different steps.
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.005, 1.0, dt, 3 * 2048);
        let devices: Vec<DeviceParams> = (0..4)
            .map(|j| DeviceParams {
                backlash_half_m: 1e-3,
                motor_friction_n: 20.0 + 6.0 * j as f64,
                flywheel_friction_n: 5.0 + 2.0 * j as f64,
                damping_ns_per_m: 1500.0 * (1.0 + 0.05 * j as f64),
                ..cf()
            })
            .collect();
        let options = BenchOptions::default();
        let one_at_a_time: Vec<Vec<f64>> =
            devices.iter().map(|p| simulate_bench_force_with(p, &rig, dt, &s, &options)).collect();
        assert_eq!(simulate_bench_forces(&devices, &rig, dt, &s, &options), one_at_a_time);
        // Premise: samples where all four are in the gap at once, and contacts on different samples.
        let contacts: Vec<Vec<i8>> = devices.iter().map(|p| contact_record(p, &rig, dt, &s)).collect();
        let together = (0..s.len()).filter(|&i| contacts.iter().all(|c| c[i] == 0)).count();
        assert!(together > 200, "premise: all four in the gap together, {together} samples");
        let apart = (0..s.len()).filter(|&i| contacts[0][i] != contacts[3][i]).count();
        assert!(apart > 0, "premise: the lanes meet the faces on different samples");
    }

    #[test]
    fn free_vmi_flywheels_side_by_side_give_one_at_a_times_numbers() {
        // Six VF devices of one substep count (a chunk of four and one of two) at 8 mm / 2 Hz:
        // the flywheel speed (up to ~90 rad/s) carries the sliders from the inner stop to the
        // outer one and back each half cycle, so the inertia moves within the slider lanes, and
        // they coast in the (wide) gap and engage the faces. Their slider damping, friction and gaps
        // differ, so the lanes meet their events on different steps.
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.008, 2.0, dt, 3 * 1024);
        let other = sine(0.006, 2.0, dt, 3 * 1024);
        let devices: Vec<DeviceParams> = (0..6)
            .map(|j| DeviceParams {
                backlash_half_m: 5e-4 * (1.0 + 0.2 * j as f64),
                motor_friction_n: 20.0 + 4.0 * j as f64,
                vmi: Some(VmiParams {
                    slider_damping_ns_per_m: 24.0 * (1.0 + 0.2 * j as f64),
                    ..VmiParams::thesis_default()
                }),
                ..cf()
            })
            .collect();
        one_group_together_as_one_at_a_time(&devices, &rig, dt, &s, &other);
        // Premises: the sliders sit at each stop and move between them; the flywheels coast in the
        // gap together and engage, on different samples.
        let gamma = simulate_bench(&devices[0], &rig, dt, &s).gamma_m.expect("a VF device has sliders");
        let vmi = VmiParams::thesis_default();
        let at_inner = gamma.iter().filter(|&&g| g <= vmi.gamma_min_m).count();
        let at_outer = gamma.iter().filter(|&&g| g >= vmi.gamma_max_m).count();
        let between = gamma.len() - at_inner - at_outer;
        assert!(at_inner >= 10 && at_outer > 100 && between > 500, "premise: {at_inner} / {between} / {at_outer}");
        let contacts: Vec<Vec<i8>> = devices.iter().map(|p| contact_record(p, &rig, dt, &s)).collect();
        let in_gap = (0..s.len()).filter(|&i| contacts[..4].iter().all(|c| c[i] == 0)).count();
        let engaged = (0..s.len()).filter(|&i| contacts[..4].iter().all(|c| c[i] != 0)).count();
        assert!(in_gap > 100 && engaged > 500, "premise: in the gap together {in_gap}, engaged {engaged}");
        let apart = (0..s.len()).filter(|&i| contacts[0][i] != contacts[3][i]).count();
        assert!(apart > 0, "premise: the lanes meet the faces on different samples");
        // Premise: the first chunk's lanes also spend samples some coupled, some in the gap.
        let mixed = samples_in_mixed_modes(&contacts[..4]);
        assert!(mixed > 20, "premise: lanes in different modes on {mixed} samples");
    }

    #[test]
    fn lanes_side_by_side_meet_their_events_as_one_core_alone_does() {
        // Seven devices of one substep count: a chunk of four, one of two and one alone. Their
        // gaps, friction and damping differ, so within a chunk the lanes make and break contact
        // and stick at different steps (a lane's event ends the side-by-side run of its chunk);
        // one has no backlash (always coupled) beside ones that coast in the gap, so the chunk
        // of four is also stepped with its lanes in different modes (`packed::mixed_run`).
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.005, 2.0, dt, 3 * 1024);
        let other = sine(0.004, 2.0, dt, 3 * 1024);
        let devices: Vec<DeviceParams> = (0..7)
            .map(|j| DeviceParams {
                backlash_half_m: if j == 2 { 0.0 } else { 1e-4 * (1.0 + 0.3 * j as f64) },
                motor_friction_n: 25.0 + 4.0 * j as f64,
                damping_ns_per_m: 1500.0 * (1.0 + 0.01 * j as f64),
                ..cf()
            })
            .collect();
        one_group_together_as_one_at_a_time(&devices, &rig, dt, &s, &other);
        // Premise: the lanes separate and make contact (the gap is crossed) and do so apart.
        let contacts = |p: &DeviceParams| {
            let c = contact_record(p, &rig, dt, &s);
            c.windows(2).enumerate().filter(|(_, w)| w[0] != w[1]).map(|(i, _)| i).collect::<Vec<_>>()
        };
        let (first, second) = (contacts(&devices[0]), contacts(&devices[1]));
        assert!(first.len() >= 8, "premise: contacts and separations, {first:?}");
        assert_ne!(first, second, "premise: the lanes' events fall on different steps");
        // Premise: the first chunk's lanes spend samples in different modes, some coupled and
        // some in the gap (the mixed lanes), the always coupled device beside others.
        let modes: Vec<Vec<i8>> = devices[..4].iter().map(|p| contact_record(p, &rig, dt, &s)).collect();
        let mixed = samples_in_mixed_modes(&modes);
        assert!(mixed > 100, "premise: lanes in different modes on {mixed} samples");
    }

    #[test]
    fn a_simulation_recording_from_a_later_sample_returns_the_same_numbers_from_there() {
        // Lanes of different gaps (some in the gap while others are coupled), two lanes and one
        // alone, with substeps between the samples (a VF device among them: sliders).
        let rig = RigConstants::default();
        let dt = 1.0 / 512.0;
        let s = sine(0.005, 2.0, dt, 3 * 256);
        let mut devices: Vec<DeviceParams> =
            (0..7).map(|j| DeviceParams { backlash_half_m: 1e-4 * (1.0 + 0.3 * j as f64), ..cf() }).collect();
        devices.push(DeviceParams { vmi: Some(VmiParams::thesis_default()), ..cf() });
        assert!(substeps_per_sample(&devices[0], &rig, dt) > 1, "premise: substeps between samples");
        let all = simulate_bench_forces(&devices, &rig, dt, &s, &BenchOptions::default());
        for from in [0, 1, 300, s.len() - 1, s.len()] {
            let options = BenchOptions { record_from_sample: from, ..BenchOptions::default() };
            let tails: Vec<Vec<f64>> = all.iter().map(|f| f[from..].to_vec()).collect();
            assert_eq!(simulate_bench_forces(&devices, &rig, dt, &s, &options), tails, "from {from}");
            assert_eq!(simulate_bench_force_with(&devices[0], &rig, dt, &s, &options), tails[0], "alone, from {from}");
            let response = simulate_bench_with(&devices[7], &rig, dt, &s, &options, None);
            assert_eq!(response.force_n, tails[7], "with the motion, from {from}");
            assert_eq!(response.motor_m.len(), s.len() - from);
        }
    }

    #[test]
    fn devices_of_different_substeps_side_by_side_give_one_at_a_times_numbers() {
        // A batch whose devices differ in stiffness and so in substeps (as a compliance move makes
        // them): each substep count's devices run four at a time, then in a three (as four), a
        // two or alone, the lanes meeting their events at different steps.
        let rig = RigConstants::default();
        let dt = 1.0 / 1024.0;
        let s = sine(0.005, 2.0, dt, 3 * 512);
        let other = sine(0.004, 2.0, dt, 3 * 512);
        let devices: Vec<DeviceParams> = (0..11)
            .map(|j| DeviceParams {
                series_stiffness_n_per_m: 3e6 * 3f64.powi(j % 4),
                backlash_half_m: if j == 5 { 0.0 } else { 1e-4 * (1.0 + 0.2 * j as f64) },
                motor_friction_n: 25.0 + 4.0 * j as f64,
                ..cf()
            })
            .collect();
        let substeps: Vec<usize> = devices.iter().map(|p| substeps_per_sample(p, &rig, dt)).collect();
        let mut counts = std::collections::BTreeMap::new();
        substeps.iter().for_each(|&m| *counts.entry(m).or_insert(0) += 1);
        let leftovers = counts.values().filter(|&&c| c % 4 != 0).count();
        assert!(leftovers >= 3, "premise: three substep counts {counts:?} with devices left over from fours");
        for from in [0, 700] {
            let options = BenchOptions { record_from_sample: from, ..BenchOptions::default() };
            together_as_one_at_a_time(&devices, &rig, dt, &s, &other, &options);
            // Fewer than four, of different substeps.
            together_as_one_at_a_time(&devices[..3], &rig, dt, &s, &other, &options);
        }
        // Premise: the devices meet events (contacts) at different samples.
        let contacts: Vec<Vec<i8>> = devices.iter().map(|p| contact_record(p, &rig, dt, &s)).collect();
        assert!(samples_in_mixed_modes(&contacts[..4]) > 20, "premise: lanes in different modes");
    }

    /// Ends of `devices` simulated on `s` from rest (alone).
    fn ends_of(devices: &[DeviceParams], rig: &RigConstants, dt: f64, s: &[f64]) -> Vec<BenchState> {
        let inputs = vec![s; devices.len()];
        simulate_bench_forces_from(devices, &inputs, None, rig, dt, &BenchOptions::default()).1
    }

    #[test]
    fn runs_resumed_from_rest_or_together_give_the_numbers_of_runs_from_rest_and_alone() {
        // Constant flywheels with and without backlash and a free VMI flywheel, in a batch of
        // seven (a four and a three, which runs as four) and of five (a four and one alone).
        let rig = RigConstants::default();
        let dt = 1.0 / 1024.0;
        let s = sine(0.008, 2.0, dt, 3 * 512);
        let mut devices: Vec<DeviceParams> =
            (0..5).map(|j| DeviceParams { damping_ns_per_m: 1500.0 * (1.0 + 0.1 * j as f64), ..cf() }).collect();
        devices.push(DeviceParams { backlash_half_m: 0.0, ..cf() });
        devices.push(DeviceParams { vmi: Some(VmiParams::thesis_default()), ..cf() });
        let options = BenchOptions::default();
        let inputs = vec![&s[..]; devices.len()];
        // A run of no steps ends at rest: resumed from there, the runs are those from rest.
        let at_rest = ends_of(&devices, &rig, dt, &s[..1]);
        let from_rest = simulate_bench_forces_from(&devices, &inputs, None, &rig, dt, &options);
        let resumed = simulate_bench_forces_from(&devices, &inputs, Some(&at_rest), &rig, dt, &options);
        assert_eq!(resumed, from_rest);
        // From where other runs ended (in contact, in the gap, sliders out), together as alone,
        // their ends included.
        let ends = ends_of(&devices, &rig, dt, &s[..700]);
        assert!(ends.iter().any(|e| e.face != 0.0) && ends.iter().any(|e| e.face == 0.0), "premise: {ends:?}");
        for n in [devices.len(), 5, 3] {
            let together =
                simulate_bench_forces_from(&devices[..n], &inputs[..n], Some(&ends[..n]), &rig, dt, &options);
            for (i, device) in devices[..n].iter().enumerate() {
                let alone = simulate_bench_forces_from(
                    std::slice::from_ref(device),
                    &inputs[..1],
                    Some(&ends[i..=i]),
                    &rig,
                    dt,
                    &options,
                );
                assert_eq!((&together.0[i], &together.1[i]), (&alone.0[0], &alone.1[0]), "device {i} of {n}");
            }
        }
    }

    #[test]
    fn a_run_resumed_where_a_periodic_motion_ended_goes_on_with_it_and_a_nearby_devices_settles_sooner() {
        // 2 Hz, 8 mm: 512 samples a cycle. The periodic motion of the device: its 21st and 22nd
        // cycles from rest (the ringing decays at c / 2b, e^-55 in 20 cycles here).
        let rig = RigConstants::default();
        let dt = 1.0 / 1024.0;
        let points = 512;
        let one = sine(0.008, 2.0, dt, points);
        let cycles = |n: usize| -> Vec<f64> { one.iter().copied().cycle().take(n * points).collect() };
        let damped = DeviceParams { damping_ns_per_m: 4000.0, ..cf() };
        let options = BenchOptions::default();
        let periodic = |p: &DeviceParams| -> Vec<f64> {
            let f = simulate_bench_force_with(p, &rig, dt, &cycles(22), &options);
            f[20 * points..].to_vec()
        };
        let end = ends_of(std::slice::from_ref(&damped), &rig, dt, &cycles(20))[0];
        // Resumed at the last sample of the 20th cycle, for two more.
        let mut input = vec![one[points - 1]];
        input.extend(cycles(2));
        let resumed = |p: &DeviceParams| -> Vec<f64> {
            let runs = simulate_bench_forces_from(std::slice::from_ref(p), &[&input], Some(&[end]), &rig, dt, &options);
            runs.0[0][1..].to_vec()
        };
        let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        let amplitude = periodic(&damped).iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // The same device goes on as the run from rest does: its first step is backward Euler (no
        // history), whose error decays with the rest of the transient.
        let same = worst(&resumed(&damped)[points..], &periodic(&damped)[points..]);
        assert!(same < 1e-3 * amplitude, "resumed {same} N off its periodic motion ({amplitude} N)");
        // A device with 5 % more damping, friction and gap starts near its own periodic motion:
        // after one cycle far nearer than from rest after one. (5 % more stiffness or inertia
        // moves the periodic motion of this device by 380-430 N, its impacts ringing otherwise,
        // and the resumed run approaches it slowly, by ~0.85 a cycle: the flywheel's place in
        // the gap settles slowly.)
        let nearby = DeviceParams {
            damping_ns_per_m: 4200.0,
            motor_friction_n: 26.25,
            backlash_half_m: 1.05e-4,
            ..damped.clone()
        };
        let own = periodic(&nearby);
        let from_rest = simulate_bench_force_with(&nearby, &rig, dt, &cycles(2), &options);
        let (warm, cold) =
            (worst(&resumed(&nearby)[points..], &own[points..]), worst(&from_rest[points..], &own[points..]));
        assert!(warm < 0.1 * cold, "one cycle after the resumed start {warm} N off, from rest {cold} N");
    }

    #[test]
    fn the_mirrored_state_runs_the_mirror_image_motion() {
        // A drive with S(t + T/2) = -S(t) exactly (the second half of each cycle the first's
        // negatives) and a device with a gap, friction at both bearings and no offset: from
        // the mirrored end state, at the drive's phase half a period on, the bench's force is
        // the negative of the force it continues with from the end state itself, sample for
        // sample: the motion `-F(t + T/2)`.
        let device = DeviceParams { load_cell_offset_n: 0.0, ..cf() };
        let (points, dt) = (256, 1.0 / 256.0);
        let half: Vec<f64> =
            (0..points / 2).map(|i| 5e-3 * (2.0 * std::f64::consts::PI * i as f64 / points as f64).sin()).collect();
        let one: Vec<f64> = half.iter().copied().chain(half.iter().map(|v| -v)).collect();
        let cycles = |n: usize, lead: &[f64]| -> Vec<f64> {
            lead.iter().copied().chain((0..n).flat_map(|_| one.iter().copied())).collect()
        };
        let rig = RigConstants::default();
        let options = BenchOptions::default();
        let from_rest = cycles(6, &[]);
        let (_, ends) =
            simulate_bench_forces_from(std::slice::from_ref(&device), &[&from_rest], None, &rig, dt, &options);
        let end = ends[0];
        assert_eq!(end.mirrored().mirrored(), end);
        let on = cycles(2, &one[points - 1..]);
        let mirror = cycles(2, &one[points / 2 - 1..]);
        let (on_f, _) =
            simulate_bench_forces_from(std::slice::from_ref(&device), &[&on], Some(&[end]), &rig, dt, &options);
        let (mirror_f, _) = simulate_bench_forces_from(
            std::slice::from_ref(&device),
            &[&mirror],
            Some(&[end.mirrored()]),
            &rig,
            dt,
            &options,
        );
        let scale = on_f[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = mirror_f[0].iter().zip(&on_f[0]).map(|(m, f)| (m + f).abs()).fold(0.0f64, f64::max);
        // To 3e-5 of the peak force (8 mN of 247 N: the integrator's event tests are not exactly
        // odd in the sign); the state mirrored at the wrong phase is off by 342 N.
        assert!(scale > 10.0 && worst < 1e-4 * scale, "off by {worst} N of {scale} N");
        // And it is another motion: the force is not its own mirror image (F(t) = -F(t + T/2)).
        let own = (0..on_f[0].len() - points / 2)
            .map(|j| (on_f[0][j] + on_f[0][j + points / 2]).abs())
            .fold(0.0f64, f64::max);
        assert!(own > 1e-3 * scale, "the motion is its own mirror image ({own} N)");
    }

    fn cf() -> DeviceParams {
        DeviceParams {
            inertance_kg: 365.0,
            damping_ns_per_m: 1500.0,
            motor_friction_n: 25.0,
            flywheel_friction_n: 5.0,
            series_stiffness_n_per_m: 3e6,
            backlash_half_m: 1e-4,
            load_cell_offset_n: 7.0,
            vmi: None,
        }
    }

    fn sine(a: f64, f: f64, dt: f64, n: usize) -> Vec<f64> {
        (0..n).map(|i| a * (2.0 * std::f64::consts::PI * f * i as f64 * dt).sin()).collect()
    }

    #[test]
    fn rigid_limit_matches_closed_form() {
        // No backlash, k_e -> inf: F = b S'' + c S' + f sgn(S') + F0 (model.md form R).
        let mut p = cf();
        p.backlash_half_m = 0.0;
        p.series_stiffness_n_per_m = 1e12;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let (a, f) = (0.010, 1.0);
        let w = 2.0 * std::f64::consts::PI * f;
        let n = 3 * 2048;
        let s = sine(a, f, dt, n);
        let r = simulate_bench(&p, &rig, dt, &s);
        let peak = p.inertance_kg * a * w * w + p.damping_ns_per_m * a * w + p.friction_n();
        let mut worst: f64 = 0.0;
        for i in 2048..n {
            let t = i as f64 * dt;
            let v = a * w * (w * t).cos();
            let acc = -a * w * w * (w * t).sin();
            let expect =
                p.inertance_kg * acc + p.damping_ns_per_m * v + p.friction_n() * v.signum() + p.load_cell_offset_n;
            let err = (r.force_n[i] - expect).abs();
            if v.abs() < 6.0 * a * w * w * dt {
                // the friction switch is a discontinuity: BDF2 carries it for a few steps,
                // decaying ~8x per step; bounded by the jump 2f
                assert!(err < 2.0 * p.friction_n(), "t {t}: {err}");
                continue;
            }
            worst = worst.max(err);
        }
        // BDF2 error ~ b A w^4 h^2 (order 1e-3 N here); allow 1e-4 of the peak force
        assert!(worst < 1e-4 * peak, "worst {worst} N of peak {peak} N");
    }

    /// Amplitude and phase (rad) of the fundamental of `x` at frequency `f` over whole cycles.
    fn fundamental(x: &[f64], f: f64, dt: f64, from: usize) -> (f64, f64) {
        let (mut sc, mut ss) = (0.0, 0.0);
        let w = 2.0 * std::f64::consts::PI * f;
        let n = x.len() - from;
        for (j, xi) in x[from..].iter().enumerate() {
            let t = (from + j) as f64 * dt;
            sc += xi * (w * t).cos();
            ss += xi * (w * t).sin();
        }
        let (a, b) = (2.0 * sc / n as f64, 2.0 * ss / n as f64);
        ((a * a + b * b).sqrt(), a.atan2(b))
    }

    #[test]
    fn small_signal_transfer_function_eq_3_30() {
        // No backlash, no friction: F/S = k_e (b s^2 + c s) / (k_e + b s^2 + c s) (eq. 3.30).
        let mut p = cf();
        p.backlash_half_m = 0.0;
        p.motor_friction_n = 0.0;
        p.flywheel_friction_n = 0.0;
        p.load_cell_offset_n = 0.0;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        for f in [1.0, 5.0, 10.0] {
            let a = 0.005;
            let cycles = (f * 4.0) as usize + 8;
            let n = (cycles as f64 / f / dt).round() as usize;
            let s = sine(a, f, dt, n);
            let r = simulate_bench(&p, &rig, dt, &s);
            // skip the start-up transient: the series resonance decays with c / (2 b)
            let settle = ((10.0 * 2.0 * p.inertance_kg / p.damping_ns_per_m) * f).ceil() / f;
            let from = ((settle / dt) as usize).min(n / 2);
            let from = n - ((n - from) as f64 * dt * f).floor() as usize * (1.0 / (f * dt)).round() as usize;
            let (amp, ph) = fundamental(&r.force_n, f, dt, from);
            let w = 2.0 * std::f64::consts::PI * f;
            let num = (-p.inertance_kg * w * w, p.damping_ns_per_m * w); // b s^2 + c s at s = jw
            let den = (p.series_stiffness_n_per_m + num.0, num.1);
            let k = p.series_stiffness_n_per_m;
            let h_re = k * (num.0 * den.0 + num.1 * den.1) / (den.0 * den.0 + den.1 * den.1);
            let h_im = k * (num.1 * den.0 - num.0 * den.1) / (den.0 * den.0 + den.1 * den.1);
            let amp_expect = a * (h_re * h_re + h_im * h_im).sqrt();
            let ph_expect = h_im.atan2(h_re);
            assert!((amp / amp_expect - 1.0).abs() < 2e-3, "f {f}: amplitude {amp} vs {amp_expect}");
            let dph =
                (ph - ph_expect + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            assert!(dph.abs() < 2e-3, "f {f}: phase {ph} vs {ph_expect}");
        }
    }

    /// Trapezoidal `sum F dS` over samples `from..to`.
    fn loop_work(force: &[f64], s: &[f64], from: usize, to: usize) -> f64 {
        (from..to).map(|i| 0.5 * (force[i] + force[i + 1]) * (s[i + 1] - s[i])).sum()
    }

    #[test]
    fn loop_area_equals_closed_form_dissipation_when_rigid() {
        // Rigid, no backlash: per cycle W = pi c w A^2 + 4 f A (damping ellipse + friction rectangle).
        let mut p = cf();
        p.backlash_half_m = 0.0;
        p.series_stiffness_n_per_m = 1e12;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let (a, f): (f64, f64) = (0.008, 0.5);
        let per = (1.0 / (f * dt)).round() as usize;
        let s = sine(a, f, dt, 3 * per + 1);
        let r = simulate_bench(&p, &rig, dt, &s);
        let w = 2.0 * std::f64::consts::PI * f;
        let expect = std::f64::consts::PI * p.damping_ns_per_m * w * a * a + 4.0 * p.friction_n() * a;
        let got = loop_work(&r.force_n, &s, per, 2 * per);
        assert!((got / expect - 1.0).abs() < 1e-3, "{got} vs {expect}");
    }

    #[test]
    fn energy_balance_with_backlash_and_finite_stiffness() {
        // Work into the device = dissipated + change of stored energy; the loop area is positive.
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        for (a, f) in [(0.010f64, 1.0f64), (0.003, 0.2), (0.015, 2.0)] {
            let p = cf();
            let per = (1.0 / (f * dt)).round() as usize;
            let s = sine(a, f, dt, 4 * per + 1);
            let mut e = BenchEnergy::default();
            let r = simulate_bench_with(&p, &rig, dt, &s, &BenchOptions::default(), Some(&mut e));
            for cyc in 1..4 {
                let (i0, i1) = (cyc * per, (cyc + 1) * per);
                let work = loop_work(&r.force_n, &s, i0, i1);
                let lost = e.dissipated_j[i1] - e.dissipated_j[i0] + e.stored_j[i1] - e.stored_j[i0];
                assert!(work > 0.0, "cycle {cyc}: loop area {work}");
                assert!(
                    (work - lost).abs() < 5e-3 * work,
                    "A {a} f {f} cycle {cyc}: work {work} J, dissipated+stored {lost} J"
                );
            }
        }
    }

    #[test]
    fn backlash_dead_band_is_two_delta() {
        let p = cf();
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.005, 0.5, dt, 4 * 4096);
        let mut e = BenchEnergy::default();
        let r = simulate_bench_with(&p, &rig, dt, &s, &BenchOptions::default(), Some(&mut e));
        let gap: Vec<f64> = r.motor_m.iter().zip(&r.flywheel_m).map(|(x, y)| x - y).collect();
        let hi = gap[4096..].iter().cloned().fold(f64::MIN, f64::max);
        let lo = gap[4096..].iter().cloned().fold(f64::MAX, f64::min);
        assert!((hi - p.backlash_half_m).abs() < 1e-12 && (lo + p.backlash_half_m).abs() < 1e-12, "{lo} {hi}");
        // the faces swap where the force on the flywheel, b y'' + f_w sgn y', changes sign (twice per
        // cycle; the series resonance can add bounces): both faces are met in every half cycle
        for half in 4..8 {
            let seg = &e.contact[half * 2048..(half + 1) * 2048];
            assert!(seg.contains(&1) && seg.contains(&-1) && seg.contains(&0), "half cycle {half}");
        }
        // inside the gap the flywheel coasts (b y'' = -f_w sgn y') and the terminal force is the
        // motor side's alone (F = c x_n' + f_m sgn x_n'); checked by central differences
        let mut checked = 0;
        // (three samples either side of a contact change are left out: the restart step there
        // is backward Euler, first order)
        for i in 4099..r.force_n.len() - 3 {
            if e.contact[i - 3..=i + 3].iter().any(|c| *c != 0) {
                continue;
            }
            let vy = (r.flywheel_m[i + 1] - r.flywheel_m[i - 1]) / (2.0 * dt);
            let ay = (r.flywheel_m[i + 1] - 2.0 * r.flywheel_m[i] + r.flywheel_m[i - 1]) / (dt * dt);
            if vy.abs() > 1e-4 {
                assert!(
                    (p.inertance_kg * ay + p.flywheel_friction_n * vy.signum()).abs() < 0.05,
                    "i {i}: b y'' = {}",
                    p.inertance_kg * ay
                );
            }
            let vx = (r.motor_m[i + 1] - r.motor_m[i - 1]) / (2.0 * dt);
            if vx.abs() > 1e-4 {
                let expect = p.damping_ns_per_m * vx + p.motor_friction_n * vx.signum() + p.load_cell_offset_n;
                assert!((r.force_n[i] - expect).abs() < 0.5, "i {i}: F {} vs {expect}", r.force_n[i]);
            }
            checked += 1;
        }
        assert!(checked > 500, "{checked} gap samples");
    }

    #[test]
    fn stiff_and_bare_shaft_cases_stay_finite_and_bounded() {
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.015, 2.0, dt, 2 * 2048);
        for (b, k, delta) in [
            (365.0, 1e12, 1e-4),
            (5.0, 1e12, 1e-4),
            (5.0, 3e6, 1e-4),
            (0.0, 3e6, 1e-4),
            (0.0, 1e12, 0.0),
            (365.0, 1e5, 0.0),
        ] {
            let mut p = cf();
            p.inertance_kg = b;
            p.series_stiffness_n_per_m = k;
            p.backlash_half_m = delta;
            let r = simulate_bench(&p, &rig, dt, &s);
            // bound: the rigid force plus the impulse of meeting the flywheel after the gap,
            // b * (relative speed) / dt, with relative speed at most 2 A w
            let w = 2.0 * std::f64::consts::PI * 2.0;
            let bound =
                b * 0.015 * w * w + p.damping_ns_per_m * 0.015 * w + p.friction_n() + b * 2.0 * 0.015 * w / dt + 10.0;
            for (i, f) in r.force_n.iter().enumerate() {
                assert!(
                    f.is_finite() && (f - p.load_cell_offset_n).abs() <= bound,
                    "b {b} k {k}: F[{i}] = {f} > {bound}"
                );
            }
        }
    }

    #[test]
    fn deterministic() {
        let p = cf();
        let rig = RigConstants::default();
        let s = sine(0.01, 1.0, 1.0 / 2048.0, 4096);
        let a = simulate_bench(&p, &rig, 1.0 / 2048.0, &s);
        let b = simulate_bench(&p, &rig, 1.0 / 2048.0, &s);
        assert_eq!(a, b);
    }

    #[test]
    fn integration_error_is_second_order_in_the_step() {
        // The premise of the fit's step-halving correction (`r(h) - r(0) = 4/3 (r(h) - r(h/2))`):
        // with backlash impacts and stick-slip, halving the step divides the force error by ~4
        // (against a reference at 1/64 of the sample interval; last cycle of four from rest, 5 Hz).
        let p = DeviceParams { backlash_half_m: 0.1e-3, ..cf() };
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let n = (4.0 / 5.0 / dt) as usize;
        let s = sine(0.005, 5.0, dt, n);
        let force = |max_step_s: f64| {
            simulate_bench_force_with(&p, &rig, dt, &s, &BenchOptions { max_step_s, ..BenchOptions::default() })
        };
        let reference = force(dt / 64.0);
        let rms_error = |f: &[f64]| {
            let last = (0.2 / dt) as usize;
            (f[n - last..].iter().zip(&reference[n - last..]).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / last as f64)
                .sqrt()
        };
        let h = integration_step_s(&p, &rig, dt, &BenchOptions::default());
        assert_eq!(force(0.0), force(h), "the longest step is the one the simulator takes anyway");
        let (e1, e2) = (rms_error(&force(h)), rms_error(&force(h / 2.0)));
        println!("r.m.s. force error {e1} N at the step {h} s, {e2} N at half of it");
        assert!(e1 > 0.05, "the error at the data rate is visible: {e1} N");
        assert!((3.0..5.5).contains(&(e1 / e2)), "error ratio {} ({e1} N, {e2} N)", e1 / e2);
        assert_eq!(
            integration_step_s(&p, &rig, dt, &BenchOptions { max_step_s: dt / 3.0, ..Default::default() }),
            dt / 3.0
        );
        // Fixed substeps: those of the step asked for, finer or coarser than the device's own.
        let own = (dt / h).round() as usize;
        for m in [own, own + 1, 2 * own] {
            let fixed = BenchOptions { substeps: m, max_step_s: dt / (m as f64 + 5.0), ..BenchOptions::default() };
            assert_eq!(integration_step_s(&p, &rig, dt, &fixed), dt / m as f64);
            let by_step = simulate_bench_force_with(&p, &rig, dt, &s, &fixed);
            assert_eq!(by_step, force(dt / m as f64), "{m} substeps");
        }
        // A refinement divides the step picked (by the device, or by `max_step_s`), and takes
        // exactly the steps of that shorter longest step; with fixed substeps it does nothing.
        for refinement in [2, 3] {
            let refined = BenchOptions { refinement, ..BenchOptions::default() };
            assert_eq!(integration_step_s(&p, &rig, dt, &refined), dt / (own * refinement) as f64);
            assert_eq!(simulate_bench_force_with(&p, &rig, dt, &s, &refined), force(h / refinement as f64));
            let capped = BenchOptions { max_step_s: dt / 3.0, ..refined };
            assert_eq!(integration_step_s(&p, &rig, dt, &capped), dt / (3 * refinement) as f64);
            let fixed = BenchOptions { substeps: own + 1, ..refined };
            assert_eq!(integration_step_s(&p, &rig, dt, &fixed), dt / (own + 1) as f64);
        }
    }

    #[test]
    fn force_only_simulation_gives_the_same_force() {
        // With the dead band, a series spring slow enough for substeps (0.2 Hz: 4 per sample
        // at 4096 points per cycle) and the VMI flywheel: every branch of the step.
        let rig = RigConstants::default();
        for p in [cf(), thesis(crate::runname::Config::VF)] {
            for (a, f, dt) in [(0.01, 1.0, 1.0 / 2048.0), (0.008, 0.2, 1.0 / 819.2)] {
                let s = sine(a, f, dt, 2000);
                let full = simulate_bench(&p, &rig, dt, &s).force_n;
                let force = simulate_bench_force(&p, &rig, dt, &s);
                assert_eq!(full, force);
            }
        }
    }

    fn thesis(c: crate::runname::Config) -> DeviceParams {
        DeviceParams::thesis_default(c, &RigConstants::default())
    }

    #[test]
    fn vmi_inertance_between_the_stops_and_speed_dependent() {
        use crate::runname::Config;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let p = thesis(Config::VF);
        let (b_min, b_max) = (thesis(Config::VFMin).inertance_kg, thesis(Config::VFMax).inertance_kg);
        // slow: peak flywheel speed G A w = 721.5 * 0.003 * 0.63 = 1.4 rad/s, far below lift-off (20 rad/s)
        let slow = simulate_bench(&p, &rig, dt, &sine(0.003, 0.1, dt, 20480));
        assert!(slow.inertance_kg.iter().all(|b| (b - b_min).abs() < 1e-9));
        // fast: 15 mm at 1 Hz, peak speed 68 rad/s, beyond the outer-stop speed (60 rad/s)
        let fast = simulate_bench(&p, &rig, dt, &sine(0.015, 1.0, dt, 4 * 2048));
        let g = fast.gamma_m.as_ref().unwrap();
        let (lo, hi) = fast.inertance_kg.iter().fold((f64::MAX, f64::MIN), |(l, h), b| (l.min(*b), h.max(*b)));
        assert!(lo >= b_min - 1e-9 && hi <= b_max + 1e-9, "{lo} {hi}");
        assert!(hi > b_min + 0.8 * (b_max - b_min), "sliders reach near the outer stop: {hi}");
        assert!(g.iter().all(|x| *x >= 0.0225 - 1e-12 && *x <= 0.0375 + 1e-12));
    }

    #[test]
    fn vmi_force_between_the_locked_flywheels() {
        // The same displacement on VFMin, VF and VFMax: the force amplitude of VF lies between.
        use crate::runname::Config;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.010, 1.0, dt, 5 * 2048);
        let rms = |c: Config| {
            let r = simulate_bench(&thesis(c), &rig, dt, &s);
            (r.force_n[2048..].iter().map(|f| f * f).sum::<f64>() / (4.0 * 2048.0)).sqrt()
        };
        let (lo, mid, hi) = (rms(Config::VFMin), rms(Config::VF), rms(Config::VFMax));
        assert!(lo < mid && mid < hi, "{lo} {mid} {hi}");
    }

    #[test]
    fn speed_of_a_typical_take() {
        // 1e5 samples of CF and VF; the budget (well under 10 ms in release) is checked in the
        // release benchmark; here only a loose dev-profile bound against pathological slowness.
        use crate::runname::Config;
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let s = sine(0.010, 1.0, dt, 100_000);
        for c in [Config::CF, Config::VF, Config::Enco] {
            let t0 = std::time::Instant::now();
            let r = simulate_bench(&thesis(c), &rig, dt, &s);
            let el = t0.elapsed();
            eprintln!(
                "{c}: {} samples in {:?} ({} substeps)",
                r.force_n.len(),
                el,
                substeps_per_sample(&thesis(c), &rig, dt)
            );
            assert!(el.as_secs_f64() < 0.5);
        }
    }
}
