//! (to be written: see the issue for the `synth` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct SynthArgs {}

pub fn run_cli(_args: SynthArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`synth` is not available in this build yet")
}
