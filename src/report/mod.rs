//! (to be written: see the issue for the `report` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct ReportArgs {}

pub fn run_cli(_args: ReportArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`report` is not available in this build yet")
}
