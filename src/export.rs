//! (to be written: see the issue for the `export` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct ExportArgs {}

pub fn run_cli(_args: ExportArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`export` is not available in this build yet")
}
