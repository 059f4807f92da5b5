//! The LOD stage of `citytile build`: a quadtree over the stitched tiles. Leaves are the
//! published leaves, each stitched tile simplified to `[mesh] simplify_error` with its border
//! locked ([`crate::simplify::to_bounds`]); each node above is its (up to) four children merged
//! and simplified with meshoptimizer to the `[lod]` triangle budget.
//!
//! A leaf much larger than the budget enters its parent through a *proxy*: the leaf
//! simplified on its own to the budget, its tile border locked (see [`PROXY_ABOVE`]). So every
//! node is made from at most four meshes of at most twice the budget, and a changed tile costs
//! one proxy plus one budget-sized simplification per ancestor, instead of re-simplifying its
//! four-tile parent from full resolution (a changed source then costs about its share of the
//! tiles, not a quarter of the pyramid).
//!
//! With `[lod] method = "extract"` a leaf's proxy is instead its own solution
//! extracted on a coarser grid by the mesh stage, which meets its neighbours' proxies exactly;
//! every node then records the skirt depth its border needs where a client draws it beside a
//! full-resolution tile (the measured distance between the two borders, [`crate::skirts`]),
//! and the GLB writer adds the skirt.
//!
//! Crack-free at every level: the children meet with bit-identical vertices (see
//! [`crate::seams`]), so merging welds them exactly, and the vertices on the node's outer
//! border are locked during simplification. A border vertex is never moved or removed, and
//! the border edges between them survive, so two neighbouring nodes keep the same full-
//! resolution border and meet exactly on every level (tested).
//!
//! Geometric error (3D Tiles 1.1 §6.7: the metric error of rendering this node instead of the
//! published leaves) is measured: the largest (or 99th percentile) distance between
//! the node's surface and its children's, both ways (every child vertex to the node's
//! triangles, every node face centroid to the children's triangles), plus the children's own
//! error — an upper bound on the deviation from the published leaves by the triangle
//! inequality, and never less than a child's.

use crate::build_dir::remove_stale_temporaries;
use crate::build_dir::reuse::{digest, reusable};
use crate::config::Region;
pub use crate::config::{ErrorMetric, ProxyMethod};
use crate::error::{Error, Io, Result};

mod leaf_pieces;
mod leaf_trees;
use crate::build_dir::{
    border_planes, stem, LodIndex, LodNode, MeshIndex, Part, WorldGrid, LOD_VERSION,
};
use crate::mesh::deviation::deviation;
use crate::mesh::{merge, ply, Mesh, INTERMEDIATE_EXT};
use crate::plan::Plan;
use crate::simplify::to_budget;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use tiling::QuadKey;

/// A leaf gets a proxy only above this many times the budget; below, it enters its parent
/// itself. Simplifying costs about its input size, so with a proxy a clean build pays for the
/// leaf *and* for four budget-sized meshes, and a stored proxy pays off only for a rebuild
/// that changes one leaf of four (leaf + 4·budget instead of 4·leaf: break-even at 4/3 of the
/// budget). At twice the budget a one-leaf change costs at most 1.33× what the proxy would,
/// the clean build is cheaper, and no proxy is stored: on the synthetic 10M city (leaves of
/// 190k faces against a 131k budget) proxies were a third of the input's size on disk.
pub const PROXY_ABOVE: usize = 2;

/// Validated `[lod]` settings.
#[derive(Clone, Debug)]
pub struct LodOptions {
    /// Triangle budget per node above the leaves.
    pub triangles: usize,
    /// Levels above the leaves (`None`: up to a single root).
    pub levels: Option<u32>,
    /// Error metric.
    pub metric: ErrorMetric,
    /// How a leaf enters its parent.
    pub method: ProxyMethod,
    /// `[mesh] simplify_error`: the error bound (m) of the published leaves.
    pub leaf_error: f64,
    /// `[mesh] vegetation_error`: the bound (m) where the nearest point is vegetation.
    pub vegetation_error: f64,
    /// `[mesh] min_piece_area` (m²): see [`leaf_pieces`].
    pub min_piece_area: f64,
    /// `[mesh] max_gap` (m; `None`: the default in cells): see [`crate::coverage`].
    pub max_gap: Option<f64>,
    /// `[mesh] neighbours` and `plane_tolerance`: the surface rule's (see
    /// [`crate::classes::surface_mask`]), as the mesh stage used them.
    pub surface_rule: (usize, f32),
}

