//! The ingest driver: split sources into work units, read and bin them in parallel, then build
//! the chunk store and publish its manifest.

use super::bins::{seq, Bins, OnSpill, SpillDir, SpillRecord};
use super::store::{collect_garbage, finalise_tile, publish_chunks, Budget, Finalised};
use super::{open_reader, Batch, SourceInfo};
use crate::config::Format;
use crate::error::{Error, Result};
use crate::plan::Plan;
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use std::fs;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;
use tiling::{Crs, CrsTransform, Manifest, SourceEntry};

/// Points per work unit of a LAS/LAZ file (rounded to whole LAZ chunks): large enough that
/// opening a reader is negligible, small enough to keep both cores busy on one big file.
const UNIT_POINTS: u64 = 1_000_000;

/// How to ingest.
#[derive(Debug, Clone)]
pub struct IngestOptions {
    /// Memory budget in bytes for buffers (the largest tile must still fit once, when sorted).
    pub memory: u64,
    /// Points read per batch.
    pub batch: usize,
}

impl Default for IngestOptions {
    fn default() -> Self {
        IngestOptions {
            memory: 2 << 30,
            batch: 1 << 16,
        }
    }
}

/// What an ingest did (the `--json` summary).
#[derive(Debug, Clone, Serialize)]
pub struct IngestSummary {
    /// Region name.
    pub region: String,
    /// Chunk store folder.
    pub store: String,
    /// Source files read.
    pub sources: usize,
    /// Points read.
    pub points_read: u64,
    /// Points kept (in at least one tile).
    pub points_kept: u64,
    /// Points outside every tile.
    pub dropped_outside: u64,
    /// Points with non-finite coordinates.
    pub dropped_invalid: u64,
    /// Points removed by class filters.
    pub dropped_class: u64,
    /// Non-empty tiles.
    pub tiles: usize,
    /// Stored points (skirt points count in every tile they are in).
    pub points_stored: u64,
    /// Chunk files written.
    pub chunks_written: usize,
    /// Chunk files kept from an earlier ingest (same content).
    pub chunks_reused: usize,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Of which reading, reprojecting and binning.
    pub seconds_read: f64,
    /// Of which sorting and writing chunk files and the manifest.
    pub seconds_write: f64,
    /// Points read per second.
    pub points_per_second: f64,
    /// Peak resident memory of the process, bytes (Linux).
    pub peak_rss_bytes: Option<u64>,
    /// Worker threads.
    pub threads: usize,
}

/// A range of points of one source.
#[derive(Debug, Clone, Copy)]
struct Unit {
    source: usize,
    start: u64,
    count: Option<u64>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    read: u64,
    kept: u64,
    outside: u64,
    invalid: u64,
    class: u64,
}

impl Counts {
    fn add(&mut self, o: &Counts) {
        self.read += o.read;
        self.kept += o.kept;
        self.outside += o.outside;
        self.invalid += o.invalid;
        self.class += o.class;
    }
}

fn units(sources: &[SourceInfo]) -> Vec<Unit> {
    let mut out = Vec::new();
    for (i, s) in sources.iter().enumerate() {
        let splittable =
            matches!(s.format, Format::Las) || (s.format == Format::Laz && s.laz_chunk.is_some());
        match (s.count, splittable) {
            (Some(n), true) if n > UNIT_POINTS => {
                let step = match s.laz_chunk {
                    Some(c) => UNIT_POINTS.div_ceil(c) * c,
                    None => UNIT_POINTS,
                };
                let mut start = 0;
                while start < n {
                    out.push(Unit {
                        source: i,
                        start,
                        count: Some(step.min(n - start)),
                    });
                    start += step;
                }
            }
            _ => out.push(Unit {
                source: i,
                start: 0,
                count: None,
            }),
        }
    }
    out
}

/// Which tiles can be finalised while reading goes on. A tile is finalised as soon as every
/// unit whose source's extent (from its header) reaches the tile is done, so chunk files are
/// sorted and written while other sources are still being read. Headers can understate their
/// bounds: a tile that receives points after it was finalised is marked dirty and finalised
/// again at the end, so correctness never depends on the headers.
struct Tracker {
    expected: Vec<Vec<u32>>,
    pending: Vec<AtomicU32>,
    finalised: Vec<AtomicBool>,
    dirty: Vec<AtomicBool>,
    done: Mutex<Vec<Option<Finalised>>>,
}

