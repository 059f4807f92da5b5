//! One point cloud to one mesh: normals and areas, the screened Poisson solve, per-vertex
//! density and trimming. Used by `citytile reconstruct` and, per tile, by `citytile build`.
//! [`reconstruct_with`] also runs the paper's other algorithms (ball pivoting, greedy
//! projection) on the same prepared points, for `reconstruct --algorithm` and `compare`.

use crate::mesh::Mesh;
use crate::normals::{self, PointTree};
use crate::poisson::{self, Domain, Oriented, Params};
use rayon::prelude::*;

/// Faces of the smallest closed marching-cubes surface (around one grid node).
const SUBCELL_FACES: usize = 8;

/// How fine to solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resolution {
    /// PoissonRecon's depth: the cube around the cloud (1.1 × its largest extent) has `2^depth`
    /// cells per side.
    Depth(u32),
    /// Finest cell size in metres.
    CellSize(f64),
    /// From the point density: a cell of side `sqrt(samples_per_node × median point area)`
    /// holds about `samples_per_node` points of a surface.
    Auto,
}

/// Everything a reconstruction needs besides the points.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Grid resolution.
    pub resolution: Resolution,
    /// Solver settings.
    pub poisson: Params,
    /// Neighbours for normals and areas.
    pub k: usize,
    /// How far (m) a neighbour may lie off a point's plane and still be on its surface
    /// (the crease test of [`normals::estimate_with`]).
    pub plane_tolerance: f32,
    /// Remove statistical outliers beyond this many standard deviations.
    pub outlier_std: Option<f32>,
    /// Attach per-vertex density to the mesh.
    pub density: bool,
    /// Drop faces with a vertex below this density (points/m²), as PoissonRecon's
    /// SurfaceTrimmer does, then islands left smaller than `min_island` faces.
    pub trim: Option<f32>,
    /// Smallest connected piece kept after trimming (faces).
    pub min_island: usize,
    /// Box to solve in instead of the cloud's bounds plus a margin (a tile with its skirt):
    /// its horizontal sides are the domain's walls, its vertical extent gets the margin.
    pub bounds: Option<([f64; 3], [f64; 3])>,
    /// Box the solution is clipped to (faces whose centroid leaves it are dropped), e.g. a
    /// tile's bounds with skirt. `None` keeps the whole surface.
    pub clip: Option<([f64; 3], [f64; 3])>,
    /// Side of the screening reference cube (m) instead of the one the box implies. A build
    /// sets one for the whole region, so α means the same in every tile whatever its height
    /// range.
    pub cube: Option<f64>,
}

impl Default for Settings {
    fn default() -> Settings {
        Settings {
            resolution: Resolution::Depth(8),
            poisson: Params::default(),
            k: normals::DEFAULT_NEIGHBOURS,
            plane_tolerance: normals::DEFAULT_TOLERANCE,
            outlier_std: None,
            density: false,
            trim: None,
            min_island: 0,
            bounds: None,
            clip: None,
            cube: None,
        }
    }
}

/// A meshing algorithm (the paper's four).
#[derive(Clone, Debug, PartialEq)]
pub enum Algorithm {
    /// Poisson surface reconstruction: screened (Kazhdan & Hoppe 2013) when
    /// `Settings::poisson.point_weight` > 0, unscreened (Kazhdan, Bolitho & Hoppe 2006) at 0.
    Poisson,
    /// Ball pivoting (Bernardini et al. 1999).
    BallPivoting(crate::ball_pivoting::Params),
    /// Greedy projection triangulation (Marton et al. 2009).
    Greedy(crate::greedy::Params),
}

/// The paper's four algorithms by name, as `--algorithm` and `[mesh] algorithm` give them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlgorithmName {
    /// `screened-poisson` (the default).
    ScreenedPoisson,
    /// `poisson`: unscreened (point weight 0).
    Poisson,
    /// `ball-pivoting`.
    BallPivoting,
    /// `greedy`.
    Greedy,
}

impl AlgorithmName {
    /// Each name and its value, the default first.
    pub const CHOICES: [(&'static str, AlgorithmName); 4] = [
        ("screened-poisson", Self::ScreenedPoisson),
        ("poisson", Self::Poisson),
        ("ball-pivoting", Self::BallPivoting),
        ("greedy", Self::Greedy),
    ];
    /// The names alone (for the CLI's value parser).
    pub const NAMES: [&'static str; 4] = {
        let mut names = [""; 4];
        let mut i = 0;
        while i < 4 {
            names[i] = Self::CHOICES[i].0;
            i += 1;
        }
        names
    };

    /// Its name.
    pub fn name(self) -> &'static str {
        Self::CHOICES
            .iter()
            .find(|c| c.1 == self)
            .expect("every name is listed")
            .0
    }