impl LodOptions {
    /// Checks `[lod]`; errors point at the key.
    pub fn from_region(region: &Region) -> Result<LodOptions> {
        let l = &region.file.lod;
        let triangles = *l.triangles.get_ref();
        if triangles < 1024 {
            return Err(region.error_at(
                &l.triangles,
                "[lod] triangles must be at least 1024 (64k–256k suit streaming clients)",
            ));
        }
        let metric = *l.error_metric.get_ref();
        let method = *l.method.get_ref();
        let levels = match &l.levels {
            Some(v) if !(1..=24).contains(v.get_ref()) => {
                return Err(region.error_at(v, "[lod] levels must be between 1 and 24"))
            }
            v => v.as_ref().map(|v| *v.get_ref()),
        };
        let bound = |e: &toml::Spanned<f64>, key: &str, default: f64| {
            let v = *e.get_ref();
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(region.error_at(
                    e,
                    format!(
                        "[mesh] {key} must be a distance > 0 in metres (an error bound of the \
                         published leaves; default {default})"
                    ),
                ))
            }
        };
        let m = &region.file.mesh;
        let leaf_error = bound(
            &m.simplify_error,
            "simplify_error",
            crate::config::DEFAULT_SIMPLIFY_ERROR,
        )?;
        let vegetation_error = bound(
            &m.vegetation_error,
            "vegetation_error",
            crate::config::DEFAULT_VEGETATION_ERROR,
        )?;
        let min_piece_area = *m.min_piece_area.get_ref();
        if min_piece_area.is_nan() || min_piece_area < 0.0 {
            return Err(region.error_at(
                &m.min_piece_area,
                "[mesh] min_piece_area must be an area ≥ 0 in m² (default 25)",
            ));
        }
        Ok(LodOptions {
            triangles,
            levels,
            metric,
            method,
            leaf_error,
            vegetation_error,
            min_piece_area,
            max_gap: crate::coverage::max_gap(region)?,
            surface_rule: (*m.neighbours.get_ref(), *m.plane_tolerance.get_ref()),
        })
    }
}

/// What the stage did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LodSummary {
    /// Levels above the leaves.
    pub levels: u32,
    /// Nodes made now (above the leaves).
    pub built: usize,
    /// Nodes reused.
    pub reused: usize,
    /// Leaf proxies made now.
    pub proxies_built: usize,
    /// Leaf proxies reused.
    pub proxies_reused: usize,
    /// Triangles per node above the leaves: smallest, largest.
    pub triangles: [usize; 2],
    /// Root geometric error (m).
    pub root_error: f64,
    /// Leaf faces: stitched, published (simplified).
    pub leaf_faces: [usize; 2],
    /// Largest measured deviation of a published leaf from its stitched tile (m).
    pub leaf_error: f64,
    /// Leaves simplified now (the others were reused).
    pub leaves_built: usize,
    /// Pieces of the city's surface, joined across tiles, before removal.
    pub pieces: usize,
    /// Pieces removed (small or unsupported; see [`leaf_pieces`]).
    pub pieces_removed: usize,
    /// Faces those pieces had.
    pub pieces_removed_faces: usize,
    /// Faces of the leaves removed beyond the data's footprint ([`crate::coverage`]).
    pub cropped_faces: usize,
    /// Trees of the vegetation layer.
    pub trees: usize,
    /// Their faces.
    pub tree_faces: usize,
    /// Mean distance (m) of the trees' points to their tree's mesh.
    pub crown_distance: f64,
    /// Wall time (s).
    pub seconds: f64,
}

