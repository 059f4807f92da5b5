//! The plan of a build: the working CRS, the tile grid, the tiles of the region, the sources and
//! how many points each tile should get (estimated from the headers, before reading a point).

use crate::cloud::sources::{resolve, SourceInfo};
use crate::cloud::{open_reader, Batch};
use crate::config::{Region, RegionShape};
use crate::error::{Error, Result};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tiling::{Bounds2, Crs, CrsTransform, Manifest, TileGrid, TileIndex};

/// Where the region's extent came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ExtentFrom {
    /// `[region].bbox`.
    Bbox,
    /// `[region].polygon`.
    Polygon,
    /// The union of the sources' extents.
    Sources,
}

/// Everything a build needs to know before reading points.
#[derive(Debug)]
pub struct Plan {
    /// Region name.
    pub name: String,
    /// The region file.
    pub region_path: PathBuf,
    /// Working CRS definition as given.
    pub crs: String,
    /// `EPSG:2154 (RGF93 v1 / Lambert-93)`.
    pub crs_label: String,
    /// Vertical datum note.
    pub vertical_datum: Option<String>,
    /// The tile grid.
    pub grid: TileGrid,
    /// The region's extent in the working CRS.
    pub shape: RegionShape,
    /// Where the extent came from.
    pub extent_from: ExtentFrom,
    /// Sources in ingest order.
    pub sources: Vec<SourceInfo>,
    /// Each source's 2-D extent in the working CRS (from its header; `None` if it has none).
    pub source_extents: Vec<Option<Bounds2>>,
    /// Whether each source is already in the working CRS (no reprojection needed).
    pub same_crs: Vec<bool>,
    /// The region's tiles and their dense indices.
    pub tiles: TileIndex,
    /// Estimated points per tile (core plus skirt), in `tiles` order.
    pub estimates: Vec<u64>,
    /// Whether every source had a header to estimate from.
    pub estimates_complete: bool,
    /// The build folder.
    pub out_dir: PathBuf,
    /// `[classes]`.
    pub classes: crate::classes::ClassPolicy,
    /// Orthophotos that colour the points that have no colour as they are ingested (`[texture]
    /// colour_points`); empty: none.
    pub colour_from: Vec<crate::texture::orthophoto::Orthophoto>,
    /// Infrared orthophotos (bands near infrared, red, red) that give every point its NDVI as
    /// it is ingested (`[texture] infrared`); empty: none.
    pub ndvi_from: Vec<crate::texture::orthophoto::Orthophoto>,
}

