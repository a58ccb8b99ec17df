//! Parameters of a synthetic campaign: rig constants, one device per configuration, servo,
//! measurement, encoder and campaign layout, read from a TOML file over documented defaults.

use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::model::measurement::{EncoderClockParams, MeasurementParams};
use crate::model::{DeviceParams, ServoParams, VmiParams};
use crate::rig::RigConstants;
use crate::runname::Config;

/// The device of every configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Devices {
    #[serde(rename = "CF")]
    pub cf: DeviceParams,
    #[serde(rename = "VF")]
    pub vf: DeviceParams,
    #[serde(rename = "VFMax")]
    pub vfmax: DeviceParams,
    #[serde(rename = "VFMin")]
    pub vfmin: DeviceParams,
    #[serde(rename = "Enco")]
    pub enco: DeviceParams,
}

impl Devices {
    pub fn thesis_default(rig: &RigConstants) -> Devices {
        Devices {
            cf: DeviceParams::thesis_default(Config::CF, rig),
            vf: DeviceParams::thesis_default(Config::VF, rig),
            vfmax: DeviceParams::thesis_default(Config::VFMax, rig),
            vfmin: DeviceParams::thesis_default(Config::VFMin, rig),
            enco: DeviceParams::thesis_default(Config::Enco, rig),
        }
    }

    pub fn get(&self, c: Config) -> &DeviceParams {
        match c {
            Config::CF => &self.cf,
            Config::VF => &self.vf,
            Config::VFMax => &self.vfmax,
            Config::VFMin => &self.vfmin,
            Config::Enco => &self.enco,
        }
    }

    fn get_mut(&mut self, c: Config) -> &mut DeviceParams {
        match c {
            Config::CF => &mut self.cf,
            Config::VF => &mut self.vf,
            Config::VFMax => &mut self.vfmax,
            Config::VFMin => &mut self.vfmin,
            Config::Enco => &mut self.enco,
        }
    }
}

/// `X_Columns` of the written `.lvm` files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum XColumns {
    /// One time column (`X_Value`) before the channel.
    #[default]
    One,
    /// No time column: time is `X0 + i * Delta_X`.
    No,
}

/// Which takes carry an encoder log, and its clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderParams {
    /// Configurations whose takes had the encoder mounted (thesis 4.2 step 2: the bare shaft).
    pub configs: Vec<Config>,
    pub x_columns: XColumns,
    /// Clock error and span of the log (`[encoder.clock]`).
    pub clock: EncoderClockParams,
}

impl Default for EncoderParams {
    fn default() -> Self {
        EncoderParams { configs: vec![Config::Enco], x_columns: XColumns::One, clock: EncoderClockParams::default() }
    }
}

/// Length and timing of the takes of a campaign.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CampaignParams {
    /// Cycles per take are `round(f * target_duration_s)`, clamped to `[min_cycles, max_cycles]`.
    pub target_duration_s: f64,
    pub min_cycles: u32,
    pub max_cycles: u32,
    /// Rest recorded before the command starts, s.
    pub pre_roll_s: f64,
    /// Rest recorded after the command ends, s.
    pub post_roll_s: f64,
    /// Cold-start excess of motor damping and friction in the first take of each configuration
    /// (thesis Figure 4.10 a2: "abnormal behavior in the first two cycles because the test
    /// machine was not warmed up"); 0 disables it.
    pub warm_up_excess: f64,
    /// Decay time of the warm-up excess, in cycles of that take.
    pub warm_up_cycles: f64,
    /// Wall-clock start of the campaign (written in file headers), `YYYY-MM-DD HH:MM:SS`.
    pub start: String,
    /// Pause between takes, s (wall clock only).
    pub pause_s: f64,
    /// Largest offset of the PC (LabVIEW) clock against the MTS controller's clock, s.
    pub pc_clock_skew_s_max: f64,
}

impl Default for CampaignParams {
    fn default() -> Self {
        CampaignParams {
            target_duration_s: 40.0,
            min_cycles: 3,
            max_cycles: 400,
            pre_roll_s: 0.25,
            post_roll_s: 0.5,
            warm_up_excess: 1.0,
            warm_up_cycles: 0.5,
            start: "2014-03-14 09:00:00".to_string(),
            pause_s: 120.0,
            pc_clock_skew_s_max: 90.0,
        }
    }
}

/// Everything `synth` needs besides the grid and the seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthParams {
    pub rig: RigConstants,
    pub device: Devices,
    pub servo: ServoParams,
    pub measurement: MeasurementParams,
    pub encoder: EncoderParams,
    pub campaign: CampaignParams,
}

impl Default for SynthParams {
    fn default() -> Self {
        let rig = RigConstants::default();
        SynthParams {
            device: Devices::thesis_default(&rig),
            rig,
            servo: ServoParams::default(),
            measurement: MeasurementParams::default(),
            encoder: EncoderParams::default(),
            campaign: CampaignParams::default(),
        }
    }
}

