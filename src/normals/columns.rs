//! k-nearest-neighbour queries on a grid of vertical columns, for aerial point clouds.
//!
//! Aerial LiDAR is close to a height field: a uniform grid over x, y holds about the same
//! number of points per cell, and a query's neighbours sit in its own cell and the ring
//! around it. Each column keeps its points sorted by height, so a query walks up and down
//! from its own height and stops once the height difference alone exceeds its k-th
//! distance (walls and trees, many points in one column, cost little more than ground).
//! Against the k-d tree it answers the normals' queries several times faster (measured in
//! `bench_scale`), with the same neighbours: ties in distance go to the smaller index, so
//! the answer does not depend on the visiting order.

/// Points bucketed into vertical columns of a square grid over their horizontal extent.
pub struct ColumnGrid {
    lo: [f32; 2],
    cell: f32,
    nx: usize,
    ny: usize,
    /// Entries of column `c` are `start[c]..start[c + 1]`, sorted by (height, index).
    start: Vec<u32>,
    pos: Vec<[f32; 3]>,
    index: Vec<u32>,
}

/// Mean points per column the grid aims at: about half of a normals query's neighbours,
/// so a query usually ends after its own cell and the ring of eight around it.
const PER_CELL: f32 = 8.0;

impl ColumnGrid {
    /// Buckets `points` (finite) into columns holding about [`PER_CELL`] points each on
    /// average over their horizontal bounding box.
    pub fn new(points: &[[f32; 3]]) -> ColumnGrid {
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        for p in points {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if points.is_empty() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let (w, h) = ((hi[0] - lo[0]).max(1e-6), (hi[1] - lo[1]).max(1e-6));
        let n = points.len().max(1) as f32;
        // At most about n / PER_CELL columns, at least one; never thinner than the data's span
        // divided by 4096 per axis (a cloud along a line would otherwise get zero-width cells).
        let cell = (w * h * PER_CELL / n)
            .sqrt()
            .max(w.max(h) / 4096.0)
            .max(1e-6);
        let nx = ((w / cell) as usize + 1).min(4097);
        let ny = ((h / cell) as usize + 1).min(4097);
        let mut grid = ColumnGrid {
            lo,
            cell,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            pos: Vec::with_capacity(points.len()),
            index: Vec::with_capacity(points.len()),
        };
        let column: Vec<u32> = points.iter().map(|p| grid.column_of(p) as u32).collect();
        for &c in &column {
            grid.start[c as usize + 1] += 1;
        }
        for c in 0..nx * ny {
            grid.start[c + 1] += grid.start[c];
        }
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| {
            let (pa, pb) = (points[a as usize], points[b as usize]);
            column[a as usize]
                .cmp(&column[b as usize])
                .then(pa[2].total_cmp(&pb[2]))
                .then(a.cmp(&b))
        });
        for i in order {
            grid.pos.push(points[i as usize]);
            grid.index.push(i);
        }
        grid
    }

    fn cell_xy(&self, p: &[f32; 3]) -> (usize, usize) {
        let f = |v: f32, lo: f32, n: usize| (((v - lo) / self.cell).max(0.0) as usize).min(n - 1);
        (f(p[0], self.lo[0], self.nx), f(p[1], self.lo[1], self.ny))
    }

    fn column_of(&self, p: &[f32; 3]) -> usize {
        let (x, y) = self.cell_xy(p);
        y * self.nx + x
    }

