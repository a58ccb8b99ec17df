//! Take series as Parquet files (float64 columns byte-stream-split and the take id, LZ4), written
//! atomically: a temporary name in the same folder, then a rename, so a reader never sees half a file.

use polars::prelude::*;
use polars_arrow::array::{Array, ArrayRef, PrimitiveArray};
use polars_parquet::write::Page;
use std::fs::File;
use std::path::Path;

use super::StoreError;

/// Codec of the store's Parquet files: LZ4 (the raw block format of the Parquet standard, which
/// pyarrow, DuckDB and polars read). Noisy float64 samples compress little with any codec, plain
/// (their byte streams split, LZ4 gives 0.30 of the text on the same take: [`split_pages`]). On a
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
/// [`ROW_GROUP_ROWS`] cuts them, [`COMPRESSION`], no [`statistics`]), but the float64 columns
/// byte-stream-split ([`split_pages`]) instead of polars' dictionary attempt and plain encoding.
fn write_frame<W: std::io::Write>(w: W, df: &mut DataFrame) -> PolarsResult<()> {
    use polars_parquet::write::{CompressionOptions, FileWriter, Version, WriteOptions, to_parquet_schema};
    let schema = df.schema().to_arrow(CompatLevel::newest());
    let parquet_schema = to_parquet_schema(&schema)?;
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
            writer.write(rows as u64, row_group_columns(batch, parquet_schema.fields().to_vec(), options))?;
        }
    }
    writer.end(None)?;
    Ok(())
}

/// The compressed pages of a row group's columns: the float64 columns' from [`split_pages`], the
/// others' as polars encodes them (`get_dtype_encoding`).
fn row_group_columns(
    batch: polars_arrow::record_batch::RecordBatchT<ArrayRef>,
    fields: Vec<polars_parquet::write::ParquetType>,
    options: polars_parquet::write::WriteOptions,
) -> polars_parquet::write::RowGroupIterColumns<'static, PolarsError> {
    use polars_parquet::parquet::error::ParquetError;
    use polars_parquet::write::{
        Compressor, DynIter, DynStreamingIterator, FallibleStreamingIterator, ParquetType, array_to_columns,
        get_dtype_encoding,
    };
    let columns = batch.into_arrays().into_iter().zip(fields).flat_map(move |(array, type_)| {
        let floats = array.as_any().downcast_ref::<PrimitiveArray<f64>>();
        let encoded: PolarsResult<Vec<DynIter<'static, PolarsResult<Page>>>> = match (floats, &type_) {
            (Some(values), ParquetType::PrimitiveType(leaf)) => split_pages(values, leaf, options).map(|p| vec![p]),
            _ => array_to_columns(array.as_ref(), type_, options, &get_dtype_encoding(array.dtype())),
        };
        let encoded = match encoded {
            Ok(columns) => columns,
            Err(e) => return vec![Err(e)],
        };
        encoded
            .into_iter()
            .map(|pages| {
                let pages = DynIter::new(pages.map(|page| page.map_err(|e| ParquetError::OutOfSpec(e.to_string()))));
                let compressed =
                    Compressor::new(pages, options.compression, vec![]).map_err(polars_error::to_compute_err);
                Ok(DynStreamingIterator::new(compressed))
            })
            .collect()
    });
    DynIter::new(columns)
}

/// Values in a data page of a float64 column, at most: polars' own page of 1 MiB (its
/// `row_slice_ranges` for eight bytes a value plus one).
const PAGE_VALUES: usize = (1 << 20) / 9;

