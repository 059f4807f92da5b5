//! COLMAP's text model: `cameras.txt`, `images.txt` and `points3D.txt`
//! (<https://colmap.github.io/format.html#text-format>). Every error names the file and line.

use super::camera::{Camera, Model, Pose};
use crate::error::{Error, Io, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One registered image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Image file name, relative to the image folder.
    pub name: String,
    /// Its camera's id.
    pub camera: u32,
    /// World-to-camera pose.
    pub pose: Pose,
    /// Observations: pixel position and the observed 3-D point's id (`None`: not triangulated).
    pub points2d: Vec<([f64; 2], Option<u64>)>,
}

/// One triangulated point.
#[derive(Clone, Debug, PartialEq)]
pub struct Point3 {
    /// Position.
    pub xyz: [f64; 3],
    /// Colour.
    pub rgb: [u8; 3],
    /// Mean reprojection error COLMAP reports (px).
    pub error: f64,
}

/// A whole model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Model3 {
    /// Cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// Images by id.
    pub images: BTreeMap<u32, Image>,
    /// Points by id.
    pub points: BTreeMap<u64, Point3>,
}

/// Reads the three files of a COLMAP text model in `dir`.
pub fn read_model(dir: &Path) -> Result<Model3> {
    let cameras = read_cameras(&dir.join("cameras.txt"))?;
    let images = read_images(&dir.join("images.txt"), &cameras)?;
    let points = read_points(&dir.join("points3D.txt"))?;
    Ok(Model3 {
        cameras,
        images,
        points,
    })
}

/// Data lines of a file: (1-based line number, text), comments and blank lines skipped.
fn lines(path: &Path) -> Result<Vec<(usize, String)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(Io::Read, path, e))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| {
            let t = l.trim();
            !t.starts_with('#')
        })
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .collect())
}

fn at(path: &Path, line: usize, msg: impl std::fmt::Display) -> Error {
    let p: PathBuf = path.to_path_buf();
    Error::input(
        &p,
        format!("line {line}: {msg} (see https://colmap.github.io/format.html)"),
    )
}

fn num<T: std::str::FromStr>(path: &Path, line: usize, field: &str, s: Option<&str>) -> Result<T> {
    let s = s.ok_or_else(|| at(path, line, format!("{field} is missing")))?;
    s.parse()
        .map_err(|_| at(path, line, format!("{field} `{s}` is not a number")))
}

fn read_cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let mut out = BTreeMap::new();
    for (n, l) in lines(path)?.into_iter().filter(|(_, l)| !l.is_empty()) {
        let mut f = l.split_whitespace();
        let id: u32 = num(path, n, "CAMERA_ID", f.next())?;
        let model = f
            .next()
            .ok_or_else(|| at(path, n, "MODEL is missing"))?
            .to_string();
        let width: u32 = num(path, n, "WIDTH", f.next())?;
        let height: u32 = num(path, n, "HEIGHT", f.next())?;
        let params: Vec<f64> = f
            .map(|s| num(path, n, "a parameter", Some(s)))
            .collect::<Result<_>>()?;
        let model = Model::from_colmap(&model, &params).map_err(|e| at(path, n, e))?;
        if out
            .insert(
                id,
                Camera {
                    model,
                    width,
                    height,
                },
            )
            .is_some()
        {
            return Err(at(path, n, format!("camera {id} is listed twice")));
        }
    }
    Ok(out)
}

fn read_images(path: &Path, cameras: &BTreeMap<u32, Camera>) -> Result<BTreeMap<u32, Image>> {
    let mut out = BTreeMap::new();
    // Two lines per image; the second (POINTS2D) may be empty, so blank lines count here.
    let all = lines(path)?;
    let mut it = all.into_iter();
    while let Some((n, l)) = it.next() {
        if l.is_empty() {
            continue;
        }
        let mut f = l.split_whitespace();
        let id: u32 = num(path, n, "IMAGE_ID", f.next())?;
        let q: [f64; 4] = [
            num(path, n, "QW", f.next())?,
            num(path, n, "QX", f.next())?,
            num(path, n, "QY", f.next())?,
            num(path, n, "QZ", f.next())?,
        ];
        let t: [f64; 3] = [
            num(path, n, "TX", f.next())?,
            num(path, n, "TY", f.next())?,
            num(path, n, "TZ", f.next())?,
        ];
        let camera: u32 = num(path, n, "CAMERA_ID", f.next())?;
        let name = f
            .next()
            .ok_or_else(|| at(path, n, "NAME is missing"))?
            .to_string();
        if !cameras.contains_key(&camera) {
            return Err(at(
                path,
                n,
                format!("image {id} uses camera {camera}, which cameras.txt does not list"),
            ));
        }
        if q.iter().map(|c| c * c).sum::<f64>().sqrt() < 1e-9 {
            return Err(at(path, n, "the rotation quaternion is zero"));
        }
        let (n2, pts) = it.next().unwrap_or((n + 1, String::new()));
        let v: Vec<&str> = pts.split_whitespace().collect();
        if !v.len().is_multiple_of(3) {
            return Err(at(path, n2, "POINTS2D must be triples of X, Y, POINT3D_ID"));
        }
        let points2d = v
            .chunks(3)
            .map(|c| {
                let x: f64 = num(path, n2, "X", Some(c[0]))?;
                let y: f64 = num(path, n2, "Y", Some(c[1]))?;
                let id: i64 = num(path, n2, "POINT3D_ID", Some(c[2]))?;
                Ok(([x, y], u64::try_from(id).ok()))
            })
            .collect::<Result<Vec<_>>>()?;
        let image = Image {
            name,
            camera,
            pose: Pose::from_quaternion(q, t),
            points2d,
        };
        if out.insert(id, image).is_some() {
            return Err(at(path, n, format!("image {id} is listed twice")));
        }
    }
    Ok(out)
}

fn read_points(path: &Path) -> Result<BTreeMap<u64, Point3>> {
    let mut out = BTreeMap::new();
    for (n, l) in lines(path)?.into_iter().filter(|(_, l)| !l.is_empty()) {
        let mut f = l.split_whitespace();
        let id: u64 = num(path, n, "POINT3D_ID", f.next())?;
        let xyz = [
            num(path, n, "X", f.next())?,
            num(path, n, "Y", f.next())?,
            num(path, n, "Z", f.next())?,
        ];
        let rgb = [
            num(path, n, "R", f.next())?,
            num(path, n, "G", f.next())?,
            num(path, n, "B", f.next())?,
        ];
        let error = num(path, n, "ERROR", f.next())?;
        out.insert(id, Point3 { xyz, rgb, error });
    }
    Ok(out)
}

impl Model3 {
    /// Pixel distances between each image's observations and its 3-D points projected through
    /// its camera: per image id, every error.
    pub fn reprojection_errors(&self) -> BTreeMap<u32, Vec<f64>> {
        self.images
            .iter()
            .map(|(&id, im)| {
                let cam = &self.cameras[&im.camera];
                let errs = im
                    .points2d
                    .iter()
                    .filter_map(|(xy, p)| {
                        let p = self.points.get(&(*p)?)?;
                        let uv = cam.model.project(im.pose.to_camera(p.xyz))?;
                        Some(((uv[0] - xy[0]).powi(2) + (uv[1] - xy[1]).powi(2)).sqrt())
                    })
                    .collect();
                (id, errs)
            })
            .collect()
    }
}