    /// Indices and squared distances of the `k` nearest points to `q`, nearest first (equal
    /// distances: smaller index first) — the same answer as an exhaustive search.
    ///
    /// Rings of columns around q's own are gathered until the k-th nearest candidate is
    /// closer than every column not yet gathered; once k candidates are known, only points
    /// closer than the k-th of them are gathered.
    pub fn nearest(&self, q: &[f32; 3], k: usize) -> Vec<(u32, f32)> {
        let k = k.min(self.pos.len());
        // Candidates as `key(index, d²)`: one integer compare orders them by distance, then
        // index (half the time of comparing the pairs).
        let mut found: Vec<u64> = Vec::with_capacity(4 * k + 16);
        if k == 0 {
            return Vec::new();
        }
        let (cx, cy) = self.cell_xy(q);
        // Squared distance of the k-th candidate so far (∞ until there are k).
        let mut bound = f32::INFINITY;
        for ring in 0usize.. {
            let (x0, x1) = (cx.saturating_sub(ring), (cx + ring).min(self.nx - 1));
            let (y0, y1) = (cy.saturating_sub(ring), (cy + ring).min(self.ny - 1));
            if ring == 0 {
                self.gather(cx, cy, q, bound, &mut found);
            } else {
                // The ring's rows above and below q's cell, then its columns left and right.
                for x in x0..=x1 {
                    if cy >= ring {
                        self.gather(x, cy - ring, q, bound, &mut found);
                    }
                    if cy + ring < self.ny {
                        self.gather(x, cy + ring, q, bound, &mut found);
                    }
                }
                for y in cy.saturating_sub(ring - 1)..=(cy + ring - 1).min(self.ny - 1) {
                    if cx >= ring {
                        self.gather(cx - ring, y, q, bound, &mut found);
                    }
                    if cx + ring < self.nx {
                        self.gather(cx + ring, y, q, bound, &mut found);
                    }
                }
            }
            if found.len() >= k {
                if found.len() > k {
                    found.select_nth_unstable(k - 1);
                    found.truncate(k);
                }
                bound = found.iter().map(|&c| distance2(c)).fold(0.0, f32::max);
            }
            // Ungathered points lie outside the square of columns gathered so far: at least
            // `margin` from q horizontally (none beyond the grid's sides).
            let side = |lo_cell: usize, hi_cell: usize, v: f32, lo: f32, n: usize| {
                let below = if lo_cell == 0 {
                    f32::INFINITY
                } else {
                    v - (lo + lo_cell as f32 * self.cell)
                };
                let above = if hi_cell == n - 1 {
                    f32::INFINITY
                } else {
                    lo + (hi_cell + 1) as f32 * self.cell - v
                };
                below.min(above)
            };
            let margin = side(x0, x1, q[0], self.lo[0], self.nx)
                .min(side(y0, y1, q[1], self.lo[1], self.ny));
            if margin == f32::INFINITY || bound < margin * margin {
                break;
            }
        }
        found.sort_unstable();
        found
            .into_iter()
            .map(|c| (c as u32, distance2(c)))
            .collect()
    }

    /// How many points lie within horizontal distance `r` of `c` and higher than `z`.
    pub fn count_above(&self, c: [f32; 2], r: f32, z: f32) -> usize {
        if self.pos.is_empty() {
            return 0;
        }
        let span = |v: f32, lo: f32, n: usize| {
            let a = ((v - r - lo) / self.cell).floor().max(0.0) as usize;
            let b = (((v + r - lo) / self.cell).floor().max(0.0) as usize).min(n - 1);
            (a.min(n - 1), b)
        };
        let ((x0, x1), (y0, y1)) = (
            span(c[0], self.lo[0], self.nx),
            span(c[1], self.lo[1], self.ny),
        );
        let mut count = 0;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let col = y * self.nx + x;
                let cells = &self.pos[self.start[col] as usize..self.start[col + 1] as usize];
                let higher = &cells[cells.partition_point(|p| p[2] <= z)..];
                count += higher
                    .iter()
                    .filter(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) <= r * r)
                    .count();
            }
        }
        count
    }

    /// Adds column (x, y)'s points within squared distance `bound` of q to `found`: up and
    /// down from q's height, stopping where the height difference alone exceeds it.
    fn gather(&self, x: usize, y: usize, q: &[f32; 3], bound: f32, found: &mut Vec<u64>) {
        let c = y * self.nx + x;
        let (s, e) = (self.start[c] as usize, self.start[c + 1] as usize);
        if s == e {
            return;
        }
        // The column's horizontal distance from q bounds every point in it.
        let dx = (self.lo[0] + x as f32 * self.cell - q[0])
            .max(q[0] - (self.lo[0] + (x + 1) as f32 * self.cell))
            .max(0.0);
        let dy = (self.lo[1] + y as f32 * self.cell - q[1])
            .max(q[1] - (self.lo[1] + (y + 1) as f32 * self.cell))
            .max(0.0);
        if dx * dx + dy * dy > bound {
            return;
        }
        let col = &self.pos[s..e];
        let ids = &self.index[s..e];
        let d2 = |p: &[f32; 3]| {
            let d: [f32; 3] = std::array::from_fn(|a| p[a] - q[a]);
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        };
        if bound == f32::INFINITY {
            found.extend(col.iter().zip(ids).map(|(p, &i)| key(i, d2(p))));
            return;
        }
        let mid = col.partition_point(|p| p[2] < q[2]);
        for (p, &i) in col[mid..].iter().zip(&ids[mid..]) {
            if (p[2] - q[2]).powi(2) > bound {
                break;
            }
            let d = d2(p);
            if d <= bound {
                found.push(key(i, d));
            }
        }
        for (p, &i) in col[..mid].iter().zip(&ids[..mid]).rev() {
            if (p[2] - q[2]).powi(2) > bound {
                break;
            }
            let d = d2(p);
            if d <= bound {
                found.push(key(i, d));
            }
        }
    }
}

