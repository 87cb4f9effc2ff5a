//! Thin parts of single unstructured clouds (issue 16): the thin-walled tube keeps its two
//! walls apart, and σ `auto` finds the noise on it and on a sphere.

use beltrami::lab::cloud::{noisy_cloud, UnstructuredCloud};
use beltrami::params::{NoiseSigma, Params, ThinParts};
use beltrami::pipeline::{denoise, DenoiseReport, ScanInput, Silent, IDENTITY_ROTATION};

/// `beltrami denoise cloud.ply` on one cloud: one channel, no sensor.
fn run(points: &[[f64; 3]], sigma: NoiseSigma) -> (Vec<[f64; 3]>, DenoiseReport) {
    run_with(
        points,
        sigma,
        ThinParts::Auto,
        Params::default().normals.crease_angle,
    )
}

fn run_with(
    points: &[[f64; 3]],
    sigma: NoiseSigma,
    thin_parts: ThinParts,
    crease_angle: f64,
) -> (Vec<[f64; 3]>, DenoiseReport) {
    let mut params = Params {
        noise_sigma: sigma,
        ..Params::default()
    };
    params.neighbors.thin_parts = thin_parts;
    params.normals.crease_angle = crease_angle;
    denoise_cloud(points, &params)
}

/// One cloud as one channel without a sensor, with `params`.
fn denoise_cloud(points: &[[f64; 3]], params: &Params) -> (Vec<[f64; 3]>, DenoiseReport) {
    let scan = ScanInput {
        name: "cloud",
        points,
        sensor: [0.0; 3],
        rotation: IDENTITY_ROTATION,
        weight: None,
        sigma: None,
    };
    let out = denoise(&[scan], &[0], params, &Silent).unwrap();
    (out.positions.into_iter().flatten().collect(), out.report)
}

/// The built-in tube runs along y with outer radius 0.6 and a wall of 0.04: the mean
/// radial distance of the points sampled on the outer wall minus that of the inner wall's
/// (labels from the clean samples), away from the rims at y = ±0.8.
fn wall_thickness(cloud: &UnstructuredCloud, points: &[[f64; 3]]) -> f64 {
    let radial = |p: &[f64; 3]| p[0].hypot(p[2]);
    let (mut outer, mut inner) = ((0.0, 0usize), (0.0, 0usize));
    for (c, p) in cloud.clean.iter().zip(points) {
        if c[1].abs() > 0.7 {
            continue;
        }
        let side = if radial(c) > 0.58 {
            &mut outer
        } else {
            &mut inner
        };
        side.0 += radial(p);
        side.1 += 1;
    }
    assert!(outer.1 > 100 && inner.1 > 100);
    outer.0 / outer.1 as f64 - inner.0 / inner.1 as f64
}

#[test]
fn thin_tube_keeps_its_walls_apart_and_sigma_auto_finds_the_noise() {
    // Wall 4 % of the radius, noise 1 %: the wall is 4 σ thick, inside R = 5 σ.
    let cloud = noisy_cloud(
        "tube",
        std::env::var("TUBE_N").map_or(10_000, |v| v.parse().unwrap()),
        0.01,
        3,
    )
    .unwrap();
    let before = wall_thickness(&cloud, &cloud.points);
    assert!((before - 0.04).abs() < 0.002, "before {before}");
    for sigma in [NoiseSigma::Given(cloud.sigma_abs), NoiseSigma::Auto] {
        let (out, report) = run(&cloud.points, sigma);
        let after = wall_thickness(&cloud, &out);
        eprintln!(
            "{sigma:?}: σ {:.5} (true {:.5}), wall {before:.5} → {after:.5}",
            report.sigma, cloud.sigma_abs
        );
        assert!(report.unstructured && report.thin_parts);
        assert!(report.iterations[0].thin_part > 1000);
        assert!(after >= 0.9 * before, "{sigma:?}: wall {before} → {after}");
        if sigma == NoiseSigma::Auto {
            let ratio = report.sigma / cloud.sigma_abs;
            assert!((ratio - 1.0).abs() <= 0.15, "σ auto ÷ true {ratio}");
        }
    }
}

