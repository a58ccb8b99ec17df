//! The free VMI flywheel (configuration `VF`) as the output-error fit parametrises it: the
//! inertance at the inner stop, the sliders' increment, the two speeds of its quasi-static law, the slider lag.
//!
//! model.md's slider equation `m gamma'' = m gamma w^2 - k_s (gamma - gamma_0) - c_s gamma'` has
//! the unknowns `J_0, M_s, k_s, gamma_0, c_s`; what the force tells apart is the inertance at the
//! inner stop `b_min = (J_0 + M_s gamma_min^2) G^2`, the increment `b_max - b_min` the sliders add
//! between the stops, the flywheel speeds `w_on` where they leave the inner stop and `w_full`
//! where they reach the outer one (the equilibrium `(k_s - m w^2) gamma = k_s gamma_0` at the
//! stops), and the lag `c_s / k_s` of the overdamped slider. These five map one to one onto the
//! physical parameters given the stops (geometry); the quasi-static `b(w)` does not depend on the
//! stops at all, and the slider mass, which they set, only through the centrifugal stiffness.

use crate::model::VmiParams;

/// Number of entries of the shape in the output-error parameter vector (after the seven of the
/// constant-inertia model).
pub const SHAPE_LEN: usize = 4;

/// The VMI shape `[b_max - b_min, w_on, w_full - w_on, c_s / k_s]` in kg, rad/s, rad/s, s, with the
/// inertance at the inner stop `b_min` (kg) beside it. Entries enter as absolute values, like the
/// output-error fit's other non-negative parameters (LM may step across zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VmiShape {
    pub b_min_kg: f64,
    pub increment_kg: f64,
    pub omega_on_rad_s: f64,
    pub omega_full_rad_s: f64,
    pub lag_s: f64,
}

/// Radial stops of the slider tracks, m (model.md: 22.5 and 37.5 mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SliderStops {
    pub gamma_min_m: f64,
    pub gamma_max_m: f64,
}

impl SliderStops {
    /// The stops of a VMI parameter set.
    pub fn of(v: &VmiParams) -> SliderStops {
        SliderStops { gamma_min_m: v.gamma_min_m, gamma_max_m: v.gamma_max_m }
    }

    /// The stops the fit assumes for a free VMI flywheel (geometry, not fitted): the thesis
    /// flywheel's. The fit's start device, the campaign hint and the report's overlay use them.
    pub fn assumed() -> SliderStops {
        SliderStops::of(&VmiParams::thesis_default())
    }
}

impl VmiShape {
    /// From the inertance at the inner stop and the four shape entries of a parameter vector.
    pub fn from_vector(b_min_kg: f64, shape: &[f64]) -> VmiShape {
        let on = shape[1].abs();
        VmiShape {
            b_min_kg: b_min_kg.max(0.0),
            increment_kg: shape[0].abs(),
            omega_on_rad_s: on,
            omega_full_rad_s: on + shape[2].abs(),
            lag_s: shape[3].abs(),
        }
    }

    /// `k_s / m` of the slider springs: the stop equilibria `gamma_min (k - m w_on^2) = k gamma_0 =
    /// gamma_max (k - m w_full^2)` solved for `k / m`.
    fn spring_rate2(&self, stops: &SliderStops) -> f64 {
        let (g0, g1) = (stops.gamma_min_m, stops.gamma_max_m);
        (g1 * self.omega_full_rad_s.powi(2) - g0 * self.omega_on_rad_s.powi(2)) / (g1 - g0)
    }

    /// The physical slider parameters for the transmission ratio `g_rad_per_m`; `None` where the
    /// sliders add nothing (`b_max = b_min`: a constant inertia) or the shape is degenerate.
    pub fn to_params(&self, g_rad_per_m: f64, stops: &SliderStops) -> Option<VmiParams> {
        let (g0, g1) = (stops.gamma_min_m, stops.gamma_max_m);
        let g2 = g_rad_per_m * g_rad_per_m;
        if self.increment_kg <= 0.0 || g1 <= g0 || g2 <= 0.0 || self.omega_full_rad_s <= self.omega_on_rad_s {
            return None;
        }
        // b = (J_0 + M_s gamma^2) G^2 at both stops (eq. 4.17-4.18).
        let mass_total = self.increment_kg / (g2 * (g1 * g1 - g0 * g0));
        let j0 = self.b_min_kg / g2 - mass_total * g0 * g0;
        let m = mass_total / 4.0;
        let k_over_m = self.spring_rate2(stops);
        let k_s = m * k_over_m;
        let rest = g0 * (1.0 - self.omega_on_rad_s.powi(2) / k_over_m);
        let v = VmiParams {
            j0_kg_m2: j0,
            slider_mass_total_kg: mass_total,
            spring_n_per_m: k_s,
            spring_rest_m: rest,
            slider_damping_ns_per_m: self.lag_s * k_s,
            gamma_min_m: g0,
            gamma_max_m: g1,
        };
        (j0 >= 0.0 && k_s.is_finite() && rest.is_finite()).then_some(v)
    }

