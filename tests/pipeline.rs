//! The whole chain on the sample campaign of `data/`: `nightly` (ingest + fit + report) and its
//! rerun that redoes nothing, then `export`; and the round trip of a synthetic campaign through
//! fit, export and the bench model of `simulate bench`.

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

    // Fits written by hand since (another draw seed): the next night fits again, the one after
    // that not.
    let (code, out, err) = run(&["fit", "--store", s, "--draw-seed", "1", "--quiet"]);
    assert_eq!(code, 0, "{out}\n{err}");
    for expected in ["fitted", "unchanged"] {
        let (code, out, err) = run(&["nightly", d, "--store", s, "--out", r, "--json"]);
        assert_eq!(code, 1, "the bad file is still there: {out}\n{err}");
        let night: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(night["fit"], expected, "{out}");
    }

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
    // No good take of the sample shows the series stiffness (its only 5 Hz take is velocity
    // limited; at 1 Hz b w^2 / k_e = 0.005): the file says so, and the simulator goes rigid and says so.
    let cf = read_params_file(&params.join("CF.toml")).unwrap();
    assert!(cf.series_stiffness_n_per_m.is_none());
    assert!(cf.not_identified["k_e"].contains("flagged k_e_unidentifiable"), "{:?}", cf.not_identified);
    // The friction split is measured: the sample's truth (data/truth.json) is f_w / f = 5 / 30 on
    // every device, and the pooled split lies within three of its standard errors.
    let split = cf.flywheel_friction_share.as_ref().expect("the CF split is measured");
    let se = split.se.unwrap();
    eprintln!("exported CF split {} +- {se} ({} takes), truth 5/30", split.value, split.takes.len());
    assert!((split.value - 5.0 / 30.0).abs() < 3.0 * se, "split {} +- {se} vs 5/30", split.value);
    assert_eq!(cf.assumptions.flywheel_friction_share, None, "measured, so not assumed");
    assert!(!cf.not_identified.contains_key("friction_share"), "{:?}", cf.not_identified);
    let (device, notes) = device_from_export(&cf).unwrap();
    assert!(
        (device.flywheel_friction_n / (device.flywheel_friction_n + device.motor_friction_n) - split.value).abs()
            < 1e-12
    );
    assert_eq!(device.series_stiffness_n_per_m, benchproc::sim::bench::RIGID_N_PER_M);
    assert!(notes.iter().any(|n| n.contains("k_e: not identified") && n.contains("rigid")), "{notes:?}");
}

