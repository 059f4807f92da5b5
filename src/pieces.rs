//! Connected pieces of a tiled surface, judged whole across tile borders.
//!
//! A tile's mesh is cut by its borders, so a piece of the city (the main surface, a floating
//! balloon) is known only once the tiles' pieces are joined where they share border vertices;
//! the stitched tiles' border vertices are bit-identical on both sides (see `crate::seams`),
//! so the join is on exact positions. Each tile contributes a small summary ([`Piece`] per
//! local piece); [`join`] joins them and [`decide`] keeps the largest piece and any other that
//! is mostly supported by data and either rests on the largest or is large; one that hangs in
//! the air must also be supported by points of a surface class (a bridge deck, a roof), not by
//! clutter alone (the rule for unclassified points: on the surface only where they lie
//! near it). Everything else — pieces of clutter, bubbles, sheets the solver closed over
//! nothing, a tree's crown whose flat-looking returns passed the planar rule — goes.

use crate::mesh::{Mesh, UnionFind};
use std::collections::HashMap;

/// A position as an exact key (the bits of its coordinates).
pub type PositionKey = [u64; 3];

/// The key of a position.
pub fn key(p: &[f64; 3]) -> PositionKey {
    // +0.0 and -0.0 are one position.
    p.map(|c| (c + 0.0).to_bits())
}

/// Labels each face with its piece (faces sharing a vertex or an equal position are one
/// piece); labels are `0..count` in the order of each piece's first face.
pub fn label(mesh: &Mesh) -> (Vec<u32>, usize) {
    let mut uf = UnionFind::new(mesh.vertices.len());
    let mut first: HashMap<PositionKey, u32> = HashMap::with_capacity(mesh.vertices.len());
    for (i, v) in mesh.vertices.iter().enumerate() {
        let j = *first.entry(key(v)).or_insert(i as u32);
        uf.union(i as u32, j);
    }
    for f in &mesh.faces {
        uf.union(f[0], f[1]);
        uf.union(f[0], f[2]);
    }
    let mut ids: HashMap<u32, u32> = HashMap::new();
    let labels = mesh
        .faces
        .iter()
        .map(|f| {
            let r = uf.find(f[0]);
            let n = ids.len() as u32;
            *ids.entry(r).or_insert(n)
        })
        .collect();
    (labels, ids.len())
}

/// One tile's piece, as [`judge`] needs it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Piece {
    /// Faces.
    pub faces: usize,
    /// Area (m²).
    pub area: f64,
    /// Area near data (m²): each face's area times the share of its vertices near a point.
    pub supported: f64,
    /// Area near points of a surface class, or of an unclassified source (m²), likewise.
    #[serde(default)]
    pub class_supported: f64,
    /// Its vertices on the tile border, as position keys (sorted, unique).
    pub border: Vec<PositionKey>,
}

/// The pieces of one tile's mesh. `on_border` tells a tile-border vertex; `near_data` says per
/// vertex whether a surface point lies near it, `near_class` whether one of a surface class
/// (or of an unclassified source) does.
pub fn summarize(
    mesh: &Mesh,
    labels: &[u32],
    count: usize,
    on_border: impl Fn(&[f64; 3]) -> bool,
    near_data: &[bool],
    near_class: &[bool],
) -> Vec<Piece> {
    let mut out = vec![Piece::default(); count];
    for (f, &l) in mesh.faces.iter().zip(labels) {
        let p = &mut out[l as usize];
        let a = mesh.face_area(f);
        p.faces += 1;
        p.area += a;
        let share = |near: &[bool]| f.iter().filter(|&&v| near[v as usize]).count() as f64 / 3.0;
        p.supported += a * share(near_data);
        p.class_supported += a * share(near_class);
        for &v in f {
            let x = &mesh.vertices[v as usize];
            if on_border(x) {
                p.border.push(key(x));
            }
        }
    }
    for p in &mut out {
        p.border.sort_unstable();
        p.border.dedup();
    }
    out
}

/// What [`decide`] keeps besides the largest piece.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rule {
    /// Least area (m²) of a kept piece that does not rest on the largest.
    pub min_area: f64,
    /// Least share of a kept piece's area near data (and, for one that hangs in the air, near
    /// points of a surface class).
    pub min_support: f64,
}

