//! From spill files to the chunk store: sort each tile's points into their defined order, write
//! the chunk file (named by its content digest, so an unchanged tile is not rewritten and an
//! interrupted ingest never touches a file the current manifest uses), then the manifest.

use super::bins::{SpillDir, SpillRecord};
use crate::error::{Error, Result};
use crate::plan::Plan;
use rayon::prelude::*;
use std::fs;
use std::path::Path;
use std::sync::{Condvar, Mutex};
use tiling::atomic::{sync_dir, PendingFile};
use tiling::chunk::FLAG_HAS_NORMAL;
use tiling::chunk::{chunk_digest, chunk_header, points_digest, write_chunk_pending};
use tiling::{Bounds3, PointRecord, TileEntry};

/// A byte budget shared by parallel workers: a job waits until its bytes fit, except that one
/// job always runs (a tile larger than the budget is processed alone).
pub struct Budget {
    used: Mutex<u64>,
    freed: Condvar,
    limit: u64,
}

impl Budget {
    /// A budget of `limit` bytes.
    pub fn new(limit: u64) -> Budget {
        Budget {
            used: Mutex::new(0),
            freed: Condvar::new(),
            limit,
        }
    }
    fn acquire(&self, n: u64) {
        let mut used = self.used.lock().unwrap_or_else(|p| p.into_inner());
        while *used > 0 && *used + n > self.limit {
            used = self.freed.wait(used).unwrap_or_else(|p| p.into_inner());
        }
        *used += n;
    }
    fn release(&self, n: u64) {
        *self.used.lock().unwrap_or_else(|p| p.into_inner()) -= n;
        self.freed.notify_all();
    }
}

/// A finalised tile: its manifest entry and, if its chunk is new, the file on its way to disk.
pub type Finalised = (TileEntry, Option<PendingFile>);

/// Sorts a tile's spill into its chunk file, within the memory budget. The spill file stays
/// (the tile may receive more points if a source's header understated its bounds).
/// `mark` runs under the tile's spill lock just before the spill is read.
pub fn finalise_tile(
    plan: &Plan,
    spill: &SpillDir,
    tiles_dir: &Path,
    t: u32,
    budget: &Budget,
    mark: impl FnOnce(),
) -> Result<Option<Finalised>> {
    let path = spill.path(t);
    let Ok(meta) = fs::metadata(&path) else {
        spill.with_tile(t, mark);
        return Ok(None);
    };
    let need = meta.len() * 2;
    budget.acquire(need);
    let r = spill
        .with_tile(t, || {
            mark();
            map_spill(&path)
        })
        .and_then(|map| {
            with_sorted_records(&map, |recs, normals| {
                write_tile(plan, tiles_dir, t, recs, normals)
            })
        });
    budget.release(need);
    r.map(Some)
}

/// Waits for every new chunk file (their writeback started as each was written) and renames
/// them into place, then makes the renames durable, so a manifest written after this names
/// only complete files.
pub fn publish_chunks(pending: Vec<PendingFile>, tiles_dir: &Path) -> Result<()> {
    pending
        .into_par_iter()
        .map(|p| {
            let path = p.path().to_path_buf();
            p.finish().map_err(|e| Error::io("write", &path, e))
        })
        .collect::<Result<Vec<()>>>()?;
    sync_dir(tiles_dir).map_err(|e| Error::io("sync", tiles_dir, e))
}

/// A tile's spill file, mapped read-only. Appends after mapping are not seen (and are caught by
/// the dirty flag), so the mapping is a consistent snapshot.
fn map_spill(path: &Path) -> Result<memmap2::Mmap> {
    let f = fs::File::open(path).map_err(|e| Error::io("read", path, e))?;
    // SAFETY: spill files are only ever appended to; the mapped prefix never changes.
    let map = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io("map", path, e))?;
    if !map.len().is_multiple_of(std::mem::size_of::<SpillRecord>()) {
        return Err(Error::Internal(format!(
            "{}: spill file of {} bytes is not whole records",
            path.display(),
            map.len()
        )));
    }
    Ok(map)
}