/// A candidate's sort key: its squared distance's bits above its index. Squared distances are
/// finite and ≥ +0, whose bit patterns order as the values do.
fn key(index: u32, d2: f32) -> u64 {
    u64::from(d2.to_bits()) << 32 | u64::from(index)
}

/// The squared distance of a [`key`].
fn distance2(key: u64) -> f32 {
    f32::from_bits((key >> 32) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exhaustive(points: &[[f32; 3]], q: &[f32; 3], k: usize) -> Vec<(u32, f32)> {
        let mut all: Vec<(u32, f32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let d: [f32; 3] = std::array::from_fn(|a| p[a] - q[a]);
                (i as u32, d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            })
            .collect();
        all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        all.truncate(k);
        all
    }

    /// Ground, a wall (one dense column), a tree-like cluster, exact duplicates, a lone far
    /// point and queries off the data: every answer equals the exhaustive search's.
    #[test]
    fn answers_equal_exhaustive_search() {
        let mut rng = crate::test_rng::Lcg(99);
        let mut u = || rng.uniform() as f32;
        let mut pts = Vec::new();
        for _ in 0..3000 {
            pts.push([u() * 60.0, u() * 40.0, 0.1 * u()]);
        }
        for _ in 0..600 {
            pts.push([30.0 + 0.05 * u(), u() * 40.0, u() * 15.0]);
        }
        for _ in 0..400 {
            pts.push([10.0 + 3.0 * u(), 10.0 + 3.0 * u(), 5.0 + 4.0 * u()]);
        }
        for _ in 0..20 {
            pts.push([5.0, 5.0, 0.05]);
        }
        pts.push([500.0, -300.0, 80.0]);
        let grid = ColumnGrid::new(&pts);
        let mut queries: Vec<[f32; 3]> = pts.iter().step_by(7).copied().collect();
        queries.extend([[5.0, 5.0, 0.05], [-50.0, 20.0, 3.0], [700.0, 700.0, -10.0]]);
        for q in &queries {
            for k in [1, 17, 81] {
                assert_eq!(grid.nearest(q, k), exhaustive(&pts, q, k), "{q:?} k={k}");
            }
        }
        assert_eq!(grid.nearest(&[0.0; 3], 10_000).len(), pts.len());
    }

    #[test]
    fn count_above_equals_exhaustive_count() {
        let mut rng = crate::test_rng::Lcg(5);
        let mut u = || rng.uniform() as f32;
        let pts: Vec<[f32; 3]> = (0..4000)
            .map(|_| [u() * 50.0, u() * 30.0, u() * 20.0])
            .collect();
        let grid = ColumnGrid::new(&pts);
        for (c, r, z) in [
            ([10.0, 10.0], 0.5, 5.0),
            ([0.0, 0.0], 3.0, 1.0),
            ([49.9, 29.9], 2.0, 19.0),
            ([-5.0, 10.0], 6.0, 0.0),
            ([80.0, 10.0], 1.0, 0.0),
        ] {
            let want = pts
                .iter()
                .filter(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) <= r * r && p[2] > z)
                .count();
            assert_eq!(grid.count_above(c, r, z), want, "{c:?} {r} {z}");
        }
    }

    #[test]
    fn empty_single_and_collinear_clouds() {
        assert!(ColumnGrid::new(&[]).nearest(&[0.0; 3], 5).is_empty());
        let one = [[1.0f32, 2.0, 3.0]];
        assert_eq!(ColumnGrid::new(&one).nearest(&[0.0; 3], 5), vec![(0, 14.0)]);
        let line: Vec<[f32; 3]> = (0..500).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        let grid = ColumnGrid::new(&line);
        for q in line.iter().step_by(13) {
            assert_eq!(grid.nearest(q, 9), exhaustive(&line, q, 9));
        }
    }
}
