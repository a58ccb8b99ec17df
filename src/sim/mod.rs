//! Quarter-car and bench simulation from exported parameters: `benchproc simulate`.
//! The quarter car of thesis ch. 3 (CMI eq. 3.52, VMI eq. 3.136), its metrics, CSV/SVG output.

pub mod bench;
pub mod integrate;
pub mod lti;
pub mod params_file;
pub mod plot;
pub mod quarter_car;

use crate::cli::{GlobalOpts, Outcome};
use crate::runname::Config;
use anyhow::{Context, bail};
use params_file::{ExportedParams, read_params_file};
use quarter_car::{
    Device, DeviceLosses, Flywheel, Metrics, QuarterCar, RoadInput, SimOptions, Vehicle, VmiForm, combine,
};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Simulate the quarter car (thesis ch. 3) or the bench from an exported parameter file.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    #[command(subcommand)]
    pub what: SimulateCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimulateCommand {
    QuarterCar(QuarterCarArgs),
    Bench(BenchArgs),
}

/// Which road inputs to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputKind {
    Zero,
    Impulse,
    Sine,
}

/// Ideal inerter or the fitted non-ideal device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// The ideal inerter of eq. 3.52 / 3.136: inertance only.
    Ideal,
    /// Add the fitted damping c, friction f, series stiffness k_e and backlash from the file.
    Fitted,
}

/// The 2-DOF quarter car with the flywheel device (thesis eq. 3.52 CMI, eq. 3.136 VMI): weighted r.m.s.
/// body acceleration a_w, road-handling index eta_w and suspension deflection D_w per body mass, and
/// J_1..J_3 combined over the inputs, as CSV and SVG (thesis Figures 3.14-3.27).
///
/// Example: `benchproc simulate quarter-car --params CF.toml --params VF.toml --m2 250:350:10 --out sim/`
#[derive(Debug, clap::Args)]
pub struct QuarterCarArgs {
    /// Parameter file(s) (`schema = "benchproc-params/3"`, `/2` and `/1` still read); give a CF and a VF file to compare CMI and VMI.
    #[arg(long, required = true, value_name = "FILE")]
    pub params: Vec<PathBuf>,
    /// Road input(s); default all three (zero input, impulse, sine).
    #[arg(long, value_enum, value_name = "KIND")]
    pub input: Vec<InputKind>,
    /// Body masses m_2 in kg: a value, or START:STOP:STEP.
    #[arg(long, default_value = "250:350:10", value_name = "RANGE")]
    pub m2: String,
    /// Directory for the CSV tables and SVG figures (created); without it only the summary is printed.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Ideal inerter, or the fitted c, f, k_e and backlash of the file.
    #[arg(long, value_enum, default_value = "ideal")]
    pub device: DeviceKind,
    /// Form of the VMI equations: model.md's (physical) or eq. 3.136 as printed (thesis).
    #[arg(long, value_enum, default_value = "physical")]
    pub vmi_form: VmiForm,
    /// Wheel (unsprung) mass m_1, kg.
    #[arg(long, default_value_t = 30.0)]
    pub m1: f64,
    /// Tyre stiffness k_1, N/m.
    #[arg(long, default_value_t = 1e5)]
    pub k1: f64,
    /// Suspension spring k_2, N/m.
    #[arg(long, default_value_t = 8e4)]
    pub k2: f64,
    /// Tyre damping c_1, N s/m.
    #[arg(long, default_value_t = 1000.0)]
    pub c1: f64,
    /// Suspension damper c_2, N s/m.
    #[arg(long, default_value_t = 4000.0)]
    pub c2: f64,
    /// Horizon T of the r.m.s. integrals (eq. 3.112), s. The thesis does not state it; 5 s
    /// reproduces its CMI zero-input a_w and D_w (Tables 3.3, 3.9) within a few per cent.
    #[arg(long, default_value_t = 5.0)]
    pub duration_s: f64,
    /// Largest integration step, s (the eigenvalue rule may choose a smaller one).
    #[arg(long, default_value_t = 1e-3)]
    pub max_step_s: f64,
    /// Zero input: initial body displacement, m.
    #[arg(long, default_value_t = 0.03)]
    pub initial_body_m: f64,
    /// Impulse: height of the half-sine road bump, m (Figure 3.16 gives no numbers).
    #[arg(long, default_value_t = 0.05)]
    pub impulse_height_m: f64,
    /// Impulse: duration of the bump, s.
    #[arg(long, default_value_t = 0.05)]
    pub impulse_duration_s: f64,
    /// Sine: road amplitude, m (eq. 3.142).
    #[arg(long, default_value_t = 0.02)]
    pub sine_amplitude_m: f64,
    /// Sine: road frequency, Hz (eq. 3.140: 10 m/s over 4 m = 2.5 Hz).
    #[arg(long, default_value_t = 2.5)]
    pub sine_frequency_hz: f64,
}

