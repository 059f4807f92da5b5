//! The class policy (`[classes]`): which stored points make the city surface.
//!
//! Screened Poisson closes every cloud it is given: fed tree crowns, it makes smooth floating
//! balloons, and fed stray points, sausages in the air. So only *surface* classes (ground,
//! buildings, water, bridges, …) are meshed; *vegetation* stays in the store for its own layer;
//! *noise* never enters the store. Codes outside the lists (0 and 1, national codes) follow
//! the *other* rule: in a classified source, a point is on the surface where it is a single or
//! last return and its neighbourhood is a plane (an unclassified roof or low wall), and clutter
//! otherwise (AHN's class 1 holds trees, cars and street furniture). An unclassified source
//! (an MVS cloud) keeps all its points. With an infrared orthophoto (`[texture] infrared`),
//! such a point whose NDVI reaches `vegetation_ndvi` is vegetation first, in any source: on
//! the real Montpellier tile IGN's vegetation has a median NDVI of 0.2 and its buildings −0.1.

use crate::config::{ClassesSection, Region};
use crate::normals::PointTree;
use crate::Result;
use rayon::prelude::*;
use tiling::manifest::Manifest;
use tiling::ChunkFile;
use toml::Spanned;

/// Version of the surface rule ([`surface_mask`]): a change re-meshes every tile.
pub const RULE_VERSION: u32 = 1;

/// What a class becomes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Meshed into the city surface.
    Surface,
    /// Withheld from the surface; the vegetation layer's.
    Vegetation,
    /// Dropped at ingest.
    Noise,
    /// Decided by [`Other`].
    Other,
}

/// The rule for codes in no list.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Other {
    /// Surface where locally planar (see the module doc).
    Planar,
    /// Always surface.
    Surface,
    /// Never surface.
    Drop,
}

/// The validated `[classes]` section.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassPolicy {
    roles: Vec<Role>,
    /// The rule for codes in no list.
    pub other: Other,
    /// Under [`Other::Planar`], points in no list with at least this NDVI are vegetation.
    vegetation_ndvi: f32,
}

impl Default for ClassPolicy {
    fn default() -> Self {
        let region = ClassesSection::default();
        ClassPolicy::from_section(&region, |_, m| crate::Error::Internal(m))
            .expect("the default class policy is valid")
    }
}

impl ClassPolicy {
    /// Checks `[classes]`: codes 0–255, each in one list at most, `other` a known rule.
    pub fn from_region(region: &Region) -> Result<ClassPolicy> {
        ClassPolicy::from_section(&region.file.classes, |span, msg| {
            region.error_at(&Spanned::new(span, ()), msg)
        })
    }

    fn from_section(
        s: &ClassesSection,
        error: impl Fn(std::ops::Range<usize>, String) -> crate::Error,
    ) -> Result<ClassPolicy> {
        let mut roles = vec![Role::Other; 256];
        let lists = [
            ("surface", &s.surface, Role::Surface),
            ("vegetation", &s.vegetation, Role::Vegetation),
            ("noise", &s.noise, Role::Noise),
        ];
        for (name, list, role) in lists {
            for code in list.get_ref() {
                let c = *code.get_ref();
                if !(0..=255).contains(&c) {
                    return Err(error(
                        code.span(),
                        format!("[classes] {name}: {c} is not a class code (0–255)"),
                    ));
                }
                let was = roles[c as usize];
                if was != Role::Other && was != role {
                    return Err(error(
                        code.span(),
                        format!(
                            "[classes] {name}: class {c} is already in `{}`; a class has one \
                             role, remove it from one list",
                            role_name(was)
                        ),
                    ));
                }
                roles[c as usize] = role;
            }
        }
        let other = match s.other.get_ref().as_str() {
            "planar" => Other::Planar,
            "surface" => Other::Surface,
            "drop" => Other::Drop,
            o => {
                return Err(error(
                    s.other.span(),
                    format!(
                        "[classes] other = \"{o}\" is not a rule; use \"planar\" (default), \
                         \"surface\" or \"drop\""
                    ),
                ))
            }
        };
        let t = *s.vegetation_ndvi.get_ref();
        if !(-1.0..=1.0).contains(&t) {
            return Err(error(
                s.vegetation_ndvi.span(),
                format!("[classes] vegetation_ndvi = {t}: give an NDVI from -1 to 1 (e.g. 0.1)"),
            ));
        }
        Ok(ClassPolicy {
            roles,
            other,
            vegetation_ndvi: t as f32,
        })
    }

