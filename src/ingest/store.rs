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
use tiling::chunk::{chunk_header, ChunkDigests, ChunkWriter};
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
            let release = |part: &[u8]| {
                release_pages(&map, part);
                if let Some(n) = &normals {
                    release_pages(n, part);
                }
            };
            let records = ordered(&map, normals.as_deref(), &release)?;
            write_tile(plan, tiles_dir, t, &records, &release)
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

/// Drops the mapping's pages wholly inside `part` (if `part` lies in it) from this process:
/// they stay in the page cache and fault back in if read again. So finalising a tile holds a
/// run of its spill in memory at a time, not the whole spill.
fn release_pages(map: &memmap2::Mmap, part: &[u8]) {
    let (base, at) = (map.as_ptr() as usize, part.as_ptr() as usize);
    if at < base || at + part.len() > base + map.len() {
        return;
    }
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) }.max(4096) as usize;
    let (start, end) = (
        (at - base).next_multiple_of(page),
        (at - base + part.len()) / page * page,
    );
    if end > start {
        // SAFETY: the mapping is read-only and shared, of a file only ever appended to, so
        // dropped pages read back the same bytes. A failure only means the pages stay.
        let _ = unsafe {
            map.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, start, end - start)
        };
    }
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

/// Spilled items in key order, mapped by `f`. A spill is a concatenation of runs in key order,
/// one per flush of a worker, and each flush holds points of one work unit, a range of one
/// source's points: so the runs cover disjoint key ranges, and putting them in order of first
/// key orders every item, with no per-item sort ([`disjoint_runs`] finds them). Input too
/// interleaved for that is sorted key by key. Keys are unique, so either way there is one order.
/// `release` is called with parts of `items` that are no longer read.
fn in_key_order<T: Sync, U: Copy + Send + Sync + bytemuck::Zeroable>(
    items: &[T],
    key: impl Fn(&T) -> u64 + Sync,
    f: impl Fn(&T) -> U + Sync,
    release: impl Fn(&[T]) + Sync,
) -> Vec<U> {
    match disjoint_runs(items, &key, &release) {
        Some(runs) => {
            let mut out = vec![U::zeroed(); items.len()];
            let mut rest = &mut out[..];
            let mut parts = Vec::with_capacity(runs.len());
            for r in runs {
                let (part, tail) = rest.split_at_mut(r.len());
                parts.push((r, part));
                rest = tail;
            }
            let copy = |(r, part): (std::ops::Range<usize>, &mut [U])| {
                for (o, i) in part.iter_mut().zip(&items[r.clone()]) {
                    *o = f(i);
                }
                release(&items[r]);
            };
            if items.len() > 1 << 16 {
                parts.into_par_iter().for_each(copy);
            } else {
                parts.into_iter().for_each(copy);
            }
            out
        }
        None => {
            tracing::debug!("{} spilled items in no few runs: sorting them", items.len());
            let mut order: Vec<(u64, u32)> = items
                .iter()
                .enumerate()
                .map(|(i, k)| (key(k), i as u32))
                .collect();
            order.par_sort_unstable_by_key(|o| o.0);
            order.iter().map(|o| f(&items[o.1 as usize])).collect()
        }
    }
}