impl Plan {
    /// Reads the sources' headers and lays out the grid. Fails on any bad input.
    pub fn prepare(region: &Region) -> Result<Plan> {
        let r = &region.file.region;
        let working = Crs::parse(r.crs.get_ref()).map_err(|e| region.error_at(&r.crs, e))?;
        if working.kind() != tiling::crs::CrsKind::Projected {
            return Err(region.error_at(
                &r.crs,
                format!(
                    "the working CRS must be projected (x, y in metres), but {} is not; use e.g. the UTM zone of the region",
                    working.label()
                ),
            ));
        }
        let unit = working.horizontal_unit_to_metre().unwrap_or(f64::NAN);
        if (unit - 1.0).abs() > 1e-9 {
            return Err(region.error_at(
                &r.crs,
                format!(
                    "the working CRS must be in metres, but {} uses a unit of {unit} m; sources in feet are converted, choose a metric working CRS",
                    working.label()
                ),
            ));
        }
        let t = &region.file.tiling;
        let origin = t.origin.as_ref().map_or([0.0, 0.0], |o| *o.get_ref());
        let grid = TileGrid::new(origin, *t.tile_size.get_ref(), *t.skirt.get_ref()).map_err(
            |e| match e {
                tiling::GridError::Skirt(..) => region.error_at(&t.skirt, e),
                tiling::GridError::Origin(_) => match &t.origin {
                    Some(o) => region.error_at(o, e),
                    None => Error::input(&region.path, e),
                },
                _ => region.error_at(&t.tile_size, e),
            },
        )?;
        let sources = resolve(region)?;
        // One transform per distinct source CRS: PROJ's set-up costs database look-ups.
        let mut transforms: HashMap<String, CrsTransform> = HashMap::new();
        let mut source_extents = Vec::with_capacity(sources.len());
        let mut same_crs = Vec::with_capacity(sources.len());
        for s in &sources {
            if !transforms.contains_key(&s.crs) {
                let t = Crs::parse(&s.crs)
                    .and_then(|c| CrsTransform::new(&c, &working))
                    .map_err(|e| Error::input(&s.path, e))?;
                transforms.insert(s.crs.clone(), t);
            }
            let t = &transforms[&s.crs];
            same_crs.push(t.is_identity());
            source_extents.push(match &s.bounds {
                Some(b) => Some(
                    extent_in(t, b.xy())
                        .map_err(|e| Error::input(&s.path, format!("header bounds: {e}")))?,
                ),
                None => None,
            });
        }
        let (shape, extent_from) = match RegionShape::from_region(region, &working)? {
            Some(s @ RegionShape::Bbox(_)) => (s, ExtentFrom::Bbox),
            Some(s) => (s, ExtentFrom::Polygon),
            None => {
                let mut b = Bounds2::empty();
                for (s, e) in sources.iter().zip(source_extents.iter_mut()) {
                    if e.is_none() {
                        *e = Some(scan_extent(s, &transforms[&s.crs])?);
                    }
                    b = b.union(e.as_ref().expect("just set"));
                }
                if b.is_empty() {
                    return Err(Error::input(
                        &region.path,
                        "the sources hold no valid point, so the region has no extent; add `bbox` to [region]",
                    ));
                }
                (RegionShape::Bbox(b), ExtentFrom::Sources)
            }
        };
        let keys = shape.tiles(&grid, t.max_tiles).map_err(|e| {
            Error::input(
                &region.path,
                format!("[tiling]: {e}; raise `max_tiles` or use larger tiles"),
            )
        })?;
        let tiles = TileIndex::new(keys);
        let (estimates, estimates_complete) = estimate(&grid, &tiles, &sources, &source_extents);
        let colour_from = match &region.file.texture {
            Some(t) if t.colour_points => {
                if t.orthophotos.is_none() {
                    return Err(Error::input(
                        &region.path,
                        "[texture] colour_points colours the points from the orthophotos: give \
                         `orthophotos` too",
                    ));
                }
                let b = shape.bounds();
                crate::texture::nodes::read_orthophotos(
                    region,
                    [b.min[0], b.min[1], b.max[0], b.max[1]],
                )?
            }
            _ => Vec::new(),
        };
        let b = shape.bounds();
        let ndvi_from =
            crate::texture::nodes::read_infrared(region, [b.min[0], b.min[1], b.max[0], b.max[1]])?;
        Ok(Plan {
            name: r.name.clone(),
            region_path: region.path.clone(),
            crs: r.crs.get_ref().clone(),
            crs_label: working.label(),
            vertical_datum: r.vertical_datum.clone(),
            grid,
            shape,
            extent_from,
            sources,
            source_extents,
            same_crs,
            tiles,
            estimates,
            estimates_complete,
            out_dir: region.output_dir(),
            classes: crate::classes::ClassPolicy::from_region(region)?,
            colour_from,
            ndvi_from,
        })
    }

    /// Folder of the chunk store.
    pub fn store_dir(&self) -> PathBuf {
        self.out_dir.join("chunks")
    }

    /// The chunk store's manifest (`<store>/manifest.json`, [`tiling::Manifest`]).
    pub fn manifest_path(&self) -> PathBuf {
        self.store_dir().join("manifest.json")
    }

    /// The chunk store's tile chunks (`<store>/tiles`).
    pub fn chunks_dir(&self) -> PathBuf {
        self.store_dir().join("tiles")
    }

    /// A tile's chunk file, by its manifest entry's `file` (`<store>/tiles/<file>`).
    pub fn chunk_path(&self, file: &str) -> PathBuf {
        self.chunks_dir().join(file)
    }

