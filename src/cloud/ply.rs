//! Stanford PLY (ASCII, binary little- and big-endian) with optional normals, colours,
//! intensity and classification. The header is parsed by `ply-rs-bw` (the maintained fork of
//! ply-rs); vertices are then read one at a time through its element readers, so memory stays
//! bounded whatever the file's size.

use super::{Batch, PointReader};
use crate::error::{Error, Io, Result};
use crate::ply_binary::{self, number};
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

/// Colour channel to 16 bits: 8-bit integers are scaled by 257, floats in [0, 1] by 65535.
fn colour(p: &Property) -> u16 {
    match *p {
        Property::UChar(v) => v as u16 * 257,
        Property::Char(v) => v.max(0) as u16 * 257,
        Property::Float(v) => (v.clamp(0.0, 1.0) * 65535.0).round() as u16,
        Property::Double(v) => (v.clamp(0.0, 1.0) * 65535.0).round() as u16,
        _ => number(p).map_or(0, |v| v.clamp(0.0, 65535.0) as u16),
    }
}

/// What a vertex property fills.
#[derive(Clone, Copy)]
enum Slot {
    Coord(usize),
    Normal(usize),
    Rgb(usize),
    Intensity,
    Class,
}

/// The slot a property name fills (`None`: ignored).
fn slot(name: &str) -> Option<Slot> {
    Some(match name {
        "x" => Slot::Coord(0),
        "y" => Slot::Coord(1),
        "z" => Slot::Coord(2),
        "nx" | "normal_x" => Slot::Normal(0),
        "ny" | "normal_y" => Slot::Normal(1),
        "nz" | "normal_z" => Slot::Normal(2),
        "red" | "r" | "diffuse_red" => Slot::Rgb(0),
        "green" | "g" | "diffuse_green" => Slot::Rgb(1),
        "blue" | "b" | "diffuse_blue" => Slot::Rgb(2),
        "intensity" | "scalar_intensity" => Slot::Intensity,
        "class" | "classification" | "scalar_classification" => Slot::Class,
        _ => return None,
    })
}

impl Vertex {
    /// Stores a scalar property; false for lists.
    fn set(&mut self, slot: Slot, p: &Property) -> bool {
        let Some(v) = number(p) else {
            return false;
        };
        match slot {
            Slot::Coord(a) => (self.p[a], self.seen) = (v, self.seen | 1 << a),
            Slot::Normal(a) => self.n[a] = v as f32,
            Slot::Rgb(a) => self.rgb[a] = colour(p),
            Slot::Intensity => self.intensity = v.clamp(0.0, 65535.0) as u16,
            Slot::Class => self.class = v.clamp(0.0, 255.0) as u8,
        }
        true
    }
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_property(&mut self, name: &str, p: Property) -> PropertyAccessResult {
        match slot(name) {
            Some(s) if self.set(s, &p) => PropertyAccessResult::Set,
            _ => PropertyAccessResult::Ignored,
        }
    }
}

fn open_parts(path: &Path) -> Result<(Reader<BufReader<File>>, ElementDef, Encoding, PlyHeader)> {
    let f = File::open(path).map_err(|e| Error::io(Io::Open, path, e))?;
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
                        .map_err(|e| Error::io(Io::Read, path, e))?;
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
    /// Binary vertices of scalars only: the record size and each property's slot, decoded in
    /// bulk by [`ply_binary`] instead of one property at a time.
    fixed: Option<(usize, Vec<Option<Slot>>)>,
    buf: Vec<u8>,
}

