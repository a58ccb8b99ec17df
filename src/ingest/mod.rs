//! `benchproc ingest` and `benchproc inspect`: find every run file under a folder, parse it,
//! pair MTS files with encoder logs by run name, and write SI series plus a catalog to the store.

pub mod formats;

use std::path::PathBuf;

use crate::cli::{GlobalOpts, Outcome};

/// Parse every run file under DIR into the store (incremental: unchanged files are skipped).
///
/// Example: `benchproc ingest data/ --store store/`
#[derive(Debug, clap::Args)]
pub struct IngestArgs {
    /// Folder with the raw MTS exports and encoder logs (searched recursively; never modified).
    pub dir: PathBuf,
    /// Store to write (default: ./store).
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Rig configuration (TOML): constants and channel-role overrides.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Show what one file holds: layout, encoding, channels with roles and units, rows, rate, warnings.
///
/// Example: `benchproc inspect data/CF-sin3-0.05.txt --json`
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The file to read.
    pub file: PathBuf,
    /// Rig configuration (TOML): channel-role overrides.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

pub fn run_cli(_args: IngestArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("ingest: being written")
}

pub fn inspect_cli(_args: InspectArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("inspect: being written")
}
