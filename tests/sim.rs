//! Integration tests of the quarter-car simulator: white-noise responses against the H2 norms of
//! the Lyapunov equation, step convergence, and the `simulate` command end to end.

use crate::common::{bin, root};
use benchproc::model::VmiParams;
use benchproc::sim::lti::{Groups, cmi_state_space};
use benchproc::sim::quarter_car::{
    Device, DeviceLosses, Flywheel, IA, ID, IE, N, QuarterCar, RoadInput, SimOptions, V1, V2, Vehicle, VmiForm, X1, X2,
};
use nalgebra::DMatrix;
use std::process::Command;

fn cmi(body_kg: f64, b: f64, c1: f64) -> QuarterCar {
    QuarterCar {
        vehicle: Vehicle { body_mass_kg: body_kg, tyre_damping_ns_per_m: c1, ..Vehicle::default() },
        device: Device { flywheel: Flywheel::Constant { inertance_kg: b }, losses: None },
    }
}

/// The simulator's own one-step map in stationary coordinates `z = [x1 - xg, x2 - x1, x1', x2']`
/// with the road velocity `u` held over the step: `z_{k+1} = F z_k + G u_k`, probed through
/// `QuarterCar::step` (so it is the integrator's map, not the exact exponential).
fn step_map(car: &QuarterCar, h: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let to_abs = |z: &[f64; 4]| {
        let mut x = [0.0; N];
        x[X1] = z[0];
        x[X2] = z[0] + z[1];
        x[V1] = z[2];
        x[V2] = z[3];
        x
    };
    let to_rel = |x: &[f64; N], xg: f64| [x[X1] - xg, x[X2] - x[X1], x[V1], x[V2]];
    let mut f = DMatrix::zeros(4, 4);
    for j in 0..4 {
        let mut z = [0.0; 4];
        z[j] = 1.0;
        let next = car.step(0.0, &to_abs(&z), h, &|_| (0.0, 0.0));
        let r = to_rel(&next, 0.0);
        for i in 0..4 {
            f[(i, j)] = r[i];
        }
    }
    let next = car.step(0.0, &to_abs(&[0.0; 4]), h, &|t| (t, 1.0)); // u = 1: x_g = t
    let r = to_rel(&next, h);
    let g = DMatrix::from_column_slice(4, 1, &r);
    (f, g)
}

#[test]
fn simulated_white_noise_covariance_matches_the_h2_norms() {
    // Road velocity white with unit intensity; the simulator holds it over each step, u_k ~ N(0, 1/h).
    // Stationary covariance of the simulated process: P = F P F^T + G G^T / h (exact for the
    // simulated sequence). Its output variances must equal ||H_i||^2 from A P + P A^T + B B^T = 0.
    for (m2, b, h) in [(300.0, 365.0, 1e-3), (300.0, 365.0, 1e-4), (250.0, 679.5, 1e-4), (350.0, 100.0, 1e-4)] {
        let car = cmi(m2, b, 0.0);
        let (f, g) = step_map(&car, h);
        let q = &g * g.transpose() / h;
        let p = benchproc::sim::lti::discrete_lyapunov(&f, &q).unwrap();
        let ss = cmi_state_space(&car.vehicle, b);
        let norms = ss.h2_norms().unwrap();
        // body acceleration from the simulator's right-hand side (c_1 = 0: no feed-through)
        let mut c_acc = DMatrix::zeros(1, 4);
        for j in 0..4 {
            let mut z = [0.0; 4];
            z[j] = 1.0;
            let mut x = [0.0; N];
            x[X1] = z[0];
            x[X2] = z[0] + z[1];
            x[V1] = z[2];
            x[V2] = z[3];
            c_acc[(0, j)] = car.rhs(&x, 0.0, 0.0)[V2];
        }
        let var_acc = (&c_acc * &p * c_acc.transpose())[(0, 0)];
        let sim = [var_acc.sqrt(), p[(0, 0)].sqrt(), p[(1, 1)].sqrt()];
        let gr = Groups::of(&car.vehicle, b);
        let closed = [gr.h1_norm_closed_form(true), gr.h2_norm_closed_form(), gr.h3_norm_corrected()];
        for i in 0..3 {
            let rel = (sim[i] - norms[i]).abs() / norms[i];
            eprintln!("m2={m2} b={b} h={h} output {i}: simulated {:.6} Lyapunov {:.6} rel {rel:.2e}", sim[i], norms[i]);
            assert!(rel < 0.01, "m2={m2} b={b} output {i}: simulated {} vs Lyapunov {} ({rel:.2e})", sim[i], norms[i]);
            let rel_cf = (closed[i] - norms[i]).abs() / norms[i];
            assert!(rel_cf < 1e-9, "closed form {i}: {} vs {}", closed[i], norms[i]);
        }
    }
}

