//! Orthophotos as a texture source (issue 26), on real data: the bundled Montpellier example
//! built with `fixtures/montpellier/region-ortho.toml`, whose IGN BD ORTHO orthophoto (0.2 m,
//! GeoTIFF) covers one of its six tiles. The textured leaf, rendered from straight above
//! through the orthophoto's own camera (its footprint and pixel size), must give the photo
//! back over ground and roofs (which pixels are which comes from the LiDAR classes); the other
//! tiles keep their vertex colours with a counted warning; CesiumJS draws the photo's colours;
//! bad orthophotos are one-line exit-2 errors naming the file, before any work.

mod common;

use citytile::texture::orthophoto::Orthophoto;
use citytile::texture::render::psnr;
use common::{read_glb, TexturedGlb};
use serde_json::Value;
use std::path::{Path, PathBuf};

const TILE: &str = "test_data_77055_627760_LA93_IGN69.laz";

fn ortho_path() -> PathBuf {
    common::fixtures().join("montpellier/ortho/ortho_rgb_77055_627760.tif")
}

fn artifacts() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-artifacts/texture_ortho");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The example copied to a temporary folder and built once with the orthophoto.
struct Built {
    dir: tempfile::TempDir,
    report: Value,
    log: String,
}

fn built() -> &'static Built {
    static B: std::sync::OnceLock<Built> = std::sync::OnceLock::new();
    B.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let src = common::fixtures().join("montpellier");
        for sub in ["data", "ortho"] {
            std::fs::create_dir_all(dir.path().join(sub)).unwrap();
            for f in std::fs::read_dir(src.join(sub)).unwrap() {
                let f = f.unwrap().path();
                std::fs::copy(&f, dir.path().join(sub).join(f.file_name().unwrap())).unwrap();
            }
        }
        std::fs::copy(
            src.join("region-ortho.toml"),
            dir.path().join("region.toml"),
        )
        .unwrap();
        let out = common::citytile(dir.path(), &["--json", "build", "region.toml"]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        Built {
            report: serde_json::from_slice(&out.stdout).unwrap(),
            log: String::from_utf8_lossy(&out.stderr).to_string(),
            dir,
        }
    })
}

fn json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Whether a GLB holds a texture.
fn has_texture(path: &Path) -> bool {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice_without_validation(&bytes).unwrap();
    g.textures().count() > 0
}

/// The leaves' GLB files.
fn leaf_files(build: &Path) -> Vec<PathBuf> {
    let index = json(&build.join("gltf/index.json"));
    index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["level"].as_u64() == Some(0))
        .map(|n| build.join("gltf").join(n["file"].as_str().unwrap()))
        .collect()
}

/// The textured leaves' GLBs in world coordinates (EPSG:2154).
fn textured_leaves(build: &Path) -> Vec<(PathBuf, TexturedGlb)> {
    let o = common::frame_origin(build);
    leaf_files(build)
        .into_iter()
        .filter(|p| has_texture(p))
        .map(|path| {
            let g = read_glb(&path, o);
            (path, g)
        })
        .collect()
}

/// The photographed tile's points: x, y, z, ASPRS class.
fn tile_points() -> Vec<(f64, f64, f64, u8)> {
    common::read_las(&common::fixtures().join("montpellier/data").join(TILE))
}

/// Per orthophoto pixel, the ASPRS class of the highest LiDAR point within 0.3 m of its centre
/// in plan (what the photo shows from above there); 0 where no point is that close.
fn top_classes(o: &Orthophoto) -> Vec<u8> {
    let (w, h) = (o.width as usize, o.height as usize);
    // Points bucketed by pixel.
    let mut cells: Vec<Vec<(f64, f64, f64, u8)>> = vec![Vec::new(); w * h];
    for (x, y, z, c) in tile_points() {
        let col = ((x - o.origin[0]) / o.pixel[0]).floor();
        let row = ((o.origin[1] - y) / o.pixel[1]).floor();
        if col >= 0.0 && row >= 0.0 && (col as usize) < w && (row as usize) < h {
            cells[row as usize * w + col as usize].push((x, y, z, c));
        }
    }
    let mut out = vec![0u8; w * h];
    for row in 0..h {
        for col in 0..w {
            let cx = o.origin[0] + (col as f64 + 0.5) * o.pixel[0];
            let cy = o.origin[1] - (row as f64 + 0.5) * o.pixel[1];
            let mut best: Option<(f64, u8)> = None;
            for j in row.saturating_sub(2)..(row + 3).min(h) {
                for i in col.saturating_sub(2)..(col + 3).min(w) {
                    for &(x, y, z, c) in &cells[j * w + i] {
                        if (x - cx).powi(2) + (y - cy).powi(2) <= 0.09
                            && best.is_none_or(|b| z > b.0)
                        {
                            best = Some((z, c));
                        }
                    }
                }
            }
            out[row * w + col] = best.map_or(0, |b| b.1);
        }
    }
    out
}

