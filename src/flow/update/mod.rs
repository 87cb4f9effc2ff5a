//! One point's update (design steps 0–10, [`Flow::update_point`]) as its named steps:
//! [`Flow::frame`] (which neighbours count, and the normal; `frame`),
//! [`Flow::smaller_radius`] (`neighbors.adaptive_radius`; `radius`), [`Flow::resample`]
//! (every channel's samples onto the grid, and its centre height; `resample`), the metric
//! shared by the channels ([`Flow::metric`]), the step of Eq. 11 ([`Flow::own_step`] or
//! [`Flow::consensus_step`]; `step`), the move ([`Flow::moved`]) and, at a crease, the snap
//! onto its faces ([`Flow::crease_snap`]; `crease_snap`).

mod crease_snap;
mod frame;
mod radius;
mod resample;
mod step;

use nalgebra::Vector3;

use crate::beltrami::{Block, Channel, Metric};
use crate::flow::iterate::Flow;
use crate::flow::outcome::Status;
use crate::flow::scale;
use crate::frame::LocalFrame;
use crate::grid::delaunay::LinearInterpolator;
use crate::neighborhood::NeighborLists;
use crate::normals::RobustScratch;
use crate::params::UpdateMode;

/// Smallest |cos| between line of sight and normal for a line-of-sight move.
const MIN_SIGHT_COS: f64 = 0.3;

/// One point's new state and what happened there.
#[derive(Debug, Clone, Copy)]
pub(super) struct PointResult {
    pub(super) position: [f64; 3],
    pub(super) normal: Vector3<f64>,
    pub(super) planarity: f64,
    pub(super) delta: f64,
    pub(super) status: Status,
    pub(super) channels: u16,
    /// The far side of a thin part was left out.
    pub(super) thin_part: bool,
    /// The fits used a radius below R.
    pub(super) smaller_radius: bool,
    /// Channels resampled from the scan's triangles, and on a triangulation of their own.
    pub(super) scan_triangulated: u16,
    pub(super) point_triangulated: u16,
}

/// Per-thread buffers: nothing is allocated per point once these have grown.
pub(super) struct Scratch {
    pub(super) xs: Vec<f64>,
    pub(super) ys: Vec<f64>,
    pub(super) hs: Vec<f64>,
    pub(super) ws: Vec<f64>,
    pub(super) values: Vec<f64>,
    pub(super) present: Vec<bool>,
    pub(super) takes_part: Vec<bool>,
    pub(super) height: Vec<Option<f64>>,
    pub(super) count: Vec<usize>,
    pub(super) interpolator: LinearInterpolator,
    pub(super) relative: Vec<Vector3<f64>>,
    pub(super) robust: RobustScratch,
    /// Per neighbour of the union (channel order): kept for resampling.
    pub(super) keep: Vec<bool>,
    pub(super) metric: Vec<[f64; 4]>,
    /// Fusion: per contributing channel its height (+ flow step), weight, robust factor.
    pub(super) fuse_h: Vec<f64>,
    pub(super) fuse_v: Vec<f64>,
    pub(super) fuse_w: Vec<f64>,
    pub(super) fuse_f: Vec<f64>,
    pub(super) fuse_order: Vec<usize>,
    /// Heights of the union's neighbours along the wide plane's normal, and which lie on
    /// the point's own sheet ([`sheet::drop_far_sheet`](crate::flow::sheet::drop_far_sheet)).
    pub(super) sheet_h: Vec<f64>,
    pub(super) sheet_keep: Vec<bool>,
    /// Per entry of `relative`: its position in the union.
    pub(super) rel_index: Vec<u32>,
    /// A channel's kept samples (point index, position in `xs`), and the triangles of its
    /// scan's mesh among them.
    pub(super) mesh_keys: Vec<(u32, u32)>,
    pub(super) mesh_tris: Vec<[u32; 3]>,
    /// [`scale::select`]'s scratch.
    pub(super) scale: scale::ScaleScratch,
    /// This point's channels resampled from the scan's triangles and on their own.
    pub(super) scan_triangulated: u16,
    pub(super) point_triangulated: u16,
}

impl Scratch {
    pub(super) fn new(channels: usize, block: &Block) -> Self {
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
    /// One point's update (design steps 0–10). Pure: reads `cur`, returns the new state.
    /// The steps: [`Self::frame`] (which neighbours count, and the normal),
    /// [`Self::smaller_radius`] (a radius below R where the relief is finer),
    /// [`Self::resample`] (every channel's samples onto the grid, and its centre height),
    /// [`Self::metric`], the step of Eq. 11 ([`Self::own_step`] or
    /// [`Self::consensus_step`]), the move ([`Self::moved`]) and, at a crease,
    /// [`Self::crease_snap`].
    #[allow(clippy::too_many_arguments)]
    pub(super) fn update_point(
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
        let metric = self.metric(s);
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

    /// Steps 6–7: the metric shared by the channels taking part, from their resampled
    /// grids ([`Metric::at_centre_stencil`], with `β_eff = β / s`).
    fn metric(&self, s: &mut Scratch) -> Metric {
        let block = &self.block;
        let len = block.len();
        let channels = self.sensors.len();
        let views = (0..channels).filter(|&c| s.takes_part[c]).map(|c| Channel {
            values: &s.values[c * len..(c + 1) * len],
            present: &s.present[c * len..(c + 1) * len],
        });
        Metric::at_centre_stencil(
            views,
            block,
            self.params.flow.beta / self.spacing,
            &mut s.metric,
        )
    }

    /// The point moved by `delta` along `normal`, or along its line of sight (by
    /// `delta / cos θ`) where its scan moves that way and the ray is not grazing.
    pub(super) fn moved(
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