/// Round trip of issue 6: a synthetic campaign whose parameters the fit can observe is fitted,
/// exported, re-imported, and the bench model driven by each measured CF take's displacement
/// must give back the take's force.
///
/// The campaign (values unlike the defaults: b = 300 kg, c = 4000 N s/m, f = 24 N, k_e = 3e6 N/m,
/// backlash 2 delta = 0.2 mm), four short takes:
/// * `Enco-sin10-1`, run first (so it, not a CF take, carries the cold start): the backlash,
///   from the encoder's dead band;
/// * `CF-sin10-1`: b, c, f (`b w^2 / k_e` = 0.004: the series stiffness is invisible);
/// * `CF-sin10-2`, `CF-sin8-2`: k_e (`b w^2 / k_e` = 0.016: the fit finds the series resonance,
///   at which the friction reversals and the impacts ring). At 5 Hz and above, where the ratio
///   exceeds 0.05, the fit loses b and k_e today (also on the thesis campaign), so those takes
///   would show nothing more;
/// * the friction split `f_w / f` = 0.15: the fit measures it (where the backlash gap opens, it
///   decides how the coasting flywheel slows down) and the file records it with its error.
///
/// The error model behind the bound, per take (everything normalised by the standard deviation
/// of the measured force over the compared span: all cycles but the first and the last quarter
/// cycle, each force without its mean, as the load-cell offset is per take):
/// * `e_force`: the load cell's white noise (1.5 N r.m.s.) and the mains hum (1 N amplitude,
///   0.71 N r.m.s.) are in the measured force, not in the model: 1.66 N r.m.s.;
/// * `e_drive`: the model is driven by the *measured* displacement; its noise (1 um r.m.s.)
///   comes through the series spring and moves the impacts at the backlash. Estimated by driving
///   the exported device again with a second, independent noise of that size added;
/// * `e_param`: the exported standard errors carried into the force, each value of the file
///   moved by its standard error, one at a time, summed in quadrature (k_e dominates at 2 Hz:
///   the ringing after each impact is at its resonance);
/// * bound `sqrt(e_noise^2 + (3 e_param)^2)`, `e_noise = sqrt(e_force^2 + e_drive^2)`: what the
///   noise leaves plus three standard errors of the prediction. A parameter wrong by several of
///   its standard errors (a bias) shows above it; so does a grossly wrong assumption, but not a
///   mild one (the thesis split 1/6 against the assumed 0.15 gave 2.7 % at 1 Hz, inside).
///
/// That the bound discriminates is checked on the device the export gave before this test was
/// made honest (rigid, no gap, all friction at the motor: 26-31 %, against bounds of 3-11 %) and,
/// at 1 Hz, where the gap is crossed slowly, on the exported device with all friction at the motor
/// (18 %). Seeds 7-12 of this campaign passed with the error at 13-64 % of the bound.
#[test]
fn exported_parameters_reproduce_the_campaign_forces() {
    use benchproc::model::measurement::NoiseRng;
    use benchproc::runname::{Config, RunName, Wave};
    use benchproc::synth::{MtsLayout, Preset, SynthParams, TakeSpec, write_campaign};
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path();
    let synth_params = SynthParams::from_toml(
        "[device.all]\ndamping_ns_per_m = 4000.0\nmotor_friction_n = 20.4\nflywheel_friction_n = 3.6\n\
         series_stiffness_n_per_m = 3.0e6\nbacklash_half_m = 1.0e-4\n[device.CF]\ninertance_kg = 300.0\n",
        "round-trip.toml",
    )
    .unwrap();
    let take = |config, wave, amplitude_mm, frequency_hz, cycles| TakeSpec {
        run: RunName { config, wave, amplitude_mm, frequency_hz },
        take: 1,
        cycles: Some(cycles),
    };
    let specs = [
        take(Config::Enco, Wave::Sin, 10.0, 1.0, 4),
        take(Config::CF, Wave::Sin, 10.0, 1.0, 4),
        take(Config::CF, Wave::Sin, 10.0, 2.0, 6),
        take(Config::CF, Wave::Sin, 8.0, 2.0, 6),
    ];
    let data = p.join("campaign");
    let (truth, _) = write_campaign(&data, &specs, &synth_params, 7, Preset::Small, MtsLayout::Mts793, true).unwrap();
    let store_dir = p.join("store");
    let s = store_dir.to_str().unwrap();
    let (code, out, err) = run(&["ingest", data.to_str().unwrap(), "--store", s, "--quiet"]);
    assert_eq!(code, 0, "{out}{err}");
    let (code, out, err) = run(&["fit", "--store", s, "--quiet"]);
    assert_eq!(code, 0, "{out}{err}");
    let params_dir = p.join("params");
    let (code, out, err) = run(&["export", "--store", s, "--out", params_dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");

    // What the file says: every parameter the campaign shows, with its takes, and the assumption.
    let cf = read_params_file(&params_dir.join("CF.toml")).unwrap();
    let value = |e: &Option<benchproc::sim::params_file::Estimate>| e.as_ref().map(|e| e.value);
    let b = value(&cf.inertance_kg).expect("b exported");
    let k_e = value(&cf.series_stiffness_n_per_m).expect("k_e exported");
    let backlash = value(&cf.backlash_m).expect("backlash exported");
    assert!((b / 300.0 - 1.0).abs() < 0.01, "b {b} kg vs 300 kg");
    assert!((k_e / 3.0e6 - 1.0).abs() < 0.02, "k_e {k_e} N/m vs 3e6 N/m");
    assert!((backlash - 0.2e-3).abs() < 0.01e-3, "backlash {backlash} m vs 0.2 mm");
    let k_e_takes = &cf.series_stiffness_n_per_m.as_ref().unwrap().takes;
    assert_eq!(k_e_takes, &["CF-sin10-2#1", "CF-sin8-2#1"]);
    assert_eq!(cf.backlash_m.as_ref().unwrap().takes, ["Enco-sin10-1#1"]);
    assert!(cf.not_identified.is_empty(), "{:?}", cf.not_identified);
    let split = cf.flywheel_friction_share.as_ref().expect("split exported");
    let split_se = split.se.unwrap();
    assert!((split.value - 0.15).abs() < 3.0 * split_se, "split {} +- {split_se} vs 3.6 / 24 = 0.15", split.value);
    assert_eq!(cf.assumptions.flywheel_friction_share, None, "measured, so not assumed");
    let (device, notes) = device_from_export(&cf).unwrap();
    assert!(notes.is_empty(), "{notes:?}");
    let show = |e: &Option<benchproc::sim::params_file::Estimate>| {
        e.as_ref().map_or("-".into(), |e| format!("{:.6e} +- {:.1e}", e.value, e.se.unwrap_or(f64::NAN)))
    };
    eprintln!(
        "exported CF: b {}, c {}, f {}, split {}, k_e {}, backlash {} (truth 300, 4000, 24, 0.15, 3e6, 2e-4)",
        show(&cf.inertance_kg),
        show(&cf.damping_ns_per_m),
        show(&cf.friction_n),
        show(&cf.flywheel_friction_share),
        show(&cf.series_stiffness_n_per_m),
        show(&cf.backlash_m)
    );
    // The device the export gave before: rigid, no gap, all friction at the motor; and the
    // exported one but for the friction split (all at the motor).
    let mut old = cf.clone();
    old.series_stiffness_n_per_m = None;
    old.flywheel_friction_share = None;
    old.assumptions.flywheel_friction_share = None;
    let (rigid, _) = device_from_export(&old).unwrap();
    let mut unsplit = cf.clone();
    unsplit.flywheel_friction_share = None;
    unsplit.assumptions.flywheel_friction_share = None;
    let (unsplit, _) = device_from_export(&unsplit).unwrap();
    let mut fails_unsplit = Vec::new();

    let store = Store::open(&store_dir).unwrap();
    let records = store.takes().unwrap();
    let m = &truth.params.measurement;
    let force_noise_n = (m.force_noise_n.powi(2) + 0.5 * m.mains_hum_n.powi(2)).sqrt();
    let dt = 1.0 / 2048.0;
    // The low-pass rings at its cut-off: keep that far above the series resonance it would excite.
    let resonance_hz = (k_e / b).sqrt() / (2.0 * std::f64::consts::PI);
    for t in truth.takes.iter().filter(|t| t.config == Config::CF) {
        let rec = records.iter().find(|r| r.take_id == t.take_id).unwrap();
        let series = store.read_take(rec).unwrap();
        let per = 1.0 / t.frequency_hz;
        let from = series.t_s.iter().position(|&x| x >= t.command_start_s + per).unwrap();
        let to = series.t_s.iter().position(|&x| x >= t.command_end_s - 0.25 * per).unwrap();
        let cutoff = drive_cutoff_hz(t.frequency_hz).max(5.0 * resonance_hz);
        let drive = lowpass(&series.displacement_m, dt, cutoff);
        let force = |dev: &benchproc::model::DeviceParams, drive: &[f64]| {
            simulate_bench(dev, &RigConstants::default(), dt, drive).force_n
        };
        // r.m.s. of the difference of two forces over the span, each without its mean (the
        // load-cell offset is per take).
        let rms_diff = |a: &[f64], b: &[f64]| {
            let (a, b) = (&a[from..to], &b[from..to]);
            let n = a.len() as f64;
            let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
            (a.iter().zip(b).map(|(x, y)| ((x - ma) - (y - mb)).powi(2)).sum::<f64>() / n).sqrt()
        };
        let std_f = rms_diff(&series.force_n, &vec![0.0; series.force_n.len()]);
        let model = force(&device, &drive);
        let e = rms_diff(&model, &series.force_n) / std_f;
        let mut rng = NoiseRng::new(11);
        let noisier: Vec<f64> =
            series.displacement_m.iter().map(|x| x + m.displacement_noise_m * rng.normal()).collect();
        let e_drive = rms_diff(&force(&device, &lowpass(&noisier, dt, cutoff)), &model) / std_f;
        let e_force = force_noise_n / std_f;
        let e_noise = e_force.hypot(e_drive);
        // The parameters' own uncertainty carried into the force: each exported value moved by
        // its standard error, one at a time.
        let se = |e: &Option<benchproc::sim::params_file::Estimate>| e.as_ref().and_then(|e| e.se).unwrap_or(0.0);
        let moves: [(&str, f64); 6] = [
            ("b", se(&cf.inertance_kg)),
            ("c", se(&cf.damping_ns_per_m)),
            ("f", se(&cf.friction_n)),
            ("split", split_se),
            ("k_e", se(&cf.series_stiffness_n_per_m)),
            ("backlash", se(&cf.backlash_m)),
        ];
        let mut parts = Vec::new();
        for (name, step) in moves {
            let mut d = device.clone();
            match name {
                "b" => d.inertance_kg += step,
                "c" => d.damping_ns_per_m += step,
                "f" => {
                    d.motor_friction_n += (1.0 - split.value) * step;
                    d.flywheel_friction_n += split.value * step;
                }
                "split" => {
                    let f = d.motor_friction_n + d.flywheel_friction_n;
                    d.motor_friction_n -= step * f;
                    d.flywheel_friction_n += step * f;
                }
                "k_e" => d.series_stiffness_n_per_m += step,
                _ => d.backlash_half_m += step / 2.0,
            }
            parts.push((name, rms_diff(&force(&d, &drive), &model) / std_f));
        }
        let e_param = parts.iter().map(|(_, x)| x * x).sum::<f64>().sqrt();
        let bound = e_noise.hypot(3.0 * e_param);
        let e_old = rms_diff(&force(&rigid, &drive), &series.force_n) / std_f;
        let e_unsplit = rms_diff(&force(&unsplit, &drive), &series.force_n) / std_f;
        eprintln!(
            "round trip {}: normalised r.m.s. error {e:.4} of {std_f:.1} N | noise alone {e_noise:.4} (load cell {e_force:.4}, \
             drive {e_drive:.4}) | parameters' se {e_param:.4} {parts:.4?} | bound {bound:.4} | rigid export {e_old:.4}, \
             friction all at the motor {e_unsplit:.4}",
            t.take_id
        );
        assert!(e <= bound, "{}: round-trip error {e:.4} above the bound {bound:.4}", t.take_id);
        assert!(e_old > bound, "{}: the rigid device ({e_old:.4}) should fail the bound", t.take_id);
        if e_unsplit > bound {
            fails_unsplit.push(t.take_id.clone());
        }
    }
    // Where the gap is crossed slowly the split decides how the coasting flywheel slows down.
    assert!(fails_unsplit.contains(&"CF-sin10-1".to_string()), "the split should matter at 1 Hz: {fails_unsplit:?}");
}

#[test]
fn the_report_draws_the_encoder_on_the_fitters_clock() {
    use benchproc::report::input::TakeSource;
    use benchproc::report::load::StoreCampaign;
    use benchproc::runname::{Config, RunName, Wave};
    use benchproc::synth::{MtsLayout, Preset, SynthParams, TakeSpec, write_campaign};
    // Two encoder takes of the default device, each log on its own DAQ clock (offset and rate
    // drawn by synth, in truth.json): the report's alignment is the fitter's, which must map the
    // log onto the MTS clock as the truth does, to whole drive periods (a periodic record fixes
    // no more), with the truth's rate. The CF takes give the campaign its series stiffness:
    // without it the flywheel's lag behind the motor through the spring (`c / k_e` = 2 ms where
    // the damping force dominates) passes for a clock offset (2.0 ms off on both takes).
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("campaign");
    let take = |config, amplitude_mm, frequency_hz, cycles| TakeSpec {
        run: RunName { config, wave: Wave::Sin, amplitude_mm, frequency_hz },
        take: 1,
        cycles: Some(cycles),
    };
    let specs = [
        take(Config::Enco, 10.0, 1.0, 4),
        take(Config::Enco, 5.0, 0.5, 4),
        take(Config::CF, 10.0, 2.0, 6),
        take(Config::CF, 8.0, 2.0, 6),
    ];
    let (truth, _) =
        write_campaign(&data, &specs, &SynthParams::default(), 3, Preset::Small, MtsLayout::Mts793, true).unwrap();
    let store_dir = tmp.path().join("store");
    let s = store_dir.to_str().unwrap();
    for args in [&["ingest", data.to_str().unwrap(), "--store", s, "--quiet"][..], &["fit", "--store", s, "--quiet"]] {
        let (code, out, err) = run(args);
        assert_eq!(code, 0, "{out}{err}");
    }
    let store = Store::open(&store_dir).unwrap();
    let campaign = StoreCampaign::open(&store, &RigConstants::default(), "clock").unwrap();
    for t in truth.takes.iter().filter(|t| t.config == Config::Enco) {
        let clock = t.encoder.as_ref().expect("an encoder take has its log");
        let i = campaign.campaign().records.iter().position(|r| r.take_id == t.take_id).unwrap();
        let input = campaign.take(i).unwrap();
        let al = input.encoder_alignment.expect("the fitter's alignment");
        let daq = &input.series.encoder.as_ref().unwrap().t_s;
        let period = 1.0 / t.frequency_hz;
        for &t_daq in [daq[0], daq[daq.len() / 2], daq[daq.len() - 1]].iter() {
            let want = clock.offset_s + t_daq / (1.0 + clock.rate_error_ppm * 1e-6);
            let off = al.to_mts_s(t_daq) - want;
            let residue = off - (off / period).round() * period;
            // 5-80 us on both takes (the log samples every 3.3 ms).
            assert!(
                residue.abs() < 2e-4,
                "{}: at DAQ {t_daq} s off by {off} s ({residue} s beside whole periods)",
                t.take_id
            );
        }
        let rate = 1.0 / (1.0 + clock.rate_error_ppm * 1e-6);
        assert!((al.rate_ratio - rate).abs() < 5e-6, "{}: rate {} vs {rate}", t.take_id, al.rate_ratio);
    }
}