/// The textured leaf seen straight down through the orthophoto's camera gives the photo
/// back: PSNR over ground (class 2 on top) and roof (class 6 on top) pixels ≥ 25 dB. How far
/// the photo's roofs lean off the LiDAR's is reported (the shift that best aligns the photo's
/// edges with the LiDAR's height edges). Measured 2026-12-21 with `colour_points` (faces
/// steeper than 70° take no orthophoto but the colour of the points near them, which took the
/// photo's): whole tile 35.02 dB, ground 35.11 dB, roofs 33.24 dB (without `colour_points`
/// those faces show the height tint: 27.15, 29.05, 26.74 dB); lean 1 px east and 1 px south
/// (0.3 m).
#[test]
fn the_textured_tile_gives_the_orthophoto_back_from_above() {
    let b = built();
    let tex = &b.report["tiles"]["texture"];
    assert_eq!(tex["views"].as_u64(), Some(1), "{tex}");
    let o = Orthophoto::open(&ortho_path(), [0, 1, 2]).unwrap();
    assert_eq!((o.width, o.height), (252, 252));
    assert!((o.pixel[0] - 0.2).abs() < 1e-9 && (o.pixel[1] - 0.2).abs() < 1e-9);
    assert!((o.origin[0] - 770_549.8).abs() < 1e-6 && (o.origin[1] - 6_277_600.2).abs() < 1e-6);
    let photo = image::open(ortho_path()).unwrap().to_rgb8();
    let s = from_above(&b.dir.path().join("build-ortho"), &o, "leaf-from-above.png");
    let ([whole, ground, roofs], [n_all, n_ground, n_roofs]) = (s.psnr, s.pixels);
    eprintln!(
        "from above against the orthophoto: whole tile {whole:.2} dB ({n_all} px), ground \
         {ground:.2} dB ({n_ground} px), roofs {roofs:.2} dB ({n_roofs} px)"
    );
    assert!(n_all > 60_000, "the leaf shows {n_all} of 63,504 px");
    assert!(
        n_ground > 10_000 && n_roofs > 10_000,
        "{n_ground} / {n_roofs}"
    );
    assert!(ground >= 32.0, "ground {ground:.2} dB");
    assert!(roofs >= 30.0, "roofs {roofs:.2} dB");

    // The lean: the shift of the photo that best matches its edges to the LiDAR's height edges
    // (top heights per pixel from the same 0.3 m search).
    let lean = lean_px(&photo, &o);
    eprintln!(
        "roof lean of the photo against the LiDAR: {:+} px east, {:+} px south ({:.1} m)",
        lean.0,
        lean.1,
        0.2 * f64::from(lean.0 * lean.0 + lean.1 * lean.1).sqrt()
    );
    assert!(lean.0.abs() <= 10 && lean.1.abs() <= 10, "lean {lean:?}");
}

/// PSNR against the orthophoto `o` of a build's textured leaves rendered straight down
/// through its camera, over the whole tile, ground and roofs (class of the highest LiDAR point
/// on top), and how many pixels each; the render is saved as `artifact`.
struct FromAbove {
    psnr: [f64; 3],
    pixels: [usize; 3],
}

fn from_above(build: &Path, o: &Orthophoto, artifact: &str) -> FromAbove {
    let all = textured_leaves(build);
    let textured: Vec<&TexturedGlb> = all.iter().map(|(_, g)| g).collect();
    // The photo covers one leaf (and a pixel of its neighbours, which may take it too).
    assert!(!textured.is_empty(), "no textured leaf");
    render_scores(&textured, o, artifact)
}

