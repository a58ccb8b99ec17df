//! The store as the report's input: the catalog and fit tables (`fits.parquet`, `b_omega.parquet`)
//! in memory, each take's series and fitted-model overlay read only when the report draws it.

use polars::prelude::*;

use std::borrow::Cow;

use crate::store::parquet_io::{opt_f64_column, str_column};

use super::ReportError;
use super::input::{
    BOmegaBin, Campaign, CatalogRow, FIT_COLUMNS, FitRow, FitStatus, FittedClock, FittedModel, TakeInput, TakeSource,
};
use super::signal::{FitWindow, fit_window, rms_and_nrmse};
use crate::fit::output_error::cycle_on_samples;
use crate::fit::vmi::{SliderStops, VmiShape};
use crate::model::DeviceParams;
use crate::model::bench::simulate_bench_force;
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
        "model_vmi_increment_kg",
        "model_vmi_omega_on_rad_s",
        "model_vmi_omega_full_rad_s",
        "model_vmi_lag_s",
    ]
    .iter()
    .map(|n| f(n))
    .collect();
    let cycles = model_cycles(df);
    let clock: Vec<Vec<Option<f64>>> =
        ["encoder_offset_s", "encoder_rate_ppm", "encoder_mid_log_s", "encoder_angle_scale"]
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
            r.encoder_clock = match (clock[0][i], clock[1][i], clock[2][i], clock[3][i]) {
                (Some(offset_s), Some(rate_ppm), Some(mid_log_s), Some(angle_scale)) => {
                    Some(FittedClock { offset_s, rate_ppm, mid_log_s, angle_scale })
                }
                _ => None,
            };
            r.model_cycle_n = cycles.get(i).cloned().flatten();
            r.model = FittedModel {
                b_kg: model[0][i],
                c_ns_per_m: model[1][i],
                f_n: model[2][i],
                flywheel_friction_share: model[3][i].or(model[4][i]),
                k_e_n_per_m: model[5][i],
                backlash_force_mm: model[6][i],
                sliders: match (model[0][i], model[7][i], model[8][i], model[9][i], model[10][i]) {
                    (Some(b_min_kg), Some(increment_kg), Some(omega_on_rad_s), Some(omega_full_rad_s), Some(lag_s)) => {
                        Some(VmiShape { b_min_kg, increment_kg, omega_on_rad_s, omega_full_rad_s, lag_s })
                    }
                    _ => None,
                },
            };
            Some(r)
        })
        .collect()
}

/// The fitted models' settled cycles by row (`fit::table::MODEL_CYCLE`; empty in a store written
/// before that column).
fn model_cycles(df: &DataFrame) -> Vec<Option<Vec<f32>>> {
    let Some(list) = df.column(crate::fit::table::MODEL_CYCLE).ok().and_then(|c| c.list().ok()) else {
        return Vec::new();
    };
    (0..list.len())
        .map(|i| {
            let cycle = list.get_as_series(i)?;
            let values = cycle.f32().ok()?;
            (values.null_count() == 0 && !values.is_empty()).then(|| values.into_no_null_iter().collect())
        })
        .collect()
}

/// Series stiffness of a rigid overlay model, N/m (`k_e` undetermined or not in the model).
const RIGID_N_PER_M: f64 = 1e12;

