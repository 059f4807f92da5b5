//! `region.toml`: what a region is, where its points come from, how it is tiled and where the
//! build goes. Every key is defined once here with its documentation; the README's reference
//! table mirrors these doc comments. Unknown keys are errors that name the file, line and column
//! and suggest the nearest valid key.

mod load;
mod polygon;

pub use load::{load, load_str};
pub use polygon::RegionShape;

use serde::Deserialize;
use std::path::PathBuf;
use toml::Spanned;

/// The whole region file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionFile {
    /// `[region]`: name, working CRS and extent.
    pub region: RegionSection,
    /// `[[sources]]`: the point clouds to read (at least one).
    #[serde(default)]
    pub sources: Vec<SourceSection>,
    /// `[tiling]`: tile grid and skirt.
    #[serde(default)]
    pub tiling: TilingSection,
    /// `[output]`: where the build goes.
    #[serde(default)]
    pub output: OutputSection,
    /// `[mesh]`: how each tile is meshed.
    #[serde(default)]
    pub mesh: MeshSection,
    /// `[lod]`: the level-of-detail pyramid over the tiles.
    #[serde(default)]
    pub lod: LodSection,
    /// `[texture]`: texture every node from posed aerial images. Absent: vertex colours.
    pub texture: Option<TextureSection>,
    /// `[classes]`: what each ASPRS class becomes (surface, vegetation, noise).
    #[serde(default)]
    pub classes: ClassesSection,
}

/// `[classes]`: the class policy. Points of *surface* classes are meshed into the city surface;
/// *vegetation* points are kept in the store but withheld from the surface (Poisson turns crowns
/// into closed balloons); *noise* points are dropped at ingest and counted. Every other code
/// (0 never classified, 1 unclassified, national codes such as IGN LiDAR HD's 64–67) follows
/// `other`. Codes are ASPRS LAS 1.4 R15 table 17; a code may be in one list only.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct ClassesSection {
    /// Hard surfaces. Default `[2, 6, 9, 10, 11, 17, 19, 20, 26]`: ground, building, water,
    /// rail, road surface, bridge deck, overhead structure, ignored ground, and AHN's 26 (civil
    /// structures: quays, bridges, dams). Wires and towers (13–16) follow `other`.
    #[serde(default = "default_surface_classes")]
    pub surface: Spanned<Vec<Spanned<i64>>>,
    /// Vegetation (low, medium, high). Default `[3, 4, 5]`.
    #[serde(default = "default_vegetation_classes")]
    pub vegetation: Spanned<Vec<Spanned<i64>>>,
    /// Dropped at ingest and counted. Default `[7, 18, 65]`: low and high noise, and IGN LiDAR
    /// HD's 65 (artefacts).
    #[serde(default = "default_noise_classes")]
    pub noise: Spanned<Vec<Spanned<i64>>>,
    /// Every code not listed: `"planar"` (default: on the surface where the point is a single
    /// or last return whose neighbourhood is a plane within `[mesh] plane_tolerance`, else
    /// withheld as clutter — trees, poles, cars' edges; a source with no surface or vegetation
    /// class at all, such as an MVS cloud, keeps all its points), `"surface"` (all on the
    /// surface) or `"drop"` (all withheld).
    #[serde(default = "default_other_classes")]
    pub other: Spanned<String>,
    /// With `[texture] infrared`: a point of a code in no list whose NDVI is at least this is
    /// vegetation under the `"planar"` rule (the vegetation layer's, never the surface's).
    /// Default 0.1.
    #[serde(default = "default_vegetation_ndvi")]
    pub vegetation_ndvi: Spanned<f64>,
}

impl Default for ClassesSection {
    fn default() -> Self {
        ClassesSection {
            surface: default_surface_classes(),
            vegetation: default_vegetation_classes(),
            noise: default_noise_classes(),
            other: default_other_classes(),
            vegetation_ndvi: default_vegetation_ndvi(),
        }
    }
}

