//! Crack-free seams: tiles built separately meet exactly (synthetic city in 3×3 tiles, the six
//! Montpellier tiles), and the stitched city matches one un-tiled reconstruction.

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;
mod common;

use citytile::mesh::distance::TriangleGrid;
use citytile::mesh::Mesh;
use common::{boundary_edges, ok, union, write_las, write_region, P};
use std::collections::{BTreeSet, HashMap};

use std::path::Path;

/// The tiles' meshes from `meshes/index.json`, by key.
fn tile_meshes(meshes: &Path) -> Vec<(String, Mesh)> {
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(meshes.join("index.json")).unwrap()).unwrap();
    index["tiles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let f = std::fs::File::open(meshes.join(t["file"].as_str().unwrap())).unwrap();
            (
                t["key"].as_str().unwrap().to_string(),
                citytile::mesh::ply::read(f).unwrap(),
            )
        })
        .collect()
}

/// The distinct height ranges (first world z node, nodes per column) the tiles of a build
/// solved over, from their border files: more than one means the seams joined columns of
/// different heights.
fn height_ranges(meshes: &Path) -> BTreeSet<(i64, u32)> {
    std::fs::read_dir(meshes.join("parts"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "border"))
        .map(|p| {
            let b = citytile::seams::Border::decode(&std::fs::read(&p).unwrap()).unwrap();
            (b.z0, b.nz)
        })
        .collect()
}

/// Checks that the union of the tiles is crack-free: edge-manifold, consistently oriented,
/// its only boundary on the outer border `[x0, x1] × [y0, y1]`, and each shared border's
/// vertices bit-identical in both tiles. Returns the union.
fn assert_crack_free(
    tiles: &[(String, Mesh)],
    outer: [f64; 4],
    tile: f64,
    origin: [f64; 2],
) -> Mesh {
    let u = union(tiles);
    let topo = u.topology();
    assert_eq!(
        (topo.non_manifold_edges, topo.misoriented_edges),
        (0, 0),
        "{topo:?}"
    );
    let on_outer =
        |p: [f64; 3]| p[0] == outer[0] || p[0] == outer[2] || p[1] == outer[1] || p[1] == outer[3];
    let b = boundary_edges(&u);
    let inner: Vec<_> = b
        .iter()
        .filter(|e| !(on_outer(u.vertices[e[0] as usize]) && on_outer(u.vertices[e[1] as usize])))
        .map(|e| (u.vertices[e[0] as usize], u.vertices[e[1] as usize]))
        .collect();
    assert!(
        inner.is_empty(),
        "{} boundary edges inside the region (of {}), e.g. {:?}",
        inner.len(),
        b.len(),
        &inner[..inner.len().min(4)]
    );
    // Shared borders: the vertices on x = border (or y = border) are the same set in both.
    let key = |k: &str| -> (i64, i64) {
        let (i, j) = k.split_once('_').unwrap();
        (i.parse().unwrap(), j.parse().unwrap())
    };
    let by_key: HashMap<(i64, i64), &Mesh> = tiles.iter().map(|(k, m)| (key(k), m)).collect();
    let mut shared = 0;
    for (&(i, j), a) in &by_key {
        for (axis, n) in [(0usize, (i + 1, j)), (1, (i, j + 1))] {
            let Some(b) = by_key.get(&n) else { continue };
            let plane = origin[axis] + (if axis == 0 { i + 1 } else { j + 1 }) as f64 * tile;
            let on = |m: &Mesh| -> BTreeSet<[u64; 3]> {
                m.vertices
                    .iter()
                    .filter(|v| v[axis] == plane)
                    .map(|v| v.map(f64::to_bits))
                    .collect()
            };
            let (va, vb) = (on(a), on(b));
            assert!(
                va.len() > 10,
                "tile ({i}, {j}) has {} vertices on its border",
                va.len()
            );
            assert_eq!(va, vb, "border between ({i}, {j}) and {n:?}");
            shared += 1;
        }
    }
    assert!(shared > 0);
    u
}

