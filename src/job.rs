//! Running one job of a config: read its scans, denoise, write its outputs.
//!
//! This is the seam between the file formats (`io`) and the algorithm
//! (`pipeline`): it resolves poses, applies the non-finite policy, carries
//! every input vertex property to the outputs, and writes each output through
//! a temporary file renamed into place. It never prints; the caller gets a
//! [`JobReport`].

use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::flow::registration::{RegistrationReport, RigidMotion};
use crate::interscan::{inter_scan_residual, InterScan};
use crate::io::atomic::{self, Staged};
use crate::io::config::{JobSpec, ScanSource};
use crate::io::ply::{
    self, Column, ColumnData, Encoding, PlyCloud, PlyError, ReadOptions, ScalarType,
};
use crate::io::poses::{self, PosesConfig, PosesError, PosesScan};
use crate::io::{e57, las, ScanData};
use crate::params::{NonFinitePolicy, Params, RegistrationMode};
use crate::pipeline::{self, DenoiseReport, IterationStats, Observer, ScanInput};
use crate::resources::{self, Budget, BudgetSource, MemoryEstimate, ScanCounts};
use crate::scanset::Pose;
use crate::tiles::{self, TileReport, TilesReport};

/// Why a job failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// A scan file could not be read or parsed.
    #[error(transparent)]
    Read(Box<PlyError>),
    /// An E57 file could not be read or written.
    #[error(transparent)]
    E57(Box<e57::E57Error>),
    /// A LAS/LAZ file could not be read or written.
    #[error(transparent)]
    Las(Box<las::LasError>),
    /// A scan has no vertices.
    #[error("{path}: scan '{scan}' has no points")]
    EmptyScan {
        /// Scan name.
        scan: String,
        /// Its file.
        path: PathBuf,
    },
    /// A scan has NaN or infinite coordinates and the policy is `fail`.
    #[error("{path}: {count} of {total} points have NaN or infinite coordinates (first at vertex {first}); set `non_finite: drop` to drop them")]
    NonFinite {
        /// Its file.
        path: PathBuf,
        /// How many.
        count: usize,
        /// Vertices in the file.
        total: usize,
        /// Index of the first one.
        first: usize,
    },
    /// A scan has fewer points than `k_min`.
    #[error(
        "{path}: scan '{scan}' has {points} usable points, fewer than neighbors.k_min = {k_min}; leave the scan out of the job or lower neighbors.k_min"
    )]
    TooFewPoints {
        /// Scan name.
        scan: String,
        /// Its file.
        path: PathBuf,
        /// Usable points.
        points: usize,
        /// Required minimum.
        k_min: usize,
    },
    /// An output would overwrite an input.
    #[error(
        "{output}: output path is also an input of this job ({input}); refusing to overwrite it"
    )]
    OutputIsInput {
        /// The output path.
        output: PathBuf,
        /// The input it equals.
        input: PathBuf,
    },
    /// The output folder cannot be created.
    #[error("{path}: cannot create output folder: {source}")]
    OutputDir {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// An output could not be written (staged) or renamed into place.
    #[error("{path}: cannot write output: {source}{}", replaced_note(.replaced))]
    Output {
        /// The output.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
        /// Outputs of this job already replaced when a later rename failed.
        replaced: Vec<PathBuf>,
    },
    /// The job's estimated memory exceeds the budget: with `--max-memory` its upper
    /// bound, against the available memory its floor (`MemoryEstimate::minimum`).
    #[error("{}", memory_message(estimate, *needed, *target_points, budget))]
    Memory {
        /// The estimate (boxed: it is large, and errors travel by value).
        estimate: Box<MemoryEstimate>,
        /// Bytes compared with the budget (see [`MemoryCheck::needed`]).
        needed: u64,
        /// Target points.
        target_points: usize,
        /// The budget it exceeds.
        budget: Budget,
    },
    /// The job is larger than the pipeline's indices can address.
    #[error("{what}")]
    TooLarge {
        /// Which limit, with the numbers.
        what: String,
    },
    /// The computation produced a non-finite coordinate or normal (a bug); nothing written.
    #[error("{count} non-finite output values (positions or normals) in target scan '{scan}'; nothing written (please report this)")]
    NonFiniteResult {
        /// The scan.
        scan: String,
        /// How many values.
        count: usize,
    },
    /// An interruption (SIGINT, SIGTERM) arrived before the job's computation finished;
    /// nothing was written.
    #[error("interrupted before the results were complete; nothing written")]
    Interrupted,
    /// The algorithm refused the input.
    #[error(transparent)]
    Pipeline(#[from] pipeline::PipelineError),
    /// The poses config (`output.poses`) could not be written (staged).
    #[error(transparent)]
    Poses(#[from] PosesError),
}

/// One scan of a job, loaded and posed.
#[derive(Debug, Clone)]
pub struct LoadedScan {
    /// Scan name.
    pub name: String,
    /// Its file.
    pub path: PathBuf,
    /// Sensor-to-world pose.
    pub pose: Pose,
    /// Channel weight, if given.
    pub weight: Option<f64>,
    /// The scan's noise level, if given.
    pub sigma: Option<f64>,
    /// The file's contents with non-finite points removed (sensor frame).
    pub cloud: PlyCloud,
    /// World-frame positions of `cloud`'s points.
    pub world: Vec<[f64; 3]>,
    /// Vertices in the file.
    pub vertices_in_file: usize,
    /// Non-finite points dropped.
    pub dropped_non_finite: usize,
    /// What an E57 or LAS/LAZ scan keeps to be written back in its format.
    pub data: ScanData,
}

/// What a job did, for the run report.
#[derive(Debug, Clone, Serialize)]
pub struct JobReport {
    /// Job name.
    pub name: String,
    /// Per-scan inputs.
    pub scans: Vec<ScanReport>,
    /// Indices of the target scans.
    pub targets: Vec<usize>,
    /// Target points denoised.
    pub target_points: usize,
    /// The resolved parameters.
    pub params: crate::params::Params,
    /// The job's local origin (world units), subtracted before and added back after
    /// the computation.
    pub origin: [f64; 3],
    /// The memory estimate and the budget it was checked against.
    pub memory: MemoryCheck,
    /// What the algorithm measured.
    pub denoise: DenoiseReport,
    /// Seconds spent reading inputs.
    pub load_s: f64,
    /// Seconds spent writing outputs.
    pub write_s: f64,
    /// How well the scans agree with each other where they overlap, before and after
    /// (world units; docs/metrics.md, "Inter-scan residual").
    pub inter_scan: InterScanChange,
    /// Seconds spent measuring `inter_scan` (both).
    pub inter_scan_s: f64,
    /// Files written.
    pub outputs: Vec<PathBuf>,
    /// `output.poses`: what the written config's poses are.
    pub poses: Option<PosesOutput>,
    /// Warnings and notes (ignored PLY elements, dropped points).
    pub notes: Vec<String>,
    /// The target scans' points before and after, with `RunOptions::keep_points`
    /// (for the visual report; never serialised).
    #[serde(skip)]
    pub points: Option<Box<JobPoints>>,
    /// A tiled job's tiles (`tiles:`): halo, and per tile its points, time and memory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tiles: Option<TilesReport>,
}

/// Per-point data of a finished job, for the visual report: per target scan (in
/// `targets` order), in the job's local frame (world − `origin`).
#[derive(Debug, Clone, Default)]
pub struct JobPoints {
    /// Input positions.
    pub before: Vec<Vec<[f64; 3]>>,
    /// Denoised positions.
    pub after: Vec<Vec<[f64; 3]>>,
    /// What the last iteration did at each point.
    pub last: Vec<Vec<pipeline::PointState>>,
}

/// The config of refined poses a job wrote (`output.poses`).
#[derive(Debug, Clone, Serialize)]
pub struct PosesOutput {
    /// The file.
    pub path: PathBuf,
    /// Whether its poses hold the registration's rigid correction (`rigid` or
    /// `rigid_warp` applied); otherwise they are the input poses, unchanged.
    pub refined: bool,
    /// What they are and why, in one line (also among the job's notes).
    pub note: String,
}

/// The inter-scan residual of a job's scans before and after denoising.
#[derive(Debug, Clone, Serialize)]
pub struct InterScanChange {
    /// On the input world positions of every scan.
    pub before: InterScan,
    /// With each target scan's points replaced by its denoised positions (non-targets as
    /// read).
    pub after: InterScan,
    /// Pairs counted both before and after (a pair near the `min_covered` threshold can
    /// be counted in one and not the other).
    pub common_pairs: usize,
    /// Mean of the `before` medians over those pairs.
    pub common_before: Option<f64>,
    /// Mean of the `after` medians over those pairs: with `common_before` the
    /// like-for-like comparison.
    pub common_after: Option<f64>,
}

/// Measures [`InterScanChange`]: `positions[k]` are the outputs of target `targets[k]`;
/// `before`, when given, is the measurement of the input already made (the pipeline's
/// disagreement, `DenoiseReport::input_inter_scan`).
pub fn inter_scan_change(
    scans: &[LoadedScan],
    targets: &[usize],
    positions: &[Vec<[f64; 3]>],
    before: Option<InterScan>,
) -> InterScanChange {
    let before_points: Vec<&[[f64; 3]]> = scans.iter().map(|s| s.world.as_slice()).collect();
    let mut after = before_points.clone();
    for (k, &t) in targets.iter().enumerate() {
        after[t] = &positions[k];
    }
    let before = before.unwrap_or_else(|| inter_scan_residual(&before_points));
    let after = inter_scan_residual(&after);
    let common: Vec<(f64, f64)> = before
        .pairs
        .iter()
        .zip(&after.pairs)
        .filter_map(|(x, y)| Some((x.median?, y.median?)))
        .collect();
    let mean = |f: fn(&(f64, f64)) -> f64| {
        (!common.is_empty()).then(|| common.iter().map(f).sum::<f64>() / common.len() as f64)
    };
    InterScanChange {
        common_pairs: common.len(),
        common_before: mean(|c| c.0),
        common_after: mean(|c| c.1),
        before,
        after,
    }
}

/// Per-scan part of the report.
#[derive(Debug, Clone, Serialize)]
pub struct ScanReport {
    /// Scan name.
    pub name: String,
    /// Its file.
    pub path: PathBuf,
    /// Vertices in the file.
    pub vertices: usize,
    /// Points used (after dropping non-finite ones).
    pub points: usize,
    /// Non-finite points dropped.
    pub dropped_non_finite: usize,
    /// Row-major sensor-to-world pose.
    pub pose: [f64; 16],
    /// Channel weight `ω_c` used in `consensus` (given, or `(σ / σ_c)²`).
    pub weight: f64,
    /// Whether this scan's points moved along their line of sight (`flow.direction`).
    pub line_of_sight: bool,
    /// σ_c given for this scan in the config.
    pub sigma_given: Option<f64>,
    /// `k_c` (Eq. 9).
    pub k: usize,
    /// `r_kmin(c)`.
    pub r_kmin: f64,
    /// σ estimated for this scan (with `auto`).
    pub sigma_estimate: Option<f64>,
}

/// Reads and poses every scan of a job; applies the non-finite policy.
pub fn load_scans(spec: &JobSpec, notes: &mut Vec<String>) -> Result<Vec<LoadedScan>, JobError> {
    let opts = ReadOptions { want_faces: false };
    let mut out = Vec::with_capacity(spec.scans.len());
    // Each LAS/LAZ file is read once, whatever the number of its strips in the job.
    let mut las_files: Vec<std::sync::Arc<las::LasFile>> = Vec::new();
    for s in &spec.scans {
        let (cloud, data) = match s.source {
            ScanSource::Ply => (
                ply::read_ply(&s.path, &opts).map_err(|e| JobError::Read(Box::new(e)))?,
                ScanData::Ply,
            ),
            ScanSource::E57 { index } => {
                let (read, _) =
                    e57::read_scan(&s.path, index).map_err(|e| JobError::E57(Box::new(e)))?;
                notes.extend(read.notes);
                (read.cloud, ScanData::E57(Box::new(read.scan)))
            }
            ScanSource::Las { point_source_id } => {
                let file = match las_files.iter().find(|f| f.path == s.path) {
                    Some(f) => std::sync::Arc::clone(f),
                    None => {
                        let f = std::sync::Arc::new(
                            las::read_file(&s.path).map_err(|e| JobError::Las(Box::new(e)))?,
                        );
                        las_files.push(std::sync::Arc::clone(&f));
                        f
                    }
                };
                let (cloud, scan) = las::scan_cloud(&file, point_source_id)
                    .map_err(|e| JobError::Las(Box::new(e)))?;
                (cloud, ScanData::Las(Box::new(scan)))
            }
        };
        for note in &cloud.ignored {
            notes.push(format!("{}: {note}", s.path.display()));
        }
        let total = cloud.positions.len();
        if total == 0 {
            return Err(JobError::EmptyScan {
                scan: s.name.clone(),
                path: s.path.clone(),
            });
        }
        let bad: Vec<usize> = (0..total)
            .filter(|&i| cloud.positions[i].iter().any(|v| !v.is_finite()))
            .collect();
        let cloud = if bad.is_empty() {
            cloud
        } else {
            // E57 and LAS readers leave non-finite points out of the cloud themselves.
            debug_assert!(matches!(data, ScanData::Ply));
            match spec.params.non_finite {
                NonFinitePolicy::Fail => {
                    return Err(JobError::NonFinite {
                        path: s.path.clone(),
                        count: bad.len(),
                        total,
                        first: bad[0],
                    })
                }
                NonFinitePolicy::Drop => {
                    notes.push(format!(
                        "{}: dropped {} of {} points with NaN or infinite coordinates",
                        s.path.display(),
                        bad.len(),
                        total
                    ));
                    let keep: Vec<usize> = (0..total)
                        .filter(|i| bad.binary_search(i).is_err())
                        .collect();
                    select_rows(&cloud, &keep)
                }
            }
        };
        let k_min = spec.params.neighbors.k_min;
        if cloud.positions.len() < k_min {
            return Err(JobError::TooFewPoints {
                scan: s.name.clone(),
                path: s.path.clone(),
                points: cloud.positions.len(),
                k_min,
            });
        }
        let world: Vec<[f64; 3]> = cloud
            .positions
            .iter()
            .map(|p| {
                let w = s.pose.apply(&Vector3::from(*p));
                [w.x, w.y, w.z]
            })
            .collect();
        out.push(LoadedScan {
            name: s.name.clone(),
            path: s.path.clone(),
            pose: s.pose,
            weight: s.weight,
            sigma: s.noise_sigma,
            dropped_non_finite: bad.len(),
            vertices_in_file: total,
            cloud,
            world,
            data,
        });
    }
    Ok(out)
}

/// Checks that no output path of the job is one of its inputs (lexically
/// normalised, and through symlinks where the files exist).
pub fn check_outputs(spec: &JobSpec) -> Result<(), JobError> {
    let outputs = output_paths(spec);
    for out in &outputs {
        for s in &spec.scans {
            if same_file(out, &s.path) {
                return Err(JobError::OutputIsInput {
                    output: out.clone(),
                    input: s.path.clone(),
                });
            }
        }
    }
    Ok(())
}

/// Every file the job will write.
pub fn output_paths(spec: &JobSpec) -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(m) = &spec.output.merged {
        v.push(m.clone());
    }
    for &t in &spec.targets {
        if let Some(p) = spec.output.per_scan_path(&spec.scans[t].name) {
            v.push(p);
        }
    }
    if let Some(p) = &spec.output.poses {
        v.push(p.clone());
    }
    v.extend(spec.output.e57.iter().cloned());
    v.extend(spec.output.las.iter().cloned());
    v
}

/// `p` absolute (against the current folder) with `.` and `..` removed lexically.
pub(crate) fn normalise(p: &Path) -> PathBuf {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// Whether `a` and `b` name the same file: equal after making them absolute and
/// resolving `.` and `..` lexically, equal after resolving symbolic links (where they
/// exist), or, on Unix, the same inode (hard links).
pub fn same_file(a: &Path, b: &Path) -> bool {
    if normalise(a) == normalise(b) {
        return true;
    }
    if let (Ok(x), Ok(y)) = (a.canonicalize(), b.canonicalize()) {
        if x == y {
            return true;
        }
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
    }
    false
}

/// A fingerprint of everything that decides a job's outputs: the `beltrami` version,
/// the job's resolved spec (scans, poses, weights, targets, outputs, parameters), the
/// encoding, and each scan file's size and modification time. `--skip-existing` reruns
/// a job whose fingerprint changed.
pub fn fingerprint(spec: &JobSpec, ascii: bool) -> String {
    let mut h = Fnv1a::default();
    h.write(env!("CARGO_PKG_VERSION").as_bytes());
    h.write(format!("{spec:?}").as_bytes());
    h.write(&[u8::from(ascii || spec.output.ascii)]);
    for s in &spec.scans {
        match std::fs::metadata(&s.path) {
            Ok(m) => {
                h.write(&m.len().to_le_bytes());
                let mtime = m
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                h.write(&mtime.to_le_bytes());
            }
            Err(_) => h.write(b"missing"),
        }
    }
    format!("{:016x}", h.0)
}

/// 64-bit FNV-1a: stable across Rust versions and platforms (unlike `DefaultHasher`).
pub(crate) struct Fnv1a(pub(crate) u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    /// Hashes `bytes` as one field (followed by a separator).
    pub(crate) fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        // Separate fields, so ("ab", "c") and ("a", "bc") differ.
        self.0 ^= 0xff;
        self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
    }
}

/// How to run a job.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions<'a> {
    /// Write ASCII PLY whatever the config says.
    pub ascii: bool,
    /// Memory budget in bytes (`--max-memory`). `None`: the memory available now
    /// ([`resources::available_memory`]), where it can be read; no check elsewhere.
    pub max_memory: Option<u64>,
    /// Set (by a signal handler) to stop: checked before reading, before denoising and
    /// throughout the computation (per work unit of each iteration); the job then fails
    /// with [`JobError::Interrupted`] and writes nothing. Once the computation has
    /// finished the job writes its outputs regardless.
    pub cancel: Option<&'a AtomicBool>,
    /// Keep the target scans' points in [`JobReport::points`] (`--html`).
    pub keep_points: bool,
    /// Write each output to its part file ([`crate::shard::part_path`]) instead of its
    /// final path (`run --shard`); the contents are those of the final file (a poses
    /// config's relative paths are still relative to the final file's folder).
    pub parts: bool,
}

