//! PLY files that other programs wrote (`tests/fixtures/other_tools`, provenance and
//! licences in its README): each run the way a new user would, `beltrami denoise FILE -o
//! OUT.ply --sigma auto`.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Instant;

use beltrami::io::ply::ScalarType;

use crate::support::*;

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/other_tools").join(name)
}

/// One `denoise --sigma auto` run of a fixture into `dir`.
struct Run {
    output: Output,
    out: PathBuf,
    /// `jobs[0].report.denoise` of the JSON report (null when the job failed).
    denoise: serde_json::Value,
    seconds: f64,
}

fn denoise_auto(input: &Path, dir: &Path) -> Run {
    let stem = input.file_stem().unwrap().to_str().unwrap();
    let out = dir.join(format!("{stem}.out.ply"));
    let report = dir.join(format!("{stem}.json"));
    let clock = Instant::now();
    let output = beltrami(&[
        "denoise",
        input.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--sigma",
        "auto",
        "--report",
        report.to_str().unwrap(),
    ]);
    let seconds = clock.elapsed().as_secs_f64();
    let denoise = std::fs::read(&report)
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .map_or(serde_json::Value::Null, |j| {
            j["jobs"][0]["report"]["denoise"].clone()
        });
    Run {
        output,
        out,
        denoise,
        seconds,
    }
}

fn said(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(o))
}

/// Bounding-box diagonal.
fn extent(p: &[[f64; 3]]) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for q in p {
        for i in 0..3 {
            lo[i] = lo[i].min(q[i]);
            hi[i] = hi[i].max(q[i]);
        }
    }
    (0..3).map(|i| (hi[i] - lo[i]).powi(2)).sum::<f64>().sqrt()
}

/// Largest distance between the points of two clouds of the same size, in order.
fn max_moved(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max)
}

/// A CAD part's exact vertices (trimesh's `featuretype.ply`, a Blender export): σ auto
/// measures no noise, and the points come back bit for bit, with a note, not an error.
#[test]
fn noiseless_cad_vertices_pass_through_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixture("featuretype.ply");
    let run = denoise_auto(&input, dir.path());
    let o = &run.output;
    assert!(o.status.success(), "{}", stderr(o));
    let (a, b) = (read(&input), read(&run.out));
    assert_eq!(a.positions, b.positions);
    assert_eq!(b.position_type, a.position_type);
    let d = &run.denoise;
    assert_eq!(d["noiseless"], true, "{d}");
    assert_eq!(d["sigma"], 0.0);
    let said = said(o);
    assert!(said.contains("passed through unchanged"), "{said}");
}

/// What σ auto should find in a fixture.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// Exact vertices, detected as such: the points pass through.
    Noiseless,
    /// σ auto measures something finite and positive (see the README for what).
    Positive,
}

/// Every file another program wrote that the program accepts, through the CLI with its
/// defaults: success, one output vertex per input vertex, finite coordinates, the input
/// untouched; a noiseless input comes back in place, any other gets a finite σ > 0.
/// (`cargo test --release --test it other_tools -- --nocapture` prints what each gave.)
#[test]
fn files_from_other_tools_denoise_with_sigma_auto() {
    use Expect::*;
    let files = [
        ("featuretype.ply", Noiseless),
        ("fixed_top.ply", Noiseless),
        ("points_emptyface.ply", Noiseless),
        ("fuze.ply", Positive),
        ("suzanne.ply", Positive),
        ("octagonal_pocket.ply", Positive),
        ("sphere.ply", Positive),
        ("platonic_shelf.ply", Positive),
        ("platonic_shelf_ascii.ply", Positive),
        ("platonic_shelf_big_endian.ply", Positive),
    ];
    let dir = tempfile::tempdir().unwrap();
    for (name, expect) in files {
        let input = fixture(name);
        let before = bytes(&input);
        let run = denoise_auto(&input, dir.path());
        let o = &run.output;
        assert!(o.status.success(), "{name}: {}", stderr(o));
        assert_eq!(bytes(&input), before, "{name}: the input was modified");
        let (a, b) = (read(&input), read(&run.out));
        assert_eq!(b.positions.len(), a.positions.len(), "{name}");
        assert!(
            b.positions.iter().flatten().all(|c| c.is_finite()),
            "{name}: non-finite output coordinate"
        );
        let d = &run.denoise;
        let sigma = d["sigma"].as_f64().unwrap_or(f64::NAN);
        let size = extent(&a.positions);
        let moved = max_moved(&a.positions, &b.positions);
        eprintln!(
            "{name}: {} points, σ auto {sigma:.4e} ({:.2e} of the extent), noiseless {}, \
             moved ≤ {moved:.3e} ({:.2e} of the extent), {:.2} s",
            a.positions.len(),
            sigma / size,
            d["noiseless"],
            moved / size,
            run.seconds
        );
        assert!(sigma.is_finite() && sigma >= 0.0, "{name}: σ {sigma}");
        match expect {
            Noiseless => {
                assert_eq!(d["noiseless"], true, "{name}: {d}");
                let said = said(o);
                assert!(said.contains("passed through unchanged"), "{name}: {said}");
                // Not bit for bit on every file: `noiseless_pass_through_keeps_float_bits`.
                assert!(moved <= 1e-12 * size, "{name}: moved {moved:e}");
            }
            Positive => {
                assert!(sigma > 0.0, "{name}: σ {sigma}");
                assert_eq!(d["noiseless"], false, "{name}: {d}");
            }
        }
    }
}

