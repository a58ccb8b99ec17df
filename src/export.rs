//! `benchproc export`: the pooled fit results of a store as simulator parameter files, one TOML
//! per configuration (CF, VF, VFMax, VFMin), each value with unit, standard error and provenance.

use anyhow::Context;
use polars::prelude::*;

use crate::store::parquet_io::{opt_f64_column, str_column};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::cli::{GlobalOpts, Outcome};
use crate::rig::RigConfig;
use crate::runname::Config;
use crate::store::{DEFAULT_STORE, Store};

/// The parameter-file schema the export writes (defined with the simulator that reads it).
pub use crate::sim::params_file::{
    Estimate, ExportedParams, InertanceTable, Provenance, VmiDescription, read_params_file, write_params_file,
};

/// Write simulator parameter files (`<OUT>/CF.toml`, `VF.toml`, `VFMax.toml`, `VFMin.toml`) from
/// the pooled fits of a store: inertance (or for VF the measured `b(omega)`), damping, friction,
/// series stiffness and backlash, each with unit, standard error and the takes it came from.
///
/// Run `benchproc fit` first. Example: `benchproc export --store store/ --out params/`
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Store to read [default: ./store].
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Folder for the parameter files [default: <store>/params].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rig configuration (TOML): the transmission ratio G = A/n written with the parameters.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Time stamp written as provenance (RFC 3339) [default: now, UTC].
    #[arg(long)]
    pub created: Option<String>,
}

/// What `export` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ExportSummary {
    pub files: Vec<String>,
    /// Configurations without any usable take (no file written).
    pub skipped: Vec<String>,
}


/// Precision-weighted mean of per-take estimates (value, se, take label).
fn weighted(values: &[(f64, f64, String)]) -> Option<Estimate> {
    let good: Vec<&(f64, f64, String)> = values.iter().filter(|(v, s, _)| v.is_finite() && s.is_finite() && *s > 0.0).collect();
    if good.is_empty() {
        return None;
    }
    let w: f64 = good.iter().map(|(_, s, _)| 1.0 / (s * s)).sum();
    let mean = good.iter().map(|(v, s, _)| v / (s * s)).sum::<f64>() / w;
    Some(Estimate { value: mean, se: Some(w.sqrt().recip()), takes: good.iter().map(|(_, _, t)| t.clone()).collect() })
}

/// Build the parameter sets of every configuration from the store's fit tables.
pub fn exported_params(store: &Store, rig: &RigConfig, created: &str) -> anyhow::Result<Vec<ExportedParams>> {
    let fits = store.read_parquet("fits.parquet").context("no fits in the store: run `benchproc fit` first")?;
    let pooled = store.read_parquet("pooled.parquet").context("no pooled fits in the store: run `benchproc fit` first")?;
    let b_omega = store.read_parquet("b_omega.parquet").ok();

    // Pooled values: (config, parameter) -> (value, se, n_takes).
    let (pc, pp, pv, ps) =
        (str_column(&pooled, "config"), str_column(&pooled, "parameter"), opt_f64_column(&pooled, "value"), opt_f64_column(&pooled, "se"));
    let mut pooled_map: BTreeMap<(String, String), (f64, f64)> = BTreeMap::new();
    for i in 0..pooled.height() {
        if let (Some(v), Some(s)) = (pv[i], ps[i]) {
            pooled_map.insert((pc[i].clone(), pp[i].clone()), (v, s));
        }
    }

    let run_id = str_column(&fits, "run_id");
    let config = str_column(&fits, "config");
    let status = str_column(&fits, "status");
    let take = opt_f64_column(&fits, "take");
    let cols = ["b_kg", "b_se", "c_ns_per_m", "c_se", "f_n", "f_se"];
    let v: BTreeMap<&str, Vec<Option<f64>>> = cols.iter().map(|c| (*c, opt_f64_column(&fits, c))).collect();
    let label = |i: usize| format!("{}#{}", run_id[i], take[i].map_or(1, |t| t as u32));

    let g = rig.constants.transmission_rad_per_m();
    let version = env!("CARGO_PKG_VERSION");
    let mut out = Vec::new();
    for cfg in [Config::CF, Config::VF, Config::VFMax, Config::VFMin] {
        let rows: Vec<usize> =
            (0..fits.height()).filter(|&i| config[i] == cfg.as_str() && status[i] != "failed").collect();
        let est = |value: &str, se: &str| -> Option<Estimate> {
            weighted(
                &rows
                    .iter()
                    .filter_map(|&i| Some((v[value][i]?, v[se][i]?, label(i))))
                    .collect::<Vec<_>>(),
            )
        };
        let damping = est("c_ns_per_m", "c_se");
        let friction = est("f_n", "f_se");
        let takes_b: Vec<String> = rows.iter().filter(|&&i| v["b_kg"][i].is_some()).map(|&i| label(i)).collect();
        let inertance = pooled_map
            .get(&(cfg.as_str().to_string(), "b_kg".to_string()))
            .map(|&(value, se)| Estimate { value, se: Some(se), takes: takes_b.clone() });
        if inertance.is_none() && damping.is_none() && friction.is_none() {
            continue;
        }
        let device_wide = |param: &str, scale: f64| -> Option<Estimate> {
            let (value, se) = pooled_map
                .get(&(cfg.as_str().to_string(), param.to_string()))
                .or_else(|| pooled_map.get(&("all".to_string(), param.to_string())))?;
            Some(Estimate { value: value * scale, se: Some(se * scale), takes: Vec::new() })
        };
        let inertance_table = if cfg == Config::VF { b_omega.as_ref().and_then(pooled_b_omega) } else { None };
        // A free VMI flywheel is described by its b(omega); without one there is nothing to simulate.
        if cfg == Config::VF && inertance_table.is_none() {
            continue;
        }
        let mut all_takes: Vec<String> = rows.iter().map(|&i| label(i)).collect();
        all_takes.sort();
        out.push(ExportedParams {
            config: cfg,
            provenance: Provenance {
                benchproc_version: version.to_string(),
                created_utc: created.to_string(),
                source: format!("benchproc fit, store {}", store.root.display()),
                takes: all_takes,
                note: Some(
                    "b pooled over the configuration's good takes (precision-weighted, consistency-checked); \
                     c and f precision-weighted means of the per-take fits; k_e and backlash device-wide"
                        .to_string(),
                ),
            },
            transmission_rad_per_m: g,
            inertance_kg: inertance,
            damping_ns_per_m: damping,
            friction_n: friction,
            series_stiffness_n_per_m: device_wide("k_e_n_per_m", 1.0),
            backlash_m: device_wide("backlash_mm", 1e-3),
            vmi: None,
            inertance_table,
        });
    }
    Ok(out)
}

