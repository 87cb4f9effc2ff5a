//! Single unstructured clouds: samples of a mesh's surface with isotropic 3D Gaussian noise,
//! no sensor, no rays, no scan structure — the setting of the learning-based point cloud
//! denoising literature (and of `beltrami denoise X.ply --sigma auto` on one file).
//!
//! [`generate_cloud`] samples a mesh ([`Sampling`]): `uniform` draws points uniformly over
//! the surface area ([`Mesh::sample_surface`]: a triangle with probability proportional to
//! its area, then a uniform point in it); `poisson` makes a Poisson-disk set of exactly the
//! requested count by **sample elimination** (Yuksel 2015, *Sample Elimination for
//! Generating Poisson Disk Sample Sets*, the method of Open3D's
//! `sample_points_poisson_disk`): [`POISSON_CANDIDATES`] × N uniform candidates, each with
//! the weight `Σ_j (1 − d̂_ij / ρ)^α` over the other candidates within `ρ = 2 r_max`,
//! `r_max = √(A / (2√3 N))` (A the surface area; ρ is the spacing of the densest,
//! hexagonal packing of N points), `d̂ = max(d, ρ β (1 − (N/M)^γ))`
//! ([`POISSON_ALPHA`], [`POISSON_BETA`], [`POISSON_GAMMA`]); the candidate with the largest
//! weight is removed and its neighbours' weights lowered until N are left (ties: the higher
//! candidate index goes first). Distances are Euclidean in 3D, as in Open3D, so across a
//! wall thinner than ρ the two sides thin each other out a little (ρ is 0.037 for 10 000
//! points on the built-in tube, whose wall is 0.04). The points keep the candidates' order.
//!
//! Then every point gets isotropic Gaussian noise: `p = q + σ · (z₁, z₂, z₃)`, `zₖ`
//! standard normal, `σ` absolute or a fraction of the mesh's bounding-sphere radius
//! ([`Mesh::bounding_sphere`], the radius of the literature's unit-sphere frame). σ is per
//! axis, so it is also the noise along the surface normal — what `noise_sigma` means.
//!
//! [`UnstructuredCloud::write`] writes a folder:
//!
//! ```text
//! cloud.ply    the noisy points (double x y z), one channel
//! clean.ply    the samples before noise, row by row with cloud.ply
//! gt.ply       the mesh
//! set.yaml     a version 1 config denoising cloud.ply with noise_sigma = the true σ
//! meta.json    every parameter, the seed, σ (kind "unstructured")
//! ```
//!
//! `beltrami eval --pred cloud.ply --gt gt.ply` scores it (or a denoised version of it)
//! against the mesh.
//!
//! # Determinism
//!
//! The samples come from one generator seeded from (seed, sampling) and the noise from
//! another seeded from the seed alone, drawn point by point in order: the same spec gives
//! byte-identical files on every machine and thread count, and two clouds that differ only
//! in σ have the same samples and the same standard normal draws (σ only scales them).

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::fmt::Write as _;
use std::path::Path;

use rayon::prelude::*;
use serde::Serialize;

use crate::io::atomic::write_atomically;
use crate::io::ply::{write_ply, Encoding, PlyCloud, ScalarType};
use crate::mesh::Mesh;
use crate::neighborhood::ScanIndex;
use crate::scanset::Pose;
use crate::synth::{Sigma, SynthError};
use crate::synthetic::Rng;

/// Candidates per output point of the Poisson-disk sample elimination (Open3D's
/// `init_factor` default).
pub const POISSON_CANDIDATES: usize = 5;
/// Exponent α of the elimination weight (Yuksel 2015).
pub const POISSON_ALPHA: f64 = 8.0;
/// β of the lower distance limit of the elimination weight (Yuksel 2015).
pub const POISSON_BETA: f64 = 0.65;
/// γ of the lower distance limit of the elimination weight (Yuksel 2015).
pub const POISSON_GAMMA: f64 = 1.5;
/// Most points of a `uniform` cloud.
pub const MAX_UNIFORM_POINTS: usize = 50_000_000;
/// Most points of a `poisson` cloud (its candidates and their neighbour pairs are held in
/// memory: about 1 GB at this count).
pub const MAX_POISSON_POINTS: usize = 1_000_000;
/// Neighbours looked up per candidate within ρ (about 18 are expected; more only where the
/// surface folds back within ρ).
const POISSON_NEIGHBOURS: usize = 256;

