//! `benchproc ingest` end to end on a small folder of hand-written files: pairing, repeats,
//! rejections with file and line, SI conversion, the catalog, and incremental reruns.

use std::path::Path;
use std::process::Command;

use benchproc::store::{FileStatus, Store};

use crate::common::bin;

/// An MTS 793 export (English UI, decimal point, CRLF) of `n` rows: time, displacement (mm),
/// force (kN) and displacement command (mm); values are simple closed forms of the row index.
fn mts793(n: usize) -> String {
    let mut s = String::from("MTS793|MPT|ENU|1|0|.|/|:|1|0|0|A\r\n\r\n");
    s.push_str("Data Acquisition\t\t\t\t\t\tTime:\t12.5\tSec\t01/09/2024 13:30:25\r\n");
    s.push_str("Time\tAxial Displacement\tAxial Force\tAxial Displacement Command\r\n");
    s.push_str("Sec\tmm\tkN\tmm\r\n");
    for i in 0..n {
        let t = i as f64 / 1024.0;
        s.push_str(&format!("{t}\t{}\t{}\t{}\r\n", 0.5 * i as f64, -0.25 * i as f64, 0.5 * i as f64 + 0.125));
    }
    s
}

/// A LabVIEW measurement file with one encoder channel in counts, `X_Columns One`.
fn lvm_counts(n: usize) -> String {
    let mut s = String::from(
        "LabVIEW Measurement\t\nWriter_Version\t2\nReader_Version\t2\nSeparator\tTab\nDecimal_Separator\t.\n\
         Multi_Headings\tNo\nX_Columns\tOne\nTime_Pref\tRelative\nOperator\tbench\nDate\t2024/09/01\n\
         Time\t13:30:25.5\n***End_of_Header***\t\n\t\n",
    );
    s.push_str(&format!(
        "Channels\t1\t\nSamples\t{n}\t\nDate\t2024/09/01\t\nTime\t13:30:25.5\t\nY_Unit_Label\tcounts\t\n\
         X_Dimension\tTime\t\nX0\t0.0000000000000000E+0\t\nDelta_X\t0.003333\t\n***End_of_Header***\t\t\n"
    ));
    s.push_str("X_Value\tEncoder\tComment\n");
    for i in 0..n {
        s.push_str(&format!("{:.6}\t{}\n", i as f64 / 300.0, 2 * i));
    }
    s
}

fn write(dir: &Path, rel: &str, content: &[u8]) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, content).unwrap();
}

fn ingest(data: &Path, store: &Path) -> (i32, String, String) {
    let out = Command::new(bin())
        .args(["ingest", data.to_str().unwrap(), "--store", store.to_str().unwrap()])
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn campaign(dir: &Path) {
    write(dir, "mts/CF-sin3-0.05.txt", mts793(40).as_bytes());
    write(dir, "mts/CF-sin3-0.05 (2).txt", mts793(30).as_bytes());
    write(dir, "day2/Enco-sin8-1..txt", mts793(20).as_bytes());
    write(dir, "encoder/Enco-sin8-1.lvm", lvm_counts(25).as_bytes());
    write(dir, "notes-about-the-run.txt", b"just some notes\n");
    let mut bad = mts793(10);
    bad.push_str("0.5\t1.0\tx2\t3.0\r\n");
    write(dir, "mts/VF-sin5-0.5.txt", bad.as_bytes());
    write(dir, "mts/VFMax-sin5-0.5.txt", b"\xEF\xBB\xBF");
    write(dir, "truth.json", b"{}");
}

#[test]
fn a_folder_without_input_files_is_said_so() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    write(&data, "notes.docx", b"not an export");
    let (code, out, err) = ingest(&data, &tmp.path().join("store"));
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(err.contains("no input files here or below (looked for .txt, .dat, .lvm"), "{err}");
    // a folder with an export: no such warning
    write(&data, "CF-sin3-0.05.txt", mts793(40).as_bytes());
    let (_, _, err) = ingest(&data, &tmp.path().join("store"));
    assert!(!err.contains("no input files"), "{err}");
}

