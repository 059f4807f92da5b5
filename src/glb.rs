//! One mesh as a binary glTF 2.0 file (GLB), written with `gltf-json`.
//!
//! Positions are f32 relative to a centre given in f64 (the glTF node's translation carries
//! the centre), so city coordinates keep sub-millimetre precision. glTF is Y-up (glTF 2.0
//! §3.4) and 3D Tiles rotates Y-up content to Z-up (3D Tiles 1.1 §6.8.1), so a local east/
//! north/up point (x, y, z) is stored as (x, z, −y). Vertex normals are area-weighted face
//! normals; vertex colours tint by height (no lighting baked in: engines light from the normals).

pub mod draco;
pub mod features;
pub mod read;

use crate::mesh::Mesh;
use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use std::collections::BTreeMap;
use std::collections::HashMap;

/// Builds the GLB of `mesh` (local z-up coordinates, metres) placed at `centre`, colouring
/// heights between `z_range`. With `quantum` (a power of two of metres), positions are 16-bit
/// integers on the grid of that step (`KHR_mesh_quantization`), the node translation a
/// multiple of it: nodes sharing the step dequantize a shared vertex to the same f32 bits.
/// Returns `None` if a position does not fit 16 bits at that step.
pub fn write_glb(
    mesh: &Mesh,
    centre: [f64; 3],
    z_range: [f64; 2],
    quantum: Option<f64>,
) -> Option<Vec<u8>> {
    write_glb_with(mesh, centre, z_range, quantum, None)
}

/// A base colour texture for [`write_glb_with`].
pub struct GlbTexture<'a> {
    /// Per vertex: texture coordinates (glTF's: origin at the image's top left).
    pub uv: &'a [[f32; 2]],
    /// Per vertex: whether its colour comes from the texture (its `COLOR_0` is then white;
    /// otherwise it keeps its vertex colour, and its UV should point at a white texel).
    pub textured: &'a [bool],
    /// The image, encoded.
    pub image: &'a [u8],
    /// Its media type: `image/png` or `image/jpeg`.
    pub mime: &'a str,
    /// Per vertex, when given: the `COLOR_0` of an untextured vertex (the point cloud's
    /// colour); `None` entries, or no list, keep the tint by height.
    pub colours: Option<&'a [Option<[u8; 3]>]>,
}

/// [`write_glb`], with a base colour texture if given (glTF 2.0 §3.9.2: the material's base
/// colour is the texture times `COLOR_0`).
pub fn write_glb_with(
    mesh: &Mesh,
    centre: [f64; 3],
    z_range: [f64; 2],
    quantum: Option<f64>,
    texture: Option<&GlbTexture>,
) -> Option<Vec<u8>> {
    write_glb_skirted(mesh, 0, centre, z_range, quantum, texture)
}

/// The primitive `extras` key giving how many of its last triangles are a skirt
/// ([`crate::skirts`]): geometry that closes gaps between LOD levels, not surface. Readers
/// that measure the surface ([`read`]) leave them out.
pub const SKIRT_EXTRAS_KEY: &str = "citytile_skirt_triangles";

/// The primitive `extras` key naming a primitive's layer (`"vegetation"` for the trees; the
/// surface primitive, first, has none).
pub const LAYER_EXTRAS_KEY: &str = "citytile_layer";

/// [`write_glb_with`] where the last `skirt_faces` faces of `mesh` are its skirt (recorded in
/// the primitive's `extras` under [`SKIRT_EXTRAS_KEY`]).
pub fn write_glb_skirted(
    mesh: &Mesh,
    skirt_faces: usize,
    centre: [f64; 3],
    z_range: [f64; 2],
    quantum: Option<f64>,
    texture: Option<&GlbTexture>,
) -> Option<Vec<u8>> {
    write_glb_shared(
        mesh,
        skirt_faces,
        centre,
        z_range,
        quantum,
        texture,
        None,
        None,
        None,
    )
}

/// Area-weighted normal sums of the vertices two or more meshes share (tile borders), over
/// the faces of all of them: one value per position, so each mesh gives a shared vertex the
/// same normal bit for bit and no shading line runs along the border.
pub type SharedNormals = HashMap<[u64; 3], [f64; 3]>;

