//! Published leaves on the Montpellier example (six 50 m IGN LiDAR HD tiles, default
//! settings): each stitched tile is simplified to `[mesh] simplify_error` (vegetation to
//! `vegetation_error`) with its border locked, and that is what the tileset publishes. The
//! streamable-weight targets hold: at most 20 triangles and 300 MB of leaf GLB per km² of
//! region, ground and building points (ASPRS 2 and 6) within 0.028 m of the published surface
//! on average; every leaf keeps its tile's border vertices bit for bit, the leaves' union is
//! crack-free and edge-manifold, and the output does not depend on the thread count.

mod common;

use citytile::mesh::Mesh;
use common::{inner_boundary_edges, ok, union};
use serde_json::Value;
use std::path::Path;

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn read(path: &Path) -> Mesh {
    citytile::mesh::ply::read(std::fs::File::open(path).unwrap()).unwrap()
}

/// The vertices of `m` on the border planes of `tile` (its own bounds: the tile's border
/// vertices lie on them, bit for bit), as bits, sorted.
fn border_bits(m: &Mesh, tile: &Mesh) -> Vec<[u64; 3]> {
    let (lo, hi) = tile.bounds();
    let mut v: Vec<[u64; 3]> = m
        .vertices
        .iter()
        .filter(|p| p[0] == lo[0] || p[0] == hi[0] || p[1] == lo[1] || p[1] == hi[1])
        .map(|p| p.map(f64::to_bits))
        .collect();
    v.sort_unstable();
    v
}

/// The leaf GLB files the tileset references.
fn leaf_glbs(build: &Path) -> Vec<std::path::PathBuf> {
    fn walk(t: &Value, out: &mut Vec<String>) {
        if let Some(u) = t["content"]["uri"].as_str() {
            out.push(u.to_string());
        }
        for c in t["children"].as_array().into_iter().flatten() {
            walk(c, out);
        }
    }
    let mut uris = Vec::new();
    walk(&json(&build.join("tileset.json"))["root"], &mut uris);
    uris.sort();
    uris.dedup();
    uris.into_iter()
        .filter(|u| u.starts_with("tiles/0_"))
        .map(|u| build.join(u))
        .collect()
}

