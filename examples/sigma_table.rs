//! Accuracy of `noise_sigma: auto` on synthetic scan sets with known σ (docs/sigma.md).
//!
//! ```text
//! cargo run --release --example sigma_table              # the table of docs/sigma.md
//! cargo run --release --example sigma_table -- sweep     # sensitivity to k and the incidence gate
//! cargo run --release --example sigma_table -- views     # merged clouds, wrong sensor positions
//! cargo run --release --example sigma_table -- outliers  # 1 % and 5 % outliers
//! cargo run --release --example sigma_table -- real      # the bundled Stanford bunny scans
//! cargo run --release --example sigma_table -- time      # the estimate on about 400 k points
//! ```
//!
//! Every set is made with `beltrami::synth` (depth noise along the rays, σ relative to the
//! mesh's bounding radius) and run through `pipeline::denoise` with `flow.iterations = 0`
//! and `noise_sigma = auto`; the report's `sigma` is the estimate. For comparison the
//! previous estimator (residuals along the PCA normal, `noise::normal_sigma`) and that
//! estimator divided by `|cos θ|` (ray against PCA normal, points with `cos θ ≥ 0.5`) run
//! on the same points.

use std::path::Path;
use std::time::Instant;

use beltrami::frame::LocalFrame;
use beltrami::io::ply::{read_ply, ReadOptions};
use beltrami::mesh::Mesh;
use beltrami::neighborhood::ScanIndex;
use beltrami::noise;
use beltrami::normals::CovarianceAccumulator;
use beltrami::params::{NoiseSigma, Params};
use beltrami::pipeline::{denoise, ScanInput, Silent};
use beltrami::quadric;
use beltrami::synth::{generate, Sigma, SynthSet, SynthSpec, Views};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Points per scan the comparison estimators sample (as the pipeline does).
const SAMPLES: usize = 20_000;

fn mesh(name: &str) -> Mesh {
    if name == "bunny" {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bunny/bun_zipper.ply");
        let cloud = read_ply(&path, &ReadOptions { want_faces: true }).expect("bunny mesh");
        Mesh::from_ply(&cloud).expect("bunny faces")
    } else {
        Mesh::builtin(name).expect("built-in mesh")
    }
}

fn ring(count: usize) -> Views {
    Views::Ring {
        count,
        elevation_deg: 20.0,
        distance: None,
    }
}

fn make_set(shape: &str, views: Views, percent: f64) -> SynthSet {
    make_set_with(shape, views, percent, 0.0)
}

fn make_set_with(shape: &str, views: Views, percent: f64, outliers: f64) -> SynthSet {
    let spec = SynthSpec {
        outlier_fraction: outliers,
        views,
        rays: (150, 150),
        sigma: Sigma::Relative(percent / 100.0),
        seed: 1,
        mesh_name: shape.to_string(),
        ..SynthSpec::default()
    };
    generate(mesh(shape), &spec).expect("synthetic set")
}

/// World-frame points and sensor position of every scan.
fn world_scans(set: &SynthSet) -> Vec<(Vec<[f64; 3]>, [f64; 3])> {
    set.scans
        .iter()
        .map(|s| {
            let pts = s
                .points
                .iter()
                .map(|p| s.true_pose.apply(&Vector3::from(*p)).into())
                .collect();
            (pts, s.true_pose.translation.into())
        })
        .collect()
}

/// The previous estimator (pooled over the scans).
fn old_sigma(scans: &[(Vec<[f64; 3]>, [f64; 3])], k: usize) -> f64 {
    let mut pooled = Vec::new();
    for (pts, _) in scans {
        let index = ScanIndex::build(pts).expect("index");
        let sample: Vec<usize> = noise::sample_indices(pts.len(), SAMPLES).collect();
        let r: Vec<Option<f64>> = sample
            .par_iter()
            .map_init(noise::ResidualScratch::default, |s, &i| {
                noise::normal_residual(&index, pts, i, k, s)
            })
            .collect();
        pooled.extend(r.into_iter().flatten());
    }
    noise::normal_sigma(&mut pooled, k).unwrap_or(f64::NAN)
}

