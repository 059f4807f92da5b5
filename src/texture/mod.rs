//! Texturing from posed aerial images (issue 5): camera models and poses, the COLMAP text
//! model reader, view selection with a depth test, the texture atlas (UVs by projection, crops
//! packed into one image), colour levelling between views, and a software renderer the
//! synthetic tests compare renders with. The build stage that textures every tile is not in
//! this release.

pub mod atlas;
pub mod camera;
pub mod colmap;
pub mod levelling;
pub mod render;
pub mod run;
pub mod similarity;
pub mod views;