/// Builds the pyramid over the stitched tiles of `meshes/index.json`: their published leaves
/// first, then the levels above.
pub fn build_lod(plan: &Plan, opts: &LodOptions, pb: &ProgressBar) -> Result<LodSummary> {
    let t = std::time::Instant::now();
    let meshes = MeshIndex::load(plan, "run the build again")?;
    let dir = crate::build_dir::lod_dir(plan);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(Io::Create, &dir, e))?;
    remove_stale_temporaries(&dir)?;
    let manifest = tiling::manifest::Manifest::load(&plan.manifest_path())
        .map_err(|e| Error::Resumable(format!("{e}; run the build again")))?;
    let rule = crate::classes::SurfaceRule::new(
        &manifest,
        &plan.classes,
        opts.surface_rule.0,
        opts.surface_rule.1,
    );
    let chunks: HashMap<String, String> = manifest
        .tiles
        .iter()
        .map(|t| (t.key.to_string(), t.file.clone()))
        .collect();
    let stage = Stage {
        plan,
        opts,
        world: meshes.world(),
        dir,
        rule,
        chunks,
        old: Previous::read(plan),
    };
    let mut summary = LodSummary {
        triangles: [usize::MAX, 0],
        ..LodSummary::default()
    };
    let mut phases = Phases(t);

    let simplified = stage.simplify_leaves(&meshes, &mut summary, pb)?;
    phases.done("leaves simplified");
    pb.set_message("removing floating pieces");
    let (mut nodes, pieces) = leaf_pieces::publish_leaves(
        plan,
        &stage.world,
        &stage.dir,
        &simplified,
        &stage.chunks,
        &stage.rule,
        opts.min_piece_area,
        &stage.old.nodes,
    )?;
    // A tile whose every piece went has no leaf.
    nodes.retain(|n| n.faces > 0);
    summary.pieces = pieces.pieces;
    summary.pieces_removed = pieces.removed;
    summary.pieces_removed_faces = pieces.removed_faces;
    phases.done("floating pieces");
    stage.add_trees(&manifest, &mut nodes, &mut summary, pb)?;
    phases.done("trees");
    summary.leaf_faces[1] = nodes.iter().map(|n| n.faces).sum();
    summary.cropped_faces = nodes.iter().map(|n| n.cropped_faces).sum();
    let (settings, extracted) = stage.proxy_sources(&meshes)?;
    let proxies = stage.make_proxies(&mut nodes, &extracted, &settings, &mut summary, pb)?;
    phases.done("proxies");
    let roots = stage.build_levels(
        &mut nodes,
        &proxies,
        &extracted,
        &settings,
        &mut summary,
        pb,
    )?;
    phases.done("levels");
    if summary.triangles[0] == usize::MAX {
        summary.triangles[0] = 0;
    }
    summary.root_error = roots.iter().map(|n| n.error).fold(0.0, f64::max);
    stage.write_index(LodIndex {
        version: LOD_VERSION,
        roots: roots.iter().map(|n| n.key).collect(),
        nodes,
        proxies,
        simplified,
    })?;
    summary.seconds = t.elapsed().as_secs_f64();
    Ok(summary)
}

/// Each leaf's proxy extracted by the mesh stage (`[lod] method = "extract"`): its file
/// (relative to `meshes/`) and faces.
type Extracted = HashMap<QuadKey, (String, usize)>;

/// What an earlier build left in `lod/index.json`, by key (empty when there is none).
#[derive(Default)]
struct Previous {
    nodes: HashMap<QuadKey, LodNode>,
    proxies: HashMap<QuadKey, Part>,
    simplified: HashMap<QuadKey, LodNode>,
}

impl Previous {
    fn read(plan: &Plan) -> Previous {
        LodIndex::read(plan)
            .map(|i| Previous {
                nodes: i.nodes.into_iter().map(|n| (n.key, n)).collect(),
                proxies: i.proxies.into_iter().map(|p| (p.key, p)).collect(),
                simplified: i.simplified.into_iter().map(|n| (n.key, n)).collect(),
            })
            .unwrap_or_default()
    }
}

/// Logs each pass's wall time at info level.
struct Phases(std::time::Instant);

impl Phases {
    fn done(&mut self, phase: &str) {
        let seconds = self.0.elapsed().as_secs_f64();
        tracing::info!(phase, seconds, "LOD phase");
        self.0 = std::time::Instant::now();
    }
}

/// What the LOD stage's passes share.
struct Stage<'a> {
    plan: &'a Plan,
    opts: &'a LodOptions,
    world: WorldGrid,
    /// `lod/`.
    dir: PathBuf,
    rule: crate::classes::SurfaceRule,
    /// Tile key → its chunk file in the store.
    chunks: HashMap<String, String>,
    old: Previous,
}

