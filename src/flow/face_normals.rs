//! The normals the crease test compares (`normals.crease_angle`): each point's robust
//! normal, sharpened by a bilateral filter on normals.
//!
//! Near a crease the robust normals of a rounded corner are rounded too: a point a σ from
//! a 90° edge gets a normal halfway between the faces, within 45° of both, so the crease
//! test leaves no neighbour out and the corner stays rounded. Each point seeks the mode of
//! its neighbours' normals, weighted by how alike they are to the current estimate (the
//! normal weight of CGAL's bilateral smoothing, Huang et al. 2013), and a few rounds of the
//! same weight over the whole cloud follow: the normals on either side of the crease go to
//! their own face's and smooth surfaces stay smooth, since neighbours within the angle
//! count and the other face's do not.

use crate::neighborhood::NeighborLists;
use nalgebra::Vector3;
use rayon::prelude::*;

/// Filter parameters (`normals.crease_filter_rounds`, `_smooth`, `_angle`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceFilter {
    /// Steps of each point's mode seeking over its neighbours' robust normals; 0 skips it.
    pub rounds: usize,
    /// Rounds of the filter on the whole cloud after the mode seeking; 0 skips them.
    pub smooth: usize,
    /// Degrees: the scale of the normal weight, `exp(−((1 − |nᵢ·nⱼ|) / (1 − cos a))²)`.
    pub angle: f64,
}

/// A point's mode seeking stops once a step moves its estimate less than this (radians,
/// about): most points settle within a few of the `rounds` steps, and the rest of them
/// would change the normal by less than the crease test can tell.
const SETTLED: f64 = 1e-6;

/// The weight of a neighbour whose normal makes `|cos|` with the point's, for a scale
/// `one_minus_cos = 1 − cos a`.
fn weight(abs_cos: f64, one_minus_cos: f64) -> f64 {
    let u = (1.0 - abs_cos) / one_minus_cos;
    (-u * u).exp()
}

/// Sharpens `normals` (indexed like the job's points; a non-finite normal is no target's
/// and is skipped) in place, in two stages.
///
/// 1. Mode seeking (up to `filter.rounds` steps, fewer once it settles): every target `t`
///    (the point `targets[t].0`) starts at its own normal `m` and repeatedly replaces it by
///    the unit weighted mean of its neighbours' *unfiltered* normals (`lists.union(t)`,
///    itself among them), each oriented like `m` and weighted by [`weight`] of its angle to
///    `m`. A blended normal
///    near a crease climbs to the nearer face's cluster; the normals themselves never mix,
///    so a curved surface keeps its curvature (a cloud-wide iteration staircases a torus:
///    results-table torus 2 % ring5 0.140 → 0.186 with 20 such rounds).
/// 2. Smoothing (`filter.smooth` rounds): the same weighted mean, each round over the
///    previous round's normals of the whole cloud, weighted by the angle to the point's
///    own; it evens out what the modes left noisy.
///
/// Every step reads the previous step's normals only, so the result does not depend on
/// the thread count. A point whose weights vanish keeps its normal.
pub fn sharpen(
    normals: &mut [Vector3<f64>],
    targets: &[(u32, u16)],
    lists: &NeighborLists,
    filter: FaceFilter,
) {
    sharpen_rows(normals, targets, lists, filter, || None);
}

/// [`sharpen`], each of its steps (the mode seeking, each smoothing round) over the
/// targets `rows()` gives as that step begins (indices into `targets`, ascending; `None`:
/// all); the others keep their normals (a tile's taper, `flow::taper`).
pub fn sharpen_rows(
    normals: &mut [Vector3<f64>],
    targets: &[(u32, u16)],
    lists: &NeighborLists,
    filter: FaceFilter,
    mut rows: impl FnMut() -> Option<Vec<u32>>,
) {
    let one_minus_cos = 1.0 - filter.angle.to_radians().cos();
    let mut next = vec![Vector3::zeros(); targets.len()];
    if filter.rounds > 0 {
        let seek = |t: usize, old: &[Vector3<f64>]| {
            let mut m = old[targets[t].0 as usize];
            for _ in 0..filter.rounds {
                match weighted_mean(m, lists.union(t), old, one_minus_cos) {
                    Some(mean) => {
                        let moved = (mean - m).norm_squared();
                        m = mean;
                        if moved < SETTLED * SETTLED {
                            break;
                        }
                    }
                    None => break,
                }
            }
            m
        };
        filter_step(normals, targets, rows().as_deref(), &mut next, seek);
    }
    for _ in 0..filter.smooth {
        let smooth = |t: usize, old: &[Vector3<f64>]| {
            let own = old[targets[t].0 as usize];
            weighted_mean(own, lists.union(t), old, one_minus_cos).unwrap_or(own)
        };
        filter_step(normals, targets, rows().as_deref(), &mut next, smooth);
    }
}

