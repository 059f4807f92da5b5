//! Iso-surface extraction on the finest grid.
//!
//! The solution is a composite function: on each point, the finest level whose active cells
//! cover it (continuous across levels, because fixed band nodes carry the coarser function).
//! Marching cubes runs on finest cells: first the finest band's cells, then, by flood fill
//! across faces the surface crosses, any finest cell outside the band the surface passes
//! through (walls and gaps that only coarse levels resolve), with node values evaluated from
//! the composite function. Every node has one value and every crossed edge one vertex (keyed by
//! the edge's lower node and axis), so the mesh has no cracks between levels; its only boundary
//! is where the surface meets the domain walls.

use super::domain::Domain;
use super::keys::{self, pack, unpack};
use super::mc::{table, CENTRE, EDGES};
use super::octree::{cell_corners, CORNERS};
use super::solve::{Level, NodeMap};
use crate::mesh::Mesh;
use rayon::prelude::*;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU8, Ordering::Relaxed};

/// Hash map and set of packed keys with the solver's key hash (std's SipHash is several
/// times slower here).
type KeyMap<V> = HashMap<u64, V, std::hash::BuildHasherDefault<super::solve::KeyHasher>>;
type KeySet = HashSet<u64, std::hash::BuildHasherDefault<super::solve::KeyHasher>>;

/// Marks a face corner that stands for its cell's centre vertex (the low bits are the cell).
const CENTRE_REF: u32 = 1 << 31;

