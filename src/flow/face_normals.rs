//! The normals the crease test compares (`normals.crease_angle`): each point's robust
//! normal, sharpened by a bilateral filter on normals.
//!
//! Near a crease the robust normals of a rounded corner are rounded too: a point a σ from
//! a 90° edge gets a normal halfway between the faces, within 45° of both, so the crease
//! test leaves no neighbour out and the corner stays rounded. Averaging each normal with
//! its neighbours', weighted by how alike they are (the normal weight of CGAL's bilateral
//! smoothing, Huang et al. 2013, iterated), pulls the normals on either side of the crease
//! to their own face's and leaves smooth surfaces smooth: neighbours within the angle
//! count, the other face's do not.

use crate::neighborhood::NeighborLists;
use nalgebra::Vector3;
use rayon::prelude::*;

/// Filter parameters (`normals.crease_filter_rounds`, `normals.crease_filter_angle`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceFilter {
    /// Rounds of the filter; 0 leaves the normals as they are.
    pub rounds: usize,
    /// Degrees: the scale of the normal weight, `exp(−((1 − |nᵢ·nⱼ|) / (1 − cos a))²)`.
    pub angle: f64,
}

/// The weight of a neighbour whose normal makes `|cos|` with the point's, for a scale
/// `one_minus_cos = 1 − cos a`.
fn weight(abs_cos: f64, one_minus_cos: f64) -> f64 {
    let u = (1.0 - abs_cos) / one_minus_cos;
    (-u * u).exp()
}

/// Sharpens `normals` (indexed like the job's points; a non-finite normal is no target's
/// and is skipped) in place: `filter.rounds` rounds in which every target `t` (the point
/// `targets[t].0`) takes the unit mean of its neighbours' normals (`lists.union(t)`, itself
/// among them), each oriented like its own and weighted by [`weight`]. Every round reads
/// the previous round's normals only, so the result does not depend on the thread count.
/// A point whose weights vanish keeps its normal.
pub fn sharpen(
    normals: &mut [Vector3<f64>],
    targets: &[(u32, u16)],
    lists: &NeighborLists,
    filter: FaceFilter,
) {
    if filter.rounds == 0 {
        return;
    }
    let one_minus_cos = 1.0 - filter.angle.to_radians().cos();
    let mut next = vec![Vector3::zeros(); targets.len()];
    for _ in 0..filter.rounds {
        let old = &*normals;
        next.par_iter_mut().enumerate().for_each(|(t, out)| {
            let own = old[targets[t].0 as usize];
            let mut sum = Vector3::zeros();
            for &j in lists.union(t) {
                let n = old[j as usize];
                let c = own.dot(&n);
                if c.is_finite() {
                    sum += (weight(c.abs(), one_minus_cos) * c.signum()) * n;
                }
            }
            let len = sum.norm();
            *out = if len > 0.0 && len.is_finite() {
                sum / len
            } else {
                own
            };
        });
        for (&(g, _), n) in targets.iter().zip(&next) {
            normals[g as usize] = *n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on two faces of a 90° edge (the planes z = 0 for x ≥ 0 and x = 0 for z ≤ 0,
    /// 8 rows along y), each point's neighbours all points within `radius`.
    fn edge(
        radius: f64,
    ) -> (
        Vec<[f64; 3]>,
        Vec<Vector3<f64>>,
        Vec<(u32, u16)>,
        NeighborLists,
    ) {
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
        let targets: Vec<(u32, u16)> = (0..points.len() as u32).map(|g| (g, 0)).collect();
        let mut lists = NeighborLists::new(1);
        for p in &points {
            let near: Vec<u32> = (0..points.len() as u32)
                .filter(|&j| {
                    let q = points[j as usize];
                    (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>() <= radius * radius
                })
                .collect();
            lists.push_point([&near[..]]);
        }
        (points, truth, targets, lists)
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
    fn zero_rounds_change_nothing() {
        let (_, truth, targets, lists) = edge(0.25);
        let mut normals = truth.clone();
        normals[3] = Vector3::new(1.0, 1.0, 0.0).normalize();
        let before = normals.clone();
        let filter = FaceFilter {
            rounds: 0,
            angle: 20.0,
        };
        sharpen(&mut normals, &targets, &lists, filter);
        assert_eq!(normals, before);
    }
}
