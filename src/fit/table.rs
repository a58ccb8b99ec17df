//! The `fit` output table: the design.md columns in their order (CSV), and the same plus
//! 95 % intervals and diagnostics as Parquet data frames (`fits`, `b_omega`).
//!
//! Floats are written in Rust's shortest round-trip form, so the same fit gives the same
//! bytes and reading the CSV back gives the same `f64`. Undetermined values are empty.

use polars::prelude::*;

use super::TakeFit;

/// The CSV header of design.md, in order.
pub const COLUMNS: [&str; 25] = [
    "run_id",
    "take",
    "config",
    "wave",
    "amplitude_mm",
    "frequency_hz",
    "status",
    "b_kg",
    "b_se",
    "c_ns_per_m",
    "c_se",
    "f_n",
    "f_se",
    "k_e_n_per_m",
    "k_e_se",
    "f0_n",
    "backlash_mm",
    "backlash_se",
    "backlash_deg",
    "j_kg_m2",
    "nrmse",
    "r2",
    "n_samples",
    "cycles_used",
    "flags",
];

/// A float cell: shortest round-trip form, empty for `None` or non-finite values.
pub fn cell(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => {
            let x = if x == 0.0 { 0.0 } else { x }; // no "-0"
            format!("{x}")
        }
        _ => String::new(),
    }
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// The values of one take in design.md column order (strings, as written to the CSV).
pub fn row(fit: &TakeFit, g_rad_per_m: f64) -> Vec<String> {
    let val = |e: &Option<super::uncertainty::Estimate>| e.map(|x| x.value);
    let se = |e: &Option<super::uncertainty::Estimate>| e.map(|x| x.se);
    let backlash_mm = fit.backlash_m.map(|e| e.value * 1e3);
    vec![
        csv_text(&fit.run.id()),
        fit.take.to_string(),
        fit.run.config.to_string(),
        fit.run.wave.to_string(),
        cell(Some(fit.run.amplitude_mm)),
        cell(Some(fit.run.frequency_hz)),
        fit.status.as_str().to_string(),
        cell(val(&fit.b)),
        cell(se(&fit.b)),
        cell(val(&fit.c)),
        cell(se(&fit.c)),
        cell(val(&fit.f)),
        cell(se(&fit.f)),
        cell(val(&fit.k_e)),
        cell(se(&fit.k_e)),
        cell(val(&fit.f0)),
        cell(backlash_mm),
        cell(fit.backlash_m.map(|e| e.se * 1e3)),
        cell(fit.backlash_m.map(|e| (e.value * g_rad_per_m).to_degrees())),
        cell(fit.b.map(|e| e.value / (g_rad_per_m * g_rad_per_m))),
        cell(fit.nrmse),
        cell(fit.r2),
        fit.n_samples.to_string(),
        fit.cycles_used.to_string(),
        csv_text(&fit.flags_joined()),
    ]
}

/// The whole CSV (header + one row per take, in the given order).
pub fn to_csv(fits: &[TakeFit], g_rad_per_m: f64) -> String {
    let mut out = COLUMNS.join(",");
    out.push('\n');
    for f in fits {
        out.push_str(&row(f, g_rad_per_m).join(","));
        out.push('\n');
    }
    out
}

/// The `fits.parquet` column of the fitted model's settled cycle (`Diagnostics::model_cycle_n`).
pub const MODEL_CYCLE: &str = "model_cycle_n";

