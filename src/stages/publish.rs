//! Publishing a build's 3D Tiles so that clients streaming the city never see a half-written
//! tileset, and old versions stay servable for a while.
//!
//! Content files are immutable: a GLB's name carries the digest of what it was made from
//! (`tiles/<node>-<digest>.glb`), so a rebuild writes changed nodes under new names and never
//! touches a file a published tileset refers to. A version is published by writing its tileset
//! under `versions/<tilesetVersion>.json` and then renaming a complete `tileset.json` over the
//! old one: a client reads either the old tileset (whose GLBs are still there) or the new one.
//! `published.json` lists the versions newest first; after the switch, versions beyond
//! `[output] keep_versions` are pruned with every GLB that no retained version refers to.

use crate::error::{Error, Io, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::Path;

/// `published.json`: the published versions, newest first.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Published {
    /// `asset.tilesetVersion` of each retained version, newest first.
    pub versions: Vec<String>,
}

/// `[output]` settings of this stage.
#[derive(Clone, Debug)]
pub struct PublishOptions {
    /// Published versions kept servable (`[output] keep_versions`).
    pub keep_versions: usize,
    /// Where to mirror the published tiles (`[output] publish`), an object store URL.
    pub mirror: Option<String>,
}

impl PublishOptions {
    /// Checks `[output] keep_versions` and `publish`; errors point at the offending key.
    pub fn from_region(region: &crate::config::Region) -> Result<PublishOptions> {
        let out = &region.file.output;
        let keep_versions = *out.keep_versions.get_ref();
        if keep_versions == 0 {
            return Err(region.error_at(
                &out.keep_versions,
                "[output] keep_versions must be at least 1 (the version being published)",
            ));
        }
        if let Some(url) = &out.publish {
            if !crate::remote::is_url(url.get_ref()) {
                return Err(region.error_at(
                    url,
                    "[output] publish must be an object store URL: s3://, gs://, az:// or file://",
                ));
            }
        }
        Ok(PublishOptions {
            keep_versions,
            mirror: out.publish.as_ref().map(|u| u.get_ref().clone()),
        })
    }
}

/// What publishing did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PublishSummary {
    /// The version now served by `tileset.json`.
    pub version: String,
    /// Versions kept (the current one included).
    pub retained: usize,
    /// Versions removed by retention.
    pub pruned_versions: usize,
    /// GLB files removed because no retained version uses them.
    pub pruned_glbs: usize,
}

/// The content URIs (`content.uri`) of a tileset's tiles, recursively.
pub fn content_uris(tile: &Value, out: &mut Vec<String>) {
    if let Some(u) = tile.pointer("/content/uri").and_then(Value::as_str) {
        out.push(u.to_string());
    }
    if let Some(children) = tile.get("children").and_then(Value::as_array) {
        for c in children {
            content_uris(c, out);
        }
    }
}

/// Publishes `tileset` (whose content URIs are `tiles/…`, relative to `out`) as version
/// `version`: writes `versions/<version>.json` (URIs `../tiles/…`), switches `tileset.json`,
/// records the version and prunes what `keep` retained versions no longer use. Every GLB the
/// tileset names must already be complete in `out/tiles`.
pub fn publish(out: &Path, version: &str, tileset: &Value, keep: usize) -> Result<PublishSummary> {
    let versions_dir = out.join("versions");
    std::fs::create_dir_all(&versions_dir).map_err(|e| Error::io(Io::Create, &versions_dir, e))?;
    crate::build_dir::remove_stale_temporaries(&versions_dir)?;
    let mut uris = Vec::new();
    content_uris(&tileset["root"], &mut uris);
    for u in &uris {
        let p = out.join(u);
        if !p.is_file() {
            return Err(Error::Internal(format!(
                "{}: the tileset names it but it was not written; nothing was published",
                p.display()
            )));
        }
    }
    // The pinned copy: the same tileset, one folder down.
    let mut pinned = tileset.clone();
    prefix_uris(&mut pinned["root"], "../");
    let vpath = versions_dir.join(format!("{version}.json"));
    write_json(&vpath, &pinned)?;
    // The switch.
    let path = out.join("tileset.json");
    write_json(&path, tileset)?;

    let record = out.join("published.json");
    let mut published: Published = std::fs::read(&record)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    published.versions.retain(|v| v != version);
    published.versions.insert(0, version.to_string());
    let pruned: Vec<String> = published
        .versions
        .split_off(keep.max(1).min(published.versions.len()));
    write_json(&record, &serde_json::to_value(&published).expect("json"))?;

    // Prune: versions beyond retention, then GLBs no retained version refers to.
    for v in &pruned {
        let p = versions_dir.join(format!("{v}.json"));
        if let Err(e) = std::fs::remove_file(&p) {
            if e.kind() != std::io::ErrorKind::NotFound {
                return Err(Error::io(Io::Remove, &p, e));
            }
        }
    }
    let mut used: BTreeSet<String> = BTreeSet::new();
    for v in &published.versions {
        let p = versions_dir.join(format!("{v}.json"));
        let Some(t) = std::fs::read(&p)
            .ok()
            .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
        else {
            // A retained version whose tileset is gone cannot be served; it keeps nothing.
            continue;
        };
        let mut u = Vec::new();
        content_uris(&t["root"], &mut u);
        used.extend(
            u.iter()
                .filter_map(|s| s.strip_prefix("../tiles/"))
                .map(str::to_string),
        );
    }
    let mut pruned_glbs = 0;
    let tiles = out.join("tiles");
    let entries = std::fs::read_dir(&tiles).map_err(|e| Error::io(Io::List, &tiles, e))?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.ends_with(".glb") && !used.contains(&name) {
            std::fs::remove_file(e.path()).map_err(|err| Error::io(Io::Remove, &e.path(), err))?;
            pruned_glbs += 1;
        }
    }
    // Version files no record names (a run killed between the copy and the record).
    let entries =
        std::fs::read_dir(&versions_dir).map_err(|e| Error::io(Io::List, &versions_dir, e))?;
    let mut pruned_versions = pruned.len();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(v) = name.strip_suffix(".json") {
            if !published.versions.iter().any(|p| p == v) {
                std::fs::remove_file(e.path())
                    .map_err(|err| Error::io(Io::Remove, &e.path(), err))?;
                if !pruned.iter().any(|p| p == v) {
                    pruned_versions += 1;
                }
            }
        }
    }
    Ok(PublishSummary {
        version: version.to_string(),
        retained: published.versions.len(),
        pruned_versions,
        pruned_glbs,
    })
}

