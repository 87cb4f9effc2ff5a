//! Running one job of a config: read its scans, denoise, write its outputs.
//!
//! This is the seam between the file formats (`io`) and the algorithm
//! (`pipeline`): it resolves poses, applies the non-finite policy, carries
//! every input vertex property to the outputs, and writes each output through
//! a temporary file renamed into place. It never prints; the caller gets a
//! [`JobReport`].

use std::path::{Component, Path, PathBuf};
use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::io::config::JobSpec;
use crate::io::ply::{
    self, Column, ColumnData, Encoding, PlyCloud, PlyError, ReadOptions, ScalarType,
};
use crate::params::NonFinitePolicy;
use crate::pipeline::{self, DenoiseReport, Observer, ScanInput};
use crate::scanset::Pose;

/// Why a job failed.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// A scan file could not be read or parsed.
    #[error(transparent)]
    Read(Box<PlyError>),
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
        "{path}: scan '{scan}' has {points} usable points, fewer than neighbors.k_min = {k_min}"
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
    /// An output could not be written.
    #[error(transparent)]
    Write(Box<PlyError>),
    /// The algorithm refused the input.
    #[error(transparent)]
    Pipeline(#[from] pipeline::PipelineError),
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
    /// What the algorithm measured.
    pub denoise: DenoiseReport,
    /// Seconds spent reading inputs.
    pub load_s: f64,
    /// Seconds spent writing outputs.
    pub write_s: f64,
    /// Files written.
    pub outputs: Vec<PathBuf>,
    /// Warnings and notes (ignored PLY elements, dropped points).
    pub notes: Vec<String>,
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
    for s in &spec.scans {
        let cloud = ply::read_ply(&s.path, &opts).map_err(|e| JobError::Read(Box::new(e)))?;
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
    v
}

fn normalise(p: &Path) -> PathBuf {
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

fn same_file(a: &Path, b: &Path) -> bool {
    if normalise(a) == normalise(b) {
        return true;
    }
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// Reads, denoises and writes one job.
pub fn run_job(
    spec: &JobSpec,
    ascii: bool,
    observer: &dyn Observer,
) -> Result<JobReport, JobError> {
    check_outputs(spec)?;
    let mut notes = Vec::new();
    observer.phase("reading scans");
    let clock = Instant::now();
    let scans = load_scans(spec, &mut notes)?;
    let load_s = clock.elapsed().as_secs_f64();

    let inputs: Vec<ScanInput<'_>> = scans
        .iter()
        .map(|s| ScanInput {
            name: &s.name,
            points: &s.world,
            sensor: [
                s.pose.translation.x,
                s.pose.translation.y,
                s.pose.translation.z,
            ],
            weight: s.weight,
            sigma: s.sigma,
        })
        .collect();
    let outcome = pipeline::denoise(&inputs, &spec.targets, &spec.params, observer)?;

    observer.phase("writing outputs");
    let clock = Instant::now();
    let encoding = if ascii || spec.output.ascii {
        Encoding::Ascii
    } else {
        Encoding::BinaryLittleEndian
    };
    let mut outputs = Vec::new();
    for (k, &t) in spec.targets.iter().enumerate() {
        let Some(path) = spec.output.per_scan_path(&scans[t].name) else {
            continue;
        };
        let s = &scans[t];
        let rt = s.pose.rotation.transpose();
        let positions: Vec<[f64; 3]> = outcome.positions[k]
            .iter()
            .map(|p| {
                let q = s.pose.apply_inverse(&Vector3::from(*p));
                [q.x, q.y, q.z]
            })
            .collect();
        let normals: Vec<[f64; 3]> = outcome.normals[k]
            .iter()
            .map(|n| {
                let q = rt * Vector3::from(*n);
                [q.x, q.y, q.z]
            })
            .collect();
        let cloud = with_results(
            &s.cloud,
            s.cloud.position_type,
            positions,
            &normals,
            &outcome.unstable[k],
            None,
        );
        write(&path, &cloud, encoding)?;
        outputs.push(path);
    }
    if let Some(path) = &spec.output.merged {
        let cloud = merged_cloud(&scans, &spec.targets, &outcome, &mut notes);
        write(path, &cloud, encoding)?;
        outputs.push(path.clone());
    }
    let write_s = clock.elapsed().as_secs_f64();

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
            sigma_given: s.sigma,
            k: report.scales.k_per_scan[c],
            r_kmin: report.scales.r_kmin_per_scan[c],
            sigma_estimate: report.sigma_per_scan[c],
        })
        .collect();
    Ok(JobReport {
        name: spec.name.clone(),
        scans: scan_reports,
        targets: spec.targets.clone(),
        target_points: spec.targets.iter().map(|&t| scans[t].world.len()).sum(),
        params: spec.params,
        denoise: outcome.report,
        load_s,
        write_s,
        outputs,
        notes,
    })
}

fn write(path: &Path, cloud: &PlyCloud, encoding: Encoding) -> Result<(), JobError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| JobError::OutputDir {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    ply::write_ply(path, cloud, encoding).map_err(|e| JobError::Write(Box::new(e)))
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
    let position_type = if targets
        .iter()
        .any(|&t| scans[t].cloud.position_type == ScalarType::F64)
    {
        ScalarType::F64
    } else {
        ScalarType::F32
    };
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
    let positions: Vec<[f64; 3]> = outcome.positions.iter().flatten().copied().collect();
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
