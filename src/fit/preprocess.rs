//! Preprocessing of one take before any fit: sampling check, cycle finding, warm-up
//! exclusion, the tracking check (did the frame follow?) and removal of 50 Hz hum.

use rustfft::num_complex::Complex64;

use super::FitError;
use super::spectral::{CycleWindow, forward_half};
use crate::runname::Wave;

/// Sampling interval of a time vector, checked to be uniform (within 1 % of the median).
pub fn uniform_dt(t_s: &[f64]) -> Result<f64, FitError> {
    if t_s.len() < 16 {
        return Err(FitError::TooShort { samples: t_s.len() });
    }
    let span = t_s[t_s.len() - 1] - t_s[0];
    // Every step within 0.5 % of the mean one: then so is the median, the test below passes, and
    // the steps need not be sorted (the result is the same).
    let mean = span / (t_s.len() - 1) as f64;
    let (lo, hi) = (0.995 * mean, 1.005 * mean);
    if t_s.windows(2).all(|w| (lo..=hi).contains(&(w[1] - w[0]))) {
        return Ok(mean);
    }
    let mut d: Vec<f64> = t_s.windows(2).map(|w| w[1] - w[0]).collect();
    let bad = d.iter().position(|v| !v.is_finite() || *v <= 0.0);
    if let Some(i) = bad {
        return Err(FitError::Sampling(format!("time does not increase at sample {}", i + 1)));
    }
    let n = d.len();
    let med = *d.select_nth_unstable_by(n / 2, |a, b| a.total_cmp(b)).1;
    let expect = med * (t_s.len() - 1) as f64;
    if ((span - expect) / expect).abs() > 0.01 {
        return Err(FitError::Sampling(format!(
            "sampling is not uniform: {} samples over {span:.6} s, median step {med:.3e} s",
            t_s.len()
        )));
    }
    Ok(span / (t_s.len() - 1) as f64)
}

/// The longest run `from..to` of indices `0..n` where `ok` holds (the first of equal ones;
/// `0..0` where it holds nowhere).
pub fn longest_finite_stretch(n: usize, ok: impl Fn(usize) -> bool) -> (usize, usize) {
    let (mut best, mut from) = ((0, 0), 0);
    for i in 0..=n {
        if i == n || !ok(i) {
            if i - from > best.1 - best.0 {
                best = (from, i);
            }
            from = i + 1;
        }
    }
    best
}

/// Upward crossings of `x` through `level`, as fractional sample indices, with hysteresis:
/// the signal must have gone below `level - hyst` since the previous crossing.
pub fn upward_crossings(x: &[f64], level: f64, hyst: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut armed = false;
    for i in 1..x.len() {
        if x[i - 1] < level - hyst {
            armed = true;
        }
        if armed && x[i - 1] < level && x[i] >= level {
            let frac = (level - x[i - 1]) / (x[i] - x[i - 1]);
            out.push((i - 1) as f64 + frac);
            armed = false;
        }
    }
    out
}

/// The cycles of a take: upward crossings of the displacement through its mid level.
#[derive(Debug, Clone, PartialEq)]
pub struct Cycles {
    /// Fractional sample index where each cycle starts (one more entry than whole cycles).
    pub starts: Vec<f64>,
    /// Drive frequency measured from the crossings, Hz.
    pub frequency_hz: f64,
}

/// Find the cycles of the displacement. `nominal_hz` (from the run name) guards against a
/// crossing count far from what the name says.
pub fn find_cycles(s: &[f64], dt_s: f64, nominal_hz: f64) -> Result<Cycles, FitError> {
    let (lo, hi) = min_max(s);
    let mid = 0.5 * (lo + hi);
    let starts = upward_crossings(s, mid, 0.1 * (hi - lo));
    if starts.len() < 2 {
        return Err(FitError::NoCycles(format!(
            "fewer than one whole displacement cycle in {:.3} s (run name says {nominal_hz} Hz)",
            s.len() as f64 * dt_s
        )));
    }
    let n = starts.len() - 1;
    let f = n as f64 / ((starts[n] - starts[0]) * dt_s);
    if !(0.8 * nominal_hz..=1.25 * nominal_hz).contains(&f) {
        return Err(FitError::NoCycles(format!(
            "displacement repeats at {f:.4} Hz but the run name says {nominal_hz} Hz"
        )));
    }
    Ok(Cycles { starts, frequency_hz: f })
}

/// Mean of `x` over 64 phase bins of cycle `i` (a noise-reduced cycle profile).
fn cycle_profile(x: &[f64], c: &Cycles, i: usize) -> [f64; 64] {
    let (a, b) = (c.starts[i], c.starts[i + 1]);
    let first = a.ceil() as usize;
    let last = (b.floor() as usize).min(x.len() - 1);
    // The phase bin of sample `n` (the cast truncates and saturates below at 0: the floor, clamped
    // to the bins). It never decreases with `n`, so each bin holds one run of samples, whose end is
    // found by the same expression from just before where the bin width puts it: the sums are
    // those of binning sample by sample, in the same order, without a division per sample.
    let bin = |n: usize| ((((n as f64 - a) / (b - a)) * 64.0) as usize).min(63);
    let width = (b - a) / 64.0;
    let mut out = [f64::NAN; 64];
    let mut n = first;
    while n <= last {
        let k = bin(n);
        // A sample before the bin's edge: one sample below it is far more than rounding can move.
        let mut end = (((a + (k + 1) as f64 * width).floor() - 1.0).max(0.0) as usize).clamp(n + 1, last + 1);
        while end <= last && bin(end) <= k {
            end += 1;
        }
        let sum = x[n..end].iter().fold(0.0, |s, v| s + v);
        out[k] = sum / (end - n) as f64;
        n = end;
    }
    out
}

