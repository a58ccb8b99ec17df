//! `benchproc fit`: read every ingested take from the store, fit them in parallel, pool per
//! configuration, write `fits.parquet`, `b_omega.parquet`, `pooled.parquet` and the CSV.

use anyhow::Context;
use polars::prelude::*;
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

use super::{FitOptions, Status, TakeFit, fit_take, pooled, table};
use crate::cli::{GlobalOpts, Outcome};
use crate::rig::RigConfig;
use crate::store::{DEFAULT_STORE, Store, StoreError, TakeRecord, TakeSeries};

/// Identify b, c, f, k_e, F0 and backlash (with standard errors and flags) for every take.
///
/// Writes `fits.parquet` (the CSV columns plus 95 % intervals and diagnostics),
/// `b_omega.parquet` (VF takes) and `pooled.parquet` (shared b, k_e, backlash per
/// configuration with a consistency check) into the store, and the CSV of design.md to
/// `--out` [default: `<store>/fits.csv`].
///
/// Example: `benchproc fit --store store/ --out fits.csv`
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// Store to read [default: ./store].
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// CSV to write [default: <store>/fits.csv].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rig configuration (TOML): constants (transmission ratio, rates).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Rigid form only: skip the output-error stage (faster, no k_e or backlash from force).
    #[arg(long)]
    pub rigid_only: bool,
    /// Seed of the standard errors' Monte-Carlo draws (the displacement noise drawn into the
    /// simulation, and small parameter moves). The standard errors are estimates from 32 draws,
    /// good to about 12 %; through the campaign's pooled starts the estimates move as well.
    /// Fitting again with another seed (on a copy of the store, whose fits.parquet the fit
    /// rewrites) shows how far the results hinge on the draws: on the thesis campaigns (seeds
    /// 1-6), with seeds 1-3 against 0, the p90 error of f was 0.59-0.62 % against 0.53 %, and
    /// 6-8 of 1614 takes changed status (1082-1083 ok throughout).
    #[arg(long, default_value_t = 0)]
    pub draw_seed: u64,
}

