//! Estimating the noise level σ from the data (`noise_sigma: auto`).
//!
//! A range sensor's noise is depth noise *along its rays*, and σ is that depth
//! noise. The estimate therefore works in the scan's own ray space
//! ([`RayView`]): every point is a unit direction `u` from the sensor and a
//! range `ρ`, and only `ρ` is noisy. For a sample of points of each scan:
//!
//! 1. take the point's `k` nearest neighbours *by direction* — noise does not
//!    move a point's direction, so the neighbourhood is the same at any noise
//!    level (a 3D k-nearest neighbourhood keeps the neighbours whose noise
//!    happens to be close to the point's own and shrinks the residuals once σ
//!    approaches the sample spacing);
//! 2. fit the neighbours' ranges (the point itself left out) with a guarded
//!    quadric `ρ(x, y)` over the tangent plane of the point's ray (`x`, `y`
//!    gnomonic coordinates times `ρ`): curvature does not pass for noise, and
//!    the tangent coordinates are exact, so the fit has no errors-in-variables
//!    tilt;
//! 3. the point's residual `r = ρᵢ − ρ̂(0, 0)` has variance `σ²(1 + ℓ)`, where
//!    `ℓ = Σ wⱼ²` is the exact leverage of that fit's prediction at the centre
//!    ([`LocalFit::leverage`]), so `r / √(1 + ℓ)` is the depth noise itself: no
//!    `cos θ` conversion is needed, unlike for residuals along a normal;
//! 4. the fit's gradient gives the incidence, `cos θ = 1 / √(1 + |∇ρ|²)`; only
//!    points seen within 45° of the normal (`cos θ ≥` [`GRAZING_COS`]) are kept,
//!    because at grazing incidence `ρ` is steep and the quadric's third-order
//!    error and depth discontinuities (occlusion edges) dominate. Where fewer
//!    than [`MIN_KEPT_FRACTION`] of the residuals pass, the most frontal ones
//!    are kept instead. The gate depends only on the neighbours, not on the
//!    point's own noise, so it does not bias the residuals it keeps.
//!
//! σ is `1.4826 · median |r / √(1 + ℓ)|` (the MAD scale of a normal law), per
//! scan ([`sigma_of`]) and over all scans' kept residuals together for the job.
//!
//! The previous estimator — residuals along the local PCA normal in a 3D
//! k-nearest neighbourhood, [`normal_residual`] and [`normal_sigma`] — is kept
//! for scans without a usable ray space (no residual passes the fit's guard)
//! and for comparison (`examples/sigma_table.rs`). It measures `σ·|cos θ|`
//! rather than σ and underestimates the depth noise by 20–50 %; see
//! `docs/sigma.md`.

use nalgebra::{Matrix6, Vector3, Vector6};

use crate::frame::LocalFrame;
use crate::neighborhood::{IndexError, ScanIndex};
use crate::normals::CovarianceAccumulator;
use crate::quadric;

/// Smallest `cos θ` (ray against surface normal) of a residual kept: 45°.
pub const GRAZING_COS: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Least fraction of a scan's residuals kept; when fewer pass [`GRAZING_COS`],
/// this fraction with the largest `cos θ` is kept instead.
pub const MIN_KEPT_FRACTION: f64 = 0.2;

/// A neighbour farther from the fit than this many robust scales of the fit's
/// residuals is dropped and the fit repeated (outliers, the far side of an edge).
pub const TRIM_SCALES: f64 = 3.0;

/// Most trimming passes per fit.
const TRIM_PASSES: usize = 2;

/// MAD consistency factor of a normal law.
const MAD_TO_SIGMA: f64 = 1.4826;

/// Smallest ratio of the Cholesky factor's diagonal entries (min / max) a fit accepts.
const MIN_CONDITION: f64 = 1e-4;

/// Neighbours by direction per ray-space residual (the point itself included).
///
/// Fewer neighbours mean less shape in the fit (see `docs/sigma.md`); the leverage
/// correction is exact at any count.
pub const RAY_NEIGHBORS: usize = 16;

