//! NDVI from an infrared orthophoto (issue 26, item 3) on real data: the Montpellier tile
//! 77055_627760 and IGN's IRC orthophoto of it. IGN's own classes are the truth: relabelled
//! as AHN labels its trees (vegetation 3–5 becomes class 1, "other"), the class rule must find
//! the trees again by their NDVI and keep them off the surface, while buildings and ground stay.

mod common;

use citytile::classes::{surface_mask, ClassPolicy, Tagged};
use citytile::cloud::Batch;
use citytile::stages::ingest::colour::ndvi_points;
use citytile::texture::orthophoto::Orthophoto;
use std::path::PathBuf;
use tiling::chunk::{ndvi_value, PointRecord};

const TILE: &str = "test_data_77055_627760_LA93_IGN69.laz";

fn irc_path() -> PathBuf {
    common::fixtures().join("montpellier/ortho-irc/ortho_irc_77055_627760.tif")
}

/// The tile's points: a batch with classes and returns, as ingest reads them.
fn tile_batch() -> Batch {
    let mut r =
        las::Reader::from_path(common::fixtures().join("montpellier/data").join(TILE)).unwrap();
    let pd = r.read_all().unwrap();
    let mut b = Batch::default();
    for ((((x, y), z), class), (rn, nr)) in pd
        .x()
        .zip(pd.y())
        .zip(pd.z())
        .zip(pd.classification())
        .zip(pd.return_number().zip(pd.number_of_returns()))
    {
        b.x.push(x);
        b.y.push(y);
        b.z.push(z);
        b.attrs.push(PointRecord {
            class,
            returns: (rn & 15) | (nr << 4),
            ..PointRecord::default()
        });
    }
    b
}

