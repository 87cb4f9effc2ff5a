//! One point's update in isolation, for the per-point kernel's benchmark
//! (`benches/kernel.rs`).

use nalgebra::Vector3;

use crate::flow::iterate::Flow;
use crate::flow::outcome::{PipelineError, ScanInput, Silent};
use crate::flow::setup::setup;
use crate::flow::update::Scratch;
use crate::neighborhood::NeighborLists;
use crate::params::Params;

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
    /// Does the once-per-job work of [`denoise`](crate::flow::driver::denoise) (trees, σ,
    /// scales, lists).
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
