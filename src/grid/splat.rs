//! Normalised Gaussian splatting of scattered local heights onto a regular node block.
//!
//! Patch-space Beltrami denoising (Wetzler, Rosman & Kimmel, 2012) resamples each point's
//! neighbours — heights `h` over local tangent-plane positions `(x, y)` — on a small
//! regular grid. The design's reference resampling is the Delaunay-linear interpolant of
//! [`super::delaunay`]; this module is the admissible alternative: a kernel-weighted mean
//! that is smoother, needs no triangulation and tolerates noisy or clustered samples, at the
//! price of some bias where the samples are one-sided.
//!
//! Node `(a, b)`, `a, b ∈ 0..nb`, sits at `x = (a − c)·s`, `y = (b − c)·s` with
//! `c = (nb − 1)/2` and spacing `s`, exactly as in [`super::delaunay`]. The function
//! allocates nothing.

/// Normalised Gaussian splat: value(node) = Σ w_i h_i / Σ w_i with
/// w_i = exp(−d_i² / (2 bw²)); a node is missing when no sample lies within `reach`
/// (world units) of it, or Σ w_i < min_weight.
///
/// The sums run over the samples within `reach` (distance `≤ reach`) only — a truncated
/// kernel. Samples with a non-finite `x`, `y` or `h` are skipped. A missing node has
/// `present = false` and `values = 0.0`; present values are always finite (a node whose
/// weights all underflow is missing). Every node is missing when `bandwidth` is not
/// positive (or NaN), `reach` is negative (or NaN) or `spacing` is not finite.
///
/// Results are deterministic: samples are accumulated in input order.
///
/// # Panics
/// If `xs`, `ys`, `hs` differ in length or `values`, `present` are not `nb * nb` long.
#[allow(clippy::too_many_arguments)]
pub fn splat_block(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    spacing: f64,
    nb: usize,
    bandwidth: f64,
    reach: f64,
    min_weight: f64,
    values: &mut [f64],
    present: &mut [bool],
) {
    assert!(
        xs.len() == ys.len() && xs.len() == hs.len(),
        "xs, ys, hs must have the same length"
    );
    let nn = nb.checked_mul(nb).expect("nb * nb overflows");
    assert!(
        values.len() == nn && present.len() == nn,
        "values and present must have nb * nb entries"
    );
    values.fill(0.0);
    present.fill(false);
    if bandwidth.is_nan()
        || bandwidth <= 0.0
        || reach.is_nan()
        || reach < 0.0
        || !spacing.is_finite()
    {
        return;
    }
    // exp(−d² k); k may be +inf (tiny bandwidth: only coincident samples count) or 0.
    let k = 0.5 / (bandwidth * bandwidth);
    let reach2 = reach * reach;
    let c = (nb as f64 - 1.0) * 0.5;
    for a in 0..nb {
        let nx = (a as f64 - c) * spacing;
        for b in 0..nb {
            let ny = (b as f64 - c) * spacing;
            let mut any = false;
            let mut sw = 0.0;
            let mut swh = 0.0;
            for ((&x, &y), &h) in xs.iter().zip(ys).zip(hs) {
                if !(x.is_finite() && y.is_finite() && h.is_finite()) {
                    continue;
                }
                let dx = x - nx;
                let dy = y - ny;
                let d2 = dx * dx + dy * dy;
                // Never NaN: samples are finite (an overflowing node gives +inf).
                if d2 > reach2 {
                    continue;
                }
                any = true;
                let w = if d2 == 0.0 { 1.0 } else { (-(d2 * k)).exp() };
                sw += w;
                swh += w * h;
            }
            if !any || sw.is_nan() || sw <= 0.0 || sw < min_weight {
                continue;
            }
            let v = swh / sw;
            if v.is_finite() {
                values[a * nb + b] = v;
                present[a * nb + b] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[allow(clippy::too_many_arguments)]
    fn splat(
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        s: f64,
        nb: usize,
        bw: f64,
        reach: f64,
        minw: f64,
    ) -> (Vec<f64>, Vec<bool>) {
        let mut v = vec![f64::NAN; nb * nb];
        let mut p = vec![true; nb * nb];
        splat_block(xs, ys, hs, s, nb, bw, reach, minw, &mut v, &mut p);
        for (x, q) in v.iter().zip(&p) {
            assert!(x.is_finite());
            if !q {
                assert_eq!(x.to_bits(), 0.0f64.to_bits());
            }
        }
        (v, p)
    }

    fn node(a: usize, nb: usize, s: f64) -> f64 {
        (a as f64 - (nb as f64 - 1.0) / 2.0) * s
    }

    proptest! {
        #[test]
        fn constant_field(
            pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 1..60),
            h in -10.0f64..10.0,
            bw in 0.05f64..1.0,
        ) {
            let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let hs = vec![h; pts.len()];
            let (nb, s, reach) = (11, 0.2, 3.0 * bw);
            let (v, p) = splat(&xs, &ys, &hs, s, nb, bw, reach, 0.0);
            for a in 0..nb {
                for b in 0..nb {
                    let near = pts.iter().any(|q| {
                        (q.0 - node(a, nb, s)).powi(2) + (q.1 - node(b, nb, s)).powi(2) <= reach * reach
                    });
                    let k = a * nb + b;
                    // Weights may underflow only far beyond 3 bandwidths: never here.
                    prop_assert_eq!(p[k], near);
                    if p[k] {
                        prop_assert!((v[k] - h).abs() <= 1e-14 * h.abs().max(1.0));
                    }
                }
            }
        }

        #[test]
        fn arbitrary_floats_never_panic(
            raw in prop::collection::vec((any::<f64>(), any::<f64>(), any::<f64>()), 0..20),
            s in any::<f64>(), bw in any::<f64>(), reach in any::<f64>(), minw in any::<f64>(),
        ) {
            let xs: Vec<f64> = raw.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = raw.iter().map(|p| p.1).collect();
            let hs: Vec<f64> = raw.iter().map(|p| p.2).collect();
            let a = splat(&xs, &ys, &hs, s, 4, bw, reach, minw);
            let b = splat(&xs, &ys, &hs, s, 4, bw, reach, minw);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a.0), bits(&b.0));
            prop_assert_eq!(a.1, b.1);
        }
    }

    #[test]
    fn far_node_missing_and_weights() {
        let xs = [0.0, 0.1, f64::NAN];
        let ys = [0.0, 0.0, 0.0];
        let hs = [1.0, 3.0, 100.0];
        let (nb, s) = (5, 1.0);
        let (v, p) = splat(&xs, &ys, &hs, s, nb, 0.5, 0.5, 0.0);
        // Only the centre node (0, 0) has samples within reach.
        for (k, &q) in p.iter().enumerate() {
            assert_eq!(q, k == 2 * nb + 2, "node {k}");
        }
        let w1 = (-(0.01f64) / 0.5).exp();
        let want = (1.0 + 3.0 * w1) / (1.0 + w1);
        assert!((v[2 * nb + 2] - want).abs() < 1e-15);
        // min_weight above the total weight: missing.
        let (_, p) = splat(&xs, &ys, &hs, s, nb, 0.5, 0.5, 2.0);
        assert!(p.iter().all(|&q| !q));
        // Degenerate parameters: all missing.
        for (bw, reach) in [
            (0.0, 1.0),
            (-1.0, 1.0),
            (f64::NAN, 1.0),
            (1.0, -1.0),
            (1.0, f64::NAN),
        ] {
            let (_, p) = splat(&xs, &ys, &hs, s, nb, bw, reach, 0.0);
            assert!(p.iter().all(|&q| !q));
        }
        // Tiny bandwidth: a coincident sample still counts, with weight one.
        let (v, p) = splat(&xs, &ys, &hs, s, nb, 1e-300, 0.5, 0.0);
        assert!(p[2 * nb + 2]);
        assert_eq!(v[2 * nb + 2], 1.0);
        // Empty input.
        let (_, p) = splat(&[], &[], &[], s, nb, 0.5, 10.0, 0.0);
        assert!(p.iter().all(|&q| !q));
    }

    #[test]
    fn far_samples_outside_reach_all_missing() {
        let (_, p) = splat(&[100.0], &[100.0], &[1.0], 0.1, 11, 1.0, 2.0, 0.0);
        assert!(p.iter().all(|&q| !q));
    }
}
