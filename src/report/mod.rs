//! The `report` command: SVG figures like thesis Figures 4.10-4.16 and an HTML index with
//! parameter tables (HTML, CSV, Markdown), built from an in-memory `ReportInput`.

pub mod figures;
pub mod html;
pub mod input;
pub mod load;
pub mod matrix;
pub mod plot;
pub mod signal;
pub mod xml;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::cli::{GlobalOpts, Outcome};
use crate::runname::{Config, Wave};
use figures::TakeData;
use html::FigureRef;
pub use input::{
    BOmegaBin, CatalogRow, EncoderAlignment, FileStatus, FitCsvError, FitRow, FitStatus,
    ReportInput, TakeInput, read_fit_csv,
};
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

/// Read the store into a `ReportInput` and write the report; the title is the store's folder name.
pub fn report_store(store: &crate::store::Store, rig: &crate::rig::RigConstants, out: &Path) -> anyhow::Result<ReportSummary> {
    let title = store.root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "campaign".into());
    let input = load::load(store, rig, &title)?;
    Ok(run_report(&input, out)?)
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
        for s in &summary.skipped {
            eprintln!("report: skipped {s}");
        }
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
}

/// The report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("report input, take {take_id}: {message}")]
    Input { take_id: String, message: String },
    #[error(transparent)]
    Figure(#[from] FigureError),
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

fn check_take(t: &TakeInput) -> Result<(), ReportError> {
    let s = &t.series;
    let n = s.t_s.len();
    let bad = |message: String| {
        Err(ReportError::Input {
            take_id: t.record.take_id.clone(),
            message,
        })
    };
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
        return bad(format!(
            "model overlay has {} samples, the take {n}",
            m.len()
        ));
    }
    if let Some(e) = &s.encoder
        && e.t_s.len() != e.theta_rad.len()
    {
        return bad(format!(
            "encoder series lengths differ: t {}, theta {}",
            e.t_s.len(),
            e.theta_rad.len()
        ));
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
    let io = |source| ReportError::Io {
        path: path.display().to_string(),
        source,
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    // Write beside, then rename: a reader never sees half a file.
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, &path).map_err(io)?;
    Ok(true)
}

/// Build every figure, table and page from `input` and write them under `out_dir`.
/// Identical input gives byte-identical files (nothing depends on time, locale or fonts).
pub fn run_report(input: &ReportInput, out_dir: &Path) -> Result<ReportSummary, ReportError> {
    for t in &input.takes {
        check_take(t)?;
    }
    let g = input.rig.transmission_rad_per_m();
    let fit_of: BTreeMap<(String, u32), &FitRow> = input
        .fits
        .iter()
        .map(|r| ((r.run_id.clone(), r.take), r))
        .collect();
    let mut takes: Vec<&TakeInput> = input.takes.iter().collect();
    takes.sort_by(|a, b| {
        let (ra, rb) = (&a.record.run, &b.record.run);
        (ra.config, ra.wave)
            .cmp(&(rb.config, rb.wave))
            .then(ra.amplitude_mm.total_cmp(&rb.amplitude_mm))
            .then(ra.frequency_hz.total_cmp(&rb.frequency_hz))
            .then(a.record.take.cmp(&b.record.take))
            .then(a.record.take_id.cmp(&b.record.take_id))
    });
    fn data<'t>(t: &'t TakeInput, fit_of: &BTreeMap<(String, u32), &'t FitRow>) -> TakeData<'t> {
        TakeData {
            take_id: &t.record.take_id,
            run: t.record.run,
            series: &t.series,
            model_force_n: t.model_force_n.as_deref(),
            fit: fit_of.get(&(t.record.run.id(), t.record.take)).copied(),
        }
    }

    let mut all: Vec<Box<dyn SvgFigure>> = Vec::new();
    let mut skipped = Vec::new();
    // Per take.
    let mut take_figs: BTreeMap<String, Vec<FigureRef>> = BTreeMap::new();
    let mut take_order: Vec<String> = Vec::new();
    // Figures of each take, built in parallel (alignment and decimation are the costly part),
    // collected in take order.
    let per_take: Vec<(Vec<plot::PlotFigure>, Option<String>)> = takes
        .par_iter()
        .map(|t| {
            let d = data(t, &fit_of);
            let mut figs: Vec<plot::PlotFigure> = vec![figures::time_history(&d)];
            figs.extend(figures::model_overlay(&d));
            figs.push(figures::loops(&d));
            figs.extend(figures::energy(&d));
            let mut note = None;
            if t.series.encoder.is_some() {
                figs.extend(figures::encoder_history(&d));
                match figures::backlash(&d, g, t.encoder_alignment) {
                    Some(f) => figs.push(f),
                    None => note = Some(format!("{}: no backlash figure (the encoder log could not be aligned to the MTS record)", d.take_id)),
                }
            }
            (figs, note)
        })
        .collect();
    for (t, (figs, note)) in takes.iter().zip(per_take) {
        skipped.extend(note);
        let refs = figs
            .iter()
            .map(|f| FigureRef {
                file: f.file_name.clone(),
                caption: f.caption.clone(),
            })
            .collect();
        take_order.push(t.record.take_id.clone());
        take_figs.insert(t.record.take_id.clone(), refs);
        all.extend(figs.into_iter().map(|f| Box::new(f) as Box<dyn SvgFigure>));
    }

    // VMI comparisons: one take (the first) per configuration at each excitation.
    let mut groups: BTreeMap<(Wave, i64, i64), BTreeMap<Config, &TakeInput>> = BTreeMap::new();
    for t in &takes {
        let r = t.record.run;
        if matches!(r.config, Config::VF | Config::VFMax | Config::VFMin) {
            let key = (
                r.wave,
                (r.amplitude_mm * 1000.0).round() as i64,
                (r.frequency_hz * 1000.0).round() as i64,
            );
            groups.entry(key).or_default().entry(r.config).or_insert(t);
        }
    }
    let compare_figs: Vec<plot::PlotFigure> = groups
        .par_iter()
        .filter(|(_, by_cfg)| by_cfg.len() >= 2)
        .flat_map_iter(|((wave, a, f), by_cfg)| {
            let members: Vec<(Config, TakeData)> =
                by_cfg.iter().map(|(c, t)| (*c, data(t, &fit_of))).collect();
            figures::vmi_comparison(*wave, *a as f64 / 1000.0, *f as f64 / 1000.0, &members)
        })
        .collect();
    let compare_refs: Vec<FigureRef> = compare_figs
        .iter()
        .map(|f| FigureRef {
            file: f.file_name.clone(),
            caption: f.caption.clone(),
        })
        .collect();
    all.extend(
        compare_figs
            .into_iter()
            .map(|f| Box::new(f) as Box<dyn SvgFigure>),
    );

    // Campaign.
    let mut campaign = Vec::new();
    let rm = matrix::RunMatrix::from_input(input);
    let matrix_ref = if rm.grids.is_empty() {
        None
    } else {
        let mf = matrix::MatrixFigure::new(rm);
        let r = FigureRef {
            file: mf.file_name.clone(),
            caption: mf.caption.clone(),
        };
        all.push(Box::new(mf));
        Some(r)
    };
    for p in &figures::PARAMS {
        if let Some(f) = figures::parameter_figure(p, &input.fits) {
            campaign.push(FigureRef {
                file: f.file_name.clone(),
                caption: f.caption.clone(),
            });
            all.push(Box::new(f));
        }
    }
    if let Some(f) = figures::b_omega_figure(&input.b_omega, &input.fits) {
        campaign.push(FigureRef {
            file: f.file_name.clone(),
            caption: f.caption.clone(),
        });
        all.push(Box::new(f));
    }

    // Render in parallel; write in a fixed order.
    let rendered: Vec<(String, String)> = all
        .par_iter()
        .map(|f| f.render_svg().map(|svg| (f.file_name().to_string(), svg)))
        .collect::<Result<_, _>>()?;
    let mut files = Vec::new();
    let mut written = 0usize;
    for (name, svg) in &rendered {
        written += usize::from(write_file(out_dir, name, svg.as_bytes())?);
        files.push(name.clone());
    }

    let take_pages: BTreeMap<String, String> = take_order
        .iter()
        .map(|id| (id.clone(), html::take_page_path(id)))
        .collect();
    let fit_by_take: BTreeMap<String, &FitRow> =
        input.fits.iter().map(|r| (r.take_id(), r)).collect();
    for id in &take_order {
        let page = html::take_html(id, fit_by_take.get(id).copied(), &take_figs[id]);
        written += usize::from(write_file(out_dir, &take_pages[id], page.as_bytes())?);
        files.push(take_pages[id].clone());
    }
    let compare_page = if compare_refs.is_empty() {
        None
    } else {
        let page = html::compare_html(&input.title, &compare_refs);
        written += usize::from(write_file(out_dir, "compare.html", page.as_bytes())?);
        files.push("compare.html".into());
        Some("compare.html".to_string())
    };
    let csv = html::parameters_csv(&input.fits);
    written += usize::from(write_file(out_dir, "parameters.csv", csv.as_bytes())?);
    let md = html::parameters_md(
        if input.title.is_empty() {
            "campaign"
        } else {
            &input.title
        },
        &input.fits,
    );
    written += usize::from(write_file(out_dir, "parameters.md", md.as_bytes())?);
    files.extend(["parameters.csv".to_string(), "parameters.md".to_string()]);

    let parts = html::IndexParts {
        input,
        matrix: matrix_ref,
        campaign,
        compare_page,
        n_compare: compare_refs.len(),
        take_figure_counts: take_figs
            .iter()
            .map(|(k, v)| (k.clone(), v.len()))
            .collect(),
        take_pages,
        skipped: skipped.clone(),
    };
    written += usize::from(write_file(
        out_dir,
        "index.html",
        html::index_html(&parts).as_bytes(),
    )?);
    files.push("index.html".into());
    files.sort();

    Ok(ReportSummary {
        figures: rendered.len(),
        take_pages: take_order.len(),
        flagged: input
            .fits
            .iter()
            .filter(|r| r.status == FitStatus::Flagged)
            .count(),
        failed: input
            .fits
            .iter()
            .filter(|r| r.status == FitStatus::Failed)
            .count(),
        rejected_files: input
            .catalog
            .iter()
            .filter(|c| c.status == FileStatus::Rejected)
            .count(),
        files,
        skipped,
        written,
    })
}

#[cfg(test)]
mod tests {
    use crate::cli::{Cli, Command};
    use clap::Parser;

    #[test]
    fn cli_flags_and_help() {
        let cli =
            Cli::try_parse_from(["benchproc", "report", "--store", "s", "--out", "o"]).unwrap();
        match cli.command {
            Command::Report(a) => {
                assert_eq!((a.store.to_str(), a.out.to_str()), (Some("s"), Some("o")))
            }
            other => panic!("{other:?}"),
        }
        let help = Cli::try_parse_from(["benchproc", "report", "--help"])
            .unwrap_err()
            .to_string();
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
