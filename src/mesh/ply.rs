//! Binary PLY mesh output (and a reader for the files this module writes).
//!
//! Vertices are written as `double` so world coordinates (hundreds of kilometres) keep
//! millimetres; an optional `float density` property carries the sampling density, as
//! PoissonRecon's `--density` does. Faces are `list uchar int vertex_indices`.

use super::Mesh;
use std::io::{self, BufRead, Read, Write};

/// Writes `mesh` as binary little-endian PLY.
pub fn write(mut w: impl Write, mesh: &Mesh, comment: &str) -> io::Result<()> {
    let mut head = String::from("ply\nformat binary_little_endian 1.0\n");
    for line in comment.lines() {
        head.push_str(&format!("comment {line}\n"));
    }
    head.push_str(&format!(
        "element vertex {}\nproperty double x\nproperty double y\nproperty double z\n",
        mesh.vertices.len()
    ));
    if mesh.density.is_some() {
        head.push_str("property float density\n");
    }
    head.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.faces.len()
    ));
    w.write_all(head.as_bytes())?;
    let mut buf = Vec::with_capacity(1 << 16);
    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v {
            buf.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(d) = &mesh.density {
            buf.extend_from_slice(&d[i].to_le_bytes());
        }
        if buf.len() > 60_000 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    for f in &mesh.faces {
        buf.push(3);
        for i in f {
            buf.extend_from_slice(&(*i as i32).to_le_bytes());
        }
        if buf.len() > 60_000 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)
}

/// zstd's frame magic (RFC 8878 §3.1.1), little-endian.
const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];

/// zstd level of intermediate meshes: about 2.8× smaller than plain PLY at several hundred
/// MB/s (measured on the synthetic city; higher levels gain under 5% for several times the time).
const ZSTD_LEVEL: i32 = 3;

/// [`write`] into a zstd stream: the build's intermediate meshes (`*.ply.zst`), which
/// [`read`] reads back transparently.
pub fn write_zst(mesh: &Mesh, comment: &str) -> io::Result<Vec<u8>> {
    let mut e = zstd::Encoder::new(Vec::new(), ZSTD_LEVEL)?;
    write(&mut e, mesh, comment)?;
    e.finish()
}

/// Reads a mesh written by [`write`], plain or zstd-compressed ([`write_zst`]).
pub fn read(r: impl Read) -> io::Result<Mesh> {
    let mut r = io::BufReader::new(r);
    if r.fill_buf()?.starts_with(&ZSTD_MAGIC) {
        return read_plain(io::BufReader::new(zstd::Decoder::with_buffer(r)?));
    }
    read_plain(r)
}

fn read_plain(mut r: impl BufRead) -> io::Result<Mesh> {
    let bad = |m: &str| io::Error::new(io::ErrorKind::InvalidData, m.to_string());
    let (mut nv, mut nf, mut density) = (0usize, 0usize, false);
    loop {
        let mut line = String::new();
        if r.read_line(&mut line)? == 0 {
            return Err(bad("PLY header has no end_header"));
        }
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.as_slice() {
            ["end_header"] => break,
            ["element", "vertex", n] => nv = n.parse().map_err(|_| bad("bad vertex count"))?,
            ["element", "face", n] => nf = n.parse().map_err(|_| bad("bad face count"))?,
            ["property", "float", "density"] => density = true,
            _ => {}
        }
    }
    // The header's counts are not trusted for allocation (a damaged or hostile header may claim
    // 10^19 elements): reserve at most a million, then grow as the data really arrives.
    let (cv, cf) = (nv.min(1 << 20), nf.min(1 << 20));
    let mut mesh = Mesh {
        vertices: Vec::with_capacity(cv),
        faces: Vec::with_capacity(cf),
        density: density.then(|| Vec::with_capacity(cv)),
    };
    let mut b8 = [0u8; 8];
    let mut b4 = [0u8; 4];
    for _ in 0..nv {
        let mut v = [0.0; 3];
        for c in &mut v {
            r.read_exact(&mut b8)?;
            *c = f64::from_le_bytes(b8);
        }
        mesh.vertices.push(v);
        if let Some(d) = &mut mesh.density {
            r.read_exact(&mut b4)?;
            d.push(f32::from_le_bytes(b4));
        }
    }
    for _ in 0..nf {
        let mut n = [0u8; 1];
        r.read_exact(&mut n)?;
        if n[0] != 3 {
            return Err(bad("only triangles are supported"));
        }
        let mut f = [0u32; 3];
        for i in &mut f {
            r.read_exact(&mut b4)?;
            *i = i32::from_le_bytes(b4) as u32;
            if *i as usize >= nv {
                return Err(bad("face index out of range"));
            }
        }
        mesh.faces.push(f);
    }
    Ok(mesh)
}

