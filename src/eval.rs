//! Accuracy metrics of a denoised cloud against a ground truth (a mesh or a clean cloud):
//! world-unit distance statistics both ways, the unit-sphere Chamfer and point-to-mesh
//! numbers of the learning-based denoising literature (×10⁴), errors near sharp edges and
//! normal errors. Pure computation: no file I/O, no printing. Definitions, formulas and
//! the protocol choices are in `docs/metrics.md`.
//!
//! Every per-point query runs in parallel (rayon) into an order-preserving `Vec`; sums are
//! then taken sequentially in point order, so results do not depend on the thread count.
//!
//! Measured (release build, this crate's ignored `perf_1m_points_100k_triangles` test, on
//! a shared 2-core machine with a load average of about 4, i.e. other builds running):
//! 1 M prediction points with normals against a 102 400-triangle torus, 100 000 GT samples,
//! 51 200 sharp edges, default edge distance: `evaluate` takes 6.6–9.7 s. Split (each pass
//! alone): k-d trees 0.3 s, prediction → samples 0.5 s, samples → prediction 1.8 s (half
//! the samples are far from the prediction), prediction → mesh (parry BVH) 1.7–1.9 s,
//! median spacing 1.5–1.9 s, point BVH build 0.9–1.2 s, faces → prediction 0.4–0.5 s,
//! prediction → sharp edges 0.8–1.1 s.

use std::borrow::Cow;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::Serialize;

use crate::mesh::{MeshIndex, PointIndex, SegmentIndex};
use crate::synthetic::Rng;

/// What the prediction is compared with.
#[derive(Debug, Clone, Copy)]
pub enum GroundTruth<'a> {
    /// A triangle mesh (exact point-to-surface distances; sharp edges and normals available).
    Mesh(&'a MeshIndex),
    /// A clean point cloud (nearest-point distances).
    Cloud(&'a [[f64; 3]]),
}

/// Evaluation settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Prediction points within this distance (world units) of a sharp edge of a mesh
    /// ground truth form the edge-restricted selection; `None`: 3 × the median
    /// nearest-neighbour spacing of the prediction.
    pub edge_distance: Option<f64>,
    /// Dihedral angle (degrees) above which a mesh edge is sharp (boundary edges always are).
    pub sharp_angle_deg: f64,
    /// Area-uniform surface samples standing for a mesh ground truth as a cloud (Chamfer
    /// and the coverage direction).
    pub gt_samples: usize,
    /// Seed of those samples.
    pub seed: u64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            edge_distance: None,
            sharp_angle_deg: 30.0,
            gt_samples: 100_000,
            seed: 0,
        }
    }
}

