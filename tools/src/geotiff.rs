//! A small GeoTIFF writer for the tests and benchmarks (the `tiff` crate writes strips only):
//! 8-bit RGB, uncompressed, in strips or tiles, north up (ModelPixelScale + ModelTiepoint,
//! PixelIsArea), pixels streamed from a function so a 20k × 20k image never sits in memory;
//! optionally with internal overviews (reduced-resolution images after the first, as
//! `gdaladdo` and the COG driver write them). Files of up to 4 GiB (classic TIFF offsets).

use std::io::{BufWriter, Write};
use std::path::Path;

/// How the pixels are stored.
#[derive(Clone, Copy, Debug)]
pub enum Layout {
    /// Strips of this many rows.
    Strips(u32),
    /// Square tiles of this side (a multiple of 16).
    Tiles(u32),
}

/// Georeferencing: the top-left corner of the top-left pixel, square pixels (m), and the
/// projected CRS's EPSG code for `ProjectedCSTypeGeoKey`.
#[derive(Clone, Copy, Debug)]
pub struct Georef {
    pub origin: [f64; 2],
    pub pixel: f64,
    pub epsg: Option<u16>,
}

/// Writes a `width` × `height` RGB GeoTIFF whose pixel (x, y) is `px(x, y)`.
pub fn write(
    path: &Path,
    width: u32,
    height: u32,
    layout: Layout,
    geo: Georef,
    px: impl Fn(u32, u32) -> [u8; 3],
) -> std::io::Result<()> {
    write_with_overviews(path, width, height, layout, geo, &[], |_, x, y| px(x, y))
}

/// Writes a `width` × `height` RGB GeoTIFF with an overview for each factor of `factors`
/// (⌈width / f⌉ × ⌈height / f⌉ px, same layout, `NewSubfileType` 1). Pixel (x, y) of level
/// `f` (1: the full image) is `px(f, x, y)`.
pub fn write_with_overviews(
    path: &Path,
    width: u32,
    height: u32,
    layout: Layout,
    geo: Georef,
    factors: &[u32],
    px: impl Fn(u32, u32, u32) -> [u8; 3],
) -> std::io::Result<()> {
    let mut f = BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"II*\0")?;
    f.write_all(&8u32.to_le_bytes())?; // the first IFD follows the header
    let levels: Vec<(u32, u32, u32)> = std::iter::once(1)
        .chain(factors.iter().copied())
        .map(|k| (k, width.div_ceil(k), height.div_ceil(k)))
        .collect();
    // Each level's strip or tile sizes are known before its pixels: the IFDs go first (as in
    // a COG), then the pixels.
    let chunk_lens = |w: u32, h: u32| -> Vec<u32> {
        match layout {
            Layout::Strips(rows) => (0..h)
                .step_by(rows as usize)
                .map(|y0| rows.min(h - y0) * w * 3)
                .collect(),
            Layout::Tiles(side) => {
                vec![side * side * 3; (w.div_ceil(side) * h.div_ceil(side)) as usize]
            }
        }
    };
    // The IFDs' sizes do not depend on the offsets they hold: build them once to learn their
    // sizes, then again with the offsets.
    let build = |starts: &[u64], data_at: u64| -> Vec<Vec<u8>> {
        let mut at = data_at;
        levels
            .iter()
            .enumerate()
            .map(|(i, &(k, w, h))| {
                let counts = chunk_lens(w, h);
                let offsets = offsets_from(&mut at, &counts);
                let start = starts.get(i).copied().unwrap_or(0);
                let next = starts.get(i + 1).copied().unwrap_or(0) as u32;
                let kind = Kind {
                    compression: 1,
                    photometric: 2,
                    overview: k > 1,
                };
                ifd(start, w, h, layout, kind, geo, &offsets, &counts, next)
            })
            .collect()
    };
    let sizes: Vec<u64> = build(&[], 0).iter().map(|b| b.len() as u64).collect();
    let mut starts = vec![8u64];
    for s in &sizes {
        starts.push(starts.last().unwrap() + s);
    }
    let data_at = starts.pop().unwrap();
    let total: u64 = levels
        .iter()
        .map(|&(_, w, h)| chunk_lens(w, h).iter().map(|&c| u64::from(c)).sum::<u64>())
        .sum();
    assert!(
        data_at + total < u64::from(u32::MAX),
        "classic TIFF holds 4 GiB"
    );
    let ifds = build(&starts, data_at);
    for blob in &ifds {
        f.write_all(blob)?;
    }
    let mut row = Vec::new();
    for &(k, w, h) in &levels {
        match layout {
            Layout::Strips(_) => {
                for y in 0..h {
                    row.clear();
                    for x in 0..w {
                        row.extend_from_slice(&px(k, x, y));
                    }
                    f.write_all(&row)?;
                }
            }
            Layout::Tiles(side) => {
                for ty in 0..h.div_ceil(side) {
                    for tx in 0..w.div_ceil(side) {
                        for y in ty * side..(ty + 1) * side {
                            row.clear();
                            for x in tx * side..(tx + 1) * side {
                                // Edge tiles are padded to the full tile.
                                let c = if x < w && y < h { px(k, x, y) } else { [0; 3] };
                                row.extend_from_slice(&c);
                            }
                            f.write_all(&row)?;
                        }
                    }
                }
            }
        }
    }
    f.flush()
}

