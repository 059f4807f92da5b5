//! Mesh simplification by quadric edge collapse (Garland and Heckbert 1997), borders locked:
//! to a triangle budget with meshoptimizer (the LOD nodes), or to a bounded error with
//! citytile's own manifold-keeping collapse (the published leaves, `[mesh] simplify_error`,
//! [`collapse`]).
//!
//! Locked are the mesh's topological border (the region's edge, the rims of holes) and, when
//! given, every vertex on a tile's or node's border planes (`x` or `y` equal to a plane's
//! coordinate, bit for bit). A locked vertex is never moved or removed and the border edges
//! between locked vertices survive, so two neighbours simplified apart still share every border
//! vertex and meet without a crack.
//!
//! meshoptimizer does not check the link condition: a collapse can pinch two sheets together
//! along an edge (an edge with four faces, typically in foliage and narrow gaps). On a
//! Montpellier leaf at a 0.1 m bound it left 451 such edges; locking the input around them and
//! simplifying again removed them only by keeping full resolution over large areas (99k faces
//! became 140k, and at 0.2 m 38k became 524k). The published leaves therefore use
//! [`collapse`], which refuses those collapses; the LOD nodes above keep meshoptimizer's
//! budget path and its rare pinches, as the LOD stage's notes say.

mod collapse;

use crate::mesh::Mesh;

use std::collections::HashMap;

/// Border planes to lock: the `x` values, then the `y` values.
pub type Planes = [[f64; 2]; 2];

/// An error-bounded simplification.
#[derive(Clone, Debug)]
pub struct Simplified {
    /// The simplified mesh (vertices renumbered, positions bit-identical to the input's).
    pub mesh: Mesh,
    /// The largest collapse error made (m): the area-weighted RMS distance of a surviving
    /// vertex from the planes merged into it (see [`collapse`]); the distance to the input
    /// surface is measured apart ([`crate::mesh::deviation::deviation`]).
    pub estimate: f64,
}

/// Simplifies `mesh` to about `target` faces with the vertices on `planes` and the topological
/// border locked; also returns meshoptimizer's estimate of the deviation (m), logged beside the
/// measured error. (It is no substitute: on the 2M-point scaled fixture it put the LOD root at
/// 1.4 m where the measured largest deviation is 25 m.)
pub fn to_budget(mesh: &Mesh, planes: Planes, target: usize) -> (Mesh, f64) {
    if mesh.faces.len() <= target {
        return (mesh.clone(), 0.0);
    }
    let prep = Prepared::new(mesh, Some(planes));
    let (idx, err) = prep.run(target * 3);
    (prep.mesh_of(mesh, &idx), f64::from(err))
}

/// Simplifies `mesh` by collapses of error at most `max_error` metres (flat streets and roofs
/// collapse to few triangles; walls, eaves and kerbs keep theirs), with the topological border
/// and, when given, the vertices on `planes` locked. Manifold stays manifold, no face flips or
/// becomes a sliver ([`collapse`]).
///
/// ```
/// use citytile::mesh::Mesh;
/// // A flat 10 m square of 20 × 20 cells, 800 faces, its border on x = 0, 10 and y = 0, 10.
/// let n = 20u32;
/// let mut m = Mesh::default();
/// for j in 0..=n {
///     for i in 0..=n {
///         m.vertices.push([f64::from(i) * 0.5, f64::from(j) * 0.5, 2.0]);
///     }
/// }
/// for j in 0..n {
///     for i in 0..n {
///         let v = j * (n + 1) + i;
///         m.faces.push([v, v + 1, v + n + 2]);
///         m.faces.push([v, v + n + 2, v + n + 1]);
///     }
/// }
/// let planes = [[0.0, 10.0], [0.0, 10.0]];
/// let s = citytile::simplify::to_error(&m, Some(planes), 0.035);
/// // The flat inside collapses; all 80 border vertices stay, so a neighbour meets it exactly.
/// assert!(s.mesh.faces.len() * 4 < m.faces.len(), "{} faces", s.mesh.faces.len());
/// let on_border = |v: &&[f64; 3]| v[0] == 0.0 || v[0] == 10.0 || v[1] == 0.0 || v[1] == 10.0;
/// assert_eq!(s.mesh.vertices.iter().filter(on_border).count(), 80);
/// assert_eq!(s.mesh.topology().non_manifold_edges, 0);
/// ```
pub fn to_error(mesh: &Mesh, planes: Option<Planes>, max_error: f64) -> Simplified {
    to_bounds(mesh, planes, &vec![max_error; mesh.vertices.len()])
}

