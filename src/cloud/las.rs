//! LAS 1.0–1.4 and LAZ (point formats 0–10) through the `las` crate (with LASzip via `laz`).

use super::{Batch, PointReader};
use crate::error::{Error, Io, Result};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use tiling::chunk::FLAG_HAS_RGB;
use tiling::{Bounds3, PointRecord};

/// What a LAS/LAZ header tells before any point is read.
#[derive(Debug, Clone)]
pub struct LasHeader {
    /// Points the header announces.
    pub count: u64,
    /// Bounds the header announces (source CRS).
    pub bounds: Bounds3,
    /// `1.4` etc.
    pub version: String,
    /// Point data format number (0–10).
    pub point_format: u8,
    /// LASzip-compressed.
    pub compressed: bool,
    /// CRS from the WKT VLR, or from GeoTIFF keys as `EPSG:code`, with where it came from.
    pub crs: Option<(String, &'static str)>,
    /// LAZ points per chunk (`None` for LAS, or LAZ with variable-size chunks): ranges that
    /// start on a chunk boundary can be decoded independently without waste.
    pub laz_chunk: Option<u64>,
}

fn las_err(path: &Path, place: &str, e: las::Error, what: &str) -> Error {
    let truncated = matches!(&e, las::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof)
        || matches!(&e, las::Error::LasZipError(laz::LasZipError::IoError(io)) if io.kind() == std::io::ErrorKind::UnexpectedEof);
    if truncated {
        Error::input_at(
            path,
            place,
            "the file ends early: it is truncated or damaged (or its header announces more than it holds)",
        )
    } else {
        Error::input_at(path, place, format!("{e}; {what}"))
    }
}

/// A LAZ file's chunk table starts with its number of chunks, and LASzip reserves memory for
/// that many entries before reading them, so a damaged count asks for up to 64 GiB (found by
/// fuzzing). Each chunk holds at least its first point raw between the start of the point data
/// and the table: more chunks than fit there is damage, refused before
/// LASzip reads the table. The table's offset is found as LASzip finds it (after the point
/// data's start, or in the file's last 8 bytes); a missing table is left to LASzip.
fn check_chunk_count(path: &Path, f: &mut File, raw: &las::raw::Header, len: u64) -> Result<()> {
    if raw.point_data_record_format & 0xC0 == 0 {
        return Ok(());
    }
    let start = u64::from(raw.offset_to_point_data);
    let io = |e| Error::io(Io::Read, path, e);
    let mut b8 = [0u8; 8];
    let mut i64_at = |f: &mut File, at: u64| -> Result<i64> {
        f.seek(SeekFrom::Start(at)).map_err(io)?;
        f.read_exact(&mut b8).map_err(io)?;
        Ok(i64::from_le_bytes(b8))
    };
    if start + 8 > len {
        return Ok(());
    }
    let mut table = i64_at(f, start)?;
    if table <= start as i64 && len >= 8 {
        table = i64_at(f, len - 8)?;
    }
    if table <= start as i64 || table as u64 + 8 > len {
        return Ok(());
    }
    let table = table as u64;
    let mut b4 = [0u8; 4];
    f.seek(SeekFrom::Start(table + 4)).map_err(io)?;
    f.read_exact(&mut b4).map_err(io)?;
    let chunks = u64::from(u32::from_le_bytes(b4));
    let room = (table - start - 8) / u64::from(raw.point_data_record_length).max(1);
    if chunks > room.max(1) {
        return Err(Error::input_at(
            path,
            format!("byte {table} (LAZ chunk table)"),
            format!(
                "the chunk table lists {chunks} chunks where the point data has room for {room}; \
                 the file is damaged, re-export or re-download it"
            ),
        ));
    }
    f.seek(SeekFrom::Start(0)).map_err(io)?;
    Ok(())
}

/// The LASzip VLR of a LAZ file, checked: present, readable, and naming at least one item
/// (LASzip panics on an empty item list; found by fuzzing).
fn laszip_vlr(path: &Path, h: &las::Header) -> Result<laz::LazVlr> {
    let vlr = h
        .vlrs()
        .iter()
        .find(|v| v.user_id == "laszip encoded" && v.record_id == 22204)
        .ok_or_else(|| Error::input_at(path, "header", "LAZ file without its LASzip VLR"))?;
    let laz = laz::LazVlr::from_buffer(&vlr.data)
        .map_err(|e| Error::input_at(path, "LASzip VLR", format!("{e}; the file is damaged")))?;
    if laz.items().is_empty() {
        return Err(Error::input_at(
            path,
            "LASzip VLR",
            "it lists no compressed items; the file is damaged",
        ));
    }
    // The VLR starts with the compressor (u16). Point-wise compression (1) has no chunk
    // table, and LASzip panics when it is also told that chunks vary in size (found by
    // fuzzing).
    let compressor = u16::from_le_bytes([vlr.data[0], vlr.data[1]]);
    if compressor == 1 && laz.uses_variable_size_chunks() {
        return Err(Error::input_at(
            path,
            "LASzip VLR",
            "it asks for point-wise compression with variable-size chunks, which has no chunk \
             table to find the chunks by; the file is damaged",
        ));
    }
    // LASzip slices each record by the items' own sizes and panics when they disagree with
    // their types or with the record (found by fuzzing): check both first.
    use laz::LazItemType as T;
    for item in laz.items() {
        let want = match item.item_type() {
            T::Point10 => 20,
            T::GpsTime => 8,
            T::RGB12 | T::RGB14 => 6,
            T::RGBNIR14 => 8,
            T::WavePacket13 | T::WavePacket14 => 29,
            T::Point14 => 30,
            T::Byte(n) | T::Byte14(n) => n,
        };
        if item.size() != want {
            return Err(Error::input_at(
                path,
                "LASzip VLR",
                format!(
                    "item {:?} is {} bytes where LASzip's is {want}; the file is damaged",
                    item.item_type(),
                    item.size()
                ),
            ));
        }
    }
    let record = h.point_format().len();
    if laz.items_size() != u64::from(record) {
        return Err(Error::input_at(
            path,
            "LASzip VLR",
            format!(
                "its items make {}-byte points where the header says {record}; the file is damaged",
                laz.items_size()
            ),
        ));
    }
    Ok(laz)
}

/// The `las` crate reads a LAS 1.4 file's first extended VLR with the length its header
/// states (a u64) and reserves that much memory first, so a damaged length asks for up to
/// 2⁶⁴ bytes and aborts the process (found by fuzzing). An EVLR longer than the rest of the
/// file is damage, refused before the crate reads it.
fn check_evlr_length(path: &Path, f: &mut File, raw: &las::raw::Header, len: u64) -> Result<()> {
    let Some(evlr) = raw.evlr else {
        return Ok(());
    };
    // The EVLR header: reserved (2), user id (16), record id (2), length after header (8),
    // description (32).
    let (start, header) = (evlr.start_of_first_evlr, 60u64);
    if start.saturating_add(header) > len {
        // Too short to hold one; the crate's own read reports it.
        return Ok(());
    }
    let io = |e| Error::io(Io::Read, path, e);
    let mut b8 = [0u8; 8];
    f.seek(SeekFrom::Start(start + 20)).map_err(io)?;
    f.read_exact(&mut b8).map_err(io)?;
    let n = u64::from_le_bytes(b8);
    let room = len - start - header;
    if n > room {
        return Err(Error::input_at(
            path,
            format!("byte {start} (first extended VLR)"),
            format!(
                "the record claims {n} bytes where the file has {room} left; the file is \
                 damaged, re-export or re-download it"
            ),
        ));
    }
    Ok(())
}

/// Reads and checks the header of a LAS/LAZ file.
pub fn read_header(path: &Path) -> Result<LasHeader> {
    let mut f = File::open(path).map_err(|e| Error::io(Io::Open, path, e))?;
    let file_len = f
        .metadata()
        .map_err(|e| Error::io(Io::Read, path, e))?
        .len();
    let raw = las::raw::Header::read_from(&mut f)
        .map_err(|e| las_err(path, "header", e, "the file is not a valid LAS/LAZ file"))?;
    check_chunk_count(path, &mut f, &raw, file_len)?;
    check_evlr_length(path, &mut f, &raw, file_len)?;
    f.seek(SeekFrom::Start(0))
        .map_err(|e| Error::io(Io::Read, path, e))?;
    // The header and VLRs only: no decompressor is made (and so no chunk table read) here.
    let header = las::Header::new(&mut BufReader::with_capacity(64 << 10, f))
        .map_err(|e| las_err(path, "header", e, "the header or its VLRs are damaged"))?;
    let h = &header;
    let t = h.transforms();
    for (axis, tr) in [("x", t.x), ("y", t.y), ("z", t.z)] {
        if !(tr.scale.is_finite() && tr.scale != 0.0 && tr.offset.is_finite()) {
            return Err(Error::input_at(
                path,
                "header",
                format!(
                    "{axis} scale factor {} / offset {} cannot encode coordinates; the header is damaged",
                    tr.scale, tr.offset
                ),
            ));
        }
    }
    let count = h.number_of_points();
    let fmt = h.point_format();
    let compressed = fmt.is_compressed;
    if !compressed {
        // Uncompressed: the point records must fit in the file.
        let record = u64::from(raw.point_data_record_length);
        let have = file_len.saturating_sub(u64::from(raw.offset_to_point_data)) / record.max(1);
        if have < count {
            return Err(Error::input_at(
                path,
                "header",
                format!(
                    "the header announces {count} points but the file holds only {have}; \
                     the file is truncated or its header is wrong"
                ),
            ));
        }
    }
    let b = h.bounds();
    let crs = if let Some(wkt) = h.get_wkt_crs_bytes() {
        let s = String::from_utf8_lossy(wkt)
            .trim_end_matches('\0')
            .trim()
            .to_string();
        (!s.is_empty()).then_some((s, "the file's WKT VLR"))
    } else {
        None
    };
    let crs = match crs {
        Some(c) => Some(c),
        None => geotiff_crs(h).map(|c| (c, "the file's GeoTIFF keys")),
    };
    let laz_chunk = if compressed {
        let c = laszip_vlr(path, h)?.chunk_size();
        (c != u32::MAX && c > 0).then_some(u64::from(c))
    } else {
        None
    };
    Ok(LasHeader {
        count,
        laz_chunk,
        bounds: Bounds3 {
            min: [b.min.x, b.min.y, b.min.z],
            max: [b.max.x, b.max.y, b.max.z],
        },
        version: format!("{}.{}", h.version().major, h.version().minor),
        point_format: fmt.to_u8().unwrap_or(255),
        compressed,
        crs,
    })
}

/// `EPSG:h` (or `EPSG:h+v` with a vertical code) from GeoTIFF keys; none for user-defined (32767).
fn geotiff_crs(h: &las::Header) -> Option<String> {
    let g = h.get_geotiff_crs().ok().flatten()?;
    let valid = |c: Option<u16>| c.filter(|c| *c != 0 && *c != 32767);
    let horizontal = valid(g.get_projected_crs_geo_key_value())
        .or_else(|| valid(g.get_geodetic_crs_geo_key_value()))?;
    Some(match valid(g.get_vertical_crs_geo_key_value()) {
        Some(v) => format!("EPSG:{horizontal}+{v}"),
        None => format!("EPSG:{horizontal}"),
    })
}

/// Where the records come from.
enum Records {
    /// Uncompressed LAS, through the `las` reader.
    Las(las::Reader),
    /// LAZ, through LASzip directly, so only the fields citytile stores are decoded.
    Laz(Box<laz::LasZipDecompressor<'static, BufReader<File>>>),
}

/// Streams points from a LAS/LAZ file.
pub struct LasReader {
    path: PathBuf,
    records: Records,
    data: las::PointData,
    /// Next point to read, and the number of points the header announces.
    index: u64,
    count: u64,
    has_rgb: bool,
    /// Bytes per point record (the header's; extra bytes make it up to 65535).
    record_len: usize,
}

/// Stack size for threads that decode LAZ: LASzip decodes GPS times recursively (one frame
/// per switch between its four time sequences), and fuzzed files recursed deeper than a default
/// 2 MiB thread stack. A stream that switches forever still overflows any stack (an upstream
/// `laz` bug, kept in `fuzz/upstream/`).
pub const DECODER_STACK: usize = 64 << 20;

/// At most this many bytes of point records are decoded at once, whatever the batch size asks:
/// a header may declare records of up to 64 KiB (found by fuzzing: 65536-point batches of such
/// records asked for 4 GiB).
const MAX_BATCH_BYTES: usize = 16 << 20;

/// The LAZ fields citytile stores. LASzip's layered formats (6–10) then skip the others (GPS
/// time, NIR, user data, point source, flags) instead of decoding them; other formats decode
/// everything regardless.
fn stored_fields() -> laz::DecompressionSelection {
    use laz::DecompressionSelection as S;
    S(S::Z | S::CLASSIFICATION | S::INTENSITY | S::SCAN_ANGLE | S::RGB)
}

enum LayerCheck {
    Io(std::io::Error),
    /// Where the damage is.
    Damaged(String),
}

/// LASzip's layered chunks (point formats 6–10) start with the byte count of each layer, and
/// the decoder allocates that much before reading it, so one damaged count asks for up to 4 GiB
/// per layer (found by fuzzing). Walks the chunk headers (a few bytes per chunk of 50,000
/// points) and refuses counts that run past the end of the file. The layout (LASzip 1.4, v3
/// items): each chunk holds its first point raw, its point count (u32), then one u32 size per
/// layer — 9 for POINT14, 1 for RGB14, 2 for RGBNIR14, 1 for WAVEPACKET14, one per byte of
/// BYTE14 — then the layers.
fn check_layer_sizes(
    f: &mut (impl Read + Seek),
    vlr: &laz::LazVlr,
    point_data: u64,
    points: u64,
    len: u64,
) -> std::result::Result<(), LayerCheck> {
    use laz::LazItemType as T;
    // LASzip picks the layered decoder by the first item's version, whatever the items are.
    let layered = vlr
        .items()
        .first()
        .is_some_and(|i| matches!(i.version(), 3 | 4));
    let (mut raw, mut layers) = (0u64, 0u64);
    for item in vlr.items() {
        raw += u64::from(item.size());
        layers += match item.item_type() {
            T::Point14 => 9,
            T::RGB14 | T::WavePacket14 => 1,
            T::RGBNIR14 => 2,
            T::Byte14(n) => u64::from(n),
            _ => 0,
        };
    }
    if !layered {
        return Ok(());
    }
    let io = LayerCheck::Io;
    // Where LASzip starts reading, found as `LasZipDecompressor::selective` finds it, on the
    // same reader: after the chunk table's offset when the table reads, else 8 bytes on from
    // wherever the failed read left the stream (a failed seek leaves it after the offset, so
    // LASzip then starts 16 bytes in; found by fuzzing).
    f.seek(SeekFrom::Start(point_data)).map_err(io)?;
    let table = laz::laszip::ChunkTable::read_from(&mut *f, vlr).ok();
    let mut at = f.stream_position().map_err(io)?;
    if table.is_none() {
        at = at.saturating_add(8);
    }
    let mut seen = 0u64;
    let mut word = [0u8; 4];
    let mut chunk = 0usize;
    while seen < points {
        let head = raw + 4 + 4 * layers;
        if at + head > len {
            return Err(LayerCheck::Damaged(format!(
                "byte {at} (chunk header after point {seen})"
            )));
        }
        f.seek(SeekFrom::Start(at + raw)).map_err(io)?;
        f.read_exact(&mut word).map_err(io)?;
        let count = u64::from(u32::from_le_bytes(word));
        let mut sum = 0u64;
        for _ in 0..layers {
            f.read_exact(&mut word).map_err(io)?;
            sum += u64::from(u32::from_le_bytes(word));
        }
        if count == 0 || at + head + sum > len {
            return Err(LayerCheck::Damaged(format!(
                "byte {at} (chunk of point {seen}: {count} points, {sum} bytes of layers)"
            )));
        }
        // LASzip ends a chunk after the count it knows, not the chunk's own: the table's
        // (variable-size chunks) or the VLR's chunk size.
        let known = if !vlr.uses_variable_size_chunks() {
            u64::from(vlr.chunk_size())
        } else if let Some(t) = &table {
            match t.as_ref().get(chunk) {
                Some(e) => e.point_count,
                // A table shorter than the points is refused by the caller.
                None => return Ok(()),
            }
        } else {
            count
        };
        if known == 0 {
            // LASzip never leaves this chunk.
            return Ok(());
        }
        seen += known;
        at += head + sum;
        chunk += 1;
    }
    Ok(())
}

impl LasReader {
    /// Opens `path` and seeks to point `start`. Decompression runs on the calling thread; the
    /// ingest parallelises over ranges of points instead.
    pub fn open(path: &Path, start: u64) -> Result<LasReader> {
        let damaged =
            |e: las::Error| las_err(path, "header", e, "the header or its VLRs are damaged");
        let file = File::open(path).map_err(|e| Error::io(Io::Open, path, e))?;
        let len = file
            .metadata()
            .map_err(|e| Error::io(Io::Read, path, e))?
            .len();
        // Headers through a small buffer: each seek of a buffered reader refills it, and a large
        // buffer would read a small file several times over.
        let mut small = BufReader::with_capacity(64 << 10, &file);
        let raw = las::raw::Header::read_from(&mut small).map_err(damaged)?;
        let offset = raw.offset_to_point_data;
        // Checked before the `las` crate reads the VLRs and LASzip the chunk table.
        let mut probe = file.try_clone().map_err(|e| Error::io(Io::Open, path, e))?;
        check_chunk_count(path, &mut probe, &raw, len)?;
        check_evlr_length(path, &mut probe, &raw, len)?;
        small
            .seek(SeekFrom::Start(0))
            .map_err(|e| Error::io(Io::Read, path, e))?;
        let header = las::Header::new(&mut small).map_err(damaged)?;
        drop(small);
        let mut f = BufReader::with_capacity((len / 4).clamp(64 << 10, 1 << 20) as usize, file);
        let seek_err = |e: las::Error| {
            las_err(
                path,
                &format!("point {start}"),
                e,
                "the file is damaged or truncated",
            )
        };
        let records = if header.point_format().is_compressed {
            let laz_vlr = laszip_vlr(path, &header)?;
            // Through a small buffer of its own: the check seeks to every chunk, and each seek
            // of the large point buffer would refill it (a megabyte read per chunk).
            check_layer_sizes(
                &mut BufReader::with_capacity(4 << 10, &mut probe),
                &laz_vlr,
                u64::from(offset),
                header.number_of_points(),
                len,
            )
            .map_err(|e| match e {
                LayerCheck::Io(e) => Error::io(Io::Read, path, e),
                LayerCheck::Damaged(m) => Error::input_at(
                    path,
                    m,
                    "the LAZ file is truncated or damaged (a chunk runs past the end of the \
                         file); re-export or re-download it",
                ),
            })?;
            f.seek(SeekFrom::Start(u64::from(offset)))
                .map_err(|e| Error::io(Io::Read, path, e))?;
            // LASzip indexes its chunk table without bounds checks (a table shorter than the
            // points panicked; found by fuzzing): the table must cover every point. A table
            // that cannot be read is LASzip's to report.
            if let Ok(table) = laz::laszip::ChunkTable::read_from(&mut f, &laz_vlr) {
                let covered: u64 = if laz_vlr.uses_variable_size_chunks() {
                    table.as_ref().iter().map(|e| e.point_count).sum()
                } else {
                    table.len() as u64 * u64::from(laz_vlr.chunk_size())
                };
                let count = header.number_of_points();
                if covered < count {
                    return Err(Error::input_at(
                        path,
                        "LAZ chunk table",
                        format!(
                            "its {} chunks hold {covered} points where the header announces \
                             {count}; the file is truncated or damaged, re-export or re-download it",
                            table.len()
                        ),
                    ));
                }
            }
            f.seek(SeekFrom::Start(u64::from(offset)))
                .map_err(|e| Error::io(Io::Read, path, e))?;
            let mut d = laz::LasZipDecompressor::selective(f, laz_vlr, stored_fields())
                .map_err(|e| damaged(e.into()))?;
            if start > 0 {
                d.seek(start).map_err(|e| seek_err(e.into()))?;
            }
            Records::Laz(Box::new(d))
        } else {
            f.seek(SeekFrom::Start(0))
                .map_err(|e| Error::io(Io::Read, path, e))?;
            let mut r = las::Reader::with_options(
                f,
                las::ReaderOptions::default().with_laz_parallelism(las::LazParallelism::No),
            )
            .map_err(damaged)?;
            if start > 0 {
                r.seek(start).map_err(seek_err)?;
            }
            Records::Las(r)
        };
        Ok(LasReader {
            path: path.to_path_buf(),
            records,
            data: las::PointDataBuilder::new().for_header(&header).build(),
            index: start,
            count: header.number_of_points(),
            has_rgb: header.point_format().has_color,
            record_len: usize::from(header.point_format().len()).max(1),
        })
    }

