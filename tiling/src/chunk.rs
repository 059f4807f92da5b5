//! One tile's points on disk: a 64-byte header, fixed-stride [`PointRecord`]s, and, when the
//! source gave normals, a section of one normal per record. The file is memory-mapped and read
//! as slices without parsing.
//!
//! Normals live in their own section because most inputs (aerial LiDAR) have none: a 12-byte
//! field in every record would make chunks 40% larger for nothing. Computed normals are derived
//! data and belong to the stage that computes them.
//!
//! A chunk whose tile has been meshed is *cold*: [`compress_cold`] replaces `name.pts` by a
//! zstd-compressed `name.pts.zst` when that saves at least a tenth, and [`ChunkFile::open`]
//! reads either (the compressed one into memory). Manifests name the `.pts` file either way.
//!
//! Positions are f32 metres relative to the tile origin (the lower corner of the tile core, z = 0),
//! which keeps sub-millimetre precision for tiles up to a few kilometres while halving the size of
//! f64 world coordinates. The world position is `origin + pos`.

use bytemuck::{Pod, Zeroable};
use memmap2::Mmap;
use std::fs::File;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use crate::atomic::{AtomicFile, PendingFile};
use crate::grid::TileKey;

/// The chunk file's format version; files of another version are refused on open.
pub const CHUNK_FORMAT_VERSION: u32 = 2;
const MAGIC: [u8; 8] = *b"CTCHUNK\0";

/// `flags` bit: the point has a unit normal from the source (in the normals section).
pub const FLAG_HAS_NORMAL: u8 = 1;
/// `ChunkHeader::sections` bit: a normals section follows the records.
pub const SECTION_NORMALS: u32 = 1;
/// `flags` bit: `rgb` holds a colour from the source.
pub const FLAG_HAS_RGB: u8 = 2;

/// One point as stored in a chunk file (28 bytes, little-endian on disk).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct PointRecord {
    /// Position relative to the tile origin, metres.
    pub pos: [f32; 3],
    /// Colour, 16 bits per channel (8-bit sources are scaled by 257), or zero.
    pub rgb: [u16; 3],
    /// Return intensity as the source gives it.
    pub intensity: u16,
    /// Index of the source file in the manifest's `sources`.
    pub source: u16,
    /// Scan angle in hundredths of a degree (LAS), 0 when unknown.
    pub scan_angle: i16,
    /// ASPRS classification (0 when the source has none).
    pub class: u8,
    /// Return number in the low nibble, number of returns in the high nibble.
    pub returns: u8,
    /// [`FLAG_HAS_NORMAL`] | [`FLAG_HAS_RGB`].
    pub flags: u8,
    /// NDVI from an infrared orthophoto (`[texture] infrared`): 0 unknown, else
    /// 1 + round((NDVI + 1) · 127), so 1–255 span −1…1 ([`ndvi_code`], [`ndvi_value`]).
    pub ndvi: u8,
}

/// [`PointRecord::ndvi`]'s code of an NDVI in −1…1 (never 0, "unknown").
pub fn ndvi_code(ndvi: f32) -> u8 {
    (1.0 + ((ndvi.clamp(-1.0, 1.0) + 1.0) * 127.0).round()) as u8
}

/// The NDVI a [`PointRecord::ndvi`] code stands for; `None` for 0 (unknown).
pub fn ndvi_value(code: u8) -> Option<f32> {
    (code != 0).then(|| f32::from(code - 1) / 127.0 - 1.0)
}

/// The fixed header at the start of every chunk file.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ChunkHeader {
    /// `CTCHUNK\0`.
    pub magic: [u8; 8],
    /// [`CHUNK_FORMAT_VERSION`].
    pub version: u32,
    /// `size_of::<PointRecord>()`.
    pub record_size: u32,
    /// Number of records that follow.
    pub count: u64,
    /// World coordinates of the tile origin.
    pub origin: [f64; 3],
    /// Tile column.
    pub key_i: i32,
    /// Tile row.
    pub key_j: i32,
    /// Optional sections after the records ([`SECTION_NORMALS`]).
    pub sections: u32,
    /// Zero.
    pub reserved: u32,
}

const HEADER_LEN: usize = std::mem::size_of::<ChunkHeader>();
const RECORD_LEN: usize = std::mem::size_of::<PointRecord>();
const NORMAL_LEN: usize = std::mem::size_of::<[f32; 3]>();
const _: () = assert!(HEADER_LEN == 64 && RECORD_LEN == 28);

