//! Ball pivoting and greedy projection (the paper's interpolating algorithms) on an analytic
//! shape and on the synthetic city with its exact surface (generator in tools/src/city.rs):
//! manifoldness, coverage and distance to the truth.

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;

use citytile::mesh::distance::TriangleGrid;
use citytile::mesh::Mesh;
use citytile::reconstruct::{reconstruct_with, Algorithm, Settings};
use citytile::report_image::Canvas;
use rayon::prelude::*;

fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q) as usize]
}

fn algorithms() -> [(&'static str, Algorithm); 2] {
    [
        ("ball-pivoting", Algorithm::BallPivoting(Default::default())),
        ("greedy", Algorithm::Greedy(Default::default())),
    ]
}

/// Share of the top-down view of `lo..hi` the mesh covers (0.25 m pixels).
fn coverage(m: &Mesh, lo: [f64; 2], hi: [f64; 2]) -> f64 {
    let side = ((hi[0] - lo[0]).max(hi[1] - lo[1]) / 0.25) as usize;
    let mut c = Canvas::new(lo, hi, side);
    c.draw(m, &vec![0.0; m.faces.len()]);
    let (w, h) = c.size();
    c.covered() as f64 / (w * h) as f64
}

/// A sphere of radius 10 sampled at 1 pt per 0.1 m² with 1 cm noise, normals estimated (PCA,
/// oriented by the +z rule on the top half only, so given here): each algorithm makes an
/// edge-manifold, consistently oriented surface within the noise of the sphere, covering
/// nearly all of it.
#[test]
fn sphere() {
    let n = 12_000;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut pts = Vec::new();
    let mut nrm = Vec::new();
    let mut rng = city::Rng(3);
    for i in 0..n {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
        let s = (1.0 - z * z).sqrt();
        let t = golden * i as f64;
        let u = [s * t.cos(), s * t.sin(), z];
        let r = 10.0 + 0.01 * (rng.uniform() - 0.5);
        pts.push(u.map(|c| c * r));
        nrm.push(u.map(|c| c as f32));
    }
    for (name, alg) in algorithms() {
        let (m, _) = reconstruct_with(&pts, Some(&nrm), &Settings::default(), &alg).unwrap();
        let t = m.topology();
        let area: f64 = m.faces.iter().map(|f| m.face_area(f)).sum();
        let full = 4.0 * std::f64::consts::PI * 100.0;
        let worst = m
            .vertices
            .iter()
            .map(|v| ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 10.0).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{name}: {t:?} area {:.1}% worst {worst:.4}",
            100.0 * area / full
        );
        assert_eq!(
            t.non_manifold_edges + t.misoriented_edges,
            0,
            "{name}: {t:?}"
        );
        assert!(
            area > 0.97 * full && area < full,
            "{name}: area {area} of {full}"
        );
        assert!(worst < 0.006, "{name}: a vertex {worst} m off the sphere");
        for f in &m.faces {
            let c: [f64; 3] = std::array::from_fn(|a| {
                f.iter().map(|&v| m.vertices[v as usize][a]).sum::<f64>() / 3.0
            });
            let w = m.face_cross(f);
            assert!(
                w[0] * c[0] + w[1] * c[1] + w[2] * c[2] > 0.0,
                "{name}: a face points inward"
            );
        }
    }
}

/// The 120 m synthetic city at 10 pts/m² from above (walls at 15% of that, σ 5 cm noise, 0.2%
/// outliers removed at 3σ), normals estimated as for Poisson. Interpolating methods put their
/// vertices on the samples, so the mesh is close to the truth where it exists (mesh→truth),
/// and their weakness is coverage: holes where walls are sparse, which truth→mesh and the
/// top-down coverage measure.
#[test]
fn synthetic_city() {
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
    let gt = TriangleGrid::new(&truth);
    let s = Settings {
        outlier_std: Some(3.0),
        ..Settings::default()
    };
    for (name, alg) in algorithms() {
        let t0 = std::time::Instant::now();
        let (m, rep) = reconstruct_with(&pts, None, &s, &alg).unwrap();
        let secs = t0.elapsed().as_secs_f64();
        let t = m.topology();
        let gm = TriangleGrid::new(&m);
        let t2m: Vec<f64> = exact.par_iter().map(|p| gm.distance(*p)).collect();
        let m2t: Vec<f64> = m.vertices.par_iter().map(|p| gt.distance(*p)).collect();
        let cov = coverage(&m, [0.0, 0.0], [120.0, 120.0]);
        let (t2m_med, t2m_p95) = (quantile(t2m.clone(), 0.5), quantile(t2m, 0.95));
        let (m2t_med, m2t_p95) = (quantile(m2t.clone(), 0.5), quantile(m2t, 0.95));
        eprintln!(
            "{name}: {} faces from {} points in {secs:.1} s, {t:?}, coverage {:.1}%, \
             truth→mesh median {t2m_med:.4} p95 {t2m_p95:.4}, mesh→truth median {m2t_med:.4} p95 {m2t_p95:.4}",
            m.faces.len(),
            rep.input_points,
            100.0 * cov
        );
        assert_eq!(
            t.non_manifold_edges + t.misoriented_edges,
            0,
            "{name}: {t:?}"
        );
        assert!(m.faces.len() > pts.len(), "{name}: {} faces", m.faces.len());
        // Vertices are the noisy samples (Gaussian σ = 5 cm along z: the distance to a flat
        // truth has median 0.674σ = 0.034 m and p95 1.96σ = 0.098 m), so the mesh is as far
        // from the truth as the noise and no farther.
        assert!(
            m2t_med < 0.04 && m2t_p95 < 0.12,
            "{name}: mesh→truth {m2t_med} {m2t_p95}"
        );
        assert!(t2m_med < 0.03, "{name}: truth→mesh median {t2m_med}");
        // Measured: ball pivoting 96.7%, greedy 89.9% (PCL's 120° largest angle leaves the
        // obtuse gaps of random sampling open; 150° gives 94.7%).
        let least = if name == "greedy" { 0.85 } else { 0.95 };
        assert!(
            cov > least,
            "{name}: covers {:.1}% of the city from above",
            100.0 * cov
        );
    }
}

