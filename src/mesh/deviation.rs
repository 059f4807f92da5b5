//! The geometric error of a LOD node: the distance between a simplified surface and the
//! surfaces it replaces, measured both ways (3D Tiles 1.1 §6.7).

use super::distance::TriangleGrid;
use super::Mesh;
use rayon::prelude::*;

/// How a LOD node's geometric error is measured (`[lod] error_metric`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorMetric {
    /// Largest distance.
    Max,
    /// 99th percentile of the distances.
    P99,
}

/// The distance between `node` and `children` both ways under `metric`: from every child
/// vertex to the node's triangles and from every node face centroid to the children's
/// triangles. Exact, but most points are searched only until a triangle within a floor is
/// found: the floor is a distance some points attain (from a sample), so it cannot change
/// the largest distance, and it is lowered until enough points lie above it for the 99th
/// percentile.
pub fn deviation(node: &Mesh, children: &Mesh, metric: ErrorMetric) -> f64 {
    if node.faces.is_empty() || children.faces.is_empty() {
        return 0.0;
    }
    let gn = TriangleGrid::new(node);
    let gc = TriangleGrid::new(children);
    let nv = children.vertices.len();
    let n = nv + node.faces.len();
    // Each run of queries keeps the triangle that answered its last query on either grid
    // (consecutive vertices are mostly neighbours): tried first, it ends a quarter of a
    // leaf's vertex queries at once and gives the others a near bound to start from.
    let query = |i: usize, floor: f64, hint: &mut [u32; 2]| -> Option<f64> {
        if i < nv {
            return gn.distance_above_from(children.vertices[i], floor, &mut hint[0]);
        }
        let f = node.faces[i - nv];
        let c: [f64; 3] = std::array::from_fn(|a| {
            f.iter().map(|&v| node.vertices[v as usize][a]).sum::<f64>() / 3.0
        });
        gc.distance_above_from(c, floor, &mut hint[1])
    };
    let above = |floor: f64| -> Vec<f64> {
        (0..n)
            .into_par_iter()
            .with_min_len(1024)
            .map_init(|| [0; 2], |hint, i| query(i, floor, hint))
            .flatten()
            .collect()
    };
    const STEP: usize = 64;
    let mut sample: Vec<f64> = (0..n.div_ceil(STEP))
        .into_par_iter()
        .map_init(
            || [0; 2],
            |hint, s| query(s * STEP, -1.0, hint).expect("no floor"),
        )
        .collect();
    sample.sort_by(f64::total_cmp);
    let quantile = |q: f64| sample[((sample.len() - 1) as f64 * q) as usize];
    match metric {
        ErrorMetric::Max => {
            let floor = quantile(1.0);
            above(floor).into_iter().fold(floor, f64::max)
        }
        ErrorMetric::P99 => {
            // The k-th smallest of all n distances lies above the floor when at most k of
            // them are at or below it.
            let k = (n - 1) * 99 / 100;
            for floor in [quantile(0.97), quantile(0.9), -1.0] {
                let mut d = above(floor);
                let below = n - d.len();
                if below <= k {
                    let (_, v, _) = d.select_nth_unstable_by(k - below, f64::total_cmp);
                    return *v;
                }
            }
            unreachable!("a negative floor keeps every distance")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The early-stopping deviation equals the plain one (every distance searched to the end)
    /// under both metrics.
    #[test]
    fn deviation_is_exact() {
        let wavy = |n: u32, amp: f64| {
            let mut m = Mesh::default();
            for j in 0..n {
                for i in 0..n {
                    let (x, y) = (
                        f64::from(i) / f64::from(n - 1),
                        f64::from(j) / f64::from(n - 1),
                    );
                    let z = amp * ((7.0 * x).sin() * (5.0 * y).cos() + 0.3 * (31.0 * x * y).sin());
                    m.vertices.push([100.0 * x, 100.0 * y, z]);
                }
            }
            for j in 0..n - 1 {
                for i in 0..n - 1 {
                    let v = j * n + i;
                    m.faces.push([v, v + 1, v + n]);
                    m.faces.push([v + 1, v + n + 1, v + n]);
                }
            }
            m
        };
        let fine = wavy(120, 3.0);
        let coarse = wavy(17, 2.5);
        let gn = TriangleGrid::new(&coarse);
        let gc = TriangleGrid::new(&fine);
        let mut d: Vec<f64> = fine.vertices.iter().map(|&v| gn.distance(v)).collect();
        d.extend(coarse.faces.iter().map(|f| {
            let c: [f64; 3] = std::array::from_fn(|a| {
                f.iter()
                    .map(|&v| coarse.vertices[v as usize][a])
                    .sum::<f64>()
                    / 3.0
            });
            gc.distance(c)
        }));
        d.sort_by(f64::total_cmp);
        let max = *d.last().unwrap();
        let p99 = d[(d.len() - 1) * 99 / 100];
        assert!(p99 > 0.01 && max > p99, "{p99} {max}");
        assert_eq!(deviation(&coarse, &fine, ErrorMetric::Max), max);
        assert_eq!(deviation(&coarse, &fine, ErrorMetric::P99), p99);
    }
}
