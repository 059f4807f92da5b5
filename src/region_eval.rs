//! `citytile eval region.toml`: every tile of the last build against the points it was made
//! from, and the whole city from all tiles (the paper's Table I measure, per tile and city-wide,
//! split by source role so that e.g. an MVS-derived surface is scored against LiDAR points).
//!
//! Per tile, cloud → mesh uses the chunk store's points in the tile's core (half-open; a point on
//! the region's outer edge, or in a tile without a surface, goes to the first meshed tile whose
//! skirt holds it, so each stored point counts once city-wide) against the tile's published leaf
//! (the stitched tile simplified to `[mesh] simplify_error`; the stitched tile itself when the
//! build stopped before its LOD stage); mesh → cloud uses area-uniform
//! samples of that mesh against all the tile's points, skirt included (so samples near the
//! border find the points across it). A point within its distance of the tile border could be
//! nearer to the neighbour's mesh; its distance is then slightly overstated.
//!
//! City-wide figures are accumulated tile by tile in bounded memory: mean, σ, RMSE and max are
//! exact; median and p95 come from 1 mm bins ([`Accum`]).

use crate::build_dir::MeshIndex;
use crate::classes::Role;
use crate::error::{Error, Io, Result};
use crate::eval::{self, Stats};
use crate::pieces;
use crate::plan::Plan;
use indicatif::ProgressBar;
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;
use tiling::manifest::Manifest;
use tiling::{ChunkFile, TileKey};

/// Width of a histogram bin (m) for city-wide medians and percentiles.
const BIN: f64 = 0.001;
/// Bins: distances up to 1 km are binned exactly; larger ones fall in the last bin.
const BINS: usize = 1_000_000;

/// Streaming distance statistics (see the module notes).
#[derive(Clone, Debug)]
pub struct Accum {
    n: u64,
    sum: f64,
    sum2: f64,
    max: f64,
    bins: Vec<u64>,
}

impl Default for Accum {
    fn default() -> Accum {
        Accum {
            n: 0,
            sum: 0.0,
            sum2: 0.0,
            max: 0.0,
            bins: vec![0; BINS],
        }
    }
}

impl Accum {
    /// Adds distances.
    pub fn add(&mut self, d: &[f64]) {
        for &x in d {
            self.n += 1;
            self.sum += x;
            self.sum2 += x * x;
            self.max = self.max.max(x);
            self.bins[((x / BIN) as usize).min(BINS - 1)] += 1;
        }
    }

    /// Points added.
    pub fn count(&self) -> u64 {
        self.n
    }

