//! Screened Poisson on a synthetic city with an exact surface (generator in tools/src/city.rs).

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;

use citytile::mesh::distance::TriangleGrid;
use citytile::mesh::Mesh;
use citytile::reconstruct::{reconstruct, Resolution, Settings};

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q) as usize]
}

struct Errors {
    t2m_mean: f64,
    t2m_p95: f64,
    m2t_mean: f64,
    m2t_p95: f64,
}

/// Truth→mesh from the exact sample positions; mesh→truth from the mesh's vertices, each
/// weighted by a third of its faces' area, so the measure is per square metre of surface
/// (marching cubes puts more vertices per m² on oblique surfaces, such as rounded creases).
fn errors(mesh: &Mesh, truth: &Mesh, exact: &[[f64; 3]]) -> Errors {
    use rayon::prelude::*;
    let g = TriangleGrid::new(mesh);
    let t2m: Vec<f64> = exact.par_iter().map(|p| g.distance(*p)).collect();
    let gt = TriangleGrid::new(truth);
    let m2t: Vec<f64> = mesh.vertices.par_iter().map(|p| gt.distance(*p)).collect();
    let mut weight = vec![0.0f64; mesh.vertices.len()];
    for f in &mesh.faces {
        let a = mesh.face_area(f) / 3.0;
        for &v in f {
            weight[v as usize] += a;
        }
    }
    let total: f64 = weight.iter().sum();
    let mut by_distance: Vec<(f64, f64)> =
        m2t.iter().copied().zip(weight.iter().copied()).collect();
    by_distance.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut acc = 0.0;
    let m2t_p95 = by_distance
        .iter()
        .find(|(_, w)| {
            acc += w;
            acc >= 0.95 * total
        })
        .map_or(f64::NAN, |x| x.0);
    Errors {
        t2m_mean: t2m.iter().sum::<f64>() / t2m.len() as f64,
        t2m_p95: percentile(t2m, 0.95),
        m2t_mean: by_distance.iter().map(|(d, w)| d * w).sum::<f64>() / total,
        m2t_p95,
    }
}

/// A city meshed with default settings and automatic cells, untrimmed and trimmed at a tenth
/// of the density (below the walls' 15%; islands under 500 faces dropped), clipped to the
/// tile.
struct Run {
    cell: f64,
    untrimmed: Errors,
    trimmed: Errors,
    trimmed_mesh: Mesh,
    topology: citytile::mesh::Topology,
    trimmed_topology: citytile::mesh::Topology,
}

fn run_city(size: f64, density: f64, sigma: f64, seed: u64, outlier_std: Option<f32>) -> Run {
    let c = city::City::new(seed, size);
    let samples = c.sample(density, sigma, 0.002, 0.15, seed + 4);
    let pts: Vec<[f64; 3]> = samples.iter().map(|s| s.0).collect();
    let exact: Vec<[f64; 3]> = samples.iter().map(|s| s.1).collect();
    let (tv, tf) = c.truth(0.5);
    let truth = Mesh {
        vertices: tv,
        faces: tf,
        density: None,
    };
    let tile = ([0.0, 0.0, 0.0], [size, size, 0.0]);
    let s = Settings {
        resolution: Resolution::Auto,
        outlier_std,
        bounds: Some(tile),
        clip: Some(([0.0, 0.0, f64::NEG_INFINITY], [size, size, f64::INFINITY])),
        ..Settings::default()
    };
    let (mesh, rep) = reconstruct(&pts, None, &s).unwrap();
    assert!(mesh.all_finite());
    let untrimmed = errors(&mesh, &truth, &exact);
    let st = Settings {
        trim: Some(density as f32 / 10.0),
        min_island: 500,
        ..s.clone()
    };
    let (trimmed_mesh, _) = reconstruct(&pts, None, &st).unwrap();
    let trimmed = errors(&trimmed_mesh, &truth, &exact);
    let run = Run {
        cell: rep.solver.cell,
        untrimmed,
        trimmed,
        topology: mesh.topology(),
        trimmed_topology: trimmed_mesh.topology(),
        trimmed_mesh,
    };
    for (name, e, t) in [
        ("untrimmed", &run.untrimmed, &run.topology),
        ("trimmed", &run.trimmed, &run.trimmed_topology),
    ] {
        eprintln!(
            "{size} m, {density} pts/m², σ {sigma}: {name}: t2m {:.4} {:.4} m2t {:.4} {:.4} {t:?}",
            e.t2m_mean, e.t2m_p95, e.m2t_mean, e.m2t_p95
        );
    }
    run
}

