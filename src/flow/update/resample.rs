//! Steps 2–5 of a point's update, per channel: its kept samples in the point's frame,
//! resampled onto the grid block (the scan's own triangles, a triangulation of the samples,
//! or splats), whether it takes part in the metric, and its centre height.

use nalgebra::Vector3;

use crate::beltrami::{Block, Channel};
use crate::flow::iterate::Flow;
use crate::flow::update::Scratch;
use crate::frame::LocalFrame;
use crate::grid::scan_mesh;
use crate::grid::splat::splat_block;
use crate::neighborhood::NeighborLists;
use crate::params::{ConsensusHeights, Interpolation, OwnHeight, UpdateMode};
use crate::quadric;

impl Flow {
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

    /// Steps 2–5 for every channel: its samples among the kept neighbours in the point's
    /// `local` frame, resampled onto the grid block (`s.values`, `s.present`), whether it
    /// takes part in the metric (`s.takes_part`), its centre height (`s.height`) and its
    /// sample count (`s.count`).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn resample(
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
}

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

#[cfg(test)]
mod triangulation_tests {
    use crate::flow::driver::denoise;
    use crate::flow::outcome::{Outcome, ScanInput, Silent, IDENTITY_ROTATION};
    use crate::params::{NoiseSigma, Params, Triangulation};
    use crate::synthetic::{ring_sensors, scan, Rng, Shape};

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