/// [`from_above`] for leaves already read.
fn render_scores(leaves: &[&TexturedGlb], o: &Orthophoto, artifact: &str) -> FromAbove {
    let (img, shown) = common::render_textured(leaves, &o.view());
    let photo = image::open(ortho_path()).unwrap().to_rgb8();
    img.save(artifacts().join(artifact)).unwrap();
    let classes = top_classes(o);
    let score = |keep: &dyn Fn(u8) -> bool| {
        let mask: Vec<bool> = shown
            .iter()
            .zip(&classes)
            .map(|(s, c)| *s && keep(*c))
            .collect();
        (
            psnr(&photo, &img, &mask),
            mask.iter().filter(|m| **m).count(),
        )
    };
    let (whole, n_all) = score(&|_| true);
    let (ground, n_ground) = score(&|c| c == 2);
    let (roofs, n_roofs) = score(&|c| c == 6);
    FromAbove {
        psnr: [whole, ground, roofs],
        pixels: [n_all, n_ground, n_roofs],
    }
}

/// The real orthophoto warped to UTM 31N (EPSG:32631, as a user's national mosaic in another
/// projection; 0.1 m pixels, nearest pixel, black beyond the photo) is reprojected back as it
/// is read: the tile textured from it, its points coloured from it too, gives the photo back
/// from above as well as the photo itself does (measured 2026-12-21: whole tile 35.53 dB,
/// ground 35.38 dB, roofs 32.95 dB, against 35.44, 35.90 and 32.59 dB from the photo).
#[test]
fn an_orthophoto_in_another_crs_is_reprojected() {
    use tiling::crs::{Crs, CrsTransform};
    let o = Orthophoto::open(&ortho_path(), [0, 1, 2]).unwrap();
    let photo = image::open(ortho_path()).unwrap().to_rgb8();
    let (l93, utm) = (
        Crs::parse("EPSG:2154").unwrap(),
        Crs::parse("EPSG:32631").unwrap(),
    );
    let to_utm = CrsTransform::new(&l93, &utm).unwrap();
    let [x0, y0, x1, y1] = o.bounds();
    let (mut x, mut y, mut z) = (vec![x0, x1, x0, x1], vec![y0, y0, y1, y1], vec![0.0; 4]);
    to_utm.transform(&mut x, &mut y, &mut z).unwrap();
    let px = 0.1;
    let ox = (x.iter().cloned().fold(f64::INFINITY, f64::min) / px).floor() * px;
    let oy = (y.iter().cloned().fold(f64::NEG_INFINITY, f64::max) / px).ceil() * px;
    let w = ((x.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - ox) / px).ceil() as u32;
    let h = ((oy - y.iter().cloned().fold(f64::INFINITY, f64::min)) / px).ceil() as u32;
    let to_l93 = CrsTransform::new(&utm, &l93).unwrap();
    let (mut x, mut y): (Vec<f64>, Vec<f64>) = (0..w * h)
        .map(|i| {
            let (c, r) = (f64::from(i % w) + 0.5, f64::from(i / w) + 0.5);
            (ox + c * px, oy - r * px)
        })
        .unzip();
    let mut z = vec![0.0; x.len()];
    to_l93.transform(&mut x, &mut y, &mut z).unwrap();
    let warped = image::RgbImage::from_fn(w, h, |c, r| {
        let i = (r * w + c) as usize;
        let (col, row) = ((x[i] - o.origin[0]) / 0.2, (o.origin[1] - y[i]) / 0.2);
        if col >= 0.0 && row >= 0.0 && col < 252.0 && row < 252.0 {
            *photo.get_pixel(col as u32, row as u32)
        } else {
            image::Rgb([0, 0, 0])
        }
    });
    let dir = tempfile::tempdir().unwrap();
    region_with(dir.path(), "utm.tif", "colour_points = true\n");
    common::write_geotiff(
        &dir.path().join("utm.tif"),
        &warped,
        [ox, oy],
        px,
        Some(32631),
    );
    common::ok(dir.path(), &["--quiet", "build", "region.toml"]);
    let s = from_above(&dir.path().join("build"), &o, "reprojected-from-above.png");
    let ([whole, ground, roofs], [n_all, n_ground, n_roofs]) = (s.psnr, s.pixels);
    eprintln!(
        "reprojected from UTM 31N, from above against the orthophoto: whole tile {whole:.2} dB \
         ({n_all} px), ground {ground:.2} dB ({n_ground} px), roofs {roofs:.2} dB ({n_roofs} px)"
    );
    assert!(
        n_all > 60_000 && n_ground > 10_000 && n_roofs > 10_000,
        "{:?}",
        s.pixels
    );
    // The same region from the photo itself.
    let native = tempfile::tempdir().unwrap();
    region_with(native.path(), "ortho.tif", "colour_points = true\n");
    std::fs::copy(ortho_path(), native.path().join("ortho.tif")).unwrap();
    common::ok(native.path(), &["--quiet", "build", "region.toml"]);
    let n = from_above(&native.path().join("build"), &o, "native-from-above.png").psnr;
    eprintln!(
        "from the photo itself: whole tile {:.2} dB, ground {:.2} dB, roofs {:.2} dB",
        n[0], n[1], n[2]
    );
    for (k, name) in ["whole tile", "ground", "roofs"].iter().enumerate() {
        assert!(
            s.psnr[k] >= n[k] - 1.0,
            "{name}: {:.2} dB reprojected against {:.2} dB",
            s.psnr[k],
            n[k]
        );
    }
    assert!(ground >= 33.0, "ground {ground:.2} dB");
    assert!(roofs >= 31.0, "roofs {roofs:.2} dB");
}

