//! The report end to end on a small synthetic campaign with known truth: well-formed SVGs with
//! the expected series and labels, resolving links, byte-identical reruns, a real browser (gated).

use std::collections::BTreeSet;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use benchproc::report::input::take_id;
use benchproc::report::xml::{self, XmlSummary};
use benchproc::report::{
    BOmegaBin, CatalogRow, FileStatus, FitRow, FitStatus, MANIFEST, ReportError, ReportInput, TakeInput, TakeSource,
    run_report, write_report,
};
use benchproc::rig::RigConstants;
use benchproc::runname::{RunName, parse_stem};
use benchproc::store::{EncoderSeries, TakeRecord, TakeSeries};

/// Deterministic noise in [-1, 1] (an LCG; no rand dependency needed).
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

const FS: f64 = 2048.0;
/// Truth of the synthetic device.
const B_KG: f64 = 365.0;
const C_NS_PER_M: f64 = 2500.0;
const F_N: f64 = 60.0;
const BACKLASH_HALF_M: f64 = 0.0002;

fn inertance(config: &str, omega: f64) -> f64 {
    match config {
        "VFMax" => 531.0,
        "VFMin" => 469.0,
        // Sliders move out with speed (thesis eq. 4.18): between the two locked values.
        "VF" => 469.0 + 62.0 * omega * omega / (omega * omega + 400.0 * 400.0),
        "Enco" => 5.0,
        _ => B_KG,
    }
}

/// One synthetic take: S = A sin(w t) (or a triangle), F = b S'' + c S' + f sgn(S') + noise;
/// the model overlay is the same without noise.
fn take(name: &str, cycles: f64, encoder: bool) -> TakeInput {
    let parsed = parse_stem(name).unwrap();
    let run = parsed.run;
    let (a, f) = (run.amplitude_mm / 1000.0, run.frequency_hz);
    let w = 2.0 * PI * f;
    let n = (cycles / f * FS) as usize;
    let mut noise = Noise(name.len() as u64 * 7919 + 13);
    let g = RigConstants::default().transmission_rad_per_m();
    let (mut t, mut s, mut force, mut model) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let ti = i as f64 / FS;
        let (x, v, acc) = match run.wave {
            benchproc::runname::Wave::Sin => (a * (w * ti).sin(), a * w * (w * ti).cos(), -a * w * w * (w * ti).sin()),
            benchproc::runname::Wave::Tri => {
                let ph = (f * ti).fract();
                let x = if ph < 0.25 {
                    4.0 * ph
                } else if ph < 0.75 {
                    2.0 - 4.0 * ph
                } else {
                    4.0 * ph - 4.0
                };
                let v = if (0.25..0.75).contains(&ph) { -4.0 * a * f } else { 4.0 * a * f };
                (a * x, v, 0.0)
            }
        };
        let b = inertance(&format!("{}", run.config), (g * v).abs());
        let m = b * acc + C_NS_PER_M * v + F_N * v.signum();
        t.push(ti);
        s.push(x + 2e-6 * noise.next());
        model.push(m);
        force.push(m + 8.0 * noise.next());
    }
    let enc = encoder.then(|| {
        // Flywheel follows S through a play of +-delta (backlash); logged at 300 Hz on a clock
        // started 2.5 s after the MTS, with its own zero of 40 deg.
        let mut y = 0.0f64;
        let (mut te, mut th) = (Vec::new(), Vec::new());
        let offset = 2.5;
        let mut k = 0;
        loop {
            let tm = offset + k as f64 / 300.0;
            if tm > t[n - 1] {
                break;
            }
            let x = a * (w * tm).sin();
            y = y.clamp(x - BACKLASH_HALF_M, x + BACKLASH_HALF_M);
            te.push(k as f64 / 300.0);
            th.push(g * y + 40f64.to_radians());
            k += 1;
        }
        EncoderSeries { t_s: te, theta_rad: th }
    });
    let take_no = parsed.take;
    TakeInput {
        record: TakeRecord {
            run,
            take: take_no,
            take_id: take_id(&run.id(), take_no),
            series_path: format!("takes/{}.parquet", run.id()),
            encoder_path: None,
            source_hashes: vec![],
        },
        series: TakeSeries { t_s: t, displacement_m: s, force_n: force, command_m: None, encoder: enc },
        model_force_n: Some(model),
        model_departure_nrmse: None,
        analysis_window: None,
        encoder_alignment: None,
    }
}

fn fit(run: &RunName, take: u32, status: FitStatus, flags: &[&str]) -> FitRow {
    let mut r = FitRow::empty(run, take, status);
    r.flags = flags.iter().map(|s| s.to_string()).collect();
    if status == FitStatus::Failed {
        return r;
    }
    let g = RigConstants::default().transmission_rad_per_m();
    let b = match run.config {
        benchproc::runname::Config::VF => 500.0,
        c => inertance(c.as_str(), 0.0),
    };
    r.b_kg = Some(b + run.frequency_hz);
    r.b_se = Some(2.0 + run.amplitude_mm * 0.1);
    r.c_ns_per_m = Some(C_NS_PER_M);
    r.c_se = Some(40.0);
    r.f_n = Some(F_N);
    r.f_se = Some(1.5);
    r.k_e_n_per_m = Some(2.0e7);
    r.k_e_se = Some(1.0e6);
    r.f0_n = Some(0.5);
    r.backlash_mm = Some(2.0 * BACKLASH_HALF_M * 1000.0);
    r.backlash_se = Some(0.01);
    r.backlash_deg = Some((2.0 * BACKLASH_HALF_M * g).to_degrees());
    r.j_kg_m2 = Some(b / (g * g));
    r.nrmse = Some(0.021);
    r.r2 = Some(0.9991);
    r.n_samples = Some(4096);
    r.cycles_used = Some(3);
    r
}

