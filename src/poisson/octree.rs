//! The adaptive hierarchy: oriented samples merged per cell on every level, and on each level the
//! band of active cells around the samples (the sparse equivalent of an octree's nodes at one
//! depth). A level's function lives on the corners of its active cells; nodes whose hat support
//! leaves the band are fixed to the coarser level's function (the cascadic scheme of Kazhdan &
//! Hoppe 2013, §4), so the hierarchy behaves like a complete octree refined around the samples.

use super::domain::Domain;
use super::keys::{self, pack};
use rayon::prelude::*;

/// Oriented samples merged per cell of one level.
#[derive(Default)]
pub struct Samples {
    /// Cell key of each merged sample, sorted and unique.
    pub keys: Vec<u64>,
    /// Weighted mean position, in finest-grid units.
    pub pos: Vec<[f64; 3]>,
    /// Sum of area-weighted normals (m²).
    pub normal: Vec<[f64; 3]>,
    /// Sum of sample areas (m²).
    pub weight: Vec<f64>,
    /// Number of input points merged.
    pub count: Vec<u32>,
    /// Index of the merged sample one level coarser that contains this one.
    pub parent: Vec<u32>,
    /// True when this level resolves the sample (its parent cell held `samples_per_node`).
    pub present: Vec<bool>,
}

impl Samples {
    /// Merges points per finest cell. `area` is each point's share of the surface (m²).
    pub fn finest(dom: &Domain, pts: &[[f64; 3]], nrm: &[[f32; 3]], area: &[f32]) -> Samples {
        let lim = dom.dims.map(|n| n - 1);
        let mut order: Vec<(u64, u32)> = pts
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let g = dom.to_grid(*p);
                let c: [u32; 3] =
                    std::array::from_fn(|a| (g[a].floor().max(0.0) as u32).min(lim[a]));
                (pack(c[0], c[1], c[2]), i as u32)
            })
            .collect();
        order.par_sort_unstable();
        let mut s = Samples::default();
        for (k, i) in order {
            let i = i as usize;
            let w = f64::from(area[i]);
            let g = dom.to_grid(pts[i]);
            let n = nrm[i].map(f64::from);
            if s.keys.last() != Some(&k) {
                s.keys.push(k);
                s.pos.push([0.0; 3]);
                s.normal.push([0.0; 3]);
                s.weight.push(0.0);
                s.count.push(0);
            }
            let j = s.keys.len() - 1;
            for a in 0..3 {
                s.pos[j][a] += w * g[a];
                s.normal[j][a] += w * n[a];
            }
            s.weight[j] += w;
            s.count[j] += 1;
        }
        s.finish();
        s
    }

    /// Merges these samples per parent cell; records each sample's parent.
    pub fn coarser(&mut self) -> Samples {
        let mut order: Vec<(u64, u64, u32)> = self
            .keys
            .iter()
            .enumerate()
            .map(|(i, &k)| (keys::parent(k), k, i as u32))
            .collect();
        order.par_sort_unstable();
        let mut s = Samples::default();
        self.parent = vec![0; self.keys.len()];
        for (pk, _, i) in order {
            let i = i as usize;
            if s.keys.last() != Some(&pk) {
                s.keys.push(pk);
                s.pos.push([0.0; 3]);
                s.normal.push([0.0; 3]);
                s.weight.push(0.0);
                s.count.push(0);
            }
            let j = s.keys.len() - 1;
            let w = self.weight[i];
            for a in 0..3 {
                s.pos[j][a] += w * self.pos[i][a];
                s.normal[j][a] += self.normal[i][a];
            }
            s.weight[j] += w;
            s.count[j] += self.count[i];
            self.parent[i] = j as u32;
        }
        s.finish();
        s
    }

    fn finish(&mut self) {
        for j in 0..self.keys.len() {
            let w = self.weight[j];
            if w > 0.0 {
                for a in 0..3 {
                    self.pos[j][a] /= w;
                }
            }
        }
        self.present = vec![true; self.keys.len()];
    }

    /// Per sample of this level, whether any of its children on the next finer level is
    /// present (the sample is resolved again there).
    pub fn refined_in(&self, finer: &Samples) -> Vec<bool> {
        let mut r = vec![false; self.keys.len()];
        for (i, &p) in finer.parent.iter().enumerate() {
            if finer.present[i] {
                r[p as usize] = true;
            }
        }
        r
    }

    /// Keys of the present samples.
    pub fn present_keys(&self) -> Vec<u64> {
        self.keys
            .iter()
            .zip(&self.present)
            .filter(|(_, &p)| p)
            .map(|(&k, _)| k)
            .collect()
    }
}

