//! Point-cloud input: one reader per format behind [`PointReader`] (LAS/LAZ, PLY, XYZ text),
//! [`sources`] to find and describe the files a region names, and [`read_cloud`] to read a
//! whole file at once (the `eval`, `reconstruct` and texture commands).

pub mod las;
pub mod ply;
pub mod sources;
pub mod xyz;

pub use sources::{SourceInfo, XyzSpec};

use crate::error::Result;
use tiling::PointRecord;

/// A batch of points as read: world coordinates in the source CRS (structure of arrays, as PROJ
/// wants them) and the other attributes in record form (`pos` unset).
#[derive(Default, Debug)]
pub struct Batch {
    /// x (easting or longitude).
    pub x: Vec<f64>,
    /// y (northing or latitude).
    pub y: Vec<f64>,
    /// z (height).
    pub z: Vec<f64>,
    /// Attributes, one per point.
    pub attrs: Vec<PointRecord>,
    /// Normals from the source, one per point, or empty when the source has none.
    pub normals: Vec<[f32; 3]>,
}

impl Batch {
    /// Empties the batch, keeping its allocations.
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.attrs.clear();
        self.normals.clear();
    }
    /// Number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
    /// Appends one point (without a normal).
    pub fn push(&mut self, p: [f64; 3], a: PointRecord) {
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
        self.attrs.push(a);
    }

    /// Appends one point with its normal (zero if it has none); use for every point of a
    /// batch or for none.
    pub fn push_with_normal(&mut self, p: [f64; 3], a: PointRecord, n: [f32; 3]) {
        self.push(p, a);
        self.normals.push(n);
    }

    /// The normal of point `k` (zero when the source has none).
    #[inline]
    pub fn normal(&self, k: usize) -> [f32; 3] {
        self.normals.get(k).copied().unwrap_or_default()
    }
}

/// Reads a source's points in order, a batch at a time.
pub trait PointReader {
    /// Replaces `out` with up to `max` next points; returns how many (0 at the end).
    fn read(&mut self, max: usize, out: &mut Batch) -> Result<usize>;
}

/// Opens a reader on `src` positioned at point `start` (only LAS/LAZ can start past 0).
pub fn open_reader(src: &SourceInfo, start: u64) -> Result<Box<dyn PointReader>> {
    use crate::config::Format;
    match src.format {
        Format::Las | Format::Laz => Ok(Box::new(las::LasReader::open(&src.path, start)?)),
        Format::Ply => Ok(Box::new(ply::PlyReader::open(&src.path)?)),
        Format::Xyz => Ok(Box::new(xyz::XyzReader::open(
            &src.path,
            src.xyz.clone().unwrap_or_default(),
        )?)),
        Format::Auto => Err(crate::Error::Internal("format not resolved".into())),
    }
}

/// A whole point cloud in memory (for `citytile reconstruct`, one file at a time).
#[derive(Default, Debug)]
pub struct Cloud {
    /// Positions in the file's coordinates.
    pub points: Vec<[f64; 3]>,
    /// Normals from the file, when it has them.
    pub normals: Option<Vec<[f32; 3]>>,
    /// 8-bit colours, when some points have one (`None` entries for those without).
    pub colours: Option<Vec<Option<[u8; 3]>>>,
}

/// Reads every point of one file (LAS/LAZ, PLY or XYZ).
pub fn read_cloud(path: &std::path::Path) -> Result<Cloud> {
    let src = sources::single_file(path)?;
    let mut reader = open_reader(&src, 0)?;
    let mut batch = Batch::default();
    let mut cloud = Cloud::default();
    let mut normals: Vec<[f32; 3]> = Vec::new();
    let mut colours: Vec<Option<[u8; 3]>> = Vec::new();
    let mut coloured = false;
    while reader.read(1 << 16, &mut batch)? > 0 {
        for k in 0..batch.len() {
            cloud.points.push([batch.x[k], batch.y[k], batch.z[k]]);
            let a = &batch.attrs[k];
            let has = a.flags & tiling::chunk::FLAG_HAS_RGB != 0;
            coloured |= has;
            colours.push(has.then(|| a.rgb.map(|c| (c >> 8) as u8)));
        }
        if !batch.normals.is_empty() {
            normals.resize(cloud.points.len() - batch.len(), [0.0; 3]);
            normals.extend_from_slice(&batch.normals);
        }
    }
    if !normals.is_empty() {
        normals.resize(cloud.points.len(), [0.0; 3]);
        cloud.normals = Some(normals);
    }
    cloud.colours = coloured.then_some(colours);
    Ok(cloud)
}
