//! Quarter-car and bench simulation from exported parameters: `benchproc simulate`.
//! The quarter car of thesis ch. 3 (CMI eq. 3.52, VMI eq. 3.136), its metrics, CSV/SVG output.

pub mod integrate;
pub mod lti;
pub mod params_file;
pub mod quarter_car;

use crate::cli::{GlobalOpts, Outcome};

/// (being written)
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {}

pub fn run_cli(_args: SimulateArgs, _g: GlobalOpts) -> anyhow::Result<Outcome> {
    anyhow::bail!("`sim` is not available in this build yet")
}
