//! `report.json` (and `--json`): what a build did, as the stages summarized it.

use crate::ingest::IngestSummary;
use crate::lod::LodSummary;
use crate::meshing::MeshSummary;
use crate::tiles3d::TilesSummary;
use serde::Serialize;

/// `report.json` (and `--json`): what a build did.
#[derive(Clone, Debug, Serialize)]
pub struct BuildReport {
    /// `build`, `build --shard K/N` or `assemble`.
    pub command: String,
    /// `done` or `failed`.
    pub status: &'static str,
    /// The error, when failed.
    pub error: Option<String>,
    /// Exit code of the process (0 done, 2 bad input, 3 resumable failure, 1 bug).
    pub exit_code: i32,
    /// Tiles solved now, reused from an earlier run, and failed.
    pub tiles_built: usize,
    /// See `tiles_built`.
    pub tiles_reused: usize,
    /// See `tiles_built`.
    pub tiles_failed: Vec<String>,
    /// Stage summaries (absent: the stage did not run).
    pub ingest: Option<IngestSummary>,
    /// Meshing.
    pub mesh: Option<MeshSummary>,
    /// Per-tile accuracy, holes and manifoldness of the stitched meshes.
    pub quality: Option<crate::quality::QualitySummary>,
    /// Tiles that have no mesh, and why.
    pub skipped: Vec<Skipped>,
    /// LOD.
    pub lod: Option<LodSummary>,
    /// 3D Tiles output and publishing.
    pub tiles: Option<TilesSummary>,
    /// Mirroring to `[output] publish`.
    pub mirror: Option<crate::remote::MirrorSummary>,
    /// Wall time of the whole run (s).
    pub seconds: f64,
    /// Peak resident memory (bytes, Linux).
    pub peak_rss_bytes: Option<u64>,
}

/// A tile the build made no mesh for.
#[derive(Clone, Debug, Serialize)]
pub struct Skipped {
    /// Tile key.
    pub key: String,
    /// Why.
    pub reason: String,
}
