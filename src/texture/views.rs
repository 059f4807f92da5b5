//! View selection: which image textures each face.
//!
//! The paper's Algorithm 1 gives each face the view whose direction best faces it, with no
//! depth test, so a face hidden behind a building takes a view that cannot see it. Here each
//! view first renders a depth buffer of the mesh (a z-buffer rasteriser, `1/z` interpolated so
//! depth is perspective-correct), and a face is a candidate for a view only if it lies inside
//! the image, faces the camera (angle below `max_angle`) and is not occluded: its centroid is no
//! deeper than the buffer there, up to the depth a buffer pixel spans at the face's angle. Among candidates the face takes the view in
//! which it projects to the largest area — the most texels, which already weighs the angle and
//! the distance.

use super::camera::{Pose, View};
use crate::mesh::Mesh;
use glam::DVec3;
use rayon::prelude::*;

/// Default [`SelectOptions::max_angle_parallel`] (degrees).
pub const MAX_ANGLE_PARALLEL: f64 = 70.0;

/// Selection settings.
#[derive(Clone, Copy, Debug)]
pub struct SelectOptions {
    /// Depth-test faces against each view's depth buffer (off: the paper's Algorithm 1).
    pub occlusion: bool,
    /// Depth buffer resolution as a fraction of the image's.
    pub buffer_scale: f64,
    /// Faces seen more obliquely than this (degrees) are not candidates.
    pub max_angle: f64,
    /// The same for a parallel projection (an orthophoto): steeper faces, walls above all,
    /// would take a few pixels stretched over their height.
    pub max_angle_parallel: f64,
    /// Depth slack beyond the buffer's own resolution, as a fraction of the depth.
    pub depth_tolerance: f64,
}

impl Default for SelectOptions {
    fn default() -> SelectOptions {
        SelectOptions {
            occlusion: true,
            buffer_scale: 0.25,
            max_angle: 80.0,
            max_angle_parallel: MAX_ANGLE_PARALLEL,
            depth_tolerance: 0.002,
        }
    }
}

/// A view's depth buffer: camera z of the nearest surface per buffer pixel.
pub struct DepthBuffer {
    width: usize,
    height: usize,
    scale: f64,
    z: Vec<f32>,
}

impl DepthBuffer {
    /// Renders `mesh` from `view`.
    pub fn render(mesh: &Mesh, view: &View, scale: f64) -> DepthBuffer {
        DepthBuffer::render_all(&[mesh], view, scale)
    }

    /// Renders every mesh of `meshes` into one buffer (a tile and its neighbours' skirts).
    pub fn render_all(meshes: &[&Mesh], view: &View, scale: f64) -> DepthBuffer {
        let width = ((f64::from(view.camera.width) * scale).ceil() as usize).max(1);
        let height = ((f64::from(view.camera.height) * scale).ceil() as usize).max(1);
        let mut z = vec![f32::INFINITY; width * height];
        let parallel = view.camera.model.is_orthographic();
        for mesh in meshes {
            super::render::for_each_projected_face(mesh, view, scale, |_, [a, b, c]| {
                super::render::raster(width, height, a, b, c, parallel, |k, d, _| {
                    if d < z[k] {
                        z[k] = d;
                    }
                });
            });
        }
        DepthBuffer {
            width,
            height,
            scale,
            z,
        }
    }

    /// Buffer depth at image pixel (x, y); `None` outside.
    pub fn at(&self, x: f64, y: f64) -> Option<f32> {
        let (i, j) = ((x * self.scale).floor(), (y * self.scale).floor());
        if i < 0.0 || j < 0.0 || i >= self.width as f64 || j >= self.height as f64 {
            return None;
        }
        Some(self.z[j as usize * self.width + i as usize])
    }
}

/// The view each face takes (`None`: no view sees it), in face order: among its candidates
/// ([`candidates`]) the one in which it projects to the largest area.
pub fn select_views(mesh: &Mesh, views: &[View], opts: &SelectOptions) -> Vec<Option<u32>> {
    candidates(mesh, views, opts)
        .iter()
        .map(|c| best_view(c))
        .collect()
}