fn class_list(codes: &[i64]) -> Spanned<Vec<Spanned<i64>>> {
    Spanned::new(0..0, codes.iter().map(|&c| Spanned::new(0..0, c)).collect())
}
fn default_surface_classes() -> Spanned<Vec<Spanned<i64>>> {
    class_list(&[2, 6, 9, 10, 11, 17, 19, 20, 26])
}
fn default_vegetation_classes() -> Spanned<Vec<Spanned<i64>>> {
    class_list(&[3, 4, 5])
}
fn default_noise_classes() -> Spanned<Vec<Spanned<i64>>> {
    class_list(&[7, 18, 65])
}
fn default_other_classes() -> Spanned<String> {
    Spanned::new(0..0, "planar".to_string())
}

fn default_vegetation_ndvi() -> Spanned<f64> {
    Spanned::new(0..0, 0.1)
}

/// `[texture]`: photo texture for every tile and LOD node from posed images (a COLMAP text
/// model of them) in the working CRS, or placed in it by `similarity` or `control_points`,
/// and/or from georeferenced orthophotos.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct TextureSection {
    /// Folder with COLMAP's `cameras.txt` and `images.txt`, relative to the region file.
    pub model: Option<Spanned<String>>,
    /// Instead of `model`: a JSON or CSV file of cameras in the working CRS, each a 3×4
    /// projection matrix or intrinsics with a position and omega, phi, kappa.
    pub cameras: Option<Spanned<String>>,
    /// Folder the model's image names are relative to (JPEG, PNG or TIFF, 8 or 16 bits).
    /// Required with `model` or `cameras`.
    pub images: Option<Spanned<String>>,
    /// Orthophotos (a glob relative to the region file): GeoTIFFs, or TIFF, JPEG or PNG images
    /// with a world file (`.tfw`, `.jgw`, `.pgw`, `.wld`). Each is a
    /// camera looking straight down; with `model` or `cameras` too, each face takes whichever
    /// image sees it with the most pixels.
    pub orthophotos: Option<Spanned<String>>,
    /// The orthophotos' CRS (`EPSG:xxxx`, WKT or PROJ string), over what their GeoTIFF keys
    /// say; default: the keys' CRS, else the region's. One in another CRS than the region's is
    /// reprojected as it is read.
    pub orthophoto_crs: Option<Spanned<String>>,
    /// The orthophotos' bands (1-based) that give red, green and blue. Default `[1, 2, 3]`
    /// (a grey image: its one band for all three).
    pub orthophoto_bands: Option<Spanned<Vec<u16>>>,
    /// Infrared orthophotos (a glob, georeferenced as `orthophotos`; IGN's IRC, or a CIR/NRG
    /// image): ingest gives every point the NDVI of the pixel under it, which the class rule
    /// uses (`[classes] vegetation_ndvi`). Not a texture source.
    pub infrared: Option<Spanned<String>>,
    /// The infrared images' bands (1-based) that give near infrared and red. Default `[1, 2]`
    /// (IRC: infrared, red, green).
    pub infrared_bands: Option<Spanned<Vec<u16>>>,
    /// Bake the coloured points into every node's atlas (a raster straight down of the
    /// highest coloured surface point per texel), so simplified leaves keep the points'
    /// detail. Default false.
    #[serde(default)]
    pub points: bool,
    /// Colour the points that have no colour (none, or all-zero RGB) from the orthophotos as
    /// they are ingested, so faces no image textures (walls) take the colour there. Default
    /// false.
    #[serde(default)]
    pub colour_points: bool,
    /// Use this many views, evenly spaced in azimuth around the region (the paper uses
    /// eight). Default: all.
    pub views: Option<Spanned<usize>>,
    /// Weight of smoothing the per-face view choice so neighbours share a view (fewer seams;
    /// 0: off). Default 2.
    #[serde(default = "default_smooth")]
    pub smooth: Spanned<f64>,
    /// Level colours between views (a gain and offset per view and channel, estimated once
    /// for the region). Default true.
    #[serde(default = "default_true")]
    pub level: bool,
    /// Largest atlas side (texels), 64–4096. Default 4096.
    #[serde(default = "default_max_atlas")]
    pub max_atlas: Spanned<u32>,
    /// Atlas encoding: `"jpeg"` (or `"jpg"`) or `"png"`. Default `"jpeg"`.
    #[serde(default = "default_atlas_format", deserialize_with = "choice")]
    pub format: Spanned<ImageFormat>,
    /// JPEG quality, 1–100. Default 90.
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: Spanned<u8>,
    /// The model's frame to the working CRS: `[scale, qw, qx, qy, qz, tx, ty, tz]`
    /// (world = scale · R(q) · model + t). Default: the model is in the working CRS.
    pub similarity: Option<Spanned<Vec<f64>>>,
    /// File of control points, one per line: `model_x model_y model_z world_x world_y
    /// world_z` (at least three, not collinear); the similarity is estimated from them.
    pub control_points: Option<Spanned<String>>,
}