    /// The algorithm with default parameters, and the screening weight it implies (`None`:
    /// not a Poisson variant).
    pub fn algorithm(self) -> (Algorithm, Option<f64>) {
        match self {
            Self::ScreenedPoisson => (Algorithm::Poisson, Some(Params::default().point_weight)),
            Self::Poisson => (Algorithm::Poisson, Some(0.0)),
            Self::BallPivoting => (Algorithm::BallPivoting(Default::default()), None),
            Self::Greedy => (Algorithm::Greedy(Default::default()), None),
        }
    }
}

impl Algorithm {
    /// The names `--algorithm` and `[mesh] algorithm` take.
    pub const NAMES: [&'static str; 4] = AlgorithmName::NAMES;

    /// The algorithm called `name` with default parameters, and the screening weight it implies
    /// (`None`: not a Poisson variant); an error naming the choices otherwise.
    pub fn named(name: &str) -> Result<(Algorithm, Option<f64>), String> {
        match AlgorithmName::CHOICES.iter().find(|c| c.0 == name) {
            Some(&(_, a)) => Ok(a.algorithm()),
            None => Err(format!(
                "algorithm `{name}` is not known; use one of {}",
                Algorithm::NAMES.join(", ")
            )),
        }
    }
}

/// What happened, for logs and `--json`.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Report {
    /// Input points.
    pub input_points: usize,
    /// Points removed as outliers.
    pub outliers: usize,
    /// Solver statistics.
    pub solver: poisson::Stats,
    /// Faces and vertices of the result.
    pub faces: usize,
    /// Vertices of the result.
    pub vertices: usize,
    /// Faces removed by trimming and clipping.
    pub trimmed_faces: usize,
    /// Seconds spent on normals, solve+extract, density+trim.
    pub seconds: [f64; 3],
    /// Seconds spent on the coarser extraction for the LOD proxy (tiles of a build).
    pub coarse_seconds: f64,
}

/// Meshes `points` (world or local coordinates, f64). `normals`, when given, are used where
/// non-zero; elsewhere they are estimated by PCA and oriented up.
pub fn reconstruct(
    points: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    s: &Settings,
) -> Result<(Mesh, Report), String> {
    let Some(mut p) = prepare(points, normals, s)? else {
        return Ok((Mesh::default(), Report::default_for(points.len())));
    };
    let t1 = std::time::Instant::now();
    let mut sol = poisson::solve(&p.dom, &p.oriented(), &s.poisson);
    let mut mesh = sol.extract(None).mesh;
    p.report.solver = sol.stats;
    p.report.seconds[1] = t1.elapsed().as_secs_f64();

    let t2 = std::time::Instant::now();
    let before = mesh.faces.len();
    // A closed piece of at most 8 faces is one grid node of the other sign: below the grid's
    // resolution (it appears at sharp corners), never a feature.
    mesh.drop_small_components(SUBCELL_FACES + 1);
    clip(&mut mesh, s);
    p.density_and_trim(&mut mesh, s);
    let mut report = p.report;
    report.trimmed_faces = before - mesh.faces.len();
    report.faces = mesh.faces.len();
    report.vertices = mesh.vertices.len();
    report.seconds[2] = t2.elapsed().as_secs_f64();
    Ok((mesh, report))
}

/// [`reconstruct`] with any [`Algorithm`]. Ball pivoting and greedy projection interpolate the
/// prepared points (normals estimated or kept, outliers removed as `s` says): no solver grid,
/// density or trimming; `s.clip` applies to all.
pub fn reconstruct_with(
    points: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    s: &Settings,
    algorithm: &Algorithm,
) -> Result<(Mesh, Report), String> {
    if *algorithm == Algorithm::Poisson {
        return reconstruct(points, normals, s);
    }
    let Some(p) = prepare(points, normals, s)? else {
        return Ok((Mesh::default(), Report::default_for(points.len())));
    };
    let t1 = std::time::Instant::now();
    let mut mesh = match algorithm {
        Algorithm::BallPivoting(bp) => crate::ball_pivoting::reconstruct(&p.pts, &p.nrm, bp)?.0,
        Algorithm::Greedy(g) => crate::greedy::reconstruct(&p.pts, &p.nrm, g)?,
        Algorithm::Poisson => unreachable!("handled above"),
    };
    let mut report = p.report;
    report.seconds[1] = t1.elapsed().as_secs_f64();
    let before = mesh.faces.len();
    clip(&mut mesh, s);
    report.trimmed_faces = before - mesh.faces.len();
    report.faces = mesh.faces.len();
    report.vertices = mesh.vertices.len();
    Ok((mesh, report))
}

