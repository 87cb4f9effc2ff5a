//! Relief the flow smoothed away, given back (`flow.twicing`): Tukey's twicing, with a
//! shrinkage gate.
//!
//! Ten iterations remove the noise and, where the surface has relief finer than the flow's
//! radius (the bunny's folds, a part's fillets), some of the surface too: a noiseless
//! 6-view bunny-mesh set comes out 0.24 σ from its mesh near folds, which is most of the
//! error there with noise (`docs/algorithm.md`, "Twicing"). That loss stays in the
//! residual — the start positions less the results, along the point's normal — as a
//! local mean that the noise alone does not have. Each stage smooths the residual over
//! the `k` nearest results (a mean of the residuals within 3 robust scales of their
//! median, so a stray point does not count) and adds back the share
//! `g = max(0, 1 − τ / T)` of it, where `T` is the mean over the `k2` nearest points of
//! the squared t-statistic of that local mean (James–Stein's positive-part shrinkage:
//! about 1 where the residual is only noise, so `g` is 0 there). Stages go from coarse to
//! fine; each reads the last one's results.
//!
//! Only neighbours whose normal is within [`NORMAL_DEGREES`] of the point's count in its
//! mean. Every point reads the same neighbours (cells over the flow's results, built once)
//! and the results of the previous stage only, in a fixed order, so the output does not
//! depend on the thread count.

use crate::flow::nearest::{distance2, Nearest};
use crate::neighborhood::ScanIndex;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

/// One stage: the residual's mean over the `k` nearest points, gated by the mean of
/// its squared t-statistic over the `k2` nearest, with threshold `tau`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stage {
    /// Points (the point itself among them) whose residuals are averaged.
    pub k: usize,
    /// Points whose t-statistics are pooled for the gate.
    pub k2: usize,
    /// The gate's threshold τ: `g = max(0, 1 − τ / T)`.
    pub tau: f64,
}

/// The stages of `flow.twicing: on`, coarse to fine. Chosen on the edge-table sets and the
/// smooth 2 % sets (`docs/algorithm.md`, "Twicing").
pub const STAGES: [Stage; 4] = [
    Stage {
        k: 512,
        k2: 512,
        tau: 1.0,
    },
    Stage {
        k: 256,
        k2: 256,
        tau: 1.0,
    },
    Stage {
        k: 128,
        k2: 128,
        tau: 1.0,
    },
    Stage {
        k: 64,
        k2: 64,
        tau: 1.5,
    },
];

/// Only neighbours whose normal is within this angle of the point's (degrees, either
/// orientation) count in its residual's mean: across a crease the other face's residual is
/// not this face's relief.
pub const NORMAL_DEGREES: f64 = 30.0;

/// Stages up to this many neighbours read the nearest of one query of [`TIES`] more per
/// point: with [`Lists::Stored`] made once and kept (4 bytes each), with [`Lists::Swept`]
/// made again for each stage; a wider stage queries for its own. Every list is ordered by
/// distance and then index ([`Nearest`]), so a list's first `k` are the `k` nearest and
/// only the time and memory differ.
pub fn stored(points: usize) -> usize {
    if points <= LARGE {
        512
    } else {
        256
    }
}

/// Above this many target points the lists are swept ([`Lists::Swept`]: those of a few
/// slabs at a time) rather than stored for every point (2.3 KB per point, 23 GB at 10 M).
pub const LARGE: usize = 2_000_000;

/// Neighbours queried beyond a stage's `k`, among which those as near as the `k`-th count
/// too.
pub const TIES: usize = 64;

/// Residuals beyond this many robust scales (1.4826 × MAD) of the neighbourhood's median
/// are left out of its mean.
const CLIP: f64 = 3.0;

/// What one stage did, for the report.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct StageReport {
    /// Points averaged (`k`).
    pub k: usize,
    /// Points that moved (gate above 0).
    pub restored: usize,
    /// Mean of the gate `g` over all points.
    pub mean_gain: f64,
    /// Mean distance moved over all points (world units).
    pub mean_move: f64,
}

