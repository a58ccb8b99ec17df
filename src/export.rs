//! (to be written: see the issue for the `export` command)

use crate::cli::{GlobalOpts, Outcome};

/// (not yet available)
#[derive(Debug, clap::Args)]
pub struct ExportArgs {}

pub fn run_cli(_args: ExportArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`export` is not available in this build yet")
}

/// The parameter-file schema the export writes (defined with the simulator that reads it).
pub use crate::sim::params_file::{Estimate, ExportedParams, InertanceTable, Provenance, VmiDescription, read_params_file, write_params_file};
