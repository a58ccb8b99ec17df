//! `benchproc synth` end to end: determinism, the truth file against the written files, clean
//! ingestion of every layout, and the parameter file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use benchproc::store::{FileStatus, Store};
use benchproc::synth::CampaignTruth;

use crate::common::bin;

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(bin()).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn synth(out: &Path, extra: &[&str]) {
    let mut args = vec!["synth", "--out", out.to_str().unwrap(), "--preset", "small", "--quiet"];
    args.extend_from_slice(extra);
    let (code, _, stderr) = run(&args);
    assert_eq!(code, 0, "{stderr}");
}

/// Every file under `dir`, by relative path, with its bytes.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn truth(dir: &Path) -> CampaignTruth {
    serde_json::from_slice(&std::fs::read(dir.join("truth.json")).unwrap()).unwrap()
}

#[test]
fn same_seed_same_bytes_other_seed_other_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    synth(&a, &["--seed", "5"]);
    synth(&b, &["--seed", "5"]);
    synth(&c, &["--seed", "6"]);
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa.len(), 12, "9 MTS files, 2 encoder logs, truth.json: {:?}", fa.keys());
    assert!(fa == fb, "byte-identical campaigns for the same seed");
    let differ = fa.iter().filter(|(k, v)| fc.get(*k) != Some(*v)).count();
    assert_eq!(differ, 12, "another seed changes every file");
}

#[test]
fn truth_matches_the_files_written() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("c");
    synth(&dir, &[]);
    let t = truth(&dir);
    assert_eq!(t.takes.len(), 9);
    for tk in &t.takes {
        let text = std::fs::read_to_string(dir.join(&tk.file)).unwrap();
        let stem = Path::new(&tk.file).file_stem().unwrap().to_str().unwrap();
        let parsed = benchproc::runname::parse_stem(stem).unwrap();
        assert!(parsed.warnings.is_empty(), "{stem}");
        assert_eq!(parsed.run.id(), tk.run_id);
        assert_eq!(parsed.take, tk.take);
        assert_eq!((parsed.run.amplitude_mm, parsed.run.frequency_hz), (tk.amplitude_mm, tk.frequency_hz));
        // MTS 793: signature, blank, block line, names, units, then n_samples rows, CRLF everywhere
        let lines: Vec<&str> = text.split("\r\n").collect();
        assert_eq!(lines.last(), Some(&""), "CRLF-terminated");
        assert_eq!(lines.len() - 1, 5 + tk.n_samples, "{}", tk.file);
        assert_eq!(lines[0], "MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A");
        assert!(lines[2].starts_with("Data Acquisition\t\t\t\t\t\tTime:\t"));
        assert_eq!(lines[3], "Time\tAxial Displacement\tAxial Force\tAxial Displacement Command");
        assert_eq!(lines[4], "Sec\tmm\tkN\tmm");
        let row = |i: usize| -> Vec<f64> { lines[5 + i].split('\t').map(|x| x.parse().unwrap()).collect() };
        let last = row(tk.n_samples - 1);
        assert!((last[0] - tk.duration_s).abs() < 1e-5, "{} vs {}", last[0], tk.duration_s);
        assert!((tk.duration_s - (tk.n_samples - 1) as f64 / tk.sample_rate_hz).abs() < 1e-12);
        // the command is the named wave: its peak is the amplitude (mm), to within the travel of
        // one sample (a triangle's corner need not fall on a sample: A 4 f dt)
        let peak = (0..tk.n_samples).map(|i| row(i)[3]).fold(0.0, f64::max);
        let a = tk.amplitude_mm;
        assert!(peak <= a + 1e-5 && peak > a - a * 4.0 * tk.frequency_hz / tk.sample_rate_hz - 1e-5, "{peak}");
        // the load-cell offset is the force at rest before the command starts (noise 1.5 N, hum 1 N)
        let rest: Vec<f64> = (0..(tk.command_start_s * tk.sample_rate_hz) as usize).map(|i| row(i)[2] * 1e3).collect();
        let mean = rest.iter().sum::<f64>() / rest.len() as f64;
        assert!((mean - tk.f0_n).abs() < 1.0, "{}: F0 {} vs rest mean {mean}", tk.take_id, tk.f0_n);
        // servo: the actual amplitude in the truth is what the displacement column shows
        let from = ((tk.command_start_s + 1.0 / tk.frequency_hz) * tk.sample_rate_hz) as usize;
        let to = (tk.command_end_s * tk.sample_rate_hz) as usize;
        let (lo, hi) = (from..to).map(|i| row(i)[1]).fold((f64::MAX, f64::MIN), |(l, h), s| (l.min(s), h.max(s)));
        assert!((0.5 * (hi - lo) - tk.servo.measured_amplitude_mm).abs() < 0.01, "{}", tk.take_id);
        if let Some(enc) = &tk.encoder {
            let lvm = std::fs::read_to_string(dir.join(&enc.file)).unwrap();
            assert!(lvm.contains(&format!("\nSamples\t{}\t\n", enc.samples)));
            let data = lvm.split("X_Value\tEncoder\tComment\n").nth(1).unwrap();
            assert_eq!(data.lines().count(), enc.samples);
            assert_eq!(Path::new(&enc.file).file_stem(), Path::new(&tk.file).file_stem());
        }
    }
    let ids: Vec<&str> = t.takes.iter().map(|k| k.take_id.as_str()).collect();
    assert!(ids.contains(&"CF-sin10-1_take2"), "a repeat");
    assert!(t.takes.iter().any(|k| k.servo.velocity_limited && k.servo.shortfall > 0.05), "a tracking-error case");
    assert!(t.takes.iter().filter(|k| k.encoder.is_some()).count() == 2);
    assert!(t.takes.iter().any(|k| k.vmi.as_ref().is_some_and(|v| v.b_max_kg > v.b_min_kg)));
    // A free VMI flywheel's time-average inertance lies strictly between the least and the most
    // it reached where the sliders moved (the sliders spend time at neither stop alone).
    for v in t.takes.iter().filter_map(|k| k.vmi.as_ref()).filter(|v| v.b_max_kg > v.b_min_kg) {
        let mean = v.b_mean_kg.expect("the time-average inertance");
        assert!(v.b_min_kg < mean && mean < v.b_max_kg, "{v:?}");
    }
    assert_eq!(t.takes.iter().filter(|k| k.warm_up.is_some()).count(), 1, "only the first take is cold");
}

