//! `output.poses`: a job's scans written back as a config, each pose replaced by the
//! registration's rigid correction composed with it (issue 17, "Fusion of real scans").

use std::path::{Path, PathBuf};

use beltrami::io::config::{load_config, JobSpec};
use beltrami::mesh::Mesh;
use beltrami::scanset::Pose;
use beltrami::synth::{generate, Sigma, SynthSet, SynthSpec, Views};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::support::*;

/// A small synthetic set of the CAD part (six turntable views), written to `dir`.
fn synth(
    dir: &Path,
    misregistration: Option<(f64, f64)>,
    warp: Option<f64>,
    seed: u64,
) -> SynthSet {
    let spec = SynthSpec {
        views: Views::turntable(6),
        rays: (90, 90),
        sigma: Sigma::Relative(0.003),
        misregistration,
        warp: warp.map(Sigma::Relative),
        seed,
        mesh_name: "cad".into(),
        ..SynthSpec::default()
    };
    let set = generate(Mesh::builtin("cad").unwrap(), &spec).unwrap();
    set.write(dir).unwrap();
    set
}

fn matrix(p: &Pose) -> String {
    let m = p.to_row_major();
    let v: Vec<String> = m.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", v.join(", "))
}

/// A config of the set's scans at their written (input) poses.
fn write_config(set: &SynthSet, dir: &Path, params: &str, output: &str) -> PathBuf {
    let mut y = format!("version: 1\nparams: {params}\njobs:\n  - name: set\n    scans:\n");
    for s in &set.scans {
        y.push_str(&format!(
            "      - {{ name: {}, path: scans/{}.ply, matrix: {} }}\n",
            s.name,
            s.name,
            matrix(&s.written_pose)
        ));
    }
    y.push_str(&format!("    output: {output}\n"));
    let path = dir.join("job.yaml");
    std::fs::write(&path, y).unwrap();
    path
}

fn params(set: &SynthSet, registration: &str) -> String {
    format!(
        "{{ noise_sigma: {:?}, registration: {registration}, flow: {{ iterations: 0 }} }}",
        set.sigma_abs
    )
}

/// Runs `config` with a report; returns the job's report.
fn run(config: &Path) -> serde_json::Value {
    let report = config.with_extension("json");
    let out = beltrami(&[
        "run",
        config.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report)).unwrap();
    json["jobs"][0]["report"].clone()
}

fn job(config: &Path) -> JobSpec {
    load_config(config)
        .unwrap_or_else(|e| panic!("{e}"))
        .jobs
        .remove(0)
}

/// The written config, run again with `registration: off` and no flow: its merged output
/// (the scans' world points at the written poses).
fn rerun_without_registration(poses: &Path, set: &SynthSet) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(poses).unwrap();
    let again = text.replacen(
        "version: 1\n",
        &format!("version: 1\nparams: {}\n", params(set, "off")),
        1,
    );
    assert_ne!(again, text);
    let path = poses.with_file_name("again.yaml");
    std::fs::write(&path, again).unwrap();
    let report = run(&path);
    assert!(report["denoise"]["registration"].is_null(), "{report}");
    read(&poses.parent().unwrap().join("poses-out/denoised.ply")).positions
}

fn max_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (Vector3::from(*p) - Vector3::from(*q)).norm())
        .fold(0.0, f64::max)
}

/// How far the poses put the scans from where they belong: the RMS over every clean point
/// of `|T p − T_true p|`, as it is (`.0`) and after the rigid motion of the whole set that
/// fits best (`.1`; Kabsch), which the overlaps cannot see.
fn pose_error(set: &SynthSet, poses: &[Pose]) -> (f64, f64) {
    let mut pairs: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::new();
    for (s, pose) in set.scans.iter().zip(poses) {
        for p in &s.clean {
            let p = Vector3::from(*p);
            pairs.push((pose.apply(&p), s.true_pose.apply(&p)));
        }
    }
    let n = pairs.len() as f64;
    let rms = |f: &dyn Fn(&Vector3<f64>) -> Vector3<f64>| {
        (pairs
            .iter()
            .map(|(x, y)| (f(x) - y).norm_squared())
            .sum::<f64>()
            / n)
            .sqrt()
    };
    let (cx, cy) = pairs
        .iter()
        .fold((Vector3::zeros(), Vector3::zeros()), |(a, b), (x, y)| {
            (a + x, b + y)
        });
    let (cx, cy) = (cx / n, cy / n);
    let h = pairs.iter().fold(Matrix3::zeros(), |h, (x, y)| {
        h + (x - cx) * (y - cy).transpose()
    });
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    d[(2, 2)] = (vt.transpose() * u.transpose()).determinant().signum();
    let r = vt.transpose() * d * u.transpose();
    (rms(&|x| *x), rms(&|x| r * (x - cx) + cy))
}

