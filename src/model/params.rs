//! Parameters of the two-terminal flywheel device (model.md, "States and equations"),
//! in SI units, with the thesis's values as documented defaults.

use serde::{Deserialize, Serialize};

use crate::rig::RigConstants;
use crate::runname::Config;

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

/// A parameter set that cannot describe a device.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {expected}")]
pub struct ParamError {
    /// Dotted field name, e.g. `vmi.gamma_max_m`.
    pub field: String,
    pub value: f64,
    pub expected: String,
}

/// Moment of inertia of the constant (CMI) flywheel, kg m^2 (thesis eq. 4.22).
pub const J_CMI_KG_M2: f64 = 7.01e-4;
/// Moment of inertia of the bare motor shaft with the encoder (configuration `Enco`), kg m^2.
/// Not given by the thesis: estimated for the rotor of a small orbital motor, its shaft and a
/// hollow-shaft encoder (about 1e-5 kg m^2, i.e. b ~ 5 kg, 1.4 % of the CMI flywheel).
pub const J_BARE_SHAFT_KG_M2: f64 = 1.0e-5;

impl DeviceParams {
    /// Total Coulomb friction while engaged, `f = f_m + f_w` (the `f_n` column).
    pub fn friction_n(&self) -> f64 {
        self.motor_friction_n + self.flywheel_friction_n
    }

    /// Documented default device of a configuration, for the rig constants `rig` (b = J G^2).
    ///
    /// Sources: `J` from thesis eq. 4.18-4.22 (CF 7.01e-4; VFMin / VFMax = `J(gamma)` at the stops
    /// 22.5 / 37.5 mm, i.e. 8.91e-4 / 10.17e-4 kg m^2); the thesis does not identify `c`, `f`, `k_e`
    /// or the backlash, so these are plausible values chosen here and shared by all
    /// configurations (one hydraulic unit):
    /// * `c = 6000 N s/m`: damps the series resonance of the oil column against the flywheel
    ///   (`sqrt(k_e / b)` = 14 Hz for CF) at `zeta = c / (2 sqrt(k_e b))` = 0.09, so that the force
    ///   spikes where the backlash closes ring for a few periods (thesis Figures 4.10-4.14) and die
    ///   within a half cycle; with much less damping the ringing re-opens the gap over and over
    ///   (at `c = 2000` a 3 mm / 0.2 Hz cycle has ~70 contact changes, at 6000 ~24). Damping and
    ///   inertial forces are equal at `c / b` = 2.6 Hz;
    /// * `f_m = 25 N`, `f_w = 5 N`: seal friction dominant, bearing friction small (the `Enco`
    ///   force of thesis Figure 4.15 is friction and damping alone, tens of newtons);
    /// * `k_e = 3e6 N/m`: oil column `beta A / L` with an effective bulk modulus lowered by hoses
    ///   and entrained air; gives `b w^2 / k_e` = 0.12 (CF, 5 Hz) and 0.48 (CF, 10 Hz), so the
    ///   stiffness matters at the top of the test range as model.md says;
    /// * `delta = 0.1 mm` (dead band `2 delta G` = 8.3 degrees of flywheel rotation), the order
    ///   of the dead band in thesis Figure 4.16;
    /// * `F0 = 0`: the per-take load-cell offset is drawn by the measurement layer.
    pub fn thesis_default(config: Config, rig: &RigConstants) -> DeviceParams {
        let g2 = rig.transmission_rad_per_m().powi(2);
        let vmi = VmiParams::thesis_default();
        let (inertance_kg, vmi) = match config {
            Config::CF => (J_CMI_KG_M2 * g2, None),
            Config::VFMin => (vmi.inertia_kg_m2(vmi.gamma_min_m) * g2, None),
            Config::VFMax => (vmi.inertia_kg_m2(vmi.gamma_max_m) * g2, None),
            // `inertance_kg` of a free VMI flywheel is informative only: its value at rest
            Config::VF => (vmi.inertia_kg_m2(vmi.gamma_min_m) * g2, Some(vmi)),
            Config::Enco => (J_BARE_SHAFT_KG_M2 * g2, None),
        };
        DeviceParams {
            inertance_kg,
            damping_ns_per_m: 6000.0,
            motor_friction_n: 25.0,
            flywheel_friction_n: 5.0,
            series_stiffness_n_per_m: 3.0e6,
            backlash_half_m: 1.0e-4,
            load_cell_offset_n: 0.0,
            vmi,
        }
    }

    /// Check that every value can describe a device (finite, non-negative, `k_e > 0`).
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |field: &str, value: f64, expected: &str| ParamError {
            field: field.to_string(),
            value,
            expected: expected.to_string(),
        };
        for (field, v) in [
            ("inertance_kg", self.inertance_kg),
            ("damping_ns_per_m", self.damping_ns_per_m),
            ("motor_friction_n", self.motor_friction_n),
            ("flywheel_friction_n", self.flywheel_friction_n),
            ("backlash_half_m", self.backlash_half_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, v, "expected a finite number >= 0"));
            }
        }
        let k = self.series_stiffness_n_per_m;
        if !(k.is_finite() && k >= 1.0) {
            return Err(bad(
                "series_stiffness_n_per_m",
                k,
                "expected a finite stiffness >= 1 N/m (use 1e12 for rigid)",
            ));
        }
        if !self.load_cell_offset_n.is_finite() {
            return Err(bad("load_cell_offset_n", self.load_cell_offset_n, "expected a finite number"));
        }
        if let Some(v) = &self.vmi {
            v.validate()?;
        }
        Ok(())
    }
}

