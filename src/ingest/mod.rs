//! `benchproc ingest` and `benchproc inspect`: find every run file under a folder, parse it,
//! pair MTS files with encoder logs by run name, and write SI series plus a catalog to the store.

pub mod formats;

use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::cli::{GlobalOpts, Outcome};
use crate::rig::RigConfig;
use crate::runname::{self, RunName};
use crate::store::{self, CatalogEntry, ChannelInfo, FileKind, FileStatus, Store, StoreError, parquet_io};
use formats::{ParsedFile, Role};

/// Parse every run file under DIR into the store (incremental: unchanged files are skipped).
///
/// Files are found recursively; hidden files and files whose extension is not one of
/// txt, dat, lvm, csv, tsv, asc (or none) are ignored. Which file is the MTS export and which the
/// encoder log is decided by content. Raw files are only read, never modified.
///
/// Example: `benchproc ingest data/ --store store/`
#[derive(Debug, clap::Args)]
pub struct IngestArgs {
    /// Folder with the raw MTS exports and encoder logs (searched recursively; never modified).
    pub dir: PathBuf,
    /// Store to write [default: ./store].
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Rig configuration (TOML): constants and channel-role overrides.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Show what files hold: layout, encoding, channels with roles and units, rows, rate, warnings.
///
/// Several files are shown in turn; one that cannot be read is named on stderr with its line and
/// reason, the others go on (exit status 1). With `--json`, one file gives an object, several an
/// array (a file that cannot be read: its `path` and `error`).
///
/// Example: `benchproc inspect data/CF-sin3-0.05.txt --json`, `benchproc inspect data/CF/*.txt`
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// The files to read.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Rig configuration (TOML): channel-role overrides.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Validated options of an ingest run.
#[derive(Debug, Clone)]
pub struct IngestConfig {
    pub dir: PathBuf,
    pub store: PathBuf,
    pub rig: RigConfig,
    pub quiet: bool,
}

impl IngestConfig {
    pub fn from_args(a: &IngestArgs, g: GlobalOpts) -> anyhow::Result<IngestConfig> {
        if !a.dir.is_dir() {
            anyhow::bail!("{} is not a folder", a.dir.display());
        }
        let rig = crate::rig::RigConfig::load_or_default(a.rig.as_deref())?;
        Ok(IngestConfig {
            dir: a.dir.clone(),
            store: a.store.clone().unwrap_or_else(|| PathBuf::from(store::DEFAULT_STORE)),
            rig,
            quiet: g.quiet,
        })
    }
}

/// What an ingest run did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct IngestSummary {
    /// Input files seen (candidates under the folder).
    pub files: usize,
    pub new: usize,
    pub changed: usize,
    pub unchanged: usize,
    /// Files rejected in this state of the folder (also when unchanged since an earlier run).
    pub rejected: usize,
    /// Files with warnings.
    pub warnings: usize,
    /// Catalog entries dropped because their file is gone.
    pub removed: usize,
    /// Takes in the store after the run.
    pub takes: usize,
    /// Takes with an encoder log.
    pub takes_with_encoder: usize,
}

impl std::fmt::Display for IngestSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} new, {} changed, {} unchanged, {} rejected",
            self.new, self.changed, self.unchanged, self.rejected
        )?;
        if self.removed > 0 {
            write!(f, ", {} removed", self.removed)?;
        }
        write!(f, " ({} takes in the store, {} with encoder logs", self.takes, self.takes_with_encoder)?;
        if self.warnings > 0 {
            write!(f, "; {} files with warnings", self.warnings)?;
        }
        write!(f, ")")
    }
}

/// Errors that stop an ingest run as a whole (a bad input file never does).
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot list {path}: {source}")]
    Walk { path: String, source: std::io::Error },
}

/// Extensions of candidate input files (lower case; "" = no extension).
const EXTENSIONS: [&str; 7] = ["txt", "dat", "lvm", "csv", "tsv", "asc", ""];

