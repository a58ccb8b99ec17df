//! Encoder takes: align the flywheel-angle log (DAQ clock) with the MTS file (time offset and
//! clock-rate difference), then measure the backlash as the dead band of `x_n - theta / G` (model.md).
//!
//! # Plateaus, not a play operator
//!
//! While the coupling is engaged the flywheel moves with the motor side on one face of the gap:
//! `theta = theta0 + gG (x_n - s delta)` with the face `s = +-1` and `x_n = S - (F - F0) / k_e`
//! (`g` absorbs the encoder direction and a ratio that differs from the nominal `G`). The gap
//! signal `x_n - (theta - theta0) / gG` therefore sits on one of two plateaus `2 delta` apart, and
//! the model of an engaged sample is exact. *When* the faces swap depends on the shaft: where
//! its bearing friction beats its inertial force (`f_w > b |x_n''|`, the slow takes) the shaft
//! stops when the motor reverses and waits for the far face (the play operator); where it does
//! not (the bare shaft from ~2 Hz at 8-10 mm, all takes at 5-10 Hz) the shaft runs ahead while
//! the motor decelerates and crosses the gap *before* the reversal. A play operator fitted to
//! the second kind switches a quarter period late; least squares then answered with a dead band
//! near 0 and a tiny standard error. Here the switching is not modelled at all: samples are
//! classified as engaged on a face or crossing the gap, and only engaged samples enter the fit.
//!
//! # Steps
//!
//! 1. Coarse: clock ratio from the drive frequency seen on the two clocks, offset from a
//!    cross-correlation of the whole records on a 200 Hz grid (one FFT).
//! 2. Classification: Gauss-Newton in `(theta0, gG, gG delta, tau, r)` with the face
//!    labels held, then every sample re-labelled to the nearer plateau (or "in the gap" when
//!    farther than `tol` from both), until the labels settle. The faces swap at some drive phase
//!    after the velocity peak, unknown (0-50 deg when the shaft coasts, 90-110 deg for the play
//!    operator): nine candidate phases are tried for two rounds on every 4th sample, and the one
//!    with the least truncated loss is refined on all samples.
//! 3. Final fit of the same model on the central two thirds of every engaged run (away from
//!    separation and impact, where a sample within a count of a plateau may already be in the
//!    gap), with the analytic Jacobian (checked against finite differences in the tests).
//!    The compliance is held at the series-stiffness estimate. It cannot come from the angle:
//!    where the faces swap at the reversals the friction force switches with the face and the rest
//!    of `F` (viscous, inertial) is collinear with the clock offset and the angle scale, so `1/k_e`
//!    trades against the band itself; fitted anyway (also with the force at `t +- h` as an
//!    instrument against the force noise) it gave bands off by up to 230 % with small errors on
//!    the campaign's slow takes. Without a stiffness the band is left undetermined: even where the
//!    shaft coasts it moves by ~30 um per 100 % of compliance.
//!
//! # Standard error, honest by construction
//!
//! The drive frequencies divide the 300 Hz log rate and the DAQ clock is only tens of ppm off,
//! so every cycle is sampled at the same drive phases and the flywheel, periodic, is read at the
//! same angles: the quantisation error of a sample recurs, identical, in every cycle. (Treating
//! the samples as independent, as the autocorrelation time of the residual series did, gave
//! intervals that covered the truth on 2 of 32 takes.) The samples are therefore grouped by
//! drive-phase bin (one encoder step wide) and the covariance is the delete-one-bin jackknife of
//! the linearised fit (`-(N - N_c)^-1 u_c` per bin): a cluster-robust estimate that allows for
//! any correlation within a bin and, unlike the plain cluster sandwich, for the leverage of a
//! bin when a fast take offers only ~30 phases for five parameters; Student-t on
//! (bins - parameters) degrees of freedom, reported as the normal equivalent (so `+-1.96 se` is
//! the t interval). Independently, the dead band is measured per engaged run and the scatter of
//! the run levels (t on runs - 2) catches what differs from run to run (transients, a mislabelled
//! sample, a slipped count); the larger of the two is kept. The compliance prior's error is
//! propagated through the sensitivity of the band to `1/k_e` (about `2 f / k_e` where the
//! friction switches with the face, more where the faces hold different parts of the stroke).
//!
//! # Cost
//!
//! Each pass evaluates two Catmull-Rom cubics per encoder sample and solves a 6x6 normal
//! system: ~60 passes, most of them on a quarter of the samples, instead of a Levenberg-Marquardt
//! with a finite-difference Jacobian on the play operator (three starts, pivoted QR of a
//! 12000 x 6 matrix per iteration). On the thesis campaign (41 encoder takes, release, 2 cores)
//! the stage went from 52 % of `fit --rigid-only` (~18 s CPU) to ~0.8 s.

use nalgebra::{DMatrix, DVector};

use super::preprocess::{find_cycles, uniform_dt};
use super::spectral::{forward_half, inverse_half};
use super::uncertainty::{Estimate, Z95};
use super::{FitError, FitOptions};
use crate::model::bench::catmull_rom;
use crate::rig::RigConstants;
use crate::store::{EncoderSeries, TakeSeries};
use rustfft::num_complex::Complex64;

use std::f64::consts::PI;

/// Result of the encoder analysis of one take.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderFit {
    /// MTS time of the encoder log's mid time, minus that mid time: `t_m = t_d + offset` at mid log.
    pub offset_s: f64,
    /// Clock-rate difference `r - 1` in parts per million (`t_m = tau + r (t_d - t_mid)`).
    pub rate_ppm: f64,
    /// Full dead band `2 delta`, m of terminal displacement. The standard error is infinite
    /// when the take cannot tell (no two plateaus, too few runs, compliance unknown where it matters).
    pub backlash_band: Estimate,
    /// Angle scale relative to `G` (sign = encoder direction).
    pub angle_scale: f64,
    /// Series compliance used (the prior's, or fitted from the angle when there is none), m/N.
    pub compliance_m_per_n: f64,
    /// Mid time of the analysed encoder samples on the DAQ clock, s.
    pub mid_log_s: f64,
    /// Standard error of the rate, ppm.
    pub rate_se_ppm: f64,
    /// Engaged runs (one face each) in the final fit.
    pub runs: usize,
    /// Drive phase of the gap crossings after the velocity peak (`S = A sin phi`), deg: ~90-110
    /// where the shaft waits for the motor's reversal (play operator), well below 90 where it
    /// coasts across while the motor decelerates.
    pub gap_phase_deg: f64,
    /// Why the band is left undetermined, when it is.
    pub note: Option<String>,
}

/// The MTS channels as smooth functions of MTS time: values by the Catmull-Rom cubic (the
/// interpolant of `model::bench`), slopes by a central difference over `+-h`.
///
/// The slope enters only the Jacobian (the clock parameters' columns). The exact slope of the
/// interpolant carries the differentiated displacement noise (1 um at 2048 Hz is ~1.4 mm/s),
/// 15 % of the velocity of a 3 mm / 0.5 Hz take; in the band-versus-offset direction, which only
/// the variation of the velocity along a stroke separates, that noise swamped the signal and
/// Gauss-Newton crept instead of converging. With `h = period / 64` the noise is ~30 times
/// smaller and the slope is off by `(w h)^2 / 6 = 0.16 %`, which only slows convergence
/// (Gauss-Newton's fixed point, `J^T r = 0`, stays unbiased: the noise is independent of `r`).
struct Mts<'a> {
    s: &'a [f64],
    f: &'a [f64],
    t0: f64,
    dt: f64,
    f0: f64,
    h: f64,
}