/// Extracts the `iso` level set of the composite solution (world coordinates), in the cells of
/// `keep` if given.
pub fn extract(dom: &Domain, levels: &[Level], iso: f32, keep: Option<&CellBox>) -> Extracted {
    let fine = levels.last().expect("at least one level");
    let dims = fine.dims;
    let lim = dims.map(|n| n - 1);
    let inside = |v: f32| v < iso;
    let crossing = |vals: &[f32; 8]| {
        let n = vals.iter().filter(|&&v| inside(v)).count();
        n != 0 && n != 8
    };

    // Band cells the surface crosses: inside-bits per cell, one corner at a time (so no
    // corner table for every cell), then corners for the crossed cells only.
    let mut mask = vec![0u8; fine.cells.len()];
    for (c, d) in CORNERS.iter().enumerate() {
        let idx = keys::lookup_shifted(&fine.cells, &fine.nodes, *d, dims);
        mask.par_iter_mut().zip(idx.par_iter()).for_each(|(m, &n)| {
            if inside(fine.x[n as usize]) {
                *m |= 1 << c;
            }
        });
    }
    let band_keys: Vec<u64> = fine
        .cells
        .iter()
        .zip(&mask)
        .filter(|(_, &m)| m != 0 && m != 255)
        .map(|(&k, _)| k)
        .collect();
    drop(mask);
    let band_corners = cell_corners(&band_keys, &fine.nodes, dims);

    // Flood fill out of the band, in waves: each wave's candidate cells (across the crossed
    // faces of the last wave's cells, outside the band, not seen before) are found, their new
    // corner values computed, and their crossing tested, all in parallel. A cell's values are
    // a function of its key alone, so the cells found are those of a serial fill, in any order
    // (they are sorted below).
    let composite = Composite::new(levels);
    let fine_index = |k: u64| fine.nodes.binary_search(&k).ok().map(|i| i as u32);
    let in_band = |k: u64| fine.cells.binary_search(&k).is_ok();
    let mut extra_vals: KeyMap<f32> = KeyMap::default();
    let corner_keys = |k: u64| {
        let c = unpack(k);
        CORNERS.map(|d| pack(c[0] + d[0] as u32, c[1] + d[1] as u32, c[2] + d[2] as u32))
    };
    // Computes (in parallel) and records the values of the cells' corners that are neither
    // band nodes nor already known.
    let prefetch = |cells: &[u64], extra: &mut KeyMap<f32>| {
        let mut need: Vec<u64> = cells
            .par_iter()
            .flat_map_iter(|&k| corner_keys(k))
            .filter(|&n| fine_index(n).is_none() && !extra.contains_key(&n))
            .collect();
        need.par_sort_unstable();
        need.dedup();
        let vals: Vec<f32> = need
            .par_iter()
            .map(|&n| composite.coarse_value(n))
            .collect();
        extra.extend(need.into_iter().zip(vals));
    };
    let cell_values = |k: u64, extra: &KeyMap<f32>| -> [f32; 8] {
        corner_keys(k).map(|n| match fine_index(n) {
            Some(i) => fine.x[i as usize],
            None => extra[&n],
        })
    };
    // Neighbours of `(k, vals)` across its crossed faces, inside the grid and outside the band.
    let across = |k: u64, vals: &[f32; 8]| {
        let c = unpack(k);
        let mut out = [None; 6];
        for axis in 0..3 {
            for (s, dir) in [-1i32, 1].into_iter().enumerate() {
                // The face's corners: those with this axis bit equal to the side.
                let side = u8::from(dir > 0);
                let n_in = (0..8u8)
                    .filter(|&i| i >> axis & 1 == side && inside(vals[i as usize]))
                    .count();
                if n_in == 0 || n_in == 4 {
                    continue;
                }
                let mut d = [0i32; 3];
                d[axis] = dir;
                if keys::step_in(c, d, lim) {
                    let nk = k.wrapping_add(keys::offset(d));
                    if !in_band(nk) {
                        out[2 * axis + s] = Some(nk);
                    }
                }
            }
        }
        out.into_iter().flatten()
    };
    let mut seen: KeySet = KeySet::default();
    // A kept box's rim (the tile's seam layer, triangulated later by `crate::seams`) seeds the
    // fill too, so every kept cell that meets the rim across a crossed face is found.
    let mut rim: Vec<u64> = keep.map(CellBox::rim).unwrap_or_default();
    rim.retain(|&k| !in_band(k) && seen.insert(k));
    prefetch(&rim, &mut extra_vals);
    let mut candidates: Vec<u64> = rim
        .par_iter()
        .filter_map(|&k| {
            let v = cell_values(k, &extra_vals);
            crossing(&v).then_some(k)
        })
        .flat_map_iter(|k| {
            let v = cell_values(k, &extra_vals);
            across(k, &v).collect::<Vec<_>>()
        })
        .collect();
    drop(rim);
    candidates.par_extend(
        band_keys
            .par_iter()
            .zip(&band_corners)
            .flat_map_iter(|(&k, cn)| across(k, &cn.map(|n| fine.x[n as usize]))),
    );
    let mut extra_cells: Vec<u64> = Vec::new();
    loop {
        candidates.par_sort_unstable();
        candidates.dedup();
        candidates.retain(|&k| seen.insert(k));
        if candidates.is_empty() {
            break;
        }
        prefetch(&candidates, &mut extra_vals);
        let wave: Vec<(u64, [f32; 8])> = candidates
            .par_iter()
            .map(|&k| (k, cell_values(k, &extra_vals)))
            .filter(|(_, v)| crossing(v))
            .collect();
        extra_cells.extend(wave.iter().map(|w| w.0));
        candidates = wave
            .par_iter()
            .flat_map_iter(|(k, v)| across(*k, v))
            .collect();
    }
    drop(seen);
    extra_cells.sort_unstable();

    // One node list: the band's nodes, then the extra nodes in key order.
    let mut extra_nodes: Vec<u64> = extra_vals.keys().copied().collect();
    extra_nodes.sort_unstable();
    let n_band = fine.nodes.len();
    let mut values: Vec<f32> = fine.x.clone();
    values.extend(extra_nodes.iter().map(|k| extra_vals[k]));
    drop(extra_vals);
    let node_index = |k: u64| -> u32 {
        match fine_index(k) {
            Some(i) => i,
            None => (n_band + extra_nodes.binary_search(&k).expect("extra node recorded")) as u32,
        }
    };
    let key_of = |i: usize| {
        if i < n_band {
            fine.nodes[i]
        } else {
            extra_nodes[i - n_band]
        }
    };

    // Cells to triangulate, in a fixed order: band cells, then extra cells (inside `keep`).
    let kept = |k: u64| keep.is_none_or(|b| b.contains(k));
    extra_cells.retain(|&k| kept(k));
    let mut cells: Vec<[u32; 8]> = band_keys
        .iter()
        .zip(band_corners)
        .filter(|(&k, _)| kept(k))
        .map(|(_, c)| c)
        .collect();
    let n_band_cells = cells.len();
    drop(band_keys);
    cells.extend(extra_cells.iter().map(|&k| {
        let c = unpack(k);
        std::array::from_fn(|i| {
            let d = CORNERS[i];
            node_index(pack(
                c[0] + d[0] as u32,
                c[1] + d[1] as u32,
                c[2] + d[2] as u32,
            ))
        })
    }));

    // Vertices: one per crossed edge, numbered by (node, axis) so the order does not depend
    // on the thread count. Flags first (idempotent, so parallel), then a prefix sum.
    let flags: Vec<AtomicU8> = (0..values.len()).map(|_| AtomicU8::new(0)).collect();
    cells.par_iter().for_each(|cn| {
        for &(c, axis) in &EDGES {
            let a = cn[c as usize];
            let b = cn[(c | 1 << axis) as usize];
            if inside(values[a as usize]) != inside(values[b as usize]) {
                flags[a as usize].fetch_or(1 << axis, Relaxed);
            }
        }
    });
    let flags: Vec<u8> = flags.into_iter().map(AtomicU8::into_inner).collect();
    let mut base = Vec::with_capacity(flags.len() + 1);
    let mut n = 0u32;
    for f in &flags {
        base.push(n);
        n += f.count_ones();
    }
    let edge_vertex = |node: u32, axis: u8| -> u32 {
        let f = flags[node as usize];
        debug_assert!(f >> axis & 1 == 1);
        base[node as usize] + (f & ((1 << axis) - 1)).count_ones()
    };
    // Positions from world grid indices, `(index + t) · cell`, so two tiles sharing a grid
    // edge compute the same bits for its vertex (see `crate::seams`).
    let origin = dom.origin_index();
    let mut vertices: Vec<[f64; 3]> = (0..flags.len())
        .into_par_iter()
        .with_min_len(4096)
        .flat_map_iter(|i| {
            let flags = &flags;
            let values = &values;
            let node_index = &node_index;
            let key_of = &key_of;
            (0..3)
                .filter(move |&axis| flags[i] >> axis & 1 == 1)
                .map(move |axis| {
                    let c = unpack(key_of(i));
                    let va = values[i];
                    let mut d = [0i32; 3];
                    d[axis] = 1;
                    let j = node_index(key_of(i).wrapping_add(keys::offset(d))) as usize;
                    let vb = values[j];
                    let t = edge_t(iso, va, vb);
                    let mut g: [f64; 3] = std::array::from_fn(|a| origin[a] + f64::from(c[a]));
                    g[axis] += t;
                    g.map(|x| x * dom.cell)
                })
        })
        .collect();
    let edges: Vec<(u64, u8)> = (0..flags.len())
        .flat_map(|i| {
            let flags = &flags;
            let key_of = &key_of;
            (0..3u8)
                .filter(move |&axis| flags[i] >> axis & 1 == 1)
                .map(move |axis| (key_of(i), axis))
        })
        .collect();

    // Triangles from the case table, in cell order. A loop that needs a centre vertex refers
    // to it as `CENTRE_REF | cell`; centres are numbered after the edge vertices, in cell order.
    let t = table();
    let case_of = |cn: &[u32; 8]| -> usize {
        let mut case = 0usize;
        for (i, &n) in cn.iter().enumerate() {
            if inside(values[n as usize]) {
                case |= 1 << i;
            }
        }
        case
    };
    let vertex = |cn: &[u32; 8], e: u8| {
        let (c, axis) = EDGES[e as usize];
        edge_vertex(cn[c as usize], axis)
    };
    let centres: Vec<(u32, [f64; 3])> = cells
        .par_iter()
        .enumerate()
        .with_min_len(4096)
        .filter_map(|(ci, cn)| {
            let case = case_of(cn);
            let tris = &t.tris[t.start[case] as usize..t.start[case + 1] as usize];
            let ring: Vec<u32> = tris
                .iter()
                .filter(|t| t.contains(&CENTRE))
                .map(|t| vertex(cn, t[2]))
                .collect();
            (!ring.is_empty()).then(|| {
                let mut m = [0.0; 3];
                for &v in &ring {
                    for a in 0..3 {
                        m[a] += vertices[v as usize][a] / ring.len() as f64;
                    }
                }
                (ci as u32, m)
            })
        })
        .collect();
    let first_centre = vertices.len() as u32;
    vertices.extend(centres.iter().map(|c| c.1));
    let mut faces: Vec<[u32; 3]> = cells
        .par_iter()
        .enumerate()
        .with_min_len(4096)
        .flat_map_iter(|(ci, cn)| {
            let case = case_of(cn);
            t.tris[t.start[case] as usize..t.start[case + 1] as usize]
                .iter()
                .map(move |tri| {
                    tri.map(|e| {
                        if e == CENTRE {
                            CENTRE_REF | ci as u32
                        } else {
                            vertex(cn, e)
                        }
                    })
                })
        })
        .collect();
    if !centres.is_empty() {
        faces.par_iter_mut().for_each(|f| {
            for v in f.iter_mut() {
                if *v & CENTRE_REF != 0 {
                    let ci = *v & !CENTRE_REF;
                    let k = centres
                        .binary_search_by_key(&ci, |c| c.0)
                        .expect("centre recorded");
                    *v = first_centre + k as u32;
                }
            }
        });
    }
    let mesh = Mesh {
        vertices,
        faces,
        density: None,
    };
    let extra_values = values[n_band..].to_vec();
    Extracted {
        mesh,
        cells: [n_band_cells, extra_cells.len()],
        edges,
        extra_nodes,
        extra_values,
    }
}