/// Faces index existing vertices, have three distinct corners and no edge is used twice in
/// the same direction (the algorithms' manifold promise), whatever the input.
fn well_formed(m: &Mesh) {
    let mut directed = std::collections::HashSet::new();
    for f in &m.faces {
        assert!(f.iter().all(|&i| (i as usize) < m.vertices.len()), "{f:?}");
        assert!(f[0] != f[1] && f[1] != f[2] && f[0] != f[2], "{f:?}");
        for k in 0..3 {
            assert!(
                directed.insert((f[k], f[(k + 1) % 3])),
                "edge used twice: {f:?}"
            );
        }
    }
    assert!(m.vertices.iter().flatten().all(|c| c.is_finite()));
}

/// Degenerate clouds give an empty or well-formed mesh (or an error), never a panic or a hang:
/// no points, two points, 500 copies of one point, points on a line, a flat grid whose normals
/// lie in its plane, NaN coordinates and normals, and zero normals.
#[test]
fn degenerate_clouds() {
    let grid: Vec<[f64; 3]> = (0..400)
        .map(|i| [(i % 20) as f64 * 0.5, (i / 20) as f64 * 0.5, 3.0])
        .collect();
    let up = |n: usize| vec![[0.0f32, 0.0, 1.0]; n];
    let line: Vec<[f64; 3]> = (0..200).map(|i| [i as f64 * 0.3, 2.0, 1.0]).collect();
    let mut nan = grid.clone();
    for p in nan.iter_mut().step_by(7) {
        p[2] = f64::NAN;
    }
    let mut nan_normals = up(grid.len());
    for n in nan_normals.iter_mut().step_by(5) {
        *n = [f32::NAN, 0.0, 1.0];
    }
    type Case = (&'static str, Vec<[f64; 3]>, Vec<[f32; 3]>);
    let cases: Vec<Case> = vec![
        ("empty", vec![], vec![]),
        ("two points", grid[..2].to_vec(), up(2)),
        ("one point 500 times", vec![[5.0, 5.0, 5.0]; 500], up(500)),
        ("a line", line.clone(), up(line.len())),
        (
            "normals in the plane",
            grid.clone(),
            vec![[1.0, 0.0, 0.0]; grid.len()],
        ),
        ("NaN coordinates", nan.clone(), up(nan.len())),
        ("NaN normals", grid.clone(), nan_normals),
        ("zero normals", grid.clone(), vec![[0.0; 3]; grid.len()]),
    ];
    for (name, pts, nrm) in &cases {
        let bp = citytile::ball_pivoting::reconstruct(pts, nrm, &Default::default());
        let gr = citytile::greedy::reconstruct(pts, nrm, &Default::default());
        for (alg, r) in [("ball-pivoting", bp.map(|r| r.0)), ("greedy", gr)] {
            match r {
                Ok(m) => {
                    well_formed(&m);
                    if matches!(
                        *name,
                        "empty" | "two points" | "one point 500 times" | "zero normals"
                    ) {
                        assert!(
                            m.faces.is_empty(),
                            "{alg} on {name}: {} faces",
                            m.faces.len()
                        );
                    }
                }
                Err(e) => assert!(!e.is_empty(), "{alg} on {name}: empty error"),
            }
        }
    }
    // The NaN points are left out, the rest of the grid is still meshed.
    let (m, _) = citytile::ball_pivoting::reconstruct(&nan, &up(nan.len()), &Default::default())
        .expect("ball pivoting");
    assert!(
        m.faces.len() > 300,
        "ball pivoting meshed {} faces",
        m.faces.len()
    );
    let m =
        citytile::greedy::reconstruct(&nan, &up(nan.len()), &Default::default()).expect("greedy");
    assert!(m.faces.len() > 300, "greedy meshed {} faces", m.faces.len());
}
