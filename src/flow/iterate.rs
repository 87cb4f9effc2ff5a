//! The iterations: [`Flow`] holds what is fixed for them, [`Flow::run`] runs the passes.
//! Each pass updates every target point from the positions of the pass before
//! ([`Flow::update_point`], in parallel work units), then moves the points, counts what
//! happened, filters the normals between passes (the crease test sharpened) and stops at
//! `tol`.

use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::beltrami::Block;
use crate::flow::driver::Halo;
use crate::flow::face_normals;
use crate::flow::outcome::{IterationStats, Observer, PointState, ScanInput, StatSums, Status};
use crate::flow::setup::CHUNK;
use crate::flow::taper::{Taper, Updates};
use crate::flow::unstructured::is_unstructured;
use crate::flow::update::{PointResult, Scratch};
use crate::grid::scan_mesh::ScanMesh;
use crate::neighborhood::{NeighborLists, Scales};
use crate::params::{AdaptiveRadius, CreaseSharpen, CreaseSnap, FusionMode, Params};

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

/// Per-job constants of the iterations.
pub(super) struct Flow {
    pub(super) params: Params,
    pub(super) block: Block,
    /// [`Block::read_mask`]: the only nodes resampled.
    pub(super) read: Vec<bool>,
    /// Node spacing `s = 2R / (M − 1)`, world units.
    pub(super) spacing: f64,
    pub(super) radius: f64,
    /// `r_kmin`: the adaptive radius's floor (Eq. 8's).
    pub(super) r_kmin: f64,
    pub(super) sigma: f64,
    /// Largest |H_c| a quadric fit may give: 3σ (`fusion.mode: guarded`) or R (`robust`,
    /// which weighs the heights against each other instead).
    pub(super) height_limit: f64,
    /// `robust` fusion: the biweight's scale `max(σ, disagreement)`, world units; 0 for `guarded`.
    pub(super) fusion_scale: f64,
    pub(super) sensors: Vec<Vector3<f64>>,
    /// Per scan: move its points along their line of sight (resolved `flow.direction`).
    pub(super) line_of_sight: Vec<bool>,
    /// Per scan without a usable sensor position: its frame's z axis in the world frame,
    /// the viewing direction of a scanner with parallel rays (`fusion.incidence`).
    pub(super) view_axes: Vec<Vector3<f64>>,
    pub(super) weights: Vec<f64>,
    /// Splat bandwidth per scan: the scan's sample spacing `r_kmin(c) · √(π / k_min)`.
    pub(super) bandwidth: Vec<f64>,
    /// Thin parts (`own_sheet`): per point, a neighbourhood of twice the radius whose plane
    /// splits the point's own sheet from a far side
    /// ([`sheet::drop_far_sheet`](crate::flow::sheet::drop_far_sheet)).
    pub(super) wide: Option<NeighborLists>,
    /// `cos(normals.crease_angle)`; `None` at 90° (no neighbour left out).
    pub(super) crease_cos: Option<f64>,
    /// `normals.crease_snap` resolved for the job.
    pub(super) crease_snap: bool,
    /// `normals.crease_sharpen` resolved for the job (false with the crease test off).
    pub(super) crease_sharpen: bool,
    /// `flow.last_step` resolved for the job.
    pub(super) last_step: f64,
    /// Per scan its own triangulation (`grid.triangulation: scan`), or empty.
    pub(super) meshes: Vec<Option<ScanMesh>>,
    /// Thin parts too thin to split: points on a slab go to their face once and are held
    /// ([`Flow::slab_faces`]).
    pub(super) slabs: bool,
    /// `neighbors.adaptive_radius` resolved for the job ([`scale`](crate::flow::scale)).
    pub(super) adaptive_radius: bool,
    /// `neighbors.relief_kernel`: the fits' Gaussian width as a fraction of R where the
    /// adaptive radius shrinks them (0: unweighted).
    pub(super) relief_kernel: f64,
}

/// What [`Flow::run`] returns.
pub(super) struct RunResult {
    pub(super) positions: Vec<[f64; 3]>,
    pub(super) normals: Vec<Vector3<f64>>,
    pub(super) planarity: Vec<f64>,
    pub(super) stats: Vec<IterationStats>,
    /// Per entry of `stats`, the sums its means come from (to combine tiles' statistics).
    pub(super) sums: Vec<StatSums>,
    pub(super) stopped_early: bool,
    /// The observer asked to stop; the other fields are incomplete.
    pub(super) cancelled: bool,
    /// Per target point: the last iteration's channels and status.
    pub(super) last: Vec<PointState>,
    /// Points moved onto a slab's face and held ([`Flow::slab_faces`]).
    pub(super) slab_points: usize,
    /// Rows the steps computed, and would have computed without the taper.
    pub(super) updates: Updates,
}

