//! Normal estimation from a neighbourhood (paper §III-B, §III-D).
//!
//! PCA: the eigenvector of the smallest eigenvalue of the covariance about the
//! centroid. The sign is chosen by the caller's reference direction (towards
//! the sensor at first, then the previous iteration's normal).

use nalgebra::{Matrix3, Vector3};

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
    /// Upper triangle of `Σ d dᵀ` (xx, xy, xz, yy, yz, zz): the products are symmetric
    /// bit for bit, so the mirror entries are not summed twice.
    outer: [f64; 6],
    count: usize,
}

impl CovarianceAccumulator {
    /// Starts an empty accumulation; `origin` should lie near the points.
    pub fn new(origin: Vector3<f64>) -> Self {
        CovarianceAccumulator {
            origin,
            sum: Vector3::zeros(),
            outer: [0.0; 6],
            count: 0,
        }
    }

    /// Adds one point.
    #[inline]
    pub fn add(&mut self, p: &Vector3<f64>) {
        let d = p - self.origin;
        self.sum += d;
        let o = &mut self.outer;
        o[0] += d.x * d.x;
        o[1] += d.x * d.y;
        o[2] += d.x * d.z;
        o[3] += d.y * d.y;
        o[4] += d.y * d.z;
        o[5] += d.z * d.z;
        self.count += 1;
    }

