//! The build's output on the six Montpellier LiDAR tiles: the tileset against the 3D Tiles 1.1
//! rules, every GLB through the Khronos glTF validator, the serve
//! command's HTTP behaviour, and CesiumJS in headless Chromium streaming the city.

mod common;

use common::{ok, union};
use serde_json::Value;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The tests of this file run one at a time: the CesiumJS test renders in software, and with
/// the others measuring and validating millions of faces beside it on two cores it timed out.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// One build of the Montpellier example shared by the tests of this file.
fn build() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = common::montpellier_copy();
        ok(dir.path(), &["-q", "build", "region.toml"]);
        dir
    })
    .path()
}

/// A build of a copy of the example with `line` added to its `[output]`.
fn built_with(line: &str) -> tempfile::TempDir {
    let copy = common::montpellier_copy();
    let region = copy.path().join("region.toml");
    let text = std::fs::read_to_string(&region).unwrap();
    std::fs::write(
        &region,
        text.replace("dir = \"build\"", &format!("dir = \"build\"\n{line}")),
    )
    .unwrap();
    ok(copy.path(), &["-q", "build", "region.toml"]);
    copy
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn boxes_inside(child: &[f64], parent: &[f64]) -> bool {
    // Axis-aligned boxes: centre (0..3) and half axes on the diagonal (3, 7, 11).
    (0..3).all(|a| {
        let h = [3, 7, 11][a];
        child[a] - child[h] >= parent[a] - parent[h] - 1e-6
            && child[a] + child[h] <= parent[a] + parent[h] + 1e-6
    })
}

/// The GLB's JSON chunk and its POSITION min/max scaled and moved by the node's transform
/// (`KHR_mesh_quantization` content stores integers and the step as the node's scale), z-up.
fn glb_bounds(path: &Path) -> ([f64; 3], [f64; 3]) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[0..4], b"glTF");
    assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 2);
    assert_eq!(
        u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize,
        b.len()
    );
    let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
    assert_eq!(&b[16..20], b"JSON");
    let j: Value = serde_json::from_slice(&b[20..20 + n]).unwrap();
    let acc = &j["accessors"][j["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
        .as_u64()
        .unwrap() as usize];
    let t: Vec<f64> = j["nodes"][0]["translation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let v = |k: &str| -> Vec<f64> {
        acc[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let s: Vec<f64> = j["nodes"][0]["scale"].as_array().map_or(vec![1.0; 3], |a| {
        a.iter().map(|v| v.as_f64().unwrap()).collect()
    });
    let (lo, hi) = (v("min"), v("max"));
    let (lo, hi): (Vec<f64>, Vec<f64>) = (0..3)
        .map(|a| (lo[a] * s[a], hi[a] * s[a]))
        .map(|(x, y)| (x.min(y), x.max(y)))
        .unzip();
    // Y-up (x, y, z) → z-up (x, −z, y).
    let lo_z = [t[0] + lo[0], -(t[2] + hi[2]), t[1] + lo[1]];
    let hi_z = [t[0] + hi[0], -(t[2] + lo[2]), t[1] + hi[1]];
    (lo_z, hi_z)
}

/// Geodetic latitude and longitude (degrees) of an ECEF point on WGS 84.
fn geodetic(p: [f64; 3]) -> (f64, f64) {
    let (a, f) = (6_378_137.0f64, 1.0 / 298.257_223_563);
    let e2 = f * (2.0 - f);
    let lon = p[1].atan2(p[0]);
    let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
    let mut lat = p[2].atan2(r * (1.0 - e2));
    for _ in 0..5 {
        let n = a / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        let h = r / lat.cos() - n;
        lat = p[2].atan2(r * (1.0 - e2 * n / (n + h)));
    }
    (lat.to_degrees(), lon.to_degrees())
}

/// Required fields, geometric errors non-increasing downward (leaves 0), child boxes inside
/// their parents, GLB content inside its box, every content URI resolving, the root transform
/// placing the city at Montpellier, and a re-run giving the same bytes.
#[test]
fn tileset_follows_the_3d_tiles_rules() {
    let _serial = serial();
    let dir = build().join("build");
    let ts = json(&dir.join("tileset.json"));
    assert_eq!(ts["asset"]["version"], "1.1");
    assert!(ts["asset"]["tilesetVersion"]
        .as_str()
        .is_some_and(|v| v.len() >= 8));
    let top = ts["geometricError"].as_f64().unwrap();
    let root = &ts["root"];
    assert_eq!(root["refine"], "REPLACE");
    assert!(top >= root["geometricError"].as_f64().unwrap());
    // Clients draw nothing if the whole tileset's error is below their screen-space error.
    assert!(top > 50.0, "{top}");

    let m: Vec<f64> = root["transform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(m.len(), 16);
    let (lat, lon) = geodetic([m[12], m[13], m[14]]);
    assert!(
        (43.55..43.70).contains(&lat) && (3.80..3.95).contains(&lon),
        "{lat} {lon}"
    );
    let col = |k: usize| [m[4 * k], m[4 * k + 1], m[4 * k + 2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for k in 0..3 {
        // Lambert-93's scale factor is within 0.1% of 1 here.
        assert!(
            (dot(col(k), col(k)).sqrt() - 1.0).abs() < 1e-3,
            "column {k}"
        );
        for l in k + 1..3 {
            assert!(dot(col(k), col(l)).abs() < 1e-3, "columns {k} {l}");
        }
    }
    let up = col(2);
    let r = [m[12], m[13], m[14]];
    let rl = dot(r, r).sqrt();
    assert!(dot(up, r) / rl > 0.99, "z points up");

    let mut stack = vec![(root.clone(), None::<(Vec<f64>, f64)>)];
    let (mut tiles, mut leaves) = (0, 0);
    while let Some((t, parent)) = stack.pop() {
        tiles += 1;
        let b: Vec<f64> = t["boundingVolume"]["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(b.len(), 12);
        let e = t["geometricError"].as_f64().unwrap();
        assert!(e >= 0.0);
        if let Some((pb, pe)) = &parent {
            assert!(e <= *pe, "child error {e} above parent {pe}");
            assert!(boxes_inside(&b, pb), "{b:?} not inside {pb:?}");
        }
        if let Some(uri) = t["content"]["uri"].as_str() {
            let f = dir.join(uri);
            assert!(f.is_file(), "{uri} does not resolve");
            let (lo, hi) = glb_bounds(&f);
            for a in 0..3 {
                let h = [3, 7, 11][a];
                assert!(
                    lo[a] >= b[a] - b[h] - 1e-4 && hi[a] <= b[a] + b[h] + 1e-4,
                    "{uri}: content {lo:?}..{hi:?} outside its box {b:?}"
                );
            }
        }
        match t["children"].as_array() {
            Some(c) => {
                for c in c {
                    stack.push((c.clone(), Some((b.clone(), e))));
                }
            }
            None => {
                leaves += 1;
                assert_eq!(e, 0.0, "leaves are the full-resolution tiles");
            }
        }
    }
    assert_eq!(leaves, 6);
    assert!(tiles > 6);

    // The plain glTF index: every tile, then the GLB holding it at each level up to the root,
    // each existing, errors growing upward.
    let gi = json(&dir.join("gltf/index.json"));
    let per = gi["tiles"].as_array().unwrap();
    assert_eq!(per.len(), 6);
    let root_file = format!("../{}", root["content"]["uri"].as_str().unwrap_or("none"));
    for t in per {
        let levels = t["levels"].as_array().unwrap();
        assert_eq!(levels[0]["level"], 0);
        assert_eq!(
            levels.last().unwrap()["file"].as_str().unwrap(),
            root_file,
            "{t}"
        );
        let mut last = -1.0;
        for l in levels {
            assert!(
                dir.join("gltf").join(l["file"].as_str().unwrap()).is_file(),
                "{l}"
            );
            let e = l["geometric_error"].as_f64().unwrap();
            assert!(e >= last, "{t}");
            last = e;
        }
    }

    // Re-run: nothing rebuilt, identical bytes.
    let snap = |d: &Path| {
        let mut v = common::snapshot(&d.join("tiles"));
        v.push((
            "tileset.json".into(),
            std::fs::read(d.join("tileset.json")).unwrap(),
        ));
        v
    };
    let before = snap(&dir);
    let out: Value =
        serde_json::from_str(&ok(build(), &["--json", "-q", "build", "region.toml"])).unwrap();
    assert_eq!(out["lod"]["built"].as_u64(), Some(0), "{out}");
    common::assert_same(&snap(&dir), &before);
}

/// The Khronos glTF validator reports no error and no warning for any GLB.
#[test]
fn glbs_pass_the_khronos_validator() {
    let _serial = serial();
    let dir = build().join("build/tiles");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    files.sort();
    assert!(files.len() > 6);
    // The quantized variant (`[output] quantize`) of a leaf and of the root, too.
    let qdir = tempfile::tempdir().unwrap();
    let index = json(&build().join("build/lod/index.json"));
    for n in index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .take(1)
        .chain(index["nodes"].as_array().unwrap().last())
    {
        let f =
            std::fs::File::open(build().join("build").join(n["file"].as_str().unwrap())).unwrap();
        let m = citytile::mesh::ply::read(f).unwrap();
        let c: [f64; 3] = std::array::from_fn(|a| {
            0.5 * (n["min"][a].as_f64().unwrap() + n["max"][a].as_f64().unwrap())
        });
        let half = (0..3)
            .map(|a| 0.5 * (n["max"][a].as_f64().unwrap() - n["min"][a].as_f64().unwrap()))
            .fold(0.0, f64::max);
        let q = 2f64.powf(((half + 1.0) / 32000.0).log2().ceil());
        let bytes = citytile::glb::write_glb(&m, c, [0.0, 50.0], Some(q)).unwrap();
        let plain = citytile::glb::write_glb(&m, c, [0.0, 50.0], None).unwrap();
        // Measured 0.77 (the 32-bit indices stay).
        assert!(
            bytes.len() * 100 < plain.len() * 85,
            "quantized {} vs {}",
            bytes.len(),
            plain.len()
        );
        let p = qdir.path().join(format!("q{}.glb", files.len()));
        std::fs::write(&p, bytes).unwrap();
        files.push(p);
    }
    let refs: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
    common::validate_glbs(&refs);
}

fn get(url_host: &str, path: &str, extra: &str) -> (u16, String, Vec<u8>) {
    let mut s = std::net::TcpStream::connect(url_host).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {url_host}\r\n{extra}Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).unwrap();
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let code = head.split(' ').nth(1).unwrap().parse().unwrap();
    (code, head, buf[split + 4..].to_vec())
}

/// `serve`: content types, CORS, revalidation of tileset.json, 304s, and no way out of DIR.
#[test]
fn serve_speaks_http_for_3d_tiles_clients() {
    let _serial = serial();
    let dir = build().join("build");
    let running = citytile::serve::start(&citytile::serve::ServeOptions {
        dir: dir.clone(),
        bind: "127.0.0.1".into(),
        port: 0,
        cesium: None,
    })
    .unwrap();
    let host = running
        .url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string();
    let (code, head, body) = get(&host, "/tileset.json", "");
    assert_eq!(code, 200);
    let h = head.to_ascii_lowercase();
    assert!(h.contains("content-type: application/json"), "{head}");
    assert!(h.contains("access-control-allow-origin: *"), "{head}");
    assert!(h.contains("cache-control: no-cache"), "{head}");
    assert_eq!(body, std::fs::read(dir.join("tileset.json")).unwrap());
    let etag = head
        .lines()
        .find(|l| l.to_ascii_lowercase().starts_with("etag:"))
        .unwrap()
        .split_once(':')
        .unwrap()
        .1
        .trim()
        .to_string();
    let (code, _, _) = get(
        &host,
        "/tileset.json",
        &format!("If-None-Match: {etag}\r\n"),
    );
    assert_eq!(code, 304);
    let glb = std::fs::read_dir(dir.join("tiles"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .find(|n| n.to_string_lossy().ends_with(".glb"))
        .unwrap();
    let (code, head, body) = get(
        &host,
        &format!("/tiles/{}?v=abc", glb.to_string_lossy()),
        "",
    );
    assert_eq!(code, 200);
    assert!(head
        .to_ascii_lowercase()
        .contains("content-type: model/gltf-binary"));
    assert!(head.to_ascii_lowercase().contains("max-age"));
    assert_eq!(&body[..4], b"glTF");
    for bad in [
        "/../region.toml",
        "/tiles/../../region.toml",
        "/%2e%2e/region.toml",
    ] {
        let (code, _, body) = get(&host, bad, "");
        assert!(code == 403, "{bad}: {code}");
        assert!(!String::from_utf8_lossy(&body).contains("[region]"));
    }
    assert_eq!(get(&host, "/nope.json", "").0, 404);
    let (code, head, body) = get(&host, "/", "");
    assert_eq!(code, 200);
    assert!(head.to_ascii_lowercase().contains("text/html"));
    assert!(String::from_utf8_lossy(&body).contains("Cesium3DTileset.fromUrl"));
    running.stop();
}

/// CesiumJS (npm `cesium`) in Debian's headless Chromium loads the city through `citytile
/// serve`: every tile loads, none fails, and the screenshot shows the city, not an empty globe.
/// Then two low oblique views, one from beyond the region's southern edge and one at street
/// level, both streaming the leaves (screen-space error 1 px), pass the pixel checks of
/// `tools/web/view_checks.mjs`: nothing is drawn below the lowest data near it (such as a skirt
/// hanging at the region's edge), and the shading of the normals jumps no more across tile
/// borders than across lines inside the tiles (no seam lines). Each check is seen to fail on
/// what it looks for: a floor raised 5 m flags a fifth of the city or more (the ground), a 0.12
/// shading step added on one side of the borders shows as a seam. The screenshots are kept in
/// `target/test-artifacts/`.
#[test]
fn cesium_streams_the_city() {
    let _serial = serial();
    let artifacts = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts");
    let shot = artifacts.join("cesium-montpellier.png");
    let points: Vec<[f64; 3]> = std::fs::read_dir(build().join("data"))
        .unwrap()
        .flat_map(|e| common::read_las(&e.unwrap().path()))
        .filter(|p| p.3 != 7 && p.3 != 18)
        .map(|p| [p.0, p.1, p.2])
        .collect();
    let views = [
        common::View {
            name: "edge",
            hpr: [0.0, -0.2, 1.3],
            sse: 1.0,
            shot: artifacts.join("cesium-montpellier-edge.png"),
        },
        common::View {
            name: "street",
            hpr: [3.3, -0.15, 0.35],
            sse: 1.0,
            shot: artifacts.join("cesium-montpellier-street.png"),
        },
    ];
    let checks = common::view_checks(&build().join("build"), &points, 50.0, &views);
    let r = common::cesium_views(&build().join("build"), &shot, "", Some(&checks));
    assert!(
        r["city_pixels"].as_f64().unwrap() > 0.05,
        "the city covers too little: {r}"
    );
    assert!(std::fs::metadata(&shot).unwrap().len() > 10_000);
    eprintln!("views: {}", r["views"]);
    let got = r["views"].as_array().unwrap();
    assert_eq!(got.len(), 2, "{r}");
    for v in got {
        let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
        assert!(f("city_pixels") > 0.05, "the city covers too little: {v}");
        assert!(f("below_floor") < 0.001, "drawn below the data: {v}");
        assert!(
            f("below_floor_raised") > 0.2,
            "the floor check sees nothing: {v}"
        );
        let (seam, control, added) = (&v["seam"], &v["control"], &v["seam_added"]);
        for s in [seam, control, added] {
            assert!(s["pairs"].as_u64().unwrap() >= 200, "too few pairs: {v}");
        }
        let jump = |s: &Value| s["jump"].as_f64().unwrap();
        assert!(
            jump(seam) <= 1.5 * jump(control) + 3.0,
            "the shading jumps across tile borders: {v}"
        );
        assert!(
            jump(added) > 1.5 * jump(control) + 3.0,
            "the seam check does not see a seam: {v}"
        );
    }
    for v in &views {
        assert!(std::fs::metadata(&v.shot).unwrap().len() > 10_000);
    }
}

/// `citytile eval --mesh tileset.json` reads the leaves' GLBs back into the working CRS and
/// welds their borders: the same mesh as the published leaves (`lod/leaf_*.ply.zst`, welded
/// where their bits are equal), so the same counts, topology and distances up to f32 rounding.
/// Unquantized here: 16-bit positions merge vertex pairs closer than their step (below 1 mm).
#[test]
fn eval_reads_the_tileset_back_as_the_published_leaves() {
    let _serial = serial();
    let copy = built_with("quantize = false");
    let dir = copy.path();
    let mut tiles = Vec::new();
    for e in std::fs::read_dir(dir.join("build/lod")).unwrap().flatten() {
        let p = e.path();
        if p.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("leaf_")
        {
            let m = citytile::mesh::ply::read_any(&p).unwrap();
            tiles.push((p.display().to_string(), m));
        }
    }
    tiles.sort_by(|a, b| a.0.cmp(&b.0));
    let stitched = union(&tiles);
    let mut bytes = Vec::new();
    citytile::mesh::ply::write(&mut bytes, &stitched, "published leaves").unwrap();
    std::fs::write(dir.join("stitched.ply"), bytes).unwrap();
    let cloud = "data/test_data_77055_627755_LA93_IGN69.laz";
    let eval = |mesh: &str| -> Value {
        serde_json::from_str(&ok(
            dir,
            &["--json", "eval", "--mesh", mesh, "--cloud", cloud],
        ))
        .unwrap()
    };
    let want = eval("stitched.ply");
    let got = eval("build/tileset.json");
    for k in [
        "faces",
        "vertices",
        "boundary_edges",
        "holes",
        "non_manifold_edges",
        "components",
        "points",
    ] {
        assert_eq!(got[k], want[k], "{k}: {got} vs {want}");
    }
    assert!(want["faces"].as_u64().unwrap() > 100_000, "{want}");
    for k in ["c2m_mean", "c2m_median", "c2m_p95", "c2m_max"] {
        let (g, w) = (got[k].as_f64().unwrap(), want[k].as_f64().unwrap());
        assert!((g - w).abs() < 1e-4, "{k}: {g} vs {w}");
    }
    // One GLB on its own, in the tileset's local frame: its own faces, read without error.
    let leaf = std::fs::read_dir(dir.join("build/tiles"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("0_"))
        .unwrap();
    let m = citytile::mesh_file::read_mesh_file(&leaf).unwrap();
    assert!(m.faces.len() > 10_000 && m.topology().non_manifold_edges == 0);
}

/// `[output] draco = true` on the example: the same leaves and nodes, their quantized content
/// compressed with `KHR_draco_mesh_compression`. Every GLB passes the Khronos validator, the
/// GLBs are several times smaller, `eval` reads the tileset back as exactly the quantized
/// build's surface (Draco codes the 16-bit integers losslessly), and CesiumJS decodes and
/// draws every tile.
#[test]
fn draco_content_validates_reads_back_exactly_and_streams() {
    let _serial = serial();
    let copy = built_with("draco = true");
    let glbs = |dir: &Path| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("build/tiles"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "glb"))
            .collect();
        v.sort();
        v
    };
    let (packed, plain) = (glbs(copy.path()), glbs(build()));
    assert_eq!(packed.len(), plain.len());
    let bytes =
        |v: &[PathBuf]| -> u64 { v.iter().map(|p| std::fs::metadata(p).unwrap().len()).sum() };
    let (b_packed, b_plain) = (bytes(&packed), bytes(&plain));
    // Measured 0.146 on the example.
    assert!(
        b_packed * 4 < b_plain,
        "Draco {b_packed} vs quantized {b_plain} bytes"
    );
    for p in &packed {
        let b = std::fs::read(p).unwrap();
        let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        let j: Value = serde_json::from_slice(&b[20..20 + n]).unwrap();
        assert!(
            j["extensionsRequired"]
                .as_array()
                .unwrap()
                .iter()
                .any(|e| e == "KHR_draco_mesh_compression"),
            "{}",
            p.display()
        );
    }
    // The validator checks the GLBs but not inside the Draco streams (it reports the
    // extension as one it cannot validate): the decoded GLBs go through it too, which checks
    // the decoded data against the accessors (counts, bounds, index ranges).
    let decoded = tempfile::tempdir().unwrap();
    let mut files = packed.clone();
    for p in &packed {
        let plain = citytile::glb::draco::decompress(&std::fs::read(p).unwrap()).unwrap();
        let out = decoded.path().join(p.file_name().unwrap());
        std::fs::write(&out, plain).unwrap();
        files.push(out);
    }
    let refs: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
    common::validate_glbs(&refs);
    let cloud = "data/test_data_77055_627755_LA93_IGN69.laz";
    let eval = |dir: &Path| -> Value {
        serde_json::from_str(&ok(
            dir,
            &[
                "--json",
                "eval",
                "--mesh",
                "build/tileset.json",
                "--cloud",
                &copy.path().join(cloud).display().to_string(),
            ],
        ))
        .unwrap()
    };
    let (got, want) = (eval(copy.path()), eval(build()));
    // Not `vertices`: a quantized GLB keeps the vertices whose slivers it leaves out
    // (unreferenced), Draco drops them.
    for k in [
        "faces",
        "points",
        "holes",
        "non_manifold_edges",
        "components",
        "c2m_median",
        "c2m_p95",
        "c2m_max",
    ] {
        assert_eq!(got[k], want[k], "{k}: {got} vs {want}");
    }
    // The mean sums in another order; the weld across GLBs meets vertices in another order
    // and pairs the few that 16-bit positions merge otherwise (measured: 3,800 against 3,802
    // boundary edges).
    let (g, w) = (
        got["c2m_mean"].as_f64().unwrap(),
        want["c2m_mean"].as_f64().unwrap(),
    );
    assert!((g - w).abs() < 1e-9, "c2m_mean {g} vs {w}");
    let (g, w) = (
        got["boundary_edges"].as_f64().unwrap(),
        want["boundary_edges"].as_f64().unwrap(),
    );
    assert!((g - w).abs() <= 0.002 * w, "boundary_edges {g} vs {w}");
    assert!(want["faces"].as_u64().unwrap() > 100_000, "{want}");
    let artifacts = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts");
    // Close, with a screen-space error of 1 px: the root refines into the two nodes above the
    // leaves (which hold the leaves' full geometry: their geometric error is 0).
    let shot = artifacts.join("cesium-montpellier-draco.png");
    let r = common::cesium_loads_at(&copy.path().join("build"), &shot, "?sse=1&range=1.2");
    assert!(
        r["city_pixels"].as_f64().unwrap() > 0.05,
        "the city covers too little: {r}"
    );
    assert!(
        r["loaded"].as_u64().unwrap() >= 3,
        "the root did not refine: {r}"
    );
}