impl Stage<'_> {
    /// The stitched tiles simplified to `[mesh] simplify_error`, reused while the tile and the
    /// bound are unchanged; in key order.
    fn simplify_leaves(
        &self,
        meshes: &MeshIndex,
        summary: &mut LodSummary,
        pb: &ProgressBar,
    ) -> Result<Vec<LodNode>> {
        pb.set_length(meshes.tiles.len() as u64);
        pb.set_position(0);
        pb.set_message("simplifying leaves");
        let mut nodes: Vec<LodNode> = meshes
            .tiles
            .par_iter()
            .map(|e| {
                let chunk = self.chunks.get(&e.key).map(String::as_str);
                let r = make_leaf(
                    self.plan,
                    &self.world,
                    &self.dir,
                    e,
                    chunk,
                    self.opts,
                    &self.rule,
                    &self.old.simplified,
                );
                pb.inc(1);
                r
            })
            .collect::<Result<_>>()?;
        nodes.sort_by_key(|n| (n.key.j, n.key.i));
        for n in &nodes {
            summary.leaf_faces[0] += n.stitched_faces;
            summary.leaf_error = summary.leaf_error.max(n.simplification);
            if self
                .old
                .simplified
                .get(&n.key)
                .is_none_or(|p| p.digest != n.digest)
            {
                summary.leaves_built += 1;
            }
        }
        Ok(nodes)
    }

    /// Each leaf's tree layer ([`leaf_trees`]), its bounds grown to hold it.
    fn add_trees(
        &self,
        manifest: &tiling::manifest::Manifest,
        nodes: &mut [LodNode],
        summary: &mut LodSummary,
        pb: &ProgressBar,
    ) -> Result<()> {
        pb.set_message("finding trees");
        let tile_chunks: HashMap<String, (String, String)> = manifest
            .tiles
            .iter()
            .map(|t| {
                let points = if t.points.is_empty() {
                    &t.digest
                } else {
                    &t.points
                };
                (t.key.to_string(), (t.file.clone(), points.clone()))
            })
            .collect();
        nodes
            .par_iter_mut()
            .map(|n| {
                let tile = tiling::TileKey {
                    i: n.key.i,
                    j: n.key.j,
                }
                .to_string();
                let chunk = tile_chunks
                    .get(&tile)
                    .map(|(f, d)| (f.as_str(), d.as_str()));
                let before = self.old.nodes.get(&n.key).and_then(|o| o.trees.as_ref());
                n.trees =
                    leaf_trees::make_trees(self.plan, &self.dir, n.key, chunk, &self.rule, before)?;
                if let Some(t) = &n.trees {
                    if t.faces > 0 {
                        let m = read_mesh(&self.plan.out_dir.join(&t.file))?;
                        let (lo, hi) = m.bounds();
                        for a in 0..3 {
                            n.min[a] = n.min[a].min(lo[a]);
                            n.max[a] = n.max[a].max(hi[a]);
                        }
                    }
                }
                Ok(())
            })
            .collect::<Result<Vec<()>>>()?;
        let tree_points: usize = nodes
            .iter()
            .filter_map(|n| n.trees.as_ref())
            .map(|t| t.points)
            .sum();
        for t in nodes.iter().filter_map(|n| n.trees.as_ref()) {
            summary.trees += t.trees;
            summary.tree_faces += t.faces;
            summary.crown_distance +=
                t.crown_distance * t.points as f64 / tree_points.max(1) as f64;
        }
        Ok(())
    }

    /// The settings text every node's digest includes, and with `[lod] method = "extract"`
    /// each leaf's extracted proxy (`meshes/proxy/`, its faces).
    fn proxy_sources(&self, meshes: &MeshIndex) -> Result<(String, Extracted)> {
        let opts = self.opts;
        let mut settings = format!("{LOD_VERSION} {} {:?}", opts.triangles, opts.metric);
        let extracted = match opts.method {
            ProxyMethod::Simplify => HashMap::new(),
            ProxyMethod::Extract => {
                settings.push_str(" extract");
                meshes
                    .tiles
                    .iter()
                    .map(|e| {
                        let key = QuadKey::leaf(e.key.parse().map_err(Error::Internal)?);
                        let p = e.proxy.clone().ok_or_else(|| {
                            Error::Resumable(format!(
                                "tile {} has no LOD proxy in meshes/index.json ([lod] method = \
                                 \"extract\" was off when it was meshed); run the build again",
                                e.key
                            ))
                        })?;
                        Ok((key, p))
                    })
                    .collect::<Result<_>>()?
            }
        };
        Ok((settings, extracted))
    }

    /// Each leaf's proxy ([`make_proxy`]), in leaf order; each leaf takes the skirt its
    /// proxy's border calls for (either may be drawn beside the other one's neighbour).
    fn make_proxies(
        &self,
        nodes: &mut [LodNode],
        extracted: &Extracted,
        settings: &str,
        summary: &mut LodSummary,
        pb: &ProgressBar,
    ) -> Result<Vec<Part>> {
        let reach =
            crate::coverage::reach(self.opts.max_gap, self.world.cell, self.plan.grid.skirt);
        pb.set_length(nodes.len() as u64);
        pb.set_position(0);
        pb.set_message("LOD proxies");
        let made: Vec<Result<(Part, bool)>> = nodes
            .par_iter()
            .map(|leaf| {
                let tile = tiling::TileKey {
                    i: leaf.key.i,
                    j: leaf.key.j,
                };
                let chunk = self.chunks.get(&tile.to_string()).map(String::as_str);
                let r = make_proxy(
                    self.plan,
                    &self.world,
                    &self.dir,
                    leaf,
                    extracted.get(&leaf.key),
                    (chunk, reach),
                    self.opts,
                    settings,
                    &self.old.proxies,
                );
                pb.inc(1);
                r
            })
            .collect();
        let mut proxies = Vec::with_capacity(made.len());
        for r in made {
            let (p, reused) = r?;
            if reused {
                summary.proxies_reused += 1;
            } else if p.file.starts_with("lod/") || p.file.starts_with("meshes/proxy/") {
                summary.proxies_built += 1;
            }
            proxies.push(p);
        }
        let skirts: HashMap<QuadKey, f64> = proxies.iter().map(|p| (p.key, p.skirt)).collect();
        for leaf in nodes.iter_mut() {
            leaf.skirt = skirts.get(&leaf.key).copied().unwrap_or(0.0);
        }
        Ok(proxies)
    }

    /// The levels above the leaves, each node its children merged and simplified
    /// ([`make_node`]) until one node is left (or `[lod] levels`); the new nodes are appended
    /// to `nodes`, and the top level is returned.
    fn build_levels(
        &self,
        nodes: &mut Vec<LodNode>,
        proxies: &[Part],
        extracted: &Extracted,
        settings: &str,
        summary: &mut LodSummary,
        pb: &ProgressBar,
    ) -> Result<Vec<LodNode>> {
        let opts = self.opts;
        let proxies: HashMap<QuadKey, &Part> = proxies.iter().map(|p| (p.key, p)).collect();
        let mut level: Vec<LodNode> = nodes.clone();
        let mut depth = 0u32;
        while level.len() > 1 && opts.levels.is_none_or(|l| depth < l) {
            depth += 1;
            let mut groups: BTreeMap<(i32, i32), Vec<&LodNode>> = BTreeMap::new();
            for n in &level {
                let up = depth - u32::from(n.key.level);
                groups
                    .entry((n.key.j >> up, n.key.i >> up))
                    .or_default()
                    .push(n);
            }
            pb.set_length(groups.len() as u64);
            pb.set_position(0);
            pb.set_message(format!("LOD level {depth}"));
            let groups: Vec<(QuadKey, Vec<&LodNode>)> = groups
                .into_iter()
                .map(|((j, i), c)| {
                    let level = depth as u8;
                    (QuadKey { level, i, j }, c)
                })
                .collect();
            // A lone child within the budget goes up as it is (no copy of the same mesh),
            // unless it is a leaf with an extracted proxy: the level's border is the proxies'.
            let made: Vec<Result<(LodNode, Option<bool>)>> = groups
                .par_iter()
                .map(|(key, children)| {
                    let r = if children.len() == 1
                        && children[0].faces <= opts.triangles
                        && !extracted.contains_key(&children[0].key)
                    {
                        Ok(((*children[0]).clone(), None))
                    } else {
                        let parts: Vec<Part> = children
                            .iter()
                            .map(|c| {
                                proxies
                                    .get(&c.key)
                                    .map_or_else(|| Part::of(c), |p| (*p).clone())
                            })
                            .collect();
                        make_node(
                            self.plan,
                            &self.world,
                            &self.dir,
                            *key,
                            &parts,
                            opts,
                            settings,
                            &self.old.nodes,
                        )
                        .map(|(n, r)| (n, Some(r)))
                    };
                    pb.inc(1);
                    r
                })
                .collect();
            let mut next = Vec::with_capacity(made.len());
            for r in made {
                let (n, reused) = r?;
                if let Some(reused) = reused {
                    if reused {
                        summary.reused += 1;
                    } else {
                        summary.built += 1;
                    }
                    summary.triangles[0] = summary.triangles[0].min(n.faces);
                    summary.triangles[1] = summary.triangles[1].max(n.faces);
                }
                next.push(n);
            }
            nodes.extend(next.iter().filter(|n| n.key.level as u32 == depth).cloned());
            level = next;
        }
        summary.levels = depth;
        Ok(level)
    }

    /// Writes `lod/index.json` (when it changed) and removes the files of `lod/` it no longer
    /// names.
    fn write_index(&self, index: LodIndex) -> Result<()> {
        let index_path = crate::build_dir::lod_index_path(self.plan);
        let bytes = serde_json::to_vec_pretty(&index).expect("json");
        tiling::atomic::write_if_changed(&index_path, &bytes)
            .map_err(|e| Error::io(Io::Write, &index_path, e))?;
        let keep: std::collections::HashSet<String> = index
            .nodes
            .iter()
            .map(|n| &n.file)
            .chain(index.proxies.iter().map(|p| &p.file))
            .chain(index.simplified.iter().map(|p| &p.file))
            .chain(
                index
                    .nodes
                    .iter()
                    .filter_map(|n| n.trees.as_ref())
                    .map(|t| &t.file),
            )
            .filter_map(|f| f.strip_prefix("lod/").map(str::to_string))
            .collect();
        crate::build_dir::remove_stale(&self.dir, INTERMEDIATE_EXT, &keep)?;
        crate::build_dir::remove_stale(&self.dir, "ply", &keep)?;
        let mut summaries: std::collections::HashSet<String> = index
            .simplified
            .iter()
            .map(|n| format!("pieces_{}.json", stem(&n.key)))
            .collect();
        summaries.insert("index.json".to_string());
        crate::build_dir::remove_stale(&self.dir, "json", &summaries)
    }
}

