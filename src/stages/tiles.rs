//! The output stage of `citytile build`: the LOD pyramid as OGC 3D Tiles 1.1 (`tileset.json`
//! and one GLB per node in `tiles/`) and, for engines without a 3D Tiles plugin, the same GLBs
//! indexed with their placement in `gltf/index.json`.
//!
//! Frames. Content lives in one local frame: metres east and north of the region's centre in
//! the working CRS's axes, and up. `root.transform` maps it to ECEF (EPSG:4978): its columns are
//! PROJ's images of the local unit vectors at the centre, heights included (3D Tiles 1.1 §6.6),
//! so grid convergence and the projection's scale at the centre are in the transform, not left
//! as an error. Bounding volumes are boxes in that frame (§6.5.2), each node's grown to hold its
//! children's. `geometricError` comes from the LOD stage (measured); the tileset's own is the
//! root box's diagonal: the error of showing nothing, so clients always draw the root.

use crate::build_dir::remove_stale_temporaries;
use crate::build_dir::{stem, LodIndex, LodNode};
use crate::error::{Error, Io, Result};
use crate::glb;
use crate::mesh::ply;
use crate::plan::Plan;
use crate::texture::nodes::NodeTexturer;
use crate::vertex_classes::{class_colour, vertex_classes};
use crate::vertex_colours::{cloud_colours, surface_points_in, tiles_in};
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::Path;
use tiling::{Crs, CrsTransform, QuadKey};

/// What the stage did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TilesSummary {
    /// `tileset.json`.
    pub tileset: String,
    /// GLB files the tileset uses.
    pub glb_files: usize,
    /// GLB files written by this run (the others were already there, unchanged).
    pub glb_written: usize,
    /// Their total size (bytes).
    pub glb_bytes: u64,
    /// Texturing (`[texture]`), when on.
    pub texture: Option<TextureSummary>,
    /// `asset.tilesetVersion`.
    pub tileset_version: String,
    /// Wall time (s).
    pub seconds: f64,
}

/// What texturing did in this stage.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TextureSummary {
    /// Views used.
    pub views: usize,
    /// GLBs written by this run with a texture.
    pub nodes_textured: usize,
    /// GLBs written by this run that no view sees (vertex colours).
    pub nodes_untextured: usize,
    /// Faces of the textured GLBs written by this run, and those that took a view.
    pub faces: usize,
    /// See `faces`.
    pub faces_textured: usize,
    /// Per view: the region's colour gain and offset per channel.
    pub levels: Vec<([f64; 3], [f64; 3])>,
}

/// `[output]` settings of this stage.
#[derive(Clone, Copy, Debug)]
pub struct TilesOptions {
    /// GLB content with `KHR_mesh_quantization`.
    pub quantize: bool,
    /// The quantized content compressed with `KHR_draco_mesh_compression`.
    pub draco: bool,
}

impl TilesOptions {
    /// Checks `[output]`'s content keys; errors point at the offending key.
    pub fn from_region(region: &crate::config::Region) -> Result<TilesOptions> {
        let out = &region.file.output;
        if *out.draco.get_ref() && !out.quantize {
            return Err(region.error_at(
                &out.draco,
                "[output] draco = true needs quantize = true (Draco compresses the quantized \
                 integer positions losslessly); remove quantize = false or set draco = false",
            ));
        }
        Ok(TilesOptions {
            quantize: out.quantize,
            draco: *out.draco.get_ref(),
        })
    }
}

