//! Coordinate reference systems and 3-D transforms, through PROJ (the C library, via `proj-sys`).
//!
//! We call PROJ directly rather than through the `proj` crate because we need two things it does
//! not offer: transforms that carry z (`proj_trans_generic`), and the unit of each axis, so that
//! heights of a 2-D CRS in feet are scaled with the horizontal coordinates. PROJ objects are not
//! thread-safe, so every [`Crs`] and [`CrsTransform`] owns its own PROJ context: they are `Send`
//! (move one to a worker) but not `Sync`.

use proj_sys as p;
use std::ffi::{CStr, CString};
use std::os::raw::c_char;
use std::ptr;

/// A CRS or transform PROJ could not make or apply.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum CrsError {
    /// PROJ did not understand the definition.
    #[error("PROJ does not know the CRS `{definition}`: {reason}")]
    Unknown {
        /// What was given.
        definition: String,
        /// PROJ's message.
        reason: String,
    },
    /// PROJ found no way from one CRS to the other.
    #[error("PROJ finds no transformation from `{from}` to `{to}`: {reason}")]
    NoTransform {
        /// Source CRS.
        from: String,
        /// Target CRS.
        to: String,
        /// PROJ's message.
        reason: String,
    },
    /// A coordinate could not be transformed.
    #[error("PROJ could not transform a coordinate: {0}")]
    Transform(String),
}

struct Ctx(*mut p::PJ_CONTEXT);

impl Ctx {
    fn new() -> Ctx {
        // SAFETY: creating a context has no preconditions; logging off keeps PROJ's own
        // messages out of our stderr (we report its errors ourselves).
        unsafe {
            let c = p::proj_context_create();
            p::proj_log_level(c, p::PJ_LOG_LEVEL_PJ_LOG_NONE);
            Ctx(c)
        }
    }
    fn last_error(&self) -> String {
        // SAFETY: the context is alive; PROJ returns a static or context-owned string.
        unsafe {
            let e = p::proj_context_errno(self.0);
            let s = p::proj_context_errno_string(self.0, e);
            if s.is_null() {
                format!("error {e}")
            } else {
                CStr::from_ptr(s).to_string_lossy().into_owned()
            }
        }
    }
}

impl Drop for Ctx {
    fn drop(&mut self) {
        // SAFETY: every PJ made in this context is dropped before it (field order below).
        unsafe {
            p::proj_context_destroy(self.0);
        }
    }
}

struct Pj(*mut p::PJ);

impl Drop for Pj {
    fn drop(&mut self) {
        if !self.0.is_null() {
            // SAFETY: we own this object.
            unsafe {
                p::proj_destroy(self.0);
            }
        }
    }
}

fn cstr(s: &str) -> CString {
    CString::new(s.replace('\0', " ")).expect("NUL removed")
}

fn owned(s: *const c_char) -> Option<String> {
    if s.is_null() {
        None
    } else {
        // SAFETY: PROJ returns NUL-terminated strings valid while the object lives.
        Some(unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned())
    }
}

/// PROJ strings describe a CRS only with `+type=crs`; users rarely write it.
fn normalise_definition(def: &str) -> String {
    let d = def.trim();
    if d.starts_with("+proj") && !d.contains("+type=crs") {
        format!("{d} +type=crs")
    } else {
        d.to_string()
    }
}

fn create(ctx: &Ctx, definition: &str) -> Result<Pj, CrsError> {
    let def = normalise_definition(definition);
    let c = cstr(&def);
    // SAFETY: valid context and C string.
    let pj = Pj(unsafe { p::proj_create(ctx.0, c.as_ptr()) });
    let err = |reason: String| CrsError::Unknown {
        definition: short(definition),
        reason,
    };
    if pj.0.is_null() {
        return Err(err(ctx.last_error()));
    }
    // SAFETY: pj is a valid object.
    if unsafe { p::proj_is_crs(pj.0) } == 0 {
        return Err(err("it is not a coordinate reference system".into()));
    }
    Ok(pj)
}

/// The first line (at most 80 characters) of a definition, for messages.
fn short(def: &str) -> String {
    let one: String = def.split_whitespace().collect::<Vec<_>>().join(" ");
    if one.chars().count() > 80 {
        format!("{}…", one.chars().take(80).collect::<String>())
    } else {
        one
    }
}

/// The kind of a CRS, as far as citytile cares.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CrsKind {
    /// Projected (x, y in a linear unit), possibly with a vertical part.
    Projected,
    /// Geographic (longitude, latitude).
    Geographic,
    /// Earth-centred Cartesian (ECEF).
    Geocentric,
    /// Anything else (vertical alone, engineering, …).
    Other,
}

