//! The method's parts that the driver (`pipeline`) composes: how the scans' heights are
//! fused at a point, and how the scans are refined against each other before the flow;
//! and what the driver takes and gives back ([`outcome`]).

pub mod crease;
pub mod face_normals;
pub mod fusion;
pub mod outcome;
pub mod registration;
pub mod scale;
pub(crate) mod setup;
pub mod sheet;
pub(crate) mod sigma;
pub mod slab;
pub(crate) mod unstructured;