/// What [`extract`] made.
pub struct Extracted {
    /// The surface.
    pub mesh: Mesh,
    /// Cells triangulated inside the finest band and outside it.
    pub cells: [usize; 2],
    /// Per edge vertex (the first vertices of the mesh, before any centre vertex): its grid
    /// edge as (lower node key, axis).
    pub edges: Vec<(u64, u8)>,
    /// Nodes outside the finest band whose values the extraction computed (the corners of
    /// every cell it looked at), sorted, and their values.
    pub extra_nodes: Vec<u64>,
    /// See `extra_nodes`.
    pub extra_values: Vec<f32>,
}

impl Extracted {
    /// The composite value at node `k` where the extraction knows it: a node of the finest
    /// band (`fine`) or one of `extra_nodes`.
    pub fn known_value(&self, fine: &Level, k: u64) -> Option<f32> {
        match fine.nodes.binary_search(&k) {
            Ok(i) => Some(fine.x[i]),
            Err(_) => self
                .extra_nodes
                .binary_search(&k)
                .ok()
                .map(|i| self.extra_values[i]),
        }
    }
}

/// The crossing of an edge whose ends have values `va` (lower node) and `vb`, as a fraction
/// of the edge from the lower node. One formula for every caller, so shared edges agree.
pub fn edge_t(iso: f32, va: f32, vb: f32) -> f64 {
    f64::from((iso - va) / (vb - va)).clamp(0.0, 1.0)
}

