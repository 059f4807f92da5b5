//! Output benchmark (issue: seams, LOD and 3D Tiles). On the Montpellier fixture scaled to ~2M
//! and ~20M points (its own 50 m LAZ files, repeated), one `citytile build` each, in one run:
//! LOD and GLB/tileset writing time as a share of meshing time (target: under 15%), output size
//! per million input points, and triangles per node, for both `[lod] method`s: `extract` (the
//! proxies extracted from each tile's solution on a coarser grid, timed as LOD work although
//! the mesh stage does it) and `simplify` (the proxies simplified from the leaves), with the
//! proxies' triangles and measured errors side by side. Then, on the same build (meshes and LOD
//! reused), the GLBs again with `[output] quantize = true` (size).
//!
//! `leaf tri` is the stitched tile's faces, `published` the leaf the tileset serves (the tile
//! simplified to `[mesh] simplify_error`). `CITYTILE_BIN` runs another build of citytile for an
//! A/B comparison.
//!
//! Run: `cargo build --release && cargo run --release -p citytile-tools --bin bench_build`
//! (data go to tools/data/; `bench_build 5` runs only the 2M case, `bench_build 50 extract`
//! only the 20M case with one method).

use citytile_tools::Layout;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The scaled fixture's region file.
const REGION: &str = "[region]\nname = \"scaled\"\ncrs = \"EPSG:2154\"\n[[sources]]\npath = \"data/*\"\n[tiling]\ntile_size = 100\nskirt = 4\n";

fn dataset(copies: usize) -> anyhow::Result<PathBuf> {
    let dir = root().join(format!("tools/data/build_{copies}x"));
    if !dir.join("COMPLETE").exists() {
        let _ = std::fs::remove_dir_all(&dir);
        let n = citytile_tools::scale_fixture(
            &root().join("fixtures/montpellier/data"),
            &dir.join("data"),
            copies,
            Layout::LikeSource,
            10,
            true,
        )?;
        std::fs::write(dir.join("region.toml"), REGION)?;
        std::fs::write(dir.join("COMPLETE"), n.to_string())?;
    }
    Ok(dir)
}

