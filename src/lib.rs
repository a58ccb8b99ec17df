//! benchproc: raw MTS and LabVIEW files of a hydraulic two-terminal flywheel test bench
//! in, identified model parameters, figures, a report and quarter-car simulations out.

pub mod cli;
pub mod export;
pub mod fit;
pub mod ingest;
pub mod memory;
pub mod model;
pub mod nightly;
pub mod profile;
pub mod progress;
pub mod report;
pub mod rig;
pub mod runname;
pub mod sim;
pub mod store;
pub mod synth;
