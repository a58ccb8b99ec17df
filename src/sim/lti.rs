//! The linear CMI quarter car as a state-space system driven by white road velocity: H2 norms from
//! the Lyapunov equation, the thesis's closed forms (eq. 3.69, 3.90, 3.106) and their corrections.
//!
//! Checked against the Lyapunov solution (tests below): eq. 3.69 holds with `a_6 = 4 alpha w_2 + 4 w_2`
//! (printed `4 alpha w_2 + alpha w_2^4`) and denominator `zeta (a_6 beta + a_7)`; eq. 3.90-3.91 hold
//! as printed; eq. 3.106 is wrong (correct: `(1 + alpha)/(4 zeta w_2)` under the root). Eq. 3.86
//! (64.84) is reproduced with the corrected `a_6`; eq. 3.102's 0.0487 is the square of the optimal
//! `||H_2||` = 0.2206. In the transfer functions, eq. 3.67's denominator `2 zeta w_2^2` must read
//! `2 zeta w_2 s`, and eq. 3.88's trailing `- 1` must read `- 1/s` (else `H_2` is not strictly proper).

use super::quarter_car::Vehicle;
use nalgebra::{DMatrix, DVector, Matrix4, Vector4};

/// Linear CMI quarter car `z' = A z + B u`, `y = C z + D u`, with `z = [x_1 - x_g, x_2 - x_1, x_1', x_2']`,
/// input the road velocity `u = x_g'`, outputs `[x_2'', x_1 - x_g, x_2 - x_1]` (eq. 3.52).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: Matrix4<f64>,
    pub b: Vector4<f64>,
    /// Rows: body acceleration, tyre deflection, suspension deflection.
    pub c: [Vector4<f64>; 3],
    pub d: [f64; 3],
}

/// Names of the three outputs, in the order of `StateSpace::c`.
pub const OUTPUTS: [&str; 3] = ["body acceleration (H1)", "tyre deflection (H2)", "suspension deflection (H3)"];

/// Build the state space of eq. 3.52 with constant inertance `b`.
pub fn cmi_state_space(v: &Vehicle, inertance_kg: f64) -> StateSpace {
    let (m1, m2, k1, k2, c1, c2, b) = (
        v.wheel_mass_kg,
        v.body_mass_kg,
        v.tyre_stiffness_n_per_m,
        v.spring_stiffness_n_per_m,
        v.tyre_damping_ns_per_m,
        v.damper_ns_per_m,
        inertance_kg,
    );
    // M [a1 a2]^T = r, M = [[m1+b, -b], [-b, m2+b]] (eq. 3.53)
    let det = m1 * m2 + b * (m1 + m2);
    let minv = [[(m2 + b) / det, b / det], [b / det, (m1 + b) / det]];
    // force rows as functions of (z1, z2, v1, v2, u)
    let r1 = [-k1, k2, -c1 - c2, c2, c1];
    let r2 = [0.0, -k2, c2, -c2, 0.0];
    let acc = |row: usize| -> [f64; 5] {
        let mut out = [0.0; 5];
        for (j, o) in out.iter_mut().enumerate() {
            *o = minv[row][0] * r1[j] + minv[row][1] * r2[j];
        }
        out
    };
    let (a1, a2) = (acc(0), acc(1));
    let a = Matrix4::new(
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, -1.0, 1.0, //
        a1[0], a1[1], a1[2], a1[3], //
        a2[0], a2[1], a2[2], a2[3],
    );
    let bvec = Vector4::new(-1.0, 0.0, a1[4], a2[4]);
    let c =
        [Vector4::new(a2[0], a2[1], a2[2], a2[3]), Vector4::new(1.0, 0.0, 0.0, 0.0), Vector4::new(0.0, 1.0, 0.0, 0.0)];
    StateSpace { a, b: bvec, c, d: [a2[4], 0.0, 0.0] }
}

/// Solve `A P + P A^T + Q = 0` by vectorisation: `(I (x) A + A (x) I) vec P = -vec Q`.
/// For the 4-state quarter car this is a 16x16 LU solve, exact to rounding (A must be Hurwitz).
pub fn lyapunov(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let k = eye.kronecker(a) + a.kronecker(&eye);
    let rhs = -DVector::from_column_slice(q.as_slice());
    let x = k.lu().solve(&rhs)?;
    let p = DMatrix::from_column_slice(n, n, x.as_slice());
    Some((&p + p.transpose()) * 0.5)
}

/// Solve the discrete Lyapunov equation `P = F P F^T + Q` the same way: `(I - F (x) F) vec P = vec Q`.
pub fn discrete_lyapunov(f: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = f.nrows();
    let k = DMatrix::<f64>::identity(n * n, n * n) - f.kronecker(f);
    let x = k.lu().solve(&DVector::from_column_slice(q.as_slice()))?;
    let p = DMatrix::from_column_slice(n, n, x.as_slice());
    Some((&p + p.transpose()) * 0.5)
}

