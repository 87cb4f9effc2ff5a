//! A virtual range scanner: registered scan sets of a triangle mesh with known ground truth.
//!
//! [`generate`] places sensors around a mesh ([`Views`]), casts a regular angular grid of
//! rays from each one against the mesh (first hit kept, misses give nothing), adds depth
//! noise along each ray ([`Sigma`], optionally growing with range and grazing angle), an
//! optional fraction of outliers, an optional smooth per-scan depth bias (calibration
//! warp), and optionally perturbs the poses it *writes* (mis-registration).
//! [`SynthSet::write`] writes a folder that `beltrami run set.yaml` processes as is,
//! together with the ground truth:
//!
//! ```text
//! scans/<name>.ply    noisy points, sensor frame (double x y z, float range)
//! clean/<name>.ply    the same rays without noise, sensor frame (double x y z, float range,
//!                     uchar outlier = 1 where the noisy point is an outlier); row i of a clean
//!                     file is the clean point of row i of the scan file
//! clean_world.ply     every clean point in the world frame (true poses), uint scan index
//! gt.ply              the mesh (world frame)
//! set.yaml            a version 1 config: the scans with their written poses, noise_sigma,
//!                     output out/denoised.ply and out/scans/
//! meta.json           every parameter, the seed, true and written poses, counts, σ, …
//! ```
//!
//! # Conventions
//!
//! - **Sensor frame:** the sensor sits at the origin looking down −z, x right, y up. A
//!   pose maps sensor → world, `p_world = R · p + t`, so `t` is the sensor position.
//! - **Ray grid:** `rays.0 × rays.1` directions regular in angle: column `i` has azimuth
//!   `a = (i / (nx − 1) − ½) · fov`, row `j` elevation `e = (½ − j / (ny − 1)) · fov`
//!   (row 0 at the top), direction `(sin a · cos e, sin e, −cos a · cos e)`. Points are
//!   kept in ray order (row-major). The field of view (full angle, the same on both axes)
//!   is given, or per sensor `2 · asin(r / d) · 1.05`, just covering the mesh's bounding
//!   sphere (radius `r`) from distance `d`.
//! - **Noise:** the noisy range is `ρ + σ_ray · z`, `z` standard normal, with
//!   `σ_ray = σ · (ρ / ρ_ref)^a · (1 / max(cos θ, 0.2))^b`; the range term (`a`) and the
//!   grazing term (`b`, θ between the ray and the triangle normal) are off unless given.
//!   `ρ_ref` is the ring/turntable distance, or the mean sensor distance to the
//!   bounding-sphere centre for explicit poses (`3 r` if that is 0). `σ` is absolute (world units) or relative
//!   to the bounding-sphere radius; the absolute value is [`SynthSet::sigma_abs`] and the
//!   config's `noise_sigma`.
//! - **Outliers:** each ray is an outlier with probability `outlier_fraction`; its point is
//!   displaced *along the ray* by a uniform offset in `[−0.1 r, 0.1 r]` (instead of the
//!   Gaussian noise), so it stays on the sensor's line of sight, as real range outliers do.
//! - **Image coordinates:** ray (column `i`, row `j`) has `u = 2 i / (nx − 1) − 1` and
//!   `v = 1 − 2 j / (ny − 1)` (0 on an axis with one ray), so `u, v ∈ [−1, 1]`, `u = −1`
//!   at the left column, `v = +1` at the top row; equivalently `u = 2 a / fov`,
//!   `v = 2 e / fov` with the azimuth `a` and elevation `e` above. [`image_uv`] gives them
//!   for a ray, [`SynthScan::point_uv`] for a point, [`image_uv_of_direction`] for a
//!   sensor-frame point read from a file.
//! - **Calibration warp:** with [`SynthSpec::warp`], each scan's ranges carry a smooth
//!   depth bias `b(u, v) = Σ_{i+j≤2} a_ij P_i(u) P_j(v)` (Legendre polynomials `P_0 = 1`,
//!   `P_1 = x`, `P_2 = (3x² − 1)/2`; six terms in the order of [`WARP_TERMS`]). The
//!   coefficients are standard normal draws from (seed, scan), scaled so that the RMS of
//!   `b` over the scan's hits (its points, outliers included) is the requested value
//!   (absolute, or relative to `r`); a scan without hits gets a zero field. The noisy
//!   range is `ρ + σ_ray · z + b(u, v)` (an outlier's `ρ + offset + b(u, v)`); the clean
//!   point stays the true hit. [`SynthScan::warp_coefficients`] and
//!   [`SynthScan::warp_rms`] record the field, [`warp_bias`] evaluates it.
//! - **Mis-registration:** each written pose is the true pose followed by a world-frame
//!   perturbation about the bounding-sphere centre `c`: `p ↦ ΔR (p − c) + c + Δt`, with
//!   `ΔR` a rotation by an angle uniform in `[0, θ]` about a uniformly random axis and `Δt`
//!   of length uniform in `[0, t]` in a uniformly random direction. The points are made
//!   with the true pose; only the config (and `meta.json`'s `written_pose`) sees the
//!   perturbed one. A clean point at distance `s` from `c` is thus moved by at most
//!   `2 sin(θ/2) · s + t`.
//! - **Views per point:** for each clean point, the number of scans with a clean point
//!   within two of that scan's sample spacings (angular step × mean range) of it, its own
//!   scan included; [`SynthSet::mean_views_per_point`] is the mean over all clean points.
//!
//! # Determinism
//!
//! All randomness comes from [`SynthSpec::seed`]: every ray draws from its own generator
//! seeded from (seed, scan, ray index), and every scan's pose perturbation and warp
//! coefficients from their own (seed, scan) streams, so the result is the same for any
//! number of threads, the same spec and seed give byte-identical files, and turning the
//! warp on changes no noise draw: a set with zero warp has the same scan, clean and config
//! files as one without (`meta.json` then records the zero field).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::io::atomic::write_atomically;
use crate::io::ply::{write_ply, Column, ColumnData, Encoding, PlyCloud, PlyError, ScalarType};
use crate::mesh::{Mesh, MeshError, MeshIndex};
use crate::scanset::Pose;
use crate::synthetic::Rng;

/// Elevation rings of [`Views::turntable`], degrees: one above, one below the equator.
pub const DEFAULT_TURNTABLE_ELEVATIONS_DEG: [f64; 2] = [20.0, -15.0];

/// Default sensor distance, in bounding-sphere radii.
pub const DEFAULT_DISTANCE_RADII: f64 = 3.0;

/// Margin on the default field of view over the bounding sphere's angular diameter.
pub const FOV_MARGIN: f64 = 1.05;

/// Floor on `cos θ` in the grazing-angle noise term.
pub const GRAZING_COS_FLOOR: f64 = 0.2;

/// Largest outlier offset along the ray, in bounding-sphere radii.
pub const OUTLIER_OFFSET_RADII: f64 = 0.1;

/// Coverage tolerance of the views-per-point count, in sample spacings.
pub const COVERAGE_SPACINGS: f64 = 2.0;

/// Most rays per side of a sensor's grid.
pub const MAX_RAYS_PER_SIDE: usize = 20_000;

/// Most sensors.
pub const MAX_VIEWS: usize = 10_000;

/// The `(i, j)` Legendre degrees of the calibration-warp terms `a_ij P_i(u) P_j(v)`, in the
/// order of [`SynthScan::warp_coefficients`] (and `meta.json`'s `warp_coefficients`).
pub const WARP_TERMS: [(usize, usize); 6] = [(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)];

/// Where the sensors are.
#[derive(Debug, Clone, PartialEq)]
pub enum Views {
    /// `count` sensors evenly spaced on a circle around the vertical (y) axis through the
    /// bounding-sphere centre, raised by `elevation_deg`, each looking at the centre; the
    /// first one on the +z side.
    Ring {
        /// Number of sensors.
        count: usize,
        /// Elevation above the horizontal plane through the centre, degrees, in [−90, 90].
        elevation_deg: f64,
        /// Distance to the centre, world units; default 3 × the bounding radius.
        distance: Option<f64>,
    },
    /// A lab turntable: `count` sensors spread over rings at the given elevations (the
    /// first rings take the remainder), each ring evenly spaced in azimuth and ring `k` of
    /// `m` offset by `k / m` of its step, so the rings interleave.
    Turntable {
        /// Number of sensors in all.
        count: usize,
        /// Elevation of each ring, degrees, in [−90, 90]; at least one.
        elevations_deg: Vec<f64>,
        /// Distance to the centre, world units; default 3 × the bounding radius.
        distance: Option<f64>,
    },
    /// Explicit sensor → world poses (sensor looking down its −z axis).
    Poses(Vec<Pose>),
}

impl Views {
    /// A turntable of `count` views on the default rings (+20° and −15°) at the default
    /// distance.
    pub fn turntable(count: usize) -> Views {
        Views::Turntable {
            count,
            elevations_deg: DEFAULT_TURNTABLE_ELEVATIONS_DEG.to_vec(),
            distance: None,
        }
    }

    fn count(&self) -> usize {
        match self {
            Views::Ring { count, .. } | Views::Turntable { count, .. } => *count,
            Views::Poses(p) => p.len(),
        }
    }
}

/// Depth noise level along the rays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sigma {
    /// Standard deviation in world units.
    Absolute(f64),
    /// Standard deviation as a fraction of the bounding-sphere radius (0.01 = 1 %).
    Relative(f64),
}

