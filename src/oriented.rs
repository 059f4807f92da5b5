//! The oriented points the interpolating meshers (ball pivoting, greedy projection) work on.

use crate::mesh::unit;

/// Usable points in a frame at their lower corner, with unit normals.
pub struct Oriented {
    /// The frame's origin (world coordinates).
    pub lo: [f64; 3],
    /// Positions relative to `lo`.
    pub points: Vec<[f64; 3]>,
    /// Unit normals, one per point.
    pub normals: Vec<[f64; 3]>,
}

/// The points with a finite position and a finite, non-zero normal (others are left out), or
/// `None` when fewer than three remain.
pub fn oriented(points: &[[f64; 3]], normals: &[[f32; 3]]) -> Option<Oriented> {
    let usable: Vec<usize> = (0..points.len().min(normals.len()))
        .filter(|&i| {
            points[i].iter().all(|c| c.is_finite())
                && normals[i].iter().all(|c| c.is_finite())
                && normals[i].iter().any(|&c| c != 0.0)
        })
        .collect();
    if usable.len() < 3 {
        return None;
    }
    let mut lo = [f64::INFINITY; 3];
    for &i in &usable {
        for a in 0..3 {
            lo[a] = lo[a].min(points[i][a]);
        }
    }
    Some(Oriented {
        lo,
        points: usable
            .iter()
            .map(|&i| std::array::from_fn(|a| points[i][a] - lo[a]))
            .collect(),
        normals: usable
            .iter()
            .map(|&i| unit(normals[i].map(f64::from).into()).to_array())
            .collect(),
    })
}
