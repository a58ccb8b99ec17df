//! The `report` command: SVG figures like thesis Figures 4.10-4.16 and an HTML index with
//! parameter tables (HTML, CSV, Markdown), drawn take by take from a store or a `ReportInput`.

pub mod figures;
pub mod html;
pub mod input;
pub mod load;
pub mod manifest;
pub mod matrix;
pub mod plot;
pub mod signal;
pub mod xml;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::cli::{GlobalOpts, Outcome};
use crate::runname::{Config, Wave};
use crate::store::TakeRecord;
use figures::TakeData;
use html::FigureRef;
pub use input::{
    BOmegaBin, Campaign, CatalogRow, EncoderAlignment, FileStatus, FitCsvError, FitRow, FitStatus, ReportInput,
    TakeInput, TakeSource, read_fit_csv,
};
pub use manifest::MANIFEST;
pub use plot::FigureError;
use plot::SvgFigure;

/// Write the figures, tables and HTML report of a store.
///
/// Example: `benchproc report --store store --out report` then open `report/index.html`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  benchproc report --store store --out report\n  (then open report/index.html in a browser; it needs no network)"
)]
pub struct ReportArgs {
    /// Store to read (default `./store`).
    #[arg(long, default_value = crate::store::DEFAULT_STORE)]
    pub store: PathBuf,
    /// Directory for index.html, the SVG figures and the parameter tables.
    #[arg(long, default_value = "reports")]
    pub out: PathBuf,
    /// Rig configuration (TOML): the transmission ratio for the encoder figures.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Write the report of a store, reading one take at a time; the title is the store's folder name.
pub fn report_store(
    store: &crate::store::Store,
    rig: &crate::rig::RigConstants,
    out: &Path,
) -> anyhow::Result<ReportSummary> {
    let title = store.root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "campaign".into());
    let source = load::StoreCampaign::open(store, rig, &title)?;
    Ok(write_report(&source.campaign(), &source, out)?)
}

/// `benchproc report`.
pub fn run_cli(args: ReportArgs, g: GlobalOpts) -> anyhow::Result<Outcome> {
    let store = crate::store::Store::open(&args.store)?;
    let rig = crate::rig::RigConfig::load_or_default(args.rig.as_deref())?;
    let summary = report_store(&store, &rig.constants, &args.out)?;
    if g.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else if !g.quiet {
        println!(
            "report: {} figures, {} take pages ({} files, {} rewritten) -> {}",
            summary.figures,
            summary.take_pages,
            summary.files.len(),
            summary.written,
            args.out.join("index.html").display()
        );
        if !summary.removed.is_empty() {
            println!("report: removed {} stale files of an earlier report", summary.removed.len());
        }
        for s in &summary.skipped {
            eprintln!("report: skipped {s}");
        }
    }
    for w in &summary.warnings {
        eprintln!("report: warning: {w}");
    }
    Ok(Outcome::Clean)
}

/// What `run_report` wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReportSummary {
    /// Every file written, relative to the output directory, sorted.
    pub files: Vec<String>,
    pub figures: usize,
    pub take_pages: usize,
    pub flagged: usize,
    pub failed: usize,
    pub rejected_files: usize,
    /// Figures that could not be drawn from the data, with the reason.
    pub skipped: Vec<String>,
    /// How many of `files` were (re)written; the others already held identical bytes.
    pub written: usize,
    /// Files an earlier report wrote (listed in its `MANIFEST`) that this one no longer writes,
    /// deleted (e.g. the figures of a take since removed from the store).
    pub removed: Vec<String>,
    /// Problems with the output folder that did not stop the report (an unreadable manifest,
    /// a stale file that could not be deleted).
    pub warnings: Vec<String>,
}

/// The report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("report input, take {take_id}: {message}")]
    Input { take_id: String, message: String },
    #[error(transparent)]
    Figure(#[from] FigureError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("cannot write {path}: {source}")]
    Io { path: String, source: std::io::Error },
}

