//! Posed cameras from a plain JSON or CSV file in the working CRS, for images oriented outside
//! COLMAP: per image either a 3 × 4 projection matrix, or intrinsics with the photogrammetric
//! exterior orientation (projection centre and omega, phi, kappa).
//!
//! Conventions. Pixel coordinates have their origin at the image's top-left corner, x right and
//! y down, the first pixel's centre at (0.5, 0.5) (COLMAP's). A projection matrix `P` maps world
//! points to pixels, `[u v w]ᵀ = P [X Y Z 1]ᵀ`, up to scale; it is split as `P = K [R | t]` by an
//! RQ decomposition (K upper triangular with a positive diagonal, the sign of P chosen so that
//! det R = +1 and points in front have w > 0). Omega, phi, kappa (degrees) rotate the image
//! frame into the world frame, `R_cam→world = Rx(ω) Ry(φ) Rz(κ)` (the sequence Pix4D and most
//! aerial triangulation packages use), the image frame being x right, y up (toward the top of the
//! image) and z back (the camera looks along −z): ω = φ = κ = 0 is a nadir image with its top to
//! the north. Optional `k1, k2, p1, p2` are OpenCV's distortion terms (as COLMAP's OPENCV model).

use super::camera::View;
use super::camera::{Camera, Model, Pose};
use crate::error::{Error, Io, Result};
use std::path::Path;

/// One camera entry, as the JSON object or CSV row gives it.
#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    image: String,
    width: u32,
    height: u32,
    projection: Option<[[f64; 4]; 3]>,
    fx: Option<f64>,
    fy: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    k1: Option<f64>,
    k2: Option<f64>,
    p1: Option<f64>,
    p2: Option<f64>,
    position: Option<[f64; 3]>,
    omega: Option<f64>,
    phi: Option<f64>,
    kappa: Option<f64>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonFile {
    cameras: Vec<Entry>,
}

/// Reads `path` (`.json` or `.csv`): every camera with its image name, in file order.
pub fn read_orientations(path: &Path) -> Result<Vec<(String, View)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(Io::Read, path, e))?;
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let entries: Vec<(String, Entry)> = if is_json {
        let f: JsonFile = serde_json::from_str(&text).map_err(|e| {
            Error::input_at(
                path,
                format!("{}:{}", e.line(), e.column()),
                format!("{e}; see the README's [texture] cameras for the format"),
            )
        })?;
        f.cameras
            .into_iter()
            .enumerate()
            .map(|(i, c)| (format!("camera {}", i + 1), c))
            .collect()
    } else {
        read_csv(path, &text)?
    };
    if entries.is_empty() {
        return Err(Error::input(path, "no cameras in the file"));
    }
    entries
        .into_iter()
        .map(|(place, e)| {
            let v = to_view(&e)
                .map_err(|m| Error::input(path, format!("{place} ({}): {m}", e.image)))?;
            Ok((e.image, v))
        })
        .collect()
}

