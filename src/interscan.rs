//! Inter-scan agreement: how far the registered scans of one object lie from each other
//! where they overlap, in world units.
//!
//! Real scan sets come without ground truth. What a lab can always measure is whether
//! the scans agree where they see the same surface: noise, misregistration and scanner
//! artefacts all show up as one scan lying off the surface that another one sees, and a
//! denoiser that works lowers the number. Definition (docs/metrics.md, "Inter-scan
//! residual"):
//!
//! - *sample spacing* of scan b, `s_b`: the mean distance from a point of b to its
//!   nearest other point of b, over up to [`InterScanOptions::spacing_samples`] points
//!   of b taken at an even stride;
//! - for an ordered pair (a, b), a ≠ b: up to [`InterScanOptions::samples`] points q of a
//!   at an even stride (`⌊i·n/m⌋`, i = 0 … m − 1); q is *covered* by b when the nearest
//!   point of b is within [`InterScanOptions::coverage_spacings`] × `s_b`; its residual
//!   is the distance from q to the PCA plane (centroid, smallest-eigenvalue axis of the
//!   covariance) of its [`InterScanOptions::neighbours`] nearest points of b;
//! - the pair's residual is the median over its covered samples, counted only when there
//!   are at least [`InterScanOptions::min_covered`] of them (fewer: the scans do not
//!   overlap enough to say anything);
//! - `overall`: the mean of the counted pairs' medians; `per_scan[s]`: the mean of the
//!   medians of the counted pairs that `s` takes part in, as a or as b.
//!
//! A covered sample whose neighbours do not span a plane (all on one line, or
//! coincident) has no residual and is not counted as covered. Points with a NaN or
//! infinite coordinate are left out of everything.
//!
//! The measure is symmetric in spirit but not in value (the pair (a, b) samples a and
//! fits planes to b), so both orders are computed. Pure computation: no I/O, no printing.
//! Every per-sample query runs in parallel (rayon) into an order-preserving `Vec`; the
//! medians and means are taken sequentially in pair order, so the result is bit-identical
//! for any thread count.

use std::borrow::Cow;

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

use crate::neighborhood::ScanIndex;
use crate::normals::CovarianceAccumulator;

/// The measure's settings; the defaults are the definition used in the run report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InterScanOptions {
    /// Points of a sampled per ordered pair (all of them when a has fewer).
    pub samples: usize,
    /// Points of b whose PCA plane a sample is measured against.
    pub neighbours: usize,
    /// A sample is covered by b when b's nearest point is within this many times b's
    /// sample spacing.
    pub coverage_spacings: f64,
    /// Points of b (evenly strided) whose nearest-other-point distances are averaged into
    /// b's sample spacing.
    pub spacing_samples: usize,
    /// Covered samples a pair needs to be counted.
    pub min_covered: usize,
}

impl Default for InterScanOptions {
    fn default() -> Self {
        InterScanOptions {
            samples: 3000,
            neighbours: 10,
            coverage_spacings: 4.0,
            spacing_samples: 3000,
            min_covered: 50,
        }
    }
}

/// One ordered pair: samples of scan `a` against the planes of scan `b`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairResidual {
    /// The sampled scan (index into the input).
    pub a: usize,
    /// The scan whose local planes the samples are measured against.
    pub b: usize,
    /// Points of a sampled.
    pub samples: usize,
    /// Samples covered by b (with a residual).
    pub covered: usize,
    /// Median residual over the covered samples, world units; `None` when fewer than
    /// `min_covered` samples are covered (the pair is not counted).
    pub median: Option<f64>,
}

/// The inter-scan residual of a scan set (world units).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InterScan {
    /// Mean of the counted pairs' medians; `None` when no pair is counted.
    pub overall: Option<f64>,
    /// Per scan: mean of the medians of the counted pairs it takes part in (as a or b).
    pub per_scan: Vec<Option<f64>>,
    /// Per scan: its sample spacing `s_b`; `None` for a scan with fewer than two points.
    pub spacing: Vec<Option<f64>>,
    /// Every ordered pair (a, b), a ≠ b, in the order (0, 1), (0, 2), …, (1, 0), …
    pub pairs: Vec<PairResidual>,
    /// Pairs counted (with a median).
    pub pairs_counted: usize,
    /// The settings used.
    pub options: InterScanOptions,
}

