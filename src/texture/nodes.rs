//! The build's texturing (`[texture]` in region.toml): every LOD node's mesh textured from the
//! region's posed images as its GLB is written.
//!
//! Images are read when a node needs them and only the part the node's mesh projects into is
//! kept (the camera of a crop is the image's with its principal point moved), so a node holds
//! crops, not whole images, and the region's images are never all decoded at once. The depth
//! buffers hold the node's mesh and its neighbours' surface within a skirt of it, so a face
//! hidden by a building across a tile border takes no view that cannot see it. Colour levels
//! are estimated once for the region (from the LOD roots, on images downsized to at most
//! [`LEVELLING_SIDE`] pixels), so neighbouring tiles level alike and no seam opens at tile
//! borders; they are rounded (gain to 1/256, offset to ¼ of a grey level) so a small change of
//! the city elsewhere rarely changes them and the textured nodes' bytes. A LOD parent gets a
//! downsampled atlas: at most √(tile area / its footprint) texels per image pixel, so every
//! node, like its triangle budget, holds about one tile's worth of texels.

use super::atlas::{AtlasOptions, Textured};
use super::camera::Camera;
use super::camera::View;
use super::levelling::{estimate_levels, Level, LevelOptions};
use super::orthophoto::Orthophoto;
use super::pipeline::{
    evenly_spaced, load_image, texture_faces, AtlasFormat, CameraSource, Levels, Method,
};
use super::similarity::Similarity;
use super::views::{candidates, Coverage, SelectOptions};
use crate::config::Region;
use crate::error::{Error, Io, Result};
use crate::mesh::Mesh;
use std::path::{Path, PathBuf};

/// Longest side of the downsized images the region's colour levels are estimated on.
pub const LEVELLING_SIDE: u32 = 1024;

/// Version of how nodes are textured, in every textured GLB's name: a change of the method
/// (2: orthophotos, steep faces take no orthophoto; 3: parents without geometric error keep
/// their leaves' texels) re-textures every node.
const METHOD_VERSION: u32 = 3;

/// Pixels kept around the part of an image a node projects into.
const CROP_PAD: f64 = 8.0;

/// Where a view's pixels come from.
#[derive(Clone, Debug)]
pub enum Source {
    /// A posed photograph, decoded whole when a node needs it.
    Photo(PathBuf),
    /// An orthophoto, read by window.
    Ortho(Orthophoto),
}

impl Source {
    /// The image file.
    pub fn path(&self) -> &Path {
        match self {
            Source::Photo(p) => p,
            Source::Ortho(o) => &o.path,
        }
    }

    /// The pixels `[x0, x1) × [y0, y1)` of the view's image, reduced `step` times (block
    /// means, [`super::orthophoto::Reduction`]), and which hold data (`None`: all).
    fn crop(
        &self,
        v: &View,
        [x0, y0, x1, y1]: [u32; 4],
        step: u32,
    ) -> Result<(image::RgbImage, Coverage)> {
        let (w, h) = (x1 - x0, y1 - y0);
        match self {
            Source::Photo(path) => {
                let img = load_image(path, v)?;
                Ok((
                    super::orthophoto::reduce_crop(&img, [x0, y0, w, h], step),
                    None,
                ))
            }
            Source::Ortho(o) => o.read_window_covered(x0, y0, w, h, step),
        }
    }
}

/// The region's texturing inputs and settings, read once per build.
pub struct NodeTexturer {
    views: Vec<(Source, View)>,
    smooth: f64,
    level: bool,
    max_atlas: u32,
    format: AtlasFormat,
    levels: Option<Vec<Level>>,
    inputs: String,
    cache: Option<PathBuf>,
    /// Bake the coloured points into every node's atlas ([`super::point_raster`]).
    points: bool,
}

/// How nodes are textured (`[texture]`'s settings).
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    /// Weight of choice smoothing (0: off).
    pub smooth: f64,
    /// Level colours between views.
    pub level: bool,
    /// Largest atlas side.
    pub max_atlas: u32,
    /// Atlas encoding.
    pub format: AtlasFormat,
}

