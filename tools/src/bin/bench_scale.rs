//! City-scale benchmark (issue: city scale on one machine). Writes synthetic cities of 10M,
//! 50M and 200M points as LAS (`citytile_tools::scale`, streaming), runs one `citytile build`
//! on each with default settings, and prints, per size: wall time and points/s end to end and
//! per stage, peak RSS, input / intermediate / output bytes, and the accuracy of a sample of
//! tiles against the exact surface. Then the ratios the issue sets targets for, against the
//! smallest size of the same run: peak RSS (≤ 1.25×, and under 4 GiB), throughput (≥ 0.8×),
//! intermediates / input (< 2×).
//!
//! Run: `cargo build --release && cargo run --release -p citytile-tools --bin bench_scale
//! [MILLIONS ...]` (default `10 50 200`; data and builds go to tools/data/scale_<n>m/, about
//! 150 bytes of disk per point at the largest size; `--keep` keeps each build).
//! `--reference BIN` builds each size with another `citytile` binary first, on the same data
//! in the same run, and prints both rows and their ratios (this host's speed drifts between
//! runs by more than most changes move it).

use anyhow::Result;
use citytile::mesh::distance::TriangleGrid;
use citytile::mesh::Mesh;
use citytile_tools::city::{City, Rng};
use citytile_tools::scale::{write_city, Options, ORIGIN};
use rayon::prelude::*;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Bytes of the files under `p` (recursively).
fn bytes(p: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(p) else {
        return std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    };
    rd.flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => bytes(&e.path()),
            _ => e.metadata().map(|m| m.len()).unwrap_or(0),
        })
        .sum()
}

struct Row {
    points: f64,
    tiles: u64,
    wall: f64,
    v: Value,
    rss: f64,
    input: u64,
    inter: u64,
    output: u64,
    acc: Accuracy,
}

