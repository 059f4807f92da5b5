//! Per-point normals, sample areas and outlier flags from k nearest neighbours (queried on a grid
//! of vertical columns, [`columns`]).
//!
//! - Normal: the eigenvector of the smallest eigenvalue of the neighbourhood's covariance (PCA);
//!   where the neighbourhood spans a crease (a wall's foot, an eave, a corner), of the point's
//!   own plane, found by sequential RANSAC (`plane_fit`). Oriented toward `up` (aerial data is
//!   seen from above; Kazhdan's reconstruction needs a consistent inside/outside), walls by
//!   where the sky is.
//! - Area: each point's share of the surface, `π r² / m` with `r` the neighbourhood's radius and
//!   `m` the neighbours on the point's own plane, times the share of the disk its surface
//!   covers. Weighting normals and screening by area makes the solver independent of the
//!   point density (the role of PoissonRecon's kernel density estimate).
//! - Outliers (optional): points whose mean neighbour distance exceeds the global mean by
//!   `std_ratio` standard deviations (statistical outlier removal, as in PCL and Open3D).

pub mod columns;

use columns::ColumnGrid;
use glam::{DVec3, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZeroUsize;

/// Neighbourhood results for every point.
pub struct Neighbourhoods {
    /// Unit normals (zero where the neighbourhood is degenerate: fewer than 3 distinct points).
    pub normals: Vec<[f32; 3]>,
    /// Surface area per point (m²).
    pub area: Vec<f32>,
    /// Mean distance to the neighbours (m).
    pub mean_dist: Vec<f32>,
}

/// k-d tree over points (kiddo), for neighbourhood and distance queries off the normals pass.
pub struct PointTree {
    tree: ImmutableKdTree<f32, 3>,
    n: usize,
}

impl PointTree {
    /// Builds the tree (points must be finite).
    pub fn new(points: &[[f32; 3]]) -> PointTree {
        let tree = ImmutableKdTree::new_from_slice(points).expect("finite points");
        PointTree {
            tree,
            n: points.len(),
        }
    }

    /// Index and squared distance of the nearest point to `q` (`None` for an empty tree);
    /// cheaper than [`PointTree::nearest`] with `k` = 1.
    pub fn nearest_one(&self, q: &[f32; 3]) -> Option<(u32, f32)> {
        if self.n == 0 {
            return None;
        }
        let r = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        Some((r.item, r.distance))
    }

    /// Indices and squared distances of the `k` nearest points to `q`, nearest first.
    pub fn nearest(&self, q: &[f32; 3], k: usize) -> Vec<(u32, f32)> {
        let k = k.min(self.n);
        let Some(k) = NonZeroUsize::new(k) else {
            return Vec::new();
        };
        self.tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item, r.distance))
            .collect()
    }
}

impl PointTree {
    /// Indices and squared distances of the points within squared distance `r2` of `q`, in
    /// index order.
    pub fn within(&self, q: &[f32; 3], r2: f32) -> Vec<(u32, f32)> {
        let mut v: Vec<(u32, f32)> = self
            .tree
            .query(q)
            .within::<SquaredEuclidean<f32>>(r2)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| (r.item, r.distance))
            .collect();
        v.sort_unstable_by_key(|r| r.0);
        v
    }
}

/// Normals, areas and neighbour distances from the `k` nearest neighbours of each point.
/// `keep_normals` supplies normals from the source (a PLY with normals): they are kept where
/// non-zero, and only areas are estimated for them.
pub fn estimate(
    points: &[[f32; 3]],
    k: usize,
    up: [f32; 3],
    keep_normals: Option<&[[f32; 3]]>,
) -> Neighbourhoods {
    estimate_with(points, k, DEFAULT_TOLERANCE, up, keep_normals)
}