/// SplitMix64 and Box-Muller: a fixed-seed normal stream, enough for a Monte Carlo check.
struct Normal(u64, Option<f64>);
impl Normal {
    fn next_u01(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn sample(&mut self) -> f64 {
        if let Some(v) = self.1.take() {
            return v;
        }
        let (u1, u2) = (self.next_u01(), self.next_u01());
        let r = (-2.0 * u1.ln()).sqrt();
        let t = 2.0 * std::f64::consts::PI * u2;
        self.1 = Some(r * t.sin());
        r * t.cos()
    }
}

#[test]
fn monte_carlo_white_noise_response_matches_the_h2_norms() {
    // 12000 s of white road velocity (fixed seed) through the simulator's own stepping: the time
    // averages the simulator accumulates for a_w, eta_w and D_w estimate ||H_1||, ||H_2|| scaled by
    // k_1/((m_1+m_2) g), and ||H_3||. Statistical 1-sigma of an r.m.s. over T = 12000 s with ~0.05-0.15 s
    // correlation time is ~0.2-0.3 % (D_w, the slow body mode, the worst), so 1 % is a >3-sigma bound.
    let (m2, b) = (300.0, 365.0);
    let car = cmi(m2, b, 0.0);
    let norms = cmi_state_space(&car.vehicle, b).h2_norms().unwrap();
    let h: f64 = 1e-3;
    let steps = 12_000_000usize;
    let mut rng = Normal(20261213, None);
    let mut x = [0.0; N];
    let mut xg = 0.0;
    let warmup = 5000;
    let mut start = [0.0; N];
    for k in 0..steps {
        if k == warmup {
            start = x;
        }
        let u = rng.sample() / h.sqrt();
        let (t0, xg0) = (k as f64 * h, xg);
        x = car.step(t0, &x, h, &move |t| (xg0 + u * (t - t0), u));
        xg += u * h;
    }
    let span = (steps - warmup) as f64 * h;
    let scale = car.vehicle.tyre_stiffness_n_per_m / ((car.vehicle.wheel_mass_kg + m2) * 9.81);
    let got = [
        ((x[IA] - start[IA]) / span).sqrt(),
        ((x[IE] - start[IE]) / span).sqrt() / scale,
        ((x[ID] - start[ID]) / span).sqrt(),
    ];
    for i in 0..3 {
        let rel = (got[i] - norms[i]).abs() / norms[i];
        eprintln!("output {i}: Monte Carlo {:.6} H2 norm {:.6} rel {rel:.2e}", got[i], norms[i]);
        assert!(rel < 0.01, "output {i}: Monte Carlo {} vs H2 norm {} ({rel:.2e})", got[i], norms[i]);
    }
}

fn thesis_vmi(form: VmiForm) -> QuarterCar {
    QuarterCar {
        vehicle: Vehicle::default(),
        device: Device {
            flywheel: Flywheel::Variable {
                vmi: VmiParams {
                    j0_kg_m2: 2.3517e-4,
                    slider_mass_total_kg: 0.56,
                    spring_n_per_m: 2000.0,
                    spring_rest_m: 0.03,
                    slider_damping_ns_per_m: 24.0,
                    gamma_min_m: 0.01,
                    gamma_max_m: 0.035,
                },
                transmission_rad_per_m: 962.13,
                form,
            },
            losses: None,
        },
    }
}

#[test]
fn metrics_converge_as_the_step_shrinks() {
    let sine = RoadInput::Sine { amplitude_m: 0.02, angular_frequency_rad_per_s: 5.0 * std::f64::consts::PI };
    let impulse = RoadInput::Impulse { height_m: 0.05, duration_s: 0.05 };
    let zero = RoadInput::Zero { body_initial_m: 0.03 };
    let mut fitted = cmi(300.0, 365.0, 1000.0);
    fitted.device.losses = Some(DeviceLosses {
        damping_ns_per_m: 800.0,
        friction_n: 40.0,
        series_stiffness_n_per_m: Some(2e6),
        backlash_half_m: 1e-4,
    });
    let cases = [
        ("CMI", cmi(300.0, 679.5, 1000.0)),
        ("VMI physical", thesis_vmi(VmiForm::Physical)),
        ("VMI thesis", thesis_vmi(VmiForm::Thesis)),
        ("CMI fitted", fitted),
    ];
    for (name, car) in &cases {
        for input in [zero, impulse, sine] {
            let chosen = car.simulate(&input, &SimOptions { duration_s: 2.0, ..Default::default() }).unwrap();
            let h0 = chosen.step_s;
            let run = |h: f64| {
                let m = car
                    .simulate(&input, &SimOptions { duration_s: 2.0, fixed_step_s: Some(h), ..Default::default() })
                    .unwrap()
                    .metrics;
                [m.body_accel_rms_m_per_s2, m.road_handling_rms, m.deflection_rms_m]
            };
            // the chosen step and two halvings, against a reference at an eighth of it
            let (a, b, c) = (run(h0), run(h0 / 2.0), run(h0 / 4.0));
            let reference = run(h0 / 8.0);
            for k in 0..3 {
                let e1 = (a[k] - reference[k]).abs();
                let e2 = (b[k] - reference[k]).abs();
                let e3 = (c[k] - reference[k]).abs();
                // errors shrink with the step (until they reach ~1e-7 relative, the level of the
                // slider-impact location and of the r.m.s. of a tiny difference), and at the chosen
                // step they are small
                let floor = 1e-7 * reference[k];
                assert!(
                    e3 <= e2 * 1.01 + floor && e2 <= e1 * 1.01 + floor,
                    "{name} {} metric {k}: {e1:e} {e2:e} {e3:e}",
                    input.name()
                );
                assert!(
                    e1 / reference[k] < 1e-5,
                    "{name} {} metric {k}: relative error {:e} at the chosen step {h0:e}",
                    input.name(),
                    e1 / reference[k]
                );
            }
        }
    }
}

fn write_bad_unit_file(dir: &std::path::Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(root().join("fixtures/thesis-ch3/CF.toml"))
        .unwrap()
        .replace("unit = \"kg\"", "unit = \"g\"");
    let p = dir.join("CF-grams.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn simulate_quarter_car_writes_tables_figures_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin())
        .args([
            "simulate",
            "quarter-car",
            "--json",
            "--m2",
            "250:350:50",
            "--input",
            "zero",
            "--input",
            "sine",
            "--params",
        ])
        .arg(root().join("fixtures/thesis-ch3/CF.toml"))
        .arg("--params")
        .arg(root().join("fixtures/thesis-ch3/VF.toml"))
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["rows"].as_array().unwrap().len(), 2 * 3 * 2);
    assert_eq!(v["combined"].as_array().unwrap().len(), 2 * 3);
    let csv = std::fs::read_to_string(dir.path().join("quarter_car_metrics.csv")).unwrap();
    assert!(csv.starts_with("config,m2_kg,input,a_w_m_per_s2,eta_w,d_w_m"));
    assert_eq!(csv.lines().count(), 1 + 12);
    assert!(csv.contains("\nCMI,300,zero,") && csv.contains("\nVMI,350,sine,"));
    // J over {zero, sine} from the two rows of the same table
    let row = |cfg: &str, input: &str| -> f64 {
        v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["config"] == cfg && r["input"] == input && r["m2_kg"] == 300.0)
            .unwrap()["body_accel_rms_m_per_s2"]
            .as_f64()
            .unwrap()
    };
    let j1 = v["combined"].as_array().unwrap().iter().find(|r| r["config"] == "CMI" && r["m2_kg"] == 300.0).unwrap()["j1_m_per_s2"]
        .as_f64()
        .unwrap();
    let expect = ((row("CMI", "zero").powi(2) + row("CMI", "sine").powi(2)) / 2.0).sqrt();
    assert!((j1 - expect).abs() < 1e-12 * expect);
    for f in ["a_w_zero.svg", "eta_w_sine.svg", "d_w_zero.svg", "response_zero.svg", "response_sine.svg", "j1.svg"] {
        let svg = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("<text") && svg.contains("<polyline"), "{f}");
        if f.starts_with("a_w") {
            assert!(svg.contains("CMI") && svg.contains("VMI"), "legend of {f}");
        }
    }
    // deterministic output
    let again = tempfile::tempdir().unwrap();
    let st = Command::new(bin())
        .args([
            "simulate",
            "quarter-car",
            "--quiet",
            "--m2",
            "250:350:50",
            "--input",
            "zero",
            "--input",
            "sine",
            "--params",
        ])
        .arg(root().join("fixtures/thesis-ch3/CF.toml"))
        .arg("--params")
        .arg(root().join("fixtures/thesis-ch3/VF.toml"))
        .arg("--out")
        .arg(again.path())
        .status()
        .unwrap();
    assert!(st.success());
    for f in ["quarter_car_metrics.csv", "a_w_zero.svg", "response_sine.svg"] {
        assert_eq!(std::fs::read(dir.path().join(f)).unwrap(), std::fs::read(again.path().join(f)).unwrap(), "{f}");
    }
}