/// One node's texture.
pub struct NodeTexture {
    /// Mesh (a vertex per chart corner), UVs and atlas.
    pub textured: Textured,
    /// The atlas, encoded.
    pub image: Vec<u8>,
    /// Its media type.
    pub mime: &'static str,
    /// Faces that took a view.
    pub textured_faces: usize,
}

impl NodeTexturer {
    /// Reads `[texture]`: the settings, the model (placed in the working CRS) and a digest of
    /// every used image's bytes. `None` without a `[texture]` section.
    /// `region_box` is the region's `[x0, y0, x1, y1]`: an orthophoto that misses it is an error.
    pub fn from_region(
        region: &Region,
        region_centre: [f64; 3],
        region_box: [f64; 4],
    ) -> Result<Option<NodeTexturer>> {
        let Some(t) = &region.file.texture else {
            return Ok(None);
        };
        let smooth = *t.smooth.get_ref();
        if !(smooth.is_finite() && smooth >= 0.0) {
            return Err(region.error_at(&t.smooth, "[texture] smooth: give a weight ≥ 0"));
        }
        let max_atlas = *t.max_atlas.get_ref();
        if !(64..=4096).contains(&max_atlas) {
            return Err(region.error_at(
                &t.max_atlas,
                "[texture] max_atlas: give a side from 64 to 4096 texels",
            ));
        }
        let format = match t.format.get_ref() {
            crate::config::ImageFormat::Png => AtlasFormat::Png,
            crate::config::ImageFormat::Jpeg => {
                let q = *t.jpeg_quality.get_ref();
                if !(1..=100).contains(&q) {
                    return Err(region.error_at(
                        &t.jpeg_quality,
                        "[texture] jpeg_quality: give a quality from 1 to 100",
                    ));
                }
                AtlasFormat::Jpeg(q)
            }
        };
        let similarity = match (&t.similarity, &t.control_points) {
            (Some(s), Some(_)) => {
                return Err(
                    region.error_at(s, "[texture]: give similarity or control_points, not both")
                )
            }
            (Some(s), None) => Some(
                Similarity::from_values(s.get_ref())
                    .map_err(|e| region.error_at(s, format!("[texture] similarity: {e}")))?,
            ),
            (None, Some(f)) => {
                let path = region.resolve(f.get_ref());
                let (m, w) = super::similarity::read_control_points(&path)?;
                Some(Similarity::from_control_points(&m, &w).map_err(|e| Error::input(&path, e))?)
            }
            (None, None) => None,
        };
        // (image, view in the working CRS): the posed photographs, then the orthophotos.
        let mut views: Vec<(Source, View)> = Vec::new();
        let source = match (&t.model, &t.cameras) {
            (Some(m), None) => Some(CameraSource::Colmap(region.resolve(m.get_ref()))),
            (None, Some(c)) => Some(CameraSource::File(region.resolve(c.get_ref()))),
            (Some(m), Some(_)) => {
                return Err(region.error_at(m, "[texture]: give model or cameras, not both"))
            }
            (None, None) => None,
        };
        if let Some(source) = source {
            let Some(images) = &t.images else {
                return Err(crate::Error::input(
                    &region.path,
                    "[texture] images: give the folder the cameras' image names are relative to",
                ));
            };
            let images_dir = region.resolve(images.get_ref());
            let posed = source.read()?;
            let mut photos: Vec<(PathBuf, View)> = posed
                .into_iter()
                .map(|(name, v)| {
                    let pose = similarity.map_or(v.pose, |s| s.pose_to_world(&v.pose));
                    (images_dir.join(name), View { pose, ..v })
                })
                .collect();
            if let Some(n) = &t.views {
                if *n.get_ref() == 0 {
                    return Err(region.error_at(n, "[texture] views: give at least one view"));
                }
                photos = evenly_spaced(photos, *n.get_ref(), region_centre);
            }
            views.extend(photos.into_iter().map(|(p, v)| (Source::Photo(p), v)));
        } else if let Some(images) = &t.images {
            return Err(region.error_at(
                images,
                "[texture] needs the cameras of these images: `model` (a COLMAP text model \
                 folder) or `cameras` (a JSON or CSV file)",
            ));
        } else if let Some(n) = &t.views {
            return Err(region.error_at(
                n,
                "[texture] views chooses among posed photographs: give model or cameras",
            ));
        }
        for o in read_orthophotos(region, region_box)? {
            let v = o.view();
            views.push((Source::Ortho(o), v));
        }
        if views.is_empty() && !t.points {
            return Err(crate::Error::input(
                &region.path,
                "[texture] needs the images: `orthophotos` (georeferenced images), or `model` \
                 (a COLMAP text model folder) or `cameras` (a JSON or CSV file) with `images`, \
                 or `points = true` (the points' own colours)",
            ));
        }
        let mut texturer = NodeTexturer::new(
            views,
            Settings {
                smooth,
                level: t.level,
                max_atlas,
                format,
            },
            Some(region.output_dir().join("texture")),
        )?;
        if t.points {
            texturer.points = true;
            texturer.inputs += &format!(" points {}", super::point_raster::VERSION);
        }
        Ok(Some(texturer))
    }