    /// `Σ d dᵀ` over the points added, `d` relative to the origin.
    fn outer(&self) -> Matrix3<f64> {
        let [xx, xy, xz, yy, yz, zz] = self.outer;
        Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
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
        let cov = self.outer() / n - mean * mean.transpose();
        let (values, vector) = smallest_eigen(&cov);
        let (l0, l1, l2) = (values[0].max(0.0), values[1], values[2]);
        if !(l1.is_finite() && l2.is_finite()) || l1 <= 1e-12 * l2.max(f64::MIN_POSITIVE) {
            return None;
        }
        let mut normal = vector;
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

/// One Jacobi rotation zeroing `a[P][Q]` (`R` the third index), applied to `a` and to the
/// columns of `v`; `false` when the entry is zero or negligible (then set to zero).
#[inline(always)]
fn jacobi_rotation<const P: usize, const Q: usize, const R: usize>(
    a: &mut [[f64; 3]; 3],
    v: &mut [[f64; 3]; 3],
) -> bool {
    let apq = a[P][Q];
    if apq == 0.0 {
        return false;
    }
    let (app, aqq) = (a[P][P], a[Q][Q]);
    let g = 100.0 * apq.abs();
    if app.abs() + g == app.abs() && aqq.abs() + g == aqq.abs() {
        a[P][Q] = 0.0;
        a[Q][P] = 0.0;
        return false;
    }
    let theta = 0.5 * (aqq - app) / apq;
    let t = if theta.abs() > 1e150 {
        0.5 / theta
    } else {
        theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
    };
    let c = 1.0 / (t * t + 1.0).sqrt();
    let sn = t * c;
    let tau = sn / (1.0 + c);
    a[P][P] = app - t * apq;
    a[Q][Q] = aqq + t * apq;
    a[P][Q] = 0.0;
    a[Q][P] = 0.0;
    let (arp, arq) = (a[R][P], a[R][Q]);
    let np = arp - sn * (arq + arp * tau);
    let nq = arq + sn * (arp - arq * tau);
    a[R][P] = np;
    a[P][R] = np;
    a[R][Q] = nq;
    a[Q][R] = nq;
    for row in v.iter_mut() {
        let (x, y) = (row[P], row[Q]);
        row[P] = x - sn * (y + x * tau);
        row[Q] = y + sn * (x - y * tau);
    }
    true
}

/// Eigenvalues (ascending) of a symmetric 3 × 3 matrix and a unit eigenvector of the
/// smallest, by cyclic Jacobi rotations: each rotation zeroes one off-diagonal entry, and
/// an entry is dropped once it no longer changes the diagonal entries it couples
/// (100 · |a_pq| below half an ulp of both), so the result is accurate to rounding
/// relative to the matrix norm, like a QR solver, in 57 % of the instructions of
/// nalgebra's `SymmetricEigen` on these matrices (≈ 1,310 instead of ≈ 2,290 per call;
/// docs/performance.md, "Session 5").
fn smallest_eigen(m: &Matrix3<f64>) -> ([f64; 3], Vector3<f64>) {
    let mut a = [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ];
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let r0 = jacobi_rotation::<0, 1, 2>(&mut a, &mut v);
        let r1 = jacobi_rotation::<0, 2, 1>(&mut a, &mut v);
        let r2 = jacobi_rotation::<1, 2, 0>(&mut a, &mut v);
        if !(r0 | r1 | r2) {
            break;
        }
    }
    let d = [a[0][0], a[1][1], a[2][2]];
    let mut order = [0usize, 1, 2];
    order.sort_by(|&x, &y| d[x].total_cmp(&d[y]));
    let k = order[0];
    (order.map(|i| d[i]), Vector3::new(v[0][k], v[1][k], v[2][k]))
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
    fn jacobi_matches_a_qr_eigen_solver() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut worst_value = 0.0f64;
        for case in 0..2000 {
            // Covariance-like matrices of flat, elongated and nearly isotropic clouds, and
            // general symmetric ones, at scales far from 1.
            let scale = 10f64.powi(case % 13 - 6);
            let m = if case % 2 == 0 {
                let spread = [1.0, 0.3 + uniform(), 1e-3 * (case % 7) as f64];
                let mut acc = CovarianceAccumulator::new(Vector3::zeros());
                for _ in 0..20 {
                    let p = Vector3::new(uniform(), uniform(), uniform());
                    acc.add(&(p.component_mul(&Vector3::from(spread)) * scale));
                }
                let n = acc.count as f64;
                let mean = acc.sum / n;
                acc.outer() / n - mean * mean.transpose()
            } else {
                let b = Matrix3::from_fn(|_, _| uniform() * scale);
                b + b.transpose()
            };
            let (values, vector) = smallest_eigen(&m);
            let reference = nalgebra::SymmetricEigen::new(m);
            let mut expect = [0, 1, 2].map(|k| reference.eigenvalues[k]);
            expect.sort_by(f64::total_cmp);
            let norm = m.norm();
            for k in 0..3 {
                worst_value = worst_value.max((values[k] - expect[k]).abs() / norm);
            }
            assert!((vector.norm() - 1.0).abs() < 1e-14, "unit vector");
            // An eigenvector: the residual is at rounding level of the matrix norm.
            let residual = (m * vector - values[0] * vector).norm() / norm;
            assert!(residual < 1e-14, "case {case}: residual {residual:e}");
            // The same direction as the QR solver's when the smallest eigenvalue is apart.
            if expect[1] - expect[0] > 1e-6 * norm {
                let k = (0..3)
                    .min_by(|&x, &y| reference.eigenvalues[x].total_cmp(&reference.eigenvalues[y]))
                    .unwrap();
                let dot = vector.dot(&reference.eigenvectors.column(k)).abs();
                assert!(
                    1.0 - dot < 1e-12,
                    "case {case}: 1 - |dot| = {:e}",
                    1.0 - dot
                );
            }
        }
        assert!(
            worst_value < 1e-14,
            "eigenvalues off by {worst_value:e} of the norm"
        );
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

/// Parameters of the robust estimator (Fleishman, Cohen-Or & Silva 2005, as
/// sketched in the design): `subsets` random planes through the point, each
/// through the point and `subset_size − 1` random neighbours, scored by the
/// median absolute residual of the whole neighbourhood; then the best plane's
/// inlier set grows in order of residual, refitting, until the next residual
/// exceeds `threshold · 1.4826 · median residual` (never below σ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustParams {
    /// Random candidate planes per point.
    pub subsets: usize,
    /// Points per candidate, the point itself included (3 = an exact plane).
    pub subset_size: usize,
    /// Inlier threshold in robust standard deviations.
    pub threshold: f64,
}

/// Reusable buffers for [`robust_normal`].
#[derive(Debug, Default, Clone)]
pub struct RobustScratch {
    /// Residuals of every neighbour as [`residual_key`]s.
    keys: Vec<u64>,
    /// Selection scratch.
    tmp: Vec<u64>,
    inliers: Vec<u32>,
    pick: Vec<u32>,
}

impl RobustScratch {
    /// Indices (into the last call's `pts`) of the final inlier set, in index order.
    pub fn inliers(&self) -> &[u32] {
        &self.inliers
    }
}

/// A residual's magnitude as an integer key: the bits of a non-negative float order like
/// the float itself (`total_cmp`), so selections compare integers.
#[inline]
fn residual_key(r: f64) -> u64 {
    r.abs().to_bits()
}

/// Median of the residuals whose keys are `v` (reordered in place); `v` must not be empty.
fn median_key(v: &mut [u64]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable(mid);
    f64::from_bits(*m)
}

/// Indices of the `k` smallest `keys` under the total order (key, index) — a unique set —
/// into `out`, in index order, so the sums later taken over the set are the same on every
/// run and thread. A partial selection (`select_nth_unstable`), not a sort.
fn smallest_k(keys: &[u64], k: usize, tmp: &mut Vec<u64>, out: &mut Vec<u32>) {
    out.clear();
    if k >= keys.len() {
        out.extend(0..keys.len() as u32);
        return;
    }
    if k == 0 {
        return;
    }
    tmp.clear();
    tmp.extend_from_slice(keys);
    let (below, &mut kth, _) = tmp.select_nth_unstable(k - 1);
    // Keys equal to the k-th are taken in index order until the set has k.
    let mut ties = k - below.iter().filter(|&&x| x < kth).count();
    for (j, &x) in keys.iter().enumerate() {
        if x < kth {
            out.push(j as u32);
        } else if x == kth && ties > 0 {
            ties -= 1;
            out.push(j as u32);
        }
    }
}

/// Smallest-eigenvalue direction of the second moment of `pts` about the
/// origin (a plane forced through the point) or about their centroid.
fn fit_plane(
    pts: &[Vector3<f64>],
    idx: &[u32],
    through_origin: bool,
) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let mut acc = CovarianceAccumulator::new(Vector3::zeros());
    for &j in idx {
        acc.add(&pts[j as usize]);
    }
    if through_origin {
        let n = acc.count as f64;
        let m = acc.outer() / n;
        let (_, normal) = smallest_eigen(&m);
        let len = normal.norm();
        (len > 0.0 && len.is_finite()).then(|| (normal / len, Vector3::zeros(), 0.0))
    } else {
        let c = acc.centroid();
        acc.pca_normal(&Vector3::z())
            .map(|e| (e.normal, c, e.planarity))
    }
}

