//! # citytile
//!
//! Turns city-scale point clouds (LAS/LAZ, PLY, XYZ) into streamable 3D cities. This crate holds
//! the pipeline stages; the `citytile` binary only parses the command line and calls them.
//!
//! Data flows one way: [`config`] reads `region.toml` → [`plan`] lays out the grid and reads the
//! sources' headers → [`build`] runs the [`stages`] in order (ingest into the chunk store of the
//! `tiling` crate, mesh, quality, LOD, tiles, publish), each reading what the one before wrote
//! through [`build_dir`]. The stages call the algorithms (`normals`, `poisson`, `seams`,
//! `simplify`, `skirts`, `glb`, `texture`, …), which import no stage.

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
pub mod json_cache;
pub mod memory;
pub mod mesh;
pub mod mesh_file;
pub mod normals;
pub mod oriented;
pub mod pieces;
pub mod plan;
pub mod ply_binary;
pub mod poisson;
pub mod reconstruct;
pub mod region_eval;
pub mod remote;
pub mod report_image;
pub mod seams;
pub mod serve;
pub mod simplify;
pub mod skirts;
pub mod stages;
pub mod texture;
pub mod texture_command;
pub mod trees;
pub mod vertex_classes;
pub mod vertex_colours;

#[cfg(test)]
mod test_rng;

pub use error::{Error, Result};
