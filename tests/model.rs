//! Physics of the bench model across modules: servo limits, the encoder dead band of a synthetic
//! take, VMI bracketing, on independently derived expectations.

use benchproc::model::measurement::sample_at;
use benchproc::model::servo::ServoParams;
use benchproc::model::{DeviceParams, Excitation, simulate_bench};
use benchproc::rig::RigConstants;
use benchproc::runname::{Config, RunName, Wave};
use benchproc::synth::SynthParams;
use benchproc::synth::grid::TakeSpec;
use benchproc::synth::take::{TakePlacement, generate};

/// Steady amplitude (half peak-to-peak after the first cycle) and peak speed of the servo's response.
fn servo_response(servo: &ServoParams, a_m: f64, f_hz: f64) -> (f64, f64) {
    let dt = 1.0 / 2048.0;
    let cycles = ((4.0 * f_hz).round() as u32).max(4);
    let e = Excitation { wave: Wave::Sin, amplitude_m: a_m, frequency_hz: f_hz, cycles, start_s: 0.1 };
    let n = ((e.end_s() + 0.1) / dt) as usize;
    let out = servo.track(&e.sample(dt, n), dt);
    let from = ((0.1 + 1.0 / f_hz) / dt) as usize;
    let to = (e.end_s() / dt) as usize;
    let (lo, hi) = out[from..to].iter().fold((f64::MAX, f64::MIN), |(l, h), s| (l.min(*s), h.max(*s)));
    let vpk = out[from..to].windows(2).map(|w| ((w[1] - w[0]) / dt).abs()).fold(0.0, f64::max);
    (0.5 * (hi - lo), vpk)
}

#[test]
fn servo_shortfall_where_the_velocity_limit_says() {
    // Table 4.1 / 4.5 grid. Below the limit the servo is the linear second-order loop (closed-form
    // |H|); above it the speed saturates, and a wave whose speed never exceeds v_max moves at most
    // v_max T / 2 per half period: amplitude <= v_max / (4 f).
    let servo = ServoParams::default();
    let vmax = servo.velocity_limit_m_per_s;
    let mut limited = Vec::new();
    for f in [0.05, 0.2, 1.0, 2.0, 3.0, 5.0, 10.0] {
        for a_mm in [3.0, 5.0, 8.0, 10.0, 15.0] {
            let a = a_mm * 1e-3;
            let (amp, vpk) = servo_response(&servo, a, f);
            let v_cmd = a * 2.0 * std::f64::consts::PI * f;
            if v_cmd < vmax {
                assert!(
                    (amp / a - servo.amplitude_ratio(f)).abs() < 1e-3,
                    "A {a_mm} f {f}: {} vs |H| {}",
                    amp / a,
                    servo.amplitude_ratio(f)
                );
                assert!(vpk < vmax);
            } else {
                limited.push(format!("{a_mm}@{f}"));
                assert!(vpk > 0.999 * vmax, "A {a_mm} f {f}: saturated speed {vpk}");
                assert!(amp <= vmax / (4.0 * f) * (1.0 + 1e-3), "A {a_mm} f {f}: {amp} above the rate bound");
                if v_cmd > 1.5 * vmax {
                    assert!(amp / a < 0.95, "A {a_mm} f {f}: ratio {}", amp / a);
                }
            }
        }
    }
    // the thesis's boundary: about 3 Hz at 15 mm; the velocity-limited cells of the grid
    assert_eq!(limited, ["10@5", "15@5", "5@10", "8@10", "10@10", "15@10"]);
}

fn take(run: RunName, cycles: u32, encoder: bool) -> benchproc::synth::SynthTake {
    let p = SynthParams::default();
    let spec = TakeSpec { run, take: 1, cycles: Some(cycles) };
    let place = TakePlacement {
        file: "x.txt".into(),
        encoder_file: encoder.then(|| "x.lvm".to_string()),
        wall_start_s: 0.0,
        warm_up: false,
    };
    generate(&spec, &p, 11, &place)
}

/// Range between the 0.1 % and 99.9 % quantiles.
fn robust_range(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    q(0.999) - q(0.001)
}