fn read_mesh(path: &Path) -> Result<Mesh> {
    std::fs::File::open(path)
        .and_then(ply::read)
        .map_err(|e| Error::Resumable(format!("{}: {e}; run the build again", path.display())))
}

/// A published leaf: the stitched tile `e` less its faces beyond the data's footprint
/// ([`crate::coverage`]), simplified to `opts.leaf_error` with its tile border locked (`lod/leaf_<key>.ply.zst`), its deviation from the tile measured. Reused when
/// the tile and the bound have not changed.
#[allow(clippy::too_many_arguments)]
fn make_leaf(
    plan: &Plan,
    world: &WorldGrid,
    dir: &Path,
    e: &crate::build_dir::MeshEntry,
    chunk: Option<&str>,
    opts: &LodOptions,
    rule: &crate::classes::SurfaceRule,
    old: &HashMap<QuadKey, LodNode>,
) -> Result<LodNode> {
    let key = QuadKey::leaf(e.key.parse().map_err(Error::Internal)?);
    let reach = crate::coverage::reach(opts.max_gap, world.cell, plan.grid.skirt);
    let text = format!(
        "{LOD_VERSION} leaf {:?} {:?} {:?} {} {} crop {reach:?}",
        opts.leaf_error,
        opts.vegetation_error,
        opts.metric,
        e.digest,
        plan.classes.digest_text()
    );
    let digest = digest(&text);
    let name = format!("simplified_{}.{INTERMEDIATE_EXT}", stem(&key));
    let file = format!("lod/{name}");
    let path = dir.join(&name);
    let complete = |prev: &LodNode| prev.file == file && path.exists();
    if reusable(old.get(&key), &digest, complete) {
        return Ok(old[&key].clone());
    }
    let mut full = read_mesh(&e.path(plan))?;
    let stitched_faces = full.faces.len();
    let t0 = std::time::Instant::now();
    // Cropped at full resolution, where faces are about a cell each: judged after the
    // simplification, a large face would stay on one point and small ones beside it go.
    let cropped = match reach {
        Some(r) => crate::coverage::crop_to_footprint(&mut full, &footprint(plan, chunk)?, r),
        None => 0,
    };
    let bounds = vertex_bounds(plan, chunk, &full, opts, rule)?;
    let s = crate::simplify::to_bounds(&full, Some(border_planes(plan, world, key)), &bounds);
    let t1 = std::time::Instant::now();
    let simplification = deviation(&s.mesh, &full, opts.metric);
    tracing::debug!(
        tile = %e.key,
        stitched = full.faces.len(),
        faces = s.mesh.faces.len(),
        error = simplification,
        estimate = s.estimate,
        simplify_s = (t1 - t0).as_secs_f64(),
        measure_s = t1.elapsed().as_secs_f64(),
        "leaf simplified"
    );
    write_mesh(&path, &s.mesh, &format!("citytile leaf {}", stem(&key)))?;
    let (min, max) = s.mesh.bounds();
    Ok(LodNode {
        key,
        file,
        digest,
        error: 0.0,
        faces: s.mesh.faces.len(),
        min,
        max,
        children: Vec::new(),
        skirt: 0.0,
        simplification,
        stitched_faces,
        stitched_digest: e.digest.clone(),
        cropped_faces: cropped,
        trees: None,
    })
}

