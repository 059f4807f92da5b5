//! The mesh stage of `citytile build`: every tile of the chunk store becomes a PLY mesh of its
//! core in `<build>/meshes/`, in world coordinates, meeting its neighbours without cracks.
//!
//! Two passes (see [`crate::seams`]): *solve* meshes each tile from its points (core and
//! skirt) on the region's world grid, writing the interior surface and the seam-layer values to
//! `meshes/parts/`; *stitch* triangulates each tile's seam layer from its own and its
//! neighbours' border values and writes the final mesh. A solve is keyed by a digest of the
//! tile's chunk (which digests its points), the settings and the grid; a stitch by the digests
//! of the solves it reads. Re-runs redo only what changed: a changed tile re-solves itself
//! and re-stitches itself and its neighbours. Every file is written atomically and
//! `meshes/index.json` last, so a killed build resumes where it stopped.

use crate::build_dir::reuse::{digest, reusable, reuse_or_make, Recorded};
use crate::build_dir::{remove_stale_temporaries, MeshEntry, MeshIndex, WorldGrid};
use crate::config::{AlgorithmName, MeshSection, Region};
use crate::error::{Error, Io, Result};
use crate::mesh::{ply, write_intermediate, INTERMEDIATE_EXT};
use crate::plan::Plan;
use crate::reconstruct::{self, Resolution, Settings};
use crate::seams::{self, Border};
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use tiling::manifest::{Manifest, TileEntry};
use tiling::{ChunkFile, Shard, TileKey};

/// Bumped when the mesh output changes for the same input and settings.
pub const MESH_VERSION: u32 = 6;

/// Validated `[mesh]` settings.
#[derive(Clone, Debug)]
pub struct MeshOptions {
    /// Reconstruction settings (resolution resolved later when automatic).
    pub settings: Settings,
    /// Tiles meshed at once.
    pub parallel_tiles: usize,
    /// Worker threads (`None`: the global pool's).
    pub threads: Option<usize>,
    /// `[lod] triangles` when `[lod] method = "extract"`: each tile's solve also extracts its
    /// LOD proxy, the solution a few levels coarser (see [`proxy_levels`]).
    pub proxy_budget: Option<usize>,
}

impl MeshOptions {
    /// Checks `[mesh]` and turns it into settings; errors point at the offending key.
    pub fn from_region(region: &Region) -> Result<MeshOptions> {
        let m: &MeshSection = &region.file.mesh;
        let explicit_weight = !m.point_weight.span().is_empty();
        let unscreened = match *m.algorithm.get_ref() {
            AlgorithmName::ScreenedPoisson => false,
            // Kazhdan, Bolitho, Hoppe 2006: the same solver without the screening term.
            AlgorithmName::Poisson => {
                if explicit_weight && *m.point_weight.get_ref() != 0.0 {
                    return Err(region.error_at(
                        &m.point_weight,
                        "[mesh] algorithm `poisson` is unscreened (point_weight 0); remove \
                         point_weight, or use algorithm = \"screened-poisson\"",
                    ));
                }
                true
            }
            // They interpolate the points, so there is no solution to share across a seam:
            // their tiles would not meet (see `citytile compare` for them).
            other @ (AlgorithmName::BallPivoting | AlgorithmName::Greedy) => {
                let name = other.name();
                return Err(region.error_at(
                    &m.algorithm,
                    format!(
                        "[mesh] algorithm `{name}` cannot make a crack-free tiled city (it has no \
                         implicit surface to share across tile seams); builds use \
                         `screened-poisson` (default) or `poisson`. Compare it with `citytile \
                         compare region.toml --algorithms {name}` or mesh one cloud with `citytile \
                         reconstruct --algorithm {name}`"
                    ),
                ));
            }
        };
        if *m.degree.get_ref() != 1 {
            return Err(region.error_at(
                &m.degree,
                "[mesh] degree: only 1 is available (the measured best default); remove the key or set 1",
            ));
        }
        let pw = if unscreened {
            0.0
        } else {
            *m.point_weight.get_ref()
        };
        if !(pw.is_finite() && pw >= 0.0) {
            return Err(
                region.error_at(&m.point_weight, "[mesh] point_weight must be a number ≥ 0")
            );
        }
        let resolution = match (&m.cell_size, &m.depth) {
            (Some(c), Some(_)) => {
                return Err(region.error_at(c, "[mesh] give either cell_size or depth, not both"))
            }
            (Some(c), None) => {
                let v = *c.get_ref();
                if !(v.is_finite() && v > 0.0) {
                    return Err(
                        region.error_at(c, "[mesh] cell_size must be a positive number of metres")
                    );
                }
                let tile = *region.file.tiling.tile_size.get_ref();
                let n = tile / v;
                if (n - n.round()).abs() > 1e-9 * n || n.round() < 4.0 {
                    return Err(region.error_at(
                        c,
                        format!(
                            "[mesh] cell_size {v} m must divide [tiling] tile_size {tile} m into at \
                             least 4 whole cells (tile borders lie on the grid); try {}",
                            tile / 2f64.powf(n.log2().round().max(2.0))
                        ),
                    ));
                }
                Resolution::CellSize(v)
            }
            (None, Some(d)) => {
                let v = *d.get_ref();
                if !(1..=20).contains(&v) {
                    return Err(region.error_at(d, "[mesh] depth must be between 1 and 20"));
                }
                Resolution::Depth(v)
            }
            (None, None) => Resolution::Auto,
        };
        let samples_per_node = *m.samples_per_node.get_ref();
        if !(samples_per_node.is_finite() && samples_per_node > 0.0) {
            return Err(region.error_at(&m.samples_per_node, "[mesh] samples_per_node must be > 0"));
        }
        let plane_tolerance = *m.plane_tolerance.get_ref();
        if !(plane_tolerance.is_finite() && plane_tolerance > 0.0) {
            return Err(region.error_at(
                &m.plane_tolerance,
                format!(
                    "[mesh] plane_tolerance must be a distance > 0 in metres (about 2.5 times \
                     the range noise; default {})",
                    crate::normals::DEFAULT_TOLERANCE
                ),
            ));
        }
        let count = |v: &toml::Spanned<usize>, least: usize, what: &str| -> Result<usize> {
            match *v.get_ref() {
                n if n >= least => Ok(n),
                _ => Err(region.error_at(v, format!("[mesh] {what}"))),
            }
        };
        let neighbours = count(
            &m.neighbours,
            3,
            "neighbours must be at least 3 (a plane needs three points; default 16)",
        )?;
        let parallel_tiles = count(
            &m.parallel_tiles,
            1,
            "parallel_tiles must be at least 1 (tiles meshed at once; default 2)",
        )?;
        let threads = match &m.threads {
            Some(t) => Some(count(
                t,
                1,
                "threads must be at least 1; remove it for all cores",
            )?),
            None => None,
        };
        if *m.iters.get_ref() == 0 {
            return Err(region.error_at(
                &m.iters,
                "[mesh] iters must be at least 1 (Gauss–Seidel sweeps per level; default 8)",
            ));
        }
        let trim = *m.trim.get_ref();
        if !(trim.is_finite() && trim >= 0.0) {
            return Err(region.error_at(
                &m.trim,
                "[mesh] trim must be a density ≥ 0 in points/m² (0: off)",
            ));
        }
        let outliers = match &m.outliers {
            Some(o) if !(o.get_ref().is_finite() && *o.get_ref() > 0.0) => {
                return Err(region.error_at(
                    o,
                    "[mesh] outliers must be a number of standard deviations > 0; remove it to keep every point",
                ))
            }
            o => o.as_ref().map(|o| *o.get_ref()),
        };
        Ok(MeshOptions {
            settings: Settings {
                resolution,
                poisson: crate::poisson::Params {
                    point_weight: pw,
                    samples_per_node,
                    iters: *m.iters.get_ref(),
                    ..Default::default()
                },
                k: neighbours,
                plane_tolerance,
                outlier_std: outliers,
                density: m.density,
                trim: (trim > 0.0).then_some(trim),
                min_island: m.min_island,
                bounds: None,
                clip: None,
                cube: None,
            },
            parallel_tiles,
            threads,
            proxy_budget: (*region.file.lod.method.get_ref()
                == crate::config::ProxyMethod::Extract)
                .then(|| *region.file.lod.triangles.get_ref()),
        })
    }
}