    /// Whether the coloured points are baked into every node's atlas (`[texture] points`).
    pub fn bakes_points(&self) -> bool {
        self.points
    }

    /// An empty raster of a node's footprint `bounds` for its points: a leaf (`scale` 1) at
    /// one texel per stored point on average (`points` stored over `area` m², the tiles'),
    /// a parent at `scale` times fewer texels per metre (as its photographs' texels), so each
    /// node holds about a tile's texels; at most `max_atlas` a side.
    pub fn raster(
        &self,
        bounds: [f64; 4],
        points: u64,
        area: f64,
        scale: f64,
    ) -> Option<super::point_raster::RasterBuilder> {
        let spacing = (area / points.max(1) as f64).sqrt();
        let texel = spacing / scale.clamp(1e-3, 1.0);
        super::point_raster::RasterBuilder::new(bounds, texel, self.max_atlas)
    }

    /// A texturer for `views` (image source and view, in the working CRS) with `settings`.
    /// Every image's content digest goes into the textures' digest; with `cache` (a folder of
    /// the build) digests and the region's levels are kept there, so a rebuild reads only the
    /// images that changed.
    pub fn new(
        views: Vec<(Source, View)>,
        settings: Settings,
        cache: Option<PathBuf>,
    ) -> Result<NodeTexturer> {
        let Settings {
            smooth,
            level,
            max_atlas,
            format,
        } = settings;
        for (source, _) in &views {
            let path = source.path();
            if !path.is_file() {
                return Err(Error::input(
                    path,
                    "the cameras name this image but it is missing; put every image they name \
                     in [texture] images",
                ));
            }
        }
        let paths: Vec<&Path> = views.iter().map(|(s, _)| s.path()).collect();
        let digests = match &cache {
            Some(dir) => {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(Io::Create, dir, e))?;
                crate::file_digests::cached_digests(&paths, &dir.join("image-digests.json"), true)?
            }
            None => crate::file_digests::cached_digests(&paths, std::path::Path::new(""), false)?,
        };
        // What the textures are made from: the method, settings, cameras and every used
        // image's bytes.
        let mut h = blake3::Hasher::new();
        h.update(format!("{METHOD_VERSION} {smooth} {level} {max_atlas} {format:?}").as_bytes());
        for ((_, v), d) in views.iter().zip(&digests) {
            h.update(format!("{:?} {:?} {:?} {d}", v.camera, v.pose.r, v.pose.t).as_bytes());
        }
        Ok(NodeTexturer {
            views,
            smooth,
            level,
            max_atlas,
            format,
            levels: None,
            inputs: h.finalize().to_hex().to_string(),
            cache,
            points: false,
        })
    }

    /// Views used.
    pub fn view_count(&self) -> usize {
        self.views.len()
    }

    /// Estimates the region's colour levels from `tops` (the LOD roots' meshes, world
    /// coordinates) on downsized images, rounded. Off (`level = false`): identity.
    pub fn estimate_levels(&mut self, tops: &Mesh, tops_digest: &str) -> Result<()> {
        if !self.level || tops.faces.is_empty() {
            self.levels = Some(vec![Level::default(); self.views.len()]);
            return Ok(());
        }
        // Kept from an earlier build of the same images, cameras, settings and roots.
        let key = blake3::hash(format!("{} {tops_digest}", self.inputs).as_bytes())
            .to_hex()
            .to_string();
        let cached = self.cache.as_ref().map(|d| d.join("levels.json"));
        if let Some(path) = &cached {
            let old: Option<(String, Vec<Level>)> = std::fs::read(path)
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok());
            if let Some((k, levels)) = old {
                if k == key && levels.len() == self.views.len() {
                    self.levels = Some(levels);
                    return Ok(());
                }
            }
        }
        // Photographs are levelled among themselves; an orthophoto (a mosaic its maker has
        // already balanced) keeps its colours.
        let mut views = Vec::with_capacity(self.views.len());
        let mut images = Vec::with_capacity(self.views.len());
        let mut photo_of = Vec::with_capacity(self.views.len());
        for (source, v) in &self.views {
            let Source::Photo(path) = source else {
                photo_of.push(None);
                continue;
            };
            photo_of.push(Some(views.len()));
            let img = load_image(path, v)?;
            let s = f64::from(LEVELLING_SIDE) / f64::from(img.width().max(img.height()));
            let (w, h) = if s < 1.0 {
                (
                    ((f64::from(img.width()) * s).round() as u32).max(1),
                    ((f64::from(img.height()) * s).round() as u32).max(1),
                )
            } else {
                (img.width(), img.height())
            };
            let small = image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle);
            views.push(View {
                camera: v.camera.resized(w, h),
                pose: v.pose,
            });
            images.push(small);
        }
        let levels = if views.is_empty() {
            Vec::new()
        } else {
            let cands = candidates(tops, &views, &SelectOptions::default());
            estimate_levels(tops, &views, &images, &cands, &LevelOptions::default())
        };
        self.levels = Some(
            photo_of
                .iter()
                .map(|p| match p {
                    None => Level::default(),
                    Some(i) => Level {
                        gain: levels[*i].gain.map(|g| (g * 256.0).round() / 256.0),
                        offset: levels[*i].offset.map(|o| (o * 4.0).round() / 4.0),
                    },
                })
                .collect(),
        );
        if let Some(path) = &cached {
            let bytes = serde_json::to_vec_pretty(&(key, self.levels())).expect("json");
            tiling::atomic::write_atomic(path, &bytes)
                .map_err(|e| Error::io(Io::Write, path, e))?;
        }
        Ok(())
    }

    /// The region's levels (after [`Self::estimate_levels`]).
    pub fn levels(&self) -> &[Level] {
        self.levels.as_deref().unwrap_or(&[])
    }

    /// What every node's texture depends on besides its own mesh and neighbours: settings,
    /// cameras, images and levels (part of each GLB's name).
    pub fn digest(&self) -> String {
        let mut h = blake3::Hasher::new();
        h.update(self.inputs.as_bytes());
        for l in self.levels() {
            h.update(format!("{:?} {:?}", l.gain, l.offset).as_bytes());
        }
        h.finalize().to_hex()[..16].to_string()
    }

    /// Textures one node's `mesh` (world coordinates) with at most `max_scale` atlas texels per
    /// image pixel, with `occluders` (its neighbours' surface near it) in the depth buffers,
    /// and `raster` (its points' colours, [`super::point_raster`]) as one more view. `None`
    /// when no view sees any face.
    pub fn texture(
        &self,
        mesh: &Mesh,
        occluders: &Mesh,
        max_scale: f64,
        raster: Option<super::point_raster::PointRaster>,
    ) -> Result<Option<NodeTexture>> {
        // A parent takes fewer texels per pixel: an orthophoto's window is read reduced by
        // the whole factor that leaves at most one texel per reduced pixel (block means), so
        // it costs the reduced pixels, not the node's footprint at full resolution, however
        // large the node; the atlas takes that factor more texels per reduced pixel.
        // Photographs are decoded whole anyway and sampled at full resolution.
        let ortho_step = (1.0 / max_scale.clamp(1e-3, 1.0)).floor() as u32;
        let mut views = Vec::new();
        let mut images = Vec::new();
        let mut levels = Vec::new();
        let mut gains = Vec::new();
        let mut coverage = Vec::new();
        for (vi, (source, v)) in self.views.iter().enumerate() {
            let Some(rect) = footprint(mesh, v) else {
                continue;
            };
            let step = match source {
                Source::Ortho(_) => ortho_step,
                Source::Photo(_) => 1,
            };
            gains.push(f64::from(step));
            let (crop, covered) = source.crop(v, rect, step)?;
            coverage.push(covered);
            // The crop's camera: the rectangle's (grown to whole blocks) reduced `step` times.
            let [x0, y0, ..] = rect;
            let (w, h) = (crop.width(), crop.height());
            views.push(View {
                camera: v.camera.cropped(x0, y0, w * step, h * step).resized(w, h),
                pose: v.pose,
            });
            images.push(crop);
            levels.push(self.levels().get(vi).copied().unwrap_or_default());
        }
        if let Some(r) = raster {
            views.push(r.view);
            images.push(r.image);
            coverage.push(Some(r.covered));
            levels.push(Level::default());
            gains.push(1.0);
        }
        if views.is_empty() {
            return Ok(None);
        }
        let out = texture_faces(
            mesh,
            occluders,
            &views,
            &images,
            &coverage,
            Levels::Given(&levels),
            &gains,
            &Method {
                smooth: self.smooth,
                atlas: AtlasOptions {
                    max_size: self.max_atlas,
                    max_scale,
                },
            },
        );
        if out.textured_faces == 0 {
            return Ok(None);
        }
        let (image, mime) = self.format.encode(&out.textured.atlas)?;
        Ok(Some(NodeTexture {
            textured: out.textured,
            image,
            mime,
            textured_faces: out.textured_faces,
        }))
    }
}