/// One mesh's share of [`SharedNormals`]: for each of its vertices on a border (`on_border`),
/// the area-weighted normal sum of its own faces there, sorted by position. Add the shares of
/// every mesh of a level in one fixed order: the sums are then the same on every machine.
pub fn border_normal_sums(
    mesh: &Mesh,
    on_border: impl Fn(&[f64; 3]) -> bool,
) -> Vec<([u64; 3], [f64; 3])> {
    let border: Vec<bool> = mesh.vertices.iter().map(&on_border).collect();
    let mut sums: BTreeMap<[u64; 3], [f64; 3]> = BTreeMap::new();
    for f in &mesh.faces {
        if !f.iter().any(|&v| border[v as usize]) {
            continue;
        }
        let n = mesh.face_cross(f);
        for &v in f {
            if border[v as usize] {
                let s = sums
                    .entry(crate::pieces::key(&mesh.vertices[v as usize]))
                    .or_default();
                for k in 0..3 {
                    s[k] += n[k];
                }
            }
        }
    }
    sums.into_iter().collect()
}

/// Per-vertex colours and classes of a GLB's surface primitive.
pub struct VertexInfo<'a> {
    /// `COLOR_0` of each untextured vertex without a point colour from the texture's
    /// `colours` (instead of the tint by height).
    pub colours: &'a [[u8; 3]],
    /// The vertices' feature IDs and the property table ([`features`]).
    pub features: &'a features::Features,
}

/// [`write_glb_skirted`] where vertices at a position in `shared` take its normal
/// ([`border_normal_sums`]; positions as `mesh` gives them), and `trees` (same frame), when
/// given, is a second primitive with its own plain green material ([`crate::vertex_classes::TREE_COLOUR`]), so
/// clients can style or hide the vegetation layer. With `vertex`, untextured vertices take its
/// colours and every primitive carries its feature IDs (`EXT_mesh_features`, the property
/// table in `EXT_structural_metadata`).
#[allow(clippy::too_many_arguments)]
pub fn write_glb_shared(
    mesh: &Mesh,
    skirt_faces: usize,
    centre: [f64; 3],
    z_range: [f64; 2],
    quantum: Option<f64>,
    texture: Option<&GlbTexture>,
    shared: Option<&SharedNormals>,
    trees: Option<&Mesh>,
    vertex: Option<&VertexInfo>,
) -> Option<Vec<u8>> {
    let s = Surface::new(mesh, skirt_faces, centre, quantum, texture, shared)?;
    let col = surface_colours(mesh, z_range, texture, vertex);
    let n = mesh.vertices.len();
    let centre = s.centre;
    let Layout {
        buf,
        wide,
        tree_views,
        feature_views,
    } = Layout::new(&s, &col, quantum, texture, trees, vertex);

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("citytile {}", env!("CARGO_PKG_VERSION"))),
            version: "2.0".into(),
            ..Default::default()
        },
        ..Default::default()
    };
    let views = buf.push_views(&mut root);
    let (lo, hi) = match &s.qpos {
        Some(q) => {
            let f: Vec<[f32; 3]> = q
                .iter()
                .map(|k| [k[0], k[1], k[2]].map(f32::from))
                .collect();
            min_max(&f)
        }
        None => min_max(&s.pos),
    };
    use json::accessor::{ComponentType as C, Type as T};
    let a_pos = root.push(views.accessor(
        0,
        n,
        (T::Vec3, if quantum.is_some() { C::I16 } else { C::F32 }),
        false,
        Some((lo, hi)),
    ));
    let a_nrm = root.push(if quantum.is_some() {
        views.accessor(1, n, (T::Vec3, C::I8), true, None)
    } else {
        views.accessor(1, n, (T::Vec3, C::F32), false, None)
    });
    let a_col = root.push(views.accessor(2, n, (T::Vec4, C::U8), true, None));
    let uv_view = texture.map(|_| 3);
    let idx_view = 3 + usize::from(texture.is_some());
    let a_uv = uv_view.map(|v| root.push(views.accessor(v, n, (T::Vec2, C::F32), false, None)));
    let a_idx = root.push(views.accessor(
        idx_view,
        s.faces.len() * 3,
        (T::Scalar, if wide { C::U32 } else { C::U16 }),
        false,
        None,
    ));
    let base_color_texture =
        texture.map(|t| texture_info(&mut root, views.ids[idx_view + 1], t.mime));
    let material = root.push(matte(base_color_texture));
    let mut attributes = BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), a_pos);
    attributes.insert(Valid(json::mesh::Semantic::Normals), a_nrm);
    attributes.insert(Valid(json::mesh::Semantic::Colors(0)), a_col);
    if let Some(a) = a_uv {
        attributes.insert(Valid(json::mesh::Semantic::TexCoords(0)), a);
    }
    if let Some((first, _)) = feature_views {
        let a = root.push(views.accessor(first, n, (T::Scalar, C::U8), false, None));
        attributes.insert(feature_id(), a);
    }
    let tree_primitive = tree_views.map(|(first, tpos, indices)| {
        let features = feature_views.map(|(f, _)| f + 1);
        tree_primitive(&mut root, &views, first, &tpos, indices, features, vertex)
    });
    let gmesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        primitives: std::iter::once(json::mesh::Primitive {
            attributes,
            extensions: feature_extension(vertex),
            extras: (s.skirt_faces > 0).then(|| {
                json::extras::RawValue::from_string(format!(
                    "{{\"{SKIRT_EXTRAS_KEY}\":{}}}",
                    s.skirt_faces
                ))
                .expect("json")
            }),
            indices: Some(a_idx),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        })
        .chain(tree_primitive)
        .collect(),
        weights: None,
    });
    let c = to_yup(centre);
    let node = root.push(json::Node {
        mesh: Some(gmesh),
        translation: Some(c.map(|v| v as f32)),
        scale: quantum.map(|q| [q as f32; 3]),
        ..Default::default()
    });
    if quantum.is_some() {
        root.extensions_used = vec!["KHR_mesh_quantization".into()];
        root.extensions_required = vec!["KHR_mesh_quantization".into()];
    }
    if let (Some(v), Some((_, table))) = (vertex, feature_views) {
        let mut ext = json::extensions::Root::default();
        ext.others.insert(
            "EXT_structural_metadata".into(),
            v.features.root_extension(table),
        );
        root.extensions = Some(ext);
        root.extensions_used.push("EXT_mesh_features".into());
        root.extensions_used.push("EXT_structural_metadata".into());
    }
    let scene = root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        nodes: vec![node],
    });
    root.scene = Some(scene);
    Some(container(
        json::serialize::to_vec(&root).expect("json"),
        &buf.bin,
    ))
}

