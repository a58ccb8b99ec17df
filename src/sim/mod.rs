//! (to be written: see the issue for the `sim` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {}

pub fn run_cli(_args: SimulateArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`sim` is not available in this build yet")
}