/// The region's `[texture] orthophotos`, opened and checked: in the region's CRS (or
/// reprojected to it), and overlapping its extent `region_box` (`[x0, y0, x1, y1]`). Empty
/// without the key.
pub fn read_orthophotos(region: &Region, region_box: [f64; 4]) -> Result<Vec<Orthophoto>> {
    let Some(t) = &region.file.texture else {
        return Ok(Vec::new());
    };
    let Some(glob) = &t.orthophotos else {
        return Ok(Vec::new());
    };
    let bands = match &t.orthophoto_bands {
        None => [0, 1, 2],
        Some(b) => match b.get_ref()[..] {
            [r, g, bl] if r >= 1 && g >= 1 && bl >= 1 => [r, g, bl].map(|x| usize::from(x - 1)),
            _ => {
                return Err(region.error_at(
                    b,
                    "[texture] orthophoto_bands: give three band numbers from 1, for red, \
                     green and blue (e.g. [1, 2, 3])",
                ))
            }
        },
    };
    open_georeferenced(region, glob, bands, region_box)
}

/// The region's `[texture] infrared` images, opened as [`read_orthophotos`] with bands near
/// infrared, red, red (`infrared_bands`). Empty without the key.
pub fn read_infrared(region: &Region, region_box: [f64; 4]) -> Result<Vec<Orthophoto>> {
    let Some(t) = &region.file.texture else {
        return Ok(Vec::new());
    };
    let Some(glob) = &t.infrared else {
        return Ok(Vec::new());
    };
    let bands = match &t.infrared_bands {
        None => [0, 1, 1],
        Some(b) => match b.get_ref()[..] {
            [nir, red] if nir >= 1 && red >= 1 => [nir, red, red].map(|x| usize::from(x - 1)),
            _ => {
                return Err(region.error_at(
                    b,
                    "[texture] infrared_bands: give two band numbers from 1, for near \
                     infrared and red (e.g. [1, 2] for IRC)",
                ))
            }
        },
    };
    open_georeferenced(region, glob, bands, region_box)
}

