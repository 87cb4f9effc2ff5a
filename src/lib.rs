//! beltrami: multi-scan patch-space Beltrami flow denoising of registered 3D scans.
pub mod grid;
pub mod io;
pub mod params;
pub mod scanset;