/// [`to_error`] with a bound (m) for each vertex of `mesh`: every input vertex stays within its
/// own bound of the result.
pub fn to_bounds(mesh: &Mesh, planes: Option<Planes>, bounds: &[f64]) -> Simplified {
    // Vertices one f32 position apart would be one vertex in a GLB: weld them first.
    let prep = Prepared::new(mesh, planes);
    let welded = Mesh {
        vertices: mesh.vertices.clone(),
        faces: prep
            .idx
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect(),
        density: None,
    };
    let (faces, estimate) = collapse::collapse_to_error(&welded, &prep.lock, bounds);
    let mut m = Mesh {
        vertices: mesh.vertices.clone(),
        faces,
        density: mesh.density.clone(),
    };
    m.compact();
    Simplified { mesh: m, estimate }
}

/// Vertices with `x` or `y` equal (bit for bit) to one of `planes`' values.
fn plane_lock(mesh: &Mesh, planes: Option<Planes>) -> Vec<bool> {
    match planes {
        Some(p) => mesh
            .vertices
            .iter()
            .map(|v| p[0].contains(&v[0]) || p[1].contains(&v[1]))
            .collect(),
        None => vec![false; mesh.vertices.len()],
    }
}

/// A mesh made ready for meshoptimizer: f32 positions about its centre, locks, and the faces
/// with equal positions welded.
struct Prepared {
    pos: Vec<[f32; 3]>,
    lock: Vec<bool>,
    idx: Vec<u32>,
}

impl Prepared {
    fn new(mesh: &Mesh, planes: Option<Planes>) -> Prepared {
        let (lo, hi) = mesh.bounds();
        let c: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
        let pos: Vec<[f32; 3]> = mesh
            .vertices
            .iter()
            .map(|v| std::array::from_fn(|a| (v[a] - c[a]) as f32))
            .collect();
        let lock = plane_lock(mesh, planes);
        let idx = weld_equal_positions(&mesh.faces, &pos, &lock);
        Prepared { pos, lock, idx }
    }

    /// One meshoptimizer run to `target_index_count`: the index buffer and its error estimate.
    fn run(&self, target_index_count: usize) -> (Vec<u32>, f32) {
        let options =
            meshopt::SimplifyOptions::LockBorder | meshopt::SimplifyOptions::ErrorAbsolute;
        let mut err = 0.0f32;
        let out = meshopt::simplify_with_locks_decoder(
            &self.idx,
            &self.pos,
            &self.lock,
            target_index_count,
            f32::MAX,
            options,
            Some(&mut err),
        );
        (out, err)
    }

    fn mesh_of(&self, mesh: &Mesh, idx: &[u32]) -> Mesh {
        let mut m = Mesh {
            vertices: mesh.vertices.clone(),
            faces: idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            density: mesh.density.clone(),
        };
        m.compact();
        m
    }
}

