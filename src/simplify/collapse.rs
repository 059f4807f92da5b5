//! Error-bounded half-edge collapse with quadric errors (Garland and Heckbert 1997) that keeps
//! a manifold mesh manifold.
//!
//! Each vertex carries the area-weighted quadric of the planes of the faces merged into it. A
//! collapse `u → v` moves no vertex: `u` goes, its faces are handed to `v`, so every surviving
//! position is an input position, bit for bit. Collapses are ordered by the quadric error, the
//! area-weighted RMS distance of `v` from the planes of both quadrics,
//! `sqrt((Q_u + Q_v)(v) / (A_u + A_v))`: sweeps over the vertices in index order with a rising
//! threshold, each vertex taking its cheapest allowed collapse within it ("multiple choice",
//! Wu and Kobbelt 2002; on a Montpellier leaf as few faces as a global queue, 2.6× faster).
//!
//! That RMS lets a small patch stray far inside a large flat one, so the bound itself is
//! checked on the input's vertices (Klein, Liebich and Straßer 1996 bound the Hausdorff
//! distance the same way): every removed vertex is kept with the face nearest to it, and a
//! collapse is made only if every removed vertex held by the faces it changes, `u` included,
//! stays within the bound of the new faces around `v`. So every input vertex lies within the
//! bound of the result, and the result's vertices are input vertices.
//!
//! A collapse is also refused when it would
//! - break the link condition (Dey et al. 1999): `u` and `v` may share no neighbour but the
//!   third vertices of their one or two common faces; otherwise two sheets would be pinched
//!   together along an edge (meshoptimizer does not check this);
//! - turn a face by more than [`MAX_TURN_COS`] (a flip or a fold);
//! - make a face thinner than [`MIN_QUALITY`] that was not already so (slivers).
//!
//! - join two of the caller's locked vertices by a new edge: those are shared with a
//!   neighbouring mesh, which could draw the same edge, and the union would have an edge of
//!   four faces.
//!
//! Locked vertices (the caller's, the topological border, and any vertex whose faces do not
//! form one disk) are never removed; others may collapse onto them.

use crate::mesh::distance::point_triangle;
use crate::mesh::Mesh;
use glam::DVec3;

/// A collapse may turn no face further than this (cosine between its old and new normal: 60°).
const MAX_TURN_COS: f64 = 0.5;

/// Triangle quality `4√3·area / Σ edge²` (1 equilateral, 0 degenerate) below which a new face
/// counts as a sliver; a collapse may not make one unless its face was one already.
const MIN_QUALITY: f64 = 0.15;

/// Collapses are queued while their quadric error is within this many times the bound: the
/// bound itself is checked on the input's vertices, and the RMS is only an order. (On a
/// Montpellier leaf at 0.05 m: 160k faces with 1×, 138k with 1.5×, 128k with 3×; the measured
/// p99 deviation stayed within the bound.)
const QUADRIC_SLACK: f64 = 2.0;

/// A symmetric 4×4 quadric: `xx xy xz xw yy yz yw zz zw ww`.
#[derive(Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    /// `area · (n·p + d)²` for the plane through `p` with unit normal `n`.
    fn plane(n: [f64; 3], d: f64, area: f64) -> Quadric {
        let [a, b, c] = n;
        Quadric(
            [
                a * a,
                a * b,
                a * c,
                a * d,
                b * b,
                b * c,
                b * d,
                c * c,
                c * d,
                d * d,
            ]
            .map(|x| x * area),
        )
    }

    fn add(&mut self, o: &Quadric) {
        for (x, y) in self.0.iter_mut().zip(o.0) {
            *x += y;
        }
    }

    fn eval(&self, p: [f64; 3]) -> f64 {
        let q = &self.0;
        let [x, y, z] = p;
        let v = q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9];
        v.max(0.0)
    }
}

/// Twice the area vector of a triangle, and its quality.
fn shape(p: [[f64; 3]; 3]) -> (DVec3, f64) {
    let [a, b, c] = p.map(DVec3::from);
    let (e0, e1, e2) = (b - a, c - b, a - c);
    let n = e0.cross(c - a);
    let area2 = n.length();
    let edges = e0.length_squared() + e1.length_squared() + e2.length_squared();
    // 4√3 · area / Σ edge², with area = area2 / 2.
    let q = if edges > 0.0 {
        2.0 * 3f64.sqrt() * area2 / edges
    } else {
        0.0
    };
    (n, q)
}

