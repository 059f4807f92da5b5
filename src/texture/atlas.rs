//! Texture atlas: UVs by projecting each face through the camera of its view (the paper's
//! Algorithm 2, lens distortion included), the used part of each image cropped per chart and
//! packed into one texture.
//!
//! A chart is a connected set of faces (sharing a vertex) that took the same view. Its crop is
//! the bounding box of its projected vertices, grown by [`PAD`] texels so bilinear filtering
//! never reads a neighbour's texels. Crops are packed on shelves, tallest first; if they do not
//! fit the largest texture, every crop is scaled down by the same factor (fewer texels per
//! pixel everywhere, as a coarser LOD level would have; LOD parents start below one texel per
//! pixel, [`AtlasOptions::max_scale`]). Faces no view sees take a white patch
//! and keep their vertex colour (glTF multiplies `COLOR_0` with the base colour texture).

use super::camera::View;
use super::levelling::Level;
use super::pixels::bilinear;
use crate::mesh::Mesh;

/// Texels around each crop.
pub const PAD: u32 = 2;

/// Atlas settings.
#[derive(Clone, Copy, Debug)]
pub struct AtlasOptions {
    /// Largest atlas side (texels); the cap is 4096.
    pub max_size: u32,
    /// Most texels per image pixel: 1 for full resolution, less for a LOD parent (its faces
    /// cover more ground with the same budget).
    pub max_scale: f64,
}

impl Default for AtlasOptions {
    fn default() -> AtlasOptions {
        AtlasOptions {
            max_size: 4096,
            max_scale: 1.0,
        }
    }
}

/// A mesh with texture coordinates and its atlas.
#[derive(Clone, Debug)]
pub struct Textured {
    /// The mesh, a vertex per (vertex, chart) so each corner has one UV.
    pub mesh: Mesh,
    /// Per vertex of `mesh`: glTF texture coordinates (0..1, origin at the image's top left).
    pub uv: Vec<[f32; 2]>,
    /// Per vertex of `mesh`: whether it takes its colour from an image (false: from its
    /// vertex colour, on the atlas's white patch).
    pub textured: Vec<bool>,
    /// Per vertex of `mesh`: the vertex of the input mesh it copies.
    pub source_vertex: Vec<u32>,
    /// The atlas.
    pub atlas: image::RgbImage,
    /// Texels per image pixel (1 unless the crops had to shrink to fit).
    pub scale: f64,
}

/// One chart: its view, faces, and crop in the view's image (pixels).
struct Chart {
    view: u32,
    faces: Vec<u32>,
    lo: [f64; 2],
    hi: [f64; 2],
}

/// Textures `mesh` from `images` (one per view) with each face's view from `choice`
/// ([`super::views::select_views`]).
pub fn bake(
    mesh: &Mesh,
    views: &[View],
    images: &[image::RgbImage],
    choice: &[Option<u32>],
    opts: &AtlasOptions,
) -> Textured {
    let identity = vec![Level::default(); views.len()];
    bake_levelled(mesh, views, images, choice, &identity, opts)
}

/// [`bake`], each crop corrected by its view's colour level as it is copied
/// ([`super::levelling::estimate_levels`]), so no levelled copy of the images is needed.
pub fn bake_levelled(
    mesh: &Mesh,
    views: &[View],
    images: &[image::RgbImage],
    choice: &[Option<u32>],
    levels: &[Level],
    opts: &AtlasOptions,
) -> Textured {
    bake_scaled(mesh, views, images, choice, levels, &[], opts)
}