/// The memory check made before the computation.
#[derive(Debug, Clone, Serialize)]
pub struct MemoryCheck {
    /// The estimate (bounds; see [`resources`]).
    pub estimate: MemoryEstimate,
    /// What it was compared with; `None` when no budget was given and the available
    /// memory cannot be read (then nothing is checked).
    pub budget: Option<Budget>,
    /// Bytes compared with the budget: with `--max-memory` the upper bound of the
    /// estimate; against the available memory its floor less the scans already
    /// read (which the available memory no longer counts).
    pub needed: u64,
}

fn memory_message(e: &MemoryEstimate, needed: u64, targets: usize, budget: &Budget) -> String {
    if budget.source == BudgetSource::MaxMemory {
        format!(
            "needs up to {} of memory ({targets} target points, up to {} neighbour-list entries each: k_max per scan), more than {} of {}; lower neighbors.k_max, split the job, or raise --max-memory",
            resources::human(needed),
            e.max_entries_per_point,
            budget.source,
            resources::human(budget.bytes)
        )
    } else {
        format!(
            "needs about {} of memory even at the least ({targets} target points, about {} neighbour-list entries each), more than {} of {}; split the job or free memory (--max-memory sets the budget explicitly)",
            resources::human(needed),
            e.min_entries_per_point,
            budget.source,
            resources::human(budget.bytes)
        )
    }
}

