//! Estimating the noise level σ from the data (`noise_sigma: auto`).
//!
//! A range sensor's noise is depth noise *along its rays*, and σ is that depth
//! noise. The estimate therefore works in each scan's own ray space
//! ([`RayView`]): every point is a unit direction `u` from the scan's sensor and a
//! range `ρ`, and only `ρ` is noisy. For a sample of points of each scan:
//!
//! 1. take the point's [`RAY_NEIGHBORS`] nearest neighbours *by direction*. Noise
//!    does not move a point's direction, so the neighbourhood is the same at any
//!    noise level. (A 3D k-nearest neighbourhood keeps the neighbours whose noise
//!    happens to be close to the point's own, and its PCA plane tilts towards the
//!    noise, so residuals shrink once σ nears the sample spacing.)
//! 2. Fit the neighbours' ranges, the point itself left out, with a guarded
//!    quadric `ρ(x, y)` over the plane ⟂ `u` (gnomonic coordinates times `ρ`), so
//!    that curvature does not pass for noise; the coordinates are exact, so the fit
//!    has no errors-in-variables bias. Neighbours farther from the fit than
//!    [`TRIM_SCALES`] robust scales of its residuals (outliers, the far side of an
//!    edge) are dropped and the fit repeated.
//! 3. The point's residual `r = ρᵢ − ρ̂(0, 0)` has variance `σ²(1 + ℓ)`, with
//!    `ℓ = Σ wⱼ²` the exact leverage of the fit's prediction at the centre
//!    ([`LocalFit::leverage`]), so `r / √(1 + ℓ)` is distributed as the depth noise
//!    itself: no `cos θ` conversion as for residuals along a normal.
//! 4. The fit's gradient gives the incidence, `cos θ = 1 / √(1 + |∇ρ|²)`. Only
//!    points seen within 45° of the normal are kept ([`GRAZING_COS`]): at grazing
//!    incidence `ρ` is steep and the quadric's third-order error dominates. Nor are
//!    neighbourhoods whose ranges form two layers ([`is_layered`], a depth edge).
//!    Where fewer than [`MIN_KEPT_FRACTION`] of the residuals pass, the most frontal
//!    ones are kept. Both tests look at the neighbours only, not at the point's own
//!    range, so they do not bias the residuals they keep.
//!
//! σ is `1.4826 · median |r / √(1 + ℓ)|` (the MAD scale of a normal law), per scan
//! ([`sigma_of`] of [`kept_residuals`]) and over all scans' kept residuals together
//! for the job.
//!
//! This needs the points to be one view from the scan's sensor position. A merged
//! cloud, or a wrong sensor position (a scan in world coordinates with an identity
//! pose), mixes surfaces along the same rays; [`single_view`] detects that from the
//! share of layered neighbourhoods, and such a scan falls back to the previous
//! estimator, [`normal_residual`] and [`normal_sigma`]: residuals along the local PCA
//! normal in a 3D neighbourhood. That one needs no sensor but measures `σ·|cos θ|`,
//! not σ, and underestimates depth noise by 20–50 % (more once σ exceeds the sample
//! spacing). Measurements: `docs/sigma.md`, `examples/sigma_table.rs`.

use nalgebra::{Matrix6, Vector3, Vector6};

use serde::Serialize;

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

/// Values needed on either side of a gap for [`is_layered`].
pub const LAYER_MIN_POINTS: usize = 3;

/// Gap over spread above which a neighbourhood is layered ([`is_layered`]).
pub const LAYER_GAP: f64 = 0.5;

/// Largest fraction of layered neighbourhoods in a single view ([`single_view`]). The
/// synthetic single views of `docs/sigma.md` have at most 8 %, the Stanford bunny scans
/// seen from 1 m along −z of their frames up to 9 %, one merged cloud of six views at
/// least 17 %.
pub const MAX_LAYERED_FRACTION: f64 = 0.15;

/// MAD consistency factor of a normal law.
const MAD_TO_SIGMA: f64 = 1.4826;

/// Smallest ratio of the Cholesky factor's diagonal entries (min / max) a fit accepts.
const MIN_CONDITION: f64 = 1e-4;

/// Neighbours by direction per ray-space residual, the point itself included. Fewer
/// neighbours leave less of the shape in the residuals (see `docs/sigma.md`); the
/// leverage correction is exact at any count.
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
    relative: Vec<Vector3<f64>>,
    /// The last [`cloud_residual`]'s point moved onto its fitted quadric.
    projected: Vector3<f64>,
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
    /// Whether the neighbours' ranges form separate layers ([`is_layered`]).
    pub layered: bool,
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
        let layered = is_layered(hs, &mut scratch.es);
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
            layered,
        })
    }
}

/// Whether `ranges` (a neighbourhood's, in any order) fall into separate layers: the
/// widest gap between consecutive sorted values, with at least [`LAYER_MIN_POINTS`] values
/// on either side, exceeds [`LAYER_GAP`] of their spread (between those same inner
/// values). A range image of one surface varies smoothly and noise fills the gaps; two
/// surfaces along the same rays — a depth edge, or points the sensor cannot have seen
/// together — leave an empty band. Scale-free: no σ needed. Uses `scratch`.
pub fn is_layered(ranges: &[f64], scratch: &mut Vec<f64>) -> bool {
    let m = LAYER_MIN_POINTS;
    if ranges.len() < 2 * m {
        return false;
    }
    scratch.clear();
    scratch.extend_from_slice(ranges);
    scratch.sort_by(f64::total_cmp);
    let inner = &scratch[m - 1..scratch.len() - m + 1];
    let spread = inner[inner.len() - 1] - inner[0];
    let gap = inner.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    spread > 0.0 && gap > LAYER_GAP * spread
}