/// The previous residual divided by `|cos θ|` (ray against the PCA normal), `cos θ ≥ 0.5`.
fn cos_corrected_sigma(scans: &[(Vec<[f64; 3]>, [f64; 3])], k: usize) -> f64 {
    let mut pooled = Vec::new();
    for (pts, sensor) in scans {
        let index = ScanIndex::build(pts).expect("index");
        let sample: Vec<usize> = noise::sample_indices(pts.len(), SAMPLES).collect();
        let r: Vec<Option<f64>> = sample
            .par_iter()
            .map_init(Vec::new, |found, &i| {
                let p = Vector3::from(pts[i]);
                found.clear();
                index.nearest(&pts[i], k, found);
                let mut acc = CovarianceAccumulator::new(p);
                for &(j, _) in found.iter() {
                    acc.add(&Vector3::from(pts[j as usize]));
                }
                let normal = acc.pca_normal(&Vector3::z())?.normal;
                let cos = (p - Vector3::from(*sensor)).normalize().dot(&normal).abs();
                if cos < 0.5 {
                    return None;
                }
                let frame = LocalFrame::from_normal(p, normal);
                let (mut xs, mut ys, mut hs, mut r2) = (vec![], vec![], vec![], 0.0f64);
                for &(j, d2) in found.iter().filter(|f| f.0 as usize != i) {
                    let (x, y, h) = frame.to_local(&Vector3::from(pts[j as usize]));
                    xs.push(x);
                    ys.push(y);
                    hs.push(h);
                    r2 = r2.max(d2);
                }
                quadric::centre_height(&xs, &ys, &hs, r2.sqrt()).map(|h| h / cos)
            })
            .collect();
        pooled.extend(r.into_iter().flatten());
    }
    noise::normal_sigma(&mut pooled, k).unwrap_or(f64::NAN)
}

/// The estimate through the pipeline: (σ, smallest and largest per-scan σ, seconds).
fn auto_sigma(scans: &[(Vec<[f64; 3]>, [f64; 3])]) -> (f64, f64, f64, f64) {
    let inputs: Vec<ScanInput> = scans
        .iter()
        .map(|(points, sensor)| ScanInput {
            name: "scan",
            points,
            sensor: *sensor,
            rotation: beltrami::pipeline::IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        })
        .collect();
    let mut params = Params::default();
    params.noise_sigma = NoiseSigma::Auto;
    params.flow.iterations = 0;
    let out = denoise(&inputs, &[0], &params, &Silent).expect("denoise");
    let per: Vec<f64> = out
        .report
        .sigma_per_scan
        .iter()
        .flatten()
        .copied()
        .collect();
    let lo = per.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = per.iter().copied().fold(0.0, f64::max);
    (out.report.sigma, lo, hi, out.report.timings.sigma_s)
}

fn cells() -> Vec<(&'static str, &'static str, Views, f64)> {
    let mut cells = Vec::new();
    for shape in ["sphere", "cube", "bunny"] {
        for percent in [0.25, 0.5, 1.0, 2.0, 3.0] {
            cells.push((shape, "ring 6", ring(6), percent));
        }
    }
    for shape in ["sphere", "cube", "bunny"] {
        cells.push((shape, "turntable 12", Views::turntable(12), 1.0));
    }
    cells
}