/// One step of the filter: `f(t, normals)` for the targets `rows` (`None`: all), written
/// back once every one is computed.
fn filter_step(
    normals: &mut [Vector3<f64>],
    targets: &[(u32, u16)],
    rows: Option<&[u32]>,
    next: &mut [Vector3<f64>],
    f: impl Fn(usize, &[Vector3<f64>]) -> Vector3<f64> + Sync,
) {
    let old = &*normals;
    match rows {
        None => {
            next.par_iter_mut()
                .enumerate()
                .for_each(|(t, out)| *out = f(t, old));
            write_back(normals, targets, next);
        }
        Some(rows) => {
            let done: Vec<Vector3<f64>> = rows.par_iter().map(|&t| f(t as usize, old)).collect();
            for (&t, n) in rows.iter().zip(done) {
                normals[targets[t as usize].0 as usize] = n;
            }
        }
    }
}

/// The unit mean of `normals[j]` over `near`, each oriented like `m` and weighted by its
/// angle to `m`; `None` where the weights vanish.
fn weighted_mean(
    m: Vector3<f64>,
    near: &[u32],
    normals: &[Vector3<f64>],
    one_minus_cos: f64,
) -> Option<Vector3<f64>> {
    let mut sum = Vector3::zeros();
    for &j in near {
        let n = normals[j as usize];
        let c = m.dot(&n);
        if c.is_finite() {
            sum += (weight(c.abs(), one_minus_cos) * c.signum()) * n;
        }
    }
    let len = sum.norm();
    (len > 0.0 && len.is_finite()).then(|| sum / len)
}