/// [`bake_levelled`] with `gains[v]` times the texels per pixel of view `v`'s image (an
/// image reduced k times takes k times the texels per pixel: the same per metre); empty:
/// all 1.
pub fn bake_scaled(
    mesh: &Mesh,
    views: &[View],
    images: &[image::RgbImage],
    choice: &[Option<u32>],
    levels: &[Level],
    gains: &[f64],
    opts: &AtlasOptions,
) -> Textured {
    let gain = |v: u32| gains.get(v as usize).copied().unwrap_or(1.0);
    assert_eq!(views.len(), images.len());
    assert_eq!(views.len(), levels.len());
    assert_eq!(choice.len(), mesh.faces.len());
    let charts = charts(mesh, views, choice);
    let untextured: Vec<u32> = (0..mesh.faces.len() as u32)
        .filter(|&f| choice[f as usize].is_none())
        .collect();
    // Crop sizes at scale 1, then the packing, shrinking until it fits.
    let sizes = |s: f64| -> Vec<[u32; 2]> {
        let mut v: Vec<[u32; 2]> = charts
            .iter()
            .map(|c| {
                let s = s * gain(c.view);
                std::array::from_fn(|a| ((c.hi[a] - c.lo[a]) * s).ceil() as u32 + 1 + 2 * PAD)
            })
            .collect();
        v.push([4, 4]); // the white patch
        v
    };
    let mut scale = opts.max_scale.clamp(1e-3, 1.0);
    let (places, size) = loop {
        let s = sizes(scale);
        if let Some(p) = shelf_pack(&s, opts.max_size) {
            break p;
        }
        scale *= 0.8;
    };
    let [aw, ah] = size;
    let mut atlas = image::RgbImage::new(aw, ah);
    // White patch.
    let white = places[charts.len()];
    for y in 0..4 {
        for x in 0..4 {
            atlas.put_pixel(white[0] + x, white[1] + y, image::Rgb([255, 255, 255]));
        }
    }
    let mut out = Textured {
        mesh: Mesh::default(),
        uv: Vec::new(),
        textured: Vec::new(),
        source_vertex: Vec::new(),
        atlas: image::RgbImage::new(1, 1),
        scale,
    };
    let mut faces: Vec<(u32, [u32; 3])> = Vec::with_capacity(mesh.faces.len());
    // Texel (x, y) of the atlas for image pixel coordinates p of chart c.
    let to_atlas = |c: &Chart, place: [u32; 2], p: [f64; 2]| -> [f64; 2] {
        let scale = scale * gain(c.view);
        std::array::from_fn(|a| f64::from(place[a] + PAD) + (p[a] - c.lo[a]) * scale)
    };
    for (ci, c) in charts.iter().enumerate() {
        let place = places[ci];
        let v = &views[c.view as usize];
        let img = &images[c.view as usize];
        let level = &levels[c.view as usize];
        // Copy the crop: each atlas texel centre maps back to image coordinates.
        let s = sizes(scale)[ci];
        let scale = scale * gain(c.view);
        for ty in 0..s[1] {
            for tx in 0..s[0] {
                let ix = c.lo[0] + (f64::from(tx) + 0.5 - f64::from(PAD)) / scale;
                let iy = c.lo[1] + (f64::from(ty) + 0.5 - f64::from(PAD)) / scale;
                let px = level.apply(bilinear(img, ix, iy).0);
                atlas.put_pixel(place[0] + tx, place[1] + ty, image::Rgb(px));
            }
        }
        let mut local: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
        for &f in &c.faces {
            let tri = mesh.faces[f as usize].map(|vi| {
                *local.entry(vi).or_insert_with(|| {
                    let p = v
                        .camera
                        .model
                        .project(v.pose.to_camera(mesh.vertices[vi as usize]))
                        .expect("selected views see the face");
                    let t = to_atlas(c, place, p);
                    out.mesh.vertices.push(mesh.vertices[vi as usize]);
                    out.uv
                        .push([(t[0] / f64::from(aw)) as f32, (t[1] / f64::from(ah)) as f32]);
                    out.textured.push(true);
                    out.source_vertex.push(vi);
                    out.mesh.vertices.len() as u32 - 1
                })
            });
            faces.push((f, tri));
        }
    }
    let centre = [
        (f64::from(white[0]) + 2.0) / f64::from(aw),
        (f64::from(white[1]) + 2.0) / f64::from(ah),
    ]
    .map(|c| c as f32);
    let mut local: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    for &f in &untextured {
        let tri = mesh.faces[f as usize].map(|vi| {
            *local.entry(vi).or_insert_with(|| {
                out.mesh.vertices.push(mesh.vertices[vi as usize]);
                out.uv.push(centre);
                out.textured.push(false);
                out.source_vertex.push(vi);
                out.mesh.vertices.len() as u32 - 1
            })
        });
        faces.push((f, tri));
    }
    // Faces back in the input's order.
    faces.sort_by_key(|f| f.0);
    out.mesh.faces = faces.into_iter().map(|f| f.1).collect();
    out.atlas = atlas;
    out
}

/// Faces grouped into charts: connected (through shared vertices) faces of one view, in order
/// of their first face.
fn charts(mesh: &Mesh, views: &[View], choice: &[Option<u32>]) -> Vec<Chart> {
    let n = mesh.faces.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            p[x as usize] = p[p[x as usize] as usize];
            x = p[x as usize];
        }
        x
    }
    // The first face of each view at each vertex: faces meeting it with the same view join.
    let mut first: std::collections::HashMap<(u32, u32), u32> = std::collections::HashMap::new();
    for (fi, f) in mesh.faces.iter().enumerate() {
        let Some(v) = choice[fi] else { continue };
        for &vi in f {
            let e = *first.entry((vi, v)).or_insert(fi as u32);
            let (a, b) = (find(&mut parent, e), find(&mut parent, fi as u32));
            if a != b {
                // The smaller root wins, so chart order does not depend on the join order.
                let (lo, hi) = (a.min(b), a.max(b));
                parent[hi as usize] = lo;
            }
        }
    }
    let mut index: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
    let mut out: Vec<Chart> = Vec::new();
    for fi in 0..n as u32 {
        let Some(v) = choice[fi as usize] else {
            continue;
        };
        let r = find(&mut parent, fi);
        let ci = *index.entry(r).or_insert_with(|| {
            out.push(Chart {
                view: v,
                faces: Vec::new(),
                lo: [f64::INFINITY; 2],
                hi: [f64::NEG_INFINITY; 2],
            });
            out.len() - 1
        });
        let c = &mut out[ci];
        c.faces.push(fi);
        let view = &views[v as usize];
        for &vi in &mesh.faces[fi as usize] {
            if let Some(p) = view
                .camera
                .model
                .project(view.pose.to_camera(mesh.vertices[vi as usize]))
            {
                for (a, &pa) in p.iter().enumerate() {
                    c.lo[a] = c.lo[a].min(pa);
                    c.hi[a] = c.hi[a].max(pa);
                }
            }
        }
    }
    out
}