/// The one-DOF bench model driven by a chosen excitation (to compare a measured take with the prediction).
///
/// Example: `benchproc simulate bench --params CF.toml --wave sin --amplitude-mm 8 --frequency-hz 2`
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Parameter file (`schema = "benchproc-params/3"`, `/2` and `/1` still read).
    #[arg(long, value_name = "FILE")]
    pub params: PathBuf,
    /// Excitation wave form.
    #[arg(long, value_parser = ["sin", "tri"])]
    pub wave: String,
    /// Displacement amplitude, mm.
    #[arg(long)]
    pub amplitude_mm: f64,
    /// Excitation frequency, Hz.
    #[arg(long)]
    pub frequency_hz: f64,
    /// Number of cycles.
    #[arg(long, default_value_t = 10)]
    pub cycles: u32,
    /// Output CSV of time, displacement and predicted force.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

pub fn run_cli(args: SimulateArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    match args.what {
        SimulateCommand::QuarterCar(a) => run_quarter_car(a, g),
        SimulateCommand::Bench(a) => bench::run_bench(a, g),
    }
}

/// Parse `250:350:10` or `300` into body masses.
pub fn parse_mass_range(s: &str) -> anyhow::Result<Vec<f64>> {
    let parts: Vec<&str> = s.split(':').collect();
    let num = |p: &str| -> anyhow::Result<f64> {
        let v: f64 = p.trim().parse().with_context(|| format!("--m2 {s:?}: {p:?} is not a number"))?;
        if !(v.is_finite() && v > 0.0) {
            bail!("--m2 {s:?}: masses must be positive");
        }
        Ok(v)
    };
    match parts.as_slice() {
        [one] => Ok(vec![num(one)?]),
        [a, b, step] => {
            let (a, b, step) = (num(a)?, num(b)?, num(step)?);
            if b < a {
                bail!("--m2 {s:?}: STOP must not be below START");
            }
            let n = ((b - a) / step + 1e-9).floor() as usize;
            if n > 10_000 {
                bail!("--m2 {s:?}: more than 10000 masses");
            }
            Ok((0..=n).map(|i| a + i as f64 * step).collect())
        }
        _ => bail!("--m2 {s:?}: expected a mass or START:STOP:STEP (e.g. 250:350:10)"),
    }
}

/// One simulated configuration: label, source file, and the device built from it.
#[derive(Debug, Clone)]
pub struct Case {
    pub label: String,
    pub params_file: PathBuf,
    pub device: Device,
}

