//! Camera models (COLMAP's conventions, `src/colmap/sensor/models.h`) and poses.
//!
//! A pose maps world to camera coordinates, `x_cam = R · x_world + t` (COLMAP's `images.txt`
//! stores the quaternion of `R` and `t`). The camera looks along +z; image coordinates have the
//! origin at the top-left corner of the image, so the centre of the first pixel is (0.5, 0.5).

/// Intrinsics and lens distortion.
#[derive(Clone, Debug, PartialEq)]
pub enum Model {
    /// `f, cx, cy`.
    SimplePinhole { f: f64, cx: f64, cy: f64 },
    /// `fx, fy, cx, cy`.
    Pinhole { fx: f64, fy: f64, cx: f64, cy: f64 },
    /// `f, cx, cy, k`: one radial term.
    SimpleRadial { f: f64, cx: f64, cy: f64, k: f64 },
    /// `f, cx, cy, k1, k2`: two radial terms.
    Radial {
        f: f64,
        cx: f64,
        cy: f64,
        k1: f64,
        k2: f64,
    },
    /// `fx, fy, cx, cy, k1, k2, p1, p2`: OpenCV's radial and tangential terms.
    OpenCv {
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        k1: f64,
        k2: f64,
        p1: f64,
        p2: f64,
    },
    /// `fx, fy, cx, cy`, with `fx`, `fy` in pixels per metre: a parallel projection along the
    /// camera's z (an orthophoto, `super::orthophoto`), pixel = (fx·x + cx, fy·y + cy) for any
    /// depth in front of the camera plane.
    Orthographic { fx: f64, fy: f64, cx: f64, cy: f64 },
}

impl Model {
    /// The model named `name` (COLMAP's spelling) with `params` in COLMAP's order.
    pub fn from_colmap(name: &str, params: &[f64]) -> Result<Model, String> {
        let want = match name {
            "SIMPLE_PINHOLE" => 3,
            "PINHOLE" => 4,
            "SIMPLE_RADIAL" => 4,
            "RADIAL" => 5,
            "OPENCV" => 8,
            other => {
                return Err(format!(
                    "camera model `{other}` is not supported; use SIMPLE_PINHOLE, PINHOLE, \
                     SIMPLE_RADIAL, RADIAL or OPENCV (COLMAP's model_converter can undistort others)"
                ))
            }
        };
        if params.len() != want {
            return Err(format!(
                "{name} takes {want} parameters, the line has {}",
                params.len()
            ));
        }
        let p = params;
        Ok(match name {
            "SIMPLE_PINHOLE" => Model::SimplePinhole {
                f: p[0],
                cx: p[1],
                cy: p[2],
            },
            "PINHOLE" => Model::Pinhole {
                fx: p[0],
                fy: p[1],
                cx: p[2],
                cy: p[3],
            },
            "SIMPLE_RADIAL" => Model::SimpleRadial {
                f: p[0],
                cx: p[1],
                cy: p[2],
                k: p[3],
            },
            "RADIAL" => Model::Radial {
                f: p[0],
                cx: p[1],
                cy: p[2],
                k1: p[3],
                k2: p[4],
            },
            _ => Model::OpenCv {
                fx: p[0],
                fy: p[1],
                cx: p[2],
                cy: p[3],
                k1: p[4],
                k2: p[5],
                p1: p[6],
                p2: p[7],
            },
        })
    }

    /// Whether the projection is parallel (an orthophoto) rather than central.
    pub fn is_orthographic(&self) -> bool {
        matches!(self, Model::Orthographic { .. })
    }

    /// The side (m) of one pixel's footprint at camera depth `z`, facing the camera:
    /// `z / f` for a central projection, `1 / f` for a parallel one.
    pub fn pixel_size(&self, z: f64) -> f64 {
        match *self {
            Model::SimplePinhole { f, .. }
            | Model::SimpleRadial { f, .. }
            | Model::Radial { f, .. } => z / f,
            Model::Pinhole { fx, fy, .. } | Model::OpenCv { fx, fy, .. } => z / (0.5 * (fx + fy)),
            Model::Orthographic { fx, fy, .. } => 2.0 / (fx + fy),
        }
    }