#[test]
fn montpellier_leaves_are_light_close_and_crack_free() {
    let dir = common::montpellier_copy();
    let summary: Value = serde_json::from_str(&ok(
        dir.path(),
        &["build", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    let build = dir.path().join("build");
    let area_km2 = 6.0 * 50.0 * 50.0 / 1e6;

    // Much lighter than the stitched tiles.
    let l = &summary["lod"];
    let (stitched, published) = (
        l["leaf_faces"][0].as_f64().unwrap(),
        l["leaf_faces"][1].as_f64().unwrap(),
    );
    eprintln!("leaves: {stitched} → {published} faces, {}", l);
    assert!(published * 5.0 < stitched, "{l}");
    assert_eq!(l["leaves_built"], 6);

    // The trees: a vegetation layer of closed low-poly crowns, close to their points.
    let (trees, tree_faces) = (
        l["trees"].as_u64().unwrap(),
        l["tree_faces"].as_u64().unwrap(),
    );
    assert!(trees >= 100, "{l}");
    assert_eq!(
        tree_faces,
        trees * citytile::trees::TRIANGLES_PER_TREE as u64
    );
    let crown = l["crown_distance"].as_f64().unwrap();
    assert!(crown > 0.0 && crown < 1.0, "crown to points {crown} m");

    // What the tileset publishes: triangles and bytes per km² of region.
    let glbs = leaf_glbs(&build);
    assert_eq!(glbs.len(), 6);
    common::validate_glbs(&glbs.iter().map(|p| p.as_path()).collect::<Vec<_>>());
    // Each leaf draws its trees as a second primitive, named by its layer.
    let mut drawn = 0;
    for p in &glbs {
        let g = gltf::Gltf::from_slice_without_validation(&std::fs::read(p).unwrap()).unwrap();
        let prims: Vec<_> = g.meshes().next().unwrap().primitives().collect();
        if let Some(t) = prims.get(1) {
            let extras = t.extras().as_ref().unwrap().get().to_string();
            assert!(extras.contains("vegetation"), "{extras}");
            drawn += t.indices().unwrap().count() / 3;
        }
    }
    assert_eq!(drawn as u64, tree_faces);

    // Classes a client can style and pick: every vertex carries its nearest surface point's
    // class as a feature ID, named in the GLB's property table; its colour is that class's
    // plain colour (the fixture's points have no RGB), with nothing of the height or the
    // lighting baked in; the trees are high vegetation, green.
    let mut heights: std::collections::BTreeMap<u8, Vec<f64>> = Default::default();
    for p in &glbs {
        let c = common::glb_classes(p, 0);
        for (code, name) in &c.rows {
            assert_eq!(name, &citytile::vertex_classes::class_name(*code));
        }
        for &(h, code, colour) in &c.vertices {
            assert_eq!(
                colour,
                citytile::vertex_classes::class_colour(code),
                "{code}"
            );
            heights.entry(code).or_default().push(h);
        }
        let t = common::glb_classes(p, 1);
        assert!(t
            .vertices
            .iter()
            .all(|v| v.1 == 5 && v.2 == citytile::vertex_classes::TREE_COLOUR));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let counts: Vec<(u8, usize)> = heights.iter().map(|(c, v)| (*c, v.len())).collect();
    eprintln!("vertices by class: {counts:?}");
    let ground = median(heights.get_mut(&2).unwrap());
    let building = median(heights.get_mut(&6).unwrap());
    assert!(
        building > ground + 5.0,
        "building {building} m, ground {ground} m"
    );
    assert!(
        heights[&2].len() > 10_000 && heights[&6].len() > 10_000,
        "{counts:?}"
    );
    let tiles: Vec<(String, Mesh)> = glbs
        .iter()
        .map(|p| {
            let m = citytile::mesh_file::read_mesh_file(p).unwrap();
            (p.display().to_string(), m)
        })
        .collect();
    let triangles: usize = tiles.iter().map(|(_, m)| m.faces.len()).sum();
    // The GLBs hold the published leaves less the slivers between vertex pairs closer than
    // the 16-bit step (they share one quantized position; measured: 235 of 187,562).
    assert!(
        triangles as f64 <= published && triangles as f64 >= published * 0.998,
        "the GLBs hold the published leaves: {triangles} of {published} triangles"
    );
    for (name, m) in &tiles {
        let t = m.topology();
        assert_eq!(t.non_manifold_edges, 0, "{name}: {t:?}");
    }
    let bytes: u64 = glbs.iter().map(|p| p.metadata().unwrap().len()).sum();
    let (per_m2, mb_per_km2) = (
        triangles as f64 / (area_km2 * 1e6),
        bytes as f64 / 1e6 / area_km2,
    );
    eprintln!("{per_m2:.1} triangles/m², {mb_per_km2:.0} MB/km² of leaf GLB");
    assert!(per_m2 <= 20.0, "{per_m2} triangles per m²");
    assert!(mb_per_km2 <= 300.0, "{mb_per_km2} MB per km²");

    // Every leaf keeps its tile's border vertices bit for bit; the leaves' union has no crack
    // and no edge of more than two faces.
    let lod = json(&build.join("lod/index.json"));
    let mut leaves = Vec::new();
    // The data's footprint: every stored point, in 1 m buckets.
    let points = common::data_footprint(&dir.path().join("data"));
    let mut buckets: std::collections::HashMap<[i64; 2], Vec<[f64; 2]>> = Default::default();
    for p in &points {
        buckets
            .entry(p.map(|c| c.floor() as i64))
            .or_default()
            .push(*p);
    }
    // Whether a point lies within `r` of `c` (r ≤ 1.5 m); the default reach is 1 m (half
    // of 8 cells of 0.25 m).
    let covered_within = |c: [f64; 2], r: f64| {
        let b = c.map(|x| x.floor() as i64);
        (-1..=1).any(|dj| {
            (-1..=1).any(|di| {
                buckets.get(&[b[0] + di, b[1] + dj]).is_some_and(|v| {
                    v.iter()
                        .any(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) <= r * r)
                })
            })
        })
    };
    let covered = |c: [f64; 2]| covered_within(c, 1.0);
    let centroid = |m: &Mesh, f: &[u32; 3]| -> [f64; 2] {
        let s = f.iter().fold([0.0; 2], |a, &v| {
            let p = m.vertices[v as usize];
            [a[0] + p[0], a[1] + p[1]]
        });
        s.map(|x| x / 3.0)
    };
    let footprint = citytile::coverage::Footprint::new(points.iter().copied());
    let mut beyond = 0;
    for n in lod["nodes"].as_array().unwrap() {
        if n["key"]["level"] != 0 {
            continue;
        }
        let leaf = read(&build.join(n["file"].as_str().unwrap()));
        let key = format!("{}_{}", n["key"]["i"], n["key"]["j"]);
        let tile = read(&build.join(format!("meshes/{key}.ply.zst")));
        let (kept, all) = (border_bits(&leaf, &tile), border_bits(&tile, &tile));
        assert!(kept.iter().all(|b| all.binary_search(b).is_ok()), "{key}");
        let t = leaf.topology();
        assert_eq!(
            (t.non_manifold_edges, t.misoriented_edges),
            (0, 0),
            "{key}: {t:?}"
        );
        // No surface beyond the data: the stitched tile's faces with no point within the
        // reach of their centroid (horizontally) are gone, so every published vertex (one of
        // the kept faces', cells of 0.25 m) has a point within the reach and a cell diagonal.
        assert!(
            leaf.vertices
                .iter()
                .all(|v| covered_within([v[0], v[1]], 1.0 + 0.36)),
            "{key}"
        );
        let extrapolated = tile.faces.iter().filter(|f| !covered(centroid(&tile, f)));
        let extrapolated = extrapolated.count();
        assert_eq!(
            n["cropped_faces"].as_u64(),
            Some(extrapolated as u64),
            "{key}"
        );
        beyond += extrapolated;
        // The simplified leaf keeps the topology of the tile less those faces; the published
        // one is it less whole pieces (floating clutter), which takes no border vertex its
        // neighbour keeps.
        let simplified = read(&build.join(format!("lod/simplified_0_{key}.ply.zst")));
        let mut cropped = tile.clone();
        citytile::coverage::crop_to_footprint(&mut cropped, &footprint, 1.0);
        assert_eq!(
            cropped.faces.len(),
            tile.faces.len() - extrapolated,
            "{key}"
        );
        let (s, tt) = (simplified.topology(), cropped.topology());
        assert_eq!(s.boundary_edges, tt.boundary_edges, "{key}: no hole opened");
        assert_eq!(s.euler, tt.euler, "{key}: topology kept");
        assert!(t.components <= s.components, "{key}");
        let e = n["simplification"].as_f64().unwrap();
        assert!(e > 0.0 && e < 1.0, "{key}: measured deviation {e}");
        leaves.push((key, leaf));
    }
    // The fixture's first file ends 8.3 m short of its tile's east border.
    eprintln!("{beyond} stitched faces beyond the data");
    assert!(beyond > 10_000, "{beyond}");
    assert_eq!(l["cropped_faces"].as_u64(), Some(beyond as u64));
    let u = union(&leaves);
    let topo = u.topology();
    // The leaves meet without a crack; their only inner boundary is the rim of the data gap.
    let rim = inner_boundary_edges(&u);
    let cracks = common::cracks_in_data(&u, &footprint, 0.6);
    eprintln!("{rim} rim edges, {cracks} within 0.6 m of a point");
    assert!(rim > 50, "{rim}");
    assert_eq!(cracks, 0, "cracks between leaves");
    assert_eq!(
        (topo.non_manifold_edges, topo.misoriented_edges),
        (0, 0),
        "{topo:?}"
    );

    // Ground and building points against the published leaves (read back from the tileset).
    let mut xyz = String::new();
    for e in std::fs::read_dir(dir.path().join("data")).unwrap() {
        for (x, y, z, c) in common::read_las(&e.unwrap().path()) {
            if c == 2 || c == 6 {
                xyz.push_str(&format!("{x:.3} {y:.3} {z:.3}\n"));
            }
        }
    }
    std::fs::write(dir.path().join("ground_buildings.xyz"), xyz).unwrap();
    let eval: Value = serde_json::from_str(&ok(
        dir.path(),
        &[
            "eval",
            "--mesh",
            "build/tileset.json",
            "--cloud",
            "ground_buildings.xyz",
            "--json",
            "--quiet",
        ],
    ))
    .unwrap();
    eprintln!("classes 2 and 6 → published leaves: {eval}");
    assert_eq!(eval["faces"].as_f64().unwrap(), triangles as f64);
    // No hole but the data gap's rim (checked above: no boundary within the data), and no
    // edge of more than two faces, in what a client draws.
    assert!(eval["holes"].as_u64().unwrap() <= 2, "{eval}");
    assert_eq!(eval["non_manifold_edges"].as_u64(), Some(0), "{eval}");
    let c2m = eval["c2m_mean"].as_f64().unwrap();
    assert!(c2m <= 0.028, "cloud→mesh mean {c2m}");

    // `eval region.toml` scores what is published.
    let region: Value = serde_json::from_str(&ok(
        dir.path(),
        &["eval", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    assert_eq!(region["city"]["faces"].as_f64().unwrap(), published);
    // Per layer (the paper's Table I on the layered city): surface classes against the
    // surface, vegetation against the nearer of the surface and the trees, which brings the
    // high vegetation far closer than the surface alone does.
    let city = &region["city"];
    let [surface_points, vegetation_points] =
        [0, 1].map(|i| city["layer_points"][i].as_u64().unwrap());
    let veg = city["vegetation_c2m"]["mean"].as_f64().unwrap();
    let high = city["classes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["class"] == 5)
        .unwrap();
    let high_to_surface = high["c2m"]["mean"].as_f64().unwrap();
    eprintln!(
        "layers: surface {surface_points} points {}, vegetation {vegetation_points} points {veg}          (high vegetation to the surface alone {high_to_surface})",
        city["surface_c2m"]
    );
    assert!(
        surface_points > 200_000 && vegetation_points > 20_000,
        "{city}"
    );
    assert!(
        city["surface_c2m"]["mean"].as_f64().unwrap() < 0.03,
        "{city}"
    );
    assert!(
        veg < 0.6 && veg * 3.0 < high_to_surface,
        "{veg} {high_to_surface}"
    );
    // No clutter on the surface: one main piece, nothing hanging in the air (the last sheet
    // on clutter alone went with the surface-class support rule), and almost every face in
    // the main piece.
    let city = &region["city"];
    eprintln!(
        "pieces {} floating {} faces outside the largest {}",
        city["pieces"], city["floating_pieces"], city["faces_outside_largest"]
    );
    assert_eq!(city["floating_pieces"].as_u64(), Some(0), "{city}");
    assert!(city["faces_outside_largest"].as_f64().unwrap() < 0.05 * published);
    assert_eq!(
        l["pieces_removed"].as_u64().unwrap() + city["pieces"].as_u64().unwrap(),
        l["pieces"].as_u64().unwrap()
    );

    // Continuous shading: a vertex two leaves share has the same normal in both, bit for bit.
    // A GLB's vertices are its leaf's, in order; the leaf's f64 positions tell which are shared
    // (16-bit positions alone would also pair the rare distinct vertices closer than a step).
    let mut at: std::collections::HashMap<[u64; 3], (usize, [u32; 3])> = Default::default();
    let mut shared = 0;
    for (g, path) in glbs.iter().enumerate() {
        let name = path.file_name().unwrap().to_string_lossy();
        let stem = name.split('-').next().unwrap();
        let leaf = read(&build.join(format!("lod/leaf_{stem}.ply.zst")));
        let vertices = common::glb_positions_normals(path);
        assert_eq!(vertices.len(), leaf.vertices.len(), "{name}");
        for (p, (_, n)) in leaf.vertices.iter().zip(vertices) {
            let (k, bits) = (p.map(f64::to_bits), n.map(f32::to_bits));
            match at.get(&k) {
                Some(&(h, other)) if h != g => {
                    assert_eq!(
                        bits,
                        other,
                        "normal at {p:?} in {} and {}",
                        glbs[h].display(),
                        path.display()
                    );
                    shared += 1;
                }
                _ => {
                    at.insert(k, (g, bits));
                }
            }
        }
    }
    eprintln!("{shared} shared border vertices with equal normals");
    assert!(shared > 1000, "{shared}");

    // One thread gives the same leaves, byte for byte.
    let again = common::montpellier_copy();
    ok(
        again.path(),
        &["build", "region.toml", "--quiet", "--threads", "1"],
    );
    for n in lod["nodes"].as_array().unwrap() {
        let f = n["file"].as_str().unwrap();
        assert_eq!(
            std::fs::read(build.join(f)).unwrap(),
            std::fs::read(again.path().join("build").join(f)).unwrap(),
            "{f}"
        );
    }
}