/// Sorts a spill's records into sequence order, then calls `f` with them.
fn with_sorted_records<T>(
    map: &[u8],
    f: impl FnOnce(&[PointRecord], Option<&[[f32; 3]]>) -> Result<T>,
) -> Result<T> {
    let recs: &[SpillRecord] = bytemuck::try_cast_slice(map)
        .map_err(|e| Error::Internal(format!("spill mapping: {e}")))?;
    if recs.len() > u32::MAX as usize {
        return Err(Error::Input(format!(
            "a tile holds {} points, more than 4.29 billion; use smaller tiles",
            recs.len()
        )));
    }
    // Sort (key, index) pairs, not 48-byte records. The spill is a concatenation of runs
    // already in order (one per flush of a worker), which the stable sort detects and merges;
    // keys are unique, so there is one order. (Fresh buffers per tile, not per-thread reuse:
    // kept buffers would overlap with the other workers' reading and raise peak memory.)
    let mut order: Vec<(u64, u32)> = recs
        .iter()
        .enumerate()
        .map(|(i, r)| (r.seq, i as u32))
        .collect();
    if order.len() > 1 << 16 {
        order.par_sort_by_key(|o| o.0);
    } else {
        order.sort_by_key(|o| o.0);
    }
    let records: Vec<PointRecord> = order.iter().map(|o| recs[o.1 as usize].rec).collect();
    let normals: Option<Vec<[f32; 3]>> = records
        .iter()
        .any(|r| r.flags & FLAG_HAS_NORMAL != 0)
        .then(|| order.iter().map(|o| recs[o.1 as usize].normal).collect());
    drop(order);
    f(&records, normals.as_deref())
}

/// Writes one tile's chunk (returned pending), or finds it already written.
fn write_tile(
    plan: &Plan,
    tiles_dir: &Path,
    t: u32,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> Result<Finalised> {
    let key = plan.tiles.keys()[t as usize];
    let o = plan.grid.tile_origin(key);
    let origin = [o[0], o[1], 0.0];
    let mut bounds = Bounds3::empty();
    for r in records {
        bounds.extend([
            origin[0] + r.pos[0] as f64,
            origin[1] + r.pos[1] as f64,
            r.pos[2] as f64,
        ]);
    }
    let header = chunk_header(key, origin, records.len() as u64, normals.is_some());
    let digest = chunk_digest(&header, records, normals);
    let file = format!("{key}-{}.pts", &digest[..16]);
    let path = tiles_dir.join(&file);
    let expected_len = 64
        + records.len() as u64
            * (std::mem::size_of::<PointRecord>() + normals.map_or(0, |_| 12)) as u64;
    // Files under their final name are complete (renamed only after fsync), and the name
    // carries the content digest: an equal file needs no rewrite.
    let exists = fs::metadata(&path).is_ok_and(|m| m.len() == expected_len)
        || tiling::chunk::compressed_path(&path).is_file();
    let pending = if exists {
        None
    } else {
        Some(
            write_chunk_pending(&path, &header, records, normals)
                .map_err(|e| Error::io("write", &path, e))?,
        )
    };
    Ok((
        TileEntry {
            key,
            file,
            count: records.len() as u64,
            core: plan.grid.core_bounds(key),
            bounds,
            digest,
            points: points_digest(&header, records, normals),
        },
        pending,
    ))
}

/// Removes temporary files a killed run left in `dir` (`.name.tmp-…`, see `AtomicFile`).
pub fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    tiling::atomic::remove_temporaries(dir)
        .map(|_| ())
        .map_err(|e| Error::io("clean temporary files in", dir, e))
}

/// Removes chunk files the manifest does not name, and stray temporary files.
pub fn collect_garbage(tiles_dir: &Path, keep: &[TileEntry]) -> Result<usize> {
    // A chunk may be cold: `name.pts.zst` in place of `name.pts`.
    let keep: std::collections::HashSet<String> = keep
        .iter()
        .flat_map(|t| [t.file.clone(), format!("{}.zst", t.file)])
        .collect();
    let mut removed = 0;
    let entries = fs::read_dir(tiles_dir).map_err(|e| Error::io("list", tiles_dir, e))?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !keep.contains(&name) {
            fs::remove_file(e.path()).map_err(|err| Error::io("remove", &e.path(), err))?;
            removed += 1;
        }
    }
    Ok(removed)
}