/// A small campaign: each configuration, a VMI comparison, an encoder take, a failed fit, a
/// flagged fit and a rejected file.
pub fn campaign() -> ReportInput {
    let names: [(&str, f64, bool); 10] = [
        ("CF-sin3-0.2", 3.0, false),
        ("CF-sin8-2", 5.0, false),
        ("CF-sin15-5", 5.0, false),
        ("VF-sin8-2", 5.0, false),
        ("VFMax-sin8-2", 5.0, false),
        ("VFMin-sin8-2", 5.0, false),
        ("VF-tri10-0.5", 4.0, false),
        ("VF-sin10-0.5", 4.0, false),
        ("VFMin-sin10-0.5", 4.0, false),
        ("Enco-sin10-0.2", 4.0, true),
    ];
    let mut takes: Vec<TakeInput> = names.iter().map(|(n, c, e)| take(n, *c, *e)).collect();
    // A take the fitter gave no model for.
    takes[2].model_force_n = None;
    let mut fits: Vec<FitRow> = takes
        .iter()
        .map(|t| {
            let id = t.record.run.id();
            match id.as_str() {
                "CF-sin15-5" => fit(&t.record.run, 1, FitStatus::Flagged, &["tracking_error", "warmup_excluded"]),
                "CF-sin3-0.2" => fit(&t.record.run, 1, FitStatus::Flagged, &["b_unidentifiable"]),
                _ => fit(&t.record.run, 1, FitStatus::Ok, &[]),
            }
        })
        .collect();
    let failed = parse_stem("VFMax-sin10-0.5").unwrap().run;
    fits.push(fit(&failed, 1, FitStatus::Failed, &["no_convergence"]));
    let catalog = vec![
        CatalogRow {
            file: "data/CF-sin3-0.2.txt".into(),
            run: Some(parse_stem("CF-sin3-0.2").unwrap().run),
            take: 1,
            status: FileStatus::Ok,
            message: String::new(),
        },
        CatalogRow {
            file: "data/CF-sin5-1.txt".into(),
            run: Some(parse_stem("CF-sin5-1").unwrap().run),
            take: 1,
            status: FileStatus::Rejected,
            message: "data/CF-sin5-1.txt, line 812: expected 4 numeric columns, found 2 (file truncated?)".into(),
        },
        CatalogRow {
            file: "data/notes <old>.txt".into(),
            run: None,
            take: 1,
            status: FileStatus::Rejected,
            message: "`notes <old>` is not a run name".into(),
        },
    ];
    let g = RigConstants::default().transmission_rad_per_m();
    let mut b_omega = Vec::new();
    for id in ["VF-sin8-2", "VF-sin10-0.5", "VF-tri10-0.5"] {
        for k in 1..=8 {
            let omega = 80.0 * k as f64;
            b_omega.push(BOmegaBin {
                run_id: id.into(),
                take: 1,
                omega_rad_per_s: omega,
                b_kg: inertance("VF", omega),
                b_se: Some(3.0),
            });
        }
    }
    let _ = g;
    ReportInput {
        title: "synthetic campaign".into(),
        generated_note: Some("test fixture, no timestamp".into()),
        rig: RigConstants::default(),
        takes,
        fits,
        catalog,
        b_omega,
    }
}

fn out_dir(tag: &str) -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let p = match std::env::var_os("BENCHPROC_REPORT_KEEP") {
        Some(keep) => PathBuf::from(keep).join(tag),
        None => d.path().join(tag),
    };
    (d, p)
}

