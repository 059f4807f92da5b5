//! Greedy projection triangulation (Marton, Rusu and Beetz 2009, "On Fast Surface
//! Reconstruction Methods for Large and Noisy Point Clouds"; PCL's
//! `GreedyProjectionTriangulation`), one of the paper's four meshing algorithms, with PCL's
//! parameters.
//!
//! The mesh grows from a seed point through a queue of *fringe* points. Each point taken from
//! the queue (the source) gets its *umbrella*: its neighbours within `mu` times its nearest
//! neighbour's distance (at most `search_radius`, at most `max_neighbours` of them) whose
//! normals deviate from its own by at most `max_surface_angle` are projected onto its tangent
//! plane and sorted by angle around it. Neighbours hidden behind a nearer one are skipped, as
//! PCL skips points that are not visible (here a neighbour is visible when no other lies in
//! the circle on the segment to it as diameter: its Gabriel neighbours in the plane).
//! Consecutive visible neighbours make a triangle with the source where the triangle's angles
//! lie between `min_angle` and `max_angle`, at each of its three corners its sector is free of
//! the faces already there (no fold-over), and no edge gets a second face of the same
//! direction (so edges stay manifold and consistently oriented). A point whose faces close
//! around it is complete and takes no more; the source's new neighbours join the fringe.
//!
//! This is the method's core, not a port of PCL's implementation: PCL tracks the fringe's
//! boundary edges to test visibility against them, which this version replaces by the Gabriel
//! test, the per-corner sector test and a check that no complete point lies inside a new
//! triangle.

use crate::mesh::unit;
use crate::mesh::Mesh;
use crate::normals::PointTree;
use glam::DVec3;
use std::collections::{HashSet, VecDeque};

/// Greedy projection settings (PCL's names and defaults where PCL has them).
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Neighbourhood radius as a multiple of the nearest neighbour's distance (PCL's `mu`).
    pub mu: f64,
    /// Neighbours considered per point.
    pub max_neighbours: usize,
    /// Largest edge length (m); 0: from the point spacing (10 × the mean nearest-neighbour
    /// distance).
    pub search_radius: f64,
    /// Smallest triangle angle (degrees).
    pub min_angle: f64,
    /// Largest triangle angle (degrees).
    pub max_angle: f64,
    /// Largest angle (degrees) between a source's normal and a neighbour's.
    pub max_surface_angle: f64,
    /// Normals are consistently oriented (otherwise a neighbour's normal counts up to sign).
    pub normal_consistency: bool,
}

