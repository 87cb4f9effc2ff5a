//! `beltrami synth`: a virtual range scanner that writes a registered scan set with its
//! ground truth and a ready-to-run config (see `beltrami::synth`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::builder::PossibleValuesParser;

use beltrami::io::ply::{read_ply, ReadOptions};
use beltrami::lab::cloud::{generate_cloud, CloudSpec, Sampling};
use beltrami::mesh::Mesh;
use beltrami::synth::{generate, Sigma, SynthSpec, Views, DEFAULT_TURNTABLE_ELEVATIONS_DEG};

/// Simulate registered range scans of a mesh, with known ground truth; or, with
/// --unstructured, one unstructured cloud sampled from it.
///
/// Writes scans/<name>.ply (noisy, sensor frame), clean/<name>.ply, clean_world.ply,
/// gt.ply, set.yaml (run it with `beltrami run DIR/set.yaml`) and meta.json into DIR.
/// With --unstructured: cloud.ply (noisy), clean.ply, gt.ply, set.yaml and meta.json.
/// The same arguments and seed give byte-identical files.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["shape", "mesh"])))]
pub struct SynthArgs {
    /// Built-in shape to scan (tube, chair, plate: thin parts, 4–5 % of the radius).
    #[arg(long, value_name = "NAME", value_parser = PossibleValuesParser::new(Mesh::BUILTIN_NAMES))]
    pub shape: Option<String>,
    /// Triangle mesh PLY file to scan (needs a `face` element).
    #[arg(long, value_name = "FILE.ply")]
    pub mesh: Option<PathBuf>,
    /// No scanner: one cloud of --points samples of the surface, `uniform` (over the area)
    /// or `poisson` (Poisson disk, by sample elimination), with isotropic 3D Gaussian noise
    /// of σ --noise per axis.
    #[arg(
        long,
        value_name = "METHOD",
        value_parser = PossibleValuesParser::new(["poisson", "uniform"]),
        conflicts_with_all = [
            "views", "turntable", "elevation", "distance", "rays", "fov", "range_exponent",
            "grazing_exponent", "outliers", "misregister", "warp",
        ]
    )]
    pub unstructured: Option<String>,
    /// Points of the --unstructured cloud.
    #[arg(
        long,
        value_name = "N",
        requires = "unstructured",
        default_value_t = 10_000
    )]
    pub points: usize,
    /// N sensors on one ring around the vertical (y) axis.
    #[arg(long, value_name = "N", conflicts_with = "turntable")]
    pub views: Option<usize>,
    /// N sensors on a turntable's elevation rings (the default, with 12 views).
    #[arg(long, value_name = "N")]
    pub turntable: Option<usize>,
    /// Elevation in degrees: of the ring with --views (default 0), or a comma-separated
    /// list of ring elevations with --turntable (default 20,-15).
    #[arg(long, value_name = "DEG[,DEG...]", allow_hyphen_values = true)]
    pub elevation: Option<String>,
    /// Sensor distance from the mesh's bounding-sphere centre, world units (default 3
    /// bounding radii).
    #[arg(long, value_name = "D")]
    pub distance: Option<f64>,
    /// Rays per side of each sensor's angular grid.
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub rays: usize,
    /// Full field of view per side, degrees (default: just covers the bounding sphere).
    #[arg(long, value_name = "DEG")]
    pub fov: Option<f64>,
    /// Depth noise σ along the rays (with --unstructured: per axis): world units (0.002),
    /// or with a trailing % relative to the bounding-sphere radius (1%).
    #[arg(long, value_name = "SIGMA|P%", default_value = "1%")]
    pub noise: String,
    /// Let σ grow with range: σ·(range / reference range)^A.
    #[arg(long, value_name = "A", allow_hyphen_values = true)]
    pub range_exponent: Option<f64>,
    /// Let σ grow at grazing incidence: σ·(1 / max(cos θ, 0.2))^B.
    #[arg(long, value_name = "B", allow_hyphen_values = true)]
    pub grazing_exponent: Option<f64>,
    /// Fraction of points that are outliers (0.02 or 2%), displaced along their ray by up to
    /// ±0.1 bounding radii.
    #[arg(long, value_name = "FRACTION", default_value = "0")]
    pub outliers: String,
    /// Perturb the written poses by a random rotation of up to DEG degrees and a
    /// translation of up to T (world units, or with % relative to the bounding radius).
    #[arg(long, value_name = "DEG,T")]
    pub misregister: Option<String>,
    /// Calibration warp: give each scan a smooth depth bias along its rays, a random
    /// quadratic in its image coordinates (Legendre, degree ≤ 2) with this RMS over its
    /// points: world units (0.002), or with a trailing % relative to the bounding-sphere
    /// radius (0.8%). The coefficients are in meta.json; the noise draws do not change.
    #[arg(long, value_name = "RMS|P%")]
    pub warp: Option<String>,
    /// Seed of all randomness.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created if needed).
    #[arg(short = 'o', long = "out", value_name = "DIR")]
    pub out: PathBuf,
}

