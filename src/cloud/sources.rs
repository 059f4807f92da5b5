//! Finding and describing the sources: expand each `[[sources]]` path or glob, detect the format
//! from the file's first bytes, read its header, and settle its CRS.

use super::las::read_header as las_header;
use super::ply::read_header as ply_header;
use super::xyz::Column;
pub use super::xyz::XyzSpec;
use crate::config::{Format, Region, SourceSection};
use crate::error::{Error, Io, Result};
use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use tiling::{Bounds3, Crs};

/// One source file, resolved.
#[derive(Debug, Clone)]
pub struct SourceInfo {
    /// Position in the ingest's source list (stored in each point record).
    pub index: u16,
    /// Index of the `[[sources]]` entry it came from.
    pub entry: usize,
    /// Path to open.
    pub path: PathBuf,
    /// Path relative to the region file, as recorded in the manifest.
    pub rel: String,
    /// Resolved format (never `Auto`).
    pub format: Format,
    /// Role from region.toml.
    pub role: String,
    /// CRS definition its coordinates are in.
    pub crs: String,
    /// Where the CRS came from (region.toml, the file's WKT VLR, …).
    pub crs_from: &'static str,
    /// PROJ's short label for the CRS, e.g. `EPSG:2154 (RGF93 v1 / Lambert-93)`.
    pub crs_label: String,
    /// Points announced by the header (none for text).
    pub count: Option<u64>,
    /// Bounds announced by the header, in the source CRS.
    pub bounds: Option<Bounds3>,
    /// Classes to keep (all when `None`).
    pub classes: Option<Vec<u8>>,
    /// Classes to drop.
    pub exclude: Vec<u8>,
    /// Layout of a text source.
    pub xyz: Option<XyzSpec>,
    /// LAZ chunk size, for splitting the file into independent ranges.
    pub laz_chunk: Option<u64>,
    /// Human description, e.g. `LAS 1.4 format 8, LAZ`.
    pub detail: String,
}

impl SourceInfo {
    /// Whether a point of class `c` passes the class filters.
    #[inline]
    pub fn keeps_class(&self, c: u8) -> bool {
        self.classes.as_ref().is_none_or(|k| k.contains(&c)) && !self.exclude.contains(&c)
    }
}

/// Resolves every `[[sources]]` entry of the region into files, in a stable order: entries in
/// file order, the files of a glob sorted by path.
pub fn resolve(region: &Region) -> Result<Vec<SourceInfo>> {
    let mut out: Vec<SourceInfo> = Vec::new();
    // Parsing a CRS costs PROJ database look-ups; sources usually share one.
    let mut labels: HashMap<String, String> = HashMap::new();
    let noise = crate::classes::ClassPolicy::from_region(region)?.noise();
    for (entry, s) in region.file.sources.iter().enumerate() {
        let files = expand(region, s)?;
        for path in files {
            if let Some(prev) = out.iter().find(|o| o.path == path) {
                return Err(region.error_at(
                    &s.path,
                    format!(
                        "{} is already a source (entry {} of [[sources]]); list each file once",
                        path.display(),
                        prev.entry + 1
                    ),
                ));
            }
            if out.len() >= u16::MAX as usize {
                return Err(region.error_at(
                    &s.path,
                    "more than 65535 source files; merge small files or split the region",
                ));
            }
            let info = describe(
                region,
                entry,
                s,
                path,
                out.len() as u16,
                &noise,
                &mut labels,
            )?;
            out.push(info);
        }
    }
    Ok(out)
}

fn expand(region: &Region, s: &SourceSection) -> Result<Vec<PathBuf>> {
    let given = s.path.get_ref();
    if crate::remote::is_url(given) {
        let cache = region.output_dir().join("cache").join("sources");
        return crate::remote::fetch_sources(given, &cache).map_err(|e| match e {
            Error::Input(m) => region.error_at(&s.path, m),
            other => other,
        });
    }
    let is_glob = given.contains(['*', '?', '[']);
    let full = region.resolve(given);
    if !is_glob {
        if !full.exists() {
            return Err(region.error_at(
                &s.path,
                format!("source file {} does not exist", full.display()),
            ));
        }
        if full.is_dir() {
            return Err(region.error_at(
                &s.path,
                format!(
                    "{} is a folder; give a file or a glob such as \"{}/*.laz\"",
                    full.display(),
                    given.trim_end_matches('/')
                ),
            ));
        }
        return Ok(vec![full]);
    }
    region.glob_files(&s.path)
}

