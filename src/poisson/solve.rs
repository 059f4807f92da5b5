//! One level's screened Poisson system and its Gauss–Seidel relaxation.
//!
//! Unknowns are the coefficients `x_i` of the hat functions on the level's *free* nodes (nodes
//! whose whole support lies in active cells); the other nodes of the band are fixed to the
//! coarser level's function. The system (Kazhdan & Hoppe 2013, Eq. 4) is
//!
//! `Σ_j (∫∇B_i·∇B_j + (α/S) Σ_s w_s B_i(s) B_j(s)) x_j = ∫∇B_i·V`,
//!
//! with `V` the area-weighted normals splatted trilinearly onto the nodes of the level where
//! each sample stops refining (this level's present samples here, sparser ones on a coarser
//! level, prolonged: one field whatever the level, as PoissonRecon splats), `w_s` the
//! merged sample areas and `S` the reference cube side. The Laplacian is applied matrix-free from
//! a constant stencil; the screening term through the samples' current values `χ(s)`.
//!
//! Relaxation is 8-colour Gauss–Seidel: nodes with the same coordinate parities never share a
//! cell, so each colour updates in parallel, race-free and in an order independent of the thread
//! count (the result is bit-identical for any number of threads).

use super::domain::Domain;
use super::fem::{corner_weights, side_index, stencil_index, Side, Stencils};
use super::keys::{self, unpack};
use super::octree::{cell_corners, corner_nodes, Samples, CORNERS};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU32, Ordering::Relaxed};

/// One level: its band, its system and its solution.
#[derive(Clone)]
pub struct Level {
    /// Level index (0 = coarsest).
    pub depth: u32,
    /// Cells per axis.
    pub dims: [u32; 3],
    /// Active cells, sorted keys.
    pub cells: Vec<u64>,
    /// Corner nodes of the active cells, sorted keys.
    pub nodes: Vec<u64>,
    /// Solution value per node.
    pub x: Vec<f32>,
}

/// The per-level system, dropped once the level is solved.
struct System {
    /// Free node indices grouped by colour, and the colour boundaries.
    free: Vec<u32>,
    /// Position of each node in `free` (`u32::MAX` for fixed nodes).
    free_slot: Vec<u32>,
    colour: [usize; 9],
    /// Per free node: where its nine neighbour rows start in the node list (see
    /// [`keys::for_each_neighbour`]); 36 bytes a node instead of 108 for 27 indices.
    rows: Vec<[u32; 9]>,
    /// Per free node: wall kind, right-hand side, diagonal.
    kind: Vec<u8>,
    b: Vec<f32>,
    diag: Vec<f32>,
    /// Per free node, a CSR list of (sample index, corner slot).
    inc_start: Vec<u32>,
    inc: Vec<(u32, u8)>,
    /// Per present sample: corner nodes, trilinear weights, screening weight.
    s_corner: Vec<[u32; 8]>,
    s_basis: Vec<[f32; 8]>,
    s_w: Vec<f32>,
}

/// Solver settings for one level.
pub struct Relax {
    /// Gauss–Seidel sweeps.
    pub iters: u32,
    /// Screening weight α.
    pub point_weight: f64,
}

impl Level {
    /// Builds the band's nodes for the given active cells.
    pub fn new(depth: u32, dims: [u32; 3], cells: Vec<u64>) -> Level {
        let nodes = corner_nodes(&cells, dims);
        let x = vec![0.0; nodes.len()];
        Level {
            depth,
            dims,
            cells,
            nodes,
            x,
        }
    }

    /// Sets every node from the coarser level's function (prolongation; exact, as the spaces
    /// nest): fixed nodes keep it, free nodes start from it.
    pub fn prolong_from(&mut self, coarse: &Level) {
        self.x = self.prolong(&coarse.nodes, 0.0f32, |v, w, j| *v += w * coarse.x[j]);
    }

    /// A coarser level's piecewise-trilinear field (values on `coarse_nodes`) on this level's
    /// nodes: the same function, as the spaces nest (used for the normal field of the samples
    /// that stop refining above this level).
    pub fn prolong_field(&self, coarse_nodes: &[u64], field: &[[f32; 3]]) -> Vec<[f32; 3]> {
        self.prolong(coarse_nodes, [0.0f32; 3], |v, w, j| {
            for (a, f) in v.iter_mut().zip(field[j]) {
                *a += w * f;
            }
        })
    }

