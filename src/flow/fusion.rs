//! Fusion of the scans' centre heights at one point (design step 9, `consensus`).
//!
//! Real registered scans disagree with each other by more than their noise (calibration
//! warps, residual registration error: 5–10 σ on the Stanford sets), so a guard at a few σ
//! of the point keeps them apart. Here the heights are averaged by a weighted M-estimate on
//! the scale of that disagreement: Tukey's biweight, started at the weighted median, so a
//! scan as far off as scans of the set usually are is averaged in, and one far beyond
//! (an outlier scan, a mis-registered one) gets weight 0 and does not drag the others.

/// Iteratively reweighted steps of the biweight at most.
const MAX_STEPS: usize = 20;

/// The weighted median of `values` (weights > 0): the smallest value whose cumulative weight
/// reaches half the total, or the mean of it and the next when it reaches exactly half.
/// `order` is scratch space.
pub fn weighted_median(values: &[f64], weights: &[f64], order: &mut Vec<usize>) -> Option<f64> {
    order.clear();
    order.extend((0..values.len()).filter(|&i| weights[i] > 0.0));
    if order.is_empty() {
        return None;
    }
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]).then(a.cmp(&b)));
    let total: f64 = order.iter().map(|&i| weights[i]).sum();
    let half = 0.5 * total;
    let mut acc = 0.0;
    for (k, &i) in order.iter().enumerate() {
        acc += weights[i];
        if acc >= half {
            if acc == half && k + 1 < order.len() {
                return Some(0.5 * (values[i] + values[order[k + 1]]));
            }
            return Some(values[i]);
        }
    }
    order.last().map(|&i| values[i])
}

/// Tukey's biweight location of `values` with prior `weights` on `scale · cutoff`, from
/// the weighted median. Writes each value's final robust factor in [0, 1] to `factors`
/// (0: refused) and returns the location, or `None` when no value has weight.
pub fn biweight(
    values: &[f64],
    weights: &[f64],
    scale: f64,
    cutoff: f64,
    factors: &mut Vec<f64>,
    order: &mut Vec<usize>,
) -> Option<f64> {
    factors.clear();
    factors.resize(values.len(), 0.0);
    let mut mu = weighted_median(values, weights, order)?;
    let reach = scale * cutoff;
    if !(reach > 0.0 && reach.is_finite()) {
        // No scale: only the values at the median count.
        for (f, v) in factors.iter_mut().zip(values) {
            *f = if *v == mu { 1.0 } else { 0.0 };
        }
        return Some(mu);
    }
    for _ in 0..MAX_STEPS {
        let (mut num, mut den) = (0.0, 0.0);
        for ((f, &v), &w) in factors.iter_mut().zip(values).zip(weights) {
            let u = (v - mu) / reach;
            *f = if u.abs() < 1.0 {
                let a = 1.0 - u * u;
                a * a
            } else {
                0.0
            };
            num += w * *f * v;
            den += w * *f;
        }
        if den <= 0.0 {
            break;
        }
        let next = num / den;
        let done = (next - mu).abs() <= 1e-12 * reach;
        mu = next;
        if done {
            break;
        }
    }
    // The factors at the final location.
    for (f, &v) in factors.iter_mut().zip(values) {
        let u = (v - mu) / reach;
        *f = if u.abs() < 1.0 {
            let a = 1.0 - u * u;
            a * a
        } else {
            0.0
        };
    }
    Some(mu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_median_follows_the_weights() {
        let mut o = Vec::new();
        assert_eq!(
            weighted_median(&[3.0, 1.0, 2.0], &[1.0, 1.0, 1.0], &mut o),
            Some(2.0)
        );
        assert_eq!(weighted_median(&[0.0, 8.0], &[1.0, 1.0], &mut o), Some(4.0));
        assert_eq!(weighted_median(&[0.0, 8.0], &[1.0, 3.0], &mut o), Some(8.0));
        assert_eq!(weighted_median(&[0.0, 8.0], &[0.0, 0.0], &mut o), None);
        assert_eq!(weighted_median(&[5.0, 8.0], &[2.0, 0.0], &mut o), Some(5.0));
    }

    #[test]
    fn biweight_averages_what_agrees_and_refuses_what_is_far_off() {
        let (mut f, mut o) = (Vec::new(), Vec::new());
        // Two scans 8 apart on a scale of 8: the midpoint, both counted.
        let mu = biweight(&[0.0, 8.0], &[1.0, 1.0], 8.0, 4.685, &mut f, &mut o).unwrap();
        assert!((mu - 4.0).abs() < 1e-9, "{mu}");
        assert!(f.iter().all(|&x| x > 0.9), "{f:?}");
        // Four agreeing values and one 20 off on a scale of 1: the outlier gets weight 0.
        let v = [0.1, -0.1, 0.05, -0.05, 20.0];
        let mu = biweight(&v, &[1.0; 5], 1.0, 4.685, &mut f, &mut o).unwrap();
        assert!(mu.abs() < 1e-9, "{mu}");
        assert_eq!(f[4], 0.0);
        // The same values on a scale of 20: averaged in.
        let mu = biweight(&v, &[1.0; 5], 20.0, 4.685, &mut f, &mut o).unwrap();
        assert!(mu > 2.0, "{mu}");
    }

    #[test]
    fn biweight_of_equal_values_is_that_value() {
        let (mut f, mut o) = (Vec::new(), Vec::new());
        let mu = biweight(&[0.3; 4], &[1.0, 2.0, 3.0, 4.0], 1.0, 4.685, &mut f, &mut o).unwrap();
        assert_eq!(mu, 0.3);
        assert!(f.iter().all(|&x| x == 1.0));
        let mu = biweight(&[0.3, 0.5], &[1.0, 1.0], 0.0, 4.685, &mut f, &mut o).unwrap();
        assert_eq!(mu, 0.4);
    }
}