/// A 120 m synthetic city (offset to Lambert-93-sized coordinates) in 3×3 tiles of 40 m with
/// 8 m skirts: the union is crack-free, and away from the region's edges it lies within a
/// cell of one reconstruction of the whole city on the same grid.
/// Where the synthetic city of the 3×3 tests lies (EPSG:2154).
const CITY_ORIGIN: (f64, f64) = (770_000.0, 6_280_000.0);

/// The 120 m synthetic city (10 pts/m², 5 cm noise) as one LAS file, built in 40 m tiles with
/// 8 m skirts at 0.3125 m cells, with `extra_mesh` added to `[mesh]`; returns the folder, the
/// points and the stitched union (after checking it is crack-free).
fn build_synthetic_city(extra_mesh: &str) -> (tempfile::TempDir, Vec<P>, Mesh) {
    let (ox, oy) = CITY_ORIGIN;
    let c = city::City::new(5, 120.0);
    let samples = c.sample(10.0, 0.05, 0.0, 0.15, 3);
    let dir = tempfile::tempdir().unwrap();
    let pts: Vec<P> = samples
        .iter()
        .map(|s| P {
            x: s.0[0] + ox,
            y: s.0[1] + oy,
            z: s.0[2],
            class: 2,
        })
        .collect();
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    write_las(&dir.path().join("data/city.las"), &pts, 0.01);
    write_region(
        dir.path(),
        &format!(
            "[region]\nname = \"city\"\ncrs = \"EPSG:2154\"\nbbox = [{ox}, {oy}, {}, {}]\n\n\
             [[sources]]\npath = \"data/city.las\"\ncrs = \"EPSG:2154\"\n\n[tiling]\ntile_size = 40.0\nskirt = 8.0\n\n\
             [mesh]\ncell_size = 0.3125\n{extra_mesh}",
            ox + 120.0,
            oy + 120.0
        ),
    );
    let v: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "-q", "build", "region.toml"])).unwrap();
    assert_eq!(v["mesh"]["meshed"].as_u64(), Some(9), "{v}");
    assert_eq!(v["mesh"]["stitched"].as_u64(), Some(9), "{v}");
    let tiles = tile_meshes(&dir.path().join("build/meshes"));
    assert_eq!(tiles.len(), 9);
    let ranges = height_ranges(&dir.path().join("build/meshes"));
    assert!(ranges.len() > 1, "{ranges:?}");
    let u = assert_crack_free(&tiles, [ox, oy, ox + 120.0, oy + 120.0], 40.0, [0.0, 0.0]);
    (dir, pts, u)
}

/// Distances from the union's vertices 10 m or more inside the city to `reference` (city
/// coordinates).
fn inner_distances(u: &Mesh, reference: &Mesh) -> Vec<f64> {
    let (ox, oy) = CITY_ORIGIN;
    let g = TriangleGrid::new(reference);
    u.vertices
        .iter()
        .map(|p| [p[0] - ox, p[1] - oy, p[2]])
        .filter(|p| (10.0..110.0).contains(&p[0]) && (10.0..110.0).contains(&p[1]))
        .map(|p| g.distance(p))
        .collect()
}

/// Mean distance (m) from the union's vertices 10 m or more inside the city to its exact surface.
fn mean_to_truth(u: &Mesh) -> f64 {
    let (tv, tf) = city::City::new(5, 120.0).truth(0.25);
    let truth = Mesh {
        vertices: tv,
        faces: tf,
        density: None,
    };
    let d = inner_distances(u, &truth);
    d.iter().sum::<f64>() / d.len() as f64
}