    /// Pixel coordinates of a point in camera coordinates; `None` behind the camera (for a
    /// parallel projection: behind its image plane).
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 {
            return None;
        }
        if let Model::Orthographic { fx, fy, cx, cy } = *self {
            return Some([fx * p[0] + cx, fy * p[1] + cy]);
        }
        let (u, v) = (p[0] / p[2], p[1] / p[2]);
        // Distortion of the normalised coordinates (COLMAP's `Distortion`).
        let (du, dv) = match *self {
            Model::SimplePinhole { .. } | Model::Pinhole { .. } | Model::Orthographic { .. } => {
                (0.0, 0.0)
            }
            Model::SimpleRadial { k, .. } => {
                let r = k * (u * u + v * v);
                (u * r, v * r)
            }
            Model::Radial { k1, k2, .. } => {
                let r2 = u * u + v * v;
                let r = k1 * r2 + k2 * r2 * r2;
                (u * r, v * r)
            }
            Model::OpenCv { k1, k2, p1, p2, .. } => {
                let (u2, uv, v2) = (u * u, u * v, v * v);
                let r2 = u2 + v2;
                let r = k1 * r2 + k2 * r2 * r2;
                (
                    u * r + 2.0 * p1 * uv + p2 * (r2 + 2.0 * u2),
                    v * r + 2.0 * p2 * uv + p1 * (r2 + 2.0 * v2),
                )
            }
        };
        let (x, y) = (u + du, v + dv);
        Some(match *self {
            Model::SimplePinhole { f, cx, cy }
            | Model::SimpleRadial { f, cx, cy, .. }
            | Model::Radial { f, cx, cy, .. } => [f * x + cx, f * y + cy],
            Model::Pinhole { fx, fy, cx, cy }
            | Model::OpenCv { fx, fy, cx, cy, .. }
            | Model::Orthographic { fx, fy, cx, cy } => [fx * x + cx, fy * y + cy],
        })
    }
}

/// A camera: intrinsics and image size.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Model and parameters.
    pub model: Model,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
}

impl Camera {
    /// The camera of the `w`×`h` crop whose top-left pixel is (x0, y0) of this camera's image:
    /// the principal point moves by the offset (distortion acts before the intrinsics, so it
    /// is unchanged) and pixel (x, y) of the crop is pixel (x0 + x, y0 + y) of the image.
    pub fn cropped(&self, x0: u32, y0: u32, w: u32, h: u32) -> Camera {
        let (dx, dy) = (f64::from(x0), f64::from(y0));
        let mut model = self.model.clone();
        match &mut model {
            Model::SimplePinhole { cx, cy, .. }
            | Model::Pinhole { cx, cy, .. }
            | Model::SimpleRadial { cx, cy, .. }
            | Model::Radial { cx, cy, .. }
            | Model::OpenCv { cx, cy, .. }
            | Model::Orthographic { cx, cy, .. } => {
                *cx -= dx;
                *cy -= dy;
            }
        }
        Camera {
            model,
            width: w,
            height: h,
        }
    }

    /// The camera of this image resized to `w`×`h`: focal lengths and principal point scale
    /// with the image (pixel corners stay corners), distortion is unchanged.
    pub fn resized(&self, w: u32, h: u32) -> Camera {
        let sx = f64::from(w) / f64::from(self.width);
        let sy = f64::from(h) / f64::from(self.height);
        let s = 0.5 * (sx + sy);
        let mut model = self.model.clone();
        match &mut model {
            Model::SimplePinhole { f, cx, cy }
            | Model::SimpleRadial { f, cx, cy, .. }
            | Model::Radial { f, cx, cy, .. } => {
                *f *= s;
                *cx *= sx;
                *cy *= sy;
            }
            Model::Pinhole { fx, fy, cx, cy }
            | Model::OpenCv { fx, fy, cx, cy, .. }
            | Model::Orthographic { fx, fy, cx, cy } => {
                *fx *= sx;
                *fy *= sy;
                *cx *= sx;
                *cy *= sy;
            }
        }
        Camera {
            model,
            width: w,
            height: h,
        }
    }
}

