//! Point colours baked into atlases (`[texture] points`, issue 26 item 4): simplified leaves
//! keep a few vertices per square metre, so their vertex colours blur what coloured points
//! (LAS RGB, or `colour_points`) hold at every point. Each node gets a view of its own: a
//! raster straight down over its footprint whose texel is the colour of the highest coloured
//! surface point in it, at about one texel per point for a leaf and the same texel count for
//! every parent (texel size growing with the node's side, like its triangle budget and its
//! geometric error). It joins the node's views as an orthophoto would (faces steeper than the
//! orthophotos' limit take no texel from it and keep the nearest point's colour); texels no
//! point falls in are filled from their neighbours across at most [`FILL`] texels, and beyond
//! that hold no data (no face over them takes the view).

use super::camera::View;
use super::camera::{Camera, Model, Pose};
use image::RgbImage;

/// Height (m) of the orthophotos' camera plane: above any city, close enough that the depth
/// buffers' f32 depths keep millimetres.
pub const PLANE_HEIGHT: f64 = 10_000.0;

/// Version of the rasters' making (part of the textures' digest).
pub const VERSION: u32 = 1;

/// Texels a hole is filled across.
pub const FILL: usize = 2;

/// A node's raster of point colours.
pub struct PointRaster {
    /// The raster as a camera looking straight down.
    pub view: View,
    /// The colours.
    pub image: RgbImage,
    /// Which texels hold data (row-major).
    pub covered: Vec<bool>,
}

/// A north-up grid as a camera looking straight down from [`PLANE_HEIGHT`]: `origin` the
/// top-left corner (x, y), square texels of `texel` m.
pub fn straight_down(origin: [f64; 2], pixel: [f64; 2], width: u32, height: u32) -> View {
    let (fx, fy) = (1.0 / pixel[0], 1.0 / pixel[1]);
    View {
        camera: Camera {
            model: Model::Orthographic {
                fx,
                fy,
                cx: -origin[0] * fx,
                cy: origin[1] * fy,
            },
            width,
            height,
        },
        pose: Pose {
            r: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            t: [0.0, 0.0, PLANE_HEIGHT],
        },
    }
}

/// The raster of `points` (world x, y, z and 8-bit colour) over `bounds` `[x0, y0, x1, y1]` at
/// `texel` m (grown to hold `max_side` texels a side at most); `None` without points in it.
pub fn rasterise(
    points: &[([f64; 3], [u8; 3])],
    bounds: [f64; 4],
    texel: f64,
    max_side: u32,
) -> Option<PointRaster> {
    let mut r = RasterBuilder::new(bounds, texel, max_side)?;
    for &(p, c) in points {
        r.add(p, c);
    }
    r.finish()
}

/// A raster being filled point by point (memory: its texels, not the points).
pub struct RasterBuilder {
    origin: [f64; 2],
    texel: f64,
    w: usize,
    h: usize,
    /// Per texel the highest point (what is seen from above), ties to the first.
    top: Vec<Option<(f64, [u8; 3])>>,
}

impl RasterBuilder {
    /// An empty raster of `bounds` `[x0, y0, x1, y1]` at `texel` m, grown to hold at most
    /// `max_side` texels a side; `None` for an empty box.
    pub fn new(bounds: [f64; 4], texel: f64, max_side: u32) -> Option<RasterBuilder> {
        let [x0, y0, x1, y1] = bounds;
        let side = (x1 - x0).max(y1 - y0);
        let texel = texel.max(side / f64::from(max_side.max(1)));
        if !(texel > 0.0 && side > 0.0) {
            return None;
        }
        let w = ((x1 - x0) / texel).ceil().max(1.0) as usize;
        let h = ((y1 - y0) / texel).ceil().max(1.0) as usize;
        Some(RasterBuilder {
            origin: [x0, y1],
            texel,
            w,
            h,
            top: vec![None; w * h],
        })
    }

    /// Adds a point (world x, y, z) of colour `c`; points outside the box are ignored.
    pub fn add(&mut self, p: [f64; 3], c: [u8; 3]) {
        let col = ((p[0] - self.origin[0]) / self.texel).floor();
        let row = ((self.origin[1] - p[1]) / self.texel).floor();
        if !(col >= 0.0 && row >= 0.0 && col < self.w as f64 && row < self.h as f64) {
            return;
        }
        let t = &mut self.top[row as usize * self.w + col as usize];
        if t.is_none_or(|(z, _)| p[2] > z) {
            *t = Some((p[2], c));
        }
    }

