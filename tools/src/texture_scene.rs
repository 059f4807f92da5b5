//! The synthetic textured scene of the texturing tests and `gen_texture_scene`: a 100 m
//! city (ground and six boxes) with an exact surface and a procedural colour, photographed by
//! eight posed cameras on a circular orbit (the paper's set-up) and one held-out camera, with
//! a software rasteriser; written as images and a COLMAP text model, and as a region to build.
//! Tests include this file by path (with `city.rs` as the crate's `city` module).

use crate::city;
use citytile::mesh::Mesh;
use citytile::texture::camera::View;
use citytile::texture::camera::{Camera, Model};
use citytile::texture::render::{hit_position, render};
use citytile::texture::similarity::Similarity;
use citytile::texture::views::look_at;
use std::path::Path;

/// Buildings: (x0, y0, width, depth, height).
pub const BUILDINGS: [[f64; 5]; 6] = [
    [-30.0, -28.0, 16.0, 12.0, 24.0],
    [4.0, -30.0, 14.0, 18.0, 10.0],
    [-34.0, 8.0, 12.0, 22.0, 14.0],
    [-6.0, 2.0, 10.0, 10.0, 32.0],
    [14.0, 6.0, 20.0, 12.0, 8.0],
    [18.0, 26.0, 12.0, 10.0, 18.0],
];

/// The exact surface: a 100 m ground with the buildings' roofs and walls on it (1 m quads).
pub fn truth() -> Mesh {
    let mut m = Mesh::default();
    city::quads(
        &mut m.vertices,
        &mut m.faces,
        [-50.0, -50.0, 0.0],
        [100.0, 0.0, 0.0],
        [0.0, 100.0, 0.0],
        100,
        100,
    );
    for b in BUILDINGS {
        let [x, y, w, d, h] = b;
        let cells = [w as usize, d as usize, h as usize];
        city::box_surface(&mut m.vertices, &mut m.faces, [x, y], [w, d, h], cells);
    }
    m
}

/// The procedural colour of the surface at `p`: 1.5 m blocks of flat colour (like paving,
/// roof tiles, road markings) with sharp edges, over a smooth 10 m shading. The blocks' edges
/// are sharper than the reconstruction's vertices (about 0.3 m apart) can carry and wider
/// than the images' 0.13–0.2 m pixels.
pub fn colour(p: [f64; 3]) -> [u8; 3] {
    let cell = p.map(|c| (c / 1.5).floor() as i64);
    let mut h = (cell[0] * 73_856_093) ^ (cell[1] * 19_349_663) ^ (cell[2] * 83_492_791);
    h = h.wrapping_mul(0x5851_f42d_4c95_7f2d);
    let block = [(h >> 40) & 255, (h >> 24) & 255, (h >> 8) & 255].map(|v| v as f64 / 255.0);
    let shade = 0.75 + 0.25 * (0.6 * p[0] + 0.4 * p[2]).sin() * (0.5 * p[1]).cos();
    block.map(|v| ((0.15 + 0.8 * v) * shade * 255.0).round().clamp(0.0, 255.0) as u8)
}

pub fn view(eye: [f64; 3]) -> View {
    scaled_view(eye, 1)
}

/// The view from `eye` with `s` times the pixels per side.
pub fn scaled_view(eye: [f64; 3], s: u32) -> View {
    let k = f64::from(s);
    View {
        camera: Camera {
            model: Model::SimpleRadial {
                f: 1200.0 * k,
                cx: 512.0 * k,
                cy: 384.0 * k,
                k: -0.02,
            },
            width: 1024 * s,
            height: 768 * s,
        },
        pose: look_at(eye, [0.0, 0.0, 5.0], [0.0, 0.0, 1.0]),
    }
}

