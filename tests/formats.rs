//! Format readers against the genuine exports in ../shared/formats/real (values read off the files
//! by hand) and against our own small fixtures in fixtures/formats (values known by construction).

use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};

use benchproc::ingest::formats::{Encoding, Layout, LineEnding, ParsedFile, Role, parse_bytes, parse_file};
use benchproc::rig::{ChannelOverrides, RigConfig};
use proptest::prelude::*;

use crate::common::{real_file, root};

fn fixture(name: &str) -> PathBuf {
    root().join("fixtures/formats").join(name)
}

fn parse(p: &Path) -> ParsedFile {
    parse_file(p, &RigConfig::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn names(p: &ParsedFile) -> Vec<&str> {
    p.channels.iter().map(|c| c.name.as_str()).collect()
}
fn units(p: &ParsedFile) -> Vec<&str> {
    p.channels.iter().map(|c| c.unit.as_str()).collect()
}
fn roles(p: &ParsedFile) -> Vec<Role> {
    p.channels.iter().map(|c| c.role).collect()
}
fn col<'a>(p: &'a ParsedFile, name: &str) -> &'a [f64] {
    &p.channels.iter().find(|c| c.name == name).unwrap_or_else(|| panic!("no channel {name}")).values
}
fn first_last(v: &[f64]) -> (f64, f64) {
    (v[0], v[v.len() - 1])
}
fn has_warning(p: &ParsedFile, needle: &str) -> bool {
    p.warnings.iter().any(|w| w.contains(needle))
}
fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-300)
}

// ---------------------------------------------------------------------------------------------
// Real exports
// ---------------------------------------------------------------------------------------------

#[test]
fn mts793_cyclic_enu_decimal_comma() {
    let p = parse(&real_file("mts793-cyclic-ENU-decimal-comma.dat"));
    assert_eq!(p.layout, Layout::Mts793);
    assert_eq!(p.encoding, Encoding::Utf8);
    assert_eq!(p.line_ending, LineEnding::Crlf);
    assert_eq!(p.decimal_separator, ',', "masked signature: inferred from the numbers");
    assert_eq!(p.language, None);
    assert_eq!(p.metadata["signature"], "MTS***|MPT|***|*|*|*|*|*|*|*|*|*");
    assert_eq!(names(&p), ["Time", "Axial Desplazamiento", "Axial Fuerza", "Axial Count"]);
    assert_eq!(units(&p), ["Sec", "mm", "kgf", "segments"]);
    assert_eq!(roles(&p), [Role::Time, Role::Displacement, Role::Force, Role::Other]);
    // 10 `Cyclic Acquisition` blocks of `Points: 51`
    assert_eq!((p.rows, p.blocks), (510, 10));
    let tag_lines: Vec<usize> = p.segments.iter().map(|s| s.line).collect();
    assert_eq!(tag_lines, [3, 60, 117, 174, 231, 288, 345, 402, 459, 516]);
    assert!(p.segments.iter().all(|s| s.rows == 51 && s.label == "Cyclic Acquisition"));
    assert_eq!(p.segments[3].t_start_s, Some(40.002769));
    assert_eq!(first_last(col(&p, "Time")), (10.002768, 100.10043));
    assert_eq!((p.t_start_s, p.t_end_s), (Some(10.002768), Some(100.10043)));
    let s = col(&p, "Axial Desplazamiento");
    assert_eq!(first_last(s), (-0.15401678 * 1e-3, -0.36483389 * 1e-3));
    // kgf -> N with standard gravity; the last line has no line end
    let f = col(&p, "Axial Fuerza");
    assert_eq!(first_last(f), (-8.9147396 * 9.80665, -9.5635424 * 9.80665));
    assert_eq!(f[50], -10.811334 * 9.80665, "last row of block 1 (line 58)");
    assert_eq!(f[51], -8.2331505 * 9.80665, "first row of block 2 (line 65)");
    assert_eq!(first_last(col(&p, "Axial Count")), (198.0, 1999.0));
    // 500 within-block intervals; blocks span 0.097656 (x3), 0.097657 (x6), 0.09766 s
    let rate = p.sample_rate_hz.unwrap();
    assert!(close(rate, 500.0 / (3.0 * 0.097656 + 6.0 * 0.097657 + 0.09766), 1e-9), "{rate}");
    assert!(has_warning(&p, "line 65: the time series is not contiguous: 9 gaps between blocks"), "{:?}", p.warnings);
    assert!(!has_warning(&p, "declares"), "Points: 51 matches every block");
    assert!(p.summary_blocks.is_empty());
}