/// Everything [`generate`] needs besides the mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    /// Sensor placement.
    pub views: Views,
    /// Rays per sensor: (columns, rows); each at least 1.
    pub rays: (usize, usize),
    /// Full field of view per axis, degrees, in (0, 179]; default: cover the bounding
    /// sphere from each sensor (see the module docs).
    pub fov_deg: Option<f64>,
    /// Depth noise σ at the reference range and normal incidence; ≥ 0.
    pub sigma: Sigma,
    /// Exponent `a` of the range term `(ρ / ρ_ref)^a`; off when `None`.
    pub range_exponent: Option<f64>,
    /// Exponent `b` of the grazing term `(1 / max(cos θ, 0.2))^b`; off when `None`.
    pub grazing_exponent: Option<f64>,
    /// Probability that a ray's point is an outlier, in [0, 1].
    pub outlier_fraction: f64,
    /// Mis-registration of the written poses: (largest rotation in degrees, largest
    /// translation in world units); off when `None`.
    pub misregistration: Option<(f64, f64)>,
    /// RMS over each scan's hits of its smooth depth bias (calibration warp, see the module
    /// docs), absolute or relative to the bounding radius; ≥ 0; off when `None`.
    pub warp: Option<Sigma>,
    /// The seed of all randomness.
    pub seed: u64,
    /// What the mesh is (`sphere`, a file name, …), for `meta.json` and `set.yaml`.
    pub mesh_name: String,
}

impl Default for SynthSpec {
    /// A 12-view turntable, 200 × 200 rays, σ = 1 % of the radius, nothing else, seed 0.
    fn default() -> Self {
        SynthSpec {
            views: Views::turntable(12),
            rays: (200, 200),
            fov_deg: None,
            sigma: Sigma::Relative(0.01),
            range_exponent: None,
            grazing_exponent: None,
            outlier_fraction: 0.0,
            misregistration: None,
            warp: None,
            seed: 0,
            mesh_name: "mesh".to_string(),
        }
    }
}

/// One simulated scan. All point arrays are parallel, in ray order.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthScan {
    /// `scan_000`, `scan_001`, …
    pub name: String,
    /// The pose the points were made with.
    pub true_pose: Pose,
    /// The pose written to the config (the true one unless mis-registered).
    pub written_pose: Pose,
    /// Rotation angle of the perturbation, degrees (0 without mis-registration).
    pub perturbation_deg: f64,
    /// Translation of the perturbation, world units (zero without mis-registration).
    pub perturbation_translation: [f64; 3],
    /// Full field of view of both axes, degrees.
    pub fov_deg: f64,
    /// Noisy points, sensor frame.
    pub points: Vec<[f64; 3]>,
    /// The rays' first hits on the mesh, sensor frame.
    pub clean: Vec<[f64; 3]>,
    /// Noisy ranges (distance of each noisy point from the sensor along its ray).
    pub ranges: Vec<f64>,
    /// σ of each ray's Gaussian depth noise (also given for outliers, which do not use it).
    pub ray_sigma: Vec<f64>,
    /// Whether each point is an outlier.
    pub outlier: Vec<bool>,
    /// Sample spacing at the mean range: angular step × mean clean range.
    pub sample_spacing: f64,
    /// The ray grid, (columns, rows), as in [`SynthSpec::rays`].
    pub rays: (usize, usize),
    /// Each point's ray index `j · columns + i` (column `i`, row `j`).
    pub ray_index: Vec<u32>,
    /// Coefficients `a_ij` of the depth bias field, in the order of [`WARP_TERMS`], world
    /// units; all zero without warp.
    pub warp_coefficients: [f64; 6],
    /// RMS of the depth bias over the scan's points (as achieved; 0 without warp or hits).
    pub warp_rms: f64,
}

impl SynthScan {
    /// Image coordinates `(u, v)` of point `k` (see the module docs).
    ///
    /// # Panics
    ///
    /// If `k` is not a point index.
    pub fn point_uv(&self, k: usize) -> [f64; 2] {
        image_uv(self.ray_index[k] as usize, self.rays)
    }

    /// The depth bias of point `k`: [`warp_bias`] at its `(u, v)` (0 without warp).
    ///
    /// # Panics
    ///
    /// If `k` is not a point index.
    pub fn point_bias(&self, k: usize) -> f64 {
        let [u, v] = self.point_uv(k);
        warp_bias(&self.warp_coefficients, u, v)
    }
}

/// Legendre polynomial `P_n(x)` for `n ≤ 2`.
fn legendre(n: usize, x: f64) -> f64 {
    match n {
        0 => 1.0,
        1 => x,
        _ => 1.5 * x * x - 0.5,
    }
}

/// The six basis values `P_i(u) P_j(v)` in the order of [`WARP_TERMS`].
fn warp_basis(u: f64, v: f64) -> [f64; 6] {
    WARP_TERMS.map(|(i, j)| legendre(i, u) * legendre(j, v))
}

/// The calibration-warp depth bias `b(u, v) = Σ a_ij P_i(u) P_j(v)` of a scan with
/// coefficients `a` ([`SynthScan::warp_coefficients`], `meta.json`'s `warp_coefficients`)
/// at image coordinates `(u, v)` (see the module docs).
pub fn warp_bias(a: &[f64; 6], u: f64, v: f64) -> f64 {
    warp_basis(u, v).iter().zip(a).map(|(b, a)| a * b).sum()
}

fn grid_coordinate(i: usize, n: usize) -> f64 {
    if n < 2 {
        0.0
    } else {
        2.0 * i as f64 / (n - 1) as f64 - 1.0
    }
}

/// Image coordinates `(u, v)` of ray `ray = j · rays.0 + i` (column `i`, row `j`) of a
/// `rays` grid: `u = 2 i / (nx − 1) − 1`, `v = 1 − 2 j / (ny − 1)`, 0 on an axis with one
/// ray.
pub fn image_uv(ray: usize, rays: (usize, usize)) -> [f64; 2] {
    let nx = rays.0.max(1);
    let (i, j) = (ray % nx, ray / nx);
    [grid_coordinate(i, rays.0), -grid_coordinate(j, rays.1)]
}

/// Image coordinates `(u, v)` of the ray through sensor-frame point `p` (not the origin)
/// of a scan with full field of view `fov_deg` (`meta.json`'s `fov_deg`): `u = 2 a / fov`,
/// `v = 2 e / fov` with azimuth `a = atan2(x, −z)` and elevation `e = atan2(y, √(x² + z²))`.
/// For a point of a scan's grid this is [`image_uv`] of its ray up to rounding (about
/// 1e-12 from the degrees in `meta.json`).
pub fn image_uv_of_direction(p: [f64; 3], fov_deg: f64) -> [f64; 2] {
    let fov = fov_deg.to_radians();
    let a = p[0].atan2(-p[2]);
    let e = p[1].atan2(p[0].hypot(p[2]));
    [2.0 * a / fov, 2.0 * e / fov]
}

/// A generated scan set with its ground truth.
#[derive(Debug, Clone)]
pub struct SynthSet {
    /// The ground-truth mesh, world frame.
    pub mesh: Mesh,
    /// The scans, in sensor order.
    pub scans: Vec<SynthScan>,
    /// The true absolute σ (at the reference range and normal incidence).
    pub sigma_abs: f64,
    /// Reference range `ρ_ref` of the range term.
    pub reference_range: f64,
    /// Bounding-sphere centre and radius of the mesh.
    pub bounding_sphere: ([f64; 3], f64),
    /// Mean number of scans seeing each clean point (see the module docs); 0 without points.
    pub mean_views_per_point: f64,
    /// `views_histogram[k]`: how many clean points are seen by exactly `k` scans.
    pub views_histogram: Vec<usize>,
    /// The spec it was made from.
    pub spec: SynthSpec,
}

