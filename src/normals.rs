//! Normal estimation from a neighbourhood (paper §III-B, §III-D).
//!
//! PCA: the eigenvector of the smallest eigenvalue of the covariance about the
//! centroid. The sign is chosen by the caller's reference direction (towards
//! the sensor at first, then the previous iteration's normal).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Ratio `λ_min / λ_mid` above which a normal is flagged unstable (the
/// neighbourhood is not flat enough for the smallest axis to be well defined).
pub const UNSTABLE_PLANARITY: f64 = 0.5;

/// A normal and how well it is defined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEstimate {
    /// Unit normal, oriented to have a non-negative dot product with the reference.
    pub normal: Vector3<f64>,
    /// `λ_min / λ_mid` of the covariance: 0 on a plane, 1 when isotropic in the two smallest axes.
    pub planarity: f64,
}

/// Accumulates the covariance of a point set about a fixed origin (for
/// conditioning), then yields its PCA normal.
#[derive(Debug, Clone, Copy)]
pub struct CovarianceAccumulator {
    origin: Vector3<f64>,
    sum: Vector3<f64>,
    outer: Matrix3<f64>,
    count: usize,
}

impl CovarianceAccumulator {
    /// Starts an empty accumulation; `origin` should lie near the points.
    pub fn new(origin: Vector3<f64>) -> Self {
        CovarianceAccumulator {
            origin,
            sum: Vector3::zeros(),
            outer: Matrix3::zeros(),
            count: 0,
        }
    }

    /// Adds one point.
    #[inline]
    pub fn add(&mut self, p: &Vector3<f64>) {
        let d = p - self.origin;
        self.sum += d;
        self.outer += d * d.transpose();
        self.count += 1;
    }

    /// Number of points added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Centroid of the points added.
    pub fn centroid(&self) -> Vector3<f64> {
        self.origin + self.sum / self.count.max(1) as f64
    }

    /// PCA normal oriented towards `reference`, or `None` for fewer than three
    /// points or a neighbourhood that does not span a plane (all on a line).
    pub fn pca_normal(&self, reference: &Vector3<f64>) -> Option<NormalEstimate> {
        if self.count < 3 {
            return None;
        }
        let n = self.count as f64;
        let mean = self.sum / n;
        let cov = self.outer / n - mean * mean.transpose();
        let eig = SymmetricEigen::new(cov);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let (l0, l1) = (
            eig.eigenvalues[order[0]].max(0.0),
            eig.eigenvalues[order[1]],
        );
        let l2 = eig.eigenvalues[order[2]];
        if !(l1.is_finite() && l2.is_finite()) || l1 <= 1e-12 * l2.max(f64::MIN_POSITIVE) {
            return None;
        }
        let mut normal: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
        let len = normal.norm();
        if !(len.is_finite() && len > 0.0) {
            return None;
        }
        normal /= len;
        if normal.dot(reference) < 0.0 {
            normal = -normal;
        }
        Some(NormalEstimate {
            normal,
            planarity: l0 / l1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_points(n: &Vector3<f64>) -> Vec<Vector3<f64>> {
        let f = crate::frame::LocalFrame::from_normal(Vector3::new(1.0, 2.0, 3.0), *n);
        let mut out = Vec::new();
        for i in -3..=3 {
            for j in -3..=3 {
                let (x, y) = (i as f64 * 0.1 + 0.01 * j as f64, j as f64 * 0.1);
                out.push(f.origin + x * f.u + y * f.v);
            }
        }
        out
    }

    #[test]
    fn plane_normal_is_exact_and_oriented() {
        let n = Vector3::new(0.2, -0.5, 0.8).normalize();
        let pts = plane_points(&n);
        let mut acc = CovarianceAccumulator::new(pts[0]);
        pts.iter().for_each(|p| acc.add(p));
        let est = acc.pca_normal(&(-n)).unwrap();
        assert!((est.normal + n).norm() < 1e-9);
        assert!(est.planarity < 1e-9);
    }

    #[test]
    fn line_and_too_few_points_have_no_normal() {
        let mut acc = CovarianceAccumulator::new(Vector3::zeros());
        for i in 0..10 {
            acc.add(&Vector3::new(i as f64, 2.0 * i as f64, 0.0));
        }
        assert!(acc.pca_normal(&Vector3::z()).is_none());
        let mut acc = CovarianceAccumulator::new(Vector3::zeros());
        acc.add(&Vector3::x());
        acc.add(&Vector3::y());
        assert!(acc.pca_normal(&Vector3::z()).is_none());
    }
}