/// IGN's vegetation relabelled as class 1: without NDVI the planar rule keeps the crowns'
/// flat-looking parts on the surface; with it, far fewer; buildings and ground (listed
/// classes) stay whole, and the tile's own class-1 points are mostly not green.
#[test]
fn ndvi_finds_the_trees_among_class_1() {
    let mut b = tile_batch();
    let n = b.x.len();
    let irc = Orthophoto::open(&irc_path(), [0, 1, 1]).unwrap();
    let got = ndvi_points(&[irc], &mut b, n).unwrap();
    // The photo covers the tile with a pixel to spare.
    assert_eq!(got as usize, n, "{got} of {n} points took an NDVI");
    let truth: Vec<u8> = b.attrs.iter().map(|a| a.class).collect();
    let vegetation = |c: u8| (3..=5).contains(&c);
    // NDVI by IGN class: vegetation green, buildings not.
    let median = |keep: &dyn Fn(u8) -> bool| {
        let mut v: Vec<f32> = b
            .attrs
            .iter()
            .filter(|a| keep(a.class))
            .map(|a| ndvi_value(a.ndvi).unwrap())
            .collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let (veg_ndvi, bld_ndvi) = (median(&vegetation), median(&|c| c == 6));
    eprintln!("median NDVI: vegetation {veg_ndvi:.2}, buildings {bld_ndvi:.2}");
    assert!(veg_ndvi > 0.1 && bld_ndvi < 0.0, "{veg_ndvi} / {bld_ndvi}");

    let o = [b.x[0], b.y[0]];
    let points: Vec<[f32; 3]> = (0..n)
        .map(|k| {
            [
                (b.x[k] - o[0]) as f32,
                (b.y[k] - o[1]) as f32,
                b.z[k] as f32,
            ]
        })
        .collect();
    let policy = ClassPolicy::default();
    let tags = |ndvi: bool| -> Vec<Tagged> {
        b.attrs
            .iter()
            .map(|a| Tagged {
                class: if vegetation(a.class) { 1 } else { a.class },
                returns: a.returns,
                classified: true,
                ndvi: if ndvi { a.ndvi } else { 0 },
            })
            .collect()
    };
    let kept = |mask: &[bool], keep: &dyn Fn(u8) -> bool| {
        let total = truth.iter().filter(|c| keep(**c)).count();
        let on = mask
            .iter()
            .zip(&truth)
            .filter(|(m, c)| **m && keep(**c))
            .count();
        on as f64 / total as f64
    };
    let without = surface_mask(&points, &tags(false), &policy, 16, 0.25);
    let with = surface_mask(&points, &tags(true), &policy, 16, 0.25);
    let (veg_without, veg_with) = (kept(&without, &vegetation), kept(&with, &vegetation));
    let other_with = kept(&with, &|c| c == 1);
    eprintln!(
        "IGN vegetation relabelled 1, on the surface: {:.1}% without NDVI, {:.1}% with; \
         IGN's own class 1 on the surface with NDVI {:.1}%, without {:.1}%",
        100.0 * veg_without,
        100.0 * veg_with,
        100.0 * other_with,
        100.0 * kept(&without, &|c| c == 1)
    );
    assert!(
        veg_with <= 0.5 * veg_without,
        "{veg_with} against {veg_without}"
    );
    for c in [2, 6] {
        assert_eq!(kept(&with, &|k| k == c), 1.0, "class {c}");
    }
}

/// A build with `[texture] infrared` stores every point's NDVI, the code of the infrared
/// pixel under it; adding the key re-ingests; a threshold outside −1…1 is an error naming
/// region.toml's line.
#[test]
fn the_build_stores_each_points_ndvi() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("data")).unwrap();
    std::fs::copy(
        common::fixtures().join("montpellier/data").join(TILE),
        dir.path().join("data").join(TILE),
    )
    .unwrap();
    std::fs::copy(irc_path(), dir.path().join("irc.tif")).unwrap();
    std::fs::copy(
        common::fixtures().join("montpellier/ortho/ortho_rgb_77055_627760.tif"),
        dir.path().join("rgb.tif"),
    )
    .unwrap();
    let region = "[region]\nname = \"ndvi\"\ncrs = \"EPSG:2154\"\n\n[[sources]]\n\
                  path = \"data/*.laz\"\n\n[tiling]\ntile_size = 50.0\n\n[texture]\n\
                  orthophotos = \"rgb.tif\"\n";
    common::write_region(dir.path(), region);
    common::ok(dir.path(), &["--quiet", "build", "region.toml"]);
    common::write_region(dir.path(), &format!("{region}infrared = \"irc.tif\"\n"));
    let out = common::ok(dir.path(), &["--json", "--quiet", "build", "region.toml"]);
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(
        r["ingest"]["chunks_written"].as_u64().unwrap_or(0) > 0,
        "the store was not rebuilt: {}",
        r["ingest"]
    );
    let irc = Orthophoto::open(&irc_path(), [0, 1, 1]).unwrap();
    let img = irc.read_window(0, 0, irc.width, irc.height, 1).unwrap();
    let (_, tiles) = common::read_store(&dir.path().join("build"));
    let (mut checked, mut unknown) = (0, 0);
    for (_, chunk) in &tiles {
        for rec in chunk.records() {
            let p = chunk.world(rec);
            // Points on a pixel edge may take either side (f32 positions in the store).
            let frac = |v: f64| (v / 0.2 - (v / 0.2).round()).abs();
            if frac(p[0] - irc.origin[0]) < 1e-3 || frac(irc.origin[1] - p[1]) < 1e-3 {
                continue;
            }
            match irc.pixel_at(&img, None, [0, 0], p[0], p[1]) {
                Some(c) => {
                    let (nir, red) = (f32::from(c[0]), f32::from(c[1]));
                    let want = if nir + red > 0.0 {
                        (nir - red) / (nir + red)
                    } else {
                        0.0
                    };
                    assert_eq!(rec.ndvi, tiling::chunk::ndvi_code(want), "point at {p:?}");
                    checked += 1;
                }
                None => unknown += usize::from(rec.ndvi == 0),
            }
        }
    }
    eprintln!("points with the NDVI of their pixel: {checked}; beyond the photo: {unknown}");
    assert!(checked > 50_000, "{checked} points checked");

    common::write_region(
        dir.path(),
        &format!("{region}infrared = \"irc.tif\"\n\n[classes]\nvegetation_ndvi = 2.0\n"),
    );
    let e = common::bad_input(dir.path(), &["build", "region.toml"]);
    assert!(
        e.contains("region.toml:") && e.contains("vegetation_ndvi"),
        "{e}"
    );
}
