//! The chunk store's manifest: which tiles exist, their files, counts, bounds and digests, and
//! what each source contributed. It is written last and atomically, so a store whose manifest
//! exists is complete; its chunk files are named by content digest, so an interrupted ingest
//! never overwrites a file a valid manifest points to.
//!
//! Format: JSON (serde_json). The manifest is small, and JSON is inspectable, diffable and read by
//! every tool a user has. (bincode 3 is an empty tombstone release and bincode 2 is unmaintained;
//! the bulk data is in the fixed-stride chunk files, read with bytemuck.) Nothing in it depends on
//! the time, the machine or the thread count, so equal inputs give byte-identical manifests.

use crate::atomic::write_if_changed;
use crate::bounds::{Bounds2, Bounds3};
use crate::grid::{TileGrid, TileKey};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Version of the manifest layout; another version is refused on load.
pub const MANIFEST_VERSION: u32 = 1;
const FORMAT: &str = "citytile-chunk-store";

/// Why a manifest could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// Reading the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The manifest path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a manifest of this version.
    #[error("{path}: {reason}")]
    Invalid {
        /// The manifest path.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// What one source file contributed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SourceEntry {
    /// Path relative to the region file.
    pub path: String,
    /// `las`, `laz`, `ply` or `xyz`.
    pub format: String,
    /// The role given in region.toml (e.g. `lidar`, `mvs`).
    pub role: String,
    /// The CRS its coordinates were read in.
    pub crs: String,
    /// Points read from the file.
    pub points_read: u64,
    /// Points that went into at least one tile.
    pub points_kept: u64,
    /// Points outside every tile of the region (core plus skirt).
    pub dropped_outside: u64,
    /// Points with NaN or infinite coordinates, or that PROJ could not transform.
    pub dropped_invalid: u64,
    /// Points removed by the class include/exclude lists and the `[classes] noise` list.
    pub dropped_class: u64,
    /// Valid points read, by ASPRS class (classes with none left out).
    #[serde(default)]
    pub classes: std::collections::BTreeMap<u8, u64>,
    /// Digest of the file's bytes when it was read ([`file_digest`]).
    #[serde(default)]
    pub digest: String,
    /// The xy extent of its points that went into tiles (working CRS); none if none did.
    #[serde(default)]
    pub bounds: Option<Bounds2>,
}

/// Digest (BLAKE3, 32 hex digits) of a file's bytes, hashed on every core.
pub fn file_digest(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    // Read in 16 MiB pieces, each hashed on all threads: memory stays at one piece however
    // large the file (a memory map would count a whole orthophoto mosaic in the resident set).
    let mut f = std::fs::File::open(path)?;
    let mut buf = vec![0u8; 16 << 20];
    let mut h = blake3::Hasher::new();
    loop {
        let mut n = 0;
        while n < buf.len() {
            match f.read(&mut buf[n..]) {
                Ok(0) => break,
                Ok(k) => n += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        if n == 0 {
            break;
        }
        h.update_rayon(&buf[..n]);
    }
    Ok(h.finalize().to_hex()[..32].to_string())
}

/// A file's size and modification time in nanoseconds: when both are as before, its digest is
/// taken from the cache instead of reading the file again (as make and rsync decide).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// Bytes.
    pub size: u64,
    /// Modification time, nanoseconds since the Unix epoch.
    pub modified_ns: u128,
}

impl Fingerprint {
    /// The fingerprint of the file at `path`.
    pub fn of(path: &Path) -> std::io::Result<Fingerprint> {
        let m = std::fs::metadata(path)?;
        let modified_ns = m
            .modified()?
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        Ok(Fingerprint {
            size: m.len(),
            modified_ns,
        })
    }
}

/// One tile in the store.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileEntry {
    /// Grid address.
    pub key: TileKey,
    /// Chunk file name, relative to the store folder.
    pub file: String,
    /// Number of points (core and skirt).
    pub count: u64,
    /// The tile core in world coordinates.
    pub core: Bounds2,
    /// Bounds of the stored points in world coordinates.
    pub bounds: Bounds3,
    /// BLAKE3 digest (hex) of the chunk file.
    pub digest: String,
    /// Digest of the tile's points without their source indices (`chunk::points_digest`): what
    /// a tile's solve depends on.
    #[serde(default)]
    pub points: String,
}

