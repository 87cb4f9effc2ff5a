//! A per-point neighbourhood radius (`neighbors.adaptive_radius`): where a surface has
//! relief finer than R (the folds of a scanned object, the last σ or two before a crease),
//! a point's fits use the largest of a few radii up to R at which a quadric still agrees
//! with the quadrics at every smaller radius: the intersection of confidence intervals
//! (Katkovnik's ICI rule) over nested neighbourhoods.
//!
//! Each radius `r` gives a centre height `h_r = Σ wᵢ hᵢ` with standard error
//! `σ √(Σ wᵢ²)` for the input noise σ; the interval `h_r ± κ · that` must meet all the
//! smaller radii's. With the flow's iterations the points' noise falls well below σ while
//! a quadric's bias on relief finer than its radius stays, so a small κ ([`KAPPA`]) tests
//! the bias left. The rule runs only where the neighbours' normals spread by more than
//! [`GATE_DEGREES`] from the point's ([`gated`]), and never below `r_kmin` (Eq. 8's floor:
//! about `k_min` samples per scan; at a fold gentler than a crease seen by more than two
//! channels, about `2 k_min` samples over all of them, [`floor`]): without the gate, on
//! smooth shapes it shrank radii from noise (torus, 5 views, 1 %: RMS ÷ noisy 0.147 →
//! 0.171 at κ 0.05); without the floor, on sparse scans where R is `r_kmin` it left too
//! few samples per scan (ridges of wavelength 2R: RMS +30 %). `docs/algorithm.md`,
//! "Relief finer than R".

use crate::quadric;
use nalgebra::Vector3;

/// Candidate radii, as fractions of R, smallest first. The smallest keeps the centre
/// stencil of the grid (`window` + 2 nodes, 0.5 R at the default grid) inside the fit; a
/// smaller floor (0.4 R, 0.3 R) measured worse on the bunny mesh (`docs/algorithm.md`).
pub const RADII: [f64; 6] = [0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// The intervals' half-width in standard errors of the input noise: 0.05 gained more near
/// the bunny mesh's folds (6 views, near-edge RMS ÷ noisy 0.473 against 0.485) but cost the
/// torus at 2 % (ring5, 0.140 → 0.145); 0.1 kept less (0.505).
pub const KAPPA: f64 = 0.07;

/// The rule runs at a point where a neighbour's normal (last pass) is more than this many
/// degrees from the point's.
pub const GATE_DEGREES: f64 = 15.0;

/// Where a neighbour's normal is more than this many degrees from the point's (a fold, not
/// the curvature of a smooth part), the floor falls with the channels ([`floor`]).
pub const FOLD_DEGREES: f64 = 30.0;

/// The channels whose samples the floor `r_kmin` is sized for: where more channels see a
/// fold, the consensus averages their heights and each channel's fit may use fewer samples.
pub const FLOOR_CHANNELS: f64 = 2.0;

/// How far the neighbours' normals spread from the point's: the smallest `|cos|` of the
/// angle between `normal` and a neighbour's (NaN where unknown, and ignored; 1 if none).
pub fn spread<'a>(
    normal: &Vector3<f64>,
    neighbours: impl Iterator<Item = &'a Vector3<f64>>,
) -> f64 {
    neighbours
        .map(|n| n.dot(normal).abs())
        .filter(|c| c.is_finite())
        .fold(1.0, f64::min)
}

/// Whether the rule runs at a point whose neighbours' normals [`spread`] to `min_cos`.
pub fn gated(min_cos: f64) -> bool {
    min_cos < GATE_DEGREES.to_radians().cos()
}

/// The smallest radius the rule may choose: `r_kmin`, about `k_min` samples per scan (Eq. 8),
/// and at a fold seen by `channels` channels, `r_kmin √(FLOOR_CHANNELS / channels)` where that
/// is smaller: about `FLOOR_CHANNELS · k_min` samples over all of them. A fold: the spread
/// `min_cos` is past [`FOLD_DEGREES`] but within the crease test's `crease_cos` (beyond it
/// the crease test already drops the other face's samples, and a lower floor only thinned
/// the point's own face: the results table's cube and CAD part, 12 views, 1 %, +5 %).
pub fn floor(r_kmin: f64, min_cos: f64, crease_cos: Option<f64>, channels: usize) -> f64 {
    let fold = min_cos < FOLD_DEGREES.to_radians().cos() && crease_cos.is_none_or(|c| min_cos >= c);
    if fold && channels as f64 > FLOOR_CHANNELS {
        r_kmin * (FLOOR_CHANNELS / channels as f64).sqrt()
    } else {
        r_kmin
    }
}

/// Whether any radius below R is at or above `floor` (else [`select`] can only say R).
pub fn can_shrink(radius: f64, floor: f64) -> bool {
    RADII.iter().any(|&f| f < 1.0 && f * radius >= floor)
}

/// Scratch for [`select`].
#[derive(Debug, Default)]
pub struct ScaleScratch {
    /// (ρ², x, y, h) per sample, sorted by ρ².
    order: Vec<(f64, f64, f64, f64)>,
    xs: Vec<f64>,
    ys: Vec<f64>,
    weights: Vec<f64>,
}

