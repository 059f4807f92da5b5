//! The build's quality stage: per tile, how well the stitched mesh fits the tile's own points
//! (cloud → mesh distance), its faces, holes and non-manifold edges, for `report.json` and
//! `report.html`. The figures are cached in `<build>/quality.json` under a digest of the
//! tile's mesh and points, so a rebuild measures only what changed.
//!
//! To stay a small share of a build at city scale, a tile is measured on a fixed sample of
//! its core's points: every n-th point in store order, at most [`SAMPLE`] of them (the mean and
//! σ of 10,000 distances are within about 1% of all the points'). `citytile eval region.toml`
//! measures every point, both ways.

use crate::build_dir::reuse::{digest, reuse_or_make, Recorded};
use crate::build_dir::MeshIndex;
use crate::error::{Error, Io, Result};
use crate::eval::{self, Stats};
use crate::mesh::distance::TriangleGrid;
use crate::plan::Plan;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use tiling::manifest::Manifest;
use tiling::{ChunkFile, TileKey};

/// Bumped when the measures change.
pub const QUALITY_VERSION: u32 = 1;
/// Core points measured per tile, at most.
pub const SAMPLE: usize = 10_000;

/// One tile's figures (deterministic: no timings).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TileQuality {
    /// Tile key.
    pub key: String,
    /// Digest of the mesh and points measured.
    pub digest: String,
    /// Points in the tile's core.
    pub points: usize,
    /// Of them, measured.
    pub measured: usize,
    /// Faces.
    pub faces: usize,
    /// Cloud → mesh mean (m).
    pub c2m_mean: f64,
    /// Cloud → mesh σ (m).
    pub c2m_std: f64,
    /// Cloud → mesh 95th percentile (m).
    pub c2m_p95: f64,
    /// Cloud → mesh largest (m).
    pub c2m_max: f64,
    /// Boundary loops off the tile's border.
    pub holes: usize,
    /// Edges with more than two faces.
    pub non_manifold_edges: usize,
}

#[derive(Serialize, Deserialize)]
struct QualityFile {
    version: u32,
    tiles: Vec<TileQuality>,
}

/// What the stage reports.
#[derive(Clone, Debug, Default, Serialize)]
pub struct QualitySummary {
    /// Tiles measured now.
    pub measured: usize,
    /// Tiles whose figures were reused.
    pub reused: usize,
    /// Over all tiles: the measured points' cloud → mesh mean and σ (m), largest, and the
    /// holes and non-manifold edges.
    pub c2m_mean: f64,
    /// See `c2m_mean`.
    pub c2m_std: f64,
    /// See `c2m_mean`.
    pub c2m_max: f64,
    /// See `c2m_mean`.
    pub holes: usize,
    /// See `c2m_mean`.
    pub non_manifold_edges: usize,
    /// Per tile, in key order.
    pub tiles: Vec<TileQuality>,
    /// Wall time (s).
    pub seconds: f64,
}

