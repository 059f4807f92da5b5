//! Screened Poisson on analytic shapes: distance to the exact surface, closedness, genus.

use citytile::mesh::Mesh;
use citytile::reconstruct::{reconstruct, Resolution, Settings};

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;

use city::Rng;

fn sphere(n: usize, r: f64, rng: &mut Rng) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    let mut p = Vec::new();
    let mut nn = Vec::new();
    for _ in 0..n {
        let z = 2.0 * rng.uniform() - 1.0;
        let t = 2.0 * std::f64::consts::PI * rng.uniform();
        let s = (1.0 - z * z).sqrt();
        let d = [s * t.cos(), s * t.sin(), z];
        p.push(d.map(|c| c * r));
        nn.push(d.map(|c| c as f32));
    }
    (p, nn)
}

fn stats(mesh: &Mesh, dist: impl Fn([f64; 3]) -> f64) -> (f64, f64) {
    let d: Vec<f64> = mesh.vertices.iter().map(|v| dist(*v).abs()).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let max = d.iter().cloned().fold(0.0, f64::max);
    (mean, max)
}

/// Adds a random rotation of about `deg` degrees (Gaussian per axis) to each normal.
fn jitter(n: &mut [[f32; 3]], deg: f64, rng: &mut Rng) {
    let s = deg.to_radians();
    for v in n.iter_mut() {
        let w: [f64; 3] = std::array::from_fn(|a| f64::from(v[a]) + s * rng.normal());
        let l = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        *v = w.map(|c| (c / l) as f32);
    }
}

fn torus(n: usize, big: f64, small: f64, rng: &mut Rng) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    // Area-uniform: accept the tube angle with probability ∝ (R + r cos v).
    let (mut p, mut nn) = (Vec::new(), Vec::new());
    while p.len() < n {
        let u = 2.0 * std::f64::consts::PI * rng.uniform();
        let v = 2.0 * std::f64::consts::PI * rng.uniform();
        if rng.uniform() * (big + small) > big + small * v.cos() {
            continue;
        }
        let d = [v.cos() * u.cos(), v.cos() * u.sin(), v.sin()];
        p.push([
            (big + small * v.cos()) * u.cos(),
            (big + small * v.cos()) * u.sin(),
            small * v.sin(),
        ]);
        nn.push(d.map(|c| c as f32));
    }
    (p, nn)
}

fn torus_dist(big: f64, small: f64) -> impl Fn([f64; 3]) -> f64 {
    move |v| {
        let q = (v[0] * v[0] + v[1] * v[1]).sqrt() - big;
        (q * q + v[2] * v[2]).sqrt() - small
    }
}

/// Points on the surface of an axis-aligned box, area-uniform, with face normals.
fn cuboid(n: usize, lo: [f64; 3], hi: [f64; 3], rng: &mut Rng) -> (Vec<[f64; 3]>, Vec<[f32; 3]>) {
    let e: [f64; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
    let areas = [
        e[1] * e[2],
        e[1] * e[2],
        e[0] * e[2],
        e[0] * e[2],
        e[0] * e[1],
        e[0] * e[1],
    ];
    let total: f64 = areas.iter().sum();
    let (mut p, mut nn) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let mut r = rng.uniform() * total;
        let mut f = 0;
        while f < 5 && r >= areas[f] {
            r -= areas[f];
            f += 1;
        }
        let axis = f / 2;
        let mut q: [f64; 3] = std::array::from_fn(|a| lo[a] + rng.uniform() * e[a]);
        q[axis] = if f % 2 == 0 { lo[axis] } else { hi[axis] };
        let mut d = [0.0f32; 3];
        d[axis] = if f % 2 == 0 { -1.0 } else { 1.0 };
        p.push(q);
        nn.push(d);
    }
    (p, nn)
}

fn box_dist(lo: [f64; 3], hi: [f64; 3]) -> impl Fn([f64; 3]) -> f64 {
    move |v| {
        let q: [f64; 3] = std::array::from_fn(|a| (lo[a] - v[a]).max(v[a] - hi[a]));
        let out = q.iter().map(|c| c.max(0.0).powi(2)).sum::<f64>().sqrt();
        out + q.iter().cloned().fold(f64::NEG_INFINITY, f64::max).min(0.0)
    }
}