impl Mts<'_> {
    /// `(S, S', F - F0, F')` at MTS time `t` (clamped to the record).
    #[inline(always)]
    fn at(&self, t: f64) -> [f64; 4] {
        let (i, a) = position(self.s.len(), self.t0, self.dt, t);
        let s = catmull_rom(self.s, i, a);
        let f = catmull_rom(self.f, i, a);
        let (lo, hi) = (t - self.h, t + self.h);
        let ([s_hi, f_hi], [s_lo, f_lo]) = (self.interp(hi), self.interp(lo));
        let sd = (s_hi - s_lo) / (2.0 * self.h);
        let fd = (f_hi - f_lo) / (2.0 * self.h);
        [s, sd, f - self.f0, fd]
    }

    /// [`interp`] of `S` and `F` at time `t`, the position found once for both (their samples
    /// are the same MTS frame's, as `Mts::at`'s cubic takes them).
    #[inline(always)]
    fn interp(&self, t: f64) -> [f64; 2] {
        let (i, a) = position(self.s.len(), self.t0, self.dt, t);
        [self.s[i] * (1.0 - a) + self.s[i + 1] * a, self.f[i] * (1.0 - a) + self.f[i + 1] * a]
    }
}

/// Where time `t` falls in `n` samples from `t0`, `dt` apart (clamped at the ends): the sample
/// `i` below it (at most `n - 2`) and the fraction `a` of the interval after it.
#[inline(always)]
fn position(n: usize, t0: f64, dt: f64, t: f64) -> (usize, f64) {
    let u = ((t - t0) / dt).clamp(0.0, (n - 1) as f64);
    // `u >= 0`: the cast truncates, which is the floor (without a libm call).
    let i = (u as usize).min(n - 2);
    (i, u - i as f64)
}

/// Linear interpolation of a uniformly sampled series at time `t` (clamped at the ends).
fn interp(x: &[f64], t0: f64, dt: f64, t: f64) -> f64 {
    let (i, a) = position(x.len(), t0, dt, t);
    x[i] * (1.0 - a) + x[i + 1] * a
}

/// The analysed encoder samples.
struct Samples {
    t_d: Vec<f64>,
    theta: Vec<f64>,
    t_mid: f64,
}

/// Clock alignment and compliance: `t_m = tau + r (t_d - t_mid)`, `x_n = S - c (F - F0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Align {
    tau: f64,
    r: f64,
    c: f64,
}

/// `x_n`, `x_n'` and `F - F0` at an encoder sample.
#[derive(Debug, Clone, Copy, Default)]
struct Motor {
    x: f64,
    xd: f64,
    f: f64,
    /// `t_d - t_mid`.
    dtd: f64,
}

impl Samples {
    #[inline(always)]
    fn motor(&self, mts: &Mts, a: &Align, i: usize) -> Motor {
        let dtd = self.t_d[i] - self.t_mid;
        let [s, sd, f, fd] = mts.at(a.tau + a.r * dtd);
        // x_n = S - (F - F0) / k_e, the motor side behind the series spring (thesis eq. 3.17-3.19)
        Motor { x: s - a.c * f, xd: sd - a.c * fd, f, dtd }
    }
}

/// Compliance prior `(value, se)`, m/N, from a series-stiffness estimate.
fn compliance_prior(k: &Estimate) -> Option<(f64, f64)> {
    let c = 1.0 / k.value;
    let se = k.se / (k.value * k.value);
    (c.is_finite() && c > 0.0 && se.is_finite() && se >= 0.0).then_some((c, se))
}

/// The symmetric normal matrix `N` with column equilibration: the scales `d` (`1 / sqrt|N_ii|`),
/// the eigen-decomposition of `D N D` and its largest eigenvalue.
fn equilibrated_eigen(n: &DMatrix<f64>) -> (Vec<f64>, nalgebra::SymmetricEigen<f64, nalgebra::Dyn>, f64) {
    let p = n.nrows();
    let d: Vec<f64> = (0..p).map(|i| 1.0 / n[(i, i)].abs().sqrt().max(1e-300)).collect();
    let ns = DMatrix::from_fn(p, p, |i, j| n[(i, j)] * d[i] * d[j]);
    let eig = ns.symmetric_eigen();
    let lmax = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    (d, eig, lmax)
}

/// Whether an eigenvalue `l` of the equilibrated normal matrix is a direction the data
/// determine: above `1e-10` of the largest, `lmax`.
fn determined(l: f64, lmax: f64) -> bool {
    l > 1e-10 * lmax && l > 0.0
}

/// Solve the symmetric normal equations `N d = g` with column equilibration, dropping the
/// directions the data do not determine (eigenvalues below `1e-10` of the largest): no step
/// along them.
fn solve_normal(n: &DMatrix<f64>, g: &DVector<f64>) -> DVector<f64> {
    let (d, eig, lmax) = equilibrated_eigen(n);
    let p = n.nrows();
    let gs = DVector::from_fn(p, |i, _| g[i] * d[i]);
    let mut step = DVector::zeros(p);
    for (k, &l) in eig.eigenvalues.iter().enumerate() {
        if determined(l, lmax) {
            let v = eig.eigenvectors.column(k);
            step += v * (v.dot(&gs) / l);
        }
    }
    DVector::from_fn(p, |i, _| step[i] * d[i])
}

/// The inverse of the symmetric normal matrix `N`, equilibrated as in [`solve_normal`], with
/// variance `1e300` (i.e. "unknown") along the directions the data do not determine.
fn normal_inverse(n: &DMatrix<f64>) -> DMatrix<f64> {
    let (d, eig, lmax) = equilibrated_eigen(n);
    let p = n.nrows();
    let mut inv = DMatrix::zeros(p, p);
    for (k, &l) in eig.eigenvalues.iter().enumerate() {
        let v = eig.eigenvectors.column(k);
        if determined(l, lmax) {
            inv += v * v.transpose() / l;
        } else {
            inv += v * v.transpose() * 1e300;
        }
    }
    DMatrix::from_fn(p, p, |i, j| inv[(i, j)] * d[i] * d[j])
}

/// Two-sided 95 % quantile of Student's t with `dof` degrees of freedom: exact for 1 and 2,
/// Cornish-Fisher expansion to `1/dof^4` beyond (within 0.12 % at 3, 1e-5 from 8 on).
fn student_t95(dof: usize) -> f64 {
    match dof {
        0 => f64::INFINITY,
        1 => (PI * 0.475).tan(),
        2 => 0.95 * (2.0f64 / (4.0 * 0.975 * 0.025)).sqrt(),
        _ => {
            let z = Z95;
            let v = dof as f64;
            let (z3, z5, z7, z9) = (z.powi(3), z.powi(5), z.powi(7), z.powi(9));
            z + (z3 + z) / (4.0 * v)
                + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * v * v)
                + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * v.powi(3))
                + (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / (92160.0 * v.powi(4))
        }
    }
}

/// Median of absolute values.
fn median_abs(x: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = x.map(f64::abs).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    let m = v.len() / 2;
    *v.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1
}

/// Face labels: +1 (`x_n - y = +delta`), -1, or 0 (crossing the gap / not used).
type Labels = Vec<i8>;

/// The two-plateau model `theta = theta0 + p x_n(t_m) - q s` (`p = gG`, `q = p delta`) and the
/// state of the classification.
#[derive(Debug, Clone)]
struct Classified {
    theta0: f64,
    p: f64,
    q: f64,
    align: Align,
    labels: Labels,
    /// Robust residual scatter of the engaged samples, rad.
    sigma: f64,
    tol: f64,
    engaged: usize,
}

/// Number of model parameters `(theta0, p, q, tau, r, c)`.
const NP: usize = 6;

/// Jacobian row of the model `theta0 + p x_n(t_m) - q s` in `(theta0, p, q, tau, r, c)`. The
/// compliance is held (at the stiffness prior); its column serves the sensitivity of the band.
#[inline(always)]
fn model_row(m: &Motor, p: f64, s: f64) -> [f64; NP] {
    [1.0, m.x, -s, p * m.xd, p * m.xd * m.dtd, -p * m.f]
}