/// A box in the local frame: centre and half extents.
#[derive(Clone, Copy, Debug)]
struct Box3 {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Box3 {
    fn union(self, o: Box3) -> Box3 {
        Box3 {
            lo: std::array::from_fn(|a| self.lo[a].min(o.lo[a])),
            hi: std::array::from_fn(|a| self.hi[a].max(o.hi[a])),
        }
    }
    fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|a| 0.5 * (self.lo[a] + self.hi[a]))
    }
    /// 3D Tiles `box`: centre, then the three half-axis vectors. Half extents are padded by a
    /// millimetre so f32 content rounding never leaves the box.
    fn to_json(self) -> Value {
        let c = self.centre();
        let h: [f64; 3] = std::array::from_fn(|a| 0.5 * (self.hi[a] - self.lo[a]) + 0.001);
        json!([c[0], c[1], c[2], h[0], 0.0, 0.0, 0.0, h[1], 0.0, 0.0, 0.0, h[2]])
    }
    fn diagonal(&self) -> f64 {
        (0..3)
            .map(|a| (self.hi[a] - self.lo[a]).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// The local frame's origin in the working CRS: the centre of the region's bounds and of the
/// world grid's height range, rounded to metres.
fn frame_origin(plan: &Plan, z_range: [f64; 2]) -> [f64; 3] {
    let b = plan.shape.bounds();
    [
        ((b.min[0] + b.max[0]) * 0.5).round(),
        ((b.min[1] + b.max[1]) * 0.5).round(),
        ((z_range[0] + z_range[1]) * 0.5).round(),
    ]
}

/// `root.transform` (column-major 4×4) from the local frame at `origin` (working CRS) to ECEF.
pub fn enu_to_ecef(crs: &str, origin: [f64; 3]) -> Result<[f64; 16]> {
    let from = Crs::parse(crs).map_err(|e| Error::Internal(format!("working CRS: {e}")))?;
    let ecef = Crs::parse("EPSG:4978").map_err(|e| Error::Internal(format!("EPSG:4978: {e}")))?;
    let t = CrsTransform::new(&from, &ecef)
        .map_err(|e| Error::Internal(format!("working CRS to ECEF: {e}")))?;
    // The centre and one metre along each axis, central differences.
    let steps: [[f64; 3]; 7] = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    let mut x: Vec<f64> = steps.iter().map(|s| origin[0] + s[0]).collect();
    let mut y: Vec<f64> = steps.iter().map(|s| origin[1] + s[1]).collect();
    let mut z: Vec<f64> = steps.iter().map(|s| origin[2] + s[2]).collect();
    t.transform(&mut x, &mut y, &mut z)
        .map_err(|e| Error::Internal(format!("ECEF transform: {e}")))?;
    if x.iter().chain(&y).chain(&z).any(|v| !v.is_finite()) {
        return Err(Error::Internal(format!(
            "PROJ cannot place the region centre {origin:?} ({crs}) on the globe"
        )));
    }
    let col = |k: usize| -> [f64; 3] {
        [
            (x[k] - x[k + 1]) / 2.0,
            (y[k] - y[k + 1]) / 2.0,
            (z[k] - z[k + 1]) / 2.0,
        ]
    };
    let (ex, ey, ez) = (col(1), col(3), col(5));
    Ok([
        ex[0], ex[1], ex[2], 0.0, ey[0], ey[1], ey[2], 0.0, ez[0], ez[1], ez[2], 0.0, x[0], y[0],
        z[0], 1.0,
    ])
}

/// Writes the GLBs and `gltf/index.json` from `lod/index.json`, and returns the tileset for
/// the publish stage to switch to (with the summary).
pub fn write_tiles(
    plan: &Plan,
    opts: &TilesOptions,
    mut texture: Option<NodeTexturer>,
    pb: &ProgressBar,
) -> Result<(TilesSummary, Value)> {
    let t = std::time::Instant::now();
    let index = LodIndex::load(plan, "run the build again")?;
    let meshes = crate::build_dir::MeshIndex::load(plan, "run the build again")?;
    let frame = Frame::new(plan, &index, &meshes, opts.quantize)?;
    let by_key: HashMap<QuadKey, &LodNode> = index.nodes.iter().map(|n| (n.key, n)).collect();
    if let Some(t) = &mut texture {
        pb.set_message("levelling the images' colours");
        let roots: Vec<&str> = index
            .roots
            .iter()
            .filter_map(|k| by_key.get(k).map(|n| n.digest.as_str()))
            .collect();
        t.estimate_levels(&read_roots(plan, &index)?, &roots.join(" "))?;
    }
    // The chunk store's tiles: every vertex's class and colour, and the colours of faces no
    // view sees.
    let manifest = Some(tiling::Manifest::load(&plan.manifest_path()).map_err(|e| {
        Error::Resumable(format!(
            "the chunk store's manifest: {e}; run the build again"
        ))
    })?);
    let tiles_dir = plan.out_dir.join("tiles");
    std::fs::create_dir_all(&tiles_dir).map_err(|e| Error::io(Io::Create, &tiles_dir, e))?;
    remove_stale_temporaries(&tiles_dir)?;
    remove_stale_temporaries(&plan.out_dir)?;
    pb.set_length(index.nodes.len() as u64);
    pb.set_position(0);
    pb.set_message(if texture.is_some() {
        "texturing and writing GLB tiles"
    } else {
        "writing GLB tiles"
    });
    let _ = std::fs::remove_file(tiles_dir.join("digests.json")); // before names had digests
    let contributions = border_contributions(plan, &frame.world, &index, frame.origin)?;
    let shared = level_sums(&index, &contributions);
    let nodes = Nodes {
        plan,
        opts,
        index: &index,
        by_key: &by_key,
        frame: &frame,
        texture: texture.as_ref(),
        manifest: manifest.as_ref(),
        shared: &shared,
    };
    let file_of = nodes.file_names(&contributions);
    let written: Vec<Result<(u64, Option<Written>)>> = index
        .nodes
        .par_iter()
        .map(|n| {
            let out = tiles_dir.join(&file_of[&n.key]);
            let r = match std::fs::metadata(&out) {
                Ok(m) => Ok((m.len(), None)),
                Err(_) => nodes.write(n, &out).map(|(b, w)| (b, Some(w))),
            };
            pb.inc(1);
            r
        })
        .collect();
    let mut glb_bytes = 0;
    let mut glb_written = 0;
    let mut tex_summary = texture.as_ref().map(|t| TextureSummary {
        views: t.view_count(),
        levels: t.levels().iter().map(|l| (l.gain, l.offset)).collect(),
        ..TextureSummary::default()
    });
    for s in written {
        let (n, w) = s?;
        glb_bytes += n;
        let Some(w) = w else { continue };
        glb_written += 1;
        if let Some(t) = &mut tex_summary {
            if w.textured {
                t.nodes_textured += 1;
                t.faces += w.faces;
                t.faces_textured += w.faces_textured;
            } else {
                t.nodes_untextured += 1;
            }
        }
    }
    if let Some(t) = tex_summary.as_ref().filter(|t| t.nodes_untextured > 0) {
        tracing::warn!(
            "{} of {} nodes written lie outside every image of [texture] (e.g. beyond the \
             orthophotos' cover): they keep the point cloud's colours",
            t.nodes_untextured,
            t.nodes_untextured + t.nodes_textured
        );
    }
    let version = {
        let mut h = blake3::Hasher::new();
        // The content names carry every node's digest and the frame.
        h.update(format!("{} {} {:?}", plan.name, plan.crs, frame.transform).as_bytes());
        for n in &index.nodes {
            h.update(file_of[&n.key].as_bytes());
        }
        h.finalize().to_hex()[..16].to_string()
    };
    let tileset = tileset_json(plan, &frame, &index, &by_key, &file_of, &version)?;
    write_gltf_index(plan, &frame, &index, &file_of)?;
    let summary = TilesSummary {
        tileset: plan.out_dir.join("tileset.json").display().to_string(),
        glb_files: index.nodes.len(),
        glb_written,
        glb_bytes,
        texture: tex_summary,
        tileset_version: version,
        seconds: t.elapsed().as_secs_f64(),
    };
    Ok((summary, tileset))
}

/// Where the content sits: the output frame, each level's quantization step and each node's
/// bounding box in the frame.
struct Frame {
    /// The frame's origin (working CRS).
    origin: [f64; 3],
    /// The frame (east, north, up at the origin) to ECEF, column-major.
    transform: [f64; 16],
    /// The world grid's height range (working CRS).
    z_range: [f64; 2],
    world: crate::build_dir::WorldGrid,
    /// Quantization step per level (m); empty unless `[output] quantize`.
    quanta: HashMap<u8, f64>,
    /// Each node's box in the frame, holding its children's.
    boxes: HashMap<QuadKey, Box3>,
}

impl Frame {
    fn new(
        plan: &Plan,
        index: &LodIndex,
        meshes: &crate::build_dir::MeshIndex,
        quantize: bool,
    ) -> Result<Frame> {
        // The frame and the height ramp come from the region and its world grid, not from the
        // content, so a changed tile does not move the frame and rewrite every GLB.
        let z_range = meshes.z_range;
        let origin = frame_origin(plan, z_range);
        let transform = enu_to_ecef(&plan.crs, origin)?;
        // Quantization step per level: the power of two of metres at which half a level-L
        // node's footprint (tile size × 2^L) and half the world grid's height fit 16 bits
        // around the node's centre (content stays inside its footprint). One step per level,
        // so neighbours on a level dequantize shared border vertices identically, and it
        // depends on the grid only, so unchanged nodes keep their bytes.
        let mut quanta: HashMap<u8, f64> = HashMap::new();
        if quantize {
            for n in &index.nodes {
                let width = plan.grid.tile_size * f64::from(1u32 << n.key.level.min(30));
                let half = (0.5 * width).max(0.5 * (z_range[1] - z_range[0]));
                let q = 2f64.powf(((half + 1.0) / 32000.0).log2().ceil());
                quanta.insert(n.key.level, q);
            }
        }
        // A node's skirt stays within its mesh's extent in x and y, and within its depth of
        // the mesh in height (up too: under a canopy, inside the surface is above its border).
        let skirt = |n: &LodNode, a: usize| if a == 2 { n.skirt } else { 0.0 };
        // Quantized positions are rounded to the level's step: the box holds them a step wider.
        let pad = |n: &LodNode| quanta.get(&n.key.level).copied().unwrap_or(0.0);
        let local = |n: &LodNode| Box3 {
            lo: std::array::from_fn(|a| n.min[a] - origin[a] - skirt(n, a) - pad(n)),
            hi: std::array::from_fn(|a| n.max[a] - origin[a] + skirt(n, a) + pad(n)),
        };
        // Boxes bottom-up: own content and every child's box.
        let mut boxes: HashMap<QuadKey, Box3> = HashMap::new();
        for n in &index.nodes {
            let mut b = local(n);
            for c in &n.children {
                b = b.union(boxes[c]);
            }
            boxes.insert(n.key, b);
        }
        Ok(Frame {
            origin,
            transform,
            z_range,
            world: meshes.world(),
            quanta,
            boxes,
        })
    }
}

/// What writing a node's GLB reads.
struct Nodes<'a> {
    plan: &'a Plan,
    opts: &'a TilesOptions,
    index: &'a LodIndex,
    by_key: &'a HashMap<QuadKey, &'a LodNode>,
    frame: &'a Frame,
    texture: Option<&'a NodeTexturer>,
    manifest: Option<&'a tiling::Manifest>,
    /// Per level, the summed normals of the border vertices its nodes share.
    shared: &'a HashMap<u8, glb::SharedNormals>,
}

impl Nodes<'_> {
    /// Each node's GLB name: its stem and the digest of everything its bytes depend on. An
    /// existing file is this content, complete (written atomically), and published files are
    /// never overwritten.
    fn file_names(
        &self,
        contributions: &HashMap<QuadKey, Vec<BorderSum>>,
    ) -> HashMap<QuadKey, String> {
        let (origin, z_range) = (self.frame.origin, self.frame.z_range);
        let texture_digest = self.texture.map(NodeTexturer::digest);
        self.index
            .nodes
            .iter()
            .map(|n| {
                let c = self.frame.boxes[&n.key].centre();
                let q = self.frame.quanta.get(&n.key.level);
                let mut text = format!(
                    "{} {origin:?} {c:?} {z_range:?} {q:?} {}",
                    n.digest,
                    env!("CARGO_PKG_VERSION")
                );
                if n.skirt > 0.0 {
                    text += &format!(" skirt {} {:?}", n.skirt, skirt_sides(self.by_key, n.key));
                }
                if let Some(d) = &texture_digest {
                    text += &format!(" texture {d}");
                }
                if self.opts.draco {
                    text += &format!(" draco {} {}", glb::draco::VERSION, glb::draco::SPEED);
                }
                for t in node_trees(self.index, n) {
                    text += &format!(" trees {}", t.digest);
                }
                // Textured, its neighbours occlude it; untextured, they only share its border
                // normals.
                if texture_digest.is_some() {
                    for k in same_level_neighbours(self.by_key, n.key) {
                        text += &format!(" {}", self.by_key[&k].digest);
                    }
                }
                text += &format!(" classes {}", crate::vertex_classes::VERSION);
                text += &format!(
                    " shared normals {SHARED_NORMALS_VERSION} {}",
                    border_digest(&contributions[&n.key], &self.shared[&n.key.level])
                );
                let h = crate::build_dir::reuse::name_digest(&text);
                (n.key, format!("{}-{h}.glb", stem(&n.key)))
            })
            .collect()
    }

    /// Writes node `n`'s GLB to `out` (atomically): its mesh, skirt and trees, textured when
    /// `[texture]` is set, with each vertex's class and colour. Returns its bytes and what it
    /// holds.
    fn write(&self, n: &LodNode, out: &Path) -> Result<(u64, Written)> {
        let (plan, origin) = (self.plan, self.frame.origin);
        let mut m = read_node(plan, n)?;
        // The skirt's faces go last (texturing keeps the face order).
        let skirt_faces = if n.skirt > 0.0 {
            let planes = crate::build_dir::border_planes(plan, &self.frame.world, n.key);
            let sides = skirt_sides(self.by_key, n.key);
            let s = crate::skirts::skirt_sides(&m, planes, n.skirt, sides);
            m.append(&s);
            s.faces.len()
        } else {
            0
        };
        let trees = tallest_trees(plan, self.index, n)?;
        let tex = match self.texture {
            Some(t) => self.texture_node(t, n, &m)?,
            None => None,
        };
        if tex
            .as_ref()
            .is_some_and(|t| t.textured.mesh.faces.len() != m.faces.len())
        {
            return Err(Error::Internal(format!(
                "node {}: texturing changed the faces (the skirt must stay last)",
                stem(&n.key)
            )));
        }
        // Faces no view sees keep the point cloud's colour.
        let colours = match (&tex, self.manifest) {
            (Some(t), Some(mf)) if t.textured.textured.iter().any(|x| !x) => {
                let want: Vec<bool> = t.textured.textured.iter().map(|x| !x).collect();
                Some(cloud_colours(plan, mf, &t.textured.mesh.vertices, &want)?)
            }
            _ => None,
        };
        // Each written vertex's class and colour ([`crate::vertex_classes`]).
        let written = tex
            .as_ref()
            .map_or(&m.vertices, |t| &t.textured.mesh.vertices);
        let bounds = [n.min[0], n.min[1], n.max[0], n.max[1]];
        let found = match self.manifest {
            Some(mf) => vertex_classes(plan, mf, n.key, bounds, written)?,
            None => vec![None; written.len()],
        };
        let codes: Vec<u8> = found.iter().map(|c| c.map_or(1, |c| c.class)).collect();
        let vertex_colours: Vec<[u8; 3]> = found
            .iter()
            .zip(&codes)
            .map(|(f, &c)| f.and_then(|f| f.rgb).unwrap_or_else(|| class_colour(c)))
            .collect();
        let has_trees = !trees.faces.is_empty();
        let features = glb::features::Features::new(&codes, has_trees);
        let info = glb::VertexInfo {
            colours: &vertex_colours,
            features: &features,
        };
        let local = |mut m: crate::mesh::Mesh| {
            for v in &mut m.vertices {
                for a in 0..3 {
                    v[a] -= origin[a];
                }
            }
            m
        };
        let c = self.frame.boxes[&n.key].centre();
        let zr = self.frame.z_range.map(|z| z - origin[2]);
        let q = self.frame.quanta.get(&n.key.level).copied();
        let w = Written {
            faces: m.faces.len(),
            faces_textured: tex.as_ref().map_or(0, |t| t.textured_faces),
            textured: tex.is_some(),
        };
        let sh = self.shared.get(&n.key.level);
        let trees = Some(local(trees));
        let tr = trees.as_ref();
        let bytes = match tex {
            None => {
                glb::write_glb_shared(&local(m), skirt_faces, c, zr, q, None, sh, tr, Some(&info))
            }
            Some(t) => glb::write_glb_shared(
                &local(t.textured.mesh),
                skirt_faces,
                c,
                zr,
                q,
                Some(&glb::GlbTexture {
                    uv: &t.textured.uv,
                    textured: &t.textured.textured,
                    image: &t.image,
                    mime: t.mime,
                    colours: colours.as_deref(),
                }),
                sh,
                tr,
                Some(&info),
            ),
        }
        .ok_or_else(|| Error::Internal(format!("node {}: does not fit 16 bits", stem(&n.key))))?;
        let bytes = if self.opts.draco {
            glb::draco::compress(&bytes, glb::draco::SPEED)
                .map_err(|e| Error::Internal(format!("node {}: Draco: {e}", stem(&n.key))))?
        } else {
            bytes
        };
        tiling::atomic::write_atomic(out, &bytes).map_err(|e| Error::io(Io::Write, out, e))?;
        Ok((bytes.len() as u64, w))
    }

    /// Node `n`'s mesh `m` textured by `t` (`None` where no image sees it).
    fn texture_node(
        &self,
        t: &NodeTexturer,
        n: &LodNode,
        m: &crate::mesh::Mesh,
    ) -> Result<Option<crate::texture::nodes::NodeTexture>> {
        let plan = self.plan;
        // The neighbours' surface near the node hides what it hides. (Not the trees: their
        // hulls are coarser than the crowns, and as occluders they hid a third of the ground
        // the LiDAR sees from above in the orthophoto test, ground PSNR 16.8 dB against 26 dB.)
        let occluders = skirt_occluders(plan, self.by_key, n)?;
        // A parent's footprint holds several tiles: fewer texels per pixel, as its geometric
        // error grows with its side. A parent with no geometric error (its children's
        // surface, unsimplified) is never refined by a client: it keeps its leaves' texels.
        let area = (n.max[0] - n.min[0]) * (n.max[1] - n.min[1]);
        let scale = if n.key.level == 0 || n.error == 0.0 {
            1.0
        } else {
            (plan.grid.tile_size.powi(2) / area.max(1.0))
                .sqrt()
                .min(1.0)
        };
        let raster = match (self.manifest, t.bakes_points()) {
            (Some(mf), true) => {
                let b = [n.min[0], n.min[1], n.max[0], n.max[1]];
                let tiles = tiles_in(plan, mf, b);
                let stored: u64 = tiles.iter().map(|t| t.count).sum();
                let area: f64 = tiles
                    .iter()
                    .map(|t| {
                        let s = plan.grid.skirt_bounds(t.key);
                        (s.max[0] - s.min[0]) * (s.max[1] - s.min[1])
                    })
                    .sum();
                match t.raster(b, stored, area, scale) {
                    Some(mut r) => {
                        surface_points_in(plan, &tiles, b, |p, c| r.add(p, c))?;
                        r.finish()
                    }
                    None => None,
                }
            }
            _ => None,
        };
        t.texture(m, &occluders, scale, raster)
    }
}

