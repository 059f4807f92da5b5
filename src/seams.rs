//! Crack-free seams between tiles.
//!
//! Every tile of a build is solved on its own (core plus skirt), so two neighbours' solutions
//! differ near their shared border, and cropping each at the border would leave cracks. The
//! mechanism that makes them meet exactly:
//!
//! 1. **One world grid.** All tiles are solved on the same finest grid: one cell size for the
//!    region, with the tile size a whole number of cells, and grid index 0 at the tiling grid's
//!    origin. Each tile's grid spans its own points' height range (padded and snapped to the
//!    grid), so a flat tile next to a tower solves a short column. Tile borders lie on grid
//!    planes, and every
//!    vertex position is computed from world grid indices as `(index + t) · cell`, so the same
//!    grid edge with the same `t` gives the same bits in any tile.
//! 2. **Solve pass** ([`Solved::new`]): each tile is triangulated in its core except the one
//!    cell thick layer along its border (the *seam layer*), and the solution is sampled at every
//!    node of that layer ([`Border`]). Values are shifted by the tile's own iso-value, so the
//!    surface is the zero set of `χ − iso` in every tile.
//! 3. **Stitch pass** ([`stitch`]): on each border plane node, the shifted values of every tile
//!    whose core touches the node (two on an edge, four at a corner) are averaged, in tile-key
//!    order so every tile computes the same bits; above or below a tile's column its end value
//!    stands in (the surface near a border runs among points that both tiles hold, so it
//!    crosses the border inside both columns). The seam layer is then triangulated with the
//!    same marching-cubes table: a cell face on the border plane has the same four averaged
//!    corner values in both tiles, so both draw the same segments there (the table resolves
//!    each face from its own corners only) with the same vertices. Faces on the layer's inner
//!    side have the tile's own values, exactly as the interior used them, and reuse the
//!    interior's vertices (matched by grid edge).
//!
//! The union of the tiles' meshes is then one surface whose only boundary is the region's
//! outer border. A tile's re-stitch needs only its neighbours' small border files, so a
//! changed tile re-solves itself and re-stitches its eight neighbours.

use crate::mesh::Mesh;
use crate::poisson::extract::{edge_t, CellBox};
use crate::poisson::keys::{pack, unpack};
use crate::poisson::mc::{table, CENTRE, EDGES};
use crate::poisson::octree::CORNERS;
use crate::poisson::Solution;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use tiling::TileKey;

/// Bumped when the border file layout changes.
pub const BORDER_VERSION: u32 = 2;

/// A tile core on the world grid: node indices of its corners (x, y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Core {
    /// Tile key (orders the average on shared nodes).
    pub key: TileKey,
    /// Lowest node (x, y).
    pub lo: [i64; 2],
    /// Highest node (x, y).
    pub hi: [i64; 2],
}

/// An interior vertex on the seam layer's inner side: its grid edge and index in the mesh.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RimVertex {
    /// World grid index of the edge's lower node.
    pub node: [i64; 3],
    /// Axis of the edge.
    pub axis: u8,
    /// Vertex index in the interior mesh.
    pub vertex: u32,
}

/// A tile's solution on its seam layer, what its neighbours need to stitch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Border {
    /// [`BORDER_VERSION`].
    pub version: u32,
    /// Digest of the inputs this was solved from (chunk and settings).
    pub digest: String,
    /// Tile.
    pub key: TileKey,
    /// Finest cell (m).
    pub cell: f64,
    /// The tile's iso-value.
    pub iso: f32,
    /// Core corners, world node indices (x, y).
    pub lo: [i64; 2],
    /// See `lo`.
    pub hi: [i64; 2],
    /// World z index of the first node of every column, and nodes per column.
    pub z0: i64,
    /// See `z0`.
    pub nz: u32,
    /// Solution values: `nz` per column, columns in [`layer_columns`] order. Packed in files
    /// (see [`packed_f32`]).
    #[serde(with = "packed_f32")]
    pub values: Vec<f32>,
    /// Interior vertices on the layer's inner side.
    pub rim: Vec<RimVertex>,
}

impl Border {
    /// The border file's bytes: the border in bincode, values packed, then zstd.
    pub fn encode(&self) -> Result<Vec<u8>, String> {
        let plain = bincode::serde::encode_to_vec(self, bincode::config::standard())
            .map_err(|e| format!("border encoding: {e}"))?;
        zstd::bulk::compress(&plain, 3).map_err(|e| format!("border compression: {e}"))
    }