impl Flow {
    pub(super) fn new(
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
    pub(super) fn halo(&self, thin_parts: bool, registration_shift: f64) -> Halo {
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

    /// The steps of the computation, the first included: [`Halo::hops`] + 1.
    pub(super) fn steps(&self) -> usize {
        self.halo(false, 0.0).hops() + 1
    }

    /// The flow over `target_points` (rows of `lists`). `counted`: per row, whether it
    /// counts in the statistics (a tile's interior; `None`: every row). `taper`: which
    /// rows each step computes (`None`: every row); the others keep their state.
    pub(super) fn run(
        &self,
        mut positions: Vec<[f64; 3]>,
        target_points: &[(u32, u16)],
        lists: &NeighborLists,
        counted: Option<&[bool]>,
        taper: Option<&Taper>,
        observer: &dyn Observer,
    ) -> RunResult {
        let channels = self.sensors.len();
        let n = target_points.len();
        let all_rows: Vec<u32> = (0..n as u32).collect();
        let mut updates = Updates::default();
        // Numbered as `Flow::halo` counts them.
        let mut step = 0;
        let rows_of = |step: usize| taper.map(|taper| taper.rows(step));
        // The rows the latest pass computed (`None`: all).
        let mut last_rows: Option<Vec<u32>> = None;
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
            step += 1;
            let tapered = rows_of(step);
            let active = tapered.as_deref().unwrap_or(&all_rows);
            updates.points += active.len() as u64;
            updates.points_full += n as u64;
            self.slab_faces(&mut positions, target_points, active, &normals)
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
            step += 1;
            let tapered = rows_of(step);
            let active = tapered.as_deref().unwrap_or(&all_rows);
            updates.points += active.len() as u64;
            updates.points_full += n as u64;
            // Rows left out count as done, so the progress still reaches its total.
            done.fetch_add((n - active.len()) as u64, Ordering::Relaxed);
            results.clear();
            active
                .par_chunks(CHUNK)
                .map_init(
                    || Scratch::new(channels, &self.block),
                    |scratch, chunk| {
                        if observer.cancelled() {
                            return Vec::new();
                        }
                        let out: Vec<PointResult> = chunk
                            .iter()
                            .map(|&t| {
                                let t = t as usize;
                                let (g, own) = target_points[t];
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
            if observer.cancelled() || results.len() != active.len() {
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
                    updates,
                };
            }
            let mut s = IterationStats {
                iteration: pass + 1 - face_pass,
                ..Default::default()
            };
            let mut sum_delta = 0.0;
            let mut sum_channels = 0usize;
            let mut rows = 0usize;
            let share = self.step_share(pass, passes, face_pass, active, &results, &held);
            for (&t, r) in active.iter().zip(&results) {
                let t = t as usize;
                let g = target_points[t].0 as usize;
                normals[t] = r.normal;
                all_normals[g] = r.normal;
                planarity[t] = r.planarity;
                if counted.is_some_and(|c| !c[t]) {
                    if r.status == Status::Moved && !held[t] {
                        positions[g] = stepped(positions[g], r.position, share);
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
                        positions[g] = stepped(positions[g], r.position, share);
                        s.moved += 1;
                        sum_delta += r.delta.abs();
                        s.max_abs_delta = s.max_abs_delta.max(r.delta.abs());
                    }
                    Status::HeldNoCoverage => s.held_no_coverage += 1,
                    Status::Degenerate => s.degenerate_normal += 1,
                    Status::NonFinite => s.non_finite += 1,
                }
            }
            last_rows = tapered;
            s.mean_abs_delta = sum_delta / s.moved.max(1) as f64;
            s.mean_channels = sum_channels as f64 / rows.max(1) as f64;
            if self.crease_sharpen && pass + 1 < passes {
                face_normals::sharpen_rows(
                    &mut all_normals,
                    target_points,
                    lists,
                    self.params.normals.face_filter(),
                    || {
                        step += 1;
                        let rows = rows_of(step);
                        updates.filter += rows.as_ref().map_or(n, Vec::len) as u64;
                        updates.filter_full += n as u64;
                        rows
                    },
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
        debug_assert!(
            taper.is_none_or(|t| stopped_early || step == t.steps()),
            "{step} steps"
        );
        // Rows the last pass left out get a placeholder: no step needs their state.
        let mut last = vec![
            PointState {
                channels: 0,
                status: Status::Moved,
            };
            n
        ];
        for (&t, r) in last_rows
            .as_deref()
            .unwrap_or(&all_rows)
            .iter()
            .zip(&results)
        {
            last[t as usize] = PointState {
                channels: r.channels,
                status: r.status,
            };
        }
        RunResult {
            positions,
            normals,
            planarity,
            stats,
            sums,
            stopped_early,
            cancelled: false,
            last,
            slab_points,
            updates,
        }
    }

    /// The share of its update each point makes in pass `pass` of `passes`: `last_step`
    /// in the last pass that moves points, when it is the second iteration or later (the
    /// last of `iterations`, or the one `tol` stops at), else all of it.
    /// `results` are those of the rows `active`.
    fn step_share(
        &self,
        pass: usize,
        passes: usize,
        face_pass: usize,
        active: &[u32],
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
                    .zip(active.iter().map(|&t| held[t as usize]))
                    .filter(|(r, h)| r.status == Status::Moved && !h)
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
}