/// A parent with no geometric error (its four leaves merged, unsimplified: a client never
/// refines it) keeps its leaves' texels: seen from above it gives the photo back nearly as
/// well as the leaf does (measured 2026-12-21: 33.80 dB against the leaf's 35.02 dB; with half
/// the texels per metre, as before, 27.17 dB).
#[test]
fn exact_parents_keep_their_leaves_texels() {
    let b = built();
    let build = b.dir.path().join("build-ortho");
    let o = Orthophoto::open(&ortho_path(), [0, 1, 2]).unwrap();
    let index = json(&build.join("gltf/index.json"));
    let origin = common::frame_origin(&build);
    let lod = json(&build.join("lod/index.json"));
    let exact = lod["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n["key"]["level"].as_u64() == Some(1) && n["error"].as_f64() == Some(0.0));
    assert!(exact, "no level-1 node without geometric error");
    let parents: Vec<TexturedGlb> = index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["level"].as_u64() == Some(1))
        .map(|n| build.join("gltf").join(n["file"].as_str().unwrap()))
        .filter(|p| has_texture(p))
        .map(|p| read_glb(&p, origin))
        .collect();
    assert!(!parents.is_empty(), "no textured level-1 node");
    let refs: Vec<&TexturedGlb> = parents.iter().collect();
    let parent = render_scores(&refs, &o, "parent-from-above.png");
    let leaf = from_above(&build, &o, "leaf-from-above-2.png");
    eprintln!(
        "from above against the photo: level-1 parent {:.2} dB, leaf {:.2} dB",
        parent.psnr[0], leaf.psnr[0]
    );
    assert!(parent.pixels[0] > 60_000, "{:?}", parent.pixels);
    assert!(
        parent.psnr[0] >= 32.0 && parent.psnr[0] >= leaf.psnr[0] - 2.0,
        "{:.2} against {:.2}",
        parent.psnr[0],
        leaf.psnr[0]
    );
    // The root, which has a geometric error, holds fewer texels per square metre of surface
    // than the photographed leaf (of the photo's part of each: texels over textured area).
    let density = |g: &TexturedGlb| {
        let area: f64 = g.mesh.faces.iter().map(|f| g.mesh.face_area(f)).sum();
        f64::from(g.atlas.width() * g.atlas.height()) / area
    };
    let top = index["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .max_by_key(|n| n["level"].as_u64())
        .unwrap();
    let root = read_glb(
        &build.join("gltf").join(top["file"].as_str().unwrap()),
        origin,
    );
    // The photographed leaf: the largest atlas (its neighbours take a pixel's sliver).
    let leaves = textured_leaves(&build);
    let photographed = leaves
        .iter()
        .max_by_key(|(_, g)| g.atlas.width() * g.atlas.height())
        .unwrap();
    let ratio = density(&root) / density(&photographed.1);
    eprintln!("root/leaf texels per m² of surface: {ratio:.3}");
    assert!(ratio < 0.7, "root/leaf texel density {ratio}");
}

/// The shift (px, east and south) of the photo's edges that best overlaps the LiDAR height
/// image's edges (roof outlines), over ±10 px.
fn lean_px(photo: &image::RgbImage, o: &Orthophoto) -> (i32, i32) {
    let (w, h) = (o.width as usize, o.height as usize);
    let mut top = vec![f64::NAN; w * h];
    for (x, y, z, _) in tile_points() {
        let col = ((x - o.origin[0]) / o.pixel[0]).floor();
        let row = ((o.origin[1] - y) / o.pixel[1]).floor();
        if col >= 0.0 && row >= 0.0 && (col as usize) < w && (row as usize) < h {
            let k = row as usize * w + col as usize;
            if top[k].is_nan() || z > top[k] {
                top[k] = z;
            }
        }
    }
    // Height edges: a jump of more than 2 m to a neighbour within 2 px (holes skipped).
    let mut edge_h = vec![false; w * h];
    for y in 2..h - 2 {
        for x in 2..w - 2 {
            let z = top[y * w + x];
            if z.is_nan() {
                continue;
            }
            for (dx, dy) in [(2i64, 0i64), (0, 2)] {
                let q = top[(y as i64 + dy) as usize * w + (x as i64 + dx) as usize];
                if !q.is_nan() && (q - z).abs() > 2.0 {
                    edge_h[y * w + x] = true;
                }
            }
        }
    }
    // Photo edges: gradient magnitude of the grey image.
    let grey: Vec<f64> = photo
        .pixels()
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect();
    let mut grad = vec![0.0; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = grey[y * w + x + 1] - grey[y * w + x - 1];
            let gy = grey[(y + 1) * w + x] - grey[(y - 1) * w + x];
            grad[y * w + x] = (gx * gx + gy * gy).sqrt();
        }
    }
    let mut best = (0, 0, f64::NEG_INFINITY);
    for sy in -10i32..=10 {
        for sx in -10i32..=10 {
            let mut s = 0.0;
            for y in 12..h - 12 {
                for x in 12..w - 12 {
                    if edge_h[y * w + x] {
                        let (px, py) = ((x as i32 + sx) as usize, (y as i32 + sy) as usize);
                        s += grad[py * w + px];
                    }
                }
            }
            if s > best.2 {
                best = (sx, sy, s);
            }
        }
    }
    (best.0, best.1)
}

