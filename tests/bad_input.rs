//! Bad input, each case once: a clear one-line error naming the file and the place, exit code 2
//! (or a counted warning where the input is usable), never a panic, never a store that looks
//! complete after a failure, and nothing already built lost.

mod common;
use common::*;
use std::path::Path;

const REGION: &str = "[region]\nname = \"t\"\ncrs = \"EPSG:2154\"\n";

fn pts(n: usize) -> Vec<P> {
    (0..n)
        .map(|k| P {
            x: 1000.0 + (k % 10) as f64,
            y: 2000.0 + (k / 10) as f64,
            z: 5.0,
            class: 2,
        })
        .collect()
}

fn region_with(dir: &Path, source: &str) {
    write_region(
        dir,
        &format!("{REGION}[[sources]]\n{source}\n[tiling]\ntile_size = 50\nskirt = 2\n"),
    );
}

fn no_store(dir: &Path) {
    assert!(
        !dir.join("build/chunks/manifest.json").exists(),
        "a failed ingest must not leave a complete-looking store"
    );
}

#[test]
fn missing_file_and_empty_glob() {
    let dir = tempfile::tempdir().unwrap();
    region_with(dir.path(), "path = \"nope.laz\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(
        e.contains("region.toml:5:8: source file") && e.contains("nope.laz does not exist"),
        "{e}"
    );
    region_with(dir.path(), "path = \"data/*.laz\"");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("region.toml:5:8: `data/*.laz` matches no file"),
        "{e}"
    );
    no_store(dir.path());
}

#[test]
fn truncated_laz_names_file_and_point_and_writes_no_store() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("montpellier/data/test_data_77050_627755_LA93_IGN69.laz");
    let bytes = std::fs::read(src).unwrap();
    std::fs::write(dir.path().join("cut.laz"), &bytes[..bytes.len() * 6 / 10]).unwrap();
    region_with(dir.path(), "path = \"cut.laz\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(e.contains("cut.laz:"), "{e}");
    assert!(e.contains("truncated"), "{e}");
    no_store(dir.path());
}

#[test]
fn wrong_magic_bytes() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("x.laz"), b"PK\x03\x04 this is a zip file").unwrap();
    region_with(dir.path(), "path = \"x.laz\"");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("x.laz:byte 0: wrong magic bytes for a LAS file: expected `LASF`"),
        "{e}"
    );
    std::fs::write(dir.path().join("x.bin"), [0u8, 1, 2, 3, 4]).unwrap();
    region_with(dir.path(), "path = \"x.bin\"");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("x.bin:byte 0: unknown format") && e.contains("set `format`"),
        "{e}"
    );
}

#[test]
fn las_header_point_count_disagreeing_with_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.las");
    write_las(&p, &pts(100), 0.01);
    let mut b = std::fs::read(&p).unwrap();
    b[107..111].copy_from_slice(&200u32.to_le_bytes()); // legacy point count
    std::fs::write(&p, &b).unwrap();
    region_with(dir.path(), "path = \"a.las\"\ncrs = \"EPSG:2154\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(
        e.contains("a.las:header: the header announces 200 points but the file holds only 100"),
        "{e}"
    );

    // The same lie in a LAZ file is found while decoding.
    let z = dir.path().join("b.laz");
    write_las(&z, &pts(100), 0.01);
    let mut b = std::fs::read(&z).unwrap();
    b[107..111].copy_from_slice(&200u32.to_le_bytes());
    std::fs::write(&z, &b).unwrap();
    region_with(dir.path(), "path = \"b.laz\"\ncrs = \"EPSG:2154\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(e.contains("b.laz:point "), "{e}");
    no_store(dir.path());
}

#[test]
fn header_claiming_a_trillion_points_fails_fast() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.las");
    write_las(&p, &pts(10), 0.01);
    let mut b = std::fs::read(&p).unwrap();
    b[107..111].copy_from_slice(&u32::MAX.to_le_bytes());
    std::fs::write(&p, &b).unwrap();
    region_with(dir.path(), "path = \"a.las\"\ncrs = \"EPSG:2154\"");
    let t = std::time::Instant::now();
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(
        e.contains("announces 4294967295 points but the file holds only 10"),
        "{e}"
    );
    assert!(t.elapsed().as_secs() < 20);
}

