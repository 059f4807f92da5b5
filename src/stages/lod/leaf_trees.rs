//! The vegetation layer of each leaf (`lod/trees_0_<i>_<j>.ply.zst`): the trees whose tops lie
//! in the tile's core, found among the points `[classes]` withholds from the surface (the
//! vegetation classes, and clutter of classified sources that stands a metre or more above the
//! ground: AHN's trees are class 1), each a closed low-poly crown on a trunk
//! ([`crate::trees`]). Reused while the tile's points and the policy are unchanged.

use super::{write_mesh, QuadKey};
use crate::build_dir::TreeLayer;
use crate::classes::SurfaceRule;
use crate::error::{Error, Io, Result};
use crate::mesh::distance::TriangleGrid;
use crate::mesh::Mesh;
use crate::plan::Plan;
use crate::trees::{self, tile::tile_trees};
use std::path::Path;

/// Version of the layer's making (part of its digest).
const TREES_VERSION: u32 = 1;

/// The tree layer of the leaf `key` from its chunk (`chunk`, the store's file), reused from
/// `old` when its digest matches.
pub(super) fn make_trees(
    plan: &Plan,
    dir: &Path,
    key: QuadKey,
    chunk: Option<(&str, &str)>,
    rule: &SurfaceRule,
    old: Option<&TreeLayer>,
) -> Result<Option<TreeLayer>> {
    let Some((file, points_digest)) = chunk else {
        return Ok(None);
    };
    let p = trees::Params::default();
    let text = format!(
        "{TREES_VERSION} {points_digest} {p:?} {}",
        plan.classes.digest_text()
    );
    let digest = crate::build_dir::reuse::digest(&text);
    let name = format!(
        "trees_{}.{}",
        crate::build_dir::stem(&key),
        crate::mesh::INTERMEDIATE_EXT
    );
    let path = dir.join(&name);
    if crate::build_dir::reuse::reusable(old, &digest, |_| path.exists()) {
        return Ok(old.cloned());
    }
    let cpath = plan.chunk_path(file);
    let c = tiling::ChunkFile::open(&cpath).map_err(|err| Error::io(Io::Open, &cpath, err))?;
    let tile = tiling::TileKey { i: key.i, j: key.j };
    let Some(t) = tile_trees(plan, &c, tile, rule, p) else {
        return Ok(None);
    };
    let core = plan.grid.core_bounds(tile);
    let found: Vec<(&trees::Tree, f64)> = t
        .trees
        .iter()
        .zip(&t.bases)
        .filter(|(t, _)| {
            t.top[0] >= core.min[0]
                && t.top[0] < core.max[0]
                && t.top[1] >= core.min[1]
                && t.top[1] < core.max[1]
        })
        .map(|(t, &b)| (t, b))
        .collect();
    let crown = &t.crown;
    let mut mesh = Mesh::default();
    let mut distance = (0.0, 0usize);
    for &(t, base) in &found {
        let m = trees::tree_mesh(crown, t, base);
        let grid = TriangleGrid::new(&m);
        for &i in &t.points {
            distance.0 += grid.distance(crown[i as usize]);
            distance.1 += 1;
        }
        mesh.append(&m);
    }
    write_mesh(
        &path,
        &mesh,
        &format!("citytile trees {}", crate::build_dir::stem(&key)),
    )?;
    Ok(Some(TreeLayer {
        file: format!("lod/{name}"),
        digest,
        trees: found.len(),
        faces: mesh.faces.len(),
        points: distance.1,
        crown_distance: distance.0 / distance.1.max(1) as f64,
    }))
}
