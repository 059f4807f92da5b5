//! Where the data is: the surface ends where no stored point lies near it.
//!
//! Screened Poisson closes the surface everywhere in its box, so beyond the data's footprint
//! (a region or tile only partly covered, water that returned nothing, a wide occlusion gap)
//! it extrapolates sheets metres from any point. A face is kept only where some stored point —
//! of any class: the ground under a crown is covered by the crown's returns — lies within
//! `reach` of its centroid *horizontally*: a wall between a roof's edge and the ground below is
//! covered by both, however tall it is, while a gap in the data wider than twice the reach
//! loses its middle. `citytile build` (the published leaves) and `citytile compare` (every
//! algorithm's tiles) crop alike, so both stop the surface at the same place.

use crate::config::Region;
use crate::mesh::Mesh;
use crate::Result;

/// `[mesh] max_gap`'s default, in finest cells: gaps up to this wide are spanned.
pub const DEFAULT_GAP_CELLS: f64 = 8.0;

/// The stored points seen from above, for horizontal distance queries: bucketed in a grid of
/// square cells (counting sort), so that a query near data is answered by the first point of
/// its own cell, and one over a gap looks at the cells within its reach only.
pub struct Footprint {
    /// The lowest corner of the points' bounding box.
    origin: [f64; 2],
    /// Side of a cell (m).
    cell: f64,
    /// Cells along x and y.
    size: [usize; 2],
    /// Per cell (row-major), where its points start in `points`; one more at the end.
    start: Vec<u32>,
    /// The points relative to `origin`, by cell.
    points: Vec<[f64; 2]>,
}

/// Side (m) of a footprint cell, unless the points spread so far that the grid would pass
/// [`MAX_CELLS`] cells a side.
const CELL: f64 = 1.0;

/// Most cells along a side of a footprint's grid.
const MAX_CELLS: f64 = 2048.0;

