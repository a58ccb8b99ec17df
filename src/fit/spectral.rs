//! Harmonic (Fourier-series) analysis of a window of whole excitation cycles: periodic
//! projection, spectral derivatives and a model-free noise spectrum, with realfft (rustfft).
//!
//! Why this is the right tool for periodic takes. The MTS frame repeats one displacement
//! cycle many times, so everything the device does lives at the harmonics `k f` of the drive
//! frequency. Over a window of exactly `N` cycles (`M` samples) the harmonic `k` falls on FFT
//! bin `k N`, and all other bins hold only what is *not* periodic: sensor noise, hum, drift.
//! Hence
//! - the projection onto bins `k N`, `k <= K`, is cycle-synchronous averaging: it removes
//!   noise without any phase lag or amplitude loss of the signal (a Savitzky-Golay or
//!   finite-difference derivative attenuates the upper harmonics and amplifies noise);
//! - differentiation is exact there: multiply harmonic `k` by `i 2 pi k f`;
//! - the bins between the harmonics measure the noise spectrum at every frequency, so the
//!   least-squares fits can weight each harmonic by its own noise (coloured noise and hum
//!   included) and their standard errors need no separate autocorrelation correction.
//!
//! Non-integer number of samples per cycle. The window length is `M = round(N fs / f)`; the
//! period mismatch is at most half a sample over the whole window, i.e. harmonic `k` sits at
//! bin `k N (1 + e)` with `|e| <= 1/(2M)`. For `k <= K` the offset `k N e` is far below one
//! bin, so the leakage into neighbouring bins is negligible, and no taper window is used (a
//! taper would smear every harmonic over several bins and destroy the noise estimate). The
//! fundamental used to differentiate is the window's own, `f_w = N / (M dt)`, which is
//! consistent with the bins.
//!
//! Triangle waves. Their acceleration is a train of impulses at the corners; truncating at
//! `K` harmonics replaces each impulse by a band-limited pulse. The fits apply the *same*
//! projection to the force and to every regressor (including `sgn(S')`, which is computed
//! in the time domain and then projected), so the truncation is a linear operation on both
//! sides of the model equation and introduces no bias; it only discards information above
//! the cut-off, which holds mostly noise.

use std::cell::RefCell;
use std::sync::Arc;

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex64;

/// The real-input forward and real-output inverse plans of one length (realfft: a transform of
/// half the length and a twiddle pass, about half the work of a complex transform of the series).
#[derive(Clone)]
struct RealPlans {
    len: usize,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
}

impl RealPlans {
    fn new(planner: &mut RealFftPlanner<f64>, len: usize) -> RealPlans {
        RealPlans { len, forward: planner.plan_fft_forward(len), inverse: planner.plan_fft_inverse(len) }
    }
}

thread_local! {
    /// One planner per thread for short transforms: it caches its plans by length, and
    /// planning (twiddle factors, Rader/Bluestein set-up for the odd lengths of real windows)
    /// costs far more than the transform itself when the output-error fit transforms one
    /// simulated cycle per call.
    static PLANNER: RefCell<RealFftPlanner<f64>> = RefCell::new(RealFftPlanner::new());
    /// The few most recent long plans (a take's whole window, transformed a dozen times while
    /// that take is fitted), most recent first.
    static RECENT_LONG: RefCell<Vec<RealPlans>> = const { RefCell::new(Vec::new()) };
}

/// Longest transform kept in the per-thread planner; longer plans (up to ~2e5 points, some
/// MB each) are kept only among the [`RECENT_LONG_PLANS`] most recent, so memory does not grow
/// with the number of distinct window lengths of a campaign.
const CACHED_PLAN_MAX: usize = 1 << 15;
const RECENT_LONG_PLANS: usize = 4;

/// The real forward and inverse plans for length `len`, cached per thread.
fn plans(len: usize) -> RealPlans {
    if len > CACHED_PLAN_MAX {
        return RECENT_LONG.with(|r| {
            let mut r = r.borrow_mut();
            if let Some(i) = r.iter().position(|p| p.len == len) {
                let hit = r.remove(i);
                r.insert(0, hit);
            } else {
                r.insert(0, RealPlans::new(&mut RealFftPlanner::new(), len));
                r.truncate(RECENT_LONG_PLANS);
            }
            r[0].clone()
        });
    }
    PLANNER.with(|p| RealPlans::new(&mut p.borrow_mut(), len))
}

