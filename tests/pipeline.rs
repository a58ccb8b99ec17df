//! The whole chain on the sample campaign of `data/`: `nightly` (ingest + fit + report) and its
//! rerun that redoes nothing, then `export` and the round trip through `simulate bench`'s model.

use std::path::Path;
use std::process::Command;

use benchproc::model::bench::simulate_bench;
use benchproc::model::smoothing::{drive_cutoff_hz, lowpass};
use benchproc::rig::RigConstants;
use benchproc::sim::bench::device_from_export;
use benchproc::sim::params_file::read_params_file;
use benchproc::store::Store;

use crate::common::{bin, root};

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin()).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn nightly_then_rerun_redoes_nothing_then_export_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    copy_dir(&root().join("data"), &data);
    let store_dir = tmp.path().join("store");
    let report = tmp.path().join("report");
    let (d, s, r) = (data.to_str().unwrap(), store_dir.to_str().unwrap(), report.to_str().unwrap());

    let (code, out, err) = run(&["nightly", d, "--store", s, "--out", r, "--json"]);
    assert_eq!(code, 0, "{out}\n{err}");
    let first: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(first["ingest"]["takes"], 9, "{out}");
    assert_eq!(first["fit"], "fitted");
    assert_eq!(first["report"], "written");
    assert!(report.join("index.html").is_file());
    let index_before = std::fs::read(report.join("index.html")).unwrap();

    // Nothing new: nothing parsed, fitted or drawn again.
    let (code, out, err) = run(&["nightly", d, "--store", s, "--out", r, "--json"]);
    assert_eq!(code, 0, "{err}");
    let again: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(again["ingest"]["unchanged"], 11, "{out}");
    assert_eq!(again["ingest"]["new"], 0);
    assert_eq!(again["fit"], "unchanged");
    assert_eq!(again["report"], "unchanged");
    assert_eq!(std::fs::read(report.join("index.html")).unwrap(), index_before);
    let log = std::fs::read_to_string(store_dir.join("nightly.log")).unwrap();
    assert_eq!(log.lines().count(), 2, "one log line per run");

    // A bad file appears: the night still runs, names it, and exits 1.
    std::fs::write(data.join("CF/CF-sin3-0.2.txt"), "MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A\r\n\r\nnot data\r\n").unwrap();
    let (code, out, err) = run(&["nightly", d, "--store", s, "--out", r, "--json"]);
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(err.contains("CF-sin3-0.2.txt"), "{err}");
    let third: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(third["fit"], "unchanged", "the takes did not change: {out}");

    // Export writes one file per configuration that the simulator reads back.
    let params = tmp.path().join("params");
    let (code, out, err) = run(&["export", "--store", s, "--out", params.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}\n{err}");
    for c in ["CF", "VFMax", "VFMin"] {
        read_params_file(&params.join(format!("{c}.toml"))).unwrap();
    }
    if params.join("VF.toml").is_file() {
        read_params_file(&params.join("VF.toml")).unwrap();
    }
}