/// Why a scan set could not be generated or written.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A spec field is out of range.
    #[error("invalid synth spec: {0}")]
    InvalidSpec(String),
    /// The mesh cannot be indexed.
    #[error("mesh: {0}")]
    Mesh(#[from] MeshError),
    /// The mesh has no extent (or non-finite vertices).
    #[error("mesh is degenerate: bounding radius {0}")]
    DegenerateMesh(f64),
    /// A sensor is inside the bounding sphere and no field of view was given.
    #[error(
        "sensor {scan} is {distance} from the mesh centre, inside its bounding radius \
         {radius}; give a field of view"
    )]
    SensorInside {
        /// Scan index.
        scan: usize,
        /// Sensor distance to the bounding-sphere centre.
        distance: f64,
        /// Bounding-sphere radius.
        radius: f64,
    },
    /// Writing a PLY file failed.
    #[error(transparent)]
    Ply(#[from] PlyError),
    /// Creating a folder or writing a text file failed.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

// ---------------------------------------------------------------------------------------
// Random streams
// ---------------------------------------------------------------------------------------

const DOMAIN_RAY: u64 = 1;
const DOMAIN_POSE: u64 = 2;
const DOMAIN_WARP: u64 = 3;

fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// An independent generator for (seed, domain, scan, index).
fn stream(seed: u64, domain: u64, scan: u64, index: u64) -> Rng {
    let mut k = mix64(seed.wrapping_add(0xD1B5_4A32_D192_ED03));
    k = mix64(k ^ domain.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    k = mix64(k ^ scan.wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
    k = mix64(k ^ index.wrapping_mul(0x1656_67B1_9E37_79F9));
    Rng::new(k)
}

fn unit_vector(rng: &mut Rng) -> Vector3<f64> {
    let z = 2.0 * rng.uniform() - 1.0;
    let phi = std::f64::consts::TAU * rng.uniform();
    let s = (1.0 - z * z).max(0.0).sqrt();
    Vector3::new(s * phi.cos(), s * phi.sin(), z)
}

// ---------------------------------------------------------------------------------------
// Sensors
// ---------------------------------------------------------------------------------------

/// The pose of a sensor at `position` looking at `target` (−z towards it, y up as far as
/// possible).
fn look_at(position: Vector3<f64>, target: Vector3<f64>) -> Pose {
    let z = (position - target).normalize();
    let mut x = Vector3::y().cross(&z);
    if x.norm() < 1e-9 {
        x = (-Vector3::z()).cross(&z);
    }
    let x = x.normalize();
    let y = z.cross(&x);
    Pose {
        rotation: Matrix3::from_columns(&[x, y, z]),
        translation: position,
    }
}

fn ring_position(
    centre: Vector3<f64>,
    distance: f64,
    azimuth: f64,
    elevation: f64,
) -> Vector3<f64> {
    centre
        + distance
            * Vector3::new(
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
                elevation.cos() * azimuth.cos(),
            )
}

fn check_elevation(e: f64) -> Result<(), SynthError> {
    if !e.is_finite() || e.abs() > 90.0 {
        return Err(SynthError::InvalidSpec(format!(
            "elevation {e}° is not in [-90, 90]"
        )));
    }
    Ok(())
}

fn check_distance(d: Option<f64>, radius: f64) -> Result<f64, SynthError> {
    match d {
        None => Ok(DEFAULT_DISTANCE_RADII * radius),
        Some(d) if d.is_finite() && d > 0.0 => Ok(d),
        Some(d) => Err(SynthError::InvalidSpec(format!(
            "sensor distance {d} must be a finite number > 0"
        ))),
    }
}

/// The true sensor poses and the reference range.
fn sensor_poses(
    views: &Views,
    centre: Vector3<f64>,
    radius: f64,
) -> Result<(Vec<Pose>, f64), SynthError> {
    let count = views.count();
    if count == 0 || count > MAX_VIEWS {
        return Err(SynthError::InvalidSpec(format!(
            "the number of views must be 1 to {MAX_VIEWS}, not {count}"
        )));
    }
    match views {
        Views::Ring {
            count,
            elevation_deg,
            distance,
        } => {
            check_elevation(*elevation_deg)?;
            let d = check_distance(*distance, radius)?;
            let e = elevation_deg.to_radians();
            let poses = (0..*count)
                .map(|i| {
                    let a = std::f64::consts::TAU * i as f64 / *count as f64;
                    look_at(ring_position(centre, d, a, e), centre)
                })
                .collect();
            Ok((poses, d))
        }
        Views::Turntable {
            count,
            elevations_deg,
            distance,
        } => {
            if elevations_deg.is_empty() {
                return Err(SynthError::InvalidSpec(
                    "a turntable needs at least one elevation ring".into(),
                ));
            }
            for &e in elevations_deg {
                check_elevation(e)?;
            }
            let d = check_distance(*distance, radius)?;
            let m = elevations_deg.len();
            let mut poses = Vec::with_capacity(*count);
            for (k, &e) in elevations_deg.iter().enumerate() {
                let n = count / m + usize::from(k < count % m);
                for i in 0..n {
                    let a = std::f64::consts::TAU * (i as f64 + k as f64 / m as f64) / n as f64;
                    poses.push(look_at(ring_position(centre, d, a, e.to_radians()), centre));
                }
            }
            Ok((poses, d))
        }
        Views::Poses(poses) => {
            let mean = poses
                .iter()
                .map(|p| (p.translation - centre).norm())
                .sum::<f64>()
                / poses.len() as f64;
            let reference = if mean.is_finite() && mean > 0.0 {
                mean
            } else {
                DEFAULT_DISTANCE_RADII * radius
            };
            Ok((poses.clone(), reference))
        }
    }
}

fn validate(spec: &SynthSpec) -> Result<(), SynthError> {
    let bad = |m: String| Err(SynthError::InvalidSpec(m));
    let (nx, ny) = spec.rays;
    if !(1..=MAX_RAYS_PER_SIDE).contains(&nx) || !(1..=MAX_RAYS_PER_SIDE).contains(&ny) {
        return bad(format!(
            "rays per side must be 1 to {MAX_RAYS_PER_SIDE}, not {nx} x {ny}"
        ));
    }
    if let Some(f) = spec.fov_deg {
        if !(f.is_finite() && f > 0.0 && f <= 179.0) {
            return bad(format!("field of view {f}° is not in (0, 179]"));
        }
    }
    let s = match spec.sigma {
        Sigma::Absolute(s) | Sigma::Relative(s) => s,
    };
    if !(s.is_finite() && s >= 0.0) {
        return bad(format!("noise sigma {s} must be a finite number >= 0"));
    }
    for (what, e) in [
        ("range exponent", spec.range_exponent),
        ("grazing exponent", spec.grazing_exponent),
    ] {
        if let Some(e) = e {
            if !e.is_finite() {
                return bad(format!("{what} {e} must be finite"));
            }
        }
    }
    if !(0.0..=1.0).contains(&spec.outlier_fraction) {
        return bad(format!(
            "outlier fraction {} is not in [0, 1]",
            spec.outlier_fraction
        ));
    }
    if let Some((deg, t)) = spec.misregistration {
        if !(deg.is_finite() && (0.0..=180.0).contains(&deg)) {
            return bad(format!("mis-registration angle {deg}° is not in [0, 180]"));
        }
        if !(t.is_finite() && t >= 0.0) {
            return bad(format!(
                "mis-registration translation {t} must be a finite number >= 0"
            ));
        }
    }
    if let Some(Sigma::Absolute(w) | Sigma::Relative(w)) = spec.warp {
        if !(w.is_finite() && w >= 0.0) {
            return bad(format!("warp RMS {w} must be a finite number >= 0"));
        }
    }
    Ok(())
}

fn grid_angle(i: usize, n: usize, fov: f64) -> f64 {
    if n < 2 {
        0.0
    } else {
        (i as f64 / (n - 1) as f64 - 0.5) * fov
    }
}

/// Direction of ray (column `i`, row `j`) in the sensor frame (unit).
fn ray_direction(i: usize, j: usize, rays: (usize, usize), fov: f64) -> Vector3<f64> {
    let a = grid_angle(i, rays.0, fov);
    let e = -grid_angle(j, rays.1, fov);
    Vector3::new(a.sin() * e.cos(), e.sin(), -a.cos() * e.cos())
}

/// One kept ray.
struct Hit {
    clean: [f64; 3],
    noisy: [f64; 3],
    range: f64,
    sigma: f64,
    outlier: bool,
    ray: u32,
    direction: [f64; 3],
}

/// What every sensor shares: the grid, the seed and the noise model.
struct Scanner {
    rays: (usize, usize),
    seed: u64,
    sigma: f64,
    reference_range: f64,
    range_exponent: Option<f64>,
    grazing_exponent: Option<f64>,
    outlier_fraction: f64,
    outlier_offset: f64,
}

fn scan_rows(
    index: &MeshIndex,
    scanner: &Scanner,
    scan: usize,
    pose: &Pose,
    fov: f64,
    max_t: f64,
) -> Vec<Hit> {
    let noise = scanner;
    let rays = scanner.rays;
    let mesh = index.mesh();
    let origin: [f64; 3] = pose.translation.into();
    let rows: Vec<Vec<Hit>> = (0..rays.1)
        .into_par_iter()
        .map(|j| {
            let mut out = Vec::new();
            for i in 0..rays.0 {
                let d = ray_direction(i, j, rays, fov);
                let dw: [f64; 3] = (pose.rotation * d).into();
                let Some((t, tri)) = index.ray(&origin, &dw, max_t) else {
                    continue;
                };
                let ray = (j * rays.0 + i) as u64;
                let mut rng = stream(scanner.seed, DOMAIN_RAY, scan as u64, ray);
                let z = rng.normal();
                let u_outlier = rng.uniform();
                let u_offset = rng.uniform();
                let mut sigma = noise.sigma;
                if let Some(a) = noise.range_exponent {
                    sigma *= (t / noise.reference_range).powf(a);
                }
                if let Some(b) = noise.grazing_exponent {
                    let n = Vector3::from(mesh.triangle_normal(tri as usize));
                    let cos = n.dot(&Vector3::from(dw)).abs().max(GRAZING_COS_FLOOR);
                    sigma *= cos.powf(-b);
                }
                let outlier = u_outlier < noise.outlier_fraction;
                let range = if outlier {
                    t + (2.0 * u_offset - 1.0) * noise.outlier_offset
                } else {
                    t + sigma * z
                };
                out.push(Hit {
                    clean: (t * d).into(),
                    noisy: (range * d).into(),
                    range,
                    sigma,
                    outlier,
                    ray: ray as u32,
                    direction: d.into(),
                });
            }
            out
        })
        .collect();
    rows.into_iter().flatten().collect()
}

fn perturb(
    pose: &Pose,
    centre: Vector3<f64>,
    seed: u64,
    scan: usize,
    max_deg: f64,
    max_t: f64,
) -> (Pose, f64, Vector3<f64>) {
    let mut rng = stream(seed, DOMAIN_POSE, scan as u64, 0);
    let axis = Unit::new_normalize(unit_vector(&mut rng));
    let deg = max_deg * rng.uniform();
    let dt = unit_vector(&mut rng) * (max_t * rng.uniform());
    let dr = *Rotation3::from_axis_angle(&axis, deg.to_radians()).matrix();
    let written = Pose {
        rotation: dr * pose.rotation,
        translation: dr * (pose.translation - centre) + centre + dt,
    };
    (written, deg, dt)
}

/// Draws scan `scan`'s warp coefficients, scales them so that the bias has RMS `rms` over
/// `hits`, and adds the bias to their ranges; returns the coefficients and achieved RMS.
fn apply_warp(
    hits: &mut [Hit],
    rays: (usize, usize),
    seed: u64,
    scan: usize,
    rms: f64,
) -> ([f64; 6], f64) {
    let mut rng = stream(seed, DOMAIN_WARP, scan as u64, 0);
    let raw: [f64; 6] = std::array::from_fn(|_| rng.normal());
    let field_rms = |hits: &[Hit], a: &[f64; 6]| {
        if hits.is_empty() {
            return 0.0;
        }
        let sum: f64 = hits
            .iter()
            .map(|h| {
                let [u, v] = image_uv(h.ray as usize, rays);
                warp_bias(a, u, v).powi(2)
            })
            .sum();
        (sum / hits.len() as f64).sqrt()
    };
    let raw_rms = field_rms(hits, &raw);
    if rms == 0.0 || !(raw_rms.is_finite() && raw_rms > 0.0) {
        return ([0.0; 6], 0.0);
    }
    let scale = rms / raw_rms;
    let a = raw.map(|c| c * scale);
    for h in hits.iter_mut() {
        let [u, v] = image_uv(h.ray as usize, rays);
        h.range += warp_bias(&a, u, v);
        h.noisy = (h.range * Vector3::from(h.direction)).into();
    }
    let achieved = field_rms(hits, &a);
    (a, achieved)
}

/// Simulates the scans of `mesh` described by `spec`.
///
/// # Errors
///
/// [`SynthError::InvalidSpec`] for out-of-range spec fields, [`SynthError::Mesh`] if the
/// mesh cannot be indexed, [`SynthError::DegenerateMesh`] for a mesh without extent, and
/// [`SynthError::SensorInside`] when a sensor is inside the bounding sphere and no field of
/// view is given.
pub fn generate(mesh: Mesh, spec: &SynthSpec) -> Result<SynthSet, SynthError> {
    validate(spec)?;
    let (centre_arr, radius) = mesh.bounding_sphere();
    if !(radius.is_finite() && radius > 0.0) || centre_arr.iter().any(|v| !v.is_finite()) {
        return Err(SynthError::DegenerateMesh(radius));
    }
    let centre = Vector3::from(centre_arr);
    let (poses, reference_range) = sensor_poses(&spec.views, centre, radius)?;
    let sigma_abs = match spec.sigma {
        Sigma::Absolute(s) => s,
        Sigma::Relative(f) => f * radius,
    };
    let warp_abs = spec.warp.map(|w| match w {
        Sigma::Absolute(s) => s,
        Sigma::Relative(f) => f * radius,
    });
    let scanner = Scanner {
        rays: spec.rays,
        seed: spec.seed,
        sigma: sigma_abs,
        reference_range,
        range_exponent: spec.range_exponent,
        grazing_exponent: spec.grazing_exponent,
        outlier_fraction: spec.outlier_fraction,
        outlier_offset: OUTLIER_OFFSET_RADII * radius,
    };
    let index = MeshIndex::new(&mesh)?;
    let width = (poses.len().saturating_sub(1)).to_string().len().max(3);

    let mut scans = Vec::with_capacity(poses.len());
    for (k, pose) in poses.iter().enumerate() {
        let distance = (pose.translation - centre).norm();
        let fov = match spec.fov_deg {
            Some(f) => f.to_radians(),
            None => {
                if distance <= radius {
                    return Err(SynthError::SensorInside {
                        scan: k,
                        distance,
                        radius,
                    });
                }
                (2.0 * (radius / distance).asin() * FOV_MARGIN).min(179f64.to_radians())
            }
        };
        let max_t = (distance + radius) * 1.01 + radius;
        let mut hits = scan_rows(&index, &scanner, k, pose, fov, max_t);
        let (warp_coefficients, warp_rms) = match warp_abs {
            Some(rms) => apply_warp(&mut hits, spec.rays, spec.seed, k, rms),
            None => ([0.0; 6], 0.0),
        };
        let (written_pose, perturbation_deg, dt) = match spec.misregistration {
            Some((deg, t)) => perturb(pose, centre, spec.seed, k, deg, t),
            None => (*pose, 0.0, Vector3::zeros()),
        };
        let steps =
            [spec.rays.0, spec.rays.1].map(|n| if n > 1 { fov / (n - 1) as f64 } else { fov });
        let mean_range = if hits.is_empty() {
            0.0
        } else {
            hits.iter()
                .map(|h| Vector3::from(h.clean).norm())
                .sum::<f64>()
                / hits.len() as f64
        };
        scans.push(SynthScan {
            name: format!("scan_{k:0width$}"),
            true_pose: *pose,
            written_pose,
            perturbation_deg,
            perturbation_translation: dt.into(),
            fov_deg: fov.to_degrees(),
            points: hits.iter().map(|h| h.noisy).collect(),
            clean: hits.iter().map(|h| h.clean).collect(),
            ranges: hits.iter().map(|h| h.range).collect(),
            ray_sigma: hits.iter().map(|h| h.sigma).collect(),
            outlier: hits.iter().map(|h| h.outlier).collect(),
            sample_spacing: steps[0].max(steps[1]) * mean_range,
            rays: spec.rays,
            ray_index: hits.iter().map(|h| h.ray).collect(),
            warp_coefficients,
            warp_rms,
        });
    }
    let views_histogram = views_per_point(&scans);
    let total: usize = views_histogram.iter().sum();
    let mean_views_per_point = if total == 0 {
        0.0
    } else {
        views_histogram
            .iter()
            .enumerate()
            .map(|(k, &n)| k as u64 * n as u64)
            .sum::<u64>() as f64
            / total as f64
    };
    Ok(SynthSet {
        mesh,
        scans,
        sigma_abs,
        reference_range,
        bounding_sphere: (centre_arr, radius),
        mean_views_per_point,
        views_histogram,
        spec: spec.clone(),
    })
}

/// Histogram of the number of scans seeing each clean point (see the module docs).
fn views_per_point(scans: &[SynthScan]) -> Vec<usize> {
    let n_scans = scans.len();
    let mut world: Vec<Vector3<f64>> = Vec::new();
    let mut owner: Vec<u32> = Vec::new();
    for (s, scan) in scans.iter().enumerate() {
        for p in &scan.clean {
            world.push(scan.true_pose.apply(&Vector3::from(*p)));
            owner.push(s as u32);
        }
    }
    let tol: Vec<f64> = scans
        .iter()
        .map(|s| COVERAGE_SPACINGS * s.sample_spacing)
        .collect();
    let cell = tol.iter().copied().fold(0.0, f64::max);
    let mut histogram = vec![0usize; n_scans + 1];
    if world.is_empty() {
        return histogram;
    }
    if !(cell > 0.0 && cell.is_finite()) {
        // Single-ray scans: no spacing, every point counts its own scan only.
        histogram[1] = world.len();
        return histogram;
    }
    let key = |p: &Vector3<f64>| -> [i64; 3] { [0, 1, 2].map(|k| (p[k] / cell).floor() as i64) };
    let mut order: Vec<([i64; 3], u32)> = world
        .iter()
        .enumerate()
        .map(|(i, p)| (key(p), i as u32))
        .collect();
    order.sort_unstable();
    let mut cells: std::collections::HashMap<[i64; 3], (usize, usize)> =
        std::collections::HashMap::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && order[end].0 == order[start].0 {
            end += 1;
        }
        cells.insert(order[start].0, (start, end));
        start = end;
    }
    let counts: Vec<usize> = world
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut seen = vec![false; n_scans];
            seen[owner[i] as usize] = true;
            let c = key(p);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let Some(&(a, b)) = cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                            continue;
                        };
                        // Within a cell the points are in index order, so scan by scan.
                        for &(_, q) in &order[a..b] {
                            let s = owner[q as usize] as usize;
                            if !seen[s] && (world[q as usize] - p).norm() <= tol[s] {
                                seen[s] = true;
                            }
                        }
                    }
                }
            }
            seen.iter().filter(|&&v| v).count()
        })
        .collect();
    for c in counts {
        histogram[c] += 1;
    }
    histogram
}

