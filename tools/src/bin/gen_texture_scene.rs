//! Writes the synthetic textured scene (`tools/src/texture_scene.rs`) as a region to build:
//! the sampled surface as `points.ply`, eight photographs on an orbit as PNG/JPEG, their
//! COLMAP text model, a held-out photograph with its camera, and `region.toml`.
//!
//!   cargo run --release -p citytile-tools --bin gen_texture_scene -- OUT_DIR
//!   citytile build OUT_DIR/region.toml

use citytile_tools::texture_scene::{
    held_out, held_out_eye, orbit_eyes, photograph, truth, view, write_region,
};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let out: PathBuf = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .ok_or_else(|| anyhow::anyhow!("usage: gen_texture_scene OUT_DIR"))?;
    let exact = truth();
    let eyes = orbit_eyes();
    let views: Vec<_> = eyes.iter().map(|&e| view(e)).collect();
    let images: Vec<_> = eyes.iter().map(|&e| photograph(&exact, e).0).collect();
    write_region(&out, &views, &images, &exact);
    let (img, _) = photograph(&exact, held_out_eye());
    img.save(out.join("held_out.png"))?;
    let v = held_out();
    std::fs::write(
        out.join("held_out.txt"),
        format!(
            "# the held-out camera (scene frame): {:?}\n# pose R {:?} t {:?}\n",
            v.camera, v.pose.r, v.pose.t
        ),
    )?;
    println!(
        "wrote {}: region.toml, points.ply, {} images and their COLMAP model in sparse/, held_out.png",
        out.display(),
        images.len()
    );
    Ok(())
}