    /// Whether a point of class `class` with NDVI code `ndvi` ([`tiling::chunk::ndvi_code`])
    /// is vegetation by its NDVI: a code in no list, the `"planar"` rule, an NDVI known and at
    /// least `vegetation_ndvi`.
    pub fn vegetated(&self, class: u8, ndvi: u8) -> bool {
        self.role(class) == Role::Other
            && self.other == Other::Planar
            && tiling::chunk::ndvi_value(ndvi).is_some_and(|v| v >= self.vegetation_ndvi)
    }

    /// The role of class `c`.
    pub fn role(&self, c: u8) -> Role {
        self.roles[c as usize]
    }

    /// The noise classes, in code order.
    pub fn noise(&self) -> Vec<u8> {
        (0..=255u8)
            .filter(|&c| self.role(c) == Role::Noise)
            .collect()
    }

    /// Whether a source with this class histogram (`(code, points)`) is classified: it has a
    /// surface or vegetation class besides 0 and 1.
    pub fn classified(&self, histogram: &[(u8, u64)]) -> bool {
        histogram.iter().any(|&(c, n)| {
            n > 0 && c > 1 && matches!(self.role(c), Role::Surface | Role::Vegetation)
        })
    }

    /// A stable text of the policy and of the rule's version, for digests.
    pub fn digest_text(&self) -> String {
        let list = |r: Role| -> Vec<u8> { (0..=255u8).filter(|&c| self.role(c) == r).collect() };
        format!(
            "classes {RULE_VERSION} surface {:?} vegetation {:?} noise {:?} other {:?} ndvi {}",
            list(Role::Surface),
            list(Role::Vegetation),
            list(Role::Noise),
            self.other,
            self.vegetation_ndvi
        )
    }
}

fn role_name(r: Role) -> &'static str {
    match r {
        Role::Surface => "surface",
        Role::Vegetation => "vegetation",
        Role::Noise => "noise",
        Role::Other => "other",
    }
}

/// One stored point as the surface rule sees it.
#[derive(Clone, Copy, Debug)]
pub struct Tagged {
    /// ASPRS class.
    pub class: u8,
    /// Return number (low nibble) and number of returns (high nibble); 0 when unknown.
    pub returns: u8,
    /// Whether its source is classified (see [`ClassPolicy::classified`]).
    pub classified: bool,
    /// NDVI code ([`tiling::chunk::ndvi_code`]; 0 unknown).
    pub ndvi: u8,
}

/// Which points the surface is meshed from. `points` are the tile's points (any frame in
/// metres), `tags` theirs; the planar rule looks at each candidate's `k` nearest points (all
/// classes) and keeps it when they sample a surface patch ([`on_plane`]) with an RMS distance
/// to their plane within `tolerance / 2` (`tolerance` is `[mesh] plane_tolerance`, about 2.5 σ
/// of the range noise, so a plane's points sit near σ). Deterministic: each point is decided
/// on its own.
pub fn surface_mask(
    points: &[[f32; 3]],
    tags: &[Tagged],
    policy: &ClassPolicy,
    k: usize,
    tolerance: f32,
) -> Vec<bool> {
    let mut keep: Vec<Option<bool>> = tags
        .iter()
        .map(|t| match (policy.role(t.class), policy.other) {
            (Role::Surface, _) => Some(true),
            (Role::Vegetation | Role::Noise, _) => Some(false),
            (Role::Other, Other::Surface) => Some(true),
            (Role::Other, Other::Drop) => Some(false),
            (Role::Other, Other::Planar) if policy.vegetated(t.class, t.ndvi) => Some(false),
            (Role::Other, Other::Planar) if !t.classified => Some(true),
            (Role::Other, Other::Planar) => (!is_last_return(t.returns)).then_some(false),
        })
        .collect();
    if keep.iter().any(|k| k.is_none()) {
        let tree = PointTree::new(points);
        let limit = (tolerance as f64 / 2.0).powi(2);
        keep.par_iter_mut().enumerate().for_each(|(i, v)| {
            if v.is_none() {
                *v = Some(on_plane(points, &tree, i, k, limit));
            }
        });
    }
    keep.into_iter().map(|k| k.unwrap_or(false)).collect()
}

