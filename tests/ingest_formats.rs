//! Every input format and CRS path: PLY (ASCII and binary), XYZ text, LAS in feet with a WKT
//! CRS reprojected in 3-D, LAS without a CRS given one in region.toml, class filters, and
//! regions given as polygons.

mod common;
use common::*;
use std::io::Write;
use tiling::chunk::{FLAG_HAS_NORMAL, FLAG_HAS_RGB};

fn json(out: &str) -> serde_json::Value {
    serde_json::from_str(out).unwrap()
}

/// 400 points on a 20 m × 20 m grid at 1 m spacing, z = x/10, class alternating 2/6.
fn grid_points() -> Vec<(f64, f64, f64, u8)> {
    let mut v = Vec::new();
    for j in 0..20 {
        for i in 0..20 {
            let (x, y) = (1000.5 + i as f64, 2000.5 + j as f64);
            v.push((x, y, x / 10.0, if (i + j) % 2 == 0 { 2 } else { 6 }));
        }
    }
    v
}

fn write_ply(path: &std::path::Path, binary: bool) {
    let pts = grid_points();
    let mut f = std::fs::File::create(path).unwrap();
    let enc = if binary {
        "binary_little_endian"
    } else {
        "ascii"
    };
    write!(
        f,
        "ply\nformat {enc} 1.0\ncomment test\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nproperty float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar classification\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
        pts.len()
    )
    .unwrap();
    for (k, p) in pts.iter().enumerate() {
        let rgb = [(k % 256) as u8, 10, 200];
        if binary {
            for v in [p.0, p.1, p.2] {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
            for v in [0.0f32, 0.0, 2.0] {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
            f.write_all(&[rgb[0], rgb[1], rgb[2], p.3]).unwrap();
        } else {
            writeln!(
                f,
                "{} {} {} 0 0 2 {} {} {} {}",
                p.0, p.1, p.2, rgb[0], rgb[1], rgb[2], p.3
            )
            .unwrap();
        }
    }
    if binary {
        f.write_all(&[3]).unwrap();
        for v in [0i32, 1, 2] {
            f.write_all(&v.to_le_bytes()).unwrap();
        }
    } else {
        writeln!(f, "3 0 1 2").unwrap();
    }
}

fn check_grid_store(dir: &std::path::Path, expect_normals: bool, expect_class: bool) {
    let (m, tiles) = read_store(&dir.join("build"));
    assert_eq!(m.sources[0].points_read, 400);
    let mut seen = 0;
    for (t, chunk) in &tiles {
        let core = m.grid.core_bounds(t.key);
        assert_eq!(chunk.normals().is_some(), expect_normals);
        for (k, r) in chunk.records().iter().enumerate() {
            let w = chunk.world(r);
            if !core.contains_half_open(w[0], w[1]) {
                continue;
            }
            seen += 1;
            assert!((w[2] - w[0] / 10.0).abs() < 1e-3, "z = x/10 at {w:?}");
            let (i, j) = (
                (w[0] - 1000.5).round() as i64,
                (w[1] - 2000.5).round() as i64,
            );
            if expect_class {
                assert_eq!(r.class, if (i + j) % 2 == 0 { 2 } else { 6 });
            }
            if expect_normals {
                assert_eq!(chunk.normals().unwrap()[k], [0.0, 0.0, 1.0], "normalised");
                assert_eq!(
                    r.flags & (FLAG_HAS_NORMAL | FLAG_HAS_RGB),
                    FLAG_HAS_NORMAL | FLAG_HAS_RGB
                );
                assert_eq!(r.rgb[1], 10 * 257, "8-bit colour scaled to 16 bits");
            }
        }
    }
    assert_eq!(seen, 400);
}

const GRID_REGION: &str =
    "[region]\nname = \"grid\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 10\nskirt = 1\n";

#[test]
fn ply_ascii_and_binary_with_normals_colours_and_classes() {
    for binary in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        write_ply(&dir.path().join("cloud.ply"), binary);
        write_region(
            dir.path(),
            &format!("{GRID_REGION}[[sources]]\npath = \"cloud.ply\"\ncrs = \"EPSG:2154\"\n"),
        );
        let plan = json(&ok(dir.path(), &["plan", "region.toml", "--json"]));
        assert_eq!(plan["sources"][0]["format"], "ply");
        assert_eq!(
            plan["tile_count"], 4,
            "extent scanned from the PLY: 20 m over 10 m tiles"
        );
        ok(dir.path(), &["ingest", "region.toml", "--quiet"]);
        check_grid_store(dir.path(), true, true);
    }
}

#[test]
fn xyz_text_with_header_and_columns() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::from("X;Y;Z;time;Class\n");
    for p in grid_points() {
        text.push_str(&format!("{};{};{};0.5;{}\n", p.0, p.1, p.2, p.3));
    }
    std::fs::write(dir.path().join("pts.csv"), text).unwrap();
    write_region(
        dir.path(),
        &format!(
            "{GRID_REGION}[[sources]]\npath = \"pts.csv\"\ncrs = \"EPSG:2154\"\ncolumns = [\"x\", \"y\", \"z\", \"skip\", \"class\"]\ndelimiter = \";\"\nskip_lines = 1\n"
        ),
    );
    ok(dir.path(), &["ingest", "region.toml", "--quiet"]);
    check_grid_store(dir.path(), false, true);
}