/// The binary chunk of a GLB: the surface's views (positions, normals, colours, UVs, indices,
/// image), then the trees' (from `tree_views.0`: positions, normals, colours, indices), then
/// the feature IDs and the property table's buffers (from `feature_views.0`).
struct Layout {
    buf: Buffers,
    /// Whether the surface's indices are u32.
    wide: bool,
    /// The trees' first view, their positions and their index count.
    tree_views: Option<(usize, Vec<[f32; 3]>, usize)>,
    /// The feature IDs' first view and the property table's three views.
    feature_views: Option<(usize, [usize; 3])>,
}

impl Layout {
    fn new(
        s: &Surface,
        col: &[[u8; 4]],
        quantum: Option<f64>,
        texture: Option<&GlbTexture>,
        trees: Option<&Mesh>,
        vertex: Option<&VertexInfo>,
    ) -> Layout {
        let n = s.pos.len();
        let centre = s.centre;
        let mut buf = Buffers::default();
        match &s.qpos {
            // Vertex attributes are 4-byte aligned (glTF 2.0 §3.6.2.4): i16 × 3 padded to 8.
            Some(q) => buf.add(bytemuck::cast_slice(q), 34962, Some(8)),
            None => buf.add(bytemuck::cast_slice(&s.pos), 34962, None),
        }
        if quantum.is_some() {
            let qn: Vec<[i8; 4]> = s
                .nrm
                .iter()
                .map(|v| {
                    let k = v.map(|c| (c * 127.0).round().clamp(-127.0, 127.0) as i8);
                    [k[0], k[1], k[2], 0]
                })
                .collect();
            buf.add(bytemuck::cast_slice(&qn), 34962, Some(4));
        } else {
            buf.add(bytemuck::cast_slice(&s.nrm), 34962, None);
        }
        buf.add(bytemuck::cast_slice(col), 34962, None);
        if let Some(t) = texture {
            buf.add(bytemuck::cast_slice(t.uv), 34962, None); // view 3
        }
        let wide = n > u16::MAX as usize;
        if wide {
            let idx: Vec<u32> = s.faces.iter().flatten().copied().collect();
            buf.add(bytemuck::cast_slice(&idx), 34963, None);
        } else {
            let idx: Vec<u16> = s.faces.iter().flatten().map(|&v| v as u16).collect();
            buf.add(bytemuck::cast_slice(&idx), 34963, None);
        }
        if let Some(t) = texture {
            buf.add(t.image, 0, None); // an image: no target
        }
        // The trees: f32 positions in the node's frame (in quantization steps when quantized, as
        // the node's scale applies to every primitive), normals, colours, u32 indices.
        let tree_views = trees.filter(|t| !t.faces.is_empty()).map(|t| {
            let scale = quantum.unwrap_or(1.0);
            let tpos: Vec<[f32; 3]> = t
                .vertices
                .iter()
                .map(|v| {
                    to_yup(std::array::from_fn(|a| (v[a] - centre[a]) / scale)).map(|c| c as f32)
                })
                .collect();
            let tn: Vec<[f32; 3]> = vertex_normals(t)
                .iter()
                .map(|v| to_yup(*v).map(|c| c as f32))
                .collect();
            let [r, g, b] = crate::vertex_classes::TREE_COLOUR;
            let tc: Vec<[u8; 4]> = vec![[r, g, b, 255]; tpos.len()];
            let ti: Vec<u32> = t.faces.iter().flatten().copied().collect();
            // After positions, normals, colours, UVs, indices and the image.
            let first = 4 + 2 * usize::from(texture.is_some());
            buf.add(bytemuck::cast_slice(&tpos), 34962, None);
            buf.add(bytemuck::cast_slice(&tn), 34962, None);
            buf.add(bytemuck::cast_slice(&tc), 34962, None);
            buf.add(bytemuck::cast_slice(&ti), 34963, None);
            (first, tpos, ti.len())
        });
        // The feature IDs (surface, then trees) and the property table's three buffers, after
        // everything else.
        let feature_views = vertex.map(|v| {
            let f = v.features;
            let first =
                4 + 2 * usize::from(texture.is_some()) + 4 * usize::from(tree_views.is_some());
            buf.add(
                &features::Features::attribute(f.surface.iter().copied()),
                34962,
                Some(4),
            );
            let tree_rows = tree_views.as_ref().map(|(_, tpos, _)| {
                let row = f.trees.unwrap_or(0);
                buf.add(
                    &features::Features::attribute(std::iter::repeat_n(row, tpos.len())),
                    34962,
                    Some(4),
                );
            });
            for b in f.table_buffers() {
                buf.add(&b, 0, None);
            }
            let table = first + 1 + usize::from(tree_rows.is_some());
            (first, [table, table + 1, table + 2])
        });
        while !buf.bin.len().is_multiple_of(4) {
            buf.bin.push(0);
        }
        Layout {
            buf,
            wide,
            tree_views,
            feature_views,
        }
    }
}