fn svg(dir: &Path, rel: &str) -> XmlSummary {
    let text = std::fs::read_to_string(dir.join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
    xml::check(&text).unwrap_or_else(|e| panic!("{rel} is not well-formed: {e}"))
}

fn stroke_colours(s: &XmlSummary) -> BTreeSet<String> {
    s.attributes
        .iter()
        .filter(|(e, a, _)| e == "polyline" && a == "stroke")
        .map(|(_, _, v)| v.to_ascii_uppercase())
        .collect()
}

#[test]
fn every_svg_is_well_formed_with_its_series_and_labels() {
    let input = campaign();
    let (_keep, dir) = out_dir("svg");
    let sum = run_report(&input, &dir).unwrap();
    let svgs: Vec<&String> = sum.files.iter().filter(|f| f.ends_with(".svg")).collect();
    assert_eq!(svgs.len(), sum.figures);
    for f in &svgs {
        let s = svg(&dir, f);
        assert_eq!(s.root, "svg", "{f}");
        let bytes = std::fs::metadata(dir.join(f)).unwrap().len();
        assert!(bytes < 350_000, "{f} is {bytes} bytes: decimation should keep it small");
    }
    // Per take: excitation and force (Figs 4.10/4.11) for every take; 4 figures for a fitted take.
    for t in &input.takes {
        let s = svg(&dir, &format!("takes/{}-time.svg", t.record.take_id));
        for label in ["time t (s)", "displacement S (mm)", "force F (N)", "measured S", "measured F"] {
            assert!(s.has_text(label), "{}: no `{label}`", t.record.take_id);
        }
        assert!(s.count("polyline") >= 2);
    }
    let s = svg(&dir, "takes/CF-sin3-0.2-time.svg");
    assert!(s.has_text("(a) excitation: x(t) = 0.003 sin(0.4 π t)"), "{:?}", s.texts);
    let s = svg(&dir, "takes/CF-sin8-2-model.svg");
    for label in ["measured F", "model F (fit)", "residual F - F_model (N)", "measured - model"] {
        assert!(s.has_text(label), "model figure: no `{label}`");
    }
    // The residual is the synthetic noise, uniform in +-8 N: RMS 8/sqrt(3) = 4.6 N.
    let title = s.texts.iter().find(|t| t.starts_with("(b) residual")).unwrap();
    assert!(title.contains("RMS 4.6"), "{title}");
    let s = svg(&dir, "takes/CF-sin8-2-loops.svg");
    for label in [
        "displacement S (mm)",
        "velocity dS/dt (mm/s)",
        "force F (N)",
        "model (fit)",
        "(a) force-displacement loop, cycles 2-3",
    ] {
        assert!(s.has_text(label), "loops: no `{label}` in {:?}", s.texts);
    }
    let s = svg(&dir, "takes/CF-sin8-2-energy.svg");
    assert!(s.has_text("energy per cycle E (J)") && s.has_text("cycle number"));
    // 5 cycles of 2 Hz sampled from t = 0: 3 complete cycles between the 4 armed upward crossings.
    assert_eq!(s.count("circle"), 3 + 1, "3 measured cycles + the legend marker");

    // Encoder take: Figs 4.15 and 4.16.
    let s = svg(&dir, "takes/Enco-sin10-0.2-encoder.svg");
    for label in ["MTS time t (s)", "encoder (DAQ) time (s)", "angle θ (deg)", "encoder θ"] {
        assert!(s.has_text(label), "encoder: no `{label}`");
    }
    let s = svg(&dir, "takes/Enco-sin10-0.2-backlash.svg");
    let g = RigConstants::default().transmission_rad_per_m();
    let band = format!(
        "dead band 2δG = {} deg (fit)",
        benchproc::report::figures::sig((2.0 * BACKLASH_HALF_M * g).to_degrees(), 3)
    );
    assert!(s.has_text(&band), "no `{band}` in {:?}", s.texts);
    for label in
        ["theoretical G S", "measured θ", "theoretical angle G S (deg)", "measured angle θ (deg)", "θ − G (S − F/k_e)"]
    {
        assert!(s.has_text(label), "backlash: no `{label}`");
    }
    assert!(s.has_text_containing("clock offset estimated by the report"));

    // VMI comparison at 8 mm, 2 Hz: the three configurations, drawn in their own colours.
    let s = svg(&dir, "compare/vmi-sin8-2.svg");
    for label in [
        "VF (VMI flywheel)",
        "VFMax (VMI, max. MI)",
        "VFMin (VMI, min. MI)",
        "I: peak",
        "II: zero crossing",
        "III: valley",
    ] {
        assert!(s.has_text(label), "compare: no `{label}` in {:?}", s.texts);
    }
    let colours = stroke_colours(&s);
    for c in ["#0072B2", "#D55E00", "#000000"] {
        assert!(colours.contains(c), "compare: no {c} curve in {colours:?}");
    }
    let s = svg(&dir, "compare/vmi-sin8-2-closeup.svg");
    for label in ["(I) peak", "(II) zero crossing", "(III) valley", "VF", "VFMax", "VFMin"] {
        assert!(s.has_text(label), "close-up: no `{label}`");
    }
    // Only VF and VFMin at 10 mm 0.5 Hz (the VFMax fit failed, and it has no take): two curves.
    let s = svg(&dir, "compare/vmi-sin10-0.5.svg");
    assert!(!s.has_text("VFMax (VMI, max. MI)"));
    // Triangle VF has no partner: no comparison.
    assert!(!dir.join("compare/vmi-tri10-0.5.svg").exists());

    // Campaign.
    let s = svg(&dir, "campaign/param-b_kg.svg");
    for label in [
        "inertance b (kg)",
        "excitation frequency f (Hz)",
        "excitation amplitude A (mm)",
        "CF (CMI flywheel)",
        "hollow: flagged fit",
    ] {
        assert!(s.has_text(label), "param b: no `{label}` in {:?}", s.texts);
    }
    let s = svg(&dir, "campaign/param-k_e_n_per_m.svg");
    assert!(s.has_text("series stiffness k_e (MN/m)"));
    let s = svg(&dir, "campaign/b-omega.svg");
    for label in ["flywheel speed ω (rad/s)", "inertance b (kg)", "VF sin 8 mm", "VF tri 10 mm"] {
        assert!(s.has_text(label), "b(omega): no `{label}` in {:?}", s.texts);
    }
    // Bands: mean +- 1.96 sd of the ok fits (VFMin: 471 and 469.5 kg) and 1.96 se of a single one.
    assert!(s.has_text("VFMin: b = 470.2 ± 2.1 kg (mean ± 1.96 sd, 2 takes)"), "{:?}", s.texts);
    assert!(s.has_text("VFMax: b = 533 ± 5.5 kg (± 1.96 se, 1 take)"), "{:?}", s.texts);
    let s = svg(&dir, "campaign/run-matrix.svg");
    for label in [
        "Table 4.1: CF sin",
        "Table 4.2(a): VF sin",
        "Table 4.2(b): VF tri",
        "Table 4.3: VFMax sin",
        "Table 4.4: VFMin sin",
        "Table 4.5: Enco sin",
    ] {
        assert!(s.has_text(label), "matrix: no `{label}` in {:?}", s.texts);
    }
    // Flags keyed by letter in sorted order; cells carry them.
    for label in [
        "a = b_unidentifiable",
        "b = no_convergence",
        "c = tracking_error",
        "d = warmup_excluded",
        "flag c,d",
        "flag a",
        "FAIL b",
        "REJ",
    ] {
        assert!(s.has_text(label), "matrix: no `{label}` in {:?}", s.texts);
    }
}

/// Every `href` and `src` of a page, resolved against the page's directory, exists; every `#id` is defined.
fn check_links(dir: &Path, page: &str) -> usize {
    let text = std::fs::read_to_string(dir.join(page)).unwrap();
    let s = xml::check(&text).unwrap_or_else(|e| panic!("{page} is not well-formed: {e}"));
    let base = dir.join(page).parent().unwrap().to_path_buf();
    let ids: BTreeSet<&str> = s.attributes.iter().filter(|(_, a, _)| a == "id").map(|(_, _, v)| v.as_str()).collect();
    let mut n = 0;
    for (el, attr, v) in &s.attributes {
        if !(attr == "href" || attr == "src") {
            continue;
        }
        assert!(!v.contains("://"), "{page}: <{el} {attr}=\"{v}\"> points off the disk");
        if let Some(id) = v.strip_prefix('#') {
            assert!(ids.contains(id), "{page}: no id `{id}`");
        } else {
            assert!(base.join(v).is_file(), "{page}: <{el} {attr}=\"{v}\"> does not resolve");
        }
        n += 1;
    }
    n
}

#[test]
fn every_link_and_image_in_the_report_resolves() {
    let input = campaign();
    let (_keep, dir) = out_dir("links");
    let sum = run_report(&input, &dir).unwrap();
    let n = check_links(&dir, "index.html");
    assert!(n > 20, "{n} links");
    let pages: Vec<&String> = sum.files.iter().filter(|f| f.ends_with(".html")).collect();
    assert_eq!(pages.len(), 1 + 1 + input.takes.len(), "{pages:?}");
    for p in pages {
        check_links(&dir, p);
    }
    let index = std::fs::read_to_string(dir.join("index.html")).unwrap();
    let s = xml::check(&index).unwrap();
    // Each figure of the index and each take page is an <img>; the take pages are linked.
    let imgs = s.attr_values("img", "src");
    assert!(imgs.contains(&"campaign/run-matrix.svg") && imgs.contains(&"campaign/b-omega.svg"));
    let links = s.attr_values("a", "href");
    for t in &input.takes {
        assert!(links.contains(&format!("takes/{}.html", t.record.take_id).as_str()));
    }
    // Flagged, failed and rejected items with their reasons.
    for text in [
        "tracking_error; warmup_excluded",
        "no_convergence",
        "data/CF-sin5-1.txt, line 812: expected 4 numeric columns, found 2 (file truncated?)",
        "data/notes <old>.txt",
    ] {
        assert!(s.has_text(text), "index: no `{text}`");
    }
    // Tables as CSV (design.md columns) and Markdown.
    let csv = std::fs::read_to_string(dir.join("parameters.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "run_id,take,config,wave,amplitude_mm,frequency_hz,status,b_kg,b_se,c_ns_per_m,c_se,f_n,f_se,k_e_n_per_m,k_e_se,f0_n,backlash_mm,backlash_se,backlash_deg,j_kg_m2,nrmse,r2,n_samples,cycles_used,flags"
    );
    assert_eq!(lines.clone().count(), input.fits.len());
    let failed = lines.find(|l| l.starts_with("VFMax-sin10-0.5,")).unwrap();
    assert_eq!(failed, "VFMax-sin10-0.5,1,VFMax,sin,10,0.5,failed,,,,,,,,,,,,,,,,,,no_convergence");
    let md = std::fs::read_to_string(dir.join("parameters.md")).unwrap();
    assert!(md.contains("## CF (CMI flywheel)") && md.contains("| CF-sin8-2 | 8 | 2 | ok | 367 ± 5.5 |"), "{md}");
}

#[test]
fn identical_input_gives_byte_identical_output() {
    let input = campaign();
    let (_k1, a) = out_dir("a");
    let (_k2, b) = out_dir("b");
    let sa = run_report(&input, &a).unwrap();
    let sb = run_report(&input, &b).unwrap();
    assert_eq!(sa, sb);
    for f in &sa.files {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{f} differs between two runs");
    }
    // And nothing else was written (no temporary files left).
    assert_eq!(files_on_disk(&a), sa.files);
    assert_eq!(sa.written, sa.files.len());
    // A rerun into the same directory rewrites nothing; a changed take rewrites only its own
    // figures and pages, plus the index.
    let again = run_report(&input, &a).unwrap();
    assert_eq!(again.written, 0);
    let mut changed = input.clone();
    changed.takes[1].series.force_n[100] += 50.0;
    let third = run_report(&changed, &a).unwrap();
    assert!((1..=8).contains(&third.written), "{} files rewritten", third.written);
}

#[test]
fn takes_without_model_or_motion_still_get_their_figures() {
    let mut input = campaign();
    // A take in which the frame never moved (e.g. an aborted run): no cycles, no phase.
    let mut still = take("CF-sin10-1", 3.0, false);
    still.series.displacement_m.iter_mut().for_each(|x| *x = 0.0);
    still.model_force_n = None;
    input.takes.push(still);
    let (_k, dir) = out_dir("still");
    let sum = run_report(&input, &dir).unwrap();
    for f in [
        "takes/CF-sin10-1-time.svg",
        "takes/CF-sin10-1-loops.svg",
        "takes/CF-sin15-5-time.svg",
        "takes/CF-sin15-5-loops.svg",
    ] {
        assert!(sum.files.iter().any(|x| x == f), "no {f}");
        svg(&dir, f);
    }
    for f in ["takes/CF-sin10-1-model.svg", "takes/CF-sin10-1-energy.svg", "takes/CF-sin15-5-model.svg"] {
        assert!(!dir.join(f).exists(), "{f} drawn without data");
    }
    // Its loops cover the whole record, there being no cycle to pick.
    assert!(svg(&dir, "takes/CF-sin10-1-loops.svg").has_text("(a) force-displacement loop, whole record"));
    check_links(&dir, "takes/CF-sin10-1.html");
}

#[test]
fn inconsistent_take_is_named() {
    let mut input = campaign();
    input.takes[1].model_force_n.as_mut().unwrap().pop();
    let (_k, dir) = out_dir("bad");
    match run_report(&input, &dir) {
        Err(ReportError::Input { take_id, message }) => {
            assert_eq!(take_id, "CF-sin8-2");
            assert!(message.contains("model overlay has 5119 samples, the take 5120"), "{message}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn residual_panel_states_rms_and_nrmse_over_the_fit_window() {
    let mut input = campaign();
    // A start-up knock of +500 N in the first cycle (before the first armed upward crossing
    // at 0.5 s, so outside any window of whole cycles the fitter cuts); the overlay model
    // does not have it.
    let t = input.takes.iter_mut().find(|t| t.record.take_id == "CF-sin8-2").unwrap();
    let mut knock = 0;
    for (ti, f) in t.series.t_s.iter().zip(t.series.force_n.iter_mut()) {
        if (0.05..0.15).contains(ti) {
            *f += 500.0;
            knock += 1;
        }
    }
    assert!(knock > 200);
    let model = t.model_force_n.clone().unwrap();
    let resid: Vec<f64> = t.series.force_n.iter().zip(&model).map(|(f, m)| f - m).collect();
    let whole_rms = (resid.iter().map(|r| r * r).sum::<f64>() / resid.len() as f64).sqrt();
    assert!(whole_rms > 90.0, "{whole_rms}");
    let (_k, dir) = out_dir("window");
    run_report(&input, &dir).unwrap();
    let s = svg(&dir, "takes/CF-sin8-2-model.svg");
    let title = s.texts.iter().find(|t| t.starts_with("(b) residual")).unwrap();
    // In the window only the synthetic noise is left (uniform +-8 N: RMS 8/sqrt(3) = 4.62 N).
    // std(F) of b S'' + c S' + f sgn S' at A = 8 mm, w = 4 pi: var = (b A w^2)^2 / 2 + (c A w)^2 / 2
    // + f^2 + 2 (c A w) f (2 / pi) = 400.6^2 N^2, so NRMSE = 4.62 / 400.6 = 0.0115.
    let num = |after: &str| -> f64 {
        let rest = &title[title.find(after).unwrap_or_else(|| panic!("{title}")) + after.len()..];
        rest.split([' ', ',']).next().unwrap().parse().unwrap()
    };
    assert!(title.starts_with("(b) residual F - F_model in the fit window: RMS "), "{title}");
    let (rms, nrmse) = (num("window: RMS "), num("N, NRMSE "));
    assert!((rms - 4.62).abs() < 0.15, "{title}");
    assert!((nrmse - 0.0115).abs() < 0.0006, "{title}");
    assert!(title.ends_with("(fit: NRMSE 0.021, R² 0.9991)"), "{title}");
    assert!(s.has_text("fit window, 3 cycles") || s.has_text("fit window, 2 cycles"), "{:?}", s.texts);
    let page = std::fs::read_to_string(dir.join("takes/CF-sin8-2.html")).unwrap();
    let whole = format!("the overlay&#39;s residual RMS is {} N", benchproc::report::figures::sig(whole_rms, 3));
    assert!(page.contains(&whole), "no `{whole}` in the caption");
    assert!(page.contains("is the fitter&#39;s analysis window"), "{page}");
}

/// Every file under `root`, relative, `/`-separated, sorted.
fn files_on_disk(root: &Path) -> Vec<String> {
    fn walk(root: &Path, d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/"));
            }
        }
    }
    let mut v = Vec::new();
    walk(root, root, &mut v);
    v.sort();
    v
}

fn manifest_files(dir: &Path) -> Vec<String> {
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join(MANIFEST)).unwrap()).unwrap();
    m["files"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect()
}

/// The campaign without the given takes (and their fit rows).
fn without(mut input: ReportInput, ids: &[&str]) -> ReportInput {
    input.takes.retain(|t| !ids.contains(&t.record.take_id.as_str()));
    input.fits.retain(|r| !ids.contains(&r.take_id().as_str()));
    input
}

#[test]
fn files_of_takes_gone_from_the_store_are_deleted_and_nothing_else() {
    let input = campaign();
    let (_k, dir) = out_dir("stale");
    let first = run_report(&input, &dir).unwrap();
    assert!(first.removed.is_empty() && first.warnings.is_empty());
    // The manifest lists every file written but itself.
    let mut listed = manifest_files(&dir);
    listed.push(MANIFEST.to_string());
    listed.sort();
    assert_eq!(listed, first.files);
    // Files the report did not write, beside and among its own.
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    std::fs::write(dir.join("takes/CF-sin15-5-annotated.svg"), "<svg/>").unwrap();

    // CF-sin15-5 is a take of its own; VFMin-sin10-0.5 leaves VF-sin10-0.5 without a partner,
    // so the sin 10 mm / 0.5 Hz comparison goes too.
    let second_input = without(input, &["CF-sin15-5", "VFMin-sin10-0.5"]);
    let second = run_report(&second_input, &dir).unwrap();
    let expected_gone: Vec<String> = first.files.iter().filter(|f| !second.files.contains(f)).cloned().collect();
    assert_eq!(second.removed, expected_gone);
    for f in [
        "takes/CF-sin15-5-time.svg",
        "takes/CF-sin15-5-loops.svg",
        "takes/CF-sin15-5.html",
        "takes/VFMin-sin10-0.5-time.svg",
        "takes/VFMin-sin10-0.5.html",
        "compare/vmi-sin10-0.5.svg",
        "compare/vmi-sin10-0.5-closeup.svg",
    ] {
        assert!(second.removed.iter().any(|r| r == f), "{f} not removed: {:?}", second.removed);
        assert!(!dir.join(f).exists(), "{f} left behind");
    }
    // The remaining take of the broken-up comparison keeps its own figures.
    assert!(dir.join("takes/VF-sin10-0.5-time.svg").is_file());
    let mut expected_on_disk = second.files.clone();
    expected_on_disk.extend(["notes.txt".to_string(), "takes/CF-sin15-5-annotated.svg".to_string()]);
    expected_on_disk.sort();
    assert_eq!(files_on_disk(&dir), expected_on_disk);
    check_links(&dir, "index.html");
    check_links(&dir, "compare.html");
}

/// A store stand-in that lends the takes of a `ReportInput`, counts loads, and fails on one take.
struct Counting<'a> {
    input: &'a ReportInput,
    loads: Vec<std::sync::atomic::AtomicUsize>,
    fail: Option<usize>,
}

impl TakeSource for Counting<'_> {
    fn take(&self, i: usize) -> Result<std::borrow::Cow<'_, TakeInput>, ReportError> {
        self.loads[i].fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if self.fail == Some(i) {
            return Err(ReportError::Input {
                take_id: self.input.takes[i].record.take_id.clone(),
                message: "unreadable".into(),
            });
        }
        Ok(std::borrow::Cow::Owned(self.input.takes[i].clone()))
    }
}

