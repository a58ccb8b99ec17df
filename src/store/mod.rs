//! The columnar store: one Parquet file per take under a Hive-partitioned `takes/` tree,
//! plus `catalog.parquet` (and `catalog.json`) describing every input file ever seen.

pub mod catalog;
pub mod parquet_io;

pub use catalog::{CatalogEntry, ChannelInfo, FileKind, FileStatus};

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

impl Store {
    /// A store at `root`, created if it does not exist yet.
    pub fn create(root: &Path) -> Result<Store, StoreError> {
        std::fs::create_dir_all(root).map_err(|e| StoreError::io(root, e))?;
        Ok(Store { root: root.to_path_buf() })
    }

    /// An existing store (one that holds a catalog).
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        let store = Store { root: root.to_path_buf() };
        let cat = store.path(CATALOG_JSON);
        if !cat.is_file() {
            return Err(StoreError::format(
                root,
                "no catalog here: run `benchproc ingest DIR --store` with this path first",
            ));
        }
        Ok(store)
    }

    /// Absolute path of a store-relative path.
    pub fn path(&self, rel_path: &str) -> PathBuf {
        self.root.join(rel_path)
    }

    /// The catalog (empty for a new store).
    pub fn catalog(&self) -> Result<Vec<CatalogEntry>, StoreError> {
        let p = self.path(CATALOG_JSON);
        if !p.is_file() {
            return Ok(Vec::new());
        }
        let text = std::fs::read_to_string(&p).map_err(|e| StoreError::io(&p, e))?;
        serde_json::from_str(&text).map_err(|e| StoreError::format(&p, format!("unreadable catalog: {e}")))
    }

    /// Replace the catalog (JSON and Parquet), atomically each.
    pub fn write_catalog(&self, entries: &[CatalogEntry]) -> Result<(), StoreError> {
        let json = serde_json::to_vec_pretty(entries).map_err(|e| StoreError::format(&self.root, e.to_string()))?;
        let mut df = catalog::catalog_frame(entries).map_err(|e| StoreError::format(&self.root, e.to_string()))?;
        parquet_io::write_parquet_atomic(&self.path(CATALOG_PARQUET), &mut df)?;
        parquet_io::write_bytes_atomic(&self.path(CATALOG_JSON), &json)
    }

    /// Every ingested take, sorted by take id: MTS files that were not rejected, with their encoder log.
    pub fn takes(&self) -> Result<Vec<TakeRecord>, StoreError> {
        Ok(takes_from_catalog(&self.catalog()?))
    }

    /// The SI series of a take.
    pub fn read_take(&self, rec: &TakeRecord) -> Result<TakeSeries, StoreError> {
        let p = self.path(&rec.series_path);
        let [t_s, displacement_m, force_n, command_m] =
            <[Option<Vec<f64>>; 4]>::try_from(parquet_io::read_f64_columns(&p, &MTS_COLUMNS)?).expect("four columns");
        let missing = |name: &str| StoreError::format(&p, format!("missing column `{name}`"));
        let encoder = match &rec.encoder_path {
            Some(ep) => {
                let p = self.path(ep);
                let [t_s, theta_rad] =
                    <[Option<Vec<f64>>; 2]>::try_from(parquet_io::read_f64_columns(&p, &ENCODER_COLUMNS)?)
                        .expect("two columns");
                let missing = |name: &str| StoreError::format(&p, format!("missing column `{name}`"));
                Some(EncoderSeries {
                    t_s: t_s.ok_or_else(|| missing("t_s"))?,
                    theta_rad: theta_rad.ok_or_else(|| missing("theta_rad"))?,
                })
            }
            None => None,
        };
        Ok(TakeSeries {
            t_s: t_s.ok_or_else(|| missing("t_s"))?,
            displacement_m: displacement_m.ok_or_else(|| missing("displacement_m"))?,
            force_n: force_n.ok_or_else(|| missing("force_n"))?,
            command_m,
            encoder,
        })
    }

    /// Write a table into the store atomically (`rel_path` relative to the root).
    pub fn write_parquet(&self, rel_path: &str, df: &mut polars::prelude::DataFrame) -> Result<(), StoreError> {
        parquet_io::write_parquet_atomic(&self.path(rel_path), df)
    }

    /// Read a table of the store.
    pub fn read_parquet(&self, rel_path: &str) -> Result<polars::prelude::DataFrame, StoreError> {
        parquet_io::read_parquet(&self.path(rel_path))
    }
}

/// File names of the catalog inside the store.
/// The float64 columns read of a take's MTS file and of its encoder file.
const MTS_COLUMNS: [&str; 4] = ["t_s", "displacement_m", "force_n", "command_m"];
const ENCODER_COLUMNS: [&str; 2] = ["t_s", "theta_rad"];

pub const CATALOG_JSON: &str = "catalog.json";
pub const CATALOG_PARQUET: &str = "catalog.parquet";

/// Store-relative path of a take's MTS series (Hive-partitioned by configuration and wave).
pub fn series_rel_path(run: &RunName, take_id: &str) -> String {
    format!("takes/config={}/wave={}/{take_id}.parquet", run.config, run.wave)
}

/// Store-relative path of a take's encoder series.
pub fn encoder_rel_path(run: &RunName, take_id: &str) -> String {
    format!("encoder/config={}/wave={}/{take_id}.parquet", run.config, run.wave)
}

/// Unique take id: the run id, with `_take{n}` for repeats beyond the first.
pub fn take_id(run: &RunName, take: u32) -> String {
    if take <= 1 { run.id() } else { format!("{}_take{take}", run.id()) }
}

/// Pair MTS entries with encoder entries by take id.
pub fn takes_from_catalog(entries: &[CatalogEntry]) -> Vec<TakeRecord> {
    use crate::runname::{Config, Wave};
    let usable = |e: &&CatalogEntry| e.status != FileStatus::Rejected && e.take_id.is_some() && e.series_path.is_some();
    let mut out: Vec<TakeRecord> = entries
        .iter()
        .filter(usable)
        .filter(|e| e.kind == catalog::FileKind::Mts)
        .filter_map(|e| {
            let run = RunName {
                config: Config::parse(e.config.as_deref()?)?,
                wave: Wave::parse(e.wave.as_deref()?)?,
                amplitude_mm: e.amplitude_mm?,
                frequency_hz: e.frequency_hz?,
            };
            let tid = e.take_id.clone()?;
            let enc = entries
                .iter()
                .filter(usable)
                .find(|x| x.kind == catalog::FileKind::Encoder && x.take_id.as_deref() == Some(&tid));
            let mut source_hashes = vec![e.hash.clone()];
            if let Some(x) = enc {
                source_hashes.push(x.hash.clone());
            }
            Some(TakeRecord {
                run,
                take: e.take.unwrap_or(1),
                take_id: tid,
                series_path: e.series_path.clone()?,
                encoder_path: enc.and_then(|x| x.series_path.clone()),
                source_hashes,
            })
        })
        .collect();
    out.sort_by(|a, b| a.take_id.cmp(&b.take_id));
    out
}
