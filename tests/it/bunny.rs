//! The bundled Stanford bunny scans: registration and a small real run.

use beltrami::io::conf::read_conf;
use beltrami::neighborhood::ScanIndex;
use nalgebra::Vector3;

use crate::support::*;

fn posed(name: &str) -> Vec<[f64; 3]> {
    let dir = root().join("data/bunny");
    let entries = read_conf(&dir.join("bun.conf")).unwrap();
    let e = entries.iter().find(|e| e.file == name).unwrap();
    read(&dir.join(name))
        .positions
        .iter()
        .map(|p| {
            let w = e.pose.apply(&Vector3::from(*p));
            [w.x, w.y, w.z]
        })
        .collect()
}

#[test]
fn posed_bunny_scans_overlap() {
    let base = posed("bun000.ply");
    let other = posed("bun045.ply");
    let index = ScanIndex::build(&base).unwrap();
    let mut d: Vec<f64> = other.iter().map(|p| index.kth_distance(p, 1)).collect();
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    assert!(
        median < 0.0005,
        "median NN distance bun045 -> bun000 = {median} m"
    );
}

#[test]
fn bunny_subset_runs_and_writes_valid_ply() {
    let dir = tempfile::tempdir().unwrap();
    let data = root().join("data/bunny");
    let cfg = dir.path().join("bunny3.yaml");
    std::fs::write(
        &cfg,
        format!(
            "version: 1\nparams: {{ flow: {{ iterations: 2 }} }}\njobs:\n  - name: bunny3\n    stanford_conf: {}\n    denoise: [bun000, bun045]\n    output:\n      merged: out/merged.ply\n      per_scan_dir: out/scans\n",
            data.join("bun.conf").display()
        ),
    )
    .unwrap();
    let report = dir.path().join("r.json");
    let out = beltrami(&[
        "run",
        cfg.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let merged = read(&dir.path().join("out/merged.ply"));
    let n0 = read(&data.join("bun000.ply")).positions.len();
    let n45 = read(&data.join("bun045.ply")).positions.len();
    assert_eq!(merged.positions.len(), n0 + n45);
    for name in ["nx", "ny", "nz", "scan_index"] {
        assert!(
            merged.columns.iter().any(|c| c.name == name),
            "{name} missing"
        );
    }
    let per = read(&dir.path().join("out/scans/bun045.ply"));
    assert_eq!(per.positions.len(), n45);
    // Denoising moves real scan points by well under a millimetre.
    let input = read(&data.join("bun045.ply"));
    let max_move = input
        .positions
        .iter()
        .zip(&per.positions)
        .map(|(a, b)| (Vector3::from(*a) - Vector3::from(*b)).norm())
        .fold(0.0, f64::max);
    assert!(max_move < 0.001, "moved {max_move} m");
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report)).unwrap();
    let scans = json["jobs"][0]["report"]["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 10);
    assert!(json["jobs"][0]["report"]["notes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n.as_str().unwrap().contains("range_grid")));
}