/// The tiles the photo does not reach keep their colours, counted in the summary and warned
/// about; every GLB passes the Khronos validator.
#[test]
fn tiles_beyond_the_orthophoto_keep_their_colours_with_a_warning() {
    let b = built();
    let tex = &b.report["tiles"]["texture"];
    let (t, u) = (
        tex["nodes_textured"].as_u64().unwrap(),
        tex["nodes_untextured"].as_u64().unwrap(),
    );
    // The photo covers one tile and a pixel of its neighbours.
    assert!(t >= 1 && u >= 2, "{tex}");
    assert!(
        b.log
            .contains(&format!("{u} of {} nodes written lie outside", t + u)),
        "no counted warning:\n{}",
        b.log
    );
    let build = b.dir.path().join("build-ortho");
    let untextured = leaf_files(&build)
        .iter()
        .filter(|p| !has_texture(p))
        .count();
    assert!(untextured >= 2, "{untextured} untextured leaves");
    let files: Vec<PathBuf> = std::fs::read_dir(build.join("gltf"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
    let refs: Vec<&Path> = files.iter().map(PathBuf::as_path).collect();
    common::validate_glbs(&refs);
}

/// CesiumJS in headless Chromium draws the textured example, looking north at the photographed
/// tile: its red roof tiles show. Roof-tile red (hue within 30° of red, saturation above
/// 0.22) comes from the photo only: the height tint of untextured surface has a saturation of
/// at most 0.18 where red leads it, and the trees are green. Measured at this view: 3.0% of the
/// screenshot, and 0 for the example built without the orthophoto. Screenshot in
/// `target/test-artifacts/texture_ortho/`.
#[test]
fn cesium_draws_the_orthophoto_colours() {
    let b = built();
    let shot = artifacts().join("cesium-ortho.png");
    let r = common::cesium_loads_at(
        &b.dir.path().join("build-ortho"),
        &shot,
        "?heading=0&pitch=-0.7&range=0.6&sse=2",
    );
    assert!(r["city_pixels"].as_f64().unwrap() > 0.5, "{r}");
    let img = image::open(&shot).unwrap().to_rgb8();
    let red = img
        .pixels()
        .filter(|p| {
            let [r, g, b] = p.0.map(|c| f64::from(c) / 255.0);
            let (mx, mn) = (r.max(g).max(b), r.min(g).min(b));
            let hue = if mx == r && mx > mn {
                60.0 * ((g - b) / (mx - mn)).rem_euclid(6.0)
            } else {
                180.0
            };
            mx > 0.25 && (mx - mn) / mx > 0.22 && !(30.0..=330.0).contains(&hue)
        })
        .count() as f64
        / f64::from(img.width() * img.height());
    eprintln!("roof-tile red: {:.1}% of the screenshot", 100.0 * red);
    assert!(
        red > 0.01,
        "roof-tile red covers {:.2}% of the view: {r}",
        100.0 * red
    );
}

/// A region of the example's first tile textured from `ortho` (written by `make`) with
/// `extra` lines in `[texture]`.
fn region_with(dir: &Path, ortho: &str, extra: &str) {
    std::fs::create_dir_all(dir.join("data")).unwrap();
    std::fs::copy(
        common::fixtures().join("montpellier/data").join(TILE),
        dir.join("data").join(TILE),
    )
    .unwrap();
    std::fs::write(
        dir.join("region.toml"),
        format!(
            "[region]\nname = \"bad\"\ncrs = \"EPSG:2154\"\n\n[[sources]]\npath = \"data/*.laz\"\n\n\
             [tiling]\ntile_size = 50.0\n\n[texture]\northophotos = \"{ortho}\"\n{extra}"
        ),
    )
    .unwrap();
}

/// A bad-input case: the orthophoto's file name, how to write it, extra `[texture]` lines and
/// what the error must say.
type Case<'a> = (&'a str, Box<dyn Fn(&Path) + 'a>, &'a str, &'a [&'a str]);

