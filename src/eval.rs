//! `citytile eval`: how well a mesh fits a cloud (the paper's Table I measure and more).
//!
//! - cloud → mesh: exact unsigned distance from every point to the nearest triangle
//!   ([`TriangleGrid`], Ericson's closest-point regions);
//! - mesh → cloud: from area-uniform samples on the mesh (as many as the cloud has points, at
//!   most 4M; a fixed seed, so runs repeat) to the nearest cloud point;
//! - mean, σ, median, p95, max and RMSE of each; face and vertex counts; boundary edges, holes
//!   (boundary loops not lying on the mesh's outer box in x or y), non-manifold edges and
//!   connected components.

use crate::mesh::distance::TriangleGrid;
use crate::mesh::Mesh;
use crate::normals::PointTree;
use rayon::prelude::*;
use serde::Serialize;

/// Distance statistics (m).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Stats {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Median.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
    /// Root mean square.
    pub rmse: f64,
}

impl Stats {
    /// Statistics of `d` (sorted in place).
    pub fn of(d: &mut [f64]) -> Stats {
        if d.is_empty() {
            return Stats::default();
        }
        d.par_sort_unstable_by(f64::total_cmp);
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let ms = d.iter().map(|x| x * x).sum::<f64>() / n;
        Stats {
            mean,
            std: (ms - mean * mean).max(0.0).sqrt(),
            median: d[d.len() / 2],
            p95: d[((d.len() - 1) as f64 * 0.95) as usize],
            max: d[d.len() - 1],
            rmse: ms.sqrt(),
        }
    }
}

/// What `eval` prints with `--json`: one flat object.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    /// Cloud → mesh.
    #[serde(flatten, with = "prefix_c2m")]
    pub c2m: Stats,
    /// Mesh → cloud.
    #[serde(flatten, with = "prefix_m2c")]
    pub m2c: Stats,
    /// Points in the cloud.
    pub points: usize,
    /// Samples drawn on the mesh.
    pub samples: usize,
    /// Faces.
    pub faces: usize,
    /// Vertices.
    pub vertices: usize,
    /// Edges with one face.
    pub boundary_edges: usize,
    /// Boundary loops not on the mesh's outer box.
    pub holes: usize,
    /// Edges with more than two faces.
    pub non_manifold_edges: usize,
    /// Connected pieces.
    pub components: usize,
    /// Wall time (s).
    pub seconds: f64,
}

macro_rules! prefixed {
    ($m:ident, $p:literal) => {
        mod $m {
            use super::Stats;
            use serde::ser::{SerializeMap, Serializer};
            pub fn serialize<S: Serializer>(s: &Stats, ser: S) -> Result<S::Ok, S::Error> {
                let mut m = ser.serialize_map(Some(6))?;
                m.serialize_entry(concat!($p, "mean"), &s.mean)?;
                m.serialize_entry(concat!($p, "std"), &s.std)?;
                m.serialize_entry(concat!($p, "median"), &s.median)?;
                m.serialize_entry(concat!($p, "p95"), &s.p95)?;
                m.serialize_entry(concat!($p, "max"), &s.max)?;
                m.serialize_entry(concat!($p, "rmse"), &s.rmse)?;
                m.end()
            }
        }
    };
}
prefixed!(prefix_c2m, "c2m_");
prefixed!(prefix_m2c, "m2c_");

/// Samples at most this many points on the mesh.
const MAX_SAMPLES: usize = 4_000_000;

/// Evaluates `mesh` against `cloud` (same frame).
pub fn evaluate(mesh: &Mesh, cloud: &[[f64; 3]]) -> Report {
    detailed(mesh, cloud, cloud).report
}

/// An evaluation with its distances.
pub struct Detailed {
    /// The figures.
    pub report: Report,
    /// Cloud → mesh distance of every point, in the order given.
    pub c2m: Vec<f64>,
    /// Mesh → cloud distance of every sample.
    pub m2c: Vec<f64>,
}