impl Default for Params {
    fn default() -> Params {
        Params {
            mu: 2.5,
            max_neighbours: 100,
            search_radius: 0.0,
            min_angle: 10.0,
            max_angle: 120.0,
            max_surface_angle: 45.0,
            normal_consistency: true,
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum State {
    /// Not reached yet.
    Free,
    /// Queued to get its umbrella.
    Fringe,
    /// Had its turn, umbrella still open: other sources may still attach faces to it (and it
    /// gets another turn when they do).
    Boundary,
    /// Its faces close around it.
    Done,
}

/// Meshes `points` with unit `normals` (a zero normal excludes its point).
pub fn reconstruct(
    points: &[[f64; 3]],
    normals: &[[f32; 3]],
    params: &Params,
) -> Result<Mesh, String> {
    if points.len() != normals.len() {
        return Err("greedy triangulation needs one normal per point".into());
    }
    check(params)?;
    let Some(crate::oriented::Oriented {
        lo,
        points: p,
        normals: n,
    }) = crate::oriented::oriented(points, normals)
    else {
        return Ok(Mesh::default());
    };
    let p32: Vec<[f32; 3]> = p.iter().map(|v| v.map(|c| c as f32)).collect();
    let tree = PointTree::new(&p32);
    let k = params.max_neighbours.max(2);
    let knn: Vec<Vec<(u32, f32)>> = {
        use rayon::prelude::*;
        p32.par_iter().map(|q| tree.nearest(q, k + 1)).collect()
    };
    let nearest: Vec<f64> = (0..p.len())
        .map(|i| {
            knn[i]
                .iter()
                .find(|(j, d)| *j as usize != i && *d > 0.0)
                .map_or(0.0, |r| f64::from(r.1).sqrt())
        })
        .collect();
    let radius_cap = if params.search_radius > 0.0 {
        params.search_radius
    } else {
        let (s, c) = nearest
            .iter()
            .filter(|d| **d > 0.0)
            .fold((0.0, 0usize), |(s, c), d| (s + d, c + 1));
        10.0 * s / c.max(1) as f64
    };
    let mut g = Grower {
        p: &p,
        n: &n,
        params,
        cos_surface: params.max_surface_angle.to_radians().cos(),
        state: vec![State::Free; p.len()],
        directed: HashSet::new(),
        faces: Vec::new(),
        around: vec![Vec::new(); p.len()],
    };
    let order = crate::normals::morton_order(&p32);
    let mut queue = VecDeque::new();
    for &seed in &order {
        if g.state[seed as usize] != State::Free {
            continue;
        }
        g.state[seed as usize] = State::Fringe;
        queue.push_back(seed);
        while let Some(r) = queue.pop_front() {
            let radius = (params.mu * nearest[r as usize]).min(radius_cap);
            let joined = g.umbrella(r, &knn[r as usize], radius);
            g.state[r as usize] = if g.closed(r) {
                State::Done
            } else {
                State::Boundary
            };
            // A point that got a face takes its (next) turn: its umbrella may now close a gap.
            // Every turn follows a new face, so this ends.
            for &q in &joined {
                if g.closed(q) {
                    g.state[q as usize] = State::Done;
                } else if g.state[q as usize] != State::Fringe {
                    g.state[q as usize] = State::Fringe;
                    queue.push_back(q);
                }
            }
        }
    }
    let mut mesh = Mesh {
        vertices: p
            .iter()
            .map(|v| std::array::from_fn(|a| v[a] + lo[a]))
            .collect(),
        faces: g.faces,
        density: None,
    };
    mesh.compact();
    Ok(mesh)
}

fn check(p: &Params) -> Result<(), String> {
    if !(p.mu.is_finite() && p.mu >= 1.0) {
        return Err(format!("mu {} must be at least 1", p.mu));
    }
    if !(p.search_radius.is_finite() && p.search_radius >= 0.0) {
        return Err(format!(
            "search radius {} must be ≥ 0 m (0: from the point spacing)",
            p.search_radius
        ));
    }
    if !(0.0 <= p.min_angle && p.min_angle < 60.0) {
        return Err(format!("min angle {}° must be in [0, 60)", p.min_angle));
    }
    if !(60.0 < p.max_angle && p.max_angle < 180.0) {
        return Err(format!("max angle {}° must be in (60, 180)", p.max_angle));
    }
    if !(0.0 < p.max_surface_angle && p.max_surface_angle <= 180.0) {
        return Err(format!(
            "max surface angle {}° must be in (0, 180]",
            p.max_surface_angle
        ));
    }
    Ok(())
}

struct Grower<'a> {
    p: &'a [[f64; 3]],
    n: &'a [[f64; 3]],
    params: &'a Params,
    cos_surface: f64,
    state: Vec<State>,
    directed: HashSet<(u32, u32)>,
    faces: Vec<[u32; 3]>,
    /// Faces at each vertex.
    around: Vec<Vec<u32>>,
}

/// A neighbour in the source's tangent plane.
#[derive(Clone, Copy)]
struct Seen {
    k: u32,
    angle: f64,
    uv: [f64; 2],
}

impl Grower<'_> {
    /// Triangulates the umbrella of `r` and returns the neighbours it connected to.
    fn umbrella(&mut self, r: u32, knn: &[(u32, f32)], radius: f64) -> Vec<u32> {
        let pr = DVec3::from(self.p[r as usize]);
        let nr = DVec3::from(self.n[r as usize]);
        let (u, v) = basis(nr);
        let project = |q: [f64; 3]| {
            let d = DVec3::from(q) - pr;
            [d.dot(u), d.dot(v)]
        };
        let mut seen: Vec<Seen> = Vec::new();
        let mut done_near: Vec<[f64; 2]> = Vec::new();
        for &(k, d2) in knn {
            let d = f64::from(d2).sqrt();
            if k == r || d > radius || d == 0.0 {
                continue;
            }
            let uv = project(self.p[k as usize]);
            if self.state[k as usize] == State::Done {
                done_near.push(uv);
                continue;
            }
            let c = nr.dot(self.n[k as usize].into());
            let c = if self.params.normal_consistency {
                c
            } else {
                c.abs()
            };
            if c < self.cos_surface {
                continue;
            }
            seen.push(Seen {
                k,
                angle: uv[1].atan2(uv[0]),
                uv,
            });
        }
        // Visible neighbours: those with no other neighbour inside the circle on the segment
        // to them as diameter (Gabriel neighbours in the tangent plane: a point behind a nearer
        // one is hidden, and consecutive visible neighbours make well-shaped triangles).
        let visible: Vec<Seen> = seen
            .iter()
            .filter(|q| {
                seen.iter().all(|p| {
                    p.k == q.k
                        || (p.uv[0] * (p.uv[0] - q.uv[0]) + p.uv[1] * (p.uv[1] - q.uv[1])) >= 0.0
                })
            })
            .copied()
            .collect();
        let mut visible = visible;
        // The source's neighbours in the mesh stay visible: the faces that close its gaps
        // share their edges.
        let mut linked: Vec<u32> = self.around[r as usize]
            .iter()
            .flat_map(|&f| self.faces[f as usize])
            .filter(|&x| x != r && self.state[x as usize] != State::Done)
            .collect();
        linked.sort_unstable();
        linked.dedup();
        for x in linked {
            if visible.iter().all(|v| v.k != x) {
                let uv = project(self.p[x as usize]);
                visible.push(Seen {
                    k: x,
                    angle: uv[1].atan2(uv[0]),
                    uv,
                });
            }
        }
        if visible.len() < 2 {
            return Vec::new();
        }
        visible.sort_by(|a, b| a.angle.total_cmp(&b.angle).then(a.k.cmp(&b.k)));
        let mut joined = Vec::new();
        let m = visible.len();
        for i in 0..m {
            let (a, b) = (visible[i], visible[(i + 1) % m]);
            if m == 2 && i == 1 {
                break;
            }
            let span = ccw(a.angle, b.angle);
            if span <= 0.0 || span >= std::f64::consts::PI {
                continue;
            }
            if !self.good_triangle(r, a.k, b.k)
                || done_near.iter().any(|q| inside([0.0, 0.0], a.uv, b.uv, *q))
            {
                continue;
            }
            self.add_face([r, a.k, b.k]);
            joined.extend([a.k, b.k]);
        }
        joined.sort_unstable();
        joined.dedup();
        joined
    }

    /// Angles within limits, edges not repeated in the same direction, normal agreeing with the
    /// source's, both other points still open, and at each corner the face's sector free of
    /// the faces already there (no fold-over).
    fn good_triangle(&self, r: u32, a: u32, b: u32) -> bool {
        if [a, b]
            .iter()
            .any(|&x| self.state[x as usize] == State::Done)
        {
            return false;
        }
        let f = [r, a, b];
        for e in 0..3 {
            if self.directed.contains(&(f[e], f[(e + 1) % 3])) {
                return false;
            }
        }
        for e in 0..3 {
            let (x, y, z) = (f[e], f[(e + 1) % 3], f[(e + 2) % 3]);
            let new = self.sector(x, y, z);
            if self.sectors(x).any(|s| overlaps(new, s)) {
                return false;
            }
        }
        let [p0, p1, p2] = f.map(|i| DVec3::from(self.p[i as usize]));
        let w = (p1 - p0).cross(p2 - p0);
        if w.dot(self.n[r as usize].into()) <= 0.0 {
            return false;
        }
        let (lo, hi) = (
            self.params.min_angle.to_radians(),
            self.params.max_angle.to_radians(),
        );
        [(p0, p1, p2), (p1, p2, p0), (p2, p0, p1)]
            .iter()
            .all(|&(x, y, z)| {
                let t = angle(y - x, z - x);
                t >= lo && t <= hi
            })
    }

    /// The sector (counter-clockwise from, to) face `(x, y, z)` covers around `x`, in `x`'s
    /// tangent plane.
    fn sector(&self, x: u32, y: u32, z: u32) -> (f64, f64) {
        let px = DVec3::from(self.p[x as usize]);
        let (u, v) = basis(self.n[x as usize].into());
        let ang = |q: u32| {
            let d = DVec3::from(self.p[q as usize]) - px;
            d.dot(v).atan2(d.dot(u))
        };
        (ang(y), ang(z))
    }

    /// The sectors of the faces at `x`.
    fn sectors(&self, x: u32) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.around[x as usize].iter().map(move |&f| {
            let f = self.faces[f as usize];
            let at = f.iter().position(|&c| c == x).expect("face at x");
            self.sector(x, f[(at + 1) % 3], f[(at + 2) % 3])
        })
    }

