//! beltrami: multi-scan patch-space Beltrami flow denoising of registered 3D scans.
//!
//! A library with a thin CLI on top. The pipeline: a YAML config
//! ([`io::config`]) names scan sets — PLY files ([`io::ply`]) with rigid poses
//! ([`scanset`]) — and parameters ([`params`]); [`job`] reads them, [`pipeline`]
//! denoises every target scan with every scan as a channel of the patch-space
//! Beltrami flow ([`beltrami`], Wetzler, Rosman & Kimmel 2012, Eq. 1 with n > 1),
//! and [`report`] says what happened; [`shard`] splits a run into shards and merges them.
//!
//! ```
//! use beltrami::params::{NoiseSigma, Params};
//! use beltrami::pipeline::{denoise, ScanInput, Silent, IDENTITY_ROTATION};
//! use beltrami::synthetic::{ring_sensors, rms_distance, scan, Rng, Shape};
//!
//! let shape = Shape::Sphere { centre: [0.0; 3], radius: 1.0 };
//! let mut rng = Rng::new(7);
//! let sensors = ring_sensors(3, 4.0, 0.2, 60, 0.6);
//! let scans: Vec<_> = sensors.iter().map(|s| scan(&shape, s, 0.01, &mut rng).0).collect();
//! let inputs: Vec<ScanInput> = scans
//!     .iter()
//!     .zip(&sensors)
//!     .map(|(p, s)| ScanInput { name: "view", points: p, sensor: s.position, rotation: IDENTITY_ROTATION, weight: None, sigma: None })
//!     .collect();
//! let mut params = Params::default();
//! params.noise_sigma = NoiseSigma::Given(0.01);
//! let out = denoise(&inputs, &[0, 1, 2], &params, &Silent).unwrap();
//! let before: f64 = scans.iter().map(|p| rms_distance(&shape, p)).sum();
//! let after: f64 = out.positions.iter().map(|p| rms_distance(&shape, p)).sum();
//! assert!(after < 0.7 * before);
//! ```
pub mod beltrami;
pub mod eval;
pub mod flow;
pub mod frame;
pub mod grid;
pub mod interscan;
pub mod io;
pub mod job;
pub mod lab;
pub mod mesh;
pub mod neighborhood;
pub mod noise;
pub mod normals;
pub mod params;
pub mod pipeline;
pub mod quadric;
pub mod report;
pub mod resources;
pub mod scanset;
pub mod shard;
pub mod synth;
pub mod synthetic;
pub mod tiles;