/// CSV: a header naming the columns (`image, width, height`, then `p11 … p34` or `fx, fy, cx,
/// cy, x, y, z, omega, phi, kappa` with optional `k1, k2, p1, p2`), one row per camera, `#`
/// comments. Places are `line N`.
fn read_csv(path: &Path, text: &str) -> Result<Vec<(String, Entry)>> {
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((hl, header)) = rows.next() else {
        return Err(Error::input(
            path,
            "empty: give a header line and one row per camera",
        ));
    };
    let cols: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
    const KNOWN: [&str; 29] = [
        "image", "width", "height", "p11", "p12", "p13", "p14", "p21", "p22", "p23", "p24", "p31",
        "p32", "p33", "p34", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "x", "y", "z",
        "omega", "phi", "kappa",
    ];
    for c in &cols {
        if !KNOWN.contains(&c.as_str()) {
            return Err(Error::input_at(
                path,
                format!("line {hl}"),
                format!("unknown column `{c}`; columns are {}", KNOWN.join(", ")),
            ));
        }
    }
    for need in ["image", "width", "height"] {
        if !cols.iter().any(|c| c == need) {
            return Err(Error::input_at(
                path,
                format!("line {hl}"),
                format!("no `{need}` column"),
            ));
        }
    }
    let mut out = Vec::new();
    for (ln, row) in rows {
        let place = format!("line {ln}");
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(Error::input_at(
                path,
                &place,
                format!("{} cells, the header has {}", cells.len(), cols.len()),
            ));
        }
        let mut e = Entry::default();
        let mut p = [[None::<f64>; 4]; 3];
        let mut xyz = [None::<f64>; 3];
        for (c, v) in cols.iter().zip(&cells) {
            if c == "image" {
                e.image = v.to_string();
                continue;
            }
            let bad = || Error::input_at(path, &place, format!("`{c}`: `{v}` is not a number"));
            if c == "width" || c == "height" {
                let n: u32 = v.parse().map_err(|_| bad())?;
                if c == "width" {
                    e.width = n;
                } else {
                    e.height = n;
                }
                continue;
            }
            let x: f64 = v.parse().map_err(|_| bad())?;
            let slot = match c.as_str() {
                "fx" => &mut e.fx,
                "fy" => &mut e.fy,
                "cx" => &mut e.cx,
                "cy" => &mut e.cy,
                "k1" => &mut e.k1,
                "k2" => &mut e.k2,
                "p1" => &mut e.p1,
                "p2" => &mut e.p2,
                "omega" => &mut e.omega,
                "phi" => &mut e.phi,
                "kappa" => &mut e.kappa,
                "x" => &mut xyz[0],
                "y" => &mut xyz[1],
                "z" => &mut xyz[2],
                pij => {
                    let b = pij.as_bytes();
                    &mut p[usize::from(b[1] - b'1')][usize::from(b[2] - b'1')]
                }
            };
            *slot = Some(x);
        }
        if p.iter().flatten().any(Option::is_some) {
            if p.iter().flatten().any(Option::is_none) {
                return Err(Error::input_at(
                    path,
                    &place,
                    "a projection matrix needs all twelve columns p11 … p34",
                ));
            }
            e.projection = Some(p.map(|r| r.map(|v| v.unwrap_or(0.0))));
        }
        if xyz.iter().any(Option::is_some) {
            let [Some(x), Some(y), Some(z)] = xyz else {
                return Err(Error::input_at(path, &place, "give all of x, y, z"));
            };
            e.position = Some([x, y, z]);
        }
        out.push((place, e));
    }
    Ok(out)
}