#[test]
fn simulate_refuses_unknown_units_in_both_commands() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write_bad_unit_file(dir.path());
    let out = Command::new(bin()).args(["simulate", "quarter-car", "--params"]).arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("CF-grams.toml") && err.contains("device.b") && err.contains("\"g\""), "{err}");
    let out = Command::new(bin())
        .args(["simulate", "bench", "--wave", "sin", "--amplitude-mm", "8", "--frequency-hz", "2", "--params"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("CF-grams.toml") && err.contains("device.b"), "{err}");
}

#[test]
fn fitted_device_changes_the_response_and_converges_to_the_ideal_one() {
    // The thesis CF file plus fitted losses; with the losses tending to zero and k_e large the
    // fitted device must reproduce the ideal one, and with real losses it must differ. (Sine input:
    // released from a displaced body, an undamped stiff series spring rings at sqrt(k_e/m_1) and
    // adds to a_w whatever k_e is, which is physics, not a limit failure.)
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(root().join("fixtures/thesis-ch3/CF.toml")).unwrap();
    let with = |c: f64, f: f64, k: f64, backlash_mm: f64| {
        format!(
            "{base}\n[device.c]\nvalue = {c}\nunit = \"N s/m\"\n\n[device.f]\nvalue = {f}\nunit = \"N\"\n\n\
             [device.k_e]\nvalue = {k}\nunit = \"N/m\"\n\n[device.backlash]\nvalue = {backlash_mm}\nunit = \"mm\"\n"
        )
    };
    let run = |name: &str, text: &str, device: &str| -> f64 {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        let out = Command::new(bin())
            .args([
                "simulate",
                "quarter-car",
                "--json",
                "--m2",
                "300",
                "--input",
                "sine",
                "--device",
                device,
                "--params",
            ])
            .arg(&p)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["rows"][0]["body_accel_rms_m_per_s2"].as_f64().unwrap()
    };
    let ideal = run("ideal.toml", &base, "ideal");
    let near_ideal = run("near.toml", &with(0.0, 0.0, 1e9, 0.0), "fitted");
    let lossy = run("lossy.toml", &with(800.0, 40.0, 2e6, 0.5), "fitted");
    assert!((near_ideal - ideal).abs() / ideal < 1e-3, "{near_ideal} vs {ideal}");
    assert!((lossy - ideal).abs() / ideal > 0.05, "{lossy} vs {ideal}");
    // the same lossy file simulated as ideal ignores the losses
    assert_eq!(run("lossy2.toml", &with(800.0, 40.0, 2e6, 0.5), "ideal"), ideal);
}