/// CRS axes (x east, y north, z up) to glTF's (y up, z south).
fn to_yup(p: [f64; 3]) -> [f64; 3] {
    [p[0], p[2], -p[1]]
}

/// The surface primitive's geometry in the node's frame.
struct Surface<'a> {
    /// The node's centre, on the quantization grid when quantized.
    centre: [f64; 3],
    /// f32 positions about `centre`, Y-up.
    pos: Vec<[f32; 3]>,
    /// The same in quantization steps (i16, padded to 4), when quantized.
    qpos: Option<Vec<[i16; 4]>>,
    /// Faces, less those quantization collapses.
    faces: std::borrow::Cow<'a, [[u32; 3]]>,
    /// Skirt faces among them (last).
    skirt_faces: usize,
    /// Unit normals, Y-up (shared border normals where given).
    nrm: Vec<[f32; 3]>,
}

impl<'a> Surface<'a> {
    /// `None` when a position does not fit 16 bits at `quantum`.
    fn new(
        mesh: &'a Mesh,
        skirt_faces: usize,
        centre: [f64; 3],
        quantum: Option<f64>,
        texture: Option<&GlbTexture>,
        shared: Option<&SharedNormals>,
    ) -> Option<Surface<'a>> {
        let n = mesh.vertices.len();
        let centre = match quantum {
            Some(q) => centre.map(|c| (c / q).round() * q),
            None => centre,
        };
        let rel: Vec<[f64; 3]> = mesh
            .vertices
            .iter()
            .map(|v| to_yup(std::array::from_fn(|a| v[a] - centre[a])))
            .collect();
        let pos: Vec<[f32; 3]> = rel.iter().map(|p| p.map(|c| c as f32)).collect();
        let qpos: Option<Vec<[i16; 4]>> = match quantum {
            Some(q) => {
                let mut out = Vec::with_capacity(n);
                for p in &rel {
                    let k = p.map(|c| (c / q).round());
                    if k.iter().any(|c| c.abs() > 32767.0) {
                        return None;
                    }
                    out.push([k[0] as i16, k[1] as i16, k[2] as i16, 0]);
                }
                Some(out)
            }
            None => None,
        };
        // Vertices closer than the step share one quantized position (marching cubes makes
        // such pairs where a grid node lies within rounding of the iso-value): faces through
        // two of them would be zero-area slivers that readers see as holes. Each position
        // keeps one vertex and faces that lose a corner are left out ([`collapse_quantized`]).
        // Not with a texture: its atlas splits vertices at chart borders (one position, two
        // UVs), and a face must keep its own chart's.
        let (faces, skirt_faces) = match &qpos {
            Some(q) if texture.is_none() => {
                let on_border =
                    |v: &[f64; 3]| shared.is_some_and(|s| s.contains_key(&crate::pieces::key(v)));
                let (f, s) = collapse_quantized(mesh, q, skirt_faces, on_border);
                (std::borrow::Cow::Owned(f), s)
            }
            _ => (std::borrow::Cow::Borrowed(&mesh.faces[..]), skirt_faces),
        };
        let mut normals = vertex_normals(mesh);
        if let Some(shared) = shared {
            for (n, v) in normals.iter_mut().zip(&mesh.vertices) {
                if let Some(s) = shared.get(&crate::pieces::key(v)) {
                    *n = unit_or_up(*s);
                }
            }
        }
        let nrm: Vec<[f32; 3]> = normals
            .iter()
            .map(|v| to_yup(*v).map(|c| c as f32))
            .collect();
        Some(Surface {
            centre,
            pos,
            qpos,
            faces,
            skirt_faces,
            nrm,
        })
    }
}

