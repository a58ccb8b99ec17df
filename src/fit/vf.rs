//! VF takes (VMI flywheel, sliders free): the inertance as a function of flywheel speed,
//! `b(omega)`, by linear least squares on the harmonics, and its effective mean `b_kg`.
//!
//! Used where the output-error fit does not run (`--rigid-only`) and by the held-out check; the
//! output-error fit identifies the sliders themselves (`vmi`), with the dead band and the series
//! spring this regression lacks (on the thesis campaign its reduced chi-square was 200-1e7).
//!
//! Choice: a piecewise-linear `b(|omega|)` on equally spaced speed nodes ("binned" with
//! linear interpolation between bins) rather than a parametric law. The physics (springs,
//! centrifugal force, two hard stops) gives `b_min` below a threshold speed, `b_max` above
//! another and a spring-law ramp between, with thresholds that depend on the slider springs
//! and damping we do not know; a parametric `J_0 + M_s gamma(omega)^2` would have to assume
//! them, the piecewise-linear form does not, and it stays *linear* in the node values:
//! with the angular-momentum form of model.md, `N = d(b y')/dt`, and `b = sum_j beta_j
//! phi_j(|omega|)`, the inertial term is `sum_j beta_j d/dt[phi_j(|omega|) S']`, whose
//! harmonics are `i w_k FFT(phi_j(|omega|) S')_k`. The quasi-static reading `b = b(|omega|)`
//! neglects the slider lag (a time constant ~ c_s/k_s, short against the drive period of
//! the grid), so the nodes are the speed-averaged inertance.
//!
//! `b_kg` of a VF take is the time average of `b(|omega(t)|)` over the analysed cycles, with
//! its standard error from the node covariance.

use rustfft::num_complex::Complex64;

use super::linear::{HarmonicProblem, rigid_columns};
use super::uncertainty::Estimate;
use super::{FitError, FitOptions, InertancePoint, Prepared};
use crate::rig::RigConstants;

/// Result of the `b(omega)` fit of one VF take.
#[derive(Debug, Clone)]
pub struct VfFit {
    pub points: Vec<InertancePoint>,
    pub b_effective: Estimate,
    pub c: Estimate,
    pub f: Estimate,
    pub f0: Estimate,
    pub predicted: Vec<Complex64>,
    /// The model force on the window's samples (inertial part band-limited, friction full-band).
    pub predicted_force: Vec<f64>,
}

/// Hat function `j` of `nodes` equally spaced on `[0, top]`, at `u`.
pub fn hat(j: usize, nodes: usize, top: f64, u: f64) -> f64 {
    let h = top / (nodes - 1) as f64;
    let x = u / h - j as f64;
    if j == nodes - 1 && x >= 0.0 {
        return 1.0; // beyond the top node the last value holds
    }
    (1.0 - x.abs()).max(0.0)
}

