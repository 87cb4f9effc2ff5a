//! `beltrami eval`: accuracy of a denoised cloud against a ground-truth mesh or cloud.
//!
//! Reads both PLY files, runs [`beltrami::eval::evaluate`], prints a table and optionally
//! writes the report as JSON. The metrics are defined in docs/metrics.md.

use std::path::PathBuf;

use anyhow::{Context, Result};

use beltrami::eval::{evaluate, DistanceStats, EvalOptions, EvalReport, GroundTruth};
use beltrami::io::ply::{read_ply, ColumnData, PlyCloud, ReadOptions};
use beltrami::mesh::{Mesh, MeshIndex};

/// Compare a denoised cloud with the ground truth (a mesh, or a clean cloud).
///
/// Distances are reported in world units both ways, plus the literature's unit-sphere
/// Chamfer and point-to-mesh numbers (×10⁴), errors near sharp edges and normal errors.
/// See docs/metrics.md.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The prediction (denoised cloud); normals are read from nx, ny, nz when present.
    #[arg(long, value_name = "FILE.ply")]
    pub pred: PathBuf,
    /// The ground truth: a mesh when the file has faces, else a clean cloud.
    #[arg(long, value_name = "FILE.ply")]
    pub gt: PathBuf,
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

/// Runs the command; exit code 0 on success.
pub fn run(args: EvalArgs) -> Result<i32> {
    let pred = read_ply(&args.pred, &ReadOptions::default())
        .with_context(|| format!("{}: cannot read the prediction", args.pred.display()))?;
    let normals = normals_of(&pred);
    let gt = read_ply(&args.gt, &ReadOptions { want_faces: true })
        .with_context(|| format!("{}: cannot read the ground truth", args.gt.display()))?;

    let opts = EvalOptions {
        edge_distance: args.edge_distance,
        gt_samples: args.gt_samples,
        seed: args.seed,
        ..EvalOptions::default()
    };
    let has_faces = gt.faces.as_ref().is_some_and(|f| !f.is_empty());
    let (report, gt_line) = if has_faces {
        let mesh = Mesh::from_ply(&gt)
            .with_context(|| format!("{}: not a usable mesh", args.gt.display()))?;
        let index = MeshIndex::new(&mesh)
            .with_context(|| format!("{}: cannot index the mesh", args.gt.display()))?;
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
        &args,
        &report,
        &gt_line,
        normals.is_some(),
        opts.sharp_angle_deg,
    );
    if let Some(path) = &args.json {
        super::write_json(path, &report, "evaluation report")?;
    }
    Ok(0)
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
    args: &EvalArgs,
    r: &EvalReport,
    gt_line: &str,
    has_normals: bool,
    sharp_angle_deg: f64,
) {
    println!(
        "prediction    {}: {} points{}{}",
        args.pred.display(),
        r.points,
        if r.non_finite > 0 {
            format!(" ({} non-finite skipped)", r.non_finite)
        } else {
            String::new()
        },
        if has_normals { ", with normals" } else { "" }
    );
    println!("ground truth  {}: {gt_line}", args.gt.display());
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
    }
}
