//! View selection with occlusion on a scene with exact visibility: a 20 m tower on a ground
//! plane, seen by a high view from the west (which would win on area everywhere) and a low view
//! from the east. Ground the tower hides from the west view must not take it; without the depth
//! test (the paper's Algorithm 1) it does.

use citytile::mesh::Mesh;
use citytile::texture::camera::View;
use citytile::texture::camera::{Camera, Model};
use citytile::texture::views::{look_at, select_views, SelectOptions};

#[path = "../tools/src/city.rs"]
#[allow(dead_code)]
mod city;

/// A rectangle split into quads (`city::quads`), into `m`.
fn quads(m: &mut Mesh, o: [f64; 3], u: [f64; 3], v: [f64; 3], nu: usize, nv: usize) {
    city::quads(&mut m.vertices, &mut m.faces, o, u, v, nu, nv);
}

fn scene() -> Mesh {
    let mut m = Mesh::default();
    // Ground, 80 m, facing up (u × v = +z).
    quads(
        &mut m,
        [-40.0, -40.0, 0.0],
        [80.0, 0.0, 0.0],
        [0.0, 80.0, 0.0],
        80,
        80,
    );
    // Tower [-5, 5]² × [0, 20]: top and four walls, facing out.
    quads(
        &mut m,
        [-5.0, -5.0, 20.0],
        [10.0, 0.0, 0.0],
        [0.0, 10.0, 0.0],
        10,
        10,
    );
    quads(
        &mut m,
        [5.0, -5.0, 0.0],
        [0.0, 10.0, 0.0],
        [0.0, 0.0, 20.0],
        10,
        20,
    );
    quads(
        &mut m,
        [-5.0, 5.0, 0.0],
        [0.0, -10.0, 0.0],
        [0.0, 0.0, 20.0],
        10,
        20,
    );
    quads(
        &mut m,
        [5.0, 5.0, 0.0],
        [-10.0, 0.0, 0.0],
        [0.0, 0.0, 20.0],
        10,
        20,
    );
    quads(
        &mut m,
        [-5.0, -5.0, 0.0],
        [10.0, 0.0, 0.0],
        [0.0, 0.0, 20.0],
        10,
        20,
    );
    m
}

/// Whether the segment from `eye` to `p` passes through the tower shrunk by `margin`
/// (positive: surely hidden) or grown by it (negative margin: surely visible if false).
fn blocked(eye: [f64; 3], p: [f64; 3], margin: f64) -> bool {
    let lo = [-5.0 + margin, -5.0 + margin, 0.0];
    let hi = [5.0 - margin, 5.0 - margin, 20.0 - margin];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        let d = p[k] - eye[k];
        if d.abs() < 1e-12 {
            if eye[k] < lo[k] || eye[k] > hi[k] {
                return false;
            }
            continue;
        }
        let (a, b) = ((lo[k] - eye[k]) / d, (hi[k] - eye[k]) / d);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    t0 < t1 && t0 < 0.999
}

/// The two cameras' centres.
const WEST: [f64; 3] = [-30.0, 0.0, 60.0];
const EAST: [f64; 3] = [80.0, 0.0, 30.0];

