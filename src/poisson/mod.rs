//! Screened Poisson surface reconstruction (Kazhdan & Hoppe 2013), degree-1 B-spline basis,
//! Neumann boundary, cascadic multigrid over an adaptive band hierarchy.
//!
//! Data flow: oriented points with areas → [`octree`] merges them per cell on every level and
//! lays out each level's active band → [`solve`] assembles and relaxes each level, coarse to
//! fine, starting from the coarser solution → the iso-value is the area-weighted mean of the
//! solution at the samples → [`extract`] runs marching cubes ([`mc`]) on the finest grid.
//! Cost is linear in the number of occupied cells: each level's band is a fixed dilation of its
//! sample cells and every level does a fixed number of sweeps.

pub mod domain;
pub mod extract;
pub mod fem;
pub mod keys;
pub mod mc;
pub mod octree;
pub mod solve;

use crate::mesh::Mesh;
pub use domain::Domain;
use rayon::prelude::*;
use solve::{Level, NodeMap, Relax};

/// Solver settings (region.toml `[mesh]`, `citytile reconstruct`).
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Screening weight α (PoissonRecon's `--pointWeight`; 0 = unscreened Poisson).
    pub point_weight: f64,
    /// Minimum points in a cell for its samples to shape the next finer level.
    pub samples_per_node: f32,
    /// Gauss–Seidel sweeps per level.
    pub iters: u32,
    /// Sweeps on the coarsest level (a complete grid of at most 16³ cells).
    pub coarse_iters: u32,
    /// Solve at a coarser cell when the points do not support the asked one. Off for tiles
    /// of a build, which must all share one grid (see `crate::seams`).
    pub coarsen: bool,
}

impl Default for Params {
    fn default() -> Params {
        Params {
            point_weight: 2.0,
            samples_per_node: 1.5,
            iters: 8,
            coarse_iters: 200,
            coarsen: true,
        }
    }
}

/// Oriented points with their surface areas (see [`crate::normals`]).
pub struct Oriented<'a> {
    /// Positions (same frame as the domain).
    pub points: &'a [[f64; 3]],
    /// Unit normals pointing out of the solid (zero normals are skipped).
    pub normals: &'a [[f32; 3]],
    /// Area per point (m²).
    pub area: &'a [f32],
}

/// What a reconstruction did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Stats {
    /// Points used (finite, with a non-zero normal and area).
    pub points: usize,
    /// Points skipped for a zero or non-finite normal, position or area.
    pub skipped: usize,
    /// Finest cell size (m).
    pub cell: f64,
    /// Levels in the hierarchy.
    pub levels: u32,
    /// Nodes per level, coarsest first.
    pub nodes: Vec<usize>,
    /// Iso-value.
    pub iso: f32,
    /// Seconds: hierarchy set-up, solve, extraction.
    pub seconds: [f64; 3],
    /// Finest cells triangulated inside the band and outside it (by flood fill).
    pub cells: [usize; 2],
}

/// A solved indicator function, ready for extraction.
pub struct Solution {
    /// The grid it was solved on (coarser than asked when the points did not support it).
    pub dom: Domain,
    /// Levels, coarsest first (empty when no point was usable).
    pub levels: Vec<Level>,
    /// Iso-value: the area-weighted mean of the solution at the samples.
    pub iso: f32,
    /// Per level, coarsest first: the iso-value of the hierarchy cut at that level (what
    /// [`Solution::coarser`] extracts with).
    pub level_isos: Vec<f32>,
    /// What the solve did.
    pub stats: Stats,
}

impl Solution {
    /// The iso-surface (world coordinates of `dom`), only in the cells of `keep` if given.
    pub fn extract(&mut self, keep: Option<&extract::CellBox>) -> extract::Extracted {
        if self.levels.is_empty() {
            return extract::Extracted {
                mesh: Mesh::default(),
                cells: [0, 0],
                edges: Vec::new(),
                extra_nodes: Vec::new(),
                extra_values: Vec::new(),
            };
        }
        let t = std::time::Instant::now();
        let out = extract::extract(&self.dom, &self.levels, self.iso, keep);
        tracing::debug!(
            peak_rss_mb = crate::memory::peak_rss_bytes().unwrap_or(0) >> 20,
            "extracted"
        );
        self.stats.cells = out.cells;
        self.stats.seconds[2] = t.elapsed().as_secs_f64();
        out
    }