/// Normal equations of one Gauss-Newton pass.
struct Normal {
    n: DMatrix<f64>,
    g: DVector<f64>,
}

struct Problem<'a> {
    mts: Mts<'a>,
    smp: Samples,
    /// One encoder count, rad.
    quantum: f64,
    period_s: f64,
}

impl Problem<'_> {
    /// Normal equations at `st` over the samples `(index, face, motor side at st.align)`.
    fn normal(&self, st: &Classified, used: impl Iterator<Item = (usize, i8, Motor)>) -> Normal {
        // The sums in arrays on the stack, which the compiler keeps in registers (a matrix on
        // the heap is loaded and stored at every sample); the same sums in the same order.
        let mut n = [[0.0f64; NP]; NP];
        let mut g = [0.0f64; NP];
        for (i, s, m) in used {
            let s = s as f64;
            let res = self.smp.theta[i] - (st.theta0 + st.p * m.x - st.q * s);
            let row = model_row(&m, st.p, s);
            for a in 0..NP {
                g[a] += row[a] * res;
                for b in a..NP {
                    n[a][b] += row[a] * row[b];
                }
            }
        }
        let n = DMatrix::from_fn(NP, NP, |a, b| if b >= a { n[a][b] } else { n[b][a] });
        Normal { n, g: DVector::from_column_slice(&g) }
    }

    /// Apply a Gauss-Newton step (the clock parameters limited to a fraction of a period).
    fn step(&self, st: &mut Classified, nm: &Normal) -> DVector<f64> {
        // The compliance is held: a unit diagonal and no gradient leave it.
        let mut n = nm.n.clone();
        let mut g = nm.g.clone();
        for a in 0..NP {
            n[(a, 5)] = 0.0;
            n[(5, a)] = 0.0;
        }
        n[(5, 5)] = 1.0;
        g[5] = 0.0;
        let d = solve_normal(&n, &g);
        st.theta0 += d[0];
        st.p += d[1];
        st.q += d[2];
        st.align.tau += d[3].clamp(-0.05 * self.period_s, 0.05 * self.period_s);
        st.align.r += d[4].clamp(-1e-3, 1e-3);
        d
    }

    /// Start of step 2 from given labels: `theta0` from the labelled samples, no band yet.
    fn start(&self, align: Align, p0: f64, labels: Labels) -> Classified {
        let (mut s0, mut cnt) = (0.0f64, 0.0f64);
        for (i, &l) in labels.iter().enumerate() {
            if l != 0 {
                s0 += self.smp.theta[i] - p0 * self.smp.motor(&self.mts, &align, i).x;
                cnt += 1.0;
            }
        }
        Classified {
            theta0: s0 / cnt.max(1.0),
            p: p0,
            q: 0.0,
            align,
            labels,
            sigma: self.quantum / 12f64.sqrt(),
            tol: f64::INFINITY,
            engaged: 0,
        }
    }

    /// Step 2: alternate Gauss-Newton (labels held) and re-labelling of every `stride`-th sample
    /// until the labels settle or `max_iter` rounds.
    /// `at_start`: the motor side of every sample at `st.align`, where the caller has it.
    fn refine(&self, st: &mut Classified, max_iter: usize, stride: usize, at_start: Option<Vec<Motor>>) {
        let n = self.smp.t_d.len();
        // Whether `motors` are those at `st.align` (the re-labelling's, where the next round's
        // first pass starts: the clock held, the labels changed).
        let mut motors_current = at_start.is_some();
        let mut motors: Vec<Motor> = at_start.unwrap_or_else(|| vec![Motor::default(); n]);
        for _ in 0..max_iter {
            for pass in 0..2 {
                let used = (0..n).step_by(stride).filter(|&i| st.labels[i] != 0);
                let nm = if pass == 0 && motors_current {
                    self.normal(st, used.map(|i| (i, st.labels[i], motors[i])))
                } else {
                    self.normal(st, used.map(|i| (i, st.labels[i], self.smp.motor(&self.mts, &st.align, i))))
                };
                self.step(st, &nm);
            }
            for i in (0..n).step_by(stride) {
                motors[i] = self.smp.motor(&self.mts, &st.align, i);
            }
            motors_current = true;
            let dev = (0..n)
                .step_by(stride)
                .filter(|&i| st.labels[i] != 0)
                .map(|i| self.smp.theta[i] - (st.theta0 + st.p * motors[i].x - st.q * st.labels[i] as f64));
            st.sigma = (1.4826 * median_abs(dev)).max(0.05 * self.quantum);
            st.tol = (4.0 * st.sigma).max(0.75 * self.quantum);
            let mut changed = false;
            let mut engaged = 0;
            for i in (0..n).step_by(stride) {
                let lab = self.nearest_face(st, &motors[i], i);
                engaged += (lab != 0) as usize;
                if lab != st.labels[i] {
                    changed = true;
                    st.labels[i] = lab;
                }
            }
            st.engaged = engaged;
            if !changed || engaged < 20 {
                break;
            }
        }
    }

    /// Face of sample `i` under `st`: the nearer plateau, or 0 beyond `st.tol` from both.
    #[inline(always)]
    fn nearest_face(&self, st: &Classified, m: &Motor, i: usize) -> i8 {
        let e = self.smp.theta[i] - st.theta0 - st.p * m.x;
        let (dp, dm) = ((e + st.q).abs(), (e - st.q).abs());
        if dp.min(dm) > st.tol {
            0
        } else if dp <= dm {
            1
        } else {
            -1
        }
    }

    /// Re-label all samples under `st` (after a strided refinement); their motor sides.
    fn relabel_all(&self, st: &mut Classified) -> Vec<Motor> {
        let motors: Vec<Motor> = (0..self.smp.t_d.len()).map(|i| self.smp.motor(&self.mts, &st.align, i)).collect();
        let mut engaged = 0;
        for (i, m) in motors.iter().enumerate() {
            st.labels[i] = self.nearest_face(st, m, i);
            engaged += (st.labels[i] != 0) as usize;
        }
        st.engaged = engaged;
        motors
    }

    /// `sum_i min(d_i^2, cut^2)` over every `stride`-th sample, `d_i` the distance of sample `i`
    /// from the nearer plateau.
    fn truncated_loss(&self, st: &Classified, cut: f64, stride: usize) -> f64 {
        (0..self.smp.t_d.len())
            .step_by(stride)
            .map(|i| {
                let e = self.smp.theta[i] - st.theta0 - st.p * self.smp.motor(&self.mts, &st.align, i).x;
                let d = (e + st.q).abs().min((e - st.q).abs());
                d.min(cut).powi(2)
            })
            .sum()
    }

    /// Orient the labels physically: `s = +1` is the face `x_n - y = +delta` (band `q/p > 0`).
    fn orient(st: &mut Classified) {
        if st.q / st.p < 0.0 {
            st.q = -st.q;
            for l in st.labels.iter_mut() {
                *l = -*l;
            }
        }
    }
}

/// One engaged run: its face and the indices of its central samples.
#[derive(Debug, Clone)]
struct Run {
    face: i8,
    central: Vec<usize>,
}

