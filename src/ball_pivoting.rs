//! Ball-pivoting surface reconstruction (Bernardini, Mittleman, Rushmeier, Silva and Taubin
//! 1999, "The Ball-Pivoting Algorithm for Surface Reconstruction"), one of the paper's four
//! meshing algorithms, with the parameters MeshLab exposes: ball radii, clustering radius and
//! crease angle.
//!
//! A ball of radius ρ that touches three points and holds no other point makes a *seed*
//! triangle. The ball then pivots around each edge of the front (the boundary of what is
//! meshed so far), keeping contact with the edge's two points, until it touches a third
//! point: the first point hit (the smallest pivoting angle) makes the next triangle. A point
//! hit that is already inside the mesh (not on the front), a crease sharper than the angle
//! threshold, or no point at all leaves the edge as a *boundary*. Larger radii then pivot
//! again from the boundary edges and seed what is left, so the smallest radius sets the
//! detail and the larger ones close gaps in the sampling.
//!
//! Triangles keep the orientation of the point normals (each face's normal agrees with its
//! three vertex normals), and every edge has at most two faces with opposite directions, so the
//! result is an oriented, edge-manifold surface with holes where the sampling is sparse (the
//! behaviour the paper reports for ball pivoting on aerial data).

use crate::mesh::{unit, Mesh};
use crate::normals::PointTree;
use glam::DVec3;
use std::collections::{HashMap, HashSet, VecDeque};

/// Ball-pivoting settings.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Ball radii (m), tried in increasing order. Empty: 1.5, 3 and 6 times the mean distance
    /// between neighbouring points.
    pub radii: Vec<f64>,
    /// Points closer than this fraction of the smallest radius to an earlier point are
    /// dropped before meshing (MeshLab's clustering radius, 20%).
    pub clustering: f64,
    /// Largest angle (degrees) between the normals of two triangles sharing an edge; the ball
    /// stops rolling at sharper creases (MeshLab's angle threshold, 90°).
    pub angle: f64,
}

impl Default for Params {
    fn default() -> Params {
        Params {
            radii: Vec::new(),
            clustering: 0.2,
            angle: 90.0,
        }
    }
}

/// What the run did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Stats {
    /// Radii used (m).
    pub radii: Vec<f64>,
    /// Points left after clustering.
    pub points: usize,
    /// Seed triangles.
    pub seeds: usize,
    /// Front edges left as boundaries.
    pub boundary_edges: usize,
}

/// An edge of the front: directed as in its triangle `(a, b, opposite)`, with the centre of
/// the ball that made that triangle.
#[derive(Clone, Copy)]
struct FrontEdge {
    opposite: u32,
    centre: [f64; 3],
    normal: [f64; 3],
    boundary: bool,
}

struct Pivoter<'a> {
    p: &'a [[f64; 3]],
    n: &'a [[f64; 3]],
    tree: PointTree,
    used: Vec<bool>,
    /// Front edges at each vertex (active or boundary).
    front_degree: Vec<u32>,
    front: HashMap<(u32, u32), FrontEdge>,
    queue: VecDeque<(u32, u32)>,
    /// Directed edges of the faces made.
    directed: HashSet<(u32, u32)>,
    faces: Vec<[u32; 3]>,
    cos_crease: f64,
    seeds: usize,
}