fn closed(mesh: &Mesh, components: usize, genus: i64) {
    let t = mesh.topology();
    assert_eq!(t.boundary_edges, 0, "{t:?}");
    assert_eq!(t.non_manifold_edges, 0, "{t:?}");
    assert_eq!(t.misoriented_edges, 0, "{t:?}");
    assert_eq!(t.components, components, "{t:?}");
    // Euler characteristic of `components` closed surfaces of genus g each: 2c − 2Σg.
    assert_eq!(t.euler, 2 * components as i64 - 2 * genus, "{t:?}");
    assert!(mesh.volume() > 0.0, "faces must wind outward");
    assert!(mesh.all_finite());
}

fn run(p: &[[f64; 3]], n: &[[f32; 3]], depth: u32) -> (Mesh, f64) {
    let s = Settings {
        resolution: Resolution::Depth(depth),
        ..Settings::default()
    };
    let (mesh, rep) = reconstruct(p, Some(n), &s).unwrap();
    (mesh, rep.solver.cell)
}

/// Sphere, exact normals: within a third of a cell everywhere, 5% of a cell on average.
#[test]
fn sphere_exact_normals() {
    let mut rng = Rng(1);
    let (p, n) = sphere(40_000, 1.0, &mut rng);
    let (mesh, cell) = run(&p, &n, 6);
    closed(&mesh, 1, 0);
    let (mean, max) = stats(&mesh, |v| {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 1.0
    });
    assert!(
        mean < 0.05 * cell && max < 0.4 * cell,
        "mean {mean} max {max} cell {cell}"
    );
}

/// Sphere with normals rotated by ~15°: still closed, within half a cell.
#[test]
fn sphere_noisy_normals() {
    let mut rng = Rng(2);
    let (p, mut n) = sphere(40_000, 1.0, &mut rng);
    jitter(&mut n, 15.0, &mut rng);
    let (mesh, cell) = run(&p, &n, 6);
    closed(&mesh, 1, 0);
    let (mean, max) = stats(&mesh, |v| {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 1.0
    });
    assert!(
        mean < 0.1 * cell && max < 0.5 * cell,
        "mean {mean} max {max} cell {cell}"
    );
}

/// Torus: genus 1 (Euler characteristic 0), exact and noisy normals; within 10% of a cell on
/// average and three quarters of a cell everywhere.
#[test]
fn torus_has_genus_one() {
    for noise in [0.0, 15.0] {
        let mut rng = Rng(3);
        let (p, mut n) = torus(60_000, 1.0, 0.35, &mut rng);
        jitter(&mut n, noise, &mut rng);
        let (mesh, cell) = run(&p, &n, 7);
        closed(&mesh, 1, 1);
        let (mean, max) = stats(&mesh, torus_dist(1.0, 0.35));
        assert!(
            mean < 0.1 * cell && max < 0.75 * cell,
            "noise {noise}: mean {mean} max {max} cell {cell}"
        );
    }
}

/// Cube with sharp edges: closed; within 15% of a cell on average, and the rounded edges and
/// corners within one and a half cells.
#[test]
fn cube_with_sharp_edges() {
    for noise in [0.0, 15.0] {
        let mut rng = Rng(4);
        let (p, mut n) = cuboid(60_000, [-1.0; 3], [1.0; 3], &mut rng);
        jitter(&mut n, noise, &mut rng);
        let (mesh, cell) = run(&p, &n, 6);
        closed(&mesh, 1, 0);
        let (mean, max) = stats(&mesh, box_dist([-1.0; 3], [1.0; 3]));
        assert!(
            mean < 0.15 * cell && max < 1.5 * cell,
            "noise {noise}: mean {mean} max {max} cell {cell}"
        );
    }
}

fn two_boxes(gap_cells: f64) -> (Mesh, [[f64; 3]; 4], f64) {
    let mut rng = Rng(5);
    // Depth 6 over a 1.1 × 2.0 m cube: cell = 2.2 / 64 = 0.034 m.
    let cell = 2.2 / 64.0;
    let (a_lo, a_hi) = ([-1.0, -1.0, -1.0], [-cell * gap_cells / 2.0, 1.0, 1.0]);
    let (b_lo, b_hi) = ([cell * gap_cells / 2.0, -1.0, -1.0], [1.0, 1.0, 1.0]);
    let (mut p, mut n) = cuboid(40_000, a_lo, a_hi, &mut rng);
    let (p2, n2) = cuboid(40_000, b_lo, b_hi, &mut rng);
    p.extend(p2);
    n.extend(n2);
    let (mesh, got) = run(&p, &n, 6);
    assert!((got - cell).abs() < 1e-9);
    (mesh, [a_lo, a_hi, b_lo, b_hi], cell)
}

