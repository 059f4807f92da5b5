//! Orthophotos as texture sources (issue 26): a georeferenced image looking straight down is a
//! camera with a parallel projection ([`Model::Orthographic`]) whose pixel grid is the image's
//! georeferencing, so view selection, the depth test and the atlas treat it like any photo.
//!
//! Georeferencing, in this order: the GeoTIFF tags (GeoTIFF 1.1 §7.3: `ModelPixelScale` with
//! `ModelTiepoint`, or `ModelTransformation`; `GTRasterTypeGeoKey` = PixelIsPoint moves the
//! tie point from a pixel's corner to its centre), else a world file beside the image (`.tfw`,
//! `.tifw`, `.jgw`, `.jpgw`, `.pgw`, `.pngw`, `.wld`: six lines A, D, B, E, C, F with C, F the
//! centre of the top-left pixel). Only north-up images (no rotation terms) are read.
//!
//! Out of core: a TIFF is read by window, decoding only the strips or tiles the window
//! overlaps, so a node of a city-wide tiled orthophoto costs its own pixels, not the image's.
//! JPEG and PNG images are decoded whole (give a tiled GeoTIFF for large mosaics).

use super::camera::View;
use super::ortho_warp::{Grid, Warp};
use crate::error::{Error, Io, Result};
use image::RgbImage;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use tiff::decoder::{ChunkType, Decoder, DecodingResult};
use tiff::tags::Tag;

/// GeoTIFF tags and keys (GeoTIFF 1.1, OGC 19-008r4, §7.1 and Annex B).
const GEO_KEY_DIRECTORY: u16 = 34735;
const MODEL_PIXEL_SCALE: u16 = 33550;
const MODEL_TIEPOINT: u16 = 33922;
const MODEL_TRANSFORMATION: u16 = 34264;
const GT_RASTER_TYPE: u16 = 1025;
const GEOGRAPHIC_CRS: u16 = 2048;
const PROJECTED_CRS: u16 = 3072;
const PIXEL_IS_POINT: u16 = 2;
const USER_DEFINED: u16 = 32767;

/// One georeferenced, north-up image. Its grid (size, origin, pixel) is the file's, or, once
/// [`Self::reproject`]ed, the grid in the region's CRS it is read through.
#[derive(Clone, Debug)]
pub struct Orthophoto {
    /// The image file.
    pub path: PathBuf,
    /// Size (px).
    pub width: u32,
    /// Size (px).
    pub height: u32,
    /// World x, y of the top-left corner of the top-left pixel.
    pub origin: [f64; 2],
    /// Pixel size (m) along x (east) and y (south), both positive.
    pub pixel: [f64; 2],
    /// The image's own CRS and grid when it is read through another CRS's grid.
    warp: Option<Warp>,
    /// The EPSG code the GeoTIFF keys give for its projected CRS, else its geographic one
    /// (`None`: none or user-defined).
    pub epsg: Option<u16>,
    /// Bands (0-based) read as red, green, blue.
    bands: [usize; 3],
    /// Decoded by window (TIFF) or whole.
    tiff: bool,
    /// The TIFF's overviews (reduced-resolution images after the first, as `gdaladdo` and
    /// COGs hold them), largest first.
    overviews: Vec<Overview>,
}

/// A reduced-resolution copy of the image inside its TIFF.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Overview {
    /// Index of its image file directory.
    ifd: usize,
    width: u32,
    height: u32,
}

impl Orthophoto {
    /// Opens `path` and reads its size and georeferencing; `bands` (0-based) give red, green,
    /// blue. Every mistake is an input error naming the file.
    pub fn open(path: &Path, bands: [usize; 3]) -> Result<Orthophoto> {
        let bytes_len = std::fs::metadata(path)
            .map_err(|e| Error::io(Io::Read, path, e))?
            .len();
        let is_tiff = {
            let mut head = [0u8; 4];
            use std::io::Read;
            let mut f = File::open(path).map_err(|e| Error::io(Io::Read, path, e))?;
            let n = f
                .read(&mut head)
                .map_err(|e| Error::io(Io::Read, path, e))?;
            n == 4
                && (head == *b"II*\0"
                    || head == *b"MM\0*"
                    || head == *b"II+\0"
                    || head == *b"MM\0+")
        };
        let mut overviews = Vec::new();
        let (width, height, geo, samples) = if is_tiff {
            let mut d = decoder(path)?;
            let (w, h) = d.dimensions().map_err(|e| bad_tiff(path, e))?;
            let samples = samples_per_pixel(&mut d, path)?;
            check_chunks_in_file(&mut d, path, bytes_len)?;
            let geo = geotiff_georef(&mut d, path)?;
            overviews = read_overviews(&mut d, path, bytes_len, samples, [w, h])?;
            (w, h, geo, samples)
        } else {
            let (w, h) = image::image_dimensions(path).map_err(|e| {
                Error::input(path, format!("cannot read the image ({e}); give a GeoTIFF, or a TIFF, JPEG or PNG with a world file"))
            })?;
            (w, h, None, 3)
        };
        let (origin, pixel, epsg) = match geo {
            Some(g) => g,
            None => {
                let (o, p) = world_file(path)?.ok_or_else(|| {
                    Error::input(
                        path,
                        "the image has no georeferencing: no GeoTIFF tags (ModelPixelScale with \
                         ModelTiepoint, or ModelTransformation) and no world file beside it \
                         (.tfw, .jgw, .pgw or .wld); add one (gdal_translate -co TFW=YES writes it)",
                    )
                })?;
                (o, p, None)
            }
        };
        if let Some(&b) = bands.iter().find(|&&b| b >= samples) {
            return Err(Error::input(
                path,
                format!(
                    "[texture] orthophoto_bands asks for band {} but the image has {samples}",
                    b + 1
                ),
            ));
        }
        Ok(Orthophoto {
            path: path.to_path_buf(),
            width,
            height,
            origin,
            pixel,
            epsg,
            bands: if samples == 1 { [0; 3] } else { bands },
            tiff: is_tiff,
            overviews,
            warp: None,
        })
    }

    /// This image (in `image_crs`) read through a north-up grid in `region_crs` that holds its
    /// footprint ([`Warp`]); pixels of that grid beyond the footprint hold no data
    /// ([`Self::read_window_covered`]).
    pub fn reproject(mut self, image_crs: &str, region_crs: &str) -> Result<Orthophoto> {
        let warp = Warp {
            region_crs: region_crs.to_string(),
            image_crs: image_crs.to_string(),
            image: self.grid(),
        };
        let g = warp.region_grid(&self.path)?;
        (self.origin, self.pixel, self.width, self.height) = (g.origin, g.pixel, g.width, g.height);
        self.warp = Some(warp);
        Ok(self)
    }

