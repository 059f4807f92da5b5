//! `citytile compare region.toml --algorithms ...`: the paper's Table I on any region. Every
//! algorithm meshes every tile of the chunk store (core and skirt, the same points for all),
//! its result is cropped to the tile's core and to the data's footprint as the build crops its
//! leaves (`[mesh] max_gap`, [`crate::coverage`]), and each is scored like `citytile eval`: cloud →
//! mesh over the core's points (per source role too), mesh → cloud, faces, holes and
//! non-manifold edges, with the wall time and peak memory of its meshing.
//!
//! Unlike `citytile build`, tiles are not stitched: ball pivoting and greedy projection have no
//! implicit surface to share across a seam, so all four are compared the same way, tile by
//! tile (`citytile eval region.toml` scores the stitched build itself).
//!
//! Writes `<build>/compare/report.json` and `report.html`, with per algorithm a top-down
//! picture of the city coloured by mesh → cloud error (grey under 1 m, jet above, as the
//! paper's Fig. 5) and a histogram of the cloud → mesh distances (PNG).

use crate::classes::Role;
use crate::coverage::Footprint;
use crate::error::{Error, Io, Result};
use crate::eval::{self, Stats};
use crate::normals::PointTree;
use crate::plan::Plan;
use crate::reconstruct::{self, Algorithm};
use crate::region_eval::{Accum, RoleStats};
use crate::report_image::{self, Canvas};
use crate::stages::mesh::MeshOptions;
use indicatif::ProgressBar;
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use tiling::manifest::Manifest;
use tiling::{ChunkFile, TileKey};

/// Histogram bins in the report.
const BINS: usize = 60;
/// Longer side of the error pictures (pixels).
const PICTURE: usize = 1600;

/// One tile's figures for one algorithm.
#[derive(Clone, Debug, Serialize)]
pub struct TileRow {
    /// Tile key.
    pub key: String,
    /// Points scored (the core's).
    pub points: usize,
    /// Faces in the core.
    pub faces: usize,
    /// Cloud → mesh mean and σ (m).
    pub c2m_mean: f64,
    /// See `c2m_mean`.
    pub c2m_std: f64,
    /// Holes.
    pub holes: usize,
    /// Meshing time (s).
    pub seconds: f64,
}

/// One algorithm's row of the table, and its details.
#[derive(Clone, Debug, Serialize)]
pub struct AlgorithmReport {
    /// Algorithm name.
    pub algorithm: String,
    /// Faces over all tiles.
    pub faces: usize,
    /// Wall time of the meshing (s), all tiles.
    pub seconds: f64,
    /// Peak resident memory while it ran (bytes; `None` where the OS does not say).
    pub peak_rss_bytes: Option<u64>,
    /// Cloud → mesh over every point.
    pub c2m: Stats,
    /// Mesh → cloud.
    pub m2c: Stats,
    /// Cloud → mesh by source role (the paper's reference clouds).
    pub roles: Vec<RoleStats>,
    /// Cloud → mesh of the points of `[classes] surface` classes, and of the vegetation
    /// points (vegetation classes, or green by NDVI), which every algorithm here meshes with
    /// the rest (`citytile eval` scores the build's layers apart).
    pub layers: Vec<RoleStats>,
    /// Holes (boundary loops off the tiles' borders), all tiles.
    pub holes: usize,
    /// Boundary edges, all tiles.
    pub boundary_edges: usize,
    /// Non-manifold edges, all tiles.
    pub non_manifold_edges: usize,
    /// Histogram of cloud → mesh distances: `BINS` equal bins over `[0, histogram_top]` m.
    pub histogram: Vec<u64>,
    /// See `histogram`.
    pub histogram_top: f64,
    /// Picture files, relative to the report.
    pub picture: String,
    /// See `picture`.
    pub histogram_picture: String,
    /// Per tile, in key order.
    pub tiles: Vec<TileRow>,
}