/// Where row `t` goes from `p` to change its height along its normal by `h`.
pub type Step<'a> = dyn Fn(usize, &Vector3<f64>, f64) -> [f64; 3] + Sync + 'a;

/// How [`restore`] keeps the neighbour lists its stages read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lists {
    /// One query per point, made once, whose lists every stage up to [`stored`]
    /// neighbours reads (about 2 KB per point); a wider stage queries again, twice.
    Stored,
    /// Per stage one query per point, in slabs of `slab` points along x: a slab's lists
    /// are kept only until the points they name have their local means, then its points
    /// move and the lists go. Memory: the lists of the slabs in flight, not of every point.
    Swept {
        /// Points per slab.
        slab: usize,
    },
}

/// Points per slab of [`Lists::Swept`].
pub const SLAB: usize = 16_384;

impl Lists {
    /// [`Lists::Stored`] up to [`LARGE`] target points, above it [`Lists::Swept`].
    pub fn for_points(points: usize) -> Lists {
        if points <= LARGE {
            Lists::Stored
        } else {
            Lists::Swept { slab: SLAB }
        }
    }
}

/// Gives back what the flow took from the relief, in place.
///
/// `rows[t]` is the global index (into `positions` and `start`) of target row `t`;
/// `normals[t]` its final unit normal. `step(t, p, h)` is where row `t` goes from `p` to
/// change its height along its normal by `h` (the flow's own rule: along the line of
/// sight where its scan moves so). Rows with a non-finite position or normal are neither
/// moved nor read. Returns one report per stage.
pub fn restore(
    positions: &mut [[f64; 3]],
    start: &[[f64; 3]],
    rows: &[u32],
    normals: &[Vector3<f64>],
    stages: &[Stage],
    step: &Step<'_>,
) -> Vec<StageReport> {
    restore_with(positions, start, rows, normals, stages, step, None)
}

fn usable(p: &[f64; 3], s: &[f64; 3], n: &Vector3<f64>) -> bool {
    p.iter().chain(s).all(|v| v.is_finite()) && n.iter().all(|v| v.is_finite())
}