    /// The grid it is read through (the file's unless reprojected).
    fn grid(&self) -> Grid {
        Grid {
            origin: self.origin,
            pixel: self.pixel,
            width: self.width,
            height: self.height,
        }
    }

    /// The file's size (px).
    fn file_size(&self) -> [u32; 2] {
        match &self.warp {
            Some(w) => [w.image.width, w.image.height],
            None => [self.width, self.height],
        }
    }

    /// Size, grid, CRS key and bands: what its pixels' places depend on besides its bytes.
    pub fn describe(&self) -> String {
        let warp = self
            .warp
            .as_ref()
            .map(|w| format!(" from {} {:?}", w.image_crs, w.image));
        format!(
            "{}x{} {:?} {:?} {:?} {:?}{}",
            self.width,
            self.height,
            self.origin,
            self.pixel,
            self.epsg,
            self.bands,
            warp.unwrap_or_default()
        )
    }

    /// The colour (8 bits) of the pixel under world point (x, y) in `window` (this image's
    /// pixels from (`x0`, `y0`), with the pixels `covered` holding data, `None`: all), `None`
    /// outside it or where it holds no data.
    pub fn pixel_at(
        &self,
        window: &RgbImage,
        covered: Option<&[bool]>,
        [x0, y0]: [u32; 2],
        x: f64,
        y: f64,
    ) -> Option<[u8; 3]> {
        let col = ((x - self.origin[0]) / self.pixel[0]).floor() - f64::from(x0);
        let row = ((self.origin[1] - y) / self.pixel[1]).floor() - f64::from(y0);
        let inside = col >= 0.0
            && row >= 0.0
            && col < f64::from(window.width())
            && row < f64::from(window.height());
        let (col, row) = (col as u32, row as u32);
        let has_data = || covered.is_none_or(|c| c[(row * window.width() + col) as usize]);
        (inside && has_data()).then(|| window.get_pixel(col, row).0)
    }

    /// The pixel rectangle `[x0, y0, w, h]` holding the world rectangle `[x0, y0, x1, y1]`,
    /// clipped to the image; `None` when they do not meet.
    pub fn pixel_window(&self, b: [f64; 4]) -> Option<[u32; 4]> {
        let c0 = ((b[0] - self.origin[0]) / self.pixel[0]).floor().max(0.0);
        let c1 = ((b[2] - self.origin[0]) / self.pixel[0]).floor() + 1.0;
        let r0 = ((self.origin[1] - b[3]) / self.pixel[1]).floor().max(0.0);
        let r1 = ((self.origin[1] - b[1]) / self.pixel[1]).floor() + 1.0;
        let (c1, r1) = (
            c1.min(f64::from(self.width)),
            r1.min(f64::from(self.height)),
        );
        (c1 > c0 && r1 > r0).then_some([c0 as u32, r0 as u32, (c1 - c0) as u32, (r1 - r0) as u32])
    }

    /// The world rectangle `[x0, y0, x1, y1]` the image covers.
    pub fn bounds(&self) -> [f64; 4] {
        [
            self.origin[0],
            self.origin[1] - self.pixel[1] * f64::from(self.height),
            self.origin[0] + self.pixel[0] * f64::from(self.width),
            self.origin[1],
        ]
    }

    /// The image as a camera looking straight down from [`super::point_raster::PLANE_HEIGHT`]: camera x east,
    /// y south, z down, pixel (col, row) = ((x − x₀)/sx, (y₀ − y)/sy).
    pub fn view(&self) -> View {
        super::point_raster::straight_down(self.origin, self.pixel, self.width, self.height)
    }

    /// The pixels `[x0, x0 + w) × [y0, y0 + h)` (inside the image) as RGB, 8 bits (16-bit
    /// samples scaled), reduced `step` times: pixel (i, j) of the result is the mean of the
    /// window's pixels in the `step` × `step` block at (i·step, j·step) (the last blocks are
    /// cut by the window). A TIFF decodes only the strips or tiles the window overlaps, one at
    /// a time, so memory holds the result and one of them; with overviews, a reduced window
    /// is read from the smallest overview at least `step` times finer than the result (see
    /// [`Self::read_overview_window`]), so its cost follows the result, not the window.
    pub fn read_window(&self, x0: u32, y0: u32, w: u32, h: u32, step: u32) -> Result<RgbImage> {
        Ok(self.read_window_covered(x0, y0, w, h, step)?.0)
    }

    /// [`Self::read_window`], and which of its pixels hold data (row-major; `None`: all). A
    /// reprojected image's pixels beyond its footprint hold none (their colour is the nearest
    /// edge pixel's, so a texel filtered across the edge does not darken).
    pub fn read_window_covered(
        &self,
        x0: u32,
        y0: u32,
        w: u32,
        h: u32,
        step: u32,
    ) -> Result<(RgbImage, Option<Vec<bool>>)> {
        let step = step.max(1);
        if x0 + w > self.width || y0 + h > self.height || w == 0 || h == 0 {
            return Err(Error::Internal(format!(
                "{}: window {x0},{y0} {w}×{h} outside the {}×{} image",
                self.path.display(),
                self.width,
                self.height
            )));
        }
        match &self.warp {
            None => Ok((self.read_file_window([x0, y0, w, h], step)?, None)),
            Some(warp) => {
                let (img, covered) = self.read_warped(warp, [x0, y0, w, h], step)?;
                Ok((img, Some(covered)))
            }
        }
    }

    /// Pixels `[x0, x0 + w) × [y0, y0 + h)` of the file's own grid, reduced `step` times.
    fn read_file_window(&self, [x0, y0, w, h]: [u32; 4], step: u32) -> Result<RgbImage> {
        if !self.tiff {
            let img = image::open(&self.path)
                .map_err(|e| Error::input(&self.path, format!("cannot decode the image ({e})")))?
                .to_rgb8();
            return Ok(reduce_crop(&img, [x0, y0, w, h], step));
        }
        if let Some(o) = self.overview_for(step) {
            return self.read_overview_window(o, [x0, y0, w, h], step);
        }
        let mut acc = Reduction::new(w.div_ceil(step), h.div_ceil(step), step);
        let mut d = decoder(&self.path)?;
        self.read_level(&mut d, self.file_size()[0], [x0, y0, w, h], |x, y, c| {
            acc.add(x, y, c)
        })?;
        Ok(acc.finish())
    }

