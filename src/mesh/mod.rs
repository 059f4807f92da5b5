//! Triangle meshes: the data type the meshing stages produce, topology checks and PLY I/O
//! (GLB and tileset read-back for evaluation: [`crate::glb::read`], [`crate::mesh_file`]).

pub mod deviation;
pub mod distance;
pub mod ply;

/// An indexed triangle mesh in world coordinates (or tile-local ones, as the caller says).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// Per-vertex sampling density (input points per m² around the vertex), when computed.
    pub density: Option<Vec<f32>>,
}

/// Edge-based topology of a mesh.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Topology {
    /// Edges used by one face.
    pub boundary_edges: usize,
    /// Edges used by more than two faces.
    pub non_manifold_edges: usize,
    /// Edges used twice in the same direction (neighbouring faces wound inconsistently).
    pub misoriented_edges: usize,
    /// Connected components (through shared edges).
    pub components: usize,
    /// Euler characteristic V − E + F over the referenced vertices.
    pub euler: i64,
}

/// Extension of the build's intermediate meshes (tiles before and after stitching, LOD nodes):
/// zstd-compressed binary PLY (`zstd -d` gives plain PLY; citytile's readers take either).
pub const INTERMEDIATE_EXT: &str = "ply.zst";

/// Writes an intermediate mesh atomically (temporary file + rename), zstd-compressed.
pub fn write_intermediate(path: &std::path::Path, mesh: &Mesh, comment: &str) -> crate::Result<()> {
    let bytes = ply::write_zst(mesh, comment)
        .map_err(|e| crate::Error::io(crate::error::Io::Compress, path, e))?;
    tiling::atomic::write_atomic(path, &bytes)
        .map_err(|e| crate::Error::io(crate::error::Io::Write, path, e))
}

impl Mesh {
    /// Counts boundary, non-manifold and misoriented edges, components and the Euler number.
    pub fn topology(&self) -> Topology {
        use rayon::prelude::*;
        // Every face's three directed edges as (undirected key, forward?), sorted: an edge's
        // uses are then one run (a parallel sort beats a hash map on millions of faces).
        let mut uses: Vec<(u64, bool)> = self
            .faces
            .par_iter()
            .flat_map_iter(|f| {
                (0..3).map(move |k| {
                    let (a, b) = (f[k], f[(k + 1) % 3]);
                    ((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), a < b)
                })
            })
            .collect();
        uses.par_sort_unstable();
        let mut t = Topology::default();
        let mut edges = 0usize;
        for run in uses.chunk_by(|x, y| x.0 == y.0) {
            edges += 1;
            let fw = run.iter().filter(|u| u.1).count();
            match run.len() {
                1 => t.boundary_edges += 1,
                2 if fw != 1 => t.misoriented_edges += 1,
                2 => {}
                _ => t.non_manifold_edges += 1,
            }
        }
        let mut used = vec![false; self.vertices.len()];
        let mut uf = UnionFind::new(self.vertices.len());
        for f in &self.faces {
            for &v in f {
                used[v as usize] = true;
            }
            uf.union(f[0], f[1]);
            uf.union(f[0], f[2]);
        }
        let v = used.iter().filter(|&&u| u).count();
        t.components = (0..self.vertices.len())
            .filter(|&i| used[i] && uf.find(i as u32) == i as u32)
            .count();
        t.euler = v as i64 - edges as i64 + self.faces.len() as i64;
        t
    }

    /// True when every coordinate is finite.
    pub fn all_finite(&self) -> bool {
        self.vertices
            .iter()
            .all(|v| v.iter().all(|c| c.is_finite()))
    }

    /// Signed volume (positive when faces wind counter-clockwise seen from outside).
    pub fn volume(&self) -> f64 {
        let o = self.vertices.first().copied().unwrap_or([0.0; 3]);
        self.faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| {
                    let p = self.vertices[i as usize];
                    [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
                });
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum()
    }

    /// Keeps the faces for which `keep` is true and drops vertices no face uses (order kept).
    pub fn retain_faces(&mut self, mut keep: impl FnMut(usize, &[u32; 3]) -> bool) {
        let faces: Vec<[u32; 3]> = self
            .faces
            .iter()
            .enumerate()
            .filter(|(i, f)| keep(*i, f))
            .map(|(_, f)| *f)
            .collect();
        self.faces = faces;
        self.compact();
    }

    /// Drops connected pieces (through shared vertices) with fewer than `min_faces` faces.
    pub fn drop_small_components(&mut self, min_faces: usize) {
        if min_faces <= 1 {
            return;
        }
        let mut uf = UnionFind::new(self.vertices.len());
        for f in &self.faces {
            uf.union(f[0], f[1]);
            uf.union(f[0], f[2]);
        }
        let roots: Vec<u32> = self.faces.iter().map(|f| uf.find(f[0])).collect();
        let mut size = vec![0usize; self.vertices.len()];
        for &r in &roots {
            size[r as usize] += 1;
        }
        self.retain_faces(|i, _| size[roots[i] as usize] >= min_faces);
    }

    /// [`Mesh::retain_faces`], returning each old vertex's new index (`u32::MAX` if dropped).
    pub fn retain_faces_map(&mut self, keep: impl FnMut(usize, &[u32; 3]) -> bool) -> Vec<u32> {
        let n = self.vertices.len();
        let mut f = std::mem::take(&mut self.faces);
        let mut keep = keep;
        let mut i = 0;
        f.retain(|x| {
            i += 1;
            keep(i - 1, x)
        });
        self.faces = f;
        let mut map = vec![u32::MAX; n];
        for face in &self.faces {
            for &v in face {
                map[v as usize] = 0;
            }
        }
        let mut next = 0u32;
        for m in map.iter_mut() {
            if *m == 0 {
                *m = next;
                next += 1;
            }
        }
        self.compact();
        map
    }