/// Merged samples for every level, coarsest first, with `present` set: a level resolves a sample
/// when the cell one level up held at least `samples_per_node` points (PoissonRecon's adaptivity:
/// sparse points only shape the coarse solution, so they cannot create fine-scale noise).
pub fn sample_levels(finest: Samples, levels: u32, samples_per_node: f32) -> Vec<Samples> {
    let mut out = vec![finest];
    for _ in 1..levels {
        let c = out.last_mut().unwrap().coarser();
        out.push(c);
    }
    out.reverse();
    for d in 1..out.len() {
        let (up, down) = out.split_at_mut(d);
        let up = &up[d - 1];
        let s = &mut down[0];
        for i in 0..s.keys.len() {
            let p = s.parent[i] as usize;
            s.present[i] = up.present[p] && up.count[p] as f32 >= samples_per_node;
        }
    }
    out
}

/// Cells by which a level above the finest dilates its present sample cells.
///
/// A level's band ends where its nodes are fixed to the coarser level's function, so a band
/// one cell wide forces every level's correction to vanish a cell from the samples, and the
/// coarser level's rounding there (at a roof edge, on sparse ground) stays in the surface.
/// Wider bands above the finest level let each level correct that before the next one starts.
/// Measured on the 1.1M-point synthetic city at depth 10 (`tools/bench_poisson.sh quick`):
/// mesh→truth mean 0.108 m with one cell, 0.085 with two, 0.083 with three, 0.084 with four;
/// widening the finest level's band as well costs 45% more memory and gains nothing.
const COARSE_BAND: u32 = 3;

/// Active cells of every level, coarsest first: each level's present sample cells dilated by one
/// cell (the support of the degree-1 basis) on the finest level and by [`COARSE_BAND`] cells
/// above it, plus the parents of the finer level's cells so the bands nest; the coarsest level
/// is complete.
pub fn active_cells(dom: &Domain, samples: &[Samples]) -> Vec<Vec<u64>> {
    let levels = dom.levels as usize;
    let mut cells: Vec<Vec<u64>> = vec![Vec::new(); levels];
    for d in (0..levels).rev() {
        let dims = dom.dims_at(d as u32);
        let lim = dims.map(|n| n - 1);
        if d == 0 {
            let mut all = Vec::with_capacity((dims[0] * dims[1] * dims[2]) as usize);
            for z in 0..dims[2] {
                for y in 0..dims[1] {
                    for x in 0..dims[0] {
                        all.push(pack(x, y, z));
                    }
                }
            }
            cells[0] = all;
            continue;
        }
        let mut c = keys::dilate(&samples[d].present_keys(), lim);
        if d + 1 < levels {
            for _ in 1..COARSE_BAND {
                c = keys::dilate(&c, lim);
            }
        }
        if d + 1 < levels {
            let p = keys::parents(&cells[d + 1]);
            c = union(&c, &p);
        }
        cells[d] = c;
    }
    cells
}

fn union(a: &[u64], b: &[u64]) -> Vec<u64> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        let next = match (a.get(i), b.get(j)) {
            (Some(&x), Some(&y)) if x == y => {
                i += 1;
                j += 1;
                x
            }
            (Some(&x), Some(&y)) if x < y => {
                i += 1;
                x
            }
            (Some(_), Some(&y)) => {
                j += 1;
                y
            }
            (Some(&x), None) => {
                i += 1;
                x
            }
            (None, Some(&y)) => {
                j += 1;
                y
            }
            (None, None) => unreachable!(),
        };
        out.push(next);
    }
    out
}

/// The eight corner steps of a cell, by corner index `cx + 2 cy + 4 cz`.
pub const CORNERS: [[i32; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [1, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [0, 1, 1],
    [1, 1, 1],
];

/// Sorted node keys: the corners of the cells.
pub fn corner_nodes(cells: &[u64], dims: [u32; 3]) -> Vec<u64> {
    keys::shifted_union(cells, &CORNERS, dims)
}

/// For each cell, the index of each of its eight corners in `nodes`.
pub fn cell_corners(cells: &[u64], nodes: &[u64], dims: [u32; 3]) -> Vec<[u32; 8]> {
    let per: Vec<Vec<u32>> = CORNERS
        .par_iter()
        .map(|&d| keys::lookup_shifted(cells, nodes, d, dims))
        .collect();
    (0..cells.len())
        .map(|i| std::array::from_fn(|c| per[c][i]))
        .collect()
}
