//! Quality regression: synth → run → eval through the CLI on one fixed set.

use crate::support::*;

fn eval_json(
    pred: &std::path::Path,
    gt: &std::path::Path,
    json: &std::path::Path,
) -> serde_json::Value {
    let out = beltrami(&[
        "eval",
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    serde_json::from_slice(&bytes(json)).unwrap()
}

/// CAD part, 5 views, 1 % depth noise, seed 3: measured P2M factor 9.57 and
/// RMS ratio 0.285 with the defaults of 2026-12-13, session 3 (6.2 and 0.375
/// before the quadric own height, leverage bound, line-of-sight moves and β 6).
/// The bounds leave about 25 % room for refactoring.
#[test]
fn default_config_lowers_p2m_on_the_cad_part() {
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("cad");
    let out = beltrami(&[
        "synth",
        "--shape",
        "cad",
        "--views",
        "5",
        "--elevation",
        "25",
        "--rays",
        "120",
        "--noise",
        "1%",
        "--seed",
        "3",
        "-o",
        set.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let yaml = std::fs::read_to_string(set.join("set.yaml")).unwrap();
    let noisy_yaml = yaml
        .replace("out/denoised.ply", "out/noisy.ply")
        .replace("out/scans", "out/noisy-scans")
        .replacen("params:\n", "params:\n  flow: { iterations: 0 }\n", 1);
    assert_ne!(noisy_yaml, yaml);
    std::fs::write(set.join("noisy.yaml"), noisy_yaml).unwrap();
    for cfg in ["set.yaml", "noisy.yaml"] {
        let out = beltrami(&["run", set.join(cfg).to_str().unwrap(), "--quiet"]);
        assert!(out.status.success(), "{cfg}: {}", stderr(&out));
    }
    let gt = set.join("gt.ply");
    let noisy = eval_json(&set.join("out/noisy.ply"), &gt, &dir.path().join("n.json"));
    let denoised = eval_json(
        &set.join("out/denoised.ply"),
        &gt,
        &dir.path().join("d.json"),
    );
    let p2m = |v: &serde_json::Value| v["p2m_1e4"].as_f64().unwrap();
    let rms = |v: &serde_json::Value| v["pred_to_gt"]["rms"].as_f64().unwrap();
    let factor = p2m(&noisy) / p2m(&denoised);
    let ratio = rms(&denoised) / rms(&noisy);
    eprintln!(
        "cad, 5 views, 1 %: P2M x1e4 {:.4} -> {:.4} (factor {factor:.2}); RMS ratio {ratio:.3}",
        p2m(&noisy),
        p2m(&denoised)
    );
    assert!(factor >= 7.0, "P2M factor {factor}");
    assert!(ratio <= 0.36, "RMS ratio {ratio}");
}
