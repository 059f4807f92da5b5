//! Triangle meshes read back from GLB files and 3D Tiles tilesets, for `citytile eval`.
//!
//! A GLB gives every triangle primitive of its default scene with the node transforms applied,
//! turned from glTF's Y-up to Z-up (glTF 2.0 §3.4; 3D Tiles 1.1 §6.8.1 applies the same turn):
//! glTF (x, y, z) becomes (x, −z, y). Positions may be f32 or the integer types of
//! `KHR_mesh_quantization` (normalized or not). A tileset gives its leaves' content (tiles
//! without children: the full resolution), in the tileset's local frame (the root transform to
//! ECEF is not applied) plus `extras.frame_origin` where citytile wrote it, which puts
//! citytile's tilesets back in the working CRS. Tiles meet along their borders with vertices
//! equal up to f32 rounding, so vertices on a GLB's open border are welded to those of the
//! others within [`WELD`] m; vertices inside a GLB are kept as they are.

use crate::mesh::Mesh;
use std::collections::HashMap;
use std::io;
use std::path::Path;

/// Border vertices of two GLBs closer than this (m, along every axis) are one vertex: citytile
/// stores node translations as f32, which moves a vertex 2 km from the frame origin by up to
/// 1.2e-4 m, differently in each tile. The nearest candidate wins, so two distinct border
/// vertices closer than this within one tile still weld to their own counterparts.
pub const WELD: f64 = 1e-3;

fn bad(path: &Path, m: impl std::fmt::Display) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidData,
        format!("{}: {m}", path.display()),
    )
}

/// Reads every triangle of the GLB at `path` (Z-up, node transforms applied) but a citytile
/// skirt's ([`crate::glb::SKIRT_EXTRAS_KEY`]) and its vegetation layer's
/// ([`crate::glb::LAYER_EXTRAS_KEY`]): the surface.
pub fn read_glb(path: &Path) -> io::Result<Mesh> {
    let bytes = std::fs::read(path)?;
    glb_mesh(path, &bytes)
}

/// 4×4 column-major product `a · b`.
fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    std::array::from_fn(|c| std::array::from_fn(|r| (0..4).map(|k| a[k][r] * b[c][k]).sum()))
}

