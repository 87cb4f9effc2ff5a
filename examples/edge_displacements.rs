//! For a `beltrami synth` set: each denoised sample against its clean sample (same row, sensor
//! frame), split into the part along the sensor ray and across it, for clean samples within 2σ
//! of a sharp edge, plus the along-ray part binned by edge distance.
//!
//! `cargo run --release --example edge_displacements -- SET_DIR VARIANT SIGMA` reads
//! `SET_DIR/out/VARIANT-scans/*.ply` (docs/algorithm.md, "Near sharp edges").
use beltrami::io::ply::{read_ply, ReadOptions};
use beltrami::mesh::{Mesh, SegmentIndex};
use nalgebra::{Matrix4, Vector3, Vector4};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let dir = std::path::Path::new(&a[1]);
    let variant = &a[2];
    let sigma: f64 = a[3].parse().unwrap();
    let gt = read_ply(&dir.join("gt.ply"), &ReadOptions { want_faces: true }).unwrap();
    let mesh = Mesh::from_ply(&gt).unwrap();
    let edges = SegmentIndex::new(&mesh.sharp_edges(30.0));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap();
    let (mut along, mut perp, mut n, mut along_noisy) = (0.0, 0.0, 0, 0.0);
    let bins = [0.5, 1.0, 2.0, 3.0, 5.0, 1e9];
    let mut hist = vec![(0.0, 0.0, 0usize); bins.len()];
    for (k, sc) in meta["scans"].as_array().unwrap().iter().enumerate() {
        let name = sc["name"].as_str().unwrap();
        let m: Vec<f64> = sc["true_pose"]
            .as_array()
            .map(|v| v.iter().map(|x| x.as_f64().unwrap()).collect())
            .unwrap_or_else(|| {
                sc["true_pose"]["matrix"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect()
            });
        let pose = Matrix4::from_row_slice(&m);
        let clean = read_ply(
            &dir.join(format!("clean/{name}.ply")),
            &ReadOptions::default(),
        )
        .unwrap();
        let noisy = read_ply(
            &dir.join(format!("scans/{name}.ply")),
            &ReadOptions::default(),
        )
        .unwrap();
        let den = read_ply(
            &dir.join(format!("out/{variant}-scans/{name}.ply")),
            &ReadOptions::default(),
        )
        .unwrap();
        for i in 0..clean.positions.len() {
            let c = Vector3::from(clean.positions[i]);
            let w = pose * Vector4::new(c.x, c.y, c.z, 1.0);
            let d = edges.distance(&[w.x, w.y, w.z]);
            let ray = c.normalize();
            let e = Vector3::from(den.positions[i]) - c;
            let bi = bins.iter().position(|&b| d / sigma < b).unwrap();
            let en0 = Vector3::from(noisy.positions[i]) - c;
            hist[bi].0 += e.dot(&ray).powi(2);
            hist[bi].1 += en0.norm_squared();
            hist[bi].2 += 1;
            if d > 2.0 * sigma {
                continue;
            }
            let en = Vector3::from(noisy.positions[i]) - c;
            let a1 = e.dot(&ray);
            along += a1 * a1;
            perp += (e - a1 * ray).norm_squared();
            n += 1;
            along_noisy += en.norm_squared();
        }
        let _ = k;
    }
    let r = |x: f64| (x / n as f64).sqrt() / sigma;
    let line: Vec<String> = hist
        .iter()
        .zip(bins)
        .map(|(h, b)| {
            format!(
                "<{b}σ: {:.2}/{:.2} ({})",
                (h.0 / h.2.max(1) as f64).sqrt() / sigma,
                (h.1 / h.2.max(1) as f64).sqrt() / sigma,
                h.2
            )
        })
        .collect();
    println!(
        "  along-ray denoised/noisy by clean edge distance: {}",
        line.join("  ")
    );
    println!("{variant}: clean points within 2σ of an edge: {n}; displacement RMS / σ: noisy {:.3}, denoised along ray {:.3}, across {:.3}", r(along_noisy), r(along), r(perp));
}
