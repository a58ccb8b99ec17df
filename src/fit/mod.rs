//! (to be written: see the issue for the `fit` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct FitArgs {}

pub fn run_cli(_args: FitArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`fit` is not available in this build yet")
}
