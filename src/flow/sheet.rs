//! A point's own sheet among its neighbours. Near a thin part (a wall, a plate, a
//! shell thinner than the neighbourhood radius) a point's neighbourhood holds two
//! sheets: its own and the far side, a few σ away along the normal. Fitted together
//! they pull both sides towards the middle, and over the iterations the part
//! collapses. Along the normal the heights are then two clusters of the noise's
//! width; a two-component mixture with that width (fixed) finds them, and the
//! far one leaves the point's fits and resampling (`docs/algorithm.md`, "Thin parts").

/// A far cluster must lie beyond this many σ of the own sheet's centre to count.
pub const SHEET_GAP_SIGMAS: f64 = 2.5;

/// …and hold at least this fraction of the neighbours (and 3 of them): the noise's
/// own tail beyond 2.5 σ holds 0.6 % on one side.
pub const SHEET_MIN_FRACTION: f64 = 0.08;

/// Largest slope (|∇h| of its least-squares plane) of either sheet against the wide plane
/// for the two to count as the sides of a thin part (0.5: 27°).
pub const MAX_SLOPE: f64 = 0.5;

/// Largest RMS residual, in σ, of either sheet about its least-squares plane: a sheet is
/// as thick as the noise, while the arms of a crease seen along its bisector, split into
/// the strip along the crease and the rest, are each thicker.
pub const MAX_SHEET_RMS: f64 = 1.5;

/// Expectation–maximisation rounds of the two-component fit.
const EM_ROUNDS: usize = 20;

/// Half-width, in σ, of the window of the mean shift that finds the own sheet's centre.
const SHIFT_WINDOW: f64 = 2.0;