fn table() {
    let k = noise::residual_neighbors(Params::default().neighbors.k_min);
    println!(
        "| mesh | views | points | σ true (% r) | σ true | before: σ̂ (ratio) | ÷ cos θ: σ̂ (ratio) \
         | after: σ̂ (ratio) | after, per scan (ratio) | estimate time |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let (mut worst_old, mut worst_new) = (0.0f64, 0.0f64);
    for (shape, views_name, views, percent) in cells() {
        let set = make_set(shape, views, percent);
        let truth = set.sigma_abs;
        let scans = world_scans(&set);
        let old = old_sigma(&scans, k);
        let cos = cos_corrected_sigma(&scans, k);
        let (new, lo, hi, secs) = auto_sigma(&scans);
        worst_old = worst_old.max((old / truth - 1.0).abs());
        worst_new = worst_new.max((new / truth - 1.0).abs());
        println!(
            "| {shape} | {views_name} | {} | {percent} | {truth:.3e} | {old:.3e} ({:.2}) \
             | {cos:.3e} ({:.2}) | {new:.3e} (**{:.3}**) | {:.2}–{:.2} | {:.0} ms |",
            set.total_points(),
            old / truth,
            cos / truth,
            new / truth,
            lo / truth,
            hi / truth,
            secs * 1e3
        );
    }
    println!(
        "\nLargest error: before {:.1} %, after {:.1} %.",
        100.0 * worst_old,
        100.0 * worst_new
    );
}

/// Sensitivity of the ray-space estimate to the neighbour count and the incidence gate.
fn sweep() {
    let ks = [16, 24, 32, 48];
    let gates = [0.0, 0.5, 0.6, noise::GRAZING_COS, 0.8];
    print!("| mesh | σ % | k |");
    for g in gates {
        print!(" cos θ ≥ {g:.2} |");
    }
    println!();
    println!("|---|---:|---:|{}", "---:|".repeat(gates.len()));
    for shape in ["sphere", "cube", "bunny"] {
        for percent in [0.25, 1.0, 3.0] {
            let set = make_set(shape, ring(6), percent);
            let scans = world_scans(&set);
            for k in ks {
                let mut all = Vec::new();
                for (pts, sensor) in &scans {
                    let view = noise::RayView::new(pts, *sensor).expect("ray view");
                    let sample: Vec<usize> = noise::sample_indices(pts.len(), SAMPLES).collect();
                    let r: Vec<Option<noise::RayResidual>> = sample
                        .par_iter()
                        .map_init(noise::ResidualScratch::default, |s, &i| {
                            view.residual(i, k, s)
                        })
                        .collect();
                    all.extend(r.into_iter().flatten());
                }
                print!("| {shape} | {percent} | {k} |");
                for g in gates {
                    let mut v: Vec<f64> = all
                        .iter()
                        .filter(|r| r.cos >= g && !r.layered)
                        .map(noise::RayResidual::standardized)
                        .collect();
                    let s = noise::sigma_of(&mut v).unwrap_or(f64::NAN);
                    print!(" {:.3} |", s / set.sigma_abs);
                }
                println!();
            }
        }
    }
}

fn outliers() {
    println!("| mesh | σ % | 1 % outliers | 5 % outliers |");
    println!("|---|---:|---:|---:|");
    for shape in ["sphere", "cube", "bunny"] {
        for percent in [0.25, 1.0, 3.0] {
            let ratios: Vec<String> = [0.01, 0.05]
                .into_iter()
                .map(|frac| {
                    let set = make_set_with(shape, ring(6), percent, frac);
                    let (new, _, _, _) = auto_sigma(&world_scans(&set));
                    format!("{:.3}", new / set.sigma_abs)
                })
                .collect();
            println!("| {shape} | {percent} | {} |", ratios.join(" | "));
        }
    }
}

/// The bundled Stanford bunny scans (σ unknown): previous and new estimate per scan.
fn real() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bunny");
    let conf = beltrami::io::conf::read_conf(&dir.join("bun.conf")).expect("bun.conf");
    let k = noise::residual_neighbors(Params::default().neighbors.k_min);
    let scans: Vec<(String, Vec<[f64; 3]>, [f64; 3])> = conf
        .iter()
        .map(|e| {
            let cloud =
                read_ply(&dir.join(&e.file), &ReadOptions { want_faces: false }).expect("scan");
            let pts = cloud
                .positions
                .iter()
                .map(|p| e.pose.apply(&Vector3::from(*p)).into())
                .collect();
            (e.file.clone(), pts, e.pose.translation.into())
        })
        .collect();
    let pairs: Vec<(Vec<[f64; 3]>, [f64; 3])> =
        scans.iter().map(|(_, p, s)| (p.clone(), *s)).collect();
    let inputs: Vec<ScanInput> = scans
        .iter()
        .map(|(name, points, sensor)| ScanInput {
            name,
            points,
            sensor: *sensor,
            rotation: beltrami::pipeline::IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        })
        .collect();
    let mut params = Params::default();
    params.flow.iterations = 0;
    let out = denoise(&inputs, &[0], &params, &Silent).expect("denoise");
    println!("Layered neighbourhoods per scan, sensor at:\n");
    println!(
        "| sensor | {} |",
        conf.iter()
            .map(|e| e.file.as_str())
            .collect::<Vec<_>>()
            .join(" | ")
    );
    println!("|---|{}", "---:|".repeat(conf.len()));
    for (label, local) in [
        (
            "scan frame origin (the pose's translation)",
            [0.0, 0.0, 0.0],
        ),
        ("1 m along +z of the scan frame", [0.0, 0.0, 1.0]),
        ("1 m along −z of the scan frame", [0.0, 0.0, -1.0]),
    ] {
        let mut line = format!("| {label} |");
        for (e, (_, p, _)) in conf.iter().zip(&scans) {
            let sensor: [f64; 3] = e.pose.apply(&Vector3::from(local)).into();
            let (f, _) = layered_fraction(&[(p.clone(), sensor)]);
            line += &format!(" {:.1} % |", 100.0 * f);
        }
        println!("{line}");
    }
    println!("\nσ with the poses' translations as sensors (what the pipeline uses):\n");
    println!("| scan | points | before | after |");
    println!("|---|---:|---:|---:|");
    for (i, (name, pts, _)) in scans.iter().enumerate() {
        let old = old_sigma(&pairs[i..=i], k);
        let new = out.report.sigma_per_scan[i].unwrap_or(f64::NAN);
        println!("| {name} | {} | {old:.2e} | {new:.2e} |", pts.len());
    }
    println!(
        "| all | {} | {:.2e} | {:.2e} ({:.0} ms) |",
        pairs.iter().map(|p| p.0.len()).sum::<usize>(),
        old_sigma(&pairs, k),
        out.report.sigma,
        out.report.timings.sigma_s * 1e3
    );
}