/// Each surface vertex's `COLOR_0`: white where textured (the texture gives the colour),
/// else the texture's point colour, else `vertex`'s colour, else a tint by height.
fn surface_colours(
    mesh: &Mesh,
    z_range: [f64; 2],
    texture: Option<&GlbTexture>,
    vertex: Option<&VertexInfo>,
) -> Vec<[u8; 4]> {
    let span = (z_range[1] - z_range[0]).max(1e-6);
    mesh.vertices
        .iter()
        .enumerate()
        .map(|(i, v)| {
            if let Some(t) = texture {
                if t.textured[i] {
                    return [255; 4];
                }
                if let Some([r, g, b]) = t.colours.and_then(|c| c[i]) {
                    return [r, g, b, 255];
                }
            }
            if let Some(v) = vertex {
                let [r, g, b] = v.colours[i];
                return [r, g, b, 255];
            }
            // A tint by height over the region's range, and no lighting: the engine lights the
            // mesh from its normals, and a shade baked in here would light it twice.
            let h = ((v[2] - z_range[0]) / span).clamp(0.0, 1.0);
            let rgb = [200.0 - 70.0 * h, 190.0 - 40.0 * h, 165.0 + 50.0 * h];
            let c = rgb.map(|x| x.round().clamp(0.0, 255.0) as u8);
            [c[0], c[1], c[2], 255]
        })
        .collect()
}

/// The binary chunk as it is laid out: bytes, and each buffer view's (offset, length,
/// target, stride).
#[derive(Default)]
struct Buffers {
    bin: Vec<u8>,
    views: Vec<(usize, usize, u32, Option<usize>)>,
}

