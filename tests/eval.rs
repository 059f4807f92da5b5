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
