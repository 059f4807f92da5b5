//! The vegetation layer: trees as compact closed low-poly meshes.
//!
//! Crowns are found on a canopy height model (the highest vegetation point per 1 m cell): cells
//! are flooded from the highest down, a cell joining the tallest labelled cell around it, so
//! each tree top grows its own crown (a marker-less watershed) and touching crowns stay apart.
//! A crown is drawn as three rings (the radial outline of its lower, middle and upper third of
//! points around its axis, [`RING`] vertices each) closed by an apex and a base point, on a
//! hexagonal trunk down to the ground: [`TRIANGLES_PER_TREE`] triangles whatever its points.

pub mod tile;

use crate::mesh::Mesh;
use std::collections::BTreeMap;

/// Vertices per crown ring.
pub const RING: usize = 12;

/// Vertices of one tree: three rings, apex, base, and the trunk's two hexagons.
pub const VERTICES_PER_TREE: usize = 3 * RING + 2 + 12;

/// Triangles of one tree: three rings joined, two fans to apex and base, and the trunk's six
/// sides.
pub const TRIANGLES_PER_TREE: usize = 2 * RING * 2 + 2 * RING + 12;

/// How trees are found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Canopy model cell (m).
    pub cell: f64,
    /// Least points of a tree.
    pub min_points: usize,
    /// Least height of its top above the ground (m).
    pub min_height: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            cell: 1.0,
            min_points: 20,
            min_height: 2.5,
        }
    }
}

/// One tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Tree {
    /// Its points' indices (into the caller's list), in order.
    pub points: Vec<u32>,
    /// Its top (the highest point).
    pub top: [f64; 3],
}

/// Groups vegetation points into trees (see the module doc); points of no tree (too few, too
/// low) are left out. `ground(x, y)` gives the ground height near a point. Deterministic: cells
/// are ordered by height, then position.
pub fn find(points: &[[f64; 3]], ground: impl Fn(f64, f64) -> f64, p: Params) -> Vec<Tree> {
    let cell_of = |q: &[f64; 3]| {
        (
            (q[0] / p.cell).floor() as i64,
            (q[1] / p.cell).floor() as i64,
        )
    };
    // The canopy model: per cell its highest point, and its points.
    let mut cells: BTreeMap<(i64, i64), (f64, Vec<u32>)> = BTreeMap::new();
    for (i, q) in points.iter().enumerate() {
        let e = cells
            .entry(cell_of(q))
            .or_insert((f64::NEG_INFINITY, Vec::new()));
        e.0 = e.0.max(q[2]);
        e.1.push(i as u32);
    }
    let mut order: Vec<((i64, i64), f64)> = cells.iter().map(|(k, v)| (*k, v.0)).collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut label: BTreeMap<(i64, i64), u32> = BTreeMap::new();
    let mut tops: Vec<(i64, i64)> = Vec::new();
    for &(c, _) in &order {
        // The tallest labelled neighbour's tree, else a new top.
        let best = (-1..=1)
            .flat_map(|dy| (-1..=1).map(move |dx| (c.0 + dx, c.1 + dy)))
            .filter(|n| *n != c)
            .filter_map(|n| label.get(&n).map(|&l| (cells[&n].0, n, l)))
            .max_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
        let l = match best {
            Some((_, _, l)) => l,
            None => {
                tops.push(c);
                (tops.len() - 1) as u32
            }
        };
        label.insert(c, l);
    }
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); tops.len()];
    for (c, (_, idx)) in &cells {
        members[label[c] as usize].extend(idx);
    }
    members
        .into_iter()
        .filter_map(|mut idx| {
            idx.sort_unstable();
            let top = idx
                .iter()
                .map(|&i| points[i as usize])
                .max_by(|a, b| a[2].total_cmp(&b[2]))?;
            let tall = top[2] - ground(top[0], top[1]) >= p.min_height;
            (idx.len() >= p.min_points && tall).then_some(Tree { points: idx, top })
        })
        .collect()
}

