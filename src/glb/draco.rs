//! `KHR_draco_mesh_compression` for citytile's GLBs: [`compress`] rewrites every triangle
//! primitive of a GLB as a Draco stream, [`decompress`] turns them back into plain buffers
//! (for `citytile eval` and the tests).
//!
//! Integer attributes keep their type and are coded losslessly (parallelogram prediction and
//! entropy coding; Draco bitstream 2.2, "sequential integer attribute decoding"): a client
//! decodes exactly the 16-bit positions and the colours of the quantized GLB
//! (`KHR_mesh_quantization`, [`super`] with a quantum), so vertices that neighbouring nodes of
//! a level share still dequantize to the same f32 bits and the seams stay exact. Normals go
//! through Draco's octahedral coding at [`NORMAL_BITS`] (finer than the 8-bit normals it
//! replaces, and a normal always decodes to the same value, so shared border normals stay
//! equal); float attributes (the vegetation layer's positions) are quantized at
//! [`FLOAT_BITS`] over their extent. Draco reorders vertices and faces (EdgeBreaker), which
//! no consumer relies on.
//!
//! The coder is `draco-core`, a pure-Rust port of Google's Draco whose streams are
//! byte-identical to Draco 1.5.7's; it is deterministic, so the output is too.

use draco_core::{
    DataType, DecoderBuffer, EncoderBuffer, EncoderOptions, FaceIndex, GeometryAttributeType,
    Mesh as DracoMesh, MeshDecoder, MeshEncoder, PointAttribute, PointIndex,
};
use serde_json::{json, Value};

/// The extension's name.
pub const EXTENSION: &str = "KHR_draco_mesh_compression";

/// Draco's encoding speed (0 smallest … 10 fastest) used for citytile's tiles: on the
/// example's leaves, 0 gives the smallest files at about 0.4 s per 180k-triangle leaf.
pub const SPEED: i32 = 0;

/// Bump when [`compress`] writes other bytes for the same GLB: GLB names digest it.
pub const VERSION: u32 = 2;

/// Octahedral quantization bits of normals (Draco's normal coding): 0.2° steps.
const NORMAL_BITS: i32 = 10;

/// Quantization bits of float attributes over their extent (the vegetation layer's
/// positions, texture coordinates): 2.5 cm over a 1.6 km parent node.
const FLOAT_BITS: i32 = 16;

/// A GLB split into its JSON and its binary chunk (glTF 2.0 §4.4).
struct Glb {
    json: Value,
    bin: Vec<u8>,
}

fn split(glb: &[u8]) -> Result<Glb, String> {
    let word = |at: usize| -> Result<usize, String> {
        glb.get(at..at + 4)
            .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
            .ok_or_else(|| format!("truncated GLB (no word at byte {at})"))
    };
    if glb.get(0..4) != Some(b"glTF") {
        return Err("not a GLB (no glTF magic)".into());
    }
    let json_len = word(12)?;
    if glb.get(16..20) != Some(b"JSON") {
        return Err("the GLB's first chunk is not JSON".into());
    }
    let text = glb
        .get(20..20 + json_len)
        .ok_or("the GLB's JSON chunk runs past its end")?;
    let json: Value = serde_json::from_slice(text).map_err(|e| format!("GLB JSON: {e}"))?;
    let at = 20 + json_len;
    let bin = if glb.len() >= at + 8 {
        let n = word(at)?;
        glb.get(at + 8..at + 8 + n)
            .ok_or("the GLB's BIN chunk runs past its end")?
            .to_vec()
    } else {
        Vec::new()
    };
    Ok(Glb { json, bin })
}

fn join(mut g: Glb) -> Vec<u8> {
    while !g.bin.len().is_multiple_of(4) {
        g.bin.push(0);
    }
    if let Some(b) = g.json["buffers"].get_mut(0) {
        b["byteLength"] = json!(g.bin.len());
    }
    super::container(serde_json::to_vec(&g.json).expect("json"), &g.bin)
}

fn accessor_mut(json: &mut Value, i: u64) -> Result<&mut Value, String> {
    json.get_mut("accessors")
        .and_then(|a| a.get_mut(i as usize))
        .ok_or_else(|| format!("accessor {i} does not exist"))
}

