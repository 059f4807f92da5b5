//! The tile grid: square tiles of `tile_size` metres aligned to `origin`, each with a skirt of
//! `skirt` metres on every side that overlaps its neighbours.
//!
//! Tile (i, j) has the half-open core `[origin + i·size, origin + (i+1)·size)` in x and likewise
//! in y. Because keys are integer multiples from a fixed origin, two runs (or two neighbouring
//! regions) with the same origin and size give the same key to the same ground.

use crate::bounds::Bounds2;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Integer address of a tile in the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TileKey {
    /// Column (x) index from the grid origin.
    pub i: i32,
    /// Row (y) index from the grid origin.
    pub j: i32,
}

impl fmt::Display for TileKey {
    /// `i_j`, e.g. `15410_125550` (negative indices keep their sign).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}_{}", self.i, self.j)
    }
}

impl std::str::FromStr for TileKey {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (a, b) = s
            .split_once('_')
            .ok_or_else(|| format!("tile key `{s}` is not of the form i_j"))?;
        Ok(TileKey {
            i: a.parse()
                .map_err(|_| format!("tile key `{s}`: bad column"))?,
            j: b.parse().map_err(|_| format!("tile key `{s}`: bad row"))?,
        })
    }
}

/// Why a grid cannot be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    /// Tile size not a positive finite number.
    #[error("tile_size must be a positive number of metres, got {0}")]
    TileSize(f64),
    /// Skirt negative, not finite, or wider than a tile.
    #[error("skirt must be between 0 and tile_size ({1} m), got {0}")]
    Skirt(f64, f64),
    /// Origin not finite.
    #[error("grid origin must be finite, got {0:?}")]
    Origin([f64; 2]),
    /// The region would need more tiles than allowed.
    #[error("the region needs {needed} tiles, more than the limit of {limit}")]
    TooManyTiles {
        /// Tiles the bounds would cover.
        needed: u128,
        /// The configured limit.
        limit: u64,
    },
    /// Bounds outside the range of tile indices.
    #[error("bounds {0:?} lie outside the range of tile indices for this grid")]
    OutOfRange(Bounds2),
}

/// A square tile grid with skirts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileGrid {
    /// World (x, y) of tile (0, 0)'s lower corner.
    pub origin: [f64; 2],
    /// Edge length of a tile core, metres.
    pub tile_size: f64,
    /// Overlap added on every side of the core, metres.
    pub skirt: f64,
}

impl TileGrid {
    /// A grid, checking that size and skirt make sense (0 ≤ skirt ≤ tile_size).
    pub fn new(origin: [f64; 2], tile_size: f64, skirt: f64) -> Result<TileGrid, GridError> {
        if !(tile_size.is_finite() && tile_size > 0.0) {
            return Err(GridError::TileSize(tile_size));
        }
        if !(skirt.is_finite() && (0.0..=tile_size).contains(&skirt)) {
            return Err(GridError::Skirt(skirt, tile_size));
        }
        if !(origin[0].is_finite() && origin[1].is_finite()) {
            return Err(GridError::Origin(origin));
        }
        Ok(TileGrid {
            origin,
            tile_size,
            skirt,
        })
    }

    #[inline]
    fn index(&self, v: f64, axis: usize) -> i64 {
        // floor() without a libm call (baseline x86-64 has no rounding instruction): truncate,
        // then step down for negative non-integers. `as` saturates, so huge values stay huge.
        let q = (v - self.origin[axis]) / self.tile_size;
        let t = q as i64;
        if (t as f64) > q {
            t - 1
        } else {
            t
        }
    }

    /// The tile whose core holds (x, y). Coordinates must be finite and within the index range
    /// (see [`TileGrid::keys_covering`] for a checked version).
    pub fn key_of(&self, x: f64, y: f64) -> TileKey {
        TileKey {
            i: self.index(x, 0) as i32,
            j: self.index(y, 1) as i32,
        }
    }

    /// The core of a tile: `[min, max)`.
    pub fn core_bounds(&self, k: TileKey) -> Bounds2 {
        let x0 = self.origin[0] + k.i as f64 * self.tile_size;
        let y0 = self.origin[1] + k.j as f64 * self.tile_size;
        Bounds2::new([x0, y0], [x0 + self.tile_size, y0 + self.tile_size])
    }

    /// The core grown by the skirt on every side.
    pub fn skirt_bounds(&self, k: TileKey) -> Bounds2 {
        self.core_bounds(k).expanded(self.skirt)
    }

    /// The lower corner of the tile core: the origin of tile-local coordinates.
    pub fn tile_origin(&self, k: TileKey) -> [f64; 2] {
        self.core_bounds(k).min
    }

