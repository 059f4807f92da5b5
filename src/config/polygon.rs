//! The region's extent in the working CRS: a box, or a polygon read from GeoJSON or WKT.

use super::Region;
use crate::error::{Error, Result};
use geo::{Coord, MultiPolygon, Polygon, Rect, Relate};
use tiling::{Bounds2, Crs, CrsTransform, TileGrid, TileKey};

/// The region's extent in the working CRS.
#[derive(Debug, Clone)]
pub enum RegionShape {
    /// An axis-aligned box.
    Bbox(Bounds2),
    /// One or more polygons.
    Polygon(MultiPolygon<f64>),
}

impl RegionShape {
    /// Reads `bbox` or `polygon` from the region file; `None` when neither is given (the region
    /// is then the extent of its sources).
    pub fn from_region(region: &Region, working: &Crs) -> Result<Option<RegionShape>> {
        let r = &region.file.region;
        match (&r.bbox, &r.polygon) {
            (Some(_), Some(p)) => {
                Err(region.error_at(p, "give either `bbox` or `polygon` in [region], not both"))
            }
            (Some(b), None) => {
                let [x0, y0, x1, y1] = *b.get_ref();
                if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) || x0 >= x1 || y0 >= y1 {
                    return Err(region.error_at(
                        b,
                        "bbox must be [xmin, ymin, xmax, ymax] with finite numbers, xmin < xmax and ymin < ymax",
                    ));
                }
                Ok(Some(RegionShape::Bbox(Bounds2::new([x0, y0], [x1, y1]))))
            }
            (None, Some(p)) => {
                let path = region.resolve(p.get_ref());
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    region.error_at(
                        p,
                        format!("cannot read polygon file {}: {e}", path.display()),
                    )
                })?;
                let lower = p.get_ref().to_ascii_lowercase();
                let is_wkt = lower.ends_with(".wkt");
                let shape = if is_wkt {
                    parse_wkt(&text)
                } else {
                    parse_geojson(&text)
                }
                .map_err(|e| Error::input(&path, e))?;
                let crs_def = match &r.polygon_crs {
                    Some(c) => c.get_ref().clone(),
                    None if is_wkt => working.definition().to_string(),
                    None => "EPSG:4326".to_string(),
                };
                let from = Crs::parse(&crs_def).map_err(|e| match &r.polygon_crs {
                    Some(c) => region.error_at(c, e),
                    None => Error::input(&path, e),
                })?;
                let t = CrsTransform::new(&from, working).map_err(|e| Error::input(&path, e))?;
                let shape = reproject(shape, &t).map_err(|e| Error::input(&path, e))?;
                Ok(Some(RegionShape::Polygon(shape)))
            }
            (None, None) => Ok(None),
        }
    }

    /// The bounding box.
    pub fn bounds(&self) -> Bounds2 {
        match self {
            RegionShape::Bbox(b) => *b,
            RegionShape::Polygon(mp) => {
                let mut b = Bounds2::empty();
                for poly in mp {
                    for c in poly.exterior().coords() {
                        b.extend(c.x, c.y);
                    }
                }
                b
            }
        }
    }

    /// Tiles whose core intersects the region, ordered by (j, i).
    pub fn tiles(&self, grid: &TileGrid, limit: u64) -> std::result::Result<Vec<TileKey>, String> {
        let keys = grid
            .keys_covering(&self.bounds(), limit)
            .map_err(|e| e.to_string())?;
        Ok(match self {
            RegionShape::Bbox(_) => keys,
            RegionShape::Polygon(mp) => keys
                .into_iter()
                .filter(|k| {
                    let b = grid.core_bounds(*k);
                    let rect = Rect::new(
                        Coord {
                            x: b.min[0],
                            y: b.min[1],
                        },
                        Coord {
                            x: b.max[0],
                            y: b.max[1],
                        },
                    );
                    // Interiors must overlap: a tile that only touches the boundary of the
                    // region holds none of it (cores are half-open).
                    let m = mp.relate(&rect);
                    m.is_intersects() && !m.is_touches()
                })
                .collect(),
        })
    }
}

fn to_multi(g: geo::Geometry<f64>) -> std::result::Result<MultiPolygon<f64>, String> {
    match g {
        geo::Geometry::Polygon(p) => Ok(MultiPolygon(vec![p])),
        geo::Geometry::MultiPolygon(mp) => Ok(mp),
        geo::Geometry::GeometryCollection(gc) => {
            let mut all = Vec::new();
            for g in gc {
                all.extend(to_multi(g)?.0);
            }
            Ok(MultiPolygon(all))
        }
        other => Err(format!(
            "the region must be a Polygon or MultiPolygon, found {}",
            geometry_name(&other)
        )),
    }
}