/// Every candidate input file under `dir`, sorted, as (path shown to the user, path on disk).
pub fn find_input_files(dir: &Path) -> Result<Vec<(String, PathBuf)>, IngestError> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), IngestError> {
        let rd =
            std::fs::read_dir(dir).map_err(|e| IngestError::Walk { path: dir.display().to_string(), source: e })?;
        for entry in rd {
            let entry = entry.map_err(|e| IngestError::Walk { path: dir.display().to_string(), source: e })?;
            let name = entry.file_name();
            if name.to_string_lossy().starts_with('.') {
                continue;
            }
            let path = entry.path();
            let ft =
                entry.file_type().map_err(|e| IngestError::Walk { path: path.display().to_string(), source: e })?;
            if ft.is_dir() {
                walk(&path, out)?;
            } else if ft.is_file() || (ft.is_symlink() && path.is_file()) {
                let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
                if EXTENSIONS.contains(&ext.as_str()) {
                    out.push(path);
                }
            }
        }
        Ok(())
    }
    let mut paths = Vec::new();
    walk(dir, &mut paths)?;
    paths.sort();
    Ok(paths.into_iter().map(|p| (p.display().to_string().replace('\\', "/"), p)).collect())
}

/// One file's fate in this run, before takes are assigned.
enum Fresh {
    /// Same bytes as in the catalog and its series still there.
    Unchanged(CatalogEntry),
    /// Parsed now; `staging` holds its series until take ids are settled.
    Parsed { entry: CatalogEntry, staging: Option<String>, was_known: bool },
}

/// Ingest every file under `cfg.dir` into the store at `cfg.store`.
pub fn ingest(cfg: &IngestConfig) -> Result<(IngestSummary, Vec<CatalogEntry>), IngestError> {
    let store = Store::create(&cfg.store)?;
    let old: HashMap<String, CatalogEntry> = store.catalog()?.into_iter().map(|e| (e.path.clone(), e)).collect();
    let files = find_input_files(&cfg.dir)?;
    let pb = crate::progress::bar(files.len() as u64, "ingest", cfg.quiet);
    let staging_dir = ".staging";

    let fresh: Vec<Fresh> = files
        .par_iter()
        .map(|(shown, path)| {
            let f = ingest_one(&store, &old, shown, path, &cfg.rig, staging_dir);
            pb.inc(1);
            f
        })
        .collect();
    pb.finish_and_clear();

    let mut summary = IngestSummary { files: files.len(), ..Default::default() };
    let mut entries: Vec<CatalogEntry> = Vec::with_capacity(fresh.len());
    let mut staged: HashMap<String, String> = HashMap::new();
    for f in fresh {
        match f {
            Fresh::Unchanged(e) => {
                summary.unchanged += 1;
                entries.push(e);
            }
            Fresh::Parsed { entry, staging, was_known } => {
                if was_known {
                    summary.changed += 1;
                } else {
                    summary.new += 1;
                }
                if let Some(s) = staging {
                    staged.insert(entry.path.clone(), s);
                }
                entries.push(entry);
            }
        }
    }

    settle_takes(&mut entries);

    // Move staged series into place (or drop them for files rejected as duplicates).
    for e in &mut entries {
        if let Some(s) = staged.remove(&e.path) {
            let from = store.path(&s);
            if e.status == FileStatus::Rejected {
                let _ = std::fs::remove_file(&from);
                e.series_path = None;
            } else if let Some(dst) = &e.series_path {
                let to = store.path(dst);
                if let Some(dir) = to.parent() {
                    std::fs::create_dir_all(dir).map_err(|err| StoreError::io(dir, err))?;
                }
                std::fs::rename(&from, &to).map_err(|err| StoreError::io(&to, err))?;
            }
        }
    }

    // Entries whose file is gone: drop them and the series no current entry uses.
    let present: std::collections::HashSet<&str> = entries.iter().map(|e| e.path.as_str()).collect();
    let in_use: std::collections::HashSet<&str> = entries.iter().filter_map(|e| e.series_path.as_deref()).collect();
    for (path, e) in &old {
        if !present.contains(path.as_str()) && old_is_under(path, &cfg.dir) {
            summary.removed += 1;
            if let Some(sp) = e.series_path.as_deref().filter(|sp| !in_use.contains(sp)) {
                let _ = std::fs::remove_file(store.path(sp));
            }
        }
    }
    // Entries of other folders ingested into the same store are kept.
    let mut kept_other: Vec<CatalogEntry> =
        old.into_values().filter(|e| !present.contains(e.path.as_str()) && !old_is_under(&e.path, &cfg.dir)).collect();
    entries.append(&mut kept_other);
    entries.sort_by(|a, b| a.path.cmp(&b.path));
    let _ = std::fs::remove_dir_all(store.path(staging_dir));

    store.write_catalog(&entries)?;
    let takes = store::takes_from_catalog(&entries);
    summary.takes = takes.len();
    summary.takes_with_encoder = takes.iter().filter(|t| t.encoder_path.is_some()).count();
    summary.rejected = entries.iter().filter(|e| e.status == FileStatus::Rejected).count();
    summary.warnings = entries.iter().filter(|e| e.status == FileStatus::Warning).count();
    Ok((summary, entries))
}

