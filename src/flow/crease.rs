//! Two faces meeting at a crease: planes fitted to each face's neighbours, and the
//! nearest point of the surface they make (two half-planes joined along their line).
//!
//! The flow fits each point's face only (the crease test, `normals.crease_angle`); a
//! point near the edge whose normal took the other face, or that the face's fit carries
//! past the edge, lands off the surface. The nearest point on the two half-planes puts it
//! back on its face or on the edge line, whichever is nearer: it may move along the crease
//! but not off it.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// A plane fitted to a face's points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FacePlane {
    /// Centroid of the points.
    pub centroid: Vector3<f64>,
    /// Unit normal (the covariance's least eigenvector).
    pub normal: Vector3<f64>,
    /// RMS distance of the points from the plane.
    pub rms: f64,
    /// Number of points.
    pub count: usize,
}

impl FacePlane {
    /// The least-squares plane of `points`; `None` for fewer than three.
    pub fn fit(points: impl Iterator<Item = Vector3<f64>> + Clone) -> Option<FacePlane> {
        let mut count = 0usize;
        let mut sum = Vector3::zeros();
        for q in points.clone() {
            sum += q;
            count += 1;
        }
        if count < 3 {
            return None;
        }
        let centroid = sum / count as f64;
        let mut cov = Matrix3::zeros();
        for q in points {
            let d = q - centroid;
            cov += d * d.transpose();
        }
        cov /= count as f64;
        let eig = SymmetricEigen::new(cov);
        let (k, &least) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))?;
        let normal = eig.eigenvectors.column(k).into_owned();
        (normal.iter().all(|v| v.is_finite()) && normal.norm() > 0.5).then(|| FacePlane {
            centroid,
            normal: normal.normalize(),
            rms: least.max(0.0).sqrt(),
            count,
        })
    }

    /// Signed distance of `q` from the plane.
    pub fn height(&self, q: &Vector3<f64>) -> f64 {
        (q - self.centroid).dot(&self.normal)
    }
}

/// Which part of the crease surface a point is nearest to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Nearest {
    /// The first face, inside its half-plane.
    First,
    /// The second face, inside its half-plane.
    Second,
    /// The edge line where they meet.
    Edge,
}

/// Two faces' planes and the half of each that holds its points.
#[derive(Debug, Clone, Copy)]
pub struct Crease {
    planes: [FacePlane; 2],
    /// A point of the edge line and its unit direction.
    origin: Vector3<f64>,
    direction: Vector3<f64>,
    /// Per face: the unit direction in its plane, across the edge, towards its points.
    inward: [Vector3<f64>; 2],
}

impl Crease {
    /// The crease of two faces whose normals are at least `min_angle_cos` apart
    /// (`|n₁·n₂| ≤ min_angle_cos`); `None` when they are closer to parallel.
    pub fn new(first: FacePlane, second: FacePlane, min_angle_cos: f64) -> Option<Crease> {
        let (n1, n2) = (first.normal, second.normal);
        if n1.dot(&n2).abs() > min_angle_cos {
            return None;
        }
        let l = n1.cross(&n2);
        let l2 = l.norm_squared();
        if l2.is_nan() || l2 <= 1e-12 {
            return None;
        }
        let (d1, d2) = (n1.dot(&first.centroid), n2.dot(&second.centroid));
        // The point of both planes nearest the origin of coordinates.
        let origin = (d1 * n2.cross(&l) + d2 * l.cross(&n1)) / l2;
        let direction = l / l2.sqrt();
        let side = |n: &Vector3<f64>, c: &Vector3<f64>| {
            let m = direction.cross(n);
            if (c - origin).dot(&m) >= 0.0 {
                m
            } else {
                -m
            }
        };
        Some(Crease {
            inward: [side(&n1, &first.centroid), side(&n2, &second.centroid)],
            planes: [first, second],
            origin,
            direction,
        })
    }

    /// The face planes.
    pub fn planes(&self) -> &[FacePlane; 2] {
        &self.planes
    }

