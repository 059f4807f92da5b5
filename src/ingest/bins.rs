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
use tiling::PointRecord;

/// A point on its way to a chunk: its order key and its record.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct SpillRecord {
    /// `source << 40 | point index`: the order of points within a tile.
    pub seq: u64,
    /// The record, position already tile-local.
    pub rec: PointRecord,
    /// The source's normal, or zero.
    pub normal: [f32; 3],
}

/// Bits of the sequence number holding the point index (up to 1.1·10¹² points per file).
pub const SEQ_INDEX_BITS: u32 = 40;

/// The order key of point `index` of source `source`.
#[inline]
pub fn seq(source: u16, index: u64) -> u64 {
    (u64::from(source) << SEQ_INDEX_BITS) | (index & ((1 << SEQ_INDEX_BITS) - 1))
}

const STRIPES: usize = 64;

/// Records a flushed tile buffer keeps allocated (about 200 KB).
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

    fn lock(&self, tile: u32) -> std::sync::MutexGuard<'_, ()> {
        self.locks[tile as usize % STRIPES]
            .lock()
            .unwrap_or_else(|p| p.into_inner())
    }

    /// Appends records to a tile's spill file; then calls `after` still holding the tile's lock
    /// (the store uses it to notice appends to tiles it already finalised).
    pub fn append(&self, tile: u32, recs: &[SpillRecord], after: impl FnOnce()) -> Result<()> {
        let _g = self.lock(tile);
        self.append_locked(tile, recs)?;
        after();
        Ok(())
    }

    /// Runs `f` holding a tile's lock, so no append to it is under way.
    pub fn with_tile<T>(&self, tile: u32, f: impl FnOnce() -> T) -> T {
        let _g = self.lock(tile);
        f()
    }

    fn append_locked(&self, tile: u32, recs: &[SpillRecord]) -> Result<()> {
        let path = self.path(tile);
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| Error::io("write", &path, e))?;
        f.write_all(bytemuck::cast_slice(recs))
            .map_err(|e| Error::io("write", &path, e))
    }

    /// Removes the folder.
    pub fn remove(self) -> Result<()> {
        fs::remove_dir_all(&self.dir).map_err(|e| Error::io("remove", &self.dir, e))
    }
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
            touched: Vec::new(),
            held: 0,
            limit: (limit_bytes / std::mem::size_of::<SpillRecord>()).max(1024),
        }
    }

    /// Adds a point to a tile, spilling everything when the budget is reached.
    #[inline]
    pub fn push(&mut self, tile: u32, r: SpillRecord) -> Result<()> {
        let b = &mut self.bufs[tile as usize];
        if b.is_empty() {
            self.touched.push(tile);
        }
        b.push(r);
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
            let b = &mut self.bufs[t as usize];
            self.spill.append(t, b, || self.on_spill.spilled(t))?;
            // Keep a small buffer (regrowing from nothing costs page faults), but not a large
            // one: kept capacities add up over many tiles.
            b.clear();
            b.shrink_to(KEEP_RECORDS);
        }
        self.touched.clear();
        self.held = 0;
        Ok(())
    }
}
