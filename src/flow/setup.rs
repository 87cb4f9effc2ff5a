//! Once per job, before the iterations ([`setup`]): the k-d trees, σ (`flow::sigma`), the
//! direction each scan's points move, the registration of the scans against each other,
//! their disagreement, the scales of Eqs. 8–9, the fixed neighbour lists and the scans' own
//! triangulations. [`globals`] is the part over the whole job that a tiled job's planning
//! pass keeps; [`target_lists`] builds the lists of any set of target points from it.

use std::time::Instant;

use rayon::prelude::*;

use crate::flow::outcome::{go_on, Observer, PhaseTimings, PipelineError, ScanInput, SigmaMethod};
use crate::flow::registration::{self, RegistrationOptions, RegistrationReport, ScanGeometry};
use crate::flow::sigma::{
    estimate_sigma, extent, ray_residuals, NOISELESS_EXTENT, SIGMA_SAMPLES_PER_SCAN,
};
use crate::flow::unstructured::{is_unstructured, sensor_placed_apart, separates_thin_parts};
use crate::grid::scan_mesh::{Projection, ScanMesh};
use crate::interscan::{self, InterScan};
use crate::neighborhood::{NeighborLists, Scales, ScanIndex};
use crate::noise;
use crate::params::{
    ConsensusHeights, DisagreementScale, FusionMode, Interpolation, MoveDirection, NoiseSigma,
    Params, RegistrationMode, Triangulation, UpdateMode,
};

/// Everything fixed for a job before the iterations: [`Globals`] (σ, scales, the
/// registered points, …), the neighbour lists and the scans' triangulations.
pub(super) struct Setup {
    pub(super) g: Globals,
    pub(super) lists: NeighborLists,
    /// [`Flow::wide`](crate::flow::iterate::Flow::wide).
    pub(super) wide: Option<NeighborLists>,
    /// [`Flow::meshes`](crate::flow::iterate::Flow::meshes).
    pub(super) meshes: Vec<Option<ScanMesh>>,
}

/// What [`setup`] computes over the whole job before the neighbour lists: everything a
/// tile of a tiled job takes from the planning pass ([`plan`](crate::flow::driver::plan)).
pub(super) struct Globals {
    pub(super) sigma: f64,
    pub(super) input_inter_scan: Option<InterScan>,
    pub(super) noiseless: bool,
    pub(super) disagreement: f64,
    pub(super) registration: Option<RegistrationReport>,
    pub(super) sigma_per_scan: Vec<Option<f64>>,
    pub(super) sigma_calibration: Option<f64>,
    pub(super) sigma_slab: Option<noise::SlabSigma>,
    pub(super) sigma_method: Vec<SigmaMethod>,
    pub(super) line_of_sight: Vec<bool>,
    pub(super) scales: Scales,
    pub(super) offsets: Vec<usize>,
    pub(super) target_points: Vec<(u32, u16)>,
    pub(super) all: Vec<[f64; 3]>,
    /// Whether the thin-parts list is built ([`separates_thin_parts`] on the registered
    /// scans).
    pub(super) thin_parts: bool,
    pub(super) timings: PhaseTimings,
}

