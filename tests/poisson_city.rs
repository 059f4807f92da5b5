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

fn errors(mesh: &Mesh, truth: &Mesh, exact: &[[f64; 3]]) -> Errors {
    use rayon::prelude::*;
    let g = TriangleGrid::new(mesh);
    let t2m: Vec<f64> = exact.par_iter().map(|p| g.distance(*p)).collect();
    let gt = TriangleGrid::new(truth);
    let m2t: Vec<f64> = mesh.vertices.par_iter().map(|p| gt.distance(*p)).collect();
    Errors {
        t2m_mean: t2m.iter().sum::<f64>() / t2m.len() as f64,
        t2m_p95: percentile(t2m, 0.95),
        m2t_mean: m2t.iter().sum::<f64>() / m2t.len() as f64,
        m2t_p95: percentile(m2t, 0.95),
    }
}

/// 120 m city, 10 pts/m² from above, walls at 15% of that, 5 cm noise, 0.2% outliers, normals
/// estimated by PCA, default solver settings at 0.4 m cells (the automatic size for this
/// density). Measured: truth→mesh mean 0.023 m, p95 0.060 m; after trimming at 1 pt/m²,
/// mesh→truth mean 0.048 m, p95 0.168 m (0.074 m while coarse levels had one-cell bands), with
/// the only boundary on the tile's border.
#[test]
fn synthetic_city_accuracy() {
    let c = city::City::new(7, 120.0);
    let samples = c.sample(10.0, 0.05, 0.002, 0.15, 11);
    let pts: Vec<[f64; 3]> = samples.iter().map(|s| s.0).collect();
    let exact: Vec<[f64; 3]> = samples.iter().map(|s| s.1).collect();
    let (tv, tf) = c.truth(0.5);
    let truth = Mesh {
        vertices: tv,
        faces: tf,
        density: None,
    };
    let tile = ([0.0, 0.0, 0.0], [120.0, 120.0, 0.0]);
    let s = Settings {
        resolution: Resolution::Auto,
        outlier_std: Some(3.0),
        bounds: Some(tile),
        clip: Some(([0.0, 0.0, f64::NEG_INFINITY], [120.0, 120.0, f64::INFINITY])),
        ..Settings::default()
    };
    let (mesh, rep) = reconstruct(&pts, None, &s).unwrap();
    let cell = rep.solver.cell;
    assert!((cell - 0.4).abs() < 0.02, "automatic cell {cell}");
    let e = errors(&mesh, &truth, &exact);
    let t = mesh.topology();
    eprintln!(
        "untrimmed: t2m {:.4} {:.4} m2t {:.4} {:.4} {t:?}",
        e.t2m_mean, e.t2m_p95, e.m2t_mean, e.m2t_p95
    );
    assert!(mesh.all_finite());
    assert_eq!((t.non_manifold_edges, t.misoriented_edges), (0, 0), "{t:?}");
    // The target is truth→mesh ≤ 0.06 m.
    assert!(
        e.t2m_mean < 0.04 && e.t2m_p95 < 0.1,
        "truth→mesh {:.4} {:.4}",
        e.t2m_mean,
        e.t2m_p95
    );

    let st = Settings {
        trim: Some(1.0),
        min_island: 500,
        ..s.clone()
    };
    let (trimmed, _) = reconstruct(&pts, None, &st).unwrap();
    let et = errors(&trimmed, &truth, &exact);
    let tt = trimmed.topology();
    eprintln!(
        "trimmed: t2m {:.4} {:.4} m2t {:.4} {:.4} {tt:?}",
        et.t2m_mean, et.t2m_p95, et.m2t_mean, et.m2t_p95
    );
    // The target is mesh→truth ≤ 0.07 m after trimming, without opening holes (met
    // at this density; at 4 pts/m² the sparse walls keep it at 0.08, see the README).
    assert!(et.m2t_mean < 0.07, "trimmed mesh→truth {:.4}", et.m2t_mean);
    assert!(
        et.t2m_mean < 0.04,
        "trimming must not remove real surface: {:.4}",
        et.t2m_mean
    );
    assert_eq!((tt.non_manifold_edges, tt.components), (0, 1), "{tt:?}");
    // Every boundary edge lies on the tile border (within two cells: the clip is by face).
    let mut count = std::collections::HashMap::new();
    for f in &trimmed.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    for (&(a, b), &n) in &count {
        if n == 1 {
            let m: [f64; 3] = std::array::from_fn(|k| {
                0.5 * (trimmed.vertices[a as usize][k] + trimmed.vertices[b as usize][k])
            });
            let border = m[0].min(m[1]).min(120.0 - m[0]).min(120.0 - m[1]);
            assert!(
                border < 2.0 * cell,
                "boundary edge inside the tile at {m:?}"
            );
        }
    }
}
