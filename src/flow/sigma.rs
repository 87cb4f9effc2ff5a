//! `noise_sigma: auto` over a job (`docs/sigma.md`): per scan, depth residuals along its
//! rays where it passes the single-view test, else residuals along local PCA normals (an
//! unstructured cloud's calibrated, or its slab moments' where they apply), pooled into the
//! job's σ; and the test that calls a σ that small no noise.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::flow::outcome::{PipelineError, ScanInput};
use crate::flow::unstructured::{bounding_box, is_unstructured};
use crate::neighborhood::ScanIndex;
use crate::noise;

/// σ auto at or below this fraction of the job's extent counts as no noise.
pub(super) const NOISELESS_EXTENT: f64 = 1e-6;

/// The diagonal of the axis-aligned bounding box of all scans' points.
pub(super) fn extent(scans: &[ScanInput<'_>]) -> f64 {
    let (lo, hi) = bounding_box(scans.iter().flat_map(|s| s.points));
    Vector3::from([0, 1, 2].map(|a| (hi[a] - lo[a]).max(0.0))).norm()
}

/// Points sampled per scan for the σ estimate.
pub(super) const SIGMA_SAMPLES_PER_SCAN: usize = 20_000;

/// Depth residuals of a strided sample of the scan in its ray space (see `noise`).
pub(super) fn ray_residuals(s: &ScanInput<'_>) -> Vec<noise::RayResidual> {
    let sample: Vec<usize> =
        noise::sample_indices(s.points.len(), SIGMA_SAMPLES_PER_SCAN).collect();
    match noise::RayView::new(s.points, s.sensor) {
        Ok(view) => sample
            .par_iter()
            .map_init(noise::ResidualScratch::default, |scratch, &i| {
                view.residual(i, noise::RAY_NEIGHBORS, scratch)
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// What `noise_sigma: auto` measured.
pub(super) struct SigmaEstimate {
    /// σ pooled over the scans.
    pub(super) sigma: f64,
    /// Per scan, `None` where it gave no residuals.
    pub(super) per_scan: Vec<Option<f64>>,
    /// Per scan, whether it passed the single-view test.
    pub(super) single_view: Vec<bool>,
    /// An unstructured cloud's calibration factor ([`noise::cloud_calibration`]).
    pub(super) calibration: Option<f64>,
    /// An unstructured cloud's two-sheet moments ([`noise::cloud_slab_sigma`]).
    pub(super) slab: Option<noise::SlabSigma>,
}

/// σ pooled and per scan, per scan whether it passed the single-view test, and an
/// unstructured cloud's calibration.
pub(super) fn estimate_sigma(
    scans: &[ScanInput<'_>],
    indexes: &[ScanIndex],
    k_min: usize,
) -> Result<SigmaEstimate, PipelineError> {
    let k = noise::residual_neighbors(k_min);
    let mut pooled = Vec::new();
    let mut per_scan = Vec::with_capacity(scans.len());
    let mut single = Vec::with_capacity(scans.len());
    let unstructured = is_unstructured(scans);
    let mut calibration = None;
    let mut slab = None;
    for (s, index) in scans.iter().zip(indexes) {
        let sample: Vec<usize> =
            noise::sample_indices(s.points.len(), SIGMA_SAMPLES_PER_SCAN).collect();
        // An unstructured cloud has no ray space: its "sensor" (the origin of an identity
        // pose) may sit inside the object, where every direction meets one surface and the
        // single-view test passes on rays that graze thin parts.
        let residuals = if unstructured {
            Vec::new()
        } else {
            ray_residuals(s)
        };
        let single_view = !unstructured && noise::single_view(&residuals);
        single.push(single_view);
        let mut kept = if unstructured {
            match noise::cloud_sample_residuals(index, s.points, &sample) {
                Some((mut residuals, common)) => {
                    let estimate = noise::sigma_of(&mut residuals.clone()).unwrap_or(0.0);
                    calibration = noise::cloud_calibration(index, s.points, estimate, common);
                    let sheet_plane = estimate / calibration.unwrap_or(1.0);
                    slab = noise::cloud_slab_sigma(index, s.points, &sample, sheet_plane);
                    // Slabs too thin to split: the sheet plane measured the slab, the
                    // pooled moments the noise. Rescaled, the residuals keep pooling.
                    let factor = match slab {
                        Some(m) if m.applies() && estimate > 0.0 => m.sigma / estimate,
                        _ => 1.0 / calibration.unwrap_or(1.0),
                    };
                    for r in &mut residuals {
                        *r *= factor;
                    }
                    residuals
                }
                None => normal_residuals(s, index, &sample, k),
            }
        } else if !single_view {
            // No usable ray space (a merged cloud, a wrong sensor position): residuals
            // along the PCA normal, leverage-corrected.
            normal_residuals(s, index, &sample, k)
        } else {
            noise::kept_residuals(&residuals)
        };
        pooled.extend_from_slice(&kept);
        per_scan.push(noise::sigma_of(&mut kept));
    }
    let sigma = noise::sigma_of(&mut pooled)
        .filter(|s| *s >= 0.0 && s.is_finite())
        .ok_or(PipelineError::SigmaEstimate)?;
    Ok(SigmaEstimate {
        sigma,
        per_scan,
        single_view: single,
        calibration,
        slab,
    })
}

/// [`noise::normal_residual`]s of the `sample` points with `k` neighbours,
/// leverage-corrected ([`noise::normal_scale`]).
fn normal_residuals(s: &ScanInput<'_>, index: &ScanIndex, sample: &[usize], k: usize) -> Vec<f64> {
    let scale = noise::normal_scale(k);
    sample
        .par_iter()
        .map_init(noise::ResidualScratch::default, |scratch, &i| {
            noise::normal_residual(index, s.points, i, k, scratch).map(|r| r * scale)
        })
        .collect::<Vec<_>>()
        .into_iter()
        .flatten()
        .collect()
}
