//! The store as the report's input: the catalog and fit tables (`fits.parquet`, `b_omega.parquet`)
//! in memory, each take's series and fitted-model overlay read only when the report draws it.

use polars::prelude::*;

use std::borrow::Cow;

use crate::store::parquet_io::{opt_f64_column, str_column};

use super::ReportError;
use super::input::{FIT_COLUMNS, BOmegaBin, FittedModel, Campaign, CatalogRow, FitRow, FitStatus, TakeInput, TakeSource};
use crate::model::DeviceParams;
use crate::model::bench::simulate_bench;
use crate::model::smoothing::{drive_cutoff_hz, lowpass};
use crate::rig::RigConstants;
use crate::runname::{Config, RunName, Wave};
use crate::store::{Store, StoreError, TakeRecord};


/// The rows of `fits.parquet` (design.md columns).
pub fn fit_rows(df: &DataFrame) -> Vec<FitRow> {
    let s = |n: &str| str_column(df, n);
    let f = |n: &str| opt_f64_column(df, n);
    let (run_id, config, wave, status, flags) = (s("run_id"), s("config"), s("wave"), s("status"), s("flags"));
    let (take, amp, freq) = (f("take"), f("amplitude_mm"), f("frequency_hz"));
    // b_kg .. cycles_used: the numeric parameter columns, in design.md order.
    let cols: Vec<Vec<Option<f64>>> = FIT_COLUMNS[7..24].iter().map(|n| f(n)).collect();
    // The model behind the fitter's prediction (diagnostic columns; absent in older stores).
    let model: Vec<Vec<Option<f64>>> = [
        "model_b_kg",
        "model_c_ns_per_m",
        "model_f_n",
        "model_flywheel_friction_share",
        "flywheel_friction_share",
        "model_k_e_n_per_m",
        "backlash_force_mm",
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
            r.model = FittedModel {
                b_kg: model[0][i],
                c_ns_per_m: model[1][i],
                f_n: model[2][i],
                flywheel_friction_share: model[3][i].or(model[4][i]),
                k_e_n_per_m: model[5][i],
                backlash_force_mm: model[6][i],
            };
            Some(r)
        })
        .collect()
}

/// The bench device a fit row describes, for the model overlay (`None` without an inertance).
///
/// Where the store has the model behind the fitter's prediction (`FittedModel`, the
/// output-error stage), that model: its b, c, f split between motor and flywheel bearing, its
/// compliance (`None`: rigid) and its force-seen dead band, whether reported or not, so that the
/// overlay is the curve the fit's `nrmse` scored. Otherwise (VF takes, older stores) the reported
/// columns: friction at the motor (same force while engaged), an undetermined `k_e` rigid and an
/// undetermined backlash zero.
pub fn device_of(row: &FitRow) -> Option<DeviceParams> {
    if row.status == FitStatus::Failed {
        return None;
    }
    const RIGID_N_PER_M: f64 = 1e12;
    let m = &row.model;
    let load_cell_offset_n = row.f0_n.unwrap_or(0.0);
    if let Some(b) = m.b_kg {
        let f = m.f_n.or(row.f_n).unwrap_or(0.0).max(0.0);
        let share = m.flywheel_friction_share.unwrap_or(0.0).clamp(0.0, 1.0);
        let band_mm = m.backlash_force_mm.or(row.backlash_mm).unwrap_or(0.0).max(0.0);
        return Some(DeviceParams {
            inertance_kg: b.max(0.0),
            damping_ns_per_m: m.c_ns_per_m.or(row.c_ns_per_m).unwrap_or(0.0).max(0.0),
            motor_friction_n: f * (1.0 - share),
            flywheel_friction_n: f * share,
            series_stiffness_n_per_m: m.k_e_n_per_m.filter(|k| *k > 0.0).unwrap_or(RIGID_N_PER_M),
            backlash_half_m: band_mm * 0.5e-3,
            load_cell_offset_n,
            vmi: None,
        });
    }
    Some(DeviceParams {
        inertance_kg: row.b_kg?.max(0.0),
        damping_ns_per_m: row.c_ns_per_m.unwrap_or(0.0).max(0.0),
        motor_friction_n: row.f_n.unwrap_or(0.0).max(0.0),
        flywheel_friction_n: 0.0,
        series_stiffness_n_per_m: row.k_e_n_per_m.filter(|k| *k >= 1.0).unwrap_or(RIGID_N_PER_M),
        backlash_half_m: row.backlash_mm.unwrap_or(0.0).max(0.0) * 0.5e-3,
        load_cell_offset_n,
        vmi: None,
    })
}

/// A store as the report reads it: the catalog, the fit tables and every take's record in
/// memory; a take's series (and its model overlay) only when `TakeSource::take` asks for it.
pub struct StoreCampaign {
    store: Store,
    title: String,
    rig: RigConstants,
    records: Vec<TakeRecord>,
    fits: Vec<FitRow>,
    catalog: Vec<CatalogRow>,
    b_omega: Vec<BOmegaBin>,
}

impl StoreCampaign {
    /// Read the catalog, `fits.parquet` and `b_omega.parquet` of a store (each empty when absent).
    pub fn open(store: &Store, rig: &RigConstants, title: &str) -> Result<StoreCampaign, StoreError> {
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
                let (run_id, take) = (str_column(&df, "run_id"), opt_f64_column(&df, "take"));
                let (w, b, se) = (opt_f64_column(&df, "omega_rad_s"), opt_f64_column(&df, "b_kg"), opt_f64_column(&df, "b_se"));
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
        Ok(StoreCampaign {
            store: store.clone(),
            title: title.to_string(),
            rig: rig.clone(),
            records: store.takes()?,
            fits,
            catalog,
            b_omega,
        })
    }

    /// The campaign-level view (records, fits, catalog; no series).
    pub fn campaign(&self) -> Campaign<'_> {
        Campaign {
            title: &self.title,
            generated_note: None,
            rig: &self.rig,
            records: self.records.iter().collect(),
            fits: &self.fits,
            catalog: &self.catalog,
            b_omega: &self.b_omega,
        }
    }
}

impl TakeSource for StoreCampaign {
    /// Read the take's series and simulate the fitted bench model for the overlay.
    fn take(&self, i: usize) -> Result<Cow<'_, TakeInput>, ReportError> {
        let record = self.records[i].clone();
        let series = self.store.read_take(&record)?;
        let fit = self.fits.iter().find(|f| f.take_id() == record.take_id);
        let dt = if series.t_s.len() > 1 {
            (series.t_s[series.t_s.len() - 1] - series.t_s[0]) / (series.t_s.len() - 1) as f64
        } else {
            0.0
        };
        let model_force_n = fit.and_then(device_of).filter(|_| dt > 0.0).map(|d| {
            let drive = lowpass(&series.displacement_m, dt, drive_cutoff_hz(record.run.frequency_hz));
            simulate_bench(&d, &self.rig, dt, &drive).force_n
        });
        Ok(Cow::Owned(TakeInput { record, series, model_force_n, encoder_alignment: None }))
    }
}
