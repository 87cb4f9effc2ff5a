//! Resampling of scattered local heights onto the shared local-frame grid.
pub mod delaunay;