#[test]
fn zero_scale_factor() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.las");
    write_las(&p, &pts(10), 0.01);
    let mut b = std::fs::read(&p).unwrap();
    b[131..139].copy_from_slice(&0f64.to_le_bytes()); // x scale
    std::fs::write(&p, &b).unwrap();
    region_with(dir.path(), "path = \"a.las\"\ncrs = \"EPSG:2154\"");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(e.contains("a.las:header: x scale factor 0"), "{e}");
}

#[test]
fn nan_and_infinite_coordinates_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("p.xyz"),
        "1000 2000 1\nnan 2000 1\n1001 inf 1\n1002 2001 -inf\n1003 2002 4\n",
    )
    .unwrap();
    write_region(
        dir.path(),
        &format!("{REGION}bbox = [990, 1990, 1010, 2010]\n[[sources]]\npath = \"p.xyz\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 50\nskirt = 2\n"),
    );
    let out = citytile(dir.path(), &["ingest", "region.toml", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ingest"]["dropped_invalid"], 3);
    assert_eq!(v["ingest"]["points_kept"], 2);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("3 point(s) with NaN/infinite coordinates"),
        "{err}"
    );
}

#[test]
fn points_outside_the_region_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(100), 0.01);
    write_region(
        dir.path(),
        &format!("{REGION}bbox = [1000, 2000, 1050, 2005]\n[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 50\nskirt = 2\n"),
    );
    let v: serde_json::Value = serde_json::from_str(&ok(
        dir.path(),
        &["ingest", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    // Rows y = 2000..2009; the tile [2000, 2050) with a 2 m skirt holds all of them, but the
    // bbox selects only that tile, and x 1000..1009 lies in it too: nothing outside yet.
    assert_eq!(v["ingest"]["dropped_outside"], 0);
    write_region(
        dir.path(),
        &format!("{REGION}bbox = [1000, 2000, 1004, 2004]\n[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 2\nskirt = 0\n"),
    );
    let v: serde_json::Value = serde_json::from_str(&ok(
        dir.path(),
        &["ingest", "region.toml", "--json", "--quiet"],
    ))
    .unwrap();
    assert_eq!(
        v["ingest"]["points_kept"], 16,
        "4 × 4 points in the 2 × 2 tiles"
    );
    assert_eq!(v["ingest"]["dropped_outside"], 84);
}

#[test]
fn source_in_feet_without_a_crs_says_what_to_add() {
    let dir = tempfile::tempdir().unwrap();
    let feet: Vec<P> = pts(50)
        .into_iter()
        .map(|p| P {
            x: 636_000.0 + p.x,
            y: 849_000.0 + p.y,
            ..p
        })
        .collect();
    write_las(&dir.path().join("feet.las"), &feet, 0.01);
    region_with(dir.path(), "path = \"feet.las\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(
        e.contains("feet.las: has no CRS (no WKT or GeoTIFF records in the header)"),
        "{e}"
    );
    assert!(
        e.contains("add `crs = \"EPSG:xxxx\"` to its [[sources]] entry (entry 1, 5:8)"),
        "{e}"
    );
}

#[test]
fn class_policies_that_do_not_hold() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(100), 0.01);
    for (classes, want) in [
        (
            "surface = [2, 300]",
            "[classes] surface: 300 is not a class code (0–255)",
        ),
        (
            "vegetation = [5, 6]",
            "[classes] vegetation: class 6 is already in `surface`",
        ),
        (
            "other = \"maybe\"",
            "[classes] other = \"maybe\" is not a rule",
        ),
        ("min_piece = 3", "min_piece"),
    ] {
        write_region(
            dir.path(),
            &format!("{REGION}[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[classes]\n{classes}\n"),
        );
        let e = bad_input(dir.path(), &["build", "region.toml"]);
        assert!(
            e.contains("region.toml:") && e.contains(want),
            "{classes}: {e}"
        );
        no_store(dir.path());
    }
}

/// `[mesh] max_gap` must be a width in metres (≥ 0, or `inf`), checked before any work.
#[test]
fn a_max_gap_that_is_no_width() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(100), 0.01);
    for (value, want) in [
        ("-1", "[mesh] max_gap must be a width ≥ 0 in metres"),
        ("nan", "[mesh] max_gap must be a width ≥ 0 in metres"),
        (
            "\"wide\"",
            "[mesh] max_gap must be a distance in metres, not string",
        ),
    ] {
        write_region(
            dir.path(),
            &format!(
                "{REGION}[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 50\nskirt = 2\n[mesh]\nmax_gap = {value}\n"
            ),
        );
        let e = bad_input(dir.path(), &["build", "region.toml"]);
        assert!(
            e.contains("region.toml:11:") && e.contains(want),
            "{value}: {e}"
        );
        no_store(dir.path());
    }
}