/// The VF `b(omega)` bins of all takes merged into one table: bins of equal speed pooled by
/// precision weighting (bins of different takes share centres when the fitter uses a fixed grid;
/// otherwise each bin stays its own row), sorted by speed.
fn pooled_b_omega(df: &DataFrame) -> Option<InertanceTable> {
    let (w, b, s) = (opt_f64_column(df, "omega_rad_s"), opt_f64_column(df, "b_kg"), opt_f64_column(df, "b_se"));
    let mut bins: BTreeMap<i64, Vec<(f64, f64, f64)>> = BTreeMap::new();
    for i in 0..df.height() {
        if let (Some(w), Some(b), Some(s)) = (w[i], b[i], s[i])
            && s > 0.0
        {
            bins.entry((w * 1e6).round() as i64).or_default().push((w, b, s));
        }
    }
    // The simulator reads a table of at least two bins with b >= 0.
    if bins.len() < 2 || bins.values().flatten().any(|(_, b, _)| *b < 0.0) {
        return None;
    }
    let mut t = InertanceTable::default();
    for v in bins.values() {
        let wsum: f64 = v.iter().map(|(_, _, s)| 1.0 / (s * s)).sum();
        t.omega_rad_per_s.push(v[0].0);
        t.inertance_kg.push(v.iter().map(|(_, b, s)| b / (s * s)).sum::<f64>() / wsum);
        t.se_kg.push(wsum.sqrt().recip());
    }
    Some(t)
}

/// Current UTC time as RFC 3339 (seconds), without a date-time crate.
pub fn now_utc_rfc3339() -> String {
    rfc3339(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0))
}

/// Seconds since the epoch as RFC 3339 UTC.
pub fn rfc3339(secs: u64) -> String {
    let (y, m, d, hh, mm, ss) = crate::synth::clock::civil(secs as f64);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{:02}Z", ss as u64)
}

/// Write one parameter file per configuration into `dir`.
pub fn export(store: &Store, rig: &RigConfig, dir: &Path, created: &str) -> anyhow::Result<ExportSummary> {
    let params = exported_params(store, rig, created)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut files = Vec::new();
    for p in &params {
        let path = dir.join(format!("{}.toml", p.config));
        write_params_file(&path, p)?;
        files.push(path.display().to_string());
    }
    let written: Vec<Config> = params.iter().map(|p| p.config).collect();
    let skipped = [Config::CF, Config::VF, Config::VFMax, Config::VFMin]
        .into_iter()
        .filter(|c| !written.contains(c))
        .map(|c| c.to_string())
        .collect();
    Ok(ExportSummary { files, skipped })
}

/// `benchproc export`.
pub fn run_cli(args: ExportArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let root = args.store.clone().unwrap_or_else(|| PathBuf::from(DEFAULT_STORE));
    let store = Store::open(&root)?;
    let rig = crate::rig::RigConfig::load_or_default(args.rig.as_deref())?;
    let dir = args.out.clone().unwrap_or_else(|| store.path("params"));
    let created = args.created.clone().unwrap_or_else(now_utc_rfc3339);
    let summary = export(&store, &rig, &dir, &created)?;
    if g.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !g.quiet {
        println!("export: {} parameter files in {}", summary.files.len(), dir.display());
        for f in &summary.files {
            println!("  {f}");
        }
        if !summary.skipped.is_empty() {
            println!("  no usable takes for: {}", summary.skipped.join(", "));
        }
    }
    Ok(Outcome::Clean)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_mean_and_error_by_hand() {
        // (10 +- 1, 20 +- 2): weights 1 and 1/4 -> mean (10 + 5) / 1.25 = 12, se = 1/sqrt(1.25).
        let e = weighted(&[(10.0, 1.0, "a".into()), (20.0, 2.0, "b".into())]).unwrap();
        assert!((e.value - 12.0).abs() < 1e-12);
        assert!((e.se.unwrap() - 1.25f64.sqrt().recip()).abs() < 1e-12);
        assert_eq!(e.takes, ["a", "b"]);
        assert!(weighted(&[(1.0, f64::NAN, "x".into())]).is_none());
    }

    #[test]
    fn rfc3339_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        // `date -u -d @1700000000`, and a leap day.
        assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
    }
}
