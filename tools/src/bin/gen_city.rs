//! Writes a synthetic city for benchmarks and cross-checks: `cloud.ply` (noisy points with
//! citytile's PCA normals, the oriented set every mesher gets), `exact.ply` (the same samples
//! on the exact surface) and `truth.ply` (the exact surface as triangles).
//!
//! `gen_city OUT_DIR SIZE_M DENSITY_PTS_PER_M2 [SEED]`: aerial-like sampling, 0.1 m noise,
//! 0.2% outliers, walls at 15% of the density (the reference city is 500 m at 4 pts/m²).
//! Prints the normals' errors against the exact ones (per height band of the walls, and the
//! areas' errors, with `GEN_CITY_DIAG=1`).

use anyhow::{bail, Context, Result};
use citytile_tools::city::City;
use std::io::Write;
use std::path::Path;

fn write_ply(
    path: &Path,
    pts: &[[f64; 3]],
    normals: Option<&[[f32; 3]]>,
    faces: &[[u32; 3]],
) -> Result<()> {
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| path.display().to_string())?,
    );
    write!(w, "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n", pts.len())?;
    if normals.is_some() {
        write!(
            w,
            "property float nx\nproperty float ny\nproperty float nz\n"
        )?;
    }
    if !faces.is_empty() {
        write!(
            w,
            "element face {}\nproperty list uchar int vertex_indices\n",
            faces.len()
        )?;
    }
    writeln!(w, "end_header")?;
    for (i, p) in pts.iter().enumerate() {
        for c in p {
            w.write_all(&(*c as f32).to_le_bytes())?;
        }
        if let Some(n) = normals {
            for c in n[i] {
                w.write_all(&c.to_le_bytes())?;
            }
        }
    }
    for f in faces {
        w.write_all(&[3u8])?;
        for i in f {
            w.write_all(&(*i as i32).to_le_bytes())?;
        }
    }
    w.flush()?;
    Ok(())
}

/// Prints how far the estimated normals are from the exact ones, walls and the rest apart:
/// mean angle and the share off by more than 10° or flipped (more than 90°).
type Sample = ([f64; 3], [f64; 3], [f32; 3]);

/// Angle (degrees, 0–180) between an exact and an estimated normal.
fn angle(exact: [f32; 3], est: [f32; 3]) -> f64 {
    let c = (0..3)
        .map(|a| exact[a] * est[a])
        .sum::<f32>()
        .clamp(-1.0, 1.0);
    f64::from(c.acos().to_degrees())
}

/// Height bands of a wall sample above the ground (quarter metres up to 2 m, then metres up
/// to 5 m and above), where crease errors show.
const BANDS: [&str; 12] = [
    "0.00-0.25",
    "0.25-0.50",
    "0.50-0.75",
    "0.75-1.00",
    "1.00-1.25",
    "1.25-1.50",
    "1.50-1.75",
    "1.75-2.00",
    "2-3",
    "3-4",
    "4-5",
    "5+",
];

fn band(s: &Sample) -> usize {
    let h = s.1[2] - citytile_tools::city::ground(s.1[0], s.1[1]);
    if h < 2.0 {
        (h.max(0.0) * 4.0) as usize
    } else {
        8 + ((h - 2.0) as usize).min(3)
    }
}

/// Prints how far the estimated normals are from the exact ones, walls and the rest apart:
/// mean angle between the axes, the share off by more than 10°, and the share flipped (more
/// than 90°). With `GEN_CITY_DIAG` set, also per height band of the walls, and the estimated
/// areas against the exact ones (log ratio; 0 is exact).
fn report_normals(samples: &[Sample], est: &[[f32; 3]], area: &[f32], density: f64) {
    let is_wall = |s: &Sample| s.2[2].abs() < 0.3;
    let mut acc = [[0f64; 4]; 2];
    let mut bands = [[0f64; 5]; 13];
    for ((s, n), a) in samples.iter().zip(est).zip(area) {
        let t = angle(s.2, *n);
        let axis = t.min(180.0 - t);
        let c = &mut acc[usize::from(is_wall(s))];
        c[0] += 1.0;
        c[1] += axis;
        c[2] += f64::from(u8::from(axis > 10.0));
        c[3] += f64::from(u8::from(t > 90.0));
        let (exact_area, b) = if is_wall(s) {
            (1.0 / (0.15 * density), band(s))
        } else {
            (1.0 / (density * f64::from(s.2[2].abs())), 12)
        };
        let r = (f64::from(*a) / exact_area).ln();
        let c = &mut bands[b];
        c[0] += 1.0;
        c[1] += axis;
        c[2] += f64::from(u8::from(t > 90.0));
        c[3] += r;
        c[4] += r.abs();
    }
    if std::env::var_os("GEN_CITY_DIAG").is_some() {
        for (k, v) in bands.iter().enumerate() {
            let n = v[0].max(1.0);
            let name = BANDS
                .get(k)
                .map_or("rest".to_string(), |b| format!("walls {b} m"));
            eprintln!(
                "{name}: {} samples, normals {:.2}° ({:.2}% flipped), area log ratio {:.3} (mean |.| {:.3})",
                v[0],
                v[1] / n,
                100.0 * v[2] / n,
                v[3] / n,
                v[4] / n
            );
        }
    }
    for (name, a) in ["rest", "walls"].iter().zip(acc) {
        let n = a[0].max(1.0);
        eprintln!(
            "normals, {name}: {} samples, mean axis error {:.2}°, {:.1}% off by > 10°, {:.2}% flipped",
            a[0],
            a[1] / n,
            100.0 * a[2] / n,
            100.0 * a[3] / n
        );
    }
}

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 4 {
        bail!("usage: gen_city OUT_DIR SIZE_M DENSITY [SEED]");
    }
    let out = Path::new(&a[1]);
    let size: f64 = a[2].parse()?;
    let density: f64 = a[3].parse()?;
    let seed: u64 = a.get(4).map(|s| s.parse()).transpose()?.unwrap_or(7);
    std::fs::create_dir_all(out)?;
    let city = City::new(seed, size);
    let samples = city.sample(density, 0.1, 0.002, 0.15, seed + 4);
    let noisy: Vec<[f64; 3]> = samples.iter().map(|s| s.0).collect();
    let exact: Vec<[f64; 3]> = samples.iter().map(|s| s.1).collect();
    let local: Vec<[f32; 3]> = noisy.iter().map(|p| p.map(|c| c as f32)).collect();
    let nb = citytile::normals::estimate(
        &local,
        citytile::normals::DEFAULT_NEIGHBOURS,
        [0.0, 0.0, 1.0],
        None,
    );
    report_normals(&samples, &nb.normals, &nb.area, density);
    write_ply(&out.join("cloud.ply"), &noisy, Some(&nb.normals), &[])?;
    write_ply(&out.join("exact.ply"), &exact, None, &[])?;
    let (tv, tf) = city.truth(0.5);
    write_ply(&out.join("truth.ply"), &tv, None, &tf)?;
    println!(
        "{} points, {} buildings, truth {} faces → {}",
        noisy.len(),
        city.buildings.len(),
        tf.len(),
        out.display()
    );
    Ok(())
}
