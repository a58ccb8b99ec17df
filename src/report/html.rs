//! The HTML pages (XHTML-style, self-contained, no script needed) and the parameter tables as
//! CSV and Markdown; everything in a fixed order so identical input gives identical bytes.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::figures::{Z95, config_label, file_safe, sig};
use super::input::{Campaign, CatalogRow, FIT_COLUMNS, FileStatus, FitRow, FitStatus};
use crate::runname::Config;

/// A figure as a page shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureRef {
    /// Path relative to the report directory.
    pub file: String,
    pub caption: String,
}

/// Escape text for HTML/XML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

const STYLE: &str = "body{font-family:sans-serif;max-width:1160px;margin:1em auto;padding:0 1em;color:#111;line-height:1.4}\
h1{font-size:1.6em}h2{margin-top:1.6em;border-bottom:1px solid #bbb}\
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}th,td{border:1px solid #bbb;padding:2px 6px;text-align:right}\
th{background:#eee}td.l,th.l{text-align:left}\
tr.ok td.st{background:#aadec8}tr.flagged td.st{background:#f5e86e}tr.failed td.st{background:#eea06e}\
tr.rejected td.st{background:#cc79a7}tr.warning td.st{background:#e1e1e1}\
figure{margin:1em 0}figure img{width:100%;max-width:1100px;border:1px solid #ddd}figcaption{font-size:.9em;color:#333}\
.note{color:#444}nav a{margin-right:1em}";

/// Page head and opening body; `root` is the relative path back to the report directory.
fn page_start(title: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\"/>\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        esc(title)
    )
}

fn page_end() -> &'static str {
    "</body>\n</html>\n"
}

/// An `<img>` inside a `<figure>`; `onerror` marks a failed load in the DOM for the browser test
/// (the page needs no script to be read).
fn figure_html(f: &FigureRef, prefix: &str) -> String {
    format!(
        "<figure><img src=\"{p}{src}\" alt=\"{alt}\" onerror=\"this.setAttribute('data-broken','1')\"/><figcaption>{cap}</figcaption></figure>\n",
        p = prefix,
        src = esc(&f.file),
        alt = esc(&f.caption),
        cap = esc(&f.caption)
    )
}

fn opt(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite()).map(|x| sig(x, 4)).unwrap_or_else(|| "&#8212;".into())
}

/// `value +- 1.96 se` (95 %), or the value alone, or an em dash for an empty cell.
fn with_ci(v: Option<f64>, se: Option<f64>) -> String {
    match (v.filter(|x| x.is_finite()), se.filter(|x| x.is_finite())) {
        (Some(v), Some(se)) => format!("{} &#177; {}", sig(v, 4), sig(Z95 * se, 2)),
        (Some(v), None) => sig(v, 4),
        _ => "&#8212;".into(),
    }
}

fn plain_ci(v: Option<f64>, se: Option<f64>) -> String {
    match (v.filter(|x| x.is_finite()), se.filter(|x| x.is_finite())) {
        (Some(v), Some(se)) => format!("{} ± {}", sig(v, 4), sig(Z95 * se, 2)),
        (Some(v), None) => sig(v, 4),
        _ => "—".into(),
    }
}

const PARAM_HEAD: [&str; 15] = [
    "take",
    "A (mm)",
    "f (Hz)",
    "status",
    "b (kg)",
    "c (N s/m)",
    "f (N)",
    "k_e (MN/m)",
    "F0 (N)",
    "backlash (mm)",
    "backlash (deg)",
    "J (kg m²)",
    "NRMSE",
    "R²",
    "flags",
];

