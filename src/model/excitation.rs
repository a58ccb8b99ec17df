//! Displacement commands of the MTS function generator: sine and triangle waves of given
//! amplitude, frequency and number of cycles, starting from rest at a given time.

use serde::{Deserialize, Serialize};

use crate::runname::Wave;

/// One excitation: `cycles` periods of a zero-mean wave starting (at phase 0, going up) at
/// `start_s`; the command is 0 before the start and after the last cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Excitation {
    pub wave: Wave,
    pub amplitude_m: f64,
    pub frequency_hz: f64,
    pub cycles: u32,
    pub start_s: f64,
}

impl Excitation {
    /// Time of the end of the last cycle, s.
    pub fn end_s(&self) -> f64 {
        self.start_s + self.cycles as f64 / self.frequency_hz
    }

    /// The commanded displacement at time `t`, m.
    pub fn command_m(&self, t: f64) -> f64 {
        if t <= self.start_s || t >= self.end_s() {
            return 0.0;
        }
        let phase = (self.frequency_hz * (t - self.start_s)).fract();
        self.amplitude_m * wave_shape(self.wave, phase)
    }

    /// The commanded velocity at time `t` (0 outside the excitation), m/s.
    pub fn command_velocity_m_per_s(&self, t: f64) -> f64 {
        if t <= self.start_s || t >= self.end_s() {
            return 0.0;
        }
        let phase = (self.frequency_hz * (t - self.start_s)).fract();
        let a = self.amplitude_m;
        let f = self.frequency_hz;
        match self.wave {
            Wave::Sin => a * 2.0 * std::f64::consts::PI * f * (2.0 * std::f64::consts::PI * phase).cos(),
            Wave::Tri => {
                if (0.25..0.75).contains(&phase) {
                    -4.0 * a * f
                } else {
                    4.0 * a * f
                }
            }
        }
    }

    /// Peak commanded velocity, m/s (`A w` for a sine, `4 A f` for a triangle).
    pub fn peak_velocity_m_per_s(&self) -> f64 {
        match self.wave {
            Wave::Sin => self.amplitude_m * 2.0 * std::f64::consts::PI * self.frequency_hz,
            Wave::Tri => 4.0 * self.amplitude_m * self.frequency_hz,
        }
    }

    /// The command at `n` samples `i * dt_s`.
    pub fn sample(&self, dt_s: f64, n: usize) -> Vec<f64> {
        (0..n).map(|i| self.command_m(i as f64 * dt_s)).collect()
    }
}

/// Unit wave at `phase` in [0, 1): `sin(2 pi phase)` or the triangle 0 -> 1 -> -1 -> 0.
pub fn wave_shape(wave: Wave, phase: f64) -> f64 {
    match wave {
        Wave::Sin => (2.0 * std::f64::consts::PI * phase).sin(),
        Wave::Tri => {
            if phase < 0.25 {
                4.0 * phase
            } else if phase < 0.75 {
                2.0 - 4.0 * phase
            } else {
                4.0 * phase - 4.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_limits() {
        let e = Excitation { wave: Wave::Tri, amplitude_m: 0.01, frequency_hz: 0.5, cycles: 2, start_s: 1.0 };
        assert_eq!(e.end_s(), 5.0);
        assert_eq!(e.command_m(0.5), 0.0);
        assert!((e.command_m(1.5) - 0.01).abs() < 1e-15); // quarter period: peak
        assert!((e.command_m(2.5) + 0.01).abs() < 1e-15); // three quarters: valley
        assert!(e.command_m(3.0).abs() < 1e-15);
        assert_eq!(e.command_m(5.5), 0.0);
        assert!((e.peak_velocity_m_per_s() - 0.02).abs() < 1e-15);
        assert!((e.command_velocity_m_per_s(2.0) + 0.02).abs() < 1e-15);
        let s = Excitation { wave: Wave::Sin, ..e };
        assert!((s.command_m(1.5) - 0.01).abs() < 1e-15);
        assert!((s.peak_velocity_m_per_s() - 0.01 * std::f64::consts::PI).abs() < 1e-15);
    }
}
