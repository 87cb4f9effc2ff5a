//! End-to-end benchmark (docs/performance.md): makes 4-scan synthetic sets of the CAD part
//! with `beltrami synth` at the requested total sizes, runs each with `beltrami run` (10
//! iterations, defaults) at each thread count, and prints per-phase seconds, point-iterations
//! per second, peak resident memory (the OS's `VmHWM`, from the run report) and bytes per
//! point as a markdown table. Optionally the bundled bunny job too.
//!
//! ```text
//! scripts/bench.sh                          # 100k and 1M points, 1 and 2 threads
//! scripts/bench.sh --sizes 10m --threads 2  # the 10 M-point set
//! scripts/bench.sh --bunny --sizes none
//! ```
//!
//! Density is held fixed across sizes: σ = 1 % of the bounding radius at 100 k points and
//! scales with the sample spacing (σ ∝ 1/√N), so every size has the same neighbourhoods
//! (R = 5σ ≈ the same number of sample spacings) and the per-point work is comparable.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::Value;

const USAGE: &str = "\
bench_e2e: end-to-end timing of `beltrami run` on synthetic 4-scan sets.
  --sizes LIST    total points, e.g. 100k,1m,10m, or none (default 100k,1m)
  --threads LIST  thread counts (default 1,2)
  --bunny         also time configs/bunny.yaml
  --config FILE   also time this config (repeatable; its first job is reported)
  --normals M     pca or robust: run every set with normals.method M (default: the config's)
  --work DIR      where sets and outputs go (default target/bench)
  --bin FILE      the beltrami binary (default target/release/beltrami)";

/// Fraction of a 4-view ring's rays that hit the CAD part (measured: 51,176 of 4·200²).
const HIT_FRACTION: f64 = 0.32;

fn main() -> Result<()> {
    let mut sizes = vec![100_000usize, 1_000_000];
    let mut threads = vec![1usize, 2];
    let mut bunny = false;
    let mut configs: Vec<PathBuf> = Vec::new();
    let mut normals: Option<String> = None;
    let mut work = PathBuf::from("target/bench");
    let mut bin = PathBuf::from("target/release/beltrami");
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--sizes" => {
                let v = value()?;
                sizes = if v == "none" {
                    Vec::new()
                } else {
                    v.split(',').map(parse_size).collect::<Result<_>>()?
                };
            }
            "--threads" => {
                threads = value()?
                    .split(',')
                    .map(|t| t.parse().context("--threads: numbers"))
                    .collect::<Result<_>>()?
            }
            "--bunny" => bunny = true,
            "--config" => configs.push(value()?.into()),
            "--normals" => normals = Some(value()?),
            "--work" => work = value()?.into(),
            "--bin" => bin = value()?.into(),
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            other => bail!("unknown argument {other}\n{USAGE}"),
        }
    }
    if !bin.exists() {
        bail!(
            "{}: no such binary (cargo build --release first)",
            bin.display()
        );
    }
    std::fs::create_dir_all(&work)?;
    println!("| set | points | threads | load s | trees+σ+scales s | lists s | iterations s | write s | total s | point-iterations/s | speed-up | peak RSS MiB | RSS B/point | lists B/point |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &n in &sizes {
        let dir = work.join(format!("cad4-{}", label(n)));
        let config = dir.join("set.yaml");
        if !config.exists() {
            let rays = (n as f64 / (4.0 * HIT_FRACTION)).sqrt().ceil() as usize;
            let noise = format!("{}%", 1.0 * (100_000.0 / n as f64).sqrt());
            let t = Instant::now();
            let st = Command::new(&bin)
                .args(["synth", "--shape", "cad", "--views", "4", "--seed", "1"])
                .args(["--rays", &rays.to_string(), "--noise", &noise, "-o"])
                .arg(&dir)
                .output()?;
            if !st.status.success() {
                bail!("synth failed: {}", String::from_utf8_lossy(&st.stderr));
            }
            eprintln!(
                "synth {} ({rays} rays, noise {noise}): {:.1} s",
                dir.display(),
                t.elapsed().as_secs_f64()
            );
        }
        let config = with_normals(&config, normals.as_deref())?;
        let name = format!("cad, 4 views, {}", label(n));
        bench(&bin, &config, &name, &threads, &dir)?;
    }
    if bunny {
        configs.insert(0, "configs/bunny.yaml".into());
    }
    for c in &configs {
        let name = c
            .file_stem()
            .map_or("config".into(), |s| s.to_string_lossy().to_string());
        let variant = with_normals(c, normals.as_deref())?;
        let result = bench(&bin, &variant, &name, &threads, &work.join(&name));
        if variant != *c {
            std::fs::remove_file(&variant)?;
        }
        result?;
    }
    Ok(())
}

