//! Cleaning a stage's folder: files an earlier build made that this one no longer has, and
//! temporary files a killed run left.

use crate::error::{Error, Io, Result};
use std::path::Path;

/// Removes files with extension `ext` in `dir` whose names are not in `keep` (nodes of an
/// earlier build that this one no longer has).
pub fn remove_stale(
    dir: &std::path::Path,
    ext: &str,
    keep: &std::collections::HashSet<String>,
) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(Io::List, dir, e))?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.ends_with(&format!(".{ext}")) && !keep.contains(&name) {
            let p = e.path();
            std::fs::remove_file(&p).map_err(|e| Error::io(Io::Remove, &p, e))?;
        }
    }
    Ok(())
}

/// Removes temporary files a killed run left in `dir` (`.name.tmp-…`, see `AtomicFile`).
pub fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    tiling::atomic::remove_temporaries(dir)
        .map(|_| ())
        .map_err(|e| Error::io(Io::CleanTemporaries, dir, e))
}