/// [`robust_normal`] skips its search where the plane of all the points leaves every
/// residual within this fraction of `sigma` (the inlier floor): no point is an outlier, and
/// the search, whose limit is at least `sigma`, grows to all of them and fits the same plane
/// (on the CAD part, 4 views: byte-identical output, CPU time 22.1 → 16.1 s). The
/// floor is absolute, unlike session 11's median-scaled limit, so a plane blended across a
/// crease, whose far samples lie well past σ, still gets the search (docs/performance.md).
const PLANAR: f64 = 0.5;

/// Robust normal of a neighbourhood given relative to the point (`pts`
/// contains the point itself at the origin, or not; either works), oriented
/// towards `reference`. `sigma` is the noise level (a floor for the inlier
/// threshold). `None` when no candidate plane is defined.
pub fn robust_normal(
    pts: &[Vector3<f64>],
    sigma: f64,
    params: &RobustParams,
    rng: &mut crate::synthetic::Rng,
    reference: &Vector3<f64>,
    s: &mut RobustScratch,
) -> Option<NormalEstimate> {
    let n = pts.len();
    // No estimate leaves no inliers (never a previous call's).
    s.inliers.clear();
    if n < 3 {
        return None;
    }
    let scale = pts.iter().map(|p| p.norm()).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    // 0. Where the plane of all the points leaves every residual well within the floor,
    //    the forward search would keep them all: that plane is the estimate.
    s.inliers.extend(0..n as u32);
    if let Some((nrm, c, planarity)) = fit_plane(pts, &s.inliers, false) {
        let within = PLANAR * sigma;
        if pts.iter().all(|p| (p - c).dot(&nrm).abs() <= within) {
            let normal = if nrm.dot(reference) < 0.0 { -nrm } else { nrm };
            return Some(NormalEstimate { normal, planarity });
        }
    }
    s.inliers.clear();
    // 1. Random candidate planes through the point, scored by the median residual.
    let m = params.subset_size.clamp(3, n + 1) - 1;
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for _ in 0..params.subsets {
        s.pick.clear();
        let mut tries = 0;
        while s.pick.len() < m && tries < 8 * m {
            tries += 1;
            let j = (rng.next_u64() % n as u64) as u32;
            if pts[j as usize].norm() > 1e-9 * scale && !s.pick.contains(&j) {
                s.pick.push(j);
            }
        }
        if s.pick.len() < 2 {
            continue;
        }
        let normal = if s.pick.len() == 2 {
            let c = pts[s.pick[0] as usize].cross(&pts[s.pick[1] as usize]);
            let len = c.norm();
            if len <= 1e-9 * scale * scale {
                continue;
            }
            c / len
        } else {
            match fit_plane(pts, &s.pick, true) {
                Some((nrm, _, _)) => nrm,
                None => continue,
            }
        };
        s.tmp.clear();
        s.tmp
            .extend(pts.iter().map(|p| residual_key(p.dot(&normal))));
        // The median beats the best score iff more than half the keys lie below it:
        // a count, cheaper than the selection, decides most candidates.
        if let Some((b, _)) = best {
            let bk = b.to_bits();
            if s.tmp.iter().filter(|&&x| x < bk).count() <= s.tmp.len() / 2 {
                continue;
            }
        }
        let score = median_key(&mut s.tmp);
        best = Some((score, normal));
    }
    let (_, mut normal) = best?;
    // 2. Forward search: grow the inlier set in order of residual.
    let start = (m + 1).max(6).min(n);
    s.keys.clear();
    s.keys
        .extend(pts.iter().map(|p| residual_key(p.dot(&normal))));
    smallest_k(&s.keys, start, &mut s.tmp, &mut s.inliers);
    let mut planarity = 0.0;
    for _ in 0..12 {
        let Some((nrm, c, pl)) = fit_plane(pts, &s.inliers, false) else {
            break;
        };
        normal = nrm;
        planarity = pl;
        s.keys.clear();
        s.keys
            .extend(pts.iter().map(|p| residual_key((p - c).dot(&normal))));
        s.tmp.clear();
        s.tmp.extend(s.inliers.iter().map(|&j| s.keys[j as usize]));
        let med = median_key(&mut s.tmp);
        let limit = (params.threshold * 1.4826 * med).max(sigma);
        let lk = limit.to_bits();
        let count = if limit >= 0.0 {
            s.keys.iter().filter(|&&x| x <= lk).count()
        } else {
            0
        };
        let within = count.max(3);
        // Grow by at most half the current set per round, so that one bad
        // plane cannot swallow the other side of an edge at once.
        let next = within
            .min(s.inliers.len() + s.inliers.len().div_ceil(2))
            .min(n);
        if next == s.inliers.len() {
            break;
        }
        if next == count && limit >= 0.0 {
            // Uncapped: the `next` smallest are exactly the keys within the limit.
            s.inliers.clear();
            s.inliers
                .extend((0..n as u32).filter(|&j| s.keys[j as usize] <= lk));
        } else {
            smallest_k(&s.keys, next, &mut s.tmp, &mut s.inliers);
        }
    }
    if normal.dot(reference) < 0.0 {
        normal = -normal;
    }
    Some(NormalEstimate { normal, planarity })
}