/// The bench device a fit row describes, for the model overlay (`None` without an inertance).
///
/// Where the store has the model behind the fitter's prediction (`FittedModel`, the
/// output-error stage), that model: its b, c, f split between motor and flywheel bearing, its
/// compliance (`None`: rigid), its force-seen dead band and its VMI sliders, whether reported or
/// not, so that the overlay is the curve the fit's `nrmse` scored. The sliders run between the
/// stops the fitter assumes (`SliderStops::assumed`), on the rig's transmission
/// `rig`. Otherwise (older stores) the reported columns: friction at the motor (same force while
/// engaged), an undetermined `k_e` rigid and an undetermined backlash zero.
pub fn device_of(row: &FitRow, rig: &RigConstants) -> Option<DeviceParams> {
    if row.status == FitStatus::Failed {
        return None;
    }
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
            vmi: m.sliders.and_then(|shape| shape.to_params(rig.transmission_rad_per_m(), &SliderStops::assumed())),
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

/// The overlay's model force on a take's samples (uniform step `dt_s`): the bench of
/// [`device_of`] simulated from rest on the measured displacement, low-passed at
/// [`overlay_cutoff_hz`], and over the fitter's analysis window `window` (`signal::fit_window`)
/// the fitter's settled cycle where the row has it (`FitRow::model_cycle_n`), periodically
/// extended as the fit's prediction is. With that, the NRMSE by which the simulation from rest
/// departs from the cycle over the window (its spread that of the measured force there). `None`
/// without a device or a step.
///
/// Why the cycle: at some drives the model's motion depends on how it starts. On the thesis
/// device (VFMax, 3 mm / 0.5 Hz) the bench simulated from rest on the true drive settles into a
/// periodic motion whose force differs by NRMSE 0.12 from the one it settles into with b 0.1 %
/// higher, and by 0.38 on the same drive low-passed; at 5 mm / 0.7 Hz it settles into none.
/// The measurement is one of those motions; the fitter's cycle is the one it matched.
pub fn overlay_force(
    fit: &FitRow,
    rig: &RigConstants,
    series: &crate::store::TakeSeries,
    dt_s: f64,
    window: Option<&FitWindow>,
) -> Option<(Vec<f64>, Option<f64>)> {
    let d = device_of(fit, rig).filter(|_| dt_s > 0.0)?;
    let drive = lowpass(&series.displacement_m, dt_s, overlay_cutoff_hz(fit, &d, dt_s));
    let mut force = simulate_bench_force(&d, rig, dt_s, &drive);
    let departure = fit.model_cycle_n.as_deref().zip(window).and_then(|(cycle, w)| {
        if w.cycles == 0 || w.start + w.len > force.len() || cycle.is_empty() {
            return None;
        }
        let period_s = w.len as f64 * dt_s / w.cycles as f64;
        let cycle: Vec<f64> = cycle.iter().map(|&v| f64::from(v)).collect();
        let settled = cycle_on_samples(&cycle, period_s, w.len, dt_s);
        let from_rest: Vec<f64> = force[w.range()].iter().zip(&settled).map(|(r, c)| r - c).collect();
        let (_, departure) = rms_and_nrmse(&series.force_n[w.range()], &from_rest, 0..w.len);
        force[w.range()].copy_from_slice(&settled);
        Some(departure)
    });
    Some((force, departure))
}

/// Cut-off of the overlay's drive: the drive cutoff of the take's frequency, and for a triangle
/// wave through a series spring at least five times the series resonance `sqrt(k_e / b) / 2 pi`
/// (below 0.4 of the sampling rate). A triangle's corners excite that resonance, which the
/// measured force rings at; cut near it (20 harmonics of 0.5 Hz are 10 Hz, the thesis device
/// rings at 13 Hz) the drive loses that excitation and gains the filter's own ringing. On the
/// thesis campaign (seed 1) the VF triangle takes' overlay NRMSE was a median 46x the fit's
/// (max 120x), 3.0x (max 5.6x) with this cut-off. A sine has nothing there but displacement
/// noise, which the spring turns into force: with the same cut-off the sine takes' median rose
/// from 1.0-1.4x to 1.6-2.0x the fit's, so they keep the drive cutoff.
pub fn overlay_cutoff_hz(fit: &FitRow, device: &DeviceParams, dt_s: f64) -> f64 {
    let drive = drive_cutoff_hz(fit.frequency_hz);
    let k = device.series_stiffness_n_per_m;
    if fit.wave != Wave::Tri || k >= RIGID_N_PER_M || device.inertance_kg <= 0.0 {
        return drive;
    }
    let resonance_hz = (k / device.inertance_kg).sqrt() / (2.0 * std::f64::consts::PI);
    drive.max((5.0 * resonance_hz).min(0.4 / dt_s))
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
                let (w, b, se) =
                    (opt_f64_column(&df, "omega_rad_s"), opt_f64_column(&df, "b_kg"), opt_f64_column(&df, "b_se"));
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
        // The fitter's analysis window, once for the overlay and the figures.
        let analysis_window = fit.and_then(|f| fit_window(&f.run(), &f.take_id(), &series).ok());
        let overlay = fit.and_then(|f| overlay_force(f, &self.rig, &series, dt, analysis_window.as_ref()));
        let (model_force_n, model_departure_nrmse) = match overlay {
            Some((force, departure)) => (Some(force), departure),
            None => (None, None),
        };
        let encoder_alignment = fit.and_then(|f| {
            let clock = f.encoder_clock?;
            let ends = |t: &[f64]| Some((*t.first()?, *t.last()?));
            let (mts, daq) = (ends(&series.t_s)?, ends(&series.encoder.as_ref()?.t_s)?);
            Some(clock.alignment(0.5 / f.frequency_hz, mts, daq))
        });
        Ok(Cow::Owned(TakeInput {
            record,
            series,
            model_force_n,
            model_departure_nrmse,
            analysis_window,
            encoder_alignment,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{FitOptions, fit_take, table};

    fn cf_run() -> RunName {
        RunName { config: Config::CF, wave: Wave::Sin, amplitude_mm: 5.0, frequency_hz: 2.0 }
    }

    /// A row whose reported columns differ from its fitted model in every parameter.
    fn row_with_model() -> FitRow {
        let mut r = FitRow::empty(&cf_run(), 1, FitStatus::Flagged);
        (r.b_kg, r.c_ns_per_m, r.f_n, r.f0_n) = (None, Some(2000.0), Some(50.0), Some(3.0));
        (r.k_e_n_per_m, r.backlash_mm) = (None, Some(0.3));
        r.model = FittedModel {
            b_kg: Some(400.0),
            c_ns_per_m: Some(1800.0),
            f_n: Some(40.0),
            flywheel_friction_share: Some(0.25),
            k_e_n_per_m: Some(2.0e6),
            backlash_force_mm: Some(0.1),
            sliders: None,
        };
        r
    }

    /// Free sliders of the fitter's model (a VF take): 400 kg at the inner stop, 150 kg more at
    /// the outer one, leaving the inner stop at 25 rad/s and reaching the outer at 70 rad/s.
    fn vf_sliders() -> VmiShape {
        VmiShape { b_min_kg: 400.0, increment_kg: 150.0, omega_on_rad_s: 25.0, omega_full_rad_s: 70.0, lag_s: 0.05 }
    }

    #[test]
    fn the_overlay_of_a_free_vmi_flywheel_has_its_fitted_sliders() {
        // The sliders between the thesis flywheel's stops (model.md: 22.5 and 37.5 mm), as the
        // fitter's bench sets them up from the same shape.
        let rig = RigConstants::default();
        let mut r = row_with_model();
        r.model.sliders = Some(vf_sliders());
        let vmi = device_of(&r, &rig).unwrap().vmi.expect("sliders in the overlay's model");
        assert_eq!((vmi.gamma_min_m, vmi.gamma_max_m), (0.0225, 0.0375));
        let stops = SliderStops { gamma_min_m: 0.0225, gamma_max_m: 0.0375 };
        assert_eq!(Some(&vmi), vf_sliders().to_params(rig.transmission_rad_per_m(), &stops).as_ref());
        // Its inertance at the stops is the shape's: b = (J_0 + M_s gamma^2) G^2 (eq. 4.17-4.18).
        let g2 = rig.transmission_rad_per_m().powi(2);
        let b_at = |gamma: f64| vmi.inertia_kg_m2(gamma) * g2;
        assert!((b_at(0.0225) - 400.0).abs() < 1e-9 && (b_at(0.0375) - 550.0).abs() < 1e-9);
    }

    #[test]
    fn the_overlay_is_the_model_the_fitter_identified() {
        // By hand: f = 40 N split 25 % to the bearing gives 10 N there and 30 N at the motor;
        // a 0.1 mm band is a half-gap of 0.05 mm; b, c and k_e as fitted though not reported,
        // the encoder's 0.3 mm not used where the force saw its own band; F0 as reported.
        let d = device_of(&row_with_model(), &RigConstants::default()).unwrap();
        assert_eq!(
            d,
            DeviceParams {
                inertance_kg: 400.0,
                damping_ns_per_m: 1800.0,
                motor_friction_n: 30.0,
                flywheel_friction_n: 10.0,
                series_stiffness_n_per_m: 2.0e6,
                backlash_half_m: 0.05e-3,
                load_cell_offset_n: 3.0,
                vmi: None,
            }
        );
        // A rigid fitted model (no compliance) stays rigid.
        let mut r = row_with_model();
        r.model.k_e_n_per_m = None;
        assert_eq!(device_of(&r, &RigConstants::default()).unwrap().series_stiffness_n_per_m, 1e12);
    }

    #[test]
    fn a_triangle_drive_keeps_five_times_the_series_resonance() {
        // By hand: sqrt(3e6 / 463.8) = 80.43 rad/s = 12.80 Hz, five times 64.0 Hz; the drive
        // cutoff of 0.5 Hz is 10 Hz (20 harmonics, at least 10 Hz).
        let rig = RigConstants::default();
        let dt = 1.0 / 2048.0;
        let tri = RunName { config: Config::CF, wave: Wave::Tri, amplitude_mm: 10.0, frequency_hz: 0.5 };
        let mut r = FitRow { model: row_with_model().model, ..FitRow::empty(&tri, 1, FitStatus::Ok) };
        (r.model.b_kg, r.model.k_e_n_per_m) = (Some(463.8), Some(3.0e6));
        let d = device_of(&r, &rig).unwrap();
        assert!((overlay_cutoff_hz(&r, &d, dt) - 64.0).abs() < 0.05, "{}", overlay_cutoff_hz(&r, &d, dt));
        // A sine at the same frequency, and a rigid model, keep the drive cutoff.
        let sine = FitRow { wave: Wave::Sin, ..r.clone() };
        assert_eq!(overlay_cutoff_hz(&sine, &device_of(&sine, &rig).unwrap(), dt), 10.0);
        let mut rigid = r.clone();
        rigid.model.k_e_n_per_m = None;
        assert_eq!(overlay_cutoff_hz(&rigid, &device_of(&rigid, &rig).unwrap(), dt), 10.0);
        // A spring so stiff that five resonances pass 0.4 of the sampling rate: 819.2 Hz.
        let mut stiff = r.clone();
        stiff.model.k_e_n_per_m = Some(1e10);
        assert_eq!(overlay_cutoff_hz(&stiff, &device_of(&stiff, &rig).unwrap(), dt), 0.4 * 2048.0);
    }

    #[test]
    fn without_the_fitted_model_the_reported_columns_are_drawn() {
        // An older store (or a VF take): reported b, c, f at the motor, rigid, encoder backlash.
        let mut r = row_with_model();
        r.model = FittedModel::default();
        assert_eq!(device_of(&r, &RigConstants::default()), None, "no b reported, no fitted model: no overlay");
        r.b_kg = Some(365.0);
        let d = device_of(&r, &RigConstants::default()).unwrap();
        assert_eq!(
            (d.inertance_kg, d.damping_ns_per_m, d.motor_friction_n, d.flywheel_friction_n),
            (365.0, 2000.0, 50.0, 0.0)
        );
        assert_eq!((d.series_stiffness_n_per_m, d.backlash_half_m), (1e12, 0.15e-3));
        r.status = FitStatus::Failed;
        assert_eq!(device_of(&r, &RigConstants::default()), None);
    }

    #[test]
    fn the_fitted_model_round_trips_through_the_fits_frame() {
        // A blank (failed) TakeFit with its diagnostics filled by hand, written and read back.
        let run = cf_run();
        let mut tf = fit_take(
            &run,
            1,
            &run.id(),
            &crate::store::TakeSeries::default(),
            &RigConstants::default(),
            &FitOptions::default(),
        );
        tf.status = crate::fit::Status::Ok;
        let dg = &mut tf.diagnostics;
        (dg.model_b_kg, dg.model_c_ns_per_m, dg.model_f_n) = (Some(400.0), Some(1800.0), Some(40.0));
        (dg.model_flywheel_friction_share, dg.model_k_e_n_per_m, dg.backlash_force_mm) =
            (Some(0.25), Some(2.0e6), Some(0.1));
        dg.model_sliders = Some(vf_sliders());
        let cycle = vec![3.0f32, 41.5, -0.25, -38.0];
        dg.model_cycle_n = Some(cycle.clone());
        // A second take without an output-error model: no cycle.
        let mut plain = tf.clone();
        plain.take = 2;
        plain.diagnostics = Default::default();
        let mut df = table::fits_frame(&[tf, plain], RigConstants::default().transmission_rad_per_m()).unwrap();
        // Through the store's Parquet writer and reader, as the report reads it.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fits.parquet");
        crate::store::parquet_io::write_parquet_atomic(&path, &mut df).unwrap();
        let df = crate::store::parquet_io::read_parquet(&path).unwrap();
        let rows = fit_rows(&df);
        assert_eq!(rows[0].model, FittedModel { sliders: Some(vf_sliders()), ..row_with_model().model });
        assert_eq!(rows[0].model_cycle_n.as_deref(), Some(&cycle[..]));
        assert_eq!(rows[1].model_cycle_n, None);
        // The CSV keeps design.md's columns only.
        assert!(!table::COLUMNS.iter().any(|c| c.starts_with("model_")));
        // A frame without those columns (an older store) loads with an empty model.
        let old = df.drop_many([
            "model_b_kg",
            "model_c_ns_per_m",
            "model_f_n",
            "model_flywheel_friction_share",
            "model_k_e_n_per_m",
            "backlash_force_mm",
            "flywheel_friction_share",
            "model_vmi_increment_kg",
            "model_vmi_omega_on_rad_s",
            "model_vmi_omega_full_rad_s",
            "model_vmi_lag_s",
            table::MODEL_CYCLE,
        ]);
        assert_eq!(fit_rows(&old)[0].model, FittedModel::default());
        assert_eq!(fit_rows(&old)[0].model_cycle_n, None);
    }
}
