//! The ingest driver: split sources into work units, read and bin them in parallel, then build
//! the chunk store and publish its manifest.

use super::bins::{seq, Bins, SpillDir};
use super::store::{collect_garbage, publish_chunks, Budget};
use super::tracker::{Tracker, Unit};
use crate::build_dir::remove_stale_temporaries;
use crate::cloud::{open_reader, Batch, SourceInfo};
use crate::config::Format;
use crate::error::{Error, Io, Result};
use crate::plan::Plan;
use indicatif::ProgressBar;
use serde::Serialize;
use std::fs;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;
use tiling::{Crs, CrsTransform, Manifest, SourceEntry, TileEntry};

/// Points per work unit of a LAS/LAZ file (rounded to whole LAZ chunks): large enough that
/// opening a reader is negligible, small enough to keep both cores busy on one big file.
pub const UNIT_POINTS: u64 = 500_000;

/// How to ingest.
#[derive(Debug, Clone)]
pub struct IngestOptions {
    /// Memory budget in bytes for buffers (the largest tile must still fit once, when sorted).
    pub memory: u64,
    /// Points read per batch.
    pub batch: usize,
    /// Wait for another process ingesting into the same store instead of failing (shards of
    /// one build: the first ingests, the others then find the store up to date).
    pub wait: bool,
}