impl OnSpill for Tracker {
    fn spilled(&self, tile: u32) {
        if self.finalised[tile as usize].load(Ordering::SeqCst) {
            self.dirty[tile as usize].store(true, Ordering::SeqCst);
        }
    }
}

impl Tracker {
    fn new(plan: &Plan, work: &[Unit], identity: &[bool]) -> Tracker {
        let n = plan.tiles.len();
        let all: Vec<u32> = (0..n as u32).collect();
        let expected: Vec<Vec<u32>> = plan
            .source_extents
            .iter()
            .zip(identity)
            .map(|(e, same_crs)| match e {
                Some(e) => {
                    let size = (e.max[0] - e.min[0]).max(e.max[1] - e.min[1]);
                    let margin = plan.grid.skirt + 0.01 + if *same_crs { 0.0 } else { 0.01 * size };
                    plan.grid
                        .keys_covering(&e.expanded(margin), u64::MAX)
                        .map(|keys| keys.into_iter().filter_map(|k| plan.tiles.get(k)).collect())
                        .unwrap_or_else(|_| all.clone())
                }
                None => all.clone(),
            })
            .collect();
        let pending: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
        for u in work {
            for &t in &expected[u.source] {
                pending[t as usize].fetch_add(1, Ordering::Relaxed);
            }
        }
        Tracker {
            expected,
            pending,
            finalised: (0..n).map(|_| AtomicBool::new(false)).collect(),
            dirty: (0..n).map(|_| AtomicBool::new(false)).collect(),
            done: Mutex::new((0..n).map(|_| None).collect()),
        }
    }

    fn finalise(
        &self,
        plan: &Plan,
        spill: &SpillDir,
        tiles_dir: &std::path::Path,
        t: u32,
        budget: &Budget,
    ) -> Result<()> {
        let r = finalise_tile(plan, spill, tiles_dir, t, budget, || {
            self.finalised[t as usize].store(true, Ordering::SeqCst);
            self.dirty[t as usize].store(false, Ordering::SeqCst);
        })?;
        let mut done = self.done.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, Some(old))) = std::mem::replace(&mut done[t as usize], r) {
            old.abandon();
        }
        Ok(())
    }

    /// A unit is done: finalise the tiles no other unit is expected to touch.
    fn unit_done(
        &self,
        plan: &Plan,
        spill: &SpillDir,
        tiles_dir: &std::path::Path,
        u: &Unit,
        budget: &Budget,
    ) -> Result<()> {
        for &t in &self.expected[u.source] {
            if self.pending[t as usize].fetch_sub(1, Ordering::SeqCst) == 1 {
                self.finalise(plan, spill, tiles_dir, t, budget)?;
            }
        }
        Ok(())
    }
}

