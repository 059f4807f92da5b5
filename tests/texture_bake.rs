//! Texturing against exact truth. A synthetic city (ground and boxes) with a procedural colour
//! is rendered from eight posed cameras on an orbit (the paper's set-up) and from one held-out
//! view. Its reconstruction (screened Poisson from points sampled on the exact surface) is
//! textured from the eight images (view selection with the depth test, UVs by projection, one
//! atlas) and rendered from the held-out view; the PSNR against the ground-truth render there
//! is asserted, and compared with the paper's Algorithm 1 (no depth test) and with vertex
//! colours (what the point cloud alone gives). The textured tile is written as a GLB and put
//! through the Khronos glTF validator.

use citytile::mesh::Mesh;
use citytile::reconstruct::{reconstruct, Resolution, Settings};
use citytile::texture::atlas::{bake, bake_levelled, sample, AtlasOptions, Textured};
use citytile::texture::camera::View;
use citytile::texture::levelling::{estimate_levels, Level, LevelOptions};
use citytile::texture::render::{psnr, render, Hit};
use citytile::texture::similarity::Similarity;
use citytile::texture::views::{
    candidates, seam_edges, select_views, smooth_choice, SelectOptions,
};
use std::path::Path;

mod common;

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;
#[path = "../tools/src/texture_scene.rs"]
#[allow(dead_code)]
mod texture_scene;
use texture_scene::{colour, held_out, held_out_eye, orbit_eyes, photograph, samples, truth, view};

fn reconstruction(exact: &Mesh) -> Mesh {
    let (p, n) = samples(exact);
    // The cell from the point density, as a build chooses it (0.63 m here).
    let s = Settings {
        resolution: Resolution::Auto,
        ..Settings::default()
    };
    reconstruct(&p, Some(&n), &s).unwrap().0
}

/// Colour at a hit on the reconstruction from per-vertex colours (linear across the face).
fn vertex_shade(mesh: &Mesh, vc: &[[u8; 3]], h: &Hit) -> [u8; 3] {
    let f = mesh.faces[h.face as usize];
    std::array::from_fn(|c| {
        (0..3)
            .map(|i| h.bary[i] * f64::from(vc[f[i] as usize][c]))
            .sum::<f64>()
            .round() as u8
    })
}

/// The held-out render of a textured mesh and its PSNR against the truth's, over the pixels
/// both show. The renders and an error image go to `target/test-artifacts/texture_bake/`.
fn score(name: &str, t: &Textured, truth_img: &image::RgbImage, truth_mask: &[bool]) -> f64 {
    let (img, mask) = render(&t.mesh, &held_out(), |h| {
        let src = t.source_vertex[t.mesh.faces[h.face as usize][0] as usize];
        let vc = colour(t.mesh.vertices[src as usize]);
        sample(t, h.face as usize, h.bary, vc)
    });
    compare(name, &img, &mask, truth_img, truth_mask)
}

fn compare(
    name: &str,
    img: &image::RgbImage,
    mask: &[bool],
    truth_img: &image::RgbImage,
    truth_mask: &[bool],
) -> f64 {
    let both: Vec<bool> = mask.iter().zip(truth_mask).map(|(a, b)| *a && *b).collect();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts/texture_bake");
    std::fs::create_dir_all(&dir).unwrap();
    img.save(dir.join(format!("{name}.png"))).unwrap();
    let mut diff = img.clone();
    for ((p, q), m) in diff.pixels_mut().zip(truth_img.pixels()).zip(&both) {
        let e = (0..3)
            .map(|c| (i32::from(p[c]) - i32::from(q[c])).unsigned_abs())
            .max()
            .unwrap();
        *p = if *m {
            image::Rgb([e.min(255) as u8; 3])
        } else {
            image::Rgb([0, 0, 80])
        };
    }
    diff.save(dir.join(format!("{name}_error.png"))).unwrap();
    truth_img.save(dir.join("truth.png")).unwrap();
    psnr(truth_img, img, &both)
}

