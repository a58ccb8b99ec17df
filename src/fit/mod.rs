//! Identification (`benchproc fit`): per take, the parameters of the bench model of model.md
//! (b, c, f, k_e, F0, backlash, b(omega) for VF) with standard errors and quality flags.
//!
//! Per take ([`fit_take`], pure, no I/O):
//! 1. `preprocess`: uniform sampling, cycles, warm-up cut, tracking check;
//! 2. `spectral`: a window of whole cycles, its harmonics and the force noise around them;
//! 3. `linear`: rigid form R by weighted linear least squares on the harmonics (with
//!    `--rigid-only`, `vf`: a speed-dependent inertance for free VMI sliders); 50 Hz hum found
//!    in its residual and removed, then refitted;
//! 4. `output_error`: the full model (k_e, friction, offset, backlash, and for VF the sliders
//!    of `vmi`, whose quasi-static law gives b(omega)) simulated against the measured
//!    displacement, Levenberg-Marquardt from the rigid solution;
//! 5. `encoder`: for takes with an encoder log, alignment and backlash from the dead band;
//! 6. `identifiability` and `uncertainty`: empty + flag what the data cannot tell;
//! 7. `holdout`: fit on the first cycles, predict the rest.
//!
//! Across takes (`pooled`): shared b, k_e, backlash per configuration with a consistency
//! check, and the VFMin/VFMax bounds for VF. The store-facing glue is in `cli`.

pub mod cli;
pub mod encoder;
pub mod holdout;
pub mod identifiability;
pub mod linear;
pub mod output_error;
pub mod pooled;
pub mod preprocess;
pub mod spectral;
pub mod table;
pub mod uncertainty;
pub mod vf;
pub mod vmi;

pub use cli::{FitArgs, FitSummary, fit_store, run_cli};

use rustfft::num_complex::Complex64;

use crate::model::DeviceParams;
use crate::rig::RigConstants;
use crate::runname::{Config, RunName, Wave};
use crate::store::TakeSeries;
use spectral::{CycleWindow, forward, forward_half};
use uncertainty::Estimate;

/// Why a take could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("only {samples} samples")]
    TooShort { samples: usize },
    #[error("{0}")]
    Sampling(String),
    #[error("{0}")]
    NoCycles(String),
    #[error("least squares: {0}")]
    Singular(String),
    #[error("encoder: {0}")]
    Encoder(String),
}

impl FitError {
    /// The flag a failed take carries in the `flags` column.
    pub fn flag(&self) -> &'static str {
        match self {
            FitError::TooShort { .. } => "too_short",
            FitError::Sampling(_) => "bad_sampling",
            FitError::NoCycles(_) => "no_cycles",
            FitError::Singular(_) => "singular",
            FitError::Encoder(_) => "encoder_failed",
        }
    }
}

/// Tunable choices of the fit, with documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Harmonics up to this frequency enter the fits, Hz (holds the backlash spikes and the
    /// k_e resonance; above it there is mostly noise).
    pub cutoff_hz: f64,
    /// Mains frequency searched for hum, Hz, and the half-width of the search band.
    pub hum_hz: f64,
    pub hum_band_hz: f64,
    /// A hum line must be this many times the median power of its band.
    pub hum_snr: f64,
    /// The frame followed when the measured amplitude is within this fraction of the
    /// reference and the distortion (relative r.m.s. of the extra harmonics) below the next.
    pub tracking_amplitude_tol: f64,
    pub tracking_distortion_tol: f64,
    /// `b` needs a peak inertial force of at least this many force-noise standard deviations.
    pub inertial_snr_min: f64,
    /// ... and a relative standard error at most this.
    pub b_rel_se_max: f64,
    /// `k_e` needs `b w^2 / k_e` at least this, and a relative standard error at most the next.
    pub stiffness_ratio_min: f64,
    pub k_e_rel_se_max: f64,
    /// `c` and `f` need a relative standard error at most this.
    pub cf_rel_se_max: f64,
    /// Reduced chi-square of the output-error fit above which a take with an identified `b`
    /// is flagged `model_misfit`: the search ended outside the optimum's basin, or the take
    /// is not what the model describes. Converged fits of the thesis campaign (<= 2 Hz) give
    /// 0.2-25. Between 50 and 100 the 95 % intervals of b covered the truth on 1 of 3 takes on
    /// each of two synthetic devices (thesis, and b 410 kg / c 4500 N s/m / f 44 N), between 20
    /// and 50 on 21 of 25; above 100, 5 of 10 (b up to 71 % off). Its `b`, `c`, `f` and `k_e`
    /// are then left empty (see `fit_take_inner`).
    pub misfit_chi2_max: f64,
    /// Backlash needs a standard error of the full band at most this, m.
    pub backlash_se_max_m: f64,
    /// Run the nonlinear output-error stage (off: rigid form only).
    pub output_error: bool,
    /// Share of the Coulomb friction acting on the flywheel bearing (`f_w / f`) in the
    /// simulation; the rest acts at the motor. Only matters while the backlash gap is open;
    /// default 0.15: seal friction dominant, bearing friction small (model.md, thesis 4.3).
    pub flywheel_friction_share: f64,
    /// Speed nodes of the piecewise-linear `b(omega)` of VF takes.
    pub vf_nodes: usize,
    /// Series stiffness to use where a take cannot measure it itself (encoder takes), with
    /// its standard error; usually the pooled CF value.
    pub series_stiffness_prior: Option<Estimate>,
    /// A device to start the output-error search from as well (besides the rigid form and the
    /// grid): the campaign's second pass gives the takes the search missed the pooled
    /// parameters of their configuration (`cli::fit_campaign`).
    pub start_hint: Option<DeviceParams>,
    /// The sliders' law (their speeds and lag) the campaign's VF takes agree on (`cli::fit_campaign`):
    /// a VF take's search from the hint starts from that shape instead of its own slider grid's,
    /// with the sliders locked where the take's peak speed stays below the law's `w_on`
    /// (`output_error::fit_output_error`).
    pub slider_shape_hint: Option<vmi::VmiShape>,
    /// Seed of the standard errors' Monte-Carlo draws (displacement noise and small parameter
    /// moves, `uncertainty::simulated_fit_covariance`); 0, the default, gives each take the
    /// draws of its own fixed seed.
    pub draw_seed: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            cutoff_hz: 200.0,
            hum_hz: 50.0,
            hum_band_hz: 2.0,
            hum_snr: 30.0,
            tracking_amplitude_tol: 0.05,
            tracking_distortion_tol: 0.05,
            inertial_snr_min: 3.0,
            b_rel_se_max: 0.2,
            stiffness_ratio_min: 0.01,
            k_e_rel_se_max: 0.1,
            cf_rel_se_max: 0.25,
            misfit_chi2_max: 50.0,
            backlash_se_max_m: 0.01e-3,
            output_error: true,
            flywheel_friction_share: 0.15,
            vf_nodes: 6,
            series_stiffness_prior: None,
            start_hint: None,
            slider_shape_hint: None,
            draw_seed: 0,
        }
    }
}

/// `ok`, `flagged` (fitted, with reasons) or `failed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Ok,
    Flagged,
    Failed,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Flagged => "flagged",
            Status::Failed => "failed",
        }
    }
}

/// Flags that inform without questioning the fit (the status stays `ok`). The series stiffness
/// and the backlash are invisible in most takes by design of the test (k_e below a few Hz, the
/// backlash without an encoder): those values are empty and flagged, but the take's b, c and f
/// are no less trustworthy for it, so a campaign's good takes are not all marked `flagged`.
pub const INFORMATIONAL_FLAGS: [&str; 5] =
    ["warmup_excluded", "missing_samples", "hum_removed", "k_e_unidentifiable", "backlash_unidentifiable"];

