//! Guarded local quadric least-squares fits of height samples.
//!
//! `consensus` takes each other scan's height at the point's centre from a fit
//! `h = a₀ + a₁x + a₂y + a₃x² + a₄xy + a₅y²` of that scan's samples in the
//! point's local frame (design step 9, follow-up): plane fits shrink curved
//! shapes, unguarded fits throw points away. The guard asks for samples on
//! every side of the centre and a well-conditioned system.

use nalgebra::{Matrix6, Vector6};

/// Fewest samples a fit accepts (six unknowns and some redundancy).
pub const MIN_SAMPLES: usize = 8;

/// Smallest ratio of the Cholesky factor's diagonal entries (min / max)
/// accepted; below it the samples do not pin the quadric down.
const MIN_CONDITION: f64 = 1e-4;

#[inline]
fn basis(x: f64, y: f64) -> Vector6<f64> {
    Vector6::new(1.0, x, y, x * x, x * y, y * y)
}

/// Fitted height at the origin, or `None` when the guard fails: fewer than
/// [`MIN_SAMPLES`] samples, a quadrant around the origin without samples,
/// or an ill-conditioned system. `scale` (about the neighbourhood radius)
/// normalises the coordinates.
pub fn centre_height(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64) -> Option<f64> {
    fit(xs, ys, hs, scale, None)
}

/// As [`centre_height`], leaving out sample `skip` (for residual-based noise estimates).
pub fn centre_height_without(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    scale: f64,
    skip: usize,
) -> Option<f64> {
    fit(xs, ys, hs, scale, Some(skip))
}

fn fit(xs: &[f64], ys: &[f64], hs: &[f64], scale: f64, skip: Option<usize>) -> Option<f64> {
    if xs.len() < MIN_SAMPLES + usize::from(skip.is_some()) || scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let inv = 1.0 / scale;
    let mut quadrants = [false; 4];
    let mut ata = Matrix6::<f64>::zeros();
    let mut atb = Vector6::<f64>::zeros();
    for i in 0..xs.len() {
        if Some(i) == skip {
            continue;
        }
        let (x, y) = (xs[i] * inv, ys[i] * inv);
        if x != 0.0 || y != 0.0 {
            quadrants[usize::from(x < 0.0) * 2 + usize::from(y < 0.0)] = true;
        }
        let phi = basis(x, y);
        ata += phi * phi.transpose();
        atb += phi * (hs[i] * inv);
    }
    if !quadrants.iter().all(|&q| q) {
        return None;
    }
    let chol = ata.cholesky()?;
    let l = chol.l_dirty();
    let diag = (0..6).map(|i| l[(i, i)]);
    let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), d| {
        (lo.min(d), hi.max(d))
    });
    if lo.is_nan() || lo <= MIN_CONDITION * hi {
        return None;
    }
    let coef = chol.solve(&atb);
    let h = coef[0] * scale;
    h.is_finite().then_some(h)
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

    #[test]
    fn one_sided_samples_are_refused() {
        let (xs, ys, hs) = samples(|x, _| x);
        let keep: Vec<usize> = (0..xs.len()).filter(|&i| xs[i] > 0.0).collect();
        let pick = |v: &[f64]| keep.iter().map(|&i| v[i]).collect::<Vec<_>>();
        assert!(centre_height(&pick(&xs), &pick(&ys), &pick(&hs), 1.0).is_none());
        assert!(centre_height(&xs[..5], &ys[..5], &hs[..5], 1.0).is_none());
    }

    #[test]
    fn collinear_samples_are_refused() {
        let xs: Vec<f64> = (-5..=5).map(|i| i as f64).collect();
        let ys = xs.clone();
        let hs = vec![0.0; xs.len()];
        assert!(centre_height(&xs, &ys, &hs, 1.0).is_none());
    }
}
