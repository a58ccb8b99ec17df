//! Signal helpers the figures need: min/max decimation, velocity, cycle detection, excitation
//! phase, dissipated energy per cycle, and a fallback encoder-clock alignment.

use super::input::EncoderAlignment;
use crate::rig::RigConstants;
use crate::runname::RunName;
use crate::store::TakeSeries;

/// Keep, for each of `buckets` consecutive index ranges, the samples with the smallest and the
/// largest `y`, in index order (min/max per pixel column), so spikes survive decimation.
/// Non-finite samples are dropped. Series short enough are returned whole.
pub fn decimate_minmax(x: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let n = x.len().min(y.len());
    let finite = |i: usize| x[i].is_finite() && y[i].is_finite();
    if buckets == 0 || n <= 2 * buckets {
        return (0..n).filter(|&i| finite(i)).map(|i| (x[i], y[i])).collect();
    }
    let mut out = Vec::with_capacity(2 * buckets);
    for b in 0..buckets {
        let (lo, hi) = (b * n / buckets, (b + 1) * n / buckets);
        // The first sample of the bucket's least `y` and the first of its largest, with the
        // values kept beside the indices (finite values are below the infinite starts).
        let (mut imin, mut imax) = (usize::MAX, usize::MAX);
        let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
        for (i, (&xi, &v)) in (lo..hi).zip(x[lo..hi].iter().zip(&y[lo..hi])) {
            if !(xi.is_finite() && v.is_finite()) {
                continue;
            }
            if v < ymin {
                (ymin, imin) = (v, i);
            }
            if v > ymax {
                (ymax, imax) = (v, i);
            }
        }
        if imin == usize::MAX {
            continue;
        }
        if imin == imax {
            out.push((x[imin], y[imin]));
        } else {
            let (first, second) = (imin.min(imax), imin.max(imax));
            out.push((x[first], y[first]));
            out.push((x[second], y[second]));
        }
    }
    out
}

/// Decimate a parametric curve (a loop) given by index: per index bucket keep the samples with
/// extreme `y` (as `decimate_minmax`), so force spikes at reversals survive.
pub fn decimate_loop(x: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    decimate_minmax(x, y, buckets)
}

/// Sampling rate of a uniformly sampled time vector, Hz (`None` when it cannot be told).
pub fn sample_rate_hz(t_s: &[f64]) -> Option<f64> {
    let n = t_s.len();
    if n < 2 {
        return None;
    }
    let span = t_s[n - 1] - t_s[0];
    (span > 0.0).then(|| (n - 1) as f64 / span)
}

/// Central-difference velocity over +-`half_span` samples (one-sided at the ends), units of `s`/s.
pub fn velocity(t_s: &[f64], s: &[f64], half_span: usize) -> Vec<f64> {
    let n = t_s.len().min(s.len());
    let h = half_span.max(1);
    (0..n)
        .map(|i| {
            let a = i.saturating_sub(h);
            let b = (i + h).min(n - 1);
            let dt = t_s[b] - t_s[a];
            if dt > 0.0 { (s[b] - s[a]) / dt } else { 0.0 }
        })
        .collect()
}

/// Half-span for `velocity` that is 1/100 of an excitation period: smooth enough for the noise,
/// short enough that a sine's derivative is attenuated by less than 0.1 %.
pub fn velocity_half_span(t_s: &[f64], frequency_hz: f64) -> usize {
    match sample_rate_hz(t_s) {
        Some(fs) if frequency_hz > 0.0 => ((fs / (frequency_hz * 100.0)).round() as usize).max(1),
        _ => 1,
    }
}

/// Indices where the excitation crosses its mid-range upwards, with hysteresis (it must first go
/// below mid - 30 % of the half range), so noise near zero does not make extra cycles.
pub fn cycle_starts(s: &[f64]) -> Vec<usize> {
    let (lo, hi) =
        s.iter().filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let mid = 0.5 * (lo + hi);
    let arm_below = mid - 0.3 * 0.5 * (hi - lo);
    let mut armed = false;
    let mut starts = Vec::new();
    for (i, &v) in s.iter().enumerate() {
        if !v.is_finite() {
            continue;
        }
        if v < arm_below {
            armed = true;
        } else if armed && v >= mid {
            starts.push(i);
            armed = false;
        }
    }
    starts
}

