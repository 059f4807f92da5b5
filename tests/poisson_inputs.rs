//! Screened Poisson on real LiDAR and on degenerate input.

mod common;

use citytile::mesh::distance::TriangleGrid;
use citytile::reconstruct::{reconstruct, Resolution, Settings};

/// A Montpellier IGN LiDAR HD tile through `citytile reconstruct`: a mesh with no NaN, and
/// the mean cloud-to-mesh distance small against the 0.25 m cells (measured 0.028 m).
#[test]
fn montpellier_tile_meshes_close_to_the_cloud() {
    let dir = tempfile::tempdir().unwrap();
    let input = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/montpellier/data/test_data_77055_627755_LA93_IGN69.laz");
    let out = dir.path().join("m.ply");
    common::ok(
        dir.path(),
        &[
            "reconstruct",
            "--in",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--cell-size",
            "0.25",
            "--crop",
        ],
    );
    let mesh = citytile::mesh::ply::read(std::fs::File::open(&out).unwrap()).unwrap();
    assert!(mesh.faces.len() > 10_000 && mesh.all_finite());
    let t = mesh.topology();
    assert_eq!(t.non_manifold_edges, 0);
    let cloud = citytile::cloud::read_cloud(&input).unwrap();
    // --crop: nothing beyond the cloud's horizontal extent (faces are kept by centroid, so a
    // vertex may stick out by less than a cell).
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &cloud.points {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    assert!(mesh
        .vertices
        .iter()
        .all(|v| (0..2).all(|k| v[k] > lo[k] - 0.25 && v[k] < hi[k] + 0.25)));
    let g = TriangleGrid::new(&mesh);
    let d: Vec<f64> = cloud.points.iter().map(|p| g.distance(*p)).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    eprintln!(
        "c2m mean {mean:.4} over {} points, {} faces",
        d.len(),
        mesh.faces.len()
    );
    assert!(mean < 0.045, "cloud→mesh mean {mean}");
}

fn run(points: &[[f64; 3]], normals: Option<&[[f32; 3]]>) -> citytile::mesh::Mesh {
    let s = Settings {
        resolution: Resolution::CellSize(0.5),
        ..Settings::default()
    };
    let (mesh, _) = reconstruct(points, normals, &s).expect("defined result");
    assert!(mesh.all_finite());
    mesh
}

/// Empty, tiny, coplanar, collinear, duplicate and zero/NaN-normal input: a defined result
/// (possibly empty), never a panic or a hang.
#[test]
fn degenerate_inputs_give_defined_results() {
    assert!(run(&[], None).faces.is_empty());
    assert!(run(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], None)
        .faces
        .is_empty());
    let line: Vec<[f64; 3]> = (0..100).map(|i| [i as f64 * 0.1, 0.0, 0.0]).collect();
    assert!(
        run(&line, None).faces.is_empty(),
        "collinear points have no normals"
    );
    let dup = vec![[5.0, 5.0, 5.0]; 500];
    assert!(run(&dup, None).faces.is_empty());
    // A flat square: no hang, and inside the sampled square (away from where the surface bends
    // beyond the data) the vertices lie on z = 1 within a tenth of a cell.
    let mut plane = Vec::new();
    for i in 0..60 {
        for j in 0..60 {
            plane.push([i as f64 * 0.25, j as f64 * 0.25, 1.0]);
        }
    }
    let m = run(&plane, None);
    assert!(!m.faces.is_empty());
    let inner: Vec<&[f64; 3]> = m
        .vertices
        .iter()
        .filter(|v| {
            v[0] > 1.0 && v[0] < 13.75 && v[1] > 1.0 && v[1] < 13.75 && (v[2] - 1.0).abs() < 2.0
        })
        .collect();
    let worst = inner.iter().map(|v| (v[2] - 1.0).abs()).fold(0.0, f64::max);
    assert!(
        inner.len() > 300 && worst < 0.05,
        "plane off z = 1 by {worst}"
    );
    // Zero and NaN normals are skipped, not propagated.
    let n: Vec<[f32; 3]> = (0..plane.len())
        .map(|i| match i % 3 {
            0 => [0.0; 3],
            1 => [f32::NAN; 3],
            _ => [0.0, 0.0, 1.0],
        })
        .collect();
    assert!(!run(&plane, Some(&n)).faces.is_empty());
    let bad = vec![[f64::NAN, 0.0, 0.0]; 10];
    assert!(run(&bad, None).faces.is_empty());
}
