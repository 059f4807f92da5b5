//! Placing a COLMAP model in the working CRS: a similarity `X_world = s · R · X_model + t`,
//! given, or estimated from control points (at least three, not collinear) by Horn's
//! closed-form method (Horn 1987, "Closed-form solution of absolute orientation using unit
//! quaternions": the rotation is the eigenvector of the largest eigenvalue of a 4 × 4
//! symmetric matrix built from the cross-covariance; the scale is the ratio of spreads).

use super::camera::Pose;
use crate::error::{Error, Io};
use glam::DVec3;
use std::path::Path;

/// `X_world = scale · rotation · X_model + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Scale (world units per model unit).
    pub scale: f64,
    /// Rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation (world units).
    pub translation: [f64; 3],
}

impl Similarity {
    /// From a scale, a unit quaternion (w, x, y, z; normalised here) and a translation.
    pub fn new(scale: f64, q: [f64; 4], translation: [f64; 3]) -> Similarity {
        Similarity {
            scale,
            rotation: Pose::from_quaternion(q, [0.0; 3]).r,
            translation,
        }
    }

    /// From the eight numbers `scale, qw, qx, qy, qz, tx, ty, tz`, checked: a positive
    /// finite scale, a non-zero quaternion and a finite translation.
    pub fn from_values(v: &[f64]) -> Result<Similarity, String> {
        let &[sc, qw, qx, qy, qz, tx, ty, tz] = v else {
            return Err(format!(
                "a similarity takes eight numbers (scale, qw, qx, qy, qz, tx, ty, tz), not {}",
                v.len()
            ));
        };
        let qn = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
        let valid = sc > 0.0
            && sc.is_finite()
            && qn > 1e-9
            && qn.is_finite()
            && [tx, ty, tz].iter().all(|v| v.is_finite());
        if !valid {
            return Err(
                "give a positive scale, a non-zero quaternion and a finite translation".into(),
            );
        }
        Ok(Similarity::new(sc, [qw, qx, qy, qz], [tx, ty, tz]))
    }