thread_local! {
    /// Scratch space of the transforms (grown to the longest seen; the transforms would
    /// otherwise allocate and zero their own on every call).
    static SCRATCH: RefCell<Vec<Complex64>> = const { RefCell::new(Vec::new()) };
}

/// Run `f` with this thread's scratch buffer, at least `len` long.
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [Complex64]) -> R) -> R {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < len {
            s.resize(len, Complex64::new(0.0, 0.0));
        }
        f(&mut s[..len])
    })
}

/// The lower half of the forward FFT of a real series, bins `0..=M/2` (unnormalised:
/// `X_j = sum_n x_n e^{-2 pi i j n / M}`; the others are their conjugates, `X_{M-j} = conj(X_j)`).
/// All that the harmonics (bins `k N <= M/2`) and the noise between them need.
pub fn forward_half(x: &[f64]) -> Vec<Complex64> {
    let m = x.len();
    if m == 0 {
        return Vec::new();
    }
    let fft = plans(m).forward;
    let mut input = x.to_vec();
    let mut spec = fft.make_output_vec();
    with_scratch(fft.get_scratch_len(), |scratch| fft.process_with_scratch(&mut input, &mut spec, scratch))
        .expect("buffers of the plan's lengths");
    spec
}

thread_local! {
    /// The input copy and the spectrum of [`lower_bins`] (the transform overwrites its input).
    static BINS: RefCell<(Vec<f64>, Vec<Complex64>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// Bins `0..count` of [`forward_half`]`(x)`, each times `scale`: the same numbers, with the
/// transform's input copy and spectrum in this thread's buffers rather than allocated (the
/// output-error fit takes a few harmonics of one simulated cycle some 1e5 times a campaign).
pub fn lower_bins(x: &[f64], count: usize, scale: f64) -> Vec<Complex64> {
    let m = x.len();
    if m == 0 {
        return Vec::new();
    }
    let fft = plans(m).forward;
    BINS.with(|b| {
        let (input, spec) = &mut *b.borrow_mut();
        input.clear();
        input.extend_from_slice(x);
        spec.resize(m / 2 + 1, Complex64::new(0.0, 0.0));
        with_scratch(fft.get_scratch_len(), |scratch| fft.process_with_scratch(input, spec, scratch))
            .expect("buffers of the plan's lengths");
        spec[..count].iter().map(|c| c * scale).collect()
    })
}

/// Forward FFT of a real series (unnormalised: `X_j = sum_n x_n e^{-2 pi i j n / M}`), all `M`
/// bins: [`forward_half`] and the conjugates of its bins above.
pub fn forward(x: &[f64]) -> Vec<Complex64> {
    let m = x.len();
    let mut spec = forward_half(x);
    let half = spec.len();
    spec.reserve_exact(m.saturating_sub(half));
    for j in half..m {
        let mirror = spec[m - j].conj();
        spec.push(mirror);
    }
    spec
}

/// The real series of length `m` whose spectrum has the lower half `half` (bins `0..=m/2`, the
/// upper ones their conjugates), normalised so that `inverse_half(forward_half(x), M) == x`. The
/// imaginary parts of bin 0 (and bin `m/2` of an even length), which a real series cannot have,
/// are taken as zero.
pub fn inverse_half(mut half: Vec<Complex64>, m: usize) -> Vec<f64> {
    if m == 0 {
        return Vec::new();
    }
    assert_eq!(half.len(), m / 2 + 1, "the lower half of a spectrum of {m} bins");
    let fft = plans(m).inverse;
    half[0].im = 0.0;
    if m.is_multiple_of(2) {
        half[m / 2].im = 0.0;
    }
    let mut out = fft.make_output_vec();
    with_scratch(fft.get_scratch_len(), |scratch| fft.process_with_scratch(&mut half, &mut out, scratch))
        .expect("a Hermitian spectrum of the plan's length");
    let scale = 1.0 / m as f64;
    out.iter_mut().for_each(|v| *v *= scale);
    out
}

/// The window `x` with the linear ramp `(next - x[0]) n / M` removed, where `next` is the
/// sample following the window: the periodic extension then has no jump at the seam. (With
/// a non-integer number of samples per window the jump would be a sawtooth across the whole
/// window, whose slowly decaying harmonics would corrupt every derivative.) The ramp's own
/// contribution is a constant velocity of `(next - x[0]) / (M dt)` and no acceleration.
pub fn end_match(x: &[f64], next: f64) -> Vec<f64> {
    let m = x.len() as f64;
    let jump = next - x.first().copied().unwrap_or(next);
    x.iter().enumerate().map(|(n, v)| v - jump * n as f64 / m).collect()
}

/// Bin `j` of the transform of the ramp `jump n / M` over `M` samples, which [`end_match`]
/// removes: `jump (M - 1) / 2` in bin 0, else `jump / (e^{-2 pi i j / M} - 1)` (from
/// `sum_n n z^n = M / (z - 1)` where `z^M = 1`).
pub fn ramp_bin(m: usize, jump: f64, j: usize) -> Complex64 {
    if j == 0 {
        return Complex64::new(jump * (m as f64 - 1.0) / 2.0, 0.0);
    }
    // z - 1 with cos - 1 as -2 sin^2(theta / 2), exact for the small angles of the lower bins
    // of a long window.
    let theta = 2.0 * std::f64::consts::PI * j as f64 / m as f64;
    let half = (0.5 * theta).sin();
    jump / Complex64::new(-2.0 * half * half, -theta.sin())
}

/// The harmonics `X[k N]`, `k = 0..=k_top`, of the window `x` itself, from those of
/// [`end_match`]`(x, next)` (`matched`, at least `k_top + 1` of them) and the ramp it removed
/// ([`ramp_bin`], `jump = next - x[0]`, `first = x[0]`).
pub fn unmatched_harmonics(
    w: &CycleWindow,
    matched: &[Complex64],
    first: f64,
    next: f64,
    k_top: usize,
) -> Vec<Complex64> {
    (0..=k_top).map(|k| matched[k] + ramp_bin(w.len, next - first, k * w.n_cycles)).collect()
}

/// Greatest common divisor.
pub fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// A window of `n_cycles` whole cycles, `len` samples long, sampled every `dt_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleWindow {
    pub len: usize,
    pub n_cycles: usize,
    pub dt_s: f64,
}

impl CycleWindow {
    /// Fundamental frequency implied by the window, `N / (M dt)`, Hz.
    pub fn fundamental_hz(&self) -> f64 {
        self.n_cycles as f64 / (self.len as f64 * self.dt_s)
    }

    /// Angular frequency of harmonic `k`, rad/s.
    pub fn omega(&self, k: usize) -> f64 {
        2.0 * std::f64::consts::PI * k as f64 * self.fundamental_hz()
    }

    /// Distinct phases of the cycle on which the window's samples fall, `len / gcd(len, N)`:
    /// the samples of a periodic signal repeat after that many (1024 for 20 cycles of 204.8
    /// samples; `len / N` for a whole number of samples a cycle).
    pub fn sampled_phases(&self) -> usize {
        self.len / gcd(self.len, self.n_cycles.max(1))
    }

    /// Stride of the bins that can hold the periodic signal, `gcd(len, N)` (the samples repeat
    /// after `len / stride`): every `N`-th bin is a harmonic; where the stride is finer, the
    /// bins between hold the harmonics above the sampled band, folded (a 10 Hz take's backlash
    /// contacts, up to the kHz, fall in every 4th bin of a 20-cycle window). The others hold
    /// only what is not periodic: noise, hum, drift.
    pub fn periodic_bin_stride(&self) -> usize {
        gcd(self.len, self.n_cycles.max(1))
    }

    /// Highest harmonic at or below `cutoff_hz` that stays clear of the Nyquist bin.
    pub fn harmonic_limit(&self, cutoff_hz: f64) -> usize {
        let by_cutoff = (cutoff_hz / self.fundamental_hz()).floor().max(0.0) as usize;
        let by_nyquist = (self.len / 2).saturating_sub(1) / self.n_cycles.max(1);
        by_cutoff.min(by_nyquist)
    }

    /// The harmonic coefficients `X[k N]`, `k = 0..=k_max`, of a spectrum of this window (all its
    /// bins, or the lower half of [`forward_half`]).
    pub fn harmonics(&self, spec: &[Complex64], k_max: usize) -> Vec<Complex64> {
        (0..=k_max).map(|k| spec[k * self.n_cycles]).collect()
    }

    /// Time series of the band-limited periodic signal with the given harmonic coefficients
    /// (same normalisation as [`forward`]), on the window's `len` samples. Harmonics at or above
    /// the window's Nyquist bin are left out. The samples repeat after [`Self::sampled_phases`]:
    /// that many are the inverse transform of that length (harmonic `k` in its bin
    /// `k N / gcd(len, N)`), repeated over the window.
    pub fn synthesize(&self, coef: &[Complex64]) -> Vec<f64> {
        let (stride, period) = (self.periodic_bin_stride(), self.sampled_phases());
        let bin_step = self.n_cycles / stride;
        // The window's bin k N is the period's bin k N / stride, with 1 / period in place of 1 / len.
        let scale = period as f64 / self.len as f64;
        let mut half = vec![Complex64::new(0.0, 0.0); period / 2 + 1];
        for (k, &c) in coef.iter().enumerate() {
            if k == 0 {
                half[0] = Complex64::new(c.re * scale, 0.0);
            } else if 2 * k * self.n_cycles < self.len {
                half[k * bin_step] = c * scale;
            }
        }
        let one = inverse_half(half, period);
        let mut series = Vec::with_capacity(self.len);
        while series.len() < self.len {
            let more = (self.len - series.len()).min(period);
            series.extend_from_slice(&one[..more]);
        }
        series
    }

    /// [`Self::harmonics`] of the window's series `x`: from the transform of its first
    /// [`Self::sampled_phases`] samples (times `gcd(len, N)`) where the series repeats after them
    /// exactly, as [`Self::synthesize`]'s series and functions of them sample by sample do; else
    /// from the whole window's.
    pub fn harmonics_of(&self, x: &[f64], k_max: usize) -> Vec<Complex64> {
        let (stride, period) = (self.periodic_bin_stride(), self.sampled_phases());
        let repeats = || x.len() == self.len && x[period..].chunks(period).all(|c| c == &x[..c.len()]);
        if stride == 1 || !repeats() {
            return self.harmonics(&forward_half(x), k_max);
        }
        let spec = forward_half(&x[..period]);
        let bin_step = self.n_cycles / stride;
        (0..=k_max).map(|k| spec[k * bin_step] * stride as f64).collect()
    }

    /// Periodic projection of `x` onto harmonics `0..=k_max`, differentiated `order` times.
    pub fn derivative(&self, x: &[f64], k_max: usize, order: u32) -> Vec<f64> {
        let coef = differentiate(self, &self.harmonics(&forward_half(x), k_max), order);
        self.synthesize(&coef)
    }

    /// Evaluate one period of the band-limited signal on `points` equally spaced phases
    /// (resampling is exact for a band-limited periodic signal).
    pub fn one_period(&self, coef: &[Complex64], points: usize) -> Vec<f64> {
        let scale = 1.0 / self.len as f64;
        (0..points)
            .map(|n| {
                let phase = 2.0 * std::f64::consts::PI * n as f64 / points as f64;
                let mut v = coef.first().map(|c| c.re * scale).unwrap_or(0.0);
                for (k, c) in coef.iter().enumerate().skip(1) {
                    let (s, co) = (phase * k as f64).sin_cos();
                    v += 2.0 * scale * (c.re * co - c.im * s);
                }
                v
            })
            .collect()
    }
}

/// Multiply harmonic `k` by `(i omega_k)^order`: the spectral derivative.
pub fn differentiate(w: &CycleWindow, coef: &[Complex64], order: u32) -> Vec<Complex64> {
    coef.iter().enumerate().map(|(k, &c)| c * Complex64::new(0.0, w.omega(k)).powu(order)).collect()
}

/// Noise power `E|X_j|^2` of the non-harmonic bins around each harmonic `k = 0..=k_max`.
///
/// For white noise of variance `s^2` every bin has `E|X_j|^2 = M s^2`; for coloured noise
/// the local average around harmonic `k` is the noise power at that frequency. The bins
/// right next to a harmonic (`k N +- 1`) are left out when `N >= 4` so that leakage of a
/// strong harmonic or slow drift cannot pass for noise, and so are the bins of folded harmonics
/// where the period is not a whole number of samples (`folded_bins`: at 10 Hz they had doubled
/// the noise power, for reduced chi-squares of 0.4-0.5 at the truth).
/// Returns `None` when the window has fewer than two cycles (no bin lies between the harmonics).
pub fn noise_power(w: &CycleWindow, spec: &[Complex64], k_max: usize) -> Option<Vec<f64>> {
    let n = w.n_cycles;
    if n < 2 {
        return None;
    }
    let folded = folded_bins(w, spec);
    let guard = if n >= 4 { 1 } else { 0 };
    let half = w.len / 2;
    // Sum and count of noise bins in the gap above harmonic g: bins gN+1+guard .. (g+1)N-1-guard.
    let gaps = (half / n).max(1);
    let mut gap_sum = vec![0.0; gaps + 1];
    let mut gap_cnt = vec![0usize; gaps + 1];
    for (g, (s, c)) in gap_sum.iter_mut().zip(gap_cnt.iter_mut()).enumerate() {
        let lo = g * n + 1 + guard;
        let hi = ((g + 1) * n).saturating_sub(1 + guard).min(half);
        for (j, bin) in spec.iter().enumerate().take(hi + 1).skip(lo) {
            if !folded(j) {
                *s += bin.norm_sqr();
                *c += 1;
            }
        }
    }
    let per_gap = gap_cnt.iter().copied().max().unwrap_or(0).max(1);
    // Pool gaps symmetrically around harmonic k until at least 24 bins are in the average.
    let reach = 24usize.div_ceil(per_gap).div_ceil(2).max(1);
    let out = (0..=k_max)
        .map(|k| {
            let lo = k.saturating_sub(reach);
            let hi = (k + reach).min(gaps);
            let (mut s, mut c) = (0.0, 0usize);
            for g in lo..hi.max(lo + 1) {
                s += gap_sum[g];
                c += gap_cnt[g];
            }
            if c == 0 { f64::NAN } else { s / c as f64 }
        })
        .collect::<Vec<f64>>();
    if out.iter().any(|v| !v.is_finite() || *v <= 0.0) {
        return None;
    }
    Some(out)
}

/// Whether bin `j` is to be left out of a noise estimate as a folded harmonic: the bins of
/// [`CycleWindow::periodic_bin_stride`] between the harmonics, where their mean power is more than
/// 1.5 times that of the other non-harmonic bins (the fast takes' contacts; a slow take's force
/// has nothing above the sampled band, and its noise estimate keeps all its bins).
fn folded_bins(w: &CycleWindow, spec: &[Complex64]) -> impl Fn(usize) -> bool {
    let (n, stride) = (w.n_cycles.max(1), w.periodic_bin_stride());
    let mut power = [(0.0, 0usize); 2];
    if stride > 1 && stride < n {
        for (j, bin) in spec.iter().enumerate().take(w.len / 2 + 1).skip(1) {
            if j % n != 0 {
                let p = &mut power[usize::from(j.is_multiple_of(stride))];
                p.0 += bin.norm_sqr();
                p.1 += 1;
            }
        }
    }
    let [(clean, n_clean), (fold, n_fold)] = power;
    let exclude = n_clean >= 24 && n_fold >= 24 && fold / n_fold as f64 > 1.5 * clean / n_clean as f64;
    move |j: usize| exclude && j.is_multiple_of(stride)
}

/// Standard deviation of the non-periodic part of `x` (noise, hum, drift) over the window,
/// from all bins that hold no harmonic, folded ones included (see [`noise_power`]): a
/// model-free estimate of the sensor noise.
pub fn aperiodic_std(w: &CycleWindow, spec: &[Complex64]) -> Option<f64> {
    let n = w.n_cycles;
    if n < 2 {
        return None;
    }
    let folded = folded_bins(w, spec);
    let (mut s, mut c) = (0.0, 0usize);
    for (j, bin) in spec.iter().enumerate().skip(1) {
        if j % n != 0 && !folded(j) {
            s += bin.norm_sqr();
            c += 1;
        }
    }
    if c == 0 {
        return None;
    }
    // Parseval: sum_j |X_j|^2 = M sum_n x_n^2; the average bin power is M s^2.
    Some((s / c as f64 / w.len as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn the_real_transforms_match_a_direct_dft_for_even_and_odd_lengths() {
        for m in [36usize, 37, 1024] {
            let x: Vec<f64> = (0..m).map(|i| (i as f64 * 0.37).sin() + 0.1 * i as f64).collect();
            let spec = forward(&x);
            let half = forward_half(&x);
            assert_eq!((spec.len(), half.len()), (m, m / 2 + 1));
            for (j, &bin) in spec.iter().enumerate() {
                let direct: Complex64 = x
                    .iter()
                    .enumerate()
                    .map(|(n, &v)| v * Complex64::from_polar(1.0, -2.0 * PI * (j * n % m) as f64 / m as f64))
                    .sum();
                assert!((bin - direct).norm() < 1e-9 * m as f64, "m {m} bin {j}: {bin} against {direct}");
                if j <= m / 2 {
                    assert_eq!(half[j], bin);
                }
            }
            let back = inverse_half(half, m);
            assert!(x.iter().zip(&back).all(|(a, b)| (a - b).abs() < 1e-12), "m {m}");
        }
    }

    /// Worst error of the spectral second derivative of a sine against the exact one, over
    /// samples `from..to` of the window, relative to the peak acceleration.
    fn second_derivative_error(f: f64, cycles: usize, k_max: usize, margin: f64) -> f64 {
        let fs: f64 = 2048.0;
        let amp = 0.008;
        let len = (cycles as f64 * fs / f).round() as usize;
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / fs };
        let omega = 2.0 * PI * f;
        let x: Vec<f64> = (0..=len).map(|n| amp * (omega * n as f64 / fs + 0.4).sin()).collect();
        let a = w.derivative(&end_match(&x[..len], x[len]), k_max, 2);
        let skip = (margin * len as f64) as usize;
        let mut worst = 0.0f64;
        for (n, &an) in a.iter().enumerate().take(len - skip).skip(skip) {
            let exact = -amp * omega * omega * (omega * n as f64 / fs + 0.4).sin();
            worst = worst.max((an - exact).abs());
        }
        worst / (amp * omega * omega)
    }

    #[test]
    fn spectral_derivative_is_exact_over_whole_samples_and_seam_limited_otherwise() {
        // 0.3 Hz: 3 cycles are exactly 20480 samples: exact to rounding everywhere, with
        // 60 harmonics kept (noise-free signal: the upper ones are zero).
        assert!(second_derivative_error(0.3, 3, 60, 0.0) < 1e-9);
        // 0.37 Hz: 3 cycles are 16605.4 samples, rounded to 16605. Without `end_match` the
        // 0.4-sample jump at the seam is a sawtooth across the window: a global error. With
        // it, a kink in slope is left, whose error grows with the harmonics kept (~K); it
        // stays at the 1e-3 level, and the window choice of `prepare` avoids it on the grid.
        let raw = {
            let fs: f64 = 2048.0;
            let f = 0.37;
            let len = (3.0 * fs / f).round() as usize;
            let w = CycleWindow { len, n_cycles: 3, dt_s: 1.0 / fs };
            let om = 2.0 * PI * f;
            let x: Vec<f64> = (0..len).map(|n| 0.008 * (om * n as f64 / fs + 0.4).sin()).collect();
            let a = w.derivative(&x, 100, 2);
            (0..len).map(|n| (a[n] + 0.008 * om * om * (om * n as f64 / fs + 0.4).sin()).abs()).fold(0.0, f64::max)
                / (0.008 * om * om)
        };
        let e20 = second_derivative_error(0.37, 3, 20, 0.0);
        let e100 = second_derivative_error(0.37, 3, 100, 0.0);
        assert!(e20 < 1e-3, "{e20}");
        assert!(e100 < 3e-3 && e100 < 0.2 * raw, "{e100} vs {raw} without end matching");
    }

    #[test]
    fn noise_power_matches_white_noise_variance() {
        // Deterministic pseudo-random noise of known variance on top of a periodic signal.
        let len = 8 * 1000;
        let w = CycleWindow { len, n_cycles: 8, dt_s: 1e-3 };
        let mut state = 12345u64;
        let mut uniform = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let sigma = 0.5 / 3f64.sqrt() * 2.0; // uniform on [-1, 1] has variance 1/3
        let x: Vec<f64> = (0..len).map(|n| 10.0 * (2.0 * PI * n as f64 / 1000.0).sin() + 2.0 * uniform()).collect();
        let spec = forward(&x);
        let p = noise_power(&w, &spec, 50).unwrap();
        let expect = len as f64 * sigma * sigma;
        for pk in &p {
            assert!((pk / expect - 1.0).abs() < 0.5, "{pk} vs {expect}");
        }
        let mean: f64 = p.iter().sum::<f64>() / p.len() as f64;
        assert!((mean / expect - 1.0).abs() < 0.15, "{mean} vs {expect}");
        let s = aperiodic_std(&w, &spec).unwrap();
        assert!((s / sigma - 1.0).abs() < 0.03, "{s} vs {sigma}");
    }

    #[test]
    fn noise_power_leaves_out_the_folded_harmonics_of_a_fast_take() {
        // 20 cycles of 204.8 samples (10 Hz at 2048 Hz) of a periodic contact pulse 0.2 ms wide,
        // whose harmonics go far above the 1024 Hz Nyquist frequency, plus white noise of
        // 1.5 N: the folded harmonics fall in every 4th bin (gcd(4096, 20)); the noise is the
        // 1.5 N (with those bins: 4.8 N).
        let (len, cycles, sigma) = (4096, 20, 1.5);
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / 2048.0 };
        assert_eq!((w.periodic_bin_stride(), w.sampled_phases()), (4, 1024));
        let mut g = crate::fit::testutil::gauss(5);
        let x: Vec<f64> = (0..len)
            .map(|n| {
                let phase = (n as f64 / 204.8).fract();
                200.0 * (-((phase - 0.3) / 0.002).powi(2)).exp() + sigma * g()
            })
            .collect();
        let spec = forward(&x);
        let p = noise_power(&w, &spec, 50).unwrap();
        let est = (p.iter().sum::<f64>() / p.len() as f64 / len as f64).sqrt();
        assert!((est / sigma - 1.0).abs() < 0.1, "noise {est} N, expected {sigma} N");
        let s = aperiodic_std(&w, &spec).unwrap();
        assert!((s / sigma - 1.0).abs() < 0.05, "aperiodic {s} N, expected {sigma} N");
    }

    #[test]
    fn one_period_resampling_is_exact_for_band_limited_signals() {
        let len = 4 * 513;
        let w = CycleWindow { len, n_cycles: 4, dt_s: 1e-3 };
        let x: Vec<f64> = (0..len)
            .map(|n| {
                let ph = 2.0 * PI * n as f64 / 513.0;
                1.5 + ph.cos() + 0.3 * (3.0 * ph + 1.0).sin()
            })
            .collect();
        let coef = w.harmonics(&forward(&x), 10);
        let p = w.one_period(&coef, 100);
        for (n, v) in p.iter().enumerate() {
            let ph = 2.0 * PI * n as f64 / 100.0;
            let exact = 1.5 + ph.cos() + 0.3 * (3.0 * ph + 1.0).sin();
            assert!((v - exact).abs() < 1e-9, "{n}: {v} vs {exact}");
        }
    }

    /// Harmonic coefficients of the series `sum_k a_k cos(2 pi k N n / len + phi_k)` for
    /// `k = 1..=k_max`, plus a mean, in window normalisation.
    fn test_coefficients(k_max: usize) -> Vec<Complex64> {
        (0..=k_max)
            .map(|k| Complex64::new(100.0 / (k + 1) as f64, if k == 0 { 0.0 } else { 37.0 - 5.0 * k as f64 }))
            .collect()
    }

    #[test]
    fn synthesis_on_one_period_is_the_whole_windows() {
        // 2048 Hz: 0.6 Hz is 3413 1/3 samples a cycle, a whole number every 3 cycles (stride 3);
        // 0.5 Hz 4096 (stride N); a prime length has stride 1.
        for (len, n_cycles) in [(30720, 9), (20480, 5), (4099, 7), (1000, 10)] {
            let w = CycleWindow { len, n_cycles, dt_s: 1.0 / 2048.0 };
            let k_max = w.harmonic_limit(f64::INFINITY).min(40);
            let coef = test_coefficients(k_max);
            let x = w.synthesize(&coef);
            // the reference: the whole window's inverse transform, each harmonic in its bin k N
            let mut half = vec![Complex64::new(0.0, 0.0); len / 2 + 1];
            half[0] = Complex64::new(coef[0].re, 0.0);
            for k in 1..=k_max {
                half[k * n_cycles] = coef[k];
            }
            let whole = inverse_half(half, len);
            let top = whole.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert_eq!(x.len(), len);
            for (n, (a, b)) in x.iter().zip(&whole).enumerate() {
                assert!((a - b).abs() <= 1e-13 * top, "len {len}, sample {n}: {a} against {b}");
            }
            // the samples repeat after the sampled phases, exactly
            let p = w.sampled_phases();
            assert!(x[p..].iter().zip(&x).all(|(a, b)| a == b), "len {len}");
            // and the harmonics come back from one period as from the window
            let back = w.harmonics_of(&x, k_max);
            let full = w.harmonics(&forward_half(&x), k_max);
            for k in 0..=k_max {
                let expect = coef[k]; // the transform's normalisation is the synthesis's
                assert!((back[k] - full[k]).norm() <= 1e-9 * expect.norm().max(1.0), "len {len}, k {k}");
                assert!((back[k] - expect).norm() <= 1e-9 * expect.norm().max(1.0), "len {len}, k {k}");
            }
        }
    }

    #[test]
    fn harmonics_of_a_series_that_does_not_repeat_are_the_whole_windows() {
        let w = CycleWindow { len: 20480, n_cycles: 5, dt_s: 1.0 / 2048.0 };
        let mut x = w.synthesize(&test_coefficients(30));
        x[4096 * 3 + 17] += 1e-9; // one sample of the fourth cycle off
        let full = w.harmonics(&forward_half(&x), 30);
        assert_eq!(w.harmonics_of(&x, 30), full);
    }

    #[test]
    fn unmatched_harmonics_are_those_of_the_window_as_it_is() {
        // Three cycles of a drifting, distorted sine whose seam does not close: 2048.7 samples a
        // cycle, a slow drift and an offset, so that the end match removes a ramp of a few mm.
        let (per, cycles) = (2048.7, 3usize);
        let len = (per * cycles as f64) as usize;
        let w = CycleWindow { len, n_cycles: cycles, dt_s: 1.0 / 2048.0 };
        let x: Vec<f64> = (0..len)
            .map(|n| {
                let ph = 2.0 * PI * n as f64 / per;
                0.004 + 0.01 * ph.sin() + 0.001 * (3.0 * ph + 0.4).sin() + 2e-7 * n as f64
            })
            .collect();
        let next = x[0] + 0.003;
        let k_top = 15;
        let matched = w.harmonics(&forward_half(&end_match(&x, next)), k_top);
        let direct = w.harmonics(&forward_half(&x), k_top);
        let closed = unmatched_harmonics(&w, &matched, x[0], next, k_top);
        let peak = direct.iter().map(|c| c.norm()).fold(0.0, f64::max);
        assert!(peak > 10.0, "{peak}");
        for (k, (a, b)) in closed.iter().zip(&direct).enumerate() {
            assert!((a - b).norm() < 1e-12 * peak, "harmonic {k}: {a} against {b}");
            // the ramp is a large part of each: a wrong sign or scale would show
            assert!((matched[k] - b).norm() > 1e-6 * peak, "harmonic {k}");
        }
    }

    #[test]
    fn lower_bins_are_the_half_spectrums_scaled() {
        for m in [2048, 1000, 7] {
            let x: Vec<f64> = (0..m).map(|n| ((n * 7919) % 1013) as f64 - 500.0).collect();
            let full = forward_half(&x);
            for _ in 0..2 {
                // twice: the thread's buffers hold the last call's numbers
                let bins = lower_bins(&x, 4, 0.25);
                assert_eq!(bins, full[..4].iter().map(|c| c * 0.25).collect::<Vec<_>>());
            }
        }
    }
}