/// The candidate with the largest projected area (the first of equals).
pub fn best_view(candidates: &[(u32, f64)]) -> Option<u32> {
    candidates
        .iter()
        .fold(None, |best: Option<(u32, f64)>, &(v, a)| {
            if best.is_none_or(|(_, b)| a > b) {
                Some((v, a))
            } else {
                best
            }
        })
        .map(|b| b.0)
}

/// Per face, the views that see it (inside the image, facing the camera within `max_angle`,
/// not occluded when `occlusion` is on) with its projected area there (px²), in view order.
pub fn candidates(mesh: &Mesh, views: &[View], opts: &SelectOptions) -> Vec<Vec<(u32, f64)>> {
    candidates_among(mesh, &Mesh::default(), views, opts)
}

/// [`candidates`] for the faces of `mesh`, with `occluders` (surface around it that is not
/// textured here, such as the neighbouring tiles' skirts) in the depth buffers too.
pub fn candidates_among(
    mesh: &Mesh,
    occluders: &Mesh,
    views: &[View],
    opts: &SelectOptions,
) -> Vec<Vec<(u32, f64)>> {
    candidates_covered(mesh, occluders, views, &[], opts)
}

/// Which pixels of a view's image hold data (row-major over the camera's width × height;
/// `None`: all), e.g. a reprojected orthophoto's footprint.
pub type Coverage = Option<Vec<bool>>;

/// [`candidates_among`] where a face takes a view only if its corners fall on pixels that
/// hold data (`coverage`, one per view; empty or `None`: all do).
pub fn candidates_covered(
    mesh: &Mesh,
    occluders: &Mesh,
    views: &[View],
    coverage: &[Coverage],
    opts: &SelectOptions,
) -> Vec<Vec<(u32, f64)>> {
    let buffers: Vec<Option<DepthBuffer>> = views
        .par_iter()
        .map(|v| {
            opts.occlusion
                .then(|| DepthBuffer::render_all(&[mesh, occluders], v, opts.buffer_scale))
        })
        .collect();
    let cos_max = opts.max_angle.to_radians().cos();
    let cos_max_parallel = opts.max_angle_parallel.to_radians().cos();
    mesh.faces
        .par_iter()
        .with_min_len(1024)
        .map(|f| {
            let p = f.map(|i| mesh.vertices[i as usize]);
            let n = normal(p);
            let g: [f64; 3] = std::array::from_fn(|k| (p[0][k] + p[1][k] + p[2][k]) / 3.0);
            let mut out = Vec::new();
            for (vi, v) in views.iter().enumerate() {
                let d = v.towards_camera(g);
                let cos = n.iter().zip(&d).map(|(a, b)| a * b).sum::<f64>();
                let parallel = v.camera.model.is_orthographic();
                if cos < if parallel { cos_max_parallel } else { cos_max } {
                    continue;
                }
                let uv: Option<Vec<[f64; 2]>> = p
                    .iter()
                    .map(|q| v.camera.model.project(v.pose.to_camera(*q)))
                    .collect();
                let Some(uv) = uv else { continue };
                let inside = |q: &[f64; 2]| {
                    q[0] >= 0.0
                        && q[1] >= 0.0
                        && q[0] <= f64::from(v.camera.width)
                        && q[1] <= f64::from(v.camera.height)
                };
                if !uv.iter().all(inside) {
                    continue;
                }
                if let Some(Some(c)) = coverage.get(vi) {
                    let (w, h) = (v.camera.width, v.camera.height);
                    let has_data = |q: &[f64; 2]| {
                        let (x, y) = ((q[0] as u32).min(w - 1), (q[1] as u32).min(h - 1));
                        c[(y * w + x) as usize]
                    };
                    if !uv.iter().all(has_data) {
                        continue;
                    }
                }
                if let Some(buf) = &buffers[vi] {
                    let zc = v.pose.to_camera(g)[2];
                    let cx = (uv[0][0] + uv[1][0] + uv[2][0]) / 3.0;
                    let cy = (uv[0][1] + uv[1][1] + uv[2][1]) / 3.0;
                    // The buffer holds one depth per buffer pixel: across its footprint a face
                    // seen at angle θ changes depth by up to footprint · tan θ.
                    // (A parallel projection's depth is measured from a plane far above the
                    // city: no slack grows with it.)
                    let cos = cos.max(0.05);
                    let footprint = v.camera.model.pixel_size(zc) / opts.buffer_scale;
                    let tan = (1.0 - cos * cos).sqrt() / cos;
                    let relative = if parallel {
                        0.0
                    } else {
                        opts.depth_tolerance * zc
                    };
                    let slack = footprint * (tan + 1.0) + relative;
                    match buf.at(cx, cy) {
                        Some(zb) if zc <= f64::from(zb) + slack => {}
                        _ => continue,
                    }
                }
                let area = 0.5
                    * ((uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1])
                        - (uv[1][1] - uv[0][1]) * (uv[2][0] - uv[0][0]))
                        .abs();
                out.push((vi as u32, area));
            }
            out
        })
        .collect()
}