    /// Points announced by all headers.
    pub fn header_points(&self) -> u64 {
        self.sources.iter().filter_map(|s| s.count).sum()
    }
}

/// A box in `from` as a box in the working CRS, by transforming a 5×5 lattice over it (enough
/// for the gentle curvature of projections over a source's extent).
fn extent_in(t: &CrsTransform, b: Bounds2) -> std::result::Result<Bounds2, String> {
    if t.is_identity() {
        return Ok(b);
    }
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for a in 0..5 {
        for c in 0..5 {
            x.push(b.min[0] + (b.max[0] - b.min[0]) * a as f64 / 4.0);
            y.push(b.min[1] + (b.max[1] - b.min[1]) * c as f64 / 4.0);
        }
    }
    let mut z = vec![0.0; x.len()];
    t.transform(&mut x, &mut y, &mut z)
        .map_err(|e| e.to_string())?;
    let mut out = Bounds2::empty();
    for (x, y) in x.into_iter().zip(y) {
        if x.is_finite() && y.is_finite() {
            out.extend(x, y);
        }
    }
    if out.is_empty() {
        return Err("cannot be transformed to the working CRS; check the source CRS".into());
    }
    Ok(out)
}

/// Reads a source without header bounds (PLY, XYZ) to find its extent in the working CRS.
fn scan_extent(s: &SourceInfo, t: &CrsTransform) -> Result<Bounds2> {
    let mut r = open_reader(s, 0)?;
    let mut batch = Batch::default();
    let mut b = Bounds2::empty();
    while r.read(1 << 16, &mut batch)? > 0 {
        t.transform(&mut batch.x, &mut batch.y, &mut batch.z)
            .map_err(|e| Error::input(&s.path, e))?;
        for (x, y) in batch.x.iter().zip(&batch.y) {
            if x.is_finite() && y.is_finite() {
                b.extend(*x, *y);
            }
        }
    }
    Ok(b)
}

/// Points per tile assuming each source's points spread evenly over its extent.
fn estimate(
    grid: &TileGrid,
    tiles: &TileIndex,
    sources: &[SourceInfo],
    extents: &[Option<Bounds2>],
) -> (Vec<u64>, bool) {
    let mut est = vec![0f64; tiles.len()];
    let mut complete = true;
    for (s, e) in sources.iter().zip(extents) {
        let (Some(n), Some(e)) = (s.count, e) else {
            complete = false;
            continue;
        };
        let area = e.area();
        let near = e.expanded(grid.skirt);
        let Ok(keys) = grid.keys_covering(&near, (tiles.len() as u64).max(1) * 4 + 64) else {
            continue;
        };
        for k in keys {
            let Some(t) = tiles.get(k) else { continue };
            let sb = grid.skirt_bounds(k);
            let share = if area > 0.0 {
                sb.intersection(e).area() / area
            } else {
                let c = [(e.min[0] + e.max[0]) / 2.0, (e.min[1] + e.max[1]) / 2.0];
                f64::from(u8::from(sb.contains_half_open(c[0], c[1])))
            };
            est[t as usize] += n as f64 * share;
        }
    }
    (
        est.into_iter().map(|v| v.round() as u64).collect(),
        complete,
    )
}

/// What `citytile plan --json` prints.
#[derive(Serialize)]
pub struct PlanReport {
    region: String,
    crs: String,
    crs_name: String,
    vertical_datum: Option<String>,
    grid: TileGrid,
    extent: Bounds2,
    extent_from: ExtentFrom,
    sources: Vec<SourceReport>,
    header_points: u64,
    tile_count: usize,
    estimates_complete: bool,
    tiles: Vec<TileReport>,
    actions: Vec<Action>,
}

#[derive(Serialize)]
struct SourceReport {
    path: String,
    format: &'static str,
    detail: String,
    role: String,
    crs: String,
    crs_name: String,
    crs_from: &'static str,
    points: Option<u64>,
    extent: Option<Bounds2>,
}

#[derive(Serialize)]
struct TileReport {
    key: String,
    bounds: Bounds2,
    bounds_with_skirt: Bounds2,
    estimated_points: u64,
}

