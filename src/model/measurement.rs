//! What the instruments make of the bench's motion: load-cell noise, 50 Hz mains hum and offset,
//! displacement noise, and the flywheel encoder (300 Hz, 1024 counts/rev, its own clock).
//!
//! Defaults (the thesis gives none of these; chosen as typical of an MTS 810 with a 25 kN load
//! cell and of an NI DAQ on a PC): force noise 1.5 N r.m.s., mains hum 1.0 N amplitude, load-cell
//! offset drawn per take within +-15 N, displacement noise 1 um r.m.s.; encoder clock error within
//! +-50 ppm ("tens of ppm", a PC crystal), encoder log started 0.5-4 s before the MTS acquisition
//! (thesis Figure 4.15 note: the two start at different times) and stopped 1-4 s after it.

use serde::{Deserialize, Serialize};

/// Noise and offsets of the MTS channels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasurementParams {
    /// White force noise, N r.m.s.
    pub force_noise_n: f64,
    /// Amplitude of the mains hum on the force channel, N.
    pub mains_hum_n: f64,
    /// Mains frequency, Hz.
    pub mains_frequency_hz: f64,
    /// Load-cell offset of a take is `F0 + U(-spread, spread)` (`F0` from the device), N.
    pub load_cell_offset_spread_n: f64,
    /// White displacement noise, m r.m.s.
    pub displacement_noise_m: f64,
}

impl Default for MeasurementParams {
    fn default() -> Self {
        MeasurementParams {
            force_noise_n: 1.5,
            mains_hum_n: 1.0,
            mains_frequency_hz: 50.0,
            load_cell_offset_spread_n: 15.0,
            displacement_noise_m: 1.0e-6,
        }
    }
}

/// The encoder log's clock and span relative to the MTS acquisition.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderClockParams {
    /// Largest clock-rate error of the DAQ against the MTS clock, ppm (drawn uniformly in +-).
    pub rate_error_ppm_max: f64,
    /// The log starts this long before the MTS acquisition, s (drawn uniformly in the range;
    /// negative values mean after).
    pub lead_s: [f64; 2],
    /// The log goes on this long after the MTS acquisition ends, s (uniform in the range).
    pub tail_s: [f64; 2],
}

impl Default for EncoderClockParams {
    fn default() -> Self {
        EncoderClockParams { rate_error_ppm_max: 50.0, lead_s: [0.5, 4.0], tail_s: [1.0, 4.0] }
    }
}

/// A small, fast, well-tested generator (xoshiro256**, Blackman & Vigna 2018), seeded through
/// SplitMix64: the same seed gives the same stream on every platform.
#[derive(Debug, Clone)]
pub struct NoiseRng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl NoiseRng {
    pub fn new(seed: u64) -> NoiseRng {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        NoiseRng { s: [next(), next(), next(), next()], spare: None }
    }

    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Marsaglia's polar method).
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let (u, v, q) = self.polar_point();
        let m = (-2.0 * q.ln() / q).sqrt();
        self.spare = Some(v * m);
        u * m
    }

    /// The stream advanced past `n` draws of [`NoiseRng::normal`], to the state they would leave,
    /// without the logarithm and root of the pairs none of whose values is kept.
    pub fn skip_normals(&mut self, mut n: usize) {
        if n > 0 && self.spare.take().is_some() {
            n -= 1;
        }
        for _ in 0..n / 2 {
            self.polar_point();
        }
        if n % 2 == 1 {
            self.normal();
        }
    }

    /// The polar method's point: uniform in the unit disc (not its centre), and its squared radius.
    fn polar_point(&mut self) -> (f64, f64, f64) {
        loop {
            let u = 2.0 * self.uniform() - 1.0;
            let v = 2.0 * self.uniform() - 1.0;
            let q = u * u + v * v;
            if q > 0.0 && q < 1.0 {
                return (u, v, q);
            }
        }
    }
}

/// The drawn quantities of one take's MTS channels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForceChannel {
    /// Load-cell offset `F0`, N.
    pub offset_n: f64,
    /// Phase of the mains hum at t = 0, rad.
    pub hum_phase_rad: f64,
}

impl MeasurementParams {
    /// Add mains hum and white noise to the device force (which already holds the offset `F0`).
    pub fn measure_force(&self, force_n: &[f64], dt_s: f64, hum_phase_rad: f64, rng: &mut NoiseRng) -> Vec<f64> {
        let w = 2.0 * std::f64::consts::PI * self.mains_frequency_hz;
        force_n
            .iter()
            .enumerate()
            .map(|(i, f)| {
                f + self.mains_hum_n * (w * i as f64 * dt_s + hum_phase_rad).sin() + self.force_noise_n * rng.normal()
            })
            .collect()
    }

    /// Add white noise to the actuator displacement.
    pub fn measure_displacement(&self, displacement_m: &[f64], rng: &mut NoiseRng) -> Vec<f64> {
        displacement_m.iter().map(|s| s + self.displacement_noise_m * rng.normal()).collect()
    }
}