fn glb_mesh(path: &Path, bytes: &[u8]) -> io::Result<Mesh> {
    // `KHR_draco_mesh_compression` ([`crate::glb::draco`]): decoded to plain buffers first.
    let plain = crate::glb::draco::decompress(bytes).map_err(|e| bad(path, e))?;
    let bytes = plain.as_slice();
    // Without validation: the `gltf` crate does not know KHR_mesh_quantization; every index
    // and range used below is checked here instead.
    let doc = gltf::Gltf::from_slice_without_validation(bytes)
        .map_err(|e| bad(path, format!("not a GLB: {e}")))?;
    let blob = doc.blob.as_deref().unwrap_or_default();
    let scene = doc
        .default_scene()
        .or_else(|| doc.scenes().next())
        .ok_or_else(|| bad(path, "the GLB has no scene"))?;
    let mut mesh = Mesh::default();
    let mut skirted = false;
    let identity: [[f64; 4]; 4] =
        std::array::from_fn(|c| std::array::from_fn(|r| f64::from(u8::from(c == r))));
    let mut stack: Vec<(gltf::Node, [[f64; 4]; 4], usize)> =
        scene.nodes().map(|n| (n, identity, 0)).collect();
    while let Some((node, parent, depth)) = stack.pop() {
        if depth > 64 {
            return Err(bad(path, "node hierarchy deeper than 64 (a cycle?)"));
        }
        let local = node.transform().matrix().map(|c| c.map(f64::from));
        let m = mul(&parent, &local);
        if let Some(gm) = node.mesh() {
            for prim in gm.primitives() {
                let extras = prim
                    .extras()
                    .as_ref()
                    .and_then(|r| serde_json::from_str::<serde_json::Value>(r.get()).ok());
                // citytile's vegetation layer (`crate::glb::LAYER_EXTRAS_KEY`) is not surface.
                let layer = extras
                    .as_ref()
                    .is_some_and(|v| v[crate::glb::LAYER_EXTRAS_KEY].is_string());
                if prim.mode() != gltf::mesh::Mode::Triangles || layer {
                    continue;
                }
                let pos = prim
                    .get(&gltf::Semantic::Positions)
                    .ok_or_else(|| bad(path, "a primitive has no POSITION"))?;
                let p = read_accessor(path, &pos, blob, 3)?;
                let base = mesh.vertices.len() as u32;
                for v in p.chunks_exact(3) {
                    let w: [f64; 3] = std::array::from_fn(|r| {
                        m[0][r] * v[0] + m[1][r] * v[1] + m[2][r] * v[2] + m[3][r]
                    });
                    mesh.vertices.push([w[0], -w[2], w[1]]);
                }
                let n = (p.len() / 3) as u32;
                let idx: Vec<u32> = match prim.indices() {
                    Some(a) => read_accessor(path, &a, blob, 1)?
                        .into_iter()
                        .map(|i| i as u32)
                        .collect(),
                    None => (0..n).collect(),
                };
                // A citytile skirt (the last triangles, `crate::glb::SKIRT_EXTRAS_KEY`) is not
                // surface.
                let skirt = extras
                    .as_ref()
                    .and_then(|v| v[crate::glb::SKIRT_EXTRAS_KEY].as_u64())
                    .unwrap_or(0) as usize;
                let surface = (idx.len() / 3)
                    .checked_sub(skirt)
                    .ok_or_else(|| bad(path, "the skirt has more triangles than the primitive"))?;
                skirted |= skirt > 0;
                for t in idx.chunks_exact(3).take(surface) {
                    if t.iter().any(|&i| i >= n) {
                        return Err(bad(path, "a triangle index is out of range"));
                    }
                    mesh.faces.push([base + t[0], base + t[1], base + t[2]]);
                }
            }
        }
        stack.extend(node.children().map(|c| (c, m, depth + 1)));
    }
    if skirted {
        // The skirt's own vertices.
        mesh.compact();
    }
    Ok(mesh)
}

/// The values of an accessor with `dims` components (dequantized as glTF 2.0 §3.11 says for
/// normalized integers), from the GLB's BIN chunk.
fn read_accessor(
    path: &Path,
    a: &gltf::Accessor,
    blob: &[u8],
    dims: usize,
) -> io::Result<Vec<f64>> {
    use gltf::accessor::DataType as D;
    if a.dimensions().multiplicity() != dims {
        return Err(bad(
            path,
            format!("accessor {} has the wrong shape", a.index()),
        ));
    }
    let view = a
        .view()
        .ok_or_else(|| bad(path, format!("accessor {} has no buffer view", a.index())))?;
    if !matches!(view.buffer().source(), gltf::buffer::Source::Bin) {
        return Err(bad(
            path,
            "only GLB with its BIN chunk is supported (no external buffers)",
        ));
    }
    let size = a.data_type().size();
    let stride = view.stride().unwrap_or(size * dims);
    let start = view.offset() + a.offset();
    let count = a.count();
    let end = match count {
        0 => start,
        c => start + (c - 1) * stride + size * dims,
    };
    if end > view.offset() + view.length() || end > blob.len() {
        return Err(bad(
            path,
            format!("accessor {} runs past its buffer", a.index()),
        ));
    }
    let norm = a.normalized();
    let mut out = Vec::with_capacity(count * dims);
    for i in 0..count {
        for k in 0..dims {
            let at = start + i * stride + k * size;
            let b = &blob[at..at + size];
            let v = match a.data_type() {
                D::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                D::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                D::U16 => {
                    let v = f64::from(u16::from_le_bytes([b[0], b[1]]));
                    if norm {
                        v / 65535.0
                    } else {
                        v
                    }
                }
                D::I16 => {
                    let v = f64::from(i16::from_le_bytes([b[0], b[1]]));
                    if norm {
                        (v / 32767.0).max(-1.0)
                    } else {
                        v
                    }
                }
                D::U8 => {
                    let v = f64::from(b[0]);
                    if norm {
                        v / 255.0
                    } else {
                        v
                    }
                }
                D::I8 => {
                    let v = f64::from(b[0] as i8);
                    if norm {
                        (v / 127.0).max(-1.0)
                    } else {
                        v
                    }
                }
            };
            out.push(v);
        }
    }
    Ok(out)
}

