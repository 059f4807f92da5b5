//! Which tiles can be finalised while reading goes on.
//!
//! A tile is finalised as soon as every work unit whose source's extent (from its header, plus
//! the skirt) reaches the tile is done, so chunk files are sorted and written, and reach the
//! disk, while other sources are still being read. Headers can understate their bounds: a tile
//! that receives points after it was finalised is marked dirty (the check runs under the tile's
//! spill lock) and finalised again at the end, so correctness never depends on the headers.

use super::bins::{OnSpill, SpillDir};
use super::store::{finalise_tile, Budget, Finalised};
use crate::error::Result;
use crate::plan::Plan;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Mutex;
use std::sync::MutexGuard;

/// A range of points of one source: the unit of parallel work.
#[derive(Debug, Clone, Copy)]
pub struct Unit {
    /// Index of the source in the plan.
    pub source: usize,
    /// First point.
    pub start: u64,
    /// Number of points, or to the end of the file.
    pub count: Option<u64>,
}

/// Per-tile completion state, shared by the workers.
pub struct Tracker {
    expected: Vec<Vec<u32>>,
    pending: Vec<AtomicU32>,
    finalised: Vec<AtomicBool>,
    dirty: Vec<AtomicBool>,
    done: Mutex<Vec<Option<Finalised>>>,
    /// Tiles ready to finalise while reading goes on, and the right to finalise them: one tile
    /// at a time, so peak memory holds one tile's sort, however many workers read.
    ready: Mutex<Vec<u32>>,
    finaliser: Mutex<()>,
}

impl OnSpill for Tracker {
    fn spilled(&self, tile: u32) {
        if self.finalised[tile as usize].load(Ordering::SeqCst) {
            self.dirty[tile as usize].store(true, Ordering::SeqCst);
        }
    }
}

impl Tracker {
    /// Counts, for each tile, the units expected to touch it.
    pub fn new(plan: &Plan, work: &[Unit]) -> Tracker {
        let n = plan.tiles.len();
        let all: Vec<u32> = (0..n as u32).collect();
        let expected: Vec<Vec<u32>> = plan
            .source_extents
            .iter()
            .zip(&plan.same_crs)
            .map(|(e, same_crs)| match e {
                Some(e) => {
                    // A reprojected header box is approximate: widen it by 1%.
                    let size = (e.max[0] - e.min[0]).max(e.max[1] - e.min[1]);
                    let margin = plan.grid.skirt + 0.01 + if *same_crs { 0.0 } else { 0.01 * size };
                    plan.grid
                        .keys_covering(&e.expanded(margin), u64::MAX)
                        .map(|keys| keys.into_iter().filter_map(|k| plan.tiles.get(k)).collect())
                        .unwrap_or_else(|_| all.clone())
                }
                None => all.clone(),
            })
            .collect();
        let pending: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
        for u in work {
            for &t in &expected[u.source] {
                pending[t as usize].fetch_add(1, Ordering::Relaxed);
            }
        }
        Tracker {
            expected,
            pending,
            finalised: (0..n).map(|_| AtomicBool::new(false)).collect(),
            dirty: (0..n).map(|_| AtomicBool::new(false)).collect(),
            done: Mutex::new((0..n).map(|_| None).collect()),
            ready: Mutex::new(Vec::new()),
            finaliser: Mutex::new(()),
        }
    }

    /// Finalises tile `t` (again, if it was), replacing an earlier result.
    pub fn finalise(
        &self,
        plan: &Plan,
        spill: &SpillDir,
        tiles_dir: &Path,
        t: u32,
        budget: &Budget,
    ) -> Result<()> {
        let r = finalise_tile(plan, spill, tiles_dir, t, budget, || {
            self.finalised[t as usize].store(true, Ordering::SeqCst);
            self.dirty[t as usize].store(false, Ordering::SeqCst);
        })?;
        let mut done = self.done.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, Some(old))) = std::mem::replace(&mut done[t as usize], r) {
            old.abandon();
        }
        Ok(())
    }

    /// A unit is done: the tiles no other unit is expected to touch are ready. This worker
    /// finalises them (and any another worker queued meanwhile) unless another worker is
    /// finalising already, which then takes them too. One tile at a time: two workers sorting
    /// at once doubled the sort buffers (peak RSS 1.32× on the 20M-point small-file layout
    /// against 2M) for no measurable gain in speed, since each sort is parallel inside.
    pub fn unit_done(
        &self,
        plan: &Plan,
        spill: &SpillDir,
        tiles_dir: &Path,
        u: &Unit,
        budget: &Budget,
    ) -> Result<()> {
        {
            let mut ready = lock(&self.ready);
            for &t in &self.expected[u.source] {
                if self.pending[t as usize].fetch_sub(1, Ordering::SeqCst) == 1 {
                    ready.push(t);
                }
            }
        }
        loop {
            let Ok(turn) = self.finaliser.try_lock() else {
                return Ok(()); // the worker finalising will take them
            };
            let batch = std::mem::take(&mut *lock(&self.ready));
            if batch.is_empty() {
                drop(turn);
                // A tile queued after the look above, by a worker that found the lock taken.
                if lock(&self.ready).is_empty() {
                    return Ok(());
                }
                continue;
            }
            for t in batch {
                self.finalise(plan, spill, tiles_dir, t, budget)?;
            }
        }
    }

    /// Tiles still to finalise once every unit is done: those no unit expected (points beyond
    /// a header's bounds), those that received points after they were finalised, and any left
    /// in the queue.
    pub fn late(&self) -> Vec<u32> {
        (0..self.finalised.len() as u32)
            .filter(|&t| {
                !self.finalised[t as usize].load(Ordering::SeqCst)
                    || self.dirty[t as usize].load(Ordering::SeqCst)
            })
            .collect()
    }

    /// The finalised tiles in tile order.
    pub fn into_results(self) -> Vec<Finalised> {
        let done = self.done.into_inner().unwrap_or_else(|p| p.into_inner());
        done.into_iter().flatten().collect()
    }

    /// Removes the temporary files of chunks not yet published (after a failure).
    pub fn abandon(self) {
        for (_, p) in self.into_results() {
            if let Some(p) = p {
                p.abandon();
            }
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
