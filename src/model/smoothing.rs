//! Zero-phase low-pass of a measured displacement before it drives the model: with a stiff
//! series spring the model turns displacement noise into force (`k_e` or `b w^2` times it).

use rustfft::{FftPlanner, num_complex::Complex64};

/// Cut-off used to drive the model with a measured take of fundamental `frequency_hz`: twenty
/// harmonics (enough for the corners of a triangle wave), at least 10 Hz, at most 200 Hz.
pub fn drive_cutoff_hz(frequency_hz: f64) -> f64 {
    (20.0 * frequency_hz).clamp(10.0, 200.0)
}

/// `x` low-passed at `cutoff_hz` without phase shift: the straight line through the end points is
/// removed (so the periodic extension has no jump), the spectrum above the cut-off is removed
/// with a raised-cosine taper over the last 20 % of the pass band, and the line is added back.
pub fn lowpass(x: &[f64], dt_s: f64, cutoff_hz: f64) -> Vec<f64> {
    let n = x.len();
    if n < 4 || dt_s.is_nan() || dt_s <= 0.0 || cutoff_hz.is_nan() || cutoff_hz <= 0.0 {
        return x.to_vec();
    }
    let (a, b) = (x[0], x[n - 1]);
    let line = |i: usize| a + (b - a) * i as f64 / (n - 1) as f64;
    let mut buf: Vec<Complex64> = (0..n).map(|i| Complex64::new(x[i] - line(i), 0.0)).collect();
    let mut planner = FftPlanner::new();
    planner.plan_fft_forward(n).process(&mut buf);
    let df = 1.0 / (n as f64 * dt_s);
    let taper_from = 0.8 * cutoff_hz;
    for (j, v) in buf.iter_mut().enumerate() {
        let f = j.min(n - j) as f64 * df;
        let gain = if f <= taper_from {
            1.0
        } else if f >= cutoff_hz {
            0.0
        } else {
            0.5 * (1.0 + (std::f64::consts::PI * (f - taper_from) / (cutoff_hz - taper_from)).cos())
        };
        *v *= gain;
    }
    planner.plan_fft_inverse(n).process(&mut buf);
    buf.iter().enumerate().map(|(i, v)| v.re / n as f64 + line(i)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_the_wave_and_removes_high_frequencies() {
        // 1 Hz sine plus a 300 Hz ripple, 3.3 cycles (not periodic in the window): the sine comes
        // back to 1e-3 of its amplitude away from the ends, the ripple is gone.
        let dt = 1.0 / 2048.0;
        let n = (3.3 * 2048.0) as usize;
        let w = 2.0 * std::f64::consts::PI;
        let x: Vec<f64> = (0..n).map(|i| (w * i as f64 * dt).sin() + 0.1 * (300.0 * w * i as f64 * dt).sin()).collect();
        let y = lowpass(&x, dt, 20.0);
        for (i, yi) in y.iter().enumerate().take(n - n / 10).skip(n / 10) {
            let clean = (w * i as f64 * dt).sin();
            assert!((yi - clean).abs() < 1e-3, "sample {i}: {yi} vs {clean}");
        }
    }
}
