//! The trees of one tile's chunk: the points `[classes]` withholds from the surface that stand
//! above the ground, grouped into trees ([`super::find`]). The LOD stage meshes them
//! (`lod::leaf_trees`); `eval` scores them.

use crate::classes::{Role, SurfaceRule};
use crate::plan::Plan;
use std::collections::HashMap;

/// Points lower than this above the ground (m) are not crowns (shrubs, cars, kerbs).
const ABOVE_GROUND: f64 = 1.0;

/// Side (m) of the cells the ground height is taken from.
const GROUND_CELL: f64 = 2.0;

/// The trees of one tile's chunk, whatever tile's core their tops lie in.
pub struct TileTrees {
    /// The crown candidates: points withheld from the surface that stand [`ABOVE_GROUND`] or
    /// more above it (world coordinates).
    pub crown: Vec<[f64; 3]>,
    /// Per candidate, its record's index in the chunk.
    pub records: Vec<u32>,
    /// The trees found among them (their points index `crown`).
    pub trees: Vec<super::Tree>,
    /// Per tree, the ground height under its top.
    pub bases: Vec<f64>,
}

/// Finds the trees among the points of chunk `c` (tile `tile`) that `rule` withholds from the
/// surface: the vegetation classes, and clutter of classified sources (or green by its NDVI)
/// standing [`ABOVE_GROUND`] or more above the lowest surface point within two ground cells.
/// `None` when the chunk has no surface point to take the ground from.
pub fn tile_trees(
    plan: &Plan,
    c: &tiling::ChunkFile,
    tile: tiling::TileKey,
    rule: &SurfaceRule,
    p: super::Params,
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
    let trees = super::find(&crown, ground, p);
    let bases = trees.iter().map(|t| ground(t.top[0], t.top[1])).collect();
    Some(TileTrees {
        crown,
        records,
        trees,
        bases,
    })
}