#[test]
fn each_take_is_loaded_once_and_a_failed_load_keeps_the_manifest_whole() {
    let input = campaign();
    let counting =
        |fail| Counting { input: &input, loads: (0..input.takes.len()).map(|_| Default::default()).collect(), fail };
    let (_k, a) = out_dir("lazy");
    let src = counting(None);
    let lazy = write_report(&input.campaign(), &src, &a).unwrap();
    for (t, n) in input.takes.iter().zip(&src.loads) {
        assert_eq!(n.load(std::sync::atomic::Ordering::SeqCst), 1, "{}", t.record.take_id);
    }
    // Lending or loading: the same report.
    let (_k2, b) = out_dir("lent");
    let lent = run_report(&input, &b).unwrap();
    assert_eq!(lazy, lent);
    for f in &lent.files {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{f}");
    }

    // A take that cannot be read stops the report with its name; the files other takes wrote
    // meanwhile are added to the manifest, so a later report can still clean them up.
    let (_k3, c) = out_dir("fails");
    let bad = input.takes.iter().position(|t| t.record.take_id == "CF-sin8-2").unwrap();
    match write_report(&input.campaign(), &counting(Some(bad)), &c) {
        Err(ReportError::Input { take_id, .. }) => assert_eq!(take_id, "CF-sin8-2"),
        other => panic!("{other:?}"),
    }
    let listed = manifest_files(&c);
    let mut on_disk = files_on_disk(&c);
    on_disk.retain(|f| f != MANIFEST);
    assert_eq!(listed, on_disk);
    assert!(!listed.iter().any(|f| f.starts_with("takes/CF-sin8-2")), "{listed:?}");
    assert!(listed.iter().any(|f| f == "takes/CF-sin3-0.2.html"), "{listed:?}");
    let smaller = without(input.clone(), &["CF-sin3-0.2"]);
    let after = run_report(&smaller, &c).unwrap();
    assert!(after.removed.iter().any(|f| f == "takes/CF-sin3-0.2.html"), "{:?}", after.removed);
    let mut expected = after.files.clone();
    expected.sort();
    assert_eq!(files_on_disk(&c), expected);
}