    /// A window of the region grid: each pixel the file's window (reduced `step` times)
    /// sampled bilinearly where its centre maps to, and whether that falls in the file.
    fn read_warped(&self, warp: &Warp, rect: [u32; 4], step: u32) -> Result<(RgbImage, Vec<bool>)> {
        let s = warp.sample(&self.path, &self.grid(), rect, step)?;
        let covered: Vec<bool> = (0..s.at.len()).map(|i| s.covered(i, &warp.image)).collect();
        let mut out = RgbImage::new(s.width, s.height);
        let Some(win) = s.image_window(&warp.image, f64::from(step)) else {
            return Ok((out, covered));
        };
        let src = self.read_file_window(win, step)?;
        let (sw, sh) = (f64::from(src.width()), f64::from(src.height()));
        let st = f64::from(step);
        for (i, p) in out.pixels_mut().enumerate() {
            let [c, r] = s.at[i];
            // The reduced window's pixel (a, b) covers file pixels from win + (a, b)·step.
            let u = ((c - f64::from(win[0])) / st - 0.5).clamp(0.0, sw - 1.0);
            let v = ((r - f64::from(win[1])) / st - 0.5).clamp(0.0, sh - 1.0);
            let (a, b) = (u.floor() as u32, v.floor() as u32);
            let (a1, b1) = ((a + 1).min(src.width() - 1), (b + 1).min(src.height() - 1));
            let (fu, fv) = (u - f64::from(a), v - f64::from(b));
            let q = |x: u32, y: u32| src.get_pixel(x, y).0.map(f64::from);
            let (c00, c10, c01, c11) = (q(a, b), q(a1, b), q(a, b1), q(a1, b1));
            p.0 = std::array::from_fn(|k| {
                let top = c00[k] + (c10[k] - c00[k]) * fu;
                let bottom = c01[k] + (c11[k] - c01[k]) * fu;
                (top + (bottom - top) * fv).round() as u8
            });
        }
        Ok((out, covered))
    }

    /// The coarsest overview whose pixels are at most `step` full-resolution pixels wide.
    fn overview_for(&self, step: u32) -> Option<Overview> {
        self.overviews
            .iter()
            .copied()
            .filter(|o| self.factor(o).iter().all(|&f| f <= f64::from(step) + 1e-9))
            .min_by_key(|o| o.width)
    }

    /// An overview's pixel size in full-resolution pixels, along x and y.
    fn factor(&self, o: &Overview) -> [f64; 2] {
        let [w, h] = self.file_size();
        [
            f64::from(w) / f64::from(o.width),
            f64::from(h) / f64::from(o.height),
        ]
    }

    /// [`Self::read_window`] from overview `o`: result pixel (i, j) is the mean of the
    /// overview's pixels whose centres fall in its full-resolution block (the one holding the
    /// block's centre when none does, as in a block cut by the window's edge).
    fn read_overview_window(
        &self,
        o: Overview,
        [x0, y0, w, h]: [u32; 4],
        step: u32,
    ) -> Result<RgbImage> {
        let [fx, fy] = self.factor(&o);
        // Per result column (row), the overview columns (rows) it averages.
        let spans = |a: u32, n: u32, f: f64, len: u32| -> Vec<(u32, u32)> {
            (0..n.div_ceil(step))
                .map(|i| {
                    let b0 = f64::from(a + i * step);
                    let b1 = f64::from((a + (i + 1) * step).min(a + n));
                    let first = (b0 / f - 0.5).ceil().max(0.0) as u32;
                    let end = ((b1 / f - 0.5).ceil().max(0.0) as u32).min(len);
                    if end > first {
                        (first, end)
                    } else {
                        let c = ((0.5 * (b0 + b1) / f) as u32).min(len - 1);
                        (c, c + 1)
                    }
                })
                .collect()
        };
        let cols = spans(x0, w, fx, o.width);
        let rows = spans(y0, h, fy, o.height);
        let (u0, v0) = (cols[0].0, rows[0].0);
        let (uw, vh) = (cols[cols.len() - 1].1 - u0, rows[rows.len() - 1].1 - v0);
        let mut window = RgbImage::new(uw, vh);
        let mut d = decoder(&self.path)?;
        d.seek_to_image(o.ifd)
            .map_err(|e| bad_tiff_at(&self.path, format!("overview {}", o.ifd), e))?;
        self.read_level(&mut d, o.width, [u0, v0, uw, vh], |x, y, c| {
            window.put_pixel(x, y, image::Rgb(c))
        })?;
        let mut out = RgbImage::new(cols.len() as u32, rows.len() as u32);
        for (j, &(va, vb)) in rows.iter().enumerate() {
            for (i, &(ua, ub)) in cols.iter().enumerate() {
                let mut sum = [0u32; 3];
                for v in va..vb {
                    for u in ua..ub {
                        let c = window.get_pixel(u - u0, v - v0).0;
                        for k in 0..3 {
                            sum[k] += u32::from(c[k]);
                        }
                    }
                }
                let n = (vb - va) * (ub - ua);
                let c = sum.map(|s| ((s + n / 2) / n) as u8);
                out.put_pixel(i as u32, j as u32, image::Rgb(c));
            }
        }
        Ok(out)
    }

    /// Calls `put(x, y, colour)` for every pixel of `[x0, x0 + w) × [y0, y0 + h)` (relative
    /// to it) of the decoder's current image, `level_width` pixels wide, decoding only the
    /// strips or tiles the rectangle overlaps.
    fn read_level(
        &self,
        d: &mut Decoder<BufReader<File>>,
        level_width: u32,
        [x0, y0, w, h]: [u32; 4],
        mut put: impl FnMut(u32, u32, [u8; 3]),
    ) -> Result<()> {
        let path = &self.path;
        let samples = samples_per_pixel(d, path)?;
        // JPEG-compressed TIFFs (GDAL's PHOTOMETRIC=YCBCR) decode to YCbCr.
        let ycbcr = matches!(d.colortype(), Ok(tiff::ColorType::YCbCr(_)));
        let (cw, ch) = d.chunk_dimensions();
        let across = match d.get_chunk_type() {
            ChunkType::Strip => 1,
            ChunkType::Tile => level_width.div_ceil(cw),
        };
        for cy in y0 / ch..=(y0 + h - 1) / ch {
            for cx in x0 / cw..=(x0 + w - 1) / cw {
                let index = cy * across + cx;
                let (dw, dh) = d.chunk_data_dimensions(index);
                let data = d
                    .read_chunk(index)
                    .map_err(|e| bad_tiff_at(path, format!("chunk {index}"), e))?;
                let row_samples = chunk_len(&data) / dh.max(1) as usize;
                let (ox, oy) = (cx * cw, cy * ch);
                for y in oy.max(y0)..(oy + dh).min(y0 + h) {
                    for x in ox.max(x0)..(ox + dw).min(x0 + w) {
                        let at = (y - oy) as usize * row_samples + (x - ox) as usize * samples;
                        let c = if ycbcr {
                            let rgb = ycbcr_to_rgb([0, 1, 2].map(|k| sample8(&data, at + k)));
                            self.bands.map(|b| rgb[b])
                        } else {
                            self.bands.map(|b| sample8(&data, at + b))
                        };
                        put(x - x0, y - y0, c);
                    }
                }
            }
        }
        Ok(())
    }
}

