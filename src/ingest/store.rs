//! From spill files to the chunk store: sort each tile's points into their defined order, write
//! the chunk file (named by its content digest, so an unchanged tile is not rewritten and an
//! interrupted ingest never touches a file the current manifest uses), then the manifest.

use super::bins::{SpillDir, SpillRecord};
use crate::error::{Error, Result};
use crate::plan::Plan;
use rayon::prelude::*;
use std::fs;
use std::io::Read;
use std::path::Path;
use std::sync::{Condvar, Mutex};
use tiling::chunk::{chunk_digest, chunk_header, write_chunk};
use tiling::{Bounds3, PointRecord, TileEntry};

/// What finalising did.
pub struct Finalised {
    /// Entries of the non-empty tiles, in tile order.
    pub tiles: Vec<TileEntry>,
    /// Chunk files written.
    pub written: usize,
    /// Chunk files already present with the same content.
    pub reused: usize,
}

/// A byte budget shared by parallel workers: a job waits until its bytes fit, except that one
/// job always runs (a tile larger than the budget is processed alone).
struct Budget {
    used: Mutex<u64>,
    freed: Condvar,
    limit: u64,
}

impl Budget {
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

/// Turns every tile's spill file into a chunk file in `tiles_dir`.
pub fn finalise(
    plan: &Plan,
    spill: &SpillDir,
    tiles_dir: &Path,
    memory: u64,
    progress: &indicatif::ProgressBar,
) -> Result<Finalised> {
    let jobs: Vec<(u32, u64)> = (0..plan.tiles.len() as u32)
        .filter_map(|t| fs::metadata(spill.path(t)).ok().map(|m| (t, m.len())))
        .collect();
    progress.set_length(jobs.len() as u64);
    progress.set_position(0);
    // Sorting needs the records twice over (spill + chunk form).
    let budget = Budget {
        used: Mutex::new(0),
        freed: Condvar::new(),
        limit: memory,
    };
    let results: Vec<Result<(TileEntry, bool)>> = jobs
        .par_iter()
        .map(|&(t, bytes)| {
            let need = bytes * 2;
            budget.acquire(need);
            let r = finalise_tile(plan, spill, tiles_dir, t);
            budget.release(need);
            progress.inc(1);
            r
        })
        .collect();
    let mut tiles = Vec::with_capacity(results.len());
    let (mut written, mut reused) = (0, 0);
    for r in results {
        let (entry, was_written) = r?;
        if was_written {
            written += 1;
        } else {
            reused += 1;
        }
        tiles.push(entry);
    }
    Ok(Finalised {
        tiles,
        written,
        reused,
    })
}

fn read_spill(path: &Path) -> Result<Vec<SpillRecord>> {
    let mut f = fs::File::open(path).map_err(|e| Error::io("read", path, e))?;
    let len = f.metadata().map_err(|e| Error::io("read", path, e))?.len() as usize;
    let size = std::mem::size_of::<SpillRecord>();
    if !len.is_multiple_of(size) {
        return Err(Error::Internal(format!(
            "{}: spill file of {len} bytes is not whole records",
            path.display()
        )));
    }
    let mut recs = vec![SpillRecord::default(); len / size];
    f.read_exact(bytemuck::cast_slice_mut(&mut recs))
        .map_err(|e| Error::io("read", path, e))?;
    Ok(recs)
}

fn finalise_tile(
    plan: &Plan,
    spill: &SpillDir,
    tiles_dir: &Path,
    t: u32,
) -> Result<(TileEntry, bool)> {
    let key = plan.tiles.keys()[t as usize];
    let spill_path = spill.path(t);
    let mut recs = read_spill(&spill_path)?;
    // Sequence numbers are unique, so an unstable sort gives one order.
    if recs.len() > 1 << 16 {
        recs.par_sort_unstable_by_key(|r| r.seq);
    } else {
        recs.sort_unstable_by_key(|r| r.seq);
    }
    let records: Vec<PointRecord> = recs.iter().map(|r| r.rec).collect();
    drop(recs);
    let o = plan.grid.tile_origin(key);
    let origin = [o[0], o[1], 0.0];
    let mut bounds = Bounds3::empty();
    for r in &records {
        bounds.extend([
            origin[0] + r.pos[0] as f64,
            origin[1] + r.pos[1] as f64,
            r.pos[2] as f64,
        ]);
    }
    let header = chunk_header(key, origin, records.len() as u64);
    let digest = chunk_digest(&header, &records);
    let file = format!("{key}-{}.pts", &digest[..16]);
    let path = tiles_dir.join(&file);
    let expected_len = 64 + records.len() as u64 * std::mem::size_of::<PointRecord>() as u64;
    let exists = fs::metadata(&path).is_ok_and(|m| m.len() == expected_len);
    if !exists {
        write_chunk(&path, &header, &records).map_err(|e| Error::io("write", &path, e))?;
    }
    fs::remove_file(&spill_path).map_err(|e| Error::io("remove", &spill_path, e))?;
    Ok((
        TileEntry {
            key,
            file,
            count: records.len() as u64,
            core: plan.grid.core_bounds(key),
            bounds,
            digest,
        },
        !exists,
    ))
}

/// Removes chunk files the manifest does not name, and stray temporary files.
pub fn collect_garbage(tiles_dir: &Path, keep: &[TileEntry]) -> Result<usize> {
    let keep: std::collections::HashSet<&str> = keep.iter().map(|t| t.file.as_str()).collect();
    let mut removed = 0;
    let entries = fs::read_dir(tiles_dir).map_err(|e| Error::io("list", tiles_dir, e))?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !keep.contains(name.as_str()) {
            fs::remove_file(e.path()).map_err(|err| Error::io("remove", &e.path(), err))?;
            removed += 1;
        }
    }
    Ok(removed)
}