/// Runs of equal face among the engaged samples (samples in the gap do not split a run), runs
/// of fewer than `min_len` engaged samples dropped, and of each run its central two thirds.
fn engaged_runs(labels: &[i8], min_len: usize) -> Vec<Run> {
    // (face, engaged indices)
    let mut raw: Vec<(i8, Vec<usize>)> = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        if l == 0 {
            continue;
        }
        match raw.last_mut() {
            Some((f, v)) if *f == l => v.push(i),
            _ => raw.push((l, vec![i])),
        }
    }
    raw.retain(|(_, v)| v.len() >= min_len);
    let mut merged: Vec<(i8, Vec<usize>)> = Vec::new();
    for (f, v) in raw {
        match merged.last_mut() {
            Some((mf, mv)) if *mf == f => mv.extend(v),
            _ => merged.push((f, v)),
        }
    }
    if merged.is_empty() {
        return Vec::new();
    }
    // Runs at the ends of the analysed span are cut by the window, not by a transition, when
    // shorter than the typical run: they are trimmed on their transition side only, by a sixth
    // of the typical run.
    let spans: Vec<usize> = merged.iter().map(|(_, v)| v[v.len() - 1] - v[0]).collect();
    let typical = {
        let mut s = spans.clone();
        let m = s.len() / 2;
        *s.select_nth_unstable(m).1
    };
    let last = merged.len() - 1;
    merged
        .into_iter()
        .enumerate()
        .filter_map(|(k, (face, v))| {
            let (a, b) = (v[0], v[v.len() - 1]);
            let cut = 10 * spans[k] < 9 * typical;
            let (lo, hi) = match (k == 0 && cut, k == last && cut) {
                (true, true) => (a, b),
                (true, false) => (a, b.saturating_sub(typical / 6)),
                (false, true) => (a + typical / 6, b),
                (false, false) => (a + spans[k] / 6, b - spans[k] / 6),
            };
            let central: Vec<usize> = v.into_iter().filter(|&i| i >= lo && i <= hi).collect();
            (central.len() >= 2).then_some(Run { face, central })
        })
        .collect()
}

/// The dead band and its error budget from the final fit (step 3).
#[derive(Debug, Clone)]
struct Band {
    st: Classified,
    band_m: f64,
    /// Normal-equivalent standard errors, m: phase-bin clusters, run scatter, compliance prior.
    se_cluster_m: f64,
    se_runs_m: f64,
    se_compliance_m: f64,
    rate_se: f64,
}

impl Problem<'_> {
    /// Step 3: the two-plateau model on the central samples of the runs, its covariance with
    /// errors shared within drive-phase bins, and the dead band per run.
    fn final_fit(&self, cl: &Classified, runs: &[Run], frequency_hz: f64, dt_e: f64, c_se: f64) -> Band {
        let mut st = cl.clone();
        let used: Vec<(usize, i8)> = runs.iter().flat_map(|r| r.central.iter().map(move |&i| (i, r.face))).collect();
        for it in 0..10 {
            let nm = self.normal(&st, used.iter().map(|&(i, s)| (i, s, self.smp.motor(&self.mts, &st.align, i))));
            let d = self.step(&mut st, &nm);

            if it > 0 && (d[3] * 2.0 * PI * frequency_hz).abs() < 1e-9 && (d[1] / st.p).abs() < 1e-10 {
                break;
            }
        }
        // Jacobian rows, residuals and drive-phase bins at the solution.
        let k = NP - 1;
        let w = 2.0 * PI * frequency_hz;
        let bins_per_cycle = (1.0 / (frequency_hz * dt_e)).floor().max(1.0);
        // The sums on the stack (see `normal`).
        let mut sums = [[0.0f64; NP]; NP];
        // per drive-phase bin: sum of J^T J and of J^T r
        let mut clusters: std::collections::BTreeMap<i64, ([[f64; NP]; NP], [f64; NP])> =
            std::collections::BTreeMap::new();
        let mut run_dev: Vec<f64> = Vec::with_capacity(runs.len());
        let mut pos = 0;
        for run in runs {
            let mut sum = 0.0;
            for _ in &run.central {
                let (i, s) = used[pos];
                pos += 1;
                let m = self.smp.motor(&self.mts, &st.align, i);
                let s = s as f64;
                let res = self.smp.theta[i] - (st.theta0 + st.p * m.x - st.q * s);
                let row = model_row(&m, st.p, s);
                for a in 0..NP {
                    for b in 0..NP {
                        sums[a][b] += row[a] * row[b];
                    }
                }
                let t_m = st.align.tau + st.align.r * m.dtd;
                // The cast is the floor of this non-negative phase (without SSE4.1 `floor` is a
                // software call).
                let bin = ((w * t_m).rem_euclid(2.0 * PI) / (2.0 * PI) * bins_per_cycle) as i64;
                let (cn, cu) = clusters.entry(bin).or_insert(([[0.0; NP]; NP], [0.0; NP]));
                for a in 0..NP {
                    cu[a] += row[a] * res;
                    for b in 0..NP {
                        cn[a][b] += row[a] * row[b];
                    }
                }
                sum += res;
            }
            run_dev.push(sum / run.central.len() as f64);
        }
        let nmat = DMatrix::from_fn(NP, NP, |a, b| sums[a][b]);
        // Restrict to the fitted parameters (a held compliance is a separate budget line).
        let idx: Vec<usize> = (0..k).collect();
        let sub = |m: &DMatrix<f64>| DMatrix::from_fn(k, k, |a, b| m[(idx[a], idx[b])]);
        let ninv = normal_inverse(&sub(&nmat));
        // Delete-one-bin jackknife of the linearised fit: without bin c the estimate moves by
        // -(N - N_c)^-1 u_c (N_c, u_c its J^T J and J^T r). Unlike the plain cluster sandwich it
        // accounts for the leverage of a bin, which matters when a fast take is sampled at only
        // ~30 drive phases and five parameters are fitted to them.
        let g_bins = clusters.len();
        let nk = sub(&nmat);
        let deltas: Vec<DVector<f64>> = clusters
            .values()
            .map(|(cn, cu)| {
                let without = DMatrix::from_fn(k, k, |a, b| nk[(a, b)] - cn[a][b]);
                solve_normal(&without, &DVector::from_fn(k, |a, _| -cu[a]))
            })
            .collect();
        let mean = deltas.iter().fold(DVector::<f64>::zeros(k), |acc, d| acc + d) / g_bins.max(1) as f64;
        let mut cov = DMatrix::<f64>::zeros(k, k);
        for d in &deltas {
            let e = d - &mean;
            cov += &e * e.transpose();
        }
        cov *= (g_bins as f64 - 1.0) / g_bins.max(1) as f64;
        // band = 2 q / p
        let mut grad = DVector::<f64>::zeros(k);
        grad[1] = -2.0 * st.q / (st.p * st.p);
        grad[2] = 2.0 / st.p;
        let var_cl = (grad.transpose() * &cov * &grad)[(0, 0)].max(0.0);
        let dof_cl = clusters.len().saturating_sub(k);
        let se_cluster_m = var_cl.sqrt() * student_t95(dof_cl) / Z95;
        // Held compliance: d(band)/dc with the other parameters re-fitted, -N^-1 N_{.,c}.
        let se_compliance_m = {
            let ncol = DVector::from_fn(k, |a, _| nmat[(a, 5)]);
            let dbeta = -(&ninv * ncol);
            (grad.dot(&dbeta) * c_se).abs()
        };
        // Per-run dead band: the run's mean residual moves its plateau; OLS of the plateau
        // offsets on [1, face] with the t quantile on runs - 2.
        let kr = runs.len() as f64;
        let (mut s1, mut ss, mut sl, mut ssl) = (0.0, 0.0, 0.0, 0.0);
        for (run, dev) in runs.iter().zip(&run_dev) {
            let s = run.face as f64;
            s1 += s;
            ss += s * s;
            sl += dev;
            ssl += s * dev;
        }
        let det = kr * ss - s1 * s1;
        let beta = (kr * ssl - s1 * sl) / det;
        let alpha = (sl - beta * s1) / kr;
        let rss_runs: f64 = runs.iter().zip(&run_dev).map(|(r, d)| (d - alpha - beta * r.face as f64).powi(2)).sum();
        let dof_runs = runs.len().saturating_sub(2);
        // theta = theta0 + p x_n - q s: a run offset d with face s moves q by -s d; band = 2q/p.
        let var_beta = if dof_runs > 0 && det > 0.0 { rss_runs / dof_runs as f64 * kr / det } else { f64::INFINITY };
        let se_runs_m = 2.0 * var_beta.sqrt() / st.p.abs() * student_t95(dof_runs) / Z95;
        Band {
            band_m: 2.0 * st.q / st.p,
            se_cluster_m,
            se_runs_m,
            se_compliance_m,
            rate_se: cov[(4, 4)].max(0.0).sqrt() * student_t95(dof_cl) / Z95,
            st,
        }
    }
}

