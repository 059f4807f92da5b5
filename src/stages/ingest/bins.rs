//! Per-tile buffers that spill to disk: each worker collects its points per tile and, when its
//! buffers reach their share of the memory budget, appends them to one spill file per tile.
//! Each append is a run headed by the order key (source index, point index) of its first point,
//! so the store can restore one defined order whatever the threads, batches or spill timing were.

use crate::error::{Error, Io, Result};
use bytemuck::{Pod, Zeroable};
use std::fs::{self, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use tiling::chunk::FLAG_HAS_NORMAL;
use tiling::PointRecord;

/// The head of a run in a tile's spill file: the points one flush of one worker gave the tile,
/// all from one work unit (a range of one source's points) and in its order. `count` records
/// (position already tile-local) follow, then `normals` normals: those of the records flagged
/// [`FLAG_HAS_NORMAL`], in order (most sources, LAS/LAZ among them, have none).
///
/// Work units cover disjoint ranges of order keys and a worker appends a unit's runs in order,
/// so the runs of a tile sorted by first key are its points in key order.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct RunHeader {
    /// Order key of the run's first point ([`seq`]), low word first (two words, not a `u64`,
    /// so the header packs to 16 bytes and the records after it stay 4-byte aligned).
    pub first: [u32; 2],
    /// Records in the run.
    pub count: u32,
    /// Normals after them.
    pub normals: u32,
}

impl RunHeader {
    /// The order key of the run's first point.
    pub fn first_seq(&self) -> u64 {
        u64::from(self.first[0]) | (u64::from(self.first[1]) << 32)
    }
}

/// One run of a mapped spill file.
#[derive(Debug, Clone, Copy)]
pub struct Run<'a> {
    /// Order key of its first point.
    pub first: u64,
    /// Its records, in key order.
    pub records: &'a [PointRecord],
    /// The normals of its records flagged [`FLAG_HAS_NORMAL`], in the same order.
    pub normals: &'a [[f32; 3]],
    /// Its bytes in the file, header included.
    pub bytes: &'a [u8],
}

/// The runs of a spill file (mapped, so 4-byte aligned), in file order. A file that does not
/// split into whole runs is an internal error (the spill is citytile's own).
pub fn runs(spill: &[u8]) -> std::result::Result<Vec<Run<'_>>, String> {
    const HEAD: usize = std::mem::size_of::<RunHeader>();
    const REC: usize = std::mem::size_of::<PointRecord>();
    let mut out = Vec::new();
    let mut at = 0;
    while at < spill.len() {
        let head: RunHeader = spill
            .get(at..at + HEAD)
            .map(bytemuck::pod_read_unaligned)
            .ok_or_else(|| format!("a run header cut at byte {at}"))?;
        let recs = at + HEAD;
        let normals = recs + head.count as usize * REC;
        let end = normals + head.normals as usize * 12;
        let (Some(r), Some(n)) = (spill.get(recs..normals), spill.get(normals..end)) else {
            return Err(format!("the run at byte {at} runs past the end"));
        };
        let cast = |e| format!("the run at byte {at}: {e}");
        out.push(Run {
            first: head.first_seq(),
            records: bytemuck::try_cast_slice(r).map_err(cast)?,
            normals: bytemuck::try_cast_slice(n).map_err(cast)?,
            bytes: &spill[at..end],
        });
        at = end;
    }
    Ok(out)
}

/// Bits of the sequence number holding the point index (up to 1.1·10¹² points per file).
pub const SEQ_INDEX_BITS: u32 = 40;

/// The order key of point `index` of source `source`.
#[inline]
pub fn seq(source: u16, index: u64) -> u64 {
    (u64::from(source) << SEQ_INDEX_BITS) | (index & ((1 << SEQ_INDEX_BITS) - 1))
}

const STRIPES: usize = 64;

/// Bytes of the write buffer of one append (below glibc's mmap threshold, so it is recycled
/// from the heap rather than mapped and faulted in afresh every time).
const APPEND_BUFFER: usize = 64 << 10;

/// Normals a flushed tile buffer keeps allocated.
const KEEP_NORMALS: usize = 4096;

/// The folder of spill files, one per tile (`<tile index>.spill`), with locks so that two
/// workers never interleave their appends to the same file.
pub struct SpillDir {
    dir: PathBuf,
    locks: Vec<Mutex<()>>,
}

impl SpillDir {
    /// Creates (emptied) `dir`.
    pub fn create(dir: &Path) -> Result<SpillDir> {
        if dir.exists() {
            fs::remove_dir_all(dir).map_err(|e| Error::io(Io::Clear, dir, e))?;
        }
        fs::create_dir_all(dir).map_err(|e| Error::io(Io::Create, dir, e))?;
        Ok(SpillDir {
            dir: dir.to_path_buf(),
            locks: (0..STRIPES).map(|_| Mutex::new(())).collect(),
        })
    }

