//! The mesh stage's index, `meshes/index.json`, and the world grid the tiles were meshed on
//! (written by [`crate::stages::mesh`], read by the LOD and tiles stages, `quality` and `eval`).

use crate::error::{Error, Result};
use crate::plan::Plan;
use crate::seams::Core;
use serde::{Deserialize, Serialize};
use tiling::{QuadKey, TileKey};

/// One tile's entry in `meshes/index.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MeshEntry {
    /// Tile key.
    pub key: String,
    /// Mesh file, relative to `meshes/`.
    pub file: String,
    /// Digest of the solves the stitch read (this tile's and its neighbours').
    pub digest: String,
    /// Digest of the chunk, settings and grid the tile was solved from.
    pub solve_digest: String,
    /// Faces.
    pub faces: usize,
    /// Vertices.
    pub vertices: usize,
    /// Input points (core and skirt).
    pub points: usize,
    /// The tile's LOD proxy extracted from its coarser solution (`[lod] method = "extract"`),
    /// relative to `meshes/`, and its faces.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proxy: Option<(String, usize)>,
}

impl MeshEntry {
    /// The tile's stitched mesh.
    pub fn path(&self, plan: &Plan) -> std::path::PathBuf {
        super::meshes_dir(plan).join(&self.file)
    }
}

/// `meshes/index.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MeshIndex {
    /// [`crate::stages::mesh::MESH_VERSION`].
    pub version: u32,
    /// Finest cell size used (m).
    pub cell_size: f64,
    /// World position of grid index 0 (the tiling grid's origin, z = 0).
    pub anchor: [f64; 3],
    /// z range every tile was solved in (m).
    pub z_range: [f64; 2],
    /// [`crate::stages::mesh::settings_digest`] of the build.
    #[serde(default)]
    pub settings: String,
    /// Tiles with a surface, in key order.
    pub tiles: Vec<MeshEntry>,
}

impl MeshIndex {
    /// The world grid the tiles were meshed on.
    pub fn world(&self) -> WorldGrid {
        WorldGrid {
            cell: self.cell_size,
            anchor: self.anchor,
            z: self.z_range,
        }
    }

    /// The last build's `meshes/index.json`; `None` if it is missing or unreadable.
    pub fn read(plan: &Plan) -> Option<MeshIndex> {
        std::fs::read(super::mesh_index_path(plan))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
    }

    /// [`MeshIndex::read`], or a resumable error naming the file and `what_to_do`.
    pub fn load(plan: &Plan, what_to_do: &str) -> Result<MeshIndex> {
        MeshIndex::read(plan).ok_or_else(|| {
            Error::Resumable(format!(
                "{}: missing or unreadable; {what_to_do}",
                super::mesh_index_path(plan).display()
            ))
        })
    }
}

/// The region's world grid: cell and anchor shared by every tile, and the region's z range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldGrid {
    /// Finest cell (m); the tile size is a whole number of cells.
    pub cell: f64,
    /// World position of grid index 0.
    pub anchor: [f64; 3],
    /// The stored points' z range rounded out to 16 m: the output frame's height and the
    /// screening cube (each tile solves over its own points' range).
    pub z: [f64; 2],
}

impl WorldGrid {
    /// The same grid with cells `2^k` times larger (the LOD proxies' grid).
    pub fn coarser(&self, k: u32) -> WorldGrid {
        WorldGrid {
            cell: self.cell * f64::from(1u32 << k),
            ..*self
        }
    }

    /// A tile's core on this grid, clipped to the region's bounds snapped outward to the grid
    /// (tiles on the region's edge end there, not where their extrapolated surface would), and
    /// at least 4 cells wide. The clip depends only on the tile's row or column, so neighbours
    /// agree on the borders they share.
    pub fn core(&self, plan: &Plan, key: TileKey) -> Core {
        let b = plan.grid.core_bounds(key);
        let r = plan.shape.bounds();
        let idx = |v: f64, a: usize| ((v - self.anchor[a]) / self.cell).round() as i64;
        let mut lo = [0i64; 2];
        let mut hi = [0i64; 2];
        for a in 0..2 {
            let (t0, t1) = (idx(b.min[a], a), idx(b.max[a], a));
            let r0 = ((r.min[a] - self.anchor[a]) / self.cell).floor() as i64;
            let r1 = ((r.max[a] - self.anchor[a]) / self.cell).ceil() as i64;
            let (mut l, mut h) = (t0.max(r0), t1.min(r1));
            if h - l < 4 {
                if l > t0 {
                    l = (h - 4).max(t0);
                }
                h = (l + 4).min(t1);
            }
            lo[a] = l;
            hi[a] = h;
        }
        Core { key, lo, hi }
    }
}

/// The world x and y of a node's outer border planes, computed exactly as the tiles computed
/// their border vertices: `index · cell + anchor`.
pub fn border_planes(plan: &Plan, world: &WorldGrid, key: QuadKey) -> [[f64; 2]; 2] {
    let n = 1i32 << key.level;
    let lo = world.core(
        plan,
        TileKey {
            i: key.i * n,
            j: key.j * n,
        },
    );
    let hi = world.core(
        plan,
        TileKey {
            i: key.i * n + n - 1,
            j: key.j * n + n - 1,
        },
    );
    let w = |idx: i64, a: usize| idx as f64 * world.cell + world.anchor[a];
    [
        [w(lo.lo[0], 0), w(hi.hi[0], 0)],
        [w(lo.lo[1], 1), w(hi.hi[1], 1)],
    ]
}

/// Whether `p` lies on one of the border planes `planes` (x planes, then y planes), within
/// rounding of their coordinates.
pub fn on_planes(planes: &[[f64; 2]; 2], p: &[f64; 3]) -> bool {
    (0..2).any(|a| {
        planes[a]
            .iter()
            .any(|&e| (p[a] - e).abs() <= 1e-9 * (1.0 + e.abs()))
    })
}