/// The `fits` data frame: the CSV columns (typed) plus take_id, 95 % intervals, holdout and
/// diagnostics.
pub fn fits_frame(fits: &[TakeFit], g: f64) -> PolarsResult<DataFrame> {
    let f64col = |name: &str, get: &dyn Fn(&TakeFit) -> Option<f64>| -> Column {
        Column::new(name.into(), fits.iter().map(|f| get(f).filter(|x| x.is_finite())).collect::<Vec<Option<f64>>>())
    };
    let strcol = |name: &str, get: &dyn Fn(&TakeFit) -> String| -> Column {
        Column::new(name.into(), fits.iter().map(get).collect::<Vec<String>>())
    };
    let est = |name: &'static str, pick: fn(&TakeFit) -> Option<super::uncertainty::Estimate>, k: f64| -> Vec<Column> {
        vec![
            f64col(&format!("{name}_lo95"), &|f| pick(f).map(|e| e.scaled(k).lo95())),
            f64col(&format!("{name}_hi95"), &|f| pick(f).map(|e| e.scaled(k).hi95())),
        ]
    };
    let mut cols = vec![
        strcol("run_id", &|f| f.run.id()),
        Column::new("take".into(), fits.iter().map(|f| f.take).collect::<Vec<u32>>()),
        strcol("config", &|f| f.run.config.to_string()),
        strcol("wave", &|f| f.run.wave.to_string()),
        f64col("amplitude_mm", &|f| Some(f.run.amplitude_mm)),
        f64col("frequency_hz", &|f| Some(f.run.frequency_hz)),
        strcol("status", &|f| f.status.as_str().to_string()),
        f64col("b_kg", &|f| f.b.map(|e| e.value)),
        f64col("b_se", &|f| f.b.map(|e| e.se)),
        f64col("c_ns_per_m", &|f| f.c.map(|e| e.value)),
        f64col("c_se", &|f| f.c.map(|e| e.se)),
        f64col("f_n", &|f| f.f.map(|e| e.value)),
        f64col("f_se", &|f| f.f.map(|e| e.se)),
        f64col("k_e_n_per_m", &|f| f.k_e.map(|e| e.value)),
        f64col("k_e_se", &|f| f.k_e.map(|e| e.se)),
        f64col("f0_n", &|f| f.f0.map(|e| e.value)),
        f64col("backlash_mm", &|f| f.backlash_m.map(|e| e.value * 1e3)),
        f64col("backlash_se", &|f| f.backlash_m.map(|e| e.se * 1e3)),
        f64col("backlash_deg", &|f| f.backlash_m.map(|e| (e.value * g).to_degrees())),
        f64col("j_kg_m2", &|f| f.b.map(|e| e.value / (g * g))),
        f64col("nrmse", &|f| f.nrmse),
        f64col("r2", &|f| f.r2),
        Column::new("n_samples".into(), fits.iter().map(|f| f.n_samples as u64).collect::<Vec<u64>>()),
        Column::new("cycles_used".into(), fits.iter().map(|f| f.cycles_used as u64).collect::<Vec<u64>>()),
        strcol("flags", &|f| f.flags_joined()),
        strcol("take_id", &|f| f.take_id.clone()),
    ];
    cols.extend(est("b_kg", |f| f.b, 1.0));
    cols.extend(est("c_ns_per_m", |f| f.c, 1.0));
    cols.extend(est("f_n", |f| f.f, 1.0));
    cols.extend(est("k_e_n_per_m", |f| f.k_e, 1.0));
    cols.extend(est("f0_n", |f| f.f0, 1.0));
    cols.extend(est("backlash_mm", |f| f.backlash_m, 1e3));
    cols.extend([
        f64col("f0_se", &|f| f.f0.map(|e| e.se)),
        f64col("holdout_nrmse", &|f| f.holdout_nrmse),
        f64col("frequency_measured_hz", &|f| f.frequency_measured_hz),
        f64col("force_noise_n", &|f| f.force_noise_n),
        f64col("peak_inertial_n", &|f| f.peak_inertial_n),
        f64col("stiffness_ratio", &|f| f.stiffness_ratio),
        f64col("encoder_offset_s", &|f| f.encoder_offset_s),
        f64col("encoder_rate_ppm", &|f| f.encoder_rate_ppm),
        f64col("encoder_mid_log_s", &|f| f.encoder_mid_log_s),
        f64col("encoder_angle_scale", &|f| f.encoder_angle_scale),
        f64col("rigid_b_kg", &|f| f.diagnostics.rigid_b_kg),
        f64col("tracking_amplitude_ratio", &|f| f.diagnostics.tracking_amplitude_ratio),
        f64col("tracking_distortion", &|f| f.diagnostics.tracking_distortion),
        f64col("hum_n", &|f| f.diagnostics.hum_n),
        f64col("reduced_chi2", &|f| f.diagnostics.reduced_chi2),
        f64col("backlash_force_mm", &|f| f.diagnostics.backlash_force_mm),
        f64col("flywheel_friction_share", &|f| f.diagnostics.flywheel_friction_share),
        f64col("flywheel_friction_share_se", &|f| f.diagnostics.flywheel_friction_share_se),
        f64col("model_b_kg", &|f| f.diagnostics.model_b_kg),
        f64col("model_c_ns_per_m", &|f| f.diagnostics.model_c_ns_per_m),
        f64col("model_f_n", &|f| f.diagnostics.model_f_n),
        f64col("model_flywheel_friction_share", &|f| f.diagnostics.model_flywheel_friction_share),
        f64col("model_k_e_n_per_m", &|f| f.diagnostics.model_k_e_n_per_m),
        f64col("model_vmi_increment_kg", &|f| f.diagnostics.model_sliders.map(|v| v.increment_kg)),
        f64col("model_vmi_omega_on_rad_s", &|f| f.diagnostics.model_sliders.map(|v| v.omega_on_rad_s)),
        f64col("model_vmi_omega_full_rad_s", &|f| f.diagnostics.model_sliders.map(|v| v.omega_full_rad_s)),
        f64col("model_vmi_lag_s", &|f| f.diagnostics.model_sliders.map(|v| v.lag_s)),
        strcol("message", &|f| f.message.clone()),
    ]);
    // One period of the fitted model's settled force per take (a list; null without one).
    let cycles: ListChunked =
        fits.iter().map(|f| f.diagnostics.model_cycle_n.as_ref().map(|c| Series::new(PlSmallStr::EMPTY, c))).collect();
    cols.push(cycles.with_name(MODEL_CYCLE.into()).into_column());
    DataFrame::new(fits.len(), cols)
}