/// A coordinate written as f32 may be rounded by at most this fraction of σ; beyond it
/// the output is written with double coordinates.
pub const F32_MAX_ROUNDING_SIGMAS: f64 = 0.01;

/// Reads, denoises and writes one job, with default [`RunOptions`] (memory checked
/// against the available memory, no interruption).
pub fn run_job(
    spec: &JobSpec,
    ascii: bool,
    observer: &dyn Observer,
) -> Result<JobReport, JobError> {
    run_job_with(
        spec,
        &RunOptions {
            ascii,
            ..RunOptions::default()
        },
        observer,
    )
}

/// The per-job origin subtracted before the computation: the centre of the bounding box
/// of all posed points, rounded to whole world units (so it is exact and the same for
/// a set and its translation by whole units).
pub fn local_origin(scans: &[LoadedScan]) -> [f64; 3] {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in scans.iter().flat_map(|s| s.world.iter()) {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let mut o = [0.0; 3];
    for k in 0..3 {
        if lo[k].is_finite() && hi[k].is_finite() {
            o[k] = (lo[k] + (hi[k] - lo[k]) / 2.0).round();
        }
    }
    o
}

/// Estimates the job's memory and compares it with the budget.
pub fn check_memory(
    spec: &JobSpec,
    scans: &[LoadedScan],
    max_memory: Option<u64>,
) -> Result<MemoryCheck, JobError> {
    let counts: Vec<ScanCounts> = scans
        .iter()
        .enumerate()
        .map(|(i, s)| ScanCounts {
            points: s.world.len(),
            property_bytes: s
                .cloud
                .columns
                .iter()
                .map(|c| c.data.scalar_type().size())
                .sum(),
            target: spec.targets.contains(&i),
        })
        .collect();
    let estimate = resources::estimate(&counts, &spec.params, spec.output.merged.is_some());
    let budget = match max_memory {
        Some(bytes) => Some(Budget {
            bytes,
            source: BudgetSource::MaxMemory,
        }),
        None => resources::available_memory(),
    };
    let needed = budget.map_or(estimate.total, |b| resources::needed(&estimate, &b));
    if let Some(b) = budget {
        if needed > b.bytes {
            return Err(JobError::Memory {
                estimate: Box::new(estimate),
                needed,
                target_points: spec.targets.iter().map(|&t| scans[t].world.len()).sum(),
                budget: b,
            });
        }
    }
    Ok(MemoryCheck {
        estimate,
        budget,
        needed,
    })
}

/// Refuses jobs whose point or scan counts exceed the pipeline's `u32` point and `u16`
/// scan indices.
pub fn check_size(scans: &[LoadedScan]) -> Result<(), JobError> {
    if scans.len() > usize::from(u16::MAX) + 1 {
        return Err(JobError::TooLarge {
            what: format!(
                "{} scans in one job; at most {} are supported",
                scans.len(),
                usize::from(u16::MAX) + 1
            ),
        });
    }
    let total: u64 = scans.iter().map(|s| s.world.len() as u64).sum();
    if total > u64::from(u32::MAX) {
        return Err(JobError::TooLarge {
            what: format!(
                "{total} points in one job; at most {} are supported",
                u32::MAX
            ),
        });
    }
    Ok(())
}

/// The largest absolute coordinate.
fn max_abs(points: &[[f64; 3]]) -> f64 {
    points
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0, |m: f64, v| m.max(v.abs()))
}

