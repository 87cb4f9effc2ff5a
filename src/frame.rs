//! The local tangent frame of a point (paper Eq. 10): origin `p_i`, tangent
//! axes `u, v` and normal `n`, right-handed (`u × v = n`).

use nalgebra::Vector3;

/// An orthonormal right-handed frame at a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    /// Frame origin, world coordinates.
    pub origin: Vector3<f64>,
    /// First tangent axis.
    pub u: Vector3<f64>,
    /// Second tangent axis, `n × u`.
    pub v: Vector3<f64>,
    /// Unit normal.
    pub n: Vector3<f64>,
}

impl LocalFrame {
    /// Completes a unit normal to a frame. `u` is built from the world axis
    /// least aligned with `n`, so the choice is deterministic and well conditioned.
    pub fn from_normal(origin: Vector3<f64>, n: Vector3<f64>) -> Self {
        let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
        let e = if ax <= ay && ax <= az {
            Vector3::x()
        } else if ay <= az {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let u = n.cross(&e).normalize();
        let v = n.cross(&u);
        LocalFrame { origin, u, v, n }
    }

    /// Local coordinates `(x, y, h)` of a world point (design step 2).
    #[inline]
    pub fn to_local(&self, q: &Vector3<f64>) -> (f64, f64, f64) {
        let d = q - self.origin;
        (d.dot(&self.u), d.dot(&self.v), d.dot(&self.n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_orthonormal_and_right_handed() {
        for n in [
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.3, -0.4, 0.5).normalize(),
            Vector3::new(-1.0, 1e-9, 0.0).normalize(),
        ] {
            let f = LocalFrame::from_normal(Vector3::zeros(), n);
            assert!((f.u.norm() - 1.0).abs() < 1e-12);
            assert!((f.v.norm() - 1.0).abs() < 1e-12);
            assert!(f.u.dot(&f.v).abs() < 1e-12 && f.u.dot(&f.n).abs() < 1e-12);
            assert!((f.u.cross(&f.v) - f.n).norm() < 1e-12);
            let (x, y, h) = f.to_local(&(2.0 * f.u - 3.0 * f.v + 0.5 * f.n));
            assert!((x - 2.0).abs() < 1e-12 && (y + 3.0).abs() < 1e-12 && (h - 0.5).abs() < 1e-12);
        }
    }
}
