//! Small JSON results kept beside a build's intermediates, reused while their digest holds.

use crate::error::{Error, Io, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Serialize, Deserialize)]
struct Cached<T> {
    digest: String,
    value: T,
}

/// The value stored at `path` under `digest`, else `make()`'s, stored there (atomically) for
/// the next run.
pub fn reuse_or_make<T: Serialize + DeserializeOwned>(
    path: &Path,
    digest: &str,
    make: impl FnOnce() -> Result<T>,
) -> Result<T> {
    if let Some(c) = std::fs::read(path)
        .ok()
        .and_then(|b| serde_json::from_slice::<Cached<T>>(&b).ok())
        .filter(|c| c.digest == digest)
    {
        return Ok(c.value);
    }
    let value = make()?;
    let c = Cached {
        digest: digest.to_string(),
        value,
    };
    let bytes = serde_json::to_vec(&c).expect("json");
    tiling::atomic::write_atomic(path, &bytes).map_err(|e| Error::io(Io::Write, path, e))?;
    Ok(c.value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_is_made_once_per_digest() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.json");
        let mut made = 0;
        let mut get = |d: &str| {
            reuse_or_make(&p, d, || {
                made += 1;
                Ok(vec![made])
            })
            .unwrap()
        };
        assert_eq!(get("a"), vec![1]);
        assert_eq!(get("a"), vec![1]);
        assert_eq!(get("b"), vec![2]);
    }
}
