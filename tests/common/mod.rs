//! Helpers shared by the integration tests: running the binary, making regions, writing
//! synthetic LAS files, and reading chunk stores back.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[path = "../../tools/src/geotiff.rs"]
pub mod geotiff;

/// The real LiDAR samples beside the repository (`../shared/data`), or `CITYTILE_SHARED_DATA`.
pub fn shared_data() -> PathBuf {
    let p = std::env::var_os("CITYTILE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    assert!(
        p.join("ahn3-delft-3dfier").is_dir(),
        "the shared LiDAR samples are missing at {}; set CITYTILE_SHARED_DATA to the shared/data folder",
        p.display()
    );
    p
}

/// The repository's fixtures folder.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Runs citytile with `args` in `dir`.
pub fn citytile(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_citytile"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("citytile runs")
}

/// Starts citytile in `dir` without waiting (to kill it, or to run several at once).
pub fn spawn(dir: &Path, args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_citytile"))
        .args(args)
        .current_dir(dir)
        .spawn()
        .expect("citytile starts")
}

/// Runs `cmd` and expects success (showing its stderr if not); returns stdout.
pub fn succeed(cmd: &mut Command) -> Vec<u8> {
    let out = cmd.output().expect("command runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed ({:?}):\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// Runs citytile and expects success; returns stdout.
pub fn ok(dir: &Path, args: &[&str]) -> String {
    let out = citytile(dir, args);
    assert!(
        out.status.success(),
        "citytile {args:?} failed ({:?}):\n{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs citytile, expects exit code 2 (bad input) and a one-line error; returns it.
pub fn bad_input(dir: &Path, args: &[&str]) -> String {
    let out = citytile(dir, args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(2),
        "expected exit 2 for {args:?}, stderr:\n{err}"
    );
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line expected:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    lines[0].to_string()
}

/// Copies the Montpellier fixture into a fresh temporary folder.
pub fn montpellier_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("montpellier");
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    for e in std::fs::read_dir(src.join("data")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.path().join("data").join(e.file_name())).unwrap();
    }
    std::fs::copy(src.join("region.toml"), dir.path().join("region.toml")).unwrap();
    dir
}

/// Writes `text` as `region.toml` in `dir` and returns its path.
pub fn write_region(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("region.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// A point for [`write_las`].
#[derive(Clone, Copy, Debug)]
pub struct P {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub class: u8,
}

/// Writes a LAS 1.2 (point format 1) or LAZ file without CRS records.
pub fn write_las(path: &Path, points: &[P], scale: f64) {
    let mut b = las::Builder::from((1, 2));
    b.point_format = las::point::Format::new(1).unwrap();
    b.transforms = las::Vector {
        x: las::Transform { scale, offset: 0.0 },
        y: las::Transform { scale, offset: 0.0 },
        z: las::Transform { scale, offset: 0.0 },
    };
    if path.extension().is_some_and(|e| e == "laz") {
        b.point_format.is_compressed = true;
    }
    let header = b.into_header().unwrap();
    let mut w = las::Writer::from_path(path, header).unwrap();
    for p in points {
        let pt = las::Point {
            x: p.x,
            y: p.y,
            z: p.z,
            classification: las::point::Classification::new(p.class).unwrap(),
            gps_time: Some(0.0),
            ..Default::default()
        };
        w.write_point(pt).unwrap();
    }
    w.close().unwrap();
}

/// Every point of a LAS/LAZ file as (x, y, z, class), read independently with the las crate.
pub fn read_las(path: &Path) -> Vec<(f64, f64, f64, u8)> {
    let mut r = las::Reader::from_path(path).unwrap();
    let pd = r.read_all().unwrap();
    pd.x()
        .zip(pd.y())
        .zip(pd.z())
        .zip(pd.classification())
        .map(|(((x, y), z), c)| (x, y, z, c))
        .collect()
}

/// The store's manifest and each tile's records.
pub fn read_store(
    build: &Path,
) -> (
    tiling::Manifest,
    Vec<(tiling::TileEntry, tiling::ChunkFile)>,
) {
    let store = build.join("chunks");
    let m = tiling::Manifest::load(&store.join("manifest.json")).unwrap();
    let tiles = m
        .tiles
        .iter()
        .map(|t| {
            let c = tiling::ChunkFile::open(&store.join("tiles").join(&t.file)).unwrap();
            (t.clone(), c)
        })
        .collect();
    (m, tiles)
}

/// Every file below `dir` with its bytes, sorted by path (for byte-identity checks). Locks,
/// the run reports (`report.json`, `report.html`, `reports/`: timings) and the caches of source and
/// image digests (`chunks/source-digests.json`, `texture/image-digests.json`: keyed by file times)
/// are left out: by design they are not
/// deterministic, and no output depends on them.
pub fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    fn walk(base: &Path, d: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap();
            if p.is_dir() {
                if !(d == base && name == "reports") {
                    walk(base, &p, out);
                }
            } else if name != ".lock"
                && name != "source-digests.json"
                && name != "image-digests.json"
                && !(d == base && (name == "report.json" || name == "report.html"))
            {
                out.push((
                    p.strip_prefix(base).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// Asserts two snapshots are equal, naming the files that differ.
pub fn assert_same(got: &[(String, Vec<u8>)], want: &[(String, Vec<u8>)]) {
    let names = |s: &[(String, Vec<u8>)]| s.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(got), names(want), "files differ");
    for (g, w) in got.iter().zip(want) {
        assert!(g.1 == w.1, "{} differs", g.0);
    }
}

/// All tiles in one mesh, vertices welded where their bits are equal (nothing else).
pub fn union(tiles: &[(String, citytile::mesh::Mesh)]) -> citytile::mesh::Mesh {
    let meshes: Vec<citytile::mesh::Mesh> = tiles.iter().map(|t| t.1.clone()).collect();
    citytile::mesh::merge(&meshes)
}

/// Boundary edges (used by one face) of `m`, as vertex pairs.
pub fn boundary_edges(m: &citytile::mesh::Mesh) -> Vec<[u32; 2]> {
    let mut count: std::collections::HashMap<[u32; 2], u32> = std::collections::HashMap::new();
    for f in &m.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *count.entry([a.min(b), a.max(b)]).or_default() += 1;
        }
    }
    count
        .into_iter()
        .filter(|(_, n)| *n == 1)
        .map(|(e, _)| e)
        .collect()
}

/// Boundary edges of `u` that do not lie on the outer edge of its footprint (the box of its
/// vertices in x and y): cracks, for a union of tiles or LOD nodes of one region.
pub fn inner_boundary_edges(u: &citytile::mesh::Mesh) -> usize {
    inner_boundary(u).len()
}

/// The edges [`inner_boundary_edges`] counts.
pub fn inner_boundary(u: &citytile::mesh::Mesh) -> Vec<[u32; 2]> {
    let (lo, hi) = u.bounds();
    let on_edge =
        |p: [f64; 3]| (0..2).any(|a| (p[a] - lo[a]).abs() < 1e-9 || (p[a] - hi[a]).abs() < 1e-9);
    boundary_edges(u)
        .into_iter()
        .filter(|e| !(on_edge(u.vertices[e[0] as usize]) && on_edge(u.vertices[e[1] as usize])))
        .collect()
}

/// x and y of every point of the LAS/LAZ files in `dir` but noise (ASPRS 7 and 18, which
/// never enter the store): the data's footprint.
pub fn data_footprint(dir: &Path) -> Vec<[f64; 2]> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        for (x, y, _, c) in read_las(&f) {
            if c != 7 && c != 18 {
                out.push([x, y]);
            }
        }
    }
    out
}

/// Inner boundary edges of `u` (see [`inner_boundary`]) whose midpoint has a point of
/// `footprint` within `within` m horizontally: cracks in the data. The others are the rim
/// where the surface ends beyond the data (`[mesh] max_gap`), about the crop's reach from the
/// nearest point.
pub fn cracks_in_data(
    u: &citytile::mesh::Mesh,
    footprint: &citytile::coverage::Footprint,
    within: f64,
) -> usize {
    inner_boundary(u)
        .into_iter()
        .filter(|e| {
            let (a, b) = (u.vertices[e[0] as usize], u.vertices[e[1] as usize]);
            footprint.covers([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0], within)
        })
        .count()
}

/// The Khronos glTF validator (npm `gltf-validator`, `tools/web/validate_gltf.mjs`) finds no
/// error and no warning in any of `files` (one node run for all).
pub fn validate_glbs(files: &[&Path]) {
    let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/web");
    assert!(
        web.join("node_modules/gltf-validator").is_dir(),
        "the npm test tools are missing in {}; run `bash tools/setup.sh --tests`",
        web.display()
    );
    let out = Command::new("node")
        .arg(web.join("validate_gltf.mjs"))
        .args(files)
        .output()
        .expect("node runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), files.len(), "{text}");
    for l in lines {
        let r: serde_json::Value = serde_json::from_str(l).unwrap();
        assert_eq!(r["errors"].as_u64(), Some(0), "{r}");
        assert_eq!(r["warnings"].as_u64(), Some(0), "{r}");
    }
}

/// The npm test tools (`tools/setup.sh --tests` installs them) and Chromium, or a panic that
/// says how to install them.
pub fn web_tools() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/web");
    assert!(
        p.join("node_modules/gltf-validator").is_dir()
            && p.join("node_modules/playwright-core").is_dir()
            && p.join("node_modules/cesium/Build/Cesium/Cesium.js")
                .is_file(),
        "the npm test tools are missing in {}; run `bash tools/setup.sh --tests`",
        p.display()
    );
    assert!(
        Path::new("/usr/bin/chromium").is_file() || std::env::var_os("CHROMIUM").is_some(),
        "Chromium is missing; run `bash tools/setup.sh --tests` (Debian package chromium)"
    );
    p
}

/// Serves the build folder `build` with `citytile serve` and loads it in CesiumJS in headless
/// Chromium (`tools/web/browser_test.mjs`), saving a screenshot to `shot`; returns the
/// browser's JSON summary once every tile is loaded, none failed and nothing errored.
pub fn cesium_loads(build: &Path, shot: &Path) -> serde_json::Value {
    cesium_loads_at(build, shot, "")
}

/// [`cesium_loads`] with the viewer's URL query `query` (`?sse=1&range=1`: see
/// `src/viewer.html`).
pub fn cesium_loads_at(build: &Path, shot: &Path, query: &str) -> serde_json::Value {
    cesium_views(build, shot, query, None)
}

/// A view for [`cesium_views`]: heading and pitch (radians) and range (bounding radii) about
/// the tileset's bounding sphere, as in `src/viewer.html`, and where its screenshot goes.
pub struct View<'a> {
    /// Name in the summary.
    pub name: &'a str,
    /// Heading, pitch (radians), range (bounding radii).
    pub hpr: [f64; 3],
    /// The tileset's maximum screen-space error (px) in this view.
    pub sse: f64,
    /// Screenshot.
    pub shot: PathBuf,
}

/// The pixel checks of `tools/web/view_checks.mjs` for a build whose data (x, y, z of every
/// point but noise, working CRS) is `points` and whose tiles are `tile_size` m squares aligned
/// to multiples of it: the floor is, per 2 m cell, the lowest point within 4 m less 1 m.
pub fn view_checks(
    build: &Path,
    points: &[[f64; 3]],
    tile_size: f64,
    views: &[View],
) -> serde_json::Value {
    let o = frame_origin(build);
    let (cell, reach, margin, step) = (2.0, 2i64, 1.0, 0.05);
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let (x0, y0) = (lo[0] - 10.0, lo[1] - 10.0);
    let (w, h) = (
        ((hi[0] + 10.0 - x0) / cell).ceil() as i64,
        ((hi[1] + 10.0 - y0) / cell).ceil() as i64,
    );
    let mut low = vec![f64::INFINITY; (w * h) as usize];
    for p in points {
        let (i, j) = (((p[0] - x0) / cell) as i64, ((p[1] - y0) / cell) as i64);
        let k = (j * w + i) as usize;
        low[k] = low[k].min(p[2]);
    }
    let z0 = lo[2] - 2.0 * margin;
    let mut cells = vec![-1i64; (w * h) as usize];
    for j in 0..h {
        for i in 0..w {
            let mut m = f64::INFINITY;
            for jj in (j - reach).max(0)..=(j + reach).min(h - 1) {
                for ii in (i - reach).max(0)..=(i + reach).min(w - 1) {
                    m = m.min(low[(jj * w + ii) as usize]);
                }
            }
            if m.is_finite() {
                cells[(j * w + i) as usize] = ((m - margin - z0) / step).floor() as i64;
            }
        }
    }
    let border = |o: f64| (o / tile_size).ceil() * tile_size - o;
    serde_json::json!({
        "views": views.iter().map(|v| serde_json::json!({
            "name": v.name, "heading": v.hpr[0], "pitch": v.hpr[1], "range": v.hpr[2],
            "sse": v.sse, "shot": v.shot,
        })).collect::<Vec<_>>(),
        "band": 0.5,
        "raise": 5.0,
        "floor": {
            "x0": x0 - o[0], "y0": y0 - o[1], "cell": cell, "width": w, "height": h,
            "z0": z0 - o[2], "step": step, "cells": cells,
        },
        "grid": { "x0": border(o[0]), "y0": border(o[1]), "size": tile_size },
    })
}

/// [`cesium_loads_at`], then, with `checks` (see [`view_checks`]), the views' screenshots and
/// pixel checks, under `views` in the summary.
pub fn cesium_views(
    build: &Path,
    shot: &Path,
    query: &str,
    checks: Option<&serde_json::Value>,
) -> serde_json::Value {
    use std::io::BufRead;
    let web = web_tools();
    let mut server = Command::new(env!("CARGO_BIN_EXE_citytile"))
        .args(["--json", "serve", "--port", "0"])
        .arg(build)
        .arg("--cesium")
        .arg(web.join("node_modules/cesium/Build/Cesium"))
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let url = serde_json::from_str::<serde_json::Value>(&line).unwrap()["url"]
        .as_str()
        .unwrap()
        .to_string()
        + query;
    std::fs::create_dir_all(shot.parent().unwrap()).unwrap();
    let checks_file = tempfile::NamedTempFile::new().unwrap();
    if let Some(c) = checks {
        std::fs::write(checks_file.path(), serde_json::to_vec(c).unwrap()).unwrap();
    }
    let run = || {
        let mut cmd = Command::new("node");
        cmd.arg(web.join("browser_test.mjs")).arg(&url).arg(shot);
        if checks.is_some() {
            cmd.arg(checks_file.path());
        }
        cmd.output().expect("node runs")
    };
    let mut out = run();
    // Headless Chromium on a loaded 2-core machine has been seen to stall before its first tile
    // (no tile loaded, no request failed, the 480 s wait timed out) and pass on the next launch:
    // such a stall gets one more browser; every assertion below holds for the run that counts.
    let stalled = |o: &Output| {
        serde_json::from_slice::<serde_json::Value>(&o.stdout).is_ok_and(|r| {
            r["loaded"].as_u64() == Some(0)
                && r["failed"].as_u64() == Some(0)
                && r["error"].as_str().is_some_and(|e| e.contains("Timeout"))
        })
    };
    if stalled(&out) {
        eprintln!(
            "the browser stalled before its first tile, trying once more: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        out = run();
    }
    let _ = server.kill();
    let _ = server.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["ready"], true, "{r}");
    assert_eq!(r["failed"].as_u64(), Some(0), "{r}");
    assert!(r["error"].is_null(), "{r}");
    assert!(r["requests_failed"].as_array().unwrap().is_empty(), "{r}");
    assert!(r["loaded"].as_u64().unwrap() >= 1, "{r}");
    r
}

/// A GLB read back: its mesh in the working CRS, per-vertex UV and `COLOR_0`, its atlas.
pub struct TexturedGlb {
    /// Mesh.
    pub mesh: citytile::mesh::Mesh,
    /// Per vertex.
    pub uv: Vec<[f32; 2]>,
    /// Per vertex `COLOR_0`.
    pub colour: Vec<[u8; 3]>,
    /// The base colour texture.
    pub atlas: image::RgbImage,
    /// Its media type.
    pub mime: String,
}

/// Reads a GLB of the build: glTF is Y-up around the node's translation, (x, y, z) glTF is
/// (x, −z, y) in the local east/north/up frame at `origin` (the glTF index's frame origin).
pub fn read_glb(path: &Path, origin: [f64; 3]) -> TexturedGlb {
    let bytes = std::fs::read(path).unwrap();
    // The gltf crate refuses `KHR_mesh_quantization` (the default content): positions are read
    // here, as 16-bit integers times the node's scale where quantized.
    let g = gltf::Gltf::from_slice_without_validation(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let node = g.nodes().next().unwrap();
    let prim = node.mesh().unwrap().primitives().next().unwrap();
    let r = prim.reader(|_| Some(blob));
    let vertices: Vec<[f64; 3]> = rendered_positions(&node, &prim, blob)
        .into_iter()
        .map(|q| [q[0] + origin[0], -q[2] + origin[1], q[1] + origin[2]])
        .collect();
    let idx: Vec<u32> = r.read_indices().unwrap().into_u32().collect();
    let uv: Vec<[f32; 2]> = r.read_tex_coords(0).unwrap().into_f32().collect();
    let colour: Vec<[u8; 3]> = r.read_colors(0).unwrap().into_rgb_u8().collect();
    let tex = prim
        .material()
        .pbr_metallic_roughness()
        .base_color_texture()
        .expect("a textured node has a base colour texture");
    let gltf::image::Source::View { view, mime_type } = tex.texture().source().source() else {
        panic!("the atlas is embedded in the GLB");
    };
    let s = view.offset();
    let atlas = image::load_from_memory(&blob[s..s + view.length()])
        .unwrap()
        .to_rgb8();
    TexturedGlb {
        mesh: citytile::mesh::Mesh {
            vertices,
            faces: idx.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            density: None,
        },
        uv,
        colour,
        atlas,
        mime: mime_type.to_string(),
    }
}

/// One primitive's vertices of a GLB as a client styles them by class: (height in the
/// tileset's local frame, the class code its `_FEATURE_ID_0` row names in the
/// `EXT_structural_metadata` property table, `COLOR_0`), and the table's (code, name) rows.
pub struct GlbClasses {
    /// Per vertex.
    pub vertices: Vec<(f64, u8, [u8; 3])>,
    /// The property table's rows.
    pub rows: Vec<(u8, String)>,
}

/// Reads [`GlbClasses`] of primitive `prim` (0: the surface, 1: the trees) of a GLB, checking
/// the extensions' structure on the way (feature count, table, 8-byte aligned views).
pub fn glb_classes(path: &Path, prim: usize) -> GlbClasses {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice_without_validation(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let json: serde_json::Value = {
        let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        serde_json::from_slice(&bytes[20..20 + len]).unwrap()
    };
    let used: Vec<&str> = json["extensionsUsed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap())
        .collect();
    assert!(used.contains(&"EXT_mesh_features") && used.contains(&"EXT_structural_metadata"));
    let view = |i: u64| {
        let v = &json["bufferViews"][i as usize];
        let off = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        assert_eq!(off % 8, 0, "property table views are 8-byte aligned");
        &blob[off..off + v["byteLength"].as_u64().unwrap() as usize]
    };
    let table = &json["extensions"]["EXT_structural_metadata"]["propertyTables"][0];
    let count = table["count"].as_u64().unwrap() as usize;
    let codes = view(table["properties"]["code"]["values"].as_u64().unwrap()).to_vec();
    let names = view(table["properties"]["name"]["values"].as_u64().unwrap());
    let offsets: Vec<usize> = view(
        table["properties"]["name"]["stringOffsets"]
            .as_u64()
            .unwrap(),
    )
    .chunks(4)
    .map(|b| u32::from_le_bytes(b.try_into().unwrap()) as usize)
    .collect();
    assert_eq!((codes.len(), offsets.len()), (count, count + 1));
    let rows: Vec<(u8, String)> = (0..count)
        .map(|r| {
            let name = std::str::from_utf8(&names[offsets[r]..offsets[r + 1]]).unwrap();
            (codes[r], name.to_string())
        })
        .collect();
    let pj = &json["meshes"][0]["primitives"][prim];
    let ids = &pj["extensions"]["EXT_mesh_features"]["featureIds"][0];
    assert_eq!(ids["featureCount"].as_u64(), Some(count as u64));
    assert_eq!(
        (ids["attribute"].as_u64(), ids["propertyTable"].as_u64()),
        (Some(0), Some(0))
    );
    let node = g.nodes().next().unwrap();
    let p = node.mesh().unwrap().primitives().nth(prim).unwrap();
    let fa = &json["accessors"][pj["attributes"]["_FEATURE_ID_0"].as_u64().unwrap() as usize];
    assert_eq!(
        fa["componentType"].as_u64(),
        Some(5121),
        "unsigned byte feature IDs"
    );
    let fv = &json["bufferViews"][fa["bufferView"].as_u64().unwrap() as usize];
    let (base, stride) = (
        fv["byteOffset"].as_u64().unwrap_or(0) as usize,
        fv["byteStride"].as_u64().unwrap_or(1) as usize,
    );
    let heights: Vec<f64> = if prim == 0 {
        rendered_positions(&node, &p, blob)
            .iter()
            .map(|q| q[1])
            .collect()
    } else {
        let r = p.reader(|_| Some(blob));
        let (t, _, scale) = node.transform().decomposed();
        r.read_positions()
            .unwrap()
            .map(|q| f64::from(q[1] * scale[1]) + f64::from(t[1]))
            .collect()
    };
    let colours: Vec<[u8; 3]> = p
        .reader(|_| Some(blob))
        .read_colors(0)
        .unwrap()
        .into_rgb_u8()
        .collect();
    let vertices = (0..heights.len())
        .map(|i| {
            let row = blob[base + i * stride] as usize;
            assert!(row < count, "feature ID {row} of {count}");
            (heights[i], codes[row], colours[i])
        })
        .collect();
    GlbClasses { vertices, rows }
}

/// A GLB's vertices as (position in its tileset's local frame, as a renderer computes it from
/// the f32 or quantized i16 data, node scale and translation; glTF's `NORMAL`).
pub fn glb_positions_normals(path: &Path) -> Vec<([f64; 3], [f32; 3])> {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice_without_validation(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let node = g.nodes().next().unwrap();
    let prim = node.mesh().unwrap().primitives().next().unwrap();
    // Quantized content stores normals as normalized i8 (`KHR_mesh_quantization`): compare
    // those bytes as they are.
    let na = prim.get(&gltf::Semantic::Normals).unwrap();
    let nv = na.view().unwrap();
    let nstride = nv.stride().unwrap_or(na.size());
    let nbase = nv.offset() + na.offset();
    let normals: Vec<[f32; 3]> = (0..na.count())
        .map(|i| {
            let at = nbase + i * nstride;
            std::array::from_fn(|a| match na.data_type() {
                gltf::accessor::DataType::F32 => {
                    f32::from_le_bytes(blob[at + 4 * a..at + 4 * a + 4].try_into().unwrap())
                }
                gltf::accessor::DataType::I8 => f32::from(blob[at + a] as i8) / 127.0,
                other => panic!("normals as {other:?}"),
            })
        })
        .collect();
    rendered_positions(&node, &prim, blob)
        .into_iter()
        .zip(normals)
        .collect()
}

/// The positions of `prim` (f32, or quantized i16) in glTF's frame as a renderer computes them:
/// the f32 position times the node's scale, plus its translation.
fn rendered_positions(node: &gltf::Node, prim: &gltf::Primitive, blob: &[u8]) -> Vec<[f64; 3]> {
    let (t, _, scale) = node.transform().decomposed();
    let acc = prim.get(&gltf::Semantic::Positions).unwrap();
    let view = acc.view().unwrap();
    let stride = view.stride().unwrap_or(acc.size());
    let base = view.offset() + acc.offset();
    (0..acc.count())
        .map(|i| {
            let at = base + i * stride;
            let p: [f64; 3] = std::array::from_fn(|a| match acc.data_type() {
                gltf::accessor::DataType::F32 => f64::from(f32::from_le_bytes(
                    blob[at + 4 * a..at + 4 * a + 4].try_into().unwrap(),
                )),
                gltf::accessor::DataType::I16 => f64::from(i16::from_le_bytes(
                    blob[at + 2 * a..at + 2 * a + 2].try_into().unwrap(),
                )),
                other => panic!("positions as {other:?}"),
            });
            [0, 1, 2].map(|a| f64::from((p[a] * f64::from(scale[a])) as f32) + f64::from(t[a]))
        })
        .collect()
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Every cut through the tree (the roots, then each node replaced by its children, down to
/// the leaves) is one crack-free surface: edge-manifold, boundary only on the region's edge
/// and the rim where the surface ends beyond the data (`footprint`: no boundary edge within
/// 0.6 m of a point).
pub fn assert_every_cut_crack_free(dir: &Path, footprint: &citytile::coverage::Footprint) {
    let index = read_json(&dir.join("lod/index.json"));
    let nodes: std::collections::HashMap<String, &serde_json::Value> = index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| (n["key"].to_string(), n))
        .collect();
    let cell = read_json(&dir.join("meshes/index.json"))["cell_size"]
        .as_f64()
        .unwrap();
    let mut cut: Vec<&serde_json::Value> = index["roots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| nodes[&k.to_string()])
        .collect();
    let mut cuts = 0;
    loop {
        let meshes: Vec<(String, citytile::mesh::Mesh)> = cut
            .iter()
            .map(|n| {
                let f = std::fs::File::open(dir.join(n["file"].as_str().unwrap())).unwrap();
                (n["file"].to_string(), citytile::mesh::ply::read(f).unwrap())
            })
            .collect();
        let u = union(&meshes);
        let topo = u.topology();
        // Simplification may pinch two sheets along an edge (not a crack: see lod.rs); the
        // full-resolution cut has none.
        let pinched = topo.non_manifold_edges as f64 / u.faces.len() as f64;
        eprintln!(
            "cut {cuts}: {} nodes, {} faces, {:.3}% pinched edges",
            cut.len(),
            u.faces.len(),
            100.0 * pinched
        );
        assert!(pinched < 0.01, "cut {cuts}: {topo:?}");
        assert_eq!(topo.misoriented_edges, 0, "cut {cuts}: {topo:?}");
        if cut
            .iter()
            .all(|n| n["children"].as_array().unwrap().is_empty())
        {
            assert_eq!(topo.non_manifold_edges, 0, "leaves: {topo:?}");
        }
        let (lo, hi) = u.bounds();
        let inner = cracks_in_data(&u, footprint, 0.6);
        assert_eq!(inner, 0, "cut {cuts} ({} nodes) has cracks", cut.len());
        // The outer edge is the region's, on grid planes.
        assert!((lo[0] / cell).fract() == 0.0 && (hi[1] / cell).fract() == 0.0);
        cuts += 1;
        if cut
            .iter()
            .all(|n| n["children"].as_array().unwrap().is_empty())
        {
            break;
        }
        cut = cut
            .iter()
            .flat_map(|n| {
                let c = n["children"].as_array().unwrap();
                if c.is_empty() {
                    vec![*n]
                } else {
                    c.iter().map(|k| nodes[&k.to_string()]).collect()
                }
            })
            .collect();
    }
    assert!(cuts >= 3, "{cuts} cuts");
}

/// Writes `img` as an 8-bit RGB GeoTIFF in strips of 16 rows ([`geotiff`]): the top-left
/// corner of its top-left pixel at `origin` (x, y), square pixels of `pixel` metres, north up;
/// `epsg` as the projected CRS key.
pub fn write_geotiff(
    path: &Path,
    img: &image::RgbImage,
    origin: [f64; 2],
    pixel: f64,
    epsg: Option<u16>,
) {
    geotiff::write_image(
        path,
        img,
        geotiff::Georef {
            origin,
            pixel,
            epsg,
        },
    )
    .unwrap();
}

/// Renders textured GLBs (read by [`read_glb`]) together from `view`: base colour texture
/// (bilinear) times `COLOR_0`, as glTF defines it; also which pixels show them.
pub fn render_textured(
    parts: &[&TexturedGlb],
    view: &citytile::texture::camera::View,
) -> (image::RgbImage, Vec<bool>) {
    let mut mesh = citytile::mesh::Mesh::default();
    // Per face of the merged mesh: (part, face in part).
    let mut owner = Vec::new();
    for (k, p) in parts.iter().enumerate() {
        mesh.append(&p.mesh);
        owner.extend((0..p.mesh.faces.len()).map(|f| (k, f)));
    }
    citytile::texture::render::render(&mesh, view, |h| {
        let (k, f) = owner[h.face as usize];
        let p = parts[k];
        let tri = p.mesh.faces[f];
        let (mut u, mut v, mut c) = (0.0, 0.0, [0.0; 3]);
        for (&w, &vi) in h.bary.iter().zip(&tri) {
            let vi = vi as usize;
            u += w * f64::from(p.uv[vi][0]);
            v += w * f64::from(p.uv[vi][1]);
            for (a, cc) in c.iter_mut().enumerate() {
                *cc += w * f64::from(p.colour[vi][a]);
            }
        }
        let t = citytile::texture::pixels::bilinear(
            &p.atlas,
            u * f64::from(p.atlas.width()),
            v * f64::from(p.atlas.height()),
        );
        std::array::from_fn(|a| (f64::from(t[a]) * c[a] / 255.0).round() as u8)
    })
}

/// Of 12 hue bins, how many hold at least 1% of the screenshot's saturated pixels.
pub fn hue_spread(img: &image::RgbImage) -> usize {
    let mut bins = [0usize; 12];
    let mut n = 0;
    for p in img.pixels() {
        let [r, g, b] = p.0.map(|c| f64::from(c) / 255.0);
        let (mx, mn) = (r.max(g).max(b), r.min(g).min(b));
        if mx - mn < 0.15 || mx < 0.15 {
            continue;
        }
        let d = mx - mn;
        let h = if mx == r {
            ((g - b) / d).rem_euclid(6.0)
        } else if mx == g {
            (b - r) / d + 2.0
        } else {
            (r - g) / d + 4.0
        };
        bins[((h / 6.0 * 12.0) as usize).min(11)] += 1;
        n += 1;
    }
    bins.iter().filter(|&&c| c * 100 >= n.max(1)).count()
}

/// The frame origin (x, y, z in the working CRS) of a build's GLBs (`gltf/index.json`).
pub fn frame_origin(build: &Path) -> [f64; 3] {
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(build.join("gltf/index.json")).unwrap()).unwrap();
    let o = &index["frame_origin_crs"];
    [0, 1, 2].map(|a| o[a].as_f64().unwrap())
}
