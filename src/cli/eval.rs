//! `beltrami eval`: accuracy of a denoised cloud against a ground-truth mesh or cloud, and
//! (`--inter-scan`) how well the scans of a set agree with each other, which needs no
//! ground truth.
//!
//! Reads the PLY files, runs [`beltrami::eval::evaluate`] and/or
//! [`beltrami::interscan::inter_scan_residual`], prints tables and optionally writes the
//! report as JSON. The metrics are defined in docs/metrics.md.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use beltrami::eval::{evaluate, DistanceStats, EvalOptions, EvalReport, GroundTruth};
use beltrami::interscan::{inter_scan_residual, InterScan};
use beltrami::io::ply::{read_ply, ColumnData, PlyCloud, ReadOptions};
use beltrami::mesh::{Mesh, MeshIndex};

/// Compare a denoised cloud with the ground truth (a mesh, or a clean cloud), or measure
/// how well the scans of a set agree where they overlap (--inter-scan).
///
/// Distances are reported in world units both ways, plus the literature's unit-sphere
/// Chamfer and point-to-mesh numbers (×10⁴), errors near sharp edges and normal errors.
/// The inter-scan residual is the median distance from points of one scan to the local
/// planes of another, averaged over the overlapping pairs. See docs/metrics.md.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The prediction (denoised cloud); normals are read from nx, ny, nz when present.
    /// With --inter-scan, one file split into scans by its `scan_index` vertex property
    /// (beltrami's merged output has one), or several files, one scan each, all in one
    /// frame.
    #[arg(long, value_name = "FILE.ply", num_args = 1.., required = true)]
    pub pred: Vec<PathBuf>,
    /// The ground truth: a mesh when the file has faces, else a clean cloud. Required
    /// unless --inter-scan is given.
    #[arg(long, value_name = "FILE.ply")]
    pub gt: Option<PathBuf>,
    /// Measure the inter-scan residual of the --pred scans (no ground truth needed).
    #[arg(long)]
    pub inter_scan: bool,
    /// Also write the report as JSON to this file.
    #[arg(long, value_name = "FILE.json")]
    pub json: Option<PathBuf>,
    /// Radius (world units) of the near-sharp-edge selection [default: 3 × the median
    /// nearest-neighbour spacing of the prediction].
    #[arg(long, value_name = "D")]
    pub edge_distance: Option<f64>,
    /// Surface samples standing for a ground-truth mesh as a cloud (Chamfer, coverage).
    #[arg(long, value_name = "N", default_value_t = 100000)]
    pub gt_samples: usize,
    /// Seed of those samples.
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
}

/// The JSON report: the accuracy keys at the top level (with --gt) and `inter_scan`
/// (with --inter-scan).
#[derive(Debug, Serialize)]
struct EvalJson {
    #[serde(flatten)]
    accuracy: Option<EvalReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    inter_scan: Option<InterScanEval>,
}

/// `--inter-scan`: which scans were measured, and the result.
#[derive(Debug, Serialize)]
struct InterScanEval {
    /// The scans, in the order the result's indices refer to.
    scans: Vec<ScanSource>,
    #[serde(flatten)]
    residual: InterScan,
}

/// Where one scan of `--inter-scan` came from.
#[derive(Debug, Serialize)]
struct ScanSource {
    /// Its file.
    file: PathBuf,
    /// Its `scan_index` value, when the file was split by it.
    scan_index: Option<i64>,
    /// Its points.
    points: usize,
}

/// Runs the command; exit code 0 on success.
pub fn run(args: EvalArgs) -> Result<i32> {
    if !args.inter_scan && args.gt.is_none() {
        bail!("eval: --gt FILE.ply (the ground truth) is required; without ground truth, --inter-scan measures how well the scans in --pred agree with each other");
    }
    if args.pred.len() > 1 && !args.inter_scan {
        bail!("eval: several --pred files are only accepted with --inter-scan (one scan per file); --gt compares a single prediction");
    }
    if args.pred.len() > 1 && args.gt.is_some() {
        bail!("eval: --gt compares a single --pred file; give one file (split by its scan_index) to use --gt and --inter-scan together");
    }
    let mut clouds = Vec::with_capacity(args.pred.len());
    for path in &args.pred {
        clouds.push(
            read_ply(path, &ReadOptions::default())
                .with_context(|| format!("{}: cannot read the prediction", path.display()))?,
        );
    }
    let accuracy = match &args.gt {
        Some(gt) => Some(accuracy(&args, &args.pred[0], &clouds[0], gt)?),
        None => None,
    };
    let inter_scan = if args.inter_scan {
        let scans = split_scans(&args.pred, &clouds)?;
        let refs: Vec<&[[f64; 3]]> = scans.iter().map(|(_, p)| p.as_slice()).collect();
        let residual = inter_scan_residual(&refs);
        let report = InterScanEval {
            scans: scans.into_iter().map(|(s, _)| s).collect(),
            residual,
        };
        if accuracy.is_some() {
            println!();
        }
        print_inter_scan(&report);
        Some(report)
    } else {
        None
    };
    if let Some(path) = &args.json {
        let json = EvalJson {
            accuracy,
            inter_scan,
        };
        super::write_json(path, &json, "evaluation report")?;
    }
    Ok(0)
}