    /// The spill file of a tile.
    pub fn path(&self, tile: u32) -> PathBuf {
        self.dir.join(format!("{tile}.spill"))
    }

    fn lock(&self, tile: u32) -> std::sync::MutexGuard<'_, ()> {
        self.locks[tile as usize % STRIPES]
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// Appends a run to a tile's spill file: records from one work unit in key order, the
    /// first with order key `first`, and the normals of those flagged with one; then calls
    /// `after` still holding the tile's lock (the store uses it to notice appends to tiles it
    /// already finalised).
    pub fn append<'r>(
        &self,
        tile: u32,
        first: u64,
        recs: impl ExactSizeIterator<Item = &'r PointRecord>,
        normals: &[[f32; 3]],
        after: impl FnOnce(),
    ) -> Result<()> {
        let head = RunHeader {
            first: [first as u32, (first >> 32) as u32],
            count: recs.len() as u32,
            normals: normals.len() as u32,
        };
        let _g = self.lock(tile);
        let path = self.path(tile);
        let io = |e| Error::io(Io::Write, &path, e);
        let mut w = BufWriter::with_capacity(APPEND_BUFFER, open_append(&path)?);
        w.write_all(bytemuck::bytes_of(&head)).map_err(io)?;
        for r in recs {
            w.write_all(bytemuck::bytes_of(r)).map_err(io)?;
        }
        w.write_all(bytemuck::cast_slice(normals)).map_err(io)?;
        w.flush().map_err(io)?;
        after();
        Ok(())
    }

    /// Runs `f` holding a tile's lock, so no append to it is under way.
    pub fn with_tile<T>(&self, tile: u32, f: impl FnOnce() -> T) -> T {
        let _g = self.lock(tile);
        f()
    }

    /// Removes the folder.
    pub fn remove(self) -> Result<()> {
        fs::remove_dir_all(&self.dir).map_err(|e| Error::io(Io::Remove, &self.dir, e))
    }
}

fn open_append(path: &Path) -> Result<fs::File> {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io(Io::Write, path, e))
}

/// Called for every tile a worker spills to, under the tile's lock, after the append.
pub trait OnSpill: Sync {
    /// `tile` just received points.
    fn spilled(&self, tile: u32);
}

/// One worker's buffer of binned points, kept from one work unit to the next: points in
/// arrival order with their tiles, grouped by tile only when spilled (a stable counting sort),
/// so its memory is allocated once and never grows past the budget.
pub struct Bins<'a> {
    spill: &'a SpillDir,
    on_spill: &'a dyn OnSpill,
    recs: Vec<PointRecord>,
    tiles: Vec<u32>,
    /// Normals of the points that have one, per tile (most sources have none).
    normals: Vec<Vec<[f32; 3]>>,
    /// Points held per tile, then (while spilling) each tile's next slot in `order`.
    counts: Vec<u32>,
    /// Order key of the first point held per tile (set where `counts` is not zero).
    first: Vec<u64>,
    touched: Vec<u32>,
    order: Vec<u32>,
    limit: usize,
}