// ---------------------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------------------

#[derive(Serialize)]
struct MeshMeta<'a> {
    name: &'a str,
    vertices: usize,
    triangles: usize,
    bounding_box_min: [f64; 3],
    bounding_box_max: [f64; 3],
    bounding_sphere_centre: [f64; 3],
    bounding_sphere_radius: f64,
}

#[derive(Serialize)]
struct ViewsMeta {
    kind: &'static str,
    count: usize,
    elevations_deg: Vec<f64>,
    distance: Option<f64>,
}

#[derive(Serialize)]
struct NoiseMeta {
    sigma_kind: &'static str,
    sigma_value: f64,
    sigma_abs: f64,
    reference_range: f64,
    range_exponent: Option<f64>,
    grazing_exponent: Option<f64>,
    grazing_cos_floor: f64,
    model: &'static str,
    outlier_fraction: f64,
    outlier_max_offset: f64,
    outlier_model: &'static str,
}

#[derive(Serialize)]
struct MisregistrationMeta {
    max_rotation_deg: f64,
    max_translation: f64,
    model: &'static str,
}

#[derive(Serialize)]
struct ScanMeta<'a> {
    name: &'a str,
    scan_file: String,
    clean_file: String,
    points: usize,
    outliers: usize,
    fov_deg: f64,
    sample_spacing: f64,
    sensor_position: [f64; 3],
    true_pose: [f64; 16],
    written_pose: [f64; 16],
    perturbation_deg: f64,
    perturbation_translation: [f64; 3],
    depth_noise_rms: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    warp_coefficients: Option<[f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    warp_rms: Option<f64>,
}

