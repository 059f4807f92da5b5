//! A synthetic city of any size written as LAS or LAZ files, streaming: no more than one scan
//! strip of points is in memory, whatever the size (issue: city scale on one machine). Used by
//! `gen_city_las` and `bench_scale`.
//!
//! The city ([`crate::city`]: rolling ground, flat, gabled and L-shaped buildings on 30 m lots)
//! is a square of whole lots, its side chosen so that the density is the same at every size,
//! cut into 480 m blocks (cut at the far edges), one file per block, like a LiDAR delivery. Each block is scanned in
//! 1 m strips, alternating direction, so points come in flight-line order with increasing GPS
//! time. Roof and ground points at the given density, walls at 15% of it, 0.1 m noise, 0.2%
//! outliers; classes 2 (ground), 6 (building) and 1 (outliers). Points are in EPSG:2154 at
//! [`ORIGIN`] + city coordinates.
//!
//! Also writes `region.toml` (100 m tiles, 4 m skirts, EPSG:2154) and `city.json` with the seed,
//! size and origin: `City::new(seed, size)` rebuilds the exact surface
//! (`City::truth_window`) for accuracy checks. `COMPLETE` is written last.

use crate::city::{ground, City, Rng, LOT};
use anyhow::Result;
use rayon::prelude::*;
use std::path::PathBuf;

/// Side of one file's block (m), a whole number of lots.
pub const BLOCK: f64 = 480.0;
/// World position of city coordinate (0, 0) in EPSG:2154.
pub const ORIGIN: [f64; 2] = [700_000.0, 6_600_000.0];
const SIGMA: f64 = 0.1;
const OUTLIERS: f64 = 0.002;
const WALL_RATIO: f64 = 0.15;

/// What to write.
#[derive(Clone, Debug)]
pub struct Options {
    /// Output folder (`data/`, `region.toml`, `city.json`, `COMPLETE`).
    pub out: PathBuf,
    /// Points wanted (the count written is within a few percent).
    pub points: u64,
    /// Points/m² from above (10: aerial LiDAR).
    pub density: f64,
    /// LAZ instead of LAS.
    pub laz: bool,
    /// Layout and sampling seed.
    pub seed: u64,
}

/// The written city's description (`city.json`).
#[derive(Clone, Debug)]
pub struct Written {
    /// Points written.
    pub points: u64,
    /// Side of the city (m).
    pub size: f64,
    /// Files written.
    pub files: usize,
}

/// Writes the city, one block per file, blocks in parallel; does nothing if `COMPLETE` exists.
pub fn write_city(o: &Options) -> Result<Written> {
    if let Ok(meta) = std::fs::read(o.out.join("city.json")) {
        if o.out.join("COMPLETE").exists() {
            let m: serde_json::Value = serde_json::from_slice(&meta)?;
            return Ok(Written {
                points: m["points"].as_u64().unwrap_or(0),
                size: m["size_m"].as_f64().unwrap_or(0.0),
                files: m["blocks"].as_u64().unwrap_or(0) as usize,
            });
        }
    }
    let _ = std::fs::remove_dir_all(o.out.join("data"));
    std::fs::create_dir_all(o.out.join("data"))?;
    // The side from the point count at this density (walls add about 11%), in whole lots, so
    // the density (and with it the cell size a build picks) is the same at every size.
    let lots = ((o.points as f64 / (o.density * 1.11)).sqrt() / LOT)
        .round()
        .max(1.0);
    let size = lots * LOT;
    let side = (size / BLOCK).ceil() as usize;
    let city = City::new(o.seed, size);
    // The top-down density that makes roofs + ground + walls come to POINTS.
    let wall_area: f64 = city
        .buildings
        .iter()
        .map(|b| {
            let [x0, y0, x1, y1] = b.rect;
            2.0 * ((x1 - x0) + (y1 - y0)) * (b.eave - ground(x0, y0))
        })
        .sum();
    let density = o.points as f64 / (size * size + WALL_RATIO * wall_area);
    let blocks: Vec<(usize, usize)> = (0..side)
        .flat_map(|i| (0..side).map(move |j| (i, j)))
        .collect();
    let counts: Vec<u64> = blocks
        .par_iter()
        .map(|&(i, j)| write_block(o, &city, density, i, j))
        .collect::<Result<_>>()?;
    let total: u64 = counts.iter().sum();
    let region = "# Synthetic city written by gen_city_las.\n[region]\nname = \"synthetic\"\n\
                  crs = \"EPSG:2154\"\n\n[[sources]]\npath = \"data/*\"\ncrs = \"EPSG:2154\"\nrole = \"lidar\"\n\n\
                  [tiling]\ntile_size = 100.0\nskirt = 4.0\n";
    std::fs::write(o.out.join("region.toml"), region)?;
    let meta = serde_json::json!({
        "seed": o.seed, "size_m": size, "origin": ORIGIN, "blocks": blocks.len(),
        "points": total, "density_top": density, "sigma": SIGMA, "outliers": OUTLIERS,
        "wall_ratio": WALL_RATIO, "laz": o.laz,
    });
    std::fs::write(
        o.out.join("city.json"),
        serde_json::to_string_pretty(&meta)?,
    )?;
    std::fs::write(o.out.join("COMPLETE"), total.to_string())?;
    Ok(Written {
        points: total,
        size,
        files: blocks.len(),
    })
}