/// Neighbours per [`normal_residual`], given `k_min`.
pub fn residual_neighbors(k_min: usize) -> usize {
    (2 * k_min).max(24)
}

/// Scratch for the residual functions, reused across points.
#[derive(Debug, Default)]
pub struct ResidualScratch {
    found: Vec<(u32, f64)>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    hs: Vec<f64>,
    es: Vec<f64>,
}

/// A least-squares quadric `h = a₀ + a₁x + a₂y + a₃x² + a₄xy + a₅y²`, seen from the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFit {
    /// Fitted height at the origin, `a₀`.
    pub centre: f64,
    /// Gradient at the origin, `(a₁, a₂)`, in height per unit of `x`, `y`.
    pub gradient: (f64, f64),
    /// `Σ wⱼ²` of the weights `wⱼ` that make `a₀ = Σ wⱼ hⱼ`: with independent
    /// height noise σ, `a₀` has variance `σ² · leverage`.
    pub leverage: f64,
    /// All six coefficients, for normalised coordinates `x / scale`, `y / scale`.
    coef: [f64; 6],
    /// `1 / scale`.
    inv_scale: f64,
}

impl LocalFit {
    /// The fitted height at `(x, y)`.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let (x, y) = (x * self.inv_scale, y * self.inv_scale);
        let c = &self.coef;
        c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * x * y + c[5] * y * y
    }
}

/// Fits the quadric to `(xs, ys, hs)`, or `None` when the guard fails: fewer than
/// [`quadric::MIN_SAMPLES`] samples, a quadrant around the origin without samples,
/// or an ill-conditioned system. `scale` (about the sample radius) normalises `x`, `y`.
pub fn local_fit(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64) -> Option<LocalFit> {
    if xs.len() < quadric::MIN_SAMPLES || scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let inv = 1.0 / scale;
    let mut quadrants = [false; 4];
    let mut ata = Matrix6::<f64>::zeros();
    let mut atb = Vector6::<f64>::zeros();
    for ((&x, &y), &h) in xs.iter().zip(ys).zip(hs) {
        let (x, y) = (x * inv, y * inv);
        if x != 0.0 || y != 0.0 {
            quadrants[usize::from(x < 0.0) * 2 + usize::from(y < 0.0)] = true;
        }
        let phi = Vector6::new(1.0, x, y, x * x, x * y, y * y);
        ata += phi * phi.transpose();
        atb += phi * h;
    }
    if !quadrants.iter().all(|&q| q) {
        return None;
    }
    let chol = ata.cholesky()?;
    let l = chol.l_dirty();
    let (lo, hi) = (0..6)
        .map(|i| l[(i, i)])
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        });
    if lo.is_nan() || lo <= MIN_CONDITION * hi {
        return None;
    }
    let coef = chol.solve(&atb);
    // a₀ = e₀ᵀ (AᵀA)⁻¹ Aᵀ h, so Σ w² = e₀ᵀ (AᵀA)⁻¹ e₀.
    let leverage = chol.solve(&Vector6::x())[0];
    let fit = LocalFit {
        centre: coef[0],
        gradient: (coef[1] * inv, coef[2] * inv),
        leverage,
        coef: [coef[0], coef[1], coef[2], coef[3], coef[4], coef[5]],
        inv_scale: inv,
    };
    let finite = fit.centre.is_finite()
        && fit.gradient.0.is_finite()
        && fit.gradient.1.is_finite()
        && fit.leverage.is_finite();
    finite.then_some(fit)
}

/// One point's depth residual in ray space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayResidual {
    /// Measured minus fitted range.
    pub residual: f64,
    /// Leverage of the fitted range ([`LocalFit::leverage`]).
    pub leverage: f64,
    /// `cos θ` between the ray and the fitted surface's normal.
    pub cos: f64,
    /// Neighbours found (the point itself excluded).
    pub found: usize,
    /// Neighbours in the final fit (after trimming).
    pub used: usize,
    /// Largest gap between consecutive sorted neighbour ranges over their spread.
    pub gap: f64,
}

