//! Reading region.toml: TOML syntax and schema errors become one-line messages with file, line
//! and column, and unknown keys get the nearest valid key suggested.

use super::{Region, RegionFile};
use crate::error::{Error, Io, Result};
use std::path::Path;

/// Reads and checks the schema of a region file (values are checked when they are used).
pub fn load(path: &Path) -> Result<Region> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::input(path, "region file not found"),
        std::io::ErrorKind::InvalidData => Error::input(path, "region file is not UTF-8 text"),
        _ => Error::io(Io::Read, path, e),
    })?;
    load_str(path, text)
}

/// Parses region-file text as if read from `path`.
pub fn load_str(path: &Path, text: String) -> Result<Region> {
    let file: RegionFile = toml::from_str(&text).map_err(|e| {
        let place = e
            .span()
            .map(|s| line_col(&text, s.start))
            .unwrap_or_default();
        Error::input_at(path, place, explain(e.message()))
    })?;
    if file.sources.is_empty() {
        return Err(Error::input(
            path,
            "no [[sources]]: add at least one, e.g. [[sources]] path = \"data/*.laz\"",
        ));
    }
    let dir = path
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."))
        .to_path_buf();
    Ok(Region {
        path: path.to_path_buf(),
        dir,
        text,
        file,
    })
}

/// 1-based `line:column` of a byte offset (column counted in characters).
pub fn line_col(text: &str, offset: usize) -> String {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    format!("{line}:{col}")
}

/// Turns serde's "unknown field `x`, expected one of `a`, `b`" into a suggestion.
fn explain(message: &str) -> String {
    let message = message.trim();
    let Some(rest) = message.strip_prefix("unknown field `") else {
        return message.to_string();
    };
    let Some((name, tail)) = rest.split_once('`') else {
        return message.to_string();
    };
    let valid: Vec<&str> = tail.split('`').skip(1).step_by(2).collect();
    let best = valid
        .iter()
        .map(|v| (strsim::jaro_winkler(name, v), *v))
        .filter(|(score, _)| *score > 0.7)
        .max_by(|a, b| a.0.total_cmp(&b.0));
    let list = valid.join(", ");
    match best {
        Some((_, v)) => format!("unknown key `{name}`; did you mean `{v}`? (valid here: {list})"),
        None => format!("unknown key `{name}` (valid here: {list})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> std::result::Result<Region, String> {
        load_str(Path::new("r.toml"), text.to_string()).map_err(|e| e.to_string())
    }

    const OK: &str = "[region]\nname = \"x\"\ncrs = \"EPSG:2154\"\n[[sources]]\npath = \"a.laz\"\n";

    /// A `[lod]` choice is read into its enum, and an unknown name is refused at its line and
    /// column with the names it may take.
    #[test]
    fn choices_are_typed_and_checked_when_read() {
        let r = parse(OK).unwrap();
        assert_eq!(
            *r.file.lod.method.get_ref(),
            super::super::ProxyMethod::Simplify
        );
        assert_eq!(
            *r.file.lod.error_metric.get_ref(),
            super::super::ErrorMetric::Max
        );
        let r = parse(&format!(
            "{OK}[lod]\nmethod = \"extract\"\nerror_metric = \"p99\"\n"
        ))
        .unwrap();
        assert_eq!(
            *r.file.lod.method.get_ref(),
            super::super::ProxyMethod::Extract
        );
        assert_eq!(
            *r.file.lod.error_metric.get_ref(),
            super::super::ErrorMetric::P99
        );
        let e = parse(&format!("{OK}[lod]\nmethod = \"coarsen\"\n")).unwrap_err();
        assert!(
            e.contains("r.toml:7:10")
                && e.contains(
                    "[lod] method `coarsen` is not known; use \"simplify\" or \"extract\""
                ),
            "{e}"
        );
        let e = parse(&format!("{OK}[lod]\nerror_metric = 3\n")).unwrap_err();
        assert!(e.contains("r.toml:7:"), "{e}");
    }

    #[test]
    fn minimal_file_parses_with_defaults() {
        let r = parse(OK).unwrap();
        assert_eq!(*r.file.tiling.tile_size.get_ref(), 250.0);
        assert_eq!(*r.file.tiling.skirt.get_ref(), 8.0);
        assert_eq!(r.file.sources[0].role, "lidar");
        assert_eq!(r.output_dir(), Path::new("build"));
    }

    #[test]
    fn unknown_key_names_place_and_suggests() {
        let e = parse(&format!("{OK}[tiling]\ntile_sise = 50\n")).unwrap_err();
        assert!(
            e.starts_with("r.toml:7:1: unknown key `tile_sise`; did you mean `tile_size`?"),
            "{e}"
        );
    }

    #[test]
    fn syntax_error_names_line() {
        let e = parse("[region]\nname = \"x\ncrs = 1\n").unwrap_err();
        assert!(e.starts_with("r.toml:2:"), "{e}");
    }

    #[test]
    fn wrong_type_and_missing_sources() {
        let e = parse(&format!("{OK}[tiling]\ntile_size = \"big\"\n")).unwrap_err();
        assert!(e.starts_with("r.toml:7:13:"), "{e}");
        let e = parse("[region]\nname = \"x\"\ncrs = \"EPSG:2154\"\n").unwrap_err();
        assert!(e.contains("no [[sources]]"), "{e}");
        let e = parse("[region]\nname = \"x\"\n[[sources]]\npath = \"a\"\n").unwrap_err();
        assert!(e.contains("missing field `crs`"), "{e}");
    }
}