/// Summary of a set of unsigned distances (world units). All NaN when `count` is 0.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DistanceStats {
    /// Number of distances.
    pub count: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// Root mean square.
    pub rms: f64,
    /// 95th percentile, nearest-rank (the ⌈0.95·count⌉-th smallest).
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl DistanceStats {
    /// Statistics of `d` (summed in slice order).
    pub fn from_distances(d: &[f64]) -> DistanceStats {
        let n = d.len();
        if n == 0 {
            return DistanceStats {
                count: 0,
                mean: f64::NAN,
                rms: f64::NAN,
                p95: f64::NAN,
                max: f64::NAN,
            };
        }
        let sum: f64 = d.iter().sum();
        let sum_sq: f64 = d.iter().map(|x| x * x).sum();
        DistanceStats {
            count: n,
            mean: sum / n as f64,
            rms: (sum_sq / n as f64).sqrt(),
            p95: percentile(d, 0.95),
            max: d.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Nearest-rank percentile: the ⌈q·n⌉-th smallest value (NaN when empty).
fn percentile(d: &[f64], q: f64) -> f64 {
    if d.is_empty() {
        return f64::NAN;
    }
    let mut v = d.to_vec();
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    let (_, x, _) = v.select_nth_unstable_by(rank - 1, f64::total_cmp);
    *x
}

/// Distances of the prediction points near the sharp edges of a mesh ground truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EdgeStats {
    /// The selection radius used (world units).
    pub edge_distance: f64,
    /// Number of sharp edges (mesh edges) found at the angle.
    pub edges: usize,
    /// Prediction-to-surface distances of the selected points.
    pub pred_to_gt: DistanceStats,
    /// Normal errors of the selected points (when the prediction has normals): whether
    /// creases stay sharp in the normals too.
    pub normals: Option<NormalStats>,
}

/// Unoriented normal error against the closest triangle of a mesh ground truth, degrees.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NormalStats {
    /// Points with a usable (finite, non-zero) normal.
    pub count: usize,
    /// Points skipped for a zero or non-finite normal.
    pub skipped: usize,
    /// Mean angle, degrees, in [0, 90].
    pub mean_deg: f64,
    /// 95th percentile (nearest rank), degrees.
    pub p95_deg: f64,
}

/// Everything [`evaluate`] measures. See `docs/metrics.md`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    /// Prediction points evaluated (finite ones).
    pub points: usize,
    /// Prediction points skipped for a NaN or infinite coordinate.
    pub non_finite: usize,
    /// Points of the ground-truth cloud (the surface samples for a mesh).
    pub gt_points: usize,
    /// Radius of the ground truth's bounding sphere (world units): the literature's scale.
    pub bounding_radius: f64,
    /// Its centre: the centre of the ground truth's axis-aligned bounding box.
    pub bounding_centre: [f64; 3],
    /// Chamfer distance in the GT's unit sphere, squared L2, the two directional means
    /// summed, ×10⁴.
    pub chamfer_l2_1e4: f64,
    /// Point-to-mesh distance in the GT's unit sphere (mean squared point→face plus mean
    /// squared face→point, summed), ×10⁴; mesh ground truth only.
    pub p2m_1e4: Option<f64>,
    /// Prediction → ground-truth distances, world units (to the surface for a mesh).
    pub pred_to_gt: DistanceStats,
    /// Ground-truth cloud → prediction distances (coverage), world units.
    pub gt_to_pred: DistanceStats,
    /// Prediction points near sharp edges (mesh ground truth with sharp edges only).
    pub near_edges: Option<EdgeStats>,
    /// Normal errors (prediction with normals and mesh ground truth only).
    pub normals: Option<NormalStats>,
}

/// A k-d tree over points (kiddo); squared distances inside, like kiddo's metric.
struct Kd {
    tree: ImmutableKdTree<f64, 3>,
}

impl Kd {
    /// `None` for an empty set (or if kiddo refuses it).
    fn build(points: &[[f64; 3]]) -> Option<Kd> {
        if points.is_empty() || points.len() > u32::MAX as usize {
            return None;
        }
        ImmutableKdTree::new_from_slice(points)
            .ok()
            .map(|tree| Kd { tree })
    }

    /// Index and squared distance of the nearest point.
    fn nearest(&self, q: &[f64; 3]) -> (u32, f64) {
        let r = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        (r.item, r.distance)
    }

    /// Squared distance to the second nearest point (the nearest other point when `q` is
    /// one of the indexed points); infinite with a single point.
    fn second_nearest_sq(&self, q: &[f64; 3]) -> f64 {
        let found = self
            .tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f64>>(std::num::NonZeroUsize::new(2).unwrap())
            .execute();
        found.get(1).map_or(f64::INFINITY, |r| r.distance)
    }
}

/// Nearest-point distances (world units) from every query to the indexed cloud;
/// infinite when the cloud is empty.
fn nearest_distances(queries: &[[f64; 3]], tree: Option<&Kd>) -> Vec<f64> {
    match tree {
        Some(t) => queries.par_iter().map(|q| t.nearest(q).1.sqrt()).collect(),
        None => vec![f64::INFINITY; queries.len()],
    }
}

/// Median distance from each point to its nearest other point (NaN with < 2 points).
fn median_spacing(points: &[[f64; 3]], tree: Option<&Kd>) -> f64 {
    let Some(t) = tree else {
        return f64::NAN;
    };
    if points.len() < 2 {
        return f64::NAN;
    }
    let d: Vec<f64> = points
        .par_iter()
        .map(|p| t.second_nearest_sq(p).sqrt())
        .collect();
    percentile(&d, 0.5)
}