/// Whether a catalog path belongs to the folder being ingested.
fn old_is_under(path: &str, dir: &Path) -> bool {
    let d = dir.display().to_string().replace('\\', "/");
    let d = d.trim_end_matches('/');
    path.starts_with(&format!("{d}/"))
}

fn ingest_one(
    store: &Store,
    old: &HashMap<String, CatalogEntry>,
    shown: &str,
    path: &Path,
    rig: &RigConfig,
    staging_dir: &str,
) -> Fresh {
    let prev = old.get(shown);
    let meta = std::fs::metadata(path).ok();
    let mtime_ns = meta
        .as_ref()
        .and_then(|m| m.modified().ok())
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos());
    let series_ok = |p: &CatalogEntry| p.series_path.as_ref().is_none_or(|s| store.path(s).is_file());
    // Fast path: same size and modification time as when hashed, series still in place.
    if let (Some(p), Some(m)) = (prev, meta.as_ref())
        && p.mtime_ns.is_some()
        && p.mtime_ns == mtime_ns
        && p.size_bytes == m.len()
        && series_ok(p)
        && p.duplicate_of.is_none()
    {
        return Fresh::Unchanged(p.clone());
    }
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) => {
            let entry =
                CatalogEntry::rejected(shown.to_string(), 0, String::new(), format!("{shown}: cannot read file: {e}"));
            return Fresh::Parsed { entry, staging: None, was_known: prev.is_some() };
        }
    };
    let hash = blake3::hash(&bytes).to_hex().to_string();
    if let Some(p) = prev
        && p.hash == hash
        && series_ok(p)
        && p.duplicate_of.is_none()
    {
        let mut same = p.clone();
        same.mtime_ns = mtime_ns;
        return Fresh::Unchanged(same);
    }
    let was_known = prev.is_some();
    let size = bytes.len() as u64;
    let fresh = |mut entry: CatalogEntry, staging: Option<String>| {
        entry.mtime_ns = mtime_ns;
        Fresh::Parsed { entry, staging, was_known }
    };

    let name = match runname::parse_path(path) {
        Ok(n) => n,
        Err(e) => {
            let entry = CatalogEntry::rejected(shown.to_string(), size, hash, e.to_string());
            return fresh(entry, None);
        }
    };
    let parsed = match formats::parse_bytes(path, &bytes, rig) {
        Ok(p) => p,
        Err(e) => {
            let mut entry = CatalogEntry::rejected(shown.to_string(), size, hash, e.to_string());
            fill_run(&mut entry, &name.run, name.take);
            return fresh(entry, None);
        }
    };
    drop(bytes);
    let mut entry = describe(shown, size, hash, &name, &parsed);
    if entry.status == FileStatus::Rejected {
        return fresh(entry, None);
    }
    let staging = format!("{staging_dir}/{}.parquet", blake3::hash(shown.as_bytes()).to_hex());
    let tid = entry.take_id.clone().unwrap_or_default();
    let written = match entry.kind {
        FileKind::Mts => {
            let get = |r: Role| parsed.channel(r).map(|c| c.values.as_slice());
            let command = parsed.channels.iter().find(|c| c.role == Role::Command && c.si_unit == "m");
            parquet_io::mts_frame(
                &tid,
                get(Role::Time).unwrap_or(&[]),
                get(Role::Displacement).unwrap_or(&[]),
                get(Role::Force).unwrap_or(&[]),
                command.map(|c| c.values.as_slice()),
            )
        }
        _ => parquet_io::encoder_frame(
            &tid,
            parsed.channel(Role::Time).map(|c| c.values.as_slice()).unwrap_or(&[]),
            parsed.channel(Role::EncoderAngle).map(|c| c.values.as_slice()).unwrap_or(&[]),
        ),
    };
    let result = written
        .map_err(|e| StoreError::format(&store.path(&staging), e.to_string()))
        .and_then(|mut df| parquet_io::write_parquet_atomic(&store.path(&staging), &mut df));
    match result {
        Ok(()) => fresh(entry, Some(staging)),
        Err(e) => {
            entry.status = FileStatus::Rejected;
            entry.message = format!("{shown}: could not be stored: {e}");
            entry.series_path = None;
            fresh(entry, None)
        }
    }
}