impl Buffers {
    /// Appends a view. Vertex and index data 4-byte aligned; the rest (images, property
    /// tables; target 0) 8-byte, as EXT_structural_metadata asks of its buffer views.
    fn add(&mut self, bytes: &[u8], target: u32, stride: Option<usize>) {
        while !self
            .bin
            .len()
            .is_multiple_of(if target == 0 { 8 } else { 4 })
        {
            self.bin.push(0);
        }
        self.views
            .push((self.bin.len(), bytes.len(), target, stride));
        self.bin.extend_from_slice(bytes);
    }

    /// The buffer and its views in `root`.
    fn push_views(&self, root: &mut json::Root) -> Views {
        let buffer = root.push(json::Buffer {
            byte_length: USize64::from(self.bin.len()),
            extensions: None,
            extras: Default::default(),
            uri: None,
        });
        let ids = self
            .views
            .iter()
            .map(|&(off, len, target, stride)| {
                root.push(json::buffer::View {
                    buffer,
                    byte_length: USize64::from(len),
                    byte_offset: Some(USize64::from(off)),
                    byte_stride: stride.map(json::buffer::Stride),
                    extensions: None,
                    extras: Default::default(),
                    target: match target {
                        34962 => Some(Valid(json::buffer::Target::ArrayBuffer)),
                        34963 => Some(Valid(json::buffer::Target::ElementArrayBuffer)),
                        _ => None,
                    },
                })
            })
            .collect();
        Views { ids }
    }
}

/// The buffer views of a GLB being written.
struct Views {
    ids: Vec<json::Index<json::buffer::View>>,
}

impl Views {
    /// An accessor of `count` elements of `kind` (type, component type) over view `view`,
    /// with its `bounds` (min, max) where given.
    fn accessor(
        &self,
        view: usize,
        count: usize,
        kind: (json::accessor::Type, json::accessor::ComponentType),
        normalized: bool,
        bounds: Option<([f32; 3], [f32; 3])>,
    ) -> json::Accessor {
        let (min, max) = match bounds {
            Some((lo, hi)) => (
                Some(json::serialize::to_value(lo).expect("json")),
                Some(json::serialize::to_value(hi).expect("json")),
            ),
            None => (None, None),
        };
        json::Accessor {
            buffer_view: Some(self.ids[view]),
            byte_offset: Some(USize64(0)),
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(kind.1)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(kind.0),
            min,
            max,
            normalized,
            sparse: None,
        }
    }
}

/// The atlas as the base colour texture: its image (in buffer view `image`), a linear
/// clamping sampler and the texture.
fn texture_info(
    root: &mut json::Root,
    image: json::Index<json::buffer::View>,
    mime: &str,
) -> json::texture::Info {
    let image = root.push(json::Image {
        buffer_view: Some(image),
        mime_type: Some(json::image::MimeType(mime.to_string())),
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let sampler = root.push(json::texture::Sampler {
        mag_filter: Some(Valid(json::texture::MagFilter::Linear)),
        min_filter: Some(Valid(json::texture::MinFilter::Linear)),
        wrap_s: Valid(json::texture::WrappingMode::ClampToEdge),
        wrap_t: Valid(json::texture::WrappingMode::ClampToEdge),
        ..Default::default()
    });
    let tex = root.push(json::Texture {
        sampler: Some(sampler),
        source: image,
        extensions: None,
        extras: Default::default(),
    });
    json::texture::Info {
        index: tex,
        tex_coord: 0,
        extensions: None,
        extras: Default::default(),
    }
}

/// The feature IDs' vertex attribute.
fn feature_id() -> json::validation::Checked<json::mesh::Semantic> {
    Valid(json::mesh::Semantic::Extras("FEATURE_ID_0".into()))
}

/// A primitive's `EXT_mesh_features` extension, with `vertex`.
fn feature_extension(vertex: Option<&VertexInfo>) -> Option<json::extensions::mesh::Primitive> {
    vertex.map(|v| {
        let mut others = json::extensions::mesh::Primitive::default();
        others
            .others
            .insert("EXT_mesh_features".into(), v.features.primitive_extension());
        others
    })
}

/// The vegetation layer's primitive: positions `tpos`, normals, colours and `indices` indices
/// in the views from `first`, its feature IDs in view `features`, its own matte material.
fn tree_primitive(
    root: &mut json::Root,
    views: &Views,
    first: usize,
    tpos: &[[f32; 3]],
    indices: usize,
    features: Option<usize>,
    vertex: Option<&VertexInfo>,
) -> json::mesh::Primitive {
    use json::accessor::{ComponentType as C, Type as T};
    let n = tpos.len();
    let bounds = min_max(tpos);
    let a_pos = root.push(views.accessor(first, n, (T::Vec3, C::F32), false, Some(bounds)));
    let a_nrm = root.push(views.accessor(first + 1, n, (T::Vec3, C::F32), false, None));
    let a_col = root.push(views.accessor(first + 2, n, (T::Vec4, C::U8), true, None));
    let a_idx = root.push(views.accessor(first + 3, indices, (T::Scalar, C::U32), false, None));
    let material = root.push(matte(None));
    let mut attributes = BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), a_pos);
    attributes.insert(Valid(json::mesh::Semantic::Normals), a_nrm);
    attributes.insert(Valid(json::mesh::Semantic::Colors(0)), a_col);
    if let Some(view) = features {
        let a = root.push(views.accessor(view, n, (T::Scalar, C::U8), false, None));
        attributes.insert(feature_id(), a);
    }
    json::mesh::Primitive {
        attributes,
        extensions: feature_extension(vertex),
        extras: Some(
            json::extras::RawValue::from_string(format!(
                "{{\"{LAYER_EXTRAS_KEY}\":\"vegetation\"}}"
            ))
            .expect("json"),
        ),
        indices: Some(a_idx),
        material: Some(material),
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    }
}

