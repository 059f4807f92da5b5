//! Delimited text ("XYZ", CSV): one point per line, columns named in region.toml.

use super::{Batch, PointReader};
use crate::error::{Error, Io, Result};
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use tiling::chunk::{FLAG_HAS_NORMAL, FLAG_HAS_RGB};
use tiling::PointRecord;

/// A column of an XYZ file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Column {
    /// x coordinate.
    X,
    /// y coordinate.
    Y,
    /// z coordinate.
    Z,
    /// Intensity.
    Intensity,
    /// ASPRS class.
    Class,
    /// Red (0–255 integers are 8-bit, larger 16-bit, decimals in 0–1).
    R,
    /// Green.
    G,
    /// Blue.
    B,
    /// Normal x.
    Nx,
    /// Normal y.
    Ny,
    /// Normal z.
    Nz,
    /// Ignored.
    Skip,
}

impl Column {
    /// Every accepted name, for messages.
    pub const NAMES: &'static str = "x, y, z, intensity, class, r, g, b, nx, ny, nz, skip";

    /// Parses a column name.
    pub fn parse(s: &str) -> Option<Column> {
        Some(match s.to_ascii_lowercase().as_str() {
            "x" => Column::X,
            "y" => Column::Y,
            "z" => Column::Z,
            "intensity" | "i" => Column::Intensity,
            "class" | "classification" => Column::Class,
            "r" | "red" => Column::R,
            "g" | "green" => Column::G,
            "b" | "blue" => Column::B,
            "nx" => Column::Nx,
            "ny" => Column::Ny,
            "nz" => Column::Nz,
            "skip" | "_" => Column::Skip,
            _ => return None,
        })
    }
    fn name(&self) -> &'static str {
        match self {
            Column::X => "x",
            Column::Y => "y",
            Column::Z => "z",
            Column::Intensity => "intensity",
            Column::Class => "class",
            Column::R => "r",
            Column::G => "g",
            Column::B => "b",
            Column::Nx => "nx",
            Column::Ny => "ny",
            Column::Nz => "nz",
            Column::Skip => "skip",
        }
    }
}

/// How an XYZ file is laid out.
#[derive(Debug, Clone, PartialEq)]
pub struct XyzSpec {
    /// Columns in order; further fields on a line are ignored.
    pub columns: Vec<Column>,
    /// One separator character, or `None` for any run of commas, semicolons, tabs or spaces.
    pub delimiter: Option<char>,
    /// Lines to skip at the top.
    pub skip_lines: u64,
}

impl Default for XyzSpec {
    fn default() -> Self {
        XyzSpec {
            columns: vec![Column::X, Column::Y, Column::Z],
            delimiter: None,
            skip_lines: 0,
        }
    }
}

/// Streams points from a text file.
pub struct XyzReader {
    path: PathBuf,
    lines: BufReader<File>,
    spec: XyzSpec,
    line_no: u64,
    buf: String,
    flags: u8,
}

impl XyzReader {
    /// Opens `path` and skips its header lines.
    pub fn open(path: &Path, spec: XyzSpec) -> Result<XyzReader> {
        let f = File::open(path).map_err(|e| Error::io(Io::Open, path, e))?;
        let mut flags = 0;
        if [Column::Nx, Column::Ny, Column::Nz]
            .iter()
            .all(|c| spec.columns.contains(c))
        {
            flags |= FLAG_HAS_NORMAL;
        }
        if spec.columns.contains(&Column::R) {
            flags |= FLAG_HAS_RGB;
        }
        let mut r = XyzReader {
            path: path.to_path_buf(),
            lines: BufReader::with_capacity(1 << 20, f),
            spec,
            line_no: 0,
            buf: String::new(),
            flags,
        };
        for _ in 0..r.spec.skip_lines {
            if !r.next_line()? {
                break;
            }
        }
        Ok(r)
    }