/// [`inter_scan_residual_with`] with the default settings.
pub fn inter_scan_residual(scans: &[&[[f64; 3]]]) -> InterScan {
    inter_scan_residual_with(scans, &InterScanOptions::default())
}

/// One scan's finite points, their k-d tree, bounding box and sample spacing.
struct Indexed<'a> {
    points: Cow<'a, [[f64; 3]]>,
    index: Option<ScanIndex>,
    lo: [f64; 3],
    hi: [f64; 3],
    spacing: Option<f64>,
}

impl Indexed<'_> {
    /// Whether `q` lies within `r` of the bounding box (else no point is within `r`).
    fn near_box(&self, q: &[f64; 3], r: f64) -> bool {
        (0..3).all(|k| q[k] >= self.lo[k] - r && q[k] <= self.hi[k] + r)
    }

    /// Whether the bounding boxes come within `r` of each other.
    fn boxes_within(&self, other: &Indexed<'_>, r: f64) -> bool {
        (0..3).all(|k| self.lo[k] <= other.hi[k] + r && other.lo[k] <= self.hi[k] + r)
    }
}

/// The inter-scan residual of `scans` (each a scan's points in one common frame).
pub fn inter_scan_residual_with(scans: &[&[[f64; 3]]], opts: &InterScanOptions) -> InterScan {
    let indexed: Vec<Indexed<'_>> = scans
        .par_iter()
        .map(|pts| {
            let points: Cow<'_, [[f64; 3]]> = if pts.iter().flatten().all(|v| v.is_finite()) {
                Cow::Borrowed(pts)
            } else {
                Cow::Owned(
                    pts.iter()
                        .filter(|p| p.iter().all(|v| v.is_finite()))
                        .copied()
                        .collect(),
                )
            };
            let index = ScanIndex::build(&points).ok();
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for p in points.iter() {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
            let spacing = index
                .as_ref()
                .and_then(|t| sample_spacing(&points, t, opts.spacing_samples));
            Indexed {
                points,
                index,
                lo,
                hi,
                spacing,
            }
        })
        .collect();

    let n = scans.len();
    let pairs: Vec<PairResidual> = (0..n)
        .flat_map(|a| (0..n).filter(move |&b| b != a).map(move |b| (a, b)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(a, b)| pair_residual(a, b, &indexed[a], &indexed[b], opts))
        .collect();

    let medians = |keep: &dyn Fn(&PairResidual) -> bool| -> Option<f64> {
        let (sum, count) = pairs
            .iter()
            .filter(|p| keep(p))
            .filter_map(|p| p.median)
            .fold((0.0, 0usize), |(s, c), m| (s + m, c + 1));
        (count > 0).then(|| sum / count as f64)
    };
    InterScan {
        overall: medians(&|_| true),
        per_scan: (0..n).map(|s| medians(&|p| p.a == s || p.b == s)).collect(),
        spacing: indexed.iter().map(|s| s.spacing).collect(),
        pairs_counted: pairs.iter().filter(|p| p.median.is_some()).count(),
        pairs,
        options: *opts,
    }
}

/// Indices `⌊i·n/m⌋`, i = 0 … m − 1, with `m = min(n, max)`: every point when there are
/// at most `max`, else `max` points evenly spread over the scan's order.
fn strided(n: usize, max: usize) -> Vec<usize> {
    let m = n.min(max);
    (0..m)
        .map(|i| (i as u128 * n as u128 / m as u128) as usize)
        .collect()
}

/// Mean distance from a strided sample of points to their nearest other point;
/// `None` with fewer than two points.
fn sample_spacing(points: &[[f64; 3]], index: &ScanIndex, max: usize) -> Option<f64> {
    if points.len() < 2 || max == 0 {
        return None;
    }
    let d: Vec<f64> = strided(points.len(), max)
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(2),
            |buf, i| {
                buf.clear();
                index.nearest(&points[i], 2, buf);
                buf.get(1).map_or(0.0, |r| r.1.sqrt())
            },
        )
        .collect();
    Some(d.iter().sum::<f64>() / d.len() as f64)
}

