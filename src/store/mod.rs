//! The columnar store: one Parquet file per take under a Hive-partitioned `takes/` tree,
//! plus `catalog.parquet` (and `catalog.json`) describing every input file ever seen.

mod catalog;
mod parquet_io;




use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::runname::RunName;

/// Default store location, relative to the working directory.
pub const DEFAULT_STORE: &str = "store";

/// Time series of one take, in SI, as the fitter and the report read it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TakeSeries {
    /// MTS time, s.
    pub t_s: Vec<f64>,
    /// Measured terminal displacement `S`, m.
    pub displacement_m: Vec<f64>,
    /// Measured force `F`, N.
    pub force_n: Vec<f64>,
    /// Displacement command, m, when the file logged it.
    pub command_m: Option<Vec<f64>>,
    /// The take's encoder log, on its own clock, when there was one.
    pub encoder: Option<EncoderSeries>,
}

/// Encoder log of a take: flywheel angle on the DAQ's clock (not aligned to the MTS clock).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EncoderSeries {
    /// DAQ time, s.
    pub t_s: Vec<f64>,
    /// Flywheel angle `theta`, rad.
    pub theta_rad: Vec<f64>,
}

/// One ingested take: which run, which repeat, and where its series live in the store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TakeRecord {
    pub run: RunName,
    pub take: u32,
    /// `run_id` plus `_take{n}` for repeats beyond the first: unique within a campaign.
    pub take_id: String,
    /// Path of the MTS series, relative to the store root.
    pub series_path: String,
    /// Path of the encoder series, relative to the store root.
    pub encoder_path: Option<String>,
    /// Content hashes of the input files this take was made from (MTS, then encoder).
    pub source_hashes: Vec<String>,
}

/// A store on disk.
#[derive(Debug, Clone)]
pub struct Store {
    pub root: PathBuf,
}

/// Problems with the store itself (not with an input file).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("store {path}: {message}")]
    Format { path: String, message: String },
}

impl StoreError {
    pub fn io(path: &Path, source: std::io::Error) -> StoreError {
        StoreError::Io { path: path.display().to_string(), source }
    }
    pub fn format(path: &Path, message: impl Into<String>) -> StoreError {
        StoreError::Format { path: path.display().to_string(), message: message.into() }
    }
}