#[test]
fn mts793_german_latin1_two_blocks() {
    let p = parse(&real_file("mts793-DEU-latin1-two-blocks.dat"));
    assert_eq!(p.layout, Layout::Mts793);
    assert_eq!(p.encoding, Encoding::Latin1);
    assert_eq!(p.line_ending, LineEnding::Lf);
    assert_eq!(p.decimal_separator, ',');
    assert_eq!(p.language.as_deref(), Some("DEU"));
    // the `Bediener Information` section: Latin-1 keys decoded, kept as metadata
    assert_eq!(p.metadata["Länge"], "300,3");
    assert_eq!(p.metadata["Prüfer"], "Kh");
    assert!(p.notes.iter().any(|n| n.starts_with("lines 3-11: section `Bediener Information`")), "{:?}", p.notes);
    assert_eq!(
        names(&p),
        ["Datum", "Laufzeit", "Ch 1 Kraft Sollwert", "Ch 1 Kraft", "Ch 1 Weg", "1944 B", "1281068", "2157"]
    );
    assert_eq!(units(&p), ["d", "s", "kN", "kN", "mm", "mm", "mm", "mm"]);
    use Role::*;
    assert_eq!(roles(&p), [Other, Time, Command, Force, Displacement, Other, Other, Other]);
    // lines 16..=587 of the first `Datenerfassung` block
    assert_eq!((p.rows, p.blocks), (572, 1));
    assert_eq!(p.segments[0].line, 13);
    assert!(col(&p, "Datum").iter().all(|&d| d == 41883.0), "day-unit date column kept raw");
    assert_eq!(first_last(col(&p, "Laufzeit")), (34.306641, 319.80664));
    assert_eq!(first_last(col(&p, "Ch 1 Kraft")), (-1.0232348 * 1e3, 0.7769894 * 1e3));
    assert_eq!(first_last(col(&p, "Ch 1 Kraft Sollwert")), (-1e3, 0.0));
    assert_eq!(first_last(col(&p, "Ch 1 Weg")), (-5.6224585 * 1e-3, 2.712491 * 1e-3));
    assert_eq!(col(&p, "2157")[0], -0.79244101 * 1e-3);
    assert!(close(p.sample_rate_hz.unwrap(), 571.0 / (319.80664 - 34.306641), 1e-12));
    // the second block: 5 channels, no time column, 2 rows: kept out
    assert_eq!(p.summary_blocks.len(), 1);
    let sb = &p.summary_blocks[0];
    assert_eq!((sb.line, sb.rows, sb.label.as_str()), (589, 2, "Datenerfassung"));
    let sb_names: Vec<&str> = sb.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(sb_names, ["Ch 1 Kraft", "Ch 1 W2TK Mittel", "1944 A", "1944 B", "1281068"]);
    assert_eq!(sb.channels[1].values, [0.00018613027, 1.4942721e-05], "`1,4942721e-05`");
    assert_eq!(sb.channels[0].values, [0.80352277, -147.20456]);
    assert!(has_warning(&p, "line 589: block `Datenerfassung` (5 channels"), "{:?}", p.warnings);
}

