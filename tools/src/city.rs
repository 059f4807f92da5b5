//! A synthetic city with an exact surface: gently rolling ground, flat-roofed boxes, gabled
//! houses and L-shaped blocks, sampled like aerial LiDAR (mostly from above, sparse walls,
//! Gaussian noise, a few outliers). Dependency-free so tests can include it by path.
//!
//! The truth is a triangle mesh: a fine ground grid plus each building as roof and walls.

/// Deterministic uniform numbers in [0, 1) (SplitMix64).
pub struct Rng(pub u64);

impl Rng {
    /// Next uniform number.
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}

/// A building footprint `[x0, y0, x1, y1]` with eave height above the ground's highest point
/// under it, and an optional ridge (gabled along x).
#[derive(Clone, Debug)]
pub struct Building {
    /// Footprint.
    pub rect: [f64; 4],
    /// Eave height (absolute z).
    pub eave: f64,
    /// Ridge height (absolute z) for a gabled roof.
    pub ridge: Option<f64>,
}

/// The city.
pub struct City {
    /// Side of the square city (m), from (0, 0).
    pub size: f64,
    /// Buildings (an L-shaped block is two overlapping boxes).
    pub buildings: Vec<Building>,
    /// Lots per side; lot (i, j) holds buildings `lot_first[i*lots+j]..lot_first[i*lots+j+1]`,
    /// all inside the lot, so a point looks only at its own lot's buildings.
    lots: usize,
    lot_first: Vec<usize>,
}

/// Side of a lot (m).
pub const LOT: f64 = 30.0;

/// Ground height: a few metres of relief.
pub fn ground(x: f64, y: f64) -> f64 {
    2.0 * (x / 37.0).sin() * (y / 29.0).cos() + 0.01 * x + 0.5 * (y / 11.0 + x / 17.0).sin()
}

fn ground_grad(x: f64, y: f64) -> [f64; 2] {
    let gx = 2.0 / 37.0 * (x / 37.0).cos() * (y / 29.0).cos()
        + 0.01
        + 0.5 / 17.0 * (y / 11.0 + x / 17.0).cos();
    let gy = -2.0 / 29.0 * (x / 37.0).sin() * (y / 29.0).sin()
        + 0.5 / 11.0 * (y / 11.0 + x / 17.0).cos();
    [gx, gy]
}

impl City {
    /// Lays out a city of `size` m on 30 m lots; kinds and sizes from `seed`.
    pub fn new(seed: u64, size: f64) -> City {
        let mut rng = Rng(seed);
        let mut buildings = Vec::new();
        let lot = LOT;
        let n = (size / lot) as usize;
        let mut lot_first = Vec::with_capacity(n * n + 1);
        for i in 0..n {
            for j in 0..n {
                lot_first.push(buildings.len());
                let (x0, y0) = (i as f64 * lot + 6.0, j as f64 * lot + 6.0);
                let w = 10.0 + 8.0 * rng.uniform();
                let d = 10.0 + 8.0 * rng.uniform();
                let top = |r: [f64; 4]| {
                    let mut m = f64::NEG_INFINITY;
                    for k in 0..=4 {
                        for l in 0..=4 {
                            let x = r[0] + (r[2] - r[0]) * k as f64 / 4.0;
                            let y = r[1] + (r[3] - r[1]) * l as f64 / 4.0;
                            m = m.max(ground(x, y));
                        }
                    }
                    m
                };
                let rect = [x0, y0, x0 + w, y0 + d];
                let h = 6.0 + 14.0 * rng.uniform();
                match (i + 2 * j) % 3 {
                    0 => buildings.push(Building {
                        rect,
                        eave: top(rect) + h,
                        ridge: None,
                    }),
                    1 => {
                        let e = top(rect) + 5.0 + 3.0 * rng.uniform();
                        buildings.push(Building {
                            rect,
                            eave: e,
                            ridge: Some(e + 3.0 + 2.0 * rng.uniform()),
                        })
                    }
                    _ => {
                        let a = [x0, y0, x0 + w, y0 + 6.0];
                        let b = [x0, y0, x0 + 6.0, y0 + d];
                        let e = top(rect) + h;
                        buildings.push(Building {
                            rect: a,
                            eave: e,
                            ridge: None,
                        });
                        buildings.push(Building {
                            rect: b,
                            eave: e,
                            ridge: None,
                        });
                    }
                }
            }
        }
        lot_first.push(buildings.len());
        City {
            size,
            buildings,
            lots: n,
            lot_first,
        }
    }