/// A float64 column's data pages, its values byte-stream-split (`BYTE_STREAM_SPLIT` of the
/// Parquet standard, which polars, pyarrow and DuckDB read): all the values' first bytes, then
/// all their second bytes, and so on. Samples of one signal share their sign, exponent and
/// leading mantissa bits, so LZ4 finds runs in the high bytes' streams where the plain values'
/// eight bytes, noisy in their low mantissa, gave it almost none (thesis take CF-sin10-0.05: a
/// force column 0.99 of its bytes plain, 0.76 split, compressed at 8.6 GB/s against 1.8).
fn split_pages(
    values: &PrimitiveArray<f64>,
    leaf: &polars_parquet::parquet::schema::types::PrimitiveType,
    options: polars_parquet::write::WriteOptions,
) -> PolarsResult<polars_parquet::write::DynIter<'static, PolarsResult<Page>>> {
    use polars_parquet::parquet::CowBuffer;
    use polars_parquet::parquet::page::{DataPage, DataPageHeader, DataPageHeaderV1};
    use polars_parquet::parquet::schema::Repetition;
    use polars_parquet::write::{Descriptor, DynIter, Encoding, write_def_levels};
    let optional = leaf.field_info.repetition == Repetition::Optional;
    if !optional && values.null_count() > 0 {
        polars_bail!(InvalidOperation: "a missing value in the required column `{}`", leaf.field_info.name);
    }
    let (values, leaf) = (values.clone(), leaf.clone());
    let len = values.len();
    let pages = (0..len).step_by(PAGE_VALUES).map(move |offset| {
        let page = values.clone().sliced(offset, PAGE_VALUES.min(len - offset));
        let mut buffer = Vec::new();
        write_def_levels(&mut buffer, optional, page.validity(), page.len(), options.version)?;
        // The levels say which rows are null; the values are those of the others.
        let with_nulls: Vec<f64>;
        let present: &[f64] = match page.validity().filter(|v| v.unset_bits() > 0) {
            Some(_) => {
                with_nulls = page.non_null_values_iter().collect();
                &with_nulls
            }
            None => page.values().as_slice(),
        };
        byte_stream_split(present, &mut buffer);
        let header = DataPageHeader::V1(DataPageHeaderV1 {
            num_values: page.len() as i32,
            encoding: Encoding::ByteStreamSplit.into(),
            definition_level_encoding: Encoding::Rle.into(),
            repetition_level_encoding: Encoding::Rle.into(),
            statistics: None,
        });
        let descriptor = Descriptor { primitive_type: leaf.clone(), max_def_level: 0, max_rep_level: 0 };
        Ok(Page::Data(DataPage::new(header, CowBuffer::Owned(buffer), descriptor, page.len())))
    });
    Ok(DynIter::new(pages))
}

/// Append `values` byte-stream-split to `out`: byte `k` of value `i` at `k * values.len() + i`.
fn byte_stream_split(values: &[f64], out: &mut Vec<u8>) {
    let n = values.len();
    let start = out.len();
    out.resize(start + 8 * n, 0);
    let streams = &mut out[start..];
    let blocks = values.chunks_exact(8);
    let tail = blocks.remainder();
    // Eight values at a time: their bytes as a matrix, transposed, give eight bytes of each stream.
    for (b, block) in blocks.enumerate() {
        let rows: [u64; 8] = std::array::from_fn(|r| block[r].to_bits());
        for (k, word) in transpose_bytes(rows).into_iter().enumerate() {
            streams[k * n + 8 * b..][..8].copy_from_slice(&word.to_le_bytes());
        }
    }
    for (i, v) in tail.iter().enumerate() {
        for (k, byte) in v.to_le_bytes().into_iter().enumerate() {
            streams[k * n + n - tail.len() + i] = byte;
        }
    }
}

/// Append the `n` values of the byte-stream-split `streams` (eight bytes a value) to `out`: the
/// inverse of [`byte_stream_split`].
fn byte_stream_join(streams: &[u8], out: &mut Vec<f64>) {
    let n = streams.len() / 8;
    out.reserve(n);
    let full = n - n % 8;
    for i in (0..full).step_by(8) {
        let words: [u64; 8] =
            std::array::from_fn(|k| u64::from_le_bytes(streams[k * n + i..][..8].try_into().expect("eight bytes")));
        out.extend(transpose_bytes(words).map(f64::from_bits));
    }
    out.extend((full..n).map(|i| f64::from_bits(u64::from_le_bytes(std::array::from_fn(|k| streams[k * n + i])))));
}

