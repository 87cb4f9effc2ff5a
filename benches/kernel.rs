//! Per-point kernel benchmarks (`cargo bench --bench kernel`): one point's
//! update — frame, resampling of every channel, metric, step — on a noisy
//! sphere seen by n ∈ {1, 4, 10} ring sensors, and its two hottest parts
//! (Delaunay-linear resampling, the pooled metric) alone. See docs/performance.md.

use beltrami::beltrami::{Block, Channel, Metric};
use beltrami::grid::delaunay::LinearInterpolator;
use beltrami::params::{NoiseSigma, NormalMethod, Params};
use beltrami::pipeline::{KernelBench, ScanInput};
use beltrami::synthetic::{ring_sensors, scan, Rng, Shape};
use divan::{black_box, Bencher};

fn main() {
    divan::main();
}

/// Target points updated per benchmark sample.
const POINTS: usize = 256;

fn kernel_with(channels: usize, normals: NormalMethod) -> KernelBench {
    let shape = Shape::Sphere {
        centre: [0.0; 3],
        radius: 1.0,
    };
    let sigma = 0.01;
    let mut rng = Rng::new(11);
    let sensors = ring_sensors(channels, 4.0, 0.2, 110, 0.6);
    let clouds: Vec<Vec<[f64; 3]>> = sensors
        .iter()
        .map(|s| scan(&shape, s, sigma, &mut rng).0)
        .collect();
    let inputs: Vec<ScanInput> = clouds
        .iter()
        .zip(&sensors)
        .map(|(p, s)| ScanInput {
            name: "view",
            points: p,
            sensor: s.position,
            rotation: beltrami::pipeline::IDENTITY_ROTATION,
            weight: None,
            sigma: None,
        })
        .collect();
    let mut params = Params::default();
    params.noise_sigma = NoiseSigma::Given(sigma);
    params.normals.method = normals;
    KernelBench::new(&inputs, &[0], &params).expect("kernel set-up")
}

/// One point-update at n channels (defaults but PCA normals: consensus, grid 21, window
/// 7, linear).
#[divan::bench(args = [1, 4, 10], sample_count = 40)]
fn point_update(bencher: Bencher, channels: usize) {
    updates(bencher, kernel_with(channels, NormalMethod::Pca));
}

/// Updates `POINTS` target points spread over the set per sample.
fn updates(bencher: Bencher, mut k: KernelBench) {
    let step = (k.len() / POINTS).max(1);
    bencher
        .counter(divan::counter::ItemsCount::new(POINTS))
        .bench_local(|| {
            let mut acc = 0.0;
            for i in 0..POINTS {
                acc += k.update((i * step) % k.len())[0];
            }
            black_box(acc)
        });
}

/// The same with `normals.method: robust` (the default; the forward search of `normals`).
#[divan::bench(args = [1, 4, 10], sample_count = 40)]
fn point_update_robust(bencher: Bencher, channels: usize) {
    updates(bencher, kernel_with(channels, NormalMethod::Robust));
}

/// Samples as the pipeline sees them: `n` points uniform in the disk of
/// radius R = 1, resampled onto the 11 × 11 block at spacing R/10.
fn disk_samples(n: usize, sets: usize) -> Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let mut rng = Rng::new(3);
    (0..sets)
        .map(|_| {
            let (mut xs, mut ys, mut hs) = (Vec::new(), Vec::new(), Vec::new());
            while xs.len() < n {
                let (x, y) = (2.0 * rng.uniform() - 1.0, 2.0 * rng.uniform() - 1.0);
                if x * x + y * y <= 1.0 {
                    xs.push(x);
                    ys.push(y);
                    hs.push(0.05 * rng.normal());
                }
            }
            (xs, ys, hs)
        })
        .collect()
}

/// Delaunay-linear resampling of one channel's `n` neighbours onto the block.
#[divan::bench(args = [16, 40, 96], sample_count = 40)]
fn resample_linear(bencher: Bencher, n: usize) {
    let data = disk_samples(n, 64);
    let block = Block::new(3);
    let mut li = LinearInterpolator::new();
    let mut values = vec![0.0; block.len()];
    let mut present = vec![false; block.len()];
    bencher
        .counter(divan::counter::ItemsCount::new(data.len()))
        .bench_local(|| {
            for (xs, ys, hs) in &data {
                li.interpolate_block(xs, ys, hs, 0.1, block.nb, &mut values, &mut present);
            }
            black_box(values[block.centre()])
        });
}

/// The pooled metric at the centre stencil over `c` fully present channels.
#[divan::bench(args = [1, 4, 10], sample_count = 40)]
fn metric(bencher: Bencher, c: usize) {
    let block = Block::new(3);
    let mut rng = Rng::new(5);
    let grids: Vec<(Vec<f64>, Vec<bool>)> = (0..c)
        .map(|_| {
            let v: Vec<f64> = (0..block.len()).map(|_| 0.01 * rng.normal()).collect();
            (v, vec![true; block.len()])
        })
        .collect();
    let mut scratch = Vec::new();
    bencher.bench_local(|| {
        let views = grids.iter().map(|(v, p)| Channel {
            values: v,
            present: p,
        });
        black_box(Metric::at_centre_stencil(views, &block, 20.0, &mut scratch))
    });
}

/// The same, triangulation only (no node wanted).
#[divan::bench(args = [16, 40, 96], sample_count = 40)]
fn triangulate_only(bencher: Bencher, n: usize) {
    let data = disk_samples(n, 64);
    let block = Block::new(3);
    let mut li = LinearInterpolator::new();
    let mut values = vec![0.0; block.len()];
    let mut present = vec![false; block.len()];
    let none = vec![false; block.len()];
    bencher
        .counter(divan::counter::ItemsCount::new(data.len()))
        .bench_local(|| {
            for (xs, ys, hs) in &data {
                li.interpolate_nodes(xs, ys, hs, 0.1, block.nb, &none, &mut values, &mut present);
            }
            black_box(values[block.centre()])
        });
}