/// Energy dissipated in each complete cycle, `E = closed integral F dS` (trapezoidal), J.
/// Returns `(cycle number starting at 1, energy)`; cycles run between consecutive `cycle_starts`.
pub fn energy_per_cycle(s_m: &[f64], force_n: &[f64]) -> Vec<(usize, f64)> {
    let starts = cycle_starts(s_m);
    starts
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let e: f64 = (w[0]..w[1])
                .map(|i| 0.5 * (force_n[i] + force_n[i + 1]) * (s_m[i + 1] - s_m[i]))
                .filter(|v| v.is_finite())
                .sum();
            (k + 1, e)
        })
        .collect()
}

/// Phase of the excitation: least-squares fit `S = R sin(omega t + phi) + m` at the nominal
/// frequency; returns `phi` (rad) so that the excitation phase at time `t` is `omega t + phi`.
pub fn excitation_phase_rad(t_s: &[f64], s: &[f64], frequency_hz: f64) -> Option<f64> {
    let omega = 2.0 * std::f64::consts::PI * frequency_hz;
    // Normal equations of the basis (sin, cos, 1).
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    let mut phases = UniformPhases::new(t_s, omega);
    for (i, (&t, &v)) in t_s.iter().zip(s).enumerate() {
        if !(t.is_finite() && v.is_finite()) {
            continue;
        }
        let (sin, cos) = phases.sin_cos(i, t);
        let row = nalgebra::Vector3::new(sin, cos, 1.0);
        ata += row * row.transpose();
        atb += row * v;
    }
    let sol = ata.try_inverse()? * atb;
    // a sin + b cos = R sin(wt + phi) with R cos(phi) = a, R sin(phi) = b.
    let (a, b) = (sol[0], sol[1]);
    (a.hypot(b) > 0.0).then(|| b.atan2(a))
}

/// `sin` and `cos` of `omega t` at the samples of a record on a near-uniform clock, without a
/// `sin_cos` per sample (a twentieth of a campaign report's CPU): the phase of the uniform clock
/// through the record's ends advances by a rotation, re-anchored every [`ANCHOR_SAMPLES`], and a
/// sample's departure `e` from that clock (its time written with 8 significant digits: up to
/// 5e-7 s, 3e-5 rad at 10 Hz) is added to second order, `sin(x + e) = sin x + e cos x - e^2 / 2
/// sin x` (the rest, `e^3 / 6`, at most 2e-13 where `e` is within 1e-4 rad). A sample farther
/// off (a gap, an uneven record) takes `sin_cos` itself.
struct UniformPhases {
    omega: f64,
    t0: f64,
    dt: f64,
    /// `sin_cos(omega dt)`.
    step: (f64, f64),
    /// The clock's phase at the sample last asked for, and that sample.
    at: Option<(usize, f64, f64)>,
}

/// Samples between exact phases of [`UniformPhases`]: the rotation's rounding grows to about
/// 1e-14 over them.
const ANCHOR_SAMPLES: usize = 256;

impl UniformPhases {
    fn new(t_s: &[f64], omega: f64) -> UniformPhases {
        let (t0, t1) = (t_s.first().copied().unwrap_or(0.0), t_s.last().copied().unwrap_or(0.0));
        let dt = if t_s.len() > 1 { (t1 - t0) / (t_s.len() - 1) as f64 } else { 0.0 };
        UniformPhases { omega, t0, dt, step: (omega * dt).sin_cos(), at: None }
    }

    /// `(omega t).sin_cos()` for the sample `i` at time `t`.
    fn sin_cos(&mut self, i: usize, t: f64) -> (f64, f64) {
        let clock = |k: usize| self.t0 + k as f64 * self.dt;
        let (sin, cos) = match self.at {
            Some((k, s, c)) if k + 1 == i && !i.is_multiple_of(ANCHOR_SAMPLES) => {
                (s * self.step.1 + c * self.step.0, c * self.step.1 - s * self.step.0)
            }
            _ => (self.omega * clock(i)).sin_cos(),
        };
        self.at = Some((i, sin, cos));
        let e = self.omega * (t - clock(i));
        if e.abs() <= 1e-4 && self.dt.is_finite() {
            let half_e2 = 0.5 * e * e;
            (sin + e * cos - half_e2 * sin, cos - e * sin - half_e2 * cos)
        } else {
            (self.omega * t).sin_cos()
        }
    }
}