fn rms_diff(a: &[f64; 64], b: &[f64; 64]) -> f64 {
    let (mut s, mut n) = (0.0, 0);
    for k in 0..64 {
        if a[k].is_finite() && b[k].is_finite() {
            s += (a[k] - b[k]).powi(2);
            n += 1;
        }
    }
    if n == 0 { f64::INFINITY } else { (s / n as f64).sqrt() }
}

/// Rough white-noise level of a densely sampled signal from its second differences.
pub fn diff_noise_std(x: &[f64]) -> f64 {
    if x.len() < 3 {
        return 0.0;
    }
    // Second difference of white noise has variance 6 s^2; the signal's own curvature at
    // 2048 Hz is far below the noise for every take of the grid.
    let mut d: Vec<f64> = x.windows(3).map(|w| (w[2] - 2.0 * w[1] + w[0]).abs()).collect();
    let n = d.len();
    let med = *d.select_nth_unstable_by(n / 2, |a, b| a.total_cmp(b)).1;
    // median |N(0, 6 s^2)| = 0.6745 sqrt(6) s
    med / (0.6745 * 6f64.sqrt())
}

/// How many leading cycles are abnormal (warm-up, start-up transient, static friction
/// spike): a cycle is abnormal when its force or displacement profile differs from the
/// next cycle's by much more than consecutive cycles usually differ. Comparing neighbours
/// (not a global mean) keeps a slow temperature drift from being mistaken for warm-up.
/// Then a slow settling: a leading cycle is unsettled when it differs from the cycle `m` later
/// ([`settling_lag`]) by much more than cycles `m` apart differ in the take's second half. The
/// flywheel's place in the backlash gap can settle over tens of cycles, each cycle's difference
/// from its neighbour a sixth of its distance from the final form, below the neighbour test's
/// threshold: on the thesis campaign's CF-sin5-2 the window had kept 9 such cycles, and k_e
/// came out 1.2 % low (z -6.7); cut, +0.03 %. A linear drift differs as much at the start as in
/// the second half and is not cut; a motion that never settles has no quiet second half.
/// Returns the number of abnormal leading and trailing cycles (the drive's stop).
pub fn warmup_cycles(s: &[f64], force: &[f64], c: &Cycles) -> (usize, usize) {
    let n = c.starts.len() - 1;
    if n < 2 {
        return (0, 0);
    }
    let pf: Vec<[f64; 64]> = (0..n).map(|i| cycle_profile(force, c, i)).collect();
    let ps: Vec<[f64; 64]> = (0..n).map(|i| cycle_profile(s, c, i)).collect();
    let df: Vec<f64> = (0..n - 1).map(|i| rms_diff(&pf[i], &pf[i + 1])).collect();
    let ds: Vec<f64> = (0..n - 1).map(|i| rms_diff(&ps[i], &ps[i + 1])).collect();
    let per_bin = ((c.starts[1] - c.starts[0]) / 64.0).max(1.0);
    // Noise of a profile difference: two bin means of `per_bin` samples each.
    let nf = diff_noise_std(force) * (2.0 / per_bin).sqrt();
    let ns = diff_noise_std(s) * (2.0 / per_bin).sqrt();
    let force_scale = rms(&pf[n - 1]);
    let disp_scale = {
        let (lo, hi) = min_max(&ps[n - 1]);
        0.5 * (hi - lo)
    };
    let typical = |d: &[f64]| -> f64 {
        let mut v: Vec<f64> = d.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    // Without later cycles to compare with, only a gross difference counts.
    let (tf, ts) = if n >= 4 { (typical(&df[1..]), typical(&ds[1..])) } else { (0.0, 0.0) };
    let thr_f = (4.0 * tf).max(4.0 * nf).max(0.01 * force_scale);
    let thr_s = (4.0 * ts).max(4.0 * ns).max(0.003 * disp_scale);
    // A cycle whose length differs from the median by more than two samples (and 0.2 %) is
    // abnormal too: the drive's stop (or start) ends the last cycle early or late.
    let lengths: Vec<f64> = c.starts.windows(2).map(|w| w[1] - w[0]).collect();
    let median_len = {
        let mut v = lengths.clone();
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let odd_length = |i: usize| (lengths[i] - median_len).abs() > (2.0f64).max(0.002 * median_len);
    let mut cut = 0;
    // Keep at least one cycle (or two when there are more than two).
    let max_cut = if n > 2 { n - 2 } else { n - 1 };
    while cut < max_cut && (df[cut] > thr_f || ds[cut] > thr_s || odd_length(cut)) {
        cut += 1;
    }
    // At most half the cycles go as unsettled.
    if let Some(m) = settling_lag(median_len, n) {
        let dm: Vec<f64> = (0..n - m).map(|i| rms_diff(&pf[i], &pf[i + m])).collect();
        let settled = typical(&dm[dm.len() / 2..]);
        let thr_m = (4.0 * settled).max(4.0 * nf).max(0.002 * force_scale);
        while cut < max_cut.min(n / 2) && dm[cut] > thr_m {
            cut += 1;
        }
    }
    // Trailing cycles: the stop of the drive, compared with the cycle before.
    let mut tail = 0;
    while cut + tail < max_cut && {
        let i = n - 1 - tail; // cycle index, compared with i - 1
        df[i - 1] > thr_f || ds[i - 1] > thr_s || odd_length(i)
    } {
        tail += 1;
    }
    (cut, tail)
}

/// Cycles apart at which two cycles' profiles are compared for a slow settling: the fewest, from
/// 3 to 8, whose duration is a whole number of samples (to 0.01), so that the profile bins hold
/// the same phases; `None` when there is none or the take has too few cycles for it.
fn settling_lag(cycle_len: f64, n: usize) -> Option<usize> {
    (3..=8).filter(|&m| 3 * m <= n).find(|&m| {
        let d = m as f64 * cycle_len;
        (d - d.round()).abs() < 0.01
    })
}

fn rms(x: &[f64]) -> f64 {
    let v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    (v.iter().map(|a| a * a).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

pub fn min_max(x: &[f64]) -> (f64, f64) {
    x.iter().filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)))
}

/// How well the frame followed its command (or the ideal wave of the run's name).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Measured fundamental amplitude over the commanded (or named) one.
    pub amplitude_ratio: f64,
    /// R.m.s. of the measured harmonics 2..15 that the reference does not have, relative to
    /// the reference fundamental (total harmonic distortion against the reference).
    pub distortion: f64,
}