/// The far sheet's neighbours marked `false` in `keep` (indexed like `heights`):
/// `xs`, `ys`, `heights` are the neighbours in a frame at the point whose z axis is the
/// plane normal, `sigma` the noise (each sheet's spread along the normal). Returns how
/// many were marked; 0 where the heights are one sheet, or two that are not
/// flat and parallel to the plane (the faces of a crease: [`MAX_SLOPE`],
/// [`MAX_SHEET_RMS`]); then `keep` is untouched.
pub fn drop_far_sheet(
    xs: &[f64],
    ys: &[f64],
    heights: &[f64],
    sigma: f64,
    keep: &mut [bool],
) -> usize {
    let n = heights.len();
    if sigma.is_nan() || sigma <= 0.0 || n < 6 {
        return 0;
    }
    // The own sheet's centre: a mean shift from the point's height (0).
    let mut a = 0.0;
    for _ in 0..5 {
        let (sum, count) = heights
            .iter()
            .filter(|&&h| (h - a).abs() < SHIFT_WINDOW * sigma)
            .fold((0.0, 0usize), |(s, c), &h| (s + h, c + 1));
        if count == 0 {
            break;
        }
        a = sum / count as f64;
    }
    let gap = SHEET_GAP_SIGMAS * sigma;
    let above = heights.iter().filter(|&&h| h - a > gap).count();
    let below = heights.iter().filter(|&&h| a - h > gap).count();
    let (far_count, side) = if above >= below {
        (above, 1.0)
    } else {
        (below, -1.0)
    };
    let min_count = ((SHEET_MIN_FRACTION * n as f64).ceil() as usize).max(3);
    if far_count < min_count {
        return 0;
    }
    let mut b = heights
        .iter()
        .filter(|&&h| side * (h - a) > gap)
        .sum::<f64>()
        / far_count as f64;
    let mut weight_b = far_count as f64 / n as f64;
    // Two Gaussians of width σ, means and weights free.
    let inv = 1.0 / (2.0 * sigma * sigma);
    let responsibility = |h: f64, a: f64, b: f64, wb: f64| {
        // Relative to the nearer component, so that far heights do not underflow.
        let (da, db) = ((h - a).powi(2) * inv, (h - b).powi(2) * inv);
        let m = da.min(db);
        let pa = (1.0 - wb) * (m - da).exp();
        let pb = wb * (m - db).exp();
        pb / (pa + pb)
    };
    for _ in 0..EM_ROUNDS {
        let (mut sa, mut wa, mut sb, mut wsum) = (0.0, 0.0, 0.0, 0.0);
        for &h in heights {
            let r = responsibility(h, a, b, weight_b);
            sb += r * h;
            wsum += r;
            sa += (1.0 - r) * h;
            wa += 1.0 - r;
        }
        if wsum <= 0.0 || wa <= 0.0 {
            return 0;
        }
        let (na, nb) = (sa / wa, sb / wsum);
        let done = (na - a).abs() < 1e-6 * sigma && (nb - b).abs() < 1e-6 * sigma;
        (a, b, weight_b) = (na, nb, wsum / n as f64);
        if done {
            break;
        }
    }
    if (b - a).abs() < gap || weight_b * (n as f64) < min_count as f64 {
        return 0;
    }
    // The point (height 0) belongs to the component more likely to hold it; that sheet
    // must hold neighbours of its own (a point far off its only sheet is an outlier of
    // it, not a sheet).
    let own_is_b = responsibility(0.0, a, b, weight_b) > 0.5;
    let far = |h: f64| {
        let r = responsibility(h, a, b, weight_b);
        if own_is_b {
            r < 0.5
        } else {
            r > 0.5
        }
    };
    let far_total = heights.iter().filter(|&&h| far(h)).count();
    if far_total < min_count || n - far_total < min_count {
        return 0;
    }
    // The two sides of a thin part are parallel to the wide plane and as thick as the
    // noise; the faces of a crease seen along its bisector are not.
    let flat = |on_far: bool| {
        plane_fit(
            (0..n)
                .filter(|&k| far(heights[k]) == on_far)
                .map(|k| (xs[k], ys[k], heights[k])),
        )
        .is_some_and(|(g, rms)| g <= MAX_SLOPE && rms <= MAX_SHEET_RMS * sigma)
    };
    if !(flat(false) && flat(true)) {
        return 0;
    }
    let mut dropped = 0;
    for (k, &h) in heights.iter().enumerate() {
        if far(h) && keep[k] {
            keep[k] = false;
            dropped += 1;
        }
    }
    dropped
}