/// What a camera at `eye` records of the exact surface: the procedural colour averaged over
/// each pixel (3 × 3 samples, as a lens and sensor integrate), and which pixels show it.
pub fn photograph(exact: &Mesh, eye: [f64; 3]) -> (image::RgbImage, Vec<bool>) {
    const S: u32 = 3;
    let (fine, fine_mask) = render(exact, &scaled_view(eye, S), |h| {
        colour(hit_position(exact, h))
    });
    let (w, h) = (fine.width() / S, fine.height() / S);
    let mut img = image::RgbImage::new(w, h);
    let mut mask = vec![false; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 3];
            let mut hits = 0;
            for j in 0..S {
                for i in 0..S {
                    let (fx, fy) = (x * S + i, y * S + j);
                    let p = fine.get_pixel(fx, fy);
                    for c in 0..3 {
                        sum[c] += u32::from(p[c]);
                    }
                    hits += u32::from(fine_mask[(fy * fine.width() + fx) as usize]);
                }
            }
            img.put_pixel(
                x,
                y,
                image::Rgb(sum.map(|v| ((v + S * S / 2) / (S * S)) as u8)),
            );
            // Pixels wholly on the surface (edge pixels mix in the background).
            mask[(y * w + x) as usize] = hits == S * S;
        }
    }
    (img, mask)
}

/// The orthophoto of the exact surface: straight down over the scene's 100 m square at
/// `pixel` metres (a parallel projection, as an orthophoto mosaic is), rendered at 3 × 3
/// samples per pixel and filtered down; its top-left corner is at scene (−50, 50).
pub fn orthophoto(exact: &Mesh, pixel: f64) -> image::RgbImage {
    const S: u32 = 3;
    let n = (100.0 / pixel).round() as u32;
    let f = f64::from(S) / pixel;
    let fine_view = View {
        camera: Camera {
            model: Model::Orthographic {
                fx: f,
                fy: f,
                cx: 50.0 * f,
                cy: 50.0 * f,
            },
            width: n * S,
            height: n * S,
        },
        pose: citytile::texture::camera::Pose {
            r: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            t: [0.0, 0.0, 10_000.0],
        },
    };
    let (fine, _) = render(exact, &fine_view, |h| colour(hit_position(exact, h)));
    image::imageops::resize(&fine, n, n, image::imageops::FilterType::Triangle)
}

/// Camera centres of the eight views on a circular orbit (radius 110 m, 100 m up).
pub fn orbit_eyes() -> Vec<[f64; 3]> {
    (0..8)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 8.0;
            [110.0 * a.cos(), 110.0 * a.sin(), 100.0]
        })
        .collect()
}

/// A camera centre between two orbit positions, lower: not used for texturing.
pub fn held_out_eye() -> [f64; 3] {
    let a = 1.5 * std::f64::consts::TAU / 8.0;
    [95.0 * a.cos(), 95.0 * a.sin(), 80.0]
}

pub fn held_out() -> View {
    view(held_out_eye())
}

/// Points sampled on the exact surface (4 per m², deterministic), with exact normals.
pub fn samples(m: &Mesh) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    let mut rng = city::Rng(7);
    let (mut p, mut n) = (Vec::new(), Vec::new());
    for f in &m.faces {
        let [a, b, c] = f.map(|i| m.vertices[i as usize]);
        let u: [f64; 3] = std::array::from_fn(|k| b[k] - a[k]);
        let v: [f64; 3] = std::array::from_fn(|k| c[k] - a[k]);
        let cr = m.face_cross(f);
        let area = 0.5 * (cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]).sqrt();
        let count = (4.0 * area + rng.uniform()).floor() as usize;
        for _ in 0..count {
            let (mut s, mut t) = (rng.uniform(), rng.uniform());
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            let q: [f64; 3] = std::array::from_fn(|k| a[k] + s * u[k] + t * v[k]);
            // The ground under a building is inside it: no sensor sees it.
            let under = BUILDINGS.iter().any(|b| {
                q[2] < 1e-9
                    && q[0] > b[0]
                    && q[0] < b[0] + b[2]
                    && q[1] > b[1]
                    && q[1] < b[1] + b[3]
            });
            if !under {
                p.push(q);
                n.push(cr.map(|c| (c / (2.0 * area)) as f32));
            }
        }
    }
    (p, n)
}

/// The image files' names, in orbit order: PNG, the fourth JPEG.
pub fn image_names() -> Vec<String> {
    (0..8)
        .map(|i| {
            if i == 3 {
                format!("view{i}.jpg")
            } else {
                format!("view{i}.png")
            }
        })
        .collect()
}