/// Each bad orthophoto is a one-line exit-2 error naming the file, and the build stops
/// before it meshes anything.
#[test]
fn bad_orthophotos_are_clear_errors_before_any_work() {
    let photo = image::open(ortho_path()).unwrap().to_rgb8();
    let real = std::fs::read(ortho_path()).unwrap();
    let cases: Vec<Case> = vec![
        (
            "plain.tif",
            Box::new(|p: &Path| photo.save(p).unwrap()),
            "",
            &["plain.tif", "no georeferencing", "world file"],
        ),
        (
            "far.tif",
            Box::new(|p: &Path| {
                common::write_geotiff(p, &photo, [700_000.0, 6_600_000.0], 0.2, None)
            }),
            "",
            &["far.tif", "misses the region"],
        ),
        (
            "unknown.tif",
            Box::new(|p: &Path| {
                common::write_geotiff(p, &photo, [770_549.8, 6_277_600.2], 0.2, Some(1))
            }),
            "",
            &["unknown.tif", "EPSG:1", "PROJ does not know"],
        ),
        (
            "utm.tif",
            Box::new(|p: &Path| {
                common::write_geotiff(p, &photo, [770_549.8, 6_277_600.2], 0.2, Some(32631))
            }),
            "",
            // Lambert-93 coordinates read as UTM 31N: reprojected, far from the region.
            &["utm.tif", "misses the region"],
        ),
        (
            "ok.tif",
            Box::new(|p: &Path| std::fs::write(p, &real).unwrap()),
            "orthophoto_crs = \"EPSG:1\"\n",
            &["region.toml:", "orthophoto_crs", "PROJ does not know"],
        ),
        (
            "cut.tif",
            Box::new(|p: &Path| std::fs::write(p, &real[..real.len() / 2]).unwrap()),
            "",
            &["cut.tif", "truncated"],
        ),
        (
            "ok.tif",
            Box::new(|p: &Path| std::fs::write(p, &real).unwrap()),
            "orthophoto_bands = [1, 2, 5]\n",
            &["ok.tif", "band 5", "has 3"],
        ),
        (
            "ok.tif",
            Box::new(|p: &Path| std::fs::write(p, &real).unwrap()),
            "orthophoto_bands = [1, 2]\n",
            &["region.toml:", "orthophoto_bands"],
        ),
        (
            "none*.tif",
            Box::new(|_: &Path| {}),
            "",
            &["region.toml:", "matches no file"],
        ),
        (
            "ok.tif",
            Box::new(|p: &Path| std::fs::write(p, &real).unwrap()),
            "model = \"sparse\"\n",
            &["region.toml", "[texture] images"],
        ),
    ];
    for (name, make, extra, want) in cases {
        let dir = tempfile::tempdir().unwrap();
        region_with(dir.path(), name, extra);
        make(&dir.path().join(name));
        let err = common::bad_input(dir.path(), &["build", "region.toml"]);
        for w in want {
            assert!(err.contains(w), "{name}: `{w}` not in: {err}");
        }
        assert!(
            !dir.path().join("build/meshes").exists(),
            "{name}: the build meshed before the error"
        );
    }
}