/// Each vertex's error bound: `opts.vegetation_error` where the nearest surface point of the
/// tile's chunk (`chunk`, in the store; see [`crate::classes`]) is vegetation (ASPRS 3–5,
/// meshed only when `[classes]` puts them on the surface), `opts.leaf_error` elsewhere.
fn vertex_bounds(
    plan: &Plan,
    chunk: Option<&str>,
    mesh: &Mesh,
    opts: &LodOptions,
    rule: &crate::classes::SurfaceRule,
) -> Result<Vec<f64>> {
    let mut bounds = vec![opts.leaf_error; mesh.vertices.len()];
    let meshed = |c: u8| plan.classes.role(c) == crate::classes::Role::Surface;
    let Some(file) =
        chunk.filter(|_| opts.vegetation_error != opts.leaf_error && (3..=5).any(meshed))
    else {
        return Ok(bounds);
    };
    let path = plan.chunk_path(file);
    let c = tiling::ChunkFile::open(&path).map_err(|err| Error::io(Io::Open, &path, err))?;
    let kept = rule.surface_records(&c);
    let Some(first) = kept.first() else {
        return Ok(bounds);
    };
    let o = c.world(first);
    let local = |p: [f64; 3]| -> [f32; 3] { std::array::from_fn(|a| (p[a] - o[a]) as f32) };
    let pos: Vec<[f32; 3]> = kept.iter().map(|r| local(c.world(r))).collect();
    let tree = crate::normals::PointTree::new(&pos);
    for (b, v) in bounds.iter_mut().zip(&mesh.vertices) {
        if let Some((k, _)) = tree.nearest_one(&local(*v)) {
            if matches!(kept[k as usize].class, 3..=5) {
                *b = opts.vegetation_error;
            }
        }
    }
    Ok(bounds)
}