    /// Every tile whose core-plus-skirt (half-open) contains (x, y): one tile inside a core, up to
    /// four near a corner. Ordered by (j, i).
    pub fn keys_with_skirt_containing(&self, x: f64, y: f64) -> impl Iterator<Item = TileKey> {
        let mut keys = [TileKey { i: 0, j: 0 }; 4];
        let n = self.skirt_keys(x, y, &mut keys);
        keys.into_iter().take(n)
    }

    /// The tiles of [`TileGrid::keys_with_skirt_containing`] written into `out`; returns how many.
    /// The hot path of binning: no iterator state, one division per axis.
    #[inline]
    pub fn skirt_keys(&self, x: f64, y: f64, out: &mut [TileKey; 4]) -> usize {
        let (Some(xs), Some(ys)) = (self.axis_candidates(x, 0), self.axis_candidates(y, 1)) else {
            return 0;
        };
        let mut n = 0;
        for j in ys.iter().flatten() {
            for i in xs.iter().flatten() {
                out[n] = TileKey { i: *i, j: *j };
                n += 1;
            }
        }
        n
    }

    /// The (at most two, ascending) indices along one axis whose skirted interval holds v:
    /// tile k's interval is [o + k·size − skirt, o + (k+1)·size + skirt).
    #[inline]
    fn axis_candidates(&self, v: f64, axis: usize) -> Option<[Option<i32>; 2]> {
        let lim = i32::MAX as i64;
        let k = self.index(v, axis);
        if !(-lim + 1..lim - 1).contains(&k) {
            return None;
        }
        let lo = self.origin[axis] + k as f64 * self.tile_size;
        let hi = lo + self.tile_size;
        let s = self.skirt;
        // v lies in tile k's core, so in its skirted interval (floor may round at the edge:
        // check it like the neighbours).
        let inside = |t: i64| {
            let a = self.origin[axis] + t as f64 * self.tile_size;
            v >= a - s && v < a + self.tile_size + s
        };
        let prev = (v < lo + s && inside(k - 1)).then_some(k as i32 - 1);
        let next = (v >= hi - s && inside(k + 1)).then_some(k as i32 + 1);
        let this = inside(k).then_some(k as i32);
        Some(match (prev, this, next) {
            (Some(p), t, _) => [Some(p), t],
            (None, t, n) => [t, n],
        })
    }

    /// All tiles whose core intersects `b` (a closed box), checking the count against `limit`.
    pub fn keys_covering(&self, b: &Bounds2, limit: u64) -> Result<Vec<TileKey>, GridError> {
        let range = |lo: f64, hi: f64, axis: usize| -> Result<(i64, i64), GridError> {
            let a = ((lo - self.origin[axis]) / self.tile_size).floor();
            let mut z = ((hi - self.origin[axis]) / self.tile_size).floor();
            // A box ending exactly on a tile edge does not reach into the next tile.
            if z > a && self.origin[axis] + z * self.tile_size >= hi {
                z -= 1.0;
            }
            let lim = i32::MAX as f64;
            if !(a.is_finite() && z.is_finite()) || a < -lim || z > lim {
                return Err(GridError::OutOfRange(*b));
            }
            Ok((a as i64, z as i64))
        };
        if b.is_empty() {
            return Ok(Vec::new());
        }
        let (i0, i1) = range(b.min[0], b.max[0], 0)?;
        let (j0, j1) = range(b.min[1], b.max[1], 1)?;
        let needed = (i1 - i0 + 1) as u128 * (j1 - j0 + 1) as u128;
        if needed > limit as u128 {
            return Err(GridError::TooManyTiles { needed, limit });
        }
        let mut keys = Vec::with_capacity(needed as usize);
        for j in j0..=j1 {
            for i in i0..=i1 {
                keys.push(TileKey {
                    i: i as i32,
                    j: j as i32,
                });
            }
        }
        Ok(keys)
    }
}

/// Maps the tile keys of a region to dense indices 0..n (in the order given) with one array
/// lookup, for per-point binning where a hash map would cost more than the rest of the work.
#[derive(Clone, Debug)]
pub struct TileIndex {
    keys: Vec<TileKey>,
    i0: i64,
    j0: i64,
    w: i64,
    h: i64,
    slots: Vec<u32>,
}