/// A face of a candidate fan with its plane (unit normal and offset; zero for a degenerate face,
/// which then never skips).
struct FanFace {
    face: u32,
    corners: [[f64; 3]; 3],
    normal: DVec3,
    offset: f64,
}

impl FanFace {
    fn new(face: u32, corners: [[f64; 3]; 3]) -> FanFace {
        let (n, _) = shape(corners);
        let l = n.length();
        let normal = if l > 0.0 { n / l } else { DVec3::ZERO };
        FanFace {
            face,
            corners,
            normal,
            offset: -normal.dot(corners[0].into()),
        }
    }
}

/// Buffers reused across candidate collapses.
#[derive(Default)]
struct Scratch {
    nv: Vec<u32>,
    fan: Vec<FanFace>,
}

/// The collapse state: positions about a centre, faces, and each vertex's faces.
struct State {
    pos: Vec<[f64; 3]>,
    faces: Vec<[u32; 3]>,
    alive: Vec<bool>,
    around: Vec<Vec<u32>>,
    quadric: Vec<Quadric>,
    area: Vec<f64>,
    locked: Vec<bool>,
    /// The caller's locks: vertices a neighbouring mesh shares.
    shared: Vec<bool>,
    /// Removed input vertices held by each face (nearest to it when it was last changed).
    held: Vec<Vec<u32>>,
    /// Each input vertex's bound (m).
    bound: Vec<f64>,
}

impl State {
    fn neighbours(&self, u: u32, out: &mut Vec<u32>) {
        out.clear();
        for &f in &self.around[u as usize] {
            out.extend(self.faces[f as usize].iter().copied().filter(|&w| w != u));
        }
        out.sort_unstable();
        out.dedup();
    }

    fn cost(&self, u: u32, v: u32) -> f64 {
        let (u, v) = (u as usize, v as usize);
        let mut q = self.quadric[u];
        q.add(&self.quadric[v]);
        let a = self.area[u] + self.area[v];
        if a > 0.0 {
            (q.eval(self.pos[v]) / a).sqrt()
        } else {
            0.0
        }
    }