    /// The statistics; median and p95 are the centres of their 1 mm bins, ranked as
    /// [`Stats::of`] ranks them.
    pub fn stats(&self) -> Stats {
        if self.n == 0 {
            return Stats::default();
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let ms = self.sum2 / n;
        let at = |rank: u64| {
            let mut seen = 0;
            for (i, &c) in self.bins.iter().enumerate() {
                seen += c;
                if seen > rank {
                    return ((i as f64 + 0.5) * BIN).min(self.max);
                }
            }
            self.max
        };
        Stats {
            mean,
            std: (ms - mean * mean).max(0.0).sqrt(),
            median: at(self.n / 2),
            p95: at(((self.n - 1) as f64 * 0.95) as u64),
            max: self.max,
            rmse: ms.sqrt(),
        }
    }
}

/// What the scores group a stored point by: its source, its class and its NDVI code.
pub(crate) type PointTags = (u16, u8, u8);

/// Cloud → mesh for the points of one source role.
#[derive(Clone, Debug, Serialize)]
pub struct RoleStats {
    /// The role (`[[sources]] role`).
    pub role: String,
    /// Its points.
    pub points: u64,
    /// Their distances to the mesh.
    pub c2m: Stats,
}

/// One tile.
#[derive(Clone, Debug, Serialize)]
pub struct TileEval {
    /// Tile key.
    pub key: String,
    /// The tile's measures (points: those in its core).
    #[serde(flatten)]
    pub report: eval::Report,
    /// Cloud → mesh by source role.
    pub roles: Vec<RoleStats>,
}

/// The whole city.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CityEval {
    /// Points (every tile's core points).
    pub points: u64,
    /// Faces of all tiles.
    pub faces: usize,
    /// Cloud → mesh over all points.
    pub c2m: Stats,
    /// Mesh → cloud over all tiles' samples.
    pub m2c: Stats,
    /// Holes in the tiles (boundary loops off each tile's border).
    pub holes: usize,
    /// Non-manifold edges in the tiles.
    pub non_manifold_edges: usize,
    /// Cloud → mesh by source role.
    pub roles: Vec<RoleStats>,
    /// Cloud → mesh of the points of `[classes] surface` classes (the points the surface is
    /// meshed from; unclassified points the planar rule kept are not among them).
    pub surface_c2m: Stats,
    /// Cloud → mesh of the vegetation points (vegetation classes, points in no list that
    /// their NDVI makes vegetation, and clutter the tree finder puts in a tree: AHN has no
    /// vegetation class, its trees are among class 1) against the layered city: each to the
    /// nearer of the surface and the tree layers of its tile and the tile's neighbours (crowns
    /// for trees, the ground for grass). Over the published leaves only (the stitched tiles
    /// have no tree layer), and only where there are such points: else not scored.
    pub vegetation_c2m: Option<Stats>,
    /// Points scored in `surface_c2m` and in `vegetation_c2m`.
    pub layer_points: [u64; 2],
    /// Points the store dropped by class (the `[classes] noise` list and the sources'
    /// include/exclude lists): not scored.
    pub dropped_class_points: u64,
    /// Cloud → mesh by ASPRS class of the stored points (vegetation and clutter are withheld
    /// from the surface, so theirs are large by design; noise is not stored).
    pub classes: Vec<ClassStats>,
    /// Connected pieces of the city's surface, joined across tile borders.
    pub pieces: usize,
    /// Pieces that hang in the air: their lowest point more than a metre above the largest
    /// piece beneath it, or, with none beneath, above the largest piece within 2 m beside it,
    /// or with none of it near ([`pieces::Lowest::beside`]).
    pub floating_pieces: usize,
    /// Faces not in the largest piece.
    pub faces_outside_largest: usize,
}

/// Cloud → mesh of one class's stored points.
#[derive(Clone, Debug, Serialize)]
pub struct ClassStats {
    /// ASPRS class code.
    pub class: u8,
    /// Its role under `[classes]`: `surface`, `vegetation` or `other`.
    pub role: &'static str,
    /// Points scored.
    pub points: u64,
    /// Distances to the surface.
    pub c2m: Stats,
}

/// What `eval region.toml` reports (also written to `<build>/eval.json`).
#[derive(Clone, Debug, Serialize)]
pub struct RegionEval {
    /// Region name.
    pub region: String,
    /// What was scored: `"published"` (the leaves the tileset serves) or `"stitched"` (the
    /// full-resolution tiles: asked for, or the build stopped before its LOD stage).
    pub scored: &'static str,
    /// City-wide figures.
    pub city: CityEval,
    /// Per tile, in key order.
    pub tiles: Vec<TileEval>,
    /// Wall time (s).
    pub seconds: f64,
}

/// Each tile's published leaf (by tile key) from `lod/index.json`, where that index was made
/// from the current stitched tiles.
fn published_leaves(
    plan: &Plan,
    index: &MeshIndex,
) -> std::collections::HashMap<String, (PathBuf, Option<PathBuf>)> {
    let Some(lod) = crate::build_dir::LodIndex::read(plan) else {
        return Default::default();
    };
    let leaves: std::collections::HashMap<(i32, i32), &crate::build_dir::LodNode> = lod
        .nodes
        .iter()
        .filter(|n| n.key.level == 0)
        .map(|n| ((n.key.i, n.key.j), n))
        .collect();
    let mut out = std::collections::HashMap::new();
    for e in &index.tiles {
        let Ok(k) = e.key.parse::<TileKey>() else {
            continue;
        };
        // A leaf made from an older stitched tile is not what the next publish holds: a stale
        // index means the stitched tiles are scored instead.
        match leaves.get(&(k.i, k.j)) {
            Some(n) if n.stitched_digest == e.digest => {
                let trees = n.trees.as_ref().filter(|t| t.faces > 0);
                let trees = trees.map(|t| plan.out_dir.join(&t.file));
                out.insert(e.key.clone(), (plan.out_dir.join(&n.file), trees));
            }
            _ => return Default::default(),
        }
    }
    out
}

