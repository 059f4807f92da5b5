//! Colour levelling: views taken at different times (sun, exposure, white balance) disagree on
//! the colour of the same surface, which shows as seams between charts. Each view gets a gain
//! and an offset per channel, `c' = g·c + o`, chosen so that views agree on the faces they see
//! together:
//!
//! `min Σ_faces Σ_{i<j seeing it} w (g_i c_i + o_i − g_j c_j − o_j)² + λ Σ_i n_i ((g_i − 1)² + (o_i/255)²)`,
//!
//! with `c_i` the colour of the face's centroid in view `i`, subject to a mean gain of 1 and a
//! mean offset of 0 over the views (without a gauge every gain could shrink to zero and every
//! view agree on black). The second term keeps views that share few faces near identity. The normal equations are a small dense system (two unknowns per view
//! and channel). Pairs that disagree far beyond the rest (occlusion the depth test missed, an
//! edge of the texture landing on the centroid in one view only) are down-weighted by a few
//! rounds of Huber reweighting.

use super::camera::View;
use super::pixels::bilinear;
use crate::mesh::Mesh;

/// One view's correction, per channel (red, green, blue).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Level {
    /// Gain.
    pub gain: [f64; 3],
    /// Offset (8-bit levels).
    pub offset: [f64; 3],
}

impl Default for Level {
    fn default() -> Level {
        Level {
            gain: [1.0; 3],
            offset: [0.0; 3],
        }
    }
}

impl Level {
    /// Applies the correction to one colour.
    pub fn apply(&self, c: [u8; 3]) -> [u8; 3] {
        std::array::from_fn(|k| {
            (self.gain[k] * f64::from(c[k]) + self.offset[k])
                .round()
                .clamp(0.0, 255.0) as u8
        })
    }
}

/// Levelling settings.
#[derive(Clone, Copy, Debug)]
pub struct LevelOptions {
    /// Weight of the pull towards identity, per observation of a view (λ above).
    pub regularisation: f64,
    /// Huber threshold (8-bit levels): pairs differing by more count linearly.
    pub huber: f64,
    /// Reweighting rounds.
    pub rounds: usize,
    /// Faces to sample at most (evenly, by index): a handful of unknowns per view needs far
    /// fewer than a tile has, and each face costs its views' pairs.
    pub max_faces: usize,
}

impl Default for LevelOptions {
    fn default() -> LevelOptions {
        LevelOptions {
            regularisation: 0.01,
            huber: 20.0,
            rounds: 4,
            max_faces: 50_000,
        }
    }
}