#[test]
fn testsuite_bom_time_last() {
    let p = parse(&real_file("testsuite-timed-bom.txt"));
    assert_eq!(p.layout, Layout::TestSuite);
    assert_eq!(p.encoding, Encoding::Utf8Bom);
    assert_eq!(p.line_ending, LineEnding::Lf);
    assert_eq!(p.decimal_separator, '.');
    assert_eq!(names(&p), ["Crosshead", "Load", "Time"], "trailing spaces removed");
    assert_eq!(units(&p), ["mm", "N", "sec"]);
    assert_eq!(roles(&p), [Role::Displacement, Role::Force, Role::Time]);
    assert_eq!(p.metadata["Test Run"], "Test Run 4");
    assert_eq!(p.metadata["Test"], "20230724_double compression_v3 3");
    assert_eq!(p.metadata["Date"], "10/23/2023 6:34:58 PM");
    assert!(p.metadata["File Path"].contains("DAQ- Crosshead, … - (Timed).txt"));
    // lines 9..=707
    assert_eq!((p.rows, p.blocks), (699, 1));
    assert_eq!(first_last(col(&p, "Time")), (81.9909973144531, 88.9710006713867));
    assert_eq!(first_last(col(&p, "Crosshead")), (-2.53648171201348e-3, -2.15971400029957e-3));
    assert_eq!(first_last(col(&p, "Load")), (-3.9519745769212E-05, 0.0968103632330894));
    // float32 time stamps step by 0.0100021 / 0.0099945: the rate is still 100 Hz
    assert!(close(p.sample_rate_hz.unwrap(), 698.0 / (88.9710006713867 - 81.9909973144531), 1e-9));
    assert!((p.sample_rate_hz.unwrap() - 100.0).abs() < 1e-4);
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
}

#[test]
fn lvm_short_decimal_comma_no_x_column() {
    let p = parse(&real_file("labview-short.lvm"));
    assert_eq!(p.layout, Layout::Lvm);
    assert_eq!(p.encoding, Encoding::Utf8);
    assert_eq!(p.decimal_separator, ',');
    assert_eq!(p.metadata["X_Columns"], "No");
    assert_eq!(names(&p), ["X_Value", "Excitation (Trigger)", "Response (Trigger)"]);
    assert_eq!(units(&p), ["s", "Newtons", "m/s^2"]);
    assert_eq!(roles(&p), [Role::Time, Role::Force, Role::Other]);
    assert_eq!((p.rows, p.blocks), (10, 1));
    // time = X0 + i * Delta_X = i * 3,906250E-5
    let t = col(&p, "X_Value");
    for (i, &ti) in t.iter().enumerate() {
        assert_eq!(ti, i as f64 * 3.90625e-5);
    }
    assert_eq!(first_last(col(&p, "Excitation (Trigger)")), (0.914018, 0.680572));
    assert_eq!(first_last(col(&p, "Response (Trigger)")), (1.204792, 1.212775), "last line has no line end");
    assert_eq!(p.sample_rate_hz, Some(25600.0));
    assert_eq!(p.t_end_s, Some(9.0 * 3.90625e-5));
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
}

#[test]
fn lvm_latin1_with_comments() {
    let p = parse(&real_file("labview-with_comments.lvm"));
    assert_eq!(p.encoding, Encoding::Latin1);
    assert_eq!(p.decimal_separator, '.');
    assert_eq!(names(&p), ["X_Value", "Pressão ABS. (MPa)", "Temperatura (°C)", "Volume (ml)"]);
    assert_eq!(units(&p), ["s", "MPa", "°C", "ml"]);
    assert_eq!(roles(&p), [Role::Time, Role::Other, Role::Other, Role::Other]);
    assert_eq!(p.rows, 9);
    assert_eq!(first_last(col(&p, "X_Value")), (0.0, 9.723275));
    assert_eq!(first_last(col(&p, "Pressão ABS. (MPa)")), (1.833787, 1.717152));
    assert_eq!(first_last(col(&p, "Volume (ml)")), (0.0, 89.8217));
    assert!(has_warning(&p, "line 14: block `segment 1` declares 1 rows"), "{:?}", p.warnings);
    assert!(
        p.notes.iter().any(|n| n.contains("holds text on 9 of 9 rows")
            && n.contains("`LOST COMMUNICATION` x3")
            && n.contains("`OK` x6")),
        "{:?}",
        p.notes
    );
    // irregular logger: median interval 0.8982605 s; intervals within ±50 %: 0.879519, 0.917002, 0.989526
    assert!(close(p.sample_rate_hz.unwrap(), 3.0 / (0.879519 + 0.917002 + 0.989526), 1e-9));
}