/// One point of the identified `b(omega)` of a VF take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InertancePoint {
    /// Flywheel speed `|omega| = G |y'|`, rad/s.
    pub omega_rad_s: f64,
    pub b: Estimate,
}

/// Everything identified from one take.
#[derive(Debug, Clone, PartialEq)]
pub struct TakeFit {
    pub run: RunName,
    pub take: u32,
    pub take_id: String,
    pub status: Status,
    pub flags: Vec<String>,
    /// Why the take failed, or notes on what was done.
    pub message: String,
    pub b: Option<Estimate>,
    pub c: Option<Estimate>,
    pub f: Option<Estimate>,
    pub k_e: Option<Estimate>,
    pub f0: Option<Estimate>,
    /// Full backlash dead band `2 delta`, m of terminal displacement.
    pub backlash_m: Option<Estimate>,
    pub nrmse: Option<f64>,
    pub r2: Option<f64>,
    pub n_samples: usize,
    pub cycles_used: usize,
    /// Normalised r.m.s. error of the held-out cycles predicted from the others.
    pub holdout_nrmse: Option<f64>,
    /// Drive frequency measured from the displacement, Hz.
    pub frequency_measured_hz: Option<f64>,
    /// Force noise (non-periodic part of the force), N.
    pub force_noise_n: Option<f64>,
    /// Peak inertial force `b A w^2`, N.
    pub peak_inertial_n: Option<f64>,
    /// `b w^2 / k_e` at the drive frequency.
    pub stiffness_ratio: Option<f64>,
    /// Encoder alignment when an encoder was used (`encoder::EncoderFit`): the MTS time of the
    /// log's mid time `encoder_mid_log_s` (DAQ clock) less that mid time, s; the clock-rate
    /// difference, ppm; and the angle's scale against `G S` (its sign the encoder's direction,
    /// or a half-period ambiguity of the offset).
    pub encoder_offset_s: Option<f64>,
    pub encoder_rate_ppm: Option<f64>,
    pub encoder_mid_log_s: Option<f64>,
    pub encoder_angle_scale: Option<f64>,
    /// VF takes: inertance against flywheel speed.
    pub b_omega: Vec<InertancePoint>,
    /// The raw estimates even where not identifiable (for diagnostics in the Parquet).
    pub diagnostics: Diagnostics,
}

/// Values kept for the report and for debugging, never in the CSV.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Diagnostics {
    pub rigid_b_kg: Option<f64>,
    pub tracking_amplitude_ratio: Option<f64>,
    pub tracking_distortion: Option<f64>,
    pub hum_n: Option<f64>,
    pub output_error_iterations: Option<usize>,
    /// Reduced chi-square of the final model (the output-error fit where it ran, else the
    /// rigid form) against the measured noise.
    pub reduced_chi2: Option<f64>,
    /// Dead band of the output-error fit (force only), mm.
    pub backlash_force_mm: Option<f64>,
    /// Share `f_w / f` of the friction at the flywheel bearing, where the output-error fit
    /// identified it (the flywheel has inertia).
    pub flywheel_friction_share: Option<f64>,
    /// Standard error of `flywheel_friction_share` (the output-error fit's), same unit.
    pub flywheel_friction_share_se: Option<f64>,
    /// The parameters of the model the output-error prediction (`nrmse`) used, where that
    /// stage ran, reported or not: b (fitted; from the campaign hint, as a nuisance, where the
    /// take cannot measure it; else held at the rigid value), c, f, its split (fitted or held
    /// at the assumed share), and `k_e` (`None`: rigid, zero compliance).
    pub model_b_kg: Option<f64>,
    pub model_c_ns_per_m: Option<f64>,
    pub model_f_n: Option<f64>,
    pub model_flywheel_friction_share: Option<f64>,
    pub model_k_e_n_per_m: Option<f64>,
    /// The sliders' shape in that model, where the sliders were fitted (a free VMI flywheel whose
    /// force needed them; `b_min_kg` is `model_b_kg`). `None`: a constant inertia.
    pub model_sliders: Option<vmi::VmiShape>,
    /// That model's settled cycle, the one its prediction and `nrmse` come from
    /// (`output_error::OutputErrorFit::predicted_cycle`): one period of force, N, on equally
    /// spaced phases from the analysis window's first sample, in single precision (1e-4 N at
    /// 2 kN, far below the force noise). Thesis campaign: up to 2048 points a take, 2.2 MB in
    /// all; the fit's peak memory 75 -> 86 MB (6 MB of it while the cycles are held, the rest
    /// writing their column).
    pub model_cycle_n: Option<Vec<f32>>,
}

impl TakeFit {
    fn empty(run: &RunName, take: u32, take_id: &str) -> TakeFit {
        TakeFit {
            run: *run,
            take,
            take_id: take_id.to_string(),
            status: Status::Failed,
            flags: Vec::new(),
            message: String::new(),
            b: None,
            c: None,
            f: None,
            k_e: None,
            f0: None,
            backlash_m: None,
            nrmse: None,
            r2: None,
            n_samples: 0,
            cycles_used: 0,
            holdout_nrmse: None,
            frequency_measured_hz: None,
            force_noise_n: None,
            peak_inertial_n: None,
            stiffness_ratio: None,
            encoder_offset_s: None,
            encoder_rate_ppm: None,
            encoder_mid_log_s: None,
            encoder_angle_scale: None,
            b_omega: Vec::new(),
            diagnostics: Diagnostics::default(),
        }
    }

    fn flag(&mut self, f: &str) {
        if !self.flags.iter().any(|x| x == f) {
            self.flags.push(f.to_string());
        }
    }

    /// The status after a fit: `failed` with the error's flag and message, else `flagged` when
    /// a flag beyond the informational ones was raised, else `ok`.
    fn settle(&mut self, result: Result<(), FitError>) {
        match result {
            Ok(()) => {
                let serious = self.flags.iter().any(|f| !INFORMATIONAL_FLAGS.contains(&f.as_str()));
                self.status = if serious { Status::Flagged } else { Status::Ok };
            }
            Err(e) => {
                self.status = Status::Failed;
                self.flag(e.flag());
                self.message = e.to_string();
            }
        }
    }

    /// `flags` as the CSV writes them.
    pub fn flags_joined(&self) -> String {
        self.flags.join(";")
    }

    /// Good for pooling: fitted, the frame followed, the model reproduced the force.
    pub fn is_good(&self) -> bool {
        self.status != Status::Failed && !self.flags.iter().any(|f| f == "tracking_error" || f == "model_misfit")
    }
}

/// A window of whole cycles of one take, with its spectra and the derived quantities the
/// fits share.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub window: CycleWindow,
    /// First sample of the window in the take.
    pub start: usize,
    pub displacement_m: Vec<f64>,
    pub force_n: Vec<f64>,
    /// Window length minus the cycles' exact duration, samples.
    pub mismatch: f64,
    /// Values that continue the periodic extension after the window (see [`Prepared::new`]).
    pub s_next: f64,
    pub f_next: f64,
    /// Highest harmonic used.
    pub k_max: usize,
    pub s_harm: Vec<Complex64>,
    pub f_harm: Vec<Complex64>,
    /// The half spectrum (bins `0..=len / 2`) of the force window with its seam end-matched,
    /// whose harmonics `f_harm` are: the hum search's residual is read from it
    /// ([`Prepared::force_residual_bin`]).
    pub f_spectrum: Vec<Complex64>,
    /// Force noise power around each harmonic (None: fewer than 2 cycles).
    pub f_noise: Option<Vec<f64>>,
    /// Displacement noise power around each harmonic.
    pub s_noise: Option<Vec<f64>>,
    /// Harmonics left out of every fit (mains hum sitting exactly on them).
    pub excluded: Vec<usize>,
    /// Periodic (noise-free) velocity and its amplitude.
    pub velocity_m_s: Vec<f64>,
    pub amplitude_m: f64,
    /// The drive's wave (the run name's; a sine where none is known): the output-error fit
    /// simulates a triangle's reversals with a finer step.
    pub wave: Wave,
}