/// Build the device of a parameter file: constant `b` for CF/VFMax/VFMin, the slider model (or
/// the quasi-static `b(omega)` table) for VF; with `Fitted`, the fitted losses.
pub fn device_from_params(p: &ExportedParams, kind: DeviceKind, form: VmiForm) -> anyhow::Result<Device> {
    let flywheel = match (p.config, &p.vmi, &p.inertance_table) {
        (Config::VF, Some(v), _) => {
            Flywheel::Variable { vmi: v.to_model(), transmission_rad_per_m: p.transmission_rad_per_m, form }
        }
        (Config::VF, None, Some(t)) => Flywheel::Table {
            omega_rad_per_s: t.omega_rad_per_s.clone(),
            inertance_kg: t.inertance_kg.clone(),
            transmission_rad_per_m: p.transmission_rad_per_m,
        },
        _ => Flywheel::Constant {
            inertance_kg: p.inertance_kg.as_ref().context("no inertance b in the parameter file")?.value,
        },
    };
    let losses = match kind {
        DeviceKind::Ideal => None,
        DeviceKind::Fitted => Some(DeviceLosses {
            damping_ns_per_m: p.damping_ns_per_m.as_ref().map_or(0.0, |e| e.value),
            friction_n: p.friction_n.as_ref().map_or(0.0, |e| e.value),
            series_stiffness_n_per_m: p.series_stiffness_n_per_m.as_ref().map(|e| e.value),
            backlash_half_m: p.backlash_m.as_ref().map_or(0.0, |e| 0.5 * e.value),
        }),
    };
    Ok(Device { flywheel, losses })
}

/// One row of the metrics table.
#[derive(Debug, Clone, Serialize)]
pub struct MetricRow {
    pub config: String,
    pub m2_kg: f64,
    pub input: String,
    #[serde(flatten)]
    pub metrics: Metrics,
    pub step_s: f64,
}

/// `J_1, J_2, J_3` of one configuration and mass over the inputs run (eq. 3.114-3.126).
#[derive(Debug, Clone, Serialize)]
pub struct CombinedRow {
    pub config: String,
    pub m2_kg: f64,
    pub j1_m_per_s2: f64,
    pub j2: f64,
    pub j3_m: f64,
}

/// Everything a quarter-car study produced.
#[derive(Debug, Clone, Serialize)]
pub struct Study {
    pub rows: Vec<MetricRow>,
    pub combined: Vec<CombinedRow>,
    #[serde(skip)]
    pub traces: Vec<(String, String, quarter_car::Trace)>,
}

/// Run every case x mass x input; traces are kept for the mass nearest `trace_mass_kg`.
pub fn run_study(
    cases: &[Case],
    vehicle: &Vehicle,
    masses: &[f64],
    inputs: &[RoadInput],
    opts: &SimOptions,
    trace_mass_kg: f64,
) -> anyhow::Result<Study> {
    let trace_mass =
        masses.iter().copied().min_by(|a, b| (a - trace_mass_kg).abs().total_cmp(&(b - trace_mass_kg).abs()));
    let jobs: Vec<(usize, f64, usize)> = (0..cases.len())
        .flat_map(|c| masses.iter().flat_map(move |&m| (0..inputs.len()).map(move |i| (c, m, i))))
        .collect();
    let results: Vec<anyhow::Result<(usize, f64, usize, quarter_car::Response)>> = jobs
        .par_iter()
        .map(|&(c, m, i)| {
            let car = QuarterCar { vehicle: Vehicle { body_mass_kg: m, ..*vehicle }, device: cases[c].device.clone() };
            let mut o = *opts;
            if Some(m) == trace_mass {
                o.trace_interval_s = Some(opts.duration_s / 2000.0);
            }
            let r = car.simulate(&inputs[i], &o).with_context(|| {
                format!("{} (m_2 = {m} kg, {} input)", cases[c].params_file.display(), inputs[i].name())
            })?;
            Ok((c, m, i, r))
        })
        .collect();
    let mut rows = Vec::new();
    let mut traces = Vec::new();
    for r in results {
        let (c, m, i, resp) = r?;
        if let Some(t) = resp.trace {
            traces.push((cases[c].label.clone(), inputs[i].name().to_string(), t));
        }
        rows.push(MetricRow {
            config: cases[c].label.clone(),
            m2_kg: m,
            input: inputs[i].name().into(),
            metrics: resp.metrics,
            step_s: resp.step_s,
        });
    }
    let mut combined = Vec::new();
    for case in cases {
        for &m in masses {
            let sel: Vec<&Metrics> =
                rows.iter().filter(|r| r.config == case.label && r.m2_kg == m).map(|r| &r.metrics).collect();
            combined.push(CombinedRow {
                config: case.label.clone(),
                m2_kg: m,
                j1_m_per_s2: combine(&sel.iter().map(|x| x.body_accel_rms_m_per_s2).collect::<Vec<_>>()),
                j2: combine(&sel.iter().map(|x| x.road_handling_rms).collect::<Vec<_>>()),
                j3_m: combine(&sel.iter().map(|x| x.deflection_rms_m).collect::<Vec<_>>()),
            });
        }
    }
    Ok(Study { rows, combined, traces })
}

