//! `citytile plan`'s forecast: what a build would redo now, tile by tile, and why, by the
//! rules the stages reuse by (the sources' fingerprints and header extents, and the digests
//! the mesh stage keys its solves and stitches by), without reading points.

use crate::config::Region;
use crate::error::Result;
use crate::plan::Plan;
use crate::stages::mesh::{
    neighbour_keys, settings_text, solve_digest, stitch_digest, MeshOptions,
};
use serde::Serialize;
use std::collections::BTreeMap;
use tiling::{Bounds2, Bounds3, Manifest, TileKey};

/// Per tile to redo: `solve` or `stitch`, and why.
type Redo = BTreeMap<TileKey, (&'static str, String)>;

/// What a build would redo now, tile by tile, and why (`citytile plan`).
#[derive(Clone, Debug, Serialize)]
pub struct Forecast {
    /// `read` or `up to date`, with the reasons.
    pub ingest: String,
    /// Source files that changed since the store was made: `path (new|modified|removed)`.
    pub changed_sources: Vec<String>,
    /// Tiles to solve again.
    pub solve: usize,
    /// Tiles to stitch again only (a neighbour is solved again).
    pub stitch: usize,
    /// Tiles reused as they are.
    pub reuse: usize,
    /// Per tile: `key`, `redo` (`solve`, `stitch` or `none`) and `why`.
    pub tiles: Vec<TileForecast>,
}

/// One tile of a [`Forecast`].
#[derive(Clone, Debug, Serialize)]
pub struct TileForecast {
    /// Tile key.
    pub key: String,
    /// `solve`, `stitch` or `none`.
    pub redo: &'static str,
    /// Why.
    pub why: String,
}

impl Forecast {
    /// The forecast as `citytile plan` prints it below the plan: what a build would redo, the
    /// changed sources, and the first 20 tiles to redo with why.
    pub fn render_text(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "rebuild  ingest {}; {} tile(s) to solve, {} to stitch only, {} reused",
            self.ingest, self.solve, self.stitch, self.reuse
        );
        for s in &self.changed_sources {
            let _ = writeln!(out, "         changed: {s}");
        }
        let redo: Vec<_> = self.tiles.iter().filter(|t| t.redo != "none").collect();
        for t in redo.iter().take(20) {
            let _ = writeln!(out, "         {} {}: {}", t.redo, t.key, t.why);
        }
        if redo.len() > 20 {
            let _ = writeln!(
                out,
                "         … and {} more (--json lists every tile)",
                redo.len() - 20
            );
        }
        out
    }
}

/// Predicts what `citytile build` would redo (see [`Forecast`]).
pub fn forecast(region: &Region, plan: &Plan) -> Result<Forecast> {
    let keys: Vec<TileKey> = plan.tiles.keys().to_vec();
    let manifest = Manifest::load(&plan.manifest_path()).ok();
    let (ingest, changed, mut redo) = source_changes(plan, manifest.as_ref(), &keys)?;
    mesh_changes(region, plan, manifest.as_ref(), &keys, &mut redo)?;
    let tiles: Vec<TileForecast> = keys
        .iter()
        .map(|k| {
            let (redo, why) = redo
                .get(k)
                .cloned()
                .unwrap_or(("none", "unchanged".to_string()));
            TileForecast {
                key: k.to_string(),
                redo,
                why,
            }
        })
        .collect();
    let count = |r: &str| tiles.iter().filter(|t| t.redo == r).count();
    Ok(Forecast {
        ingest,
        changed_sources: changed,
        solve: count("solve"),
        stitch: count("stitch"),
        reuse: count("none"),
        tiles,
    })
}

/// Every tile to solve, for `why`.
fn all(keys: &[TileKey], why: &str) -> Redo {
    keys.iter()
        .map(|k| (*k, ("solve", why.to_string())))
        .collect()
}