/// Drops the faces whose centroid leaves `s.clip`.
fn clip(mesh: &mut Mesh, s: &Settings) {
    if let Some((clo, chi)) = s.clip {
        let v = mesh.vertices.clone();
        mesh.retain_faces(|_, f| {
            let c: [f64; 3] =
                std::array::from_fn(|a| f.iter().map(|&i| v[i as usize][a]).sum::<f64>() / 3.0);
            (0..3).all(|a| c[a] >= clo[a] && c[a] <= chi[a])
        });
    }
}

/// One tile of a build, meshed for [`crate::seams`]: the surface inside the tile's core
/// without its one-cell seam layer, and the solution sampled on that layer. `s.bounds` must be
/// the tile with its skirt, in the frame of `points`, with the region-wide z range. With
/// `coarse = (k, core)`, the same for the solution `k` levels coarser (its core on that grid):
/// the tile's LOD proxy (`[lod] method = "extract"`).
pub fn reconstruct_tile(
    points: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    s: &Settings,
    core: &crate::seams::Core,
    coarse: Option<(u32, &crate::seams::Core)>,
) -> Result<Option<(TileSolve, Report)>, String> {
    let Some(mut p) = prepare(points, normals, s)? else {
        return Ok(None);
    };
    let t1 = std::time::Instant::now();
    let mut sol = poisson::solve(&p.dom, &p.oriented(), &s.poisson);
    if sol.levels.is_empty() {
        return Ok(None);
    }
    let mut solved = crate::seams::Solved::new(&mut sol, core)?;
    p.report.solver = sol.stats.clone();
    p.report.seconds[1] = t1.elapsed().as_secs_f64();
    let t2 = std::time::Instant::now();
    let tree = s.trim.map(|_| PointTree::new(&p.local));
    let trim = |solved: &mut crate::seams::Solved| {
        if let (Some(t), Some(tree)) = (s.trim, &tree) {
            let mesh = &mut solved.interior;
            mesh.density = Some(vertex_density(tree, mesh, p.lo, 8));
            let keep = trim_mask(mesh, t);
            mesh.density = None;
            solved.retain_with_rim(&keep);
        }
    };
    let before = solved.interior.faces.len();
    trim(&mut solved);
    let mut report = p.report;
    report.trimmed_faces = before - solved.interior.faces.len();
    report.faces = solved.interior.faces.len();
    report.vertices = solved.interior.vertices.len();
    report.seconds[2] = t2.elapsed().as_secs_f64();
    // The LOD proxy: the same solution `k` levels coarser, trimmed by the same rule.
    let t3 = std::time::Instant::now();
    let coarse = match coarse {
        None => None,
        Some((k, coarse_core)) => {
            let mut c = sol.coarser(k).ok_or_else(|| {
                format!(
                    "the tile's solve has {} levels, too few for a LOD proxy {k} levels \
                     coarser; use [lod] method = \"simplify\"",
                    sol.levels.len()
                )
            })?;
            drop(sol);
            let mut solved = crate::seams::Solved::new(&mut c, coarse_core)?;
            trim(&mut solved);
            Some(solved)
        }
    };
    report.coarse_seconds = t3.elapsed().as_secs_f64();
    Ok(Some((TileSolve { solved, coarse }, report)))
}

/// A tile's solve pass ([`reconstruct_tile`]).
pub struct TileSolve {
    /// At the region's cell.
    pub solved: crate::seams::Solved,
    /// The LOD proxy's, at a coarser cell, when asked.
    pub coarse: Option<crate::seams::Solved>,
}

/// Oriented points with areas, their solver box, and the report so far.
struct Prepared {
    lo: [f64; 3],
    /// Kept points relative to `lo` (for density queries).
    local: Vec<[f32; 3]>,
    pts: Vec<[f64; 3]>,
    nrm: Vec<[f32; 3]>,
    area: Vec<f32>,
    dom: Domain,
    report: Report,
}

impl Report {
    fn default_for(points: usize) -> Report {
        Report {
            input_points: points,
            ..Report::default()
        }
    }
}

