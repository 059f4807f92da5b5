//! The pictures of `citytile compare`'s report, drawn by a small software rasteriser and
//! written as PNG: a top-down view of a mesh coloured by its error (grey under 1 m, a jet
//! ramp above, as the paper's Fig. 5), and a histogram of distances.

use crate::mesh::Mesh;

/// Errors below this are drawn grey (m).
pub const GREY_BELOW: f64 = 1.0;
/// The jet ramp reaches red here (m).
pub const RED_AT: f64 = 10.0;

/// A top-down orthographic view of a region: the highest surface at each pixel.
pub struct Canvas {
    w: usize,
    h: usize,
    lo: [f64; 2],
    px: f64,
    depth: Vec<f64>,
    rgb: Vec<[u8; 3]>,
}

impl Canvas {
    /// A canvas over `lo..hi` (x, y in metres) whose longer side has `max_side` pixels.
    pub fn new(lo: [f64; 2], hi: [f64; 2], max_side: usize) -> Canvas {
        let ext = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9);
        let px = ext / max_side.max(1) as f64;
        let w = (((hi[0] - lo[0]) / px).ceil() as usize).clamp(1, max_side.max(1));
        let h = (((hi[1] - lo[1]) / px).ceil() as usize).clamp(1, max_side.max(1));
        Canvas {
            w,
            h,
            lo,
            px,
            depth: vec![f64::NEG_INFINITY; w * h],
            rgb: vec![[255, 255, 255]; w * h],
        }
    }

    /// Size in pixels (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.w, self.h)
    }

    /// Pixels some face covers.
    pub fn covered(&self) -> usize {
        self.depth.iter().filter(|d| d.is_finite()).count()
    }

    /// The colour at pixel (column, row from the top).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        self.rgb[y * self.w + x]
    }

    /// Draws `mesh` with one error (m) per face, lit from the north-west so relief shows.
    pub fn draw(&mut self, mesh: &Mesh, face_error: &[f64]) {
        const LIGHT: [f64; 3] = [-0.40, 0.40, 0.82];
        for (f, &err) in mesh.faces.iter().zip(face_error) {
            let v = f.map(|i| mesh.vertices[i as usize]);
            let n = glam::DVec3::from(mesh.face_cross(f));
            let len = n.length();
            let lit = if len > 0.0 {
                (n.dot(LIGHT.into()) / len).abs()
            } else {
                1.0
            };
            let shade = 0.35 + 0.65 * lit;
            let c = error_colour(err).map(|c| (f64::from(c) * shade).round() as u8);
            // Pixel coordinates: x to the right, y down from the top (north).
            let q: [[f64; 3]; 3] = v.map(|p| {
                [
                    (p[0] - self.lo[0]) / self.px,
                    self.h as f64 - (p[1] - self.lo[1]) / self.px,
                    p[2],
                ]
            });
            self.fill(q, c);
        }
    }

    /// Fills the pixels whose centre lies in triangle `q` (pixel coordinates and height)
    /// where it is the highest surface so far.
    fn fill(&mut self, q: [[f64; 3]; 3], c: [u8; 3]) {
        let area =
            (q[1][0] - q[0][0]) * (q[2][1] - q[0][1]) - (q[2][0] - q[0][0]) * (q[1][1] - q[0][1]);
        if area.abs() < 1e-12 {
            return;
        }
        let x0 = q
            .iter()
            .map(|p| p[0])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let x1 = (q
            .iter()
            .map(|p| p[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as usize)
            .min(self.w);
        let y0 = q
            .iter()
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let y1 = (q
            .iter()
            .map(|p| p[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil() as usize)
            .min(self.h);
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let w0 = ((q[1][0] - px) * (q[2][1] - py) - (q[2][0] - px) * (q[1][1] - py)) / area;
                let w1 = ((q[2][0] - px) * (q[0][1] - py) - (q[0][0] - px) * (q[2][1] - py)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * q[0][2] + w1 * q[1][2] + w2 * q[2][2];
                let i = y * self.w + x;
                if z > self.depth[i] {
                    self.depth[i] = z;
                    self.rgb[i] = c;
                }
            }
        }
    }

    /// The picture as PNG bytes.
    pub fn png(&self) -> Vec<u8> {
        let flat: Vec<u8> = self.rgb.iter().flatten().copied().collect();
        encode_png(self.w, self.h, &flat)
    }
}

/// Grey under [`GREY_BELOW`], then jet from blue at 1 m to red at [`RED_AT`] and beyond.
pub fn error_colour(e: f64) -> [u8; 3] {
    if e.is_nan() || e < GREY_BELOW {
        return [200, 200, 200];
    }
    let t = ((e - GREY_BELOW) / (RED_AT - GREY_BELOW)).clamp(0.0, 1.0);
    // Jet: blue → cyan → yellow → red.
    let ch = |c: f64| ((1.5 - (4.0 * t - c).abs()).clamp(0.0, 1.0) * 255.0).round() as u8;
    [ch(3.0), ch(2.0), ch(1.0)]
}

/// Counts of `d` in `bins` equal bins over `[0, top]` (larger values in the last).
pub fn histogram(d: &[f64], top: f64, bins: usize) -> Vec<u64> {
    let mut h = vec![0u64; bins.max(1)];
    let top = if top > 0.0 { top } else { 1.0 };
    for &x in d {
        let b = ((x / top) * h.len() as f64) as usize;
        let n = h.len();
        h[b.min(n - 1)] += 1;
    }
    h
}

/// A bar chart of `counts` (`w` × `h` pixels, bars dark blue on white, a baseline).
pub fn histogram_png(counts: &[u64], w: usize, h: usize) -> Vec<u8> {
    let mut px = vec![255u8; w * h * 3];
    let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let n = counts.len().max(1);
    for x in 0..w {
        let c = counts.get(x * n / w).copied().unwrap_or(0) as f64;
        let bar = ((c / top) * (h as f64 - 2.0)).round() as usize;
        for y in 0..h {
            let from_bottom = h - 1 - y;
            let colour = if from_bottom == 0 {
                [0, 0, 0]
            } else if from_bottom <= bar {
                [40, 70, 160]
            } else {
                continue;
            };
            let i = (y * w + x) * 3;
            px[i..i + 3].copy_from_slice(&colour);
        }
    }
    encode_png(w, h, &px)
}

fn encode_png(w: usize, h: usize, rgb: &[u8]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    image::RgbImage::from_raw(w as u32, h as u32, rgb.to_vec())
        .expect("buffer matches size")
        .write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG to memory");
    out.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two squares, a low one with small error and a higher one with a large error over its
    /// right half: top-down, the high face wins where they overlap, colours follow the ramp,
    /// and the PNG decodes to the same pixels.
    #[test]
    fn draws_the_highest_face_in_its_error_colour() {
        let quad = |x0: f64, x1: f64, z: f64| Mesh {
            vertices: vec![[x0, 0.0, z], [x1, 0.0, z], [x1, 10.0, z], [x0, 10.0, z]],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            density: None,
        };
        let mut c = Canvas::new([0.0, 0.0], [10.0, 10.0], 100);
        assert_eq!(c.size(), (100, 100));
        c.draw(&quad(0.0, 10.0, 0.0), &[0.1, 0.1]);
        c.draw(&quad(5.0, 10.0, 5.0), &[20.0, 20.0]);
        assert_eq!(c.covered(), 100 * 100);
        let left = c.pixel(20, 50);
        assert!(left[0] == left[1] && left[1] == left[2], "grey: {left:?}");
        let right = c.pixel(80, 50);
        assert!(right[0] > 100 && right[2] < 50, "red: {right:?}");
        let png = c.png();
        let back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(back.get_pixel(80, 50).0, right);
        assert_eq!(error_colour(0.5), [200, 200, 200]);
        let blue = error_colour(1.0);
        assert!(blue[2] > 100 && blue[0] == 0 && blue[1] == 0, "{blue:?}");
        assert_eq!(error_colour(50.0), error_colour(RED_AT));
    }

    #[test]
    fn histogram_counts_every_value() {
        let d = [0.0, 0.05, 0.15, 0.95, 3.0];
        let h = histogram(&d, 1.0, 10);
        assert_eq!(h.iter().sum::<u64>(), 5);
        assert_eq!((h[0], h[1], h[9]), (2, 1, 2));
        let png = histogram_png(&h, 200, 50);
        assert_eq!(image::load_from_memory(&png).unwrap().width(), 200);
    }
}