/// `simulate bench` on an ideal device (rigid, no backlash): per cycle of a sine of amplitude A,
/// the inertance stores and returns energy, so the loop area is the viscous `pi c w A^2` plus the
/// Coulomb `4 f A` (closed form), and the peak force is at least the inertial-viscous amplitude.
#[test]
fn simulate_bench_dissipates_the_closed_form_energy_per_cycle() {
    use benchproc::runname::Config;
    use benchproc::sim::params_file::{Estimate, ExportedParams, Provenance, write_params_file};
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("CF.toml");
    let (b, c, f) = (365.0, 2000.0, 30.0);
    let p = ExportedParams {
        config: Config::CF,
        provenance: Provenance {
            benchproc_version: "test".into(),
            source: "closed-form test".into(),
            ..Default::default()
        },
        transmission_rad_per_m: 721.5,
        inertance_kg: Some(Estimate::design(b)),
        damping_ns_per_m: Some(Estimate::design(c)),
        friction_n: Some(Estimate::design(f)),
        flywheel_friction_share: None,
        series_stiffness_n_per_m: Some(Estimate::design(1e11)),
        backlash_m: Some(Estimate::design(0.0)),
        vmi: None,
        inertance_table: None,
        not_identified: Default::default(),
        assumptions: Default::default(),
    };
    write_params_file(&file, &p).unwrap();
    let csv = tmp.path().join("bench.csv");
    let out = Command::new(bin())
        .args(["simulate", "bench", "--params", file.to_str().unwrap(), "--wave", "sin", "--amplitude-mm", "8"])
        .args(["--frequency-hz", "2", "--cycles", "4", "--json", "--out", csv.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (a, w) = (0.008, 2.0 * std::f64::consts::PI * 2.0);
    let expected = std::f64::consts::PI * c * w * a * a + 4.0 * f * a;
    let energy = v["energy_last_cycle_j"].as_f64().unwrap();
    assert!((energy - expected).abs() < 0.01 * expected, "{energy} J vs {expected} J");
    let peak = v["force_max_n"].as_f64().unwrap();
    let amp = ((b * w * w * a).powi(2) + (c * w * a).powi(2)).sqrt();
    assert!(peak > amp && peak < amp + f + 1.0, "peak {peak} N, amplitude {amp} N, friction {f} N");
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count();
    assert_eq!(rows, 1 + 4 * 1024 + 1, "header + 2 s at 2048 Hz + the closing sample");
}