impl StateSpace {
    /// Stationary state covariance for unit-intensity white road velocity, `A P + P A^T + B B^T = 0`.
    pub fn covariance(&self) -> Option<DMatrix<f64>> {
        let a = DMatrix::from_column_slice(4, 4, self.a.as_slice());
        let b = DMatrix::from_column_slice(4, 1, self.b.as_slice());
        lyapunov(&a, &(&b * b.transpose()))
    }

    /// `||H_i||_2` of the three outputs: `(C P C^T)^(1/2)`, infinite when the output has a
    /// direct feed-through of the white input (body acceleration with `c_1 b != 0`).
    pub fn h2_norms(&self) -> Option<[f64; 3]> {
        let p = self.covariance()?;
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            if self.d[i].abs() > 1e-12 {
                *o = f64::INFINITY;
                continue;
            }
            let c = DVector::from_column_slice(self.c[i].as_slice());
            *o = (c.transpose() * &p * &c)[(0, 0)].sqrt();
        }
        Some(out)
    }
}

/// The dimensionless groups of eq. 3.59.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Groups {
    pub omega1: f64,
    pub omega2: f64,
    pub zeta: f64,
    pub alpha: f64,
    pub beta: f64,
}

impl Groups {
    /// eq. 3.59 (the closed forms assume `c_1 = 0`, eq. 3.54).
    pub fn of(v: &Vehicle, inertance_kg: f64) -> Groups {
        Groups {
            omega1: (v.tyre_stiffness_n_per_m / v.wheel_mass_kg).sqrt(),
            omega2: (v.spring_stiffness_n_per_m / v.body_mass_kg).sqrt(),
            zeta: v.damper_ns_per_m / (2.0 * (v.spring_stiffness_n_per_m * v.body_mass_kg).sqrt()),
            alpha: v.wheel_mass_kg / v.body_mass_kg,
            beta: inertance_kg / v.body_mass_kg,
        }
    }

    /// Coefficients `a_1..a_7` of eq. 3.70; `corrected` replaces the printed
    /// `a_6 = 4 alpha w_2 + alpha w_2^4` (dimensionally inconsistent) by `4 alpha w_2 + 4 w_2`.
    pub fn a_coefficients(&self, corrected: bool) -> [f64; 7] {
        let Groups { omega1: w1, omega2: w2, alpha: al, .. } = *self;
        let a1 = al * w1 * w1 * w2;
        let a2 = w1.powi(4) * al * al;
        let a3 = al * al * w1.powi(4) - 2.0 * al * al * w1 * w1 * w2 * w2 - 2.0 * al * w1 * w1 * w2 * w2;
        let a4 = al * al * w2.powi(4) - 2.0 * al * al * w1 * w1 * w2 * w2 + 2.0 * al * w2.powi(4) + w2.powi(4);
        let a5 = al * al * w2.powi(4) + al * w2.powi(4);
        let a6 = if corrected { 4.0 * al * w2 + 4.0 * w2 } else { 4.0 * al * w2 + al * w2.powi(4) };
        let a7 = 4.0 * al * w2;
        [a1, a2, a3, a4, a5, a6, a7]
    }

    /// `||H_1||_2` by eq. 3.69 with the coefficients of eq. 3.70 (printed or corrected `a_6`),
    /// reading the printed denominator `zeta (a_6 beta) + a_7` as `zeta (a_6 beta + a_7)` (eq. 3.72, 3.74).
    pub fn h1_norm_closed_form(&self, corrected: bool) -> f64 {
        let [a1, a2, a3, a4, a5, a6, a7] = self.a_coefficients(corrected);
        let b = self.beta;
        (a1 * self.zeta + (a2 * b.powi(3) + a3 * b * b + a4 * b + a5) / (self.zeta * (a6 * b + a7))).sqrt()
    }

    /// Coefficients `b_1..b_4` of eq. 3.91 (as printed; verified correct).
    pub fn b_coefficients(&self) -> [f64; 4] {
        let Groups { omega1: w1, omega2: w2, alpha: al, .. } = *self;
        let b1 = (al * al * w2 + 2.0 * al * w2 + w2) / (al * w1 * w1);
        let b2 = (1.0 + al) / (4.0 * w2);
        let b3 =
            (2.0 * al * al * w1 * w1 + al * w1 * w1 - 2.0 * al * al * w2 * w2 - 4.0 * al * w2 * w2 - 2.0 * w2 * w2)
                / (4.0 * al * w1 * w1 * w2);
        let b4 = (al.powi(3) * w1.powi(4) - 2.0 * al.powi(3) * w1 * w1 * w2 * w2 - 2.0 * al * al * w1 * w1 * w2 * w2
            + al.powi(3) * w2.powi(4)
            + 3.0 * al * al * w2.powi(4)
            + 3.0 * al * w2.powi(4)
            + w2.powi(4))
            / (4.0 * al * al * w1.powi(4) * w2);
        [b1, b2, b3, b4]
    }