/// The `b_omega` data frame: one row per node of every VF take.
pub fn b_omega_frame(fits: &[TakeFit]) -> PolarsResult<DataFrame> {
    let rows: Vec<(&TakeFit, &super::InertancePoint)> =
        fits.iter().flat_map(|f| f.b_omega.iter().map(move |p| (f, p))).collect();
    DataFrame::new(
        rows.len(),
        vec![
            Column::new("take_id".into(), rows.iter().map(|(f, _)| f.take_id.clone()).collect::<Vec<_>>()),
            Column::new("run_id".into(), rows.iter().map(|(f, _)| f.run.id()).collect::<Vec<_>>()),
            Column::new("take".into(), rows.iter().map(|(f, _)| f.take).collect::<Vec<u32>>()),
            Column::new("omega_rad_s".into(), rows.iter().map(|(_, p)| p.omega_rad_s).collect::<Vec<f64>>()),
            Column::new("b_kg".into(), rows.iter().map(|(_, p)| p.b.value).collect::<Vec<f64>>()),
            Column::new("b_se".into(), rows.iter().map(|(_, p)| p.b.se).collect::<Vec<f64>>()),
            Column::new("b_lo95".into(), rows.iter().map(|(_, p)| p.b.lo95()).collect::<Vec<f64>>()),
            Column::new("b_hi95".into(), rows.iter().map(|(_, p)| p.b.hi95()).collect::<Vec<f64>>()),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_shortest_round_trip_and_empty_when_undetermined() {
        assert_eq!(cell(Some(365.25)), "365.25");
        assert_eq!(cell(Some(0.1 + 0.2)), "0.30000000000000004");
        assert_eq!(cell(Some(-0.0)), "0");
        assert_eq!(cell(None), "");
        assert_eq!(cell(Some(f64::NAN)), "");
        let x = 1.234_567_890_123e-7;
        assert_eq!(cell(Some(x)).parse::<f64>().unwrap(), x);
    }

    #[test]
    fn friction_split_and_its_error_are_parquet_diagnostics_not_csv_columns() {
        use crate::runname::{Config, RunName, Wave};
        let run = RunName { config: Config::CF, wave: Wave::Sin, amplitude_mm: 8.0, frequency_hz: 1.0 };
        let mut with = TakeFit::empty(&run, 1, "CF-sin8-1");
        (with.diagnostics.flywheel_friction_share, with.diagnostics.flywheel_friction_share_se) =
            (Some(0.1667), Some(0.0042));
        let without = TakeFit::empty(&run, 2, "CF-sin8-1_take2");
        let df = fits_frame(&[with, without], 721.55).unwrap();
        let names: Vec<&str> = df.get_column_names().iter().map(|n| n.as_str()).collect();
        let at = names.iter().position(|n| *n == "flywheel_friction_share").unwrap();
        assert_eq!(names[at + 1], "flywheel_friction_share_se");
        let se = crate::store::parquet_io::opt_f64_column(&df, "flywheel_friction_share_se");
        assert_eq!(se, [Some(0.0042), None]);
        assert!(!COLUMNS.iter().any(|c| c.contains("friction_share")), "design.md's CSV keeps its columns");
    }
}