/// `report.json`.
#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    /// Region name.
    pub region: String,
    /// Points scored per algorithm.
    pub points: u64,
    /// Tiles.
    pub tiles: usize,
    /// One entry per algorithm, in the order asked.
    pub algorithms: Vec<AlgorithmReport>,
    /// Where the report went.
    pub dir: String,
}

/// Runs the comparison (the chunk store must be ingested).
pub fn compare(
    plan: &Plan,
    mesh: &MeshOptions,
    max_gap: Option<f64>,
    algorithms: &[(String, Algorithm, Option<f64>)],
    pb: &ProgressBar,
) -> Result<CompareReport> {
    let manifest = Manifest::load(&plan.manifest_path())
        .map_err(|e| Error::Resumable(format!("{e}; run `citytile ingest` first")))?;
    // The build's finest cell, so the crop's reach is the build's.
    let cell = crate::stages::mesh::world_grid(&manifest, plan, &mesh.settings)?.cell;
    let reach = crate::coverage::reach(max_gap, cell, plan.grid.skirt);
    let roles: Vec<String> = manifest.sources.iter().map(|s| s.role.clone()).collect();
    let keys: HashSet<TileKey> = manifest.tiles.iter().map(|t| t.key).collect();
    let dir = plan.out_dir.join("compare");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(Io::Create, &dir, e))?;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for t in &manifest.tiles {
        for a in 0..2 {
            lo[a] = lo[a].min(t.core.min[a]);
            hi[a] = hi[a].max(t.core.max[a]);
        }
    }
    let mut out = Vec::new();
    let mut scored = 0u64;
    for (name, algorithm, weight) in algorithms {
        let mut settings = mesh.settings.clone();
        if let Some(w) = weight {
            settings.poisson.point_weight = *w;
        }
        settings.density = false;
        reset_peak_rss();
        pb.set_length(manifest.tiles.len() as u64);
        pb.set_position(0);
        pb.set_message(name.clone());
        let mut scores = Scores::new(lo, hi);
        for entry in &manifest.tiles {
            let path = plan.chunk_path(&entry.file);
            let chunk = ChunkFile::open(&path).map_err(|e| Error::io(Io::Open, &path, e))?;
            let pts: Vec<[f64; 3]> = chunk.records().iter().map(|r| chunk.world(r)).collect();
            let normals: Option<Vec<[f32; 3]>> = chunk.normals().map(|n| n.to_vec());
            let core = plan.grid.core_bounds(entry.key);
            let skirt = plan.grid.skirt_bounds(entry.key);
            let mut s = settings.clone();
            // Solve in the tile with its skirt (z: the points' own), keep the core.
            s.bounds = Some((
                [skirt.min[0], skirt.min[1], 0.0],
                [skirt.max[0], skirt.max[1], 0.0],
            ));
            s.clip = Some((
                [core.min[0], core.min[1], f64::NEG_INFINITY],
                [core.max[0], core.max[1], f64::INFINITY],
            ));
            let t = std::time::Instant::now();
            let (mut m, _) = reconstruct::reconstruct_with(&pts, normals.as_deref(), &s, algorithm)
                .map_err(|e| Error::input(&path, format!("{name}: {e}")))?;
            if let Some(r) = reach {
                let footprint = Footprint::new(pts.iter().map(|p| [p[0], p[1]]));
                crate::coverage::crop_to_footprint(&mut m, &footprint, r);
            }
            let dt = t.elapsed().as_secs_f64();
            let (own, tags): (Vec<[f64; 3]>, Vec<crate::region_eval::PointTags>) = pts
                .iter()
                .zip(chunk.records())
                .filter(|(p, _)| crate::eval::owner(plan, &keys, p) == Some(entry.key))
                .map(|(p, r)| (*p, (r.source, r.class, r.ndvi)))
                .unzip();
            let tile = Tile {
                key: entry.key,
                mesh: &m,
                points: &pts,
                own: &own,
                tags: &tags,
                seconds: dt,
            };
            scores.add(plan, &roles, &tile);
            pb.inc(1);
        }
        scored = scores.c2m.count();
        out.push(scores.report(name, &dir)?);
    }
    let report = CompareReport {
        region: plan.name.clone(),
        points: scored,
        tiles: manifest.tiles.len(),
        algorithms: out,
        dir: dir.display().to_string(),
    };
    let json = serde_json::to_vec_pretty(&report).expect("json");
    write(&dir, "report.json", &json)?;
    write(&dir, "report.html", html(&report).as_bytes())?;
    Ok(report)
}