/// Evaluates every tile of the last build of `plan` (see the module notes): the published
/// leaves, or with `stitched` the stitched full-resolution tiles.
pub fn evaluate_region(
    plan: &Plan,
    surface_rule: (usize, f32),
    stitched: bool,
    pb: &ProgressBar,
) -> Result<RegionEval> {
    let t = std::time::Instant::now();
    let manifest = Manifest::load(&plan.manifest_path())
        .map_err(|e| Error::Resumable(format!("{e}; run `citytile build` first")))?;
    let index = MeshIndex::load(plan, "no meshes to evaluate; run `citytile build` first")?;
    let published = if stitched {
        Default::default()
    } else {
        published_leaves(plan, &index)
    };
    let scoring = Scoring {
        plan,
        manifest: &manifest,
        roles: manifest.sources.iter().map(|s| s.role.clone()).collect(),
        meshed: index
            .tiles
            .iter()
            .filter_map(|e| e.key.parse().ok())
            .collect(),
        rule: crate::classes::SurfaceRule::new(
            &manifest,
            &plan.classes,
            surface_rule.0,
            surface_rule.1,
        ),
        published,
    };
    let mut totals = Totals::default();
    let mut tiles = Vec::new();
    pb.set_length(index.tiles.len() as u64);
    pb.set_position(0);
    pb.set_message("evaluating tiles");
    for e in &index.tiles {
        tiles.push(scoring.tile(e, &mut totals)?);
        pb.inc(1);
    }
    let mut city = totals.city(&scoring);
    pb.set_message("joining pieces");
    let p = evaluate_pieces(plan, &totals.piece_meshes)?;
    city.pieces = p.0;
    city.floating_pieces = p.1;
    city.faces_outside_largest = p.2;
    let out = RegionEval {
        region: plan.name.clone(),
        scored: if scoring.published.is_empty() {
            "stitched"
        } else {
            "published"
        },
        city,
        tiles,
        seconds: t.elapsed().as_secs_f64(),
    };
    let path = plan.out_dir.join("eval.json");
    let bytes = serde_json::to_vec_pretty(&out).expect("json");
    tiling::atomic::write_atomic(&path, &bytes).map_err(|e| Error::io(Io::Write, &path, e))?;
    Ok(out)
}

/// What scoring a tile reads.
struct Scoring<'a> {
    plan: &'a Plan,
    manifest: &'a Manifest,
    /// Each source's `role`, by source index.
    roles: Vec<String>,
    /// The tiles with a mesh.
    meshed: HashSet<TileKey>,
    rule: crate::classes::SurfaceRule,
    /// Each tile's published leaf and tree layer ([`published_leaves`]); empty when the
    /// stitched tiles are scored.
    published: std::collections::HashMap<String, (PathBuf, Option<PathBuf>)>,
}

/// The city's accumulators, tile by tile in index order.
#[derive(Default)]
struct Totals {
    c2m: Accum,
    m2c: Accum,
    by_role: BTreeMap<String, Accum>,
    by_class: BTreeMap<u8, Accum>,
    surface: Accum,
    vegetation: Accum,
    piece_meshes: Vec<(TileKey, PathBuf)>,
    faces: usize,
    holes: usize,
    non_manifold_edges: usize,
}