impl Prepared {
    /// Build from the `len` samples of a window whose cycles last `len - mismatch` samples
    /// exactly (`mismatch`: window length minus that duration, as `prepare` and the held-out
    /// check take it; zero when it is a whole number of samples). The periodic extension's seam
    /// is closed with [`spectral::end_match`] using the value the periodic signal takes at
    /// sample `len`, `x(len) = x(mismatch) ~ x[0] + mismatch x'(0)`: a measured next sample
    /// would bring its noise (and any non-periodic motion) into the ramp instead.
    pub fn new(
        window: CycleWindow,
        start: usize,
        s: Vec<f64>,
        force: Vec<f64>,
        mismatch: f64,
        cutoff_hz: f64,
    ) -> Prepared {
        let len = window.len;
        assert!(s.len() == len && force.len() == len, "window samples");
        let k_max = window.harmonic_limit(cutoff_hz).max(1);
        let (s_next, s_harm, s_noise, _) = Prepared::signal_side(&window, &s, mismatch, k_max);
        let velocity = window.synthesize(&spectral::differentiate(&window, &s_harm, 1));
        let (f_next, f_harm, f_noise, f_spectrum) = Prepared::signal_side(&window, &force, mismatch, k_max);
        let periodic = window.synthesize(&s_harm);
        let (lo, hi) = preprocess::min_max(&periodic);
        Prepared {
            window,
            start,
            mismatch,
            s_next,
            f_next,
            displacement_m: s,
            force_n: force,
            k_max,
            s_harm,
            f_harm,
            f_spectrum,
            f_noise,
            s_noise,
            excluded: Vec::new(),
            velocity_m_s: velocity,
            amplitude_m: 0.5 * (hi - lo),
            wave: Wave::Sin,
        }
    }

    /// A signal's value at sample `len` of its periodic extension (the seam value, see
    /// [`Prepared::new`]), its harmonics `0..=k_max` of the window, the noise power around each,
    /// and the half spectrum they were taken from.
    #[allow(clippy::type_complexity)]
    fn signal_side(
        window: &CycleWindow,
        x: &[f64],
        mismatch: f64,
        k_max: usize,
    ) -> (f64, Vec<Complex64>, Option<Vec<f64>>, Vec<Complex64>) {
        let len = window.len;
        let h = 8.min(len - 1).max(1);
        let next = x[0] + mismatch * (x[h] - x[0]) / h as f64;
        let spec = forward_half(&spectral::end_match(x, next));
        let harm = window.harmonics(&spec, k_max);
        // A window of one cycle has no bin between its harmonics: its noise is taken as white, at
        // the level of the samples' second differences (every bin then holds `M s^2`). The
        // non-harmonic bins of such a window hold the leakage of its period mismatch: on the
        // thesis campaign's CF-sin3-0.05 (40 969 samples for a period of 40 960) they gave a
        // force noise of 5100 N, an unweighted fit and f at z 4.5.
        let noise = spectral::noise_power(window, &spec, k_max).or_else(|| {
            let sd = preprocess::diff_noise_std(x);
            (sd > 0.0).then(|| vec![len as f64 * sd * sd; k_max + 1])
        });
        (next, harm, noise, spec)
    }

    pub fn omega(&self) -> f64 {
        self.window.omega(1)
    }

    /// Bin `j` (`<= len / 2`) of the transform of the force window less its periodic part
    /// (`force_n - synthesize(f_harm)`): the end-matched spectrum's bin, zero in the harmonics'
    /// bins (which `f_harm` holds), plus the removed ramp's ([`spectral::ramp_bin`]).
    pub fn force_residual_bin(&self, j: usize) -> Complex64 {
        let n = self.window.n_cycles.max(1);
        let harmonic = j.is_multiple_of(n) && j / n < self.f_harm.len();
        let ramp = spectral::ramp_bin(self.window.len, self.f_next - self.force_n[0], j);
        if harmonic { ramp } else { self.f_spectrum[j] + ramp }
    }

    /// The harmonics `0..=k_top` of the measured displacement window as it is, without the seam's
    /// end match (what [`preprocess::tracking`] transforms), from [`Prepared::s_harm`] and the
    /// removed ramp's closed form: `None` where `k_top` is above [`Prepared::k_max`].
    pub fn unmatched_displacement_harmonics(&self, k_top: usize) -> Option<Vec<Complex64>> {
        let first = *self.displacement_m.first()?;
        (k_top < self.s_harm.len())
            .then(|| spectral::unmatched_harmonics(&self.window, &self.s_harm, first, self.s_next, k_top))
    }

    /// `count` copies of the displacement harmonics `0..=top` with a fresh draw of the
    /// displacement noise added: complex normal at each harmonic `k >= 1` with `E|dS_k|^2` the
    /// noise power measured around it (`s_noise`). The mean (DC) is left alone: the model does
    /// not depend on it. Empty when the noise is unknown (fewer than two cycles). Reproducible:
    /// the draws depend on `seed` only, not on `top`: the harmonics above it are drawn in turn,
    /// as with `top = k_max`, but not transformed nor kept (a slow take's window has thousands,
    /// of which the simulation's input carries at most half its points per cycle).
    pub fn displacement_noise_draws(&self, count: usize, seed: u64, top: usize) -> Vec<Vec<Complex64>> {
        let Some(noise) = self.s_noise.as_ref() else {
            return Vec::new();
        };
        let top = top.min(self.s_harm.len() - 1);
        let mut rng = crate::model::measurement::NoiseRng::new(seed);
        (0..count)
            .map(|_| {
                let mut s = self.s_harm[..=top].to_vec();
                for (k, h) in s.iter_mut().enumerate().skip(1) {
                    let a = (0.5 * noise[k]).sqrt();
                    *h += Complex64::new(a * rng.normal(), a * rng.normal());
                }
                rng.skip_normals(2 * (self.s_harm.len() - 1 - top));
                s
            })
            .collect()
    }

    /// Noise power of each force harmonic *as the model sees it*: the load-cell noise plus
    /// the displacement noise carried through the device's dynamic stiffness `Z(i w_k)`
    /// (errors in variables). At the upper harmonics `|Z|^2` times the displacement noise
    /// exceeds the force noise by orders of magnitude; without this term the acceleration
    /// regressor's noise would pull `b` down (regression dilution).
    pub fn effective_noise(&self, stiffness: impl Fn(f64) -> f64) -> Option<Vec<f64>> {
        let pf = self.f_noise.as_ref()?;
        let ps = self.s_noise.as_ref();
        Some(
            (0..=self.k_max)
                .map(|k| {
                    if self.excluded.contains(&k) {
                        return f64::INFINITY; // weight zero
                    }
                    pf[k] + ps.map(|p| p[k] * stiffness(self.window.omega(k))).unwrap_or(0.0)
                })
                .collect(),
        )
    }