/// The written poses nearer the true ones than the input poses: closer as they are, and
/// at most 0.7 as far up to the common motion (measured: 0.39 for the `scans:` job, 0.46
/// for the `.conf` one; the rigid registration leaves about 1.3–1.9 σ of pose error here).
fn assert_nearer(set: &SynthSet, input: &JobSpec, written: &JobSpec) {
    let poses = |j: &JobSpec| j.scans.iter().map(|s| s.pose).collect::<Vec<_>>();
    let before = pose_error(set, &poses(input));
    let after = pose_error(set, &poses(written));
    assert!(
        after.0 < before.0 && after.1 < 0.7 * before.1,
        "RMS distance to the true poses' points (as is, up to a common motion): input {before:?}, written {after:?}"
    );
}

fn same_file(a: &Path, b: &Path) -> bool {
    a.canonicalize().unwrap() == b.canonicalize().unwrap()
}

/// Checks the written config against the job's: same scans (names, files), the merged
/// output of the registered run reproduced by the written poses without a registration,
/// and the poses nearer the true ones than the input poses. Returns the written job.
fn check_refined(set: &SynthSet, input: &JobSpec, poses: &Path, merged: &Path) -> JobSpec {
    let written = job(poses);
    assert_eq!(written.scans.len(), input.scans.len());
    for (w, s) in written.scans.iter().zip(&input.scans) {
        assert_eq!(w.name, s.name);
        assert!(same_file(&w.path, &s.path), "{:?} vs {:?}", w.path, s.path);
        assert_ne!(w.pose, s.pose, "scan {}: pose unchanged", s.name);
    }
    // The written poses put each input point where the rigid registration moved it.
    let corrected = read(merged).positions;
    let direct: Vec<[f64; 3]> = written
        .scans
        .iter()
        .flat_map(|s| {
            read(&s.path)
                .positions
                .iter()
                .map(|p| s.pose.apply(&Vector3::from(*p)).into())
                .collect::<Vec<_>>()
        })
        .collect();
    // 1e-9 of the set's size, plus the rounding of survey coordinates.
    let far = corrected
        .iter()
        .flatten()
        .fold(0.0, |m: f64, v| m.max(v.abs()));
    let tol = 1e-9 * set.bounding_sphere.1 + 1e-12 * far;
    let d = max_diff(&direct, &corrected);
    assert!(d < tol, "written poses vs corrected points: {d:e}");
    // And so does a run of the written config without registration.
    let again = rerun_without_registration(poses, set);
    let d = max_diff(&again, &corrected);
    assert!(d < tol, "rerun vs corrected points: {d:e}");
    assert_nearer(set, input, &written);
    written
}

/// The same set at survey coordinates: every pose (written and true) moved by `offset`.
fn shifted(mut set: SynthSet, offset: [f64; 3]) -> SynthSet {
    for s in &mut set.scans {
        s.written_pose.translation += Vector3::from(offset);
        s.true_pose.translation += Vector3::from(offset);
    }
    set
}

/// At survey coordinates (the job computes in a local frame, world − origin), the written
/// poses still reproduce the corrected points.
#[test]
fn survey_coordinates_keep_the_correction_exact() {
    let dir = tempfile::tempdir().unwrap();
    let set = shifted(
        synth(dir.path(), Some((1.0, 0.025)), None, 5),
        [512_345.25, -3_100_007.5, 120.125],
    );
    let config = write_config(
        &set,
        dir.path(),
        &params(&set, "rigid"),
        "{ merged: out/merged.ply, poses: out/poses.yaml }",
    );
    let report = run(&config);
    assert_eq!(report["denoise"]["registration"]["applied"], true);
    assert_ne!(report["origin"][1], 0.0);
    check_refined(
        &set,
        &job(&config),
        &dir.path().join("out/poses.yaml"),
        &dir.path().join("out/merged.ply"),
    );
}

