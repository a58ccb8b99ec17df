//! `benchproc simulate bench`: the one-DOF bench model (the same code `synth` uses) driven by a
//! chosen excitation from exported parameters, to set a model prediction beside a measured take.

use anyhow::Context;
use serde::Serialize;
use std::io::Write;

use super::BenchArgs;
use super::params_file::{ExportedParams, read_params_file};
use crate::cli::{GlobalOpts, Outcome};
use crate::model::bench::simulate_bench;
use crate::model::excitation::Excitation;
use crate::model::{DeviceParams, VmiParams};
use crate::rig::RigConstants;
use crate::runname::Wave;

/// Stiffness standing for a rigid coupling, N/m: the bench simulator's L-stable steps turn the
/// series mode far above the sampling rate into its quasi-static limit (`model::bench`).
pub const RIGID_N_PER_M: f64 = 1e12;

/// The bench device an exported file describes, with notes on what had to be assumed.
///
/// * Friction: the file carries the total `f` and the flywheel's share of it, `f_w = share f`,
///   `f_m = (1 - share) f`: the measured share (`[device.friction_share]`, schema `/3`) where the
///   fit determined it, else the share the fit assumed (`[assumptions]`, schema `/2` and `/3`).
///   Without either (schema `/1`) all of it goes to the motor side. Engaged, the split does not
///   change the force; inside the backlash gap it decides how fast the coasting flywheel slows
///   down, and so when and how hard the faces meet again.
/// * Series stiffness: without one (the file states it as not identified, or says nothing) the
///   coupling is rigid, and a note says so.
/// * Backlash: with a rigid coupling a closing gap is an impulse the data never showed, so the
///   backlash is then left out (and said so).
pub fn device_from_export(p: &ExportedParams) -> anyhow::Result<(DeviceParams, Vec<String>)> {
    let mut notes = Vec::new();
    let vmi: Option<VmiParams> = p.vmi.as_ref().map(|v| v.to_model());
    let g2 = p.transmission_rad_per_m.powi(2);
    let inertance_kg = match (&p.inertance_kg, &vmi) {
        (Some(b), _) => b.value,
        (None, Some(v)) => v.inertia_kg_m2(v.gamma_min_m) * g2,
        (None, None) => anyhow::bail!("the parameter file gives neither an inertance nor a VMI flywheel description"),
    };
    let why = |key: &str| {
        p.not_identified
            .get(key)
            .map_or_else(|| "the file gives no value".to_string(), |w| format!("not identified: {w}"))
    };
    let friction_n = p.friction_n.as_ref().map_or(0.0, |e| e.value);
    let measured = p.flywheel_friction_share.as_ref().map(|e| e.value);
    let share = match measured.or(p.assumptions.flywheel_friction_share) {
        Some(s) => s,
        None => {
            if friction_n > 0.0 && p.backlash_m.as_ref().is_some_and(|b| b.value > 0.0) {
                notes.push("the file does not record how the friction splits between motor and flywheel: all of it put on the motor side".into());
            }
            0.0
        }
    };
    let series_stiffness_n_per_m = match &p.series_stiffness_n_per_m {
        Some(k) => k.value,
        None => {
            notes.push(format!("series stiffness k_e: {}; simulated with a rigid coupling", why("k_e")));
            RIGID_N_PER_M
        }
    };
    let backlash_half_m = match (&p.backlash_m, &p.series_stiffness_n_per_m) {
        (Some(b), Some(_)) => b.value / 2.0,
        (Some(b), None) if b.value > 0.0 => {
            notes.push(format!(
                "the file gives a backlash of {:.3} mm but no series stiffness: simulated rigid and without the gap",
                b.value * 1e3
            ));
            0.0
        }
        (Some(_), None) => 0.0,
        (None, _) => {
            if p.not_identified.contains_key("backlash") {
                notes.push(format!("backlash: {}; simulated without the gap", why("backlash")));
            }
            0.0
        }
    };
    let device = DeviceParams {
        inertance_kg,
        damping_ns_per_m: p.damping_ns_per_m.as_ref().map_or(0.0, |e| e.value),
        motor_friction_n: friction_n * (1.0 - share),
        flywheel_friction_n: friction_n * share,
        series_stiffness_n_per_m,
        backlash_half_m,
        load_cell_offset_n: 0.0,
        vmi,
    };
    device.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok((device, notes))
}

/// What one bench simulation gave.
#[derive(Debug, Clone, Serialize)]
pub struct BenchSummary {
    pub config: String,
    pub wave: String,
    pub amplitude_mm: f64,
    pub frequency_hz: f64,
    pub cycles: u32,
    pub samples: usize,
    /// Largest and smallest force over the last cycle, N.
    pub force_max_n: f64,
    pub force_min_n: f64,
    /// Energy dissipated over the last cycle (F-S loop area), J.
    pub energy_last_cycle_j: f64,
    pub out: Option<String>,
}