/// Block means of an image reduced `step` times, accumulated pixel by pixel.
pub struct Reduction {
    width: u32,
    step: u32,
    sum: Vec<[u32; 4]>,
}

impl Reduction {
    /// A `width` × `height` result of `step` × `step` blocks.
    pub fn new(width: u32, height: u32, step: u32) -> Reduction {
        Reduction {
            width,
            step,
            sum: vec![[0; 4]; (width * height) as usize],
        }
    }

    /// Adds source pixel (x, y) (relative to the window).
    pub fn add(&mut self, x: u32, y: u32, c: [u8; 3]) {
        let s = &mut self.sum[((y / self.step) * self.width + x / self.step) as usize];
        for k in 0..3 {
            s[k] += u32::from(c[k]);
        }
        s[3] += 1;
    }

    /// The block means, rounded.
    pub fn finish(self) -> RgbImage {
        let height = self.sum.len() as u32 / self.width.max(1);
        let px: Vec<u8> = self
            .sum
            .iter()
            .flat_map(|s| {
                let n = s[3].max(1);
                [0, 1, 2].map(|k| ((s[k] + n / 2) / n) as u8)
            })
            .collect();
        RgbImage::from_raw(self.width, height, px).expect("size")
    }
}

/// `img`'s pixels `[x0, x0 + w) × [y0, y0 + h)` reduced `step` times (block means).
pub fn reduce_crop(img: &RgbImage, [x0, y0, w, h]: [u32; 4], step: u32) -> RgbImage {
    let step = step.max(1);
    if step == 1 {
        return image::imageops::crop_imm(img, x0, y0, w, h).to_image();
    }
    let mut acc = Reduction::new(w.div_ceil(step), h.div_ceil(step), step);
    for y in y0..y0 + h {
        for x in x0..x0 + w {
            acc.add(x - x0, y - y0, img.get_pixel(x, y).0);
        }
    }
    acc.finish()
}

fn decoder(path: &Path) -> Result<Decoder<BufReader<File>>> {
    let f = File::open(path).map_err(|e| Error::io(Io::Read, path, e))?;
    Decoder::new(BufReader::new(f)).map_err(|e| bad_tiff(path, e))
}

fn bad_tiff(path: &Path, e: tiff::TiffError) -> Error {
    Error::input(
        path,
        format!("cannot read the TIFF ({e}); give an 8- or 16-bit GeoTIFF"),
    )
}

fn bad_tiff_at(path: &Path, place: String, e: tiff::TiffError) -> Error {
    Error::input_at(
        path,
        place,
        format!("cannot decode the TIFF ({e}); the file may be truncated or damaged"),
    )
}

/// Samples per pixel of an 8- or 16-bit, chunky (interleaved) image.
fn samples_per_pixel(d: &mut Decoder<BufReader<File>>, path: &Path) -> Result<usize> {
    use tiff::ColorType as C;
    let planar = d
        .find_tag_unsigned::<u16>(Tag::PlanarConfiguration)
        .map_err(|e| bad_tiff(path, e))?
        .unwrap_or(1);
    if planar != 1 {
        return Err(Error::input(
            path,
            "the TIFF stores each band in its own plane (PlanarConfiguration 2); rewrite it \
             interleaved (gdal_translate -co INTERLEAVE=PIXEL)",
        ));
    }
    let ct = d.colortype().map_err(|e| bad_tiff(path, e))?;
    let (n, bits) = match ct {
        C::Gray(b) => (1, b),
        C::GrayA(b) => (2, b),
        C::RGB(b) | C::YCbCr(b) => (3, b),
        C::RGBA(b) => (4, b),
        C::Multiband {
            bit_depth,
            num_samples,
        } => (usize::from(num_samples), bit_depth),
        other => {
            return Err(Error::input(
                path,
                format!("the TIFF's colour type {other:?} is not read; give grey, RGB or bands"),
            ))
        }
    };
    if bits != 8 && bits != 16 {
        return Err(Error::input(
            path,
            format!("the TIFF has {bits}-bit samples; give 8 or 16 bits"),
        ));
    }
    Ok(n)
}

/// Every strip or tile must lie inside the file: a truncated TIFF is an error when it is
/// opened, not halfway through a build.
fn check_chunks_in_file(d: &mut Decoder<BufReader<File>>, path: &Path, len: u64) -> Result<()> {
    let (offsets, counts) = match d.get_chunk_type() {
        ChunkType::Strip => (Tag::StripOffsets, Tag::StripByteCounts),
        ChunkType::Tile => (Tag::TileOffsets, Tag::TileByteCounts),
    };
    let o = d.get_tag_u64_vec(offsets).map_err(|e| bad_tiff(path, e))?;
    let c = d.get_tag_u64_vec(counts).map_err(|e| bad_tiff(path, e))?;
    for (i, (o, c)) in o.iter().zip(&c).enumerate() {
        if o.saturating_add(*c) > len {
            return Err(Error::input_at(
                path,
                format!("chunk {i}"),
                format!(
                    "the TIFF is truncated: its data ends at byte {} but the file has {len} \
                     bytes; copy it again",
                    o + c
                ),
            ));
        }
    }
    Ok(())
}

/// The reduced-resolution images after the first (`NewSubfileType` bit 0 set; masks, bit 2,
/// skipped), each checked as the full image is, largest first. `size`: the full image's.
fn read_overviews(
    d: &mut Decoder<BufReader<File>>,
    path: &Path,
    len: u64,
    samples: usize,
    size: [u32; 2],
) -> Result<Vec<Overview>> {
    let mut out = Vec::new();
    let mut ifd = 0;
    while d.more_images() {
        ifd += 1;
        d.next_image()
            .map_err(|e| bad_tiff_at(path, format!("image {ifd}"), e))?;
        let kind = d
            .find_tag_unsigned::<u32>(Tag::NewSubfileType)
            .map_err(|e| bad_tiff_at(path, format!("image {ifd}"), e))?
            .unwrap_or(0);
        if kind & 1 == 0 || kind & 4 != 0 {
            continue;
        }
        let (width, height) = d
            .dimensions()
            .map_err(|e| bad_tiff_at(path, format!("image {ifd}"), e))?;
        if width == 0 || height == 0 || width > size[0] || height > size[1] {
            continue;
        }
        if samples_per_pixel(d, path)? != samples {
            return Err(Error::input_at(
                path,
                format!("overview {ifd}"),
                "the overview has other bands than the image; rebuild the overviews (gdaladdo)",
            ));
        }
        check_chunks_in_file(d, path, len)?;
        out.push(Overview { ifd, width, height });
    }
    out.sort_by_key(|o| std::cmp::Reverse(o.width));
    Ok(out)
}

