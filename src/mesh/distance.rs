//! Exact unsigned point-to-mesh distance through a uniform grid of triangles.

use super::Mesh;
use glam::DVec3;

/// Triangles binned into a regular grid by their bounding boxes.
pub struct TriangleGrid<'a> {
    mesh: &'a Mesh,
    origin: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    start: Vec<u32>,
    ids: Vec<u32>,
}

impl<'a> TriangleGrid<'a> {
    /// Bins `mesh` (cells about twice the mean edge length).
    pub fn new(mesh: &'a Mesh) -> TriangleGrid<'a> {
        let (lo, hi) = mesh.bounds();
        let mut edge = 0.0;
        for f in &mesh.faces {
            edge += DVec3::from(mesh.vertices[f[0] as usize])
                .distance(mesh.vertices[f[1] as usize].into());
        }
        let n = mesh.faces.len().max(1) as f64;
        let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max).max(1e-9);
        let cell = (2.0 * edge / n).max(ext / 512.0).max(1e-9);
        let dims: [usize; 3] =
            std::array::from_fn(|a| (((hi[a] - lo[a]) / cell) as usize + 1).max(1));
        let cell_of = |p: [f64; 3]| -> [usize; 3] {
            std::array::from_fn(|a| (((p[a] - lo[a]) / cell) as usize).min(dims[a] - 1))
        };
        let total = dims[0] * dims[1] * dims[2];
        let mut count = vec![0u32; total + 1];
        let bounds = |f: &[u32; 3]| {
            let p = f.map(|i| mesh.vertices[i as usize]);
            let a: [f64; 3] = std::array::from_fn(|k| p[0][k].min(p[1][k]).min(p[2][k]));
            let b: [f64; 3] = std::array::from_fn(|k| p[0][k].max(p[1][k]).max(p[2][k]));
            (a, b)
        };
        let ranges = || {
            mesh.faces.iter().map(|f| {
                let (a, b) = bounds(f);
                (cell_of(a), cell_of(b))
            })
        };
        let idx = |c: [usize; 3]| c[0] + dims[0] * (c[1] + dims[1] * c[2]);
        for (a, b) in ranges() {
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        count[idx([x, y, z]) + 1] += 1;
                    }
                }
            }
        }
        for i in 0..total {
            count[i + 1] += count[i];
        }
        // `count[c]` is where cell c starts; filling moves it to where c ends, which is where
        // c + 1 starts: shifted by one, it is the start again (no second array of cells).
        let mut ids = vec![0u32; count[total] as usize];
        for (t, (a, b)) in ranges().enumerate() {
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        let c = idx([x, y, z]);
                        ids[count[c] as usize] = t as u32;
                        count[c] += 1;
                    }
                }
            }
        }
        count.copy_within(0..total, 1);
        count[0] = 0;
        TriangleGrid {
            mesh,
            origin: lo,
            cell,
            dims,
            start: count,
            ids,
        }
    }

    /// Distance from `p` to the nearest triangle (infinite for an empty mesh).
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        self.distance_above(p, -1.0).unwrap_or(f64::INFINITY)
    }

    /// The exact distance from `p` to the nearest triangle if it is above `floor`, `None` if
    /// some triangle is within `floor`. The search stops at the first such triangle, which
    /// makes the largest distance over many points cheap (early-break Hausdorff: Taha and
    /// Hanbury 2015): only points farther than the floor are searched to the end.
    pub fn distance_above(&self, p: [f64; 3], floor: f64) -> Option<f64> {
        self.distance_above_from(p, floor, &mut 0)
    }

    /// [`TriangleGrid::distance_above`] that tries triangle `hint` first and leaves in it the
    /// triangle that decided the answer (the nearest, or the one within `floor`). Queries in
    /// surface order often end at the previous query's triangle; the answer is the same.
    pub fn distance_above_from(&self, p: [f64; 3], floor: f64, hint: &mut u32) -> Option<f64> {
        if self.mesh.faces.is_empty() {
            return Some(f64::INFINITY);
        }
        let corners = |t: u32| self.mesh.faces[t as usize].map(|k| self.mesh.vertices[k as usize]);
        if *hint as usize >= self.mesh.faces.len() {
            *hint = 0;
        }
        let mut best = point_triangle(p, corners(*hint));
        if best <= floor {
            return None;
        }
        // Distance from p to the grid box: cells are at least this far.
        let outside = (0..3)
            .map(|a| {
                let hi = self.origin[a] + self.dims[a] as f64 * self.cell;
                (self.origin[a] - p[a]).max(p[a] - hi).max(0.0).powi(2)
            })
            .sum::<f64>()
            .sqrt();
        let c: [i64; 3] = std::array::from_fn(|a| {
            (((p[a] - self.origin[a]) / self.cell).floor() as i64).clamp(0, self.dims[a] as i64 - 1)
        });
        let max_r = *self.dims.iter().max().unwrap() as i64;
        let span = |a: usize, r: i64| (c[a] - r).max(0)..=(c[a] + r).min(self.dims[a] as i64 - 1);
        for r in 0..=max_r {
            // The cells on the shell of the cube c ± r, clamped to the grid: all of a row
            // where y or z is on the shell, else only its two ends.
            for z in span(2, r) {
                for y in span(1, r) {
                    let inner = (y - c[1]).abs() < r && (z - c[2]).abs() < r;
                    let (x0, x1, step) = if inner {
                        (c[0] - r, c[0] + r, 2 * r as usize)
                    } else {
                        (*span(0, r).start(), *span(0, r).end(), 1)
                    };
                    for x in (x0..=x1).step_by(step) {
                        if x < 0 || x >= self.dims[0] as i64 {
                            continue;
                        }
                        // Skip a cell wholly farther than the best triangle so far.
                        let gap = [x, y, z]
                            .iter()
                            .enumerate()
                            .map(|(a, &v)| {
                                let lo = self.origin[a] + v as f64 * self.cell;
                                (lo - p[a]).max(p[a] - lo - self.cell).max(0.0).powi(2)
                            })
                            .sum::<f64>();
                        if gap >= best * best {
                            continue;
                        }
                        let i =
                            x as usize + self.dims[0] * (y as usize + self.dims[1] * z as usize);
                        for &t in &self.ids[self.start[i] as usize..self.start[i + 1] as usize] {
                            // A triangle is at least as far as its box (with a margin for
                            // rounding, so that no triangle nearer than `best` is skipped).
                            let tri = corners(t);
                            let gap: f64 = (0..3)
                                .map(|a| {
                                    let lo = tri[0][a].min(tri[1][a]).min(tri[2][a]);
                                    let hi = tri[0][a].max(tri[1][a]).max(tri[2][a]);
                                    (lo - p[a]).max(p[a] - hi).max(0.0).powi(2)
                                })
                                .sum();
                            if gap > best * best * (1.0 + 1e-9) {
                                continue;
                            }
                            let d = point_triangle(p, tri);
                            if d < best {
                                (best, *hint) = (d, t);
                                if best <= floor {
                                    return None;
                                }
                            }
                        }
                    }
                }
            }
            // Every cell not yet searched lies outside the box of cells c ± r, at least as far
            // from p as that box's nearest face (p's own offset in its cell counts).
            let margin = (0..3)
                .map(|a| {
                    let lo = self.origin[a] + (c[a] - r) as f64 * self.cell;
                    let hi = self.origin[a] + (c[a] + r + 1) as f64 * self.cell;
                    let (near_lo, near_hi) = (c[a] - r <= 0, c[a] + r + 1 >= self.dims[a] as i64);
                    // Sides at the grid's edge have no cells beyond them.
                    let dl = if near_lo { f64::INFINITY } else { p[a] - lo };
                    let dh = if near_hi { f64::INFINITY } else { hi - p[a] };
                    dl.min(dh)
                })
                .fold(f64::INFINITY, f64::min);
            // Any unsearched cell is at least `margin` away along one axis and at least
            // `outside` away (the grid box): the larger of the two bounds them all.
            if best <= margin.max(outside) {
                break;
            }
        }
        Some(best)
    }
}