/// Whether a return is the last (or only) of its pulse; unknown counts as last.
fn is_last_return(returns: u8) -> bool {
    let (number, of) = (returns & 15, returns >> 4);
    of == 0 || number == 0 || number >= of
}

/// Whether point `i`'s `k` nearest points sample a surface patch: their mean squared distance
/// to their least-squares plane (the covariance's smallest eigenvalue) is at most `limit`, and
/// they spread in two directions (the middle eigenvalue at least a sixteenth of the squared
/// neighbourhood radius; a disc's is a quarter, a line's — a pole, a wire — near zero).
pub fn on_plane(points: &[[f32; 3]], tree: &PointTree, i: usize, k: usize, limit: f64) -> bool {
    let near = tree.nearest(&points[i], k);
    if near.len() < 3 {
        return false;
    }
    let n = near.len() as f64;
    let r2 = near.iter().map(|x| x.1 as f64).fold(0.0, f64::max);
    let mut mean = [0.0f64; 3];
    for &(j, _) in &near {
        for (m, c) in mean.iter_mut().zip(points[j as usize]) {
            *m += c as f64 / n;
        }
    }
    let mut cov = [[0.0f64; 3]; 3];
    for &(j, _) in &near {
        let p = points[j as usize];
        let d = [
            p[0] as f64 - mean[0],
            p[1] as f64 - mean[1],
            p[2] as f64 - mean[2],
        ];
        for a in 0..3 {
            for b in 0..3 {
                cov[a][b] += d[a] * d[b] / n;
            }
        }
    }
    let Some(normal) = crate::normals::smallest_eigenvector(cov) else {
        return false;
    };
    let along = |v: [f64; 3]| -> f64 {
        (0..3)
            .map(|a| v[a] * (0..3).map(|b| cov[a][b] * v[b]).sum::<f64>())
            .sum::<f64>()
    };
    let smallest = along(normal).max(0.0);
    // The eigenvalues sum to the trace.
    let trace = cov[0][0] + cov[1][1] + cov[2][2];
    let largest = largest_eigenvalue(cov);
    let middle = trace - smallest - largest;
    smallest <= limit && middle >= r2 / 16.0
}

/// The largest eigenvalue of a symmetric positive semi-definite 3×3 matrix (power iteration).
fn largest_eigenvalue(a: [[f64; 3]; 3]) -> f64 {
    let mut v = [1.0, 0.7, 0.3];
    let mut lambda = 0.0;
    for _ in 0..64 {
        let w: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| a[r][c] * v[c]).sum());
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 {
            return 0.0;
        }
        let next = w.map(|x| x / norm);
        lambda = norm;
        if (0..3).all(|r| (next[r] - v[r]).abs() < 1e-12) {
            break;
        }
        v = next;
    }
    lambda
}

/// Which of a tile's stored points the surface is meshed from (see [`crate::classes`]).
pub struct SurfaceRule {
    policy: ClassPolicy,
    /// Per source index of the manifest: whether the source is classified.
    classified: Vec<bool>,
    k: usize,
    tolerance: f32,
}

impl SurfaceRule {
    /// The rule for the sources of `manifest`; `k` and `tolerance` as [`surface_mask`].
    pub fn new(manifest: &Manifest, policy: &ClassPolicy, k: usize, tolerance: f32) -> SurfaceRule {
        let policy = policy.clone();
        let classified = manifest
            .sources
            .iter()
            .map(|s| {
                let h: Vec<(u8, u64)> = s.classes.iter().map(|(&c, &n)| (c, n)).collect();
                policy.classified(&h)
            })
            .collect();
        SurfaceRule {
            policy,
            classified,
            k,
            tolerance,
        }
    }