fn fill_run(entry: &mut CatalogEntry, run: &RunName, take: u32) {
    entry.run_id = Some(run.id());
    entry.config = Some(run.config.to_string());
    entry.wave = Some(run.wave.to_string());
    entry.amplitude_mm = Some(run.amplitude_mm);
    entry.frequency_hz = Some(run.frequency_hz);
    entry.take = Some(take);
    entry.take_id = Some(store::take_id(run, take));
}

/// The catalog entry of a parsed file: its kind from its channels, status from its warnings.
fn describe(shown: &str, size: u64, hash: String, name: &runname::ParsedName, p: &ParsedFile) -> CatalogEntry {
    let mut e = CatalogEntry::rejected(shown.to_string(), size, hash, String::new());
    fill_run(&mut e, &name.run, name.take);
    e.layout = Some(p.layout.as_str().to_string());
    e.encoding = Some(serde_plain(&p.encoding));
    e.decimal_separator = Some(p.decimal_separator.to_string());
    e.channels = p.channels.iter().map(ChannelInfo::from_channel).collect();
    e.rows = Some(p.rows as u64);
    e.blocks = Some(p.blocks as u64);
    e.sample_rate_hz = p.sample_rate_hz;
    e.t_start_s = p.t_start_s;
    e.t_end_s = p.t_end_s;

    let has = |r: Role| p.channel(r).is_some();
    let listing = || {
        p.channels
            .iter()
            .map(|c| format!("`{}` [{}] as {}", c.name, c.unit, serde_plain(&c.role)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut warnings: Vec<String> = name.warnings.iter().map(|w| format!("file name: {w}")).collect();
    warnings.extend(p.warnings.iter().cloned());
    if has(Role::Force) && has(Role::Displacement) {
        e.kind = FileKind::Mts;
        if !has(Role::Time) {
            e.message = format!("{shown}: MTS export without a time column (channels: {})", listing());
            return e;
        }
    } else if has(Role::EncoderAngle) {
        e.kind = FileKind::Encoder;
        if !has(Role::Time) {
            e.message = format!("{shown}: encoder log without a time column (channels: {})", listing());
            return e;
        }
    } else {
        e.message = format!(
            "{shown}: neither an MTS export (needs force and displacement channels) nor an encoder log (needs an angle channel); channels found: {}",
            listing()
        );
        return e;
    }
    if p.rows < 2 {
        e.message = format!("{shown}: only {} data rows; a take needs at least two", p.rows);
        return e;
    }
    let tid = e.take_id.clone().unwrap_or_default();
    e.series_path = Some(match e.kind {
        FileKind::Mts => store::series_rel_path(&name.run, &tid),
        _ => store::encoder_rel_path(&name.run, &tid),
    });
    e.status = if warnings.is_empty() { FileStatus::Ok } else { FileStatus::Warning };
    e.message = warnings.join("; ");
    e
}

/// Lower-case serde name of a unit enum value (`mts793`, `utf8_bom`, `displacement`).
fn serde_plain<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// Settle takes across all files: one MTS export and at most one encoder log per take;
/// later duplicates (by path) are rejected naming the file that holds the take; encoder
/// logs without an MTS export get a warning.
fn settle_takes(entries: &mut [CatalogEntry]) {
    let mut holder: BTreeMap<(String, bool), String> = BTreeMap::new();
    let mut order: Vec<usize> = (0..entries.len()).collect();
    order.sort_by(|&a, &b| entries[a].path.cmp(&entries[b].path));
    for &i in &order {
        let e = &mut entries[i];
        e.duplicate_of = None;
        if e.status == FileStatus::Rejected && e.series_path.is_none() {
            continue;
        }
        let Some(tid) = e.take_id.clone() else { continue };
        let key = (tid.clone(), e.kind == FileKind::Mts);
        if let Some(first) = holder.get(&key) {
            e.status = FileStatus::Rejected;
            e.duplicate_of = Some(first.clone());
            e.message = format!(
                "{}: same take `{tid}` as {first}; name repeats `{} (2)` or `{}_rep2` to keep both",
                e.path,
                e.run_id.clone().unwrap_or_default(),
                e.run_id.clone().unwrap_or_default()
            );
        } else {
            holder.insert(key, e.path.clone());
        }
    }
    for e in entries.iter_mut() {
        if e.kind == FileKind::Encoder && e.status != FileStatus::Rejected {
            let tid = e.take_id.clone().unwrap_or_default();
            if !holder.contains_key(&(tid.clone(), true)) {
                let note = format!("encoder log without an MTS export for take `{tid}`");
                if !e.message.contains(&note) {
                    e.message = if e.message.is_empty() { note } else { format!("{}; {note}", e.message) };
                }
                e.status = FileStatus::Warning;
            }
        }
    }
}

/// `benchproc ingest`.
pub fn run_cli(args: IngestArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let cfg = IngestConfig::from_args(&args, g)?;
    let (summary, entries) = ingest(&cfg)?;
    report_entries(&entries, g.quiet);
    warn_if_no_inputs(&summary, &cfg.dir);
    if g.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !g.quiet {
        println!("ingest: {summary}");
    }
    Ok(if summary.rejected > 0 { Outcome::SomeRejected } else { Outcome::Clean })
}

/// Name every rejected file (and, unless quiet, every warning) on stderr.
pub fn report_entries(entries: &[CatalogEntry], quiet: bool) {
    for e in entries {
        match e.status {
            FileStatus::Rejected => eprintln!("rejected: {}", with_path(&e.path, &e.message)),
            FileStatus::Warning if !quiet => eprintln!("warning: {}", with_path(&e.path, &e.message)),
            _ => {}
        }
    }
}

/// Say on stderr that `dir` held no input file (a mistyped folder reads as a campaign with nothing new).
pub fn warn_if_no_inputs(summary: &IngestSummary, dir: &Path) {
    if summary.files == 0 {
        let kinds: Vec<String> = EXTENSIONS.iter().filter(|e| !e.is_empty()).map(|e| format!(".{e}")).collect();
        eprintln!(
            "warning: {}: no input files here or below (looked for {} and files without an extension)",
            dir.display(),
            kinds.join(", ")
        );
    }
}

fn with_path(path: &str, message: &str) -> String {
    if message.starts_with(path) { message.to_string() } else { format!("{path}: {message}") }
}

/// `benchproc inspect`.
pub fn inspect_cli(args: InspectArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let rig = crate::rig::RigConfig::load_or_default(args.rig.as_deref())?;
    let mut outcome = Outcome::Clean;
    let mut json = Vec::with_capacity(args.files.len());
    for file in &args.files {
        let parsed = if file.is_dir() {
            let dir = file.display().to_string();
            let dir = dir.trim_end_matches('/');
            Err(anyhow::anyhow!(
                "{dir}: is a folder: inspect reads files (`benchproc inspect {dir}/*.txt`), `benchproc ingest {dir}` a folder"
            ))
        } else {
            formats::parse_file(file, &rig).map_err(anyhow::Error::from)
        };
        let parsed = match parsed {
            Ok(p) => p,
            Err(e) if args.files.len() > 1 => {
                eprintln!("benchproc: error: {e}");
                outcome = Outcome::SomeRejected;
                json.push(serde_json::json!({ "path": file.display().to_string(), "error": e.to_string() }));
                continue;
            }
            Err(e) => return Err(e),
        };
        if g.json {
            let mut v = serde_json::to_value(&parsed)?;
            if let Some(o) = v.as_object_mut() {
                o.insert("path".into(), file.display().to_string().into());
            }
            json.push(v);
        } else {
            print_inspected(file, &parsed);
        }
    }
    if g.json {
        let out = if json.len() == 1 { json.remove(0) } else { serde_json::Value::Array(json) };
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(outcome)
}

/// The text form of what `inspect` read from `file`.
fn print_inspected(file: &Path, parsed: &formats::ParsedFile) {
    println!("{}", file.display());
    println!(
        "  layout {}, encoding {}, decimal separator `{}`",
        parsed.layout.as_str(),
        serde_plain(&parsed.encoding),
        parsed.decimal_separator
    );
    println!("  {} rows in {} block(s)", parsed.rows, parsed.blocks);
    if let (Some(a), Some(b)) = (parsed.t_start_s, parsed.t_end_s) {
        println!("  time {a} s .. {b} s");
    }
    if let Some(r) = parsed.sample_rate_hz {
        println!("  sample rate {r:.6} Hz (measured)");
    }
    for c in &parsed.channels {
        println!("  channel `{}` [{}] -> {} in {} (x {})", c.name, c.unit, serde_plain(&c.role), c.si_unit, c.si_scale);
    }
    for w in &parsed.warnings {
        println!("  warning: {w}");
    }
    for n in &parsed.notes {
        println!("  note: {n}");
    }
}
