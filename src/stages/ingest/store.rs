//! From spill files to the chunk store: put each tile's points in their defined order, write
//! the chunk file (named by its content digest, so an unchanged tile is not rewritten and an
//! interrupted ingest never touches a file the current manifest uses), then the manifest.

use super::bins::{runs, Run, SpillDir};
use crate::error::{Error, Io, Result};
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

/// Writes a tile's spill, its runs in order, into its chunk file, within the memory budget. The spill file stays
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
    // The mapping, read run by run (its pages released as they are read), and the normals'
    // copy for a tile that has them.
    let need = meta.len();
    budget.acquire(need);
    let r = spill
        .with_tile(t, || {
            mark();
            map_spill(&path)
        })
        .and_then(|map| {
            let release = |part: &[u8]| release_pages(&map, part);
            let records = ordered(&map, &path)?;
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
            p.finish().map_err(|e| Error::io(Io::Write, &path, e))
        })
        .collect::<Result<Vec<()>>>()?;
    sync_dir(tiles_dir).map_err(|e| Error::io(Io::Sync, tiles_dir, e))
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

/// A tile's spill file, mapped read-only. Appends after mapping are not seen (and are caught
/// by the dirty flag), so the mapping is a consistent snapshot.
fn map_spill(path: &Path) -> Result<memmap2::Mmap> {
    let f = fs::File::open(path).map_err(|e| Error::io(Io::Read, path, e))?;
    // SAFETY: spill files are only ever appended to; the mapped prefix never changes.
    unsafe { memmap2::Mmap::map(&f) }.map_err(|e| Error::io(Io::Map, path, e))
}

/// Records handed on per block (112 KiB: each block stays in cache while it is bounded,
/// digested and written).
const BLOCK: usize = 4096;

/// A tile's records in key order: its spill's runs, sorted, read in place.
struct Ordered<'a> {
    runs: Vec<Run<'a>>,
    count: usize,
    /// The normal of every record (zero for those without one), if any record has one.
    normals: Option<Vec<[f32; 3]>>,
}

impl Ordered<'_> {
    fn len(&self) -> usize {
        self.count
    }

    fn normals(&self) -> Option<&[[f32; 3]]> {
        self.normals.as_deref()
    }

    /// Calls `f` with the records in key order, a block at a time; `release` gets each run of
    /// the spill once it has been read.
    fn blocks(
        &self,
        release: &(dyn Fn(&[u8]) + Sync),
        mut f: impl FnMut(&[PointRecord]) -> Result<()>,
    ) -> Result<()> {
        for r in &self.runs {
            r.records.chunks(BLOCK).try_for_each(&mut f)?;
            release(r.bytes);
        }
        Ok(())
    }
}

/// The runs of a tile's spill (see [`RunHeader`]) in key order, and the normals in the same
/// order if any run has some. The records stay in the mapping: finalising a tile needs no
/// memory in proportion to its points (but for normals).
fn ordered<'a>(map: &'a [u8], path: &Path) -> Result<Ordered<'a>> {
    let internal = |m: String| Error::Internal(format!("{}: {m}", path.display()));
    let mut runs = runs(map).map_err(internal)?;
    runs.sort_unstable_by_key(|r| r.first);
    if runs.windows(2).any(|w| w[0].first == w[1].first) {
        return Err(internal("two runs start at the same point".into()));
    }
    let count: usize = runs.iter().map(|r| r.records.len()).sum();
    if count > u32::MAX as usize {
        return Err(Error::Input(format!(
            "a tile holds {count} points, more than 4.29 billion; use smaller tiles"
        )));
    }
    let normals = if runs.iter().any(|r| !r.normals.is_empty()) {
        let mut out = Vec::with_capacity(count);
        for r in &runs {
            let mut next = r.normals.iter();
            for rec in r.records {
                let n = if rec.flags & FLAG_HAS_NORMAL != 0 {
                    *next.next().ok_or_else(|| {
                        internal("a run holds fewer normals than flagged points".into())
                    })?
                } else {
                    [0.0; 3]
                };
                out.push(n);
            }
            if next.next().is_some() {
                return Err(internal(
                    "a run holds more normals than flagged points".into(),
                ));
            }
        }
        Some(out)
    } else {
        None
    };
    Ok(Ordered {
        runs,
        count,
        normals,
    })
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
    let io = |e| Error::io(Io::Write, &provisional, e);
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
                .map_err(|e| Error::io(Io::Write, &path, e))?,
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

