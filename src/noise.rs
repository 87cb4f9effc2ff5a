//! Estimating the noise level σ from the data (`noise_sigma: auto`).
//!
//! For a sample of points of each scan: take the point's `k` nearest
//! neighbours in the same scan, a PCA frame at the point, and the residual of
//! the point's own height against a quadric fitted to the *other* neighbours.
//! A quadric, not a plane, so that curvature does not pass for noise. The
//! residual's variance is `σ²(1 + ℓ)` with `ℓ ≈ 6/k` the prediction leverage
//! of a six-term fit at the centre, hence the correction in [`robust_sigma`].
//! σ is `1.4826 · median |r|` (the MAD scale of a normal law).

use nalgebra::Vector3;

use crate::frame::LocalFrame;
use crate::neighborhood::ScanIndex;
use crate::normals::CovarianceAccumulator;
use crate::quadric;

/// Neighbours used per residual, given `k_min`.
pub fn residual_neighbors(k_min: usize) -> usize {
    (2 * k_min).max(24)
}

/// Scratch for [`residual`], reused across points.
#[derive(Debug, Default)]
pub struct ResidualScratch {
    found: Vec<(u32, f64)>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    hs: Vec<f64>,
}

/// Height residual of point `i` of a scan against the quadric fitted to its
/// `k` nearest neighbours (itself left out), or `None` where the fit's guard fails.
pub fn residual(
    index: &ScanIndex,
    points: &[[f64; 3]],
    i: usize,
    k: usize,
    scratch: &mut ResidualScratch,
) -> Option<f64> {
    let p = Vector3::from(points[i]);
    scratch.found.clear();
    index.nearest(&points[i], k, &mut scratch.found);
    let mut acc = CovarianceAccumulator::new(p);
    for &(j, _) in &scratch.found {
        acc.add(&Vector3::from(points[j as usize]));
    }
    let normal = acc.pca_normal(&Vector3::z())?.normal;
    let frame = LocalFrame::from_normal(p, normal);
    let (xs, ys, hs) = (&mut scratch.xs, &mut scratch.ys, &mut scratch.hs);
    xs.clear();
    ys.clear();
    hs.clear();
    let mut radius_sq: f64 = 0.0;
    for &(j, d2) in &scratch.found {
        if j as usize == i {
            continue;
        }
        let (x, y, h) = frame.to_local(&Vector3::from(points[j as usize]));
        xs.push(x);
        ys.push(y);
        hs.push(h);
        radius_sq = radius_sq.max(d2);
    }
    let fitted = quadric::centre_height(xs, ys, hs, radius_sq.sqrt())?;
    Some(-fitted)
}

/// Robust σ from residuals gathered with `k` neighbours: `1.4826 · median|r| / √(1 + 6/(k−1))`.
/// Sorts `residuals` in place. `None` when empty.
pub fn robust_sigma(residuals: &mut [f64], k: usize) -> Option<f64> {
    if residuals.is_empty() {
        return None;
    }
    for r in residuals.iter_mut() {
        *r = r.abs();
    }
    residuals.sort_by(f64::total_cmp);
    let n = residuals.len();
    let median = if n % 2 == 1 {
        residuals[n / 2]
    } else {
        0.5 * (residuals[n / 2 - 1] + residuals[n / 2])
    };
    let leverage = 6.0 / (k.max(8) - 1) as f64;
    Some(1.4826 * median / (1.0 + leverage).sqrt())
}

/// Indices of at most `max` points of a scan of `len`, evenly strided (deterministic).
pub fn sample_indices(len: usize, max: usize) -> impl Iterator<Item = usize> {
    let step = len.div_ceil(max.max(1)).max(1);
    (0..len).step_by(step)
}
