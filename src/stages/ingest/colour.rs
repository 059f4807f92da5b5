//! Point colours and NDVI from orthophotos (issue 26). As a batch is read, the points that
//! have no colour (no RGB, or all-zero RGB, LAS's "not colourised") take the colour of the
//! orthophoto pixel under them (`[texture] colour_points`), from the first orthophoto that
//! covers them (IGN colours LiDAR HD this way); with `[texture] infrared`, every point takes
//! the NDVI of the infrared pixel under it, (NIR − red) / (NIR + red). One window per
//! orthophoto and batch: the pixels under the batch's points that need one.

use crate::cloud::Batch;
use crate::error::Result;
use crate::texture::orthophoto::Orthophoto;
use tiling::chunk::{ndvi_code, FLAG_HAS_RGB};

/// Colours the first `n` points of `batch` that have none; returns how many took a colour.
pub fn colour_points(orthos: &[Orthophoto], batch: &mut Batch, n: usize) -> Result<u64> {
    let uncoloured = |b: &Batch, k: usize| {
        let a = &b.attrs[k];
        a.flags & FLAG_HAS_RGB == 0 || a.rgb == [0; 3]
    };
    under_points(orthos, batch, n, uncoloured, |a, c| {
        // 16 bits per channel in the store: 8-bit values scaled by 257.
        a.rgb = c.map(|v| u16::from(v) * 257);
        a.flags |= FLAG_HAS_RGB;
    })
}

/// Gives the first `n` points of `batch` the NDVI of the pixel under them in `infrared`
/// (opened with bands near infrared, red, red); returns how many took one.
pub fn ndvi_points(infrared: &[Orthophoto], batch: &mut Batch, n: usize) -> Result<u64> {
    under_points(
        infrared,
        batch,
        n,
        |b, k| b.attrs[k].ndvi == 0,
        |a, c| {
            let (nir, red) = (f32::from(c[0]), f32::from(c[1]));
            let ndvi = if nir + red > 0.0 {
                (nir - red) / (nir + red)
            } else {
                0.0
            };
            a.ndvi = ndvi_code(ndvi);
        },
    )
}

/// Calls `put` with the pixel under each of the first `n` points of `batch` that `wants` one,
/// from the first of `orthos` that covers it; returns how many took one.
fn under_points(
    orthos: &[Orthophoto],
    batch: &mut Batch,
    n: usize,
    wants: impl Fn(&Batch, usize) -> bool,
    put: impl Fn(&mut tiling::chunk::PointRecord, [u8; 3]),
) -> Result<u64> {
    let wants = |b: &Batch, k: usize| b.x[k].is_finite() && b.y[k].is_finite() && wants(b, k);
    let mut done = 0;
    for o in orthos {
        let [ox0, oy0, ox1, oy1] = o.bounds();
        // The extent of the points that want a pixel, inside this orthophoto.
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for k in 0..n {
            let (x, y) = (batch.x[k], batch.y[k]);
            if wants(batch, k) && x >= ox0 && x < ox1 && y > oy0 && y <= oy1 {
                b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
            }
        }
        let Some([c0, r0, w, h]) = (b[0] <= b[2]).then(|| o.pixel_window(b)).flatten() else {
            continue;
        };
        let (window, covered) = o.read_window_covered(c0, r0, w, h, 1)?;
        for k in 0..n {
            if !wants(batch, k) {
                continue;
            }
            let (x, y) = (batch.x[k], batch.y[k]);
            if let Some(c) = o.pixel_at(&window, covered.as_deref(), [c0, r0], x, y) {
                put(&mut batch.attrs[k], c);
                done += 1;
            }
        }
    }
    Ok(done)
}
