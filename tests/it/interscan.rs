//! The inter-scan residual end to end: the run report carries it before and after, and
//! `eval --inter-scan` on the written files measures the same numbers.

use std::path::Path;

use beltrami::io::ply::{self, Encoding, PlyCloud, ScalarType};
use beltrami::synthetic::Shape;

use crate::support::*;

const SPHERE: Shape = Shape::Sphere {
    centre: [0.0, 0.0, 0.0],
    radius: 1.0,
};

fn eval_inter_scan(pred: &[&Path], json: &Path) -> serde_json::Value {
    let mut args = vec!["eval", "--inter-scan"];
    for p in pred {
        args.push("--pred");
        args.push(p.to_str().unwrap());
    }
    args.push("--json");
    args.push(json.to_str().unwrap());
    let out = beltrami(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("inter-scan residual") && text.contains("overall"),
        "{text}"
    );
    serde_json::from_slice(&bytes(json)).unwrap()
}

/// Same counted pairs, and medians within `rel` of each other.
fn assert_same_residual(report: &serde_json::Value, eval: &serde_json::Value, rel: f64) {
    let close = |x: &serde_json::Value, y: &serde_json::Value| match (x.as_f64(), y.as_f64()) {
        (Some(x), Some(y)) => (x - y).abs() <= rel * x.abs().max(y.abs()),
        _ => x.is_null() && y.is_null(),
    };
    assert!(
        close(&report["overall"], &eval["overall"]),
        "overall {} vs {}",
        report["overall"],
        eval["overall"]
    );
    assert_eq!(report["pairs_counted"], eval["pairs_counted"]);
    let (a, b) = (
        report["pairs"].as_array().unwrap(),
        eval["pairs"].as_array().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(b) {
        assert_eq!(
            (&p["a"], &p["b"], &p["covered"]),
            (&q["a"], &q["b"], &q["covered"])
        );
        assert!(close(&p["median"], &q["median"]), "{p} vs {q}");
    }
    for (x, y) in report["per_scan"]
        .as_array()
        .unwrap()
        .iter()
        .zip(eval["per_scan"].as_array().unwrap())
    {
        assert!(close(x, y), "per scan {x} vs {y}");
    }
}

#[test]
fn run_reports_inter_scan_residual_and_eval_agrees() {
    let set = synth_set(SPHERE, 0.01, 3, 70, 17, "");
    let dir = set.dir.path();
    let report_path = dir.join("report.json");
    let out = beltrami(&[
        "run",
        set.config.to_str().unwrap(),
        "--report",
        report_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("inter-scan residual") && stderr(&out).contains(" → "),
        "{}",
        stderr(&out)
    );
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report_path)).unwrap();
    let job = &json["jobs"][0]["report"];
    let (before, after) = (&job["inter_scan"]["before"], &job["inter_scan"]["after"]);
    let (x, y) = (
        before["overall"].as_f64().unwrap(),
        after["overall"].as_f64().unwrap(),
    );
    eprintln!("sphere, 3 views, σ = 0.01: inter-scan residual {x:.5} -> {y:.5}");
    // Depth noise σ along the rays; the views overlap where they see the sphere at about
    // 60°, so about half of it lies along the normal there, and 0.69 × 0.5 σ ≈ 0.35 σ is
    // expected (src/interscan.rs). Measured 0.365 σ -> 0.229 σ (ratio 0.63), seed 17.
    assert!(x > 0.2 * 0.01 && x < 0.6 * 0.01, "{x}");
    assert!(y < 0.8 * x, "{x} -> {y}");
    assert_eq!(before["pairs"].as_array().unwrap().len(), 6);
    assert!(before["pairs_counted"].as_u64().unwrap() >= 4, "{before}");
    assert!(job["inter_scan_s"].as_f64().unwrap() >= 0.0);

    // The merged output, split by scan_index, gives the report's `after` (its positions
    // are the same up to the job origin added back).
    let merged = dir.join("out/denoised.ply");
    let eval = eval_inter_scan(&[&merged], &dir.join("after.json"));
    let is = &eval["inter_scan"];
    assert_same_residual(after, is, 1e-9);
    let sources = is["scans"].as_array().unwrap();
    assert_eq!(sources.len(), 3);
    assert_eq!(sources[1]["scan_index"], 1);
    assert_eq!(eval.get("chamfer_l2_1e4"), None);

    // Several files, one scan each, in one frame: the noisy inputs give `before`.
    let files: Vec<std::path::PathBuf> = set
        .noisy_world
        .iter()
        .enumerate()
        .map(|(i, pts)| {
            let path = dir.join(format!("world{i}.ply"));
            let cloud = PlyCloud {
                positions: pts.clone(),
                position_type: ScalarType::F64,
                columns: Vec::new(),
                ignored: Vec::new(),
                encoding: Encoding::BinaryLittleEndian,
                faces: None,
            };
            ply::write_ply(&path, &cloud, Encoding::BinaryLittleEndian).unwrap();
            path
        })
        .collect();
    let refs: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let eval = eval_inter_scan(&refs, &dir.join("before.json"));
    assert_same_residual(before, &eval["inter_scan"], 1e-9);
}

#[test]
fn eval_inter_scan_errors_are_clear() {
    let set = synth_set(SPHERE, 0.01, 3, 12, 2, "");
    let scan = set.scans[2].to_str().unwrap();
    // Neither --gt nor --inter-scan.
    let out = beltrami(&["eval", "--pred", scan]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("--gt") && stderr(&out).contains("--inter-scan"),
        "{}",
        stderr(&out)
    );
    // One file without scan_index.
    let out = beltrami(&["eval", "--inter-scan", "--pred", scan]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("view2.ply") && err.contains("scan_index"),
        "{err}"
    );
    // Several files without --inter-scan.
    let other = set.scans[0].to_str().unwrap();
    let out = beltrami(&["eval", "--pred", scan, "--pred", other, "--gt", other]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--inter-scan"), "{}", stderr(&out));
}