    /// Whether the faces at `x` go all the way round it.
    fn closed(&self, x: u32) -> bool {
        let total: f64 = self.sectors(x).map(|(a, b)| ccw(a, b)).sum();
        total >= std::f64::consts::TAU - 1e-6
    }

    fn add_face(&mut self, f: [u32; 3]) {
        let id = self.faces.len() as u32;
        for e in 0..3 {
            self.directed.insert((f[e], f[(e + 1) % 3]));
            self.around[f[e] as usize].push(id);
        }
        self.faces.push(f);
    }
}

/// Counter-clockwise angle from `a` to `b`, in [0, 2π).
fn ccw(a: f64, b: f64) -> f64 {
    (b - a).rem_euclid(std::f64::consts::TAU)
}

/// Whether two counter-clockwise sectors share an interior.
fn overlaps(s: (f64, f64), t: (f64, f64)) -> bool {
    let eps = 1e-9;
    let (ls, lt) = (ccw(s.0, s.1), ccw(t.0, t.1));
    let inside = |x: f64, from: f64, len: f64| {
        let d = ccw(from, x);
        d > eps && d < len - eps
    };
    inside(t.0, s.0, ls)
        || inside(t.1, s.0, ls)
        || inside(s.0, t.0, lt)
        || inside(s.1, t.0, lt)
        || ((s.0 - t.0).abs() < eps && (s.1 - t.1).abs() < eps)
        || inside(s.0 + 0.5 * ls, t.0, lt)
}

