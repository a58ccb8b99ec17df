//! The command line: clap-derived options of every command, turned into validated
//! configurations and handed to the library; exit status as design.md fixes it.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Options every command understands.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct GlobalOpts {
    /// Print nothing but errors (no progress bar, no summary).
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long, global = true)]
    pub json: bool,
}

/// Turn raw MTS and LabVIEW exports of the flywheel test bench into identified
/// model parameters, SVG figures, an HTML report and quarter-car simulations.
///
/// Typical night: `benchproc nightly data/` (= ingest + fit + report, redoing only what changed).
/// The store defaults to `./store`; `--store` always overrides it.
#[derive(Debug, Parser)]
#[command(name = "benchproc", version, propagate_version = true)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalOpts,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Ingest(crate::ingest::IngestArgs),
    Inspect(crate::ingest::InspectArgs),
    Fit(crate::fit::FitArgs),
    Report(crate::report::ReportArgs),
    Nightly(crate::nightly::NightlyArgs),
    Export(crate::export::ExportArgs),
    Simulate(crate::sim::SimulateArgs),
    Synth(crate::synth::SynthArgs),
}

/// What a command reports back: whether every input was usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything went through.
    Clean,
    /// The command ran, but some inputs were rejected (each named on stderr).
    SomeRejected,
}

impl Outcome {
    pub fn exit_code(self) -> ExitCode {
        match self {
            Outcome::Clean => ExitCode::SUCCESS,
            Outcome::SomeRejected => ExitCode::from(1),
        }
    }
}

/// Parse the command line and run the command.
pub fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let g = cli.global;
    let outcome = match cli.command {
        Command::Ingest(a) => crate::ingest::run_cli(a, g)?,
        Command::Inspect(a) => crate::ingest::inspect_cli(a, g)?,
        Command::Fit(a) => crate::fit::run_cli(a, g)?,
        Command::Report(a) => crate::report::run_cli(a, g)?,
        Command::Nightly(a) => crate::nightly::run_cli(a, g)?,
        Command::Export(a) => crate::export::run_cli(a, g)?,
        Command::Simulate(a) => crate::sim::run_cli(a, g)?,
        Command::Synth(a) => crate::synth::run_cli(a, g)?,
    };
    Ok(outcome.exit_code())
}