/// A high view from the west (it would win on area everywhere) and a low one from the east.
fn views() -> Vec<View> {
    let camera = Camera {
        model: Model::from_colmap("SIMPLE_PINHOLE", &[1000.0, 1000.0, 750.0]).unwrap(),
        width: 2000,
        height: 1500,
    };
    vec![
        View {
            camera: camera.clone(),
            pose: look_at(WEST, [5.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        },
        View {
            camera,
            pose: look_at(EAST, [10.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        },
    ]
}

#[test]
fn hidden_faces_never_take_the_view_that_cannot_see_them() {
    let m = scene();
    let views = views();
    let with = select_views(&m, &views, &SelectOptions::default());
    let without = select_views(
        &m,
        &views,
        &SelectOptions {
            occlusion: false,
            ..Default::default()
        },
    );
    let ground = 80 * 80 * 2;
    let (mut hidden, mut hidden_west_wrong, mut paper_west) = (0, 0, 0);
    for (i, f) in m.faces.iter().enumerate().take(ground) {
        let g: [f64; 3] = std::array::from_fn(|k| {
            f.iter().map(|&v| m.vertices[v as usize][k]).sum::<f64>() / 3.0
        });
        // Well inside the tower's footprint (at its walls the ground touches them).
        let under = g[0].abs() < 4.0 && g[1].abs() < 4.0;
        if under {
            assert_eq!(with[i], None, "ground under the tower is seen by nobody");
            continue;
        }
        if g[0].abs() < 6.0 && g[1].abs() < 6.0 {
            continue;
        }
        if blocked(WEST, g, 0.3) && !blocked(EAST, g, -0.3) {
            hidden += 1;
            if with[i] != Some(1) {
                hidden_west_wrong += 1;
            }
            if without[i] == Some(0) {
                paper_west += 1;
            }
        }
    }
    eprintln!("{hidden} faces hidden from the west: {hidden_west_wrong} take it; without the depth test {paper_west} do");
    assert!(hidden > 100, "{hidden} hidden faces in the scene");
    assert_eq!(
        hidden_west_wrong, 0,
        "of {hidden} faces hidden from the west"
    );
    // Without the depth test, the west view wins on area there.
    assert!(paper_west * 10 >= hidden * 9, "{paper_west} of {hidden}");
    // The tower's top faces the high west view best.
    let top = ground..ground + 200;
    assert!(with[top].iter().all(|v| *v == Some(0)));
}

/// The same scene cut at x = 6 m into a tile (the ground east of the tower) and its neighbour
/// (the rest, the tower among it), as a build textures one tile: with the neighbour's surface
/// in the depth buffers (`candidates_among`), no tile face the tower hides from the west view
/// takes it; with the tile alone, nothing hides them and they all do.
#[test]
fn a_neighbouring_tile_hides_what_it_hides() {
    use citytile::texture::views::{best_view, candidates_among};
    let m = scene();
    let views = views();
    let centroid = |f: &[u32; 3]| -> [f64; 3] {
        std::array::from_fn(|k| f.iter().map(|&v| m.vertices[v as usize][k]).sum::<f64>() / 3.0)
    };
    let ground = 80 * 80 * 2;
    let (mut tile, mut neighbour) = (m.clone(), m.clone());
    let east_ground = |i: usize, f: &[u32; 3]| i < ground && centroid(f)[0] > 6.0;
    tile.retain_faces(|i, f| east_ground(i, f));
    neighbour.retain_faces(|i, f| !east_ground(i, f));
    let choose = |occluders: &Mesh| -> Vec<Option<u32>> {
        candidates_among(&tile, occluders, &views, &SelectOptions::default())
            .iter()
            .map(|c| best_view(c))
            .collect()
    };
    let (with, alone) = (choose(&neighbour), choose(&Mesh::default()));
    let (mut hidden, mut wrong, mut alone_west) = (0, 0, 0);
    for (i, f) in tile.faces.iter().enumerate() {
        let g: [f64; 3] = std::array::from_fn(|k| {
            f.iter().map(|&v| tile.vertices[v as usize][k]).sum::<f64>() / 3.0
        });
        if blocked(WEST, g, 0.3) && !blocked(EAST, g, -0.3) {
            hidden += 1;
            wrong += usize::from(with[i] != Some(1));
            alone_west += usize::from(alone[i] == Some(0));
        }
    }
    eprintln!("{hidden} tile faces hidden from the west by the neighbour's tower: {wrong} take it with the neighbour's skirt, {alone_west} without");
    assert!(hidden > 100, "{hidden}");
    assert_eq!(wrong, 0, "of {hidden}");
    assert!(alone_west * 10 >= hidden * 9, "{alone_west} of {hidden}");
}