/// How far f32 may round a coordinate of magnitude up to `m`: half its spacing there.
pub fn f32_rounding(m: f64) -> f64 {
    let f = m as f32;
    if !f.is_finite() {
        return f64::INFINITY;
    }
    (f.next_up() as f64 - f as f64) / 2.0
}

/// The coordinate type of an output: double when any of its inputs is double, or when
/// f32 would round its coordinates by more than [`F32_MAX_ROUNDING_SIGMAS`] · σ (then
/// with a note).
fn output_type(
    input: ScalarType,
    positions: &[[f64; 3]],
    sigma: f64,
    what: &str,
    notes: &mut Vec<String>,
) -> ScalarType {
    if input == ScalarType::F64 {
        return ScalarType::F64;
    }
    let m = max_abs(positions);
    let r = f32_rounding(m);
    // σ = 0: a noiseless input passed through; there is no noise level to keep below.
    if sigma > 0.0 && r > F32_MAX_ROUNDING_SIGMAS * sigma {
        notes.push(format!(
            "{what}: written with double coordinates although the input has float ones: float would round coordinates up to {m:.6e} by up to {r:.3e}, more than σ/100 ({:.3e})",
            sigma * F32_MAX_ROUNDING_SIGMAS
        ));
        ScalarType::F64
    } else {
        ScalarType::F32
    }
}

/// Forwards to the caller's observer and answers [`Observer::cancelled`] from the
/// job's cancel flag, so an interruption also stops a computation under way.
struct Cancellable<'a> {
    inner: &'a dyn Observer,
    cancel: Option<&'a AtomicBool>,
}

impl Observer for Cancellable<'_> {
    fn phase(&self, name: &str) {
        self.inner.phase(name);
    }
    fn progress(&self, done: u64, total: u64) {
        self.inner.progress(done, total);
    }
    fn iteration(&self, stats: &IterationStats) {
        self.inner.iteration(stats);
    }
    fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::SeqCst)) || self.inner.cancelled()
    }
}

/// A job read and posed in its local frame, ready to denoise ([`prepare`]).
pub struct Prepared {
    scans: Vec<LoadedScan>,
    /// Per scan, its sensor position in the local frame.
    sensors: Vec<Vector3<f64>>,
    origin: [f64; 3],
    memory: MemoryCheck,
    notes: Vec<String>,
    load_s: f64,
}

impl Prepared {
    /// The scans as the pipeline takes them.
    pub fn inputs(&self) -> Vec<ScanInput<'_>> {
        self.scans
            .iter()
            .zip(&self.sensors)
            .map(|(s, t)| ScanInput {
                name: &s.name,
                points: &s.world,
                sensor: [t.x, t.y, t.z],
                rotation: [0, 1, 2].map(|i| {
                    let r = &s.pose.rotation;
                    [r[(i, 0)], r[(i, 1)], r[(i, 2)]]
                }),
                weight: s.weight,
                sigma: s.sigma,
            })
            .collect()
    }
}

/// Moves the scans' points into the job's local frame (world − [`local_origin`]); returns
/// the origin and each scan's sensor position in that frame.
fn to_local_frame(scans: &mut [LoadedScan]) -> ([f64; 3], Vec<Vector3<f64>>) {
    // Survey coordinates (1e5 to 1e7) with mm detail: compute relative to one
    // job-wide origin, so the algorithm sees small numbers. The local position is
    // R·p + (t − origin): the large world coordinate is never formed, so the points
    // keep the precision they have in their own sensor frame.
    let origin = local_origin(scans);
    let o = Vector3::from(origin);
    let sensors: Vec<Vector3<f64>> = scans.iter().map(|s| s.pose.translation - o).collect();
    for (s, t) in scans.iter_mut().zip(&sensors) {
        let r = s.pose.rotation;
        for (w, p) in s.world.iter_mut().zip(&s.cloud.positions) {
            let q = r * Vector3::from(*p) + t;
            *w = [q.x, q.y, q.z];
        }
    }
    (origin, sensors)
}

/// The job's target points (in `targets` order, each scan's points in order) as given,
/// in its local frame: what a tiled job's tiles are cut on. Reads the scans, nothing else.
pub fn target_positions(spec: &JobSpec) -> Result<Vec<[f64; 3]>, JobError> {
    let mut notes = Vec::new();
    let mut scans = load_scans(spec, &mut notes)?;
    check_size(&scans)?;
    to_local_frame(&mut scans);
    Ok(spec
        .targets
        .iter()
        .flat_map(|&t| scans[t].world.iter().copied())
        .collect())
}

/// The first steps of a job: check the outputs against the inputs; read and pose the
/// scans; check the memory estimate; subtract the job's [`local_origin`] from every
/// point and sensor. Writes nothing.
pub fn prepare(
    spec: &JobSpec,
    options: &RunOptions<'_>,
    observer: &dyn Observer,
) -> Result<Prepared, JobError> {
    let cancelled = || options.cancel.is_some_and(|c| c.load(Ordering::SeqCst));
    check_outputs(spec)?;
    if cancelled() {
        return Err(JobError::Interrupted);
    }
    let mut notes = spec.notes.clone();
    observer.phase("reading scans");
    let clock = Instant::now();
    let mut scans = load_scans(spec, &mut notes)?;
    let load_s = clock.elapsed().as_secs_f64();
    check_size(&scans)?;
    let memory = check_memory(spec, &scans, options.max_memory)?;
    if let Some(b) = memory
        .budget
        .filter(|b| b.source != BudgetSource::MaxMemory)
    {
        let upper = memory.estimate.total.saturating_sub(memory.estimate.inputs);
        if upper > b.bytes {
            notes.push(format!(
                "memory: this job may need up to {} (if every scan gave k_max neighbours to every point), more than {} of {}",
                resources::human(upper),
                b.source,
                resources::human(b.bytes)
            ));
        }
    }
    if cancelled() {
        return Err(JobError::Interrupted);
    }

    let (origin, sensors) = to_local_frame(&mut scans);
    Ok(Prepared {
        scans,
        sensors,
        origin,
        memory,
        notes,
        load_s,
    })
}

/// Reads, denoises and writes one job.
///
/// Steps: [`prepare`]; denoise (a tiled job tile by tile, [`TiledJob`]); write every
/// output to a temporary file first and rename them into place only when all are
/// complete. Nothing is written when any step before the renames fails.
pub fn run_job_with(
    spec: &JobSpec,
    options: &RunOptions<'_>,
    observer: &dyn Observer,
) -> Result<JobReport, JobError> {
    let prepared = prepare(spec, options, observer)?;
    let watch = Cancellable {
        inner: observer,
        cancel: options.cancel,
    };
    let (mut report, staged) = match spec.tiles {
        None => {
            let denoised =
                pipeline::denoise(&prepared.inputs(), &spec.targets, &spec.params, &watch);
            let outcome = match denoised {
                Err(pipeline::PipelineError::Cancelled) => return Err(JobError::Interrupted),
                other => other?,
            };
            write_outcome(spec, options, prepared, outcome, None, observer)?
        }
        Some(t) => {
            let mut tiled = TiledJob::plan(prepared, spec, t.size, options, observer)?;
            let mut results = Vec::with_capacity(tiled.layout().len());
            let mut reports = Vec::with_capacity(tiled.layout().len());
            for index in 0..tiled.layout().len() {
                let (r, result) = tiled.run_tile(index, options, observer)?;
                reports.push(r);
                results.push(result);
            }
            tiled.write(spec, options, &results, reports, observer)?
        }
    };
    let clock = Instant::now();
    let mut outputs: Vec<PathBuf> = Vec::new();
    for file in staged {
        let path = file.destination().to_path_buf();
        // The remaining staged files are dropped (and removed) on an error.
        file.commit().map_err(|source| JobError::Output {
            path: path.clone(),
            source,
            replaced: outputs.clone(),
        })?;
        outputs.push(path);
    }
    report.write_s += clock.elapsed().as_secs_f64();
    report.outputs = outputs;
    Ok(report)
}