/// Default neighbour count for normals and areas: on aerial LiDAR at 4 points/m² (0.1 m noise)
/// 16 neighbours cut the normals' scatter on roofs and ground against 12 (3.4° against 4.8°
/// mean error on the synthetic city) and bring mesh→truth from 0.069 to 0.067 m.
pub const DEFAULT_NEIGHBOURS: usize = 16;

/// Default plane tolerance (m) of [`estimate`]: about 2.5 σ of aerial LiDAR's range noise.
pub const DEFAULT_TOLERANCE: f32 = 0.25;

/// [`estimate`] with the plane tolerance given: neighbours further than `tolerance` (m) from
/// a point's plane are not on its surface.
pub fn estimate_with(
    points: &[[f32; 3]],
    k: usize,
    tolerance: f32,
    up: [f32; 3],
    keep_normals: Option<&[[f32; 3]]>,
) -> Neighbourhoods {
    let tree = ColumnGrid::new(points);
    let k = k.max(3);
    // Query in Morton order: neighbouring queries touch the same columns, which matters
    // when the input comes in random order (a 4× difference on a shuffled city).
    let order = morton_order(points);
    let rows_sorted: Vec<([f32; 3], f32, f32, Wall)> = order
        .par_iter()
        .with_min_len(512)
        .map(|&i| {
            let i = i as usize;
            let p = &points[i];
            let nb = tree.nearest(p, k + 1);
            // The point itself is among its nearest; skip it for distances.
            let (m, sum) = nb
                .iter()
                .filter(|(j, _)| *j as usize != i)
                .fold((0usize, 0f32), |(m, s), r| (m + 1, s + r.1.sqrt()));
            let mean = sum / m.max(1) as f32;
            let given = keep_normals
                .map(|n| n[i])
                .filter(|n| n.iter().any(|c| *c != 0.0) && n.iter().all(|c| c.is_finite()));
            let fit = plane_fit(points, &tree, i, &nb, tolerance);
            let area = fit.area;
            let (n, wall) = match given {
                Some(n) => (normalise(n), Wall::No),
                None => {
                    let n = orient_up(fit.normal, up);
                    let tilt: f32 = (0..3).map(|a| n[a] * up[a]).sum();
                    if n != [0.0; 3] && tilt.abs() < 0.3 {
                        orient_wall(points, &tree, i, n)
                    } else {
                        (n, Wall::No)
                    }
                }
            };
            (n, area, mean, wall)
        })
        .collect();
    let mut rows = vec![([0f32; 3], 0f32, 0f32, Wall::No); points.len()];
    for (k, &i) in order.iter().enumerate() {
        rows[i as usize] = rows_sorted[k];
    }
    propagate_wall_signs(points, &tree, k, tolerance, &mut rows, &order);
    let mut out = Neighbourhoods {
        normals: Vec::with_capacity(rows.len()),
        area: Vec::with_capacity(rows.len()),
        mean_dist: Vec::with_capacity(rows.len()),
    };
    for (n, a, d, _) in rows {
        out.normals.push(n);
        out.area.push(a);
        out.mean_dist.push(d);
    }
    out
}

/// Point indices sorted by the Morton code of their position (16 bits per axis over the
/// bounding box); ties keep input order, so the result is deterministic.
pub fn morton_order(points: &[[f32; 3]]) -> Vec<u32> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let spread = |v: u64| {
        // Interleave 16 bits with two zero bits between each (x → x00x00x…).
        let mut x = v & 0xffff;
        x = (x | x << 16) & 0x0000_ff00_00ff;
        x = (x | x << 8) & 0x00f0_0f00_f00f;
        x = (x | x << 4) & 0x0c30_c30c_30c3;
        (x | x << 2) & 0x2492_4924_9249
    };
    let mut keyed: Vec<(u64, u32)> = points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let q: [u64; 3] = std::array::from_fn(|a| {
                let e = (hi[a] - lo[a]).max(f32::MIN_POSITIVE);
                (((p[a] - lo[a]) / e * 65535.0) as u64).min(65535)
            });
            (
                spread(q[0]) | spread(q[1]) << 1 | spread(q[2]) << 2,
                i as u32,
            )
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Flags statistical outliers: mean neighbour distance above `mean + std_ratio · σ`.
pub fn outliers(mean_dist: &[f32], std_ratio: f32) -> Vec<bool> {
    let n = mean_dist.len().max(1) as f64;
    let mu = mean_dist.iter().map(|&d| f64::from(d)).sum::<f64>() / n;
    let var = mean_dist
        .iter()
        .map(|&d| (f64::from(d) - mu).powi(2))
        .sum::<f64>()
        / n;
    let limit = mu + f64::from(std_ratio) * var.sqrt();
    mean_dist.iter().map(|&d| f64::from(d) > limit).collect()
}

