//! `citytile texture`: one mesh textured from a COLMAP model's posed images into a GLB, the
//! texturing steps in order: views (all, or n evenly spaced around the mesh), candidates with
//! depth test, choice (optionally smoothed), colour levelling, atlas, GLB.

use super::atlas::{bake_levelled, AtlasOptions};
use super::colmap::read_model;
use super::levelling::{estimate_levels, Level, LevelOptions};
use super::similarity::Similarity;
use super::views::{candidates, select_views, smooth_choice, SelectOptions, View};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// What to texture and how.
#[derive(Clone, Debug)]
pub struct TextureJob {
    /// The mesh (PLY, or GLB/tileset as `eval` reads them), in the cameras' frame.
    pub mesh: PathBuf,
    /// Folder with COLMAP's `cameras.txt`, `images.txt`, `points3D.txt`.
    pub model: PathBuf,
    /// Folder the model's image names are relative to.
    pub images: PathBuf,
    /// Output GLB.
    pub out: PathBuf,
    /// Use this many views, evenly spaced in azimuth around the mesh (the paper uses eight);
    /// all when `None`.
    pub views: Option<usize>,
    /// Weight of choice smoothing (0: off).
    pub smooth: f64,
    /// Level colours between views.
    pub level: bool,
    /// Largest atlas side.
    pub max_atlas: u32,
    /// Places the model in the mesh's frame (`None`: it is in it already).
    pub similarity: Option<Similarity>,
}

/// What a texturing did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TextureSummary {
    /// Mesh faces.
    pub faces: usize,
    /// Faces that took a view.
    pub textured_faces: usize,
    /// Views used (image names), in model order.
    pub views: Vec<String>,
    /// Atlas size.
    pub atlas: [u32; 2],
    /// Texels per image pixel.
    pub atlas_scale: f64,
    /// Per view used: gain and offset per channel.
    pub levels: Vec<([f64; 3], [f64; 3])>,
    /// GLB bytes written.
    pub bytes: usize,
    /// Wall time.
    pub seconds: f64,
}