fn check_take(t: &TakeInput) -> Result<(), ReportError> {
    let s = &t.series;
    let n = s.t_s.len();
    let bad = |message: String| Err(ReportError::Input { take_id: t.record.take_id.clone(), message });
    if n < 2 {
        return bad(format!("{n} samples; a take needs at least 2"));
    }
    if s.displacement_m.len() != n || s.force_n.len() != n {
        return bad(format!(
            "series lengths differ: t {n}, displacement {}, force {}",
            s.displacement_m.len(),
            s.force_n.len()
        ));
    }
    if let Some(c) = &s.command_m
        && c.len() != n
    {
        return bad(format!("command has {} samples, time {n}", c.len()));
    }
    if let Some(m) = &t.model_force_n
        && m.len() != n
    {
        return bad(format!("model overlay has {} samples, the take {n}", m.len()));
    }
    if let Some(e) = &s.encoder
        && e.t_s.len() != e.theta_rad.len()
    {
        return bad(format!("encoder series lengths differ: t {}, theta {}", e.t_s.len(), e.theta_rad.len()));
    }
    Ok(())
}

/// Write `bytes` to `out_dir/rel` unless the file already holds exactly them (so a rerun leaves
/// unchanged figures untouched, mtime included); returns whether it wrote.
fn write_file(out_dir: &Path, rel: &str, bytes: &[u8]) -> Result<bool, ReportError> {
    let path = out_dir.join(rel);
    if std::fs::read(&path).is_ok_and(|old| old == bytes) {
        return Ok(false);
    }
    let io = |source| ReportError::Io { path: path.display().to_string(), source };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    // Write beside, then rename: a reader never sees half a file.
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, &path).map_err(io)?;
    Ok(true)
}

/// Build every figure, table and page from `input` and write them under `out_dir`.
/// Identical input gives byte-identical files (nothing depends on time, locale or fonts).
/// Every take is checked before anything is written.
pub fn run_report(input: &ReportInput, out_dir: &Path) -> Result<ReportSummary, ReportError> {
    for t in &input.takes {
        check_take(t)?;
    }
    write_report(&input.campaign(), input, out_dir)
}

/// Sort key of a take in every list of the report: configuration, wave, amplitude, frequency,
/// take number, take id.
fn take_order(a: &TakeRecord, b: &TakeRecord) -> std::cmp::Ordering {
    let (ra, rb) = (&a.run, &b.run);
    (ra.config, ra.wave)
        .cmp(&(rb.config, rb.wave))
        .then(ra.amplitude_mm.total_cmp(&rb.amplitude_mm))
        .then(ra.frequency_hz.total_cmp(&rb.frequency_hz))
        .then(a.take.cmp(&b.take))
        .then(a.take_id.cmp(&b.take_id))
}

/// Excitation of a VMI comparison: wave, amplitude and frequency in thousandths.
type GroupKey = (Wave, i64, i64);

/// What one worker draws with the takes it holds: a single take, or the takes (one per
/// configuration) of a VF/VFMax/VFMin comparison, drawn together and then dropped.
enum Unit {
    Take(usize),
    Compare(GroupKey, Vec<(Config, usize)>),
}

/// What a unit wrote: the figures of each of its takes, its comparison figures, the files.
#[derive(Default)]
struct UnitOut {
    /// (index into `records`, figures of its page, note on a figure that could not be drawn).
    takes: Vec<(usize, Vec<FigureRef>, Option<String>)>,
    compare: Vec<FigureRef>,
    files: Vec<String>,
    figures: usize,
    written: usize,
}

/// Render `fig`, write it, and return how the pages refer to it.
fn put_figure(out_dir: &Path, fig: &dyn SvgFigure, out: &mut UnitOut) -> Result<FigureRef, ReportError> {
    let svg = fig.render_svg()?;
    out.written += usize::from(write_file(out_dir, fig.file_name(), svg.as_bytes())?);
    out.files.push(fig.file_name().to_string());
    out.figures += 1;
    Ok(FigureRef { file: fig.file_name().to_string(), caption: fig.caption().to_string() })
}

