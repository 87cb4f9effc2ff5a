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
use std::process::Command;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use nalgebra::Vector3;
use rayon::prelude::*;

use beltrami::eval::{evaluate, EvalOptions, EvalReport, GroundTruth};
use beltrami::io::conf::read_conf;
use beltrami::io::ply::{read_ply, write_ply, Encoding, PlyCloud, ReadOptions, ScalarType};
use beltrami::lab::cloud::{generate_cloud, CloudSpec, Sampling};
use beltrami::mesh::{Mesh, MeshIndex};
use beltrami::neighborhood::ScanIndex;
use beltrami::normals::CovarianceAccumulator;
use beltrami::params::{
    AdaptiveRadius, ConsensusHeights, FusionMode, Interpolation, MoveDirection, NoiseSigma,
    NormalMethod, OwnHeight, Params, RegistrationMode, ThinParts, UpdateMode,
};
use beltrami::pipeline::{denoise, DenoiseReport, ScanInput, Silent, IDENTITY_ROTATION};
use beltrami::synth::{generate, Sigma, SynthSet, SynthSpec, Views, MAX_RAYS_PER_SIDE};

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
/// Where `--peers` looks by default, relative to the repository root.
const DEFAULT_PEER_DIR: &str = "scripts/peers/build";
/// The warp section: depth noise σ, % of the bounding radius.
const WARP_NOISE_PCT: f64 = 0.2;
/// The warp section: views of the turntable.
const WARP_VIEWS: usize = 12;
/// The warp section: default points per view (the rays per side are chosen to give it).
const WARP_POINTS_PER_VIEW: usize = 8_000;
/// The warp section: rays per side of the probe set that measures a shape's hit fraction.
const PROBE_RAYS: usize = 64;
/// The warp section's mis-registration row: largest rotation, degrees.
const WARP_MISREG_DEG: f64 = 0.5;
/// The warp section's mis-registration row: largest translation, in σ.
const WARP_MISREG_SIGMAS: f64 = 4.0;
/// The unstructured section: default shapes.
const CLOUD_SHAPES: [&str; 7] = ["sphere", "torus", "cad", "bunny", "tube", "chair", "plate"];
/// The unstructured section: default noise levels, % of the bounding radius.
const CLOUD_NOISE_PCT: [f64; 4] = [0.5, 1.0, 2.0, 3.0];
/// The unstructured section: default Poisson-disk points per cloud.
const CLOUD_POINTS: usize = 10_000;

const USAGE: &str = "\
results_table: denoise synthetic scan sets (and the real bunny) with every method, measure
against the ground truth, print a markdown table.

  --shapes LIST     sphere,torus,cube,cad,bunny (default all; also tube,chair,plate)
  --noise LIST      depth noise σ in % of the bounding radius (default 0.5,1,2)
  --views LIST      ringN (N sensors on a ring, 20° up) and turntableN (two rings, +20° and
                    -15°, interleaved) (default ring5,turntable12)
  --misreg LIST     none,small (small: written poses off by up to 0.05° and 0.05 % of the
                    radius) (default none,small)
  --methods LIST    noisy,alone,merged,own,consensus,pca,warp,rigid (default the first six;
                    noisy is always shown; warp/rigid: consensus + registration warp/rigid)
  --rays N          rays per side per sensor (default 120; 90 with --quick)
  --sigma MODE      true (noise_sigma = the true σ, default) or auto
  --set KEY=VALUE   override a parameter of every Beltrami method (repeatable); keys:
                    flow.{beta,dt,iterations,update,consensus_heights,own_height,fidelity,tol,last_step,
                    direction},
                    neighbors.{k_min,k_max,radius_sigmas,thin_parts,slabs,adaptive_radius,relief_kernel}, grid.{size,window,interpolation,triangulation},
                    normals.{method,inliers_only,crease_angle,crease_snap,crease_sharpen,crease_filter_rounds,crease_filter_smooth,crease_filter_angle,subsets,threshold,seed},
                    fusion.{mode,cutoff}, registration
  --all-rows        mis-registration rows at every noise level (default: `small` only at
                    the first noise level, 1 %; the full product took 46 min here)
  --quick           1 % noise, ring5, no mis-registration, fewer rays
  --real-bunny      add the ten real bunny scans against bun_zipper.ply (noise_sigma auto)
  --peers DIR       run the peer smoothers DIR/peer_{jet,bilateral,mls} (docs/peers.md) on
                    every row's merged noisy cloud (default: scripts/peers/build, if they
                    are there)
  --no-peers        no peer columns
  --threads N       threads of every method, peers included (default: all cores)
  --warp-rows       add the sections \"Calibration warp\" and \"Mis-registration larger than
                    σ\": 12-view turntable, σ 0.2 %, about 8,000 points per view, methods
                    noisy,merged,consensus,warp,rigid and the peers
  --only-warp       only those two sections (no main table, no real bunny)
  --warp-shapes L   shapes of those sections (default bunny,cad)
  --warp-cases L    their rows: warp RMS in σ, and `misreg` (0.5°, 4σ) (default 2,4,8,misreg)
  --warp-points N   points per view there (default 8000)
  --unstructured-rows  add the section \"Single unstructured clouds\": one Poisson-disk
                    cloud per shape and noise level (isotropic 3D Gaussian noise, no
                    sensor), beltrami as one channel with σ auto and with the true σ, and
                    the peers; σ auto ÷ truth per row on stderr as it goes
  --only-unstructured  only that section (no main table, no real bunny, no warp sections
                    unless --warp-rows)
  --unstructured-shapes L  its shapes (default sphere,torus,cad,bunny,tube,chair,plate)
  --unstructured-noise L   its σ levels, % of the bounding radius (default 0.5,1,2,3)
  --unstructured-points N  points per cloud (default 10000)
  --sigma-only      in that section, only the σ auto estimate (no flow, no peers, no
                    evaluation): the quick loop for working on the estimator
  --seed N          seed of the scan simulation and the evaluation samples (default 0)
  --out FILE        write the markdown there (default: stdout); keeps its intro
  -h, --help        this text
";

/// An established point-set smoother outside the library (`scripts/peers/`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Peer {
    Jet,
    Bilateral,
    Mls,
}

impl Peer {
    const ALL: [Peer; 3] = [Peer::Jet, Peer::Bilateral, Peer::Mls];

    fn name(self) -> &'static str {
        match self {
            Peer::Jet => "jet",
            Peer::Bilateral => "bilateral",
            Peer::Mls => "mls",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    Noisy,
    Alone,
    Merged,
    Own,
    Consensus,
    Pca,
    /// Consensus with `registration: warp`.
    Warp,
    /// Consensus with `registration: rigid`.
    Rigid,
    Peer(Peer),
}

impl Method {
    /// The methods `--methods` can name, in table order.
    const ALL: [Method; 8] = [
        Method::Noisy,
        Method::Alone,
        Method::Merged,
        Method::Own,
        Method::Consensus,
        Method::Pca,
        Method::Warp,
        Method::Rigid,
    ];

    /// The main table's methods without `--methods`.
    const DEFAULT: [Method; 6] = [
        Method::Noisy,
        Method::Alone,
        Method::Merged,
        Method::Own,
        Method::Consensus,
        Method::Pca,
    ];

    /// The warp sections' methods (the peers come on top).
    const WARP: [Method; 5] = [
        Method::Noisy,
        Method::Merged,
        Method::Consensus,
        Method::Warp,
        Method::Rigid,
    ];

    fn name(self) -> &'static str {
        match self {
            Method::Noisy => "noisy",
            Method::Alone => "alone",
            Method::Merged => "merged",
            Method::Own => "own",
            Method::Consensus => "consensus",
            Method::Pca => "pca",
            Method::Warp => "warp",
            Method::Rigid => "rigid",
            Method::Peer(p) => p.name(),
        }
    }

