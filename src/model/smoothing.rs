//! Zero-phase low-pass of a measured displacement before it drives the model: with a stiff
//! series spring the model turns displacement noise into force (`k_e` or `b w^2` times it).

use crate::fit::spectral::{forward_half, inverse_half};

/// Cut-off used to drive the model with a measured take of fundamental `frequency_hz`: twenty
/// harmonics (enough for the corners of a triangle wave), at least 10 Hz, at most 200 Hz.
pub fn drive_cutoff_hz(frequency_hz: f64) -> f64 {
    (20.0 * frequency_hz).clamp(10.0, 200.0)
}

/// `x` low-passed at `cutoff_hz` without phase shift: the straight line through the end points is
/// removed (so the periodic extension has no jump), the spectrum above the cut-off is removed
/// with a raised-cosine taper over the last 20 % of the pass band, and the line is added back.
///
/// The series less its line is zero at both ends, so it is padded with zeros to a length whose
/// only factors are 2, 3 and 5 (at most a few per cent longer): the transforms of a campaign's
/// takes then share a few cached plans (`fit::spectral`) instead of planning an odd length each
/// (whose twiddle factors were a tenth of a campaign report's CPU).
pub fn lowpass(x: &[f64], dt_s: f64, cutoff_hz: f64) -> Vec<f64> {
    let n = x.len();
    if n < 4 || dt_s.is_nan() || dt_s <= 0.0 || cutoff_hz.is_nan() || cutoff_hz <= 0.0 {
        return x.to_vec();
    }
    let (a, b) = (x[0], x[n - 1]);
    let line = |i: usize| a + (b - a) * i as f64 / (n - 1) as f64;
    let m = smooth_length(n);
    let mut detrended: Vec<f64> = (0..n).map(|i| x[i] - line(i)).collect();
    detrended.resize(m, 0.0);
    let mut half = forward_half(&detrended);
    let df = 1.0 / (m as f64 * dt_s);
    let taper_from = 0.8 * cutoff_hz;
    for (j, v) in half.iter_mut().enumerate() {
        let f = j as f64 * df;
        let gain = if f <= taper_from {
            1.0
        } else if f >= cutoff_hz {
            0.0
        } else {
            0.5 * (1.0 + (std::f64::consts::PI * (f - taper_from) / (cutoff_hz - taper_from)).cos())
        };
        *v *= gain;
    }
    let filtered = inverse_half(half, m);
    filtered[..n].iter().enumerate().map(|(i, v)| v + line(i)).collect()
}

/// The least length at or above `n` whose only prime factors are 2, 3 and 5.
fn smooth_length(n: usize) -> usize {
    let smooth = |mut m: usize| {
        for p in [2, 3, 5] {
            while m.is_multiple_of(p) {
                m /= p;
            }
        }
        m == 1
    };
    (n.max(1)..).find(|&m| smooth(m)).expect("a 5-smooth length")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_lengths_are_the_next_with_factors_2_3_5() {
        // 7 -> 8, 11 -> 12, 13 -> 15, 49 -> 50, 2048 stays, 83457 -> 84375 = 3^3 5^5 (none between).
        for (n, m) in [(1, 1), (7, 8), (11, 12), (13, 15), (49, 50), (2048, 2048), (83_457, 84_375)] {
            assert_eq!(smooth_length(n), m, "{n}");
        }
    }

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
