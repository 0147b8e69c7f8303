//! What an earlier run left in a folder that `run --force` reuses. Its `summary.json` lists
//! the files it wrote; they are removed before the new run writes its own, so that no table
//! of the earlier scenario (a `cycles.csv` beside a uniaxial run's summary) passes for this
//! run's. Files the summary does not list (a user's notes) are kept.

use std::io;
use std::path::{Component, Path, PathBuf};

use super::vtk;

/// The summary file every run writes, whose `files` names its outputs.
pub const SUMMARY: &str = "summary.json";

/// Removes the files that the summary in `dir` lists, the frames of each listed `.pvd`
/// series, and the summary itself; returns what was removed. A folder without a summary, or
/// with one that is not a run's, loses nothing. Listed names that would leave the folder
/// (absolute, or with `..`) are skipped.
pub fn remove_earlier_outputs(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let summary = dir.join(SUMMARY);
    let Ok(text) = std::fs::read_to_string(&summary) else {
        return Ok(Vec::new());
    };
    let Ok(value) = serde_json::from_str::<serde_json::Value>(&text) else {
        return Ok(Vec::new());
    };
    let Some(files) = value.get("files").and_then(|f| f.as_array()) else {
        return Ok(Vec::new());
    };
    let mut doomed = Vec::new();
    for name in files.iter().filter_map(|f| f.as_str()) {
        let Some(path) = inside(dir, name) else {
            continue;
        };
        if path.extension().is_some_and(|e| e == "pvd")
            && let Ok(frames) = vtk::read_pvd(&path)
        {
            let series_dir = path.parent().unwrap_or(dir);
            doomed.extend(frames.iter().filter_map(|f| inside(series_dir, &f.file)));
        }
        doomed.push(path);
    }
    doomed.push(summary);
    let mut removed = Vec::new();
    for path in doomed {
        match std::fs::remove_file(&path) {
            Ok(()) => removed.push(path),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(io::Error::new(
                    e.kind(),
                    format!("cannot remove {} of the earlier run: {e}", path.display()),
                ));
            }
        }
    }
    Ok(removed)
}

/// `dir/name` where `name` is a relative path that stays inside `dir`.
fn inside(dir: &Path, name: &str) -> Option<PathBuf> {
    let rel = Path::new(name);
    let plain = rel.components().all(|c| matches!(c, Component::Normal(_)));
    (plain && !name.is_empty()).then(|| dir.join(rel))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("csbdem_earlier_run_{tag}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("vtk")).unwrap();
        dir
    }

    /// The listed files and a series' frames go; a user's file and names outside the
    /// folder stay.
    #[test]
    fn only_what_the_summary_lists_is_removed() {
        let dir = folder("listed");
        let outside = dir.with_extension("outside");
        std::fs::write(&outside, "keep").unwrap();
        for f in [
            "cycles.csv",
            "notes.txt",
            "vtk/balls_0000.vtu",
            "vtk/balls_0001.vtu",
        ] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        std::fs::write(
            dir.join("vtk/balls.pvd"),
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n<Collection>\n\
             <DataSet timestep=\"0\" file=\"balls_0000.vtu\"/>\n\
             <DataSet timestep=\"1\" file=\"balls_0001.vtu\"/>\n</Collection>\n</VTKFile>\n",
        )
        .unwrap();
        let outside_name = format!("../{}", outside.file_name().unwrap().to_string_lossy());
        let summary = serde_json::json!({
            "files": ["cycles.csv", "vtk/balls.pvd", "missing.csv", outside_name, "/etc/hostname"]
        });
        std::fs::write(dir.join(SUMMARY), summary.to_string()).unwrap();
        let removed = remove_earlier_outputs(&dir).unwrap();
        assert_eq!(removed.len(), 5, "{removed:?}");
        for gone in [
            "cycles.csv",
            "vtk/balls.pvd",
            "vtk/balls_0000.vtu",
            "vtk/balls_0001.vtu",
            SUMMARY,
        ] {
            assert!(!dir.join(gone).exists(), "{gone} should be removed");
        }
        assert!(
            dir.join("notes.txt").exists(),
            "a file the summary does not list"
        );
        assert!(outside.exists(), "a name that leaves the folder");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_file(&outside);
    }

    /// A summary that is not a run's (no `files`, or not JSON) removes nothing at all.
    #[test]
    fn a_folder_without_a_run_summary_loses_nothing() {
        let dir = folder("foreign");
        std::fs::write(dir.join("cycles.csv"), "x").unwrap();
        std::fs::write(dir.join(SUMMARY), "{\"author\": \"me\"}").unwrap();
        assert!(remove_earlier_outputs(&dir).unwrap().is_empty());
        std::fs::write(dir.join(SUMMARY), "not json").unwrap();
        assert!(remove_earlier_outputs(&dir).unwrap().is_empty());
        assert!(dir.join(SUMMARY).exists() && dir.join("cycles.csv").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
