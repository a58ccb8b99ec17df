//! The two-degree-of-freedom quarter car with a two-terminal flywheel device between wheel and body
//! (thesis eq. 3.52 for constant inertance, eq. 3.136 for the VMI flywheel), and its time-domain metrics.

use super::integrate::{LAMBDA_H, fastest_eigenvalue, rk4_step, step_for};
use crate::model::VmiParams;
use serde::Serialize;

/// Standard gravity for the road-handling index (eq. 3.117), m/s^2.
pub const GRAVITY_M_PER_S2: f64 = 9.81;
/// Number of sliders of the VMI flywheel (model.md: `M_s = 4 m_s`).
pub const SLIDER_COUNT: f64 = 4.0;
/// Velocity scale of the regularised Coulomb friction `f tanh(v / v_f)`, m/s (terminal-equivalent).
/// At 1 mm/s the friction is 76 % developed; the exact `sgn` would chatter with a fixed step.
pub const FRICTION_VELOCITY_M_PER_S: f64 = 1e-3;

/// Vehicle parameters of the quarter car (thesis eq. 3.139).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Vehicle {
    /// Unsprung (wheel) mass `m_1`, kg.
    pub wheel_mass_kg: f64,
    /// Sprung (body) mass `m_2`, kg.
    pub body_mass_kg: f64,
    /// Tyre stiffness `k_1`, N/m.
    pub tyre_stiffness_n_per_m: f64,
    /// Suspension spring `k_2`, N/m.
    pub spring_stiffness_n_per_m: f64,
    /// Tyre damping `c_1`, N s/m.
    pub tyre_damping_ns_per_m: f64,
    /// Suspension damper `c_2`, N s/m.
    pub damper_ns_per_m: f64,
}

impl Default for Vehicle {
    /// The thesis's vehicle (eq. 3.139).
    fn default() -> Self {
        Vehicle {
            wheel_mass_kg: 30.0,
            body_mass_kg: 300.0,
            tyre_stiffness_n_per_m: 1e5,
            spring_stiffness_n_per_m: 8e4,
            tyre_damping_ns_per_m: 1000.0,
            damper_ns_per_m: 4000.0,
        }
    }
}

/// Which form of the VMI equations to integrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum VmiForm {
    /// model.md: inertance force `d(b S')/dt`, centrifugal force pushing the sliders outward.
    Physical,
    /// Eq. 3.136 as printed: `b S''` (no `b' S'` term) and `m_s (gamma w^2 + gamma'') + ...= 0`,
    /// i.e. the centrifugal term pulling the sliders inward.
    Thesis,
}

/// The flywheel: constant inertance, or the VMI flywheel with its sliders.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Flywheel {
    /// Constant inertance `b = J G^2`, kg (eq. 3.56).
    Constant { inertance_kg: f64 },
    /// VMI flywheel `J(gamma) = J_0 + M_s gamma^2` with slider dynamics; `G` converts `J` to `b`.
    Variable { vmi: VmiParams, transmission_rad_per_m: f64, form: VmiForm },
    /// Quasi-static VMI: a measured `b(omega)` table, no slider states (`omega = G |S'|`).
    Table { omega_rad_per_s: Vec<f64>, inertance_kg: Vec<f64>, transmission_rad_per_m: f64 },
}

/// The fitted non-ideal parts of the device (model.md "States and equations").
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DeviceLosses {
    /// Viscous damping `c`, N s/m.
    pub damping_ns_per_m: f64,
    /// Coulomb friction `f = f_m + f_w`, N.
    pub friction_n: f64,
    /// Series stiffness `k_e`, N/m; `None` = rigid.
    pub series_stiffness_n_per_m: Option<f64>,
    /// Backlash half-width `delta`, m of terminal displacement (needs a series stiffness).
    pub backlash_half_m: f64,
}

/// The two-terminal device between wheel and body.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Device {
    pub flywheel: Flywheel,
    /// `None`: the ideal inerter of eq. 3.52 / 3.136.
    pub losses: Option<DeviceLosses>,
}

/// A road input of section 3.6 (Figure 3.13).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum RoadInput {
    /// No road input; the body starts displaced by `body_initial_m` from equilibrium.
    Zero { body_initial_m: f64 },
    /// A half-sine bump `h sin(pi t / d)` for `0 <= t <= d` (the thesis's Figure 3.16 gives no numbers).
    Impulse { height_m: f64, duration_s: f64 },
    /// `a sin(w t)` (eq. 3.142: 0.02 sin(5 pi t)).
    Sine { amplitude_m: f64, angular_frequency_rad_per_s: f64 },
}

