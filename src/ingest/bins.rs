//! Per-tile buffers that spill to disk: each worker collects its points per tile and, when its
//! buffers reach their share of the memory budget, appends them to one spill file per tile.
//! Every spilled point carries a sequence number (source index, point index) so the store can
//! restore one defined order whatever the threads, batches or spill timing were.

use crate::error::{Error, Result};
use bytemuck::{Pod, Zeroable};
use std::fs::{self, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use tiling::chunk::FLAG_HAS_NORMAL;
use tiling::PointRecord;

/// A point on its way to a chunk: its order key and its record (36 bytes; a normal, where the
/// point has one, goes to the tile's normals spill as a [`SpillNormal`]).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct SpillRecord {
    /// `source << 40 | point index` (low word first): the order of points within a tile.
    /// Two words, not a `u64`, so the record packs to 36 bytes with no padding.
    pub seq: [u32; 2],
    /// The record, position already tile-local.
    pub rec: PointRecord,
}

/// The normal of a spilled point that has one ([`tiling::chunk::FLAG_HAS_NORMAL`]), with the
/// point's order key. Most sources (LAS/LAZ) have none, and spill nothing here.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct SpillNormal {
    /// The point's order key, as in [`SpillRecord::seq`].
    pub seq: [u32; 2],
    /// The normal.
    pub normal: [f32; 3],
}

/// Splits an order key into the two words of [`SpillRecord::seq`].
#[inline]
pub fn seq_words(seq: u64) -> [u32; 2] {
    [seq as u32, (seq >> 32) as u32]
}

/// Joins the two words of [`SpillRecord::seq`].
#[inline]
pub fn seq_of(words: [u32; 2]) -> u64 {
    u64::from(words[0]) | (u64::from(words[1]) << 32)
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
            fs::remove_dir_all(dir).map_err(|e| Error::io("clear", dir, e))?;
        }
        fs::create_dir_all(dir).map_err(|e| Error::io("create", dir, e))?;
        Ok(SpillDir {
            dir: dir.to_path_buf(),
            locks: (0..STRIPES).map(|_| Mutex::new(())).collect(),
        })
    }

    /// The spill file of a tile.
    pub fn path(&self, tile: u32) -> PathBuf {
        self.dir.join(format!("{tile}.spill"))
    }

    /// The normals spill file of a tile (present only if a point of the tile has a normal).
    pub fn normals_path(&self, tile: u32) -> PathBuf {
        self.dir.join(format!("{tile}.normals"))
    }

    fn lock(&self, tile: u32) -> std::sync::MutexGuard<'_, ()> {
        self.locks[tile as usize % STRIPES]
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// Appends records (and the normals of those that have one) to a tile's spill files; then
    /// calls `after` still holding the tile's lock (the store uses it to notice appends to
    /// tiles it already finalised).
    pub fn append<'r>(
        &self,
        tile: u32,
        recs: impl Iterator<Item = &'r SpillRecord>,
        normals: &[SpillNormal],
        after: impl FnOnce(),
    ) -> Result<()> {
        let _g = self.lock(tile);
        let path = self.path(tile);
        let mut w = BufWriter::with_capacity(APPEND_BUFFER, open_append(&path)?);
        for r in recs {
            w.write_all(bytemuck::bytes_of(r))
                .map_err(|e| Error::io("write", &path, e))?;
        }
        w.flush().map_err(|e| Error::io("write", &path, e))?;
        if !normals.is_empty() {
            let npath = self.normals_path(tile);
            open_append(&npath)?
                .write_all(bytemuck::cast_slice(normals))
                .map_err(|e| Error::io("write", &npath, e))?;
        }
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
        fs::remove_dir_all(&self.dir).map_err(|e| Error::io("remove", &self.dir, e))
    }
}

fn open_append(path: &Path) -> Result<fs::File> {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io("write", path, e))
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
    recs: Vec<SpillRecord>,
    tiles: Vec<u32>,
    /// Normals of the points that have one, per tile (most sources have none).
    normals: Vec<Vec<SpillNormal>>,
    /// Points held per tile, then (while spilling) each tile's next slot in `order`.
    counts: Vec<u32>,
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
        let limit = (limit_bytes / std::mem::size_of::<SpillRecord>()).max(1024);
        Bins {
            spill,
            on_spill,
            recs: Vec::with_capacity(limit),
            tiles: Vec::with_capacity(limit),
            normals: (0..tiles).map(|_| Vec::new()).collect(),
            counts: vec![0; tiles],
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
        }
        *c += 1;
        let seq = seq_words(seq);
        self.recs.push(SpillRecord { seq, rec });
        self.tiles.push(tile);
        if rec.flags & FLAG_HAS_NORMAL != 0 {
            self.normals[tile as usize].push(SpillNormal { seq, normal });
        }
        if self.recs.len() >= self.limit {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes every tile's points to its spill file, in arrival order within the tile.
    pub fn flush(&mut self) -> Result<()> {
        self.touched.sort_unstable();
        if let [t] = self.touched[..] {
            // One tile (the usual case for sources tiled like the grid): no grouping needed.
            let n = &mut self.normals[t as usize];
            self.spill
                .append(t, self.recs.iter(), n, || self.on_spill.spilled(t))?;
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
                let n = &mut self.normals[t as usize];
                self.spill.append(t, recs, n, || self.on_spill.spilled(t))?;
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

    fn spilled(dir: &SpillDir, tile: u32) -> Vec<(u64, f32)> {
        let bytes = fs::read(dir.path(tile)).unwrap_or_default();
        let recs: Vec<SpillRecord> = bytemuck::pod_collect_to_vec(&bytes);
        recs.iter().map(|r| (seq_of(r.seq), r.rec.pos[0])).collect()
    }

    /// Points of three tiles, interleaved, spilled over several flushes (the limit is reached
    /// mid-way): each tile's file holds exactly its points, in arrival order, and normals go
    /// to the normals file of their own tile.
    #[test]
    fn flushes_group_points_by_tile_in_arrival_order() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = SpillDir::create(&tmp.path().join("spill")).unwrap();
        let mut bins = Bins::new(&dir, &NoOp, 4, 0); // the 1024-record minimum
        let tile_of = |i: u64| [2u32, 0, 2, 3, 0][(i % 5) as usize];
        let n = 2500u64;
        for i in 0..n {
            let t = tile_of(i);
            let with_normal = t == 3 && i % 2 == 0;
            let rec = PointRecord {
                pos: [i as f32, 0.0, 0.0],
                flags: if with_normal { FLAG_HAS_NORMAL } else { 0 },
                ..Default::default()
            };
            bins.push(t, seq(1, i), rec, [0.0, 0.0, i as f32]).unwrap();
        }
        bins.flush().unwrap();
        for t in 0..4u32 {
            let want: Vec<(u64, f32)> = (0..n)
                .filter(|&i| tile_of(i) == t)
                .map(|i| (seq(1, i), i as f32))
                .collect();
            assert_eq!(spilled(&dir, t), want, "tile {t}");
        }
        let bytes = fs::read(dir.normals_path(3)).unwrap();
        let normals: Vec<SpillNormal> = bytemuck::pod_collect_to_vec(&bytes);
        let want: Vec<u64> = (0..n).filter(|&i| tile_of(i) == 3 && i % 2 == 0).collect();
        assert_eq!(normals.len(), want.len());
        for (nr, i) in normals.iter().zip(want) {
            assert_eq!((seq_of(nr.seq), nr.normal[2]), (seq(1, i), i as f32));
        }
        assert!(!dir.normals_path(0).exists());
    }
}