impl RayResidual {
    /// `residual / √(1 + leverage)`: distributed as the depth noise.
    pub fn standardized(&self) -> f64 {
        self.residual / (1.0 + self.leverage).sqrt()
    }
}

/// A scan as its sensor sees it: the unit direction and range of every point,
/// with a k-d tree over the directions.
pub struct RayView {
    dirs: Vec<[f64; 3]>,
    ranges: Vec<f64>,
    index: ScanIndex,
}

impl std::fmt::Debug for RayView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RayView")
            .field("len", &self.dirs.len())
            .finish()
    }
}

impl RayView {
    /// The ray space of `points` (world frame) seen from `sensor` (world frame).
    /// A point at the sensor gets range 0 and no residual.
    ///
    /// # Errors
    ///
    /// As [`ScanIndex::build`]: no points, or a non-finite point or sensor.
    pub fn new(points: &[[f64; 3]], sensor: [f64; 3]) -> Result<RayView, IndexError> {
        let s = Vector3::from(sensor);
        let (dirs, ranges): (Vec<[f64; 3]>, Vec<f64>) = points
            .iter()
            .map(|p| {
                let d = Vector3::from(*p) - s;
                let rho = d.norm();
                if rho > 0.0 {
                    let u = d / rho;
                    ([u.x, u.y, u.z], rho)
                } else {
                    ([0.0; 3], 0.0)
                }
            })
            .unzip();
        let index = ScanIndex::build(&dirs)?;
        Ok(RayView {
            dirs,
            ranges,
            index,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.dirs.len()
    }

    /// True when there are no points (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }

    /// Depth residual of point `i` against the quadric fitted to the ranges of
    /// its `k` nearest neighbours by direction (itself left out), or `None`
    /// where the fit's guard fails.
    pub fn residual(
        &self,
        i: usize,
        k: usize,
        scratch: &mut ResidualScratch,
    ) -> Option<RayResidual> {
        let rho = self.ranges[i];
        if rho.is_nan() || rho <= 0.0 {
            return None;
        }
        let ui = Vector3::from(self.dirs[i]);
        scratch.found.clear();
        self.index.nearest(&self.dirs[i], k, &mut scratch.found);
        let frame = LocalFrame::from_normal(Vector3::zeros(), ui);
        let (xs, ys, hs) = (&mut scratch.xs, &mut scratch.ys, &mut scratch.hs);
        xs.clear();
        ys.clear();
        hs.clear();
        let mut radius: f64 = 0.0;
        for &(j, _) in &scratch.found {
            let j = j as usize;
            let uj = Vector3::from(self.dirs[j]);
            let c = uj.dot(&ui);
            if j == i || c <= 0.0 || self.ranges[j] <= 0.0 {
                continue;
            }
            // Gnomonic projection onto the plane ⟂ uᵢ at distance ρᵢ.
            let (x, y) = (uj.dot(&frame.u) * rho / c, uj.dot(&frame.v) * rho / c);
            xs.push(x);
            ys.push(y);
            hs.push(self.ranges[j] - rho);
            radius = radius.max(x.hypot(y));
        }
        let found = xs.len();
        let gap = {
            let es = &mut scratch.es;
            es.clear();
            es.extend(hs.iter().copied());
            es.push(0.0);
            es.sort_by(f64::total_cmp);
            let spread = es[es.len() - 1] - es[0];
            let g = es.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
            if spread > 0.0 { g / spread } else { 0.0 }
        };
        let mut fit = local_fit(xs, ys, hs, radius)?;
        for _ in 0..TRIM_PASSES {
            if !trim(&fit, xs, ys, hs, &mut scratch.es) {
                break;
            }
            fit = local_fit(xs, ys, hs, radius)?;
        }
        let (gx, gy) = fit.gradient;
        Some(RayResidual {
            residual: -fit.centre,
            leverage: fit.leverage,
            cos: 1.0 / (1.0 + gx * gx + gy * gy).sqrt(),
            found,
            used: xs.len(),
            gap,
        })
    }
}

/// Drops the samples farther from `fit` than [`TRIM_SCALES`] robust scales of the
/// residuals (`1.4826 · median`); true when any was dropped.
fn trim(
    fit: &LocalFit,
    xs: &mut Vec<f64>,
    ys: &mut Vec<f64>,
    hs: &mut Vec<f64>,
    es: &mut Vec<f64>,
) -> bool {
    es.clear();
    es.extend(
        xs.iter()
            .zip(ys.iter())
            .zip(hs.iter())
            .map(|((&x, &y), &h)| (h - fit.height(x, y)).abs()),
    );
    let largest = es.iter().copied().fold(0.0, f64::max);
    let Some(scale) = sigma_of(&mut es.clone()) else {
        return false;
    };
    let limit = TRIM_SCALES * scale;
    if !(largest > limit) {
        return false;
    }
    let mut keep = 0;
    for j in 0..xs.len() {
        let e = (hs[j] - fit.height(xs[j], ys[j])).abs();
        if e <= limit {
            xs[keep] = xs[j];
            ys[keep] = ys[j];
            hs[keep] = hs[j];
            keep += 1;
        }
    }
    xs.truncate(keep);
    ys.truncate(keep);
    hs.truncate(keep);
    true
}

/// The standardized residuals ([`RayResidual::standardized`]) of one scan that pass the
/// incidence gate: `cos θ ≥` [`GRAZING_COS`], or the [`MIN_KEPT_FRACTION`] most frontal
/// ones when fewer pass. Deterministic (ties in `cos θ` keep the input order).
pub fn kept_residuals(residuals: &[RayResidual]) -> Vec<f64> {
    let min_kept = (MIN_KEPT_FRACTION * residuals.len() as f64).ceil() as usize;
    let passing = residuals.iter().filter(|r| r.cos >= GRAZING_COS).count();
    if passing >= min_kept {
        return residuals
            .iter()
            .filter(|r| r.cos >= GRAZING_COS)
            .map(RayResidual::standardized)
            .collect();
    }
    let mut order: Vec<usize> = (0..residuals.len()).collect();
    order.sort_by(|&a, &b| residuals[b].cos.total_cmp(&residuals[a].cos));
    order[..min_kept]
        .iter()
        .map(|&i| residuals[i].standardized())
        .collect()
}

/// `1.4826 · median |v|`, the MAD scale of a normal law. Reorders `values` and
/// replaces them by their absolute values. `None` when empty.
pub fn sigma_of(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    for v in values.iter_mut() {
        *v = v.abs();
    }
    let n = values.len();
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    let median = if n % 2 == 1 {
        upper
    } else {
        let lower = values[..n / 2]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    };
    Some(MAD_TO_SIGMA * median)
}

/// The previous estimator's residual: the height of point `i` along the PCA normal of
/// its `k` nearest neighbours in 3D, against a guarded quadric fitted to the other
/// neighbours; `None` where the fit's guard fails.
pub fn normal_residual(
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

/// The previous estimator's σ from [`normal_residual`]s gathered with `k` neighbours:
/// `1.4826 · median|r| / √(1 + 6/(k−1))`. Reorders `residuals`. `None` when empty.
pub fn normal_sigma(residuals: &mut [f64], k: usize) -> Option<f64> {
    let leverage = 6.0 / (k.max(8) - 1) as f64;
    sigma_of(residuals).map(|s| s / (1.0 + leverage).sqrt())
}

/// Indices of at most `max` points of a scan of `len`, evenly strided (deterministic).
pub fn sample_indices(len: usize, max: usize) -> impl Iterator<Item = usize> {
    let step = len.div_ceil(max.max(1)).max(1);
    (0..len).step_by(step)
}