    /// Reads [`Border::encode`]'s bytes; an error for a damaged file or another version.
    pub fn decode(bytes: &[u8]) -> Result<Border, String> {
        let plain = zstd::decode_all(bytes).map_err(|e| format!("not a border file: {e}"))?;
        let (b, _): (Border, usize) = bincode::serde::decode_from_slice(
            &plain,
            bincode::config::standard().with_limit::<{ 1 << 31 }>(),
        )
        .map_err(|e| format!("damaged border file: {e}"))?;
        if b.version != BORDER_VERSION {
            return Err(format!(
                "border file version {} (this citytile writes {BORDER_VERSION})",
                b.version
            ));
        }
        Ok(b)
    }
}

/// Border values as bytes that compress: each value's bits minus the previous value's bits
/// (the values along a column change slowly, so the differences are small integers), split
/// into four byte planes (low bytes first). Lossless; zstd then takes a border file to about
/// a third of the plain f32 values (measured on the synthetic city: 1.25 MB to 0.40 MB, where
/// zstd on plain f32 gave 1.08 MB).
mod packed_f32 {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        pack(v).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        let bytes = Vec::<u8>::deserialize(d)?;
        unpack(&bytes).ok_or_else(|| serde::de::Error::custom("packed values not a multiple of 4"))
    }

    pub fn pack(v: &[f32]) -> Vec<u8> {
        let n = v.len();
        let mut out = vec![0u8; 4 * n];
        let mut prev = 0u32;
        for (i, x) in v.iter().enumerate() {
            let d = x.to_bits().wrapping_sub(prev);
            prev = x.to_bits();
            for (p, b) in d.to_le_bytes().into_iter().enumerate() {
                out[p * n + i] = b;
            }
        }
        out
    }

    pub fn unpack(bytes: &[u8]) -> Option<Vec<f32>> {
        if !bytes.len().is_multiple_of(4) {
            return None;
        }
        let n = bytes.len() / 4;
        let mut prev = 0u32;
        Some(
            (0..n)
                .map(|i| {
                    let d = u32::from_le_bytes(std::array::from_fn(|p| bytes[p * n + i]));
                    prev = prev.wrapping_add(d);
                    f32::from_bits(prev)
                })
                .collect(),
        )
    }
}

/// The solve pass's result for one tile.
pub struct Solved {
    /// The surface in the core minus the seam layer (frame coordinates).
    pub interior: Mesh,
    /// The seam layer's values.
    pub border: Border,
}

/// The node columns (x, y) of a core's seam layer: the border planes and the planes one cell
/// inside them, in (y, x) order.
pub fn layer_columns(lo: [i64; 2], hi: [i64; 2]) -> Vec<[i64; 2]> {
    let near = |v: i64, a: usize| v <= lo[a] + 1 || v >= hi[a] - 1;
    let mut out = Vec::new();
    for y in lo[1]..=hi[1] {
        for x in lo[0]..=hi[0] {
            if near(x, 0) || near(y, 1) {
                out.push([x, y]);
            }
        }
    }
    out
}

