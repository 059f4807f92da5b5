//! Per-tile buffers that spill to disk: each worker collects its points per tile and, when its
//! buffers reach their share of the memory budget, appends them to one spill file per tile.
//! Every spilled point carries a sequence number (source index, point index) so the store can
//! restore one defined order whatever the threads, batches or spill timing were.

use crate::error::{Error, Result};
use bytemuck::{Pod, Zeroable};
use std::fs::{self, OpenOptions};
use std::io::Write;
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

/// Records a flushed tile buffer keeps allocated (about 150 KB).
const KEEP_RECORDS: usize = 4096;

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
    pub fn append(
        &self,
        tile: u32,
        recs: &[SpillRecord],
        normals: &[SpillNormal],
        after: impl FnOnce(),
    ) -> Result<()> {
        let _g = self.lock(tile);
        append_to(&self.path(tile), bytemuck::cast_slice(recs))?;
        if !normals.is_empty() {
            append_to(&self.normals_path(tile), bytemuck::cast_slice(normals))?;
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

fn append_to(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io("write", path, e))?;
    f.write_all(bytes).map_err(|e| Error::io("write", path, e))
}

/// Called for every tile a worker spills to, under the tile's lock, after the append.
pub trait OnSpill: Sync {
    /// `tile` just received points.
    fn spilled(&self, tile: u32);
}

/// One worker's per-tile buffers.
pub struct Bins<'a> {
    spill: &'a SpillDir,
    on_spill: &'a dyn OnSpill,
    bufs: Vec<Vec<SpillRecord>>,
    normals: Vec<Vec<SpillNormal>>,
    touched: Vec<u32>,
    held: usize,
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
        Bins {
            spill,
            on_spill,
            bufs: (0..tiles).map(|_| Vec::new()).collect(),
            normals: (0..tiles).map(|_| Vec::new()).collect(),
            touched: Vec::new(),
            held: 0,
            limit: (limit_bytes / std::mem::size_of::<SpillRecord>()).max(1024),
        }
    }

    /// Adds point `seq` to a tile, with its normal if its record says it has one; spills
    /// everything when the budget is reached.
    #[inline]
    pub fn push(&mut self, tile: u32, seq: u64, rec: PointRecord, normal: [f32; 3]) -> Result<()> {
        let b = &mut self.bufs[tile as usize];
        if b.is_empty() {
            self.touched.push(tile);
        }
        let seq = seq_words(seq);
        b.push(SpillRecord { seq, rec });
        if rec.flags & FLAG_HAS_NORMAL != 0 {
            self.normals[tile as usize].push(SpillNormal { seq, normal });
        }
        self.held += 1;
        if self.held >= self.limit {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes every buffer to its spill file.
    pub fn flush(&mut self) -> Result<()> {
        self.touched.sort_unstable();
        for &t in &self.touched {
            let (b, n) = (&mut self.bufs[t as usize], &mut self.normals[t as usize]);
            self.spill.append(t, b, n, || self.on_spill.spilled(t))?;
            // Keep a small buffer (regrowing from nothing costs page faults), but not a large
            // one: kept capacities add up over many tiles.
            b.clear();
            b.shrink_to(KEEP_RECORDS);
            n.clear();
            n.shrink_to(KEEP_RECORDS);
        }
        self.touched.clear();
        self.held = 0;
        Ok(())
    }
}