/// `tileset.json`: the LOD tree with each node's box, geometric error and GLB, placed by the
/// frame's transform.
fn tileset_json(
    plan: &Plan,
    frame: &Frame,
    index: &LodIndex,
    by_key: &HashMap<QuadKey, &LodNode>,
    file_of: &HashMap<QuadKey, String>,
    version: &str,
) -> Result<Value> {
    let boxes = &frame.boxes;
    fn go(
        n: &LodNode,
        by_key: &HashMap<QuadKey, &LodNode>,
        boxes: &HashMap<QuadKey, Box3>,
        file_of: &HashMap<QuadKey, String>,
    ) -> Value {
        let mut v = json!({
            "boundingVolume": { "box": boxes[&n.key].to_json() },
            "geometricError": n.error,
            "refine": "REPLACE",
            "content": { "uri": format!("tiles/{}", file_of[&n.key]) },
        });
        if !n.children.is_empty() {
            v["children"] = Value::Array(
                n.children
                    .iter()
                    .map(|c| go(by_key[c], by_key, boxes, file_of))
                    .collect(),
            );
        }
        v
    }
    let tile = |n: &LodNode| go(n, by_key, boxes, file_of);
    let roots: Vec<&LodNode> = index.roots.iter().map(|k| by_key[k]).collect();
    let all = roots
        .iter()
        .map(|n| boxes[&n.key])
        .reduce(Box3::union)
        .ok_or_else(|| Error::Internal("no LOD nodes: the region has no surface".into()))?;
    let top_error = roots.iter().map(|n| n.error).fold(0.0, f64::max);
    let mut root = if roots.len() == 1 {
        tile(roots[0])
    } else {
        json!({
            "boundingVolume": { "box": all.to_json() },
            "geometricError": top_error.max(all.diagonal() / 4.0),
            "refine": "REPLACE",
            "children": roots.iter().map(|n| tile(n)).collect::<Vec<_>>(),
        })
    };
    let transform = frame.transform;
    root["transform"] = json!(transform);
    Ok(json!({
        "asset": {
            "version": "1.1",
            "tilesetVersion": version,
            "generator": format!("citytile {}", env!("CARGO_PKG_VERSION")),
        },
        "extras": {
            "crs": plan.crs,
            "frame_origin": frame.origin,
            "origin_lon_lat_height": geodetic([transform[12], transform[13], transform[14]]),
            "region": plan.name,
        },
        "geometricError": all.diagonal().max(top_error * 2.0),
        "root": root,
    }))
}