/// Holds the store's lock file for the duration of an ingest.
struct StoreLock(#[allow(dead_code)] fs::File);

fn lock_store(dir: &std::path::Path) -> Result<StoreLock> {
    let path = dir.join(".lock");
    let f = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io("create", &path, e))?;
    match f.try_lock() {
        Ok(()) => Ok(StoreLock(f)),
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::Resumable(format!(
            "{}: another citytile is ingesting into this store; wait for it to finish",
            dir.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io("lock", &path, e)),
    }
}

/// Reads every source of the plan into the chunk store at `plan.store_dir()`.
pub fn ingest(plan: &Plan, opts: &IngestOptions, progress: &ProgressBar) -> Result<IngestSummary> {
    let started = Instant::now();
    let store = plan.store_dir();
    let tiles_dir = store.join("tiles");
    fs::create_dir_all(&tiles_dir).map_err(|e| Error::io("create", &tiles_dir, e))?;
    let _lock = lock_store(&store)?;
    let spill = SpillDir::create(&store.join("spill"))?;
    let threads = rayon::current_num_threads();
    // Small per-worker buffers: spilling more often costs little (appends of sorted runs), and
    // keeps peak memory independent of the amount of data; the budget goes to sorting tiles.
    let bins_bytes = (opts.memory / (16 * threads as u64)).clamp(4 << 20, 16 << 20) as usize;

    let work = units(&plan.sources);
    // Sources already in the working CRS (the common case) need no PROJ call per unit.
    let identity = &plan.same_crs;
    let tracker = Tracker::new(plan, &work, identity);
    let budget = Budget::new(opts.memory);
    progress.set_length(plan.header_points());
    progress.set_message("reading");
    // Workers take units in order from a shared counter (rather than rayon's halving split),
    // so sources are read roughly in path order and tiles complete, and reach the disk, in a
    // wave behind the readers instead of all at the end.
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<Counts>>>> =
        Mutex::new((0..work.len()).map(|_| None).collect());
    rayon::broadcast(|_| loop {
        if failed.load(Ordering::SeqCst) {
            break;
        }
        let i = next.fetch_add(1, Ordering::SeqCst);
        let Some(u) = work.get(i) else { break };
        let r = read_unit(
            plan,
            u,
            identity[u.source],
            &spill,
            &tracker,
            bins_bytes,
            opts.batch,
            progress,
        )
        .and_then(|c| {
            tracker
                .unit_done(plan, &spill, &tiles_dir, u, &budget)
                .map(|_| c)
        });
        if r.is_err() {
            failed.store(true, Ordering::SeqCst);
        }
        results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(r);
    });
    let per_unit: Vec<Result<(usize, Counts)>> = results
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .zip(&work)
        .filter_map(|(r, u)| r.map(|r| r.map(|c| (u.source, c))))
        .collect();
    let mut counts = vec![Counts::default(); plan.sources.len()];
    let mut first_error = None;
    for r in per_unit {
        match r {
            Ok((s, c)) => counts[s].add(&c),
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    let abandon_all = |tracker: Tracker| {
        let done = tracker.done.into_inner().unwrap_or_else(|p| p.into_inner());
        done.into_iter()
            .flatten()
            .filter_map(|(_, p)| p)
            .for_each(|p| p.abandon());
    };
    if let Some(e) = first_error {
        abandon_all(tracker);
        return Err(e);
    }
    let seconds_read = started.elapsed().as_secs_f64();
    tracing::info!(
        "read and binned {} source(s) in {seconds_read:.2} s",
        plan.sources.len()
    );
    progress.set_message("writing chunks");
    // Tiles no unit expected (points beyond a header's bounds) and tiles that received points
    // after they were finalised.
    let late: Vec<u32> = (0..plan.tiles.len() as u32)
        .filter(|&t| {
            !tracker.finalised[t as usize].load(Ordering::SeqCst)
                || tracker.dirty[t as usize].load(Ordering::SeqCst)
        })
        .collect();
    if let Err(e) = late
        .par_iter()
        .try_for_each(|&t| tracker.finalise(plan, &spill, &tiles_dir, t, &budget))
    {
        abandon_all(tracker);
        return Err(e);
    }
    let done = tracker.done.into_inner().unwrap_or_else(|p| p.into_inner());
    let mut tiles = Vec::new();
    let mut pending = Vec::new();
    for (entry, p) in done.into_iter().flatten() {
        tiles.push(entry);
        pending.extend(p);
    }
    let written = pending.len();
    let reused = tiles.len() - written;
    publish_chunks(pending, &tiles_dir)?;
    spill.remove()?;

    let sources: Vec<SourceEntry> = plan
        .sources
        .iter()
        .zip(&counts)
        .map(|(s, c)| SourceEntry {
            path: s.rel.clone(),
            format: s.format.name().to_string(),
            role: s.role.clone(),
            crs: s.crs.clone(),
            points_read: c.read,
            points_kept: c.kept,
            dropped_outside: c.outside,
            dropped_invalid: c.invalid,
            dropped_class: c.class,
        })
        .collect();
    let manifest = Manifest::new(
        plan.name.clone(),
        plan.crs.clone(),
        plan.grid,
        sources,
        tiles,
    );
    let manifest_path = store.join("manifest.json");
    manifest
        .write(&manifest_path)
        .map_err(|e| Error::io("write", &manifest_path, e))?;
    collect_garbage(&tiles_dir, &manifest.tiles)?;

    let mut total = Counts::default();
    for c in &counts {
        total.add(c);
    }
    for (s, c) in plan.sources.iter().zip(&counts) {
        if c.invalid > 0 {
            tracing::warn!(
                "{}: {} point(s) with NaN/infinite coordinates (or that PROJ cannot transform) dropped",
                s.path.display(),
                c.invalid
            );
        }
        if c.outside > 0 {
            tracing::info!(
                "{}: {} point(s) outside the region's tiles dropped",
                s.path.display(),
                c.outside
            );
        }
        if let Some(n) = s.count {
            if n != c.read {
                tracing::warn!(
                    "{}: header announces {n} points, {} were read",
                    s.path.display(),
                    c.read
                );
            }
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(IngestSummary {
        region: plan.name.clone(),
        store: store.display().to_string(),
        sources: plan.sources.len(),
        points_read: total.read,
        points_kept: total.kept,
        dropped_outside: total.outside,
        dropped_invalid: total.invalid,
        dropped_class: total.class,
        tiles: manifest.tiles.len(),
        points_stored: manifest.stored_points(),
        chunks_written: written,
        chunks_reused: reused,
        seconds,
        seconds_read,
        seconds_write: seconds - seconds_read,
        points_per_second: total.read as f64 / seconds.max(1e-9),
        peak_rss_bytes: peak_rss_bytes(),
        threads,
    })
}

fn source_transform(plan: &Plan, src: &SourceInfo) -> Result<CrsTransform> {
    let from = Crs::parse(&src.crs).map_err(|e| Error::input(&src.path, e))?;
    let to = Crs::parse(&plan.crs).map_err(|e| Error::input(&plan.region_path, e))?;
    CrsTransform::new(&from, &to).map_err(|e| Error::input(&src.path, e))
}

#[allow(clippy::too_many_arguments)]
fn read_unit(
    plan: &Plan,
    u: &Unit,
    identity: bool,
    spill: &SpillDir,
    tracker: &Tracker,
    bins_bytes: usize,
    batch_size: usize,
    progress: &ProgressBar,
) -> Result<Counts> {
    let src = &plan.sources[u.source];
    let transform = if identity {
        None
    } else {
        Some(source_transform(plan, src)?)
    };
    let mut reader = open_reader(src, u.start)?;
    let mut bins = Bins::new(spill, tracker, plan.tiles.len(), bins_bytes);
    let mut batch = Batch::default();
    let mut c = Counts::default();
    let mut index = u.start;
    let grid = plan.grid;
    let mut keys = [tiling::TileKey { i: 0, j: 0 }; 4];
    loop {
        let want = match u.count {
            Some(n) => (n - (index - u.start)).min(batch_size as u64) as usize,
            None => batch_size,
        };
        if want == 0 {
            break;
        }
        let n = reader.read(want, &mut batch)?;
        if n == 0 {
            break;
        }
        if let Some(t) = &transform {
            t.transform(&mut batch.x, &mut batch.y, &mut batch.z)
                .map_err(|e| Error::input(&src.path, e))?;
        }
        for k in 0..n {
            let (x, y, z) = (batch.x[k], batch.y[k], batch.z[k]);
            let a = batch.attrs[k];
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                c.invalid += 1;
                continue;
            }
            if !src.keeps_class(a.class) {
                c.class += 1;
                continue;
            }
            let s = seq(src.index, index + k as u64);
            let mut kept = false;
            let n_keys = grid.skirt_keys(x, y, &mut keys);
            for &key in &keys[..n_keys] {
                let Some(t) = plan.tiles.get(key) else {
                    continue;
                };
                let o = grid.tile_origin(key);
                let mut rec = a;
                rec.source = src.index;
                rec.pos = [(x - o[0]) as f32, (y - o[1]) as f32, z as f32];
                bins.push(t, SpillRecord { seq: s, rec })?;
                kept = true;
            }
            if kept {
                c.kept += 1;
            } else {
                c.outside += 1;
            }
        }
        c.read += n as u64;
        index += n as u64;
        progress.inc(n as u64);
    }
    bins.flush()?;
    Ok(c)
}

/// Peak resident set size of this process (VmHWM), where the OS reports it.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The manifest of a finished store, if there is one.
pub fn load_manifest(plan: &Plan) -> Option<Manifest> {
    Manifest::load(&plan.store_dir().join("manifest.json")).ok()
}