/// Load the report in headless Debian chromium, screenshot it, check it rendered with every image.
/// Needs `chromium` (installed by .ci/run); run with BENCHPROC_BROWSER=1.
#[test]
fn report_renders_in_a_real_browser() {
    if std::env::var_os("BENCHPROC_BROWSER").is_none() {
        eprintln!("skipped: set BENCHPROC_BROWSER=1 (needs chromium) to run the browser check");
        return;
    }
    let input = campaign();
    let (_k, dir) = out_dir("browser");
    run_report(&input, &dir).unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/browser/check_report.sh");
    // Two pages (each costs two chromium starts): the index and the take page with most figures.
    for page in ["index.html", "takes/Enco-sin10-0.2.html"] {
        let out = std::process::Command::new("bash").arg(&script).arg(dir.join(page)).output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{page}: {text}");
        assert!(text.contains("OK"), "{page}: {text}");
    }
}

/// Timing and size of the report of a thesis-sized campaign (Tables 4.1-4.5, 267 takes, three
/// cycles each). Run with `cargo test --test integration thesis_sized -- --ignored --nocapture`.
#[test]
#[ignore = "timing only"]
fn thesis_sized_campaign_timing() {
    let mut names = Vec::new();
    let amps = [3, 5, 8, 10, 15];
    for f in ["0.05", "0.1", "0.2", "0.5", "1", "2", "5", "10"] {
        for a in amps {
            names.push(format!("CF-sin{a}-{f}"));
            names.push(format!("Enco-sin{a}-{f}"));
        }
    }
    for f in ["0.1", "0.2", "0.3", "0.4", "0.5", "0.6", "0.7", "0.8", "0.9", "1", "2"] {
        for a in amps {
            for c in ["VF", "VFMax", "VFMin"] {
                names.push(format!("{c}-sin{a}-{f}"));
            }
        }
        for a in [10, 15] {
            names.push(format!("VF-tri{a}-{f}"));
        }
    }
    let t0 = std::time::Instant::now();
    let takes: Vec<TakeInput> = names.iter().map(|n| take(n, 3.0, n.starts_with("Enco"))).collect();
    let fits = takes.iter().map(|t| fit(&t.record.run, 1, FitStatus::Ok, &[])).collect();
    let samples: usize = takes.iter().map(|t| t.series.t_s.len()).sum();
    let input = ReportInput { title: "thesis-sized".into(), takes, fits, ..Default::default() };
    let built = t0.elapsed();
    let (_k, dir) = out_dir("thesis");
    let t1 = std::time::Instant::now();
    let sum = run_report(&input, &dir).unwrap();
    let took = t1.elapsed();
    let bytes: u64 = sum.files.iter().map(|f| std::fs::metadata(dir.join(f)).unwrap().len()).sum();
    assert!(sum.skipped.is_empty(), "{:?}", sum.skipped);
    let largest = sum.files.iter().map(|f| (std::fs::metadata(dir.join(f)).unwrap().len(), f)).max().unwrap();
    println!(
        "{} takes, {samples} samples (built in {built:?}); report: {} files, {} figures, {:.1} MB, largest {} ({} kB), in {took:?}",
        names.len(),
        sum.files.len(),
        sum.figures,
        bytes as f64 / 1e6,
        largest.1,
        largest.0 / 1000
    );
}