/// What the stage did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MeshSummary {
    /// Folder of the meshes.
    pub dir: String,
    /// Tiles solved now.
    pub meshed: usize,
    /// Tiles whose solve was reused.
    pub reused: usize,
    /// Tiles stitched now (the others' final meshes were reused).
    pub stitched: usize,
    /// Tiles with no surface (no usable points).
    pub empty: usize,
    /// Their keys.
    pub empty_tiles: Vec<String>,
    /// Solve time (s, summed over its steps) of each tile solved now.
    pub tile_seconds: std::collections::BTreeMap<String, f64>,
    /// Tiles whose solve failed (the others were finished).
    pub failed: Vec<String>,
    /// Why the first of them failed; the stage's result is then this error.
    #[serde(skip)]
    pub error: Option<Error>,
    /// Total faces.
    pub faces: usize,
    /// Finest cell size (m).
    pub cell_size: f64,
    /// Wall time (s): total, solve pass, stitch pass.
    pub seconds: f64,
    /// Wall time of the solve pass (s).
    pub solve_seconds: f64,
    /// Wall time of the stitch pass (s).
    pub stitch_seconds: f64,
    /// Time spent on the LOD proxies (`[lod] method = "extract"`), which the mesh stage makes
    /// while each tile's solution is in memory: their extraction and trimming (CPU-seconds
    /// summed over tiles, as `steps`) and their stitches (CPU-seconds summed over tiles).
    pub proxy_seconds: [f64; 2],
    /// Where the solve pass's time went, summed over the tiles solved now.
    pub steps: SolveSteps,
    /// Cold chunk files compressed after their tiles were solved, and the bytes that saved.
    pub chunks_compressed: usize,
    /// See `chunks_compressed`.
    pub chunk_bytes_saved: u64,
}

/// Seconds per step of the solve pass, summed over the tiles solved now (tiles solved side by
/// side add up, so the sum may exceed the pass's wall time).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct SolveSteps {
    /// Opening the chunk and moving its points into the grid frame.
    pub read: f64,
    /// kNN PCA normals and outlier removal.
    pub normals: f64,
    /// Octree and FEM system set-up.
    pub octree: f64,
    /// The multigrid solve.
    pub solve: f64,
    /// Marching cubes and the seam layer's samples.
    pub extract: f64,
    /// Density trimming.
    pub trim: f64,
    /// Compressing and writing the interior mesh and border.
    pub write: f64,
    /// The LOD proxy's coarser extraction, trimming and writing (`[lod] method = "extract"`).
    pub proxy: f64,
}

impl SolveSteps {
    /// All steps.
    pub fn total(&self) -> f64 {
        self.read
            + self.normals
            + self.octree
            + self.solve
            + self.extract
            + self.trim
            + self.write
            + self.proxy
    }