/// Ranges of `items` whose keys ascend, ordered by first key and covering disjoint key
/// ranges, if there are few of them. Starts from the maximal ascending runs; where one overlaps
/// the next (two flushes appended one after the other can form one ascending run with a gap
/// that a later flush fills), it is cut at the next one's first key, until none overlaps.
fn disjoint_runs<T>(
    items: &[T],
    key: impl Fn(&T) -> u64,
    release: impl Fn(&[T]),
) -> Option<Vec<std::ops::Range<usize>>> {
    type Run = std::ops::Range<usize>;
    const BLOCK: usize = 1 << 16;
    let mut runs: Vec<Run> = Vec::new();
    let mut start = 0;
    for i in 1..items.len() {
        if key(&items[i]) <= key(&items[i - 1]) {
            runs.push(start..i);
            start = i;
        }
        if i % BLOCK == 0 {
            release(&items[i - BLOCK..i]);
        }
    }
    if !items.is_empty() {
        runs.push(start..items.len());
    }
    // Beyond this many pieces, sorting every key is as cheap (and input this disordered is
    // not what binning writes).
    let most = (items.len() / 64).max(64);
    loop {
        runs.sort_unstable_by_key(|r| key(&items[r.start]));
        let mut cut: Vec<Run> = Vec::with_capacity(runs.len());
        for (i, r) in runs.iter().enumerate() {
            let next = runs.get(i + 1).map(|n| key(&items[n.start]));
            match next {
                Some(f) if key(&items[r.end - 1]) > f => {
                    let at = r.start + items[r.clone()].partition_point(|x| key(x) < f);
                    cut.extend(
                        [r.start..at, at..r.end]
                            .into_iter()
                            .filter(|p| !p.is_empty()),
                    );
                }
                _ => cut.push(r.clone()),
            }
        }
        if cut.len() == runs.len() {
            return Some(runs);
        }
        if cut.len() > most {
            return None;
        }
        runs = cut;
    }
}

/// Records handed on per block (112 KiB: the copy stays in cache).
const BLOCK: usize = 4096;

/// A tile's records in key order.
enum Ordered<'a> {
    /// The spill's runs, in order: read in place, block by block, never copied whole.
    Runs(&'a [SpillRecord], Vec<std::ops::Range<usize>>),
    /// Sorted copies (a tile with normals, or runs too interleaved), and the normals in the
    /// same order.
    Sorted(Vec<PointRecord>, Option<Vec<[f32; 3]>>),
}

impl Ordered<'_> {
    fn len(&self) -> usize {
        match self {
            Ordered::Runs(recs, _) => recs.len(),
            Ordered::Sorted(recs, _) => recs.len(),
        }
    }

    fn normals(&self) -> Option<&[[f32; 3]]> {
        match self {
            Ordered::Runs(..) => None,
            Ordered::Sorted(_, normals) => normals.as_deref(),
        }
    }

    /// Calls `f` with the records in key order, a block at a time; `release` gets each run of
    /// the spill once it has been read.
    fn blocks(
        &self,
        release: &(dyn Fn(&[u8]) + Sync),
        mut f: impl FnMut(&[PointRecord]) -> Result<()>,
    ) -> Result<()> {
        match self {
            Ordered::Runs(recs, runs) => {
                let mut block = Vec::with_capacity(BLOCK);
                for r in runs {
                    for part in recs[r.clone()].chunks(BLOCK) {
                        block.clear();
                        block.extend(part.iter().map(|s| s.rec));
                        f(&block)?;
                    }
                    release(bytemuck::cast_slice(&recs[r.clone()]));
                }
                Ok(())
            }
            Ordered::Sorted(recs, _) => recs.chunks(BLOCK).try_for_each(f),
        }
    }
}

/// A spill's records in sequence order, and the normals spill (if any) with them. Without
/// normals (LAS/LAZ) the spill's runs are read in place, so finalising a tile needs no memory
/// in proportion to its points: `release` drops each part of the mapping once read.
fn ordered<'a>(
    map: &'a [u8],
    normals_map: Option<&[u8]>,
    release: &(dyn Fn(&[u8]) + Sync),
) -> Result<Ordered<'a>> {
    let recs: &[SpillRecord] = bytemuck::try_cast_slice(map)
        .map_err(|e| Error::Internal(format!("spill mapping: {e}")))?;
    if recs.len() > u32::MAX as usize {
        return Err(Error::Input(format!(
            "a tile holds {} points, more than 4.29 billion; use smaller tiles",
            recs.len()
        )));
    }
    let key = |r: &SpillRecord| seq_of(r.seq);
    let release_recs = |part: &[SpillRecord]| release(bytemuck::cast_slice(part));
    if normals_map.is_none() {
        if let Some(runs) = disjoint_runs(recs, key, release_recs) {
            return Ok(Ordered::Runs(recs, runs));
        }
    }
    let records = in_key_order(recs, key, |r| r.rec, release_recs);
    let normals = match normals_map {
        Some(m) => {
            let spilled: &[SpillNormal] = bytemuck::try_cast_slice(m)
                .map_err(|e| Error::Internal(format!("normals spill mapping: {e}")))?;
            Some(normals_in_order(&records, spilled, release)?)
        }
        None => None,
    };
    Ok(Ordered::Sorted(records, normals))
}