/// Whether `q` lies strictly inside triangle `(a, b, c)` in the plane.
fn inside(a: [f64; 2], b: [f64; 2], c: [f64; 2], q: [f64; 2]) -> bool {
    let side =
        |p: [f64; 2], r: [f64; 2]| (r[0] - p[0]) * (q[1] - p[1]) - (r[1] - p[1]) * (q[0] - p[0]);
    let (x, y, z) = (side(a, b), side(b, c), side(c, a));
    (x > 0.0 && y > 0.0 && z > 0.0) || (x < 0.0 && y < 0.0 && z < 0.0)
}

/// Two unit vectors spanning the plane orthogonal to `n`.
fn basis(n: DVec3) -> (DVec3, DVec3) {
    let helper = if n.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    let u = unit(helper.cross(n));
    (u, n.cross(u))
}

/// The angle between `a` and `b` (radians).
fn angle(a: DVec3, b: DVec3) -> f64 {
    a.cross(b).length().atan2(a.dot(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A jittered plane: the triangulation is edge-manifold and consistently oriented, its
    /// faces point up, lie on the plane, respect the angle limits, and cover most of it.
    #[test]
    fn triangulates_a_plane() {
        let mut p = Vec::new();
        for j in 0..50 {
            for i in 0..50 {
                let h = ((i * 7919 + j * 104_729) % 1000) as f64 / 1000.0;
                p.push([
                    i as f64 * 0.5 + 0.15 * h,
                    j as f64 * 0.5 + 0.15 * (1.0 - h),
                    0.0,
                ]);
            }
        }
        let n = vec![[0.0f32, 0.0, 1.0]; p.len()];
        let m = reconstruct(&p, &n, &Params::default()).unwrap();
        let topo = m.topology();
        assert_eq!(
            topo.non_manifold_edges + topo.misoriented_edges,
            0,
            "{topo:?}"
        );
        let area: f64 = m.faces.iter().map(|f| m.face_area(f)).sum();
        let full = 24.5 * 24.5;
        assert!(area > 0.9 * full && area < 1.02 * full, "{area} of {full}");
        for f in &m.faces {
            let [a, b, c] = f.map(|v| DVec3::from(m.vertices[v as usize]));
            assert!((b - a).cross(c - a).z > 0.0);
            for (x, y, z) in [(a, b, c), (b, c, a), (c, a, b)] {
                let t = angle(y - x, z - x).to_degrees();
                assert!((10.0 - 1e-9..=120.0 + 1e-9).contains(&t), "{t}");
            }
        }
    }

    /// Two parallel sheets 3 m apart with opposite normals are never joined (surface angle).
    #[test]
    fn keeps_sheets_with_opposite_normals_apart() {
        let mut p = Vec::new();
        let mut n = Vec::new();
        for j in 0..20 {
            for i in 0..20 {
                p.push([i as f64, j as f64 + 0.3 * (i % 2) as f64, 0.0]);
                n.push([0.0f32, 0.0, 1.0]);
                p.push([i as f64, j as f64 + 0.3 * (i % 2) as f64, 3.0]);
                n.push([0.0f32, 0.0, -1.0]);
            }
        }
        let params = Params {
            search_radius: 4.0,
            mu: 5.0,
            ..Params::default()
        };
        let m = reconstruct(&p, &n, &params).unwrap();
        assert!(m.faces.len() > 500, "{}", m.faces.len());
        for f in &m.faces {
            let z: Vec<f64> = f.iter().map(|&v| m.vertices[v as usize][2]).collect();
            assert!(
                z.iter().all(|&h| h == z[0]),
                "face across the sheets: {z:?}"
            );
        }
    }

    #[test]
    fn bad_parameters_are_errors() {
        let p = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let n = vec![[0.0f32, 0.0, 1.0]; 3];
        for params in [
            Params {
                mu: 0.5,
                ..Params::default()
            },
            Params {
                min_angle: 70.0,
                ..Params::default()
            },
            Params {
                max_angle: 200.0,
                ..Params::default()
            },
            Params {
                search_radius: -1.0,
                ..Params::default()
            },
        ] {
            assert!(reconstruct(&p, &n, &params).is_err(), "{params:?}");
        }
    }
}
