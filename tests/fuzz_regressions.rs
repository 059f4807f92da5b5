//! Replays every input the fuzz targets keep (`fuzz/corpus/<target>/`: seeds and what the
//! fuzzer found interesting; `fuzz/regressions/<target>/`: every crash it found, fixed since)
//! through the same harness on stable. Each must end without a panic; the GLB inputs must
//! also round-trip.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::Path;

fn replay(target: &str, run: fn(&[u8])) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut n = 0;
    for dir in ["corpus", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
            continue;
        };
        let mut files: Vec<_> = entries.flatten().map(|e| e.path()).collect();
        files.sort();
        for f in files {
            let data = std::fs::read(&f).unwrap();
            // On a thread with citytile's decoder stack, as the build runs it.
            let r = std::thread::Builder::new()
                .stack_size(citytile::cloud::las::DECODER_STACK)
                .spawn(move || {
                    run(&data);
                    harness::remove_scratch();
                })
                .unwrap()
                .join();
            assert!(r.is_ok(), "{target}: {} panics", f.display());
            n += 1;
        }
    }
    assert!(
        n > 0,
        "{target}: no inputs under fuzz/corpus or fuzz/regressions"
    );
}

#[test]
fn las_inputs() {
    replay("las", harness::las);
}

#[test]
fn ply_inputs() {
    replay("ply", harness::ply);
}

#[test]
fn xyz_inputs() {
    replay("xyz", harness::xyz);
}

#[test]
fn colmap_inputs() {
    replay("colmap", harness::colmap);
}

#[test]
fn cameras_inputs() {
    replay("cameras", harness::cameras);
}

#[test]
fn region_inputs() {
    replay("region", harness::region);
}

#[test]
fn glb_inputs() {
    replay("glb", harness::glb);
}

/// The seeds are valid inputs, so fuzzing starts deep in each reader: every LAS/LAZ seed (point
/// formats 0–10) reads its six points, and the region seeds pass the schema.
#[test]
fn seeds_are_valid_inputs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    for format in 0..=10 {
        for ext in ["las", "laz"] {
            let p = root.join(format!("las/fmt{format}.{ext}"));
            let cloud = citytile::cloud::read_cloud(&p).unwrap();
            assert_eq!(cloud.points.len(), 6, "{}", p.display());
        }
    }
    for name in ["ascii_normals.ply", "binary_faces.ply", "binary_be.ply"] {
        let cloud = citytile::cloud::read_cloud(&root.join("ply").join(name)).unwrap();
        assert!(cloud.points.len() >= 2, "{name}");
    }
    for name in ["json_matrix", "json_opk", "csv_opk", "csv_matrix"] {
        let data = std::fs::read(root.join("cameras").join(name)).unwrap();
        let ext = if data[0].is_multiple_of(2) {
            "json"
        } else {
            "csv"
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(format!("c.{ext}"));
        std::fs::write(&p, &data[1..]).unwrap();
        let views = citytile::texture::orientations::read_orientations(&p).unwrap();
        assert_eq!(views.len(), 2, "{name}");
    }
    for name in ["bbox.toml", "full.toml", "montpellier.toml", "texture.toml"] {
        let p = root.join("region").join(name);
        let text = std::fs::read_to_string(&p).unwrap();
        let region = citytile::config::load_str(&p, text).unwrap();
        citytile::stages::lod::LodOptions::from_region(&region).unwrap();
    }
}
