//! Whether a scan's sensor position is placed like a range sensor's, and so whether the job
//! is one unstructured cloud (a single scan without one): that picks σ's estimator, the
//! direction the points move and the `auto` settings of several steps.

use nalgebra::Vector3;

use crate::flow::outcome::ScanInput;
use crate::params::{Params, ThinParts};

/// Smallest and largest coordinate per axis (infinite for no points).
pub(super) fn bounding_box<'a>(
    points: impl IntoIterator<Item = &'a [f64; 3]>,
) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (lo, hi)
}

/// Smallest sensor distance, in bounding-box diagonals, for `direction: auto`.
const SENSOR_DISTANCE: f64 = 0.75;

/// Whether `sensor` is placed like a range sensor that took `points`: at least
/// [`SENSOR_DISTANCE`] diagonals of their axis-aligned bounding box away from its centre.
/// Object-frame scans whose pose translation is not the sensor fail it (the ten Stanford
/// bunny scans: 0.36–0.54 diagonals), and so do scans taken from inside (a room); a sphere
/// scanned from 3 radii passes (0.85), a sensor at 1 m from a 30 cm object easily.
pub(super) fn sensor_placed_apart(sensor: [f64; 3], points: &[[f64; 3]]) -> bool {
    let (lo, hi) = bounding_box(points);
    let centre = Vector3::from([0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a])));
    let diagonal = Vector3::from([0, 1, 2].map(|a| hi[a] - lo[a])).norm();
    (Vector3::from(sensor) - centre).norm() >= SENSOR_DISTANCE * diagonal
}

/// Whether the flow leaves out the far side of thin parts (`neighbors.thin_parts`).
pub(super) fn separates_thin_parts(scans: &[ScanInput<'_>], params: &Params) -> bool {
    match params.neighbors.thin_parts {
        ThinParts::Separate => true,
        ThinParts::Off => false,
        ThinParts::Auto => is_unstructured(scans),
    }
}

/// Whether the job is one unstructured cloud: a single scan whose sensor position (its
/// pose's translation; the origin without a pose) is not placed like a range sensor's
/// ([`sensor_placed_apart`]). Such a cloud gets the 3D noise estimator and moves along the
/// normal (`DenoiseReport::unstructured`). Registered sets keep their poses as sensors: the
/// Stanford scans fail the placement test but are range images along their frame's z axis.
pub(super) fn is_unstructured(scans: &[ScanInput<'_>]) -> bool {
    matches!(scans, [s] if !sensor_placed_apart(s.sensor, s.points))
}

#[cfg(test)]
mod direction_tests {
    use super::*;
    use crate::flow::driver::denoise;
    use crate::flow::outcome::{SigmaMethod, Silent, IDENTITY_ROTATION};
    use crate::params::{MoveDirection, NoiseSigma};

    /// One cloud with no sensor (a noisy sphere around the origin, the origin of its
    /// identity pose inside it) is unstructured: σ from 3D neighbourhoods, normal moves.
    /// Two scans, or one with a sensor placed apart, are not.
    #[test]
    fn a_single_cloud_without_a_sensor_is_unstructured() {
        let cloud = crate::lab::cloud::noisy_cloud("sphere", 6000, 0.01, 3).unwrap();
        let mut params = Params::default();
        params.flow.iterations = 0;
        let scan = |sensor: [f64; 3]| ScanInput {
            name: "cloud",
            points: &cloud.points,
            sensor,
            rotation: IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        };
        let out = denoise(&[scan([0.0; 3])], &[0], &params, &Silent).unwrap();
        let r = &out.report;
        assert!(r.unstructured);
        assert_eq!(r.sigma_method, vec![SigmaMethod::Normals]);
        assert_eq!(r.line_of_sight, vec![false]);
        let ratio = r.sigma / cloud.sigma_abs;
        assert!((0.85..=1.15).contains(&ratio), "σ auto / truth {ratio}");

        // Two such clouds are a registered set: the poses stay the sensors.
        let two = [scan([0.0; 3]), scan([0.0; 3])];
        let r = denoise(&two, &[0], &params, &Silent).unwrap().report;
        assert!(!r.unstructured);
        // A sensor 10 radii away is placed apart: not unstructured (it fails the
        // single-view test, a closed surface seen front and back, and falls back to normals).
        let r = denoise(&[scan([10.0, 0.0, 0.0])], &[0], &params, &Silent)
            .unwrap()
            .report;
        assert!(!r.unstructured);
        assert_eq!(r.sigma_method, vec![SigmaMethod::Normals]);
    }

    #[test]
    fn line_of_sight_moves_along_the_ray_and_normal_along_the_normal() {
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                pts.push([i as f64 * 0.01 - 0.15, j as f64 * 0.01 - 0.15, 0.0]);
            }
        }
        let k = 15 * 30 + 15;
        let far = Vector3::new(0.8, 0.3, 1.0);
        // Within 0.75 bounding-box diagonals (0.31) of the scan: not taken for a sensor.
        let near = Vector3::new(0.1, 0.05, 0.1);
        // (direction, pose translation, whether the point must move along its line of sight)
        let cases = [
            (MoveDirection::Normal, far, false),
            (MoveDirection::LineOfSight, far, true),
            (MoveDirection::Auto, far, true),
            (MoveDirection::Auto, near, false),
        ];
        for (direction, sensor, along_sight) in cases {
            let mut pts = pts.clone();
            let p0 = Vector3::from(pts[k]);
            // The sample is off along the ray from the sensor that really took it.
            let sight = (p0 - far).normalize();
            let noisy = p0 + 0.004 * sight;
            pts[k] = [noisy.x, noisy.y, noisy.z];
            let mut params = Params::default();
            params.noise_sigma = NoiseSigma::Given(0.004);
            params.flow.iterations = 5;
            params.flow.fidelity = 0.0;
            params.flow.direction = direction;
            let scans = [ScanInput {
                name: "plane",
                points: &pts,
                sensor: sensor.into(),
                rotation: IDENTITY_ROTATION,
                weight: None,
                sigma: None,
            }];
            let out = denoise(&scans, &[0], &params, &Silent).unwrap();
            assert_eq!(out.report.line_of_sight, vec![along_sight], "{direction:?}");
            let q = Vector3::from(out.positions[0][k]);
            assert!(
                q.z.abs() < 0.5 * noisy.z.abs(),
                "{direction:?}: z {} -> {}",
                noisy.z,
                q.z
            );
            let off_ray = (q - sensor).cross(&(p0 - sensor).normalize()).norm();
            let sideways = ((q - noisy).x.powi(2) + (q - noisy).y.powi(2)).sqrt();
            if along_sight {
                assert!(off_ray < 1e-9, "{direction:?}: off the ray by {off_ray}");
            } else {
                assert!(
                    sideways < 1e-4,
                    "{direction:?}: moved sideways by {sideways}"
                );
            }
        }
    }
}