/// The header of a chunk holding `count` points of tile `key`, with a normals section or not.
pub fn chunk_header(key: TileKey, origin: [f64; 3], count: u64, normals: bool) -> ChunkHeader {
    ChunkHeader {
        magic: MAGIC,
        version: CHUNK_FORMAT_VERSION,
        record_size: RECORD_LEN as u32,
        count,
        origin,
        key_i: key.i,
        key_j: key.j,
        sections: if normals { SECTION_NORMALS } else { 0 },
        reserved: 0,
    }
}

/// BLAKE3 digest (hex) of the chunk file these would make.
pub fn chunk_digest(
    header: &ChunkHeader,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> String {
    digests(header, records, normals).0
}

/// Like [`chunk_digest`], but blind to each record's `source` index: the digest of what meshing
/// reads. Adding or removing an unrelated source file shifts the indices of the files after it,
/// which changes chunk files but not this digest, so those tiles are not solved again.
pub fn points_digest(
    header: &ChunkHeader,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> String {
    digests(header, records, normals).1
}

fn digests(
    header: &ChunkHeader,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> (String, String) {
    let mut d = ChunkDigests::new(header);
    d.records(records);
    if let Some(n) = normals {
        d.normals(n);
    }
    d.finish()
}

/// [`chunk_digest`] and [`points_digest`] in one pass, fed the records (then the normals) block
/// by block in file order. (BLAKE3 gives the same digest however its input is split.)
pub struct ChunkDigests {
    file: blake3::Hasher,
    points: blake3::Hasher,
    block: Vec<PointRecord>,
}

impl ChunkDigests {
    /// Digests of a chunk with this header.
    pub fn new(header: &ChunkHeader) -> ChunkDigests {
        let mut file = blake3::Hasher::new();
        file.update(bytemuck::bytes_of(header));
        ChunkDigests {
            points: file.clone(),
            file,
            block: Vec::with_capacity(4096),
        }
    }

    /// The next records.
    pub fn records(&mut self, records: &[PointRecord]) {
        self.file.update(bytemuck::cast_slice(records));
        for part in records.chunks(4096) {
            self.block.clear();
            self.block.extend_from_slice(part);
            for r in &mut self.block {
                r.source = 0;
            }
            self.points.update(bytemuck::cast_slice(&self.block));
        }
    }

    /// The next normals (after every record).
    pub fn normals(&mut self, normals: &[[f32; 3]]) {
        self.file.update(bytemuck::cast_slice(normals));
        self.points.update(bytemuck::cast_slice(normals));
    }

    /// (chunk digest, points digest), hex.
    pub fn finish(self) -> (String, String) {
        (
            self.file.finalize().to_hex().to_string(),
            self.points.finalize().to_hex().to_string(),
        )
    }
}

/// Writes a chunk file atomically.
pub fn write_chunk(
    path: &Path,
    header: &ChunkHeader,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> io::Result<()> {
    write_chunk_pending(path, header, records, normals)?.finish()?;
    crate::atomic::sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// Writes a chunk file under a temporary name and starts its writeback; it appears at `path`
/// when [`PendingFile::finish`] is called.
pub fn write_chunk_pending(
    path: &Path,
    header: &ChunkHeader,
    records: &[PointRecord],
    normals: Option<&[[f32; 3]]>,
) -> io::Result<PendingFile> {
    let mut w = ChunkWriter::create(path, header)?;
    w.records(records)?;
    if let Some(n) = normals {
        w.normals(n)?;
    }
    w.into_pending()
}

/// A chunk file written block by block: the records in order, then (if the header announces
/// them) the normals; see [`write_chunk_pending`].
pub struct ChunkWriter {
    file: AtomicFile,
    header: ChunkHeader,
    records: u64,
    normals: u64,
}

impl ChunkWriter {
    /// Starts the chunk file `path` (under a temporary name) with its header.
    pub fn create(path: &Path, header: &ChunkHeader) -> io::Result<ChunkWriter> {
        let mut file = AtomicFile::create(path)?;
        file.write_all(bytemuck::bytes_of(header))?;
        Ok(ChunkWriter {
            file,
            header: *header,
            records: 0,
            normals: 0,
        })
    }

    /// Appends records.
    pub fn records(&mut self, records: &[PointRecord]) -> io::Result<()> {
        debug_assert_eq!(self.normals, 0, "records after normals");
        self.records += records.len() as u64;
        self.file.write_all(bytemuck::cast_slice(records))
    }

    /// Appends normals (after every record).
    pub fn normals(&mut self, normals: &[[f32; 3]]) -> io::Result<()> {
        self.normals += normals.len() as u64;
        self.file.write_all(bytemuck::cast_slice(normals))
    }

    /// Checks that the file holds what its header announces and starts its writeback.
    pub fn into_pending(self) -> io::Result<PendingFile> {
        let path = self.file.path().to_path_buf();
        self.into_pending_at(&path)
    }

    /// Like [`ChunkWriter::into_pending`], but the file will appear at `path` (in the same
    /// folder): a chunk named by its digest, known once every record is written.
    pub fn into_pending_at(self, path: &Path) -> io::Result<PendingFile> {
        let want_normals = if self.header.sections & SECTION_NORMALS != 0 {
            self.header.count
        } else {
            0
        };
        if self.records != self.header.count || self.normals != want_normals {
            return Err(io::Error::other(format!(
                "chunk writer given {} records and {} normals for a header of {} and {}",
                self.records, self.normals, self.header.count, want_normals
            )));
        }
        self.file.into_pending_at(path)
    }
}

/// The compressed form of chunk file `path` (`name.pts.zst`).
pub fn compressed_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_os_string();
    name.push(".zst");
    PathBuf::from(name)
}

/// Whether chunk file `path` is present, plain or compressed.
pub fn chunk_exists(path: &Path) -> bool {
    path.is_file() || compressed_path(path).is_file()
}

/// zstd level of cold chunks: 2.8× smaller on aerial LiDAR at a few hundred MB/s.
const ZSTD_LEVEL: i32 = 3;

/// Compresses a cold chunk file (see the module notes): writes `name.pts.zst` atomically, then
/// removes `name.pts`, unless compression saves less than a tenth. Returns the bytes saved.
pub fn compress_cold(path: &Path) -> io::Result<u64> {
    let Ok(plain) = std::fs::read(path) else {
        return Ok(0); // already compressed (or gone: the store's garbage collector's business)
    };
    let packed = zstd::bulk::compress(&plain, ZSTD_LEVEL)?;
    if packed.len() as u64 * 10 > plain.len() as u64 * 9 {
        return Ok(0);
    }
    crate::atomic::write_atomic(&compressed_path(path), &packed)?;
    std::fs::remove_file(path)?;
    Ok((plain.len() - packed.len()) as u64)
}

/// Bytes of a chunk file: mapped, or decompressed into 8-byte-aligned memory.
#[derive(Debug)]
enum Bytes {
    Mapped(Mmap),
    Owned(Vec<u64>, usize),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Mapped(m) => m,
            Bytes::Owned(v, len) => &bytemuck::cast_slice(v)[..*len],
        }
    }
}

/// A chunk file opened read-only: memory-mapped, or decompressed when cold.
#[derive(Debug)]
pub struct ChunkFile {
    map: Bytes,
    header: ChunkHeader,
}

impl ChunkFile {
    /// Opens and checks a chunk file (plain, or its `.zst` when the plain one is gone): magic,
    /// version, record size and length must all agree.
    pub fn open(path: &Path) -> io::Result<ChunkFile> {
        let bad = |msg: String| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{}: {msg}", path.display()),
            )
        };
        let map = match File::open(path) {
            // SAFETY: chunk files are written once (atomically) and never modified in place; a
            // concurrent writer would replace the file by rename, leaving this mapping intact.
            Ok(file) => Bytes::Mapped(unsafe { Mmap::map(&file)? }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                let zpath = compressed_path(path);
                let file = File::open(&zpath).map_err(|_| e)?;
                let mut dec = zstd::Decoder::new(file)?;
                let mut head = [0u8; HEADER_LEN];
                dec.read_exact(&mut head)
                    .map_err(|e| bad(format!("compressed chunk: {e}")))?;
                let h: ChunkHeader = bytemuck::pod_read_unaligned(&head);
                // The header's count sizes the buffer only once the magic and version agree
                // and the size is what the compressed file could hold (zstd's ratio is
                // below 2^12 for this data); the length is checked again below.
                let zlen = std::fs::metadata(&zpath)?.len() as u128;
                let per_point = (RECORD_LEN + NORMAL_LEN) as u128;
                let want = h.count as u128 * per_point + HEADER_LEN as u128;
                if h.magic != MAGIC || h.version != CHUNK_FORMAT_VERSION || want > zlen << 12 {
                    return Err(bad("damaged compressed chunk header".into()));
                }
                let mut rest = Vec::new();
                // One byte more than the largest valid size, so the length check sees excess.
                (&mut dec)
                    .take((want - HEADER_LEN as u128 + 1) as u64)
                    .read_to_end(&mut rest)
                    .map_err(|e| bad(format!("compressed chunk: {e}")))?;
                let len = HEADER_LEN + rest.len();
                let mut v = vec![0u64; len.div_ceil(8)];
                let b: &mut [u8] = bytemuck::cast_slice_mut(&mut v);
                b[..HEADER_LEN].copy_from_slice(&head);
                b[HEADER_LEN..len].copy_from_slice(&rest);
                Bytes::Owned(v, len)
            }
            Err(e) => return Err(e),
        };
        if map.len() < HEADER_LEN {
            return Err(bad("too short for a chunk header".into()));
        }
        let header: ChunkHeader = bytemuck::pod_read_unaligned(&map[..HEADER_LEN]);
        if header.magic != MAGIC {
            return Err(bad("not a citytile chunk file (bad magic)".into()));
        }
        if header.version != CHUNK_FORMAT_VERSION {
            return Err(bad(format!(
                "chunk format version {} but this citytile reads {}; run `citytile ingest` again",
                header.version, CHUNK_FORMAT_VERSION
            )));
        }
        if header.record_size as usize != RECORD_LEN {
            return Err(bad(format!("record size {}", header.record_size)));
        }
        if header.sections & !SECTION_NORMALS != 0 {
            return Err(bad(format!("unknown sections {:#x}", header.sections)));
        }
        let per_point = RECORD_LEN
            + if header.sections & SECTION_NORMALS != 0 {
                NORMAL_LEN
            } else {
                0
            };
        let want = (header.count as u128) * per_point as u128 + HEADER_LEN as u128;
        if want != map.len() as u128 {
            return Err(bad(format!(
                "header says {} points ({} bytes) but the file has {} bytes",
                header.count,
                want,
                map.len()
            )));
        }
        Ok(ChunkFile { map, header })
    }

    /// The file's header.
    pub fn header(&self) -> &ChunkHeader {
        &self.header
    }

    /// The tile this chunk belongs to.
    pub fn key(&self) -> TileKey {
        TileKey {
            i: self.header.key_i,
            j: self.header.key_j,
        }
    }

    /// All points, straight from the mapping.
    pub fn records(&self) -> &[PointRecord] {
        // The mapping is page-aligned and the header is 64 bytes, so records are aligned.
        let end = HEADER_LEN + self.header.count as usize * RECORD_LEN;
        bytemuck::cast_slice(&self.map[HEADER_LEN..end])
    }

    /// One normal per record (zero where a point has none), when the source gave normals.
    pub fn normals(&self) -> Option<&[[f32; 3]]> {
        (self.header.sections & SECTION_NORMALS != 0).then(|| {
            let start = HEADER_LEN + self.header.count as usize * RECORD_LEN;
            bytemuck::cast_slice(&self.map[start..])
        })
    }

    /// World position of a record.
    pub fn world(&self, r: &PointRecord) -> [f64; 3] {
        let o = self.header.origin;
        [
            o[0] + r.pos[0] as f64,
            o[1] + r.pos[1] as f64,
            o[2] + r.pos[2] as f64,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_digest_ignores_source_indices_only() {
        let h = chunk_header(TileKey { i: 1, j: 2 }, [0.0; 3], 5000, false);
        let recs: Vec<PointRecord> = (0..5000)
            .map(|i| PointRecord {
                pos: [i as f32, 1.0, 2.0],
                source: (i % 3) as u16,
                ..Default::default()
            })
            .collect();
        let mut shifted = recs.clone();
        shifted.iter_mut().for_each(|r| r.source += 1);
        assert_ne!(
            chunk_digest(&h, &recs, None),
            chunk_digest(&h, &shifted, None)
        );
        assert_eq!(
            points_digest(&h, &recs, None),
            points_digest(&h, &shifted, None)
        );
        let mut moved = recs.clone();
        moved[4500].pos[2] += 0.01;
        assert_ne!(
            points_digest(&h, &recs, None),
            points_digest(&h, &moved, None)
        );
    }

    #[test]
    fn cold_chunks_compress_and_read_back_equal() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.pts");
        let recs: Vec<PointRecord> = (0..5000)
            .map(|i| PointRecord {
                pos: [(i % 100) as f32 * 0.5, (i / 100) as f32 * 0.5, 2.0],
                class: 2,
                ..Default::default()
            })
            .collect();
        let normals: Vec<[f32; 3]> = vec![[0.0, 0.0, 1.0]; 5000];
        let h = chunk_header(TileKey { i: 1, j: 2 }, [10.0, 20.0, 0.0], 5000, true);
        write_chunk(&p, &h, &recs, Some(&normals)).unwrap();
        let plain_len = std::fs::metadata(&p).unwrap().len();
        let saved = compress_cold(&p).unwrap();
        assert!(saved > plain_len / 2, "saved {saved} of {plain_len}");
        assert!(!p.exists() && compressed_path(&p).is_file() && chunk_exists(&p));
        let c = ChunkFile::open(&p).unwrap();
        assert_eq!(c.records(), &recs[..]);
        assert_eq!(c.normals().unwrap(), &normals[..]);
        assert_eq!(c.world(&c.records()[101]), [10.5, 20.5, 2.0]);
        // Compressing again is a no-op; a damaged compressed file is an error, not a panic.
        assert_eq!(compress_cold(&p).unwrap(), 0);
        let z = compressed_path(&p);
        let mut bytes = std::fs::read(&z).unwrap();
        bytes.truncate(bytes.len() / 2);
        std::fs::write(&z, &bytes).unwrap();
        assert!(ChunkFile::open(&p).is_err());
        // A count claiming far more points than the file could hold is refused before reading.
        let mut head = h;
        head.count = 1 << 40;
        let packed = zstd::bulk::compress(bytemuck::bytes_of(&head), 3).unwrap();
        std::fs::write(&z, packed).unwrap();
        let e = ChunkFile::open(&p).unwrap_err().to_string();
        assert!(e.contains("damaged compressed chunk header"), "{e}");
        // Incompressible data stays plain.
        let q = dir.path().join("noise.pts");
        let mut noisy = vec![PointRecord::default(); 5000];
        let mut rng = 1u64;
        for b in bytemuck::cast_slice_mut::<PointRecord, u8>(&mut noisy) {
            rng = rng
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            *b = (rng >> 56) as u8;
        }
        let hq = chunk_header(TileKey { i: 0, j: 0 }, [0.0; 3], 5000, false);
        write_chunk(&q, &hq, &noisy, None).unwrap();
        assert_eq!(compress_cold(&q).unwrap(), 0);
        assert!(q.is_file() && !compressed_path(&q).exists());
    }

    #[test]
    fn write_open_roundtrip_and_rejects_damage() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.pts");
        let recs: Vec<PointRecord> = (0..1000)
            .map(|i| PointRecord {
                pos: [i as f32 * 0.25, 1.0, 2.0],
                class: (i % 7) as u8,
                ..Default::default()
            })
            .collect();
        let key = TileKey { i: -3, j: 9 };
        let normals: Vec<[f32; 3]> = (0..1000).map(|i| [0.0, (i % 2) as f32, 1.0]).collect();
        let plain = dir.path().join("plain.pts");
        let h0 = chunk_header(key, [100.0, 200.0, 0.0], recs.len() as u64, false);
        write_chunk(&plain, &h0, &recs, None).unwrap();
        let c0 = ChunkFile::open(&plain).unwrap();
        assert_eq!(c0.records(), &recs[..]);
        assert!(c0.normals().is_none());
        let h = chunk_header(key, [100.0, 200.0, 0.0], recs.len() as u64, true);
        write_chunk(&p, &h, &recs, Some(&normals)).unwrap();
        let digest = chunk_digest(&h, &recs, Some(&normals));
        assert_eq!(
            digest,
            blake3::hash(&std::fs::read(&p).unwrap())
                .to_hex()
                .to_string()
        );
        let c = ChunkFile::open(&p).unwrap();
        assert_eq!(c.key(), key);
        assert_eq!(c.records(), &recs[..]);
        assert_eq!(c.normals().unwrap(), &normals[..]);
        assert_eq!(c.world(&c.records()[4]), [101.0, 201.0, 2.0]);

        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(ChunkFile::open(&p)
            .unwrap_err()
            .to_string()
            .contains("bytes"));
        let mut bad = bytes.clone();
        bad[8] = 99;
        std::fs::write(&p, &bad).unwrap();
        assert!(ChunkFile::open(&p)
            .unwrap_err()
            .to_string()
            .contains("version 99"));
        bad = bytes;
        bad[0] = b'X';
        std::fs::write(&p, &bad).unwrap();
        assert!(ChunkFile::open(&p)
            .unwrap_err()
            .to_string()
            .contains("magic"));
    }
}
