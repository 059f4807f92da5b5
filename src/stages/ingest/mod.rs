//! Ingest: stream every source in bounded batches, reproject to the working CRS, filter, and
//! bin each point into every tile whose core-plus-skirt holds it, ending in the chunk store.
//!
//! The sources are found and read by [`crate::cloud`]; [`bins`] spills each worker's buffer,
//! grouped by tile, to disk; [`tracker`] says when a tile has all its points; [`store`] turns
//! spills into chunk files in point order; [`run`] drives it all.

pub mod bins;
pub mod colour;
pub mod run;
pub mod store;
pub mod tracker;

pub use run::{ingest, IngestOptions, IngestSummary};