/// What ingest would do and the tiles the changed sources touch: the ingest line, the
/// changed files, and the tiles to solve.
fn source_changes(
    plan: &Plan,
    manifest: Option<&Manifest>,
    keys: &[TileKey],
) -> Result<(String, Vec<String>, Redo)> {
    // Digests only against an existing store: a first `plan` reads headers only.
    let prints = match manifest {
        Some(_) => plan.source_digests()?,
        None => Vec::new(),
    };
    let mut changed = Vec::new();
    // The xy extents whose tiles a changed source touches (header extents for new files).
    let mut touched: Vec<Option<Bounds2>> = Vec::new();
    let xy = |b: &Option<Bounds3>| {
        b.filter(|b| b.min.iter().chain(&b.max).all(|v| v.is_finite()))
            .map(|b| Bounds2 {
                min: [b.min[0], b.min[1]],
                max: [b.max[0], b.max[1]],
            })
    };
    let (ingest, redo) = match manifest {
        None => (
            "read: no chunk store yet".to_string(),
            all(keys, "first build"),
        ),
        Some(m) if m.inputs == plan.inputs_digest(&prints) => (
            "up to date: sources, region and grid unchanged".to_string(),
            BTreeMap::new(),
        ),
        Some(m) => {
            for (s, f) in plan.sources.iter().zip(&prints) {
                match m.sources.iter().find(|o| o.path == s.rel) {
                    None => {
                        changed.push(format!("{} (new)", s.rel));
                        touched.push(xy(&s.bounds));
                    }
                    Some(o) if o.digest != *f || o.crs != s.crs => {
                        changed.push(format!("{} (modified)", s.rel));
                        touched.push(xy(&s.bounds));
                        if o.points_kept > 0 {
                            touched.push(o.bounds);
                        }
                    }
                    Some(_) => {}
                }
            }
            for o in &m.sources {
                if !plan.sources.iter().any(|s| s.rel == o.path) {
                    changed.push(format!("{} (removed)", o.path));
                    if o.points_kept > 0 {
                        touched.push(o.bounds);
                    }
                }
            }
            let grid_same = m.grid == plan.grid && m.crs == plan.crs;
            if !grid_same || changed.is_empty() || touched.iter().any(Option::is_none) {
                let why = if !grid_same {
                    "the grid or CRS changed"
                } else if changed.is_empty() {
                    "the region or the sources' reading settings changed"
                } else {
                    "a changed source's header has no extent"
                };
                (format!("read: {why}"), all(keys, why))
            } else {
                let mut r = BTreeMap::new();
                for k in keys {
                    let b = plan.grid.skirt_bounds(*k);
                    let overlaps = |t: &Bounds2| {
                        t.min[0] <= b.max[0]
                            && t.max[0] >= b.min[0]
                            && t.min[1] <= b.max[1]
                            && t.max[1] >= b.min[1]
                    };
                    if touched.iter().flatten().any(overlaps) {
                        r.insert(*k, ("solve", "a source over it changed".to_string()));
                    }
                }
                (format!("read: {} source file(s) changed", changed.len()), r)
            }
        }
    };
    Ok((ingest, changed, redo))
}

/// The tiles the mesh stage would solve or stitch again beyond `redo`'s: all when the solve
/// settings changed, a tile whose points' digest is not its mesh's, the neighbours of a tile
/// solved again, and a tile whose stitch digest changed.
fn mesh_changes(
    region: &Region,
    plan: &Plan,
    manifest: Option<&Manifest>,
    keys: &[TileKey],
    redo: &mut Redo,
) -> Result<()> {
    // Settings and each tile's digests, by the rule the mesh stage reuses by.
    let index = crate::build_dir::MeshIndex::read(plan);
    let mut seams = None;
    match (manifest, &index) {
        (Some(m), Some(i)) => {
            let opts = MeshOptions::from_region(region)?;
            let (text, proxy) = settings_text(m, plan, &opts)?;
            if crate::build_dir::reuse::digest(&text) != i.settings {
                *redo = all(keys, "[mesh] settings or the world grid changed");
            }
            let meshed: BTreeMap<TileKey, &crate::build_dir::MeshEntry> = i
                .tiles
                .iter()
                .filter_map(|t| Some((t.key.parse().ok()?, t)))
                .collect();
            for k in keys {
                if redo.contains_key(k) {
                    continue;
                }
                let Some(prev) = meshed.get(k) else {
                    redo.insert(*k, ("solve", "no mesh from an earlier build".to_string()));
                    continue;
                };
                let entry = m.tile(*k);
                if entry.is_none_or(|e| solve_digest(e, &text) != prev.solve_digest) {
                    redo.insert(
                        *k,
                        ("solve", "its points changed since it was meshed".into()),
                    );
                }
            }
            seams = Some((meshed, proxy));
        }
        (Some(_), None) => *redo = all(keys, "no earlier build"),
        _ => {}
    }
    let solved: Vec<TileKey> = redo.keys().copied().collect();
    for k in keys {
        if redo.contains_key(k) {
            continue;
        }
        if let Some(n) = neighbour_keys(*k).find(|n| solved.contains(n)) {
            redo.insert(*k, ("stitch", format!("its neighbour {n} is solved again")));
        }
    }
    // A tile whose solve and neighbours' solves are all kept is stitched again only when its
    // stitch's own inputs changed (the seam format, a neighbour with or without a surface).
    if let Some((meshed, proxy)) = &seams {
        for k in keys {
            let Some(prev) = meshed.get(k).filter(|_| !redo.contains_key(k)) else {
                continue;
            };
            let neighbours = neighbour_keys(*k)
                .filter_map(|n| meshed.get(&n).map(|e| (n, e.solve_digest.as_str())));
            let digest = stitch_digest(&prev.solve_digest, neighbours, *proxy);
            if !crate::build_dir::reuse::reusable(Some(*prev), &digest, |_| true) {
                redo.insert(*k, ("stitch", "its seams' inputs changed".to_string()));
            }
        }
    }
    Ok(())
}
