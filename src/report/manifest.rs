//! The list of files a report wrote, kept in its output folder, so the next report deletes the
//! ones it no longer writes (figures of a take gone from the store) and never any other file.

use std::path::{Component, Path};

/// Name of the manifest in the output folder.
pub const MANIFEST: &str = "report-files.json";

const SCHEMA: &str = "benchproc-report-files/1";

/// Extensions of the files a report writes; a manifest entry with any other is never deleted.
const WRITTEN_KINDS: [&str; 4] = ["svg", "html", "csv", "md"];

#[derive(serde::Serialize, serde::Deserialize)]
struct Manifest {
    schema: String,
    /// Paths relative to the output folder, `/`-separated, sorted.
    files: Vec<String>,
}

/// The manifest's text for `files` (sorted by the caller): one path a line, deterministic.
pub fn render(files: &[String]) -> String {
    let m = Manifest { schema: SCHEMA.to_string(), files: files.to_vec() };
    let mut s = serde_json::to_string_pretty(&m).expect("a list of strings serialises");
    s.push('\n');
    s
}

/// The files the previous report listed; empty when there is no manifest (a folder never
/// reported into, or written before manifests existed). A manifest that cannot be read is an
/// error message naming it (the caller then deletes nothing).
pub fn read(out_dir: &Path) -> Result<Vec<String>, String> {
    let path = out_dir.join(MANIFEST);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(format!("{}: {e}; no stale file deleted", path.display())),
    };
    match serde_json::from_str::<Manifest>(&text) {
        Ok(m) if m.schema == SCHEMA => Ok(m.files),
        Ok(m) => Err(format!("{}: schema `{}`, expected `{SCHEMA}`; no stale file deleted", path.display(), m.schema)),
        Err(e) => Err(format!(
            "{}, line {}: {e} (expected {{\"schema\": \"{SCHEMA}\", \"files\": [...]}}); no stale file deleted",
            path.display(),
            e.line()
        )),
    }
}

/// Whether a manifest entry is something the report could have written: a relative path
/// inside the folder (no `..`, no root) to a figure, page or table.
fn deletable(rel: &str) -> bool {
    let p = Path::new(rel);
    !rel.is_empty()
        && rel != MANIFEST
        && p.components().all(|c| matches!(c, Component::Normal(_)))
        && p.extension().and_then(|e| e.to_str()).is_some_and(|e| WRITTEN_KINDS.contains(&e))
}

/// Delete the files of `before` that are not in `now` (sorted), and folders they leave empty;
/// returns the files deleted and a message for each that could not be.
pub fn remove_stale(out_dir: &Path, before: &[String], now: &[String]) -> (Vec<String>, Vec<String>) {
    let mut removed = Vec::new();
    let mut problems = Vec::new();
    let mut stale: Vec<&String> = before.iter().filter(|f| now.binary_search(f).is_err()).collect();
    stale.sort();
    stale.dedup();
    for rel in stale {
        if !deletable(rel) {
            problems.push(format!("{MANIFEST}: `{rel}` is not a file the report writes; left alone"));
            continue;
        }
        let path = out_dir.join(rel);
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.is_file() => {}
            // Gone already, or replaced by something that is not a plain file: leave it.
            _ => continue,
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                removed.push(rel.clone());
                // Folders the report made (takes/, compare/) go once empty; remove_dir refuses
                // a folder that still holds anything.
                let mut dir = path.parent();
                while let Some(d) = dir {
                    if d == out_dir || std::fs::remove_dir(d).is_err() {
                        break;
                    }
                    dir = d.parent();
                }
            }
            Err(e) => problems.push(format!("cannot delete stale {}: {e}", path.display())),
        }
    }
    (removed, problems)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_relative_report_files_are_deletable() {
        for ok in ["index.html", "takes/CF-sin3-0.05-time.svg", "parameters.csv", "parameters.md"] {
            assert!(deletable(ok), "{ok}");
        }
        for bad in ["", MANIFEST, "../x.svg", "/etc/x.html", "takes/../../x.svg", "notes.txt", "takes"] {
            assert!(!deletable(bad), "{bad}");
        }
    }

    #[test]
    fn stale_files_go_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("takes")).unwrap();
        std::fs::create_dir_all(d.join("old")).unwrap();
        for f in ["index.html", "takes/a.svg", "takes/b.svg", "old/gone.svg", "mine.svg", "notes.txt"] {
            std::fs::write(d.join(f), "x").unwrap();
        }
        let before: Vec<String> =
            ["index.html", "takes/a.svg", "takes/b.svg", "old/gone.svg", "../outside.svg"].map(String::from).to_vec();
        let now: Vec<String> = ["index.html", "takes/a.svg"].map(String::from).to_vec();
        let (removed, problems) = remove_stale(d, &before, &now);
        assert_eq!(removed, vec!["old/gone.svg".to_string(), "takes/b.svg".to_string()]);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("../outside.svg"), "{problems:?}");
        assert!(d.join("index.html").is_file() && d.join("takes/a.svg").is_file());
        // Files the report never listed stay, and so does a folder still holding one.
        assert!(d.join("mine.svg").is_file() && d.join("notes.txt").is_file());
        assert!(!d.join("old").exists(), "the emptied folder was left behind");
        assert!(!d.join("takes/b.svg").exists());
    }

    #[test]
    fn manifest_round_trips_and_bad_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read(dir.path()).unwrap(), Vec::<String>::new());
        let files = vec!["index.html".to_string(), "takes/a.svg".to_string()];
        std::fs::write(dir.path().join(MANIFEST), render(&files)).unwrap();
        assert_eq!(read(dir.path()).unwrap(), files);
        std::fs::write(
            dir.path().join(MANIFEST),
            "{\n  \"schema\": \"benchproc-report-files/1\",\n  \"files\": [1]\n}\n",
        )
        .unwrap();
        let e = read(dir.path()).unwrap_err();
        assert!(e.contains(MANIFEST) && e.contains("line 3") && e.contains("no stale file deleted"), "{e}");
        std::fs::write(dir.path().join(MANIFEST), "{\"schema\": \"other/2\", \"files\": []}").unwrap();
        let e = read(dir.path()).unwrap_err();
        assert!(e.contains("schema `other/2`"), "{e}");
    }
}