    /// `||H_2||_2` by eq. 3.90-3.91.
    pub fn h2_norm_closed_form(&self) -> f64 {
        let [b1, b2, b3, b4] = self.b_coefficients();
        let b = self.beta;
        (b1 * self.zeta + (b2 * b * b + b3 * b + b4) / self.zeta).sqrt()
    }

    /// `||H_3||_2` by eq. 3.106 as printed, `(alpha w_1^2 / (4 zeta w_2))^(1/2)` (wrong: its square
    /// has units 1/s, while `||H_3||^2` of a deflection per road velocity has units of s).
    pub fn h3_norm_printed(&self) -> f64 {
        (self.alpha * self.omega1 * self.omega1 / (4.0 * self.zeta * self.omega2)).sqrt()
    }

    /// `||H_3||_2 = ((1 + alpha) / (4 zeta w_2))^(1/2)`: eq. 3.106 corrected, derived from eq. 3.104
    /// with the fourth-order integral table (independent of `beta` and `w_1`, as the thesis says).
    pub fn h3_norm_corrected(&self) -> f64 {
        ((1.0 + self.alpha) / (4.0 * self.zeta * self.omega2)).sqrt()
    }

    /// Optimal `zeta` for ride comfort (eq. 3.72), with the corrected `a_6`.
    pub fn zeta_opt1(&self) -> f64 {
        let [a1, a2, a3, a4, a5, a6, a7] = self.a_coefficients(true);
        let b = self.beta;
        ((a2 * b.powi(3) + a3 * b * b + a4 * b + a5) / (a1 * a7 + a1 * a6 * b)).sqrt()
    }