/// `[mesh] algorithm = "poisson"` (unscreened, Kazhdan et al. 2006) goes through the same seam
/// mechanism: crack-free too, and further from the exact surface than screened Poisson, whose
/// screening term pulls the surface onto the points (Kazhdan & Hoppe 2013, §4).
#[test]
fn unscreened_poisson_tiles_are_crack_free_and_less_accurate() {
    let (_d1, _, screened) = build_synthetic_city("");
    let (dir, _, plain) = build_synthetic_city("algorithm = \"poisson\"\n");
    let (es, ep) = (mean_to_truth(&screened), mean_to_truth(&plain));
    eprintln!("mesh→truth mean: screened {es:.4} m, unscreened {ep:.4} m");
    // Measured: screened 0.049 m, unscreened 0.061 m (0.067 and 0.226 while coarse levels had
    // one-cell bands, whose rounding the screening partly hid).
    assert!(1.15 * es < ep && ep < 0.1, "screened {es}, unscreened {ep}");
    // Asking for a screening weight with the unscreened algorithm, or for an algorithm tiled
    // builds do not have, is an error at the key.
    let region = dir.path().join("region.toml");
    let text = std::fs::read_to_string(&region).unwrap();
    std::fs::write(&region, format!("{text}point_weight = 4.0\n")).unwrap();
    let e = common::bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("unscreened") && e.contains("region.toml:"),
        "{e}"
    );
    std::fs::write(&region, text.replace("\"poisson\"", "\"ball-pivoting\"")).unwrap();
    let e = common::bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("`ball-pivoting` cannot make a crack-free tiled city")
            && e.contains("`poisson`")
            && e.contains("citytile compare"),
        "{e}"
    );
}

#[test]
fn synthetic_city_in_nine_tiles_is_crack_free() {
    let (ox, oy) = CITY_ORIGIN;
    let (_dir, pts, u) = build_synthetic_city("");

    // The same points, one solve over the whole city at the same cell.
    let all: Vec<[f64; 3]> = pts.iter().map(|p| [p.x - ox, p.y - oy, p.z]).collect();
    let s = citytile::reconstruct::Settings {
        resolution: citytile::reconstruct::Resolution::CellSize(0.3125),
        bounds: Some(([0.0, 0.0, 0.0], [120.0, 120.0, 0.0])),
        ..Default::default()
    };
    let (whole, _) = citytile::reconstruct::reconstruct(&all, None, &s).unwrap();
    let g = TriangleGrid::new(&whole);
    let mut d = inner_distances(&u, &whole);
    d.sort_by(f64::total_cmp);
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let p99 = d[d.len() * 99 / 100];
    eprintln!(
        "tiled vs whole: mean {mean:.4} m, p99 {p99:.4} m, max {:.4} m",
        d[d.len() - 1]
    );
    assert!(mean < 0.02 && p99 < 0.3125, "mean {mean}, p99 {p99}");

    // Near the seams too: vertices within 1 m of an inner tile border.
    let near: Vec<f64> = u
        .vertices
        .iter()
        .map(|p| [p[0] - ox, p[1] - oy, p[2]])
        .filter(|p| {
            let m = |v: f64| (v - 40.0).abs() < 1.0 || (v - 80.0).abs() < 1.0;
            (m(p[0]) || m(p[1])) && (5.0..115.0).contains(&p[0]) && (5.0..115.0).contains(&p[1])
        })
        .map(|p| g.distance(p))
        .collect();
    let near_mean = near.iter().sum::<f64>() / near.len() as f64;
    eprintln!("near seams: {} vertices, mean {near_mean:.4} m", near.len());
    assert!(near_mean < 0.03, "{near_mean}");
}

/// The six Montpellier LiDAR tiles (separate source files, 50 m tiles, 4 m skirts): the
/// stitched surface is crack-free across all seams; a re-run reuses everything.
#[test]
fn montpellier_tiles_meet_exactly() {
    let dir = common::montpellier_copy();
    let v: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "-q", "build", "region.toml"])).unwrap();
    assert_eq!(v["mesh"]["stitched"].as_u64(), Some(6), "{v}");
    let meshes = dir.path().join("build/meshes");
    let tiles = tile_meshes(&meshes);
    assert_eq!(tiles.len(), 6);
    let keys: Vec<(i64, i64)> = tiles
        .iter()
        .map(|(k, _)| {
            let (i, j) = k.split_once('_').unwrap();
            (i.parse().unwrap(), j.parse().unwrap())
        })
        .collect();
    let (i0, i1) = (
        keys.iter().map(|k| k.0).min().unwrap(),
        keys.iter().map(|k| k.0).max().unwrap(),
    );
    let (j0, j1) = (
        keys.iter().map(|k| k.1).min().unwrap(),
        keys.iter().map(|k| k.1).max().unwrap(),
    );
    assert_eq!(
        (i1 - i0 + 1) * (j1 - j0 + 1),
        6,
        "a full rectangle of tiles"
    );
    let outer = [
        i0 as f64 * 50.0,
        j0 as f64 * 50.0,
        (i1 + 1) as f64 * 50.0,
        (j1 + 1) as f64 * 50.0,
    ];
    let ranges = height_ranges(&meshes);
    assert!(ranges.len() > 1, "{ranges:?}");
    let u = assert_crack_free(&tiles, outer, 50.0, [0.0, 0.0]);
    assert!(u.faces.len() > 300_000, "{}", u.faces.len());
    let before = common::snapshot(&meshes);
    let v: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "-q", "build", "region.toml"])).unwrap();
    assert_eq!(
        (v["mesh"]["meshed"].as_u64(), v["mesh"]["stitched"].as_u64()),
        (Some(0), Some(0)),
        "{v}"
    );
    common::assert_same(&common::snapshot(&meshes), &before);
}