/// One stage of the build and what it would do.
#[derive(Serialize)]
pub struct Action {
    /// Stage name.
    pub stage: &'static str,
    /// `run` (stages reuse what their inputs did not change).
    pub status: &'static str,
    /// In words.
    pub detail: String,
}

impl Plan {
    /// Each source file's content digest, in source order, cached in
    /// `<store>/source-digests.json` ([`crate::file_digests::cached_digests`]).
    pub fn source_digests(&self) -> Result<Vec<String>> {
        // The colouring orthophotos, then the infrared ones, after the sources.
        let paths: Vec<&Path> = self
            .sources
            .iter()
            .map(|s| s.path.as_path())
            .chain(self.colour_from.iter().map(|o| o.path.as_path()))
            .chain(self.ndvi_from.iter().map(|o| o.path.as_path()))
            .collect();
        let cache = self.store_dir().join("source-digests.json");
        crate::file_digests::cached_digests(&paths, &cache, self.store_dir().is_dir())
    }

    /// Digest of everything an ingest's chunk store depends on: the store's formats, the
    /// region (name, CRS, grid, extent), every source's path, reading settings and
    /// fingerprint, and the orthophotos that colour the points. Equal digests mean the store is up to date.
    pub fn inputs_digest(&self, digests: &[String]) -> String {
        let mut h = blake3::Hasher::new();
        h.update(
            format!(
                "{} {} {} {:?} {:?} {:?}",
                tiling::MANIFEST_VERSION,
                tiling::CHUNK_FORMAT_VERSION,
                self.name,
                self.crs,
                self.grid,
                self.shape
            )
            .as_bytes(),
        );
        for (s, f) in self.sources.iter().zip(digests) {
            h.update(
                format!(
                    "\n{} {} {} {} {:?} {:?} {:?} {f}",
                    s.rel,
                    s.format.name(),
                    s.crs,
                    s.role,
                    s.classes,
                    s.exclude,
                    s.xyz
                )
                .as_bytes(),
            );
        }
        let rest = digests.get(self.sources.len()..).unwrap_or(&[]);
        let dir = self.region_path.parent().unwrap_or(Path::new(""));
        let kinds = std::iter::repeat_n("colour", self.colour_from.len())
            .chain(std::iter::repeat_n("ndvi", self.ndvi_from.len()));
        for ((o, f), kind) in self
            .colour_from
            .iter()
            .chain(&self.ndvi_from)
            .zip(rest)
            .zip(kinds)
        {
            let rel = o.path.strip_prefix(dir).unwrap_or(&o.path);
            h.update(format!("\n{kind} {} {} {f}", rel.display(), o.describe()).as_bytes());
        }
        h.finalize().to_hex()[..32].to_string()
    }

    /// The stages a build would run now.
    pub fn actions(&self) -> Vec<Action> {
        let manifest = Manifest::load(&self.manifest_path()).ok();
        let ingest_detail = format!(
            "read {} source file(s), {} points by their headers, into {} tile chunk(s) in {}{}",
            self.sources.len(),
            self.header_points(),
            self.tiles.len(),
            self.store_dir().display(),
            match &manifest {
                Some(m) => format!(
                    " (a store from an earlier ingest holds {} tiles; chunk files whose content is unchanged are kept)",
                    m.tiles.len()
                ),
                None => " (no chunk store yet)".to_string(),
            }
        );
        vec![
            Action {
                stage: "ingest",
                status: "run",
                detail: ingest_detail,
            },
            Action {
                stage: "mesh",
                status: "run",
                detail: format!(
                    "solve every tile with screened Poisson on one region-wide grid, then stitch \
                     the seams, into {} (tiles whose chunk and [mesh] settings are unchanged are \
                     not solved again)",
                    self.out_dir.join("meshes").display()
                ),
            },
            Action {
                stage: "lod",
                status: "run",
                detail: format!(
                    "merge and simplify up the tile quadtree into {} (unchanged nodes are kept)",
                    self.out_dir.join("lod").display()
                ),
            },
            Action {
                stage: "tiles3d",
                status: "run",
                detail: format!(
                    "write {} and the GLBs in tiles/, and the glTF index in gltf/",
                    self.out_dir.join("tileset.json").display()
                ),
            },
        ]
    }