/// Runs the job.
pub fn texture_mesh(job: &TextureJob) -> Result<TextureSummary> {
    let t = std::time::Instant::now();
    let mesh = crate::mesh::read_mesh_file(&job.mesh)?;
    if mesh.faces.is_empty() {
        return Err(Error::input(&job.mesh, "the mesh has no faces to texture"));
    }
    let model = read_model(&job.model)?;
    if model.images.is_empty() {
        return Err(Error::input(
            &job.model.join("images.txt"),
            "the model has no images",
        ));
    }
    let (lo, hi) = mesh.bounds();
    let centre: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
    // (name, view) in model order, then the n evenly spaced by azimuth if asked.
    let mut all: Vec<(String, View)> = model
        .images
        .values()
        .map(|im| {
            (
                im.name.clone(),
                View {
                    camera: model.cameras[&im.camera].clone(),
                    pose: job
                        .similarity
                        .map_or(im.pose, |s| s.pose_to_world(&im.pose)),
                },
            )
        })
        .collect();
    if let Some(n) = job.views {
        if n == 0 {
            return Err(Error::Input("--views 0: give at least one view".into()));
        }
        all = evenly_spaced(all, n, centre);
    }
    let mut images = Vec::with_capacity(all.len());
    for (name, v) in &all {
        images.push(load_image(&job.images.join(name), v)?);
    }
    let views: Vec<View> = all.iter().map(|(_, v)| v.clone()).collect();
    let opts = SelectOptions::default();
    let cands = candidates(&mesh, &views, &opts);
    let mut choice = select_views(&mesh, &views, &opts);
    if job.smooth > 0.0 {
        choice = smooth_choice(&mesh, &cands, &choice, job.smooth, 8);
    }
    let levels = if job.level {
        estimate_levels(&mesh, &views, &images, &cands, &LevelOptions::default())
    } else {
        vec![Level::default(); views.len()]
    };
    let tex = bake_levelled(
        &mesh,
        &views,
        &images,
        &choice,
        &levels,
        &AtlasOptions {
            max_size: job.max_atlas,
        },
    );
    drop(images);
    let mut png = Vec::new();
    tex.atlas
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Internal(format!("encoding the atlas: {e}")))?;
    let span = [lo[2], hi[2]];
    let glb = crate::glb::write_glb_with(
        &tex.mesh,
        centre,
        span,
        None,
        Some(&crate::glb::GlbTexture {
            uv: &tex.uv,
            textured: &tex.textured,
            image: &png,
            mime: "image/png",
        }),
    )
    .ok_or_else(|| Error::Internal("GLB positions do not fit".into()))?;
    tiling::atomic::write_atomic(&job.out, &glb).map_err(|e| Error::io("write", &job.out, e))?;
    Ok(TextureSummary {
        faces: mesh.faces.len(),
        textured_faces: choice.iter().filter(|c| c.is_some()).count(),
        views: all.into_iter().map(|(n, _)| n).collect(),
        atlas: [tex.atlas.width(), tex.atlas.height()],
        atlas_scale: tex.scale,
        levels: levels.iter().map(|l| (l.gain, l.offset)).collect(),
        bytes: glb.len(),
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// `n` views evenly spaced in azimuth around `centre`: for each of n directions (starting at
/// the first view's azimuth), the view nearest to it not yet taken; model order kept.
fn evenly_spaced(all: Vec<(String, View)>, n: usize, centre: [f64; 3]) -> Vec<(String, View)> {
    if n >= all.len() {
        return all;
    }
    let az: Vec<f64> = all
        .iter()
        .map(|(_, v)| {
            let c = v.pose.centre();
            (c[1] - centre[1]).atan2(c[0] - centre[0])
        })
        .collect();
    let gap = |a: f64, b: f64| {
        let d = (a - b).rem_euclid(std::f64::consts::TAU);
        d.min(std::f64::consts::TAU - d)
    };
    let mut taken = vec![false; all.len()];
    for k in 0..n {
        let want = az[0] + k as f64 * std::f64::consts::TAU / n as f64;
        let best = (0..all.len())
            .filter(|&i| !taken[i])
            .min_by(|&i, &j| gap(az[i], want).total_cmp(&gap(az[j], want)))
            .expect("more views than asked");
        taken[best] = true;
    }
    all.into_iter()
        .zip(taken)
        .filter_map(|(v, t)| t.then_some(v))
        .collect()
}

/// Decodes one image (PNG or JPEG, 8 or 16 bits: 16-bit channels are scaled to 8) and checks
/// it has its camera's size.
fn load_image(path: &Path, v: &View) -> Result<image::RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io("read", path, e))?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| {
            Error::input(
                path,
                format!("cannot decode the image ({e}); give PNG or JPEG"),
            )
        })?
        .to_rgb8();
    if (img.width(), img.height()) != (v.camera.width, v.camera.height) {
        return Err(Error::input(
            path,
            format!(
                "the image is {}×{} but its camera in cameras.txt is {}×{}; give the images \
                 the model was made from (undistorted ones with an undistorted model)",
                img.width(),
                img.height(),
                v.camera.width,
                v.camera.height
            ),
        ));
    }
    Ok(img)
}

/// Control points: model positions and the world positions they map to, pair by pair.
pub type ControlPoints = (Vec<[f64; 3]>, Vec<[f64; 3]>);

/// Reads control points: one pair a line, `model_x model_y model_z world_x world_y world_z`
/// (spaces or commas), `#` comments; errors name the file and line.
pub fn read_control_points(path: &Path) -> Result<ControlPoints> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io("read", path, e))?;
    let (mut m, mut w) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(|t| t.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<Vec<f64>>>()
            .filter(|v| v.len() == 6)
            .ok_or_else(|| {
                Error::input_at(
                    path,
                    i + 1,
                    "give six numbers: model x y z, then world x y z",
                )
            })?;
        m.push([v[0], v[1], v[2]]);
        w.push([v[3], v[4], v[5]]);
    }
    Ok((m, w))
}