    /// Force noise standard deviation (non-periodic part), N: from the median over the
    /// harmonics of the noise power measured around each (white noise of standard deviation
    /// `s` has bin power `M s^2`), else from all non-harmonic bins. The median is robust to
    /// what is not sensor noise: a hum line, and the leakage of the periodic force into the
    /// bins between its harmonics when the period is not a whole number of samples (0.6, 0.7,
    /// 0.9 Hz at 2048 Hz), which made the all-bins estimate 90-200x the load cell's noise on
    /// those takes of the thesis campaign and their inertance "below the noise".
    pub fn force_noise_std(&self) -> Option<f64> {
        if let Some(p) = self.f_noise.as_ref() {
            let mut v: Vec<f64> = p
                .iter()
                .skip(1)
                .enumerate()
                .filter(|(k, _)| !self.excluded.contains(&(k + 1)))
                .map(|(_, x)| *x)
                .filter(|x| x.is_finite())
                .collect();
            if !v.is_empty() {
                let mid = v.len() / 2;
                let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
                return Some((*m / self.window.len as f64).sqrt());
            }
        }
        spectral::aperiodic_std(&self.window, &forward(&spectral::end_match(&self.force_n, self.f_next)))
    }

    /// The same window with a different force (e.g. hum removed).
    pub fn with_force(&self, force: Vec<f64>, cutoff_hz: f64) -> Prepared {
        if self.window.harmonic_limit(cutoff_hz).max(1) != self.k_max || force.len() != self.window.len {
            let prep =
                Prepared::new(self.window, self.start, self.displacement_m.clone(), force, self.mismatch, cutoff_hz);
            return Prepared { wave: self.wave, ..prep };
        }
        // The displacement's side (its harmonics, noise, velocity and amplitude) is that of `self`:
        // only the force's is new (the numbers of `Prepared::new`, without its three transforms
        // of the displacement).
        let (f_next, f_harm, f_noise, f_spectrum) =
            Prepared::signal_side(&self.window, &force, self.mismatch, self.k_max);
        Prepared {
            window: self.window,
            start: self.start,
            mismatch: self.mismatch,
            s_next: self.s_next,
            f_next,
            displacement_m: self.displacement_m.clone(),
            force_n: force,
            k_max: self.k_max,
            s_harm: self.s_harm.clone(),
            f_harm,
            f_spectrum,
            f_noise,
            s_noise: self.s_noise.clone(),
            excluded: Vec::new(),
            velocity_m_s: self.velocity_m_s.clone(),
            amplitude_m: self.amplitude_m,
            wave: self.wave,
        }
    }

    /// Periodic acceleration of the window (band-limited spectral derivative).
    pub fn acceleration(&self) -> Vec<f64> {
        self.window.synthesize(&spectral::differentiate(&self.window, &self.s_harm, 2))
    }

    /// Force of the rigid form `[b, c, f, F0]` on the window's samples. The friction term
    /// is the full-band `sgn(S')`, so the prediction keeps the sharp friction reversals
    /// (a band-limited prediction would count their upper harmonics as misfit).
    pub fn rigid_force(&self, theta: &[f64]) -> Vec<f64> {
        let acc = self.acceleration();
        acc.iter()
            .zip(&self.velocity_m_s)
            .map(|(a, v)| theta[0] * a + theta[1] * v + theta[2] * linear::sign(*v) + theta[3])
            .collect()
    }

    /// Goodness of a time-domain force prediction against the raw force:
    /// (nrmse = rms(residual)/std(F), r2 = 1 - SS_res/SS_tot).
    pub fn goodness(&self, pred: &[f64]) -> (f64, f64) {
        let n = self.force_n.len() as f64;
        let mean = self.force_n.iter().sum::<f64>() / n;
        let ss_tot: f64 = self.force_n.iter().map(|v| (v - mean).powi(2)).sum();
        let ss_res: f64 = self.force_n.iter().zip(pred).map(|(a, b)| (a - b).powi(2)).sum();
        ((ss_res / ss_tot).sqrt(), 1.0 - ss_res / ss_tot)
    }
}

/// Fit one take. Never panics on bad data: problems give a `failed` row with a reason.
pub fn fit_take(
    run: &RunName,
    take: u32,
    take_id: &str,
    series: &TakeSeries,
    rig: &RigConstants,
    opts: &FitOptions,
) -> TakeFit {
    let mut out = TakeFit::empty(run, take, take_id);
    let started = crate::profile::enabled().then(std::time::Instant::now);
    let result = fit_take_inner(run, series, rig, opts, &mut out);
    if let Some(t0) = started {
        let seconds = t0.elapsed().as_secs_f64();
        crate::profile::count_take(run.config.as_str(), opts.start_hint.is_some(), run.frequency_hz, seconds);
    }
    out.settle(result);
    out
}

/// The encoder stage of [`fit_take`] once more, for a take `first` fitted before, with other
/// options (the campaign's second pass brings the pooled series stiffness): the rest of `first`
/// is kept, since nothing before the encoder stage depends on the stiffness prior. Gives the
/// same `TakeFit` as `fit_take` with `opts`, without its output-error search.
pub fn refit_encoder(first: &TakeFit, series: &TakeSeries, rig: &RigConstants, opts: &FitOptions) -> TakeFit {
    let mut out = first.clone();
    if first.status == Status::Failed {
        return out;
    }
    let run = first.run;
    let stage = |out: &mut TakeFit| -> Result<Option<Estimate>, FitError> {
        if series.encoder.is_none() {
            return Ok(None);
        }
        let mut scratch = TakeFit::empty(&run, first.take, &first.take_id);
        let (prep, _) = prepare(&run, series, opts, &mut scratch)?;
        let stiffness = first.k_e.or(opts.series_stiffness_prior);
        encoder_stage(&run, series, rig, &prep, first.f0.map_or(0.0, |e| e.value), stiffness, opts, out)
    };
    let result = stage(&mut out).map(|backlash| {
        out.backlash_m = None;
        out.flags.retain(|f| f != "backlash_unidentifiable");
        report_backlash(&mut out, backlash, opts);
    });
    out.settle(result);
    out
}

/// Encoder: backlash from the dead band of G (S - F/k_e) - theta over the window of `prep`,
/// with the encoder's alignment stored in `out`; `None` without an encoder log or on a
/// triangle wave. There the shaft reaches each reversal at full speed and coasts through the
/// gap, which `encoder` does not model (the thesis uses its triangle encoder takes for
/// friction only).
#[allow(clippy::too_many_arguments)]
fn encoder_stage(
    run: &RunName,
    series: &TakeSeries,
    rig: &RigConstants,
    prep: &Prepared,
    f0: f64,
    stiffness: Option<Estimate>,
    opts: &FitOptions,
    out: &mut TakeFit,
) -> Result<Option<Estimate>, FitError> {
    let Some(enc) = series.encoder.as_ref().filter(|_| run.wave == crate::runname::Wave::Sin) else {
        return Ok(None);
    };
    let t0 = series.t_s[0] + prep.start as f64 * prep.window.dt_s;
    let span = (t0, t0 + prep.window.len as f64 * prep.window.dt_s);
    // The alignment resamples the log on its own uniform clock: a sample without a value (an
    // empty field of the log) leaves the encoder stage out, and the backlash unidentified.
    let missing_at = |k: &usize| !(enc.t_s[*k].is_finite() && enc.theta_rad[*k].is_finite());
    if let Some(k) = (0..enc.t_s.len()).find(missing_at) {
        let missing = (0..enc.t_s.len()).filter(missing_at).count();
        out.flag("missing_samples");
        let note = format!(
            "encoder stage left out: the encoder log has {missing} samples without a value (the first is sample {})",
            k + 1
        );
        if out.message.is_empty() {
            out.message = note;
        } else if !out.message.contains(&note) {
            out.message = format!("{}; {note}", out.message);
        }
        return Ok(None);
    }
    let e = encoder::backlash_from_encoder(series, enc, rig, span, prep.window.fundamental_hz(), f0, stiffness, opts)?;
    out.encoder_offset_s = Some(e.offset_s);
    out.encoder_rate_ppm = Some(e.rate_ppm);
    out.encoder_mid_log_s = Some(e.mid_log_s);
    out.encoder_angle_scale = Some(e.angle_scale);
    Ok(Some(e.backlash_band))
}

