//! Shared helpers: temp folders, running the built binary, synthetic scan sets on disk.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use beltrami::io::ply::{self, Column, ColumnData, Encoding, PlyCloud, ReadOptions, ScalarType};
use beltrami::synthetic::{ring_sensors, scan, Rng, Sensor, Shape};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Runs the `beltrami` binary with `args`.
pub fn beltrami(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_beltrami"))
        .args(args)
        .output()
        .expect("binary runs")
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn read(path: &Path) -> PlyCloud {
    ply::read_ply(path, &ReadOptions { want_faces: false }).expect("readable PLY")
}

/// A world-from-sensor rotation for a sensor at `position` looking at `target`.
pub fn look_at(sensor: &Sensor) -> Matrix3<f64> {
    let o = Vector3::from(sensor.position);
    let forward = (Vector3::from(sensor.target) - o).normalize();
    let right = forward.cross(&Vector3::y()).normalize();
    let up = right.cross(&forward);
    Matrix3::from_columns(&[right, up, -forward])
}

/// A synthetic scan set on disk: `views` noisy views of `shape` written in
/// their sensor frames, with poses in three forms (quaternion, matrix,
/// world-frame identity), and a config denoising all of them.
pub struct SynthSet {
    pub dir: tempfile::TempDir,
    pub config: PathBuf,
    pub scans: Vec<PathBuf>,
    pub noisy_world: Vec<Vec<[f64; 3]>>,
    pub shape: Shape,
}

pub fn synth_set(
    shape: Shape,
    sigma: f64,
    views: usize,
    rays: usize,
    seed: u64,
    extra_params: &str,
) -> SynthSet {
    let dir = tempfile::tempdir().unwrap();
    let size = shape.size();
    let sensors = ring_sensors(views, 4.0 * size, 0.35, rays, 0.55);
    let mut rng = Rng::new(seed);
    let mut scans = Vec::new();
    let mut noisy_world = Vec::new();
    let mut yaml_scans = String::new();
    for (i, s) in sensors.iter().enumerate() {
        let (noisy, _) = scan(&shape, s, sigma, &mut rng);
        let r = look_at(s);
        let t = Vector3::from(s.position);
        let local: Vec<[f64; 3]> = if i == 2 {
            noisy.clone()
        } else {
            noisy
                .iter()
                .map(|p| {
                    let q = r.transpose() * (Vector3::from(*p) - t);
                    [q.x, q.y, q.z]
                })
                .collect()
        };
        let n = local.len();
        let cloud = PlyCloud {
            positions: local,
            position_type: ScalarType::F64,
            columns: vec![
                Column {
                    name: "intensity".into(),
                    data: ColumnData::F32((0..n).map(|k| k as f32 * 0.5).collect()),
                },
                Column {
                    name: "red".into(),
                    data: ColumnData::U8((0..n).map(|k| (k % 251) as u8).collect()),
                },
            ],
            ignored: Vec::new(),
            encoding: Encoding::BinaryLittleEndian,
            faces: None,
        };
        let path = dir.path().join(format!("view{i}.ply"));
        ply::write_ply(
            &path,
            &cloud,
            if i == 1 {
                Encoding::Ascii
            } else {
                Encoding::BinaryLittleEndian
            },
        )
        .unwrap();
        let pose = match i {
            2 => String::new(),
            1 => {
                let m = r;
                format!(
                    ", matrix: [{}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, 0, 0, 0, 1]",
                    m[(0, 0)],
                    m[(0, 1)],
                    m[(0, 2)],
                    t.x,
                    m[(1, 0)],
                    m[(1, 1)],
                    m[(1, 2)],
                    t.y,
                    m[(2, 0)],
                    m[(2, 1)],
                    m[(2, 2)],
                    t.z
                )
            }
            _ => {
                let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
                format!(
                    ", translation: [{}, {}, {}], quaternion: [{}, {}, {}, {}]",
                    t.x, t.y, t.z, q.i, q.j, q.k, q.w
                )
            }
        };
        yaml_scans.push_str(&format!("      - {{ path: view{i}.ply{pose} }}\n"));
        scans.push(path);
        noisy_world.push(noisy);
    }
    let config = dir.path().join("set.yaml");
    let yaml = format!(
        "version: 1\nparams:\n  noise_sigma: {sigma}\n{extra_params}jobs:\n  - name: synth\n    scans:\n{yaml_scans}    output:\n      merged: out/denoised.ply\n      per_scan_dir: out/scans\n"
    );
    std::fs::write(&config, yaml).unwrap();
    SynthSet {
        dir,
        config,
        scans,
        noisy_world,
        shape,
    }
}

/// SHA-like fingerprint of a file's bytes (for "input unchanged" checks).
pub fn bytes(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

/// Every file under `dir`, recursively.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}
