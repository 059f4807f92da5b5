//! The published leaves: the simplified leaves less the pieces of the city that are neither
//! its main surface nor large and supported by data (see [`crate::pieces`]).
//!
//! Each simplified leaf is summarized once (its pieces, their area near a surface point and
//! near one of a surface class, their tile-border vertices; `lod/pieces_<key>.json`, reused by
//! digest), the summaries of all leaves are joined, and each leaf is written less its removed
//! pieces. A piece cut by a tile border is judged whole, so both sides drop or keep it
//! together.

use super::{read_mesh, write_mesh, QuadKey};
use crate::build_dir::WorldGrid;
use crate::build_dir::{border_planes, on_planes, stem, LodNode};
use crate::classes::SurfaceRule;
use crate::error::{Error, Io, Result};
use crate::mesh::Mesh;
use crate::pieces::{self, Judgement, Piece, Rule};
use crate::plan::Plan;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// Share of a kept piece's area that must lie near surface points.
pub const MIN_SUPPORT: f64 = 0.25;

/// How far (m) above a piece's lowest point a surface still counts as beneath it.
pub const HEIGHT_SLACK: f64 = 0.01;

/// A vertex is near data within this many cells of a surface point.
const SUPPORT_CELLS: f64 = 2.0;

/// What the pieces pass did.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct PiecesSummary {
    /// Pieces of the city before.
    pub pieces: usize,
    /// Of those, removed.
    pub removed: usize,
    /// Faces removed.
    pub removed_faces: usize,
}

/// The published leaves from the simplified ones (`simplified`, in key order), with `old` the
/// last build's published leaves for reuse.
#[allow(clippy::too_many_arguments)]
pub(super) fn publish_leaves(
    plan: &Plan,
    world: &WorldGrid,
    dir: &Path,
    simplified: &[LodNode],
    chunks: &HashMap<String, String>,
    rule: &SurfaceRule,
    min_area: f64,
    old: &HashMap<QuadKey, LodNode>,
) -> Result<(Vec<LodNode>, PiecesSummary)> {
    let reach = SUPPORT_CELLS * world.cell;
    let summaries: Vec<Vec<Piece>> = simplified
        .par_iter()
        .map(|n| summarize(plan, world, dir, n, chunks, rule, reach))
        .collect::<Result<_>>()?;
    let joined = pieces::join(&summaries);
    let main = joined.main();
    let heights: Vec<_> = simplified
        .par_iter()
        .zip(&main)
        .map(|(n, main)| {
            let mesh = read_mesh(&plan.out_dir.join(&n.file))?;
            let (labels, _) = pieces::label(&mesh);
            Ok(pieces::heights_above(&mesh, &labels, main, HEIGHT_SLACK))
        })
        .collect::<Result<_>>()?;
    let floating = pieces::floating(&joined, &heights, false);
    let in_air = pieces::floating(&joined, &heights, true);
    for (c, f) in floating.iter().enumerate() {
        let area = joined.area[c].max(1e-12);
        tracing::debug!(
            piece = c,
            area = joined.area[c],
            support = joined.supported[c] / area,
            class_support = joined.class_supported[c] / area,
            floating = f,
            in_air = in_air[c],
            "piece"
        );
    }
    let j: Judgement = pieces::decide(
        &joined,
        &floating,
        &in_air,
        Rule {
            min_area,
            min_support: MIN_SUPPORT,
        },
    );
    let nodes = simplified
        .par_iter()
        .zip(&j.keep)
        .map(|(n, keep)| publish(dir, n, keep, old))
        .collect::<Result<_>>()?;
    Ok((
        nodes,
        PiecesSummary {
            pieces: j.pieces,
            removed: j.removed,
            removed_faces: j.removed_faces,
        },
    ))
}

