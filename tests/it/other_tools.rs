//! PLY files that other programs wrote (`tests/fixtures/other_tools`).

use crate::support::*;

/// A CAD part's exact vertices (trimesh's `featuretype.ply`, a Blender export): σ auto
/// measures no noise, and the points come back bit for bit, with a note, not an error.
#[test]
fn noiseless_cad_vertices_pass_through_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let input = root().join("tests/fixtures/other_tools/featuretype.ply");
    let out = dir.path().join("out.ply");
    let report = dir.path().join("r.json");
    let o = beltrami(&[
        "denoise",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--sigma",
        "auto",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (read(&input), read(&out));
    assert_eq!(a.positions, b.positions);
    assert_eq!(b.position_type, a.position_type);
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let d = &json["jobs"][0]["report"]["denoise"];
    assert_eq!(d["noiseless"], true, "{d}");
    assert_eq!(d["sigma"], 0.0);
    let said = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(said.contains("passed through unchanged"), "{said}");
}