/// Meshes `points` with oriented unit `normals` (a zero normal excludes its point).
pub fn reconstruct(
    points: &[[f64; 3]],
    normals: &[[f32; 3]],
    params: &Params,
) -> Result<(Mesh, Stats), String> {
    if points.len() != normals.len() {
        return Err("ball pivoting needs one normal per point".into());
    }
    if !(params.clustering >= 0.0 && params.clustering < 1.0) {
        return Err(format!(
            "clustering {} must be a fraction of the smallest radius, in [0, 1)",
            params.clustering
        ));
    }
    if !(params.angle > 0.0 && params.angle <= 180.0) {
        return Err(format!(
            "angle threshold {}° must be in (0, 180]",
            params.angle
        ));
    }
    let Some(o) = crate::oriented::oriented(points, normals) else {
        return Ok((Mesh::default(), Stats::default()));
    };
    let (lo, local) = (o.lo, &o.points);
    let radii = if params.radii.is_empty() {
        let d = mean_spacing(local);
        vec![1.5 * d, 3.0 * d, 6.0 * d]
    } else {
        let mut r = params.radii.clone();
        if r.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(format!(
                "ball radii {r:?} must be positive numbers of metres"
            ));
        }
        r.sort_by(f64::total_cmp);
        r.dedup();
        r
    };
    let keep = cluster(local, params.clustering * radii[0]);
    let p: Vec<[f64; 3]> = keep.iter().map(|&i| local[i]).collect();
    let n: Vec<[f64; 3]> = keep.iter().map(|&i| o.normals[i]).collect();
    let p32: Vec<[f32; 3]> = p.iter().map(|v| v.map(|c| c as f32)).collect();
    let mut bp = Pivoter {
        p: &p,
        n: &n,
        tree: PointTree::new(&p32),
        used: vec![false; p.len()],
        front_degree: vec![0; p.len()],
        front: HashMap::new(),
        queue: VecDeque::new(),
        directed: HashSet::new(),
        faces: Vec::new(),
        cos_crease: params.angle.to_radians().cos(),
        seeds: 0,
    };
    let order = crate::normals::morton_order(&p32);
    for &rho in &radii {
        // Boundary edges of the last radius pivot again with this one (in key order, so the
        // result does not depend on the map's order).
        let mut again: Vec<(u32, u32)> = bp
            .front
            .iter()
            .filter(|(_, e)| e.boundary)
            .map(|(k, _)| *k)
            .collect();
        again.sort_unstable();
        for k in again {
            if let Some(e) = bp.front.get_mut(&k) {
                e.boundary = false;
                bp.queue.push_back(k);
            }
        }
        bp.expand(rho);
        for &i in &order {
            if !bp.used[i as usize] && bp.seed(i, rho) {
                bp.expand(rho);
            }
        }
    }
    let boundary_edges = bp.front.len();
    let faces = std::mem::take(&mut bp.faces);
    let stats = Stats {
        radii: radii.clone(),
        points: p.len(),
        seeds: bp.seeds,
        boundary_edges,
    };
    let mut mesh = Mesh {
        vertices: p
            .iter()
            .map(|v| std::array::from_fn(|a| v[a] + lo[a]))
            .collect(),
        faces,
        density: None,
    };
    mesh.compact();
    Ok((mesh, stats))
}

