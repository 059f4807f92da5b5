//! Every LAS point format 0–10 across LAS versions 1.0–1.4, plain and LAZ, and a CRS given
//! only by GeoTIFF keys.

mod common;
use common::*;
use tiling::chunk::FLAG_HAS_RGB;

/// The LAS version used for each point format: every version from 1.0 to 1.4 appears.
fn version_for(format: u8) -> (u8, u8) {
    match format {
        0 => (1, 0),
        1 => (1, 1),
        2 | 3 => (1, 2),
        4 | 5 => (1, 3),
        _ => (1, 4),
    }
}

fn write(path: &std::path::Path, format: u8, vlrs: Vec<las::Vlr>) {
    let mut b = las::Builder::from(version_for(format));
    b.point_format = las::point::Format::new(format).unwrap();
    b.point_format.is_compressed = path.extension().is_some_and(|e| e == "laz");
    b.transforms = las::Vector {
        x: las::Transform {
            scale: 0.001,
            offset: 0.0,
        },
        y: las::Transform {
            scale: 0.001,
            offset: 0.0,
        },
        z: las::Transform {
            scale: 0.001,
            offset: 0.0,
        },
    };
    b.vlrs = vlrs;
    let header = b.into_header().unwrap();
    let fmt = *header.point_format();
    let mut w = las::Writer::from_path(path, header).unwrap();
    for k in 0..200u32 {
        let p = las::Point {
            x: 1000.0 + (k % 20) as f64 * 0.5,
            y: 2000.0 + (k / 20) as f64 * 0.5,
            z: 10.0 + k as f64 * 0.01,
            intensity: k as u16,
            return_number: 1 + (k % 3) as u8,
            number_of_returns: 3,
            classification: las::point::Classification::new(if k % 2 == 0 { 2 } else { 6 })
                .unwrap(),
            gps_time: fmt.has_gps_time.then_some(k as f64),
            color: fmt.has_color.then_some(las::Color {
                red: 257 * (k % 256) as u16,
                green: 7,
                blue: 9,
            }),
            nir: fmt.has_nir.then_some(5),
            waveform: fmt.has_waveform.then(las::raw::point::Waveform::default),
            ..Default::default()
        };
        w.write_point(p).unwrap();
    }
    w.close().unwrap();
}

#[test]
fn every_point_format_plain_and_compressed() {
    for format in 0..=10u8 {
        let exts: &[&str] = &["las", "laz"];
        for ext in exts {
            let dir = tempfile::tempdir().unwrap();
            write(&dir.path().join(format!("p.{ext}")), format, vec![]);
            write_region(
                dir.path(),
                &format!("[region]\nname = \"f\"\ncrs = \"EPSG:2154\"\n[[sources]]\npath = \"p.{ext}\"\ncrs = \"EPSG:2154\"\n[tiling]\ntile_size = 100\nskirt = 1\n"),
            );
            ok(dir.path(), &["ingest", "region.toml", "--quiet"]);
            let (m, tiles) = read_store(&dir.path().join("build"));
            assert_eq!(m.sources[0].points_read, 200, "format {format} {ext}");
            let recs = tiles[0].1.records();
            assert_eq!(recs.len(), 200);
            for (k, r) in recs.iter().enumerate() {
                let w = tiles[0].1.world(r);
                assert!(
                    (w[0] - (1000.0 + (k % 20) as f64 * 0.5)).abs() < 1e-4,
                    "format {format}"
                );
                assert!((w[2] - (10.0 + k as f64 * 0.01)).abs() < 1e-4);
                assert_eq!(r.intensity, k as u16);
                assert_eq!(r.class, if k % 2 == 0 { 2 } else { 6 });
                assert_eq!(r.returns, (1 + (k % 3) as u8) | (3 << 4));
                let has_rgb = matches!(format, 2 | 3 | 5 | 7 | 8 | 10);
                assert_eq!(r.flags & FLAG_HAS_RGB != 0, has_rgb, "format {format}");
                if has_rgb {
                    assert_eq!(r.rgb, [257 * (k % 256) as u16, 7, 9]);
                }
            }
        }
    }
}

#[test]
fn crs_from_geotiff_keys_alone() {
    // GeoKeyDirectory: version 1.1.0, 2 keys: GTModelType = projected (1),
    // ProjectedCSTypeGeoKey (3072) = 2154.
    let keys: [u16; 12] = [1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 2154];
    let data: Vec<u8> = keys.iter().flat_map(|k| k.to_le_bytes()).collect();
    let vlr = las::Vlr {
        user_id: "LASF_Projection".into(),
        record_id: 34735,
        description: "GeoKeyDirectoryTag".into(),
        data,
    };
    let dir = tempfile::tempdir().unwrap();
    write(&dir.path().join("g.las"), 1, vec![vlr]);
    write_region(
        dir.path(),
        "[region]\nname = \"g\"\ncrs = \"EPSG:2154\"\n[[sources]]\npath = \"g.las\"\n[tiling]\ntile_size = 100\nskirt = 1\n",
    );
    let plan: serde_json::Value =
        serde_json::from_str(&ok(dir.path(), &["plan", "region.toml", "--json"])).unwrap();
    assert_eq!(plan["sources"][0]["crs"], "EPSG:2154");
    assert_eq!(plan["sources"][0]["crs_from"], "the file's GeoTIFF keys");
    assert_eq!(
        plan["sources"][0]["crs_name"],
        "EPSG:2154 (RGF93 v1 / Lambert-93)"
    );
}