/// A rigidly mis-registered set, `registration: rigid`: the written poses are the applied
/// rigid correction composed with the input poses, exactly.
#[test]
fn rigid_registration_writes_the_corrected_poses() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth(dir.path(), Some((1.0, 0.025)), None, 5);
    let config = write_config(
        &set,
        dir.path(),
        &params(&set, "rigid"),
        "{ merged: out/merged.ply, poses: out/poses.yaml }",
    );
    let report = run(&config);
    let reg = &report["denoise"]["registration"];
    assert_eq!(reg["applied"], true, "{reg}");
    assert_eq!(report["poses"]["refined"], true, "{}", report["poses"]);
    let poses = dir.path().join("out/poses.yaml");
    let text = std::fs::read_to_string(&poses).unwrap();
    let first = text.lines().next().unwrap();
    assert!(
        first.starts_with("# Scans and poses of job `set`, written by beltrami ")
            && first.contains(env!("CARGO_PKG_VERSION"))
            && first.ends_with("registration: rigid, applied."),
        "{first}"
    );
    assert!(text.contains("rigid correction"), "{text}");
    assert!(!text.contains("warp RMS"), "{text}");
    let notes = report["notes"].as_array().unwrap();
    assert!(
        notes
            .iter()
            .any(|n| n.as_str().unwrap().contains("refined poses")),
        "{notes:?}"
    );
    check_refined(
        &set,
        &job(&config),
        &poses,
        &dir.path().join("out/merged.ply"),
    );
    // The report lists the poses config among the outputs.
    assert!(report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .any(|o| o.as_str().unwrap().ends_with("poses.yaml")));
}

/// A refused registration (scans that agree to their noise) writes the input poses, bit for
/// bit through the round trip, and says so in the file and the report.
#[test]
fn refused_registration_writes_the_input_poses() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth(dir.path(), None, None, 6);
    let config = write_config(
        &set,
        dir.path(),
        &params(&set, "rigid"),
        "{ per_scan_dir: out/scans, poses: out/poses.yaml }",
    );
    let report = run(&config);
    assert_eq!(report["denoise"]["registration"]["applied"], false);
    assert_eq!(report["poses"]["refined"], false);
    let note = report["poses"]["note"].as_str().unwrap();
    assert!(
        note.contains("refused") && note.contains("input poses, unchanged"),
        "{note}"
    );
    let poses = dir.path().join("out/poses.yaml");
    let text = std::fs::read_to_string(&poses).unwrap();
    assert!(
        text.lines()
            .next()
            .unwrap()
            .contains("registration: rigid, refused (overlap distance"),
        "{text}"
    );
    assert!(
        text.contains(
            "# The registration was refused: the poses below are the input poses, unchanged."
        ),
        "{text}"
    );
    let input = job(&config);
    let written = job(&poses);
    for (w, s) in written.scans.iter().zip(&input.scans) {
        assert_eq!(w.pose, s.pose, "scan {}", s.name);
    }
    // Per-scan outputs only: the written job has per-scan outputs too.
    assert!(written.output.merged.is_none() && written.output.per_scan_dir.is_some());
}

/// `registration: warp` applied: a warp is no pose, so the input poses are written, with
/// each scan's warp RMS in a comment.
#[test]
fn warp_registration_writes_the_input_poses_and_each_warp_rms() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth(dir.path(), None, Some(0.01), 7);
    let config = write_config(
        &set,
        dir.path(),
        &params(&set, "warp"),
        "{ merged: out/merged.ply, poses: out/poses.yaml }",
    );
    let report = run(&config);
    let reg = &report["denoise"]["registration"];
    assert_eq!(reg["applied"], true, "{reg}");
    assert_eq!(report["poses"]["refined"], false);
    let poses = dir.path().join("out/poses.yaml");
    let text = std::fs::read_to_string(&poses).unwrap();
    assert!(text.contains("registration: warp, applied."), "{text}");
    assert!(
        text.contains("A warp is no rigid motion and cannot be a pose"),
        "{text}"
    );
    for (k, s) in set.scans.iter().enumerate() {
        let rms = reg["scans"][k]["warp_rms"].as_f64().unwrap();
        assert!(rms > 0.0);
        let line = format!(
            "      # {}: warp RMS {rms:.6e} world units, not a pose: this is the input pose",
            s.name
        );
        assert!(text.contains(&line), "{line}\n{text}");
    }
    let input = job(&config);
    for (w, s) in job(&poses).scans.iter().zip(&input.scans) {
        assert_eq!(w.pose, s.pose, "scan {}", s.name);
    }
}

