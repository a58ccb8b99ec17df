//! Parameters of the two-terminal flywheel device (model.md, "States and equations"),
//! in SI units, with the thesis's values as documented defaults.

use serde::{Deserialize, Serialize};

/// Physical parameters of the device as seen at the terminals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceParams {
    /// Inertance `b = J G^2` of the flywheel, kg (eq. 3.56, 4.20). For a free VMI flywheel
    /// (`vmi` set) the inertance follows `J(gamma)` instead.
    pub inertance_kg: f64,
    /// Motor-side viscous damping `c = c_m A^2`, N s/m (eq. 3.13).
    pub damping_ns_per_m: f64,
    /// Motor-side Coulomb (seal) friction `f_m`, N.
    pub motor_friction_n: f64,
    /// Flywheel bearing Coulomb friction `f_w`, N (as a terminal force).
    pub flywheel_friction_n: f64,
    /// Series stiffness `k_e` (oil compressibility + rod), N/m (eq. 3.17-3.19).
    pub series_stiffness_n_per_m: f64,
    /// Half-width `delta` of the motor-flywheel backlash gap, m of terminal displacement.
    pub backlash_half_m: f64,
    /// Load-cell offset `F0`, N.
    pub load_cell_offset_n: f64,
    /// Free sliders of the VMI flywheel (configuration `VF`); `None` for a constant inertia.
    pub vmi: Option<VmiParams>,
}

/// The VMI flywheel: four sliders in radial tracks held by springs (model.md, "The VMI flywheel").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VmiParams {
    /// Moment of inertia without the sliders' `M_s gamma^2` term, kg m^2 (eq. 4.18: 8.2e-4).
    pub j0_kg_m2: f64,
    /// Total slider mass `M_s = 4 m_s`, kg (eq. 4.18: 0.140).
    pub slider_mass_total_kg: f64,
    /// Spring stiffness per slider `k_s`, N/m.
    pub spring_n_per_m: f64,
    /// Unstretched spring position `gamma_0`, m.
    pub spring_rest_m: f64,
    /// Viscous damping per slider `c_s`, N s/m.
    pub slider_damping_ns_per_m: f64,
    /// Inner hard stop, m (22.5 mm).
    pub gamma_min_m: f64,
    /// Outer hard stop, m (37.5 mm).
    pub gamma_max_m: f64,
}

impl DeviceParams {
    /// Total Coulomb friction while engaged, `f = f_m + f_w` (the `f_n` column).
    pub fn friction_n(&self) -> f64 {
        self.motor_friction_n + self.flywheel_friction_n
    }
}

impl VmiParams {
    /// `J(gamma) = J_0 + M_s gamma^2` (eq. 4.17-4.18).
    pub fn inertia_kg_m2(&self, gamma_m: f64) -> f64 {
        self.j0_kg_m2 + self.slider_mass_total_kg * gamma_m * gamma_m
    }
}