    /// The buildings (with their indices) of the lot holding (x, y).
    fn lot_buildings(&self, x: f64, y: f64) -> impl Iterator<Item = (usize, &Building)> {
        let (i, j) = ((x / LOT).floor(), (y / LOT).floor());
        let n = self.lots;
        let range = if i >= 0.0 && j >= 0.0 && (i as usize) < n && (j as usize) < n {
            let l = i as usize * n + j as usize;
            self.lot_first[l]..self.lot_first[l + 1]
        } else {
            0..0
        };
        range.map(|k| (k, &self.buildings[k]))
    }

    fn roof(b: &Building, _x: f64, y: f64) -> (f64, [f64; 3]) {
        match b.ridge {
            None => (b.eave, [0.0, 0.0, 1.0]),
            Some(r) => {
                let ym = 0.5 * (b.rect[1] + b.rect[3]);
                let half = 0.5 * (b.rect[3] - b.rect[1]);
                let slope = (r - b.eave) / half;
                let z = r - slope * (y - ym).abs();
                let s = if y < ym { -1.0 } else { 1.0 };
                let l = (1.0 + slope * slope).sqrt();
                (z, [0.0, s * slope / l, 1.0 / l])
            }
        }
    }

    /// The visible surface seen from straight above at (x, y), with its normal.
    pub fn top(&self, x: f64, y: f64) -> ([f64; 3], [f64; 3]) {
        let mut best: Option<(f64, [f64; 3])> = None;
        for (_, b) in self.lot_buildings(x, y) {
            if x >= b.rect[0] && x <= b.rect[2] && y >= b.rect[1] && y <= b.rect[3] {
                let (z, n) = City::roof(b, x, y);
                if best.is_none_or(|(bz, _)| z > bz) {
                    best = Some((z, n));
                }
            }
        }
        match best {
            Some((z, n)) => ([x, y, z], n),
            None => {
                let g = ground_grad(x, y);
                let l = (1.0 + g[0] * g[0] + g[1] * g[1]).sqrt();
                ([x, y, ground(x, y)], [-g[0] / l, -g[1] / l, 1.0 / l])
            }
        }
    }

    fn inside_any(&self, x: f64, y: f64, z: f64, skip: usize) -> bool {
        self.lot_buildings(x, y).any(|(i, b)| {
            i != skip
                && x > b.rect[0]
                && x < b.rect[2]
                && y > b.rect[1]
                && y < b.rect[3]
                && z < City::roof(b, x, y).0
        })
    }

    /// Aerial-like samples: `density` points/m² from above, wall points at `wall_ratio` of that
    /// density, Gaussian noise `sigma` along z, a fraction `outliers` of points scattered up to
    /// 20 m off the surface. Returns (noisy position, exact position, exact normal).
    #[allow(clippy::type_complexity)]
    pub fn sample(
        &self,
        density: f64,
        sigma: f64,
        outliers: f64,
        wall_ratio: f64,
        seed: u64,
    ) -> Vec<([f64; 3], [f64; 3], [f32; 3])> {
        let mut rng = Rng(seed);
        let n = (density * self.size * self.size) as usize;
        let mut out = Vec::with_capacity(n + n / 5);
        for _ in 0..n {
            let (x, y) = (rng.uniform() * self.size, rng.uniform() * self.size);
            let (p, nn) = self.top(x, y);
            let mut q = p;
            q[2] += sigma * rng.normal();
            if rng.uniform() < outliers {
                q[2] += 40.0 * (rng.uniform() - 0.5);
            }
            out.push((q, p, nn.map(|c| c as f32)));
        }
        // Walls: each building's four sides, only where not inside another building.
        for (bi, b) in self.buildings.iter().enumerate() {
            self.wall_samples(bi, b, density * wall_ratio, sigma, &mut rng, |q, p, n| {
                out.push((q, p, n))
            });
        }
        out
    }

    /// Whether the surface seen from above at (x, y) is the ground (no building there).
    pub fn is_ground(&self, x: f64, y: f64) -> bool {
        !self
            .lot_buildings(x, y)
            .any(|(_, b)| x >= b.rect[0] && x <= b.rect[2] && y >= b.rect[1] && y <= b.rect[3])
    }