fn default_smooth() -> Spanned<f64> {
    Spanned::new(0..0, crate::texture::pipeline::Method::default().smooth)
}
fn default_true() -> bool {
    true
}
fn default_max_atlas() -> Spanned<u32> {
    Spanned::new(
        0..0,
        crate::texture::atlas::AtlasOptions::default().max_size,
    )
}
fn default_atlas_format() -> Spanned<ImageFormat> {
    Spanned::new(0..0, ImageFormat::Jpeg)
}

/// How a texture atlas is encoded (`[texture] format`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    /// Lossy, at `[texture] jpeg_quality`.
    Jpeg,
    /// Lossless.
    Png,
}

impl Choice for ImageFormat {
    const KEY: &'static str = "[texture] format";
    const NAMES: &'static [(&'static str, Self)] = &[("jpeg", Self::Jpeg), ("png", Self::Png)];
    const ALIASES: &'static [(&'static str, Self)] = &[("jpg", Self::Jpeg)];
}
fn default_jpeg_quality() -> Spanned<u8> {
    Spanned::new(0..0, 90)
}

/// `[lod]`: the quadtree of simplified meshes above the full-resolution tiles.
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct LodSection {
    /// Triangle budget of a node above the tiles (its four children merged and simplified to
    /// this many). Default 131072.
    #[serde(default = "default_lod_triangles")]
    pub triangles: Spanned<usize>,
    /// Levels above the tiles. Default: until one node covers the region.
    pub levels: Option<Spanned<u32>>,
    /// How a node's geometric error is measured against its children's surface:
    /// `"max"` (the largest distance, 3D Tiles' meaning) or `"p99"`. Default `"max"`.
    #[serde(default = "default_lod_metric", deserialize_with = "choice")]
    pub error_metric: Spanned<ErrorMetric>,
    /// How a full-resolution tile enters its parent: `"extract"` (the tile's solution
    /// extracted a few levels coarser with the seam mechanism: each level is crack-free on its
    /// own, and skirts close the openings where a leaf meets a coarser node) or `"simplify"`
    /// (the published leaf simplified further with its border locked: any mix of levels
    /// meets exactly, no skirts, and proxies closer to their tiles). Default `"simplify"`.
    #[serde(default = "default_lod_method", deserialize_with = "choice")]
    pub method: Spanned<ProxyMethod>,
}

impl Default for LodSection {
    fn default() -> Self {
        LodSection {
            triangles: default_lod_triangles(),
            levels: None,
            error_metric: default_lod_metric(),
            method: default_lod_method(),
        }
    }
}

fn default_simplify_error() -> Spanned<f64> {
    Spanned::new(0..0, DEFAULT_SIMPLIFY_ERROR)
}

fn simplify_error_metres<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Spanned<f64>, D::Error> {
    metres(d, "[mesh] simplify_error")
}

fn max_gap_metres<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<Spanned<f64>>, D::Error> {
    metres(d, "[mesh] max_gap").map(Some)
}

fn vegetation_error_metres<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Spanned<f64>, D::Error> {
    metres(d, "[mesh] vegetation_error")
}