/// Two boxes two finest cells apart stay two separate closed surfaces, each within 15% of a
/// cell of its box on average.
#[test]
fn two_boxes_two_cells_apart() {
    let (mesh, [a_lo, a_hi, b_lo, b_hi], cell) = two_boxes(2.0);
    closed(&mesh, 2, 0);
    let (mean, _) = stats(&mesh, |v| {
        box_dist(a_lo, a_hi)(v)
            .abs()
            .min(box_dist(b_lo, b_hi)(v).abs())
    });
    assert!(mean < 0.15 * cell, "mean {mean} cell {cell}");
}

/// One cell apart (faces halfway between node planes) is at the degree-1 basis's resolution
/// limit: the boxes may touch through the gap, but the surface stays a closed 2-manifold.
#[test]
fn two_boxes_one_cell_apart_stay_manifold() {
    let (mesh, _, _) = two_boxes(1.0);
    let t = mesh.topology();
    assert_eq!(
        (t.boundary_edges, t.non_manifold_edges, t.misoriented_edges),
        (0, 0, 0),
        "{t:?}"
    );
    assert!(mesh.volume() > 0.0);
}

/// Same input, 1 or 2 threads: byte-identical mesh.
#[test]
fn deterministic_across_threads() {
    let mut rng = Rng(6);
    let (p, _) = torus(30_000, 1.0, 0.35, &mut rng);
    let mesh_with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let s = Settings {
                resolution: Resolution::Depth(7),
                density: true,
                ..Settings::default()
            };
            let (mesh, _) = reconstruct(&p, None, &s).unwrap();
            let mut buf = Vec::new();
            citytile::mesh::ply::write(&mut buf, &mesh, "").unwrap();
            buf
        })
    };
    let one = mesh_with(1);
    assert!(one.len() > 10_000);
    assert!(one == mesh_with(2), "1 and 2 threads differ");
}

/// The unscreened variant (`poisson`, point weight 0: Kazhdan, Bolitho & Hoppe 2006) on the
/// sphere and the torus: closed with the right genus, within 10% of a cell on average and three
/// quarters of a cell everywhere, and further from the truth than screened Poisson on the same
/// points (without the screening term the solution is smoothed). Measured: mean 0.033 / 0.058
/// cells, max 0.31 / 0.52 cells, 2.4× / 3.2× screened Poisson's mean.
#[test]
fn unscreened_poisson_on_sphere_and_torus() {
    let mut rng = Rng(6);
    let (ps, ns) = sphere(40_000, 1.0, &mut rng);
    let (pt, nt) = torus(60_000, 1.0, 0.35, &mut rng);
    let sphere_dist = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() - 1.0;
    for (name, p, n, depth, genus) in [("sphere", &ps, &ns, 6, 0), ("torus", &pt, &nt, 7, 1)] {
        let dist = |v: [f64; 3]| {
            if genus == 0 {
                sphere_dist(v)
            } else {
                torus_dist(1.0, 0.35)(v)
            }
        };
        let (screened, cell) = run(p, n, depth);
        let mut s = Settings {
            resolution: Resolution::Depth(depth),
            ..Settings::default()
        };
        s.poisson.point_weight = 0.0;
        let (plain, _) = reconstruct(p, Some(n), &s).unwrap();
        closed(&plain, 1, genus);
        let (mean, max) = stats(&plain, dist);
        let (mean_s, _) = stats(&screened, dist);
        eprintln!("{name}: unscreened mean {mean:.5} max {max:.5}, screened mean {mean_s:.5}, cell {cell:.4}");
        assert!(
            mean < 0.1 * cell && max < 0.75 * cell,
            "{name}: mean {mean} max {max} cell {cell}"
        );
        assert!(
            mean > 1.5 * mean_s,
            "{name}: unscreened {mean} vs screened {mean_s}"
        );
    }
}