    /// The raster, holes filled ([`FILL`]); `None` when no point fell in it.
    pub fn finish(self) -> Option<PointRaster> {
        let RasterBuilder {
            origin,
            texel,
            w,
            h,
            top,
        } = self;
        if top.iter().all(|t| t.is_none()) {
            return None;
        }
        let mut colour: Vec<Option<[u8; 3]>> = top.iter().map(|t| t.map(|(_, c)| c)).collect();
        // Holes: the rounded mean of their filled neighbours, one ring per pass.
        for _ in 0..FILL {
            let prev = colour.clone();
            for r in 0..h {
                for c in 0..w {
                    if prev[r * w + c].is_none() {
                        colour[r * w + c] = neighbour_mean(&prev, w, h, r, c);
                    }
                }
            }
        }
        let covered: Vec<bool> = colour.iter().map(|c| c.is_some()).collect();
        // Uncovered texels take the colour around them (a few more rings, then the mean), so
        // a face over covered corners that spans one samples no black.
        for _ in 0..8 {
            if colour.iter().all(|c| c.is_some()) {
                break;
            }
            let prev = colour.clone();
            for r in 0..h {
                for c in 0..w {
                    if prev[r * w + c].is_none() {
                        colour[r * w + c] = neighbour_mean(&prev, w, h, r, c);
                    }
                }
            }
        }
        let mean = {
            let (mut s, mut n) = ([0u64; 3], 0u64);
            for c in colour.iter().flatten() {
                for k in 0..3 {
                    s[k] += u64::from(c[k]);
                }
                n += 1;
            }
            s.map(|v| (v / n.max(1)) as u8)
        };
        let px: Vec<u8> = colour.iter().flat_map(|c| c.unwrap_or(mean)).collect();
        let image = RgbImage::from_raw(w as u32, h as u32, px).expect("size");
        Some(PointRaster {
            view: straight_down(origin, [texel, texel], w as u32, h as u32),
            image,
            covered,
        })
    }
}

/// The rounded mean of texel (r, c)'s filled 8-neighbours in `grid` (`w` × `h`), if any.
fn neighbour_mean(
    grid: &[Option<[u8; 3]>],
    w: usize,
    h: usize,
    r: usize,
    c: usize,
) -> Option<[u8; 3]> {
    let mut sum = [0u32; 4];
    for rr in r.saturating_sub(1)..(r + 2).min(h) {
        for cc in c.saturating_sub(1)..(c + 2).min(w) {
            if let Some(q) = grid[rr * w + cc] {
                for k in 0..3 {
                    sum[k] += u32::from(q[k]);
                }
                sum[3] += 1;
            }
        }
    }
    let n = sum[3];
    (n > 0).then(|| [0, 1, 2].map(|k| ((sum[k] + n / 2) / n) as u8))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each texel takes its highest point's colour; a one-texel hole is filled from its
    /// neighbours, a wide gap stays uncovered; the camera puts a texel's centre at its pixel.
    #[test]
    fn texels_take_the_highest_point_and_small_holes_fill() {
        let mut pts = Vec::new();
        for r in 0..20 {
            for c in 0..20 {
                // A gap at column 10 (one texel) and columns 15–19 (five).
                if c == 10 || c >= 15 {
                    continue;
                }
                let (x, y) = (
                    100.0 + (c as f64 + 0.5) * 0.5,
                    200.0 - (r as f64 + 0.5) * 0.5,
                );
                pts.push(([x, y, 1.0], [10, 20, 30]));
                if r == 3 && c == 4 {
                    pts.push(([x + 0.1, y, 5.0], [200, 0, 0]));
                }
            }
        }
        let r = rasterise(&pts, [100.0, 190.0, 110.0, 200.0], 0.5, 4096).unwrap();
        assert_eq!(r.image.dimensions(), (20, 20));
        assert_eq!(r.image.get_pixel(4, 3).0, [200, 0, 0]);
        assert_eq!(r.image.get_pixel(5, 3).0, [10, 20, 30]);
        assert!(r.covered[3 * 20 + 10] && r.image.get_pixel(10, 3).0 == [10, 20, 30]);
        // Columns 15, 16 filled (two rings), 17–19 not.
        for c in 15..20 {
            assert_eq!(r.covered[5 * 20 + c], c < 15 + FILL, "column {c}");
        }
        let q = r
            .view
            .camera
            .model
            .project(r.view.pose.to_camera([100.25, 199.75, 3.0]))
            .unwrap();
        assert!(
            (q[0] - 0.5).abs() < 1e-9 && (q[1] - 0.5).abs() < 1e-9,
            "{q:?}"
        );
        // The texel grows to keep the side within max_side.
        let small = rasterise(&pts, [100.0, 190.0, 110.0, 200.0], 0.5, 10).unwrap();
        assert_eq!(small.image.dimensions(), (10, 10));
        assert!(rasterise(&[], [0.0, 0.0, 1.0, 1.0], 0.5, 64).is_none());
    }
}