/// The last step of a job: checks its outcome, measures the inter-scan agreement and
/// stages every output (final paths, or part files with [`RunOptions::parts`]); the
/// caller renames them into place. The report's `outputs` name the staged files'
/// destinations.
fn write_outcome(
    spec: &JobSpec,
    options: &RunOptions<'_>,
    prepared: Prepared,
    mut outcome: pipeline::Outcome,
    tiles: Option<TilesReport>,
    observer: &dyn Observer,
) -> Result<(JobReport, Vec<Staged>), JobError> {
    let Prepared {
        scans,
        origin,
        memory,
        mut notes,
        load_s,
        ..
    } = prepared;
    // A noiseless input passed through: no noise level for the output's precision to keep.
    let sigma = if outcome.report.noiseless {
        0.0
    } else {
        outcome.report.sigma
    };
    for (k, &t) in spec.targets.iter().enumerate() {
        let count = outcome.positions[k]
            .iter()
            .chain(&outcome.normals[k])
            .flatten()
            .filter(|v| !v.is_finite())
            .count();
        if count > 0 {
            return Err(JobError::NonFiniteResult {
                scan: scans[t].name.clone(),
                count,
            });
        }
    }

    observer.phase("measuring inter-scan agreement");
    let clock = Instant::now();
    let inter_scan = inter_scan_change(
        &scans,
        &spec.targets,
        &outcome.positions,
        outcome.report.input_inter_scan.take(),
    );
    let inter_scan_s = clock.elapsed().as_secs_f64();

    observer.phase("writing outputs");
    let clock = Instant::now();
    let encoding = if options.ascii || spec.output.ascii {
        Encoding::Ascii
    } else {
        Encoding::BinaryLittleEndian
    };
    // Where each output is written: its final path, or its part file in a sharded run.
    let dest = |path: &Path| {
        if options.parts {
            crate::shard::part_path(path)
        } else {
            path.to_path_buf()
        }
    };
    let mut staged: Vec<Staged> = Vec::new();
    for (k, &t) in spec.targets.iter().enumerate() {
        let Some(path) = spec.output.per_scan_path(&scans[t].name) else {
            continue;
        };
        let s = &scans[t];
        let rt = s.pose.rotation.transpose();
        // Sensor frame: the input position plus the displacement turned back,
        // p + Rᵀ (q − p_world), so the input's own precision is kept (an unmoved
        // point comes back bit for bit, even at survey coordinates).
        let positions: Vec<[f64; 3]> = outcome.positions[k]
            .iter()
            .zip(&s.world)
            .zip(&s.cloud.positions)
            .map(|((q, w), p)| {
                let d = rt * (Vector3::from(*q) - Vector3::from(*w));
                [p[0] + d.x, p[1] + d.y, p[2] + d.z]
            })
            .collect();
        let normals: Vec<[f64; 3]> = outcome.normals[k]
            .iter()
            .map(|n| {
                let q = rt * Vector3::from(*n);
                [q.x, q.y, q.z]
            })
            .collect();
        let position_type = output_type(
            s.cloud.position_type,
            &positions,
            sigma,
            &path.display().to_string(),
            &mut notes,
        );
        let cloud = with_results(
            &s.cloud,
            position_type,
            positions,
            &normals,
            &outcome.unstable[k],
            None,
        );
        staged.push(stage_output(&dest(&path), &cloud, encoding)?);
    }
    if let Some(path) = &spec.output.merged {
        let cloud = merged_cloud(&scans, &spec.targets, &outcome, &mut notes);
        staged.push(stage_output(&dest(path), &cloud, encoding)?);
    }
    if spec.output.e57.is_some() || spec.output.las.is_some() {
        staged.extend(stage_formats(spec, &scans, &outcome, &mut notes, &dest)?);
    }
    let mut poses_output = None;
    if let Some(path) = &spec.output.poses {
        let (config, written) = poses_config(spec, &scans, &outcome.report, origin, path);
        staged.push(poses::stage_poses_at(path, &dest(path), &config)?);
        notes.push(format!("{}: {}", path.display(), written.note));
        poses_output = Some(written);
    }
    let outputs: Vec<PathBuf> = staged
        .iter()
        .map(|f| f.destination().to_path_buf())
        .collect();
    let write_s = clock.elapsed().as_secs_f64();

    for (i, s) in scans.iter().enumerate() {
        if s.cloud.position_type == ScalarType::F32 {
            let r = f32_rounding(max_abs(&s.cloud.positions));
            if sigma > 0.0 && r > F32_MAX_ROUNDING_SIGMAS * sigma {
                notes.push(format!(
                    "{}: scan {i} has float coordinates up to {:.6e}, stored to within {r:.3e}, coarser than σ/100 ({:.3e}); its input detail is limited by that",
                    s.path.display(),
                    max_abs(&s.cloud.positions),
                    sigma * F32_MAX_ROUNDING_SIGMAS
                ));
            }
        }
    }

    let points = options.keep_points.then(|| {
        Box::new(JobPoints {
            before: spec
                .targets
                .iter()
                .map(|&t| scans[t].world.clone())
                .collect(),
            after: std::mem::take(&mut outcome.positions),
            last: std::mem::take(&mut outcome.last),
        })
    });
    let report = &outcome.report;
    let scan_reports = scans
        .iter()
        .enumerate()
        .map(|(c, s)| ScanReport {
            name: s.name.clone(),
            path: s.path.clone(),
            vertices: s.vertices_in_file,
            points: s.world.len(),
            dropped_non_finite: s.dropped_non_finite,
            pose: s.pose.to_row_major(),
            weight: report.weights[c],
            line_of_sight: report.line_of_sight[c],
            sigma_given: s.sigma,
            k: report.scales.k_per_scan[c],
            r_kmin: report.scales.r_kmin_per_scan[c],
            sigma_estimate: report.sigma_per_scan[c],
        })
        .collect();
    Ok((
        JobReport {
            name: spec.name.clone(),
            scans: scan_reports,
            targets: spec.targets.clone(),
            target_points: spec.targets.iter().map(|&t| scans[t].world.len()).sum(),
            params: spec.params,
            origin,
            memory,
            denoise: outcome.report,
            load_s,
            write_s,
            inter_scan,
            inter_scan_s,
            outputs,
            poses: poses_output,
            notes,
            points,
            tiles,
        },
        staged,
    ))
}

/// A tiled job ([`crate::tiles`]) after its planning pass: its tiles can be run one by
/// one ([`TiledJob::run_tile`], also a few in one process of a sharded run) and their
/// results written as the job's outputs ([`TiledJob::write`]).
pub struct TiledJob {
    prepared: Prepared,
    plan: pipeline::Plan,
    layout: tiles::Layout,
    buckets: tiles::StartBuckets,
    size: f64,
    plan_s: f64,
}

