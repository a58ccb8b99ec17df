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
    Assumptions, Estimate, ExportedParams, InertanceTable, Provenance, VmiDescription, read_params_file,
    write_params_file,
};

/// Write simulator parameter files (`<OUT>/CF.toml`, `VF.toml`, `VFMax.toml`, `VFMin.toml`) from
/// the pooled fits of a store: inertance (or for VF the measured `b(omega)`), damping, friction
/// and its split between motor and flywheel, series stiffness and backlash, each with unit,
/// standard error and the takes it came from.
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

/// Per-take estimates (value, se, take label) pooled as the fit pools across takes
/// ([`crate::fit::pooled::pool`]: precision-weighted mean, standard error inflated by the
/// Birge ratio when the takes disagree beyond their errors).
fn weighted(values: &[(f64, f64, String)]) -> Option<Estimate> {
    let good: Vec<&(f64, f64, String)> =
        values.iter().filter(|(v, s, _)| v.is_finite() && s.is_finite() && *s > 0.0).collect();
    let est: Vec<crate::fit::uncertainty::Estimate> =
        good.iter().map(|(v, s, _)| crate::fit::uncertainty::Estimate::new(*v, *s)).collect();
    let (pooled, ..) = crate::fit::pooled::pool(&est)?;
    Some(Estimate { value: pooled.value, se: Some(pooled.se), takes: good.iter().map(|(_, _, t)| t.clone()).collect() })
}

/// The fit's table as the export reads it: one row per take, the good ones (fitted, the frame
/// followed: the takes the fit pools) marked.
struct FitRows {
    config: Vec<String>,
    good: Vec<bool>,
    flags: Vec<Vec<String>>,
    label: Vec<String>,
    columns: BTreeMap<&'static str, Vec<Option<f64>>>,
}

impl FitRows {
    fn new(fits: &DataFrame) -> FitRows {
        let run_id = str_column(fits, "run_id");
        let status = str_column(fits, "status");
        let take = opt_f64_column(fits, "take");
        let flags: Vec<Vec<String>> = str_column(fits, "flags")
            .iter()
            .map(|f| f.split(';').filter(|x| !x.is_empty()).map(String::from).collect())
            .collect();
        let cols = [
            "b_kg",
            "c_ns_per_m",
            "c_se",
            "f_n",
            "f_se",
            "flywheel_friction_share",
            "flywheel_friction_share_se",
            "k_e_n_per_m",
            "k_e_se",
            "backlash_mm",
            "backlash_se",
        ];
        FitRows {
            config: str_column(fits, "config"),
            good: (0..fits.height())
                .map(|i| {
                    status[i] != "failed" && !flags[i].iter().any(|f| f == "tracking_error" || f == "model_misfit")
                })
                .collect(),
            flags,
            label: (0..fits.height()).map(|i| format!("{}#{}", run_id[i], take[i].map_or(1, |t| t as u32))).collect(),
            columns: cols.iter().map(|c| (*c, opt_f64_column(fits, c))).collect(),
        }
    }

    /// Pooled estimate of `value` (standard error `se`) over the good rows `rows`, times `scale`.
    fn pooled(&self, rows: &[usize], value: &str, se: &str, scale: f64) -> Option<Estimate> {
        let (v, s) = (&self.columns[value], &self.columns[se]);
        weighted(
            &rows
                .iter()
                .filter_map(|&i| Some((v[i]? * scale, s[i]? * scale, self.label[i].clone())))
                .collect::<Vec<_>>(),
        )
    }

    /// Why a parameter has no value: how many of the good takes `rows` carry its flag, and what
    /// the flag means.
    fn why_not(&self, rows: &[usize], flag: &str, scope: &str, meaning: &str) -> String {
        let flagged = rows.iter().filter(|&&i| self.flags[i].iter().any(|f| f == flag)).count();
        format!("none of the {} good takes of {scope} determines it ({flagged} flagged {flag}: {meaning})", rows.len())
    }
}