/// The offsets of chunks of `counts` bytes laid end to end from `at` (advanced past them).
fn offsets_from(at: &mut u64, counts: &[u32]) -> Vec<u32> {
    counts
        .iter()
        .map(|&c| {
            let o = *at as u32;
            *at += u64::from(c);
            o
        })
        .collect()
}

/// How an image's pixels are coded.
#[derive(Clone, Copy)]
struct Kind {
    /// TIFF `Compression` (1 none, 7 JPEG).
    compression: u16,
    /// TIFF `PhotometricInterpretation` (2 RGB, 6 YCbCr).
    photometric: u16,
    /// A reduced-resolution image: no georeferencing, `NewSubfileType` 1.
    overview: bool,
}

/// Writes a `width` × `height` GeoTIFF in JPEG-compressed tiles of `side` px (each a whole
/// JFIF stream of quality `quality`, so YCbCr with chroma subsampled, `Photometric` 6, as GDAL
/// writes `COMPRESS=JPEG PHOTOMETRIC=YCBCR`) whose pixel (x, y) is `px(x, y)`.
pub fn write_jpeg_tiles(
    path: &Path,
    width: u32,
    height: u32,
    side: u32,
    geo: Georef,
    quality: u8,
    px: impl Fn(u32, u32) -> [u8; 3],
) -> std::io::Result<()> {
    let mut tiles = Vec::new();
    for ty in 0..height.div_ceil(side) {
        for tx in 0..width.div_ceil(side) {
            let tile = image::RgbImage::from_fn(side, side, |x, y| {
                let (x, y) = (
                    (tx * side + x).min(width - 1),
                    (ty * side + y).min(height - 1),
                );
                image::Rgb(px(x, y))
            });
            let mut bytes = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality)
                .encode_image(&tile)
                .map_err(std::io::Error::other)?;
            if bytes.len() % 2 == 1 {
                bytes.push(0);
            }
            tiles.push(bytes);
        }
    }
    let counts: Vec<u32> = tiles.iter().map(|t| t.len() as u32).collect();
    let kind = Kind {
        compression: 7,
        photometric: 6,
        overview: false,
    };
    let layout = Layout::Tiles(side);
    let size = ifd(0, width, height, layout, kind, geo, &counts, &counts, 0).len() as u64;
    let offsets = offsets_from(&mut (8 + size), &counts);
    let mut f = BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"II*\0")?;
    f.write_all(&8u32.to_le_bytes())?;
    f.write_all(&ifd(
        8, width, height, layout, kind, geo, &offsets, &counts, 0,
    ))?;
    for t in &tiles {
        f.write_all(t)?;
    }
    f.flush()
}