/// A distance in metres (an integer or a float), or an error that names `key`; the range is
/// checked where the value is used.
fn metres<'de, D: serde::Deserializer<'de>>(d: D, key: &str) -> Result<Spanned<f64>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Number {
        Float(f64),
        Int(i64),
        Other(toml::Value),
    }
    let v = Spanned::<Number>::deserialize(d)?;
    let span = v.span();
    match v.into_inner() {
        Number::Float(x) => Ok(Spanned::new(span, x)),
        Number::Int(i) => Ok(Spanned::new(span, i as f64)),
        Number::Other(other) => Err(serde::de::Error::custom(format!(
            "{key} must be a distance in metres, not {}",
            other.type_str()
        ))),
    }
}

fn default_min_piece_area() -> Spanned<f64> {
    Spanned::new(0..0, 25.0)
}

fn default_vegetation_error() -> Spanned<f64> {
    Spanned::new(0..0, DEFAULT_VEGETATION_ERROR)
}

/// `[mesh] vegetation_error`'s default (m).
pub const DEFAULT_VEGETATION_ERROR: f64 = 0.4;

/// `[mesh] simplify_error`'s default (m), also `citytile reconstruct --simplify-error`'s
/// suggestion.
pub const DEFAULT_SIMPLIFY_ERROR: f64 = 0.035;

fn default_lod_method() -> Spanned<ProxyMethod> {
    Spanned::new(0..0, ProxyMethod::Simplify)
}

fn default_lod_triangles() -> Spanned<usize> {
    Spanned::new(0..0, 131_072)
}

fn default_lod_metric() -> Spanned<ErrorMetric> {
    Spanned::new(0..0, ErrorMetric::Max)
}

/// A key whose value is one of a few names (`[lod] method = "extract"`): read into its enum
/// when region.toml is parsed, so an unknown name is an error at its line and column.
pub trait Choice: Sized + Copy + 'static {
    /// The key, as `[section] key`.
    const KEY: &'static str;
    /// Each name and its value, the default first.
    const NAMES: &'static [(&'static str, Self)];
    /// Other names accepted (not listed in the error).
    const ALIASES: &'static [(&'static str, Self)] = &[];
}

/// Deserializes a [`Choice`] with its span; an unknown name is an error that names the key
/// and lists the names.
fn choice<'de, D: serde::Deserializer<'de>, T: Choice>(d: D) -> Result<Spanned<T>, D::Error> {
    let v = Spanned::<String>::deserialize(d)?;
    let span = v.span();
    if let Some(&(_, x)) = T::NAMES
        .iter()
        .chain(T::ALIASES)
        .find(|(n, _)| n == v.get_ref())
    {
        return Ok(Spanned::new(span, x));
    }
    let names: Vec<String> = T::NAMES.iter().map(|(n, _)| format!("\"{n}\"")).collect();
    let list = match names.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => names.join(""),
    };
    Err(serde::de::Error::custom(format!(
        "{} `{}` is not known; use {list}",
        T::KEY,
        v.get_ref()
    )))
}

pub use crate::mesh::deviation::ErrorMetric;
pub use crate::reconstruct::AlgorithmName;

impl Choice for AlgorithmName {
    const KEY: &'static str = "[mesh] algorithm";
    const NAMES: &'static [(&'static str, Self)] = &AlgorithmName::CHOICES;
}

impl Choice for ErrorMetric {
    const KEY: &'static str = "[lod] error_metric";
    const NAMES: &'static [(&'static str, Self)] = &[("max", Self::Max), ("p99", Self::P99)];
}

/// How a full-resolution tile enters its parent (`[lod] method`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProxyMethod {
    /// The leaf simplified alone with its tile border locked (above [`crate::stages::lod::PROXY_ABOVE`] times the
    /// budget): every node keeps the full-resolution border, so any cut through the levels
    /// is crack-free.
    Simplify,
    /// The tile's solution extracted `2^k` times coarser in the mesh stage, with the seam
    /// mechanism on that grid ([`crate::stages::mesh`]): every level is crack-free on its own, but a
    /// leaf beside a coarser node meets it with a gap up to their errors.
    Extract,
}

