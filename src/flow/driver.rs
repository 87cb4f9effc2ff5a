//! The denoising driver: [`denoise`] runs a job; [`plan`] makes a tiled job's planning
//! pass, whose tiles [`Plan::run_tile`] runs and [`Plan::outcome`] joins. Once per job
//! (`flow::setup`) the noise level, the k-d trees, the scales of Eqs. 8–9 and the fixed
//! neighbour lists; then synchronous (Jacobi) iterations of the n-channel patch-space
//! Beltrami flow, in parallel (`flow::iterate`).
//!
//! Every iteration reads the positions of iteration t and writes iteration
//! t + 1 into a separate buffer, and every per-point computation is a pure
//! function of those positions, so the result is bit-identical whatever the
//! number of threads. This module does no I/O; callers see progress through
//! an [`Observer`].

use std::time::Instant;

use nalgebra::Vector3;
use serde::Serialize;

use crate::flow::iterate::Flow;
use crate::flow::outcome::{
    go_on, DenoiseReport, IterationStats, Observer, Outcome, PipelineError, PointState, ScanInput,
    StatSums, Status,
};
use crate::flow::setup::{globals, scan_meshes, setup, target_lists, Globals, Setup};
use crate::flow::taper::Taper;
pub use crate::flow::taper::Updates;
use crate::flow::unstructured::{is_unstructured, separates_thin_parts};
use crate::flow::{slab, twicing};
use crate::neighborhood::ScanIndex;
use crate::normals::UNSTABLE_PLANARITY;
use crate::params::{NoiseSigma, Params};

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
    let twice = flow_params.flow.iterations > 0
        && params.flow.twicing.resolve(
            is_unstructured(scans),
            every_scan(scans, targets),
            disagreement / sigma,
        );
    let start = if twice { all.clone() } else { Vec::new() };
    let mut run = flow.run(all, &target_points, &lists, None, None, observer);
    if run.cancelled {
        return Err(PipelineError::Cancelled);
    }
    let flow_weights = flow.weights.clone();
    let fusion_scale = flow.fusion_scale;
    timings.iterations_s = clock.elapsed().as_secs_f64();
    let (neighbor_entries, neighbor_bytes) = (lists.entries(), lists.bytes());
    drop(lists);
    drop(std::mem::take(&mut flow.meshes));
    let clock = Instant::now();
    let twicing = if twice {
        observer.phase("twicing");
        twice_flow(
            &flow,
            &mut run.positions,
            &start,
            &target_points,
            &run.normals,
        )
    } else {
        Vec::new()
    };
    timings.twicing_s = clock.elapsed().as_secs_f64();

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
            neighbor_entries,
            neighbor_bytes,
            iterations: run.stats,
            stopped_early: run.stopped_early,
            twicing,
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
    /// Rows its steps computed, and would have computed without the taper.
    pub updates: Updates,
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
    /// Whether tiles taper their halo (`flow::taper`): not where `flow.tol` may stop the
    /// passes early (tiled jobs refuse it), since the taper counts on every step running.
    taper: bool,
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
        taper: flow_params.flow.tol <= 0.0,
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

    /// Tiles from now on run every halo row at every step (to compare with the taper).
    #[cfg(test)]
    fn untapered(&mut self) {
        self.taper = false;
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
        let taper = self.taper.then(|| {
            Taper::new(
                &points,
                self.g.all.len(),
                &lists,
                wide.as_ref(),
                interior,
                self.flow.steps(),
            )
        });
        self.flow.wide = wide;
        let run = self.flow.run(
            self.g.all.clone(),
            &points,
            &lists,
            Some(interior),
            taper.as_ref(),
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
            updates: run.updates,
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
        let mut positions = g.all.clone();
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
        let twice = flow.params.flow.iterations > 0
            && flow.params.flow.twicing.resolve(
                unstructured,
                every_scan(scans, targets),
                g.disagreement / g.sigma,
            );
        let clock = Instant::now();
        let twicing = if twice {
            twice_flow(&flow, &mut positions, &g.all, &g.target_points, &normals)
        } else {
            Vec::new()
        };
        timings.twicing_s = clock.elapsed().as_secs_f64();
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
                twicing,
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

/// Whether every scan is among the `targets`.
fn every_scan(scans: &[ScanInput<'_>], targets: &[usize]) -> bool {
    (0..scans.len()).all(|c| targets.contains(&c))
}

/// `flow.twicing` on the flow's result `positions` (by global index; `start` the flow's
/// start positions, `normals` by target row), each point moving as the flow moves it.
fn twice_flow(
    flow: &Flow,
    positions: &mut [[f64; 3]],
    start: &[[f64; 3]],
    target_points: &[(u32, u16)],
    normals: &[Vector3<f64>],
) -> Vec<twicing::StageReport> {
    let rows: Vec<u32> = target_points.iter().map(|&(g, _)| g).collect();
    let step = |t: usize, p: &Vector3<f64>, h: f64| {
        let q = flow.moved(p, h, &normals[t], target_points[t].1 as usize);
        [q.x, q.y, q.z]
    };
    twicing::restore(positions, start, &rows, normals, &twicing::STAGES, &step)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::outcome::{Silent, IDENTITY_ROTATION};
    use crate::frame::LocalFrame;
    use crate::params::{AdaptiveRadius, NoiseSigma, NormalMethod, OwnHeight, UpdateMode};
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
        // The flow's own last step, without the twicing after it.
        p.flow.twicing = crate::params::Twicing::Off;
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
            // The radius and kernel alone (twicing would give some relief back after them).
            p.flow.twicing = crate::params::Twicing::Off;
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

    /// On a folded strip many halos long (tiles whose halos leave most of it out), the
    /// taper skips updates and still gives the whole job's bits, the bits of the same
    /// tiles run untapered; and with a halo too narrow for the whole job's bits, still
    /// those of the untapered tiles: the taper is exact for any halo.
    #[test]
    fn tapered_tiles_skip_halo_updates_and_give_the_untapered_bits() {
        let mut rng = Rng::new(4);
        let h = 0.01;
        let pts: Vec<[f64; 3]> = (0..200)
            .flat_map(|i| (0..16).map(move |j| (i, j)))
            .map(|(i, j)| {
                let x = (i as f64 + 0.3 * rng.uniform()) * h;
                let y = (j as f64 + 0.3 * rng.uniform()) * h;
                [x, y, 0.5 * (x - 1.0).abs() + 0.002 * rng.normal()]
            })
            .collect();
        let mut params = Params::default();
        params.noise_sigma = NoiseSigma::Given(0.002);
        params.flow.iterations = 2;
        params.normals.crease_filter_smooth = 1;
        let scans = [ScanInput {
            name: "s",
            points: &pts,
            sensor: [1.0, 0.5, 3.0],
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
            v.extend(o.last[0].iter().map(|l| u64::from(l.channels)));
            v
        };
        // `width`: the halo's width in R (`None`: the halo's own).
        let tiled = |tapered: bool, width: Option<f64>| {
            let mut plan = plan(&scans, &[0], &params, &Silent).unwrap();
            if !tapered {
                plan.untapered();
            }
            let halo = plan.halo();
            // The normals-only pass and 2 iterations; 2 filters of 1 + 1 steps.
            assert_eq!((halo.passes, halo.hops()), (3, 2 + 2 * 2));
            let size = 0.25;
            let layout = crate::tiles::layout(plan.input_positions(), size);
            assert!(layout.len() >= 8, "{} tiles", layout.len());
            let buckets =
                crate::tiles::StartBuckets::new(plan.rows(), size, |t| plan.start_position(t));
            let mut results = Vec::new();
            for (cell, interior) in layout.cells.iter().zip(&layout.interior) {
                let width = width.map_or(halo.width, |w| w * halo.radius);
                let (rows, mask) =
                    buckets.tile_rows(*cell, interior, width, |t| plan.start_position(t));
                assert!(
                    2 * rows.len() < plan.rows(),
                    "a tile takes {} of {} points",
                    rows.len(),
                    plan.rows()
                );
                let r = plan.run_tile(&rows, &mask, &Silent).unwrap();
                let u = r.updates;
                assert_eq!(u.points_full, (halo.passes * rows.len()) as u64);
                assert_eq!(u.filter_full, (2 * 2 * rows.len()) as u64);
                assert!(u.points <= u.points_full && u.filter <= u.filter_full);
                assert!(u.points >= (halo.passes * interior.len()) as u64);
                results.push(r);
            }
            let sum = |f: fn(&Updates) -> u64| results.iter().map(|r| f(&r.updates)).sum::<u64>();
            let updates = Updates {
                points: sum(|u| u.points),
                points_full: sum(|u| u.points_full),
                filter: sum(|u| u.filter),
                filter_full: sum(|u| u.filter_full),
            };
            (plan.outcome(&scans, &[0], &results).unwrap(), updates)
        };
        let (tapered, updates) = tiled(true, None);
        assert!(bits(&tapered) == bits(&whole), "tapered tiles differ");
        assert!(
            updates.points < updates.points_full && updates.filter < updates.filter_full,
            "{updates:?}"
        );
        let (untapered, full) = tiled(false, None);
        assert!(bits(&untapered) == bits(&whole), "untapered tiles differ");
        assert_eq!(
            (full.points, full.filter),
            (updates.points_full, updates.filter_full)
        );
        let (narrow, _) = tiled(true, Some(0.5));
        let (narrow_untapered, _) = tiled(false, Some(0.5));
        assert!(bits(&narrow) == bits(&narrow_untapered));
        assert!(
            bits(&narrow) != bits(&whole),
            "the narrow halo is wide enough"
        );
    }
}