/// The backlash band where it is determined, else the flag.
fn report_backlash(out: &mut TakeFit, backlash: Option<Estimate>, opts: &FitOptions) {
    match backlash {
        Some(bl) if identifiability::backlash(&bl, opts).ok() => out.backlash_m = Some(bl),
        _ => out.flag("backlash_unidentifiable"),
    }
}

/// Cut the take to a window of whole cycles after the warm-up.
pub fn prepare(
    run: &RunName,
    series: &TakeSeries,
    opts: &FitOptions,
    out: &mut TakeFit,
) -> Result<(Prepared, Option<Vec<f64>>), FitError> {
    let n = series.t_s.len();
    if series.displacement_m.len() != n || series.force_n.len() != n {
        return Err(FitError::Sampling(format!(
            "time, displacement and force have different lengths ({n}, {}, {})",
            series.displacement_m.len(),
            series.force_n.len()
        )));
    }
    let dt = preprocess::uniform_dt(&series.t_s)?;
    // Missing samples (an empty field of the file, a `NaN` written by the controller) would
    // spoil every harmonic of a window that held them: the window is taken from the longest
    // stretch of the record without any.
    let (from, to) = preprocess::longest_finite_stretch(n, |i| {
        series.displacement_m[i].is_finite() && series.force_n[i].is_finite()
    });
    // Where the stretch is all there is to fit, its errors say so.
    let within = format!(
        " in the longest stretch without missing samples (samples {}..{} of {n}; displacement or force \
         not finite elsewhere)",
        from + 1,
        to
    );
    let holed = to - from < n;
    let in_stretch = |e: FitError| match e {
        FitError::NoCycles(m) if holed => FitError::NoCycles(m + &within),
        FitError::Sampling(m) if holed => FitError::Sampling(m + &within),
        e => e,
    };
    if holed {
        out.flag("missing_samples");
    }
    let (displacement, force_n) = (&series.displacement_m[from..to], &series.force_n[from..to]);
    let cycles = preprocess::find_cycles(displacement, dt, run.frequency_hz).map_err(in_stretch)?;
    let (cut, tail) = preprocess::warmup_cycles(displacement, force_n, &cycles);
    if cut > 0 {
        out.flag("warmup_excluded");
    }
    let cycles = preprocess::Cycles {
        starts: cycles.starts[..cycles.starts.len() - tail].to_vec(),
        frequency_hz: cycles.frequency_hz,
    };
    let start = cycles.starts[cut].round() as usize;
    let n = to - from;
    let (per, mut n_cycles) = window_period(&cycles.starts[cut..], 1.0 / (run.frequency_hz * dt));
    // Whole cycles that fit in the record after `start`.
    while n_cycles > 0 && start + (n_cycles as f64 * per).round() as usize > n {
        n_cycles -= 1;
    }
    // Among the larger cycle counts, the one whose length is closest to a whole number of
    // samples (for the thesis grid at 2048 Hz there is always an exact one): the smaller the
    // mismatch, the smaller the seam of the periodic extension (see `spectral`).
    let mut best = n_cycles;
    let mismatch = |k: usize| {
        let l = k as f64 * per;
        (l - l.round()).abs()
    };
    let lowest = (3 * n_cycles).div_ceil(4).max(1);
    for k in (lowest..=n_cycles).rev() {
        if mismatch(k) + 1e-3 < mismatch(best) {
            best = k;
        }
    }
    n_cycles = best;
    let len = (n_cycles as f64 * per).round() as usize;
    if n_cycles == 0 || start + len > n || len < 32 {
        return Err(in_stretch(FitError::NoCycles("no whole cycle after the warm-up".into())));
    }
    let window = CycleWindow { len, n_cycles, dt_s: dt };
    let s = displacement[start..start + len].to_vec();
    let force = force_n[start..start + len].to_vec();
    let mismatch = len as f64 - n_cycles as f64 * per;
    // From here on `start` indexes the whole record.
    let start = from + start;
    let cmd = series.command_m.as_ref().filter(|c| c.len() == series.t_s.len()).map(|c| c[start..start + len].to_vec());
    out.frequency_measured_hz = Some(window.fundamental_hz());
    out.n_samples = len;
    out.cycles_used = n_cycles;
    Ok((Prepared { wave: run.wave, ..Prepared::new(window, start, s, force, mismatch, opts.cutoff_hz) }, cmd))
}

/// Cycle length in samples of the window, and the number of whole cycles measured.
///
/// The period is the slope of crossing position against cycle index (least squares over all
/// crossings). The MTS generates its command on its own sampling clock, so the nominal
/// period of the run name is exact whenever the measurement agrees with it within its
/// error; then the nominal value is used (a crossing-based estimate is noisy at low speed).
pub fn window_period(starts: &[f64], nominal: f64) -> (f64, usize) {
    let n = starts.len();
    let cycles = n.saturating_sub(1);
    if n < 2 {
        return (nominal, cycles);
    }
    let mi = (n - 1) as f64 / 2.0;
    let ms = starts.iter().sum::<f64>() / n as f64;
    let sxx: f64 = (0..n).map(|i| (i as f64 - mi).powi(2)).sum();
    let sxy: f64 = starts.iter().enumerate().map(|(i, s)| (i as f64 - mi) * (s - ms)).sum();
    let slope = sxy / sxx;
    let resid: f64 = starts.iter().enumerate().map(|(i, s)| (s - ms - slope * (i as f64 - mi)).powi(2)).sum();
    let se = if n > 2 { (resid / (n - 2) as f64 / sxx).sqrt() } else { 0.5 / cycles as f64 };
    // Agreement within 3 standard errors, or within half a sample over all the cycles. Two
    // crossings (one cycle) give no error to judge by, and one of them may still carry the
    // start's transient: there the nominal period stands unless the crossings differ from it by
    // more than 1 %. (Data's Enco-tri10-0.5 measured 4106 samples for 4096, the thesis
    // campaign's CF-sin3-0.05 40 969 for 40 960: a window that is not one cycle, whose seam the
    // fit took for force; with its noise measured, c and f came out 10 % and 40 % off at z 50.)
    let tolerance = if n == 2 { 0.01 * nominal } else { (3.0 * se).max(0.5 / cycles as f64) };
    let agree = (slope - nominal).abs() <= tolerance;
    (if agree { nominal } else { slope }, cycles)
}