impl Default for IngestOptions {
    fn default() -> Self {
        IngestOptions {
            memory: 2 << 30,
            batch: 1 << 16,
            wait: false,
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
    /// The sources, settings and region had not changed: nothing was read.
    pub up_to_date: bool,
}

#[derive(Debug, Clone, Copy)]
struct Counts {
    read: u64,
    kept: u64,
    outside: u64,
    invalid: u64,
    class: u64,
    /// Valid points read, by class.
    by_class: [u64; 256],
    /// xy extent of the kept points (empty: min > max).
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Default for Counts {
    fn default() -> Self {
        Counts {
            read: 0,
            kept: 0,
            outside: 0,
            invalid: 0,
            class: 0,
            by_class: [0; 256],
            lo: [f64::INFINITY; 2],
            hi: [f64::NEG_INFINITY; 2],
        }
    }
}

impl Counts {
    fn keep(&mut self, x: f64, y: f64) {
        self.kept += 1;
        self.lo = [self.lo[0].min(x), self.lo[1].min(y)];
        self.hi = [self.hi[0].max(x), self.hi[1].max(y)];
    }

    fn add(&mut self, o: &Counts) {
        self.lo = [self.lo[0].min(o.lo[0]), self.lo[1].min(o.lo[1])];
        self.hi = [self.hi[0].max(o.hi[0]), self.hi[1].max(o.hi[1])];
        self.read += o.read;
        self.kept += o.kept;
        self.outside += o.outside;
        self.invalid += o.invalid;
        self.class += o.class;
        for (a, b) in self.by_class.iter_mut().zip(o.by_class) {
            *a += b;
        }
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

/// Holds the store's lock file for the duration of an ingest.
struct StoreLock(#[allow(dead_code)] fs::File);

fn lock_store(dir: &std::path::Path, wait: bool) -> Result<StoreLock> {
    let path = dir.join(".lock");
    let f = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| Error::io(Io::Create, &path, e))?;
    match f.try_lock() {
        Ok(()) => Ok(StoreLock(f)),
        Err(std::fs::TryLockError::WouldBlock) if wait => {
            tracing::info!(
                "another citytile is ingesting into {}; waiting",
                dir.display()
            );
            f.lock().map_err(|e| Error::io(Io::Lock, &path, e))?;
            Ok(StoreLock(f))
        }
        Err(std::fs::TryLockError::WouldBlock) => Err(Error::Resumable(format!(
            "{}: another citytile is ingesting into this store; wait for it to finish",
            dir.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(Error::io(Io::Lock, &path, e)),
    }
}

/// What every worker of one ingest shares.
struct Job<'a> {
    plan: &'a Plan,
    spill: SpillDir,
    tiles_dir: PathBuf,
    tracker: Tracker,
    budget: Budget,
    bins_bytes: usize,
    batch: usize,
    progress: &'a ProgressBar,
}

/// Reads every source of the plan into the chunk store at `plan.store_dir()`.
pub fn ingest(plan: &Plan, opts: &IngestOptions, progress: &ProgressBar) -> Result<IngestSummary> {
    let started = Instant::now();
    let store = plan.store_dir();
    let tiles_dir = plan.chunks_dir();
    fs::create_dir_all(&tiles_dir).map_err(|e| Error::io(Io::Create, &tiles_dir, e))?;
    let _lock = lock_store(&store, opts.wait)?;
    // A run killed while writing the manifest leaves its temporary behind.
    remove_stale_temporaries(&store)?;
    // Sources, settings and region unchanged since the store was made: nothing to read.
    let digests = plan.source_digests()?;
    let inputs = plan.inputs_digest(&digests);
    let manifest_path = plan.manifest_path();
    if let Ok(old) = Manifest::load(&manifest_path) {
        if old.inputs == inputs
            && old
                .tiles
                .iter()
                .all(|t| tiling::chunk::chunk_exists(&tiles_dir.join(&t.file)))
        {
            tracing::info!(
                "sources unchanged since the last ingest: the chunk store is up to date"
            );
            // A killed ingest may have left chunk files (or their temporaries) behind.
            collect_garbage(&tiles_dir, &old.tiles)?;
            return Ok(up_to_date(plan, &old, started));
        }
    }
    let threads = rayon::current_num_threads();
    let work = units(&plan.sources);
    let job = Job {
        plan,
        spill: SpillDir::create(&store.join("spill"))?,
        tiles_dir,
        tracker: Tracker::new(plan, &work),
        budget: Budget::new(opts.memory),
        // Small per-worker buffers: spilling more often costs little (appends of sorted runs)
        // and keeps peak memory independent of the amount of data; the budget goes to sorting.
        // (They stay allocated for the whole read: 4 MiB, about 100k points, each.)
        bins_bytes: (opts.memory / (64 * threads as u64)).clamp(1 << 20, 4 << 20) as usize,
        batch: opts.batch,
        progress,
    };
    progress.set_length(plan.header_points());
    progress.set_message("reading");
    let counts = match read_all(&job, &work) {
        Ok(c) => c,
        Err(e) => {
            job.tracker.abandon();
            return Err(e);
        }
    };
    let seconds_read = started.elapsed().as_secs_f64();
    tracing::info!(
        "read and binned {} source(s) in {seconds_read:.2} s",
        plan.sources.len()
    );
    progress.set_message("writing chunks");
    let late = job.tracker.late();
    // One after another: each sort is parallel inside, and a budget-holding thread must not
    // steal another tile's task (it could wait for the budget it holds itself).
    let late_result = late.iter().try_for_each(|&t| {
        job.tracker
            .finalise(plan, &job.spill, &job.tiles_dir, t, &job.budget)
    });
    if let Err(e) = late_result {
        job.tracker.abandon();
        return Err(e);
    }
    tracing::info!(
        "finalised {} tile(s) after reading at {:.2} s",
        late.len(),
        started.elapsed().as_secs_f64()
    );
    let mut tiles: Vec<TileEntry> = Vec::new();
    let mut pending = Vec::new();
    for (entry, p) in job.tracker.into_results() {
        tiles.push(entry);
        pending.extend(p);
    }
    let (written, reused) = (pending.len(), tiles.len() - pending.len());
    publish_chunks(pending, &job.tiles_dir)?;
    tracing::info!(
        "{written} new chunk file(s) on disk at {:.2} s",
        started.elapsed().as_secs_f64()
    );
    job.spill.remove()?;
    let mut manifest = Manifest::new(
        plan.name.clone(),
        plan.crs.clone(),
        plan.grid,
        source_entries(plan, &counts, &digests),
        tiles,
    );
    manifest.inputs = inputs;
    manifest
        .write(&manifest_path)
        .map_err(|e| Error::io(Io::Write, &manifest_path, e))?;
    collect_garbage(&job.tiles_dir, &manifest.tiles)?;
    warn_about_drops(plan, &counts);

    let mut total = Counts::default();
    counts.iter().for_each(|c| total.add(c));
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
        peak_rss_bytes: crate::memory::peak_rss_bytes(),
        threads,
        up_to_date: false,
    })
}

/// Runs every unit on every worker of the pool. Workers take units in order from a shared
/// counter (rather than rayon's halving split), so sources are read roughly in path order and
/// tiles complete, and reach the disk, in a wave behind the readers. Returns counts per source;
/// on failure, the error of the first failing unit.
fn read_all(job: &Job, work: &[Unit]) -> Result<Vec<Counts>> {
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Result<Counts>>>> =
        Mutex::new((0..work.len()).map(|_| None).collect());
    rayon::broadcast(|_| {
        // One buffer per worker for all its units: allocated once, never regrown.
        let mut bins = Bins::new(
            &job.spill,
            &job.tracker,
            job.plan.tiles.len(),
            job.bins_bytes,
        );
        loop {
            if failed.load(Ordering::SeqCst) {
                break;
            }
            let i = next.fetch_add(1, Ordering::SeqCst);
            let Some(u) = work.get(i) else { break };
            let r = read_unit(job, u, &mut bins).and_then(|c| {
                job.tracker
                    .unit_done(job.plan, &job.spill, &job.tiles_dir, u, &job.budget)
                    .map(|_| c)
            });
            if r.is_err() {
                failed.store(true, Ordering::SeqCst);
            }
            results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(r);
        }
    });
    let mut counts = vec![Counts::default(); job.plan.sources.len()];
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    for (r, u) in results.into_iter().zip(work) {
        match r {
            Some(Ok(c)) => counts[u.source].add(&c),
            Some(Err(e)) => return Err(e),
            None => {}
        }
    }
    Ok(counts)
}

fn source_entries(plan: &Plan, counts: &[Counts], digests: &[String]) -> Vec<SourceEntry> {
    plan.sources
        .iter()
        .zip(counts)
        .zip(digests)
        .map(|((s, c), f)| SourceEntry {
            path: s.rel.clone(),
            format: s.format.name().to_string(),
            role: s.role.clone(),
            crs: s.crs.clone(),
            points_read: c.read,
            points_kept: c.kept,
            dropped_outside: c.outside,
            dropped_invalid: c.invalid,
            dropped_class: c.class,
            classes: (0..=255u8)
                .filter(|&k| c.by_class[k as usize] > 0)
                .map(|k| (k, c.by_class[k as usize]))
                .collect(),
            digest: f.clone(),
            // The kept points' extent, from the data (headers may be wrong).
            bounds: (c.kept > 0).then_some(tiling::Bounds2 {
                min: c.lo,
                max: c.hi,
            }),
        })
        .collect()
}

/// The summary of an ingest that found the store up to date (the counts are the last
/// ingest's).
fn up_to_date(plan: &Plan, m: &Manifest, started: Instant) -> IngestSummary {
    let sum = |f: fn(&SourceEntry) -> u64| m.sources.iter().map(f).sum::<u64>();
    let seconds = started.elapsed().as_secs_f64();
    IngestSummary {
        region: plan.name.clone(),
        store: plan.store_dir().display().to_string(),
        sources: plan.sources.len(),
        points_read: 0,
        points_kept: sum(|s| s.points_kept),
        dropped_outside: sum(|s| s.dropped_outside),
        dropped_invalid: sum(|s| s.dropped_invalid),
        dropped_class: sum(|s| s.dropped_class),
        tiles: m.tiles.len(),
        points_stored: m.stored_points(),
        chunks_written: 0,
        chunks_reused: m.tiles.len(),
        seconds,
        seconds_read: 0.0,
        seconds_write: 0.0,
        points_per_second: 0.0,
        peak_rss_bytes: crate::memory::peak_rss_bytes(),
        threads: rayon::current_num_threads(),
        up_to_date: true,
    }
}

fn warn_about_drops(plan: &Plan, counts: &[Counts]) {
    for (s, c) in plan.sources.iter().zip(counts) {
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
}

fn source_transform(plan: &Plan, src: &SourceInfo) -> Result<CrsTransform> {
    let from = Crs::parse(&src.crs).map_err(|e| Error::input(&src.path, e))?;
    let to = Crs::parse(&plan.crs).map_err(|e| Error::input(&plan.region_path, e))?;
    CrsTransform::new(&from, &to).map_err(|e| Error::input(&src.path, e))
}

/// The part of a tile's core that lies in no other tile's skirt: a point there belongs to this
/// tile alone.
struct Interior {
    tile: u32,
    origin: [f64; 2],
    interior: tiling::Bounds2,
}

impl Interior {
    fn of(grid: &tiling::TileGrid, key: tiling::TileKey, tile: u32) -> Interior {
        let core = grid.core_bounds(key);
        Interior {
            tile,
            origin: grid.tile_origin(key),
            // Shrunk by the skirt, and by a further micrometre so that float rounding at the
            // boundary always defers to the exact test.
            interior: core.expanded(-(grid.skirt + 1e-6)),
        }
    }
}

/// Reads one unit: decode, reproject, filter, and bin into every tile whose skirt holds a point.
fn read_unit(job: &Job, u: &Unit, bins: &mut Bins) -> Result<Counts> {
    let plan = job.plan;
    let src = &plan.sources[u.source];
    // Sources already in the working CRS (the common case) need no PROJ call.
    let transform = if plan.same_crs[u.source] {
        None
    } else {
        Some(source_transform(plan, src)?)
    };
    let mut reader = open_reader(src, u.start)?;
    let mut batch = Batch::default();
    let mut c = Counts::default();
    let mut index = u.start;
    let grid = plan.grid;
    let mut keys = [tiling::TileKey { i: 0, j: 0 }; 4];
    let mut fast: Option<Interior> = None;
    loop {
        let want = match u.count {
            Some(n) => (n - (index - u.start)).min(job.batch as u64) as usize,
            None => job.batch,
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
        if !plan.colour_from.is_empty() {
            super::colour::colour_points(&plan.colour_from, &mut batch, n)?;
        }
        if !plan.ndvi_from.is_empty() {
            super::colour::ndvi_points(&plan.ndvi_from, &mut batch, n)?;
        }
        for k in 0..n {
            let (x, y, z) = (batch.x[k], batch.y[k], batch.z[k]);
            let a = batch.attrs[k];
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                c.invalid += 1;
                continue;
            }
            c.by_class[a.class as usize] += 1;
            if !src.keeps_class(a.class) {
                c.class += 1;
                continue;
            }
            let s = seq(src.index, index + k as u64);
            let mut rec = a;
            rec.source = src.index;
            let normal = batch.normal(k);
            // Fast path: consecutive points are near each other, and most lie in the part of
            // the last tile that no neighbour's skirt reaches.
            if let Some(f) = &fast {
                if x >= f.interior.min[0]
                    && x < f.interior.max[0]
                    && y >= f.interior.min[1]
                    && y < f.interior.max[1]
                {
                    rec.pos = [(x - f.origin[0]) as f32, (y - f.origin[1]) as f32, z as f32];
                    bins.push(f.tile, s, rec, normal)?;
                    c.keep(x, y);
                    continue;
                }
            }
            let mut kept = false;
            let n_keys = grid.skirt_keys(x, y, &mut keys);
            for &key in &keys[..n_keys] {
                let Some(t) = plan.tiles.get(key) else {
                    continue;
                };
                let o = grid.tile_origin(key);
                rec.pos = [(x - o[0]) as f32, (y - o[1]) as f32, z as f32];
                bins.push(t, s, rec, normal)?;
                kept = true;
            }
            if n_keys == 1 && kept {
                fast = Some(Interior::of(
                    &grid,
                    keys[0],
                    plan.tiles.get(keys[0]).expect("kept"),
                ));
            }
            if kept {
                c.keep(x, y);
            } else {
                c.outside += 1;
            }
        }
        c.read += n as u64;
        index += n as u64;
        job.progress.inc(n as u64);
    }
    bins.flush()?;
    Ok(c)
}

impl IngestSummary {
    /// The summary as the CLI prints it: points read, stored and dropped, and the store.
    pub fn render_text(&self) -> String {
        format!(
            "ingested {} points from {} source(s) into {} tile(s) ({} stored with skirts) in {:.2} s ({:.0} points/s)\n\
             dropped: {} outside the region, {} invalid, {} by class; chunks written {}, kept {}\n\
             store: {}\n",
            self.points_read,
            self.sources,
            self.tiles,
            self.points_stored,
            self.seconds,
            self.points_per_second,
            self.dropped_outside,
            self.dropped_invalid,
            self.dropped_class,
            self.chunks_written,
            self.chunks_reused,
            self.store
        )
    }
}
