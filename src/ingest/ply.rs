//! Stanford PLY (ASCII, binary little- and big-endian) with optional normals, colours,
//! intensity and classification. The header is parsed by `ply-rs-bw` (the maintained fork of
//! ply-rs); vertices are then read one at a time through its element readers, so memory stays
//! bounded whatever the file's size.

use super::{Batch, PointReader};
use crate::error::{Error, Result};
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    DefaultElement, ElementDef, Encoding, Property, PropertyAccess, PropertyAccessResult,
};
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use tiling::chunk::{FLAG_HAS_NORMAL, FLAG_HAS_RGB};
use tiling::PointRecord;

/// What a PLY header tells.
#[derive(Debug, Clone)]
pub struct PlyHeader {
    /// Vertices announced.
    pub count: u64,
    /// Has `nx ny nz`.
    pub has_normals: bool,
    /// Has `red green blue`.
    pub has_rgb: bool,
    /// `ascii`, `binary_little_endian` or `binary_big_endian`.
    pub encoding: String,
}

/// One vertex as the element reader fills it.
#[derive(Default)]
struct Vertex {
    p: [f64; 3],
    seen: u8,
    n: [f32; 3],
    rgb: [u16; 3],
    intensity: u16,
    class: u8,
}

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v as f64,
        Property::UChar(v) => v as f64,
        Property::Short(v) => v as f64,
        Property::UShort(v) => v as f64,
        Property::Int(v) => v as f64,
        Property::UInt(v) => v as f64,
        Property::Float(v) => v as f64,
        Property::Double(v) => v,
        _ => return None,
    })
}

