//! (to be written: see the issue for the `nightly` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct NightlyArgs {}

pub fn run_cli(_args: NightlyArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`nightly` is not available in this build yet")
}
