//! The texturing steps shared by `citytile texture` and the build's texturing of every LOD
//! node, once the views and their images are loaded: candidates with the depth test, the
//! choice (optionally smoothed), colour levels, the atlas and its encoding.

use super::atlas::{bake_scaled, AtlasOptions, Textured};
use super::camera::View;
use super::levelling::{estimate_levels, Level, LevelOptions};
use super::views::{best_view, candidates_covered, smooth_choice, Coverage, SelectOptions};
use crate::error::{Error, Io, Result};
use crate::mesh::Mesh;
use std::path::{Path, PathBuf};

/// Where the posed cameras come from.
#[derive(Clone, Debug)]
pub enum CameraSource {
    /// A COLMAP text model folder (`cameras.txt`, `images.txt`, `points3D.txt`).
    Colmap(PathBuf),
    /// A JSON or CSV file of projection matrices or omega/phi/kappa orientations
    /// ([`super::orientations`]).
    File(PathBuf),
}

impl CameraSource {
    /// Every posed image: its name (relative to the image folder) and view, in the source's
    /// order (COLMAP's: by image id). Errors when there is none.
    pub fn read(&self) -> Result<Vec<(String, View)>> {
        let (views, path) = match self {
            CameraSource::Colmap(dir) => {
                let model = super::colmap::read_model(dir)?;
                let views = model
                    .images
                    .values()
                    .map(|im| {
                        let camera = model.cameras[&im.camera].clone();
                        let pose = im.pose;
                        (im.name.clone(), View { camera, pose })
                    })
                    .collect();
                (views, dir.join("images.txt"))
            }
            CameraSource::File(f) => (super::orientations::read_orientations(f)?, f.clone()),
        };
        if views.is_empty() {
            return Err(Error::input(
                &path,
                "no images: texturing needs at least one",
            ));
        }
        Ok(views)
    }
}

/// How the faces are textured.
#[derive(Clone, Copy, Debug)]
pub struct Method {
    /// Weight of choice smoothing (0: off).
    pub smooth: f64,
    /// Atlas size and resolution.
    pub atlas: AtlasOptions,
}

impl Default for Method {
    /// The defaults of `[texture]` and `citytile texture`: smoothing weight 2 (neighbouring
    /// faces prefer one view), atlases of at most 4096 texels a side.
    fn default() -> Method {
        Method {
            smooth: 2.0,
            atlas: AtlasOptions::default(),
        }
    }
}

/// Colour levels: estimated from this mesh, given (the build estimates them once for the whole
/// region), or none (identity).
pub enum Levels<'a> {
    /// Estimate from the faces of this mesh that several views see.
    Estimate,
    /// Estimate among the first this many views only (photographs); the rest (orthophotos)
    /// keep identity levels.
    EstimateAmong(usize),
    /// One per view.
    Given(&'a [Level]),
    /// Identity.
    None,
}

/// A textured mesh, the levels used and how many faces took a view.
pub struct Outcome {
    /// Mesh, UVs and atlas.
    pub textured: Textured,
    /// Per view.
    pub levels: Vec<Level>,
    /// Faces that took a view.
    pub textured_faces: usize,
}

/// Textures `mesh` from `views` (`images` one per view, `coverage` the pixels of each that hold
/// data, empty: all), with `occluders` in the depth buffers; `gains` (empty: all 1) scale each
/// view's texels per pixel ([`super::atlas::bake_scaled`]).
#[allow(clippy::too_many_arguments)]
pub fn texture_faces(
    mesh: &Mesh,
    occluders: &Mesh,
    views: &[View],
    images: &[image::RgbImage],
    coverage: &[Coverage],
    levels: Levels,
    gains: &[f64],
    method: &Method,
) -> Outcome {
    let opts = SelectOptions::default();
    let cands = candidates_covered(mesh, occluders, views, coverage, &opts);
    let mut choice: Vec<Option<u32>> = cands.iter().map(|c| best_view(c)).collect();
    if method.smooth > 0.0 {
        choice = smooth_choice(mesh, &cands, &choice, method.smooth, 8);
    }
    let levels = match levels {
        Levels::Estimate => estimate_levels(mesh, views, images, &cands, &LevelOptions::default()),
        Levels::EstimateAmong(n) => {
            let among: Vec<Vec<(u32, f64)>> = cands
                .iter()
                .map(|c| {
                    c.iter()
                        .copied()
                        .filter(|&(v, _)| (v as usize) < n)
                        .collect()
                })
                .collect();
            let mut l = estimate_levels(
                mesh,
                &views[..n],
                &images[..n],
                &among,
                &LevelOptions::default(),
            );
            l.resize(views.len(), Level::default());
            l
        }
        Levels::Given(l) => l.to_vec(),
        Levels::None => vec![Level::default(); views.len()],
    };
    let textured = bake_scaled(mesh, views, images, &choice, &levels, gains, &method.atlas);
    Outcome {
        textured,
        levels,
        textured_faces: choice.iter().filter(|c| c.is_some()).count(),
    }
}

/// How an atlas is stored in the GLB.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum AtlasFormat {
    /// Lossless; large for photographs.
    Png,
    /// Lossy, at this quality (1–100).
    Jpeg(u8),
}

impl AtlasFormat {
    /// The encoded atlas and its media type.
    pub fn encode(self, img: &image::RgbImage) -> Result<(Vec<u8>, &'static str)> {
        let mut out = Vec::new();
        let mime = match self {
            AtlasFormat::Png => {
                img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
                    .map_err(|e| Error::Internal(format!("encoding the atlas: {e}")))?;
                "image/png"
            }
            AtlasFormat::Jpeg(q) => {
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, q)
                    .encode_image(img)
                    .map_err(|e| Error::Internal(format!("encoding the atlas: {e}")))?;
                "image/jpeg"
            }
        };
        Ok((out, mime))
    }
}

/// Decodes one image (PNG, JPEG or TIFF, 8 or 16 bits: 16-bit channels are scaled to 8) and
/// checks it has its camera's size.
pub fn load_image(path: &Path, v: &View) -> Result<image::RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(Io::Read, path, e))?;
    let img = image::load_from_memory(&bytes)
        .map_err(|e| {
            Error::input(
                path,
                format!("cannot decode the image ({e}); give PNG, JPEG or TIFF"),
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

/// `n` views evenly spaced in azimuth around `centre`: for each of n directions (starting at
/// the first view's azimuth), the view nearest to it not yet taken; model order kept.
pub fn evenly_spaced<T>(all: Vec<(T, View)>, n: usize, centre: [f64; 3]) -> Vec<(T, View)> {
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