impl Solved {
    /// Triangulates `sol` inside `core` except the seam layer and samples the layer.
    pub fn new(sol: &mut Solution, core: &Core) -> Result<Solved, String> {
        let dom = sol.dom.clone();
        let o = dom.origin_index().map(|v| v as i64);
        let lo: [i64; 2] = std::array::from_fn(|a| core.lo[a] - o[a]);
        let hi: [i64; 2] = std::array::from_fn(|a| core.hi[a] - o[a]);
        if (0..2).any(|a| lo[a] < 0 || hi[a] > i64::from(dom.dims[a]) || hi[a] - lo[a] < 4) {
            return Err(format!(
                "tile {}: its core (nodes {:?}..{:?}) is not inside the solver's grid, or is \
                 narrower than 4 cells; use a smaller cell size",
                core.key, core.lo, core.hi
            ));
        }
        let keep = CellBox {
            lo: [(lo[0] + 1) as u32, (lo[1] + 1) as u32],
            hi: [(hi[0] - 1) as u32, (hi[1] - 1) as u32],
            nz: dom.dims[2],
        };
        let ext = sol.extract(Some(&keep));
        let inner = [keep.lo, keep.hi];
        let rim: Vec<RimVertex> = ext
            .edges
            .iter()
            .enumerate()
            .filter_map(|(v, &(k, axis))| {
                let a = unpack(k);
                let mut b = a;
                b[axis as usize] += 1;
                let on_side = (0..2).any(|s| {
                    inner
                        .iter()
                        .any(|bound| a[s] == bound[s] && b[s] == bound[s])
                });
                on_side.then(|| RimVertex {
                    node: std::array::from_fn(|i| i64::from(a[i]) + o[i]),
                    axis,
                    vertex: v as u32,
                })
            })
            .collect();
        let nz = dom.dims[2] + 1;
        let columns = layer_columns(core.lo, core.hi);
        let nodes: Vec<[u32; 3]> = columns
            .iter()
            .flat_map(|c| (0..nz).map(move |z| [(c[0] - o[0]) as u32, (c[1] - o[1]) as u32, z]))
            .collect();
        // The layer's nodes are the corners of the rim cells the extraction evaluated.
        let known: Option<Vec<f32>> = sol.levels.last().and_then(|fine| {
            nodes
                .par_iter()
                .map(|n| ext.known_value(fine, pack(n[0], n[1], n[2])))
                .collect()
        });
        let values = known.unwrap_or_else(|| sol.values(&nodes));
        Ok(Solved {
            interior: ext.mesh,
            border: Border {
                version: BORDER_VERSION,
                digest: String::new(),
                key: core.key,
                cell: dom.cell,
                iso: sol.iso,
                lo: core.lo,
                hi: core.hi,
                z0: o[2],
                nz,
                values,
                rim,
            },
        })
    }

    /// Keeps the interior faces `keep` marks, and every face touching a rim vertex (the seam
    /// layer attaches there), renumbering the rim.
    pub fn retain_with_rim(&mut self, keep: &[bool]) {
        let mut on_rim = vec![false; self.interior.vertices.len()];
        for r in &self.border.rim {
            on_rim[r.vertex as usize] = true;
        }
        let map = self
            .interior
            .retain_faces_map(|i, f| keep[i] || f.iter().any(|&v| on_rim[v as usize]));
        for r in &mut self.border.rim {
            r.vertex = map[r.vertex as usize];
        }
    }
}

/// One node of the seam layer as the stitch sees it.
#[derive(Clone, Copy)]
struct Node {
    /// On the tile's border plane (value averaged with the neighbours).
    plane: bool,
    /// The tile's own value (non-plane nodes).
    raw: f32,
    /// Value minus iso (plane nodes: the average over the tiles sharing the node).
    shifted: f32,
}

