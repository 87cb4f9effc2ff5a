//! Resampling of scattered local heights onto the shared local-frame grid:
//! piecewise-linear on a 2D Delaunay triangulation (the reference) or a
//! normalised Gaussian splat.
pub mod delaunay;
pub mod scan_mesh;
pub mod splat;