impl TiledJob {
    /// The planning pass over `prepared` (the job `spec`), and the tile layout for cubes
    /// of edge `size`.
    pub fn plan(
        prepared: Prepared,
        spec: &JobSpec,
        size: f64,
        options: &RunOptions<'_>,
        observer: &dyn Observer,
    ) -> Result<TiledJob, JobError> {
        let watch = Cancellable {
            inner: observer,
            cancel: options.cancel,
        };
        observer.phase("planning the tiles");
        let clock = Instant::now();
        let plan = match pipeline::plan(&prepared.inputs(), &spec.targets, &spec.params, &watch) {
            Err(pipeline::PipelineError::Cancelled) => return Err(JobError::Interrupted),
            other => other?,
        };
        let layout = tiles::layout(plan.input_positions(), size);
        let buckets = tiles::StartBuckets::new(plan.rows(), size, |t| plan.start_position(t));
        Ok(TiledJob {
            prepared,
            plan,
            layout,
            buckets,
            size,
            plan_s: clock.elapsed().as_secs_f64(),
        })
    }

    /// The job's tiles.
    pub fn layout(&self) -> &tiles::Layout {
        &self.layout
    }

    /// The halo every tile takes.
    pub fn halo(&self) -> pipeline::Halo {
        self.plan.halo()
    }

    /// Runs the tile `index` (of [`TiledJob::layout`]), its memory estimated first.
    pub fn run_tile(
        &mut self,
        index: usize,
        options: &RunOptions<'_>,
        observer: &dyn Observer,
    ) -> Result<(TileReport, pipeline::TileResult), JobError> {
        let watch = Cancellable {
            inner: observer,
            cancel: options.cancel,
        };
        let cell = self.layout.cells[index];
        let interior = &self.layout.interior[index];
        let plan = &self.plan;
        let (rows, mask) = self
            .buckets
            .tile_rows(cell, interior, plan.halo().width, |t| {
                plan.start_position(t)
            });
        let all_points: u64 = self
            .prepared
            .scans
            .iter()
            .map(|s| s.world.len() as u64)
            .sum();
        let estimated_bytes = resources::tile_bytes(
            rows.len() as u64,
            self.prepared.memory.estimate.max_entries_per_point,
            self.prepared.scans.len() as u64,
            all_points,
        );
        observer.phase(&format!(
            "tile {}/{}: {} + {} halo points",
            index + 1,
            self.layout.len(),
            interior.len(),
            rows.len() - interior.len()
        ));
        let result = match self.plan.run_tile(&rows, &mask, &watch) {
            Err(pipeline::PipelineError::Cancelled) => return Err(JobError::Interrupted),
            other => other?,
        };
        let report = TileReport {
            index,
            cell,
            interior: interior.len(),
            halo: rows.len() - interior.len(),
            seconds: result.lists_s + result.flow_s,
            estimated_bytes,
            peak_rss_bytes: resources::peak_rss_bytes(),
            point_updates: result.updates.points,
            point_updates_full: result.updates.points_full,
            filter_updates: result.updates.filter,
            filter_updates_full: result.updates.filter_full,
        };
        Ok((report, result))
    }

    /// The job's outcome from every tile's `results` (in any order), written as
    /// [`write_outcome`] writes an untiled job's: staged, for the caller to rename into
    /// place. `reports` are the tiles' report lines (in tile order).
    pub fn write(
        self,
        spec: &JobSpec,
        options: &RunOptions<'_>,
        results: &[pipeline::TileResult],
        reports: Vec<TileReport>,
        observer: &dyn Observer,
    ) -> Result<(JobReport, Vec<Staged>), JobError> {
        let halo = self.plan.halo();
        let outcome = self
            .plan
            .outcome(&self.prepared.inputs(), &spec.targets, results)
            .map_err(|e| pipeline::PipelineError::Tiles(e.to_string()))?;
        let tiles = TilesReport {
            size: self.size,
            halo,
            plan_s: self.plan_s,
            tiles: reports,
        };
        write_outcome(spec, options, self.prepared, outcome, Some(tiles), observer)
    }
}

/// The pose after the rigid correction `m` of the registration, which moved the scan's
/// points in the job's local frame (world − `origin`): `q = A (p_world − o) + b + o`, so
/// the new pose is `(A R, t + (A − I)(t − o) + b)`, the correction composed with the
/// pose (formed so that survey coordinates keep their precision).
pub fn corrected_pose(pose: &Pose, m: &RigidMotion, origin: [f64; 3]) -> Pose {
    let a = m.matrix();
    let local = pose.translation - Vector3::from(origin);
    Pose {
        rotation: a * pose.rotation,
        translation: pose.translation + (a * local - local + Vector3::from(m.translation)),
    }
}

fn mode_name(m: RegistrationMode) -> &'static str {
    match m {
        RegistrationMode::Off => "off",
        RegistrationMode::Rigid => "rigid",
        RegistrationMode::Warp => "warp",
        RegistrationMode::RigidWarp => "rigid_warp",
        RegistrationMode::Auto => "auto",
    }
}

/// What the poses config of `output.poses` holds: the scans with their poses (corrected by
/// the registration's rigid part where one was applied), the comments that say which, and
/// the report's entry.
fn poses_config<'a>(
    spec: &'a JobSpec,
    scans: &'a [LoadedScan],
    report: &DenoiseReport,
    origin: [f64; 3],
    path: &Path,
) -> (PosesConfig<'a>, PosesOutput) {
    let reg = report.registration.as_ref();
    let params = &spec.params;
    let asked = mode_name(params.registration);
    // `registration: auto` names the model it chose.
    let model = |r: &RegistrationReport| {
        if params.registration == RegistrationMode::Auto {
            format!("auto → {}", mode_name(r.mode))
        } else {
            asked.to_string()
        }
    };
    let rigid_part = |r: &RegistrationReport| {
        matches!(
            r.mode,
            RegistrationMode::Rigid | RegistrationMode::RigidWarp
        )
    };
    let warp_part = |r: &RegistrationReport| {
        matches!(r.mode, RegistrationMode::Warp | RegistrationMode::RigidWarp)
    };
    let refined = reg.is_some_and(|r| r.applied && rigid_part(r));
    // (status, the header's sentence, the report's summary)
    let input = "input poses, unchanged";
    let (status, what, short) = match reg {
        None => (
            format!("registration: {}", not_run(params, scans.len(), report.noiseless)),
            "No registration ran: the poses below are the input poses, unchanged".to_string(),
            format!("{input} (no registration ran)"),
        ),
        Some(r) if !r.applied => (
            format!(
                "registration: {}, refused ({})",
                if r.tried.is_empty() {
                    model(r)
                } else {
                    asked.to_string()
                },
                refusal(r)
            ),
            "The registration was refused: the poses below are the input poses, unchanged"
                .to_string(),
            format!("{input} (the registration was refused)"),
        ),
        Some(r) if !rigid_part(r) => (
            format!("registration: {}, applied", model(r)),
            "A warp is no rigid motion and cannot be a pose: the poses below are the input poses, unchanged (each scan's warp RMS in a comment)".to_string(),
            format!("{input} (a warp cannot be a pose)"),
        ),
        Some(r) if warp_part(r) => (
            format!("registration: {}, applied", model(r)),
            "The poses below hold only the rigid part of the correction (new pose = rigid correction ∘ input pose); the warp (each scan's RMS in a comment) cannot be a pose".to_string(),
            "refined poses, the rigid part only (new pose = rigid correction ∘ input pose; the warp cannot be a pose)".to_string(),
        ),
        Some(r) => (
            format!("registration: {}, applied", model(r)),
            "The poses below are the refined poses: the registration's rigid correction composed with each input pose (new pose = correction ∘ input pose)".to_string(),
            "refined poses (new pose = rigid correction ∘ input pose)".to_string(),
        ),
    };
    let out_dir = poses::output_folder(path);
    let header = vec![
        format!(
            "Scans and poses of job `{}`, written by beltrami {} (output.poses); {status}.",
            spec.name,
            env!("CARGO_PKG_VERSION")
        ),
        format!("{what}."),
        "Poses are row-major 4x4 matrices, p_world = R · p + t (docs/config.md, \"Poses\"); paths are relative to this file.".to_string(),
        "The job's parameters are not copied (the built-in defaults apply): the default `registration: auto`".to_string(),
        "refines the poses again; add `params: { registration: off }` to take them as they are.".to_string(),
        format!(
            "Outputs go to {out_dir}/ beside this file, so running it does not replace those of the job that wrote it."
        ),
    ];
    let entries = scans
        .iter()
        .enumerate()
        .map(|(c, s)| {
            let corr = reg.and_then(|r| r.scans.get(c).map(|sc| (r, sc)));
            let mut comments = Vec::new();
            let mut pose = s.pose;
            if let Some((r, sc)) = corr.filter(|(r, _)| r.applied) {
                if rigid_part(r) {
                    pose = corrected_pose(&s.pose, &sc.rigid, origin);
                    let moved = (pose.translation - s.pose.translation).norm();
                    comments.push(format!(
                        "{}: rigid correction {:.6}°, pose translation moved by {moved:.6e}, RMS move of its points {:.6e} (world units)",
                        s.name, sc.rotation_deg, sc.rms_move
                    ));
                }
                if warp_part(r) {
                    comments.push(format!(
                        "{}: warp RMS {:.6e} world units, not a pose: {}",
                        s.name,
                        sc.warp_rms,
                        if rigid_part(r) {
                            "this pose holds only the rigid part"
                        } else {
                            "this is the input pose"
                        }
                    ));
                }
            }
            PosesScan {
                name: &s.name,
                path: &s.path,
                pose,
                weight: s.weight,
                noise_sigma: s.sigma,
                comments,
            }
        })
        .collect();
    let denoise = (spec.targets.len() != scans.len()).then(|| {
        spec.targets
            .iter()
            .map(|&t| scans[t].name.as_str())
            .collect()
    });
    let config = PosesConfig {
        job: &spec.name,
        header,
        scans: entries,
        denoise,
        merged: spec.output.merged.is_some(),
        per_scan: spec.output.per_scan_dir.is_some(),
        ascii: spec.output.ascii,
    };
    let note = format!("poses config ({status}): {short}");
    (
        config,
        PosesOutput {
            path: path.to_path_buf(),
            refined,
            note,
        },
    )
}