/// The pieces of one simplified leaf, from its summary file when it is current.
fn summarize(
    plan: &Plan,
    world: &WorldGrid,
    dir: &Path,
    node: &LodNode,
    chunks: &HashMap<String, String>,
    rule: &SurfaceRule,
    reach: f64,
) -> Result<Vec<Piece>> {
    let digest = format!("{} support {reach} by class", node.digest);
    let path = dir.join(format!("pieces_{}.json", stem(&node.key)));
    crate::json_cache::reuse_or_make(&path, &digest, || {
        let mesh = read_mesh(&plan.out_dir.join(&node.file))?;
        let (near, near_class) = near_surface_points(plan, chunks, &node.key, &mesh, rule, reach)?;
        let planes = border_planes(plan, world, node.key);
        let (labels, count) = pieces::label(&mesh);
        let on_border = |p: &[f64; 3]| on_planes(&planes, p);
        Ok(pieces::summarize(
            &mesh,
            &labels,
            count,
            on_border,
            &near,
            &near_class,
        ))
    })
}

/// Per vertex: whether a surface point of the tile's chunk lies within `reach`, and whether
/// one of a surface class (or of an unclassified source: an MVS cloud has no classes) does.
fn near_surface_points(
    plan: &Plan,
    chunks: &HashMap<String, String>,
    key: &QuadKey,
    mesh: &Mesh,
    rule: &SurfaceRule,
    reach: f64,
) -> Result<(Vec<bool>, Vec<bool>)> {
    let tile = tiling::TileKey { i: key.i, j: key.j };
    let none = || {
        (
            vec![false; mesh.vertices.len()],
            vec![false; mesh.vertices.len()],
        )
    };
    let Some(file) = chunks.get(&tile.to_string()) else {
        return Ok(none());
    };
    let path = plan.chunk_path(file);
    let c = tiling::ChunkFile::open(&path).map_err(|err| Error::io(Io::Open, &path, err))?;
    let o = plan.grid.tile_origin(tile);
    let local =
        |p: [f64; 3]| -> [f32; 3] { [(p[0] - o[0]) as f32, (p[1] - o[1]) as f32, p[2] as f32] };
    let kept = rule.surface_records(&c);
    let of_class = |r: &&&tiling::PointRecord| {
        plan.classes.role(r.class) == crate::classes::Role::Surface || !rule.classifies(r.source)
    };
    let near = |points: Vec<[f32; 3]>| -> Vec<bool> {
        if points.is_empty() {
            return vec![false; mesh.vertices.len()];
        }
        let tree = crate::normals::PointTree::new(&points);
        let r2 = (reach * reach) as f32;
        mesh.vertices
            .par_iter()
            .map(|v| tree.nearest_one(&local(*v)).is_some_and(|(_, d)| d <= r2))
            .collect()
    };
    let classed: Vec<[f32; 3]> = kept.iter().filter(of_class).map(|r| r.pos).collect();
    let all_near = near(kept.iter().map(|r| r.pos).collect());
    // Every surface point of a surface class (the common case): the same search answers both.
    let class_near = if classed.len() == kept.len() {
        all_near.clone()
    } else {
        near(classed)
    };
    Ok((all_near, class_near))
}

/// One published leaf: the simplified leaf less its removed pieces (`lod/leaf_<key>.ply.zst`).
fn publish(
    dir: &Path,
    node: &LodNode,
    keep: &[bool],
    old: &HashMap<QuadKey, LodNode>,
) -> Result<LodNode> {
    let removed: Vec<usize> = (0..keep.len()).filter(|&p| !keep[p]).collect();
    let text = format!("{} published less {removed:?}", node.digest);
    let digest = crate::build_dir::reuse::digest(&text);
    let name = format!("leaf_{}.{}", stem(&node.key), crate::mesh::INTERMEDIATE_EXT);
    let file = format!("lod/{name}");
    let path = dir.join(&name);
    let complete = |prev: &LodNode| prev.file == file && path.exists();
    if crate::build_dir::reuse::reusable(old.get(&node.key), &digest, complete) {
        return Ok(old[&node.key].clone());
    }
    let root = dir.parent().expect("lod/ is in the build folder");
    let mut mesh = read_mesh(&root.join(&node.file))?;
    if !removed.is_empty() {
        let (labels, _) = pieces::label(&mesh);
        mesh.retain_faces(|i, _| keep[labels[i] as usize]);
    }
    write_mesh(&path, &mesh, &format!("citytile leaf {}", stem(&node.key)))?;
    let (min, max) = mesh.bounds();
    Ok(LodNode {
        file,
        digest,
        faces: mesh.faces.len(),
        min,
        max,
        ..node.clone()
    })
}
