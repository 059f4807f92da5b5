//! `citytile eval` against an independent implementation (Open3D's RaycastingScene, installed
//! by `tools/setup.sh --tests` in tools/data/venv) on the synthetic city's exact surface and
//! its noisy samples.

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;
mod common;

use std::io::Write;
use std::path::Path;

#[test]
fn distances_agree_with_open3d() {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/data/venv/bin/python");
    assert!(
        py.is_file(),
        "the Open3D test environment is missing at {}; run `bash tools/setup.sh --tests`",
        py.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let c = city::City::new(3, 60.0);
    let (tv, tf) = c.truth(0.5);
    let truth = citytile::mesh::Mesh {
        vertices: tv,
        faces: tf,
        density: None,
    };
    let mesh = dir.path().join("truth.ply");
    let mut b = Vec::new();
    citytile::mesh::ply::write(&mut b, &truth, "truth").unwrap();
    std::fs::write(&mesh, b).unwrap();
    let samples = c.sample(4.0, 0.1, 0.01, 0.15, 9);
    let cloud = dir.path().join("cloud.ply");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&cloud).unwrap());
    write!(
        w,
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nend_header\n",
        samples.len()
    )
    .unwrap();
    for s in &samples {
        writeln!(w, "{} {} {}", s.0[0], s.0[1], s.0[2]).unwrap();
    }
    drop(w);
    let ours: serde_json::Value = serde_json::from_str(&common::ok(
        dir.path(),
        &[
            "--json",
            "eval",
            "--mesh",
            "truth.ply",
            "--cloud",
            "cloud.ply",
        ],
    ))
    .unwrap();
    let out = common::succeed(
        std::process::Command::new(&py)
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/eval_crosscheck.py"))
            .arg(&mesh)
            .arg(&cloud),
    );
    let theirs: serde_json::Value = serde_json::from_slice(&out).unwrap();
    eprintln!("citytile {ours}\nOpen3D {theirs}");
    assert_eq!(ours["points"], theirs["points"]);
    assert_eq!(ours["faces"], theirs["faces"]);
    for (a, b) in [
        ("c2m_mean", "mean"),
        ("c2m_median", "median"),
        ("c2m_max", "max"),
        ("c2m_rmse", "rmse"),
    ] {
        let (x, y) = (ours[a].as_f64().unwrap(), theirs[b].as_f64().unwrap());
        assert!((x - y).abs() < 1e-4, "{a}: citytile {x}, Open3D {y}");
    }
    // The noise is 0.1 m and 1% outliers: the mean sits near the noise's mean absolute value.
    let m = ours["c2m_mean"].as_f64().unwrap();
    assert!((0.05..0.3).contains(&m), "{m}");
}

/// `eval region.toml` on the Montpellier build: every stored point is scored once, in the one
/// tile whose core holds it; the city's figures follow from the tiles'; one role, `lidar`.
#[test]
fn eval_region_scores_every_tile_and_the_city() {
    let dir = common::montpellier_copy();
    // Before a build there is nothing to evaluate: a clear error, not a panic.
    let out = common::citytile(dir.path(), &["eval", "region.toml"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() == Some(3) && err.contains("run `citytile build` first"),
        "{:?} {err}",
        out.status.code()
    );
    common::ok(dir.path(), &["--quiet", "build", "region.toml"]);
    let text = common::ok(dir.path(), &["--json", "eval", "region.toml"]);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let tiles = v["tiles"].as_array().unwrap();
    assert_eq!(tiles.len(), 6, "{v}");
    let n: u64 = tiles.iter().map(|t| t["points"].as_u64().unwrap()).sum();
    // The fixture's 405,937 points, each in exactly one core (cores are half-open).
    assert_eq!(n, 405_937);
    let city = &v["city"];
    assert_eq!(city["points"].as_u64(), Some(n), "{city}");
    let weighted = |k: &str| {
        tiles
            .iter()
            .map(|t| t[k].as_f64().unwrap() * t["points"].as_f64().unwrap())
            .sum::<f64>()
            / n as f64
    };
    let mean = city["c2m"]["mean"].as_f64().unwrap();
    assert!((weighted("c2m_mean") - mean).abs() < 1e-9, "{city}");
    let max = tiles
        .iter()
        .map(|t| t["c2m_max"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(city["c2m"]["max"].as_f64(), Some(max));
    // Real LiDAR with trees and façades: the surface classes' points lie a few centimetres
    // from the surface on average (the single-tile reference run measured 0.025 m), never
    // metres; vegetation, withheld from the surface by `[classes]`, lies metres off; the
    // stitched tiles are manifold.
    assert!(mean > 0.005, "{city}");
    let surface = city["surface_c2m"]["mean"].as_f64().unwrap();
    assert!(surface > 0.005 && surface < 0.1, "{city}");
    let high_vegetation = city["classes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["class"] == 5)
        .unwrap();
    assert_eq!(high_vegetation["role"], "vegetation");
    assert!(
        high_vegetation["c2m"]["mean"].as_f64().unwrap() > 1.0,
        "{city}"
    );
    let med = city["c2m"]["median"].as_f64().unwrap();
    assert!(med > 0.0 && med <= city["c2m"]["p95"].as_f64().unwrap());
    assert_eq!(city["non_manifold_edges"].as_u64(), Some(0), "{city}");
    let faces: u64 = tiles.iter().map(|t| t["faces"].as_u64().unwrap()).sum();
    assert_eq!(city["faces"].as_u64(), Some(faces));
    let roles = city["roles"].as_array().unwrap();
    assert_eq!(roles.len(), 1, "{city}");
    assert_eq!(roles[0]["role"], "lidar");
    assert_eq!(roles[0]["points"].as_u64(), Some(n));
    assert!((roles[0]["c2m"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
    // The same figures are kept in the build folder.
    let saved: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("build/eval.json")).unwrap())
            .unwrap();
    assert_eq!(saved["city"], v["city"]);
}