/// Evaluates `mesh`: cloud → mesh from `points`, mesh → cloud (as many samples as `points`)
/// against `cloud` (which may hold more points than `points`, e.g. a tile's skirt).
pub fn detailed(mesh: &Mesh, points: &[[f64; 3]], cloud: &[[f64; 3]]) -> Detailed {
    let t = std::time::Instant::now();
    let grid = TriangleGrid::new(mesh);
    let c2m = in_morton_order(points, |p| grid.distance(p));
    let samples = area_samples(mesh, points.len().min(MAX_SAMPLES), 0x5eed);
    let m2c: Vec<f64> = if cloud.is_empty() {
        Vec::new()
    } else {
        let (lo, _) = crate::mesh::bounds_of(cloud);
        let local: Vec<[f32; 3]> = cloud
            .iter()
            .map(|p| std::array::from_fn(|a| (p[a] - lo[a]) as f32))
            .collect();
        let tree = PointTree::new(&local);
        in_morton_order(&samples, |s| {
            let q: [f32; 3] = std::array::from_fn(|a| (s[a] - lo[a]) as f32);
            // The f32 tree finds the nearest point; the distance is measured in f64.
            match tree.nearest_one(&q) {
                Some((i, _)) => {
                    let c = cloud[i as usize];
                    ((s[0] - c[0]).powi(2) + (s[1] - c[1]).powi(2) + (s[2] - c[2]).powi(2)).sqrt()
                }
                None => f64::INFINITY,
            }
        })
    };
    let topo = mesh.topology();
    let report = Report {
        c2m: Stats::of(&mut c2m.clone()),
        m2c: Stats::of(&mut m2c.clone()),
        points: points.len(),
        samples: samples.len(),
        faces: mesh.faces.len(),
        vertices: mesh.vertices.len(),
        boundary_edges: topo.boundary_edges,
        holes: holes(mesh),
        non_manifold_edges: topo.non_manifold_edges,
        components: topo.components,
        seconds: t.elapsed().as_secs_f64(),
    };
    Detailed { report, c2m, m2c }
}

/// `f` of every point, in input order, evaluated in parallel in Morton order: neighbouring
/// queries then walk the same part of the grid or tree, which keeps it in cache (random
/// samples otherwise miss it on nearly every query).
fn in_morton_order(points: &[[f64; 3]], f: impl Fn([f64; 3]) -> f64 + Sync) -> Vec<f64> {
    let p32: Vec<[f32; 3]> = points.iter().map(|p| p.map(|c| c as f32)).collect();
    let order = crate::normals::morton_order(&p32);
    let found: Vec<f64> = order
        .par_iter()
        .with_min_len(1024)
        .map(|&i| f(points[i as usize]))
        .collect();
    let mut out = vec![0.0; points.len()];
    for (&i, d) in order.iter().zip(found) {
        out[i as usize] = d;
    }
    out
}

