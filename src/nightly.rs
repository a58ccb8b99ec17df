//! `benchproc nightly`: ingest + fit + report in one go, redoing only what changed since the
//! last night, with a run log in the store and the exit status of design.md.

use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::cli::{GlobalOpts, Outcome};
use crate::ingest::{IngestConfig, IngestSummary};
use crate::rig::RigConfig;
use crate::store::{self, Store};

/// Ingest DIR, fit and report, doing only the work whose inputs changed.
///
/// Files are re-read only when their size or modification time changed (and re-ingested only
/// when their content hash did); the fits are recomputed when any take changed (the pooled
/// parameters, and the encoder takes that use the pooled series stiffness, depend on all takes);
/// the report is rebuilt when the fits or the catalog changed, and only files whose bytes change
/// are rewritten. Each run appends one JSON line to `<store>/nightly.log`.
///
/// Example: `benchproc nightly data/ --store store/ --out report/`
#[derive(Debug, clap::Args)]
pub struct NightlyArgs {
    /// Folder with the raw files (searched recursively; never modified).
    pub dir: PathBuf,
    /// Store [default: ./store].
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Report folder [default: ./reports].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Rig configuration (TOML).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Redo the fit and the report even if nothing changed.
    #[arg(long)]
    pub force: bool,
}

/// What was done last time, to decide what to redo (`<store>/nightly-state.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
struct State {
    /// Hash of everything the fit reads: the takes' source hashes, rig, benchproc version.
    fit_key: String,
    /// Hash of `fits.parquet` as the last nightly fit left it: fits written since then by hand
    /// (`fit` with other options, such as `--draw-seed`) are fitted again. Empty in a state
    /// written before it was recorded; the fits found then are taken as that night's.
    #[serde(default)]
    fits_hash: String,
    /// Hash of everything the report reads: fit tables, catalog, report folder.
    report_key: String,
}

/// One line of the run log.
#[derive(Debug, Clone, Serialize)]
pub struct NightlySummary {
    pub started_unix_s: u64,
    pub dir: String,
    pub ingest: IngestSummary,
    /// `fitted` or `unchanged`.
    pub fit: String,
    pub fit_takes: usize,
    pub fit_failed: usize,
    /// `written` or `unchanged`.
    pub report: String,
    pub report_files_rewritten: usize,
    pub seconds: f64,
    pub exit_status: u8,
}

const STATE_FILE: &str = "nightly-state.json";
const LOG_FILE: &str = "nightly.log";

fn hash_file(h: &mut blake3::Hasher, path: &Path) {
    match std::fs::read(path) {
        Ok(b) => {
            h.update(&(b.len() as u64).to_le_bytes());
            h.update(&b);
        }
        Err(_) => {
            h.update(b"missing");
        }
    }
}

fn fit_key(store: &Store, rig: &RigConfig) -> anyhow::Result<String> {
    let mut h = blake3::Hasher::new();
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    h.update(toml::to_string(rig).unwrap_or_default().as_bytes());
    for t in store.takes()? {
        h.update(t.take_id.as_bytes());
        for s in &t.source_hashes {
            h.update(s.as_bytes());
        }
    }
    Ok(h.finalize().to_hex().to_string())
}

fn fits_hash(store: &Store) -> String {
    let mut h = blake3::Hasher::new();
    hash_file(&mut h, &store.path("fits.parquet"));
    h.finalize().to_hex().to_string()
}

fn report_key(store: &Store, out: &Path) -> String {
    let mut h = blake3::Hasher::new();
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    h.update(out.display().to_string().as_bytes());
    for f in [store::CATALOG_JSON, "fits.parquet", "b_omega.parquet", "pooled.parquet"] {
        hash_file(&mut h, &store.path(f));
    }
    h.finalize().to_hex().to_string()
}