impl Scoring<'_> {
    /// Scores tile `e`: the stored points it owns against its mesh, by role, class and layer,
    /// added to `totals`.
    fn tile(&self, e: &crate::build_dir::MeshEntry, totals: &mut Totals) -> Result<TileEval> {
        let (plan, policy) = (self.plan, &self.plan.classes);
        let entry = self
            .manifest
            .tiles
            .iter()
            .find(|t| t.key.to_string() == e.key)
            .ok_or_else(|| {
                Error::Resumable(format!(
                    "tile {} is in {} but not in the chunk store; run `citytile build` again",
                    e.key,
                    crate::build_dir::mesh_index_path(plan).display()
                ))
            })?;
        let mesh_path = self
            .published
            .get(&e.key)
            .map(|p| p.0.clone())
            .unwrap_or_else(|| e.path(plan));
        let mesh = crate::mesh_file::read_mesh_file(&mesh_path)?;
        let chunk_path = plan.chunk_path(&entry.file);
        let chunk =
            ChunkFile::open(&chunk_path).map_err(|err| Error::io(Io::Open, &chunk_path, err))?;
        let all: Vec<[f64; 3]> = chunk.records().iter().map(|r| chunk.world(r)).collect();
        let owned: Vec<usize> = (0..all.len())
            .filter(|&i| eval::owner(plan, &self.meshed, &all[i]) == Some(entry.key))
            .collect();
        let own: Vec<[f64; 3]> = owned.iter().map(|&i| all[i]).collect();
        let tags: Vec<PointTags> = owned
            .iter()
            .map(|&i| {
                let r = &chunk.records()[i];
                (r.source, r.class, r.ndvi)
            })
            .collect();
        let source: Vec<u16> = tags.iter().map(|t| t.0).collect();
        let d = eval::detailed(&mesh, &own, &all);
        totals.c2m.add(&d.c2m);
        totals.m2c.add(&d.m2c);
        let mut tile_classes: BTreeMap<u8, Vec<f64>> = BTreeMap::new();
        for (x, t) in d.c2m.iter().zip(&tags) {
            tile_classes.entry(t.1).or_default().push(*x);
        }
        if !self.published.is_empty() {
            let trees = tree_layers(&self.published, entry.key)?;
            let grid =
                (!trees.faces.is_empty()).then(|| crate::mesh::distance::TriangleGrid::new(&trees));
            let in_tree = tree_points(plan, &chunk, entry.key, &self.rule);
            let green = |i: usize, t: &PointTags| {
                policy.role(t.1) == Role::Vegetation || policy.vegetated(t.1, t.2) || in_tree[i]
            };
            let v: Vec<f64> = d
                .c2m
                .iter()
                .zip(&own)
                .zip(owned.iter().zip(&tags))
                .filter(|(_, (&i, t))| green(i, t))
                .map(|((&x, p), _)| grid.as_ref().map_or(x, |g| x.min(g.distance(*p))))
                .collect();
            totals.vegetation.add(&v);
        }
        for (c, v) in tile_classes {
            if policy.role(c) == Role::Surface {
                totals.surface.add(&v);
            }
            totals.by_class.entry(c).or_default().add(&v);
        }
        totals.piece_meshes.push((entry.key, mesh_path.clone()));
        let mut tile_roles: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
        for (x, s) in d.c2m.iter().zip(&source) {
            let role = self
                .roles
                .get(*s as usize)
                .map_or("unknown", String::as_str);
            tile_roles.entry(role).or_default().push(*x);
        }
        let roles_out: Vec<RoleStats> = tile_roles
            .into_iter()
            .map(|(role, mut v)| {
                totals.by_role.entry(role.to_string()).or_default().add(&v);
                RoleStats {
                    role: role.to_string(),
                    points: v.len() as u64,
                    c2m: Stats::of(&mut v),
                }
            })
            .collect();
        totals.faces += d.report.faces;
        totals.holes += d.report.holes;
        totals.non_manifold_edges += d.report.non_manifold_edges;
        tracing::debug!(tile = %e.key, c2m_mean = d.report.c2m.mean, "evaluated");
        Ok(TileEval {
            key: e.key.clone(),
            report: d.report,
            roles: roles_out,
        })
    }
}