impl RoadInput {
    pub fn name(&self) -> &'static str {
        match self {
            RoadInput::Zero { .. } => "zero",
            RoadInput::Impulse { .. } => "impulse",
            RoadInput::Sine { .. } => "sine",
        }
    }

    /// Road displacement and velocity `(x_g, x_g')` at time `t`.
    pub fn road(&self, t: f64) -> (f64, f64) {
        self.road_in_step(t, t)
    }

    /// Road at `t` within the integration step whose midpoint is `t_mid`: at a breakpoint (the
    /// ends of the bump, where `x_g'` jumps) the step sees the one-sided value of its own interval.
    pub fn road_in_step(&self, t: f64, t_mid: f64) -> (f64, f64) {
        match *self {
            RoadInput::Zero { .. } => (0.0, 0.0),
            RoadInput::Impulse { height_m, duration_s } => {
                if (0.0..=duration_s).contains(&t_mid) {
                    let w = std::f64::consts::PI / duration_s;
                    (height_m * (w * t).sin(), height_m * w * (w * t).cos())
                } else {
                    (0.0, 0.0)
                }
            }
            RoadInput::Sine { amplitude_m, angular_frequency_rad_per_s: w } => {
                (amplitude_m * (w * t).sin(), amplitude_m * w * (w * t).cos())
            }
        }
    }

    /// A time span that should be an integer number of steps (input breakpoints, periods).
    fn aligned_span(&self) -> Option<f64> {
        match *self {
            RoadInput::Zero { .. } => None,
            RoadInput::Impulse { duration_s, .. } => Some(duration_s),
            RoadInput::Sine { angular_frequency_rad_per_s: w, .. } => Some(2.0 * std::f64::consts::PI / w),
        }
    }
}

/// Weighted r.m.s. metrics of one response (section 3.5.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// `a_w`, weighted r.m.s. body acceleration, m/s^2 (eq. 3.112).
    pub body_accel_rms_m_per_s2: f64,
    /// `eta_w`, r.m.s. of `k_1 (x_1 - x_g) / ((m_1 + m_2) g)` (eq. 3.117-3.118).
    pub road_handling_rms: f64,
    /// `D_w`, r.m.s. of `x_2 - x_1`, m (eq. 3.122-3.123).
    pub deflection_rms_m: f64,
}

/// Sampled time histories for plots (Figures 3.14, 3.17, 3.20).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Trace {
    pub time_s: Vec<f64>,
    pub body_displacement_m: Vec<f64>,
    pub body_accel_m_per_s2: Vec<f64>,
    pub deflection_m: Vec<f64>,
    /// Inertance `b(t)` the device presented, kg.
    pub inertance_kg: Vec<f64>,
}

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SimOptions {
    /// Integration horizon `T` of the r.m.s. integrals, s.
    pub duration_s: f64,
    /// Largest step allowed, s (the eigenvalue rule may choose a smaller one).
    pub max_step_s: f64,
    /// Use exactly this step instead of the rule (convergence studies).
    pub fixed_step_s: Option<f64>,
    /// Keep a trace sampled at about this interval, s.
    pub trace_interval_s: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions { duration_s: 10.0, max_step_s: 1e-3, fixed_step_s: None, trace_interval_s: None }
    }
}

/// One simulated response.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Response {
    pub metrics: Metrics,
    /// Step used, s.
    pub step_s: f64,
    /// Fastest eigenvalue modulus of the linearisation that set the step, 1/s.
    pub fastest_eigenvalue_per_s: f64,
    pub trace: Option<Trace>,
}

/// Why a quarter-car simulation could not run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SimError {
    #[error("invalid quarter-car parameter {name} = {value}: {why}")]
    Invalid { name: &'static str, value: f64, why: &'static str },
    #[error("backlash needs a finite series stiffness k_e (rigid contact with a dead band is not modelled)")]
    BacklashWithoutStiffness,
    #[error(
        "the response diverged at t = {t_s} s (check the slider spring: without stops a VMI slider runs away when M_s w^2 > 4 k_s)"
    )]
    Diverged { t_s: f64 },
}

// State layout (N = 11): wheel, body, flywheel, slider, and the three r.m.s. integrals.
pub const X1: usize = 0;
pub const V1: usize = 1;
pub const X2: usize = 2;
pub const V2: usize = 3;
pub const Y: usize = 4; // flywheel position (terminal-equivalent), compliant coupling only
pub const W: usize = 5; // flywheel velocity
pub const GAM: usize = 6; // slider radius
pub const GAMD: usize = 7; // slider radial velocity
pub const IA: usize = 8; // integral of a_2^2
pub const IE: usize = 9; // integral of eta^2
pub const ID: usize = 10; // integral of D^2
/// Number of states of the quarter car.
pub const N: usize = 11;