/// What an axis measures, read from PROJ.
#[derive(Clone, Debug, PartialEq)]
struct AxisUnits {
    kind: CrsKind,
    horizontal_to_metre: Option<f64>,
    vertical_to_metre: Option<f64>,
}

/// A parsed coordinate reference system.
pub struct Crs {
    definition: String,
    name: String,
    id: Option<String>,
    units: AxisUnits,
    // Field order matters: the object is destroyed before its context.
    _pj: Pj,
    _ctx: Ctx,
}

// SAFETY: a Crs owns its context and object exclusively; moving them to another thread is
// allowed by PROJ as long as they are not used from two threads at once (Crs is not Sync).
unsafe impl Send for Crs {}

impl std::fmt::Debug for Crs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Crs({})", self.label())
    }
}

impl Crs {
    /// Parses `EPSG:xxxx`, a WKT string or a PROJ string.
    pub fn parse(definition: &str) -> Result<Crs, CrsError> {
        let ctx = Ctx::new();
        let pj = create(&ctx, definition)?;
        // SAFETY: valid object.
        let name = owned(unsafe { p::proj_get_name(pj.0) }).unwrap_or_default();
        let id = unsafe {
            let auth = owned(p::proj_get_id_auth_name(pj.0, 0));
            let code = owned(p::proj_get_id_code(pj.0, 0));
            auth.zip(code).map(|(a, c)| format!("{a}:{c}"))
        };
        let units = axis_units(&ctx, &pj);
        Ok(Crs {
            definition: definition.trim().to_string(),
            name,
            id,
            units,
            _pj: pj,
            _ctx: ctx,
        })
    }

    /// The definition this CRS was parsed from.
    pub fn definition(&self) -> &str {
        &self.definition
    }
    /// PROJ's name for it, e.g. `RGF93 v1 / Lambert-93`.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Its authority code, e.g. `EPSG:2154`, when it has one.
    pub fn id(&self) -> Option<&str> {
        self.id.as_deref()
    }
    /// `EPSG:2154 (RGF93 v1 / Lambert-93)`, or the name alone.
    pub fn label(&self) -> String {
        match &self.id {
            Some(id) => format!("{id} ({})", self.name),
            None => self.name.clone(),
        }
    }
    /// Projected, geographic, geocentric or other.
    pub fn kind(&self) -> CrsKind {
        self.units.kind
    }
    /// Metres per unit of the horizontal axes of a projected or geocentric CRS.
    pub fn horizontal_unit_to_metre(&self) -> Option<f64> {
        self.units.horizontal_to_metre
    }
    /// Metres per unit of the vertical axis, when the CRS has one (3-D or compound).
    pub fn vertical_unit_to_metre(&self) -> Option<f64> {
        self.units.vertical_to_metre
    }
    /// Metres per unit of heights: the vertical axis' unit, or for a 2-D projected CRS its
    /// horizontal unit (the LAS convention: z is in the same unit as x and y), else metres.
    pub fn height_unit_to_metre(&self) -> f64 {
        self.units
            .vertical_to_metre
            .or(self.units.horizontal_to_metre)
            .unwrap_or(1.0)
    }
}