fn pair_residual(
    a: usize,
    b: usize,
    from: &Indexed<'_>,
    to: &Indexed<'_>,
    opts: &InterScanOptions,
) -> PairResidual {
    let samples = strided(from.points.len(), opts.samples);
    let mut result = PairResidual {
        a,
        b,
        samples: samples.len(),
        covered: 0,
        median: None,
    };
    let (Some(index), Some(spacing)) = (&to.index, to.spacing) else {
        return result;
    };
    let radius = opts.coverage_spacings * spacing;
    // Exact shortcuts: a sample farther than `radius` from b's bounding box cannot be
    // covered, so neither a pair whose boxes are that far apart nor such a sample needs a
    // query (scan sets around an object have many pairs that do not overlap).
    if !from.boxes_within(to, radius) {
        return result;
    }
    let bp = &to.points;
    let mut residuals: Vec<f64> = samples
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(opts.neighbours),
            |buf, i| {
                let q = from.points[i];
                if !to.near_box(&q, radius) {
                    return None;
                }
                buf.clear();
                index.nearest(&q, opts.neighbours, buf);
                let &(_, nearest_sq) = buf.first()?;
                if nearest_sq.sqrt() > radius {
                    return None;
                }
                let qv = Vector3::from(q);
                let mut cov = CovarianceAccumulator::new(qv);
                for &(j, _) in buf.iter() {
                    cov.add(&Vector3::from(bp[j as usize]));
                }
                let plane = cov.pca_normal(&Vector3::z())?;
                Some((qv - cov.centroid()).dot(&plane.normal).abs())
            },
        )
        .flatten()
        .collect();
    result.covered = residuals.len();
    if result.covered >= opts.min_covered.max(1) {
        result.median = Some(median(&mut residuals));
    }
    result
}

