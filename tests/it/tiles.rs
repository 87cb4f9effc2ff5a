//! Tiled jobs (`tiles: { size }`): the outputs are byte for byte the untiled job's, for any
//! tile size; bad `tiles` entries are refused naming the field.

use std::path::{Path, PathBuf};

use beltrami::synthetic::Shape;

use crate::support::*;

const CUBE: Shape = Shape::Cube { half: 1.0 };

/// The set's config with σ `auto`, 2 iterations (so halos are smaller than the set),
/// `tiles` (a YAML line, or empty) and outputs under `dir/<name>`.
fn variant(set: &SynthSet, name: &str, tiles: &str) -> PathBuf {
    let text = std::fs::read_to_string(&set.config).unwrap();
    let text = text
        .replace(
            "noise_sigma: 0.01\n",
            "noise_sigma: auto\n  flow: { iterations: 2 }\n",
        )
        .replace("    output:\n", &format!("{tiles}    output:\n"))
        .replace("out/", &format!("{name}/"));
    let cfg = set.dir.path().join(format!("{name}.yaml"));
    std::fs::write(&cfg, text).unwrap();
    cfg
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn outputs(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    files_under(dir)
        .into_iter()
        .map(|p| (p.strip_prefix(dir).unwrap().to_path_buf(), bytes(&p)))
        .collect()
}

#[test]
fn tiled_jobs_write_the_bytes_of_the_untiled_job() {
    let set = synth_set(CUBE, 0.01, 4, 24, 3, "");
    let dir = set.dir.path();
    let plain = variant(&set, "plain", "");
    let out = beltrami(&["run", s(&plain), "--quiet"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let expected = outputs(&dir.join("plain"));
    assert!(expected.len() >= 5, "{expected:?}");
    for (name, size) in [("big", 10.0), ("mid", 0.9), ("many", 0.4)] {
        let cfg = variant(&set, name, &format!("    tiles: {{ size: {size} }}\n"));
        let report = dir.join(format!("{name}.json"));
        let out = beltrami(&["run", s(&cfg), "--quiet", "--report", s(&report)]);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let got = outputs(&dir.join(name));
        assert_eq!(got.len(), expected.len(), "{name}");
        for ((a, x), (b, y)) in expected.iter().zip(&got) {
            assert_eq!(a, b);
            assert!(
                x == y,
                "{name}: {} differs from the untiled job's",
                a.display()
            );
        }
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
        let r = &json["jobs"][0]["report"];
        let tiles = r["tiles"]["tiles"].as_array().unwrap();
        let interior: u64 = tiles.iter().map(|t| t["interior"].as_u64().unwrap()).sum();
        assert_eq!(interior, r["target_points"].as_u64().unwrap(), "{name}");
        assert!(tiles
            .iter()
            .all(|t| t["estimated_bytes"].as_u64().unwrap() > 0));
        match name {
            // The grid runs from the local origin, the cube's centre: 8 octants.
            "big" => assert_eq!(tiles.len(), 8),
            // On so small a set the halo (14 steps of R) spans the cube: every tile runs
            // all points (the library's test has tiles that leave points out).
            "many" => assert!(tiles.len() >= 20, "{}", tiles.len()),
            _ => {}
        }
    }
}

#[test]
fn bad_tiles_are_refused_naming_the_field() {
    let set = synth_set(CUBE, 0.01, 2, 10, 1, "");
    for (tiles, fragment) in [
        ("    tiles: { size: 0 }\n", "jobs[0].tiles.size"),
        ("    tiles: { size: -1.5 }\n", "positive finite length"),
        ("    tiles: { size: .inf }\n", "positive finite length"),
        ("    tiles: { size: big }\n", "expected a number"),
        ("    tiles: {}\n", "missing required field `size`"),
        ("    tiles: { size: 1, edge: 2 }\n", "unknown field `edge`"),
        ("    tiles: 3\n", "expected a mapping"),
    ] {
        let cfg = variant(&set, "bad", tiles);
        let out = beltrami(&["run", s(&cfg), "--quiet"]);
        assert!(!out.status.success(), "{tiles}");
        let e = stderr(&out);
        assert!(e.contains(fragment), "{tiles}: {e}");
    }
    let text = std::fs::read_to_string(variant(&set, "tol", "    tiles: { size: 1 }\n"))
        .unwrap()
        .replace(
            "flow: { iterations: 2 }",
            "flow: { iterations: 2, tol: 0.1 }",
        );
    let cfg = set.dir.path().join("tol.yaml");
    std::fs::write(&cfg, text).unwrap();
    let out = beltrami(&["run", s(&cfg), "--quiet"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("cannot stop early"),
        "{}",
        stderr(&out)
    );
}