/// Build the parameter sets of every configuration from the store's fit tables.
///
/// The share `f_w / f` of the Coulomb friction at the flywheel bearing is measured: the
/// output-error fit frees it on every take whose flywheel has inertia (it decides how the
/// coasting flywheel slows down in the backlash gap), and the configuration's good takes are
/// pooled like `c` and `f`. Where none determines it (VF, whose takes have no output-error
/// stage, or an older store without the column) the file says why under
/// `[device.not_identified]` and carries `default_friction_share` (the share the fit assumes,
/// `FitOptions::flywheel_friction_share`) as an assumption, so that the simulator has a value.
pub fn exported_params(
    store: &Store,
    rig: &RigConfig,
    created: &str,
    default_friction_share: f64,
) -> anyhow::Result<Vec<ExportedParams>> {
    let fits = store.read_parquet("fits.parquet").context("no fits in the store: run `benchproc fit` first")?;
    let pooled =
        store.read_parquet("pooled.parquet").context("no pooled fits in the store: run `benchproc fit` first")?;
    let b_omega = store.read_parquet("b_omega.parquet").ok();

    // Pooled inertance per configuration: (config, parameter) -> (value, se).
    let (pc, pp, pv, ps) = (
        str_column(&pooled, "config"),
        str_column(&pooled, "parameter"),
        opt_f64_column(&pooled, "value"),
        opt_f64_column(&pooled, "se"),
    );
    let mut pooled_map: BTreeMap<(String, String), (f64, f64)> = BTreeMap::new();
    for i in 0..pooled.height() {
        if let (Some(v), Some(s)) = (pv[i], ps[i]) {
            pooled_map.insert((pc[i].clone(), pp[i].clone()), (v, s));
        }
    }

    let t = FitRows::new(&fits);
    let all_good: Vec<usize> = (0..fits.height()).filter(|&i| t.good[i]).collect();
    // Device-wide: the hydraulics and rod (k_e) and the motor-flywheel coupling (backlash) are
    // the same whichever flywheel is mounted, so every good take that measures them counts
    // (k_e mostly from CF/VFMax/VFMin takes at 2 Hz and above, the backlash from encoder takes).
    let series_stiffness = t.pooled(&all_good, "k_e_n_per_m", "k_e_se", 1.0);
    let backlash = t.pooled(&all_good, "backlash_mm", "backlash_se", 1e-3);

    let g = rig.constants.transmission_rad_per_m();
    let version = env!("CARGO_PKG_VERSION");
    let mut out = Vec::new();
    for cfg in [Config::CF, Config::VF, Config::VFMax, Config::VFMin] {
        let rows: Vec<usize> = all_good.iter().copied().filter(|&i| t.config[i] == cfg.as_str()).collect();
        let damping = t.pooled(&rows, "c_ns_per_m", "c_se", 1.0);
        let friction = t.pooled(&rows, "f_n", "f_se", 1.0);
        let friction_share = t.pooled(&rows, "flywheel_friction_share", "flywheel_friction_share_se", 1.0);
        let takes_b: Vec<String> =
            rows.iter().filter(|&&i| t.columns["b_kg"][i].is_some()).map(|&i| t.label[i].clone()).collect();
        let inertance = pooled_map.get(&(cfg.as_str().to_string(), "b_kg".to_string())).map(|&(value, se)| Estimate {
            value,
            se: Some(se),
            takes: takes_b.clone(),
        });
        if inertance.is_none() && damping.is_none() && friction.is_none() {
            continue;
        }
        let inertance_table = if cfg == Config::VF { b_omega.as_ref().and_then(pooled_b_omega) } else { None };
        // A free VMI flywheel is described by its b(omega); without one there is nothing to simulate.
        if cfg == Config::VF && inertance_table.is_none() {
            continue;
        }
        let mut not_identified = BTreeMap::new();
        let scope = format!("configuration {cfg}");
        let imprecise = "its relative standard error above the fit's limit";
        if damping.is_none() {
            not_identified.insert("c".to_string(), t.why_not(&rows, "c_unidentifiable", &scope, imprecise));
        }
        if friction.is_none() {
            not_identified.insert("f".to_string(), t.why_not(&rows, "f_unidentifiable", &scope, imprecise));
        }
        if friction_share.is_none() {
            not_identified.insert(
                "friction_share".to_string(),
                format!(
                    "none of the {} good takes of {scope} determines it (the output-error fit measures the split \
                     only where the flywheel has inertia, not on VF takes); the fit's default share \
                     {default_friction_share} is written as [assumptions] flywheel_friction_share so that the \
                     simulator has a value",
                    rows.len()
                ),
            );
        }
        if series_stiffness.is_none() {
            let meaning = "b w^2 / k_e below the fit's limit at the take's frequency, or k_e too imprecise";
            not_identified
                .insert("k_e".to_string(), t.why_not(&all_good, "k_e_unidentifiable", "the campaign", meaning));
        }
        if backlash.is_none() {
            let meaning = "the dead band is measured on sine takes with an encoder log, none of which resolved it";
            not_identified.insert(
                "backlash".to_string(),
                t.why_not(&all_good, "backlash_unidentifiable", "the campaign", meaning),
            );
        }
        // Provenance: every take any value of this file came from.
        let mut all_takes: Vec<String> = rows.iter().map(|&i| t.label[i].clone()).collect();
        for e in [&series_stiffness, &backlash].into_iter().flatten() {
            all_takes.extend(e.takes.iter().cloned());
        }
        all_takes.sort();
        all_takes.dedup();
        out.push(ExportedParams {
            config: cfg,
            provenance: Provenance {
                benchproc_version: version.to_string(),
                created_utc: created.to_string(),
                source: format!("benchproc fit, store {}", store.root.display()),
                takes: all_takes,
                note: Some(
                    "b pooled over the configuration's good takes (precision-weighted, consistency-checked); \
                     c, f and the friction split f_w / f (measured by the output-error fit) pooled the same way over \
                     the configuration's good takes; k_e and backlash device-wide, \
                     pooled over every good take that determines them; good = fitted and tracked by the frame"
                        .to_string(),
                ),
            },
            transmission_rad_per_m: g,
            inertance_kg: inertance,
            damping_ns_per_m: damping,
            friction_n: friction,
            flywheel_friction_share: friction_share.clone(),
            series_stiffness_n_per_m: series_stiffness.clone(),
            backlash_m: backlash.clone(),
            vmi: None,
            inertance_table,
            not_identified,
            // Assumed only where not measured.
            assumptions: Assumptions {
                flywheel_friction_share: friction_share.is_none().then_some(default_friction_share),
            },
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
    // The share the fit starts from and holds where it cannot free it (`benchproc fit` has no
    // flag for it): what a file without a measured split carries as an assumption.
    let share = crate::fit::FitOptions::default().flywheel_friction_share;
    let params = exported_params(store, rig, created, share)?;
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
        // chi2 = 2^2/1 + 8^2/4 = 20 on 1 dof (p = 8e-6 < 1e-3): inconsistent, se inflated
        // by the Birge ratio sqrt(20).
        let e = weighted(&[(10.0, 1.0, "a".into()), (20.0, 2.0, "b".into())]).unwrap();
        assert!((e.value - 12.0).abs() < 1e-12);
        assert!((e.se.unwrap() - 1.25f64.sqrt().recip() * 20f64.sqrt()).abs() < 1e-12);
        // Consistent (chi2 = 0.8 on 1 dof): the plain error.
        let e = weighted(&[(10.0, 1.0, "a".into()), (12.0, 2.0, "b".into())]).unwrap();
        assert!((e.value - 10.4).abs() < 1e-12);
        assert!((e.se.unwrap() - 1.25f64.sqrt().recip()).abs() < 1e-12);
        assert_eq!(e.takes, ["a", "b"]);
        assert!(weighted(&[(1.0, f64::NAN, "x".into())]).is_none());
    }

    /// A store whose fit tables are written by hand: the split of each take known, pooled by hand.
    #[test]
    fn friction_split_is_pooled_over_the_good_takes_or_stated_missing() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::create(dir.path()).unwrap();
        let none = None::<f64>;
        // CF: three good takes with a fitted split, one the frame did not follow (share 0.9, not
        // pooled), one failed. VFMax: one good take without a split (held, not fitted).
        let mut fits = df!(
            "run_id" => ["CF-sin3-0.5", "CF-sin8-1", "CF-sin10-2", "CF-sin15-5", "CF-sin3-0.05", "VFMax-sin8-1"],
            "take" => [1u32, 1, 1, 1, 1, 1],
            "config" => ["CF", "CF", "CF", "CF", "CF", "VFMax"],
            "status" => ["ok", "ok", "ok", "flagged", "failed", "ok"],
            "flags" => ["", "warmup_excluded", "", "tracking_error", "too_short", ""],
            "b_kg" => [Some(365.0), Some(366.0), Some(364.0), None, None, Some(530.0)],
            "c_ns_per_m" => [Some(6000.0), Some(6010.0), Some(5990.0), Some(7000.0), none, Some(6000.0)],
            "c_se" => [Some(10.0), Some(10.0), Some(10.0), Some(10.0), none, Some(10.0)],
            "f_n" => [Some(30.0), Some(30.2), Some(29.8), Some(35.0), none, Some(30.0)],
            "f_se" => [Some(0.2), Some(0.2), Some(0.2), Some(0.2), none, Some(0.2)],
            "flywheel_friction_share" => [Some(0.16), Some(0.18), Some(0.10), Some(0.9), none, none],
            "flywheel_friction_share_se" => [Some(0.01), Some(0.02), Some(0.05), Some(0.01), none, none],
        )
        .unwrap();
        store.write_parquet("fits.parquet", &mut fits).unwrap();
        let mut pooled = df!(
            "config" => ["CF", "VFMax"],
            "parameter" => ["b_kg", "b_kg"],
            "value" => [365.0, 530.0],
            "se" => [0.5, 1.0],
        )
        .unwrap();
        store.write_parquet("pooled.parquet", &mut pooled).unwrap();
        let params = exported_params(&store, &RigConfig::default(), "2026-12-13T00:00:00Z", 0.15).unwrap();
        assert_eq!(params.iter().map(|p| p.config).collect::<Vec<_>>(), [Config::CF, Config::VFMax]);

        // Weights 1/0.01^2, 1/0.02^2, 1/0.05^2 = 10000, 2500, 400 (sum 12900):
        // mean (1600 + 450 + 40) / 12900 = 0.16202; chi2 = 0.041 + 0.809 + 1.538 = 2.39 on
        // 2 dof (p = 0.30, consistent): se = 1/sqrt(12900) = 0.0088045.
        let cf = &params[0];
        let split = cf.flywheel_friction_share.as_ref().expect("CF split measured");
        assert!((split.value - 2090.0 / 12900.0).abs() < 1e-12, "{split:?}");
        assert!((split.se.unwrap() - 12900f64.sqrt().recip()).abs() < 1e-12, "{split:?}");
        assert_eq!(split.takes, ["CF-sin3-0.5#1", "CF-sin8-1#1", "CF-sin10-2#1"]);
        assert_eq!(cf.assumptions.flywheel_friction_share, None, "measured, so not assumed");
        assert!(!cf.not_identified.contains_key("friction_share"), "{:?}", cf.not_identified);

        // VFMax: no take determines it; said why, and the default written as an assumption.
        let vfmax = &params[1];
        assert_eq!(vfmax.flywheel_friction_share, None);
        assert_eq!(vfmax.assumptions.flywheel_friction_share, Some(0.15));
        let why = &vfmax.not_identified["friction_share"];
        assert!(why.starts_with("none of the 1 good takes of configuration VFMax determines it"), "{why}");
        assert!(why.contains("[assumptions] flywheel_friction_share"), "{why}");

        // Both files survive the round trip through the text.
        for p in &params {
            let path = dir.path().join(format!("{}.toml", p.config));
            write_params_file(&path, p).unwrap();
            let back = read_params_file(&path).unwrap();
            assert_eq!(back.flywheel_friction_share, p.flywheel_friction_share);
            assert_eq!((back.assumptions, &back.not_identified), (p.assumptions.clone(), &p.not_identified));
        }
    }

    #[test]
    fn rfc3339_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        // `date -u -d @1700000000`, and a leap day.
        assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
    }
}