/// The tiles' pieces joined into the city's.
#[derive(Clone, Debug, PartialEq)]
pub struct Joined {
    /// Per tile, per local piece: its city piece (`0..pieces`, in order of first appearance).
    pub city: Vec<Vec<u32>>,
    /// Per city piece: area (m²).
    pub area: Vec<f64>,
    /// Per city piece: area near data (m²).
    pub supported: Vec<f64>,
    /// Per city piece: area near points of a surface class or an unclassified source (m²).
    pub class_supported: Vec<f64>,
    /// Per city piece: faces.
    pub faces: Vec<usize>,
    /// The largest city piece by area (ties to the first); none without pieces.
    pub largest: Option<u32>,
}

impl Joined {
    /// Number of city pieces.
    pub fn pieces(&self) -> usize {
        self.area.len()
    }

    /// Per tile, per local piece: whether it is the largest city piece.
    pub fn main(&self) -> Vec<Vec<bool>> {
        self.city
            .iter()
            .map(|t| t.iter().map(|&c| Some(c) == self.largest).collect())
            .collect()
    }
}

/// Joins the tiles' pieces on shared border positions. Only the tiles' order (the caller's,
/// e.g. by key) numbers the city pieces and breaks ties, never the order of work.
pub fn join(tiles: &[Vec<Piece>]) -> Joined {
    let offsets: Vec<usize> = tiles
        .iter()
        .scan(0, |o, t| {
            let start = *o;
            *o += t.len();
            Some(start)
        })
        .collect();
    let total: usize = tiles.iter().map(Vec::len).sum();
    let mut uf = UnionFind::new(total);
    let mut seen: HashMap<PositionKey, u32> = HashMap::new();
    for (t, pieces) in tiles.iter().enumerate() {
        for (p, piece) in pieces.iter().enumerate() {
            let id = (offsets[t] + p) as u32;
            for k in &piece.border {
                match seen.get(k) {
                    Some(&other) => uf.union(id, other),
                    None => {
                        seen.insert(*k, id);
                    }
                }
            }
        }
    }
    let mut number: HashMap<u32, u32> = HashMap::new();
    let mut out = Joined {
        city: Vec::with_capacity(tiles.len()),
        area: Vec::new(),
        supported: Vec::new(),
        class_supported: Vec::new(),
        faces: Vec::new(),
        largest: None,
    };
    for (t, pieces) in tiles.iter().enumerate() {
        let mut ids = Vec::with_capacity(pieces.len());
        for (p, piece) in pieces.iter().enumerate() {
            let r = uf.find((offsets[t] + p) as u32);
            let n = number.len() as u32;
            let c = *number.entry(r).or_insert(n);
            if c as usize == out.area.len() {
                out.area.push(0.0);
                out.supported.push(0.0);
                out.class_supported.push(0.0);
                out.faces.push(0);
            }
            out.area[c as usize] += piece.area;
            out.supported[c as usize] += piece.supported;
            out.class_supported[c as usize] += piece.class_supported;
            out.faces[c as usize] += piece.faces;
            ids.push(c);
        }
        out.city.push(ids);
    }
    out.largest = (0..out.area.len() as u32).fold(None, |best, c| match best {
        Some(b) if out.area[b as usize] >= out.area[c as usize] => Some(b),
        _ => Some(c),
    });
    out
}

/// What [`decide`] kept.
#[derive(Clone, Debug, PartialEq)]
pub struct Judgement {
    /// Per tile, per local piece: whether it is kept.
    pub keep: Vec<Vec<bool>>,
    /// Pieces of the city (joined across tiles).
    pub pieces: usize,
    /// Of those, removed.
    pub removed: usize,
    /// Faces removed.
    pub removed_faces: usize,
}

/// Keeps the largest city piece and every other that is mostly near data (`rule.min_support`
/// of its area) and either rests on the largest (`floating[c]` false: its lowest point at most
/// a metre above the largest beneath it, as a chimney on a roof) or is at least
/// `rule.min_area` large; a piece that hangs in the air (`in_air[c]`: [`floating`] with the
/// surface beside it) must also have `rule.min_support` of its area near points of a surface
/// class.
pub fn decide(j: &Joined, floating: &[bool], in_air: &[bool], rule: Rule) -> Judgement {
    let kept = |c: u32| {
        let c = c as usize;
        let share = |a: f64| a >= rule.min_support * j.area[c];
        Some(c as u32) == j.largest
            || (share(j.supported[c])
                && (!floating[c] || j.area[c] >= rule.min_area)
                && (!in_air[c] || share(j.class_supported[c])))
    };
    let removed: Vec<usize> = (0..j.pieces()).filter(|&c| !kept(c as u32)).collect();
    Judgement {
        keep: j
            .city
            .iter()
            .map(|t| t.iter().map(|&c| kept(c)).collect())
            .collect(),
        pieces: j.pieces(),
        removed: removed.len(),
        removed_faces: removed.iter().map(|&c| j.faces[c]).sum(),
    }
}