#[test]
fn lvm_092_without_decimal_separator() {
    let p = parse(&real_file("labview-no_decimal_separator.lvm"));
    assert_eq!(p.metadata["Writer_Version"], "0.92");
    assert_eq!(p.metadata["Time"], "09:54:07,284627", "header time with a comma");
    assert_eq!(p.decimal_separator, '.', "data with points");
    assert!(p.notes.iter().any(|n| n.contains("no Decimal_Separator key")), "{:?}", p.notes);
    assert!(p.notes.iter().any(|n| n.contains("2 time columns identical to the first dropped")), "{:?}", p.notes);
    assert_eq!(names(&p), ["X_Value", "ax", "ay", "az"]);
    assert_eq!(units(&p), ["s", "g", "g", "g"]);
    assert_eq!(p.rows, 4);
    assert_eq!(col(&p, "X_Value"), [0.0, 0.00025, 0.0005, 0.00075]);
    assert_eq!(first_last(col(&p, "ax")), (-0.008807, 0.059248));
    assert_eq!(first_last(col(&p, "az")), (0.021503, -0.009433));
    assert!(close(p.sample_rate_hz.unwrap(), 4000.0, 1e-9));
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
}

#[test]
fn lvm_multi_time_columns() {
    let p = parse(&real_file("labview-multi_time_column.lvm"));
    assert_eq!(p.metadata["X_Columns"], "Multi");
    assert_eq!(names(&p), ["X_Value", "Voltage", "Acceleration"]);
    assert_eq!(units(&p), ["s", "Volts", "g"]);
    assert_eq!(roles(&p), [Role::Time, Role::Other, Role::Other]);
    assert_eq!(p.rows, 3);
    assert_eq!(col(&p, "X_Value"), [0.0, 1.953125e-5, 3.90625e-5]);
    assert_eq!(col(&p, "Voltage"), [-0.035229, -0.034882, -0.034191]);
    assert_eq!(first_last(col(&p, "Acceleration")), (0.532608, 0.467541));
    assert_eq!(p.sample_rate_hz, Some(51200.0));
    assert!(has_warning(&p, "declares 51200 rows (`Points`/`Samples`) but holds 3"), "{:?}", p.warnings);
    assert!(p.notes.iter().any(|n| n.contains("1 time column identical to the first dropped")));
}

#[test]
fn rig_overrides_win_over_units_and_names() {
    let rig = RigConfig {
        channels: ChannelOverrides {
            force: Some("Ch 1 Kraft Sollwert".into()),
            displacement: Some(" 1944 B ".into()),
            ..Default::default()
        },
        ..Default::default()
    };
    let p = parse_file(&real_file("mts793-DEU-latin1-two-blocks.dat"), &rig).unwrap();
    use Role::*;
    assert_eq!(roles(&p), [Other, Time, Force, Other, Other, Displacement, Other, Other]);
    assert_eq!(col(&p, "1944 B")[0], 0.085229494e-3);
}

#[test]
fn inspect_json_has_the_agreed_fields() {
    let p = parse(&real_file("mts793-DEU-latin1-two-blocks.dat"));
    let v = serde_json::to_value(&p).unwrap();
    assert_eq!(v["layout"], "mts793");
    assert_eq!(v["encoding"], "latin1");
    assert_eq!(v["decimal_separator"], ",");
    assert_eq!(v["rows"], 572);
    assert_eq!(v["blocks"], 1);
    assert_eq!(v["sample_rate_hz"].as_f64().unwrap(), p.sample_rate_hz.unwrap());
    assert_eq!(v["t_start_s"], 34.306641);
    assert_eq!(v["t_end_s"], 319.80664);
    assert_eq!(v["channels"][4]["name"], "Ch 1 Weg");
    assert_eq!(v["channels"][4]["unit"], "mm");
    assert_eq!(v["channels"][4]["role"], "displacement");
    assert!(v["channels"][4].get("values").is_none(), "samples are not in the JSON");
    assert!(v["warnings"].as_array().unwrap()[0].as_str().unwrap().starts_with("line 589:"));
    assert_eq!(v["summary_blocks"][0]["rows"], 2);
}