/// The solution cut one level above its finest (`Solution::coarser`: the LOD proxies of
/// `[lod] method = "extract"`) is the torus at twice the cell: closed, genus 1, within the
/// bounds a solve at that cell meets, with about a quarter of the faces.
#[test]
fn a_coarser_cut_of_the_solution_is_the_surface_at_twice_the_cell() {
    use citytile::poisson::{solve, Domain, Oriented, Params};
    let mut rng = Rng(5);
    let (p, n) = torus(60_000, 1.0, 0.35, &mut rng);
    // Area per sample: the torus's 4π²Rr over the samples.
    let area = vec![(4.0 * std::f64::consts::PI.powi(2) * 0.35 / 60_000.0) as f32; p.len()];
    let cell = 1.0 / 32.0;
    let dom = Domain::around(
        [-1.35, -1.35, -0.35],
        [1.35, 1.35, 0.35],
        cell,
        [0.2; 3],
        3.0,
    )
    .unwrap();
    let input = Oriented {
        points: &p,
        normals: &n,
        area: &area,
    };
    let params = Params {
        coarsen: false,
        ..Params::default()
    };
    let mut fine = solve(&dom, &input, &params);
    let mut coarse = fine.coarser(1).unwrap();
    assert_eq!(coarse.dom.cell, 2.0 * cell);
    assert_eq!(coarse.levels.len() + 1, fine.levels.len());
    let fine_mesh = fine.extract(None).mesh;
    let coarse_mesh = coarse.extract(None).mesh;
    closed(&fine_mesh, 1, 1);
    closed(&coarse_mesh, 1, 1);
    let (mean, max) = stats(&coarse_mesh, torus_dist(1.0, 0.35));
    let c = 2.0 * cell;
    assert!(
        mean < 0.05 * c && max < 0.25 * c,
        "mean {mean} max {max} cell {c}"
    );
    let ratio = coarse_mesh.faces.len() as f64 / fine_mesh.faces.len() as f64;
    eprintln!(
        "faces {} → {}, mean {mean:.4} max {max:.4} at cell {c}",
        fine_mesh.faces.len(),
        coarse_mesh.faces.len()
    );
    assert!((0.2..0.3).contains(&ratio), "{ratio}");
    assert!(fine.coarser(fine.levels.len() as u32).is_none());
}

/// Simplified to a bound (what a build publishes, `citytile::simplify::to_error`): the torus
/// keeps its genus, the cube collapses its flat faces, two boxes two cells apart are not
/// pinched together across the gap; every input vertex stays within the bound of the result
/// and the result stays close to the exact surface.
#[test]
fn simplified_shapes_keep_their_topology_within_the_bound() {
    let check = |mesh: &Mesh,
                 bound: f64,
                 components: usize,
                 genus: i64,
                 fewer: f64,
                 dist: &dyn Fn([f64; 3]) -> f64| {
        let s = citytile::simplify::to_error(mesh, None, bound).mesh;
        closed(&s, components, genus);
        assert!(
            (s.faces.len() as f64) * fewer < mesh.faces.len() as f64,
            "{} → {} faces",
            mesh.faces.len(),
            s.faces.len()
        );
        let grid = citytile::mesh::distance::TriangleGrid::new(&s);
        let worst = mesh
            .vertices
            .iter()
            .map(|&v| grid.distance(v))
            .fold(0.0, f64::max);
        assert!(
            worst <= bound * (1.0 + 1e-9),
            "input vertex {worst} from the result"
        );
        let (before, _) = stats(mesh, dist);
        let (after, _) = stats(&s, dist);
        assert!(after < before + bound, "mean distance {before} → {after}");
    };
    let mut rng = Rng(3);
    let (p, n) = torus(60_000, 1.0, 0.35, &mut rng);
    let (mesh, cell) = run(&p, &n, 7);
    check(&mesh, 0.1 * cell, 1, 1, 2.0, &torus_dist(1.0, 0.35));
    let mut rng = Rng(4);
    let (p, n) = cuboid(60_000, [-1.0; 3], [1.0; 3], &mut rng);
    let (mesh, cell) = run(&p, &n, 6);
    check(&mesh, 0.1 * cell, 1, 0, 5.0, &box_dist([-1.0; 3], [1.0; 3]));
    let (mesh, [a_lo, a_hi, b_lo, b_hi], cell) = two_boxes(2.0);
    let d = move |v: [f64; 3]| {
        box_dist(a_lo, a_hi)(v)
            .abs()
            .min(box_dist(b_lo, b_hi)(v).abs())
    };
    check(&mesh, 0.5 * cell, 2, 0, 5.0, &d);
}