fn write_back(normals: &mut [Vector3<f64>], targets: &[(u32, u16)], next: &[Vector3<f64>]) {
    for (&(g, _), n) in targets.iter().zip(next) {
        normals[g as usize] = *n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points, their true normals, the filter's targets and neighbour lists.
    type Edge = (
        Vec<[f64; 3]>,
        Vec<Vector3<f64>>,
        Vec<(u32, u16)>,
        NeighborLists,
    );

    /// Points on two faces of a 90° edge (the planes z = 0 for x ≥ 0 and x = 0 for z ≤ 0,
    /// 8 rows along y), each point's neighbours all points within `radius`.
    fn edge(radius: f64) -> Edge {
        let mut points = Vec::new();
        let mut truth = Vec::new();
        for j in 0..8 {
            let y = 0.1 * j as f64;
            for i in 0..10 {
                let s = 0.1 * i as f64 + 0.05;
                points.push([s, y, 0.0]);
                truth.push(Vector3::z());
                // The second face's rows a little further from the edge: no point is
                // exactly between the faces.
                points.push([0.0, y, -s - 0.03]);
                truth.push(Vector3::x());
            }
        }
        let (targets, lists) = within(&points, radius);
        (points, truth, targets, lists)
    }

    /// Every point a target, its neighbours all points within `radius` (itself included).
    fn within(points: &[[f64; 3]], radius: f64) -> (Vec<(u32, u16)>, NeighborLists) {
        let targets: Vec<(u32, u16)> = (0..points.len() as u32).map(|g| (g, 0)).collect();
        let mut lists = NeighborLists::new(1);
        for p in points {
            let near: Vec<u32> = (0..points.len() as u32)
                .filter(|&j| {
                    let q = points[j as usize];
                    (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>() <= radius * radius
                })
                .collect();
            lists.push_point([&near[..]]);
        }
        (targets, lists)
    }

    #[test]
    fn normals_blended_across_an_edge_go_to_one_face_or_the_other() {
        let (points, truth, targets, lists) = edge(0.35);
        // Each normal blended with the other face's, 45° at the edge and less away from it.
        let mut normals: Vec<Vector3<f64>> = points
            .iter()
            .zip(&truth)
            .map(|(p, n)| {
                let s = p[0].max(-p[2]);
                let tilt = (45.0 * (1.0 - s / 0.3).max(0.0)).to_radians();
                let other = if n.z > 0.5 {
                    Vector3::x()
                } else {
                    Vector3::z()
                };
                (n * tilt.cos() + other * tilt.sin()).normalize()
            })
            .collect();
        let angle =
            |a: &Vector3<f64>, b: &Vector3<f64>| a.dot(b).abs().min(1.0).acos().to_degrees();
        // The largest angle from a normal to the nearer of the two faces' normals.
        let between = |normals: &[Vector3<f64>]| {
            normals
                .iter()
                .map(|n| angle(n, &Vector3::z()).min(angle(n, &Vector3::x())))
                .fold(0.0, f64::max)
        };
        let before = between(&normals);
        assert!(before > 35.0, "{before}");
        let filter = FaceFilter {
            rounds: 20,
            smooth: 5,
            angle: 20.0,
        };
        sharpen(&mut normals, &targets, &lists, filter);
        // No normal left between the faces: a 40° crease test now tells them apart.
        let after = between(&normals);
        assert!(after < 10.0, "{after} (was {before})");
        // Away from the edge every normal is its own face's.
        for ((p, n), t) in points.iter().zip(&normals).zip(&truth) {
            if p[0].max(-p[2]) > 0.2 {
                assert!(angle(n, t) < 10.0, "{p:?}: {}", angle(n, t));
            }
        }
    }

    /// Mode seeking alone leaves a curved surface's normals where they are: on a cylinder
    /// of radius 1 sampled every 2°, with neighbours within 0.3 (±17°), each interior
    /// normal stays within 0.5° of the truth.
    #[test]
    fn mode_seeking_keeps_a_cylinder_round() {
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for j in 0..4 {
            for i in 0..90 {
                let a = (2.0 * i as f64).to_radians();
                points.push([a.cos(), a.sin(), 0.05 * j as f64]);
                normals.push(Vector3::new(a.cos(), a.sin(), 0.0));
            }
        }
        let (targets, lists) = within(&points, 0.3);
        let truth = normals.clone();
        let filter = FaceFilter {
            rounds: 20,
            smooth: 0,
            angle: 20.0,
        };
        sharpen(&mut normals, &targets, &lists, filter);
        for (k, (n, t)) in normals.iter().zip(&truth).enumerate() {
            if (10..80).contains(&(k % 90)) {
                let off = n.dot(t).min(1.0).acos().to_degrees();
                assert!(off < 0.5, "point {k}: {off}°");
            }
        }
    }

    #[test]
    fn a_plane_keeps_its_normal_and_orientation_does_not_matter() {
        let (points, _, targets, lists) = edge(0.25);
        // Only the z = 0 face, normals alternately up and down.
        let mut normals: Vec<Vector3<f64>> = points
            .iter()
            .enumerate()
            .map(|(k, p)| {
                if p[2] == 0.0 && p[0] > 0.0 {
                    if k % 4 == 0 {
                        -Vector3::z()
                    } else {
                        Vector3::z()
                    }
                } else {
                    Vector3::repeat(f64::NAN)
                }
            })
            .collect();
        let before = normals.clone();
        let filter = FaceFilter {
            rounds: 5,
            smooth: 5,
            angle: 20.0,
        };
        sharpen(&mut normals, &targets, &lists, filter);
        for (a, b) in normals.iter().zip(&before) {
            if b.x.is_finite() {
                assert!((a - b).norm() < 1e-12, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn zero_rounds_and_smoothing_change_nothing() {
        let (_, truth, targets, lists) = edge(0.25);
        let mut normals = truth.clone();
        normals[3] = Vector3::new(1.0, 1.0, 0.0).normalize();
        let before = normals.clone();
        let filter = FaceFilter {
            rounds: 0,
            smooth: 0,
            angle: 20.0,
        };
        sharpen(&mut normals, &targets, &lists, filter);
        assert_eq!(normals, before);
    }
}