/// A rough, non-metallic material: base colour `COLOR_0`, times the texture when given
/// (glTF 2.0 §3.9.2).
fn matte(base_color_texture: Option<json::texture::Info>) -> json::Material {
    json::Material {
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(1.0),
            base_color_texture,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// The GLB container (glTF 2.0 §4.4) of a JSON document and a binary buffer (4-byte aligned):
/// header, JSON chunk padded with spaces, BIN chunk.
pub fn container(mut text: Vec<u8>, bin: &[u8]) -> Vec<u8> {
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

/// The faces of `mesh` with every vertex replaced by the one kept for its quantized position
/// `q` (a border vertex, `on_border`, where there is one, so its shared normal stays; of two,
/// the smaller position, so both nodes keep the same), less the faces left with two equal
/// corners; and how many of the last `skirt_faces` remain.
fn collapse_quantized(
    mesh: &Mesh,
    q: &[[i16; 4]],
    skirt_faces: usize,
    on_border: impl Fn(&[f64; 3]) -> bool,
) -> (Vec<[u32; 3]>, usize) {
    let mut kept: HashMap<[i16; 3], u32> = HashMap::new();
    for (i, k) in q.iter().enumerate() {
        let e = kept.entry([k[0], k[1], k[2]]).or_insert(i as u32);
        let (a, b) = (&mesh.vertices[i], &mesh.vertices[*e as usize]);
        let better = match (on_border(a), on_border(b)) {
            (true, false) => true,
            (true, true) => crate::pieces::key(a) < crate::pieces::key(b),
            _ => false,
        };
        if better {
            *e = i as u32;
        }
    }
    let rep = |v: u32| {
        let k = q[v as usize];
        kept[&[k[0], k[1], k[2]]]
    };
    let first_skirt = mesh.faces.len() - skirt_faces;
    let mut faces = Vec::with_capacity(mesh.faces.len());
    let mut skirt = 0;
    for (fi, f) in mesh.faces.iter().enumerate() {
        let g = f.map(rep);
        if g[0] != g[1] && g[1] != g[2] && g[0] != g[2] {
            faces.push(g);
            skirt += usize::from(fi >= first_skirt);
        }
    }
    (faces, skirt)
}

fn min_max(p: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in p {
        for a in 0..3 {
            lo[a] = lo[a].min(v[a]);
            hi[a] = hi[a].max(v[a]);
        }
    }
    if p.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    (lo, hi)
}

/// Area-weighted vertex normals (unit; up for vertices no face uses).
pub fn vertex_normals(mesh: &Mesh) -> Vec<[f64; 3]> {
    let mut acc = vec![[0.0f64; 3]; mesh.vertices.len()];
    for f in &mesh.faces {
        let n = mesh.face_cross(f);
        for &i in f {
            for k in 0..3 {
                acc[i as usize][k] += n[k];
            }
        }
    }
    acc.into_iter().map(unit_or_up).collect()
}

/// `n` scaled to unit length; straight up when it is zero.
fn unit_or_up(n: [f64; 3]) -> [f64; 3] {
    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if l > 0.0 {
        n.map(|c| c / l)
    } else {
        [0.0, 0.0, 1.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json_chunk(b: &[u8]) -> serde_json::Value {
        let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        serde_json::from_slice(&b[20..20 + n]).unwrap()
    }

    /// Dequantized position `i` of a quantized GLB, as a renderer computes it in f32.
    fn position(b: &[u8], i: usize) -> [f32; 3] {
        let j = json_chunk(b);
        let n = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        let bin = &b[20 + n + 8..];
        let view = &j["bufferViews"][0];
        let off = view["byteOffset"].as_u64().unwrap() as usize + 8 * i;
        let k: [i16; 3] =
            std::array::from_fn(|a| i16::from_le_bytes([bin[off + 2 * a], bin[off + 2 * a + 1]]));
        let t: Vec<f32> = j["nodes"][0]["translation"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let s = j["nodes"][0]["scale"][0].as_f64().unwrap() as f32;
        std::array::from_fn(|a| f32::from(k[a]) * s + t[a])
    }

    fn tri(p: [[f64; 3]; 3]) -> Mesh {
        Mesh {
            vertices: p.to_vec(),
            faces: vec![[0, 1, 2]],
            density: None,
        }
    }

    /// A vertex within a fraction of the step of another shares its quantized position: the
    /// face through both is left out (and no longer counted as skirt), unquantized it stays.
    #[test]
    fn faces_through_vertices_of_one_quantized_position_are_left_out() {
        let q = 2f64.powi(-9);
        let m = Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0 + 0.1 * q, 0.05 * q, 0.0],
            ],
            faces: vec![[0, 1, 2], [1, 3, 2]],
            density: None,
        };
        let count = |b: &[u8]| json_chunk(b)["accessors"][3]["count"].as_u64().unwrap();
        let quantized = write_glb_skirted(&m, 1, [0.0; 3], [0.0, 1.0], Some(q), None).unwrap();
        assert_eq!(count(&quantized), 3);
        assert!(json_chunk(&quantized)["meshes"][0]["primitives"][0]["extras"].is_null());
        let plain = write_glb_skirted(&m, 1, [0.0; 3], [0.0, 1.0], None, None).unwrap();
        assert_eq!(count(&plain), 6);
        assert_eq!(
            json_chunk(&plain)["meshes"][0]["primitives"][0]["extras"][SKIRT_EXTRAS_KEY],
            1
        );
    }

    /// Two nodes with different centres but one step dequantize a shared vertex to the same
    /// bits, within half a step of the true position.
    #[test]
    fn quantized_neighbours_share_vertices_exactly() {
        let shared = [12.345_678_9, -3.210_987, 7.5];
        let a = tri([shared, [0.0, 0.0, 0.0], [10.0, 1.0, 0.0]]);
        let b = tri([shared, [40.0, 0.0, 2.0], [30.0, -9.0, 1.0]]);
        let q = 2f64.powi(-9);
        let ga = write_glb(&a, [5.1, 0.3, 1.0], [0.0, 10.0], Some(q)).unwrap();
        let gb = write_glb(&b, [27.7, -4.9, 1.2], [0.0, 10.0], Some(q)).unwrap();
        let (pa, pb) = (position(&ga, 0), position(&gb, 0));
        assert_eq!(pa.map(f32::to_bits), pb.map(f32::to_bits));
        let want = [shared[0], shared[2], -shared[1]];
        for k in 0..3 {
            assert!(
                (f64::from(pa[k]) - want[k]).abs() <= q / 2.0 + 1e-6,
                "{pa:?} {want:?}"
            );
        }
        let j = json_chunk(&ga);
        assert_eq!(j["extensionsRequired"][0], "KHR_mesh_quantization");
        assert_eq!(j["accessors"][0]["componentType"], 5122);
        // Too far for 16 bits at this step.
        let far = tri([[100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        assert!(write_glb(&far, [0.0; 3], [0.0, 1.0], Some(q)).is_none());
        assert!(write_glb(&far, [0.0; 3], [0.0, 1.0], None).is_some());
    }
}