fn param_cells(r: &FitRow, html: bool) -> Vec<String> {
    let ci = |v, se| {
        if html { with_ci(v, se) } else { plain_ci(v, se) }
    };
    let o = |v: Option<f64>| {
        if html { opt(v) } else { v.filter(|x| x.is_finite()).map(|x| sig(x, 4)).unwrap_or_else(|| "—".into()) }
    };
    vec![
        r.take_id(),
        sig(r.amplitude_mm, 4),
        sig(r.frequency_hz, 4),
        r.status.as_str().into(),
        ci(r.b_kg, r.b_se),
        ci(r.c_ns_per_m, r.c_se),
        ci(r.f_n, r.f_se),
        // MN/m reads better than 2e7 N/m; the CSV keeps design.md's N/m.
        ci(r.k_e_n_per_m.map(|k| k * 1e-6), r.k_e_se.map(|k| k * 1e-6)),
        o(r.f0_n),
        ci(r.backlash_mm, r.backlash_se),
        o(r.backlash_deg),
        o(r.j_kg_m2),
        o(r.nrmse),
        o(r.r2),
        r.flags.join("; "),
    ]
}

/// Fits sorted the way every table lists them: configuration, wave, amplitude, frequency, take.
pub fn sorted_fits(fits: &[FitRow]) -> Vec<&FitRow> {
    let mut v: Vec<&FitRow> = fits.iter().collect();
    v.sort_by(|a, b| {
        (a.config, a.wave)
            .cmp(&(b.config, b.wave))
            .then(a.amplitude_mm.total_cmp(&b.amplitude_mm))
            .then(a.frequency_hz.total_cmp(&b.frequency_hz))
            .then(a.take.cmp(&b.take))
            .then(a.run_id.cmp(&b.run_id))
    });
    v
}

/// `parameters.csv`: design.md's `fit` columns, one row per take.
pub fn parameters_csv(fits: &[FitRow]) -> String {
    let mut s = FIT_COLUMNS.join(",");
    s.push('\n');
    for r in sorted_fits(fits) {
        let cells: Vec<String> = r.cells().into_iter().map(|c| csv_cell(&c)).collect();
        s.push_str(&cells.join(","));
        s.push('\n');
    }
    s
}

fn csv_cell(c: &str) -> String {
    if c.contains([',', '"', '\n']) { format!("\"{}\"", c.replace('"', "\"\"")) } else { c.to_string() }
}

fn md_cell(c: &str) -> String {
    c.replace('|', "\\|")
}

