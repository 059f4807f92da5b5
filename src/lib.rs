//! # citytile
//!
//! Turns city-scale point clouds (LAS/LAZ, PLY, XYZ) into streamable 3D cities. This crate holds
//! the pipeline stages; the `citytile` binary only parses the command line and calls them.
//!
//! Data flows one way: [`config`] reads `region.toml` → [`plan`] lays out the grid and reads the
//! sources' headers → [`ingest`] streams the points into the chunk store (see the `tiling`
//! crate). Meshing, seams, LOD and 3D Tiles output build on the chunk store.

pub mod ball_pivoting;
pub mod build;
pub mod build_dir;
pub mod classes;
pub mod cloud;
pub mod compare;
pub mod config;
pub mod coverage;
pub mod error;
pub mod eval;
pub mod file_digests;
pub mod glb;
pub mod greedy;
pub mod ingest;
pub mod json_cache;
pub mod lod;
pub mod memory;
pub mod mesh;
pub mod mesh_file;
pub mod meshing;
pub mod normals;
pub mod oriented;
pub mod pieces;
pub mod plan;
pub mod ply_binary;
pub mod poisson;
pub mod publish;
pub mod quality;
pub mod reconstruct;
pub mod region_eval;
pub mod remote;
pub mod report_image;
pub mod seams;
pub mod serve;
pub mod simplify;
pub mod skirts;
pub mod texture;
pub mod texture_command;
pub mod tiles3d;
pub mod trees;
pub mod vec3;
pub mod vertex_classes;
pub mod vertex_colours;

#[cfg(test)]
mod test_rng;

pub use error::{Error, Result};
