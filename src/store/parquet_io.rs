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
    write_frame(std::io::BufWriter::new(file), df).map_err(|e| StoreError::format(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| StoreError::io(path, e))
}

/// Rows per row group, at most: polars' default (`ParquetWriter`'s `512 * 512`; a frame of one
/// chunk is cut into `rows / ROW_GROUP_ROWS` equal groups).
const ROW_GROUP_ROWS: usize = 512 * 512;

/// `df` as a Parquet file on `w`, as polars' `ParquetWriter` writes it (one thread, row groups as
/// [`ROW_GROUP_ROWS`] cuts them, [`COMPRESSION`], no [`statistics`]), but the float columns
/// plain-encoded at once: polars tries a dictionary for every primitive column, and for floats first estimates
/// their distinct values (a HyperLogLog over every value, 8 % of an ingest's CPU on the thesis
/// campaign), to find what noisy samples always give: nearly all distinct, so plain after all.
fn write_frame<W: std::io::Write>(w: W, df: &mut DataFrame) -> PolarsResult<()> {
    use polars_parquet::write::{
        CompressionOptions, Encoding, FileWriter, Version, WriteOptions, get_dtype_encoding, row_group_iter,
        to_parquet_schema,
    };
    let schema = df.schema().to_arrow(CompatLevel::newest());
    let parquet_schema = to_parquet_schema(&schema)?;
    let encodings: Vec<Vec<Encoding>> = schema
        .iter_values()
        .map(|field| match field.dtype {
            ArrowDataType::Float64 | ArrowDataType::Float32 => vec![Encoding::Plain],
            ref other => get_dtype_encoding(other),
        })
        .collect();
    let options = WriteOptions {
        statistics: statistics(),
        version: Version::V1,
        compression: match COMPRESSION {
            ParquetCompression::Lz4Raw => CompressionOptions::Lz4Raw,
            _ => unreachable!("the store's codec is LZ4"),
        },
        data_page_size: None,
    };
    let mut writer = FileWriter::try_new(w, schema, options)?;
    for batch in polars::frame::chunk_df_for_writing(df, ROW_GROUP_ROWS)?.iter_chunks(CompatLevel::newest(), false) {
        let rows = batch.len();
        if rows > 0 {
            let columns = row_group_iter(batch, encodings.clone().into(), parquet_schema.fields().to_vec(), options);
            writer.write(rows as u64, columns)?;
        }
    }
    writer.end(None)?;
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A take's frame of `n` rows: noisy floats (nearly all distinct), with the values a writer
    /// could garble (NaN, signed zero, infinities, a subnormal) among them.
    fn noisy_frame(n: usize) -> DataFrame {
        let mut rng = crate::model::measurement::NoiseRng::new(7);
        let mut force: Vec<f64> = (0..n).map(|_| 100.0 * rng.normal()).collect();
        force[..5].copy_from_slice(&[f64::NAN, -0.0, f64::INFINITY, f64::NEG_INFINITY, 5e-324]);
        let t: Vec<f64> = (0..n).map(|i| i as f64 / 2048.0).collect();
        let x: Vec<f64> = t.iter().map(|t| 3e-3 * (t * 0.6).sin()).collect();
        mts_frame("CF-sin3-0.1", &t, &x, &force, None).unwrap()
    }

    fn bits(df: &DataFrame, name: &str) -> Vec<u64> {
        f64_column(df, name, Path::new("test")).unwrap().iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn a_take_is_written_as_polars_writes_it_in_row_groups_and_read_back_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        // Rows for two and a half row groups: two groups.
        let mut df = noisy_frame(5 * ROW_GROUP_ROWS / 2);
        let ours = dir.path().join("ours.parquet");
        write_parquet_atomic(&ours, &mut df).unwrap();
        let theirs = dir.path().join("theirs.parquet");
        ParquetWriter::new(File::create(&theirs).unwrap())
            .with_compression(COMPRESSION)
            .with_statistics(statistics())
            .set_parallel(false)
            .finish(&mut df)
            .unwrap();
        // Noisy floats are plain-encoded by polars as well, after its estimate: the same bytes.
        let (ours_bytes, theirs_bytes) = (std::fs::read(&ours).unwrap(), std::fs::read(&theirs).unwrap());
        assert!(ours_bytes == theirs_bytes, "{} bytes against polars' {}", ours_bytes.len(), theirs_bytes.len());
        let mut file = File::open(&ours).unwrap();
        assert_eq!(polars_parquet::read::read_metadata(&mut file).unwrap().row_groups.len(), 2);
        let back = read_parquet(&ours).unwrap();
        assert_eq!(back.height(), df.height());
        for name in ["t_s", "displacement_m", "force_n"] {
            assert_eq!(bits(&back, name), bits(&df, name), "{name}");
        }
        let ids = back.column("take_id").unwrap().cast(&DataType::String).unwrap();
        assert_eq!(ids.str().unwrap().get(back.height() - 1), Some("CF-sin3-0.1"));
    }

    #[test]
    fn floats_with_few_values_are_plain_encoded_and_read_back_as_they_were() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..5000).map(|i| (i % 3) as f64).collect();
        let mut df = encoder_frame("Enco-sin10-0.2", &t, &vec![0.25; t.len()]).unwrap();
        let path = dir.path().join("few.parquet");
        write_parquet_atomic(&path, &mut df).unwrap();
        // polars would have chosen a dictionary for these columns: another file, the same data.
        let theirs = dir.path().join("theirs.parquet");
        ParquetWriter::new(File::create(&theirs).unwrap()).with_compression(COMPRESSION).finish(&mut df).unwrap();
        assert_ne!(std::fs::read(&path).unwrap(), std::fs::read(&theirs).unwrap());
        let back = read_parquet(&path).unwrap();
        assert_eq!(bits(&back, "t_s"), bits(&df, "t_s"));
        assert_eq!(bits(&back, "theta_rad"), bits(&df, "theta_rad"));
    }
}