/// Reads the leaves of the 3D Tiles tileset at `path` as one mesh (see the module notes).
pub fn read_tileset(path: &Path) -> io::Result<Mesh> {
    let text = std::fs::read(path)?;
    let json: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| bad(path, format!("not JSON: {e}")))?;
    let root = json
        .get("root")
        .ok_or_else(|| bad(path, "no `root` tile: not a 3D Tiles tileset"))?;
    let origin: [f64; 3] = match json["extras"]["frame_origin"].as_array() {
        Some(a) if a.len() == 3 => std::array::from_fn(|k| a[k].as_f64().unwrap_or(0.0)),
        _ => [0.0; 3],
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut leaves: Vec<String> = Vec::new();
    let mut stack = vec![root];
    while let Some(t) = stack.pop() {
        let kids = t["children"].as_array().map(Vec::as_slice).unwrap_or(&[]);
        if kids.is_empty() {
            let uris = std::iter::once(&t["content"])
                .chain(t["contents"].as_array().into_iter().flatten())
                .filter_map(|c| c["uri"].as_str().or_else(|| c["url"].as_str()));
            leaves.extend(uris.map(str::to_string));
        }
        stack.extend(kids.iter().rev());
    }
    if leaves.is_empty() {
        return Err(bad(path, "the tileset has no leaf content"));
    }
    leaves.sort();
    leaves.dedup();
    let mut out = Mesh::default();
    let mut weld: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for uri in &leaves {
        if uri.contains("://") || !uri.ends_with(".glb") {
            return Err(bad(
                path,
                format!("content `{uri}`: only local .glb content is read"),
            ));
        }
        let p = dir.join(uri);
        let mut m = read_glb(&p).map_err(|e| bad(&p, e))?;
        for v in &mut m.vertices {
            for k in 0..3 {
                v[k] += origin[k];
            }
        }
        append_welded(&mut out, &m, &mut weld);
    }
    Ok(out)
}

