//! One synthetic take: command, servo, bench model, instruments and encoder, from a seed derived
//! from the campaign seed and the take id, together with its truth record.

use serde::{Deserialize, Serialize};

use crate::model::bench::{BenchOptions, BenchResponse, simulate_bench_with};
use crate::model::measurement::{EncoderClock, NoiseRng, encoder_counts};
use crate::model::{DeviceParams, Excitation};
use crate::runname::{Config, Wave};
use crate::synth::grid::TakeSpec;
use crate::synth::params::{SynthParams, XColumns};

/// The seed of a take: the first 8 bytes of BLAKE3(campaign seed, little endian || take id).
pub fn take_seed(campaign_seed: u64, take_id: &str) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(&campaign_seed.to_le_bytes());
    h.update(take_id.as_bytes());
    let out = h.finalize();
    u64::from_le_bytes(out.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// Number of cycles of a take under the campaign rule.
pub fn cycles_for(spec: &TakeSpec, p: &SynthParams) -> u32 {
    spec.cycles.unwrap_or_else(|| {
        let c = (spec.run.frequency_hz * p.campaign.target_duration_s).round();
        (c.max(0.0) as u32).clamp(p.campaign.min_cycles, p.campaign.max_cycles)
    })
}

/// Recorded length of a take, s (pre-roll, cycles, post-roll).
pub fn duration_for(spec: &TakeSpec, p: &SynthParams) -> f64 {
    let n = samples_for(spec, p);
    (n - 1) as f64 / p.rig.mts_rate_hz
}

fn samples_for(spec: &TakeSpec, p: &SynthParams) -> usize {
    let t = p.campaign.pre_roll_s + cycles_for(spec, p) as f64 / spec.run.frequency_hz + p.campaign.post_roll_s;
    (t * p.rig.mts_rate_hz).round() as usize + 1
}

/// Servo behaviour of a take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServoTruth {
    /// Peak command velocity (`A w` or `4 A f`), m/s.
    pub command_peak_velocity_m_per_s: f64,
    /// Whether the command exceeds the servo valve's velocity limit (the thesis's "bold" cells).
    pub velocity_limited: bool,
    /// Amplitude of the actual displacement over the cycles after the first, mm (half the
    /// peak-to-peak).
    pub measured_amplitude_mm: f64,
    /// `measured / commanded` amplitude.
    pub amplitude_ratio: f64,
    /// `1 - amplitude_ratio`.
    pub shortfall: f64,
}

/// The inertance a free VMI flywheel spanned during a take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VmiTruth {
    pub b_min_kg: f64,
    pub b_max_kg: f64,
    pub gamma_min_mm: f64,
    pub gamma_max_mm: f64,
    /// The time average of the inertance over the cycles after the first, kg: what a VF take's
    /// fitted `b_kg` stands for (the time average of its fitted model's inertance), where the
    /// take's `b_kg` is the inertance at rest. `None` in a truth written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub b_mean_kg: Option<f64>,
}

/// The encoder log of a take and how its clock relates to the MTS clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderTruth {
    pub file: String,
    pub samples: usize,
    pub rate_hz: f64,
    pub counts_per_rev: f64,
    pub x_columns: XColumns,
    /// MTS time of the log's first sample, s (negative: the log started first).
    pub offset_s: f64,
    /// DAQ clock rate error: `t_mts = offset_s + t_daq / (1 + rate_error_ppm * 1e-6)`.
    pub rate_error_ppm: f64,
    /// Encoder zero, as a fraction of a count: counts = floor(G y / (2 pi) * cpr + zero) - first.
    pub zero_fraction_counts: f64,
    /// Flywheel position `y` at the first sample of the log, m (counts are relative to it).
    pub flywheel_at_first_sample_m: f64,
}

/// Cold-start excess applied to the take (first take of the campaign).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WarmUpTruth {
    pub excess: f64,
    pub time_s: f64,
}

/// Everything known about one synthetic take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TakeTruth {
    pub run_id: String,
    pub take: u32,
    pub take_id: String,
    pub config: Config,
    pub wave: Wave,
    pub amplitude_mm: f64,
    pub frequency_hz: f64,
    pub cycles: u32,
    /// MTS file, relative to the campaign folder, `/`-separated.
    pub file: String,
    pub seed: u64,
    pub n_samples: usize,
    pub sample_rate_hz: f64,
    pub duration_s: f64,
    /// MTS time at which the command starts (from rest) and ends, s.
    pub command_start_s: f64,
    pub command_end_s: f64,
    /// Wall-clock start of the MTS acquisition (header time minus duration), s since 1970.
    pub wall_start_s: f64,
    /// The device as simulated (`load_cell_offset_n` is this take's `F0`).
    pub device: DeviceParams,
    /// Inertance at rest (for VF the sliders at the inner stop), kg.
    pub b_kg: f64,
    pub j_kg_m2: f64,
    pub c_ns_per_m: f64,
    pub f_n: f64,
    pub k_e_n_per_m: f64,
    pub f0_n: f64,
    pub backlash_mm: f64,
    pub backlash_deg: f64,
    /// `b w^2 / k_e` at the take's frequency (how much form R's inertance drifts).
    pub stiffness_ratio: f64,
    pub servo: ServoTruth,
    pub vmi: Option<VmiTruth>,
    pub encoder: Option<EncoderTruth>,
    pub warm_up: Option<WarmUpTruth>,
    /// Phase of the 50 Hz hum at t = 0, rad.
    pub hum_phase_rad: f64,
}