#[derive(Default)]
struct Accuracy {
    m2t_median: f64,
    m2t_p95: f64,
    t2m_median: f64,
    t2m_p95: f64,
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Mesh→truth (every vertex) and truth→mesh (2,000 exact top-surface points per tile core)
/// on four tiles spread over the index, 10 m inside their core (the region edge is excluded).
fn accuracy(build: &Path, city: &City) -> Result<Accuracy> {
    let index: Value = serde_json::from_slice(&std::fs::read(build.join("meshes/index.json"))?)?;
    let tiles = index["tiles"].as_array().cloned().unwrap_or_default();
    let (mut m2t, mut t2m) = (Vec::new(), Vec::new());
    let picks: Vec<&Value> = (1..=4).map(|k| &tiles[k * tiles.len() / 5]).collect();
    for t in &picks {
        let mut mesh = citytile::mesh_file::read_mesh_file(
            &build.join("meshes").join(t["file"].as_str().unwrap_or("")),
        )?;
        for v in &mut mesh.vertices {
            v[0] -= ORIGIN[0];
            v[1] -= ORIGIN[1];
        }
        let (lo, hi) = mesh.bounds();
        let win = [lo[0] + 10.0, lo[1] + 10.0, hi[0] - 10.0, hi[1] - 10.0];
        let (tv, tf) = city.truth_window(
            [win[0] - 5.0, win[1] - 5.0, win[2] + 5.0, win[3] + 5.0],
            0.25,
        );
        let truth = Mesh {
            vertices: tv,
            faces: tf,
            density: None,
        };
        let inside =
            |p: &[f64; 3]| p[0] > win[0] && p[0] < win[2] && p[1] > win[1] && p[1] < win[3];
        let gt = TriangleGrid::new(&truth);
        m2t.extend(
            mesh.vertices
                .par_iter()
                .filter(|p| inside(p))
                .map(|p| gt.distance(*p))
                .collect::<Vec<_>>(),
        );
        let gm = TriangleGrid::new(&mesh);
        let mut rng = Rng(7);
        let exact: Vec<[f64; 3]> = (0..2000)
            .map(|_| {
                let x = win[0] + rng.uniform() * (win[2] - win[0]);
                let y = win[1] + rng.uniform() * (win[3] - win[1]);
                city.top(x, y).0
            })
            .collect();
        t2m.extend(
            exact
                .par_iter()
                .map(|p| gm.distance(*p))
                .collect::<Vec<_>>(),
        );
    }
    Ok(Accuracy {
        m2t_median: quantile(&mut m2t, 0.5),
        m2t_p95: quantile(&mut m2t, 0.95),
        t2m_median: quantile(&mut t2m, 0.5),
        t2m_p95: quantile(&mut t2m, 0.95),
    })
}

fn run(millions: u64, keep: bool, bin: &Path) -> Result<Row> {
    let dir = root().join(format!("tools/data/scale_{millions}m"));
    let o = Options {
        out: dir.clone(),
        points: millions * 1_000_000,
        density: 10.0,
        laz: false,
        seed: 7,
    };
    let t = std::time::Instant::now();
    let w = write_city(&o)?;
    eprintln!(
        "{}: {} points in {} files ({:.0} s to write or find)",
        dir.display(),
        w.points,
        w.files,
        t.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(dir.join("build"));
    let (wall, v) = citytile_tools::run_citytile_bin(bin, &dir, "build")?;
    let b = dir.join("build");
    let inter = ["chunks", "meshes", "lod"]
        .iter()
        .map(|d| bytes(&b.join(d)))
        .sum();
    let output = ["tiles", "tileset.json", "gltf", "versions"]
        .iter()
        .map(|d| bytes(&b.join(d)))
        .sum();
    let acc = accuracy(&b, &City::new(o.seed, w.size))?;
    let row = Row {
        points: v["ingest"]["points_read"].as_f64().unwrap_or(0.0),
        tiles: v["mesh"]["meshed"].as_u64().unwrap_or(0),
        wall,
        rss: v["peak_rss_bytes"].as_f64().unwrap_or(0.0),
        input: bytes(&dir.join("data")),
        inter,
        output,
        acc,
        v,
    };
    std::fs::write(dir.join("report.json"), serde_json::to_vec_pretty(&row.v)?)?;
    if !keep {
        let _ = std::fs::remove_dir_all(&b);
    }
    Ok(row)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let keep = args.iter().any(|a| a == "--keep");
    let reference = args
        .iter()
        .position(|a| a == "--reference")
        .map(|i| {
            args.get(i + 1)
                .map(PathBuf::from)
                .ok_or_else(|| anyhow::anyhow!("--reference needs a citytile binary"))
        })
        .transpose()?;
    let mut sizes: Vec<u64> = args
        .iter()
        .enumerate()
        .filter(|(i, a)| !a.starts_with("--") && (*i == 0 || args[i - 1] != "--reference"))
        .map(|(_, a)| a.parse())
        .collect::<Result<_, _>>()?;
    if sizes.is_empty() {
        sizes = vec![10, 50, 200];
    }
    let bin = citytile_tools::citytile_bin();
    let mut rows = Vec::new();
    let mut refs = Vec::new();
    for m in sizes {
        if let Some(other) = &reference {
            eprintln!("reference: {}", other.display());
            let r = run(m, keep, other)?;
            print_row(&r);
            refs.push(r);
        }
        let r = run(m, keep, &bin)?;
        print_row(&r);
        rows.push(r);
    }
    for (r, o) in rows.iter().zip(&refs) {
        let s = |r: &Row, k: &str, f: &str| r.v[k][f].as_f64().unwrap_or(0.0);
        println!(
            "\n{:.1}M against the reference, same run: wall {:.2}×, throughput {:.2}×, \
             peak RSS {:.2}×; stages' wall: solve {:.2}×, stitch {:.2}×, quality {:.2}×, \
             LOD {:.2}×, GLB {:.2}×",
            r.points / 1e6,
            r.wall / o.wall,
            o.wall / r.wall,
            r.rss / o.rss,
            s(r, "mesh", "solve_seconds") / s(o, "mesh", "solve_seconds").max(1e-9),
            s(r, "mesh", "stitch_seconds") / s(o, "mesh", "stitch_seconds").max(1e-9),
            s(r, "quality", "seconds") / s(o, "quality", "seconds").max(1e-9),
            s(r, "lod", "seconds") / s(o, "lod", "seconds").max(1e-9),
            s(r, "tiles", "seconds") / s(o, "tiles", "seconds").max(1e-9),
        );
    }
    println!();
    print_header();
    for r in &rows {
        print_row_line(r);
    }
    println!("\nsolve pass by step (CPU-s summed over tiles), then each stage's points/s:");
    for r in &rows {
        let s = &r.v["mesh"]["steps"];
        let f = |k: &str| s[k].as_f64().unwrap_or(0.0);
        let st = |k: &str, f: &str| r.v[k][f].as_f64().unwrap_or(0.0);
        let pps = |sec: f64| r.points / sec.max(1e-9) / 1e6;
        println!(
            "{:>6.1}M  read {:.1}  normals {:.1}  octree {:.1}  solve {:.1}  extract {:.1}  trim {:.1}  write {:.1}   |  Mpts/s: ingest {:.2}  solve {:.3}  stitch {:.2}  quality {:.2}  LOD {:.2}  GLB {:.2}",
            r.points / 1e6,
            f("read"),
            f("normals"),
            f("octree"),
            f("solve"),
            f("extract"),
            f("trim"),
            f("write"),
            pps(st("ingest", "seconds")),
            pps(st("mesh", "solve_seconds")),
            pps(st("mesh", "stitch_seconds")),
            pps(st("quality", "seconds")),
            pps(st("lod", "seconds")),
            pps(st("tiles", "seconds")),
        );
    }
    if let (Some(a), Some(z)) = (rows.first(), rows.last()) {
        if rows.len() > 1 {
            let tp = |r: &Row| r.points / r.wall;
            println!(
                "\n{:.0}M vs {:.0}M: peak RSS {:.2}× (target ≤ 1.25×; {:.2} GiB, target < 4), \
                 throughput {:.2}× (target ≥ 0.8×), intermediates {:.2}× input (target < 2×)",
                z.points / 1e6,
                a.points / 1e6,
                z.rss / a.rss,
                z.rss / (1u64 << 30) as f64,
                tp(z) / tp(a),
                z.inter as f64 / z.input as f64,
            );
        }
    }
    Ok(())
}

fn print_header() {
    println!(
        "{:>8} {:>6} {:>8} {:>8} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>9} {:>8} {:>8} {:>6} {:>8} {:>21} {:>21}",
        "points", "tiles", "wall s", "kpts/s", "ingest", "solve", "stitch", "quality", "LOD", "GLB", "peak RSS",
        "input", "interm.", "×in", "output", "mesh→truth med/p95", "truth→mesh med/p95"
    );
}

fn print_row(r: &Row) {
    print_header();
    print_row_line(r);
}

fn print_row_line(r: &Row) {
    let s = |k: &str, f: &str| r.v[k][f].as_f64().unwrap_or(0.0);
    let gb = |b: u64| format!("{:.2}G", b as f64 / 1e9);
    println!(
        "{:>7.1}M {:>6} {:>8.0} {:>8.0} {:>7.0} {:>7.0} {:>7.0} {:>7.0} {:>7.0} {:>7.0} {:>8.2}G {:>8} {:>8} {:>6.2} {:>8} {:>10.3}/{:<10.3} {:>10.3}/{:<10.3}",
        r.points / 1e6,
        r.tiles,
        r.wall,
        r.points / r.wall / 1e3,
        s("ingest", "seconds"),
        s("mesh", "solve_seconds"),
        s("mesh", "stitch_seconds"),
        s("quality", "seconds"),
        s("lod", "seconds"),
        s("tiles", "seconds"),
        r.rss / (1u64 << 30) as f64,
        gb(r.input),
        gb(r.inter),
        r.inter as f64 / r.input as f64,
        gb(r.output),
        r.acc.m2t_median,
        r.acc.m2t_p95,
        r.acc.t2m_median,
        r.acc.t2m_p95,
    );
}
