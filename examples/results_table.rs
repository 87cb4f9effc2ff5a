//! The results table (`docs/results.md`): synthetic scan sets of known meshes, denoised by
//! every method, measured against the mesh; optionally the real Stanford bunny scans
//! against `bun_zipper.ply`.
//!
//! ```text
//! cargo run --release --example results_table -- --quick
//! cargo run --release --example results_table -- --out docs/results.md
//! cargo run --release --example results_table -- --shapes cad --noise 1 --set flow.beta=3
//! ```
//!
//! Everything runs in this process through the library: `synth::generate` makes a scan
//! set in memory, the scans go to the world frame with their *written* poses (what a
//! user's config would hold), each method runs, and `eval::evaluate` compares its result
//! with the mesh. `--help` lists the flags.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use nalgebra::Vector3;
use rayon::prelude::*;

use beltrami::eval::{evaluate, EvalOptions, EvalReport, GroundTruth};
use beltrami::io::conf::read_conf;
use beltrami::io::ply::{read_ply, ReadOptions};
use beltrami::mesh::{Mesh, MeshIndex};
use beltrami::neighborhood::ScanIndex;
use beltrami::normals::CovarianceAccumulator;
use beltrami::params::{
    ConsensusHeights, Interpolation, MoveDirection, NoiseSigma, NormalMethod, OwnHeight, Params,
    UpdateMode,
};
use beltrami::pipeline::{denoise, ScanInput, Silent};
use beltrami::synth::{generate, Sigma, SynthSet, SynthSpec, Views};

/// Elevation of the `ringN` sensors above the object's equator, degrees.
const RING_ELEVATION_DEG: f64 = 20.0;
/// Default rays per side per sensor (a 5-view ring gives 30–50 k points on most shapes).
const DEFAULT_RAYS: usize = 120;
/// Rays per side with `--quick`.
const QUICK_RAYS: usize = 90;
/// `--misreg small`: largest rotation of a written pose, degrees.
const SMALL_MISREG_DEG: f64 = 0.05;
/// `--misreg small`: largest translation of a written pose, fraction of the bounding radius.
const SMALL_MISREG_FRACTION: f64 = 0.0005;
/// Near-edge selection radius, in sample spacings of the set.
const EDGE_SPACINGS: f64 = 3.0;
/// Markers around the hand-written intro that a rerun keeps.
const INTRO_BEGIN: &str = "<!-- intro: hand-written, kept when the file is regenerated -->";
const INTRO_END: &str = "<!-- /intro -->";
/// Markers around the hand-written appendix (other measured tables, each with the command
/// that made it) that a rerun keeps at the end.
const APPENDIX_BEGIN: &str = "<!-- appendix: hand-written, kept when the file is regenerated -->";
const APPENDIX_END: &str = "<!-- /appendix -->";

const USAGE: &str = "\
results_table: denoise synthetic scan sets (and the real bunny) with every method, measure
against the ground truth, print a markdown table.

  --shapes LIST     sphere,torus,cube,cad,bunny (default all)
  --noise LIST      depth noise σ in % of the bounding radius (default 0.5,1,2)
  --views LIST      ringN (N sensors on a ring, 20° up) and turntableN (two rings, +20° and
                    -15°, interleaved) (default ring5,turntable12)
  --misreg LIST     none,small (small: written poses off by up to 0.05° and 0.05 % of the
                    radius) (default none,small)
  --methods LIST    noisy,alone,merged,own,consensus,pca (default all; noisy is always shown)
  --rays N          rays per side per sensor (default 120; 90 with --quick)
  --sigma MODE      true (noise_sigma = the true σ, default) or auto
  --set KEY=VALUE   override a parameter of every Beltrami method (repeatable); keys:
                    flow.{beta,dt,iterations,update,consensus_heights,own_height,fidelity,tol,
                    direction},
                    neighbors.{k_min,k_max,radius_sigmas}, grid.{size,window,interpolation},
                    normals.{method,inliers_only,subsets,threshold,seed}
  --all-rows        mis-registration rows at every noise level (default: `small` only at
                    the first noise level, 1 %; the full product took 46 min here)
  --quick           1 % noise, ring5, no mis-registration, fewer rays
  --real-bunny      add the ten real bunny scans against bun_zipper.ply (noise_sigma auto)
  --seed N          seed of the scan simulation and the evaluation samples (default 0)
  --out FILE        write the markdown there (default: stdout); keeps its intro
  -h, --help        this text
";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    Noisy,
    Alone,
    Merged,
    Own,
    Consensus,
    Pca,
}

impl Method {
    const ALL: [Method; 6] = [
        Method::Noisy,
        Method::Alone,
        Method::Merged,
        Method::Own,
        Method::Consensus,
        Method::Pca,
    ];

