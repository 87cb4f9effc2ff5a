//! Sharded runs (`run --shard K/N`) and `merge`: the merged outputs are byte for byte those
//! of one plain run; merge refuses incomplete or foreign parts and can be repeated.

use std::path::{Path, PathBuf};

use beltrami::synthetic::Shape;

use crate::support::*;

const SPHERE: Shape = Shape::Sphere {
    centre: [0.0, 0.0, 0.0],
    radius: 1.0,
};

/// Four jobs over one small synthetic set (scans in `dir`), written as
/// `dir/<tree>/batch.yaml` with outputs under `dir/<tree>/out`: different parameters,
/// a per-scan-only job, an ASCII job and one writing a poses config.
fn batch(dir: &Path, scans: &str, tree: &str) -> PathBuf {
    let root = dir.join(tree);
    std::fs::create_dir_all(&root).unwrap();
    let scans = scans.replace("path: view", "path: ../view");
    let mut yaml = String::from(
        "version: 1\nparams:\n  noise_sigma: 0.01\n  flow: { iterations: 2 }\njobs:\n",
    );
    for (name, params, denoise, output) in [
        (
            "j0",
            "",
            "",
            "merged: out/j0/denoised.ply, per_scan_dir: out/j0/scans",
        ),
        (
            "j1",
            "{ flow: { iterations: 1 } }",
            "[0, 2]",
            "per_scan_dir: out/j1",
        ),
        ("j2", "", "", "merged: out/j2.ply, ascii: true"),
        (
            "j3",
            "{ registration: rigid }",
            "",
            "merged: out/j3/denoised.ply, poses: out/j3/poses.yaml",
        ),
    ] {
        yaml.push_str(&format!("  - name: {name}\n"));
        if !params.is_empty() {
            yaml.push_str(&format!("    params: {params}\n"));
        }
        yaml.push_str(&format!("    scans:\n{scans}"));
        if !denoise.is_empty() {
            yaml.push_str(&format!("    denoise: {denoise}\n"));
        }
        yaml.push_str(&format!("    output: {{ {output} }}\n"));
    }
    let cfg = root.join("batch.yaml");
    std::fs::write(&cfg, yaml).unwrap();
    cfg
}

/// The `scans:` lines of the set's own config.
fn scan_lines(set: &SynthSet) -> String {
    let text = std::fs::read_to_string(&set.config).unwrap();
    text.lines()
        .filter(|l| l.trim_start().starts_with("- { path:"))
        .map(|l| format!("{l}\n"))
        .collect()
}

