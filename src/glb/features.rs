//! The class of every vertex as glTF feature IDs (`EXT_mesh_features`) with a property table
//! naming the classes (`EXT_structural_metadata`), so CesiumJS, Cesium for Unity and other 3D
//! Tiles clients can style, hide or pick buildings apart from the ground.
//!
//! Each primitive gets a `_FEATURE_ID_0` vertex attribute (unsigned byte, padded to 4 bytes
//! per vertex as glTF 2.0 §3.6.2.4 asks) whose value is a row of the GLB's property table;
//! the table has one row per class present, in code order, with the class `code` (ASPRS) and
//! its `name`. The trees' primitive uses the row of high vegetation (ASPRS 5).

use crate::vertex_classes::class_name;
use serde_json::{json, Value};

/// The schema's class of the property table.
pub const CLASS: &str = "surfaceClass";

/// The feature ID set's label (see [`Features::primitive_extension`]).
pub const LABEL: &str = "surfaceClass";

/// The code the trees' primitive is given (ASPRS high vegetation).
pub const TREE_CODE: u8 = 5;

/// One GLB's feature IDs and property table rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    /// The class code of each row, ascending.
    pub codes: Vec<u8>,
    /// Per vertex of the surface primitive: its row.
    pub surface: Vec<u8>,
    /// The trees' row, when the GLB has trees.
    pub trees: Option<u8>,
}

impl Features {
    /// The features of a GLB whose surface vertices have the class codes `surface`, with a
    /// trees' primitive when `trees`.
    pub fn new(surface: &[u8], trees: bool) -> Features {
        let mut present = [false; 256];
        for &c in surface {
            present[c as usize] = true;
        }
        if trees {
            present[TREE_CODE as usize] = true;
        }
        let codes: Vec<u8> = (0..=255u8).filter(|&c| present[c as usize]).collect();
        let mut row = [0u8; 256];
        for (r, &c) in codes.iter().enumerate() {
            row[c as usize] = r as u8;
        }
        Features {
            surface: surface.iter().map(|&c| row[c as usize]).collect(),
            trees: trees.then_some(row[TREE_CODE as usize]),
            codes,
        }
    }

    /// Rows per vertex as the attribute's bytes: one byte and three of padding each.
    pub fn attribute(rows: impl Iterator<Item = u8>) -> Vec<u8> {
        rows.flat_map(|r| [r, 0, 0, 0]).collect()
    }

    /// The property table's buffers: the codes (one byte per row), the names' UTF-8 bytes and
    /// their `UINT32` string offsets (rows + 1).
    pub fn table_buffers(&self) -> [Vec<u8>; 3] {
        let mut names = Vec::new();
        let mut offsets: Vec<u32> = vec![0];
        for &c in &self.codes {
            names.extend_from_slice(class_name(c).as_bytes());
            offsets.push(names.len() as u32);
        }
        [
            self.codes.clone(),
            names,
            offsets.iter().flat_map(|o| o.to_le_bytes()).collect(),
        ]
    }

    /// The primitive extension: one feature ID set from attribute 0, rows of table 0. CesiumJS
    /// names the set by its label in the shaders it generates (`featureIds.<label>`), so the
    /// label must be a GLSL identifier that is not a reserved word: "class" is one, and with
    /// it every custom shader or style on the tiles failed to compile.
    pub fn primitive_extension(&self) -> Value {
        json!({
            "featureIds": [{
                "featureCount": self.codes.len(),
                "attribute": 0,
                "propertyTable": 0,
                "label": LABEL
            }]
        })
    }

    /// The root extension: the schema and the property table, whose `code`, `name` and its
    /// string offsets are the buffer views `views`.
    pub fn root_extension(&self, views: [usize; 3]) -> Value {
        json!({
            "schema": {
                "id": "citytile",
                "classes": {
                    CLASS: {
                        "name": "Surface class",
                        "description": "The class of the nearest stored point (ASPRS LAS 1.4 codes, or the source's own).",
                        "properties": {
                            "code": {
                                "description": "Class code",
                                "type": "SCALAR",
                                "componentType": "UINT8"
                            },
                            "name": {
                                "description": "Class name",
                                "type": "STRING"
                            }
                        }
                    }
                }
            },
            "propertyTables": [{
                "name": "classes",
                "class": CLASS,
                "count": self.codes.len(),
                "properties": {
                    "code": { "values": views[0] },
                    "name": { "values": views[1], "stringOffsets": views[2] }
                }
            }]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// GLSL ES 3.00 keywords and reserved words (section 3.8) a label might collide with.
    #[test]
    fn the_label_is_a_glsl_identifier() {
        let reserved = [
            "class",
            "struct",
            "union",
            "enum",
            "template",
            "namespace",
            "public",
            "static",
            "input",
            "output",
            "filter",
            "sample",
            "attribute",
            "varying",
            "uniform",
            "in",
            "out",
        ];
        assert!(!reserved.contains(&LABEL));
        assert!(!LABEL.starts_with("gl_") && !LABEL.contains("__"));
        assert!(LABEL.chars().next().unwrap().is_ascii_alphabetic());
        assert!(LABEL.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'));
    }

    #[test]
    fn rows_are_the_present_classes_in_code_order() {
        let f = Features::new(&[6, 2, 2, 9, 6], true);
        assert_eq!(f.codes, [2, 5, 6, 9]);
        assert_eq!(f.surface, [2, 0, 0, 3, 2]);
        assert_eq!(f.trees, Some(1));
        let [codes, names, offsets] = f.table_buffers();
        assert_eq!(codes, [2, 5, 6, 9]);
        let text = String::from_utf8(names).unwrap();
        assert_eq!(text, "groundhigh vegetationbuildingwater");
        let o: Vec<u32> = offsets
            .chunks(4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(o, [0, 6, 21, 29, 34]);
        assert_eq!(
            Features::attribute([1u8, 3].into_iter()),
            [1, 0, 0, 0, 3, 0, 0, 0]
        );
        let no_trees = Features::new(&[2], false);
        assert_eq!((no_trees.codes, no_trees.trees), (vec![2], None));
    }
}