    /// Buildings (with indices) whose footprint's lower-left corner lies in `[x0, x1) × [y0, y1)`.
    pub fn buildings_starting_in(
        &self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
    ) -> impl Iterator<Item = (usize, &Building)> {
        let n = self.lots;
        let lot = |v: f64| ((v / LOT).floor().max(0.0) as usize).min(n);
        let (i0, i1, j0, j1) = (lot(x0), lot(x1 + LOT), lot(y0), lot(y1 + LOT));
        (i0..i1)
            .flat_map(move |i| (j0..j1).map(move |j| i * n + j))
            .flat_map(move |l| self.lot_first[l]..self.lot_first[l + 1])
            .map(|k| (k, &self.buildings[k]))
            .filter(move |(_, b)| {
                b.rect[0] >= x0 && b.rect[0] < x1 && b.rect[1] >= y0 && b.rect[1] < y1
            })
    }

    /// Wall samples of building `bi` at `density` points/m² of wall, only where not inside
    /// another building, with noise `sigma` across the wall: calls `emit(noisy, exact, normal)`.
    pub fn wall_samples(
        &self,
        bi: usize,
        b: &Building,
        density: f64,
        sigma: f64,
        rng: &mut Rng,
        mut emit: impl FnMut([f64; 3], [f64; 3], [f32; 3]),
    ) {
        let [x0, y0, x1, y1] = b.rect;
        let sides = [
            ([x0, y0], [x1, y0], [0.0, -1.0]),
            ([x1, y0], [x1, y1], [1.0, 0.0]),
            ([x1, y1], [x0, y1], [0.0, 1.0]),
            ([x0, y1], [x0, y0], [-1.0, 0.0]),
        ];
        for (a, c, nrm) in sides {
            let len = ((c[0] - a[0]).powi(2) + (c[1] - a[1]).powi(2)).sqrt();
            let m = (density * len * (b.eave - ground(a[0], a[1]))).max(0.0) as usize;
            for _ in 0..m {
                let t = rng.uniform();
                let (x, y) = (a[0] + t * (c[0] - a[0]), a[1] + t * (c[1] - a[1]));
                let g = ground(x, y);
                let top = City::roof(b, x, y).0;
                let z = g + rng.uniform() * (top - g);
                if self.inside_any(x + 0.01 * nrm[0], y + 0.01 * nrm[1], z, bi) {
                    continue;
                }
                let p = [x, y, z];
                let mut q = p;
                q[0] += sigma * rng.normal() * nrm[0];
                q[1] += sigma * rng.normal() * nrm[1];
                emit(q, p, [nrm[0] as f32, nrm[1] as f32, 0.0]);
            }
        }
    }

    /// The exact surface as triangles: ground grid at `step` m (continued under buildings) and
    /// every building's roof and walls down to 2 m below the ground.
    pub fn truth(&self, step: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        self.truth_window([0.0, 0.0, self.size, self.size], step)
    }

