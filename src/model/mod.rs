//! The reference bench model of model.md: one place for the equations that synth simulates,
//! fit identifies and report overlays, plus the servo, excitation and measurement around it.

pub mod bench;
pub mod excitation;
pub mod measurement;
pub mod params;
pub mod servo;
pub mod smoothing;

pub use bench::{
    BenchEnergy, BenchOptions, BenchResponse, BenchState, integration_step_s, lanes_side_by_side, simulate_bench,
    simulate_bench_force, simulate_bench_force_with, simulate_bench_forces, simulate_bench_forces_from,
    simulate_bench_forces_on, simulate_bench_with, substeps_per_sample,
};
pub use excitation::Excitation;
pub use params::{DeviceParams, ParamError, VmiParams};
pub use servo::ServoParams;