/// What `fit` reports.
#[derive(Debug, Clone, Serialize)]
pub struct FitSummary {
    pub takes: usize,
    pub ok: usize,
    pub flagged: usize,
    pub failed: usize,
    pub csv: String,
    pub seconds: f64,
    pub pooled: Vec<PooledSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PooledSummary {
    pub config: String,
    pub parameter: String,
    pub value: f64,
    pub se: f64,
    pub n_takes: usize,
    pub consistent: bool,
}

/// Fit a list of takes in parallel: the anchor takes by their own search, the others from the
/// device their configuration's anchors agree on, the missed anchors again from it, and the
/// encoder takes once more with the pooled series stiffness.
pub fn fit_campaign(
    store: &Store,
    takes: &[TakeRecord],
    rig: &RigConfig,
    opts: &FitOptions,
    quiet: bool,
) -> Vec<TakeFit> {
    let pb = crate::progress::bar(takes.len() as u64, "fit", quiet);
    // A take's fit from its series as read (an unreadable take fails with the reader's message).
    let fit_read = |rec: &TakeRecord, series: &Result<TakeSeries, StoreError>, opts: &FitOptions| -> TakeFit {
        match series {
            Ok(series) => fit_take(&rec.run, rec.take, &rec.take_id, series, &rig.constants, opts),
            Err(e) => {
                let mut f = super::TakeFit::empty(&rec.run, rec.take, &rec.take_id);
                f.flag("unreadable");
                f.message = e.to_string();
                f
            }
        }
    };
    let fit_one = |rec: &TakeRecord, opts: &FitOptions| -> TakeFit { fit_read(rec, &store.read_take(rec), opts) };
    // Each pass's takes are jobs of one take (`with_max_len(1)`): rayon otherwise splits a list
    // only as far as its threads need at the start, and a worker that ran out could not take over
    // the other's last takes (seed-1 thesis campaign, two cores: one idle for the last 1.05-1.45 s
    // of the second pass's 13-14 s; now the two end within 0.05 s of each other).
    //
    // Two passes (and a third for the later takes with an encoder log, below). First the anchor
    // takes (`is_anchor`: 1-2 Hz, where b, c, f and k_e are best determined): the leaders of each
    // configuration (`anchor_leaders`) by their own search from their rigid form, then the other
    // anchors from the device the leaders agree on (see `anchor_leaders`). Then the others, from
    // the device their configuration's anchors agree on (`configuration_hint`), which takes a
    // third of the simulations of an own search; a take is searched from its own rigid form as
    // well only where that hint is missing or left a reduced chi-square above 20. Free VMI
    // flywheels (VF) are all in the second pass: their start is the VFMin device with the VFMax
    // increment, far better than their own rigid form (thesis campaign: an own first pass left 3
    // in 4 above 2).
    let later = |r: &TakeRecord| opts.output_error && !is_anchor(r);
    let mut fits: Vec<TakeFit> = takes.iter().map(|r| super::TakeFit::empty(&r.run, r.take, &r.take_id)).collect();
    let anchors: Vec<usize> = (0..takes.len()).filter(|&i| !later(&takes[i])).collect();
    let leaders = if opts.output_error { anchor_leaders(takes, &anchors) } else { anchors.clone() };
    let leading: Vec<(usize, TakeFit)> = longest_first(takes, leaders.clone())
        .par_iter()
        .with_max_len(1)
        .map(|&i| {
            let f = fit_one(&takes[i], opts);
            pb.inc(1);
            (i, f)
        })
        .collect();
    for (i, f) in leading {
        fits[i] = f;
    }
    // The other anchors from the leaders' device, and by their own search as well where that
    // start is missing or left the force unexplained (a reduced chi-square above
    // `HINT_REFIT_CHI2`, the bound the leaders' own searches are refitted above, see `missed`).
    let followers: Vec<usize> = anchors.iter().copied().filter(|i| !leaders.contains(i)).collect();
    let pooled_leaders = pooled::pooled_parameters(&fits);
    let following: Vec<(usize, TakeFit)> = longest_first(takes, followers)
        .par_iter()
        .with_max_len(1)
        .map(|&i| {
            let series = store.read_take(&takes[i]);
            let hint = configuration_hint(&fits, &pooled_leaders, takes[i].run.config, &rig.constants, opts);
            let f = match hint {
                Some(h) => {
                    let fit = fit_read(&takes[i], &series, &FitOptions { start_hint: Some(h), ..opts.clone() });
                    let explained = fit.status != Status::Failed
                        && fit.diagnostics.reduced_chi2.is_some_and(|c| c <= HINT_REFIT_CHI2);
                    if explained { fit } else { better_of(fit, fit_read(&takes[i], &series, opts)) }
                }
                None => fit_read(&takes[i], &series, opts),
            };
            pb.inc(1);
            (i, f)
        })
        .collect();
    for (i, f) in following {
        fits[i] = f;
    }
    let pooled_first = pooled::pooled_parameters(&fits);
    let hints: Vec<Option<crate::model::DeviceParams>> =
        fits.iter().map(|f| configuration_hint(&fits, &pooled_first, f.run.config, &rig.constants, opts)).collect();
    // Anchor takes left unexplained (reduced chi-square above `HINT_REFIT_CHI2`) again, from the
    // device all the anchors of their configuration agree on; the refit is kept where it fits
    // better (a follower's fits from the leaders' start and its own search left 1-2 such takes a
    // seed that this refit improved: thesis campaigns, seeds 1-6, without it the p90 error of f
    // 0.541 -> 0.565 %). Only where the rigid form gives the flywheel inertia, as it does at
    // 1-2 Hz on every configuration but the encoder takes' bare shaft (which is not an anchor).
    // They need only the first pass's hints, so they run beside the second pass's takes (one
    // pool, no idle tail).
    let missed: Vec<usize> = (0..takes.len())
        .filter(|&i| {
            !later(&takes[i])
                && hints[i].is_some()
                && fits[i].status != Status::Failed
                && fits[i].diagnostics.rigid_b_kg.is_some_and(|b| b > 0.0)
                && fits[i].diagnostics.reduced_chi2.is_some_and(|c| c > HINT_REFIT_CHI2)
        })
        .collect();
    // The later takes with an encoder log wait for a third pass: their encoder stage needs the
    // series stiffness pooled over the takes that measure it (below), and fitted before it was
    // known they had to be read, prepared and put through the encoder stage a second time (the
    // thesis campaign's 41 encoder takes: 1.0-1.5 s of a 9-10 s fit).
    // So do the VF takes that do not give the sliders' law (`gives_slider_law`): they start from
    // the law the others give (`slider_refits`), known after the second pass.
    let third = |r: &TakeRecord| later(r) && (r.encoder_path.is_some() || (is_vf(r) && !gives_slider_law(r)));
    let mut jobs: Vec<(usize, bool)> = missed
        .iter()
        .map(|&i| (i, true))
        .chain((0..takes.len()).filter(|&i| later(&takes[i]) && !third(&takes[i])).map(|i| (i, false)))
        .collect();
    longest_jobs_first(takes, &mut jobs);
    // A later take: from its configuration's hint, and by its own search as well where needed.
    // The take is read once for both searches.
    let fit_later = |i: usize, opts: &FitOptions| -> TakeFit {
        let series = store.read_take(&takes[i]);
        let hinted = hints[i].as_ref().map(|h| {
            let from_hint = FitOptions { start_hint: Some(h.clone()), ..opts.clone() };
            let fit = fit_read(&takes[i], &series, &from_hint);
            // A VF sine that the campaign's sliders' law left far from the force (above the
            // restart chi-square) is fitted from its own slider grid as well, the better fit kept:
            // at the drives where the bench settles into other periodic motions (the VF family at
            // 3-5 mm and 0.3-1 Hz) the sliders held locked below the law's `w_on` reached 55-66
            // where the grid's shape gave 6-12 (VF-sin3-0.6 of seed 5, VF-sin5-0.6 of seed 6).
            let unexplained = fit.diagnostics.reduced_chi2.is_none_or(|c| c > super::output_error::RESTART_CHI2);
            if from_hint.slider_shape_hint.is_some() && unexplained && takes[i].run.wave == crate::runname::Wave::Sin {
                better_of(fit, fit_read(&takes[i], &series, &FitOptions { slider_shape_hint: None, ..from_hint }))
            } else {
                fit
            }
        });
        // Where the rigid form gives no inertia, the take's own search would hold b at zero, the
        // model error the hint's nuisance b removes (`fit_output_error`): the hinted fit stays.
        // So it does for a triangle: its rigid form is dominated by the reversal transients, and
        // the own search from it never did better (three synthetic campaigns: 39 of 39 triangles
        // with the hinted fit above the restart chi-square ended at 1e5-3e8 against the hint's
        // 20-320; 5 of 13 sines did better, e.g. VF-sin5-0.6 32 -> 2.2).
        let reproduced = hinted.as_ref().is_some_and(|f| {
            f.status != Status::Failed
                && (f.diagnostics.rigid_b_kg.is_none_or(|b| b <= 0.0)
                    || takes[i].run.wave == crate::runname::Wave::Tri
                    || f.diagnostics.reduced_chi2.is_some_and(|c| c <= super::output_error::RESTART_CHI2))
        });
        let fit = match hinted {
            Some(h) if reproduced => h,
            Some(h) => better_of(h, fit_read(&takes[i], &series, opts)),
            None => fit_read(&takes[i], &series, opts),
        };
        pb.inc(1);
        fit
    };
    let second_fits: Vec<(usize, bool, TakeFit)> = jobs
        .par_iter()
        .with_max_len(1)
        .map(|&(i, refit)| {
            if refit {
                return (i, true, fit_one(&takes[i], &FitOptions { start_hint: hints[i].clone(), ..opts.clone() }));
            }
            (i, false, fit_later(i, opts))
        })
        .collect();
    keep_fits(&mut fits, takes, second_fits);
    // The takes with an encoder log: the series stiffness of the device (pooled over the takes
    // that measure it) turns the measured force into elastic deflection. The later ones are
    // fitted with it; those fitted before (anchors) have their encoder stage again.
    let pooled_now = pooled::pooled_parameters(&fits);
    let prior = pooled::find(&pooled_now, "all", "k_e_n_per_m").map(|k| k.estimate);
    let with_prior = FitOptions { series_stiffness_prior: prior.or(opts.series_stiffness_prior), ..opts.clone() };
    // The law of the sliders the second pass's VF takes agree on (`gives_slider_law`): the third
    // pass's VF takes start from it, and those of the second pass it left unexplained (see
    // [`slider_refits`]) are fitted again from it, beside the third pass's takes, the refit kept
    // where it fits better.
    let (law, refit) = slider_refits(takes, &fits, &hints, &rig.constants);
    let with_law = FitOptions { slider_shape_hint: law, ..with_prior.clone() };
    let mut jobs: Vec<(usize, bool)> = refit
        .iter()
        .map(|&i| (i, true))
        .chain((0..takes.len()).filter(|&i| third(&takes[i])).map(|i| (i, false)))
        .collect();
    longest_jobs_first(takes, &mut jobs);
    let third_fits: Vec<(usize, bool, TakeFit)> = jobs
        .par_iter()
        .with_max_len(1)
        .map(|&(i, refit)| {
            if refit {
                let opts = FitOptions { start_hint: hints[i].clone(), slider_shape_hint: law, ..opts.clone() };
                return (i, true, fit_one(&takes[i], &opts));
            }
            (i, false, fit_later(i, if is_vf(&takes[i]) { &with_law } else { &with_prior }))
        })
        .collect();
    pb.finish_and_clear();
    keep_fits(&mut fits, takes, third_fits);
    if prior.is_some() {
        let redo: Vec<usize> = (0..takes.len())
            .filter(|&i| takes[i].encoder_path.is_some() && !third(&takes[i]) && fits[i].k_e.is_none())
            .collect();
        // Only the encoder stage runs again (the output-error fit does not depend on the prior).
        let refits: Vec<(usize, TakeFit)> = redo
            .par_iter()
            .with_max_len(1)
            .filter_map(|&i| {
                store
                    .read_take(&takes[i])
                    .ok()
                    .map(|series| (i, super::refit_encoder(&fits[i], &series, &rig.constants, &with_prior)))
            })
            .collect();
        for (i, f) in refits {
            fits[i] = f;
        }
    }
    fits
}

/// A key that orders takes by their fitting time, for the order of a pass: the drive period (the
/// thesis campaign's takes took 60 ms each at 0.05 Hz, 34 ms at 1 Hz, 23 ms at 10 Hz), doubled for a
/// free VMI flywheel (its sliders' lanes cost about three times a constant flywheel's per step).
/// Only the order depends on it: each take's fit is its own.
fn expected_cost(r: &TakeRecord) -> f64 {
    let per_cycle = 1.0 / r.run.frequency_hz.max(1e-3);
    if is_vf(r) { 2.0 * per_cycle } else { per_cycle }
}

/// The takes `indices` in the order a pass fits them: the longest expected first, so that the
/// pass ends on short takes and no worker waits long for the other's last one.
fn longest_first(takes: &[TakeRecord], mut indices: Vec<usize>) -> Vec<usize> {
    indices.sort_by(|&a, &b| expected_cost(&takes[b]).total_cmp(&expected_cost(&takes[a])));
    indices
}

/// Whether a take is of the free VMI flywheel (VF).
fn is_vf(r: &TakeRecord) -> bool {
    r.run.config == crate::runname::Config::VF
}

/// VF takes of the second pass of [`fit_campaign`], whose fits give the sliders' law
/// ([`slider_refits`]) that the campaign's other VF takes then start from (the third pass): sines
/// of at least 8 mm at 1 Hz or more, whose peak flywheel speed (36 rad/s and up on the thesis
/// bench) takes the sliders well out. On the thesis campaigns these are six takes, whose fits find
/// the thesis law (seed 1: w_on 18.5-20.3, w_full 58.8-60.1 rad/s, lag 0.080-0.088 s; truth 20,
/// 60, 0.082).
///
/// The other VF takes then need no slider grid of their own: where the drive's peak speed stays
/// below the law's `w_on` the sliders cannot move and the take is fitted with them locked, and
/// above it the search starts from the law. Thesis campaigns, seeds 1-6, against each VF take's
/// own grid (and the refits of [`slider_refits`] on all of them): the fit's simulated steps -7 to
/// -10 %, ok takes 1080 -> 1081, the p90 error of f 0.47-0.75 -> 0.48-0.62 %, VF coverage of b
/// 98.6 -> 99.2 %.
fn gives_slider_law(r: &TakeRecord) -> bool {
    is_vf(r) && r.run.wave == crate::runname::Wave::Sin && r.run.amplitude_mm >= 8.0 && r.run.frequency_hz >= 1.0
}

/// A pass's jobs `(take, refit)` in the order [`longest_first`] gives their takes.
fn longest_jobs_first(takes: &[TakeRecord], jobs: &mut [(usize, bool)]) {
    jobs.sort_by(|a, b| expected_cost(&takes[b.0]).total_cmp(&expected_cost(&takes[a.0])));
}

/// A pass's fits into `fits`: a take's fit, or a refit (`true`) kept where it fits better than
/// the fit it has ([`better_of`]).
fn keep_fits(fits: &mut [TakeFit], takes: &[TakeRecord], pass: Vec<(usize, bool, TakeFit)>) {
    for (i, refit, f) in pass {
        if refit {
            let old =
                std::mem::replace(&mut fits[i], super::TakeFit::empty(&takes[i].run, takes[i].take, &takes[i].take_id));
            fits[i] = better_of(old, f);
        } else {
            fits[i] = f;
        }
    }
}

/// Anchors of a configuration fitted by their own search in the first pass of [`fit_campaign`]
/// ([`anchor_leaders`]).
const ANCHOR_LEADERS: usize = 2;

/// The anchors (`anchors`, see [`is_anchor`]) that the first pass of [`fit_campaign`] fits by
/// their own search: of each configuration, [`ANCHOR_LEADERS`] at its lowest anchor frequency,
/// those of the amplitudes nearest its anchors' median amplitude, or all of its anchors where
/// there are at most one more than that. The configuration's other anchors start from the device
/// the leaders agree on: its anchors share the device (b, c, f, k_e and the gap), and an own
/// search (a grid of gaps and compliances and LM from three of its points) costs 2-3 times a
/// hinted fit. Thesis campaigns, seeds 1-6, against all anchors by their own search: simulated
/// steps -10 to -18 %, ok takes 1081 -> 1082, the anchors' median and p90 errors of b
/// 0.010 / 0.025 -> 0.011 / 0.028 %, coverage of b and c unchanged (100 and 99 %); over all
/// takes the p90 errors of b, c, f 0.240 / 0.326 / 0.527 -> 0.245 / 0.338 / 0.541 %, coverage
/// 97.8 / 97.8 / 97.7 -> 98.0 / 97.8 / 97.9 %.
fn anchor_leaders(takes: &[TakeRecord], anchors: &[usize]) -> Vec<usize> {
    let mut configs: Vec<crate::runname::Config> = anchors.iter().map(|&i| takes[i].run.config).collect();
    configs.sort_by_key(|c| c.to_string());
    configs.dedup();
    let mut leaders = Vec::new();
    for config in configs {
        let mut of: Vec<usize> = anchors.iter().copied().filter(|&i| takes[i].run.config == config).collect();
        if of.len() <= ANCHOR_LEADERS + 1 {
            leaders.extend(of);
            continue;
        }
        let mut amplitudes: Vec<f64> = of.iter().map(|&i| takes[i].run.amplitude_mm).collect();
        amplitudes.sort_by(f64::total_cmp);
        let median_mm = amplitudes[amplitudes.len() / 2];
        let lowest_hz = of.iter().map(|&i| takes[i].run.frequency_hz).fold(f64::INFINITY, f64::min);
        let key = |i: usize| {
            let r = &takes[i].run;
            (r.frequency_hz - lowest_hz, (r.amplitude_mm - median_mm).abs(), takes[i].take)
        };
        of.sort_by(|&a, &b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.total_cmp(&kb.0).then(ka.1.total_cmp(&kb.1)).then(ka.2.cmp(&kb.2))
        });
        leaders.extend(of.into_iter().take(ANCHOR_LEADERS));
    }
    leaders
}

