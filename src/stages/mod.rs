//! The stages of `citytile build`, in the order they run; [`crate::build`] calls them.
//!
//! Each stage reads what the one before it wrote through the build folder's types
//! ([`crate::build_dir`], the chunk store's manifest) and calls the algorithms; no stage imports
//! another (`tests/module_graph.rs` checks it), and no algorithm imports a stage.
//!
//! | stage | reads | writes |
//! |---|---|---|
//! | [`ingest`] | the sources | the chunk store (`chunks/`, `manifest.json`) |
//! | [`mesh`] | the chunk store | solved and stitched tiles (`meshes/`, `meshes/index.json`) |
//! | [`quality`] | stitched tiles, chunk store | mesh-to-cloud distances for the report |
//! | [`lod`] | stitched tiles | published leaves and the quadtree (`lod/`, `lod/index.json`) |
//! | [`tiles`] | the quadtree, chunk store | GLBs (`tiles/`), `gltf/index.json`, the tileset |
//! | [`publish`] | the tileset | `tileset.json`, `versions/`, `published.json` |

pub mod ingest;
pub mod lod;
pub mod mesh;
pub mod publish;
pub mod quality;
pub mod tiles;
