//! RMS distance to the true surface, in units of σ, binned by each point's distance to the
//! nearest sharp edge (30°) of the ground-truth mesh: where near-edge error comes from.
//!
//! `cargo run --release --example edge_errors -- GT.ply SIGMA PRED.ply [PRED.ply ...]`
//! (docs/algorithm.md, "Near sharp edges").
use beltrami::io::ply::{read_ply, ReadOptions};
use beltrami::mesh::{Mesh, MeshIndex, SegmentIndex};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let gt = read_ply(a[1].as_ref(), &ReadOptions { want_faces: true }).unwrap();
    let mesh = Mesh::from_ply(&gt).unwrap();
    let index = MeshIndex::new(&mesh).unwrap();
    let edges = SegmentIndex::new(&mesh.sharp_edges(30.0));
    let sigma: f64 = a[2].parse().unwrap();
    let bins = [0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 1e9];
    for f in &a[3..] {
        let c = read_ply(f.as_ref(), &ReadOptions::default()).unwrap();
        let mut s = vec![(0.0, 0usize); bins.len()];
        for p in &c.positions {
            let d = edges.distance(p) / sigma;
            let e = index.distance(p);
            let b = bins.iter().position(|&x| d < x).unwrap();
            s[b].0 += e * e;
            s[b].1 += 1;
        }
        let line: Vec<String> = s
            .iter()
            .zip(bins)
            .map(|((e, n), b)| {
                format!("<{b}σ: {:.4} ({n})", (e / *n.max(&1) as f64).sqrt() / sigma)
            })
            .collect();
        let near: (f64, usize) = s[..7].iter().fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let all: (f64, usize) = s.iter().fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let rms = |(e, n): (f64, usize)| (e / n.max(1) as f64).sqrt() / sigma;
        println!(
            "{f}: within 5σ {:.4}, all {:.4}; {}",
            rms(near),
            rms(all),
            line.join("  ")
        );
    }
}
