//! `citytile build` meshes every tile: real LiDAR (the six Montpellier tiles), reuse on re-runs,
//! thread-count independence of every output, resumption after SIGKILL, and `[mesh]` errors.

mod common;

use common::{bad_input, montpellier_copy, ok, snapshot};

fn build_json(dir: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["--json", "-q", "build", "region.toml"];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(dir, &args)).unwrap()
}

/// Every tile meshes into a finite, edge-manifold surface inside its skirt bounds; a re-run
/// reuses every mesh (same bytes); changing `[mesh]` re-meshes.
#[test]
fn montpellier_tiles_mesh_and_are_reused() {
    let dir = montpellier_copy();
    let v = build_json(dir.path(), &[]);
    let m = &v["mesh"];
    assert_eq!(
        (
            m["meshed"].as_u64(),
            m["reused"].as_u64(),
            m["empty"].as_u64()
        ),
        (Some(6), Some(0), Some(0)),
        "{m}"
    );
    assert_eq!(
        m["cell_size"].as_f64(),
        Some(0.25),
        "25 pts/m² → 0.25 m cells"
    );
    let meshes = dir.path().join("build/meshes");
    let index: serde_json::Value =
        serde_json::from_slice(&std::fs::read(meshes.join("index.json")).unwrap()).unwrap();
    let tiles = index["tiles"].as_array().unwrap();
    assert_eq!(tiles.len(), 6);
    for t in tiles {
        let mesh = citytile::mesh::ply::read(
            std::fs::File::open(meshes.join(t["file"].as_str().unwrap())).unwrap(),
        )
        .unwrap();
        assert_eq!(mesh.faces.len() as u64, t["faces"].as_u64().unwrap());
        assert!(mesh.faces.len() > 50_000 && mesh.all_finite(), "{t}");
        let topo = mesh.topology();
        assert_eq!(
            (topo.non_manifold_edges, topo.misoriented_edges),
            (0, 0),
            "{t}: {topo:?}"
        );
        // Key i_j: core [50 i, 50 i + 50) × [50 j, 50 j + 50), skirt 4 m.
        let key = t["key"].as_str().unwrap();
        let (i, j) = key.split_once('_').unwrap();
        let (x0, y0) = (
            i.parse::<f64>().unwrap() * 50.0 - 4.0,
            j.parse::<f64>().unwrap() * 50.0 - 4.0,
        );
        for p in &mesh.vertices {
            assert!(
                p[0] >= x0 - 0.5 && p[0] <= x0 + 58.5 && p[1] >= y0 - 0.5 && p[1] <= y0 + 58.5,
                "{key}: vertex {p:?}"
            );
        }
    }
    let before = snapshot(&dir.path().join("build"));
    let mtimes = modified(&dir.path().join("build"));
    let v = build_json(dir.path(), &[]);
    assert_eq!(
        (v["mesh"]["meshed"].as_u64(), v["mesh"]["reused"].as_u64()),
        (Some(0), Some(6))
    );
    assert_eq!(
        v["tiles"]["glb_written"].as_u64(),
        Some(0),
        "{}",
        v["tiles"]
    );
    // Nothing changed: no file is rewritten (same bytes and same modification times).
    common::assert_same(&snapshot(&dir.path().join("build")), &before);
    assert_eq!(modified(&dir.path().join("build")), mtimes);

    let region = dir.path().join("region.toml");
    let text = std::fs::read_to_string(&region).unwrap();
    std::fs::write(&region, format!("{text}\n[mesh]\npoint_weight = 4.0\n")).unwrap();
    let v = build_json(dir.path(), &[]);
    assert_eq!(
        v["mesh"]["meshed"].as_u64(),
        Some(6),
        "settings changed: every tile re-meshed"
    );
}