/// The figures of one take (and a note when one could not be drawn), in page order.
fn take_figures(d: &TakeData, t: &TakeInput, g: f64) -> (Vec<plot::PlotFigure>, Option<String>) {
    let mut figs: Vec<plot::PlotFigure> = vec![figures::time_history(d)];
    figs.extend(figures::model_overlay(d));
    figs.push(figures::loops(d));
    figs.extend(figures::energy(d));
    let mut note = None;
    if t.series.encoder.is_some() {
        figs.extend(figures::encoder_history(d));
        match figures::backlash(d, g, t.encoder_alignment) {
            Some(f) => figs.push(f),
            None => {
                note = Some(format!(
                    "{}: no backlash figure (the encoder log could not be aligned to the MTS record)",
                    d.take_id
                ))
            }
        }
    }
    (figs, note)
}

/// Draw and write the figures and pages of one unit. The unit's takes are loaded (and checked)
/// before anything is written; they are dropped when it returns.
fn run_unit(
    unit: &Unit,
    c: &Campaign,
    src: &dyn TakeSource,
    fit_of: &BTreeMap<(String, u32), &FitRow>,
    out_dir: &Path,
    out: &mut UnitOut,
) -> Result<(), ReportError> {
    let idx: Vec<usize> = match unit {
        Unit::Take(i) => vec![*i],
        Unit::Compare(_, members) => members.iter().map(|(_, i)| *i).collect(),
    };
    let mut held = Vec::with_capacity(idx.len());
    for &i in &idx {
        let t = src.take(i)?;
        check_take(&t)?;
        held.push(t);
    }
    fn take_data<'t>(t: &'t TakeInput, fit_of: &BTreeMap<(String, u32), &'t FitRow>) -> TakeData<'t> {
        TakeData {
            take_id: &t.record.take_id,
            run: t.record.run,
            series: &t.series,
            model_force_n: t.model_force_n.as_deref(),
            model_departure_nrmse: t.model_departure_nrmse,
            analysis_window: t.analysis_window,
            fit: fit_of.get(&(t.record.run.id(), t.record.take)).copied(),
        }
    }
    let g = c.rig.transmission_rad_per_m();
    for (&i, t) in idx.iter().zip(&held) {
        let (figs, note) = take_figures(&take_data(t, fit_of), t, g);
        let mut refs = Vec::with_capacity(figs.len());
        for f in &figs {
            refs.push(put_figure(out_dir, f, out)?);
        }
        let id = &t.record.take_id;
        let fit = c.fits.iter().rev().find(|r| r.take_id() == *id);
        let page_path = html::take_page_path(id);
        let page = html::take_html(id, fit, &refs);
        out.written += usize::from(write_file(out_dir, &page_path, page.as_bytes())?);
        out.files.push(page_path);
        out.takes.push((i, refs, note));
    }
    if let Unit::Compare((wave, a, f), members) = unit {
        let with_data: Vec<(Config, TakeData)> =
            members.iter().zip(&held).map(|((cfg, _), t)| (*cfg, take_data(t, fit_of))).collect();
        for fig in figures::vmi_comparison(*wave, *a as f64 / 1000.0, *f as f64 / 1000.0, &with_data) {
            let r = put_figure(out_dir, &fig, out)?;
            out.compare.push(r);
        }
    }
    Ok(())
}

