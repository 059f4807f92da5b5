//! Point colours from orthophotos (`[texture] colour_points`, issue 26): as a batch is read,
//! the points that have no colour (no RGB, or all-zero RGB, LAS's "not colourised") take the
//! colour of the orthophoto pixel under them, from the first orthophoto that covers them (IGN
//! colours LiDAR HD this way). One window per orthophoto and batch: the pixels under the
//! batch's uncoloured points.

use super::Batch;
use crate::error::Result;
use crate::texture::orthophoto::Orthophoto;
use tiling::chunk::FLAG_HAS_RGB;

/// Colours the first `n` points of `batch` that have none; returns how many took a colour.
pub fn colour_points(orthos: &[Orthophoto], batch: &mut Batch, n: usize) -> Result<u64> {
    let uncoloured = |b: &Batch, k: usize| {
        let a = &b.attrs[k];
        (a.flags & FLAG_HAS_RGB == 0 || a.rgb == [0; 3]) && b.x[k].is_finite() && b.y[k].is_finite()
    };
    let mut coloured = 0;
    for o in orthos {
        let [ox0, oy0, ox1, oy1] = o.bounds();
        // The uncoloured points' extent inside this orthophoto.
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for k in 0..n {
            let (x, y) = (batch.x[k], batch.y[k]);
            if uncoloured(batch, k) && x >= ox0 && x < ox1 && y > oy0 && y <= oy1 {
                b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
            }
        }
        let Some([c0, r0, w, h]) = (b[0] <= b[2]).then(|| o.pixel_window(b)).flatten() else {
            continue;
        };
        let (window, covered) = o.read_window_covered(c0, r0, w, h, 1)?;
        for k in 0..n {
            if !uncoloured(batch, k) {
                continue;
            }
            if let Some(c) = o.pixel_at(
                &window,
                covered.as_deref(),
                [c0, r0],
                batch.x[k],
                batch.y[k],
            ) {
                // 16 bits per channel in the store: 8-bit values scaled by 257.
                let a = &mut batch.attrs[k];
                a.rgb = c.map(|v| u16::from(v) * 257);
                a.flags |= FLAG_HAS_RGB;
                coloured += 1;
            }
        }
    }
    Ok(coloured)
}
