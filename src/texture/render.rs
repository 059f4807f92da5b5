//! A small software rasteriser: renders a mesh from a posed camera into an RGB image, shading
//! each pixel from the face it sees and the perspective-correct barycentric coordinates there.
//! The synthetic texturing tests render with it both the ground truth (a procedural colour of
//! the exact surface) and the textured reconstruction (its atlas), from the same view.

use super::camera::View;
use crate::mesh::Mesh;
use rayon::prelude::*;

/// What one pixel sees: the face and the barycentric weights of its three corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Face index.
    pub face: u32,
    /// Weights of the face's corners (sum 1), perspective-correct.
    pub bary: [f64; 3],
}

/// The face seen at every pixel of `view`'s image (row-major, `None`: background). Pixel
/// centres at half-integers; faces are drawn from both sides.
pub fn visible_faces(mesh: &Mesh, view: &View) -> Vec<Option<Hit>> {
    let (w, h) = (view.camera.width as usize, view.camera.height as usize);
    let mut depth = vec![f32::INFINITY; w * h];
    let mut hits: Vec<Option<Hit>> = vec![None; w * h];
    let parallel = view.camera.model.is_orthographic();
    for_each_projected_face(mesh, view, 1.0, |fi, [a, b, c]| {
        raster(w, h, a, b, c, parallel, |k, d, bary| {
            if d < depth[k] {
                depth[k] = d;
                hits[k] = Some(Hit {
                    face: fi as u32,
                    bary,
                });
            }
        });
    });
    hits
}

/// Calls `f(face index, corners)` for every face of `mesh` in front of `view`'s camera, in
/// face order, each corner as (pixel x, pixel y) × `scale` and camera depth.
pub(crate) fn for_each_projected_face(
    mesh: &Mesh,
    view: &View,
    scale: f64,
    mut f: impl FnMut(usize, [[f64; 3]; 3]),
) {
    let proj: Vec<Option<[f64; 3]>> = mesh
        .vertices
        .par_iter()
        .map(|v| {
            let c = view.pose.to_camera(*v);
            view.camera
                .model
                .project(c)
                .map(|p| [p[0] * scale, p[1] * scale, c[2]])
        })
        .collect();
    for (fi, t) in mesh.faces.iter().enumerate() {
        if let (Some(a), Some(b), Some(c)) = (
            proj[t[0] as usize],
            proj[t[1] as usize],
            proj[t[2] as usize],
        ) {
            f(fi, [a, b, c]);
        }
    }
}

/// Renders `mesh` from `view`: each visible pixel coloured by `shade(hit)`, background black.
/// Also returns which pixels show the mesh.
pub fn render(
    mesh: &Mesh,
    view: &View,
    shade: impl Fn(&Hit) -> [u8; 3] + Sync,
) -> (image::RgbImage, Vec<bool>) {
    let hits = visible_faces(mesh, view);
    let px: Vec<[u8; 3]> = hits
        .par_iter()
        .map(|h| h.as_ref().map_or([0, 0, 0], &shade))
        .collect();
    let img = image::RgbImage::from_raw(
        view.camera.width,
        view.camera.height,
        px.into_iter().flatten().collect(),
    )
    .expect("size");
    (img, hits.iter().map(Option::is_some).collect())
}

/// Calls `f(pixel index, camera depth, perspective-correct corner weights)` for every pixel
/// of a `w × h` image whose centre (half-integer coordinates) lies in the triangle given by
/// its corners' pixel coordinates and camera depths; depth from `1/z` interpolated linearly
/// in the image, or, for a `parallel` projection, `z` itself (the weights are then the
/// screen-space ones).
#[allow(clippy::too_many_arguments)]
pub(crate) fn raster(
    w: usize,
    h: usize,
    a: [f64; 3],
    b: [f64; 3],
    c: [f64; 3],
    parallel: bool,
    mut f: impl FnMut(usize, f32, [f64; 3]),
) {
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
    let x1 = (a[0].max(b[0]).max(c[0]).ceil().max(0.0) as usize).min(w);
    let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize;
    let y1 = (a[1].max(b[1]).max(c[1]).ceil().max(0.0) as usize).min(h);
    let inv = [1.0 / a[2], 1.0 / b[2], 1.0 / c[2]];
    for y in y0..y1 {
        let py = y as f64 + 0.5;
        for x in x0..x1 {
            let px = x as f64 + 0.5;
            // Screen-space weights, then perspective-correct ones: w_i / z_i renormalised.
            let wa = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) / area;
            let wb = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) / area;
            let wc = 1.0 - wa - wb;
            if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                continue;
            }
            if parallel {
                let d = wa * a[2] + wb * b[2] + wc * c[2];
                f(y * w + x, d as f32, [wa, wb, wc]);
                continue;
            }
            let q = [wa * inv[0], wb * inv[1], wc * inv[2]];
            let s = q[0] + q[1] + q[2];
            f(y * w + x, (1.0 / s) as f32, q.map(|v| v / s));
        }
    }
}

/// The world position of a hit on `mesh`.
pub fn hit_position(mesh: &Mesh, h: &Hit) -> [f64; 3] {
    let f = mesh.faces[h.face as usize];
    std::array::from_fn(|k| {
        (0..3)
            .map(|i| h.bary[i] * mesh.vertices[f[i] as usize][k])
            .sum()
    })
}

/// Peak signal-to-noise ratio (dB) of `b` against `a` over the pixels `mask` keeps (8-bit
/// channels, peak 255). Infinite when they are equal there.
pub fn psnr(a: &image::RgbImage, b: &image::RgbImage, mask: &[bool]) -> f64 {
    let mut se = 0.0f64;
    let mut n = 0usize;
    for ((pa, pb), &m) in a.pixels().zip(b.pixels()).zip(mask) {
        if !m {
            continue;
        }
        for c in 0..3 {
            let d = f64::from(pa[c]) - f64::from(pb[c]);
            se += d * d;
        }
        n += 3;
    }
    let mse = se / n.max(1) as f64;
    if mse == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0f64 * 255.0 / mse).log10()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texture::camera::{Camera, Model};
    use crate::texture::views::look_at;

    /// A unit square at distance 10 straight ahead covers the pixels its projection says, and
    /// the barycentric position of every hit lies on the square.
    #[test]
    fn a_square_covers_its_projection() {
        let mesh = Mesh {
            vertices: vec![
                [-1.0, -1.0, 0.0],
                [1.0, -1.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 1.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            density: None,
        };
        let view = View {
            camera: Camera {
                model: Model::SimplePinhole {
                    f: 100.0,
                    cx: 50.0,
                    cy: 50.0,
                },
                width: 100,
                height: 100,
            },
            pose: look_at([0.0, 0.0, 10.0], [0.0; 3], [0.0, 1.0, 0.0]),
        };
        let hits = visible_faces(&mesh, &view);
        // ±1 m at 10 m with f = 100 px: ±10 px around the centre.
        let covered = hits.iter().filter(|h| h.is_some()).count();
        assert_eq!(covered, 400);
        for h in hits.iter().flatten() {
            let p = hit_position(&mesh, h);
            assert!(p[0].abs() <= 1.0 && p[1].abs() <= 1.0 && p[2].abs() < 1e-12);
        }
        let (img, mask) = render(&mesh, &view, |_| [255, 0, 0]);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 400);
        assert_eq!(img.get_pixel(50, 50).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(5, 5).0, [0, 0, 0]);
        assert!(psnr(&img, &img, &mask).is_infinite());
    }
}
