//! The denoising driver: once per job the noise level, the k-d trees, the
//! scales of Eqs. 8–9 and the fixed neighbour lists; then synchronous (Jacobi)
//! iterations of the n-channel patch-space Beltrami flow, in parallel.
//!
//! Every iteration reads the positions of iteration t and writes iteration
//! t + 1 into a separate buffer, and every per-point computation is a pure
//! function of those positions, so the result is bit-identical whatever the
//! number of threads. This module does no I/O; callers see progress through
//! an [`Observer`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

use crate::beltrami::{Block, Channel, Metric};
use crate::flow::outcome::go_on;
pub use crate::flow::outcome::{
    DenoiseReport, IterationStats, Observer, Outcome, PhaseTimings, PipelineError, PointState,
    ScanInput, SigmaMethod, Silent, StatSums, Status, IDENTITY_ROTATION,
};
use crate::flow::setup::{globals, scan_meshes, setup, target_lists, Globals, Setup, CHUNK};
use crate::flow::unstructured::{is_unstructured, separates_thin_parts};
use crate::flow::{face_normals, fusion, scale, sheet, slab};
use crate::frame::LocalFrame;
use crate::grid::delaunay::LinearInterpolator;
use crate::grid::scan_mesh::{self, ScanMesh};
use crate::grid::splat::splat_block;
use crate::neighborhood::{NeighborLists, Scales, ScanIndex};
use crate::noise;
use crate::normals::{
    point_seed, robust_normal, CovarianceAccumulator, NormalEstimate, RobustScratch,
    UNSTABLE_PLANARITY,
};
use crate::params::{
    AdaptiveRadius, ConsensusHeights, CreaseSharpen, CreaseSnap, FusionMode, Interpolation,
    NoiseSigma, NormalMethod, OwnHeight, Params, UpdateMode,
};
use crate::quadric;
use crate::synthetic::Rng;

/// `old` moved `step` of the way to `new` (exactly `new` for a whole step).
fn stepped(old: [f64; 3], new: [f64; 3], step: f64) -> [f64; 3] {
    if step == 1.0 {
        return new;
    }
    [
        old[0] + step * (new[0] - old[0]),
        old[1] + step * (new[1] - old[1]),
        old[2] + step * (new[2] - old[2]),
    ]
}

/// Denoises the `targets` (indices into `scans`) with every scan as a channel.
pub fn denoise(
    scans: &[ScanInput<'_>],
    targets: &[usize],
    params: &Params,
    observer: &dyn Observer,
) -> Result<Outcome, PipelineError> {
    let Setup {
        g:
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
                thin_parts: _,
                mut timings,
            },
        lists,
        wide,
        meshes,
    } = setup(scans, targets, params, observer)?;

    observer.phase("iterating");
    let clock = Instant::now();
    // Noiseless: one frame pass for the normals, no move.
    let mut flow_params = *params;
    if noiseless {
        flow_params.flow.iterations = 0;
    }
    let mut flow = Flow::new(
        scans,
        &flow_params,
        &scales,
        sigma,
        &sigma_per_scan,
        &line_of_sight,
        disagreement,
    );
    flow.slabs = params.neighbors.slabs
        && wide.is_some()
        && sigma_slab.as_ref().is_some_and(slab::shows_faces);
    flow.wide = wide;
    flow.meshes = meshes;
    let run = flow.run(all, &target_points, &lists, None, observer);
    if run.cancelled {
        return Err(PipelineError::Cancelled);
    }
    let flow_weights = flow.weights.clone();
    let fusion_scale = flow.fusion_scale;
    timings.iterations_s = clock.elapsed().as_secs_f64();

    let (positions, normals, unstable, last) = per_target_scan(
        scans,
        targets,
        &offsets,
        &run.positions,
        &run.normals,
        &run.planarity,
        &run.last,
    );
    let unstable_normals = unstable.iter().flatten().filter(|&&u| u).count();
    Ok(Outcome {
        positions,
        normals,
        unstable,
        last,
        report: DenoiseReport {
            sigma,
            sigma_estimated: matches!(params.noise_sigma, NoiseSigma::Auto),
            noiseless,
            disagreement,
            fusion_scale,
            registration,
            input_inter_scan,
            weights: flow_weights,
            line_of_sight,
            unstructured: is_unstructured(scans),
            sigma_calibration,
            sigma_slab,
            slab_points: run.slab_points,
            thin_parts: separates_thin_parts(scans, params),
            sigma_method,
            sigma_per_scan,
            scales,
            neighbor_entries: lists.entries(),
            neighbor_bytes: lists.bytes(),
            iterations: run.stats,
            stopped_early: run.stopped_early,
            unstable_normals,
            timings,
        },
    })
}

/// How wide a tile's halo must be for its interior to come out as in the whole job
/// (`docs/algorithm.md`, "Tiles"): the flow's neighbour lists are built once, from the
/// flow's start positions, and each step of the computation reads only list neighbours,
/// so a point's result depends on the start positions within the sum of the steps' list
/// radii.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Halo {
    /// Passes of the flow: the iterations (at least 1), plus the normals-only pass that
    /// comes first with the crease test sharpened.
    pub passes: usize,
    /// Steps that read the union lists only (radius R): the face-normal filter's.
    pub union_hops: usize,
    /// Steps that read the thin-parts list too (radius 2R; R without it): each pass's
    /// update and the slab step before the passes, less the first step of all.
    pub wide_hops: usize,
    /// The union lists' radius R, world units.
    pub radius: f64,
    /// The largest radius of the lists the update reads: 2R with the thin-parts list, else R.
    pub update_radius: f64,
    /// The largest distance the registration moved a target point (the tiles are cut on
    /// the positions as given, the lists built on the registered ones).
    pub registration_shift: f64,
    /// The halo width: `union_hops · R + wide_hops · update_radius + registration_shift`,
    /// widened by a relative 1e-9 against rounding.
    pub width: f64,
}

impl Halo {
    /// All steps.
    pub fn hops(&self) -> usize {
        self.union_hops + self.wide_hops
    }
}

/// One tile's interior results (by target row: the job's target points in `targets`
/// order, each scan's points in order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TileResult {
    /// The interior's target rows, ascending.
    pub rows: Vec<u32>,
    /// Final positions (the job's local frame).
    pub positions: Vec<[f64; 3]>,
    /// Final normals as the flow left them (not yet turned to the sensor).
    pub normals: Vec<[f64; 3]>,
    /// Final planarity.
    pub planarity: Vec<f64>,
    /// The last iteration's state.
    pub last: Vec<PointState>,
    /// Per iteration, the statistics over the interior.
    pub stats: Vec<IterationStats>,
    /// Their sums.
    pub sums: Vec<StatSums>,
    /// Interior points held on a slab's face.
    pub slab_points: usize,
    /// Entries and bytes of the tile's neighbour lists (interior and halo).
    pub neighbor_entries: usize,
    /// Bytes of them.
    pub neighbor_bytes: usize,
    /// Seconds: the tile's lists and flow.
    pub lists_s: f64,
    /// Seconds of its flow.
    pub flow_s: f64,
}

/// The planning pass of a tiled job ([`plan`]): everything `denoise` computes over the
/// whole job (σ, registration, scales, direction, the fusion scale and weights, the scans'
/// triangulations, the k-d trees), from which each tile's flow runs ([`Plan::run_tile`]).
pub struct Plan {
    g: Globals,
    indexes: Vec<ScanIndex>,
    flow: Flow,
    /// Per target row, the position as given.
    input: Vec<[f64; 3]>,
    halo: Halo,
    sigma_estimated: bool,
    unstructured: bool,
    thin_parts: bool,
}

