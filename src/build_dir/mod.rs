//! The build folder's contract: where each stage of `citytile build` writes, and the index
//! types one stage hands to the next. Stages read what an earlier stage made only through
//! these types, never through the earlier stage's module.
//!
//! ```text
//! <out>/chunks/manifest.json   ingest   the chunk store (tiling::Manifest, Plan::manifest_path)
//! <out>/meshes/index.json      mesh     stitched tiles and the world grid (MeshIndex)
//! <out>/quality.json           quality  mesh-to-cloud distances
//! <out>/lod/index.json         LOD      leaves, trees, proxies, nodes (LodIndex)
//! <out>/gltf/, tiles/          tiles    GLB content and tileset.json
//! ```
//!
//! Every product is reused by the same rule ([`reuse`]): kept while the digest of what it
//! would be made from is the one it records and its files are there.

pub mod lod;
pub mod meshes;
pub mod reuse;
pub mod stale;

pub use lod::{stem, LodIndex, LodNode, Part, TreeLayer, LOD_VERSION};
pub use meshes::{border_planes, on_planes, MeshEntry, MeshIndex, WorldGrid};
pub use stale::{remove_stale, remove_stale_temporaries};

use crate::plan::Plan;
use std::path::PathBuf;

/// The mesh stage's folder (`<out>/meshes`).
pub fn meshes_dir(plan: &Plan) -> PathBuf {
    plan.out_dir.join("meshes")
}

/// The mesh stage's index (`<out>/meshes/index.json`).
pub fn mesh_index_path(plan: &Plan) -> PathBuf {
    meshes_dir(plan).join("index.json")
}

/// The LOD stage's folder (`<out>/lod`).
pub fn lod_dir(plan: &Plan) -> PathBuf {
    plan.out_dir.join("lod")
}

/// The LOD stage's index (`<out>/lod/index.json`).
pub fn lod_index_path(plan: &Plan) -> PathBuf {
    lod_dir(plan).join("index.json")
}