#[test]
fn encoder_dead_band_of_an_enco_take_is_two_delta() {
    // model.md: the backlash is the dead band of G (S - F/k_e) - theta once the encoder log is
    // aligned (truth offset and clock rate); read straight off G S - theta it is too wide by
    // about 2 G |F| / k_e.
    let run = RunName { config: Config::Enco, wave: Wave::Sin, amplitude_mm: 10.0, frequency_hz: 1.0 };
    let t = take(run, 5, true);
    let tr = &t.truth;
    let enc = tr.encoder.as_ref().unwrap();
    let counts = t.encoder_counts.as_ref().unwrap();
    let g = RigConstants::default().transmission_rad_per_m();
    let rad_per_count = 2.0 * std::f64::consts::PI / enc.counts_per_rev;
    let (mut corrected, mut naive) = (Vec::new(), Vec::new());
    let mut f_max: f64 = 0.0;
    for (k, c) in counts.iter().enumerate() {
        let t_mts = enc.offset_s + k as f64 / enc.rate_hz / (1.0 + enc.rate_error_ppm * 1e-6);
        if t_mts < tr.command_start_s + 1.0 / tr.frequency_hz || t_mts > tr.command_end_s {
            continue;
        }
        let s = sample_at(&t.displacement_m, t.dt_s, t_mts);
        let f = sample_at(&t.force_n, t.dt_s, t_mts) - tr.f0_n;
        f_max = f_max.max(f.abs());
        let theta = *c as f64 * rad_per_count;
        corrected.push(g * (s - f / tr.k_e_n_per_m) - theta);
        naive.push(g * s - theta);
    }
    let band = robust_range(corrected);
    let expect = 2.0 * tr.device.backlash_half_m * g;
    // one count of quantisation plus displacement noise (1 um r.m.s., ~3.3 sigma at the quantiles)
    let tol = rad_per_count + 2.0 * 3.3 * g * 1e-6 + 2.0 * 3.3 * g * 1.5 / tr.k_e_n_per_m;
    assert!((band - expect).abs() < tol, "dead band {band} rad vs 2 delta G = {expect} rad (tol {tol})");
    let wide = robust_range(naive);
    let excess = 2.0 * g * f_max / tr.k_e_n_per_m;
    assert!(wide - band > 0.7 * excess, "naive band {wide} vs corrected {band}, expected excess ~{excess}");
}

#[test]
fn encoder_misaligned_by_the_clock_error_widens_the_band() {
    // the truth's clock offset matters: ignoring the start offset smears the band by G S' dt
    let run = RunName { config: Config::Enco, wave: Wave::Sin, amplitude_mm: 10.0, frequency_hz: 1.0 };
    let t = take(run, 5, true);
    let tr = &t.truth;
    let enc = tr.encoder.as_ref().unwrap();
    let g = RigConstants::default().transmission_rad_per_m();
    let counts = t.encoder_counts.as_ref().unwrap();
    let band = |offset: f64| {
        let v: Vec<f64> = counts
            .iter()
            .enumerate()
            .filter_map(|(k, c)| {
                let t_mts = offset + k as f64 / enc.rate_hz / (1.0 + enc.rate_error_ppm * 1e-6);
                (t_mts > tr.command_start_s + 1.0 && t_mts < tr.command_end_s).then(|| {
                    let s = sample_at(&t.displacement_m, t.dt_s, t_mts);
                    let f = sample_at(&t.force_n, t.dt_s, t_mts) - tr.f0_n;
                    g * (s - f / tr.k_e_n_per_m) - *c as f64 * 2.0 * std::f64::consts::PI / 1024.0
                })
            })
            .collect();
        robust_range(v)
    };
    assert!(band(enc.offset_s + 0.01) > band(enc.offset_s) + 0.1, "a 10 ms error adds G A w 0.01 = 0.45 rad");
}

