//! Axis-aligned bounds in f64 world coordinates.

use serde::{Deserialize, Serialize};

/// A 2-D axis-aligned box, `min` inclusive, `max` exclusive where it is a tile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds2 {
    /// Lower corner (x, y).
    pub min: [f64; 2],
    /// Upper corner (x, y).
    pub max: [f64; 2],
}

impl Bounds2 {
    /// The box from `min` to `max`.
    pub fn new(min: [f64; 2], max: [f64; 2]) -> Self {
        Bounds2 { min, max }
    }
    /// An empty box that any `extend` replaces.
    pub fn empty() -> Self {
        Bounds2 {
            min: [f64::INFINITY; 2],
            max: [f64::NEG_INFINITY; 2],
        }
    }
    /// True when no point has been added.
    pub fn is_empty(&self) -> bool {
        !(self.min[0] <= self.max[0] && self.min[1] <= self.max[1])
    }
    /// Grows the box to hold (x, y).
    pub fn extend(&mut self, x: f64, y: f64) {
        self.min[0] = self.min[0].min(x);
        self.min[1] = self.min[1].min(y);
        self.max[0] = self.max[0].max(x);
        self.max[1] = self.max[1].max(y);
    }
    /// The smallest box holding both.
    pub fn union(&self, o: &Bounds2) -> Bounds2 {
        Bounds2 {
            min: [self.min[0].min(o.min[0]), self.min[1].min(o.min[1])],
            max: [self.max[0].max(o.max[0]), self.max[1].max(o.max[1])],
        }
    }
    /// The overlap, possibly empty.
    pub fn intersection(&self, o: &Bounds2) -> Bounds2 {
        Bounds2 {
            min: [self.min[0].max(o.min[0]), self.min[1].max(o.min[1])],
            max: [self.max[0].min(o.max[0]), self.max[1].min(o.max[1])],
        }
    }
    /// Area in square units (0 when empty).
    pub fn area(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            (self.max[0] - self.min[0]) * (self.max[1] - self.min[1])
        }
    }
    /// The box grown by `d` on every side.
    pub fn expanded(&self, d: f64) -> Bounds2 {
        Bounds2 {
            min: [self.min[0] - d, self.min[1] - d],
            max: [self.max[0] + d, self.max[1] + d],
        }
    }
    /// Whether (x, y) lies in the half-open box `[min, max)`.
    pub fn contains_half_open(&self, x: f64, y: f64) -> bool {
        x >= self.min[0] && x < self.max[0] && y >= self.min[1] && y < self.max[1]
    }
}

/// A 3-D axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds3 {
    /// Lower corner (x, y, z).
    pub min: [f64; 3],
    /// Upper corner (x, y, z).
    pub max: [f64; 3],
}

impl Bounds3 {
    /// An empty box that any `extend` replaces.
    pub fn empty() -> Self {
        Bounds3 {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }
    /// True when no point has been added.
    pub fn is_empty(&self) -> bool {
        !(0..3).all(|k| self.min[k] <= self.max[k])
    }
    /// Grows the box to hold `p`.
    pub fn extend(&mut self, p: [f64; 3]) {
        for (k, v) in p.iter().enumerate() {
            self.min[k] = self.min[k].min(*v);
            self.max[k] = self.max[k].max(*v);
        }
    }
    /// The smallest box holding both.
    pub fn union(&self, o: &Bounds3) -> Bounds3 {
        let mut b = *self;
        if !o.is_empty() {
            b.extend(o.min);
            b.extend(o.max);
        }
        b
    }
    /// The x/y footprint.
    pub fn xy(&self) -> Bounds2 {
        Bounds2::new([self.min[0], self.min[1]], [self.max[0], self.max[1]])
    }
}