    /// Whether `u → v` keeps the mesh manifold, unflipped and free of new slivers.
    /// On success `assign` holds where each vertex the collapse moves is to be kept.
    /// `nu` holds `u`'s neighbours ([`State::neighbours`]); `fan` and `nv` are scratch.
    fn can_collapse(
        &self,
        u: u32,
        v: u32,
        nu: &[u32],
        scratch: &mut Scratch,
        assign: &mut Vec<(u32, u32)>,
    ) -> bool {
        let pv = self.pos[v as usize];
        for &f in &self.around[u as usize] {
            let t = self.faces[f as usize];
            if t.contains(&v) {
                continue;
            }
            let old = t.map(|w| self.pos[w as usize]);
            let new = t.map(|w| if w == u { pv } else { self.pos[w as usize] });
            let (n0, q0) = shape(old);
            let (n1, q1) = shape(new);
            let (l0, l1) = (n0.length(), n1.length());
            if l1 == 0.0 || (l0 > 0.0 && n0.dot(n1) < MAX_TURN_COS * l0 * l1) {
                return false;
            }
            if q1 < MIN_QUALITY && q1 < q0 {
                return false;
            }
        }
        let nv = &mut scratch.nv;
        self.neighbours(v, nv);
        // Link condition: common neighbours = third vertices of the faces on the edge.
        let mut opposite = 0usize;
        for &f in &self.around[u as usize] {
            let t = self.faces[f as usize];
            if t.contains(&v) {
                opposite += 1;
                // Every inner vertex keeps three faces at least: a closed piece never folds
                // into two faces back to back.
                let w = t
                    .iter()
                    .copied()
                    .find(|&w| w != u && w != v)
                    .expect("a triangle");
                if !self.locked[w as usize] && self.around[w as usize].len() <= 3 {
                    return false;
                }
            }
        }
        if opposite == 0
            || self.around[u as usize].len() + self.around[v as usize].len() < 3 + 2 * opposite
        {
            return false;
        }
        let (mut i, mut j, mut common) = (0, 0, 0usize);
        while i < nu.len() && j < nv.len() {
            match nu[i].cmp(&nv[j]) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    common += 1;
                    i += 1;
                    j += 1;
                }
            }
        }
        if common != opposite {
            return false;
        }
        // No new edge between two shared vertices: the neighbouring mesh may draw the same
        // edge on its side, and the two would meet as one edge of four faces.
        if self.shared[v as usize]
            && nu
                .iter()
                .any(|&w| w != v && self.shared[w as usize] && nv.binary_search(&w).is_err())
        {
            return false;
        }
        self.within_bound(u, v, &mut scratch.fan, assign)
    }

    /// The faces around `v` after `u → v` into `fan`.
    fn new_fan(&self, u: u32, v: u32, fan: &mut Vec<FanFace>) {
        fan.clear();
        let pv = self.pos[v as usize];
        for &f in &self.around[v as usize] {
            let t = self.faces[f as usize];
            if !t.contains(&u) {
                fan.push(FanFace::new(f, t.map(|w| self.pos[w as usize])));
            }
        }
        for &f in &self.around[u as usize] {
            let t = self.faces[f as usize];
            if !t.contains(&v) {
                let c = t.map(|w| if w == u { pv } else { self.pos[w as usize] });
                fan.push(FanFace::new(f, c));
            }
        }
    }

    /// Whether `u` and every vertex held by `u`'s faces lie within the bound of the faces
    /// around `v` after `u → v`; `assign` gets a face for each: its nearest, or the first
    /// within half its bound (nearer faces need not be searched for).
    fn within_bound(
        &self,
        u: u32,
        v: u32,
        fan: &mut Vec<FanFace>,
        assign: &mut Vec<(u32, u32)>,
    ) -> bool {
        assign.clear();
        self.new_fan(u, v, fan);
        if fan.is_empty() {
            return false;
        }
        let held = std::iter::once(u).chain(
            self.around[u as usize]
                .iter()
                .flat_map(|&f| self.held[f as usize].iter().copied()),
        );
        for w in held {
            let p = self.pos[w as usize];
            let bound = self.bound[w as usize];
            let (mut best, mut at) = (f64::INFINITY, fan[0].face);
            for ff in fan.iter() {
                // The distance to a triangle is at least the distance to its plane.
                if (ff.normal.dot(p.into()) + ff.offset).abs() >= best {
                    continue;
                }
                let d = point_triangle(p, ff.corners);
                if d < best {
                    (best, at) = (d, ff.face);
                    if d <= 0.5 * bound {
                        break;
                    }
                }
            }
            if best > bound {
                return false;
            }
            assign.push((at, w));
        }
        true
    }

    /// Makes `u → v`, keeping the moved vertices where `assign` says.
    fn collapse(&mut self, u: u32, v: u32, assign: &[(u32, u32)]) {
        for &f in &self.around[u as usize] {
            self.held[f as usize].clear();
        }
        for &(f, w) in assign.iter() {
            self.held[f as usize].push(w);
        }
        let faces = std::mem::take(&mut self.around[u as usize]);
        for &f in &faces {
            let t = &mut self.faces[f as usize];
            if t.contains(&v) {
                self.alive[f as usize] = false;
                for w in *t {
                    if w != u {
                        self.around[w as usize].retain(|&g| g != f);
                    }
                }
            } else {
                for w in t.iter_mut() {
                    if *w == u {
                        *w = v;
                    }
                }
                self.around[v as usize].push(f);
            }
        }
        let q = self.quadric[u as usize];
        self.quadric[v as usize].add(&q);
        self.area[v as usize] += self.area[u as usize];
    }
}