/// The format a file's first bytes show.
fn sniff(path: &Path) -> Result<Option<Format>> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(Io::Open, path, e))?;
    let mut head = [0u8; 4];
    let mut n = 0;
    while n < 4 {
        match f
            .read(&mut head[n..])
            .map_err(|e| Error::io(Io::Read, path, e))?
        {
            0 => break,
            k => n += k,
        }
    }
    Ok(match &head[..n] {
        b"LASF" => Some(Format::Las),
        b"ply\n" | b"ply\r" => Some(Format::Ply),
        _ => None,
    })
}

/// One file of a `[[sources]]` entry (number `entry`): its format, header and CRS, checked.
fn describe(
    region: &Region,
    entry: usize,
    s: &SourceSection,
    path: PathBuf,
    index: u16,
    noise: &[u8],
    labels: &mut HashMap<String, String>,
) -> Result<SourceInfo> {
    let h = read_header(&path, format_of(&path, s)?)?;
    let format = h.format;
    let (crs, crs_from, crs_label) = crs_of(region, entry, s, &path, &h, labels)?;
    let (count, bounds, laz_chunk) = (h.count, h.bounds, h.laz_chunk);
    let xyz = (format == Format::Xyz)
        .then(|| xyz_spec(region, s))
        .transpose()?;
    let rel = path
        .strip_prefix(&region.dir)
        .or_else(|_| path.strip_prefix(""))
        .unwrap_or(&path)
        .to_string_lossy()
        .into_owned();
    Ok(SourceInfo {
        index,
        entry,
        path,
        rel,
        format,
        role: s.role.clone(),
        crs,
        crs_from,
        crs_label,
        count,
        bounds,
        classes: s.classes.clone(),
        exclude: {
            // `[classes] noise` never enters the store.
            let mut e = s.exclude_classes.clone();
            for c in noise {
                if !e.contains(c) {
                    e.push(*c);
                }
            }
            e
        },
        xyz,
        laz_chunk,
        detail: h.detail,
    })
}

/// The format of `path`: what its first bytes show, checked against what its extension or
/// the entry's `format` declares.
fn format_of(path: &Path, s: &SourceSection) -> Result<Format> {
    let sniffed = sniff(path)?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    // A LAS/LAZ/PLY extension declares the format as much as `format` does.
    let declared = match (s.format, ext.as_str()) {
        (Format::Auto, "las" | "laz") => Format::Las,
        (Format::Auto, "ply") => Format::Ply,
        (f, _) => f,
    };
    let format = match (declared, sniffed) {
        (Format::Auto, Some(f)) => f,
        (Format::Auto, None) if ["xyz", "txt", "csv", "pts", "asc"].contains(&ext.as_str()) => {
            Format::Xyz
        }
        (Format::Auto, None) => {
            return Err(Error::input_at(
                path,
                "byte 0",
                "unknown format (not LAS/LAZ, not PLY); set `format` in its [[sources]] entry",
            ))
        }
        (Format::Las | Format::Laz, Some(Format::Las)) => Format::Las,
        (Format::Ply, Some(Format::Ply)) => Format::Ply,
        (Format::Xyz, None) => Format::Xyz,
        (declared, _) => {
            let want = match declared {
                Format::Las | Format::Laz => "`LASF`",
                Format::Ply => "`ply`",
                _ => "text",
            };
            return Err(Error::input_at(
                path,
                "byte 0",
                format!(
                    "wrong magic bytes for a {} file: expected {want}; the file is damaged or not what its name or `format` says",
                    declared.name().to_uppercase()
                ),
            ));
        }
    };
    Ok(format)
}

