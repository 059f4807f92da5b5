//! Normals benchmark (issue: nightly throughput). On a synthetic city tile (aerial-like
//! sampling, 0.1 m noise, walls at 15% of the density), in one run: the normals pass's
//! neighbour queries through the column grid (`normals::columns`, what `normals::estimate`
//! uses) against kiddo's k-d tree (`normals::PointTree`, the reference), checking they find
//! the same neighbours; then the whole normals pass, with its normals' error against the exact
//! surface's.
//!
//! Run: `cargo run --release -p citytile-tools --bin bench_normals [SIZE_M] [DENSITY]`
//! (default 200 m at 10 points/m², about the scale benchmark's tiles).

use anyhow::Result;
use citytile::normals::{self, columns::ColumnGrid, morton_order, PointTree};
use citytile_tools::city::City;
use rayon::prelude::*;
use std::time::Instant;

/// CPU seconds of this process so far (user + system, from /proc/self/stat, 100 ticks/s).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name (which may hold spaces): utime and stime are 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |r| r.1);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// Wall and CPU seconds of `f`, best of `reps` runs (wall), and its result.
fn timed<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, f64, T) {
    let mut best = (f64::INFINITY, 0.0);
    let mut out = None;
    for _ in 0..reps {
        let (w, c) = (Instant::now(), cpu_seconds());
        let r = f();
        let wall = w.elapsed().as_secs_f64();
        if wall < best.0 {
            best = (wall, cpu_seconds() - c);
        }
        out = Some(r);
    }
    (best.0, best.1, out.expect("reps ≥ 1"))
}

/// The allocator `citytile` runs with, so the pass is measured as a build runs it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let size: f64 = args.first().map_or(Ok(200.0), |s| s.parse())?;
    let density: f64 = args.get(1).map_or(Ok(10.0), |s| s.parse())?;
    let city = City::new(7, size);
    let samples = city.sample(density, 0.1, 0.002, 0.15, 11);
    let pts: Vec<[f32; 3]> = samples
        .iter()
        .map(|(q, _, _)| q.map(|c| c as f32))
        .collect();
    let k = normals::DEFAULT_NEIGHBOURS + 1;
    let wide = 5 * normals::DEFAULT_NEIGHBOURS + 1;
    let order = morton_order(&pts);
    println!(
        "{} points ({size} m at {density}/m²), {} threads",
        pts.len(),
        rayon::current_num_threads()
    );
    println!(
        "{:<34} {:>8} {:>8} {:>10}",
        "step", "wall s", "CPU s", "vs k-d tree"
    );
    let mut rows = Vec::new();
    for (label, n) in [("neighbours (k = 17)", k), ("crease search (k = 81)", wide)] {
        let (tw, tc, tree_nb) = timed(3, || {
            let tree = PointTree::new(&pts);
            order
                .par_iter()
                .map(|&i| tree.nearest(&pts[i as usize], n))
                .collect::<Vec<_>>()
        });
        let (gw, gc, grid_nb) = timed(3, || {
            let grid = ColumnGrid::new(&pts);
            order
                .par_iter()
                .map(|&i| grid.nearest(&pts[i as usize], n))
                .collect::<Vec<_>>()
        });
        // Same neighbours: the same squared distances (ties may take other indices).
        let same = tree_nb
            .iter()
            .zip(&grid_nb)
            .all(|(a, b)| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.1 == y.1));
        println!("{:<34} {tw:>8.3} {tc:>8.3}", format!("k-d tree, {label}"));
        println!(
            "{:<34} {gw:>8.3} {gc:>8.3} {:>9.2}×{}",
            format!("columns, {label}"),
            tc / gc.max(1e-9),
            if same { "" } else { "  DIFFERENT NEIGHBOURS" }
        );
        rows.push(same);
    }
    let (ew, ec, nb) = timed(1, || normals::estimate(&pts, k - 1, [0.0, 0.0, 1.0], None));
    let mut err: Vec<f64> = nb
        .normals
        .iter()
        .zip(&samples)
        .filter(|(n, _)| **n != [0.0; 3])
        .map(|(n, (_, _, e))| {
            let d: f32 = (0..3).map(|a| n[a] * e[a]).sum();
            f64::from(d.clamp(-1.0, 1.0)).acos().to_degrees()
        })
        .collect();
    err.sort_by(f64::total_cmp);
    let q = |f: f64| err[((err.len() - 1) as f64 * f) as usize];
    println!(
        "{:<34} {ew:>8.3} {ec:>8.3}   {:.0} points/CPU-s; normal error median {:.2}°, p95 {:.2}°",
        "normals::estimate (whole pass)",
        pts.len() as f64 / ec.max(1e-9),
        q(0.5),
        q(0.95)
    );
    anyhow::ensure!(
        rows.iter().all(|&s| s),
        "the column grid found other neighbours"
    );
    Ok(())
}