/// The slope `|(gx, gy)|` of the least-squares plane `h = c + gx·x + gy·y` through the
/// points and their RMS residual about it; `None` where they are collinear.
fn plane_fit(points: impl Iterator<Item = (f64, f64, f64)> + Clone) -> Option<(f64, f64)> {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    let mut count = 0usize;
    for (x, y, h) in points.clone() {
        let v = nalgebra::Vector3::new(1.0, x, y);
        m += v * v.transpose();
        r += v * h;
        count += 1;
    }
    let g = m.cholesky()?.solve(&r);
    let ss: f64 = points
        .map(|(x, y, h)| (h - g[0] - g[1] * x - g[2] * y).powi(2))
        .sum();
    let rms = (ss / count.saturating_sub(3).max(1) as f64).sqrt();
    (g.iter().all(|v| v.is_finite()) && rms.is_finite()).then(|| (g[1].hypot(g[2]), rms))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::Rng;

    fn sheet(rng: &mut Rng, n: usize, centre: f64, sigma: f64) -> Vec<f64> {
        (0..n).map(|_| centre + sigma * rng.normal()).collect()
    }

    /// [`drop_far_sheet`] with the neighbours spread over the disc of radius 5 σ.
    fn split(h: &[f64], sigma: f64, keep: &mut [bool]) -> usize {
        let mut rng = Rng::new(h.len() as u64);
        let (xs, ys): (Vec<f64>, Vec<f64>) = h
            .iter()
            .map(|_| {
                let (r, a) = (
                    5.0 * sigma * rng.uniform().sqrt(),
                    std::f64::consts::TAU * rng.uniform(),
                );
                (r * a.cos(), r * a.sin())
            })
            .unzip();
        drop_far_sheet(&xs, &ys, h, sigma, keep)
    }

    #[test]
    fn one_sheet_keeps_every_neighbour() {
        let mut rng = Rng::new(3);
        for _ in 0..200 {
            let centre = 0.003 * rng.normal();
            let h = sheet(&mut rng, 60, centre, 0.01);
            let mut keep = vec![true; h.len()];
            assert_eq!(split(&h, 0.01, &mut keep), 0);
        }
    }

    #[test]
    fn far_side_of_a_wall_4_sigma_thick_is_dropped() {
        let sigma = 0.01;
        let mut rng = Rng::new(5);
        let (mut wrong_own, mut kept_far, mut total_far) = (0, 0, 0);
        for k in 0..100 {
            let side = if k % 2 == 0 { 1.0 } else { -1.0 };
            // The point's own noise shifts its sheet by −ε relative to it.
            let eps = sigma * rng.normal();
            let mut h = sheet(&mut rng, 40, -eps, sigma);
            let own = h.len();
            h.extend(sheet(&mut rng, 25, -eps + side * 4.0 * sigma, sigma));
            let mut keep = vec![true; h.len()];
            split(&h, sigma, &mut keep);
            wrong_own += keep[..own].iter().filter(|&&k| !k).count();
            kept_far += keep[own..].iter().filter(|&&k| k).count();
            total_far += h.len() - own;
        }
        // Misassigned: the tails beyond the midpoint, 2.3 % of each sheet.
        assert!(
            kept_far as f64 <= 0.05 * total_far as f64,
            "{kept_far}/{total_far}"
        );
        assert!(wrong_own as f64 <= 0.05 * 4000.0, "{wrong_own}");
    }

    #[test]
    fn a_point_far_off_its_only_sheet_keeps_it() {
        // An outlier 3 σ above one sheet: its neighbours are all below it.
        let mut rng = Rng::new(9);
        let h = sheet(&mut rng, 20, -3.0, 1.0);
        let mut keep = vec![true; h.len()];
        assert_eq!(split(&h, 1.0, &mut keep), 0);
    }

    #[test]
    fn a_point_nearer_the_far_sheet_keeps_that_one() {
        // The point sits 3.5 σ off its wall: it is taken for the far sheet's.
        let sigma = 1.0;
        let mut h: Vec<f64> = (0..30)
            .map(|k| -3.5 + 0.5 * ((k % 5) as f64 - 2.0))
            .collect();
        h.extend((0..30).map(|k| 0.5 + 0.5 * ((k % 5) as f64 - 2.0)));
        let mut keep = vec![true; h.len()];
        assert_eq!(split(&h, sigma, &mut keep), 30);
        assert!(keep[..30].iter().all(|&k| !k) && keep[30..].iter().all(|&k| k));
    }

    #[test]
    fn the_faces_of_a_crease_are_not_two_sheets() {
        // A 90° edge along y at x = 1 seen along its bisector (the plane of a neighbourhood
        // spanning both faces), the point on one face: h = 1 − |x − 1|, no noise.
        let (xs, ys): (Vec<f64>, Vec<f64>) = (0..60)
            .map(|k| (((k % 10) as f64 - 4.5) * 0.5, ((k / 10) as f64 - 2.5) * 0.5))
            .unzip();
        let h: Vec<f64> = xs.iter().map(|x: &f64| 1.0 - (x - 1.0).abs()).collect();
        let mut keep = vec![true; h.len()];
        assert_eq!(drop_far_sheet(&xs, &ys, &h, 0.3, &mut keep), 0);
        // The same heights as two parallel sheets, 4 σ apart, are split.
        let walls: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 1.0 { 0.0 } else { -1.2 })
            .collect();
        assert_eq!(drop_far_sheet(&xs, &ys, &walls, 0.3, &mut keep), 18);
    }
}