impl Footprint {
    /// The footprint of `points` (world coordinates; heights are ignored).
    pub fn new(points: impl IntoIterator<Item = [f64; 2]>) -> Footprint {
        let points: Vec<[f64; 2]> = points.into_iter().collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &points {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        if points.is_empty() {
            return Footprint {
                origin: [0.0; 2],
                cell: CELL,
                size: [0, 0],
                start: vec![0],
                points,
            };
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let cell = CELL.max(extent / MAX_CELLS);
        let size = [0, 1].map(|a| ((hi[a] - lo[a]) / cell).floor() as usize + 1);
        let rel: Vec<[f64; 2]> = points
            .iter()
            .map(|p| [p[0] - lo[0], p[1] - lo[1]])
            .collect();
        let index = |q: &[f64; 2]| {
            let [i, j] = [0, 1].map(|a| ((q[a] / cell).floor() as usize).min(size[a] - 1));
            j * size[0] + i
        };
        let mut start = vec![0u32; size[0] * size[1] + 1];
        for q in &rel {
            start[index(q) + 1] += 1;
        }
        for k in 1..start.len() {
            start[k] += start[k - 1];
        }
        let mut next = start.clone();
        let mut sorted = vec![[0.0; 2]; rel.len()];
        for q in &rel {
            let k = index(q);
            sorted[next[k] as usize] = *q;
            next[k] += 1;
        }
        Footprint {
            origin: lo,
            cell,
            size,
            start,
            points: sorted,
        }
    }

    /// Whether a point lies within `reach` of `p` horizontally.
    pub fn covers(&self, p: [f64; 2], reach: f64) -> bool {
        if self.points.is_empty() || reach.is_nan() || reach < 0.0 {
            return false;
        }
        let q = [p[0] - self.origin[0], p[1] - self.origin[1]];
        let c = [0, 1].map(|a| (q[a] / self.cell).floor());
        let rings = (reach / self.cell).ceil() + 1.0;
        let r2 = reach * reach;
        let near = |i: i64, j: i64| -> bool {
            if i < 0 || j < 0 || i >= self.size[0] as i64 || j >= self.size[1] as i64 {
                return false;
            }
            let k = j as usize * self.size[0] + i as usize;
            self.points[self.start[k] as usize..self.start[k + 1] as usize]
                .iter()
                .any(|s| (s[0] - q[0]).powi(2) + (s[1] - q[1]).powi(2) <= r2)
        };
        // The query's own cell first, then rings of cells around it out to the reach; cells
        // beyond the grid hold nothing.
        let far = |a: usize, k: f64| c[a] + k < 0.0 || c[a] - k >= self.size[a] as f64;
        let rings = rings.min(2.0 * MAX_CELLS) as i64;
        let (ci, cj) = (c[0] as i64, c[1] as i64);
        for k in 0..=rings {
            if far(0, k as f64) || far(1, k as f64) {
                continue;
            }
            for dj in -k..=k {
                let edge = dj == -k || dj == k;
                let step = if edge { 1 } else { (2 * k).max(1) as usize };
                for di in (-k..=k).step_by(step) {
                    if near(ci + di, cj + dj) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Removes the faces of `mesh` whose centroid has no point of `footprint` within `reach`
/// horizontally (and the vertices left unused); returns how many faces went.
pub fn crop_to_footprint(mesh: &mut Mesh, footprint: &Footprint, reach: f64) -> usize {
    use rayon::prelude::*;
    let keep: Vec<bool> = mesh
        .faces
        .par_iter()
        .map(|f| {
            let c = f.iter().fold([0.0; 2], |a, &v| {
                let p = mesh.vertices[v as usize];
                [a[0] + p[0] / 3.0, a[1] + p[1] / 3.0]
            });
            footprint.covers(c, reach)
        })
        .collect();
    let removed = keep.iter().filter(|k| !**k).count();
    if removed > 0 {
        mesh.retain_faces(|i, _| keep[i]);
    }
    removed
}

/// The horizontal reach of the crop: half of `[mesh] max_gap` (default [`DEFAULT_GAP_CELLS`]
/// finest cells of `cell` metres), at most the tiling skirt (a tile's chunk holds no point
/// farther out, so a longer reach would judge border faces without their neighbours' points).
/// `None` when `max_gap` is infinite: no crop.
pub fn reach(max_gap: Option<f64>, cell: f64, skirt: f64) -> Option<f64> {
    let gap = max_gap.unwrap_or(DEFAULT_GAP_CELLS * cell);
    gap.is_finite().then(|| (gap / 2.0).min(skirt))
}

/// `[mesh] max_gap`, checked: a width ≥ 0 in metres, or `inf`; errors point at the key.
pub fn max_gap(region: &Region) -> Result<Option<f64>> {
    let Some(g) = &region.file.mesh.max_gap else {
        return Ok(None);
    };
    let v = *g.get_ref();
    if v.is_nan() || v < 0.0 {
        return Err(region.error_at(
            g,
            format!(
                "[mesh] max_gap must be a width ≥ 0 in metres (the widest gap in the data the \
                 surface spans; `inf` keeps it everywhere; default {DEFAULT_GAP_CELLS} cells)"
            ),
        ));
    }
    Ok(Some(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat square grid of two-triangle cells, `n` × `n` cells of side 1 m from (0, 0).
    fn sheet(n: usize) -> Mesh {
        let mut m = Mesh::default();
        for j in 0..=n {
            for i in 0..=n {
                m.vertices.push([i as f64, j as f64, 0.0]);
            }
        }
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        m
    }

    #[test]
    fn the_sheet_ends_a_reach_beyond_the_data() {
        // Points cover x < 4 of a 10 m sheet, at any height (a roof 6 m up counts).
        let pts: Vec<[f64; 2]> = (0..40)
            .flat_map(|j| (0..16).map(move |i| [i as f64 * 0.25, j as f64 * 0.25]))
            .collect();
        let fp = Footprint::new(pts);
        let mut m = sheet(10);
        let before = m.faces.len();
        let removed = crop_to_footprint(&mut m, &fp, 1.0);
        assert_eq!(removed + m.faces.len(), before);
        // The last point is at x = 3.75: a centroid at x ≤ 4.75 stays, beyond goes.
        for f in &m.faces {
            let cx: f64 = f.iter().map(|&v| m.vertices[v as usize][0]).sum::<f64>() / 3.0;
            assert!(cx <= 4.75, "face at x = {cx} is beyond the reach");
        }
        // The cells with x < 5 keep both triangles (centroids up to x = 4.67), those beyond
        // (from 5.33) none: 5 columns × 10 rows × 2.
        assert_eq!(m.faces.len(), 100);
        // Unused vertices went too.
        let used: std::collections::HashSet<u32> = m.faces.iter().flatten().copied().collect();
        assert_eq!(used.len(), m.vertices.len());
    }

    #[test]
    fn a_wall_between_a_roof_and_the_ground_is_covered_however_tall() {
        // A vertical 20 m wall at x = 0 with no point on it; roof points end at x = −0.1, ground
        // points start at x = 0.2.
        let mut pts = vec![];
        for j in 0..20 {
            pts.push([-0.1, j as f64]);
            pts.push([0.2, j as f64]);
        }
        let fp = Footprint::new(pts);
        let mut wall = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [0.0, 19.0, 0.0], [0.0, 0.0, 20.0]],
            faces: vec![[0, 1, 2]],
            ..Default::default()
        };
        assert_eq!(crop_to_footprint(&mut wall, &fp, 0.5), 0);
        // A gap twice the reach wide loses its middle.
        let mut m = sheet(10);
        let gap = Footprint::new([[0.0, 5.0], [10.0, 5.0]]);
        crop_to_footprint(&mut m, &gap, 3.0);
        assert!(m.faces.iter().all(|f| {
            let cx: f64 = f.iter().map(|&v| m.vertices[v as usize][0]).sum::<f64>() / 3.0;
            !(3.2..=6.8).contains(&cx)
        }));
        // No points: nothing is covered.
        let mut m = sheet(2);
        assert_eq!(crop_to_footprint(&mut m, &Footprint::new([]), 5.0), 8);
        assert!(m.faces.is_empty());
    }

    #[test]
    fn the_grid_answers_as_a_search_of_every_point() {
        let mut rng = crate::test_rng::Lcg(11);
        // Clustered points with gaps, on a small patch and spread over 10 km (coarser cells).
        for spread in [30.0, 10_000.0] {
            let pts: Vec<[f64; 2]> = (0..2000)
                .map(|_| {
                    let c = (rng.uniform() * 4.0).floor() * spread / 4.0;
                    [c + rng.uniform() * spread / 10.0, rng.uniform() * spread]
                })
                .collect();
            let fp = Footprint::new(pts.iter().copied());
            for _ in 0..3000 {
                let q = [
                    rng.uniform() * spread * 1.4 - spread * 0.2,
                    rng.uniform() * spread * 1.4 - spread * 0.2,
                ];
                let reach = rng.uniform() * spread / 20.0;
                let exact = pts
                    .iter()
                    .any(|p| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) <= reach * reach);
                assert_eq!(fp.covers(q, reach), exact, "{q:?} {reach}");
            }
        }
    }

    #[test]
    fn reach_is_half_the_gap_capped_by_the_skirt() {
        assert_eq!(reach(None, 0.25, 4.0), Some(1.0));
        assert_eq!(reach(Some(3.0), 0.25, 4.0), Some(1.5));
        assert_eq!(reach(Some(20.0), 0.25, 4.0), Some(4.0));
        assert_eq!(reach(Some(f64::INFINITY), 0.25, 4.0), None);
    }
}