fn main() -> anyhow::Result<()> {
    let sizes: Vec<usize> = match std::env::args().nth(1) {
        Some(a) => vec![a.parse()?],
        None => vec![5, 50],
    };
    let methods: Vec<String> = std::env::args()
        .nth(2)
        .unwrap_or_else(|| "extract,simplify".into())
        .split(',')
        .map(str::to_string)
        .collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    println!(
        "{:>10} {:>6} {:>9} {:>9} {:>8} {:>8} {:>8} {:>11} {:>9} {:>9} {:>13} {:>12} {:>18} {:>9} {:>15}",
        "points",
        "tiles",
        "method",
        "mesh s",
        "LOD s",
        "GLB s",
        "share",
        "GLB MB/Mpt",
        "leaf tri",
        "published",
        "node tri",
        "proxy tri",
        "proxy err mean/max",
        "root m",
        "skirt mean/max"
    );
    let mut extra = Vec::new();
    for copies in sizes {
        let dir = dataset(copies)?;
        let _ = std::fs::remove_dir_all(dir.join("build"));
        // `extract` first: its solves make the proxies too, and switching to `simplify`
        // afterwards keeps every solve (only the stitch and LOD run again).
        let mut mesh_alone = 0.0;
        let mut points = 0.0;
        for method in methods.iter().map(String::as_str) {
            let region =
                format!("{REGION}[lod]\nmethod = \"{method}\"\n[output]\nquantize = false\n");
            let v = build(&dir, &region)?;
            // The first build ingests and solves; the next ones reuse its solves.
            if points == 0.0 {
                points = v["ingest"]["points_read"].as_f64().unwrap_or(0.0);
            }
            // The extracted proxies are LOD work done in the mesh stage: the solve pass runs
            // two tiles at a time (the default `parallel_tiles`: two per-tile seconds make
            // one of wall time), the stitch pass spreads tiles over the threads.
            let p = &v["mesh"]["proxy_seconds"];
            let proxy = p[0].as_f64().unwrap_or(0.0) / 2.0 + p[1].as_f64().unwrap_or(0.0) / threads;
            if mesh_alone == 0.0 {
                mesh_alone = v["mesh"]["seconds"].as_f64().unwrap_or(0.0) - proxy;
            }
            let lod = v["lod"]["seconds"].as_f64().unwrap_or(0.0) + proxy;
            let glb = v["tiles"]["seconds"].as_f64().unwrap_or(0.0);
            let tiles = v["mesh"]["meshed"].as_u64().unwrap_or(0)
                + v["mesh"]["reused"].as_u64().unwrap_or(0);
            let faces = v["mesh"]["faces"].as_f64().unwrap_or(0.0);
            let index: serde_json::Value =
                serde_json::from_slice(&std::fs::read(dir.join("build/lod/index.json"))?)?;
            let proxies = index["proxies"].as_array().cloned().unwrap_or_default();
            let n = proxies.len().max(1) as f64;
            let err: Vec<f64> = proxies
                .iter()
                .map(|p| p["error"].as_f64().unwrap_or(0.0))
                .collect();
            let ptri: f64 = proxies
                .iter()
                .map(|p| p["faces"].as_f64().unwrap_or(0.0))
                .sum::<f64>()
                / n;
            let skirt: Vec<f64> = proxies
                .iter()
                .map(|p| p["skirt"].as_f64().unwrap_or(0.0))
                .collect();
            println!(
                "{:>10} {:>6} {:>9} {:>9.1} {:>8.1} {:>8.1} {:>7.1}% {:>11.1} {:>9.0} {:>9.0} {:>6}–{:<6} {:>12.0} {:>8.3} / {:<7.3} {:>9.3} {:>7.2} / {:<5.2}",
                points,
                tiles,
                method,
                mesh_alone,
                lod,
                glb,
                100.0 * (lod + glb) / mesh_alone,
                v["tiles"]["glb_bytes"].as_f64().unwrap_or(0.0) / 1e6 / (points / 1e6),
                faces / tiles.max(1) as f64,
                // The published (simplified) leaves; builds before them published the tiles.
                v["lod"]["leaf_faces"][1].as_f64().unwrap_or(faces) / tiles.max(1) as f64,
                v["lod"]["triangles"][0],
                v["lod"]["triangles"][1],
                ptri,
                err.iter().sum::<f64>() / n,
                err.iter().copied().fold(0.0, f64::max),
                v["lod"]["root_error"].as_f64().unwrap_or(0.0),
                skirt.iter().sum::<f64>() / n,
                skirt.iter().copied().fold(0.0, f64::max),
            );
            if Some(method) == methods.last().map(String::as_str) {
                let q = build(&dir, &region.replace("quantize = false", "quantize = true"))?;
                extra.push((points, v, q));
            }
        }
        std::fs::write(dir.join("region.toml"), REGION)?;
    }
    println!(
        "\n{:>10} {:>14} {:>16} {:>16}",
        "points", "GLB MB/Mpt", "quantized MB/Mpt", "quantized GLB s"
    );
    for (points, v, q) in extra {
        let mb = |x: &serde_json::Value| {
            x["tiles"]["glb_bytes"].as_f64().unwrap_or(0.0) / 1e6 / (points / 1e6)
        };
        println!(
            "{:>10} {:>14.1} {:>16.1} {:>16.1}",
            points,
            mb(&v),
            mb(&q),
            q["tiles"]["seconds"].as_f64().unwrap_or(0.0)
        );
    }
    Ok(())
}

/// One `citytile build` with `region` as region.toml; its JSON summary.
fn build(dir: &Path, region: &str) -> anyhow::Result<serde_json::Value> {
    std::fs::write(dir.join("region.toml"), region)?;
    Ok(citytile_tools::run_build(dir)?.1)
}