/// Takes of the first pass of [`fit_campaign`]: 1-2 Hz, not VF (their hint is the locked
/// flywheel's) nor Enco (the bare shaft's inertia is below the noise; their hint is the CF
/// device's spring, damping and friction). At 1-2 Hz the inertial force is well above the noise
/// at every amplitude and the frame follows; slower takes hold b at the noise bound, faster ones
/// meet the series resonance, where the own search misses most often.
fn is_anchor(r: &TakeRecord) -> bool {
    use crate::runname::Config;
    !matches!(r.run.config, Config::VF | Config::Enco) && (1.0..=2.0).contains(&r.run.frequency_hz)
}

/// The law of the sliders (their speeds and lag, the increment) that the campaign's well-fitted
/// VF takes agree on, and the VF takes to fit again from it: those whose reduced chi-square stayed
/// above [`SLIDER_REFIT_CHI2`] with the sliders locked or with a law of their own that is not the
/// campaign's ([`SLIDER_LAW_TOLERANCE`]), and whose drive's peak flywheel speed passes the law's
/// `w_on` (below it the sliders cannot move).
///
/// A take's own search starts its sliders from a grid of shapes on the scale of the take's peak
/// speed, evaluated at the hint's `b`, `c` and `f`, and frees them only where one gains clearly
/// there. Where the peak speed is just above `w_on` (the thesis flywheel: 20 rad/s; VF-sin5-1
/// peaks at 22.7 rad/s), the sliders move about a millimetre (b 463.8 -> 467.3 kg), no grid shape
/// gained, and the swing went into c and f: on VF-sin5-1 of every thesis campaign c +0.14 % and
/// f -0.6 %, at z up to +4.5 and -4.6. The VF takes that do free the sliders find one law: on
/// seed 1 the 22 sines at 0.6-2 Hz with a reduced chi-square up to 2 gave `w_on` 18.5-21.0 rad/s,
/// `w_full` 57.3-61.1 rad/s and a lag of 0.077-0.089 s (truth 20, 60, 0.082). The campaign takes
/// it from the second pass's VF takes ([`gives_slider_law`]); the third pass's start from it, and
/// the second pass's it leaves unexplained are refitted from it. Refitted from it after every VF
/// take's own search (thesis campaigns, seeds 1-6): VF-sin5-1 c and f within 1.5 standard errors
/// (z up to +4.5 and -4.6 before), 1-3 other locked sines a seed nearer the force, and
/// VF-tri15-0.5, whose own law left it at reduced chi-squares of 58-167 (`model_misfit` on five
/// seeds), at 8-20 and `ok`.
///
/// `None` and no takes where fewer than [`SLIDER_LAW_TAKES`] VF takes give the law.
fn slider_refits(
    takes: &[TakeRecord],
    fits: &[TakeFit],
    hints: &[Option<crate::model::DeviceParams>],
    rig: &crate::rig::RigConstants,
) -> (Option<super::vmi::VmiShape>, Vec<usize>) {
    use crate::runname::Wave;
    let vf = |i: usize| is_vf(&takes[i]) && fits[i].status != Status::Failed;
    let chi2 = |i: usize| fits[i].diagnostics.reduced_chi2.unwrap_or(f64::INFINITY);
    let laws: Vec<super::vmi::VmiShape> = (0..takes.len())
        .filter(|&i| vf(i) && fits[i].status == Status::Ok && chi2(i) <= SLIDER_LAW_CHI2)
        .filter_map(|i| fits[i].diagnostics.model_sliders)
        .collect();
    if laws.len() < SLIDER_LAW_TAKES {
        return (None, Vec::new());
    }
    let median = |value: &dyn Fn(&super::vmi::VmiShape) -> f64| {
        let mut v: Vec<f64> = laws.iter().map(value).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let law = super::vmi::VmiShape {
        b_min_kg: median(&|l| l.b_min_kg),
        increment_kg: median(&|l| l.increment_kg),
        omega_on_rad_s: median(&|l| l.omega_on_rad_s),
        omega_full_rad_s: median(&|l| l.omega_full_rad_s),
        lag_s: median(&|l| l.lag_s),
    };
    let peak_speed = |r: &crate::runname::RunName| {
        let (a, f) = (r.amplitude_mm * 1e-3, r.frequency_hz);
        rig.transmission_rad_per_m()
            * if r.wave == Wave::Tri { 4.0 * a * f } else { 2.0 * std::f64::consts::PI * a * f }
    };
    // A fitted law is the campaign's where its speeds are within a tenth of the law's and its lag
    // within a fifth.
    let agrees = |s: &super::vmi::VmiShape| {
        (s.lag_s / law.lag_s - 1.0).abs() <= 2.0 * SLIDER_LAW_TOLERANCE
            && (s.omega_on_rad_s / law.omega_on_rad_s - 1.0).abs() <= SLIDER_LAW_TOLERANCE
            && (s.omega_full_rad_s / law.omega_full_rad_s - 1.0).abs() <= SLIDER_LAW_TOLERANCE
    };
    let refit: Vec<usize> = (0..takes.len())
        .filter(|&i| {
            vf(i)
                && hints[i].is_some()
                && chi2(i).is_finite()
                && chi2(i) > SLIDER_REFIT_CHI2
                && peak_speed(&takes[i].run) > law.omega_on_rad_s
                && !fits[i].diagnostics.model_sliders.is_some_and(|s| agrees(&s))
        })
        .collect();
    (Some(law), refit)
}

/// Reduced chi-square of a VF take fitted with its sliders locked above which the campaign fits
/// it again from the sliders' law ([`slider_refits`]); a converged fit reproduces the force to 1-2.
const SLIDER_REFIT_CHI2: f64 = 2.0;

/// Relative difference of a fitted slider law's speeds from the campaign's within which it agrees
/// with it (twice that for the lag, [`slider_refits`]).
const SLIDER_LAW_TOLERANCE: f64 = 0.1;

/// Most reduced chi-square, and fewest takes, of the VF fits the sliders' law is the median of.
const SLIDER_LAW_CHI2: f64 = 2.0;
const SLIDER_LAW_TAKES: usize = 3;

/// Reduced chi-square above which the campaign refits a take from its configuration's hint
/// (kept where it reproduces the force better). A converged fit reproduces the force to ~1-2.
const HINT_REFIT_CHI2: f64 = 3.0;

/// Of a take's fit and its refit, the refit where it did not fail and reproduces the force better
/// (a lower reduced chi-square).
fn better_of(fit: TakeFit, refit: TakeFit) -> TakeFit {
    let better = match (refit.diagnostics.reduced_chi2, fit.diagnostics.reduced_chi2) {
        (Some(new), Some(old)) => new < old,
        (Some(_), None) => fit.status == Status::Failed,
        _ => false,
    };
    if better && refit.status != Status::Failed { refit } else { fit }
}

/// The device a configuration's good takes agree on, as a start for its other takes: the pooled
/// inertance of the configuration, the device-wide series stiffness and backlash where pooled,
/// and the median damping, friction and friction split of its good takes. `None` without a
/// pooled inertance. A free VMI flywheel (VF) has none of its own: its hint is
/// the same flywheel with the sliders locked, VFMin (the inertance at the inner stop, damping,
/// friction and split of the VFMin takes), with the sliders' increment `b(VFMax) - b(VFMin)`
/// (the speeds of its law are searched, see `output_error::fit_output_error`). The encoder takes
/// (Enco, the bare shaft) have no good takes of their own (b is below the noise): theirs is the CF
/// device without its inertance (NaN), the take's own rigid form starting b
/// (`output_error::nuisance_inertance_start`).
fn configuration_hint(
    fits: &[TakeFit],
    pooled_now: &[pooled::PooledParameter],
    config: crate::runname::Config,
    rig: &crate::rig::RigConstants,
    opts: &FitOptions,
) -> Option<crate::model::DeviceParams> {
    use crate::runname::Config;
    // The encoder takes' device is the hydraulic one of CF with the bare shaft: no inertance.
    let locked = match config {
        Config::VF => Config::VFMin,
        Config::Enco => Config::CF,
        other => other,
    };
    let name = locked.to_string();
    let b = if config == Config::Enco { f64::NAN } else { pooled::find(pooled_now, &name, "b_kg")?.estimate.value };
    let vmi = if config == Config::VF {
        let b_max = pooled::find(pooled_now, &Config::VFMax.to_string(), "b_kg")?.estimate.value;
        // The speeds only make the parameter set valid; the fit reads the increment.
        let shape = super::vmi::VmiShape {
            b_min_kg: b,
            increment_kg: b_max - b,
            omega_on_rad_s: 1.0,
            omega_full_rad_s: 2.0,
            lag_s: 0.0,
        };
        Some(shape.to_params(rig.transmission_rad_per_m(), &super::vmi::SliderStops::assumed())?)
    } else {
        None
    };
    let good: Vec<&TakeFit> =
        fits.iter().filter(|f| f.run.config == locked && f.is_good() && f.status == Status::Ok).collect();
    let median = |mut v: Vec<f64>| -> Option<f64> {
        v.retain(|x| x.is_finite());
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(v[v.len() / 2])
    };
    let c = median(good.iter().filter_map(|f| f.c.map(|e| e.value)).collect())?;
    let f = median(good.iter().filter_map(|f| f.f.map(|e| e.value)).collect())?;
    let share = median(good.iter().filter_map(|f| f.diagnostics.flywheel_friction_share).collect())
        .unwrap_or(opts.flywheel_friction_share);
    // The series stiffness and the backlash where pooled; before the encoder pass the backlash
    // never is (it comes from the encoder takes), and at low frequency nor is k_e: then the
    // medians of what the good takes' own output-error fits found (their `model_k_e` and the
    // force's dead band). From a rigid spring and no gap the refit's LM did not find them (a VF
    // take of the sample campaign ended at k_e 3e9 N/m and a 1 um gap, c 6 % off).
    let k_e = pooled::find(pooled_now, "all", "k_e_n_per_m")
        .map(|p| p.estimate.value)
        .or_else(|| median(good.iter().filter_map(|f| f.diagnostics.model_k_e_n_per_m).collect()))
        .unwrap_or(f64::INFINITY);
    let band_mm = pooled::find(pooled_now, "all", "backlash_mm")
        .map(|p| p.estimate.value)
        .or_else(|| median(good.iter().filter_map(|f| f.diagnostics.backlash_force_mm).collect()))
        .unwrap_or(0.0);
    Some(crate::model::DeviceParams {
        inertance_kg: b,
        damping_ns_per_m: c,
        motor_friction_n: f * (1.0 - share),
        flywheel_friction_n: f * share,
        series_stiffness_n_per_m: k_e,
        backlash_half_m: 0.5e-3 * band_mm,
        load_cell_offset_n: 0.0,
        vmi,
    })
}

/// Fit every take of a store, pool per configuration, and write `fits.parquet`,
/// `b_omega.parquet`, `pooled.parquet` and the CSV at `csv_path`; failed takes are named on stderr.
pub fn fit_store(
    store: &Store,
    rig: &RigConfig,
    opts: &FitOptions,
    csv_path: &std::path::Path,
    quiet: bool,
) -> anyhow::Result<FitSummary> {
    let t_start = std::time::Instant::now();
    let takes = store.takes()?;
    let mut fits = fit_campaign(store, &takes, rig, opts, quiet);
    let pooled = pooled::pooled_parameters(&fits);
    pooled::check_vmi_bounds(&mut fits, &pooled);

    let gr = rig.constants.transmission_rad_per_m();
    let mut df = table::fits_frame(&fits, gr).map_err(|e| anyhow::anyhow!("building fits table: {e}"))?;
    store.write_parquet("fits.parquet", &mut df)?;
    let mut bo = table::b_omega_frame(&fits).map_err(|e| anyhow::anyhow!("building b_omega table: {e}"))?;
    store.write_parquet("b_omega.parquet", &mut bo)?;
    let mut pf = pooled_frame(&pooled).map_err(|e| anyhow::anyhow!("building pooled table: {e}"))?;
    store.write_parquet("pooled.parquet", &mut pf)?;
    write_atomic(csv_path, table::to_csv(&fits, gr).as_bytes())
        .with_context(|| format!("writing {}", csv_path.display()))?;

    for f in fits.iter().filter(|f| f.status == Status::Failed) {
        eprintln!("failed: {}: {} ({})", f.take_id, f.message, f.flags_joined());
    }
    let count = |s: Status| fits.iter().filter(|f| f.status == s).count();
    Ok(FitSummary {
        takes: fits.len(),
        ok: count(Status::Ok),
        flagged: count(Status::Flagged),
        failed: count(Status::Failed),
        csv: csv_path.display().to_string(),
        seconds: t_start.elapsed().as_secs_f64(),
        pooled: pooled
            .iter()
            .map(|p| PooledSummary {
                config: p.config.clone(),
                parameter: p.parameter.clone(),
                value: p.estimate.value,
                se: p.estimate.se,
                n_takes: p.n_takes,
                consistent: p.consistent,
            })
            .collect(),
    })
}

/// `benchproc fit`.
pub fn run_cli(args: FitArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let root = args.store.clone().unwrap_or_else(|| PathBuf::from(DEFAULT_STORE));
    let store = Store::open(&root)?;
    let rig = crate::rig::RigConfig::load_or_default(args.rig.as_deref())?;
    let opts = FitOptions { output_error: !args.rigid_only, draw_seed: args.draw_seed, ..FitOptions::default() };
    let csv_path = args.out.clone().unwrap_or_else(|| store.path("fits.csv"));
    let summary = fit_store(&store, &rig, &opts, &csv_path, g.quiet || g.json)?;
    if let Some(table) = crate::profile::table() {
        eprint!("{table}");
    }
    if g.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !g.quiet {
        println!(
            "fit: {} takes: {} ok, {} flagged, {} failed in {:.2} s -> {}",
            summary.takes, summary.ok, summary.flagged, summary.failed, summary.seconds, summary.csv
        );
        for p in &summary.pooled {
            if p.parameter == "b_kg" || p.config == "all" {
                println!(
                    "  {:>5} {:<12} {:.6e} +- {:.2e} ({} takes{})",
                    p.config,
                    p.parameter,
                    p.value,
                    p.se,
                    p.n_takes,
                    if p.consistent { "" } else { ", INCONSISTENT" }
                );
            }
        }
    }
    Ok(if summary.failed > 0 { Outcome::SomeRejected } else { Outcome::Clean })
}

/// The `pooled` data frame.
pub fn pooled_frame(p: &[pooled::PooledParameter]) -> PolarsResult<DataFrame> {
    DataFrame::new(
        p.len(),
        vec![
            Column::new("config".into(), p.iter().map(|x| x.config.clone()).collect::<Vec<_>>()),
            Column::new("parameter".into(), p.iter().map(|x| x.parameter.clone()).collect::<Vec<_>>()),
            Column::new("value".into(), p.iter().map(|x| x.estimate.value).collect::<Vec<f64>>()),
            Column::new("se".into(), p.iter().map(|x| x.estimate.se).collect::<Vec<f64>>()),
            Column::new("lo95".into(), p.iter().map(|x| x.estimate.lo95()).collect::<Vec<f64>>()),
            Column::new("hi95".into(), p.iter().map(|x| x.estimate.hi95()).collect::<Vec<f64>>()),
            Column::new("n_takes".into(), p.iter().map(|x| x.n_takes as u64).collect::<Vec<u64>>()),
            Column::new("chi2".into(), p.iter().map(|x| x.chi2).collect::<Vec<f64>>()),
            Column::new("dof".into(), p.iter().map(|x| x.dof as u64).collect::<Vec<u64>>()),
            Column::new("p_value".into(), p.iter().map(|x| x.p_value).collect::<Vec<f64>>()),
            Column::new("consistent".into(), p.iter().map(|x| x.consistent).collect::<Vec<bool>>()),
        ],
    )
}

/// Write to a temporary name next to `path`, then rename (never a half-written file).
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "fits.csv".into());
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::vmi::VmiShape;
    use crate::rig::RigConstants;
    use crate::runname::{Config, RunName, Wave};

    fn record(config: Config, amplitude_mm: f64, frequency_hz: f64) -> TakeRecord {
        let run = RunName { config, wave: Wave::Sin, amplitude_mm, frequency_hz };
        TakeRecord {
            run,
            take: 1,
            take_id: run.to_string(),
            series_path: String::new(),
            encoder_path: None,
            source_hashes: Vec::new(),
        }
    }

    fn fitted(r: &TakeRecord, status: Status, chi2: f64, sliders: Option<VmiShape>) -> TakeFit {
        let mut f = TakeFit::empty(&r.run, r.take, &r.take_id);
        f.status = status;
        f.diagnostics.reduced_chi2 = Some(chi2);
        f.diagnostics.model_sliders = sliders;
        f
    }

    fn law(on: f64, full: f64, lag: f64) -> VmiShape {
        VmiShape { b_min_kg: 464.0, increment_kg: 65.6, omega_on_rad_s: on, omega_full_rad_s: full, lag_s: lag }
    }

    #[test]
    fn a_configurations_leading_anchors_are_at_its_lowest_anchor_frequency_nearest_its_median_amplitude() {
        // CF: ten anchors, 1 and 2 Hz at 3-15 mm (median 8 mm): 8 and 10 mm at 1 Hz (10 mm is
        // 2 mm from the median, 5 mm is 3). VFMax: three anchors, at most one more than the
        // leaders, all of them lead.
        let mut takes: Vec<TakeRecord> = Vec::new();
        for frequency_hz in [2.0, 1.0] {
            for amplitude_mm in [3.0, 5.0, 8.0, 10.0, 15.0] {
                takes.push(record(Config::CF, amplitude_mm, frequency_hz));
            }
        }
        for (amplitude_mm, frequency_hz) in [(3.0, 2.0), (15.0, 1.0), (8.0, 2.0)] {
            takes.push(record(Config::VFMax, amplitude_mm, frequency_hz));
        }
        let anchors: Vec<usize> = (0..takes.len()).collect();
        let names: Vec<String> =
            anchor_leaders(&takes, &anchors).into_iter().map(|i| takes[i].take_id.clone()).collect();
        assert_eq!(names, ["CF-sin8-1", "CF-sin10-1", "VFMax-sin3-2", "VFMax-sin15-1", "VFMax-sin8-2"]);
    }

    #[test]
    fn the_sliders_law_is_the_median_of_the_good_vf_fits_and_refits_the_unexplained_ones_it_reaches() {
        let rig = RigConstants::default();
        let takes = vec![
            record(Config::VF, 10.0, 1.0),
            record(Config::VF, 10.0, 1.5),
            record(Config::VF, 10.0, 2.0),
            // Not in the law: a reduced chi-square above 2 (with a law of its own far from the
            // campaign's: refitted), and a flagged fit.
            record(Config::VF, 15.0, 2.0),
            record(Config::VF, 8.0, 2.0),
            // Locked, unexplained, peak speed 2 pi 5 mm 1 Hz G = 22.7 rad/s above w_on: refitted.
            record(Config::VF, 5.0, 1.0),
            // Locked but peaking at 6.8 rad/s, below w_on; locked and explained; without a hint;
            // not a VF take.
            record(Config::VF, 3.0, 0.5),
            record(Config::VF, 8.0, 0.6),
            record(Config::VF, 10.0, 0.5),
            record(Config::VFMin, 5.0, 1.0),
            // Unexplained with a law of its own that is not the campaign's (lag 30 % off): refitted;
            // the same, explained (flagged: not in the law); unexplained with the campaign's law
            // (within 10 %, lag 20 %).
            record(Config::VF, 15.0, 0.5),
            record(Config::VF, 15.0, 0.6),
            record(Config::VF, 15.0, 0.7),
        ];
        let fits = vec![
            fitted(&takes[0], Status::Ok, 1.2, Some(law(19.5, 61.0, 0.084))),
            fitted(&takes[1], Status::Ok, 0.9, Some(law(20.0, 59.0, 0.080))),
            fitted(&takes[2], Status::Ok, 2.0, Some(law(20.5, 60.0, 0.082))),
            fitted(&takes[3], Status::Ok, 2.5, Some(law(30.0, 90.0, 0.2))),
            fitted(&takes[4], Status::Flagged, 1.0, Some(law(30.0, 90.0, 0.2))),
            fitted(&takes[5], Status::Ok, 3.0, None),
            fitted(&takes[6], Status::Ok, 4.0, None),
            fitted(&takes[7], Status::Ok, 1.9, None),
            fitted(&takes[8], Status::Ok, 3.0, None),
            fitted(&takes[9], Status::Ok, 3.0, None),
            fitted(&takes[10], Status::Flagged, 60.0, Some(law(20.0, 60.0, 0.107))),
            fitted(&takes[11], Status::Flagged, 1.5, Some(law(20.0, 60.0, 0.107))),
            fitted(&takes[12], Status::Ok, 5.0, Some(law(21.9, 54.1, 0.098))),
        ];
        let hint = Some(crate::model::DeviceParams::thesis_default(Config::VFMin, &rig));
        let mut hints = vec![hint; takes.len()];
        hints[8] = None;
        let (found, refit) = slider_refits(&takes, &fits, &hints, &rig);
        let found = found.expect("three good VF fits give the law");
        assert_eq!((found.omega_on_rad_s, found.omega_full_rad_s, found.lag_s), (20.0, 60.0, 0.082));
        assert_eq!(refit, vec![3, 5, 10]);
        // Fewer than three good fits: no law, nothing refitted.
        let mut few = fits.clone();
        few[2].status = Status::Flagged;
        assert_eq!(slider_refits(&takes, &few, &hints, &rig), (None, Vec::new()));
    }
}
