//! Digests of input files (sources, images), cached by path, size and modification time.

use crate::error::{Error, Io, Result};
use std::path::Path;

/// Each file's content digest, in order. Digests are cached in `cache` under the file's size
/// and modification time, so unchanged files are not read again (the cache is written back
/// when it changed and `write` is set). An entry is trusted only if the file was at least 2 s
/// old when it was hashed: file systems keep times in coarse steps, and a file rewritten
/// within the same step as its hashing would otherwise keep a stale digest (git's "racy"
/// rule). A missing file is an input error naming it.
pub fn cached_digests(paths: &[&Path], cache: &Path, write: bool) -> Result<Vec<String>> {
    use std::collections::BTreeMap;
    use tiling::manifest::{file_digest, Fingerprint};
    // Path → (fingerprint, digest, when hashed in ns since the epoch).
    type Cache = BTreeMap<String, (Fingerprint, String, u128)>;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let old: Cache = std::fs::read(cache)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let mut new = Cache::new();
    let mut out = Vec::with_capacity(paths.len());
    for path in paths {
        let key = path.display().to_string();
        let f = Fingerprint::of(path).map_err(|e| Error::io(Io::Read, path, e))?;
        let (d, hashed) = match old.get(&key) {
            Some((g, d, t)) if *g == f && f.modified_ns + 2_000_000_000 < *t => (d.clone(), *t),
            _ => (
                file_digest(path).map_err(|e| Error::io(Io::Read, path, e))?,
                now,
            ),
        };
        new.insert(key, (f, d.clone(), hashed));
        out.push(d);
    }
    if new != old && write {
        let bytes = serde_json::to_vec_pretty(&new).expect("json");
        tiling::atomic::write_if_changed(cache, &bytes)
            .map_err(|e| Error::io(Io::Write, cache, e))?;
    }
    Ok(out)
}