fn axis_units(ctx: &Ctx, pj: &Pj) -> AxisUnits {
    // SAFETY: all objects below are created in `ctx` and destroyed by their Pj guards.
    unsafe {
        let mut crs = Pj(ptr::null_mut());
        let mut t = p::proj_get_type(pj.0);
        let base: *const p::PJ = if t == p::PJ_TYPE_PJ_TYPE_BOUND_CRS {
            crs = Pj(p::proj_get_source_crs(ctx.0, pj.0));
            t = p::proj_get_type(crs.0);
            crs.0
        } else {
            pj.0
        };
        if t == p::PJ_TYPE_PJ_TYPE_COMPOUND_CRS {
            let h = Pj(p::proj_crs_get_sub_crs(ctx.0, base, 0));
            let v = Pj(p::proj_crs_get_sub_crs(ctx.0, base, 1));
            let hu = if h.0.is_null() {
                None
            } else {
                Some(axis_units(ctx, &h))
            };
            let vu = if v.0.is_null() {
                None
            } else {
                Some(axis_units(ctx, &v))
            };
            drop(crs);
            return AxisUnits {
                kind: hu.as_ref().map_or(CrsKind::Other, |u| u.kind),
                horizontal_to_metre: hu.and_then(|u| u.horizontal_to_metre),
                vertical_to_metre: vu.and_then(|u| u.vertical_to_metre.or(u.horizontal_to_metre)),
            };
        }
        let kind = match t {
            p::PJ_TYPE_PJ_TYPE_PROJECTED_CRS | p::PJ_TYPE_PJ_TYPE_DERIVED_PROJECTED_CRS => {
                CrsKind::Projected
            }
            p::PJ_TYPE_PJ_TYPE_GEOGRAPHIC_2D_CRS
            | p::PJ_TYPE_PJ_TYPE_GEOGRAPHIC_3D_CRS
            | p::PJ_TYPE_PJ_TYPE_GEOGRAPHIC_CRS => CrsKind::Geographic,
            p::PJ_TYPE_PJ_TYPE_GEOCENTRIC_CRS => CrsKind::Geocentric,
            _ => CrsKind::Other,
        };
        let cs = Pj(p::proj_crs_get_coordinate_system(ctx.0, base));
        let mut factors = Vec::new();
        if !cs.0.is_null() {
            let n = p::proj_cs_get_axis_count(ctx.0, cs.0);
            for i in 0..n.max(0) {
                let mut f = f64::NAN;
                let ok = p::proj_cs_get_axis_info(
                    ctx.0,
                    cs.0,
                    i,
                    ptr::null_mut(),
                    ptr::null_mut(),
                    ptr::null_mut(),
                    &mut f,
                    ptr::null_mut(),
                    ptr::null_mut(),
                    ptr::null_mut(),
                );
                factors.push(if ok != 0 { f } else { f64::NAN });
            }
        }
        let finite = |v: Option<&f64>| v.copied().filter(|f| f.is_finite() && *f > 0.0);
        let (h, v) = match (kind, factors.len()) {
            (CrsKind::Projected | CrsKind::Geocentric, n) => (
                finite(factors.first()),
                if n >= 3 { finite(factors.get(2)) } else { None },
            ),
            (CrsKind::Geographic, 3) => (None, finite(factors.get(2))),
            (CrsKind::Other, 1) => (None, finite(factors.first())),
            _ => (None, None),
        };
        drop(cs);
        drop(crs);
        AxisUnits {
            kind,
            horizontal_to_metre: h,
            vertical_to_metre: v,
        }
    }
}

/// A 3-D transform from one CRS to another. Geographic coordinates are (longitude, latitude)
/// in degrees. Heights are carried: when both CRSs have a vertical axis PROJ converts them;
/// otherwise they are scaled by the ratio of the two CRSs' height units.
pub struct CrsTransform {
    z_factor: f64,
    identity: bool,
    pj: Pj,
    ctx: Ctx,
}

// SAFETY: as for Crs: exclusive ownership of context and object, never shared across threads.
unsafe impl Send for CrsTransform {}

impl CrsTransform {
    /// A transform from `from` to `to` (each `EPSG:xxxx`, WKT or PROJ string).
    pub fn new(from: &Crs, to: &Crs) -> Result<CrsTransform, CrsError> {
        let ctx = Ctx::new();
        let a = create(&ctx, from.definition())?;
        let b = create(&ctx, to.definition())?;
        let both_vertical =
            from.vertical_unit_to_metre().is_some() && to.vertical_unit_to_metre().is_some();
        let z_factor = if both_vertical {
            1.0
        } else {
            from.height_unit_to_metre() / to.height_unit_to_metre()
        };
        // SAFETY: both objects valid in ctx.
        let equivalent = unsafe {
            p::proj_is_equivalent_to(a.0, b.0, p::PJ_COMPARISON_CRITERION_PJ_COMP_EQUIVALENT) != 0
        };
        if equivalent {
            return Ok(CrsTransform {
                z_factor: 1.0,
                identity: true,
                pj: Pj(ptr::null_mut()),
                ctx,
            });
        }
        let no_way = |reason: String| CrsError::NoTransform {
            from: from.label(),
            to: to.label(),
            reason,
        };
        // SAFETY: valid objects; a null area and null options are allowed.
        let raw = Pj(unsafe {
            p::proj_create_crs_to_crs_from_pj(ctx.0, a.0, b.0, ptr::null_mut(), ptr::null())
        });
        if raw.0.is_null() {
            return Err(no_way(ctx.last_error()));
        }
        // Longitude first for geographic CRSs, whatever the authority's axis order.
        // SAFETY: valid object.
        let pj = Pj(unsafe { p::proj_normalize_for_visualization(ctx.0, raw.0) });
        if pj.0.is_null() {
            return Err(no_way(ctx.last_error()));
        }
        drop(raw);
        drop((a, b));
        Ok(CrsTransform {
            z_factor,
            identity: false,
            pj,
            ctx,
        })
    }

    /// True when the two CRSs are the same and coordinates pass unchanged.
    pub fn is_identity(&self) -> bool {
        self.identity && self.z_factor == 1.0
    }