#[test]
fn simplify_bounds_that_are_no_distance() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(100), 0.01);
    let region = |mesh: &str| {
        write_region(
            dir.path(),
            &format!(
                "{REGION}[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 50\nskirt = 2\n[mesh]\n{mesh}\n"
            ),
        );
    };
    for (mesh, key) in [
        ("simplify_error = 0", "simplify_error"),
        ("simplify_error = -0.1", "simplify_error"),
        ("simplify_error = nan", "simplify_error"),
        ("vegetation_error = 0.0", "vegetation_error"),
    ] {
        region(mesh);
        let e = bad_input(dir.path(), &["build", "region.toml"]);
        assert!(
            e.contains("region.toml:")
                && e.contains(&format!("[mesh] {key} must be a distance > 0")),
            "{mesh}: {e}"
        );
        no_store(dir.path());
    }
    region("simplify_error = \"fine\"");
    let e = bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("region.toml:") && e.contains("simplify_error"),
        "{e}"
    );
    let e = bad_input(
        dir.path(),
        &[
            "reconstruct",
            "--in",
            "a.las",
            "--out",
            "m.ply",
            "--simplify-error",
            "0",
        ],
    );
    assert!(e.contains("--simplify-error 0: give a distance > 0"), "{e}");
    assert!(!dir.path().join("m.ply").exists());
}

#[test]
fn plane_tolerance_that_is_no_distance() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(100), 0.01);
    write_region(
        dir.path(),
        &format!(
            "{REGION}[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 50\nskirt = 2\n[mesh]\nplane_tolerance = 0\n"
        ),
    );
    let e = bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("region.toml") && e.contains("[mesh] plane_tolerance must be a distance > 0"),
        "{e}"
    );
    let e = bad_input(
        dir.path(),
        &[
            "reconstruct",
            "--in",
            "a.las",
            "--out",
            "m.ply",
            "--plane-tolerance=-1",
        ],
    );
    assert!(
        e.contains("--plane-tolerance -1: give a distance > 0"),
        "{e}"
    );
    assert!(!dir.path().join("m.ply").exists());
}

#[test]
fn toml_syntax_error_and_unknown_key() {
    let dir = tempfile::tempdir().unwrap();
    write_region(dir.path(), "[region]\nname = \"t\ncrs = \"EPSG:2154\"\n");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(e.starts_with("error: region.toml:2:"), "{e}");
    write_region(
        dir.path(),
        &format!("{REGION}[[sources]]\npath = \"a.laz\"\nclases = [2]\n"),
    );
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("region.toml:6:1: unknown key `clases`; did you mean `classes`?"),
        "{e}"
    );
    let out = citytile(dir.path(), &["plan", "region.toml", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["exit_code"], 2);
    assert!(v["error"].as_str().unwrap().contains("clases"));
}

#[test]
fn ply_whose_vertex_count_lies() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = String::from(
        "ply\nformat ascii 1.0\nelement vertex 500\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    );
    for k in 0..400 {
        text.push_str(&format!("{} 2000 1\n", 1000 + k % 40));
    }
    std::fs::write(dir.path().join("a.ply"), text).unwrap();
    write_region(
        dir.path(),
        &format!("{REGION}bbox = [990, 1990, 1050, 2010]\n[[sources]]\npath = \"a.ply\"\ncrs = \"EPSG:2154\"\n"),
    );
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(
        e.contains("a.ply:vertex 400: cannot read vertex 400 of the 500 the header announces"),
        "{e}"
    );
    no_store(dir.path());
}

#[test]
fn region_of_a_billion_tiles_and_unusable_crs() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("a.las"), &pts(10), 0.01);
    write_region(
        dir.path(),
        &format!("{REGION}bbox = [0, 0, 100000, 100000]\n[[sources]]\npath = \"a.las\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 3\nskirt = 0\n"),
    );
    let t = std::time::Instant::now();
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("needs 1111155556 tiles, more than the limit of 1000000"),
        "{e}"
    );
    assert!(t.elapsed().as_secs() < 10);

    write_region(
        dir.path(),
        "[region]\nname = \"t\"\ncrs = \"EPSG:4326\"\n[[sources]]\npath = \"a.las\"\n",
    );
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("region.toml:3:7: the working CRS must be projected"),
        "{e}"
    );
    write_region(
        dir.path(),
        "[region]\nname = \"t\"\ncrs = \"EPSG:2994\"\n[[sources]]\npath = \"a.las\"\n",
    );
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(e.contains("must be in metres"), "{e}");
    write_region(
        dir.path(),
        "[region]\nname = \"t\"\ncrs = \"EPSG:1\"\n[[sources]]\npath = \"a.las\"\n",
    );
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(
        e.contains("region.toml:3:7: PROJ does not know the CRS `EPSG:1`"),
        "{e}"
    );
}