/// The images `glob` matches, opened with `bands`, each in the region's CRS or reprojected
/// to it (`[texture] orthophoto_crs`, else its GeoTIFF key), and overlapping `region_box`.
fn open_georeferenced(
    region: &Region,
    glob: &toml::Spanned<String>,
    bands: [usize; 3],
    region_box: [f64; 4],
) -> Result<Vec<Orthophoto>> {
    let t = region.file.texture.as_ref().expect("[texture]");
    let region_crs = region.file.region.crs.get_ref();
    let given_crs = match &t.orthophoto_crs {
        None => None,
        Some(c) => {
            tiling::crs::Crs::parse(c.get_ref()).map_err(|e| {
                region.error_at(
                    c,
                    format!("[texture] orthophoto_crs: PROJ does not know it ({e})"),
                )
            })?;
            Some(c.get_ref().clone())
        }
    };
    let r = region_box;
    let at = [0.5 * (r[0] + r[2]), 0.5 * (r[1] + r[3])];
    let mut out = Vec::new();
    for path in region.glob_files(glob)? {
        let mut o = Orthophoto::open(&path, bands)?;
        let crs = given_crs.clone().or(o.epsg.map(|c| format!("EPSG:{c}")));
        if let Some(crs) = crs {
            if !same_horizontal_crs(&path, &crs, region_crs, at)? {
                o = o.reproject(&crs, region_crs)?;
            }
        }
        let [x0, y0, x1, y1] = o.bounds();
        if x1 <= r[0] || x0 >= r[2] || y1 <= r[1] || y0 >= r[3] {
            return Err(Error::input(
                &path,
                format!(
                    "the orthophoto covers x {x0:.1}–{x1:.1}, y {y0:.1}–{y1:.1}, which misses \
                     the region (x {:.1}–{:.1}, y {:.1}–{:.1}); check its CRS and the \
                     [texture] orthophotos glob",
                    r[0], r[2], r[1], r[3]
                ),
            ));
        }
        out.push(o);
    }
    Ok(out)
}