/// Snapshots (insta) of the Markdown tables and of the run matrix's text layer: any change to
/// what the lab reads shows up as a reviewed diff.
#[test]
fn markdown_and_matrix_snapshots() {
    let input = campaign();
    let (_k, dir) = out_dir("snap");
    run_report(&input, &dir).unwrap();
    let md = std::fs::read_to_string(dir.join("parameters.md")).unwrap();
    let matrix = svg(&dir, "campaign/run-matrix.svg");
    insta::with_settings!({ prepend_module_to_snapshot => false }, {
        insta::assert_snapshot!("report_parameters_md", md);
        insta::assert_snapshot!("report_run_matrix_texts", matrix.texts.join("\n"));
    });
}

/// A CF take of the bench model (model.md) driven through the MTS servo model, with the default
/// load-cell noise, hum and displacement noise: `cycles` of the wave from 1 s into the record.
fn bench_take(p: &benchproc::model::DeviceParams, run: &RunName, cycles: u32, seed: u64) -> TakeSeries {
    use benchproc::model::measurement::{MeasurementParams, NoiseRng};
    use benchproc::model::{Excitation, ServoParams, simulate_bench};
    let rig = RigConstants::default();
    let dt = 1.0 / rig.mts_rate_hz;
    let exc = Excitation {
        wave: run.wave,
        amplitude_m: run.amplitude_mm * 1e-3,
        frequency_hz: run.frequency_hz,
        cycles,
        start_s: 1.0,
    };
    let n = ((exc.end_s() + 1.0) * rig.mts_rate_hz).round() as usize;
    let command = exc.sample(dt, n);
    let s = ServoParams::default().track(&command, dt);
    let resp = simulate_bench(p, &rig, dt, &s);
    let meas = MeasurementParams::default();
    let mut rng = NoiseRng::new(seed);
    let hum_phase = rng.range(0.0, 6.0);
    TakeSeries {
        t_s: (0..n).map(|i| i as f64 * dt).collect(),
        force_n: meas.measure_force(&resp.force_n, dt, hum_phase, &mut rng),
        displacement_m: meas.measure_displacement(&s, &mut rng),
        command_m: Some(command),
        encoder: None,
    }
}