#[test]
fn inspect_prints_the_notes_as_well_as_the_warnings() {
    // a quoted TestSuite CSV: its note (quotes removed) is shown
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.csv");
    std::fs::write(
        &file,
        "\"Test: T\"\n\"Time\";\"Force\";\"Crosshead\"\n\"sec\";\"kN\";\"mm\"\n\"0\";\"1,5\";\"2\"\n\"0,5\";\"1,25\";\"2,5\"\n",
    )
    .unwrap();
    let out = std::process::Command::new(crate::common::bin()).arg("inspect").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("  layout test_suite, encoding utf8, decimal separator `,`\n"), "{text}");
    assert!(
        text.contains("  note: the fields are in double quotes (a TestSuite or Bluehill CSV export): quotes removed\n"),
        "{text}"
    );
}

#[test]
fn inspect_reads_several_files_and_names_the_ones_it_cannot() {
    let good = real_file("labview-short.lvm");
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "Time (s)\tForce [kN]\n0\t1\n0.5\tx\n").unwrap();
    let run = |args: &[&std::ffi::OsStr]| std::process::Command::new(crate::common::bin()).args(args).output().unwrap();
    let out = run(&["inspect".as_ref(), good.as_os_str(), bad.as_os_str()]);
    assert_eq!(out.status.code(), Some(1));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.starts_with(&format!("{}\n  layout lvm,", good.display())), "{stdout}");
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(stderr.contains(&format!("{}:3:", bad.display())), "{stderr}");
    // JSON: an array, the file that cannot be read as its path and error
    let out = run(&["--json".as_ref(), "inspect".as_ref(), good.as_os_str(), bad.as_os_str()]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v[0]["path"], good.display().to_string());
    assert_eq!(v[0]["layout"], "lvm");
    assert_eq!(v[1]["path"], bad.display().to_string());
    assert!(v[1]["error"].as_str().unwrap().contains(":3:"), "{v}");
    // a folder is not a file: a usage error saying what to do
    let out = run(&["inspect".as_ref(), dir.path().as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8(out.stderr).unwrap().contains("is a folder: inspect reads files"));
}