impl Totals {
    /// The city's figures from every tile's (its pieces apart).
    fn city(&self, s: &Scoring) -> CityEval {
        let policy = &s.plan.classes;
        CityEval {
            faces: self.faces,
            holes: self.holes,
            non_manifold_edges: self.non_manifold_edges,
            points: self.c2m.count(),
            c2m: self.c2m.stats(),
            m2c: self.m2c.stats(),
            roles: self
                .by_role
                .iter()
                .map(|(role, a)| RoleStats {
                    role: role.clone(),
                    points: a.count(),
                    c2m: a.stats(),
                })
                .collect(),
            surface_c2m: self.surface.stats(),
            vegetation_c2m: (!s.published.is_empty() && self.vegetation.count() > 0)
                .then(|| self.vegetation.stats()),
            layer_points: [self.surface.count(), self.vegetation.count()],
            dropped_class_points: s.manifest.sources.iter().map(|s| s.dropped_class).sum(),
            classes: self
                .by_class
                .iter()
                .map(|(&class, a)| ClassStats {
                    class,
                    role: match policy.role(class) {
                        Role::Surface => "surface",
                        Role::Vegetation => "vegetation",
                        Role::Noise => "noise",
                        Role::Other => "other",
                    },
                    points: a.count(),
                    c2m: a.stats(),
                })
                .collect(),
            ..CityEval::default()
        }
    }
}

/// Pieces of the city, floating pieces and faces outside the largest (see [`CityEval`]).
fn evaluate_pieces(plan: &Plan, meshes: &[(TileKey, PathBuf)]) -> Result<(usize, usize, usize)> {
    let on_border = |key: TileKey| {
        let b = plan.grid.core_bounds(key);
        move |p: &[f64; 3]| {
            let near = |v: f64, e: f64| (v - e).abs() <= 1e-6 * (1.0 + e.abs());
            near(p[0], b.min[0])
                || near(p[0], b.max[0])
                || near(p[1], b.min[1])
                || near(p[1], b.max[1])
        }
    };
    let mut tiles = Vec::with_capacity(meshes.len());
    for (key, path) in meshes {
        let mesh = crate::mesh_file::read_mesh_file(path)?;
        let (labels, n) = pieces::label(&mesh);
        let near = vec![true; mesh.vertices.len()];
        tiles.push(pieces::summarize(
            &mesh,
            &labels,
            n,
            on_border(*key),
            &near,
            &near,
        ));
    }
    let j = pieces::join(&tiles);
    let main = j.main();
    let mut heights = Vec::with_capacity(meshes.len());
    for ((_, path), main) in meshes.iter().zip(&main) {
        let mesh = crate::mesh_file::read_mesh_file(path)?;
        let (labels, _) = pieces::label(&mesh);
        heights.push(pieces::heights_above(&mesh, &labels, main, 0.01));
    }
    let floating = pieces::floating(&j, &heights, true);
    let outside: usize = (0..j.pieces())
        .filter(|&c| Some(c as u32) != j.largest)
        .map(|c| j.faces[c])
        .sum();
    let floating = (0..j.pieces())
        .filter(|&c| Some(c as u32) != j.largest && floating[c])
        .count();
    Ok((j.pieces(), floating, outside))
}

/// The tree layers of tile `key` and its eight neighbours in one mesh (a tree whose top lies in
/// a neighbour's core is drawn there, though some of its points lie in this one).
fn tree_layers(
    published: &std::collections::HashMap<String, (PathBuf, Option<PathBuf>)>,
    key: TileKey,
) -> Result<crate::mesh::Mesh> {
    let mut out = crate::mesh::Mesh::default();
    for di in -1..=1 {
        for dj in -1..=1 {
            let k = TileKey {
                i: key.i + di,
                j: key.j + dj,
            };
            if let Some((_, Some(p))) = published.get(&k.to_string()) {
                out.append(&crate::mesh_file::read_mesh_file(p)?);
            }
        }
    }
    Ok(out)
}

