//! Writes a LAS/LAZ/PLY cloud as `OUT_DIR/cloud.ply` with citytile's PCA normals, and the same
//! points as `OUT_DIR/exact.ply`, so `bench_poisson.py` can run every mesher on real data (it
//! then reports cloud→mesh distances; there is no exact surface).
//!
//! `orient_cloud INPUT OUT_DIR`

use anyhow::{bail, Result};
use std::io::Write;
use std::path::Path;

fn write_ply(
    path: &Path,
    pts: &[[f64; 3]],
    origin: [f64; 3],
    normals: Option<&[[f32; 3]]>,
) -> Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(w, "ply\nformat binary_little_endian 1.0\ncomment origin {} {} {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n", origin[0], origin[1], origin[2], pts.len())?;
    if normals.is_some() {
        write!(
            w,
            "property float nx\nproperty float ny\nproperty float nz\n"
        )?;
    }
    writeln!(w, "end_header")?;
    for (i, p) in pts.iter().enumerate() {
        for a in 0..3 {
            w.write_all(&((p[a] - origin[a]) as f32).to_le_bytes())?;
        }
        if let Some(n) = normals {
            for c in n[i] {
                w.write_all(&c.to_le_bytes())?;
            }
        }
    }
    w.flush()?;
    Ok(())
}

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 3 {
        bail!("usage: orient_cloud INPUT OUT_DIR");
    }
    let cloud = citytile::cloud::read_cloud(Path::new(&a[1]))?;
    let out = Path::new(&a[2]);
    std::fs::create_dir_all(out)?;
    // Shift to the cloud's minimum corner: float PLY keeps sub-millimetre detail.
    let mut origin = [f64::INFINITY; 3];
    for p in &cloud.points {
        for k in 0..3 {
            origin[k] = origin[k].min(p[k]);
        }
    }
    let local: Vec<[f32; 3]> = cloud
        .points
        .iter()
        .map(|p| std::array::from_fn(|k| (p[k] - origin[k]) as f32))
        .collect();
    let nb = citytile::normals::estimate(
        &local,
        citytile::normals::DEFAULT_NEIGHBOURS,
        [0.0, 0.0, 1.0],
        None,
    );
    write_ply(
        &out.join("cloud.ply"),
        &cloud.points,
        origin,
        Some(&nb.normals),
    )?;
    write_ply(&out.join("exact.ply"), &cloud.points, origin, None)?;
    println!("{} points → {}", cloud.points.len(), out.display());
    Ok(())
}
