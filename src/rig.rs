//! The rig configuration: test-bench constants and channel-role overrides, read from a TOML file.
//! Every constant of model.md's rig table has the thesis value as its default and can be overridden.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Constants of the bench (model.md, "The rig"; thesis eq. 4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConstants {
    /// Piston area `A` in m^2 (eq. 4.1).
    pub piston_area_m2: f64,
    /// Hydraulic motor displacement `n` in m^3/rad (eq. 4.1).
    pub motor_displacement_m3_per_rad: f64,
    /// MTS force/displacement sampling rate.
    pub mts_rate_hz: f64,
    /// Encoder resolution.
    pub encoder_counts_per_rev: f64,
    /// Encoder logging rate (NI DAQ clock).
    pub encoder_rate_hz: f64,
}

impl Default for RigConstants {
    fn default() -> Self {
        RigConstants {
            piston_area_m2: 9.424e-4,
            motor_displacement_m3_per_rad: 1.30607e-6,
            mts_rate_hz: 2048.0,
            encoder_counts_per_rev: 1024.0,
            encoder_rate_hz: 300.0,
        }
    }
}

impl RigConstants {
    /// Transmission ratio `G = A / n` in rad per metre of terminal displacement (model.md).
    pub fn transmission_rad_per_m(&self) -> f64 {
        self.piston_area_m2 / self.motor_displacement_m3_per_rad
    }
}

/// How the angle column of a headerless encoder text log is to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EncoderAngleUnit {
    /// Decide from the values (integers stepping by one count mean counts).
    #[default]
    Auto,
    Counts,
    Degrees,
}

/// Explicit channel-role assignment by channel name, overriding units and names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ChannelOverrides {
    pub time: Option<String>,
    pub displacement: Option<String>,
    pub force: Option<String>,
    pub command: Option<String>,
    pub encoder: Option<String>,
}

/// The whole rig configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    pub constants: RigConstants,
    pub channels: ChannelOverrides,
    pub encoder_angle_unit: EncoderAngleUnit,
}

/// A rig configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("cannot read rig configuration {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("rig configuration {path}: {message}")]
    Invalid { path: String, message: String },
}

impl RigConfig {
    /// The rig configuration a command was given, or the documented defaults without `--rig`.
    pub fn load_or_default(path: Option<&Path>) -> Result<RigConfig, RigError> {
        path.map_or_else(|| Ok(RigConfig::default()), RigConfig::load)
    }

    /// Read and validate a rig configuration (TOML).
    pub fn load(path: &Path) -> Result<RigConfig, RigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| RigError::Io { path: p.clone(), source })?;
        let cfg: RigConfig =
            toml::from_str(&text).map_err(|e| RigError::Invalid { path: p.clone(), message: e.to_string() })?;
        let c = &cfg.constants;
        for (name, v) in [
            ("piston_area_m2", c.piston_area_m2),
            ("motor_displacement_m3_per_rad", c.motor_displacement_m3_per_rad),
            ("mts_rate_hz", c.mts_rate_hz),
            ("encoder_counts_per_rev", c.encoder_counts_per_rev),
            ("encoder_rate_hz", c.encoder_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(RigError::Invalid {
                    path: p,
                    message: format!("constants.{name} must be a positive number, got {v}"),
                });
            }
        }
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transmission_ratio_matches_thesis() {
        // model.md: G = A/n = 721.5 rad/m = 41.34 deg/mm
        let g = RigConstants::default().transmission_rad_per_m();
        assert!((g - 721.55).abs() < 0.1, "{g}");
        assert!((g.to_degrees() / 1000.0 - 41.34).abs() < 0.01);
    }
}