/// Lag (s) maximising the cross-covariance of `a` (later series) against `b`,
/// both on grids of step `h` starting at `a0` and `b0`; returns (lag, sign of correlation).
fn coarse_offset(a: &[f64], a0: f64, b: &[f64], b0: f64, h: f64, min_overlap: usize) -> Option<(f64, f64)> {
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let (ma, mb) = (mean(a), mean(b));
    let l = (a.len() + b.len()).next_power_of_two();
    let pad = |x: &[f64], m: f64| {
        let mut v: Vec<f64> = x.iter().map(|v| v - m).collect();
        v.resize(l, 0.0);
        v
    };
    let fa = forward_half(&pad(a, ma));
    let fb = forward_half(&pad(b, mb));
    let prod: Vec<Complex64> = fa.iter().zip(&fb).map(|(x, y)| x * y.conj()).collect();
    let xc = inverse_half(prod, l);
    // xc[k] = sum_i a[i + k] b[i] (circular): a shifted by k samples matches b.
    let mut best: Option<(f64, f64, f64)> = None;
    for (k, &v) in xc.iter().enumerate() {
        let lag = if k < l / 2 { k as isize } else { k as isize - l as isize };
        // overlap of a[i + lag] and b[i]
        let lo = 0isize.max(-lag);
        let hi = (b.len() as isize).min(a.len() as isize - lag);
        let overlap = (hi - lo).max(0) as usize;
        if overlap < min_overlap {
            continue;
        }
        if best.is_none_or(|bst| v.abs() > bst.0) {
            best = Some((v.abs(), lag as f64, v.signum()));
        }
    }
    // a[i + lag] at time a0 + (i + lag) h corresponds to b[i] at b0 + i h:
    // t_b = t_a + (b0 - a0) - lag h.
    best.map(|(_, lag, sign)| ((b0 - a0) - lag * h, sign))
}