#[test]
fn every_real_file_parses() {
    let mut n = 0;
    for f in std::fs::read_dir(real_file("")).unwrap() {
        let p = f.unwrap().path();
        let parsed = parse_file(&p, &RigConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        assert!(parsed.rows > 0 && parsed.channel(Role::Time).is_some(), "{}", p.display());
        n += 1;
    }
    assert_eq!(n, 7);
}

// ---------------------------------------------------------------------------------------------
// Our fixtures
// ---------------------------------------------------------------------------------------------

#[test]
fn mts793_our_channels() {
    let p = parse(&fixture("mts793-ours-CF-sin3-0.05.txt"));
    assert_eq!((p.layout, p.line_ending, p.decimal_separator), (Layout::Mts793, LineEnding::Crlf, '.'));
    assert_eq!(p.language.as_deref(), Some("ENU"));
    assert_eq!(names(&p), ["Time", "Displacement", "Force", "Displacement Command"]);
    assert_eq!(roles(&p), [Role::Time, Role::Displacement, Role::Force, Role::Command]);
    assert_eq!(p.channels[3].si_unit, "m");
    // 96 rows with the header repeated before rows 32 and 64: still one block
    assert_eq!((p.rows, p.blocks), (96, 1));
    // time printed with 9 significant digits: the last row says 0.0463867188 s (95/2048 s)
    assert_eq!(p.t_end_s, Some(0.0463867188));
    assert!(close(p.sample_rate_hz.unwrap(), 95.0 / 0.0463867188, 1e-12));
    let t = col(&p, "Time");
    let s = col(&p, "Displacement");
    let f = col(&p, "Force");
    for i in 0..96 {
        // t = i/2048 s printed with 9 significant digits (< 0.05 s: within 5e-11 s)
        let t_exact = i as f64 / 2048.0;
        assert!((t[i] - t_exact).abs() <= 5.000001e-11, "row {i}");
        // S = 3 mm sin(2 pi 0.05 Hz t), F = 0.5 kN + 0.25 kN/mm S, printed with 8 digits
        let s_mm = 3.0 * (TAU * 0.05 * t_exact).sin();
        assert!((s[i] - s_mm * 1e-3).abs() < 1e-12, "row {i}");
        assert!((f[i] - (0.5 + 0.25 * s_mm) * 1e3).abs() < 1e-4, "row {i}");
    }
    assert!(p.warnings.is_empty(), "{:?}", p.warnings);
}

#[test]
fn lvm_encoder_counts_segments_zero_samples() {
    let p = parse(&fixture("lvm-encoder-counts.lvm"));
    assert_eq!(p.layout, Layout::Lvm);
    assert_eq!(names(&p), ["X_Value", "Encoder"]);
    assert_eq!(roles(&p), [Role::Time, Role::EncoderAngle]);
    assert_eq!(p.channels[1].unit, "counts");
    assert_eq!(p.channels[1].si_unit, "rad");
    assert_eq!((p.rows, p.blocks), (9, 3));
    assert_eq!(p.segments.iter().map(|s| s.rows).collect::<Vec<_>>(), [5, 0, 4]);
    assert!(p.notes.iter().any(|n| n.contains("segment 2 holds no rows")));
    let counts = [0.0, 1.0, 3.0, 6.0, 10.0, 15.0, 21.0, 28.0, 36.0];
    let theta = col(&p, "Encoder");
    let t = col(&p, "X_Value");
    for i in 0..9 {
        assert_eq!(theta[i], counts[i] * (TAU / 1024.0));
        let expect_t = if i < 5 { i as f64 * 3.333333e-3 } else { 1.6666667e-2 + (i - 5) as f64 * 3.333333e-3 };
        assert_eq!(t[i], expect_t, "X0 + i * Delta_X, row {i}");
    }
    assert!(close(p.sample_rate_hz.unwrap(), 1.0 / 3.333333e-3, 1e-6));
}

#[test]
fn headerless_encoder_text_counts_and_degrees() {
    let counts = [0.0, 2.0, 5.0, 9.0, 14.0, 20.0, 27.0];
    let p = parse(&fixture("encoder-counts.txt"));
    assert_eq!(p.layout, Layout::EncoderText);
    assert_eq!(roles(&p), [Role::Time, Role::EncoderAngle]);
    assert_eq!(units(&p), ["s", "counts"]);
    assert!(p.notes.iter().any(|n| n.contains("encoder counts")), "{:?}", p.notes);
    assert_eq!(col(&p, "Angle"), counts.map(|c| c * (TAU / 1024.0)));
    assert!(close(p.sample_rate_hz.unwrap(), 300.0, 1e-6));

    let p = parse(&fixture("encoder-degrees.txt"));
    assert_eq!(p.line_ending, LineEnding::Crlf);
    assert_eq!(units(&p), ["s", "deg"]);
    for (th, c) in col(&p, "Angle").iter().zip(counts) {
        // printed with 6 decimals of a degree
        assert!((th - c * TAU / 1024.0).abs() <= 0.5e-6 * PI / 180.0 + 1e-15, "{th} vs {c} counts");
    }
    // the rig setting wins over the values
    let rig = RigConfig { encoder_angle_unit: benchproc::rig::EncoderAngleUnit::Counts, ..Default::default() };
    let p = parse_file(&fixture("encoder-degrees.txt"), &rig).unwrap();
    assert_eq!(col(&p, "Angle")[1], 0.703125 * TAU / 1024.0);
}

#[test]
fn plain_semicolon_decimal_comma_cp1252() {
    let p = parse(&fixture("plain-semicolon-decimal-comma.csv"));
    assert_eq!(p.layout, Layout::Plain);
    assert_eq!((p.encoding, p.line_ending, p.decimal_separator), (Encoding::Latin1, LineEnding::Crlf, ','));
    assert_eq!(names(&p), ["Zeit (s)", "Weg (mm)", "Prüfkraft [kN]", "Sollwert Weg (mm)"]);
    assert_eq!(units(&p), ["s", "mm", "kN", "mm"]);
    assert_eq!(roles(&p), [Role::Time, Role::Displacement, Role::Force, Role::Command]);
    assert_eq!(p.rows, 8);
    assert_eq!(first_last(col(&p, "Weg (mm)")), (0.0, 10.5e-3));
    assert_eq!(first_last(col(&p, "Prüfkraft [kN]")), (-0.0, -875.0));
    assert_eq!(p.sample_rate_hz, Some(2048.0));
}

#[test]
fn bad_row_names_its_line_and_token() {
    let path = fixture("mts793-bad-row-line12.txt");
    let e = parse_file(&path, &RigConfig::default()).unwrap_err();
    assert_eq!(e.line, Some(12));
    assert_eq!(e.message, "expected 4 numeric fields separated by tabs, decimal comma, found `10,0x2` in field 1");
    assert!(e.to_string().ends_with("mts793-bad-row-line12.txt:12: expected 4 numeric fields separated by tabs, decimal comma, found `10,0x2` in field 1"));
}

#[test]
fn truncated_last_row_dropped_with_warning() {
    let p = parse(&fixture("mts793-truncated-last-row.txt"));
    assert_eq!(p.rows, 2);
    assert!(has_warning(&p, "line 8: last row is incomplete (`0.0009765625\\t1`)"), "{:?}", p.warnings);
    assert_eq!(col(&p, "Force"), [1250.0, 1500.0]);
}

#[test]
fn bom_only_and_empty_files_are_errors() {
    let e = parse_file(&fixture("bom-only.txt"), &RigConfig::default()).unwrap_err();
    assert_eq!(e.line, None);
    assert_eq!(e.message, "empty file: it holds only a UTF-8 byte-order mark, no header and no data");
    assert!(e.to_string().contains("bom-only.txt: empty file"));
    let e = parse_bytes(Path::new("x"), b"", &RigConfig::default()).unwrap_err();
    assert_eq!(e.message, "empty file: no header and no data");
    let e = parse_bytes(Path::new("x"), b"\x00\x01\x02garbage", &RigConfig::default()).unwrap_err();
    assert!(e.message.starts_with("not a text file"), "{}", e.message);
}

// ---------------------------------------------------------------------------------------------
// Robustness: never panic
// ---------------------------------------------------------------------------------------------

fn real_bytes() -> Vec<Vec<u8>> {
    let mut v: Vec<(PathBuf, Vec<u8>)> = std::fs::read_dir(real_file(""))
        .unwrap()
        .map(|f| {
            let p = f.unwrap().path();
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    v.sort();
    v.into_iter().map(|x| x.1).collect()
}

#[derive(Debug, Clone)]
enum Mutation {
    Set(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Truncate(usize),
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match *m {
        Mutation::Set(i, b) => {
            if !bytes.is_empty() {
                bytes[i % n] = b;
            }
        }
        Mutation::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), b),
        Mutation::Delete(i) => {
            if !bytes.is_empty() {
                bytes.remove(i % n);
            }
        }
        Mutation::Truncate(i) => bytes.truncate(i % n),
    }
}

fn mutation() -> impl Strategy<Value = Mutation> {
    // bytes that matter to the readers, and any byte
    let b = prop_oneof![
        Just(b'\t'),
        Just(b'\n'),
        Just(b'\r'),
        Just(b','),
        Just(b'.'),
        Just(b'-'),
        Just(b'e'),
        Just(b'|'),
        Just(b'*'),
        any::<u8>()
    ];
    prop_oneof![
        (any::<usize>(), b.clone()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), b).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<usize>().prop_map(Mutation::Delete),
        any::<usize>().prop_map(Mutation::Truncate),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = parse_bytes(Path::new("fuzz"), &bytes, &RigConfig::default());
    }

    #[test]
    fn mutated_real_files_never_panic(file in 0usize..7, muts in proptest::collection::vec(mutation(), 1..6)) {
        let mut bytes = real_bytes().swap_remove(file);
        for m in &muts {
            apply(&mut bytes, m);
        }
        match parse_bytes(Path::new("fuzz"), &bytes, &RigConfig::default()) {
            Ok(p) => {
                prop_assert!(p.channels.iter().all(|c| c.values.len() == p.rows));
            }
            Err(e) => prop_assert!(!e.message.is_empty()),
        }
    }

    /// Tables of numbers, quoted words and empty fields under a names row: read (every channel
    /// as long as the rows) or refused with a message, never a panic.
    #[test]
    fn tables_with_text_fields_never_panic(
        sep in prop_oneof![Just(","), Just(";"), Just("\t")],
        kinds in proptest::collection::vec(0u8..4, 2..6),
        rows in 1usize..60,
        seed in any::<u64>(),
    ) {
        let mut s: String = kinds.iter().enumerate().map(|(k, _)| format!("\"c{k} (s)\"")).collect::<Vec<_>>().join(sep);
        s.push('\n');
        let mut x = seed | 1;
        for r in 0..rows {
            let fields: Vec<String> = kinds
                .iter()
                .map(|&kind| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    match (kind, x % 7) {
                        (_, 0) => String::new(),
                        (0, _) => format!("{r}.5"),
                        (1, _) => format!("{}", (x % 1000) as f64 / 8.0),
                        (2, _) => "\"Qualified\"".into(),
                        _ => format!("\"E-{}\"", x % 20),
                    }
                })
                .collect();
            s.push_str(&fields.join(sep));
            s.push('\n');
        }
        match parse_bytes(Path::new("t.csv"), s.as_bytes(), &RigConfig::default()) {
            Ok(p) => prop_assert!(p.channels.iter().all(|c| c.values.len() == p.rows)),
            Err(e) => prop_assert!(!e.message.is_empty()),
        }
    }

    /// Any finite numbers written with `.` or `,` (shortest round-trip form, exponents too)
    /// come back bit for bit.
    #[test]
    fn mts793_numbers_round_trip(rows in proptest::collection::vec(any::<f64>(), 1..40), comma in any::<bool>()) {
        let mut s = String::from("MTS793|MPT|DEU|1|2|,|.|:|49|1|1|A\n\nDatenerfassung\tZeit:\t1\ts\nZeit\tKraft\ns\tN\n");
        let mut t = 0.0f64;
        let mut expect = Vec::new();
        for x in &rows {
            let x = if x.is_finite() { *x } else { 1.5 };
            t += 1.0 / 1024.0;
            let line = format!("{t:?}\t{}\n", if x.abs() > 1e15 || (x != 0.0 && x.abs() < 1e-5) { format!("{x:e}") } else { format!("{x:?}") });
            s.push_str(&if comma { line.replace('.', ",") } else { line });
            expect.push(x);
        }
        if !comma {
            s = s.replacen("|,|", "|.|", 1);
        }
        let p = parse_bytes(Path::new("rt"), s.as_bytes(), &RigConfig::default()).unwrap();
        prop_assert_eq!(p.rows, rows.len());
        let got: Vec<u64> = p.channel(Role::Force).unwrap().values.iter().map(|v| v.to_bits()).collect();
        let want: Vec<u64> = expect.iter().map(|v| v.to_bits()).collect();
        prop_assert_eq!(got, want);
    }
}

