//! Texturing from posed aerial images (issue 5): camera models and poses, the COLMAP text
//! model reader, view selection with a depth test, the texture atlas (UVs by projection, crops
//! packed into one image) and a software renderer the synthetic tests compare renders with.
//! Colour levelling and the build stage that textures every tile are not in this release.

pub mod atlas;
pub mod camera;
pub mod colmap;
pub mod render;
pub mod views;