/// A generated take, in memory, before it is written.
pub struct SynthTake {
    pub truth: TakeTruth,
    pub dt_s: f64,
    pub command_m: Vec<f64>,
    /// Actual actuator displacement (servo output), m.
    pub displacement_true_m: Vec<f64>,
    /// Measured displacement (with noise), m.
    pub displacement_m: Vec<f64>,
    /// Measured force (offset, hum and noise), N.
    pub force_n: Vec<f64>,
    /// The bench model's response to the actual displacement (noise free, `F0` included).
    pub response: BenchResponse,
    /// Encoder counts, when the take has a log.
    pub encoder_counts: Option<Vec<i64>>,
}

/// Where a take's files go and when it ran.
pub struct TakePlacement {
    pub file: String,
    pub encoder_file: Option<String>,
    pub wall_start_s: f64,
    pub warm_up: bool,
}

/// Longest integration step of the synthetic bench, s (8 steps per sample at 2048 Hz): the
/// synthetic takes stand for the continuous device, so their integrator error must stay below
/// the force noise of a harmonic averaged over the take. At the data rate it is an r.m.s. 2.0 N
/// at 5 mm / 5 Hz on the thesis device (0.48 N at 10 mm / 2 Hz, 0.43 N at 8 mm / 0.5 Hz, against
/// a reference at 1/131072 s); it repeats every cycle, so over the 195 cycles of a 5 Hz take it
/// is ~20 standard errors of each harmonic. At 1/16384 s: 0.066 / 0.024 / 0.005 N.
pub const SYNTH_MAX_STEP_S: f64 = 1.0 / 16384.0;

/// Bench options of a synthetic take (the converged step, no warm-up excess): for tests that
/// simulate their own takes.
pub fn synthetic_bench_options() -> BenchOptions {
    BenchOptions { max_step_s: SYNTH_MAX_STEP_S, ..BenchOptions::default() }
}