/// The view of one entry.
fn to_view(e: &Entry) -> std::result::Result<View, String> {
    if e.image.is_empty() {
        return Err("no image name".into());
    }
    if e.width == 0 || e.height == 0 {
        return Err("width and height must be positive".into());
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let exterior = [e.omega, e.phi, e.kappa];
    let intrinsics = [e.fx, e.fy, e.cx, e.cy];
    let (k, pose) = match (&e.projection, e.position) {
        (Some(p), None) if exterior.iter().chain(&intrinsics).all(Option::is_none) => {
            if !finite(p.as_flattened()) {
                return Err("the projection matrix has a non-finite entry".into());
            }
            decompose(p)?
        }
        (None, Some(c)) => {
            let [Some(om), Some(ph), Some(ka)] = exterior else {
                return Err("give omega, phi and kappa (degrees) with the position".into());
            };
            let [Some(fx), Some(fy), Some(cx), Some(cy)] = intrinsics else {
                return Err("give fx, fy, cx and cy (pixels) with the position".into());
            };
            if !finite(&[om, ph, ka, fx, fy, cx, cy]) || !finite(&c) {
                return Err("a value is not finite".into());
            }
            ([fx, fy, cx, cy], pose_from_opk(c, om, ph, ka))
        }
        _ => {
            return Err(
                "give either `projection` (a 3×4 matrix) or `position` with omega, phi, kappa \
                 and fx, fy, cx, cy"
                    .into(),
            )
        }
    };
    let [fx, fy, cx, cy] = k;
    if !(fx > 0.0 && fy > 0.0) {
        return Err("focal lengths must be positive".into());
    }
    let dist = [e.k1, e.k2, e.p1, e.p2];
    let model = if dist.iter().all(Option::is_none) {
        Model::Pinhole { fx, fy, cx, cy }
    } else {
        let [k1, k2, p1, p2] = dist.map(|d| d.unwrap_or(0.0));
        if !finite(&[k1, k2, p1, p2]) {
            return Err("a distortion term is not finite".into());
        }
        Model::OpenCv {
            fx,
            fy,
            cx,
            cy,
            k1,
            k2,
            p1,
            p2,
        }
    };
    Ok(View {
        camera: Camera {
            model,
            width: e.width,
            height: e.height,
        },
        pose,
    })
}

/// The world-to-camera pose (COLMAP's camera frame: x right, y down, z forward) of a camera at
/// `c` with omega, phi, kappa in degrees (see the module's conventions): the image frame's
/// `R_cw = Rx(ω) Ry(φ) Rz(κ)`, flipped to y down and z forward, `R = diag(1, −1, −1) R_cwᵀ`,
/// `t = −R c`.
pub fn pose_from_opk(c: [f64; 3], omega: f64, phi: f64, kappa: f64) -> Pose {
    let (so, co) = omega.to_radians().sin_cos();
    let (sp, cp) = phi.to_radians().sin_cos();
    let (sk, ck) = kappa.to_radians().sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, co, -so], [0.0, so, co]];
    let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
    let rz = [[ck, -sk, 0.0], [sk, ck, 0.0], [0.0, 0.0, 1.0]];
    let cw = mul(&mul(&rx, &ry), &rz);
    let flip = [1.0, -1.0, -1.0];
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| flip[i] * cw[j][i]));
    let t = std::array::from_fn(|i| -(0..3).map(|j| r[i][j] * c[j]).sum::<f64>());
    Pose { r, t }
}

/// The inverse of [`pose_from_opk`]: projection centre and omega, phi, kappa (degrees) of a
/// world-to-camera pose, from `R_cw = Rx(ω) Ry(φ) Rz(κ)` whose first row is
/// `[cφ cκ, −cφ sκ, sφ]` and last column `[sφ, −sω cφ, cω cφ]`.
pub fn opk_from_pose(pose: &Pose) -> ([f64; 3], f64, f64, f64) {
    let flip = [1.0, -1.0, -1.0];
    // R_cw = Rᵀ diag(1, −1, −1).
    let cw: [[f64; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| pose.r[j][i] * flip[j]));
    let phi = cw[0][2].clamp(-1.0, 1.0).asin();
    let omega = (-cw[1][2]).atan2(cw[2][2]);
    let kappa = (-cw[0][1]).atan2(cw[0][0]);
    (
        pose.centre(),
        omega.to_degrees(),
        phi.to_degrees(),
        kappa.to_degrees(),
    )
}