/// Removes chunk files the manifest does not name, and stray temporary files.
pub fn collect_garbage(tiles_dir: &Path, keep: &[TileEntry]) -> Result<usize> {
    // A chunk may be cold: `name.pts.zst` in place of `name.pts`.
    let keep: std::collections::HashSet<String> = keep
        .iter()
        .flat_map(|t| [t.file.clone(), format!("{}.zst", t.file)])
        .collect();
    let mut removed = 0;
    let entries = fs::read_dir(tiles_dir).map_err(|e| Error::io(Io::List, tiles_dir, e))?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !keep.contains(&name) {
            fs::remove_file(e.path()).map_err(|err| Error::io(Io::Remove, &e.path(), err))?;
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
    use crate::stages::ingest::bins::{seq, RunHeader};

    fn rec(x: f32, normal: bool) -> PointRecord {
        PointRecord {
            pos: [x, 0.0, 0.0],
            flags: if normal { FLAG_HAS_NORMAL } else { 0 },
            ..Default::default()
        }
    }

    /// Reads the spill of tile 0 as the store does: (positions' x, normals' x if any).
    fn read(dir: &SpillDir) -> Result<(Vec<f32>, Option<Vec<f32>>)> {
        let map = map_spill(&dir.path(0))?;
        let o = ordered(&map, &dir.path(0))?;
        let mut xs = Vec::new();
        o.blocks(&|part| release_pages(&map, part), |b| {
            xs.extend(b.iter().map(|r| r.pos[0]));
            Ok(())
        })?;
        assert_eq!(o.len(), xs.len());
        Ok((xs, o.normals().map(|n| n.iter().map(|v| v[0]).collect())))
    }

    /// Runs appended out of order (as two workers' flushes leave them), points with and
    /// without normals mixed: records come out in key order, each with its own normal, zero
    /// for the others; without normals the same order.
    #[test]
    fn records_and_their_normals_come_out_in_key_order() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = SpillDir::create(tmp.path()).unwrap();
        // (key, has normal) per run, in spill order: keys 10..13, then 0..3.
        let append = |keys: &[(u64, bool)], with_normals: bool| {
            let recs: Vec<PointRecord> = keys.iter().map(|&(k, n)| rec(k as f32, n)).collect();
            let normals: Vec<[f32; 3]> = keys
                .iter()
                .filter(|k| with_normals && k.1)
                .map(|&(k, _)| [k as f32, 0.0, 1.0])
                .collect();
            dir.append(0, seq(1, keys[0].0), recs.iter(), &normals, || {})
                .unwrap();
        };
        append(&[(10, true), (11, false), (12, true)], true);
        append(&[(0, false), (1, true), (2, true)], true);
        let (xs, ns) = read(&dir).unwrap();
        assert_eq!(xs, [0.0, 1.0, 2.0, 10.0, 11.0, 12.0]);
        assert_eq!(ns.unwrap(), [0.0, 1.0, 2.0, 10.0, 0.0, 12.0]);

        let dir = SpillDir::create(&tmp.path().join("plain")).unwrap();
        let append = |keys: std::ops::Range<u64>| {
            let recs: Vec<PointRecord> = keys.clone().map(|k| rec(k as f32, false)).collect();
            dir.append(0, seq(1, keys.start), recs.iter(), &[], || {})
                .unwrap();
        };
        for r in [20..25, 0..7, 10..12, 7..9] {
            append(r);
        }
        let (xs, ns) = read(&dir).unwrap();
        let want: Vec<f32> = [0..12, 20..25]
            .into_iter()
            .flatten()
            .filter(|&k| k != 9)
            .map(|k| k as f32)
            .collect();
        assert_eq!(xs, want);
        assert!(ns.is_none());
    }

    /// A run whose normals do not match its flagged points, or two runs starting at the same
    /// point, are internal errors, not shifted normals or a guessed order.
    #[test]
    fn inconsistent_runs_are_errors() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = SpillDir::create(tmp.path()).unwrap();
        let recs = [rec(0.0, true), rec(1.0, true)];
        dir.append(0, seq(1, 0), recs.iter(), &[[1.0; 3]], || {})
            .unwrap();
        assert!(matches!(read(&dir), Err(Error::Internal(_))));
        let dir = SpillDir::create(&tmp.path().join("more")).unwrap();
        dir.append(0, seq(1, 0), recs[..1].iter(), &[[1.0; 3]; 2], || {})
            .unwrap();
        assert!(matches!(read(&dir), Err(Error::Internal(_))));
        let dir = SpillDir::create(&tmp.path().join("twice")).unwrap();
        for _ in 0..2 {
            dir.append(0, seq(1, 0), recs.iter(), &[[1.0; 3]; 2], || {})
                .unwrap();
        }
        assert!(matches!(read(&dir), Err(Error::Internal(_))));
    }

    #[test]
    fn run_headers_keep_records_aligned() {
        assert_eq!(std::mem::size_of::<RunHeader>(), 16);
        assert_eq!(std::mem::size_of::<PointRecord>(), 28);
        let h = RunHeader {
            first: [0x89ab_cdef, 0x0123_4567],
            count: 0,
            normals: 0,
        };
        assert_eq!(h.first_seq(), 0x0123_4567_89ab_cdef);
    }
}