/// Colour channel to 16 bits: 8-bit integers are scaled by 257, floats in [0, 1] by 65535.
fn colour(p: &Property) -> u16 {
    match *p {
        Property::UChar(v) => v as u16 * 257,
        Property::Char(v) => v.max(0) as u16 * 257,
        Property::Float(v) => (v.clamp(0.0, 1.0) * 65535.0).round() as u16,
        Property::Double(v) => (v.clamp(0.0, 1.0) * 65535.0).round() as u16,
        _ => scalar(p).map_or(0, |v| v.clamp(0.0, 65535.0) as u16),
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_property(&mut self, name: &str, p: Property) -> PropertyAccessResult {
        let Some(v) = scalar(&p) else {
            return PropertyAccessResult::Ignored;
        };
        match name {
            "x" => (self.p[0], self.seen) = (v, self.seen | 1),
            "y" => (self.p[1], self.seen) = (v, self.seen | 2),
            "z" => (self.p[2], self.seen) = (v, self.seen | 4),
            "nx" | "normal_x" => self.n[0] = v as f32,
            "ny" | "normal_y" => self.n[1] = v as f32,
            "nz" | "normal_z" => self.n[2] = v as f32,
            "red" | "r" | "diffuse_red" => self.rgb[0] = colour(&p),
            "green" | "g" | "diffuse_green" => self.rgb[1] = colour(&p),
            "blue" | "b" | "diffuse_blue" => self.rgb[2] = colour(&p),
            "intensity" | "scalar_intensity" => self.intensity = v.clamp(0.0, 65535.0) as u16,
            "class" | "classification" | "scalar_classification" => {
                self.class = v.clamp(0.0, 255.0) as u8
            }
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
}

fn open_parts(path: &Path) -> Result<(Reader<BufReader<File>>, ElementDef, Encoding, PlyHeader)> {
    let f = File::open(path).map_err(|e| Error::io("open", path, e))?;
    let mut reader = Reader::new(BufReader::with_capacity(1 << 20, f));
    let header = Parser::<Vertex>::new()
        .read_header(&mut reader)
        .map_err(|e| Error::input_at(path, "header", format!("not a valid PLY header: {e}")))?;
    let Some(vertex) = header.elements.get("vertex").cloned() else {
        return Err(Error::input_at(
            path,
            "header",
            "the PLY has no `vertex` element",
        ));
    };
    for axis in ["x", "y", "z"] {
        if !vertex.properties.contains_key(axis) {
            return Err(Error::input_at(
                path,
                "header",
                format!("the PLY `vertex` element has no `{axis}` property"),
            ));
        }
    }
    // Elements before `vertex` (rare) are read and discarded.
    for (name, def) in header.elements.iter() {
        if name == "vertex" {
            break;
        }
        let p = Parser::<DefaultElement>::new();
        for _ in 0..def.count {
            let r = match header.encoding {
                Encoding::Ascii => {
                    let mut line = String::new();
                    reader
                        .get_mut()
                        .read_line(&mut line)
                        .map_err(|e| Error::io("read", path, e))?;
                    p.read_ascii_element(line.trim_end(), def).map(drop)
                }
                Encoding::BinaryLittleEndian => p
                    .read_little_endian_element(reader.get_mut(), def)
                    .map(drop),
                Encoding::BinaryBigEndian => {
                    p.read_big_endian_element(reader.get_mut(), def).map(drop)
                }
            };
            r.map_err(|e| Error::input_at(path, format!("element `{name}`"), e))?;
        }
    }
    let has = |n: &[&str]| n.iter().any(|k| vertex.properties.contains_key(*k));
    let info = PlyHeader {
        count: vertex.count as u64,
        has_normals: has(&["nx", "normal_x"])
            && has(&["ny", "normal_y"])
            && has(&["nz", "normal_z"]),
        has_rgb: has(&["red", "r", "diffuse_red"]),
        encoding: header.encoding.to_string(),
    };
    Ok((reader, vertex, header.encoding, info))
}

/// Reads and checks the header.
pub fn read_header(path: &Path) -> Result<PlyHeader> {
    open_parts(path).map(|(_, _, _, h)| h)
}

/// Streams the vertices of a PLY file.
pub struct PlyReader {
    path: PathBuf,
    reader: Reader<BufReader<File>>,
    def: ElementDef,
    encoding: Encoding,
    info: PlyHeader,
    parser: Parser<Vertex>,
    index: u64,
    line: String,
}

impl PlyReader {
    /// Opens `path` at its first vertex.
    pub fn open(path: &Path) -> Result<PlyReader> {
        let (reader, def, encoding, info) = open_parts(path)?;
        Ok(PlyReader {
            path: path.to_path_buf(),
            reader,
            def,
            encoding,
            info,
            parser: Parser::new(),
            index: 0,
            line: String::new(),
        })
    }

    fn next_vertex(&mut self) -> Result<Vertex> {
        let place = || format!("vertex {}", self.index);
        let lied = |e: &dyn std::fmt::Display| {
            format!(
                "cannot read vertex {} of the {} the header announces ({e}); the file is truncated or its vertex count is wrong",
                self.index, self.info.count
            )
        };
        let v = match self.encoding {
            Encoding::Ascii => {
                self.line.clear();
                let n = self
                    .reader
                    .get_mut()
                    .read_line(&mut self.line)
                    .map_err(|e| Error::io("read", &self.path, e))?;
                if n == 0 {
                    return Err(Error::input_at(&self.path, place(), lied(&"end of file")));
                }
                self.parser
                    .read_ascii_element(self.line.trim(), &self.def)
                    .map_err(|e| Error::input_at(&self.path, place(), e))?
            }
            Encoding::BinaryLittleEndian => self
                .parser
                .read_little_endian_element(self.reader.get_mut(), &self.def)
                .map_err(|e| Error::input_at(&self.path, place(), lied(&e)))?,
            Encoding::BinaryBigEndian => self
                .parser
                .read_big_endian_element(self.reader.get_mut(), &self.def)
                .map_err(|e| Error::input_at(&self.path, place(), lied(&e)))?,
        };
        Ok(v)
    }
}

impl PointReader for PlyReader {
    fn read(&mut self, max: usize, out: &mut Batch) -> Result<usize> {
        out.clear();
        let mut flags = 0;
        if self.info.has_normals {
            flags |= FLAG_HAS_NORMAL;
        }
        if self.info.has_rgb {
            flags |= FLAG_HAS_RGB;
        }
        while out.len() < max && self.index < self.info.count {
            let v = self.next_vertex()?;
            if v.seen != 7 {
                return Err(Error::input_at(
                    &self.path,
                    format!("vertex {}", self.index),
                    "x, y or z is a list, not a number",
                ));
            }
            let mut a = PointRecord {
                rgb: v.rgb,
                intensity: v.intensity,
                class: v.class,
                flags,
                ..Default::default()
            };
            if self.info.has_normals {
                let [x, y, z] = v.n;
                let len = (x * x + y * y + z * z).sqrt();
                let n = if len.is_finite() && len > 0.0 {
                    [x / len, y / len, z / len]
                } else {
                    a.flags &= !FLAG_HAS_NORMAL;
                    [0.0; 3]
                };
                out.push_with_normal(v.p, a, n);
            } else {
                out.push(v.p, a);
            }
            self.index += 1;
        }
        Ok(out.len())
    }
}