    /// The exact surface over `[x0, y0, x1, y1]` (ends rounded to the `step` grid): the
    /// ground there and every building that overlaps it, whole.
    pub fn truth_window(&self, win: [f64; 4], step: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut v = Vec::new();
        let mut f = Vec::new();
        let (i0, j0) = (
            (win[0] / step).round() as i64,
            (win[1] / step).round() as i64,
        );
        let nx = ((win[2] / step).round() as i64 - i0).max(0) as u32;
        let ny = ((win[3] / step).round() as i64 - j0).max(0) as u32;
        for j in 0..=ny {
            for i in 0..=nx {
                let x = (i0 + i64::from(i)) as f64 * step;
                let y = (j0 + i64::from(j)) as f64 * step;
                v.push([x, y, ground(x, y)]);
            }
        }
        for j in 0..ny {
            for i in 0..nx {
                let a = j * (nx + 1) + i;
                f.push([a, a + 1, a + nx + 2]);
                f.push([a, a + nx + 2, a + nx + 1]);
            }
        }
        let overlaps =
            |r: &[f64; 4]| r[0] < win[2] && r[2] > win[0] && r[1] < win[3] && r[3] > win[1];
        for b in self.buildings.iter().filter(|b| overlaps(&b.rect)) {
            let [x0, y0, x1, y1] = b.rect;
            let base = ground(x0, y0)
                .min(ground(x1, y0))
                .min(ground(x1, y1))
                .min(ground(x0, y1))
                - 2.0;
            fn quad(v: &mut Vec<[f64; 3]>, f: &mut Vec<[u32; 3]>, p: [[f64; 3]; 4]) {
                let k = v.len() as u32;
                v.extend_from_slice(&p);
                f.push([k, k + 1, k + 2]);
                f.push([k, k + 2, k + 3]);
            }
            let ym = 0.5 * (y0 + y1);
            match b.ridge {
                None => quad(
                    &mut v,
                    &mut f,
                    [
                        [x0, y0, b.eave],
                        [x1, y0, b.eave],
                        [x1, y1, b.eave],
                        [x0, y1, b.eave],
                    ],
                ),
                Some(r) => {
                    quad(
                        &mut v,
                        &mut f,
                        [[x0, y0, b.eave], [x1, y0, b.eave], [x1, ym, r], [x0, ym, r]],
                    );
                    quad(
                        &mut v,
                        &mut f,
                        [[x0, ym, r], [x1, ym, r], [x1, y1, b.eave], [x0, y1, b.eave]],
                    );
                    for x in [x0, x1] {
                        let k = v.len() as u32;
                        v.extend_from_slice(&[[x, y0, b.eave], [x, ym, r], [x, y1, b.eave]]);
                        f.push([k, k + 1, k + 2]);
                    }
                }
            }
            quad(
                &mut v,
                &mut f,
                [
                    [x0, y0, base],
                    [x1, y0, base],
                    [x1, y0, b.eave],
                    [x0, y0, b.eave],
                ],
            );
            quad(
                &mut v,
                &mut f,
                [
                    [x1, y1, base],
                    [x0, y1, base],
                    [x0, y1, b.eave],
                    [x1, y1, b.eave],
                ],
            );
            quad(
                &mut v,
                &mut f,
                [
                    [x0, y1, base],
                    [x0, y0, base],
                    [x0, y0, b.eave],
                    [x0, y1, b.eave],
                ],
            );
            quad(
                &mut v,
                &mut f,
                [
                    [x1, y0, base],
                    [x1, y1, base],
                    [x1, y1, b.eave],
                    [x1, y0, b.eave],
                ],
            );
        }
        (v, f)
    }
}

/// Adds a rectangle `o + a·u + b·v` (a, b in 0..1) split into `nu × nv` quads of two
/// triangles each, facing `u × v`, to a triangle list.
pub fn quads(
    vertices: &mut Vec<[f64; 3]>,
    faces: &mut Vec<[u32; 3]>,
    o: [f64; 3],
    u: [f64; 3],
    v: [f64; 3],
    nu: usize,
    nv: usize,
) {
    let base = vertices.len() as u32;
    for j in 0..=nv {
        for i in 0..=nu {
            let (a, b) = (i as f64 / nu as f64, j as f64 / nv as f64);
            vertices.push(std::array::from_fn(|k| o[k] + a * u[k] + b * v[k]));
        }
    }
    let w = nu as u32 + 1;
    for j in 0..nv as u32 {
        for i in 0..nu as u32 {
            let p = base + j * w + i;
            faces.push([p, p + 1, p + w + 1]);
            faces.push([p, p + w + 1, p + w]);
        }
    }
}

/// Adds a box's roof and four walls (no floor: it stands on the ground) to a triangle list:
/// corner `(x, y, 0)`, `size` = (width, depth, height), `cells` quads along each, facing out.
pub fn box_surface(
    vertices: &mut Vec<[f64; 3]>,
    faces: &mut Vec<[u32; 3]>,
    corner: [f64; 2],
    size: [f64; 3],
    cells: [usize; 3],
) {
    let ([x, y], [w, d, h], [nw, nd, nh]) = (corner, size, cells);
    let (v, f) = (vertices, faces);
    quads(v, f, [x, y, h], [w, 0.0, 0.0], [0.0, d, 0.0], nw, nd);
    quads(v, f, [x, y, 0.0], [w, 0.0, 0.0], [0.0, 0.0, h], nw, nh);
    quads(v, f, [x + w, y, 0.0], [0.0, d, 0.0], [0.0, 0.0, h], nd, nh);
    quads(
        v,
        f,
        [x + w, y + d, 0.0],
        [-w, 0.0, 0.0],
        [0.0, 0.0, h],
        nw,
        nh,
    );
    quads(v, f, [x, y + d, 0.0], [0.0, -d, 0.0], [0.0, 0.0, h], nd, nh);
}