    /// A model point in the world.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| {
            self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i]
        })
    }

    /// A camera pose of the model as a pose in the world, seeing every point where the model
    /// pose saw its model point. With `x_c = R_c X_m + t_c` and `X_m = Rᵀ (X_w − t) / s`,
    /// scaling camera coordinates by `s` (projection ignores it):
    /// `R' = R_c Rᵀ`, `t' = s t_c − R' t`.
    pub fn pose_to_world(&self, pose: &Pose) -> Pose {
        let r = &self.rotation;
        let rc = &pose.r;
        let rn: [[f64; 3]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..3).map(|k| rc[i][k] * r[j][k]).sum())
        });
        let t = std::array::from_fn(|i| {
            self.scale * pose.t[i] - (0..3).map(|k| rn[i][k] * self.translation[k]).sum::<f64>()
        });
        Pose { r: rn, t }
    }

    /// The similarity taking `model` points onto `world` points (pairs in order), least
    /// squares. Errors when fewer than three pairs are given or they are (nearly) collinear.
    pub fn from_control_points(
        model: &[[f64; 3]],
        world: &[[f64; 3]],
    ) -> Result<Similarity, String> {
        if model.len() != world.len() {
            return Err("control points: as many model points as world points are needed".into());
        }
        if model.len() < 3 {
            return Err(format!(
                "control points: {} given, at least three (not on one line) are needed",
                model.len()
            ));
        }
        let n = model.len() as f64;
        let mean = |p: &[[f64; 3]]| -> [f64; 3] {
            std::array::from_fn(|a| p.iter().map(|v| v[a]).sum::<f64>() / n)
        };
        let (cm, cw) = (mean(model), mean(world));
        let centred = |p: &[[f64; 3]], c: [f64; 3]| -> Vec<DVec3> {
            p.iter().map(|v| DVec3::from(*v) - DVec3::from(c)).collect()
        };
        let (m, w) = (centred(model, cm), centred(world, cw));
        // Cross-covariance S_ab = Σ m_a w_b.
        let mut s = [[0.0f64; 3]; 3];
        for (a, b) in m.iter().zip(&w) {
            for i in 0..3 {
                for j in 0..3 {
                    s[i][j] += a[i] * b[j];
                }
            }
        }
        let spread_m: f64 = m.iter().map(|p| p.length_squared()).sum();
        let spread_w: f64 = w.iter().map(|p| p.length_squared()).sum();
        // Collinear (or coincident) points leave the rotation about their line undetermined:
        // the second singular direction of the model's spread must be non-trivial.
        let mut cov = [[0.0f64; 3]; 3];
        for p in &m {
            for i in 0..3 {
                for j in 0..3 {
                    cov[i][j] += p[i] * p[j];
                }
            }
        }
        let (ev, _) = jacobi_eigen(cov);
        let mut ev = ev.to_vec();
        ev.sort_by(f64::total_cmp);
        if spread_m <= 0.0 || ev[1] <= 1e-9 * spread_m {
            return Err(
                "control points: they lie on one line (or coincide); give at least three not on \
                 one line"
                    .into(),
            );
        }
        let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
        let nmat = [
            [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
            [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
            [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
            [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
        ];
        let (vals, vecs) = jacobi_eigen(nmat);
        let k = (0..4)
            .max_by(|&a, &b| vals[a].total_cmp(&vals[b]))
            .expect("four");
        let q: [f64; 4] = std::array::from_fn(|i| vecs[i][k]);
        let rotation = Pose::from_quaternion(q, [0.0; 3]).r;
        let scale = (spread_w / spread_m).sqrt();
        let rcm: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| rotation[i][j] * cm[j]).sum());
        let translation = std::array::from_fn(|i| cw[i] - scale * rcm[i]);
        Ok(Similarity {
            scale,
            rotation,
            translation,
        })
    }
}

/// Eigenvalues and eigenvectors (as columns) of a small symmetric matrix, by cyclic Jacobi
/// rotations.
fn jacobi_eigen<const N: usize>(mut a: [[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut v = [[0.0f64; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _ in 0..100 {
        let off: f64 = (0..N)
            .flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..N).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    (std::array::from_fn(|i| a[i][i]), v)
}

/// Control points: model positions and the world positions they map to, pair by pair.
pub type ControlPoints = (Vec<[f64; 3]>, Vec<[f64; 3]>);

/// Reads control points: one pair a line, `model_x model_y model_z world_x world_y world_z`
/// (spaces or commas), `#` comments; errors name the file and line.
pub fn read_control_points(path: &Path) -> crate::Result<ControlPoints> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(Io::Read, path, e))?;
    let (mut m, mut w) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(|t| t.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<Vec<f64>>>()
            .filter(|v| v.len() == 6)
            .ok_or_else(|| {
                Error::input_at(
                    path,
                    i + 1,
                    "give six numbers: model x y z, then world x y z",
                )
            })?;
        m.push([v[0], v[1], v[2]]);
        w.push([v[3], v[4], v[5]]);
    }
    Ok((m, w))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn known() -> Similarity {
        Similarity::new(2.5, [0.8, 0.1, -0.5, 0.3], [765_000.0, 6_280_000.0, 40.0])
    }

    #[test]
    fn control_points_recover_a_known_similarity() {
        let s = known();
        let model = [
            [0.0, 0.0, 0.0],
            [10.0, 0.0, 1.0],
            [0.0, 8.0, -2.0],
            [3.0, 4.0, 5.0],
            [-6.0, 2.0, 0.5],
        ];
        let world: Vec<[f64; 3]> = model.iter().map(|p| s.apply(*p)).collect();
        let e = Similarity::from_control_points(&model, &world).unwrap();
        assert!((e.scale - s.scale).abs() < 1e-9, "{}", e.scale);
        for i in 0..3 {
            for j in 0..3 {
                assert!((e.rotation[i][j] - s.rotation[i][j]).abs() < 1e-9);
            }
            assert!((e.translation[i] - s.translation[i]).abs() < 1e-6);
        }
        // Three points suffice; on one line they do not.
        assert!(Similarity::from_control_points(&model[..3], &world[..3]).is_ok());
        let line = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]];
        let wl: Vec<[f64; 3]> = line.iter().map(|p| s.apply(*p)).collect();
        assert!(Similarity::from_control_points(&line, &wl)
            .unwrap_err()
            .contains("one line"));
        assert!(Similarity::from_control_points(&model[..2], &world[..2]).is_err());
    }

    #[test]
    fn a_world_pose_sees_the_world_point_where_the_model_pose_saw_the_model_point() {
        let s = known();
        let pose = Pose::from_quaternion([0.9, -0.2, 0.3, 0.1], [1.0, -2.0, 30.0]);
        let w = s.pose_to_world(&pose);
        for p in [[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]] {
            let a = pose.to_camera(p);
            let b = w.to_camera(s.apply(p));
            // Same ray: camera coordinates scaled by s.
            for i in 0..3 {
                assert!((b[i] - s.scale * a[i]).abs() < 1e-6, "{a:?} {b:?}");
            }
        }
    }
}