/// One image file directory at byte `start`, its long values after its entries.
#[allow(clippy::too_many_arguments)]
fn ifd(
    start: u64,
    width: u32,
    height: u32,
    layout: Layout,
    kind: Kind,
    geo: Georef,
    offsets: &[u32],
    counts: &[u32],
    next: u32,
) -> Vec<u8> {
    let shorts = |v: &[u16]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    let longs = |v: &[u32]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    let doubles = |v: &[f64]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    const SHORT: u16 = 3;
    const LONG: u16 = 4;
    const DOUBLE: u16 = 12;
    // (tag, type, count, inline value or bytes stored after the entries)
    enum V {
        Inline(u32),
        Bytes(Vec<u8>),
    }
    let mut entries: Vec<(u16, u16, u32, V)> = vec![
        (256, LONG, 1, V::Inline(width)),
        (257, LONG, 1, V::Inline(height)),
        (258, SHORT, 3, V::Bytes(shorts(&[8, 8, 8]))),
        (259, SHORT, 1, V::Inline(u32::from(kind.compression))),
        (262, SHORT, 1, V::Inline(u32::from(kind.photometric))),
        (277, SHORT, 1, V::Inline(3)),
        (284, SHORT, 1, V::Inline(1)),
    ];
    let list = |v: &[u32]| {
        if v.len() == 1 {
            V::Inline(v[0])
        } else {
            V::Bytes(longs(v))
        }
    };
    let n = offsets.len() as u32;
    match layout {
        Layout::Strips(rows) => {
            entries.push((273, LONG, n, list(offsets)));
            entries.push((278, LONG, 1, V::Inline(rows)));
            entries.push((279, LONG, n, list(counts)));
        }
        Layout::Tiles(side) => {
            entries.push((322, LONG, 1, V::Inline(side)));
            entries.push((323, LONG, 1, V::Inline(side)));
            entries.push((324, LONG, n, list(offsets)));
            entries.push((325, LONG, n, list(counts)));
        }
    }
    if kind.overview {
        entries.push((254, LONG, 1, V::Inline(1)));
    } else {
        entries.push((
            33550,
            DOUBLE,
            3,
            V::Bytes(doubles(&[geo.pixel, geo.pixel, 0.0])),
        ));
        entries.push((
            33922,
            DOUBLE,
            6,
            V::Bytes(doubles(&[0.0, 0.0, 0.0, geo.origin[0], geo.origin[1], 0.0])),
        ));
        // GeoKeyDirectory 1.1.0: GTModelType projected, GTRasterType PixelIsArea,
        // ProjectedCSType.
        let mut keys: Vec<u16> = vec![1, 1, 0, 2, 1024, 0, 1, 1, 1025, 0, 1, 1];
        if let Some(c) = geo.epsg {
            keys.extend([3072, 0, 1, c]);
            keys[3] = 3;
        }
        let nk = keys.len() as u32;
        entries.push((34735, SHORT, nk, V::Bytes(shorts(&keys))));
    }
    entries.sort_by_key(|e| e.0);
    let head = 2 + 12 * entries.len() as u64 + 4;
    let mut extra: Vec<u8> = Vec::new();
    let mut out = Vec::new();
    out.extend((entries.len() as u16).to_le_bytes());
    for (tag, ty, count, value) in entries {
        out.extend(tag.to_le_bytes());
        out.extend(ty.to_le_bytes());
        out.extend(count.to_le_bytes());
        match value {
            // A single SHORT sits in the entry's first two bytes.
            V::Inline(v) if ty == SHORT => {
                out.extend((v as u16).to_le_bytes());
                out.extend([0, 0]);
            }
            V::Inline(v) => out.extend(v.to_le_bytes()),
            V::Bytes(b) => {
                out.extend(((start + head + extra.len() as u64) as u32).to_le_bytes());
                extra.extend(b);
                if extra.len() % 2 == 1 {
                    extra.push(0);
                }
            }
        }
    }
    out.extend(next.to_le_bytes());
    out.extend(extra);
    out
}

/// Writes `img` as a GeoTIFF in strips of 16 rows.
pub fn write_image(path: &Path, img: &image::RgbImage, geo: Georef) -> std::io::Result<()> {
    write(
        path,
        img.width(),
        img.height(),
        Layout::Strips(16),
        geo,
        |x, y| img.get_pixel(x, y).0,
    )
}