/// The plain glTF index, `gltf/index.json`: every GLB with its placement.
fn write_gltf_index(
    plan: &Plan,
    frame: &Frame,
    index: &LodIndex,
    file_of: &HashMap<QuadKey, String>,
) -> Result<()> {
    let origin = frame.origin;
    let gltf_dir = plan.out_dir.join("gltf");
    std::fs::create_dir_all(&gltf_dir).map_err(|e| Error::io(Io::Create, &gltf_dir, e))?;
    remove_stale_temporaries(&gltf_dir)?;
    let entries: Vec<Value> = index
        .nodes
        .iter()
        .map(|n| {
            let c = frame.boxes[&n.key].centre();
            json!({
                "level": n.key.level,
                "i": n.key.i,
                "j": n.key.j,
                "file": format!("../tiles/{}", file_of[&n.key]),
                "geometric_error": n.error,
                "faces": n.faces,
                "centre_local": c,
                "centre_crs": [c[0] + origin[0], c[1] + origin[1], c[2] + origin[2]],
            })
        })
        .collect();
    let gi = json!({
        "crs": plan.crs,
        "frame_origin_crs": origin,
        "axes": "GLB is Y-up: glTF x = east (CRS x), y = up, z = −north (−CRS y); each GLB's node translation is its centre_local, so loading every GLB of one level at the scene origin rebuilds the city around frame_origin_crs",
        "levels": index.nodes.iter().map(|n| n.key.level).max().unwrap_or(0) + 1,
        "nodes": entries,
        "tiles": per_tile(index, file_of),
    });
    let p = gltf_dir.join("index.json");
    tiling::atomic::write_if_changed(&p, &serde_json::to_vec_pretty(&gi).expect("json"))
        .map_err(|e| Error::io(Io::Write, &p, e))?;
    Ok(())
}

