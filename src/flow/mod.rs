//! The method. [`driver`] runs a job (or a tiled job's planning pass and its tiles) and
//! [`outcome`] holds what it takes and gives back. Once per job `setup` estimates σ
//! (`sigma`), tells one unstructured cloud from scans (`unstructured`), registers the scans
//! against each other ([`registration`]) and builds the scales and the neighbour lists;
//! then `iterate` runs the passes, and `update` is one point's update as its named steps
//! (frame, radius, resample, metric, step, move, crease snap). The parts these compose: the
//! fusion of the scans' heights ([`fusion`]), thin parts (`thin_parts`, [`sheet`],
//! [`slab`]), creases ([`crease`], [`face_normals`]) and the adaptive radius ([`scale`]).
//! After the passes, [`twicing`] gives back the relief they smoothed away. A tile's steps compute
//! only the halo rows still needed (`taper`). [`kernel_bench`] times one point's update alone.

pub mod crease;
pub mod driver;
pub mod face_normals;
pub mod fusion;
mod iterate;
pub mod kernel_bench;
pub mod nearest;
pub mod outcome;
pub mod registration;
pub mod scale;
mod setup;
pub mod sheet;
mod sigma;
pub mod slab;
mod taper;
mod thin_parts;
pub mod twicing;
mod unstructured;
mod update;