impl Choice for ProxyMethod {
    const KEY: &'static str = "[lod] method";
    const NAMES: &'static [(&'static str, Self)] =
        &[("simplify", Self::Simplify), ("extract", Self::Extract)];
}

/// `[mesh]`: surface reconstruction of each tile (its skirt included).
#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct MeshSection {
    /// `"screened-poisson"` or `"poisson"` (unscreened: point weight 0). Default
    /// `screened-poisson`.
    #[serde(default = "default_algorithm", deserialize_with = "choice")]
    pub algorithm: Spanned<AlgorithmName>,
    /// Finest cell size, metres; must divide `tile_size`. Default: chosen from the point
    /// density so a cell holds about `samples_per_node` points, rounded to a power of two of
    /// metres (0.25, 0.5, 1, …) when that divides the tile size, else to `tile_size / 2^n`.
    pub cell_size: Option<Spanned<f64>>,
    /// Instead of `cell_size`: a tile core `2^depth` cells wide.
    pub depth: Option<Spanned<u32>>,
    /// Points a cell needs before its samples refine the next level. Default 1.5.
    #[serde(default = "default_spn")]
    pub samples_per_node: Spanned<f32>,
    /// Screening weight α; 0 gives unscreened Poisson. Default 2.
    #[serde(default = "default_point_weight")]
    pub point_weight: Spanned<f64>,
    /// B-spline degree of the basis. Only 1 in this release. Default 1.
    #[serde(default = "default_degree")]
    pub degree: Spanned<u32>,
    /// Gauss–Seidel sweeps per level. Default 8.
    #[serde(default = "default_iters")]
    pub iters: Spanned<u32>,
    /// Drop faces with a vertex whose sampling density is below this many points/m² (0 = keep
    /// all). Default 0.
    #[serde(default = "default_zero")]
    pub trim: Spanned<f32>,
    /// After trimming, drop pieces with fewer faces than this. Default 0.
    #[serde(default)]
    pub min_island: usize,
    /// Neighbours for normals and point areas. Default 16.
    #[serde(default = "default_neighbours")]
    pub neighbours: Spanned<usize>,
    /// How far (m) a neighbour may lie off a point's plane and still be on its surface; a
    /// neighbourhood with points further off spans a crease (a wall's foot, an eave) and its
    /// points' planes are searched for. About 2.5 σ of the range noise. Default 0.25.
    #[serde(default = "default_plane_tolerance")]
    pub plane_tolerance: Spanned<f32>,
    /// Drop statistical outliers further than this many standard deviations. Default: keep all.
    pub outliers: Option<Spanned<f32>>,
    /// Write the per-vertex `density` property into each tile's PLY. Default false.
    #[serde(default)]
    pub density: bool,
    /// Published leaves are the stitched tiles simplified to this error (m): flat streets and
    /// roofs collapse to few triangles, walls, eaves and kerbs keep theirs, tile borders stay
    /// bit for bit. The stitched full-resolution meshes stay in `meshes/`. Default 0.035.
    #[serde(
        default = "default_simplify_error",
        deserialize_with = "simplify_error_metres"
    )]
    pub simplify_error: Spanned<f64>,
    /// The bound (m) instead of `simplify_error` where the nearest stored point is vegetation
    /// (ASPRS classes 3, 4, 5): crowns are rough blobs at any resolution, and they held over
    /// half of the simplified example's triangles at one bound. Default 0.4.
    #[serde(
        default = "default_vegetation_error",
        deserialize_with = "vegetation_error_metres"
    )]
    pub vegetation_error: Spanned<f64>,
    /// Pieces of the published surface apart from the largest are kept only with at least
    /// this area (m²) and half of it within two cells of a surface point; smaller or
    /// unsupported ones (clutter, bubbles, sheets over no data) are removed, judged whole
    /// across tile borders. Default 25.
    #[serde(default = "default_min_piece_area")]
    pub min_piece_area: Spanned<f64>,
    /// The widest gap in the data (m) the published surface spans: a face with no stored
    /// point within half of it horizontally is removed, so the surface ends beyond the
    /// data's footprint (a partly covered tile, water without returns, a wide occlusion)
    /// instead of extrapolating; `inf` keeps it everywhere. At most twice the `[tiling]
    /// skirt` takes effect. Default 8 finest cells (see [`crate::coverage`]).
    #[serde(default, deserialize_with = "max_gap_metres")]
    pub max_gap: Option<Spanned<f64>>,
    /// Tiles meshed at once (each also uses every worker thread). Default 2: one tile's
    /// solve leaves a core of two idle part of the time (normals and extraction in parallel,
    /// the rest not), and two at once fill it; the output does not depend on it.
    #[serde(default = "default_parallel_tiles")]
    pub parallel_tiles: Spanned<usize>,
    /// Worker threads for meshing. Default: `--threads`, else all cores.
    pub threads: Option<Spanned<usize>>,
}