/// NRMSE of the report's model overlay over the fitter's window, for the fit row `row`.
fn overlay_nrmse(row: &FitRow, run: &RunName, series: &TakeSeries) -> f64 {
    use benchproc::report::{load, signal};
    let dt = series.t_s[1] - series.t_s[0];
    let w = signal::fit_window(run, &run.id(), series).unwrap();
    let (model, _) = load::overlay_force(row, &RigConstants::default(), series, dt, Some(&w)).expect("an overlay");
    let resid: Vec<f64> = series.force_n.iter().zip(&model).map(|(f, m)| f - m).collect();
    signal::rms_and_nrmse(&series.force_n, &resid, w.range()).1
}

/// The thesis device of `config` with a load-cell offset of 4 N, and its parameters as a fitted
/// model's (the overlay's floor), with the VMI `sliders` given.
fn thesis_truth(
    config: benchproc::runname::Config,
    sliders: Option<benchproc::fit::vmi::VmiShape>,
) -> (benchproc::model::DeviceParams, benchproc::report::input::FittedModel) {
    let rig = RigConstants::default();
    let truth = benchproc::model::DeviceParams {
        load_cell_offset_n: 4.0,
        ..benchproc::model::DeviceParams::thesis_default(config, &rig)
    };
    let f_total = truth.motor_friction_n + truth.flywheel_friction_n;
    let model = benchproc::report::input::FittedModel {
        b_kg: Some(truth.inertance_kg),
        c_ns_per_m: Some(truth.damping_ns_per_m),
        f_n: Some(f_total),
        flywheel_friction_share: Some(truth.flywheel_friction_n / f_total),
        k_e_n_per_m: Some(truth.series_stiffness_n_per_m),
        backlash_force_mm: Some(2e3 * truth.backlash_half_m),
        sliders,
    };
    (truth, model)
}

/// The fits.parquet row of `run` fitted on `series` alone, as the report reads it back.
fn fitted_row(run: &RunName, series: &TakeSeries) -> FitRow {
    use benchproc::fit::{FitOptions, fit_take, table};
    let rig = RigConstants::default();
    let fit = fit_take(run, 1, &run.id(), series, &rig, &FitOptions::default());
    let df = table::fits_frame(std::slice::from_ref(&fit), rig.transmission_rad_per_m()).unwrap();
    benchproc::report::load::fit_rows(&df).remove(0)
}

#[test]
fn the_overlay_scores_as_the_fit_on_takes_whose_stiffness_and_dead_band_go_unreported() {
    use benchproc::report::input::FittedModel;
    use benchproc::runname::{Config, Wave};
    // The thesis device (k_e 3 MN/m, a 0.2 mm dead band, friction at both bearings) on CF takes
    // (no encoder, so no backlash reported): at 5 mm / 1 Hz b w^2 / k_e = 0.005 leaves k_e
    // unreported too; at 8 mm / 2 Hz k_e is reported.
    let (truth, truth_model) = thesis_truth(Config::CF, None);
    for (amplitude_mm, frequency_hz, unreported) in [
        (5.0, 1.0, &["k_e_unidentifiable", "backlash_unidentifiable"][..]),
        (8.0, 2.0, &["backlash_unidentifiable"][..]),
    ] {
        let run = RunName { config: Config::CF, wave: Wave::Sin, amplitude_mm, frequency_hz };
        let series = bench_take(&truth, &run, 8, 11);
        // The simulation from rest (drawn before and after the window), without the settled cycle.
        let row = FitRow { model_cycle_n: None, ..fitted_row(&run, &series) };
        for flag in unreported {
            assert!(row.flags.iter().any(|f| f == flag), "{}: {:?}", run.id(), row.flags);
        }
        let fit_nrmse = row.nrmse.unwrap();
        let overlay = overlay_nrmse(&row, &run, &series);
        // The same overlay from the reported columns only (a store without the model columns).
        let reported = overlay_nrmse(&FitRow { model: FittedModel::default(), ..row.clone() }, &run, &series);
        // The truth drawn the same way: the floor of this overlay (noise, plus what the drive
        // from rest on the low-passed measured S costs against the fitter's steady state).
        let floor = overlay_nrmse(&FitRow { model: truth_model, ..row.clone() }, &run, &series);
        // NRMSE^2 = (noise^2 + model error^2) / var F. The overlay is the fitter's model, so its
        // error is the fit's own plus at most what the overlay's drive adds, which `floor` bounds
        // (floor^2 >= that cost, noise included): overlay^2 <= fit^2 + floor^2, a factor of at
        // most sqrt(1 + (floor / fit)^2) over the fit's NRMSE.
        let bound = (fit_nrmse.powi(2) + floor.powi(2)).sqrt();
        let msg = format!(
            "{}: overlay {overlay}, from the reported columns {reported}, fit {fit_nrmse}, truth {floor}",
            run.id()
        );
        assert!(overlay <= bound, "{msg}");
        // And it draws the take as well as the truth does, to within 25 %.
        assert!(overlay <= 1.25 * floor, "{msg}");
        // The overlay from the reported columns alone misses by far (rigid or without the dead
        // band and the split): what this test tells apart.
        assert!(reported > 5.0 * bound, "{msg}");
    }
}