/// Writes block (i, j) strip by strip; returns its point count.
fn write_block(o: &Options, city: &City, density: f64, i: usize, j: usize) -> Result<u64> {
    let ext = if o.laz { "laz" } else { "las" };
    let path = o.out.join(format!("data/block_{i:03}_{j:03}.{ext}"));
    let tmp = path.with_extension(format!("{ext}.tmp"));
    let mut b = las::Builder::from((1, 2));
    b.point_format = las::point::Format::new(1)?;
    b.point_format.is_compressed = o.laz;
    let (bx, by) = (i as f64 * BLOCK, j as f64 * BLOCK);
    // Blocks on the city's far edges are cut at its side.
    let (bw, bh) = ((city.size - bx).min(BLOCK), (city.size - by).min(BLOCK));
    let t = |offset: f64| las::Transform {
        scale: 0.001,
        offset,
    };
    b.transforms = las::Vector {
        x: t(ORIGIN[0] + bx),
        y: t(ORIGIN[1] + by),
        z: t(0.0),
    };
    b.system_identifier = "citytile gen_city_las".into();
    let mut w = las::Writer::from_path(&tmp, b.into_header()?)?;
    let mut rng = Rng(o
        .seed
        .wrapping_mul(0x2545_F491_4F6C_DD1D)
        .wrapping_add(((i as u64) << 32) | j as u64));
    let mut n = 0u64;
    let mut time = (i * 1000 + j) as f64 * 1e4;
    let mut strip = Vec::new();
    let per_strip = density * bw;
    for s in 0..bh.round() as usize {
        let y0 = by + s as f64;
        strip.clear();
        // Roofs and ground: a Poisson-free count per strip, the fraction carried by the draw.
        let m = (per_strip + rng.uniform()).floor() as usize;
        for _ in 0..m {
            let (x, y) = (bx + rng.uniform() * bw, y0 + rng.uniform());
            let (p, _) = city.top(x, y);
            let class = if city.is_ground(x, y) { 2 } else { 6 };
            let mut q = p;
            q[2] += SIGMA * rng.normal();
            let outlier = rng.uniform() < OUTLIERS;
            if outlier {
                q[2] += 40.0 * (rng.uniform() - 0.5);
            }
            strip.push((q, if outlier { 1 } else { class }));
        }
        // Flight-line order: along x, alternating direction.
        strip.sort_by(|a, b| a.0[0].total_cmp(&b.0[0]));
        if s % 2 == 1 {
            strip.reverse();
        }
        // Walls of the buildings whose footprint starts in this strip.
        for (bi, bl) in city.buildings_starting_in(bx, y0, bx + bw, y0 + 1.0) {
            city.wall_samples(bi, bl, density * WALL_RATIO, SIGMA, &mut rng, |q, _, _| {
                strip.push((q, 6))
            });
        }
        for &(q, class) in &strip {
            time += 1e-5;
            w.write_point(las::Point {
                x: ORIGIN[0] + q[0],
                y: ORIGIN[1] + q[1],
                z: q[2],
                intensity: if class == 2 { 300 } else { 900 },
                return_number: 1,
                number_of_returns: 1,
                classification: las::point::Classification::new(class)?,
                gps_time: Some(time),
                ..Default::default()
            })?;
        }
        n += strip.len() as u64;
    }
    w.close()?;
    std::fs::rename(&tmp, &path)?;
    Ok(n)
}
