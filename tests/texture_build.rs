//! `citytile build` with `[texture]`, on the synthetic textured scene of
//! `tools/src/texture_scene.rs` (the scene `gen_texture_scene` writes): the exact surface
//! sampled as a point cloud in EPSG:2154, cut into 2 × 2 tiles of 50 m through the buildings,
//! eight photographs on an orbit with their COLMAP model in the scene's own frame (placed by
//! `[texture] similarity`). Every LOD node's GLB is textured; the leaves, read back from their
//! GLBs and rendered from the held-out view, match the ground-truth photograph; the GLBs pass
//! the Khronos validator and CesiumJS draws the textured city; rebuilds are byte-identical and
//! reuse every GLB; bad `[texture]` settings are clear errors before any work.

mod common;

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;
#[path = "../tools/src/texture_scene.rs"]
#[allow(dead_code)]
mod texture_scene;

use citytile::texture::render::psnr;
use common::{read_glb, TexturedGlb};
use serde_json::Value;
use std::path::{Path, PathBuf};
use texture_scene::{held_out, held_out_eye, orbit_eyes, photograph, truth, view, REGION_OFFSET};

fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The scene written and built once: its folder and the build's JSON report.
struct Built {
    dir: tempfile::TempDir,
    report: Value,
}

fn write_scene(dir: &Path) {
    let exact = truth();
    let eyes = orbit_eyes();
    let views: Vec<_> = eyes.iter().map(|&e| view(e)).collect();
    let images: Vec<_> = eyes.iter().map(|&e| photograph(&exact, e).0).collect();
    texture_scene::write_region(dir, &views, &images, &exact);
}

fn built() -> &'static Built {
    static B: std::sync::OnceLock<Built> = std::sync::OnceLock::new();
    B.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        write_scene(dir.path());
        let out = common::ok(dir.path(), &["--json", "--quiet", "build", "region.toml"]);
        Built {
            dir,
            report: serde_json::from_str(&out).unwrap(),
        }
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// The build's GLBs by level, read back (scene frame: the region offset taken off).
fn glbs(build: &Path) -> Vec<(u64, PathBuf, TexturedGlb)> {
    let index = json(&build.join("gltf/index.json"));
    let origin = common::frame_origin(build);
    let shift = [0, 1, 2].map(|a| origin[a] - REGION_OFFSET[a]);
    index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            let path = build.join("gltf").join(n["file"].as_str().unwrap());
            (
                n["level"].as_u64().unwrap(),
                path.clone(),
                read_glb(&path, shift),
            )
        })
        .collect()
}

/// Renders the given GLBs together from the held-out view.
fn render_held_out(parts: &[&TexturedGlb]) -> (image::RgbImage, Vec<bool>) {
    common::render_textured(parts, &held_out())
}

/// The given GLBs rendered from the held-out view (saved as `name`.png in the test artifacts)
/// against the ground-truth photograph there: PSNR over the pixels both show, and how many.
fn held_out_score(
    parts: &[&TexturedGlb],
    name: &str,
    truth_img: &image::RgbImage,
    truth_mask: &[bool],
) -> (f64, usize) {
    let (img, mask) = render_held_out(parts);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts/texture_build");
    std::fs::create_dir_all(&dir).unwrap();
    img.save(dir.join(format!("{name}.png"))).unwrap();
    let both: Vec<bool> = mask.iter().zip(truth_mask).map(|(a, b)| *a && *b).collect();
    let shown = both.iter().filter(|&&m| m).count();
    (psnr(truth_img, &img, &both), shown)
}