/// Whether an orthophoto in `crs` is in the region's CRS `region_crs` horizontally (a
/// compound region CRS such as EPSG:7415 holds EPSG:28992): PROJ maps the region's centre `at`
/// onto itself within a millimetre. A CRS PROJ does not know, or cannot transform to the
/// region's, is an error naming the file.
fn same_horizontal_crs(
    path: &std::path::Path,
    crs: &str,
    region_crs: &str,
    at: [f64; 2],
) -> Result<bool> {
    use tiling::crs::{Crs, CrsTransform};
    let have = Crs::parse(crs).map_err(|e| {
        Error::input(
            path,
            format!("the orthophoto is in {crs}, which PROJ does not know ({e}); give its CRS as [texture] orthophoto_crs"),
        )
    })?;
    let want = Crs::parse(region_crs)
        .map_err(|e| Error::Input(format!("[region] crs `{region_crs}`: {e}")))?;
    let t = CrsTransform::new(&have, &want).map_err(|e| {
        Error::input(
            path,
            format!("PROJ cannot reproject the orthophoto from {crs} to the region's CRS ({region_crs}): {e}"),
        )
    })?;
    let (mut x, mut y, mut z) = ([at[0]], [at[1]], [0.0]);
    Ok(t.transform(&mut x, &mut y, &mut z).is_ok()
        && (x[0] - at[0]).abs() < 1e-3
        && (y[0] - at[1]).abs() < 1e-3)
}

