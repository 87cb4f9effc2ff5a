//! Guarded local quadric least-squares fits of height samples.
//!
//! `consensus` takes each other scan's height at the point's centre from a fit
//! `h = a₀ + a₁x + a₂y + a₃x² + a₄xy + a₅y²` of that scan's samples in the
//! point's local frame (design step 9, follow-up): plane fits shrink curved
//! shapes, unguarded fits throw points away. The guard asks for samples on
//! every side of the centre and a well-conditioned system; [`centre_height`]
//! also bounds the fit's leverage at the centre and falls back to a plane fit
//! when the quadric's is too high.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Fewest samples a fit accepts (six unknowns and some redundancy).
pub const MIN_SAMPLES: usize = 8;

/// Smallest ratio of the Cholesky factor's diagonal entries (min / max)
/// accepted; below it the samples do not pin the quadric down.
const MIN_CONDITION: f64 = 1e-4;

#[inline]
fn basis(x: f64, y: f64) -> Vector6<f64> {
    Vector6::new(1.0, x, y, x * x, x * y, y * y)
}

/// Largest leverage accepted at the centre: the fitted height's noise variance
/// `σ² · φ(0)ᵀ(AᵀA)⁻¹φ(0)` may not exceed one sample's. Samples bunched on a
/// few scan lines (grazing views) can pass the conditioning guard and still
/// give leverages of 10–1000; fed back through the iterations, such fits let
/// noiseless points drift by several σ (measured on the CAD part seen at 20°,
/// far from edges: up to 3.9 σ without the bound, at most 0.37 σ with it).
pub const MAX_LEVERAGE: f64 = 1.0;

/// Fitted height at the origin, or `None` when the guard fails: fewer than
/// [`MIN_SAMPLES`] samples, a quadrant around the origin without samples,
/// or an ill-conditioned system. When the quadric passes those checks but its
/// leverage at the origin exceeds [`MAX_LEVERAGE`], the plane
/// `h = a₀ + a₁x + a₂y` through the same samples is used if its leverage is
/// within the bound. `scale` (about the neighbourhood radius) normalises the
/// coordinates.
pub fn centre_height(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64) -> Option<f64> {
    bounded(quadric_fit(xs, ys, hs, scale, None)?, || {
        plane_fit(xs, ys, hs, scale)
    })
}

/// The quadric's height where its leverage is within [`MAX_LEVERAGE`], else the plane's
/// (`plane`, fitted only then) where that one's is.
fn bounded(quadric: Fit, plane: impl FnOnce() -> Option<Fit>) -> Option<f64> {
    if quadric.leverage <= MAX_LEVERAGE {
        Some(quadric.height)
    } else {
        plane()
            .filter(|f| f.leverage <= MAX_LEVERAGE)
            .map(|f| f.height)
    }
}

/// Which quadrants around the origin hold a sample (a sample at the origin holds none).
#[derive(Default)]
struct Quadrants([bool; 4]);

impl Quadrants {
    fn add(&mut self, x: f64, y: f64) {
        if x != 0.0 || y != 0.0 {
            self.0[usize::from(x < 0.0) * 2 + usize::from(y < 0.0)] = true;
        }
    }

    fn all(&self) -> bool {
        self.0.iter().all(|&q| q)
    }
}

/// Whether the first `dim` diagonal entries of a Cholesky factor `l` keep a ratio
/// (min / max) above [`MIN_CONDITION`].
fn well_conditioned(l: &Matrix6<f64>, dim: usize) -> bool {
    let diag = (0..dim).map(|i| l[(i, i)]);
    let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), d| {
        (lo.min(d), hi.max(d))
    });
    !(lo.is_nan() || lo <= MIN_CONDITION * hi)
}

/// The quadric's centre height under the sample and conditioning guards only (no
/// leverage bound, no plane fallback): for residual-based noise estimates,
/// whose leverage correction is their own.
pub fn quadric_centre_height(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64) -> Option<f64> {
    quadric_fit(xs, ys, hs, scale, None).map(|f| f.height)
}