/// The closed low-poly mesh of a tree standing on `ground` (its trunk reaches down to it).
pub fn tree_mesh(points: &[[f64; 3]], tree: &Tree, ground: f64) -> Mesh {
    let pts: Vec<[f64; 3]> = tree.points.iter().map(|&i| points[i as usize]).collect();
    let n = pts.len() as f64;
    let axis = [
        pts.iter().map(|p| p[0]).sum::<f64>() / n,
        pts.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let mut zs: Vec<f64> = pts.iter().map(|p| p[2]).collect();
    zs.sort_by(f64::total_cmp);
    let q = |f: f64| zs[((zs.len() - 1) as f64 * f).round() as usize];
    let (bottom, top) = (zs[0].max(ground + 0.5), zs[zs.len() - 1]);
    // Three bands of the crown; each ring at its band's middle height, its radius per direction
    // the farthest point of the band within that direction's sector.
    let bands = [
        (q(0.0), q(1.0 / 3.0)),
        (q(1.0 / 3.0), q(2.0 / 3.0)),
        (q(2.0 / 3.0), q(1.0)),
    ];
    let mut rings: Vec<(f64, [f64; RING])> = Vec::new();
    for (lo, hi) in bands {
        let mut r = [0.0f64; RING];
        for p in &pts {
            if p[2] < lo || p[2] > hi {
                continue;
            }
            let (dx, dy) = (p[0] - axis[0], p[1] - axis[1]);
            let a = dy.atan2(dx).rem_euclid(std::f64::consts::TAU);
            let s = ((a / std::f64::consts::TAU * RING as f64) as usize).min(RING - 1);
            r[s] = r[s].max((dx * dx + dy * dy).sqrt());
        }
        // Empty sectors take the mean of the band's others (at least 0.3 m).
        let filled: Vec<f64> = r.iter().copied().filter(|&x| x > 0.0).collect();
        let fill = (filled.iter().sum::<f64>() / filled.len().max(1) as f64).max(0.3);
        for x in &mut r {
            if *x < 0.3 {
                *x = fill;
            }
        }
        let z = (lo + hi) / 2.0;
        rings.push((z.clamp(bottom, top), r));
    }
    let mut m = Mesh::default();
    for (z, r) in &rings {
        for (s, radius) in r.iter().enumerate() {
            let a = (s as f64 + 0.5) / RING as f64 * std::f64::consts::TAU;
            m.vertices
                .push([axis[0] + radius * a.cos(), axis[1] + radius * a.sin(), *z]);
        }
    }
    let apex = m.vertices.len() as u32;
    m.vertices
        .push([axis[0], axis[1], top.max(rings[2].0 + 0.1)]);
    let base = m.vertices.len() as u32;
    m.vertices
        .push([axis[0], axis[1], bottom.min(rings[0].0 - 0.1)]);
    let at = |ring: usize, s: usize| (ring * RING + s % RING) as u32;
    for ring in 0..2 {
        for s in 0..RING {
            let (a, b, c, d) = (
                at(ring, s),
                at(ring, s + 1),
                at(ring + 1, s + 1),
                at(ring + 1, s),
            );
            m.faces.push([a, b, c]);
            m.faces.push([a, c, d]);
        }
    }
    for s in 0..RING {
        m.faces.push([at(2, s), at(2, s + 1), apex]);
        m.faces.push([at(0, s + 1), at(0, s), base]);
    }
    // The trunk: an open hexagonal prism from the ground into the crown's base.
    let t0 = m.vertices.len() as u32;
    let radius = 0.15;
    for z in [ground, bottom.min(rings[0].0 - 0.1)] {
        for s in 0..6 {
            let a = s as f64 / 6.0 * std::f64::consts::TAU;
            m.vertices
                .push([axis[0] + radius * a.cos(), axis[1] + radius * a.sin(), z]);
        }
    }
    for s in 0..6u32 {
        let (a, b) = (t0 + s, t0 + (s + 1) % 6);
        m.faces.push([a, b, b + 6]);
        m.faces.push([a, b + 6, a + 6]);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ball of points: a crown of radius `r` centred at (x, y, z).
    fn crown(out: &mut Vec<[f64; 3]>, c: [f64; 3], r: f64) {
        for i in 0..12 {
            for j in 0..12 {
                let (t, p) = (
                    i as f64 / 12.0 * std::f64::consts::TAU,
                    j as f64 / 11.0 * std::f64::consts::PI,
                );
                out.push([
                    c[0] + r * p.sin() * t.cos(),
                    c[1] + r * p.sin() * t.sin(),
                    c[2] + r * p.cos(),
                ]);
            }
        }
    }

    #[test]
    fn two_touching_crowns_are_two_trees_and_a_shrub_is_none() {
        let mut pts = Vec::new();
        crown(&mut pts, [0.0, 0.0, 8.0], 3.0);
        crown(&mut pts, [5.5, 0.0, 7.0], 3.0);
        // A shrub: 30 points under a metre high.
        for i in 0..30 {
            pts.push([20.0 + (i % 5) as f64 * 0.2, (i / 5) as f64 * 0.2, 0.5]);
        }
        let trees = find(&pts, |_, _| 0.0, Params::default());
        assert_eq!(
            trees.len(),
            2,
            "{:?}",
            trees.iter().map(|t| t.top).collect::<Vec<_>>()
        );
        assert!((trees[0].top[2] - 11.0).abs() < 0.1);
        // Each tree's points are mostly its own crown's.
        let first = trees[0].points.iter().filter(|&&i| i < 144).count();
        assert!(first as f64 > 0.8 * trees[0].points.len() as f64);
        let m = tree_mesh(&pts, &trees[0], 0.0);
        assert_eq!(m.faces.len(), TRIANGLES_PER_TREE);
        assert_eq!(m.vertices.len(), VERTICES_PER_TREE);
        // The crown is closed (the trunk is an open tube into it) and wraps its points.
        let crown_faces = Mesh {
            vertices: m.vertices.clone(),
            faces: m.faces[..TRIANGLES_PER_TREE - 12].to_vec(),
            density: None,
        };
        let t = crown_faces.topology();
        assert_eq!((t.boundary_edges, t.non_manifold_edges), (0, 0), "{t:?}");
        assert!(
            crown_faces.volume() > 0.3 * 4.19 * 27.0,
            "{}",
            crown_faces.volume()
        );
        let (lo, hi) = m.bounds();
        assert!(lo[2] == 0.0 && (hi[2] - 11.0).abs() < 0.1, "{lo:?} {hi:?}");
    }
}
