//! Peak memory of texturing from orthophotos of growing size (issue 26: it must not grow with
//! the orthophoto). Two tiled GeoTIFFs (256 px tiles, 0.2 m, uncompressed) are made by
//! repeating the real BD ORTHO tile of the example (`fixtures/montpellier/ortho/`), aligned so
//! the photographed LiDAR tile sits under its own photo: 2,000 × 2,000 px (12 MB) and
//! 20,000 × 20,000 px (1.2 GB). The same one-tile region (the LAZ of that tile) is built with
//! each, in one run, and the builds' peak RSS and texturing time are compared; the GLBs of the
//! two builds must be identical (the windows read the same pixels).
//!
//! Then the reads a LOD parent makes: a 16,000 × 16,000 px window (3.2 km) reduced 16 and 64
//! times, from the 20k image without overviews and from a copy with internal overviews (2× to
//! 64×, nearest pixel as `gdaladdo` makes them by default): seconds for each.
//!
//! Run: `cargo build --release && cargo run --release -p citytile-tools --bin bench_ortho`.

use anyhow::Result;
use citytile::texture::orthophoto::Orthophoto;
use citytile_tools::geotiff::{write, write_with_overviews, Georef, Layout};
use std::path::{Path, PathBuf};

const TILE: &str = "test_data_77055_627760_LA93_IGN69.laz";
/// The real orthophoto's top-left corner and pixel.
const ORIGIN: [f64; 2] = [770_549.8, 6_277_600.2];
const PIXEL: f64 = 0.2;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn main() -> Result<()> {
    let fixture = root().join("fixtures/montpellier");
    let photo = image::open(fixture.join("ortho/ortho_rgb_77055_627760.tif"))?.to_rgb8();
    let n = photo.width();
    let base = root().join("tools/data/bench_ortho");
    let mut rows = Vec::new();
    for side in [2_000u32, 20_000] {
        let dir = base.join(format!("ortho_{side}"));
        std::fs::create_dir_all(dir.join("data"))?;
        std::fs::copy(fixture.join("data").join(TILE), dir.join("data").join(TILE))?;
        // Whole repeats of the photo before the tile, so it lands on its own pixels.
        let k = (side / 2) / n;
        let tif = dir.join("ortho.tif");
        let t = std::time::Instant::now();
        if !tif.is_file() {
            let geo = Georef {
                origin: [
                    ORIGIN[0] - f64::from(k * n) * PIXEL,
                    ORIGIN[1] + f64::from(k * n) * PIXEL,
                ],
                pixel: PIXEL,
                epsg: Some(2154),
            };
            let tmp = dir.join("ortho.tif.tmp");
            write(&tmp, side, side, Layout::Tiles(256), geo, |x, y| {
                photo.get_pixel(x % n, y % n).0
            })?;
            std::fs::rename(&tmp, &tif)?;
        }
        eprintln!(
            "{}: {:.0} MB ({:.1} s to write or find)",
            tif.display(),
            std::fs::metadata(&tif)?.len() as f64 / 1e6,
            t.elapsed().as_secs_f64()
        );
        std::fs::write(
            dir.join("region.toml"),
            "[region]\nname = \"bench-ortho\"\ncrs = \"EPSG:2154\"\n\n[[sources]]\n\
             path = \"data/*.laz\"\n\n[tiling]\ntile_size = 50.0\nskirt = 4.0\n\n\
             [texture]\northophotos = \"ortho.tif\"\n",
        )?;
        let _ = std::fs::remove_dir_all(dir.join("build"));
        let (wall, v) = citytile_tools::run_build(&dir)?;
        let rss = v["peak_rss_bytes"].as_f64().unwrap_or(0.0);
        let glb = v["tiles"]["seconds"].as_f64().unwrap_or(f64::NAN);
        let tex = &v["tiles"]["texture"];
        rows.push((
            side,
            wall,
            rss,
            glb,
            tex["faces_textured"].as_u64().unwrap_or(0),
        ));
    }
    println!("\northophoto side | wall s | 3D Tiles s | peak RSS | faces textured");
    for (side, wall, rss, glb, faces) in &rows {
        println!(
            "{side:>15} | {wall:>6.1} | {glb:>10.2} | {:>5.0} MB | {faces}",
            rss / 1e6
        );
    }
    let (a, z) = (&rows[0], &rows[1]);
    println!(
        "\n20k vs 2k: peak RSS {:.3}× (target ≤ 1.2×), 3D Tiles stage {:.2}×, orthophoto bytes 100×",
        z.2 / a.2,
        z.3 / a.3
    );
    // Same pixels under the tile: the same GLBs.
    let same =
        glbs(&base.join("ortho_2000/build/tiles"))? == glbs(&base.join("ortho_20000/build/tiles"))?;
    println!("GLBs identical: {same}");
    anyhow::ensure!(same, "the two builds' GLBs differ");
    overview_reads(&photo, &base)
}

/// Reduced window reads from the 20k image without and with overviews.
fn overview_reads(photo: &image::RgbImage, base: &Path) -> Result<()> {
    let n = photo.width();
    let side = 20_000u32;
    let plain = base.join("ortho_20000/ortho.tif");
    let with = base.join("ortho_20000_overviews.tif");
    if !with.is_file() {
        let tmp = with.with_extension("tmp");
        let geo = Georef {
            origin: ORIGIN,
            pixel: PIXEL,
            epsg: Some(2154),
        };
        let factors = [2, 4, 8, 16, 32, 64];
        write_with_overviews(
            &tmp,
            side,
            side,
            Layout::Tiles(256),
            geo,
            &factors,
            |k, x, y| {
                // The full-resolution pixel at the overview pixel's centre.
                let (fx, fy) = ((x * k + k / 2).min(side - 1), (y * k + k / 2).min(side - 1));
                photo.get_pixel(fx % n, fy % n).0
            },
        )?;
        std::fs::rename(&tmp, &with)?;
    }
    println!(
        "\nwindow 16000² px from (2000, 2000) | reduced | without overviews s | with s | ratio"
    );
    for step in [16u32, 64] {
        let mut secs = Vec::new();
        for path in [&plain, &with] {
            let o = Orthophoto::open(path, [0, 1, 2])?;
            let t = std::time::Instant::now();
            let img = o.read_window(2_000, 2_000, 16_000, 16_000, step)?;
            secs.push(t.elapsed().as_secs_f64());
            anyhow::ensure!(img.width() == 16_000u32.div_ceil(step));
        }
        println!(
            "{:>35} | {step:>6}× | {:>20.2} | {:>6.3} | {:.0}×",
            "",
            secs[0],
            secs[1],
            secs[0] / secs[1]
        );
    }
    Ok(())
}

/// The GLBs' bytes, by name order.
fn glbs(dir: &Path) -> Result<Vec<Vec<u8>>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    files.sort();
    files.iter().map(|f| Ok(std::fs::read(f)?)).collect()
}