/// A Stanford `.conf` job (conjugate quaternions) writes a config in the config's own
/// convention (matrices) that loads, reproduces the corrected points and is nearer the truth.
#[test]
fn stanford_conf_job_writes_a_config_that_loads() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth(dir.path(), Some((1.0, 0.025)), None, 8);
    let mut conf = String::from("camera 0 0 0 0 0 0 1\n");
    for s in &set.scans {
        // Stanford files rotate by the conjugate: p_world = R(q)ᵀ p + t, so q is Rᵀ's.
        let r = s.written_pose.rotation;
        let q =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r.transpose()));
        let t = s.written_pose.translation;
        conf.push_str(&format!(
            "bmesh scans/{}.ply {:?} {:?} {:?} {:?} {:?} {:?} {:?}\n",
            s.name, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        ));
    }
    std::fs::write(dir.path().join("set.conf"), conf).unwrap();
    let config = dir.path().join("job.yaml");
    std::fs::write(
        &config,
        format!(
            "version: 1\nparams: {}\njobs:\n  - name: set\n    stanford_conf: set.conf\n    denoise: [scan_000, scan_002]\n    output: {{ merged: out/merged.ply, poses: out/poses.yaml }}\n",
            params(&set, "rigid")
        ),
    )
    .unwrap();
    let input = job(&config);
    for (k, s) in input.scans.iter().enumerate() {
        let d = (s.pose.rotation - set.scans[k].written_pose.rotation)
            .abs()
            .max();
        assert!(
            d < 1e-12,
            "the .conf pose of scan {k} is not the written one: {d:e}"
        );
    }
    let report = run(&config);
    assert_eq!(report["denoise"]["registration"]["applied"], true);
    let poses = dir.path().join("out/poses.yaml");
    let text = std::fs::read_to_string(&poses).unwrap();
    assert!(
        !text.contains("quaternion") && !text.contains("stanford_conf"),
        "{text}"
    );
    assert!(
        text.contains("denoise: [\"scan_000\", \"scan_002\"]"),
        "{text}"
    );
    // The merged output holds the two targets only: compare those.
    let written = job(&poses);
    assert_eq!(written.targets, vec![0, 2]);
    let corrected = read(&dir.path().join("out/merged.ply")).positions;
    let direct: Vec<[f64; 3]> = written
        .targets
        .iter()
        .flat_map(|&t| {
            let s = &written.scans[t];
            read(&s.path)
                .positions
                .iter()
                .map(|p| s.pose.apply(&Vector3::from(*p)).into())
                .collect::<Vec<_>>()
        })
        .collect();
    let scale = set.bounding_sphere.1;
    let d = max_diff(&direct, &corrected);
    assert!(d < 1e-9 * scale, "written poses vs corrected points: {d:e}");
    let again = rerun_without_registration(&poses, &set);
    let d = max_diff(&again, &corrected);
    assert!(d < 1e-9 * scale, "rerun vs corrected points: {d:e}");
    assert_nearer(&set, &input, &written);
}

/// `output.poses` alone is an output; it must not be an input, nor another output.
#[test]
fn poses_path_is_checked_like_the_other_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let set = synth(dir.path(), None, None, 9);
    let ok = write_config(&set, dir.path(), "{}", "{ poses: out/poses.yaml }");
    let spec = job(&ok);
    assert!(spec.output.merged.is_none() && spec.output.per_scan_dir.is_none());
    assert!(beltrami::job::output_paths(&spec).contains(&dir.path().join("out/poses.yaml")));
    for (output, fragment) in [
        ("{ poses: job.yaml }", "the poses config"),
        (
            "{ poses: scans/scan_001.ply }",
            "an output must not overwrite an input",
        ),
        (
            "{ merged: out/a.yaml, poses: out/a.yaml }",
            "every output file must be distinct",
        ),
    ] {
        let bad = write_config(&set, dir.path(), "{}", output);
        let e = load_config(&bad).unwrap_err().to_string();
        assert!(
            e.contains("jobs[0].output.poses") && e.contains(fragment),
            "{output}: {e}"
        );
    }
}