impl<'a> Bins<'a> {
    /// Buffers for `tiles` tiles holding at most `limit_bytes` before spilling.
    pub fn new(
        spill: &'a SpillDir,
        on_spill: &'a dyn OnSpill,
        tiles: usize,
        limit_bytes: usize,
    ) -> Bins<'a> {
        let limit = (limit_bytes / std::mem::size_of::<PointRecord>()).max(1024);
        Bins {
            spill,
            on_spill,
            recs: Vec::with_capacity(limit),
            tiles: Vec::with_capacity(limit),
            normals: (0..tiles).map(|_| Vec::new()).collect(),
            counts: vec![0; tiles],
            first: vec![0; tiles],
            touched: Vec::new(),
            order: Vec::new(),
            limit,
        }
    }

    /// Adds point `seq` to a tile, with its normal if its record says it has one; spills
    /// everything when the budget is reached.
    #[inline]
    pub fn push(&mut self, tile: u32, seq: u64, rec: PointRecord, normal: [f32; 3]) -> Result<()> {
        let c = &mut self.counts[tile as usize];
        if *c == 0 {
            self.touched.push(tile);
            self.first[tile as usize] = seq;
        }
        *c += 1;
        self.recs.push(rec);
        self.tiles.push(tile);
        if rec.flags & FLAG_HAS_NORMAL != 0 {
            self.normals[tile as usize].push(normal);
        }
        if self.recs.len() >= self.limit {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes every tile's points to its spill file as one run, in arrival order within the
    /// tile. The points held are all from one work unit: call it at the end of each.
    pub fn flush(&mut self) -> Result<()> {
        self.touched.sort_unstable();
        if let [t] = self.touched[..] {
            // One tile (the usual case for sources tiled like the grid): no grouping needed.
            let n = &mut self.normals[t as usize];
            let first = self.first[t as usize];
            self.spill
                .append(t, first, self.recs.iter(), n, || self.on_spill.spilled(t))?;
            n.clear();
            n.shrink_to(KEEP_NORMALS);
        } else {
            self.group_by_tile();
            let mut start = 0;
            for &t in &self.touched {
                let end = self.counts[t as usize] as usize;
                let recs = self.order[start..end]
                    .iter()
                    .map(|&i| &self.recs[i as usize]);
                let (first, n) = (self.first[t as usize], &mut self.normals[t as usize]);
                self.spill
                    .append(t, first, recs, n, || self.on_spill.spilled(t))?;
                n.clear();
                n.shrink_to(KEEP_NORMALS);
                start = end;
            }
        }
        for &t in &self.touched {
            self.counts[t as usize] = 0;
        }
        self.touched.clear();
        self.recs.clear();
        self.tiles.clear();
        Ok(())
    }

    /// Fills `order` with the indices of the held points grouped by tile (tiles ascending,
    /// arrival order within each) and leaves in `counts[t]` the end of tile `t`'s group.
    fn group_by_tile(&mut self) {
        let mut next = 0u32;
        for &t in &self.touched {
            let c = &mut self.counts[t as usize];
            (*c, next) = (next, next + *c);
        }
        self.order.resize(self.recs.len(), 0);
        for (i, &t) in self.tiles.iter().enumerate() {
            let slot = &mut self.counts[t as usize];
            self.order[*slot as usize] = i as u32;
            *slot += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct NoOp;
    impl OnSpill for NoOp {
        fn spilled(&self, _: u32) {}
    }

    /// A tile's spill as (first key, the runs' positions' x, normals' z) per run.
    fn spilled(dir: &SpillDir, tile: u32) -> Vec<(u64, Vec<f32>, Vec<f32>)> {
        let bytes = fs::read(dir.path(tile)).unwrap_or_default();
        // Mapped spills are page-aligned; a copy in u32s is 4-byte aligned as they are.
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
        let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
        runs(aligned)
            .unwrap()
            .iter()
            .map(|r| {
                let xs = r.records.iter().map(|p| p.pos[0]).collect();
                (r.first, xs, r.normals.iter().map(|n| n[2]).collect())
            })
            .collect()
    }

    /// Points of three tiles, interleaved, spilled over several flushes (the limit is reached
    /// mid-way): each tile's file holds exactly its points, in arrival order, as runs headed by
    /// their first point's key, with the normals of those that have one.
    #[test]
    fn flushes_group_points_by_tile_in_arrival_order() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = SpillDir::create(&tmp.path().join("spill")).unwrap();
        let mut bins = Bins::new(&dir, &NoOp, 4, 0); // the 1024-record minimum
        let tile_of = |i: u64| [2u32, 0, 2, 3, 0][(i % 5) as usize];
        let has_normal = |i: u64| tile_of(i) == 3 && i.is_multiple_of(2);
        let n = 2500u64;
        for i in 0..n {
            let rec = PointRecord {
                pos: [i as f32, 0.0, 0.0],
                flags: if has_normal(i) { FLAG_HAS_NORMAL } else { 0 },
                ..Default::default()
            };
            bins.push(tile_of(i), seq(1, i), rec, [0.0, 0.0, i as f32])
                .unwrap();
        }
        bins.flush().unwrap();
        for t in 0..4u32 {
            let runs = spilled(&dir, t);
            let want: Vec<f32> = (0..n)
                .filter(|&i| tile_of(i) == t)
                .map(|i| i as f32)
                .collect();
            let got: Vec<f32> = runs.iter().flat_map(|r| r.1.clone()).collect();
            assert_eq!(got, want, "tile {t}");
            if t == 1 {
                assert!(runs.is_empty());
                continue;
            }
            // Three flushes (1024 + 1024 + 452 points), so three runs per tile.
            assert_eq!(runs.len(), 3, "tile {t}");
            for (first, xs, normals) in &runs {
                assert_eq!(*first, seq(1, xs[0] as u64), "tile {t}");
                let want: Vec<f32> = xs
                    .iter()
                    .copied()
                    .filter(|&x| has_normal(x as u64))
                    .collect();
                assert_eq!(*normals, want, "tile {t}");
            }
        }
        assert!(spilled(&dir, 3).iter().all(|r| !r.2.is_empty()));
    }

    /// A spill cut inside a run is refused, not read short.
    #[test]
    fn a_spill_cut_inside_a_run_is_an_error() {
        let head = RunHeader {
            first: [5, 0],
            count: 2,
            normals: 0,
        };
        let mut words = vec![0u32; (16 + 2 * 28) / 4];
        let bytes = bytemuck::cast_slice_mut::<u32, u8>(&mut words);
        bytes[..16].copy_from_slice(bytemuck::bytes_of(&head));
        assert_eq!(runs(bytes).unwrap().len(), 1);
        assert_eq!(runs(bytes).unwrap()[0].first, 5);
        assert!(runs(&bytes[..16 + 28]).is_err());
        assert!(runs(&bytes[..10]).is_err());
    }
}