/// Generate one take.
pub fn generate(spec: &TakeSpec, p: &SynthParams, campaign_seed: u64, place: &TakePlacement) -> SynthTake {
    let take_id = spec.take_id();
    let seed = take_seed(campaign_seed, &take_id);
    let mut rng = NoiseRng::new(seed);
    let dt = 1.0 / p.rig.mts_rate_hz;
    let n = samples_for(spec, p);
    let cycles = cycles_for(spec, p);
    let run = spec.run;
    let exc = Excitation {
        wave: run.wave,
        amplitude_m: run.amplitude_mm * 1e-3,
        frequency_hz: run.frequency_hz,
        cycles,
        start_s: p.campaign.pre_roll_s,
    };
    let command = exc.sample(dt, n);
    let actual = p.servo.track(&command, dt);

    // draws, in a fixed order
    let mut device = p.device.get(run.config).clone();
    device.load_cell_offset_n += rng.range(-1.0, 1.0) * p.measurement.load_cell_offset_spread_n;
    let hum_phase = rng.range(0.0, 2.0 * std::f64::consts::PI);
    let enc_draws = (rng.uniform(), rng.uniform(), rng.range(-1.0, 1.0), rng.uniform());

    let warm = if place.warm_up && p.campaign.warm_up_excess > 0.0 {
        Some(WarmUpTruth { excess: p.campaign.warm_up_excess, time_s: p.campaign.warm_up_cycles / run.frequency_hz })
    } else {
        None
    };
    let options = BenchOptions {
        warm_up_excess: warm.as_ref().map_or(0.0, |w| w.excess),
        warm_up_time_s: warm.as_ref().map_or(1.0, |w| w.time_s),
        ..synthetic_bench_options()
    };
    let response = simulate_bench_with(&device, &p.rig, dt, &actual, &options, None);
    let displacement = p.measurement.measure_displacement(&actual, &mut rng);
    let force = p.measurement.measure_force(&response.force_n, dt, hum_phase, &mut rng);

    let g = p.rig.transmission_rad_per_m();
    let (encoder, counts) = match &place.encoder_file {
        Some(file) => {
            let c = &p.encoder.clock;
            let lead = c.lead_s[0] + (c.lead_s[1] - c.lead_s[0]) * enc_draws.0;
            let tail = c.tail_s[0] + (c.tail_s[1] - c.tail_s[0]) * enc_draws.1;
            let ppm = c.rate_error_ppm_max * enc_draws.2;
            let delta_x = 1.0 / p.rig.encoder_rate_hz;
            let span_daq = (lead + (n - 1) as f64 * dt + tail) * (1.0 + ppm * 1e-6);
            let clock = EncoderClock {
                offset_s: -lead,
                rate_error_ppm: ppm,
                delta_x_s: delta_x,
                samples: (span_daq / delta_x).floor() as usize + 1,
            };
            let counts = encoder_counts(&response.flywheel_m, dt, g, p.rig.encoder_counts_per_rev, &clock, enc_draws.3);
            let first = crate::model::measurement::sample_at(&response.flywheel_m, dt, clock.mts_time_s(0));
            (
                Some(EncoderTruth {
                    file: file.clone(),
                    samples: clock.samples,
                    rate_hz: p.rig.encoder_rate_hz,
                    counts_per_rev: p.rig.encoder_counts_per_rev,
                    x_columns: p.encoder.x_columns,
                    offset_s: clock.offset_s,
                    rate_error_ppm: ppm,
                    zero_fraction_counts: enc_draws.3,
                    flywheel_at_first_sample_m: first,
                }),
                Some(counts),
            )
        }
        None => (None, None),
    };

    // servo and VMI truth over the cycles after the first
    let from = ((exc.start_s + 1.0 / run.frequency_hz) / dt).ceil() as usize;
    let to = ((exc.end_s() / dt).floor() as usize).min(n - 1);
    let (lo, hi) = if from < to {
        actual[from..=to].iter().fold((f64::MAX, f64::MIN), |(l, h), s| (l.min(*s), h.max(*s)))
    } else {
        (0.0, 0.0)
    };
    let measured_amp = 0.5 * (hi - lo);
    let ratio = measured_amp / exc.amplitude_m;
    let v_peak = exc.peak_velocity_m_per_s();
    let vmi = response.gamma_m.as_ref().map(|gm| {
        let (bl, bh) = response.inertance_kg.iter().fold((f64::MAX, f64::MIN), |(l, h), b| (l.min(*b), h.max(*b)));
        let (gl, gh) = gm.iter().fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(*x), h.max(*x)));
        let b_mean_kg = (from < to).then(|| {
            let cycles = &response.inertance_kg[from..=to];
            cycles.iter().sum::<f64>() / cycles.len() as f64
        });
        VmiTruth { b_min_kg: bl, b_max_kg: bh, gamma_min_mm: gl * 1e3, gamma_max_mm: gh * 1e3, b_mean_kg }
    });
    let w = 2.0 * std::f64::consts::PI * run.frequency_hz;
    let truth = TakeTruth {
        run_id: run.id(),
        take: spec.take,
        take_id,
        config: run.config,
        wave: run.wave,
        amplitude_mm: run.amplitude_mm,
        frequency_hz: run.frequency_hz,
        cycles,
        file: place.file.clone(),
        seed,
        n_samples: n,
        sample_rate_hz: p.rig.mts_rate_hz,
        duration_s: (n - 1) as f64 * dt,
        command_start_s: exc.start_s,
        command_end_s: exc.end_s(),
        wall_start_s: place.wall_start_s,
        b_kg: device.inertance_kg,
        j_kg_m2: device.inertance_kg / (g * g),
        c_ns_per_m: device.damping_ns_per_m,
        f_n: device.friction_n(),
        k_e_n_per_m: device.series_stiffness_n_per_m,
        f0_n: device.load_cell_offset_n,
        backlash_mm: 2.0 * device.backlash_half_m * 1e3,
        backlash_deg: (2.0 * device.backlash_half_m * g).to_degrees(),
        stiffness_ratio: device.inertance_kg * w * w / device.series_stiffness_n_per_m,
        device,
        servo: ServoTruth {
            command_peak_velocity_m_per_s: v_peak,
            velocity_limited: p.servo.is_velocity_limited(v_peak),
            measured_amplitude_mm: measured_amp * 1e3,
            amplitude_ratio: ratio,
            shortfall: 1.0 - ratio,
        },
        vmi,
        encoder,
        warm_up: warm,
        hum_phase_rad: hum_phase,
    };
    SynthTake {
        truth,
        dt_s: dt,
        command_m: command,
        displacement_true_m: actual,
        displacement_m: displacement,
        force_n: force,
        response,
        encoder_counts: counts,
    }
}