/// Origin, pixel size and EPSG code from the GeoTIFF tags; `None` without them.
#[allow(clippy::type_complexity)]
fn geotiff_georef(
    d: &mut Decoder<BufReader<File>>,
    path: &Path,
) -> Result<Option<([f64; 2], [f64; 2], Option<u16>)>> {
    let f64s = |d: &mut Decoder<BufReader<File>>, tag: u16| -> Result<Option<Vec<f64>>> {
        match d
            .find_tag(Tag::Unknown(tag))
            .map_err(|e| bad_tiff(path, e))?
        {
            Some(v) => v.into_f64_vec().map(Some).map_err(|e| bad_tiff(path, e)),
            None => Ok(None),
        }
    };
    let keys: Vec<u16> = match d
        .find_tag(Tag::Unknown(GEO_KEY_DIRECTORY))
        .map_err(|e| bad_tiff(path, e))?
    {
        Some(v) => v.into_u16_vec().map_err(|e| bad_tiff(path, e))?,
        None => Vec::new(),
    };
    // The key directory: a header of four shorts, then (key, location, count, value) each;
    // location 0 holds the value itself.
    let key = |id: u16| -> Option<u16> {
        keys.get(4..)?
            .chunks_exact(4)
            .find(|k| k[0] == id && k[1] == 0)
            .map(|k| k[3])
    };
    let point = key(GT_RASTER_TYPE) == Some(PIXEL_IS_POINT);
    let code = |id| key(id).filter(|&c| c != 0 && c != USER_DEFINED);
    let epsg = code(PROJECTED_CRS).or_else(|| code(GEOGRAPHIC_CRS));
    let scale = f64s(d, MODEL_PIXEL_SCALE)?;
    let tie = f64s(d, MODEL_TIEPOINT)?;
    let matrix = f64s(d, MODEL_TRANSFORMATION)?;
    // (x, y) of raster (0, 0) and the pixel size.
    let (corner, pixel) = match (scale, tie, matrix) {
        (Some(s), Some(t), _) if s.len() >= 2 && t.len() >= 6 => {
            if t.len() > 6 {
                return Err(Error::input(
                    path,
                    "the GeoTIFF is georeferenced by several tie points (a warp); give an \
                     orthorectified image with one tie point and a pixel scale",
                ));
            }
            ([t[3] - t[0] * s[0], t[4] + t[1] * s[1]], [s[0], s[1]])
        }
        (_, _, Some(m)) if m.len() == 16 => {
            if m[1] != 0.0 || m[4] != 0.0 {
                return Err(Error::input(
                    path,
                    "the GeoTIFF's ModelTransformation rotates the image; give a north-up one \
                     (gdalwarp without -to SRC_METHOD=NO_GEOTRANSFORM)",
                ));
            }
            ([m[3], m[7]], [m[0], -m[5]])
        }
        (None, None, None) => return Ok(None),
        _ => {
            return Err(Error::input(
                path,
                "the GeoTIFF's georeferencing is incomplete: give ModelPixelScale with \
                 ModelTiepoint, or ModelTransformation",
            ))
        }
    };
    check_pixel(path, pixel)?;
    // PixelIsPoint: raster (0, 0) is the centre of the first pixel.
    let origin = if point {
        [corner[0] - 0.5 * pixel[0], corner[1] + 0.5 * pixel[1]]
    } else {
        corner
    };
    Ok(Some((origin, pixel, epsg)))
}

fn check_pixel(path: &Path, pixel: [f64; 2]) -> Result<()> {
    if pixel.iter().all(|p| p.is_finite() && *p > 0.0) {
        Ok(())
    } else {
        Err(Error::input(
            path,
            format!(
                "the georeferencing gives a pixel size of {} × {}; give a north-up image with \
                 positive pixel sizes",
                pixel[0], -pixel[1]
            ),
        ))
    }
}

/// Origin and pixel size from a world file beside `path`; `None` when there is none.
fn world_file(path: &Path) -> Result<Option<([f64; 2], [f64; 2])>> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let short = match ext.as_str() {
        "tif" | "tiff" => "tfw",
        "jpg" | "jpeg" => "jgw",
        "png" => "pgw",
        _ => "wld",
    };
    let long = format!("{ext}w");
    let Some(wf) = [short, long.as_str(), "wld"]
        .iter()
        .flat_map(|e| [e.to_string(), e.to_ascii_uppercase()])
        .map(|e| path.with_extension(e))
        .find(|p| p.is_file())
    else {
        return Ok(None);
    };
    let text = std::fs::read_to_string(&wf).map_err(|e| Error::io(Io::Read, &wf, e))?;
    let mut v = Vec::new();
    for (i, line) in text.lines().filter(|l| !l.trim().is_empty()).enumerate() {
        let x: f64 = line.trim().parse().map_err(|_| {
            Error::input_at(
                &wf,
                format!("line {}", i + 1),
                format!(
                    "`{}` is not a number; a world file has six numbers, one per line",
                    line.trim()
                ),
            )
        })?;
        v.push(x);
    }
    if v.len() != 6 {
        return Err(Error::input(
            &wf,
            format!(
                "a world file has six numbers, one per line; this one has {}",
                v.len()
            ),
        ));
    }
    // A, D, B, E, C, F: x = A·col + B·row + C at pixel centres.
    let [a, d, b, e, c, f] = [v[0], v[1], v[2], v[3], v[4], v[5]];
    if d != 0.0 || b != 0.0 {
        return Err(Error::input(
            &wf,
            "the world file rotates the image; give a north-up one",
        ));
    }
    let pixel = [a, -e];
    check_pixel(&wf, pixel)?;
    Ok(Some(([c - 0.5 * a, f - 0.5 * e], pixel)))
}

fn chunk_len(d: &DecodingResult) -> usize {
    match d {
        DecodingResult::U8(v) => v.len(),
        DecodingResult::U16(v) => v.len(),
        _ => 0,
    }
}

/// JFIF's full-range YCbCr (ITU-T T.871 §7) as RGB.
fn ycbcr_to_rgb([y, cb, cr]: [u8; 3]) -> [u8; 3] {
    let (y, cb, cr) = (f64::from(y), f64::from(cb) - 128.0, f64::from(cr) - 128.0);
    [
        y + 1.402 * cr,
        y - 0.344_136 * cb - 0.714_136 * cr,
        y + 1.772 * cb,
    ]
    .map(|v| v.round().clamp(0.0, 255.0) as u8)
}

/// Sample `i` as 8 bits.
fn sample8(d: &DecodingResult, i: usize) -> u8 {
    match d {
        DecodingResult::U8(v) => v.get(i).copied().unwrap_or(0),
        DecodingResult::U16(v) => v.get(i).map_or(0, |s| (s >> 8) as u8),
        _ => 0,
    }
}

#[cfg(test)]
#[path = "../../tools/src/geotiff.rs"]
#[allow(dead_code)]
mod geotiff;

#[cfg(test)]
mod tests {
    use super::geotiff;
    use super::*;
    use crate::texture::point_raster::PLANE_HEIGHT;