/// The literature's bounding sphere of a cloud: bounding-box centre, largest distance.
fn cloud_bounding_sphere(points: &[[f64; 3]]) -> ([f64; 3], f64) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let c = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let r = points
        .iter()
        .map(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    (c, r)
}

/// Mean of the squares, summed in order (NaN when empty).
fn mean_sq(d: &[f64]) -> f64 {
    d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64
}

/// Evaluates the prediction `pred` (with optional per-point normals, same length) against
/// `gt`. Non-finite prediction points are skipped (counted in `non_finite`), as are
/// non-finite ground-truth cloud points. Empty inputs give NaN or infinite numbers, never
/// a panic.
///
/// # Panics
///
/// If `pred_normals` is given with a length other than `pred.len()`.
pub fn evaluate(
    pred: &[[f64; 3]],
    pred_normals: Option<&[[f64; 3]]>,
    gt: &GroundTruth,
    opts: &EvalOptions,
) -> EvalReport {
    if let Some(n) = pred_normals {
        assert_eq!(n.len(), pred.len(), "one normal per prediction point");
    }
    let finite = |p: &[f64; 3]| p.iter().all(|x| x.is_finite());
    let keep: Vec<usize> = (0..pred.len()).filter(|&i| finite(&pred[i])).collect();
    let pts: Vec<[f64; 3]> = keep.iter().map(|&i| pred[i]).collect();
    let normals: Option<Vec<[f64; 3]>> = pred_normals.map(|n| keep.iter().map(|&i| n[i]).collect());

    let gt_cloud: Cow<[[f64; 3]]> = match gt {
        GroundTruth::Mesh(index) => Cow::Owned(
            index
                .mesh()
                .sample_surface(opts.gt_samples, &mut Rng::new(opts.seed)),
        ),
        GroundTruth::Cloud(c) if c.iter().all(finite) => Cow::Borrowed(c),
        GroundTruth::Cloud(c) => Cow::Owned(c.iter().copied().filter(finite).collect()),
    };
    let (centre, radius) = match gt {
        GroundTruth::Mesh(index) => index.mesh().bounding_sphere(),
        GroundTruth::Cloud(_) => cloud_bounding_sphere(&gt_cloud),
    };
    let scale_sq = radius * radius;

    let pred_tree = Kd::build(&pts);
    let gt_tree = Kd::build(&gt_cloud);
    let pred_to_cloud = nearest_distances(&pts, gt_tree.as_ref());
    let cloud_to_pred = nearest_distances(&gt_cloud, pred_tree.as_ref());
    let chamfer = 1e4 * (mean_sq(&pred_to_cloud) + mean_sq(&cloud_to_pred)) / scale_sq;

    let mut report = EvalReport {
        points: pts.len(),
        non_finite: pred.len() - pts.len(),
        gt_points: gt_cloud.len(),
        bounding_radius: radius,
        bounding_centre: centre,
        chamfer_l2_1e4: chamfer,
        p2m_1e4: None,
        pred_to_gt: DistanceStats::from_distances(&pred_to_cloud),
        gt_to_pred: DistanceStats::from_distances(&cloud_to_pred),
        near_edges: None,
        normals: None,
    };
    let GroundTruth::Mesh(index) = gt else {
        return report;
    };
    let mesh = index.mesh();

    // Prediction -> surface, exact, with the closest triangle.
    let closest: Vec<(f64, u32)> = pts
        .par_iter()
        .map(|p| {
            let (_, d, t) = index.closest(p);
            (d, t)
        })
        .collect();
    let to_surface: Vec<f64> = closest.iter().map(|c| c.0).collect();
    report.pred_to_gt = DistanceStats::from_distances(&to_surface);

    // Point-to-mesh (both directions, squared, unit sphere).
    let point_index = PointIndex::new(&pts);
    let face_to_point: Vec<f64> = (0..mesh.triangles.len())
        .into_par_iter()
        .map(|t| {
            let [a, b, c] = mesh.triangle_corners(t);
            point_index
                .nearest_to_triangle(&a, &b, &c)
                .map_or(f64::INFINITY, |(_, d)| d)
        })
        .collect();
    report.p2m_1e4 = Some(1e4 * (mean_sq(&to_surface) + mean_sq(&face_to_point)) / scale_sq);

    // Normal errors against the closest triangle, unoriented (`None` per point where
    // its normal or the triangle's is degenerate).
    let angles: Option<Vec<Option<f64>>> = normals.as_ref().map(|normals| {
        normals
            .par_iter()
            .zip(&closest)
            .map(|(n, &(_, t))| {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if !len.is_normal() || t == u32::MAX {
                    return None;
                }
                let m = mesh.triangle_normal(t as usize);
                if m == [0.0; 3] {
                    return None;
                }
                let c = ((n[0] * m[0] + n[1] * m[1] + n[2] * m[2]) / len).abs();
                Some(c.min(1.0).acos().to_degrees())
            })
            .collect()
    });

    // Near sharp edges.
    let sharp = mesh.sharp_edges(opts.sharp_angle_deg);
    if !sharp.is_empty() {
        let segments = SegmentIndex::new(&sharp);
        let edge_distance = opts
            .edge_distance
            .unwrap_or_else(|| 3.0 * median_spacing(&pts, pred_tree.as_ref()));
        let near: Vec<bool> = pts
            .par_iter()
            .map(|p| segments.distance(p) <= edge_distance)
            .collect();
        let selected: Vec<f64> = to_surface
            .iter()
            .zip(&near)
            .filter(|(_, &n)| n)
            .map(|(&d, _)| d)
            .collect();
        report.near_edges = Some(EdgeStats {
            edge_distance,
            edges: sharp.len(),
            pred_to_gt: DistanceStats::from_distances(&selected),
            normals: angles.as_ref().map(|a| {
                NormalStats::from_angles(a.iter().zip(&near).filter(|(_, &n)| n).map(|(a, _)| *a))
            }),
        });
    }
    report.normals = angles.map(|a| NormalStats::from_angles(a.into_iter()));
    report
}

