//! Fixed-step classical Runge-Kutta (RK4) integration of small ODE systems, and the step-size rule
//! argued from the fastest eigenvalue of the linearised system.

use nalgebra::DMatrix;

/// One classical fourth-order Runge-Kutta step of `dx/dt = f(t, x)` from `(t, x)` over `h`.
pub fn rk4_step<const N: usize>(f: &impl Fn(f64, &[f64; N]) -> [f64; N], t: f64, x: &[f64; N], h: f64) -> [f64; N] {
    let k1 = f(t, x);
    let k2 = f(t + 0.5 * h, &axpy(x, 0.5 * h, &k1));
    let k3 = f(t + 0.5 * h, &axpy(x, 0.5 * h, &k2));
    let k4 = f(t + h, &axpy(x, h, &k3));
    let mut out = *x;
    for i in 0..N {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

fn axpy<const N: usize>(x: &[f64; N], a: f64, k: &[f64; N]) -> [f64; N] {
    let mut out = *x;
    for i in 0..N {
        out[i] += a * k[i];
    }
    out
}

/// Largest modulus of the eigenvalues of the Jacobian of `f` at `(t, x)`, by central differences.
/// States whose derivative is identically zero (unused slots) contribute zero eigenvalues.
pub fn fastest_eigenvalue<const N: usize>(f: &impl Fn(f64, &[f64; N]) -> [f64; N], t: f64, x: &[f64; N]) -> f64 {
    let mut jac = DMatrix::<f64>::zeros(N, N);
    for j in 0..N {
        let dx = 1e-7 * x[j].abs().max(1e-4);
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += dx;
        xm[j] -= dx;
        let fp = f(t, &xp);
        let fm = f(t, &xm);
        for i in 0..N {
            jac[(i, j)] = (fp[i] - fm[i]) / (2.0 * dx);
        }
    }
    jac.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max)
}

/// Product `|lambda|_max h` the step rule aims at.
///
/// RK4 is stable for `|lambda h|` up to about 2.8 on both axes; its error per step on a mode
/// `e^{lambda t}` is `(lambda h)^5 / 120`, i.e. 2.6e-9 of the mode's amplitude at `lambda h = 0.05`,
/// so that over the ~`1/(zeta |lambda| h)` steps in which the fastest mode lives the accumulated
/// error stays below 1e-6 relative; the slower modes that carry the metrics are integrated even
/// more accurately. The convergence test of the quarter car checks this choice by halving it.
pub const LAMBDA_H: f64 = 0.05;

/// The step `h = LAMBDA_H / |lambda|_max`, capped at `h_max`, shrunk so that `span` is an integer
/// number of steps (so that input breakpoints such as the end of a road pulse fall on a step).
pub fn step_for(lambda_max: f64, h_max: f64, span: f64) -> f64 {
    let h = if lambda_max > 0.0 { (LAMBDA_H / lambda_max).min(h_max) } else { h_max };
    let n = (span / h).ceil().max(1.0);
    span / n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_is_fourth_order_on_a_damped_oscillator() {
        // x'' + 2 zeta w x' + w^2 x = 0, x(0)=1, x'(0)=0: exact solution known.
        let (w, z) = (10.0_f64, 0.1_f64);
        let f = |_t: f64, x: &[f64; 2]| [x[1], -2.0 * z * w * x[1] - w * w * x[0]];
        let wd = w * (1.0 - z * z).sqrt();
        let exact = |t: f64| (-z * w * t).exp() * ((wd * t).cos() + z * w / wd * (wd * t).sin());
        let err = |h: f64| {
            let n = (1.0 / h).round() as usize;
            let mut x = [1.0, 0.0];
            for i in 0..n {
                x = rk4_step(&f, i as f64 * h, &x, h);
            }
            (x[0] - exact(1.0)).abs()
        };
        let (e1, e2) = (err(0.01), err(0.005));
        let order = (e1 / e2).log2();
        assert!((order - 4.0).abs() < 0.3, "observed order {order} (errors {e1:e} {e2:e})");
    }

    #[test]
    fn fastest_eigenvalue_of_an_oscillator_is_its_natural_frequency() {
        let f = |_t: f64, x: &[f64; 3]| [x[1], -400.0 * x[0] - 4.0 * x[1], 0.0];
        let l = fastest_eigenvalue(&f, 0.0, &[0.0; 3]);
        assert!((l - 20.0).abs() < 1e-4, "{l}");
    }

    #[test]
    fn step_divides_the_span() {
        let h = step_for(100.0, 1e-3, 0.05);
        assert!(h <= 5e-4 + 1e-15);
        let n = 0.05 / h;
        assert!((n - n.round()).abs() < 1e-9);
    }
}