    /// Optimal `beta` for ride comfort: the positive real root of the cubic eq. 3.75 (corrected `a_6`).
    pub fn beta_opt1(&self) -> Option<f64> {
        let [_, a2, a3, a4, a5, a6, a7] = self.a_coefficients(true);
        // 2 a2 a6 b^3 + (3 a2 a7 + a3 a6) b^2 + 2 a3 a7 b + a4 a7 - a5 a6 = 0
        let c = [2.0 * a2 * a6, 3.0 * a2 * a7 + a3 * a6, 2.0 * a3 * a7, a4 * a7 - a5 * a6];
        let p = nalgebra::Matrix3::new(-c[1] / c[0], -c[2] / c[0], -c[3] / c[0], 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        p.complex_eigenvalues()
            .iter()
            .filter(|r| r.im.abs() < 1e-9 * r.re.abs().max(1.0) && r.re > 0.0)
            .map(|r| r.re)
            .reduce(f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thesis_vehicle(c1: f64, b: f64) -> (Vehicle, f64) {
        (Vehicle { tyre_damping_ns_per_m: c1, ..Vehicle::default() }, b)
    }

    #[test]
    fn lyapunov_solution_satisfies_the_equation() {
        let (v, b) = thesis_vehicle(0.0, 365.0);
        let ss = cmi_state_space(&v, b);
        let p = ss.covariance().unwrap();
        let a = DMatrix::from_column_slice(4, 4, ss.a.as_slice());
        let bb = DMatrix::from_column_slice(4, 1, ss.b.as_slice());
        let res = &a * &p + &p * a.transpose() + &bb * bb.transpose();
        assert!(res.amax() < 1e-9 * p.amax() * a.amax(), "residual {}", res.amax());
    }

    #[test]
    fn one_dof_h2_norm_matches_the_textbook_value() {
        // m_1 -> tiny, k_1 -> huge: the body sits on spring k_2 and damper c_2 over the road.
        // Relative displacement z of a base-excited oscillator per base velocity: ||H||^2 = 1/(4 zeta w).
        let v = Vehicle {
            wheel_mass_kg: 1e-3,
            tyre_stiffness_n_per_m: 1e12,
            tyre_damping_ns_per_m: 0.0,
            ..Vehicle::default()
        };
        let g = Groups::of(&v, 0.0);
        let n = cmi_state_space(&v, 0.0).h2_norms().unwrap();
        let expected = (1.0 / (4.0 * g.zeta * g.omega2)).sqrt();
        assert!((n[2] - expected).abs() / expected < 1e-4, "{} vs {expected}", n[2]);
    }

    #[test]
    fn closed_forms_against_lyapunov() {
        for (m2, b) in [(250.0, 0.0), (300.0, 365.0), (300.0, 679.5), (350.0, 120.0), (300.0, 30.0)] {
            let v = Vehicle { body_mass_kg: m2, tyre_damping_ns_per_m: 0.0, ..Vehicle::default() };
            let g = Groups::of(&v, b);
            let n = cmi_state_space(&v, b).h2_norms().unwrap();
            let rel = |x: f64, y: f64| (x - y).abs() / y;
            assert!(
                rel(g.h1_norm_closed_form(true), n[0]) < 1e-9,
                "H1 m2={m2} b={b}: {} vs {}",
                g.h1_norm_closed_form(true),
                n[0]
            );
            assert!(
                rel(g.h2_norm_closed_form(), n[1]) < 1e-9,
                "H2 m2={m2} b={b}: {} vs {}",
                g.h2_norm_closed_form(),
                n[1]
            );
            assert!(rel(g.h3_norm_corrected(), n[2]) < 1e-9, "H3 m2={m2} b={b}");
            // the printed forms are wrong: a_6 of eq. 3.70 and eq. 3.106
            // (with b = 0 the wrong a_6 is multiplied by beta = 0 and does not show)
            if b > 0.0 {
                assert!(rel(g.h1_norm_closed_form(false), n[0]) > 0.05, "printed eq. 3.70 unexpectedly right at b={b}");
            }
            assert!(rel(g.h3_norm_printed(), n[2]) > 1.0, "printed eq. 3.106 unexpectedly right");
        }
    }

    #[test]
    fn tyre_damping_makes_the_acceleration_norm_infinite_with_an_inerter() {
        let v = Vehicle::default(); // c_1 = 1000
        assert!(cmi_state_space(&v, 365.0).h2_norms().unwrap()[0].is_infinite());
        assert!(cmi_state_space(&v, 0.0).h2_norms().unwrap()[0].is_finite());
    }

    #[test]
    fn optimum_of_eq_3_86_needs_the_corrected_a6_and_eq_3_102_is_a_squared_norm() {
        // eq. 3.82: m1 = 30, m2 = 300, k1 = 1e5, k2 = 8e4 (c1 = 0 as in eq. 3.54)
        let v = Vehicle { tyre_damping_ns_per_m: 0.0, ..Vehicle::default() };
        let g0 = Groups::of(&v, 0.0);
        let beta = g0.beta_opt1().unwrap(); // eq. 3.75-3.85
        let g = Groups { beta, ..g0 };
        let g = Groups { zeta: g.zeta_opt1(), ..g }; // eq. 3.72
        // eq. 3.86 prints 64.84: reproduced with a_6 = 4 alpha w2 + 4 w2, not with the printed a_6
        assert!((g.h1_norm_closed_form(true) - 64.84).abs() < 0.005, "{}", g.h1_norm_closed_form(true));
        assert!((g.h1_norm_closed_form(false) - 64.84).abs() > 10.0);
        // ... and it is the true optimum: Lyapunov at (zeta_op1, beta_op1) and a grid search agree
        let c2 = 2.0 * g.zeta * (v.spring_stiffness_n_per_m * v.body_mass_kg).sqrt();
        let at_opt =
            cmi_state_space(&Vehicle { damper_ns_per_m: c2, ..v }, beta * v.body_mass_kg).h2_norms().unwrap()[0];
        assert!((at_opt - g.h1_norm_closed_form(true)).abs() < 1e-9 * at_opt);
        let grid_min = (1..200)
            .flat_map(|i| (0..200).map(move |j| (i as f64 * 0.01, j as f64 * 0.01)))
            .map(|(zeta, beta)| Groups { zeta, beta, ..g0 }.h1_norm_closed_form(true))
            .fold(f64::INFINITY, f64::min);
        assert!(grid_min >= at_opt * (1.0 - 1e-9) && grid_min < at_opt * 1.001, "{grid_min} vs {at_opt}");
        // eq. 3.93, 3.99, 3.100: optimal ||H2|| = 0.2206; eq. 3.102 prints 0.0487 = 0.2206^2
        let [b1, b2, b3, b4] = g0.b_coefficients();
        assert!(b3 < 0.0);
        let beta2 = -b3 / (2.0 * b2);
        let g2 = Groups { beta: beta2, ..g0 };
        let zeta2 = ((b2 * beta2 * beta2 + b3 * beta2 + b4) / b1).sqrt();
        let opt2 = Groups { zeta: zeta2, ..g2 }.h2_norm_closed_form();
        assert!((opt2 - ((4.0 * b1 * b2 * b4 - b1 * b3 * b3) / b2).powf(0.25)).abs() < 1e-12);
        assert!((opt2 - 0.2206).abs() < 5e-5, "{opt2}");
        assert!((opt2 * opt2 - 0.0487).abs() < 5e-5, "{}", opt2 * opt2);
    }
}