    fn next_line(&mut self) -> Result<bool> {
        self.buf.clear();
        let n = self.lines.read_line(&mut self.buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::InvalidData {
                Error::input_at(&self.path, self.line_no + 1, "line is not UTF-8 text")
            } else {
                Error::io(Io::Read, &self.path, e)
            }
        })?;
        self.line_no += 1;
        Ok(n > 0)
    }

    fn parse_line(&self, out: &mut Batch) -> Result<()> {
        let line = self.buf.trim();
        let fields: Vec<&str> = match self.spec.delimiter {
            Some(d) => line.split(d).map(str::trim).collect(),
            None => line
                .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
                .filter(|s| !s.is_empty())
                .collect(),
        };
        if fields.len() < self.spec.columns.len() {
            return Err(Error::input_at(
                &self.path,
                self.line_no,
                format!(
                    "{} fields but `columns` names {}; check `columns` and `delimiter` in region.toml",
                    fields.len(),
                    self.spec.columns.len()
                ),
            ));
        }
        let mut p = [0.0f64; 3];
        let mut a = PointRecord {
            flags: self.flags,
            ..Default::default()
        };
        let mut n = [0.0f32; 3];
        for (k, (col, text)) in self.spec.columns.iter().zip(&fields).enumerate() {
            if *col == Column::Skip {
                continue;
            }
            let v: f64 = text.parse().map_err(|_| {
                Error::input_at(
                    &self.path,
                    format!("{}:{}", self.line_no, k + 1),
                    format!("column `{}`: `{text}` is not a number", col.name()),
                )
            })?;
            let channel = |v: f64| -> u16 {
                if text.contains('.') {
                    (v.clamp(0.0, 1.0) * 65535.0).round() as u16
                } else if v <= 255.0 {
                    (v.max(0.0) as u16) * 257
                } else {
                    v.min(65535.0) as u16
                }
            };
            match col {
                Column::X => p[0] = v,
                Column::Y => p[1] = v,
                Column::Z => p[2] = v,
                Column::Intensity => a.intensity = v.clamp(0.0, 65535.0) as u16,
                Column::Class => a.class = v.clamp(0.0, 255.0) as u8,
                Column::R => a.rgb[0] = channel(v),
                Column::G => a.rgb[1] = channel(v),
                Column::B => a.rgb[2] = channel(v),
                Column::Nx => n[0] = v as f32,
                Column::Ny => n[1] = v as f32,
                Column::Nz => n[2] = v as f32,
                Column::Skip => {}
            }
        }
        if a.flags & FLAG_HAS_NORMAL != 0 {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let n = if len.is_finite() && len > 0.0 {
                [n[0] / len, n[1] / len, n[2] / len]
            } else {
                a.flags &= !FLAG_HAS_NORMAL;
                [0.0; 3]
            };
            out.push_with_normal(p, a, n);
        } else {
            out.push(p, a);
        }
        Ok(())
    }
}

impl PointReader for XyzReader {
    fn read(&mut self, max: usize, out: &mut Batch) -> Result<usize> {
        out.clear();
        while out.len() < max {
            if !self.next_line()? {
                break;
            }
            let t = self.buf.trim_start();
            if t.is_empty() || t.starts_with('#') || t.starts_with("//") {
                continue;
            }
            self.parse_line(out)?;
        }
        Ok(out.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read_all(text: &str, spec: XyzSpec) -> Result<Batch> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.xyz");
        std::fs::write(&p, text).unwrap();
        let mut r = XyzReader::open(&p, spec)?;
        let mut all = Batch::default();
        let mut b = Batch::default();
        while r.read(2, &mut b)? > 0 {
            for k in 0..b.len() {
                all.push_with_normal([b.x[k], b.y[k], b.z[k]], b.attrs[k], b.normal(k));
            }
        }
        Ok(all)
    }

    #[test]
    fn reads_columns_and_reports_bad_fields() {
        let spec = XyzSpec {
            columns: vec![
                Column::X,
                Column::Y,
                Column::Z,
                Column::Skip,
                Column::R,
                Column::G,
                Column::B,
            ],
            delimiter: Some(','),
            skip_lines: 1,
        };
        let b = read_all(
            "x,y,z,t,r,g,b\n1,2,3,9,255,0,128\n# note\n\n4,5,6,9,0.5,1.0,0\n",
            spec.clone(),
        )
        .unwrap();
        assert_eq!(b.len(), 2);
        assert_eq!((b.x[1], b.y[1], b.z[1]), (4.0, 5.0, 6.0));
        assert_eq!(b.attrs[0].rgb, [65535, 0, 128 * 257]);
        assert_eq!(b.attrs[1].rgb, [32768, 65535, 0]);
        let e = read_all("x\n1,2,abc,0,0,0,0\n", spec.clone())
            .unwrap_err()
            .to_string();
        assert!(
            e.ends_with("p.xyz:2:3: column `z`: `abc` is not a number"),
            "{e}"
        );
        let e = read_all("x\n1,2\n", spec).unwrap_err().to_string();
        assert!(e.contains(":2: 2 fields but `columns` names 7"), "{e}");
    }

    #[test]
    fn auto_delimiter_and_normals() {
        let spec = XyzSpec {
            columns: vec![
                Column::X,
                Column::Y,
                Column::Z,
                Column::Nx,
                Column::Ny,
                Column::Nz,
            ],
            ..Default::default()
        };
        let b = read_all("1 2 3 0 0 2\n1\t2;3, 0 0 0\n", spec).unwrap();
        assert_eq!(b.normal(0), [0.0, 0.0, 1.0]);
        assert_eq!(b.attrs[0].flags & FLAG_HAS_NORMAL, FLAG_HAS_NORMAL);
        assert_eq!(
            b.attrs[1].flags & FLAG_HAS_NORMAL,
            0,
            "zero normal is not a normal"
        );
    }
}