/// Normals, areas and outlier removal; `None` when fewer than 3 points are usable.
fn prepare(
    points: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    s: &Settings,
) -> Result<Option<Prepared>, String> {
    let mut report = Report::default_for(points.len());
    let finite: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].iter().all(|c| c.is_finite()))
        .collect();
    if finite.len() < 3 {
        tracing::warn!(
            points = points.len(),
            "fewer than 3 usable points: empty mesh"
        );
        return Ok(None);
    }
    let (lo, hi) = bounds(finite.iter().map(|&i| points[i]));
    let local: Vec<[f32; 3]> = finite
        .iter()
        .map(|&i| std::array::from_fn(|a| (points[i][a] - lo[a]) as f32))
        .collect();
    let t0 = std::time::Instant::now();
    let given: Option<Vec<[f32; 3]>> = normals.map(|n| finite.iter().map(|&i| n[i]).collect());
    let nb = normals::estimate_with(
        &local,
        s.k,
        s.plane_tolerance,
        [0.0, 0.0, 1.0],
        given.as_deref(),
    );
    let mut keep: Vec<bool> = vec![true; finite.len()];
    if let Some(r) = s.outlier_std {
        let out = normals::outliers(&nb.mean_dist, r);
        for (k, o) in keep.iter_mut().zip(&out) {
            *k = !o;
        }
        report.outliers = out.iter().filter(|&&o| o).count();
    }
    let idx: Vec<usize> = (0..finite.len()).filter(|&i| keep[i]).collect();
    let pts: Vec<[f64; 3]> = idx.iter().map(|&i| points[finite[i]]).collect();
    let nrm: Vec<[f32; 3]> = idx.iter().map(|&i| nb.normals[i]).collect();
    let area: Vec<f32> = idx.iter().map(|&i| nb.area[i]).collect();
    let local: Vec<[f32; 3]> = idx.iter().map(|&i| local[i]).collect();
    report.seconds[0] = t0.elapsed().as_secs_f64();
    let dom = domain_for(lo, hi, s, &area)?;
    Ok(Some(Prepared {
        lo,
        local,
        pts,
        nrm,
        area,
        dom,
        report,
    }))
}

impl Prepared {
    fn oriented(&self) -> Oriented<'_> {
        Oriented {
            points: &self.pts,
            normals: &self.nrm,
            area: &self.area,
        }
    }

    /// Attaches per-vertex density when asked or needed, and trims.
    fn density_and_trim(&self, mesh: &mut Mesh, s: &Settings) {
        if s.density || s.trim.is_some() {
            let dens = vertex_density(&PointTree::new(&self.local), mesh, self.lo, 8);
            mesh.density = Some(dens);
        }
        if let Some(t) = s.trim {
            trim(mesh, t, s.min_island);
        }
        if !s.density {
            mesh.density = None;
        }
    }
}

/// The solver's box for a cloud with bounds `lo..hi`.
pub fn domain_for(
    lo: [f64; 3],
    hi: [f64; 3],
    s: &Settings,
    area: &[f32],
) -> Result<Domain, String> {
    let (lo, hi, walls) = match s.bounds {
        // A degenerate z range means "the points' own".
        Some((blo, bhi)) if bhi[2] > blo[2] => (blo, bhi, true),
        Some((blo, bhi)) => ([blo[0], blo[1], lo[2]], [bhi[0], bhi[1], hi[2]], true),
        None => (lo, hi, false),
    };
    let ext = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max).max(1e-6);
    // PoissonRecon's cube: 1.1 × the largest extent.
    let cube = s.cube.unwrap_or(1.1 * ext);
    let (cell, cube) = match s.resolution {
        Resolution::Depth(d) => {
            if !(1..=20).contains(&d) {
                return Err(format!("depth {d} must be between 1 and 20"));
            }
            (cube / f64::from(1u32 << d), cube)
        }
        Resolution::CellSize(c) => {
            if !(c.is_finite() && c > 0.0) {
                return Err(format!("cell size {c} must be a positive number of metres"));
            }
            // The power-of-two cube this cell size would need, so α means what it means at depth.
            let depth = (cube / c).log2().ceil().max(0.0);
            (c, c * 2f64.powf(depth))
        }
        Resolution::Auto => {
            let c = auto_cell(area, s.poisson.samples_per_node);
            let depth = (cube / c).log2().ceil().max(0.0);
            (c, c * 2f64.powf(depth))
        }
    };
    let pad = (0.05 * ext).max(3.0 * cell);
    let pad = if walls { [0.0, 0.0, pad] } else { [pad; 3] };
    Domain::around(lo, hi, cell, pad, cube)
}