    /// Axis-aligned bounds of the vertices (infinite, inverted, when there are none).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        bounds_of(&self.vertices)
    }

    /// Twice the area vector of face `f`: `(b − a) × (c − a)`, along the face's normal.
    pub fn face_cross(&self, f: &[u32; 3]) -> [f64; 3] {
        let [a, b, c] = f.map(|i| glam::DVec3::from(self.vertices[i as usize]));
        (b - a).cross(c - a).to_array()
    }

    /// Area of face `f`.
    pub fn face_area(&self, f: &[u32; 3]) -> f64 {
        0.5 * glam::DVec3::from(self.face_cross(f)).length()
    }

    /// Appends `other`'s vertices and faces (no welding; densities are dropped unless both
    /// have them).
    pub fn append(&mut self, other: &Mesh) {
        let base = u32::try_from(self.vertices.len()).expect("fewer than 2³² vertices");
        self.density = match (self.density.take(), &other.density) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            (None, Some(b)) if self.vertices.is_empty() => Some(b.clone()),
            _ => None,
        };
        self.vertices.extend_from_slice(&other.vertices);
        self.faces
            .extend(other.faces.iter().map(|f| f.map(|v| v + base)));
    }

    /// Drops unreferenced vertices, renumbering in the original order.
    pub fn compact(&mut self) {
        let mut map = vec![u32::MAX; self.vertices.len()];
        for f in &self.faces {
            for &v in f {
                map[v as usize] = 0;
            }
        }
        let mut n = 0u32;
        for m in map.iter_mut() {
            if *m == 0 {
                *m = n;
                n += 1;
            }
        }
        let keep = |i: usize| map[i] != u32::MAX;
        self.vertices = (0..self.vertices.len())
            .filter(|&i| keep(i))
            .map(|i| self.vertices[i])
            .collect();
        if let Some(d) = &self.density {
            self.density = Some((0..d.len()).filter(|&i| keep(i)).map(|i| d[i]).collect());
        }
        for f in &mut self.faces {
            *f = f.map(|v| map[v as usize]);
        }
    }
}

/// Axis-aligned bounds of points (infinite, inverted, when there are none).
pub fn bounds_of(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in points {
        for a in 0..3 {
            lo[a] = lo[a].min(v[a]);
            hi[a] = hi[a].max(v[a]);
        }
    }
    (lo, hi)
}

/// `v / |v|`, a zero vector staying zero. It divides: glam's `normalize` multiplies by the
/// reciprocal, which rounds differently.
pub fn unit(v: glam::DVec3) -> glam::DVec3 {
    let l = v.length();
    if l > 0.0 {
        v / l
    } else {
        v
    }
}

/// Union–find over vertex indices, with path halving.
pub struct UnionFind(Vec<u32>);

impl UnionFind {
    /// `n` singletons.
    pub fn new(n: usize) -> UnionFind {
        UnionFind((0..n as u32).collect())
    }
    /// Representative of `a`.
    pub fn find(&mut self, mut a: u32) -> u32 {
        while self.0[a as usize] != a {
            let p = self.0[self.0[a as usize] as usize];
            self.0[a as usize] = p;
            a = p;
        }
        a
    }
    /// Joins the sets of `a` and `b` (the smaller index becomes the root: deterministic).
    pub fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.0[hi as usize] = lo;
        }
    }
}

/// The children merged, vertices welded where their bits are equal (the seams).
pub fn merge(meshes: &[Mesh]) -> Mesh {
    let mut out = Mesh::default();
    let mut at: std::collections::HashMap<[u64; 3], u32> = std::collections::HashMap::new();
    for m in meshes {
        let map: Vec<u32> = m
            .vertices
            .iter()
            .map(|v| {
                *at.entry(v.map(f64::to_bits)).or_insert_with(|| {
                    out.vertices.push(*v);
                    out.vertices.len() as u32 - 1
                })
            })
            .collect();
        out.faces
            .extend(m.faces.iter().map(|f| f.map(|v| map[v as usize])));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            density: None,
        }
    }

    #[test]
    fn closed_tetrahedron() {
        let m = tetra();
        let t = m.topology();
        assert_eq!(
            (t.boundary_edges, t.non_manifold_edges, t.misoriented_edges),
            (0, 0, 0)
        );
        assert_eq!((t.components, t.euler), (1, 2));
        assert!((m.volume() - 1.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn open_and_flipped() {
        let mut m = tetra();
        m.faces[3] = [1, 3, 2];
        assert_eq!(m.topology().misoriented_edges, 3);
        m.retain_faces(|i, _| i != 0);
        let t = m.topology();
        assert_eq!(t.boundary_edges, 3);
        assert_eq!(m.vertices.len(), 4);
    }

    /// Merging welds exactly the vertices with equal bits: two triangles sharing an edge
    /// become one piece with one shared edge; a vertex one ulp away stays apart.
    #[test]
    fn merge_welds_equal_bits_only() {
        let a = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2]],
            density: None,
        };
        let b = Mesh {
            vertices: vec![[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2]],
            density: None,
        };
        let m = merge(&[a.clone(), b]);
        assert_eq!((m.vertices.len(), m.faces.len()), (4, 2));
        assert_eq!(m.topology().boundary_edges, 4);
        let c = Mesh {
            vertices: vec![
                [f64::from_bits(1.0f64.to_bits() + 1), 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            faces: vec![[0, 1, 2]],
            density: None,
        };
        assert_eq!(merge(&[a, c]).vertices.len(), 5);
    }
}