/// `parameters.md`: one Markdown table per configuration (values +- 95 % half-width).
pub fn parameters_md(title: &str, fits: &[FitRow]) -> String {
    let mut s = format!(
        "# Identified parameters: {title}\n\nValues are `estimate ± 1.96 se` (95 %); — marks a parameter the data could not determine.\n"
    );
    for c in Config::ALL {
        let rows: Vec<&FitRow> = sorted_fits(fits).into_iter().filter(|r| r.config == c).collect();
        if rows.is_empty() {
            continue;
        }
        let _ = write!(
            s,
            "\n## {}\n\n| {} |\n|{}\n",
            config_label(c),
            PARAM_HEAD.join(" | "),
            "---|".repeat(PARAM_HEAD.len())
        );
        for r in rows {
            let cells: Vec<String> = param_cells(r, false).iter().map(|c| md_cell(c)).collect();
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
    }
    s
}

fn param_table_html(rows: &[&FitRow], take_pages: &BTreeMap<String, String>) -> String {
    let mut s = String::from("<table>\n<tr>");
    for (k, h) in PARAM_HEAD.iter().enumerate() {
        let cls = if k == 0 || k == 3 || k == 14 { " class=\"l\"" } else { "" };
        let _ = write!(s, "<th{cls}>{}</th>", esc(h));
    }
    s.push_str("</tr>\n");
    for r in rows {
        let cells = param_cells(r, true);
        let _ = write!(s, "<tr class=\"{}\">", r.status.as_str());
        for (k, c) in cells.iter().enumerate() {
            match k {
                0 => match take_pages.get(&r.take_id()) {
                    Some(p) => {
                        let _ = write!(s, "<td class=\"l\"><a href=\"{}\">{}</a></td>", esc(p), esc(c));
                    }
                    None => {
                        let _ = write!(s, "<td class=\"l\">{}</td>", esc(c));
                    }
                },
                3 => {
                    let _ = write!(s, "<td class=\"l st\">{}</td>", esc(c));
                }
                14 => {
                    let _ = write!(s, "<td class=\"l\">{}</td>", esc(c));
                }
                // Already escaped (entities for +- and the em dash).
                _ => {
                    let _ = write!(s, "<td>{c}</td>");
                }
            }
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
    s
}

/// Everything the index page shows.
pub struct IndexParts<'a> {
    pub input: &'a Campaign<'a>,
    pub matrix: Option<FigureRef>,
    pub campaign: Vec<FigureRef>,
    pub compare_page: Option<String>,
    pub n_compare: usize,
    /// take id -> page path, in take order.
    pub take_pages: BTreeMap<String, String>,
    /// take id -> number of figures on its page.
    pub take_figure_counts: BTreeMap<String, usize>,
    /// Notes about figures that could not be drawn (e.g. an encoder take without a usable overlap).
    pub skipped: Vec<String>,
}

/// One line of the "flagged, failed and rejected" list.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub item: String,
    pub link: Option<String>,
    pub status: String,
    pub reason: String,
}

/// Every flagged or failed fit and every rejected or warned-about file, with its reason.
pub fn problems(fits: &[FitRow], catalog: &[CatalogRow], take_pages: &BTreeMap<String, String>) -> Vec<Problem> {
    let mut v = Vec::new();
    for r in sorted_fits(fits) {
        if r.status == FitStatus::Ok {
            continue;
        }
        let reason =
            if r.flags.is_empty() { "(no reason given by the fitter)".to_string() } else { r.flags.join("; ") };
        v.push(Problem {
            item: r.take_id(),
            link: take_pages.get(&r.take_id()).cloned(),
            status: r.status.as_str().into(),
            reason,
        });
    }
    let mut cat: Vec<&CatalogRow> = catalog.iter().filter(|c| c.status != FileStatus::Ok).collect();
    cat.sort_by(|a, b| b.status.cmp(&a.status).then(a.file.cmp(&b.file)));
    for c in cat {
        v.push(Problem {
            item: c.file.clone(),
            link: None,
            status: c.status.as_str().into(),
            reason: c.message.clone(),
        });
    }
    v
}

/// `index.html`.
pub fn index_html(p: &IndexParts) -> String {
    let input = p.input;
    let title = if input.title.is_empty() { "campaign".to_string() } else { input.title.to_string() };
    let mut s = page_start(&format!("benchproc report: {title}"));
    let _ = writeln!(s, "<h1>benchproc report: {}</h1>", esc(&title));
    if let Some(n) = input.generated_note {
        let _ = writeln!(s, "<p class=\"note\">{}</p>", esc(n));
    }
    s.push_str("<nav><a href=\"#summary\">Summary</a><a href=\"#matrix\">Run matrix</a><a href=\"#problems\">Flagged and rejected</a><a href=\"#parameters\">Parameters</a><a href=\"#campaign\">Campaign figures</a>");
    if let Some(cp) = &p.compare_page {
        let _ = write!(s, "<a href=\"{}\">VF, VFMax, VFMin compared</a>", esc(cp));
    }
    s.push_str("<a href=\"#takes\">Takes</a></nav>\n");

    // Summary per configuration.
    s.push_str("<h2 id=\"summary\">Campaign summary</h2>\n<table>\n<tr><th class=\"l\">configuration</th><th>takes</th><th>fit ok</th><th>flagged</th><th>failed</th><th>files rejected</th><th>inertance b (kg), ok fits</th></tr>\n");
    let mut totals = [0usize; 5];
    for c in Config::ALL {
        let takes = input.records.iter().filter(|r| r.run.config == c).count();
        let count = |st: FitStatus| input.fits.iter().filter(|r| r.config == c && r.status == st).count();
        let rej = input
            .catalog
            .iter()
            .filter(|r| r.status == FileStatus::Rejected && r.run.is_some_and(|x| x.config == c))
            .count();
        let row = [takes, count(FitStatus::Ok), count(FitStatus::Flagged), count(FitStatus::Failed), rej];
        if row.iter().all(|&n| n == 0) {
            continue;
        }
        for (t, n) in totals.iter_mut().zip(row) {
            *t += n;
        }
        let band = super::figures::config_b_band(input.fits, c)
            .map(|(m, h, n)| {
                let how =
                    if n >= 2 { format!("mean &#177; 1.96 sd, {n} takes") } else { "&#177; 1.96 se, 1 take".into() };
                format!("{} &#177; {} ({how})", sig(m, 4), sig(h, 2))
            })
            .unwrap_or_else(|| "&#8212;".into());
        let _ = writeln!(
            s,
            "<tr><td class=\"l\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{band}</td></tr>",
            esc(config_label(c)),
            row[0],
            row[1],
            row[2],
            row[3],
            row[4]
        );
    }
    let unnamed = input.catalog.iter().filter(|r| r.status == FileStatus::Rejected && r.run.is_none()).count();
    totals[4] += unnamed;
    if unnamed > 0 {
        let _ = writeln!(
            s,
            "<tr><td class=\"l\">(file name not a run name)</td><td>0</td><td>0</td><td>0</td><td>0</td><td>{unnamed}</td><td>&#8212;</td></tr>"
        );
    }
    let _ = writeln!(
        s,
        "<tr><th class=\"l\">all</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th>{}</th><th></th></tr>\n</table>",
        totals[0], totals[1], totals[2], totals[3], totals[4]
    );
    let _ = writeln!(
        s,
        "<p>{} input files in the catalog; {} takes ingested; {} fits.</p>",
        input.catalog.len(),
        input.records.len(),
        input.fits.len()
    );

    s.push_str("<h2 id=\"matrix\">Run matrix</h2>\n");
    match &p.matrix {
        Some(f) => s.push_str(&figure_html(f, "")),
        None => s.push_str("<p>No runs.</p>\n"),
    }

    s.push_str("<h2 id=\"problems\">Flagged, failed and rejected</h2>\n");
    let probs = problems(input.fits, input.catalog, &p.take_pages);
    if probs.is_empty() {
        s.push_str("<p>None: every file was ingested and every fit is clean.</p>\n");
    } else {
        s.push_str("<table>\n<tr><th class=\"l\">take or file</th><th class=\"l\">status</th><th class=\"l\">reason</th></tr>\n");
        for pr in &probs {
            let item = match &pr.link {
                Some(l) => format!("<a href=\"{}\">{}</a>", esc(l), esc(&pr.item)),
                None => esc(&pr.item),
            };
            let _ = writeln!(
                s,
                "<tr class=\"{}\"><td class=\"l\">{item}</td><td class=\"l st\">{}</td><td class=\"l\">{}</td></tr>",
                esc(&pr.status),
                esc(&pr.status),
                esc(&pr.reason)
            );
        }
        s.push_str("</table>\n");
    }
    for note in &p.skipped {
        let _ = writeln!(s, "<p class=\"note\">{}</p>", esc(note));
    }

    s.push_str("<h2 id=\"parameters\">Identified parameters</h2>\n<p>Values are estimate &#177; 1.96 se (95 %); &#8212; marks a parameter the data could not determine (see the flags). Also as <a href=\"parameters.csv\">CSV</a> (design.md's columns) and <a href=\"parameters.md\">Markdown</a>.</p>\n");
    for c in Config::ALL {
        let rows: Vec<&FitRow> = sorted_fits(input.fits).into_iter().filter(|r| r.config == c).collect();
        if rows.is_empty() {
            continue;
        }
        let _ = writeln!(s, "<h3>{}</h3>", esc(config_label(c)));
        s.push_str(&param_table_html(&rows, &p.take_pages));
    }

    s.push_str("<h2 id=\"campaign\">Parameters across the campaign</h2>\n");
    if p.campaign.is_empty() {
        s.push_str("<p>No fits to show.</p>\n");
    }
    for f in &p.campaign {
        s.push_str(&figure_html(f, ""));
    }
    if let Some(cp) = &p.compare_page {
        let _ = writeln!(
            s,
            "<p><a href=\"{}\">VF, VFMax and VFMin compared</a>: {} figures, aligned on the excitation phase (thesis Figures 4.13 and 4.14).</p>",
            esc(cp),
            p.n_compare
        );
    }

    s.push_str("<h2 id=\"takes\">Takes</h2>\n<table>\n<tr><th class=\"l\">take</th><th class=\"l\">fit status</th><th>figures</th></tr>\n");
    let status_of: BTreeMap<String, &FitRow> = input.fits.iter().map(|r| (r.take_id(), r)).collect();
    for (id, page) in &p.take_pages {
        let st = status_of.get(id).map_or("not fitted", |r| r.status.as_str());
        let cls = status_of.get(id).map_or("warning", |r| r.status.as_str());
        let n = p.take_figure_counts.get(id).copied().unwrap_or(0);
        let _ = writeln!(
            s,
            "<tr class=\"{cls}\"><td class=\"l\"><a href=\"{}\">{}</a></td><td class=\"l st\">{st}</td><td>{n}</td></tr>",
            esc(page),
            esc(id)
        );
    }
    s.push_str("</table>\n");
    s.push_str(page_end());
    s
}

/// The page of VMI comparisons.
pub fn compare_html(title: &str, figs: &[FigureRef]) -> String {
    let mut s = page_start(&format!("VF, VFMax and VFMin compared: {title}"));
    s.push_str("<p><a href=\"index.html\">back to the report</a></p>\n<h1>VF, VFMax and VFMin compared</h1>\n");
    s.push_str("<p>Force responses of the VMI flywheel with free sliders (VF), locked at the outer stop (VFMax, maximum moment of inertia) and at the inner stop (VFMin), at the same excitation, aligned on the excitation phase (thesis Figure 4.13 a4-l4), with close-ups of the peak, zero crossing and valley (Figure 4.14).</p>\n");
    for f in figs {
        s.push_str(&figure_html(f, ""));
    }
    s.push_str(page_end());
    s
}

/// The page of one take: its fit row and its figures. Lives in `takes/`.
pub fn take_html(take_id: &str, fit: Option<&FitRow>, figs: &[FigureRef]) -> String {
    let mut s = page_start(&format!("take {take_id}"));
    s.push_str("<p><a href=\"../index.html\">back to the report</a></p>\n");
    let _ = writeln!(s, "<h1>Take {}</h1>", esc(take_id));
    match fit {
        Some(r) => {
            let _ = writeln!(
                s,
                "<p>Fit status: <b>{}</b>{}</p>",
                r.status.as_str(),
                if r.flags.is_empty() { String::new() } else { format!(" ({})", esc(&r.flags.join("; "))) }
            );
            // Take pages live one level down; their links go back up.
            s.push_str(&param_table_html(&[r], &BTreeMap::new()));
        }
        None => s.push_str("<p>Not fitted.</p>\n"),
    }
    for f in figs {
        // Figures are under takes/ too: strip the directory.
        let local = FigureRef {
            file: f.file.strip_prefix("takes/").unwrap_or(&f.file).to_string(),
            caption: f.caption.clone(),
        };
        s.push_str(&figure_html(&local, ""));
    }
    s.push_str(page_end());
    s
}

/// Page path of a take, relative to the report directory.
pub fn take_page_path(take_id: &str) -> String {
    format!("takes/{}.html", file_safe(take_id))
}