/// The cell side at which a cell of a surface holds about `samples_per_node` points:
/// `sqrt(samples_per_node × median area per point)`.
pub fn auto_cell(area: &[f32], samples_per_node: f32) -> f64 {
    let mut a: Vec<f32> = area
        .iter()
        .copied()
        .filter(|a| a.is_finite() && *a > 0.0)
        .collect();
    if a.is_empty() {
        return 1.0;
    }
    let mid = a.len() / 2;
    let (_, m, _) = a.select_nth_unstable_by(mid, f32::total_cmp);
    (f64::from(samples_per_node.max(0.1)) * f64::from(*m)).sqrt()
}

fn bounds(pts: impl Iterator<Item = [f64; 3]>) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pts {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// Sampling density at each vertex: `k / (π r_k²)` points per m², `r_k` the distance to the
/// k-th nearest input point. `origin` is the frame of the tree's points.
pub fn vertex_density(tree: &PointTree, mesh: &Mesh, origin: [f64; 3], k: usize) -> Vec<f32> {
    mesh.vertices
        .par_iter()
        .with_min_len(1024)
        .map(|v| {
            let q: [f32; 3] = std::array::from_fn(|a| (v[a] - origin[a]) as f32);
            let nb = tree.nearest(&q, k);
            let r2 = nb.last().map_or(f32::INFINITY, |r| r.1).max(1e-12);
            nb.len() as f32 / (std::f32::consts::PI * r2)
        })
        .collect()
}

/// Trims the surface the solver invents away from the data without opening holes in the real
/// surface (the idea of PoissonRecon's SurfaceTrimmer): faces with a vertex below
/// `min_density` form low-density regions (connected through shared edges); a region is
/// removed when it touches no well-sampled face (a piece of its own, like a bubble) or when its
/// area exceeds `max_hole` of the total (a sheet), and kept otherwise (a gap in the data that
/// the solver rightly bridged, such as a sparsely sampled wall). Then pieces smaller than
/// `min_island` faces are dropped.
pub fn trim(mesh: &mut Mesh, min_density: f32, min_island: usize) {
    let keep = trim_mask(mesh, min_density);
    mesh.retain_faces(|i, _| keep[i]);
    mesh.drop_small_components(min_island);
}

/// The faces [`trim`] keeps (before dropping small pieces); `mesh` must carry density.
pub fn trim_mask(mesh: &Mesh, min_density: f32) -> Vec<bool> {
    const MAX_HOLE: f64 = 0.01;
    let d = mesh.density.clone().unwrap_or_default();
    let low: Vec<bool> = mesh
        .faces
        .iter()
        .map(|f| f.iter().any(|&v| d[v as usize] < min_density))
        .collect();
    let area: Vec<f64> = mesh.faces.iter().map(|f| mesh.face_area(f)).collect();
    let total: f64 = area.iter().sum();
    // Edges as (key, face), sorted: faces sharing an edge are adjacent in the list.
    let mut edges: Vec<(u64, u32)> = mesh
        .faces
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, f)| {
            (0..3).map(move |k| {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                ((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), i as u32)
            })
        })
        .collect();
    edges.par_sort_unstable();
    let mut uf = crate::mesh::UnionFind::new(mesh.faces.len());
    let mut touches_high = vec![false; mesh.faces.len()];
    for run in edges.chunk_by(|x, y| x.0 == y.0) {
        for w in run.windows(2) {
            let (x, y) = (w[0].1 as usize, w[1].1 as usize);
            match (low[x], low[y]) {
                (true, true) => uf.union(w[0].1, w[1].1),
                (true, false) => touches_high[x] = true,
                (false, true) => touches_high[y] = true,
                _ => {}
            }
        }
    }
    drop(edges);
    let mut region_area = vec![0.0f64; mesh.faces.len()];
    let mut region_high = vec![false; mesh.faces.len()];
    let roots: Vec<u32> = (0..mesh.faces.len() as u32).map(|i| uf.find(i)).collect();
    for i in 0..mesh.faces.len() {
        if low[i] {
            region_area[roots[i] as usize] += area[i];
            region_high[roots[i] as usize] |= touches_high[i];
        }
    }
    (0..mesh.faces.len())
        .map(|i| {
            let r = roots[i] as usize;
            !low[i] || (region_high[r] && region_area[r] <= MAX_HOLE * total)
        })
        .collect()
}