fn normalise(n: [f32; 3]) -> [f32; 3] {
    let n = Vec3::from(n);
    (n / n.length()).to_array()
}

/// A point's tangent plane: its unit normal (unoriented; zero when degenerate) and its area
/// (m², the point's share of its surface).
struct Fit {
    normal: [f32; 3],
    area: f32,
}

/// Candidate planes tried per round of `plane_fit`'s search, each through three of the
/// neighbours (a fixed pseudo-random choice, so the result is deterministic).
const TRIPLES: usize = 48;

/// How many times `k` neighbours the crease search looks at.
const WIDE: usize = 5;

/// The plane of point `i` from its `k` nearest neighbours `nb` (itself included).
///
/// Where every neighbour lies within `tol` of the PCA plane, that plane. Otherwise the
/// neighbourhood spans a crease (a wall's foot or eave, a building's corner), where PCA
/// averages two surfaces, and a sparse surface beside a dense one (aerial walls hold a
/// fraction of the ground's points) is outvoted. Then sequential RANSAC over `3k`
/// neighbours: the plane through three of them with the most neighbours within `tol` is
/// the neighbourhood's dominant surface; if the point lies on it, it is the point's plane,
/// otherwise its points are set aside and the search repeats on the rest. When no round
/// finds a plane through the point (a noisy point beside its own plane), the nearest found
/// within `2 tol` is taken. The plane is refitted by PCA on its inliers and the point.
///
/// Area: the neighbourhood's ball of radius r cuts a disk of area π r² from the plane,
/// holding the plane's inliers, so area = π r² / inliers (at a crease the other surface's
/// points are not this point's neighbours on its own surface).
fn plane_fit(points: &[[f32; 3]], tree: &ColumnGrid, i: usize, nb: &[(u32, f32)], tol: f32) -> Fit {
    let p = points[i];
    let area_of =
        |r2: f32, inliers: usize| std::f32::consts::PI * r2.max(1e-12) / inliers.max(1) as f32;
    let all: Vec<u32> = nb.iter().map(|r| r.0).collect();
    let others = nb.iter().filter(|r| r.0 as usize != i).count();
    let r2 = nb.last().map_or(0.0, |r| r.1);
    let whole = pca(points, &all);
    if let Some((n, c)) = whole {
        let off = |j: &u32| {
            let q = points[*j as usize];
            (Vec3::from(q) - Vec3::from(c)).dot(n.into()).abs()
        };
        if all.iter().all(|j| off(j) <= tol) {
            let c = [c[0] - p[0], c[1] - p[1], c[2] - p[2]];
            return Fit {
                normal: n,
                area: disk_share(c, n, r2.sqrt(), all.len()) * area_of(r2, others),
            };
        }
    }
    let wide = tree.nearest(&p, WIDE * others.max(1) + 1);
    let r2 = wide.last().map_or(0.0, |r| r.1);
    let rel: Vec<[f32; 3]> = wide
        .iter()
        .filter(|r| r.0 as usize != i)
        .map(|r| std::array::from_fn(|a| points[r.0 as usize][a] - p[a]))
        .collect();
    // Offsets still in play; planes found not through the point, with their inliers.
    let mut live: Vec<usize> = (0..rel.len()).collect();
    let mut passed: Vec<(f32, Vec<usize>)> = Vec::new();
    let mut chosen: Option<Vec<usize>> = None;
    for _ in 0..3 {
        let Some((n, d)) = dominant_plane(&rel, &live, tol) else {
            break;
        };
        let (on, off): (Vec<usize>, Vec<usize>) = live
            .iter()
            .partition(|&&m| (Vec3::from(rel[m]).dot(n.into()) - d).abs() <= tol);
        if d.abs() <= tol {
            chosen = Some(on);
            break;
        }
        passed.push((d.abs(), on));
        live = off;
    }
    let chosen = chosen.or_else(|| {
        passed
            .into_iter()
            .filter(|(d, _)| *d <= 2.0 * tol)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, on)| on)
    });
    let Some(on) = chosen else {
        // No surface of the neighbourhood holds the point (an outlier): PCA's plane, and the
        // area of a point of the wide neighbourhood.
        return Fit {
            normal: whole.map_or([0.0; 3], |(n, _)| n),
            area: area_of(r2, rel.len()),
        };
    };
    let mut pts: Vec<[f32; 3]> = on.iter().map(|&m| rel[m]).collect();
    pts.push([0.0; 3]);
    let idx: Vec<u32> = (0..pts.len() as u32).collect();
    let fitted = pca(&pts, &idx);
    let normal = fitted.map_or([0.0; 3], |(n, _)| n);
    let covered = fitted.map_or(1.0, |(n, c)| disk_share(c, n, r2.sqrt(), pts.len()));
    Fit {
        normal,
        area: covered * area_of(r2, on.len()),
    }
}