/// [`restore`] with the lists kept as `lists` says (`None`: [`Lists::for_points`] of the
/// usable rows). Both ways give the same bits: every
/// point reads the same lists (cut from a query of the same width) in the same order.
/// With `Swept` a stage whose `k` and `k2` differ reads both from one query of the larger
/// width, which takes more of the `k`-th's ties for the smaller (the stages in [`STAGES`]
/// have `k = k2`).
pub fn restore_with(
    positions: &mut [[f64; 3]],
    start: &[[f64; 3]],
    rows: &[u32],
    normals: &[Vector3<f64>],
    stages: &[Stage],
    step: &Step<'_>,
    lists: Option<Lists>,
) -> Vec<StageReport> {
    let n = rows.len();
    let kept: Vec<usize> = (0..n)
        .filter(|&t| {
            let g = rows[t] as usize;
            usable(&positions[g], &start[g], &normals[t])
        })
        .collect();
    let points: Vec<[f64; 3]> = kept.iter().map(|&t| positions[rows[t] as usize]).collect();
    let Ok(index) = ScanIndex::build(&points) else {
        return Vec::new();
    };
    if points.len() < 2 {
        return Vec::new();
    }
    let lists = lists.unwrap_or(Lists::for_points(points.len()));
    // Stages up to `stored` neighbours read the nearest of one query of `TIES` more (to
    // take the `k`-th's equals too): made once with `Stored`, once per stage with `Swept`.
    let stored = stages
        .iter()
        .map(|s| s.k.max(s.k2))
        .filter(|&k| k <= stored(points.len()))
        .max()
        .unwrap_or(0);
    let width = (stored + TIES).min(points.len());
    let stage_width = |stage: &Stage| {
        let k = stage.k.max(stage.k2);
        if k <= stored {
            width
        } else {
            (k + TIES).min(points.len())
        }
    };
    let widest = stages.iter().map(stage_width).max().unwrap_or(width);
    let cells = Nearest::new(&points, &index, widest);
    let query = |i: usize, k: usize, (scratch, found): &mut Scratch, out: &mut Vec<u32>| {
        out.clear();
        found.clear();
        cells.nearest(&points[i], k, scratch, found);
        out.extend(found.iter().map(|&(j, _)| j));
    };
    let mut near = Vec::new();
    if lists == Lists::Stored && stored > 0 {
        near = vec![0u32; points.len() * width];
        near.par_chunks_mut(width).enumerate().for_each_init(
            || (Scratch::default(), Vec::new()),
            |(scratch, list), (i, out)| {
                query(i, width, scratch, list);
                out.copy_from_slice(list);
            },
        );
    }
    let distance2 = |i: usize, j: u32| distance2(&points[i], &points[j as usize]);
    // How many of `list` (point `i`'s nearest, in order) a stage of `k` reads: the `k`
    // nearest and every point as near as the `k`-th (to a relative 1e-8), so that which
    // of equally near points count does not hang on the last bits of the coordinates (a
    // regular grid shifted to survey coordinates).
    let cut = |i: usize, k: usize, list: &[u32]| {
        let k = k.min(list.len());
        let edge = distance2(i, list[k - 1]) * (1.0 + 1e-8);
        k + list[k..]
            .iter()
            .take_while(|&&j| distance2(i, j) <= edge)
            .count()
    };
    // The `k` nearest of point `i` into `out` as `Stored` reads them.
    let nearest = |i: usize, k: usize, scratch: &mut Scratch, out: &mut Vec<u32>| {
        if k <= stored {
            out.clear();
            out.extend_from_slice(&near[i * width..(i + 1) * width]);
        } else {
            query(i, k + TIES, scratch, out);
        }
        let m = cut(i, k, out);
        out.truncate(m);
    };
    let min_cos = NORMAL_DEGREES.to_radians().cos();
    let mut reports = Vec::with_capacity(stages.len());
    for stage in stages {
        // Every usable point's start less its result, by its place in `kept`; each point
        // reads its neighbours' along its own normal, so that their normals' orientation
        // does not matter (the two faces of a sheet seen from both sides cancel).
        let residual: Vec<Vector3<f64>> = kept
            .par_iter()
            .map(|&t| {
                let g = rows[t] as usize;
                Vector3::from(start[g]) - Vector3::from(positions[g])
            })
            .collect();
        // The local mean of the residual over `list` and its squared t-statistic.
        let local_of = |i: usize, list: &[u32], values: &mut Vec<f64>| {
            let n = normals[kept[i]];
            values.clear();
            values.extend(
                list.iter()
                    .filter(|&&j| n.dot(&normals[kept[j as usize]]).abs() >= min_cos)
                    .map(|&j| residual[j as usize].dot(&n)),
            );
            local_mean(values)
        };
        // The gain from the t-statistics pooled over `pool`, and where the point goes.
        let move_of = |i: usize, pool: &[u32], local: &[(f64, f64)]| {
            let pooled = pool.iter().map(|&j| local[j as usize].1).sum::<f64>() / pool.len() as f64;
            let gain = if pooled > stage.tau {
                1.0 - stage.tau / pooled
            } else {
                0.0
            };
            let t = kept[i];
            let p = positions[rows[t] as usize];
            if gain > 0.0 {
                (gain, step(t, &Vector3::from(p), gain * local[i].0))
            } else {
                (0.0, p)
            }
        };
        let moves: Vec<(f64, [f64; 3])> = match lists {
            Lists::Stored => {
                let local: Vec<(f64, f64)> = (0..kept.len())
                    .into_par_iter()
                    .map_init(
                        || (Scratch::default(), Vec::new(), Vec::new()),
                        |(found, list, values), i| {
                            nearest(i, stage.k, found, list);
                            local_of(i, list, values)
                        },
                    )
                    .collect();
                (0..kept.len())
                    .into_par_iter()
                    .map_init(
                        || (Scratch::default(), Vec::new()),
                        |(found, pool), i| {
                            nearest(i, stage.k2, found, pool);
                            move_of(i, pool, &local)
                        },
                    )
                    .collect()
            }
            Lists::Swept { slab } => sweep(
                &points,
                slab.max(1),
                stage_width(stage),
                &|i, w, scratch, out| query(i, w, scratch, out),
                &|i, list, values| local_of(i, &list[..cut(i, stage.k, list)], values),
                &|i, list, local| move_of(i, &list[..cut(i, stage.k2, list)], local),
            ),
        };
        let mut report = StageReport {
            k: stage.k,
            ..Default::default()
        };
        for (i, (gain, q)) in moves.into_iter().enumerate() {
            if gain <= 0.0 || !q.iter().all(|v| v.is_finite()) {
                continue;
            }
            let g = rows[kept[i]] as usize;
            report.restored += 1;
            report.mean_gain += gain;
            report.mean_move += (Vector3::from(q) - Vector3::from(positions[g])).norm();
            positions[g] = q;
        }
        report.mean_gain /= kept.len() as f64;
        report.mean_move /= kept.len() as f64;
        reports.push(report);
    }
    reports
}