#[test]
fn ingest_pairs_converts_rejects_and_reruns_incrementally() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let store_dir = tmp.path().join("store");
    campaign(&data);

    let (code, stdout, stderr) = ingest(&data, &store_dir);
    assert_eq!(code, 1, "some inputs are rejected: exit 1\n{stderr}");
    assert!(stdout.contains("7 new, 0 changed, 0 unchanged, 3 rejected"), "{stdout}");
    // Each rejection names the file, and the malformed one its line (the bad row is line 16).
    assert!(stderr.contains("notes-about-the-run.txt"), "{stderr}");
    let bad_line = stderr.lines().find(|l| l.contains("VF-sin5-0.5.txt")).expect("bad file reported");
    assert!(bad_line.contains(":16"), "line of the bad row named: {bad_line}");
    assert!(stderr.lines().any(|l| l.contains("VFMax-sin5-0.5.txt") && l.contains("rejected")), "{stderr}");
    // The stray trailing dot of `Enco-sin8-1.` is a warning, not a rejection.
    assert!(stderr.lines().any(|l| l.starts_with("warning:") && l.contains("Enco-sin8-1..txt")), "{stderr}");

    let store = Store::open(&store_dir).unwrap();
    let catalog = store.catalog().unwrap();
    assert_eq!(catalog.len(), 7, "truth.json is not a candidate");
    let rejected: Vec<_> =
        catalog.iter().filter(|e| e.status == FileStatus::Rejected).map(|e| e.path.clone()).collect();
    assert_eq!(rejected.len(), 3, "{rejected:?}");

    let takes = store.takes().unwrap();
    let ids: Vec<_> = takes.iter().map(|t| t.take_id.as_str()).collect();
    assert_eq!(ids, ["CF-sin3-0.05", "CF-sin3-0.05_take2", "Enco-sin8-1"]);
    let enco = &takes[2];
    assert!(enco.encoder_path.is_some(), "encoder log paired by run name across folders");

    // SI conversion: row i has t = i/1024 s, S = 0.5 i mm, F = -0.25 i kN, command = 0.5 i + 0.125 mm.
    let s = store.read_take(&takes[0]).unwrap();
    assert_eq!(s.t_s.len(), 40);
    assert!((s.t_s[39] - 39.0 / 1024.0).abs() < 1e-15);
    assert!((s.displacement_m[39] - 0.0195).abs() < 1e-15);
    assert!((s.force_n[39] - -9750.0).abs() < 1e-9);
    assert!((s.command_m.as_ref().unwrap()[39] - 0.019625).abs() < 1e-15);
    let e = store.read_take(enco).unwrap().encoder.unwrap();
    assert_eq!(e.theta_rad.len(), 25);
    // 48 counts at 1024 counts/rev.
    assert!((e.theta_rad[24] - 48.0 * std::f64::consts::TAU / 1024.0).abs() < 1e-12);

    // Nothing changed: nothing parsed again.
    let (code, stdout, _) = ingest(&data, &store_dir);
    assert_eq!(code, 1, "the rejected files are still there");
    assert!(stdout.contains("0 new, 0 changed, 7 unchanged, 3 rejected"), "{stdout}");

    // One changed file, one removed, one fixed.
    write(&data, "mts/CF-sin3-0.05 (2).txt", mts793(35).as_bytes());
    std::fs::remove_file(data.join("notes-about-the-run.txt")).unwrap();
    write(&data, "mts/VF-sin5-0.5.txt", mts793(12).as_bytes());
    let (code, stdout, stderr) = ingest(&data, &store_dir);
    assert!(stdout.contains("0 new, 2 changed, 4 unchanged, 1 rejected, 1 removed"), "{stdout}\n{stderr}");
    assert_eq!(code, 1);
    let store = Store::open(&store_dir).unwrap();
    let takes = store.takes().unwrap();
    assert_eq!(takes.len(), 4);
    let t2 = takes.iter().find(|t| t.take_id == "CF-sin3-0.05_take2").unwrap();
    assert_eq!(store.read_take(t2).unwrap().t_s.len(), 35);
}

#[test]
fn duplicate_take_is_rejected_naming_the_holder() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    write(&data, "a/CF-sin3-1.txt", mts793(20).as_bytes());
    write(&data, "b/cf-SIN3-1.txt", mts793(20).as_bytes());
    let (code, _, stderr) = ingest(&data, &tmp.path().join("store"));
    assert_eq!(code, 1);
    let line = stderr.lines().find(|l| l.contains("b/cf-SIN3-1.txt") && l.starts_with("rejected")).expect(&stderr);
    assert!(line.contains("a/CF-sin3-1.txt"), "{line}");
}

#[test]
fn catalog_parquet_is_a_readable_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    write(&data, "CF-sin3-1.txt", mts793(20).as_bytes());
    let store_dir = tmp.path().join("store");
    let (code, _, stderr) = ingest(&data, &store_dir);
    assert_eq!(code, 0, "{stderr}");
    let store = Store::open(&store_dir).unwrap();
    let df = store.read_parquet("catalog.parquet").unwrap();
    assert_eq!(df.height(), 1);
    let units = df.column("units").unwrap().str().unwrap().get(0).unwrap().to_string();
    assert!(units.contains("Axial Force=kN") && units.contains("Time=Sec"), "{units}");
    assert!(store_dir.join("takes/config=CF/wave=sin/CF-sin3-1.parquet").is_file());
}

#[test]
fn take_files_carry_their_take_id_on_every_row() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let store_dir = tmp.path().join("store");
    campaign(&data);
    ingest(&data, &store_dir);
    let store = Store::open(&store_dir).unwrap();
    let enco = store.takes().unwrap().into_iter().find(|t| t.take_id == "Enco-sin8-1").expect("encoder take");
    let files = [(enco.series_path.clone(), 20), (enco.encoder_path.clone().expect("paired log"), 25)];
    for (rel, rows) in files {
        let df = store.read_parquet(&rel).unwrap();
        let ids = df.column("take_id").unwrap().cast(&polars::prelude::DataType::String).unwrap();
        let ids: Vec<_> = ids.str().unwrap().iter().collect();
        assert_eq!(ids, vec![Some("Enco-sin8-1"); rows], "{rel}");
    }
}
