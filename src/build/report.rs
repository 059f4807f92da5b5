//! `report.json` (and `--json`): what a build did, as the stages summarized it.

use crate::stages::ingest::IngestSummary;
use crate::stages::lod::LodSummary;
use crate::stages::mesh::MeshSummary;
use crate::stages::publish::PublishSummary;
use crate::stages::tiles::TilesSummary;
use serde::Serialize;

/// The tiles stage and the publish stage that follows it, reported together as `tiles`.
#[derive(Clone, Debug, Serialize)]
pub struct TilesReport {
    /// What the tiles stage wrote.
    #[serde(flatten)]
    pub written: TilesSummary,
    /// Publishing: version switch and retention.
    pub publish: PublishSummary,
}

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
    pub quality: Option<crate::stages::quality::QualitySummary>,
    /// Tiles that have no mesh, and why.
    pub skipped: Vec<Skipped>,
    /// LOD.
    pub lod: Option<LodSummary>,
    /// 3D Tiles output and publishing.
    pub tiles: Option<TilesReport>,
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

impl BuildReport {
    /// The summary as the CLI prints it: a line or two per stage that ran, then the stages'
    /// times ([`BuildReport::render_times`]).
    pub fn render_text(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        if let Some(s) = &self.ingest {
            out += &s.render_text();
        }
        if let Some(m) = &self.mesh {
            let _ = writeln!(
                out,
                "meshed {} tile(s), reused {}, stitched {}, {} empty: {} faces at {} m cells in {:.2} s → {}",
                m.meshed, m.reused, m.stitched, m.empty, m.faces, m.cell_size, m.seconds, m.dir
            );
        }
        if let Some(l) = &self.lod {
            let _ = writeln!(
                out,
                "leaves: {} stitched faces published as {} ({:.1}× fewer), {} simplified now, largest deviation {:.3} m",
                l.leaf_faces[0],
                l.leaf_faces[1],
                l.leaf_faces[0] as f64 / l.leaf_faces[1].max(1) as f64,
                l.leaves_built,
                l.leaf_error
            );
            let _ = writeln!(
                out,
                "LOD: {} level(s) above the tiles, {} node(s) built, {} reused, {}–{} triangles per node, root error {:.3} m, {:.2} s",
                l.levels, l.built, l.reused, l.triangles[0], l.triangles[1], l.root_error, l.seconds
            );
        }
        if let Some(t) = &self.tiles {
            let _ = writeln!(
                out,
                "3D Tiles: {} ({} GLB files, {} written, {}) in {:.2} s; published version {} ({} kept, {} GLBs pruned)",
                t.written.tileset,
                t.written.glb_files,
                t.written.glb_written,
                bytesize::ByteSize(t.written.glb_bytes),
                t.written.seconds,
                t.publish.version,
                t.publish.retained,
                t.publish.pruned_glbs
            );
        }
        out + &self.render_times()
    }

    /// One line: wall time per stage and the slowest; then the solve pass by step.
    pub fn render_times(&self) -> String {
        use std::fmt::Write;
        let mut stages: Vec<(&str, f64)> = Vec::new();
        if let Some(s) = &self.ingest {
            stages.push(("ingest", s.seconds));
        }
        if let Some(m) = &self.mesh {
            stages.push(("solve", m.solve_seconds));
            stages.push(("stitch", m.stitch_seconds));
        }
        if let Some(q) = &self.quality {
            stages.push(("quality", q.seconds));
        }
        if let Some(l) = &self.lod {
            stages.push(("LOD", l.seconds));
        }
        if let Some(t) = &self.tiles {
            stages.push(("3D Tiles", t.written.seconds));
        }
        let Some(&(slowest, _)) = stages.iter().max_by(|a, b| a.1.total_cmp(&b.1)) else {
            return String::new();
        };
        let list: Vec<String> = stages
            .iter()
            .map(|(n, s)| format!("{n} {s:.1} s"))
            .collect();
        let mut out = String::new();
        let _ = writeln!(
            out,
            "time: {}; total {:.1} s; slowest: {slowest}",
            list.join(" · "),
            self.seconds
        );
        if let Some(m) = self.mesh.as_ref().filter(|m| m.meshed > 0) {
            let s = &m.steps;
            let _ = writeln!(
                out,
                "solve pass, CPU-s over {} tile(s): read {:.1}, normals {:.1}, octree {:.1}, solve {:.1}, extract {:.1}, trim {:.1}, write {:.1}",
                m.meshed, s.read, s.normals, s.octree, s.solve, s.extract, s.trim, s.write
            );
        }
        out
    }
}