    /// The report `plan --json` prints.
    pub fn report(&self) -> PlanReport {
        PlanReport {
            region: self.name.clone(),
            crs: self.crs.clone(),
            crs_name: self.crs_label.clone(),
            vertical_datum: self.vertical_datum.clone(),
            grid: self.grid,
            extent: self.shape.bounds(),
            extent_from: self.extent_from,
            sources: self
                .sources
                .iter()
                .zip(&self.source_extents)
                .map(|(s, e)| SourceReport {
                    path: s.rel.clone(),
                    format: s.format.name(),
                    detail: s.detail.clone(),
                    role: s.role.clone(),
                    crs: s.crs.clone(),
                    crs_name: s.crs_label.clone(),
                    crs_from: s.crs_from,
                    points: s.count,
                    extent: *e,
                })
                .collect(),
            header_points: self.header_points(),
            tile_count: self.tiles.len(),
            estimates_complete: self.estimates_complete,
            tiles: self
                .tiles
                .keys()
                .iter()
                .zip(&self.estimates)
                .map(|(k, e)| TileReport {
                    key: k.to_string(),
                    bounds: self.grid.core_bounds(*k),
                    bounds_with_skirt: self.grid.skirt_bounds(*k),
                    estimated_points: *e,
                })
                .collect(),
            actions: self.actions(),
        }
    }

    /// The human-readable plan.
    pub fn render_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let b = self.shape.bounds();
        let _ = writeln!(s, "region   {}", self.name);
        let _ = writeln!(s, "crs      {}", self.crs_label);
        if let Some(v) = &self.vertical_datum {
            let _ = writeln!(s, "heights  {v}");
        }
        let _ = writeln!(
            s,
            "grid     origin ({}, {}), tiles {} m, skirt {} m",
            self.grid.origin[0], self.grid.origin[1], self.grid.tile_size, self.grid.skirt
        );
        let _ = writeln!(
            s,
            "extent   {:.2} {:.2} .. {:.2} {:.2} (from {})",
            b.min[0],
            b.min[1],
            b.max[0],
            b.max[1],
            match self.extent_from {
                ExtentFrom::Bbox => "bbox",
                ExtentFrom::Polygon => "polygon",
                ExtentFrom::Sources => "the sources",
            }
        );
        let _ = writeln!(
            s,
            "sources  {} file(s), {} points by their headers",
            self.sources.len(),
            self.header_points()
        );
        for src in &self.sources {
            let _ = writeln!(
                s,
                "  {}  {}  {}  crs {} (from {})",
                src.rel,
                src.detail,
                src.count
                    .map_or("? points".into(), |c| format!("{c} points")),
                src.crs_label,
                src.crs_from
            );
        }
        let _ = writeln!(s, "tiles    {}", self.tiles.len());
        let _ = writeln!(
            s,
            "  {:<16} {:<44} est. points",
            "key", "core (xmin ymin xmax ymax)"
        );
        const SHOWN: usize = 50;
        for (k, e) in self.tiles.keys().iter().zip(&self.estimates).take(SHOWN) {
            let c = self.grid.core_bounds(*k);
            let _ = writeln!(
                s,
                "  {:<16} {:<44} {}",
                k.to_string(),
                format!(
                    "{:.1} {:.1} {:.1} {:.1}",
                    c.min[0], c.min[1], c.max[0], c.max[1]
                ),
                e
            );
        }
        if self.tiles.len() > SHOWN {
            let _ = writeln!(s, "  … and {} more (see --json)", self.tiles.len() - SHOWN);
        }
        if !self.estimates_complete {
            let _ = writeln!(s, "  (estimates leave out sources without header bounds)");
        }
        let _ = writeln!(s, "build would");
        for a in self.actions() {
            let _ = writeln!(s, "  {:<8} {:<12} {}", a.stage, a.status, a.detail);
        }
        s
    }
}