/// Bytes of one component of a glTF component type, and Draco's data type for it.
fn component(ct: u64) -> Option<(usize, DataType)> {
    Some(match ct {
        5120 => (1, DataType::Int8),
        5121 => (1, DataType::Uint8),
        5122 => (2, DataType::Int16),
        5123 => (2, DataType::Uint16),
        5125 => (4, DataType::Uint32),
        5126 => (4, DataType::Float32),
        _ => return None,
    })
}

fn component_type(dt: DataType) -> Option<u64> {
    Some(match dt {
        DataType::Int8 => 5120,
        DataType::Uint8 => 5121,
        DataType::Int16 => 5122,
        DataType::Uint16 => 5123,
        DataType::Uint32 => 5125,
        DataType::Float32 => 5126,
        _ => return None,
    })
}

fn components(ty: &str) -> Option<usize> {
    Some(match ty {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        _ => return None,
    })
}

fn semantic(name: &str) -> GeometryAttributeType {
    match name {
        "POSITION" => GeometryAttributeType::Position,
        "NORMAL" => GeometryAttributeType::Normal,
        "COLOR_0" => GeometryAttributeType::Color,
        "TEXCOORD_0" => GeometryAttributeType::TexCoord,
        _ => GeometryAttributeType::Generic,
    }
}

/// The bytes of element `i` of accessor `a` (its bufferView's stride honoured).
fn element<'a>(g: &'a Glb, a: &Value, i: usize, size: usize) -> Result<&'a [u8], String> {
    let view =
        &g.json["bufferViews"][a["bufferView"].as_u64().ok_or("accessor without view")? as usize];
    if !view.is_object() {
        return Err("accessor names a bufferView that does not exist".into());
    }
    let stride = view["byteStride"].as_u64().map_or(size, |s| s as usize);
    let at = view["byteOffset"].as_u64().unwrap_or(0) as usize
        + a["byteOffset"].as_u64().unwrap_or(0) as usize
        + i * stride;
    g.bin
        .get(at..at + size)
        .ok_or_else(|| format!("accessor element {i} runs past the buffer"))
}