#[test]
fn the_overlay_of_a_free_vmi_flywheel_scores_as_the_fit() {
    use benchproc::fit::vmi::VmiShape;
    use benchproc::report::input::FittedModel;
    use benchproc::runname::{Config, Wave};
    // The thesis VF flywheel (model.md: the sliders leave the inner stop at 20 rad/s of flywheel
    // speed and reach the outer one at 60 rad/s) at 8 mm / 2 Hz, whose peak flywheel speed G S'
    // carries them across the tracks every half-cycle.
    let vmi = benchproc::model::VmiParams::thesis_default();
    let g2 = RigConstants::default().transmission_rad_per_m().powi(2);
    let b_at = |gamma: f64| vmi.inertia_kg_m2(gamma) * g2;
    let (truth, truth_model) = thesis_truth(
        Config::VF,
        Some(VmiShape {
            b_min_kg: b_at(vmi.gamma_min_m),
            increment_kg: b_at(vmi.gamma_max_m) - b_at(vmi.gamma_min_m),
            omega_on_rad_s: 20.0,
            omega_full_rad_s: 60.0,
            lag_s: vmi.slider_damping_ns_per_m / vmi.spring_n_per_m,
        }),
    );
    assert_eq!(truth.vmi, Some(vmi.clone()), "the VF flywheel has the default sliders");
    let run = RunName { config: Config::VF, wave: Wave::Sin, amplitude_mm: 8.0, frequency_hz: 2.0 };
    let series = bench_take(&truth, &run, 8, 12);
    // The simulation from rest (drawn before and after the window), without the settled cycle.
    let row = FitRow { model_cycle_n: None, ..fitted_row(&run, &series) };
    assert!(row.model.sliders.is_some(), "{}: the fit's model has no sliders: {:?}", run.id(), row.model);
    let fit_nrmse = row.nrmse.unwrap();
    let overlay = overlay_nrmse(&row, &run, &series);
    // The same model with the sliders locked at the inner stop (what the overlay drew before
    // the store kept the sliders).
    let locked =
        overlay_nrmse(&FitRow { model: FittedModel { sliders: None, ..row.model }, ..row.clone() }, &run, &series);
    let floor = overlay_nrmse(&FitRow { model: truth_model, ..row.clone() }, &run, &series);
    // As in the CF test above: overlay^2 <= fit^2 + floor^2.
    let bound = (fit_nrmse.powi(2) + floor.powi(2)).sqrt();
    let msg = format!("{}: overlay {overlay}, sliders locked {locked}, fit {fit_nrmse}, truth {floor}", run.id());
    assert!(overlay <= bound, "{msg}");
    // Drawn with the sliders locked it misses by far: what this test tells apart.
    assert!(locked > 5.0 * bound, "{msg}");
}

#[test]
fn over_the_window_the_overlay_is_the_fitters_settled_cycle_where_the_start_decides_the_motion() {
    use benchproc::model::bench::simulate_bench_with;
    use benchproc::model::measurement::{MeasurementParams, NoiseRng};
    use benchproc::model::{Excitation, ServoParams};
    use benchproc::report::figures::{TakeData, model_overlay};
    use benchproc::report::{load, signal};
    use benchproc::runname::{Config, Wave};
    // The thesis VFMax flywheel at 5 mm / 0.7 Hz, a take as synth writes it (its step, start and
    // cycles): simulated from rest the model's motion depends on how it starts, and the bench
    // drawn from rest on the low-passed measured drive is not the motion measured. Of three
    // noise draws the fit matched this one (NRMSE 0.014 against 0.08 and 0.13 for the fits of
    // the others, which landed in another motion). At 8 mm / 0.5 Hz the simulation from rest
    // is the motion measured.
    let (truth, _) = thesis_truth(Config::VFMax, None);
    let rig = RigConstants::default();
    let dt = 1.0 / rig.mts_rate_hz;
    for (amplitude_mm, frequency_hz, cycles, sensitive) in [(5.0, 0.7, 28, true), (8.0, 0.5, 20, false)] {
        let run = RunName { config: Config::VFMax, wave: Wave::Sin, amplitude_mm, frequency_hz };
        let exc = Excitation { wave: run.wave, amplitude_m: amplitude_mm * 1e-3, frequency_hz, cycles, start_s: 0.25 };
        let n = ((exc.end_s() + 0.5) * rig.mts_rate_hz).round() as usize;
        let command = exc.sample(dt, n);
        let s = ServoParams::default().track(&command, dt);
        let options = benchproc::synth::take::synthetic_bench_options();
        let clean = simulate_bench_with(&truth, &rig, dt, &s, &options, None).force_n;
        let meas = MeasurementParams::default();
        let mut rng = NoiseRng::new(23);
        let hum_phase = rng.range(0.0, 6.0);
        let series = TakeSeries {
            t_s: (0..n).map(|i| i as f64 * dt).collect(),
            force_n: meas.measure_force(&clean, dt, hum_phase, &mut rng),
            displacement_m: meas.measure_displacement(&s, &mut rng),
            command_m: Some(command),
            encoder: None,
        };
        let row = fitted_row(&run, &series);
        assert!(row.model_cycle_n.is_some(), "{}: no settled cycle in the fit row", run.id());
        let w = signal::fit_window(&run, &run.id(), &series).unwrap();
        let (overlay, departure) = load::overlay_force(&row, &rig, &series, dt, Some(&w)).expect("an overlay");
        let departure = departure.expect("the settled cycle over the window");
        let (from_rest, none) =
            load::overlay_force(&FitRow { model_cycle_n: None, ..row.clone() }, &rig, &series, dt, Some(&w)).unwrap();
        assert_eq!(none, None);
        let nrmse_against = |reference: &[f64], model: &[f64]| {
            let resid: Vec<f64> = reference.iter().zip(model).map(|(f, m)| f - m).collect();
            signal::rms_and_nrmse(reference, &resid, w.range()).1
        };
        let fit_nrmse = row.nrmse.unwrap();
        // Against the noise-free force: the fit's residual is its model error plus independent
        // noise, so the model error is below the fit's NRMSE.
        let overlay_error = nrmse_against(&clean, &overlay);
        let from_rest_error = nrmse_against(&clean, &from_rest);
        let msg = format!(
            "{}: settled cycle {overlay_error}, from rest {from_rest_error}, departure {departure}, fit {fit_nrmse}",
            run.id()
        );
        assert!(overlay_error < fit_nrmse, "{msg}");
        // Outside the window the overlay is the simulation from rest, unchanged.
        assert_eq!(overlay[..w.start], from_rest[..w.start], "{msg}");
        assert_eq!(overlay[w.start + w.len..], from_rest[w.start + w.len..], "{msg}");
        let data = TakeData {
            take_id: &run.id(),
            run,
            series: &series,
            model_force_n: Some(&overlay),
            model_departure_nrmse: Some(departure),
            analysis_window: None,
            fit: Some(&row),
        };
        let caption = model_overlay(&data).unwrap().caption;
        if sensitive {
            // From rest the bench settles into another motion: it misses the measured one by
            // more than five times the fit, and the figure says why.
            assert!(from_rest_error > 5.0 * fit_nrmse && departure > 5.0 * fit_nrmse, "{msg}");
            assert!(caption.contains("sensitive to how it starts"), "{msg}: {caption}");
        } else {
            assert!(from_rest_error < fit_nrmse && departure < 2.0 * fit_nrmse, "{msg}");
            assert!(!caption.contains("sensitive"), "{msg}: {caption}");
        }
    }
}