/// What a source's header says: its format (LAZ told from LAS), point count, bounds, CRS
/// and LAZ chunk size where it has them, and a one-line description.
struct Header {
    format: Format,
    count: Option<u64>,
    bounds: Option<tiling::Bounds3>,
    crs: Option<(String, &'static str)>,
    laz_chunk: Option<u64>,
    detail: String,
}

/// The header of `path`, read as `format`.
fn read_header(path: &Path, format: Format) -> Result<Header> {
    Ok(match format {
        Format::Las => {
            let h = las_header(path)?;
            Header {
                format: if h.compressed {
                    Format::Laz
                } else {
                    Format::Las
                },
                count: Some(h.count),
                bounds: Some(h.bounds),
                crs: h.crs,
                laz_chunk: h.laz_chunk,
                detail: format!(
                    "LAS {} format {}{}",
                    h.version,
                    h.point_format,
                    if h.compressed { ", LAZ" } else { "" }
                ),
            }
        }
        Format::Ply => {
            let h = ply_header(path)?;
            Header {
                format: Format::Ply,
                count: Some(h.count),
                bounds: None,
                crs: None,
                laz_chunk: None,
                detail: format!(
                    "PLY {}{}{}",
                    h.encoding,
                    if h.has_normals { ", normals" } else { "" },
                    if h.has_rgb { ", colours" } else { "" }
                ),
            }
        }
        _ => Header {
            format: Format::Xyz,
            count: None,
            bounds: None,
            crs: None,
            laz_chunk: None,
            detail: "text".to_string(),
        },
    })
}

/// The CRS of a source (its definition, where it came from, and PROJ's label for it): the
/// entry's `crs`, else the file's own; `labels` caches the labels by definition.
fn crs_of(
    region: &Region,
    entry: usize,
    s: &SourceSection,
    path: &Path,
    h: &Header,
    labels: &mut HashMap<String, String>,
) -> Result<(String, &'static str, String)> {
    let format = h.format;
    let mut label_of = |def: &str| -> std::result::Result<String, tiling::CrsError> {
        if let Some(l) = labels.get(def) {
            return Ok(l.clone());
        }
        let l = Crs::parse(def)?.label();
        labels.insert(def.to_string(), l.clone());
        Ok(l)
    };
    match (&s.crs, h.crs.clone()) {
        (Some(c), _) => {
            let label = label_of(c.get_ref()).map_err(|e| region.error_at(c, e))?;
            Ok((c.get_ref().clone(), "region.toml", label))
        }
        (None, Some((c, from))) => {
            let label = label_of(&c).map_err(|e| {
                Error::input(
                    path,
                    format!("{e}; its CRS ({from}) is unusable: set `crs` in its [[sources]] entry"),
                )
            })?;
            Ok((c, from, label))
        }
        (None, None) => Err(Error::input(
                path,
                format!(
                    "has no CRS ({}); add `crs = \"EPSG:xxxx\"` to its [[sources]] entry (entry {}, {}) in {}",
                    match format {
                        Format::Las | Format::Laz => "no WKT or GeoTIFF records in the header",
                        _ => "this format carries none",
                    },
                    entry + 1,
                    region.place(s.path.span().start),
                region.path.display()
            ),
        )),
    }
}

fn xyz_spec(region: &Region, s: &SourceSection) -> Result<XyzSpec> {
    let mut spec = XyzSpec {
        skip_lines: s.skip_lines,
        ..Default::default()
    };
    if let Some(cols) = &s.columns {
        spec.columns = cols
            .iter()
            .map(|c| {
                Column::parse(c.get_ref()).ok_or_else(|| {
                    region.error_at(
                        c,
                        format!(
                            "unknown column `{}` (valid: {})",
                            c.get_ref(),
                            Column::NAMES
                        ),
                    )
                })
            })
            .collect::<Result<_>>()?;
        for need in [Column::X, Column::Y, Column::Z] {
            if !spec.columns.contains(&need) {
                return Err(region.error_at(&cols[0], "`columns` must name x, y and z"));
            }
        }
    }
    if let Some(d) = &s.delimiter {
        let v = d.get_ref();
        spec.delimiter =
            match v.as_str() {
                "auto" => None,
                _ if v.chars().count() == 1 => v.chars().next(),
                _ => return Err(region.error_at(
                    d,
                    "`delimiter` must be one character (\",\", \";\", \"\\t\", \" \") or \"auto\"",
                )),
            };
    }
    Ok(spec)
}

/// Describes one file given on the command line (no region): format from its magic bytes
/// (LAS/LAZ, PLY) or extension (`.xyz`, `.csv`, `.txt` as x y z columns), no CRS, no filters.
pub fn single_file(path: &Path) -> Result<SourceInfo> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let format = match sniff(path)? {
        Some(f) => f,
        None if matches!(ext.as_str(), "xyz" | "csv" | "txt") => Format::Xyz,
        None => {
            return Err(Error::input(
                path,
                "not a LAS/LAZ or PLY file (wrong magic bytes) and not named .xyz/.csv/.txt; give a point cloud",
            ))
        }
    };
    Ok(SourceInfo {
        index: 0,
        entry: 0,
        path: path.to_path_buf(),
        rel: path.display().to_string(),
        format,
        role: String::new(),
        crs: String::new(),
        crs_from: "none",
        crs_label: String::new(),
        count: None,
        bounds: None,
        classes: None,
        exclude: Vec::new(),
        xyz: (format == Format::Xyz).then(XyzSpec::default),
        laz_chunk: None,
        detail: format.name().to_string(),
    })
}
