//! Slabs too thin to split (issue 16): where a thin part's two faces lie closer than the
//! sheet split resolves (2d < 3.5 σ, [`super::sheet`]), its samples make one unimodal
//! slab about the mid-surface, and the flow draws the slab into one sheet at its middle
//! (a 2 σ wall: every point σ off its face, worse than the noisy input). Under the
//! two-sheet model `N(±d, σ²)` about the mid-surface, the face on a point's side is its
//! most likely one; the point is moved onto it once, before the flow, and held there.

use crate::noise::SlabSigma;

/// Smallest half-gap `d / σ` taken for a slab: below it the second moment of one sheet's
/// heights (noise and fit alike) reads as a gap too often (`d² = m₂ − σ²`, m₂ known to
/// ±18 % from 64 heights).
pub const MIN_HALF_GAP: f64 = 0.85;

/// Kurtosis of two sheets `N(±d, σ²)` at `d = ratio · σ`: `3 − 2d⁴ / (σ² + d²)²`.
pub fn kurtosis_of(ratio: f64) -> f64 {
    let x = ratio * ratio;
    3.0 - 2.0 * x * x / ((1.0 + x) * (1.0 + x))
}

/// Whether a cloud's pooled moments show slabs whose faces the step can find: the σ
/// estimate's slab test ([`SlabSigma::applies`]) and a kurtosis of two sheets at least
/// [`MIN_HALF_GAP`] σ from the middle (2.65). A cloud of single sheets only reads below 3
/// where a few-σ neighbourhood truncates the heights (the sphere, torus and CAD part at
/// 3 % with 30,000 points: 2.69–2.75).
pub fn shows_faces(moments: &SlabSigma) -> bool {
    moments.applies() && moments.kurtosis < kurtosis_of(MIN_HALF_GAP)
}

/// Largest half-gap `d / σ` taken for a slab: beyond it the two faces are
/// `super::sheet::drop_far_sheet`'s to split (3.5 σ apart).
pub const MAX_HALF_GAP: f64 = 1.75;

/// The half-gap `d` of a slab from the heights of its samples about the mid-surface
/// (`residuals`, from a least-squares fit of `fitted` coefficients to them):
/// `d² = m₂ − σ²`, `m₂` the residuals' second moment corrected for the fit's degrees of
/// freedom. `None` where that is no slab of [`MIN_HALF_GAP`]..[`MAX_HALF_GAP`] σ.
pub fn half_gap(residuals: &[f64], fitted: usize, sigma: f64) -> Option<f64> {
    let n = residuals.len();
    if n <= fitted + 8 || sigma.is_nan() || sigma <= 0.0 {
        return None;
    }
    let m2 = residuals.iter().map(|r| r * r).sum::<f64>() / (n - fitted) as f64;
    let d = (m2 - sigma * sigma).max(0.0).sqrt();
    (MIN_HALF_GAP * sigma..=MAX_HALF_GAP * sigma)
        .contains(&d)
        .then_some(d)
}

/// A point's offset from the mid-surface moved onto the face on its side, `±d`
/// (the model's most likely face; a point exactly on the mid-surface stays).
pub fn face_offset(offset: f64, d: f64) -> f64 {
    if offset == 0.0 {
        0.0
    } else {
        d.copysign(offset)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::Rng;

    fn slab(d: f64, sigma: f64, n: usize, seed: u64) -> Vec<f64> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|k| if k % 2 == 0 { d } else { -d } + sigma * rng.normal())
            .collect()
    }

    #[test]
    fn a_wall_2_sigma_thick_reads_its_half_gap() {
        let mut found = Vec::new();
        for seed in 0..50 {
            if let Some(d) = half_gap(&slab(1.0, 1.0, 70, seed), 6, 1.0) {
                found.push(d);
            }
        }
        assert!(found.len() >= 40, "{} of 50", found.len());
        let mean = found.iter().sum::<f64>() / found.len() as f64;
        assert!((mean - 1.0).abs() < 0.12, "mean d {mean}");
    }

    #[test]
    fn one_sheet_is_no_slab_and_a_resolvable_wall_is_left_to_the_split() {
        let one = (0..50)
            .filter(|&seed| half_gap(&slab(0.0, 1.0, 70, seed), 6, 1.0).is_some())
            .count();
        assert!(one <= 5, "one sheet taken for a slab {one} of 50 times");
        let wide = (0..50)
            .filter(|&seed| half_gap(&slab(2.5, 1.0, 70, seed), 6, 1.0).is_some())
            .count();
        assert_eq!(wide, 0);
    }

    #[test]
    fn kurtosis_of_one_sheet_is_3_and_of_two_sheets_sigma_apart_2_5() {
        assert_eq!(kurtosis_of(0.0), 3.0);
        assert!((kurtosis_of(1.0) - 2.5).abs() < 1e-12);
        let gate = kurtosis_of(MIN_HALF_GAP);
        assert!((2.6..2.7).contains(&gate), "{gate}");
    }

    #[test]
    fn points_go_to_the_face_on_their_side() {
        assert_eq!(face_offset(0.3, 1.2), 1.2);
        assert_eq!(face_offset(-2.0, 1.2), -1.2);
        assert_eq!(face_offset(0.0, 1.2), 0.0);
    }
}