/// As [`quadric_centre_height`], leaving out sample `skip` (for residual-based noise estimates).
pub fn centre_height_without(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    scale: f64,
    skip: usize,
) -> Option<f64> {
    quadric_fit(xs, ys, hs, scale, Some(skip)).map(|f| f.height)
}

/// The quadric fit's centre height as a weighted sum of the samples' heights: per sample
/// `i` its weight `wᵢ = φ(0)ᵀ(AᵀA)⁻¹φᵢ` in `weights`, so that the height is `Σ wᵢ hᵢ` and,
/// for independent noise σ, its standard error `σ √(Σ wᵢ²)`. `false` (and `weights`
/// unspecified) where the guards of [`quadric_centre_height`] refuse the samples.
pub fn centre_weights(xs: &[f64], ys: &[f64], scale: f64, weights: &mut Vec<f64>) -> bool {
    weights.clear();
    if xs.len() < MIN_SAMPLES || scale.is_nan() || scale <= 0.0 {
        return false;
    }
    let inv = 1.0 / scale;
    let Some(chol) = guarded_cholesky(xs, ys, inv, None) else {
        return false;
    };
    let c = chol.solve(&Vector6::x());
    weights.extend((0..xs.len()).map(|i| c.dot(&basis(xs[i] * inv, ys[i] * inv))));
    weights.iter().all(|w| w.is_finite())
}

/// The normal equations' Cholesky factor of the quadric through the samples (coordinates
/// times `inv`, sample `skip` left out), or `None` where a quadrant around the origin has
/// no sample or the system is ill-conditioned.
fn guarded_cholesky(
    xs: &[f64],
    ys: &[f64],
    inv: f64,
    skip: Option<usize>,
) -> Option<nalgebra::Cholesky<f64, nalgebra::U6>> {
    let mut quadrants = Quadrants::default();
    let mut ata = Matrix6::<f64>::zeros();
    for i in 0..xs.len() {
        if Some(i) == skip {
            continue;
        }
        let (x, y) = (xs[i] * inv, ys[i] * inv);
        quadrants.add(x, y);
        let phi = basis(x, y);
        ata += phi * phi.transpose();
    }
    if !quadrants.all() {
        return None;
    }
    let chol = ata.cholesky()?;
    well_conditioned(chol.l_dirty(), 6).then_some(chol)
}

/// As [`centre_height`] with a weight `wᵢ ∈ (0, 1]` per sample (weighted least squares):
/// samples of weight below [`QUADRANT_WEIGHT`] do not count for the quadrant rule, and the
/// leverage bound applies to the weighted height's noise variance `Σ cᵢ²` (`cᵢ` the
/// height's coefficient of sample `i`).
pub fn centre_height_weighted(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    ws: &[f64],
    scale: f64,
) -> Option<f64> {
    if scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let inv = 1.0 / scale;
    let fit = |dim: usize| -> Option<Fit> {
        let mut quadrants = Quadrants::default();
        let mut ata = Matrix6::<f64>::zeros();
        let mut atb = Vector6::<f64>::zeros();
        let mut n = 0usize;
        for i in 0..xs.len() {
            let (x, y) = (xs[i] * inv, ys[i] * inv);
            let w = ws[i];
            if w >= QUADRANT_WEIGHT {
                n += 1;
                quadrants.add(x, y);
            }
            let mut phi = basis(x, y);
            for k in dim..6 {
                phi[k] = 0.0;
            }
            ata += w * phi * phi.transpose();
            atb += w * phi * (hs[i] * inv);
        }
        if n < MIN_SAMPLES || !quadrants.all() {
            return None;
        }
        for k in dim..6 {
            ata[(k, k)] = 1.0;
        }
        let chol = ata.cholesky()?;
        if !well_conditioned(chol.l_dirty(), dim) {
            return None;
        }
        let height = chol.solve(&atb)[0] * scale;
        let v = chol.solve(&Vector6::x());
        let mut leverage = 0.0;
        for i in 0..xs.len() {
            let mut phi = basis(xs[i] * inv, ys[i] * inv);
            for k in dim..6 {
                phi[k] = 0.0;
            }
            let c = ws[i] * v.dot(&phi);
            leverage += c * c;
        }
        height.is_finite().then_some(Fit { height, leverage })
    };
    bounded(fit(6)?, || fit(3))
}

