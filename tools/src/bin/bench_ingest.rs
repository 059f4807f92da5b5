//! Ingest benchmark (issue: foundation). In one run, on the Montpellier fixture scaled to ~2M
//! and ~20M points as LAS and LAZ:
//! - raw decode rate: every point read with the `las` crate and discarded, over the same
//!   ranges and the same thread pool as the ingest (the reference);
//! - `citytile ingest` (a child process, all cores): points/s and peak RSS;
//!
//! Raw decode and ingest alternate five times per dataset; it prints the median ingest /
//! raw-decode ratio with every round's (target ≥ 0.7), and peak RSS 20M / 2M (target ≤ 1.2).
//!
//! Run: `cargo run --release -p citytile-tools --bin bench_ingest` (data go to tools/data/).

use citytile_tools::Layout;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The ingest's work-unit size, so both sides decode the same ranges.
const UNIT: u64 = citytile::stages::ingest::run::UNIT_POINTS;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn dataset(copies: usize, layout: Layout, compressed: bool) -> anyhow::Result<PathBuf> {
    let name = format!(
        "scaled_{copies}x_{}{}",
        if compressed { "laz" } else { "las" },
        if layout == Layout::LikeSource {
            "_tiles"
        } else {
            ""
        }
    );
    let dir = root().join("tools/data").join(&name);
    let marker = dir.join("COMPLETE");
    if !marker.exists() {
        let t = Instant::now();
        let _ = std::fs::remove_dir_all(&dir);
        let n = citytile_tools::scale_fixture(
            &root().join("fixtures/montpellier/data"),
            &dir.join("data"),
            copies,
            layout,
            10,
            compressed,
        )?;
        std::fs::write(
            dir.join("region.toml"),
            "[region]\nname = \"scaled\"\ncrs = \"EPSG:2154\"\n[[sources]]\npath = \"data/*\"\n[tiling]\ntile_size = 100\nskirt = 4\n",
        )?;
        std::fs::write(&marker, n.to_string())?;
        eprintln!(
            "generated {name}: {n} points in {:.1} s",
            t.elapsed().as_secs_f64()
        );
    }
    Ok(dir)
}

struct Row {
    name: String,
    points: u64,
    raw_1t: f64,
    raw: f64,
    ingest: f64,
    /// ingest / raw decode of each round.
    ratios: Vec<f64>,
    /// Ingest points/s of each round.
    ingests: Vec<f64>,
    /// LAS only: ingest / the least time for the raw decode and for writing and fsyncing the
    /// chunk bytes, overlapped, of each round.
    durable_ratios: Vec<f64>,
    /// LAS only: seconds to write and fsync the chunk bytes alone, each round.
    durable_secs: Vec<f64>,
    /// LAS only: every field of every point decoded (`las::Point`s), points/s, each round.
    rows: Vec<f64>,
    rss: u64,
    /// Points in the chunk store (skirts store some twice).
    stored: u64,
}

fn measure(copies: usize, layout: Layout, compressed: bool) -> anyhow::Result<Row> {
    let dir = dataset(copies, layout, compressed)?;
    let data = dir.join("data");
    // Warm the page cache so neither side pays for the disk.
    citytile_tools::raw_decode(&data, UNIT)?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let t = Instant::now();
    let n = one.install(|| citytile_tools::raw_decode(&data, UNIT))?;
    let raw_1t = n as f64 / t.elapsed().as_secs_f64();
    // Raw decode and ingest alternate, ROUNDS times: this machine's speed drifts by ±20%
    // over minutes, and each ratio compares two runs a few seconds apart.
    let (mut raws, mut ingests, mut ratios, mut rss, mut stored) = (vec![], vec![], vec![], 0, 0);
    let (mut durable_ratios, mut durable_secs, mut rows) = (vec![], vec![], vec![]);
    for _ in 0..ROUNDS {
        let t = Instant::now();
        let n2 = citytile_tools::raw_decode(&data, UNIT)?;
        let raw = n2 as f64 / t.elapsed().as_secs_f64();
        let (ingest, peak, kept) = ingest_once(&dir, n)?;
        stored = kept;
        raws.push(raw);
        ingests.push(ingest);
        ratios.push(ingest / raw);
        rss = rss.max(peak);
        if !compressed {
            // The least any ingest of these points must do: decode them, and get the chunk
            // bytes durably to disk (measured now: this disk's speed drifts too), the two
            // overlapping perfectly.
            let (secs, _) = durable_write(kept)?;
            let least = n as f64 / (n as f64 / raw).max(secs);
            durable_ratios.push(ingest / least);
            durable_secs.push(secs);
            let t = Instant::now();
            let n3 = citytile_tools::raw_decode_points(&data, UNIT)?;
            rows.push(n3 as f64 / t.elapsed().as_secs_f64());
        }
    }
    Ok(Row {
        name: format!(
            "{}M {}{}",
            (n as f64 / 1e6).round(),
            if compressed { "LAZ" } else { "LAS" },
            if layout == Layout::LikeSource {
                " tiles"
            } else {
                ""
            }
        ),
        points: n,
        raw_1t,
        raw: median(raws),
        ingest: median(ingests.clone()),
        ingests,
        ratios,
        durable_ratios,
        durable_secs,
        rows,
        rss,
        stored,
    })
}

