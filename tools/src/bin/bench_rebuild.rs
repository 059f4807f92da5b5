//! Nightly-rebuild benchmark (issue: incremental, crash-safe, scale-out). On the Montpellier
//! fixture scaled to ~20M points (`bench_build`'s data, many 50 m LAZ files), in one run:
//! 1. a full build from an empty build folder (the reference);
//! 2. the same build again with nothing changed: time as a share of the full build (target
//!    under 2%), and files rewritten (target none);
//! 3. one source file among many removed: time as a share of the full build, beside the share
//!    of tiles it makes the build solve again.
//!
//! Run: `cargo build --release && cargo run --release -p citytile-tools --bin bench_rebuild`
//! (`bench_rebuild 5` uses the ~2M-point data instead).

use std::path::{Path, PathBuf};
use std::time::SystemTime;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn mtimes(dir: &Path, out: &mut Vec<(PathBuf, SystemTime)>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            mtimes(&p, out);
        } else if let Ok(m) = e.metadata().and_then(|m| m.modified()) {
            out.push((p, m));
        }
    }
}

fn main() -> anyhow::Result<()> {
    let copies: usize = std::env::args().nth(1).map_or(Ok(50), |a| a.parse())?;
    let dir = root().join(format!("tools/data/build_{copies}x"));
    anyhow::ensure!(
        dir.join("COMPLETE").exists(),
        "{}: no data; run `bench_build {copies}` once first",
        dir.display()
    );
    let data = dir.join("data");
    let aside = dir.join("aside");
    std::fs::create_dir_all(&aside)?;
    for e in std::fs::read_dir(&aside)? {
        let e = e?;
        std::fs::rename(e.path(), data.join(e.file_name()))?;
    }
    let _ = std::fs::remove_dir_all(dir.join("build"));

    let (full, v) = citytile_tools::run_build(&dir)?;
    let tiles = v["mesh"]["meshed"].as_u64().unwrap_or(0) as f64;
    let points = v["ingest"]["points_read"].as_f64().unwrap_or(0.0);
    let mut before = Vec::new();
    mtimes(&dir.join("build"), &mut before);

    let (same, s) = citytile_tools::run_build(&dir)?;
    let mut after = Vec::new();
    mtimes(&dir.join("build"), &mut after);
    let rewritten = after
        .iter()
        .filter(|(p, t)| {
            !p.ends_with("report.json")
                && !p.ends_with("report.html")
                && !p.ends_with("source-digests.json")
                && before.iter().find(|(q, _)| q == p).map(|x| x.1) != Some(*t)
        })
        .count();

    // Remove one source from the middle of the list.
    let mut files: Vec<PathBuf> = std::fs::read_dir(&data)?
        .flatten()
        .map(|e| e.path())
        .collect();
    files.sort();
    let victim = files[files.len() / 2].clone();
    std::fs::rename(&victim, aside.join(victim.file_name().unwrap()))?;
    let (changed, c) = citytile_tools::run_build(&dir)?;
    std::fs::rename(aside.join(victim.file_name().unwrap()), &victim)?;
    let resolved = c["mesh"]["meshed"].as_u64().unwrap_or(0) as f64;

    println!(
        "{points:.0} points, {tiles:.0} tiles, {} source files; full build {full:.1} s (ingest {:.1}, mesh {:.1}, LOD {:.1}, GLB {:.1})",
        files.len(),
        v["ingest"]["seconds"].as_f64().unwrap_or(0.0),
        v["mesh"]["seconds"].as_f64().unwrap_or(0.0),
        v["lod"]["seconds"].as_f64().unwrap_or(0.0),
        v["tiles"]["seconds"].as_f64().unwrap_or(0.0),
    );
    println!(
        "{:<34} {:>9} {:>14} {:>16} {:>12}",
        "run", "wall s", "share of full", "tiles re-solved", "files rewritten"
    );
    println!(
        "{:<34} {:>9.2} {:>13.2}% {:>16} {:>12}",
        "no change",
        same,
        100.0 * same / full,
        s["mesh"]["meshed"],
        rewritten
    );
    println!(
        "{:<34} {:>9.2} {:>13.2}% {:>9} ({:.1}%) {:>12}",
        format!("one of {} sources removed", files.len()),
        changed,
        100.0 * changed / full,
        resolved,
        100.0 * resolved / tiles.max(1.0),
        "-"
    );
    let stage = |v: &serde_json::Value, s: &str, k: &str| v[s][k].as_f64().unwrap_or(0.0);
    println!(
        "changed run by stage (s): ingest {:.1}, solve {:.1} ({} tiles), stitch {:.1} ({} tiles), LOD {:.1} ({} nodes rebuilt, {} reused), GLB {:.1}",
        stage(&c, "ingest", "seconds"),
        stage(&c, "mesh", "solve_seconds"),
        c["mesh"]["meshed"],
        stage(&c, "mesh", "stitch_seconds"),
        c["mesh"]["stitched"],
        stage(&c, "lod", "seconds"),
        c["lod"]["built"],
        c["lod"]["reused"],
        stage(&c, "tiles", "seconds"),
    );
    Ok(())
}