/// One tile meshed by one algorithm, with the points it is scored against.
struct Tile<'a> {
    key: TileKey,
    mesh: &'a crate::mesh::Mesh,
    /// The tile's points, its skirt's included (mesh → cloud distances).
    points: &'a [[f64; 3]],
    /// The points the tile owns (cloud → mesh distances), with their source, class and NDVI.
    own: &'a [[f64; 3]],
    tags: &'a [crate::region_eval::PointTags],
    /// Meshing time (s).
    seconds: f64,
}

/// One algorithm's scores over the region, added tile by tile.
struct Scores {
    c2m: Accum,
    m2c: Accum,
    by_role: BTreeMap<String, Accum>,
    /// Surface and vegetation points' cloud → mesh distances.
    layers: [Accum; 2],
    /// Every cloud → mesh distance (f32 precision), for the histogram.
    all_c2m: Vec<f64>,
    canvas: Canvas,
    rows: Vec<TileRow>,
    faces: usize,
    holes: usize,
    boundary: usize,
    non_manifold: usize,
    seconds: f64,
}

impl Scores {
    /// No tile yet; the picture covers `lo`–`hi` (xy).
    fn new(lo: [f64; 2], hi: [f64; 2]) -> Scores {
        Scores {
            c2m: Accum::default(),
            m2c: Accum::default(),
            by_role: BTreeMap::new(),
            layers: Default::default(),
            all_c2m: Vec::new(),
            canvas: Canvas::new(lo, hi, PICTURE),
            rows: Vec::new(),
            faces: 0,
            holes: 0,
            boundary: 0,
            non_manifold: 0,
            seconds: 0.0,
        }
    }

    /// Adds one tile: its points' distances (by source role and by layer), its picture and
    /// its row.
    fn add(&mut self, plan: &Plan, roles: &[String], t: &Tile) {
        let m = t.mesh;
        self.seconds += t.seconds;
        let d = eval::detailed(m, t.own, t.points);
        self.c2m.add(&d.c2m);
        self.m2c.add(&d.m2c);
        for (x, tag) in d.c2m.iter().zip(t.tags) {
            let role = roles.get(tag.0 as usize).map_or("unknown", String::as_str);
            self.by_role.entry(role.to_string()).or_default().add(&[*x]);
        }
        for (x, tag) in d.c2m.iter().zip(t.tags) {
            match plan.classes.role(tag.1) {
                Role::Surface => self.layers[0].add(&[*x]),
                Role::Vegetation => self.layers[1].add(&[*x]),
                _ if plan.classes.vegetated(tag.1, tag.2) => self.layers[1].add(&[*x]),
                _ => {}
            }
        }
        self.all_c2m.extend(d.c2m.iter().map(|&x| x as f32 as f64));
        self.canvas.draw(m, &face_errors(m, t.points));
        self.faces += m.faces.len();
        self.holes += d.report.holes;
        self.boundary += d.report.boundary_edges;
        self.non_manifold += d.report.non_manifold_edges;
        self.rows.push(TileRow {
            key: t.key.to_string(),
            points: t.own.len(),
            faces: m.faces.len(),
            c2m_mean: d.report.c2m.mean,
            c2m_std: d.report.c2m.std,
            holes: d.report.holes,
            seconds: t.seconds,
        });
    }

