//! `citytile build` and its scale-out form: runs the stages in order (ingest → mesh → LOD →
//! 3D Tiles, textured when `[texture]` is set, and publish), holds the build folder's lock, and writes `report.json`.
//!
//! A build can be spread over many jobs: `build --shard K/N` ingests (the first shard to get
//! the chunk store's lock does it, the others wait and find it up to date) and solves the
//! tiles of share K; `assemble` then solves whatever no shard did, stitches the seams, builds
//! the LOD pyramid and publishes. Every stage reuses what its inputs did not change, so the
//! result is byte-identical to a one-process build, and any job can be re-run after a crash.

mod forecast;
mod html;
mod report;

pub use forecast::{forecast, Forecast, TileForecast};
pub use report::{BuildReport, Skipped, TilesReport};

use crate::config::Region;
use crate::error::{Error, Io, Result};
use crate::plan::Plan;
use crate::stages::ingest::{ingest, IngestOptions};
use crate::stages::lod::{build_lod, LodOptions};
use crate::stages::mesh::{mesh_tiles, MeshOptions};
use crate::stages::publish::{publish, PublishOptions};
use crate::stages::tiles::{write_tiles, TilesOptions};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};
use tiling::Shard;

/// Which part of a build this process does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// Everything.
    Full,
    /// Ingest and solve one share of the tiles.
    Shard(Shard),
    /// After the shards: the rest (stitch, LOD, publish).
    Assemble,
}

/// Where a mode's report goes: `report.json`, or `reports/shard-K-of-N.json` for a shard (so
/// concurrent shards do not overwrite each other's).
pub fn report_path(out: &Path, mode: Mode) -> PathBuf {
    match mode {
        Mode::Shard(s) => out
            .join("reports")
            .join(format!("shard-{}-of-{}.json", s.index, s.count)),
        _ => out.join("report.json"),
    }
}

/// Runs `mode` of a build of `region`. The report is written (atomically) whether the run
/// succeeds or not; the error, if any, is returned after it.
pub fn run(
    region: &Region,
    plan: &Plan,
    mode: Mode,
    ingest_opts: &IngestOptions,
    pb: &ProgressBar,
) -> (BuildReport, Result<()>) {
    let t = std::time::Instant::now();
    let mut report = BuildReport {
        command: match mode {
            Mode::Full => "build".into(),
            Mode::Shard(s) => format!("build --shard {s}"),
            Mode::Assemble => "assemble".into(),
        },
        status: "done",
        error: None,
        exit_code: 0,
        tiles_built: 0,
        tiles_reused: 0,
        tiles_failed: Vec::new(),
        ingest: None,
        mesh: None,
        quality: None,
        skipped: Vec::new(),
        lod: None,
        tiles: None,
        mirror: None,
        seconds: 0.0,
        peak_rss_bytes: None,
    };
    let r = stages(region, plan, mode, ingest_opts, pb, &mut report);
    report.seconds = t.elapsed().as_secs_f64();
    report.peak_rss_bytes = crate::memory::peak_rss_bytes();
    if let Err(e) = &r {
        report.status = "failed";
        report.error = Some(e.to_string());
        report.exit_code = e.exit_code();
    }
    let path = report_path(&plan.out_dir, mode);
    let mut written = path
        .parent()
        .map_or(Ok(()), std::fs::create_dir_all)
        .and_then(|()| {
            tiling::atomic::write_atomic(&path, &serde_json::to_vec_pretty(&report).expect("json"))
        })
        .map_err(|e| Error::io(Io::Write, &path, e));
    if written.is_ok() && !matches!(mode, Mode::Shard(_)) {
        let html = path.with_extension("html");
        written = tiling::atomic::write_atomic(&html, html::html(&plan.name, &report).as_bytes())
            .map_err(|e| Error::io(Io::Write, &html, e));
    }
    (report, r.and(written))
}