    /// The nearest point to `q` of the two half-planes, and which part it lies on.
    pub fn nearest(&self, q: &Vector3<f64>) -> (Vector3<f64>, Nearest) {
        let on_face = |f: usize| {
            let plane = &self.planes[f];
            let foot = q - plane.height(q) * plane.normal;
            let across = (foot - self.origin).dot(&self.inward[f]);
            if across >= 0.0 {
                (foot, false)
            } else {
                (foot - across * self.inward[f], true)
            }
        };
        let (a, a_edge) = on_face(0);
        let (b, b_edge) = on_face(1);
        let (da, db) = ((q - a).norm_squared(), (q - b).norm_squared());
        let part = |edge: bool, face: Nearest| if edge { Nearest::Edge } else { face };
        if da <= db {
            (a, part(a_edge, Nearest::First))
        } else {
            (b, part(b_edge, Nearest::Second))
        }
    }

    /// The edge line: a point on it and its unit direction.
    pub fn edge(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.origin, self.direction)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_points(normal: Vector3<f64>, u: Vector3<f64>, offset: f64) -> Vec<Vector3<f64>> {
        let v = normal.cross(&u);
        let mut out = Vec::new();
        for i in 0..6 {
            for j in -3..=3 {
                out.push(u * (0.1 + 0.2 * i as f64) + v * (0.2 * j as f64) + normal * offset);
            }
        }
        out
    }

    /// A cube's edge along the y axis: the faces z = 0 (points at x > 0) and x = 0
    /// (points at z < 0).
    fn cube_edge() -> Crease {
        let top = plane_points(Vector3::z(), Vector3::x(), 0.0);
        let side = plane_points(Vector3::x(), -Vector3::z(), 0.0);
        let a = FacePlane::fit(top.iter().copied()).unwrap();
        let b = FacePlane::fit(side.iter().copied()).unwrap();
        assert!(a.rms < 1e-12 && b.rms < 1e-12);
        Crease::new(a, b, 0.7).unwrap()
    }

    #[test]
    fn the_nearest_point_lies_on_the_face_or_the_edge() {
        let c = cube_edge();
        let (o, d) = c.edge();
        assert!(o.x.abs() < 1e-12 && o.z.abs() < 1e-12);
        assert!((d.y.abs() - 1.0).abs() < 1e-12);
        // Above the top face: straight down onto it.
        let (p, part) = c.nearest(&Vector3::new(0.5, 0.3, 0.05));
        assert_eq!(part, Nearest::First);
        assert!((p - Vector3::new(0.5, 0.3, 0.0)).norm() < 1e-12);
        // Inside the solid, nearer the side face.
        let (p, part) = c.nearest(&Vector3::new(-0.02, 0.1, -0.3));
        assert_eq!(part, Nearest::Second);
        assert!((p - Vector3::new(0.0, 0.1, -0.3)).norm() < 1e-12);
        // Beyond both faces, in the wedge outside the edge: onto the edge line.
        let (p, part) = c.nearest(&Vector3::new(-0.03, -0.2, 0.04));
        assert_eq!(part, Nearest::Edge);
        assert!((p - Vector3::new(0.0, -0.2, 0.0)).norm() < 1e-12);
        // Past the edge along the top face's plane: not onto that plane's extension.
        let (p, part) = c.nearest(&Vector3::new(-0.05, 0.0, 0.0));
        assert_ne!(part, Nearest::First);
        assert!(p.x.abs() < 1e-12);
    }

    #[test]
    fn nearly_parallel_faces_make_no_crease() {
        let a = FacePlane::fit(plane_points(Vector3::z(), Vector3::x(), 0.0).into_iter()).unwrap();
        let n = Vector3::new(0.3, 0.0, 1.0).normalize();
        let b = FacePlane::fit(plane_points(n, n.cross(&Vector3::y()), 0.0).into_iter()).unwrap();
        assert!(Crease::new(a, b, 0.9).is_none());
        assert!(Crease::new(a, b, 0.99).is_some());
    }
}