    /// Transforms the coordinates in place. Points PROJ cannot transform become infinite (PROJ's
    /// HUGE_VAL); the caller counts and drops them. Fails only if the slices differ in length.
    pub fn transform(&self, x: &mut [f64], y: &mut [f64], z: &mut [f64]) -> Result<(), CrsError> {
        let n = x.len();
        if y.len() != n || z.len() != n {
            return Err(CrsError::Transform("x, y and z differ in length".into()));
        }
        if !self.identity && n > 0 {
            let s = std::mem::size_of::<f64>();
            // SAFETY: three valid buffers of n f64 each; t is absent (null, 0).
            unsafe {
                p::proj_trans_generic(
                    self.pj.0,
                    p::PJ_DIRECTION_PJ_FWD,
                    x.as_mut_ptr(),
                    s,
                    n,
                    y.as_mut_ptr(),
                    s,
                    n,
                    z.as_mut_ptr(),
                    s,
                    n,
                    ptr::null_mut(),
                    0,
                    0,
                );
            }
            // proj_trans_generic reports failures per coordinate as HUGE_VAL; the context
            // errno only says that some failed, which the caller sees in the values.
            let _ = &self.ctx;
        }
        if self.z_factor != 1.0 {
            for v in z.iter_mut() {
                *v *= self.z_factor;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_epsg_and_reports_units() {
        let l93 = Crs::parse("EPSG:2154").unwrap();
        assert_eq!(l93.kind(), CrsKind::Projected);
        assert_eq!(l93.id(), Some("EPSG:2154"));
        assert_eq!(l93.horizontal_unit_to_metre(), Some(1.0));
        let ft = Crs::parse("EPSG:2994").unwrap();
        assert!((ft.horizontal_unit_to_metre().unwrap() - 0.3048).abs() < 1e-12);
        assert!((ft.height_unit_to_metre() - 0.3048).abs() < 1e-12);
        let geo = Crs::parse("EPSG:4326").unwrap();
        assert_eq!(geo.kind(), CrsKind::Geographic);
        let compound = Crs::parse("EPSG:7415").unwrap();
        assert_eq!(compound.kind(), CrsKind::Projected);
        assert_eq!(compound.vertical_unit_to_metre(), Some(1.0));
        assert!(Crs::parse("EPSG:999999").is_err());
        assert!(Crs::parse("not a crs").is_err());
    }

    #[test]
    fn transform_carries_height_and_feet() {
        // A point in Oregon GIC Lambert (international feet) to UTM 10N (metres).
        let ft = Crs::parse("EPSG:2994").unwrap();
        let utm = Crs::parse("EPSG:26910").unwrap();
        let t = CrsTransform::new(&ft, &utm).unwrap();
        let (mut x, mut y, mut z) = (vec![636_500.0], vec![849_200.0], vec![1000.0]);
        t.transform(&mut x, &mut y, &mut z).unwrap();
        assert!(
            (z[0] - 304.8).abs() < 1e-9,
            "z in feet becomes metres: {}",
            z[0]
        );
        // Known location (Autzen stadium, Eugene OR) is near UTM 10N 493 000 E, 4 877 000 N.
        assert!((x[0] - 493_000.0).abs() < 3_000.0, "x {}", x[0]);
        assert!((y[0] - 4_877_000.0).abs() < 3_000.0, "y {}", y[0]);
        // Round trip back agrees to the millimetre.
        let back = CrsTransform::new(&utm, &ft).unwrap();
        back.transform(&mut x, &mut y, &mut z).unwrap();
        assert!((x[0] - 636_500.0).abs() < 1e-3 && (y[0] - 849_200.0).abs() < 1e-3);
        assert!((z[0] - 1000.0).abs() < 1e-9);
    }

    #[test]
    fn geographic_is_lon_lat_and_identity_is_detected() {
        let l93 = Crs::parse("EPSG:2154").unwrap();
        let wgs = Crs::parse("EPSG:4326").unwrap();
        let t = CrsTransform::new(&l93, &wgs).unwrap();
        let (mut x, mut y, mut z) = (vec![770_575.0], vec![6_277_550.0], vec![30.0]);
        t.transform(&mut x, &mut y, &mut z).unwrap();
        assert!((x[0] - 3.8737).abs() < 0.01 && (y[0] - 43.5935).abs() < 0.01);
        assert_eq!(z[0], 30.0);
        let same = CrsTransform::new(&l93, &Crs::parse("EPSG:2154").unwrap()).unwrap();
        assert!(same.is_identity());
        let proj_string = Crs::parse("+proj=utm +zone=31 +datum=WGS84 +units=m").unwrap();
        assert_eq!(proj_string.kind(), CrsKind::Projected);
    }
}
