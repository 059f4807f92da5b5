//! A small GeoTIFF writer for the tests and benchmarks (the `tiff` crate writes strips only):
//! 8-bit RGB, uncompressed, in strips or tiles, north up (ModelPixelScale + ModelTiepoint,
//! PixelIsArea), pixels streamed from a function so a 20k × 20k image never sits in memory.
//! Files of up to 4 GiB (classic TIFF offsets).

use std::io::{BufWriter, Seek, SeekFrom, Write};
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
    let mut f = BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"II*\0")?;
    f.write_all(&0u32.to_le_bytes())?; // IFD offset, patched at the end
    let mut pos: u64 = 8;
    let (mut offsets, mut counts) = (Vec::new(), Vec::new());
    let mut row = Vec::new();
    match layout {
        Layout::Strips(rows) => {
            for y0 in (0..height).step_by(rows as usize) {
                let n = rows.min(height - y0);
                offsets.push(pos as u32);
                for y in y0..y0 + n {
                    row.clear();
                    for x in 0..width {
                        row.extend_from_slice(&px(x, y));
                    }
                    f.write_all(&row)?;
                }
                let len = u64::from(n) * u64::from(width) * 3;
                counts.push(len as u32);
                pos += len;
            }
        }
        Layout::Tiles(side) => {
            for ty in 0..height.div_ceil(side) {
                for tx in 0..width.div_ceil(side) {
                    offsets.push(pos as u32);
                    for y in ty * side..(ty + 1) * side {
                        row.clear();
                        for x in tx * side..(tx + 1) * side {
                            // Edge tiles are padded to the full tile.
                            let c = if x < width && y < height {
                                px(x, y)
                            } else {
                                [0; 3]
                            };
                            row.extend_from_slice(&c);
                        }
                        f.write_all(&row)?;
                    }
                    let len = u64::from(side) * u64::from(side) * 3;
                    counts.push(len as u32);
                    pos += len;
                }
            }
        }
    }
    assert!(pos < u64::from(u32::MAX), "classic TIFF holds 4 GiB");
    // Values too long for an entry go after the image data, then the IFD.
    let mut extra: Vec<u8> = Vec::new();
    let extra_at = pos;
    let mut put = |bytes: Vec<u8>| -> u32 {
        while !extra.len().is_multiple_of(2) {
            extra.push(0);
        }
        let at = extra_at + extra.len() as u64;
        extra.extend(bytes);
        at as u32
    };
    let shorts = |v: &[u16]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    let longs = |v: &[u32]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    let doubles = |v: &[f64]| v.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>();
    const SHORT: u16 = 3;
    const LONG: u16 = 4;
    const DOUBLE: u16 = 12;
    // (tag, type, count, value or offset)
    let mut entries: Vec<(u16, u16, u32, u32)> = vec![
        (256, LONG, 1, width),
        (257, LONG, 1, height),
        (258, SHORT, 3, put(shorts(&[8, 8, 8]))),
        (259, SHORT, 1, 1),
        (262, SHORT, 1, 2),
        (277, SHORT, 1, 3),
        (284, SHORT, 1, 1),
    ];
    let list = |put: &mut dyn FnMut(Vec<u8>) -> u32, v: &[u32]| {
        if v.len() == 1 {
            v[0]
        } else {
            put(longs(v))
        }
    };
    let n = offsets.len() as u32;
    match layout {
        Layout::Strips(rows) => {
            entries.push((273, LONG, n, list(&mut put, &offsets)));
            entries.push((278, LONG, 1, rows));
            entries.push((279, LONG, n, list(&mut put, &counts)));
        }
        Layout::Tiles(side) => {
            entries.push((322, LONG, 1, side));
            entries.push((323, LONG, 1, side));
            entries.push((324, LONG, n, list(&mut put, &offsets)));
            entries.push((325, LONG, n, list(&mut put, &counts)));
        }
    }
    entries.push((33550, DOUBLE, 3, put(doubles(&[geo.pixel, geo.pixel, 0.0]))));
    entries.push((
        33922,
        DOUBLE,
        6,
        put(doubles(&[0.0, 0.0, 0.0, geo.origin[0], geo.origin[1], 0.0])),
    ));
    // GeoKeyDirectory 1.1.0: GTModelType projected, GTRasterType PixelIsArea, ProjectedCSType.
    let mut keys: Vec<u16> = vec![1, 1, 0, 2, 1024, 0, 1, 1, 1025, 0, 1, 1];
    if let Some(c) = geo.epsg {
        keys.extend([3072, 0, 1, c]);
        keys[3] = 3;
    }
    let nk = keys.len() as u32;
    entries.push((34735, SHORT, nk, put(shorts(&keys))));
    entries.sort_by_key(|e| e.0);
    f.write_all(&extra)?;
    let mut ifd_at = extra_at + extra.len() as u64;
    if !ifd_at.is_multiple_of(2) {
        f.write_all(&[0])?;
        ifd_at += 1;
    }
    f.write_all(&(entries.len() as u16).to_le_bytes())?;
    for (tag, ty, count, value) in entries {
        f.write_all(&tag.to_le_bytes())?;
        f.write_all(&ty.to_le_bytes())?;
        f.write_all(&count.to_le_bytes())?;
        // A single SHORT sits in the entry's first two bytes.
        if ty == SHORT && count == 1 {
            f.write_all(&(value as u16).to_le_bytes())?;
            f.write_all(&[0, 0])?;
        } else {
            f.write_all(&value.to_le_bytes())?;
        }
    }
    f.write_all(&0u32.to_le_bytes())?; // no next IFD
    f.seek(SeekFrom::Start(4))?;
    f.write_all(&(ifd_at as u32).to_le_bytes())?;
    f.flush()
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
