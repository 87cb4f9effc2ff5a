//! The lab: synthetic test objects with exact ground truth, beside the virtual range
//! scanner ([`crate::synth`]), the built-in meshes ([`crate::mesh`]) and the metrics
//! ([`crate::eval`]).
//!
//! - [`cloud`]: single unstructured clouds: area-weighted uniform or Poisson-disk samples of
//!   a mesh with isotropic 3D Gaussian noise (no sensor, no rays), written as a set that
//!   `beltrami eval` scores against the mesh (`beltrami synth --unstructured`).
//! - [`shapes`]: built-in meshes with thin parts (`tube`, `chair`, `plate`), registered in
//!   [`Mesh::builtin`](crate::mesh::Mesh::builtin).
pub mod cloud;
pub mod shapes;