/// World-to-camera rigid motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Translation.
    pub t: [f64; 3],
}

impl Pose {
    /// From COLMAP's unit quaternion (w, x, y, z) of the rotation, normalised here, and `t`.
    pub fn from_quaternion(q: [f64; 4], t: [f64; 3]) -> Pose {
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        let [w, x, y, z] = q.map(|c| c / n);
        Pose {
            r: [
                [
                    1.0 - 2.0 * (y * y + z * z),
                    2.0 * (x * y - w * z),
                    2.0 * (x * z + w * y),
                ],
                [
                    2.0 * (x * y + w * z),
                    1.0 - 2.0 * (x * x + z * z),
                    2.0 * (y * z - w * x),
                ],
                [
                    2.0 * (x * z - w * y),
                    2.0 * (y * z + w * x),
                    1.0 - 2.0 * (x * x + y * y),
                ],
            ],
            t,
        }
    }

    /// COLMAP's unit quaternion (w, x, y, z) of the rotation, with w ≥ 0 (Shepperd's method:
    /// from the largest of the four diagonal combinations, for accuracy).
    pub fn to_quaternion(&self) -> [f64; 4] {
        let r = &self.r;
        let tr = r[0][0] + r[1][1] + r[2][2];
        let q = if tr > 0.0 {
            let s = 2.0 * (1.0 + tr).sqrt();
            [
                0.25 * s,
                (r[2][1] - r[1][2]) / s,
                (r[0][2] - r[2][0]) / s,
                (r[1][0] - r[0][1]) / s,
            ]
        } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
            let s = 2.0 * (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt();
            [
                (r[2][1] - r[1][2]) / s,
                0.25 * s,
                (r[0][1] + r[1][0]) / s,
                (r[0][2] + r[2][0]) / s,
            ]
        } else if r[1][1] > r[2][2] {
            let s = 2.0 * (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt();
            [
                (r[0][2] - r[2][0]) / s,
                (r[0][1] + r[1][0]) / s,
                0.25 * s,
                (r[1][2] + r[2][1]) / s,
            ]
        } else {
            let s = 2.0 * (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt();
            [
                (r[1][0] - r[0][1]) / s,
                (r[0][2] + r[2][0]) / s,
                (r[1][2] + r[2][1]) / s,
                0.25 * s,
            ]
        };
        if q[0] < 0.0 {
            q.map(|c| -c)
        } else {
            q
        }
    }

    /// A world point in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| {
            self.r[i][0] * p[0] + self.r[i][1] * p[1] + self.r[i][2] * p[2] + self.t[i]
        })
    }

    /// The camera centre in world coordinates, `−Rᵀ t`.
    pub fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|j| -(0..3).map(|i| self.r[i][j] * self.t[i]).sum::<f64>())
    }
}

/// A posed camera.
#[derive(Clone, Debug)]
pub struct View {
    /// Intrinsics.
    pub camera: Camera,
    /// World-to-camera pose.
    pub pose: Pose,
}

