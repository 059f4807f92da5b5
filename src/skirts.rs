//! Skirts that close the gaps between LOD levels made by `[lod] method = "extract"`.
//!
//! An extracted proxy meets its neighbours' proxies exactly (the seam mechanism on the coarse
//! grid), but its border is the coarse solution's, not the leaf's: where a client draws a leaf
//! beside a coarser node, the two borders differ. Both borders lie on the same vertical plane
//! (tile edges are grid planes at every depth, [`crate::build_dir::WorldGrid`]), so the opening
//! between them is a thin region of that plane, bounded by the two border polylines. Each node
//! therefore carries a *skirt* on its outer border: the border polyline extruded within the
//! plane, towards the inside of the surface (away from the face normal: down under the
//! ground, into a building under a wall), by a depth at least the in-plane distance between
//! the two polylines ([`border_gap`]). A point of the opening lies inside one of the two
//! surfaces within that distance of its border, so one of the two skirts covers it, from
//! either side of the plane. Cesium's quantized-mesh terrain hides the same gaps the same way,
//! with skirts hanging straight down; extruding within the plane also covers the openings
//! beside walls, where the two borders are apart horizontally.
//!
//! A skirt is drawn with both windings (glTF materials are single-sided by default), each
//! with its own vertices so each side gets the plane's normal. Its vertices stay within the
//! node's footprint and the mesh's extent in x and y, and within `depth` of the mesh in height
//! (usually below; above where inside the surface is above its border, under a canopy), so the
//! node's bounding box needs only to reach `depth` lower and higher.

use crate::mesh::Mesh;
use glam::DVec3;
use std::collections::HashMap;

/// A node's outer border planes: `[[x_lo, x_hi], [y_lo, y_hi]]` (world metres, computed as
/// the tiles computed their border vertices, so a border vertex's coordinate equals one of
/// them bit for bit).
pub type Planes = [[f64; 2]; 2];

/// The boundary edges of `mesh` lying on the border plane `axis = value` (both ends exactly
/// on it), each as its two vertices in the winding of its face and that face's third vertex.
fn plane_edges(mesh: &Mesh, axis: usize, value: f64) -> Vec<[u32; 3]> {
    let on = |v: u32| mesh.vertices[v as usize][axis] == value;
    let mut count: HashMap<(u32, u32), (u32, [u32; 3])> = HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b, c) = (f[k], f[(k + 1) % 3], f[(k + 2) % 3]);
            if on(a) && on(b) {
                let e = count.entry((a.min(b), a.max(b))).or_insert((0, [a, b, c]));
                e.0 += 1;
            }
        }
    }
    let mut edges: Vec<[u32; 3]> = count
        .into_values()
        .filter(|(n, _)| *n == 1)
        .map(|(_, e)| e)
        .collect();
    edges.sort_unstable();
    edges
}

/// A border plane's edges as 2-D segments in that plane: (the other horizontal coordinate, z).
fn plane_segments(mesh: &Mesh, axis: usize, value: f64) -> Vec<[[f64; 2]; 2]> {
    let other = 1 - axis;
    let p = |v: u32| {
        let v = mesh.vertices[v as usize];
        [v[other], v[2]]
    };
    plane_edges(mesh, axis, value)
        .into_iter()
        .map(|[a, b, _]| [p(a), p(b)])
        .collect()
}