/// Every stored point of a tile's chunk (core and skirt, any class), seen from above.
fn footprint(plan: &Plan, chunk: Option<&str>) -> Result<crate::coverage::Footprint> {
    let Some(file) = chunk else {
        return Ok(crate::coverage::Footprint::new([]));
    };
    let path = plan.chunk_path(file);
    let c = tiling::ChunkFile::open(&path).map_err(|err| Error::io(Io::Open, &path, err))?;
    Ok(crate::coverage::Footprint::new(c.records().iter().map(
        |r| {
            let p = c.world(r);
            [p[0], p[1]]
        },
    )))
}

/// A leaf's proxy. By default the leaf simplified alone to the budget with its tile border
/// locked (the leaf itself up to [`PROXY_ABOVE`] times the budget); with `extracted` (`[lod]
/// method = "extract"`) the mesh stage's coarser extraction (`meshes/proxy/`), cropped to the
/// data's footprint like the leaf (`crop`: the tile's chunk and the reach, see
/// [`crate::coverage`]) and simplified only if it is above [`PROXY_ABOVE`] times the budget.
/// Its error is the measured deviation from the leaf either way. Reused when the leaf has not
/// changed.
#[allow(clippy::too_many_arguments)]
fn make_proxy(
    plan: &Plan,
    world: &WorldGrid,
    dir: &Path,
    leaf: &LodNode,
    extracted: Option<&(String, usize)>,
    crop: (Option<&str>, Option<f64>),
    opts: &LodOptions,
    settings: &str,
    old: &HashMap<QuadKey, Part>,
) -> Result<(Part, bool)> {
    if extracted.is_none() && leaf.faces <= PROXY_ABOVE * opts.triangles {
        return Ok((Part::of(leaf), false));
    }
    let mut text = format!("{settings} proxy {}", leaf.digest);
    if let Some((file, faces)) = extracted {
        text.push_str(&format!(" {file} {faces} crop {:?}", crop.1));
    }
    let digest = digest(&text);
    let name = format!("{}.{INTERMEDIATE_EXT}", stem(&leaf.key));
    let prev = old.get(&leaf.key);
    if reusable(prev, &digest, |p| plan.out_dir.join(&p.file).exists()) {
        return Ok((old[&leaf.key].clone(), true));
    }
    let full = read_mesh(&plan.out_dir.join(&leaf.file))?;
    let t0 = std::time::Instant::now();
    // An extracted proxy within the budget that the crop left whole stays where the mesh
    // stage wrote it.
    let (simple, file) = match extracted {
        None => (
            to_budget(&full, border_planes(plan, world, leaf.key), opts.triangles).0,
            format!("lod/{name}"),
        ),
        Some((f, _)) => {
            let mut coarse = read_mesh(&crate::build_dir::meshes_dir(plan).join(f))?;
            let cropped = match crop {
                (chunk, Some(reach)) => {
                    crate::coverage::crop_to_footprint(&mut coarse, &footprint(plan, chunk)?, reach)
                }
                _ => 0,
            };
            if coarse.faces.len() <= PROXY_ABOVE * opts.triangles {
                let file = match cropped {
                    0 => format!("meshes/{f}"),
                    _ => format!("lod/{name}"),
                };
                (coarse, file)
            } else {
                let planes = border_planes(plan, world, leaf.key);
                (
                    to_budget(&coarse, planes, opts.triangles).0,
                    format!("lod/{name}"),
                )
            }
        }
    };
    let t1 = std::time::Instant::now();
    let error = deviation(&simple, &full, opts.metric);
    // An extracted proxy's border is the coarse solution's: the skirts of the leaf and of
    // every node made from the proxy reach past the gap between the two borders, plus a
    // finest cell.
    let skirt = match extracted {
        Some(_) => {
            crate::skirts::border_gap(&full, &simple, border_planes(plan, world, leaf.key))
                + world.cell
        }
        None => 0.0,
    };
    tracing::debug!(
        tile = %stem(&leaf.key),
        leaf = full.faces.len(),
        faces = simple.faces.len(),
        error,
        skirt,
        simplify_s = (t1 - t0).as_secs_f64(),
        measure_s = t1.elapsed().as_secs_f64(),
        "LOD proxy"
    );
    if file.starts_with("lod/") {
        write_mesh(
            &dir.join(&name),
            &simple,
            &format!("citytile LOD proxy {}", stem(&leaf.key)),
        )?;
    }
    Ok((
        Part {
            key: leaf.key,
            file,
            digest,
            error,
            faces: simple.faces.len(),
            skirt,
        },
        false,
    ))
}