    /// For every node of this level, `add(value, weight, coarse node)` over the coarse nodes
    /// whose hat functions make up this node's value.
    fn prolong<T: Copy + Send + Sync>(
        &self,
        coarse_nodes: &[u64],
        zero: T,
        add: impl Fn(&mut T, f32, usize) + Sync,
    ) -> Vec<T> {
        let map = NodeMap::new(coarse_nodes);
        self.nodes
            .par_iter()
            .map(|&k| {
                let c = unpack(k);
                let mut v = zero;
                // Each axis: an even coordinate sits on a coarse node, an odd one halfway.
                for corner in 0..8 {
                    let mut w = 1.0f32;
                    let mut q = [0u32; 3];
                    let mut ok = true;
                    for a in 0..3 {
                        let hi = corner >> a & 1 == 1;
                        if c[a].is_multiple_of(2) {
                            if hi {
                                ok = false;
                                break;
                            }
                            q[a] = c[a] / 2;
                        } else {
                            w *= 0.5;
                            q[a] = c[a] / 2 + u32::from(hi);
                        }
                    }
                    if ok {
                        match map.get(keys::pack(q[0], q[1], q[2])) {
                            Some(j) => add(&mut v, w, j as usize),
                            None => debug_assert!(false, "bands do not nest"),
                        }
                    }
                }
                v
            })
            .collect()
    }

    /// Assembles this level's system and relaxes it from the current `x`.
    ///
    /// `inherited` is the normal field of the samples that stopped refining above this level
    /// (on this level's nodes; empty on the coarsest), `refined[i]` whether sample `i` is
    /// resolved again on the next level (`None` on the finest). Returns the field to hand down:
    /// `inherited` plus the samples that stop here.
    pub fn solve(
        &mut self,
        dom: &Domain,
        samples: &Samples,
        relax: &Relax,
        inherited: Vec<[f32; 3]>,
        refined: Option<&[bool]>,
    ) -> Vec<[f32; 3]> {
        let (sys, carry) = self.system(dom, samples, relax.point_weight, inherited, refined);
        if self.depth == 0 {
            self.conjugate_gradients(dom, &sys, relax.iters);
            return carry;
        }
        let x: Vec<AtomicU32> = self.x.iter().map(|v| AtomicU32::new(v.to_bits())).collect();
        let chi: Vec<AtomicU32> = (0..sys.s_w.len()).map(|_| AtomicU32::new(0)).collect();
        let st = Stencils::new(dom.cell_at(self.depth));
        for _ in 0..relax.iters {
            // Refresh the samples' values so rounding does not accumulate across sweeps.
            chi.par_iter().enumerate().for_each(|(s, c)| {
                let v: f32 = (0..8)
                    .map(|k| sys.s_basis[s][k] * load(&x[sys.s_corner[s][k] as usize]))
                    .sum();
                c.store(v.to_bits(), Relaxed);
            });
            for col in 0..8 {
                let range = sys.colour[col]..sys.colour[col + 1];
                range.into_par_iter().with_min_len(1024).for_each(|f| {
                    let i = sys.free[f] as usize;
                    let lap = &st.laplace[sys.kind[f] as usize];
                    let mut r = sys.b[f];
                    keys::for_each_neighbour(&self.nodes, self.nodes[i], &sys.rows[f], |n, j| {
                        r -= lap[n] * load(&x[j]);
                    });
                    let inc = &sys.inc[sys.inc_start[f] as usize..sys.inc_start[f + 1] as usize];
                    for &(s, slot) in inc {
                        r -= sys.s_w[s as usize]
                            * sys.s_basis[s as usize][slot as usize]
                            * load(&chi[s as usize]);
                    }
                    let delta = r / sys.diag[f];
                    x[i].store((load(&x[i]) + delta).to_bits(), Relaxed);
                    for &(s, slot) in inc {
                        let c = &chi[s as usize];
                        let v = load(c) + sys.s_basis[s as usize][slot as usize] * delta;
                        c.store(v.to_bits(), Relaxed);
                    }
                });
            }
        }
        self.x = x
            .into_iter()
            .map(|a| f32::from_bits(a.into_inner()))
            .collect();
        carry
    }