/// Modification times of every file in the build but the run reports and the source digest
/// cache (a file hashed within 2 s of its modification is hashed again next time, and its
/// cache entry rewritten; see `Plan::source_digests`).
fn modified(dir: &std::path::Path) -> Vec<(String, std::time::SystemTime)> {
    let mut out: Vec<_> = walk(dir)
        .into_iter()
        .filter(|p| {
            !p.ends_with("report.json")
                && !p.ends_with("report.html")
                && !p.ends_with(".lock")
                && !p.ends_with("source-digests.json")
        })
        .map(|p| {
            let t = std::fs::metadata(&p).unwrap().modified().unwrap();
            (p.display().to_string(), t)
        })
        .collect();
    out.sort();
    out
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// One thread or two: the same mesh files, byte for byte.
#[test]
fn build_meshes_do_not_depend_on_threads() {
    let a = montpellier_copy();
    let b = montpellier_copy();
    ok(a.path(), &["-q", "--threads", "1", "build", "region.toml"]);
    ok(b.path(), &["-q", "--threads", "2", "build", "region.toml"]);
    // Every output: meshes, LOD nodes, GLBs, tileset.json, the glTF index.
    common::assert_same(
        &snapshot(&b.path().join("build")),
        &snapshot(&a.path().join("build")),
    );
}

/// A build killed (SIGKILL) at many points of its run — solve, stitch, LOD, GLB writing —
/// resumes, and the re-run's output is byte-identical to an uninterrupted build's.
#[test]
fn killed_builds_resume_to_identical_output() {
    let reference = montpellier_copy();
    let t = std::time::Instant::now();
    ok(reference.path(), &["-q", "build", "region.toml"]);
    let full = t.elapsed();
    let want = snapshot(&reference.path().join("build"));
    let dir = montpellier_copy();
    for k in 1..=6u32 {
        let mut child = common::spawn(dir.path(), &["-q", "build", "region.toml"]);
        std::thread::sleep(full * k / 7);
        let _ = child.kill(); // SIGKILL: no cleanup runs
        let _ = child.wait();
    }
    // A kill in the middle of any stage's write leaves its temporary file; plant one in every
    // folder a build writes, so the sweep is tested whatever the timing of the kills above.
    for sub in [
        "",
        "chunks",
        "meshes",
        "meshes/parts",
        "lod",
        "tiles",
        "gltf",
    ] {
        let folder = dir.path().join("build").join(sub);
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(folder.join(".half.tmp-99999-0"), b"partial").unwrap();
    }
    ok(dir.path(), &["-q", "build", "region.toml"]);
    common::assert_same(&snapshot(&dir.path().join("build")), &want);
}

/// A build crashed (aborted, leaving the file being written half-done, as a power loss would)
/// at its first write, the re-run at its second, the next at its third, and so on until a run
/// finishes: the crashes land all along the pipeline (ingest, solves, stitches, LOD, GLBs,
/// indexes, publishing), each one on a half-written file. After every crash the published tileset is
/// whole (every GLB it names is there), and the end result is byte-identical to an
/// uninterrupted build.
#[test]
fn crashes_along_the_pipeline_resume_to_identical_output() {
    use std::os::unix::process::ExitStatusExt;
    let reference = montpellier_copy();
    ok(reference.path(), &["-q", "build", "region.toml"]);
    let want = snapshot(&reference.path().join("build"));
    let dir = montpellier_copy();
    let build = dir.path().join("build");
    let mut crashes = 0;
    for k in 1.. {
        assert!(k < 1000, "no run finished");
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_citytile"))
            .args(["-q", "build", "region.toml"])
            .env("CITYTILE_CRASH_AT_WRITE", k.to_string())
            .current_dir(dir.path())
            .output()
            .unwrap();
        if out.status.success() {
            break;
        }
        assert_eq!(
            out.status.signal(),
            Some(6),
            "run {k} should abort at its write {k}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        crashes += 1;
        if build.join("tileset.json").exists() {
            for f in glb_files(&build.join("tileset.json")) {
                assert!(build.join(&f).is_file(), "after crash {k}: {f} is missing");
            }
        }
    }
    // About 60 files are written in all; run k does k − 1 of them before it crashes.
    assert!(crashes >= 8, "only {crashes} crash points");
    common::assert_same(&snapshot(&build), &want);
}

/// Bad `[mesh]` settings are input errors that name the file, line and key.
#[test]
fn bad_mesh_settings_are_named() {
    let dir = montpellier_copy();
    let region = dir.path().join("region.toml");
    let text = std::fs::read_to_string(&region).unwrap();
    for (extra, want) in [
        (
            "[mesh]\nalgorithm = \"marching-squares\"\n",
            "algorithm `marching-squares` is not known",
        ),
        (
            "[mesh]\nalgorithm = \"ball-pivoting\"\n",
            "citytile compare region.toml --algorithms ball-pivoting",
        ),
        ("[mesh]\ndegree = 2\n", "degree: only 1"),
        (
            "[mesh]\ncell_size = 0.5\ndepth = 9\n",
            "either cell_size or depth",
        ),
        ("[mesh]\ncell_size = -1.0\n", "cell_size must be a positive"),
        ("[mesh]\npoint_wieght = 2\n", "point_weight"),
        (
            "[mesh]\ncell_size = 0.3\n",
            "must divide [tiling] tile_size 50 m",
        ),
        ("[lod]\ntriangles = 10\n", "triangles must be at least 1024"),
        (
            "[mesh]\nsamples_per_node = 0\n",
            "samples_per_node must be > 0",
        ),
        (
            "[mesh]\nplane_tolerance = -0.1\n",
            "plane_tolerance must be a distance > 0",
        ),
        ("[mesh]\niters = 0\n", "iters must be at least 1"),
        ("[mesh]\nneighbours = 2\n", "neighbours must be at least 3"),
        (
            "[mesh]\nparallel_tiles = 0\n",
            "parallel_tiles must be at least 1",
        ),
        ("[mesh]\nthreads = 0\n", "threads must be at least 1"),
        ("[mesh]\ntrim = -1.0\n", "trim must be a density"),
        ("[mesh]\noutliers = 0.0\n", "outliers must be a number"),
        (
            "[lod]\nerror_metric = \"mean\"\n",
            "error_metric `mean` is not known",
        ),
        ("[lod]\nlevels = 0\n", "levels must be between 1 and 24"),
        // Appended to the fixture's last table, [output].
        ("quantise = true\n", "quantize"),
        (
            "draco = true\nquantize = false\n",
            "draco = true needs quantize = true",
        ),
    ] {
        std::fs::write(&region, format!("{text}\n{extra}")).unwrap();
        let err = bad_input(dir.path(), &["build", "region.toml"]);
        assert!(
            err.contains(want) && err.contains("region.toml"),
            "{extra}: {err}"
        );
        // A `[mesh]` key's error names its line (the key's, after the appended header).
        if extra.starts_with("[mesh]\n") && !extra.contains("wieght") {
            let line = format!("{text}\n[mesh]\n").lines().count() + 1;
            assert!(
                err.contains(&format!("region.toml:{line}:")),
                "{extra}: {err}"
            );
        }
    }
}

/// A rebuild after new points land in one tile's core re-solves that tile only, re-stitches
/// it and its three neighbours (a corner tile of the 3 × 2 block), and rebuilds only the LOD
/// nodes above it.
#[test]
fn a_changed_tile_rebuilds_only_its_neighbourhood() {
    let dir = montpellier_copy();
    let first = build_json(dir.path(), &[]);
    let build = dir.path().join("build");
    let v1 = first["tiles"]["publish"]["version"]
        .as_str()
        .unwrap()
        .to_string();
    let glbs1 = glb_files(&build.join("tileset.json"));
    let mtimes1 = modified(&build.join("tiles"));
    // Once solved, every chunk is cold: compressed in place of the plain file.
    let chunk_names = || -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(build.join("chunks/tiles"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        first["mesh"]["chunks_compressed"].as_u64(),
        Some(6),
        "{first}"
    );
    let cold = chunk_names();
    assert!(
        cold.len() == 6 && cold.iter().all(|n| n.ends_with(".pts.zst")),
        "{cold:?}"
    );
    // 200 points around the middle of tile 15410_125550 (core 770500–770550, 6277500–6277550),
    // further than the 4 m skirt from every border.
    let pts: Vec<common::P> = (0..200)
        .map(|k| common::P {
            x: 770_520.0 + (k % 20) as f64 * 0.5,
            y: 6_277_520.0 + (k / 20) as f64 * 0.5,
            // Within the data's height range, so the region's z range (and grid) stays.
            z: 40.0,
            class: 6,
        })
        .collect();
    common::write_las(&dir.path().join("data/extra.las"), &pts, 0.01);
    let region = dir.path().join("region.toml");
    let text = std::fs::read_to_string(&region).unwrap();
    std::fs::write(
        &region,
        format!("{text}\n[[sources]]\npath = \"data/extra.las\"\ncrs = \"EPSG:2154\"\n"),
    )
    .unwrap();
    // `plan` foresees it from the new file's header: one tile to solve, its three neighbours
    // to stitch, the other two reused.
    let r = &forecast(dir.path());
    assert_eq!(
        r["changed_sources"],
        serde_json::json!(["data/extra.las (new)"]),
        "{r}"
    );
    assert_eq!(redo_counts(r), (Some(1), Some(3), Some(2)), "{r}");
    let solve = to_solve(r);
    assert_eq!(solve[0]["key"], "15410_125550", "{r}");
    let v = build_json(dir.path(), &[]);
    let m = &v["mesh"];
    assert_eq!(
        (
            m["meshed"].as_u64(),
            m["reused"].as_u64(),
            m["stitched"].as_u64()
        ),
        (Some(1), Some(5), Some(4)),
        "{m}"
    );
    // The five cold chunks count as present (not rewritten); the changed tile's new chunk
    // replaced its old one and went cold in turn.
    let i = &v["ingest"];
    assert_eq!(
        (i["chunks_written"].as_u64(), i["chunks_reused"].as_u64()),
        (Some(1), Some(5)),
        "{i}"
    );
    assert_eq!(m["chunks_compressed"].as_u64(), Some(1), "{m}");
    let now = chunk_names();
    assert_eq!(now.len(), 6, "{now:?}");
    assert_eq!(
        now.iter().filter(|n| cold.contains(n)).count(),
        5,
        "{now:?}"
    );
    let l = &v["lod"];
    assert!(
        l["built"].as_u64().unwrap() >= 1 && l["reused"].as_u64().unwrap() >= 1,
        "{l}"
    );
    // Publishing: a new version; the changed tile and its ancestors got new GLBs, the others
    // are the same files, untouched; the old version stays servable with all its GLBs.
    let v2 = v["tiles"]["publish"]["version"]
        .as_str()
        .unwrap()
        .to_string();
    assert_ne!(v1, v2);
    let glbs2 = glb_files(&build.join("tileset.json"));
    let new: Vec<&String> = glbs2.iter().filter(|f| !glbs1.contains(f)).collect();
    assert_eq!(
        new.len() as u64,
        v["tiles"]["glb_written"].as_u64().unwrap(),
        "{new:?}"
    );
    assert!(
        new.iter().any(|f| f.starts_with("tiles/0_15410_125550-")) && new.len() < glbs2.len(),
        "{new:?}"
    );
    let published: serde_json::Value =
        serde_json::from_slice(&std::fs::read(build.join("published.json")).unwrap()).unwrap();
    assert_eq!(published["versions"], serde_json::json!([v2, v1]));
    let p: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "plan", "region.toml"])).unwrap();
    assert_eq!(p["rebuild"]["reuse"].as_u64(), Some(6), "{}", p["rebuild"]);
    let pinned = glb_files(&build.join(format!("versions/{v1}.json")));
    assert_eq!(
        pinned,
        glbs1.iter().map(|f| format!("../{f}")).collect::<Vec<_>>()
    );
    for f in &glbs1 {
        assert!(build.join(f).is_file(), "{f} of version {v1} was removed");
    }
    let mtimes2 = modified(&build.join("tiles"));
    for (f, t) in &mtimes1 {
        if let Some((_, t2)) = mtimes2.iter().find(|(g, _)| g == f) {
            assert_eq!(t, t2, "{f} was rewritten");
        }
    }
    // The extra points moved up a metre and ingested alone: the store is current and the
    // meshes are not. The forecast reads each tile's points digest against the one its mesh
    // was solved from, as the mesh stage does.
    let moved: Vec<common::P> = pts.iter().map(|p| common::P { z: 41.0, ..*p }).collect();
    common::write_las(&dir.path().join("data/extra.las"), &moved, 0.01);
    ok(dir.path(), &["--quiet", "ingest", "region.toml"]);
    let r = &forecast(dir.path());
    assert_eq!(redo_counts(r), (Some(1), Some(3), Some(2)), "{r}");
    let why: Vec<&serde_json::Value> = to_solve(r).into_iter().map(|t| &t["why"]).collect();
    assert_eq!(why, ["its points changed since it was meshed"], "{r}");
    assert!(
        r["ingest"].as_str().unwrap().starts_with("up to date"),
        "{r}"
    );
}

