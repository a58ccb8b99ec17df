//! Integration tests of benchproc: one binary, one module per topic.

mod common;
mod fit;
mod formats;
mod ingest;
mod model;
mod pipeline;
mod report;
mod sim;
mod synth;
