//! The catalog: one row per input file ever seen, with its content hash, layout, run fields,
//! channels and original units, rows, rate and status; kept as `catalog.json` and `catalog.parquet`.

use polars::prelude::*;
use serde::{Deserialize, Serialize};

use crate::ingest::formats::{Channel, Role};

/// Outcome of ingesting one file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FileStatus {
    Ok,
    /// Ingested, but something unusual was handled (see `message`).
    Warning,
    /// Not ingested (see `message`).
    Rejected,
}

impl FileStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            FileStatus::Ok => "ok",
            FileStatus::Warning => "warning",
            FileStatus::Rejected => "rejected",
        }
    }
}

/// What a file is to a take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FileKind {
    /// MTS force/displacement export.
    Mts,
    /// Encoder log.
    Encoder,
    /// Not understood (rejected before its content told).
    Unknown,
}

/// One channel of a file as the catalog keeps it (no samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelInfo {
    pub name: String,
    /// Unit as written in the file.
    pub unit: String,
    pub role: String,
    pub si_unit: String,
    pub si_scale: f64,
}

impl ChannelInfo {
    pub fn from_channel(c: &Channel) -> ChannelInfo {
        let role = serde_json::to_value(c.role).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
        ChannelInfo {
            name: c.name.clone(),
            unit: c.unit.clone(),
            role,
            si_unit: c.si_unit.clone(),
            si_scale: c.si_scale,
        }
    }

    pub fn has_role(&self, role: Role) -> bool {
        serde_json::to_value(role).ok().and_then(|v| v.as_str().map(|s| s == self.role)).unwrap_or(false)
    }
}

/// One input file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CatalogEntry {
    /// Path of the input file as found under the ingested folder (`/`-separated).
    pub path: String,
    pub size_bytes: u64,
    /// Modification time (ns since the epoch) when the file was hashed: with the size, lets a
    /// rerun skip reading files that were not touched.
    #[serde(default)]
    pub mtime_ns: Option<u128>,
    /// BLAKE3 hash of the file's bytes, hex.
    pub hash: String,
    pub kind: FileKind,
    pub layout: Option<String>,
    pub encoding: Option<String>,
    pub decimal_separator: Option<String>,
    pub run_id: Option<String>,
    pub config: Option<String>,
    pub wave: Option<String>,
    pub amplitude_mm: Option<f64>,
    pub frequency_hz: Option<f64>,
    pub take: Option<u32>,
    /// Unique take id within the store (`run_id`, plus `_take{n}` for repeats).
    pub take_id: Option<String>,
    pub channels: Vec<ChannelInfo>,
    pub rows: Option<u64>,
    pub blocks: Option<u64>,
    pub sample_rate_hz: Option<f64>,
    pub t_start_s: Option<f64>,
    pub t_end_s: Option<f64>,
    pub status: FileStatus,
    /// Warnings or the reason for rejection, `; `-separated; empty when all was well.
    pub message: String,
    /// Where the SI series of this file lives, relative to the store root.
    pub series_path: Option<String>,
    /// Set when the file was rejected because another file holds the same take.
    #[serde(default)]
    pub duplicate_of: Option<String>,
}

impl CatalogEntry {
    /// A rejected file: only what is known before (or without) its content.
    pub fn rejected(path: String, size_bytes: u64, hash: String, message: String) -> CatalogEntry {
        CatalogEntry {
            path,
            size_bytes,
            mtime_ns: None,
            hash,
            kind: FileKind::Unknown,
            layout: None,
            encoding: None,
            decimal_separator: None,
            run_id: None,
            config: None,
            wave: None,
            amplitude_mm: None,
            frequency_hz: None,
            take: None,
            take_id: None,
            channels: Vec::new(),
            rows: None,
            blocks: None,
            sample_rate_hz: None,
            t_start_s: None,
            t_end_s: None,
            status: FileStatus::Rejected,
            message,
            series_path: None,
            duplicate_of: None,
        }
    }
}

/// The catalog as a DataFrame, for `catalog.parquet` (channels as JSON text, units as `name=unit;...`).
pub fn catalog_frame(entries: &[CatalogEntry]) -> PolarsResult<DataFrame> {
    fn col_str(name: &str, v: Vec<Option<String>>) -> Column {
        Column::new(name.into(), v)
    }
    let s = |f: &dyn Fn(&CatalogEntry) -> Option<String>| entries.iter().map(f).collect::<Vec<_>>();
    let cols = vec![
        col_str("path", s(&|e| Some(e.path.clone()))),
        Column::new("size_bytes".into(), entries.iter().map(|e| e.size_bytes).collect::<Vec<u64>>()),
        col_str("hash", s(&|e| Some(e.hash.clone()))),
        col_str("kind", s(&|e| serde_json::to_value(e.kind).ok().and_then(|v| v.as_str().map(String::from)))),
        col_str("layout", s(&|e| e.layout.clone())),
        col_str("encoding", s(&|e| e.encoding.clone())),
        col_str("decimal_separator", s(&|e| e.decimal_separator.clone())),
        col_str("run_id", s(&|e| e.run_id.clone())),
        col_str("config", s(&|e| e.config.clone())),
        col_str("wave", s(&|e| e.wave.clone())),
        Column::new("amplitude_mm".into(), entries.iter().map(|e| e.amplitude_mm).collect::<Vec<_>>()),
        Column::new("frequency_hz".into(), entries.iter().map(|e| e.frequency_hz).collect::<Vec<_>>()),
        Column::new("take".into(), entries.iter().map(|e| e.take).collect::<Vec<_>>()),
        col_str("take_id", s(&|e| e.take_id.clone())),
        col_str(
            "units",
            s(&|e| Some(e.channels.iter().map(|c| format!("{}={}", c.name, c.unit)).collect::<Vec<_>>().join(";"))),
        ),
        col_str("channels_json", s(&|e| serde_json::to_string(&e.channels).ok())),
        Column::new("rows".into(), entries.iter().map(|e| e.rows).collect::<Vec<_>>()),
        Column::new("blocks".into(), entries.iter().map(|e| e.blocks).collect::<Vec<_>>()),
        Column::new("sample_rate_hz".into(), entries.iter().map(|e| e.sample_rate_hz).collect::<Vec<_>>()),
        Column::new("t_start_s".into(), entries.iter().map(|e| e.t_start_s).collect::<Vec<_>>()),
        Column::new("t_end_s".into(), entries.iter().map(|e| e.t_end_s).collect::<Vec<_>>()),
        col_str("status", s(&|e| Some(e.status.as_str().to_string()))),
        col_str("message", s(&|e| Some(e.message.clone()))),
        col_str("series_path", s(&|e| e.series_path.clone())),
    ];
    DataFrame::new(entries.len(), cols)
}