/// Whether the residuals come from one view of the surface from its sensor: at most
/// [`MAX_LAYERED_FRACTION`] of the neighbourhoods are layered ([`is_layered`]). Not so
/// for a merged cloud or a wrong sensor position, whose ray space mixes front and back.
pub fn single_view(residuals: &[RayResidual]) -> bool {
    let layered = residuals.iter().filter(|r| r.layered).count();
    !residuals.is_empty() && (layered as f64) <= MAX_LAYERED_FRACTION * residuals.len() as f64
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
    let Some(scale) = sigma_of(es) else {
        return false;
    };
    let limit = TRIM_SCALES * scale;
    if limit.is_nan() || largest <= limit {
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
    let passing = residuals
        .iter()
        .filter(|r| r.cos >= GRAZING_COS && !r.layered)
        .count();
    if passing >= min_kept {
        return residuals
            .iter()
            .filter(|r| r.cos >= GRAZING_COS && !r.layered)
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
    let (_, radius_sq) = found_in_frame(points, i, &normal, scratch);
    let (xs, ys, hs) = (&scratch.xs, &scratch.ys, &scratch.hs);
    let fitted = quadric::quadric_centre_height(xs, ys, hs, radius_sq.sqrt())?;
    Some(-fitted)
}

/// `scratch.found` (point `i` left out) in the frame at point `i` with z along `normal`,
/// into `scratch.xs`, `ys`, `hs`. Returns the largest squared tangential and 3D distances.
fn found_in_frame(
    points: &[[f64; 3]],
    i: usize,
    normal: &Vector3<f64>,
    scratch: &mut ResidualScratch,
) -> (f64, f64) {
    let frame = LocalFrame::from_normal(Vector3::from(points[i]), *normal);
    let (xs, ys, hs) = (&mut scratch.xs, &mut scratch.ys, &mut scratch.hs);
    xs.clear();
    ys.clear();
    hs.clear();
    let (mut tangential_sq, mut radius_sq): (f64, f64) = (0.0, 0.0);
    for &(j, d2) in &scratch.found {
        if j as usize == i {
            continue;
        }
        let (x, y, h) = frame.to_local(&Vector3::from(points[j as usize]));
        xs.push(x);
        ys.push(y);
        hs.push(h);
        tangential_sq = tangential_sq.max(x * x + y * y);
        radius_sq = radius_sq.max(d2);
    }
    (tangential_sq, radius_sq)
}

/// `1 / √(1 + 6/(k−1))`: the previous estimator's average leverage correction of a
/// [`normal_residual`] gathered with `k` neighbours.
pub fn normal_scale(k: usize) -> f64 {
    (1.0 + 6.0 / (k.max(8) - 1) as f64).sqrt().recip()
}

/// The previous estimator's σ from [`normal_residual`]s gathered with `k` neighbours:
/// `1.4826 · median|r| / √(1 + 6/(k−1))`. Reorders `residuals`. `None` when empty.
pub fn normal_sigma(residuals: &mut [f64], k: usize) -> Option<f64> {
    sigma_of(residuals).map(|s| s * normal_scale(k))
}

// Unstructured clouds: no sensor, so residuals along the normal in 3D neighbourhoods, with
// each point's own sheet found first (a thin wall's far side sits within one sample
// spacing, inside every neighbourhood; `docs/sigma.md`, "Unstructured clouds").

/// Neighbours per [`CloudPlane`] and [`cloud_residual`], the point itself not counted.
pub const CLOUD_NEIGHBORS: usize = 24;

/// The sheet plane minimises the distance of its `CLOUD_RANK`-th closest neighbour (a
/// third of them: least-median-of-squares style, so a sheet holding a third of the
/// neighbourhood wins over a plane between two sheets).
const CLOUD_RANK: usize = 8;

/// Random triples of neighbours tried per point for the sheet plane.
const CLOUD_TRIPLES: usize = 60;

/// First pass: neighbours within this many rank distances of the sheet plane are fitted.
const CLOUD_RANK_INLIERS: f64 = 5.0;

/// Second pass: neighbours within this many first-pass σ of the sheet plane are fitted.
const CLOUD_SIGMA_INLIERS: f64 = 2.5;

/// Above this ratio of the first-pass σ to the median nearest-neighbour distance on the
/// sheet the second pass is taken: the first pass's local inlier band then cuts into the
/// noise itself (σ underestimated by a quarter on a sphere at 3 %), while at lower ratios
/// the second pass's common band reaches a thin part's far side (a 4 % plate at 1 % noise:
/// 1.5 × σ). Chosen on test clouds made with trimesh, checked on the built-in shapes of
/// `results_table --only-unstructured --sigma-only` (`docs/sigma.md`).
const CLOUD_DENSE_NOISE: f64 = 0.65;

/// Refits of the best triple's plane to its rank-closest neighbours.
const CLOUD_REFITS: usize = 2;

/// Seed of the sheet planes' random triples (mixed with the point index).
const CLOUD_SEED: u64 = 0x5EED_C10D;

/// One sampled point's sheet: the plane `n · (q − p) = offset` through its own side of
/// the neighbourhood, and the distance of the [`CLOUD_RANK`]-th neighbour from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPlane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Plane offset from the point along the normal.
    pub offset: f64,
    /// Distance of the rank neighbour.
    pub rank_distance: f64,
    /// Distance to the nearest neighbour on the sheet (within the first pass's band).
    pub nearest: f64,
    /// The first pass's band where the neighbourhood is two sheets ([`two_sheets`]): half
    /// the distance between them; `None`: [`CLOUD_RANK_INLIERS`] rank distances.
    pub band: Option<f64>,
}

/// The sheet plane of point `i` from [`CLOUD_TRIPLES`] random triples of its
/// [`CLOUD_NEIGHBORS`] nearest neighbours (seeded by `i`: deterministic); `None` when the
/// neighbours are degenerate (collinear, coincident).
pub fn cloud_plane(
    index: &ScanIndex,
    points: &[[f64; 3]],
    i: usize,
    scratch: &mut ResidualScratch,
) -> Option<CloudPlane> {
    cloud_neighbours(index, points, i, scratch);
    let q = &scratch.relative;
    let k = q.len();
    if k < CLOUD_RANK + 3 {
        return None;
    }
    let mut rng = crate::synthetic::Rng::new(crate::normals::point_seed(CLOUD_SEED, i as u64, 0));
    let mut best: Option<CloudPlane> = None;
    let dist = &mut scratch.es;
    for _ in 0..CLOUD_TRIPLES {
        let a = (rng.next_u64() % k as u64) as usize;
        let b = (rng.next_u64() % k as u64) as usize;
        let c = (rng.next_u64() % k as u64) as usize;
        if a == b || b == c || a == c {
            continue;
        }
        let Some(n) = (q[b] - q[a]).cross(&(q[c] - q[a])).try_normalize(1e-300) else {
            continue;
        };
        let offset = n.dot(&q[a]);
        dist.clear();
        dist.extend(q.iter().map(|v| (n.dot(v) - offset).abs()));
        let (_, &mut rank_distance, _) =
            dist.select_nth_unstable_by(CLOUD_RANK - 1, f64::total_cmp);
        if best.is_none_or(|b| rank_distance < b.rank_distance) {
            best = Some(CloudPlane {
                normal: n,
                offset,
                rank_distance,
                nearest: 0.0,
                band: None,
            });
        }
    }
    let mut best = best?;
    // Refit the plane to its rank-closest neighbours (a plane through three noisy
    // samples tilts by about σ over their spread).
    for _ in 0..CLOUD_REFITS {
        dist.clear();
        dist.extend(q.iter().map(|v| (best.normal.dot(v) - best.offset).abs()));
        let (_, &mut cut, _) = dist.select_nth_unstable_by(CLOUD_RANK - 1, f64::total_cmp);
        let close: Vec<&Vector3<f64>> = q
            .iter()
            .filter(|v| (best.normal.dot(v) - best.offset).abs() <= cut)
            .collect();
        let centroid = close.iter().fold(Vector3::zeros(), |a, v| a + **v) / close.len() as f64;
        let mut cov = nalgebra::Matrix3::<f64>::zeros();
        for v in &close {
            let d = **v - centroid;
            cov += d * d.transpose();
        }
        let eig = cov.symmetric_eigen();
        let (imin, _) =
            eig.eigenvalues
                .iter()
                .enumerate()
                .fold(
                    (0, f64::INFINITY),
                    |(bi, bv), (i, &v)| if v < bv { (i, v) } else { (bi, bv) },
                );
        let n = eig.eigenvectors.column(imin).into_owned();
        let offset = n.dot(&centroid);
        dist.clear();
        dist.extend(q.iter().map(|v| (n.dot(v) - offset).abs()));
        let (_, &mut rank_distance, _) =
            dist.select_nth_unstable_by(CLOUD_RANK - 1, f64::total_cmp);
        if rank_distance < best.rank_distance {
            best = CloudPlane {
                normal: n,
                offset,
                rank_distance,
                nearest: 0.0,
                band: None,
            };
        } else {
            break;
        }
    }
    if let Some(sheet) = two_sheets(index, points, i, scratch) {
        best = sheet;
    }
    let q = &scratch.relative;
    // The spacing on the point's own sheet: a thin part's far side is often nearer.
    let band = best.band.unwrap_or(CLOUD_RANK_INLIERS * best.rank_distance);
    best.nearest = q
        .iter()
        .filter(|v| (best.normal.dot(v) - best.offset).abs() < band)
        .map(|v| v.norm())
        .fold(f64::INFINITY, f64::min);
    best.nearest.is_finite().then_some(best)
}

/// Neighbours of the wide neighbourhood ([`two_sheets`]).
const CLOUD_WIDE_NEIGHBORS: usize = 4 * CLOUD_NEIGHBORS;

/// Smallest separation of two sheets, in their pooled standard deviation along the
/// normal, for [`two_sheets`] to split them.
const CLOUD_SHEET_SEPARATION: f64 = 3.5;

/// Largest planarity (λ₀/λ₁ of its covariance) of the wide neighbourhood for
/// [`two_sheets`] to split it: a slab much thinner than it is wide. A thin plate whose
/// wide neighbourhood is only a few thicknesses across, or a thin leg (λ₀ ≈ λ₁), is left
/// to the sheet plane (chair and plate at 0.5–1 % else 1.3–1.5 × σ).
const CLOUD_SLAB_PLANARITY: f64 = 0.2;

/// Smallest count of either sheet's points among the wide neighbourhood's.
const CLOUD_SHEET_MIN: usize = 4;

/// Point `i`'s sheet where its neighbourhood is two parallel sheets (the sides of a thin
/// part): the normal of a [`CLOUD_WIDE_NEIGHBORS`]-neighbourhood's PCA plane, along which
/// the [`CLOUD_NEIGHBORS`]' heights fall into two clusters (the optimal 1D 2-means split)
/// at least [`CLOUD_SHEET_SEPARATION`] pooled deviations apart; the point's is the one
/// whose mean is nearer it. `None` where they do not. Reads point `i`'s
/// [`CLOUD_NEIGHBORS`] from `scratch.relative` ([`cloud_neighbours`]) and leaves them.
fn two_sheets(
    index: &ScanIndex,
    points: &[[f64; 3]],
    i: usize,
    scratch: &mut ResidualScratch,
) -> Option<CloudPlane> {
    let p = Vector3::from(points[i]);
    scratch.found.clear();
    index.nearest(&points[i], CLOUD_WIDE_NEIGHBORS + 1, &mut scratch.found);
    let mut acc = crate::normals::CovarianceAccumulator::new(p);
    for &(j, _) in &scratch.found {
        acc.add(&Vector3::from(points[j as usize]));
    }
    let wide = acc.pca_normal(&Vector3::z())?;
    if wide.planarity > CLOUD_SLAB_PLANARITY {
        return None;
    }
    let normal = wide.normal;
    // Heights about a quadric fitted to the whole wide neighbourhood: curvature removed,
    // two parallel sheets stay two clusters.
    let (radius_sq, _) = found_in_frame(points, i, &normal, scratch);
    let (xs, ys, hs) = (&scratch.xs, &scratch.ys, &scratch.hs);
    let fit = local_fit(xs, ys, hs, radius_sq.sqrt())?;
    let rs = &mut scratch.es;
    rs.clear();
    rs.extend((0..xs.len()).map(|k| hs[k] - fit.height(xs[k], ys[k])));
    rs.sort_by(f64::total_cmp);
    let n = rs.len();
    if n < 2 * CLOUD_SHEET_MIN {
        return None;
    }
    // Prefix sums: the within-cluster sum of squares of every split in O(n).
    let (mut s1, mut s2) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    for (k, &h) in rs.iter().enumerate() {
        s1[k + 1] = s1[k] + h;
        s2[k + 1] = s2[k] + h * h;
    }
    let ss = |a: usize, b: usize| {
        let m = (b - a) as f64;
        (s2[b] - s2[a]) - (s1[b] - s1[a]).powi(2) / m
    };
    let (m, within) = (CLOUD_SHEET_MIN..=n - CLOUD_SHEET_MIN)
        .map(|m| (m, ss(0, m) + ss(m, n)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let spread = (within / (n - 2) as f64).sqrt();
    let (mean_a, mean_b) = (s1[m] / m as f64, (s1[n] - s1[m]) / (n - m) as f64);
    let gap = mean_b - mean_a;
    if gap.is_nan() || gap < CLOUD_SHEET_SEPARATION * spread {
        return None;
    }
    // The point's residual is −a₀: its sheet is the cluster nearer that.
    let at_point = -fit.centre;
    let own_mean = if (mean_a - at_point).abs() <= (mean_b - at_point).abs() {
        mean_a
    } else {
        mean_b
    };
    let own = fit.centre + own_mean;
    let nearest = scratch
        .relative
        .iter()
        .filter(|d| (d.dot(&normal) - own).abs() < 0.5 * gap)
        .map(|d| d.norm())
        .fold(f64::INFINITY, f64::min);
    nearest.is_finite().then_some(CloudPlane {
        normal,
        offset: own,
        rank_distance: spread,
        nearest,
        band: Some((0.5 * gap).min(CLOUD_SIGMA_INLIERS * spread)),
    })
}

/// Point `i`'s residual along its sheet's normal against a guarded quadric fitted to the
/// neighbours within `band` of the sheet plane (the point left out), leverage-corrected:
/// distributed as the noise along the normal. `None` where the fit's guard fails.
pub fn cloud_residual(
    index: &ScanIndex,
    points: &[[f64; 3]],
    i: usize,
    plane: &CloudPlane,
    band: f64,
    scratch: &mut ResidualScratch,
) -> Option<f64> {
    let p = Vector3::from(points[i]);
    cloud_neighbours(index, points, i, scratch);
    let frame = LocalFrame::from_normal(p, plane.normal);
    // A noiseless sheet has rank distance 0: keep what lies on the plane to rounding.
    let reach = scratch
        .relative
        .iter()
        .map(|d| d.norm())
        .fold(0.0, f64::max);
    let band = band.max(1e-9 * reach);
    let (xs, ys, hs) = (&mut scratch.xs, &mut scratch.ys, &mut scratch.hs);
    xs.clear();
    ys.clear();
    hs.clear();
    let mut radius_sq: f64 = 0.0;
    for d in &scratch.relative {
        let (x, y, h) = frame.to_local(&(p + d));
        if (h - plane.offset).abs() < band {
            xs.push(x);
            ys.push(y);
            hs.push(h);
            radius_sq = radius_sq.max(x * x + y * y);
        }
    }
    let fit = local_fit(xs, ys, hs, radius_sq.sqrt())?;
    scratch.projected = p + fit.centre * plane.normal;
    Some(-fit.centre / (1.0 + fit.leverage).sqrt())
}

/// The [`CLOUD_NEIGHBORS`] nearest neighbours of point `i` (itself left out) relative to
/// it, into `scratch.relative`.
fn cloud_neighbours(
    index: &ScanIndex,
    points: &[[f64; 3]],
    i: usize,
    scratch: &mut ResidualScratch,
) {
    let p = Vector3::from(points[i]);
    scratch.found.clear();
    index.nearest(&points[i], CLOUD_NEIGHBORS + 1, &mut scratch.found);
    scratch.relative.clear();
    scratch.relative.extend(
        scratch
            .found
            .iter()
            .filter(|&&(j, _)| j as usize != i)
            .take(CLOUD_NEIGHBORS)
            .map(|&(j, _)| Vector3::from(points[j as usize]) - p),
    );
}

/// The band of [`cloud_residual`] for a sheet `plane`: the first pass's own
/// ([`CLOUD_RANK_INLIERS`] rank distances, or a split's), or where the second pass was
/// taken its `common` band, never wider than a split's.
pub fn cloud_band(plane: &CloudPlane, common: Option<f64>) -> f64 {
    match common {
        None => plane
            .band
            .unwrap_or(CLOUD_RANK_INLIERS * plane.rank_distance),
        Some(band) => plane.band.map_or(band, |b| b.min(band)),
    }
}

/// σ of an unstructured cloud from its sampled points' sheet planes (`planes`, one per
/// sample, `None` where degenerate) and `residual(plane, band)`: first pass with each
/// point's own band, then, where the noise is dense against the spacing
/// ([`CLOUD_DENSE_NOISE`]), a second with a common band of [`CLOUD_SIGMA_INLIERS`]
/// first-pass σ ([`cloud_band`]). Returns the chosen pass's residuals (for pooling) and
/// its common band (`None`: the first pass), or `None` when there are no residuals.
pub fn cloud_residuals(
    planes: &[Option<CloudPlane>],
    residual: impl Fn(&mut ResidualScratch, usize, &CloudPlane, f64) -> Option<f64> + Sync,
) -> Option<(Vec<f64>, Option<f64>)> {
    use rayon::prelude::*;
    let pass = |common: Option<f64>| -> Vec<f64> {
        planes
            .par_iter()
            .enumerate()
            .map_init(ResidualScratch::default, |scratch, (k, pl)| {
                pl.as_ref()
                    .and_then(|pl| residual(scratch, k, pl, cloud_band(pl, common)))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect()
    };
    let first = pass(None);
    let s1 = sigma_of(&mut first.clone())?;
    let mut nearest: Vec<f64> = planes.iter().flatten().map(|p| p.nearest).collect();
    let spacing = crate::interscan::median(&mut nearest);
    if spacing > 0.0 && s1 / spacing < CLOUD_DENSE_NOISE {
        return Some((first, None));
    }
    let common = Some(CLOUD_SIGMA_INLIERS * s1);
    let second = pass(common);
    (!second.is_empty()).then_some((second, common))
}

/// The sheet-plane residuals of the `sample` points of `points` ([`cloud_plane`],
/// [`cloud_residuals`]) and the common band of the pass taken.
pub fn cloud_sample_residuals(
    index: &ScanIndex,
    points: &[[f64; 3]],
    sample: &[usize],
) -> Option<(Vec<f64>, Option<f64>)> {
    use rayon::prelude::*;
    let planes: Vec<Option<CloudPlane>> = sample
        .par_iter()
        .map_init(ResidualScratch::default, |scratch, &i| {
            cloud_plane(index, points, i, scratch)
        })
        .collect();
    cloud_residuals(&planes, |scratch, k, plane, band| {
        cloud_residual(index, points, sample[k], plane, band, scratch)
    })
}

/// Below this kurtosis of the pooled mid-surface residuals ([`cloud_slab_sigma`]) the
/// cloud is taken for slabs of two sheets: single sheets of the built-in smooth shapes
/// read 2.88–3.03 at 0.5–3 % noise, two sheets 2d apart read 3 − 2d⁴/(σ² + d²)², 2.75 at
/// d = 0.62 σ.
pub const SLAB_KURTOSIS: f64 = 2.75;

/// Residuals beyond this many MAD scales are left out of [`cloud_slab_sigma`]'s moments
/// (outliers; a two-sheet mixture 3.5 σ apart lies within 2.1).
const SLAB_TRIM_SCALES: f64 = 5.0;

/// Most the moments may raise σ above the sheet-plane estimate ([`SlabSigma::applies`]):
/// on a slab the sheet plane reads low only where its band cuts into the noise (chair and
/// plate at 3 %: 1.19 ×, 1.05 ×).
const SLAB_RAISE: f64 = 1.3;

/// What the pooled moments of the mid-surface residuals say ([`cloud_slab_sigma`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SlabSigma {
    /// σ of the two-sheet model `N(±d, σ²)`.
    pub sigma: f64,
    /// Half the distance between the sheets, `d`.
    pub half_gap: f64,
    /// Kurtosis `m₄ / m₂²` of the residuals (3 for one Gaussian sheet).
    pub kurtosis: f64,
    /// Residuals pooled.
    pub residuals: usize,
    /// The sheet-plane estimate (or the σ given) it was measured against.
    pub sheet_plane: f64,
}

impl SlabSigma {
    /// Whether the cloud's thin parts are two sheets closer than [`two_sheets`] can split
    /// (2d < [`CLOUD_SHEET_SEPARATION`] σ): there the sheet plane measures the slab, not
    /// the noise, and this σ is the better estimate. The sheet plane on such a slab reads
    /// between a band cut into the noise and the slab's whole spread, so it must lie in
    /// `[σ / 2, 1.25 √(σ² + d²)]`: structure the quadric misses reads platykurtic too (a
    /// noiseless cloud of 1,024 points from trimesh: kurtosis 2.63, σ 6.0 against the
    /// sheet plane's 1e-6).
    pub fn applies(&self) -> bool {
        let spread = self.sigma.hypot(self.half_gap);
        self.kurtosis < SLAB_KURTOSIS
            && self.sigma > 0.0
            && 2.0 * self.half_gap < CLOUD_SHEET_SEPARATION * self.sigma
            && (self.sigma / SLAB_RAISE..=1.25 * spread).contains(&self.sheet_plane)
    }
}

/// σ of an unstructured cloud whose thin parts are slabs too thin to split: each sampled
/// point's leave-one-out residual about a quadric fitted to all its
/// [`CLOUD_WIDE_NEIGHBORS`] (the slab's mid-surface), leverage-corrected, and the pooled
/// moments solved for a mixture of two sheets `N(±d, σ²)`: `m₂ = σ² + d²`,
/// `m₄ − 3m₂² = −2d⁴`. One Gaussian sheet gives d = 0 and σ² = m₂. Curvature the quadric
/// misses and creases add tails (kurtosis above 3), so where [`SlabSigma::applies`] fails
/// the sheet-plane estimate (`sheet_plane`) stands. `None` with fewer than 32 residuals or
/// none spread.
pub fn cloud_slab_sigma(
    index: &ScanIndex,
    points: &[[f64; 3]],
    sample: &[usize],
    sheet_plane: f64,
) -> Option<SlabSigma> {
    use rayon::prelude::*;
    let residuals: Vec<f64> = sample
        .par_iter()
        .map_init(ResidualScratch::default, |scratch, &i| {
            scratch.found.clear();
            index.nearest(&points[i], CLOUD_WIDE_NEIGHBORS + 1, &mut scratch.found);
            let mut acc = CovarianceAccumulator::new(Vector3::from(points[i]));
            for &(j, _) in &scratch.found {
                acc.add(&Vector3::from(points[j as usize]));
            }
            let normal = acc.pca_normal(&Vector3::z())?.normal;
            let (tangential_sq, _) = found_in_frame(points, i, &normal, scratch);
            let fit = local_fit(&scratch.xs, &scratch.ys, &scratch.hs, tangential_sq.sqrt())?;
            Some(-fit.centre / (1.0 + fit.leverage).sqrt())
        })
        .collect::<Vec<_>>()
        .into_iter()
        .flatten()
        .collect();
    let scale = sigma_of(&mut residuals.clone())?;
    let cut = SLAB_TRIM_SCALES * scale;
    let kept: Vec<f64> = residuals.into_iter().filter(|r| r.abs() <= cut).collect();
    if kept.len() < 32 {
        return None;
    }
    let n = kept.len() as f64;
    let m2 = kept.iter().map(|r| r * r).sum::<f64>() / n;
    let m4 = kept.iter().map(|r| (r * r).powi(2)).sum::<f64>() / n;
    if !(m2 > 0.0 && m2.is_finite() && m4.is_finite()) {
        return None;
    }
    let d2 = ((3.0 * m2 * m2 - m4) / 2.0).max(0.0).sqrt().min(m2);
    Some(SlabSigma {
        sigma: (m2 - d2).sqrt(),
        half_gap: d2.sqrt(),
        kurtosis: m4 / (m2 * m2),
        residuals: kept.len(),
        sheet_plane,
    })
}

/// Points whose neighbourhoods the calibration reproduces ([`cloud_calibration`]).
pub const CLOUD_CALIBRATION_SAMPLES: usize = 10_000;

/// Seed of the calibration's simulated noise (mixed with the point index).
const CLOUD_CALIBRATION_SEED: u64 = 0xCA11_B8A7;

/// The sheet-plane estimator's bias on this cloud, measured by simulation: every point
/// near [`CLOUD_CALIBRATION_SAMPLES`] sampled ones is moved onto its own fitted quadric
/// (the proxy, made with the `common` band the estimate took), isotropic Gaussian noise of
/// the estimate `sigma` is added, and the estimator runs again on the proxy (its own
/// residual noise ρ) and on the simulated cloud (σ_sim). Returns `√(σ_sim² − ρ²) / sigma`,
/// at most 1; dividing the estimate by it undoes the bias.
///
/// Only a low estimate is corrected: the band and the k-nearest ball cut into dense noise
/// and the estimate runs low (a torus at 2 %: 0.83 × σ), which the simulation reproduces;
/// the proxy keeps some residual noise of its own, though, so the simulated cloud is a
/// little noisier than the input, and on a thin part near the two-sheet split's limit that
/// loses the split and the simulated estimate jumps up (a tube at 1 %: 2 ×), a bias the
/// input does not have. `None` when the estimator finds no residuals.
pub fn cloud_calibration(
    index: &ScanIndex,
    points: &[[f64; 3]],
    sigma: f64,
    common: Option<f64>,
) -> Option<f64> {
    use rayon::prelude::*;
    if !(sigma > 0.0 && sigma.is_finite()) {
        return None;
    }
    // The points within the wide neighbourhoods of the sample, in index order.
    let sample: Vec<usize> = sample_indices(points.len(), CLOUD_CALIBRATION_SAMPLES).collect();
    let mut used = vec![false; points.len()];
    let mut found = Vec::new();
    for &i in &sample {
        found.clear();
        index.nearest(&points[i], CLOUD_WIDE_NEIGHBORS + 1, &mut found);
        for &(j, _) in &found {
            used[j as usize] = true;
        }
        used[i] = true;
    }
    let kept: Vec<usize> = (0..points.len()).filter(|&i| used[i]).collect();
    let mut position = vec![usize::MAX; points.len()];
    for (k, &i) in kept.iter().enumerate() {
        position[i] = k;
    }
    let proxy: Vec<[f64; 3]> = kept
        .par_iter()
        .map_init(ResidualScratch::default, |scratch, &i| {
            cloud_plane(index, points, i, scratch)
                .and_then(|plane| {
                    let band = cloud_band(&plane, common);
                    cloud_residual(index, points, i, &plane, band, scratch)
                })
                .map_or(points[i], |_| scratch.projected.into())
        })
        .collect();
    let simulated: Vec<[f64; 3]> = kept
        .iter()
        .zip(&proxy)
        .map(|(&i, p)| {
            let mut rng = crate::synthetic::Rng::new(crate::normals::point_seed(
                CLOUD_CALIBRATION_SEED,
                i as u64,
                0,
            ));
            [
                p[0] + sigma * rng.normal(),
                p[1] + sigma * rng.normal(),
                p[2] + sigma * rng.normal(),
            ]
        })
        .collect();
    let at: Vec<usize> = sample.iter().map(|&i| position[i]).collect();
    let estimate = |cloud: &[[f64; 3]]| -> Option<f64> {
        let index = ScanIndex::build(cloud).ok()?;
        sigma_of(&mut cloud_sample_residuals(&index, cloud, &at)?.0)
    };
    let rho = estimate(&proxy)?;
    let simulated = estimate(&simulated)?;
    let factor = (simulated * simulated - rho * rho).max(0.0).sqrt() / sigma;
    (factor > 0.0 && factor.is_finite()).then_some(factor.min(1.0))
}

/// Indices of at most `max` points of a scan of `len`, evenly strided (deterministic).
pub fn sample_indices(len: usize, max: usize) -> impl Iterator<Item = usize> {
    let step = len.div_ceil(max.max(1)).max(1);
    (0..len).step_by(step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{ring_sensors, scan, Rng, Shape};

    /// The pipeline's estimate over `(points, sensor)` scans: pooled σ and per-scan σ.
    fn estimate(scans: &[(Vec<[f64; 3]>, [f64; 3])]) -> (f64, Vec<f64>) {
        let mut pooled = Vec::new();
        let mut per_scan = Vec::new();
        for (points, sensor) in scans {
            let view = RayView::new(points, *sensor).unwrap();
            let mut scratch = ResidualScratch::default();
            let residuals: Vec<RayResidual> = (0..points.len())
                .filter_map(|i| view.residual(i, RAY_NEIGHBORS, &mut scratch))
                .collect();
            assert!(single_view(&residuals));
            let mut kept = kept_residuals(&residuals);
            pooled.extend_from_slice(&kept);
            per_scan.push(sigma_of(&mut kept).unwrap());
        }
        (sigma_of(&mut pooled).unwrap(), per_scan)
    }

    /// A tilted plane seen from `sensor` on a 60 × 60 grid of rays, with depth noise
    /// `sigma` along each ray.
    fn plane_scan(sensor: [f64; 3], sigma: f64, rng: &mut Rng) -> Vec<[f64; 3]> {
        let n = Vector3::new(0.3, -0.2, 1.0).normalize();
        let o = Vector3::from(sensor);
        let mut out = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (a, b) = (i as f64 / 59.0 - 0.5, j as f64 / 59.0 - 0.5);
                let d = (Vector3::new(a, b, 0.0) * 0.6 - o.normalize()).normalize();
                // Plane n·p = 0: o + t d with t = −n·o / n·d.
                let t = -n.dot(&o) / n.dot(&d);
                let p = o + (t + sigma * rng.normal()) * d;
                out.push([p.x, p.y, p.z]);
            }
        }
        out
    }

    #[test]
    fn quadric_is_reproduced_and_leverage_is_the_sum_of_squared_weights() {
        let q = |x: f64, y: f64| 0.2 + 0.1 * x - 0.3 * y + 0.5 * x * x - 0.2 * x * y + 0.1 * y * y;
        let (mut xs, mut ys) = (vec![], vec![]);
        for i in -2..=2 {
            for j in -2..=2 {
                xs.push(0.3 * i as f64 + 0.02 * j as f64);
                ys.push(0.3 * j as f64 - 0.01 * i as f64);
            }
        }
        let hs: Vec<f64> = xs.iter().zip(&ys).map(|(&x, &y)| q(x, y)).collect();
        let fit = local_fit(&xs, &ys, &hs, 0.6).unwrap();
        assert!((fit.centre - 0.2).abs() < 1e-12);
        assert!((fit.gradient.0 - 0.1).abs() < 1e-12 && (fit.gradient.1 + 0.3).abs() < 1e-12);
        assert!((fit.height(0.4, -0.1) - q(0.4, -0.1)).abs() < 1e-12);
        // a₀ is linear in the heights: its weights are the responses to unit heights.
        let sum_sq: f64 = (0..xs.len())
            .map(|j| {
                let unit: Vec<f64> = (0..xs.len()).map(|i| f64::from(u8::from(i == j))).collect();
                local_fit(&xs, &ys, &unit, 0.6).unwrap().centre.powi(2)
            })
            .sum();
        assert!(
            (fit.leverage - sum_sq).abs() < 1e-12 * sum_sq.max(1.0),
            "{} {sum_sq}",
            fit.leverage
        );
        // One-sided samples are refused.
        let right: Vec<usize> = (0..xs.len()).filter(|&i| xs[i] > 0.0).collect();
        let pick = |v: &[f64]| right.iter().map(|&i| v[i]).collect::<Vec<_>>();
        assert!(local_fit(&pick(&xs), &pick(&ys), &pick(&hs), 0.6).is_none());
    }

    #[test]
    fn depth_sigma_of_a_noisy_plane_and_sphere_is_within_15_percent() {
        let mut rng = Rng::new(11);
        // Plane: spacing about 0.03; σ from a third of it to twice it.
        for sigma in [0.01, 0.06] {
            let scans: Vec<_> = [[0.4, -0.3, 3.0], [-1.5, 0.5, 2.5]]
                .into_iter()
                .map(|s| (plane_scan(s, sigma, &mut rng), s))
                .collect();
            let (est, per_scan) = estimate(&scans);
            assert!((est / sigma - 1.0).abs() < 0.15, "plane σ {sigma}: {est}");
            for s in per_scan {
                assert!(
                    (s / sigma - 1.0).abs() < 0.15,
                    "plane σ {sigma}, one scan: {s}"
                );
            }
        }
        // Unit sphere, spacing about 0.03; the previous estimator gave 0.6 σ here.
        let shape = Shape::Sphere {
            centre: [0.0; 3],
            radius: 1.0,
        };
        for sigma in [0.005, 0.03] {
            let scans: Vec<_> = ring_sensors(3, 4.0, 0.3, 60, 0.6)
                .iter()
                .map(|s| (scan(&shape, s, sigma, &mut rng).0, s.position))
                .collect();
            let (est, per_scan) = estimate(&scans);
            assert!((est / sigma - 1.0).abs() < 0.15, "sphere σ {sigma}: {est}");
            for s in per_scan {
                assert!(
                    (s / sigma - 1.0).abs() < 0.15,
                    "sphere σ {sigma}, one scan: {s}"
                );
            }
        }
    }

    #[test]
    fn a_merged_cloud_is_not_a_single_view() {
        let shape = Shape::Sphere {
            centre: [0.0; 3],
            radius: 1.0,
        };
        let mut rng = Rng::new(3);
        let sensors = ring_sensors(4, 4.0, 0.3, 50, 0.6);
        let merged: Vec<[f64; 3]> = sensors
            .iter()
            .flat_map(|s| scan(&shape, s, 0.01, &mut rng).0)
            .collect();
        let view = RayView::new(&merged, sensors[0].position).unwrap();
        let mut scratch = ResidualScratch::default();
        let residuals: Vec<RayResidual> = (0..merged.len())
            .filter_map(|i| view.residual(i, RAY_NEIGHBORS, &mut scratch))
            .collect();
        assert!(!single_view(&residuals));
    }

    #[test]
    fn layers_need_points_on_both_sides_of_the_gap() {
        let mut scratch = Vec::new();
        let ramp: Vec<f64> = (0..15).map(|i| 0.1 * i as f64).collect();
        assert!(!is_layered(&ramp, &mut scratch));
        let mut outlier = ramp.clone();
        outlier[3] = 50.0;
        assert!(!is_layered(&outlier, &mut scratch));
        let two: Vec<f64> = (0..15)
            .map(|i| if i % 3 == 0 { 5.0 } else { 0.01 * i as f64 })
            .collect();
        assert!(is_layered(&two, &mut scratch));
        assert!(!is_layered(&[1.0; 15], &mut scratch));
    }

    #[test]
    fn gate_keeps_frontal_non_layered_residuals_or_the_most_frontal_fifth() {
        let r = |residual, cos, layered| RayResidual {
            residual,
            leverage: 0.0,
            cos,
            layered,
        };
        let all = [
            r(1.0, 0.9, false),
            r(2.0, 0.3, false),
            r(3.0, 0.8, true),
            r(4.0, 0.75, false),
        ];
        assert_eq!(kept_residuals(&all), vec![1.0, 4.0]);
        let grazing: Vec<RayResidual> = (0..10)
            .map(|i| r(i as f64, 0.05 * i as f64, false))
            .collect();
        assert_eq!(kept_residuals(&grazing), vec![9.0, 8.0]);
        assert!((r(2.0, 1.0, false).leverage - 0.0).abs() == 0.0);
        let lev = RayResidual {
            leverage: 3.0,
            ..r(2.0, 1.0, false)
        };
        assert!((lev.standardized() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn mad_scale() {
        assert_eq!(sigma_of(&mut []), None);
        assert!((sigma_of(&mut [1.0, -3.0, 2.0]).unwrap() - 1.4826 * 2.0).abs() < 1e-12);
        assert!((sigma_of(&mut [4.0, -1.0, 3.0, 2.0]).unwrap() - 1.4826 * 2.5).abs() < 1e-12);
    }

    #[test]
    fn a_point_at_the_sensor_has_no_residual() {
        let pts: Vec<[f64; 3]> = (0..100)
            .map(|i| [(i % 10) as f64 * 0.1, (i / 10) as f64 * 0.1, 1.0])
            .chain(std::iter::once([0.0; 3]))
            .collect();
        let view = RayView::new(&pts, [0.0; 3]).unwrap();
        let mut scratch = ResidualScratch::default();
        assert_eq!(view.len(), 101);
        assert!(view.residual(100, RAY_NEIGHBORS, &mut scratch).is_none());
        assert!(view.residual(55, RAY_NEIGHBORS, &mut scratch).is_some());
    }

    /// σ of an unstructured cloud by the sheet-plane estimator (what the pipeline runs).
    fn cloud_sigma(points: &[[f64; 3]]) -> f64 {
        let index = ScanIndex::build(points).unwrap();
        let sample: Vec<usize> = sample_indices(points.len(), 20_000).collect();
        let mut scratch = ResidualScratch::default();
        let planes: Vec<Option<CloudPlane>> = sample
            .iter()
            .map(|&i| cloud_plane(&index, points, i, &mut scratch))
            .collect();
        let (mut r, _) = cloud_residuals(&planes, |scratch, k, plane, band| {
            cloud_residual(&index, points, sample[k], plane, band, scratch)
        })
        .unwrap();
        sigma_of(&mut r).unwrap()
    }

    /// The previous estimator on the same cloud: residuals along the PCA normal.
    fn normal_estimate(points: &[[f64; 3]]) -> f64 {
        let index = ScanIndex::build(points).unwrap();
        let k = residual_neighbors(16);
        let mut scratch = ResidualScratch::default();
        let mut r: Vec<f64> = sample_indices(points.len(), 20_000)
            .filter_map(|i| normal_residual(&index, points, i, k, &mut scratch))
            .collect();
        normal_sigma(&mut r, k).unwrap()
    }

    /// A plate 4 % of its radius thick at 1 % noise: both faces sit within one sample
    /// spacing of every point, and the PCA-normal residuals measure the thickness (2.6 σ);
    /// the sheet planes keep each point's own face. A sphere stays right too.
    #[test]
    fn thin_plate_sigma_comes_from_its_own_face() {
        for (shape, seed) in [("plate", 1), ("sphere", 2)] {
            let cloud = crate::lab::cloud::noisy_cloud(shape, 10_000, 0.01, seed).unwrap();
            let ratio = cloud_sigma(&cloud.points) / cloud.sigma_abs;
            assert!(
                (0.85..=1.15).contains(&ratio),
                "{shape}: σ auto / truth {ratio}"
            );
            if shape == "plate" {
                let before = normal_estimate(&cloud.points) / cloud.sigma_abs;
                assert!(
                    before > 2.0,
                    "the PCA-normal estimate on the plate: {before}"
                );
            }
        }
    }

    /// At 2 % on a torus the noise is dense against the sample spacing and the estimate
    /// runs low; the simulation measures that bias on the cloud itself and undoes it.
    #[test]
    fn calibration_undoes_the_low_bias_of_dense_noise() {
        for (shape, seed) in [("torus", 3), ("sphere", 4)] {
            let cloud = crate::lab::cloud::noisy_cloud(shape, 10_000, 0.02, seed).unwrap();
            let points = &cloud.points;
            let index = ScanIndex::build(points).unwrap();
            let sample: Vec<usize> = sample_indices(points.len(), 20_000).collect();
            let (mut r, common) = cloud_sample_residuals(&index, points, &sample).unwrap();
            let raw = sigma_of(&mut r).unwrap();
            let factor = cloud_calibration(&index, points, raw, common).unwrap();
            let (raw, calibrated) = (raw / cloud.sigma_abs, raw / factor / cloud.sigma_abs);
            assert!(raw < 0.9, "{shape}: raw σ auto / truth {raw}");
            assert!(
                (0.92..=1.08).contains(&calibrated),
                "{shape}: calibrated σ auto / truth {calibrated} (raw {raw})"
            );
        }
    }

    /// Noisy samples of `sheets` parallel planes `z = c` over the unit square, isotropic
    /// noise of `sigma`.
    fn sheets(centres: &[f64], per_sheet: usize, sigma: f64, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = Rng::new(seed);
        let mut pts = Vec::new();
        for &c in centres {
            for _ in 0..per_sheet {
                let (x, y) = (rng.uniform(), rng.uniform());
                pts.push([
                    x + sigma * rng.normal(),
                    y + sigma * rng.normal(),
                    c + sigma * rng.normal(),
                ]);
            }
        }
        pts
    }

    /// A slab of two sheets 2 σ apart is one unimodal spread of 1.4 σ: the sheet plane
    /// reads the slab, the pooled moments find both the noise and the gap. One sheet
    /// reads kurtosis 3 and is left to the sheet plane.
    #[test]
    fn pooled_moments_find_the_noise_of_a_slab_too_thin_to_split() {
        let sigma = 0.01;
        let slab = sheets(&[-sigma, sigma], 5_000, sigma, 7);
        let index = ScanIndex::build(&slab).unwrap();
        let sample: Vec<usize> = sample_indices(slab.len(), 20_000).collect();
        let sheet_plane = cloud_sigma(&slab);
        assert!(
            sheet_plane > 1.25 * sigma,
            "the sheet plane on the slab: {sheet_plane}"
        );
        let m = cloud_slab_sigma(&index, &slab, &sample, sheet_plane).unwrap();
        assert!(m.applies(), "{m:?}");
        assert!((m.sigma / sigma - 1.0).abs() < 0.1, "{m:?}");
        assert!((m.half_gap / sigma - 1.0).abs() < 0.2, "{m:?}");
        // Far off the slab's spread, the sheet plane saw something else.
        let off = SlabSigma {
            sheet_plane: 3.0 * m.sigma.hypot(m.half_gap),
            ..m
        };
        assert!(!off.applies());

        let one = sheets(&[0.0], 10_000, sigma, 8);
        let index = ScanIndex::build(&one).unwrap();
        let m = cloud_slab_sigma(&index, &one, &sample, cloud_sigma(&one)).unwrap();
        assert!(!m.applies(), "{m:?}");
        assert!((m.kurtosis - 3.0).abs() < 0.2, "{m:?}");
    }

    /// Exact samples of a plane (no noise) give σ = 0, not a failure.
    #[test]
    fn noiseless_cloud_gives_zero() {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (i as f64 * 0.01 + 0.003 * (j % 3) as f64, j as f64 * 0.01);
                pts.push([x, y, 0.2 * x - 0.1 * y]);
            }
        }
        assert!(cloud_sigma(&pts) < 1e-12);
    }
}