/// What writing one GLB did.
struct Written {
    faces: usize,
    faces_textured: usize,
    textured: bool,
}

/// A node's mesh (world coordinates).
/// Triangles of trees a node above the leaves draws at most (the tallest of its leaves'
/// trees; the leaves draw all of theirs).
const TREE_TRIANGLES_PER_NODE: usize = 16_384;

/// The tree layers of the leaves under `n` (its own for a leaf), in index order.
fn node_trees<'a>(index: &'a LodIndex, n: &LodNode) -> Vec<&'a crate::build_dir::TreeLayer> {
    let l = n.key.level;
    index
        .nodes
        .iter()
        .filter(|m| {
            m.key.level == 0
                && m.key.i.div_euclid(1 << l) == n.key.i
                && m.key.j.div_euclid(1 << l) == n.key.j
        })
        .filter_map(|m| m.trees.as_ref())
        .collect()
}

/// The trees node `n` draws: a leaf all of its own; a node above, the tallest of its leaves'
/// up to [`TREE_TRIANGLES_PER_NODE`] (ties by position), so a view that stops above the leaves
/// still shows the city's trees.
fn tallest_trees(plan: &Plan, index: &LodIndex, n: &LodNode) -> Result<crate::mesh::Mesh> {
    let mut all = crate::mesh::Mesh::default();
    for t in node_trees(index, n).into_iter().filter(|t| t.faces > 0) {
        all.append(&read_mesh_file(&plan.out_dir.join(&t.file))?);
    }
    if n.key.level == 0 || all.faces.len() <= TREE_TRIANGLES_PER_NODE {
        return Ok(all);
    }
    // Every tree is the same number of vertices and faces, one after the other.
    let (nv, nf) = (
        crate::trees::VERTICES_PER_TREE,
        crate::trees::TRIANGLES_PER_TREE,
    );
    let count = all.faces.len() / nf;
    let height = |t: usize| {
        let v = &all.vertices[t * nv..(t + 1) * nv];
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p[2]), h.max(p[2]))
            });
        (hi - lo, v[0])
    };
    let mut order: Vec<usize> = (0..count).collect();
    order.sort_by(|&a, &b| {
        let (ha, pa) = height(a);
        let (hb, pb) = height(b);
        hb.total_cmp(&ha)
            .then(pa.map(f64::to_bits).cmp(&pb.map(f64::to_bits)))
    });
    order.truncate(TREE_TRIANGLES_PER_NODE / nf);
    order.sort_unstable();
    let mut out = crate::mesh::Mesh::default();
    for t in order {
        let (from, to) = ((t * nv) as u32, out.vertices.len() as u32);
        out.vertices
            .extend_from_slice(&all.vertices[t * nv..(t + 1) * nv]);
        out.faces.extend(
            all.faces[t * nf..(t + 1) * nf]
                .iter()
                .map(|f| f.map(|v| v - from + to)),
        );
    }
    Ok(out)
}