/// A box of finest cells, `lo..hi` in x and y (all of z), to triangulate instead of the
/// whole domain: a tile's core without its one-cell seam layer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellBox {
    /// Lowest cell (x, y), inclusive.
    pub lo: [u32; 2],
    /// Highest cell (x, y), exclusive.
    pub hi: [u32; 2],
    /// Cells along z.
    pub nz: u32,
}

impl CellBox {
    fn contains(&self, k: u64) -> bool {
        let c = unpack(k);
        (0..2).all(|a| c[a] >= self.lo[a] && c[a] < self.hi[a])
    }

    /// The ring of cells just outside the box (one cell wide), all of z.
    fn rim(&self) -> Vec<u64> {
        let mut out = Vec::new();
        let (x0, x1) = (self.lo[0].saturating_sub(1), self.hi[0]);
        let (y0, y1) = (self.lo[1].saturating_sub(1), self.hi[1]);
        for y in y0..=y1 {
            for x in x0..=x1 {
                if y == y0 || y == y1 || x == x0 || x == x1 {
                    for z in 0..self.nz {
                        out.push(pack(x, y, z));
                    }
                }
            }
        }
        out
    }
}

/// The solution as one function on finest grid nodes: the finest level where it has the
/// node, else the finest coarser level whose active cells cover it.
pub struct Composite<'a> {
    levels: &'a [Level],
    maps: Vec<NodeMap>,
}

impl<'a> Composite<'a> {
    /// Indexes the coarser levels (they are small; the finest is searched in its sorted nodes).
    pub fn new(levels: &'a [Level]) -> Composite<'a> {
        let maps = levels[..levels.len() - 1]
            .iter()
            .map(|l| NodeMap::new(&l.nodes))
            .collect();
        Composite { levels, maps }
    }

    /// The value at finest node `k` (packed local key).
    pub fn value(&self, k: u64) -> f32 {
        let fine = self.levels.last().expect("at least one level");
        match fine.nodes.binary_search(&k) {
            Ok(i) => fine.x[i],
            Err(_) => self.coarse_value(k),
        }
    }

    /// The value at `k` from the coarser levels only (for nodes outside the finest band).
    fn coarse_value(&self, k: u64) -> f32 {
        let n = self.levels.len();
        let c = unpack(k);
        for d in (0..n - 1).rev() {
            let s = f64::from(1u32 << (n - 1 - d));
            let g = c.map(|x| f64::from(x) / s);
            if let Some(x) = self.levels[d].eval(&self.maps[d], g) {
                return x;
            }
        }
        // The coarsest level is a complete grid, so only a one-level hierarchy gets here.
        0.0
    }
}