/// Why no registration report exists.
fn not_run(params: &Params, scans: usize, noiseless: bool) -> String {
    let asked = mode_name(params.registration);
    if params.registration == RegistrationMode::Off {
        "off".to_string()
    } else if scans < 2 {
        format!("{asked}, not run (one scan)")
    } else if noiseless {
        format!("{asked}, not run (noiseless input)")
    } else if params.registration == RegistrationMode::Auto {
        "auto, skipped with flow.iterations: 0".to_string()
    } else {
        format!("{asked}, not run")
    }
}

/// Why a registration was not applied, in a few words.
fn refusal(r: &RegistrationReport) -> String {
    let Some(before) = r.residual_before else {
        return "no scan pair overlaps".to_string();
    };
    let after = |c: Option<f64>| c.map_or("—".to_string(), |a| format!("{a:.4e}"));
    if r.tried.is_empty() {
        format!(
            "overlap distance {before:.4e} → {}, more than {} of before",
            after(r.residual_after),
            r.options.accept_ratio
        )
    } else {
        let tried: Vec<String> = r
            .tried
            .iter()
            .map(|c| format!("{} {}", mode_name(c.mode), after(c.residual_after)))
            .collect();
        format!(
            "overlap distance {before:.4e} → {}, each more than {} of before",
            tried.join(", "),
            r.options.accept_ratio
        )
    }
}

/// The output positions of every scan of the job in its own (sensor) frame: a target's
/// denoised positions (the input position plus the displacement turned back, so an unmoved
/// point comes back bit for bit), a non-target's as read.
fn sensor_frame_positions(
    scans: &[LoadedScan],
    targets: &[usize],
    outcome: &pipeline::Outcome,
) -> Vec<Vec<[f64; 3]>> {
    scans
        .iter()
        .enumerate()
        .map(|(i, s)| match targets.iter().position(|&t| t == i) {
            Some(k) => {
                let rt = s.pose.rotation.transpose();
                outcome.positions[k]
                    .iter()
                    .zip(&s.world)
                    .zip(&s.cloud.positions)
                    .map(|((q, w), p)| {
                        let d = rt * (Vector3::from(*q) - Vector3::from(*w));
                        [p[0] + d.x, p[1] + d.y, p[2] + d.z]
                    })
                    .collect()
            }
            None => s.cloud.positions.clone(),
        })
        .collect()
}

/// Stages the E57 and LAS/LAZ outputs (`output.e57`, `output.las`): every scan of the job,
/// targets denoised, in the format's structure (see [`e57::stage_e57`], [`las::stage_las`]).
fn stage_formats(
    spec: &JobSpec,
    scans: &[LoadedScan],
    outcome: &pipeline::Outcome,
    notes: &mut Vec<String>,
    dest: &dyn Fn(&Path) -> PathBuf,
) -> Result<Vec<Staged>, JobError> {
    let positions = sensor_frame_positions(scans, &spec.targets, outcome);
    let mut staged = Vec::new();
    for path in spec.output.e57.iter().chain(&spec.output.las) {
        let path = &dest(path);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| JobError::OutputDir {
                path: dir.to_path_buf(),
                source,
            })?;
        }
    }
    if let Some(path) = &spec.output.e57 {
        // A PLY scan's E57 record set is its columns: give targets their normals.
        let with_normals: Vec<Option<PlyCloud>> = scans
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let k = spec.targets.iter().position(|&t| t == i)?;
                matches!(s.data, ScanData::Ply).then(|| {
                    let rt = s.pose.rotation.transpose();
                    let normals: Vec<[f64; 3]> = outcome.normals[k]
                        .iter()
                        .map(|n| {
                            let q = rt * Vector3::from(*n);
                            [q.x, q.y, q.z]
                        })
                        .collect();
                    with_results(
                        &s.cloud,
                        s.cloud.position_type,
                        positions[i].clone(),
                        &normals,
                        &outcome.unstable[k],
                        None,
                    )
                })
            })
            .collect();
        let out: Vec<e57::OutScan<'_>> = scans
            .iter()
            .enumerate()
            .map(|(i, s)| e57::OutScan {
                name: &s.name,
                pose: &s.pose,
                positions: &positions[i],
                cloud: with_normals[i].as_ref().unwrap_or(&s.cloud),
                source: match &s.data {
                    ScanData::E57(d) => Some(d),
                    _ => None,
                },
            })
            .collect();
        let (file, n) =
            e57::stage_e57(&dest(path), &out).map_err(|e| JobError::E57(Box::new(e)))?;
        notes.extend(n);
        staged.push(file);
    }
    if let Some(path) = &spec.output.las {
        let mut out = Vec::with_capacity(scans.len());
        for (i, s) in scans.iter().enumerate() {
            let ScanData::Las(source) = &s.data else {
                return Err(JobError::Las(Box::new(las::LasError::Write {
                    path: path.clone(),
                    message: format!(
                        "scan '{}' ({}) is not from a LAS/LAZ file; a LAS output holds LAS records only (write it with `merged` or `e57` instead)",
                        s.name,
                        s.path.display()
                    ),
                })));
            };
            out.push(las::LasOut {
                name: &s.name,
                positions: &positions[i],
                cloud: &s.cloud,
                source,
            });
        }
        staged.push(las::stage_las(&dest(path), &out).map_err(|e| JobError::Las(Box::new(e)))?);
    }
    Ok(staged)
}