/// The pixel rectangle `[x0, y0, x1, y1)` of `v`'s image that `mesh`'s vertices in front of
/// the camera project into, grown by [`CROP_PAD`] and clipped to the image; `None` if empty.
fn footprint(mesh: &Mesh, v: &View) -> Option<[u32; 4]> {
    if misses(mesh, v) {
        return None;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &mesh.vertices {
        if let Some(q) = v.camera.model.project(v.pose.to_camera(*p)) {
            for a in 0..2 {
                lo[a] = lo[a].min(q[a]);
                hi[a] = hi[a].max(q[a]);
            }
        }
    }
    let Camera { width, height, .. } = v.camera;
    let x0 = (lo[0] - CROP_PAD).floor().max(0.0);
    let y0 = (lo[1] - CROP_PAD).floor().max(0.0);
    let x1 = (hi[0] + CROP_PAD).ceil().min(f64::from(width));
    let y1 = (hi[1] + CROP_PAD).ceil().min(f64::from(height));
    (x1 > x0 && y1 > y0).then_some([x0 as u32, y0 as u32, x1 as u32, y1 as u32])
}

/// Whether `v` surely misses `mesh`, from its bounding box alone (so a survey of hundreds of
/// images costs eight projections per image and node, not one per vertex): every corner in
/// behind the camera, or every corner in front and their projections all beyond one side of
/// the image grown by half its size on every side. A box in front projects inside its corners' convex hull under the
/// pinhole part of the model; the growth covers lens distortion.
fn misses(mesh: &Mesh, v: &View) -> bool {
    let (lo, hi) = mesh.bounds();
    let (w, h) = (f64::from(v.camera.width), f64::from(v.camera.height));
    let mut corners = Vec::with_capacity(8);
    let mut behind = 0;
    for k in 0..8 {
        let p = [0, 1, 2].map(|a| if k >> a & 1 == 0 { lo[a] } else { hi[a] });
        let c = v.pose.to_camera(p);
        if c[2] <= 0.0 {
            behind += 1;
            continue;
        }
        match v.camera.model.project(c) {
            Some(q) if q.iter().all(|c| c.is_finite()) => corners.push(q),
            _ => return false,
        }
    }
    if behind == 8 {
        return true;
    }
    if behind > 0 {
        return false;
    }
    corners.iter().all(|q| q[0] < -0.5 * w)
        || corners.iter().all(|q| q[0] > 1.5 * w)
        || corners.iter().all(|q| q[1] < -0.5 * h)
        || corners.iter().all(|q| q[1] > 1.5 * h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::texture::camera::Model;
    use crate::texture::views::look_at;

    /// Views culled by the bounding box see none of the mesh; a view that sees it is kept; of
    /// 400 random aerial views, most of those that miss the mesh are culled.
    #[test]
    fn culled_views_see_nothing() {
        let mesh = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [0.0, 30.0, 20.0]],
            faces: vec![[0, 1, 2]],
            density: None,
        };
        let camera = Camera {
            model: Model::from_colmap("SIMPLE_RADIAL", &[800.0, 400.0, 300.0, -0.05]).unwrap(),
            width: 800,
            height: 600,
        };
        let mut rng = crate::test_rng::Lcg(9);
        let mut next = || rng.uniform();
        let (mut culled, mut unseen) = (0, 0);
        for _ in 0..400 {
            // An aerial survey over 2 km: 200–400 m up, looking down up to 45° off nadir.
            let eye = [
                -1000.0 + 2000.0 * next(),
                -1000.0 + 2000.0 * next(),
                200.0 + 200.0 * next(),
            ];
            let off = eye[2] * next();
            let az = std::f64::consts::TAU * next();
            let target = [eye[0] + off * az.cos(), eye[1] + off * az.sin(), 0.0];
            let v = View {
                camera: camera.clone(),
                pose: look_at(eye, target, [0.0, 0.0, 1.0]),
            };
            // Whether any point of the triangle lands in the image (dense samples).
            let mut seen = false;
            for a in 0..=40 {
                for b in 0..=(40 - a) {
                    let (a, b) = (f64::from(a) / 40.0, f64::from(b) / 40.0);
                    let p: [f64; 3] = std::array::from_fn(|k| {
                        (1.0 - a - b) * mesh.vertices[0][k]
                            + a * mesh.vertices[1][k]
                            + b * mesh.vertices[2][k]
                    });
                    if let Some(q) = v.camera.model.project(v.pose.to_camera(p)) {
                        seen |= q[0] >= 0.0 && q[0] <= 800.0 && q[1] >= 0.0 && q[1] <= 600.0;
                    }
                }
            }
            if misses(&mesh, &v) {
                assert!(!seen, "a culled view sees the triangle");
                culled += 1;
            }
            unseen += usize::from(!seen);
        }
        eprintln!("{culled} of the {unseen} random views that miss the mesh are culled");
        // Measured 285 of 369: the rest straddle the camera plane or the margin.
        assert!(culled * 10 > unseen * 7, "{culled} of {unseen} culled");
        let sees = View {
            camera,
            pose: look_at([20.0, 10.0, 200.0], [20.0, 10.0, 0.0], [0.0, 1.0, 0.0]),
        };
        assert!(!misses(&mesh, &sees));
        assert!(footprint(&mesh, &sees).is_some());
    }
}
