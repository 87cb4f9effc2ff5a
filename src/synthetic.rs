//! Seeded synthetic scans with known ground truth, for tests, examples and
//! benchmarks: analytic shapes sampled by a virtual range sensor, with depth
//! noise along the rays. Same seed, same points, on every machine.

use nalgebra::Vector3;

/// A small, fast, portable generator (SplitMix64); not for cryptography.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// An analytic surface a virtual sensor can see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Sphere with centre and radius.
    Sphere {
        /// Centre.
        centre: [f64; 3],
        /// Radius.
        radius: f64,
    },
    /// Axis-aligned cube centred at the origin with the given half size.
    Cube {
        /// Half edge length.
        half: f64,
    },
}

impl Shape {
    /// First hit of the ray `o + s·d` (`d` unit) with `s > 0`.
    pub fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        match *self {
            Shape::Sphere { centre, radius } => {
                let oc = o - Vector3::from(centre);
                let b = oc.dot(d);
                let c = oc.norm_squared() - radius * radius;
                let disc = b * b - c;
                if disc < 0.0 {
                    return None;
                }
                let s = -b - disc.sqrt();
                (s > 0.0).then_some(s)
            }
            Shape::Cube { half } => {
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..3 {
                    if d[k].abs() < 1e-300 {
                        if o[k].abs() > half {
                            return None;
                        }
                        continue;
                    }
                    let a = (-half - o[k]) / d[k];
                    let b = (half - o[k]) / d[k];
                    t0 = t0.max(a.min(b));
                    t1 = t1.min(a.max(b));
                }
                (t0 <= t1 && t0 > 0.0).then_some(t0)
            }
        }
    }

    /// Unsigned distance from a point to the surface.
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        match *self {
            Shape::Sphere { centre, radius } => ((p - Vector3::from(centre)).norm() - radius).abs(),
            Shape::Cube { half } => {
                let q = p.abs() - Vector3::repeat(half);
                let outside = q.map(|v| v.max(0.0)).norm();
                let inside = q.max().min(0.0);
                (outside + inside).abs()
            }
        }
    }

    /// Radius of a sphere around the origin-centred bounding box (a size scale).
    pub fn size(&self) -> f64 {
        match *self {
            Shape::Sphere { radius, .. } => radius,
            Shape::Cube { half } => half * 3f64.sqrt(),
        }
    }
}

/// A virtual range sensor: rays on a regular angular grid around the
/// direction to `target`, depth noise `sigma` along each ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    /// Sensor position, world frame.
    pub position: [f64; 3],
    /// Point the sensor looks at.
    pub target: [f64; 3],
    /// Rays per side of the angular grid.
    pub rays: usize,
    /// Full field of view per side, radians.
    pub fov: f64,
}

/// World-frame points the sensor sees on `shape`, with Gaussian depth noise
/// of standard deviation `sigma` along each ray; also the clean hits.
pub fn scan(
    shape: &Shape,
    sensor: &Sensor,
    sigma: f64,
    rng: &mut Rng,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let o = Vector3::from(sensor.position);
    let forward = (Vector3::from(sensor.target) - o).normalize();
    let helper = if forward.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let right = forward.cross(&helper).normalize();
    let up = right.cross(&forward);
    let (mut noisy, mut clean) = (Vec::new(), Vec::new());
    let n = sensor.rays.max(2);
    for i in 0..n {
        for j in 0..n {
            let ax = (i as f64 / (n - 1) as f64 - 0.5) * sensor.fov;
            let ay = (j as f64 / (n - 1) as f64 - 0.5) * sensor.fov;
            let d = (forward + ax.tan() * right + ay.tan() * up).normalize();
            if let Some(s) = shape.intersect(&o, &d) {
                let hit = o + s * d;
                let p = o + (s + sigma * rng.normal()) * d;
                clean.push([hit.x, hit.y, hit.z]);
                noisy.push([p.x, p.y, p.z]);
            }
        }
    }
    (noisy, clean)
}

/// `k` sensors evenly spaced on a ring of radius `distance` around the origin
/// in the x–z plane, raised by `elevation` radians, all looking at the origin.
pub fn ring_sensors(k: usize, distance: f64, elevation: f64, rays: usize, fov: f64) -> Vec<Sensor> {
    (0..k)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / k as f64;
            let (ce, se) = (elevation.cos(), elevation.sin());
            Sensor {
                position: [
                    distance * ce * a.cos(),
                    distance * se,
                    distance * ce * a.sin(),
                ],
                target: [0.0; 3],
                rays,
                fov,
            }
        })
        .collect()
}

/// Root mean square of the distances of `points` to `shape`.
pub fn rms_distance(shape: &Shape, points: &[[f64; 3]]) -> f64 {
    let sum: f64 = points
        .iter()
        .map(|p| shape.distance(&Vector3::from(*p)).powi(2))
        .sum();
    (sum / points.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clean_hits_lie_on_the_surface() {
        let mut rng = Rng::new(1);
        for shape in [
            Shape::Sphere {
                centre: [0.0; 3],
                radius: 1.0,
            },
            Shape::Cube { half: 0.7 },
        ] {
            for s in ring_sensors(3, 4.0, 0.3, 30, 0.6) {
                let (noisy, clean) = scan(&shape, &s, 0.01, &mut rng);
                assert!(!clean.is_empty());
                assert!(clean
                    .iter()
                    .all(|p| shape.distance(&Vector3::from(*p)) < 1e-12));
                assert!(rms_distance(&shape, &noisy) > 0.003);
            }
        }
    }

    #[test]
    fn same_seed_same_points() {
        let s = ring_sensors(1, 4.0, 0.0, 10, 0.5)[0];
        let shape = Shape::Sphere {
            centre: [0.0; 3],
            radius: 1.0,
        };
        let a = scan(&shape, &s, 0.01, &mut Rng::new(5));
        let b = scan(&shape, &s, 0.01, &mut Rng::new(5));
        assert_eq!(a, b);
    }
}