/// The whole manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `citytile-chunk-store`.
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// Region name.
    pub region: String,
    /// Working CRS definition, as in region.toml.
    pub crs: String,
    /// The tile grid.
    pub grid: TileGrid,
    /// Bytes per point record in the chunk files.
    pub record_size: u32,
    /// Chunk format version of the chunk files.
    pub chunk_version: u32,
    /// Sources in the order of their index in `PointRecord::source`.
    pub sources: Vec<SourceEntry>,
    /// Non-empty tiles, ordered by (j, i).
    pub tiles: Vec<TileEntry>,
    /// Digest of everything the store was made from: the sources' paths, settings and
    /// fingerprints, the grid and the region's extent. An ingest whose inputs have this digest
    /// reads nothing.
    #[serde(default)]
    pub inputs: String,
}

impl Manifest {
    /// A manifest for these contents.
    pub fn new(
        region: String,
        crs: String,
        grid: TileGrid,
        sources: Vec<SourceEntry>,
        tiles: Vec<TileEntry>,
    ) -> Manifest {
        Manifest {
            format: FORMAT.to_string(),
            version: MANIFEST_VERSION,
            region,
            crs,
            grid,
            record_size: std::mem::size_of::<crate::PointRecord>() as u32,
            chunk_version: crate::CHUNK_FORMAT_VERSION,
            sources,
            tiles,
            inputs: String::new(),
        }
    }

    /// Writes the manifest atomically as pretty JSON (nothing, if the file already holds it).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let mut s = serde_json::to_string_pretty(self).expect("manifest serialises");
        s.push('\n');
        write_if_changed(path, s.as_bytes()).map(|_| ())
    }

    /// Reads and checks a manifest.
    pub fn load(path: &Path) -> Result<Manifest, ManifestError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ManifestError::Io {
            path: p.clone(),
            source,
        })?;
        let invalid = |reason: String| ManifestError::Invalid {
            path: p.clone(),
            reason,
        };
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| invalid(format!("not JSON ({e}); run `citytile ingest` again")))?;
        if v.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            return Err(invalid("not a citytile chunk-store manifest".into()));
        }
        let version = v.get("version").and_then(|f| f.as_u64());
        if version != Some(MANIFEST_VERSION as u64) {
            return Err(invalid(format!(
                "manifest version {version:?}, this citytile reads {MANIFEST_VERSION}; run `citytile ingest` again"
            )));
        }
        serde_json::from_value(v).map_err(|e| invalid(format!("malformed manifest: {e}")))
    }

    /// Total stored points (a point in several skirts counts once per tile).
    pub fn stored_points(&self) -> u64 {
        self.tiles.iter().map(|t| t.count).sum()
    }

    /// The tile entry for a key.
    pub fn tile(&self, key: TileKey) -> Option<&TileEntry> {
        self.tiles.iter().find(|t| t.key == key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_and_version_check() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("manifest.json");
        let grid = TileGrid::new([0.0, 0.0], 50.0, 4.0).unwrap();
        let m = Manifest::new("r".into(), "EPSG:2154".into(), grid, vec![], vec![]);
        m.write(&p).unwrap();
        assert_eq!(Manifest::load(&p).unwrap(), m);
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replace("\"version\": 1", "\"version\": 7");
        std::fs::write(&p, text).unwrap();
        let e = Manifest::load(&p).unwrap_err().to_string();
        assert!(e.contains("version Some(7)"), "{e}");
    }
}