/// The normal of every record in order (zero for those without one), from the spilled
/// normals, which are those of the records flagged [`FLAG_HAS_NORMAL`], in any order.
fn normals_in_order(
    records: &[PointRecord],
    spilled: &[SpillNormal],
    release: &(dyn Fn(&[u8]) + Sync),
) -> Result<Vec<[f32; 3]>> {
    let sorted = in_key_order(
        spilled,
        |n| seq_of(n.seq),
        |n| n.normal,
        |part| release(bytemuck::cast_slice(part)),
    );
    let mut next = sorted.into_iter();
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

/// Writes one tile's chunk (returned pending), or finds it already written, in one pass over
/// the records.
fn write_tile(
    plan: &Plan,
    tiles_dir: &Path,
    t: u32,
    records: &Ordered,
    release: &(dyn Fn(&[u8]) + Sync),
) -> Result<Finalised> {
    let key = plan.tiles.keys()[t as usize];
    let o = plan.grid.tile_origin(key);
    let origin = [o[0], o[1], 0.0];
    let normals = records.normals();
    let count = records.len() as u64;
    let header = chunk_header(key, origin, count, normals.is_some());
    // One pass over the spill: the records are written under a provisional name while the
    // digests and bounds are taken, and the file is named by its digest at the end.
    let provisional = tiles_dir.join(format!("{key}.pts"));
    let io = |e| Error::io("write", &provisional, e);
    let mut w = ChunkWriter::create(&provisional, &header).map_err(io)?;
    let mut digests = ChunkDigests::new(&header);
    let mut local = LocalBounds::default();
    records.blocks(release, |block| {
        local.extend(block);
        digests.records(block);
        w.records(block).map_err(io)
    })?;
    if let Some(n) = normals {
        digests.normals(n);
        w.normals(n).map_err(io)?;
    }
    let bounds = local.world([o[0], o[1]]);
    let (digest, points) = digests.finish();
    let file = format!("{key}-{}.pts", &digest[..16]);
    let path = tiles_dir.join(&file);
    let expected_len =
        64 + count * (std::mem::size_of::<PointRecord>() + normals.map_or(0, |_| 12)) as u64;
    // Files under their final name are complete (renamed only after fsync), and the name
    // carries the content digest: an equal file is kept, and this copy dropped unwritten
    // (its temporary file is removed before writeback).
    let exists = fs::metadata(&path).is_ok_and(|m| m.len() == expected_len)
        || tiling::chunk::compressed_path(&path).is_file();
    let pending = if exists {
        None
    } else {
        Some(
            w.into_pending_at(&path)
                .map_err(|e| Error::io("write", &path, e))?,
        )
    };
    Ok((
        TileEntry {
            key,
            file,
            count,
            core: plan.grid.core_bounds(key),
            bounds,
            digest,
            points,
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

/// The box of tile-local positions (f32), taken per block without converting each point:
/// `origin + x` rounds monotonically in `x`, so the world box is the local box moved.
struct LocalBounds {
    lo: [f32; 3],
    hi: [f32; 3],
}

impl Default for LocalBounds {
    fn default() -> Self {
        LocalBounds {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
        }
    }
}

impl LocalBounds {
    fn extend(&mut self, block: &[PointRecord]) {
        for r in block {
            for k in 0..3 {
                self.lo[k] = self.lo[k].min(r.pos[k]);
                self.hi[k] = self.hi[k].max(r.pos[k]);
            }
        }
    }

    /// The box in world coordinates (z is not tile-local), empty if no point was added.
    fn world(&self, origin: [f64; 2]) -> Bounds3 {
        if self.lo[0] > self.hi[0] {
            return Bounds3::empty();
        }
        let world = |v: [f32; 3]| {
            [
                origin[0] + f64::from(v[0]),
                origin[1] + f64::from(v[1]),
                f64::from(v[2]),
            ]
        };
        Bounds3 {
            min: world(self.lo),
            max: world(self.hi),
        }
    }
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
        let read = |recs: &[SpillRecord], normals: Option<&[SpillNormal]>| {
            let o = ordered(
                bytemuck::cast_slice(recs),
                normals.map(bytemuck::cast_slice),
                &|_| {},
            )?;
            let mut xs = Vec::new();
            o.blocks(&|_| {}, |b| {
                xs.extend(b.iter().map(|r| r.pos[0]));
                Ok(())
            })?;
            Ok::<_, Error>((xs, o.normals().map(|n| n.to_vec())))
        };
        let (xs, ns) = read(&recs, Some(&normals)).unwrap();
        let ns = ns.unwrap();
        assert_eq!(xs, [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
        let nx: Vec<f32> = ns.iter().map(|n| n[0]).collect();
        assert_eq!(nx, [0.0, 1.0, 2.0, 10.0, 0.0, 12.0]);
        assert_eq!(ns[1][2], 1.0);
        assert_eq!(ns[4], [0.0; 3]);
        // Without normals, the runs are read in place, in the same order.
        let (xs, ns) = read(&recs, None).unwrap();
        assert_eq!(xs, [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
        assert!(ns.is_none());
        // A normal missing or extra is an internal error, not a shifted normal.
        assert!(read(&recs, Some(&normals[..3])).is_err());
        let mut extra = normals.clone();
        extra.push(normals[0]);
        let long = read(&recs, Some(&extra));
        assert!(long.is_err());
    }

    /// Runs covering disjoint key ranges, spilled in any order (and appended so that two
    /// form one ascending run around a third), come out in key order by moving whole runs;
    /// keys too interleaved for that are sorted one by one; all give a full sort's order.
    #[test]
    fn items_come_out_in_key_order_whether_runs_are_disjoint_or_not() {
        let sorted = |keys: &[u64]| {
            let mut k = keys.to_vec();
            k.sort_unstable();
            k
        };
        let disjoint: Vec<u64> = [20..25, 0..7, 10..12, 7..9].into_iter().flatten().collect();
        assert!(disjoint_runs(&disjoint, |&k| k, |_| {}).is_some());
        assert_eq!(
            in_key_order(&disjoint, |&k| k, |&k| k, |_| {}),
            sorted(&disjoint)
        );
        // Runs that interleave are cut where the next begins.
        let overlapping: Vec<u64> = [0u64, 4, 8, 1, 5, 9, 2].to_vec();
        assert!(disjoint_runs(&overlapping, |&k| k, |_| {}).is_some());
        assert_eq!(
            in_key_order(&overlapping, |&k| k, |&k| k, |_| {}),
            sorted(&overlapping)
        );
        // Too many pieces: every key is sorted.
        let interleaved: Vec<u64> = (0..5000u64)
            .map(|i| 2 * i)
            .chain((0..5000).map(|i| 2 * i + 1))
            .collect();
        assert!(disjoint_runs(&interleaved, |&k| k, |_| {}).is_none());
        assert_eq!(
            in_key_order(&interleaved, |&k| k, |&k| k, |_| {}),
            sorted(&interleaved)
        );
        // Large enough for the parallel copy.
        let big: Vec<u64> = (1u64 << 17..1 << 18).chain(0..1 << 17).collect();
        assert_eq!(in_key_order(&big, |&k| k, |&k| k, |_| {}), sorted(&big));
        assert!(in_key_order(&[] as &[u64], |&k| k, |&k| k, |_| {}).is_empty());
    }

    #[test]
    fn spill_records_pack_without_padding() {
        assert_eq!(std::mem::size_of::<SpillRecord>(), 36);
        assert_eq!(std::mem::size_of::<SpillNormal>(), 20);
        let k = 0x0123_4567_89ab_cdef;
        assert_eq!(crate::ingest::bins::seq_of(seq_words(k)), k);
    }
}