    /// The algorithm's report; writes its picture and histogram into `dir`.
    fn report(mut self, name: &str, dir: &Path) -> Result<AlgorithmReport> {
        let peak = crate::memory::peak_rss_bytes();
        let st = self.c2m.stats();
        let mut all = std::mem::take(&mut self.all_c2m);
        let top = (quantile(&mut all, 0.99) * 1.05).max(0.01);
        let histogram = report_image::histogram(&all, top, BINS);
        drop(all);
        let picture = format!("{name}.png");
        let histogram_picture = format!("{name}-histogram.png");
        write(dir, &picture, &self.canvas.png())?;
        write(
            dir,
            &histogram_picture,
            &report_image::histogram_png(&histogram, 480, 140),
        )?;
        let (faces, seconds) = (self.faces, self.seconds);
        tracing::info!(algorithm = %name, faces, seconds, c2m_mean = st.mean, "compared");
        let stats = |role: String, a: &Accum| RoleStats {
            role,
            points: a.count(),
            c2m: a.stats(),
        };
        Ok(AlgorithmReport {
            algorithm: name.to_string(),
            faces,
            seconds,
            peak_rss_bytes: peak,
            c2m: st,
            m2c: self.m2c.stats(),
            roles: self
                .by_role
                .iter()
                .map(|(role, a)| stats(role.clone(), a))
                .collect(),
            layers: ["surface", "vegetation"]
                .iter()
                .zip(&self.layers)
                .map(|(layer, a)| stats(layer.to_string(), a))
                .collect(),
            holes: self.holes,
            boundary_edges: self.boundary,
            non_manifold_edges: self.non_manifold,
            histogram,
            histogram_top: top,
            picture,
            histogram_picture,
            tiles: self.rows,
        })
    }
}

/// Mesh → cloud error of each face: its centroid's distance to the nearest point.
fn face_errors(m: &crate::mesh::Mesh, cloud: &[[f64; 3]]) -> Vec<f64> {
    use rayon::prelude::*;
    if cloud.is_empty() {
        return vec![f64::INFINITY; m.faces.len()];
    }
    let (lo, _) = crate::mesh::bounds_of(cloud);
    let local: Vec<[f32; 3]> = cloud
        .iter()
        .map(|p| std::array::from_fn(|a| (p[a] - lo[a]) as f32))
        .collect();
    let tree = PointTree::new(&local);
    m.faces
        .par_iter()
        .with_min_len(1024)
        .map(|f| {
            let c: [f64; 3] = std::array::from_fn(|a| {
                f.iter().map(|&v| m.vertices[v as usize][a]).sum::<f64>() / 3.0
            });
            let q: [f32; 3] = std::array::from_fn(|a| (c[a] - lo[a]) as f32);
            tree.nearest_one(&q).map_or(f64::INFINITY, |(i, _)| {
                let p = cloud[i as usize];
                ((c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2) + (c[2] - p[2]).powi(2)).sqrt()
            })
        })
        .collect()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q) as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *x
}

fn write(dir: &std::path::Path, name: &str, bytes: &[u8]) -> Result<()> {
    let p: PathBuf = dir.join(name);
    tiling::atomic::write_atomic(&p, bytes).map_err(|e| Error::io(Io::Write, &p, e))
}

/// Forgets the peak resident size so far (Linux: `clear_refs` 5), so each algorithm's peak
/// is its own.
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn mib(b: Option<u64>) -> String {
    b.map_or("–".into(), |b| {
        format!("{:.0}", b as f64 / (1 << 20) as f64)
    })
}

/// The Table I layout, one line per algorithm and reference role.
pub fn table(r: &CompareReport) -> String {
    let mut s = format!(
        "{:<18} {:<10} {:>9} {:>9} {:>10} {:>9} {:>9} {:>7} {:>6}\n",
        "algorithm",
        "reference",
        "μ (m)",
        "σ (m)",
        "faces",
        "time (s)",
        "mem (MiB)",
        "holes",
        "n-m"
    );
    for a in &r.algorithms {
        let mut rows: Vec<(String, Stats)> = vec![("all".into(), a.c2m)];
        if a.roles.len() > 1 {
            rows.extend(a.roles.iter().map(|x| (x.role.clone(), x.c2m)));
        }
        // The reference clouds by layer: surface classes, vegetation.
        rows.extend(
            a.layers
                .iter()
                .filter(|x| x.points > 0)
                .map(|x| (x.role.clone(), x.c2m)),
        );
        for (role, st) in rows {
            s.push_str(&format!(
                "{:<18} {:<10} {:>9.4} {:>9.4} {:>10} {:>9.2} {:>9} {:>7} {:>6}\n",
                a.algorithm,
                role,
                st.mean,
                st.std,
                a.faces,
                a.seconds,
                mib(a.peak_rss_bytes),
                a.holes,
                a.non_manifold_edges
            ));
        }
    }
    s
}