fn write_mesh(path: &Path, mesh: &Mesh, comment: &str) -> Result<()> {
    crate::mesh::write_intermediate(path, mesh, comment)
}

#[allow(clippy::too_many_arguments)]
fn make_node(
    plan: &Plan,
    world: &WorldGrid,
    dir: &Path,
    key: QuadKey,
    children: &[Part],
    opts: &LodOptions,
    settings: &str,
    old: &HashMap<QuadKey, LodNode>,
) -> Result<(LodNode, bool)> {
    let mut text = settings.to_string();
    for c in children {
        text.push_str(&format!(" {}:{}", stem(&c.key), c.digest));
    }
    let digest = digest(&text);
    let file = format!("lod/{}.{INTERMEDIATE_EXT}", stem(&key));
    let path: PathBuf = dir.join(format!("{}.{INTERMEDIATE_EXT}", stem(&key)));
    if reusable(old.get(&key), &digest, |_| path.exists()) {
        return Ok((old[&key].clone(), true));
    }
    let meshes: Vec<Mesh> = children
        .iter()
        .map(|c| read_mesh(&plan.out_dir.join(&c.file)))
        .collect::<Result<_>>()?;
    let t0 = std::time::Instant::now();
    let merged = merge(&meshes);
    drop(meshes);
    let planes = border_planes(plan, world, key);
    let t1 = std::time::Instant::now();
    let (simple, estimate) = to_budget(&merged, planes, opts.triangles);
    let t2 = std::time::Instant::now();
    let child_error = children.iter().map(|c| c.error).fold(0.0, f64::max);
    let error = if simple.faces.len() == merged.faces.len() {
        child_error
    } else {
        deviation(&simple, &merged, opts.metric) + child_error
    };
    tracing::debug!(
        node = %stem(&key),
        merged = merged.faces.len(),
        faces = simple.faces.len(),
        error,
        estimate,
        merge_s = (t1 - t0).as_secs_f64(),
        simplify_s = (t2 - t1).as_secs_f64(),
        measure_s = t2.elapsed().as_secs_f64(),
        "LOD node"
    );
    let (min, max) = simple.bounds();
    write_mesh(&path, &simple, &format!("citytile LOD node {}", stem(&key)))?;
    let mut kids: Vec<QuadKey> = children.iter().map(|c| c.key).collect();
    kids.sort_by_key(|k| (k.j, k.i));
    Ok((
        LodNode {
            key,
            file,
            digest,
            error,
            faces: simple.faces.len(),
            min,
            max,
            children: kids,
            skirt: children.iter().map(|c| c.skirt).fold(0.0, f64::max),
            simplification: 0.0,
            stitched_faces: 0,
            stitched_digest: String::new(),
            cropped_faces: 0,
            trees: None,
        },
        false,
    ))
}
