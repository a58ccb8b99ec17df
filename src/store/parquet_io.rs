//! Take series as Parquet files (float64 columns and the take id, LZ4), written atomically: a
//! temporary name in the same folder, then a rename, so a reader never sees half a file.

use polars::prelude::*;
use std::fs::File;
use std::path::Path;

use super::StoreError;

/// Codec of the store's Parquet files: LZ4 (the raw block format of the Parquet standard, which
/// pyarrow, DuckDB and polars read). Noisy float64 samples compress little with any codec. On a
/// thesis take (3.6 MB of text) zstd level 1, the codec before, made a file 0.38 of the text, LZ4
/// 0.47, but LZ4 writes it in 4.7 ms against 6.1 ms and reads it in 1.6 ms against 3.5 ms
/// (`cargo bench --bench micro ingest` compares the codecs). Thesis campaign, seed 1: ingest
/// 2.3-2.7 s -> 2.0-2.2 s, fit 7.1 -> 6.8 s (the same numbers), store 370 -> 523 MB.
const COMPRESSION: ParquetCompression = ParquetCompression::Lz4Raw;

/// Column statistics written: none. The store reads each file whole, so min/max statistics
/// would skip nothing, and computing them was 6 % of an ingest's CPU (thesis campaign, seed 1:
/// ingest 1.15 -> 1.06 s wall, the same data in the files).
fn statistics() -> StatisticsOptions {
    StatisticsOptions::empty()
}

/// Write `df` to `path` atomically, creating parent folders.
///
/// Columns are encoded on the calling thread (`set_parallel(false)`): callers already write
/// one file per rayon task, and a parallel writer blocking inside a rayon task lets that
/// worker steal further tasks (whole files) onto its stack, so an ingest held every parsed
/// take of the campaign in memory at once (1.5 GB for the 1 GB thesis campaign).
pub fn write_parquet_atomic(path: &Path, df: &mut DataFrame) -> Result<(), StoreError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| StoreError::io(dir, e))?;
    }
    let tmp = tmp_name(path);
    let file = File::create(&tmp).map_err(|e| StoreError::io(&tmp, e))?;
    ParquetWriter::new(file)
        .with_compression(COMPRESSION)
        .with_statistics(statistics())
        .set_parallel(false)
        .finish(df)
        .map_err(|e| StoreError::format(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| StoreError::io(path, e))
}

/// Write bytes to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| StoreError::io(dir, e))?;
    }
    let tmp = tmp_name(path);
    std::fs::write(&tmp, bytes).map_err(|e| StoreError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| StoreError::io(path, e))
}

fn tmp_name(path: &Path) -> std::path::PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Read a whole Parquet file, on the calling thread (`ParallelStrategy::None`): readers run one
/// take per rayon task, and a parallel read blocking inside a task lets the worker steal other
/// takes onto its stack (`fit` then held most of the campaign in memory at once).
pub fn read_parquet(path: &Path) -> Result<DataFrame, StoreError> {
    read(path, None)
}

/// [`read_parquet`] of the columns among `wanted` that the file has (a take's series without
/// its `take_id` column, which every row repeats: decoding it was 1 % of a campaign fit).
pub fn read_parquet_columns(path: &Path, wanted: &[&str]) -> Result<DataFrame, StoreError> {
    read(path, Some(wanted))
}

/// Read `path` on the calling thread, all its columns or those among `wanted` that it has.
fn read(path: &Path, wanted: Option<&[&str]>) -> Result<DataFrame, StoreError> {
    let file = File::open(path).map_err(|e| StoreError::io(path, e))?;
    let mut reader = ParquetReader::new(file);
    if let Some(wanted) = wanted {
        let schema = reader.schema().map_err(|e| StoreError::format(path, e.to_string()))?;
        let columns = wanted.iter().filter(|name| schema.contains(name)).map(|name| name.to_string()).collect();
        reader = reader.with_columns(Some(columns));
    }
    reader.read_parallel(ParallelStrategy::None).finish().map_err(|e| StoreError::format(path, e.to_string()))
}

/// A float64 column of `df` as a vector (nulls become NaN).
pub fn f64_column(df: &DataFrame, name: &str, path: &Path) -> Result<Vec<f64>, StoreError> {
    let col = df.column(name).map_err(|_| StoreError::format(path, format!("missing column `{name}`")))?;
    let ca = col.f64().map_err(|_| StoreError::format(path, format!("column `{name}` is not float64")))?;
    // Without nulls the values are copied as they are, in one piece where the column is one
    // (the per-value null check of `iter` was a quarter of reading a take); a null reads as NaN.
    if let Ok(values) = ca.cont_slice() {
        return Ok(values.to_vec());
    }
    if ca.null_count() == 0 {
        return Ok(ca.into_no_null_iter().collect());
    }
    Ok(ca.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// The MTS part of a take: `take_id`, `t_s`, `displacement_m`, `force_n` and optionally `command_m`.
pub fn mts_frame(
    take_id: &str,
    t_s: &[f64],
    displacement_m: &[f64],
    force_n: &[f64],
    command_m: Option<&[f64]>,
) -> PolarsResult<DataFrame> {
    let n = t_s.len();
    let mut cols = vec![
        take_id_column(take_id, n)?,
        Column::new("t_s".into(), t_s),
        Column::new("displacement_m".into(), displacement_m),
        Column::new("force_n".into(), force_n),
    ];
    if let Some(c) = command_m {
        cols.push(Column::new("command_m".into(), c));
    }
    DataFrame::new(n, cols)
}

/// The encoder part of a take: `take_id`, `t_s` (DAQ clock), `theta_rad`.
pub fn encoder_frame(take_id: &str, t_s: &[f64], theta_rad: &[f64]) -> PolarsResult<DataFrame> {
    let n = t_s.len();
    DataFrame::new(
        n,
        vec![take_id_column(take_id, n)?, Column::new("t_s".into(), t_s), Column::new("theta_rad".into(), theta_rad)],
    )
}

/// The `take_id` column of a take's file: the one id on every row, as an enum of that one
/// value, which Parquet stores as a dictionary of one string and its keys (any reader gets the
/// strings). As a string column the writer first estimated its cardinality and then built its
/// dictionary row by row: 10 % of an ingest's CPU (thesis campaign, seed 1).
fn take_id_column(take_id: &str, n: usize) -> PolarsResult<Column> {
    let one = DataType::from_frozen_categories(FrozenCategories::new([take_id])?);
    Column::new_scalar("take_id".into(), Scalar::from(PlSmallStr::from(take_id)), n).cast(&one)
}

/// A numeric column as options, non-finite values and nulls as `None` (missing column: all `None`).
pub fn opt_f64_column(df: &DataFrame, name: &str) -> Vec<Option<f64>> {
    match df.column(name).ok().and_then(|c| c.cast(&DataType::Float64).ok()) {
        Some(c) => c.f64().map(|ca| ca.iter().map(|v| v.filter(|x| x.is_finite())).collect()).unwrap_or_default(),
        None => vec![None; df.height()],
    }
}

/// A string column, nulls as empty strings (missing column: all empty).
pub fn str_column(df: &DataFrame, name: &str) -> Vec<String> {
    match df.column(name).ok().and_then(|c| c.str().ok().cloned()) {
        Some(ca) => ca.iter().map(|v| v.unwrap_or_default().to_string()).collect(),
        None => vec![String::new(); df.height()],
    }
}
