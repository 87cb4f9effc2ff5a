//! Thin parts where the flow meets them: a point's own sheet split off from the far side
//! of a thin part (step 0 of its update, [`sheet`]), and the points of a slab too thin to
//! split moved onto the face on their side before the passes ([`slab`]).

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::flow::iterate::Flow;
use crate::flow::update::Scratch;
use crate::flow::{sheet, slab};
use crate::frame::LocalFrame;
use crate::noise;
use crate::normals::CovarianceAccumulator;

impl Flow {
    /// Points on a slab too thin to split ([`slab`]) moved onto the face on their side:
    /// over the point's wide neighbourhood (the thin-parts list), the PCA plane and a
    /// quadric fitted to all of it (the slab's mid-surface); where the heights about it
    /// show a half-gap of [`slab::MIN_HALF_GAP`]..[`slab::MAX_HALF_GAP`] σ, the point goes
    /// to the face `±d` along that normal. All from the input positions, so the order of
    /// the points does not matter. Only the rows `active` (of `target_points`) are looked
    /// at. Returns which points were moved (and are held).
    pub(super) fn slab_faces(
        &self,
        positions: &mut [[f64; 3]],
        target_points: &[(u32, u16)],
        active: &[u32],
        normals: &[Vector3<f64>],
    ) -> Vec<bool> {
        let Some(wide) = self.wide.as_ref() else {
            return vec![false; target_points.len()];
        };
        let cur: &[[f64; 3]] = positions;
        let moved: Vec<Option<[f64; 3]>> = active
            .par_iter()
            .map_init(
                <(Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>)>::default,
                |(xs, ys, hs, rs), &t| {
                    let t = t as usize;
                    let g = target_points[t].0 as usize;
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
        let mut held = vec![false; target_points.len()];
        for (m, &t) in moved.into_iter().zip(active) {
            if let Some(q) = m {
                positions[target_points[t as usize].0 as usize] = q;
                held[t as usize] = true;
            }
        }
        held
    }

    /// Marks in `s.sheet_keep` the neighbours in `union` on the point's own sheet: the
    /// far side of a thin part, split off along the PCA plane of the `wide`
    /// neighbourhood ([`sheet::drop_far_sheet`]). Whether it split any off.
    pub(super) fn split_sheet(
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
}