/// A parameter file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ParamsFileError {
    #[error("cannot read parameter file {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("parameter file {path}: {message}")]
    Invalid { path: String, message: String },
}

/// Per-configuration overrides; every key optional. `j_kg_m2` sets `inertance_kg = J G^2`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviceOverride {
    inertance_kg: Option<f64>,
    j_kg_m2: Option<f64>,
    damping_ns_per_m: Option<f64>,
    motor_friction_n: Option<f64>,
    flywheel_friction_n: Option<f64>,
    series_stiffness_n_per_m: Option<f64>,
    backlash_half_m: Option<f64>,
    load_cell_offset_n: Option<f64>,
    vmi: Option<VmiOverride>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct VmiOverride {
    j0_kg_m2: Option<f64>,
    slider_mass_total_kg: Option<f64>,
    spring_n_per_m: Option<f64>,
    spring_rest_m: Option<f64>,
    slider_damping_ns_per_m: Option<f64>,
    gamma_min_m: Option<f64>,
    gamma_max_m: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DevicesOverride {
    /// Applied to every configuration first.
    all: Option<DeviceOverride>,
    #[serde(rename = "CF")]
    cf: Option<DeviceOverride>,
    #[serde(rename = "VF")]
    vf: Option<DeviceOverride>,
    #[serde(rename = "VFMax")]
    vfmax: Option<DeviceOverride>,
    #[serde(rename = "VFMin")]
    vfmin: Option<DeviceOverride>,
    #[serde(rename = "Enco")]
    enco: Option<DeviceOverride>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamsFile {
    rig: Option<RigConstants>,
    device: Option<DevicesOverride>,
    servo: Option<ServoParams>,
    measurement: Option<MeasurementParams>,
    encoder: Option<EncoderParams>,
    campaign: Option<CampaignParams>,
}

impl DeviceOverride {
    fn apply(&self, d: &mut DeviceParams, g2: f64) {
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { d.$f = v; } )* };
        }
        set!(
            inertance_kg,
            damping_ns_per_m,
            motor_friction_n,
            flywheel_friction_n,
            series_stiffness_n_per_m,
            backlash_half_m,
            load_cell_offset_n
        );
        if let Some(j) = self.j_kg_m2 {
            d.inertance_kg = j * g2;
        }
        if let Some(o) = &self.vmi {
            let v = d.vmi.get_or_insert_with(VmiParams::thesis_default);
            macro_rules! setv {
                ($($f:ident),*) => { $( if let Some(x) = o.$f { v.$f = x; } )* };
            }
            setv!(
                j0_kg_m2,
                slider_mass_total_kg,
                spring_n_per_m,
                spring_rest_m,
                slider_damping_ns_per_m,
                gamma_min_m,
                gamma_max_m
            );
        }
    }
}

impl SynthParams {
    /// Parse a parameter file (TOML) over the defaults. Device defaults follow the file's rig
    /// constants (`b = J G^2`); `[device.all]` applies to every configuration, then
    /// `[device.CF]` etc.
    pub fn from_toml(text: &str, path: &str) -> Result<SynthParams, ParamsFileError> {
        let invalid = |message: String| ParamsFileError::Invalid { path: path.to_string(), message };
        let file: ParamsFile = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        let rig = file.rig.unwrap_or_default();
        let g2 = rig.transmission_rad_per_m().powi(2);
        let mut device = Devices::thesis_default(&rig);
        if let Some(o) = &file.device {
            for c in Config::ALL {
                if let Some(all) = &o.all {
                    all.apply(device.get_mut(c), g2);
                }
                let specific = match c {
                    Config::CF => &o.cf,
                    Config::VF => &o.vf,
                    Config::VFMax => &o.vfmax,
                    Config::VFMin => &o.vfmin,
                    Config::Enco => &o.enco,
                };
                if let Some(s) = specific {
                    s.apply(device.get_mut(c), g2);
                }
            }
        }
        let p = SynthParams {
            rig,
            device,
            servo: file.servo.unwrap_or_default(),
            measurement: file.measurement.unwrap_or_default(),
            encoder: file.encoder.unwrap_or_default(),
            campaign: file.campaign.unwrap_or_default(),
        };
        p.validate().map_err(invalid)?;
        Ok(p)
    }