/// `query(i, width, scratch, out)`: point `i`'s `width` nearest into `out`, in order.
type Query<'a> = dyn Fn(usize, usize, &mut Scratch, &mut Vec<u32>) + Sync + 'a;
/// `local_of(i, list, values)`: point `i`'s local mean and squared t-statistic.
type LocalOf<'a> = dyn Fn(usize, &[u32], &mut Vec<f64>) -> (f64, f64) + Sync + 'a;
/// `move_of(i, list, local)`: point `i`'s gain and new position.
type MoveOf<'a> = dyn Fn(usize, &[u32], &[(f64, f64)]) -> (f64, [f64; 3]) + Sync + 'a;

/// One stage of [`Lists::Swept`] over `points`: slab by slab along x (`slab` points
/// each, in x and then index order), every point's list of `width` nearest
/// (`query(i, width, ..)`) and its local mean (`local_of`); a slab's points move
/// (`move_of`, reading the local means of its lists' points) as soon as every slab its
/// lists reach has its local means, and its lists are dropped. Returns the moves by point.
fn sweep(
    points: &[[f64; 3]],
    slab: usize,
    width: usize,
    query: &Query<'_>,
    local_of: &LocalOf<'_>,
    move_of: &MoveOf<'_>,
) -> Vec<(f64, [f64; 3])> {
    let n = points.len();
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_unstable_by(|&a, &b| {
        points[a as usize][0]
            .total_cmp(&points[b as usize][0])
            .then(a.cmp(&b))
    });
    let mut slab_of = vec![0u32; n];
    for (r, &i) in order.iter().enumerate() {
        slab_of[i as usize] = (r / slab) as u32;
    }
    let mut local = vec![(0.0, 0.0); n];
    let mut moves = vec![(0.0, [0.0; 3]); n];
    // Slabs whose points wait to move: (slab, the farthest slab its lists reach, lists).
    let mut waiting: Vec<(usize, usize, Vec<Vec<u32>>)> = Vec::new();
    let members = |s: usize| &order[s * slab..((s + 1) * slab).min(n)];
    for s in 0..n.div_ceil(slab) {
        let lists: Vec<Vec<u32>> = members(s)
            .par_iter()
            .map_init(Scratch::default, |scratch, &i| {
                let mut out = Vec::with_capacity(width);
                query(i as usize, width, scratch, &mut out);
                out
            })
            .collect();
        let means: Vec<(f64, f64)> = members(s)
            .par_iter()
            .zip(&lists)
            .map_init(Vec::new, |values, (&i, list)| {
                local_of(i as usize, list, values)
            })
            .collect();
        for (&i, m) in members(s).iter().zip(means) {
            local[i as usize] = m;
        }
        let reach = lists
            .iter()
            .flatten()
            .map(|&j| slab_of[j as usize] as usize)
            .max()
            .unwrap_or(s)
            .max(s);
        waiting.push((s, reach, lists));
        let mut w = 0;
        while w < waiting.len() {
            if waiting[w].1 > s {
                w += 1;
                continue;
            }
            let (done, _, lists) = waiting.swap_remove(w);
            let moved: Vec<(f64, [f64; 3])> = members(done)
                .par_iter()
                .zip(&lists)
                .map(|(&i, list)| move_of(i as usize, list, &local))
                .collect();
            for (&i, m) in members(done).iter().zip(moved) {
                moves[i as usize] = m;
            }
        }
    }
    moves
}