/// Per city piece: whether it floats, from each tile's [`heights_above`] (per local piece;
/// the city piece's lowest point over its fragments decides), by the height above the main
/// surface beneath it or, with `beside`, by [`Lowest::beside`].
pub fn floating(j: &Joined, heights: &[Vec<Option<Lowest>>], beside: bool) -> Vec<bool> {
    let mut lowest: Vec<Option<Lowest>> = vec![None; j.pieces()];
    for (tile, city) in heights.iter().zip(&j.city) {
        for (h, &c) in tile.iter().zip(city) {
            if let Some(h) = h {
                let e = &mut lowest[c as usize];
                if e.is_none_or(|l| h.point[2] < l.point[2]) {
                    *e = Some(*h);
                }
            }
        }
    }
    lowest
        .iter()
        .map(|l| l.is_none_or(|l| if beside { l.beside } else { l.under } > FLOATING))
        .collect()
}

/// A piece's lowest vertex and its heights (m) above the main surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lowest {
    /// The vertex.
    pub point: [f64; 3],
    /// Its height above the main surface beneath it (infinite with none beneath).
    pub under: f64,
    /// `under`, or where no main surface lies beneath, its height above the main surface
    /// beside it (see [`heights_above`]).
    pub beside: f64,
}

/// Height (m) above the largest piece beyond which a piece floats.
pub const FLOATING: f64 = 1.0;

/// Horizontal reach (m) of the main surface beside a piece's lowest point where none lies
/// under it (see [`heights_above`]).
pub const BESIDE: f64 = 2.0;

/// Each piece's lowest vertex and its heights above the main surface (0 for a main piece).
/// [`Lowest::under`]: above the highest triangle of a piece with `main[label]` under that
/// point, at most `slack` above it; infinite where none lies under it. [`Lowest::beside`]:
/// the same, but where no main triangle lies under the point, the main surface within
/// [`BESIDE`] of it decides (a piece standing in a hole of the main surface, such as a shed, a
/// courtyard or a shell under a roof): its highest vertex at most `slack` above the point, else
/// 0 when all of it is higher (the piece lies under the main surface), else, with no main
/// surface near, infinite. A piece more than a metre above is *floating*: by `under`, a small
/// piece that does not rest on the main surface (hidden shells included) goes; by `beside`, it
/// hangs in the air (what `eval` counts).
pub fn heights_above(
    mesh: &Mesh,
    labels: &[u32],
    main: &[bool],
    slack: f64,
) -> Vec<Option<Lowest>> {
    let count = main.len();
    let mut lowest: Vec<Option<[f64; 3]>> = vec![None; count];
    for (f, &l) in mesh.faces.iter().zip(labels) {
        for &v in f {
            let p = mesh.vertices[v as usize];
            let e = &mut lowest[l as usize];
            if e.is_none_or(|q| p[2] < q[2]) {
                *e = Some(p);
            }
        }
    }
    // The main piece's triangles in an xy grid of 2 m cells.
    const CELL: f64 = 2.0;
    let mut grid: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
    for (i, (f, &l)) in mesh.faces.iter().zip(labels).enumerate() {
        if !main[l as usize] {
            continue;
        }
        let t = f.map(|v| mesh.vertices[v as usize]);
        let lo = |a: usize| (t[0][a].min(t[1][a]).min(t[2][a]) / CELL).floor() as i64;
        let hi = |a: usize| (t[0][a].max(t[1][a]).max(t[2][a]) / CELL).floor() as i64;
        for x in lo(0)..=hi(0) {
            for y in lo(1)..=hi(1) {
                grid.entry((x, y)).or_default().push(i as u32);
            }
        }
    }
    lowest
        .iter()
        .enumerate()
        .map(|(l, p)| {
            let p = (*p)?;
            if main[l] {
                return Some(Lowest {
                    point: p,
                    under: 0.0,
                    beside: 0.0,
                });
            }
            let cell = ((p[0] / CELL).floor() as i64, (p[1] / CELL).floor() as i64);
            let below = grid
                .get(&cell)
                .into_iter()
                .flatten()
                .filter_map(|&i| {
                    let t = mesh.faces[i as usize].map(|v| mesh.vertices[v as usize]);
                    height_at(&t, p[0], p[1])
                })
                .filter(|&z| z <= p[2] + slack)
                .fold(f64::NEG_INFINITY, f64::max);
            let under = p[2] - below;
            let beside = if below.is_finite() {
                under
            } else {
                height_beside(mesh, &grid, CELL, p, slack)
            };
            Some(Lowest {
                point: p,
                under,
                beside,
            })
        })
        .collect()
}

