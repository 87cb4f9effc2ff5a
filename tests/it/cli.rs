//! The CLI end to end on synthetic scan sets made here with fixed seeds.

use std::path::Path;

use beltrami::io::ply::ColumnData;
use beltrami::synthetic::{rms_distance, Shape};

use crate::support::*;

const SPHERE: Shape = Shape::Sphere {
    centre: [0.0, 0.0, 0.0],
    radius: 1.0,
};

#[test]
fn three_noisy_views_get_at_least_40_percent_closer() {
    // σ = 1 % of the object's size (radius 1).
    let set = synth_set(SPHERE, 0.01, 3, 70, 42, "");
    let report = set.dir.path().join("report.json");
    let out = beltrami(&[
        "run",
        set.config.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let merged = read(&set.dir.path().join("out/denoised.ply"));
    let noisy: Vec<[f64; 3]> = set.noisy_world.iter().flatten().copied().collect();
    assert_eq!(merged.positions.len(), noisy.len());
    let before = rms_distance(&set.shape, &noisy);
    let after = rms_distance(&set.shape, &merged.positions);
    eprintln!(
        "sphere, 3 views, σ = 1 %: RMS {before:.5} -> {after:.5} ({:.3})",
        after / before
    );
    assert!(after <= 0.6 * before, "RMS {before} -> {after}");
    // The report says what was done.
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report)).unwrap();
    let job = &json["jobs"][0];
    assert_eq!(job["status"], "succeeded");
    assert_eq!(
        job["report"]["denoise"]["iterations"]
            .as_array()
            .unwrap()
            .len(),
        10
    );
    assert!(
        job["report"]["denoise"]["scales"]["radius"]
            .as_f64()
            .unwrap()
            > 0.0
    );
}