/// Exact distance from `p` to triangle `t` (closest-point regions, Ericson 2004, §5.1.5).
pub fn point_triangle(p: [f64; 3], t: [[f64; 3]; 3]) -> f64 {
    let p = DVec3::from(p);
    let [a, b, c] = t.map(DVec3::from);
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return p.distance(a);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return p.distance(b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return p.distance(a + v * ab);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return p.distance(c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return p.distance(a + w * ac);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return p.distance(b + w * (c - b));
    }
    let denom = va + vb + vc;
    if denom.abs() < f64::MIN_POSITIVE {
        // Degenerate (zero-area) triangle: nearest of its edges.
        return [p.distance(a), p.distance(b), p.distance(c)]
            .into_iter()
            .fold(f64::INFINITY, f64::min);
    }
    let v = vb / denom;
    let w = vc / denom;
    p.distance(a + ab * v + ac * w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_regions() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert!((point_triangle([0.2, 0.2, 0.5], t) - 0.5).abs() < 1e-12);
        assert!((point_triangle([-1.0, -1.0, 0.0], t) - 2f64.sqrt()).abs() < 1e-12);
        assert!((point_triangle([1.0, 1.0, 0.0], t) - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((point_triangle([0.5, -2.0, 0.0], t) - 2.0).abs() < 1e-12);
    }

    /// An `n`×`n` grid of vertices `spacing` apart, heights `z(i, j)`, two triangles a cell.
    fn height_field(n: u32, spacing: [f64; 2], mut z: impl FnMut(u32, u32) -> f64) -> Mesh {
        let mut m = Mesh::default();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (f64::from(i) * spacing[0], f64::from(j) * spacing[1]);
                m.vertices.push([x, y, z(i, j)]);
            }
        }
        for i in 0..n - 1 {
            for j in 0..n - 1 {
                let v = i * n + j;
                m.faces.push([v, v + n, v + 1]);
                m.faces.push([v + 1, v + n, v + n + 1]);
            }
        }
        m
    }

    #[test]
    fn grid_matches_brute_force() {
        let m = height_field(20, [1.0, 1.0], |i, j| ((i * j) % 7) as f64 * 0.3);
        let g = TriangleGrid::new(&m);
        for q in [
            [3.3, 4.7, 2.0],
            [-5.0, 10.0, 1.0],
            [25.0, 25.0, -3.0],
            [10.1, 10.2, 0.4],
        ] {
            let brute = m
                .faces
                .iter()
                .map(|f| point_triangle(q, f.map(|k| m.vertices[k as usize])))
                .fold(f64::INFINITY, f64::min);
            assert!((g.distance(q) - brute).abs() < 1e-12, "{q:?}");
            assert_eq!(
                g.distance_above(q, brute - 1e-9),
                Some(g.distance(q)),
                "{q:?}"
            );
            assert_eq!(g.distance_above(q, brute), None, "{q:?}");
        }
    }

    /// Whatever triangle the search starts from, it finds the exact nearest distance (the
    /// boxes and cells it skips hold nothing nearer) and leaves the nearest triangle in the
    /// hint; with a floor it answers as without a hint.
    #[test]
    fn hinted_search_is_exact() {
        let mut rng = crate::test_rng::Lcg(7);
        let m = height_field(30, [0.7, 0.5], |i, j| {
            2.0 * rng.uniform() + if (i / 5 + j / 7) % 2 == 0 { 6.0 } else { 0.0 }
        });
        let g = TriangleGrid::new(&m);
        let tri = |t: u32| m.faces[t as usize].map(|k| m.vertices[k as usize]);
        let mut hint = 0;
        for n in 0..400 {
            let q = [
                25.0 * rng.uniform() - 2.0,
                18.0 * rng.uniform() - 2.0,
                12.0 * rng.uniform() - 2.0,
            ];
            let brute = (0..m.faces.len() as u32)
                .map(|t| point_triangle(q, tri(t)))
                .fold(f64::INFINITY, f64::min);
            if n % 3 == 0 {
                hint = [0, 1000, u32::MAX][n % 9 / 3];
            }
            assert_eq!(g.distance_above_from(q, -1.0, &mut hint), Some(brute));
            assert_eq!(point_triangle(q, tri(hint)), brute, "hint is the nearest");
            let floor = brute * 1.001;
            assert_eq!(g.distance_above_from(q, floor, &mut hint), None);
            assert_eq!(
                g.distance_above_from(q, brute * 0.999, &mut hint),
                Some(brute)
            );
        }
    }
}
