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
        // The taper: each tile updates its interior at every step, a halo row only while
        // its state can still reach the interior.
        let passes = r["tiles"]["halo"]["passes"].as_u64().unwrap();
        let n = |t: &serde_json::Value, k: &str| t[k].as_u64().unwrap();
        for t in tiles {
            let rows = n(t, "interior") + n(t, "halo");
            assert_eq!(n(t, "point_updates_full"), passes * rows, "{name}: {t}");
            assert!(
                n(t, "point_updates") >= passes * n(t, "interior"),
                "{name}: {t}"
            );
            assert!(
                n(t, "point_updates") <= n(t, "point_updates_full"),
                "{name}: {t}"
            );
            assert!(
                n(t, "filter_updates") <= n(t, "filter_updates_full"),
                "{name}: {t}"
            );
        }
        let sum = |k: &str| tiles.iter().map(|t| n(t, k)).sum::<u64>();
        if name == "many" {
            assert!(
                sum("point_updates") < sum("point_updates_full"),
                "{name}: the taper skipped no update"
            );
        }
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

/// Every file under `dir` that is not a part or partial report, with its bytes.
fn final_outputs(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    outputs(dir)
        .into_iter()
        .filter(|(p, _)| !p.components().any(|c| c.as_os_str() == ".beltrami-parts"))
        .collect()
}

fn ok(args: &[&str]) -> std::process::Output {
    let out = beltrami(args);
    assert!(
        out.status.success(),
        "beltrami {args:?}: {:?}\n{}",
        out.status.code(),
        stderr(&out)
    );
    out
}

/// The tile lines of a run report's only job.
fn tile_lines(report: &Path) -> Vec<serde_json::Value> {
    let json: serde_json::Value = serde_json::from_slice(&bytes(report)).unwrap();
    json["jobs"][0]["report"]["tiles"]["tiles"]
        .as_array()
        .unwrap()
        .clone()
}

#[test]
fn sharded_tiles_then_merge_give_the_bytes_of_one_run() {
    let set = synth_set(CUBE, 0.01, 4, 24, 3, "");
    let dir = set.dir.path();
    let plain = variant(&set, "plain", "");
    ok(&["run", s(&plain), "--quiet"]);
    let expected = outputs(&dir.join("plain"));
    assert!(expected.len() >= 5, "{expected:?}");
    let tiles = "    tiles: { size: 0.9 }\n";
    let one = variant(&set, "one", tiles);
    let one_report = dir.join("one.json");
    ok(&["run", s(&one), "--quiet", "--report", s(&one_report)]);
    assert!(outputs(&dir.join("one")) == expected);
    let count = tile_lines(&one_report).len();
    assert!(count >= 4, "{count} tiles");
    for n in 1..=5 {
        let name = format!("n{n}");
        let cfg = variant(&set, &name, tiles);
        let mut ran = 0;
        for k in 1..=n {
            let out = ok(&["run", s(&cfg), "--shard", &format!("{k}/{n}")]);
            let msg = stderr(&out);
            let line = msg.lines().find(|l| l.starts_with("shard ")).unwrap();
            let mine: usize = line
                .split_whitespace()
                .nth(2)
                .unwrap()
                .parse()
                .unwrap_or_else(|_| panic!("{line}"));
            assert!(line.contains(&format!("of {count} work units")), "{line}");
            assert!(!msg.contains("FAILED"), "{msg}");
            ran += mine;
        }
        assert_eq!(ran, count, "n = {n}");
        // The shards wrote no final output.
        assert!(final_outputs(&dir.join(&name)).is_empty(), "n = {n}");
        let report = dir.join(format!("{name}.json"));
        ok(&["merge", s(&cfg), "--quiet", "--report", s(&report)]);
        let got = final_outputs(&dir.join(&name));
        assert_eq!(
            got.iter().map(|(p, _)| p).collect::<Vec<_>>(),
            expected.iter().map(|(p, _)| p).collect::<Vec<_>>()
        );
        for ((a, x), (_, y)) in expected.iter().zip(&got) {
            assert!(
                x == y,
                "n = {n}: {} differs from the untiled job's",
                a.display()
            );
        }
        // The merged report has a line per tile, as the one-process run's.
        let lines = tile_lines(&report);
        let key = |l: &serde_json::Value| {
            (
                l["index"].clone(),
                l["cell"].clone(),
                l["interior"].clone(),
                l["halo"].clone(),
                l["point_updates"].clone(),
                l["filter_updates"].clone(),
            )
        };
        assert_eq!(
            lines.iter().map(key).collect::<Vec<_>>(),
            tile_lines(&one_report).iter().map(key).collect::<Vec<_>>()
        );
        assert!(lines.iter().all(|l| l["seconds"].as_f64().unwrap() > 0.0));
    }
}

#[test]
fn merge_names_missing_tiles_refuses_tampered_or_failed_ones() {
    let set = synth_set(CUBE, 0.01, 4, 16, 5, "");
    let dir = set.dir.path();
    let cfg = variant(&set, "t", "    tiles: { size: 0.9 }\n");
    let out = dir.join("t");
    ok(&["run", s(&cfg), "--shard", "1/3", "--quiet"]);
    ok(&["run", s(&cfg), "--shard", "3/3", "--quiet"]);
    // Shard 2/3's tiles are missing: named by job and cell; nothing written.
    let refused = beltrami(&["merge", s(&cfg)]);
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    let msg = stderr(&refused);
    assert!(
        msg.contains("unit 1 (job 'synth', tile [") && msg.contains("]): no partial report"),
        "{msg}"
    );
    assert!(
        !msg.contains("unit 0 ") && !msg.contains("unit 2 "),
        "{msg}"
    );
    assert!(final_outputs(&out).is_empty());
    // Shard 2/3 fails (a memory budget too small for the job): merge still refuses, naming
    // the failure.
    let failed = beltrami(&["run", s(&cfg), "--shard", "2/3", "--max-memory", "1K"]);
    assert_eq!(failed.status.code(), Some(1), "{}", stderr(&failed));
    let msg = stderr(&beltrami(&["merge", s(&cfg)]));
    assert!(
        msg.contains("tile [") && msg.contains("its last shard run (2/3) failed"),
        "{msg}"
    );
    assert!(final_outputs(&out).is_empty());
    // Rerun it alone: the merge succeeds, and again with the same bytes.
    ok(&["run", s(&cfg), "--shard", "2/3", "--quiet"]);
    ok(&["merge", s(&cfg), "--quiet"]);
    let first = final_outputs(&out);
    assert!(first.len() >= 5);
    ok(&["merge", s(&cfg), "--quiet"]);
    assert!(
        first == final_outputs(&out),
        "a second merge changed the outputs"
    );
    // A tile's part file changed after its partial report: refused, outputs untouched.
    let part = files_under(&out)
        .into_iter()
        .find(|p| p.to_string_lossy().ends_with(".bin"))
        .unwrap();
    let mut changed = bytes(&part);
    let last = changed.len() - 1;
    changed[last] ^= 1;
    std::fs::write(&part, changed).unwrap();
    let refused = beltrami(&["merge", s(&cfg)]);
    assert_eq!(refused.status.code(), Some(1));
    let msg = stderr(&refused);
    assert!(
        msg.contains("tile [") && msg.contains("differs from the part its partial report records"),
        "{msg}"
    );
    assert!(first == final_outputs(&out));
}