impl Pivoter<'_> {
    /// Tries to start a triangle at unused point `i`: the nearest pair of unused neighbours
    /// whose ball of radius `rho` is empty.
    fn seed(&mut self, i: u32, rho: f64) -> bool {
        const TRIES: usize = 16;
        let pi = self.p[i as usize];
        let mut nb = self.within(pi, 2.0 * rho);
        nb.retain(|&(j, _)| j != i && !self.used[j as usize]);
        nb.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        nb.truncate(TRIES);
        for x in 0..nb.len() {
            for y in x + 1..nb.len() {
                let (j, k) = (nb[x].0, nb[y].0);
                // The order whose normal agrees with the points' normals.
                for tri in [[i, j, k], [i, k, j]] {
                    let Some((centre, normal)) = self.ball(tri, rho) else {
                        continue;
                    };
                    if !self.empty(centre, rho, &tri) {
                        continue;
                    }
                    self.add_face(tri);
                    for e in 0..3 {
                        let (a, b, o) = (tri[e], tri[(e + 1) % 3], tri[(e + 2) % 3]);
                        self.push_front((a, b), o, centre, normal);
                    }
                    self.seeds += 1;
                    return true;
                }
            }
        }
        false
    }

    /// Pivots the ball around every active front edge until the front is exhausted.
    fn expand(&mut self, rho: f64) {
        while let Some(key) = self.queue.pop_front() {
            let Some(&edge) = self.front.get(&key) else {
                continue;
            };
            if edge.boundary {
                continue;
            }
            let (a, b) = key;
            match self.pivot(a, b, &edge, rho) {
                Some((k, centre, normal)) if self.can_join(a, b, k) => {
                    self.remove_front(key);
                    self.add_face([b, a, k]);
                    self.join((a, k), b, centre, normal);
                    self.join((k, b), a, centre, normal);
                }
                _ => {
                    if let Some(e) = self.front.get_mut(&key) {
                        e.boundary = true;
                    }
                }
            }
        }
    }

    /// The point the ball first touches as it rolls over edge `a → b` away from the edge's
    /// triangle, with the ball's centre and the new triangle's normal there.
    fn pivot(
        &self,
        a: u32,
        b: u32,
        edge: &FrontEdge,
        rho: f64,
    ) -> Option<(u32, [f64; 3], [f64; 3])> {
        let (pa, pb) = (
            DVec3::from(self.p[a as usize]),
            DVec3::from(self.p[b as usize]),
        );
        let m = 0.5 * (pa + pb);
        let axis = unit(pb - pa);
        let from = DVec3::from(edge.centre) - m;
        // Any centre on the pivoting circle is within |from| of m; a point it touches is
        // within ρ of that centre.
        let reach = from.length() + rho;
        let mut best: Option<(f64, u32, [f64; 3], [f64; 3])> = None;
        for (k, _) in self.within(m.to_array(), reach) {
            if k == a || k == b || k == edge.opposite {
                continue;
            }
            let Some((centre, normal)) = self.ball([b, a, k], rho) else {
                continue;
            };
            let to = DVec3::from(centre) - m;
            // Positive angles turn the ball away from the edge's own triangle (the rotation
            // about a → b that takes its normal toward the side away from `opposite`).
            let mut theta = axis.dot(from.cross(to)).atan2(from.dot(to));
            if theta < 0.0 {
                theta += std::f64::consts::TAU;
            }
            if theta < 1e-9 {
                continue;
            }
            if best.is_none_or(|(t, bk, _, _)| theta < t || (theta == t && k < bk)) {
                best = Some((theta, k, centre, normal));
            }
        }
        let (_, k, centre, normal) = best?;
        let turn = DVec3::from(normal).dot(DVec3::from(edge.normal));
        (turn >= self.cos_crease).then_some((k, centre, normal))
    }

    /// Whether triangle `(b, a, k)` can join the mesh: `k` is new or on the front, and its two
    /// new edges do not repeat an edge in the same direction (orientation, two faces per edge).
    fn can_join(&self, a: u32, b: u32, k: u32) -> bool {
        (!self.used[k as usize] || self.front_degree[k as usize] > 0)
            && !self.directed.contains(&(a, k))
            && !self.directed.contains(&(k, b))
    }

    /// A new face's edge `a → b`: glued to the front edge `b → a` when there is one (both are
    /// then inside the mesh), a new front edge otherwise.
    fn join(&mut self, key: (u32, u32), opposite: u32, centre: [f64; 3], normal: [f64; 3]) {
        let rev = (key.1, key.0);
        if self.front.contains_key(&rev) {
            self.remove_front(rev);
        } else {
            self.push_front(key, opposite, centre, normal);
        }
    }

    fn push_front(&mut self, key: (u32, u32), opposite: u32, centre: [f64; 3], normal: [f64; 3]) {
        self.front.insert(
            key,
            FrontEdge {
                opposite,
                centre,
                normal,
                boundary: false,
            },
        );
        self.front_degree[key.0 as usize] += 1;
        self.front_degree[key.1 as usize] += 1;
        self.queue.push_back(key);
    }

    fn remove_front(&mut self, key: (u32, u32)) {
        if self.front.remove(&key).is_some() {
            self.front_degree[key.0 as usize] -= 1;
            self.front_degree[key.1 as usize] -= 1;
        }
    }

    fn add_face(&mut self, f: [u32; 3]) {
        for e in 0..3 {
            self.directed.insert((f[e], f[(e + 1) % 3]));
            self.used[f[e] as usize] = true;
        }
        self.faces.push(f);
    }

    /// Centre of the ball of radius `rho` through the triangle's points on the side its
    /// (counter-clockwise) normal points to, and that unit normal; `None` when the triangle is
    /// degenerate, wider than the ball, or facing against one of its points' normals.
    fn ball(&self, t: [u32; 3], rho: f64) -> Option<([f64; 3], [f64; 3])> {
        let [p0, p1, p2] = t.map(|i| DVec3::from(self.p[i as usize]));
        let (u, v) = (p1 - p0, p2 - p0);
        let w = u.cross(v);
        let w2 = w.length_squared();
        let scale = u.length_squared().max(v.length_squared());
        if w2 <= 1e-18 * scale * scale {
            return None;
        }
        let normal = w / w2.sqrt();
        if t.iter()
            .any(|&i| normal.dot(DVec3::from(self.n[i as usize])) < 0.0)
        {
            return None;
        }
        // Circumcentre p0 + (|u|² (v × w) + |v|² (w × u)) / (2 |w|²).
        let (a, b) = (v.cross(w), w.cross(u));
        let (uu, vv) = (u.length_squared(), v.length_squared());
        let off = (uu * a + vv * b) / (2.0 * w2);
        let h2 = rho * rho - off.length_squared();
        if h2 <= 0.0 {
            return None;
        }
        let h = h2.sqrt();
        Some(((p0 + off + h * normal).to_array(), normal.to_array()))
    }

    /// Whether the ball at `centre` holds no point but the triangle's (points on its sphere
    /// are allowed).
    fn empty(&self, centre: [f64; 3], rho: f64, t: &[u32; 3]) -> bool {
        let inner = rho * (1.0 - 1e-7);
        self.within(centre, rho).into_iter().all(|(k, _)| {
            t.contains(&k) || DVec3::from(self.p[k as usize]).distance(centre.into()) >= inner
        })
    }

    fn within(&self, q: [f64; 3], r: f64) -> Vec<(u32, f32)> {
        // The tree holds f32 positions: widen the radius by their rounding.
        let r = r as f32 * (1.0 + 1e-5) + 1e-5;
        self.tree.within(&q.map(|c| c as f32), r * r)
    }
}