    fn name(self) -> &'static str {
        match self {
            Method::Noisy => "noisy",
            Method::Alone => "alone",
            Method::Merged => "merged",
            Method::Own => "own",
            Method::Consensus => "consensus",
            Method::Pca => "pca",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ViewKind {
    Ring(usize),
    Turntable(usize),
}

impl ViewKind {
    fn parse(s: &str) -> Result<ViewKind> {
        let count = |rest: &str| -> Result<usize> {
            match rest.parse::<usize>() {
                Ok(n) if n > 0 => Ok(n),
                _ => bail!("--views: '{s}' needs a positive view count, like ring5 or turntable12"),
            }
        };
        if let Some(rest) = s.strip_prefix("ring") {
            Ok(ViewKind::Ring(count(rest)?))
        } else if let Some(rest) = s.strip_prefix("turntable") {
            Ok(ViewKind::Turntable(count(rest)?))
        } else {
            bail!("--views: '{s}' is not ringN or turntableN")
        }
    }

    fn label(self) -> String {
        match self {
            ViewKind::Ring(n) => format!("ring{n}"),
            ViewKind::Turntable(n) => format!("turntable{n}"),
        }
    }

    fn views(self) -> Views {
        match self {
            ViewKind::Ring(count) => Views::Ring {
                count,
                elevation_deg: RING_ELEVATION_DEG,
                distance: None,
            },
            ViewKind::Turntable(count) => Views::turntable(count),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Misreg {
    None,
    Small,
}

impl Misreg {
    fn label(self) -> &'static str {
        match self {
            Misreg::None => "none",
            Misreg::Small => "small",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SigmaMode {
    True,
    Auto,
}

#[derive(Debug, Clone)]
struct Options {
    shapes: Vec<String>,
    noise_pct: Vec<f64>,
    views: Vec<ViewKind>,
    misreg: Vec<Misreg>,
    methods: Vec<Method>,
    rays: usize,
    sigma: SigmaMode,
    sets: Vec<(String, String)>,
    quick: bool,
    all_rows: bool,
    real_bunny: bool,
    seed: u64,
    out: Option<PathBuf>,
}

fn list(v: &str) -> impl Iterator<Item = &str> {
    v.split(',').map(str::trim).filter(|s| !s.is_empty())
}

fn parse_args(args: &[String]) -> Result<Options> {
    let mut o = Options {
        shapes: ["sphere", "torus", "cube", "cad", "bunny"]
            .map(String::from)
            .to_vec(),
        noise_pct: vec![0.5, 1.0, 2.0],
        views: vec![ViewKind::Ring(5), ViewKind::Turntable(12)],
        misreg: vec![Misreg::None, Misreg::Small],
        methods: Method::ALL.to_vec(),
        rays: DEFAULT_RAYS,
        sigma: SigmaMode::True,
        sets: Vec::new(),
        quick: false,
        all_rows: false,
        real_bunny: false,
        seed: 0,
        out: None,
    };
    let (mut noise, mut views, mut misreg, mut rays) = (None, None, None, None);
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let (name, inline) = match flag.split_once('=') {
            Some((n, v)) if n.starts_with("--") && n != "--set" => (n, Some(v.to_string())),
            _ => (flag.as_str(), None),
        };
        let mut value = || -> Result<String> {
            match &inline {
                Some(v) => Ok(v.clone()),
                None => it
                    .next()
                    .cloned()
                    .with_context(|| format!("{name} needs a value")),
            }
        };
        match name {
            "-h" | "--help" => {
                print!("{USAGE}");
                std::process::exit(0);
            }
            "--shapes" => {
                let v = value()?;
                o.shapes = list(&v).map(String::from).collect();
                for s in &o.shapes {
                    if s != "bunny" && Mesh::builtin(s).is_none() {
                        bail!("--shapes: unknown shape '{s}' (sphere, torus, cube, cad, bunny)");
                    }
                }
            }
            "--noise" => {
                let v = value()?;
                let parsed: Result<Vec<f64>> = list(&v)
                    .map(|s| {
                        let t = s.trim_end_matches('%');
                        match t.parse::<f64>() {
                            Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
                            _ => bail!("--noise: '{s}' is not a positive percentage"),
                        }
                    })
                    .collect();
                noise = Some(parsed?);
            }
            "--views" => {
                let v = value()?;
                views = Some(list(&v).map(ViewKind::parse).collect::<Result<Vec<_>>>()?);
            }
            "--misreg" => {
                let v = value()?;
                misreg = Some(
                    list(&v)
                        .map(|s| match s {
                            "none" => Ok(Misreg::None),
                            "small" => Ok(Misreg::Small),
                            _ => bail!("--misreg: '{s}' is not none or small"),
                        })
                        .collect::<Result<Vec<_>>>()?,
                );
            }
            "--methods" => {
                let v = value()?;
                let mut chosen = vec![Method::Noisy];
                for s in list(&v) {
                    let m = Method::ALL
                        .into_iter()
                        .find(|m| m.name() == s)
                        .with_context(|| {
                            format!(
                                "--methods: unknown method '{s}' \
                                 (noisy, alone, merged, own, consensus, pca)"
                            )
                        })?;
                    if !chosen.contains(&m) {
                        chosen.push(m);
                    }
                }
                o.methods = Method::ALL
                    .into_iter()
                    .filter(|m| chosen.contains(m))
                    .collect();
            }
            "--rays" => {
                let v = value()?;
                rays = Some(match v.parse::<usize>() {
                    Ok(n) if (8..=20_000).contains(&n) => n,
                    _ => bail!("--rays: '{v}' is not a number from 8 to 20000"),
                });
            }
            "--sigma" => {
                o.sigma = match value()?.as_str() {
                    "true" => SigmaMode::True,
                    "auto" => SigmaMode::Auto,
                    other => bail!("--sigma: '{other}' is not true or auto"),
                };
            }
            "--set" => {
                let v = value()?;
                let (k, val) = v
                    .split_once('=')
                    .with_context(|| format!("--set: expected KEY=VALUE, got '{v}'"))?;
                o.sets.push((k.trim().to_string(), val.trim().to_string()));
            }
            "--quick" => o.quick = true,
            "--all-rows" => o.all_rows = true,
            "--real-bunny" => o.real_bunny = true,
            "--seed" => {
                let v = value()?;
                o.seed = v
                    .parse()
                    .with_context(|| format!("--seed: '{v}' is not a number"))?;
            }
            "--out" => o.out = Some(PathBuf::from(value()?)),
            other => bail!("unknown argument '{other}' (see --help)"),
        }
    }
    if o.quick {
        o.noise_pct = vec![1.0];
        o.views = vec![ViewKind::Ring(5)];
        o.misreg = vec![Misreg::None];
        o.rays = QUICK_RAYS;
    }
    // Explicit flags win over --quick.
    if let Some(n) = noise {
        o.noise_pct = n;
    }
    if let Some(v) = views {
        o.views = v;
    }
    if let Some(m) = misreg {
        o.misreg = m;
    }
    if let Some(r) = rays {
        o.rays = r;
    }
    // Headline (1 %) rows first, then the others in the order given.
    o.noise_pct.sort_by_key(|&x| (x - 1.0).abs() > 1e-12);
    Ok(o)
}

fn parse_num<T: std::str::FromStr>(key: &str, v: &str) -> Result<T> {
    v.parse::<T>()
        .map_err(|_| anyhow::anyhow!("--set {key}: '{v}' is not a valid number"))
}

fn parse_bool(key: &str, v: &str) -> Result<bool> {
    match v {
        "true" | "yes" | "1" => Ok(true),
        "false" | "no" | "0" => Ok(false),
        _ => bail!("--set {key}: '{v}' is not true or false"),
    }
}

/// `Params::default()` with the `--set` overrides applied, validated.
fn build_params(sets: &[(String, String)]) -> Result<Params> {
    let mut p = Params::default();
    for (key, v) in sets {
        let k = key.as_str();
        match k {
            "flow.beta" => p.flow.beta = parse_num(k, v)?,
            "flow.dt" => p.flow.dt = parse_num(k, v)?,
            "flow.iterations" => p.flow.iterations = parse_num(k, v)?,
            "flow.fidelity" => p.flow.fidelity = parse_num(k, v)?,
            "flow.tol" => p.flow.tol = parse_num(k, v)?,
            "flow.update" => {
                p.flow.update = match v.as_str() {
                    "own" => UpdateMode::Own,
                    "consensus" => UpdateMode::Consensus,
                    _ => bail!("--set {k}: '{v}' is not own or consensus"),
                }
            }
            "flow.direction" => {
                p.flow.direction = match v.as_str() {
                    "normal" => MoveDirection::Normal,
                    "line_of_sight" => MoveDirection::LineOfSight,
                    "auto" => MoveDirection::Auto,
                    _ => bail!("--set {k}: '{v}' is not normal, line_of_sight or auto"),
                }
            }
            "flow.own_height" => {
                p.flow.own_height = match v.as_str() {
                    "point" => OwnHeight::Point,
                    "quadric" => OwnHeight::Quadric,
                    _ => bail!("--set {k}: '{v}' is not point or quadric"),
                }
            }
            "flow.consensus_heights" => {
                p.flow.consensus_heights = match v.as_str() {
                    "quadric" => ConsensusHeights::Quadric,
                    "interpolated" => ConsensusHeights::Interpolated,
                    _ => bail!("--set {k}: '{v}' is not quadric or interpolated"),
                }
            }
            "neighbors.k_min" => p.neighbors.k_min = parse_num(k, v)?,
            "neighbors.k_max" => p.neighbors.k_max = parse_num(k, v)?,
            "neighbors.radius_sigmas" => p.neighbors.radius_sigmas = parse_num(k, v)?,
            "grid.size" => p.grid.size = parse_num(k, v)?,
            "grid.window" => p.grid.window = parse_num(k, v)?,
            "grid.interpolation" => {
                p.grid.interpolation = match v.as_str() {
                    "linear" => Interpolation::Linear,
                    "splat" => Interpolation::Splat,
                    _ => bail!("--set {k}: '{v}' is not linear or splat"),
                }
            }
            "normals.method" => {
                p.normals.method = match v.as_str() {
                    "pca" => NormalMethod::Pca,
                    "robust" => NormalMethod::Robust,
                    _ => bail!("--set {k}: '{v}' is not pca or robust"),
                }
            }
            "normals.inliers_only" => p.normals.inliers_only = parse_bool(k, v)?,
            "normals.subsets" => p.normals.subsets = parse_num(k, v)?,
            "normals.threshold" => p.normals.threshold = parse_num(k, v)?,
            "normals.seed" => p.normals.seed = parse_num(k, v)?,
            _ => bail!("--set: unknown key '{k}' (see --help for the keys)"),
        }
    }
    // Validate with a placeholder σ; the real one is set per row.
    let mut check = p;
    check.noise_sigma = NoiseSigma::Given(1.0);
    let problems = check.problems();
    if !problems.is_empty() {
        let text: Vec<String> = problems
            .iter()
            .map(|q| format!("{}: expected {}", q.field, q.expected))
            .collect();
        bail!("invalid parameters: {}", text.join("; "));
    }
    Ok(p)
}

/// One scan in the world frame.
struct WorldScan {
    name: String,
    points: Vec<[f64; 3]>,
    sensor: [f64; 3],
    /// The written pose's rotation, row-major.
    rotation: [[f64; 3]; 3],
}

/// What a method produced, or why it did not.
struct Cell {
    method: Method,
    result: std::result::Result<(EvalReport, f64), String>,
}

/// One row of the table: one scan set, every method.
struct Row {
    shape: String,
    noise: String,
    views: String,
    misreg: String,
    points: usize,
    sigma: f64,
    views_per_point: f64,
    edge_distance: f64,
    cells: Vec<Cell>,
}

impl Row {
    fn cell(&self, m: Method) -> Option<&(EvalReport, f64)> {
        self.cells
            .iter()
            .find(|c| c.method == m)
            .and_then(|c| c.result.as_ref().ok())
    }

    fn noisy(&self) -> Option<&EvalReport> {
        self.cell(Method::Noisy).map(|c| &c.0)
    }

    fn rms_ratio(&self, m: Method) -> Option<f64> {
        Some(self.cell(m)?.0.pred_to_gt.rms / self.noisy()?.pred_to_gt.rms)
    }

    fn edge_ratio(&self, m: Method) -> Option<f64> {
        let e = self.cell(m)?.0.near_edges.as_ref()?;
        let n = self.noisy()?.near_edges.as_ref()?;
        if e.pred_to_gt.count == 0 || n.pred_to_gt.count == 0 {
            return None;
        }
        Some(e.pred_to_gt.rms / n.pred_to_gt.rms)
    }
}

fn params_for(base: &Params, sigma: NoiseSigma, method: Method) -> Params {
    let mut p = *base;
    p.noise_sigma = sigma;
    match method {
        Method::Own => p.flow.update = UpdateMode::Own,
        Method::Consensus => p.flow.update = UpdateMode::Consensus,
        _ => {}
    }
    p
}

/// A rotation matrix as rows.
fn rows(r: &nalgebra::Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]])
}

fn inputs(scans: &[WorldScan]) -> Vec<ScanInput<'_>> {
    scans
        .iter()
        .map(|s| ScanInput {
            name: &s.name,
            points: &s.points,
            sensor: s.sensor,
            rotation: s.rotation,
            weight: None,
            sigma: None,
        })
        .collect()
}

/// Each point projected onto the PCA plane of its `k` nearest points (itself included).
fn pca_projection(points: &[[f64; 3]], k: usize) -> Result<Vec<[f64; 3]>> {
    let index = ScanIndex::build(points).context("pca: cannot index the cloud")?;
    Ok(points
        .par_iter()
        .map_init(Vec::new, |found, p| {
            found.clear();
            index.nearest(p, k, found);
            let origin = Vector3::from(*p);
            let mut acc = CovarianceAccumulator::new(origin);
            for &(j, _) in found.iter() {
                acc.add(&Vector3::from(points[j as usize]));
            }
            match acc.pca_normal(&Vector3::z()) {
                Some(e) => {
                    let q = origin - e.normal * (origin - acc.centroid()).dot(&e.normal);
                    [q.x, q.y, q.z]
                }
                None => *p,
            }
        })
        .collect())
}

/// Runs one method on the world-frame scans; the points in scan order and the seconds.
fn run_method(
    method: Method,
    scans: &[WorldScan],
    base: &Params,
    sigma: NoiseSigma,
) -> Result<(Vec<[f64; 3]>, f64)> {
    let params = params_for(base, sigma, method);
    let clock = Instant::now();
    let points: Vec<[f64; 3]> = match method {
        Method::Noisy => scans.iter().flat_map(|s| s.points.clone()).collect(),
        Method::Alone => {
            let mut all = Vec::new();
            for s in scans {
                let input = inputs(std::slice::from_ref(s));
                let out = denoise(&input, &[0], &params, &Silent)
                    .with_context(|| format!("alone, scan {}", s.name))?;
                all.extend(out.positions.into_iter().flatten());
            }
            all
        }
        Method::Merged => {
            let merged = WorldScan {
                name: "merged".into(),
                points: scans.iter().flat_map(|s| s.points.clone()).collect(),
                // Only the normals' sign depends on it, not the positions.
                sensor: scans[0].sensor,
                rotation: scans[0].rotation,
            };
            let out = denoise(
                &inputs(std::slice::from_ref(&merged)),
                &[0],
                &params,
                &Silent,
            )?;
            out.positions.into_iter().flatten().collect()
        }
        Method::Own | Method::Consensus => {
            let targets: Vec<usize> = (0..scans.len()).collect();
            let out = denoise(&inputs(scans), &targets, &params, &Silent)?;
            out.positions.into_iter().flatten().collect()
        }
        Method::Pca => {
            let all: Vec<[f64; 3]> = scans.iter().flat_map(|s| s.points.clone()).collect();
            pca_projection(&all, base.neighbors.k_min)?
        }
    };
    Ok((points, clock.elapsed().as_secs_f64()))
}

/// Every method of `opts` on `scans`, evaluated against `truth`.
fn run_methods(
    scans: &[WorldScan],
    truth: &MeshIndex,
    eval: &EvalOptions,
    base: &Params,
    sigma: NoiseSigma,
    methods: &[Method],
) -> Vec<Cell> {
    methods
        .iter()
        .map(|&method| {
            let result = run_method(method, scans, base, sigma)
                .map(|(points, secs)| {
                    (
                        evaluate(&points, None, &GroundTruth::Mesh(truth), eval),
                        secs,
                    )
                })
                .map_err(|e| format!("{e:#}"));
            Cell { method, result }
        })
        .collect()
}

fn world_scans(set: &SynthSet) -> Vec<WorldScan> {
    set.scans
        .iter()
        .map(|s| WorldScan {
            name: s.name.clone(),
            points: s
                .points
                .iter()
                .map(|p| s.written_pose.apply(&Vector3::from(*p)).into())
                .collect(),
            sensor: s.written_pose.translation.into(),
            rotation: rows(&s.written_pose.rotation),
        })
        .collect()
}

fn load_mesh(name: &str, root: &Path) -> Result<Mesh> {
    if name == "bunny" {
        let path = root.join("data/bunny/bun_zipper.ply");
        let cloud = read_ply(&path, &ReadOptions { want_faces: true })
            .with_context(|| format!("cannot read {}", path.display()))?;
        return Mesh::from_ply(&cloud).with_context(|| format!("{}", path.display()));
    }
    Mesh::builtin(name).with_context(|| format!("unknown shape {name}"))
}

/// A description of the row for the progress line.
fn progress_line(index: usize, total: usize, row: &Row, secs: f64) -> String {
    let mut s = format!(
        "[{index}/{total}] {} {} {} misreg {}: {} points, {:.1} views/pt;",
        row.shape, row.noise, row.views, row.misreg, row.points, row.views_per_point
    );
    for c in &row.cells {
        if c.method == Method::Noisy {
            continue;
        }
        match (row.rms_ratio(c.method), &c.result) {
            (Some(r), _) => {
                let _ = write!(s, " {} {:.3}", c.method.name(), r);
                if let Some(e) = row.edge_ratio(c.method) {
                    let _ = write!(s, " (edge {e:.3})");
                }
            }
            (None, Err(e)) => {
                let _ = write!(s, " {} failed ({e})", c.method.name());
            }
            (None, Ok(_)) => {}
        }
    }
    let _ = write!(s, "  [{secs:.0} s]");
    s
}

/// Median distance from each point (a strided sample) to its nearest other point.
fn median_spacing(points: &[[f64; 3]]) -> Result<f64> {
    let index = ScanIndex::build(points)?;
    let step = (points.len() / 20_000).max(1);
    let mut d: Vec<f64> = points
        .par_iter()
        .step_by(step)
        .map(|p| index.kth_distance(p, 2))
        .collect();
    d.sort_by(f64::total_cmp);
    Ok(d.get(d.len() / 2).copied().unwrap_or(f64::NAN))
}

/// Mean number of scans with a point within two of their sample spacings of each point
/// (its own scan included): the rule `synth` uses for its clean points, here on real points.
fn views_per_point(scans: &[WorldScan]) -> Result<f64> {
    let indexes: Vec<ScanIndex> = scans
        .iter()
        .map(|s| ScanIndex::build(&s.points))
        .collect::<std::result::Result<_, _>>()?;
    let tol: Vec<f64> = scans
        .iter()
        .map(|s| median_spacing(&s.points).map(|m| 2.0 * m))
        .collect::<Result<_>>()?;
    let mut seen = 0usize;
    let mut total = 0usize;
    for (c, s) in scans.iter().enumerate() {
        seen += s
            .points
            .par_iter()
            .map(|p| {
                indexes
                    .iter()
                    .zip(&tol)
                    .enumerate()
                    .filter(|&(o, (index, &t))| o == c || index.kth_distance(p, 1) <= t)
                    .count()
            })
            .sum::<usize>();
        total += s.points.len();
    }
    Ok(seen as f64 / total.max(1) as f64)
}

/// The ten real bunny scans, denoised as a set and measured against `bun_zipper.ply`.
fn real_bunny(opts: &Options, base: &Params, root: &Path) -> Result<Row> {
    let dir = root.join("data/bunny");
    let entries = read_conf(&dir.join("bun.conf"))?;
    let mut scans = Vec::with_capacity(entries.len());
    for e in &entries {
        let path = dir.join(&e.file);
        let cloud = read_ply(&path, &ReadOptions::default())
            .with_context(|| format!("cannot read {}", path.display()))?;
        let points: Vec<[f64; 3]> = cloud
            .positions
            .iter()
            .filter(|p| p.iter().all(|x| x.is_finite()))
            .map(|p| e.pose.apply(&Vector3::from(*p)).into())
            .collect();
        scans.push(WorldScan {
            name: e.file.trim_end_matches(".ply").to_string(),
            points,
            sensor: e.pose.translation.into(),
            rotation: rows(&e.pose.rotation),
        });
    }
    let mesh = load_mesh("bunny", root)?;
    let truth = MeshIndex::new(&mesh)?;
    let spacing = scans
        .iter()
        .map(|s| median_spacing(&s.points))
        .sum::<Result<f64>>()?
        / scans.len() as f64;
    let eval = EvalOptions {
        edge_distance: Some(EDGE_SPACINGS * spacing),
        seed: opts.seed,
        ..EvalOptions::default()
    };
    let cells = run_methods(&scans, &truth, &eval, base, NoiseSigma::Auto, &opts.methods);
    // The σ the n-channel runs estimated (the same for own and consensus).
    let sigma = {
        let mut p = params_for(base, NoiseSigma::Auto, Method::Consensus);
        p.flow.iterations = 0;
        let targets: Vec<usize> = (0..scans.len()).collect();
        denoise(&inputs(&scans), &targets, &p, &Silent)?
            .report
            .sigma
    };
    Ok(Row {
        shape: "real bunny".into(),
        noise: "real".into(),
        views: format!("{} scans", scans.len()),
        misreg: "as registered".into(),
        points: scans.iter().map(|s| s.points.len()).sum(),
        sigma,
        views_per_point: views_per_point(&scans)?,
        edge_distance: EDGE_SPACINGS * spacing,
        cells,
    })
}

/// `v` with three significant digits (plain notation for everyday magnitudes).
fn sig3(v: f64) -> String {
    sig(v, 3)
}

/// `v` with `digits` significant digits (plain notation for everyday magnitudes).
fn sig(v: f64, digits: i32) -> String {
    let a = v.abs();
    if !a.is_finite() {
        return "—".into();
    }
    if a == 0.0 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.2e}");
    }
    let decimals = (digits - 1 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.decimals$}")
}