/// A per-point generator seed from the job seed, the point and the iteration
/// (SplitMix64 finaliser), so results do not depend on scheduling.
pub fn point_seed(job_seed: u64, point: u64, iteration: u64) -> u64 {
    let mut z = job_seed
        ^ point.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ iteration.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod robust_tests {
    use super::*;
    use crate::neighborhood::ScanIndex;
    use crate::synthetic::Rng;

    #[test]
    fn no_estimate_leaves_no_inliers() {
        let mut s = RobustScratch::default();
        let mut rng = Rng::new(1);
        let params = RobustParams {
            subsets: 16,
            subset_size: 3,
            threshold: 2.5,
        };
        let plane: Vec<Vector3<f64>> = (0..30)
            .map(|i| Vector3::new((i % 6) as f64, (i / 6) as f64, 0.0))
            .collect();
        assert!(robust_normal(&plane, 0.01, &params, &mut rng, &Vector3::z(), &mut s).is_some());
        assert!(!s.inliers().is_empty());
        let cluster = vec![Vector3::zeros(); 5];
        assert!(robust_normal(&cluster, 0.01, &params, &mut rng, &Vector3::z(), &mut s).is_none());
        assert!(s.inliers().is_empty());
    }

    #[test]
    fn a_plane_within_the_floor_keeps_every_point_and_an_outlier_is_still_cut() {
        let mut s = RobustScratch::default();
        let params = RobustParams {
            subsets: 16,
            subset_size: 3,
            threshold: 2.5,
        };
        let sigma = 0.01;
        let tilt = Vector3::new(0.1, -0.2, 1.0).normalize();
        let u = tilt.cross(&Vector3::x()).normalize();
        let w = tilt.cross(&u);
        let mut plane: Vec<Vector3<f64>> = (0..49)
            .map(|i| {
                let (a, b) = ((i % 7) as f64 - 3.0, (i / 7) as f64 - 3.0);
                a * 0.1 * u + b * 0.1 * w + (0.1 * sigma * ((i * 7 % 5) as f64 - 2.0) / 2.0) * tilt
            })
            .collect();
        let est = robust_normal(&plane, sigma, &params, &mut Rng::new(3), &tilt, &mut s).unwrap();
        assert_eq!(s.inliers().len(), plane.len());
        assert!(est.normal.dot(&tilt) > 1.0 - 1e-4, "{:?}", est.normal);
        plane[10] += 3.0 * sigma * tilt;
        let est = robust_normal(&plane, sigma, &params, &mut Rng::new(3), &tilt, &mut s).unwrap();
        assert!(!s.inliers().contains(&10), "the outlier is an inlier");
        assert_eq!(s.inliers().len(), plane.len() - 1);
        assert!(est.normal.dot(&tilt) > 1.0 - 1e-4, "{:?}", est.normal);
    }

    /// A noiseless cube surface sampled on jittered grids; returns points and true normals.
    fn cube(half: f64, per_side: usize, rng: &mut Rng) -> (Vec<[f64; 3]>, Vec<Vector3<f64>>) {
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        let h = 2.0 * half / per_side as f64;
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                for i in 0..per_side {
                    for j in 0..per_side {
                        let a = -half + (i as f64 + 0.25 + 0.5 * rng.uniform()) * h;
                        let b = -half + (j as f64 + 0.25 + 0.5 * rng.uniform()) * h;
                        let mut p = [0.0; 3];
                        p[axis] = sign * half;
                        p[(axis + 1) % 3] = a;
                        p[(axis + 2) % 3] = b;
                        let mut n = Vector3::zeros();
                        n[axis] = sign;
                        pts.push(p);
                        nrm.push(n);
                    }
                }
            }
        }
        (pts, nrm)
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.dot(b).abs().min(1.0).acos().to_degrees()
    }

    #[test]
    fn robust_keeps_edges_that_pca_blends() {
        let mut rng = Rng::new(2);
        let (half, per_side) = (1.0, 40);
        let h = 2.0 * half / per_side as f64;
        let (pts, truth) = cube(half, per_side, &mut rng);
        let index = ScanIndex::build(&pts).unwrap();
        let params = RobustParams {
            subsets: 16,
            subset_size: 3,
            threshold: 2.5,
        };
        let mut scratch = RobustScratch::default();
        let (mut near, mut robust_ok, mut pca_ok) = (0, 0, 0);
        let mut found = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            // Distance to the nearest cube edge: the second-largest |coordinate| gap.
            let mut gaps: Vec<f64> = p.iter().map(|v| half - v.abs()).collect();
            gaps.sort_by(f64::total_cmp);
            if gaps[1] > 2.0 * h {
                continue;
            }
            near += 1;
            found.clear();
            index.nearest(p, 24, &mut found);
            let c = Vector3::from(*p);
            let rel: Vec<Vector3<f64>> = found
                .iter()
                .map(|&(j, _)| Vector3::from(pts[j as usize]) - c)
                .collect();
            let mut acc = CovarianceAccumulator::new(c);
            rel.iter().for_each(|r| acc.add(&(r + c)));
            let pca = acc.pca_normal(&truth[i]).unwrap().normal;
            let mut r = Rng::new(point_seed(0, i as u64, 0));
            let rob = robust_normal(&rel, 1e-9, &params, &mut r, &truth[i], &mut scratch)
                .unwrap()
                .normal;
            robust_ok += usize::from(angle_deg(&rob, &truth[i]) < 5.0);
            pca_ok += usize::from(angle_deg(&pca, &truth[i]) < 5.0);
        }
        let (fr, fp) = (robust_ok as f64 / near as f64, pca_ok as f64 / near as f64);
        eprintln!(
            "points within 2 spacings of an edge: {near}; within 5°: robust {fr:.3}, PCA {fp:.3}"
        );
        assert!(fr >= 0.9, "robust {fr}");
        assert!(fp < 0.9, "PCA {fp}");
    }

    #[test]
    fn both_are_exact_on_a_plane() {
        let mut rng = Rng::new(4);
        let n = Vector3::new(0.3, 0.4, -0.2).normalize();
        let f = crate::frame::LocalFrame::from_normal(Vector3::zeros(), n);
        let rel: Vec<Vector3<f64>> = (0..40)
            .map(|_| (rng.uniform() - 0.5) * f.u + (rng.uniform() - 0.5) * f.v)
            .collect();
        let params = RobustParams {
            subsets: 8,
            subset_size: 3,
            threshold: 2.5,
        };
        let est = robust_normal(
            &rel,
            1e-9,
            &params,
            &mut rng,
            &n,
            &mut RobustScratch::default(),
        )
        .unwrap();
        assert!((est.normal - n).norm() < 1e-9);
        let mut acc = CovarianceAccumulator::new(Vector3::zeros());
        rel.iter().for_each(|r| acc.add(r));
        assert!((acc.pca_normal(&n).unwrap().normal - n).norm() < 1e-9);
    }
}
