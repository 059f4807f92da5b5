//! Colours from the point cloud for the vertices no view textures: each takes the colour of the
//! nearest stored point that has one (not all-zero), in the tile (core and skirt) under it,
//! within [`MAX_DISTANCE`].

use crate::error::{Error, Io, Result};
use crate::normals::PointTree;
use crate::plan::Plan;
use std::collections::BTreeMap;
use tiling::chunk::{ChunkFile, FLAG_HAS_RGB};
use tiling::TileKey;

/// Per vertex of `vertices` (world coordinates) with `want` set: the 8-bit colour of the
/// nearest coloured point of its tile's chunk (`None` where that tile has no coloured point,
/// no chunk, or the vertex is not wanted). Tiles are read one at a time, in key order.
pub fn cloud_colours(
    plan: &Plan,
    manifest: &tiling::Manifest,
    vertices: &[[f64; 3]],
    want: &[bool],
) -> Result<Vec<Option<[u8; 3]>>> {
    let mut out = vec![None; vertices.len()];
    let stored: std::collections::BTreeSet<TileKey> =
        manifest.tiles.iter().map(|t| t.key).collect();
    let mut by_tile: BTreeMap<TileKey, Vec<usize>> = BTreeMap::new();
    for (i, v) in vertices.iter().enumerate() {
        if !want[i] {
            continue;
        }
        // The tile under it, or (on the region's outer edge, where that tile has no points)
        // a stored tile whose skirt holds it.
        let own = plan.grid.key_of(v[0], v[1]);
        let key = if stored.contains(&own) {
            Some(own)
        } else {
            stored.iter().copied().find(|k| {
                let b = plan.grid.skirt_bounds(*k);
                v[0] >= b.min[0] && v[0] <= b.max[0] && v[1] >= b.min[1] && v[1] <= b.max[1]
            })
        };
        if let Some(k) = key {
            by_tile.entry(k).or_default().push(i);
        }
    }
    for (key, idx) in by_tile {
        let Some(entry) = manifest.tiles.iter().find(|t| t.key == key) else {
            continue;
        };
        let path = plan.chunk_path(&entry.file);
        let chunk = ChunkFile::open(&path).map_err(|e| Error::io(Io::Open, &path, e))?;
        let (points, colours): (Vec<[f64; 3]>, Vec<[u8; 3]>) = chunk
            .records()
            .iter()
            // All-zero RGB is a LAS file's "not colourised" (IGN LiDAR HD before colouring).
            .filter(|r| {
                r.flags & FLAG_HAS_RGB != 0
                    && r.rgb != [0; 3]
                    && r.pos.iter().all(|c| c.is_finite())
            })
            .map(|r| (chunk.world(r), r.rgb.map(|c| (c >> 8) as u8)))
            .unzip();
        nearest_colours(
            &points,
            &colours,
            vertices,
            &idx,
            Some(MAX_DISTANCE),
            &mut out,
        );
    }
    Ok(out)
}

/// The stored tiles whose points may fall within `bounds` (`[x0, y0, x1, y1]`).
pub fn tiles_in<'a>(
    plan: &Plan,
    manifest: &'a tiling::Manifest,
    bounds: [f64; 4],
) -> Vec<&'a tiling::TileEntry> {
    let [x0, y0, x1, y1] = bounds;
    manifest
        .tiles
        .iter()
        .filter(|t| {
            let b = plan.grid.skirt_bounds(t.key);
            !(b.max[0] < x0 || b.min[0] > x1 || b.max[1] < y0 || b.min[1] > y1)
        })
        .collect()
}

/// Calls `put` with each coloured surface point (world x, y, z and 8-bit colour) of `tiles`
/// within `bounds` (`[x0, y0, x1, y1]`): points whose class is a surface class or in no list
/// (and not green by its NDVI), as the surface is meshed from; vegetation and its crowns are
/// not the surface's colour. Tiles are read one at a time, in order.
pub fn surface_points_in(
    plan: &Plan,
    tiles: &[&tiling::TileEntry],
    bounds: [f64; 4],
    mut put: impl FnMut([f64; 3], [u8; 3]),
) -> Result<()> {
    use crate::classes::Role;
    let [x0, y0, x1, y1] = bounds;
    for t in tiles {
        let path = plan.chunk_path(&t.file);
        let chunk = ChunkFile::open(&path).map_err(|e| Error::io(Io::Open, &path, e))?;
        for r in chunk.records() {
            let surface = match plan.classes.role(r.class) {
                Role::Surface => true,
                Role::Other => !plan.classes.vegetated(r.class, r.ndvi),
                Role::Vegetation | Role::Noise => false,
            };
            if !surface || r.flags & FLAG_HAS_RGB == 0 || r.rgb == [0; 3] {
                continue;
            }
            let p = chunk.world(r);
            if p[0] >= x0 && p[0] < x1 && p[1] > y0 && p[1] <= y1 && p[2].is_finite() {
                put(p, r.rgb.map(|c| (c >> 8) as u8));
            }
        }
    }
    Ok(())
}

/// How far (m) a vertex takes the colour of the nearest coloured point: a wall's middle is a
/// few metres from its foot and top, but a tile whose only coloured points are a neighbour's
/// (an orthophoto's edge) must not smear them over itself.
pub const MAX_DISTANCE: f32 = 5.0;

/// For each vertex `vertices[i]` with `i` in `which`: the colour of the nearest of `points`
/// (`colours` in step) into `out[i]`, when it is within `max_distance` (m; `None`: any);
/// nothing when there are no points. Positions are taken
/// relative to the first point, so f32 keeps millimetres at city coordinates.
pub fn nearest_colours(
    points: &[[f64; 3]],
    colours: &[[u8; 3]],
    vertices: &[[f64; 3]],
    which: &[usize],
    max_distance: Option<f32>,
    out: &mut [Option<[u8; 3]>],
) {
    let Some(o) = points.first().copied() else {
        return;
    };
    let local = |p: &[f64; 3]| -> [f32; 3] { std::array::from_fn(|a| (p[a] - o[a]) as f32) };
    let pos: Vec<[f32; 3]> = points.iter().map(local).collect();
    let tree = PointTree::new(&pos);
    for &i in which {
        if let Some((k, d2)) = tree.nearest_one(&local(&vertices[i])) {
            if max_distance.is_none_or(|m| d2 <= m * m) {
                out[i] = Some(colours[k as usize]);
            }
        }
    }
}