impl Default for MeshSection {
    fn default() -> Self {
        MeshSection {
            algorithm: default_algorithm(),
            cell_size: None,
            depth: None,
            samples_per_node: default_spn(),
            point_weight: default_point_weight(),
            degree: default_degree(),
            iters: default_iters(),
            trim: default_zero(),
            min_island: 0,
            neighbours: default_neighbours(),
            plane_tolerance: default_plane_tolerance(),
            outliers: None,
            density: false,
            simplify_error: default_simplify_error(),
            vegetation_error: default_vegetation_error(),
            min_piece_area: default_min_piece_area(),
            max_gap: None,
            parallel_tiles: default_parallel_tiles(),
            threads: None,
        }
    }
}

fn default_algorithm() -> Spanned<AlgorithmName> {
    Spanned::new(0..0, AlgorithmName::CHOICES[0].1)
}
fn default_spn() -> Spanned<f32> {
    Spanned::new(0..0, crate::poisson::Params::default().samples_per_node)
}
fn default_point_weight() -> Spanned<f64> {
    Spanned::new(0..0, crate::poisson::Params::default().point_weight)
}
fn default_degree() -> Spanned<u32> {
    Spanned::new(0..0, 1)
}
fn default_iters() -> Spanned<u32> {
    Spanned::new(0..0, crate::poisson::Params::default().iters)
}
fn default_zero() -> Spanned<f32> {
    Spanned::new(0..0, 0.0)
}
fn default_neighbours() -> Spanned<usize> {
    Spanned::new(0..0, crate::normals::DEFAULT_NEIGHBOURS)
}
fn default_plane_tolerance() -> Spanned<f32> {
    Spanned::new(0..0, crate::normals::DEFAULT_TOLERANCE)
}
fn default_parallel_tiles() -> Spanned<usize> {
    Spanned::new(0..0, 2)
}

/// `[region]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionSection {
    /// Name of the region, used in outputs. Required.
    pub name: String,
    /// Working CRS: any projected CRS PROJ knows, as `EPSG:xxxx`, WKT or a PROJ string.
    /// Coordinates are processed in its unit, which must be metres. Required.
    pub crs: Spanned<String>,
    /// Region extent as `[xmin, ymin, xmax, ymax]` in the working CRS.
    pub bbox: Option<Spanned<[f64; 4]>>,
    /// Region extent as a polygon file (GeoJSON `.geojson`/`.json`, or WKT `.wkt`), relative to
    /// the region file. Mutually exclusive with `bbox`. Without either, the region is the extent
    /// of all sources.
    pub polygon: Option<Spanned<String>>,
    /// CRS of the polygon file's coordinates. Default: EPSG:4326 (longitude, latitude) for
    /// GeoJSON, as RFC 7946 requires, and the working CRS for WKT.
    pub polygon_crs: Option<Spanned<String>>,
    /// Free-text note of the vertical datum of the heights (e.g. `NAP`, `IGN69`), carried into
    /// the outputs' metadata. Heights are kept as the sources give them.
    pub vertical_datum: Option<String>,
}