/// Estimate a pure clock offset between the encoder log and the MTS file: the offset at which
/// `theta(t_daq)` is best explained by `G S(t_daq + offset)` plus a constant dead-band step at
/// each reversal, searched coarse then fine.
/// Used only when the fitter did not hand its own alignment over.
pub fn align_encoder_offset(
    mts_t_s: &[f64],
    gs_rad: &[f64],
    enc_t_s: &[f64],
    theta_rad: &[f64],
) -> Option<EncoderAlignment> {
    let (m0, m1) = (*mts_t_s.first()?, *mts_t_s.last()?);
    let (e0, e1) = (*enc_t_s.first()?, *enc_t_s.last()?);
    if !(m1 > m0 && e1 > e0) {
        return None;
    }
    let enc_dur = e1 - e0;
    let mts_dur = m1 - m0;
    // Score: correlation over the overlap; require half the shorter record to overlap.
    let min_overlap = 0.5 * enc_dur.min(mts_dur);
    // Score of an offset: how well `theta = G S + c + a sgn(d(G S)/dt)` explains the encoder
    // while engaged, i.e. minus the spread of `theta - G S` within each direction of motion,
    // relative to the spread of `G S`. The `sgn` term is the backlash: a plain correlation of
    // theta with G S is biased towards a lag, because the flywheel trails by the dead band.
    let h = 4.0 * mts_dur / (mts_t_s.len().max(2) - 1) as f64;
    // Only samples moving at more than half the top speed count: there the flywheel is engaged
    // and theta - G S is exactly a constant per direction; near reversals it crosses the gap.
    let mut speeds: Vec<f64> = (8..mts_t_s.len().saturating_sub(8))
        .step_by(4)
        .map(|i| ((gs_rad[i + 8] - gs_rad[i - 8]) / (mts_t_s[i + 8] - mts_t_s[i - 8])).abs())
        .filter(|v| v.is_finite())
        .collect();
    if speeds.is_empty() {
        return None;
    }
    speeds.sort_by(f64::total_cmp);
    let min_speed = 0.5 * speeds[(speeds.len() * 98 / 100).min(speeds.len() - 1)];
    let score = |offset: f64, stride: usize| -> Option<(f64, f64)> {
        // Per direction: count, sum and sum of squares of theta - G S; and G S moments.
        let mut grp = [(0.0f64, 0.0f64, 0.0f64); 2];
        let (mut n, mut sg, mut sgg) = (0.0, 0.0, 0.0);
        let (mut first, mut last) = (f64::NAN, f64::NAN);
        // Encoder times increase, so three walking cursors replace binary searches.
        let (mut cur, mut ahead, mut behind) =
            (Cursor::new(mts_t_s, gs_rad), Cursor::new(mts_t_s, gs_rad), Cursor::new(mts_t_s, gs_rad));
        for (&te, &th) in enc_t_s.iter().zip(theta_rad).step_by(stride) {
            let tm = te + offset;
            if tm - h < m0 || tm + h > m1 || !th.is_finite() {
                continue;
            }
            let g = cur.at(tm)?;
            let dg = ahead.at(tm + h)? - behind.at(tm - h)?;
            if (dg / (2.0 * h)).abs() < min_speed {
                continue;
            }
            let up = dg >= 0.0;
            if first.is_nan() {
                first = tm;
            }
            last = tm;
            let r = th - g;
            let e = &mut grp[usize::from(up)];
            e.0 += 1.0;
            e.1 += r;
            e.2 += r * r;
            n += 1.0;
            sg += g;
            sgg += g * g;
        }
        if n < 10.0 || (last - first).partial_cmp(&min_overlap).is_none_or(|o| o.is_lt()) {
            return None;
        }
        let within: f64 = grp.iter().filter(|e| e.0 > 0.0).map(|e| e.2 - e.1 * e.1 / e.0).sum::<f64>() / n;
        let var_g = sgg / n - (sg / n).powi(2);
        (var_g > 0.0).then(|| (-within / var_g, last - first))
    };
    let lo = m0 - e1;
    let hi = m1 - e0;
    // Best offset on a grid: (offset, fit, overlap).
    let search = |from: f64, to: f64, step: f64, stride: usize| -> Vec<(f64, f64, f64)> {
        let steps = ((to - from) / step).ceil() as usize;
        (0..=steps)
            .filter_map(|k| {
                let off = from + k as f64 * step;
                score(off, stride).map(|(fit, ov)| (off, fit, ov))
            })
            .collect()
    };
    let best = |v: &[(f64, f64, f64)]| v.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1));
    let coarse_step = ((hi - lo) / 400.0).max(1e-3);
    let stride = (enc_t_s.len() / 500).max(1);
    let coarse = search(lo, hi, coarse_step, stride);
    // Enough samples for the fine stage: about 3000 evenly spread.
    let fine_stride = (enc_t_s.len() / 3000).max(1);
    // A periodic excitation fits equally well a whole period off: refine the best few local
    // optima of the coarse grid, then among those that fit as well as the best take the one
    // with the longest overlap.
    let mut peaks: Vec<(f64, f64, f64)> = (0..coarse.len())
        .filter(|&k| {
            (k == 0 || coarse[k].1 >= coarse[k - 1].1) && (k + 1 == coarse.len() || coarse[k].1 >= coarse[k + 1].1)
        })
        .map(|k| coarse[k])
        .collect();
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    peaks.truncate(4);
    // Finest step: a tenth of the encoder's sample interval (the MTS record is interpolated).
    let fine_step = (0.1 * enc_dur / (enc_t_s.len().max(2) - 1) as f64).max(1e-5);
    let refined: Vec<(f64, f64, f64)> = peaks
        .iter()
        .filter_map(|p| {
            let mid_step = coarse_step / 20.0;
            let m = best(&search(p.0 - 2.0 * coarse_step, p.0 + 2.0 * coarse_step, mid_step, stride))?;
            // The fit is smooth near its optimum: golden-section search down to `fine_step`.
            let (mut a, mut b) = (m.0 - mid_step, m.0 + mid_step);
            let r = 0.5 * (5f64.sqrt() - 1.0);
            let f = |x: f64| score(x, fine_stride).map_or(f64::NEG_INFINITY, |v| v.0);
            let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
            let (mut fc, mut fd) = (f(c), f(d));
            while b - a > fine_step {
                if fc >= fd {
                    (b, d, fd) = (d, c, fc);
                    c = b - r * (b - a);
                    fc = f(c);
                } else {
                    (a, c, fc) = (c, d, fd);
                    d = a + r * (b - a);
                    fd = f(d);
                }
            }
            let x = 0.5 * (a + b);
            score(x, fine_stride).map(|(fit, ov)| (x, fit, ov))
        })
        .collect();
    let top = best(&refined)?.1;
    let (offset_s, _, _) = refined
        .iter()
        .copied()
        .filter(|r| r.1 >= top - 1e-4)
        .max_by(|a, b| a.2.total_cmp(&b.2).then(b.0.total_cmp(&a.0)))?;
    Some(EncoderAlignment { offset_s, rate_ratio: 1.0 })
}