/// Ingest a synthetic campaign: exit 0, no warning, and the catalog agrees with the truth.
fn ingest_and_compare(layout: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("c");
    synth(&dir, &["--layout", layout, "--seed", "3"]);
    let store_dir = tmp.path().join("store");
    let (code, stdout, stderr) = run(&["ingest", dir.to_str().unwrap(), "--store", store_dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{layout}: {stdout}\n{stderr}");
    assert!(!stderr.contains("warning"), "{layout}: {stderr}");
    let t = truth(&dir);
    let store = Store::open(&store_dir).unwrap();
    let catalog = store.catalog().unwrap();
    assert_eq!(catalog.len(), 11, "{layout}");
    assert!(catalog.iter().all(|e| e.status == FileStatus::Ok && e.message.is_empty()), "{layout}: {catalog:?}");
    for tk in &t.takes {
        let path_of = |rel: &str| dir.join(rel).display().to_string();
        let e = catalog
            .iter()
            .find(|e| e.path == path_of(&tk.file))
            .unwrap_or_else(|| panic!("{} not in the catalog", tk.file));
        assert_eq!(e.run_id.as_deref(), Some(tk.run_id.as_str()));
        assert_eq!(e.take_id.as_deref(), Some(tk.take_id.as_str()));
        assert_eq!(e.amplitude_mm, Some(tk.amplitude_mm));
        assert_eq!(e.frequency_hz, Some(tk.frequency_hz));
        assert_eq!(e.rows, Some(tk.n_samples as u64));
        // the rate is measured from the printed time column: an interval is known to the last
        // printed digit (8 significant digits of the largest time), relative error res / dt
        let res = 10f64.powf(tk.duration_s.log10().floor() - 7.0);
        let rel = res * tk.sample_rate_hz;
        assert!((e.sample_rate_hz.unwrap() / tk.sample_rate_hz - 1.0).abs() <= rel, "{:?}", e.sample_rate_hz);
        if let Some(enc) = &tk.encoder {
            let le = catalog.iter().find(|e| e.path == path_of(&enc.file)).unwrap();
            assert_eq!(le.rows, Some(enc.samples as u64));
            // X values are printed with 6 decimals
            assert!(
                (le.sample_rate_hz.unwrap() / enc.rate_hz - 1.0).abs() <= 1e-6 * enc.rate_hz,
                "{:?}",
                le.sample_rate_hz
            );
        }
    }
    // the SI series in the store: the force's rest level is F0, the displacement's peak the servo truth
    let takes = store.takes().unwrap();
    assert_eq!(takes.len(), 9);
    for rec in &takes {
        let tk = t.takes.iter().find(|k| k.take_id == rec.take_id).unwrap();
        let s = store.read_take(rec).unwrap();
        assert_eq!(s.t_s.len(), tk.n_samples);
        let rest = (tk.command_start_s * tk.sample_rate_hz) as usize;
        let mean = s.force_n[..rest].iter().sum::<f64>() / rest as f64;
        assert!((mean - tk.f0_n).abs() < 1.0, "{}", tk.take_id);
        assert_eq!(s.encoder.is_some(), tk.encoder.is_some());
    }
}

#[test]
fn mts793_campaign_ingests_cleanly_and_matches_truth() {
    ingest_and_compare("mts793");
}

#[test]
fn testsuite_and_plain_campaigns_ingest_cleanly() {
    ingest_and_compare("testsuite");
    ingest_and_compare("plain");
}

#[test]
fn params_file_sets_the_model_and_bad_keys_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let (code, defaults, _) = run(&["synth", "--print-params"]);
    assert_eq!(code, 0);
    assert!(defaults.contains("[device.CF]") && defaults.contains("velocity_limit_m_per_s = 0.3"), "{defaults}");
    let params = tmp.path().join("p.toml");
    std::fs::write(&params, "[device.all]\nbacklash_half_m = 0.0\n[device.CF]\ndamping_ns_per_m = 1234.0\n").unwrap();
    let dir = tmp.path().join("c");
    synth(&dir, &["--params", params.to_str().unwrap()]);
    let t = truth(&dir);
    assert!(t.takes.iter().all(|k| k.backlash_mm == 0.0));
    assert!(t.takes.iter().filter(|k| k.config == benchproc::runname::Config::CF).all(|k| k.c_ns_per_m == 1234.0));
    assert_eq!(t.params.device.vf.damping_ns_per_m, 6000.0);

    std::fs::write(&params, "[servo]\nbandwidth_hz = 30\n").unwrap();
    let (code, _, stderr) = run(&["synth", "--out", dir.to_str().unwrap(), "--params", params.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(stderr.contains("p.toml") && stderr.contains("bandwidth_hz"), "{stderr}");
}

#[test]
fn committed_sample_campaign_is_what_synth_writes() {
    // data/ is regenerated by `benchproc synth --out data --preset small --seed 1` (data/README.md):
    // a change of the model or the writers that alters it must come with the regenerated files.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("c");
    synth(&dir, &["--seed", "1"]);
    let fresh = files(&dir);
    let data = crate::common::root().join("data");
    for (rel, bytes) in &fresh {
        let committed = std::fs::read(data.join(rel)).unwrap_or_default();
        assert!(committed == *bytes, "data/{} differs from a fresh `synth --preset small --seed 1`", rel.display());
    }
}