/// The bounds of the decoded positions of a Draco stream with f32 positions.
fn decoded_bounds(stream: &[u8]) -> Result<([f32; 3], [f32; 3]), String> {
    let mut mesh = DracoMesh::new();
    MeshDecoder::new()
        .decode(&mut DecoderBuffer::new(stream), &mut mesh)
        .map_err(|e| format!("Draco decoding: {e}"))?;
    let att = mesh
        .named_attribute(GeometryAttributeType::Position)
        .ok_or("no positions")?;
    let v = att.read_f32s(mesh.num_points(), 3);
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in v.chunks_exact(3) {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    Ok((lo, hi))
}

/// Rewrites every primitive of `glb` whose positions are integers as a Draco stream
/// (`KHR_draco_mesh_compression`, required), at Draco encoding speed `speed`. The JSON keeps
/// each accessor's type, count, bounds and normalization; their data is in the stream only.
pub fn compress(glb: &[u8], speed: i32) -> Result<Vec<u8>, String> {
    let mut g = split(glb)?;
    let mut dropped: Vec<usize> = Vec::new(); // bufferViews now inside a stream
    let mut streams: Vec<Vec<u8>> = Vec::new();
    let meshes = g.json["meshes"].as_array().cloned().unwrap_or_default();
    for (mi, m) in meshes.iter().enumerate() {
        let prims = m["primitives"].as_array().cloned().unwrap_or_default();
        for (pi, p) in prims.iter().enumerate() {
            let Some(pos) = p["attributes"]["POSITION"].as_u64() else {
                continue;
            };
            if p["indices"].is_null() || p["mode"].as_u64().is_some_and(|m| m != 4) {
                continue;
            }
            let primitive = Primitive::read(&g, p, pos, &mut dropped)?;
            let ids = json!(primitive.ids);
            streams.push(primitive.encode(&mut g, p, pos, speed)?);
            g.json["meshes"][mi]["primitives"][pi]["extensions"][EXTENSION] =
                json!({ "bufferView": Value::Null, "attributes": ids });
        }
    }
    if streams.is_empty() {
        return Ok(glb.to_vec());
    }
    relayout(&mut g, &dropped, &streams)?;
    Ok(join(g))
}

/// A triangle primitive as a Draco mesh, with what its accessors need once it is encoded.
struct Primitive {
    mesh: DracoMesh,
    /// glTF attribute name → the Draco attribute's unique id.
    ids: serde_json::Map<String, Value>,
    /// Accessors whose decoded data become f32.
    floats: Vec<u64>,
    /// Draco attribute ids and their quantization bits.
    quantized: Vec<(i32, i32)>,
}

impl Primitive {
    /// Primitive `p` (POSITION accessor `pos`) read into a Draco mesh; the buffer views it
    /// read are added to `dropped`.
    fn read(g: &Glb, p: &Value, pos: u64, dropped: &mut Vec<usize>) -> Result<Primitive, String> {
        let n = g.json["accessors"][pos as usize]["count"]
            .as_u64()
            .unwrap_or(0) as usize;
        let mut mesh = DracoMesh::new();
        mesh.set_num_points(n);
        let mut ids = serde_json::Map::new();
        let mut floats = Vec::new(); // accessors whose decoded data become f32
        let mut quantized = Vec::new(); // Draco attribute ids and their quantization bits
        let attributes = p["attributes"].as_object().cloned().unwrap_or_default();
        for (name, ai) in &attributes {
            let a = g.json["accessors"][ai.as_u64().ok_or("attribute index")? as usize].clone();
            let ct = a["componentType"].as_u64().unwrap_or(0);
            let (size, dt) =
                component(ct).ok_or_else(|| format!("{name}: unsupported component type"))?;
            let k = components(a["type"].as_str().unwrap_or(""))
                .ok_or_else(|| format!("{name}: unsupported accessor type"))?;
            if a["count"].as_u64() != Some(n as u64) {
                return Err(format!("{name}: count differs from POSITION's"));
            }
            let normalized = a["normalized"].as_bool().unwrap_or(false);
            let mut att = PointAttribute::new();
            let bits = match (name.as_str(), ct, k) {
                // 8-bit normals become unit f32 for Draco's octahedral coding (10 bits,
                // finer than the 8-bit components); a normal always decodes to the same
                // value, so the normals neighbours share at a border stay equal.
                ("NORMAL", 5120, 3) if normalized => {
                    att.init(semantic(name), 3, DataType::Float32, false, n);
                    for i in 0..n {
                        let e = element(g, &a, i, 3)?;
                        let v = [0, 1, 2].map(|c| (f32::from(e[c] as i8) / 127.0).max(-1.0));
                        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                        let u = if l > 0.0 {
                            v.map(|c| c / l)
                        } else {
                            [0.0, 1.0, 0.0]
                        };
                        att.buffer_mut().write(i * 12, bytemuck::cast_slice(&u));
                    }
                    Some(NORMAL_BITS)
                }
                _ => {
                    att.init(semantic(name), k as u8, dt, normalized, n);
                    for i in 0..n {
                        let e = element(g, &a, i, size * k)?;
                        att.buffer_mut().write(i * size * k, e);
                    }
                    // Float data (the vegetation layer's positions and normals, texture
                    // coordinates) are quantized by Draco; integers stay exact.
                    (ct == 5126).then_some(match name.as_str() {
                        "NORMAL" => NORMAL_BITS,
                        _ => FLOAT_BITS,
                    })
                }
            };
            let id = mesh.add_attribute(att);
            if let Some(b) = bits {
                quantized.push((id, b));
                floats.push(ai.as_u64().unwrap_or(u64::MAX));
            }
            ids.insert(name.clone(), json!(mesh.attribute(id).unique_id()));
            dropped.extend(a["bufferView"].as_u64().map(|v| v as usize));
        }
        let ia = g.json["accessors"][p["indices"].as_u64().ok_or("indices")? as usize].clone();
        let (isize, _) =
            component(ia["componentType"].as_u64().unwrap_or(0)).ok_or("index type")?;
        let count = ia["count"].as_u64().unwrap_or(0) as usize;
        if !count.is_multiple_of(3) {
            return Err("index count is not a multiple of 3".into());
        }
        mesh.set_num_faces(count / 3);
        for f in 0..count / 3 {
            let mut face = [PointIndex(0); 3];
            for (c, slot) in face.iter_mut().enumerate() {
                let e = element(g, &ia, 3 * f + c, isize)?;
                let v = match isize {
                    1 => u32::from(e[0]),
                    2 => u32::from(u16::from_le_bytes([e[0], e[1]])),
                    _ => u32::from_le_bytes([e[0], e[1], e[2], e[3]]),
                };
                if v as usize >= n {
                    return Err(format!("index {v} out of range"));
                }
                *slot = PointIndex(v);
            }
            mesh.set_face(FaceIndex(f as u32), face);
        }
        dropped.extend(ia["bufferView"].as_u64().map(|v| v as usize));
        Ok(Primitive {
            mesh,
            ids,
            floats,
            quantized,
        })
    }

    /// Encodes the mesh at `speed` and rewrites primitive `p`'s accessors to describe the
    /// decoded data; the Draco stream.
    fn encode(self, g: &mut Glb, p: &Value, pos: u64, speed: i32) -> Result<Vec<u8>, String> {
        let Primitive {
            mesh,
            floats,
            quantized,
            ..
        } = self;
        let attributes = p["attributes"].as_object().cloned().unwrap_or_default();
        let mut options = EncoderOptions::new();
        for &(id, b) in &quantized {
            options.set_attribute_int(id, "quantization_bits", b);
        }
        options.set_global_int("encoding_speed", speed);
        options.set_global_int("decoding_speed", speed);
        let mut encoder = MeshEncoder::new();
        encoder.set_mesh(mesh);
        let mut out = EncoderBuffer::new();
        let info = encoder
            .encode_with_info(&options, &mut out)
            .map_err(|e| format!("Draco encoding: {e}"))?;
        // Quantized float positions decode up to a step off: POSITION's bounds (glTF 2.0
        // §5.1.1: required, and exact) are those of the decoded stream.
        let bounds = if floats.contains(&pos) {
            Some(decoded_bounds(out.data())?)
        } else {
            None
        };
        // The accessors describe the decoded data: Draco may split non-manifold vertices.
        for ai in attributes.values() {
            let a = accessor_mut(&mut g.json, ai.as_u64().unwrap_or(u64::MAX))?;
            let o = a.as_object_mut().ok_or("accessor")?;
            o.remove("bufferView");
            o.remove("byteOffset");
            o.insert("count".into(), json!(info.num_encoded_points));
            if floats.contains(&ai.as_u64().unwrap_or(u64::MAX)) {
                o.insert("componentType".into(), json!(5126));
                o.remove("normalized");
            }
            if let (Some((lo, hi)), true) = (bounds, ai.as_u64() == Some(pos)) {
                o.insert("min".into(), json!(lo));
                o.insert("max".into(), json!(hi));
            }
        }
        let ii = p["indices"].as_u64().unwrap_or(0) as usize;
        let o = accessor_mut(&mut g.json, ii as u64)?
            .as_object_mut()
            .ok_or("accessor")?;
        o.remove("bufferView");
        o.remove("byteOffset");
        o.insert("count".into(), json!(info.num_encoded_faces * 3));
        if info.num_encoded_points > u16::MAX as usize {
            o.insert("componentType".into(), json!(5125));
        }
        Ok(out.data().to_vec())
    }
}

/// The binary chunk laid out again: the views still used (images, the vegetation layer), in
/// order, then one view per Draco stream; every reference to a view renumbered, and the
/// extension listed as used and required.
fn relayout(g: &mut Glb, dropped: &[usize], streams: &[Vec<u8>]) -> Result<(), String> {
    let views = g.json["bufferViews"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let mut renumber = vec![None; views.len()];
    let mut bin = Vec::new();
    let mut kept = Vec::new();
    for (i, v) in views.iter().enumerate() {
        if dropped.contains(&i) {
            continue;
        }
        let off = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        let len = v["byteLength"].as_u64().unwrap_or(0) as usize;
        let bytes = g
            .bin
            .get(off..off + len)
            .ok_or("bufferView past the buffer")?;
        // 8-byte aligned: property tables' views must be (EXT_structural_metadata).
        while !bin.len().is_multiple_of(8) {
            bin.push(0);
        }
        let mut v = v.clone();
        v["byteOffset"] = json!(bin.len());
        bin.extend_from_slice(bytes);
        renumber[i] = Some(kept.len());
        kept.push(v);
    }
    let mut stream_views = Vec::new();
    for s in streams {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        stream_views.push(kept.len());
        kept.push(json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": s.len() }));
        bin.extend_from_slice(s);
    }
    for key in ["accessors", "images"] {
        for x in g
            .json
            .get_mut(key)
            .and_then(Value::as_array_mut)
            .into_iter()
            .flatten()
        {
            if let Some(v) = x["bufferView"].as_u64() {
                x["bufferView"] = json!(renumber[v as usize].ok_or("a dropped view is used")?);
            }
        }
    }
    // The property tables' views (EXT_structural_metadata).
    let tables = g.json["extensions"]["EXT_structural_metadata"]["propertyTables"].as_array_mut();
    for t in tables.into_iter().flatten() {
        let props = t["properties"]
            .as_object_mut()
            .into_iter()
            .flat_map(|p| p.values_mut());
        for prop in props {
            for key in ["values", "stringOffsets", "arrayOffsets"] {
                if let Some(v) = prop[key].as_u64() {
                    prop[key] = json!(renumber[v as usize].ok_or("a dropped view is used")?);
                }
            }
        }
    }
    let mut next = stream_views.into_iter();
    for m in g
        .json
        .get_mut("meshes")
        .and_then(Value::as_array_mut)
        .into_iter()
        .flatten()
    {
        for p in m["primitives"].as_array_mut().into_iter().flatten() {
            if p["extensions"][EXTENSION].is_object() {
                p["extensions"][EXTENSION]["bufferView"] = json!(next.next());
            }
        }
    }
    g.json["bufferViews"] = Value::Array(kept);
    g.bin = bin;
    for key in ["extensionsUsed", "extensionsRequired"] {
        let list = g.json[key].as_array().cloned().unwrap_or_default();
        let mut list: Vec<Value> = list.into_iter().filter(|e| e != EXTENSION).collect();
        list.push(json!(EXTENSION));
        g.json[key] = Value::Array(list);
    }
    Ok(())
}

/// Decodes every Draco primitive of `glb` into plain buffers (attributes padded to 4 bytes,
/// u32 indices) and drops the extension; a GLB without it comes back as it is.
pub fn decompress(glb: &[u8]) -> Result<Vec<u8>, String> {
    let mut g = split(glb)?;
    let used = g.json["extensionsUsed"]
        .as_array()
        .is_some_and(|l| l.iter().any(|e| e == EXTENSION));
    if !used {
        return Ok(glb.to_vec());
    }
    let mut bin = std::mem::take(&mut g.bin);
    let mut views = g.json["bufferViews"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    fn add(
        bin: &mut Vec<u8>,
        bytes: &[u8],
        stride: Option<usize>,
        views: &mut Vec<Value>,
    ) -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let mut v = json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len() });
        if let Some(s) = stride {
            v["byteStride"] = json!(s);
        }
        bin.extend_from_slice(bytes);
        views.push(v);
        views.len() - 1
    }
    let meshes = g.json["meshes"].as_array().cloned().unwrap_or_default();
    for (mi, m) in meshes.iter().enumerate() {
        let prims = m["primitives"].as_array().cloned().unwrap_or_default();
        for (pi, p) in prims.iter().enumerate() {
            let ext = &p["extensions"][EXTENSION];
            if !ext.is_object() {
                continue;
            }
            let vi = ext["bufferView"]
                .as_u64()
                .ok_or("Draco extension without a view")?;
            let view = views.get(vi as usize).ok_or("Draco view out of range")?;
            let off = view["byteOffset"].as_u64().unwrap_or(0) as usize;
            let len = view["byteLength"].as_u64().unwrap_or(0) as usize;
            let stream = bin
                .get(off..off + len)
                .ok_or("Draco view past the buffer")?
                .to_vec();
            let mut mesh = DracoMesh::new();
            MeshDecoder::new()
                .decode(&mut DecoderBuffer::new(&stream), &mut mesh)
                .map_err(|e| format!("Draco decoding: {e}"))?;
            let n = mesh.num_points();
            let attributes = ext["attributes"].as_object().cloned().unwrap_or_default();
            let mut decoded: Vec<(u64, Vec<u8>, usize, u64)> = Vec::new();
            for (name, uid) in &attributes {
                let att = mesh
                    .attribute_by_unique_id(uid.as_u64().ok_or("attribute id")? as u32)
                    .ok_or_else(|| format!("{name}: not in the Draco stream"))?;
                let ct = component_type(att.data_type())
                    .ok_or_else(|| format!("{name}: unsupported Draco data type"))?;
                let size = component(ct).expect("known").0 * usize::from(att.num_components());
                let stride = size.next_multiple_of(4);
                let mut out = vec![0u8; n * stride];
                for i in 0..n {
                    let v = att.mapped_index(PointIndex(i as u32)).0 as usize;
                    att.buffer()
                        .read(v * size, &mut out[i * stride..i * stride + size]);
                }
                let ai = p["attributes"][name].as_u64().ok_or("attribute accessor")?;
                decoded.push((ai, out, stride, ct));
            }
            for (ai, out, stride, ct) in decoded {
                let v = add(&mut bin, &out, Some(stride), &mut views);
                let a = accessor_mut(&mut g.json, ai)?;
                a["bufferView"] = json!(v);
                a["count"] = json!(n);
                a["componentType"] = json!(ct);
            }
            let idx: Vec<u32> = mesh.faces().iter().flat_map(|f| f.map(|p| p.0)).collect();
            let v = add(&mut bin, bytemuck::cast_slice(&idx), None, &mut views);
            let ii = p["indices"].as_u64().ok_or("indices")? as usize;
            let a = accessor_mut(&mut g.json, ii as u64)?;
            a["bufferView"] = json!(v);
            a["count"] = json!(idx.len());
            a["componentType"] = json!(5125);
            let prim = &mut g.json["meshes"][mi]["primitives"][pi];
            if let Some(e) = prim["extensions"].as_object_mut() {
                e.remove(EXTENSION);
                if e.is_empty() {
                    prim.as_object_mut()
                        .expect("primitive")
                        .remove("extensions");
                }
            }
        }
    }
    g.json["bufferViews"] = Value::Array(views);
    g.bin = bin;
    for key in ["extensionsUsed", "extensionsRequired"] {
        if let Some(l) = g.json.get_mut(key).and_then(Value::as_array_mut) {
            l.retain(|e| e != EXTENSION);
        }
    }
    Ok(join(g))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    /// A bumpy 60 × 40 grid with a fold, so prediction has work to do.
    fn grid() -> Mesh {
        let (w, h) = (60, 40);
        let mut vertices = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 * 0.37, y as f64 * 0.41);
                vertices.push([fx, fy, (fx * 0.7).sin() * (fy * 0.3).cos() * 2.0]);
            }
        }
        let mut faces = Vec::new();
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                let a = (y * w + x) as u32;
                faces.push([a, a + 1, a + w as u32]);
                faces.push([a + 1, a + w as u32 + 1, a + w as u32]);
            }
        }
        Mesh {
            vertices,
            faces,
            density: None,
        }
    }

    /// Triangles as sorted triples of their (x, y, z) bits: what a renderer draws.
    fn triangles(m: &Mesh) -> Vec<[[u64; 3]; 3]> {
        let mut t: Vec<[[u64; 3]; 3]> = m
            .faces
            .iter()
            .map(|f| {
                let mut k = f.map(|v| m.vertices[v as usize].map(f64::to_bits));
                k.sort();
                k
            })
            .collect();
        t.sort();
        t
    }

    /// Per vertex of primitive `prim` of a plain (decompressed) GLB: its position as stored
    /// (integers or f32) and its normal as f32.
    fn vertices(glb: &[u8], prim: usize) -> Vec<([f32; 3], [f32; 3])> {
        let g = split(glb).unwrap();
        let p = &g.json["meshes"][0]["primitives"][prim];
        let read = |name: &str| -> Vec<[f32; 3]> {
            let a = &g.json["accessors"][p["attributes"][name].as_u64().unwrap() as usize];
            let ct = a["componentType"].as_u64().unwrap();
            let size = component(ct).unwrap().0;
            (0..a["count"].as_u64().unwrap() as usize)
                .map(|i| {
                    let e = element(&g, a, i, 3 * size).unwrap();
                    std::array::from_fn(|c| match ct {
                        5120 => f32::from(e[c] as i8) / 127.0,
                        5122 => f32::from(i16::from_le_bytes([e[2 * c], e[2 * c + 1]])),
                        _ => f32::from_le_bytes(e[4 * c..4 * c + 4].try_into().unwrap()),
                    })
                })
                .collect()
        };
        read("POSITION").into_iter().zip(read("NORMAL")).collect()
    }

    fn angle(a: [f32; 3], b: [f32; 3]) -> f32 {
        let d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let l =
            (a.map(|c| c * c).iter().sum::<f32>() * b.map(|c| c * c).iter().sum::<f32>()).sqrt();
        (d / l).clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// Feature IDs survive Draco (a generic attribute, coded losslessly) and the property
    /// table's views are renumbered with the others and stay 8-byte aligned.
    #[test]
    fn feature_ids_and_the_property_table_survive_draco() {
        let m = grid();
        let codes: Vec<u8> = (0..m.vertices.len()).map(|i| [2, 6, 9][i % 3]).collect();
        let features = crate::glb::features::Features::new(&codes, false);
        let colours = vec![[1, 2, 3]; m.vertices.len()];
        let info = crate::glb::VertexInfo {
            colours: &colours,
            features: &features,
        };
        let q = Some(2f64.powi(-9));
        let plain = crate::glb::write_glb_shared(
            &m,
            0,
            [5.1, 3.3, 1.0],
            [0.0, 3.0],
            q,
            None,
            None,
            None,
            Some(&info),
        )
        .unwrap();
        let table = |glb: &[u8]| -> (Vec<u8>, Vec<u8>) {
            let g = split(glb).unwrap();
            let t = &g.json["extensions"]["EXT_structural_metadata"]["propertyTables"][0];
            let view = |key: &Value| {
                let v = &g.json["bufferViews"][key.as_u64().unwrap() as usize];
                let off = v["byteOffset"].as_u64().unwrap() as usize;
                assert_eq!(off % 8, 0);
                g.bin[off..off + v["byteLength"].as_u64().unwrap() as usize].to_vec()
            };
            (
                view(&t["properties"]["code"]["values"]),
                view(&t["properties"]["name"]["values"]),
            )
        };
        let want = table(&plain);
        assert_eq!(want, (vec![2, 6, 9], b"groundbuildingwater".to_vec()));
        let packed = compress(&plain, SPEED).unwrap();
        assert_eq!(table(&packed), want);
        let back = decompress(&packed).unwrap();
        assert_eq!(table(&back), want);
        // Each decoded vertex keeps its row: positions pair the rows up.
        let rows = |glb: &[u8]| -> std::collections::HashMap<[u32; 3], u8> {
            let g = split(glb).unwrap();
            let p = &g.json["meshes"][0]["primitives"][0];
            let a =
                &g.json["accessors"][p["attributes"]["_FEATURE_ID_0"].as_u64().unwrap() as usize];
            let pos = vertices(glb, 0);
            (0..pos.len())
                .map(|i| (pos[i].0.map(f32::to_bits), element(&g, a, i, 1).unwrap()[0]))
                .collect()
        };
        assert_eq!(rows(&back), rows(&plain));
    }

    #[test]
    fn draco_round_trip_keeps_every_quantized_triangle_bit_for_bit() {
        let m = grid();
        let q = 2f64.powi(-9);
        let plain = crate::glb::write_glb(&m, [5.1, 3.3, 1.0], [0.0, 3.0], Some(q)).unwrap();
        let packed = compress(&plain, SPEED).unwrap();
        assert!(
            packed.len() * 4 < plain.len(),
            "{} vs {}",
            packed.len(),
            plain.len()
        );
        let j = split(&packed).unwrap().json;
        assert_eq!(
            j["extensionsRequired"],
            json!(["KHR_mesh_quantization", EXTENSION])
        );
        assert!(j["accessors"][0].get("bufferView").is_none());
        assert_eq!(j["accessors"][0]["componentType"], 5122);
        assert_eq!(j["accessors"][1]["componentType"], 5126);
        let back = decompress(&packed).unwrap();
        // The accessors' counts are the decoded mesh's.
        let jb = split(&back).unwrap().json;
        for a in 0..4 {
            assert_eq!(j["accessors"][a]["count"], jb["accessors"][a]["count"]);
        }
        assert_eq!(jb["extensionsUsed"], json!(["KHR_mesh_quantization"]));
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.glb"), dir.path().join("b.glb"));
        std::fs::write(&a, &plain).unwrap();
        std::fs::write(&b, &back).unwrap();
        let ma = crate::glb::read::read_glb(&a).unwrap();
        let mb = crate::glb::read::read_glb(&b).unwrap();
        assert_eq!(ma.faces.len(), m.faces.len());
        assert_eq!(triangles(&ma), triangles(&mb));
        // Normals within the octahedral step of the 8-bit ones, vertex by vertex.
        let want: std::collections::HashMap<[u32; 3], [f32; 3]> = vertices(&plain, 0)
            .into_iter()
            .map(|(p, n)| (p.map(f32::to_bits), n))
            .collect();
        let got = vertices(&back, 0);
        assert_eq!(got.len(), want.len());
        for (p, n) in got {
            let w = want[&p.map(f32::to_bits)];
            assert!(angle(n, w) < 0.6, "{n:?} vs {w:?}");
        }
        // Deterministic: the same input gives the same bytes.
        assert_eq!(compress(&plain, SPEED).unwrap(), packed);
        // A GLB without Draco reads back as it is.
        assert_eq!(decompress(&plain).unwrap(), plain);
    }

    /// Two nodes sharing a border vertex with one summed normal ([`super::super::SharedNormals`])
    /// decode it to the same normal bits, and the vegetation layer is compressed too.
    #[test]
    fn shared_normals_decode_equal_and_trees_are_compressed() {
        let shared = [12.345_678_9, -3.210_987, 7.5];
        let tri = |p: [[f64; 3]; 3]| Mesh {
            vertices: p.to_vec(),
            faces: vec![[0, 1, 2]],
            density: None,
        };
        let a = tri([shared, [0.0, 0.0, 0.0], [10.0, 1.0, 0.0]]);
        let b = tri([shared, [40.0, 0.0, 2.0], [30.0, -9.0, 1.0]]);
        let mut sums = crate::glb::SharedNormals::new();
        sums.insert(crate::pieces::key(&shared), [0.3, -0.2, 0.9]);
        let trees = grid();
        let step = 2f64.powi(-9);
        let q = Some(step);
        let glb = |m: &Mesh, c: [f64; 3]| {
            let plain = crate::glb::write_glb_shared(
                m,
                0,
                c,
                [0.0, 10.0],
                q,
                None,
                Some(&sums),
                Some(&trees),
                None,
            )
            .unwrap();
            decompress(&compress(&plain, SPEED).unwrap()).unwrap()
        };
        let (ga, gb) = (glb(&a, [5.1, 0.3, 1.0]), glb(&b, [27.7, -4.9, 1.2]));
        let normal_at = |g: &[u8], c: [f64; 3]| {
            // The shared vertex's integer position in each node's frame.
            let k: [f32; 3] = [shared[0] - c[0], shared[2] - c[2], c[1] - shared[1]]
                .map(|v| (v / step).round() as f32);
            vertices(g, 0)
                .into_iter()
                .find(|(p, _)| *p == k)
                .map(|(_, n)| n.map(f32::to_bits))
                .unwrap()
        };
        let c = |v: [f64; 3]| v.map(|x| (x / step).round() * step);
        assert_eq!(
            normal_at(&ga, c([5.1, 0.3, 1.0])),
            normal_at(&gb, c([27.7, -4.9, 1.2]))
        );
        let plain = crate::glb::write_glb_shared(
            &a,
            0,
            [5.1, 0.3, 1.0],
            [0.0, 10.0],
            q,
            None,
            None,
            Some(&trees),
            None,
        )
        .unwrap();
        let packed = compress(&plain, SPEED).unwrap();
        let j = split(&packed).unwrap().json;
        for prim in j["meshes"][0]["primitives"].as_array().unwrap() {
            assert!(prim["extensions"][EXTENSION].is_object(), "{prim}");
        }
        // The trees' positions within the 16-bit step of their extent.
        let (tw, tg) = (
            vertices(&plain, 1),
            vertices(&decompress(&packed).unwrap(), 1),
        );
        assert_eq!(tw.len(), tg.len());
        let lo = |v: &[([f32; 3], [f32; 3])], a: usize| {
            v.iter().map(|p| p.0[a]).fold(f32::MAX, f32::min)
        };
        let hi = |v: &[([f32; 3], [f32; 3])], a: usize| {
            v.iter().map(|p| p.0[a]).fold(f32::MIN, f32::max)
        };
        for a in 0..3 {
            let step = (hi(&tw, a) - lo(&tw, a)).max(1.0) / 65535.0 * 2.0;
            assert!((lo(&tw, a) - lo(&tg, a)).abs() <= step, "axis {a}");
            assert!((hi(&tw, a) - hi(&tg, a)).abs() <= step, "axis {a}");
        }
    }

    #[test]
    fn truncated_streams_are_errors_not_panics() {
        let m = grid();
        let plain = crate::glb::write_glb(&m, [0.0; 3], [0.0, 3.0], Some(2f64.powi(-9))).unwrap();
        let packed = compress(&plain, SPEED).unwrap();
        let mut g = split(&packed).unwrap();
        let cut = g.bin.len() / 2;
        g.bin.truncate(cut);
        let broken = join(g);
        assert!(decompress(&broken).is_err());
        assert!(split(&packed[..10]).is_err());
    }
}