/// Synthetic campaign of the round trip (exploration).
#[test]
fn exported_parameters_reproduce_the_campaign_forces() {
    use benchproc::runname::{Config, RunName, Wave};
    use benchproc::synth::{MtsLayout, Preset, SynthParams, TakeSpec, write_campaign};
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path();
    let toml = std::env::var("RT_TOML").unwrap_or_else(|_| "[device.all]\ndamping_ns_per_m = 4000.0\nmotor_friction_n = 20.0\nflywheel_friction_n = 4.0\nseries_stiffness_n_per_m = 3000000.0\nbacklash_half_m = 0.0001\n[device.CF]\ninertance_kg = 300.0\n".to_string());
    let params = SynthParams::from_toml(&toml, "roundtrip.toml").unwrap();
    let take = |config, wave, amplitude_mm, frequency_hz, cycles| TakeSpec {
        run: RunName { config, wave, amplitude_mm, frequency_hz },
        take: 1,
        cycles: Some(cycles),
    };
    let spec_text = std::env::var("RT_SPECS").unwrap_or_else(|_| "CF,sin,10,1,4;CF,sin,10,2,6;CF,sin,8,2,6;Enco,sin,10,1,4".into());
    let specs: Vec<TakeSpec> = spec_text.split(';').map(|t| {
        let v: Vec<&str> = t.split(',').collect();
        take(Config::parse(v[0]).unwrap(), Wave::parse(v[1]).unwrap(), v[2].parse().unwrap(), v[3].parse().unwrap(), v[4].parse().unwrap())
    }).collect();
    let data = p.join("campaign");
    let (truth, _) = write_campaign(&data, &specs, &params, 7, Preset::Small, MtsLayout::Mts793, true).unwrap();
    let store_dir = p.join("store");
    let s = store_dir.to_str().unwrap();
    let (code, out, err) = run(&["ingest", data.to_str().unwrap(), "--store", s, "--quiet"]);
    assert_eq!(code, 0, "{out}{err}");
    let t0 = std::time::Instant::now();
    let (_, out, err) = run(&["fit", "--store", s]);
    eprintln!("fit {:.1} s\n{out}{err}", t0.elapsed().as_secs_f64());
    eprintln!("{}", std::fs::read_to_string(store_dir.join("fits.csv")).unwrap());
    let params_dir = p.join("params");
    let (code, out2, err2) = run(&["export", "--store", s, "--out", params_dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}{out2}{err2}");
    eprintln!("{}", std::fs::read_to_string(params_dir.join("CF.toml")).unwrap());
    let cf = read_params_file(&params_dir.join("CF.toml")).unwrap();
    let (mut device, notes) = device_from_export(&cf).unwrap();
    if let Ok(k) = std::env::var("RT_KE") { device.series_stiffness_n_per_m = k.parse().unwrap(); }
    if let Ok(k) = std::env::var("RT_BL") { device.backlash_half_m = k.parse().unwrap(); }
    if let Ok(k) = std::env::var("RT_FW") { let f = device.friction_n(); let w: f64 = k.parse().unwrap(); device.flywheel_friction_n = f * w; device.motor_friction_n = f * (1.0 - w); }
    eprintln!("device {device:?} {notes:?}");
    let store = Store::open(&store_dir).unwrap();
    for t in truth.takes.iter().filter(|t| t.config == Config::CF) {
        let rec = store.takes().unwrap().into_iter().find(|r| r.take_id == t.take_id).unwrap();
        let series = store.read_take(&rec).unwrap();
        let dt = 1.0 / 2048.0;
        let drive = lowpass(&series.displacement_m, dt, drive_cutoff_hz(t.frequency_hz));
        let model = simulate_bench(&device, &RigConstants::default(), dt, &drive).force_n;
        let per = 1.0 / t.frequency_hz;
        let to = series.t_s.iter().position(|&x| x >= t.command_end_s - 0.25 * per).unwrap();
        let from = series.t_s.iter().position(|&x| x >= t.command_start_s + per).unwrap();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (mm, mf) = (mean(&model[from..to]), mean(&series.force_n[from..to]));
        let (mut se, mut ss) = (0.0, 0.0);
        for (m, f) in model[from..to].iter().zip(&series.force_n[from..to]) {
            se += ((m - mm) - (f - mf)).powi(2);
            ss += (f - mf).powi(2);
        }
        let n = (to - from) as f64;
        let nrmse = (se / ss).sqrt();
        let floor = (1.5f64.powi(2) + 0.5).sqrt() / (ss / n).sqrt();
        eprintln!("round trip {}: nrmse {nrmse:.4}, rms err {:.2} N, std F {:.1} N, noise floor {floor:.4}", t.take_id, (se / n).sqrt(), (ss / n).sqrt());
    }
    panic!("exploration");
}
