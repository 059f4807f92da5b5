//! What each fuzz target does with its input. Shared by the targets (`cargo +nightly fuzz run
//! <target>`) and by `tests/fuzz_regressions.rs`, which replays every saved input on stable.
//! A panic, a hang or an unbounded allocation is a bug; an `Err` is the right answer to bad
//! input, so results are dropped except where a round trip can be checked.

use citytile::mesh::Mesh;
use std::path::{Path, PathBuf};

/// This thread's scratch folder.
fn scratch_dir() -> PathBuf {
    let thread = format!("{:?}", std::thread::current().id())
        .replace(|c: char| !c.is_ascii_alphanumeric(), "");
    std::env::temp_dir().join(format!("citytile-fuzz-{}-{thread}", std::process::id()))
}

/// Removes this thread's scratch folder (the replay test runs each input on its own thread).
#[allow(dead_code)]
pub fn remove_scratch() {
    let _ = std::fs::remove_dir_all(scratch_dir());
}

/// Writes `data` to `name` in a scratch folder of this thread.
fn scratch(name: &str, data: &[u8]) -> PathBuf {
    let path = scratch_dir().join(name);
    std::fs::create_dir_all(path.parent().expect("folder")).expect("scratch folder");
    std::fs::write(&path, data).expect("scratch file");
    path
}

/// LAS/LAZ: the header as `plan` reads it, then every point as `ingest` reads them.
pub fn las(data: &[u8]) {
    let path = scratch("input.las", data);
    let _ = citytile::cloud::las::read_header(&path);
    let _ = citytile::cloud::read_cloud(&path);
}

/// PLY: the ingest reader (header and points) and the mesh reader.
pub fn ply(data: &[u8]) {
    let path = scratch("input.ply", data);
    let _ = citytile::cloud::ply::read_header(&path);
    let _ = citytile::cloud::read_cloud(&path);
    let _ = citytile::mesh::ply::read(data);
    let _ = citytile::mesh::ply::read_any(&path);
}

/// XYZ/CSV text with the default column spec.
pub fn xyz(data: &[u8]) {
    let path = scratch("input.xyz", data);
    let _ = citytile::cloud::read_cloud(&path);
}

/// A COLMAP text model: the input split at 0xFF bytes into cameras.txt, images.txt and
/// points3D.txt.
pub fn colmap(data: &[u8]) {
    let mut parts = data.splitn(3, |&b| b == 0xFF);
    let dir = scratch("colmap/.keep", b"");
    let dir = dir.parent().expect("folder");
    for name in ["cameras.txt", "images.txt", "points3D.txt"] {
        std::fs::write(dir.join(name), parts.next().unwrap_or_default()).expect("scratch");
    }
    let _ = citytile::texture::colmap::read_model(dir);
}

/// A camera file (`[texture] cameras`): the first byte picks JSON (even) or CSV (odd), the
/// rest is the file.
pub fn cameras(data: &[u8]) {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    let name = if kind.is_multiple_of(2) {
        "cameras.json"
    } else {
        "cameras.csv"
    };
    let _ = citytile::texture::orientations::read_orientations(&scratch(name, rest));
}

/// region.toml: the schema, then the `[mesh]` and `[lod]` settings.
pub fn region(data: &[u8]) {
    let text = String::from_utf8_lossy(data).into_owned();
    if let Ok(region) = citytile::config::load_str(Path::new("fuzz/region.toml"), text) {
        let _ = citytile::stages::mesh::MeshOptions::from_region(&region);
        let _ = citytile::stages::lod::LodOptions::from_region(&region);
    }
}

/// GLB reader on the raw input; then the writer's round trip: a mesh made from the input is
/// written, read back with the `gltf`
/// crate, and must give back the same f32 positions (relative to the node's translation) and
/// the same triangles; the quantized variant must parse with the same counts.
pub fn glb(data: &[u8]) {
    // The reader `eval` uses, on the raw input as a GLB.
    let _ = citytile::glb::read::read_glb(&scratch("input.glb", data));
    let Some((&head, rest)) = data.split_first() else {
        return;
    };
    let nv = usize::from(head % 64) + 3;
    let (coords, idx) = rest.split_at(rest.len().min(nv * 12));
    let vertices: Vec<[f64; 3]> = coords
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|a| {
                let v = f32::from_le_bytes(c[4 * a..4 * a + 4].try_into().expect("4 bytes"));
                if v.is_finite() {
                    f64::from(v).clamp(-1e4, 1e4)
                } else {
                    0.0
                }
            })
        })
        .collect();
    if vertices.len() < 3 {
        return;
    }
    let n = vertices.len() as u32;
    let faces: Vec<[u32; 3]> = idx
        .chunks_exact(3)
        .map(|f| [0, 1, 2].map(|k| u32::from(f[k]) % n))
        .collect();
    if faces.is_empty() {
        return;
    }
    let mesh = Mesh {
        vertices,
        faces,
        density: None,
    };
    let (lo, hi) = mesh.bounds();
    let centre: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
    let quantum = (head >= 128).then(|| 2f64.powi(i32::from(head % 8) - 6));
    let Some(bytes) = citytile::glb::write_glb(&mesh, centre, [lo[2], hi[2]], quantum) else {
        assert!(
            quantum.is_some(),
            "only a quantized write may refuse a mesh"
        );
        return;
    };
    // The `gltf` crate does not know KHR_mesh_quantization, so it validates only the f32 GLBs
    // (the Khronos validator checks the quantized ones in tests/tiles3d.rs).
    let doc = if quantum.is_some() {
        gltf::Gltf::from_slice_without_validation(&bytes)
    } else {
        gltf::Gltf::from_slice(&bytes)
    }
    .expect("citytile's GLB parses");
    let blob = doc.blob.clone().expect("GLB has a BIN chunk");
    let prim = doc
        .meshes()
        .next()
        .and_then(|m| m.primitives().next())
        .expect("one primitive");
    let pos = prim.get(&gltf::Semantic::Positions).expect("positions");
    assert_eq!(pos.count(), mesh.vertices.len());
    let indices = prim.indices().expect("indices");
    // A quantized GLB leaves out the faces with two corners on one quantized position.
    let kept = match quantum {
        Some(q) => {
            let c = centre.map(|c| (c / q).round() * q);
            let key = |v: u32| {
                let p = mesh.vertices[v as usize];
                [0, 1, 2].map(|a| ((p[a] - c[a]) / q).round() as i64)
            };
            mesh.faces
                .iter()
                .filter(|f| {
                    let k = f.map(key);
                    k[0] != k[1] && k[1] != k[2] && k[0] != k[2]
                })
                .count()
        }
        None => mesh.faces.len(),
    };
    assert_eq!(indices.count(), 3 * kept);
    if quantum.is_some() {
        return;
    }
    let reader = prim.reader(|_| Some(&blob));
    let t = doc
        .nodes()
        .next()
        .map(|n| n.transform().decomposed().0)
        .expect("node");
    let got: Vec<[f32; 3]> = reader.read_positions().expect("f32 positions").collect();
    for (v, g) in mesh.vertices.iter().zip(&got) {
        let rel = [v[0] - centre[0], v[2] - centre[2], -(v[1] - centre[1])];
        assert_eq!(
            rel.map(|c| c as f32),
            *g,
            "position of {v:?} (node at {t:?})"
        );
    }
    let tri: Vec<u32> = reader.read_indices().expect("indices").into_u32().collect();
    let want: Vec<u32> = mesh.faces.iter().flatten().copied().collect();
    assert_eq!(tri, want);
}
