//! The store as a `ReportInput`: the catalog, every take's series, the fit tables
//! (`fits.parquet`, `b_omega.parquet`) and the fitted bench model's force for the overlay.

use polars::prelude::*;
use rayon::prelude::*;

use super::input::{BOmegaBin, CatalogRow, FitRow, FitStatus, ReportInput, TakeInput};
use crate::model::DeviceParams;
use crate::model::bench::simulate_bench;
use crate::rig::RigConstants;
use crate::runname::{Config, RunName, Wave};
use crate::store::{Store, StoreError};

fn f64s(df: &DataFrame, name: &str) -> Vec<Option<f64>> {
    match df.column(name).ok().and_then(|c| c.cast(&DataType::Float64).ok()) {
        Some(c) => c.f64().map(|ca| ca.iter().map(|v| v.filter(|x| x.is_finite())).collect()).unwrap_or_default(),
        None => vec![None; df.height()],
    }
}

fn strs(df: &DataFrame, name: &str) -> Vec<String> {
    match df.column(name).ok().and_then(|c| c.str().ok().cloned()) {
        Some(ca) => ca.iter().map(|v| v.unwrap_or_default().to_string()).collect(),
        None => vec![String::new(); df.height()],
    }
}

/// The rows of `fits.parquet` (design.md columns).
pub fn fit_rows(df: &DataFrame) -> Vec<FitRow> {
    let s = |n: &str| strs(df, n);
    let f = |n: &str| f64s(df, n);
    let (run_id, config, wave, status, flags) = (s("run_id"), s("config"), s("wave"), s("status"), s("flags"));
    let (take, amp, freq) = (f("take"), f("amplitude_mm"), f("frequency_hz"));
    let cols: Vec<Vec<Option<f64>>> = [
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
    ]
    .iter()
    .map(|n| f(n))
    .collect();
    (0..df.height())
        .filter_map(|i| {
            let run = RunName {
                config: Config::parse(&config[i])?,
                wave: Wave::parse(&wave[i])?,
                amplitude_mm: amp[i]?,
                frequency_hz: freq[i]?,
            };
            let mut r = FitRow::empty(&run, take[i].map_or(1, |t| t as u32), FitStatus::parse(&status[i])?);
            r.run_id = run_id[i].clone();
            let c = |k: usize| cols[k][i];
            (r.b_kg, r.b_se, r.c_ns_per_m, r.c_se, r.f_n, r.f_se) = (c(0), c(1), c(2), c(3), c(4), c(5));
            (r.k_e_n_per_m, r.k_e_se, r.f0_n, r.backlash_mm, r.backlash_se) = (c(6), c(7), c(8), c(9), c(10));
            (r.backlash_deg, r.j_kg_m2, r.nrmse, r.r2) = (c(11), c(12), c(13), c(14));
            r.n_samples = c(15).map(|x| x as u64);
            r.cycles_used = c(16).map(|x| x as u32);
            r.flags = flags[i].split(';').filter(|x| !x.is_empty()).map(str::to_string).collect();
            Some(r)
        })
        .collect()
}

/// The bench device a fit row describes, for the model overlay (`None` without an inertance).
/// Friction goes to the motor side (same force while engaged); an undetermined `k_e` is rigid and
/// an undetermined backlash zero.
pub fn device_of(row: &FitRow) -> Option<DeviceParams> {
    if row.status == FitStatus::Failed {
        return None;
    }
    Some(DeviceParams {
        inertance_kg: row.b_kg?.max(0.0),
        damping_ns_per_m: row.c_ns_per_m.unwrap_or(0.0).max(0.0),
        motor_friction_n: row.f_n.unwrap_or(0.0).max(0.0),
        flywheel_friction_n: 0.0,
        series_stiffness_n_per_m: row.k_e_n_per_m.filter(|k| *k >= 1.0).unwrap_or(1e12),
        backlash_half_m: row.backlash_mm.unwrap_or(0.0).max(0.0) * 0.5e-3,
        load_cell_offset_n: row.f0_n.unwrap_or(0.0),
        vmi: None,
    })
}

/// Read everything the report shows from a store.
pub fn load(store: &Store, rig: &RigConstants, title: &str) -> Result<ReportInput, StoreError> {
    let catalog = store
        .catalog()?
        .into_iter()
        .map(|e| {
            let run = e.run_id.as_deref().and_then(|id| crate::runname::parse_stem(id).ok()).map(|p| p.run);
            CatalogRow { file: e.path, run, take: e.take.unwrap_or(1), status: e.status, message: e.message }
        })
        .collect();
    let fits = match store.read_parquet("fits.parquet") {
        Ok(df) => fit_rows(&df),
        Err(_) => Vec::new(),
    };
    let b_omega = match store.read_parquet("b_omega.parquet") {
        Ok(df) => {
            let (run_id, take) = (strs(&df, "run_id"), f64s(&df, "take"));
            let (w, b, se) = (f64s(&df, "omega_rad_s"), f64s(&df, "b_kg"), f64s(&df, "b_se"));
            (0..df.height())
                .filter_map(|i| {
                    Some(BOmegaBin {
                        run_id: run_id[i].clone(),
                        take: take[i].map_or(1, |t| t as u32),
                        omega_rad_per_s: w[i]?,
                        b_kg: b[i]?,
                        b_se: se[i],
                    })
                })
                .collect()
        }
        Err(_) => Vec::new(),
    };
    let records = store.takes()?;
    let takes: Result<Vec<TakeInput>, StoreError> = records
        .into_par_iter()
        .map(|record| {
            let series = store.read_take(&record)?;
            let fit = fits.iter().find(|f| f.take_id() == record.take_id);
            let dt = if series.t_s.len() > 1 {
                (series.t_s[series.t_s.len() - 1] - series.t_s[0]) / (series.t_s.len() - 1) as f64
            } else {
                0.0
            };
            let model_force_n = fit
                .and_then(device_of)
                .filter(|_| dt > 0.0)
                .map(|d| simulate_bench(&d, rig, dt, &series.displacement_m).force_n);
            Ok(TakeInput { record, series, model_force_n, encoder_alignment: None })
        })
        .collect();
    Ok(ReportInput {
        title: title.to_string(),
        generated_note: None,
        rig: rig.clone(),
        takes: takes?,
        fits,
        catalog,
        b_omega,
    })
}
