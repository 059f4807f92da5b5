//! Orthophotos in another CRS than the region's (issue 26): the image is read through a
//! north-up grid in the region's CRS, each of whose pixels takes the image at the point PROJ
//! maps its centre to, as `gdalwarp` would resample it, window by window.
//!
//! The grid covers the image's footprint (its edges mapped through PROJ) with square pixels of
//! the image's pixel area at its centre. Its corners beyond the footprint (a grid turned by the
//! meridian convergence between the two projections) hold no data: [`Warp::sample`] says which
//! pixels are covered, and view selection lets no face take an uncovered pixel. PROJ maps a
//! control point every [`CONTROL_STEP`] result pixels; the rest are interpolated bilinearly
//! (GDAL's approximate transformer does the same; between two projections over a few
//! kilometres the error is far below a pixel).

use crate::error::{Error, Result};
use std::path::Path;
use tiling::crs::{Crs, CrsTransform};

/// Result pixels between two control points mapped by PROJ.
pub const CONTROL_STEP: u32 = 16;

/// Points sampled along each edge of the image to find its footprint in the region's CRS.
const EDGE_SAMPLES: u32 = 64;

/// A north-up pixel grid: the top-left corner of its top-left pixel, pixel size along x (east)
/// and y (south), size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// World x, y of the top-left corner.
    pub origin: [f64; 2],
    /// Pixel size, both positive.
    pub pixel: [f64; 2],
    /// Size (px).
    pub width: u32,
    /// Size (px).
    pub height: u32,
}

impl Grid {
    /// World x, y of the point at pixel coordinates (col, row) (pixel centres at +½).
    pub fn world(&self, col: f64, row: f64) -> [f64; 2] {
        [
            self.origin[0] + col * self.pixel[0],
            self.origin[1] - row * self.pixel[1],
        ]
    }

    /// Pixel coordinates of world point (x, y).
    pub fn pixel_of(&self, x: f64, y: f64) -> [f64; 2] {
        [
            (x - self.origin[0]) / self.pixel[0],
            (self.origin[1] - y) / self.pixel[1],
        ]
    }
}

/// How an image in CRS `image_crs` is read in the region's CRS `region_crs`.
#[derive(Clone, Debug)]
pub struct Warp {
    /// The region's CRS (PROJ definition).
    pub region_crs: String,
    /// The image's CRS (PROJ definition).
    pub image_crs: String,
    /// The image's own grid, in its CRS.
    pub image: Grid,
}

/// Where each result pixel of a window falls in the image.
pub struct Sample {
    /// Result size.
    pub width: u32,
    /// Result size.
    pub height: u32,
    /// Per result pixel (row-major), the image's pixel coordinates under its centre.
    pub at: Vec<[f64; 2]>,
}

impl Sample {
    /// Whether result pixel `i` falls inside the image.
    pub fn covered(&self, i: usize, image: &Grid) -> bool {
        let [c, r] = self.at[i];
        c >= 0.0 && r >= 0.0 && c < f64::from(image.width) && r < f64::from(image.height)
    }

    /// The image's pixel rectangle `[x0, y0, w, h]` the samples need (bilinear neighbours
    /// included, `pad` more pixels around), clipped to the image; `None` when none falls in.
    pub fn image_window(&self, image: &Grid, pad: f64) -> Option<[u32; 4]> {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for (i, p) in self.at.iter().enumerate() {
            if self.covered(i, image) {
                for a in 0..2 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        }
        if lo[0] > hi[0] {
            return None;
        }
        let x0 = (lo[0] - 1.0 - pad).floor().max(0.0);
        let y0 = (lo[1] - 1.0 - pad).floor().max(0.0);
        let x1 = (hi[0] + 1.0 + pad).ceil().min(f64::from(image.width));
        let y1 = (hi[1] + 1.0 + pad).ceil().min(f64::from(image.height));
        Some([x0 as u32, y0 as u32, (x1 - x0) as u32, (y1 - y0) as u32])
    }
}

impl Warp {
    /// The transform between the image's CRS and the region's (`to_region`, or back), made per
    /// call: PROJ objects are not shared between threads.
    fn transform(&self, path: &Path, to_region: bool) -> Result<CrsTransform> {
        let parse =
            |d: &str| Crs::parse(d).map_err(|e| Error::input(path, format!("CRS `{d}`: {e}")));
        let (image, region) = (parse(&self.image_crs)?, parse(&self.region_crs)?);
        let (from, to) = if to_region {
            (&image, &region)
        } else {
            (&region, &image)
        };
        CrsTransform::new(from, to)
            .map_err(|e| Error::input(path, format!("cannot reproject the orthophoto: {e}")))
    }

