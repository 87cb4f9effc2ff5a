//! File formats: PLY clouds, YAML configs, Stanford `.conf` registrations.
pub mod atomic;
pub mod conf;
pub mod config;
pub mod ply;
