//! `beltrami synth --unstructured` end to end: a small Poisson-disk cloud of the thin tube,
//! scored by `beltrami eval` against the mesh it was sampled from.

use std::path::Path;
use std::process::{Command, Output};

fn beltrami(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_beltrami"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn synth(dir: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["synth", "-o", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    beltrami(&args)
}

#[test]
fn synth_unstructured_then_eval_against_the_mesh() {
    let tmp = tempfile::tempdir().unwrap();
    let set = tmp.path().join("tube");
    let flags = [
        "--shape",
        "tube",
        "--unstructured",
        "poisson",
        "--points",
        "2000",
        "--noise",
        "1%",
        "--seed",
        "5",
    ];
    ok(&synth(&set, &flags));
    let meta = json(&set.join("meta.json"));
    assert_eq!(meta["kind"], "unstructured");
    assert_eq!(meta["mesh"]["name"], "tube");
    assert_eq!(meta["seed"], 5);
    assert_eq!(meta["total_points"], 2000);
    let sigma = meta["noise"]["sigma_abs"].as_f64().unwrap();
    assert!((sigma - 0.01).abs() < 1e-12, "σ {sigma}");

    let report = tmp.path().join("eval.json");
    let out = beltrami(&[
        "eval",
        "--pred",
        set.join("cloud.ply").to_str().unwrap(),
        "--gt",
        set.join("gt.ply").to_str().unwrap(),
        "--gt-samples",
        "20000",
        "--json",
        report.to_str().unwrap(),
    ]);
    ok(&out);
    let e = json(&report);
    assert_eq!(e["points"], 2000);
    // Isotropic noise of σ per axis: the distance to the surface has RMS σ, a little less
    // where a point lands nearer the other side of the 4σ wall.
    let rms = e["pred_to_gt"]["rms"].as_f64().unwrap();
    assert!(rms > 0.85 * sigma && rms < 1.05 * sigma, "RMS {rms}");
    let p2m = e["p2m_1e4"].as_f64().unwrap();
    assert!(p2m.is_finite() && p2m > 0.0, "P2M {p2m}");
    // The clean samples lie on the mesh.
    let clean = tmp.path().join("clean.json");
    ok(&beltrami(&[
        "eval",
        "--pred",
        set.join("clean.ply").to_str().unwrap(),
        "--gt",
        set.join("gt.ply").to_str().unwrap(),
        "--gt-samples",
        "20000",
        "--json",
        clean.to_str().unwrap(),
    ]));
    assert!(json(&clean)["pred_to_gt"]["max"].as_f64().unwrap() < 1e-12);

    // Same flags, same bytes; another seed, other points.
    let again = tmp.path().join("again");
    ok(&synth(&again, &flags));
    for f in ["cloud.ply", "clean.ply", "gt.ply", "set.yaml", "meta.json"] {
        assert_eq!(
            std::fs::read(set.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    let other = tmp.path().join("other");
    let mut flags6 = flags;
    flags6[9] = "6";
    ok(&synth(&other, &flags6));
    assert_ne!(
        std::fs::read(set.join("cloud.ply")).unwrap(),
        std::fs::read(other.join("cloud.ply")).unwrap()
    );
}

#[test]
fn synth_unstructured_uniform_from_a_mesh_file_with_an_absolute_sigma() {
    let tmp = tempfile::tempdir().unwrap();
    let bunny = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bunny/bun_zipper.ply");
    let set = tmp.path().join("bunny");
    ok(&synth(
        &set,
        &[
            "--mesh",
            bunny.to_str().unwrap(),
            "--unstructured",
            "uniform",
            "--points",
            "500",
            "--noise",
            "0.0005",
        ],
    ));
    let meta = json(&set.join("meta.json"));
    assert_eq!(meta["sampling"]["method"], "uniform");
    assert_eq!(meta["noise"]["sigma_kind"], "absolute");
    assert_eq!(meta["noise"]["sigma_abs"].as_f64(), Some(0.0005));
    let yaml = std::fs::read_to_string(set.join("set.yaml")).unwrap();
    assert!(yaml.contains("noise_sigma: 0.0005"), "{yaml}");
}

#[test]
fn synth_unstructured_refuses_scanner_flags_and_bad_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("x");
    for extra in [
        &["--views", "3"][..],
        &["--rays", "50"],
        &["--warp", "1%"],
        &["--outliers", "1%"],
    ] {
        let mut flags = vec!["--shape", "sphere", "--unstructured", "poisson"];
        flags.extend_from_slice(extra);
        let out = synth(&dir, &flags);
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
    }
    // --points needs --unstructured; zero points is an error.
    assert_eq!(
        synth(&dir, &["--shape", "sphere", "--points", "10"])
            .status
            .code(),
        Some(2)
    );
    let out = synth(
        &dir,
        &[
            "--shape",
            "sphere",
            "--unstructured",
            "uniform",
            "--points",
            "0",
        ],
    );
    assert!(!out.status.success());
    assert!(!dir.join("meta.json").exists());
}