    /// The coarsest level carries the lowest frequencies (for aerial data, the step between
    /// under and above ground across the whole tile), which relaxation barely reduces: solve it
    /// to convergence with conjugate gradients (sequential, so deterministic).
    fn conjugate_gradients(&mut self, dom: &Domain, sys: &System, max_iters: u32) {
        let st = Stencils::new(dom.cell_at(self.depth));
        let n = sys.free.len();
        let apply = |x: &[f64]| -> Vec<f64> {
            // x and the result are indexed by free-node position; fixed nodes contribute
            // through `fixed` below (on the coarsest level every node is free).
            let mut chi = vec![0.0f64; sys.s_w.len()];
            for (s, c) in chi.iter_mut().enumerate() {
                *c = (0..8)
                    .map(|k| {
                        f64::from(sys.s_basis[s][k]) * x[self.slot_of(sys, sys.s_corner[s][k])]
                    })
                    .sum();
            }
            (0..n)
                .map(|f| {
                    let lap = &st.laplace[sys.kind[f] as usize];
                    let mut v = 0.0f64;
                    let key = self.nodes[sys.free[f] as usize];
                    keys::for_each_neighbour(&self.nodes, key, &sys.rows[f], |k, j| {
                        v += f64::from(lap[k]) * x[self.slot_of(sys, j as u32)];
                    });
                    for &(s, slot) in
                        &sys.inc[sys.inc_start[f] as usize..sys.inc_start[f + 1] as usize]
                    {
                        v += f64::from(sys.s_w[s as usize])
                            * f64::from(sys.s_basis[s as usize][slot as usize])
                            * chi[s as usize];
                    }
                    v
                })
                .collect()
        };
        let mut x: Vec<f64> = sys
            .free
            .iter()
            .map(|&i| f64::from(self.x[i as usize]))
            .collect();
        let b: Vec<f64> = sys.b.iter().map(|&v| f64::from(v)).collect();
        let ax = apply(&x);
        let mut r: Vec<f64> = (0..n).map(|i| b[i] - ax[i]).collect();
        let mut p = r.clone();
        let mut rr: f64 = r.iter().map(|v| v * v).sum();
        let bb: f64 = b.iter().map(|v| v * v).sum::<f64>().max(f64::MIN_POSITIVE);
        for _ in 0..max_iters {
            if rr <= 1e-14 * bb {
                break;
            }
            let ap = apply(&p);
            let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
            if pap <= 0.0 {
                break;
            }
            let alpha = rr / pap;
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
            }
            let rr_new: f64 = r.iter().map(|v| v * v).sum();
            let beta = rr_new / rr;
            rr = rr_new;
            for i in 0..n {
                p[i] = r[i] + beta * p[i];
            }
        }
        for (f, &i) in sys.free.iter().enumerate() {
            self.x[i as usize] = x[f] as f32;
        }
    }

    /// Position in the free list of node `j` (every node is free on the coarsest level).
    fn slot_of(&self, sys: &System, j: u32) -> usize {
        debug_assert_eq!(sys.free.len(), self.nodes.len());
        sys.free_slot[j as usize] as usize
    }

    fn system(
        &self,
        dom: &Domain,
        samples: &Samples,
        point_weight: f64,
        inherited: Vec<[f32; 3]>,
        refined: Option<&[bool]>,
    ) -> (System, Vec<[f32; 3]>) {
        let dims = self.dims;
        let h = dom.cell_at(self.depth);
        let scale = f64::from(1u32 << (dom.levels - 1 - self.depth));
        let st = Stencils::new(h);

        // Free nodes: every in-domain cell around them is active.
        let active: Vec<Vec<u32>> = CORNERS
            .par_iter()
            .map(|d| {
                let back = [-d[0], -d[1], -d[2]];
                keys::lookup_shifted(&self.nodes, &self.cells, back, dims.map(|n| n - 1))
            })
            .collect();
        let mut by_colour: [Vec<u32>; 8] = Default::default();
        for (i, &k) in self.nodes.iter().enumerate() {
            let c = unpack(k);
            let free = CORNERS.iter().enumerate().all(|(ci, d)| {
                let inside = (0..3).all(|a| c[a] >= d[a] as u32 && c[a] - (d[a] as u32) < dims[a]);
                !inside || active[ci][i] != u32::MAX
            });
            if free {
                let col = (c[0] & 1) | (c[1] & 1) << 1 | (c[2] & 1) << 2;
                by_colour[col as usize].push(i as u32);
            }
        }
        drop(active);
        let mut colour = [0usize; 9];
        let mut free = Vec::new();
        for col in 0..8 {
            free.extend_from_slice(&by_colour[col]);
            colour[col + 1] = free.len();
        }
        drop(by_colour);
        let free_keys: Vec<u64> = free.iter().map(|&i| self.nodes[i as usize]).collect();
        let mut free_slot = vec![u32::MAX; self.nodes.len()];
        for (f, &i) in free.iter().enumerate() {
            free_slot[i as usize] = f as u32;
        }

        // Neighbour rows (one merge per row, per colour so each list stays sorted).
        let mut rows = vec![[0u32; 9]; free.len()];
        for col in 0..8 {
            let r = colour[col]..colour[col + 1];
            let fk = &free_keys[r.clone()];
            let starts: Vec<Vec<u32>> = (0..9i32)
                .into_par_iter()
                .map(|k| keys::lower_bounds(fk, &self.nodes, [-1, k % 3 - 1, k / 3 - 1]))
                .collect();
            for (j, f) in r.enumerate() {
                for k in 0..9 {
                    rows[f][k] = starts[k][j];
                }
            }
        }
        let kind: Vec<u8> = free_keys
            .iter()
            .map(|&k| {
                let c = unpack(k);
                side_index(std::array::from_fn(|a| Side::of(c[a], dims[a]))) as u8
            })
            .collect();

        // Present samples: corners, weights, screening weights; splat V onto the nodes.
        let present: Vec<usize> = (0..samples.keys.len())
            .filter(|&i| samples.present[i])
            .collect();
        let pkeys: Vec<u64> = present.iter().map(|&i| samples.keys[i]).collect();
        let s_corner = cell_corners(&pkeys, &self.nodes, dims);
        // α per unit area, scaled by 1/h so the screening competes with the Laplacian at every
        // level whatever the cell size (the SPSR paper's unit-cube weight grows with depth).
        // The factor 4 calibrates α against the reference implementation's: on the synthetic
        // city, α = 2 (its default) is near the best here too (mesh→truth 0.064 m at α = 2,
        // 0.062 at 4, 0.10 at 0.5; weaker screening follows the noise less but rounds more).
        let alpha = 4.0 * point_weight / h;
        let mut s_basis = Vec::with_capacity(present.len());
        let mut s_w = Vec::with_capacity(present.len());
        // V: this level's present samples splatted here, plus the samples that stopped
        // refining on a coarser level, at their own resolution (PoissonRecon's adaptive
        // splatting: one field V whatever the level, Kazhdan et al. 2006, §4.4). Without them
        // a fine band near dense samples loses the sparse ones beside it (a wall below a roof
        // edge), and the surface dents there.
        let mut v = if inherited.is_empty() {
            vec![[0f32; 3]; self.nodes.len()]
        } else {
            inherited
        };
        // What the next level inherits: the inherited field plus the samples that stop here.
        let mut carry = if refined.is_some() {
            v.clone()
        } else {
            Vec::new()
        };
        let inv_vol = 1.0 / (h * h * h);
        for (j, &i) in present.iter().enumerate() {
            let cell = unpack(samples.keys[i]);
            let t: [f64; 3] = std::array::from_fn(|a| {
                (samples.pos[i][a] / scale - f64::from(cell[a])).clamp(0.0, 1.0)
            });
            let bw = corner_weights(t);
            let stops = refined.is_some_and(|r| !r[i]);
            for c in 0..8 {
                let node = s_corner[j][c] as usize;
                for a in 0..3 {
                    let add = (samples.normal[i][a] * inv_vol) as f32 * bw[c];
                    v[node][a] += add;
                    if stops {
                        carry[node][a] += add;
                    }
                }
            }
            s_basis.push(bw);
            s_w.push((alpha * samples.weight[i]) as f32);
        }

        // Incidence of free nodes on present sample cells.
        // (`free_keys` is sorted within each colour only, so merge colour by colour.)
        let mut inc_lists: Vec<Vec<u32>> = (0..8).map(|_| Vec::with_capacity(free.len())).collect();
        for col in 0..8 {
            let fk = &free_keys[colour[col]..colour[col + 1]];
            for (slot, d) in CORNERS.iter().enumerate() {
                let back = [-d[0], -d[1], -d[2]];
                inc_lists[slot].extend(keys::lookup_shifted(fk, &pkeys, back, dims.map(|n| n - 1)));
            }
        }
        let mut inc_start = Vec::with_capacity(free.len() + 1);
        let mut inc = Vec::new();
        inc_start.push(0u32);
        for f in 0..free.len() {
            for (slot, list) in inc_lists.iter().enumerate() {
                if list[f] != u32::MAX {
                    inc.push((list[f], slot as u8));
                }
            }
            inc_start.push(inc.len() as u32);
        }
        drop(inc_lists);

        // Right-hand side ∫∇B_i·V and diagonal.
        let (b, diag): (Vec<f32>, Vec<f32>) = (0..free.len())
            .into_par_iter()
            .map(|f| {
                let k = kind[f] as usize;
                let mut b = 0.0f32;
                keys::for_each_neighbour(&self.nodes, free_keys[f], &rows[f], |n, j| {
                    let vj = v[j];
                    b += st.grad[0][k][n] * vj[0]
                        + st.grad[1][k][n] * vj[1]
                        + st.grad[2][k][n] * vj[2];
                });
                let mut d = st.laplace[k][stencil_index([0, 0, 0])];
                for &(s, slot) in &inc[inc_start[f] as usize..inc_start[f + 1] as usize] {
                    let w = s_basis[s as usize][slot as usize];
                    d += s_w[s as usize] * w * w;
                }
                (b, d)
            })
            .unzip();
        let sys = System {
            free,
            free_slot,
            colour,
            rows,
            kind,
            b,
            diag,
            inc_start,
            inc,
            s_corner,
            s_basis,
            s_w,
        };
        (sys, carry)
    }

    /// The level's function at a point in this level's grid units, if the point lies in an
    /// active cell.
    /// A point on a cell face belongs to every cell sharing the face; any active one gives the
    /// same value (the composite function is continuous).
    pub fn eval(&self, map: &NodeMap, g: [f64; 3]) -> Option<f32> {
        let base: [u32; 3] =
            std::array::from_fn(|a| (g[a].floor().max(0.0) as u32).min(self.dims[a] - 1));
        for choice in 0..8u32 {
            let mut c = base;
            let mut ok = true;
            for a in 0..3 {
                if choice >> a & 1 == 1 {
                    // The lower neighbour also holds the point when it sits on the face.
                    if g[a] == f64::from(base[a]) && base[a] > 0 {
                        c[a] -= 1;
                    } else {
                        ok = false;
                    }
                }
            }
            if !ok
                || self
                    .cells
                    .binary_search(&keys::pack(c[0], c[1], c[2]))
                    .is_err()
            {
                continue;
            }
            let t: [f64; 3] = std::array::from_fn(|a| (g[a] - f64::from(c[a])).clamp(0.0, 1.0));
            let w = corner_weights(t);
            let mut v = 0.0;
            for (k, d) in CORNERS.iter().enumerate() {
                let j = map.get(keys::pack(
                    c[0] + d[0] as u32,
                    c[1] + d[1] as u32,
                    c[2] + d[2] as u32,
                ))?;
                v += w[k] * self.x[j as usize];
            }
            return Some(v);
        }
        None
    }
}

#[inline]
fn load(a: &AtomicU32) -> f32 {
    f32::from_bits(a.load(Relaxed))
}

/// A hash from node key to node index.
pub struct NodeMap(std::collections::HashMap<u64, u32, std::hash::BuildHasherDefault<KeyHasher>>);

impl NodeMap {
    /// Indexes a sorted key list.
    pub fn new(nodes: &[u64]) -> NodeMap {
        let mut m =
            std::collections::HashMap::with_capacity_and_hasher(nodes.len(), Default::default());
        for (i, &k) in nodes.iter().enumerate() {
            m.insert(k, i as u32);
        }
        NodeMap(m)
    }
    /// Index of a key.
    #[inline]
    pub fn get(&self, k: u64) -> Option<u32> {
        self.0.get(&k).copied()
    }
}

/// A multiplicative hash for packed keys (they are already well spread in their low bits).
#[derive(Default)]
pub struct KeyHasher(u64);

impl std::hash::Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    }
    fn write_u64(&mut self, k: u64) {
        // MurmurHash3's 64-bit finaliser: every key bit reaches every hash bit.
        let mut h = k ^ (k >> 33);
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        self.0 = h ^ (h >> 33);
    }
}
