//! Shared pieces of citytile's fixture generators and benchmarks (not part of the product).

pub mod city;
pub mod geotiff;
pub mod scale;
pub mod texture_scene;

use std::path::Path;

/// How the copies are cut into files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `n` whole copies per output file (large files, like a merged delivery).
    CopiesPerFile(usize),
    /// The fixture's own six 50 m files for every copy (many small tile-shaped files, like a
    /// LiDAR HD or AHN delivery).
    LikeSource,
}

/// Writes `copies` copies of the Montpellier fixture (six LAZ files, 405,937 points, 150 m ×
/// 100 m) side by side, as LAS or LAZ 1.4 format 8 with the source's CRS, cut into files by
/// `layout`. Copies are laid out in rows of `cols` blocks. Streams: one copy in memory.
pub fn scale_fixture(
    fixture_dir: &Path,
    out_dir: &Path,
    copies: usize,
    layout: Layout,
    cols: usize,
    compressed: bool,
) -> anyhow::Result<u64> {
    std::fs::create_dir_all(out_dir)?;
    let mut files: Vec<_> = std::fs::read_dir(fixture_dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    files.retain(|p| p.extension().is_some_and(|e| e == "laz"));
    files.sort();
    // One copy in memory, as (source file, points).
    let mut block: Vec<Vec<las::Point>> = Vec::new();
    let mut header = None;
    for f in &files {
        let mut r = las::Reader::from_path(f)?;
        if header.is_none() {
            header = Some(r.header().clone());
        }
        let pd = r.read_all()?;
        // las 0.11's `points()` leaves `nir` unset for formats 8 and 10; the column has it.
        let nir: Vec<u16> = pd.nir().map(|n| n.collect()).unwrap_or_default();
        let mut pts = Vec::with_capacity(pd.len());
        for (k, p) in pd.points().enumerate() {
            let mut p = p?;
            if let Some(n) = nir.get(k) {
                p.nir = Some(*n);
            }
            pts.push(p);
        }
        block.push(pts);
    }
    let header =
        header.ok_or_else(|| anyhow::anyhow!("no LAZ files in {}", fixture_dir.display()))?;
    let (x0, y0) = (770_500.0, 6_277_500.0);
    let ext = if compressed { "laz" } else { "las" };
    // Output files as lists of (copy, source file index).
    let mut outputs: Vec<Vec<(usize, usize)>> = Vec::new();
    match layout {
        Layout::CopiesPerFile(n) => {
            for first in (0..copies).step_by(n.max(1)) {
                outputs.push(
                    (first..(first + n.max(1)).min(copies))
                        .flat_map(|c| (0..block.len()).map(move |s| (c, s)))
                        .collect(),
                );
            }
        }
        Layout::LikeSource => {
            for c in 0..copies {
                for s in 0..block.len() {
                    outputs.push(vec![(c, s)]);
                }
            }
        }
    }
    let mut written = 0u64;
    for (k, parts) in outputs.iter().enumerate() {
        let mut b = las::Builder::from(header.clone());
        b.point_format.is_compressed = compressed;
        let mut w =
            las::Writer::from_path(out_dir.join(format!("part_{k:04}.{ext}")), b.into_header()?)?;
        for &(c, s) in parts {
            let (dx, dy) = ((c % cols) as f64 * 150.0, (c / cols) as f64 * 100.0);
            for p in &block[s] {
                let mut q = p.clone();
                q.x = x0 + (p.x - x0) + dx;
                q.y = y0 + (p.y - y0) + dy;
                w.write_point(q)?;
                written += 1;
            }
        }
        w.close()?;
    }
    Ok(written)
}

/// Reads every point of every LAS/LAZ file in `dir` with the `las` crate and discards it,
/// in ranges of `unit` points spread over the current rayon pool: the raw decode rate. The
/// points go into the crate's `PointData` (for LAZ, every field decompressed; for LAS, a copy
/// of the records) and their x is summed.
pub fn raw_decode(dir: &Path, unit: u64) -> anyhow::Result<u64> {
    decode(dir, unit, false)
}

/// Like [`raw_decode`], but every field of every point is decoded, as a `las::Point` each
/// (`PointData::points`).
pub fn raw_decode_points(dir: &Path, unit: u64) -> anyhow::Result<u64> {
    decode(dir, unit, true)
}

fn decode(dir: &Path, unit: u64, rows: bool) -> anyhow::Result<u64> {
    use rayon::prelude::*;
    let mut files: Vec<_> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    files.sort();
    let mut units = Vec::new();
    for f in &files {
        let n = las::Reader::from_path(f)?.header().number_of_points();
        let mut s = 0;
        while s < n {
            units.push((f.clone(), s, unit.min(n - s)));
            s += unit;
        }
    }
    let counts: Vec<anyhow::Result<u64>> = units
        .par_iter()
        .map(|(f, start, count)| {
            let file = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(f)?);
            let mut r = las::Reader::with_options(
                file,
                las::ReaderOptions::default().with_laz_parallelism(las::LazParallelism::No),
            )?;
            r.seek(*start)?;
            let mut pd = las::PointDataBuilder::new().for_header(r.header()).build();
            let (mut left, mut sum) = (*count, 0.0f64);
            while left > 0 {
                let n = r.fill_points(left.min(1 << 16), &mut pd)?;
                if n == 0 {
                    break;
                }
                if rows {
                    for p in pd.points() {
                        let p = p?;
                        sum += p.x + p.gps_time.unwrap_or(0.0) + f64::from(p.intensity);
                    }
                } else {
                    sum += pd.x().sum::<f64>();
                }
                left -= n;
            }
            std::hint::black_box(sum);
            Ok(*count - left)
        })
        .collect();
    counts.into_iter().sum()
}

/// Runs `citytile build region.toml --json --quiet` in `dir` (the release binary of this
/// workspace) and returns the wall time (s) and the JSON summary.
pub fn run_build(dir: &Path) -> anyhow::Result<(f64, serde_json::Value)> {
    run_citytile(dir, "build")
}

/// Runs `citytile <command> region.toml --json --quiet` in `dir` (the release binary of this
/// workspace, or `$CITYTILE_BIN` for an A/B comparison of two builds) and returns the wall
/// time (s) and the JSON summary.
pub fn run_citytile(dir: &Path, command: &str) -> anyhow::Result<(f64, serde_json::Value)> {
    run_citytile_bin(&citytile_bin(), dir, command)
}

/// The `citytile` binary the benchmarks run: `$CITYTILE_BIN`, else this workspace's release
/// build.
pub fn citytile_bin() -> std::path::PathBuf {
    std::env::var_os("CITYTILE_BIN").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/citytile"),
        std::path::PathBuf::from,
    )
}

/// [`run_citytile`] with the binary `bin`.
pub fn run_citytile_bin(
    bin: &Path,
    dir: &Path,
    command: &str,
) -> anyhow::Result<(f64, serde_json::Value)> {
    use anyhow::Context;
    let t = std::time::Instant::now();
    let out = std::process::Command::new(bin)
        .args([command, "region.toml", "--json", "--quiet"])
        .current_dir(dir)
        .output()
        .context("run citytile (build it first: cargo build --release)")?;
    anyhow::ensure!(
        out.status.success(),
        "{command} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok((
        t.elapsed().as_secs_f64(),
        serde_json::from_slice(&out.stdout)?,
    ))
}
