//! Binary PLY elements decoded straight from bytes, once `ply-rs-bw` has parsed the header.
//!
//! ply-rs-bw hands over an element one property at a time through a name-keyed callback, or as
//! a `LinkedHashMap` per element; on a million-point cloud or a two-million-face mesh that costs
//! several times the reading itself. The records of a binary PLY are the header's properties in
//! order, scalars at their size and lists as a count followed by that many items (PLY format,
//! Turk 1994), so one pass over the bytes with the header's types decodes them exactly as
//! ply-rs-bw would.

use ply_rs_bw::ply::{ElementDef, Property, PropertyType, ScalarType};

/// Bytes of one scalar.
pub fn size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// The scalar of type `t` at the start of `b` (at least [`size`] bytes).
pub fn scalar(b: &[u8], t: &ScalarType, big_endian: bool) -> Property {
    macro_rules! num {
        ($ty:ty, $n:expr) => {{
            let a: [u8; $n] = b[..$n].try_into().expect("caller checked the size");
            if big_endian {
                <$ty>::from_be_bytes(a)
            } else {
                <$ty>::from_le_bytes(a)
            }
        }};
    }
    match t {
        ScalarType::Char => Property::Char(b[0] as i8),
        ScalarType::UChar => Property::UChar(b[0]),
        ScalarType::Short => Property::Short(num!(i16, 2)),
        ScalarType::UShort => Property::UShort(num!(u16, 2)),
        ScalarType::Int => Property::Int(num!(i32, 4)),
        ScalarType::UInt => Property::UInt(num!(u32, 4)),
        ScalarType::Float => Property::Float(num!(f32, 4)),
        ScalarType::Double => Property::Double(num!(f64, 8)),
    }
}

/// A scalar property as a number (lists: `None`).
pub fn number(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v as f64,
        Property::UChar(v) => v as f64,
        Property::Short(v) => v as f64,
        Property::UShort(v) => v as f64,
        Property::Int(v) => v as f64,
        Property::UInt(v) => v as f64,
        Property::Float(v) => v as f64,
        Property::Double(v) => v,
        _ => return None,
    })
}

/// One property of a record.
pub enum Field<'a> {
    /// A scalar.
    Scalar(Property),
    /// A list of `count` items of type `item`, stored in `data`.
    List {
        /// Item type.
        item: ScalarType,
        /// Items.
        count: usize,
        /// The items' bytes.
        data: &'a [u8],
    },
}

impl Field<'_> {
    /// Item `k` of a list as an integer (`None` for scalars, floats or past the end).
    pub fn index(&self, k: usize, big_endian: bool) -> Option<i64> {
        let Field::List { item, count, data } = self else {
            return None;
        };
        if k >= *count || matches!(item, ScalarType::Float | ScalarType::Double) {
            return None;
        }
        let s = size(item);
        number(&scalar(&data[k * s..], item, big_endian)).map(|v| v as i64)
    }
}

/// The record size when every property is a scalar.
pub fn fixed_size(def: &ElementDef) -> Option<usize> {
    def.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => Some(size(t)),
            PropertyType::List(..) => None,
        })
        .sum()
}

/// Decodes the record of `def` at the start of `b`, calling `f(property index, field)` for each
/// property in header order; returns the bytes it takes, or `None` when `b` ends first.
pub fn record(
    b: &[u8],
    def: &ElementDef,
    big_endian: bool,
    mut f: impl FnMut(usize, Field<'_>),
) -> Option<usize> {
    let mut at = 0usize;
    for (i, p) in def.properties.values().enumerate() {
        match &p.data_type {
            PropertyType::Scalar(t) => {
                let s = size(t);
                let bytes = b.get(at..at + s)?;
                f(i, Field::Scalar(scalar(bytes, t, big_endian)));
                at += s;
            }
            PropertyType::List(ct, item) => {
                let cs = size(ct);
                let c = number(&scalar(b.get(at..at + cs)?, ct, big_endian))?;
                if c.is_nan() || c < 0.0 {
                    return None;
                }
                let count = c as usize;
                at += cs;
                let len = count.checked_mul(size(item))?;
                let data = b.get(at..at.checked_add(len)?)?;
                f(
                    i,
                    Field::List {
                        item: item.clone(),
                        count,
                        data,
                    },
                );
                at += len;
            }
        }
    }
    Some(at)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ply_rs_bw::ply::{DefaultElement, PropertyDef};

    fn def() -> ElementDef {
        let mut d = ElementDef::new("face".into());
        for (n, t) in [
            ("flags", PropertyType::Scalar(ScalarType::UShort)),
            (
                "vertex_indices",
                PropertyType::List(ScalarType::UChar, ScalarType::Int),
            ),
            ("w", PropertyType::Scalar(ScalarType::Double)),
        ] {
            d.properties.insert(n.into(), PropertyDef::new(n.into(), t));
        }
        d
    }

    /// The decoder agrees with ply-rs-bw's own element reader on both byte orders.
    #[test]
    fn matches_ply_rs_bw() {
        let d = def();
        for big in [false, true] {
            let mut b = Vec::new();
            let put = |b: &mut Vec<u8>, le: &[u8], be: &[u8]| {
                b.extend_from_slice(if big { be } else { le })
            };
            put(&mut b, &7u16.to_le_bytes(), &7u16.to_be_bytes());
            b.push(4);
            for i in [3i32, -1, 70000, 5] {
                put(&mut b, &i.to_le_bytes(), &i.to_be_bytes());
            }
            put(&mut b, &2.5f64.to_le_bytes(), &2.5f64.to_be_bytes());
            let parser = ply_rs_bw::parser::Parser::<DefaultElement>::new();
            let theirs = if big {
                parser.read_big_endian_element(&mut &b[..], &d)
            } else {
                parser.read_little_endian_element(&mut &b[..], &d)
            }
            .expect("ply-rs-bw reads it");
            let mut ours = Vec::new();
            let used = record(&b, &d, big, |i, f| {
                ours.push((
                    i,
                    f.index(1, big),
                    match f {
                        Field::Scalar(p) => Some(p),
                        Field::List { .. } => None,
                    },
                ))
            })
            .expect("complete record");
            assert_eq!(used, b.len());
            assert_eq!(ours[0].2, theirs.get("flags").cloned());
            assert_eq!(ours[1].1, Some(-1));
            assert_eq!(ours[2].2, theirs.get("w").cloned());
            assert_eq!(
                theirs.get("vertex_indices"),
                Some(&Property::ListInt(vec![3, -1, 70000, 5]))
            );
            // Every shorter prefix is incomplete.
            for n in 0..b.len() {
                assert!(record(&b[..n], &d, big, |_, _| ()).is_none(), "{n}");
            }
        }
        assert_eq!(fixed_size(&d), None);
    }
}