    fn add(&mut self, o: &SolveSteps) {
        self.read += o.read;
        self.normals += o.normals;
        self.octree += o.octree;
        self.solve += o.solve;
        self.extract += o.extract;
        self.trim += o.trim;
        self.write += o.write;
        self.proxy += o.proxy;
    }
}

/// Meshes every tile of the store: solves them, then stitches the seams. With `shard`, only
/// solves that shard's tiles (`citytile build --shard`); `citytile assemble` then stitches.
/// When tiles fail, the others are still solved and the summary's `error` is set (no stitch).
pub fn mesh_tiles(
    plan: &Plan,
    opts: &MeshOptions,
    shard: Option<Shard>,
    pb: &ProgressBar,
) -> Result<MeshSummary> {
    let t = std::time::Instant::now();
    let manifest = Manifest::load(&plan.manifest_path())
        .map_err(|e| Error::Resumable(format!("{e}; run `citytile ingest` first")))?;
    let dir = crate::build_dir::meshes_dir(plan);
    let parts = dir.join("parts");
    std::fs::create_dir_all(&parts).map_err(|e| Error::io(Io::Create, &parts, e))?;
    clean_temporaries(&dir, &parts, shard)?;
    let old = MeshIndex::read(plan).filter(|i| i.version == MESH_VERSION);
    let (world, settings, settings_text, proxy) = solve_settings(&manifest, plan, opts)?;
    if plan.grid.skirt < 16.0 * world.cell {
        tracing::warn!(
            skirt = plan.grid.skirt,
            cell = world.cell,
            "the skirt is narrower than 16 cells: seams stay crack-free, but the surface near \
             tile borders is less accurate; widen [tiling] skirt"
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads.unwrap_or_else(rayon::current_num_threads))
        .stack_size(crate::cloud::las::DECODER_STACK)
        .build()
        .map_err(|e| Error::Internal(format!("thread pool: {e}")))?;
    let pass = Pass {
        plan,
        rule: crate::classes::SurfaceRule::new(
            &manifest,
            &plan.classes,
            opts.settings.k,
            opts.settings.plane_tolerance,
        ),
        settings,
        settings_text,
        world,
        proxy,
        dir,
        parts,
    };
    let mut summary = MeshSummary {
        dir: pass.dir.display().to_string(),
        cell_size: world.cell,
        ..MeshSummary::default()
    };

    // Pass 1: solve.
    let t1 = std::time::Instant::now();
    let mine: Vec<&TileEntry> = manifest
        .tiles
        .iter()
        .filter(|t| shard.is_none_or(|sh| sh.owns(t.key)))
        .collect();
    pb.set_length(mine.len() as u64);
    pb.set_position(0);
    pb.set_message("solving tiles");
    // `parallel_tiles` tiles at a time, each using the whole pool inside.
    let solved: Vec<Result<Solved>> = pool.install(|| {
        mine.chunks(opts.parallel_tiles)
            .flat_map(|group| {
                group
                    .par_iter()
                    .map(|e| {
                        let r = pass.solve(e);
                        pb.inc(1);
                        r
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    });
    let (solves, failed) = tally_solves(&mine, solved, &mut summary);
    // Solved tiles' chunks are cold until their points or the settings change.
    let tiles_dir = plan.chunks_dir();
    let saved: Vec<u64> = pool.install(|| {
        solves
            .par_iter()
            .map(|(e, _)| {
                let p = tiles_dir.join(&e.file);
                tiling::chunk::compress_cold(&p).map_err(|err| Error::io(Io::Compress, &p, err))
            })
            .collect::<Result<_>>()
    })?;
    summary.chunks_compressed = saved.iter().filter(|&&b| b > 0).count();
    summary.chunk_bytes_saved = saved.iter().sum();
    summary.solve_seconds = t1.elapsed().as_secs_f64();
    summary.failed = failed.iter().map(|(k, _)| k.to_string()).collect();
    if let Some((key, e)) = failed.into_iter().next() {
        summary.error = Some(failure(key, e, &summary.failed));
    }
    if summary.error.is_some() || shard.is_some() {
        summary.seconds = t.elapsed().as_secs_f64();
        return Ok(summary);
    }

    // Pass 2: stitch.
    let t2 = std::time::Instant::now();
    pb.set_length(solves.len() as u64);
    pb.set_position(0);
    pb.set_message("stitching seams");
    if proxy.is_some() {
        let d = pass.dir.join(PROXY);
        std::fs::create_dir_all(&d).map_err(|e| Error::io(Io::Create, &d, e))?;
        remove_stale_temporaries(&d)?;
    }
    let stitch = Stitch {
        by_key: solves.iter().map(|(e, d)| (e.key, d)).collect(),
        old,
        min_piece: pass.settings.min_island.max(9),
        proxy_seconds: std::sync::Mutex::new(0.0f64),
    };
    let stitched: Vec<Result<(MeshEntry, bool)>> = pool.install(|| {
        solves
            .par_iter()
            .map(|(entry, digest)| {
                let r = pass.stitch(&stitch, entry, digest);
                pb.inc(1);
                r
            })
            .collect()
    });
    let mut tiles = Vec::with_capacity(stitched.len());
    for r in stitched {
        let (e, reused) = r?;
        if !reused {
            summary.stitched += 1;
        }
        summary.faces += e.faces;
        tiles.push(e);
    }
    summary.stitch_seconds = t2.elapsed().as_secs_f64();
    summary.proxy_seconds = [
        summary.steps.proxy,
        stitch.proxy_seconds.into_inner().expect("not poisoned"),
    ];
    pass.write_index(tiles)?;
    if summary.empty > 0 {
        tracing::warn!(
            tiles = summary.empty,
            "tiles without a surface (no usable points, or none in their core)"
        );
    }
    summary.seconds = t.elapsed().as_secs_f64();
    Ok(summary)
}

/// A solve's outcome: `None` for a tile without a surface, else its digest, whether it was
/// reused, and the time of its steps.
type Solved = Option<(String, bool, SolveSteps)>;

/// Removes the temporaries a killed run left. A shard shares `parts/` with the other shards,
/// so it sweeps only its own tiles' files.
fn clean_temporaries(dir: &Path, parts: &Path, shard: Option<Shard>) -> Result<()> {
    match shard {
        None => {
            remove_stale_temporaries(dir)?;
            remove_stale_temporaries(parts)
        }
        Some(sh) => tiling::atomic::remove_temporaries_of(parts, |name| {
            name.split('.')
                .next()
                .and_then(|k| k.parse::<TileKey>().ok())
                .is_some_and(|k| sh.owns(k))
        })
        .map(|_| ())
        .map_err(|e| Error::io(Io::CleanTemporaries, parts, e)),
    }
}

/// Tiles whose solve failed, with the error.
type Failed = Vec<(TileKey, Error)>;

/// The solves counted into `summary`: the tiles with a surface and their digests, and the
/// tiles that failed (the others are finished first, so a re-run has only those to do).
fn tally_solves<'a>(
    mine: &[&'a TileEntry],
    solved: Vec<Result<Solved>>,
    summary: &mut MeshSummary,
) -> (Vec<(&'a TileEntry, String)>, Failed) {
    let mut solves = Vec::new();
    let mut failed = Vec::new();
    for (entry, r) in mine.iter().zip(solved) {
        match r {
            Ok(Some((digest, reused, steps))) => {
                if reused {
                    summary.reused += 1;
                } else {
                    summary.meshed += 1;
                    summary
                        .tile_seconds
                        .insert(entry.key.to_string(), steps.total());
                }
                summary.steps.add(&steps);
                solves.push((*entry, digest));
            }
            Ok(None) => {
                summary.empty += 1;
                summary.empty_tiles.push(entry.key.to_string());
            }
            Err(e) => failed.push((entry.key, e)),
        }
    }
    (solves, failed)
}

/// The error of a solve pass in which tile `key` failed with `e` (and `all` failed in all),
/// of `e`'s kind.
fn failure(key: TileKey, e: Error, all: &[String]) -> Error {
    let others = match all.len() {
        0 | 1 => String::new(),
        n => format!(" and {} other tile(s): {}", n - 1, all[1..].join(", ")),
    };
    let msg = format!("tile {key} failed{others}; the rest are solved: {e}");
    match e {
        Error::Input(_) => Error::Input(msg),
        Error::Resumable(_) => Error::Resumable(msg),
        Error::Internal(_) => Error::Internal(msg),
    }
}

/// What both passes read.
struct Pass<'a> {
    plan: &'a Plan,
    rule: crate::classes::SurfaceRule,
    settings: Settings,
    /// The settings as text (part of every solve's digest).
    settings_text: String,
    world: WorldGrid,
    /// With `[lod] method = "extract"`: the proxies' grid, `2^k` times coarser.
    proxy: Option<u32>,
    /// `meshes/`.
    dir: std::path::PathBuf,
    /// `meshes/parts/`.
    parts: std::path::PathBuf,
}

/// What the stitch pass shares between tiles.
struct Stitch<'a> {
    /// Each solved tile's solve digest.
    by_key: std::collections::BTreeMap<TileKey, &'a String>,
    /// The last build's index, for reuse.
    old: Option<MeshIndex>,
    /// Pieces with fewer faces are dropped.
    min_piece: usize,
    /// Time spent stitching proxies (s, summed over threads).
    proxy_seconds: std::sync::Mutex<f64>,
}

impl Pass<'_> {
    /// Solves one tile, or reuses its parts when its points and the settings are unchanged.
    fn solve(&self, entry: &TileEntry) -> Result<Solved> {
        let parts = &self.parts;
        let digest = solve_digest(entry, &self.settings_text);
        let border_path = parts.join(format!("{}.border", entry.key));
        // A tile without a surface leaves `<key>.empty` holding its digest.
        let empty_path = parts.join(format!("{}.empty", entry.key));
        if std::fs::read(&empty_path).is_ok_and(|d| d == digest.as_bytes()) {
            return Ok(None);
        }
        let proxy_border = |k: u32| {
            read_border(&parts.join(format!("{}.{PROXY}.border", entry.key)))
                .ok()
                .filter(|b| b.digest == proxy_digest(&digest, k))
        };
        let reused = reusable(read_border(&border_path).ok().as_ref(), &digest, |_| {
            parts
                .join(format!("{}.{INTERMEDIATE_EXT}", entry.key))
                .exists()
                && self.proxy.is_none_or(|k| {
                    proxy_border(k).is_some()
                        && parts
                            .join(format!("{}.{PROXY}.{INTERMEDIATE_EXT}", entry.key))
                            .exists()
                })
        });
        if reused {
            return Ok(Some((digest, true, SolveSteps::default())));
        }
        let solved = solve_one(
            self.plan,
            &self.plan.chunk_path(&entry.file),
            &self.settings,
            &self.rule,
            &self.world,
            self.proxy,
            parts,
            &digest,
        )?;
        if solved.is_none() {
            tiling::atomic::write_atomic(&empty_path, digest.as_bytes())
                .map_err(|e| Error::io(Io::Write, &empty_path, e))?;
        } else if empty_path.exists() {
            std::fs::remove_file(&empty_path).map_err(|e| Error::io(Io::Remove, &empty_path, e))?;
        }
        Ok(solved.map(|steps| (digest, false, steps)))
    }

    /// Stitches one solved tile with its neighbours (and its proxy), or reuses the last
    /// build's mesh when the solves it reads are unchanged; whether it was reused.
    fn stitch(
        &self,
        s: &Stitch,
        entry: &TileEntry,
        solve_digest: &String,
    ) -> Result<(MeshEntry, bool)> {
        let dir = &self.dir;
        let neighbours: Vec<TileKey> = neighbour_keys(entry.key)
            .filter(|k| s.by_key.contains_key(k))
            .collect();
        let digest = stitch_digest(
            solve_digest,
            neighbours.iter().map(|k| (*k, s.by_key[k].as_str())),
            self.proxy,
        );
        let file = format!("{}.{INTERMEDIATE_EXT}", entry.key);
        let path = dir.join(&file);
        let prev = s
            .old
            .as_ref()
            .and_then(|o| o.tiles.iter().find(|e| e.key == entry.key.to_string()));
        let complete = |prev: &MeshEntry| {
            prev.solve_digest == *solve_digest
                && path.exists()
                && prev
                    .proxy
                    .as_ref()
                    .is_none_or(|(f, _)| dir.join(f).exists())
        };
        reuse_or_make(prev, &digest, complete, || {
            let stitch = |part: &str, out: &Path| {
                stitch_one(
                    self.plan,
                    &self.world,
                    &self.parts,
                    part,
                    entry.key,
                    &neighbours,
                    s.min_piece,
                    out,
                )
            };
            let (faces, vertices) = stitch("", &path)?;
            let proxy = match self.proxy {
                None => None,
                Some(_) => {
                    let t = std::time::Instant::now();
                    let file = format!("{PROXY}/{}.{INTERMEDIATE_EXT}", entry.key);
                    let (faces, _) = stitch(&format!(".{PROXY}"), &dir.join(&file))?;
                    *s.proxy_seconds.lock().expect("not poisoned") += t.elapsed().as_secs_f64();
                    Some((file, faces))
                }
            };
            Ok(MeshEntry {
                key: entry.key.to_string(),
                file,
                digest: digest.clone(),
                solve_digest: solve_digest.clone(),
                faces,
                vertices,
                points: entry.count as usize,
                proxy,
            })
        })
    }

    /// Writes `meshes/index.json` (when it changed) and removes the meshes of tiles no longer
    /// in it, and plain `.ply` files of older versions.
    fn write_index(&self, tiles: Vec<MeshEntry>) -> Result<()> {
        let dir = &self.dir;
        let index = MeshIndex {
            version: MESH_VERSION,
            cell_size: self.world.cell,
            anchor: self.world.anchor,
            z_range: self.world.z,
            settings: digest(&self.settings_text),
            tiles,
        };
        let index_path = crate::build_dir::mesh_index_path(self.plan);
        let bytes = serde_json::to_vec_pretty(&index).expect("json");
        tiling::atomic::write_if_changed(&index_path, &bytes)
            .map_err(|e| Error::io(Io::Write, &index_path, e))?;
        let keep: std::collections::HashSet<String> =
            index.tiles.iter().map(|e| e.file.clone()).collect();
        crate::build_dir::remove_stale(dir, INTERMEDIATE_EXT, &keep)?;
        crate::build_dir::remove_stale(dir, "ply", &keep)?;
        let proxy_dir = dir.join(PROXY);
        if proxy_dir.exists() {
            let keep: std::collections::HashSet<String> = index
                .tiles
                .iter()
                .filter_map(|e| e.proxy.as_ref())
                .filter_map(|(f, _)| f.strip_prefix(&format!("{PROXY}/")).map(str::to_string))
                .collect();
            crate::build_dir::remove_stale(&proxy_dir, INTERMEDIATE_EXT, &keep)?;
        }
        crate::build_dir::remove_stale(&self.parts, "ply", &keep)
    }
}

/// The world grid and the settings every tile is solved with, and their text (part of each
/// solve's digest).
fn solve_settings(
    manifest: &Manifest,
    plan: &Plan,
    opts: &MeshOptions,
) -> Result<(WorldGrid, Settings, String, Option<u32>)> {
    let world = world_grid(manifest, plan, &opts.settings)?;
    let mut settings = opts.settings.clone();
    settings.resolution = Resolution::CellSize(world.cell);
    settings.poisson.coarsen = false;
    settings.clip = None;
    // Each tile solves over its own points' height range (see `solve_one`), so the screening
    // cube comes from the region: 1.1 × the largest of the tile-with-skirt's width and the
    // region's height range, what one tile solved over the whole range would use.
    let width = plan.grid.tile_size + 2.0 * plan.grid.skirt;
    settings.cube = Some(1.1 * width.max(world.z[1] - world.z[0]));
    // The region's z range enters through the cube only (a power of two once the cell is
    // applied), so heights beyond it re-solve only the tiles they fall in.
    let proxy = match opts.proxy_budget {
        None => None,
        Some(budget) => Some(
            proxy_levels(plan.grid.tile_size, world.cell, budget).ok_or_else(|| {
                Error::input(
                    &plan.region_path,
                    format!(
                        "[lod] method = \"extract\" needs a tile of at least 8 cells, an even \
                         number ([tiling] tile_size {} m at {} m cells); use method = \"simplify\"",
                        plan.grid.tile_size, world.cell
                    ),
                )
            })?,
        ),
    };
    // Not the proxy: turning `[lod] method = "extract"` off keeps every solve.
    let rule = crate::classes::SurfaceRule::new(
        manifest,
        &plan.classes,
        opts.settings.k,
        opts.settings.plane_tolerance,
    );
    let text = format!(
        "{MESH_VERSION} {settings:?} cell {} anchor {:?} {} unclassified {:?}",
        world.cell,
        world.anchor,
        plan.classes.digest_text(),
        rule.unclassified_paths(manifest)
    );
    Ok((world, settings, text, proxy))
}

/// The grid of the tiles' LOD proxies (`[lod] method = "extract"`): `k` levels above the
/// region's cell, the fewest for which a proxy of flat ground alone (two triangles a cell)
/// would fill at most a third of `budget`. City tiles have walls, roofs and trees besides (the
/// Montpellier fixture's have 4.7 times the faces of flat ground), so proxies land near the
/// budget. The tile stays a whole number of at least 4 proxy cells; `None` when even `k = 1`
/// does not.
pub fn proxy_levels(tile: f64, cell: f64, budget: usize) -> Option<u32> {
    let n = (tile / cell).round() as u64;
    let fits = |k: u32| n.is_multiple_of(1 << k) && n >> k >= 4;
    let mut best = None;
    for k in 1..=12 {
        if !fits(k) {
            break;
        }
        best = Some(k);
        if 6 * (n >> k) * (n >> k) <= budget as u64 {
            break;
        }
    }
    best
}

/// The digest a tile's solve is keyed by: its points and the solve settings' text
/// ([`settings_text`]).
pub fn solve_digest(entry: &TileEntry, settings_text: &str) -> String {
    // The points, not the chunk file: source indices shift when unrelated files come or go.
    let points = if entry.points.is_empty() {
        &entry.digest
    } else {
        &entry.points
    };
    digest(&format!("{points} {settings_text}"))
}

/// The digest a tile's stitch is keyed by: its solve's, its neighbours' (those with a
/// surface, with their keys) and the proxy levels.
pub fn stitch_digest<'a>(
    solve_digest: &str,
    neighbours: impl Iterator<Item = (TileKey, &'a str)>,
    proxy: Option<u32>,
) -> String {
    let mut text = format!("{MESH_VERSION} {solve_digest}");
    for (k, d) in neighbours {
        text.push_str(&format!(" {k}:{d}"));
    }
    if let Some(k) = proxy {
        text.push_str(&format!(" proxy {k}"));
    }
    digest(&text)
}

/// The text of the solve settings a build with `opts` would use on the store of `manifest`
/// (part of every solve's digest), and the proxy levels.
pub fn settings_text(
    manifest: &Manifest,
    plan: &Plan,
    opts: &MeshOptions,
) -> Result<(String, Option<u32>)> {
    let (_, _, text, proxy) = solve_settings(manifest, plan, opts)?;
    Ok((text, proxy))
}

/// Digest of the solve settings a build with `opts` would use on the store of `manifest`
/// (`meshes/index.json` records the last build's, so `plan` can tell when they changed).
pub fn settings_digest(manifest: &Manifest, plan: &Plan, opts: &MeshOptions) -> Result<String> {
    let (_, _, text, _) = solve_settings(manifest, plan, opts)?;
    Ok(digest(&text))
}

/// The eight tiles around `k`.
pub fn neighbour_keys(k: TileKey) -> impl Iterator<Item = TileKey> {
    (-1..=1).flat_map(move |dj| {
        (-1..=1)
            .filter(move |&di| di != 0 || dj != 0)
            .map(move |di| TileKey {
                i: k.i + di,
                j: k.j + dj,
            })
    })
}

/// The region's grid: the cell from `[mesh]` (or the density), the tiling grid's origin as
/// index 0, and the stored points' z range rounded out to 16 m (so small changes in the data
/// keep every tile's grid, and its solve, as it was).
pub(crate) fn world_grid(
    manifest: &Manifest,
    plan: &Plan,
    settings: &Settings,
) -> Result<WorldGrid> {
    let tile = plan.grid.tile_size;
    let cell = match settings.resolution {
        Resolution::CellSize(c) => {
            let n = tile / c;
            if (n - n.round()).abs() > 1e-9 * n || n.round() < 4.0 {
                return Err(Error::input(
                    &plan.region_path,
                    format!(
                        "[mesh] cell_size {c} m does not divide [tiling] tile_size {tile} m into \
                         at least 4 whole cells (tile borders must lie on the grid); try {}",
                        tile / 2f64.powf((tile / c).log2().round().max(2.0))
                    ),
                ));
            }
            tile / n.round()
        }
        // In a build, depth d means a tile core 2^d cells wide.
        Resolution::Depth(d) => tile / f64::from(1u32 << d.clamp(2, 20)),
        Resolution::Auto => region_cell(manifest, plan, settings.poisson.samples_per_node),
    };
    let (mut zlo, mut zhi) = (f64::INFINITY, f64::NEG_INFINITY);
    for t in manifest.tiles.iter().filter(|t| t.count > 0) {
        zlo = zlo.min(t.bounds.min[2]);
        zhi = zhi.max(t.bounds.max[2]);
    }
    if !(zlo.is_finite() && zhi.is_finite()) {
        (zlo, zhi) = (0.0, 1.0);
    }
    Ok(WorldGrid {
        cell,
        anchor: [plan.grid.origin[0], plan.grid.origin[1], 0.0],
        z: height_range(zlo, zhi),
    })
}

/// Room a tile's solve column leaves under its lowest point, max(16 cells, 4 m), on top of the
/// solver's pad, so the surface closes before the floor. Measured on the synthetic city of
/// `tests/seams.rs` (0.3125 m cells, 2.8 m solver pad): with no extra room the unscreened
/// solve's surface reached the floor near the region's corners (12 boundary edges), with 4 m
/// it did not.
fn floor_margin(cell: f64) -> f64 {
    (16.0 * cell).max(4.0)
}

/// The region's height range, rounded out to multiples of 16 m (at least 16 m tall) so its
/// frame stays when heights change a little.
fn height_range(zlo: f64, zhi: f64) -> [f64; 2] {
    let q = 16.0;
    let lo = (zlo / q).floor() * q;
    [lo, ((zhi / q).ceil() * q).max(lo + q)]
}

/// The region-wide cell size when `[mesh]` gives none: from the median tile density (points
/// per m² of core-plus-skirt), `sqrt(samples_per_node / density)`, rounded to a power of two of
/// metres when that divides the tile size (else to the tile size over a power of two), so
/// every tile and every re-run shares one grid.
fn region_cell(manifest: &Manifest, plan: &Plan, spn: f32) -> f64 {
    let tile = plan.grid.tile_size;
    let mut dens: Vec<f64> = manifest
        .tiles
        .iter()
        .filter(|t| t.count > 0)
        .map(|t| {
            let b = plan.grid.skirt_bounds(t.key);
            t.count as f64 / ((b.max[0] - b.min[0]) * (b.max[1] - b.min[1])).max(1e-9)
        })
        .collect();
    let c = if dens.is_empty() {
        1.0
    } else {
        dens.sort_by(f64::total_cmp);
        (f64::from(spn) / dens[dens.len() / 2]).sqrt()
    };
    let pow2 = 2f64.powf(c.log2().round()).clamp(1.0 / 64.0, 64.0);
    let n = tile / pow2;
    if (n - n.round()).abs() < 1e-9 * n && n.round() >= 4.0 {
        pow2
    } else {
        tile / 2f64.powf((tile / c).log2().round().max(2.0))
    }
}

fn read_border(path: &Path) -> std::io::Result<Border> {
    let bytes = std::fs::read(path)?;
    Border::decode(&bytes).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}

/// Solves one chunk file into `parts/<key>.ply.zst` (interior, frame coordinates) and
/// `parts/<key>.border`; `None` when the tile has no usable points, or none in its core.
#[allow(clippy::too_many_arguments)]
fn solve_one(
    plan: &Plan,
    chunk_path: &Path,
    settings: &Settings,
    rule: &crate::classes::SurfaceRule,
    world: &WorldGrid,
    proxy: Option<u32>,
    parts: &Path,
    digest: &str,
) -> Result<Option<SolveSteps>> {
    let t0 = std::time::Instant::now();
    let chunk = ChunkFile::open(chunk_path).map_err(|e| Error::io(Io::Open, chunk_path, e))?;
    let key = chunk.key();
    let a = world.anchor;
    let surface = rule.mask(&chunk);
    let points: Vec<[f64; 3]> = chunk
        .records()
        .iter()
        .zip(&surface)
        .filter(|(_, &s)| s)
        .map(|(r, _)| {
            let w = chunk.world(r);
            [w[0] - a[0], w[1] - a[1], w[2] - a[2]]
        })
        .collect();
    let normals: Option<Vec<[f32; 3]>> = chunk.normals().map(|n| {
        n.iter()
            .zip(&surface)
            .filter(|(_, &s)| s)
            .map(|(n, _)| *n)
            .collect()
    });
    tracing::debug!(tile = %key, stored = surface.len(), surface = points.len(), "surface points");
    // A tile whose core holds no point has only its neighbours' skirt points: their surface
    // is the neighbours' to make, and anything here would be invented.
    let cb = plan.grid.core_bounds(key);
    let in_core = |p: &[f64; 3]| {
        let (x, y) = (p[0] + a[0], p[1] + a[1]);
        x >= cb.min[0] && x <= cb.max[0] && y >= cb.min[1] && y <= cb.max[1]
    };
    if !points.iter().any(in_core) {
        return Ok(None);
    }
    // The tile with its skirt; in z its own points' range with room below (the solver pads
    // and snaps it to the grid). A tile's height range need not match its neighbours': the
    // stitch averages a border node over the tiles that have it (see `crate::seams`), and
    // the points near a border, which the surface there passes among, lie in both tiles'
    // chunks.
    let (zlo, zhi) = points
        .iter()
        .map(|p| p[2])
        .filter(|z| z.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), z| {
            (l.min(z), h.max(z))
        });
    let z = [zlo - floor_margin(world.cell), zhi];
    let sb = plan.grid.skirt_bounds(key);
    let mut s = settings.clone();
    s.bounds = Some((
        [sb.min[0] - a[0], sb.min[1] - a[1], z[0] - a[2]],
        [sb.max[0] - a[0], sb.max[1] - a[1], z[1] - a[2]],
    ));
    let core = world.core(plan, key);
    let proxy_core = proxy.map(|k| (k, world.coarser(k).core(plan, key)));
    let read = t0.elapsed().as_secs_f64();
    let Some((solve, report)) = reconstruct::reconstruct_tile(
        &points,
        normals.as_deref(),
        &s,
        &core,
        proxy_core.as_ref().map(|(k, c)| (*k, c)),
    )
    .map_err(|e| Error::input(chunk_path, e))?
    else {
        return Ok(None);
    };
    tracing::debug!(tile = %key, faces = report.faces, seconds = ?report.seconds, "solved");
    let t3 = std::time::Instant::now();
    // The proxy's files first: the main border, written last, is what marks the solve done.
    let mut proxy_write = 0.0;
    if let (Some(mut coarse), Some(k)) = (solve.coarse, proxy) {
        coarse.border.digest = proxy_digest(digest, k);
        write_part(parts, &format!("{key}.{PROXY}"), &coarse)?;
        proxy_write = t3.elapsed().as_secs_f64();
    }
    let mut solved = solve.solved;
    solved.border.digest = digest.to_string();
    write_part(parts, &key.to_string(), &solved)?;
    let sv = report.solver.seconds;
    Ok(Some(SolveSteps {
        read,
        normals: report.seconds[0],
        octree: sv[0],
        solve: sv[1],
        extract: (report.seconds[1] - sv[0] - sv[1]).max(0.0),
        trim: report.seconds[2],
        write: t3.elapsed().as_secs_f64() - proxy_write,
        proxy: report.coarse_seconds + proxy_write,
    }))
}

impl Recorded for Border {
    fn digest(&self) -> &str {
        &self.digest
    }
}

/// A proxy border's digest: its solve's, and the levels it lies above the tile's grid.
fn proxy_digest(solve: &str, k: u32) -> String {
    format!("{solve} proxy {k}")
}

/// The name part of a tile's LOD proxy files (`parts/<key>.proxy.*`, `proxies/<key>.*`).
const PROXY: &str = "proxy";

/// Writes `parts/<stem>.ply.zst` (the interior, grid frame) and `parts/<stem>.border`.
fn write_part(parts: &Path, stem: &str, solved: &seams::Solved) -> Result<()> {
    let mesh_path = parts.join(format!("{stem}.{INTERMEDIATE_EXT}"));
    write_intermediate(
        &mesh_path,
        &solved.interior,
        "citytile interior (grid frame)",
    )?;
    let bytes = solved.border.encode().map_err(Error::Internal)?;
    let border_path = parts.join(format!("{stem}.border"));
    tiling::atomic::write_atomic(&border_path, &bytes)
        .map_err(|e| Error::io(Io::Write, &border_path, e))
}

/// Stitches one tile with its neighbours' borders into `out` (world coordinates); returns
/// (faces, vertices). `part` picks the files: `""` the tile's, `".proxy"` its LOD proxy's.
#[allow(clippy::too_many_arguments)]
fn stitch_one(
    plan: &Plan,
    world: &WorldGrid,
    parts: &Path,
    part: &str,
    key: TileKey,
    neighbours: &[TileKey],
    min_piece: usize,
    out: &Path,
) -> Result<(usize, usize)> {
    let load = |k: TileKey| -> Result<Border> {
        let p = parts.join(format!("{k}{part}.border"));
        read_border(&p).map_err(|e| {
            Error::Resumable(format!(
                "{}: {e}; run the build again (the solve pass rewrites it)",
                p.display()
            ))
        })
    };
    let own = load(key)?;
    let nb: Vec<Border> = neighbours.iter().map(|&k| load(k)).collect::<Result<_>>()?;
    let mesh_path = parts.join(format!("{key}{part}.{INTERMEDIATE_EXT}"));
    let interior = std::fs::File::open(&mesh_path)
        .and_then(ply::read)
        .map_err(|e| {
            Error::Resumable(format!("{}: {e}; run the build again", mesh_path.display()))
        })?;
    let mut mesh = seams::stitch(interior, &own, &nb, min_piece)
        .map_err(|e| Error::Resumable(format!("tile {key}: {e}")))?;
    let a = world.anchor;
    for v in &mut mesh.vertices {
        *v = [v[0] + a[0], v[1] + a[1], v[2] + a[2]];
    }
    let comment = format!(
        "citytile {} tile {key} of {}",
        env!("CARGO_PKG_VERSION"),
        plan.name
    );
    write_intermediate(out, &mesh, &comment)?;
    Ok((mesh.faces.len(), mesh.vertices.len()))
}

#[cfg(test)]
mod tests {
    use super::proxy_levels;

    /// The fewest levels at which flat ground fills a third of the budget, the tile staying a
    /// whole number of at least 4 proxy cells.
    #[test]
    fn proxy_levels_follow_the_budget_and_the_grid() {
        // 100 m tiles at 0.25 m: 400 cells; 200² · 6 = 240k > 131k, 100² · 6 = 60k ≤ 131k.
        assert_eq!(proxy_levels(100.0, 0.25, 131_072), Some(2));
        // 50 m tiles: 200 cells; 100² · 6 = 60k.
        assert_eq!(proxy_levels(50.0, 0.25, 131_072), Some(1));
        // A small budget goes as far as the grid allows: 400 = 25 · 16, so 4 levels at most.
        assert_eq!(proxy_levels(100.0, 0.25, 1024), Some(4));
        // 12 cells: 6 proxy cells at one level, 3 (too few) at two.
        assert_eq!(proxy_levels(12.0, 1.0, 16), Some(1));
        // An odd number of cells, or fewer than 8, has no coarser grid.
        assert_eq!(proxy_levels(9.0, 1.0, 131_072), None);
        assert_eq!(proxy_levels(6.0, 1.0, 131_072), None);
    }
}