/// The share of the disk of radius `r` around the point (the origin) that its surface
/// covers, from how far the inliers' centroid `c` sits off the point within the plane of
/// normal `n`: a surface that ends at a crease (a wall at its foot, a roof at its eave)
/// covers a disk cut by a chord, whose centroid moves toward the kept side. With the chord
/// at s·r from the centre (kept: x ≥ s), the share is (acos s − s√(1−s²))/π and the centroid
/// sits at (2/3)(1−s²)^{3/2} / (acos s − s√(1−s²)) · r. The centroid of `m` uniform points
/// scatters by E|c|² = r²/(2m) even on a whole disk: offsets within three times that count as
/// a whole disk, and that much is taken off larger ones.
fn disk_share(c: [f32; 3], n: [f32; 3], r: f32, m: usize) -> f32 {
    if r <= 0.0 || m == 0 {
        return 1.0;
    }
    let c = Vec3::from(c);
    let along = c.dot(n.into());
    let inplane2 = (c.length_squared() - along * along).max(0.0) / (r * r);
    let scatter = 1.0 / (2.0 * m as f32);
    if inplane2 <= 3.0 * scatter {
        return 1.0;
    }
    let off2 = inplane2 - scatter;
    let off = off2.sqrt().min(0.99);
    let seg = |s: f32| s.clamp(-1.0, 1.0).acos() - s * (1.0 - s * s).max(0.0).sqrt();
    let centroid = |s: f32| (2.0 / 3.0) * (1.0 - s * s).max(0.0).powf(1.5) / seg(s).max(1e-6);
    // centroid(s) rises monotonically from 0 at s = −1; bisect for the observed offset.
    let (mut lo, mut hi) = (-1.0f32, 0.999f32);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if centroid(mid) < off {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    seg(0.5 * (lo + hi)) / std::f32::consts::PI
}

/// Of [`TRIPLES`] planes through three of the offsets `live`, the one with the most offsets
/// within `tol` (ties: the smaller sum of distances), as (n, d) with the plane x·n = d;
/// `None` when fewer than 3 are live or all triples are degenerate.
fn dominant_plane(rel: &[[f32; 3]], live: &[usize], tol: f32) -> Option<([f32; 3], f32)> {
    let l = live.len();
    if l < 3 {
        return None;
    }
    let soa = Lanes::new(live.iter().map(|&m| rel[m]));
    // A fixed sequence (an LCG), so every point and every run tries the same triples.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut pick = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((state >> 33) % l as u64) as usize
    };
    let mut best: Option<([f32; 3], f32, usize, f32)> = None;
    for _ in 0..TRIPLES {
        let (a, b, c) = (pick(), pick(), pick());
        if a == b || b == c || a == c {
            continue;
        }
        let o = Vec3::from(rel[live[a]]);
        let u = Vec3::from(rel[live[b]]) - o;
        let v = Vec3::from(rel[live[c]]) - o;
        let Some(n) = plane_normal(u, v) else {
            continue;
        };
        let d = o.dot(n.into());
        let (count, spread) = soa.score(n, d, tol);
        if best.is_none_or(|(_, _, bc, bs)| count > bc || (count == bc && spread < bs)) {
            best = Some((n, d, count, spread));
        }
    }
    best.map(|(n, d, _, _)| (n, d))
}