/// The quarter car of eq. 3.52 / 3.136.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QuarterCar {
    pub vehicle: Vehicle,
    pub device: Device,
}

fn smooth_sign(v: f64) -> f64 {
    (v / FRICTION_VELOCITY_M_PER_S).tanh()
}

/// Spring with a dead band: zero for `|q| <= delta`, `|q| - delta` beyond (backlash).
fn dead_zone(q: f64, delta: f64) -> f64 {
    if q > delta {
        q - delta
    } else if q < -delta {
        q + delta
    } else {
        0.0
    }
}

/// Linear interpolation in a sorted table, held constant beyond its ends; returns value and slope.
fn interp(xs: &[f64], ys: &[f64], x: f64) -> (f64, f64) {
    if x <= xs[0] {
        return (ys[0], 0.0);
    }
    let n = xs.len();
    if x >= xs[n - 1] {
        return (ys[n - 1], 0.0);
    }
    let i = xs.partition_point(|&v| v <= x) - 1;
    let slope = (ys[i + 1] - ys[i]) / (xs[i + 1] - xs[i]);
    (ys[i] + slope * (x - xs[i]), slope)
}

impl QuarterCar {
    /// Check every parameter is physical (negated comparisons so that NaN is refused too).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn validate(&self) -> Result<(), SimError> {
        let v = &self.vehicle;
        let positive = [
            ("m_1", v.wheel_mass_kg),
            ("m_2", v.body_mass_kg),
            ("k_1", v.tyre_stiffness_n_per_m),
            ("k_2", v.spring_stiffness_n_per_m),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::Invalid { name, value, why: "must be a positive number" });
            }
        }
        for (name, value) in [("c_1", v.tyre_damping_ns_per_m), ("c_2", v.damper_ns_per_m)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SimError::Invalid { name, value, why: "must be a non-negative number" });
            }
        }
        match &self.device.flywheel {
            Flywheel::Constant { inertance_kg } => {
                if !(inertance_kg.is_finite() && *inertance_kg >= 0.0) {
                    return Err(SimError::Invalid { name: "b", value: *inertance_kg, why: "must be non-negative" });
                }
            }
            Flywheel::Variable { vmi, transmission_rad_per_m, .. } => {
                for (name, value) in
                    [("G", *transmission_rad_per_m), ("M_s", vmi.slider_mass_total_kg), ("k_s", vmi.spring_n_per_m)]
                {
                    if !(value.is_finite() && value > 0.0) {
                        return Err(SimError::Invalid { name, value, why: "must be a positive number" });
                    }
                }
                if !(vmi.j0_kg_m2 >= 0.0 && vmi.slider_damping_ns_per_m >= 0.0) {
                    return Err(SimError::Invalid {
                        name: "J_0 / c_s",
                        value: vmi.j0_kg_m2,
                        why: "must be non-negative",
                    });
                }
                if !(vmi.gamma_min_m < vmi.gamma_max_m)
                    || !(vmi.gamma_min_m..=vmi.gamma_max_m).contains(&vmi.spring_rest_m)
                {
                    return Err(SimError::Invalid {
                        name: "gamma_0",
                        value: vmi.spring_rest_m,
                        why: "needs gamma_min < gamma_max and gamma_0 between them",
                    });
                }
            }
            Flywheel::Table { omega_rad_per_s, inertance_kg, .. } => {
                if omega_rad_per_s.len() < 2
                    || omega_rad_per_s.len() != inertance_kg.len()
                    || omega_rad_per_s.windows(2).any(|w| !(w[0] < w[1]))
                    || inertance_kg.iter().any(|b| !(b.is_finite() && *b >= 0.0))
                {
                    return Err(SimError::Invalid {
                        name: "b(omega)",
                        value: omega_rad_per_s.len() as f64,
                        why: "needs >= 2 bins, increasing omega, non-negative b",
                    });
                }
            }
        }
        if let Some(l) = &self.device.losses {
            if l.backlash_half_m > 0.0 && l.series_stiffness_n_per_m.is_none() {
                return Err(SimError::BacklashWithoutStiffness);
            }
            if let Some(k) = l.series_stiffness_n_per_m
                && !(k.is_finite() && k > 0.0)
            {
                return Err(SimError::Invalid { name: "k_e", value: k, why: "must be a positive number" });
            }
            if !(l.damping_ns_per_m >= 0.0 && l.friction_n >= 0.0 && l.backlash_half_m >= 0.0) {
                return Err(SimError::Invalid {
                    name: "c / f / backlash",
                    value: l.friction_n,
                    why: "must be non-negative",
                });
            }
        }
        Ok(())
    }

    fn compliant(&self) -> Option<(f64, f64)> {
        self.device.losses.and_then(|l| l.series_stiffness_n_per_m.map(|k| (k, l.backlash_half_m)))
    }

    /// Inertance `b`, its rate `b'`, for the current state; and the flywheel speed `omega` inputs.
    fn inertance(&self, x: &[f64; N]) -> (f64, f64) {
        match &self.device.flywheel {
            Flywheel::Constant { inertance_kg } => (*inertance_kg, 0.0),
            Flywheel::Variable { vmi, transmission_rad_per_m: g, .. } => {
                let b = vmi.inertia_kg_m2(x[GAM]) * g * g; // eq. 4.17-4.20
                let bdot = 2.0 * vmi.slider_mass_total_kg * x[GAM] * x[GAMD] * g * g;
                (b, bdot)
            }
            Flywheel::Table { .. } => unreachable!("table inertance depends on speed, handled in rhs"),
        }
    }

    /// Inertance of the initial state (for reporting), kg.
    pub fn rest_inertance_kg(&self) -> f64 {
        match &self.device.flywheel {
            Flywheel::Table { inertance_kg, .. } => inertance_kg[0],
            _ => self.inertance(&self.initial_state(0.0)).0,
        }
    }

    fn initial_state(&self, body_initial_m: f64) -> [f64; N] {
        let mut x = [0.0; N];
        x[X2] = body_initial_m;
        x[Y] = x[X1] - x[X2]; // flywheel where the device's series spring is relaxed (y = S)
        if let Flywheel::Variable { vmi, .. } = &self.device.flywheel {
            x[GAM] = vmi.spring_rest_m;
        }
        x
    }

    /// Time derivative of the state given the road `(x_g, x_g')`.
    pub fn rhs(&self, x: &[f64; N], xg: f64, vg: f64) -> [f64; N] {
        let v = &self.vehicle;
        let (m1, m2) = (v.wheel_mass_kg, v.body_mass_kg);
        let stroke_rate = x[V1] - x[V2]; // S' = x_1' - x_2' (eq. 3.50)
        let tyre = v.tyre_stiffness_n_per_m * (x[X1] - xg) + v.tyre_damping_ns_per_m * (x[V1] - vg);
        let susp = v.spring_stiffness_n_per_m * (x[X1] - x[X2]) + v.damper_ns_per_m * stroke_rate;
        let (c_dev, f_dev) = self.device.losses.map_or((0.0, 0.0), |l| (l.damping_ns_per_m, l.friction_n));
        let physical = !matches!(self.device.flywheel, Flywheel::Variable { form: VmiForm::Thesis, .. });
        let mut dx = [0.0; N];
        dx[X1] = x[V1];
        dx[X2] = x[V2];
        // flywheel speed in terminal units (m/s), used by the slider equation
        let flywheel_rate;
        match self.compliant() {
            None => {
                // Rigid: the inertance couples the masses (eq. 3.53); F = d(b S')/dt + c S' + f sgn S'.
                let (b, bdot) = match &self.device.flywheel {
                    Flywheel::Table { omega_rad_per_s, inertance_kg, transmission_rad_per_m: g } => {
                        // d(b(w) S')/dt = (b + S' db/dS') S''
                        let (b, slope) = interp(omega_rad_per_s, inertance_kg, g * stroke_rate.abs());
                        (b + g * stroke_rate.abs() * slope, 0.0)
                    }
                    _ => self.inertance(x),
                };
                let rate_term = if physical { bdot * stroke_rate } else { 0.0 };
                let loss = c_dev * stroke_rate + f_dev * smooth_sign(stroke_rate);
                let r1 = -tyre - susp - loss - rate_term;
                let r2 = susp + loss + rate_term;
                let det = m1 * m2 + b * (m1 + m2);
                dx[V1] = ((m2 + b) * r1 + b * r2) / det;
                dx[V2] = (b * r1 + (m1 + b) * r2) / det;
                flywheel_rate = stroke_rate;
            }
            Some((k_e, delta)) => {
                // Series stiffness with backlash dead band, losses lumped on the flywheel side.
                let (b, bdot) = match &self.device.flywheel {
                    Flywheel::Table { omega_rad_per_s, inertance_kg, transmission_rad_per_m: g } => {
                        let (b, slope) = interp(omega_rad_per_s, inertance_kg, g * x[W].abs());
                        (b + g * x[W].abs() * slope, 0.0)
                    }
                    _ => self.inertance(x),
                };
                let force = k_e * dead_zone(x[X1] - x[X2] - x[Y], delta);
                dx[V1] = (-tyre - susp - force) / m1;
                dx[V2] = (susp + force) / m2;
                dx[Y] = x[W];
                let rate_term = if physical { bdot * x[W] } else { 0.0 };
                dx[W] = if b > 0.0 { (force - c_dev * x[W] - f_dev * smooth_sign(x[W]) - rate_term) / b } else { 0.0 };
                flywheel_rate = x[W];
            }
        }
        if let Flywheel::Variable { vmi, transmission_rad_per_m: g, form } = &self.device.flywheel {
            let m_s = vmi.slider_mass_total_kg / SLIDER_COUNT;
            let omega = g * flywheel_rate;
            let centrifugal = match form {
                VmiForm::Physical => x[GAM] * omega * omega, // outward (model.md)
                VmiForm::Thesis => -x[GAM] * omega * omega,  // eq. 3.136 as printed
            };
            let mut acc = centrifugal
                - vmi.spring_n_per_m / m_s * (x[GAM] - vmi.spring_rest_m)
                - vmi.slider_damping_ns_per_m / m_s * x[GAMD];
            // hard stops: a slider resting on a stop stays there while pushed into it
            if (x[GAM] <= vmi.gamma_min_m && x[GAMD] <= 0.0 && acc < 0.0)
                || (x[GAM] >= vmi.gamma_max_m && x[GAMD] >= 0.0 && acc > 0.0)
            {
                acc = 0.0;
            }
            dx[GAM] = x[GAMD];
            dx[GAMD] = acc;
        }
        let eta = v.tyre_stiffness_n_per_m * (x[X1] - xg) / ((m1 + m2) * GRAVITY_M_PER_S2); // eq. 3.117
        let defl = x[X2] - x[X1]; // eq. 3.122
        dx[IA] = dx[V2] * dx[V2];
        dx[IE] = eta * eta;
        dx[ID] = defl * defl;
        dx
    }

    /// Inelastic hard stops of the sliders, applied after each step.
    fn project(&self, x: &mut [f64; N]) {
        if let Flywheel::Variable { vmi, .. } = &self.device.flywheel {
            if x[GAM] < vmi.gamma_min_m {
                x[GAM] = vmi.gamma_min_m;
                x[GAMD] = x[GAMD].max(0.0);
            } else if x[GAM] > vmi.gamma_max_m {
                x[GAM] = vmi.gamma_max_m;
                x[GAMD] = x[GAMD].min(0.0);
            }
        }
    }

    /// Event functions whose zero crossings make the right-hand side non-smooth: the slider stops
    /// (kind 0 = outer, 1 = inner; an impact) and the two faces of the backlash gap (kind 2; a kink).
    fn events(&self, x: &[f64; N]) -> [(f64, u8); 4] {
        let mut ev = [(f64::NAN, 0u8); 4];
        if let Flywheel::Variable { vmi, .. } = &self.device.flywheel {
            ev[0] = (x[GAM] - vmi.gamma_max_m, 0);
            ev[1] = (x[GAM] - vmi.gamma_min_m, 1);
        }
        if let Some((_, delta)) = self.compliant()
            && delta > 0.0
        {
            let q = x[X1] - x[X2] - x[Y];
            ev[2] = (q - delta, 2);
            ev[3] = (q + delta, 2);
        }
        ev
    }

    /// One integration step of the full model. A step across a slider stop or a backlash face is
    /// split at the crossing (located by regula falsi), so that RK4 never straddles the kink or the
    /// impact; at a stop the slider's radial velocity is lost (inelastic impact; `J` is continuous,
    /// so the flywheel's angular momentum is kept).
    pub fn step(&self, t: f64, x: &[f64; N], h: f64, road: &impl Fn(f64) -> (f64, f64)) -> [f64; N] {
        self.step_split(t, x, h, road, 6)
    }

    fn step_split(&self, t: f64, x: &[f64; N], h: f64, road: &impl Fn(f64) -> (f64, f64), depth: u32) -> [f64; N] {
        const TINY: f64 = 1e-13; // m: a crossing must start clearly on one side
        let f = |tt: f64, xx: &[f64; N]| {
            let (xg, vg) = road(tt);
            self.rhs(xx, xg, vg)
        };
        let mut next = rk4_step(&f, t, x, h);
        if depth > 0 {
            let (e0, e1) = (self.events(x), self.events(&next));
            let mut first: Option<(f64, usize)> = None;
            for k in 0..4 {
                let (g0, g1) = (e0[k].0, e1[k].0);
                if !(g0.abs() > TINY && g1.is_finite() && (g0 > 0.0) != (g1 > 0.0)) {
                    continue;
                }
                // a slider already beyond its stop (only on the inside after projection) is no event
                if e0[k].1 == 0 && g0 > 0.0 || e0[k].1 == 1 && g0 < 0.0 {
                    continue;
                }
                let (mut lo, mut hi, mut g_lo, mut g_hi) = (0.0, 1.0, g0, g1);
                let mut theta = g_lo / (g_lo - g_hi);
                for _ in 0..8 {
                    let g = self.events(&rk4_step(&f, t, x, theta * h))[k].0;
                    if g.abs() < TINY {
                        break;
                    }
                    if (g > 0.0) == (g_hi > 0.0) {
                        hi = theta;
                        g_hi = g;
                    } else {
                        lo = theta;
                        g_lo = g;
                    }
                    theta = lo + g_lo * (hi - lo) / (g_lo - g_hi);
                }
                if first.is_none_or(|(th, _)| theta < th) {
                    first = Some((theta, k));
                }
            }
            if let Some((theta, k)) = first {
                let mut mid = rk4_step(&f, t, x, theta * h);
                if let (Flywheel::Variable { vmi, .. }, 0 | 1) = (&self.device.flywheel, k) {
                    mid[GAM] = if k == 0 { vmi.gamma_max_m } else { vmi.gamma_min_m };
                    mid[GAMD] = 0.0;
                }
                return self.step_split(t + theta * h, &mid, (1.0 - theta) * h, road, depth - 1);
            }
        }
        self.project(&mut next);
        next
    }

    /// Fastest eigenvalue modulus over the reference states the response can visit:
    /// rest, sliders on either stop, backlash closed, flywheel at rest (steepest friction).
    pub fn fastest_eigenvalue(&self) -> f64 {
        let f = |_t: f64, xx: &[f64; N]| self.rhs(xx, 0.0, 0.0);
        let mut refs = vec![self.initial_state(0.0)];
        if let Flywheel::Variable { vmi, .. } = &self.device.flywheel {
            for g in [vmi.gamma_min_m, vmi.gamma_max_m] {
                let mut x = self.initial_state(0.0);
                x[GAM] = 0.5 * (g + vmi.spring_rest_m) + 0.5 * (g - vmi.spring_rest_m) * 0.99;
                refs.push(x);
            }
        }
        if let Some((_, delta)) = self.compliant() {
            for r in refs.clone() {
                let mut x = r;
                x[X1] = 2.0 * delta + 1e-4; // gap closed, in contact
                refs.push(x);
            }
        }
        refs.iter().map(|x| fastest_eigenvalue(&f, 0.0, x)).fold(0.0, f64::max)
    }

    /// Simulate the response to one road input over `opts.duration_s` and return its metrics.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(d > 0)` refuses NaN too
    pub fn simulate(&self, input: &RoadInput, opts: &SimOptions) -> Result<Response, SimError> {
        self.validate()?;
        if !(opts.duration_s > 0.0) {
            return Err(SimError::Invalid { name: "duration", value: opts.duration_s, why: "must be positive" });
        }
        let mut lambda = self.fastest_eigenvalue();
        let span = input.aligned_span().unwrap_or(opts.duration_s).min(opts.duration_s);
        loop {
            let h = opts.fixed_step_s.unwrap_or_else(|| step_for(lambda, opts.max_step_s, span));
            let (response, fastest_speed) = self.run(input, opts, h, lambda)?;
            // A VMI slider's free motion has the rate |omega| (centrifugal term gamma omega^2), which
            // the linearisation at rest cannot see: if the run reached speeds beyond the rate the
            // step was chosen for, choose again from that speed and rerun.
            if opts.fixed_step_s.is_some() || fastest_speed * h <= 2.0 * LAMBDA_H || fastest_speed <= lambda {
                return Ok(response);
            }
            lambda = fastest_speed;
        }
    }

    /// One run at step `h`; returns the response and the largest flywheel speed |omega| met (VMI), 1/s.
    fn run(&self, input: &RoadInput, opts: &SimOptions, h: f64, lambda: f64) -> Result<(Response, f64), SimError> {
        let mut fastest_speed: f64 = 0.0;
        let steps = (opts.duration_s / h).round() as usize;
        let horizon = steps as f64 * h;
        let body0 = match input {
            RoadInput::Zero { body_initial_m } => *body_initial_m,
            _ => 0.0,
        };
        let mut x = self.initial_state(body0);
        let road = |t: f64| input.road(t);
        let every = opts.trace_interval_s.map(|dt| ((dt / h).round() as usize).max(1));
        let mut trace = every.map(|_| Trace::default());
        for i in 0..=steps {
            let t = i as f64 * h;
            if let (Some(tr), Some(e)) = (trace.as_mut(), every)
                && i % e == 0
            {
                let (xg, vg) = road(t);
                let d = self.rhs(&x, xg, vg);
                tr.time_s.push(t);
                tr.body_displacement_m.push(x[X2]);
                tr.body_accel_m_per_s2.push(d[V2]);
                tr.deflection_m.push(x[X2] - x[X1]);
                tr.inertance_kg.push(match &self.device.flywheel {
                    Flywheel::Table { omega_rad_per_s, inertance_kg, transmission_rad_per_m: g } => {
                        let rate = if self.compliant().is_some() { x[W] } else { x[V1] - x[V2] };
                        interp(omega_rad_per_s, inertance_kg, g * rate.abs()).0
                    }
                    _ => self.inertance(&x).0,
                });
            }
            if i == steps {
                break;
            }
            let t_mid = t + 0.5 * h;
            x = self.step(t, &x, h, &|tt| input.road_in_step(tt, t_mid));
            if !x.iter().all(|v| v.is_finite()) || x[X2].abs() > 1e3 {
                return Err(SimError::Diverged { t_s: t });
            }
            if let Flywheel::Variable { transmission_rad_per_m: g, .. } = &self.device.flywheel {
                let rate = if self.compliant().is_some() { x[W] } else { x[V1] - x[V2] };
                fastest_speed = fastest_speed.max((g * rate).abs());
            }
        }
        let metrics = Metrics {
            body_accel_rms_m_per_s2: (x[IA] / horizon).sqrt(),
            road_handling_rms: (x[IE] / horizon).sqrt(),
            deflection_rms_m: (x[ID] / horizon).sqrt(),
        };
        Ok((Response { metrics, step_s: h, fastest_eigenvalue_per_s: lambda, trace }, fastest_speed))
    }
}