/// Linear interpolation at increasing abscissae: walks forward instead of searching.
struct Cursor<'a> {
    x: &'a [f64],
    y: &'a [f64],
    i: usize,
    /// Samples per unit of `x` over the whole record (0 where it has no span): the index a
    /// uniform grid puts `at` at, checked before the walk.
    per_unit: f64,
}

impl<'a> Cursor<'a> {
    fn new(x: &'a [f64], y: &'a [f64]) -> Self {
        let n = x.len().min(y.len());
        let span = if n > 1 { x[n - 1] - x[0] } else { 0.0 };
        let per_unit = if span > 0.0 && span.is_finite() { (n - 1) as f64 / span } else { 0.0 };
        Cursor { x, y, i: 0, per_unit }
    }
    fn at(&mut self, at: f64) -> Option<f64> {
        let n = self.x.len().min(self.y.len());
        if n == 0 || at < self.x[0] || at > self.x[n - 1] {
            return None;
        }
        // On a uniform grid (the MTS clock) the bracket is where the record's rate puts it. The
        // walk below starts from any sample at or before `at` and ends on the last one, so a
        // guess that misses (an uneven record) costs only the walk it would have taken anyway.
        let guess = (((at - self.x[0]) * self.per_unit) as usize).min(n - 1);
        if self.x[guess] <= at && (guess + 1 == n || self.x[guess + 1] > at) {
            self.i = guess;
        }
        if self.x[self.i] > at {
            self.i = 0;
        }
        if self.i + 1 < n && self.x[self.i + 1] <= at {
            // Gallop ahead (1, 2, 4, ... samples: strided callers jump far, the others a few
            // samples), then a binary search in the last bracket: the last sample at or before
            // `at`, as a binary search over all that is left finds it, without its cache misses
            // (that search was a quarter of a campaign report's CPU).
            let (mut known, mut step) = (self.i + 1, 1);
            let beyond = loop {
                match known.checked_add(step).filter(|&probe| probe < n) {
                    Some(probe) if self.x[probe] <= at => (known, step) = (probe, 2 * step),
                    Some(probe) => break probe,
                    None => break n,
                }
            };
            self.i = known + self.x[known..beyond].partition_point(|&v| v <= at) - 1;
        }
        let i = self.i;
        if i + 1 >= n {
            return Some(self.y[n - 1]);
        }
        let (x0, x1) = (self.x[i], self.x[i + 1]);
        let w = if x1 > x0 { (at - x0) / (x1 - x0) } else { 0.0 };
        Some(self.y[i] + w * (self.y[i + 1] - self.y[i]))
    }
}

