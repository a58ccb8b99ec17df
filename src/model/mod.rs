//! The reference bench model of model.md: one place for the equations that synth simulates,
//! fit identifies and report overlays.

pub mod bench;
pub mod params;

pub use bench::{simulate_bench, BenchResponse};
pub use params::{DeviceParams, VmiParams};