    /// The sources that keep all their points (for the settings digest: their paths, as
    /// source indices shift when unrelated files come or go).
    pub fn unclassified_paths<'a>(&self, manifest: &'a Manifest) -> Vec<&'a str> {
        manifest
            .sources
            .iter()
            .zip(&self.classified)
            .filter(|(_, &c)| !c)
            .map(|(s, _)| s.path.as_str())
            .collect()
    }

    /// Whether source `index` (of the manifest) is classified.
    pub fn classifies(&self, index: u16) -> bool {
        self.classified.get(index as usize).copied().unwrap_or(true)
    }

    /// The surface points' records of `chunk`, in order.
    pub fn surface_records<'a>(&self, chunk: &'a ChunkFile) -> Vec<&'a tiling::PointRecord> {
        chunk
            .records()
            .iter()
            .zip(self.mask(chunk))
            .filter(|(_, m)| *m)
            .map(|(r, _)| r)
            .collect()
    }

    /// Which records of `chunk` are surface points.
    pub fn mask(&self, chunk: &ChunkFile) -> Vec<bool> {
        let records = chunk.records();
        let points: Vec<[f32; 3]> = records.iter().map(|r| r.pos).collect();
        let tags: Vec<Tagged> = records
            .iter()
            .map(|r| Tagged {
                class: r.class,
                returns: r.returns,
                classified: self
                    .classified
                    .get(r.source as usize)
                    .copied()
                    .unwrap_or(true),
                ndvi: r.ndvi,
            })
            .collect();
        surface_mask(&points, &tags, &self.policy, self.k, self.tolerance)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Lcg;

    fn tag(class: u8) -> Tagged {
        Tagged {
            class,
            returns: 0x11,
            classified: true,
            ndvi: 0,
        }
    }

    #[test]
    fn planar_rule_keeps_a_roof_and_drops_a_crown() {
        let mut rng = Lcg(7);
        let mut points = Vec::new();
        // A flat roof 10 m × 10 m at 0.2 m spacing with 3 cm noise, and a crown: a ball of
        // radius 3 m filled with points (returns from inside the canopy).
        for i in 0..50 {
            for j in 0..50 {
                points.push([
                    i as f32 * 0.2,
                    j as f32 * 0.2,
                    10.0 + 0.1 * (rng.uniform() as f32 - 0.5),
                ]);
            }
        }
        let roof = points.len();
        while points.len() < roof + 2000 {
            let p = [
                rng.uniform() * 2.0 - 1.0,
                rng.uniform() * 2.0 - 1.0,
                rng.uniform() * 2.0 - 1.0,
            ];
            if p.iter().map(|c| c * c).sum::<f64>() <= 1.0 {
                points.push([
                    20.0 + 3.0 * p[0] as f32,
                    3.0 * p[1] as f32,
                    8.0 + 3.0 * p[2] as f32,
                ]);
            }
        }
        // A pole: 200 points on a vertical line.
        let crown = points.len();
        for i in 0..200 {
            points.push([-10.0, -10.0, i as f32 * 0.05]);
        }
        let tags = vec![tag(1); points.len()];
        let keep = surface_mask(&points, &tags, &ClassPolicy::default(), 16, 0.25);
        let pole_kept = keep[crown..].iter().filter(|&&k| k).count();
        assert_eq!(pole_kept, 0);
        let keep = &keep[..crown];
        let roof_kept = keep[..roof].iter().filter(|&&k| k).count();
        let crown_kept = keep[roof..].iter().filter(|&&k| k).count();
        assert!(
            roof_kept as f64 >= 0.95 * roof as f64,
            "{roof_kept} of {roof} roof points"
        );
        assert!(crown_kept <= 200, "{crown_kept} of 2000 crown points kept");
    }

    #[test]
    fn roles_and_the_unclassified_source() {
        let p = ClassPolicy::default();
        assert_eq!(p.role(2), Role::Surface);
        assert_eq!(p.role(5), Role::Vegetation);
        assert_eq!(p.noise(), vec![7, 18, 65]);
        assert!(p.classified(&[(1, 10), (2, 5)]));
        assert!(!p.classified(&[(0, 100), (1, 4)]));
        // Scattered points of an unclassified source stay; in a classified one they are
        // clutter; a first return of several is clutter without a look at its neighbours.
        let points: Vec<[f32; 3]> = (0..40)
            .map(|i| {
                [
                    (i * 7 % 11) as f32,
                    (i * 5 % 13) as f32,
                    (i * 3 % 17) as f32,
                ]
            })
            .collect();
        let mut tags = vec![tag(1); 40];
        let keep = surface_mask(&points, &tags, &p, 16, 0.25);
        assert!(keep.iter().all(|&k| !k));
        for t in &mut tags {
            t.classified = false;
        }
        assert!(surface_mask(&points, &tags, &p, 16, 0.25)
            .iter()
            .all(|&k| k));
        let first = Tagged {
            class: 2,
            returns: 0x21,
            classified: true,
            ndvi: 0,
        };
        assert!(surface_mask(&points[..1], &[first], &p, 16, 0.25)[0]);
        assert!(!is_last_return(0x21));
        assert!(is_last_return(0x22) && is_last_return(0));
    }

    /// NDVI decides codes in no list first: a flat lawn or hedge top of class 1 with a green
    /// NDVI is vegetation even though it is planar, in a classified source and in an
    /// unclassified one; a roof's low NDVI leaves the planar rule to keep it; listed classes
    /// and the `surface`/`drop` rules ignore NDVI; codes round-trip.
    #[test]
    fn green_points_in_no_list_are_vegetation() {
        use tiling::chunk::{ndvi_code, ndvi_value};
        for v in [-1.0f32, -0.12, 0.0, 0.1, 0.24, 1.0] {
            let c = ndvi_code(v);
            assert!(c >= 1);
            assert!(
                (ndvi_value(c).unwrap() - v).abs() <= 0.5 / 127.0 + 1e-6,
                "{v}"
            );
        }
        assert_eq!(ndvi_value(0), None);
        let points: Vec<[f32; 3]> = (0..400)
            .map(|i| {
                [
                    (i % 20) as f32 * 0.2,
                    (i / 20) as f32 * 0.2,
                    5.0 + (i * 7 % 5) as f32 * 0.01,
                ]
            })
            .collect();
        let p = ClassPolicy::default();
        for classified in [true, false] {
            let with = |ndvi: f32, class: u8| {
                let t = Tagged {
                    classified,
                    ndvi: ndvi_code(ndvi),
                    ..tag(class)
                };
                surface_mask(&points, &vec![t; points.len()], &p, 16, 0.25)
            };
            assert!(
                with(0.3, 1).iter().all(|k| !k),
                "green plane, classified {classified}"
            );
            let roof = with(-0.12, 1).iter().filter(|k| **k).count();
            assert!(
                roof >= 380,
                "roof, classified {classified}: {roof} of 400 kept"
            );
            assert!(with(0.3, 2).iter().all(|k| *k), "lawn of class 2");
        }
        assert!(p.vegetated(1, ndvi_code(0.1)) && !p.vegetated(1, ndvi_code(0.08)));
        assert!(!p.vegetated(1, 0) && !p.vegetated(6, ndvi_code(0.5)));
        let mut s = ClassesSection {
            other: Spanned::new(0..0, "surface".into()),
            ..ClassesSection::default()
        };
        let surface = ClassPolicy::from_section(&s, |_, m| crate::Error::Internal(m)).unwrap();
        assert!(!surface.vegetated(1, ndvi_code(0.5)));
        s.vegetation_ndvi = Spanned::new(0..0, 1.5);
        let e = ClassPolicy::from_section(&s, |_, m| crate::Error::Internal(m)).unwrap_err();
        assert!(e.to_string().contains("vegetation_ndvi"), "{e}");
    }
}