impl TileIndex {
    /// An index over `keys` (no duplicates). Memory is one u32 per tile of their bounding box.
    pub fn new(keys: Vec<TileKey>) -> TileIndex {
        let (mut i0, mut j0, mut i1, mut j1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for k in &keys {
            i0 = i0.min(k.i as i64);
            j0 = j0.min(k.j as i64);
            i1 = i1.max(k.i as i64);
            j1 = j1.max(k.j as i64);
        }
        let (w, h) = if keys.is_empty() {
            (0, 0)
        } else {
            (i1 - i0 + 1, j1 - j0 + 1)
        };
        let mut slots = vec![u32::MAX; (w * h) as usize];
        for (n, k) in keys.iter().enumerate() {
            slots[((k.j as i64 - j0) * w + (k.i as i64 - i0)) as usize] = n as u32;
        }
        TileIndex {
            keys,
            i0,
            j0,
            w,
            h,
            slots,
        }
    }
    /// The dense index of a key, if it is in the set.
    #[inline]
    pub fn get(&self, k: TileKey) -> Option<u32> {
        let (di, dj) = (k.i as i64 - self.i0, k.j as i64 - self.j0);
        if di < 0 || dj < 0 || di >= self.w || dj >= self.h {
            return None;
        }
        let s = self.slots[(dj * self.w + di) as usize];
        (s != u32::MAX).then_some(s)
    }
    /// The keys, in index order.
    pub fn keys(&self) -> &[TileKey] {
        &self.keys
    }
    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.keys.len()
    }
    /// True when there are no tiles.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_grids() {
        assert!(TileGrid::new([0.0, 0.0], 0.0, 1.0).is_err());
        assert!(TileGrid::new([0.0, 0.0], f64::NAN, 1.0).is_err());
        assert!(TileGrid::new([0.0, 0.0], 10.0, -1.0).is_err());
        assert!(TileGrid::new([0.0, 0.0], 10.0, 11.0).is_err());
        assert!(TileGrid::new([f64::INFINITY, 0.0], 10.0, 1.0).is_err());
    }

    #[test]
    fn key_roundtrip_and_negative() {
        let g = TileGrid::new([0.0, 0.0], 100.0, 5.0).unwrap();
        assert_eq!(g.key_of(-0.5, 250.0), TileKey { i: -1, j: 2 });
        let k: TileKey = "-1_2".parse().unwrap();
        assert_eq!(k.to_string(), "-1_2");
        assert_eq!(g.core_bounds(k).min, [-100.0, 200.0]);
    }

    #[test]
    fn skirt_membership_matches_brute_force() {
        let g = TileGrid::new([3.0, -7.0], 10.0, 2.5).unwrap();
        let mut rng = 12345u64;
        for _ in 0..20_000 {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let x = ((rng >> 11) as f64 / (1u64 << 53) as f64) * 60.0 - 30.0;
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let y = ((rng >> 11) as f64 / (1u64 << 53) as f64) * 60.0 - 30.0;
            let got: Vec<_> = g.keys_with_skirt_containing(x, y).collect();
            let mut want = Vec::new();
            for j in -6..6 {
                for i in -6..6 {
                    let k = TileKey { i, j };
                    if g.skirt_bounds(k).contains_half_open(x, y) {
                        want.push(k);
                    }
                }
            }
            assert_eq!(got, want, "point ({x}, {y})");
            assert!(got.contains(&g.key_of(x, y)));
        }
    }

    #[test]
    fn huge_coordinates_fall_in_no_tile() {
        let g = TileGrid::new([0.0, 0.0], 50.0, 4.0).unwrap();
        assert_eq!(g.keys_with_skirt_containing(1e300, 5.0).count(), 0);
        assert_eq!(g.keys_with_skirt_containing(5.0, -1e300).count(), 0);
        assert_eq!(g.keys_with_skirt_containing(1e12, 5.0).count(), 0);
    }

    #[test]
    fn tile_index_lookup() {
        let keys = vec![TileKey { i: 5, j: -2 }, TileKey { i: 7, j: 1 }];
        let idx = TileIndex::new(keys);
        assert_eq!(idx.get(TileKey { i: 7, j: 1 }), Some(1));
        assert_eq!(idx.get(TileKey { i: 6, j: 0 }), None);
        assert_eq!(idx.get(TileKey { i: 99, j: 0 }), None);
        assert!(TileIndex::new(vec![]).get(TileKey { i: 0, j: 0 }).is_none());
    }

    #[test]
    fn covering_counts_and_limits() {
        let g = TileGrid::new([0.0, 0.0], 50.0, 4.0).unwrap();
        let b = Bounds2::new([770500.0, 6277500.0], [770650.0, 6277600.0]);
        let keys = g.keys_covering(&b, 1000).unwrap();
        assert_eq!(keys.len(), 6, "edges on tile borders must not add a row");
        let huge = Bounds2::new([0.0, 0.0], [5e7, 5e7]);
        assert!(matches!(
            g.keys_covering(&huge, 1_000_000),
            Err(GridError::TooManyTiles { .. })
        ));
        let far = Bounds2::new([0.0, 0.0], [1e300, 1.0]);
        assert!(g.keys_covering(&far, u64::MAX).is_err());
    }
}