impl PlyReader {
    /// Opens `path` at its first vertex.
    pub fn open(path: &Path) -> Result<PlyReader> {
        let (reader, def, encoding, info) = open_parts(path)?;
        let fixed = match encoding {
            Encoding::Ascii => None,
            _ => ply_binary::fixed_size(&def)
                .map(|n| (n, def.properties.keys().map(|k| slot(k)).collect())),
        };
        Ok(PlyReader {
            path: path.to_path_buf(),
            reader,
            def,
            encoding,
            info,
            parser: Parser::new(),
            index: 0,
            line: String::new(),
            fixed,
            buf: Vec::new(),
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
                    .map_err(|e| Error::io(Io::Read, &self.path, e))?;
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

impl PlyReader {
    /// Up to `max` vertices of a fixed-size binary layout, decoded from one read.
    fn next_vertices(
        &mut self,
        max: usize,
        size: usize,
        slots: &[Option<Slot>],
    ) -> Result<Vec<Vertex>> {
        use std::io::Read;
        let n = (max as u64).min(self.info.count - self.index) as usize;
        self.buf.clear();
        let want = (n * size) as u64;
        (&mut self.reader.get_mut())
            .take(want)
            .read_to_end(&mut self.buf)
            .map_err(|e| Error::io(Io::Read, &self.path, e))?;
        let big = matches!(self.encoding, Encoding::BinaryBigEndian);
        let mut out = Vec::with_capacity(n);
        for rec in self.buf.chunks_exact(size.max(1)).take(n) {
            let mut v = Vertex::default();
            ply_binary::record(rec, &self.def, big, |i, f| {
                if let (Some(s), ply_binary::Field::Scalar(p)) = (slots[i], f) {
                    v.set(s, &p);
                }
            });
            out.push(v);
        }
        if (self.buf.len() as u64) < want {
            let at = self.index + out.len() as u64;
            return Err(Error::input_at(
                &self.path,
                format!("vertex {at}"),
                format!(
                    "cannot read vertex {at} of the {} the header announces (end of file); the file is truncated or its vertex count is wrong",
                    self.info.count
                ),
            ));
        }
        Ok(out)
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
        let mut bulk = match self.fixed.take() {
            Some((size, slots)) => {
                let r = self.next_vertices(max, size, &slots);
                self.fixed = Some((size, slots));
                r?.into_iter()
            }
            None => Vec::new().into_iter(),
        };
        while out.len() < max && self.index < self.info.count {
            let v = match bulk.next() {
                Some(v) => v,
                None => self.next_vertex()?,
            };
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A point as read: position, attributes (as text) and normal.
    type Got = (f64, f64, f64, String, [f32; 3]);
    /// A vertex as written: one field per property of the test header.
    type Row = (f64, f32, i32, [f32; 3], u16, u8, f32, u8, i8, i16);

    /// Everything a reader gives, batch by batch.
    fn read_all(path: &Path, batch: usize) -> Result<Vec<Got>> {
        let mut r = PlyReader::open(path)?;
        let mut b = Batch::default();
        let mut out = Vec::new();
        while r.read(batch, &mut b)? > 0 {
            for k in 0..b.len() {
                let n = b.normals.get(k).copied().unwrap_or_default();
                out.push((b.x[k], b.y[k], b.z[k], format!("{:?}", b.attrs[k]), n));
            }
        }
        Ok(out)
    }

    /// The bulk binary path (both byte orders) gives exactly what the ASCII path gives, for
    /// every property type it maps, and a short file is an error at the first missing vertex.
    #[test]
    fn binary_vertices_read_like_ascii() {
        let head = |enc: &str| {
            format!(
                "ply\nformat {enc} 1.0\nelement vertex 5\nproperty double x\nproperty float y\n\
                 property int z\nproperty float nx\nproperty float ny\nproperty float nz\n\
                 property ushort intensity\nproperty uchar red\nproperty float green\n\
                 property uchar blue\nproperty char classification\nproperty short other\n\
                 element face 0\nproperty list uchar int vertex_indices\nend_header\n"
            )
        };
        let rows: Vec<Row> = (0..5)
            .map(|i| {
                (
                    700000.25 + i as f64,
                    6.25e6 - i as f32 * 2.0,
                    40 + i,
                    [
                        0.0,
                        if i == 2 { 0.0 } else { 0.6 },
                        if i == 2 { 0.0 } else { 0.8 },
                    ],
                    1000 * i as u16,
                    10 * i as u8,
                    0.25 * i as f32,
                    255,
                    i as i8 + 1,
                    -7,
                )
            })
            .collect();
        let mut ascii = head("ascii");
        for r in &rows {
            ascii += &format!(
                "{} {} {} {} {} {} {} {} {} {} {} {}\n",
                r.0, r.1, r.2, r.3[0], r.3[1], r.3[2], r.4, r.5, r.6, r.7, r.8, r.9
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ply");
        std::fs::write(&a, &ascii).unwrap();
        let want = read_all(&a, 2).unwrap();
        assert_eq!(want.len(), 5);
        for big in [false, true] {
            let mut b = head(if big {
                "binary_big_endian"
            } else {
                "binary_little_endian"
            })
            .into_bytes();
            macro_rules! put {
                ($v:expr) => {
                    b.extend_from_slice(&if big {
                        $v.to_be_bytes()
                    } else {
                        $v.to_le_bytes()
                    })
                };
            }
            for r in &rows {
                put!(r.0);
                put!(r.1);
                put!(r.2);
                for c in r.3 {
                    put!(c);
                }
                put!(r.4);
                put!(r.5);
                put!(r.6);
                put!(r.7);
                put!(r.8);
                put!(r.9);
            }
            let p = dir.path().join("b.ply");
            std::fs::write(&p, &b).unwrap();
            assert_eq!(read_all(&p, 2).unwrap(), want, "big endian: {big}");
            assert_eq!(read_all(&p, 1 << 16).unwrap(), want, "big endian: {big}");
            std::fs::write(&p, &b[..b.len() - 3]).unwrap();
            let e = read_all(&p, 2).unwrap_err().to_string();
            assert!(e.contains("vertex 4") && e.contains("truncated"), "{e}");
        }
    }
}
