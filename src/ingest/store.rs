//! From spill files to the chunk store: sort each tile's points into their defined order, write
//! the chunk file (named by its content digest, so an unchanged tile is not rewritten and an
//! interrupted ingest never touches a file the current manifest uses), then the manifest.

use super::bins::{seq_of, SpillDir, SpillNormal, SpillRecord};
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
    let npath = spill.normals_path(t);
    let r = spill
        .with_tile(t, || {
            mark();
            let normals = match fs::metadata(&npath) {
                Ok(_) => Some(map_spill::<SpillNormal>(&npath)?),
                Err(_) => None,
            };
            Ok((map_spill::<SpillRecord>(&path)?, normals))
        })
        .and_then(|(map, normals)| {
            with_sorted_records(&map, normals.as_deref(), |recs, normals| {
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

/// A tile's spill file of `T` records, mapped read-only. Appends after mapping are not seen
/// (and are caught by the dirty flag), so the mapping is a consistent snapshot.
fn map_spill<T>(path: &Path) -> Result<memmap2::Mmap> {
    let f = fs::File::open(path).map_err(|e| Error::io("read", path, e))?;
    // SAFETY: spill files are only ever appended to; the mapped prefix never changes.
    let map = unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io("map", path, e))?;
    if !map.len().is_multiple_of(std::mem::size_of::<T>()) {
        return Err(Error::Internal(format!(
            "{}: spill file of {} bytes is not whole records",
            path.display(),
            map.len()
        )));
    }
    Ok(map)
}

/// The (key, index) pairs of spilled items, sorted by key. A spill is a concatenation of runs
/// already in order (one per flush of a worker), which the stable sort detects and merges;
/// keys are unique, so there is one order. Pairs, not whole records, are sorted.
fn sorted_order(keys: impl ExactSizeIterator<Item = u64>) -> Vec<(u64, u32)> {
    let mut order: Vec<(u64, u32)> = keys.enumerate().map(|(i, k)| (k, i as u32)).collect();
    if order.len() > 1 << 16 {
        order.par_sort_by_key(|o| o.0);
    } else {
        order.sort_by_key(|o| o.0);
    }
    order
}

/// Sorts a spill's records into sequence order, and the normals spill (if any) with them,
/// then calls `f` with them. (Fresh buffers per tile, not per-thread reuse: kept buffers
/// would overlap with the other workers' reading and raise peak memory.)
fn with_sorted_records<T>(
    map: &[u8],
    normals_map: Option<&[u8]>,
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
    let order = sorted_order(recs.iter().map(|r| seq_of(r.seq)));
    let records: Vec<PointRecord> = order.iter().map(|o| recs[o.1 as usize].rec).collect();
    drop(order);
    let normals = match normals_map {
        Some(m) => {
            let spilled: &[SpillNormal] = bytemuck::try_cast_slice(m)
                .map_err(|e| Error::Internal(format!("normals spill mapping: {e}")))?;
            Some(normals_in_order(&records, spilled)?)
        }
        None => None,
    };
    f(&records, normals.as_deref())
}

/// The normal of every record in order (zero for those without one), from the spilled
/// normals, which are those of the records flagged [`FLAG_HAS_NORMAL`], in any order.
fn normals_in_order(records: &[PointRecord], spilled: &[SpillNormal]) -> Result<Vec<[f32; 3]>> {
    let order = sorted_order(spilled.iter().map(|n| seq_of(n.seq)));
    let mut next = order.iter().map(|o| spilled[o.1 as usize].normal);
    let mut out = Vec::with_capacity(records.len());
    for r in records {
        if r.flags & FLAG_HAS_NORMAL != 0 {
            let n = next.next().ok_or_else(|| {
                Error::Internal("normals spill holds fewer normals than flagged points".into())
            })?;
            out.push(n);
        } else {
            out.push([0.0; 3]);
        }
    }
    if next.next().is_some() {
        return Err(Error::Internal(
            "normals spill holds more normals than flagged points".into(),
        ));
    }
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::bins::seq_words;

    fn rec(x: f32, normal: bool) -> PointRecord {
        PointRecord {
            pos: [x, 0.0, 0.0],
            flags: if normal { FLAG_HAS_NORMAL } else { 0 },
            ..Default::default()
        }
    }

    /// Two spilled runs (as two workers' flushes leave them), points with and without normals
    /// mixed: records come out in key order, each with its own normal, zero for the others.
    #[test]
    fn records_and_their_normals_come_out_in_key_order() {
        // (key, has normal), in spill order: run 1 is keys 10..13, run 2 keys 0..3.
        let spilled = [
            (10, true),
            (11, false),
            (12, true),
            (0, false),
            (1, true),
            (2, true),
        ];
        let recs: Vec<SpillRecord> = spilled
            .iter()
            .map(|&(k, n)| SpillRecord {
                seq: seq_words(k | 1 << 40),
                rec: rec(k as f32, n),
            })
            .collect();
        // Normals spill in its own order: by run, but the runs swapped.
        let normals: Vec<SpillNormal> = [1u64, 2, 10, 12]
            .iter()
            .map(|&k| SpillNormal {
                seq: seq_words(k | 1 << 40),
                normal: [k as f32, 0.0, 1.0],
            })
            .collect();
        let (xs, ns) = with_sorted_records(
            bytemuck::cast_slice(&recs),
            Some(bytemuck::cast_slice(&normals)),
            |r, n| {
                Ok((
                    r.iter().map(|r| r.pos[0]).collect::<Vec<_>>(),
                    n.unwrap().to_vec(),
                ))
            },
        )
        .unwrap();
        assert_eq!(xs, [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
        let nx: Vec<f32> = ns.iter().map(|n| n[0]).collect();
        assert_eq!(nx, [0.0, 1.0, 2.0, 10.0, 0.0, 12.0]);
        assert_eq!(ns[1][2], 1.0);
        assert_eq!(ns[4], [0.0; 3]);
        // A normal missing or extra is an internal error, not a shifted normal.
        let short = with_sorted_records(
            bytemuck::cast_slice(&recs),
            Some(bytemuck::cast_slice(&normals[..3])),
            |_, _| Ok(()),
        );
        assert!(short.is_err());
        let mut extra = normals.clone();
        extra.push(normals[0]);
        let long = with_sorted_records(
            bytemuck::cast_slice(&recs),
            Some(bytemuck::cast_slice(&extra)),
            |_, _| Ok(()),
        );
        assert!(long.is_err());
    }

    #[test]
    fn spill_records_pack_without_padding() {
        assert_eq!(std::mem::size_of::<SpillRecord>(), 36);
        assert_eq!(std::mem::size_of::<SpillNormal>(), 20);
        let k = 0x0123_4567_89ab_cdef;
        assert_eq!(crate::ingest::bins::seq_of(seq_words(k)), k);
    }
}
