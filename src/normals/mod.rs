//! Per-point normals, sample areas and outlier flags from k nearest neighbours (kiddo k-d tree).
//!
//! - Normal: the eigenvector of the smallest eigenvalue of the neighbourhood's covariance (PCA),
//!   oriented toward `up` (aerial data is seen from above; Kazhdan's reconstruction needs a
//!   consistent inside/outside).
//! - Area: each point's share of the surface, `π r_k² / k` with `r_k` the distance to its k-th
//!   neighbour. Weighting normals and screening by area makes the solver independent of the
//!   point density (the role of PoissonRecon's kernel density estimate).
//! - Outliers (optional): points whose mean neighbour distance exceeds the global mean by
//!   `std_ratio` standard deviations (statistical outlier removal, as in PCL and Open3D).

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

/// k-d tree over points, for neighbourhood and distance queries.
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
    let tree = PointTree::new(points);
    // Horizontal positions, for the wall orientation's column test (assumes `up` is +z).
    let xy: Vec<[f32; 2]> = points.iter().map(|p| [p[0], p[1]]).collect();
    let columns: ImmutableKdTree<f32, 2> =
        ImmutableKdTree::new_from_slice(&xy).expect("finite points");
    drop(xy);
    let k = k.max(3);
    // Query in Morton order: neighbouring queries touch the same tree leaves, which matters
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
            let others: Vec<&(u32, f32)> = nb.iter().filter(|(j, _)| *j as usize != i).collect();
            let rk2 = others.last().map_or(0.0, |r| r.1).max(1e-12);
            let m = others.len().max(1) as f32;
            let area = std::f32::consts::PI * rk2 / m;
            let mean = others.iter().map(|r| r.1.sqrt()).sum::<f32>() / m;
            let given = keep_normals
                .map(|n| n[i])
                .filter(|n| n.iter().any(|c| *c != 0.0) && n.iter().all(|c| c.is_finite()));
            let (n, wall) = match given {
                Some(n) => (normalise(n), Wall::No),
                None => {
                    let n = pca_normal(points, &nb, up);
                    let tilt: f32 = (0..3).map(|a| n[a] * up[a]).sum();
                    if n != [0.0; 3] && tilt.abs() < 0.3 {
                        orient_wall(points, &columns, i, n, up)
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
    propagate_wall_signs(points, &tree, k, &mut rows, &order);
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
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    n.map(|c| c / l)
}

/// PCA normal of a neighbourhood, oriented toward `up`; zero when degenerate.
fn pca_normal(points: &[[f32; 3]], nb: &[(u32, f32)], up: [f32; 3]) -> [f32; 3] {
    if nb.len() < 3 {
        return [0.0; 3];
    }
    let m = nb.len() as f64;
    let mut c = [0.0f64; 3];
    for (j, _) in nb {
        for a in 0..3 {
            c[a] += f64::from(points[*j as usize][a]) / m;
        }
    }
    let mut cov = [[0.0f64; 3]; 3];
    for (j, _) in nb {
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
    let Some(n) = smallest_eigenvector(cov) else {
        return [0.0; 3];
    };
    let dot = n[0] * f64::from(up[0]) + n[1] * f64::from(up[1]) + n[2] * f64::from(up[2]);
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    n.map(|v| (v * s) as f32)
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
/// higher than this one is outside. Undecided when both columns hold the same number.
fn orient_wall(
    points: &[[f32; 3]],
    columns: &ImmutableKdTree<f32, 2>,
    i: usize,
    n: [f32; 3],
    up: [f32; 3],
) -> ([f32; 3], Wall) {
    let p = points[i];
    let height = |q: [f32; 3]| q[0] * up[0] + q[1] * up[1] + q[2] * up[2];
    let above = |sign: f32| -> usize {
        let c = [p[0] + sign * 0.7 * n[0], p[1] + sign * 0.7 * n[1]];
        columns
            .query(&c)
            .within::<SquaredEuclidean<f32>>(0.5 * 0.5)
            .unsorted()
            .execute()
            .into_iter()
            .filter(|r| height(points[r.item as usize]) > height(p) + 0.5)
            .count()
    };
    let (out, inn) = (above(1.0), above(-1.0));
    match out.cmp(&inn) {
        std::cmp::Ordering::Less => (n, Wall::Decided),
        std::cmp::Ordering::Greater => (n.map(|c| -c), Wall::Decided),
        std::cmp::Ordering::Equal => (n, Wall::Undecided),
    }
}

/// Mid-wall points see nothing off their plane: they take the sign of the decided wall normals
/// around them (same plane, so |cos| > 0.5), sweeping a few times in Morton order so signs
/// spread along a wall. Sequential, so deterministic.
fn propagate_wall_signs(
    points: &[[f32; 3]],
    tree: &PointTree,
    k: usize,
    rows: &mut [([f32; 3], f32, f32, Wall)],
    order: &[u32],
) {
    for _ in 0..4 {
        let mut changed = false;
        for &i in order {
            let i = i as usize;
            if rows[i].3 != Wall::Undecided {
                continue;
            }
            let n = rows[i].0;
            let mut vote = 0.0f32;
            for (j, _) in tree.nearest(&points[i], k + 1) {
                let (m, _, _, w) = rows[j as usize];
                if w == Wall::Decided {
                    let c = n[0] * m[0] + n[1] * m[1] + n[2] * m[2];
                    if c.abs() > 0.5 {
                        vote += c;
                    }
                }
            }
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
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let cands = [cross(m[0], m[1]), cross(m[0], m[2]), cross(m[1], m[2])];
    let best = cands
        .iter()
        .copied()
        .max_by(|x, y| norm2(*x).total_cmp(&norm2(*y)))
        .unwrap();
    let l = norm2(best).sqrt();
    (l > 0.0).then(|| best.map(|v| v / l))
}

fn norm2(v: [f64; 3]) -> f64 {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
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