/// Fit `b(omega)`; `None` when the take is too short or too slow to resolve it.
pub fn fit_vf(prep: &Prepared, rig: &RigConstants, opts: &FitOptions) -> Result<Option<VfFit>, FitError> {
    let nodes = opts.vf_nodes.max(2);
    let g = rig.transmission_rad_per_m();
    let v = &prep.velocity_m_s;
    let top = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if top <= 0.0 {
        return Ok(None);
    }
    let w = &prep.window;
    let base = rigid_columns(w, &prep.s_harm, v);
    let mut columns = Vec::with_capacity(nodes + 3);
    let mut mean_phi = Vec::with_capacity(nodes);
    for j in 0..nodes {
        let series: Vec<f64> = v.iter().map(|x| hat(j, nodes, top, x.abs()) * x).collect();
        mean_phi.push(v.iter().map(|x| hat(j, nodes, top, x.abs())).sum::<f64>() / v.len() as f64);
        let h = w.harmonics_of(&series, prep.k_max);
        columns.push(super::spectral::differentiate(w, &h, 1));
    }
    columns.extend(base.into_iter().skip(1)); // c, f, F0
    // Effective noise with the rigid-equivalent dynamic stiffness (see `Prepared::effective_noise`).
    let rigid = super::linear::fit_rigid_prepared(prep)?;
    let (b_r, c_r) = (rigid.b(), rigid.c());
    let noise = prep.effective_noise(|w| super::linear::rigid_stiffness2(b_r, c_r, w));
    let problem = HarmonicProblem { target: prep.f_harm.clone(), columns, noise };
    let sol = match problem.solve() {
        Ok(s) => s,
        Err(FitError::Singular(_)) => return Ok(None),
        Err(e) => return Err(e),
    };
    let points = (0..nodes)
        .map(|j| InertancePoint {
            omega_rad_s: g * top * j as f64 / (nodes - 1) as f64,
            b: Estimate::new(sol.theta[j], sol.cov.se(j)),
        })
        .collect();
    let inertial: Vec<Complex64> =
        (0..=prep.k_max).map(|k| (0..nodes).map(|j| problem.columns[j][k] * sol.theta[j]).sum()).collect();
    let inertial_t = w.synthesize(&inertial);
    let (c_, f_, f0_) = (sol.theta[nodes], sol.theta[nodes + 1], sol.theta[nodes + 2]);
    let predicted_force: Vec<f64> =
        inertial_t.iter().zip(v.iter()).map(|(i, x)| i + c_ * x + f_ * super::linear::sign(*x) + f0_).collect();
    let mean: f64 = (0..nodes).map(|j| mean_phi[j] * sol.theta[j]).sum();
    Ok(Some(VfFit {
        points,
        b_effective: Estimate::new(
            mean,
            super::uncertainty::propagated_se(&mean_phi[..nodes], |a, b| sol.cov.matrix[(a, b)]),
        ),
        c: Estimate::new(sol.theta[nodes], sol.cov.se(nodes)),
        f: Estimate::new(sol.theta[nodes + 1], sol.cov.se(nodes + 1)),
        f0: Estimate::new(sol.theta[nodes + 2], sol.cov.se(nodes + 2)),
        predicted: sol.predicted,
        predicted_force,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::spectral::CycleWindow;
    use std::f64::consts::PI;

    #[test]
    fn hat_functions_partition_unity() {
        for u in [0.0, 0.1, 0.37, 0.5, 0.99, 1.0, 1.3] {
            let s: f64 = (0..5).map(|j| hat(j, 5, 1.0, u)).sum();
            assert!((s - 1.0).abs() < 1e-12, "{u}: {s}");
        }
    }

    #[test]
    fn speed_dependent_inertance_is_recovered() {
        // F = d/dt[b(|v|) v] + c v + F0 with b linear in |v| from 400 to 520 kg (exactly
        // representable by the hat basis), evaluated in closed form for S = A sin(w t).
        let fs = 2048.0;
        let freq = 1.0;
        let amp = 0.01;
        let n_cycles = 6;
        let len = (n_cycles as f64 * fs / freq) as usize;
        let w = CycleWindow { len, n_cycles, dt_s: 1.0 / fs };
        let om = 2.0 * PI * freq;
        let vmax = amp * om;
        let b_of = |u: f64| 400.0 + 120.0 * u / vmax;
        let (c, f0) = (1800.0, 3.0);
        let s: Vec<f64> = (0..len).map(|n| amp * (om * n as f64 / fs).sin()).collect();
        let force: Vec<f64> = (0..len)
            .map(|n| {
                let t = n as f64 / fs;
                let v = amp * om * (om * t).cos();
                let a = -amp * om * om * (om * t).sin();
                // d/dt[b(|v|) v] = b a + b'(|v|) sgn(v) a v = (b(|v|) + 120/vmax |v|) a
                (b_of(v.abs()) + 120.0 / vmax * v.abs()) * a + c * v + f0
            })
            .collect();
        let prep = Prepared::new(w, 0, s, force, 0.0, 200.0);
        let opts = FitOptions { vf_nodes: 4, ..FitOptions::default() };
        let fit = fit_vf(&prep, &RigConstants::default(), &opts).unwrap().unwrap();
        for p in &fit.points {
            let u = p.omega_rad_s / RigConstants::default().transmission_rad_per_m();
            assert!((p.b.value - b_of(u)).abs() < 2.0, "{u}: {} vs {}", p.b.value, b_of(u));
        }
        // Time average of b(|v|) for a sine: 400 + 120 * mean|cos| = 400 + 120 * 2/pi.
        let expect = 400.0 + 120.0 * 2.0 / PI;
        assert!((fit.b_effective.value - expect).abs() < 1.0, "{:?}", fit.b_effective);
        assert!((fit.c.value - c).abs() < 5.0, "{:?}", fit.c);
    }
}