/// Smallest weight at which a sample counts for [`centre_height_weighted`]'s sample and
/// quadrant rules.
pub const QUADRANT_WEIGHT: f64 = 0.1;

/// A fitted centre height and its leverage `φ(0)ᵀ(AᵀA)⁻¹φ(0)`.
struct Fit {
    height: f64,
    leverage: f64,
}

fn quadric_fit(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64, skip: Option<usize>) -> Option<Fit> {
    if xs.len() < MIN_SAMPLES + usize::from(skip.is_some()) || scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let inv = 1.0 / scale;
    let chol = guarded_cholesky(xs, ys, inv, skip)?;
    let mut atb = Vector6::<f64>::zeros();
    for i in 0..xs.len() {
        if Some(i) != skip {
            atb += basis(xs[i] * inv, ys[i] * inv) * (hs[i] * inv);
        }
    }
    let coef = chol.solve(&atb);
    let height = coef[0] * scale;
    let leverage = chol.solve(&Vector6::x())[0];
    height.is_finite().then_some(Fit { height, leverage })
}

/// Least-squares plane through the samples, at the origin (no quadrant rule:
/// only called on samples the quadric's guard accepted).
fn plane_fit(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64) -> Option<Fit> {
    let inv = 1.0 / scale;
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for i in 0..xs.len() {
        let phi = Vector3::new(1.0, xs[i] * inv, ys[i] * inv);
        ata += phi * phi.transpose();
        atb += phi * (hs[i] * inv);
    }
    let chol = ata.cholesky()?;
    let height = chol.solve(&atb)[0] * scale;
    let leverage = chol.solve(&Vector3::x())[0];
    height.is_finite().then_some(Fit { height, leverage })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(f: impl Fn(f64, f64) -> f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (mut xs, mut ys, mut hs) = (vec![], vec![], vec![]);
        for i in -3..=3 {
            for j in -3..=3 {
                let (x, y) = (0.3 * i as f64 + 0.01 * j as f64, 0.3 * j as f64);
                xs.push(x);
                ys.push(y);
                hs.push(f(x, y));
            }
        }
        (xs, ys, hs)
    }

    #[test]
    fn quadric_is_reproduced() {
        let (xs, ys, hs) =
            samples(|x, y| 0.2 + 0.1 * x - 0.3 * y + 0.5 * x * x - 0.2 * x * y + 0.1 * y * y);
        let h = centre_height(&xs, &ys, &hs, 1.0).unwrap();
        assert!((h - 0.2).abs() < 1e-12);
        let h = centre_height_without(&xs, &ys, &hs, 1.0, 24).unwrap();
        assert!((h - 0.2).abs() < 1e-12);
    }

    /// Unit weights give the unweighted fit; a sample of negligible weight is ignored
    /// (an outlier at the centre does not move the height); weights that leave a
    /// quadrant without a sample of weight ≥ `QUADRANT_WEIGHT` refuse the fit.
    #[test]
    fn weighted_fit_reproduces_the_quadric_and_ignores_light_samples() {
        let f = |x: f64, y: f64| 0.2 + 0.1 * x - 0.3 * y + 0.5 * x * x - 0.2 * x * y + 0.1 * y * y;
        let (mut xs, mut ys, mut hs) = samples(f);
        let ones = vec![1.0; xs.len()];
        let plain = centre_height(&xs, &ys, &hs, 1.0).unwrap();
        let weighted = centre_height_weighted(&xs, &ys, &hs, &ones, 1.0).unwrap();
        assert!((plain - weighted).abs() < 1e-12, "{plain} {weighted}");
        let mut ws: Vec<f64> = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| (-(x * x + y * y)).exp())
            .collect();
        let h = centre_height_weighted(&xs, &ys, &hs, &ws, 1.0).unwrap();
        assert!((h - 0.2).abs() < 1e-12, "{h}");
        xs.push(0.01);
        ys.push(0.0);
        hs.push(5.0);
        ws.push(1e-12);
        let h = centre_height_weighted(&xs, &ys, &hs, &ws, 1.0).unwrap();
        assert!((h - 0.2).abs() < 1e-9, "{h}");
        let light: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 0.0 { 0.05 } else { 1.0 })
            .collect();
        assert!(centre_height_weighted(&xs, &ys, &hs, &light, 1.0).is_none());
    }

    #[test]
    fn one_sided_samples_are_refused() {
        let (xs, ys, hs) = samples(|x, _| x);
        let keep: Vec<usize> = (0..xs.len()).filter(|&i| xs[i] > 0.0).collect();
        let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<_>>();
        assert!(centre_height(&pick(&xs), &pick(&ys), &pick(&hs), 1.0).is_none());
        assert!(centre_height(&xs[..5], &ys[..5], &hs[..5], 1.0).is_none());
    }

    /// Samples on two scan lines (a grazing view) and two stragglers just off them: the
    /// quadric passes the quadrant and conditioning guards, but its `y²` term rests on the
    /// stragglers' tiny offsets and its leverage at the centre is about 33, so the plane
    /// through the same samples is used.
    #[test]
    fn high_leverage_quadric_falls_back_to_the_plane() {
        let (mut xs, mut ys, mut hs) = (vec![0.1, -0.1], vec![0.32, -0.32], vec![]);
        for y in [-0.3, 0.3] {
            for i in -5..=5 {
                xs.push(0.2 * i as f64);
                ys.push(y);
            }
        }
        let truth = |x: f64, y: f64| 0.1 + 0.2 * x - 0.1 * y;
        for i in 0..xs.len() {
            // Both stragglers high, the lines' samples alternately high and low.
            let wiggle = if i < 2 || i % 2 == 0 { 0.01 } else { -0.01 };
            hs.push(truth(xs[i], ys[i]) + wiggle);
        }
        let quadric = quadric_fit(&xs, &ys, &hs, 1.0, None).unwrap();
        assert!(
            quadric.leverage > 10.0 * MAX_LEVERAGE,
            "leverage {}",
            quadric.leverage
        );
        let plane = plane_fit(&xs, &ys, &hs, 1.0).unwrap();
        assert!(
            plane.leverage <= MAX_LEVERAGE,
            "plane leverage {}",
            plane.leverage
        );
        let h = centre_height(&xs, &ys, &hs, 1.0).unwrap();
        assert_eq!(h, plane.height);
        assert!((h - 0.1).abs() < 0.01, "plane {h}");
        assert!(
            (quadric.height - 0.1).abs() > 0.01,
            "quadric {}",
            quadric.height
        );
        // The noise estimators' fit is the quadric's, unbounded.
        assert_eq!(
            quadric_centre_height(&xs, &ys, &hs, 1.0),
            Some(quadric.height)
        );
    }

    #[test]
    fn leverage_of_a_well_spread_fit_is_small() {
        let (xs, ys, hs) = samples(|x, y| x + y);
        let fit = quadric_fit(&xs, &ys, &hs, 1.0, None).unwrap();
        // 49 samples on a 7 × 7 grid: about 6 / 49 on average, a little more at the centre.
        assert!(fit.leverage < 0.3, "leverage {}", fit.leverage);
        assert_eq!(centre_height(&xs, &ys, &hs, 1.0), Some(fit.height));
    }

    #[test]
    fn collinear_samples_are_refused() {
        let xs: Vec<f64> = (-5..=5).map(|i| i as f64).collect();
        let ys = xs.clone();
        let hs = vec![0.0; xs.len()];
        assert!(centre_height(&xs, &ys, &hs, 1.0).is_none());
    }
}