    /// The same solution cut `k` levels above the finest: the grid of cells `2^k` times
    /// larger, its finest level level `L - 1 - k` of this one. Every level of the cascadic
    /// solve holds the whole function at its resolution (fixed band nodes carry the coarser
    /// function, see [`solve`]), so this is the surface PoissonRecon would give at a depth `k`
    /// shallower from the same samples (Kazhdan & Hoppe 2013, §4: each level solves for the
    /// function given the coarser ones), with its own iso-value. `None` when the hierarchy
    /// has no more than `k` levels.
    pub fn coarser(&self, k: u32) -> Option<Solution> {
        let n = self.levels.len();
        if k == 0 || n <= k as usize {
            return None;
        }
        let keep = n - k as usize;
        let f = f64::from(1u32 << k);
        let dom = Domain {
            origin: self.dom.origin,
            cell: self.dom.cell * f,
            dims: self.dom.dims.map(|d| d >> k),
            levels: self.dom.levels - k,
            cube: self.dom.cube,
        };
        let iso = self.level_isos[keep - 1];
        Some(Solution {
            stats: Stats {
                cell: dom.cell,
                levels: dom.levels,
                iso,
                nodes: self.stats.nodes[..keep].to_vec(),
                ..self.stats.clone()
            },
            dom,
            levels: self.levels[..keep].to_vec(),
            iso,
            level_isos: self.level_isos[..keep].to_vec(),
        })
    }

    /// The solution at finest grid nodes (local indices), as extraction sees it.
    pub fn values(&self, nodes: &[[u32; 3]]) -> Vec<f32> {
        if self.levels.is_empty() {
            return vec![0.0; nodes.len()];
        }
        let c = extract::Composite::new(&self.levels);
        nodes
            .par_iter()
            .with_min_len(1024)
            .map(|n| c.value(keys::pack(n[0], n[1], n[2])))
            .collect()
    }
}

/// Reconstructs the surface of `input` inside `dom`.
///
/// ```
/// use citytile::poisson::{reconstruct, Domain, Oriented, Params};
/// // 4,000 points on a sphere of radius 1 m (a Fibonacci lattice), normals outward, each
/// // point's share of the area.
/// let n = 4000;
/// let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
/// let points: Vec<[f64; 3]> = (0..n)
///     .map(|i| {
///         let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
///         let r = (1.0 - z * z).sqrt();
///         let t = golden * i as f64;
///         [r * t.cos(), r * t.sin(), z]
///     })
///     .collect();
/// let normals: Vec<[f32; 3]> = points.iter().map(|p| p.map(|c| c as f32)).collect();
/// let area = vec![(4.0 * std::f64::consts::PI / n as f64) as f32; n];
/// let input = Oriented { points: &points, normals: &normals, area: &area };
/// let dom = Domain::around([-1.0; 3], [1.0; 3], 0.05, [0.25; 3], 2.5).unwrap();
/// let (mesh, stats) = reconstruct(&dom, &input, &Params::default());
/// assert_eq!(stats.points, n);
/// // A closed surface within a few millimetres of the sphere.
/// let t = mesh.topology();
/// assert_eq!((t.boundary_edges, t.non_manifold_edges, t.components), (0, 0, 1));
/// let worst = mesh
///     .vertices
///     .iter()
///     .map(|v| ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 1.0).abs())
///     .fold(0.0, f64::max);
/// assert!(worst < 0.02, "{worst} m");
/// ```
pub fn reconstruct(dom: &Domain, input: &Oriented, params: &Params) -> (Mesh, Stats) {
    let mut s = solve(dom, input, params);
    let mesh = s.extract(None).mesh;
    (mesh, s.stats)
}