#[derive(Serialize)]
struct WarpMeta {
    rms_kind: &'static str,
    rms_value: f64,
    rms_abs: f64,
    terms: [[usize; 2]; 6],
    model: &'static str,
    image_coordinates: &'static str,
}

#[derive(Serialize)]
struct Meta<'a> {
    generator: &'static str,
    seed: u64,
    mesh: MeshMeta<'a>,
    views: ViewsMeta,
    rays: [usize; 2],
    fov_deg_given: Option<f64>,
    ray_grid: &'static str,
    sensor_frame: &'static str,
    noise: NoiseMeta,
    misregistration: Option<MisregistrationMeta>,
    #[serde(skip_serializing_if = "Option::is_none")]
    warp: Option<WarpMeta>,
    total_points: usize,
    mean_views_per_point: f64,
    views_histogram: &'a [usize],
    views_rule: &'static str,
    config: &'static str,
    scans: Vec<ScanMeta<'a>>,
}

/// A YAML-safe one-line rendering for comments.
fn comment_text(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

impl SynthSet {
    /// Total number of (noisy) points.
    pub fn total_points(&self) -> usize {
        self.scans.iter().map(|s| s.points.len()).sum()
    }

    /// Every clean point in the world frame (true poses), scan by scan.
    pub fn clean_world(&self) -> Vec<[f64; 3]> {
        self.scans
            .iter()
            .flat_map(|s| {
                s.clean
                    .iter()
                    .map(|p| s.true_pose.apply(&Vector3::from(*p)).into())
            })
            .collect()
    }

    /// The text of `set.yaml` (scan paths relative to the set's folder).
    pub fn config_yaml(&self) -> String {
        let mut y = String::new();
        let _ = writeln!(
            y,
            "# Synthetic scan set made by `beltrami synth` (seed {}): {} scans of {}.",
            self.spec.seed,
            self.scans.len(),
            comment_text(&self.spec.mesh_name)
        );
        let _ = writeln!(
            y,
            "# Ground truth: gt.ply (mesh), clean/<scan>.ply (clean points, sensor frame, \
             row by row\n# with scans/<scan>.ply), clean_world.ply; meta.json has every \
             parameter and the true poses."
        );
        if self.spec.misregistration.is_some() {
            let _ = writeln!(
                y,
                "# The poses below are mis-registered on purpose (see meta.json)."
            );
        }
        if self.scans.iter().any(|s| s.warp_rms > 0.0) {
            let _ = writeln!(
                y,
                "# Each scan's ranges carry a smooth depth bias (calibration warp; see meta.json)."
            );
        }
        y.push_str("version: 1\n\nparams:\n");
        if self.sigma_abs > 0.0 {
            let _ = writeln!(
                y,
                "  noise_sigma: {:?}   # the true depth noise σ, world units{}",
                self.sigma_abs,
                if self.spec.range_exponent.is_some() || self.spec.grazing_exponent.is_some() {
                    " (at the reference range, normal incidence)"
                } else {
                    ""
                }
            );
        } else {
            y.push_str("  noise_sigma: auto   # the scans are noise-free\n");
        }
        y.push_str("\njobs:\n  - name: synth\n    scans:\n");
        for s in &self.scans {
            let m = s.written_pose.to_row_major();
            let _ = writeln!(y, "      - name: {}", s.name);
            let _ = writeln!(y, "        path: scans/{}.ply", s.name);
            let rows: Vec<String> = m
                .chunks(4)
                .map(|r| {
                    r.iter()
                        .map(|v| format!("{v:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .collect();
            let _ = writeln!(y, "        matrix: [{}]", rows.join(",\n                 "));
        }
        y.push_str(
            "    denoise: all\n    output:\n      merged: out/denoised.ply\n      \
             per_scan_dir: out/scans\n",
        );
        y
    }

    /// The text of `meta.json`.
    pub fn meta_json(&self) -> String {
        let (lo, hi) = self.mesh.bounding_box();
        let views = match &self.spec.views {
            Views::Ring {
                count,
                elevation_deg,
                distance,
            } => ViewsMeta {
                kind: "ring",
                count: *count,
                elevations_deg: vec![*elevation_deg],
                distance: Some(distance.unwrap_or(self.reference_range)),
            },
            Views::Turntable {
                count,
                elevations_deg,
                distance,
            } => ViewsMeta {
                kind: "turntable",
                count: *count,
                elevations_deg: elevations_deg.clone(),
                distance: Some(distance.unwrap_or(self.reference_range)),
            },
            Views::Poses(p) => ViewsMeta {
                kind: "poses",
                count: p.len(),
                elevations_deg: Vec::new(),
                distance: None,
            },
        };
        let (sigma_kind, sigma_value) = match self.spec.sigma {
            Sigma::Absolute(s) => ("absolute", s),
            Sigma::Relative(s) => ("relative", s),
        };
        let scans = self
            .scans
            .iter()
            .map(|s| {
                let warped = self.spec.warp.is_some();
                let inliers: Vec<f64> = s
                    .ranges
                    .iter()
                    .zip(&s.clean)
                    .zip(&s.outlier)
                    .enumerate()
                    .filter(|(_, (_, &o))| !o)
                    .map(|(k, ((r, c), _))| {
                        let e = r - Vector3::from(*c).norm();
                        if warped {
                            e - s.point_bias(k)
                        } else {
                            e
                        }
                    })
                    .collect();
                let rms = if inliers.is_empty() {
                    0.0
                } else {
                    (inliers.iter().map(|e| e * e).sum::<f64>() / inliers.len() as f64).sqrt()
                };
                ScanMeta {
                    name: &s.name,
                    scan_file: format!("scans/{}.ply", s.name),
                    clean_file: format!("clean/{}.ply", s.name),
                    points: s.points.len(),
                    outliers: s.outlier.iter().filter(|&&o| o).count(),
                    fov_deg: s.fov_deg,
                    sample_spacing: s.sample_spacing,
                    sensor_position: s.true_pose.translation.into(),
                    true_pose: s.true_pose.to_row_major(),
                    written_pose: s.written_pose.to_row_major(),
                    perturbation_deg: s.perturbation_deg,
                    perturbation_translation: s.perturbation_translation,
                    depth_noise_rms: rms,
                    warp_coefficients: warped.then_some(s.warp_coefficients),
                    warp_rms: warped.then_some(s.warp_rms),
                }
            })
            .collect();
        let meta = Meta {
            generator: "beltrami synth",
            seed: self.spec.seed,
            mesh: MeshMeta {
                name: &self.spec.mesh_name,
                vertices: self.mesh.vertices.len(),
                triangles: self.mesh.triangles.len(),
                bounding_box_min: lo,
                bounding_box_max: hi,
                bounding_sphere_centre: self.bounding_sphere.0,
                bounding_sphere_radius: self.bounding_sphere.1,
            },
            views,
            rays: [self.spec.rays.0, self.spec.rays.1],
            fov_deg_given: self.spec.fov_deg,
            ray_grid: "column i: azimuth (i/(nx-1) - 1/2) fov; row j: elevation (1/2 - j/(ny-1)) \
                       fov; direction (sin a cos e, sin e, -cos a cos e); points in row-major ray \
                       order, misses dropped",
            sensor_frame: "sensor at the origin looking down -z, x right, y up; pose maps sensor \
                           to world: p_world = R p + t",
            noise: NoiseMeta {
                sigma_kind,
                sigma_value,
                sigma_abs: self.sigma_abs,
                reference_range: self.reference_range,
                range_exponent: self.spec.range_exponent,
                grazing_exponent: self.spec.grazing_exponent,
                grazing_cos_floor: GRAZING_COS_FLOOR,
                model: "range + sigma_abs * (range/reference_range)^range_exponent * \
                        (1/max(cos theta, grazing_cos_floor))^grazing_exponent * N(0,1)",
                outlier_fraction: self.spec.outlier_fraction,
                outlier_max_offset: OUTLIER_OFFSET_RADII * self.bounding_sphere.1,
                outlier_model: "displaced along the ray by a uniform offset in \
                                [-outlier_max_offset, outlier_max_offset], no Gaussian noise",
            },
            misregistration: self
                .spec
                .misregistration
                .map(|(deg, t)| MisregistrationMeta {
                    max_rotation_deg: deg,
                    max_translation: t,
                    model: "written pose = true pose then p -> dR (p - c) + c + dt, c the \
                            bounding-sphere centre, dR by a uniform angle in [0, max] about a \
                            random axis, |dt| uniform in [0, max] in a random direction",
                }),
            warp: self.spec.warp.map(|w| {
                let (rms_kind, rms_value) = match w {
                    Sigma::Absolute(v) => ("absolute", v),
                    Sigma::Relative(v) => ("relative", v),
                };
                WarpMeta {
                    rms_kind,
                    rms_value,
                    rms_abs: match w {
                        Sigma::Absolute(v) => v,
                        Sigma::Relative(v) => v * self.bounding_sphere.1,
                    },
                    terms: WARP_TERMS.map(|(i, j)| [i, j]),
                    model:
                        "noisy range = range + noise + b(u, v), b(u, v) = sum over terms [i, j] \
                            of warp_coefficients[k] * P_i(u) * P_j(v), Legendre P_0 = 1, P_1 = x, \
                            P_2 = (3x^2 - 1)/2; per scan, coefficients scaled so that the RMS of b \
                            over the scan's points (outliers included) is rms_abs (warp_rms: as \
                            achieved); depth_noise_rms excludes b",
                    image_coordinates: "column i, row j of an nx x ny grid: u = 2i/(nx-1) - 1, \
                                        v = 1 - 2j/(ny-1) (0 on an axis with one ray); u = 2a/fov, \
                                        v = 2e/fov with the ray_grid azimuth a and elevation e; \
                                        from a sensor-frame point (x, y, z): a = atan2(x, -z), \
                                        e = atan2(y, sqrt(x^2 + z^2)); u = -1 left, v = +1 top",
                }
            }),
            total_points: self.total_points(),
            mean_views_per_point: self.mean_views_per_point,
            views_histogram: &self.views_histogram,
            views_rule: "views of a clean point: scans with a clean point within 2 of their \
                         sample spacings (angular step x mean range), its own included",
            config: "set.yaml",
            scans,
        };
        let mut text = serde_json::to_string_pretty(&meta).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Writes the set into `dir` (created if needed): `scans/`, `clean/`, `clean_world.ply`,
    /// `gt.ply`, `set.yaml`, `meta.json` (see the module docs). Every file is written
    /// atomically; files of an earlier, larger set in the same folder are left alone.
    ///
    /// # Errors
    ///
    /// [`SynthError::Io`] if a folder cannot be created or a text file written,
    /// [`SynthError::Ply`] if a PLY file cannot be written.
    pub fn write(&self, dir: &Path) -> Result<(), SynthError> {
        let scans_dir = dir.join("scans");
        let clean_dir = dir.join("clean");
        for d in [dir, &scans_dir, &clean_dir] {
            std::fs::create_dir_all(d).map_err(|source| SynthError::Io {
                path: d.to_path_buf(),
                source,
            })?;
        }
        let le = Encoding::BinaryLittleEndian;
        for s in &self.scans {
            let mut noisy = PlyCloud::new(s.points.clone(), ScalarType::F64);
            noisy.columns.push(Column {
                name: "range".into(),
                data: ColumnData::F32(s.ranges.iter().map(|&r| r as f32).collect()),
            });
            write_ply(&scans_dir.join(format!("{}.ply", s.name)), &noisy, le)?;
            let mut clean = PlyCloud::new(s.clean.clone(), ScalarType::F64);
            clean.columns.push(Column {
                name: "range".into(),
                data: ColumnData::F32(
                    s.clean
                        .iter()
                        .map(|p| Vector3::from(*p).norm() as f32)
                        .collect(),
                ),
            });
            clean.columns.push(Column {
                name: "outlier".into(),
                data: ColumnData::U8(s.outlier.iter().map(|&o| u8::from(o)).collect()),
            });
            write_ply(&clean_dir.join(format!("{}.ply", s.name)), &clean, le)?;
        }
        let mut world = PlyCloud::new(self.clean_world(), ScalarType::F64);
        world.columns.push(Column {
            name: "scan".into(),
            data: ColumnData::U32(
                self.scans
                    .iter()
                    .enumerate()
                    .flat_map(|(k, s)| std::iter::repeat_n(k as u32, s.clean.len()))
                    .collect(),
            ),
        });
        write_ply(&dir.join("clean_world.ply"), &world, le)?;
        write_ply(&dir.join("gt.ply"), &self.mesh.to_ply(), le)?;
        for (name, text) in [
            ("set.yaml", self.config_yaml()),
            ("meta.json", self.meta_json()),
        ] {
            let path = dir.join(name);
            write_atomically(&path, |w| std::io::Write::write_all(w, text.as_bytes()))
                .map_err(|source| SynthError::Io { path, source })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::config::parse_config;
    use crate::params::NoiseSigma;

    fn builtin(name: &str) -> Mesh {
        Mesh::builtin(name).expect("built-in mesh")
    }

    fn ring_spec(count: usize, rays: usize) -> SynthSpec {
        SynthSpec {
            views: Views::Ring {
                count,
                elevation_deg: 10.0,
                distance: None,
            },
            rays: (rays, rays),
            seed: 11,
            ..SynthSpec::default()
        }
    }

    fn max_distance_to_mesh(set: &SynthSet, pose: impl Fn(&SynthScan) -> Pose) -> f64 {
        let index = MeshIndex::new(&set.mesh).unwrap();
        let mut worst: f64 = 0.0;
        for s in &set.scans {
            let p = pose(s);
            for c in &s.clean {
                let w: [f64; 3] = p.apply(&Vector3::from(*c)).into();
                worst = worst.max(index.distance(&w));
            }
        }
        worst
    }

    #[test]
    fn clean_points_lie_on_the_mesh() {
        for name in ["sphere", "cad"] {
            let set = generate(builtin(name), &ring_spec(4, 40)).unwrap();
            let r = set.bounding_sphere.1;
            assert!(set.total_points() > 1000, "{name}: {}", set.total_points());
            let d = max_distance_to_mesh(&set, |s| s.true_pose);
            assert!(d < 1e-9 * r, "{name}: {d}");
            // Without mis-registration the written poses are the true ones.
            let d = max_distance_to_mesh(&set, |s| s.written_pose);
            assert!(d < 1e-9 * r, "{name}: {d}");
            for s in &set.scans {
                assert_eq!(s.true_pose, s.written_pose);
                assert_eq!(s.points.len(), s.clean.len());
                assert_eq!(s.points.len(), s.ranges.len());
            }
        }
    }

    #[test]
    fn sensors_look_at_the_centre() {
        let set = generate(builtin("torus"), &ring_spec(3, 3)).unwrap();
        let c = Vector3::from(set.bounding_sphere.0);
        for s in &set.scans {
            let p = &s.true_pose;
            // The sensor's -z axis points at the centre; the rotation is proper.
            let forward = p.rotation * -Vector3::z();
            let to_centre = (c - p.translation).normalize();
            assert!((forward - to_centre).norm() < 1e-12);
            assert!((p.rotation.determinant() - 1.0).abs() < 1e-12);
            // At the default distance, 3 bounding radii.
            let d = (p.translation - c).norm();
            assert!((d - 3.0 * set.bounding_sphere.1).abs() < 1e-9 * d);
        }
    }

    fn all_files(dir: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    out.push(p.strip_prefix(dir).unwrap().to_path_buf());
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn same_seed_same_bytes_any_thread_count() {
        let spec = SynthSpec {
            views: Views::turntable(5),
            rays: (30, 24),
            outlier_fraction: 0.05,
            misregistration: Some((1.0, 0.01)),
            grazing_exponent: Some(1.0),
            range_exponent: Some(2.0),
            seed: 99,
            ..SynthSpec::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| generate(builtin("torus"), &spec).unwrap());
        let many = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap()
            .install(|| generate(builtin("torus"), &spec).unwrap());
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        one.write(a.path()).unwrap();
        many.write(b.path()).unwrap();
        let files = all_files(a.path());
        assert_eq!(files, all_files(b.path()));
        assert_eq!(files.len(), 2 * 5 + 4, "{files:?}");
        for f in &files {
            let x = std::fs::read(a.path().join(f)).unwrap();
            let y = std::fs::read(b.path().join(f)).unwrap();
            assert!(x == y, "{} differs", f.display());
        }
        // A different seed gives different noise.
        let other = generate(builtin("torus"), &SynthSpec { seed: 100, ..spec }).unwrap();
        assert_ne!(other.scans[0].points, one.scans[0].points);
        assert_eq!(other.scans[0].clean, one.scans[0].clean);
    }

    #[test]
    fn misregistration_stays_within_bounds() {
        let (deg, t) = (2.0, 0.03);
        let spec = SynthSpec {
            misregistration: Some((deg, t)),
            ..ring_spec(6, 20)
        };
        let set = generate(builtin("sphere"), &spec).unwrap();
        let c = Vector3::from(set.bounding_sphere.0);
        let mut largest: f64 = 0.0;
        for s in &set.scans {
            let dr = s.written_pose.rotation * s.true_pose.rotation.transpose();
            let angle = ((dr.trace() - 1.0) / 2.0)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            assert!(angle <= deg + 1e-9, "{angle}");
            assert!((angle - s.perturbation_deg).abs() < 1e-6);
            assert!(Vector3::from(s.perturbation_translation).norm() <= t);
            largest = largest.max(angle);
            // The centre maps to c + dt; every point moves by at most 2 sin(θ/2)|p − c| + t.
            let bound =
                |p: &Vector3<f64>| 2.0 * (deg.to_radians() / 2.0).sin() * (p - c).norm() + t;
            for q in &s.clean {
                let q = Vector3::from(*q);
                let tw = s.true_pose.apply(&q);
                let ww = s.written_pose.apply(&q);
                assert!((ww - tw).norm() <= bound(&tw) + 1e-12);
            }
            let centre_sensor = s.true_pose.apply_inverse(&c);
            let moved = s.written_pose.apply(&centre_sensor) - c;
            assert!((moved - Vector3::from(s.perturbation_translation)).norm() < 1e-12);
        }
        assert!(largest > 0.1 * deg, "perturbations too small: {largest}");
    }

    #[test]
    fn depth_noise_matches_sigma() {
        let spec = SynthSpec {
            views: Views::Ring {
                count: 1,
                elevation_deg: 0.0,
                distance: None,
            },
            rays: (64, 64),
            sigma: Sigma::Relative(0.02),
            seed: 5,
            ..SynthSpec::default()
        };
        let set = generate(builtin("sphere"), &spec).unwrap();
        let s = &set.scans[0];
        assert!(s.points.len() > 2000, "{}", s.points.len());
        assert!((set.sigma_abs - 0.02 * set.bounding_sphere.1).abs() < 1e-15);
        let along: Vec<f64> = s
            .points
            .iter()
            .zip(&s.clean)
            .map(|(p, c)| {
                let (p, c) = (Vector3::from(*p), Vector3::from(*c));
                (p - c).dot(&c.normalize())
            })
            .collect();
        let rms = (along.iter().map(|e| e * e).sum::<f64>() / along.len() as f64).sqrt();
        assert!(
            (rms / set.sigma_abs - 1.0).abs() < 0.05,
            "{rms} vs {}",
            set.sigma_abs
        );
        // The noise is along the ray only.
        for (p, c) in s.points.iter().zip(&s.clean) {
            let (p, c) = (Vector3::from(*p), Vector3::from(*c));
            assert!(p.normalize().cross(&c.normalize()).norm() < 1e-12);
        }
        for (r, p) in s.ranges.iter().zip(&s.points) {
            assert!((r - Vector3::from(*p).norm()).abs() < 1e-12);
        }

        // Range and grazing terms: the residuals normalised by the model's σ have unit RMS,
        // and the model's σ follows the formula on the sphere.
        let spec = SynthSpec {
            range_exponent: Some(1.5),
            grazing_exponent: Some(1.0),
            ..spec
        };
        let set = generate(builtin("sphere"), &spec).unwrap();
        let s = &set.scans[0];
        let index = MeshIndex::new(&set.mesh).unwrap();
        let (mut sum, mut matched) = (0.0, 0);
        let mut grazing_seen = false;
        for ((p, q), sig) in s.points.iter().zip(&s.clean).zip(&s.ray_sigma) {
            let (p, q) = (Vector3::from(*p), Vector3::from(*q));
            let range = q.norm();
            let w: [f64; 3] = s.true_pose.apply(&q).into();
            let tri = index.closest(&w).2 as usize;
            let normal = Vector3::from(set.mesh.triangle_normal(tri));
            let dir = s.true_pose.rotation * q.normalize();
            let cos = normal.dot(&dir).abs().max(GRAZING_COS_FLOOR);
            let expect = set.sigma_abs * (range / set.reference_range).powf(1.5) / cos;
            // Hits on a shared edge may have taken the neighbouring facet's normal.
            if (sig / expect - 1.0).abs() < 1e-9 {
                matched += 1;
            }
            grazing_seen |= cos < 0.5;
            let e = (p - q).dot(&q.normalize());
            sum += (e / sig).powi(2);
        }
        assert!(matched as f64 > 0.99 * s.points.len() as f64, "{matched}");
        assert!(grazing_seen);
        let rms = (sum / s.points.len() as f64).sqrt();
        assert!((rms - 1.0).abs() < 0.05, "{rms}");
    }

    #[test]
    fn outliers_are_along_the_ray_within_the_offset() {
        let spec = SynthSpec {
            outlier_fraction: 0.1,
            sigma: Sigma::Absolute(0.0),
            ..ring_spec(2, 40)
        };
        let set = generate(builtin("sphere"), &spec).unwrap();
        let r = set.bounding_sphere.1;
        let (mut n, mut out) = (0, 0);
        for s in &set.scans {
            for ((p, c), &o) in s.points.iter().zip(&s.clean).zip(&s.outlier) {
                let d = (Vector3::from(*p) - Vector3::from(*c)).norm();
                n += 1;
                if o {
                    out += 1;
                    assert!(d <= OUTLIER_OFFSET_RADII * r + 1e-12);
                } else {
                    assert!(d < 1e-12);
                }
            }
        }
        let frac = out as f64 / n as f64;
        assert!((frac - 0.1).abs() < 0.03, "{frac}");
    }

    #[test]
    fn config_parses_with_the_written_poses() {
        let spec = SynthSpec {
            misregistration: Some((0.5, 0.002)),
            ..ring_spec(3, 12)
        };
        let set = generate(builtin("sphere"), &spec).unwrap();
        let dir = tempfile::tempdir().unwrap();
        set.write(dir.path()).unwrap();
        let path = dir.path().join("set.yaml");
        let text = std::fs::read_to_string(&path).unwrap();
        let cfg = parse_config(&text, &path).unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(cfg.jobs.len(), 1);
        let job = &cfg.jobs[0];
        assert_eq!(job.params.noise_sigma, NoiseSigma::Given(set.sigma_abs));
        assert_eq!(job.scans.len(), 3);
        assert_eq!(job.targets, vec![0, 1, 2]);
        for (j, s) in job.scans.iter().zip(&set.scans) {
            assert_eq!(j.name, s.name);
            assert_eq!(
                j.path,
                dir.path().join("scans").join(format!("{}.ply", s.name))
            );
            assert!(j.path.is_file());
            let a = j.pose.to_row_major();
            let b = s.written_pose.to_row_major();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-12, "{x} vs {y}");
            }
            assert_ne!(s.written_pose, s.true_pose);
        }
        assert_eq!(
            job.output.merged.as_deref(),
            Some(dir.path().join("out").join("denoised.ply").as_path())
        );
        // The scan files read back with their ranges.
        let scan = crate::io::ply::read_ply(&job.scans[0].path, &Default::default()).unwrap();
        assert_eq!(scan.positions, set.scans[0].points);
        assert!(scan.column("range").is_some());
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta.json")).unwrap())
                .unwrap();
        assert_eq!(meta["seed"], 11);
        assert_eq!(meta["scans"][0]["points"], set.scans[0].points.len());
        // A noise-free set asks for `auto`.
        let clean = generate(
            builtin("sphere"),
            &SynthSpec {
                sigma: Sigma::Absolute(0.0),
                ..ring_spec(1, 4)
            },
        )
        .unwrap();
        let cfg = parse_config(&clean.config_yaml(), &path).unwrap();
        assert_eq!(cfg.jobs[0].params.noise_sigma, NoiseSigma::Auto);
    }

    #[test]
    fn turntable_sees_each_point_three_to_five_times() {
        let spec = SynthSpec {
            views: Views::turntable(12),
            rays: (64, 64),
            ..SynthSpec::default()
        };
        for name in ["sphere", "torus"] {
            let set = generate(builtin(name), &spec).unwrap();
            assert_eq!(set.scans.len(), 12);
            let m = set.mean_views_per_point;
            assert!(
                (3.0..=5.0).contains(&m),
                "{name}: {m} {:?}",
                set.views_histogram
            );
            assert_eq!(
                set.views_histogram.iter().sum::<usize>(),
                set.total_points()
            );
            assert_eq!(set.views_histogram[0], 0);
        }
        // Two rings of six, the second offset by half a step in azimuth.
        let set = generate(builtin("sphere"), &spec).unwrap();
        let c = Vector3::from(set.bounding_sphere.0);
        let azimuth = |s: &SynthScan| {
            let d = s.true_pose.translation - c;
            d.x.atan2(d.z).to_degrees()
        };
        assert!((azimuth(&set.scans[6]) - 30.0).abs() < 1e-9);
        assert!(set.scans[0].true_pose.translation.y > c.y);
        assert!(set.scans[6].true_pose.translation.y < c.y);
    }

    fn warp_spec(warp: Option<Sigma>, sigma: Sigma) -> SynthSpec {
        SynthSpec {
            views: Views::turntable(4),
            rays: (36, 28),
            sigma,
            warp,
            outlier_fraction: 0.02,
            seed: 21,
            ..SynthSpec::default()
        }
    }

    fn bias_along_rays(s: &SynthScan) -> Vec<f64> {
        s.ranges
            .iter()
            .zip(&s.clean)
            .map(|(r, c)| r - Vector3::from(*c).norm())
            .collect()
    }

    #[test]
    fn warp_reaches_the_requested_rms() {
        for (warp, name) in [
            (Sigma::Relative(0.008), "torus"),
            (Sigma::Absolute(0.003), "cad"),
        ] {
            let set = generate(
                builtin(name),
                &warp_spec(Some(warp), Sigma::Relative(0.002)),
            )
            .unwrap();
            let want = match warp {
                Sigma::Absolute(v) => v,
                Sigma::Relative(f) => f * set.bounding_sphere.1,
            };
            for s in &set.scans {
                assert!(s.points.len() > 100, "{}", s.points.len());
                assert!(
                    (s.warp_rms / want - 1.0).abs() < 1e-9,
                    "{} vs {want}",
                    s.warp_rms
                );
                // Recomputed from the recorded coefficients at every point.
                let sum: f64 = (0..s.points.len()).map(|k| s.point_bias(k).powi(2)).sum();
                let rms = (sum / s.points.len() as f64).sqrt();
                assert!((rms / want - 1.0).abs() < 1e-9, "{rms} vs {want}");
            }
        }
    }

    #[test]
    fn zero_warp_leaves_the_set_byte_identical() {
        let sigma = Sigma::Relative(0.01);
        let spec = SynthSpec {
            misregistration: Some((0.5, 0.01)),
            ..warp_spec(None, sigma)
        };
        let none = generate(builtin("torus"), &spec).unwrap();
        let zero = generate(
            builtin("torus"),
            &SynthSpec {
                warp: Some(Sigma::Absolute(0.0)),
                ..spec.clone()
            },
        )
        .unwrap();
        let warped = generate(
            builtin("torus"),
            &SynthSpec {
                warp: Some(Sigma::Relative(0.01)),
                ..spec
            },
        )
        .unwrap();
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        none.write(a.path()).unwrap();
        zero.write(b.path()).unwrap();
        let files = all_files(a.path());
        assert_eq!(files, all_files(b.path()));
        for f in &files {
            let x = std::fs::read(a.path().join(f)).unwrap();
            let y = std::fs::read(b.path().join(f)).unwrap();
            if f.as_os_str() != "meta.json" {
                assert!(x == y, "{} differs", f.display());
                continue;
            }
            // meta.json differs only by the recorded (zero) warp.
            let mut x: serde_json::Value = serde_json::from_slice(&x).unwrap();
            let mut y: serde_json::Value = serde_json::from_slice(&y).unwrap();
            assert!(x.get("warp").is_none());
            assert_eq!(y["warp"]["rms_abs"], 0.0);
            y.as_object_mut().unwrap().remove("warp");
            for (sx, sy) in x["scans"]
                .as_array_mut()
                .unwrap()
                .iter_mut()
                .zip(y["scans"].as_array_mut().unwrap())
            {
                assert!(sx.get("warp_rms").is_none());
                assert_eq!(sy["warp_rms"], 0.0);
                assert_eq!(
                    sy["warp_coefficients"],
                    serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
                );
                let o = sy.as_object_mut().unwrap();
                o.remove("warp_rms");
                o.remove("warp_coefficients");
            }
            assert_eq!(x, y);
        }
        // A warp draws from its own stream: the same rays hit, with the same noise and
        // outliers, and only the bias is added.
        for (n, w) in none.scans.iter().zip(&warped.scans) {
            assert_eq!(n.clean, w.clean);
            assert_eq!(n.ray_index, w.ray_index);
            assert_eq!(n.outlier, w.outlier);
            for k in 0..n.points.len() {
                let d = w.ranges[k] - n.ranges[k] - w.point_bias(k);
                assert!(d.abs() < 1e-12, "{d}");
            }
        }
    }

    #[test]
    fn warp_is_a_quadratic_in_image_coordinates() {
        let set = generate(
            builtin("sphere"),
            &SynthSpec {
                outlier_fraction: 0.0,
                ..warp_spec(Some(Sigma::Relative(0.01)), Sigma::Absolute(0.0))
            },
        )
        .unwrap();
        for s in &set.scans {
            let a = &s.warp_coefficients;
            let bias = bias_along_rays(s);
            let n = s.points.len();
            for k in (0..n).step_by(7) {
                let [u, v] = s.point_uv(k);
                assert!((-1.0..=1.0).contains(&u) && (-1.0..=1.0).contains(&v));
                // The explicit quadratic of the six Legendre terms.
                let p2 = |x: f64| 1.5 * x * x - 0.5;
                let q = a[0] + a[1] * u + a[2] * v + a[3] * p2(u) + a[4] * u * v + a[5] * p2(v);
                assert!((bias[k] - q).abs() < 1e-12, "{} vs {q}", bias[k]);
                assert!((warp_bias(a, u, v) - q).abs() < 1e-15);
                // (u, v) from the ray index and from the point's direction agree.
                for p in [s.points[k], s.clean[k]] {
                    let [du, dv] = image_uv_of_direction(p, s.fov_deg);
                    assert!((du - u).abs() < 1e-9 && (dv - v).abs() < 1e-9, "{du} {dv}");
                }
            }
            // Smooth: neighbouring rays differ by at most the field's gradient times the
            // grid step.
            let bound: f64 = 2.0 * a.iter().map(|c| c.abs()).sum::<f64>() * 3.0;
            let step = 2.0 / (set.spec.rays.0 - 1) as f64;
            for k in 1..n {
                if s.ray_index[k] == s.ray_index[k - 1] + 1 {
                    assert!((bias[k] - bias[k - 1]).abs() <= bound * step + 1e-12);
                }
            }
        }
        // The grid's corners and centre.
        assert_eq!(image_uv(0, (5, 3)), [-1.0, 1.0]);
        assert_eq!(image_uv(4, (5, 3)), [1.0, 1.0]);
        assert_eq!(image_uv(7, (5, 3)), [0.0, 0.0]);
        assert_eq!(image_uv(14, (5, 3)), [1.0, -1.0]);
        assert_eq!(image_uv(2, (3, 1)), [1.0, 0.0]);
    }

    #[test]
    fn warp_is_deterministic_and_differs_between_scans() {
        let spec = warp_spec(Some(Sigma::Relative(0.008)), Sigma::Relative(0.002));
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| generate(builtin("torus"), &spec).unwrap());
        let two = generate(builtin("torus"), &spec).unwrap();
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        one.write(a.path()).unwrap();
        two.write(b.path()).unwrap();
        let files = all_files(a.path());
        assert_eq!(files, all_files(b.path()));
        for f in &files {
            let x = std::fs::read(a.path().join(f)).unwrap();
            let y = std::fs::read(b.path().join(f)).unwrap();
            assert!(x == y, "{} differs", f.display());
        }
        // Every pair of scans has its own field.
        for (i, s) in one.scans.iter().enumerate() {
            for t in &one.scans[i + 1..] {
                let d: f64 = s
                    .warp_coefficients
                    .iter()
                    .zip(&t.warp_coefficients)
                    .map(|(x, y)| (x - y).abs())
                    .sum();
                assert!(d > 0.1 * s.warp_rms, "{} and {}", s.name, t.name);
            }
        }
        // Another seed, another field.
        let other = generate(builtin("torus"), &SynthSpec { seed: 22, ..spec }).unwrap();
        assert_ne!(
            other.scans[0].warp_coefficients,
            one.scans[0].warp_coefficients
        );
        // meta.json carries the coefficients and the achieved RMS of every scan.
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(a.path().join("meta.json")).unwrap())
                .unwrap();
        assert_eq!(meta["warp"]["terms"], serde_json::json!(WARP_TERMS));
        for (m, s) in meta["scans"].as_array().unwrap().iter().zip(&one.scans) {
            // (serde_json's default parser may be one ulp off the written value.)
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-15 * y.abs();
            let c: Vec<f64> = serde_json::from_value(m["warp_coefficients"].clone()).unwrap();
            assert_eq!(c.len(), 6);
            for (x, y) in c.iter().zip(&s.warp_coefficients) {
                assert!(close(*x, *y), "{x} vs {y}");
            }
            assert!(close(m["warp_rms"].as_f64().unwrap(), s.warp_rms));
        }
        let yaml = std::fs::read_to_string(a.path().join("set.yaml")).unwrap();
        assert!(yaml.contains("calibration warp"), "{yaml}");
    }

    #[test]
    fn warp_moves_points_along_their_rays() {
        let set = generate(
            builtin("cad"),
            &warp_spec(Some(Sigma::Relative(0.01)), Sigma::Absolute(0.0)),
        )
        .unwrap();
        let r = set.bounding_sphere.1;
        for s in &set.scans {
            let mut moved = 0.0;
            for k in 0..s.points.len() {
                if s.outlier[k] {
                    continue;
                }
                let (p, c) = (Vector3::from(s.points[k]), Vector3::from(s.clean[k]));
                let b = s.point_bias(k);
                // p = c + b · (unit ray direction): along the ray, by exactly the bias.
                assert!((p - c - b * c.normalize()).norm() < 1e-12 * r);
                assert!((s.ranges[k] - p.norm()).abs() < 1e-12 * r);
                moved += (p - c).norm();
            }
            assert!(moved > 0.0);
        }
        // The noise is unchanged by the warp (noise-only RMS in meta.json).
        let dir = tempfile::tempdir().unwrap();
        set.write(dir.path()).unwrap();
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta.json")).unwrap())
                .unwrap();
        for m in meta["scans"].as_array().unwrap() {
            assert!(m["depth_noise_rms"].as_f64().unwrap() < 1e-12 * r);
        }
    }

    #[test]
    fn invalid_specs_are_refused() {
        let bad = [
            SynthSpec {
                rays: (0, 10),
                ..SynthSpec::default()
            },
            SynthSpec {
                outlier_fraction: 1.5,
                ..SynthSpec::default()
            },
            SynthSpec {
                sigma: Sigma::Relative(-0.01),
                ..SynthSpec::default()
            },
            SynthSpec {
                views: Views::Turntable {
                    count: 4,
                    elevations_deg: vec![],
                    distance: None,
                },
                ..SynthSpec::default()
            },
            SynthSpec {
                views: Views::Ring {
                    count: 0,
                    elevation_deg: 0.0,
                    distance: None,
                },
                ..SynthSpec::default()
            },
            SynthSpec {
                misregistration: Some((f64::NAN, 0.0)),
                ..SynthSpec::default()
            },
            SynthSpec {
                warp: Some(Sigma::Relative(-0.01)),
                ..SynthSpec::default()
            },
            SynthSpec {
                warp: Some(Sigma::Absolute(f64::INFINITY)),
                ..SynthSpec::default()
            },
        ];
        for spec in &bad {
            assert!(matches!(
                generate(builtin("sphere"), spec),
                Err(SynthError::InvalidSpec(_))
            ));
        }
        // A sensor inside the bounding sphere needs a field of view.
        let inside = SynthSpec {
            views: Views::Poses(vec![Pose {
                translation: Vector3::new(0.3, 0.0, 0.0),
                ..Pose::identity()
            }]),
            rays: (4, 4),
            ..SynthSpec::default()
        };
        assert!(matches!(
            generate(builtin("sphere"), &inside),
            Err(SynthError::SensorInside { .. })
        ));
        let with_fov = SynthSpec {
            fov_deg: Some(60.0),
            ..inside
        };
        let set = generate(builtin("sphere"), &with_fov).unwrap();
        assert_eq!(set.scans[0].points.len(), 16);
    }
}