/// The two AHN3 Delft crops (Dutch RD New, no CRS records) meet at X = 85000, which is a
/// tile border of a 100 m grid: the stitched surface crosses that real seam without a crack.
#[test]
fn delft_files_stitch_across_their_seam() {
    let src = common::shared_data().join("ahn3-delft-3dfier");
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    for f in ["ahn3_cropped_1.laz", "ahn3_cropped_2.laz"] {
        std::fs::copy(src.join(f), dir.path().join("data").join(f)).unwrap();
    }
    write_region(
        dir.path(),
        "[region]\nname = \"delft\"\ncrs = \"EPSG:28992\"\n\n\
         [[sources]]\npath = \"data/ahn3_cropped_1.laz\"\ncrs = \"EPSG:28992\"\n\n\
         [[sources]]\npath = \"data/ahn3_cropped_2.laz\"\ncrs = \"EPSG:28992\"\n\n\
         [tiling]\ntile_size = 100.0\nskirt = 8.0\n",
    );
    let v: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "-q", "build", "region.toml"])).unwrap();
    let tiles = tile_meshes(&dir.path().join("build/meshes"));
    assert_eq!(tiles.len(), 9, "{v}");
    // The region is the files' extent (no bbox given), snapped outward to the grid.
    let c = v["mesh"]["cell_size"].as_f64().unwrap();
    let outer = [
        (84_808.30 / c).floor() * c,
        (447_412.80 / c).floor() * c,
        (85_072.299 / c).ceil() * c,
        (447_641.299 / c).ceil() * c,
    ];
    let ranges = height_ranges(&dir.path().join("build/meshes"));
    assert!(ranges.len() > 1, "{ranges:?}");
    let u = assert_crack_free(&tiles, outer, 100.0, [0.0, 0.0]);
    // The seam between the files carries a real surface: many shared vertices at X = 85000
    // (fewer since `[classes]` withholds AHN's trees and clutter in class 1: 910 measured).
    let on_seam = u.vertices.iter().filter(|v| v[0] == 85_000.0).count();
    assert!(on_seam > 500, "{on_seam} vertices on X = 85000");

    // AHN has no vegetation class: its trees are among class 1, so the vegetation layer is
    // scored on the class-1 points the tree finder puts in a tree, against the nearer of the
    // surface and the trees, and that brings them far closer than the surface alone brings
    // class 1 (which also holds cars and street furniture). What hangs in the air is at most
    // one large piece on building points (a roof overhang).
    let e: serde_json::Value = serde_json::from_str(&ok(
        dir.path(),
        &["eval", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    let city = &e["city"];
    let trees = city["layer_points"][1].as_u64().unwrap();
    let veg = city["vegetation_c2m"]["mean"].as_f64().unwrap();
    let class1 = city["classes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["class"] == 1)
        .unwrap()["c2m"]["mean"]
        .as_f64()
        .unwrap();
    eprintln!(
        "vegetation: {trees} points, {veg} m (class 1 to the surface alone {class1} m); floating {}",
        city["floating_pieces"]
    );
    assert!(trees > 100_000, "{city}");
    assert!(veg < 0.8 && veg * 4.0 < class1, "{veg} {class1}");
    assert!(city["floating_pieces"].as_u64().unwrap() <= 1, "{city}");
}