/// Writes as many bytes as `stored` chunk records (28 B each) to a file and fsyncs it:
/// (seconds, bytes).
fn durable_write(stored: u64) -> anyhow::Result<(f64, u64)> {
    use std::io::Write;
    let path = root().join("tools/data/durable_write.tmp");
    let bytes = stored * 28;
    let block = vec![0x5au8; 1 << 20];
    let t = Instant::now();
    let mut f = std::fs::File::create(&path)?;
    let mut left = bytes;
    while left > 0 {
        let n = left.min(block.len() as u64) as usize;
        f.write_all(&block[..n])?;
        left -= n as u64;
    }
    f.sync_all()?;
    let secs = t.elapsed().as_secs_f64();
    std::fs::remove_file(&path)?;
    Ok((secs, bytes))
}

/// Rounds of raw decode + ingest per dataset.
const ROUNDS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One `citytile ingest` from scratch: (points/s, peak RSS bytes, points stored).
fn ingest_once(dir: &Path, points: u64) -> anyhow::Result<(f64, u64, u64)> {
    let _ = std::fs::remove_dir_all(dir.join("build"));
    let (_, v) = citytile_tools::run_citytile(dir, "ingest")?;
    anyhow::ensure!(
        v["ingest"]["points_read"].as_u64() == Some(points),
        "ingest read a different count"
    );
    Ok((
        v["ingest"]["points_per_second"].as_f64().unwrap_or(0.0),
        v["ingest"]["peak_rss_bytes"].as_u64().unwrap_or(0),
        v["ingest"]["points_stored"].as_u64().unwrap_or(0),
    ))
}

fn main() -> anyhow::Result<()> {
    let threads = rayon::current_num_threads();
    println!("ingest benchmark, {threads} threads; rates in million points per second\n");
    println!(
        "{:<16} {:>11} {:>10} {:>10} {:>10} {:>22} {:>13}",
        "dataset",
        "points",
        "raw 1 thr",
        "raw all",
        "ingest",
        "ingest/raw (median; all)",
        "peak RSS MiB"
    );
    let mut rows = Vec::new();
    // Large files (5 copies, ~2M points each) and the delivery layout (the fixture's own 50 m
    // files, ~68k points each) for LAZ; large files for LAS.
    let cases = [
        (Layout::CopiesPerFile(5), false),
        (Layout::CopiesPerFile(5), true),
        (Layout::LikeSource, true),
    ];
    for (layout, compressed) in cases {
        for copies in [5, 50] {
            let r = measure(copies, layout, compressed)?;
            let all: Vec<String> = r.ratios.iter().map(|x| format!("{x:.2}")).collect();
            println!(
                "{:<16} {:>11} {:>10.2} {:>10.2} {:>10.2} {:>22} {:>13.0}",
                r.name,
                r.points,
                r.raw_1t / 1e6,
                r.raw / 1e6,
                r.ingest / 1e6,
                format!("{:.2}; {}", median(r.ratios.clone()), all.join(" ")),
                r.rss as f64 / (1 << 20) as f64
            );
            rows.push(r);
        }
    }
    println!();
    // What uncompressed LAS is up against: its raw decode is a memory copy, while an ingest
    // must at least write its chunks durably. Against decoding and writing and fsyncing the
    // same chunk bytes alone, perfectly overlapped (the least any ingest must do), by round:
    for r in rows.iter().filter(|r| !r.durable_ratios.is_empty()) {
        let all: Vec<String> = r.durable_ratios.iter().map(|x| format!("{x:.2}")).collect();
        let secs = median(r.durable_secs.clone());
        println!(
            "{}: writing its chunk bytes ({:.0} MB) and fsyncing them alone: {:.2} s (median), \
             {:.1} M points/s, a ceiling of {:.2}× its raw decode; ingest / the slower of raw \
             decode and that write: {:.2} (median; {})",
            r.name,
            r.stored as f64 * 28.0 / 1e6,
            secs,
            r.points as f64 / secs / 1e6,
            r.points as f64 / secs / r.raw,
            median(r.durable_ratios.clone()),
            all.join(" ")
        );
        let ratios: Vec<f64> = r.rows.iter().zip(&r.ingests).map(|(d, i)| i / d).collect();
        let all: Vec<String> = ratios.iter().map(|x| format!("{x:.2}")).collect();
        println!(
            "{}: every field of every point decoded (las::Point): {:.1} M points/s (median); \
             ingest / that: {:.2} (median; {})",
            r.name,
            median(r.rows.clone()) / 1e6,
            median(ratios.clone()),
            all.join(" ")
        );
    }
    println!();
    for pair in rows.chunks(2) {
        println!(
            "peak RSS {} / {}: {:.2} (target ≤ 1.2)",
            pair[1].name,
            pair[0].name,
            pair[1].rss as f64 / pair[0].rss as f64
        );
    }
    Ok(())
}
