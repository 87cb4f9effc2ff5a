//! Creases (issue 13): points near a sharp edge of a registered scan set stay on their
//! own face, and their normals stay sharp. Synthetic 5-view sets of the analytic cube and
//! the CAD part, 1 % depth noise, the true σ; the crease test (`normals.crease_angle`,
//! default 45°) against the same run without it (90°), and the snap to the faces' planes
//! (`normals.crease_snap`) against the crease test alone.

use beltrami::eval::{evaluate, EvalOptions, GroundTruth};
use beltrami::mesh::{Mesh, MeshIndex, SegmentIndex};
use beltrami::params::{CreaseSnap, NoiseSigma, Params};
use beltrami::pipeline::{denoise, ScanInput, Silent};
use beltrami::synth::{generate, Sigma, SynthSet, SynthSpec, Views};
use nalgebra::Vector3;

fn scan_set(shape: &str, seed: u64) -> SynthSet {
    let spec = SynthSpec {
        views: Views::Ring {
            count: 5,
            elevation_deg: 20.0,
            distance: None,
        },
        rays: (120, 120),
        sigma: Sigma::Relative(0.01),
        seed,
        mesh_name: shape.to_string(),
        ..SynthSpec::default()
    };
    generate(Mesh::builtin(shape).unwrap(), &spec).unwrap()
}

/// What one run gives near the edges.
struct NearEdges {
    /// RMS distance to the surface of the points whose clean sample lies within 1 σ of a
    /// sharp edge (on the crease), after ÷ before.
    on_crease: f64,
    /// The same for the points within 3 σ.
    near: f64,
    /// Mean normal error (degrees) of the points within 3 σ of an edge.
    normal_deg: f64,
}

/// A scan in the world frame: points, sensor position, rotation (row-major).
type WorldScan = (Vec<[f64; 3]>, [f64; 3], [[f64; 3]; 3]);

fn run(set: &SynthSet, crease_angle: f64, snap: bool) -> NearEdges {
    let world: Vec<WorldScan> = set
        .scans
        .iter()
        .map(|s| {
            let r = &s.written_pose.rotation;
            (
                s.points
                    .iter()
                    .map(|p| s.written_pose.apply(&Vector3::from(*p)).into())
                    .collect(),
                s.written_pose.translation.into(),
                [0, 1, 2].map(|i| [0, 1, 2].map(|j| r[(i, j)])),
            )
        })
        .collect();
    let inputs: Vec<ScanInput<'_>> = world
        .iter()
        .zip(&set.scans)
        .map(|((points, sensor, rotation), s)| ScanInput {
            name: &s.name,
            points,
            sensor: *sensor,
            rotation: *rotation,
            weight: None,
            sigma: None,
        })
        .collect();
    let mut params = Params {
        noise_sigma: NoiseSigma::Given(set.sigma_abs),
        ..Params::default()
    };
    params.normals.crease_angle = crease_angle;
    params.normals.crease_snap = if snap {
        CreaseSnap::On
    } else {
        CreaseSnap::Off
    };
    let targets: Vec<usize> = (0..inputs.len()).collect();
    let out = denoise(&inputs, &targets, &params, &Silent).unwrap();
    let noisy: Vec<[f64; 3]> = world.iter().flat_map(|w| w.0.iter().copied()).collect();
    let clean: Vec<[f64; 3]> = set
        .scans
        .iter()
        .flat_map(|s| {
            s.clean
                .iter()
                .map(|p| s.true_pose.apply(&Vector3::from(*p)).into())
        })
        .collect();
    let denoised: Vec<[f64; 3]> = out.positions.iter().flatten().copied().collect();
    let normals: Vec<[f64; 3]> = out
        .normals
        .iter()
        .flatten()
        .map(|n| [n[0], n[1], n[2]])
        .collect();
    let index = MeshIndex::new(&set.mesh).unwrap();
    let edges = SegmentIndex::new(&set.mesh.sharp_edges(30.0));
    let sigma = set.sigma_abs;
    let ratio = |within: f64| {
        let (mut after, mut before, mut n) = (0.0, 0.0, 0);
        for k in 0..clean.len() {
            if edges.distance(&clean[k]) <= within * sigma {
                after += index.distance(&denoised[k]).powi(2);
                before += index.distance(&noisy[k]).powi(2);
                n += 1;
            }
        }
        assert!(n > 100, "{n} points within {within} σ of an edge");
        (after / before).sqrt()
    };
    let opts = EvalOptions {
        edge_distance: Some(3.0 * sigma),
        gt_samples: 20_000,
        ..EvalOptions::default()
    };
    let report = evaluate(&denoised, Some(&normals), &GroundTruth::Mesh(&index), &opts);
    NearEdges {
        on_crease: ratio(1.0),
        near: ratio(3.0),
        normal_deg: report.near_edges.unwrap().normals.unwrap().mean_deg,
    }
}

/// One line comparing two runs on `shape`, printed and returned for the assertions.
fn compare(shape: &str, other: &str, with: &NearEdges, without: &NearEdges) -> String {
    let line = format!(
        "{shape}: on the crease {:.3} ({other} {:.3}), within 3σ {:.3} ({:.3}), \
         normal error near edges {:.2}° ({:.2}°)",
        with.on_crease,
        without.on_crease,
        with.near,
        without.near,
        with.normal_deg,
        without.normal_deg
    );
    eprintln!("{line}");
    line
}

/// Measured (120 rays, seed 0), the default (crease test and snap) against neither: on
/// the crease 0.409 against 0.573 (cube), 0.461 and 0.571 (CAD); within 3 σ 0.342 and
/// 0.478, 0.375 and 0.472; normal error near the edges 12.6° and 21.1°, 13.1° and 18.9°.
/// The crease test alone gave 0.527, 0.516; 0.452, 0.443; 18.7°, 18.0°. (At 100 rays,
/// seed 7, the CAD part came out worse with the test, 0.534 against 0.493 within 3 σ: the gain shrinks on sparse scans.)
#[test]
fn points_near_creases_stay_on_their_faces() {
    for shape in ["cube", "cad"] {
        let set = scan_set(shape, 0);
        let with = run(&set, Params::default().normals.crease_angle, true);
        let without = run(&set, 90.0, true);
        let line = compare(shape, "without the test", &with, &without);
        // Points on the crease come at least 40 % closer to the surface, and closer
        // than without the test; so do the points within 3 σ; their normals are better.
        assert!(with.on_crease <= 0.6, "{line}");
        assert!(with.on_crease <= 0.95 * without.on_crease, "{line}");
        assert!(with.near <= 0.97 * without.near, "{line}");
        assert!(with.normal_deg < without.normal_deg, "{line}");
    }
}

/// The snap to the faces' planes (`normals.crease_snap`, default on) against the crease
/// test alone. Measured (120 rays, seed 0): on the crease 0.409 against 0.527 (cube),
/// 0.461 against 0.516 (CAD); within 3 σ 0.342 and 0.452, 0.375 and 0.443; normal error
/// near the edges 12.6° and 18.7°, 13.1° and 18.0°.
#[test]
fn points_past_a_crease_go_back_to_its_faces() {
    for shape in ["cube", "cad"] {
        let set = scan_set(shape, 0);
        let angle = Params::default().normals.crease_angle;
        let with = run(&set, angle, true);
        let without = run(&set, angle, false);
        let line = compare(shape, "crease test alone", &with, &without);
        assert!(with.on_crease <= 0.95 * without.on_crease, "{line}");
        assert!(with.near <= 0.9 * without.near, "{line}");
        assert!(with.normal_deg <= without.normal_deg - 3.0, "{line}");
    }
}