const DOMAIN_SAMPLES: u64 = 11;
const DOMAIN_NOISE: u64 = 12;

/// How the surface is sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampling {
    /// Independent, uniform over the surface area.
    Uniform,
    /// Poisson-disk by sample elimination, exactly the requested count.
    Poisson,
}

impl Sampling {
    /// `uniform` or `poisson`.
    pub fn name(self) -> &'static str {
        match self {
            Sampling::Uniform => "uniform",
            Sampling::Poisson => "poisson",
        }
    }

    /// The sampling called `name` (`uniform`, `poisson`), if any.
    pub fn from_name(name: &str) -> Option<Sampling> {
        match name {
            "uniform" => Some(Sampling::Uniform),
            "poisson" => Some(Sampling::Poisson),
            _ => None,
        }
    }
}

/// Everything [`generate_cloud`] needs besides the mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudSpec {
    /// How the surface is sampled.
    pub sampling: Sampling,
    /// Number of points, at least 1 (at most [`MAX_UNIFORM_POINTS`] or
    /// [`MAX_POISSON_POINTS`]).
    pub points: usize,
    /// Noise σ per axis, absolute or relative to the bounding-sphere radius; ≥ 0.
    pub sigma: Sigma,
    /// The seed of all randomness.
    pub seed: u64,
    /// What the mesh is (`tube`, a file name, …), for `meta.json` and `set.yaml`.
    pub mesh_name: String,
}

impl Default for CloudSpec {
    /// 10 000 Poisson-disk points, σ = 1 % of the radius, seed 0.
    fn default() -> Self {
        CloudSpec {
            sampling: Sampling::Poisson,
            points: 10_000,
            sigma: Sigma::Relative(0.01),
            seed: 0,
            mesh_name: "mesh".to_string(),
        }
    }
}

/// A generated cloud with its ground truth.
#[derive(Debug, Clone)]
pub struct UnstructuredCloud {
    /// The ground-truth mesh.
    pub mesh: Mesh,
    /// The noisy points.
    pub points: Vec<[f64; 3]>,
    /// The surface samples they were made from, in the same order.
    pub clean: Vec<[f64; 3]>,
    /// The true σ per axis, world units.
    pub sigma_abs: f64,
    /// Bounding-sphere centre and radius of the mesh.
    pub bounding_sphere: ([f64; 3], f64),
    /// Surface area of the mesh.
    pub area: f64,
    /// RMS per axis of `points − clean`, as achieved (`√(mean |p − q|² / 3)`).
    pub noise_rms: f64,
    /// The elimination's neighbourhood radius ρ (`poisson` only).
    pub poisson_radius: Option<f64>,
    /// The spec it was made from.
    pub spec: CloudSpec,
}

fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// An independent generator for (seed, domain, index).
fn stream(seed: u64, domain: u64, index: u64) -> Rng {
    let mut k = mix64(seed.wrapping_add(0x2545_F491_4F6C_DD1D));
    k = mix64(k ^ domain.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    k = mix64(k ^ index.wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
    Rng::new(k)
}

/// `n` points uniformly distributed over the surface of `mesh` from the generator of
/// `seed` (see the module docs); empty when the mesh has no area.
pub fn uniform_samples(mesh: &Mesh, n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = stream(seed, DOMAIN_SAMPLES, 0);
    mesh.sample_surface(n, &mut rng)
}

/// A weight key ordered by value (then by candidate index, higher first).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Key(f64, u32);

impl Eq for Key {}

impl Ord for Key {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// `n` Poisson-disk points on the surface of `mesh` by sample elimination from
/// [`POISSON_CANDIDATES`] · `n` uniform candidates of `seed` (see the module docs), and the
/// elimination's neighbourhood radius ρ. Fewer than `n` only when the mesh has no area
/// (then none).
pub fn poisson_disk_samples(mesh: &Mesh, n: usize, seed: u64) -> (Vec<[f64; 3]>, f64) {
    let m = n.saturating_mul(POISSON_CANDIDATES);
    let mut rng = stream(seed, DOMAIN_SAMPLES, 1);
    let candidates = mesh.sample_surface(m, &mut rng);
    let area = mesh.area();
    let rho = 2.0 * (area / (2.0 * 3f64.sqrt() * n.max(1) as f64)).sqrt();
    if candidates.len() <= n || !(rho > 0.0 && rho.is_finite()) {
        return (candidates, rho);
    }
    let Ok(index) = ScanIndex::build(&candidates) else {
        return (candidates, rho);
    };
    let d_min = rho * POISSON_BETA * (1.0 - (n as f64 / m as f64).powf(POISSON_GAMMA));
    let weight = |d: f64| (1.0 - d.max(d_min) / rho).max(0.0).powf(POISSON_ALPHA);
    // Symmetric neighbour pairs (i < j) within ρ, with their weights.
    let lists: Vec<Vec<(u32, f64)>> = candidates
        .par_iter()
        .enumerate()
        .map_init(Vec::new, |found, (i, p)| {
            found.clear();
            index.nearest_within(p, POISSON_NEIGHBOURS, rho, found);
            found
                .iter()
                .filter(|&&j| j as usize != i)
                .map(|&j| {
                    let q = candidates[j as usize];
                    let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2))
                        .sqrt();
                    (j, weight(d))
                })
                .collect()
        })
        .collect();
    let mut pairs: Vec<(u32, u32, f64)> = Vec::new();
    for (i, list) in lists.iter().enumerate() {
        for &(j, w) in list {
            let (a, b) = ((i as u32).min(j), (i as u32).max(j));
            pairs.push((a, b, w));
        }
    }
    drop(lists);
    pairs.sort_unstable_by_key(|x| (x.0, x.1));
    pairs.dedup_by(|x, y| x.0 == y.0 && x.1 == y.1);
    // Adjacency in compressed rows.
    let mut start = vec![0usize; m + 1];
    for &(a, b, _) in &pairs {
        start[a as usize + 1] += 1;
        start[b as usize + 1] += 1;
    }
    for i in 0..m {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut adjacent = vec![(0u32, 0.0f64); start[m]];
    for &(a, b, w) in &pairs {
        adjacent[fill[a as usize]] = (b, w);
        fill[a as usize] += 1;
        adjacent[fill[b as usize]] = (a, w);
        fill[b as usize] += 1;
    }
    drop(pairs);
    let mut total: Vec<f64> = (0..m)
        .map(|i| adjacent[start[i]..start[i + 1]].iter().map(|e| e.1).sum())
        .collect();
    let mut alive = vec![true; m];
    let mut heap: BinaryHeap<Key> = (0..m).map(|i| Key(total[i], i as u32)).collect();
    let mut left = m;
    while left > n {
        let Some(Key(w, i)) = heap.pop() else {
            break;
        };
        let i = i as usize;
        if !alive[i] || w.to_bits() != total[i].to_bits() {
            continue;
        }
        alive[i] = false;
        left -= 1;
        for &(j, wij) in &adjacent[start[i]..start[i + 1]] {
            let j = j as usize;
            if alive[j] {
                total[j] -= wij;
                heap.push(Key(total[j], j as u32));
            }
        }
    }
    let kept = candidates
        .into_iter()
        .zip(alive)
        .filter_map(|(p, a)| a.then_some(p))
        .collect();
    (kept, rho)
}

/// Samples `mesh` and adds the noise of `spec` (see the module docs).
///
/// # Errors
///
/// [`SynthError::InvalidSpec`] for no points, too many points, or a negative or non-finite
/// σ; [`SynthError::DegenerateMesh`] when the mesh has no extent or no area.
pub fn generate_cloud(mesh: Mesh, spec: &CloudSpec) -> Result<UnstructuredCloud, SynthError> {
    let max = match spec.sampling {
        Sampling::Uniform => MAX_UNIFORM_POINTS,
        Sampling::Poisson => MAX_POISSON_POINTS,
    };
    if spec.points == 0 || spec.points > max {
        return Err(SynthError::InvalidSpec(format!(
            "points: {} must be from 1 to {max} for {} sampling",
            spec.points,
            spec.sampling.name()
        )));
    }
    let (Sigma::Absolute(s) | Sigma::Relative(s)) = spec.sigma;
    if !(s.is_finite() && s >= 0.0) {
        return Err(SynthError::InvalidSpec(format!(
            "sigma: {s} must be finite and >= 0"
        )));
    }
    let (centre, radius) = mesh.bounding_sphere();
    if !(radius.is_finite() && radius > 0.0) {
        return Err(SynthError::DegenerateMesh(radius));
    }
    let area = mesh.area();
    if !(area.is_finite() && area > 0.0) {
        return Err(SynthError::DegenerateMesh(radius));
    }
    let sigma_abs = match spec.sigma {
        Sigma::Absolute(s) => s,
        Sigma::Relative(f) => f * radius,
    };
    let (clean, poisson_radius) = match spec.sampling {
        Sampling::Uniform => (uniform_samples(&mesh, spec.points, spec.seed), None),
        Sampling::Poisson => {
            let (p, rho) = poisson_disk_samples(&mesh, spec.points, spec.seed);
            (p, Some(rho))
        }
    };
    let mut rng = stream(spec.seed, DOMAIN_NOISE, 0);
    let mut sum_sq = 0.0;
    let points: Vec<[f64; 3]> = clean
        .iter()
        .map(|q| {
            let z = [rng.normal(), rng.normal(), rng.normal()];
            let p = [0, 1, 2].map(|k| q[k] + sigma_abs * z[k]);
            sum_sq += (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
            p
        })
        .collect();
    let noise_rms = (sum_sq / (3 * points.len().max(1)) as f64).sqrt();
    Ok(UnstructuredCloud {
        mesh,
        points,
        clean,
        sigma_abs,
        bounding_sphere: (centre, radius),
        area,
        noise_rms,
        poisson_radius,
        spec: spec.clone(),
    })
}

/// A test-size cloud in memory: `points` Poisson-disk samples of the built-in mesh `shape`
/// ([`Mesh::builtin`]: `sphere`, `tube`, …) with σ = `sigma_fraction` of its bounding
/// radius, seeded; the points are `.points`, the truth mesh `.mesh`, σ `.sigma_abs`.
/// `None` for an unknown shape or an invalid spec.
///
/// ```
/// let c = beltrami::lab::cloud::noisy_cloud("tube", 500, 0.01, 7).unwrap();
/// assert_eq!(c.points.len(), 500);
/// assert!((c.sigma_abs - 0.01).abs() < 1e-12); // the tube's bounding radius is 1
/// ```
pub fn noisy_cloud(
    shape: &str,
    points: usize,
    sigma_fraction: f64,
    seed: u64,
) -> Option<UnstructuredCloud> {
    let spec = CloudSpec {
        sampling: Sampling::Poisson,
        points,
        sigma: Sigma::Relative(sigma_fraction),
        seed,
        mesh_name: shape.to_string(),
    };
    generate_cloud(Mesh::builtin(shape)?, &spec).ok()
}

#[derive(Serialize)]
struct MeshMeta<'a> {
    name: &'a str,
    vertices: usize,
    triangles: usize,
    area: f64,
    bounding_box_min: [f64; 3],
    bounding_box_max: [f64; 3],
    bounding_sphere_centre: [f64; 3],
    bounding_sphere_radius: f64,
}

#[derive(Serialize)]
struct SamplingMeta {
    method: &'static str,
    points: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    candidates: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    radius: Option<f64>,
    model: &'static str,
}

#[derive(Serialize)]
struct NoiseMeta {
    sigma_kind: &'static str,
    sigma_value: f64,
    sigma_abs: f64,
    rms_per_axis: f64,
    model: &'static str,
}

#[derive(Serialize)]
struct ScanMeta {
    name: &'static str,
    scan_file: &'static str,
    clean_file: &'static str,
    points: usize,
    true_pose: [f64; 16],
    written_pose: [f64; 16],
}

#[derive(Serialize)]
struct FilesMeta {
    cloud: &'static str,
    clean: &'static str,
    gt: &'static str,
}

#[derive(Serialize)]
struct Meta<'a> {
    generator: &'static str,
    kind: &'static str,
    seed: u64,
    mesh: MeshMeta<'a>,
    sampling: SamplingMeta,
    noise: NoiseMeta,
    total_points: usize,
    files: FilesMeta,
    config: &'static str,
    scans: [ScanMeta; 1],
}

/// A YAML-safe one-line rendering for comments.
fn comment_text(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

impl UnstructuredCloud {
    /// The text of `set.yaml`: one scan, `cloud.ply`, identity pose, `noise_sigma` the true
    /// σ (`auto` for a noise-free cloud), output `out/denoised.ply`.
    pub fn config_yaml(&self) -> String {
        let mut y = String::new();
        let _ = writeln!(
            y,
            "# Synthetic unstructured cloud made by `beltrami synth --unstructured {}` (seed {}): \
             {} points of {}.",
            self.spec.sampling.name(),
            self.spec.seed,
            self.points.len(),
            comment_text(&self.spec.mesh_name)
        );
        y.push_str(
            "# Ground truth: gt.ply (mesh), clean.ply (the samples before noise, row by row with \
             cloud.ply);\n# meta.json has every parameter. No sensor: the identity pose.\n",
        );
        y.push_str("version: 1\n\nparams:\n");
        if self.sigma_abs > 0.0 {
            let _ = writeln!(
                y,
                "  noise_sigma: {:?}   # the true noise σ per axis (isotropic Gaussian), world units",
                self.sigma_abs
            );
        } else {
            y.push_str("  noise_sigma: auto   # the cloud is noise-free\n");
        }
        y.push_str(
            "\njobs:\n  - name: synth\n    scans:\n      - name: cloud\n        path: cloud.ply\n    \
             denoise: all\n    output:\n      merged: out/denoised.ply\n",
        );
        y
    }

    /// The text of `meta.json`.
    pub fn meta_json(&self) -> String {
        let (lo, hi) = self.mesh.bounding_box();
        let (sigma_kind, sigma_value) = match self.spec.sigma {
            Sigma::Absolute(s) => ("absolute", s),
            Sigma::Relative(s) => ("relative", s),
        };
        let identity = Pose::identity().to_row_major();
        let poisson = self.spec.sampling == Sampling::Poisson;
        let meta = Meta {
            generator: "beltrami synth",
            kind: "unstructured",
            seed: self.spec.seed,
            mesh: MeshMeta {
                name: &self.spec.mesh_name,
                vertices: self.mesh.vertices.len(),
                triangles: self.mesh.triangles.len(),
                area: self.area,
                bounding_box_min: lo,
                bounding_box_max: hi,
                bounding_sphere_centre: self.bounding_sphere.0,
                bounding_sphere_radius: self.bounding_sphere.1,
            },
            sampling: SamplingMeta {
                method: self.spec.sampling.name(),
                points: self.points.len(),
                candidates: poisson.then(|| self.spec.points * POISSON_CANDIDATES),
                radius: self.poisson_radius,
                model: if poisson {
                    "Poisson disk by sample elimination (Yuksel 2015): candidates uniform over \
                     the area; weight of a candidate = sum over the others within radius of \
                     (1 - max(d, d_min)/radius)^8, d_min = 0.65 radius (1 - (points/candidates)^1.5), \
                     radius = 2 sqrt(area / (2 sqrt(3) points)); the heaviest removed until \
                     points are left; candidates' order kept"
                } else {
                    "independent, uniform over the surface area (triangle by area, then a \
                     uniform point in it)"
                },
            },
            noise: NoiseMeta {
                sigma_kind,
                sigma_value,
                sigma_abs: self.sigma_abs,
                rms_per_axis: self.noise_rms,
                model: "isotropic 3D Gaussian: point = sample + sigma_abs * (N(0,1), N(0,1), \
                        N(0,1)); sigma_abs per axis (also along the normal); relative sigma: \
                        of bounding_sphere_radius",
            },
            total_points: self.points.len(),
            files: FilesMeta {
                cloud: "cloud.ply",
                clean: "clean.ply",
                gt: "gt.ply",
            },
            config: "set.yaml",
            scans: [ScanMeta {
                name: "cloud",
                scan_file: "cloud.ply",
                clean_file: "clean.ply",
                points: self.points.len(),
                true_pose: identity,
                written_pose: identity,
            }],
        };
        let mut text = serde_json::to_string_pretty(&meta).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Writes `cloud.ply`, `clean.ply`, `gt.ply`, `set.yaml` and `meta.json` into `dir`
    /// (created if needed; see the module docs), every file atomically.
    ///
    /// # Errors
    ///
    /// [`SynthError::Io`] if the folder cannot be created or a text file written,
    /// [`SynthError::Ply`] if a PLY file cannot be written.
    pub fn write(&self, dir: &Path) -> Result<(), SynthError> {
        std::fs::create_dir_all(dir).map_err(|source| SynthError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let le = Encoding::BinaryLittleEndian;
        for (name, points) in [("cloud.ply", &self.points), ("clean.ply", &self.clean)] {
            let cloud = PlyCloud::new(points.clone(), ScalarType::F64);
            write_ply(&dir.join(name), &cloud, le)?;
        }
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
    use crate::mesh::MeshIndex;

    fn spec(sampling: Sampling, points: usize, sigma: f64, seed: u64) -> CloudSpec {
        CloudSpec {
            sampling,
            points,
            sigma: Sigma::Relative(sigma),
            seed,
            mesh_name: "test".into(),
        }
    }

    /// Distance from each point to its nearest other point.
    fn nn_distances(points: &[[f64; 3]]) -> Vec<f64> {
        let index = ScanIndex::build(points).unwrap();
        points.iter().map(|p| index.kth_distance(p, 2)).collect()
    }

    #[test]
    fn samplers_give_the_count_on_the_surface_with_the_noise_asked_for() {
        for name in ["sphere", "cad", "tube", "chair"] {
            let mesh = Mesh::builtin(name).unwrap();
            let index = MeshIndex::new(&mesh).unwrap();
            let (_, radius) = mesh.bounding_sphere();
            for sampling in [Sampling::Uniform, Sampling::Poisson] {
                let c = generate_cloud(mesh.clone(), &spec(sampling, 3000, 0.02, 4)).unwrap();
                assert_eq!(c.points.len(), 3000, "{name} {sampling:?}");
                assert_eq!(c.clean.len(), 3000);
                let off = c
                    .clean
                    .iter()
                    .map(|q| index.distance(q))
                    .fold(0.0, f64::max);
                assert!(
                    off < 1e-12,
                    "{name} {sampling:?}: sample {off} off the surface"
                );
                assert!((c.sigma_abs - 0.02 * radius).abs() < 1e-15);
                // Per-axis RMS of the displacement: 9 000 draws, standard error 0.75 %.
                let ms: f64 = c
                    .points
                    .iter()
                    .zip(&c.clean)
                    .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>())
                    .sum::<f64>()
                    / (3.0 * 3000.0);
                assert!(
                    (ms.sqrt() / c.sigma_abs - 1.0).abs() < 0.03,
                    "{name}: {}",
                    ms.sqrt()
                );
                assert!((c.noise_rms - ms.sqrt()).abs() < 1e-12 * c.sigma_abs);
                // Isotropic: each axis on its own, and no mean offset.
                for k in 0..3 {
                    let d: Vec<f64> = c
                        .points
                        .iter()
                        .zip(&c.clean)
                        .map(|(p, q)| p[k] - q[k])
                        .collect();
                    let mean = d.iter().sum::<f64>() / d.len() as f64;
                    let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
                    assert!(
                        mean.abs() < 0.06 * c.sigma_abs,
                        "{name} axis {k} mean {mean}"
                    );
                    assert!((rms / c.sigma_abs - 1.0).abs() < 0.05, "{name} axis {k}");
                }
            }
        }
    }

    #[test]
    fn samples_are_deterministic_from_the_seed() {
        let mesh = Mesh::builtin("torus").unwrap();
        for sampling in [Sampling::Uniform, Sampling::Poisson] {
            let a = generate_cloud(mesh.clone(), &spec(sampling, 1500, 0.01, 9)).unwrap();
            let b = generate_cloud(mesh.clone(), &spec(sampling, 1500, 0.01, 9)).unwrap();
            let c = generate_cloud(mesh.clone(), &spec(sampling, 1500, 0.01, 10)).unwrap();
            assert_eq!(a.points, b.points);
            assert_eq!(a.meta_json(), b.meta_json());
            assert_ne!(a.points, c.points);
            // Another σ: the same samples, the same draws scaled.
            let d = generate_cloud(mesh.clone(), &spec(sampling, 1500, 0.03, 9)).unwrap();
            assert_eq!(a.clean, d.clean);
            for ((pa, pd), q) in a.points.iter().zip(&d.points).zip(&a.clean) {
                for k in 0..3 {
                    let (za, zd) = ((pa[k] - q[k]) / a.sigma_abs, (pd[k] - q[k]) / d.sigma_abs);
                    assert!((za - zd).abs() < 1e-9, "{za} {zd}");
                }
            }
        }
        // Any thread count, the same points.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let one = pool.install(|| poisson_disk_samples(&mesh, 1200, 3));
        assert_eq!(one, poisson_disk_samples(&mesh, 1200, 3));
    }

    #[test]
    fn poisson_samples_are_evenly_spaced() {
        let mesh = Mesh::builtin("sphere").unwrap();
        let n = 4000;
        let (poisson, rho) = poisson_disk_samples(&mesh, n, 1);
        let uniform = uniform_samples(&mesh, n, 1);
        assert_eq!(poisson.len(), n);
        let p = nn_distances(&poisson);
        let u = nn_distances(&uniform);
        let min = |d: &[f64]| d.iter().copied().fold(f64::INFINITY, f64::min);
        let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
        let cv = |d: &[f64]| {
            let m = mean(d);
            (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64).sqrt() / m
        };
        eprintln!(
            "rho {rho:.4}: poisson nn min {:.4} mean {:.4} cv {:.3}; uniform min {:.4} \
             mean {:.4} cv {:.3}",
            min(&p),
            mean(&p),
            cv(&p),
            min(&u),
            mean(&u),
            cv(&u)
        );
        // ρ is the spacing of the densest (hexagonal) packing of n points; sample
        // elimination reaches about 0.75–0.85 of it between neighbours (Yuksel 2015; here:
        // min 0.69 ρ, mean 0.79 ρ). Independent samples come arbitrarily close.
        assert!(min(&p) > 0.6 * rho, "poisson min {}", min(&p));
        assert!(mean(&p) > 0.75 * rho, "poisson mean {}", mean(&p));
        assert!(min(&u) < 0.1 * rho);
        assert!(cv(&p) < 0.5 * cv(&u), "{} vs {}", cv(&p), cv(&u));
    }

    #[test]
    fn the_test_helper_builds_a_noisy_sphere_and_the_thin_tube() {
        let sphere = noisy_cloud("sphere", 800, 0.01, 1).unwrap();
        assert_eq!(sphere.points.len(), 800);
        let rms = (sphere
            .points
            .iter()
            .map(|p| ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 1.0).powi(2))
            .sum::<f64>()
            / 800.0)
            .sqrt();
        // Radial error of isotropic noise is σ (the mesh is within 5e-4 of the unit sphere).
        assert!((rms / 0.01 - 1.0).abs() < 0.12, "{rms}");
        let tube = noisy_cloud("tube", 800, 0.01, 1).unwrap();
        assert_eq!(tube.mesh, Mesh::builtin("tube").unwrap());
        assert!(tube.points.iter().all(|p| p.iter().all(|v| v.is_finite())));
        assert!(noisy_cloud("teapot", 10, 0.01, 1).is_none());
        assert!(noisy_cloud("tube", 0, 0.01, 1).is_none());
        assert!(noisy_cloud("tube", 10, -1.0, 1).is_none());
    }

    #[test]
    fn a_written_cloud_has_its_files_and_meta() {
        let dir = tempfile::tempdir().unwrap();
        let c = noisy_cloud("plate", 300, 0.02, 2).unwrap();
        c.write(dir.path()).unwrap();
        for f in ["cloud.ply", "clean.ply", "gt.ply", "set.yaml", "meta.json"] {
            assert!(dir.path().join(f).is_file(), "{f}");
        }
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("meta.json")).unwrap())
                .unwrap();
        assert_eq!(meta["kind"], "unstructured");
        assert_eq!(meta["mesh"]["name"], "plate");
        assert_eq!(meta["seed"], 2);
        assert_eq!(meta["sampling"]["method"], "poisson");
        assert_eq!(meta["noise"]["sigma_abs"].as_f64(), Some(c.sigma_abs));
        let read = |f: &str| {
            crate::io::ply::read_ply(&dir.path().join(f), &Default::default())
                .unwrap()
                .positions
        };
        assert_eq!(read("cloud.ply"), c.points);
        assert_eq!(read("clean.ply"), c.clean);
        let yaml = std::fs::read_to_string(dir.path().join("set.yaml")).unwrap();
        assert!(
            yaml.contains(&format!("noise_sigma: {:?}", c.sigma_abs)),
            "{yaml}"
        );
    }
}
