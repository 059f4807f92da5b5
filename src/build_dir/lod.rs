//! The LOD stage's index, `lod/index.json`: the pyramid's nodes, the leaves' proxies and
//! tree layers, and the simplified leaves (written by [`crate::stages::lod`], read by the tiles stage
//! and `eval`).

use crate::error::{Error, Result};
use crate::plan::Plan;
use serde::{Deserialize, Serialize};
use tiling::QuadKey;

/// Bumped when the LOD output changes for the same input and settings.
pub const LOD_VERSION: u32 = 7;

/// One node of `lod/index.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LodNode {
    /// Level (0 = full-resolution tile), column, row.
    pub key: QuadKey,
    /// Mesh file, relative to the build folder.
    pub file: String,
    /// Digest of what it was made from.
    pub digest: String,
    /// Geometric error (m): deviation from the published leaves (0 for leaves; see `simplification`).
    pub error: f64,
    /// Faces.
    pub faces: usize,
    /// Bounds of the mesh (world coordinates).
    pub min: [f64; 3],
    /// See `min`.
    pub max: [f64; 3],
    /// Children present, in key order.
    pub children: Vec<QuadKey>,
    /// Depth (m) of the skirt on its outer border ([`crate::skirts`]); 0 (none) unless
    /// `[lod] method = "extract"`.
    #[serde(default)]
    pub skirt: f64,
    /// Leaves: the measured deviation (m, under `[lod] error_metric`) of the published leaf
    /// from the stitched tile it was simplified from. Not in `error`, which 3D Tiles defines
    /// against a tile's children (a leaf has none, so 0); 0 above the leaves.
    #[serde(default)]
    pub simplification: f64,
    /// Leaves: faces of the stitched tile before simplification; 0 above the leaves.
    #[serde(default)]
    pub stitched_faces: usize,
    /// Leaves: digest of the stitched tile (`meshes/index.json`); empty above the leaves.
    #[serde(default)]
    pub stitched_digest: String,
    /// Leaves: faces removed beyond the data's footprint ([`crate::coverage`]); 0 above.
    #[serde(default)]
    pub cropped_faces: usize,
    /// Leaves: the vegetation layer (see `lod::leaf_trees`); `None` above the leaves and where a
    /// tile has no surface points.
    #[serde(default)]
    pub trees: Option<TreeLayer>,
}

/// A leaf's trees (`lod/trees_0_<i>_<j>.ply.zst`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TreeLayer {
    /// Mesh file, relative to the build folder.
    pub file: String,
    /// Digest of what it was made from.
    pub digest: String,
    /// Trees.
    pub trees: usize,
    /// Faces.
    pub faces: usize,
    /// Points of the trees.
    pub points: usize,
    /// Mean distance (m) of the trees' points to their tree's mesh.
    pub crown_distance: f64,
}

/// `lod/index.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LodIndex {
    /// [`LOD_VERSION`].
    pub version: u32,
    /// Every node, level by level from the leaves up, in key order within a level.
    pub nodes: Vec<LodNode>,
    /// The top level's nodes (one unless `[lod] levels` stops earlier).
    pub roots: Vec<QuadKey>,
    /// Each leaf's proxy (what its parent is made from), in leaf order.
    pub proxies: Vec<Part>,
    /// The simplified leaves before their floating pieces were removed (`lod/simplified_*`),
    /// in key order.
    #[serde(default)]
    pub simplified: Vec<LodNode>,
}

impl LodIndex {
    /// The last build's `lod/index.json` if it is readable and of this [`LOD_VERSION`].
    pub fn read(plan: &Plan) -> Option<LodIndex> {
        std::fs::read(super::lod_index_path(plan))
            .ok()
            .and_then(|b| serde_json::from_slice::<LodIndex>(&b).ok())
            .filter(|i| i.version == LOD_VERSION)
    }

    /// [`LodIndex::read`], or a resumable error naming the file and `what_to_do`.
    pub fn load(plan: &Plan, what_to_do: &str) -> Result<LodIndex> {
        LodIndex::read(plan).ok_or_else(|| {
            Error::Resumable(format!(
                "{}: missing or unreadable; {what_to_do}",
                super::lod_index_path(plan).display()
            ))
        })
    }
}

/// A mesh a node is made from: a child node, or a leaf's proxy (the leaf simplified alone to
/// the budget with its tile border locked; the leaf itself when it is within the budget).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Part {
    /// The child's key.
    pub key: QuadKey,
    /// Mesh file, relative to the build folder.
    pub file: String,
    /// Digest of what it was made from.
    pub digest: String,
    /// Deviation from the published leaves (m).
    pub error: f64,
    /// Faces.
    pub faces: usize,
    /// Skirt depth (m) its node needs: see [`LodNode::skirt`].
    #[serde(default)]
    pub skirt: f64,
}

impl Part {
    /// The part that is the node itself.
    pub fn of(n: &LodNode) -> Part {
        Part {
            key: n.key,
            file: n.file.clone(),
            digest: n.digest.clone(),
            error: n.error,
            faces: n.faces,
            skirt: n.skirt,
        }
    }
}

/// `QuadKey` as a file stem: `L_i_j`.
pub fn stem(k: &QuadKey) -> String {
    format!("{}_{}_{}", k.level, k.i, k.j)
}
