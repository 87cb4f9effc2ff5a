//! Step 1b of a point's update (`neighbors.adaptive_radius`): a radius below R where the
//! neighbours' normals spread, chosen by the ICI rule ([`scale`]).

use nalgebra::Vector3;

use crate::flow::iterate::Flow;
use crate::flow::scale;
use crate::flow::update::Scratch;
use crate::frame::LocalFrame;
use crate::neighborhood::NeighborLists;

impl Flow {
    /// Step 1b (`neighbors.adaptive_radius`): where the neighbours' normals spread
    /// ([`scale::gated`]), the point's radius by the ICI rule over its kept neighbours
    /// ([`scale::select`], never below [`scale::floor`]); those farther in the tangent plane
    /// leave `s.keep` (built first where `filter` says it is not yet). Whether the radius is
    /// below R.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn smaller_radius(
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
}