/// Solves for the indicator function of `input` inside `dom`.
pub fn solve(dom: &Domain, input: &Oriented, params: &Params) -> Solution {
    let ok: Vec<usize> = (0..input.points.len())
        .filter(|&i| {
            let n = input.normals[i];
            input.points[i].iter().all(|c| c.is_finite())
                && n.iter().all(|c| c.is_finite())
                && n.iter().any(|&c| c != 0.0)
                && input.area[i].is_finite()
                && input.area[i] > 0.0
        })
        .collect();
    let mut stats = Stats {
        points: ok.len(),
        skipped: input.points.len() - ok.len(),
        cell: dom.cell,
        levels: dom.levels,
        ..Stats::default()
    };
    if ok.is_empty() {
        return Solution {
            dom: dom.clone(),
            levels: Vec::new(),
            iso: 0.0,
            level_isos: Vec::new(),
            stats,
        };
    }
    let t0 = std::time::Instant::now();
    let pts: Vec<[f64; 3]> = ok.iter().map(|&i| input.points[i]).collect();
    let nrm: Vec<[f32; 3]> = ok.iter().map(|&i| input.normals[i]).collect();
    let area: Vec<f32> = ok.iter().map(|&i| input.area[i]).collect();
    let finest = octree::Samples::finest(dom, &pts, &nrm, &area);
    drop((pts, nrm, area));
    let mut samples = octree::sample_levels(finest, dom.levels, params.samples_per_node);
    // Levels finer than the one where cells hold about `samples_per_node` points buy nothing
    // (Kazhdan & Hoppe 2013, §5; the issue measured it): solve and extract at the deepest level
    // that resolves at least half the sample weight.
    let resolved = resolved_depth(&samples);
    let coarsened;
    let dom = if params.coarsen && resolved + 1 < dom.levels {
        let k = dom.levels - 1 - resolved;
        samples.truncate(resolved as usize + 1);
        let f = f64::from(1u32 << k);
        for s in &mut samples {
            for p in &mut s.pos {
                *p = p.map(|c| c / f);
            }
        }
        coarsened = Domain {
            origin: dom.origin,
            cell: dom.cell * f,
            dims: dom.dims.map(|n| n >> k),
            levels: resolved + 1,
            cube: dom.cube,
        };
        tracing::info!(
            cell = coarsened.cell,
            asked = dom.cell,
            "the points do not support a finer cell; solving coarser"
        );
        &coarsened
    } else {
        dom
    };
    stats.cell = dom.cell;
    stats.levels = dom.levels;
    let cells = octree::active_cells(dom, &samples);
    stats.seconds[0] = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();

    let mut levels: Vec<Level> = Vec::with_capacity(cells.len());
    // The normal field of samples that stopped refining above the level being solved.
    let (mut carry, mut inherited) = (Vec::new(), Vec::new());
    for (d, c) in cells.into_iter().enumerate() {
        let d = d as u32;
        let mut level = Level::new(d, dom.dims_at(d), c);
        let relax = Relax {
            iters: if d == 0 {
                params.coarse_iters
            } else {
                params.iters
            },
            point_weight: params.point_weight,
        };
        if let Some(prev) = levels.last() {
            level.prolong_from(prev);
            inherited = level.prolong_field(&prev.nodes, &carry);
        }
        tracing::debug!(
            level = d,
            nodes = level.nodes.len(),
            cells = level.cells.len(),
            "solving level"
        );
        let refined = samples
            .get(d as usize + 1)
            .map(|finer| samples[d as usize].refined_in(finer));
        carry = level.solve(
            dom,
            &samples[d as usize],
            &relax,
            std::mem::take(&mut inherited),
            refined.as_deref(),
        );

        stats.nodes.push(level.nodes.len());
        tracing::debug!(
            level = d,
            peak_rss_mb = crate::memory::peak_rss_bytes().unwrap_or(0) >> 20,
            "level solved"
        );
        levels.push(level);
    }
    let level_isos: Vec<f32> = (1..=levels.len())
        .map(|n| iso_value(dom, &levels[..n], &samples[..n]))
        .collect();
    let iso = *level_isos.last().expect("at least one level");
    stats.iso = iso;
    stats.seconds[1] = t1.elapsed().as_secs_f64();
    Solution {
        dom: dom.clone(),
        levels,
        iso,
        level_isos,
        stats,
    }
}

/// The deepest level whose present samples carry at least half the sample weight.
fn resolved_depth(samples: &[octree::Samples]) -> u32 {
    let total: f64 = samples.last().map_or(0.0, |s| s.weight.iter().sum());
    (0..samples.len())
        .rev()
        .find(|&d| {
            let s = &samples[d];
            let present: f64 = (0..s.keys.len())
                .filter(|&i| s.present[i])
                .map(|i| s.weight[i])
                .sum();
            present >= 0.5 * total
        })
        .unwrap_or(0) as u32
}

/// Area-weighted mean of the solution at the samples, evaluated on the finest level that
/// resolves most of the sample weight (Kazhdan & Hoppe 2013, §4.4).
fn iso_value(dom: &Domain, levels: &[Level], samples: &[octree::Samples]) -> f32 {
    let total: f64 = samples.last().map_or(0.0, |s| s.weight.iter().sum());
    for d in (0..levels.len()).rev() {
        let s = &samples[d];
        let present: f64 = (0..s.keys.len())
            .filter(|&i| s.present[i])
            .map(|i| s.weight[i])
            .sum();
        if present < 0.5 * total && d > 0 {
            continue;
        }
        let map = NodeMap::new(&levels[d].nodes);
        let scale = f64::from(1u32 << (dom.levels - 1 - d as u32));
        let (vs, ws): (f64, f64) = (0..s.keys.len())
            .into_par_iter()
            .with_min_len(4096)
            .filter(|&i| s.present[i])
            .map(|i| {
                let g = s.pos[i].map(|c| c / scale);
                let v = levels[d].eval(&map, g).unwrap_or(0.0);
                (f64::from(v) * s.weight[i], s.weight[i])
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold((0.0, 0.0), |(a, b), (v, w)| (a + v, b + w));
        return (vs / ws.max(f64::MIN_POSITIVE)) as f32;
    }
    0.0
}