fn fit_take_inner(
    run: &RunName,
    series: &TakeSeries,
    rig: &RigConstants,
    opts: &FitOptions,
    out: &mut TakeFit,
) -> Result<(), FitError> {
    let (mut prep, cmd) = prepare(run, series, opts, out)?;

    // Did the frame follow?
    let top = preprocess::tracking_harmonics(&prep.window);
    let hs = prep
        .unmatched_displacement_harmonics(top)
        .unwrap_or_else(|| prep.window.harmonics(&spectral::forward_half(&prep.displacement_m), top));
    let tr = preprocess::tracking_of(&prep.window, &hs, cmd.as_deref(), run.wave, run.amplitude_mm * 1e-3);
    out.diagnostics.tracking_amplitude_ratio = Some(tr.amplitude_ratio);
    out.diagnostics.tracking_distortion = Some(tr.distortion);
    if !tr.followed(opts.tracking_amplitude_tol, opts.tracking_distortion_tol) {
        out.flag("tracking_error");
    }

    // Rigid form, hum check on its residual, refit.
    let mut rigid = linear::fit_rigid_prepared(&prep)?;
    // The force less its periodic part (every drive harmonic below the cut-off): what is left is
    // noise and hum, whatever the waveform. (The rigid form's residual held a triangle's reversal
    // transients, whose spectrum near 50 Hz was taken for hum and subtracted: the thesis
    // campaign's VF triangles at 0.3 and 0.6-0.9 Hz, off the mains harmonics, ended at reduced
    // chi-squares of 700-1e5, those on them at 11-45.)
    let residual: Vec<f64> = {
        let periodic = prep.window.synthesize(&prep.f_harm);
        prep.force_n.iter().zip(&periodic).map(|(a, b)| a - b).collect()
    };
    // Mains hum exactly on a drive harmonic (50 Hz is a multiple of most grid frequencies)
    // cannot be told from the device's own harmonic: that harmonic (and the one at twice the
    // mains frequency) is left out. Off the harmonics a hum line is found in the residual
    // of the rigid fit and subtracted.
    let bin_hz = 1.0 / (prep.window.len as f64 * prep.window.dt_s);
    let f_w = prep.window.fundamental_hz();
    let on_harmonic = |hz: f64| {
        let k = (hz / f_w).round();
        ((k * f_w - hz).abs() < 2.0 * bin_hz).then_some(k as usize)
    };
    let hum_on = on_harmonic(opts.hum_hz);
    if hum_on.is_some() {
        prep.excluded = [opts.hum_hz, 2.0 * opts.hum_hz].iter().filter_map(|&h| on_harmonic(h)).collect();
        rigid = linear::fit_rigid_prepared(&prep)?;
    } else if let Some(hum) = preprocess::find_hum_with(
        &residual,
        &|j| prep.force_residual_bin(j),
        prep.window.dt_s,
        opts.hum_hz - opts.hum_band_hz,
        opts.hum_hz + opts.hum_band_hz,
        opts.hum_snr,
    ) {
        out.flag("hum_removed");
        out.diagnostics.hum_n = Some(hum.amplitude_n);
        let dt = prep.window.dt_s;
        let cleaned: Vec<f64> =
            prep.force_n.iter().zip(hum.on_samples(prep.force_n.len(), dt)).map(|(v, h)| v - h).collect();
        let excluded = prep.excluded.clone();
        prep = prep.with_force(cleaned, opts.cutoff_hz);
        prep.excluded = excluded;
        rigid = linear::fit_rigid_prepared(&prep)?;
    }
    out.diagnostics.rigid_b_kg = Some(rigid.b());
    let cov = &rigid.solution.cov;
    out.diagnostics.reduced_chi2 = Some(cov.chi2 / cov.dof as f64);

    let noise = match prep.force_noise_std() {
        Some(s) => s,
        None => (cov.chi2 / cov.dof as f64).sqrt(),
    };
    out.force_noise_n = Some(noise);
    let omega = prep.omega();
    let mut b = Estimate::new(rigid.b(), cov.se(0));
    let mut c = Estimate::new(rigid.c(), cov.se(1));
    let mut f = Estimate::new(rigid.f(), cov.se(2));
    let mut f0 = Estimate::new(rigid.f0(), cov.se(3));
    // The force prediction: the rigid form's, unless a fit below brings its own (built only where
    // none does: it costs a transform of the window).
    let mut predicted: Option<Vec<f64>> = None;

    // VF takes: the harmonic b(omega) regression where the output-error fit does not run; where
    // it does, the full model with the sliders (`output_error`, stage 6) starts from the rigid form
    // (the regression has no dead band and no series spring: on the thesis campaign its b came out
    // 290-2150 kg for a flywheel of 464-529 kg, and its reduced chi-square was 200-1e7).
    let is_vf = run.config == Config::VF;
    let vf_fit = if is_vf && !opts.output_error { vf::fit_vf(&prep, rig, opts)? } else { None };
    if let Some(v) = vf_fit {
        b = v.b_effective;
        c = v.c;
        f = v.f;
        f0 = v.f0;
        predicted = Some(v.predicted_force.clone());
        out.b_omega = v.points;
    }

    let peak_inertial = identifiability::peak_inertial_force_n(b.value, prep.amplitude_m, omega);
    out.peak_inertial_n = Some(peak_inertial);
    let mut b_verdict = identifiability::inertance(&b, peak_inertial, noise, opts);

    // Full model by output error, where the inertial dynamics are visible.
    let mut k_e: Option<Estimate> = None;
    let mut backlash: Option<Estimate> = None;
    // The output-error fit did not reproduce the force (`unreproduced`), on a take with an
    // identified inertance (`misfit`, flagged `model_misfit`).
    let (mut unreproduced, mut misfit) = (false, false);
    if opts.output_error {
        let start = DeviceParams {
            // The rigid form's own value, negative as well (the output-error fit makes it physical).
            inertance_kg: b.value,
            damping_ns_per_m: c.value,
            motor_friction_n: f.value * (1.0 - opts.flywheel_friction_share),
            flywheel_friction_n: f.value * opts.flywheel_friction_share,
            series_stiffness_n_per_m: f64::INFINITY,
            backlash_half_m: 0.0,
            load_cell_offset_n: f0.value,
            // The sliders' stops (geometry, `vmi::SliderStops::assumed`); their shape is fitted.
            vmi: is_vf.then(crate::model::VmiParams::thesis_default),
        };
        let oe = output_error::fit_output_error(&prep, rig, &start, b_verdict.ok(), opts)?;
        out.diagnostics.output_error_iterations = Some(oe.evaluations);
        out.diagnostics.reduced_chi2 = Some(oe.reduced_chi2);
        unreproduced = oe.reduced_chi2 > opts.misfit_chi2_max;
        if b_verdict.ok() && unreproduced {
            out.flag("model_misfit");
            misfit = true;
        }
        if b_verdict.ok() {
            b = oe.b;
        }
        // Encoder takes (the bare shaft): through the series spring the rigid form sees
        // `b - c^2 / k_e` (-7 kg for a shaft of 5.2 kg at 5-10 Hz on the thesis device), so its
        // verdict fails where the inertial force stands far above the noise. There the
        // output-error b (started as a nuisance, `fit_output_error`) is judged by the same test,
        // and reported where it passes and the model reproduced the force; no misfit rule then
        // (the take's c and f stand on their own, as they did with b empty).
        if run.config == Config::Enco && !b_verdict.ok() && !unreproduced {
            let pi = identifiability::peak_inertial_force_n(oe.b.value, prep.amplitude_m, omega);
            b_verdict = identifiability::inertance(&oe.b, pi, noise, opts);
            if b_verdict.ok() {
                b = oe.b;
                out.peak_inertial_n = Some(pi);
            }
        }
        if let Some((points, effective)) = oe.b_omega.as_ref().filter(|_| b_verdict.ok() && !misfit) {
            // The take's b of a VF take is the time average of its model's inertance (`oe.b` is the
            // one at the inner stop).
            out.b_omega = points.clone();
            b = *effective;
        }
        c = oe.c;
        f = oe.f;
        f0 = oe.f0;
        k_e = oe.k_e;
        // The dead band as the force sees it is kept as a diagnostic only: on synthetic
        // campaigns its error exceeded 0.02 mm with standard errors ten times smaller (the
        // impact dynamics make the optimum hard to find), so it is not reported as the
        // take's backlash; the encoder's dead band is.
        out.diagnostics.backlash_force_mm = Some(oe.backlash_band.value * 1e3);
        out.diagnostics.flywheel_friction_share = oe.flywheel_friction_share.map(|e| e.value);
        out.diagnostics.flywheel_friction_share_se = oe.flywheel_friction_share.map(|e| e.se);
        out.diagnostics.model_b_kg = Some(oe.b.value);
        out.diagnostics.model_c_ns_per_m = Some(oe.c.value);
        out.diagnostics.model_f_n = Some(oe.f.value);
        out.diagnostics.model_flywheel_friction_share =
            Some(out.diagnostics.flywheel_friction_share.unwrap_or(opts.flywheel_friction_share));
        out.diagnostics.model_k_e_n_per_m = oe.k_e.map(|k| k.value);
        out.diagnostics.model_sliders = oe.sliders;
        out.diagnostics.model_cycle_n = Some(oe.predicted_cycle.iter().map(|&v| v as f32).collect());
        predicted = Some(oe.predicted_force.clone());
    }
    let predicted = predicted.unwrap_or_else(|| prep.rigid_force(&rigid.solution.theta));
    let (nrmse, r2) = prep.goodness(&predicted);
    out.nrmse = Some(nrmse);
    out.r2 = Some(r2);

    // Encoder: backlash from the dead band of G (S - F/k_e) - theta (`encoder_stage`).
    let stiffness = k_e
        .filter(|_| !unreproduced)
        .filter(|k| {
            identifiability::series_stiffness(k, identifiability::stiffness_ratio(b.value, omega, k.value), opts).ok()
        })
        .or(opts.series_stiffness_prior);
    if let Some(band) = encoder_stage(run, series, rig, &prep, f0.value, stiffness, opts, out)? {
        backlash = Some(band);
    }

    // Identifiability of what the data could not tell. Where the model did not reproduce the
    // force (`model_misfit`), the inertance and the stiffness of that fit are not measurements
    // (thesis campaign: their 95 % intervals covered the truth on 5 of 10 such estimates, b up
    // to 71 % off); they stay in the `model_*` diagnostics, and the flag says why they are
    // empty. The same holds for the stiffness where b was held (k_e 79 % off on the 15 mm / 5 Hz
    // take the frame could not follow). c and f of such a fit are left empty as well: on a second
    // device (b 410 kg, c 4500 N s/m, f 44 N) they came out up to 11x the truth (CF-sin3-10 c,
    // CF-sin8-5 c +53 %, VFMax-sin5-2 c +20 %).
    if !b_verdict.ok() {
        out.flag("b_unidentifiable");
    } else if !misfit {
        out.b = Some(b);
    }
    // c and f: reported when determined to a useful precision (at the slowest, smallest takes
    // the viscous force is itself near the noise), and physical. Both are in phase with the
    // velocity: a negative Coulomb friction means the damping took up more than the whole
    // loop, so neither is trusted (VF triangle and 2 Hz takes of the thesis campaign: f -120 to
    // -1300 N with c 1.3-28x the truth, one of them status `ok`).
    // On `model_misfit` takes they are left empty too (the flag says why).
    let unphysical = f.value <= 0.0 || c.value <= 0.0;
    if !misfit {
        if c.rel_se() <= opts.cf_rel_se_max && !unphysical {
            out.c = Some(c);
        } else {
            out.flag("c_unidentifiable");
        }
        if f.rel_se() <= opts.cf_rel_se_max && !unphysical {
            out.f = Some(f);
        } else {
            out.flag("f_unidentifiable");
        }
    }
    out.f0 = Some(f0);
    match k_e {
        Some(_) if misfit => {}
        Some(k) if !unreproduced => {
            let ratio = identifiability::stiffness_ratio(b.value, omega, k.value);
            out.stiffness_ratio = Some(ratio);
            if identifiability::series_stiffness(&k, ratio, opts).ok() {
                out.k_e = Some(k);
            } else {
                out.flag("k_e_unidentifiable");
            }
        }
        _ => out.flag("k_e_unidentifiable"),
    }
    report_backlash(out, backlash, opts);

    out.holdout_nrmse = holdout::holdout_nrmse(&prep);
    Ok(())
}

