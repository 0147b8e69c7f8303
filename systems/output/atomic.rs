//! Files are written whole or not at all: a temporary file in the same folder, synced, then
//! renamed onto the target. A run that stops half-way never leaves a truncated output behind.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writes `bytes` to `path` atomically.
pub fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |w| w.write_all(bytes))
}

/// Removes the temporaries that [`write_with`] leaves in `dir` when its process is killed
/// mid-write (`.<name>.<pid>.<n>.tmp`), which nothing else would remove; a run calls it on
/// its own folder before it writes. Returns how many were removed. Other files, a user's
/// `.notes.tmp` among them, stay.
pub fn remove_leftovers(dir: &Path) -> io::Result<usize> {
    let mut removed = 0;
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let name = entry.file_name();
        if is_leftover(&name.to_string_lossy()) && entry.file_type()?.is_file() {
            std::fs::remove_file(entry.path())?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Whether `name` is `.<name>.<pid>.<n>.tmp`, the form of [`write_with`]'s temporaries.
fn is_leftover(name: &str) -> bool {
    let Some(stem) = name.strip_prefix('.').and_then(|n| n.strip_suffix(".tmp")) else {
        return false;
    };
    let mut fields = stem.rsplitn(3, '.');
    let numeric =
        |f: Option<&str>| f.is_some_and(|f| !f.is_empty() && f.bytes().all(|b| b.is_ascii_digit()));
    let (n, pid, target) = (fields.next(), fields.next(), fields.next());
    numeric(n) && numeric(pid) && target.is_some_and(|t| !t.is_empty())
}

/// Streams a file through `body` into `<dir>/.<name>.<pid>.<n>.tmp`, syncs it, then renames it
/// onto `path`; the temporary is removed if anything fails. The counter keeps two writers of
/// the same name in one process apart.
pub fn write_with(
    path: &Path,
    body: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} has no file name", path.display()),
        )
    })?;
    let tmp: PathBuf = path.with_file_name(format!(
        ".{}.{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp)?);
        body(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(|e| io::Error::new(e.kind(), format!("writing {}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leftovers_of_a_killed_write_are_removed_and_nothing_else() {
        let dir = std::env::temp_dir().join(format!("csbdem-leftovers-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let keep = [
            ".notes.tmp",
            "checkpoint.csbs",
            ".a.b.tmp",
            ".x.12.tmp",
            "a.1.2.tmp",
        ];
        let gone = [".checkpoint.csbs.4242.0.tmp", ".stress_strain.csv.7.13.tmp"];
        for name in keep.iter().chain(&gone) {
            std::fs::write(dir.join(name), b"x").unwrap();
        }
        assert_eq!(remove_leftovers(&dir).unwrap(), gone.len());
        for name in keep {
            assert!(dir.join(name).exists(), "{name} stays");
        }
        for name in gone {
            assert!(!dir.join(name).exists(), "{name} is removed");
        }
        assert_eq!(remove_leftovers(&dir.join("absent")).unwrap(), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