/// With `colour_points = true`, ingest colours the points that have none (the example's RGB
/// is all zero) from the orthophoto pixel under them: every stored point of the photographed
/// tile takes exactly that pixel's colour; switching the key on makes the chunk store stale
/// (the next build re-ingests).
#[test]
fn points_take_the_orthophoto_colour_under_them() {
    let dir = tempfile::tempdir().unwrap();
    region_with(dir.path(), "ortho.tif", "");
    std::fs::copy(ortho_path(), dir.path().join("ortho.tif")).unwrap();
    common::ok(dir.path(), &["--quiet", "build", "region.toml"]);
    let text = std::fs::read_to_string(dir.path().join("region.toml")).unwrap();
    std::fs::write(
        dir.path().join("region.toml"),
        text + "colour_points = true\n",
    )
    .unwrap();
    let out = common::ok(dir.path(), &["--json", "--quiet", "build", "region.toml"]);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert!(
        r["ingest"]["chunks_written"].as_u64().unwrap_or(0) > 0,
        "the store was not rebuilt: {}",
        r["ingest"]
    );
    let o = Orthophoto::open(&ortho_path(), [0, 1, 2]).unwrap();
    let photo = o.read_window(0, 0, o.width, o.height, 1).unwrap();
    let store = dir.path().join("build/chunks");
    let m = tiling::Manifest::load(&store.join("manifest.json")).unwrap();
    let (mut inside, mut outside) = (0, 0u64);
    for t in &m.tiles {
        let chunk = tiling::ChunkFile::open(&store.join("tiles").join(&t.file)).unwrap();
        for rec in chunk.records() {
            let p = chunk.world(rec);
            // Points on a pixel edge (LAS's centimetres meet the 0.2 m grid) may take either
            // side, as the store keeps positions in f32 from the tile origin.
            let frac = |v: f64| (v / 0.2 - (v / 0.2).round()).abs();
            if frac(p[0] - o.origin[0]) < 1e-3 || frac(o.origin[1] - p[1]) < 1e-3 {
                continue;
            }
            match o.pixel_at(&photo, None, [0, 0], p[0], p[1]) {
                Some(c) => {
                    assert_eq!(rec.rgb, c.map(|v| u16::from(v) * 257), "point at {p:?}");
                    inside += 1;
                }
                None => outside += 1,
            }
        }
    }
    eprintln!("points coloured from the orthophoto: {inside}; beyond it: {outside}");
    // Measured 54,692 of the tile's 60,653 (those on pixel edges skipped).
    assert!(inside > 50_000, "{inside} points coloured");
}