/// The 8 x 8 byte matrix whose row `r` is word `r` (byte `c` its `c`-th least significant),
/// transposed: byte `c` of word `r` becomes byte `r` of word `c`. Its own inverse. Three rounds
/// of swaps: the off-diagonal 4 x 4 blocks, then 2 x 2 blocks within them, then single bytes.
fn transpose_bytes(mut w: [u64; 8]) -> [u64; 8] {
    for (half, mask, pairs) in [
        (32, 0x0000_0000_FFFF_FFFF_u64, [(0, 4), (1, 5), (2, 6), (3, 7)]),
        (16, 0x0000_FFFF_0000_FFFF, [(0, 2), (1, 3), (4, 6), (5, 7)]),
        (8, 0x00FF_00FF_00FF_00FF, [(0, 1), (2, 3), (4, 5), (6, 7)]),
    ] {
        for (a, b) in pairs {
            let t = ((w[a] >> half) ^ w[b]) & mask;
            w[a] ^= t << half;
            w[b] ^= t;
        }
    }
    w
}

/// The float64 columns `wanted` of the Parquet file `path`, `None` for those it lacks. Files whose
/// columns are plain or byte-stream-split without nulls (the store's, [`write_frame`]) are decoded
/// here: polars reads byte-stream-split values a byte at a time (a campaign fit's CPU +10 % with
/// the store's files read by polars). Any other file is read by polars.
pub fn read_f64_columns(path: &Path, wanted: &[&str]) -> Result<Vec<Option<Vec<f64>>>, StoreError> {
    let bytes = std::fs::read(path).map_err(|e| StoreError::io(path, e))?;
    let direct = decode_f64_columns(polars_buffer::Buffer::from(bytes), wanted)
        .map_err(|e| StoreError::format(path, e.to_string()))?;
    if let Some(columns) = direct {
        return Ok(columns);
    }
    let df = read_parquet_columns(path, wanted)?;
    wanted.iter().map(|name| df.column(name).is_ok().then(|| f64_column(&df, name, path)).transpose()).collect()
}

