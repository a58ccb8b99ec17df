//! The simulator's parameter file (`schema = "benchproc-params/3"`, TOML, one per configuration):
//! what `benchproc export` writes and `benchproc simulate` reads, each value with unit, SE and provenance.
//!
//! Schema history. `/1`: the device values (`b`, `c`, `f`, `k_e`, backlash) with units, the rig's
//! transmission ratio, the VMI description or `b(omega)` table, provenance. `/2` adds what the
//! fit did *not* measure: `[device.not_identified]` (a parameter the data could not determine,
//! with the reason, so a missing `k_e` is a stated gap rather than a silent rigid device) and
//! `[assumptions]` (values the fit assumed, e.g. the flywheel's share of the Coulomb friction).
//! `/3` adds `[device.friction_share]`: that share measured (the output-error fit's, pooled), so
//! `[assumptions]` only carries it where no take determined it. This build writes `/3` and still
//! reads `/2` and `/1` (a key of a newer schema in an older file is refused with its line); any
//! other schema is refused with a message naming the readable ones.

use crate::model::VmiParams;
use crate::runname::Config;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// The schema this build writes.
pub const SCHEMA: &str = "benchproc-params/3";
/// Every schema this build reads (older ones lack the optional tables of the newer).
pub const READABLE_SCHEMAS: [&str; 3] = [SCHEMA, "benchproc-params/2", "benchproc-params/1"];
/// Device keys of the file (`[device.<key>]`), which `[device.not_identified]` may name.
pub const DEVICE_KEYS: [&str; 6] = ["b", "c", "f", "k_e", "backlash", "friction_share"];

/// One estimated value in SI (the unit is the one in the field's name), with its standard error
/// and the takes it was pooled from.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Estimate {
    pub value: f64,
    /// Standard error of the estimate, same unit; `None` when not known (e.g. a design value).
    pub se: Option<f64>,
    /// Takes (`run_id#take`) the value was pooled from; empty for design values.
    pub takes: Vec<String>,
}

impl Estimate {
    /// A value with no standard error and no takes (design data, e.g. slider springs).
    pub fn design(value: f64) -> Estimate {
        Estimate { value, se: None, takes: Vec::new() }
    }
}

/// Where the numbers came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// `env!("CARGO_PKG_VERSION")` of the benchproc that wrote the file.
    pub benchproc_version: String,
    /// When the file was written (RFC 3339, UTC).
    pub created_utc: String,
    /// What it was computed from (store path, or a description).
    pub source: String,
    /// Every take that contributed to any value.
    #[serde(default)]
    pub takes: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// The VMI flywheel description `J(gamma) = J_0 + M_s gamma^2` with its slider dynamics.
#[derive(Debug, Clone, PartialEq)]
pub struct VmiDescription {
    pub j0_kg_m2: Estimate,
    pub slider_mass_total_kg: Estimate,
    /// Per slider, N/m.
    pub spring_n_per_m: Estimate,
    /// `gamma_0`, m.
    pub spring_rest_m: Estimate,
    /// Per slider, N s/m.
    pub slider_damping_ns_per_m: Estimate,
    pub gamma_min_m: Estimate,
    pub gamma_max_m: Estimate,
}

impl VmiDescription {
    /// The shared model type.
    pub fn to_model(&self) -> VmiParams {
        VmiParams {
            j0_kg_m2: self.j0_kg_m2.value,
            slider_mass_total_kg: self.slider_mass_total_kg.value,
            spring_n_per_m: self.spring_n_per_m.value,
            spring_rest_m: self.spring_rest_m.value,
            slider_damping_ns_per_m: self.slider_damping_ns_per_m.value,
            gamma_min_m: self.gamma_min_m.value,
            gamma_max_m: self.gamma_max_m.value,
        }
    }
}

/// A binned `b(omega)` table (configuration `VF`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct InertanceTable {
    /// Bin centres of flywheel speed, rad/s, increasing.
    pub omega_rad_per_s: Vec<f64>,
    pub inertance_kg: Vec<f64>,
    /// Standard errors, kg (same length, or empty).
    pub se_kg: Vec<f64>,
}