/// `[texture] points = true` bakes the points' own colours into every node's atlas: the
/// photographed tile's points coloured from the photo (as IGN ships colourised LiDAR HD) and
/// built with no image at all, its simplified leaves seen from above give the photo back far
/// better than the same leaves' vertex colours (each vertex its nearest point's colour).
/// Measured 2026-12-21: see the closing figures printed.
#[test]
fn baked_point_colours_survive_simplified_leaves() {
    use citytile::vertex_colours::nearest_colours;
    let o = Orthophoto::open(&ortho_path(), [0, 1, 2]).unwrap();
    let photo = image::open(ortho_path()).unwrap().to_rgb8();
    let mut r =
        las::Reader::from_path(common::fixtures().join("montpellier/data").join(TILE)).unwrap();
    let pd = r.read_all().unwrap();
    let pts: Vec<las::Point> = pd.points().map(|p| p.unwrap()).collect();
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    let mut b = las::Builder::from((1, 2));
    b.point_format = las::point::Format::new(3).unwrap();
    b.transforms = las::Vector {
        x: las::Transform {
            scale: 0.01,
            offset: 0.0,
        },
        y: las::Transform {
            scale: 0.01,
            offset: 0.0,
        },
        z: las::Transform {
            scale: 0.01,
            offset: 0.0,
        },
    };
    let mut w =
        las::Writer::from_path(dir.path().join("data/tile.las"), b.into_header().unwrap()).unwrap();
    let (mut xyz, mut rgb) = (Vec::new(), Vec::new());
    for mut p in pts {
        let c = o.pixel_at(&photo, None, [0, 0], p.x, p.y).unwrap_or([0; 3]);
        p.color = Some(las::Color::new(
            u16::from(c[0]) * 257,
            u16::from(c[1]) * 257,
            u16::from(c[2]) * 257,
        ));
        if c != [0; 3] {
            xyz.push([p.x, p.y, p.z]);
            rgb.push(c);
        }
        p.gps_time = Some(p.gps_time.unwrap_or(0.0));
        w.write_point(p).unwrap();
    }
    w.close().unwrap();
    std::fs::write(
        dir.path().join("region.toml"),
        "[region]\nname = \"points\"\ncrs = \"EPSG:2154\"\n\n[[sources]]\npath = \"data/*.las\"\n\
         crs = \"EPSG:2154\"\n\n[tiling]\ntile_size = 50.0\n\n[texture]\npoints = true\n",
    )
    .unwrap();
    let out = common::ok(dir.path(), &["--json", "--quiet", "build", "region.toml"]);
    let report: Value = serde_json::from_str(&out).unwrap();
    let tex = &report["tiles"]["texture"];
    assert!(tex["nodes_textured"].as_u64().unwrap_or(0) >= 1, "{tex}");
    let build = dir.path().join("build");
    let baked = from_above(&build, &o, "points-baked-from-above.png");
    // The same leaves with each vertex its nearest point's colour and no texture.
    let mut plain: Vec<TexturedGlb> = textured_leaves(&build)
        .into_iter()
        .map(|(_, g)| g)
        .collect();
    for g in &mut plain {
        let mut c = vec![None; g.mesh.vertices.len()];
        let all: Vec<usize> = (0..c.len()).collect();
        nearest_colours(&xyz, &rgb, &g.mesh.vertices, &all, None, &mut c);
        g.colour = c.into_iter().map(|c| c.unwrap_or([128; 3])).collect();
        g.atlas = image::RgbImage::from_pixel(1, 1, image::Rgb([255; 3]));
    }
    let refs: Vec<&TexturedGlb> = plain.iter().collect();
    let vertex = render_scores(&refs, &o, "points-vertex-colours-from-above.png");
    let faces: usize = plain.iter().map(|g| g.mesh.faces.len()).sum();
    let (b, v) = (baked.psnr, vertex.psnr);
    eprintln!(
        "from above against the photo, points baked: whole tile {:.2} dB, ground {:.2} dB, \
         roofs {:.2} dB; the same leaves' vertex colours ({faces} faces): {:.2}, {:.2}, {:.2} dB",
        b[0], b[1], b[2], v[0], v[1], v[2]
    );
    assert!(baked.pixels[0] > 60_000, "{:?}", baked.pixels);
    for (k, name) in ["whole tile", "ground", "roofs"].iter().enumerate() {
        assert!(
            b[k] >= v[k] + 2.0,
            "{name}: baked {:.2} dB, vertex colours {:.2} dB",
            b[k],
            v[k]
        );
    }
}