/// The accuracy evaluation against `gt`; prints its table.
fn accuracy(
    args: &EvalArgs,
    pred_path: &Path,
    pred: &PlyCloud,
    gt_path: &Path,
) -> Result<EvalReport> {
    let normals = normals_of(pred);
    let gt = read_ply(gt_path, &ReadOptions { want_faces: true })
        .with_context(|| format!("{}: cannot read the ground truth", gt_path.display()))?;

    let opts = EvalOptions {
        edge_distance: args.edge_distance,
        gt_samples: args.gt_samples,
        seed: args.seed,
        ..EvalOptions::default()
    };
    let has_faces = gt.faces.as_ref().is_some_and(|f| !f.is_empty());
    let (report, gt_line) = if has_faces {
        let mesh = Mesh::from_ply(&gt)
            .with_context(|| format!("{}: not a usable mesh", gt_path.display()))?;
        let index = MeshIndex::new(&mesh)
            .with_context(|| format!("{}: cannot index the mesh", gt_path.display()))?;
        let report = evaluate(
            &pred.positions,
            normals.as_deref(),
            &GroundTruth::Mesh(&index),
            &opts,
        );
        let line = format!(
            "mesh, {} vertices, {} triangles ({} surface samples, seed {})",
            mesh.vertices.len(),
            mesh.triangles.len(),
            report.gt_points,
            args.seed
        );
        (report, line)
    } else {
        let report = evaluate(
            &pred.positions,
            normals.as_deref(),
            &GroundTruth::Cloud(&gt.positions),
            &opts,
        );
        let line = format!("cloud, {} points", report.gt_points);
        (report, line)
    };

    print_table(
        pred_path,
        gt_path,
        &report,
        &gt_line,
        normals.is_some(),
        opts.sharp_angle_deg,
    );
    Ok(report)
}