/// The metrics table as CSV (one row per configuration, mass and input).
pub fn metrics_csv(rows: &[MetricRow]) -> String {
    let mut s = String::from("config,m2_kg,input,a_w_m_per_s2,eta_w,d_w_m,step_s\n");
    for r in rows {
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "{},{},{},{:.6e},{:.6e},{:.6e},{:.3e}",
            r.config, r.m2_kg, r.input, m.body_accel_rms_m_per_s2, m.road_handling_rms, m.deflection_rms_m, r.step_s
        );
    }
    s
}

/// `J_1..J_3` as CSV.
pub fn combined_csv(rows: &[CombinedRow]) -> String {
    let mut s = String::from("config,m2_kg,j1_m_per_s2,j2,j3_m\n");
    for r in rows {
        let _ = writeln!(s, "{},{},{:.6e},{:.6e},{:.6e}", r.config, r.m2_kg, r.j1_m_per_s2, r.j2, r.j3_m);
    }
    s
}

fn label_for(p: &ExportedParams, path: &Path, taken: &[Case]) -> String {
    let base = match p.config {
        Config::CF => "CMI".to_string(),
        Config::VF => "VMI".to_string(),
        c => c.as_str().to_string(),
    };
    if taken.iter().any(|c| c.label == base) {
        format!("{base} ({})", path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default())
    } else {
        base
    }
}

fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