/// The face indices with unlocked vertices welded to a vertex of equal `pos` (the first
/// locked one, else the first unlocked one; locked vertices stay, since neighbouring nodes
/// share them), faces that collapse dropped. meshoptimizer takes f32 positions, in which two
/// vertices a micrometre apart are one position; marching cubes makes such pairs where a
/// node's value is within rounding of the iso-value (two crossings at the node), and
/// meshoptimizer reads equal positions as an attribute seam, which on the Montpellier build
/// opened a 0.3 m hole in a simplified node. Welding them is the collapse of a zero-length edge.
pub(crate) fn weld_equal_positions(
    faces: &[[u32; 3]],
    pos: &[[f32; 3]],
    lock: &[bool],
) -> Vec<u32> {
    // `+ 0.0` makes -0.0 and 0.0 one key.
    let key = |p: &[f32; 3]| p.map(|x| (x + 0.0).to_bits());
    // Per position: the first locked vertex, else the first unlocked one.
    let mut first: HashMap<[u32; 3], u32> = HashMap::with_capacity(pos.len());
    for (i, p) in pos.iter().enumerate() {
        let e = first.entry(key(p)).or_insert(i as u32);
        if lock[i] && !lock[*e as usize] {
            *e = i as u32;
        }
    }
    let rep: Vec<u32> = (0..pos.len())
        .map(|i| {
            if lock[i] {
                i as u32
            } else {
                first[&key(&pos[i])]
            }
        })
        .collect();
    faces
        .iter()
        .map(|f| f.map(|v| rep[v as usize]))
        .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
        .flatten()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 100 m square of `n`×`n` cells: flat, with a round hill of height `h` in the middle.
    fn hill(n: u32, h: f64) -> Mesh {
        let mut m = Mesh::default();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (
                    100.0 * f64::from(i) / f64::from(n),
                    100.0 * f64::from(j) / f64::from(n),
                );
                let r2 = (x - 50.0).powi(2) + (y - 50.0).powi(2);
                m.vertices.push([x, y, h * (-r2 / 200.0).exp()]);
            }
        }
        let w = n + 1;
        for j in 0..n {
            for i in 0..n {
                let v = j * w + i;
                m.faces.push([v, v + 1, v + w]);
                m.faces.push([v + 1, v + w + 1, v + w]);
            }
        }
        m
    }

    fn face_normal(m: &Mesh, f: &[u32; 3]) -> [f64; 3] {
        let c = m.face_cross(f);
        let l = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        c.map(|x| x / l)
    }

    /// Flat ground collapses, the hill keeps its shape within the bound, every border vertex
    /// survives bit for bit, and the result has no pinch, no hole, no flipped face and no
    /// sliver.
    #[test]
    fn error_bound_collapses_flat_ground_and_keeps_the_border() {
        let m = hill(200, 5.0);
        let planes = [[0.0, 100.0], [0.0, 100.0]];
        let s = to_error(&m, Some(planes), 0.02);
        let (before, after) = (m.faces.len(), s.mesh.faces.len());
        assert!(after * 20 < before, "{before} → {after} faces");
        let on_border = |v: &[f64; 3]| planes[0].contains(&v[0]) || planes[1].contains(&v[1]);
        let border_in: Vec<[u64; 3]> = m
            .vertices
            .iter()
            .filter(|v| on_border(v))
            .map(|v| v.map(f64::to_bits))
            .collect();
        let mut border_out: Vec<[u64; 3]> = s
            .mesh
            .vertices
            .iter()
            .filter(|v| on_border(v))
            .map(|v| v.map(f64::to_bits))
            .collect();
        border_out.sort_unstable();
        let mut sorted_in = border_in.clone();
        sorted_in.sort_unstable();
        assert_eq!(border_out, sorted_in, "border vertices kept");
        let t = s.mesh.topology();
        assert_eq!(
            (t.non_manifold_edges, t.misoriented_edges, t.components),
            (0, 0, 1)
        );
        assert_eq!(
            t.boundary_edges,
            m.topology().boundary_edges,
            "no hole opened"
        );
        // Within the bound (meshoptimizer's estimate is of the quadric error; the measured
        // distance both ways may exceed it a little).
        let d = crate::mesh::deviation::deviation(
            &s.mesh,
            &m,
            crate::mesh::deviation::ErrorMetric::Max,
        );
        assert!(d < 0.05, "deviation {d}");
        // No face flipped against the surface, none a sliver.
        let mut min_angle = f64::MAX;
        for f in &s.mesh.faces {
            let n = face_normal(&s.mesh, f);
            assert!(n[2] > 0.5, "face {f:?} faces {n:?}");
            let p = f.map(|v| s.mesh.vertices[v as usize]);
            for k in 0..3 {
                let (a, b, c) = (p[k], p[(k + 1) % 3], p[(k + 2) % 3]);
                let u: [f64; 3] = std::array::from_fn(|i| b[i] - a[i]);
                let w: [f64; 3] = std::array::from_fn(|i| c[i] - a[i]);
                let dot = u[0] * w[0] + u[1] * w[1] + u[2] * w[2];
                let lu = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                let lw = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
                min_angle = min_angle.min((dot / (lu * lw)).clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
        assert!(min_angle > 1.0, "smallest angle {min_angle}°");
    }

    /// The surface of the box `lo`–`hi`, each side an `n`×`n` grid, outward winding.
    fn box_surface(lo: [f64; 3], hi: [f64; 3], n: u32) -> Mesh {
        let mut m = Mesh::default();
        let mut at: HashMap<[u64; 3], u32> = HashMap::new();
        let mut vertex = |p: [f64; 3], m: &mut Mesh| {
            *at.entry(p.map(f64::to_bits)).or_insert_with(|| {
                m.vertices.push(p);
                m.vertices.len() as u32 - 1
            })
        };
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0, 1] {
                let c = if side == 0 { lo[axis] } else { hi[axis] };
                let point = |i: u32, j: u32| {
                    let mut p = [0.0; 3];
                    p[axis] = c;
                    p[a] = lo[a] + (hi[a] - lo[a]) * f64::from(i) / f64::from(n);
                    p[b] = lo[b] + (hi[b] - lo[b]) * f64::from(j) / f64::from(n);
                    p
                };
                for j in 0..n {
                    for i in 0..n {
                        let q = [
                            point(i, j),
                            point(i + 1, j),
                            point(i + 1, j + 1),
                            point(i, j + 1),
                        ]
                        .map(|p| vertex(p, &mut m));
                        let (t1, t2) = ([q[0], q[1], q[2]], [q[0], q[2], q[3]]);
                        if side == 1 {
                            m.faces.push(t1);
                            m.faces.push(t2);
                        } else {
                            m.faces.push([t1[0], t1[2], t1[1]]);
                            m.faces.push([t2[0], t2[2], t2[1]]);
                        }
                    }
                }
            }
        }
        m
    }

    /// A thin slab (its faces 2 cm apart, a bound of 5 cm) is not pinched flat: top and
    /// bottom stay apart, one closed manifold sphere with outward faces; a box much smaller
    /// than the bound keeps a tetrahedron at least instead of folding into two faces.
    #[test]
    fn thin_and_tiny_pieces_stay_closed_manifolds() {
        let slab = box_surface([0.0, 0.0, 0.0], [10.0, 10.0, 0.02], 40);
        assert_eq!(slab.topology().euler, 2);
        let s = to_error(&slab, None, 0.05).mesh;
        let t = s.topology();
        assert!(
            s.faces.len() * 4 < slab.faces.len(),
            "{} faces",
            s.faces.len()
        );
        assert_eq!(
            (
                t.boundary_edges,
                t.non_manifold_edges,
                t.misoriented_edges,
                t.components,
                t.euler
            ),
            (0, 0, 0, 1, 2),
            "{t:?}"
        );
        assert!(s.volume() > 0.0);
        let tiny = box_surface([0.0; 3], [0.01; 3], 4);
        let s = to_error(&tiny, None, 1.0).mesh;
        let t = s.topology();
        assert!(s.vertices.len() >= 4, "{} vertices", s.vertices.len());
        assert_eq!(
            (t.boundary_edges, t.non_manifold_edges, t.euler),
            (0, 0, 2),
            "{t:?}"
        );
        assert!(s.volume() > 0.0);
    }

    /// A tighter bound keeps more faces and stays closer.
    #[test]
    fn tighter_bound_keeps_more() {
        let m = hill(120, 8.0);
        let loose = to_error(&m, None, 0.1);
        let tight = to_error(&m, None, 0.01);
        assert!(tight.mesh.faces.len() > loose.mesh.faces.len());
        let dl = crate::mesh::deviation::deviation(
            &loose.mesh,
            &m,
            crate::mesh::deviation::ErrorMetric::Max,
        );
        let dt = crate::mesh::deviation::deviation(
            &tight.mesh,
            &m,
            crate::mesh::deviation::ErrorMetric::Max,
        );
        assert!(dt < dl && dt < 0.03, "{dt} {dl}");
    }

    /// Unlocked vertices at one f32 position are welded (to the locked one where there is
    /// one), faces that collapse are dropped, and locked vertices are never merged.
    #[test]
    fn equal_positions_weld_but_locked_vertices_stay() {
        let pos = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],  // = 1, unlocked
            [-0.0, 1.0, 0.0], // = 2 (locked), unlocked
            [2.0, 2.0, 0.0],  // locked
            [2.0, 2.0, 0.0],  // locked too
        ];
        let lock = [false, false, true, false, false, true, true];
        let faces = [[0, 1, 2], [0, 3, 4], [1, 3, 5], [5, 6, 0], [3, 5, 6]];
        let idx = weld_equal_positions(&faces, &pos, &lock);
        assert_eq!(idx, vec![0, 1, 2, 0, 1, 2, 5, 6, 0, 1, 5, 6]);
    }
}