/// Mean distance from each point to its nearest neighbour.
fn mean_spacing(p: &[[f64; 3]]) -> f64 {
    let p32: Vec<[f32; 3]> = p.iter().map(|v| v.map(|c| c as f32)).collect();
    let tree = PointTree::new(&p32);
    let mut sum = 0.0;
    let mut n = 0usize;
    for q in &p32 {
        if let Some(&(_, d2)) = tree.nearest(q, 2).get(1) {
            if d2 > 0.0 {
                sum += f64::from(d2).sqrt();
                n += 1;
            }
        }
    }
    if n == 0 {
        1.0
    } else {
        sum / n as f64
    }
}

/// Indices of the points kept when each point closer than `r` to a kept one (in input
/// order) is dropped.
fn cluster(p: &[[f64; 3]], r: f64) -> Vec<usize> {
    if r <= 0.0 {
        return (0..p.len()).collect();
    }
    let cell = |v: &[f64; 3]| v.map(|c| (c / r).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::new();
    let mut keep = Vec::new();
    for (i, v) in p.iter().enumerate() {
        let c = cell(v);
        let mut near = false;
        'search: for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(list) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        if list
                            .iter()
                            .any(|&j| DVec3::from(p[j]).distance(DVec3::from(*v)) < r)
                        {
                            near = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        if !near {
            grid.entry(c).or_default().push(i);
            keep.push(i);
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere(n: usize, r: f64) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
        // Fibonacci sphere: near-uniform points with their outward normals.
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let s = (1.0 - z * z).sqrt();
                let t = golden * i as f64;
                let u = [s * t.cos(), s * t.sin(), z];
                (u.map(|c| c * r), u.map(|c| c as f32))
            })
            .unzip()
    }

    /// A densely sampled sphere becomes a closed, consistently oriented, edge-manifold surface
    /// whose vertices are the samples and whose faces lie within the chord sag of the sphere.
    #[test]
    fn closes_a_sphere() {
        let (p, n) = sphere(4000, 10.0);
        let (m, s) = reconstruct(&p, &n, &Params::default()).unwrap();
        let topo = m.topology();
        assert_eq!(topo.non_manifold_edges, 0, "{topo:?}");
        assert_eq!(topo.boundary_edges, 0, "{topo:?} {s:?}");
        assert_eq!(topo.misoriented_edges, 0, "{topo:?}");
        assert_eq!(topo.components, 1);
        assert_eq!(topo.euler, 2, "a sphere's Euler characteristic");
        assert!(
            m.vertices.len() > 3990,
            "{} of 4000 samples used",
            m.vertices.len()
        );
        for f in &m.faces {
            let [a, b, c] = f.map(|v| DVec3::from(m.vertices[v as usize]));
            let centroid = (a + b + c) / 3.0;
            let w = (b - a).cross(c - a);
            assert!(w.dot(centroid) > 0.0, "face points inward");
            let r = centroid.length();
            assert!(r > 9.9 && r <= 10.0 + 1e-9, "{r}");
        }
    }

    /// A plane with a square gap wider than every ball: the gap stays a hole (one boundary
    /// loop inside the outer border), and the rest is covered.
    #[test]
    fn leaves_holes_the_ball_cannot_cross() {
        let mut p = Vec::new();
        for j in 0..60 {
            for i in 0..60 {
                let (x, y) = (i as f64 * 0.5, j as f64 * 0.5);
                if (12.0..18.0).contains(&x) && (12.0..18.0).contains(&y) {
                    continue;
                }
                // Jitter so no four points are co-circular (not on the outer border, which
                // `holes` recognises by lying on the bounding box).
                let edge = i == 0 || j == 0 || i == 59 || j == 59;
                let h = if edge {
                    0.0
                } else {
                    ((i * 7919 + j * 104_729) % 1000) as f64 / 1000.0
                };
                p.push([x + 0.1 * h, y + 0.1 * (1.0 - h), 0.01 * h]);
            }
        }
        let n = vec![[0.0f32, 0.0, 1.0]; p.len()];
        let params = Params {
            radii: vec![0.5, 1.0],
            ..Params::default()
        };
        let (m, _) = reconstruct(&p, &n, &params).unwrap();
        let topo = m.topology();
        assert_eq!(topo.non_manifold_edges + topo.misoriented_edges, 0);
        assert_eq!(topo.components, 1);
        let area: f64 = m.faces.iter().map(|f| m.face_area(f)).sum();
        // 29.5² minus the 6.5² gap (its jittered rim moves it a little).
        let expect = 29.5 * 29.5 - 6.5 * 6.5;
        assert!((area - expect).abs() < 0.03 * expect, "{area} vs {expect}");
        assert_eq!(crate::eval::holes(&m), 1, "the gap");
        assert_eq!(m.vertices.len(), p.len(), "every sample is a vertex");
    }

    #[test]
    fn bad_parameters_are_errors() {
        let (p, n) = sphere(100, 1.0);
        for params in [
            Params {
                radii: vec![-1.0],
                ..Params::default()
            },
            Params {
                clustering: 1.5,
                ..Params::default()
            },
            Params {
                angle: 0.0,
                ..Params::default()
            },
        ] {
            assert!(reconstruct(&p, &n, &params).is_err(), "{params:?}");
        }
        assert!(reconstruct(&p, &n[..5], &Params::default()).is_err());
    }
}