/// `[[sources]]`: one entry per file or glob.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSection {
    /// File path or glob (`*`, `?`, `[...]`, `**`), relative to the region file. Required.
    pub path: Spanned<String>,
    /// `auto` (default: from the file's magic bytes), `las`, `laz`, `ply` or `xyz`.
    #[serde(default)]
    pub format: Format,
    /// CRS of the file's coordinates. Overrides the file's own (LAS WKT or GeoTIFF keys);
    /// required for files that carry none (PLY, XYZ, LAS without CRS records).
    pub crs: Option<Spanned<String>>,
    /// Keep only points of these ASPRS classes (default: all).
    pub classes: Option<Vec<u8>>,
    /// Drop points of these ASPRS classes (default: none), applied after `classes`.
    #[serde(default)]
    pub exclude_classes: Vec<u8>,
    /// What the source is, for later evaluation (e.g. `lidar`, `mvs`). Default `lidar`.
    #[serde(default = "default_role")]
    pub role: String,
    /// XYZ only: column names in order, from `x`, `y`, `z`, `intensity`, `class`, `r`, `g`,
    /// `b`, `nx`, `ny`, `nz`, `skip`. Default `["x", "y", "z"]` (further columns ignored).
    pub columns: Option<Vec<Spanned<String>>>,
    /// XYZ only: field separator, one character, or `auto` (default: commas, semicolons, tabs
    /// or spaces).
    pub delimiter: Option<Spanned<String>>,
    /// XYZ only: lines to skip at the top (a header row). Default 0.
    #[serde(default)]
    pub skip_lines: u64,
}

fn default_role() -> String {
    "lidar".to_string()
}

/// A source's file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Decide from the file's first bytes.
    #[default]
    Auto,
    /// ASPRS LAS 1.0–1.4.
    Las,
    /// LASzip-compressed LAS.
    Laz,
    /// Stanford PLY, ASCII or binary.
    Ply,
    /// Delimited text, one point per line.
    Xyz,
}

impl Format {
    /// The lower-case name.
    pub fn name(&self) -> &'static str {
        match self {
            Format::Auto => "auto",
            Format::Las => "las",
            Format::Laz => "laz",
            Format::Ply => "ply",
            Format::Xyz => "xyz",
        }
    }
}

/// `[tiling]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TilingSection {
    /// Edge of a square tile core, metres. Default 250.
    #[serde(default = "default_tile_size")]
    pub tile_size: Spanned<f64>,
    /// Overlap on every side of a tile, metres (0 ≤ skirt ≤ tile_size). Default 8.
    #[serde(default = "default_skirt")]
    pub skirt: Spanned<f64>,
    /// Grid origin `[x, y]` in the working CRS. Default `[0, 0]`: tiles aligned to multiples
    /// of the tile size, so re-runs and neighbouring regions get the same tile keys.
    #[serde(default)]
    pub origin: Option<Spanned<[f64; 2]>>,
    /// Refuse regions needing more tiles than this. Default 1,000,000.
    #[serde(default = "default_max_tiles")]
    pub max_tiles: u64,
}

impl Default for TilingSection {
    fn default() -> Self {
        TilingSection {
            tile_size: default_tile_size(),
            skirt: default_skirt(),
            origin: None,
            max_tiles: default_max_tiles(),
        }
    }
}

fn default_tile_size() -> Spanned<f64> {
    Spanned::new(0..0, 250.0)
}
fn default_skirt() -> Spanned<f64> {
    Spanned::new(0..0, 8.0)
}
fn default_max_tiles() -> u64 {
    1_000_000
}