/// A neighbour query's buffers: its candidates and its answer.
type Scratch = (Vec<(u64, u32)>, Vec<(u32, f64)>);

/// The mean of `values` within [`CLIP`] robust scales of their median, and its squared
/// t-statistic (mean² ÷ its squared standard error). With more than half the values equal,
/// the scale is 0 and the mean is theirs. Reorders `values`.
fn local_mean(values: &mut [f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let median = median(values);
    let mut deviations: Vec<f64> = values.iter().map(|v| (v - median).abs()).collect();
    let scale = 1.4826 * self::median(&mut deviations);
    let limit = CLIP * scale;
    let (mut sum, mut count) = (0.0, 0usize);
    for &v in values.iter() {
        if (v - median).abs() <= limit {
            sum += v;
            count += 1;
        }
    }
    let mean = sum / count as f64;
    let mut spread = 0.0;
    for &v in values.iter() {
        if (v - median).abs() <= limit {
            spread += (v - mean) * (v - mean);
        }
    }
    let se2 = spread / count as f64 / count as f64;
    let t2 = if se2 > 0.0 {
        mean * mean / se2
    } else if mean != 0.0 {
        f64::INFINITY
    } else {
        0.0
    };
    (mean, t2)
}

/// The median (the mean of the middle two for an even count). Reorders `values`.
fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (_, &mut hi, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = values[..n / 2]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn along_normal(t: usize, p: &Vector3<f64>, h: f64, normals: &[Vector3<f64>]) -> [f64; 3] {
        let q = p + h * normals[t];
        [q.x, q.y, q.z]
    }

    /// A grid on z = 0 of `n × n` points with spacing 1.
    fn grid(n: usize) -> Vec<[f64; 3]> {
        (0..n * n)
            .map(|i| [(i % n) as f64, (i / n) as f64, 0.0])
            .collect()
    }

    fn noise(i: usize) -> f64 {
        // A fixed pseudo-random sequence in [−1, 1].
        let x = (i as u64)
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    #[test]
    fn a_residual_of_pure_noise_leaves_the_points_nearly_where_they_are() {
        let result = grid(40);
        let start: Vec<[f64; 3]> = result
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0], p[1], 0.1 * noise(i)])
            .collect();
        let rows: Vec<u32> = (0..result.len() as u32).collect();
        let normals = vec![Vector3::z(); result.len()];
        let mut positions = result.clone();
        let reports = restore(
            &mut positions,
            &start,
            &rows,
            &normals,
            &STAGES,
            &|t, p, h| along_normal(t, p, h, &normals),
        );
        let rms =
            (positions.iter().map(|p| p[2] * p[2]).sum::<f64>() / positions.len() as f64).sqrt();
        // The noise's own RMS is 0.058; a plain mean over 64 points would add 0.007.
        assert!(rms < 0.002, "rms {rms}, {reports:?}");
    }

    #[test]
    fn a_smoothed_away_bump_comes_back() {
        // The result lost a bump of height 0.5 and width 6 that the start positions (with
        // noise 0.05) still hold.
        let result = grid(40);
        let bump = |p: &[f64; 3]| {
            let d2 = (p[0] - 20.0).powi(2) + (p[1] - 20.0).powi(2);
            0.5 * (-d2 / 36.0).exp()
        };
        let start: Vec<[f64; 3]> = result
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0], p[1], bump(p) + 0.05 * noise(i)])
            .collect();
        let rows: Vec<u32> = (0..result.len() as u32).collect();
        let normals = vec![Vector3::z(); result.len()];
        let mut positions = result.clone();
        restore(
            &mut positions,
            &start,
            &rows,
            &normals,
            &STAGES,
            &|t, p, h| along_normal(t, p, h, &normals),
        );
        let error = |ps: &[[f64; 3]]| {
            (ps.iter().map(|p| (p[2] - bump(p)).powi(2)).sum::<f64>() / ps.len() as f64).sqrt()
        };
        let (before, after) = (error(&result), error(&positions));
        assert!(after < 0.5 * before, "RMS to the bump {before} → {after}");
    }

    #[test]
    fn swept_lists_give_the_stored_lists_bits() {
        // A grid that lost a bump the noisy start still holds, a coincident copy, and a
        // far cluster of a few points whose lists reach back across many slabs.
        let bump =
            |p: &[f64; 3]| 0.4 * (-((p[0] - 12.0).powi(2) + (p[1] - 9.0).powi(2)) / 30.0).exp();
        let mut result = grid(36);
        result.push(result[100]);
        result.extend((0..7).map(|i| [300.0 + i as f64, 5.0, 0.0]));
        let start: Vec<[f64; 3]> = result
            .iter()
            .enumerate()
            .map(|(i, p)| [p[0], p[1], bump(p) + 0.05 * noise(i)])
            .collect();
        let rows: Vec<u32> = (0..result.len() as u32).rev().collect();
        let normals: Vec<Vector3<f64>> = (0..result.len())
            .map(|i| Vector3::new(0.02 * noise(i + 7), 0.0, 1.0).normalize())
            .collect();
        let run = |stages: &[Stage], lists: Lists| {
            let mut positions = result.clone();
            let reports = restore_with(
                &mut positions,
                &start,
                &rows,
                &normals,
                stages,
                &|t, p, h| along_normal(t, p, h, &normals),
                Some(lists),
            );
            (positions, reports)
        };
        let bits = |ps: &[[f64; 3]]| ps.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        // The default stages (every list cut from the stored 576), and a stage wider than
        // `stored` (its own query of 664) before two narrower ones.
        let wide = [
            Stage {
                k: 600,
                k2: 600,
                tau: 1.0,
            },
            STAGES[1],
            STAGES[3],
        ];
        for stages in [&STAGES[..], &wide[..]] {
            let (stored, stored_reports) = run(stages, Lists::Stored);
            assert!(
                stored_reports.iter().all(|r| r.restored > 0),
                "{stored_reports:?}"
            );
            for slab in [1, 37, 5000] {
                let (swept, swept_reports) = run(stages, Lists::Swept { slab });
                assert_eq!(bits(&swept), bits(&stored), "slab {slab}");
                assert_eq!(swept_reports, stored_reports, "slab {slab}");
            }
        }
    }

    #[test]
    fn a_stray_start_point_does_not_move_its_neighbours() {
        let result = grid(30);
        let mut start = result.clone();
        start[15 * 30 + 15][2] = 1000.0;
        let rows: Vec<u32> = (0..result.len() as u32).collect();
        let normals = vec![Vector3::z(); result.len()];
        let mut positions = result.clone();
        restore(
            &mut positions,
            &start,
            &rows,
            &normals,
            &STAGES,
            &|t, p, h| along_normal(t, p, h, &normals),
        );
        let moved = positions
            .iter()
            .enumerate()
            .filter(|&(i, p)| i != 15 * 30 + 15 && p[2] != 0.0)
            .count();
        assert_eq!(moved, 0);
    }
}