pub(super) fn setup(
    scans: &[ScanInput<'_>],
    targets: &[usize],
    params: &Params,
    observer: &dyn Observer,
) -> Result<Setup, PipelineError> {
    let (mut g, indexes) = globals(scans, targets, params, observer)?;
    let clock = Instant::now();
    let (lists, wide) = target_lists(&g, &indexes, &g.target_points);
    drop(indexes);
    g.timings.neighbors_s += clock.elapsed().as_secs_f64();
    go_on(observer)?;
    let clock = Instant::now();
    let meshes = scan_meshes(scans, &g.all, &g.offsets, &g.line_of_sight, params);
    g.timings.meshes_s = clock.elapsed().as_secs_f64();
    go_on(observer)?;
    Ok(Setup {
        g,
        lists,
        wide,
        meshes,
    })
}

/// The neighbour lists (and the thin-parts list where it is built) of the target points
/// `rows` (global point index, scan), from the whole job's k-d trees: a point's lists are
/// the same whichever other points are listed with it.
pub(super) fn target_lists(
    g: &Globals,
    indexes: &[ScanIndex],
    rows: &[(u32, u16)],
) -> (NeighborLists, Option<NeighborLists>) {
    let lists = build_lists(
        &g.all,
        indexes,
        &g.offsets,
        rows,
        &g.scales.k_per_scan,
        g.scales.radius,
        usize::MAX,
    );
    let wide = g.thin_parts.then(|| {
        let k: Vec<usize> = g.scales.k_per_scan.iter().map(|k| 4 * k).collect();
        build_lists(
            &g.all,
            indexes,
            &g.offsets,
            rows,
            &k,
            2.0 * g.scales.radius,
            WIDE_AT_MOST,
        )
    });
    (lists, wide)
}

/// [`Globals`] and the job's k-d trees (on the registered points).
pub(super) fn globals(
    scans: &[ScanInput<'_>],
    targets: &[usize],
    params: &Params,
    observer: &dyn Observer,
) -> Result<(Globals, Vec<ScanIndex>), PipelineError> {
    if targets.is_empty() || targets.iter().any(|&t| t >= scans.len()) {
        return Err(PipelineError::NoTargets);
    }
    let k_min = params.neighbors.k_min;
    for s in scans {
        if s.points.len() < k_min {
            return Err(PipelineError::ScanTooSmall {
                scan: s.name.to_string(),
                points: s.points.len(),
                k_min,
            });
        }
    }
    let mut timings = PhaseTimings::default();

    observer.phase("building k-d trees");
    let clock = Instant::now();
    let indexes = build_indexes(scans)?;
    timings.trees_s = clock.elapsed().as_secs_f64();
    go_on(observer)?;

    let clock = Instant::now();
    let (sigma, sigma_per_scan, single_view, sigma_calibration, sigma_slab) =
        match params.noise_sigma {
            NoiseSigma::Given(s) => (s, vec![None; scans.len()], None, None, None),
            NoiseSigma::Auto => {
                observer.phase("estimating noise");
                let e = estimate_sigma(scans, &indexes, k_min)?;
                (
                    e.sigma,
                    e.per_scan,
                    Some(e.single_view),
                    e.calibration,
                    e.slab,
                )
            }
        };
    // With σ given, the slab step still needs the moments' verdict.
    let sigma_slab = sigma_slab.or_else(|| {
        (params.neighbors.slabs && is_unstructured(scans) && separates_thin_parts(scans, params))
            .then(|| {
                let sample: Vec<usize> =
                    noise::sample_indices(scans[0].points.len(), SIGMA_SAMPLES_PER_SCAN).collect();
                noise::cloud_slab_sigma(&indexes[0], scans[0].points, &sample, sigma)
            })
            .flatten()
    });
    // Noiseless input (a CAD model's exact vertices): σ auto below a millionth of the job's
    // extent (float rounding is 6e-8 of it) is no noise the data can show; the points pass
    // through unchanged, with normals (`DenoiseReport::noiseless`).
    let noiseless =
        matches!(params.noise_sigma, NoiseSigma::Auto) && sigma <= NOISELESS_EXTENT * extent(scans);
    // The single-view test comes with the σ estimate; with σ given it is run only where
    // `auto` needs it.
    let line_of_sight: Vec<bool> = scans
        .iter()
        .enumerate()
        .map(|(c, s)| match params.flow.direction {
            MoveDirection::Normal => false,
            MoveDirection::LineOfSight => true,
            MoveDirection::Auto => {
                sensor_placed_apart(s.sensor, s.points)
                    && single_view
                        .as_ref()
                        .map_or_else(|| noise::single_view(&ray_residuals(s)), |v| v[c])
            }
        })
        .collect();
    let sigma_method = single_view.as_ref().map_or_else(Vec::new, |v| {
        v.iter()
            .map(|&single| {
                if single {
                    SigmaMethod::Rays
                } else {
                    SigmaMethod::Normals
                }
            })
            .collect()
    });
    timings.sigma_s = clock.elapsed().as_secs_f64();

    // Refinement of the scans against each other: the rest of the job sees the corrected
    // points (the trees are rebuilt on them).
    let clock = Instant::now();
    // `auto` is part of denoising: with `iterations: 0` (normals only) the points stay as
    // read; an explicit `rigid`/`warp` still refines them (a registration-only run).
    let register = match params.registration {
        RegistrationMode::Off => false,
        RegistrationMode::Auto => params.flow.iterations > 0 && !noiseless,
        _ => !noiseless,
    };
    let (registered, registration) = if register && scans.len() > 1 {
        observer.phase("registering the scans against each other");
        let geometry: Vec<ScanGeometry> = scans
            .iter()
            .zip(&line_of_sight)
            .map(|(s, &los)| ScanGeometry {
                points: s.points,
                sensor: s.sensor,
                rotation: s.rotation,
                perspective: los,
            })
            .collect();
        let (points, report) = registration::register(
            &geometry,
            params.registration,
            &RegistrationOptions::default(),
        );
        (Some(points), Some(report))
    } else {
        (None, None)
    };
    let registered_inputs: Vec<ScanInput<'_>>;
    let mut indexes = indexes;
    let scans: &[ScanInput<'_>] = match &registered {
        Some(points) => {
            registered_inputs = scans
                .iter()
                .zip(points)
                .map(|(s, p)| ScanInput { points: p, ..*s })
                .collect();
            go_on(observer)?;
            indexes = build_indexes(&registered_inputs)?;
            &registered_inputs
        }
        None => scans,
    };
    timings.registration_s = clock.elapsed().as_secs_f64();
    go_on(observer)?;

    let quadric_consensus = params.flow.update == UpdateMode::Consensus
        && params.flow.consensus_heights == ConsensusHeights::Quadric;
    let (disagreement, measured) = match (params.fusion.mode, params.fusion.scale) {
        (FusionMode::Guarded, _) => (0.0, None),
        (FusionMode::Robust, DisagreementScale::Given(d)) => (d, None),
        (FusionMode::Robust, DisagreementScale::Auto) if quadric_consensus && scans.len() > 1 => {
            observer.phase("measuring inter-scan disagreement");
            let (d, r) = measure_disagreement(scans);
            (d, Some(r))
        }
        (FusionMode::Robust, DisagreementScale::Auto) => (0.0, None),
    };
    // Measured on the input itself unless a registration moved the points.
    let input_inter_scan = measured.filter(|_| !registration.as_ref().is_some_and(|r| r.applied));
    go_on(observer)?;

    observer.phase("neighbourhood scales");
    let clock = Instant::now();
    let scales = compute_scales(scans, &indexes, params, sigma);
    timings.scales_s = clock.elapsed().as_secs_f64();

    observer.phase("neighbour lists");
    let clock = Instant::now();
    let offsets: Vec<usize> = scans
        .iter()
        .scan(0, |acc, s| {
            let o = *acc;
            *acc += s.points.len();
            Some(o)
        })
        .collect();
    let target_points: Vec<(u32, u16)> = targets
        .iter()
        .flat_map(|&c| {
            let base = offsets[c];
            (0..scans[c].points.len()).map(move |j| ((base + j) as u32, c as u16))
        })
        .collect();
    let all: Vec<[f64; 3]> = scans
        .iter()
        .flat_map(|s| s.points.iter().copied())
        .collect();
    go_on(observer)?;
    // The clock of the lists started above: `setup` adds their build to it.
    timings.neighbors_s = clock.elapsed().as_secs_f64();
    let thin_parts = separates_thin_parts(scans, params);
    Ok((
        Globals {
            sigma,
            input_inter_scan,
            noiseless,
            disagreement,
            registration,
            sigma_per_scan,
            sigma_calibration,
            sigma_slab,
            sigma_method,
            line_of_sight,
            scales,
            offsets,
            target_points,
            all,
            thin_parts,
            timings,
        },
        indexes,
    ))
}

/// Each scan's own triangulation where `grid.triangulation` resolves to `scan` (in its
/// sensor's image plane: perspective from its sensor where the flow moves it along its
/// lines of sight, else parallel along its frame's z axis, so that a scan without a
/// usable sensor position is triangulated the same wherever its frame's origin lies), one scan at a time (the build's transient memory is
/// then the largest scan's, `resources::MESH_BUILD_BYTES_PER_POINT`); empty for `point`.
pub(super) fn scan_meshes(
    scans: &[ScanInput<'_>],
    all: &[[f64; 3]],
    offsets: &[usize],
    line_of_sight: &[bool],
    params: &Params,
) -> Vec<Option<ScanMesh>> {
    let wanted = params.grid.interpolation == Interpolation::Linear
        && match params.grid.triangulation {
            Triangulation::Scan => true,
            Triangulation::Point => false,
            Triangulation::Auto => !is_unstructured(scans),
        };
    if !wanted {
        return Vec::new();
    }
    scans
        .iter()
        .zip(offsets)
        .zip(line_of_sight)
        .map(|((s, &base), &along_rays)| {
            let points = &all[base..base + s.points.len()];
            let projection = if along_rays {
                Projection::Perspective { sensor: s.sensor }
            } else {
                Projection::Parallel {
                    axis: [0, 1, 2].map(|r| s.rotation[r][2]),
                }
            };
            ScanMesh::build(points, u32::try_from(base).ok()?, projection)
        })
        .collect()
}

/// One k-d tree per scan, in parallel.
fn build_indexes(scans: &[ScanInput<'_>]) -> Result<Vec<ScanIndex>, PipelineError> {
    scans
        .par_iter()
        .map(|s| {
            ScanIndex::build(s.points).map_err(|source| PipelineError::Index {
                scan: s.name.to_string(),
                source,
            })
        })
        .collect()
}

/// The scans' disagreement where they overlap: the median over ordered scan pairs of the
/// median distance from one scan's points to the other's local plane
/// ([`crate::interscan`]); 0 when no pair overlaps. The median over pairs, so that one scan
/// far off the others (a few of the pairs) does not set the scale that refuses it.
/// Returns it with the measurement it comes from.
fn measure_disagreement(scans: &[ScanInput<'_>]) -> (f64, InterScan) {
    let points: Vec<&[[f64; 3]]> = scans.iter().map(|s| s.points).collect();
    let r = interscan::inter_scan_residual(&points);
    let mut medians: Vec<f64> = r.pairs.iter().filter_map(|p| p.median).collect();
    let d = if medians.is_empty() {
        0.0
    } else {
        interscan::median(&mut medians)
    };
    (d, r)
}

/// Most entries per point and scan of the thin-parts list
/// ([`Flow::wide`](crate::flow::iterate::Flow::wide)): its `4 k_c` nearest within 2R thinned
/// to every s-th by distance, so a dense cloud's list keeps its extent (what its plane
/// needs) at 4 k_min entries.
const WIDE_AT_MOST: usize = 64;

/// `r_kmin` per scan (the mean distance to the `k_min`-th neighbour) and from it the
/// scales of Eqs. 8–9 ([`Scales::from_kth_distances`]).
fn compute_scales(
    scans: &[ScanInput<'_>],
    indexes: &[ScanIndex],
    params: &Params,
    sigma: f64,
) -> Scales {
    let n = &params.neighbors;
    let mut sums = Vec::with_capacity(scans.len());
    let mut counts = Vec::with_capacity(scans.len());
    for (s, index) in scans.iter().zip(indexes) {
        let d: Vec<f64> = s
            .points
            .par_iter()
            .map(|p| index.kth_distance(p, n.k_min))
            .collect();
        sums.push(d.iter().sum::<f64>());
        counts.push(d.len());
    }
    Scales::from_kth_distances(&sums, &counts, sigma, n.k_min, n.k_max, n.radius_sigmas)
}

/// Target points per parallel work unit.
pub(super) const CHUNK: usize = 2048;

/// The neighbour lists of `target_points` (global point index, scan): per point and scan
/// its `k_per_scan[c]` nearest within `radius`, thinned to at most `at_most` (every s-th
/// by distance), as global point indices.
fn build_lists(
    all: &[[f64; 3]],
    indexes: &[ScanIndex],
    offsets: &[usize],
    target_points: &[(u32, u16)],
    k_per_scan: &[usize],
    radius: f64,
    at_most: usize,
) -> NeighborLists {
    let scans = indexes.len();
    let chunks: Vec<NeighborLists> = target_points
        .par_chunks(CHUNK)
        .map(|chunk| {
            let mut lists = NeighborLists::new(scans);
            let mut per_scan: Vec<Vec<u32>> = vec![Vec::new(); scans];
            for &(g, _) in chunk {
                let p = &all[g as usize];
                for (c, index) in indexes.iter().enumerate() {
                    let out = &mut per_scan[c];
                    out.clear();
                    index.nearest_within(p, k_per_scan[c], radius, out);
                    // Every s-th by distance: fewer entries, the same extent.
                    let stride = out.len().div_ceil(at_most.max(1)).max(1);
                    if stride > 1 {
                        let kept = out.len().div_ceil(stride);
                        for i in 0..kept {
                            out[i] = out[i * stride];
                        }
                        out.truncate(kept);
                    }
                    for j in out.iter_mut() {
                        *j += offsets[c] as u32;
                    }
                }
                lists.push_point(per_scan.iter().map(|v| v.as_slice()));
            }
            lists
        })
        .collect();
    let mut lists = NeighborLists::new(scans);
    for c in &chunks {
        lists.append(c);
    }
    lists
}