    /// Read a parameter file from disk.
    pub fn load(path: &Path) -> Result<SynthParams, ParamsFileError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ParamsFileError::Io { path: p.clone(), source })?;
        SynthParams::from_toml(&text, &p)
    }

    /// The effective parameters as a TOML document (what `synth --print-params` shows).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("parameters serialise to TOML")
    }

    /// Check every value; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let r = &self.rig;
        for (k, v) in [
            ("rig.piston_area_m2", r.piston_area_m2),
            ("rig.motor_displacement_m3_per_rad", r.motor_displacement_m3_per_rad),
            ("rig.mts_rate_hz", r.mts_rate_hz),
            ("rig.encoder_counts_per_rev", r.encoder_counts_per_rev),
            ("rig.encoder_rate_hz", r.encoder_rate_hz),
            ("servo.natural_frequency_hz", self.servo.natural_frequency_hz),
            ("servo.velocity_limit_m_per_s", self.servo.velocity_limit_m_per_s),
            ("campaign.target_duration_s", self.campaign.target_duration_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{k} = {v}: expected a positive number"));
            }
        }
        for (k, v) in [
            ("servo.damping_ratio", self.servo.damping_ratio),
            ("measurement.force_noise_n", self.measurement.force_noise_n),
            ("measurement.mains_hum_n", self.measurement.mains_hum_n),
            ("measurement.mains_frequency_hz", self.measurement.mains_frequency_hz),
            ("measurement.load_cell_offset_spread_n", self.measurement.load_cell_offset_spread_n),
            ("measurement.displacement_noise_m", self.measurement.displacement_noise_m),
            ("encoder.clock.rate_error_ppm_max", self.encoder.clock.rate_error_ppm_max),
            ("campaign.pre_roll_s", self.campaign.pre_roll_s),
            ("campaign.post_roll_s", self.campaign.post_roll_s),
            ("campaign.warm_up_excess", self.campaign.warm_up_excess),
            ("campaign.warm_up_cycles", self.campaign.warm_up_cycles),
            ("campaign.pause_s", self.campaign.pause_s),
            ("campaign.pc_clock_skew_s_max", self.campaign.pc_clock_skew_s_max),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{k} = {v}: expected a number >= 0"));
            }
        }
        for (k, [lo, hi]) in
            [("encoder.clock.lead_s", self.encoder.clock.lead_s), ("encoder.clock.tail_s", self.encoder.clock.tail_s)]
        {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(format!("{k} = [{lo}, {hi}]: expected [low, high] with low <= high"));
            }
        }
        if self.encoder.clock.tail_s[0] < 0.0 {
            return Err("encoder.clock.tail_s: expected values >= 0".to_string());
        }
        let c = &self.campaign;
        if c.min_cycles == 0 || c.max_cycles < c.min_cycles {
            return Err(format!(
                "campaign.min_cycles = {}, max_cycles = {}: expected 1 <= min <= max",
                c.min_cycles, c.max_cycles
            ));
        }
        crate::synth::clock::parse_datetime(&c.start).map_err(|e| format!("campaign.start = {:?}: {e}", c.start))?;
        for cfg in Config::ALL {
            self.device.get(cfg).validate().map_err(|e| format!("device.{cfg}.{e}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let p = SynthParams::default();
        let text = p.to_toml();
        let back = SynthParams::from_toml(&text, "defaults.toml").unwrap();
        assert_eq!(p, back);
    }

    #[test]
    fn partial_overrides_and_rig_dependent_defaults() {
        let text = "[rig]\npiston_area_m2 = 1.2566e-3\n[device.all]\ndamping_ns_per_m = 999.0\n[device.CF]\nj_kg_m2 = 1e-3\n[device.VF.vmi]\nspring_n_per_m = 500.0\n";
        let p = SynthParams::from_toml(text, "x.toml").unwrap();
        let g = 1.2566e-3 / 1.30607e-6;
        assert!((p.device.cf.inertance_kg - 1e-3 * g * g).abs() < 1e-6);
        // CF default J with the new area: 7.01e-4 G^2 (Table 3.2 area), not the 9.424e-4 one
        assert!((p.device.enco.inertance_kg - 1e-5 * g * g).abs() < 1e-6);
        assert!(Config::ALL.iter().all(|c| p.device.get(*c).damping_ns_per_m == 999.0));
        assert_eq!(p.device.vf.vmi.as_ref().unwrap().spring_n_per_m, 500.0);
        assert_eq!(p.device.vf.vmi.as_ref().unwrap().j0_kg_m2, 8.2e-4);
    }

    #[test]
    fn errors_name_the_key() {
        let e = SynthParams::from_toml("[device.CF]\ndamping = 3\n", "bad.toml").unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains("damping"), "{e}");
        let e = SynthParams::from_toml("[device.CF]\nbacklash_half_m = -1.0\n", "bad.toml").unwrap_err().to_string();
        assert!(e.contains("device.CF.backlash_half_m"), "{e}");
        let e = SynthParams::from_toml("[servo]\nvelocity_limit_m_per_s = 0\n", "bad.toml").unwrap_err().to_string();
        assert!(e.contains("servo.velocity_limit_m_per_s"), "{e}");
    }
}