fn read_mesh_file(path: &std::path::Path) -> Result<crate::mesh::Mesh> {
    std::fs::File::open(path)
        .and_then(ply::read)
        .map_err(|e| Error::Resumable(format!("{}: {e}; run the build again", path.display())))
}

fn read_node(plan: &Plan, n: &LodNode) -> Result<crate::mesh::Mesh> {
    let path = plan.out_dir.join(&n.file);
    std::fs::File::open(&path)
        .and_then(ply::read)
        .map_err(|e| Error::Resumable(format!("{}: {e}; run the build again", path.display())))
}

/// The LOD roots' meshes, merged (what the region's colour levels are estimated on).
fn read_roots(plan: &Plan, index: &LodIndex) -> Result<crate::mesh::Mesh> {
    let mut all = crate::mesh::Mesh::default();
    for k in &index.roots {
        let n = index
            .nodes
            .iter()
            .find(|n| n.key == *k)
            .ok_or_else(|| Error::Internal(format!("LOD root {} has no node", stem(k))))?;
        all.append(&read_node(plan, n)?);
    }
    Ok(all)
}

/// The nodes of `k`'s level that touch it (up to eight), in key order.
/// Version of the shared border normals (part of every GLB's name).
const SHARED_NORMALS_VERSION: u32 = 1;

