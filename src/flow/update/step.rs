//! The step of Eq. 11 at a point: its own channel's `dt · Δ_g` (`flow.update: own`), or
//! every channel's centre height plus its step, weighted and fused (`consensus`).

use nalgebra::Vector3;

use crate::beltrami::{Channel, Metric};
use crate::flow::fusion;
use crate::flow::iterate::Flow;
use crate::flow::update::Scratch;
use crate::params::ConsensusHeights;

impl Flow {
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

    /// Eq. 11 with the point's own scan evolving (`flow.update: own`): `dt · Δ_g` of its
    /// channel. `None` where that channel does not take part.
    pub(super) fn own_step(&self, metric: &Metric, own: usize, s: &Scratch) -> Option<f64> {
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
    pub(super) fn consensus_step(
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
}

#[cfg(test)]
mod weight_tests {
    use crate::flow::driver::denoise;
    use crate::flow::outcome::{Outcome, ScanInput, Silent, IDENTITY_ROTATION};
    use crate::params::{FusionMode, NoiseSigma, Params};
    use crate::synthetic::Rng;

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