/// Per record of `chunk` (tile `key`): whether the build's tree finder puts it in a tree
/// ([`crate::trees::tile::tile_trees`]; AHN's trees are class 1, so its vegetation points
/// are known only this way).
fn tree_points(
    plan: &Plan,
    chunk: &ChunkFile,
    key: TileKey,
    rule: &crate::classes::SurfaceRule,
) -> Vec<bool> {
    let mut out = vec![false; chunk.records().len()];
    let found =
        crate::trees::tile::tile_trees(plan, chunk, key, rule, crate::trees::Params::default());
    for t in found.iter() {
        for tree in &t.trees {
            for &i in &tree.points {
                out[t.records[i as usize] as usize] = true;
            }
        }
    }
    out
}

impl RegionEval {
    /// The evaluation as `citytile eval region.toml` prints it: a row per tile and the city,
    /// the city per source role and per layer, and where the JSON is (`eval_json`).
    pub fn render_text(&self, eval_json: &std::path::Path) -> String {
        use std::fmt::Write;
        let r = self;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6} {:>5}",
            "tile", "points", "faces", "c2m μ", "c2m σ", "c2m p95", "m2c μ", "holes", "n-m"
        );
        for t in &r.tiles {
            let x = &t.report;
            let _ = writeln!(
                out,
                "{:<16} {:>9} {:>9} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>6} {:>5}",
                t.key,
                x.points,
                x.faces,
                x.c2m.mean,
                x.c2m.std,
                x.c2m.p95,
                x.m2c.mean,
                x.holes,
                x.non_manifold_edges
            );
        }
        let c = &r.city;
        let _ = writeln!(
            out,
            "{:<16} {:>9} {:>9} {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>6} {:>5}",
            "city",
            c.points,
            c.faces,
            c.c2m.mean,
            c.c2m.std,
            c.c2m.p95,
            c.m2c.mean,
            c.holes,
            c.non_manifold_edges
        );
        for role in &c.roles {
            let _ = writeln!(
                out,
                "  role {:<10} {:>9} points: cloud→mesh mean {:.4} σ {:.4} median {:.4} p95 {:.4} m",
                role.role, role.points, role.c2m.mean, role.c2m.std, role.c2m.median, role.c2m.p95
            );
        }
        // Per layer: surface classes against the surface, vegetation against surface and trees.
        let layers = [
            ("surface", Some(&c.surface_c2m), c.layer_points[0]),
            ("vegetation", c.vegetation_c2m.as_ref(), c.layer_points[1]),
        ];
        for (layer, s, n) in layers {
            if let Some(s) = s.filter(|_| n > 0) {
                let _ = writeln!(
                    out,
                    "  layer {layer:<10} {n:>8} points: cloud→mesh mean {:.4} σ {:.4} median {:.4} p95 {:.4} m",
                    s.mean, s.std, s.median, s.p95
                );
            }
        }
        if c.dropped_class_points > 0 {
            let _ = writeln!(
                out,
                "  {} points dropped by class (not scored)",
                c.dropped_class_points
            );
        }
        let _ = writeln!(
            out,
            "{} tile(s) in {:.1} s → {}",
            r.tiles.len(),
            r.seconds,
            eval_json.display()
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accum_matches_exact_stats_to_a_bin() {
        let mut d: Vec<f64> = (0..100_000u64)
            .map(|k| ((k.wrapping_mul(2_654_435_761) % 10_007) as f64 / 10_007.0).powi(3) * 2.0)
            .collect();
        let mut a = Accum::default();
        a.add(&d[..50_000]);
        a.add(&d[50_000..]);
        let s = a.stats();
        let e = Stats::of(&mut d);
        assert_eq!(a.count(), 100_000);
        assert!((s.mean - e.mean).abs() < 1e-9 && (s.std - e.std).abs() < 1e-9);
        assert!((s.rmse - e.rmse).abs() < 1e-9 && s.max == e.max);
        assert!(
            (s.median - e.median).abs() <= BIN / 2.0 + 1e-12,
            "{s:?} {e:?}"
        );
        assert!((s.p95 - e.p95).abs() <= BIN / 2.0 + 1e-12, "{s:?} {e:?}");
        assert_eq!(Accum::default().stats().mean, 0.0);
    }
}