pub fn run_bench(a: BenchArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let p = read_params_file(&a.params)?;
    let (device, notes) = device_from_export(&p).with_context(|| format!("parameter file {}", a.params.display()))?;
    if !g.quiet {
        for n in &notes {
            eprintln!("benchproc: warning: {}: {n}", a.params.display());
        }
    }
    if !(a.amplitude_mm > 0.0 && a.amplitude_mm.is_finite()) {
        anyhow::bail!("--amplitude-mm must be a positive number, got {}", a.amplitude_mm);
    }
    if !(a.frequency_hz > 0.0 && a.frequency_hz.is_finite()) {
        anyhow::bail!("--frequency-hz must be a positive number, got {}", a.frequency_hz);
    }
    if a.cycles == 0 {
        anyhow::bail!("--cycles must be at least 1");
    }
    let wave = Wave::parse(&a.wave).context("--wave must be sin or tri")?;
    // Only G = A/n enters the model: keep the default motor and scale the area to the file's G.
    let defaults = RigConstants::default();
    let rig =
        RigConstants { piston_area_m2: p.transmission_rad_per_m * defaults.motor_displacement_m3_per_rad, ..defaults };
    let dt = 1.0 / rig.mts_rate_hz;
    let exc = Excitation {
        wave,
        amplitude_m: a.amplitude_mm * 1e-3,
        frequency_hz: a.frequency_hz,
        cycles: a.cycles,
        start_s: 0.0,
    };
    let n = (exc.end_s() / dt).round() as usize + 1;
    let s = exc.sample(dt, n);
    let resp = simulate_bench(&device, &rig, dt, &s);

    // Last full cycle: extremes and the loop area (trapezoidal sum of F dS).
    let per = ((1.0 / a.frequency_hz) / dt).round() as usize;
    let from = n.saturating_sub(per + 1);
    let (mut fmax, mut fmin, mut energy) = (f64::NEG_INFINITY, f64::INFINITY, 0.0);
    for i in from..n {
        fmax = fmax.max(resp.force_n[i]);
        fmin = fmin.min(resp.force_n[i]);
        if i > from {
            energy += 0.5 * (resp.force_n[i] + resp.force_n[i - 1]) * (s[i] - s[i - 1]);
        }
    }
    if let Some(out) = &a.out {
        let file = std::fs::File::create(out).with_context(|| format!("cannot write {}", out.display()))?;
        let mut w = std::io::BufWriter::new(file);
        writeln!(w, "t_s,displacement_m,force_n,inertance_kg")?;
        for (i, ((s, f), b)) in s.iter().zip(&resp.force_n).zip(&resp.inertance_kg).enumerate() {
            writeln!(w, "{},{},{},{}", i as f64 * dt, s, f, b)?;
        }
        w.flush()?;
    }
    let summary = BenchSummary {
        config: p.config.to_string(),
        wave: wave.to_string(),
        amplitude_mm: a.amplitude_mm,
        frequency_hz: a.frequency_hz,
        cycles: a.cycles,
        samples: n,
        force_max_n: fmax,
        force_min_n: fmin,
        energy_last_cycle_j: energy,
        out: a.out.as_ref().map(|p| p.display().to_string()),
    };
    if g.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !g.quiet {
        println!(
            "simulate bench: {} {}{} mm {} Hz, {} cycles: force {:.1} .. {:.1} N over the last cycle, {:.3} J dissipated per cycle",
            summary.config, summary.wave, a.amplitude_mm, a.frequency_hz, a.cycles, fmin, fmax, energy
        );
    }
    Ok(Outcome::Clean)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::params_file::tests::sample_cf;

    #[test]
    fn friction_split_and_stiffness_come_from_the_file() {
        // sample_cf: f = 42 N with an assumed flywheel share of 0.15, k_e = 2.4e6, 2 delta = 0.25 mm.
        let (d, notes) = device_from_export(&sample_cf()).unwrap();
        assert!((d.flywheel_friction_n - 6.3).abs() < 1e-12 && (d.motor_friction_n - 35.7).abs() < 1e-12, "{d:?}");
        assert_eq!((d.series_stiffness_n_per_m, d.backlash_half_m), (2.4e6, 0.125e-3));
        assert!(notes.is_empty(), "{notes:?}");
    }

    #[test]
    fn missing_stiffness_is_rigid_and_said_so() {
        let mut p = sample_cf();
        p.series_stiffness_n_per_m = None;
        p.not_identified.insert("k_e".into(), "none of the 3 good takes determines it".into());
        let (d, notes) = device_from_export(&p).unwrap();
        assert_eq!((d.series_stiffness_n_per_m, d.backlash_half_m), (RIGID_N_PER_M, 0.0));
        assert!(
            notes.iter().any(|n| n.contains("k_e: not identified: none of the 3") && n.contains("rigid")),
            "{notes:?}"
        );
        assert!(notes.iter().any(|n| n.contains("backlash of 0.250 mm")), "{notes:?}");
        // A schema /1 file: no recorded split, all friction at the motor, and a note (the gap is used).
        let mut p = sample_cf();
        p.assumptions.flywheel_friction_share = None;
        let (d, notes) = device_from_export(&p).unwrap();
        assert_eq!((d.motor_friction_n, d.flywheel_friction_n), (42.0, 0.0));
        assert!(notes.iter().any(|n| n.contains("motor side")), "{notes:?}");
        // Measured (schema /3): the measured share, also over an assumption given beside it.
        let mut p = crate::sim::params_file::tests::sample_cf_measured();
        for assumed in [None, Some(0.15)] {
            p.assumptions.flywheel_friction_share = assumed;
            let (d, notes) = device_from_export(&p).unwrap();
            // f = 42 N, share 0.1667: f_w = 7.0014 N, f_m = 34.9986 N.
            assert!((d.flywheel_friction_n - 7.0014).abs() < 1e-12, "{d:?}");
            assert!((d.motor_friction_n - 34.9986).abs() < 1e-12, "{d:?}");
            assert!(notes.is_empty(), "{notes:?}");
        }
        // Backlash not identified: without the gap, and said so.
        let mut p = sample_cf();
        p.backlash_m = None;
        p.not_identified.insert("backlash".into(), "no encoder take".into());
        let (d, notes) = device_from_export(&p).unwrap();
        assert_eq!(d.backlash_half_m, 0.0);
        assert!(notes.iter().any(|n| n.contains("backlash: not identified: no encoder take")), "{notes:?}");
    }
}
