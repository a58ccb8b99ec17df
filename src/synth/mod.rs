//! `benchproc synth`: write a synthetic campaign (the thesis grid or a small one) in the real
//! MTS and LabVIEW file formats, with `truth.json` holding the true parameters of every take.

pub mod clock;
pub mod grid;
pub mod params;
pub mod take;
pub mod write;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::cli::{GlobalOpts, Outcome};
pub use grid::{Preset, TakeSpec};
pub use params::SynthParams;
pub use take::{SynthTake, TakeTruth};
pub use write::MtsLayout;

/// Write a synthetic campaign in the real file formats, with its truth.
///
/// The thesis preset is Tables 4.1-4.5 (269 takes, about 1 GB); `small` is nine short takes.
/// The same seed and parameters give byte-identical files.
///
/// Example: `benchproc synth --out campaign/ --seed 7 --preset small`
///
/// Parameters: `benchproc synth --print-params > params.toml`, edit, then `--params params.toml`.
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Folder to write into (created if missing; files of the same names are replaced).
    #[arg(long, required_unless_present = "print_params")]
    pub out: Option<PathBuf>,
    /// Campaign seed: every take's noise and draws derive from it and the take id.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Which grid to write.
    #[arg(long, value_enum, default_value_t = Preset::Thesis)]
    pub preset: Preset,
    /// Model, rig, servo, noise, encoder and campaign parameters (TOML); unset keys keep the
    /// documented thesis defaults.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Layout of the MTS force/displacement files.
    #[arg(long, value_enum, default_value_t = MtsLayout::Mts793)]
    pub layout: MtsLayout,
    /// Print the effective parameters as TOML and exit.
    #[arg(long)]
    pub print_params: bool,
}

/// The whole truth of a campaign, written as `truth.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignTruth {
    pub generator: String,
    pub seed: u64,
    pub preset: Preset,
    pub layout: MtsLayout,
    /// Offset of the PC (LabVIEW header) clock against the MTS controller's clock, s.
    pub pc_clock_skew_s: f64,
    pub params: SynthParams,
    pub takes: Vec<TakeTruth>,
}

/// What a written campaign amounts to.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignSummary {
    pub out: String,
    pub takes: usize,
    pub files: usize,
    pub bytes: u64,
    pub seconds: f64,
}

/// Errors of writing a campaign.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("cannot write {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// Sub-folder of a configuration's files.
fn folder(c: crate::runname::Config) -> &'static str {
    c.as_str()
}

/// Write `bytes` to `path` through a temporary name and a rename.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SynthError> {
    let io = |source| SynthError::Io { path: path.display().to_string(), source };
    let tmp = path.with_file_name(format!(".{}.tmp", path.file_name().and_then(|s| s.to_str()).unwrap_or("synth")));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Placement of every take: file names, wall-clock start, warm-up (first take only).
pub fn plan(specs: &[TakeSpec], p: &SynthParams) -> Vec<take::TakePlacement> {
    let mut wall = clock::parse_datetime(&p.campaign.start).expect("validated start time");
    specs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let stem = s.file_stem();
            let dir = folder(s.run.config);
            let place = take::TakePlacement {
                file: format!("{dir}/{stem}.txt"),
                encoder_file: p.encoder.configs.contains(&s.run.config).then(|| format!("{dir}/{stem}.lvm")),
                wall_start_s: wall,
                warm_up: i == 0,
            };
            wall += take::duration_for(s, p) + p.campaign.pause_s;
            place
        })
        .collect()
}

/// Generate and write a campaign; returns its truth (also written to `out/truth.json`).
pub fn write_campaign(
    out: &Path,
    specs: &[TakeSpec],
    p: &SynthParams,
    seed: u64,
    preset: Preset,
    layout: MtsLayout,
    quiet: bool,
) -> Result<(CampaignTruth, CampaignSummary), SynthError> {
    let t0 = std::time::Instant::now();
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| SynthError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    for s in specs {
        let d = out.join(folder(s.run.config));
        std::fs::create_dir_all(&d).map_err(io(&d))?;
    }
    let places = plan(specs, p);
    let mut campaign_rng = crate::model::measurement::NoiseRng::new(take::take_seed(seed, "campaign"));
    let skew = campaign_rng.range(-1.0, 1.0) * p.campaign.pc_clock_skew_s_max;
    let bar = crate::progress::bar(specs.len() as u64, "synth", quiet);
    let results: Vec<Result<(TakeTruth, u64, usize), SynthError>> = specs
        .par_iter()
        .zip(places.par_iter())
        .enumerate()
        .map(|(i, (spec, place))| {
            let t = take::generate(spec, p, seed, place);
            let ch = write::MtsChannels {
                dt_s: t.dt_s,
                displacement_m: &t.displacement_m,
                force_n: &t.force_n,
                command_m: &t.command_m,
            };
            let bytes = match layout {
                MtsLayout::Mts793 => write::mts793(&ch, place.wall_start_s),
                MtsLayout::Testsuite => write::testsuite(&ch, place.wall_start_s, &spec.file_stem(), i),
                MtsLayout::Plain => write::plain(&ch),
            };
            let mut total = bytes.len() as u64;
            let mut files = 1;
            write_atomic(&out.join(&place.file), &bytes)?;
            drop(bytes);
            if let (Some(enc), Some(counts)) = (&t.truth.encoder, &t.encoder_counts) {
                let wall = place.wall_start_s + enc.offset_s + skew;
                let lvm = write::lvm(counts, 1.0 / enc.rate_hz, wall, enc.x_columns);
                total += lvm.len() as u64;
                files += 1;
                write_atomic(&out.join(&enc.file), &lvm)?;
            }
            bar.inc(1);
            Ok((t.truth, total, files))
        })
        .collect();
    bar.finish_and_clear();
    let mut takes = Vec::with_capacity(results.len());
    let (mut bytes, mut files) = (0u64, 0usize);
    for r in results {
        let (truth, b, f) = r?;
        takes.push(truth);
        bytes += b;
        files += f;
    }
    let truth = CampaignTruth {
        generator: format!("benchproc synth {}", env!("CARGO_PKG_VERSION")),
        seed,
        preset,
        layout,
        pc_clock_skew_s: skew,
        params: p.clone(),
        takes,
    };
    let json = serde_json::to_vec_pretty(&truth).expect("truth serialises");
    bytes += json.len() as u64;
    files += 1;
    write_atomic(&out.join("truth.json"), &json)?;
    let summary = CampaignSummary {
        out: out.display().to_string(),
        takes: truth.takes.len(),
        files,
        bytes,
        seconds: t0.elapsed().as_secs_f64(),
    };
    Ok((truth, summary))
}

pub fn run_cli(args: SynthArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let params = match &args.params {
        Some(path) => SynthParams::load(path)?,
        None => SynthParams::default(),
    };
    if args.print_params {
        print!("{}", params.to_toml());
        return Ok(Outcome::Clean);
    }
    let out = args.out.expect("clap requires --out");
    let specs = grid::takes(args.preset);
    let (_, summary) = write_campaign(&out, &specs, &params, args.seed, args.preset, args.layout, g.quiet)?;
    if g.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else if !g.quiet {
        eprintln!(
            "synth: {} takes, {} files, {:.1} MB in {} ({:.1} s)",
            summary.takes,
            summary.files,
            summary.bytes as f64 / 1e6,
            summary.out,
            summary.seconds
        );
    }
    Ok(Outcome::Clean)
}