/// Offsets in structure-of-arrays form, padded to whole lanes of 8 (padding lies far off
/// every plane), so scoring a plane vectorises.
struct Lanes {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Lanes {
    fn new(offsets: impl Iterator<Item = [f32; 3]>) -> Lanes {
        let (mut x, mut y, mut z) = (Vec::new(), Vec::new(), Vec::new());
        for o in offsets {
            x.push(o[0]);
            y.push(o[1]);
            z.push(o[2]);
        }
        while x.len() % 8 != 0 {
            x.push(f32::INFINITY);
            y.push(0.0);
            z.push(0.0);
        }
        Lanes { x, y, z }
    }

    /// Offsets within `tol` of the plane x·n = d, and the sum of their distances (summed in
    /// 8 lanes, a fixed order, so the result is deterministic).
    fn score(&self, n: [f32; 3], d: f32, tol: f32) -> (usize, f32) {
        let mut count = [0u32; 8];
        let mut spread = [0f32; 8];
        for ((x, y), z) in self
            .x
            .chunks_exact(8)
            .zip(self.y.chunks_exact(8))
            .zip(self.z.chunks_exact(8))
        {
            for k in 0..8 {
                // Padding: ∞·n is ±∞ or NaN; neither compares ≤ tol.
                let e = (x[k] * n[0] + y[k] * n[1] + z[k] * n[2] - d).abs();
                let on = e <= tol;
                count[k] += u32::from(on);
                spread[k] += if on { e } else { 0.0 };
            }
        }
        (count.iter().map(|&c| c as usize).sum(), spread.iter().sum())
    }
}

/// Unit normal of the plane spanned by `u` and `v`; `None` when they are within ~15° of
/// collinear (an ill-defined plane).
fn plane_normal(u: Vec3, v: Vec3) -> Option<[f32; 3]> {
    let c = u.cross(v);
    let l2 = c.length_squared();
    let wide = l2 > 0.07 * u.length_squared() * v.length_squared();
    (wide && l2 > 0.0).then(|| (c / l2.sqrt()).to_array())
}

/// PCA plane of the points `idx`: unit normal (smallest eigenvector of the covariance) and
/// centroid; `None` when degenerate (fewer than 3 points, collinear or coincident).
fn pca(points: &[[f32; 3]], idx: &[u32]) -> Option<([f32; 3], [f32; 3])> {
    if idx.len() < 3 {
        return None;
    }
    let m = idx.len() as f64;
    let mut c = [0.0f64; 3];
    for j in idx {
        for a in 0..3 {
            c[a] += f64::from(points[*j as usize][a]) / m;
        }
    }
    let mut cov = [[0.0f64; 3]; 3];
    for j in idx {
        let p = points[*j as usize];
        let d = [
            f64::from(p[0]) - c[0],
            f64::from(p[1]) - c[1],
            f64::from(p[2]) - c[2],
        ];
        for r in 0..3 {
            for s in 0..3 {
                cov[r][s] += d[r] * d[s];
            }
        }
    }
    let n = smallest_eigenvector(cov)?;
    Some((n.map(|v| v as f32), c.map(|v| v as f32)))
}

/// `n` flipped to the side of `up` (zero stays zero).
fn orient_up(n: [f32; 3], up: [f32; 3]) -> [f32; 3] {
    if Vec3::from(n).dot(up.into()) < 0.0 {
        n.map(|c| -c)
    } else {
        n
    }
}

/// Whether a normal is a wall's, and whether its sign was decided.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Wall {
    No,
    Decided,
    Undecided,
}