/// Deterministic noise for the tests of the fit modules.
#[cfg(test)]
pub(crate) mod testutil {
    /// Approximately standard normal noise (sum of 12 uniforms), reproducible from `seed`.
    pub fn gauss(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1);
        move || {
            let mut s = 0.0;
            for _ in 0..12 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_cycle_keeps_the_nominal_period_unless_its_crossings_are_a_percent_off() {
        // Two crossings 10 samples long of 4096: the nominal period; 2 % long: the crossings'.
        assert_eq!(window_period(&[100.0, 4206.0], 4096.0), (4096.0, 1));
        assert_eq!(window_period(&[100.0, 4277.92], 4096.0), (4177.92, 1));
        // Three crossings judge by their scatter: 0.5 sample over two cycles agrees.
        assert_eq!(window_period(&[0.0, 4096.2, 8192.4], 4096.0), (4096.0, 2));
        assert_eq!(window_period(&[0.0, 4106.0, 8212.0], 4096.0), (4106.0, 2));
    }

    /// `len` samples at `fs` of a sine of `amp` m at `w` rad/s and its force through 6000 N s/m
    /// and 30 N of friction (sharp reversals, many harmonics), with white noise of `sigma` N.
    fn sine_take(len: usize, fs: f64, w: f64, amp: f64, sigma: f64, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut g = testutil::gauss(seed);
        let s: Vec<f64> = (0..len).map(|i| amp * (w * i as f64 / fs).sin()).collect();
        let force: Vec<f64> = (0..len)
            .map(|i| {
                let v = amp * w * (w * i as f64 / fs).cos();
                6000.0 * v + 30.0 * v.signum() + sigma * g()
            })
            .collect();
        (s, force)
    }

    /// The same window with another force (the hum removed) is the window built anew from it, to
    /// the last bit: several cycles whose period is not whole samples, and one cycle (white noise).
    #[test]
    fn a_window_with_another_force_is_that_window_built_anew() {
        let fs = 2048.0;
        for (len, n_cycles, mismatch) in [(20480usize, 6usize, -0.4), (40960, 1, -9.0)] {
            let w = 2.0 * std::f64::consts::PI * n_cycles as f64 * fs / (len as f64 - mismatch);
            let (s, force) = sine_take(len, fs, w, 0.005, 1.5, 3);
            let (_, other) = sine_take(len, fs, w, 0.005, 1.5, 4);
            let window = CycleWindow { len, n_cycles, dt_s: 1.0 / fs };
            let first = Prepared::new(window, 7, s.clone(), force, mismatch, 200.0);
            let anew = Prepared::new(window, 7, s, other.clone(), mismatch, 200.0);
            let swapped = first.with_force(other.clone(), 200.0);
            assert_eq!(format!("{swapped:?}"), format!("{anew:?}"), "{len} samples, {n_cycles} cycles");
            // Another cut-off changes the harmonics: built anew as well.
            let cut = first.with_force(other.clone(), 20.0);
            let anew_cut = Prepared::new(window, 7, anew.displacement_m.clone(), other, mismatch, 20.0);
            assert_eq!(format!("{cut:?}"), format!("{anew_cut:?}"));
        }
    }

    /// The hum search's residual bins and the tracking's displacement harmonics, read from the
    /// end-matched transforms and the removed ramp, are those of the windows as they are:
    /// cycles that are not whole samples, a drift that leaves a seam, a 50 Hz hum off the
    /// harmonics, and one cycle.
    #[test]
    fn residual_bins_and_unmatched_harmonics_are_the_windows_transforms() {
        let fs = 2048.0;
        for (len, n_cycles, mismatch) in [(20480usize, 6usize, -0.4), (40960, 1, -9.0)] {
            let w = 2.0 * std::f64::consts::PI * n_cycles as f64 * fs / (len as f64 - mismatch);
            let (mut s, mut force) = sine_take(len, fs, w, 0.005, 1.5, 3);
            for (n, (x, f)) in s.iter_mut().zip(force.iter_mut()).enumerate() {
                let t = n as f64 / fs;
                *x += 1e-5 * t;
                *f += 20.0 * t + 3.0 * (2.0 * std::f64::consts::PI * 50.3 * t).sin();
            }
            let window = CycleWindow { len, n_cycles, dt_s: 1.0 / fs };
            let prep = Prepared::new(window, 0, s.clone(), force.clone(), mismatch, 200.0);
            let periodic = window.synthesize(&prep.f_harm);
            let residual: Vec<f64> = force.iter().zip(&periodic).map(|(a, b)| a - b).collect();
            let direct = spectral::forward_half(&residual);
            let peak = direct.iter().map(|c| c.norm()).fold(0.0, f64::max);
            for j in (0..=len / 2).step_by(7).chain([n_cycles, 2 * n_cycles, len / 2]) {
                let bin = prep.force_residual_bin(j);
                assert!((bin - direct[j]).norm() < 1e-10 * peak, "{len}: bin {j}: {bin} against {}", direct[j]);
            }
            let top = preprocess::tracking_harmonics(&window);
            let hs = prep.unmatched_displacement_harmonics(top).unwrap();
            let raw = window.harmonics(&spectral::forward_half(&s), top);
            let peak = raw.iter().map(|c| c.norm()).fold(0.0, f64::max);
            assert!(hs.iter().zip(&raw).all(|(a, b)| (a - b).norm() < 1e-12 * peak), "{len}: {hs:?} against {raw:?}");
            // Above the fitted harmonics there are none to read.
            assert!(prep.unmatched_displacement_harmonics(prep.k_max + 1).is_none());
        }
    }

    /// One slow cycle (0.05 Hz, 9 samples longer than the window's 40 960) with white noise of
    /// 1.5 N: no bin lies between its harmonics, and the noise comes from the second
    /// differences, not from the leakage of the period mismatch into the other bins.
    #[test]
    fn the_force_noise_of_a_one_cycle_window_is_the_sensor_noise() {
        let (fs, hz, sigma) = (2048.0, 0.05, 1.5);
        let len = (fs / hz) as usize;
        let w = 2.0 * std::f64::consts::PI * hz * len as f64 / (len as f64 + 9.0);
        let (s, force) = sine_take(len, fs, w, 0.003, sigma, 11);
        let window = CycleWindow { len, n_cycles: 1, dt_s: 1.0 / fs };
        let prep = Prepared::new(window, 0, s, force, -9.0, 200.0);
        let est = prep.force_noise_std().unwrap();
        assert!((est / sigma - 1.0).abs() < 0.1, "noise {est} N, expected {sigma} N");
        let p = prep.f_noise.as_ref().unwrap();
        assert!(p.iter().all(|x| (x / (len as f64 * est * est) - 1.0).abs() < 1e-12));
    }

    /// The seam value of a window whose cycles are not whole samples is the periodic signal's
    /// value at sample `len`: 10 cycles of 100.43 samples in 1004 samples (mismatch -0.3).
    #[test]
    fn the_seam_continues_the_periodic_signal_past_the_window() {
        let (per, cycles) = (100.43, 10usize);
        let len = (cycles as f64 * per).round() as usize;
        let w = 2.0 * std::f64::consts::PI / per;
        let x = |n: f64| 0.01 * (w * n + 0.4).sin();
        let s: Vec<f64> = (0..len).map(|n| x(n as f64)).collect();
        let window = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / 2048.0 };
        let mismatch = len as f64 - cycles as f64 * per;
        let prep = Prepared::new(window, 0, s.clone(), s, mismatch, 200.0);
        // The slope is a forward difference over 8 samples (its error ~ 4 x'' per sample of
        // mismatch: 0.14 of the step |mismatch x'| here); the other sign is off by twice the step.
        let step = (mismatch * 0.01 * w).abs();
        assert!((prep.s_next - x(len as f64)).abs() < 0.25 * step, "{} vs {}", prep.s_next, x(len as f64));
    }