/// The stitch pass for one tile: triangulates its seam layer from the shared border values
/// (`own` and its neighbours' borders, any order) and joins it to `interior`. Small closed
/// pieces that do not reach the border (below the grid's resolution) are dropped. Frame
/// coordinates in and out.
pub fn stitch(
    interior: Mesh,
    own: &Border,
    neighbours: &[Border],
    min_piece: usize,
) -> Result<Mesh, String> {
    for n in neighbours {
        if n.cell != own.cell {
            return Err(format!(
                "tile {} was solved on another grid than tile {} (cell {} m vs {} m); rebuild \
                 both (delete the build's meshes folder)",
                n.key, own.key, n.cell, own.cell
            ));
        }
    }
    let mut tiles: Vec<&Border> = neighbours
        .iter()
        .filter(|n| n.key != own.key)
        .chain(std::iter::once(own))
        .collect();
    tiles.sort_by_key(|t| (t.key.j, t.key.i));
    let index: Vec<Columns> = tiles.iter().map(|t| Columns::new(t.lo, t.hi)).collect();
    let own_at = tiles
        .iter()
        .position(|t| t.key == own.key)
        .expect("own tile listed");
    let nz = own.nz as i64;
    let [x0, y0] = own.lo;
    let [x1, y1] = own.hi;
    let node = |x: i64, y: i64, z: i64| -> Node {
        let plane = x == x0 || x == x1 || y == y0 || y == y1;
        let zi = (z - own.z0) as usize;
        let col = index[own_at].get(x, y);
        let raw = own.values[col * own.nz as usize + zi];
        if !plane {
            return Node {
                plane,
                raw,
                shifted: raw - own.iso,
            };
        }
        let mut sum = 0.0f64;
        let mut n = 0u32;
        for (t, idx) in tiles.iter().zip(&index) {
            if x >= t.lo[0] && x <= t.hi[0] && y >= t.lo[1] && y <= t.hi[1] {
                // Tiles solve over their own height ranges: above or below a neighbour's
                // column, its end value stands in (it is far from the surface there: every
                // point near the border is in both tiles, and each range is padded beyond
                // its points). Every tile sharing the node computes the same bits.
                let zt = (z - t.z0).clamp(0, i64::from(t.nz) - 1) as usize;
                let v = t.values[idx.get(x, y) * t.nz as usize + zt];
                sum += f64::from(v) - f64::from(t.iso);
                n += 1;
            }
        }
        Node {
            plane,
            raw,
            shifted: (sum / f64::from(n)) as f32,
        }
    };
    let inside = |n: &Node| {
        if n.plane {
            n.shifted < 0.0
        } else {
            n.raw < own.iso
        }
    };

    let mut mesh = interior;
    let mut seam_vertex = vec![false; mesh.vertices.len()];
    let mut by_edge: HashMap<([i64; 3], u8), u32> = own
        .rim
        .iter()
        .map(|r| ((r.node, r.axis), r.vertex))
        .collect();
    let t = table();
    let cell = own.cell;
    for cy in y0..y1 {
        for cx in x0..x1 {
            if !(cx == x0 || cx == x1 - 1 || cy == y0 || cy == y1 - 1) {
                continue;
            }
            for cz in own.z0..own.z0 + nz - 1 {
                let corner: [[i64; 3]; 8] = std::array::from_fn(|i| {
                    let d = CORNERS[i];
                    [
                        cx + i64::from(d[0]),
                        cy + i64::from(d[1]),
                        cz + i64::from(d[2]),
                    ]
                });
                let vals: [Node; 8] = std::array::from_fn(|i| {
                    let c = corner[i];
                    node(c[0], c[1], c[2])
                });
                let mut case = 0usize;
                for (i, v) in vals.iter().enumerate() {
                    if inside(v) {
                        case |= 1 << i;
                    }
                }
                let tris = &t.tris[t.start[case] as usize..t.start[case + 1] as usize];
                if tris.is_empty() {
                    continue;
                }
                let mut vertex_of = |e: u8, mesh: &mut Mesh, seam: &mut Vec<bool>| -> u32 {
                    let (c, axis) = EDGES[e as usize];
                    let (a, b) = (c as usize, (c | 1 << axis) as usize);
                    let key = (corner[a], axis);
                    if let Some(&v) = by_edge.get(&key) {
                        return v;
                    }
                    let (va, vb) = (vals[a], vals[b]);
                    let tt = if !va.plane && !vb.plane {
                        edge_t(own.iso, va.raw, vb.raw)
                    } else {
                        edge_t(0.0, va.shifted, vb.shifted)
                    };
                    let mut g = corner[a].map(|v| v as f64);
                    g[axis as usize] += tt;
                    let v = mesh.vertices.len() as u32;
                    mesh.vertices.push(g.map(|x| x * cell));
                    seam.push(va.plane && vb.plane);
                    by_edge.insert(key, v);
                    v
                };
                let ring: Vec<u32> = tris
                    .iter()
                    .filter(|tri| tri.contains(&CENTRE))
                    .map(|tri| vertex_of(tri[2], &mut mesh, &mut seam_vertex))
                    .collect();
                let centre = (!ring.is_empty()).then(|| {
                    let mut m = [0.0; 3];
                    for &v in &ring {
                        for (a, x) in m.iter_mut().enumerate() {
                            *x += mesh.vertices[v as usize][a] / ring.len() as f64;
                        }
                    }
                    mesh.vertices.push(m);
                    seam_vertex.push(false);
                    mesh.vertices.len() as u32 - 1
                });
                for tri in tris {
                    let f = tri.map(|e| {
                        if e == CENTRE {
                            centre.expect("centre made")
                        } else {
                            vertex_of(e, &mut mesh, &mut seam_vertex)
                        }
                    });
                    mesh.faces.push(f);
                }
            }
        }
    }
    drop_unanchored_pieces(&mut mesh, &seam_vertex, min_piece);
    Ok(mesh)
}