/// Every node of the pyramid is textured (JPEG atlas), nearly every face takes a view, the
/// levels are near identity (the photographs share one lighting), the root holds its leaves'
/// texels per square metre when it has no geometric error (the four leaves merged whole, which
/// a client never refines) and fewer otherwise, and all GLBs pass the Khronos validator.
#[test]
fn build_textures_every_node() {
    let _s = serial();
    let b = built();
    let t = &b.report["tiles"];
    let tex = &t["texture"];
    assert_eq!(tex["views"].as_u64(), Some(8), "{tex}");
    assert_eq!(tex["nodes_textured"], t["glb_files"], "{tex}");
    assert_eq!(tex["nodes_untextured"].as_u64(), Some(0), "{tex}");
    let share = tex["faces_textured"].as_f64().unwrap() / tex["faces"].as_f64().unwrap();
    // Measured 0.99: the faces no view sees are the ground in narrow gaps between walls.
    assert!(share > 0.97, "textured share {share}");
    for l in tex["levels"].as_array().unwrap() {
        for c in 0..3 {
            let (g, o) = (l[0][c].as_f64().unwrap(), l[1][c].as_f64().unwrap());
            assert!((g - 1.0).abs() < 0.03 && o.abs() < 3.0, "level {l}");
        }
    }
    let build = b.dir.path().join("build");
    let all = glbs(&build);
    assert_eq!(all.len() as u64, t["glb_files"].as_u64().unwrap());
    assert!(all.iter().any(|g| g.0 == 0) && all.iter().any(|g| g.0 > 0));
    // Texels per m² of surface.
    let density = |g: &TexturedGlb| {
        let area: f64 = g.mesh.faces.iter().map(|f| g.mesh.face_area(f)).sum();
        f64::from(g.atlas.width() * g.atlas.height()) / area
    };
    let leaf = all
        .iter()
        .filter(|g| g.0 == 0)
        .map(|g| density(&g.2))
        .fold(f64::INFINITY, f64::min);
    let top = all.iter().max_by_key(|g| g.0).unwrap();
    for (_, path, g) in &all {
        assert_eq!(g.mime, "image/jpeg", "{}", path.display());
        assert!(g.atlas.width() <= 4096 && g.atlas.height() <= 4096);
        assert!(g.uv.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    }
    let lod: Value =
        serde_json::from_slice(&std::fs::read(build.join("lod/index.json")).unwrap()).unwrap();
    let root_error = lod["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|n| Some((n["key"]["level"].as_u64()?, n["error"].as_f64()?)))
        .max_by_key(|n| n.0)
        .unwrap()
        .1;
    let ratio = density(&top.2) / leaf;
    eprintln!("root/leaf texel density {ratio:.3}, root geometric error {root_error} m");
    if root_error == 0.0 {
        // Measured 0.98 (2026-12-21): the leaves' texels.
        assert!(ratio > 0.8, "root/leaf texel density {ratio}");
    } else {
        // The root covers the four tiles with about one tile's texels.
        assert!(ratio < 0.5, "root/leaf texel density {ratio}");
    }
    let files: Vec<&Path> = all.iter().map(|g| g.1.as_path()).collect();
    common::validate_glbs(&files);

    // Faces no view sees keep the cloud's colour: an untextured vertex's COLOR_0 (not white)
    // is the colour of the nearest sample.
    let (samples, _) = texture_scene::samples(&truth());
    let mut untextured = 0;
    for (_, path, g) in all.iter().filter(|g| g.0 == 0) {
        for (v, c) in g.mesh.vertices.iter().zip(&g.colour) {
            if *c == [255; 3] {
                continue;
            }
            untextured += 1;
            let nearest = samples
                .iter()
                .min_by(|a, b| dist2(a, v).total_cmp(&dist2(b, v)))
                .unwrap();
            assert_eq!(
                *c,
                texture_scene::colour(*nearest),
                "{}: vertex {v:?}",
                path.display()
            );
        }
    }
    eprintln!("untextured leaf vertices coloured from the cloud: {untextured}");
    assert!(untextured > 0, "some faces are seen by no view");
}

fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// Measured on this project's machine (held-out PSNR against the ground-truth photograph,
/// 2026-12-21): the four leaves 27.00 dB, the LOD root (the four leaves merged, without
/// geometric error, so with their texels) 27.04 dB (25.77 dB when it took a quarter of them).
/// Bounds keep about 1 dB of margin.
#[test]
fn leaves_match_the_held_out_photograph() {
    let _s = serial();
    let b = built();
    let all = glbs(&b.dir.path().join("build"));
    let (truth_img, truth_mask) = photograph(&truth(), held_out_eye());
    let score = |name: &str, parts: Vec<&TexturedGlb>| {
        let (p, shown) = held_out_score(&parts, name, &truth_img, &truth_mask);
        assert!(shown > 300_000, "{name} shows {shown} px");
        p
    };
    let leaves = score(
        "leaves",
        all.iter().filter(|g| g.0 == 0).map(|g| &g.2).collect(),
    );
    let top_level = all.iter().map(|g| g.0).max().unwrap();
    let root = score(
        "root",
        all.iter()
            .filter(|g| g.0 == top_level)
            .map(|g| &g.2)
            .collect(),
    );
    eprintln!("held-out PSNR: leaves {leaves:.2} dB, root {root:.2} dB");
    assert!(leaves > 26.0, "leaves {leaves:.2} dB");
    assert!(root > 24.8, "root {root:.2} dB");
}

/// An orthophoto of the exact scene (0.2 m, rendered straight down, written as a GeoTIFF in
/// the working CRS) textures the reconstruction: alone (`[texture] orthophotos` only) and
/// together with the eight oblique photographs. From the held-out oblique view the leaves
/// are scored against the ground-truth photograph, beside the photographs alone: roofs and
/// ground take the orthophoto wherever it has more pixels on them, and walls, which it cannot
/// see, take the photographs (or, without them, the point cloud's colours). Seen straight
/// down through the orthophoto's camera, the orthophoto-only leaves give it back. Measured
/// 2026-12-21: held-out photographs alone 27.00 dB, orthophoto alone 23.08 dB, both 27.00 dB
/// (the 0.2 m orthophoto has fewer pixels on every face than the 110 m orbit's photographs,
/// so no face takes it); from above 33.10 dB.
#[test]
fn an_orthophoto_textures_the_scene_alone_and_with_the_photographs() {
    let _s = serial();
    let b = built();
    let exact = truth();
    let pixel = 0.2;
    let ortho = texture_scene::orthophoto(&exact, pixel);
    let o = REGION_OFFSET;
    let (truth_img, truth_mask) = photograph(&exact, held_out_eye());
    let held_out_psnr = |build: &Path, name: &str| {
        let all = glbs(build);
        let parts: Vec<&TexturedGlb> = all.iter().filter(|g| g.0 == 0).map(|g| &g.2).collect();
        held_out_score(&parts, name, &truth_img, &truth_mask).0
    };
    let photos = held_out_psnr(&b.dir.path().join("build"), "leaves-photos");
    let mut scores = Vec::new();
    for (name, keep_photos) in [("ortho", false), ("ortho-and-photos", true)] {
        let dir = tempfile::tempdir().unwrap();
        write_scene(dir.path());
        common::write_geotiff(
            &dir.path().join("ortho.tif"),
            &ortho,
            [o[0] - 50.0, o[1] + 50.0],
            pixel,
            None,
        );
        let region = std::fs::read_to_string(dir.path().join("region.toml")).unwrap();
        let mut text = String::new();
        for line in region.lines() {
            let photo_key = ["model", "images", "similarity", "# The model"]
                .iter()
                .any(|k| line.starts_with(k));
            if keep_photos || !photo_key {
                text += line;
                text += "\n";
            }
            if line == "[texture]" {
                text += "orthophotos = \"ortho.tif\"\n";
            }
        }
        std::fs::write(dir.path().join("region.toml"), text).unwrap();
        let out = common::ok(dir.path(), &["--json", "--quiet", "build", "region.toml"]);
        let r: Value = serde_json::from_str(&out).unwrap();
        let tex = &r["tiles"]["texture"];
        assert_eq!(
            tex["views"].as_u64(),
            Some(if keep_photos { 9 } else { 1 }),
            "{tex}"
        );
        let build = dir.path().join("build");
        scores.push(held_out_psnr(&build, &format!("leaves-{name}")));
        if !keep_photos {
            // Straight down, the leaves give the orthophoto back (roofs and ground; walls
            // are edge-on).
            let view = citytile::texture::orthophoto::Orthophoto::open(
                &dir.path().join("ortho.tif"),
                [0, 1, 2],
            )
            .unwrap()
            .view();
            let all = glbs(&build);
            // Scene frame: the view in the working CRS, shifted.
            let parts: Vec<TexturedGlb> = all
                .into_iter()
                .filter(|g| g.0 == 0)
                .map(|g| {
                    let mut t = g.2;
                    for v in &mut t.mesh.vertices {
                        for a in 0..3 {
                            v[a] += o[a];
                        }
                    }
                    t
                })
                .collect();
            let refs: Vec<&TexturedGlb> = parts.iter().collect();
            let (img, shown) = common::render_textured(&refs, &view);
            let from_above = psnr(&ortho, &img, &shown);
            eprintln!(
                "orthophoto-only leaves from above against the orthophoto: {from_above:.2} dB"
            );
            assert!(from_above > 31.0, "from above {from_above:.2} dB");
        }
    }
    eprintln!(
        "held-out PSNR of the leaves: photographs {photos:.2} dB, orthophoto {:.2} dB, \
         orthophoto and photographs {:.2} dB",
        scores[0], scores[1]
    );
    assert!(scores[0] > 22.0, "orthophoto alone {:.2} dB", scores[0]);
    assert!(
        scores[1] > photos - 0.3,
        "with the photographs {:.2} dB",
        scores[1]
    );
}

/// A second build reuses every GLB and changes no byte; a build with one thread in a copy
/// of the scene gives the same GLBs, byte for byte; a changed image re-textures (new GLB
/// names), since the textures depend on it.
#[test]
fn textured_builds_are_deterministic_and_incremental() {
    let _s = serial();
    let b = built();
    let build = b.dir.path().join("build");
    let before = common::snapshot(&build.join("tiles"));
    let out = common::ok(b.dir.path(), &["--json", "--quiet", "build", "region.toml"]);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        r["tiles"]["glb_written"].as_u64(),
        Some(0),
        "{}",
        r["tiles"]
    );
    common::assert_same(&common::snapshot(&build.join("tiles")), &before);
    // The rebuild took the images' digests and the region's levels from the build's cache.
    for f in ["texture/image-digests.json", "texture/levels.json"] {
        assert!(build.join(f).is_file(), "{f}");
    }

    let copy = tempfile::tempdir().unwrap();
    write_scene(copy.path());
    common::ok(
        copy.path(),
        &["--quiet", "--threads", "1", "build", "region.toml"],
    );
    common::assert_same(&common::snapshot(&copy.path().join("build/tiles")), &before);

    // One image changed: every node is textured again, under new names.
    let img = copy.path().join("images/view2.png");
    let mut px = image::open(&img).unwrap().to_rgb8();
    for p in px.pixels_mut().take(5000) {
        *p = image::Rgb([255, 0, 0]);
    }
    px.save(&img).unwrap();
    let out = common::ok(copy.path(), &["--json", "--quiet", "build", "region.toml"]);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(r["tiles"]["glb_written"], r["tiles"]["glb_files"]);
    assert_eq!(
        r["tiles_built"].as_u64(),
        Some(0),
        "no tile is solved again"
    );
}

/// The same cameras as a CSV of intrinsics, projection centres and omega/phi/kappa in the
/// working CRS (`[texture] cameras`, no similarity): the same textures as from the COLMAP
/// model, to within rounding (held-out PSNR within 0.05 dB).
#[test]
fn omega_phi_kappa_cameras_texture_like_the_colmap_model() {
    let _s = serial();
    let b = built();
    let dir = tempfile::tempdir().unwrap();
    write_scene(dir.path());
    let mut csv = String::from(
        "# the scene's cameras in EPSG:2154\nimage,width,height,fx,fy,cx,cy,k1,x,y,z,omega,phi,kappa\n",
    );
    let shift =
        citytile::texture::similarity::Similarity::new(1.0, [1.0, 0.0, 0.0, 0.0], REGION_OFFSET);
    let names = texture_scene::image_names();
    for (eye, name) in orbit_eyes().into_iter().zip(&names) {
        let v = view(eye);
        let citytile::texture::camera::Model::SimpleRadial { f, cx, cy, k } = v.camera.model else {
            unreachable!()
        };
        let (c, o, p, kk) =
            citytile::texture::orientations::opk_from_pose(&shift.pose_to_world(&v.pose));
        csv += &format!(
            "{name},{},{},{f},{f},{cx},{cy},{k},{},{},{},{o},{p},{kk}\n",
            v.camera.width, v.camera.height, c[0], c[1], c[2]
        );
    }
    std::fs::write(dir.path().join("cameras.csv"), csv).unwrap();
    let region = std::fs::read_to_string(dir.path().join("region.toml")).unwrap();
    let region: String = region
        .lines()
        .filter(|l| !l.starts_with("similarity") && !l.starts_with("model"))
        .map(|l| format!("{l}\n"))
        .collect::<String>()
        .replace(
            "images = \"images\"",
            "cameras = \"cameras.csv\"\nimages = \"images\"",
        );
    std::fs::write(dir.path().join("region.toml"), region).unwrap();
    common::ok(dir.path(), &["--quiet", "build", "region.toml"]);
    let (truth_img, truth_mask) = photograph(&truth(), held_out_eye());
    let score = |build: &Path| {
        let all = glbs(build);
        let leaves: Vec<&TexturedGlb> = all.iter().filter(|g| g.0 == 0).map(|g| &g.2).collect();
        let (img, mask) = render_held_out(&leaves);
        let both: Vec<bool> = mask
            .iter()
            .zip(&truth_mask)
            .map(|(a, b)| *a && *b)
            .collect();
        psnr(&truth_img, &img, &both)
    };
    let (colmap, opk) = (
        score(&b.dir.path().join("build")),
        score(&dir.path().join("build")),
    );
    eprintln!(
        "held-out PSNR of the leaves: COLMAP model {colmap:.3} dB, omega/phi/kappa CSV {opk:.3} dB"
    );
    assert!((colmap - opk).abs() < 0.05, "{colmap} vs {opk}");
}

/// Bad `[texture]` settings and inputs: errors naming the file and place, before any stage
/// runs (the failed run's report is all it writes).
#[test]
fn bad_texture_settings_are_clear_errors() {
    let _s = serial();
    let dir = tempfile::tempdir().unwrap();
    write_scene(dir.path());
    let region = std::fs::read_to_string(dir.path().join("region.toml")).unwrap();
    let cases: [(&str, &str, &[&str]); 7] = [
        (
            "model = \"sparse\"",
            "",
            &["region.toml:", "needs the cameras", "`model`", "`cameras`"],
        ),
        (
            "model = \"sparse\"",
            "model = \"sparse\"\ncameras = \"cams.csv\"",
            &["region.toml:", "model or cameras, not both"],
        ),
        (
            "images = \"images\"",
            "images = \"images\"\nformat = \"gif\"",
            &["region.toml:", "format `gif`", "\"jpeg\" or \"png\""],
        ),
        (
            "images = \"images\"",
            "images = \"images\"\nmax_atlas = 10000",
            &["region.toml:", "max_atlas", "64 to 4096"],
        ),
        (
            "images = \"images\"",
            "images = \"images\"\natlas_size = 2048",
            &["region.toml:", "atlas_size", "max_atlas"],
        ),
        (
            "similarity = [1.0, 1.0,",
            "similarity = [0.0, 1.0,",
            &["region.toml:", "similarity", "positive scale"],
        ),
        (
            "model = \"sparse\"",
            "model = \"nowhere\"",
            &["nowhere", "cameras.txt"],
        ),
    ];
    for (from, to, want) in cases {
        assert!(region.contains(from), "{from}");
        std::fs::write(dir.path().join("region.toml"), region.replacen(from, to, 1)).unwrap();
        let e = common::bad_input(dir.path(), &["build", "region.toml"]);
        for w in want {
            assert!(e.contains(w), "{to}: want `{w}` in: {e}");
        }
        // The failed run's report only: no chunk store, no mesh.
        assert!(
            !dir.path().join("build/chunks").exists(),
            "{to}: work began"
        );
        let report = json(&dir.path().join("build/report.json"));
        assert_eq!(report["status"], "failed");
    }
    // A missing image: named, with what to do.
    std::fs::write(dir.path().join("region.toml"), &region).unwrap();
    std::fs::remove_file(dir.path().join("images/view5.png")).unwrap();
    let e = common::bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("view5.png") && e.contains("missing"),
        "missing image: {e}"
    );
}

/// CesiumJS (npm `cesium`) in headless Chromium streams the textured build through `citytile
/// serve`: every tile loads, none fails, the city covers the view, and it shows the
/// photographs' colours: measured, the scene's blocks of flat colour fill all 12 hue bins,
/// where an untextured build's height-and-normal shading fills 3 (the Montpellier screenshot
/// of `tiles3d.rs`). Screenshot in `target/test-artifacts/texture_build/`.
#[test]
fn cesium_draws_the_textured_city() {
    let _s = serial();
    let b = built();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts/texture_build");
    let shot = dir.join("cesium-textured.png");
    let r = common::cesium_loads(&b.dir.path().join("build"), &shot);
    assert!(r["city_pixels"].as_f64().unwrap() > 0.05, "{r}");
    let hues = common::hue_spread(&image::open(&shot).unwrap().to_rgb8());
    eprintln!("hue bins holding ≥ 1% of the coloured pixels: {hues}");
    assert!(hues >= 9, "the city shows {hues} of 12 hue bins: {r}");
}