    fn colour(x: u32, y: u32) -> [u8; 3] {
        [
            (x * 7 % 251) as u8,
            (y * 13 % 253) as u8,
            ((x + 3 * y) % 255) as u8,
        ]
    }

    const GEO: geotiff::Georef = geotiff::Georef {
        origin: [770_000.0, 6_280_000.0],
        pixel: 0.25,
        epsg: Some(2154),
    };

    /// Windows read from strips and from tiles (edge tiles padded) hold the image's pixels,
    /// whole or reduced to block means, whatever chunks they straddle.
    #[test]
    fn windows_read_strips_and_tiles_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (300, 200);
        let full = RgbImage::from_fn(w, h, |x, y| image::Rgb(colour(x, y)));
        for (name, layout) in [
            ("strips.tif", geotiff::Layout::Strips(7)),
            ("tiles.tif", geotiff::Layout::Tiles(64)),
        ] {
            let path = dir.path().join(name);
            geotiff::write(&path, w, h, layout, GEO, colour).unwrap();
            let o = Orthophoto::open(&path, [0, 1, 2]).unwrap();
            assert_eq!((o.width, o.height, o.epsg), (w, h, Some(2154)));
            assert_eq!(o.origin, GEO.origin);
            assert_eq!(o.pixel, [0.25, 0.25]);
            assert_eq!(o.bounds(), [770_000.0, 6_279_950.0, 770_075.0, 6_280_000.0]);
            for (rect, step) in [
                ([0, 0, w, h], 1),
                ([61, 5, 70, 130], 1),
                ([250, 190, 50, 10], 1),
                ([10, 20, 200, 150], 3),
                ([0, 0, w, h], 8),
            ] {
                let got = o
                    .read_window(rect[0], rect[1], rect[2], rect[3], step)
                    .unwrap();
                let want = reduce_crop(&full, rect, step);
                assert!(got == want, "{name} {rect:?} step {step}");
            }
            // A reduced pixel is its block's mean, rounded.
            let got = o.read_window(10, 20, 2, 2, 2).unwrap().get_pixel(0, 0).0;
            let px = [(10, 20), (11, 20), (10, 21), (11, 21)].map(|(x, y)| colour(x, y));
            for k in 0..3 {
                let sum: u32 = px.iter().map(|c| u32::from(c[k])).sum();
                assert_eq!(u32::from(got[k]), (sum + 2) / 4);
            }
            // Band order: blue, green, red.
            let o = Orthophoto::open(&path, [2, 1, 0]).unwrap();
            let px = o.read_window(5, 6, 1, 1, 1).unwrap().get_pixel(0, 0).0;
            let c = colour(5, 6);
            assert_eq!(px, [c[2], c[1], c[0]]);
            assert!(Orthophoto::open(&path, [0, 1, 3]).is_err());
        }
    }

    /// The mean of `colour` over the `k` × `k` block at (x·k, y·k) of a `w` × `h` image (cut
    /// at its edges), rounded as [`Reduction`] rounds.
    fn block_mean(w: u32, h: u32, k: u32, x: u32, y: u32) -> [u8; 3] {
        let mut sum = [0u32; 4];
        for yy in y * k..((y + 1) * k).min(h) {
            for xx in x * k..((x + 1) * k).min(w) {
                let c = colour(xx, yy);
                for i in 0..3 {
                    sum[i] += u32::from(c[i]);
                }
                sum[3] += 1;
            }
        }
        let n = sum[3];
        [0, 1, 2].map(|i| ((sum[i] + n / 2) / n) as u8)
    }

    /// Reduced windows come from the coarsest overview at least `step` times finer than the
    /// result: overviews that are exact block means give the full image's block means on
    /// aligned windows; overviews marked by a colour show which one each step reads.
    #[test]
    fn reduced_windows_read_overviews() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (300, 200);
        let full = RgbImage::from_fn(w, h, |x, y| image::Rgb(colour(x, y)));
        for layout in [geotiff::Layout::Strips(5), geotiff::Layout::Tiles(32)] {
            let path = dir.path().join("means.tif");
            geotiff::write_with_overviews(&path, w, h, layout, GEO, &[2, 4, 8], |k, x, y| {
                block_mean(w, h, k, x, y)
            })
            .unwrap();
            let o = Orthophoto::open(&path, [0, 1, 2]).unwrap();
            let sizes: Vec<_> = o.overviews.iter().map(|v| (v.width, v.height)).collect();
            assert_eq!(sizes, [(150, 100), (75, 50), (38, 25)], "{layout:?}");
            for (rect, step) in [
                ([0, 0, w, h], 2),
                ([40, 20, 200, 160], 4),
                ([8, 16, 280, 176], 8),
                ([64, 32, 128, 96], 16),
            ] {
                let got = o
                    .read_window(rect[0], rect[1], rect[2], rect[3], step)
                    .unwrap();
                let want = reduce_crop(&full, rect, step);
                assert_eq!(got.dimensions(), want.dimensions());
                // Means of the 8× overview's means: rounded twice at 16×.
                let tolerance = if step == 16 { 1 } else { 0 };
                let worst = got
                    .as_raw()
                    .iter()
                    .zip(want.as_raw())
                    .map(|(a, b)| a.abs_diff(*b))
                    .max();
                assert!(
                    worst <= Some(tolerance),
                    "{layout:?} {rect:?} step {step}: {worst:?}"
                );
            }
            // Full resolution never reads an overview.
            let got = o.read_window(61, 5, 70, 130, 1).unwrap();
            assert!(got == reduce_crop(&full, [61, 5, 70, 130], 1));

            // Which level each step reads, unaligned windows and cut blocks included.
            let path = dir.path().join("marked.tif");
            geotiff::write_with_overviews(&path, w, h, layout, GEO, &[2, 4, 8], |k, x, y| {
                if k == 1 {
                    colour(x, y)
                } else {
                    [k as u8 * 20, 1, 2]
                }
            })
            .unwrap();
            let o = Orthophoto::open(&path, [0, 1, 2]).unwrap();
            for (step, level) in [(2, 2), (3, 2), (5, 4), (7, 4), (8, 8), (30, 8)] {
                let got = o.read_window(7, 3, 151, 97, step).unwrap();
                assert_eq!(
                    got.dimensions(),
                    (151u32.div_ceil(step), 97u32.div_ceil(step))
                );
                assert!(
                    got.pixels().all(|p| p.0 == [level as u8 * 20, 1, 2]),
                    "{layout:?} step {step}"
                );
            }
        }
    }

    /// An image in EPSG:4326 read in Lambert-93: each covered pixel has the colour the file
    /// has where PROJ maps its centre (a linear ramp, so bilinear sampling is exact to the
    /// rounding), whole and reduced; the grid's corners beyond the turned footprint hold no
    /// data, and no face over them takes the view.
    #[test]
    fn reprojected_images_sample_where_proj_maps_and_cover_their_footprint() {
        use crate::mesh::Mesh;
        use crate::texture::views::{candidates_covered, SelectOptions};
        use tiling::crs::{Crs, CrsTransform};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wgs84.tif");
        let (w, h) = (400, 300);
        let ramp = |x: u32, y: u32| [(x / 2) as u8, (y / 2) as u8, 77];
        let geo = geotiff::Georef {
            origin: [3.88, 43.62],
            pixel: 2e-6,
            epsg: None,
        };
        geotiff::write(&path, w, h, geotiff::Layout::Tiles(64), geo, ramp).unwrap();
        let o = Orthophoto::open(&path, [0, 1, 2])
            .unwrap()
            .reproject("EPSG:4326", "EPSG:2154")
            .unwrap();
        // 2e-6° is 0.16 m east and 0.22 m north here: square pixels of the same area.
        assert!(
            (o.pixel[0] - (0.161 * 0.222f64).sqrt()).abs() < 0.005,
            "{:?}",
            o.pixel
        );
        let back = CrsTransform::new(
            &Crs::parse("EPSG:2154").unwrap(),
            &Crs::parse("EPSG:4326").unwrap(),
        )
        .unwrap();
        for step in [1, 3] {
            let (img, covered) = o
                .read_window_covered(0, 0, o.width, o.height, step)
                .unwrap();
            let covered = covered.unwrap();
            let n = covered.len();
            let k = covered.iter().filter(|c| **c).count();
            assert!(k < n && k > n * 9 / 10, "step {step}: {k} of {n} covered");
            let mut worst = 0u8;
            for (i, p) in img.pixels().enumerate() {
                let (col, row) = ((i as u32) % img.width(), (i as u32) / img.width());
                let cx = o.origin[0] + (f64::from(col * step) + 0.5 * f64::from(step)) * o.pixel[0];
                let cy = o.origin[1] - (f64::from(row * step) + 0.5 * f64::from(step)) * o.pixel[1];
                let (mut x, mut y, mut z) = ([cx], [cy], [0.0]);
                back.transform(&mut x, &mut y, &mut z).unwrap();
                let (c, r) = ((x[0] - 3.88) / 2e-6, (43.62 - y[0]) / 2e-6);
                let inside = c >= 0.0 && r >= 0.0 && c < f64::from(w) && r < f64::from(h);
                assert_eq!(covered[i], inside, "step {step} pixel {col},{row}");
                // Away from the edges, where bilinear sampling clamps.
                let margin = 1.0 + f64::from(step);
                if c > margin
                    && r > margin
                    && c < f64::from(w) - margin
                    && r < f64::from(h) - margin
                {
                    let want = [((c - 0.5) / 2.0), ((r - 0.5) / 2.0)];
                    for (got, want) in p.0.iter().zip(want) {
                        worst = worst.max((f64::from(*got) - want).abs().round() as u8);
                    }
                    assert_eq!(p.0[2], 77);
                }
            }
            // The ramp steps by one every two pixels: within a step of it.
            assert!(worst <= 1, "step {step}: off by {worst}");
        }
        // Faces of a flat mesh over the grid take the view only where it holds data.
        let (img, covered) = o.read_window_covered(0, 0, o.width, o.height, 1).unwrap();
        let view = o.view();
        let cell = 4;
        // Cells inside the grid (a corner on its far edge would project outside the image).
        let (nx, ny) = ((o.width - 1) / cell, (o.height - 1) / cell);
        let mut mesh = Mesh::default();
        let mut want = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let corner = |di: u32, dj: u32| {
                    [
                        o.origin[0] + f64::from((i + di) * cell) * o.pixel[0] + 1e-3,
                        o.origin[1] - f64::from((j + dj) * cell) * o.pixel[1] - 1e-3,
                        30.0,
                    ]
                };
                let b = mesh.vertices.len() as u32;
                mesh.vertices
                    .extend([corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]);
                mesh.faces.extend([[b, b + 2, b + 1], [b, b + 3, b + 2]]);
                let px = |di: u32, dj: u32| {
                    let (x, y) = ((i + di) * cell, (j + dj) * cell);
                    covered.as_ref().unwrap()[(y * img.width() + x) as usize]
                };
                want.push(px(0, 0) && px(1, 1) && px(1, 0));
                want.push(px(0, 0) && px(0, 1) && px(1, 1));
            }
        }
        let opts = SelectOptions {
            occlusion: false,
            ..SelectOptions::default()
        };
        let c = candidates_covered(
            &mesh,
            &Mesh::default(),
            &[view],
            std::slice::from_ref(&covered),
            &opts,
        );
        let takes: Vec<bool> = c.iter().map(|c| !c.is_empty()).collect();
        let (some, none) = (
            takes.iter().filter(|t| **t).count(),
            takes.iter().filter(|t| !**t).count(),
        );
        assert!(
            some > 0 && none > 0,
            "{some} faces take the view, {none} do not"
        );
        // A face takes the view exactly when its corners all hold data.
        for (f, (t, w)) in takes.iter().zip(&want).enumerate() {
            assert_eq!(t, w, "face {f}");
        }
    }

    /// Compressed TIFFs (LZW, Deflate, PackBits, as GDAL writes them) read as the uncompressed
    /// one.
    #[test]
    fn compressed_tiffs_read_alike() {
        use tiff::encoder::{colortype::RGB8, Compression, TiffEncoder};
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (90, 70);
        let full = RgbImage::from_fn(w, h, |x, y| image::Rgb(colour(x, y)));
        let tags: [(u16, Vec<f64>); 2] = [
            (MODEL_PIXEL_SCALE, vec![0.5, 0.5, 0.0]),
            (MODEL_TIEPOINT, vec![0.0, 0.0, 0.0, 100.0, 200.0, 0.0]),
        ];
        for (name, c) in [
            ("lzw", Compression::Lzw),
            ("deflate", Compression::Deflate(Default::default())),
            ("packbits", Compression::Packbits),
        ] {
            let path = dir.path().join(format!("{name}.tif"));
            let f = File::create(&path).unwrap();
            let mut enc = TiffEncoder::new(f).unwrap().with_compression(c);
            let mut im = enc.new_image::<RGB8>(w, h).unwrap();
            im.rows_per_strip(8).unwrap();
            for (tag, v) in &tags {
                im.encoder().write_tag(Tag::Unknown(*tag), &v[..]).unwrap();
            }
            im.write_data(full.as_raw()).unwrap();
            let o = Orthophoto::open(&path, [0, 1, 2]).unwrap();
            let got = o.read_window(13, 9, 50, 40, 1).unwrap();
            assert!(got == reduce_crop(&full, [13, 9, 50, 40], 1), "{name}");
        }
    }

    /// A JPEG-compressed tiled GeoTIFF in YCbCr (GDAL's `COMPRESS=JPEG PHOTOMETRIC=YCBCR`,
    /// the usual coding of large orthophotos and COGs) reads as RGB: a smooth image comes back
    /// within the JPEG's loss, and pure red, green and blue squares keep their colour.
    #[test]
    fn jpeg_ycbcr_tiffs_read_as_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jpeg.tif");
        let (w, h) = (150, 100);
        let px = |x: u32, y: u32| match (x / 50, y / 50) {
            (0, 1) => [255, 0, 0],
            (1, 1) => [0, 255, 0],
            (2, 1) => [0, 0, 255],
            _ => [(x + 40) as u8, (2 * y + 20) as u8, (220 - x) as u8],
        };
        geotiff::write_jpeg_tiles(&path, w, h, 32, GEO, 95, px).unwrap();
        let o = Orthophoto::open(&path, [0, 1, 2]).unwrap();
        let img = o.read_window(0, 0, w, h, 1).unwrap();
        let want = RgbImage::from_fn(w, h, |x, y| image::Rgb(px(x, y)));
        let err = |x0: u32, y0: u32, x1: u32, y1: u32| {
            let mut worst = 0u8;
            for y in y0..y1 {
                for x in x0..x1 {
                    for k in 0..3 {
                        worst = worst.max(img.get_pixel(x, y)[k].abs_diff(want.get_pixel(x, y)[k]));
                    }
                }
            }
            worst
        };
        // The smooth half, away from the colour squares' edges.
        assert!(
            err(0, 0, w, 45) <= 8,
            "smooth part off by {}",
            err(0, 0, w, 45)
        );
        for (i, c) in [[255, 0, 0], [0, 255, 0], [0, 0, 255]].iter().enumerate() {
            let p = img.get_pixel(i as u32 * 50 + 25, 75).0;
            for k in 0..3 {
                assert!(p[k].abs_diff(c[k]) <= 12, "square {i}: {p:?}");
            }
        }
        // Reduced windows too.
        let r = o.read_window(0, 0, w, h, 5).unwrap();
        assert!(r.get_pixel(5, 15).0[0] > 230 && r.get_pixel(5, 15).0[1] < 25);
    }

    /// The orthophoto's camera puts a world point at its pixel: the centre of pixel (i, j) at
    /// (i + ½, j + ½), whatever its height.
    #[test]
    fn the_camera_looks_straight_down_on_the_pixel_grid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.tif");
        geotiff::write(&path, 40, 30, geotiff::Layout::Strips(16), GEO, colour).unwrap();
        let v = Orthophoto::open(&path, [0, 1, 2]).unwrap().view();
        for (i, j, z) in [(0, 0, 0.0), (39, 29, 35.0), (17, 4, -20.0)] {
            let p = [
                770_000.0 + (f64::from(i) + 0.5) * 0.25,
                6_280_000.0 - (f64::from(j) + 0.5) * 0.25,
                z,
            ];
            let q = v.camera.model.project(v.pose.to_camera(p)).unwrap();
            assert!((q[0] - f64::from(i) - 0.5).abs() < 1e-6, "{q:?}");
            assert!((q[1] - f64::from(j) - 0.5).abs() < 1e-6, "{q:?}");
            // Depth below the camera plane; the view looks down.
            assert!((v.pose.to_camera(p)[2] - (PLANE_HEIGHT - z)).abs() < 1e-9);
        }
        assert_eq!(v.towards_camera([1.0, 2.0, 3.0]), [0.0, 0.0, 1.0]);
    }

    /// Other georeferencing: a world file beside a PNG (pixel centres), a ModelTransformation
    /// and a PixelIsPoint tie point (the pixel's centre) give the same grid; a rotated one is
    /// an error.
    #[test]
    fn world_files_transformations_and_pixel_is_point() {
        let dir = tempfile::tempdir().unwrap();
        let img = RgbImage::from_fn(20, 10, |x, y| image::Rgb(colour(x, y)));
        let png = dir.path().join("a.png");
        img.save(&png).unwrap();
        assert!(Orthophoto::open(&png, [0, 1, 2])
            .unwrap_err()
            .to_string()
            .contains("no georeferencing"));
        std::fs::write(
            dir.path().join("a.pgw"),
            "0.5\n0\n0\n-0.5\n100.25\n199.75\n",
        )
        .unwrap();
        let o = Orthophoto::open(&png, [0, 1, 2]).unwrap();
        assert_eq!((o.origin, o.pixel), ([100.0, 200.0], [0.5, 0.5]));
        assert!(o.read_window(3, 2, 4, 4, 1).unwrap() == reduce_crop(&img, [3, 2, 4, 4], 1));
        std::fs::write(
            dir.path().join("a.pgw"),
            "0.5\n0.1\n0\n-0.5\n100.25\n199.75\n",
        )
        .unwrap();
        assert!(Orthophoto::open(&png, [0, 1, 2])
            .unwrap_err()
            .to_string()
            .contains("rotates"));

        use tiff::encoder::{colortype::RGB8, TiffEncoder};
        let write = |name: &str, tags: &[(u16, Vec<f64>)], point: bool| {
            let path = dir.path().join(name);
            let f = File::create(&path).unwrap();
            let mut enc = TiffEncoder::new(f).unwrap();
            let mut im = enc.new_image::<RGB8>(20, 10).unwrap();
            for (tag, v) in tags {
                im.encoder().write_tag(Tag::Unknown(*tag), &v[..]).unwrap();
            }
            let keys: Vec<u16> = vec![1, 1, 0, 1, GT_RASTER_TYPE, 0, 1, if point { 2 } else { 1 }];
            im.encoder()
                .write_tag(Tag::Unknown(GEO_KEY_DIRECTORY), &keys[..])
                .unwrap();
            im.write_data(img.as_raw()).unwrap();
            Orthophoto::open(&path, [0, 1, 2])
        };
        let m = vec![
            0.5, 0.0, 0.0, 100.0, 0.0, -0.5, 0.0, 200.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let o = write("m.tif", &[(MODEL_TRANSFORMATION, m.clone())], false).unwrap();
        assert_eq!((o.origin, o.pixel), ([100.0, 200.0], [0.5, 0.5]));
        let tie = vec![0.0, 0.0, 0.0, 100.25, 199.75, 0.0];
        let scale = vec![0.5, 0.5, 0.0];
        let o = write(
            "p.tif",
            &[(MODEL_PIXEL_SCALE, scale), (MODEL_TIEPOINT, tie)],
            true,
        )
        .unwrap();
        assert_eq!((o.origin, o.pixel), ([100.0, 200.0], [0.5, 0.5]));
        let mut rotated = m;
        rotated[1] = 0.1;
        let e = write("r.tif", &[(MODEL_TRANSFORMATION, rotated)], false).unwrap_err();
        assert!(e.to_string().contains("rotates"), "{e}");
    }
}