/// `citytile plan --json`'s forecast (`rebuild`) for the region in `dir`.
fn forecast(dir: &std::path::Path) -> serde_json::Value {
    let p: serde_json::Value =
        serde_json::from_str(&ok(dir, &["--json", "plan", "region.toml"])).unwrap();
    p["rebuild"].clone()
}

/// A forecast's tiles to solve, to stitch and reused.
fn redo_counts(r: &serde_json::Value) -> (Option<u64>, Option<u64>, Option<u64>) {
    (
        r["solve"].as_u64(),
        r["stitch"].as_u64(),
        r["reuse"].as_u64(),
    )
}

/// A forecast's tiles to solve.
fn to_solve(r: &serde_json::Value) -> Vec<&serde_json::Value> {
    r["tiles"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["redo"] == "solve")
        .collect()
}

/// The content URIs of a tileset, in tree order.
fn glb_files(tileset: &std::path::Path) -> Vec<String> {
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(tileset).unwrap()).unwrap();
    let mut out = Vec::new();
    citytile::stages::publish::content_uris(&t["root"], &mut out);
    out
}

/// `report.json` and `report.html`: per tile points, faces, accuracy (measured on a sample
/// of the core's points; checked against `eval region.toml`, which measures all of them),
/// holes and solve time; a tile without a surface is listed as skipped with the reason; a
/// re-run reuses every figure.
#[test]
fn build_report_has_per_tile_quality_and_skips() {
    let dir = montpellier_copy();
    // Two stray points in a tile of their own, 25 m from any other tile's skirt.
    let stray = [(770_725.0, 6_277_525.0), (770_726.0, 6_277_526.0)].map(|(x, y)| common::P {
        x,
        y,
        z: 40.0,
        class: 2,
    });
    common::write_las(&dir.path().join("data/stray.las"), &stray, 0.01);
    let region = dir.path().join("region.toml");
    let mut text = std::fs::read_to_string(&region).unwrap();
    text = text.replace(
        "[tiling]",
        "[[sources]]\npath = \"data/stray.las\"\ncrs = \"EPSG:2154\"\n\n[tiling]",
    );
    std::fs::write(&region, text).unwrap();
    let v = build_json(dir.path(), &[]);
    let skipped = v["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert_eq!(skipped[0]["key"], "15414_125550");
    assert!(skipped[0]["reason"]
        .as_str()
        .unwrap()
        .contains("no usable points"));
    let q = &v["quality"];
    let tiles = q["tiles"].as_array().unwrap();
    let meshed = v["mesh"]["meshed"].as_u64().unwrap();
    assert!(meshed >= 6);
    assert_eq!(
        (tiles.len() as u64, q["measured"].as_u64()),
        (meshed, Some(meshed))
    );
    let eval: serde_json::Value = serde_json::from_str(&ok(
        dir.path(),
        &["--json", "eval", "region.toml", "--stitched"],
    ))
    .unwrap();
    let times = v["mesh"]["tile_seconds"].as_object().unwrap();
    let html = std::fs::read_to_string(dir.path().join("build/report.html")).unwrap();
    assert!(html.contains("15414_125550") && html.contains("no usable points"));
    for t in tiles {
        let key = t["key"].as_str().unwrap();
        let all = eval["tiles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["key"] == key)
            .unwrap();
        assert_eq!(t["points"], all["points"], "{key}: the same core points");
        assert!(t["measured"].as_u64().unwrap() <= 10_000);
        assert_eq!(t["faces"], all["faces"]);
        assert_eq!(t["holes"], all["holes"]);
        let (sample, full) = (
            t["c2m_mean"].as_f64().unwrap(),
            all["c2m_mean"].as_f64().unwrap(),
        );
        assert!(
            (sample - full).abs() < 0.1 * full,
            "{key}: sampled mean {sample} vs {full} over all points"
        );
        assert!(times[key].as_f64().unwrap() > 0.0, "{key}: solve time");
        assert!(html.contains(&format!("<td>{key}</td>")), "{key} row");
    }
    let again = build_json(dir.path(), &[]);
    assert_eq!(
        (
            again["quality"]["measured"].as_u64(),
            again["quality"]["reused"].as_u64()
        ),
        (Some(0), Some(meshed))
    );
    assert_eq!(again["quality"]["tiles"], v["quality"]["tiles"]);
}