/// Everything `benchproc export` writes for one configuration, in SI (the export command fills it
/// from the pooled fits; `write_params_file` adds units, `read_params_file` checks them).
#[derive(Debug, Clone, PartialEq)]
pub struct ExportedParams {
    pub config: Config,
    pub provenance: Provenance,
    /// Transmission ratio `G = A / n`, rad/m, the rig's (needed to turn `J` into `b`).
    pub transmission_rad_per_m: f64,
    /// Pooled inertance `b`, kg (CF, VFMax, VFMin; optional for VF).
    pub inertance_kg: Option<Estimate>,
    /// Viscous damping `c`, N s/m.
    pub damping_ns_per_m: Option<Estimate>,
    /// Coulomb friction `f = f_m + f_w`, N.
    pub friction_n: Option<Estimate>,
    /// Measured share `f_w / f` of that friction at the flywheel bearing (the rest at the motor
    /// seals), dimensionless, pooled over the configuration's takes (schema `/3`).
    pub flywheel_friction_share: Option<Estimate>,
    /// Series stiffness `k_e`, N/m.
    pub series_stiffness_n_per_m: Option<Estimate>,
    /// Full backlash dead band `2 delta`, m of terminal displacement.
    pub backlash_m: Option<Estimate>,
    /// VF: the `J(gamma)` description.
    pub vmi: Option<VmiDescription>,
    /// VF: the measured `b(omega)`.
    pub inertance_table: Option<InertanceTable>,
    /// Device parameters the fit could not determine (a key of [`DEVICE_KEYS`] -> why), e.g.
    /// `k_e` when no take of the campaign reached a measurable `b w^2 / k_e`.
    pub not_identified: BTreeMap<String, String>,
    /// Values the fit assumed rather than measured (the friction split only where
    /// `flywheel_friction_share` is not measured).
    pub assumptions: Assumptions,
}

/// What the fit assumed (schema `/2`); `None` where the file does not say (schema `/1`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Assumptions {
    /// Share `f_w / f` of the Coulomb friction acting at the flywheel bearing (the rest at the
    /// motor seals), as the fit's simulations assumed it where no take determined it (a `/2`
    /// file: always). Only matters while the backlash gap is open: engaged, the two frictions add.
    pub flywheel_friction_share: Option<f64>,
}

/// A parameter file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ParamsFileError {
    #[error("cannot read parameter file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("cannot write parameter file {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("parameter file {path}: {message}")]
    Syntax { path: PathBuf, message: String },
    #[error(
        "parameter file {path}:{line}: schema {found:?} is not known to this benchproc (it reads {:?}); \
         a newer schema needs a newer benchproc",
        READABLE_SCHEMAS
    )]
    Schema { path: PathBuf, line: usize, found: String },
    #[error("parameter file {path}:{line}: key {key}: unit {found:?} is not known; expected one of {expected:?}")]
    Unit { path: PathBuf, line: usize, key: String, found: String, expected: Vec<&'static str> },
    #[error("parameter file {path}: key {key} is required for configuration {config}")]
    Missing { path: PathBuf, key: String, config: Config },
    #[error("parameter file {path}:{line}: key {key}: {message}")]
    Invalid { path: PathBuf, line: usize, key: String, message: String },
}