impl Tracking {
    /// The frame followed: amplitude within `tol_amplitude` and distortion below `tol_distortion`.
    pub fn followed(&self, tol_amplitude: f64, tol_distortion: f64) -> bool {
        (self.amplitude_ratio - 1.0).abs() <= tol_amplitude && self.distortion <= tol_distortion
    }
}

/// The ideal wave of a run name, unit amplitude, as a function of phase (rad).
pub fn ideal_wave(wave: Wave, phase: f64) -> f64 {
    match wave {
        Wave::Sin => phase.sin(),
        Wave::Tri => {
            // Triangle with the sine's zero crossings and peaks: 2/pi asin(sin(phase)).
            std::f64::consts::FRAC_2_PI * phase.sin().asin()
        }
    }
}

/// Harmonics of a window that [`tracking`] compares: `0..=15`, or to the Nyquist bin.
pub fn tracking_harmonics(w: &CycleWindow) -> usize {
    15.min(w.harmonic_limit(f64::INFINITY))
}

/// Compare the measured displacement of a window with its reference: the logged command
/// when there is one, otherwise the ideal wave of the run name with amplitude `amplitude_m`,
/// aligned on the measured fundamental's phase.
pub fn tracking(w: &CycleWindow, s: &[f64], command: Option<&[f64]>, wave: Wave, amplitude_m: f64) -> Tracking {
    tracking_of(w, &w.harmonics(&forward_half(s), tracking_harmonics(w)), command, wave, amplitude_m)
}

/// [`tracking`] from the displacement's harmonics `hs` (`0..=`[`tracking_harmonics`]).
pub fn tracking_of(
    w: &CycleWindow,
    hs: &[Complex64],
    command: Option<&[f64]>,
    wave: Wave,
    amplitude_m: f64,
) -> Tracking {
    let reference: Vec<Complex64> = match command {
        // A logged command repeats after the window's sampled phases where its period is whole
        // samples (the controller's wave, printed to the export's digits): then one period's
        // transform is enough (`CycleWindow::harmonics_of`).
        Some(cmd) => w.harmonics_of(cmd, hs.len() - 1),
        None => {
            // The fundamental bin of sin(phase0 + w t) is (M/2) e^{i(phase0 - pi/2)}.
            let phase0 = hs[1].arg() + std::f64::consts::FRAC_PI_2;
            let per = w.len as f64 / w.n_cycles as f64;
            let ideal: Vec<f64> = (0..w.len)
                .map(|n| amplitude_m * ideal_wave(wave, phase0 + 2.0 * std::f64::consts::PI * n as f64 / per))
                .collect();
            w.harmonics(&forward_half(&ideal), hs.len() - 1)
        }
    };
    let r1 = reference[1].norm().max(f64::MIN_POSITIVE);
    let amplitude_ratio = hs[1].norm() / r1;
    // Align each harmonic of the reference by the fundamental's delay.
    let delay = hs[1].arg() - reference[1].arg();
    let mut d2 = 0.0;
    for k in 2..hs.len() {
        let rk = reference[k] * Complex64::from_polar(1.0, k as f64 * delay);
        d2 += (hs[k] - rk * amplitude_ratio).norm_sqr();
    }
    Tracking { amplitude_ratio, distortion: d2.sqrt() / r1 }
}

/// A mains-hum line found in a force residual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hum {
    pub frequency_hz: f64,
    pub amplitude_n: f64,
    /// Coefficients of `a cos(2 pi f t) + b sin(2 pi f t)`, `t` counted from sample 0 of the window.
    pub cos_n: f64,
    pub sin_n: f64,
}