impl NormalStats {
    /// From per-point angles in degrees, `None` for a skipped point.
    fn from_angles(angles: impl Iterator<Item = Option<f64>>) -> NormalStats {
        let (mut used, mut skipped) = (Vec::new(), 0);
        for a in angles {
            match a {
                Some(a) => used.push(a),
                None => skipped += 1,
            }
        }
        NormalStats {
            count: used.len(),
            skipped,
            mean_deg: if used.is_empty() {
                f64::NAN
            } else {
                used.iter().sum::<f64>() / used.len() as f64
            },
            p95_deg: percentile(&used, 0.95),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Two big triangles spanning [-1, 1]² at z = 0.
    fn plane() -> Mesh {
        Mesh {
            vertices: vec![
                [-1.0, -1.0, 0.0],
                [1.0, -1.0, 0.0],
                [1.0, 1.0, 0.0],
                [-1.0, 1.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn offset_from_plane_gives_that_distance() {
        let index = MeshIndex::new(&plane()).unwrap();
        let d = 0.0123;
        let mut rng = Rng::new(4);
        let pred: Vec<[f64; 3]> = (0..5000)
            .map(|i| {
                let s = if i % 2 == 0 { d } else { -d };
                [1.8 * (rng.uniform() - 0.5), 1.8 * (rng.uniform() - 0.5), s]
            })
            .collect();
        let normals = vec![[0.0, 0.0, -1.0]; pred.len()];
        let opts = EvalOptions {
            gt_samples: 2000,
            ..EvalOptions::default()
        };
        let r = evaluate(&pred, Some(&normals), &GroundTruth::Mesh(&index), &opts);
        assert_eq!(r.points, 5000);
        assert!(rel(r.pred_to_gt.mean, d) < 1e-9, "{:?}", r.pred_to_gt);
        assert!(rel(r.pred_to_gt.rms, d) < 1e-9);
        assert!(rel(r.pred_to_gt.max, d) < 1e-9);
        let n = r.normals.unwrap();
        assert_eq!(n.count, 5000);
        assert!(n.mean_deg < 1e-6);
        // The bounding sphere of the square: centre 0, radius √2.
        assert!(rel(r.bounding_radius, 2f64.sqrt()) < 1e-15);
        // Every triangle edge is "sharp" here (the square's outline is a boundary, the
        // diagonal is flat): 4 boundary edges.
        assert_eq!(r.near_edges.unwrap().edges, 4);
        // P2M: every point is at d; each face is at d from its nearest point.
        let p2m = r.p2m_1e4.unwrap();
        assert!(rel(p2m, 1e4 * 2.0 * d * d / 2.0) < 1e-9, "{p2m}");
    }

    #[test]
    fn offset_from_icosphere_gives_that_distance() {
        let mesh = Mesh::sphere(1.0, 3);
        let index = MeshIndex::new(&mesh).unwrap();
        let d = 0.02;
        let mut rng = Rng::new(8);
        let pred: Vec<[f64; 3]> = (0..4000)
            .map(|i| {
                // A point outside the (convex) icosphere: the direction from its closest
                // point lies in that point's normal cone, so moving the closest point by d
                // along it gives a point at exactly d.
                let g = [0.0; 3].map(|_: f64| rng.normal());
                let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                let p = g.map(|x| (1.5 + 0.5 * (i % 2) as f64) * x / len);
                let (q, dist, _) = index.closest(&p);
                let dir = [0, 1, 2].map(|k| (p[k] - q[k]) / dist);
                [0, 1, 2].map(|k| q[k] + d * dir[k])
            })
            .collect();
        let opts = EvalOptions {
            gt_samples: 5000,
            ..EvalOptions::default()
        };
        let r = evaluate(&pred, None, &GroundTruth::Mesh(&index), &opts);
        assert!(rel(r.pred_to_gt.mean, d) < 1e-9, "{:?}", r.pred_to_gt);
        assert!(r.normals.is_none());
        assert!(r.near_edges.is_none(), "a sphere has no sharp edges");
        assert_eq!(r.gt_points, 5000);
    }

    #[test]
    fn chamfer_of_a_cloud_with_itself_is_zero() {
        let mut rng = Rng::new(2);
        let cloud: Vec<[f64; 3]> = (0..3000)
            .map(|_| [0.0; 3].map(|_: f64| rng.normal()))
            .collect();
        let r = evaluate(
            &cloud,
            None,
            &GroundTruth::Cloud(&cloud),
            &EvalOptions::default(),
        );
        assert_eq!(r.chamfer_l2_1e4, 0.0);
        assert_eq!(r.pred_to_gt.max, 0.0);
        assert_eq!(r.gt_to_pred.max, 0.0);
        assert!(r.p2m_1e4.is_none() && r.near_edges.is_none() && r.normals.is_none());
        // Mesh GT: the prediction is the GT sample set itself.
        let mesh = Mesh::builtin("cad").unwrap();
        let index = MeshIndex::new(&mesh).unwrap();
        let opts = EvalOptions {
            gt_samples: 3000,
            seed: 9,
            ..EvalOptions::default()
        };
        let pred = mesh.sample_surface(3000, &mut Rng::new(9));
        let r = evaluate(&pred, None, &GroundTruth::Mesh(&index), &opts);
        assert_eq!(r.chamfer_l2_1e4, 0.0);
        assert!(r.pred_to_gt.max < 1e-12);
    }

    #[test]
    fn unit_sphere_scaling_by_hand() {
        // GT: (0,0,0) and (4,0,0): box centre (2,0,0), radius 2.
        // Pred: (0,1,0) and (5,0,0).
        // In unit-sphere coordinates (divide by 2 after centring):
        //   pred→GT: (0,1,0) to (0,0,0): 1² / 4 = 0.25; (5,0,0) to (4,0,0): 1 / 4 = 0.25;
        //            mean 0.25.
        //   GT→pred: (0,0,0) to (0,1,0): 0.25; (4,0,0) to (5,0,0): 0.25; mean 0.25.
        //   Chamfer = 0.25 + 0.25 = 0.5, ×10⁴ = 5000.
        let gt = [[0.0, 0.0, 0.0], [4.0, 0.0, 0.0]];
        let pred = [[0.0, 1.0, 0.0], [5.0, 0.0, 0.0]];
        let r = evaluate(
            &pred,
            None,
            &GroundTruth::Cloud(&gt),
            &EvalOptions::default(),
        );
        assert_eq!(r.bounding_centre, [2.0, 0.0, 0.0]);
        assert_eq!(r.bounding_radius, 2.0);
        assert!(
            rel(r.chamfer_l2_1e4, 5000.0) < 1e-12,
            "{}",
            r.chamfer_l2_1e4
        );
        assert_eq!(r.pred_to_gt.mean, 1.0);
        // An asymmetric case: pred (1,0,0) only. pred→GT: 1/4; GT→pred: (1/4 + 9/4)/2 = 5/4.
        let r = evaluate(
            &[[1.0, 0.0, 0.0]],
            None,
            &GroundTruth::Cloud(&gt),
            &EvalOptions::default(),
        );
        assert!(rel(r.chamfer_l2_1e4, 1e4 * (0.25 + 1.25)) < 1e-12);
        assert_eq!(r.gt_to_pred.max, 3.0);
        assert_eq!(r.gt_to_pred.mean, 2.0);
    }

    #[test]
    fn p2m_face_direction_by_hand() {
        // The plane mesh (radius √2, so scale² = 2) and one point above the centre at
        // height h: point→face h²; each of the two faces is at h from it.
        let index = MeshIndex::new(&plane()).unwrap();
        let h = 0.3;
        let r = evaluate(
            &[[0.0, 0.0, h]],
            None,
            &GroundTruth::Mesh(&index),
            &EvalOptions {
                gt_samples: 10,
                ..EvalOptions::default()
            },
        );
        assert!(rel(r.p2m_1e4.unwrap(), 1e4 * (h * h + h * h) / 2.0) < 1e-12);
        // A point beyond the corner (1, 1, 0), at (2, 2, 0): both triangles hold that
        // corner, so point→face and each face→point distance is √2 (squared: 2).
        let r = evaluate(
            &[[2.0, 2.0, 0.0]],
            None,
            &GroundTruth::Mesh(&index),
            &EvalOptions {
                gt_samples: 10,
                ..EvalOptions::default()
            },
        );
        assert!(rel(r.p2m_1e4.unwrap(), 1e4 * (2.0 + 2.0) / 2.0) < 1e-12);
    }

    #[test]
    fn near_edge_normal_errors_count_only_the_selected_points() {
        let half = 0.6;
        let mesh = Mesh::cube(half, 4);
        let index = MeshIndex::new(&mesh).unwrap();
        let mut rng = Rng::new(13);
        let edge_gap = |p: &[f64; 3]| {
            let mut a: Vec<f64> = p.iter().map(|x| half - x.abs()).collect();
            a.sort_by(f64::total_cmp);
            a[1]
        };
        // On the surface; face normals exact beyond 0.12 of an edge, tilted by 30° within
        // 0.04 (none in between).
        let (mut pred, mut normals) = (Vec::new(), Vec::new());
        for p in mesh.sample_surface(6000, &mut rng) {
            let gap = edge_gap(&p);
            if (0.04..=0.12).contains(&gap) {
                continue;
            }
            let k = (0..3)
                .max_by(|&i, &j| p[i].abs().total_cmp(&p[j].abs()))
                .unwrap();
            let mut n = [0.0; 3];
            n[k] = p[k].signum();
            if gap < 0.04 {
                let t = 30f64.to_radians();
                n[k] *= t.cos();
                n[(k + 1) % 3] = t.sin();
            }
            pred.push(p);
            normals.push(n);
        }
        let opts = EvalOptions {
            edge_distance: Some(0.05),
            gt_samples: 1000,
            ..EvalOptions::default()
        };
        let r = evaluate(&pred, Some(&normals), &GroundTruth::Mesh(&index), &opts);
        let e = r.near_edges.unwrap();
        let en = e.normals.unwrap();
        assert_eq!(en.count, e.pred_to_gt.count);
        assert!((en.mean_deg - 30.0).abs() < 1e-6, "{en:?}");
        let all = r.normals.unwrap();
        assert_eq!(all.count, pred.len());
        assert!(all.mean_deg > 1.0 && all.mean_deg < 15.0, "{all:?}");
    }

    #[test]
    fn edge_stats_select_only_points_near_edges() {
        let half = 0.6;
        let mesh = Mesh::cube(half, 4);
        let index = MeshIndex::new(&mesh).unwrap();
        let mut rng = Rng::new(12);
        // In-face distance from a surface point to the nearest cube edge: the smallest gap
        // `half - |x_k|` over the two axes other than the face's own (whose gap is 0).
        let edge_gap = |p: &[f64; 3]| {
            let mut a: Vec<f64> = p.iter().map(|x| half - x.abs()).collect();
            a.sort_by(f64::total_cmp);
            a[1]
        };
        // Surface samples pushed out along the face normal: by 0.05 within 0.04 of an edge
        // (then within √(0.04² + 0.05²) < 0.1 of it), by 0.01 beyond 0.12 (then farther
        // than 0.12); none in between, for an unambiguous selection at 0.1.
        let pred: Vec<[f64; 3]> = mesh
            .sample_surface(6000, &mut rng)
            .into_iter()
            .filter(|p| edge_gap(p) < 0.04 || edge_gap(p) > 0.12)
            .map(|p| {
                let off = if edge_gap(&p) < 0.04 { 0.05 } else { 0.01 };
                let k = (0..3)
                    .max_by(|&i, &j| p[i].abs().total_cmp(&p[j].abs()))
                    .unwrap();
                let mut q = p;
                q[k] += off * p[k].signum();
                q
            })
            .collect();
        let near = pred.iter().filter(|q| {
            let c = q.map(|x| x.clamp(-half, half));
            edge_gap(&c) < 0.04
        });
        let near = near.count();
        let opts = EvalOptions {
            edge_distance: Some(0.1),
            gt_samples: 1000,
            ..EvalOptions::default()
        };
        let r = evaluate(&pred, None, &GroundTruth::Mesh(&index), &opts);
        let e = r.near_edges.unwrap();
        assert_eq!(e.edges, 12 * 4);
        assert_eq!(e.edge_distance, 0.1);
        assert_eq!(e.pred_to_gt.count, near);
        assert!(near > 100 && near < r.points / 2, "{near} of {}", r.points);
        // Only the points pushed out by 0.05 are selected.
        assert!(
            (e.pred_to_gt.mean - 0.05).abs() < 1e-12,
            "{:?}",
            e.pred_to_gt
        );
        assert!((e.pred_to_gt.max - 0.05).abs() < 1e-12);
        assert!(r.pred_to_gt.mean < 0.05 && r.pred_to_gt.mean > 0.01);
        // Default distance: 3 × median spacing, finite and positive.
        let r = evaluate(
            &pred,
            None,
            &GroundTruth::Mesh(&index),
            &EvalOptions::default(),
        );
        let e = r.near_edges.unwrap();
        assert!(
            e.edge_distance > 0.0 && e.edge_distance < 0.2,
            "{}",
            e.edge_distance
        );
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let mesh = Mesh::builtin("torus").unwrap();
        let index = MeshIndex::new(&mesh).unwrap();
        let mut rng = Rng::new(21);
        let pred: Vec<[f64; 3]> = mesh
            .sample_surface(20_000, &mut rng)
            .into_iter()
            .map(|p| p.map(|x| x + 0.003 * rng.normal()))
            .collect();
        let normals: Vec<[f64; 3]> = pred.iter().map(|p| [p[0], p[1], 1.0]).collect();
        let opts = EvalOptions {
            gt_samples: 20_000,
            ..EvalOptions::default()
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| evaluate(&pred, Some(&normals), &GroundTruth::Mesh(&index), &opts))
        };
        let one = run(1);
        assert_eq!(one, run(3));
        let json = serde_json::to_string(&one).unwrap();
        assert!(json.contains("chamfer_l2_1e4"));
    }

    #[test]
    fn empty_and_non_finite_inputs() {
        let index = MeshIndex::new(&plane()).unwrap();
        let opts = EvalOptions {
            gt_samples: 100,
            ..EvalOptions::default()
        };
        let r = evaluate(&[], None, &GroundTruth::Mesh(&index), &opts);
        assert_eq!(r.points, 0);
        assert_eq!(r.pred_to_gt.count, 0);
        assert!(r.pred_to_gt.mean.is_nan());
        let r = evaluate(
            &[[f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.5]],
            None,
            &GroundTruth::Mesh(&index),
            &opts,
        );
        assert_eq!((r.points, r.non_finite), (1, 1));
        assert_eq!(r.pred_to_gt.mean, 0.5);
        let r = evaluate(&[[0.0; 3]], None, &GroundTruth::Cloud(&[]), &opts);
        assert!(r.pred_to_gt.mean.is_infinite());
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let d: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&d, 0.95), 95.0);
        assert_eq!(percentile(&d, 0.5), 50.0);
        assert_eq!(percentile(&[3.0], 0.95), 3.0);
        let s = DistanceStats::from_distances(&[3.0, 4.0]);
        assert_eq!((s.mean, s.max, s.p95), (3.5, 4.0, 4.0));
        assert!((s.rms - 12.5f64.sqrt()).abs() < 1e-15);
    }

    /// Timing of the brief's load: run with
    /// `cargo test --release perf_1m -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn perf_1m_points_100k_triangles() {
        let t0 = std::time::Instant::now();
        let mesh = Mesh::torus(1.0, 0.35, 320, 160);
        assert_eq!(mesh.triangles.len(), 102_400);
        let index = MeshIndex::new(&mesh).unwrap();
        let mut rng = Rng::new(1);
        // A scan-like prediction: 1 M noisy points on the half with y > -0.3.
        let pred: Vec<[f64; 3]> = mesh
            .sample_surface(1_800_000, &mut rng)
            .into_iter()
            .filter(|p| p[1] > -0.3)
            .take(1_000_000)
            .map(|p| p.map(|x| x + 0.002 * rng.normal()))
            .collect();
        assert_eq!(pred.len(), 1_000_000);
        let normals: Vec<[f64; 3]> = pred.iter().map(|p| [p[0], p[1], 0.1]).collect();
        let setup = t0.elapsed();
        // Split of the work (each pass alone).
        let time = |what: &str, f: &dyn Fn()| {
            let t = std::time::Instant::now();
            f();
            println!("{what}: {:?}", t.elapsed());
        };
        let samples = mesh.sample_surface(100_000, &mut Rng::new(0));
        time("kd trees", &|| {
            Kd::build(&pred).unwrap();
            Kd::build(&samples).unwrap();
        });
        let pt = Kd::build(&pred).unwrap();
        let st = Kd::build(&samples).unwrap();
        time("pred -> samples", &|| {
            nearest_distances(&pred, Some(&st));
        });
        time("samples -> pred", &|| {
            nearest_distances(&samples, Some(&pt));
        });
        time("pred -> mesh (parry)", &|| {
            let _: Vec<f64> = pred.par_iter().map(|p| index.distance(p)).collect();
        });
        time("spacing", &|| {
            median_spacing(&pred, Some(&pt));
        });
        time("point BVH", &|| {
            PointIndex::new(&pred);
        });
        let pi = PointIndex::new(&pred);
        time("faces -> pred", &|| {
            let _: Vec<f64> = (0..mesh.triangles.len())
                .into_par_iter()
                .map(|t| {
                    let [a, b, c] = mesh.triangle_corners(t);
                    pi.nearest_to_triangle(&a, &b, &c).unwrap().1
                })
                .collect();
        });
        let sharp = mesh.sharp_edges(2.0);
        let seg = SegmentIndex::new(&sharp);
        time("pred -> edges", &|| {
            let _: Vec<f64> = pred.par_iter().map(|p| seg.distance(p)).collect();
        });
        println!("{} sharp edges", sharp.len());
        let t1 = std::time::Instant::now();
        let opts = EvalOptions {
            sharp_angle_deg: 2.0, // makes the 51 200 edges across the tube "sharp"
            ..EvalOptions::default()
        };
        let r = evaluate(&pred, Some(&normals), &GroundTruth::Mesh(&index), &opts);
        let eval = t1.elapsed();
        println!("setup {setup:?}, evaluate {eval:?}");
        println!("{}", serde_json::to_string_pretty(&r).unwrap());
    }
}