/// Combine one metric over several inputs: `J = (1/n sum m_i^2)^(1/2)` (eq. 3.114-3.126).
pub fn combine(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn cmi(b: f64) -> QuarterCar {
        QuarterCar {
            vehicle: Vehicle::default(),
            device: Device { flywheel: Flywheel::Constant { inertance_kg: b }, losses: None },
        }
    }

    #[test]
    fn combined_metric_matches_the_thesis_example() {
        // eq. 3.116: a_w = 1, 2, 3, 4 -> J_1 = 2.74
        assert!((combine(&[1.0, 2.0, 3.0, 4.0]) - 2.7386).abs() < 1e-4);
    }

    #[test]
    fn without_inerter_and_damping_the_energy_is_conserved() {
        // b = 0, c_1 = c_2 = 0: total energy of the free response stays constant.
        let mut car = cmi(0.0);
        car.vehicle.tyre_damping_ns_per_m = 0.0;
        car.vehicle.damper_ns_per_m = 0.0;
        let v = car.vehicle;
        let energy = |x: &[f64; N]| {
            0.5 * v.wheel_mass_kg * x[V1].powi(2)
                + 0.5 * v.body_mass_kg * x[V2].powi(2)
                + 0.5 * v.tyre_stiffness_n_per_m * x[X1].powi(2)
                + 0.5 * v.spring_stiffness_n_per_m * (x[X1] - x[X2]).powi(2)
        };
        let mut x = car.initial_state(0.03);
        let e0 = energy(&x);
        let h = 2.5e-4; // lambda h = 0.02 on the 77 rad/s wheel mode: RK4's dissipation ~ (lambda h)^6 / 144 per step
        for i in 0..20_000 {
            x = car.step(i as f64 * h, &x, h, &|_| (0.0, 0.0));
        }
        assert!((energy(&x) - e0).abs() / e0 < 1e-6, "{} vs {}", energy(&x), e0);
    }

    #[test]
    fn physical_vmi_conserves_energy_without_losses() {
        // d(b S')/dt with outward centrifugal force is the Lagrangian form: the sum of body, wheel,
        // spring, flywheel (1/2 J w^2), slider (1/2 M_s gamma'^2) and slider-spring energies is constant.
        let g = 962.1;
        let vmi = VmiParams {
            j0_kg_m2: 2.35e-4,
            slider_mass_total_kg: 0.56,
            spring_n_per_m: 3000.0,
            spring_rest_m: 0.03,
            slider_damping_ns_per_m: 0.0,
            gamma_min_m: 0.0,
            gamma_max_m: 1.0,
        };
        let mut car = QuarterCar {
            vehicle: Vehicle::default(),
            device: Device {
                flywheel: Flywheel::Variable { vmi: vmi.clone(), transmission_rad_per_m: g, form: VmiForm::Physical },
                losses: None,
            },
        };
        car.vehicle.tyre_damping_ns_per_m = 0.0;
        car.vehicle.damper_ns_per_m = 0.0;
        let v = car.vehicle;
        let energy = |x: &[f64; N]| {
            let omega = g * (x[V1] - x[V2]);
            0.5 * v.wheel_mass_kg * x[V1].powi(2)
                + 0.5 * v.body_mass_kg * x[V2].powi(2)
                + 0.5 * v.tyre_stiffness_n_per_m * x[X1].powi(2)
                + 0.5 * v.spring_stiffness_n_per_m * (x[X1] - x[X2]).powi(2)
                + 0.5 * vmi.inertia_kg_m2(x[GAM]) * omega * omega
                + 0.5 * vmi.slider_mass_total_kg * x[GAMD].powi(2)
                + 0.5 * SLIDER_COUNT * vmi.spring_n_per_m * (x[GAM] - vmi.spring_rest_m).powi(2)
        };
        let mut x = car.initial_state(0.03);
        let e0 = energy(&x);
        let mut gmax: f64 = 0.0;
        let h = 2e-5;
        for i in 0..50_000 {
            x = car.step(i as f64 * h, &x, h, &|_| (0.0, 0.0));
            gmax = gmax.max((x[GAM] - 0.03).abs());
        }
        assert!(gmax > 1e-3, "sliders must actually move: {gmax}");
        assert!((energy(&x) - e0).abs() / e0 < 1e-5, "{} vs {}", energy(&x), e0);
    }

    #[test]
    fn compliant_device_with_stiff_spring_approaches_the_rigid_inerter() {
        let rigid = cmi(365.0);
        let mut soft = cmi(365.0);
        soft.device.losses = Some(DeviceLosses {
            damping_ns_per_m: 0.0,
            friction_n: 0.0,
            series_stiffness_n_per_m: Some(1e8),
            backlash_half_m: 0.0,
        });
        let input = RoadInput::Sine { amplitude_m: 0.02, angular_frequency_rad_per_s: 5.0 * std::f64::consts::PI };
        let opts = SimOptions { duration_s: 2.0, ..Default::default() };
        let a = rigid.simulate(&input, &opts).unwrap().metrics;
        let b = soft.simulate(&input, &opts).unwrap().metrics;
        assert!(
            (a.body_accel_rms_m_per_s2 - b.body_accel_rms_m_per_s2).abs() / a.body_accel_rms_m_per_s2 < 2e-3,
            "{a:?} {b:?}"
        );
        assert!((a.deflection_rms_m - b.deflection_rms_m).abs() / a.deflection_rms_m < 2e-3);
    }

    #[test]
    fn sine_response_matches_the_frequency_response() {
        // Linear CMI, c_1 = 0: the stationary body-acceleration amplitude is |X_2/X_g (jw)| w^2 a;
        // the r.m.s. of the stationary part is that over sqrt 2. X_2/X_g from eq. 3.57 by hand:
        // X_2/X_g = k_1 P / ((m_1 s^2 + P + k_1)(m_2 s^2 + P) - P^2), P = b s^2 + c_2 s + k_2.
        use nalgebra::Complex;
        let b = 365.0;
        let mut car = cmi(b);
        car.vehicle.tyre_damping_ns_per_m = 0.0;
        let v = car.vehicle;
        let w = 5.0 * std::f64::consts::PI;
        let s = Complex::new(0.0, w);
        let p = s * s * b + s * v.damper_ns_per_m + v.spring_stiffness_n_per_m;
        let delta = (s * s * v.wheel_mass_kg + p + v.tyre_stiffness_n_per_m) * (s * s * v.body_mass_kg + p) - p * p;
        let gain = (p * v.tyre_stiffness_n_per_m / delta).norm();
        let expected_rms = gain * 0.02 * w * w / 2f64.sqrt();
        // r.m.s. over [10 s, 20 s] (transient gone) from the two horizons' integrals
        let input = RoadInput::Sine { amplitude_m: 0.02, angular_frequency_rad_per_s: w };
        let r10 = car.simulate(&input, &SimOptions { duration_s: 10.0, ..Default::default() }).unwrap().metrics;
        let r20 = car.simulate(&input, &SimOptions { duration_s: 20.0, ..Default::default() }).unwrap().metrics;
        let tail =
            ((r20.body_accel_rms_m_per_s2.powi(2) * 20.0 - r10.body_accel_rms_m_per_s2.powi(2) * 10.0) / 10.0).sqrt();
        assert!((tail - expected_rms).abs() / expected_rms < 1e-4, "{tail} vs {expected_rms}");
    }
}