/// The samples the fitter analyses: whole cycles after the warm-up, as `fit::prepare` cuts them
/// with default options (its NRMSE and R² are over these samples only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitWindow {
    /// First sample of the window in the take.
    pub start: usize,
    /// Number of samples.
    pub len: usize,
    pub cycles: usize,
}

impl FitWindow {
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.len
    }
}

/// The fitter's analysis window of a take, or why there is none (the fitter's message).
pub fn fit_window(run: &RunName, take_id: &str, series: &TakeSeries) -> Result<FitWindow, String> {
    let opts = crate::fit::FitOptions::default();
    // `prepare` records what it cut in a `TakeFit`; `TakeFit::empty` is private to the fitter,
    // and `fit_take` on an empty series returns that blank (failed, too short) row at once.
    let mut scratch = crate::fit::fit_take(run, 1, take_id, &TakeSeries::default(), &RigConstants::default(), &opts);
    let (prep, _) = crate::fit::prepare(run, series, &opts, &mut scratch).map_err(|e| e.to_string())?;
    Ok(FitWindow { start: prep.start, len: prep.window.len, cycles: prep.window.n_cycles })
}

/// Root mean square of `resid` and its ratio to the standard deviation of `force`, over `range`
/// (the fitter's `nrmse = rms(residual) / std(F)`); non-finite samples left out.
pub fn rms_and_nrmse(force: &[f64], resid: &[f64], range: std::ops::Range<usize>) -> (f64, f64) {
    let pairs: Vec<(f64, f64)> = force[range.clone()]
        .iter()
        .zip(&resid[range])
        .map(|(f, r)| (*f, *r))
        .filter(|(f, r)| f.is_finite() && r.is_finite())
        .collect();
    let n = pairs.len().max(1) as f64;
    let mean = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let ss_tot: f64 = pairs.iter().map(|p| (p.0 - mean).powi(2)).sum();
    let ss_res: f64 = pairs.iter().map(|p| p.1 * p.1).sum();
    ((ss_res / n).sqrt(), (ss_res / ss_tot).sqrt())
}

/// Linear interpolation of `y(x)` at `at` for increasing `x`; `None` outside the range.
pub fn interp(x: &[f64], y: &[f64], at: f64) -> Option<f64> {
    let n = x.len().min(y.len());
    if n == 0 || at < x[0] || at > x[n - 1] {
        return None;
    }
    let i = x[..n].partition_point(|&v| v <= at);
    if i == 0 {
        return Some(y[0]);
    }
    if i >= n {
        return Some(y[n - 1]);
    }
    let (x0, x1) = (x[i - 1], x[i]);
    let w = if x1 > x0 { (at - x0) / (x1 - x0) } else { 0.0 };
    Some(y[i - 1] + w * (y[i] - y[i - 1]))
}