/// Median of a non-empty list (the mean of the two middle values for an even count).
pub(crate) fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::Rng;

    /// A jittered grid on the plane z = `z` over [x0, x0 + size]², spacing `h`, with
    /// Gaussian noise `sigma` along z.
    fn plane(x0: f64, size: f64, h: f64, z: f64, sigma: f64, rng: &mut Rng) -> Vec<[f64; 3]> {
        let n = (size / h) as usize;
        let mut out = Vec::with_capacity(n * n);
        for i in 0..n {
            for j in 0..n {
                let x = x0 + (i as f64 + 0.3 * rng.uniform()) * h;
                let y = (j as f64 + 0.3 * rng.uniform()) * h;
                out.push([x, y, z + sigma * rng.normal()]);
            }
        }
        out
    }

    #[test]
    fn identical_noiseless_planes_agree() {
        let mut rng = Rng::new(1);
        let p = plane(0.0, 1.0, 0.01, 0.0, 0.0, &mut rng);
        let r = inter_scan_residual(&[&p, &p]);
        assert_eq!(r.pairs.len(), 2);
        assert_eq!(r.pairs_counted, 2);
        assert!(r.overall.unwrap() < 1e-12, "{r:?}");
        assert_eq!(r.pairs[0].samples, 3000);
        assert_eq!(r.pairs[0].covered, 3000);
        let s = r.spacing[0].unwrap();
        assert!(s > 0.005 && s < 0.01, "spacing {s}");
    }

    #[test]
    fn parallel_planes_offset_by_d_give_d() {
        let mut rng = Rng::new(2);
        let h = 0.01;
        let a = plane(0.0, 1.0, h, 0.0, 0.0, &mut rng);
        // Offset well inside the coverage radius (4 spacings ≈ 3 h).
        let d = 0.7 * h;
        let b = plane(0.0, 1.0, h, d, 0.0, &mut rng);
        let r = inter_scan_residual(&[&a, &b]);
        let overall = r.overall.unwrap();
        assert!((overall - d).abs() < 0.02 * d, "{overall} vs {d}");
        for p in &r.pairs {
            assert!((p.median.unwrap() - d).abs() < 1e-9, "{p:?}");
        }
        assert_eq!(r.per_scan, vec![r.overall, r.overall]);
    }

    #[test]
    fn a_pair_without_overlap_is_not_counted() {
        let mut rng = Rng::new(3);
        let a = plane(0.0, 1.0, 0.01, 0.0, 0.0, &mut rng);
        let b = plane(0.2, 1.0, 0.01, 0.002, 0.0, &mut rng);
        // Far away from both: covers nothing.
        let c = plane(5.0, 1.0, 0.01, 0.0, 0.0, &mut rng);
        // Overlaps a only along a sliver of its last columns: fewer than 50 of its
        // 3000 samples are covered.
        let e = plane(1.01, 0.5, 0.01, 0.0, 0.0, &mut rng);
        let r = inter_scan_residual(&[&a, &b, &c, &e]);
        assert_eq!(r.pairs.len(), 12);
        let pair = |x, y| r.pairs.iter().find(|p| p.a == x && p.b == y).unwrap();
        for (x, y) in [(0, 1), (1, 0)] {
            let m = pair(x, y).median.unwrap();
            assert!((m - 0.002).abs() < 1e-9, "{:?}", pair(x, y));
        }
        for other in [0, 1, 3] {
            assert_eq!(pair(2, other).covered, 0);
            assert_eq!(pair(other, 2).median, None);
        }
        assert!(
            pair(0, 3).covered > 0 && pair(0, 3).covered < 50,
            "{:?}",
            pair(0, 3)
        );
        assert_eq!(pair(0, 3).median, None);
        assert_eq!(r.per_scan[2], None);
        // The overall is the mean over the counted pairs only.
        let counted: Vec<f64> = r.pairs.iter().filter_map(|p| p.median).collect();
        assert_eq!(r.pairs_counted, counted.len());
        assert!(counted.len() < 12);
        let mean = counted.iter().sum::<f64>() / counted.len() as f64;
        assert_eq!(r.overall, Some(mean));
    }

    /// Both scans carry Gaussian noise σ along the normal. A sample's own error is σ and
    /// the plane of 10 noisy points adds about σ/√10 at their centroid, so the residual is
    /// roughly N(0, 1.1·σ²) and its median (0.6745 × its σ) about 0.71 σ; the fitted plane
    /// leans towards its own noise, which lowers that a little. Measured: 0.687 σ
    /// (σ = 0.2 × spacing, seed 4); the band allows 0.60–0.85.
    #[test]
    fn noise_on_both_scans_gives_about_0_7_sigma() {
        let mut rng = Rng::new(4);
        let h = 0.01;
        let sigma = 0.2 * h;
        let a = plane(0.0, 1.0, h, 0.0, sigma, &mut rng);
        let b = plane(0.0, 1.0, h, 0.0, sigma, &mut rng);
        let r = inter_scan_residual(&[&a, &b]);
        let factor = r.overall.unwrap() / sigma;
        eprintln!("noise on both scans: residual {factor:.3} σ");
        assert!(factor > 0.60 && factor < 0.85, "{factor}");
    }

    #[test]
    fn result_is_bit_identical_for_any_thread_count() {
        let mut rng = Rng::new(5);
        let scans: Vec<Vec<[f64; 3]>> = (0..4)
            .map(|k| plane(0.1 * k as f64, 1.0, 0.01, 0.0, 0.002, &mut rng))
            .collect();
        let refs: Vec<&[[f64; 3]]> = scans.iter().map(|s| s.as_slice()).collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| inter_scan_residual(&refs))
        };
        let one = run(1);
        assert_eq!(one.pairs_counted, 12);
        for threads in [2, 3, 7] {
            let other = run(threads);
            let bits = |r: &InterScan| -> Vec<Option<u64>> {
                r.pairs
                    .iter()
                    .map(|p| p.median.map(f64::to_bits))
                    .chain(r.per_scan.iter().map(|m| m.map(f64::to_bits)))
                    .chain([r.overall.map(f64::to_bits)])
                    .collect()
            };
            assert_eq!(bits(&one), bits(&other), "{threads} threads");
            assert_eq!(one, other);
        }
    }

    #[test]
    fn small_and_odd_inputs() {
        assert_eq!(strided(5, 3), vec![0, 1, 3]);
        assert_eq!(strided(2, 3000), vec![0, 1]);
        assert!(strided(0, 3000).is_empty());
        let r = inter_scan_residual(&[]);
        assert_eq!(r.overall, None);
        assert!(r.pairs.is_empty());
        let one = [[0.0, 0.0, 0.0]];
        let bad = [[f64::NAN, 0.0, 0.0]];
        let r = inter_scan_residual(&[&one, &bad, &[]]);
        assert_eq!(r.pairs.len(), 6);
        assert_eq!(r.overall, None);
        assert_eq!(r.spacing, vec![None, None, None]);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