#[test]
fn a_failed_reingest_keeps_the_store_already_built() {
    let dir = montpellier_copy();
    ok(dir.path(), &["ingest", "region.toml", "--quiet"]);
    let before = snapshot(&dir.path().join("build"));
    let victim = dir
        .path()
        .join("data/test_data_77060_627760_LA93_IGN69.laz");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(e.contains("test_data_77060_627760_LA93_IGN69.laz:"), "{e}");
    let after: Vec<_> = snapshot(&dir.path().join("build"))
        .into_iter()
        .filter(|(p, _)| !p.starts_with("chunks/spill"))
        .collect();
    assert_same(&after, &before);
    let (m, tiles) = read_store(&dir.path().join("build"));
    assert_eq!(tiles.len(), m.tiles.len());
}

#[test]
fn empty_sources() {
    let dir = tempfile::tempdir().unwrap();
    write_las(&dir.path().join("e.las"), &[], 0.01);
    std::fs::write(dir.path().join("e.xyz"), "").unwrap();
    std::fs::write(
        dir.path().join("e.ply"),
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    )
    .unwrap();
    for f in ["e.las", "e.xyz", "e.ply"] {
        let source = format!("[[sources]]\npath = \"{f}\"\ncrs = \"EPSG:2154\"\n");
        write_region(dir.path(), &format!("{REGION}{source}"));
        let e = bad_input(dir.path(), &["ingest", "region.toml"]);
        assert!(
            e.contains("the sources hold no valid point") && e.contains("add `bbox`"),
            "{f}: {e}"
        );
        write_region(
            dir.path(),
            &format!("{REGION}bbox = [0, 0, 100, 100]\n{source}"),
        );
        let v: serde_json::Value = serde_json::from_str(&ok(
            dir.path(),
            &["ingest", "region.toml", "--json", "--quiet"],
        ))
        .unwrap();
        assert_eq!(v["ingest"]["points_read"], 0, "{f}");
        assert_eq!(v["ingest"]["tiles"], 0, "{f}");
        let (m, _) = read_store(&dir.path().join("build"));
        assert!(m.tiles.is_empty());
    }
}

/// A LAZ chunk whose layer size claims 4 GiB (LASzip allocates it before reading; found by
/// fuzzing) is refused when the file is opened, naming the file and the byte, with bounded
/// memory.
#[test]
fn laz_layer_size_past_the_end_of_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("montpellier/data/test_data_77050_627755_LA93_IGN69.laz");
    let mut bytes = std::fs::read(src).unwrap();
    let u32_at = |b: &[u8], at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    let point_data = u32_at(&bytes, 96) as usize;
    let record = u16::from_le_bytes([bytes[105], bytes[106]]) as usize;
    assert!(
        bytes[104] & 0x3f >= 6,
        "the fixture uses a layered point format"
    );
    // First chunk: the chunk table offset (8 bytes), the first point raw, its count, then the
    // first layer's size.
    let first_layer = point_data + 8 + record + 4;
    assert!(u32_at(&bytes, first_layer) > 0);
    bytes[first_layer..first_layer + 4].copy_from_slice(&0xFFFF_0000u32.to_le_bytes());
    std::fs::write(dir.path().join("layer.laz"), &bytes).unwrap();
    region_with(dir.path(), "path = \"layer.laz\"");
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(e.contains("layer.laz:"), "{e}");
    assert!(e.contains(&format!("byte {}", point_data + 8)), "{e}");
    assert!(e.contains("truncated or damaged"), "{e}");
    no_store(dir.path());
}

/// `eval` on a damaged GLB or on a JSON file that is not a tileset: the file and what to give.
#[test]
fn eval_of_a_damaged_glb_or_a_non_tileset() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("x.glb"), b"glTF\x02\x00\x00\x00garbage").unwrap();
    std::fs::write(dir.path().join("t.json"), b"{\"asset\": {}}").unwrap();
    write_las(&dir.path().join("c.las"), &pts(10), 0.01);
    let e = bad_input(dir.path(), &["eval", "--mesh", "x.glb", "--cloud", "c.las"]);
    assert!(e.contains("x.glb") && e.contains("GLB"), "{e}");
    let e = bad_input(
        dir.path(),
        &["eval", "--mesh", "t.json", "--cloud", "c.las"],
    );
    assert!(
        e.contains("t.json") && e.contains("root") && e.contains("tileset"),
        "{e}"
    );
}