fn point_segment(p: [f64; 2], s: &[[f64; 2]; 2]) -> f64 {
    let d = [s[1][0] - s[0][0], s[1][1] - s[0][1]];
    let w = [p[0] - s[0][0], p[1] - s[0][1]];
    let l = d[0] * d[0] + d[1] * d[1];
    let t = if l > 0.0 {
        ((w[0] * d[0] + w[1] * d[1]) / l).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let e = [w[0] - t * d[0], w[1] - t * d[1]];
    (e[0] * e[0] + e[1] * e[1]).sqrt()
}

/// From every end and midpoint of `from`'s segments, the distance to the nearest of `to`'s,
/// the largest. Segments are bucketed by their horizontal coordinate, and a point's search
/// widens bucket by bucket until no nearer segment can lie further out.
fn one_way(from: &[[[f64; 2]; 2]], to: &[[[f64; 2]; 2]]) -> f64 {
    if from.is_empty() || to.is_empty() {
        return 0.0;
    }
    const BUCKET: f64 = 2.0;
    let lo = to
        .iter()
        .flat_map(|s| [s[0][0], s[1][0]])
        .fold(f64::INFINITY, f64::min);
    let bucket = |u: f64| ((u - lo) / BUCKET).floor().max(0.0) as usize;
    let mut buckets: Vec<Vec<usize>> = Vec::new();
    for (i, s) in to.iter().enumerate() {
        let (a, b) = (bucket(s[0][0].min(s[1][0])), bucket(s[0][0].max(s[1][0])));
        if buckets.len() <= b {
            buckets.resize(b + 1, Vec::new());
        }
        for bucket in &mut buckets[a..=b] {
            bucket.push(i);
        }
    }
    let nearest = |p: [f64; 2]| {
        let home = bucket(p[0]).min(buckets.len() - 1) as isize;
        let mut best = f64::INFINITY;
        for ring in 0..=buckets.len() as isize {
            // Segments `ring` buckets away are at least (ring - 1) buckets away horizontally.
            if (ring - 1).max(0) as f64 * BUCKET > best {
                break;
            }
            for k in [home - ring, home + ring] {
                if k < 0 || k >= buckets.len() as isize || (ring == 0 && k != home) {
                    continue;
                }
                for &i in &buckets[k as usize] {
                    best = best.min(point_segment(p, &to[i]));
                }
                if ring == 0 {
                    break;
                }
            }
        }
        best
    };
    from.iter()
        .flat_map(|s| {
            [
                s[0],
                s[1],
                [0.5 * (s[0][0] + s[1][0]), 0.5 * (s[0][1] + s[1][1])],
            ]
        })
        .map(nearest)
        .fold(0.0, f64::max)
}

/// The largest in-plane distance, both ways, between the border polylines of `a` and `b` on
/// each of the four `planes` (sampled at the segments' ends and midpoints): how far apart the
/// borders of a leaf and its coarser proxy are, so how deep their skirts must reach. 0 where
/// either mesh has no border on a plane.
pub fn border_gap(a: &Mesh, b: &Mesh, planes: Planes) -> f64 {
    let mut gap = 0.0f64;
    for (axis, values) in planes.iter().enumerate() {
        for &value in values {
            let (sa, sb) = (
                plane_segments(a, axis, value),
                plane_segments(b, axis, value),
            );
            gap = gap.max(one_way(&sa, &sb)).max(one_way(&sb, &sa));
        }
    }
    gap
}

/// The skirt of `mesh` on its outer border `planes`, `depth` metres deep, as a mesh of its own
/// (its vertices are not shared with `mesh`; its top edge lies on `mesh`'s border edges, bit
/// for bit). Empty when `depth` is 0.
///
/// ```
/// use citytile::mesh::Mesh;
/// // A flat 10 m square at z = 5, two triangles; its border lies on x = 0, 10 and y = 0, 10.
/// let square = Mesh {
///     vertices: vec![[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [10.0, 10.0, 5.0], [0.0, 10.0, 5.0]],
///     faces: vec![[0, 1, 2], [0, 2, 3]],
///     density: None,
/// };
/// let s = citytile::skirts::skirt(&square, [[0.0, 10.0], [0.0, 10.0]], 2.0);
/// // Each of the four border edges hangs a strip 2 m down (away from the upward normal),
/// // within its border plane, faced both ways.
/// assert!(!s.faces.is_empty());
/// let (lo, hi) = s.bounds();
/// assert_eq!((lo[2], hi[2]), (3.0, 5.0));
/// assert!(s.vertices.iter().all(|v| v[0] == 0.0 || v[0] == 10.0 || v[1] == 0.0 || v[1] == 10.0));
/// // 40 m of border, 2 m deep, two-sided.
/// let area: f64 = s
///     .faces
///     .iter()
///     .map(|f| {
///         let c = s.face_cross(f);
///         0.5 * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
///     })
///     .sum();
/// assert!((area - 2.0 * 80.0).abs() < 1e-9, "{area}");
/// ```
pub fn skirt(mesh: &Mesh, planes: Planes, depth: f64) -> Mesh {
    skirt_sides(mesh, planes, depth, [[true; 2]; 2])
}

/// [`skirt`] on the border planes `sides` marks only (`sides[axis][0]` the low plane,
/// `[axis][1]` the high one): a border with nothing beyond it (the region's edge) closes no
/// opening, and a skirt there would hang below the city's edge.
pub fn skirt_sides(mesh: &Mesh, planes: Planes, depth: f64, sides: [[bool; 2]; 2]) -> Mesh {
    let mut out = Mesh::default();
    if depth <= 0.0 {
        return out;
    }
    // Along the plane, within the footprint and the mesh's own extent.
    let (lo, hi) = mesh.bounds();
    let extent: Planes =
        std::array::from_fn(|a| [planes[a][0].max(lo[a]), planes[a][1].min(hi[a])]);
    for (axis, values) in planes.iter().enumerate() {
        for (side, &value) in values.iter().enumerate() {
            if sides[axis][side] {
                add_plane_skirt(&mut out, mesh, extent, axis, value, depth);
            }
        }
    }
    out
}

fn add_plane_skirt(
    out: &mut Mesh,
    mesh: &Mesh,
    extent: Planes,
    axis: usize,
    value: f64,
    depth: f64,
) {
    let edges = plane_edges(mesh, axis, value);
    if edges.is_empty() {
        return;
    }
    let vert = |v: u32| mesh.vertices[v as usize];
    let at = |v: u32| DVec3::from(vert(v));
    let mut p = DVec3::ZERO;
    p[axis] = 1.0;
    // Per border vertex: the sum of its edges' inward directions (unit, in the plane).
    let mut inward: std::collections::BTreeMap<u32, DVec3> = Default::default();
    for &[a, b, c] in &edges {
        let e = at(b) - at(a);
        let n = e.cross(at(c) - at(a));
        let mut q = p.cross(e);
        let l = q.length();
        if l == 0.0 {
            continue;
        }
        q /= l;
        let qn = q.dot(n);
        // Inward is against the face normal; a face square to the plane's in-plane normal
        // (the surface runs along the plane) hangs the skirt straight down.
        if qn.abs() <= 1e-9 * n.length() {
            q = DVec3::NEG_Z;
        } else if qn > 0.0 {
            q = -q;
        }
        for v in [a, b] {
            *inward.entry(v).or_insert(DVec3::ZERO) += q;
        }
    }
    let other = 1 - axis;
    let bottom: HashMap<u32, [f64; 3]> = inward
        .into_iter()
        .map(|(v, s)| {
            let l = s.length();
            let q = if l > 1e-6 { s / l } else { DVec3::NEG_Z };
            let mut b = (at(v) + depth * q).to_array();
            b[axis] = value;
            b[other] = b[other].clamp(extent[other][0], extent[other][1]);
            (v, b)
        })
        .collect();
    // Both sides, each with its own vertices: front faces towards +p, then towards -p.
    for side in [1.0, -1.0] {
        let mut index: HashMap<(u32, bool), u32> = HashMap::new();
        let mut at = |v: u32, low: bool, out: &mut Mesh| -> u32 {
            *index.entry((v, low)).or_insert_with(|| {
                out.vertices.push(if low { bottom[&v] } else { vert(v) });
                out.vertices.len() as u32 - 1
            })
        };
        for &[a, b, _] in &edges {
            if !bottom.contains_key(&a) || !bottom.contains_key(&b) {
                continue;
            }
            let quad = [(a, false), (b, false), (b, true), (a, true)];
            for t in [[0, 1, 2], [0, 2, 3]] {
                let pos = t.map(|k| {
                    let (v, low) = quad[k];
                    if low {
                        bottom[&v]
                    } else {
                        vert(v)
                    }
                });
                let [p0, p1, p2] = pos.map(DVec3::from);
                let n = (p1 - p0).cross(p2 - p0);
                let s = n.dot(p) * side;
                if s.abs() <= 1e-9 * n.length() {
                    continue;
                }
                let mut f = t.map(|k| {
                    let (v, low) = quad[k];
                    at(v, low, out)
                });
                if s < 0.0 {
                    f.swap(1, 2);
                }
                out.faces.push(f);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat square `[0, w]²` at height `z`, `n`×`n` quads, normals up.
    fn sheet(w: f64, n: u32, z: impl Fn(f64, f64) -> f64) -> Mesh {
        let mut m = Mesh::default();
        let s = w / f64::from(n);
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (f64::from(i) * s, f64::from(j) * s);
                // Border coordinates exactly 0 or w.
                let x = if i == n { w } else { x };
                let y = if j == n { w } else { y };
                m.vertices.push([x, y, z(x, y)]);
            }
        }
        let at = |i: u32, j: u32| j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                m.faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                m.faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        m
    }

    const PLANES: Planes = [[0.0, 8.0], [0.0, 8.0]];

    #[test]
    fn a_flat_sheet_hangs_its_skirt_straight_down_on_both_sides() {
        let m = sheet(8.0, 4, |_, _| 5.0);
        let s = skirt(&m, PLANES, 2.0);
        // 4 planes × 4 edges × 2 triangles × 2 sides.
        assert_eq!(s.faces.len(), 64);
        for v in &s.vertices {
            assert!(v[2] == 5.0 || (v[2] - 3.0).abs() < 1e-12, "{v:?}");
            assert!(
                PLANES[0].contains(&v[0]) || PLANES[1].contains(&v[1]),
                "{v:?}"
            );
            assert!((0.0..=8.0).contains(&v[0]) && (0.0..=8.0).contains(&v[1]));
        }
        // Each side's faces point along ±(plane normal).
        let mut plus = 0;
        for f in &s.faces {
            let n = s.face_cross(f);
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!(n[2].abs() < 1e-9 * l, "skirt face not vertical: {n:?}");
            if n[0] + n[1] > 0.0 {
                plus += 1;
            }
        }
        assert_eq!(plus, 32);
        assert!(skirt(&m, PLANES, 0.0).faces.is_empty());
    }

    #[test]
    fn a_border_without_a_neighbour_gets_no_skirt() {
        let m = sheet(8.0, 4, |_, _| 5.0);
        // Only the low x plane has a neighbour: a quarter of the full skirt, all on x = 0.
        let s = skirt_sides(&m, PLANES, 2.0, [[true, false], [false, false]]);
        assert_eq!(s.faces.len(), 16);
        assert!(
            s.vertices.iter().all(|v| v[0] == PLANES[0][0]),
            "{:?}",
            s.vertices
        );
        assert!(skirt_sides(&m, PLANES, 2.0, [[false; 2]; 2])
            .faces
            .is_empty());
    }

    #[test]
    fn the_gap_between_two_borders_is_their_in_plane_distance() {
        let fine = sheet(8.0, 8, |_, _| 5.0);
        let coarse = sheet(8.0, 2, |x, y| 5.0 + 0.1 * x + 0.05 * y);
        // The coarse border is highest at (8, 8): 5 + 0.8 + 0.4.
        let g = border_gap(&fine, &coarse, PLANES);
        assert!((g - 1.2).abs() < 1e-9, "{g}");
        assert_eq!(border_gap(&fine, &fine, PLANES), 0.0);
    }

    #[test]
    fn a_skirt_under_a_roof_edge_goes_into_the_building() {
        // A box-like step crossing the plane x = 0: the border polyline rises as a wall.
        // Ground at z = 0 for y in [0, 4], wall at y = 4 up to z = 3, roof for y in [4, 8].
        let vertices = vec![
            [0.0, 0.0, 0.0],
            [0.0, 4.0, 0.0],
            [0.0, 4.0, 3.0],
            [0.0, 8.0, 3.0],
            [1.0, 0.0, 0.0],
            [1.0, 4.0, 0.0],
            [1.0, 4.0, 3.0],
            [1.0, 8.0, 3.0],
        ];
        // Ground, wall (facing -y, outwards), roof; normals up or out.
        let faces = vec![
            [0, 4, 5],
            [0, 5, 1],
            [1, 5, 6],
            [1, 6, 2],
            [2, 6, 7],
            [2, 7, 3],
        ];
        let m = Mesh {
            vertices,
            faces,
            density: None,
        };
        let planes = [[0.0, 1.0], [0.0, 8.0]];
        let s = skirt(&m, planes, 0.5);
        // The wall edge (0,4,0)-(0,4,3) is extruded towards +y (into the building): nothing
        // hangs in front of the wall, on the street side.
        let in_front: Vec<&[f64; 3]> = s
            .vertices
            .iter()
            .filter(|v| v[1] < 4.0 - 1e-9 && v[2] > 1e-9)
            .collect();
        assert!(in_front.is_empty(), "{in_front:?}");
        let roof_corner = s
            .vertices
            .iter()
            .filter(|v| v[0] == 0.0 && v[1] > 4.0 && v[1] < 4.5 && v[2] < 3.0)
            .count();
        assert!(roof_corner > 0, "{:?}", s.vertices);
        assert!(s.vertices.iter().all(|v| v[1] >= 0.0 && v[1] <= 8.0));
    }
}