/// Centred moving average over `2 h + 1` samples (shorter at the ends).
pub fn moving_average(y: &[f64], h: usize) -> Vec<f64> {
    let n = y.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for &v in y {
        prefix.push(prefix.last().unwrap() + if v.is_finite() { v } else { 0.0 });
    }
    (0..n)
        .map(|i| {
            let a = i.saturating_sub(h);
            let b = (i + h + 1).min(n);
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn sine(fs: f64, f: f64, amp: f64, phi: f64, secs: f64) -> (Vec<f64>, Vec<f64>) {
        let n = (fs * secs) as usize;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
        let s = t.iter().map(|&t| amp * (2.0 * PI * f * t + phi).sin()).collect();
        (t, s)
    }

    #[test]
    fn decimation_keeps_spike_and_bounds_size() {
        let x: Vec<f64> = (0..100_000).map(|i| i as f64).collect();
        let mut y = vec![0.0; 100_000];
        y[54_321] = 7.0;
        y[12_345] = -3.0;
        let d = decimate_minmax(&x, &y, 500);
        assert!(d.len() <= 1000);
        assert!(d.contains(&(54_321.0, 7.0)));
        assert!(d.contains(&(12_345.0, -3.0)));
        // In index order.
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    use proptest::strategy::Strategy as _;

    proptest::proptest! {
        /// Against the definition, bucket by bucket: the finite samples' first least and first
        /// largest `y` (ties and missing values drawn often, from a few levels).
        #[test]
        fn decimation_keeps_each_buckets_first_extremes(
            ys in proptest::collection::vec(proptest::prop_oneof![
                (0u8..4).prop_map(f64::from),
                proptest::strategy::Just(f64::NAN),
                -1e3f64..1e3,
            ], 0..400),
            buckets in 1usize..60,
        ) {
            let x: Vec<f64> = (0..ys.len()).map(|i| if i % 37 == 5 { f64::INFINITY } else { i as f64 }).collect();
            let got = decimate_minmax(&x, &ys, buckets);
            let n = ys.len();
            let mut want = Vec::new();
            if n <= 2 * buckets {
                want.extend((0..n).filter(|&i| x[i].is_finite() && ys[i].is_finite()).map(|i| (x[i], ys[i])));
            } else {
                for b in 0..buckets {
                    let ok: Vec<usize> =
                        (b * n / buckets..(b + 1) * n / buckets).filter(|&i| x[i].is_finite() && ys[i].is_finite()).collect();
                    let Some(&first) = ok.first() else { continue };
                    let lo = ok.iter().copied().fold(first, |m, i| if ys[i] < ys[m] { i } else { m });
                    let hi = ok.iter().copied().fold(first, |m, i| if ys[i] > ys[m] { i } else { m });
                    let mut picked = vec![lo.min(hi), lo.max(hi)];
                    picked.dedup();
                    want.extend(picked.into_iter().map(|i| (x[i], ys[i])));
                }
            }
            // Compared as bits: NaN never enters either.
            let bits = |v: &[(f64, f64)]| v.iter().map(|(a, b)| (a.to_bits(), b.to_bits())).collect::<Vec<_>>();
            proptest::prop_assert_eq!(bits(&got), bits(&want));
        }
    }

    #[test]
    fn energy_of_viscous_damper_is_pi_c_omega_a_squared() {
        // F = c S' + b S'': the inertial part does no work over a cycle, the viscous part
        // dissipates pi c omega A^2 (closed form).
        let (fs, f, a, c, b) = (2048.0, 0.5, 0.008, 1500.0, 400.0);
        let w = 2.0 * PI * f;
        let (t, s) = sine(fs, f, a, 0.3, 10.0);
        let force: Vec<f64> =
            t.iter().map(|&t| c * a * w * (w * t + 0.3).cos() - b * a * w * w * (w * t + 0.3).sin()).collect();
        let e = energy_per_cycle(&s, &force);
        assert_eq!(e.len(), 4, "10 s at 0.5 Hz hold 4 complete cycles between 5 crossings");
        let expected = PI * c * w * a * a;
        for (_, ek) in e {
            assert!((ek - expected).abs() / expected < 1e-3, "{ek} vs {expected}");
        }
    }

    #[test]
    fn phase_is_recovered() {
        let (t, s) = sine(2048.0, 2.0, 0.003, -1.1, 3.0);
        let s: Vec<f64> = s.iter().map(|v| v + 0.001).collect();
        let phi = excitation_phase_rad(&t, &s, 2.0).unwrap();
        assert!((phi - (-1.1)).abs() < 1e-9, "{phi}");
    }

    #[test]
    fn the_phases_of_a_rounded_clock_are_those_of_its_times() {
        // 2048 Hz clocks written to 8 significant digits (as MTS exports write them): a slow take
        // (0.2 Hz, 200 s) and a fast one (10 Hz, 20 s), each with a missing time, then with a
        // gap of 1.5 s. Every sin and cos is `sin_cos` of the time itself to 1e-12 (the rounding
        // of `omega t`, up to 1257 rad here, is 3e-13); without the gap nearly all come from the
        // rotation.
        for (frequency_hz, seconds) in [(0.2, 200.0), (10.0, 20.0)] {
            let omega = 2.0 * std::f64::consts::PI * frequency_hz;
            let n = (seconds * 2048.0) as usize;
            let mut t: Vec<f64> = (0..n).map(|i| 7.0 + i as f64 / 2048.0).collect();
            for v in t.iter_mut() {
                let digits = 10f64.powi(7 - v.abs().log10().floor() as i32);
                *v = (*v * digits).round() / digits;
            }
            t[1234] = f64::NAN;
            let check = |t: &[f64]| {
                let mut phases = UniformPhases::new(t, omega);
                let (mut worst, mut rotated) = (0.0f64, 0usize);
                for (i, &ti) in t.iter().enumerate().filter(|(_, v)| v.is_finite()) {
                    let (s, c) = phases.sin_cos(i, ti);
                    let (s0, c0) = (omega * ti).sin_cos();
                    worst = worst.max((s - s0).abs()).max((c - c0).abs());
                    let off_clock = omega * (ti - (phases.t0 + i as f64 * phases.dt));
                    rotated += usize::from(off_clock.abs() <= 1e-4);
                }
                (worst, rotated as f64 / t.len() as f64)
            };
            let (worst, rotated) = check(&t);
            assert!(worst < 1e-12 && rotated > 0.99, "{frequency_hz} Hz: {worst} {rotated}");
            for v in &mut t[n / 2..] {
                *v += 1.5;
            }
            let (worst, _) = check(&t);
            assert!(worst < 1e-12, "{frequency_hz} Hz with a gap: {worst}");
        }
    }

    #[test]
    fn cycles_ignore_noise_at_crossings() {
        let (_, mut s) = sine(1000.0, 1.0, 1.0, 0.0, 5.5);
        // Chatter of +-0.01 around every sample.
        for (i, v) in s.iter_mut().enumerate() {
            *v += if i % 2 == 0 { 0.01 } else { -0.01 };
        }
        // Crossings at t = 1, 2, 3, 4, 5 s (the start at t = 0 is not armed yet).
        let starts = cycle_starts(&s);
        assert_eq!(starts.len(), 5, "{starts:?}");
        for (k, &i) in starts.iter().enumerate() {
            assert!((i as i64 - 1000 * (k as i64 + 1)).abs() <= 3, "{starts:?}");
        }
    }

    #[test]
    fn velocity_of_sine() {
        let (t, s) = sine(2048.0, 1.0, 0.01, 0.0, 2.0);
        let h = velocity_half_span(&t, 1.0);
        let v = velocity(&t, &s, h);
        let w = 2.0 * PI;
        for i in (100..3900).step_by(97) {
            let exact = 0.01 * w * (w * t[i]).cos();
            assert!((v[i] - exact).abs() < 1e-3 * 0.01 * w, "{i}");
        }
    }

    #[test]
    fn encoder_offset_found() {
        // MTS from 0 to 20 s; encoder log started 3.25 s later on its own clock.
        let g = 721.5;
        let (t, s) = sine(2048.0, 0.2, 0.01, 0.0, 20.0);
        let gs: Vec<f64> = s.iter().map(|v| g * v).collect();
        let te: Vec<f64> = (0..4000).map(|i| i as f64 / 300.0).collect();
        let th: Vec<f64> = te.iter().map(|&x| g * 0.01 * (2.0 * PI * 0.2 * (x + 3.25)).sin() + 5.0).collect();
        let al = align_encoder_offset(&t, &gs, &te, &th).unwrap();
        assert!((al.offset_s - 3.25).abs() < 2.0 / 300.0, "{al:?}");
    }

    #[test]
    fn encoder_offset_unbiased_by_backlash() {
        // The flywheel follows G S through a play of +-delta G (8.3 deg): the offset must still
        // come out right (a plain correlation lands about 5 ms late here).
        let g = 721.5;
        let (t, s) = sine(2048.0, 0.2, 0.01, 0.0, 20.0);
        let gs: Vec<f64> = s.iter().map(|v| g * v).collect();
        let delta = 0.0002;
        let mut y = 0.0f64;
        let te: Vec<f64> = (0..4000).map(|i| i as f64 / 300.0).collect();
        let th: Vec<f64> = te
            .iter()
            .map(|&x| {
                let sx = 0.01 * (2.0 * PI * 0.2 * (x + 2.5)).sin();
                y = y.clamp(sx - delta, sx + delta);
                g * y + 0.7
            })
            .collect();
        let al = align_encoder_offset(&t, &gs, &te, &th).unwrap();
        assert!((al.offset_s - 2.5).abs() < 1e-3, "{al:?}");
    }

    #[test]
    fn interpolation() {
        let x = [0.0, 1.0, 3.0];
        let y = [0.0, 10.0, 30.0];
        assert_eq!(interp(&x, &y, 2.0), Some(20.0));
        assert_eq!(interp(&x, &y, 3.0), Some(30.0));
        assert_eq!(interp(&x, &y, 3.5), None);
    }

    #[test]
    fn the_walking_cursor_interpolates_as_a_fresh_search_does() {
        // Uneven abscissae with repeated values; queries that creep, jump far ahead, repeat,
        // land on samples and on the last one, go back, and fall outside.
        let x: Vec<f64> = (0..5000)
            .scan(0.0, |t, i| {
                *t += if i % 5 == 1 { 0.0 } else { 0.001 + 0.0005 * (i % 3) as f64 };
                Some(*t)
            })
            .collect();
        let y: Vec<f64> = (0..5000).map(|i| (0.01 * i as f64).sin()).collect();
        let mut queries: Vec<f64> = (0..400).map(|k| 0.0003 * k as f64).collect();
        queries.extend((0..60).map(|k| 0.13 + 0.277 * k as f64));
        queries.extend([x[2000], x[2000], x[2001], x[4999], 0.05, 0.05, -1.0, 17.0, x[4999] + 1e-9]);
        let mut cursor = Cursor::new(&x, &y);
        for &q in &queries {
            assert_eq!(cursor.at(q), interp(&x, &y, q), "at {q}");
        }
        // A uniform clock written with rounding (as an export's decimals are), where the rate's
        // index is right or one off: every sample time, times just beside them, mid-points.
        let x: Vec<f64> = (0..3000).map(|i| 12.5 + ((i as f64 / 2048.0) * 1e7).round() / 1e7).collect();
        let y: Vec<f64> = (0..3000).map(|i| (0.003 * i as f64).cos()).collect();
        let mut queries: Vec<f64> = x.iter().step_by(7).flat_map(|&t| [t, t - 1e-12, t + 1e-12]).collect();
        queries.extend(x.windows(2).step_by(11).map(|w| 0.5 * (w[0] + w[1])));
        queries.extend([x[0], x[2999], 12.0, 14.0]);
        let mut cursor = Cursor::new(&x, &y);
        for &q in &queries {
            assert_eq!(cursor.at(q), interp(&x, &y, q), "at {q}");
        }
    }
}
