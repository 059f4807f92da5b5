//! `[lod] method = "extract"` on the six Montpellier LiDAR tiles: each tile's LOD proxy is its
//! own solution extracted on a grid twice as coarse (or more), stitched across tile borders
//! with the same seam mechanism as the tiles. The proxies meet without cracks, every LOD level
//! is crack-free on its own, skirts close the openings where a leaf meets a coarser node,
//! errors are measured, and switching to `simplify` keeps every solve (and then every cut
//! through the tree, any mix of levels, is crack-free).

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

/// The union of `files` (relative to `dir`) has no crack in the data and no edge with more than two faces
/// beyond `pinched` of them (simplification may pinch two sheets together, see `lod.rs`).
fn assert_crack_free(
    dir: &Path,
    files: &[String],
    what: &str,
    pinched: f64,
    footprint: &citytile::coverage::Footprint,
) {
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
    // Its only inner boundary is the rim where the surface ends beyond the data.
    let rim = inner_boundary_edges(&u);
    let cracks = common::cracks_in_data(&u, footprint, 0.6);
    eprintln!("{what}: {rim} rim edges, {cracks} within 0.6 m of a point");
    assert_eq!(cracks, 0, "{what} has cracks");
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
    let footprint =
        citytile::coverage::Footprint::new(common::data_footprint(&dir.path().join("data")));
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
    assert_crack_free(&build, &proxy_files, "the proxies", 0.0, &footprint);

    // The LOD stage uses them as they are (all within the budget), with a measured error,
    // but for the tile whose data ends 8.3 m short of its border: cropped to the data's
    // footprint like its leaf, its proxy is written anew.
    let lod = json(&build.join("lod/index.json"));
    let proxies = lod["proxies"].as_array().unwrap();
    assert_eq!(proxies.len(), 6);
    for p in proxies {
        let (file, key) = (p["file"].as_str().unwrap(), &p["key"]);
        let gap = key["i"] == 15410 && key["j"] == 125550;
        assert_eq!(file.starts_with("lod/"), gap, "{p}");
        assert!(gap || file.starts_with("meshes/proxy/"), "{p}");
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
        assert_crack_free(&build, &cut, &format!("level {level}"), pinched, &footprint);
    }

    // The tileset is built from them as usual.
    let tileset = json(&build.join("tileset.json"));
    assert_eq!(tileset["asset"]["version"], "1.1");

    // A leaf drawn beside a coarser neighbour: the skirts close the opening between their
    // borders.
    assert_skirts_close_the_transitions(&build, &lod);

    // Back to `simplify`: every solve is kept; only the stitch and the LOD run again.
    set_method(dir.path(), "simplify");
    let again: Value = serde_json::from_str(&ok(
        dir.path(),
        &["build", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    assert_eq!(again["mesh"]["meshed"], 0, "{}", again["mesh"]);
    assert_eq!(again["mesh"]["reused"], 6);
    // Every node keeps the full-resolution border: any mix of levels meets exactly.
    common::assert_every_cut_crack_free(&build, &footprint);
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

/// A mesh's own border planes: its bounds in x and y (a tile's border vertices lie on them).
fn planes_of(m: &Mesh) -> citytile::skirts::Planes {
    let (lo, hi) = m.bounds();
    [[lo[0], hi[0]], [lo[1], hi[1]]]
}

/// The faces of `m` with a vertex within `r` of `c` in x and y.
fn near(m: &Mesh, c: [f64; 3], r: f64) -> Mesh {
    let mut out = m.clone();
    let v = std::mem::take(&mut out.vertices);
    out.faces.retain(|f| {
        f.iter()
            .any(|&i| (0..2).all(|a| (v[i as usize][a] - c[a]).abs() < r))
    });
    out.vertices = v;
    out.compact();
    out
}

/// What each pixel of `view` sees through `parts` (mesh, whether it is a skirt): `true` where
/// it sees nothing or the back of a surface (a skirt is two-sided) — a hole.
fn holes(parts: &[(&Mesh, bool)], view: &citytile::texture::camera::View) -> Vec<bool> {
    use citytile::texture::render::{hit_position, visible_faces};
    let mut all = Mesh::default();
    let mut skirt = Vec::new();
    for (m, s) in parts {
        all.append(m);
        skirt.resize(all.faces.len(), *s);
    }
    let eye = view.pose.centre();
    visible_faces(&all, view)
        .iter()
        .map(|h| match h {
            None => true,
            Some(h) if skirt[h.face as usize] => false,
            Some(h) => {
                let n = all.face_cross(&all.faces[h.face as usize]);
                let p = hit_position(&all, h);
                (0..3).map(|a| n[a] * (eye[a] - p[a])).sum::<f64>() < 0.0
            }
        })
        .collect()
}

/// For every pair of neighbouring tiles and each way round (leaf A beside proxy B, proxy A
/// beside leaf B), oblique views from both sides at three places along the shared border
/// count *seam holes*: pixels that see a hole in the mixed cut but in neither the two leaves
/// nor the two proxies (which meet exactly). Without skirts there are some; with the skirts
/// of `lod/index.json`, none.
fn assert_skirts_close_the_transitions(build: &Path, lod: &Value) {
    use citytile::texture::camera::View;
    use citytile::texture::camera::{Camera, Model};
    use citytile::texture::views::look_at;
    let depth_of = |v: &Value| v["skirt"].as_f64().unwrap();
    // Per tile: key, leaf, proxy, skirt depth (the leaf's and the proxy's nodes').
    type Tile = ((i64, i64), Mesh, Mesh, f64);
    let mut tiles: Vec<Tile> = Vec::new();
    let proxies = lod["proxies"].as_array().unwrap();
    for n in lod["nodes"].as_array().unwrap() {
        if n["key"]["level"] != 0 {
            continue;
        }
        let p = proxies.iter().find(|p| p["key"] == n["key"]).unwrap();
        assert!(depth_of(n) > 0.0 && depth_of(n) == depth_of(p), "{n} {p}");
        let key = (
            n["key"]["i"].as_i64().unwrap(),
            n["key"]["j"].as_i64().unwrap(),
        );
        let leaf = read(&build.join(n["file"].as_str().unwrap()));
        let proxy = read(&build.join(p["file"].as_str().unwrap()));
        tiles.push((key, leaf, proxy, depth_of(n)));
    }
    let camera = Camera {
        model: Model::SimplePinhole {
            f: 500.0,
            cx: 100.0,
            cy: 100.0,
        },
        width: 200,
        height: 200,
    };
    let (mut open, mut closed, mut pairs) = (0usize, 0usize, 0usize);
    for (ka, la, pa, da) in &tiles {
        for (kb, lb, pb, db) in &tiles {
            // Each shared border once, B east or north of A.
            let axis = match (kb.0 - ka.0, kb.1 - ka.1) {
                (1, 0) => 0,
                (0, 1) => 1,
                _ => continue,
            };
            pairs += 1;
            let plane = planes_of(la)[axis][1];
            let other = planes_of(la)[1 - axis];
            let skirt = |m: &Mesh, d: f64| citytile::skirts::skirt(m, planes_of(m), d);
            let (sla, slb, spa, spb) = (
                skirt(la, *da),
                skirt(lb, *db),
                skirt(pa, *da),
                skirt(pb, *db),
            );
            for t in [0.25, 0.5, 0.75] {
                let mut c = [0.0; 3];
                c[axis] = plane;
                c[1 - axis] = other[0] + t * (other[1] - other[0]);
                let ground: Vec<f64> = near(la, c, 3.0).vertices.iter().map(|v| v[2]).collect();
                c[2] = ground.iter().sum::<f64>() / ground.len().max(1) as f64;
                let local = |m: &Mesh| near(m, c, 30.0);
                let (la, lb, pa, pb) = (local(la), local(lb), local(pa), local(pb));
                let (sla, slb, spa, spb) = (local(&sla), local(&slb), local(&spa), local(&spb));
                for side in [-1.0, 1.0] {
                    let mut eye = c;
                    eye[axis] += side * 40.0;
                    eye[2] += 40.0;
                    let view = View {
                        camera: camera.clone(),
                        pose: look_at(eye, c, [0.0, 0.0, 1.0]),
                    };
                    let fine = holes(&[(&la, false), (&lb, false)], &view);
                    let coarse = holes(&[(&pa, false), (&pb, false)], &view);
                    let seam = |mixed: Vec<bool>| {
                        (0..mixed.len())
                            .filter(|&k| mixed[k] && !fine[k] && !coarse[k])
                            .count()
                    };
                    open += seam(holes(&[(&la, false), (&pb, false)], &view));
                    open += seam(holes(&[(&pa, false), (&lb, false)], &view));
                    closed += seam(holes(
                        &[(&la, false), (&sla, true), (&pb, false), (&spb, true)],
                        &view,
                    ));
                    closed += seam(holes(
                        &[(&pa, false), (&spa, true), (&lb, false), (&slb, true)],
                        &view,
                    ));
                }
            }
        }
    }
    eprintln!("{pairs} shared borders: {open} seam-hole pixels without skirts, {closed} with");
    assert_eq!(pairs, 7);
    assert!(
        open > 0,
        "no transition gap to close: the test sees nothing"
    );
    assert_eq!(closed, 0, "the skirts leave {closed} seam-hole pixels");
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