/// Every file under `dir` that is not a part or partial report, relative to `dir`.
fn final_files(dir: &Path) -> Vec<PathBuf> {
    files_under(dir)
        .into_iter()
        .filter(|p| !p.components().any(|c| c.as_os_str() == ".beltrami-parts"))
        .map(|p| p.strip_prefix(dir).unwrap().to_path_buf())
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

fn assert_same_tree(expected: &Path, got: &Path) {
    let a = final_files(expected);
    let b = final_files(got);
    assert_eq!(
        a,
        b,
        "{} and {} hold other files",
        expected.display(),
        got.display()
    );
    assert!(a.len() >= 8, "{a:?}");
    for f in &a {
        assert!(
            bytes(&expected.join(f)) == bytes(&got.join(f)),
            "{} differs",
            f.display()
        );
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn shards_then_merge_give_the_bytes_of_one_plain_run() {
    let set = synth_set(SPHERE, 0.01, 3, 30, 5, "");
    let scans = scan_lines(&set);
    let dir = set.dir.path();
    let plain = batch(dir, &scans, "plain");
    ok(&["run", s(&plain), "--quiet", "--threads", "2"]);
    let plain_out = dir.join("plain/out");
    for n in 1..=5 {
        let cfg = batch(dir, &scans, &format!("n{n}"));
        for k in 1..=n {
            let shard = format!("{k}/{n}");
            ok(&["run", s(&cfg), "--shard", &shard, "--quiet"]);
        }
        let out = cfg.parent().unwrap().join("out");
        // A sharded run writes no final output.
        assert!(final_files(&out).is_empty(), "{:?}", final_files(&out));
        let report = cfg.parent().unwrap().join("report.json");
        ok(&["merge", s(&cfg), "--report", s(&report), "--quiet"]);
        assert_same_tree(&plain_out, &out);
        // The final report is a run report: `--skip-existing` skips every job.
        let again = cfg.parent().unwrap().join("again.json");
        std::fs::copy(&report, &again).unwrap();
        ok(&[
            "run",
            s(&cfg),
            "--report",
            s(&again),
            "--skip-existing",
            "--quiet",
        ]);
        let json: serde_json::Value = serde_json::from_slice(&bytes(&again)).unwrap();
        let statuses: Vec<&str> = json["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j["status"].as_str().unwrap())
            .collect();
        assert_eq!(statuses, ["skipped"; 4], "n = {n}");
    }
}

#[test]
fn merge_refuses_missing_or_foreign_units_and_can_be_repeated() {
    let set = synth_set(SPHERE, 0.01, 3, 30, 6, "");
    let scans = scan_lines(&set);
    let dir = set.dir.path();
    let cfg = batch(dir, &scans, "t");
    let out = dir.join("t/out");
    ok(&["run", s(&cfg), "--shard", "1/3", "--quiet"]);
    ok(&["run", s(&cfg), "--shard", "3/3", "--quiet"]);
    // Unit 1 (job j1) is missing: nothing is written, and the message names it.
    let report = dir.join("t/report.json");
    let refused = beltrami(&["merge", s(&cfg), "--report", s(&report)]);
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    let msg = stderr(&refused);
    assert!(msg.contains("1 of 4 work units"), "{msg}");
    assert!(
        msg.contains("unit 1 (job 'j1'): no partial report"),
        "{msg}"
    );
    assert!(!msg.contains("'j0'") && !msg.contains("'j3'"), "{msg}");
    assert!(final_files(&out).is_empty(), "{:?}", final_files(&out));
    assert!(!report.exists());
    // Rerun the missing shard alone; then merge, twice: the same bytes.
    ok(&["run", s(&cfg), "--shard", "2/3", "--quiet"]);
    ok(&["merge", s(&cfg), "--report", s(&report), "--quiet"]);
    let first: Vec<(PathBuf, Vec<u8>)> = final_files(&out)
        .into_iter()
        .map(|f| (f.clone(), bytes(&out.join(&f))))
        .collect();
    let jobs =
        |p: &Path| serde_json::from_slice::<serde_json::Value>(&bytes(p)).unwrap()["jobs"].clone();
    let first_jobs = jobs(&report);
    ok(&["merge", s(&cfg), "--report", s(&report), "--quiet"]);
    let second: Vec<(PathBuf, Vec<u8>)> = final_files(&out)
        .into_iter()
        .map(|f| (f.clone(), bytes(&out.join(&f))))
        .collect();
    assert!(first == second, "a second merge changed the outputs");
    assert_eq!(first_jobs, jobs(&report));
    assert_eq!(first_jobs[2]["outputs"][0]["path"], s(&out.join("j2.ply")));
    // Parts from another config: change job j3's parameters and merge refuses j3 alone.
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replace("registration: rigid", "registration: off"),
    )
    .unwrap();
    let refused = beltrami(&["merge", s(&cfg)]);
    assert_eq!(refused.status.code(), Some(1));
    let msg = stderr(&refused);
    assert!(msg.contains("unit 3 (job 'j3')"), "{msg}");
    assert!(msg.contains("different config"), "{msg}");
    assert!(msg.contains("1 of 4 work units"), "{msg}");
    assert!(
        first
            == final_files(&out)
                .into_iter()
                .map(|f| (f.clone(), bytes(&out.join(&f))))
                .collect::<Vec<_>>()
    );
    // A part changed after its partial report: refused.
    std::fs::write(&cfg, text).unwrap();
    let part = out
        .join("j2.ply")
        .parent()
        .unwrap()
        .join(".beltrami-parts/j2.ply");
    let mut changed = bytes(&part);
    changed.push(b'\n');
    std::fs::write(&part, changed).unwrap();
    let refused = beltrami(&["merge", s(&cfg)]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(
        stderr(&refused).contains("unit 2 (job 'j2')"),
        "{}",
        stderr(&refused)
    );
}

#[test]
fn bad_shard_values_are_refused_clearly() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 7, "");
    for (value, fragment) in [
        ("0/3", "K counts from 1"),
        ("4/3", "K must not exceed N"),
        ("a/b", "expected K/N"),
        ("1/0", "N (the number of shards) must be at least 1"),
        ("2", "expected K/N"),
    ] {
        let out = beltrami(&["run", s(&set.config), "--shard", value]);
        assert_eq!(out.status.code(), Some(2), "{value}");
        let msg = stderr(&out);
        assert!(
            msg.contains(fragment) && msg.contains("--shard"),
            "{value}: {msg}"
        );
    }
    assert!(!set.dir.path().join("out").exists());
}

#[test]
fn a_failed_unit_blocks_the_merge_until_it_is_rerun_alone() {
    let set = synth_set(SPHERE, 0.01, 3, 20, 8, "");
    let scans = scan_lines(&set);
    let dir = set.dir.path();
    let cfg = batch(dir, &scans, "f");
    // Job j1 reads a scan that is not there yet: its unit fails in its shard.
    let text = std::fs::read_to_string(&cfg).unwrap();
    let (head, tail) = text.split_once("  - name: j1").unwrap();
    let tail = tail.replacen("path: ../view0.ply", "path: ../late.ply", 1);
    std::fs::write(&cfg, format!("{head}  - name: j1{tail}")).unwrap();
    let failed = beltrami(&["run", s(&cfg), "--shard", "1/1", "--quiet"]);
    assert_eq!(failed.status.code(), Some(1), "{}", stderr(&failed));
    let refused = beltrami(&["merge", s(&cfg)]);
    assert_eq!(refused.status.code(), Some(1));
    let msg = stderr(&refused);
    assert!(msg.contains("1 of 4 work units"), "{msg}");
    assert!(
        msg.contains("unit 1 (job 'j1'): its last shard run (1/1) failed"),
        "{msg}"
    );
    assert!(msg.contains("late.ply"), "{msg}");
    assert!(final_files(&dir.join("f/out")).is_empty());
    // Provide the scan and rerun only the shard that holds unit 1 (of any N: 2/3 here).
    std::fs::copy(dir.join("view0.ply"), dir.join("late.ply")).unwrap();
    let rerun = ok(&["run", s(&cfg), "--shard", "2/3"]);
    assert!(
        stderr(&rerun).contains("shard 2/3: 1 of 4 work units: jobs 'j1'"),
        "{}",
        stderr(&rerun)
    );
    ok(&["merge", s(&cfg), "--quiet"]);
    assert!(dir.join("f/out/j1/view2.ply").is_file());
}
