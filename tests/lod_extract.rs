//! `[lod] method = "extract"` on the six Montpellier LiDAR tiles: each tile's LOD proxy is its
//! own solution extracted on a grid twice as coarse (or more), stitched across tile borders
//! with the same seam mechanism as the tiles. The proxies meet without cracks, every LOD level
//! is crack-free on its own, errors are measured, and switching back to `simplify` keeps every
//! solve.

mod common;

use citytile::mesh::Mesh;
use common::{inner_boundary_edges, ok, union};
use serde_json::Value;
use std::collections::HashMap;
use std::path::Path;

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn read(path: &Path) -> Mesh {
    citytile::mesh::ply::read(std::fs::File::open(path).unwrap()).unwrap()
}

/// The union of `files` (relative to `dir`) has no crack and no edge with more than two faces
/// beyond `pinched` of them (simplification may pinch two sheets together, see `lod.rs`).
fn assert_crack_free(dir: &Path, files: &[String], what: &str, pinched: f64) {
    let meshes: Vec<(String, Mesh)> = files
        .iter()
        .map(|f| (f.clone(), read(&dir.join(f))))
        .collect();
    let u = union(&meshes);
    let topo = u.topology();
    eprintln!(
        "{what}: {} meshes, {} faces, {topo:?}",
        files.len(),
        u.faces.len()
    );
    assert_eq!(inner_boundary_edges(&u), 0, "{what} has cracks");
    assert_eq!(topo.misoriented_edges, 0, "{what}: {topo:?}");
    assert!(
        topo.non_manifold_edges as f64 <= pinched * u.faces.len() as f64,
        "{what}: {topo:?}"
    );
}

fn set_method(dir: &Path, method: &str) {
    let path = dir.join("region.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let base = text.split("\n[lod]").next().unwrap().to_string();
    std::fs::write(&path, format!("{base}\n[lod]\nmethod = \"{method}\"\n")).unwrap();
}

#[test]
fn extracted_proxies_meet_and_every_level_is_crack_free() {
    let dir = common::montpellier_copy();
    set_method(dir.path(), "extract");
    let summary: Value = serde_json::from_str(&ok(
        dir.path(),
        &["build", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    let build = dir.path().join("build");
    let meshes = json(&build.join("meshes/index.json"));
    let tiles = meshes["tiles"].as_array().unwrap();
    assert_eq!(tiles.len(), 6);
    let p = &summary["mesh"]["proxy_seconds"];
    assert!(
        p[0].as_f64().unwrap() > 0.0 && p[1].as_f64().unwrap() > 0.0,
        "{p}"
    );

    // Every tile has a proxy from the mesh stage, at most a third of its faces (one level
    // coarser: about a quarter).
    let mut proxy_files = Vec::new();
    for t in tiles {
        let (file, faces) = (
            t["proxy"][0].as_str().unwrap(),
            t["proxy"][1].as_u64().unwrap(),
        );
        assert!(file.starts_with("proxy/"), "{file}");
        let leaf = t["faces"].as_u64().unwrap();
        assert!(
            faces > 1000 && 3 * faces < leaf,
            "{file}: {faces} of {leaf}"
        );
        proxy_files.push(format!("meshes/{file}"));
    }
    // The proxies meet across the tile borders exactly, as the tiles do: their union is one
    // edge-manifold surface with a boundary only on the region's edge.
    assert_crack_free(&build, &proxy_files, "the proxies", 0.0);

    // The LOD stage uses them as they are (all within the budget), with a measured error.
    let lod = json(&build.join("lod/index.json"));
    let proxies = lod["proxies"].as_array().unwrap();
    assert_eq!(proxies.len(), 6);
    for p in proxies {
        assert!(
            p["file"].as_str().unwrap().starts_with("meshes/proxy/"),
            "{p}"
        );
        let e = p["error"].as_f64().unwrap();
        assert!(e > 0.0 && e < 20.0, "{p}");
    }
    assert_eq!(summary["lod"]["proxies_built"], 6);

    // Every level on its own: the nodes of level L and the lower nodes that went up alone.
    let nodes: Vec<&Value> = lod["nodes"].as_array().unwrap().iter().collect();
    let mut parent_level: HashMap<String, u64> = HashMap::new();
    for n in &nodes {
        for c in n["children"].as_array().unwrap() {
            parent_level.insert(c.to_string(), n["key"]["level"].as_u64().unwrap());
        }
    }
    let top = nodes
        .iter()
        .map(|n| n["key"]["level"].as_u64().unwrap())
        .max()
        .unwrap();
    assert!(top >= 2, "{top} levels");
    for level in 0..=top {
        let cut: Vec<String> = nodes
            .iter()
            .filter(|n| {
                let l = n["key"]["level"].as_u64().unwrap();
                l <= level
                    && parent_level
                        .get(&n["key"].to_string())
                        .is_none_or(|&p| p > level)
            })
            .map(|n| n["file"].as_str().unwrap().to_string())
            .collect();
        let pinched = if level == 0 { 0.0 } else { 0.01 };
        assert_crack_free(&build, &cut, &format!("level {level}"), pinched);
    }

    // The tileset is built from them as usual.
    let tileset = json(&build.join("tileset.json"));
    assert_eq!(tileset["asset"]["version"], "1.1");

    // Back to `simplify`: every solve is kept; only the stitch and the LOD run again.
    set_method(dir.path(), "simplify");
    let again: Value = serde_json::from_str(&ok(
        dir.path(),
        &["build", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    assert_eq!(again["mesh"]["meshed"], 0, "{}", again["mesh"]);
    assert_eq!(again["mesh"]["reused"], 6);
    let lod = json(&build.join("lod/index.json"));
    assert!(lod["proxies"]
        .as_array()
        .unwrap()
        .iter()
        .all(|p| !p["file"].as_str().unwrap().starts_with("meshes/proxy/")));
    assert!(!build.join("meshes/proxy").read_dir().unwrap().any(|e| e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".ply.zst")));
}

/// An unknown method is refused with the key's place and the choices.
#[test]
fn an_unknown_method_is_refused() {
    let dir = common::montpellier_copy();
    set_method(dir.path(), "coarsen");
    let err = common::bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        err.contains("region.toml") && err.contains("method") && err.contains("\"extract\""),
        "{err}"
    );
}