/// A number, or with a trailing `%` a fraction of something.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Amount {
    Absolute(f64),
    Relative(f64),
}

fn parse_amount(text: &str, what: &str) -> Result<Amount> {
    let t = text.trim();
    let (number, relative) = match t.strip_suffix('%') {
        Some(n) => (n.trim(), true),
        None => (t, false),
    };
    let v: f64 = number
        .parse()
        .with_context(|| format!("{what}: '{text}' is not a number (or a percentage)"))?;
    if !(v.is_finite() && v >= 0.0) {
        bail!("{what}: '{text}' must be a finite number >= 0");
    }
    Ok(if relative {
        Amount::Relative(v / 100.0)
    } else {
        Amount::Absolute(v)
    })
}

fn parse_elevations(text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("--elevation: '{}' is not a number", s.trim()))
        })
        .collect()
}

fn load_mesh(args: &SynthArgs) -> Result<(Mesh, String)> {
    if let Some(name) = &args.shape {
        let mesh =
            Mesh::builtin(name).with_context(|| format!("unknown built-in shape '{name}'"))?;
        return Ok((mesh, name.clone()));
    }
    let Some(path) = &args.mesh else {
        bail!("give --shape NAME or --mesh FILE.ply");
    };
    let cloud = read_ply(path, &ReadOptions { want_faces: true })
        .with_context(|| format!("cannot read the mesh {}", path.display()))?;
    let mesh = Mesh::from_ply(&cloud)
        .with_context(|| format!("{} is not a usable triangle mesh", path.display()))?;
    Ok((mesh, path.display().to_string()))
}

/// `v` with six significant digits, in plain notation for everyday magnitudes.
fn sig6(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || !a.is_finite() {
        return format!("{v}");
    }
    if !(1e-4..1e6).contains(&a) {
        return format!("{v:.5e}");
    }
    let decimals = (5 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.decimals$}")
}

