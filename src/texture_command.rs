//! `citytile texture`: one mesh textured from posed images (a COLMAP model or a JSON/CSV file of
//! cameras) and/or orthophotos into a GLB, the
//! texturing steps in order: views (all, or n evenly spaced around the mesh), candidates with
//! depth test, choice (optionally smoothed), colour levelling, atlas, GLB.

use crate::error::{Error, Io, Result};
use crate::mesh::Mesh;
use crate::texture::atlas::AtlasOptions;
use crate::texture::camera::View;
use crate::texture::pipeline::{
    evenly_spaced, load_image, texture_faces, AtlasFormat, CameraSource, Levels, Method,
};
use crate::texture::similarity::Similarity;
use std::path::{Path, PathBuf};

/// What to texture and how.
#[derive(Clone, Debug)]
pub struct TextureJob {
    /// The mesh (PLY, or GLB/tileset as `eval` reads them), in the cameras' frame.
    pub mesh: PathBuf,
    /// The posed cameras (in the model's frame), if any.
    pub cameras: Option<CameraSource>,
    /// Folder the model's image names are relative to.
    pub images: PathBuf,
    /// Orthophotos in the mesh's frame, each a camera looking straight down (after the
    /// cameras, never levelled; see [`crate::texture::orthophoto`]).
    pub orthophotos: Vec<PathBuf>,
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
    /// A coloured point cloud in the mesh's frame: faces no view sees take its colours.
    pub cloud: Option<PathBuf>,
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
    let mesh = crate::mesh_file::read_mesh_file(&job.mesh)?;
    if mesh.faces.is_empty() {
        return Err(Error::input(&job.mesh, "the mesh has no faces to texture"));
    }
    let (lo, hi) = mesh.bounds();
    let centre: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
    // (name, view) in the source's order, then the n evenly spaced by azimuth if asked.
    let posed = match &job.cameras {
        Some(c) => c.read()?,
        None => Vec::new(),
    };
    let mut all: Vec<(String, View)> = posed
        .into_iter()
        .map(|(name, v)| {
            let pose = job.similarity.map_or(v.pose, |s| s.pose_to_world(&v.pose));
            (name, View { pose, ..v })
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
    let mut views: Vec<View> = all.iter().map(|(_, v)| v.clone()).collect();
    // The orthophotos: the window under the mesh's box, its camera cropped to it.
    let photos = views.len();
    let mut coverage = vec![None; photos];
    for path in &job.orthophotos {
        let o = crate::texture::orthophoto::Orthophoto::open(path, [0, 1, 2])?;
        let Some([x0, y0, w, h]) = o.pixel_window([lo[0], lo[1], hi[0], hi[1]]) else {
            return Err(Error::input(
                path,
                format!(
                    "the orthophoto misses the mesh (x {:.1}–{:.1}, y {:.1}–{:.1}); give one in \
                     the mesh's frame",
                    lo[0], hi[0], lo[1], hi[1]
                ),
            ));
        };
        let (img, covered) = o.read_window_covered(x0, y0, w, h, 1)?;
        let v = o.view();
        views.push(View {
            camera: v.camera.cropped(x0, y0, w, h),
            pose: v.pose,
        });
        images.push(img);
        coverage.push(covered);
        let name = path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into());
        all.push((name, views[views.len() - 1].clone()));
    }
    if views.is_empty() {
        return Err(Error::Input(
            "give --model or --cameras (with --images), or --orthophoto".into(),
        ));
    }
    let out = texture_faces(
        &mesh,
        &Mesh::default(),
        &views,
        &images,
        &coverage,
        // Orthophotos are not levelled (a mosaic is balanced by its maker): levels are
        // estimated among the photographs alone.
        if job.level && photos > 0 {
            Levels::EstimateAmong(photos)
        } else {
            Levels::None
        },
        &[],
        &Method {
            smooth: job.smooth,
            atlas: AtlasOptions {
                max_size: job.max_atlas,
                ..AtlasOptions::default()
            },
        },
    );
    drop(images);
    let tex = &out.textured;
    let (png, mime) = AtlasFormat::Png.encode(&tex.atlas)?;
    let colours = match &job.cloud {
        Some(path) => Some(untextured_colours(path, tex)?),
        None => None,
    };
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
            mime,
            colours: colours.as_deref(),
        }),
    )
    .ok_or_else(|| Error::Internal("GLB positions do not fit".into()))?;
    tiling::atomic::write_atomic(&job.out, &glb).map_err(|e| Error::io(Io::Write, &job.out, e))?;
    Ok(TextureSummary {
        faces: mesh.faces.len(),
        textured_faces: out.textured_faces,
        views: all.into_iter().map(|(n, _)| n).collect(),
        atlas: [tex.atlas.width(), tex.atlas.height()],
        atlas_scale: tex.scale,
        levels: out.levels.iter().map(|l| (l.gain, l.offset)).collect(),
        bytes: glb.len(),
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// Colours for the untextured vertices of `tex` from the coloured points of the cloud at `path`.
fn untextured_colours(
    path: &Path,
    tex: &crate::texture::atlas::Textured,
) -> Result<Vec<Option<[u8; 3]>>> {
    let cloud = crate::cloud::read_cloud(path)?;
    let Some(colours) = cloud.colours else {
        return Err(Error::input(
            path,
            "the cloud has no point colours; give one with RGB, or leave out --cloud",
        ));
    };
    let (points, rgb): (Vec<[f64; 3]>, Vec<[u8; 3]>) = cloud
        .points
        .iter()
        .zip(&colours)
        .filter_map(|(p, c)| c.map(|c| (*p, c)))
        .filter(|(p, _)| p.iter().all(|v| v.is_finite()))
        .unzip();
    let which: Vec<usize> = (0..tex.mesh.vertices.len())
        .filter(|&i| !tex.textured[i])
        .collect();
    let mut out = vec![None; tex.mesh.vertices.len()];
    crate::vertex_colours::nearest_colours(
        &points,
        &rgb,
        &tex.mesh.vertices,
        &which,
        None,
        &mut out,
    );
    Ok(out)
}

impl TextureSummary {
    /// The summary as `citytile texture` prints it, `out` the GLB written.
    pub fn render_text(&self, out: &Path) -> String {
        let r = self;
        format!(
            "{} of {} faces textured from {} views, atlas {}×{} (scale {:.2}), {} bytes \
             in {:.2} s → {}\n",
            r.textured_faces,
            r.faces,
            r.views.len(),
            r.atlas[0],
            r.atlas[1],
            r.atlas_scale,
            r.bytes,
            r.seconds,
            out.display()
        )
    }
}