fn stages(
    region: &Region,
    plan: &Plan,
    mode: Mode,
    ingest_opts: &IngestOptions,
    pb: &ProgressBar,
    report: &mut BuildReport,
) -> Result<()> {
    let mesh_opts = MeshOptions::from_region(region)?;
    let lod_opts = LodOptions::from_region(region)?;
    let tiles_opts = TilesOptions::from_region(region)?;
    let publish_opts = PublishOptions::from_region(region)?;
    let shard = match mode {
        Mode::Shard(s) => Some(s),
        _ => None,
    };
    // `[texture]` is read (model, images) before any work, so its mistakes cost no solve.
    let texturer = match shard {
        Some(_) => None,
        None => {
            let b = plan.shape.bounds();
            let centre = [
                0.5 * (b.min[0] + b.max[0]),
                0.5 * (b.min[1] + b.max[1]),
                0.0,
            ];
            let extent = [b.min[0], b.min[1], b.max[0], b.max[1]];
            crate::texture::nodes::NodeTexturer::from_region(region, centre, extent)?
        }
    };
    std::fs::create_dir_all(&plan.out_dir).map_err(|e| Error::io(Io::Create, &plan.out_dir, e))?;
    let _lock = lock_build(&plan.out_dir, shard.is_some())?;
    let opts = IngestOptions {
        wait: shard.is_some(),
        ..ingest_opts.clone()
    };
    report.ingest = Some(ingest(plan, &opts, pb)?);
    let mut m = mesh_tiles(plan, &mesh_opts, shard, pb)?;
    report.tiles_built = m.meshed;
    report.tiles_reused = m.reused;
    report.tiles_failed = m.failed.clone();
    report.skipped = m
        .empty_tiles
        .iter()
        .map(|k| Skipped {
            key: k.clone(),
            reason: "no surface: no points in its core (only its neighbours' skirt points), or \
                     no usable points (fewer than 3 finite points, or none left after outlier \
                     removal)"
                .into(),
        })
        .chain(m.failed.iter().map(|k| Skipped {
            key: k.clone(),
            reason: format!(
                "its solve failed: {}",
                m.error.as_ref().map_or(String::new(), |e| e.to_string())
            ),
        }))
        .collect();
    if let Some(e) = m.error.take() {
        report.mesh = Some(m);
        return Err(e);
    }
    if mode == Mode::Assemble && m.meshed > 0 {
        tracing::warn!(
            tiles = m.meshed,
            "assemble solved tiles that no shard had solved (a shard failed or the sources changed since)"
        );
    }
    report.mesh = Some(m);
    if shard.is_some() {
        return Ok(());
    }
    report.quality = Some(crate::stages::quality::assess(plan, pb)?);
    report.lod = Some(build_lod(plan, &lod_opts, pb)?);
    let (written, tileset) = write_tiles(plan, &tiles_opts, texturer, pb)?;
    // Last: the switch to the new version, then retention.
    let publish = publish(
        &plan.out_dir,
        &written.tileset_version,
        &tileset,
        publish_opts.keep_versions,
    )?;
    report.tiles = Some(TilesReport { written, publish });
    if let Some(url) = &publish_opts.mirror {
        pb.set_message("mirroring to object storage");
        report.mirror = Some(crate::remote::mirror(&plan.out_dir, url)?);
    }
    Ok(())
}

/// The build folder's lock: exclusive for a build or assemble, shared among shards (which
/// write disjoint files), so no build or assemble runs while shards do, nor two at once.
struct BuildLock(#[allow(dead_code)] std::fs::File);

fn lock_build(out: &Path, shared: bool) -> Result<BuildLock> {
    let path = out.join(".lock");
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io(Io::Create, &path, e))?;
    let r = if shared {
        f.try_lock_shared()
    } else {
        f.try_lock()
    };
    match r {
        Ok(()) => Ok(BuildLock(f)),
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::Resumable(format!(
            "{}: another citytile {} is running on this build folder; wait for it to finish",
            out.display(),
            if shared {
                "build or assemble"
            } else {
                "build, shard or assemble"
            }
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(Io::Lock, &path, e)),
    }
}