/// `n` points uniform by area on `mesh` (deterministic for a seed).
pub fn area_samples(mesh: &Mesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    if mesh.faces.is_empty() || n == 0 {
        return Vec::new();
    }
    let tri = |f: &[u32; 3]| f.map(|i| mesh.vertices[i as usize]);
    let mut cdf: Vec<f64> = Vec::with_capacity(mesh.faces.len());
    let mut acc = 0.0;
    for f in &mesh.faces {
        acc += mesh.face_area(f);
        cdf.push(acc);
    }
    if acc <= 0.0 {
        return Vec::new();
    }
    // SplitMix64, one stream per sample index: the same samples whatever the thread count.
    let uniform = |k: u64| -> f64 {
        let mut z = seed.wrapping_add(k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|k| {
            let k = k as u64;
            let r = uniform(3 * k) * acc;
            let i = cdf.partition_point(|&c| c < r).min(cdf.len() - 1);
            let [a, b, c] = tri(&mesh.faces[i]);
            let (mut s, mut t) = (uniform(3 * k + 1), uniform(3 * k + 2));
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            std::array::from_fn(|d| a[d] + s * (b[d] - a[d]) + t * (c[d] - a[d]))
        })
        .collect()
}

/// How far (m) a vertex may lie off the outer box and still be on it: GLB content read back
/// holds f32 positions relative to each node's centre, a few µm apart from one GLB to the next
/// along the region's edge.
pub const ON_BOX: f64 = 1e-4;

/// Boundary loops (connected sets of boundary edges) with a vertex off the mesh's outer box in
/// x and y (by more than [`ON_BOX`]): holes, as opposed to the border a tile or region is cut at.
pub fn holes(mesh: &Mesh) -> usize {
    let mut edges: Vec<(u32, u32)> = mesh
        .faces
        .par_iter()
        .flat_map_iter(|f| {
            (0..3).map(move |k| (f[k].min(f[(k + 1) % 3]), f[k].max(f[(k + 1) % 3])))
        })
        .collect();
    edges.par_sort_unstable();
    let boundary: Vec<(u32, u32)> = edges
        .chunk_by(|a, b| a == b)
        .filter(|r| r.len() == 1)
        .map(|r| r[0])
        .collect();
    let (lo, hi) = mesh.bounds();
    let on_box = |v: u32| {
        let p = mesh.vertices[v as usize];
        (0..2).any(|a| (p[a] - lo[a]).abs() < ON_BOX || (hi[a] - p[a]).abs() < ON_BOX)
    };
    let mut uf = crate::mesh::UnionFind::new(mesh.vertices.len());
    for &(a, b) in &boundary {
        uf.union(a, b);
    }
    let mut inner: std::collections::BTreeMap<u32, bool> = std::collections::BTreeMap::new();
    for &(a, b) in &boundary {
        let r = uf.find(a);
        let off = !on_box(a) || !on_box(b);
        *inner.entry(r).or_insert(false) |= off;
    }
    inner.values().filter(|&&v| v).count()
}

/// The tile a stored point is scored in: the one whose core holds it, or, when that tile has
/// no mesh (a point on the region's outer edge, or in a tile without a surface), the smallest
/// key among the meshed tiles whose skirt holds it; `None` if there is none.
pub fn owner(
    plan: &crate::plan::Plan,
    meshed: &std::collections::HashSet<tiling::TileKey>,
    p: &[f64; 3],
) -> Option<tiling::TileKey> {
    let k = plan.grid.key_of(p[0], p[1]);
    if meshed.contains(&k) {
        return Some(k);
    }
    (-1..=1)
        .flat_map(|di| {
            (-1..=1).map(move |dj| tiling::TileKey {
                i: k.i + di,
                j: k.j + dj,
            })
        })
        .filter(|n| meshed.contains(n))
        .filter(|&n| {
            let b = plan.grid.skirt_bounds(n);
            (0..2).all(|a| p[a] >= b.min[a] && p[a] <= b.max[a])
        })
        .min()
}

impl Report {
    /// The report as `citytile eval --mesh --cloud` prints it.
    pub fn render_text(&self) -> String {
        let r = self;
        format!(
            "{} points, {} faces, {} vertices\n\
             cloud→mesh: mean {:.4} σ {:.4} median {:.4} p95 {:.4} max {:.4} RMSE {:.4} m\n\
             mesh→cloud ({} samples): mean {:.4} σ {:.4} median {:.4} p95 {:.4} max {:.4} RMSE {:.4} m\n\
             {} boundary edges, {} holes, {} non-manifold edges, {} components ({:.2} s)\n",
            r.points, r.faces, r.vertices,
            r.c2m.mean, r.c2m.std, r.c2m.median, r.c2m.p95, r.c2m.max, r.c2m.rmse,
            r.samples, r.m2c.mean, r.m2c.std, r.m2c.median, r.m2c.p95, r.m2c.max, r.m2c.rmse,
            r.boundary_edges, r.holes, r.non_manifold_edges, r.components, r.seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(hole: bool) -> Mesh {
        // A 4 × 4 grid of unit squares; optionally without the two triangles of one inner cell.
        let mut m = Mesh::default();
        for j in 0..5 {
            for i in 0..5 {
                m.vertices.push([f64::from(i), f64::from(j), 0.0]);
            }
        }
        for j in 0..4u32 {
            for i in 0..4u32 {
                if hole && (i, j) == (1, 1) {
                    continue;
                }
                let p = j * 5 + i;
                m.faces.push([p, p + 1, p + 6]);
                m.faces.push([p, p + 6, p + 5]);
            }
        }
        m
    }

    #[test]
    fn distances_samples_and_holes() {
        let m = square(false);
        // Points 0.5 m above the plane: every cloud→mesh distance is 0.5.
        let cloud: Vec<[f64; 3]> = (0..100)
            .map(|k| {
                [
                    0.2 + (k % 10) as f64 * 0.4,
                    0.2 + (k / 10) as f64 * 0.4,
                    0.5,
                ]
            })
            .collect();
        let r = evaluate(&m, &cloud);
        assert!(
            (r.c2m.mean - 0.5).abs() < 1e-12 && r.c2m.std < 1e-9,
            "{r:?}"
        );
        assert!((r.c2m.rmse - 0.5).abs() < 1e-12);
        // Mesh→cloud: at least the 0.5 m height, at most the lattice's half-diagonal above it.
        assert!(r.m2c.median >= 0.5 && r.m2c.max < (0.5f64.powi(2) + 0.3f64.powi(2)).sqrt() + 1e-6);
        assert_eq!((r.faces, r.holes, r.boundary_edges), (32, 0, 16));
        assert_eq!(holes(&square(true)), 1);
        // Samples are uniform by area: about half fall in the lower half.
        let s = area_samples(&m, 10_000, 1);
        let low = s.iter().filter(|p| p[1] < 2.0).count();
        assert!((4700..5300).contains(&low), "{low}");
        assert_eq!(s, area_samples(&m, 10_000, 1));
    }
}