fn html(r: &CompareReport) -> String {
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
            .replace('"', "&quot;")
    };
    let mut h = String::new();
    h.push_str(&format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>citytile compare: {0}</title>\n\
         <style>body{{font:14px sans-serif;margin:2em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}th{{background:#eee}}\
         td:first-child,th:first-child{{text-align:left}}img{{border:1px solid #ccc;max-width:100%}}</style>\n\
         </head><body>\n<h1>Meshing algorithms on {0}</h1>\n\
         <p>{1} points in {2} tiles. Each algorithm meshes every tile with its skirt; the result is \
         cropped to the tile's core. μ and σ: distance from each point to the mesh (cloud → mesh).</p>\n",
        esc(&r.region),
        r.points,
        r.tiles
    ));
    h.push_str(
        "<table><tr><th>Algorithm</th><th>Reference</th><th>μ (m)</th><th>σ (m)</th><th>median (m)</th>\
         <th>p95 (m)</th><th>mesh→cloud μ (m)</th><th>Faces</th><th>Time (s)</th><th>Peak memory (MiB)</th>\
         <th>Holes</th><th>Non-manifold edges</th></tr>\n",
    );
    for a in &r.algorithms {
        let mut rows: Vec<(String, Stats)> = vec![("all".into(), a.c2m)];
        if a.roles.len() > 1 {
            rows.extend(a.roles.iter().map(|x| (x.role.clone(), x.c2m)));
        }
        // The reference clouds by layer: surface classes, vegetation.
        rows.extend(
            a.layers
                .iter()
                .filter(|x| x.points > 0)
                .map(|x| (x.role.clone(), x.c2m)),
        );
        for (role, st) in rows {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td>\
                 <td>{:.4}</td><td>{}</td><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
                esc(&a.algorithm),
                esc(&role),
                st.mean,
                st.std,
                st.median,
                st.p95,
                a.m2c.mean,
                a.faces,
                a.seconds,
                mib(a.peak_rss_bytes),
                a.holes,
                a.non_manifold_edges
            ));
        }
    }
    h.push_str("</table>\n");
    for a in &r.algorithms {
        h.push_str(&format!(
            "<h2>{0}</h2>\n<p>Top-down, coloured by mesh → cloud error: grey under {1} m, \
             blue to red from {1} m to {2} m and beyond; white: no surface.</p>\n\
             <img src=\"{3}\" alt=\"{0}: error map\">\n\
             <p>Cloud → mesh distances, {4} bins from 0 to {5:.3} m (the last holds everything \
             beyond):</p>\n<img src=\"{6}\" alt=\"{0}: histogram\">\n\
             <table><tr><th>Tile</th><th>Points</th><th>Faces</th><th>μ (m)</th><th>σ (m)</th>\
             <th>Holes</th><th>Time (s)</th></tr>\n",
            esc(&a.algorithm),
            report_image::GREY_BELOW,
            report_image::RED_AT,
            esc(&a.picture),
            a.histogram.len(),
            a.histogram_top,
            esc(&a.histogram_picture)
        ));
        for t in &a.tiles {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{}</td><td>{:.2}</td></tr>\n",
                esc(&t.key),
                t.points,
                t.faces,
                t.c2m_mean,
                t.c2m_std,
                t.holes,
                t.seconds
            ));
        }
        h.push_str("</table>\n");
    }
    h.push_str("</body></html>\n");
    h
}