/// Measures every stitched tile of `meshes/index.json` (reusing unchanged tiles' figures) and
/// writes `quality.json`.
pub fn assess(plan: &Plan, pb: &ProgressBar) -> Result<QualitySummary> {
    let t = std::time::Instant::now();
    let index = MeshIndex::load(plan, "run the build again")?;
    let manifest = Manifest::load(&plan.manifest_path())
        .map_err(|e| Error::Resumable(format!("{e}; run the build again")))?;
    let entries: HashMap<String, &tiling::manifest::TileEntry> = manifest
        .tiles
        .iter()
        .map(|e| (e.key.to_string(), e))
        .collect();
    let meshed: HashSet<TileKey> = index
        .tiles
        .iter()
        .filter_map(|e| e.key.parse().ok())
        .collect();
    let path = plan.out_dir.join("quality.json");
    let old: HashMap<String, TileQuality> = std::fs::read(&path)
        .ok()
        .and_then(|b| serde_json::from_slice::<QualityFile>(&b).ok())
        .filter(|f| f.version == QUALITY_VERSION)
        .map(|f| f.tiles.into_iter().map(|q| (q.key.clone(), q)).collect())
        .unwrap_or_default();
    pb.set_length(index.tiles.len() as u64);
    pb.set_position(0);
    pb.set_message("measuring tiles");
    let rows: Vec<Result<(TileQuality, bool)>> = index
        .tiles
        .par_iter()
        .map(|m| {
            let entry = entries.get(&m.key).ok_or_else(|| {
                Error::Resumable(format!(
                    "tile {} is meshed but not in the chunk store; run the build again",
                    m.key
                ))
            })?;
            let digest = digest(&format!(
                "{QUALITY_VERSION} {SAMPLE} {} {}",
                m.digest, entry.digest
            ));
            let r = reuse_or_make(
                old.get(&m.key),
                &digest,
                |_| true,
                || measure(plan, &meshed, m, entry, digest.clone()),
            );
            pb.inc(1);
            r
        })
        .collect();
    let mut s = QualitySummary::default();
    let (mut n, mut sum, mut sum2) = (0usize, 0.0, 0.0);
    for r in rows {
        let (q, reused) = r?;
        if reused {
            s.reused += 1;
        } else {
            s.measured += 1;
        }
        // Pool the tiles' means and variances (exact for the measured points).
        let k = q.measured as f64;
        n += q.measured;
        sum += k * q.c2m_mean;
        sum2 += k * (q.c2m_std * q.c2m_std + q.c2m_mean * q.c2m_mean);
        s.c2m_max = s.c2m_max.max(q.c2m_max);
        s.holes += q.holes;
        s.non_manifold_edges += q.non_manifold_edges;
        s.tiles.push(q);
    }
    if n > 0 {
        s.c2m_mean = sum / n as f64;
        s.c2m_std = (sum2 / n as f64 - s.c2m_mean * s.c2m_mean).max(0.0).sqrt();
    }
    let file = QualityFile {
        version: QUALITY_VERSION,
        tiles: s.tiles.clone(),
    };
    let bytes = serde_json::to_vec_pretty(&file).expect("json");
    tiling::atomic::write_if_changed(&path, &bytes).map_err(|e| Error::io(Io::Write, &path, e))?;
    s.seconds = t.elapsed().as_secs_f64();
    Ok(s)
}

fn measure(
    plan: &Plan,
    meshed: &HashSet<TileKey>,
    m: &crate::build_dir::MeshEntry,
    entry: &tiling::manifest::TileEntry,
    digest: String,
) -> Result<TileQuality> {
    let mesh_path = m.path(plan);
    let mesh = crate::mesh_file::read_mesh_file(&mesh_path)?;
    let chunk_path = plan.chunk_path(&entry.file);
    let chunk = ChunkFile::open(&chunk_path).map_err(|e| Error::io(Io::Open, &chunk_path, e))?;
    let own: Vec<[f64; 3]> = chunk
        .records()
        .iter()
        .map(|r| chunk.world(r))
        .filter(|p| crate::eval::owner(plan, meshed, p) == Some(entry.key))
        .collect();
    let step = own.len().div_ceil(SAMPLE).max(1);
    let grid = TriangleGrid::new(&mesh);
    let mut d: Vec<f64> = own
        .iter()
        .step_by(step)
        .map(|p| grid.distance(*p))
        .collect();
    let st: Stats = Stats::of(&mut d);
    let topo = mesh.topology();
    Ok(TileQuality {
        key: m.key.clone(),
        digest,
        points: own.len(),
        measured: d.len(),
        faces: mesh.faces.len(),
        c2m_mean: st.mean,
        c2m_std: st.std,
        c2m_p95: st.p95,
        c2m_max: st.max,
        holes: eval::holes(&mesh),
        non_manifold_edges: topo.non_manifold_edges,
    })
}

impl Recorded for TileQuality {
    fn digest(&self) -> &str {
        &self.digest
    }
}