impl View {
    /// The unit direction from world point `g` towards the camera: to its centre for a
    /// central projection, against the viewing axis (the camera's z) for a parallel one.
    pub fn towards_camera(&self, g: [f64; 3]) -> [f64; 3] {
        let d: [f64; 3] = if self.camera.model.is_orthographic() {
            std::array::from_fn(|k| -self.pose.r[2][k])
        } else {
            let c = self.pose.centre();
            std::array::from_fn(|k| c[k] - g[k])
        };
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-300);
        d.map(|c| c / l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn models_follow_colmap() {
        let p = [0.2, -0.1, 2.0];
        let (u, v) = (0.1, -0.05);
        let pin = Model::from_colmap("SIMPLE_PINHOLE", &[1000.0, 500.0, 400.0]).unwrap();
        assert_eq!(pin.project(p).unwrap(), [600.0, 350.0]);
        assert!(pin.project([0.0, 0.0, -1.0]).is_none());
        // OpenCV, by hand: r² = 0.0125; radial = k1 r² + k2 r⁴.
        let (k1, k2, p1, p2) = (0.1, 0.01, 0.001, -0.002);
        let cv =
            Model::from_colmap("OPENCV", &[1000.0, 1100.0, 500.0, 400.0, k1, k2, p1, p2]).unwrap();
        let r2: f64 = u * u + v * v;
        let rad = k1 * r2 + k2 * r2 * r2;
        let du = u * rad + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u);
        let dv = v * rad + 2.0 * p2 * u * v + p1 * (r2 + 2.0 * v * v);
        let got = cv.project(p).unwrap();
        assert!((got[0] - (1000.0 * (u + du) + 500.0)).abs() < 1e-9);
        assert!((got[1] - (1100.0 * (v + dv) + 400.0)).abs() < 1e-9);
        // Radial with k2 = 0 is simple radial.
        let a = Model::from_colmap("RADIAL", &[900.0, 1.0, 2.0, 0.05, 0.0]).unwrap();
        let b = Model::from_colmap("SIMPLE_RADIAL", &[900.0, 1.0, 2.0, 0.05]).unwrap();
        assert_eq!(a.project(p), b.project(p));
        assert!(Model::from_colmap("FISHEYE", &[1.0]).is_err());
        assert!(Model::from_colmap("PINHOLE", &[1.0, 2.0]).is_err());
    }

    #[test]
    fn pose_round_trip() {
        // 90° about z: x → y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let pose = Pose::from_quaternion([s, 0.0, 0.0, s], [1.0, 2.0, 3.0]);
        let c = pose.to_camera([1.0, 0.0, 0.0]);
        assert!((c[0] - 1.0).abs() < 1e-12 && (c[1] - 3.0).abs() < 1e-12);
        let centre = pose.centre();
        let back = pose.to_camera(centre);
        assert!(back.iter().all(|v| v.abs() < 1e-12));
        // Rotation → quaternion → rotation, on every branch of Shepperd's method.
        for q in [
            [s, 0.0, 0.0, s],
            [0.1, 0.9, 0.3, -0.2],
            [0.05, -0.2, 0.95, 0.1],
            [0.02, 0.1, -0.2, 0.97],
            [1.0, 0.0, 0.0, 0.0],
        ] {
            let p = Pose::from_quaternion(q, [0.0; 3]);
            let back = Pose::from_quaternion(p.to_quaternion(), [0.0; 3]);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((p.r[i][j] - back.r[i][j]).abs() < 1e-12, "{q:?}");
                }
            }
        }
    }

    /// A point lands at the same image pixel through a crop's camera (offset by the crop's
    /// corner) and at proportional pixels through a resized camera, for every model.
    #[test]
    fn crops_and_resizes_move_pixels_as_the_image_does() {
        let p = [0.3, -0.2, 2.5];
        for (name, params) in [
            ("SIMPLE_PINHOLE", vec![1000.0, 500.0, 400.0]),
            ("PINHOLE", vec![1000.0, 1010.0, 500.0, 400.0]),
            ("SIMPLE_RADIAL", vec![1000.0, 500.0, 400.0, -0.03]),
            ("RADIAL", vec![1000.0, 500.0, 400.0, -0.03, 0.01]),
            (
                "OPENCV",
                vec![1000.0, 1010.0, 500.0, 400.0, 0.1, 0.01, 0.001, -0.002],
            ),
        ] {
            let cam = Camera {
                model: Model::from_colmap(name, &params).unwrap(),
                width: 1000,
                height: 800,
            };
            let full = cam.model.project(p).unwrap();
            let crop = cam.cropped(120, 70, 300, 200);
            assert_eq!((crop.width, crop.height), (300, 200));
            let c = crop.model.project(p).unwrap();
            assert!((c[0] + 120.0 - full[0]).abs() < 1e-9, "{name}");
            assert!((c[1] + 70.0 - full[1]).abs() < 1e-9, "{name}");
            let half = cam.resized(500, 400);
            let h = half.model.project(p).unwrap();
            assert!((2.0 * h[0] - full[0]).abs() < 1e-9, "{name}");
            assert!((2.0 * h[1] - full[1]).abs() < 1e-9, "{name}");
        }
    }
}