    /// Whether it is the Beltrami flow (any configuration).
    fn is_beltrami(self) -> bool {
        !matches!(self, Method::Noisy | Method::Pca | Method::Peer(_))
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

/// Where the peer smoothers come from.
#[derive(Debug, Clone, PartialEq, Eq)]
enum PeerChoice {
    /// [`DEFAULT_PEER_DIR`] if the programs are there, else none.
    Default,
    /// `--peers DIR`.
    Dir(PathBuf),
    /// `--no-peers`.
    Off,
}

/// One row of the warp sections.
#[derive(Debug, Clone, Copy, PartialEq)]
enum WarpCase {
    /// Calibration warp of this RMS, in σ.
    Warp(f64),
    /// Mis-registration of [`WARP_MISREG_DEG`] and [`WARP_MISREG_SIGMAS`], no warp.
    Misreg,
}

impl WarpCase {
    fn parse(s: &str) -> Result<WarpCase> {
        if s == "misreg" {
            return Ok(WarpCase::Misreg);
        }
        match s.trim_end_matches('σ').parse::<f64>() {
            Ok(x) if x.is_finite() && x >= 0.0 => Ok(WarpCase::Warp(x)),
            _ => bail!("--warp-cases: '{s}' is not a warp RMS in σ (like 4) or misreg"),
        }
    }

    fn label(self) -> String {
        match self {
            WarpCase::Warp(k) => format!("warp {k}σ"),
            WarpCase::Misreg => format!("misreg {WARP_MISREG_DEG}°, {WARP_MISREG_SIGMAS}σ"),
        }
    }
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
    peers: PeerChoice,
    threads: Option<usize>,
    warp_rows: bool,
    only_warp: bool,
    warp_shapes: Vec<String>,
    warp_cases: Vec<WarpCase>,
    warp_points: usize,
    unstructured_rows: bool,
    only_unstructured: bool,
    cloud_shapes: Vec<String>,
    cloud_noise_pct: Vec<f64>,
    cloud_points: usize,
    sigma_only: bool,
    seed: u64,
    out: Option<PathBuf>,
}

impl Options {
    /// Whether the main table runs (not with `--only-warp` or `--only-unstructured`).
    fn main_table(&self) -> bool {
        !self.only_warp && !self.only_unstructured
    }
}

fn list(v: &str) -> impl Iterator<Item = &str> {
    v.split(',').map(str::trim).filter(|s| !s.is_empty())
}

/// A `--shapes`-style list, checked.
fn parse_shapes(flag: &str, v: &str) -> Result<Vec<String>> {
    let shapes: Vec<String> = list(v).map(String::from).collect();
    for s in &shapes {
        if s != "bunny" && Mesh::builtin(s).is_none() {
            bail!(
                "{flag}: unknown shape '{s}' (sphere, torus, cube, cad, bunny, tube, chair, plate)"
            );
        }
    }
    Ok(shapes)
}

/// A list of positive percentages (`0.5,1,2` or `0.5%,1%`).
fn parse_percentages(flag: &str, v: &str) -> Result<Vec<f64>> {
    list(v)
        .map(|s| match s.trim_end_matches('%').parse::<f64>() {
            Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
            _ => bail!("{flag}: '{s}' is not a positive percentage"),
        })
        .collect()
}

/// A positive count.
fn parse_count(flag: &str, v: &str) -> Result<usize> {
    match v.parse::<usize>() {
        Ok(n) if n > 0 => Ok(n),
        _ => bail!("{flag}: '{v}' is not a positive number"),
    }
}

fn parse_args(args: &[String]) -> Result<Options> {
    let mut o = Options {
        shapes: ["sphere", "torus", "cube", "cad", "bunny"]
            .map(String::from)
            .to_vec(),
        noise_pct: vec![0.5, 1.0, 2.0],
        views: vec![ViewKind::Ring(5), ViewKind::Turntable(12)],
        misreg: vec![Misreg::None, Misreg::Small],
        methods: Method::DEFAULT.to_vec(),
        rays: DEFAULT_RAYS,
        sigma: SigmaMode::True,
        sets: Vec::new(),
        quick: false,
        all_rows: false,
        real_bunny: false,
        peers: PeerChoice::Default,
        threads: None,
        warp_rows: false,
        only_warp: false,
        warp_shapes: vec!["bunny".into(), "cad".into()],
        warp_cases: vec![
            WarpCase::Warp(2.0),
            WarpCase::Warp(4.0),
            WarpCase::Warp(8.0),
            WarpCase::Misreg,
        ],
        warp_points: WARP_POINTS_PER_VIEW,
        unstructured_rows: false,
        only_unstructured: false,
        cloud_shapes: CLOUD_SHAPES.map(String::from).to_vec(),
        cloud_noise_pct: CLOUD_NOISE_PCT.to_vec(),
        cloud_points: CLOUD_POINTS,
        sigma_only: false,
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
            "--shapes" => o.shapes = parse_shapes(name, &value()?)?,
            "--warp-shapes" => o.warp_shapes = parse_shapes(name, &value()?)?,
            "--warp-cases" => {
                o.warp_cases = list(&value()?)
                    .map(WarpCase::parse)
                    .collect::<Result<_>>()?
            }
            "--warp-points" => o.warp_points = parse_count(name, &value()?)?,
            "--warp-rows" => o.warp_rows = true,
            "--only-warp" => o.only_warp = true,
            "--peers" => o.peers = PeerChoice::Dir(PathBuf::from(value()?)),
            "--no-peers" => o.peers = PeerChoice::Off,
            "--threads" => o.threads = Some(parse_count(name, &value()?)?),
            "--noise" => noise = Some(parse_percentages(name, &value()?)?),
            "--unstructured-rows" => o.unstructured_rows = true,
            "--only-unstructured" => o.only_unstructured = true,
            "--unstructured-shapes" => o.cloud_shapes = parse_shapes(name, &value()?)?,
            "--unstructured-noise" => o.cloud_noise_pct = parse_percentages(name, &value()?)?,
            "--unstructured-points" => o.cloud_points = parse_count(name, &value()?)?,
            "--sigma-only" => o.sigma_only = true,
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
                                 (noisy, alone, merged, own, consensus, pca, warp, rigid)"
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
    o.warp_rows |= o.only_warp;
    o.unstructured_rows |= o.only_unstructured;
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

fn parse_registration(key: &str, v: &str) -> Result<RegistrationMode> {
    Ok(match v {
        "off" => RegistrationMode::Off,
        "rigid" => RegistrationMode::Rigid,
        "warp" => RegistrationMode::Warp,
        "rigid_warp" => RegistrationMode::RigidWarp,
        "auto" => RegistrationMode::Auto,
        _ => bail!("--set {key}: '{v}' is not off, rigid, warp or rigid_warp"),
    })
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
            "flow.last_step" => {
                p.flow.last_step = if v == "auto" {
                    beltrami::params::LastStep::Auto
                } else {
                    beltrami::params::LastStep::Given(parse_num(k, v)?)
                }
            }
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
            "neighbors.thin_parts" => {
                p.neighbors.thin_parts = match v.as_str() {
                    "separate" => ThinParts::Separate,
                    "off" => ThinParts::Off,
                    "auto" => ThinParts::Auto,
                    _ => bail!("--set {k}: '{v}' is not separate, off or auto"),
                }
            }
            "grid.size" => p.grid.size = parse_num(k, v)?,
            "grid.window" => p.grid.window = parse_num(k, v)?,
            "grid.interpolation" => {
                p.grid.interpolation = match v.as_str() {
                    "linear" => Interpolation::Linear,
                    "splat" => Interpolation::Splat,
                    _ => bail!("--set {k}: '{v}' is not linear or splat"),
                }
            }
            "grid.triangulation" => {
                p.grid.triangulation = match v.as_str() {
                    "scan" => beltrami::params::Triangulation::Scan,
                    "point" => beltrami::params::Triangulation::Point,
                    "auto" => beltrami::params::Triangulation::Auto,
                    _ => bail!("--set {k}: '{v}' is not scan, point or auto"),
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
            "normals.crease_angle" => p.normals.crease_angle = parse_num(k, v)?,
            "normals.crease_snap" => {
                p.normals.crease_snap = match v.as_str() {
                    "on" => beltrami::params::CreaseSnap::On,
                    "off" => beltrami::params::CreaseSnap::Off,
                    "auto" => beltrami::params::CreaseSnap::Auto,
                    _ => bail!("--set {k}: '{v}' is not on, off or auto"),
                }
            }
            "normals.crease_sharpen" => {
                p.normals.crease_sharpen = match v.as_str() {
                    "on" => beltrami::params::CreaseSharpen::On,
                    "off" => beltrami::params::CreaseSharpen::Off,
                    "auto" => beltrami::params::CreaseSharpen::Auto,
                    _ => bail!("--set {k}: '{v}' is not on, off or auto"),
                }
            }
            "normals.crease_filter_rounds" => p.normals.crease_filter_rounds = parse_num(k, v)?,
            "normals.crease_filter_smooth" => p.normals.crease_filter_smooth = parse_num(k, v)?,
            "normals.crease_filter_angle" => p.normals.crease_filter_angle = parse_num(k, v)?,
            "normals.subsets" => p.normals.subsets = parse_num(k, v)?,
            "normals.threshold" => p.normals.threshold = parse_num(k, v)?,
            "normals.seed" => p.normals.seed = parse_num(k, v)?,
            "fusion.mode" => {
                p.fusion.mode = match v.as_str() {
                    "robust" => FusionMode::Robust,
                    "guarded" => FusionMode::Guarded,
                    _ => bail!("--set {k}: '{v}' is not robust or guarded"),
                }
            }
            "fusion.cutoff" => p.fusion.cutoff = parse_num(k, v)?,
            "fusion.incidence" => p.fusion.incidence = parse_bool(k, v)?,
            "neighbors.slabs" => p.neighbors.slabs = parse_bool(k, v)?,
            "neighbors.relief_kernel" => p.neighbors.relief_kernel = parse_num(k, v)?,
            "neighbors.adaptive_radius" => {
                p.neighbors.adaptive_radius = match v.as_str() {
                    "on" => AdaptiveRadius::On,
                    "off" => AdaptiveRadius::Off,
                    "auto" => AdaptiveRadius::Auto,
                    _ => bail!("--set {k}: '{v}' is not on, off or auto"),
                }
            }
            "registration" => p.registration = parse_registration(k, v)?,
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
    /// The library's report (the n-channel Beltrami methods).
    report: Option<DenoiseReport>,
    /// What a peer said on stderr besides its counts and times.
    notes: Vec<String>,
}

/// One row of the table: one scan set, every method.
struct Row {
    shape: String,
    noise: String,
    views: String,
    misreg: String,
    /// The warp sections' case; `None` in the main table.
    case: Option<WarpCase>,
    /// Achieved calibration-warp RMS, the mean over the scans, world units (0 without).
    warp_rms: f64,
    /// Rays per side per sensor (0 for the real bunny).
    rays: usize,
    points: usize,
    sigma: f64,
    views_per_point: f64,
    edge_distance: f64,
    cells: Vec<Cell>,
    /// Wall-clock seconds of the whole row: simulation, methods and evaluation.
    seconds: f64,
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

    /// The consensus run's measured disagreement between the scans, in the row's σ.
    fn disagreement(&self) -> Option<f64> {
        let c = self.cells.iter().find(|c| c.method == Method::Consensus)?;
        Some(c.report.as_ref()?.disagreement / self.sigma)
    }

    /// The method with the lowest RMS among those `pick` accepts, and that RMS.
    fn best(&self, pick: impl Fn(Method) -> bool) -> Option<(Method, f64)> {
        self.cells
            .iter()
            .filter(|c| pick(c.method))
            .filter_map(|c| Some((c.method, self.cell(c.method)?.0.pred_to_gt.rms)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }
}

/// Labels of a synthetic row.
struct RowLabels {
    noise: String,
    views: String,
    misreg: String,
    case: Option<WarpCase>,
}

/// What every method of a run shares: the parameters and the peer programs.
struct Runner {
    base: Params,
    peers: Option<Peers>,
}

/// A method's points in scan order, its seconds, and what it reported.
struct Output {
    points: Vec<[f64; 3]>,
    seconds: f64,
    report: Option<DenoiseReport>,
    notes: Vec<String>,
}

/// The peer smoothers of one folder, run as programs on temporary PLY files.
struct Peers {
    dir: PathBuf,
    available: Vec<Peer>,
    threads: usize,
    tmp: PathBuf,
}

impl Peers {
    /// The programs `choice` names; a message on stderr for each one missing.
    fn find(choice: &PeerChoice, root: &Path, threads: usize) -> Result<Option<Peers>> {
        let dir = match choice {
            PeerChoice::Off => return Ok(None),
            PeerChoice::Default => root.join(DEFAULT_PEER_DIR),
            PeerChoice::Dir(d) => d.clone(),
        };
        let (available, missing): (Vec<Peer>, Vec<Peer>) = Peer::ALL
            .into_iter()
            .partition(|&p| Self::program(&dir, p).is_file());
        if !missing.is_empty() {
            let names: Vec<String> = missing
                .iter()
                .map(|p| format!("peer_{}", p.name()))
                .collect();
            eprintln!(
                "results_table: peers: {} not found in {}; their columns are left out \
                 (build them with scripts/peers/install.sh && scripts/peers/build.sh, \
                 or pass --no-peers)",
                names.join(", "),
                dir.display()
            );
        }
        if available.is_empty() {
            return Ok(None);
        }
        let tmp = std::env::temp_dir().join(format!("results_table.{}", std::process::id()));
        std::fs::create_dir_all(&tmp)
            .with_context(|| format!("cannot create {}", tmp.display()))?;
        Ok(Some(Peers {
            dir,
            available,
            threads,
            tmp,
        }))
    }

    fn program(dir: &Path, peer: Peer) -> PathBuf {
        dir.join(format!("peer_{}", peer.name()))
    }

    /// `peer` on `points`: its output (same count and order) and its own `seconds:` line.
    fn run(&self, peer: Peer, points: &[[f64; 3]]) -> Result<Output> {
        let input = self.tmp.join(format!("{}_in.ply", peer.name()));
        let output = self.tmp.join(format!("{}_out.ply", peer.name()));
        let cloud = PlyCloud::new(points.to_vec(), ScalarType::F64);
        write_ply(&input, &cloud, Encoding::BinaryLittleEndian)?;
        let program = Self::program(&self.dir, peer);
        let run = Command::new(&program)
            .arg(&input)
            .arg(&output)
            .args(["--threads", &self.threads.to_string()])
            .output()
            .with_context(|| format!("cannot start {}", program.display()))?;
        let stderr = String::from_utf8_lossy(&run.stderr);
        if !run.status.success() {
            let why = stderr.lines().rev().find(|l| !l.trim().is_empty());
            bail!(
                "{} {}: {}",
                program.display(),
                run.status,
                why.unwrap_or("no message")
            );
        }
        let seconds = stderr
            .lines()
            .find_map(|l| l.strip_prefix("seconds:"))
            .and_then(|v| v.trim().parse::<f64>().ok())
            .with_context(|| format!("{}: no `seconds:` line on stderr", program.display()))?;
        let result = read_ply(&output, &ReadOptions::default())?;
        if result.len() != points.len() {
            bail!(
                "{} wrote {} points for {}",
                program.display(),
                result.len(),
                points.len()
            );
        }
        let notes = stderr
            .lines()
            .filter(|l| l.starts_with("peer_") && !l.contains(" threads"))
            .map(String::from)
            .collect();
        for f in [&input, &output] {
            let _ = std::fs::remove_file(f);
        }
        Ok(Output {
            points: result.positions,
            seconds,
            report: None,
            notes,
        })
    }
}

impl Drop for Peers {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.tmp);
    }
}

/// `methods` followed by the peer programs found.
fn with_peers(methods: &[Method], peers: Option<&Peers>) -> Vec<Method> {
    let peers = peers.iter().flat_map(|p| p.available.iter());
    methods
        .iter()
        .copied()
        .chain(peers.map(|&p| Method::Peer(p)))
        .collect()
}

/// The parameters of a Beltrami method: `base` (`Params::default()` and the `--set`
/// overrides) with σ, and the update or registration that the method stands for.
fn params_for(base: &Params, sigma: NoiseSigma, method: Method) -> Params {
    let mut p = *base;
    p.noise_sigma = sigma;
    match method {
        Method::Own => p.flow.update = UpdateMode::Own,
        Method::Warp => p.registration = RegistrationMode::Warp,
        Method::Rigid => p.registration = RegistrationMode::Rigid,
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

/// All scans' points in one cloud, scan after scan.
fn merged_points(scans: &[WorldScan]) -> Vec<[f64; 3]> {
    scans.iter().flat_map(|s| s.points.clone()).collect()
}

/// Runs one method on the world-frame scans.
fn run_method(
    method: Method,
    scans: &[WorldScan],
    runner: &Runner,
    sigma: NoiseSigma,
) -> Result<Output> {
    if let Method::Peer(peer) = method {
        let peers = runner.peers.as_ref().context("no peer programs")?;
        return peers.run(peer, &merged_points(scans));
    }
    let params = params_for(&runner.base, sigma, method);
    let clock = Instant::now();
    let mut report = None;
    let points: Vec<[f64; 3]> = match method {
        Method::Noisy => merged_points(scans),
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
                points: merged_points(scans),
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
        Method::Own | Method::Consensus | Method::Warp | Method::Rigid => {
            let targets: Vec<usize> = (0..scans.len()).collect();
            let out = denoise(&inputs(scans), &targets, &params, &Silent)?;
            report = Some(out.report);
            out.positions.into_iter().flatten().collect()
        }
        Method::Pca => pca_projection(&merged_points(scans), runner.base.neighbors.k_min)?,
        Method::Peer(_) => unreachable!("handled above"),
    };
    Ok(Output {
        points,
        seconds: clock.elapsed().as_secs_f64(),
        report,
        notes: Vec::new(),
    })
}

/// Every method of `methods` on `scans`, evaluated against `truth`.
fn run_methods(
    scans: &[WorldScan],
    truth: &MeshIndex,
    eval: &EvalOptions,
    runner: &Runner,
    sigma: NoiseSigma,
    methods: &[Method],
) -> Vec<Cell> {
    methods
        .iter()
        .map(|&method| match run_method(method, scans, runner, sigma) {
            Ok(out) => Cell {
                method,
                result: Ok((
                    evaluate(&out.points, None, &GroundTruth::Mesh(truth), eval),
                    out.seconds,
                )),
                report: out.report,
                notes: out.notes,
            },
            Err(e) => Cell {
                method,
                result: Err(format!("{e:#}")),
                report: None,
                notes: Vec::new(),
            },
        })
        .collect()
}

/// Simulates `spec` on `mesh`, runs `methods` on the set and measures them.
fn synthetic_row(
    mesh: &Mesh,
    truth: &MeshIndex,
    spec: &SynthSpec,
    labels: RowLabels,
    runner: &Runner,
    opts: &Options,
    methods: &[Method],
) -> Result<Row> {
    let clock = Instant::now();
    let set = generate(mesh.clone(), spec)
        .with_context(|| format!("cannot simulate {}", spec.mesh_name))?;
    let scans = world_scans(&set);
    let spacing = set.scans.iter().map(|s| s.sample_spacing).sum::<f64>() / set.scans.len() as f64;
    let eval = EvalOptions {
        edge_distance: Some(EDGE_SPACINGS * spacing),
        seed: opts.seed,
        ..EvalOptions::default()
    };
    let sigma = match opts.sigma {
        SigmaMode::True => NoiseSigma::Given(set.sigma_abs),
        SigmaMode::Auto => NoiseSigma::Auto,
    };
    let cells = run_methods(&scans, truth, &eval, runner, sigma, methods);
    Ok(Row {
        shape: spec.mesh_name.clone(),
        noise: labels.noise,
        views: labels.views,
        misreg: labels.misreg,
        case: labels.case,
        warp_rms: set.scans.iter().map(|s| s.warp_rms).sum::<f64>() / set.scans.len() as f64,
        rays: spec.rays.0,
        points: set.total_points(),
        sigma: set.sigma_abs,
        views_per_point: set.mean_views_per_point,
        edge_distance: EDGE_SPACINGS * spacing,
        cells,
        seconds: clock.elapsed().as_secs_f64(),
    })
}

/// Rays per side giving about `per_view` points per view of the warp sections' turntable
/// on `mesh`, from the hit fraction of a small noiseless probe set.
fn rays_for(mesh: &Mesh, per_view: usize, seed: u64) -> Result<usize> {
    let probe = SynthSpec {
        views: Views::turntable(WARP_VIEWS),
        rays: (PROBE_RAYS, PROBE_RAYS),
        sigma: Sigma::Relative(0.0),
        seed,
        ..SynthSpec::default()
    };
    let set = generate(mesh.clone(), &probe).context("probe set")?;
    let hit = set.total_points() as f64 / (WARP_VIEWS * PROBE_RAYS * PROBE_RAYS) as f64;
    if hit <= 0.0 {
        bail!("the probe scans saw nothing of the mesh");
    }
    Ok(((per_view as f64 / hit).sqrt().round() as usize).clamp(8, MAX_RAYS_PER_SIDE))
}

/// The scan set of one warp-section row.
fn warp_spec(shape: &str, radius: f64, rays: usize, case: WarpCase, seed: u64) -> SynthSpec {
    let sigma = WARP_NOISE_PCT / 100.0;
    SynthSpec {
        views: Views::turntable(WARP_VIEWS),
        rays: (rays, rays),
        sigma: Sigma::Relative(sigma),
        warp: match case {
            WarpCase::Warp(k) => Some(Sigma::Relative(k * sigma)),
            WarpCase::Misreg => None,
        },
        misregistration: match case {
            WarpCase::Warp(_) => None,
            WarpCase::Misreg => Some((WARP_MISREG_DEG, WARP_MISREG_SIGMAS * sigma * radius)),
        },
        seed,
        mesh_name: shape.to_string(),
        ..SynthSpec::default()
    }
}

/// The warp sections' rows: every `--warp-shapes` shape in every `--warp-cases` case.
fn warp_rows(opts: &Options, runner: &Runner, root: &Path) -> Result<Vec<Row>> {
    let methods = with_peers(&Method::WARP, runner.peers.as_ref());
    let total = opts.warp_shapes.len() * opts.warp_cases.len();
    let mut rows = Vec::with_capacity(total);
    for shape in &opts.warp_shapes {
        let mesh = load_mesh(shape, root)?;
        let truth = MeshIndex::new(&mesh)?;
        let (_, radius) = mesh.bounding_sphere();
        let rays = rays_for(&mesh, opts.warp_points, opts.seed)
            .with_context(|| format!("{shape}: cannot size the rays"))?;
        for &case in &opts.warp_cases {
            let spec = warp_spec(shape, radius, rays, case, opts.seed);
            let labels = RowLabels {
                noise: noise_label(WARP_NOISE_PCT),
                views: format!("turntable{WARP_VIEWS}"),
                misreg: match case {
                    WarpCase::Warp(_) => Misreg::None.label().into(),
                    WarpCase::Misreg => format!("{WARP_MISREG_DEG}°, {WARP_MISREG_SIGMAS}σ"),
                },
                case: Some(case),
            };
            let row = synthetic_row(&mesh, &truth, &spec, labels, runner, opts, &methods)?;
            eprintln!(
                "{}",
                progress_line(rows.len() + 1, total, &row, row.seconds)
            );
            rows.push(row);
        }
    }
    Ok(rows)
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
        "[{index}/{total}] {} {} {} misreg {}",
        row.shape, row.noise, row.views, row.misreg
    );
    if let Some(WarpCase::Warp(_)) = row.case {
        let _ = write!(s, " warp {:.2}σ", row.warp_rms / row.sigma);
    }
    let _ = write!(
        s,
        ": {} points, {:.1} views/pt;",
        row.points, row.views_per_point
    );
    if let Some(d) = row.disagreement() {
        let _ = write!(s, " disagreement {d:.2}σ;");
    }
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
fn real_bunny(opts: &Options, runner: &Runner, root: &Path) -> Result<Row> {
    let clock = Instant::now();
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
    let methods = with_peers(&opts.methods, runner.peers.as_ref());
    let cells = run_methods(&scans, &truth, &eval, runner, NoiseSigma::Auto, &methods);
    // The σ the n-channel runs estimated (the same for every one of them).
    let estimated = cells
        .iter()
        .find_map(|c| c.report.as_ref().map(|r| r.sigma));
    let sigma = match estimated {
        Some(s) => s,
        None => {
            let mut p = params_for(&runner.base, NoiseSigma::Auto, Method::Consensus);
            p.flow.iterations = 0;
            let targets: Vec<usize> = (0..scans.len()).collect();
            denoise(&inputs(&scans), &targets, &p, &Silent)?
                .report
                .sigma
        }
    };
    Ok(Row {
        shape: "real bunny".into(),
        noise: "real".into(),
        views: format!("{} scans", scans.len()),
        misreg: "as registered".into(),
        case: None,
        warp_rms: 0.0,
        rays: 0,
        points: scans.iter().map(|s| s.points.len()).sum(),
        sigma,
        views_per_point: views_per_point(&scans)?,
        edge_distance: EDGE_SPACINGS * spacing,
        cells,
        seconds: clock.elapsed().as_secs_f64(),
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
- **consensus**: n channels with `Params::default()` as it is (`flow.update: consensus`,
  quadric heights of the other scans, robust fusion, no registration).
- **pca**: a plain baseline, not the flow: every point of the merged cloud projected onto
  the PCA plane of its k = `neighbors.k_min` (16) nearest points, itself included.
- **warp**, **rigid** (with `--methods`, and in the warp sections): consensus with
  `registration: warp` or `rigid`, the scans refined against each other before the flow.
- **jet**, **bilateral**, **mls**: the peer smoothers of `scripts/peers/` (CGAL, PCL;
  docs/peers.md) on the merged noisy cloud, when their programs are built.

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
≤ 0.25, and ≤ 0.35 near edges. Where the peer columns are present they are measured on
exactly the same data; the `pca` column is the in-house baseline.";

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

/// Shape, view set and the points of its set.
type PointCount = (String, String, usize);

struct Header<'a> {
    command: String,
    opts: &'a Options,
    params: &'a Params,
    peers: Option<&'a Peers>,
    elapsed_s: f64,
    synthetic_s: f64,
    warp_s: f64,
    cloud_s: f64,
    load_start: String,
    /// Read when the run starts, so a commit made during a long run does not show.
    commit: String,
    /// The hand-written intro: the file's, else [`DEFAULT_INTRO`] (none with `--only-warp`).
    intro: Option<String>,
    appendix: Option<String>,
    point_counts: Vec<PointCount>,
}

fn render(
    h: &Header,
    rows: &[Row],
    warp: &[Row],
    clouds: &[CloudRow],
    bunny: Option<&Row>,
) -> String {
    let o = h.opts;
    let mut md = String::new();
    let _ = writeln!(md, "# Results\n");
    let _ = writeln!(md, "- command: `{}`", h.command);
    let _ = writeln!(md, "- date: {}", today());
    let _ = writeln!(md, "- machine: {}", machine());
    let _ = writeln!(md, "- commit: {}", h.commit);
    let _ = write!(md, "- run time:");
    let mut parts = Vec::new();
    if o.main_table() {
        parts.push(format!(
            " {:.1} min for {} synthetic rows",
            h.synthetic_s / 60.0,
            rows.len()
        ));
    }
    if o.warp_rows {
        parts.push(format!(
            " {:.1} min for {} warp-section rows",
            h.warp_s / 60.0,
            warp.len()
        ));
    }
    if o.unstructured_rows {
        parts.push(format!(
            " {:.1} min for {} unstructured rows",
            h.cloud_s / 60.0,
            clouds.len()
        ));
    }
    md.push_str(&parts.join(","));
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
    if let Some(intro) = &h.intro {
        let _ = writeln!(md, "{INTRO_BEGIN}\n\n{intro}\n\n{INTRO_END}\n");
    }

    let _ = writeln!(md, "## Settings\n");
    if o.main_table() {
        main_settings(&mut md, h, rows);
    }
    let sigma_text = match o.sigma {
        _ if !o.main_table() && !o.warp_rows => {
            "`auto` and the true σ (the unstructured section runs both)"
        }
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
         moves: {}, fusion {} (Tukey cutoff {}), registration {}. Alone, merged and \
         consensus use these as they are (`flow.update: {}`); own sets `flow.update: own`, \
         warp and rigid set `registration: warp` and `rigid`.",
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
        match h.params.fusion.mode {
            FusionMode::Robust => "robust",
            FusionMode::Guarded => "guarded",
        },
        h.params.fusion.cutoff,
        registration_name(h.params.registration),
        match h.params.flow.update {
            UpdateMode::Own => "own",
            UpdateMode::Consensus => "consensus",
        },
    );
    if o.main_table() || o.warp_rows {
        let _ = writeln!(
            md,
            "- evaluation: `EvalOptions::default()` (100 000 surface samples, sharp edges at \
             30°), seed {}, `edge_distance` = {EDGE_SPACINGS} × the set's sample spacing \
             (angular step × mean range, the mean over its scans), the same for every method \
             of a row, peers included.",
            o.seed
        );
    } else {
        let _ = writeln!(
            md,
            "- evaluation: `EvalOptions::default()` (100 000 surface samples), seed {}.",
            o.seed
        );
    }
    peers_note(&mut md, h);
    md.push('\n');

    // Headline matrices: 1 % noise (or the first noise level), one per (views, misreg).
    let methods: Vec<Method> = with_peers(&o.methods, h.peers)
        .into_iter()
        .filter(|&m| m != Method::Noisy)
        .collect();
    if let (Some(&head_noise), false) = (o.noise_pct.first(), rows.is_empty()) {
        let _ = writeln!(
            md,
            "## At a glance: {} noise\n\nRMS ÷ noisy, and near-edge RMS ÷ noisy in brackets \
             (— where the mesh has no sharp edge). {DISAGREEMENT_TEXT}\n",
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
                let mut head = "| shape | points | views/pt | disagr. ÷ σ |".to_string();
                let mut rule = "|---|---:|---:|---:|".to_string();
                for m in &methods {
                    let _ = write!(head, " {} |", m.name());
                    rule.push_str("---:|");
                }
                let _ = writeln!(md, "{head}\n{rule}");
                for r in block {
                    let mut line = format!(
                        "| {} | {} | {:.2} | {} |",
                        r.shape,
                        r.points,
                        r.views_per_point,
                        fixed2(r.disagreement())
                    );
                    for &m in &methods {
                        let _ = write!(line, " {} |", ratio_cell(r, m));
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

    warp_sections(&mut md, warp, o.warp_points);
    cloud_section(&mut md, clouds, o, h.peers);

    if !rows.is_empty() {
        let _ = writeln!(md, "## All rows\n");
    }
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

/// The settings that only the main table's rows have: scanner, points, mis-registration.
fn main_settings(md: &mut String, h: &Header, rows: &[Row]) {
    let o = h.opts;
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
    misreg_note(md, rows, o);
}

/// The sections "Calibration warp" and "Mis-registration larger than σ" (the rows there are).
fn warp_sections(md: &mut String, rows: &[Row], points_per_view: usize) {
    let warped: Vec<&Row> = rows
        .iter()
        .filter(|r| matches!(r.case, Some(WarpCase::Warp(_))))
        .collect();
    let misregistered: Vec<&Row> = rows
        .iter()
        .filter(|r| r.case == Some(WarpCase::Misreg))
        .collect();
    let setup = format!(
        "Each row: a {WARP_VIEWS}-view turntable (`Views::turntable({WARP_VIEWS})`: two \
         interleaved rings at +20° and −15°), depth noise σ = {WARP_NOISE_PCT} % of the \
         bounding radius, rays per side chosen per shape for about {points_per_view} points \
         per view (the *rays* column). Methods: noisy, merged and consensus as in the main \
         table; **warp** and **rigid** are consensus with `registration: warp` and `rigid` \
         (the scans refined against each other before the flow); jet, bilateral and mls are \
         the peers. Cells: RMS ÷ noisy (near-edge RMS ÷ noisy). {DISAGREEMENT_TEXT} *row s*: \
         the whole row, simulation and evaluation included."
    );
    if !warped.is_empty() {
        let _ = writeln!(
            md,
            "## Calibration warp\n\n{setup} The poses are the true ones; every scan's ranges \
             carry a smooth depth bias (`SynthSpec::warp`: Legendre polynomials of degree \
             ≤ 2 in the image coordinates, random per scan) whose RMS over the scan's points \
             is the row's multiple of σ (*warp ÷ σ*: as achieved, the mean over the scans).\n"
        );
        warp_block(md, &warped);
    }
    if !misregistered.is_empty() {
        let bound = 2.0 * (WARP_MISREG_DEG.to_radians() / 2.0).sin() / (WARP_NOISE_PCT / 100.0)
            + WARP_MISREG_SIGMAS;
        let _ = writeln!(
            md,
            "## Mis-registration larger than σ\n\n{setup} No warp; every written pose is the \
             true one followed by a rotation of up to {WARP_MISREG_DEG}° about the \
             bounding-sphere centre and a translation of up to {WARP_MISREG_SIGMAS} σ: a point \
             on the bounding sphere moves by up to {bound:.1} σ.\n"
        );
        warp_block(md, &misregistered);
    }
}

/// One warp section: the matrix, a best-peer-against-Beltrami line per row, and per row
/// the detail table with what the registration and the peers reported.
fn warp_block(md: &mut String, rows: &[&Row]) {
    let Some(first) = rows.first() else {
        return;
    };
    let methods: Vec<Method> = first
        .cells
        .iter()
        .map(|c| c.method)
        .filter(|&m| m != Method::Noisy)
        .collect();
    let mut head =
        "| shape | case | rays | points | warp ÷ σ | disagr. ÷ σ | noisy RMS |".to_string();
    let mut rule = "|---|---|---:|---:|---:|---:|---:|".to_string();
    for m in &methods {
        let _ = write!(head, " {} |", m.name());
        rule.push_str("---:|");
    }
    let _ = writeln!(md, "{head} row s |\n{rule}---:|");
    for r in rows {
        let mut line = format!(
            "| {} | {} | {} | {} | {:.2} | {} | {} |",
            r.shape,
            r.case.map_or(String::new(), WarpCase::label),
            r.rays,
            r.points,
            r.warp_rms / r.sigma,
            fixed2(r.disagreement()),
            r.noisy().map_or("—".into(), |n| sig3(n.pred_to_gt.rms))
        );
        for &m in &methods {
            let _ = write!(line, " {} |", ratio_cell(r, m));
        }
        let _ = writeln!(md, "{line} {:.0} |", r.seconds);
    }
    md.push('\n');
    for r in rows {
        let _ = writeln!(md, "- {}", best_line(r));
    }
    md.push('\n');
    for r in rows {
        let _ = writeln!(
            md,
            "### {}, {}\n",
            r.shape,
            r.case.map_or(String::new(), WarpCase::label)
        );
        detail_table(md, std::slice::from_ref(r));
        let notes = row_notes(r);
        if !notes.is_empty() {
            let _ = writeln!(md, "{}\n", notes.join("\n"));
        }
    }
}

/// "best peer … ; best Beltrami … ; ratio" for one row.
fn best_line(r: &Row) -> String {
    let name = format!(
        "{}, {}",
        r.shape,
        r.case.map_or(String::new(), WarpCase::label)
    );
    let peer = r.best(|m| matches!(m, Method::Peer(_)));
    let flow = r.best(Method::is_beltrami);
    let describe = |(m, rms): (Method, f64)| {
        format!(
            "{} RMS {} ({} of noisy)",
            m.name(),
            sig3(rms),
            ratio(r.rms_ratio(m))
        )
    };
    match (peer, flow) {
        (Some(p), Some(b)) => format!(
            "{name}: best peer {}; best Beltrami {}; Beltrami ÷ peer {:.2}",
            describe(p),
            describe(b),
            b.1 / p.1
        ),
        (None, Some(b)) => format!("{name}: best Beltrami {} (no peer ran)", describe(b)),
        (Some(p), None) => format!("{name}: best peer {} (no Beltrami run)", describe(p)),
        (None, None) => format!("{name}: nothing ran"),
    }
}

/// What the registration did (warp, rigid) and what the peers said, one line each.
fn row_notes(r: &Row) -> Vec<String> {
    let mut notes = Vec::new();
    for c in &r.cells {
        if let Some(rep) = &c.report {
            if let Some(reg) = &rep.registration {
                let in_sigma = |v: Option<f64>| fixed2(v.map(|x| x / r.sigma));
                let largest = reg.scans.iter().map(|s| s.rms_move).fold(0.0, f64::max);
                notes.push(format!(
                    "- {}: registration residual {} σ before, {} σ after{}; largest RMS move \
                     of a scan {:.2} σ; disagreement after it {:.2} σ; {:.1} s of the \
                     method's {:.1} s.",
                    c.method.name(),
                    in_sigma(reg.residual_before),
                    in_sigma(reg.residual_after),
                    if reg.applied {
                        ", applied"
                    } else {
                        ", not applied (the scans kept as given)"
                    },
                    largest / r.sigma,
                    rep.disagreement / r.sigma,
                    rep.timings.registration_s,
                    c.result.as_ref().map_or(f64::NAN, |x| x.1)
                ));
            }
        }
        for n in &c.notes {
            notes.push(format!("- {}: {n}", c.method.name()));
        }
    }
    notes
}

/// What the *disagr. ÷ σ* column is.
const DISAGREEMENT_TEXT: &str = "*disagr. ÷ σ*: how far apart the scans are, the consensus \
run's measured disagreement (`DenoiseReport::disagreement`: the median over scan pairs of the \
median distance from one scan's points to the other's local plane, where they overlap) in \
units of the set's σ.";

/// RMS ÷ noisy, with the near-edge ratio in brackets where there is one.
fn ratio_cell(r: &Row, m: Method) -> String {
    match (r.rms_ratio(m), r.edge_ratio(m)) {
        (Some(a), Some(e)) => format!("{a:.3} ({e:.3})"),
        (Some(a), None) => format!("{a:.3}"),
        _ => "failed".into(),
    }
}

/// Two decimals, or — for nothing.
fn fixed2(v: Option<f64>) -> String {
    v.map_or("—".into(), |x| format!("{x:.2}"))
}

fn registration_name(r: RegistrationMode) -> &'static str {
    match r {
        RegistrationMode::Off => "off",
        RegistrationMode::Rigid => "rigid",
        RegistrationMode::Warp => "warp",
        RegistrationMode::RigidWarp => "rigid_warp",
        RegistrationMode::Auto => "auto",
    }
}

/// Which peer programs ran, how, and which were missing.
fn peers_note(md: &mut String, h: &Header) {
    let _ = match h.peers {
        None if h.opts.peers == PeerChoice::Off => writeln!(md, "- peers: off (`--no-peers`)."),
        None => writeln!(
            md,
            "- peers: not run (no `peer_jet`, `peer_bilateral`, `peer_mls` found; \
             scripts/peers/install.sh && scripts/peers/build.sh make them)."
        ),
        Some(p) => writeln!(
            md,
            "- peers: {} (docs/peers.md: CGAL jet and bilateral smoothing, PCL MLS, their \
             parameters fixed there), the programs of `{}`, each on the row's merged noisy \
             world-frame cloud, written to PLY and read back in the same order, \
             `--threads {}`. Their *s* is the program's own `seconds:` line (smoothing \
             only, no file I/O). They see one cloud, no poses and no σ.{}",
            p.available
                .iter()
                .map(|x| x.name())
                .collect::<Vec<_>>()
                .join(", "),
            p.dir
                .strip_prefix(env!("CARGO_MANIFEST_DIR"))
                .unwrap_or(&p.dir)
                .display(),
            p.threads,
            if p.available.len() < Peer::ALL.len() {
                " The others were not found."
            } else {
                ""
            }
        ),
    };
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
        "| shape | points | σ | views/pt | disagr. ÷ σ | method | RMS | RMS ÷ noisy | \
         edge ÷ noisy | Chamfer ×10⁴ | P2M ×10⁴ | s |\n\
         |---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"
    );
    for r in rows {
        let mut first = true;
        for c in &r.cells {
            let lead = if first {
                format!(
                    "| {} | {} | {} | {:.2} | {} |",
                    r.shape,
                    r.points,
                    sig3(r.sigma),
                    r.views_per_point,
                    fixed2(r.disagreement())
                )
            } else {
                "| | | | | |".to_string()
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

/// A method of the unstructured section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CloudMethod {
    /// The noisy cloud itself.
    Noisy,
    /// Beltrami, one channel, `noise_sigma: auto`.
    Auto,
    /// Beltrami, one channel, `noise_sigma` = the true σ.
    Truth,
    Peer(Peer),
}

impl CloudMethod {
    fn name(self) -> &'static str {
        match self {
            CloudMethod::Noisy => "noisy",
            CloudMethod::Auto => "beltrami σ auto",
            CloudMethod::Truth => "beltrami σ true",
            CloudMethod::Peer(p) => p.name(),
        }
    }

    /// A short name for the progress line.
    fn short(self) -> &'static str {
        match self {
            CloudMethod::Noisy => "noisy",
            CloudMethod::Auto => "auto",
            CloudMethod::Truth => "true",
            CloudMethod::Peer(p) => p.name(),
        }
    }
}

/// One method's measurement on one cloud (P2M, Chamfer ×10⁴ and its seconds), or why not.
struct CloudCell {
    method: CloudMethod,
    result: std::result::Result<(EvalReport, f64), String>,
}

/// One row of the unstructured section: one cloud, every method.
struct CloudRow {
    shape: String,
    noise_pct: f64,
    points: usize,
    /// The true σ per axis, world units.
    sigma: f64,
    /// The pipeline's `noise_sigma: auto` estimate (`DenoiseReport::sigma`), or the error.
    estimate: std::result::Result<f64, String>,
    cells: Vec<CloudCell>,
    seconds: f64,
}

impl CloudRow {
    fn ratio(&self) -> Option<f64> {
        self.estimate.as_ref().ok().map(|e| e / self.sigma)
    }

    fn metric(&self, m: CloudMethod, f: fn(&EvalReport) -> f64) -> Option<f64> {
        self.cells
            .iter()
            .find(|c| c.method == m)
            .and_then(|c| c.result.as_ref().ok())
            .map(|(e, _)| f(e))
    }
}

fn p2m(e: &EvalReport) -> f64 {
    e.p2m_1e4.unwrap_or(f64::NAN)
}

fn chamfer(e: &EvalReport) -> f64 {
    e.chamfer_l2_1e4
}

/// Beltrami on one unstructured cloud, as `beltrami denoise cloud.ply --sigma ...` runs it:
/// one channel, identity pose (the sensor at the world origin), `base` with `sigma`.
fn denoise_cloud(
    points: &[[f64; 3]],
    base: &Params,
    sigma: NoiseSigma,
    iterations: Option<usize>,
) -> Result<(Vec<[f64; 3]>, DenoiseReport, f64)> {
    let mut params = *base;
    params.noise_sigma = sigma;
    if let Some(t) = iterations {
        params.flow.iterations = t;
    }
    let input = ScanInput {
        name: "cloud",
        points,
        sensor: [0.0; 3],
        rotation: IDENTITY_ROTATION,
        weight: None,
        sigma: None,
    };
    let clock = Instant::now();
    let out = denoise(&[input], &[0], &params, &Silent)?;
    let seconds = clock.elapsed().as_secs_f64();
    Ok((
        out.positions.into_iter().flatten().collect(),
        out.report,
        seconds,
    ))
}

/// The section's methods: noisy, beltrami with σ auto and with the true σ, the peers found.
fn cloud_methods(peers: Option<&Peers>) -> Vec<CloudMethod> {
    let mut m = vec![CloudMethod::Noisy, CloudMethod::Auto, CloudMethod::Truth];
    m.extend(
        peers
            .iter()
            .flat_map(|p| p.available.iter())
            .map(|&p| CloudMethod::Peer(p)),
    );
    m
}

/// One cloud: `points` Poisson-disk samples of `mesh` with σ = `noise_pct` % of the radius,
/// every method run and measured (with `--sigma-only`: only the σ estimate).
fn cloud_row(
    shape: &str,
    mesh: &Mesh,
    truth: &MeshIndex,
    noise_pct: f64,
    runner: &Runner,
    opts: &Options,
) -> Result<CloudRow> {
    let clock = Instant::now();
    let spec = CloudSpec {
        sampling: Sampling::Poisson,
        points: opts.cloud_points,
        sigma: Sigma::Relative(noise_pct / 100.0),
        seed: opts.seed,
        mesh_name: shape.to_string(),
    };
    let cloud =
        generate_cloud(mesh.clone(), &spec).with_context(|| format!("cannot sample {shape}"))?;
    let mut row = CloudRow {
        shape: shape.to_string(),
        noise_pct,
        points: cloud.points.len(),
        sigma: cloud.sigma_abs,
        estimate: Err("not run".into()),
        cells: Vec::new(),
        seconds: 0.0,
    };
    if opts.sigma_only {
        row.estimate = denoise_cloud(&cloud.points, &runner.base, NoiseSigma::Auto, Some(0))
            .map(|(_, r, _)| r.sigma)
            .map_err(|e| format!("{e:#}"));
        row.seconds = clock.elapsed().as_secs_f64();
        return Ok(row);
    }
    let eval = EvalOptions {
        edge_distance: Some(EDGE_SPACINGS * median_spacing(&cloud.points)?),
        seed: opts.seed,
        ..EvalOptions::default()
    };
    for method in cloud_methods(runner.peers.as_ref()) {
        let output: Result<(Vec<[f64; 3]>, f64)> = match method {
            CloudMethod::Noisy => Ok((cloud.points.clone(), 0.0)),
            CloudMethod::Auto => {
                let run = denoise_cloud(&cloud.points, &runner.base, NoiseSigma::Auto, None);
                row.estimate = match &run {
                    Ok((_, r, _)) => Ok(r.sigma),
                    Err(e) => Err(format!("{e:#}")),
                };
                run.map(|(p, _, s)| (p, s))
            }
            CloudMethod::Truth => denoise_cloud(
                &cloud.points,
                &runner.base,
                NoiseSigma::Given(cloud.sigma_abs),
                None,
            )
            .map(|(p, _, s)| (p, s)),
            CloudMethod::Peer(peer) => match runner.peers.as_ref() {
                Some(peers) => peers
                    .run(peer, &cloud.points)
                    .map(|o| (o.points, o.seconds)),
                None => Err(anyhow::anyhow!("no peer programs")),
            },
        };
        row.cells.push(CloudCell {
            method,
            result: output
                .map(|(points, secs)| {
                    (
                        evaluate(&points, None, &GroundTruth::Mesh(truth), &eval),
                        secs,
                    )
                })
                .map_err(|e| format!("{e:#}")),
        });
    }
    row.seconds = clock.elapsed().as_secs_f64();
    Ok(row)
}

/// `σ auto 3.66e-2 ÷ true 1.00e-2 = 3.66`, or why there is no estimate.
fn estimate_text(r: &CloudRow) -> String {
    match &r.estimate {
        Ok(e) => format!(
            "σ auto {} ÷ true {} = {:.2}",
            sig3(*e),
            sig3(r.sigma),
            e / r.sigma
        ),
        Err(e) => format!("σ auto failed ({e})"),
    }
}

/// The progress line of an unstructured row (stderr).
fn cloud_progress(index: usize, total: usize, r: &CloudRow) -> String {
    let mut s = format!(
        "[{index}/{total}] unstructured {} {}: {} points; {}",
        r.shape,
        noise_label(r.noise_pct),
        r.points,
        estimate_text(r)
    );
    if !r.cells.is_empty() {
        s.push_str("; P2M ×1e4");
        for c in &r.cells {
            match &c.result {
                Ok((e, _)) => {
                    let _ = write!(s, " {} {}", c.method.short(), sig3(p2m(e)));
                }
                Err(e) => {
                    let _ = write!(s, " {} failed ({e})", c.method.short());
                }
            }
        }
    }
    let _ = write!(s, "  [{:.0} s]", r.seconds);
    s
}

/// The unstructured section's rows: every `--unstructured-shapes` shape at every
/// `--unstructured-noise` level.
fn cloud_rows(opts: &Options, runner: &Runner, root: &Path) -> Result<Vec<CloudRow>> {
    let total = opts.cloud_shapes.len() * opts.cloud_noise_pct.len();
    let mut rows = Vec::with_capacity(total);
    for shape in &opts.cloud_shapes {
        let mesh = load_mesh(shape, root)?;
        let truth = MeshIndex::new(&mesh)?;
        for &noise in &opts.cloud_noise_pct {
            let row = cloud_row(shape, &mesh, &truth, noise, runner, opts)?;
            eprintln!("{}", cloud_progress(rows.len() + 1, total, &row));
            rows.push(row);
        }
    }
    Ok(rows)
}

/// The section "Single unstructured clouds".
fn cloud_section(md: &mut String, rows: &[CloudRow], o: &Options, peers: Option<&Peers>) {
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Single unstructured clouds\n\nEach row: one cloud of {} Poisson-disk samples of \
         the shape's mesh (`beltrami::lab::cloud`, `beltrami synth --unstructured poisson`: \
         sample elimination from 5× uniform candidates, Yuksel 2015), with isotropic 3D \
         Gaussian noise of σ per axis = the row's percentage of the bounding-sphere radius; \
         no sensor, no scan structure, seed {}. The shapes `tube` (wall 4 % of the radius), \
         `chair` (legs 5 %) and `plate` (4 % thick) have parts thinner than 5 σ at 1 %. \
         **beltrami** runs as `beltrami denoise cloud.ply --sigma auto` (or `--sigma` the \
         true σ) would: one channel, identity pose, the parameters of the settings above \
         with `noise_sigma` = `auto` or the true σ. *σ auto* is the σ the pipeline used with \
         `auto` (`DenoiseReport::sigma`) and *÷ true* its ratio to the true σ.{} Cells: \
         P2M ×10⁴ (Chamfer ×10⁴ in brackets), the literature's unit-sphere numbers \
         (`docs/metrics.md`; the mesh's bounding sphere, 100 000 surface samples).\n",
        o.cloud_points,
        o.seed,
        match peers {
            Some(_) => " The peers run on the same noisy cloud.",
            None => "",
        }
    );
    // σ auto ÷ true: shapes × noise levels.
    let mut shapes: Vec<&str> = Vec::new();
    for r in rows {
        if !shapes.contains(&r.shape.as_str()) {
            shapes.push(&r.shape);
        }
    }
    let mut levels: Vec<f64> = Vec::new();
    for r in rows {
        if !levels.contains(&r.noise_pct) {
            levels.push(r.noise_pct);
        }
    }
    levels.sort_by(f64::total_cmp);
    let _ = writeln!(md, "**σ auto ÷ true σ**\n");
    let mut head = "| shape |".to_string();
    let mut rule = "|---|".to_string();
    for &l in &levels {
        let _ = write!(head, " {} |", noise_label(l));
        rule.push_str("---:|");
    }
    let _ = writeln!(md, "{head}\n{rule}");
    for &shape in &shapes {
        let mut line = format!("| {shape} |");
        for &l in &levels {
            let cell = rows
                .iter()
                .find(|r| r.shape == shape && r.noise_pct == l)
                .map_or("".to_string(), |r| match r.ratio() {
                    Some(x) => format!("{x:.2}"),
                    None => "failed".into(),
                });
            let _ = write!(line, " {cell} |");
        }
        let _ = writeln!(md, "{line}");
    }
    md.push('\n');
    if o.sigma_only {
        let _ = writeln!(
            md,
            "(`--sigma-only`: the estimate alone, `flow.iterations: 0`; no method run.)\n"
        );
        return;
    }
    let methods: Vec<CloudMethod> = rows
        .first()
        .map(|r| r.cells.iter().map(|c| c.method).collect())
        .unwrap_or_default();
    // Mean P2M (and Chamfer) over the 1 % rows.
    let one: Vec<&CloudRow> = rows
        .iter()
        .filter(|r| (r.noise_pct - 1.0).abs() < 1e-12)
        .collect();
    if !one.is_empty() {
        let _ = writeln!(
            md,
            "**Mean over the {} rows at 1 %** (P2M ×10⁴, Chamfer ×10⁴ in brackets; a method \
             that failed on a row is left out of its mean, and the count says so)\n",
            one.len()
        );
        let mut head = "|".to_string();
        let mut rule = "|".to_string();
        let mut line = "|".to_string();
        for &m in &methods {
            let _ = write!(head, " {} |", m.name());
            rule.push_str("---:|");
            let p: Vec<f64> = one.iter().filter_map(|r| r.metric(m, p2m)).collect();
            let c: Vec<f64> = one.iter().filter_map(|r| r.metric(m, chamfer)).collect();
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let mut cell = if p.is_empty() {
                "—".to_string()
            } else {
                format!("{} ({})", sig3(mean(&p)), sig3(mean(&c)))
            };
            if p.len() < one.len() {
                let _ = write!(cell, " [{} of {}]", p.len(), one.len());
            }
            let _ = write!(line, " {cell} |");
        }
        let _ = writeln!(md, "{head}\n{rule}\n{line}\n");
    }
    let mut head = "| shape | σ | points | true σ | σ auto | ÷ true |".to_string();
    let mut rule = "|---|---:|---:|---:|---:|---:|".to_string();
    for &m in &methods {
        let _ = write!(head, " {} |", m.name());
        rule.push_str("---:|");
    }
    let _ = writeln!(md, "**Every row**\n\n{head}\n{rule}");
    for &shape in &shapes {
        for r in rows.iter().filter(|r| r.shape == shape) {
            let mut line = format!(
                "| {} | {} | {} | {} | {} | {} |",
                r.shape,
                noise_label(r.noise_pct),
                r.points,
                sig3(r.sigma),
                r.estimate
                    .as_ref()
                    .map_or("failed".to_string(), |e| sig3(*e)),
                r.ratio().map_or("—".to_string(), |x| format!("{x:.2}"))
            );
            for &m in &methods {
                let cell = match (r.metric(m, p2m), r.metric(m, chamfer)) {
                    (Some(p), Some(c)) => format!("{} ({})", sig3(p), sig3(c)),
                    _ => "failed".to_string(),
                };
                let _ = write!(line, " {cell} |");
            }
            let _ = writeln!(md, "{line}");
        }
    }
    md.push('\n');
    let failures: Vec<String> = rows
        .iter()
        .flat_map(|r| {
            let estimate = r
                .estimate
                .as_ref()
                .err()
                .map(|e| format!("{} {}: σ auto: {e}", r.shape, noise_label(r.noise_pct)));
            estimate.into_iter().chain(r.cells.iter().filter_map(|c| {
                c.result.as_ref().err().map(|e| {
                    format!(
                        "{} {}: {}: {e}",
                        r.shape,
                        noise_label(r.noise_pct),
                        c.method.name()
                    )
                })
            }))
        })
        .collect();
    if !failures.is_empty() {
        let _ = writeln!(md, "Failures:\n");
        for f in failures {
            let _ = writeln!(md, "- {f}");
        }
        md.push('\n');
    }
}

/// The main table's rows: every shape, noise level, view set and mis-registration.
fn main_rows(opts: &Options, runner: &Runner, root: &Path) -> Result<(Vec<Row>, Vec<PointCount>)> {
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
    let methods = with_peers(&opts.methods, runner.peers.as_ref());
    let mut rows: Vec<Row> = Vec::with_capacity(total);
    let mut point_counts: Vec<PointCount> = Vec::new();
    for shape in &opts.shapes {
        let mesh = load_mesh(shape, root)?;
        let truth = MeshIndex::new(&mesh)?;
        let (_, radius) = mesh.bounding_sphere();
        for &noise in &opts.noise_pct {
            for &v in &opts.views {
                for &m in opts.misreg.iter().filter(|&&m| wanted(noise, m)) {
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
                    let labels = RowLabels {
                        noise: noise_label(noise),
                        views: v.label(),
                        misreg: m.label().into(),
                        case: None,
                    };
                    let row = synthetic_row(&mesh, &truth, &spec, labels, runner, opts, &methods)?;
                    if !point_counts
                        .iter()
                        .any(|(s, l, _)| s == shape && *l == v.label())
                    {
                        point_counts.push((shape.clone(), v.label(), row.points));
                    }
                    eprintln!(
                        "{}",
                        progress_line(rows.len() + 1, total, &row, row.seconds)
                    );
                    rows.push(row);
                }
            }
        }
    }
    Ok((rows, point_counts))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let opts = parse_args(&args)?;
    if let Some(n) = opts.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot set up the thread pool")?;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let runner = Runner {
        base: build_params(&opts.sets)?,
        peers: Peers::find(&opts.peers, root, rayon::current_num_threads())?,
    };
    let command = std::iter::once("cargo run --release --example results_table --".to_string())
        .chain(args.iter().map(|a| quote(a)))
        .collect::<Vec<_>>()
        .join(" ");
    let start = Instant::now();
    let load_start = load_average();
    let commit = git_commit(root);

    let (rows, point_counts) = if opts.main_table() {
        main_rows(&opts, &runner, root)?
    } else {
        (Vec::new(), Vec::new())
    };
    let synthetic_s = start.elapsed().as_secs_f64();
    let warp = if opts.warp_rows {
        warp_rows(&opts, &runner, root)?
    } else {
        Vec::new()
    };
    let warp_s = start.elapsed().as_secs_f64() - synthetic_s;
    let clouds = if opts.unstructured_rows {
        cloud_rows(&opts, &runner, root)?
    } else {
        Vec::new()
    };
    let cloud_s = start.elapsed().as_secs_f64() - synthetic_s - warp_s;
    let bunny = if opts.real_bunny && opts.main_table() {
        let row = real_bunny(&opts, &runner, root)?;
        eprintln!("{}", progress_line(1, 1, &row, row.seconds));
        Some(row)
    } else {
        None
    };
    let elapsed_s = start.elapsed().as_secs_f64();
    eprintln!(
        "main rows {:.1} min, warp rows {:.1} min, unstructured rows {:.1} min, all {:.1} min",
        synthetic_s / 60.0,
        warp_s / 60.0,
        cloud_s / 60.0,
        elapsed_s / 60.0
    );

    let header = Header {
        command,
        opts: &opts,
        params: &runner.base,
        peers: runner.peers.as_ref(),
        elapsed_s,
        synthetic_s,
        warp_s,
        cloud_s,
        load_start,
        commit,
        intro: existing_intro(opts.out.as_deref())
            .or_else(|| opts.main_table().then(|| DEFAULT_INTRO.to_string())),
        appendix: existing_block(opts.out.as_deref(), APPENDIX_BEGIN, APPENDIX_END),
        point_counts,
    };
    let md = render(&header, &rows, &warp, &clouds, bunny.as_ref());
    match &opts.out {
        Some(path) => {
            std::fs::write(path, md).with_context(|| format!("cannot write {}", path.display()))?
        }
        None => print!("{md}"),
    }
    Ok(())
}