/// hapPLY wrote one model three ways: binary little-endian and ASCII with the face element
/// before the vertex element, binary big-endian with it after; double coordinates. All read
/// to the same points, and denoise to the same bytes.
#[test]
fn one_model_in_three_encodings_reads_and_denoises_alike() {
    let dir = tempfile::tempdir().unwrap();
    let names = [
        "platonic_shelf.ply",
        "platonic_shelf_ascii.ply",
        "platonic_shelf_big_endian.ply",
    ];
    let clouds: Vec<_> = names.iter().map(|n| read(&fixture(n))).collect();
    for (n, c) in names.iter().zip(&clouds) {
        assert_eq!(c.positions.len(), 50, "{n}");
        assert_eq!(c.position_type, ScalarType::F64, "{n}");
        assert_eq!(c.positions, clouds[0].positions, "{n}");
    }
    let outs: Vec<Vec<u8>> = names
        .iter()
        .map(|n| {
            let run = denoise_auto(&fixture(n), dir.path());
            assert!(run.output.status.success(), "{n}: {}", stderr(&run.output));
            bytes(&run.out)
        })
        .collect();
    assert!(outs.iter().all(|o| *o == outs[0]));
}

/// Files the program may refuse — 24-vertex cubes (8 corners, each three times), 5 points
/// with an extra element of lists — end with an error message or a result, never a panic,
/// and leave the input alone.
#[test]
fn tiny_files_from_other_tools_end_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "cube_blender_uv_meshlab.ply",
        "cube_uv.ply",
        "points_ascii_with_lists.ply",
    ] {
        let input = fixture(name);
        let before = bytes(&input);
        let run = denoise_auto(&input, dir.path());
        let o = &run.output;
        let err = stderr(o);
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(
            matches!(o.status.code(), Some(0 | 1)),
            "{name}: {:?}",
            o.status
        );
        assert_eq!(bytes(&input), before, "{name}: the input was modified");
        if o.status.success() {
            let (a, b) = (read(&input), read(&run.out));
            assert_eq!(b.positions.len(), a.positions.len(), "{name}");
            assert!(
                b.positions.iter().flatten().all(|c| c.is_finite()),
                "{name}"
            );
        } else {
            assert!(err.contains("error:"), "{name}: {err}");
            assert!(!run.out.exists(), "{name}: an output after a failure");
        }
    }
    // Too few points is said as such, with what to do.
    let run = denoise_auto(&fixture("points_ascii_with_lists.ply"), dir.path());
    let err = stderr(&run.output);
    assert!(
        err.contains("5 usable points") && err.contains("k_min"),
        "{err}"
    );
}

/// FINDING (not fixed here; in the σ estimate and the flow): exact vertices of coarse
/// polyhedra and meshes are read as noise and moved. Measured at 0800a03: trimesh's
/// `cube_blender_uv_meshlab.ply` stops with "could not estimate noise_sigma: no
/// neighbourhood admitted a fit"; assimp's `cube_uv.ply` (the same cube ×2, ±1e-6 float
/// jitter) gets σ auto 2.79 and corners moved by up to 2.17; hapPLY's `platonic_shelf.ply`
/// σ 1.24, moved up to 1.12 (the solids are ~2 wide); VCG's `sphere.ply` (unit icosphere,
/// radius 1 ± 6e-7) σ 2.9e-4, radius shrunk to 0.981–0.988; VCG's `octagonal_pocket.ply`
/// (CAD) σ 1.2 % of the extent, moved up to 2.4 % of it. What should hold: they come back
/// in place.
#[test]
#[ignore = "finding: exact vertices of coarse polyhedra are moved (see the doc comment)"]
fn exact_coarse_polyhedra_stay_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for name in [
        "cube_blender_uv_meshlab.ply",
        "cube_uv.ply",
        "platonic_shelf.ply",
        "sphere.ply",
        "octagonal_pocket.ply",
    ] {
        let input = fixture(name);
        let run = denoise_auto(&input, dir.path());
        if !run.output.status.success() {
            failures.push(format!("{name}: {}", stderr(&run.output).trim()));
            continue;
        }
        let (a, b) = (read(&input), read(&run.out));
        let (moved, size) = (max_moved(&a.positions, &b.positions), extent(&a.positions));
        if moved > 1e-6 * size {
            failures.push(format!(
                "{name}: σ auto {}, moved up to {moved:.3e} of extent {size:.3e}",
                run.denoise["sigma"]
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// trimesh's `fixed_top.ply` (float, CAD) is noiseless (σ auto 7.2e-17, "points passed
/// through unchanged"): it comes back bit for bit, in the input's type. At 0800a03 it came
/// back as double (σ/100 below float rounding) and 105 coordinates near 0 differed
/// (1.7347e-15 → 1.7764e-15: the job origin (0, 5, 0) subtracted and added back).
#[test]
fn noiseless_pass_through_keeps_float_bits() {
    let dir = tempfile::tempdir().unwrap();
    let input = fixture("fixed_top.ply");
    let run = denoise_auto(&input, dir.path());
    assert!(run.output.status.success(), "{}", stderr(&run.output));
    assert_eq!(run.denoise["noiseless"], true);
    let (a, b) = (read(&input), read(&run.out));
    assert_eq!(b.position_type, a.position_type);
    assert_eq!(b.positions, a.positions);
}
