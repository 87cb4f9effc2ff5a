//! The method's parts that the driver (`pipeline`) composes: how the scans' heights are
//! fused at a point, and how the scans are refined against each other before the flow.

pub mod crease;
pub mod face_normals;
pub mod fusion;
pub mod registration;
pub mod scale;
pub mod sheet;
pub mod slab;
