//! Texturing benchmark (issue: texturing). A 1.3M-face tile (a 320 m synthetic city: ground and
//! boxes, 0.4 m quads) with 2, 4, 8 and 16 views of 4000 × 3000 on a circular orbit: time and
//! peak RSS of texturing it (candidate views with depth buffers, view selection, colour
//! levelling, atlas), each view count in its own process so peak RSS is its own.
//!
//! Then the same as `build` textures a node: the images as JPEG files (quality 90, written once
//! to a temporary folder), read per view, cropped to what the tile projects into, region
//! levels on images downsized to 1024 px, the atlas encoded as JPEG; peak RSS from before the
//! first image is read.
//!
//! Run: `cargo run --release -p citytile-tools --bin bench_texture` (the JPEGs go to the
//! system's temporary folder and are removed).

use citytile::mesh::Mesh;
use citytile::texture::atlas::{bake_levelled, AtlasOptions};
use citytile::texture::camera::View;
use citytile::texture::camera::{Camera, Model};
use citytile::texture::levelling::{estimate_levels, LevelOptions};
use citytile::texture::render::{hit_position, render};
use citytile::texture::views::{best_view, candidates, look_at, SelectOptions};
use std::time::Instant;

fn quads(m: &mut Mesh, o: [f64; 3], u: [f64; 3], v: [f64; 3], nu: usize, nv: usize) {
    citytile_tools::city::quads(&mut m.vertices, &mut m.faces, o, u, v, nu, nv);
}

/// Ground of 320 m in 0.4 m quads and a 6 × 6 grid of boxes (roofs and walls in 1 m quads).
fn city() -> Mesh {
    let mut m = Mesh::default();
    quads(
        &mut m,
        [-160.0, -160.0, 0.0],
        [320.0, 0.0, 0.0],
        [0.0, 320.0, 0.0],
        800,
        800,
    );
    for i in 0..6 {
        for j in 0..6 {
            let (x, y) = (-140.0 + 48.0 * i as f64, -140.0 + 48.0 * j as f64);
            let (w, d, h) = (20.0, 16.0, 8.0 + 5.0 * ((i * 7 + j * 3) % 6) as f64);
            citytile_tools::city::box_surface(
                &mut m.vertices,
                &mut m.faces,
                [x, y],
                [w, d, h],
                [20, 16, h as usize],
            );
        }
    }
    m
}

fn colour(p: [f64; 3]) -> [u8; 3] {
    let c = p.map(|v| (v / 1.5).floor() as i64);
    let h = ((c[0] * 73_856_093) ^ (c[1] * 19_349_663) ^ (c[2] * 83_492_791))
        .wrapping_mul(0x5851_f42d_4c95_7f2d);
    [(h >> 40) as u8, (h >> 24) as u8, (h >> 8) as u8]
}

fn views(n: usize) -> Vec<View> {
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            View {
                camera: Camera {
                    model: Model::SimpleRadial {
                        f: 3600.0,
                        cx: 2000.0,
                        cy: 1500.0,
                        k: -0.02,
                    },
                    width: 4000,
                    height: 3000,
                },
                pose: look_at(
                    [330.0 * a.cos(), 330.0 * a.sin(), 300.0],
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0],
                ),
            }
        })
        .collect()
}

/// One measurement (child process): prints a JSON line.
fn run(n: usize) {
    let mesh = city();
    let vs = views(n);
    let t = Instant::now();
    let images: Vec<image::RgbImage> = vs
        .iter()
        .map(|v| render(&mesh, v, |h| colour(hit_position(&mesh, h))).0)
        .collect();
    let render_s = t.elapsed().as_secs_f64();
    // Rendering the test images is not texturing: reset the high-water mark (Linux
    // `clear_refs` 5) so peak RSS counts the images held and what texturing adds.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let rss_images = citytile::memory::peak_rss_bytes().unwrap_or(0);
    let t = Instant::now();
    let cands = candidates(&mesh, &vs, &SelectOptions::default());
    let t_cand = t.elapsed().as_secs_f64();
    let choice: Vec<Option<u32>> = cands.iter().map(|c| best_view(c)).collect();
    let t = Instant::now();
    let levels = estimate_levels(&mesh, &vs, &images, &cands, &LevelOptions::default());
    let t_level = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let tex = bake_levelled(
        &mesh,
        &vs,
        &images,
        &choice,
        &levels,
        &AtlasOptions::default(),
    );
    let t_bake = t.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({
            "views": n,
            "faces": mesh.faces.len(),
            "render_s": render_s,
            "candidates_s": t_cand,
            "levelling_s": t_level,
            "atlas_s": t_bake,
            "texturing_s": t_cand + t_level + t_bake,
            "atlas": [tex.atlas.width(), tex.atlas.height()],
            "atlas_scale": tex.scale,
            "rss_images": rss_images,
            "peak_rss": citytile::memory::peak_rss_bytes().unwrap_or(0),
        })
    );
}

