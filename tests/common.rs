//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/formats/real/NAME`, the genuine exports of other labs.
pub fn real_file(name: &str) -> PathBuf {
    root().join("../shared/formats/real").join(name)
}

/// Path of the built `benchproc` binary.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_benchproc"))
}