/// Write the report of campaign `c` whose takes come from `src`, one unit of takes per worker at
/// a time (a take, or the VF/VFMax/VFMin takes of one comparison), so peak memory is a few takes
/// whatever the campaign size. Output is the same for any thread count.
///
/// The files written are listed in `out_dir/MANIFEST`; files the previous manifest lists that
/// this report no longer writes are deleted, and nothing else is. When the report fails midway
/// the manifest keeps both lists (so a later run still knows every file it wrote).
pub fn write_report(c: &Campaign, src: &dyn TakeSource, out_dir: &Path) -> Result<ReportSummary, ReportError> {
    let mut warnings = Vec::new();
    let before = manifest::read(out_dir).unwrap_or_else(|e| {
        warnings.push(e);
        Vec::new()
    });
    let mut files = Vec::new();
    match write_all(c, src, out_dir, &mut files) {
        Ok(mut summary) => {
            files.sort();
            files.dedup();
            summary.written += usize::from(write_file(out_dir, MANIFEST, manifest::render(&files).as_bytes())?);
            let (removed, problems) = manifest::remove_stale(out_dir, &before, &files);
            files.push(MANIFEST.to_string());
            files.sort();
            summary.files = files;
            summary.removed = removed;
            warnings.extend(problems);
            summary.warnings = warnings;
            Ok(summary)
        }
        Err(e) => {
            files.extend(before);
            files.sort();
            files.dedup();
            // Best effort: the report's own error is the one to show.
            let _ = write_file(out_dir, MANIFEST, manifest::render(&files).as_bytes());
            Err(e)
        }
    }
}

