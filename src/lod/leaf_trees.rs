//! The vegetation layer of each leaf (`lod/trees_0_<i>_<j>.ply.zst`): the trees whose tops lie
//! in the tile's core, found among the points `[classes]` withholds from the surface (the
//! vegetation classes, and clutter of classified sources that stands a metre or more above the
//! ground: AHN's trees are class 1), each a closed low-poly crown on a trunk
//! ([`crate::trees`]). Reused while the tile's points and the policy are unchanged.

use super::{write_mesh, QuadKey, TreeLayer};
use crate::classes::{Role, SurfaceRule};
use crate::error::{Error, Result};
use crate::mesh::distance::TriangleGrid;
use crate::mesh::Mesh;
use crate::plan::Plan;
use crate::trees;
use std::collections::HashMap;
use std::path::Path;

/// Version of the layer's making (part of its digest).
const TREES_VERSION: u32 = 1;

/// Points lower than this above the ground (m) are not crowns (shrubs, cars, kerbs).
const ABOVE_GROUND: f64 = 1.0;

/// Side (m) of the cells the ground height is taken from.
const GROUND_CELL: f64 = 2.0;

/// The tree layer of the leaf `key` from its chunk (`chunk`, the store's file), reused from
/// `old` when its digest matches.
pub(super) fn make_trees(
    plan: &Plan,
    dir: &Path,
    key: QuadKey,
    chunk: Option<(&str, &str)>,
    rule: &SurfaceRule,
    old: Option<&TreeLayer>,
) -> Result<Option<TreeLayer>> {
    let Some((file, points_digest)) = chunk else {
        return Ok(None);
    };
    let p = trees::Params::default();
    let text = format!(
        "{TREES_VERSION} {points_digest} {p:?} {}",
        plan.classes.digest_text()
    );
    let digest = blake3::hash(text.as_bytes()).to_hex()[..32].to_string();
    let name = format!(
        "trees_{}.{}",
        super::stem(&key),
        crate::mesh::INTERMEDIATE_EXT
    );
    let path = dir.join(&name);
    if let Some(o) = old.filter(|o| o.digest == digest && path.exists()) {
        return Ok(Some(o.clone()));
    }
    let cpath = plan.store_dir().join("tiles").join(file);
    let c = tiling::ChunkFile::open(&cpath).map_err(|err| Error::io("open", &cpath, err))?;
    let tile = tiling::TileKey { i: key.i, j: key.j };
    let Some(t) = tile_trees(plan, &c, tile, rule, p) else {
        return Ok(None);
    };
    let core = plan.grid.core_bounds(tile);
    let found: Vec<(&trees::Tree, f64)> = t
        .trees
        .iter()
        .zip(&t.bases)
        .filter(|(t, _)| {
            t.top[0] >= core.min[0]
                && t.top[0] < core.max[0]
                && t.top[1] >= core.min[1]
                && t.top[1] < core.max[1]
        })
        .map(|(t, &b)| (t, b))
        .collect();
    let crown = &t.crown;
    let mut mesh = Mesh::default();
    let mut distance = (0.0, 0usize);
    for &(t, base) in &found {
        let m = trees::tree_mesh(crown, t, base);
        let grid = TriangleGrid::new(&m);
        for &i in &t.points {
            distance.0 += grid.distance(crown[i as usize]);
            distance.1 += 1;
        }
        mesh.append(&m);
    }
    write_mesh(
        &path,
        &mesh,
        &format!("citytile trees {}", super::stem(&key)),
    )?;
    Ok(Some(TreeLayer {
        file: format!("lod/{name}"),
        digest,
        trees: found.len(),
        faces: mesh.faces.len(),
        points: distance.1,
        crown_distance: distance.0 / distance.1.max(1) as f64,
    }))
}

/// The trees of one tile's chunk, whatever tile's core their tops lie in.
pub(crate) struct TileTrees {
    /// The crown candidates: points withheld from the surface that stand [`ABOVE_GROUND`] or
    /// more above it (world coordinates).
    pub crown: Vec<[f64; 3]>,
    /// Per candidate, its record's index in the chunk.
    pub records: Vec<u32>,
    /// The trees found among them (their points index `crown`).
    pub trees: Vec<trees::Tree>,
    /// Per tree, the ground height under its top.
    pub bases: Vec<f64>,
}

/// Finds the trees among the points of chunk `c` (tile `tile`) that `rule` withholds from the
/// surface: the vegetation classes, and clutter of classified sources (or green by its NDVI)
/// standing [`ABOVE_GROUND`] or more above the lowest surface point within two ground cells.
/// `None` when the chunk has no surface point to take the ground from.
pub(crate) fn tile_trees(
    plan: &Plan,
    c: &tiling::ChunkFile,
    tile: tiling::TileKey,
    rule: &SurfaceRule,
    p: trees::Params,
) -> Option<TileTrees> {
    let mask = rule.mask(c);
    let o = plan.grid.tile_origin(tile);
    let world = |r: &tiling::PointRecord| {
        [
            r.pos[0] as f64 + o[0],
            r.pos[1] as f64 + o[1],
            r.pos[2] as f64,
        ]
    };
    // The ground: per cell the lowest surface point.
    let mut ground_cells: HashMap<(i64, i64), f64> = HashMap::new();
    let cell = |x: f64, y: f64| {
        (
            (x / GROUND_CELL).floor() as i64,
            (y / GROUND_CELL).floor() as i64,
        )
    };
    let mut lowest = f64::INFINITY;
    for (r, &m) in c.records().iter().zip(&mask) {
        if m {
            let w = world(r);
            let e = ground_cells
                .entry(cell(w[0], w[1]))
                .or_insert(f64::INFINITY);
            *e = e.min(w[2]);
            lowest = lowest.min(w[2]);
        }
    }
    if !lowest.is_finite() {
        return None;
    }
    // The lowest surface within two cells, else the tile's lowest surface point.
    let ground = |x: f64, y: f64| -> f64 {
        let (cx, cy) = cell(x, y);
        let g = (-2..=2)
            .flat_map(|dy| (-2..=2).map(move |dx| (cx + dx, cy + dy)))
            .filter_map(|k| ground_cells.get(&k).copied())
            .fold(f64::INFINITY, f64::min);
        if g.is_finite() {
            g
        } else {
            lowest
        }
    };
    let (crown, records): (Vec<[f64; 3]>, Vec<u32>) = c
        .records()
        .iter()
        .zip(&mask)
        .enumerate()
        .filter(|(_, (r, &m))| {
            !m && match plan.classes.role(r.class) {
                Role::Vegetation => true,
                // Clutter of a classified source, or green by its NDVI in any source.
                Role::Other => rule.classifies(r.source) || plan.classes.vegetated(r.class, r.ndvi),
                Role::Surface | Role::Noise => false,
            }
        })
        .map(|(i, (r, _))| (world(r), i as u32))
        .filter(|(w, _)| w[2] - ground(w[0], w[1]) >= ABOVE_GROUND)
        .unzip();
    let trees = trees::find(&crown, ground, p);
    let bases = trees.iter().map(|t| ground(t.top[0], t.top[1])).collect();
    Some(TileTrees {
        crown,
        records,
        trees,
        bases,
    })
}
