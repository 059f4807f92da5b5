//! Writes the seed inputs of the fuzz targets (`fuzz/`) into `fuzz/corpus/<target>/`: small
//! valid files of every kind each reader takes (LAS point formats 0–10 plain and LAZ, PLY ascii
//! and binary with and without faces, XYZ/CSV, a COLMAP model, region files, meshes for the GLB
//! writer). The fuzzer mutates from there. Run: `cargo run -p citytile-tools --bin fuzz_seeds`.

use std::path::{Path, PathBuf};

fn corpus(target: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    std::fs::create_dir_all(&d).expect("corpus folder");
    d
}

fn las(path: &Path, format: u8, n: u32) -> anyhow::Result<()> {
    let version = match format {
        0 => (1, 0),
        1 => (1, 1),
        2 | 3 => (1, 2),
        4 | 5 => (1, 3),
        _ => (1, 4),
    };
    let mut b = las::Builder::from(version);
    b.point_format = las::point::Format::new(format)?;
    b.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    let t = las::Transform {
        scale: 0.01,
        offset: 0.0,
    };
    b.transforms = las::Vector { x: t, y: t, z: t };
    let header = b.into_header()?;
    let fmt = *header.point_format();
    let mut w = las::Writer::from_path(path, header)?;
    for k in 0..n {
        w.write_point(las::Point {
            x: 100.0 + f64::from(k % 4),
            y: 200.0 + f64::from(k / 4),
            z: 10.0 + f64::from(k) * 0.1,
            return_number: 1,
            number_of_returns: 1,
            classification: las::point::Classification::new(2 + (k % 5) as u8)?,
            gps_time: fmt.has_gps_time.then_some(f64::from(k)),
            color: fmt.has_color.then_some(las::Color {
                red: 300,
                green: 7,
                blue: 9,
            }),
            nir: fmt.has_nir.then_some(5),
            waveform: fmt.has_waveform.then(las::raw::point::Waveform::default),
            ..Default::default()
        })?;
    }
    w.close()?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let d = corpus("las");
    for format in 0..=10u8 {
        for ext in ["las", "laz"] {
            las(&d.join(format!("fmt{format}.{ext}")), format, 6)?;
        }
    }

    let d = corpus("ply");
    std::fs::write(
        d.join("ascii_normals.ply"),
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
         0 0 0 0 0 1 255 0 0\n1 0 0 0 0 1 0 255 0\n0 1 0 0 0 1 0 0 255\n3 0 1 2\n",
    )?;
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty double x\n\
        property double y\nproperty double z\nproperty uchar classification\nelement face 1\n\
        property list uchar uint vertex_indices\nend_header\n"
        .to_vec();
    for (k, v) in [[0.0f64, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        .iter()
        .enumerate()
    {
        for c in v {
            bin.extend_from_slice(&c.to_le_bytes());
        }
        bin.push(2 + k as u8);
    }
    bin.push(3);
    for i in 0..3u32 {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    std::fs::write(d.join("binary_faces.ply"), &bin)?;
    let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\n\
        property float y\nproperty float z\nend_header\n"
        .to_vec();
    for c in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
        be.extend_from_slice(&c.to_be_bytes());
    }
    std::fs::write(d.join("binary_be.ply"), &be)?;

    let d = corpus("xyz");
    std::fs::write(d.join("plain.xyz"), "1 2 3\n4 5 6\n7.5 8.25 -9e1\n")?;
    std::fs::write(d.join("header.csv"), "x,y,z\n1,2,3\n4,5,6\n")?;

    let d = corpus("colmap");
    std::fs::write(
        d.join("model"),
        [
            "# cameras\n1 PINHOLE 640 480 500 500 320 240\n2 SIMPLE_RADIAL 640 480 500 320 240 0.01\n\
             3 OPENCV 640 480 500 500 320 240 0.01 0.001 0.0001 0.0002\n"
                .as_bytes(),
            &[0xFF],
            b"1 1 0 0 0 0 0 10 1 a.jpg\n100 200 1 300 400 -1\n2 0.7071 0 0.7071 0 1 2 3 2 b.jpg\n\n",
            &[0xFF],
            b"1 0.5 0.5 5 255 128 0 0.3 1 0\n",
        ]
        .concat(),
    )?;

    let d = corpus("cameras");
    let p = "[[1000, 0, -500, -7.7e8], [0, -1000, -400, 6.28e9], [0, 0, -1, 150]]";
    for (name, kind, text) in [
        (
            "json_matrix",
            0u8,
            format!(
                "{{\"cameras\": [{{\"image\": \"a.jpg\", \"width\": 1000, \"height\": 800, \
                 \"projection\": {p}}}, {{\"image\": \"b.jpg\", \"width\": 1000, \
                 \"height\": 800, \"projection\": {p}}}]}}"
            ),
        ),
        (
            "json_opk",
            2,
            "{\"cameras\": [{\"image\": \"a.jpg\", \"width\": 1000, \"height\": 800, \"fx\": 1000, \
             \"fy\": 1000, \"cx\": 500, \"cy\": 400, \"k1\": -0.01, \"position\": [770000, 6280000, 150], \
             \"omega\": 1.5, \"phi\": -2, \"kappa\": 91}, {\"image\": \"b.jpg\", \"width\": 1000, \
             \"height\": 800, \"fx\": 1000, \"fy\": 1000, \"cx\": 500, \"cy\": 400, \
             \"position\": [770050, 6280000, 150], \"omega\": 0, \"phi\": 0, \"kappa\": 0}]}"
                .to_string(),
        ),
        (
            "csv_opk",
            1,
            "# two images\nimage,width,height,fx,fy,cx,cy,k1,k2,p1,p2,x,y,z,omega,phi,kappa\n\
             a.jpg,1000,800,1000,1000,500,400,-0.01,0.001,0,0,770000,6280000,150,1.5,-2,91\n\
             b.jpg,1000,800,1000,1000,500,400,0,0,0,0,770050,6280000,150,0,0,0\n"
                .to_string(),
        ),
        (
            "csv_matrix",
            3,
            "image,width,height,p11,p12,p13,p14,p21,p22,p23,p24,p31,p32,p33,p34\n\
             a.jpg,1000,800,1000,0,-500,-7.7e8,0,-1000,-400,6.28e9,0,0,-1,150\n\
             b.jpg,1000,800,1000,0,-500,-7.7e8,0,-1000,-400,6.28e9,0,0,-1,150\n"
                .to_string(),
        ),
    ] {
        let mut bytes = vec![kind];
        bytes.extend_from_slice(text.as_bytes());
        std::fs::write(d.join(name), bytes)?;
    }

    let d = corpus("region");
    for (name, text) in [
        (
            "bbox.toml",
            "[region]\nname = \"x\"\ncrs = \"EPSG:2154\"\nbbox = [0, 0, 100, 100]\n\n\
             [[sources]]\npath = \"data/*.laz\"\nclasses = [2, 6]\n\n[tiling]\ntile_size = 100.0\nskirt = 4.0\n",
        ),
        (
            "texture.toml",
            "[region]\nname = \"x\"\ncrs = \"EPSG:2154\"\n\n[[sources]]\npath = \"a.ply\"\n\
             crs = \"EPSG:2154\"\n\n[texture]\ncameras = \"cams.csv\"\nimages = \"img\"\nviews = 8\n\
             smooth = 1.5\nlevel = false\nmax_atlas = 2048\nformat = \"png\"\njpeg_quality = 80\n\
             similarity = [1.0, 1.0, 0.0, 0.0, 0.0, 770000.0, 6280000.0, 0.0]\n",
        ),
        (
            "full.toml",
            "[region]\nname = \"x\"\ncrs = \"EPSG:28992\"\n\n[[sources]]\npath = \"a.ply\"\ncrs = \"EPSG:28992\"\n\
             role = \"mvs\"\n\n[mesh]\ncell_size = 0.5\npoint_weight = 2.0\n\n[lod]\ntriangles = 65536\n\
             error_metric = \"p99\"\nlevels = 3\n\n[output]\ndir = \"out\"\nkeep_versions = 2\n",
        ),
    ] {
        std::fs::write(d.join(name), text)?;
    }

    let d = corpus("glb");
    let mut tri = vec![2u8];
    for c in [
        0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.5, 1.0, 1.0, 2.0, 3.0, 4.0, 5.0,
    ] {
        tri.extend_from_slice(&c.to_le_bytes());
    }
    tri.extend_from_slice(&[0, 1, 2, 1, 3, 2]);
    std::fs::write(d.join("quad"), &tri)?;
    tri[0] = 130;
    std::fs::write(d.join("quad_quantized"), &tri)?;
    println!("seeds written under fuzz/corpus/");
    Ok(())
}