impl Hum {
    pub fn at(&self, t_s: f64) -> f64 {
        let ph = 2.0 * std::f64::consts::PI * self.frequency_hz * t_s;
        self.cos_n * ph.cos() + self.sin_n * ph.sin()
    }

    /// The hum at samples `0..n`, `dt_s` apart: [`Hum::at`] by a phasor turned one sample's phase
    /// at a time and set from `sin_cos` every [`HUM_BLOCK`] samples (its rounding then stays at that
    /// of the phase itself, `2 pi f t` rounded), instead of a sine and a cosine per sample.
    pub fn on_samples(&self, n: usize, dt_s: f64) -> Vec<f64> {
        let w = 2.0 * std::f64::consts::PI * self.frequency_hz;
        let (sd, cd) = (w * dt_s).sin_cos();
        let mut out = Vec::with_capacity(n);
        for block in (0..n).step_by(HUM_BLOCK) {
            let (mut s, mut c) = (w * block as f64 * dt_s).sin_cos();
            for _ in block..(block + HUM_BLOCK).min(n) {
                out.push(self.cos_n * c + self.sin_n * s);
                (s, c) = (s * cd + c * sd, c * cd - s * sd);
            }
        }
        out
    }
}

/// Samples between the exact phases of [`Hum::on_samples`].
const HUM_BLOCK: usize = 1024;

/// Look for a hum line between `lo_hz` and `hi_hz` in the residual of a force fit (the
/// model has taken the device's own harmonics out, so a line there is interference, even
/// when it sits exactly on a harmonic of the drive). Returns it when its power is more
/// than `snr` times the median bin power of the band.
pub fn find_hum(residual: &[f64], dt_s: f64, lo_hz: f64, hi_hz: f64, snr: f64) -> Option<Hum> {
    let spec = forward_half(residual);
    find_hum_with(residual, &|j| spec[j], dt_s, lo_hz, hi_hz, snr)
}

/// [`find_hum`] with the residual's transform given: `bin(j)`, `j <= len / 2`, its bin `j`
/// (as [`forward_half`] would give it; only those of the band and its two neighbours are read).
pub fn find_hum_with(
    residual: &[f64],
    bin: &dyn Fn(usize) -> Complex64,
    dt_s: f64,
    lo_hz: f64,
    hi_hz: f64,
    snr: f64,
) -> Option<Hum> {
    let m = residual.len();
    if m < 64 {
        return None;
    }
    let df = 1.0 / (m as f64 * dt_s);
    let j_lo = (lo_hz / df).floor() as usize;
    let j_hi = ((hi_hz / df).ceil() as usize).min(m / 2 - 1);
    if j_hi <= j_lo + 4 {
        return None;
    }
    // The band's bins and a neighbour on each side (`j_hi < m / 2`), from `first`.
    let first = j_lo.saturating_sub(1);
    let spec: Vec<Complex64> = (first..=j_hi + 1).map(bin).collect();
    let at = |j: usize| spec[j - first];
    let band: Vec<f64> = (j_lo..=j_hi).map(|j| at(j).norm_sqr()).collect();
    let (peak_i, &peak) = band.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    let mut sorted = band.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = sorted[sorted.len() / 2];
    if peak <= snr * median {
        return None;
    }
    // Parabolic refinement of the peak on log power, then a least-squares sinusoid.
    let j = j_lo + peak_i;
    let mut frac = 0.0;
    if j > 0 && j + 1 < m / 2 {
        let (a, b, c) = (at(j - 1).norm().ln(), at(j).norm().ln(), at(j + 1).norm().ln());
        let den = a - 2.0 * b + c;
        if den < 0.0 {
            frac = (0.5 * (a - c) / den).clamp(-0.5, 0.5);
        }
    }
    // Refine by maximising the power of the least-squares sinusoid around the peak (golden
    // section over +- one bin; the rectangular window's peak is flat enough for it).
    let (mut lo, mut hi) = ((j as f64 + frac - 1.0) * df, (j as f64 + frac + 1.0) * df);
    let zoom = ZoomSums::new(residual, 2.0 * std::f64::consts::PI * 0.5 * (lo + hi) * dt_s);
    let power_at = |f: f64| {
        let theta = 2.0 * std::f64::consts::PI * f * dt_s;
        let (sxc, sxs) = zoom.sums(theta);
        tone_of_sums(sxc, sxs, residual.len(), theta).map(|(a, b)| a * a + b * b).unwrap_or(0.0)
    };
    let gr = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - gr * (hi - lo);
    let mut x2 = lo + gr * (hi - lo);
    let (mut p1, mut p2) = (power_at(x1), power_at(x2));
    for _ in 0..40 {
        if p1 > p2 {
            hi = x2;
            x2 = x1;
            p2 = p1;
            x1 = hi - gr * (hi - lo);
            p1 = power_at(x1);
        } else {
            lo = x1;
            x1 = x2;
            p1 = p2;
            x2 = lo + gr * (hi - lo);
            p2 = power_at(x2);
        }
        if hi - lo < 1e-5 * df {
            break;
        }
    }
    let f = 0.5 * (lo + hi);
    let (a, b) = sinusoid(residual, dt_s, f)?;
    Some(Hum { frequency_hz: f, amplitude_n: a.hypot(b), cos_n: a, sin_n: b })
}