#[test]
fn autzen_in_feet_is_reprojected_with_heights_in_metres() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixtures().join("autzen/autzen_trim.laz"),
        dir.path().join("autzen.laz"),
    )
    .unwrap();
    write_region(
        dir.path(),
        "[region]\nname = \"autzen\"\ncrs = \"EPSG:32610\"\n[[sources]]\npath = \"autzen.laz\"\n[tiling]\ntile_size = 100\nskirt = 5\n",
    );
    let plan = json(&ok(dir.path(), &["plan", "region.toml", "--json"]));
    assert_eq!(plan["sources"][0]["crs_from"], "the file's WKT VLR");
    let out = json(&ok(
        dir.path(),
        &["ingest", "region.toml", "--json", "--quiet"],
    ));
    assert_eq!(out["ingest"]["points_read"], 110_000);
    assert_eq!(out["ingest"]["dropped_outside"], 0);
    let (m, tiles) = read_store(&dir.path().join("build"));
    let (mut zmin, mut zmax) = (f64::MAX, f64::MIN);
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for (_, c) in &tiles {
        for r in c.records() {
            let w = c.world(r);
            zmin = zmin.min(w[2]);
            zmax = zmax.max(w[2]);
            sx += w[0];
            sy += w[1];
            n += 1.0;
        }
    }
    // Header z range 406.26–520.51 international feet.
    assert!((zmin - 406.26 * 0.3048).abs() < 0.01, "zmin {zmin}");
    assert!((zmax - 520.51 * 0.3048).abs() < 0.01, "zmax {zmax}");
    // Centre ≈ 44.0507 N, 123.0712 W → UTM 10N ≈ (494 300 E, 4 877 600 N).
    assert!((sx / n - 494_300.0).abs() < 800.0, "mean x {}", sx / n);
    assert!((sy / n - 4_877_600.0).abs() < 800.0, "mean y {}", sy / n);
    assert_eq!(m.crs, "EPSG:32610");
}

#[test]
fn ahn3_needs_a_crs_then_shares_its_seam_and_filters_classes() {
    let data = shared_data().join("ahn3-delft-3dfier");
    let dir = tempfile::tempdir().unwrap();
    let base = format!(
        "[region]\nname = \"delft\"\ncrs = \"EPSG:28992\"\n[[sources]]\npath = \"{}/ahn3_cropped_*.laz\"\n",
        data.display()
    );
    write_region(dir.path(), &base);
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(e.contains("ahn3_cropped_1.laz: has no CRS"), "{e}");
    assert!(
        e.contains("add `crs = \"EPSG:xxxx\"`") && e.contains("region.toml"),
        "{e}"
    );

    write_region(
        dir.path(),
        &format!(
            "{base}crs = \"EPSG:28992\"\nclasses = [2, 6]\n[tiling]\ntile_size = 100\nskirt = 5\n"
        ),
    );
    let out = json(&ok(
        dir.path(),
        &["ingest", "region.toml", "--json", "--quiet"],
    ));
    let all: Vec<_> = ["ahn3_cropped_1.laz", "ahn3_cropped_2.laz"]
        .iter()
        .flat_map(|f| read_las(&data.join(f)))
        .collect();
    assert_eq!(out["ingest"]["points_read"], all.len() as u64);
    let other = all.iter().filter(|p| p.3 != 2 && p.3 != 6).count() as u64;
    assert_eq!(out["ingest"]["dropped_class"], other);

    let (m, tiles) = read_store(&dir.path().join("build"));
    // The files meet at X = 85000, a tile edge: the tiles west of it hold the eastern file's
    // points within the 5 m skirt, and only those.
    let mut shared = 0;
    for (t, c) in &tiles {
        if t.key.i != 849 {
            continue;
        }
        for r in c.records() {
            assert!(r.class == 2 || r.class == 6);
            if r.source == 1 {
                let x = c.world(r)[0];
                assert!((85_000.0..85_005.0).contains(&x), "x {x}");
                shared += 1;
            }
        }
    }
    assert!(
        shared > 100,
        "eastern points in the western skirt: {shared}"
    );
    assert_eq!(
        m.sources[1].path.rsplit('/').next(),
        Some("ahn3_cropped_2.laz")
    );
}

#[test]
fn polygon_regions_in_wkt_and_geojson_select_tiles() {
    let dir = montpellier_copy();
    // L-shape leaving out the north-east 50 m tile.
    std::fs::write(
        dir.path().join("area.wkt"),
        "POLYGON((770500 6277500, 770650 6277500, 770650 6277550, 770600 6277550, 770600 6277600, 770500 6277600, 770500 6277500))",
    )
    .unwrap();
    let region = std::fs::read_to_string(dir.path().join("region.toml"))
        .unwrap()
        .replace("vertical_datum", "polygon = \"area.wkt\"\nvertical_datum");
    write_region(dir.path(), &region);
    let out = json(&ok(
        dir.path(),
        &["ingest", "region.toml", "--json", "--quiet"],
    ));
    assert_eq!(out["ingest"]["tiles"], 5);
    let dropped = out["ingest"]["dropped_outside"].as_u64().unwrap();
    assert!(
        dropped > 40_000 && dropped < 70_000,
        "about one tile's points: {dropped}"
    );

    // The same block as GeoJSON in longitude/latitude (RFC 7946), reprojected to Lambert-93.
    std::fs::write(
        dir.path().join("area.geojson"),
        r#"{"type":"Polygon","coordinates":[[[3.870,43.590],[3.878,43.590],[3.878,43.597],[3.870,43.597],[3.870,43.590]]]}"#,
    )
    .unwrap();
    write_region(dir.path(), &region.replace("area.wkt", "area.geojson"));
    let plan = json(&ok(dir.path(), &["plan", "region.toml", "--json"]));
    assert_eq!(plan["extent_from"], "polygon");
    let n = plan["tile_count"].as_u64().unwrap();
    assert!(n >= 6, "the lon/lat box covers the six tiles and more: {n}");
}