/// Reads any triangle-mesh PLY (ASCII or binary; `float` or `double` vertices; any integer
/// face-index list, polygons fanned into triangles) through ply-rs-bw. citytile's own files
/// take the fast path of [`read`].
pub fn read_any(path: &std::path::Path) -> io::Result<Mesh> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};
    let bytes = std::fs::read(path)?;
    if let Ok(m) = read(&bytes[..]) {
        return Ok(m);
    }
    let bad = |m: String| io::Error::new(io::ErrorKind::InvalidData, m);
    if let Some(m) = read_binary(&bytes)? {
        return Ok(m);
    }
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut &bytes[..])
        .map_err(|e| bad(format!("not a readable PLY: {e}")))?;
    let scalar = |p: Option<&Property>| crate::ply_binary::number(p?);
    let verts = ply
        .payload
        .get("vertex")
        .ok_or_else(|| bad("no `vertex` element".into()))?;
    let mut mesh = Mesh::default();
    for (i, v) in verts.iter().enumerate() {
        let p: Option<[f64; 3]> = (|| {
            Some([
                scalar(v.get("x"))?,
                scalar(v.get("y"))?,
                scalar(v.get("z"))?,
            ])
        })();
        mesh.vertices
            .push(p.ok_or_else(|| bad(format!("vertex {i} has no numeric x, y, z")))?);
    }
    let n = mesh.vertices.len();
    for (i, f) in ply.payload.get("face").into_iter().flatten().enumerate() {
        let idx: Vec<i64> = match f.get("vertex_indices").or_else(|| f.get("vertex_index")) {
            Some(Property::ListInt(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            Some(Property::ListUInt(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            Some(Property::ListShort(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            Some(Property::ListUShort(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            Some(Property::ListUChar(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            Some(Property::ListChar(v)) => v.iter().map(|&x| i64::from(x)).collect(),
            _ => return Err(bad(format!("face {i} has no vertex_indices list"))),
        };
        fan(&idx, n, i, &mut mesh.faces)?;
    }
    Ok(mesh)
}

/// Faces of a polygon, fanned into triangles, checked against `n` vertices.
fn fan(idx: &[i64], n: usize, i: usize, out: &mut Vec<[u32; 3]>) -> io::Result<()> {
    if idx.iter().any(|&k| k < 0 || k as usize >= n) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("face {i} refers to a vertex beyond the {n} there are"),
        ));
    }
    for k in 1..idx.len().saturating_sub(1) {
        out.push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
    }
    Ok(())
}

/// A binary PLY decoded straight from its bytes ([`crate::ply_binary`]); `None` for ASCII
/// files, which take ply-rs-bw's reader.
fn read_binary(bytes: &[u8]) -> io::Result<Option<Mesh>> {
    use crate::ply_binary::{number, record, Field};
    use ply_rs_bw::parser::{Parser, Reader};
    use ply_rs_bw::ply::{DefaultElement, Encoding};
    let bad = |m: String| io::Error::new(io::ErrorKind::InvalidData, m);
    let mut reader = Reader::new(bytes);
    let header = Parser::<DefaultElement>::new()
        .read_header(&mut reader)
        .map_err(|e| bad(format!("not a readable PLY: {e}")))?;
    let big = match header.encoding {
        Encoding::Ascii => return Ok(None),
        Encoding::BinaryBigEndian => true,
        Encoding::BinaryLittleEndian => false,
    };
    let mut b = reader.into_inner();
    match (
        header.elements.get_index_of("vertex"),
        header.elements.get_index_of("face"),
    ) {
        (None, _) => return Err(bad("no `vertex` element".into())),
        (Some(v), Some(f)) if f < v => return Ok(None),
        _ => {}
    }
    let mut mesh = Mesh::default();
    let mut idx: Vec<i64> = Vec::new();
    for (name, def) in &header.elements {
        if def.properties.is_empty() {
            continue;
        }
        let prop = |n: &str| def.properties.get_index_of(n);
        let xyz = [prop("x"), prop("y"), prop("z")];
        let list = prop("vertex_indices").or_else(|| prop("vertex_index"));
        // Counts come from the header: grow as records really arrive.
        for i in 0..def.count {
            let (mut p, mut seen) = ([0.0; 3], 0u8);
            idx.clear();
            let mut listed = false;
            let used = record(b, def, big, |k, f| match (name.as_str(), f) {
                ("vertex", Field::Scalar(v)) => {
                    if let Some(a) = xyz.iter().position(|&j| j == Some(k)) {
                        if let Some(v) = number(&v) {
                            p[a] = v;
                            seen |= 1 << a;
                        }
                    }
                }
                ("face", f @ Field::List { count, .. }) if list == Some(k) => {
                    listed = (0..count).all(|j| f.index(j, big).map(|v| idx.push(v)).is_some());
                }
                _ => {}
            })
            .ok_or_else(|| bad(format!("{name} {i} of {} is cut short: the file is truncated or its header's counts are wrong", def.count)))?;
            b = &b[used..];
            match name.as_str() {
                "vertex" if seen != 7 => {
                    return Err(bad(format!("vertex {i} has no numeric x, y, z")))
                }
                "vertex" => mesh.vertices.push(p),
                "face" if !listed => {
                    return Err(bad(format!("face {i} has no vertex_indices list")))
                }
                "face" => fan(&idx, mesh.vertices.len(), i, &mut mesh.faces)?,
                _ => {}
            }
        }
    }
    Ok(Some(mesh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let m = Mesh {
            vertices: vec![
                [770000.125, 6280000.5, 3.25],
                [1.0, 2.0, 3.0],
                [4.0, 5.0, 6.0],
            ],
            faces: vec![[0, 1, 2]],
            density: Some(vec![1.5, 2.5, 3.5]),
        };
        let mut buf = Vec::new();
        write(&mut buf, &m, "test\nsecond line").unwrap();
        assert_eq!(read(&buf[..]).unwrap(), m);
    }

    #[test]
    fn binary_reads_like_ascii() {
        // float vertices with an extra property, a comment element, a quad and a triangle
        // with uint indices after a scalar face property.
        let verts = [
            [0.5f32, 0.0, 1.0],
            [1.0, 0.25, 0.0],
            [1.0, 1.0, -3.0],
            [0.0, 1.0, 0.0],
        ];
        let head = |enc: &str| {
            format!(
                "ply\nformat {enc} 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
                 property float z\nproperty uchar red\nelement junk 1\nproperty short j\n\
                 element face 2\nproperty uchar flag\nproperty list uchar uint vertex_indices\n\
                 end_header\n"
            )
        };
        let mut ascii = head("ascii");
        for v in verts {
            ascii += &format!("{} {} {} 200\n", v[0], v[1], v[2]);
        }
        ascii += "-4\n1 4 0 1 2 3\n0 3 3 2 1\n";
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.ply");
        std::fs::write(&a, &ascii).unwrap();
        let want = read_any(&a).unwrap();
        assert_eq!(want.faces, vec![[0, 1, 2], [0, 2, 3], [3, 2, 1]]);
        for big in [false, true] {
            let mut b = head(if big {
                "binary_big_endian"
            } else {
                "binary_little_endian"
            })
            .into_bytes();
            let put = |b: &mut Vec<u8>, le: &[u8], be: &[u8]| {
                b.extend_from_slice(if big { be } else { le })
            };
            for v in verts {
                for c in v {
                    put(&mut b, &c.to_le_bytes(), &c.to_be_bytes());
                }
                b.push(200);
            }
            put(&mut b, &(-4i16).to_le_bytes(), &(-4i16).to_be_bytes());
            for f in [&[0u32, 1, 2, 3][..], &[3, 2, 1]] {
                b.extend_from_slice(&[1, f.len() as u8]);
                for i in f {
                    put(&mut b, &i.to_le_bytes(), &i.to_be_bytes());
                }
            }
            let p = dir.path().join("b.ply");
            std::fs::write(&p, &b).unwrap();
            let got = read_any(&p).unwrap();
            assert_eq!(got.vertices, want.vertices, "big endian: {big}");
            assert_eq!(got.faces, want.faces, "big endian: {big}");
            // Cut short anywhere in the data: an error naming the element, never a panic.
            let body = head("binary_little_endian").len();
            for cut in [body + 3, body + 40, b.len() - 1] {
                std::fs::write(&p, &b[..cut]).unwrap();
                let e = read_any(&p).unwrap_err().to_string();
                assert!(e.contains("cut short"), "{cut}: {e}");
            }
        }
    }

    #[test]
    fn reads_other_tools_ply() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("quad.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
        )
        .unwrap();
        let m = read_any(&p).unwrap();
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n3 0 0 5\n",
        )
        .unwrap();
        let e = read_any(&p).unwrap_err().to_string();
        assert!(e.contains("face 0 refers to a vertex beyond the 1"), "{e}");
    }
}