fn ratio(v: Option<f64>) -> String {
    v.map_or("—".into(), |r| format!("{r:.3}"))
}

/// Shell-quoted, for the "command" line.
fn quote(a: &str) -> String {
    let plain = !a.is_empty()
        && a.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_=.,/:%+@".contains(c));
    if plain {
        a.to_string()
    } else {
        format!("'{}'", a.replace('\'', r"'\''"))
    }
}

/// Today's date (UTC), from the system clock.
fn today() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    // Days since 1970-01-01 to a proleptic Gregorian date (400-year eras of 146 097 days).
    let z = secs.div_euclid(86_400) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    let t = secs.rem_euclid(86_400);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02} UTC",
        t / 3600,
        t / 60 % 60
    )
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    format!("{cores} cores (nproc), {model}")
}

/// The 1-minute load average.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().map(String::from))
        .unwrap_or_else(|| "unknown".into())
}

/// User + system CPU seconds of this process, all threads (Linux, 100 ticks a second).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    // After the command name: state is field 3, utime 14 and stime 15 (1-based, man proc).
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

fn git_commit(root: &Path) -> String {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .current_dir(root)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "--short", "HEAD"]) {
        Some(c) if !c.is_empty() => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{c} (with uncommitted changes to tracked files)")
            } else {
                c
            }
        }
        _ => "unknown".into(),
    }
}