    /// Quasi-static inertance at flywheel speed `omega` (the slider at its equilibrium
    /// `gamma = k gamma_0 / (k - m w^2)` between the stops), kg.
    pub fn inertance_at(&self, omega_rad_s: f64, stops: &SliderStops) -> f64 {
        self.inertance_law(stops).at(omega_rad_s)
    }

    /// [`VmiShape::inertance_at`] with the constants of the shape and stops made once, for many
    /// speeds.
    pub fn inertance_law(&self, stops: &SliderStops) -> InertanceLaw {
        let (g0, g1) = (stops.gamma_min_m, stops.gamma_max_m);
        let kappa = self.spring_rate2(stops);
        InertanceLaw {
            shape: *self,
            g0,
            g1,
            kappa,
            numerator: g0 * (kappa - self.omega_on_rad_s.powi(2)),
            g0_squared: g0 * g0,
            span: g1 * g1 - g0 * g0,
        }
    }
}

/// The inertance of a [`VmiShape`] between its stops as a function of the flywheel speed
/// ([`VmiShape::inertance_law`]).
#[derive(Debug, Clone, Copy)]
pub struct InertanceLaw {
    shape: VmiShape,
    g0: f64,
    g1: f64,
    kappa: f64,
    numerator: f64,
    g0_squared: f64,
    span: f64,
}

impl InertanceLaw {
    /// The inertance at flywheel speed `omega`, kg.
    pub fn at(&self, omega_rad_s: f64) -> f64 {
        let s = &self.shape;
        let w = omega_rad_s.abs();
        if s.increment_kg <= 0.0 || w <= s.omega_on_rad_s {
            return s.b_min_kg;
        }
        if w >= s.omega_full_rad_s {
            return s.b_min_kg + s.increment_kg;
        }
        let gamma = (self.numerator / (self.kappa - w * w)).clamp(self.g0, self.g1);
        s.b_min_kg + s.increment_kg * (gamma * gamma - self.g0_squared) / self.span
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigConstants;

    /// The thesis default sliders are built from `w_on = 20`, `w_full = 60 rad/s` (see
    /// `VmiParams::thesis_default`): the shape with those speeds, the default's `b` at both stops
    /// and its `c_s / k_s` must give back the same physical parameters.
    fn thesis_sliders() -> (VmiParams, f64, SliderStops, VmiShape) {
        let v = VmiParams::thesis_default();
        let g = RigConstants::default().transmission_rad_per_m();
        let stops = SliderStops::of(&v);
        let b = |gamma: f64| v.inertia_kg_m2(gamma) * g * g;
        let shape = VmiShape {
            b_min_kg: b(v.gamma_min_m),
            increment_kg: b(v.gamma_max_m) - b(v.gamma_min_m),
            omega_on_rad_s: 20.0,
            omega_full_rad_s: 60.0,
            lag_s: v.slider_damping_ns_per_m / v.spring_n_per_m,
        };
        (v, g, stops, shape)
    }

    #[test]
    fn shape_maps_back_onto_the_thesis_default_sliders() {
        let (v, g, stops, shape) = thesis_sliders();
        let p = shape.to_params(g, &stops).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-12);
        assert!(close(p.j0_kg_m2, v.j0_kg_m2), "{p:?}");
        assert!(close(p.slider_mass_total_kg, v.slider_mass_total_kg), "{p:?}");
        assert!(close(p.spring_n_per_m, v.spring_n_per_m), "{p:?}");
        assert!(close(p.spring_rest_m, v.spring_rest_m), "{p:?}");
        assert!(close(p.slider_damping_ns_per_m, v.slider_damping_ns_per_m), "{p:?}");
    }

    /// The quasi-static law: `b_min` up to `w_on`, `b_max` from `w_full`, and between them the
    /// inertance of the slider radius that balances spring and centrifugal force.
    #[test]
    fn quasi_static_inertance_follows_the_slider_equilibrium() {
        let (v, g, stops, shape) = thesis_sliders();
        let b = |gamma: f64| v.inertia_kg_m2(gamma) * g * g;
        assert_eq!(shape.inertance_at(10.0, &stops), shape.b_min_kg);
        assert!((shape.inertance_at(70.0, &stops) - b(v.gamma_max_m)).abs() < 1e-9);
        let m = v.slider_mass_total_kg / 4.0;
        for w in [25.0f64, 40.0, 55.0] {
            // (k - m w^2) gamma = k gamma_0, by hand from the default's k_s and gamma_0.
            let gamma = v.spring_n_per_m * v.spring_rest_m / (v.spring_n_per_m - m * w * w);
            assert!((shape.inertance_at(w, &stops) - b(gamma)).abs() < 1e-6, "{w}");
        }
        // At the two speeds the law is continuous.
        assert!((shape.inertance_at(20.0 + 1e-9, &stops) - shape.b_min_kg).abs() < 1e-4);
        assert!((shape.inertance_at(60.0 - 1e-9, &stops) - b(v.gamma_max_m)).abs() < 1e-4);
    }
}
