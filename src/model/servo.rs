//! The MTS 810 servo in displacement control: the actuator follows the command through a
//! second-order closed loop of finite bandwidth, with its velocity limited by the servo-valve flow.
//!
//! ```text
//! S'' = w_s^2 (r - S) - 2 zeta w_s S',   |S'| <= v_max
//! ```
//!
//! The defaults reproduce the thesis's boundary (section 4.3.2: "the MTS 810 machine cannot handle
//! any frequencies that are above 3 Hz if the amplitude is 15 mm"; 4.3.3: below 5 Hz "the actual
//! displacement is equal to the ideal input"): the velocity limit `v_max = 0.30 m/s` is the peak
//! velocity of a 15 mm sine at 3.2 Hz (`A w = 0.015 * 2 pi * 3.18`), so of the Table 4.1 / 4.5 grid
//! the 5 and 10 Hz cases at 10 and 15 mm, 10 Hz at 8 mm and (marginally, `A w = 0.314`) 10 Hz at 5 mm
//! are velocity-limited; the loop bandwidth `w_s = 2 pi 25 Hz`, `zeta = 0.7` keeps the linear
//! amplitude error below 0.1 % up to 5 Hz and at 1 % at 10 Hz, with a phase lag of 3.2 degrees at 1 Hz.

use serde::{Deserialize, Serialize};

/// Closed-loop dynamics of the actuator in displacement control.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoParams {
    /// Natural frequency of the closed displacement loop, Hz.
    pub natural_frequency_hz: f64,
    /// Damping ratio of the closed loop.
    pub damping_ratio: f64,
    /// Largest actuator speed the servo valve can deliver, m/s.
    pub velocity_limit_m_per_s: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        ServoParams { natural_frequency_hz: 25.0, damping_ratio: 0.7, velocity_limit_m_per_s: 0.30 }
    }
}

/// Substeps of the servo integration per input sample.
const SUBSTEPS: usize = 4;

impl ServoParams {
    /// Linear (unsaturated) amplitude ratio `|S / r|` at frequency `f_hz`.
    pub fn amplitude_ratio(&self, f_hz: f64) -> f64 {
        let r = f_hz / self.natural_frequency_hz;
        1.0 / ((1.0 - r * r).powi(2) + (2.0 * self.damping_ratio * r).powi(2)).sqrt()
    }

    /// Whether a command of peak velocity `v_peak` saturates the servo valve.
    pub fn is_velocity_limited(&self, v_peak_m_per_s: f64) -> bool {
        v_peak_m_per_s > self.velocity_limit_m_per_s
    }

    /// Actuator displacement for a command sampled at `dt_s`, from rest at `command[0]`.
    ///
    /// Trapezoidal rule (second order, A-stable) on `(S, S')` with the command linear between
    /// samples, `SUBSTEPS` substeps per sample (`w_s h = 0.02` at 2048 Hz); when the velocity
    /// would exceed the limit it is clipped and the position step recomputed with the clipped
    /// velocity, so `|S'| <= v_max` holds exactly.
    pub fn track(&self, command: &[f64], dt_s: f64) -> Vec<f64> {
        let n = command.len();
        let mut out = Vec::with_capacity(n);
        if n == 0 {
            return out;
        }
        let w = 2.0 * std::f64::consts::PI * self.natural_frequency_hz.max(1e-9);
        let z = self.damping_ratio.max(0.0);
        let vmax = if self.velocity_limit_m_per_s > 0.0 { self.velocity_limit_m_per_s } else { f64::INFINITY };
        let h = dt_s / SUBSTEPS as f64;
        // z' = A z + B r with A = [[0, 1], [-w^2, -2 z w]], B = [0, w^2]
        let (a21, a22) = (-w * w, -2.0 * z * w);
        // (I - h A / 2)^-1
        let (m11, m12, m21, m22) = (1.0, -0.5 * h, -0.5 * h * a21, 1.0 - 0.5 * h * a22);
        let det = m11 * m22 - m12 * m21;
        let mut s = command[0];
        let mut v = 0.0;
        out.push(s);
        for i in 1..n {
            let (r0, r1) = (command[i - 1], command[i]);
            for j in 0..SUBSTEPS {
                let ra = r0 + (r1 - r0) * j as f64 / SUBSTEPS as f64;
                let rb = r0 + (r1 - r0) * (j + 1) as f64 / SUBSTEPS as f64;
                // right-hand side (I + h A / 2) z + h B (ra + rb) / 2
                let q1 = s + 0.5 * h * v;
                let q2 = 0.5 * h * a21 * s + (1.0 + 0.5 * h * a22) * v + 0.5 * h * w * w * (ra + rb);
                let s1 = (m22 * q1 - m12 * q2) / det;
                let mut v1 = (-m21 * q1 + m11 * q2) / det;
                if v1.abs() > vmax {
                    v1 = vmax.copysign(v1);
                    s += 0.5 * h * (v + v1);
                } else {
                    s = s1;
                }
                v = v1;
            }
            out.push(s);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(a: f64, f: f64, dt: f64, n: usize) -> Vec<f64> {
        (0..n).map(|i| a * (2.0 * std::f64::consts::PI * f * i as f64 * dt).sin()).collect()
    }

    #[test]
    fn linear_response_matches_second_order_closed_form() {
        let servo = ServoParams { velocity_limit_m_per_s: 0.0, ..ServoParams::default() };
        let dt = 1.0 / 2048.0;
        for f in [1.0, 5.0, 10.0, 20.0] {
            let n = (2048.0 * (2.0 + 20.0 / f)) as usize;
            let out = servo.track(&sine(0.01, f, dt, n), dt);
            let tail = &out[n - (2048.0 * 4.0 / f.min(4.0)) as usize..];
            let amp = tail.iter().cloned().fold(f64::MIN, f64::max);
            let expect = 0.01 * servo.amplitude_ratio(f);
            assert!((amp / expect - 1.0).abs() < 2e-3, "f {f}: {amp} vs {expect}");
        }
    }

    #[test]
    fn velocity_never_exceeds_the_limit() {
        let servo = ServoParams::default();
        let dt = 1.0 / 2048.0;
        let out = servo.track(&sine(0.015, 10.0, dt, 4096), dt);
        let vmax = out.windows(2).map(|w| ((w[1] - w[0]) / dt).abs()).fold(0.0, f64::max);
        assert!(vmax <= servo.velocity_limit_m_per_s * (1.0 + 1e-9), "{vmax}");
    }
}
