//! Texturing from posed aerial images (issue 5) and orthophotos (issue 26): camera models and
//! poses, the COLMAP text model reader, georeferenced orthophotos read by window, view selection with a depth test, the texture atlas (UVs by projection, crops
//! packed into one image), colour levelling between views, the steps in order for one mesh
//! (`pipeline`, used by `citytile texture`) and for every LOD node of a build (`nodes`), and a
//! software renderer the synthetic tests compare renders with.

pub mod atlas;
pub mod camera;
pub mod colmap;
pub mod levelling;
pub mod nodes;
pub mod orientations;
pub mod ortho_warp;
pub mod orthophoto;
pub mod pipeline;
pub mod pixels;
pub mod point_raster;
pub mod render;
pub mod similarity;
pub mod views;