/// `P = K [R | t]`: intrinsics `[fx, fy, cx, cy]` and the pose. Rows of `M = P[:, :3]` from the
/// last: `m₃ = k₃₃ r₃`, `m₂ = k₂₂ r₂ + k₂₃ r₃`, `m₁ = k₁₁ r₁ + k₁₂ r₂ + k₁₃ r₃` (Gram–Schmidt
/// from the bottom, an RQ decomposition with a positive diagonal).
fn decompose(p: &[[f64; 4]; 3]) -> std::result::Result<([f64; 4], Pose), String> {
    let mut m: [[f64; 3]; 3] = std::array::from_fn(|i| [p[i][0], p[i][1], p[i][2]]);
    let mut p4 = [p[0][3], p[1][3], p[2][3]];
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det.abs() < 1e-300 || !det.is_finite() {
        return Err("the projection matrix's left 3×3 block is singular".into());
    }
    // P is known up to scale: choose the sign that makes R a rotation (det R = +1).
    if det < 0.0 {
        m = m.map(|r| r.map(|v| -v));
        p4 = p4.map(|v| -v);
    }
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let norm = |a: &[f64; 3]| dot(a, a).sqrt();
    let k33 = norm(&m[2]);
    let r3 = m[2].map(|v| v / k33);
    let k23 = dot(&m[1], &r3);
    let m2: [f64; 3] = std::array::from_fn(|a| m[1][a] - k23 * r3[a]);
    let k22 = norm(&m2);
    let r2 = m2.map(|v| v / k22);
    let (k13, k12) = (dot(&m[0], &r3), dot(&m[0], &r2));
    let m1: [f64; 3] = std::array::from_fn(|a| m[0][a] - k12 * r2[a] - k13 * r3[a]);
    let k11 = norm(&m1);
    let r1 = m1.map(|v| v / k11);
    if k12.abs() > 1e-6 * k11 {
        return Err(format!(
            "the projection matrix has a skew of {:.3} px; cameras with skew are not supported",
            k12 / k33
        ));
    }
    // t = K⁻¹ p₄, K upper triangular (skew dropped).
    let tz = p4[2] / k33;
    let ty = (p4[1] - k23 * tz) / k22;
    let tx = (p4[0] - k13 * tz) / k11;
    Ok((
        [k11 / k33, k22 / k33, k13 / k33, k23 / k33],
        Pose {
            r: [r1, r2, r3],
            t: [tx, ty, tz],
        },
    ))
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px(v: &View, p: [f64; 3]) -> [f64; 2] {
        v.camera.model.project(v.pose.to_camera(p)).unwrap()
    }

    /// A nadir image (ω = φ = κ = 0) has east to the right and north to the top; a projection
    /// matrix made from an oblique pose, scaled by −3.7, decomposes back to the same
    /// projection; the same camera as omega/phi/kappa, JSON and CSV agree.
    #[test]
    fn projection_matrices_and_omega_phi_kappa_agree() {
        let dir = tempfile::tempdir().unwrap();
        let nadir = pose_from_opk([100.0, 200.0, 150.0], 0.0, 0.0, 0.0);
        let cam = Camera {
            model: Model::Pinhole {
                fx: 1000.0,
                fy: 1000.0,
                cx: 500.0,
                cy: 400.0,
            },
            width: 1000,
            height: 800,
        };
        let v = View {
            camera: cam.clone(),
            pose: nadir,
        };
        let q = px(&v, [110.0, 200.0, 50.0]);
        assert!(
            (q[0] - 600.0).abs() < 1e-9 && (q[1] - 400.0).abs() < 1e-9,
            "{q:?}"
        );
        let q = px(&v, [100.0, 210.0, 50.0]);
        assert!(
            (q[0] - 500.0).abs() < 1e-9 && (q[1] - 300.0).abs() < 1e-9,
            "{q:?}"
        );

        // An oblique camera: ω 20°, φ −35°, κ 110°.
        let (c, o, f, k) = ([770_010.0, 6_280_020.0, 300.0], 20.0, -35.0, 110.0);
        let pose = pose_from_opk(c, o, f, k);
        let (c2, o2, f2, k2) = opk_from_pose(&pose);
        assert!((o2 - o).abs() < 1e-9 && (f2 - f).abs() < 1e-9 && (k2 - k).abs() < 1e-9);
        assert!(
            c2.iter().zip(&c).all(|(a, b)| (a - b).abs() < 1e-6),
            "{c2:?}"
        );
        let kk = [[1200.0, 0.0, 640.5], [0.0, 1180.0, 480.25], [0.0, 0.0, 1.0]];
        let rt: [[f64; 4]; 3] =
            std::array::from_fn(|i| [pose.r[i][0], pose.r[i][1], pose.r[i][2], pose.t[i]]);
        let p: [[f64; 4]; 3] = std::array::from_fn(|i| {
            std::array::from_fn(|j| -3.7 * (0..3).map(|m| kk[i][m] * rt[m][j]).sum::<f64>())
        });
        let json = serde_json::json!({"cameras": [
            {"image": "a.jpg", "width": 1280, "height": 960, "projection": p},
            {"image": "b.jpg", "width": 1280, "height": 960, "fx": 1200.0, "fy": 1180.0,
             "cx": 640.5, "cy": 480.25, "position": c, "omega": o, "phi": f, "kappa": k},
        ]});
        std::fs::write(dir.path().join("c.json"), json.to_string()).unwrap();
        let views = read_orientations(&dir.path().join("c.json")).unwrap();
        let mut csv = String::from("image,width,height,fx,fy,cx,cy,x,y,z,omega,phi,kappa\n");
        csv += &format!(
            "b.jpg,1280,960,1200,1180,640.5,480.25,{},{},{},{o},{f},{k} # oblique\n",
            c[0], c[1], c[2]
        );
        csv += "image,width,height";
        std::fs::write(dir.path().join("c.csv"), &csv).unwrap();
        let e = read_orientations(&dir.path().join("c.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:line 3") && e.contains("3 cells"), "{e}");
        csv.truncate(csv.rfind("image,width").unwrap());
        let mut pcsv = String::from("image,width,height");
        for i in 1..=3 {
            for j in 1..=4 {
                pcsv += &format!(",p{i}{j}");
            }
        }
        pcsv += "\na.jpg,1280,960";
        for row in &p {
            for v in row {
                pcsv += &format!(",{v}");
            }
        }
        std::fs::write(dir.path().join("c.csv"), &csv).unwrap();
        std::fs::write(dir.path().join("p.csv"), pcsv + "\n").unwrap();
        let from_csv = read_orientations(&dir.path().join("c.csv")).unwrap();
        let from_pcsv = read_orientations(&dir.path().join("p.csv")).unwrap();
        assert_eq!(views[0].0, "a.jpg");
        let mut rng = crate::test_rng::Lcg(1);
        for _ in 0..50 {
            let mut next = || rng.uniform();
            let pt = [
                c[0] - 150.0 + 300.0 * next(),
                c[1] - 150.0 + 300.0 * next(),
                40.0 * next(),
            ];
            let Some(want) = cam_px(&kk, &pose, pt) else {
                continue;
            };
            for v in [&views[0].1, &views[1].1, &from_csv[0].1, &from_pcsv[0].1] {
                let got = v.camera.model.project(v.pose.to_camera(pt));
                let got = got.expect("in front");
                assert!((got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6);
            }
        }
    }

    fn cam_px(k: &[[f64; 3]; 3], pose: &Pose, p: [f64; 3]) -> Option<[f64; 2]> {
        let c = pose.to_camera(p);
        (c[2] > 0.0).then(|| {
            [
                k[0][0] * c[0] / c[2] + k[0][2],
                k[1][1] * c[1] / c[2] + k[1][2],
            ]
        })
    }

    /// Bad entries: the file, the place and what is wrong.
    #[test]
    fn bad_orientations_name_the_place() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (
                "a.json",
                r#"{"cameras": [{"image": "a.jpg", "width": 10}]}"#,
                "height",
            ),
            (
                "b.json",
                r#"{"cameras": [{"image": "a.jpg", "width": 10, "height": 10, "fx": 1}]}"#,
                "camera 1 (a.jpg): give either",
            ),
            (
                "c.json",
                r#"{"cameras": [{"image": "a.jpg", "width": 10, "height": 10,
                "projection": [[1,0,0,0],[0,1,0,0],[0,0,0,1]]}]}"#,
                "singular",
            ),
            (
                "d.json",
                r#"{"cameras": [{"image": "a.jpg", "width": 10, "height": 10,
                "projection": [[1,0.5,0,0],[0,1,0,0],[0,0,1,1]]}]}"#,
                "skew",
            ),
            (
                "e.csv",
                "image,width,height,focal\n",
                "unknown column `focal`",
            ),
            (
                "f.csv",
                "image,width,height,fx\na.jpg,10,10,abc\n",
                "line 2",
            ),
            (
                "g.csv",
                "image,width,height,p11\na.jpg,10,10,1\n",
                "all twelve columns",
            ),
            ("h.json", r#"{"cameras": []}"#, "no cameras"),
        ];
        for (name, text, want) in cases {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            let e = read_orientations(&p).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
    }
}