/// Plans a tiled job over `scans` (see [`Plan`]).
pub fn plan(
    scans: &[ScanInput<'_>],
    targets: &[usize],
    params: &Params,
    observer: &dyn Observer,
) -> Result<Plan, PipelineError> {
    let (mut g, indexes) = globals(scans, targets, params, observer)?;
    let clock = Instant::now();
    let meshes = scan_meshes(scans, &g.all, &g.offsets, &g.line_of_sight, params);
    g.timings.meshes_s = clock.elapsed().as_secs_f64();
    go_on(observer)?;
    let mut flow_params = *params;
    if g.noiseless {
        flow_params.flow.iterations = 0;
    }
    let mut flow = Flow::new(
        scans,
        &flow_params,
        &g.scales,
        g.sigma,
        &g.sigma_per_scan,
        &g.line_of_sight,
        g.disagreement,
    );
    flow.slabs = params.neighbors.slabs
        && g.thin_parts
        && g.sigma_slab.as_ref().is_some_and(slab::shows_faces);
    flow.meshes = meshes;
    let input: Vec<[f64; 3]> = targets
        .iter()
        .flat_map(|&c| scans[c].points.iter().copied())
        .collect();
    let shift = g
        .target_points
        .iter()
        .zip(&input)
        .map(|(&(p, _), q)| (Vector3::from(g.all[p as usize]) - Vector3::from(*q)).norm())
        .fold(0.0, f64::max);
    let halo = flow.halo(g.thin_parts, shift);
    Ok(Plan {
        g,
        indexes,
        flow,
        input,
        halo,
        sigma_estimated: matches!(params.noise_sigma, NoiseSigma::Auto),
        unstructured: is_unstructured(scans),
        thin_parts: separates_thin_parts(scans, params),
    })
}

impl Plan {
    /// Target points (rows) of the job.
    pub fn rows(&self) -> usize {
        self.g.target_points.len()
    }

    /// Per target row, its position as given (the job's local frame): where tiles cut.
    pub fn input_positions(&self) -> &[[f64; 3]] {
        &self.input
    }

    /// Per target row, the flow's start position (after registration): what the lists
    /// and the halo measure.
    pub fn start_position(&self, row: usize) -> [f64; 3] {
        self.g.all[self.g.target_points[row].0 as usize]
    }

    /// The halo every tile needs.
    pub fn halo(&self) -> Halo {
        self.halo
    }

    /// The flow over the target rows `rows` (ascending: a tile's interior and halo), with
    /// every global quantity from the plan; keeps the rows marked in `interior`.
    pub fn run_tile(
        &mut self,
        rows: &[u32],
        interior: &[bool],
        observer: &dyn Observer,
    ) -> Result<TileResult, PipelineError> {
        go_on(observer)?;
        let clock = Instant::now();
        let points: Vec<(u32, u16)> = rows
            .iter()
            .map(|&t| self.g.target_points[t as usize])
            .collect();
        let (lists, wide) = target_lists(&self.g, &self.indexes, &points);
        let lists_s = clock.elapsed().as_secs_f64();
        go_on(observer)?;
        let clock = Instant::now();
        self.flow.wide = wide;
        let run = self.flow.run(
            self.g.all.clone(),
            &points,
            &lists,
            Some(interior),
            observer,
        );
        self.flow.wide = None;
        if run.cancelled {
            return Err(PipelineError::Cancelled);
        }
        let mut out = TileResult {
            stats: run.stats,
            sums: run.sums,
            slab_points: run.slab_points,
            neighbor_entries: lists.entries(),
            neighbor_bytes: lists.bytes(),
            lists_s,
            ..TileResult::default()
        };
        for (i, (&t, &(g, _))) in rows.iter().zip(&points).enumerate() {
            if !interior[i] {
                continue;
            }
            let n = run.normals[i];
            out.rows.push(t);
            out.positions.push(run.positions[g as usize]);
            out.normals.push([n.x, n.y, n.z]);
            out.planarity.push(run.planarity[i]);
            out.last
                .push(run.last.get(i).copied().unwrap_or(PointState {
                    channels: 0,
                    status: Status::Moved,
                }));
        }
        out.flow_s = clock.elapsed().as_secs_f64();
        Ok(out)
    }

    /// The job's outcome from its tiles' results, which must cover every target row once.
    pub fn outcome(
        self,
        scans: &[ScanInput<'_>],
        targets: &[usize],
        tiles: &[TileResult],
    ) -> Result<Outcome, TileError> {
        let rows = self.rows();
        let Plan {
            g,
            flow,
            sigma_estimated,
            unstructured,
            thin_parts,
            ..
        } = self;
        let mut positions = g.all;
        let mut normals = vec![Vector3::zeros(); rows];
        let mut planarity = vec![0.0; rows];
        let mut last = vec![
            PointState {
                channels: 0,
                status: Status::Moved
            };
            rows
        ];
        let mut seen = vec![false; rows];
        let mut timings = g.timings.clone();
        let mut entries = 0;
        let mut bytes = 0;
        let mut slab_points = 0;
        let mut stats: Vec<(IterationStats, StatSums)> = Vec::new();
        for tile in tiles {
            for (k, &t) in tile.rows.iter().enumerate() {
                let t = t as usize;
                if t >= rows || std::mem::replace(&mut seen[t], true) {
                    return Err(TileError::Rows { row: t });
                }
                positions[g.target_points[t].0 as usize] = tile.positions[k];
                normals[t] = Vector3::from(tile.normals[k]);
                planarity[t] = tile.planarity[k];
                last[t] = tile.last[k];
            }
            timings.neighbors_s += tile.lists_s;
            timings.iterations_s += tile.flow_s;
            entries += tile.neighbor_entries;
            bytes += tile.neighbor_bytes;
            slab_points += tile.slab_points;
            if stats.is_empty() {
                stats = vec![Default::default(); tile.stats.len()];
            }
            for ((a, b), (s, m)) in stats.iter_mut().zip(tile.stats.iter().zip(&tile.sums)) {
                a.iteration = s.iteration;
                a.max_abs_delta = a.max_abs_delta.max(s.max_abs_delta);
                a.moved += s.moved;
                a.held_no_coverage += s.held_no_coverage;
                a.degenerate_normal += s.degenerate_normal;
                a.non_finite += s.non_finite;
                a.multi_channel += s.multi_channel;
                a.thin_part += s.thin_part;
                a.smaller_radius += s.smaller_radius;
                a.scan_triangulated += s.scan_triangulated;
                a.point_triangulated += s.point_triangulated;
                b.delta += m.delta;
                b.channels += m.channels;
                b.rows += m.rows;
            }
        }
        if let Some(t) = seen.iter().position(|&s| !s) {
            return Err(TileError::Rows { row: t });
        }
        let iterations = stats
            .into_iter()
            .map(|(mut s, m)| {
                s.mean_abs_delta = m.delta / s.moved.max(1) as f64;
                s.mean_channels = m.channels as f64 / m.rows.max(1) as f64;
                s
            })
            .collect();
        let (positions, normals, unstable, last) = per_target_scan(
            scans, targets, &g.offsets, &positions, &normals, &planarity, &last,
        );
        let unstable_normals = unstable.iter().flatten().filter(|&&u| u).count();
        Ok(Outcome {
            positions,
            normals,
            unstable,
            last,
            report: DenoiseReport {
                sigma: g.sigma,
                sigma_estimated,
                noiseless: g.noiseless,
                disagreement: g.disagreement,
                fusion_scale: flow.fusion_scale,
                registration: g.registration,
                input_inter_scan: g.input_inter_scan,
                weights: flow.weights.clone(),
                line_of_sight: g.line_of_sight,
                unstructured,
                sigma_calibration: g.sigma_calibration,
                sigma_slab: g.sigma_slab,
                slab_points,
                thin_parts,
                sigma_method: g.sigma_method,
                sigma_per_scan: g.sigma_per_scan,
                scales: g.scales,
                neighbor_entries: entries,
                neighbor_bytes: bytes,
                iterations,
                stopped_early: false,
                unstable_normals,
                timings,
            },
        })
    }
}

/// Why tiles' results do not make a job's outcome.
#[derive(Debug, thiserror::Error)]
pub enum TileError {
    /// A target row is missing from every tile, or in two.
    #[error("the tiles' results do not cover target point {row} exactly once")]
    Rows {
        /// The row.
        row: usize,
    },
}

/// The per-target-scan results (`Outcome`'s first four fields) from the flow's: `positions`
/// by global point index, the rest by target row. Final normals face the sensor that saw
/// each point.
#[allow(clippy::type_complexity)]
fn per_target_scan(
    scans: &[ScanInput<'_>],
    targets: &[usize],
    offsets: &[usize],
    run_positions: &[[f64; 3]],
    run_normals: &[Vector3<f64>],
    run_planarity: &[f64],
    run_last: &[PointState],
) -> (
    Vec<Vec<[f64; 3]>>,
    Vec<Vec<[f64; 3]>>,
    Vec<Vec<bool>>,
    Vec<Vec<PointState>>,
) {
    let mut positions = Vec::with_capacity(targets.len());
    let mut normals = Vec::with_capacity(targets.len());
    let mut unstable = Vec::with_capacity(targets.len());
    let mut last = Vec::with_capacity(targets.len());
    let mut t = 0;
    for &c in targets {
        let n = scans[c].points.len();
        positions.push(run_positions[offsets[c]..offsets[c] + n].to_vec());
        let sensor = Vector3::from(scans[c].sensor);
        normals.push(
            run_normals[t..t + n]
                .iter()
                .zip(&run_positions[offsets[c]..offsets[c] + n])
                .map(|(v, p)| {
                    let v = if v.dot(&(sensor - Vector3::from(*p))) < 0.0 {
                        -v
                    } else {
                        *v
                    };
                    [v.x, v.y, v.z]
                })
                .collect(),
        );
        unstable.push(
            run_planarity[t..t + n]
                .iter()
                .map(|&p| p > UNSTABLE_PLANARITY)
                .collect(),
        );
        last.push(run_last.get(t..t + n).unwrap_or_default().to_vec());
        t += n;
    }
    (positions, normals, unstable, last)
}

/// `normals.crease_snap`: the fewest neighbours that make a second face at a crease.
const CREASE_FACE_MIN: usize = 8;

/// `normals.crease_snap`: the least fraction of the other face's neighbours whose normals
/// (last iteration's) lie within the crease angle of its plane's.
const CREASE_FACE_AGREEING: f64 = 0.75;

/// `normals.crease_snap`: a face whose plane fits its points to within this many σ (RMS)
/// is planar enough to snap to; curved or mixed ones are left to the flow.
const CREASE_FACE_RMS: f64 = 2.0;

/// Fills the missing nodes of the 3×3 centre stencil with the channel's
/// least-squares plane `h = a + b x + c y` (design step 5's fill rule), so a
/// point on the hull of its own samples (a scan border, one side of a crease
/// after inlier filtering) still takes part. Nothing is filled when the
/// samples do not define a plane.
fn fill_centre_from_plane(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    block: &Block,
    spacing: f64,
    values: &mut [f64],
    present: &mut [bool],
) {
    let c = block.c;
    if (c - 1..=c + 1).all(|a| (c - 1..=c + 1).all(|b| present[block.idx(a, b)])) {
        return;
    }
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut r = Vector3::<f64>::zeros();
    for i in 0..xs.len() {
        let (x, y) = (xs[i] / spacing, ys[i] / spacing);
        let phi = Vector3::new(1.0, x, y);
        m += phi * phi.transpose();
        r += phi * hs[i];
    }
    let Some(chol) = m.cholesky() else { return };
    let k = chol.solve(&r);
    if !k.iter().all(|v| v.is_finite()) {
        return;
    }
    for a in c - 1..=c + 1 {
        for b in c - 1..=c + 1 {
            let i = block.idx(a, b);
            if !present[i] {
                let (x, y) = (a as f64 - c as f64, b as f64 - c as f64);
                values[i] = k[0] + k[1] * x + k[2] * y;
                present[i] = true;
            }
        }
    }
}

/// Smallest |cos| between line of sight and normal for a line-of-sight move.
const MIN_SIGHT_COS: f64 = 0.3;

/// Per-job constants of the iterations.
struct Flow {
    params: Params,
    block: Block,
    /// [`Block::read_mask`]: the only nodes resampled.
    read: Vec<bool>,
    /// Node spacing `s = 2R / (M − 1)`, world units.
    spacing: f64,
    radius: f64,
    /// `r_kmin`: the adaptive radius's floor (Eq. 8's).
    r_kmin: f64,
    sigma: f64,
    /// Largest |H_c| a quadric fit may give: 3σ (`fusion.mode: guarded`) or R (`robust`,
    /// which weighs the heights against each other instead).
    height_limit: f64,
    /// `robust` fusion: the biweight's scale `max(σ, disagreement)`, world units; 0 for `guarded`.
    fusion_scale: f64,
    sensors: Vec<Vector3<f64>>,
    /// Per scan: move its points along their line of sight (resolved `flow.direction`).
    line_of_sight: Vec<bool>,
    /// Per scan without a usable sensor position: its frame's z axis in the world frame,
    /// the viewing direction of a scanner with parallel rays (`fusion.incidence`).
    view_axes: Vec<Vector3<f64>>,
    weights: Vec<f64>,
    /// Splat bandwidth per scan: the scan's sample spacing `r_kmin(c) · √(π / k_min)`.
    bandwidth: Vec<f64>,
    /// Thin parts (`own_sheet`): per point, a neighbourhood of twice the radius whose plane
    /// splits the point's own sheet from a far side ([`sheet::drop_far_sheet`]).
    wide: Option<NeighborLists>,
    /// `cos(normals.crease_angle)`; `None` at 90° (no neighbour left out).
    crease_cos: Option<f64>,
    /// `normals.crease_snap` resolved for the job.
    crease_snap: bool,
    /// `normals.crease_sharpen` resolved for the job (false with the crease test off).
    crease_sharpen: bool,
    /// `flow.last_step` resolved for the job.
    last_step: f64,
    /// Per scan its own triangulation (`grid.triangulation: scan`), or empty.
    meshes: Vec<Option<ScanMesh>>,
    /// Thin parts too thin to split: points on a slab go to their face once and are held
    /// ([`Flow::slab_faces`]).
    slabs: bool,
    /// `neighbors.adaptive_radius` resolved for the job ([`scale`]).
    adaptive_radius: bool,
    /// `neighbors.relief_kernel`: the fits' Gaussian width as a fraction of R where the
    /// adaptive radius shrinks them (0: unweighted).
    relief_kernel: f64,
}

struct RunResult {
    positions: Vec<[f64; 3]>,
    normals: Vec<Vector3<f64>>,
    planarity: Vec<f64>,
    stats: Vec<IterationStats>,
    /// Per entry of `stats`, the sums its means come from (to combine tiles' statistics).
    sums: Vec<StatSums>,
    stopped_early: bool,
    /// The observer asked to stop; the other fields are incomplete.
    cancelled: bool,
    /// Per target point: the last iteration's channels and status.
    last: Vec<PointState>,
    /// Points moved onto a slab's face and held ([`Flow::slab_faces`]).
    slab_points: usize,
}

#[derive(Debug, Clone, Copy)]
struct PointResult {
    position: [f64; 3],
    normal: Vector3<f64>,
    planarity: f64,
    delta: f64,
    status: Status,
    channels: u16,
    /// The far side of a thin part was left out.
    thin_part: bool,
    /// The fits used a radius below R.
    smaller_radius: bool,
    /// Channels resampled from the scan's triangles, and on a triangulation of their own.
    scan_triangulated: u16,
    point_triangulated: u16,
}

/// Step 1's outcome: the point's normal, whether `Scratch::keep` filters the
/// neighbours, and whether a thin part's far side was split off.
struct PointFrame {
    estimate: NormalEstimate,
    filter: bool,
    sheet_split: bool,
}

/// Per-thread buffers: nothing is allocated per point once these have grown.
struct Scratch {
    xs: Vec<f64>,
    ys: Vec<f64>,
    hs: Vec<f64>,
    ws: Vec<f64>,
    values: Vec<f64>,
    present: Vec<bool>,
    takes_part: Vec<bool>,
    height: Vec<Option<f64>>,
    count: Vec<usize>,
    interpolator: LinearInterpolator,
    relative: Vec<Vector3<f64>>,
    robust: RobustScratch,
    /// Per neighbour of the union (channel order): kept for resampling.
    keep: Vec<bool>,
    metric: Vec<[f64; 4]>,
    /// Fusion: per contributing channel its height (+ flow step), weight, robust factor.
    fuse_h: Vec<f64>,
    fuse_v: Vec<f64>,
    fuse_w: Vec<f64>,
    fuse_f: Vec<f64>,
    fuse_order: Vec<usize>,
    /// Heights of the union's neighbours along the wide plane's normal, and which lie on
    /// the point's own sheet ([`sheet::drop_far_sheet`]).
    sheet_h: Vec<f64>,
    sheet_keep: Vec<bool>,
    /// Per entry of `relative`: its position in the union.
    rel_index: Vec<u32>,
    /// A channel's kept samples (point index, position in `xs`), and the triangles of its
    /// scan's mesh among them.
    mesh_keys: Vec<(u32, u32)>,
    mesh_tris: Vec<[u32; 3]>,
    /// [`scale::select`]'s scratch.
    scale: scale::ScaleScratch,
    /// This point's channels resampled from the scan's triangles and on their own.
    scan_triangulated: u16,
    point_triangulated: u16,
}

impl Scratch {
    fn new(channels: usize, block: &Block) -> Self {
        Scratch {
            xs: Vec::new(),
            ys: Vec::new(),
            hs: Vec::new(),
            ws: Vec::new(),
            values: vec![0.0; channels * block.len()],
            present: vec![false; channels * block.len()],
            takes_part: vec![false; channels],
            height: vec![None; channels],
            count: vec![0; channels],
            interpolator: LinearInterpolator::new(),
            relative: Vec::new(),
            robust: RobustScratch::default(),
            keep: Vec::new(),
            metric: Vec::new(),
            fuse_h: Vec::new(),
            fuse_v: Vec::new(),
            fuse_w: Vec::new(),
            fuse_f: Vec::new(),
            fuse_order: Vec::new(),
            sheet_h: Vec::new(),
            sheet_keep: Vec::new(),
            rel_index: Vec::new(),
            mesh_keys: Vec::new(),
            mesh_tris: Vec::new(),
            scale: Default::default(),
            scan_triangulated: 0,
            point_triangulated: 0,
        }
    }
}

impl Flow {
    fn new(
        scans: &[ScanInput<'_>],
        params: &Params,
        scales: &Scales,
        sigma: f64,
        sigma_per_scan: &[Option<f64>],
        line_of_sight: &[bool],
        disagreement: f64,
    ) -> Self {
        let radius = scales.radius;
        let robust = params.fusion.mode == FusionMode::Robust;
        let spacing = 2.0 * radius / (params.grid.size - 1) as f64;
        let k_min = params.neighbors.k_min as f64;
        Flow {
            params: *params,
            block: Block::new(params.grid.half_window()),
            read: Block::new(params.grid.half_window()).read_mask(),
            spacing,
            radius,
            r_kmin: scales.r_kmin,
            sigma,
            height_limit: if robust { radius } else { 3.0 * sigma },
            fusion_scale: if robust { sigma.max(disagreement) } else { 0.0 },
            sensors: scans.iter().map(|s| Vector3::from(s.sensor)).collect(),
            line_of_sight: line_of_sight.to_vec(),
            view_axes: scans
                .iter()
                .map(|s| Vector3::from([0, 1, 2].map(|r| s.rotation[r][2])))
                .collect(),
            weights: scans
                .iter()
                .zip(sigma_per_scan)
                .map(|(s, est)| {
                    s.weight.unwrap_or_else(|| {
                        let sc = s.sigma.or(*est).unwrap_or(sigma);
                        // Relative to the job's σ, so equal noise gives weight 1.
                        if sc > 0.0 {
                            (sigma / sc).powi(2)
                        } else {
                            1.0
                        }
                    })
                })
                .collect(),
            bandwidth: scales
                .r_kmin_per_scan
                .iter()
                .map(|r| (r * (std::f64::consts::PI / k_min).sqrt()).max(1e-12 * radius))
                .collect(),
            wide: None,
            crease_cos: (params.normals.crease_angle < 90.0)
                .then(|| params.normals.crease_angle.to_radians().cos()),
            crease_snap: match params.normals.crease_snap {
                CreaseSnap::On => true,
                CreaseSnap::Off => false,
                CreaseSnap::Auto => !is_unstructured(scans),
            },
            crease_sharpen: params.normals.crease_angle < 90.0
                && match params.normals.crease_sharpen {
                    CreaseSharpen::On => true,
                    CreaseSharpen::Off => false,
                    CreaseSharpen::Auto => !is_unstructured(scans),
                },
            last_step: params.flow.last_step.resolve(is_unstructured(scans)),
            meshes: Vec::new(),
            slabs: false,
            relief_kernel: params.neighbors.relief_kernel,
            adaptive_radius: match params.neighbors.adaptive_radius {
                AdaptiveRadius::On => true,
                AdaptiveRadius::Off => false,
                AdaptiveRadius::Auto => !is_unstructured(scans),
            },
        }
    }

    /// The halo a tile needs ([`Halo`]). Per pass the update reads its union neighbours'
    /// positions and last normals, and the thin-parts list's positions (one step of the
    /// update radius); between passes, with the crease test sharpened, the face-normal
    /// filter's mode seeking reads the union's unfiltered normals (one step of R, however
    /// many rounds it takes) and each smoothing round one step more. The last pass is not
    /// filtered; the slab step before the passes reads the thin-parts list once. The
    /// first step of all reads the input only, which a point outside the tile holds as
    /// well, so it needs no halo.
    fn halo(&self, thin_parts: bool, registration_shift: f64) -> Halo {
        let iterations = self.params.flow.iterations;
        let face_pass = usize::from(self.crease_sharpen && iterations > 0);
        let passes = iterations.max(1) + face_pass;
        let filter = self.params.normals.face_filter();
        let per_filter = if self.crease_sharpen {
            usize::from(filter.rounds > 0) + filter.smooth
        } else {
            0
        };
        let union_hops = (passes - 1) * per_filter;
        // The first step reads only the input, which every point outside a tile keeps
        // too: it costs no halo.
        let wide_hops = passes + usize::from(self.slabs && iterations > 0) - 1;
        let update_radius = if thin_parts {
            2.0 * self.radius
        } else {
            self.radius
        };
        let width = (union_hops as f64 * self.radius
            + wide_hops as f64 * update_radius
            + registration_shift)
            * (1.0 + 1e-9);
        Halo {
            passes,
            union_hops,
            wide_hops,
            radius: self.radius,
            update_radius,
            registration_shift,
            width,
        }
    }

    /// |cos| of the angle between scan `c`'s viewing direction at `p` and `normal`
    /// (VRIP's weight), at least 0.05: the ray from its sensor where that is known, else
    /// its frame's z axis.
    fn incidence_cos(&self, c: usize, p: &Vector3<f64>, normal: &Vector3<f64>) -> f64 {
        let view = if self.line_of_sight[c] {
            (p - self.sensors[c]).try_normalize(0.0)
        } else {
            Some(self.view_axes[c])
        };
        view.map_or(1.0, |v| v.dot(normal).abs().max(0.05))
    }

    /// The flow over `target_points` (rows of `lists`). `counted`: per row, whether it
    /// counts in the statistics (a tile's interior; `None`: every row).
    fn run(
        &self,
        mut positions: Vec<[f64; 3]>,
        target_points: &[(u32, u16)],
        lists: &NeighborLists,
        counted: Option<&[bool]>,
        observer: &dyn Observer,
    ) -> RunResult {
        let channels = self.sensors.len();
        let origin: Vec<[f64; 3]> = target_points
            .iter()
            .map(|&(g, _)| positions[g as usize])
            .collect();
        // Initial orientation: towards the sensor of the point's own scan.
        let mut normals: Vec<Vector3<f64>> = target_points
            .iter()
            .map(|&(g, c)| {
                let d = self.sensors[c as usize] - Vector3::from(positions[g as usize]);
                let n = d.norm();
                if n > 0.0 && n.is_finite() {
                    d / n
                } else {
                    Vector3::z()
                }
            })
            .collect();
        let mut planarity = vec![0.0; target_points.len()];
        // Every point's normal by its index in `positions` (for the crease test; NaN for a
        // point that is not a target: it never fails the test).
        let mut all_normals: Vec<Vector3<f64>> = vec![Vector3::repeat(f64::NAN); positions.len()];
        let iterations = self.params.flow.iterations;
        // With the crease test sharpened, a pass of normals only on the input comes first, so that
        // the first iteration too leaves the other face's neighbours out (it rounds the
        // corners otherwise, and later iterations keep them round).
        let face_pass = usize::from(self.crease_sharpen && iterations > 0);
        let passes = iterations.max(1) + face_pass;
        let total = (passes * target_points.len()) as u64;
        let done = AtomicU64::new(0);
        let mut stats = Vec::with_capacity(iterations);
        let mut sums = Vec::with_capacity(iterations);
        let mut results: Vec<PointResult> = Vec::with_capacity(target_points.len());
        let mut stopped_early = false;
        let held = if self.slabs && iterations > 0 {
            self.slab_faces(&mut positions, target_points, &normals)
        } else {
            vec![false; target_points.len()]
        };
        let slab_points = held
            .iter()
            .enumerate()
            .filter(|&(t, &h)| h && counted.is_none_or(|c| c[t]))
            .count();
        for pass in 0..passes {
            let faces_pass = face_pass == 1 && pass == 0;
            let normal_only = iterations == 0 || faces_pass;
            let cur = &positions;
            let prev = &normals;
            let prev_all = &all_normals;
            results.clear();
            target_points
                .par_chunks(CHUNK)
                .enumerate()
                .map_init(
                    || Scratch::new(channels, &self.block),
                    |scratch, (ci, chunk)| {
                        if observer.cancelled() {
                            return Vec::new();
                        }
                        let out: Vec<PointResult> = chunk
                            .iter()
                            .enumerate()
                            .map(|(k, &(g, own))| {
                                let t = ci * CHUNK + k;
                                scratch.scan_triangulated = 0;
                                scratch.point_triangulated = 0;
                                let mut r = self.update_point(
                                    cur,
                                    lists,
                                    t,
                                    g as usize,
                                    own as usize,
                                    &prev[t],
                                    &origin[t],
                                    pass,
                                    normal_only,
                                    prev_all,
                                    scratch,
                                );
                                r.scan_triangulated = scratch.scan_triangulated;
                                r.point_triangulated = scratch.point_triangulated;
                                r
                            })
                            .collect();
                        let d = done.fetch_add(chunk.len() as u64, Ordering::Relaxed)
                            + chunk.len() as u64;
                        observer.progress(d, total);
                        out
                    },
                )
                .collect::<Vec<_>>()
                .into_iter()
                .for_each(|v| results.extend(v));
            if observer.cancelled() || results.len() != target_points.len() {
                return RunResult {
                    positions,
                    normals,
                    planarity,
                    stats,
                    sums,
                    stopped_early,
                    cancelled: true,
                    last: Vec::new(),
                    slab_points,
                };
            }
            let mut s = IterationStats {
                iteration: pass + 1 - face_pass,
                ..Default::default()
            };
            let mut sum_delta = 0.0;
            let mut sum_channels = 0usize;
            let mut rows = 0usize;
            let step = self.step_share(pass, passes, face_pass, &results, &held);
            for (t, r) in results.iter().enumerate() {
                let g = target_points[t].0 as usize;
                normals[t] = r.normal;
                all_normals[g] = r.normal;
                planarity[t] = r.planarity;
                if counted.is_some_and(|c| !c[t]) {
                    if r.status == Status::Moved && !held[t] {
                        positions[g] = stepped(positions[g], r.position, step);
                    }
                    continue;
                }
                rows += 1;
                sum_channels += r.channels as usize;
                if r.channels >= 2 {
                    s.multi_channel += 1;
                }
                s.thin_part += usize::from(r.thin_part);
                s.smaller_radius += usize::from(r.smaller_radius);
                s.scan_triangulated += u64::from(r.scan_triangulated);
                s.point_triangulated += u64::from(r.point_triangulated);
                match r.status {
                    Status::Moved if held[t] => {}
                    Status::Moved => {
                        positions[g] = stepped(positions[g], r.position, step);
                        s.moved += 1;
                        sum_delta += r.delta.abs();
                        s.max_abs_delta = s.max_abs_delta.max(r.delta.abs());
                    }
                    Status::HeldNoCoverage => s.held_no_coverage += 1,
                    Status::Degenerate => s.degenerate_normal += 1,
                    Status::NonFinite => s.non_finite += 1,
                }
            }
            s.mean_abs_delta = sum_delta / s.moved.max(1) as f64;
            s.mean_channels = sum_channels as f64 / rows.max(1) as f64;
            if self.crease_sharpen && pass + 1 < passes {
                face_normals::sharpen(
                    &mut all_normals,
                    target_points,
                    lists,
                    self.params.normals.face_filter(),
                );
            }
            if faces_pass {
                continue;
            }
            if normal_only {
                break;
            }
            observer.iteration(&s);
            let max_delta = s.max_abs_delta;
            stats.push(s);
            sums.push(StatSums {
                delta: sum_delta,
                channels: sum_channels,
                rows,
            });
            let tol = self.params.flow.tol;
            if tol > 0.0 && max_delta < tol * self.sigma && pass + 1 < passes {
                stopped_early = true;
                break;
            }
        }
        RunResult {
            positions,
            normals,
            planarity,
            stats,
            sums,
            stopped_early,
            cancelled: false,
            last: results
                .iter()
                .map(|r| PointState {
                    channels: r.channels,
                    status: r.status,
                })
                .collect(),
            slab_points,
        }
    }

    /// The share of its update each point makes in pass `pass` of `passes`: `last_step`
    /// in the last pass that moves points, when it is the second iteration or later (the
    /// last of `iterations`, or the one `tol` stops at), else all of it.
    fn step_share(
        &self,
        pass: usize,
        passes: usize,
        face_pass: usize,
        results: &[PointResult],
        held: &[bool],
    ) -> f64 {
        let last_step = self.last_step;
        if last_step == 1.0 || pass <= face_pass || self.params.flow.iterations < 2 {
            return 1.0;
        }
        let tol = self.params.flow.tol;
        let last = pass + 1 == passes
            || (tol > 0.0 && {
                let max_delta = results
                    .iter()
                    .zip(held)
                    .filter(|(r, &h)| r.status == Status::Moved && !h)
                    .map(|(r, _)| r.delta.abs())
                    .fold(0.0, f64::max);
                max_delta < tol * self.sigma
            });
        if last {
            last_step
        } else {
            1.0
        }
    }

    /// Points on a slab too thin to split ([`slab`]) moved onto the face on their side:
    /// over the point's wide neighbourhood (the thin-parts list), the PCA plane and a
    /// quadric fitted to all of it (the slab's mid-surface); where the heights about it
    /// show a half-gap of [`slab::MIN_HALF_GAP`]..[`slab::MAX_HALF_GAP`] σ, the point goes
    /// to the face `±d` along that normal. All from the input positions, so the order of
    /// the points does not matter. Returns which points were moved (and are held).
    fn slab_faces(
        &self,
        positions: &mut [[f64; 3]],
        target_points: &[(u32, u16)],
        normals: &[Vector3<f64>],
    ) -> Vec<bool> {
        let Some(wide) = self.wide.as_ref() else {
            return vec![false; target_points.len()];
        };
        let cur: &[[f64; 3]] = positions;
        let moved: Vec<Option<[f64; 3]>> = target_points
            .par_iter()
            .enumerate()
            .map_init(
                <(Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>)>::default,
                |(xs, ys, hs, rs), (t, &(g, _))| {
                    let g = g as usize;
                    let p = Vector3::from(cur[g]);
                    let union = wide.union(t);
                    let mut acc = CovarianceAccumulator::new(p);
                    for &j in union {
                        acc.add(&Vector3::from(cur[j as usize]));
                    }
                    let w = acc.pca_normal(&normals[t])?;
                    let frame = LocalFrame::from_normal(p, w.normal);
                    xs.clear();
                    ys.clear();
                    hs.clear();
                    let mut reach: f64 = 0.0;
                    for &j in union.iter().filter(|&&j| j as usize != g) {
                        let (x, y, h) = frame.to_local(&Vector3::from(cur[j as usize]));
                        xs.push(x);
                        ys.push(y);
                        hs.push(h);
                        reach = reach.max(x.hypot(y));
                    }
                    let fit = noise::local_fit(xs, ys, hs, reach)?;
                    rs.clear();
                    rs.extend((0..xs.len()).map(|k| hs[k] - fit.height(xs[k], ys[k])));
                    let d = slab::half_gap(rs, 6, self.sigma)?;
                    let height = fit.centre + slab::face_offset(-fit.centre, d);
                    Some((p + height * w.normal).into())
                },
            )
            .collect();
        moved
            .into_iter()
            .zip(target_points)
            .map(|(m, &(g, _))| match m {
                Some(q) => {
                    positions[g as usize] = q;
                    true
                }
                None => false,
            })
            .collect()
    }

    /// A scan's centre height from its guarded quadric fit (`quadric::centre_height`),
    /// refused beyond the height limit (3σ with `guarded` fusion, R with `robust`).
    /// With `weights` (the relief kernel's), the weighted fit.
    fn fitted_height(
        &self,
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        weights: Option<&[f64]>,
    ) -> Option<f64> {
        match weights {
            None => quadric::centre_height(xs, ys, hs, self.radius),
            Some(ws) => quadric::centre_height_weighted(xs, ys, hs, ws, self.radius),
        }
        .filter(|h| h.abs() <= self.height_limit)
    }

    /// Marks in `s.sheet_keep` the neighbours in `union` on the point's own sheet: the
    /// far side of a thin part, split off along the PCA plane of the `wide`
    /// neighbourhood ([`sheet::drop_far_sheet`]). Whether it split any off.
    fn split_sheet(
        &self,
        cur: &[[f64; 3]],
        p: &Vector3<f64>,
        union: &[u32],
        wide: &[u32],
        prev_normal: &Vector3<f64>,
        s: &mut Scratch,
    ) -> bool {
        let mut acc = CovarianceAccumulator::new(*p);
        for &j in wide {
            acc.add(&Vector3::from(cur[j as usize]));
        }
        let Some(w) = acc.pca_normal(prev_normal) else {
            return false;
        };
        let frame = LocalFrame::from_normal(*p, w.normal);
        s.xs.clear();
        s.ys.clear();
        s.sheet_h.clear();
        for &j in union {
            let (x, y, h) = frame.to_local(&Vector3::from(cur[j as usize]));
            s.xs.push(x);
            s.ys.push(y);
            s.sheet_h.push(h);
        }
        s.sheet_keep.clear();
        s.sheet_keep.resize(union.len(), true);
        sheet::drop_far_sheet(&s.xs, &s.ys, &s.sheet_h, self.sigma, &mut s.sheet_keep) > 0
    }

    /// Step 1b (`neighbors.adaptive_radius`): where the neighbours' normals spread
    /// ([`scale::gated`]), the point's radius by the ICI rule over its kept neighbours
    /// ([`scale::select`], never below [`scale::floor`]); those farther in the tangent plane
    /// leave `s.keep` (built first where `filter` says it is not yet). Whether the radius is
    /// below R.
    #[allow(clippy::too_many_arguments)]
    fn smaller_radius(
        &self,
        cur: &[[f64; 3]],
        lists: &NeighborLists,
        t: usize,
        local: &LocalFrame,
        filter: bool,
        neighbour_normals: &[Vector3<f64>],
        s: &mut Scratch,
    ) -> bool {
        let union = lists.union(t);
        let min_cos = scale::spread(
            &local.n,
            union.iter().map(|&j| &neighbour_normals[j as usize]),
        );
        if !scale::gated(min_cos) {
            return false;
        }
        // The channels that see the point: those with samples enough for a plane.
        let channels = lists.per_scan(t).filter(|l| l.len() >= 3).count();
        let floor = scale::floor(self.r_kmin, min_cos, self.crease_cos, channels);
        if !scale::can_shrink(self.radius, floor) {
            return false;
        }
        if !filter {
            s.keep.clear();
            s.keep.resize(union.len(), true);
        }
        s.xs.clear();
        s.ys.clear();
        s.hs.clear();
        for (k, &j) in union.iter().enumerate() {
            if s.keep[k] {
                let (x, y, h) = local.to_local(&Vector3::from(cur[j as usize]));
                s.xs.push(x);
                s.ys.push(y);
                s.hs.push(h);
            }
        }
        let f = scale::select(
            &s.xs,
            &s.ys,
            &s.hs,
            self.radius,
            floor,
            scale::KAPPA * self.sigma,
            &mut s.scale,
        );
        if f >= 1.0 {
            return false;
        }
        let r2 = (f * self.radius).powi(2);
        for (k, &j) in union.iter().enumerate() {
            if s.keep[k] {
                let (x, y, _) = local.to_local(&Vector3::from(cur[j as usize]));
                if x * x + y * y > r2 {
                    s.keep[k] = false;
                }
            }
        }
        true
    }

    /// One point's update (design steps 1–9). Pure: reads `cur`, returns the new state.
    /// The steps: [`Self::frame`] (which neighbours count, and the normal),
    /// [`Self::resample`] (every channel's samples onto the grid, and its centre height),
    /// the step of Eq. 11 ([`Self::own_step`] or [`Self::consensus_step`]) and the move
    /// ([`Self::moved`]).
    #[allow(clippy::too_many_arguments)]
    fn update_point(
        &self,
        cur: &[[f64; 3]],
        lists: &NeighborLists,
        t: usize,
        g: usize,
        own: usize,
        prev_normal: &Vector3<f64>,
        origin: &[f64; 3],
        iteration: usize,
        normal_only: bool,
        neighbour_normals: &[Vector3<f64>],
        s: &mut Scratch,
    ) -> PointResult {
        let p = Vector3::from(cur[g]);
        let held = |status, normal, planarity, channels| PointResult {
            position: cur[g],
            normal,
            planarity,
            delta: 0.0,
            status,
            channels,
            thin_part: false,
            smaller_radius: false,
            scan_triangulated: 0,
            point_triangulated: 0,
        };
        // 0–1. The point's own sheet and face, and its frame.
        let Some(frame) = self.frame(
            cur,
            lists,
            t,
            g,
            prev_normal,
            iteration,
            normal_only,
            neighbour_normals,
            s,
        ) else {
            return held(Status::Degenerate, *prev_normal, 1.0, 0);
        };
        let est = frame.estimate;
        if normal_only {
            return held(Status::Moved, est.normal, est.planarity, 0);
        }
        // 2–5. Local coordinates, resampling, participation, centre heights.
        let local = LocalFrame::from_normal(p, est.normal);
        let smaller_radius = self.adaptive_radius
            && iteration > 0
            && self.smaller_radius(cur, lists, t, &local, frame.filter, neighbour_normals, s);
        let weighted = smaller_radius && self.relief_kernel > 0.0;
        self.resample(
            cur,
            lists,
            t,
            g,
            own,
            &local,
            frame.filter || smaller_radius,
            weighted,
            s,
        );
        let taking: u16 = s.takes_part.iter().filter(|&&b| b).count() as u16;

        // 6–9. Shared metric over the taking-part channels, Laplace–Beltrami, Eq. 11.
        let block = &self.block;
        let len = block.len();
        let channels = self.sensors.len();
        let views = (0..channels).filter(|&c| s.takes_part[c]).map(|c| Channel {
            values: &s.values[c * len..(c + 1) * len],
            present: &s.present[c * len..(c + 1) * len],
        });
        let metric = Metric::at_centre_stencil(
            views,
            block,
            self.params.flow.beta / self.spacing,
            &mut s.metric,
        );
        let step = match self.params.flow.update {
            UpdateMode::Own => self.own_step(&metric, own, s),
            UpdateMode::Consensus => self.consensus_step(&metric, own, &p, &est.normal, s),
        };
        let Some(delta) = step else {
            return held(Status::HeldNoCoverage, est.normal, est.planarity, taking);
        };
        // Fidelity: I_t = Δ_g I − λ (I − I⁰).
        let flow = &self.params.flow;
        let h0 = (p - Vector3::from(*origin)).dot(&est.normal);
        let delta = delta - flow.dt * flow.fidelity * h0;
        let q = self.moved(&p, delta, &est.normal, own);
        if !(delta.is_finite() && q.iter().all(|v| v.is_finite())) {
            return held(Status::NonFinite, est.normal, est.planarity, taking);
        }
        let (q, normal) = self
            .crease_snap(
                cur,
                lists.union(t),
                g,
                own,
                &q,
                &est.normal,
                iteration,
                neighbour_normals,
                &s.keep,
                frame.sheet_split.then_some(&s.sheet_keep[..]),
            )
            .unwrap_or((q, est.normal));
        PointResult {
            position: [q.x, q.y, q.z],
            normal,
            planarity: est.planarity,
            delta,
            status: Status::Moved,
            channels: taking,
            thin_part: frame.sheet_split,
            smaller_radius,
            scan_triangulated: 0,
            point_triangulated: 0,
        }
    }

    /// Step 10 at a crease (`normals.crease_snap`): where the neighbours the crease test
    /// left out form a second face, planes are fitted to both faces (the point's own: the
    /// neighbours it kept, `keep`), and a moved point `q` that lands nearer the other
    /// face's half-plane or past the edge line goes to the nearest point of the two
    /// half-planes (along its line of sight where it moves so), taking the other face's
    /// normal when it lands there. `None`: no crease, or `q` stays.
    #[allow(clippy::too_many_arguments)]
    fn crease_snap(
        &self,
        cur: &[[f64; 3]],
        union: &[u32],
        g: usize,
        own: usize,
        q: &Vector3<f64>,
        normal: &Vector3<f64>,
        iteration: usize,
        neighbour_normals: &[Vector3<f64>],
        keep: &[bool],
        on_sheet: Option<&[bool]>,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        use crate::flow::crease::{Crease, FacePlane, Nearest};
        let min_cos = self
            .crease_cos
            .filter(|_| iteration > 0 && self.crease_snap)?;
        let mine = union
            .iter()
            .zip(keep)
            .filter(|&(_, &k)| k)
            .map(|(&j, _)| Vector3::from(cur[j as usize]));
        // The other face: off the point's normal, and on its own sheet of a thin part.
        let others = || {
            union.iter().enumerate().filter(move |&(k, &j)| {
                let c = neighbour_normals[j as usize].dot(normal).abs();
                j as usize != g && c < min_cos && on_sheet.is_none_or(|keep| keep[k])
            })
        };
        let other = FacePlane::fit(others().map(|(_, &j)| Vector3::from(cur[j as usize])))?;
        let planar = |f: &FacePlane| f.rms <= CREASE_FACE_RMS * self.sigma;
        if other.count < CREASE_FACE_MIN || !planar(&other) {
            return None;
        }
        // A face, not scattered points with stray normals: most of its normals are its plane's.
        let agreeing = others()
            .filter(|&(_, &j)| neighbour_normals[j as usize].dot(&other.normal).abs() >= min_cos)
            .count();
        if (agreeing as f64) < CREASE_FACE_AGREEING * other.count as f64 {
            return None;
        }
        let mine = FacePlane::fit(mine).filter(|f| f.count >= CREASE_FACE_MIN && planar(f))?;
        let crease = Crease::new(mine, other, min_cos)?;
        let (target, part) = crease.nearest(q);
        if part == Nearest::First {
            return None;
        }
        let sensor = self.sensors[own];
        let moved = if self.line_of_sight[own] {
            let d = (q - sensor).normalize();
            let plane = &crease.planes()[1];
            let along = plane.normal.dot(&d);
            if part == Nearest::Second && along.abs() >= MIN_SIGHT_COS {
                q - (plane.height(q) / along) * d
            } else {
                q + (target - q).dot(&d) * d
            }
        } else {
            target
        };
        let n = if part == Nearest::Second {
            let n = crease.planes()[1].normal;
            if n.dot(&(sensor - moved)) < 0.0 {
                -n
            } else {
                n
            }
        } else {
            *normal
        };
        moved.iter().all(|v| v.is_finite()).then_some((moved, n))
    }

    /// Steps 0–1: which of the union's neighbours count (`s.keep`: the far side of a thin
    /// part split off, the robust plane's inliers, no neighbour across a crease) and the
    /// normal of the point's face from them. `None`: no normal (degenerate neighbours).
    /// With `normal_only` the mask is not built.
    #[allow(clippy::too_many_arguments)]
    fn frame(
        &self,
        cur: &[[f64; 3]],
        lists: &NeighborLists,
        t: usize,
        g: usize,
        prev_normal: &Vector3<f64>,
        iteration: usize,
        normal_only: bool,
        neighbour_normals: &[Vector3<f64>],
        s: &mut Scratch,
    ) -> Option<PointFrame> {
        let p = Vector3::from(cur[g]);
        // 0. Thin parts: the point's own sheet (`sheet_keep`), where the far side is split off.
        let union = lists.union(t);
        let sheet_split = self
            .wide
            .as_ref()
            .is_some_and(|w| self.split_sheet(cur, &p, union, w.union(t), prev_normal, s));
        let on_sheet = |k: usize| !sheet_split || s.sheet_keep[k];
        // 1. Frame from the union of all channels' neighbours (on the point's sheet).
        let est = match self.params.normals.method {
            NormalMethod::Pca => {
                let mut acc = CovarianceAccumulator::new(p);
                for (k, &j) in union.iter().enumerate() {
                    if on_sheet(k) {
                        acc.add(&Vector3::from(cur[j as usize]));
                    }
                }
                acc.pca_normal(prev_normal)
            }
            NormalMethod::Robust => {
                s.relative.clear();
                s.rel_index.clear();
                for (k, &j) in union.iter().enumerate() {
                    if on_sheet(k) {
                        s.relative.push(Vector3::from(cur[j as usize]) - p);
                        s.rel_index.push(k as u32);
                    }
                }
                let nrm = &self.params.normals;
                // Seeded by the point's neighbourhood (its fixed neighbour lists), not its
                // index: coincident copies of a point then draw the same subsets and stay
                // together, and the seed is independent of coordinates and threads.
                let key = union.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &j| {
                    (h ^ j as u64).wrapping_mul(0x0000_0100_0000_01b3)
                });
                let mut rng = Rng::new(point_seed(nrm.seed, key, iteration as u64));
                // The inlier threshold's floor: the noise, or the scans' disagreement where
                // it is larger, so that another scan offset by it is not cut away before
                // the fusion weighs it.
                let floor = self.sigma.max(self.fusion_scale);
                let est = robust_normal(
                    &s.relative,
                    floor,
                    &nrm.robust(),
                    &mut rng,
                    prev_normal,
                    &mut s.robust,
                );
                if nrm.inliers_only && est.is_some() {
                    s.keep.clear();
                    s.keep.resize(union.len(), false);
                    for &j in s.robust.inliers() {
                        s.keep[s.rel_index[j as usize] as usize] = true;
                    }
                }
                est
            }
        };
        let estimate = est?;
        if normal_only {
            return Some(PointFrame {
                estimate,
                filter: false,
                sheet_split,
            });
        }
        let inliers =
            self.params.normals.method == NormalMethod::Robust && self.params.normals.inliers_only;
        if sheet_split && !inliers {
            s.keep.clear();
            s.keep.extend_from_slice(&s.sheet_keep);
        }
        // Creases: a neighbour whose normal (last iteration's) is more than
        // `normals.crease_angle` from the point's lies on another face; it leaves every
        // channel's fit and resampling (the first iteration has no normals yet).
        let crease = self.crease_cos.filter(|_| iteration > 0);
        if let Some(min_cos) = crease {
            if !(inliers || sheet_split) {
                s.keep.clear();
                s.keep.resize(union.len(), true);
            }
            for (k, &j) in union.iter().enumerate() {
                let n = neighbour_normals[j as usize];
                if j as usize != g && n.dot(&estimate.normal).abs() < min_cos {
                    s.keep[k] = false;
                }
            }
        }
        Some(PointFrame {
            estimate,
            filter: inliers || sheet_split || crease.is_some(),
            sheet_split,
        })
    }

    /// Steps 2–5 for every channel: its samples among the kept neighbours in the point's
    /// `local` frame, resampled onto the grid block (`s.values`, `s.present`), whether it
    /// takes part in the metric (`s.takes_part`), its centre height (`s.height`) and its
    /// sample count (`s.count`).
    #[allow(clippy::too_many_arguments)]
    fn resample(
        &self,
        cur: &[[f64; 3]],
        lists: &NeighborLists,
        t: usize,
        g: usize,
        own: usize,
        local: &LocalFrame,
        filter: bool,
        weighted: bool,
        s: &mut Scratch,
    ) {
        // The relief kernel's exponent per squared distance (`neighbors.relief_kernel`).
        let kernel = -1.0 / (self.relief_kernel * self.radius).powi(2);
        let block = &self.block;
        let nb = block.nb;
        let len = block.len();
        let flow = &self.params.flow;
        let quadric_heights = flow.update == UpdateMode::Consensus
            && flow.consensus_heights == ConsensusHeights::Quadric;
        let mut union_pos = 0;
        for (c, list) in lists.per_scan(t).enumerate() {
            s.takes_part[c] = false;
            s.height[c] = None;
            s.xs.clear();
            s.ys.clear();
            s.hs.clear();
            s.ws.clear();
            s.mesh_keys.clear();
            let mut bbox = [
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ];
            for &j in list {
                let kept = !filter || s.keep[union_pos] || j as usize == g;
                union_pos += 1;
                if !kept {
                    continue;
                }
                let (x, y, h) = local.to_local(&Vector3::from(cur[j as usize]));
                if !self.meshes.is_empty() {
                    s.mesh_keys.push((j, s.xs.len() as u32));
                }
                s.xs.push(x);
                s.ys.push(y);
                s.hs.push(h);
                if weighted {
                    s.ws.push((kernel * (x * x + y * y)).exp());
                }
                bbox = [
                    bbox[0].min(x),
                    bbox[1].max(x),
                    bbox[2].min(y),
                    bbox[3].max(y),
                ];
            }
            s.count[c] = s.xs.len();
            let ws = weighted.then_some(&s.ws[..]);
            if s.xs.is_empty() {
                continue;
            }
            // Another scan whose samples' bounding box misses a centre-stencil node cannot
            // take part (its hull misses that node): its grid would never be read.
            let h1 = self.spacing;
            if c != own
                && self.params.grid.interpolation == Interpolation::Linear
                && !(bbox[0] <= -h1 && bbox[1] >= h1 && bbox[2] <= -h1 && bbox[3] >= h1)
            {
                if quadric_heights {
                    s.height[c] = self.fitted_height(&s.xs, &s.ys, &s.hs, ws);
                }
                continue;
            }
            let values = &mut s.values[c * len..(c + 1) * len];
            let present = &mut s.present[c * len..(c + 1) * len];
            match self.params.grid.interpolation {
                Interpolation::Linear => {
                    // The scan's own triangles among the kept samples where they cover the
                    // centre stencil; else a triangulation of the samples here.
                    let mut covered = false;
                    if let Some(mesh) = self.meshes.get(c).and_then(Option::as_ref) {
                        // Coincident copies as one vertex: whichever of them is kept.
                        for key in &mut s.mesh_keys {
                            key.0 = mesh.canonical(key.0);
                        }
                        s.mesh_keys.sort_unstable();
                        s.mesh_keys.dedup_by_key(|key| key.0);
                        s.mesh_tris.clear();
                        mesh.triangles_among(&s.mesh_keys, &mut s.mesh_tris);
                        scan_mesh::rasterise(
                            &s.xs,
                            &s.ys,
                            &s.hs,
                            &s.mesh_tris,
                            self.spacing,
                            nb,
                            &self.read,
                            values,
                            present,
                        );
                        covered = Channel { values, present }.takes_part(block);
                        s.scan_triangulated += u16::from(covered);
                    }
                    if !covered {
                        s.point_triangulated += 1;
                        s.interpolator.interpolate_nodes(
                            &s.xs,
                            &s.ys,
                            &s.hs,
                            self.spacing,
                            nb,
                            &self.read,
                            values,
                            present,
                        );
                    }
                }
                Interpolation::Splat => {
                    let bw = self.bandwidth[c];
                    splat_block(
                        &s.xs,
                        &s.ys,
                        &s.hs,
                        self.spacing,
                        nb,
                        bw,
                        2.0 * bw,
                        0.1,
                        values,
                        present,
                    )
                }
            }
            if c == own {
                // The own channel's centre is the point itself.
                values[block.centre()] = 0.0;
                present[block.centre()] = true;
                fill_centre_from_plane(&s.xs, &s.ys, &s.hs, block, self.spacing, values, present);
            }
            let ch = Channel { values, present };
            s.takes_part[c] = ch.takes_part(block);
            s.height[c] = if c == own {
                // The own scan's fit includes the point itself; refused, the point stands.
                let fit = (quadric_heights && flow.own_height == OwnHeight::Quadric)
                    .then(|| self.fitted_height(&s.xs, &s.ys, &s.hs, ws))
                    .flatten();
                Some(fit.unwrap_or(0.0))
            } else if quadric_heights {
                self.fitted_height(&s.xs, &s.ys, &s.hs, ws)
            } else if s.takes_part[c] {
                Some(values[block.centre()])
            } else {
                None
            };
        }
    }

    /// Eq. 11 with the point's own scan evolving (`flow.update: own`): `dt · Δ_g` of its
    /// channel. `None` where that channel does not take part.
    fn own_step(&self, metric: &Metric, own: usize, s: &Scratch) -> Option<f64> {
        if !s.takes_part[own] {
            return None;
        }
        let len = self.block.len();
        let own_view = Channel {
            values: &s.values[own * len..(own + 1) * len],
            present: &s.present[own * len..(own + 1) * len],
        };
        Some(self.params.flow.dt * metric.laplace_beltrami(&own_view, &self.block))
    }

    /// Eq. 11 in consensus (`flow.update: consensus`): every channel's centre height plus
    /// its own `dt · Δ_g` step, weighted (scan weight, sample count with quadric heights,
    /// incidence when asked) and fused (the biweight with `robust` fusion). `None` where
    /// no channel gives the point a height.
    fn consensus_step(
        &self,
        metric: &Metric,
        own: usize,
        p: &Vector3<f64>,
        normal: &Vector3<f64>,
        s: &mut Scratch,
    ) -> Option<f64> {
        let block = &self.block;
        let len = block.len();
        let channels = self.sensors.len();
        let flow = &self.params.flow;
        let quadric_heights = flow.consensus_heights == ConsensusHeights::Quadric;
        let (mut num, mut den) = (0.0, 0.0);
        s.fuse_h.clear();
        s.fuse_v.clear();
        s.fuse_w.clear();
        for c in 0..channels {
            let Some(h) = s.height[c] else { continue };
            if c != own && !quadric_heights && !s.takes_part[c] {
                continue;
            }
            let step = if s.takes_part[c] {
                let view = Channel {
                    values: &s.values[c * len..(c + 1) * len],
                    present: &s.present[c * len..(c + 1) * len],
                };
                flow.dt * metric.laplace_beltrami(&view, block)
            } else {
                0.0
            };
            let mut wgt = self.weights[c]
                * if quadric_heights {
                    s.count[c] as f64
                } else {
                    1.0
                };
            if self.params.fusion.incidence {
                wgt *= self.incidence_cos(c, p, normal);
            }
            num += wgt * (h + step);
            den += wgt;
            s.fuse_h.push(h);
            s.fuse_v.push(h + step);
            s.fuse_w.push(wgt);
        }
        if quadric_heights && self.fusion_scale > 0.0 && s.fuse_h.len() > 1 {
            // Robust fusion: the biweight factors of the heights weigh (H_c + step).
            fusion::biweight(
                &s.fuse_h,
                &s.fuse_w,
                self.fusion_scale,
                self.params.fusion.cutoff,
                &mut s.fuse_f,
                &mut s.fuse_order,
            );
            (num, den) = (0.0, 0.0);
            for k in 0..s.fuse_h.len() {
                let w = s.fuse_w[k] * s.fuse_f[k];
                num += w * s.fuse_v[k];
                den += w;
            }
        }
        let others = (0..channels).any(|c| c != own && s.height[c].is_some());
        if !(s.takes_part[own] || (quadric_heights && others)) || den <= 0.0 {
            return None;
        }
        Some(num / den)
    }

    /// The point moved by `delta` along `normal`, or along its line of sight (by
    /// `delta / cos θ`) where its scan moves that way and the ray is not grazing.
    fn moved(
        &self,
        p: &Vector3<f64>,
        delta: f64,
        normal: &Vector3<f64>,
        own: usize,
    ) -> Vector3<f64> {
        if !self.line_of_sight[own] {
            return p + delta * normal;
        }
        let sight = p - self.sensors[own];
        let len = sight.norm();
        let cos = if len > 0.0 {
            sight.dot(normal) / len
        } else {
            0.0
        };
        if cos.abs() >= MIN_SIGHT_COS {
            p + (delta / cos) * (sight / len)
        } else {
            p + delta * normal
        }
    }
}

/// One point's update in isolation, at the input positions (the first
/// iteration's work for that point): for benchmarks of the per-point kernel
/// (frame, resampling of every channel, metric, step) without the driver.
pub struct KernelBench {
    flow: Flow,
    lists: NeighborLists,
    positions: Vec<[f64; 3]>,
    target_points: Vec<(u32, u16)>,
    normals: Vec<Vector3<f64>>,
    scratch: Scratch,
}

impl KernelBench {
    /// Does the once-per-job work of [`denoise`] (trees, σ, scales, lists).
    pub fn new(
        scans: &[ScanInput<'_>],
        targets: &[usize],
        params: &Params,
    ) -> Result<Self, PipelineError> {
        let st = setup(scans, targets, params, &Silent)?;
        let mut flow = Flow::new(
            scans,
            params,
            &st.g.scales,
            st.g.sigma,
            &st.g.sigma_per_scan,
            &st.g.line_of_sight,
            st.g.disagreement,
        );
        flow.meshes = st.meshes;
        let normals =
            st.g.target_points
                .iter()
                .map(|&(g, c)| {
                    let d = flow.sensors[c as usize] - Vector3::from(st.g.all[g as usize]);
                    d.try_normalize(0.0).unwrap_or_else(Vector3::z)
                })
                .collect();
        let scratch = Scratch::new(scans.len(), &flow.block);
        Ok(KernelBench {
            flow,
            lists: st.lists,
            positions: st.g.all,
            target_points: st.g.target_points,
            normals,
            scratch,
        })
    }

    /// Number of target points.
    pub fn len(&self) -> usize {
        self.target_points.len()
    }

    /// Whether there are no target points (never, for a successful `new`).
    pub fn is_empty(&self) -> bool {
        self.target_points.is_empty()
    }

    /// Mean number of neighbour-list entries per target point.
    pub fn mean_neighbors(&self) -> f64 {
        self.lists.entries() as f64 / self.len().max(1) as f64
    }

    /// Target point `t`'s updated position (not stored).
    pub fn update(&mut self, t: usize) -> [f64; 3] {
        let (g, own) = self.target_points[t];
        let g = g as usize;
        let origin = self.positions[g];
        self.flow
            .update_point(
                &self.positions,
                &self.lists,
                t,
                g,
                own as usize,
                &self.normals[t],
                &origin,
                0,
                false,
                &[],
                &mut self.scratch,
            )
            .position
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::NoiseSigma;
    use crate::synthetic::Rng;

    fn run_one(points: &[[f64; 3]], sensor: [f64; 3], params: &Params) -> Outcome {
        let scans = [ScanInput {
            name: "s",
            points,
            sensor,
            rotation: IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        }];
        denoise(&scans, &[0], params, &Silent).unwrap()
    }

    fn pure_flow(beta: f64, iterations: usize, update: UpdateMode) -> Params {
        let mut p = Params::default();
        p.noise_sigma = NoiseSigma::Given(1e-9);
        p.flow.beta = beta;
        p.flow.iterations = iterations;
        p.flow.fidelity = 0.0;
        p.flow.update = update;
        p
    }

    /// A jittered grid on a plane through `origin` with normal `n`.
    fn plane(
        n: Vector3<f64>,
        origin: Vector3<f64>,
        side: usize,
        h: f64,
        rng: &mut Rng,
    ) -> Vec<[f64; 3]> {
        let f = LocalFrame::from_normal(origin, n);
        let mut out = Vec::new();
        for i in 0..side {
            for j in 0..side {
                let x = (i as f64 - side as f64 / 2.0 + 0.3 * rng.uniform()) * h;
                let y = (j as f64 - side as f64 / 2.0 + 0.3 * rng.uniform()) * h;
                let p = f.origin + x * f.u + y * f.v;
                out.push([p.x, p.y, p.z]);
            }
        }
        out
    }

    /// `flow.last_step` s moves each point s of the way from where the second-to-last
    /// iteration left it to where a whole last step would take it; 1 is the whole step.
    #[test]
    fn the_last_step_is_the_given_share_of_the_last_update() {
        let mut rng = Rng::new(3);
        let mut pts = plane(Vector3::z(), Vector3::zeros(), 24, 0.01, &mut rng);
        for p in &mut pts {
            p[2] += 0.002 * rng.normal();
        }
        let sensor = [0.05, -0.02, 1.0];
        let mut p = Params::default();
        p.noise_sigma = NoiseSigma::Given(0.002);
        let run = |iterations: usize, last_step: f64| {
            let mut q = p;
            q.flow.iterations = iterations;
            q.flow.last_step = crate::params::LastStep::Given(last_step);
            run_one(&pts, sensor, &q).positions.remove(0)
        };
        let one = run(1, 0.5);
        assert_eq!(one, run(1, 1.0), "one iteration is always a whole step");
        let whole = run(2, 1.0);
        let half = run(2, 0.5);
        let quarter = run(2, 0.25);
        let mut moved = 0;
        for k in 0..pts.len() {
            for (s, got) in [(0.5, half[k]), (0.25, quarter[k])] {
                for c in 0..3 {
                    let want = one[k][c] + s * (whole[k][c] - one[k][c]);
                    assert!((got[c] - want).abs() <= 1e-15, "{k}: {got:?} vs {want}");
                }
            }
            moved += usize::from(whole[k] != one[k]);
        }
        assert!(
            moved > pts.len() / 2,
            "the last update moved {moved} points"
        );
    }

    /// Regression: a point whose neighbourhood has no robust plane (a cluster of
    /// coincident points) after one that had one used to index the earlier point's
    /// inliers and panic. Now it is held with its normal flagged, and the rest move.
    #[test]
    fn robust_normals_hold_points_without_a_plane() {
        let mut rng = Rng::new(8);
        let mut pts = plane(Vector3::z(), Vector3::zeros(), 30, 0.01, &mut rng);
        pts.extend(std::iter::repeat_n([5.0, 5.0, 0.0], 40));
        let mut p = Params::default();
        p.noise_sigma = NoiseSigma::Given(0.001);
        p.normals.method = NormalMethod::Robust;
        let out = run_one(&pts, [0.0, 0.0, 1.0], &p);
        let last = out.report.iterations.last().unwrap();
        assert!(last.degenerate_normal >= 40, "{last:?}");
        assert!(out.positions[0].iter().flatten().all(|v| v.is_finite()));
        assert!(out.unstable[0][pts.len() - 1]);
    }

    #[test]
    fn noiseless_plane_does_not_move() {
        let mut rng = Rng::new(3);
        for n in [
            Vector3::z(),
            Vector3::new(0.3, -0.8, 0.5).normalize(),
            Vector3::new(1.0, 1.0, 0.0).normalize(),
        ] {
            let origin = Vector3::new(10.0, -4.0, 2.5);
            let pts = plane(n, origin, 30, 0.01, &mut rng);
            for update in [UpdateMode::Own, UpdateMode::Consensus] {
                let mut params = pure_flow(10.0, 3, update);
                params.flow.fidelity = 0.2;
                let out = run_one(&pts, (origin + n).into(), &params);
                for (a, b) in pts.iter().zip(&out.positions[0]) {
                    let d = (Vector3::from(*a) - Vector3::from(*b)).norm();
                    assert!(d < 1e-12, "moved by {d}");
                }
                for m in &out.normals[0] {
                    assert!((Vector3::from(*m) - n).norm() < 1e-9);
                }
            }
        }
    }

    /// One noisy scan of a plane: with `own_height: quadric` the point's own scan averages
    /// it with its neighbours, with `point` only the flow's grid Laplacian smooths it.
    #[test]
    fn own_quadric_height_smooths_a_single_scan_more_than_the_point() {
        let mut rng = Rng::new(11);
        let sigma = 0.003;
        let mut pts = plane(Vector3::z(), Vector3::zeros(), 40, 0.01, &mut rng);
        for p in &mut pts {
            p[2] += sigma * rng.normal();
        }
        let rms = |own_height| {
            let mut params = Params::default();
            params.noise_sigma = NoiseSigma::Given(sigma);
            params.flow.own_height = own_height;
            let out = run_one(&pts, [0.0, 0.0, 1.0], &params);
            let inner: Vec<f64> = out.positions[0]
                .iter()
                .filter(|p| p[0].abs() < 0.1 && p[1].abs() < 0.1)
                .map(|p| p[2] * p[2])
                .collect();
            (inner.iter().sum::<f64>() / inner.len() as f64).sqrt() / sigma
        };
        let (point, quadric) = (rms(OwnHeight::Point), rms(OwnHeight::Quadric));
        assert!(
            quadric < 0.7 * point,
            "rms/σ: point {point:.3}, quadric {quadric:.3}"
        );
    }

    /// Fibonacci-lattice sample of a sphere of radius `rho` at the origin.
    fn sphere(n: usize, rho: f64) -> Vec<[f64; 3]> {
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                [rho * r * a.cos(), rho * r * a.sin(), rho * z]
            })
            .collect()
    }

    #[test]
    fn noiseless_sphere_of_radius_20r_barely_shrinks() {
        // σ = 0.01 makes R = 5σ = ρ / 20; the lattice is dense enough that
        // R > r_kmin (sample spacing ≈ 0.22 R). With R = r_kmin instead, the
        // linear interpolant's kink at the pinned centre makes the step about
        // 1.4e-3 R (docs/algorithm.md).
        let rho = 1.0;
        let pts = sphere(100_000, rho);
        for update in [UpdateMode::Own, UpdateMode::Consensus] {
            let iterations = 3;
            let mut params = pure_flow(2.0, iterations, update);
            params.noise_sigma = NoiseSigma::Given(0.01);
            let out = run_one(&pts, [0.0, 0.0, 5.0], &params);
            let r = out.report.scales.radius;
            assert!((rho / r - 20.0).abs() < 1e-9, "ρ/R = {}", rho / r);
            let mean_shrink: f64 = out.positions[0]
                .iter()
                .map(|p| (rho - Vector3::from(*p).norm()).abs())
                .sum::<f64>()
                / pts.len() as f64;
            let per_iteration = mean_shrink / iterations as f64;
            eprintln!(
                "{update:?}: sphere ρ = 20 R moves {:.2e} R per iteration",
                per_iteration / r
            );
            assert!(
                per_iteration < 1e-3 * r,
                "{update:?}: {per_iteration:e} vs R = {r:e}"
            );
        }
    }

    /// Mean height difference across the step between |x| < R/2 on either side.
    fn step_contrast(points: &[[f64; 3]], r: f64) -> f64 {
        let side = |pos: bool| {
            let v: Vec<f64> = points
                .iter()
                .filter(|p| {
                    p[1].abs() < 0.3
                        && if pos {
                            p[0] > 0.0 && p[0] < r / 2.0
                        } else {
                            p[0] < 0.0 && p[0] > -r / 2.0
                        }
                })
                .map(|p| p[2])
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        side(true) - side(false)
    }

    #[test]
    fn step_edge_survives_large_beta() {
        let mut rng = Rng::new(11);
        let h = 0.01;
        let mut pts = plane(Vector3::z(), Vector3::zeros(), 80, h, &mut rng);
        let step = 0.01;
        for p in pts.iter_mut() {
            if p[0] > 0.0 {
                p[2] += step;
            }
        }
        // The metric's effect alone: PCA normals, whose frames straddle the step.
        let mut contrast = Vec::new();
        for beta in [0.0, 10.0] {
            let mut p = pure_flow(beta, 10, UpdateMode::Own);
            p.normals.method = NormalMethod::Pca;
            let out = run_one(&pts, [0.0, 0.0, 5.0], &p);
            contrast.push(step_contrast(&out.positions[0], out.report.scales.radius));
        }
        // Robust normals with inlier-only resampling (the default) keep it even at β = 0.
        let out = run_one(&pts, [0.0, 0.0, 5.0], &pure_flow(0.0, 10, UpdateMode::Own));
        let robust = step_contrast(&out.positions[0], out.report.scales.radius);
        assert!(
            robust > 0.95 * step,
            "robust normals, β = 0: contrast {robust}"
        );
        eprintln!(
            "step contrast after 10 iterations: β = 0 {:.5}, β = 10 {:.5} (input {step})",
            contrast[0], contrast[1]
        );
        assert!(
            contrast[1] > contrast[0] * 1.2,
            "contrast β=0: {}, β=10: {}",
            contrast[0],
            contrast[1]
        );
    }

    /// Two scans of ridges finer than R (wavelength 3 R, slopes up to 40°): with the
    /// adaptive radius they keep more of their height. Where R is the sample floor `r_kmin`
    /// (sparser scans of the same ridges) and on a noisy plane, whose normals never spread
    /// by 15°, it changes nothing at all.
    #[test]
    fn adaptive_radius_keeps_relief_finer_than_r_and_leaves_a_plane_alone() {
        let (lambda, sigma) = (0.03, 0.002);
        let wave = |x: f64| (std::f64::consts::TAU * x / lambda).cos();
        // 60 × 60 samples, spacing `h`, of `amp · wave(x)` with depth noise σ.
        let scan = |seed: u64, amp: f64, h: f64| {
            let mut rng = Rng::new(seed);
            let mut v = Vec::new();
            for i in 0..60 {
                for j in 0..60 {
                    let (x, y) = (
                        (i as f64 + 0.5 * (rng.uniform() - 0.5)) * h,
                        (j as f64 + 0.5 * (rng.uniform() - 0.5)) * h,
                    );
                    v.push([x, y, amp * wave(x) + sigma * rng.normal()]);
                }
            }
            v
        };
        let run_with = |pts: &[Vec<[f64; 3]>; 2], mode: AdaptiveRadius, kernel: f64| {
            let mut p = Params::default();
            p.noise_sigma = NoiseSigma::Given(sigma);
            p.neighbors.adaptive_radius = mode;
            p.neighbors.relief_kernel = kernel;
            p.registration = crate::params::RegistrationMode::Off;
            let scans: Vec<ScanInput> = pts
                .iter()
                .zip([[0.06, 0.06, 1.0], [0.1, 0.06, 1.0]])
                .map(|(points, sensor)| ScanInput {
                    name: "s",
                    points,
                    sensor,
                    rotation: IDENTITY_ROTATION,
                    weight: None,
                    sigma: None,
                })
                .collect();
            denoise(&scans, &[0, 1], &p, &Silent).unwrap()
        };
        let run = |pts: &[Vec<[f64; 3]>; 2], mode: AdaptiveRadius| {
            run_with(pts, mode, Params::default().neighbors.relief_kernel)
        };
        let both = |pts: &[Vec<[f64; 3]>; 2]| {
            (run(pts, AdaptiveRadius::Off), run(pts, AdaptiveRadius::On))
        };
        let shrunk = |out: &Outcome| out.report.iterations.last().unwrap().smaller_radius;
        // Dense: R = 5σ = 0.01, about 2.2 × r_kmin.
        let amp = 0.004;
        let dense = [scan(1, amp, 0.002), scan(2, amp, 0.002)];
        let (off, on) = both(&dense);
        let unweighted = run_with(&dense, AdaptiveRadius::On, 0.0);
        let rms = |out: &Outcome| {
            let inner: Vec<f64> = out.positions[0]
                .iter()
                .filter(|q| (0.02..0.1).contains(&q[0]) && (0.02..0.1).contains(&q[1]))
                .map(|q| (q[2] - amp * wave(q[0])).powi(2))
                .collect();
            (inner.iter().sum::<f64>() / inner.len() as f64).sqrt()
        };
        eprintln!(
            "ridges: RMS off {:.6}, on {:.6}, on without the relief kernel {:.6} (σ {sigma}, R {:.4}, r_kmin {:.4}); {} points within less than R",
            rms(&off),
            rms(&on),
            rms(&unweighted),
            on.report.scales.radius,
            on.report.scales.r_kmin,
            shrunk(&on)
        );
        assert!(shrunk(&on) > 0);
        // The relief kernel weighs the nearest samples most within the smaller radius.
        assert!(
            rms(&on) < 0.95 * rms(&unweighted),
            "kernel {} unweighted {}",
            rms(&on),
            rms(&unweighted)
        );
        assert!(
            rms(&on) < 0.8 * rms(&off),
            "on {} off {}",
            rms(&on),
            rms(&off)
        );
        // Sparse: R = r_kmin, the floor the radius never goes below.
        let (off, on) = both(&[scan(1, amp, 0.006), scan(2, amp, 0.006)]);
        assert_eq!(on.report.scales.radius, on.report.scales.r_kmin);
        assert_eq!(on.positions, off.positions);
        let (off, on) = both(&[scan(3, 0.0, 0.002), scan(4, 0.0, 0.002)]);
        let flat = |out: &Outcome| {
            let z: Vec<f64> = out.positions[0].iter().map(|q| q[2] * q[2]).collect();
            (z.iter().sum::<f64>() / z.len() as f64).sqrt()
        };
        // Noise as large as the spacing spreads the first iterations' normals past 15° at a
        // few points; once they are smoothed the gate stays shut.
        let per_iteration: Vec<usize> = on
            .report
            .iterations
            .iter()
            .map(|i| i.smaller_radius)
            .collect();
        eprintln!(
            "plane: RMS off {:.6}, on {:.6}; points within less than R per iteration {per_iteration:?}",
            flat(&off),
            flat(&on)
        );
        assert!(per_iteration[2..].iter().all(|&n| n == 0));
        assert!(flat(&on) < 1.02 * flat(&off));
    }

    #[test]
    fn same_result_for_any_thread_count() {
        let mut rng = Rng::new(5);
        let mut pts = sphere(3000, 1.0);
        for p in pts.iter_mut() {
            for v in p.iter_mut() {
                *v += 0.01 * rng.normal();
            }
        }
        let mut params = Params::default();
        params.flow.iterations = 3;
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| run_one(&pts, [0.0, 0.0, 5.0], &params))
        };
        let (a, b) = (run(1), run(2));
        let bits = |o: &Outcome| {
            o.positions[0]
                .iter()
                .flat_map(|p| p.map(f64::to_bits))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_eq!(a.report.sigma.to_bits(), b.report.sigma.to_bits());
    }

    /// Tiles with the halo [`Flow::halo`] computes give the whole job's bits (positions,
    /// normals, flags); a halo one list radius narrower does not, so the width is not
    /// loose by a whole step.
    #[test]
    fn tiles_with_their_halo_give_the_whole_jobs_bits_and_a_narrower_halo_does_not() {
        let mut rng = Rng::new(9);
        let mut pts = sphere(3000, 1.0);
        for p in pts.iter_mut() {
            for v in p.iter_mut() {
                *v += 0.01 * rng.normal();
            }
        }
        let mut params = Params::default();
        params.flow.iterations = 1;
        let scans = [ScanInput {
            name: "s",
            points: &pts,
            sensor: [0.0, 0.0, 5.0],
            rotation: IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        }];
        let whole = denoise(&scans, &[0], &params, &Silent).unwrap();
        let bits = |o: &Outcome| {
            let mut v: Vec<u64> = o.positions[0]
                .iter()
                .chain(&o.normals[0])
                .flat_map(|p| p.map(f64::to_bits))
                .collect();
            v.extend(o.unstable[0].iter().map(|&u| u64::from(u)));
            v
        };
        let _ = &mut params;
        let tiled = |params: &Params, narrower: f64| {
            let mut plan = plan(&scans, &[0], params, &Silent).unwrap();
            let halo = plan.halo();
            let sharpen = params.normals.crease_angle < 90.0;
            let (passes, hops) = if sharpen { (2, 6 + 1) } else { (3, 2) };
            assert_eq!((halo.passes, halo.hops()), (passes, hops));
            let size = 0.75;
            let layout = crate::tiles::layout(plan.input_positions(), size);
            assert!(layout.len() >= 8);
            let buckets =
                crate::tiles::StartBuckets::new(plan.rows(), size, |t| plan.start_position(t));
            let mut results = Vec::new();
            let mut halo_points = 0;
            for (cell, interior) in layout.cells.iter().zip(&layout.interior) {
                let (rows, mask) = buckets.tile_rows(*cell, interior, halo.width - narrower, |t| {
                    plan.start_position(t)
                });
                halo_points += rows.len() - interior.len();
                results.push(plan.run_tile(&rows, &mask, &Silent).unwrap());
            }
            assert!(
                halo_points < layout.len() * plan.rows(),
                "some tile leaves points out"
            );
            (plan.outcome(&scans, &[0], &results).unwrap(), halo.radius)
        };
        let (exact, radius) = tiled(&params, 0.0);
        assert!(
            bits(&exact) == bits(&whole),
            "tiled with the full halo differs"
        );
        assert_eq!(exact.report.iterations.len(), whole.report.iterations.len());
        assert_eq!(
            exact.report.iterations[0].moved,
            whole.report.iterations[0].moved
        );
        // The flow's positions depend on the filtered normals only through the crease
        // test's threshold, so on a smooth sphere the normals' chain does not reach as far
        // as the bound; with the filter off the positions' chain is all there is.
        let _ = radius;
        params.normals.crease_angle = 90.0;
        params.flow.iterations = 3;
        let whole = denoise(&scans, &[0], &params, &Silent).unwrap();
        let (exact, radius) = tiled(&params, 0.0);
        assert!(
            bits(&exact) == bits(&whole),
            "tiled with the full halo differs"
        );
        let (narrow, _) = tiled(&params, radius);
        assert!(
            bits(&narrow) != bits(&whole),
            "a halo one step narrower changed nothing"
        );
    }
}

#[cfg(test)]
mod triangulation_tests {
    use super::*;
    use crate::params::{NoiseSigma, Triangulation};
    use crate::synthetic::{ring_sensors, scan, Shape};

    /// A scan's noisy points and their noiseless originals.
    type View = (Vec<[f64; 3]>, Vec<[f64; 3]>);

    /// Each scan's own triangulation resamples most channels and denoises as well as a
    /// fresh triangulation per point (a cube: faces and creases), on any thread count.
    #[test]
    fn scan_triangles_denoise_as_well_as_per_point_ones() {
        let shape = Shape::Cube { half: 1.0 };
        let sigma = 0.01;
        let mut rng = Rng::new(11);
        let sensors = ring_sensors(4, 5.0, 0.4, 70, 0.6);
        let views: Vec<View> = sensors
            .iter()
            .map(|s| scan(&shape, s, sigma, &mut rng))
            .collect();
        let inputs: Vec<ScanInput<'_>> = views
            .iter()
            .zip(&sensors)
            .map(|((noisy, _), s)| ScanInput {
                name: "v",
                points: noisy,
                sensor: s.position,
                rotation: IDENTITY_ROTATION,
                weight: None,
                sigma: None,
            })
            .collect();
        let targets: Vec<usize> = (0..inputs.len()).collect();
        let run = |triangulation, threads| {
            let mut params = Params::default();
            params.noise_sigma = NoiseSigma::Given(sigma);
            params.grid.triangulation = triangulation;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| denoise(&inputs, &targets, &params, &Silent).unwrap())
        };
        let rms = |o: &Outcome| {
            let (mut sum, mut n) = (0.0, 0usize);
            for (out, (_, clean)) in o.positions.iter().zip(&views) {
                for (p, q) in out.iter().zip(clean) {
                    sum += (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
                    n += 1;
                }
            }
            (sum / n as f64).sqrt()
        };
        let (scan_run, point_run) = (run(Triangulation::Scan, 2), run(Triangulation::Point, 2));
        let last = |o: &Outcome| o.report.iterations.last().cloned().unwrap();
        let (a, b) = (last(&scan_run), last(&point_run));
        let share =
            a.scan_triangulated as f64 / (a.scan_triangulated + a.point_triangulated) as f64;
        let (ra, rb) = (rms(&scan_run), rms(&point_run));
        eprintln!(
            "scan triangles for {share:.3} of the channels; RMS error scan {ra:.4e}, point {rb:.4e}"
        );
        assert!(share > 0.6, "{share}");
        assert_eq!(b.scan_triangulated, 0);
        let noisy = {
            let (mut sum, mut n) = (0.0, 0usize);
            for (p, q) in views.iter().flat_map(|(a, b)| a.iter().zip(b)) {
                sum += (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
                n += 1;
            }
            (sum / n as f64).sqrt()
        };
        assert!(ra < 0.6 * noisy, "{ra} vs noisy {noisy}");
        assert!((ra / rb - 1.0).abs() < 0.03, "{ra} vs {rb}");
        let bits = |o: &Outcome| {
            o.positions
                .iter()
                .flatten()
                .flat_map(|p| p.map(f64::to_bits))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&scan_run), bits(&run(Triangulation::Scan, 1)));
    }
}

#[cfg(test)]
mod weight_tests {
    use super::*;
    use crate::params::NoiseSigma;

    fn grid(z: f64, shift: f64) -> Vec<[f64; 3]> {
        let mut v = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                v.push([i as f64 * 0.01 + shift, j as f64 * 0.01 + shift, z]);
            }
        }
        v
    }

    /// Mean height of scan A after one consensus step towards scan B, 0.002 above it.
    fn pulled(sigma_b: Option<f64>, weight_b: Option<f64>) -> f64 {
        let (a, b) = (grid(0.0, 0.0), grid(0.002, 0.004));
        let mut params = Params::default();
        params.noise_sigma = NoiseSigma::Given(0.002);
        params.flow.iterations = 1;
        params.flow.fidelity = 0.0;
        // The fusion's weights, not the registration (which would move b onto a).
        params.registration = crate::params::RegistrationMode::Off;
        let scans = [
            ScanInput {
                name: "a",
                points: &a,
                sensor: [0.1, 0.1, 1.0],
                rotation: IDENTITY_ROTATION,
                weight: None,
                sigma: Some(0.002),
            },
            ScanInput {
                name: "b",
                points: &b,
                sensor: [0.1, 0.1, 1.0],
                rotation: IDENTITY_ROTATION,
                weight: weight_b,
                sigma: sigma_b,
            },
        ];
        let out = denoise(&scans, &[0], &params, &Silent).unwrap();
        let inner: Vec<f64> = out.positions[0]
            .iter()
            .filter(|p| (0.05..0.15).contains(&p[0]) && (0.05..0.15).contains(&p[1]))
            .map(|p| p[2])
            .collect();
        inner.iter().sum::<f64>() / inner.len() as f64
    }

    /// A 30 × 30 grid (spacing 0.01) at height `z` with depth noise σ, seeded.
    fn noisy_plane(z: f64, sigma: f64, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = Rng::new(seed);
        let mut v = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let jitter = [rng.uniform() - 0.5, rng.uniform() - 0.5];
                v.push([
                    (i as f64 + jitter[0] * 0.5) * 0.01,
                    (j as f64 + jitter[1] * 0.5) * 0.01,
                    z + sigma * rng.normal(),
                ]);
            }
        }
        v
    }

    /// Mean height of each scan's interior points (away from the grid border) after `params`.
    fn fused_heights(planes: &[Vec<[f64; 3]>], params: &Params) -> (Vec<f64>, Outcome) {
        let scans: Vec<ScanInput> = planes
            .iter()
            .map(|p| ScanInput {
                name: "s",
                points: p,
                sensor: [0.15, 0.15, 1.0],
                rotation: IDENTITY_ROTATION,
                weight: None,
                sigma: None,
            })
            .collect();
        let targets: Vec<usize> = (0..planes.len()).collect();
        let out = denoise(&scans, &targets, params, &Silent).unwrap();
        let means = out
            .positions
            .iter()
            .map(|ps| {
                let inner: Vec<f64> = ps
                    .iter()
                    .filter(|p| (0.07..0.22).contains(&p[0]) && (0.07..0.22).contains(&p[1]))
                    .map(|p| p[2])
                    .collect();
                inner.iter().sum::<f64>() / inner.len() as f64
            })
            .collect();
        (means, out)
    }

    fn fusion_params(sigma: f64) -> Params {
        let mut params = Params::default();
        params.noise_sigma = NoiseSigma::Given(sigma);
        params
    }

    /// A noiseless input (a CAD model's exact vertices) gets σ ≈ 0 and passes through.
    #[test]
    fn noiseless_input_passes_through_unchanged() {
        let mesh = crate::mesh::Mesh::cube(1.0, 30);
        let points: Vec<[f64; 3]> = mesh.vertices.clone();
        let mut params = Params::default();
        params.noise_sigma = NoiseSigma::Auto;
        let scans = [ScanInput {
            name: "cad",
            points: &points,
            sensor: [3.0, 4.0, 5.0],
            rotation: IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        }];
        let out = denoise(&scans, &[0], &params, &Silent).unwrap();
        assert!(out.report.noiseless, "σ = {}", out.report.sigma);
        assert_eq!(out.positions[0], points);
        assert!(out.report.iterations.is_empty());
        // Normals of face-interior vertices are the face normals.
        let k = points
            .iter()
            .position(|p| p[2] == 1.0 && p[0].abs() < 0.5 && p[1].abs() < 0.5)
            .unwrap();
        assert!(
            out.normals[0][k][2].abs() > 0.999,
            "{:?}",
            out.normals[0][k]
        );
    }

    /// Issue 17: two scans 8σ apart (more than their noise) are fused, not kept apart.
    #[test]
    fn two_scans_offset_by_8_sigma_meet_near_the_midpoint() {
        let sigma = 0.0005;
        let planes = [
            noisy_plane(0.0, sigma, 1),
            noisy_plane(8.0 * sigma, sigma, 2),
        ];
        // The fusion alone (registration would remove the offset before the flow; below).
        let mut fusion_only = fusion_params(sigma);
        fusion_only.registration = crate::params::RegistrationMode::Off;
        let (h, out) = fused_heights(&planes, &fusion_only);
        let mid = 4.0 * sigma;
        assert!(
            (h[0] - h[1]).abs() < sigma && (h[0] - mid).abs() < sigma && (h[1] - mid).abs() < sigma,
            "heights {h:?} (σ = {sigma}), disagreement {}",
            out.report.disagreement
        );
        assert!(
            out.report.disagreement > 6.0 * sigma,
            "{}",
            out.report.disagreement
        );
        // The first discretisation's 3σ guard keeps them apart.
        let mut guarded = fusion_only;
        guarded.fusion.mode = FusionMode::Guarded;
        let (g, _) = fused_heights(&planes, &guarded);
        assert!((g[1] - g[0]).abs() > 6.0 * sigma, "guarded: {g:?}");
        // The defaults (registration auto) bring them together as well.
        let (d, out) = fused_heights(&planes, &fusion_params(sigma));
        assert!(
            (d[0] - d[1]).abs() < sigma && (d[0] - mid).abs() < sigma,
            "defaults: {d:?}, {:?}",
            out.report.registration
        );
    }

    /// Issue 17: one scan 20σ off among five does not drag the other four.
    #[test]
    fn one_scan_offset_by_20_sigma_does_not_drag_four_others() {
        let sigma = 0.0005;
        let mut planes: Vec<_> = (0..4).map(|k| noisy_plane(0.0, sigma, 10 + k)).collect();
        let (alone, _) = fused_heights(&planes, &fusion_params(sigma));
        planes.push(noisy_plane(20.0 * sigma, sigma, 20));
        let (h, out) = fused_heights(&planes, &fusion_params(sigma));
        for k in 0..4 {
            assert!(
                h[k].abs() < 0.5 * sigma && (h[k] - alone[k]).abs() < 0.5 * sigma,
                "scan {k}: {} with the outlier scan, {} without (σ = {sigma}); disagreement {}",
                h[k],
                alone[k],
                out.report.disagreement
            );
        }
        assert!(
            out.report.disagreement < 2.0 * sigma,
            "{}",
            out.report.disagreement
        );
    }

    #[test]
    fn noisier_scans_weigh_less_unless_weighted_explicitly() {
        let equal = pulled(None, None);
        let noisy = pulled(Some(0.02), None);
        let forced = pulled(Some(0.02), Some(1.0));
        assert!(equal > 0.0005, "equal noise: {equal}");
        assert!(noisy < 0.05 * equal, "σ_b = 10 σ_a: {noisy} vs {equal}");
        assert!(
            (forced - equal).abs() < 1e-12,
            "explicit weight: {forced} vs {equal}"
        );
    }
}