fn geometry_name(g: &geo::Geometry<f64>) -> &'static str {
    match g {
        geo::Geometry::Point(_) => "a Point",
        geo::Geometry::Line(_) | geo::Geometry::LineString(_) => "a LineString",
        geo::Geometry::MultiPoint(_) => "a MultiPoint",
        geo::Geometry::MultiLineString(_) => "a MultiLineString",
        _ => "another geometry",
    }
}

fn parse_geojson(text: &str) -> std::result::Result<MultiPolygon<f64>, String> {
    let gj: geojson::GeoJson = text
        .parse()
        .map_err(|e| format!("not valid GeoJSON: {e}"))?;
    let g: geo::Geometry<f64> = match gj {
        geojson::GeoJson::FeatureCollection(fc) => {
            let mut polys = Vec::new();
            for f in fc.features {
                let Some(geom) = f.geometry else { continue };
                let g: geo::Geometry<f64> =
                    geom.try_into().map_err(|e| format!("bad geometry: {e}"))?;
                polys.extend(to_multi(g)?.0);
            }
            geo::Geometry::MultiPolygon(MultiPolygon(polys))
        }
        other => other.try_into().map_err(|e| format!("bad geometry: {e}"))?,
    };
    let mp = to_multi(g)?;
    if mp.0.is_empty() {
        return Err("the GeoJSON holds no polygon".into());
    }
    Ok(mp)
}

fn parse_wkt(text: &str) -> std::result::Result<MultiPolygon<f64>, String> {
    use std::str::FromStr;
    let w = wkt::Wkt::<f64>::from_str(text.trim()).map_err(|e| format!("not valid WKT: {e}"))?;
    let g: geo::Geometry<f64> = w
        .try_into()
        .map_err(|e| format!("bad WKT geometry: {e:?}"))?;
    to_multi(g)
}

fn reproject(
    mp: MultiPolygon<f64>,
    t: &CrsTransform,
) -> std::result::Result<MultiPolygon<f64>, String> {
    if t.is_identity() {
        return Ok(mp);
    }
    let ring = |ls: &geo::LineString<f64>| -> std::result::Result<geo::LineString<f64>, String> {
        let mut x: Vec<f64> = ls.coords().map(|c| c.x).collect();
        let mut y: Vec<f64> = ls.coords().map(|c| c.y).collect();
        let mut z = vec![0.0; x.len()];
        t.transform(&mut x, &mut y, &mut z)
            .map_err(|e| e.to_string())?;
        if x.iter().chain(&y).any(|v| !v.is_finite()) {
            return Err(
                "a polygon vertex cannot be transformed to the working CRS (check polygon_crs)"
                    .into(),
            );
        }
        Ok(x.into_iter().zip(y).map(|(x, y)| Coord { x, y }).collect())
    };
    let mut out = Vec::new();
    for p in mp {
        let ext = ring(p.exterior())?;
        let holes = p
            .interiors()
            .iter()
            .map(ring)
            .collect::<std::result::Result<_, _>>()?;
        out.push(Polygon::new(ext, holes));
    }
    Ok(MultiPolygon(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wkt_polygon_selects_intersecting_tiles() {
        // An L-shaped region over a 3×3 grid of 10 m tiles leaves out the upper-right tile.
        let mp = parse_wkt("POLYGON((0 0, 30 0, 30 15, 15 15, 15 30, 0 30, 0 0))").unwrap();
        let grid = TileGrid::new([0.0, 0.0], 10.0, 1.0).unwrap();
        let keys = RegionShape::Polygon(mp).tiles(&grid, 100).unwrap();
        assert_eq!(keys.len(), 8);
        assert!(!keys.contains(&TileKey { i: 2, j: 2 }));
    }

    #[test]
    fn geojson_feature_collection_and_bad_geometry() {
        let fc = r#"{"type":"FeatureCollection","features":[{"type":"Feature","properties":{},
            "geometry":{"type":"Polygon","coordinates":[[[0,0],[1,0],[1,1],[0,0]]]}}]}"#;
        assert_eq!(parse_geojson(fc).unwrap().0.len(), 1);
        let line = r#"{"type":"LineString","coordinates":[[0,0],[1,1]]}"#;
        assert!(parse_geojson(line).unwrap_err().contains("LineString"));
        assert!(parse_geojson("{")
            .unwrap_err()
            .contains("not valid GeoJSON"));
    }
}