/// Each node's [`glb::border_normal_sums`] in the GLBs' local frame (working CRS less
/// `origin`), from `lod/borders/<key>.json` while the node and the frame are unchanged (not in
/// `tiles/`, whose files are published and never rewritten). A
/// vertex lies on a node's border when it lies on its border planes; neighbouring nodes of a
/// level share their border vertices bit for bit (the stitch and the locked simplification keep
/// them).
fn border_contributions(
    plan: &Plan,
    world: &crate::build_dir::WorldGrid,
    index: &LodIndex,
    origin: [f64; 3],
) -> Result<HashMap<QuadKey, Vec<BorderSum>>> {
    let dir = crate::build_dir::lod_dir(plan).join("borders");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(Io::Create, &dir, e))?;
    remove_stale_temporaries(&dir)?;
    let out: Vec<(QuadKey, Vec<BorderSum>)> = index
        .nodes
        .par_iter()
        .map(|n| {
            let digest = format!("{SHARED_NORMALS_VERSION} {} {origin:?}", n.digest);
            let path = dir.join(format!("{}.json", stem(&n.key)));
            let sums = crate::json_cache::reuse_or_make(&path, &digest, || {
                let mut m = read_node(plan, n)?;
                for v in &mut m.vertices {
                    for a in 0..3 {
                        v[a] -= origin[a];
                    }
                }
                // The border planes in the same local frame.
                let world_planes = crate::build_dir::border_planes(plan, world, n.key);
                let planes: [[f64; 2]; 2] =
                    std::array::from_fn(|a| world_planes[a].map(|e| e - origin[a]));
                Ok(glb::border_normal_sums(&m, |p| {
                    crate::build_dir::on_planes(&planes, p)
                }))
            })?;
            Ok((n.key, sums))
        })
        .collect::<Result<_>>()?;
    let keep: std::collections::HashSet<String> = index
        .nodes
        .iter()
        .map(|n| format!("{}.json", stem(&n.key)))
        .collect();
    crate::build_dir::remove_stale(&dir, "json", &keep)?;
    Ok(out.into_iter().collect())
}

/// A border vertex's position bits and its normal sum.
type BorderSum = ([u64; 3], [f64; 3]);

/// Per level: the shared normals of its nodes, their contributions added in index order.
fn level_sums(
    index: &LodIndex,
    contributions: &HashMap<QuadKey, Vec<BorderSum>>,
) -> HashMap<u8, glb::SharedNormals> {
    let mut out: HashMap<u8, glb::SharedNormals> = HashMap::new();
    for n in &index.nodes {
        let sums = out.entry(n.key.level).or_default();
        for (k, s) in &contributions[&n.key] {
            let e = sums.entry(*k).or_default();
            for a in 0..3 {
                e[a] += s[a];
            }
        }
    }
    out
}

