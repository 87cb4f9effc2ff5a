//! Scans, their rigid poses, and the scan set of one job.
//!
//! A scan is a point cloud in its sensor frame plus a pose `T_c` that maps it
//! to the shared world frame: `p_world = R · p + t`. All processing happens in
//! the world frame; per-scan outputs are mapped back with the inverse pose.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;

/// Tolerance on `RᵀR = I` and `det R = 1` for a pose to count as rigid.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Why a pose was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A matrix entry, translation or quaternion component is NaN or infinite.
    #[error("pose has a non-finite entry")]
    NonFinite,
    /// The quaternion has (near) zero length and cannot be normalised.
    #[error("quaternion has zero length")]
    ZeroQuaternion,
    /// The rotation block is not orthonormal with determinant +1.
    #[error("rotation is not orthonormal with determinant +1 (max |RᵀR − I| = {deviation:.3e}, det = {det:.6}); the pose must be rigid")]
    NotRigid {
        /// Largest entry of `|RᵀR − I|`.
        deviation: f64,
        /// Determinant of the rotation block.
        det: f64,
    },
    /// The last row of a 4×4 matrix is not `0 0 0 1`.
    #[error("last row of the 4x4 matrix must be 0 0 0 1, got {0:?}")]
    BadLastRow([f64; 4]),
}

/// A rigid transform from a scan's sensor frame to the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation `R` (orthonormal, det +1).
    pub rotation: Matrix3<f64>,
    /// Translation `t`, world units; also the sensor position in the world.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::identity()
    }
}

impl Pose {
    /// The identity pose.
    pub fn identity() -> Self {
        Pose {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a row-major 4×4 matrix `[r00 r01 r02 tx, r10 … ty, r20 … tz, 0 0 0 1]`.
    pub fn from_row_major(m: &[f64; 16]) -> Result<Self, PoseError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite);
        }
        let last = [m[12], m[13], m[14], m[15]];
        if last != [0.0, 0.0, 0.0, 1.0] {
            return Err(PoseError::BadLastRow(last));
        }
        let rotation = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let pose = Pose {
            rotation,
            translation: Vector3::new(m[3], m[7], m[11]),
        };
        pose.check_rigid()?;
        Ok(pose)
    }

    /// From a translation and a quaternion in `(x, y, z, w)` order, the
    /// standard convention `p_world = R(q) · p + t`. The quaternion is normalised.
    pub fn from_translation_quaternion(t: [f64; 3], q_xyzw: [f64; 4]) -> Result<Self, PoseError> {
        let rotation = rotation_from_quaternion(q_xyzw)?;
        if t.iter().any(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite);
        }
        let pose = Pose {
            rotation,
            translation: Vector3::from(t),
        };
        pose.check_rigid()?;
        Ok(pose)
    }

    /// From a Stanford `.conf` `bmesh` line's `tx ty tz qx qy qz qw`. Those
    /// files rotate by the conjugate quaternion: `p_world = R(q)ᵀ · p + t`.
    pub fn from_stanford(t: [f64; 3], q_xyzw: [f64; 4]) -> Result<Self, PoseError> {
        let mut pose = Pose::from_translation_quaternion(t, q_xyzw)?;
        pose.rotation = pose.rotation.transpose();
        Ok(pose)
    }

    fn check_rigid(&self) -> Result<(), PoseError> {
        let r = &self.rotation;
        let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
        let det = r.determinant();
        if deviation > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(PoseError::NotRigid { deviation, det });
        }
        Ok(())
    }

    /// Maps a sensor-frame point to the world frame.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// Maps a world-frame point back to the sensor frame.
    pub fn apply_inverse(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * (p - self.translation)
    }

    /// Row-major 4×4 matrix, for reports.
    pub fn to_row_major(&self) -> [f64; 16] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z,
            0.0,
            0.0,
            0.0,
            1.0,
        ]
    }
}

fn rotation_from_quaternion(q: [f64; 4]) -> Result<Matrix3<f64>, PoseError> {
    if q.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let quat = Quaternion::new(q[3], q[0], q[1], q[2]);
    if quat.norm() < 1e-12 {
        return Err(PoseError::ZeroQuaternion);
    }
    Ok(*UnitQuaternion::from_quaternion(quat)
        .to_rotation_matrix()
        .matrix())
}

/// Serialisable summary of a pose.
#[derive(Debug, Clone, Serialize)]
pub struct PoseSummary {
    /// Row-major 4×4 matrix.
    pub matrix: [f64; 16],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_matrix_and_stanford_agree() {
        // 90° about +z: q = (0, 0, sin45, cos45).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let q = [0.0, 0.0, h, h];
        let a = Pose::from_translation_quaternion([1.0, 2.0, 3.0], q).unwrap();
        let m = [
            0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let b = Pose::from_row_major(&m).unwrap();
        assert!((a.rotation - b.rotation).abs().max() < 1e-12);
        assert_eq!(a.translation, b.translation);
        let p = Vector3::new(1.0, 0.0, 0.0);
        assert!((a.apply(&p) - Vector3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
        // Stanford convention: conjugate rotation, i.e. -90° about z.
        let s = Pose::from_stanford([1.0, 2.0, 3.0], q).unwrap();
        assert!((s.apply(&p) - Vector3::new(1.0, 1.0, 3.0)).norm() < 1e-12);
        let conj = Pose::from_translation_quaternion([1.0, 2.0, 3.0], [0.0, 0.0, -h, h]).unwrap();
        assert!((s.rotation - conj.rotation).abs().max() < 1e-12);
        assert!((a.apply_inverse(&a.apply(&p)) - p).norm() < 1e-12);
    }

    #[test]
    fn unnormalised_quaternion_is_normalised() {
        let a = Pose::from_translation_quaternion([0.0; 3], [0.0, 0.0, 2.0, 2.0]).unwrap();
        assert!((a.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn non_rigid_rejected() {
        let m = [
            2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        assert!(matches!(
            Pose::from_row_major(&m),
            Err(PoseError::NotRigid { .. })
        ));
        let mirror = [
            -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        assert!(matches!(
            Pose::from_row_major(&mirror),
            Err(PoseError::NotRigid { .. })
        ));
        let last = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0,
        ];
        assert!(matches!(
            Pose::from_row_major(&last),
            Err(PoseError::BadLastRow(_))
        ));
        assert_eq!(
            Pose::from_translation_quaternion([0.0; 3], [0.0; 4]),
            Err(PoseError::ZeroQuaternion)
        );
        assert_eq!(
            Pose::from_translation_quaternion([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            Err(PoseError::NonFinite)
        );
    }
}