/// Run the nightly chain.
pub fn nightly(args: &NightlyArgs, g: GlobalOpts) -> anyhow::Result<NightlySummary> {
    let t0 = Instant::now();
    let started_unix_s =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let store_root = args.store.clone().unwrap_or_else(|| PathBuf::from(store::DEFAULT_STORE));
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("reports"));
    let rig = crate::rig::RigConfig::load_or_default(args.rig.as_deref())?;
    if !args.dir.is_dir() {
        anyhow::bail!("{} is not a folder", args.dir.display());
    }

    // 1. Ingest (incremental by itself).
    let cfg = IngestConfig { dir: args.dir.clone(), store: store_root.clone(), rig: rig.clone(), quiet: g.quiet };
    let (ingest, entries) = crate::ingest::ingest(&cfg)?;
    crate::ingest::report_entries(&entries, g.quiet);
    crate::ingest::warn_if_no_inputs(&ingest, &args.dir);
    let store = Store::open(&store_root)?;
    let state_path = store.path(STATE_FILE);
    let mut state: State =
        std::fs::read_to_string(&state_path).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();

    // 2. Fit, when any take (or the rig, or benchproc) changed, or the fits were written since by
    // hand.
    let key = fit_key(&store, &rig)?;
    let fits_there = store.path("fits.parquet").is_file();
    let fits_now = fits_hash(&store);
    if state.fits_hash.is_empty() {
        state.fits_hash = fits_now.clone();
    }
    let rewritten = fits_now != state.fits_hash;
    let (fit, fit_takes, fit_failed) = if args.force || key != state.fit_key || !fits_there || rewritten {
        let opts = crate::fit::FitOptions::default();
        let csv = store.path("fits.csv");
        let s = crate::fit::fit_store(&store, &rig, &opts, &csv, g.quiet)?;
        state.fit_key = key;
        state.fits_hash = fits_hash(&store);
        ("fitted".to_string(), s.takes, s.failed)
    } else {
        ("unchanged".to_string(), 0, 0)
    };
    write_state(&state_path, &state)?;

    // 3. Report, when the fits or the catalog changed.
    let rkey = report_key(&store, &out);
    let (report, rewritten) = if args.force || rkey != state.report_key || !out.join("index.html").is_file() {
        let s = crate::report::report_store(&store, &rig.constants, &out)?;
        state.report_key = rkey;
        ("written".to_string(), s.written)
    } else {
        ("unchanged".to_string(), 0)
    };
    write_state(&state_path, &state)?;

    let exit_status = if ingest.rejected > 0 || fit_failed > 0 { 1 } else { 0 };
    let summary = NightlySummary {
        started_unix_s,
        dir: args.dir.display().to_string(),
        ingest,
        fit,
        fit_takes,
        fit_failed,
        report,
        report_files_rewritten: rewritten,
        seconds: t0.elapsed().as_secs_f64(),
        exit_status,
    };
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(store.path(LOG_FILE))
        .with_context(|| format!("cannot append to {}", store.path(LOG_FILE).display()))?;
    writeln!(log, "{}", serde_json::to_string(&summary)?)?;
    Ok(summary)
}

fn write_state(path: &Path, state: &State) -> anyhow::Result<()> {
    let bytes = serde_json::to_vec_pretty(state)?;
    crate::store::parquet_io::write_bytes_atomic(path, &bytes)?;
    Ok(())
}

/// `benchproc nightly`.
pub fn run_cli(args: NightlyArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let s = nightly(&args, g)?;
    if g.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else if !g.quiet {
        println!("nightly: ingest {}", s.ingest);
        println!(
            "nightly: fit {}{}, report {}{} in {:.2} s",
            s.fit,
            if s.fit == "fitted" {
                format!(" ({} takes, {} failed)", s.fit_takes, s.fit_failed)
            } else {
                String::new()
            },
            s.report,
            if s.report == "written" {
                format!(" ({} files rewritten)", s.report_files_rewritten)
            } else {
                String::new()
            },
            s.seconds
        );
    }
    Ok(if s.exit_status == 0 { Outcome::Clean } else { Outcome::SomeRejected })
}