/// Measured on this project's machine (held-out PSNR): the exact surface textured 31.2 dB —
/// what projection, atlas and two bilinear resamplings lose; the reconstruction textured
/// 20.6 dB, Algorithm 1 (no depth test) 18.9 dB, vertex colours 15.6 dB. The gap
/// from 31 dB is the reconstruction's geometry: screened Poisson on 4 points/m² leaves the
/// ground within a few centimetres but dimpled by up to half a cell where the sampling is
/// locally sparse (the references do the same: see the README's mesh→truth figures), and it
/// rounds the walls' feet, so the block edges land a pixel or two off from another view.
/// The bounds keep margins of 0.7–1.7 dB.
/// The synthetic set-up, made once for all tests of this file.
struct Scene {
    exact: Mesh,
    views: Vec<View>,
    images: Vec<image::RgbImage>,
    truth_img: image::RgbImage,
    truth_mask: Vec<bool>,
    mesh: Mesh,
}

fn scene() -> &'static Scene {
    static SCENE: std::sync::OnceLock<Scene> = std::sync::OnceLock::new();
    SCENE.get_or_init(|| {
        let exact = truth();
        let views: Vec<View> = orbit_eyes().into_iter().map(view).collect();
        let images: Vec<image::RgbImage> = orbit_eyes()
            .into_iter()
            .map(|e| photograph(&exact, e).0)
            .collect();
        let (truth_img, truth_mask) = photograph(&exact, held_out_eye());
        let mesh = reconstruction(&exact);
        Scene {
            exact,
            views,
            images,
            truth_img,
            truth_mask,
            mesh,
        }
    })
}