#[test]
fn without_thin_parts_separated_the_tube_walls_draw_together() {
    // The mechanism the test above relies on: every neighbour within R = 5 σ fitted, the
    // two walls pull each other in. (The crease test is off too: on its own it leaves
    // out the neighbours whose oblique normals cut both walls, and keeps the wall at
    // 0.86 of its thickness.)
    let cloud = noisy_cloud("tube", 10_000, 0.01, 3).unwrap();
    let before = wall_thickness(&cloud, &cloud.points);
    let (out, report) = run_with(
        &cloud.points,
        NoiseSigma::Given(cloud.sigma_abs),
        ThinParts::Off,
        90.0,
    );
    assert!(!report.thin_parts && report.iterations[0].thin_part == 0);
    let after = wall_thickness(&cloud, &out);
    assert!(after < 0.85 * before, "wall {before} → {after}");
}

/// Mean distance of the points away from the rims to the nearer of the tube's two walls
/// (outer radius 0.6, inner 0.56).
fn wall_distance(cloud: &UnstructuredCloud, points: &[[f64; 3]]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (c, p) in cloud.clean.iter().zip(points) {
        if c[1].abs() > 0.7 {
            continue;
        }
        let r = p[0].hypot(p[2]);
        sum += (r - 0.6).abs().min((r - 0.56).abs());
        n += 1;
    }
    sum / n as f64
}

#[test]
fn a_tube_wall_2_sigma_thick_goes_to_its_faces_not_to_its_middle() {
    // At 2 % the wall is 2 σ: one unimodal slab. Drawn into one sheet at its middle (the
    // flow without the slab step, the default) every point ends σ off both faces, further
    // than the noisy input's 0.6 σ. With `neighbors.slabs: true` the points go to the
    // faces.
    let cloud = noisy_cloud("tube", 10_000, 0.02, 3).unwrap();
    let before = wall_distance(&cloud, &cloud.points);
    let mut params = Params {
        noise_sigma: NoiseSigma::Auto,
        ..Params::default()
    };
    params.neighbors.slabs = true;
    let (out, report) = denoise_cloud(&cloud.points, &params);
    let after = wall_distance(&cloud, &out);
    eprintln!(
        "slab points {} of {}, distance to the walls {before:.5} → {after:.5}",
        report.slab_points,
        out.len()
    );
    assert!(report.sigma_slab.is_some_and(|m| m.applies()));
    // Measured (seed 3): 4,769 slab points, 0.0131 → 0.0091; without the step 0.0165.
    assert!(report.slab_points > out.len() / 3, "{}", report.slab_points);
    assert!(after < 0.8 * before, "{before} → {after}");
    // The default (`neighbors.slabs: false`) draws the slab to its middle.
    let (middle, default) = run(&cloud.points, NoiseSigma::Auto);
    assert_eq!(default.slab_points, 0);
    let middle = wall_distance(&cloud, &middle);
    eprintln!("without the slab step {before:.5} → {middle:.5}");
    assert!(middle > before, "without the slab step {before} → {middle}");
}

/// σ `auto` only (no iterations) of one unstructured cloud.
fn sigma_auto(points: &[[f64; 3]]) -> DenoiseReport {
    let params = Params {
        noise_sigma: NoiseSigma::Auto,
        flow: beltrami::params::FlowParams {
            iterations: 0,
            ..Params::default().flow
        },
        ..Params::default()
    };
    denoise_cloud(points, &params).1
}

#[test]
fn sigma_auto_on_the_tube_at_2_percent_sees_two_sheets_in_one_slab() {
    // The wall is 2 σ: one unimodal slab, 1.6 × σ by the sheet planes (session 10).
    let cloud = noisy_cloud("tube", 10_000, 0.02, 3).unwrap();
    let report = sigma_auto(&cloud.points);
    let ratio = report.sigma / cloud.sigma_abs;
    let slab = report.sigma_slab.expect("pooled moments measured");
    assert!(slab.applies(), "{slab:?}");
    assert!((ratio - 1.0).abs() <= 0.15, "σ auto ÷ true {ratio}");
    let gap = 2.0 * slab.half_gap / 0.04;
    assert!((0.75..=1.25).contains(&gap), "gap ÷ wall {gap}");
}

#[test]
fn sigma_auto_on_a_noisy_sphere_is_within_15_percent() {
    for (fraction, seed) in [(0.005, 1), (0.01, 2), (0.02, 3)] {
        let cloud = noisy_cloud("sphere", 10_000, fraction, seed).unwrap();
        let report = sigma_auto(&cloud.points);
        let ratio = report.sigma / cloud.sigma_abs;
        assert!(
            (ratio - 1.0).abs() <= 0.15,
            "{fraction}: σ auto ÷ true {ratio}"
        );
    }
}