/// Least-squares `a cos(2 pi f t) + b sin(2 pi f t)` fitted to `x` sampled every `dt_s`.
fn sinusoid(x: &[f64], dt_s: f64, f: f64) -> Option<(f64, f64)> {
    // Phase step; the data sums `sum x_n cos(n theta)`, `sum x_n sin(n theta)` by four phasors,
    // each rotated by `4 theta` (four independent chains instead of one), set from sin/cos
    // every `BLOCK` samples so that their rounding does not accumulate.
    const LANES: usize = 4;
    const BLOCK: usize = 1024;
    let theta = 2.0 * std::f64::consts::PI * f * dt_s;
    let phase = |n: usize| (2.0 * std::f64::consts::PI * f * n as f64 * dt_s).sin_cos();
    let (sd, cd) = (LANES as f64 * theta).sin_cos();
    let (mut sxc, mut sxs) = ([0.0f64; LANES], [0.0f64; LANES]);
    for (b, block) in x.chunks(BLOCK).enumerate() {
        let (mut c, mut s) = ([0.0f64; LANES], [0.0f64; LANES]);
        for l in 0..LANES {
            (s[l], c[l]) = phase(b * BLOCK + l);
        }
        for group in block.chunks(LANES) {
            for (l, &r) in group.iter().enumerate() {
                sxc[l] += r * c[l];
                sxs[l] += r * s[l];
                let c1 = c[l] * cd - s[l] * sd;
                s[l] = s[l] * cd + c[l] * sd;
                c[l] = c1;
            }
        }
    }
    tone_of_sums(sxc.iter().sum(), sxs.iter().sum(), x.len(), theta)
}

/// The least-squares `(a, b)` of `a cos(n theta) + b sin(n theta)` over `n = 0..len` from the data
/// sums `sum x_n cos(n theta)`, `sum x_n sin(n theta)` ([`sinusoid`]).
fn tone_of_sums(sxc: f64, sxs: f64, len: usize, theta: f64) -> Option<(f64, f64)> {
    // The sums of cos^2, sin^2 and cos sin over n = 0..N-1 in closed form, from
    // `sum e^{2 i n theta} = e^{i (N - 1) theta} sin(N theta) / sin(theta)`.
    let n = len as f64;
    let dirichlet = if theta.sin().abs() > 1e-12 { (n * theta).sin() / theta.sin() } else { n };
    let (s2, c2) = ((n - 1.0) * theta).sin_cos();
    let (scc, sss, scs) = (0.5 * (n + c2 * dirichlet), 0.5 * (n - c2 * dirichlet), 0.5 * s2 * dirichlet);
    let det = scc * sss - scs * scs;
    if det.abs() < f64::MIN_POSITIVE {
        return None;
    }
    Some(((sxc * sss - sxs * scs) / det, (sxs * scc - sxc * scs) / det))
}

/// Samples per block of [`ZoomSums`].
const ZOOM_BLOCK: usize = 32;

/// Terms of the Taylor series of `e^{i d j}` within a block of [`ZoomSums`]: within a bin or two
/// of the centre of a 100k-sample record `|d j| < 0.004` and the first term left out is 1e-17.
const ZOOM_TERMS: usize = 6;

/// The data sums of [`sinusoid`], `sum x_n e^{i n theta}`, for phase steps `theta` a few bins from
/// `theta0`, at a tenth of the cost of a pass over the samples each: the series demodulated at
/// `theta0` is summed in blocks with the powers of the sample's place in its block (`M_bk =
/// sum_j x_{bB+j} e^{i (bB+j) theta0} j^k`), and `e^{i d j}` (`d = theta - theta0`) expanded in
/// [`ZOOM_TERMS`] terms. The golden-section search of [`find_hum`] evaluates some thirty such steps.
struct ZoomSums {
    theta0: f64,
    moments: Vec<[Complex64; ZOOM_TERMS]>,
}

impl ZoomSums {
    fn new(x: &[f64], theta0: f64) -> ZoomSums {
        let step = Complex64::from_polar(1.0, theta0);
        let moments = x
            .chunks(ZOOM_BLOCK)
            .enumerate()
            .map(|(b, block)| {
                // The phasor set exactly at each block's start, turned sample by sample within it.
                let mut z = Complex64::from_polar(1.0, (b * ZOOM_BLOCK) as f64 * theta0);
                let mut m = [Complex64::new(0.0, 0.0); ZOOM_TERMS];
                for (j, &v) in block.iter().enumerate() {
                    let mut term = z * v;
                    for mk in m.iter_mut() {
                        *mk += term;
                        term *= j as f64;
                    }
                    z *= step;
                }
                m
            })
            .collect();
        ZoomSums { theta0, moments }
    }