/// Writes `views` and their `images` as a user brings them: the images in `dir/images` (PNG,
/// the fourth as JPEG) and a COLMAP text model of their cameras in `dir/sparse`, in the frame
/// that `to_world` takes to the views' (`None`: the views' own). Image ids run backwards so
/// the model's order (by id) differs from the files'.
pub fn write_colmap(
    dir: &Path,
    views: &[View],
    images: &[image::RgbImage],
    to_world: Option<&Similarity>,
) {
    let names = image_names();
    let model = dir.join("sparse");
    let image_dir = dir.join("images");
    std::fs::create_dir_all(&model).unwrap();
    std::fs::create_dir_all(&image_dir).unwrap();
    let mut cams = String::from("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let mut imgs = String::from("# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    for (i, (v, img)) in views.iter().zip(images).enumerate() {
        let Model::SimpleRadial { f, cx, cy, k } = v.camera.model else {
            unreachable!()
        };
        cams += &format!(
            "{} SIMPLE_RADIAL {} {} {f} {cx} {cy} {k}\n",
            i + 1,
            v.camera.width,
            v.camera.height
        );
        // The model pose whose world pose is the view's: R_m = R_w R, t_m = (t_w + R_w t) / s.
        let pose = match to_world {
            None => v.pose,
            Some(sim) => {
                let (rw, r) = (&v.pose.r, &sim.rotation);
                let rm: [[f64; 3]; 3] = std::array::from_fn(|i| {
                    std::array::from_fn(|j| (0..3).map(|k| rw[i][k] * r[k][j]).sum())
                });
                let t = std::array::from_fn(|i| {
                    (v.pose.t[i] + (0..3).map(|k| rw[i][k] * sim.translation[k]).sum::<f64>())
                        / sim.scale
                });
                citytile::texture::camera::Pose { r: rm, t }
            }
        };
        let q = pose.to_quaternion();
        let t = pose.t;
        let name = &names[i];
        imgs += &format!(
            "{} {} {} {} {} {} {} {} {} {name}\n\n",
            8 - i,
            q[0],
            q[1],
            q[2],
            q[3],
            t[0],
            t[1],
            t[2],
            i + 1
        );
        img.save(image_dir.join(name)).unwrap();
    }
    std::fs::write(model.join("cameras.txt"), cams).unwrap();
    std::fs::write(model.join("images.txt"), imgs).unwrap();
    std::fs::write(model.join("points3D.txt"), "# none\n").unwrap();
}

/// Where `write_region` puts the scene's origin in its working CRS (EPSG:2154, Lambert-93,
/// near Montpellier): tile edges of a 50 m grid fall on the scene's x = 0 and y = 0 lines, so
/// the 2 × 2 tiles cut buildings.
pub const REGION_OFFSET: [f64; 3] = [770_000.0, 6_280_000.0, 40.0];

/// Writes the scene as a region to build: `points.ply` (the exact surface sampled with
/// exact normals and its colour, in the working CRS), the images and a COLMAP model in the scene's own frame
/// (placed by `[texture] similarity`), and `region.toml` with 50 m tiles.
pub fn write_region(dir: &Path, views: &[View], images: &[image::RgbImage], exact: &Mesh) {
    std::fs::create_dir_all(dir).unwrap();
    let (p, n) = samples(exact);
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
         property double z\nproperty float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        p.len()
    );
    let o = REGION_OFFSET;
    for (q, n) in p.iter().zip(&n) {
        let c = colour(*q);
        ply += &format!(
            "{} {} {} {} {} {} {} {} {}\n",
            q[0] + o[0],
            q[1] + o[1],
            q[2] + o[2],
            n[0],
            n[1],
            n[2],
            c[0],
            c[1],
            c[2]
        );
    }
    std::fs::write(dir.join("points.ply"), ply).unwrap();
    write_colmap(dir, views, images, None);
    let region = format!(
        r#"# The synthetic textured scene (tools/src/texture_scene.rs).
[region]
name = "texture-scene"
crs = "EPSG:2154"
bbox = [{x0}, {y0}, {x1}, {y1}]

[[sources]]
path = "points.ply"
crs = "EPSG:2154"

[tiling]
tile_size = 50.0

[texture]
model = "sparse"
images = "images"
# The model is in the scene's frame: world = model + offset.
similarity = [1.0, 1.0, 0.0, 0.0, 0.0, {ox}, {oy}, {oz}]
"#,
        x0 = o[0] - 50.0,
        y0 = o[1] - 50.0,
        x1 = o[0] + 50.0,
        y1 = o[1] + 50.0,
        ox = o[0],
        oy = o[1],
        oz = o[2],
    );
    std::fs::write(dir.join("region.toml"), region).unwrap();
}