/// One measurement of the build's path (child process): `n` of the 16 JPEGs in `dir`.
/// With `quarter`, the tile is the city's south-west quarter (the same images): what a tile of a
/// city larger than the images' footprint is like.
fn run_files(n: usize, dir: &std::path::Path, quarter: bool) -> anyhow::Result<()> {
    use citytile::texture::nodes::{NodeTexturer, Settings};
    use citytile::texture::pipeline::AtlasFormat;
    let mut mesh = city();
    if quarter {
        let v = mesh.vertices.clone();
        mesh.retain_faces(|_, f| {
            f.iter()
                .all(|&i| v[i as usize][0] < 0.0 && v[i as usize][1] < 0.0)
        });
    }
    let all = views(16);
    let step = 16 / n;
    let posed: Vec<(std::path::PathBuf, View)> = (0..16)
        .step_by(step)
        .map(|i| (dir.join(format!("view{i:02}.jpg")), all[i].clone()))
        .collect();
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let rss_start = citytile::memory::peak_rss_bytes().unwrap_or(0);
    let t = Instant::now();
    let mut tx = NodeTexturer::new(
        posed
            .into_iter()
            .map(|(p, v)| (citytile::texture::nodes::Source::Photo(p), v))
            .collect(),
        Settings {
            smooth: 0.0,
            level: true,
            max_atlas: 4096,
            format: AtlasFormat::Jpeg(90),
        },
        None,
    )?;
    let t_digest = t.elapsed().as_secs_f64();
    let t = Instant::now();
    tx.estimate_levels(&mesh, "")?;
    let t_level = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let out = tx
        .texture(&mesh, &Mesh::default(), 1.0, None)?
        .ok_or_else(|| anyhow::anyhow!("no view sees the tile"))?;
    let t_tex = t.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({
            "views": n,
            "faces": mesh.faces.len(),
            "digest_s": t_digest,
            "levels_s": t_level,
            "texture_s": t_tex,
            "total_s": t_digest + t_level + t_tex,
            "atlas": [out.textured.atlas.width(), out.textured.atlas.height()],
            "atlas_bytes": out.image.len(),
            "rss_start": rss_start,
            "peak_rss": citytile::memory::peak_rss_bytes().unwrap_or(0),
        })
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() == 4 && (args[1] == "files" || args[1] == "files-quarter") {
        let dir = std::path::Path::new(&args[3]);
        return run_files(args[2].parse()?, dir, args[1] == "files-quarter");
    }
    if let Some(n) = args.get(1) {
        run(n.parse()?);
        return Ok(());
    }
    println!("(peak RSS from the start of texturing, the decoded images already held; at start:");
    println!(" RSS then, mostly the images, 36 MB per 4000×3000 view)\n");
    println!(
        "{:>5} {:>9} {:>11} {:>11} {:>11} {:>11} {:>11} {:>12} {:>13}",
        "views",
        "faces",
        "texture s",
        "candid. s",
        "levels s",
        "atlas s",
        "atlas",
        "peak RSS MB",
        "at start MB"
    );
    let mut first: Option<(f64, f64)> = None;
    let mut in_memory_peak: Vec<(usize, f64)> = Vec::new();
    for n in [2usize, 4, 8, 16] {
        let out = std::process::Command::new(std::env::current_exe()?)
            .arg(n.to_string())
            .output()?;
        anyhow::ensure!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
        let mb = |k: &str| f(k) / 1e6;
        println!(
            "{:>5} {:>9} {:>11.2} {:>11.2} {:>11.2} {:>11.2} {:>11} {:>12.0} {:>13.0}",
            n,
            v["faces"],
            f("texturing_s"),
            f("candidates_s"),
            f("levelling_s"),
            f("atlas_s"),
            format!("{}×{}", v["atlas"][0], v["atlas"][1]),
            mb("peak_rss"),
            mb("rss_images")
        );
        if n == 8 {
            first = Some((f("texturing_s"), mb("peak_rss")));
        }
        in_memory_peak.push((n, mb("peak_rss")));
    }
    if let Some((t, r)) = first {
        println!("\n8 views of 4000×3000 on the 1.3M-face tile: {t:.1} s, peak RSS {r:.0} MB");
    }

    // The build's path: JPEG files read per view and cropped.
    let dir = std::env::temp_dir().join(format!("citytile-bench-texture-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mesh = city();
    for (i, v) in views(16).iter().enumerate() {
        let img = render(&mesh, v, |h| colour(hit_position(&mesh, h))).0;
        let f = std::fs::File::create(dir.join(format!("view{i:02}.jpg")))?;
        image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(f), 90)
            .encode_image(&img)?;
    }
    drop(mesh);
    println!("\nAs `build` textures a node: JPEG files (q 90) read one at a time and cropped,");
    println!("levels on 1024 px copies, JPEG atlas; peak RSS from before the first read\n");
    let mut rows = Vec::new();
    for mode in ["files", "files-quarter"] {
        for n in [2usize, 4, 8, 16] {
            let out = std::process::Command::new(std::env::current_exe()?)
                .arg(mode)
                .arg(n.to_string())
                .arg(&dir)
                .output()?;
            anyhow::ensure!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            rows.push((
                mode,
                n,
                serde_json::from_slice::<serde_json::Value>(&out.stdout)?,
            ));
        }
    }
    std::fs::remove_dir_all(&dir)?;
    println!(
        "{:>8} {:>5} {:>9} {:>9} {:>9} {:>9} {:>11} {:>12} {:>13} {:>9}",
        "tile",
        "views",
        "faces",
        "total s",
        "levels s",
        "atlas s",
        "atlas",
        "peak RSS MB",
        "at start MB",
        "vs above"
    );
    for (mode, n, v) in rows {
        let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
        let mem = in_memory_peak
            .iter()
            .find(|m| m.0 == n)
            .map_or(f64::NAN, |m| m.1);
        println!(
            "{:>8} {:>5} {:>9} {:>9.2} {:>9.2} {:>9.2} {:>11} {:>12.0} {:>13.0} {:>9.2}",
            if mode == "files" { "whole" } else { "quarter" },
            n,
            v["faces"],
            f("total_s"),
            f("levels_s"),
            f("texture_s"),
            format!("{}×{}", v["atlas"][0], v["atlas"][1]),
            f("peak_rss") / 1e6,
            f("rss_start") / 1e6,
            f("peak_rss") / 1e6 / mem
        );
    }
    Ok(())
}