/// Appends `m` to `out`, merging each of its open-border vertices with a border vertex already
/// in `out` within [`WELD`], the nearest (cells of that size; the 27 around a vertex are
/// searched).
fn append_welded(out: &mut Mesh, m: &Mesh, weld: &mut HashMap<[i64; 3], Vec<u32>>) {
    let mut uses: HashMap<(u32, u32), u32> = HashMap::new();
    for f in &m.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut border = vec![false; m.vertices.len()];
    for (&(a, b), &n) in &uses {
        if n == 1 {
            border[a as usize] = true;
            border[b as usize] = true;
        }
    }
    let cell = |v: &[f64; 3]| v.map(|c| (c / WELD).floor() as i64);
    let mut map = Vec::with_capacity(m.vertices.len());
    let mut new_border = Vec::new();
    for (i, v) in m.vertices.iter().enumerate() {
        let found = border[i]
            .then(|| {
                let c = cell(v);
                let d2 = |j: u32| {
                    let w = out.vertices[j as usize];
                    (0..3).map(|k| (w[k] - v[k]).powi(2)).sum::<f64>()
                };
                (0..27)
                    .filter_map(|n| {
                        let key = [c[0] + n % 3 - 1, c[1] + n / 3 % 3 - 1, c[2] + n / 9 - 1];
                        weld.get(&key)
                    })
                    .flatten()
                    .copied()
                    .filter(|&j| {
                        let w = out.vertices[j as usize];
                        (0..3).all(|k| (w[k] - v[k]).abs() <= WELD)
                    })
                    .min_by(|&i, &j| d2(i).total_cmp(&d2(j)).then(i.cmp(&j)))
            })
            .flatten();
        map.push(found.unwrap_or_else(|| {
            out.vertices.push(*v);
            let j = out.vertices.len() as u32 - 1;
            if border[i] {
                new_border.push(j);
            }
            j
        }));
    }
    // This GLB's own border vertices join the weld only after it is appended, so a GLB never
    // welds to itself.
    for j in new_border {
        let key = cell(&out.vertices[j as usize]);
        weld.entry(key).or_default().push(j);
    }
    out.faces
        .extend(m.faces.iter().map(|f| f.map(|v| map[v as usize])));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A GLB from citytile's writer reads back to the same mesh (within f32 rounding), plain
    /// and quantized, and two tiles meeting on a border weld into one open-bordered sheet.
    #[test]
    fn glb_round_trip_and_weld() {
        let sheet = |x0: f64| {
            let mut m = Mesh::default();
            for j in 0..3 {
                for i in 0..3 {
                    m.vertices.push([
                        x0 + f64::from(i) * 0.7,
                        1000.0 + f64::from(j) * 0.7,
                        3.0 + 0.1 * (x0 + f64::from(i) * 0.7) * f64::from(j),
                    ]);
                }
            }
            for j in 0..2u32 {
                for i in 0..2u32 {
                    let v = j * 3 + i;
                    m.faces.push([v, v + 1, v + 3]);
                    m.faces.push([v + 1, v + 4, v + 3]);
                }
            }
            m
        };
        let a = sheet(0.0);
        for quantum in [None, Some(1.0 / 1024.0)] {
            let bytes =
                crate::glb::write_glb(&a, [0.7, 1000.7, 3.0], [0.0, 10.0], quantum).unwrap();
            let back = glb_mesh(Path::new("a.glb"), &bytes).unwrap();
            assert_eq!(back.faces, a.faces);
            // f32 node translation near 1000 m: a few 1e-5 m.
            let tol = quantum.unwrap_or(1e-4);
            for (v, w) in a.vertices.iter().zip(&back.vertices) {
                assert!((0..3).all(|k| (v[k] - w[k]).abs() <= tol), "{v:?} {w:?}");
            }
        }
        // With a skirt: read back without it (faces and vertices), as the surface alone.
        let planes = [[0.0, 1.4], [1000.0, 1001.4]];
        let skirt = crate::skirts::skirt(&a, planes, 0.5);
        assert!(!skirt.faces.is_empty());
        let mut skirted = a.clone();
        skirted.append(&skirt);
        let bytes = crate::glb::write_glb_skirted(
            &skirted,
            skirt.faces.len(),
            [0.7, 1000.7, 3.0],
            [0.0, 10.0],
            None,
            None,
        )
        .unwrap();
        let back = glb_mesh(Path::new("a.glb"), &bytes).unwrap();
        assert_eq!(back.faces, a.faces);
        assert_eq!(back.vertices.len(), a.vertices.len());
        // The second sheet starts where the first ends (x = 1.4), off by f32-sized errors.
        let mut b = sheet(1.4);
        for v in &mut b.vertices {
            v[0] += 1.2e-4;
        }
        let mut out = Mesh::default();
        let mut weld = HashMap::new();
        append_welded(&mut out, &a, &mut weld);
        append_welded(&mut out, &b, &mut weld);
        assert_eq!(out.vertices.len(), 15);
        let t = out.topology();
        assert_eq!((t.boundary_edges, t.components), (12, 1));
    }
}