/// Orients a near-vertical normal (a wall seen from above, where "up" says nothing). Aerial
/// sensors look down, so outside a wall there is open sky above (the ground is below), and
/// inside there is the roof: the side whose column, 0.7 m off the wall, holds fewer points
/// higher than this one is outside. Undecided when both columns hold the same number. The
/// columns are vertical: `up` is +z here.
fn orient_wall(points: &[[f32; 3]], grid: &ColumnGrid, i: usize, n: [f32; 3]) -> ([f32; 3], Wall) {
    let p = points[i];
    let above = |sign: f32| -> usize {
        let c = [p[0] + sign * 0.7 * n[0], p[1] + sign * 0.7 * n[1]];
        grid.count_above(c, 0.5, p[2] + 0.5)
    };
    let (out, inn) = (above(1.0), above(-1.0));
    match out.cmp(&inn) {
        std::cmp::Ordering::Less => (n, Wall::Decided),
        std::cmp::Ordering::Greater => (n.map(|c| -c), Wall::Decided),
        std::cmp::Ordering::Equal => (n, Wall::Undecided),
    }
}

/// Gives every wall normal a consistent side. Mid-wall points see nothing off their plane:
/// they take the sign of the decided wall normals on the same plane around them (within
/// `tol` of it, |cos| > 0.7, among `WIDE · k` neighbours: walls are sparse in aerial data),
/// sweeping a few times in Morton order so signs spread along a wall (sequential, so
/// deterministic). Then a decided normal that at least three of those neighbours oppose, and
/// twice as many oppose as agree, is flipped: the column test misjudges a few points.
fn propagate_wall_signs(
    points: &[[f32; 3]],
    tree: &ColumnGrid,
    k: usize,
    tol: f32,
    rows: &mut [([f32; 3], f32, f32, Wall)],
    order: &[u32],
) {
    let walls: Vec<usize> = order
        .iter()
        .map(|&i| i as usize)
        .filter(|&i| rows[i].3 != Wall::No)
        .collect();
    let rows_ro: &[([f32; 3], f32, f32, Wall)] = rows;
    let coplanar: Vec<Vec<u32>> = walls
        .par_iter()
        .with_min_len(64)
        .map(|&i| {
            let (n, p) = (rows_ro[i].0, points[i]);
            tree.nearest(&p, WIDE * k + 1)
                .into_iter()
                .map(|r| r.0)
                .filter(|&j| {
                    let (m, q) = (rows_ro[j as usize].0, points[j as usize]);
                    j as usize != i
                        && rows_ro[j as usize].3 != Wall::No
                        && Vec3::from(n).dot(m.into()).abs() > 0.7
                        && (Vec3::from(q) - Vec3::from(p)).dot(n.into()).abs() <= tol
                })
                .collect()
        })
        .collect();
    for _ in 0..4 {
        let mut changed = false;
        for (w, &i) in walls.iter().enumerate() {
            if rows[i].3 != Wall::Undecided {
                continue;
            }
            let n = rows[i].0;
            let vote: f32 = coplanar[w]
                .iter()
                .map(|&j| rows[j as usize])
                .filter(|r| r.3 == Wall::Decided)
                .map(|r| Vec3::from(n).dot(r.0.into()))
                .sum();
            if vote != 0.0 {
                if vote < 0.0 {
                    rows[i].0 = n.map(|c| -c);
                }
                rows[i].3 = Wall::Decided;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let rows_ro: &[([f32; 3], f32, f32, Wall)] = rows;
    let flip: Vec<bool> = walls
        .par_iter()
        .zip(&coplanar)
        .map(|(&i, near)| {
            let (n, w) = (rows_ro[i].0, rows_ro[i].3);
            let (mut agree, mut oppose) = (0usize, 0usize);
            for &j in near {
                let r = rows_ro[j as usize];
                if r.3 == Wall::Decided {
                    if Vec3::from(n).dot(r.0.into()) > 0.0 {
                        agree += 1;
                    } else {
                        oppose += 1;
                    }
                }
            }
            w == Wall::Decided && oppose >= 3 && oppose > 2 * agree
        })
        .collect();
    for (&i, f) in walls.iter().zip(flip) {
        if f {
            rows[i].0 = rows[i].0.map(|c| -c);
        }
    }
}

/// Unit eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix (closed form,
/// Smith 1961), or `None` when the smallest eigenvalue is not separated (collinear or
/// coincident points).
pub fn smallest_eigenvector(a: [[f64; 3]; 3]) -> Option<[f64; 3]> {
    let p1 = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    if p.is_nan() || p <= 1e-12 * scale {
        return None;
    }
    let b: [[f64; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|s| (a[r][s] - if r == s { q } else { 0.0 }) / p)
    });
    let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
        - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
        + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
    let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    let l_max = q + 2.0 * p * phi.cos();
    let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let l_mid = 3.0 * q - l_max - l_min;
    // Collinear (second spread vanishing) or no separated smallest direction: no normal.
    if l_mid <= 1e-6 * l_max || l_mid - l_min < 1e-9 * (l_max - l_min).max(1e-300) {
        return None;
    }
    let m: [[f64; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|s| a[r][s] - if r == s { l_min } else { 0.0 })
    });
    let [m0, m1, m2] = m.map(DVec3::from);
    let cands = [m0.cross(m1), m0.cross(m2), m1.cross(m2)];
    let best = cands
        .into_iter()
        .max_by(|x, y| x.length_squared().total_cmp(&y.length_squared()))
        .unwrap();
    let l = best.length();
    (l > 0.0).then(|| (best / l).to_array())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_normals_point_up_and_areas_match_spacing() {
        // A tilted plane z = 0.2 x sampled on a 0.5 m grid: normal ∝ (-0.2, 0, 1).
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (i as f32 * 0.5, j as f32 * 0.5);
                pts.push([x, y, 0.2 * x]);
            }
        }
        pts.push([10.0, 10.0, 30.0]);
        let nb = estimate(&pts, 10, [0.0, 0.0, 1.0], None);
        let want = normalise([-0.2, 0.0, 1.0]);
        let interior = 20 * 40 + 20;
        let n = nb.normals[interior];
        let dot: f32 = (0..3).map(|a| n[a] * want[a]).sum();
        assert!(dot > 0.9999, "{n:?}");
        // Area per point ≈ 0.25 m² × the slope factor, within the k-NN estimate's coarseness.
        let a = nb.area[interior];
        assert!(a > 0.15 && a < 0.45, "{a}");
        let out = outliers(&nb.mean_dist, 3.0);
        assert!(out[pts.len() - 1] && !out[interior]);
    }

    /// Ground (z = 0, x > 0) at 4 points/m² meeting a wall (x = 0) at 0.6 points/m², as
    /// aerial LiDAR sees them, with 0.1 m noise: wall points 0.4 m or more above the ground get
    /// the wall's normal and the wall's area, not PCA's mixture of both.
    #[test]
    fn sparse_wall_beside_dense_ground_keeps_its_plane() {
        let mut rng = crate::test_rng::Lcg(12345);
        let mut uniform = || rng.uniform() as f32;
        let mut pts = Vec::new();
        let gauss =
            |u: f32, v: f32| (-2.0 * u.max(1e-9).ln()).sqrt() * (std::f32::consts::TAU * v).cos();
        for _ in 0..(4.0 * 20.0 * 10.0) as usize {
            let (x, y) = (uniform() * 10.0, uniform() * 20.0);
            let g = gauss(uniform(), uniform());
            pts.push([x, y, 0.1 * g]);
        }
        let ground = pts.len();
        for _ in 0..(0.6 * 20.0 * 10.0) as usize {
            let (y, z) = (uniform() * 20.0, uniform() * 10.0);
            let g = gauss(uniform(), uniform());
            pts.push([0.1 * g, y, z]);
        }
        let nb = estimate(&pts, 12, [0.0, 0.0, 1.0], None);
        let mut worst = 0.0f32;
        let mut areas = Vec::new();
        for ((p, n), a) in pts.iter().zip(&nb.normals).zip(&nb.area).skip(ground) {
            if p[1] < 4.0 || p[1] > 16.0 || p[2] < 0.4 || p[2] > 8.0 {
                continue;
            }
            worst = worst.max(1.0 - n[0].abs());
            areas.push(*a);
        }
        assert!(worst < 0.02, "worst wall normal off by {worst}");
        // Each wall point stands for 1 / 0.6 m² of wall, not a share of the ground's points.
        areas.sort_by(f32::total_cmp);
        let median = areas[areas.len() / 2];
        assert!(
            (median / (1.0 / 0.6) - 1.0).abs() < 0.3,
            "median wall area {median} m²"
        );
    }

    #[test]
    fn disk_share_of_whole_and_cut_disks() {
        let up = [0.0, 0.0, 1.0];
        // Centroid at the point: the whole disk.
        assert_eq!(disk_share([0.0; 3], up, 2.0, 20), 1.0);
        // A half disk of radius 2: centroid 4r/(3π) off the point; the offset along the
        // normal does not count.
        let half = disk_share(
            [4.0 * 2.0 / (3.0 * std::f32::consts::PI), 0.0, 0.3],
            up,
            2.0,
            1000,
        );
        assert!((half - 0.5).abs() < 0.02, "{half}");
        // Small offsets are the scatter of a few points on a whole disk.
        assert_eq!(disk_share([0.2, 0.0, 0.0], up, 2.0, 12), 1.0);
    }

    #[test]
    fn degenerate_neighbourhoods_give_zero_normals() {
        let line: Vec<[f32; 3]> = (0..20).map(|i| [i as f32, 0.0, 0.0]).collect();
        let nb = estimate(&line, 8, [0.0, 0.0, 1.0], None);
        assert!(nb.normals.iter().all(|n| *n == [0.0; 3]));
        let same = vec![[1.0f32, 2.0, 3.0]; 10];
        let nb = estimate(&same, 8, [0.0, 0.0, 1.0], None);
        assert!(nb.normals.iter().all(|n| *n == [0.0; 3]));
        assert!(nb.area.iter().all(|a| a.is_finite()));
    }

    #[test]
    fn morton_order_is_a_permutation_grouping_neighbours() {
        let pts: Vec<[f32; 3]> = (0..64)
            .map(|i| [(i % 4) as f32, (i / 4 % 4) as f32, (i / 16) as f32])
            .collect();
        let o = morton_order(&pts);
        let mut sorted = o.clone();
        sorted.sort();
        assert_eq!(sorted, (0..64).collect::<Vec<u32>>());
        // The first 8 are the 2×2×2 block at the origin.
        assert!(o[..8]
            .iter()
            .all(|&i| pts[i as usize].iter().all(|&c| c < 2.0)));
    }

    #[test]
    fn eigenvector_of_diagonal() {
        let v = smallest_eigenvector([[3.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]).unwrap();
        assert!((v[1].abs() - 1.0).abs() < 1e-9);
    }
}
