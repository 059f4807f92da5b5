//! Keys of the LOD quadtree built over the tile grid: level 0 holds the tiles themselves; a node
//! at level L covers the 2^L × 2^L tiles whose indices shifted right by L equal its own.

use crate::grid::TileKey;
use serde::{Deserialize, Serialize};

/// A node of the LOD quadtree.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct QuadKey {
    /// 0 for full-resolution tiles, growing toward the root.
    pub level: u8,
    /// Column index at this level.
    pub i: i32,
    /// Row index at this level.
    pub j: i32,
}

impl QuadKey {
    /// The leaf node of a tile.
    pub fn leaf(k: TileKey) -> QuadKey {
        QuadKey {
            level: 0,
            i: k.i,
            j: k.j,
        }
    }
    /// The node one level up (arithmetic shift, so negative indices group correctly).
    pub fn parent(&self) -> QuadKey {
        QuadKey {
            level: self.level + 1,
            i: self.i >> 1,
            j: self.j >> 1,
        }
    }
    /// The four nodes one level down, or none at level 0.
    pub fn children(&self) -> Vec<QuadKey> {
        if self.level == 0 {
            return Vec::new();
        }
        let mut v = Vec::with_capacity(4);
        for dj in 0..2 {
            for di in 0..2 {
                v.push(QuadKey {
                    level: self.level - 1,
                    i: self.i * 2 + di,
                    j: self.j * 2 + dj,
                });
            }
        }
        v
    }
    /// Whether `tile` lies under this node.
    pub fn covers(&self, tile: TileKey) -> bool {
        (tile.i >> self.level) == self.i && (tile.j >> self.level) == self.j
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parent_children_consistent() {
        for i in -5..5 {
            for j in -5..5 {
                let leaf = QuadKey::leaf(TileKey { i, j });
                let p = leaf.parent();
                assert!(p.children().contains(&leaf));
                let gp = p.parent();
                assert!(gp.covers(TileKey { i, j }));
                assert_eq!(gp.level, 2);
            }
        }
        assert!(QuadKey::leaf(TileKey { i: 0, j: 0 }).children().is_empty());
    }
}