    /// The grid in the region's CRS that holds the image's footprint, with square pixels of
    /// the image's pixel area at its centre. An error names `path` when PROJ cannot map the
    /// image's edges.
    pub fn region_grid(&self, path: &Path) -> Result<Grid> {
        let t = self.transform(path, true)?;
        let g = &self.image;
        let (w, h) = (f64::from(g.width), f64::from(g.height));
        let mut pts: Vec<[f64; 2]> = Vec::new();
        for k in 0..=EDGE_SAMPLES {
            let s = f64::from(k) / f64::from(EDGE_SAMPLES);
            pts.extend([[s * w, 0.0], [s * w, h], [0.0, s * h], [w, s * h]]);
        }
        // The centre and one pixel east and south of it: the local pixel size.
        let c = [0.5 * w, 0.5 * h];
        pts.extend([c, [c[0] + 1.0, c[1]], [c[0], c[1] + 1.0]]);
        let world: Vec<[f64; 2]> = pts.iter().map(|p| g.world(p[0], p[1])).collect();
        let (mut x, mut y): (Vec<f64>, Vec<f64>) = world.iter().map(|p| (p[0], p[1])).unzip();
        let mut z = vec![0.0; x.len()];
        t.transform(&mut x, &mut y, &mut z)
            .map_err(|e| Error::input(path, format!("cannot reproject the orthophoto: {e}")))?;
        if x.iter().chain(&y).any(|v| !v.is_finite()) {
            return Err(Error::input(
                path,
                format!(
                    "PROJ cannot map the orthophoto's edges from {} to the region's CRS; check \
                     its CRS",
                    self.image_crs
                ),
            ));
        }
        let n = x.len();
        let len = |a: usize, b: usize| (x[b] - x[a]).hypot(y[b] - y[a]);
        let pixel = (len(n - 3, n - 2) * len(n - 3, n - 1)).sqrt();
        let edge = n - 3;
        let (x0, x1) = x[..edge]
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let (y0, y1) = y[..edge]
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if !(pixel.is_finite() && pixel > 0.0) {
            return Err(Error::input(
                path,
                "the orthophoto's pixels map to nothing in the region's CRS; check its CRS",
            ));
        }
        Ok(Grid {
            origin: [x0, y1],
            pixel: [pixel, pixel],
            width: ((x1 - x0) / pixel).ceil().max(1.0) as u32,
            height: ((y1 - y0) / pixel).ceil().max(1.0) as u32,
        })
    }