/// A copy of `config` (beside it, so its relative paths still hold) whose top-level
/// `params:` also sets `normals.method`, or `config` itself.
fn with_normals(config: &Path, method: Option<&str>) -> Result<PathBuf> {
    let Some(m) = method else {
        return Ok(config.to_path_buf());
    };
    let text = std::fs::read_to_string(config)?;
    if !text.lines().any(|l| l == "params:") {
        bail!(
            "{}: no top-level `params:` line to extend",
            config.display()
        );
    }
    let out = text.replacen(
        "\nparams:\n",
        &format!("\nparams:\n  normals: {{ method: {m} }}\n"),
        1,
    );
    let stem = config.file_stem().unwrap_or_default().to_string_lossy();
    let path = config.with_file_name(format!(".{stem}-normals-{m}.yaml"));
    std::fs::write(&path, out)?;
    Ok(path)
}

fn bench(bin: &Path, config: &Path, name: &str, threads: &[usize], dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut base = None;
    for &t in threads {
        let report = dir.join(format!("report-t{t}.json"));
        let clock = Instant::now();
        let st = Command::new(bin)
            .arg("run")
            .arg(config)
            .args(["--threads", &t.to_string(), "-q", "--report"])
            .arg(&report)
            .output()?;
        let wall = clock.elapsed().as_secs_f64();
        if !st.status.success() {
            bail!("run failed: {}", String::from_utf8_lossy(&st.stderr));
        }
        let r: Value = serde_json::from_str(&std::fs::read_to_string(&report)?)?;
        let j = &r["jobs"][0]["report"];
        let d = &j["denoise"];
        let tm = &d["timings"];
        let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
        let points = f(&j["target_points"]);
        let iters = d["iterations"].as_array().map_or(0, |a| a.len()) as f64;
        let it_s = f(&tm["iterations_s"]);
        let rate = points * iters / it_s;
        let speedup = match base {
            None => {
                base = Some(it_s);
                1.0
            }
            Some(b) => b / it_s,
        };
        let rss = f(&r["peak_rss_bytes"]);
        println!(
            "| {name} | {points:.0} | {t} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {wall:.2} | {rate:.0} | {speedup:.2}× | {:.0} | {:.0} | {:.0} |",
            f(&j["load_s"]),
            f(&tm["trees_s"]) + f(&tm["sigma_s"]) + f(&tm["scales_s"]),
            f(&tm["neighbors_s"]),
            it_s,
            f(&j["write_s"]),
            rss / (1 << 20) as f64,
            rss / points,
            f(&d["neighbor_bytes"]) / points,
        );
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<usize> {
    let s = s.trim().to_ascii_lowercase();
    let (num, mul) = if let Some(n) = s.strip_suffix('m') {
        (n, 1_000_000.0)
    } else if let Some(n) = s.strip_suffix('k') {
        (n, 1_000.0)
    } else {
        (s.as_str(), 1.0)
    };
    let v: f64 = num.parse().with_context(|| format!("size {s}"))?;
    Ok((v * mul) as usize)
}

fn label(n: usize) -> String {
    if n >= 1_000_000 && n.is_multiple_of(1_000_000) {
        format!("{}M", n / 1_000_000)
    } else if n >= 1000 && n.is_multiple_of(1000) {
        format!("{}k", n / 1000)
    } else {
        n.to_string()
    }
}