/// Every boundary edge of `mesh` lies on the border of the `size` m tile (within two cells:
/// the clip is by face).
fn assert_boundary_on_tile_border(mesh: &Mesh, size: f64, cell: f64) {
    let mut count = std::collections::HashMap::new();
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    for (&(a, b), &n) in &count {
        if n == 1 {
            let m: [f64; 3] = std::array::from_fn(|k| {
                0.5 * (mesh.vertices[a as usize][k] + mesh.vertices[b as usize][k])
            });
            let border = m[0].min(m[1]).min(size - m[0]).min(size - m[1]);
            assert!(
                border < 2.0 * cell,
                "boundary edge inside the tile at {m:?}"
            );
        }
    }
}

/// 120 m city, 10 pts/m² from above, walls at 15% of that, 5 cm noise, 0.2% outliers (removed
/// beyond 3 σ), normals by PCA with the crease search, default solver settings at 0.4 m cells
/// (the automatic size for this density). Measured: truth→mesh mean 0.023 m, p95 0.060 m;
/// after trimming at 1 pt/m², mesh→truth (per m² of mesh) mean 0.037 m, p95 0.110 m, with the
/// only boundary on the tile's border. Plain PCA normals and areas (12 neighbours) gave 0.045 m.
#[test]
fn synthetic_city_accuracy() {
    let r = run_city(120.0, 10.0, 0.05, 7, Some(3.0));
    assert!((r.cell - 0.4).abs() < 0.02, "automatic cell {}", r.cell);
    let (e, t) = (&r.untrimmed, &r.topology);
    assert_eq!((t.non_manifold_edges, t.misoriented_edges), (0, 0), "{t:?}");
    // The target is truth→mesh ≤ 0.06 m.
    assert!(
        e.t2m_mean < 0.04 && e.t2m_p95 < 0.1,
        "truth→mesh {:.4} {:.4}",
        e.t2m_mean,
        e.t2m_p95
    );
    let (et, tt) = (&r.trimmed, &r.trimmed_topology);
    // The target is mesh→truth ≤ 0.07 m after trimming, without opening holes.
    assert!(et.m2t_mean < 0.05, "trimmed mesh→truth {:.4}", et.m2t_mean);
    assert!(
        et.t2m_mean < 0.04,
        "trimming must not remove real surface: {:.4}",
        et.t2m_mean
    );
    assert_eq!((tt.non_manifold_edges, tt.components), (0, 1), "{tt:?}");
    assert_boundary_on_tile_border(&r.trimmed_mesh, 120.0, r.cell);
}

/// The reference sampling: 4 pts/m² from above, walls at 15% of that (0.6 pts/m²),
/// 0.1 m noise, 0.2% outliers, on a 200 m city, at the build's defaults (no outlier removal:
/// the global statistical test takes sparse wall points for outliers, 0.0745 m with it at 12
/// neighbours against 0.0715 without). Measured: truth→mesh mean 0.044 m; mesh→truth mean
/// 0.0695 m, p95 0.206 m, after trimming at 0.4 pts/m² (plain PCA normals and areas at 12
/// neighbours: 0.085 m, p95 0.291 m). The asserts are the targets.
#[test]
fn sparse_city_accuracy() {
    let r = run_city(200.0, 4.0, 0.1, 3, None);
    let (e, t) = (&r.untrimmed, &r.topology);
    assert_eq!((t.non_manifold_edges, t.misoriented_edges), (0, 0), "{t:?}");
    assert!(e.t2m_mean <= 0.06, "truth→mesh {:.4}", e.t2m_mean);
    let (et, tt) = (&r.trimmed, &r.trimmed_topology);
    assert!(et.m2t_mean <= 0.07, "trimmed mesh→truth {:.4}", et.m2t_mean);
    assert_eq!((tt.non_manifold_edges, tt.components), (0, 1), "{tt:?}");
    assert_boundary_on_tile_border(&r.trimmed_mesh, 200.0, r.cell);
}
