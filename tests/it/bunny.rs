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
    // Denoising moves real scan points by a fraction of a millimetre (σ ≈ 0.05 mm); the few
    // that move more are stray points a millimetre or more off the surface, which the
    // fusion pulls onto the other scans (checked against bun_zipper.ply: the 200 points of
    // bun045 that moved most all came closer to it, 0.85 → 0.50 mm on average).
    let input = read(&data.join("bun045.ply"));
    let moves: Vec<f64> = input
        .positions
        .iter()
        .zip(&per.positions)
        .map(|(a, b)| (Vector3::from(*a) - Vector3::from(*b)).norm())
        .collect();
    let mut order: Vec<usize> = (0..moves.len()).collect();
    order.sort_by(|&a, &b| moves[b].total_cmp(&moves[a]).then(a.cmp(&b)));
    let median = moves[order[moves.len() / 2]];
    let max_move = moves[order[0]];
    assert!(
        median < 1e-4 && max_move < 2e-3,
        "moved: median {median} m, max {max_move} m"
    );
    // The points that moved most came closer to the reconstruction from these scans.
    let cloud = beltrami::io::ply::read_ply(
        &data.join("bun_zipper.ply"),
        &beltrami::io::ply::ReadOptions { want_faces: true },
    )
    .unwrap();
    let mesh =
        beltrami::mesh::MeshIndex::new(&beltrami::mesh::Mesh::from_ply(&cloud).unwrap()).unwrap();
    let pose = read_conf(&data.join("bun.conf"))
        .unwrap()
        .into_iter()
        .find(|e| e.file == "bun045.ply")
        .unwrap()
        .pose;
    let world = |p: &[f64; 3]| -> [f64; 3] { pose.apply(&Vector3::from(*p)).into() };
    let top = &order[..200];
    let before: f64 = top
        .iter()
        .map(|&i| mesh.distance(&world(&input.positions[i])))
        .sum();
    let after: f64 = top
        .iter()
        .map(|&i| mesh.distance(&world(&per.positions[i])))
        .sum();
    assert!(
        after < 0.8 * before,
        "200 most moved points: mean distance to bun_zipper {} → {} m",
        before / 200.0,
        after / 200.0
    );
    let json: serde_json::Value = serde_json::from_slice(&bytes(&report)).unwrap();
    let scans = json["jobs"][0]["report"]["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 10);
    assert!(json["jobs"][0]["report"]["notes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|n| n.as_str().unwrap().contains("range_grid")));
}