const DEFAULT_INTRO: &str = "\
What the table shows. Each row is one registered scan set, made by the library's virtual
range scanner (`beltrami::synth`: a regular grid of rays per sensor, Gaussian depth noise
*along the rays* with σ a percentage of the mesh's bounding-sphere radius) and put into the
world frame with the poses a user's config would hold (the *written* poses, which differ
from the true ones only with mis-registration). The methods:

- **noisy**: the input itself, all scans together; the reference of every ratio.
- **alone**: each scan denoised with only itself as the one channel (n = 1 per scan), the
  results put together for measuring.
- **merged**: all scans concatenated into one cloud, denoised as one channel (n = 1). A
  merged channel has one sensor position (the first scan's); it only decides the sign of
  the normals, not where the points go (checked on the CAD part and the sphere: a sensor
  on the far side, at the centre or far above moves no output point by more than
  4·10⁻¹⁶). That holds for the default `flow.direction: normal`; with `line_of_sight` a
  merged channel would move every point along the first scan's rays.
- **own**: n channels (one per scan), `flow.update: own` (the paper's update: only the
  point's own scan evolves, the other scans act through the metric).
- **consensus**: n channels with the defaults (`flow.update: consensus`, quadric heights
  of the other scans, fidelity 0.2).
- **pca**: a plain baseline, not the flow: every point of the merged cloud projected onto
  the PCA plane of its k = `neighbors.k_min` (16) nearest points, itself included.

Every Beltrami method uses `Params::default()` with `noise_sigma` = the true σ (unless
the settings below say otherwise), channel weights left to the default. **RMS ÷ noisy**
is the root-mean-square distance from the points to the mesh surface divided by the same
for the noisy input: 1 is no change, 0.25 would remove three quarters of the error.
**edge ÷ noisy** is that ratio over the points within 3 sample spacings of a sharp mesh
edge (dihedral angle above 30°, plus boundary edges), the same radius for every method of
a row; it shows whether creases survive. Chamfer ×10⁴ and P2M ×10⁴ are the learning-based
literature's unit-sphere numbers (`docs/metrics.md`); both also count surface no scan saw
(the underside of the sphere from the 20° ring, for instance), so compare them within a
row. *s* is the method's wall-clock time (evaluation not included).

The real bunny row: the ten Stanford range scans with their `bun.conf` registration,
denoised with `noise_sigma: auto`, measured against `bun_zipper.ply`. That mesh was
reconstructed (zippered) from these same ten scans, so it is not an independent ground
truth: a distance to it measures agreement with a smoothed consensus of the inputs,
registration errors included, not error against the true bunny, and a denoiser can get
closer to it than the scanner's real accuracy would allow. Its \"edges\" are mostly the
mesh's boundary (the holes in the base) and a few creases of the reconstruction.

Targets from the issue (CAD part and bunny mesh, 4–6 views, 1 % noise): established
smoothers (CGAL bilateral and jet, PCL MLS) reach RMS ÷ noisy of 0.29–0.37; the goal is
≤ 0.25, and ≤ 0.35 near edges. Those peer figures were not measured on these sets; the
`pca` column is the in-house baseline on exactly the same data.";

/// The hand-written intro of an existing output file (between the markers), if any.
fn existing_intro(out: Option<&Path>) -> Option<String> {
    existing_block(out, INTRO_BEGIN, INTRO_END)
}

/// The text between `begin` and `end` in an existing output file, if any.
fn existing_block(out: Option<&Path>, begin: &str, end: &str) -> Option<String> {
    let text = std::fs::read_to_string(out?).ok()?;
    let start = text.find(begin)? + begin.len();
    let stop = start + text[start..].find(end)?;
    Some(text[start..stop].trim().to_string())
}

/// Bound on how far `--misreg small` moves a surface point, in bounding radii.
fn small_misreg_bound() -> f64 {
    2.0 * (SMALL_MISREG_DEG.to_radians() / 2.0).sin() + SMALL_MISREG_FRACTION
}

struct Header<'a> {
    command: String,
    opts: &'a Options,
    params: &'a Params,
    elapsed_s: f64,
    synthetic_s: f64,
    load_start: String,
    /// Read when the run starts, so a commit made during a long run does not show.
    commit: String,
    intro: String,
    appendix: Option<String>,
    point_counts: Vec<(String, String, usize)>,
}

fn render(h: &Header, rows: &[Row], bunny: Option<&Row>) -> String {
    let o = h.opts;
    let mut md = String::new();
    let _ = writeln!(md, "# Results\n");
    let _ = writeln!(md, "- command: `{}`", h.command);
    let _ = writeln!(md, "- date: {}", today());
    let _ = writeln!(md, "- machine: {}", machine());
    let _ = writeln!(md, "- commit: {}", h.commit);
    let _ = write!(
        md,
        "- run time: {:.1} min for {} synthetic rows",
        h.synthetic_s / 60.0,
        rows.len()
    );
    if bunny.is_some() {
        let _ = write!(md, ", {:.1} min with the real bunny", h.elapsed_s / 60.0);
    }
    if let Some(cpu) = cpu_seconds() {
        let _ = write!(md, "; CPU time {:.1} min", cpu / 60.0);
    }
    let _ = writeln!(
        md,
        "; load average {} at the start, {} at the end (the machine is shared: a load \
         above its {} cores means other jobs competed for them)",
        h.load_start,
        load_average(),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    md.push('\n');
    let _ = writeln!(md, "{INTRO_BEGIN}\n\n{}\n\n{INTRO_END}\n", h.intro);

    let _ = writeln!(md, "## Settings\n");
    let _ = writeln!(
        md,
        "- scanner: {} × {} rays per sensor, field of view just covering the bounding \
         sphere, sensors at 3 bounding radii; `ringN`: N sensors on a ring {}° above the \
         equator; `turntableN`: N sensors on two interleaved rings at +20° and −15°. Seed {}.",
        o.rays, o.rays, RING_ELEVATION_DEG, o.seed
    );
    if !h.point_counts.is_empty() {
        let counts: Vec<String> = h
            .point_counts
            .iter()
            .map(|(s, v, n)| format!("{s} {v} {n}"))
            .collect();
        let _ = writeln!(md, "- points per set: {}", counts.join(", "));
    }
    let bound = small_misreg_bound();
    let _ = writeln!(
        md,
        "- mis-registration `small`: each written pose is the true one followed by a \
         rotation of up to {SMALL_MISREG_DEG}° about the bounding-sphere centre (random axis) \
         and a translation of up to {} % of the bounding radius (random direction). A \
         surface point moves by at most {:.2} ‰ of the radius: {:.2} σ at 0.5 % noise, \
         {:.2} σ at 1 %, {:.2} σ at 2 % — small next to the noise, as after a good ICP.",
        100.0 * SMALL_MISREG_FRACTION,
        1000.0 * bound,
        bound / 0.005,
        bound / 0.01,
        bound / 0.02
    );
    misreg_note(&mut md, rows, o);
    let sigma_text = match o.sigma {
        SigmaMode::True => "the true σ of the set",
        SigmaMode::Auto => "`auto` (estimated per job)",
    };
    let overrides = if o.sets.is_empty() {
        "none".to_string()
    } else {
        o.sets
            .iter()
            .map(|(k, v)| format!("`{k}={v}`"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let _ = writeln!(
        md,
        "- parameters: `Params::default()`, `noise_sigma` = {sigma_text}; overrides: \
         {overrides}. So: β {}, dt {}, {} iterations, fidelity {}, k_min {}, k_max {}, \
         R = max({} σ, r_kmin), grid {}/{}, {} interpolation, {} normals, own height {}, \
         moves: {}; alone and merged use `flow.update: {}`.",
        h.params.flow.beta,
        h.params.flow.dt,
        h.params.flow.iterations,
        h.params.flow.fidelity,
        h.params.neighbors.k_min,
        h.params.neighbors.k_max,
        h.params.neighbors.radius_sigmas,
        h.params.grid.size,
        h.params.grid.window,
        format!("{:?}", h.params.grid.interpolation).to_lowercase(),
        format!("{:?}", h.params.normals.method).to_lowercase(),
        match h.params.flow.own_height {
            OwnHeight::Point => "point",
            OwnHeight::Quadric => "quadric",
        },
        match h.params.flow.direction {
            MoveDirection::Normal => "along the normal",
            MoveDirection::LineOfSight => {
                "line of sight (for merged: the first scan's sensor's, for every point)"
            }
            MoveDirection::Auto => {
                "auto (line of sight for the single-view synthetic scans; along the normal for \
                 the merged cloud, which fails the single-view test)"
            }
        },
        match h.params.flow.update {
            UpdateMode::Own => "own",
            UpdateMode::Consensus => "consensus",
        },
    );
    let _ = writeln!(
        md,
        "- evaluation: `EvalOptions::default()` (100 000 surface samples, sharp edges at \
         30°), seed {}, `edge_distance` = {EDGE_SPACINGS} × the set's sample spacing \
         (angular step × mean range, the mean over its scans).",
        o.seed
    );
    md.push('\n');

    // Headline matrices: 1 % noise (or the first noise level), one per (views, misreg).
    let methods: Vec<Method> = o
        .methods
        .iter()
        .copied()
        .filter(|&m| m != Method::Noisy)
        .collect();
    if let Some(&head_noise) = o.noise_pct.first() {
        let _ = writeln!(
            md,
            "## At a glance: {} noise\n\nRMS ÷ noisy, and near-edge RMS ÷ noisy in brackets \
             (— where the mesh has no sharp edge).\n",
            noise_label(head_noise)
        );
        for &v in &o.views {
            for &m in &o.misreg {
                let block: Vec<&Row> = rows
                    .iter()
                    .filter(|r| {
                        r.noise == noise_label(head_noise)
                            && r.views == v.label()
                            && r.misreg == m.label()
                    })
                    .collect();
                if block.is_empty() {
                    continue;
                }
                let _ = writeln!(md, "**{}, mis-registration {}**\n", v.label(), m.label());
                let mut head = "| shape | points | views/pt |".to_string();
                let mut rule = "|---|---:|---:|".to_string();
                for m in &methods {
                    let _ = write!(head, " {} |", m.name());
                    rule.push_str("---:|");
                }
                let _ = writeln!(md, "{head}\n{rule}");
                for r in block {
                    let mut line =
                        format!("| {} | {} | {:.2} |", r.shape, r.points, r.views_per_point);
                    for &m in &methods {
                        let cell = match (r.rms_ratio(m), r.edge_ratio(m)) {
                            (Some(a), Some(e)) => format!("{a:.3} ({e:.3})"),
                            (Some(a), None) => format!("{a:.3}"),
                            _ => "failed".into(),
                        };
                        let _ = write!(line, " {cell} |");
                    }
                    let _ = writeln!(md, "{line}");
                }
                md.push('\n');
            }
        }
        targets_note(&mut md, rows, head_noise, o);
    }

    if let Some(b) = bunny {
        let _ = writeln!(md, "## The real bunny\n");
        let _ = writeln!(
            md,
            "{}, {} points, σ estimated {} mm, {:.2} views per point (scans with a point \
             within 2 of their median spacings), edge distance {} mm. Against \
             `bun_zipper.ply`, a reconstruction from these same scans (see above).{}\n",
            b.views,
            b.points,
            sig3(1000.0 * b.sigma),
            b.views_per_point,
            sig3(1000.0 * b.edge_distance),
            b.noisy().map_or(String::new(), |n| format!(
                " The input's distances to it: mean {} mm, RMS {} mm, 95th percentile {} mm, \
                 largest {} mm (RMS {:.1} σ: a few stray points far from the mesh dominate \
                 the RMS, so read the mean and the 95th percentile).",
                sig3(1000.0 * n.pred_to_gt.mean),
                sig3(1000.0 * n.pred_to_gt.rms),
                sig3(1000.0 * n.pred_to_gt.p95),
                sig3(1000.0 * n.pred_to_gt.max),
                n.pred_to_gt.rms / b.sigma
            ))
        );
        bunny_table(&mut md, b);
    }

    let _ = writeln!(md, "## All rows\n");
    for &noise in &o.noise_pct {
        for &v in &o.views {
            for &m in &o.misreg {
                let block: Vec<&Row> = rows
                    .iter()
                    .filter(|r| {
                        r.noise == noise_label(noise)
                            && r.views == v.label()
                            && r.misreg == m.label()
                    })
                    .collect();
                if block.is_empty() {
                    continue;
                }
                let _ = writeln!(
                    md,
                    "### {} noise, {}, mis-registration {}\n",
                    noise_label(noise),
                    v.label(),
                    m.label()
                );
                detail_table(&mut md, &block);
            }
        }
    }
    if let Some(a) = &h.appendix {
        let _ = writeln!(md, "{APPENDIX_BEGIN}\n\n{a}\n\n{APPENDIX_END}");
    }
    md
}

/// Which rows have mis-registration, and how much it changed the ratios in this run.
fn misreg_note(md: &mut String, rows: &[Row], o: &Options) {
    if !o.misreg.contains(&Misreg::Small) {
        return;
    }
    if !o.all_rows && o.noise_pct.len() > 1 {
        let _ = writeln!(
            md,
            "- rows with `small` mis-registration: at {} noise only, to keep the run short \
             (`--all-rows` adds them at every noise level).",
            o.noise_pct
                .first()
                .map_or(String::new(), |&n| noise_label(n))
        );
    }
    let (mut rms, mut edge, mut pairs) = (0.0f64, 0.0f64, 0);
    for a in rows.iter().filter(|r| r.misreg == Misreg::Small.label()) {
        let Some(b) = rows.iter().find(|b| {
            b.misreg == Misreg::None.label()
                && b.shape == a.shape
                && b.noise == a.noise
                && b.views == a.views
        }) else {
            continue;
        };
        pairs += 1;
        for &m in &o.methods {
            if let (Some(x), Some(y)) = (a.rms_ratio(m), b.rms_ratio(m)) {
                rms = rms.max((x - y).abs());
            }
            if let (Some(x), Some(y)) = (a.edge_ratio(m), b.edge_ratio(m)) {
                edge = edge.max((x - y).abs());
            }
        }
    }
    if pairs > 0 {
        let _ = writeln!(
            md,
            "- effect of `small` mis-registration in this run ({pairs} pairs of rows): RMS \
             ratios moved by at most {rms:.3}, near-edge ratios by at most {edge:.3}."
        );
    }
}

fn noise_label(pct: f64) -> String {
    format!("{pct} %")
}

/// The issue's targets against this run's CAD part and bunny mesh rows.
fn targets_note(md: &mut String, rows: &[Row], noise: f64, o: &Options) {
    if (noise - 1.0).abs() > 1e-12 {
        return;
    }
    let mut lines = Vec::new();
    for r in rows.iter().filter(|r| {
        (r.shape == "cad" || r.shape == "bunny")
            && r.noise == noise_label(noise)
            && r.views.starts_with("ring")
    }) {
        for m in [Method::Own, Method::Consensus] {
            if !o.methods.contains(&m) {
                continue;
            }
            let (Some(a), e) = (r.rms_ratio(m), r.edge_ratio(m)) else {
                continue;
            };
            let edge = match e {
                Some(e) => format!(
                    ", near edges {e:.3} ({})",
                    if e <= 0.35 {
                        "meets ≤ 0.35"
                    } else {
                        "misses ≤ 0.35"
                    }
                ),
                None => String::new(),
            };
            lines.push(format!(
                "- {} {} misreg {}, {}: {a:.3} ({}){edge}",
                r.shape,
                r.views,
                r.misreg,
                m.name(),
                if a <= 0.25 {
                    "meets ≤ 0.25"
                } else if a <= 0.37 {
                    "within the peers' 0.29–0.37 or better, misses ≤ 0.25"
                } else {
                    "worse than the peers' 0.29–0.37"
                }
            ));
        }
    }
    if !lines.is_empty() {
        let _ = writeln!(
            md,
            "Against the issue's targets (peers 0.29–0.37 of noisy; goal ≤ 0.25, near \
             edges ≤ 0.35):\n\n{}\n",
            lines.join("\n")
        );
    }
}

/// The real bunny's table: besides RMS, the mean and the 95th percentile, which a few stray
/// scan points far from `bun_zipper` do not dominate.
fn bunny_table(md: &mut String, r: &Row) {
    let _ = writeln!(
        md,
        "| method | mean (mm) | mean ÷ noisy | p95 (mm) | p95 ÷ noisy | RMS (mm) | RMS ÷ noisy | \
         edge ÷ noisy | Chamfer ×10⁴ | P2M ×10⁴ | s |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    let Some(noisy) = r.noisy() else {
        return;
    };
    for c in &r.cells {
        let line = match &c.result {
            Ok((rep, secs)) => format!(
                "| {} | {} | {:.3} | {} | {:.3} | {} | {} | {} | {} | {} | {} |",
                c.method.name(),
                sig3(1000.0 * rep.pred_to_gt.mean),
                rep.pred_to_gt.mean / noisy.pred_to_gt.mean,
                sig3(1000.0 * rep.pred_to_gt.p95),
                rep.pred_to_gt.p95 / noisy.pred_to_gt.p95,
                sig3(1000.0 * rep.pred_to_gt.rms),
                ratio(r.rms_ratio(c.method)),
                ratio(r.edge_ratio(c.method)),
                sig(rep.chamfer_l2_1e4, 4),
                rep.p2m_1e4.map_or("—".into(), |v| sig(v, 4)),
                if c.method == Method::Noisy {
                    "—".to_string()
                } else {
                    format!("{secs:.1}")
                }
            ),
            Err(e) => format!(
                "| {} | failed: {} | | | | | | | | | |",
                c.method.name(),
                e.replace('|', "/")
            ),
        };
        let _ = writeln!(md, "{line}");
    }
    md.push('\n');
}

fn detail_table(md: &mut String, rows: &[&Row]) {
    let _ = writeln!(
        md,
        "| shape | points | σ | views/pt | method | RMS | RMS ÷ noisy | edge ÷ noisy | \
         Chamfer ×10⁴ | P2M ×10⁴ | s |\n\
         |---|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"
    );
    for r in rows {
        let mut first = true;
        for c in &r.cells {
            let lead = if first {
                format!(
                    "| {} | {} | {} | {:.2} |",
                    r.shape,
                    r.points,
                    sig3(r.sigma),
                    r.views_per_point
                )
            } else {
                "| | | | |".to_string()
            };
            first = false;
            let rest = match &c.result {
                Ok((rep, secs)) => format!(
                    " {} | {} | {} | {} | {} | {} | {} |",
                    c.method.name(),
                    sig3(rep.pred_to_gt.rms),
                    ratio(r.rms_ratio(c.method)),
                    ratio(r.edge_ratio(c.method)),
                    sig(rep.chamfer_l2_1e4, 4),
                    rep.p2m_1e4.map_or("—".into(), |v| sig(v, 4)),
                    if c.method == Method::Noisy {
                        "—".to_string()
                    } else {
                        format!("{secs:.1}")
                    }
                ),
                Err(e) => format!(
                    " {} | failed: {} | | | | | |",
                    c.method.name(),
                    e.replace('|', "/")
                ),
            };
            let _ = writeln!(md, "{lead}{rest}");
        }
    }
    md.push('\n');
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let opts = parse_args(&args)?;
    let base = build_params(&opts.sets)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let command = std::iter::once("cargo run --release --example results_table --".to_string())
        .chain(args.iter().map(|a| quote(a)))
        .collect::<Vec<_>>()
        .join(" ");
    let start = Instant::now();
    let load_start = load_average();
    let commit = git_commit(root);

    let wanted = |noise: f64, m: Misreg| {
        opts.all_rows || m == Misreg::None || Some(&noise) == opts.noise_pct.first()
    };
    let combos = opts
        .noise_pct
        .iter()
        .flat_map(|&n| opts.misreg.iter().map(move |&m| (n, m)))
        .filter(|&(n, m)| wanted(n, m))
        .count();
    let total = opts.shapes.len() * opts.views.len() * combos;
    let mut rows = Vec::with_capacity(total);
    let mut point_counts = Vec::new();
    let mut done = 0;
    for shape in &opts.shapes {
        let mesh = load_mesh(shape, root)?;
        let truth = MeshIndex::new(&mesh)?;
        let (_, radius) = mesh.bounding_sphere();
        for &noise in &opts.noise_pct {
            for &v in &opts.views {
                for &m in opts.misreg.iter().filter(|&&m| wanted(noise, m)) {
                    let clock = Instant::now();
                    let spec = SynthSpec {
                        views: v.views(),
                        rays: (opts.rays, opts.rays),
                        sigma: Sigma::Relative(noise / 100.0),
                        misregistration: match m {
                            Misreg::None => None,
                            Misreg::Small => {
                                Some((SMALL_MISREG_DEG, SMALL_MISREG_FRACTION * radius))
                            }
                        },
                        seed: opts.seed,
                        mesh_name: shape.clone(),
                        ..SynthSpec::default()
                    };
                    let set = generate(mesh.clone(), &spec)
                        .with_context(|| format!("cannot simulate {shape}"))?;
                    let scans = world_scans(&set);
                    let spacing = set.scans.iter().map(|s| s.sample_spacing).sum::<f64>()
                        / set.scans.len() as f64;
                    let eval = EvalOptions {
                        edge_distance: Some(EDGE_SPACINGS * spacing),
                        seed: opts.seed,
                        ..EvalOptions::default()
                    };
                    let sigma = match opts.sigma {
                        SigmaMode::True => NoiseSigma::Given(set.sigma_abs),
                        SigmaMode::Auto => NoiseSigma::Auto,
                    };
                    let cells = run_methods(&scans, &truth, &eval, &base, sigma, &opts.methods);
                    let row = Row {
                        shape: shape.clone(),
                        noise: noise_label(noise),
                        views: v.label(),
                        misreg: m.label().into(),
                        points: set.total_points(),
                        sigma: set.sigma_abs,
                        views_per_point: set.mean_views_per_point,
                        edge_distance: EDGE_SPACINGS * spacing,
                        cells,
                    };
                    if !point_counts
                        .iter()
                        .any(|(s, l, _): &(String, String, usize)| s == shape && *l == v.label())
                    {
                        point_counts.push((shape.clone(), v.label(), row.points));
                    }
                    done += 1;
                    eprintln!(
                        "{}",
                        progress_line(done, total, &row, clock.elapsed().as_secs_f64())
                    );
                    rows.push(row);
                }
            }
        }
    }
    let synthetic_s = start.elapsed().as_secs_f64();
    let bunny = if opts.real_bunny {
        let clock = Instant::now();
        let row = real_bunny(&opts, &base, root)?;
        eprintln!(
            "{}",
            progress_line(1, 1, &row, clock.elapsed().as_secs_f64())
        );
        Some(row)
    } else {
        None
    };
    let elapsed_s = start.elapsed().as_secs_f64();
    eprintln!(
        "synthetic rows {:.1} min, all {:.1} min",
        synthetic_s / 60.0,
        elapsed_s / 60.0
    );

    let header = Header {
        command,
        opts: &opts,
        params: &base,
        elapsed_s,
        synthetic_s,
        load_start,
        commit,
        intro: existing_intro(opts.out.as_deref()).unwrap_or_else(|| DEFAULT_INTRO.to_string()),
        appendix: existing_block(opts.out.as_deref(), APPENDIX_BEGIN, APPENDIX_END),
        point_counts,
    };
    let md = render(&header, &rows, bunny.as_ref());
    match &opts.out {
        Some(path) => {
            std::fs::write(path, md).with_context(|| format!("cannot write {}", path.display()))?
        }
        None => print!("{md}"),
    }
    Ok(())
}