/// `beltrami synth --unstructured`: one cloud, no scanner.
fn run_unstructured(args: &SynthArgs, method: &str, start: Instant) -> Result<i32> {
    let (mesh, mesh_name) = load_mesh(args)?;
    let (_, radius) = mesh.bounding_sphere();
    let sampling = Sampling::from_name(method)
        .with_context(|| format!("--unstructured: '{method}' is not poisson or uniform"))?;
    let sigma = match parse_amount(&args.noise, "--noise")? {
        Amount::Absolute(v) => Sigma::Absolute(v),
        Amount::Relative(f) => Sigma::Relative(f),
    };
    let spec = CloudSpec {
        sampling,
        points: args.points,
        sigma,
        seed: args.seed,
        mesh_name: mesh_name.clone(),
    };
    let cloud = generate_cloud(mesh, &spec).context("cannot generate the cloud")?;
    cloud
        .write(&args.out)
        .with_context(|| format!("cannot write the cloud to {}", args.out.display()))?;
    println!(
        "wrote {} {} points of {} to {} in {:.2} s",
        cloud.points.len(),
        match sampling {
            Sampling::Poisson => "Poisson-disk",
            Sampling::Uniform => "uniform",
        },
        mesh_name,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    println!(
        "  noise sigma {} world units per axis ({:.3} % of the bounding radius {}), isotropic",
        sig6(cloud.sigma_abs),
        100.0 * cloud.sigma_abs / radius,
        sig6(radius)
    );
    println!(
        "  cloud: {}  truth: {}  (beltrami eval --pred {} --gt {})",
        args.out.join("cloud.ply").display(),
        args.out.join("gt.ply").display(),
        args.out.join("cloud.ply").display(),
        args.out.join("gt.ply").display()
    );
    println!(
        "  config: {}  (beltrami run {})",
        args.out.join("set.yaml").display(),
        args.out.join("set.yaml").display()
    );
    Ok(0)
}

/// Runs `beltrami synth`; returns the exit code.
pub fn run(args: SynthArgs) -> Result<i32> {
    let start = Instant::now();
    if let Some(method) = &args.unstructured {
        return run_unstructured(&args, method, start);
    }
    let (mesh, mesh_name) = load_mesh(&args)?;
    let (_, radius) = mesh.bounding_sphere();

    let views = match (args.views, args.turntable) {
        (Some(_), Some(_)) => bail!("give --views or --turntable, not both"),
        (Some(count), None) => {
            let elevation_deg = match &args.elevation {
                None => 0.0,
                Some(text) => match parse_elevations(text)?.as_slice() {
                    [e] => *e,
                    _ => bail!("--elevation: a ring (--views) takes one elevation"),
                },
            };
            Views::Ring {
                count,
                elevation_deg,
                distance: args.distance,
            }
        }
        (None, count) => Views::Turntable {
            count: count.unwrap_or(12),
            elevations_deg: match &args.elevation {
                None => DEFAULT_TURNTABLE_ELEVATIONS_DEG.to_vec(),
                Some(text) => parse_elevations(text)?,
            },
            distance: args.distance,
        },
    };
    let sigma = match parse_amount(&args.noise, "--noise")? {
        Amount::Absolute(v) => Sigma::Absolute(v),
        Amount::Relative(f) => Sigma::Relative(f),
    };
    let outlier_fraction = match parse_amount(&args.outliers, "--outliers")? {
        Amount::Absolute(v) | Amount::Relative(v) => v,
    };
    let misregistration = match &args.misregister {
        None => None,
        Some(text) => {
            let Some((deg, t)) = text.split_once(',') else {
                bail!("--misregister: expected DEG,T (for example 0.5,0.001), got '{text}'");
            };
            let deg = match parse_amount(deg, "--misregister angle")? {
                Amount::Absolute(d) => d,
                Amount::Relative(_) => bail!("--misregister: the angle is in degrees, not a %"),
            };
            let t = match parse_amount(t, "--misregister translation")? {
                Amount::Absolute(t) => t,
                Amount::Relative(f) => f * radius,
            };
            Some((deg, t))
        }
    };
    let warp = match &args.warp {
        None => None,
        Some(text) => Some(match parse_amount(text, "--warp")? {
            Amount::Absolute(v) => Sigma::Absolute(v),
            Amount::Relative(f) => Sigma::Relative(f),
        }),
    };
    let spec = SynthSpec {
        views,
        rays: (args.rays, args.rays),
        fov_deg: args.fov,
        sigma,
        range_exponent: args.range_exponent,
        grazing_exponent: args.grazing_exponent,
        outlier_fraction,
        misregistration,
        warp,
        seed: args.seed,
        mesh_name: mesh_name.clone(),
    };

    let set = generate(mesh, &spec).context("cannot generate the scan set")?;
    set.write(&args.out)
        .with_context(|| format!("cannot write the scan set to {}", args.out.display()))?;

    println!(
        "wrote {} scans ({} points) of {} to {} in {:.2} s",
        set.scans.len(),
        set.total_points(),
        mesh_name,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    println!(
        "  noise sigma {} world units ({:.3} % of the bounding radius {})",
        sig6(set.sigma_abs),
        100.0 * set.sigma_abs / radius,
        sig6(radius)
    );
    println!("  mean views per point {:.2}", set.mean_views_per_point);
    if let Some((deg, t)) = misregistration {
        println!(
            "  written poses perturbed by up to {deg}° and {} world units",
            sig6(t)
        );
    }
    if warp.is_some() {
        let rms: Vec<f64> = set.scans.iter().map(|s| s.warp_rms).collect();
        let mean = rms.iter().sum::<f64>() / rms.len().max(1) as f64;
        println!(
            "  calibration warp: depth bias RMS {} world units per scan ({:.3} % of the \
             bounding radius; coefficients in meta.json)",
            sig6(mean),
            100.0 * mean / radius
        );
    }
    println!(
        "  config: {}  (beltrami run {})",
        args.out.join("set.yaml").display(),
        args.out.join("set.yaml").display()
    );
    Ok(0)
}