fn layered_fraction(scans: &[(Vec<[f64; 3]>, [f64; 3])]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for (pts, sensor) in scans {
        let view = noise::RayView::new(pts, *sensor).expect("ray view");
        let sample: Vec<usize> = noise::sample_indices(pts.len(), SAMPLES).collect();
        let r: Vec<noise::RayResidual> = sample
            .par_iter()
            .map_init(noise::ResidualScratch::default, |s, &i| {
                view.residual(i, noise::RAY_NEIGHBORS, s)
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect();
        let f = r.iter().filter(|x| x.layered).count() as f64 / r.len().max(1) as f64;
        lo = lo.min(f);
        hi = hi.max(f);
    }
    (lo, hi)
}

/// Single views, merged clouds and the sensor at the object's centre: layered fraction,
/// previous and new estimate.
fn views() {
    let k = noise::residual_neighbors(Params::default().neighbors.k_min);
    println!("| mesh | σ % | case | layered neighbourhoods | before | after |");
    println!("|---|---:|---|---:|---:|---:|");
    for shape in ["sphere", "cube", "bunny"] {
        for percent in [0.25, 1.0, 3.0, 12.0] {
            let set = make_set(shape, ring(6), percent);
            let t = set.sigma_abs;
            let scans = world_scans(&set);
            let merged: Vec<[f64; 3]> = scans.iter().flat_map(|s| s.0.iter().copied()).collect();
            let centre: Vec<_> = scans
                .iter()
                .map(|(p, _)| (p.clone(), set.bounding_sphere.0))
                .collect();
            for (case, sc) in [
                ("single views", scans.clone()),
                ("sensor at centre", centre),
                ("one merged cloud", vec![(merged, scans[0].1)]),
            ] {
                let (lo, hi) = layered_fraction(&sc);
                let old = old_sigma(&sc, k);
                let (new, _, _, _) = auto_sigma(&sc);
                println!(
                    "| {shape} | {percent} | {case} | {:.1}–{:.1} % | {:.2} | {:.2} |",
                    100.0 * lo,
                    100.0 * hi,
                    old / t,
                    new / t
                );
            }
        }
    }
}

/// Time of the estimate on about 400 k points (sphere, 12-view turntable, 220 × 220 rays).
fn timing() {
    let spec = SynthSpec {
        views: Views::turntable(12),
        rays: (220, 220),
        sigma: Sigma::Relative(0.01),
        seed: 1,
        ..SynthSpec::default()
    };
    let set = generate(mesh("sphere"), &spec).expect("synthetic set");
    let scans = world_scans(&set);
    let k = noise::residual_neighbors(Params::default().neighbors.k_min);
    let clock = Instant::now();
    let old = old_sigma(&scans, k);
    let old_s = clock.elapsed().as_secs_f64();
    let mut best = f64::INFINITY;
    let mut new = 0.0;
    for _ in 0..3 {
        let (s, _, _, secs) = auto_sigma(&scans);
        best = best.min(secs);
        new = s;
    }
    println!(
        "{} points, {} threads: before {:.3} ({:.0} ms), after {:.3} ({:.0} ms, best of 3)",
        set.total_points(),
        rayon::current_num_threads(),
        old / set.sigma_abs,
        old_s * 1e3,
        new / set.sigma_abs,
        best * 1e3
    );
}

fn main() {
    let clock = Instant::now();
    match std::env::args().nth(1).as_deref() {
        Some("sweep") => sweep(),
        Some("outliers") => outliers(),
        Some("real") => real(),
        Some("views") => views(),
        Some("time") => timing(),
        _ => table(),
    }
    eprintln!("total {:.1} s", clock.elapsed().as_secs_f64());
}