/// Align the encoder log and identify the backlash dead band.
///
/// `window_s` is the MTS time span of the analysed (post-warm-up) cycles, `frequency_hz`
/// the drive frequency on the MTS clock, `f0_n` the load-cell offset, `stiffness` the
/// series stiffness (the compliance is held at it and its error propagated; without it the
/// clock is still aligned but the band is left undetermined, see the module doc).
///
/// A take that cannot tell the band gets an infinite standard error (and a `note`), which the
/// caller's identifiability test turns into `backlash_unidentifiable`; errors are reserved for
/// logs that cannot be aligned at all.
#[allow(clippy::too_many_arguments)]
pub fn backlash_from_encoder(
    series: &TakeSeries,
    enc: &EncoderSeries,
    rig: &RigConstants,
    window_s: (f64, f64),
    frequency_hz: f64,
    f0_n: f64,
    stiffness: Option<Estimate>,
    _opts: &FitOptions,
) -> Result<EncoderFit, FitError> {
    if enc.t_s.len() != enc.theta_rad.len() {
        return Err(FitError::Encoder("time and angle have different lengths".into()));
    }
    let dt_e = uniform_dt(&enc.t_s).map_err(|e| FitError::Encoder(e.to_string()))?;
    let dt_m = uniform_dt(&series.t_s)?;
    let enc_cycles = find_cycles(&enc.theta_rad, dt_e, frequency_hz)
        .or_else(|_| {
            let neg: Vec<f64> = enc.theta_rad.iter().map(|v| -v).collect();
            find_cycles(&neg, dt_e, frequency_hz)
        })
        .map_err(|e| FitError::Encoder(format!("no cycles in the angle: {e}")))?;
    let r0 = enc_cycles.frequency_hz / frequency_hz;
    let g = rig.transmission_rad_per_m();
    let prior = stiffness.as_ref().and_then(compliance_prior);
    let compliance0 = prior.map(|p| p.0).unwrap_or(0.0);
    let mts = Mts {
        s: &series.displacement_m,
        f: &series.force_n,
        t0: series.t_s[0],
        dt: dt_m,
        f0: f0_n,
        h: (1.0 / frequency_hz / 64.0).max(2.0 * dt_m),
    };

    // Step 1. Coarse offset on a common 200 Hz grid in MTS time (encoder time scaled by r0),
    // over the whole records: the drive is periodic, so only its start and end (the rest before,
    // the ramp) make the lag unique; the unnormalised correlation favours the full overlap.
    let h = 1.0 / 200.0;
    let tm0 = series.t_s[0];
    let xg: Vec<f64> = {
        let n = ((series.t_s[series.t_s.len() - 1] - tm0) / h) as usize;
        (0..n)
            .map(|i| {
                let t = tm0 + i as f64 * h;
                interp(mts.s, tm0, dt_m, t) - (interp(mts.f, tm0, dt_m, t) - f0_n) * compliance0
            })
            .collect()
    };
    let te0 = enc.t_s[0];
    let span_e = (enc.t_s[enc.t_s.len() - 1] - te0) * r0;
    let thg: Vec<f64> =
        (0..(span_e / h) as usize).map(|i| interp(&enc.theta_rad, te0, dt_e, te0 + i as f64 * h / r0)).collect();
    let min_overlap = ((2.0 / frequency_hz / h) as usize).min(xg.len().min(thg.len()) / 2).max(8);
    // t_mts = t_enc_scaled + lag: thg index i is at scaled time r0 * (te0 + i h / r0) = r0 te0 + i h.
    let (lag, sign) = coarse_offset(&thg, r0 * te0, &xg, tm0, h, min_overlap)
        .ok_or_else(|| FitError::Encoder("the encoder log does not overlap the MTS record".into()))?;
    let period = 1.0 / frequency_hz;
    let margin = 0.05 * period + 4.0 * dt_m;
    let in_window = |td: f64| {
        let tm = lag + r0 * td;
        tm >= window_s.0 + margin && tm <= window_s.1 - margin
    };
    let idx: Vec<usize> = (0..enc.t_s.len()).filter(|&i| in_window(enc.t_s[i])).collect();
    if idx.len() < 50 {
        return Err(FitError::Encoder(format!("only {} encoder samples inside the analysed cycles", idx.len())));
    }
    let t_d: Vec<f64> = idx.iter().map(|&i| enc.t_s[i]).collect();
    let theta: Vec<f64> = idx.iter().map(|&i| enc.theta_rad[i]).collect();
    let t_mid = 0.5 * (t_d[0] + t_d[t_d.len() - 1]);
    let problem = Problem {
        mts,
        smp: Samples { t_d, theta, t_mid },
        quantum: 2.0 * PI / rig.encoder_counts_per_rev,
        period_s: period,
    };
    let n = problem.smp.t_d.len();
    let align0 = Align { tau: lag + r0 * t_mid, r: r0, c: compliance0 };

    // Step 2. Starts: the faces swap once per half cycle at a drive phase `phi_s` after the
    // velocity peak; each candidate labels the samples within +-45 deg of the middle of each
    // face's half cycle; two rounds on every 4th sample, then the start with the least
    // truncated loss is refined on all samples.
    let w = 2.0 * PI * frequency_hz;
    let phase: Vec<f64> = {
        let sv: Vec<[f64; 4]> =
            (0..n).map(|i| problem.mts.at(align0.tau + align0.r * (problem.smp.t_d[i] - t_mid))).collect();
        let mean = sv.iter().map(|v| v[0]).sum::<f64>() / n as f64;
        sv.iter().map(|v| ((v[0] - mean) * w).atan2(v[1])).collect()
    };
    let wrap = |x: f64| (x + PI).rem_euclid(2.0 * PI) - PI;
    let p0 = sign * g;
    // Every start's first pass is at `align0`.
    let at_align0: Vec<Motor> = (0..n).map(|i| problem.smp.motor(&problem.mts, &align0, i)).collect();
    const STRIDE: usize = 4;
    let quarter = 0.25 * PI;
    let mut starts: Vec<Classified> = (0..=8)
        .map(|k| {
            let phi_s = (15.0 * k as f64).to_radians();
            let labels: Labels = (0..n)
                .map(|i| {
                    if i % STRIDE != 0 {
                        0
                    } else if wrap(phase[i] - (phi_s - 2.0 * quarter)).abs() < quarter {
                        1
                    } else if wrap(phase[i] - (phi_s + 2.0 * quarter)).abs() < quarter {
                        -1
                    } else {
                        0
                    }
                })
                .collect();
            let mut st = problem.start(align0, p0, labels);
            problem.refine(&mut st, 2, STRIDE, Some(at_align0.clone()));
            st
        })
        .collect();
    let cut = starts.iter().map(|s| s.tol).fold(f64::INFINITY, f64::min);
    let losses: Vec<f64> = starts.iter().map(|s| problem.truncated_loss(s, cut, STRIDE)).collect();
    let best = (0..starts.len()).min_by(|&a, &b| losses[a].total_cmp(&losses[b])).expect("nine starts");
    let mut cl = starts.swap_remove(best);
    let motors = problem.relabel_all(&mut cl);
    problem.refine(&mut cl, 12, 1, Some(motors));
    Problem::orient(&mut cl);
    // Drive phase of the gap crossings (median over the samples in the gap, folded to a half cycle).
    let gap_phase_deg = {
        let mut v: Vec<f64> =
            (0..n).filter(|&i| cl.labels[i] == 0).map(|i| phase[i].rem_euclid(PI).to_degrees()).collect();
        if v.is_empty() {
            f64::NAN
        } else {
            let m = v.len() / 2;
            *v.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1
        }
    };

    let mut fit = EncoderFit {
        offset_s: cl.align.tau - t_mid,
        rate_ppm: (cl.align.r - 1.0) * 1e6,
        backlash_band: Estimate::new(2.0 * cl.q / cl.p, f64::INFINITY),
        angle_scale: cl.p / g,
        compliance_m_per_n: cl.align.c,
        mid_log_s: t_mid,
        rate_se_ppm: f64::INFINITY,
        runs: 0,
        gap_phase_deg,
        note: None,
    };
    // Two plateaus must stand apart: the band wider than the classification tolerance (a NaN
    // fails the test).
    let apart = cl.q.abs().partial_cmp(&cl.tol) == Some(std::cmp::Ordering::Greater);
    if !apart || cl.engaged < n / 4 {
        fit.note = Some(format!(
            "no dead band resolved: plateaus {:.1} counts apart, tolerance {:.1} counts, {} of {n} samples engaged",
            2.0 * cl.q.abs() / problem.quantum,
            cl.tol / problem.quantum,
            cl.engaged
        ));
        return Ok(fit);
    }

    // Step 3.
    let runs = engaged_runs(&cl.labels, 4);
    fit.runs = runs.len();
    // At least three runs (one degree of freedom for their scatter) and both faces.
    if runs.len() < 3 || !runs.iter().any(|r| r.face > 0) || !runs.iter().any(|r| r.face < 0) {
        fit.note = Some(format!("only {} engaged runs", runs.len()));
        return Ok(fit);
    }
    let band = problem.final_fit(&cl, &runs, frequency_hz, dt_e, prior.map(|p| p.1).unwrap_or(0.0));
    let se = (band.se_cluster_m.max(band.se_runs_m).powi(2) + band.se_compliance_m.powi(2)).sqrt();
    let st = &band.st;
    fit.offset_s = st.align.tau - t_mid;
    fit.rate_ppm = (st.align.r - 1.0) * 1e6;
    fit.rate_se_ppm = band.rate_se * 1e6;
    fit.angle_scale = st.p / g;
    fit.compliance_m_per_n = st.align.c;
    fit.backlash_band = Estimate::new(band.band_m, if se.is_finite() && se < 1.0 { se } else { f64::INFINITY });
    if prior.is_none() {
        fit.backlash_band.se = f64::INFINITY;
        fit.note = Some("no series stiffness: the plateaus hold F/k_e, the band depends on it".into());
    } else if !fit.backlash_band.se.is_finite() {
        fit.note = Some("the band's standard error is not finite".into());
    }
    Ok(fit)
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use std::f64::consts::PI;

    /// A simulated bare-shaft take (model.md bench, `model::bench`) with the instruments of
    /// `model::measurement`: sine of `amp_m` at `freq_hz` for `dur_s`, backlash half-width `delta`,
    /// force noise and hum, displacement noise, encoder at 300 Hz on a clock `ppm` off, started
    /// `lead_s` before the MTS, zero at a random fraction of a count.
    pub struct SimTake {
        pub series: TakeSeries,
        pub enc: EncoderSeries,
        pub device: crate::model::DeviceParams,
        pub lead: f64,
        pub ppm: f64,
    }

    pub fn simulate_take(amp_m: f64, freq_hz: f64, dur_s: f64, delta: f64, seed: u64) -> SimTake {
        use crate::model::DeviceParams;
        use crate::model::measurement::{EncoderClock, MeasurementParams, NoiseRng, encoder_counts};
        let rig = RigConstants::default();
        let mut device = DeviceParams::thesis_default(crate::runname::Config::Enco, &rig);
        device.backlash_half_m = delta;
        device.series_stiffness_n_per_m = 2.4e6;
        device.load_cell_offset_n = -6.0;
        let dt = 1.0 / rig.mts_rate_hz;
        let n = (dur_s / dt) as usize;
        let w = 2.0 * PI * freq_hz;
        // A half-cosine ramp over the first second, as a servo would start.
        let s: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let ramp = if t < 1.0 { 0.5 - 0.5 * (PI * t).cos() } else { 1.0 };
                amp_m * ramp * (w * t).sin()
            })
            .collect();
        let options = crate::synth::take::synthetic_bench_options();
        let resp = crate::model::simulate_bench_with(&device, &rig, dt, &s, &options, None);
        let meas = MeasurementParams::default();
        let mut rng = NoiseRng::new(seed);
        let hum = rng.range(0.0, 2.0 * PI);
        let force = meas.measure_force(&resp.force_n, dt, hum, &mut rng);
        let disp = meas.measure_displacement(&s, &mut rng);
        let lead = rng.range(0.5, 4.0);
        let ppm = rng.range(-50.0, 50.0);
        let samples = ((dur_s + lead + 1.0) * rig.encoder_rate_hz) as usize;
        let clock =
            EncoderClock { offset_s: -lead, rate_error_ppm: ppm, delta_x_s: 1.0 / rig.encoder_rate_hz, samples };
        let counts = encoder_counts(
            &resp.flywheel_m,
            dt,
            rig.transmission_rad_per_m(),
            rig.encoder_counts_per_rev,
            &clock,
            rng.uniform(),
        );
        let per_count = 2.0 * PI / rig.encoder_counts_per_rev;
        let theta_rad: Vec<f64> = counts.iter().map(|c| *c as f64 * per_count).collect();
        SimTake {
            series: TakeSeries {
                t_s: (0..n).map(|i| i as f64 * dt).collect(),
                displacement_m: disp,
                force_n: force,
                command_m: None,
                encoder: None,
            },
            enc: EncoderSeries { t_s: (0..samples).map(|k| k as f64 / rig.encoder_rate_hz).collect(), theta_rad },
            device,
            lead,
            ppm,
        }
    }

    pub fn fit_sim(t: &SimTake, freq_hz: f64, stiffness: Option<Estimate>) -> EncoderFit {
        let rig = RigConstants::default();
        let dur = t.series.t_s[t.series.t_s.len() - 1];
        backlash_from_encoder(
            &t.series,
            &t.enc,
            &rig,
            (2.0, dur - 0.5),
            freq_hz,
            t.device.load_cell_offset_n,
            stiffness,
            &FitOptions::default(),
        )
        .unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::*;
    use super::*;
    use std::f64::consts::PI;

    /// The play operator with half-width `delta`, starting engaged on the face given by `dir`:
    /// the flywheel of a shaft whose friction stops it whenever the motor lets go.
    fn play(x: &[f64], delta: f64, dir: f64) -> Vec<f64> {
        let mut y = x.first().map(|v| v - delta * dir).unwrap_or(0.0);
        x.iter()
            .map(|&xi| {
                y = y.clamp(xi - delta, xi + delta);
                y
            })
            .collect()
    }

    #[test]
    fn play_operator_dead_band() {
        let x: Vec<f64> = (0..400).map(|i| (2.0 * PI * i as f64 / 200.0).sin()).collect();
        let y = play(&x, 0.1, 1.0);
        let d: Vec<f64> = x.iter().zip(&y).map(|(a, b)| a - b).collect();
        let hi = d.iter().cloned().fold(f64::MIN, f64::max);
        let lo = d.iter().cloned().fold(f64::MAX, f64::min);
        assert!((hi - 0.1).abs() < 1e-12 && (lo + 0.1).abs() < 1e-12, "{lo} {hi}");
    }

    #[test]
    fn student_t_quantiles_match_the_tables() {
        // Two-sided 95 % points of t (any statistics table).
        for (dof, t) in [(1, 12.7062), (2, 4.3027), (3, 3.1824), (4, 2.7764), (5, 2.5706), (10, 2.2281), (30, 2.0423)] {
            assert!((student_t95(dof) / t - 1.0).abs() < 1.5e-3, "{dof}: {} vs {t}", student_t95(dof));
        }
        assert!((student_t95(100_000) - Z95).abs() < 1e-4);
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let fs = 2048.0;
        let t: Vec<f64> = (0..(3.0 * fs) as usize).map(|i| i as f64 / fs).collect();
        let w = 2.0 * PI * 1.3;
        let s: Vec<f64> = t.iter().map(|t| 0.008 * (w * t).sin()).collect();
        let f: Vec<f64> = t.iter().map(|t| 200.0 * (w * t).cos() + 30.0 * (5.0 * (w * t).cos()).tanh()).collect();
        let t_d: Vec<f64> = (0..200).map(|k| 1.0 + k as f64 / 300.0).collect();
        let pr = Problem {
            mts: Mts { s: &s, f: &f, t0: 0.0, dt: 1.0 / fs, f0: 3.0, h: 1.0 / 1.3 / 64.0 },
            smp: Samples { theta: vec![0.0; t_d.len()], t_d, t_mid: 1.3 },
            quantum: 2.0 * PI / 1024.0,
            period_s: 1.0 / 1.3,
        };
        let (p, q, theta0): (f64, f64, f64) = (-721.0, 0.07, 0.4);
        let base = Align { tau: 1.31, r: 1.0 + 40e-6, c: 3e-7 };
        let model =
            |th0: f64, p: f64, q: f64, a: &Align, i: usize, lab: f64| th0 + p * pr.smp.motor(&pr.mts, a, i).x - q * lab;
        // Largest |slope| terms: p (S' + c F') at the peaks, times |t_d - t_mid| for r.
        let vpk = 0.008 * w + base.c * (200.0 + 150.0) * w;
        let peak = [0.0, 0.0, 0.0, p.abs() * vpk, p.abs() * vpk * 0.4];
        for i in [3usize, 50, 121, 199] {
            let lab = if i % 2 == 0 { 1.0 } else { -1.0 };
            let m = pr.smp.motor(&pr.mts, &base, i);
            let row = model_row(&m, p, lab);
            let m0 = model(theta0, p, q, &base, i, lab);
            for (k, h) in [1e-6, 1e-6, 1e-6, 1e-7, 1e-8, 1e-12].iter().enumerate() {
                let (mut th, mut pp, mut qq, mut a) = (theta0, p, q, base);
                match k {
                    0 => th += h,
                    1 => pp += h,
                    2 => qq += h,
                    3 => a.tau += h,
                    4 => a.r += h,
                    _ => a.c += h,
                }
                let fd = (model(th, pp, qq, &a, i, lab) - m0) / h;
                // tau, r: the slope is a central difference over +-period/64, off by
                // (w h)^2 / 6 = 0.16 % of the peak slope (see `Mts`)
                let tol = if k == 3 || k == 4 { 2e-3 * peak[k] } else { 1e-4 * row[k].abs().max(1e-3) };
                assert!((fd - row[k]).abs() <= tol, "sample {i} parameter {k}: {fd} vs {}", row[k]);
            }
        }
    }

    #[test]
    fn aligns_a_shifted_drifting_quantised_log_and_measures_the_dead_band() {
        // MTS: 8 mm, 0.5 Hz sine at 2048 Hz with a friction-like force; the flywheel is the
        // play operator of x_n = S - F/k_e with delta = 0.06 mm. Encoder: 300 Hz on a clock
        // running 80 ppm fast, starting 3.7 s after the MTS, quantised to 1024 counts/rev,
        // direction reversed, zero at an arbitrary angle.
        let rig = RigConstants::default();
        let g = rig.transmission_rad_per_m();
        let fs = 2048.0;
        let (amp, freq) = (0.008, 0.5);
        let n = (24.0 * fs) as usize;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
        let s: Vec<f64> = t.iter().map(|t| amp * (2.0 * PI * freq * t).sin()).collect();
        let force: Vec<f64> = t
            .iter()
            .map(|t| {
                let v = amp * 2.0 * PI * freq * (2.0 * PI * freq * t).cos();
                150.0 * v.signum() + 3000.0 * v + 10.0
            })
            .collect();
        let (k_e, delta) = (2.0e6, 0.06e-3);
        let x: Vec<f64> = s.iter().zip(&force).map(|(s, f)| s - (f - 10.0) / k_e).collect();
        let y = play(&x, delta, 1.0);
        let rate = 1.0 + 80e-6;
        let start = 3.7;
        let count = 2.0 * PI / 1024.0;
        let mut te = Vec::new();
        let mut th = Vec::new();
        let mut i = 0;
        loop {
            let td = i as f64 / 300.0;
            let tm = start + td / rate;
            if tm > 23.9 {
                break;
            }
            let yy = interp(&y, 0.0, 1.0 / fs, tm);
            th.push(((5.0 - g * yy) / count).round() * count);
            te.push(td);
            i += 1;
        }
        let series = TakeSeries { t_s: t, displacement_m: s, force_n: force, command_m: None, encoder: None };
        let enc = EncoderSeries { t_s: te, theta_rad: th };
        let k = Estimate::new(k_e, 0.02 * k_e);
        let fit = backlash_from_encoder(&series, &enc, &rig, (6.0, 22.0), freq, 10.0, Some(k), &FitOptions::default())
            .unwrap();
        eprintln!("{fit:?}");
        assert!(fit.gap_phase_deg > 85.0, "{fit:?}");
        assert!((fit.backlash_band.value - 2.0 * delta).abs() < 0.005e-3, "{:?}", fit);
        assert!(fit.backlash_band.se < 0.01e-3 && fit.backlash_band.se > 0.0, "{:?}", fit);
        // t_m = start + t_d / rate: rate difference 1/rate - 1 = -80 ppm in our convention.
        assert!((fit.rate_ppm + 80.0).abs() < 4.0 * fit.rate_se_ppm.max(1.0), "{fit:?}");
        // A periodic record fixes the offset only modulo half a period, with the angle's sign:
        // t_m(t_mid) = start + t_mid / rate, up to whole half-periods (sign flips per half).
        let expect = start + fit.mid_log_s / rate;
        let got = fit.offset_s + fit.mid_log_s;
        let halves = (got - expect) / (0.5 / freq);
        assert!((halves - halves.round()).abs() * (0.5 / freq) < 2e-4, "offset {got} vs {expect}");
        let sign = if (halves.round() as i64).rem_euclid(2) == 0 { -1.0 } else { 1.0 };
        assert!((fit.angle_scale - sign).abs() < 1e-3, "{fit:?}");
    }

    /// Stiffness prior as the campaign's pooled CF fit gives it: 1 % off, 1 % standard error.
    fn prior_for(t: &SimTake) -> Estimate {
        let k = t.device.series_stiffness_n_per_m;
        Estimate::new(1.01 * k, 0.01 * k)
    }

    #[test]
    fn coasting_shaft_at_5_hz_gives_the_dead_band_not_zero() {
        // Bare shaft (b = 5.2 kg, f_w = 5 N): at 5 mm / 5 Hz the motor decelerates at up to
        // 4.9 m/s^2, the shaft's friction only at 0.96 m/s^2, so the shaft crosses the gap while
        // the motor slows down (from ~16 to ~52 deg after the velocity peak in the simulation),
        // not after the reversal where the play operator puts it.
        let band = 0.2e-3;
        let t = simulate_take(0.005, 5.0, 12.0, band / 2.0, 41);
        let fit = fit_sim(&t, 5.0, Some(prior_for(&t)));
        assert!(fit.gap_phase_deg > 15.0 && fit.gap_phase_deg < 60.0, "{fit:?}");
        let e = fit.backlash_band;
        assert!((e.value - band).abs() < 0.005e-3, "{e:?}");
        assert!(e.se > 0.0 && e.se < 0.01e-3, "{e:?}");
        assert!((e.value - band).abs() < 2.5 * e.se, "{e:?}");
        // The clock: t_m = -lead + t_d / (1 + ppm), i.e. a rate difference of -ppm.
        assert!((fit.rate_ppm + t.ppm).abs() < 4.0 * fit.rate_se_ppm + 0.5, "{} vs {}: {fit:?}", fit.rate_ppm, -t.ppm);
        let offset_truth = -t.lead + fit.mid_log_s / (1.0 + t.ppm * 1e-6) - fit.mid_log_s;
        let cycles = (fit.offset_s - offset_truth) * 5.0;
        assert!((cycles - cycles.round()).abs() < 1e-3, "offset {} vs {offset_truth} (mod a period)", fit.offset_s);
    }

    #[test]
    fn slow_take_waits_for_the_reversal_and_gives_the_dead_band() {
        // 3 mm / 0.2 Hz: the shaft's friction holds it whenever the motor lets go (play operator).
        let band = 0.16e-3;
        let t = simulate_take(0.003, 0.2, 22.0, band / 2.0, 42);
        let fit = fit_sim(&t, 0.2, Some(prior_for(&t)));
        assert!(fit.gap_phase_deg > 85.0 && fit.gap_phase_deg < 130.0, "{fit:?}");
        let e = fit.backlash_band;
        assert!((e.value - band).abs() < 0.005e-3 && (e.value - band).abs() < 2.5 * e.se, "{fit:?}");
    }

    #[test]
    fn intervals_cover_the_truth_across_regimes_and_noise_draws() {
        // Play, borderline and coasting takes, each with two noise/clock draws: the 95 %
        // intervals (+-1.96 se) must hold the truth on at least 11 of 12, and no estimate may
        // miss by more than 3 se or the lab's 0.02 mm.
        let band = 0.2e-3;
        let mut hits = 0;
        let mut lines = Vec::new();
        let cases = [(0.005, 0.5), (0.008, 1.0), (0.008, 2.0), (0.005, 5.0), (0.003, 10.0), (0.010, 10.0)];
        for (k, (amp, f)) in cases.iter().enumerate() {
            for seed in [1u64, 2] {
                let t = simulate_take(*amp, *f, 10.0, band / 2.0, 100 + 10 * k as u64 + seed);
                let e = fit_sim(&t, *f, Some(prior_for(&t))).backlash_band;
                let z = (e.value - band) / e.se;
                lines.push(format!(
                    "{amp} m {f} Hz seed {seed}: {:.5} +- {:.5} mm, z {z:.2}",
                    e.value * 1e3,
                    e.se * 1e3
                ));
                assert!(z.abs() < 3.0 && (e.value - band).abs() < 0.02e-3, "{lines:?}");
                hits += (z.abs() <= Z95) as usize;
            }
        }
        assert!(hits >= 11, "{hits}/12 covered: {lines:?}");
    }

    #[test]
    fn no_dead_band_is_reported_unresolved_not_as_a_number() {
        // No backlash at all: one plateau, so no band (the caller flags it).
        let t = simulate_take(0.005, 1.0, 10.0, 0.0, 43);
        let fit = fit_sim(&t, 1.0, Some(prior_for(&t)));
        assert!(!fit.backlash_band.se.is_finite(), "{fit:?}");
        assert!(fit.note.as_deref().unwrap_or("").contains("no dead band"), "{fit:?}");
    }

    #[test]
    fn without_a_stiffness_the_band_is_left_undetermined() {
        // x_n = S - F/k_e: the elastic deflection differs between the faces (friction, and the
        // parts of the stroke each face holds), so the band is only as good as 1/k_e. Held at 0
        // (rigid) it would be off by tens of microns; the clock is still aligned.
        let t = simulate_take(0.005, 5.0, 12.0, 1e-4, 45);
        let fit = fit_sim(&t, 5.0, None);
        assert!(
            !fit.backlash_band.se.is_finite() && fit.note.as_deref().unwrap_or("").contains("stiffness"),
            "{fit:?}"
        );
        assert!(!super::super::identifiability::backlash(&fit.backlash_band, &FitOptions::default()).ok());
        assert!((fit.rate_ppm + t.ppm).abs() < 2.0, "{fit:?}");
        let rigid_error = (fit.backlash_band.value - 2e-4).abs();
        let with = fit_sim(&t, 5.0, Some(prior_for(&t))).backlash_band;
        assert!(rigid_error > 0.01e-3 && (with.value - 2e-4).abs() < 0.005e-3, "rigid {fit:?} vs {with:?}");
    }

    #[test]
    fn runs_merge_across_gap_samples_and_trim_their_ends() {
        // faces: 12 x (+1), gap, 30 x (-1) with one gap sample inside, gap, 30 x (+1), 2 x (-1)
        // (too short: dropped, so the +1 runs around it merge), 30 x (+1), gap, 10 x (-1) cut by
        // the end of the record.
        let mut l: Vec<i8> = Vec::new();
        l.extend(std::iter::repeat_n(1, 12));
        l.extend([0, 0, 0]);
        l.extend(std::iter::repeat_n(-1, 15));
        l.push(0);
        l.extend(std::iter::repeat_n(-1, 15));
        l.extend([0, 0]);
        l.extend(std::iter::repeat_n(1, 30));
        l.extend([-1, -1]);
        l.extend(std::iter::repeat_n(1, 30));
        l.extend([0, 0]);
        l.extend(std::iter::repeat_n(-1, 10));
        let runs = engaged_runs(&l, 4);
        let faces: Vec<i8> = runs.iter().map(|r| r.face).collect();
        assert_eq!(faces, vec![1, -1, 1, -1]);
        // the first run is cut by the record: only its transition end is trimmed (typical span
        // 31 samples -> 5), the interior -1 run loses a sixth of its 30-sample span at each end
        assert_eq!(runs[0].central, (0..=6).collect::<Vec<_>>());
        assert_eq!(runs[1].central.first(), Some(&(15 + 5)));
        assert_eq!(runs[1].central.last(), Some(&(15 + 30 - 5)));
        assert!(!runs[1].central.contains(&30));
        // the merged +1 run spans 64 samples (two dropped -1 samples inside)
        let r2 = &runs[2].central;
        assert!(r2.len() > 30 && !r2.iter().any(|i| l[*i] != 1), "{r2:?}");
    }
}