fn run_quarter_car(a: QuarterCarArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let masses = parse_mass_range(&a.m2)?;
    let vehicle = Vehicle {
        wheel_mass_kg: a.m1,
        body_mass_kg: masses[0],
        tyre_stiffness_n_per_m: a.k1,
        spring_stiffness_n_per_m: a.k2,
        tyre_damping_ns_per_m: a.c1,
        damper_ns_per_m: a.c2,
    };
    let mut cases: Vec<Case> = Vec::new();
    for path in &a.params {
        let p = read_params_file(path)?;
        if a.device == DeviceKind::Fitted
            && p.damping_ns_per_m.is_none()
            && p.friction_n.is_none()
            && p.series_stiffness_n_per_m.is_none()
            && p.backlash_m.is_none()
            && !g.quiet
        {
            eprintln!(
                "benchproc: warning: {}: --device fitted, but the file has no c, f, k_e or backlash",
                path.display()
            );
        }
        let device = device_from_params(&p, a.device, a.vmi_form).with_context(|| path.display().to_string())?;
        let label = label_for(&p, path, &cases);
        cases.push(Case { label, params_file: path.clone(), device });
    }
    let kinds =
        if a.input.is_empty() { vec![InputKind::Zero, InputKind::Impulse, InputKind::Sine] } else { a.input.clone() };
    let inputs: Vec<RoadInput> = kinds
        .iter()
        .map(|k| match k {
            InputKind::Zero => RoadInput::Zero { body_initial_m: a.initial_body_m },
            InputKind::Impulse => RoadInput::Impulse { height_m: a.impulse_height_m, duration_s: a.impulse_duration_s },
            InputKind::Sine => RoadInput::Sine {
                amplitude_m: a.sine_amplitude_m,
                angular_frequency_rad_per_s: 2.0 * std::f64::consts::PI * a.sine_frequency_hz,
            },
        })
        .collect();
    if let RoadInput::Impulse { duration_s, height_m } =
        inputs.iter().find(|i| i.name() == "impulse").copied().unwrap_or(RoadInput::Zero { body_initial_m: 0.0 })
        && !(duration_s > 0.0 && height_m.is_finite())
    {
        bail!("--impulse-duration-s must be positive and --impulse-height-m finite");
    }
    let opts =
        SimOptions { duration_s: a.duration_s, max_step_s: a.max_step_s, fixed_step_s: None, trace_interval_s: None };
    let pb = crate::progress::bar((cases.len() * masses.len() * inputs.len()) as u64, "simulate", g.quiet);
    let study = run_study(&cases, &vehicle, &masses, &inputs, &opts, 300.0)?;
    pb.finish_and_clear();
    let mut written = Vec::new();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let p = dir.join("quarter_car_metrics.csv");
        write_atomic(&p, &metrics_csv(&study.rows))?;
        written.push(p);
        let p = dir.join("quarter_car_combined.csv");
        write_atomic(&p, &combined_csv(&study.combined))?;
        written.push(p);
        written.extend(plot::write_figures(dir, &study, &inputs)?);
    }
    if g.json {
        #[derive(Serialize)]
        struct Summary<'a> {
            vehicle: &'a Vehicle,
            device: DeviceKind,
            duration_s: f64,
            inputs: &'a [RoadInput],
            rows: &'a [MetricRow],
            combined: &'a [CombinedRow],
            written: Vec<String>,
        }
        let s = Summary {
            vehicle: &vehicle,
            device: a.device,
            duration_s: a.duration_s,
            inputs: &inputs,
            rows: &study.rows,
            combined: &study.combined,
            written: written.iter().map(|p| p.display().to_string()).collect(),
        };
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else if !g.quiet {
        print!("{}", text_table(&study));
        for p in &written {
            println!("wrote {}", p.display());
        }
    }
    Ok(Outcome::Clean)
}

/// Human summary: per input, one line per mass with every configuration's three metrics.
pub fn text_table(study: &Study) -> String {
    let mut s = String::new();
    let mut configs: Vec<&str> = study.rows.iter().map(|r| r.config.as_str()).collect();
    configs.dedup();
    configs.sort();
    configs.dedup();
    let mut inputs: Vec<&str> = Vec::new();
    for r in &study.rows {
        if !inputs.contains(&r.input.as_str()) {
            inputs.push(&r.input);
        }
    }
    let mut masses: Vec<f64> = study.rows.iter().map(|r| r.m2_kg).collect();
    masses.sort_by(f64::total_cmp);
    masses.dedup();
    for input in inputs {
        let _ = write!(s, "{input} input\n{:>8}", "m2 [kg]");
        for c in &configs {
            let _ = write!(s, " | {:>10} {:>8} {:>8}", format!("{c} a_w"), "eta_w", "D_w [m]");
        }
        s.push('\n');
        for &m in &masses {
            let _ = write!(s, "{m:>8}");
            for c in &configs {
                match study.rows.iter().find(|r| r.config == *c && r.input == input && r.m2_kg == m) {
                    Some(r) => {
                        let x = &r.metrics;
                        let _ = write!(
                            s,
                            " | {:>10.4} {:>8.4} {:>8.4}",
                            x.body_accel_rms_m_per_s2, x.road_handling_rms, x.deflection_rms_m
                        );
                    }
                    None => s.push_str(" |          -        -        -"),
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mass_ranges() {
        assert_eq!(parse_mass_range("250:350:10").unwrap().len(), 11);
        assert_eq!(parse_mass_range("300").unwrap(), vec![300.0]);
        assert!(parse_mass_range("350:250:10").is_err());
        assert!(parse_mass_range("a:b").unwrap_err().to_string().contains("START:STOP:STEP"));
        assert!(parse_mass_range("-3").is_err());
    }
}
