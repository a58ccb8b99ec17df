//! Regenerates the simulator's version of thesis Tables 3.3-3.11 next to the thesis's numbers.
//!
//! `cargo run --example thesis_tables [-- ks=2000 form=physical T=5 impulse_h=0.05 impulse_d=0.05 sweep]`
//! reads `fixtures/thesis-ch3/{CF,VF}.toml` (k_s overridable) and `fixtures/thesis-ch3/thesis_tables.csv`.
//! With `sweep` it prints the m2 = 300 kg row for several slider springs and both VMI forms instead.

use benchproc::sim::params_file::read_params_file;
use benchproc::sim::quarter_car::{Flywheel, RoadInput, SimOptions, Vehicle, VmiForm};
use benchproc::sim::{Case, DeviceKind, MetricRow, device_from_params, run_study};
use std::collections::HashMap;
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/thesis-ch3");
    let args: HashMap<String, String> = std::env::args()
        .skip(1)
        .map(|a| match a.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => (a, String::new()),
        })
        .collect();
    let get = |k: &str, d: f64| args.get(k).map(|v| v.parse::<f64>().expect("number")).unwrap_or(d);
    let form = if args.get("form").map(String::as_str) == Some("thesis") { VmiForm::Thesis } else { VmiForm::Physical };
    let duration = get("T", 5.0);
    let inputs = [
        RoadInput::Zero { body_initial_m: 0.03 },
        RoadInput::Impulse { height_m: get("impulse_h", 0.05), duration_s: get("impulse_d", 0.05) },
        RoadInput::Sine { amplitude_m: 0.02, angular_frequency_rad_per_s: 5.0 * std::f64::consts::PI },
    ];
    let opts = SimOptions { duration_s: duration, ..Default::default() };
    let cf = read_params_file(&root.join("CF.toml"))?;
    let vf = read_params_file(&root.join("VF.toml"))?;
    let case = |ks: Option<f64>, form: VmiForm| -> anyhow::Result<Case> {
        let mut device = device_from_params(&vf, DeviceKind::Ideal, form)?;
        if let (Some(k), Flywheel::Variable { vmi, .. }) = (ks, &mut device.flywheel) {
            vmi.spring_n_per_m = k;
        }
        Ok(Case { label: "VMI".into(), params_file: root.join("VF.toml"), device })
    };
    let cmi = Case {
        label: "CMI".into(),
        params_file: root.join("CF.toml"),
        device: device_from_params(&cf, DeviceKind::Ideal, form)?,
    };
    let thesis_csv = std::fs::read_to_string(root.join("thesis_tables.csv"))?;
    let thesis: Vec<Vec<&str>> = thesis_csv
        .lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("table"))
        .map(|l| l.split(',').collect())
        .collect();
    let pick = |rows: &[MetricRow], cfg: &str, input: &str, metric: &str, m2: f64| -> f64 {
        let r = rows.iter().find(|r| r.config == cfg && r.input == input && r.m2_kg == m2).expect("row");
        match metric {
            "a_w" => r.metrics.body_accel_rms_m_per_s2,
            "eta_w" => r.metrics.road_handling_rms,
            _ => r.metrics.deflection_rms_m,
        }
    };
    let vehicle = Vehicle::default();
    if args.contains_key("sweep") {
        println!(
            "m2 = 300 kg, T = {duration} s. Columns: table metric(input) thesis CMI, ours CMI, thesis VMI, ours VMI per (form, k_s)"
        );
        for form in [VmiForm::Physical, VmiForm::Thesis] {
            for ks in [200.0, 500.0, 1000.0, 2000.0, 5000.0, 20000.0] {
                let study =
                    run_study(&[cmi.clone(), case(Some(ks), form)?], &vehicle, &[300.0], &inputs, &opts, 300.0)?;
                let mut line = format!("{form:?} k_s={ks}:");
                for t in thesis.iter().filter(|t| t[3] == "300") {
                    let v = pick(&study.rows, "VMI", t[1], t[2], 300.0);
                    line += &format!(" {}={:.4}/{}", t[0], v, t[5]);
                }
                println!("{line}");
            }
        }
        let study = run_study(std::slice::from_ref(&cmi), &vehicle, &[300.0], &inputs, &opts, 300.0)?;
        let mut line = "CMI:".to_string();
        for t in thesis.iter().filter(|t| t[3] == "300") {
            line += &format!(" {}={:.4}/{}", t[0], pick(&study.rows, "CMI", t[1], t[2], 300.0), t[4]);
        }
        println!("{line}");
        return Ok(());
    }
    let masses: Vec<f64> = (0..=10).map(|i| 250.0 + 10.0 * i as f64).collect();
    let ks = args.get("ks").map(|v| v.parse::<f64>().expect("number"));
    let study = run_study(&[cmi, case(ks, form)?], &vehicle, &masses, &inputs, &opts, 300.0)?;
    println!(
        "Simulator vs thesis Tables 3.3-3.11 (T = {duration} s, VMI form {form:?}, k_s = {} N/m, impulse {:?})\n",
        ks.map_or("from VF.toml".to_string(), |k| k.to_string()),
        inputs[1]
    );
    let mut tables: Vec<&str> = thesis.iter().map(|t| t[0]).collect();
    tables.dedup();
    for table in tables {
        let rows: Vec<&Vec<&str>> = thesis.iter().filter(|t| t[0] == table).collect();
        println!("Table {table}: {} ({} input)\n", rows[0][2], rows[0][1]);
        println!("| m2 (kg) | CMI thesis | CMI ours | VMI thesis | VMI ours |");
        println!("|---|---|---|---|---|");
        for t in rows {
            let m2: f64 = t[3].parse()?;
            let c = pick(&study.rows, "CMI", t[1], t[2], m2);
            let v = pick(&study.rows, "VMI", t[1], t[2], m2);
            println!("| {} | {} | {c:.4} | {} | {v:.4} |", t[3], t[4], t[5]);
        }
        println!();
    }
    Ok(())
}
