//! `citytile compare` (the paper's Table I, with its report) and `citytile reconstruct
//! --algorithm` on the Montpellier fixture.

mod common;

use common::{bad_input, montpellier_copy, ok};
use serde_json::Value;

/// All four algorithms on the six Montpellier tiles: every point is scored once per
/// algorithm; the interpolating algorithms fit the points closest but leave holes, unscreened
/// Poisson is far less accurate than screened (as in the paper's Table I); the pictures show
/// the fixture's data gap open in every algorithm: the Poisson variants' surface is cropped to
/// the data's footprint there, as the build crops its leaves.
#[test]
fn compare_four_algorithms() {
    let dir = montpellier_copy();
    let r: Value =
        serde_json::from_str(&ok(dir.path(), &["--json", "compare", "region.toml"])).unwrap();
    let algs = r["algorithms"].as_array().unwrap();
    let names: Vec<&str> = algs
        .iter()
        .map(|a| a["algorithm"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["screened-poisson", "poisson", "ball-pivoting", "greedy"]
    );
    let points = r["points"].as_u64().unwrap();
    assert!(points > 400_000, "{points}");
    let by = |n: &str| algs.iter().find(|a| a["algorithm"] == n).unwrap();
    let mean = |n: &str| by(n)["c2m"]["mean"].as_f64().unwrap();
    let holes = |n: &str| by(n)["holes"].as_u64().unwrap();
    eprintln!(
        "c2m means: {} {} {} {}",
        mean("screened-poisson"),
        mean("poisson"),
        mean("ball-pivoting"),
        mean("greedy")
    );
    assert!(mean("screened-poisson") < 0.06);
    assert!(mean("poisson") > 5.0 * mean("screened-poisson"));
    assert!(mean("ball-pivoting") < mean("screened-poisson"));
    assert!(mean("greedy") < mean("screened-poisson"));
    assert!(holes("ball-pivoting") > 5 * holes("screened-poisson"));
    assert!(holes("greedy") > 5 * holes("screened-poisson"));
    let dirp = dir.path().join("build/compare");
    let mut white = Vec::new();
    // The first file's points end at x = 41.68 m of its 50 m tile and the next tile's start
    // at 50 m: with the default reach (half of 8 cells of 0.25 m) nothing is left between
    // 42.7 and 49 m, but the tile above covers its skirt (y > 49 m). The picture is 1600
    // pixels over the 150 m × 100 m region, rows from the top.
    let px = 150.0 / 1600.0;
    let gap = |img: &image::RgbImage| {
        let (mut n, mut open) = (0, 0);
        for col in ((43.2 / px) as u32)..((48.5 / px) as u32) {
            for row in ((51.5 / px) as u32)..((99.0 / px) as u32) {
                n += 1;
                open += usize::from(img.get_pixel(col, row).0 == [255, 255, 255]);
            }
        }
        open as f64 / n as f64
    };
    for a in algs {
        let name = a["algorithm"].as_str().unwrap();
        assert_eq!(a["non_manifold_edges"], 0, "{name}");
        assert!(a["faces"].as_u64().unwrap() > 100_000, "{name}");
        assert!(a["seconds"].as_f64().unwrap() > 0.0);
        assert!(a["peak_rss_bytes"].as_u64().unwrap() > 1 << 20);
        let tiles = a["tiles"].as_array().unwrap();
        assert_eq!(tiles.len(), 6);
        let tile_points: u64 = tiles.iter().map(|t| t["points"].as_u64().unwrap()).sum();
        assert_eq!(tile_points, points, "{name}: each point scored once");
        // By layer: surface classes closer than the vegetation the algorithm meshed with them.
        let layers = a["layers"].as_array().unwrap();
        assert_eq!(
            (&layers[0]["role"], &layers[1]["role"]),
            (&Value::from("surface"), &Value::from("vegetation"))
        );
        let lp: Vec<u64> = layers
            .iter()
            .map(|l| l["points"].as_u64().unwrap())
            .collect();
        assert!(
            lp[0] > 200_000 && lp[1] > 20_000 && lp[0] + lp[1] <= points,
            "{name}: {lp:?}"
        );
        let roles = a["roles"].as_array().unwrap();
        assert_eq!((roles.len(), &roles[0]["role"]), (1, &Value::from("lidar")));
        assert_eq!(roles[0]["points"].as_u64(), Some(points));
        let h: u64 = a["histogram"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap())
            .sum();
        assert_eq!(h, points, "{name}: histogram counts every point");
        let img = image::open(dirp.join(a["picture"].as_str().unwrap()))
            .unwrap()
            .to_rgb8();
        assert_eq!(img.width().max(img.height()), 1600);
        let count = |f: &dyn Fn(&[u8; 3]) -> bool| img.pixels().filter(|p| f(&p.0)).count();
        white.push(count(&|p| *p == [255, 255, 255]));
        let open = gap(&img);
        assert!(open > 0.99, "{name}: {open} of the data gap open");
        let coloured = count(&|p| !(p[0] == p[1] && p[1] == p[2]));
        eprintln!(
            "{name}: {} white, {coloured} coloured pixels",
            white.last().unwrap()
        );
        if name.ends_with("poisson") {
            assert!(
                coloured > 10_000,
                "{name}: invented surface shows in colour"
            );
        }
        image::open(dirp.join(a["histogram_picture"].as_str().unwrap())).unwrap();
    }
    // Interpolating, ball pivoting and greedy projection also leave smaller holes open.
    assert!(white[2] > white[0] + 20_000, "{white:?}");
    assert!(white[3] > white[0] + 20_000, "{white:?}");
    let html = std::fs::read_to_string(dirp.join("report.html")).unwrap();
    for n in names {
        assert!(html.contains(&format!("<td>{n}</td>")), "{n} row");
        assert!(html.contains(&format!("src=\"{n}.png\"")), "{n} picture");
    }
    let json: Value =
        serde_json::from_slice(&std::fs::read(dirp.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["algorithms"].as_array().unwrap().len(), 4);
}

/// `reconstruct --algorithm` meshes one file with each interpolating algorithm, and refuses
/// parameters that do not belong to the algorithm or make no sense.
#[test]
fn reconstruct_algorithms() {
    let dir = montpellier_copy();
    let input = "data/test_data_77050_627755_LA93_IGN69.laz";
    for alg in ["ball-pivoting", "greedy"] {
        let out = format!("{alg}.ply");
        let v: Value = serde_json::from_str(&ok(
            dir.path(),
            &[
                "--json",
                "reconstruct",
                "--in",
                input,
                "--out",
                &out,
                "--algorithm",
                alg,
            ],
        ))
        .unwrap();
        assert_eq!(v["algorithm"], alg);
        let m = citytile::mesh_file::read_mesh_file(&dir.path().join(&out)).unwrap();
        assert!(m.faces.len() > 50_000, "{alg}: {}", m.faces.len());
        assert_eq!(m.topology().non_manifold_edges, 0);
        assert_eq!(v["report"]["faces"].as_u64(), Some(m.faces.len() as u64));
    }
    for (args, want) in [
        (
            vec!["--algorithm", "ball-pivoting", "--point-weight", "2"],
            "does not take it",
        ),
        (
            vec!["--algorithm", "poisson", "--point-weight", "1"],
            "unscreened",
        ),
        (
            vec!["--algorithm", "ball-pivoting", "--radii", "-1"],
            "radii",
        ),
        (vec!["--algorithm", "greedy", "--mu", "0.5"], "mu 0.5"),
    ] {
        let mut a = vec!["reconstruct", "--in", input, "--out", "x.ply"];
        a.extend(args);
        let e = bad_input(dir.path(), &a);
        assert!(e.contains(want), "{e}");
        assert!(!dir.path().join("x.ply").exists());
    }
}