// ---- the file as written (units as strings) ----

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawQuantity {
    value: f64,
    unit: Spanned<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    se: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    takes: Vec<String>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDevice {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    b: Option<RawQuantity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    c: Option<RawQuantity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    f: Option<RawQuantity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    k_e: Option<RawQuantity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    backlash: Option<RawQuantity>,
    /// Schema /3: the measured share `f_w / f`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    friction_share: Option<RawQuantity>,
    /// Schema /2: device key -> why the fit could not determine it.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    not_identified: BTreeMap<String, Spanned<String>>,
}

/// A dimensionless assumed value with its explanation.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAssumed {
    value: Spanned<f64>,
    unit: Spanned<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    note: Option<String>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAssumptions {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    flywheel_friction_share: Option<RawAssumed>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRig {
    transmission: RawQuantity,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVmi {
    j0: RawQuantity,
    slider_mass_total: RawQuantity,
    slider_spring: RawQuantity,
    slider_rest: RawQuantity,
    slider_damping: RawQuantity,
    gamma_min: RawQuantity,
    gamma_max: RawQuantity,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTable {
    omega_unit: Spanned<String>,
    b_unit: Spanned<String>,
    omega: Vec<f64>,
    b: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    se: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    schema: Spanned<String>,
    config: Spanned<String>,
    provenance: Provenance,
    rig: RawRig,
    #[serde(default)]
    device: RawDevice,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vmi: Option<RawVmi>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    b_omega: Option<RawTable>,
    /// Schema /2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    assumptions: Option<RawAssumptions>,
}

/// Known units per quantity kind: (spelling, factor to SI). The first spelling is what we write.
const UNITS_KG: &[(&str, f64)] = &[("kg", 1.0)];
const UNITS_KG_M2: &[(&str, f64)] = &[("kg m^2", 1.0), ("kg*m^2", 1.0), ("kg m2", 1.0)];
const UNITS_NS_PER_M: &[(&str, f64)] = &[("N s/m", 1.0), ("N*s/m", 1.0), ("Ns/m", 1.0)];
const UNITS_N: &[(&str, f64)] = &[("N", 1.0)];
const UNITS_N_PER_M: &[(&str, f64)] = &[("N/m", 1.0)];
const UNITS_LENGTH: &[(&str, f64)] = &[("m", 1.0), ("mm", 1e-3)];
const UNITS_BACKLASH: &[(&str, f64)] = &[("mm", 1e-3), ("m", 1.0)];
const UNITS_RAD_PER_M: &[(&str, f64)] = &[("rad/m", 1.0)];
const UNITS_RAD_PER_S: &[(&str, f64)] = &[("rad/s", 1.0)];
const UNITS_SHARE: &[(&str, f64)] = &[("1", 1.0), ("%", 0.01)];

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].bytes().filter(|&c| c == b'\n').count() + 1
}

struct Reader<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Reader<'_> {
    fn factor(&self, key: &str, unit: &Spanned<String>, known: &[(&'static str, f64)]) -> Result<f64, ParamsFileError> {
        known.iter().find(|(u, _)| *u == unit.get_ref().trim()).map(|(_, f)| *f).ok_or_else(|| ParamsFileError::Unit {
            path: self.path.to_path_buf(),
            line: line_of(self.text, unit.span().start),
            key: key.to_string(),
            found: unit.get_ref().clone(),
            expected: known.iter().map(|(u, _)| *u).collect(),
        })
    }

    fn estimate(
        &self,
        key: &str,
        q: &RawQuantity,
        known: &[(&'static str, f64)],
        non_negative: bool,
    ) -> Result<Estimate, ParamsFileError> {
        let k = self.factor(key, &q.unit, known)?;
        let bad = !q.value.is_finite()
            || (non_negative && q.value < 0.0)
            || q.se.is_some_and(|s| !(s.is_finite() && s >= 0.0));
        if bad {
            return Err(ParamsFileError::Invalid {
                path: self.path.to_path_buf(),
                line: line_of(self.text, q.unit.span().start),
                key: key.to_string(),
                message: format!(
                    "value {} / se {:?} must be finite{}",
                    q.value,
                    q.se,
                    if non_negative { " and non-negative" } else { "" }
                ),
            });
        }
        Ok(Estimate { value: q.value * k, se: q.se.map(|s| s * k), takes: q.takes.clone() })
    }

    fn opt(
        &self,
        key: &str,
        q: &Option<RawQuantity>,
        known: &[(&'static str, f64)],
    ) -> Result<Option<Estimate>, ParamsFileError> {
        q.as_ref().map(|q| self.estimate(key, q, known, true)).transpose()
    }
}

/// Read and check a parameter file: known schema, known configuration, known units, required keys.
pub fn read_params_file(path: &Path) -> Result<ExportedParams, ParamsFileError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| ParamsFileError::Read { path: path.to_path_buf(), source })?;
    parse_params(path, &text)
}

/// `read_params_file` on text already read (`path` only names it in messages).
pub fn parse_params(path: &Path, text: &str) -> Result<ExportedParams, ParamsFileError> {
    // The schema is checked before the rest, so a file of a newer schema says so instead of
    // failing on its first unknown key.
    #[derive(Deserialize)]
    struct SchemaOnly {
        schema: Option<Spanned<String>>,
    }
    let syntax = |e: toml::de::Error| ParamsFileError::Syntax { path: path.to_path_buf(), message: e.to_string() };
    let head: SchemaOnly = toml::from_str(text).map_err(syntax)?;
    let (version_1, version_2) = match head.schema {
        None => {
            return Err(ParamsFileError::Schema { path: path.to_path_buf(), line: 1, found: "(no schema key)".into() });
        }
        Some(s) if !READABLE_SCHEMAS.contains(&s.get_ref().as_str()) => {
            return Err(ParamsFileError::Schema {
                path: path.to_path_buf(),
                line: line_of(text, s.span().start),
                found: s.get_ref().clone(),
            });
        }
        Some(s) => (s.get_ref() == "benchproc-params/1", s.get_ref() == "benchproc-params/2"),
    };
    let raw: RawFile = toml::from_str(text).map_err(syntax)?;
    let invalid = |offset: usize, key: &str, message: String| ParamsFileError::Invalid {
        path: path.to_path_buf(),
        line: line_of(text, offset),
        key: key.to_string(),
        message,
    };
    if version_1 {
        // The tables of /2 in a file that says /1: its writer and this reader disagree.
        if let Some(why) = raw.device.not_identified.values().next() {
            return Err(invalid(
                why.span().start,
                "device.not_identified",
                "needs schema \"benchproc-params/2\" (the file says /1)".into(),
            ));
        }
        if let Some(a) = raw.assumptions.as_ref().and_then(|a| a.flywheel_friction_share.as_ref()) {
            return Err(invalid(
                a.unit.span().start,
                "assumptions",
                "needs schema \"benchproc-params/2\" (the file says /1)".into(),
            ));
        }
    }
    if version_1 || version_2 {
        // The measured split of /3 in an older file.
        if let Some(q) = &raw.device.friction_share {
            return Err(invalid(
                q.unit.span().start,
                "device.friction_share",
                format!("needs schema \"benchproc-params/3\" (the file says /{})", if version_1 { 1 } else { 2 }),
            ));
        }
    }
    let r = Reader { path, text };
    let config =
        Config::parse(raw.config.get_ref()).filter(|c| *c != Config::Enco).ok_or_else(|| ParamsFileError::Invalid {
            path: path.to_path_buf(),
            line: line_of(text, raw.config.span().start),
            key: "config".into(),
            message: format!("{:?} is not a flywheel configuration (CF, VF, VFMax, VFMin)", raw.config.get_ref()),
        })?;
    let transmission = r.estimate("rig.transmission", &raw.rig.transmission, UNITS_RAD_PER_M, true)?.value;
    let d = &raw.device;
    let mut not_identified = BTreeMap::new();
    for (k, why) in &d.not_identified {
        if !DEVICE_KEYS.contains(&k.as_str()) {
            return Err(invalid(
                why.span().start,
                "device.not_identified",
                format!("{k:?} is not a device key; expected one of {DEVICE_KEYS:?}"),
            ));
        }
        let given = match k.as_str() {
            "b" => d.b.is_some(),
            "c" => d.c.is_some(),
            "f" => d.f.is_some(),
            "k_e" => d.k_e.is_some(),
            "friction_share" => d.friction_share.is_some(),
            _ => d.backlash.is_some(),
        };
        if given {
            return Err(invalid(
                why.span().start,
                "device.not_identified",
                format!("{k} is given a value in [device.{k}] and listed as not identified"),
            ));
        }
        not_identified.insert(k.clone(), why.get_ref().clone());
    }
    let mut assumptions = Assumptions::default();
    if let Some(a) = raw.assumptions.as_ref().and_then(|a| a.flywheel_friction_share.as_ref()) {
        let k = r.factor("assumptions.flywheel_friction_share", &a.unit, UNITS_SHARE)?;
        let share = *a.value.get_ref() * k;
        if !(0.0..=1.0).contains(&share) {
            return Err(invalid(
                a.value.span().start,
                "assumptions.flywheel_friction_share",
                format!("{share} must be a share between 0 and 1"),
            ));
        }
        assumptions.flywheel_friction_share = Some(share);
    }
    let vmi = match &raw.vmi {
        None => None,
        Some(v) => Some(VmiDescription {
            j0_kg_m2: r.estimate("vmi.j0", &v.j0, UNITS_KG_M2, true)?,
            slider_mass_total_kg: r.estimate("vmi.slider_mass_total", &v.slider_mass_total, UNITS_KG, true)?,
            spring_n_per_m: r.estimate("vmi.slider_spring", &v.slider_spring, UNITS_N_PER_M, true)?,
            spring_rest_m: r.estimate("vmi.slider_rest", &v.slider_rest, UNITS_LENGTH, true)?,
            slider_damping_ns_per_m: r.estimate("vmi.slider_damping", &v.slider_damping, UNITS_NS_PER_M, true)?,
            gamma_min_m: r.estimate("vmi.gamma_min", &v.gamma_min, UNITS_LENGTH, true)?,
            gamma_max_m: r.estimate("vmi.gamma_max", &v.gamma_max, UNITS_LENGTH, true)?,
        }),
    };
    let table = match &raw.b_omega {
        None => None,
        Some(t) => {
            let kw = r.factor("b_omega.omega_unit", &t.omega_unit, UNITS_RAD_PER_S)?;
            let kb = r.factor("b_omega.b_unit", &t.b_unit, UNITS_KG)?;
            let ok = t.omega.len() >= 2
                && t.omega.len() == t.b.len()
                && (t.se.is_empty() || t.se.len() == t.b.len())
                && t.omega.windows(2).all(|w| w[0] < w[1])
                && t.b.iter().all(|b| b.is_finite() && *b >= 0.0);
            if !ok {
                return Err(ParamsFileError::Invalid {
                    path: path.to_path_buf(),
                    line: line_of(text, t.omega_unit.span().start),
                    key: "b_omega".into(),
                    message: "needs >= 2 bins, omega increasing, b non-negative, se empty or as long as b".into(),
                });
            }
            Some(InertanceTable {
                omega_rad_per_s: t.omega.iter().map(|w| w * kw).collect(),
                inertance_kg: t.b.iter().map(|b| b * kb).collect(),
                se_kg: t.se.iter().map(|s| s * kb).collect(),
            })
        }
    };
    let flywheel_friction_share = r.opt("device.friction_share", &d.friction_share, UNITS_SHARE)?;
    if let (Some(e), Some(q)) = (&flywheel_friction_share, &d.friction_share)
        && e.value > 1.0
    {
        return Err(invalid(
            q.unit.span().start,
            "device.friction_share",
            format!("{} must be a share between 0 and 1", e.value),
        ));
    }
    let out = ExportedParams {
        config,
        provenance: raw.provenance.clone(),
        transmission_rad_per_m: transmission,
        inertance_kg: r.opt("device.b", &d.b, UNITS_KG)?,
        damping_ns_per_m: r.opt("device.c", &d.c, UNITS_NS_PER_M)?,
        friction_n: r.opt("device.f", &d.f, UNITS_N)?,
        flywheel_friction_share,
        series_stiffness_n_per_m: r.opt("device.k_e", &d.k_e, UNITS_N_PER_M)?,
        backlash_m: r.opt("device.backlash", &d.backlash, UNITS_BACKLASH)?,
        vmi,
        inertance_table: table,
        not_identified,
        assumptions,
    };
    let missing = |key: &str| ParamsFileError::Missing { path: path.to_path_buf(), key: key.into(), config };
    match config {
        Config::VF if out.vmi.is_none() && out.inertance_table.is_none() => return Err(missing("vmi or b_omega")),
        Config::CF | Config::VFMax | Config::VFMin if out.inertance_kg.is_none() => return Err(missing("device.b")),
        _ => {}
    }
    Ok(out)
}

fn quantity(e: &Estimate, units: &[(&'static str, f64)]) -> RawQuantity {
    let (unit, k) = units[0];
    RawQuantity {
        value: e.value / k,
        unit: Spanned::new(0..0, unit.to_string()),
        se: e.se.map(|s| s / k),
        takes: e.takes.clone(),
    }
}

/// Render the file text (deterministic for the same parameters).
pub fn render_params(p: &ExportedParams) -> Result<String, toml::ser::Error> {
    let raw = RawFile {
        schema: Spanned::new(0..0, SCHEMA.to_string()),
        config: Spanned::new(0..0, p.config.as_str().to_string()),
        provenance: p.provenance.clone(),
        rig: RawRig { transmission: quantity(&Estimate::design(p.transmission_rad_per_m), UNITS_RAD_PER_M) },
        device: RawDevice {
            b: p.inertance_kg.as_ref().map(|e| quantity(e, UNITS_KG)),
            c: p.damping_ns_per_m.as_ref().map(|e| quantity(e, UNITS_NS_PER_M)),
            f: p.friction_n.as_ref().map(|e| quantity(e, UNITS_N)),
            k_e: p.series_stiffness_n_per_m.as_ref().map(|e| quantity(e, UNITS_N_PER_M)),
            backlash: p.backlash_m.as_ref().map(|e| quantity(e, UNITS_BACKLASH)),
            friction_share: p.flywheel_friction_share.as_ref().map(|e| quantity(e, UNITS_SHARE)),
            not_identified: p.not_identified.iter().map(|(k, v)| (k.clone(), Spanned::new(0..0, v.clone()))).collect(),
        },
        vmi: p.vmi.as_ref().map(|v| RawVmi {
            j0: quantity(&v.j0_kg_m2, UNITS_KG_M2),
            slider_mass_total: quantity(&v.slider_mass_total_kg, UNITS_KG),
            slider_spring: quantity(&v.spring_n_per_m, UNITS_N_PER_M),
            slider_rest: quantity(&v.spring_rest_m, UNITS_LENGTH),
            slider_damping: quantity(&v.slider_damping_ns_per_m, UNITS_NS_PER_M),
            gamma_min: quantity(&v.gamma_min_m, UNITS_LENGTH),
            gamma_max: quantity(&v.gamma_max_m, UNITS_LENGTH),
        }),
        b_omega: p.inertance_table.as_ref().map(|t| RawTable {
            omega_unit: Spanned::new(0..0, "rad/s".into()),
            b_unit: Spanned::new(0..0, "kg".into()),
            omega: t.omega_rad_per_s.clone(),
            b: t.inertance_kg.clone(),
            se: t.se_kg.clone(),
        }),
        assumptions: p.assumptions.flywheel_friction_share.map(|share| RawAssumptions {
            flywheel_friction_share: Some(RawAssumed {
                value: Spanned::new(0..0, share),
                unit: Spanned::new(0..0, UNITS_SHARE[0].0.to_string()),
                note: Some(
                    "share f_w / f of the Coulomb friction at the flywheel bearing (the rest at the motor seals), \
                     the fit's default, not measured: no good take determined it ([device.not_identified] says why), \
                     written so that the simulator has a value (it only matters while the backlash gap is open)"
                        .to_string(),
                ),
            }),
        }),
    };
    let body = toml::to_string(&raw)?;
    Ok(format!(
        "# benchproc simulator parameters: one flywheel configuration. Values in the unit beside them,\n\
         # se = standard error of the estimate, takes = the takes it was pooled from.\n{body}"
    ))
}

/// Write the file atomically (temporary name, then rename).
pub fn write_params_file(path: &Path, p: &ExportedParams) -> Result<(), ParamsFileError> {
    let text =
        render_params(p).map_err(|e| ParamsFileError::Syntax { path: path.to_path_buf(), message: e.to_string() })?;
    let tmp = path.with_extension("toml.tmp");
    let write_err = |source| ParamsFileError::Write { path: path.to_path_buf(), source };
    std::fs::write(&tmp, text).map_err(write_err)?;
    std::fs::rename(&tmp, path).map_err(write_err)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn sample_cf() -> ExportedParams {
        ExportedParams {
            config: Config::CF,
            provenance: Provenance {
                benchproc_version: "0.1.0".into(),
                created_utc: "2026-12-13T08:00:00Z".into(),
                source: "store ./store".into(),
                takes: vec!["CF-sin3-1#1".into(), "CF-sin8-2#1".into()],
                note: None,
            },
            transmission_rad_per_m: 721.55,
            inertance_kg: Some(Estimate { value: 364.7, se: Some(1.3), takes: vec!["CF-sin8-2#1".into()] }),
            damping_ns_per_m: Some(Estimate { value: 820.0, se: Some(15.0), takes: vec![] }),
            friction_n: Some(Estimate { value: 42.0, se: Some(2.0), takes: vec![] }),
            flywheel_friction_share: None,
            series_stiffness_n_per_m: Some(Estimate { value: 2.4e6, se: Some(1e5), takes: vec![] }),
            backlash_m: Some(Estimate { value: 0.25e-3, se: Some(0.01e-3), takes: vec![] }),
            vmi: None,
            inertance_table: None,
            not_identified: BTreeMap::new(),
            assumptions: Assumptions { flywheel_friction_share: Some(0.15) },
        }
    }

    /// `sample_cf` with the friction split measured (schema /3) instead of assumed.
    pub(crate) fn sample_cf_measured() -> ExportedParams {
        ExportedParams {
            flywheel_friction_share: Some(Estimate {
                value: 0.1667,
                se: Some(0.0042),
                takes: vec!["CF-sin3-1#1".into(), "CF-sin8-2#1".into()],
            }),
            assumptions: Assumptions::default(),
            ..sample_cf()
        }
    }

    pub(crate) fn sample_vf() -> ExportedParams {
        ExportedParams {
            config: Config::VF,
            inertance_kg: None,
            vmi: Some(VmiDescription {
                j0_kg_m2: Estimate { value: 8.2e-4, se: Some(0.1e-4), takes: vec!["VF-sin8-2#1".into()] },
                slider_mass_total_kg: Estimate::design(0.140),
                spring_n_per_m: Estimate::design(200.0),
                spring_rest_m: Estimate::design(0.0225),
                slider_damping_ns_per_m: Estimate::design(24.0),
                gamma_min_m: Estimate::design(0.0225),
                gamma_max_m: Estimate::design(0.0375),
            }),
            inertance_table: Some(InertanceTable {
                omega_rad_per_s: vec![10.0, 50.0, 100.0],
                inertance_kg: vec![470.0, 500.0, 530.0],
                se_kg: vec![3.0, 2.0, 4.0],
            }),
            series_stiffness_n_per_m: None,
            not_identified: [("k_e".to_string(), "no take shows it".to_string())].into_iter().collect(),
            ..sample_cf()
        }
    }

    #[test]
    fn round_trip_preserves_every_value() {
        let dir = tempfile::tempdir().unwrap();
        for p in [sample_cf(), sample_vf(), sample_cf_measured()] {
            let path = dir.path().join(format!("{}.toml", p.config));
            write_params_file(&path, &p).unwrap();
            let back = read_params_file(&path).unwrap();
            // mm <-> m conversion of the backlash may cost a rounding
            let mut back_fixed = back.clone();
            if let (Some(a), Some(b)) = (&mut back_fixed.backlash_m, &p.backlash_m) {
                assert!((a.value - b.value).abs() < 1e-15);
                a.value = b.value;
                a.se = b.se;
            }
            assert_eq!(back_fixed, p);
            // and writing again gives the same bytes
            assert_eq!(render_params(&back).unwrap(), render_params(&p).unwrap());
        }
    }

    fn parse(text: &str) -> Result<ExportedParams, ParamsFileError> {
        parse_params(Path::new("CF.toml"), text)
    }

    #[test]
    fn inertance_in_grams_is_refused_naming_file_line_and_key() {
        let text = render_params(&sample_cf()).unwrap().replace("unit = \"kg\"", "unit = \"g\"");
        let err = parse(&text).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, ParamsFileError::Unit { .. }), "{msg}");
        assert!(
            msg.contains("CF.toml:") && msg.contains("device.b") && msg.contains("\"g\"") && msg.contains("\"kg\""),
            "{msg}"
        );
        let line: usize = msg.split(':').nth(1).unwrap().trim().parse().unwrap();
        assert!(text.lines().nth(line - 1).unwrap().contains("unit = \"g\""), "line {line} of\n{text}");
    }

    #[test]
    fn unknown_schema_and_missing_keys_are_refused() {
        let text = render_params(&sample_cf()).unwrap();
        let newer = text.replace(SCHEMA, "benchproc-params/4");
        let err = parse(&newer).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, ParamsFileError::Schema { .. }), "{msg}");
        assert!(
            msg.contains("CF.toml:3:") && msg.contains("benchproc-params/4") && msg.contains("benchproc-params/3"),
            "{msg}"
        );
        assert!(msg.contains("benchproc-params/2"), "{msg}");
        assert!(msg.contains("benchproc-params/1") && msg.contains("newer benchproc"), "{msg}");
        let none = text.replace(&format!("schema = \"{SCHEMA}\""), "");
        assert!(parse(&none).unwrap_err().to_string().contains("no schema key"));
        let typo = text.replace("[device.k_e]", "[device.k_ee]");
        let msg = parse(&typo).unwrap_err().to_string();
        assert!(msg.contains("k_ee"), "{msg}");
        let mut no_b = sample_cf();
        no_b.inertance_kg = None;
        let msg = parse(&render_params(&no_b).unwrap()).unwrap_err().to_string();
        assert!(msg.contains("device.b") && msg.contains("CF"), "{msg}");
        let enco = text.replace("config = \"CF\"", "config = \"Enco\"");
        assert!(parse(&enco).unwrap_err().to_string().contains("not a flywheel configuration"));
    }

    #[test]
    fn backlash_in_mm_and_m_mean_the_same() {
        let text = render_params(&sample_cf()).unwrap();
        assert!(text.contains("unit = \"mm\""), "{text}");
        let a = parse(&text).unwrap().backlash_m.unwrap().value;
        let in_m = text.replace("value = 0.25\nunit = \"mm\"", "value = 0.00025\nunit = \"m\"");
        assert_ne!(in_m, text, "replacement must apply:\n{text}");
        let b = parse(&in_m).unwrap().backlash_m.unwrap().value;
        assert!((a - b).abs() < 1e-15 && (a - 0.25e-3).abs() < 1e-15);
    }

    #[test]
    fn schema_1_files_still_read_without_assumptions() {
        // A /1 file as the simulator of that schema wrote it: no [assumptions], no
        // [device.not_identified]; read as "nothing assumed, nothing stated missing".
        let mut p = sample_cf();
        p.assumptions = Assumptions::default();
        let text = render_params(&p).unwrap().replace(SCHEMA, "benchproc-params/1");
        assert!(!text.contains("assumptions") && !text.contains("not_identified"), "{text}");
        assert_eq!(parse(&text).unwrap(), p);
        // ... but a /1 file cannot carry the /2 tables.
        let v2 = render_params(&sample_vf()).unwrap().replace(SCHEMA, "benchproc-params/1");
        let msg = parse_params(Path::new("VF.toml"), &v2).unwrap_err().to_string();
        assert!(msg.contains("not_identified") && msg.contains("benchproc-params/2"), "{msg}");
    }

    #[test]
    fn measured_split_is_written_and_needs_schema_3() {
        let text = render_params(&sample_cf_measured()).unwrap();
        assert!(text.contains("[device.friction_share]\nvalue = 0.1667\nunit = \"1\"\nse = 0.0042\n"), "{text}");
        assert!(!text.contains("[assumptions"), "measured, so not assumed:\n{text}");
        // Percent means the same share.
        let pct = text.replace("value = 0.1667\nunit = \"1\"\nse = 0.0042", "value = 16.67\nunit = \"%\"\nse = 0.42");
        assert_ne!(pct, text);
        let e = parse(&pct).unwrap().flywheel_friction_share.unwrap();
        assert!((e.value - 0.1667).abs() < 1e-15 && (e.se.unwrap() - 0.0042).abs() < 1e-15, "{e:?}");
        // Above one, named with its line.
        let bad = text.replace("value = 0.1667\nunit = \"1\"", "value = 1.667\nunit = \"1\"");
        let msg = parse(&bad).unwrap_err().to_string();
        let line: usize = msg.split(':').nth(1).unwrap().trim().parse().unwrap();
        assert!(msg.contains("device.friction_share") && msg.contains("between 0 and 1"), "{msg}");
        assert!(bad.lines().nth(line - 1).unwrap().starts_with("unit = "), "line {line}: {msg}\n{bad}");
        // A /2 (or /1) file cannot carry it: the error names the file, the line of the table and the key.
        let unit_line = 1 + text.lines().position(|l| l == "[device.friction_share]").unwrap() + 2;
        for old in ["benchproc-params/2", "benchproc-params/1"] {
            let older = text.replace(SCHEMA, old);
            let err = parse(&older).unwrap_err();
            let msg = err.to_string();
            assert!(matches!(err, ParamsFileError::Invalid { .. }), "{msg}");
            assert!(
                msg.starts_with(&format!(
                    "parameter file CF.toml:{unit_line}: key device.friction_share: needs schema \"benchproc-params/3\""
                )),
                "{msg}"
            );
            assert!(msg.contains(&format!("the file says /{}", &old[old.len() - 1..])), "{msg}");
            assert_eq!(older.lines().nth(unit_line - 1).unwrap(), "unit = \"1\"", "{older}");
        }
        // Measured and listed as not identified at once.
        let both = format!("{text}\n[device.not_identified]\nfriction_share = \"why\"\n");
        let msg = parse(&both).unwrap_err().to_string();
        assert!(msg.contains("friction_share is given a value"), "{msg}");
    }

    #[test]
    fn assumptions_and_gaps_are_written_and_checked() {
        let text = render_params(&sample_cf()).unwrap();
        assert!(text.contains("[assumptions.flywheel_friction_share]\nvalue = 0.15\nunit = \"1\""), "{text}");
        let vf = render_params(&sample_vf()).unwrap();
        assert!(vf.contains("[device.not_identified]\nk_e = \"no take shows it\""), "{vf}");
        // Percent means the same share.
        let pct = text.replace("value = 0.15\nunit = \"1\"", "value = 15.0\nunit = \"%\"");
        assert_ne!(pct, text);
        assert!((parse(&pct).unwrap().assumptions.flywheel_friction_share.unwrap() - 0.15).abs() < 1e-15);
        // A share outside [0, 1], named with its line.
        let bad = text.replace("value = 0.15\nunit = \"1\"", "value = 1.5\nunit = \"1\"");
        let msg = parse(&bad).unwrap_err().to_string();
        let line: usize = msg.split(':').nth(1).unwrap().trim().parse().unwrap();
        assert!(msg.contains("flywheel_friction_share") && bad.lines().nth(line - 1).unwrap().contains("1.5"), "{msg}");
        // A gap for a parameter that also has a value, or for an unknown key.
        let both = format!("{text}\n[device.not_identified]\nk_e = \"why\"\n");
        let msg = parse(&both).unwrap_err().to_string();
        assert!(msg.contains("k_e is given a value"), "{msg}");
        let unknown = vf.replace("k_e = \"no take", "stiffness = \"no take");
        let msg = parse_params(Path::new("VF.toml"), &unknown).unwrap_err().to_string();
        assert!(msg.contains("\"stiffness\" is not a device key"), "{msg}");
    }
}