fn normal(p: [[f64; 3]; 3]) -> [f64; 3] {
    let [a, b, c] = p.map(DVec3::from);
    let n = (b - a).cross(c - a);
    (n / n.length().max(1e-300)).to_array()
}

/// A pose looking from `eye` at `target`, image y pointing down the world's `up` projected
/// (COLMAP's camera frame: x right, y down, z forward).
pub fn look_at(eye: [f64; 3], target: [f64; 3], up: [f64; 3]) -> Pose {
    let unit = |v: DVec3| v / v.length();
    let z = unit(DVec3::from(target) - DVec3::from(eye));
    let x = unit(z.cross(up.into()));
    let y = z.cross(x);
    let r = [x, y, z].map(|v| v.to_array());
    let t = std::array::from_fn(|i| -(0..3).map(|k| r[i][k] * eye[k]).sum::<f64>());
    Pose { r, t }
}

/// Smooths a view choice so that neighbouring faces prefer the same view, as a Potts model
/// solved by iterated conditional modes: in each sweep, face by face in index order (so the
/// result is the same on any number of threads), a face takes the candidate view maximising
/// `area / best area + weight · (share of its edge neighbours with that view)`. Fewer charts
/// mean fewer seams where two views' colours or registration differ; a face never takes a view
/// that does not see it. Faces without candidates stay `None`.
pub fn smooth_choice(
    mesh: &Mesh,
    candidates: &[Vec<(u32, f64)>],
    choice: &[Option<u32>],
    weight: f64,
    sweeps: usize,
) -> Vec<Option<u32>> {
    let adj = edge_neighbours(mesh);
    let mut cur = choice.to_vec();
    for _ in 0..sweeps {
        let mut changed = false;
        for f in 0..mesh.faces.len() {
            let c = &candidates[f];
            let best_area = c.iter().map(|x| x.1).fold(0.0, f64::max);
            if c.is_empty() || best_area <= 0.0 {
                continue;
            }
            let nb = &adj[f];
            let mut best: Option<(u32, f64)> = None;
            for &(v, area) in c {
                let same = nb.iter().filter(|&&g| cur[g as usize] == Some(v)).count();
                let score = area / best_area + weight * same as f64 / nb.len().max(1) as f64;
                if best.is_none_or(|(_, s)| score > s) {
                    best = Some((v, score));
                }
            }
            let b = best.map(|b| b.0);
            if b != cur[f] {
                cur[f] = b;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    cur
}

/// For every face, the faces sharing one of its edges.
fn edge_neighbours(mesh: &Mesh) -> Vec<Vec<u32>> {
    let mut edges: Vec<(u32, u32, u32)> = Vec::with_capacity(mesh.faces.len() * 3);
    for (fi, f) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            edges.push((a.min(b), a.max(b), fi as u32));
        }
    }
    edges.par_sort_unstable();
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); mesh.faces.len()];
    for run in edges.chunk_by(|x, y| x.0 == y.0 && x.1 == y.1) {
        for x in run {
            for y in run {
                if x.2 != y.2 {
                    adj[x.2 as usize].push(y.2);
                }
            }
        }
    }
    adj
}

/// Edges whose two faces took different views (both some view): the atlas's seams.
pub fn seam_edges(mesh: &Mesh, choice: &[Option<u32>]) -> usize {
    edge_neighbours(mesh)
        .iter()
        .enumerate()
        .map(|(f, nb)| {
            nb.iter()
                .filter(|&&g| {
                    (g as usize) > f
                        && choice[f].is_some()
                        && choice[g as usize].is_some()
                        && choice[f] != choice[g as usize]
                })
                .count()
        })
        .sum()
}