    /// Decodes up to `max` points into `self.data`; returns how many.
    fn fill(&mut self, max: usize) -> std::result::Result<usize, las::Error> {
        let max = max.min((MAX_BATCH_BYTES / self.record_len).max(1));
        match &mut self.records {
            Records::Las(r) => Ok(r.fill_points(max as u64, &mut self.data)? as usize),
            Records::Laz(d) => {
                let n = (self.count.saturating_sub(self.index)).min(max as u64) as usize;
                let bytes = self.data.resize_for(n);
                d.decompress_many(bytes)?;
                Ok(n)
            }
        }
    }
}

impl PointReader for LasReader {
    fn read(&mut self, max: usize, out: &mut Batch) -> Result<usize> {
        out.clear();
        let n = self.fill(max).map_err(|e| {
                las_err(
                    &self.path,
                    &format!("point {}", self.index),
                    e,
                    "the file is damaged or truncated (or its header announces more points than it holds)",
                )
        })?;
        if n == 0 {
            return Ok(0);
        }
        records_to_batch(&self.data, self.has_rgb, out);
        self.index += n as u64;
        Ok(n)
    }
}

/// Appends the points of `d` to `out` in one pass over its records: positions with the header's
/// scale and offset, and the attributes citytile stores. (One pass, not one per column: the
/// records of a batch do not fit in cache.) Offsets from LAS 1.4 R15, tables 7–17: formats 0–5
/// have the scan angle rank (i8, degrees) at byte 16 and colour after the 8-byte GPS time if
/// any; formats 6–10 the classification at 16, the scan angle (i16, 0.006°) at 18 and colour
/// at 30.
fn records_to_batch(d: &las::PointData, has_rgb: bool, out: &mut Batch) {
    let format = d.format();
    let extended = format.is_extended;
    let rgb_at = match (has_rgb && format.has_color, extended) {
        (false, _) => None,
        (true, true) => Some(30),
        (true, false) => Some(if format.has_gps_time { 28 } else { 20 }),
    };
    let t = *d.transforms();
    let n = d.len();
    out.x.reserve(n);
    out.y.reserve(n);
    out.z.reserve(n);
    out.attrs.reserve(n);
    let u16_at = |r: &[u8], i: usize| u16::from_le_bytes([r[i], r[i + 1]]);
    let i32_at = |r: &[u8], i: usize| i32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
    for r in d.raw_bytes().chunks_exact(d.record_len().max(1)) {
        out.x.push(t.x.direct(i32_at(r, 0)));
        out.y.push(t.y.direct(i32_at(r, 4)));
        out.z.push(t.z.direct(i32_at(r, 8)));
        let (class, returns, count, angle) = if extended {
            let degrees = f32::from(u16_at(r, 18) as i16) * 0.006;
            (r[16], r[14] & 15, r[14] >> 4, degrees)
        } else {
            (
                r[15] & 0x1f,
                r[14] & 7,
                (r[14] >> 3) & 7,
                f32::from(r[16] as i8),
            )
        };
        let mut a = PointRecord {
            intensity: u16_at(r, 12),
            class,
            returns: returns | (count << 4),
            scan_angle: (angle * 100.0).round().clamp(-32768.0, 32767.0) as i16,
            ..PointRecord::default()
        };
        if let Some(c) = rgb_at {
            a.rgb = [u16_at(r, c), u16_at(r, c + 2), u16_at(r, c + 4)];
            a.flags |= FLAG_HAS_RGB;
        }
        out.attrs.push(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Lcg;

    /// The one-pass conversion gives what the `las` crate's column accessors give, for every
    /// point format, on random record bytes (extra bytes included).
    #[test]
    fn records_convert_as_the_las_columns_read_them() {
        let mut rng = Lcg(7);
        for f in 0..=10u8 {
            let mut format = las::point::Format::new(f).unwrap();
            format.extra_bytes = 3;
            let transforms = las::Vector {
                x: las::Transform {
                    scale: 0.01,
                    offset: 700_000.0,
                },
                y: las::Transform {
                    scale: 0.001,
                    offset: 6e6,
                },
                z: las::Transform {
                    scale: 0.25,
                    offset: -12.0,
                },
            };
            let n = 257;
            let bytes: Vec<u8> = (0..n * usize::from(format.len()))
                .map(|_| (rng.uniform() * 256.0) as u8)
                .collect();
            let d = las::PointDataBuilder::new()
                .with_format(format)
                .with_transforms(transforms)
                .build_from_bytes(bytes)
                .unwrap();
            let mut b = Batch::default();
            records_to_batch(&d, format.has_color, &mut b);
            assert_eq!(b.len(), n, "format {f}");
            assert!(b.x.iter().copied().eq(d.x()), "format {f}: x");
            assert!(b.y.iter().copied().eq(d.y()), "format {f}: y");
            assert!(b.z.iter().copied().eq(d.z()), "format {f}: z");
            let attrs = &b.attrs;
            assert!(
                attrs.iter().map(|a| a.intensity).eq(d.intensity()),
                "format {f}"
            );
            assert!(
                attrs.iter().map(|a| a.class).eq(d.classification()),
                "format {f}"
            );
            let returns = d.return_number().zip(d.number_of_returns());
            assert!(
                attrs
                    .iter()
                    .map(|a| a.returns)
                    .eq(returns.map(|(r, c)| r | (c << 4))),
                "format {f}: returns"
            );
            let angles = d.scan_angle_degrees().map(|v| (v * 100.0).round() as i16);
            assert!(attrs.iter().map(|a| a.scan_angle).eq(angles), "format {f}");
            match d.rgb() {
                Some(rgb) => assert!(
                    attrs
                        .iter()
                        .map(|a| (a.rgb, a.flags))
                        .eq(rgb.map(|(r, g, b)| ([r, g, b], FLAG_HAS_RGB))),
                    "format {f}: rgb"
                ),
                None => assert!(attrs.iter().all(|a| a.rgb == [0; 3] && a.flags == 0)),
            };
        }
    }
}