#[test]
fn textured_reconstruction_matches_the_held_out_view() {
    let Scene {
        exact,
        views,
        images,
        truth_img,
        truth_mask,
        mesh,
    } = scene();
    let (exact, views, images, truth_img, truth_mask, mesh) =
        (exact, views, images, truth_img, truth_mask, mesh);
    let shown = truth_mask.iter().filter(|&&m| m).count();
    assert!(
        shown > 300_000,
        "the held-out view shows the city ({shown} px)"
    );
    let opts = SelectOptions::default();
    let atlas = AtlasOptions::default();

    // The exact surface: only the texturing itself can lose anything.
    let choice = select_views(exact, views, &opts);
    let exact_tex = bake(exact, views, images, &choice, &atlas);
    let exact_psnr = score("exact_textured", &exact_tex, truth_img, truth_mask);

    assert!(mesh.faces.len() > 50_000, "{} faces", mesh.faces.len());
    let choice = select_views(mesh, views, &opts);
    let tex = bake(mesh, views, images, &choice, &atlas);
    let alg1_choice = select_views(
        mesh,
        views,
        &SelectOptions {
            occlusion: false,
            ..opts
        },
    );
    let alg1 = bake(mesh, views, images, &alg1_choice, &atlas);

    // The baked mesh is the input, vertices split per chart.
    assert_eq!(tex.mesh.faces.len(), mesh.faces.len());
    for (f, g) in tex.mesh.faces.iter().zip(&mesh.faces) {
        for k in 0..3 {
            assert_eq!(tex.source_vertex[f[k] as usize], g[k]);
            assert_eq!(
                tex.mesh.vertices[f[k] as usize],
                mesh.vertices[g[k] as usize]
            );
        }
    }
    assert!(tex.uv.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    assert!(tex.atlas.width() <= 4096 && tex.atlas.height() <= 4096);

    let textured = score("textured", &tex, truth_img, truth_mask);
    let algorithm1 = score("algorithm1", &alg1, truth_img, truth_mask);
    let vc: Vec<[u8; 3]> = mesh.vertices.iter().map(|v| colour(*v)).collect();
    let (vimg, vmask) = render(mesh, &held_out(), |h| vertex_shade(mesh, &vc, h));
    let vertex = compare("vertex_colours", &vimg, &vmask, truth_img, truth_mask);
    let seen = choice.iter().filter(|c| c.is_some()).count();
    eprintln!(
        "faces {} (seen {seen}), atlas {}×{} at scale {:.2}; held-out PSNR: exact surface \
         {exact_psnr:.2} dB, textured {textured:.2} dB, Algorithm 1 {algorithm1:.2} dB, \
         vertex colours {vertex:.2} dB",
        mesh.faces.len(),
        tex.atlas.width(),
        tex.atlas.height(),
        tex.scale
    );
    assert!(
        exact_psnr > 29.5,
        "exact surface textured {exact_psnr:.2} dB"
    );
    assert!(textured > 19.0, "textured {textured:.2} dB");
    assert!(
        textured > vertex + 3.5,
        "textured {textured:.2} vs vertex colours {vertex:.2}"
    );
    assert!(
        textured > algorithm1 + 1.0,
        "textured {textured:.2} vs Algorithm 1 {algorithm1:.2}"
    );

    glb_passes_the_validator(&tex);
}

/// Views photographed under different light (a gain and an offset per view and channel,
/// averaging to none): the textured city shows seams between charts and loses PSNR; levelling
/// the views against each other on the faces they share recovers most of it.
#[test]
fn levelling_removes_the_lighting_differences_between_views() {
    let s = scene();
    let mut rng = city::Rng(11);
    let n = s.views.len();
    // Gains 0.7–1.3 and offsets ±30 levels, shifted so that their means are 1 and 0.
    let mut gain: Vec<[f64; 3]> = (0..n)
        .map(|_| std::array::from_fn(|_| 0.7 + 0.6 * rng.uniform()))
        .collect();
    let mut offset: Vec<[f64; 3]> = (0..n)
        .map(|_| std::array::from_fn(|_| 60.0 * rng.uniform() - 30.0))
        .collect();
    for k in 0..3 {
        let (mg, mo) = (
            gain.iter().map(|g| g[k]).sum::<f64>() / n as f64,
            offset.iter().map(|o| o[k]).sum::<f64>() / n as f64,
        );
        gain.iter_mut().for_each(|g| g[k] += 1.0 - mg);
        offset.iter_mut().for_each(|o| o[k] -= mo);
    }
    let lit: Vec<image::RgbImage> = s
        .images
        .iter()
        .enumerate()
        .map(|(i, img)| {
            let l = Level {
                gain: gain[i],
                offset: offset[i],
            };
            let mut out = img.clone();
            out.pixels_mut().for_each(|p| p.0 = l.apply(p.0));
            out
        })
        .collect();
    let opts = SelectOptions::default();
    let cands = candidates(&s.mesh, &s.views, &opts);
    let choice = select_views(&s.mesh, &s.views, &opts);
    let atlas = AtlasOptions::default();
    let plain = score(
        "textured",
        &bake(&s.mesh, &s.views, &s.images, &choice, &atlas),
        &s.truth_img,
        &s.truth_mask,
    );
    let unlevelled = score(
        "lit_unlevelled",
        &bake(&s.mesh, &s.views, &lit, &choice, &atlas),
        &s.truth_img,
        &s.truth_mask,
    );
    let levels = estimate_levels(&s.mesh, &s.views, &lit, &cands, &LevelOptions::default());
    let levelled = score(
        "lit_levelled",
        &bake_levelled(&s.mesh, &s.views, &lit, &choice, &levels, &atlas),
        &s.truth_img,
        &s.truth_mask,
    );
    // The corrections undo the lighting: g'·(g·c + o) + o' ≈ c.
    let mut worst = 0.0f64;
    let mut before = 0.0f64;
    for i in 0..n {
        for k in 0..3 {
            before = before.max((128.0 * (gain[i][k] - 1.0) + offset[i][k]).abs());
            let total_gain = levels[i].gain[k] * gain[i][k];
            let total_offset = levels[i].gain[k] * offset[i][k] + levels[i].offset[k];
            // Net error on a mid-grey level, in 8-bit levels.
            worst = worst.max((128.0 * (total_gain - 1.0) + total_offset).abs());
        }
    }
    eprintln!(
        "held-out PSNR: plain {plain:.2} dB, lit {unlevelled:.2} dB, lit and levelled \
         {levelled:.2} dB; largest error on grey: {before:.1} levels lit, {worst:.1} levelled"
    );
    assert!(
        unlevelled < plain - 1.0,
        "the lighting should cost PSNR: {unlevelled:.2} vs {plain:.2}"
    );
    assert!(
        levelled > unlevelled + 1.0,
        "levelled {levelled:.2} vs unlevelled {unlevelled:.2}"
    );
    // Most of the loss comes back (measured: 92%; the rest is the clipping below, which costs
    // more decibels the closer the mesh, and so the plain bake, is to the truth).
    assert!(
        levelled - unlevelled > 0.85 * (plain - unlevelled),
        "levelled {levelled:.2} vs plain {plain:.2}, unlevelled {unlevelled:.2}"
    );
    // Not to zero: the brightest views clip at 255, which no gain undoes.
    assert!(
        worst < before / 5.0,
        "net error {worst:.1} levels (lit: {before:.1})"
    );
}

/// Smoothing the choice (neighbouring faces prefer one view) halves the seams between charts
/// for a small loss of held-out PSNR.
#[test]
fn smoothing_the_view_choice_cuts_seams() {
    let s = scene();
    let opts = SelectOptions::default();
    let cands = candidates(&s.mesh, &s.views, &opts);
    let choice = select_views(&s.mesh, &s.views, &opts);
    let smooth = smooth_choice(&s.mesh, &cands, &choice, 2.0, 8);
    // Every face keeps a view that sees it.
    for ((c, v), old) in cands.iter().zip(&smooth).zip(&choice) {
        assert_eq!(v.is_some(), old.is_some());
        if let Some(v) = v {
            assert!(c.iter().any(|x| x.0 == *v));
        }
    }
    let (before, after) = (seam_edges(&s.mesh, &choice), seam_edges(&s.mesh, &smooth));
    let atlas = AtlasOptions::default();
    let plain = score(
        "textured",
        &bake(&s.mesh, &s.views, &s.images, &choice, &atlas),
        &s.truth_img,
        &s.truth_mask,
    );
    let smoothed = score(
        "textured_smoothed",
        &bake(&s.mesh, &s.views, &s.images, &smooth, &atlas),
        &s.truth_img,
        &s.truth_mask,
    );
    eprintln!("seam edges {before} -> {after}; held-out PSNR {plain:.2} -> {smoothed:.2} dB");
    // Measured: 73,134 → 36,703 seam edges, 20.55 → 20.29 dB (a face sometimes takes a view
    // with fewer texels for it, to match its neighbours).
    assert!(after * 10 < before * 6, "seam edges {before} -> {after}");
    assert!(smoothed > plain - 0.5, "PSNR {plain:.2} -> {smoothed:.2}");
}

/// Writes the scene as a user would bring it: the reconstruction as PLY, the eight images as
/// PNG (one as JPEG) and a COLMAP text model of their cameras.
fn write_inputs(dir: &Path, s: &Scene) {
    write_inputs_in(dir, s, None);
}

/// [`write_inputs`], the COLMAP model in the frame that `to_world` takes to the mesh's.
fn write_inputs_in(dir: &Path, s: &Scene, to_world: Option<&Similarity>) {
    let mut ply = Vec::new();
    citytile::mesh::ply::write(&mut ply, &s.mesh, "reconstruction").unwrap();
    std::fs::write(dir.join("mesh.ply"), ply).unwrap();
    texture_scene::write_colmap(dir, &s.views, &s.images, to_world);
}

fn citytile_cmd(dir: &Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_citytile"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// `citytile texture --orthophoto`: an orthophoto of the exact scene (0.2 m GeoTIFF) alone
/// textures the mesh, and seen straight down through its camera the GLB gives it back; with the
/// COLMAP model too, the photographs and the orthophoto are all views (the orthophoto last);
/// one that misses the mesh is a clear error naming it. Measured 2026-12-21: 27.70 dB from
/// above (the walls, which take no orthophoto, show the height tint without `--cloud`: the
/// build, whose walls take the points' colours, gives 33.1 dB).
#[test]
fn texture_command_takes_orthophotos() {
    use citytile::texture::orthophoto::Orthophoto;
    let s = scene();
    let dir = tempfile::tempdir().unwrap();
    write_inputs(dir.path(), s);
    let ortho = texture_scene::orthophoto(&s.exact, 0.2);
    common::write_geotiff(
        &dir.path().join("ortho.tif"),
        &ortho,
        [-50.0, 50.0],
        0.2,
        None,
    );
    let args = [
        "--json",
        "texture",
        "--mesh",
        "mesh.ply",
        "--orthophoto",
        "ortho.tif",
        "--out",
        "ortho.glb",
    ];
    let v: serde_json::Value = serde_json::from_str(&common::ok(dir.path(), &args)).unwrap();
    let r = &v["summary"];
    assert_eq!(r["views"], serde_json::json!(["ortho.tif"]), "{r}");
    // Walls are edge-on from above; roofs and ground are most of the faces.
    let textured = r["textured_faces"].as_u64().unwrap() as f64;
    assert!(textured > 0.5 * s.mesh.faces.len() as f64, "{r}");
    validate(&dir.path().join("ortho.glb"));
    let g = common::read_glb(&dir.path().join("ortho.glb"), [0.0; 3]);
    let view = Orthophoto::open(&dir.path().join("ortho.tif"), [0, 1, 2])
        .unwrap()
        .view();
    let (img, shown) = common::render_textured(&[&g], &view);
    let from_above = psnr(&ortho, &img, &shown);
    let art = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts");
    std::fs::create_dir_all(&art).unwrap();
    img.save(art.join("texture-command-ortho-from-above.png"))
        .unwrap();
    eprintln!("texture --orthophoto, from above against the orthophoto: {from_above:.2} dB");
    assert!(from_above > 26.5, "from above {from_above:.2} dB");

    let mut both = vec![
        "--json", "texture", "--mesh", "mesh.ply", "--model", "sparse",
    ];
    both.extend([
        "--images",
        "images",
        "--orthophoto",
        "ortho.tif",
        "--out",
        "both.glb",
    ]);
    let v: serde_json::Value = serde_json::from_str(&common::ok(dir.path(), &both)).unwrap();
    let views = v["summary"]["views"].as_array().unwrap();
    assert_eq!(views.len(), 9);
    assert_eq!(views[8], "ortho.tif");

    common::write_geotiff(
        &dir.path().join("far.tif"),
        &ortho,
        [5000.0, 50.0],
        0.2,
        None,
    );
    let far = [
        "texture",
        "--mesh",
        "mesh.ply",
        "--orthophoto",
        "far.tif",
        "--out",
        "far.glb",
    ];
    let e = common::bad_input(dir.path(), &far);
    assert!(
        e.contains("far.tif") && e.contains("misses the mesh"),
        "{e}"
    );
    assert!(!dir.path().join("far.glb").exists());
}

/// `citytile texture` on files: the COLMAP model and images (PNG and JPEG) in, a textured GLB
/// out that passes the validator, the same bytes on a second run; `--views 4` picks four evenly
/// spaced views; a missing or wrongly sized image is a clear error naming the file, and leaves
/// the last output as it was.
#[test]
fn texture_command_textures_a_mesh_from_a_colmap_model() {
    let s = scene();
    let dir = tempfile::tempdir().unwrap();
    write_inputs(dir.path(), s);
    let args = [
        "--json", "texture", "--mesh", "mesh.ply", "--model", "sparse", "--images", "images",
        "--out", "city.glb",
    ];
    let out = citytile_cmd(dir.path(), &args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r = &v["summary"];
    assert_eq!(r["faces"].as_u64(), Some(s.mesh.faces.len() as u64));
    assert_eq!(r["views"].as_array().unwrap().len(), 8);
    // Model order is by image id: the last file first.
    assert_eq!(r["views"][0], "view7.png");
    assert!(r["textured_faces"].as_u64().unwrap() as f64 > 0.95 * s.mesh.faces.len() as f64);
    let glb = std::fs::read(dir.path().join("city.glb")).unwrap();
    assert_eq!(r["bytes"].as_u64(), Some(glb.len() as u64));
    let g = gltf::Gltf::from_slice(&glb).unwrap();
    let prim = g.meshes().next().unwrap().primitives().next().unwrap();
    assert!(prim
        .material()
        .pbr_metallic_roughness()
        .base_color_texture()
        .is_some());
    validate(&dir.path().join("city.glb"));
    // Twice: the same bytes.
    assert!(citytile_cmd(dir.path(), &args).status.success());
    assert_eq!(std::fs::read(dir.path().join("city.glb")).unwrap(), glb);

    let mut four = args.to_vec();
    four.extend(["--views", "4"]);
    let out = citytile_cmd(dir.path(), &four);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<&str> = v["summary"]["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    // Every other view of the orbit (90° apart) from the first in model (id) order, the
    // JPEG one among them.
    assert_eq!(names, ["view7.png", "view5.png", "view3.jpg", "view1.png"]);
    let four_glb = std::fs::read(dir.path().join("city.glb")).unwrap();
    assert_ne!(four_glb, glb);

    // A missing image and one of the wrong size: errors that name the file.
    std::fs::remove_file(dir.path().join("images/view5.png")).unwrap();
    let out = citytile_cmd(dir.path(), &args[1..]);
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("view5.png"), "{e}");
    image::RgbImage::new(100, 100)
        .save(dir.path().join("images/view5.png"))
        .unwrap();
    let out = citytile_cmd(dir.path(), &args[1..]);
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("view5.png") && e.contains("100×100") && e.contains("1024×768"),
        "{e}"
    );
    // The last good output is untouched by the failed runs.
    assert_eq!(
        std::fs::read(dir.path().join("city.glb")).unwrap(),
        four_glb
    );
}

/// A model made in another frame (scaled, rotated, moved) textures the mesh the same, placed
/// by `--similarity` or by control points; bad control points are clear errors.
#[test]
fn a_model_in_another_frame_is_placed_by_a_similarity() {
    let s = scene();
    let sim = Similarity::new(0.37, [0.9, 0.1, -0.3, 0.2], [-12.0, 40.0, 3.0]);
    let base = [
        "--json", "texture", "--mesh", "mesh.ply", "--model", "sparse", "--images", "images",
        "--out", "city.glb",
    ];
    let plain_dir = tempfile::tempdir().unwrap();
    write_inputs(plain_dir.path(), s);
    let out = citytile_cmd(plain_dir.path(), &base);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plain: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    let dir = tempfile::tempdir().unwrap();
    write_inputs_in(dir.path(), s, Some(&sim));
    // Control points: four world points and where they are in the model's frame.
    let inv = |w: [f64; 3]| -> [f64; 3] {
        let d: [f64; 3] = std::array::from_fn(|i| w[i] - sim.translation[i]);
        std::array::from_fn(|j| (0..3).map(|i| sim.rotation[i][j] * d[i]).sum::<f64>() / sim.scale)
    };
    let mut cp = String::from("# model x y z, world x y z\n");
    for w in [
        [-50.0, -50.0, 0.0],
        [50.0, -40.0, 2.0],
        [-30.0, 45.0, 20.0],
        [20.0, 10.0, 32.0],
    ] {
        let m = inv(w);
        cp += &format!("{} {} {}, {} {} {}\n", m[0], m[1], m[2], w[0], w[1], w[2]);
    }
    std::fs::write(dir.path().join("control.txt"), cp).unwrap();
    let summary = |args: &[&str]| -> serde_json::Value {
        let out = citytile_cmd(dir.path(), args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()["summary"].clone()
    };
    let q = sim.rotation;
    let qq = citytile::texture::camera::Pose { r: q, t: [0.0; 3] }.to_quaternion();
    let given = format!(
        "{},{},{},{},{},{},{},{}",
        sim.scale,
        qq[0],
        qq[1],
        qq[2],
        qq[3],
        sim.translation[0],
        sim.translation[1],
        sim.translation[2]
    );
    let mut with_sim = base.to_vec();
    with_sim.extend(["--similarity", &given]);
    let mut with_cp = base.to_vec();
    with_cp.extend(["--control-points", "control.txt"]);
    for r in [summary(&with_sim), summary(&with_cp)] {
        let p = &plain["summary"];
        assert_eq!(r["views"], p["views"]);
        let (a, b) = (
            r["textured_faces"].as_f64().unwrap(),
            p["textured_faces"].as_f64().unwrap(),
        );
        assert!((a - b).abs() <= 0.001 * b, "{a} vs {b} textured faces");
        assert_eq!(r["atlas"][0], p["atlas"][0]);
    }
    // The model really is in another frame.
    let images_txt = |d: &Path| std::fs::read_to_string(d.join("sparse/images.txt")).unwrap();
    assert_ne!(images_txt(dir.path()), images_txt(plain_dir.path()));
    // Two points, and a malformed line: errors naming the file (and the line).
    std::fs::write(dir.path().join("two.txt"), "0 0 0 1 1 1\n1 0 0 2 1 1\n").unwrap();
    let mut two = base[1..].to_vec();
    two.extend(["--control-points", "two.txt"]);
    let out = citytile_cmd(dir.path(), &two);
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("two.txt") && e.contains("at least three"), "{e}");
    std::fs::write(dir.path().join("bad.txt"), "0 0 0 1 1 1\n1 0 zero 2 1 1\n").unwrap();
    let mut bad = base[1..].to_vec();
    bad.extend(["--control-points", "bad.txt"]);
    let out = citytile_cmd(dir.path(), &bad);
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("bad.txt:2"), "{e}");
}

/// The Khronos glTF validator (npm `gltf-validator`) finds no error and no warning.
fn validate(path: &Path) {
    common::validate_glbs(&[path]);
}

/// Crops shrink, all by one factor, when they do not fit the largest atlas.
#[test]
fn crops_shrink_to_fit_a_small_atlas() {
    let exact = truth();
    let eyes = orbit_eyes();
    let views: Vec<View> = eyes.iter().map(|&e| view(e)).collect();
    let images: Vec<image::RgbImage> = views
        .iter()
        .map(|v| image::RgbImage::from_pixel(v.camera.width, v.camera.height, image::Rgb([9; 3])))
        .collect();
    let choice = select_views(&exact, &views, &SelectOptions::default());
    let big = bake(&exact, &views, &images, &choice, &AtlasOptions::default());
    let small = bake(
        &exact,
        &views,
        &images,
        &choice,
        &AtlasOptions {
            max_size: 1024,
            ..AtlasOptions::default()
        },
    );
    assert_eq!(big.scale, 1.0);
    assert!(small.scale < 0.75, "scale {}", small.scale);
    assert!(small.atlas.width() <= 1024 && small.atlas.height() <= 1024);
    // Same UV layout per face up to the packing: every corner still inside the atlas.
    assert!(small.uv.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    assert_eq!(small.mesh.faces.len(), exact.faces.len());
}

/// The textured tile as a GLB (atlas as PNG) through the Khronos glTF validator.
fn glb_passes_the_validator(t: &Textured) {
    let mut png = Vec::new();
    t.atlas
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let texture = citytile::glb::GlbTexture {
        uv: &t.uv,
        textured: &t.textured,
        image: &png,
        mime: "image/png",
        colours: None,
    };
    let glb =
        citytile::glb::write_glb_with(&t.mesh, [0.0, 0.0, 10.0], [0.0, 30.0], None, Some(&texture))
            .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("textured.glb");
    std::fs::write(&path, &glb).unwrap();
    // The GLB reads back with its texture coordinates and image.
    let g = gltf::Gltf::from_slice(&glb).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let prim = g.meshes().next().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|_| Some(blob));
    let uv: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
    assert_eq!(uv, t.uv);
    let info = prim
        .material()
        .pbr_metallic_roughness()
        .base_color_texture()
        .expect("a base colour texture");
    let gltf::image::Source::View { view, mime_type } = info.texture().source().source() else {
        panic!("the image is not in the GLB");
    };
    assert_eq!(mime_type, "image/png");
    let bytes = &blob[view.offset()..view.offset() + view.length()];
    let back = image::load_from_memory(bytes).unwrap().to_rgb8();
    assert_eq!(back, t.atlas);

    validate(&path);
}

/// Images as TIFF, 8 and 16 bits (16-bit channels scaled to 8), decode to the same pixels as
/// the PNG; a truncated TIFF is an error naming the file.
#[test]
fn tiff_images_decode_like_png() {
    let s = scene();
    let dir = tempfile::tempdir().unwrap();
    let img = &s.images[0];
    let v = &s.views[0];
    let p8 = dir.path().join("view0.tif");
    img.save(&p8).unwrap();
    let wide: image::ImageBuffer<image::Rgb<u16>, Vec<u16>> =
        image::ImageBuffer::from_fn(img.width(), img.height(), |x, y| {
            image::Rgb(img.get_pixel(x, y).0.map(|c| u16::from(c) * 257))
        });
    let p16 = dir.path().join("view0_16.tif");
    wide.save(&p16).unwrap();
    for p in [&p8, &p16] {
        let got = citytile::texture::pipeline::load_image(p, v).unwrap();
        assert!(got == *img, "{} decodes differently", p.display());
    }
    let bytes = std::fs::read(&p16).unwrap();
    let cut = dir.path().join("cut.tif");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let e = citytile::texture::pipeline::load_image(&cut, v)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cut.tif") && e.contains("cannot decode"), "{e}");
}

/// `citytile texture --cloud`: faces no view sees take the colour of the cloud's nearest point
/// (the samples, coloured with the surface's colour); a cloud without colours is refused.
#[test]
fn faces_no_view_sees_take_the_clouds_colours() {
    let s = scene();
    let dir = tempfile::tempdir().unwrap();
    write_inputs(dir.path(), s);
    let (p, _) = samples(&s.exact);
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
         property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        p.len()
    );
    for q in &p {
        let c = colour(*q);
        ply += &format!("{} {} {} {} {} {}\n", q[0], q[1], q[2], c[0], c[1], c[2]);
    }
    std::fs::write(dir.path().join("cloud.ply"), ply).unwrap();
    let args = [
        "--quiet",
        "texture",
        "--mesh",
        "mesh.ply",
        "--model",
        "sparse",
        "--images",
        "images",
        "--out",
        "city.glb",
        "--cloud",
        "cloud.ply",
    ];
    let out = citytile_cmd(dir.path(), &args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let g = common::read_glb(&dir.path().join("city.glb"), [0.0; 3]);
    let (pos, col) = (&g.mesh.vertices, &g.colour);
    let mut untextured = 0;
    for (v, c) in pos.iter().zip(col) {
        if *c == [255; 3] {
            continue;
        }
        untextured += 1;
        let d2 = |a: &[f64; 3]| (0..3).map(|k| (a[k] - v[k]).powi(2)).sum::<f64>();
        let nearest = p.iter().min_by(|a, b| d2(a).total_cmp(&d2(b))).unwrap();
        assert_eq!(*c, colour(*nearest), "vertex {v:?}");
    }
    eprintln!("{untextured} untextured vertices take the cloud's colours");
    assert!(untextured > 0);
    // A cloud without colours.
    let plain = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                 property float z\nend_header\n0 0 0\n";
    std::fs::write(dir.path().join("plain.ply"), plain).unwrap();
    let mut bad = args.to_vec();
    *bad.last_mut().unwrap() = "plain.ply";
    let out = citytile_cmd(dir.path(), &bad);
    assert_eq!(out.status.code(), Some(2));
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("plain.ply") && e.contains("no point colours"),
        "{e}"
    );
}