/// The scans of `--inter-scan`: one file split by its `scan_index` (ascending values), or
/// one scan per file.
fn split_scans(paths: &[PathBuf], clouds: &[PlyCloud]) -> Result<Vec<(ScanSource, Vec<[f64; 3]>)>> {
    if clouds.len() > 1 {
        return Ok(paths
            .iter()
            .zip(clouds)
            .map(|(path, c)| {
                let source = ScanSource {
                    file: path.clone(),
                    scan_index: None,
                    points: c.positions.len(),
                };
                (source, c.positions.clone())
            })
            .collect());
    }
    let (path, cloud) = (&paths[0], &clouds[0]);
    let Some(column) = cloud.column("scan_index") else {
        bail!(
            "{}: no `scan_index` vertex property, so its scans cannot be told apart (beltrami's merged output has one); give each scan as its own --pred file instead",
            path.display()
        );
    };
    let index: Vec<i64> = match &column.data {
        ColumnData::I8(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::U8(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::I16(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::U16(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::I32(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::U32(v) => v.iter().map(|&x| i64::from(x)).collect(),
        ColumnData::F32(_) | ColumnData::F64(_) => bail!(
            "{}: the `scan_index` vertex property is a float, not an integer",
            path.display()
        ),
    };
    let mut values = index.clone();
    values.sort_unstable();
    values.dedup();
    Ok(values
        .into_iter()
        .map(|value| {
            let points: Vec<[f64; 3]> = index
                .iter()
                .zip(&cloud.positions)
                .filter(|(&i, _)| i == value)
                .map(|(_, p)| *p)
                .collect();
            let source = ScanSource {
                file: path.clone(),
                scan_index: Some(value),
                points: points.len(),
            };
            (source, points)
        })
        .collect())
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.6e}"))
}

fn print_inter_scan(r: &InterScanEval) {
    let res = &r.residual;
    let o = &res.options;
    println!(
        "inter-scan residual (world units): median distance from up to {} points of scan a to the PCA plane of their {} nearest points of scan b, where b's nearest point is within {} × b's sample spacing; pairs with at least {} such points",
        o.samples, o.neighbours, o.coverage_spacings, o.min_covered
    );
    println!(
        "  overall {} (mean over {} of {} ordered pairs)",
        fmt_opt(res.overall),
        res.pairs_counted,
        res.pairs.len()
    );
    println!();
    println!(
        "  {:>5} {:<40} {:>9} {:>12} {:>12}",
        "scan", "source", "points", "spacing", "residual"
    );
    for (i, s) in r.scans.iter().enumerate() {
        let source = match s.scan_index {
            Some(v) => format!("scan_index {v}"),
            None => s.file.display().to_string(),
        };
        println!(
            "  {i:>5} {source:<40} {:>9} {:>12} {:>12}",
            s.points,
            fmt_opt(res.spacing[i]),
            fmt_opt(res.per_scan[i])
        );
    }
    println!();
    println!(
        "  {:>5} {:>5} {:>9} {:>9} {:>12}",
        "a", "b", "samples", "covered", "median"
    );
    for p in &res.pairs {
        println!(
            "  {:>5} {:>5} {:>9} {:>9} {:>12}",
            p.a,
            p.b,
            p.samples,
            p.covered,
            p.median
                .map_or_else(|| "not counted".to_string(), |m| format!("{m:.6e}"))
        );
    }
}

/// Per-point normals from float columns nx, ny, nz, when all three are present.
fn normals_of(cloud: &PlyCloud) -> Option<Vec<[f64; 3]>> {
    let column = |name: &str| -> Option<Vec<f64>> {
        match &cloud.column(name)?.data {
            ColumnData::F32(v) => Some(v.iter().map(|&x| f64::from(x)).collect()),
            ColumnData::F64(v) => Some(v.clone()),
            _ => None,
        }
    };
    let (x, y, z) = (column("nx")?, column("ny")?, column("nz")?);
    let n = cloud.len();
    if x.len() != n || y.len() != n || z.len() != n {
        return None;
    }
    Some((0..n).map(|i| [x[i], y[i], z[i]]).collect())
}

fn stats_row(label: &str, s: &DistanceStats) -> String {
    format!(
        "  {label:<30} {:>9} {:>12.6e} {:>12.6e} {:>12.6e} {:>12.6e}",
        s.count, s.mean, s.rms, s.p95, s.max
    )
}

fn print_table(
    pred: &Path,
    gt: &Path,
    r: &EvalReport,
    gt_line: &str,
    has_normals: bool,
    sharp_angle_deg: f64,
) {
    println!(
        "prediction    {}: {} points{}{}",
        pred.display(),
        r.points,
        if r.non_finite > 0 {
            format!(" ({} non-finite skipped)", r.non_finite)
        } else {
            String::new()
        },
        if has_normals { ", with normals" } else { "" }
    );
    println!("ground truth  {}: {gt_line}", gt.display());
    let c = r.bounding_centre;
    println!(
        "unit sphere   centre ({:.6}, {:.6}, {:.6}), radius {:.6} (GT bounding box centre, farthest GT point)",
        c[0], c[1], c[2], r.bounding_radius
    );
    println!();
    println!("literature protocol (GT unit sphere, squared L2, x 1e4)");
    println!(
        "  {:<30} {:>12.4}",
        "Chamfer (sum of both means)", r.chamfer_l2_1e4
    );
    match r.p2m_1e4 {
        Some(p) => println!("  {:<30} {:>12.4}", "P2M (point-face + face-point)", p),
        None => println!("  {:<30} {:>12}", "P2M", "n/a (GT is a cloud)"),
    }
    println!();
    println!(
        "distances (world units)          {:>9} {:>12} {:>12} {:>12} {:>12}",
        "count", "mean", "rms", "p95", "max"
    );
    println!("{}", stats_row("pred -> GT", &r.pred_to_gt));
    println!("{}", stats_row("GT -> pred (coverage)", &r.gt_to_pred));
    if let Some(e) = &r.near_edges {
        let label = format!("pred near edges (<= {:.3e})", e.edge_distance);
        println!("{}", stats_row(&label, &e.pred_to_gt));
        println!("  ({} sharp edges at {sharp_angle_deg}°)", e.edges);
    }
    if let Some(n) = &r.normals {
        println!();
        println!(
            "normal error (unoriented, degrees): mean {:.3}, p95 {:.3} over {} points{}",
            n.mean_deg,
            n.p95_deg,
            n.count,
            if n.skipped > 0 {
                format!(" ({} zero or non-finite normals skipped)", n.skipped)
            } else {
                String::new()
            }
        );
        if let Some(e) = r.near_edges.as_ref().and_then(|e| e.normals.as_ref()) {
            println!(
                "  near edges: mean {:.3}, p95 {:.3} over {} points",
                e.mean_deg, e.p95_deg, e.count
            );
        }
    }
}