fn prefix_uris(tile: &mut Value, prefix: &str) {
    if let Some(u) = tile.pointer_mut("/content/uri") {
        if let Some(s) = u.as_str() {
            *u = Value::String(format!("{prefix}{s}"));
        }
    }
    if let Some(children) = tile.get_mut("children").and_then(Value::as_array_mut) {
        for c in children {
            prefix_uris(c, prefix);
        }
    }
}

fn write_json(path: &Path, v: &Value) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(v).expect("json");
    tiling::atomic::write_if_changed(path, &bytes)
        .map(|_| ())
        .map_err(|e| Error::io(Io::Write, path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn tileset(files: &[&str]) -> Value {
        json!({"asset": {"version": "1.1"}, "root": {
            "content": {"uri": format!("tiles/{}", files[0])},
            "children": files[1..].iter().map(|f| json!({"content": {"uri": format!("tiles/{f}")}})).collect::<Vec<_>>(),
        }})
    }

    #[test]
    fn switch_retain_and_prune() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        std::fs::create_dir_all(out.join("tiles")).unwrap();
        let put = |f: &str| std::fs::write(out.join("tiles").join(f), f).unwrap();
        for f in ["a-1.glb", "b-1.glb"] {
            put(f);
        }
        let s = publish(out, "v1", &tileset(&["a-1.glb", "b-1.glb"]), 2).unwrap();
        assert_eq!((s.retained, s.pruned_glbs), (1, 0));
        let pinned: Value =
            serde_json::from_slice(&std::fs::read(out.join("versions/v1.json")).unwrap()).unwrap();
        assert_eq!(pinned["root"]["content"]["uri"], "../tiles/a-1.glb");
        // v2 changes b; v1's b stays for clients still on v1.
        put("b-2.glb");
        let s = publish(out, "v2", &tileset(&["a-1.glb", "b-2.glb"]), 2).unwrap();
        assert_eq!((s.retained, s.pruned_glbs), (2, 0));
        assert!(out.join("tiles/b-1.glb").exists());
        // v3 changes a; v1 falls out of retention and takes b-1 with it, but not a-1 (v2 has it).
        put("a-3.glb");
        let s = publish(out, "v3", &tileset(&["a-3.glb", "b-2.glb"]), 2).unwrap();
        assert_eq!((s.retained, s.pruned_versions, s.pruned_glbs), (2, 1, 1));
        assert!(!out.join("tiles/b-1.glb").exists() && out.join("tiles/a-1.glb").exists());
        assert!(!out.join("versions/v1.json").exists());
        let p: Published =
            serde_json::from_slice(&std::fs::read(out.join("published.json")).unwrap()).unwrap();
        assert_eq!(p.versions, ["v3", "v2"]);
        let t: Value =
            serde_json::from_slice(&std::fs::read(out.join("tileset.json")).unwrap()).unwrap();
        assert_eq!(t["root"]["content"]["uri"], "tiles/a-3.glb");
        // Republishing the current version changes nothing.
        let s = publish(out, "v3", &tileset(&["a-3.glb", "b-2.glb"]), 2).unwrap();
        assert_eq!((s.retained, s.pruned_versions, s.pruned_glbs), (2, 0, 0));
        // A tileset naming a missing GLB is refused before anything is switched.
        let e = publish(out, "v4", &tileset(&["a-4.glb"]), 2).unwrap_err();
        assert!(e.to_string().contains("a-4.glb"), "{e}");
        let t: Value =
            serde_json::from_slice(&std::fs::read(out.join("tileset.json")).unwrap()).unwrap();
        assert_eq!(t["root"]["content"]["uri"], "tiles/a-3.glb");
    }
}