/// Digest of the shared normals at a node's border vertices: what its neighbours give its GLB.
fn border_digest(own: &[BorderSum], sums: &glb::SharedNormals) -> String {
    let mut h = blake3::Hasher::new();
    for (k, _) in own {
        for c in sums[k] {
            h.update(&c.to_bits().to_le_bytes());
        }
    }
    h.finalize().to_hex()[..16].to_string()
}

/// The border planes of node `k` that get a skirt: those with a node of its level beyond (not
/// the region's edge, where a skirt would close nothing and hang below the city).
fn skirt_sides(by_key: &HashMap<QuadKey, &LodNode>, k: QuadKey) -> [[bool; 2]; 2] {
    let beyond = |di: i32, dj: i32| {
        by_key.contains_key(&QuadKey {
            level: k.level,
            i: k.i + di,
            j: k.j + dj,
        })
    };
    [[beyond(-1, 0), beyond(1, 0)], [beyond(0, -1), beyond(0, 1)]]
}

fn same_level_neighbours<'a>(
    by_key: &'a HashMap<QuadKey, &LodNode>,
    k: QuadKey,
) -> impl Iterator<Item = QuadKey> + 'a {
    (-1..=1)
        .flat_map(move |dj| (-1..=1).map(move |di| (di, dj)))
        .filter(|&d| d != (0, 0))
        .map(move |(di, dj)| QuadKey {
            level: k.level,
            i: k.i + di,
            j: k.j + dj,
        })
        .filter(|n| by_key.contains_key(n))
}

/// The neighbours' faces within a skirt of node `n` (the tiling skirt, at least 4 m, grown
/// with the node's footprint over a tile's): what can hide `n`'s faces from a camera across
/// its border.
fn skirt_occluders(
    plan: &Plan,
    by_key: &HashMap<QuadKey, &LodNode>,
    n: &LodNode,
) -> Result<crate::mesh::Mesh> {
    let side = (n.max[0] - n.min[0]).max(n.max[1] - n.min[1]);
    let reach = plan.grid.skirt.max(4.0) * (side / plan.grid.tile_size).max(1.0);
    let (lo, hi) = (
        [n.min[0] - reach, n.min[1] - reach],
        [n.max[0] + reach, n.max[1] + reach],
    );
    let mut all = crate::mesh::Mesh::default();
    for k in same_level_neighbours(by_key, n.key) {
        let mut m = read_node(plan, by_key[&k])?;
        let near = |p: &[f64; 3]| p[0] >= lo[0] && p[0] <= hi[0] && p[1] >= lo[1] && p[1] <= hi[1];
        let vertices = std::mem::take(&mut m.vertices);
        let faces: Vec<[u32; 3]> = m
            .faces
            .iter()
            .filter(|f| f.iter().any(|&v| near(&vertices[v as usize])))
            .copied()
            .collect();
        m = crate::mesh::Mesh {
            vertices,
            faces,
            density: None,
        };
        m.compact();
        all.append(&m);
    }
    Ok(all)
}

/// Longitude, latitude (degrees) and ellipsoidal height (m) of an ECEF point on WGS 84
/// (Bowring's iteration).
pub fn geodetic(p: [f64; 3]) -> [f64; 3] {
    let (a, f) = (6_378_137.0f64, 1.0 / 298.257_223_563);
    let e2 = f * (2.0 - f);
    let lon = p[1].atan2(p[0]);
    let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
    let mut lat = p[2].atan2(r * (1.0 - e2));
    let mut h = 0.0;
    for _ in 0..6 {
        let n = a / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        h = r / lat.cos() - n;
        lat = p[2].atan2(r * (1.0 - e2 * n / (n + h)));
    }
    [lon.to_degrees(), lat.to_degrees(), h]
}

/// For every full-resolution tile, the GLB that holds it at each LOD level, finest first (a
/// node carried up unchanged covers several levels).
fn per_tile(index: &LodIndex, file_of: &HashMap<QuadKey, String>) -> Vec<Value> {
    let by_key: HashMap<QuadKey, &LodNode> = index.nodes.iter().map(|n| (n.key, n)).collect();
    let mut parent: HashMap<QuadKey, QuadKey> = HashMap::new();
    for n in &index.nodes {
        for c in &n.children {
            parent.insert(*c, n.key);
        }
    }
    index
        .nodes
        .iter()
        .filter(|n| n.key.level == 0)
        .map(|leaf| {
            let mut chain = vec![leaf.key];
            while let Some(p) = parent.get(chain.last().expect("non-empty")) {
                chain.push(*p);
            }
            let levels: Vec<Value> = chain
                .iter()
                .map(|k| {
                    json!({
                        "level": k.level,
                        "file": format!("../tiles/{}", file_of[k]),
                        "geometric_error": by_key[k].error,
                    })
                })
                .collect();
            json!({ "key": format!("{}_{}", leaf.key.i, leaf.key.j), "levels": levels })
        })
        .collect()
}