/// The ICI rule at one point: the chosen radius as a fraction of R (one of [`RADII`] at
/// or above `floor`; 1 where no smaller radius has a fit). `xs`, `ys`, `hs`: the
/// neighbours in the point's local frame; `half_width`: κ σ, the intervals' half-width per
/// unit of `√(Σ wᵢ²)` (world units).
pub fn select(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    radius: f64,
    floor: f64,
    half_width: f64,
    s: &mut ScaleScratch,
) -> f64 {
    s.order.clear();
    s.order
        .extend((0..xs.len()).map(|i| (xs[i] * xs[i] + ys[i] * ys[i], xs[i], ys[i], hs[i])));
    s.order.sort_by(|a, b| a.0.total_cmp(&b.0));
    s.xs.clear();
    s.ys.clear();
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut chosen = None;
    for &f in RADII.iter().filter(|&&f| f * radius >= floor || f == 1.0) {
        let r2 = (f * radius) * (f * radius);
        while s.xs.len() < s.order.len() && s.order[s.xs.len()].0 <= r2 {
            let o = s.order[s.xs.len()];
            s.xs.push(o.1);
            s.ys.push(o.2);
        }
        if !quadric::centre_weights(&s.xs, &s.ys, radius, &mut s.weights) {
            continue;
        }
        let h: f64 = s.weights.iter().zip(&s.order).map(|(w, o)| w * o.3).sum();
        let e = half_width * s.weights.iter().map(|w| w * w).sum::<f64>().sqrt();
        lo = lo.max(h - e);
        hi = hi.min(h + e);
        if lo > hi {
            break;
        }
        chosen = Some(f);
    }
    chosen.unwrap_or(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of samples on a jittered grid, heights from `f`.
    fn disc(radius: f64, f: impl Fn(f64, f64) -> f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (mut xs, mut ys, mut hs) = (vec![], vec![], vec![]);
        let n = 12;
        for i in -n..=n {
            for j in -n..=n {
                let x = radius * (i as f64 + 0.31 * ((j * 7 + i * 3) % 5) as f64 / 5.0) / n as f64;
                let y = radius * (j as f64 + 0.27 * ((i * 5 + j) % 7) as f64 / 7.0) / n as f64;
                if x * x + y * y <= radius * radius {
                    xs.push(x);
                    ys.push(y);
                    hs.push(f(x, y));
                }
            }
        }
        (xs, ys, hs)
    }

    #[test]
    fn a_quadric_surface_keeps_the_whole_radius() {
        let (xs, ys, hs) = disc(1.0, |x, y| 0.3 * x * x - 0.2 * x * y + 0.1 * y + 0.05);
        let mut s = ScaleScratch::default();
        assert_eq!(select(&xs, &ys, &hs, 1.0, 0.0, 0.01 * KAPPA, &mut s), 1.0);
    }

    #[test]
    fn relief_finer_than_the_radius_shrinks_it() {
        // A bump of width 0.3 R at the centre on a plane: the larger fits flatten it.
        let (xs, ys, hs) = disc(1.0, |x, y| {
            0.05 * (-(x * x + y * y) / (2.0 * 0.15f64.powi(2))).exp()
        });
        let mut s = ScaleScratch::default();
        let f = select(&xs, &ys, &hs, 1.0, 0.0, 0.01 * KAPPA, &mut s);
        assert!(f < 1.0, "radius {f}");
        // Never below the floor.
        let g = select(&xs, &ys, &hs, 1.0, 0.75, 0.01 * KAPPA, &mut s);
        assert!(g >= 0.8, "radius {g} under the floor 0.75");
        // With intervals far wider than the bump (κ σ ≫ its height) R stands.
        assert_eq!(select(&xs, &ys, &hs, 1.0, 0.0, 20.0, &mut s), 1.0);
    }

    #[test]
    fn no_radius_below_r_where_the_floor_is_r() {
        assert!(can_shrink(1.0, 0.5));
        assert!(can_shrink(1.0, 0.9));
        assert!(!can_shrink(1.0, 0.95));
        assert!(!can_shrink(1.0, 1.0));
    }

    #[test]
    fn the_gate_opens_on_a_spread_of_normals_only() {
        let n = Vector3::z();
        let near = Vector3::new(0.1, 0.0, 1.0).normalize(); // 5.7°
        let far = Vector3::new(0.4, 0.0, 1.0).normalize(); // 21.8°
        let unknown = Vector3::repeat(f64::NAN);
        assert!(!gated(spread(&n, [near, unknown].iter())));
        assert!(gated(spread(&n, [near, far].iter())));
        assert!(
            gated(spread(&n, [-far].iter())),
            "orientation does not matter"
        );
        assert_eq!(spread(&n, [unknown].iter()), 1.0);
    }

    #[test]
    fn the_floor_falls_with_the_channels_at_folds_only() {
        let n = Vector3::z();
        let curved = Vector3::new(0.4, 0.0, 1.0).normalize(); // 21.8°: smooth curvature
        let fold = Vector3::new(0.7, 0.0, 1.0).normalize(); // 35°
        let crease = Vector3::new(1.0, 0.0, 1.0).normalize(); // 45°
        let (smooth, folded) = (spread(&n, [curved].iter()), spread(&n, [fold].iter()));
        let creased = spread(&n, [fold, crease].iter());
        let at = Some(40f64.to_radians().cos());
        assert_eq!(floor(1.0, smooth, at, 8), 1.0);
        assert_eq!(floor(1.0, folded, at, 2), 1.0, "two channels: r_kmin");
        assert_eq!(floor(1.0, folded, at, 1), 1.0, "never above r_kmin");
        assert!((floor(1.0, folded, at, 8) - 0.5).abs() < 1e-12);
        assert_eq!(
            floor(1.0, creased, at, 8),
            1.0,
            "the crease test's, not the floor's"
        );
        assert!((floor(1.0, creased, None, 8) - 0.5).abs() < 1e-12);
    }
}