// ---------------------------------------------------------------------------------------------
// Speed
// ---------------------------------------------------------------------------------------------

/// Throughput of the MTS 793 reader on ~40 MB of our channels at 2048 Hz (decimal comma).
/// Run: `cargo test --test integration mts793_throughput -- --ignored --nocapture`
/// (add `--release` for the release figure).
#[test]
#[ignore]
fn mts793_throughput() {
    let mut s = String::from(
        "MTS793|MPT|DEU|1|2|,|.|:|49|1|1|A\r\n\r\nDatenerfassung\t\t\t\t\t\tZeit:\t1,0\ts\t01.09.2014\r\n",
    );
    s.push_str("Zeit\tWeg\tKraft\tSollwert Weg\t\t\r\ns\tmm\tkN\tmm\t\t\r\n");
    let mut i = 0u64;
    while s.len() < 40_000_000 {
        let t = i as f64 / 2048.0;
        let x = 3.0 * (TAU * 2.0 * t).sin();
        let f = 0.5 + 1.25 * (TAU * 2.0 * t).cos();
        s.push_str(
            &format!("{:.8}\t{:.7}\t{:.7}\t{:.7}\t\t\r\n", t as f32, x as f32, f as f32, x as f32).replace('.', ","),
        );
        i += 1;
    }
    let bytes = s.into_bytes();
    let rig = RigConfig::default();
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let t0 = std::time::Instant::now();
        let p = parse_bytes(Path::new("bench"), &bytes, &rig).unwrap();
        best = best.min(t0.elapsed().as_secs_f64());
        assert_eq!(p.rows as u64, i);
    }
    println!(
        "mts793: {:.1} MB in {:.3} s = {:.0} MB/s ({} rows)",
        bytes.len() as f64 / 1e6,
        best,
        bytes.len() as f64 / 1e6 / best,
        i
    );
}