/// The column numbers of a core's seam layer ([`layer_columns`] order) by node (x, y), in a
/// dense table over the core (the stitch looks one up for every corner it visits).
struct Columns {
    lo: [i64; 2],
    width: i64,
    index: Vec<u32>,
}

impl Columns {
    fn new(lo: [i64; 2], hi: [i64; 2]) -> Columns {
        let width = hi[0] - lo[0] + 1;
        let mut index = vec![u32::MAX; (width * (hi[1] - lo[1] + 1)) as usize];
        for (i, c) in layer_columns(lo, hi).into_iter().enumerate() {
            index[((c[1] - lo[1]) * width + c[0] - lo[0]) as usize] = i as u32;
        }
        Columns { lo, width, index }
    }

    /// The column of node (x, y), which must be on the layer.
    fn get(&self, x: i64, y: i64) -> usize {
        let i = self.index[((y - self.lo[1]) * self.width + x - self.lo[0]) as usize];
        assert!(i != u32::MAX, "node ({x}, {y}) is not on the seam layer");
        i as usize
    }
}

/// Drops connected pieces with fewer than `min_faces` faces unless they reach a border plane
/// (the neighbour holds the rest of such a piece).
fn drop_unanchored_pieces(mesh: &mut Mesh, seam_vertex: &[bool], min_faces: usize) {
    let mut uf = crate::mesh::UnionFind::new(mesh.vertices.len());
    for f in &mesh.faces {
        uf.union(f[0], f[1]);
        uf.union(f[0], f[2]);
    }
    let mut size = vec![0usize; mesh.vertices.len()];
    let mut anchored = vec![false; mesh.vertices.len()];
    let roots: Vec<u32> = mesh.faces.iter().map(|f| uf.find(f[0])).collect();
    for &r in &roots {
        size[r as usize] += 1;
    }
    for (v, &s) in seam_vertex.iter().enumerate() {
        if s {
            anchored[uf.find(v as u32) as usize] = true;
        }
    }
    mesh.retain_faces(|i, _| {
        let r = roots[i] as usize;
        anchored[r] || size[r] >= min_faces
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Packing is lossless for every bit pattern (NaN payloads, signed zeros, infinities,
    /// subnormals), and a border file round-trips; a damaged or foreign file is an error.
    #[test]
    fn border_file_round_trips() {
        let mut values: Vec<f32> = (0..5000).map(|i| (i as f32 * 0.013).sin() * 0.3).collect();
        values.extend([
            f32::NAN,
            f32::from_bits(0x7fc0_1234),
            -0.0,
            0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MIN_POSITIVE / 3.0,
            f32::MAX,
        ]);
        let packed = packed_f32::pack(&values);
        let back = packed_f32::unpack(&packed).unwrap();
        assert_eq!(
            back.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert!(packed_f32::unpack(&packed[1..]).is_none());
        let b = Border {
            version: BORDER_VERSION,
            digest: "d".into(),
            key: TileKey { i: 3, j: -2 },
            cell: 0.5,
            iso: 0.25,
            lo: [0, 0],
            hi: [5, 5],
            z0: -4,
            nz: 9,
            values: values[..5000].to_vec(),
            rim: vec![RimVertex {
                node: [1, 2, 3],
                axis: 2,
                vertex: 7,
            }],
        };
        let bytes = b.encode().unwrap();
        assert!(bytes.len() < 4 * 5000 / 2, "{} bytes", bytes.len());
        assert_eq!(Border::decode(&bytes).unwrap(), b);
        assert!(Border::decode(&bytes[..bytes.len() / 2]).is_err());
        assert!(Border::decode(b"not a border").is_err());
        let old = Border { version: 1, ..b };
        let e = Border::decode(&old.encode().unwrap()).unwrap_err();
        assert!(e.contains("version 1"), "{e}");
    }

    #[test]
    fn layer_columns_are_the_two_outer_rings() {
        let c = layer_columns([0, 0], [5, 5]);
        // 6×6 nodes minus the 2×2 nodes in the middle.
        assert_eq!(c.len(), 36 - 4);
        assert!(!c.contains(&[2, 2]) && !c.contains(&[3, 3]));
        assert!(c.contains(&[1, 3]) && c.contains(&[4, 2]) && c.contains(&[0, 0]));
        let mut sorted = c.clone();
        sorted.sort_by_key(|p| (p[1], p[0]));
        assert_eq!(sorted, c);
    }
}
