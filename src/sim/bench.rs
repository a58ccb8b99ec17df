//! `benchproc simulate bench`: the one-DOF bench model (the same code `synth` uses) driven by a
//! chosen excitation from exported parameters, to set a model prediction beside a measured take.

use anyhow::Context;
use serde::Serialize;
use std::io::Write;

use super::params_file::{ExportedParams, read_params_file};
use super::BenchArgs;
use crate::cli::{GlobalOpts, Outcome};
use crate::model::bench::simulate_bench;
use crate::model::excitation::Excitation;
use crate::model::{DeviceParams, VmiParams};
use crate::rig::RigConstants;
use crate::runname::Wave;

/// The bench device an exported file describes, with notes on what had to be assumed. The file
/// carries the total friction `f` only: it is put on the motor side (`f_m = f`, `f_w = 0`), the
/// same force while engaged (the split only matters inside the backlash gap). Without a series
/// stiffness the device is rigid, and a backlash gap closing on a rigid coupling is an impulse
/// the data never showed, so the backlash is then left out (and said so).
pub fn device_from_export(p: &ExportedParams) -> anyhow::Result<(DeviceParams, Vec<String>)> {
    let mut notes = Vec::new();
    let vmi: Option<VmiParams> = p.vmi.as_ref().map(|v| v.to_model());
    let g2 = p.transmission_rad_per_m.powi(2);
    let inertance_kg = match (&p.inertance_kg, &vmi) {
        (Some(b), _) => b.value,
        (None, Some(v)) => v.inertia_kg_m2(v.gamma_min_m) * g2,
        (None, None) => anyhow::bail!("the parameter file gives neither an inertance nor a VMI flywheel description"),
    };
    let device = DeviceParams {
        inertance_kg,
        damping_ns_per_m: p.damping_ns_per_m.as_ref().map_or(0.0, |e| e.value),
        motor_friction_n: p.friction_n.as_ref().map_or(0.0, |e| e.value),
        flywheel_friction_n: 0.0,
        series_stiffness_n_per_m: p.series_stiffness_n_per_m.as_ref().map_or(1e12, |e| e.value),
        backlash_half_m: match (&p.backlash_m, &p.series_stiffness_n_per_m) {
            (Some(b), Some(_)) => b.value / 2.0,
            (Some(b), None) if b.value > 0.0 => {
                notes.push(format!(
                    "the file gives a backlash of {:.3} mm but no series stiffness: simulated rigid and without the gap",
                    b.value * 1e3
                ));
                0.0
            }
            _ => 0.0,
        },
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
    let rig = RigConstants {
        piston_area_m2: p.transmission_rad_per_m * defaults.motor_displacement_m3_per_rad,
        ..defaults
    };
    let dt = 1.0 / rig.mts_rate_hz;
    let exc = Excitation { wave, amplitude_m: a.amplitude_mm * 1e-3, frequency_hz: a.frequency_hz, cycles: a.cycles, start_s: 0.0 };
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