/// Everything but the manifest; every file written is pushed to `files` as soon as it is.
fn write_all(
    c: &Campaign,
    src: &dyn TakeSource,
    out_dir: &Path,
    files: &mut Vec<String>,
) -> Result<ReportSummary, ReportError> {
    let fit_of: BTreeMap<(String, u32), &FitRow> = c.fits.iter().map(|r| ((r.run_id.clone(), r.take), r)).collect();
    let mut order: Vec<usize> = (0..c.records.len()).collect();
    order.sort_by(|&a, &b| take_order(c.records[a], c.records[b]));

    // VMI comparisons: one take (the first) per configuration at each excitation.
    let mut groups: BTreeMap<GroupKey, BTreeMap<Config, usize>> = BTreeMap::new();
    for &i in &order {
        let r = c.records[i].run;
        if matches!(r.config, Config::VF | Config::VFMax | Config::VFMin) {
            let key = (r.wave, (r.amplitude_mm * 1000.0).round() as i64, (r.frequency_hz * 1000.0).round() as i64);
            groups.entry(key).or_default().entry(r.config).or_insert(i);
        }
    }
    let mut in_group = vec![false; c.records.len()];
    let mut units: Vec<Unit> = Vec::new();
    for (key, by_cfg) in &groups {
        if by_cfg.len() >= 2 {
            for &i in by_cfg.values() {
                in_group[i] = true;
            }
            units.push(Unit::Compare(*key, by_cfg.iter().map(|(c, i)| (*c, *i)).collect()));
        }
    }
    units.extend(order.iter().filter(|&&i| !in_group[i]).map(|&i| Unit::Take(i)));

    // Each worker holds one unit's takes at a time; nothing inside a unit runs on the pool, so a
    // worker never steals another unit while holding takes. One unit per job, so that the last
    // units are shared out too (see `fit::cli::fit_campaign`).
    let outs: Vec<(UnitOut, Option<ReportError>)> = units
        .par_iter()
        .with_max_len(1)
        .map(|u| {
            let mut out = UnitOut::default();
            let err = run_unit(u, c, src, &fit_of, out_dir, &mut out).err();
            (out, err)
        })
        .collect();
    // Every unit's files first: a failed unit may have written some before failing.
    for (out, _) in &outs {
        files.extend(out.files.iter().cloned());
    }
    let mut per_take: Vec<Option<(Vec<FigureRef>, Option<String>)>> = vec![None; c.records.len()];
    let mut compare_refs: Vec<FigureRef> = Vec::new();
    let (mut n_figures, mut written) = (0usize, 0usize);
    for (out, err) in outs {
        if let Some(e) = err {
            return Err(e);
        }
        for (i, refs, note) in out.takes {
            per_take[i] = Some((refs, note));
        }
        // Units of comparisons come first, in excitation order.
        compare_refs.extend(out.compare);
        n_figures += out.figures;
        written += out.written;
    }

    let mut skipped = Vec::new();
    let mut take_figure_counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut take_pages: BTreeMap<String, String> = BTreeMap::new();
    for &i in &order {
        let id = &c.records[i].take_id;
        let (refs, note) = per_take[i].take().unwrap_or_default();
        skipped.extend(note);
        take_figure_counts.insert(id.clone(), refs.len());
        take_pages.insert(id.clone(), html::take_page_path(id));
    }

    // Campaign figures: from the fit rows and records only.
    let mut campaign_figs: Vec<Box<dyn SvgFigure>> = Vec::new();
    let rm = matrix::RunMatrix::from_campaign(c);
    let has_matrix = !rm.grids.is_empty();
    if has_matrix {
        campaign_figs.push(Box::new(matrix::MatrixFigure::new(rm)));
    }
    for p in &figures::PARAMS {
        if let Some(f) = figures::parameter_figure(p, c.fits) {
            campaign_figs.push(Box::new(f));
        }
    }
    if let Some(f) = figures::b_omega_figure(c.b_omega, c.fits) {
        campaign_figs.push(Box::new(f));
    }
    let rendered: Vec<(String, String)> = campaign_figs
        .par_iter()
        .map(|f| f.render_svg().map(|svg| (f.file_name().to_string(), svg)))
        .collect::<Result<_, _>>()?;
    for (name, svg) in &rendered {
        written += usize::from(write_file(out_dir, name, svg.as_bytes())?);
        files.push(name.clone());
    }
    n_figures += rendered.len();
    let mut refs =
        campaign_figs.iter().map(|f| FigureRef { file: f.file_name().to_string(), caption: f.caption().to_string() });
    let matrix_ref = if has_matrix { refs.next() } else { None };
    let campaign: Vec<FigureRef> = refs.collect();

    let compare_page = if compare_refs.is_empty() {
        None
    } else {
        let page = html::compare_html(c.title, &compare_refs);
        written += usize::from(write_file(out_dir, "compare.html", page.as_bytes())?);
        files.push("compare.html".into());
        Some("compare.html".to_string())
    };
    let csv = html::parameters_csv(c.fits);
    written += usize::from(write_file(out_dir, "parameters.csv", csv.as_bytes())?);
    let md = html::parameters_md(if c.title.is_empty() { "campaign" } else { c.title }, c.fits);
    written += usize::from(write_file(out_dir, "parameters.md", md.as_bytes())?);
    files.extend(["parameters.csv".to_string(), "parameters.md".to_string()]);

    let parts = html::IndexParts {
        input: c,
        matrix: matrix_ref,
        campaign,
        compare_page,
        n_compare: compare_refs.len(),
        take_figure_counts,
        take_pages,
        skipped: skipped.clone(),
    };
    written += usize::from(write_file(out_dir, "index.html", html::index_html(&parts).as_bytes())?);
    files.push("index.html".into());

    Ok(ReportSummary {
        figures: n_figures,
        take_pages: order.len(),
        flagged: c.fits.iter().filter(|r| r.status == FitStatus::Flagged).count(),
        failed: c.fits.iter().filter(|r| r.status == FitStatus::Failed).count(),
        rejected_files: c.catalog.iter().filter(|r| r.status == FileStatus::Rejected).count(),
        files: Vec::new(),
        skipped,
        written,
        removed: Vec::new(),
        warnings: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use crate::cli::{Cli, Command};
    use clap::Parser;

    #[test]
    fn cli_flags_and_help() {
        let cli = Cli::try_parse_from(["benchproc", "report", "--store", "s", "--out", "o"]).unwrap();
        match cli.command {
            Command::Report(a) => {
                assert_eq!((a.store.to_str(), a.out.to_str()), (Some("s"), Some("o")))
            }
            other => panic!("{other:?}"),
        }
        let help = Cli::try_parse_from(["benchproc", "report", "--help"]).unwrap_err().to_string();
        assert!(
            help.contains("--store")
                && help.contains("--out")
                && help.contains("benchproc report --store store --out report"),
            "{help}"
        );
    }

    #[test]
    fn cli_names_a_missing_store() {
        let args = super::ReportArgs { store: "no-such-store".into(), out: "out".into(), rig: None };
        let e = super::run_cli(args, Default::default()).unwrap_err().to_string();
        assert!(e.contains("no-such-store") && e.contains("ingest"), "{e}");
    }
}