impl VmiParams {
    /// `J(gamma) = J_0 + M_s gamma^2` (eq. 4.17-4.18).
    pub fn inertia_kg_m2(&self, gamma_m: f64) -> f64 {
        self.j0_kg_m2 + self.slider_mass_total_kg * gamma_m * gamma_m
    }

    /// The thesis's VMI flywheel (section 4.1.2.1) with springs chosen to sweep the stops
    /// within the tested speeds.
    ///
    /// * `J_0 = 8.2e-4 kg m^2`, `M_s = 0.140 kg` (eq. 4.18), stops 22.5 / 37.5 mm (eq. 4.14-4.16);
    /// * `c_s = 24 N s/m` per slider (eq. 3.135);
    /// * `k_s`, `gamma_0` are not given: chosen so that a slider leaves the inner stop at a
    ///   flywheel speed of 20 rad/s and reaches the outer stop at 60 rad/s (quasi-static balance
    ///   `m_s gamma w^2 = k_s (gamma - gamma_0)`), i.e. within the speeds of Table 4.2
    ///   (`w = G S'` from 1.4 rad/s at 3 mm / 0.1 Hz to 136 rad/s at 15 mm / 2 Hz), so that the
    ///   sliders "move from end to end of the tracks" (thesis 4.3.2): `k_s = 294 N/m`,
    ///   `gamma_0 = 21.43 mm` (preload against the inner stop).
    pub fn thesis_default() -> VmiParams {
        let m_s = 0.140 / 4.0;
        let (gmin, gmax): (f64, f64) = (0.0225, 0.0375);
        let (w_on, w_full): (f64, f64) = (20.0, 60.0);
        // gamma_min (k - m w_on^2) = gamma_max (k - m w_full^2) = k gamma_0
        let k_s = m_s * (gmax * w_full * w_full - gmin * w_on * w_on) / (gmax - gmin);
        let rest = gmin * (1.0 - m_s * w_on * w_on / k_s);
        VmiParams {
            j0_kg_m2: 8.2e-4,
            slider_mass_total_kg: 0.140,
            spring_n_per_m: k_s,
            spring_rest_m: rest,
            slider_damping_ns_per_m: 24.0,
            gamma_min_m: gmin,
            gamma_max_m: gmax,
        }
    }

    /// Check the slider parameters (positive mass and stops, `gamma_min < gamma_max`).
    pub fn validate(&self) -> Result<(), ParamError> {
        let bad = |field: &str, value: f64, expected: &str| ParamError {
            field: format!("vmi.{field}"),
            value,
            expected: expected.to_string(),
        };
        for (field, v) in [
            ("j0_kg_m2", self.j0_kg_m2),
            ("slider_mass_total_kg", self.slider_mass_total_kg),
            ("spring_n_per_m", self.spring_n_per_m),
            ("slider_damping_ns_per_m", self.slider_damping_ns_per_m),
            ("gamma_min_m", self.gamma_min_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, v, "expected a finite number >= 0"));
            }
        }
        if self.slider_mass_total_kg <= 0.0 {
            return Err(bad("slider_mass_total_kg", self.slider_mass_total_kg, "expected a slider mass > 0"));
        }
        if !(self.gamma_max_m.is_finite() && self.gamma_max_m > self.gamma_min_m) {
            return Err(bad("gamma_max_m", self.gamma_max_m, "expected the outer stop beyond the inner stop"));
        }
        if !self.spring_rest_m.is_finite() {
            return Err(bad("spring_rest_m", self.spring_rest_m, "expected a finite number"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_inertances() {
        // model.md table: CF ~365 kg, VFMin ~469 kg, VFMax ~531 kg (b = J G^2, G = 721.5 rad/m)
        let rig = RigConstants::default();
        let b = |c| DeviceParams::thesis_default(c, &rig).inertance_kg;
        assert!((b(Config::CF) - 364.7).abs() < 1.0, "{}", b(Config::CF));
        // J(22.5 mm) = 8.2e-4 + 0.14 * 0.0225^2 = 8.909e-4 -> 463.8 kg; J(37.5 mm) = 1.0169e-3 -> 529.4 kg
        assert!((b(Config::VFMin) - 463.8).abs() < 0.5, "{}", b(Config::VFMin));
        assert!((b(Config::VFMax) - 529.4).abs() < 0.5, "{}", b(Config::VFMax));
        assert!(b(Config::Enco) < 10.0);
        for c in Config::ALL {
            DeviceParams::thesis_default(c, &rig).validate().unwrap();
        }
    }

    #[test]
    fn slider_springs_sweep_the_stops_between_20_and_60_rad_per_s() {
        let v = VmiParams::thesis_default();
        let m = v.slider_mass_total_kg / 4.0;
        let gamma_eq = |w: f64| v.spring_n_per_m * v.spring_rest_m / (v.spring_n_per_m - m * w * w);
        assert!((gamma_eq(20.0) - v.gamma_min_m).abs() < 1e-9);
        assert!((gamma_eq(60.0) - v.gamma_max_m).abs() < 1e-9);
        assert!(v.spring_rest_m < v.gamma_min_m, "preloaded against the inner stop");
    }

    #[test]
    fn validation_names_the_field() {
        let mut p = DeviceParams::thesis_default(Config::VF, &RigConstants::default());
        p.vmi.as_mut().unwrap().gamma_max_m = 0.01;
        assert_eq!(p.validate().unwrap_err().field, "vmi.gamma_max_m");
        p.series_stiffness_n_per_m = f64::INFINITY;
        assert_eq!(p.validate().unwrap_err().field, "series_stiffness_n_per_m");
    }
}