/// Creates the output's folder and writes the cloud to a fsynced temporary beside it.
fn stage_output(path: &Path, cloud: &PlyCloud, encoding: Encoding) -> Result<Staged, JobError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| JobError::OutputDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    atomic::stage(path, |w| ply::write_ply_to(&mut *w, cloud, encoding)).map_err(|source| {
        JobError::Output {
            path: path.to_path_buf(),
            source,
            replaced: Vec::new(),
        }
    })
}

fn replaced_note(replaced: &[PathBuf]) -> String {
    if replaced.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = replaced.iter().map(|p| p.display().to_string()).collect();
        format!(
            " (outputs already replaced by this job: {})",
            list.join(", ")
        )
    }
}

/// Names the outputs define themselves; input columns of these names are replaced.
const RESULT_COLUMNS: [&str; 5] = ["nx", "ny", "nz", "normal_unstable", "scan_index"];

fn with_results(
    src: &PlyCloud,
    position_type: ScalarType,
    positions: Vec<[f64; 3]>,
    normals: &[[f64; 3]],
    unstable: &[bool],
    scan_index: Option<Vec<u16>>,
) -> PlyCloud {
    let mut columns: Vec<Column> = src
        .columns
        .iter()
        .filter(|c| !RESULT_COLUMNS.contains(&c.name.as_str()))
        .cloned()
        .collect();
    for (k, name) in ["nx", "ny", "nz"].iter().enumerate() {
        columns.push(Column {
            name: name.to_string(),
            data: ColumnData::F32(normals.iter().map(|n| n[k] as f32).collect()),
        });
    }
    columns.push(Column {
        name: "normal_unstable".into(),
        data: ColumnData::U8(unstable.iter().map(|&u| u8::from(u)).collect()),
    });
    if let Some(idx) = scan_index {
        columns.push(Column {
            name: "scan_index".into(),
            data: ColumnData::U16(idx),
        });
    }
    PlyCloud {
        positions,
        position_type,
        columns,
        ignored: Vec::new(),
        encoding: src.encoding,
        faces: None,
    }
}

/// All target points in the world frame, with the vertex properties that
/// every target scan has (same name and type), and `scan_index`.
fn merged_cloud(
    scans: &[LoadedScan],
    targets: &[usize],
    outcome: &pipeline::Outcome,
    notes: &mut Vec<String>,
) -> PlyCloud {
    let first = &scans[targets[0]].cloud;
    // The input's world position plus the displacement, so that an unmoved point comes
    // back bit for bit (the local origin is not added back to a rounded difference).
    let positions: Vec<[f64; 3]> = targets
        .iter()
        .zip(&outcome.positions)
        .flat_map(|(&t, moved)| {
            let s = &scans[t];
            moved
                .iter()
                .zip(&s.world)
                .zip(&s.cloud.positions)
                .map(move |((q, w), p)| {
                    let base = s.pose.rotation * Vector3::from(*p) + s.pose.translation;
                    let d = Vector3::from(*q) - Vector3::from(*w);
                    [base.x + d.x, base.y + d.y, base.z + d.z]
                })
        })
        .collect();
    let input_type = if targets
        .iter()
        .any(|&t| scans[t].cloud.position_type == ScalarType::F64)
    {
        ScalarType::F64
    } else {
        ScalarType::F32
    };
    let position_type = output_type(
        input_type,
        &positions,
        if outcome.report.noiseless {
            0.0
        } else {
            outcome.report.sigma
        },
        "merged output",
        notes,
    );
    let mut columns = Vec::new();
    for col in first
        .columns
        .iter()
        .filter(|c| !RESULT_COLUMNS.contains(&c.name.as_str()))
    {
        let mut data = col.data.empty_like();
        let mut ok = true;
        for &t in targets {
            match scans[t].cloud.columns.iter().find(|c| c.name == col.name) {
                Some(c) if data.extend_from(&c.data) => {}
                _ => {
                    ok = false;
                    break;
                }
            }
        }
        if ok {
            columns.push(Column {
                name: col.name.clone(),
                data,
            });
        } else {
            notes.push(format!(
                "merged output: property '{}' left out (not in every target scan with the same type)",
                col.name
            ));
        }
    }
    let normals: Vec<[f64; 3]> = outcome.normals.iter().flatten().copied().collect();
    let scan_index: Vec<u16> = targets
        .iter()
        .flat_map(|&t| std::iter::repeat_n(t as u16, scans[t].world.len()))
        .collect();
    let base = PlyCloud {
        positions: Vec::new(),
        position_type,
        columns,
        ignored: Vec::new(),
        encoding: first.encoding,
        faces: None,
    };
    let unstable: Vec<bool> = outcome.unstable.iter().flatten().copied().collect();
    with_results(
        &base,
        position_type,
        positions,
        &normals,
        &unstable,
        Some(scan_index),
    )
}

/// Keeps the rows `keep` (sorted) of a cloud, all columns alike.
fn select_rows(cloud: &PlyCloud, keep: &[usize]) -> PlyCloud {
    PlyCloud {
        positions: keep.iter().map(|&i| cloud.positions[i]).collect(),
        position_type: cloud.position_type,
        columns: cloud
            .columns
            .iter()
            .map(|c| Column {
                name: c.name.clone(),
                data: c.data.select(keep),
            })
            .collect(),
        ignored: cloud.ignored.clone(),
        encoding: cloud.encoding,
        faces: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_errors_say_which_bound_and_budget() {
        let e = resources::estimate(
            &[ScanCounts {
                points: 1000,
                property_bytes: 0,
                target: true,
            }],
            &crate::params::Params::default(),
            true,
        );
        let err = |source| JobError::Memory {
            estimate: Box::new(e),
            needed: 5 << 20,
            target_points: 1000,
            budget: Budget {
                bytes: 1 << 20,
                source,
            },
        };
        let m = err(BudgetSource::MaxMemory).to_string();
        assert!(m.contains("needs up to 5.00 MiB"), "{m}");
        assert!(m.contains("the --max-memory budget of 1.00 MiB"), "{m}");
        // One cloud: 96 within R and 64 within 2R (`neighbors.thin_parts: auto`).
        assert!(m.contains("160 neighbour-list entries"), "{m}");
        let m = err(BudgetSource::MemAvailable).to_string();
        assert!(
            m.contains("needs about 5.00 MiB of memory even at the least"),
            "{m}"
        );
        assert!(
            m.contains("the available memory (MemAvailable) of 1.00 MiB"),
            "{m}"
        );
        assert!(m.contains("80 neighbour-list entries"), "{m}");
    }

    #[test]
    fn f32_rounding_is_half_the_float_spacing() {
        assert_eq!(f32_rounding(1.0), f32::EPSILON as f64 / 2.0);
        // At survey coordinates a float is 0.5 apart.
        assert_eq!(f32_rounding(5e6), 0.25);
        assert!(f32_rounding(1e39).is_infinite());
    }

    #[test]
    fn fingerprints_follow_the_spec_and_the_encoding() {
        let spec = JobSpec {
            name: "j".into(),
            scans: Vec::new(),
            targets: Vec::new(),
            output: crate::io::config::OutputSpec {
                merged: Some(PathBuf::from("/tmp/x.ply")),
                per_scan_dir: None,
                ascii: false,
                poses: None,
                e57: None,
                las: None,
            },
            params: crate::params::Params::default(),
            notes: Vec::new(),
            tiles: None,
        };
        let a = fingerprint(&spec, false);
        assert_eq!(a, fingerprint(&spec, false));
        assert_eq!(a.len(), 16);
        assert_ne!(a, fingerprint(&spec, true));
        let mut other = spec.clone();
        other.params.flow.iterations += 1;
        assert_ne!(a, fingerprint(&other, false));
    }
}