/// How one encoder log relates to the MTS clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EncoderClock {
    /// MTS time of the encoder's first sample, s (negative: the log started first).
    pub offset_s: f64,
    /// Rate error of the DAQ clock, ppm: DAQ elapsed time = (1 + ppm 1e-6) x MTS elapsed time,
    /// so `t_mts = offset_s + t_daq / (1 + rate_error_ppm * 1e-6)`.
    pub rate_error_ppm: f64,
    /// Nominal DAQ sample interval, s.
    pub delta_x_s: f64,
    pub samples: usize,
}

impl EncoderClock {
    /// MTS time of encoder sample `k`.
    pub fn mts_time_s(&self, k: usize) -> f64 {
        self.offset_s + k as f64 * self.delta_x_s / (1.0 + self.rate_error_ppm * 1e-6)
    }
}

/// Encoder counts of the flywheel `y` (m of terminal displacement, sampled at `dt_s` on the MTS
/// clock from t = 0) at the encoder's samples: `theta = G y`, quantised to `counts_per_rev`,
/// counting from 0 at the log's first sample with a random angular zero `zero_frac` (in counts,
/// [0, 1)). Before and after the MTS record the flywheel is at rest at its first / last position.
pub fn encoder_counts(
    flywheel_m: &[f64],
    dt_s: f64,
    transmission_rad_per_m: f64,
    counts_per_rev: f64,
    clock: &EncoderClock,
    zero_frac: f64,
) -> Vec<i64> {
    let per_m = transmission_rad_per_m * counts_per_rev / (2.0 * std::f64::consts::PI);
    let first = (sample_at(flywheel_m, dt_s, clock.mts_time_s(0)) * per_m + zero_frac).floor();
    (0..clock.samples)
        .map(|k| {
            let y = sample_at(flywheel_m, dt_s, clock.mts_time_s(k));
            ((y * per_m + zero_frac).floor() - first) as i64
        })
        .collect()
}

/// `x` at time `t` by the Catmull-Rom cubic through the samples, held constant outside.
pub fn sample_at(x: &[f64], dt_s: f64, t: f64) -> f64 {
    let n = x.len();
    if n == 0 {
        return 0.0;
    }
    let u = t / dt_s;
    if u <= 0.0 {
        return x[0];
    }
    if u >= (n - 1) as f64 {
        return x[n - 1];
    }
    let i = u.floor() as usize;
    crate::model::bench::catmull_rom(x, i, u - i as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_is_reproducible_and_normal() {
        let mut a = NoiseRng::new(42);
        let mut b = NoiseRng::new(42);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        let mut r = NoiseRng::new(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // standard errors: mean 1/sqrt(n) = 0.0022, variance sqrt(2/n) = 0.0032
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.015, "{mean} {var}");
    }

    #[test]
    fn skipping_normals_leaves_the_stream_where_drawing_them_does() {
        // From a fresh stream and from one holding a spare (after an odd number of draws), each
        // count of skipped draws: the draws after it are those after drawing as many.
        for before in [0, 1, 2, 5] {
            for n in 0..9 {
                let (mut drawn, mut skipped) = (NoiseRng::new(11), NoiseRng::new(11));
                for _ in 0..before {
                    assert_eq!(drawn.normal().to_bits(), skipped.normal().to_bits());
                }
                for _ in 0..n {
                    drawn.normal();
                }
                skipped.skip_normals(n);
                let after = |r: &mut NoiseRng| (0..5).map(|_| r.normal().to_bits()).collect::<Vec<_>>();
                assert_eq!(after(&mut drawn), after(&mut skipped), "{before} drawn, {n} skipped");
            }
        }
    }

    #[test]
    fn encoder_quantises_and_follows_the_clock() {
        // flywheel moving at a constant 1 mm/s for 10 s: G * 1e-3 rad/s = 114.8 counts/s
        let dt = 1.0 / 2048.0;
        let y: Vec<f64> = (0..20481).map(|i| 1e-3 * i as f64 * dt).collect();
        let g = 721.5;
        let clock = EncoderClock { offset_s: 2.0, rate_error_ppm: 0.0, delta_x_s: 1.0 / 300.0, samples: 600 };
        let c = encoder_counts(&y, dt, g, 1024.0, &clock, 0.0);
        assert_eq!(c[0], 0);
        let per_s = g * 1e-3 * 1024.0 / (2.0 * std::f64::consts::PI);
        // after 599 samples (1.99667 s) the count is floor(per_s * t) within one count
        let expect = per_s * 599.0 / 300.0;
        assert!((c[599] as f64 - expect).abs() <= 1.0, "{} vs {expect}", c[599]);
        assert!(c.windows(2).all(|w| w[1] >= w[0]));
        // a fast DAQ clock (+1e4 ppm, exaggerated) makes the same sample index earlier in MTS time
        let fast = EncoderClock { rate_error_ppm: 1e4, ..clock };
        assert!((fast.mts_time_s(300) - (2.0 + 1.0 / 1.01)).abs() < 1e-12);
    }
}
