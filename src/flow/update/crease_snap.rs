//! Step 10 of a point's update at a crease (`normals.crease_snap`): a moved point that lands
//! nearer the other face or past the edge line goes back onto the two faces' half-planes.

use nalgebra::Vector3;

use crate::flow::iterate::Flow;
use crate::flow::update::MIN_SIGHT_COS;

/// `normals.crease_snap`: the fewest neighbours that make a second face at a crease.
const CREASE_FACE_MIN: usize = 8;

/// `normals.crease_snap`: the least fraction of the other face's neighbours whose normals
/// (last iteration's) lie within the crease angle of its plane's.
const CREASE_FACE_AGREEING: f64 = 0.75;

/// `normals.crease_snap`: a face whose plane fits its points to within this many σ (RMS)
/// is planar enough to snap to; curved or mixed ones are left to the flow.
const CREASE_FACE_RMS: f64 = 2.0;

impl Flow {
    /// Step 10 at a crease (`normals.crease_snap`): where the neighbours the crease test
    /// left out form a second face, planes are fitted to both faces (the point's own: the
    /// neighbours it kept, `keep`), and a moved point `q` that lands nearer the other
    /// face's half-plane or past the edge line goes to the nearest point of the two
    /// half-planes (along its line of sight where it moves so), taking the other face's
    /// normal when it lands there. `None`: no crease, or `q` stays.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn crease_snap(
        &self,
        cur: &[[f64; 3]],
        union: &[u32],
        g: usize,
        own: usize,
        q: &Vector3<f64>,
        normal: &Vector3<f64>,
        iteration: usize,
        neighbour_normals: &[Vector3<f64>],
        keep: &[bool],
        on_sheet: Option<&[bool]>,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        use crate::flow::crease::{Crease, FacePlane, Nearest};
        let min_cos = self
            .crease_cos
            .filter(|_| iteration > 0 && self.crease_snap)?;
        let mine = union
            .iter()
            .zip(keep)
            .filter(|&(_, &k)| k)
            .map(|(&j, _)| Vector3::from(cur[j as usize]));
        // The other face: off the point's normal, and on its own sheet of a thin part.
        let others = || {
            union.iter().enumerate().filter(move |&(k, &j)| {
                let c = neighbour_normals[j as usize].dot(normal).abs();
                j as usize != g && c < min_cos && on_sheet.is_none_or(|keep| keep[k])
            })
        };
        let other = FacePlane::fit(others().map(|(_, &j)| Vector3::from(cur[j as usize])))?;
        let planar = |f: &FacePlane| f.rms <= CREASE_FACE_RMS * self.sigma;
        if other.count < CREASE_FACE_MIN || !planar(&other) {
            return None;
        }
        // A face, not scattered points with stray normals: most of its normals are its plane's.
        let agreeing = others()
            .filter(|&(_, &j)| neighbour_normals[j as usize].dot(&other.normal).abs() >= min_cos)
            .count();
        if (agreeing as f64) < CREASE_FACE_AGREEING * other.count as f64 {
            return None;
        }
        let mine = FacePlane::fit(mine).filter(|f| f.count >= CREASE_FACE_MIN && planar(f))?;
        let crease = Crease::new(mine, other, min_cos)?;
        let (target, part) = crease.nearest(q);
        if part == Nearest::First {
            return None;
        }
        let sensor = self.sensors[own];
        let moved = if self.line_of_sight[own] {
            let d = (q - sensor).normalize();
            let plane = &crease.planes()[1];
            let along = plane.normal.dot(&d);
            if part == Nearest::Second && along.abs() >= MIN_SIGHT_COS {
                q - (plane.height(q) / along) * d
            } else {
                q + (target - q).dot(&d) * d
            }
        } else {
            target
        };
        let n = if part == Nearest::Second {
            let n = crease.planes()[1].normal;
            if n.dot(&(sensor - moved)) < 0.0 {
                -n
            } else {
                n
            }
        } else {
            *normal
        };
        moved.iter().all(|v| v.is_finite()).then_some((moved, n))
    }
}
