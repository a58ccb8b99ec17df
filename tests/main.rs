//! Integration tests of benchproc: one binary, one module per topic.

mod common;
mod formats;
mod ingest;
mod fit;
mod model;
mod report;
mod sim;
mod synth;