/// `mesh` simplified by collapses that keep every input vertex within its `bound` (m) of the
/// result, the vertices flagged in `lock` kept. Returns the faces (input vertex numbers) and
/// the largest quadric error collapsed.
pub fn collapse_to_error(mesh: &Mesh, lock: &[bool], bound: &[f64]) -> (Vec<[u32; 3]>, f64) {
    let n = mesh.vertices.len();
    let (lo, hi) = mesh.bounds();
    let c: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
    let pos: Vec<[f64; 3]> = mesh
        .vertices
        .iter()
        .map(|v| (DVec3::from(*v) - DVec3::from(c)).to_array())
        .collect();
    let faces: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .copied()
        .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
        .collect();
    let mut around: Vec<Vec<u32>> = vec![Vec::new(); n];
    let mut quadric = vec![Quadric::default(); n];
    let mut area = vec![0.0; n];
    for (i, f) in faces.iter().enumerate() {
        let (nrm, _) = shape(f.map(|v| pos[v as usize]));
        let l = nrm.length();
        for &v in f {
            around[v as usize].push(i as u32);
        }
        if l == 0.0 {
            continue;
        }
        let unit = nrm / l;
        let d = -unit.dot(pos[f[0] as usize].into());
        // Each vertex takes a third of the face's area.
        let q = Quadric::plane(unit.to_array(), d, l / 6.0);
        for &v in f {
            quadric[v as usize].add(&q);
            area[v as usize] += l / 6.0;
        }
    }
    let mut s = State {
        pos,
        alive: vec![true; faces.len()],
        faces,
        around,
        quadric,
        area,
        locked: lock.to_vec(),
        shared: lock.to_vec(),
        held: Vec::new(),
        bound: bound.to_vec(),
    };
    s.held = vec![Vec::new(); s.faces.len()];
    lock_non_disks(&mut s);
    let mut ring = Vec::new();
    let mut scratch = Scratch::default();
    let mut worst = 0.0f64;
    let mut assign = Vec::new();
    let mut targets: Vec<(u64, u32)> = Vec::new();
    // Cheap collapses everywhere first; the last threshold twice, for what the others opened.
    let sweeps = [1.0 / 16.0, 1.0 / 8.0, 0.25, 0.5, 1.0, 1.0];
    for sweep in sweeps {
        for u in 0..n as u32 {
            if s.locked[u as usize] || s.around[u as usize].is_empty() {
                continue;
            }
            let limit = sweep * QUADRIC_SLACK * s.bound[u as usize];
            s.neighbours(u, &mut ring);
            targets.clear();
            targets.extend(ring.iter().filter_map(|&v| {
                let c = s.cost(u, v);
                (c <= limit).then_some((c.to_bits(), v))
            }));
            targets.sort_unstable();
            let Some(&(cost, v)) = targets
                .iter()
                .find(|&&(_, v)| s.can_collapse(u, v, &ring, &mut scratch, &mut assign))
            else {
                continue;
            };
            worst = worst.max(f64::from_bits(cost));
            s.collapse(u, v, &assign);
        }
    }
    let out = s
        .faces
        .iter()
        .zip(&s.alive)
        .filter(|(_, a)| **a)
        .map(|(f, _)| *f)
        .collect();
    (out, worst)
}

/// Locks every vertex whose faces are not one closed disk (its edges each used twice among
/// them): the topological border, and non-manifold vertices.
fn lock_non_disks(s: &mut State) {
    let mut edges: Vec<(u32, u32)> = Vec::new();
    for u in 0..s.pos.len() {
        if s.locked[u] {
            continue;
        }
        if s.around[u].is_empty() {
            s.locked[u] = true;
            continue;
        }
        // The link of `u`: the edge opposite `u` in each of its faces, undirected. A disk's
        // link is one cycle: each link vertex used twice, and as many edges as vertices.
        edges.clear();
        for &f in &s.around[u] {
            let t = s.faces[f as usize];
            let k = t.iter().position(|&w| w == u as u32).expect("face of u");
            let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
            edges.push((a.min(b), a.max(b)));
        }
        edges.sort_unstable();
        let dup = edges.windows(2).any(|w| w[0] == w[1]);
        let mut ends: Vec<u32> = edges.iter().flat_map(|&(a, b)| [a, b]).collect();
        ends.sort_unstable();
        let mut ok = !dup;
        let mut i = 0;
        let mut distinct = 0;
        while ok && i < ends.len() {
            let mut j = i;
            while j < ends.len() && ends[j] == ends[i] {
                j += 1;
            }
            ok = j - i == 2;
            distinct += 1;
            i = j;
        }
        // One cycle, not several: walk it.
        if ok && !single_cycle(&edges, distinct) {
            ok = false;
        }
        if !ok {
            s.locked[u] = true;
        }
    }
}

/// Whether `edges` (each vertex used twice) form one cycle through all `count` vertices.
fn single_cycle(edges: &[(u32, u32)], count: usize) -> bool {
    let start = edges[0].0;
    let (mut prev, mut at) = (edges[0].0, edges[0].1);
    let mut steps = 1;
    while at != start {
        let next = edges.iter().find_map(|&(a, b)| {
            if a == at && b != prev {
                Some(b)
            } else if b == at && a != prev {
                Some(a)
            } else {
                None
            }
        });
        let Some(next) = next else {
            return false;
        };
        prev = at;
        at = next;
        steps += 1;
        if steps > count {
            return false;
        }
    }
    steps == count
}