/// [`read_f64_columns`] of a file in memory, or `None` where a column is not in a form decoded
/// here (another type, nested, nulls, a dictionary or an encoding other than plain and split).
fn decode_f64_columns(
    file: polars_buffer::Buffer<u8>,
    wanted: &[&str],
) -> polars_parquet::parquet::error::ParquetResult<Option<Vec<Option<Vec<f64>>>>> {
    use polars_parquet::parquet::page::split_buffer;
    use polars_parquet::parquet::read::{BasicDecompressor, get_page_iterator, read_metadata};
    use polars_parquet::parquet::schema::types::PhysicalType;
    use polars_parquet::write::Encoding;
    let metadata = read_metadata(&mut std::io::Cursor::new(file.clone()))?;
    let leaves = metadata.schema().columns();
    let mut columns = Vec::with_capacity(wanted.len());
    for name in wanted {
        let Some(leaf) = leaves.iter().position(|c| c.path_in_schema.len() == 1 && c.path_in_schema[0] == *name) else {
            columns.push(None);
            continue;
        };
        let descriptor = &leaves[leaf].descriptor;
        if descriptor.primitive_type.physical_type != PhysicalType::Double
            || descriptor.max_rep_level != 0
            || descriptor.max_def_level > 1
        {
            return Ok(None);
        }
        let mut values = Vec::with_capacity(metadata.num_rows);
        for group in &metadata.row_groups {
            let chunk = &group.parquet_columns()[leaf];
            let pages = get_page_iterator(chunk, std::io::Cursor::new(file.clone()), Vec::new(), usize::MAX)?;
            let mut decompressor = BasicDecompressor::new(pages, Vec::new());
            if decompressor.read_dict_page()?.is_some() {
                return Ok(None);
            }
            while let Some(item) = decompressor.next() {
                let page = item?.decompress(&mut decompressor)?;
                let encoded = split_buffer(&page)?.values;
                // Fewer values than rows: nulls, which only polars' reader places.
                if encoded.len() != 8 * page.num_values() {
                    return Ok(None);
                }
                match page.encoding() {
                    Encoding::Plain => values.extend(
                        encoded.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("eight bytes"))),
                    ),
                    Encoding::ByteStreamSplit => byte_stream_join(encoded, &mut values),
                    _ => return Ok(None),
                }
                decompressor.reuse_page_buffer(page);
            }
        }
        if values.len() != metadata.num_rows {
            return Ok(None);
        }
        columns.push(Some(values));
    }
    Ok(Some(columns))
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

    /// The encodings of column `name`'s chunks in the file `path`.
    fn encodings(path: &Path, name: &str) -> Vec<polars_parquet::write::Encoding> {
        let metadata = polars_parquet::read::read_metadata(&mut File::open(path).unwrap()).unwrap();
        let leaf = metadata.schema().columns().iter().position(|c| c.path_in_schema[0] == name).unwrap();
        let mut found = Vec::new();
        for group in &metadata.row_groups {
            let pages = polars_parquet::parquet::read::get_page_iterator(
                &group.parquet_columns()[leaf],
                std::io::Cursor::new(polars_buffer::Buffer::from(std::fs::read(path).unwrap())),
                Vec::new(),
                usize::MAX,
            )
            .unwrap();
            let mut decompressor = polars_parquet::parquet::read::BasicDecompressor::new(pages, Vec::new());
            while let Some(item) = decompressor.next() {
                found.push(item.unwrap().decompress(&mut decompressor).unwrap().encoding());
            }
        }
        found
    }

    #[test]
    fn the_bytes_of_eight_words_are_transposed() {
        let mut rng = crate::model::measurement::NoiseRng::new(3);
        let words: [u64; 8] =
            std::array::from_fn(|_| (rng.normal() * 1e18) as i64 as u64 ^ (rng.normal() * 1e9) as i64 as u64);
        let t = transpose_bytes(words);
        for (r, word) in words.iter().enumerate() {
            for (c, column) in t.iter().enumerate() {
                assert_eq!((column >> (8 * r)) as u8, (word >> (8 * c)) as u8, "byte {c} of word {r}");
            }
        }
        assert_eq!(transpose_bytes(t), words);
    }

    #[test]
    fn split_streams_hold_each_values_kth_byte_and_join_back() {
        let mut rng = crate::model::measurement::NoiseRng::new(5);
        for n in [0, 1, 7, 8, 9, 16, 23, 100] {
            let values: Vec<f64> = (0..n).map(|_| rng.normal() * 1e3).collect();
            let mut streams = vec![0xAA];
            byte_stream_split(&values, &mut streams);
            // What was in the buffer stays; byte k of value i at 1 + k n + i (the standard's layout).
            assert_eq!(streams.len(), 1 + 8 * n);
            assert_eq!(streams[0], 0xAA);
            for (i, v) in values.iter().enumerate() {
                for (k, byte) in v.to_le_bytes().into_iter().enumerate() {
                    assert_eq!(streams[1 + k * n + i], byte, "n {n}, value {i}, byte {k}");
                }
            }
            let mut back = vec![-1.0];
            byte_stream_join(&streams[1..], &mut back);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&back[1..]), bits(&values), "n {n}");
        }
    }

    #[test]
    fn a_take_is_written_byte_stream_split_and_polars_reads_it_back_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        // Rows for two and a half row groups (two groups), and more than a page in each.
        let mut df = noisy_frame(5 * ROW_GROUP_ROWS / 2);
        let ours = dir.path().join("ours.parquet");
        write_parquet_atomic(&ours, &mut df).unwrap();
        let mut file = File::open(&ours).unwrap();
        assert_eq!(polars_parquet::read::read_metadata(&mut file).unwrap().row_groups.len(), 2);
        let split = encodings(&ours, "force_n");
        assert!(
            split.len() > 2 && split.iter().all(|e| *e == polars_parquet::write::Encoding::ByteStreamSplit),
            "{split:?}"
        );
        // polars' own reader (its decoder, not this module's) gets every bit back.
        let back = read_parquet(&ours).unwrap();
        assert_eq!(back.height(), df.height());
        for name in ["t_s", "displacement_m", "force_n"] {
            assert_eq!(bits(&back, name), bits(&df, name), "{name}");
        }
        let ids = back.column("take_id").unwrap().cast(&DataType::String).unwrap();
        assert_eq!(ids.str().unwrap().get(back.height() - 1), Some("CF-sin3-0.1"));
        // This module's reader as well, and a column the file lacks is `None`.
        let columns = read_f64_columns(&ours, &["force_n", "command_m", "t_s"]).unwrap();
        assert_eq!(columns[0].as_ref().unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>(), bits(&df, "force_n"));
        assert!(columns[1].is_none());
        assert_eq!(columns[2].as_ref().unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>(), bits(&df, "t_s"));
        // Smaller than polars' plain file of the same frame: the high bytes' streams compress.
        let theirs = dir.path().join("theirs.parquet");
        ParquetWriter::new(File::create(&theirs).unwrap())
            .with_compression(COMPRESSION)
            .with_statistics(statistics())
            .set_parallel(false)
            .finish(&mut df)
            .unwrap();
        let (ours_len, theirs_len) =
            (std::fs::metadata(&ours).unwrap().len(), std::fs::metadata(&theirs).unwrap().len());
        assert!((ours_len as f64) < 0.9 * theirs_len as f64, "{ours_len} bytes against polars' {theirs_len}");
    }

    #[test]
    fn files_polars_wrote_are_read_whatever_their_encoding_and_nulls() {
        let dir = tempfile::tempdir().unwrap();
        // Few distinct values and noisy ones: polars writes both plain (it casts floats to no
        // dictionary).
        let t: Vec<f64> = (0..5000).map(|i| (i % 3) as f64).collect();
        let theta: Vec<f64> = noisy_frame(5000).column("force_n").unwrap().f64().unwrap().into_no_null_iter().collect();
        let mut df = encoder_frame("Enco-sin10-0.2", &t, &theta).unwrap();
        let path = dir.path().join("polars.parquet");
        ParquetWriter::new(File::create(&path).unwrap()).with_compression(COMPRESSION).finish(&mut df).unwrap();
        assert_eq!(encodings(&path, "t_s"), vec![polars_parquet::write::Encoding::Plain]);
        assert_eq!(encodings(&path, "theta_rad"), vec![polars_parquet::write::Encoding::Plain]);
        let columns = read_f64_columns(&path, &["t_s", "theta_rad"]).unwrap();
        let bits = |v: &Option<Vec<f64>>| v.as_ref().unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&columns[0]), t.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        assert_eq!(bits(&columns[1]), theta.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        // A null reads as NaN, where this module's writer and polars' both wrote it.
        let mut df = df!("theta_rad" => [Some(1.5), None, Some(-2.0)]).unwrap();
        for (name, write) in [("ours", true), ("theirs", false)] {
            let path = dir.path().join(format!("{name}-nulls.parquet"));
            if write {
                write_parquet_atomic(&path, &mut df).unwrap();
            } else {
                ParquetWriter::new(File::create(&path).unwrap()).finish(&mut df).unwrap();
            }
            let back = read_f64_columns(&path, &["theta_rad"]).unwrap().remove(0).unwrap();
            assert_eq!(back.len(), 3, "{name}");
            assert_eq!((back[0], back[2]), (1.5, -2.0), "{name}");
            assert!(back[1].is_nan(), "{name}");
        }
        // A column of integers is no float64 column, whoever reads it.
        let mut df = df!("t_s" => [1i64, 2, 3]).unwrap();
        let path = dir.path().join("integers.parquet");
        write_parquet_atomic(&path, &mut df).unwrap();
        let message = read_f64_columns(&path, &["t_s"]).unwrap_err().to_string();
        assert!(message.contains("integers.parquet") && message.contains("`t_s` is not float64"), "{message}");
    }
}