/// Estimates a correction per view from the faces several views see (`candidates`, from
/// [`super::views::candidates`]) and the images.
pub fn estimate_levels(
    mesh: &Mesh,
    views: &[View],
    images: &[image::RgbImage],
    candidates: &[Vec<(u32, f64)>],
    opts: &LevelOptions,
) -> Vec<Level> {
    let nv = views.len();
    // Observations: per face seen by two or more views, (view, colour) at the centroid.
    let mut obs: Vec<Vec<(usize, [f64; 3])>> = Vec::new();
    let mut seen = vec![0usize; nv];
    let shared = candidates.iter().filter(|c| c.len() >= 2).count();
    let stride = shared.div_ceil(opts.max_faces.max(1)).max(1);
    let sampled = mesh
        .faces
        .iter()
        .zip(candidates)
        .filter(|(_, c)| c.len() >= 2)
        .step_by(stride);
    for (f, c) in sampled {
        let g: [f64; 3] = std::array::from_fn(|k| {
            f.iter().map(|&v| mesh.vertices[v as usize][k]).sum::<f64>() / 3.0
        });
        let o: Vec<(usize, [f64; 3])> = c
            .iter()
            .filter_map(|&(vi, _)| {
                let v = &views[vi as usize];
                let p = v.camera.model.project(v.pose.to_camera(g))?;
                let px = bilinear(&images[vi as usize], p[0], p[1]);
                Some((vi as usize, px.0.map(f64::from)))
            })
            .collect();
        if o.len() >= 2 {
            for &(vi, _) in &o {
                seen[vi] += 1;
            }
            obs.push(o);
        }
    }
    let mut out = vec![Level::default(); nv];
    for ch in 0..3 {
        // Unknowns: g_0, o_0, g_1, o_1, …; offsets in units of 255 to balance the system.
        let n = 2 * nv;
        let mut weights: Vec<Vec<f64>> = obs.iter().map(|o| vec![1.0; o.len() * o.len()]).collect();
        let mut x = vec![0.0; n];
        for round in 0..opts.rounds.max(1) {
            let mut a = vec![0.0; n * n];
            let mut b = vec![0.0; n];
            for i in 0..nv {
                let r = opts.regularisation * seen[i].max(1) as f64;
                a[(2 * i) * n + 2 * i] += r;
                b[2 * i] += r; // towards gain 1
                a[(2 * i + 1) * n + 2 * i + 1] += r; // towards offset 0
            }
            // The gauge, μ ((Σ g_i − N)² + (Σ o_i)²) with μ large: the mean gain is 1 and the
            // mean offset 0 (otherwise all gains shrinking to zero would make every view agree).
            let mu = 10.0 * obs.len().max(1) as f64;
            for i in 0..nv {
                for j in 0..nv {
                    a[(2 * i) * n + 2 * j] += mu;
                    a[(2 * i + 1) * n + 2 * j + 1] += mu;
                }
                b[2 * i] += mu * nv as f64;
            }
            for (o, w) in obs.iter().zip(&weights) {
                for (p, &(i, ci)) in o.iter().enumerate() {
                    for (q, &(j, cj)) in o.iter().enumerate().skip(p + 1) {
                        let wt = w[p * o.len() + q];
                        // Residual r = g_i c_i + o_i − g_j c_j − o_j, linear in the unknowns.
                        let coef = [
                            (2 * i, ci[ch] / 255.0),
                            (2 * i + 1, 1.0),
                            (2 * j, -cj[ch] / 255.0),
                            (2 * j + 1, -1.0),
                        ];
                        for &(u, cu) in &coef {
                            for &(v, cv) in &coef {
                                a[u * n + v] += wt * cu * cv;
                            }
                        }
                    }
                }
            }
            x = solve_dense(a, b, n);
            if round + 1 == opts.rounds.max(1) {
                break;
            }
            // Huber weights from the current residuals.
            for (o, w) in obs.iter().zip(weights.iter_mut()) {
                for (p, &(i, ci)) in o.iter().enumerate() {
                    for (q, &(j, cj)) in o.iter().enumerate().skip(p + 1) {
                        let r = 255.0
                            * (x[2 * i] * ci[ch] / 255.0 + x[2 * i + 1]
                                - x[2 * j] * cj[ch] / 255.0
                                - x[2 * j + 1])
                                .abs();
                        w[p * o.len() + q] = if r <= opts.huber { 1.0 } else { opts.huber / r };
                    }
                }
            }
        }
        for (i, l) in out.iter_mut().enumerate() {
            l.gain[ch] = x[2 * i];
            l.offset[ch] = 255.0 * x[2 * i + 1];
        }
    }
    out
}

/// Solves the symmetric positive definite `a x = b` (row-major `n × n`) by Gaussian
/// elimination with partial pivoting.
fn solve_dense(mut a: Vec<f64>, mut b: Vec<f64>, n: usize) -> Vec<f64> {
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&r, &s| a[r * n + col].abs().total_cmp(&a[s * n + col].abs()))
            .expect("rows");
        if piv != col {
            for k in 0..n {
                a.swap(col * n + k, piv * n + k);
            }
            b.swap(col, piv);
        }
        let d = a[col * n + col];
        if d.abs() < 1e-300 {
            continue;
        }
        for r in col + 1..n {
            let f = a[r * n + col] / d;
            if f == 0.0 {
                continue;
            }
            for k in col..n {
                a[r * n + k] -= f * a[col * n + k];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for col in (0..n).rev() {
        let s: f64 = (col + 1..n).map(|k| a[col * n + k] * x[k]).sum();
        let d = a[col * n + col];
        x[col] = if d.abs() < 1e-300 {
            0.0
        } else {
            (b[col] - s) / d
        };
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_solve() {
        let a = vec![4.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 2.0];
        let x = solve_dense(a.clone(), vec![1.0, 2.0, 3.0], 3);
        for r in 0..3 {
            let s: f64 = (0..3).map(|k| a[r * 3 + k] * x[k]).sum();
            assert!((s - [1.0, 2.0, 3.0][r]).abs() < 1e-12);
        }
    }

    #[test]
    fn level_applies_and_clamps() {
        let l = Level {
            gain: [2.0, 1.0, 0.5],
            offset: [10.0, -20.0, 0.0],
        };
        assert_eq!(l.apply([100, 10, 255]), [210, 0, 128]);
        assert_eq!(Level::default().apply([1, 2, 3]), [1, 2, 3]);
    }
}
