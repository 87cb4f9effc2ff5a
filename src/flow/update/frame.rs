//! Steps 0–1 of a point's update: which of the union's neighbours count (its own sheet of a
//! thin part, the robust plane's inliers, none across a crease) and its face's normal.

use nalgebra::Vector3;

use crate::flow::iterate::Flow;
use crate::flow::update::Scratch;
use crate::neighborhood::NeighborLists;
use crate::normals::{point_seed, robust_normal, CovarianceAccumulator, NormalEstimate};
use crate::params::NormalMethod;
use crate::synthetic::Rng;

/// Step 1's outcome: the point's normal, whether `Scratch::keep` filters the
/// neighbours, and whether a thin part's far side was split off.
pub(super) struct PointFrame {
    pub(super) estimate: NormalEstimate,
    pub(super) filter: bool,
    pub(super) sheet_split: bool,
}

impl Flow {
    /// Steps 0–1: which of the union's neighbours count (`s.keep`: the far side of a thin
    /// part split off, the robust plane's inliers, no neighbour across a crease) and the
    /// normal of the point's face from them. `None`: no normal (degenerate neighbours).
    /// With `normal_only` the mask is not built.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn frame(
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
}