    /// Where the centres of the pixels of window `[x0, y0, w, h]` of `grid` (the region grid),
    /// reduced `step` times, fall in the image: PROJ maps every [`CONTROL_STEP`]-th one (and
    /// the last row and column), the rest interpolated bilinearly.
    pub fn sample(
        &self,
        path: &Path,
        grid: &Grid,
        [x0, y0, w, h]: [u32; 4],
        step: u32,
    ) -> Result<Sample> {
        let (nw, nh) = (w.div_ceil(step), h.div_ceil(step));
        let nodes = |n: u32| -> Vec<u32> {
            let mut v: Vec<u32> = (0..n).step_by(CONTROL_STEP as usize).collect();
            if *v.last().unwrap() != n - 1 {
                v.push(n - 1);
            }
            v
        };
        let (cols, rows) = (nodes(nw), nodes(nh));
        // Result pixel (i, j)'s centre in the region grid's pixel coordinates.
        let centre = |i: u32, j: u32| {
            [
                f64::from(x0) + (f64::from(i) + 0.5) * f64::from(step),
                f64::from(y0) + (f64::from(j) + 0.5) * f64::from(step),
            ]
        };
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for &j in &rows {
            for &i in &cols {
                let c = centre(i, j);
                let p = grid.world(c[0], c[1]);
                x.push(p[0]);
                y.push(p[1]);
            }
        }
        let mut z = vec![0.0; x.len()];
        self.transform(path, false)?
            .transform(&mut x, &mut y, &mut z)
            .map_err(|e| Error::input(path, format!("cannot reproject the orthophoto: {e}")))?;
        let node: Vec<[f64; 2]> = x
            .iter()
            .zip(&y)
            .map(|(&x, &y)| {
                if x.is_finite() && y.is_finite() {
                    self.image.pixel_of(x, y)
                } else {
                    [f64::NEG_INFINITY; 2]
                }
            })
            .collect();
        // Per result column (row): the control columns (rows) around it and the weight.
        let span = |nodes: &[u32], n: u32| -> Vec<(usize, usize, f64)> {
            let mut k = 0;
            (0..n)
                .map(|i| {
                    while k + 1 < nodes.len() - 1 && nodes[k + 1] <= i {
                        k += 1;
                    }
                    if nodes.len() == 1 {
                        return (0, 0, 0.0);
                    }
                    let (a, b) = (nodes[k], nodes[k + 1]);
                    (k, k + 1, f64::from(i - a) / f64::from(b - a))
                })
                .collect()
        };
        let (sc, sr) = (span(&cols, nw), span(&rows, nh));
        let nc = cols.len();
        let mut at = Vec::with_capacity((nw * nh) as usize);
        for &(r0, r1, t) in &sr {
            for &(c0, c1, s) in &sc {
                let q = |r: usize, c: usize| node[r * nc + c];
                let (a, b, c, d) = (q(r0, c0), q(r0, c1), q(r1, c0), q(r1, c1));
                at.push(std::array::from_fn(|k| {
                    (1.0 - t) * ((1.0 - s) * a[k] + s * b[k]) + t * ((1.0 - s) * c[k] + s * d[k])
                }));
            }
        }
        Ok(Sample {
            width: nw,
            height: nh,
            at,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The region grid of a Lambert-93 image seen in UTM 31N holds its footprint with the
    /// same pixel area; sampled windows land where PROJ maps each pixel centre, within a
    /// hundredth of a pixel between control points.
    #[test]
    fn grids_hold_the_footprint_and_samples_follow_proj() {
        let warp = Warp {
            region_crs: "EPSG:32631".into(),
            image_crs: "EPSG:2154".into(),
            image: Grid {
                origin: [770_000.0, 6_280_000.0],
                pixel: [0.5, 0.5],
                width: 4000,
                height: 3000,
            },
        };
        let path = Path::new("o.tif");
        let g = warp.region_grid(path).unwrap();
        // Conformal projections: the pixel keeps its size within the scale factors' ratio.
        assert!((g.pixel[0] - 0.5).abs() < 0.5 * 2e-3, "{g:?}");
        // The image's corners map inside the grid.
        let t = CrsTransform::new(
            &Crs::parse("EPSG:2154").unwrap(),
            &Crs::parse("EPSG:32631").unwrap(),
        )
        .unwrap();
        for (c, r) in [(0.0, 0.0), (4000.0, 0.0), (0.0, 3000.0), (4000.0, 3000.0)] {
            let p = warp.image.world(c, r);
            let (mut x, mut y, mut z) = ([p[0]], [p[1]], [0.0]);
            t.transform(&mut x, &mut y, &mut z).unwrap();
            let q = g.pixel_of(x[0], y[0]);
            assert!(q[0] >= -1e-6 && q[1] >= -1e-6, "{q:?}");
            assert!(q[0] <= f64::from(g.width) + 1e-6 && q[1] <= f64::from(g.height) + 1e-6);
        }
        // Every sample against PROJ itself, at full resolution and reduced.
        let back = CrsTransform::new(
            &Crs::parse("EPSG:32631").unwrap(),
            &Crs::parse("EPSG:2154").unwrap(),
        )
        .unwrap();
        for (rect, step) in [([100, 200, 70, 45], 1), ([0, 0, g.width, g.height], 37)] {
            let s = warp.sample(path, &g, rect, step).unwrap();
            assert_eq!(
                (s.width, s.height),
                (rect[2].div_ceil(step), rect[3].div_ceil(step))
            );
            let mut worst: f64 = 0.0;
            for j in 0..s.height {
                for i in 0..s.width {
                    let c = [
                        f64::from(rect[0]) + (f64::from(i) + 0.5) * f64::from(step),
                        f64::from(rect[1]) + (f64::from(j) + 0.5) * f64::from(step),
                    ];
                    let p = g.world(c[0], c[1]);
                    let (mut x, mut y, mut z) = ([p[0]], [p[1]], [0.0]);
                    back.transform(&mut x, &mut y, &mut z).unwrap();
                    let want = warp.image.pixel_of(x[0], y[0]);
                    let got = s.at[(j * s.width + i) as usize];
                    worst = worst.max((got[0] - want[0]).hypot(got[1] - want[1]));
                }
            }
            assert!(worst < 0.01, "{rect:?} step {step}: {worst} px");
            // The grid's corners beyond the turned footprint are uncovered, its middle covered.
            let n = s.at.len();
            let covered = (0..n).filter(|&i| s.covered(i, &warp.image)).count();
            if step > 1 {
                assert!(covered < n && covered > n * 9 / 10, "{covered} of {n}");
            }
        }
    }
}