#[test]
fn vmi_force_is_bracketed_by_the_locked_flywheels() {
    // Same measured displacement through VFMin, VF, VFMax: the fundamental force amplitude of VF lies
    // between the two locked flywheels (thesis 4.3.3, Figure 4.14), for slider-moving speeds.
    let rig = RigConstants::default();
    let run = RunName { config: Config::VF, wave: Wave::Sin, amplitude_mm: 10.0, frequency_hz: 1.0 };
    let t = take(run, 6, false);
    let s = &t.displacement_true_m;
    let dt = t.dt_s;
    let amp = |c: Config| {
        let p = DeviceParams::thesis_default(c, &rig);
        let r = simulate_bench(&p, &rig, dt, s);
        let from = ((t.truth.command_start_s + 1.0) / dt) as usize;
        let to = (t.truth.command_end_s / dt) as usize;
        // amplitude of the fundamental (robust to the contact spikes of the backlash)
        let w = 2.0 * std::f64::consts::PI * t.truth.frequency_hz;
        let (mut sc, mut ss) = (0.0, 0.0);
        for i in from..to {
            sc += r.force_n[i] * (w * i as f64 * dt).cos();
            ss += r.force_n[i] * (w * i as f64 * dt).sin();
        }
        let (lo, hi) = r.force_n[from..to].iter().fold((f64::MAX, f64::MIN), |(l, h), f| (l.min(*f), h.max(*f)));
        eprintln!(
            "{c}: fundamental {} peak {}",
            2.0 * (sc * sc + ss * ss).sqrt() / (to - from) as f64,
            0.5 * (hi - lo)
        );
        2.0 * (sc * sc + ss * ss).sqrt() / (to - from) as f64
    };
    let (lo, mid, hi) = (amp(Config::VFMin), amp(Config::VF), amp(Config::VFMax));
    assert!(lo < mid && mid < hi, "force amplitudes VFMin {lo} VF {mid} VFMax {hi}");
    let vmi = t.truth.vmi.as_ref().unwrap();
    assert!(vmi.b_min_kg >= DeviceParams::thesis_default(Config::VFMin, &rig).inertance_kg - 1e-9);
    assert!(vmi.b_max_kg <= DeviceParams::thesis_default(Config::VFMax, &rig).inertance_kg + 1e-9);
    assert!(vmi.b_max_kg > vmi.b_min_kg + 10.0, "sliders moved: {vmi:?}");
}

#[test]
fn apparent_inertance_drifts_with_frequency_as_b_over_one_minus_b_w2_over_k() {
    // model.md: fitting form R (F = b S'' + ...) to a finite-k_e device gives b / (1 - b w^2 / k_e)
    // for the inertial part. Check on noise-free CF responses without friction and backlash by
    // projecting F onto S'' over steady cycles.
    let rig = RigConstants::default();
    let mut p = DeviceParams::thesis_default(Config::CF, &rig);
    p.backlash_half_m = 0.0;
    p.motor_friction_n = 0.0;
    p.flywheel_friction_n = 0.0;
    // the simple form needs c^2 << k_e b (1.5e3^2 = 2e-3 k_e b here; 3 % with the default 6000)
    p.damping_ns_per_m = 1500.0;
    let dt = 1.0 / 2048.0;
    for f in [2.0, 5.0] {
        let w = 2.0 * std::f64::consts::PI * f;
        let a = 0.003;
        let n = (12.0 / f / dt) as usize;
        let s: Vec<f64> = (0..n).map(|i| a * (w * i as f64 * dt).sin()).collect();
        let r = simulate_bench(&p, &rig, dt, &s);
        let from = n / 2;
        let (mut num, mut den) = (0.0, 0.0);
        for i in from..n {
            let acc = -a * w * w * (w * i as f64 * dt).sin();
            num += r.force_n[i] * acc;
            den += acc * acc;
        }
        let b_apparent = num / den;
        // in-phase part of eq. 3.30: Re[k (b s^2 + c s)/(k + b s^2 + c s)] / (-w^2)
        let (k, b, c) = (p.series_stiffness_n_per_m, p.inertance_kg, p.damping_ns_per_m);
        let (nr, ni) = (-b * w * w, c * w);
        let (dr, di) = (k + nr, ni);
        let re = k * (nr * dr + ni * di) / (dr * dr + di * di);
        let expect = re / (-w * w);
        assert!((b_apparent / expect - 1.0).abs() < 2e-3, "f {f}: {b_apparent} vs {expect}");
        // and the simple formula b / (1 - b w^2 / k)
        let simple = b / (1.0 - b * w * w / k);
        assert!((b_apparent / simple - 1.0).abs() < 5e-3, "f {f}: {b_apparent} vs {simple}");
    }
}