/// Places rectangles on shelves, tallest first, in an atlas of power-of-two width (at most
/// `max`): the top-left corner of each and the atlas size, or `None` if they do not fit.
fn shelf_pack(sizes: &[[u32; 2]], max: u32) -> Option<(Vec<[u32; 2]>, [u32; 2])> {
    if sizes.iter().any(|s| s[0] > max || s[1] > max) {
        return None;
    }
    let area: u64 = sizes
        .iter()
        .map(|s| u64::from(s[0]) * u64::from(s[1]))
        .sum();
    let widest = sizes.iter().map(|s| s[0]).max().unwrap_or(1);
    let width = ((area as f64 * 1.2).sqrt().ceil() as u32)
        .max(widest)
        .next_power_of_two()
        .min(max);
    let mut order: Vec<usize> = (0..sizes.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(sizes[i][1]), i));
    let mut places = vec![[0u32; 2]; sizes.len()];
    let (mut x, mut y, mut shelf) = (0u32, 0u32, 0u32);
    for i in order {
        let [w, h] = sizes[i];
        if x + w > width {
            y += shelf;
            x = 0;
            shelf = 0;
        }
        if y + h > max {
            return None;
        }
        places[i] = [x, y];
        x += w;
        shelf = shelf.max(h);
    }
    let height = (y + shelf).next_multiple_of(4).max(4);
    Some((places, [width, height]))
}

/// The colour of `t` at a point of face `face` with corner weights `bary` (the atlas sampled
/// at the interpolated UV; `vertex_colour` for faces no view saw).
pub fn sample(t: &Textured, face: usize, bary: [f64; 3], vertex_colour: [u8; 3]) -> [u8; 3] {
    let f = t.mesh.faces[face];
    if !t.textured[f[0] as usize] {
        return vertex_colour;
    }
    let uv: [f64; 2] = std::array::from_fn(|a| {
        (0..3)
            .map(|i| bary[i] * f64::from(t.uv[f[i] as usize][a]))
            .sum()
    });
    bilinear(
        &t.atlas,
        uv[0] * f64::from(t.atlas.width()),
        uv[1] * f64::from(t.atlas.height()),
    )
    .0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shelves_hold_every_rectangle_without_overlap() {
        let sizes: Vec<[u32; 2]> = (0..200u32)
            .map(|i| [5 + (i * 37) % 60, 3 + (i * 53) % 40])
            .collect();
        let (places, [w, h]) = shelf_pack(&sizes, 4096).unwrap();
        for (i, (p, s)) in places.iter().zip(&sizes).enumerate() {
            assert!(p[0] + s[0] <= w && p[1] + s[1] <= h);
            for (q, t) in places.iter().zip(&sizes).skip(i + 1) {
                let apart = p[0] + s[0] <= q[0]
                    || q[0] + t[0] <= p[0]
                    || p[1] + s[1] <= q[1]
                    || q[1] + t[1] <= p[1];
                assert!(apart, "{p:?}{s:?} overlaps {q:?}{t:?}");
            }
        }
        assert!(w.is_power_of_two());
        // Too large for the cap: the caller shrinks.
        assert!(shelf_pack(&[[50, 50]; 20], 64).is_none());
    }

    #[test]
    fn bilinear_interpolates_between_pixel_centres() {
        let mut img = image::RgbImage::new(2, 1);
        img.put_pixel(0, 0, image::Rgb([0, 0, 0]));
        img.put_pixel(1, 0, image::Rgb([200, 100, 50]));
        assert_eq!(bilinear(&img, 0.5, 0.5).0, [0, 0, 0]);
        assert_eq!(bilinear(&img, 1.0, 0.5).0, [100, 50, 25]);
        assert_eq!(bilinear(&img, 5.0, 0.5).0, [200, 100, 50]);
    }
}