#[test]
fn outputs_carry_every_input_property_and_poses_round_trip() {
    let set = synth_set(SPHERE, 0.01, 3, 30, 1, "  flow: { iterations: 2 }\n");
    let out = beltrami(&["run", set.config.to_str().unwrap(), "--quiet"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let merged = read(&set.dir.path().join("out/denoised.ply"));
    let names: Vec<&str> = merged.columns.iter().map(|c| c.name.as_str()).collect();
    for n in [
        "intensity",
        "red",
        "nx",
        "ny",
        "nz",
        "normal_unstable",
        "scan_index",
    ] {
        assert!(names.contains(&n), "{n} missing from {names:?}");
    }
    for (i, path) in set.scans.iter().enumerate() {
        let input = read(path);
        let output = read(&set.dir.path().join(format!("out/scans/view{i}.ply")));
        assert_eq!(input.positions.len(), output.positions.len());
        for name in ["intensity", "red"] {
            let a = input.columns.iter().find(|c| c.name == name).unwrap();
            let b = output.columns.iter().find(|c| c.name == name).unwrap();
            assert_eq!(a.data, b.data, "{name} changed");
        }
        // Sensor-frame output: points stay within a few σ of their input.
        let max_move = input
            .positions
            .iter()
            .zip(&output.positions)
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .fold(0.0, f64::max);
        assert!(max_move < 0.1, "scan {i} moved by {max_move}");
        // Normals point towards the sensor (the sensor is the origin of its own frame).
        let nz = |k: &str| match &output.columns.iter().find(|c| c.name == k).unwrap().data {
            ColumnData::F32(v) => v.clone(),
            _ => panic!("normals are float"),
        };
        let (nx, ny, nzz) = (nz("nx"), nz("ny"), nz("nz"));
        if i != 2 {
            let towards = output
                .positions
                .iter()
                .enumerate()
                .filter(|(k, p)| {
                    -(nx[*k] as f64 * p[0] + ny[*k] as f64 * p[1] + nzz[*k] as f64 * p[2]) > 0.0
                })
                .count();
            assert!(towards as f64 > 0.99 * output.positions.len() as f64);
        }
    }
    let idx = merged
        .columns
        .iter()
        .find(|c| c.name == "scan_index")
        .unwrap();
    match &idx.data {
        ColumnData::U16(v) => assert_eq!(
            v.iter().filter(|&&s| s == 1).count(),
            read(&set.scans[1]).positions.len()
        ),
        other => panic!("scan_index type {other:?}"),
    }
}

#[test]
fn output_is_bit_identical_for_one_and_two_threads() {
    let set = synth_set(SPHERE, 0.01, 3, 40, 9, "  flow: { iterations: 3 }\n");
    let cfg = set.config.to_str().unwrap();
    let a = beltrami(&["run", cfg, "--threads", "1", "--quiet"]);
    assert!(a.status.success(), "{}", stderr(&a));
    let first = bytes(&set.dir.path().join("out/denoised.ply"));
    let b = beltrami(&["run", cfg, "--threads", "2", "--quiet"]);
    assert!(b.status.success(), "{}", stderr(&b));
    assert_eq!(first, bytes(&set.dir.path().join("out/denoised.ply")));
}

#[test]
fn denoise_command_without_config() {
    let set = synth_set(SPHERE, 0.01, 3, 30, 3, "");
    let out_path = set.dir.path().join("plain.ply");
    // view2 is already in the world frame.
    let view = set.scans[2].to_str().unwrap();
    let out = beltrami(&[
        "denoise",
        view,
        "-o",
        out_path.to_str().unwrap(),
        "--sigma",
        "0.01",
        "--iterations",
        "3",
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let merged = read(&out_path);
    assert_eq!(merged.positions.len(), read(&set.scans[2]).positions.len());
    let bad = beltrami(&[
        "denoise",
        view,
        "-o",
        out_path.to_str().unwrap(),
        "--sigma",
        "-1",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("noise_sigma"), "{}", stderr(&bad));
}

#[test]
fn check_writes_nothing_and_lists_the_job() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 4, "");
    let before = files_under(set.dir.path());
    let out = beltrami(&["check", set.config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("job 'synth'") && text.contains("would write"),
        "{text}"
    );
    assert_eq!(before, files_under(set.dir.path()));
}

/// Runs a config expected to fail: checks exit code, message, no outputs, inputs unchanged.
fn expect_failure(dir: &Path, config: &Path, inputs: &[&Path], fragments: &[&str], code: i32) {
    let before: Vec<Vec<u8>> = inputs.iter().map(|p| bytes(p)).collect();
    let out = beltrami(&["run", config.to_str().unwrap(), "--quiet"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(code), "{err}");
    for f in fragments {
        assert!(err.contains(f), "expected '{f}' in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    let after: Vec<Vec<u8>> = inputs.iter().map(|p| bytes(p)).collect();
    assert_eq!(before, after, "an input changed");
    let leftovers: Vec<_> = files_under(dir)
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "tmp") || p.starts_with(dir.join("out")))
        .collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
}

fn one_scan_config(dir: &Path, scan_line: &str, extra: &str) -> std::path::PathBuf {
    let cfg = dir.join("bad.yaml");
    std::fs::write(
        &cfg,
        format!("version: 1\nparams: {{ noise_sigma: 0.01{extra} }}\njobs:\n  - name: bad\n    scans:\n      - {scan_line}\n    output: {{ merged: out/x.ply }}\n"),
    )
    .unwrap();
    cfg
}

#[test]
fn bad_inputs_give_clear_errors_and_no_output() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 5, "");
    let dir = set.dir.path();
    let good = &set.scans[0];

    // Missing file.
    let cfg = one_scan_config(dir, "{ path: nothing.ply }", "");
    expect_failure(dir, &cfg, &[], &["nothing.ply"], 1);

    // Truncated PLY.
    let text = std::fs::read(good).unwrap();
    let truncated = dir.join("truncated.ply");
    std::fs::write(&truncated, &text[..text.len() / 2]).unwrap();
    let cfg = one_scan_config(dir, "{ path: truncated.ply }", "");
    expect_failure(dir, &cfg, &[&truncated], &["truncated.ply"], 1);

    // No z.
    let noz = dir.join("noz.ply");
    std::fs::write(&noz, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n").unwrap();
    let cfg = one_scan_config(dir, "{ path: noz.ply }", "");
    expect_failure(dir, &cfg, &[&noz], &["noz.ply", "z"], 1);

    // NaN coordinates: fail by default, with the count.
    let mut lines = String::from("ply\nformat ascii 1.0\nelement vertex 40\nproperty float x\nproperty float y\nproperty float z\nend_header\n");
    for i in 0..40 {
        if i % 10 == 3 {
            lines.push_str("nan 0 0\n");
        } else {
            lines.push_str(&format!(
                "{} {} 0\n",
                (i % 7) as f64 * 0.1,
                (i / 7) as f64 * 0.1
            ));
        }
    }
    let nan = dir.join("nan.ply");
    std::fs::write(&nan, &lines).unwrap();
    let cfg = one_scan_config(dir, "{ path: nan.ply }", "");
    expect_failure(dir, &cfg, &[&nan], &["nan.ply", "4 of 40"], 1);

    // Empty scan.
    let empty = dir.join("empty.ply");
    std::fs::write(&empty, "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    let cfg = one_scan_config(dir, "{ path: empty.ply }", "");
    expect_failure(dir, &cfg, &[&empty], &["empty.ply", "no points"], 1);

    // Fewer than k_min points.
    let few = dir.join("few.ply");
    std::fs::write(&few, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n").unwrap();
    let cfg = one_scan_config(dir, "{ path: few.ply }", "");
    expect_failure(dir, &cfg, &[&few], &["few.ply", "k_min"], 1);

    // Non-rigid pose: a config error, exit 2.
    let cfg = one_scan_config(
        dir,
        "{ path: view0.ply, matrix: [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1] }",
        "",
    );
    expect_failure(dir, &cfg, &[good], &["bad.yaml", "rigid"], 2);

    // Output equal to an input.
    let cfg = dir.join("self.yaml");
    std::fs::write(&cfg, "version: 1\njobs:\n  - name: self\n    scans: [ { path: view0.ply } ]\n    output: { merged: ./view0.ply }\n").unwrap();
    expect_failure(dir, &cfg, &[good], &["view0.ply"], 2);

    // Unwritable output folder (its parent is a regular file).
    let blocker = dir.join("blocker");
    std::fs::write(&blocker, "not a folder").unwrap();
    let cfg = dir.join("unwritable.yaml");
    std::fs::write(&cfg, "version: 1\nparams: { noise_sigma: 0.01, flow: { iterations: 1 } }\njobs:\n  - name: w\n    scans: [ { path: view2.ply } ]\n    output: { merged: blocker/sub/x.ply }\n").unwrap();
    expect_failure(dir, &cfg, &[good, &set.scans[2]], &["blocker"], 1);
    assert_eq!(std::fs::read(&blocker).unwrap(), b"not a folder");
}

#[test]
fn a_failing_job_does_not_stop_the_batch() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 6, "");
    let dir = set.dir.path();
    let cfg = dir.join("batch.yaml");
    std::fs::write(
        &cfg,
        "version: 1\nparams: { noise_sigma: 0.01, flow: { iterations: 1 } }\njobs:\n  - name: broken\n    scans: [ { path: missing.ply } ]\n    output: { merged: out/broken.ply }\n  - name: fine\n    scans: [ { path: view2.ply } ]\n    output: { merged: out/fine.ply }\n",
    )
    .unwrap();
    let report = dir.join("r.json");
    let out = beltrami(&[
        "run",
        cfg.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(dir.join("out/fine.ply").exists());
    assert!(!dir.join("out/broken.ply").exists());
    let err = stderr(&out);
    assert!(
        err.contains("job 'broken': FAILED") && err.contains("1 of 2 jobs succeeded"),
        "{err}"
    );
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report)).unwrap();
    assert_eq!(json["jobs"][0]["status"], "failed");
    assert_eq!(json["jobs"][1]["status"], "succeeded");
}
