//! What each vertex of a node is, and its colour, from the nearest stored surface point.
//!
//! A node's GLB names the class of every vertex (ground, building, water, bridge, …) as glTF
//! feature IDs ([`crate::glb::features`]), so a client can style or pick buildings apart from
//! the ground, and colours it with the source's RGB where the nearest point has one (within
//! [`crate::vertex_colours::MAX_DISTANCE`]), else with a plain colour of its class
//! ([`class_colour`]): nothing of the lighting is baked in.
//!
//! The points are the surface points (a surface class, or a code in no list that its NDVI does
//! not make vegetation: what the surface is meshed from) of the stored tiles under the node. A
//! leaf reads its own tile's chunk (core and skirt: two leaves see the same points near their
//! shared border, so a vertex both have gets the same class and colour in both). A node of
//! level L reads the points each tile under it owns (its core), every 4^L-th of the chunk, so
//! it reads about as many as a leaf and the nodes of a level see the same points.

use crate::classes::Role;
use crate::error::{Error, Io, Result};
use crate::normals::PointTree;
use crate::plan::Plan;
use tiling::chunk::{ChunkFile, FLAG_HAS_RGB};
use tiling::QuadKey;

/// The trees' colour (sRGB).
pub const TREE_COLOUR: [u8; 3] = [86, 125, 70];

/// Bump when the classes or colours of the same node change, or how the GLB names them
/// (2: feature ID label "surfaceClass"): GLB names digest it.
pub const VERSION: u32 = 2;

/// How far (m) around a node's bounds its points are read.
const MARGIN: f64 = 5.0;

/// The class and the source colour of a vertex's nearest surface point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VertexClass {
    /// The point's class code (ASPRS, or the source's own).
    pub class: u8,
    /// The point's colour (8 bits), when it has one and lies within the colour reach.
    pub rgb: Option<[u8; 3]>,
}

/// Per vertex of `vertices` (world coordinates) of the node `key` within `bounds`
/// (`[x0, y0, x1, y1]`): its nearest surface point's class and colour; `None` where no
/// surface point was read.
pub fn vertex_classes(
    plan: &Plan,
    manifest: &tiling::Manifest,
    key: QuadKey,
    bounds: [f64; 4],
    vertices: &[[f64; 3]],
) -> Result<Vec<Option<VertexClass>>> {
    let level = key.level;
    let [x0, y0, x1, y1] = bounds;
    let (lo, hi) = ([x0 - MARGIN, y0 - MARGIN], [x1 + MARGIN, y1 + MARGIN]);
    let step = 1usize << (2 * u32::from(level.min(15)));
    let mut points: Vec<[f64; 3]> = Vec::new();
    let mut found: Vec<(u8, Option<[u8; 3]>)> = Vec::new();
    for t in &manifest.tiles {
        let core = plan.grid.core_bounds(t.key);
        let meets = core.min[0] <= hi[0]
            && core.max[0] >= lo[0]
            && core.min[1] <= hi[1]
            && core.max[1] >= lo[1];
        // A leaf: its own tile, core and skirt.
        let own = t.key.i == key.i && t.key.j == key.j;
        if !meets || (level == 0 && !own) {
            continue;
        }
        let path = plan.chunk_path(&t.file);
        let chunk = ChunkFile::open(&path).map_err(|e| Error::io(Io::Open, &path, e))?;
        for r in chunk.records().iter().step_by(step) {
            let surface = match plan.classes.role(r.class) {
                Role::Surface => true,
                Role::Other => !plan.classes.vegetated(r.class, r.ndvi),
                Role::Vegetation | Role::Noise => false,
            };
            if !surface || !r.pos.iter().all(|c| c.is_finite()) {
                continue;
            }
            let p = chunk.world(r);
            let inside = p[0] >= lo[0] && p[0] <= hi[0] && p[1] >= lo[1] && p[1] <= hi[1];
            let owned = level == 0 || plan.grid.key_of(p[0], p[1]) == t.key;
            if !(inside && owned) {
                continue;
            }
            let rgb = (r.flags & FLAG_HAS_RGB != 0 && r.rgb != [0; 3])
                .then(|| r.rgb.map(|c| (c >> 8) as u8));
            points.push(p);
            found.push((r.class, rgb));
        }
    }
    let Some(o) = points.first().copied() else {
        return Ok(vec![None; vertices.len()]);
    };
    let local = |p: &[f64; 3]| -> [f32; 3] { std::array::from_fn(|a| (p[a] - o[a]) as f32) };
    let pos: Vec<[f32; 3]> = points.iter().map(local).collect();
    let tree = PointTree::new(&pos);
    let reach = crate::vertex_colours::MAX_DISTANCE;
    use rayon::prelude::*;
    Ok(vertices
        .par_iter()
        .map(|v| {
            tree.nearest_one(&local(v)).map(|(k, d2)| {
                let (class, rgb) = found[k as usize];
                VertexClass {
                    class,
                    rgb: rgb.filter(|_| d2 <= reach * reach),
                }
            })
        })
        .collect())
}

/// The plain colour (sRGB) of a class where the source has no colour: earth for the ground,
/// light stone for buildings, blue for water, greys for rails, roads, bridges and other
/// structures, green for vegetation, a pale grey for the rest.
pub fn class_colour(class: u8) -> [u8; 3] {
    match class {
        2 | 20 => [168, 158, 136],
        3..=5 => TREE_COLOUR,
        6 => [214, 206, 194],
        9 => [96, 132, 166],
        10 => [128, 118, 108],
        11 => [140, 140, 138],
        17 | 19 | 26 => [158, 158, 156],
        _ => [190, 186, 178],
    }
}

/// The name of a class code: ASPRS LAS 1.4 (R15) Table 17 for 0–22, AHN's 26, and a national
/// code otherwise (IGN LiDAR HD's 64 and above).
pub fn class_name(class: u8) -> String {
    let name = match class {
        0 => "never classified",
        1 => "unclassified",
        2 => "ground",
        3 => "low vegetation",
        4 => "medium vegetation",
        5 => "high vegetation",
        6 => "building",
        7 => "low point (noise)",
        8 => "model key-point",
        9 => "water",
        10 => "rail",
        11 => "road surface",
        12 => "overlap",
        13 => "wire guard",
        14 => "wire conductor",
        15 => "transmission tower",
        16 => "wire-structure connector",
        17 => "bridge deck",
        18 => "high noise",
        19 => "overhead structure",
        20 => "ignored ground",
        21 => "snow",
        22 => "temporal exclusion",
        26 => "civil structure (AHN)",
        c => return format!("class {c}"),
    };
    name.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_meshed_class_has_a_name_and_a_distinct_colour() {
        let meshed = [2u8, 6, 9, 10, 11, 17];
        let colours: std::collections::HashSet<[u8; 3]> =
            meshed.iter().map(|&c| class_colour(c)).collect();
        assert_eq!(colours.len(), meshed.len());
        assert_eq!(class_name(6), "building");
        assert_eq!(class_name(66), "class 66");
        assert_eq!(class_colour(5), TREE_COLOUR);
    }
}