    /// The displacement noise draws cut at a harmonic are the full draws' first harmonics, bit for
    /// bit, draw after draw (the ones above drawn in turn but not kept).
    #[test]
    fn noise_draws_cut_at_a_harmonic_are_the_full_draws_first_harmonics() {
        let (fs, hz, cycles) = (2048.0, 1.0, 4usize);
        let len = (cycles as f64 * fs / hz) as usize;
        let (mut s, force) = sine_take(len, fs, 2.0 * std::f64::consts::PI * hz, 0.01, 1.5, 5);
        let mut g = testutil::gauss(6);
        s.iter_mut().for_each(|v| *v += 1e-6 * g());
        let prep = Prepared::new(CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / fs }, 0, s, force, 0.0, 200.0);
        let full = prep.displacement_noise_draws(5, 9, prep.k_max);
        assert_eq!((full.len(), full[0].len()), (5, prep.k_max + 1));
        for top in [1, 2, 57, prep.k_max - 1, prep.k_max, prep.k_max + 10] {
            let cut = prep.displacement_noise_draws(5, 9, top);
            let kept = top.min(prep.k_max) + 1;
            for (d, (c, f)) in cut.iter().zip(&full).enumerate() {
                assert_eq!(c.len(), kept, "top {top}");
                assert_eq!(format!("{c:?}"), format!("{:?}", &f[..kept]), "top {top}, draw {d}");
            }
            // The noise is there: each draw differs from the measured harmonics.
            assert!(cut.iter().all(|c| c[1] != prep.s_harm[1]));
        }
    }

    /// A take whose period is not a whole number of samples (0.6 Hz at 2048 Hz: 3413.33
    /// samples) with a friction-like force (sharp reversals, many harmonics) and white noise
    /// of 1.5 N: the noise estimate must be the 1.5 N, not the periodic force's leakage.
    #[test]
    fn force_noise_is_the_sensor_noise_when_the_period_is_not_whole_samples() {
        let (fs, hz, cycles, sigma) = (2048.0, 0.6, 6usize, 1.5);
        let len = (cycles as f64 * fs / hz).round() as usize;
        let w = 2.0 * std::f64::consts::PI * hz;
        let (s, force) = sine_take(len, fs, w, 0.01, sigma, 7);
        let window = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / fs };
        let mismatch = len as f64 - cycles as f64 * fs / hz;
        let prep = Prepared::new(window, 0, s, force, mismatch, 200.0);
        let all_bins =
            spectral::aperiodic_std(&prep.window, &forward(&spectral::end_match(&prep.force_n, prep.f_next))).unwrap();
        let est = prep.force_noise_std().unwrap();
        eprintln!("median-of-harmonics {est:.3} N, all non-harmonic bins {all_bins:.3} N");
        assert!((est / sigma - 1.0).abs() < 0.1, "noise {est} N, expected {sigma} N");
    }
}