/// A LAZ chunk table claiming 4 billion chunks (LASzip reserves them before reading; found by
/// fuzzing): refused at the header, naming the file and the table's byte.
#[test]
fn laz_chunk_table_claiming_four_billion_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("montpellier/data/test_data_77050_627755_LA93_IGN69.laz");
    let mut bytes = std::fs::read(src).unwrap();
    let point_data = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let table = i64::from_le_bytes(bytes[point_data..point_data + 8].try_into().unwrap()) as usize;
    assert!(table > point_data && table + 8 <= bytes.len());
    bytes[table + 4..table + 8].copy_from_slice(&u32::MAX.to_le_bytes());
    std::fs::write(dir.path().join("chunks.laz"), &bytes).unwrap();
    region_with(dir.path(), "path = \"chunks.laz\"");
    let e = bad_input(dir.path(), &["plan", "region.toml"]);
    assert!(e.contains("chunks.laz:"), "{e}");
    assert!(
        e.contains(&format!("byte {table} (LAZ chunk table)")),
        "{e}"
    );
    assert!(e.contains("4294967295 chunks"), "{e}");
}

/// Ingests the saved fuzz input `fuzz/regressions/las/<regression>` as `name`: a clear
/// error that names the file and contains every one of `says`, and no chunk store.
fn ingest_regression(regression: &str, name: &str, says: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions/las")
        .join(regression);
    std::fs::copy(src, dir.path().join(name)).unwrap();
    region_with(
        dir.path(),
        &format!("path = \"{name}\"\ncrs = \"EPSG:2154\""),
    );
    let e = bad_input(dir.path(), &["ingest", "region.toml"]);
    assert!(e.contains(name), "{e}");
    for s in says {
        assert!(e.contains(s), "{e}");
    }
    no_store(dir.path());
}

/// A LAZ point format 1 stream whose GPS-time sequence switches without end (found by fuzzing;
/// it overflowed any stack in laz 0.13's recursive decoder and aborted the process): now a
/// clear error naming the file, from the patched decoder (vendor/laz/CITYTILE-PATCH.md).
#[test]
fn laz_gps_time_stream_switching_without_end() {
    ingest_regression(
        "laz_gps_time_v2_recursion",
        "gps.laz",
        &["switches time sequence without end"],
    );
}

/// A LAS 1.4 file whose first extended VLR claims about 2⁵⁸ bytes (found by fuzzing: the
/// `las` crate reserved that much and aborted the process): a clear error naming the file
/// and the record's byte offset.
#[test]
fn evlr_longer_than_the_file() {
    ingest_regression(
        "evlr_length_2e64",
        "evlr.las",
        &["byte 256 (first extended VLR)", "where the file has"],
    );
}

/// A LAZ file whose LASzip VLR asks for point-wise compression with variable-size chunks
/// (found by fuzzing: LASzip panicked at its first point): a clear error naming the file.
#[test]
fn laz_pointwise_with_variable_chunks() {
    ingest_regression(
        "laz_pointwise_variable_chunks",
        "pw.laz",
        &["point-wise compression with variable-size chunks"],
    );
}

/// A layered LAZ (format 8) whose chunk table offset cannot be followed: LASzip then starts
/// reading 16 bytes into the point data, where a layer size of 3.9 GB made it allocate that
/// much (found by fuzzing). The layer check reads where LASzip reads: a clear error, fast.
#[test]
fn laz_layer_size_where_laszip_reads_without_a_table() {
    ingest_regression(
        "laz_layers_without_chunk_table",
        "layers.laz",
        &["byte 491 (chunk of point 0", "bytes of layers"],
    );
}

/// A point format 6 LAZ whose arithmetic-coded stream is corrupt so that the decoder's value
/// leaves its interval (found by fuzzing: LASzip indexed its symbol table past the end and
/// panicked): a clear error naming the file, from the patched decoder.
#[test]
fn laz_arithmetic_stream_past_its_interval() {
    ingest_regression(
        "laz_decoder_table_index",
        "ac.laz",
        &["arithmetic decoder value is past its interval"],
    );
}