/// The height of `p` above the main surface beside it, where none lies under it (see
/// [`heights_above`]): `grid` holds the main triangles by `cell`.
fn height_beside(
    mesh: &Mesh,
    grid: &HashMap<(i64, i64), Vec<u32>>,
    cell: f64,
    p: [f64; 3],
    slack: f64,
) -> f64 {
    let reach = (BESIDE / cell).ceil() as i64;
    let (cx, cy) = ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    let mut near = false;
    let mut below = f64::NEG_INFINITY;
    for x in cx - reach..=cx + reach {
        for y in cy - reach..=cy + reach {
            for &i in grid.get(&(x, y)).into_iter().flatten() {
                for &v in &mesh.faces[i as usize] {
                    let q = mesh.vertices[v as usize];
                    if (q[0] - p[0]).hypot(q[1] - p[1]) > BESIDE {
                        continue;
                    }
                    near = true;
                    if q[2] <= p[2] + slack {
                        below = below.max(q[2]);
                    }
                }
            }
        }
    }
    if below.is_finite() {
        p[2] - below
    } else if near {
        0.0
    } else {
        f64::INFINITY
    }
}

/// The height of triangle `t` at `(x, y)`, if its xy projection holds the point.
fn height_at(t: &[[f64; 3]; 3], x: f64, y: f64) -> Option<f64> {
    let d = (t[1][1] - t[2][1]) * (t[0][0] - t[2][0]) + (t[2][0] - t[1][0]) * (t[0][1] - t[2][1]);
    if d.abs() < 1e-12 {
        return None;
    }
    let a = ((t[1][1] - t[2][1]) * (x - t[2][0]) + (t[2][0] - t[1][0]) * (y - t[2][1])) / d;
    let b = ((t[2][1] - t[0][1]) * (x - t[2][0]) + (t[0][0] - t[2][0]) * (y - t[2][1])) / d;
    let c = 1.0 - a - b;
    let eps = -1e-9;
    (a >= eps && b >= eps && c >= eps).then(|| a * t[0][2] + b * t[1][2] + c * t[2][2])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square of two faces at height `z`, offset by `x`.
    fn square(m: &mut Mesh, x: f64, y: f64, z: f64, side: f64) {
        let b = m.vertices.len() as u32;
        for (dx, dy) in [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)] {
            m.vertices.push([x + dx, y + dy, z]);
        }
        m.faces.push([b, b + 1, b + 2]);
        m.faces.push([b, b + 2, b + 3]);
    }

    #[test]
    fn a_piece_in_a_hole_of_the_main_surface_is_judged_by_the_surface_beside_it() {
        // Main: ground either side of a 2 m gap (x 4..6) at z = 0, and a small roof at z = 10.
        let mut m = Mesh::default();
        square(&mut m, 0.0, 0.0, 0.0, 4.0);
        square(&mut m, 6.0, 0.0, 0.0, 4.0);
        square(&mut m, 24.0, 24.0, 10.0, 2.0);
        let main_faces = m.faces.len();
        // In the gap at ground level, in the gap 3 m up, under the roof, and far from all.
        square(&mut m, 4.5, 1.5, 0.2, 1.0);
        square(&mut m, 4.5, 1.5, 3.0, 1.0);
        square(&mut m, 24.5, 24.5, 0.0, 1.0);
        square(&mut m, 60.0, 60.0, 0.0, 1.0);
        let (labels, n) = label(&m);
        let mut main = vec![false; n];
        for &l in &labels[..main_faces] {
            main[l as usize] = true;
        }
        let all = heights_above(&m, &labels, &main, 0.01);
        let lowest: Vec<Lowest> = (main_faces..m.faces.len())
            .step_by(2)
            .map(|f| all[labels[f] as usize].unwrap())
            .collect();
        let h: Vec<f64> = lowest.iter().map(|l| l.beside).collect();
        // Nothing lies under any of them.
        assert!(lowest.iter().all(|l| l.under.is_infinite()), "{lowest:?}");
        assert!((h[0] - 0.2).abs() < 1e-9, "{h:?}");
        assert!((h[1] - 3.0).abs() < 1e-9, "{h:?}");
        assert_eq!(h[2], 0.0, "{h:?}");
        assert!(h[3].is_infinite(), "{h:?}");
        // So the ground-level piece does not float and the raised one does.
        assert!(h[0] <= FLOATING && h[1] > FLOATING);
    }

    #[test]
    fn pieces_join_across_tiles_and_small_floating_ones_go() {
        // Two tiles split at x = 10: the ground crosses the border (one city piece), a small
        // blob floats in tile a, and a large supported roof stands alone in tile b.
        let mut a = Mesh::default();
        square(&mut a, 0.0, 0.0, 0.0, 10.0);
        square(&mut a, 3.0, 3.0, 5.0, 1.0);
        let mut b = Mesh::default();
        square(&mut b, 10.0, 0.0, 0.0, 10.0);
        square(&mut b, 12.0, 2.0, 8.0, 6.0);
        let on_border = |p: &[f64; 3]| p[0] == 10.0;
        let sum = |m: &Mesh| {
            let (l, n) = label(m);
            let near = vec![true; m.vertices.len()];
            summarize(m, &l, n, on_border, &near, &near)
        };
        let tiles = vec![sum(&a), sum(&b)];
        assert_eq!(tiles[0].len(), 2);
        let rule = Rule {
            min_area: 20.0,
            min_support: 0.5,
        };
        let judge = |tiles: &[Vec<Piece>], meshes: [&Mesh; 2]| {
            let j = join(tiles);
            let main = j.main();
            let h: Vec<_> = meshes
                .iter()
                .zip(&main)
                .map(|(m, main)| heights_above(m, &label(m).0, main, 0.01))
                .collect();
            decide(&j, &floating(&j, &h, false), &floating(&j, &h, true), rule)
        };
        let j = judge(&tiles, [&a, &b]);
        assert_eq!(j.pieces, 3, "the ground is one piece across the border");
        assert_eq!(j.keep, vec![vec![true, false], vec![true, true]]);
        assert_eq!((j.removed, j.removed_faces), (1, 2));
        // Unsupported, the roof goes too.
        let (l, n) = label(&b);
        let mut near = vec![true; b.vertices.len()];
        near[4..].iter_mut().for_each(|v| *v = false);
        let tiles = vec![sum(&a), summarize(&b, &l, n, on_border, &near, &near)];
        assert_eq!(judge(&tiles, [&a, &b]).keep[1], vec![true, false]);
        // Near data, but of clutter alone (a crown's flat-looking returns), the roof that hangs
        // in the air goes as well.
        let all = vec![true; b.vertices.len()];
        let clutter = vec![sum(&a), summarize(&b, &l, n, on_border, &all, &near)];
        assert_eq!(judge(&clutter, [&a, &b]).keep[1], vec![true, false]);
        // In either order of the tiles, the same pieces go.
        let swapped = judge(&[tiles[1].clone(), tiles[0].clone()], [&b, &a]);
        assert_eq!(swapped.keep, vec![vec![true, false], vec![true, false]]);
        // A small piece resting on the ground (half a metre up: a kerb, a chimney on a roof)
        // stays.
        let mut c = a.clone();
        c.vertices[4..].iter_mut().for_each(|v| v[2] = 0.5);
        assert_eq!(
            judge(&[sum(&c), sum(&b)], [&c, &b]).keep[0],
            vec![true, true]
        );
    }

    #[test]
    fn equal_positions_join_and_heights_above_the_main_piece() {
        let mut m = Mesh::default();
        square(&mut m, 0.0, 0.0, 0.0, 10.0);
        // A copy of one ground corner (a tile union's duplicate) joins the ground.
        m.vertices.push([10.0, 10.0, 0.0]);
        m.vertices.push([11.0, 10.0, 0.0]);
        m.vertices.push([11.0, 11.0, 0.0]);
        m.faces.push([4, 5, 6]);
        square(&mut m, 2.0, 2.0, 3.0, 1.0);
        let (labels, n) = label(&m);
        assert_eq!(n, 2);
        assert_eq!(labels, vec![0, 0, 0, 1, 1]);
        let h = heights_above(&m, &labels, &[true, false], 0.01);
        assert_eq!(
            h[0],
            Some(Lowest {
                point: [0.0, 0.0, 0.0],
                under: 0.0,
                beside: 0.0
            })
        );
        assert_eq!(h[1].unwrap().point, [2.0, 2.0, 3.0]);
        assert!((h[1].unwrap().under - 3.0).abs() < 1e-12, "{h:?}");
        assert_eq!(h[1].unwrap().beside, h[1].unwrap().under);
        let h = heights_above(&m, &labels, &[false, false], 0.01);
        assert_eq!(h[1].unwrap().under, f64::INFINITY);
    }
}