/// `[output]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    /// Build folder, relative to the region file. Default `build`.
    #[serde(default = "default_dir")]
    pub dir: PathBuf,
    /// Write GLB content with `KHR_mesh_quantization` (16-bit positions on a power-of-two
    /// grid shared by every node of a level, 8-bit normals): about a quarter smaller (the
    /// indices stay 32-bit). Seams stay exact between nodes of one level. Cesium for Unity,
    /// CesiumJS and glTFast read it. Default true (`false` writes f32 positions and normals).
    #[serde(default = "default_quantize")]
    pub quantize: bool,
    /// Compress the quantized GLB content with `KHR_draco_mesh_compression` (lossless on the
    /// quantized integers, so seams stay exact; [`crate::glb::draco`]): several times smaller,
    /// decoded by the client (CesiumJS, Cesium for Unity and glTFast ship a Draco decoder).
    /// Needs `quantize = true`. Default false.
    #[serde(default = "default_draco")]
    pub draco: Spanned<bool>,
    /// Published versions kept servable (`versions/<tilesetVersion>.json` and their GLBs) for
    /// clients still streaming them; at least 1. Default 3.
    #[serde(default = "default_keep_versions")]
    pub keep_versions: Spanned<usize>,
    /// After each publish, mirror the published 3D Tiles (tileset, GLBs, versions, glTF index)
    /// to this object store URL (`s3://bucket/prefix`, `gs://…`, `az://…`, `file://…`).
    /// Default: none.
    #[serde(default)]
    pub publish: Option<Spanned<String>>,
}

impl Default for OutputSection {
    fn default() -> Self {
        OutputSection {
            dir: default_dir(),
            quantize: default_quantize(),
            draco: default_draco(),
            keep_versions: default_keep_versions(),
            publish: None,
        }
    }
}

fn default_quantize() -> bool {
    true
}

fn default_draco() -> Spanned<bool> {
    Spanned::new(0..0, false)
}

fn default_keep_versions() -> Spanned<usize> {
    Spanned::new(0..0, 3)
}

fn default_dir() -> PathBuf {
    PathBuf::from("build")
}

/// A region file that parsed, with where it came from (for messages and relative paths).
#[derive(Debug)]
pub struct Region {
    /// The region file's path as given.
    pub path: PathBuf,
    /// The folder relative paths are resolved against.
    pub dir: PathBuf,
    /// Its text (for turning spans into line:column).
    pub text: String,
    /// The parsed contents.
    pub file: RegionFile,
}

impl Region {
    /// `line:column` (1-based) of a byte offset in the region file.
    pub fn place(&self, offset: usize) -> String {
        load::line_col(&self.text, offset)
    }

    /// An input error at a spanned value of the region file.
    pub fn error_at<T>(&self, v: &Spanned<T>, msg: impl std::fmt::Display) -> crate::Error {
        let span = v.span();
        if span.is_empty() && span.start == 0 {
            crate::Error::input(&self.path, msg)
        } else {
            crate::Error::input_at(&self.path, self.place(span.start), msg)
        }
    }

    /// A path from the region file, resolved against its folder (`a.laz`, not `./a.laz`, when
    /// the region file is in the current folder).
    pub fn resolve(&self, rel: impl AsRef<std::path::Path>) -> PathBuf {
        if self.dir == std::path::Path::new(".") {
            rel.as_ref().to_path_buf()
        } else {
            self.dir.join(rel)
        }
    }

    /// The build folder.
    pub fn output_dir(&self) -> PathBuf {
        self.resolve(&self.file.output.dir)
    }

    /// The files a glob of the region file (`*`, `?`, `[...]`, `**`, relative to its folder)
    /// matches, sorted; an error at `key` naming the pattern when it matches none.
    pub fn glob_files(&self, key: &Spanned<String>) -> crate::Result<Vec<PathBuf>> {
        let given = key.get_ref();
        let pattern =
            if std::path::Path::new(given).is_absolute() || self.dir == std::path::Path::new(".") {
                given.clone()
            } else {
                format!(
                    "{}/{}",
                    glob::Pattern::escape(&self.dir.to_string_lossy()),
                    given
                )
            };
        let paths = glob::glob(&pattern)
            .map_err(|e| self.error_at(key, format!("bad glob pattern: {e}")))?;
        let mut files = Vec::new();
        for p in paths {
            let p = p.map_err(|e| self.error_at(key, format!("cannot list files: {e}")))?;
            if p.is_file() {
                files.push(p);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(self.error_at(
                key,
                format!(
                    "`{given}` matches no file (looked in {}); check the path, it is relative to the region file",
                    self.dir.display()
                ),
            ));
        }
        Ok(files)
    }
}