    /// `(sum x_n cos(n theta), sum x_n sin(n theta))`.
    fn sums(&self, theta: f64) -> (f64, f64) {
        let d = theta - self.theta0;
        // `(i d)^k / k!`, the Taylor coefficients of `e^{i d j}` in `j`.
        let mut coef = [Complex64::new(0.0, 0.0); ZOOM_TERMS];
        let mut c = Complex64::new(1.0, 0.0);
        for (k, ck) in coef.iter_mut().enumerate() {
            *ck = c;
            c *= Complex64::new(0.0, d) / (k + 1) as f64;
        }
        let mut total = Complex64::new(0.0, 0.0);
        for (b, m) in self.moments.iter().enumerate() {
            let inner: Complex64 = m.iter().zip(&coef).map(|(mk, ck)| mk * ck).sum();
            total += inner * Complex64::from_polar(1.0, (b * ZOOM_BLOCK) as f64 * d);
        }
        (total.re, total.im)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn the_zoomed_sums_are_the_sums_over_the_samples_near_their_centre() {
        // A record of 100k samples that is no multiple of the block, a tone and a second line.
        let dt = 1.0 / 2048.0;
        let n = 100_003;
        let x: Vec<f64> =
            (0..n).map(|k| (0.37 * k as f64).sin() + 0.8 * (2.0 * PI * 50.3 * k as f64 * dt + 0.4).cos()).collect();
        let bin = 2.0 * PI / n as f64;
        let theta0 = 2.0 * PI * 50.3 * dt;
        let zoom = ZoomSums::new(&x, theta0);
        for offset in [-2.0, -1.0, -0.3, 0.0, 0.01, 0.7, 1.5, 2.0] {
            let theta = theta0 + offset * bin;
            let (sxc, sxs) = x.iter().enumerate().fold((0.0, 0.0), |(c, s), (k, &v)| {
                let (sn, cs) = (k as f64 * theta).sin_cos();
                (c + v * cs, s + v * sn)
            });
            let (zc, zs) = zoom.sums(theta);
            // Sums of 1e5 terms of size 1, each to a rounding (1e-16): agreement to 1e-8 is ample.
            assert!((zc - sxc).abs() < 1e-8 && (zs - sxs).abs() < 1e-8, "{offset}: {zc} {zs} against {sxc} {sxs}");
        }
    }

    use proptest::strategy::Strategy;

    proptest::proptest! {
        #[test]
        fn the_cycle_profile_is_the_sample_by_sample_binning(
            // Whole-sample starts and bin widths as well, where samples fall on the bin edges.
            start in proptest::prop_oneof![0.0f64..50.0, (0u32..50).prop_map(f64::from)],
            len in proptest::prop_oneof![10.0f64..3000.0, (1u32..40).prop_map(|m| 64.0 * f64::from(m)), 17.0f64..19.0],
            tail in 0usize..3,
            seed in 0u64..1000,
        ) {
            // The reference: each sample divided into its bin, summed in sample order.
            let n = (start + len).floor() as usize + 1 - tail.min(1);
            let mut rng = crate::model::measurement::NoiseRng::new(seed);
            let x: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            let c = Cycles { starts: vec![start, start + len], frequency_hz: 1.0 };
            let (a, b) = (start, start + len);
            let (mut sum, mut cnt) = ([0.0f64; 64], [0usize; 64]);
            for (k, &v) in x.iter().enumerate().take((b.floor() as usize).min(n - 1) + 1).skip(a.ceil() as usize) {
                let bin = ((((k as f64 - a) / (b - a)) * 64.0) as usize).min(63);
                sum[bin] += v;
                cnt[bin] += 1;
            }
            let profile = cycle_profile(&x, &c, 0);
            for k in 0..64 {
                let expected = if cnt[k] > 0 { sum[k] / cnt[k] as f64 } else { f64::NAN };
                proptest::prop_assert!(
                    profile[k].to_bits() == expected.to_bits(),
                    "bin {k}: {} against {expected}", profile[k]
                );
            }
        }
    }

    #[test]
    fn the_sample_interval_is_the_mean_step_of_a_uniform_record() {
        let dt = 1.0 / 2048.0;
        let span = |t: &[f64]| (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
        // Steps within 0.1 % of each other (the quick path), and one step 3 % long among them
        // (the median's path): the mean step either way.
        let jittered: Vec<f64> = (0..4096).map(|i| i as f64 * dt + 1e-3 * dt * ((i * 7) % 3) as f64 / 3.0).collect();
        assert_eq!(uniform_dt(&jittered).unwrap(), span(&jittered));
        let mut one_long: Vec<f64> = (0..4096).map(|i| i as f64 * dt).collect();
        one_long.iter_mut().skip(2000).for_each(|t| *t += 0.03 * dt);
        assert_eq!(uniform_dt(&one_long).unwrap(), span(&one_long));
        // A step back, and a record whose second half is sampled at half the rate.
        let mut back = one_long.clone();
        back[100] = back[98];
        let e = uniform_dt(&back).unwrap_err().to_string();
        assert!(e.contains("time does not increase at sample 100"), "{e}");
        let halves: Vec<f64> =
            (0..4096).map(|i| if i < 2048 { i as f64 } else { 2.0 * i as f64 - 2048.0 } * dt).collect();
        let e = uniform_dt(&halves).unwrap_err().to_string();
        assert!(e.contains("sampling is not uniform"), "{e}");
    }

    #[test]
    fn the_hum_on_samples_is_the_hum_at_their_times() {
        // 60 s at 2048 Hz of a 50.02 Hz line of 2.5 N: as close to the sine and cosine per sample as
        // the rounding of their phase allows (1.9e4 rad at the end, a few ulps of it times the
        // amplitude: 4e-11 N).
        let hum = Hum { frequency_hz: 50.02, amplitude_n: 2.5, cos_n: 1.5, sin_n: -2.0 };
        let dt = 1.0 / 2048.0;
        let n = 60 * 2048 + 17;
        let on = hum.on_samples(n, dt);
        assert_eq!(on.len(), n);
        let worst = on.iter().enumerate().map(|(i, v)| (v - hum.at(i as f64 * dt)).abs()).fold(0.0, f64::max);
        let phase_ulp = 2.0 * PI * 50.02 * n as f64 * dt * f64::EPSILON;
        assert!(worst < 4.0 * 2.5 * phase_ulp, "worst {worst} N");
    }

    #[test]
    fn longest_finite_stretch_of_runs() {
        let v = [1.0, f64::NAN, 2.0, 3.0, 4.0, f64::INFINITY, 5.0, 6.0, 7.0];
        let ok = |i: usize| v[i].is_finite();
        // `2..5` and `6..9` are as long: the first
        assert_eq!(longest_finite_stretch(v.len(), ok), (2, 5));
        assert_eq!(longest_finite_stretch(3, |_| true), (0, 3));
        assert_eq!(longest_finite_stretch(3, |_| false), (0, 0));
        assert_eq!(longest_finite_stretch(4, |i| i != 0), (1, 4));
    }

    #[test]
    fn cycles_and_frequency_of_a_sine() {
        let fs = 2048.0;
        let f = 0.7;
        let s: Vec<f64> =
            (0..(6.3 * fs / f) as usize).map(|n| 0.005 * (2.0 * PI * f * n as f64 / fs - 1.0).sin()).collect();
        let c = find_cycles(&s, 1.0 / fs, 0.7).unwrap();
        // Crossings at f t = 1/(2 pi) + 0..=6: seven crossings, six whole cycles.
        assert_eq!(c.starts.len() - 1, 6, "{:?}", c.starts);
        assert!((c.frequency_hz - f).abs() < 1e-6 * f, "{}", c.frequency_hz);
        // First upward crossing: phase 2 pi f t - 1 = 0 -> t = 1/(2 pi f)
        let t0 = c.starts[0] / fs;
        assert!((t0 - 1.0 / (2.0 * PI * f)).abs() < 1e-5, "{t0}");
        assert!(find_cycles(&s, 1.0 / fs, 2.0).is_err());
    }

    #[test]
    fn warmup_cycles_detects_a_start_up_spike_and_not_clean_cycles() {
        let fs = 1024.0;
        let f = 1.0;
        let n = (8.0 * fs) as usize;
        let s: Vec<f64> = (0..n).map(|i| 0.01 * (2.0 * PI * f * i as f64 / fs).sin()).collect();
        let clean: Vec<f64> = (0..n).map(|i| 300.0 * (2.0 * PI * f * i as f64 / fs).cos()).collect();
        let c = find_cycles(&s, 1.0 / fs, f).unwrap();
        assert_eq!(warmup_cycles(&s, &clean, &c), (0, 0));
        let mut spiky = clean.clone();
        let first = c.starts[0].ceil() as usize;
        for v in spiky.iter_mut().skip(first).take(60) {
            *v += 150.0; // static friction break-away in the first cycle
        }
        assert_eq!(warmup_cycles(&s, &spiky, &c), (1, 0));
    }

    /// 40 cycles of a force whose second harmonic approaches its final value by a factor of
    /// 0.83 a cycle (40 N off at the start; the gap motion of a take with backlash), with 1.5 N
    /// of noise: the first cycles are cut, though the neighbour test cuts none. A linear drift of
    /// the same size over the take is not cut.
    #[test]
    fn warmup_cycles_cuts_a_slow_settling_and_not_a_drift() {
        let (fs, f, cycles) = (1024.0, 2.0, 40usize);
        let per = fs / f;
        let n = (cycles as f64 * per) as usize + 1;
        // (Crossings off the sample grid: on it, rounding moves a cycle's first sample.)
        let phase = |i: usize| 2.0 * PI * f * i as f64 / fs + 0.3;
        let s: Vec<f64> = (0..n).map(|i| 0.005 * phase(i).sin()).collect();
        let c = find_cycles(&s, 1.0 / fs, f).unwrap();
        let mut g = crate::fit::testutil::gauss(9);
        let settling: Vec<f64> = (0..n)
            .map(|i| {
                let away = 40.0 * 0.83f64.powf(i as f64 / per);
                300.0 * phase(i).cos() + away * (2.0 * phase(i)).sin() + 1.5 * g()
            })
            .collect();
        let (cut, tail) = warmup_cycles(&s, &settling, &c);
        // Cycle k differs from cycle k + 3 by an r.m.s. of 40 x 0.83^k x (1 - 0.83^3) / sqrt 2
        // = 12.2 x 0.83^k N; the threshold is 4 x 0.75 N (the noise of a difference of two
        // profiles of 8-sample bins, 1.5 x sqrt(2 / 8)): cut while 0.83^k > 0.25, k < 7.5.
        assert!((6..=9).contains(&cut), "cut {cut} cycles");
        let neighbours_only = {
            let mut c2 = c.clone();
            c2.starts.truncate(6); // 5 cycles: too few for the settling test (3 m > n)
            warmup_cycles(&s, &settling, &c2).0
        };
        assert_eq!(neighbours_only, 0, "the neighbour test alone");
        assert_eq!(tail, 0);
        let drift: Vec<f64> = (0..n)
            .map(|i| 300.0 * phase(i).cos() + 40.0 * (1.0 - i as f64 / n as f64) * (2.0 * phase(i)).sin() + 1.5 * g())
            .collect();
        assert_eq!(warmup_cycles(&s, &drift, &c), (0, 0));
    }

    #[test]
    fn tracking_of_a_followed_and_a_short_sine() {
        let fs = 2048.0;
        let len = 4 * 2048;
        let w = CycleWindow { len, n_cycles: 4, dt_s: 1.0 / fs };
        let good: Vec<f64> = (0..len).map(|n| 0.008 * (2.0 * PI * n as f64 / fs + 0.3).sin()).collect();
        let t = tracking(&w, &good, None, Wave::Sin, 0.008);
        assert!((t.amplitude_ratio - 1.0).abs() < 1e-9 && t.distortion < 1e-9, "{t:?}");
        // 85 % amplitude with a third harmonic of 10 %: not followed.
        let short: Vec<f64> = (0..len)
            .map(|n| {
                let ph = 2.0 * PI * n as f64 / fs;
                0.0068 * ph.sin() + 0.0008 * (3.0 * ph).sin()
            })
            .collect();
        let t = tracking(&w, &short, None, Wave::Sin, 0.008);
        assert!((t.amplitude_ratio - 0.85).abs() < 1e-6, "{t:?}");
        assert!((t.distortion - 0.1).abs() < 1e-6, "{t:?}");
        assert!(!t.followed(0.05, 0.05));
        // An ideal triangle compared with the named triangle.
        let tri: Vec<f64> = (0..len).map(|n| 0.01 * ideal_wave(Wave::Tri, 2.0 * PI * n as f64 / fs + 1.0)).collect();
        let t = tracking(&w, &tri, None, Wave::Tri, 0.01);
        assert!((t.amplitude_ratio - 1.0).abs() < 1e-6 && t.distortion < 1e-6, "{t:?}");
        // The command, when logged, is the reference.
        let t = tracking(&w, &short, Some(&short), Wave::Sin, 0.008);
        assert!((t.amplitude_ratio - 1.0).abs() < 1e-9 && t.distortion < 1e-9, "{t:?}");
        // One that repeats exactly (one cycle's samples four times, read from one period's
        // transform), against the measured sine.
        let repeated: Vec<f64> = short[..2048].iter().cycle().take(len).copied().collect();
        // The sine has the command's fundamental over 0.85 and none of its third harmonic
        // (0.0008 of 0.0068), which the amplitude ratio scales.
        let t = tracking(&w, &good, Some(&repeated), Wave::Sin, 0.008);
        assert!((t.amplitude_ratio - 1.0 / 0.85).abs() < 1e-6, "{t:?}");
        assert!((t.distortion - 0.0008 / 0.0068 / 0.85).abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn the_least_squares_sinusoid_matches_direct_sums() {
        // Direct normal equations, sin and cos evaluated at every sample; a length that is a
        // multiple of neither the phasor lanes nor their blocks.
        let dt = 1.0 / 2048.0;
        let f = 50.3;
        let x: Vec<f64> =
            (0..5003).map(|n| (0.37 * n as f64).sin() + 0.8 * (2.0 * PI * f * n as f64 * dt + 0.4).cos()).collect();
        let (mut scc, mut sss, mut scs, mut sxc, mut sxs) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (n, &v) in x.iter().enumerate() {
            let (s, c) = (2.0 * PI * f * n as f64 * dt).sin_cos();
            scc += c * c;
            sss += s * s;
            scs += c * s;
            sxc += v * c;
            sxs += v * s;
        }
        let det = scc * sss - scs * scs;
        let (a, b) = ((sxc * sss - sxs * scs) / det, (sxs * scc - sxc * scs) / det);
        let (a1, b1) = sinusoid(&x, dt, f).unwrap();
        assert!((a1 - a).abs() < 1e-12 && (b1 - b).abs() < 1e-12, "{a1} {b1} against {a} {b}");
        // The fitted tone: 0.8 cos(phi + 0.4) = 0.8 cos 0.4 cos(phi) - 0.8 sin 0.4 sin(phi).
        assert!((a - 0.8 * 0.4f64.cos()).abs() < 0.01 && (b + 0.8 * 0.4f64.sin()).abs() < 0.01, "{a} {b}");
    }

    #[test]
    fn hum_is_found_and_measured() {
        let fs = 2048.0;
        let len = 20480;
        let mut state = 7u64;
        let mut noise = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let r: Vec<f64> =
            (0..len).map(|n| 2.0 * noise() + 1.5 * (2.0 * PI * 50.02 * n as f64 / fs + 0.7).cos()).collect();
        let h = find_hum(&r, 1.0 / fs, 45.0, 55.0, 30.0).unwrap();
        assert!((h.frequency_hz - 50.02).abs() < 0.01, "{h:?}");
        assert!((h.amplitude_n - 1.5).abs() < 0.05, "{h:?}");
        let quiet: Vec<f64> = (0..len).map(|_| 2.0 * noise()).collect();
        assert!(find_hum(&quiet, 1.0 / fs, 45.0, 55.0, 30.0).is_none());
    }
}
