//! Refinement of the scans against each other before the flow (`registration`).
//!
//! Averaging alone leaves the mean of the few scans that see a point, so a smooth error that
//! every scan carries (a calibration warp, a small residual pose error) survives it at about
//! 1/√k of its size. Here every overlap between two scans is an observation of the
//! difference of their errors, and all of them are solved at once:
//!
//! * for up to [`RegistrationOptions::samples`] points `p` of scan a and every other scan b
//!   that covers `p` (b's nearest point within `coverage_spacings` of b's sample spacing),
//!   the signed distance `r = n · (p − q̄)` from `p` to the PCA plane (centroid `q̄`, normal
//!   `n`) of its `neighbours` nearest points in b;
//! * each scan's error is a displacement `J_i x_c` of its point i, linear in six parameters
//!   `x_c`: with `rigid` a small rotation about the scan's centroid and a translation, with
//!   `warp` a depth-bias field `Σ_k x_ck L_k(u, v)` along the point's viewing direction, the
//!   `L_k` the Legendre polynomials of total degree ≤ 2 in the scan's image coordinates
//!   scaled to [−1, 1] (a range scanner's calibration error is smooth over its image);
//! * corrected, the two points lie on one surface: `n·J_a(p) x_a − n·J_b(q) x_b = r`;
//! * the gauge: only differences between scans are observed, so the parameters of all scans
//!   sum to zero term by term (a motion or bias common to all scans stays);
//! * a weighted least-squares solve with Tukey weights on the residuals' robust scale,
//!   reweighted [`RegistrationOptions::reweightings`] times, and the whole repeated for
//!   [`RegistrationOptions::rounds`] rounds with new correspondences.
//!
//! Viewing direction and image coordinates: for a scan whose sensor is known (`perspective`,
//! the pose's translation placed apart from the scan) the ray from the sensor and the ray's
//! slopes in the scan frame (x/z, y/z); otherwise the scan frame's z axis (the depth axis of
//! range-scanner exports such as the Stanford scans) and the scan-frame x, y. The space of
//! polynomials of total degree ≤ 2 does not change under an affine change of image
//! coordinates, so the field does not depend on how the image axes are turned or scaled.
//!
//! Each round's rigid increment is applied as an exact rotation about the scan's centroid
//! (the rotation vector's exponential, which agrees with the linearised `J_i x_c` to first
//! order) and a translation, so the rigid part of the correction is a rigid motion: the
//! rounds' motions are composed per scan into [`ScanCorrection::rigid`], which maps each input
//! point to its corrected position exactly with `rigid`, and up to the warp's displacement
//! ([`ScanCorrection::warp_rms`]) with `rigid_warp`.
//!
//! Pure computation, parallel, with the normal equations summed in a fixed order: the
//! result is the same for any thread count.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::neighborhood::ScanIndex;
use crate::normals::CovarianceAccumulator;
use crate::params::RegistrationMode;

/// Parameters per scan: six rigid (rotation vector times the scan's extent, translation),
/// then six warp (the Legendre coefficients); a mode leaves the others at zero.
pub const TERMS: usize = 12;

/// Legendre terms of the warp field.
pub const WARP_TERMS: usize = 6;

/// One scan as the registration sees it.
#[derive(Debug, Clone, Copy)]
pub struct ScanGeometry<'a> {
    /// World-frame points, all finite.
    pub points: &'a [[f64; 3]],
    /// The pose's translation, world frame.
    pub sensor: [f64; 3],
    /// The pose's rotation (scan frame → world), row-major.
    pub rotation: [[f64; 3]; 3],
    /// Whether `sensor` is the sensor position (rays from it); else the scan frame's z axis.
    pub perspective: bool,
}

/// Knobs of the solve; the defaults are what `registration` uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegistrationOptions {
    /// Sampled points per scan (evenly strided). Default 3,000.
    pub samples: usize,
    /// Nearest points of the other scan for its local plane. Default 10.
    pub neighbours: usize,
    /// Coverage: the other scan's nearest point within this many of its sample spacings.
    /// Default 4.
    pub coverage_spacings: f64,
    /// Rounds of correspondences and solve. Default 3.
    pub rounds: usize,
    /// Tukey reweightings per round. Default 3.
    pub reweightings: usize,
    /// Tukey cutoff in robust standard deviations (1.4826 · MAD). Default 4.685.
    pub cutoff: f64,
    /// The correction is applied only when it lowers the median overlap distance to at most
    /// this fraction of what it was; otherwise the scans stay as given (a model that does
    /// not explain the disagreement only moves them). Default 0.8.
    pub accept_ratio: f64,
    /// Weight of the penalty on each scan's mean squared displacement, relative to one
    /// overlap observation: a direction the overlaps barely see (a depth bias along rays
    /// that graze the surface, where `n · d ≈ 0`) would otherwise take large values for a
    /// small gain. Default 0.01 (a direction seen with |n · J| = 1 is shrunk by about 1 %).
    pub move_penalty: f64,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        RegistrationOptions {
            samples: 3_000,
            neighbours: 10,
            coverage_spacings: 4.0,
            rounds: 3,
            reweightings: 3,
            cutoff: 4.685,
            accept_ratio: 0.8,
            move_penalty: 0.01,
        }
    }
}

/// A rigid motion `p ↦ R p + t` of the registration's frame (the frame of the points given
/// to [`register`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RigidMotion {
    /// `R`, row-major; orthonormal with determinant +1 (to rounding).
    pub rotation: [[f64; 3]; 3],
    /// `t`, world units.
    pub translation: [f64; 3],
}

impl RigidMotion {
    /// The identity.
    pub const IDENTITY: RigidMotion = RigidMotion {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// `R` as a matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::from_row_slice(&self.rotation.concat())
    }

    fn from_parts(r: &Matrix3<f64>, t: &Vector3<f64>) -> RigidMotion {
        RigidMotion {
            rotation: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]),
            translation: [t.x, t.y, t.z],
        }
    }

    /// `R p + t`.
    pub fn apply(&self, p: &[f64; 3]) -> [f64; 3] {
        let q = self.matrix() * Vector3::from(*p) + Vector3::from(self.translation);
        [q.x, q.y, q.z]
    }

    /// `self ∘ first`: first `first`, then `self`.
    pub fn after(&self, first: &RigidMotion) -> RigidMotion {
        let r = self.matrix();
        RigidMotion::from_parts(
            &(r * first.matrix()),
            &(r * Vector3::from(first.translation) + Vector3::from(self.translation)),
        )
    }

    /// The rotation angle, degrees.
    pub fn angle_deg(&self) -> f64 {
        let r = self.matrix();
        (0.5 * (r.trace() - 1.0))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }
}

/// What the registration did to one scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanCorrection {
    /// Root-mean-square length of the displacement applied to its points, world units.
    pub rms_move: f64,
    /// Largest displacement applied, world units.
    pub max_move: f64,
    /// `rigid`, `rigid_warp`: the rotation angle of [`ScanCorrection::rigid`], degrees
    /// (0 with `warp`).
    pub rotation_deg: f64,
    /// `rigid`, `rigid_warp`: the translation parameters (the estimated error's translation
    /// at the scan's centroid: the correction moves the centroid by about minus this), world
    /// units (zero with `warp`).
    pub translation: [f64; 3],
    /// The rigid part of the correction, composed over the rounds: a point `p` of the scan
    /// (as given to [`register`]) goes to `rigid.apply(p)`, plus the warp's displacement with
    /// `rigid_warp`. The identity with `warp`. Like the other fields, what the correction
    /// does or would have done: see [`RegistrationReport::applied`].
    pub rigid: RigidMotion,
    /// `warp`, `rigid_warp`: root-mean-square length of the displacement beyond the rigid
    /// part (the warp's), world units; 0 with `rigid`.
    pub warp_rms: f64,
    /// The parameters accumulated over the rounds: rotation vector times the scan's extent
    /// and translation (`rigid`), then the Legendre coefficients in the order 1, u, v, P₂(u),
    /// uv, P₂(v) (`warp`), world units; zero where the mode has none.
    pub parameters: [f64; TERMS],
    /// Overlap observations of this scan (as a or b) in the last round.
    pub observations: usize,
}

/// What the registration did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegistrationReport {
    /// `rigid` or `warp`.
    pub mode: RegistrationMode,
    /// Median |signed distance| over all overlap observations before, world units.
    pub residual_before: Option<f64>,
    /// The same after the correction (new correspondences), world units.
    pub residual_after: Option<f64>,
    /// Whether the correction was applied (it lowered the residual to at most
    /// [`RegistrationOptions::accept_ratio`] of before); the moves below are what it would
    /// have done.
    pub applied: bool,
    /// Per scan.
    pub scans: Vec<ScanCorrection>,
    /// The options used.
    pub options: RegistrationOptions,
    /// With `auto`: each model tried, with its median overlap distance after and whether it
    /// passed the acceptance test; `mode` is the one chosen.
    pub tried: Vec<Candidate>,
}

/// One model tried by `registration: auto`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    /// `rigid` or `warp`.
    pub mode: RegistrationMode,
    /// Median overlap distance after, world units.
    pub residual_after: Option<f64>,
    /// Whether it passed the acceptance test.
    pub applied: bool,
}

/// Per-scan fixed geometry of the error model.
struct Model {
    /// Per point: image coordinates in [−1, 1] (`warp`).
    uv: Vec<[f64; 2]>,
    /// Per point: unit viewing direction (`warp`); empty for `rigid`.
    dirs: Vec<Vector3<f64>>,
    /// `rigid`: centre of rotation and the length that scales the rotation parameters.
    centre: Vector3<f64>,
    extent: f64,
}

impl Model {
    fn new(s: &ScanGeometry<'_>, mode: RegistrationMode) -> Model {
        let n = s.points.len();
        let mut centre = Vector3::zeros();
        for p in s.points {
            centre += Vector3::from(*p);
        }
        centre /= n.max(1) as f64;
        let extent = s
            .points
            .iter()
            .map(|p| (Vector3::from(*p) - centre).norm())
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        if !warp(mode) {
            return Model {
                uv: Vec::new(),
                dirs: Vec::new(),
                centre,
                extent,
            };
        }
        let r = Matrix3::from_row_slice(&s.rotation.concat());
        let axis = r.column(2).into_owned();
        let t = Vector3::from(s.sensor);
        let mut uv = Vec::with_capacity(n);
        let mut dirs = Vec::with_capacity(n);
        for p in s.points {
            let w = Vector3::from(*p) - t;
            let local = r.transpose() * w;
            if s.perspective {
                let z = if local.z.abs() > 0.0 {
                    local.z.abs()
                } else {
                    f64::MIN_POSITIVE
                };
                uv.push([local.x / z, local.y / z]);
                dirs.push(w.try_normalize(0.0).unwrap_or(axis));
            } else {
                uv.push([local.x, local.y]);
                dirs.push(axis);
            }
        }
        // Scale each image coordinate to [−1, 1] over the scan.
        for a in 0..2 {
            let (lo, hi) = uv
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), q| {
                    (lo.min(q[a]), hi.max(q[a]))
                });
            let half = 0.5 * (hi - lo);
            let mid = 0.5 * (hi + lo);
            for q in &mut uv {
                q[a] = if half > 0.0 { (q[a] - mid) / half } else { 0.0 };
            }
        }
        Model {
            uv,
            dirs,
            centre,
            extent,
        }
    }

    /// `nᵀ J_i`: how the signed distance along `n` changes with each parameter.
    fn row(
        &self,
        mode: RegistrationMode,
        i: usize,
        p: &Vector3<f64>,
        n: &Vector3<f64>,
    ) -> [f64; TERMS] {
        let mut row = [0.0; TERMS];
        if rigid(mode) {
            // Displacement ω × (p − centre) + t with ω = x[0..3] / extent.
            let d = p - self.centre;
            let m = d.cross(n) / self.extent; // n · (ω × d) = ω · (d × n)
            row[..6].copy_from_slice(&[m.x, m.y, m.z, n.x, n.y, n.z]);
        }
        if warp(mode) {
            let [u, v] = self.uv[i];
            let c = n.dot(&self.dirs[i]);
            for (r, l) in row[6..].iter_mut().zip(legendre(u, v)) {
                *r = c * l;
            }
        }
        row
    }

    /// The rigid part of the correction for parameters x: the rotation by −ω (ω = x[0..3]
    /// / extent) about the centre, then the translation by −x[3..6], so that
    /// `p ↦ p − J_i x` to first order. The identity without a rigid part.
    fn rigid_step(&self, mode: RegistrationMode, x: &[f64]) -> RigidMotion {
        if !rigid(mode) {
            return RigidMotion::IDENTITY;
        }
        let w = Vector3::new(x[0], x[1], x[2]) / self.extent;
        let r = *Rotation3::new(-w).matrix();
        let t = self.centre - r * self.centre - Vector3::new(x[3], x[4], x[5]);
        RigidMotion::from_parts(&r, &t)
    }

    /// The warp part of the displacement `J_i x` of point i (zero without a warp).
    fn warp_displacement(&self, mode: RegistrationMode, i: usize, x: &[f64]) -> Vector3<f64> {
        if !warp(mode) {
            return Vector3::zeros();
        }
        let [u, v] = self.uv[i];
        let f: f64 = legendre(u, v).iter().zip(&x[6..]).map(|(a, b)| a * b).sum();
        self.dirs[i] * f
    }

    /// The displacement `J_i x` of point i (at position p) for parameters x.
    fn displacement(
        &self,
        mode: RegistrationMode,
        i: usize,
        p: &Vector3<f64>,
        x: &[f64],
    ) -> Vector3<f64> {
        let mut d = Vector3::zeros();
        if rigid(mode) {
            let w = Vector3::new(x[0], x[1], x[2]) / self.extent;
            d += w.cross(&(p - self.centre)) + Vector3::new(x[3], x[4], x[5]);
        }
        d + self.warp_displacement(mode, i, x)
    }
}

fn rigid(mode: RegistrationMode) -> bool {
    matches!(mode, RegistrationMode::Rigid | RegistrationMode::RigidWarp)
}

fn warp(mode: RegistrationMode) -> bool {
    matches!(mode, RegistrationMode::Warp | RegistrationMode::RigidWarp)
}

/// The Legendre polynomials of total degree ≤ 2: 1, u, v, P₂(u), u v, P₂(v).
pub fn legendre(u: f64, v: f64) -> [f64; WARP_TERMS] {
    [
        1.0,
        u,
        v,
        0.5 * (3.0 * u * u - 1.0),
        u * v,
        0.5 * (3.0 * v * v - 1.0),
    ]
}

/// One overlap observation: point i of scan a against scan b's plane near its point j.
#[derive(Debug, Clone, Copy)]
struct Observation {
    a: u32,
    b: u32,
    ra: [f64; TERMS],
    rb: [f64; TERMS],
    r: f64,
}

/// Refines `scans` against each other; returns the corrected points per scan and the report.
/// `Off` (or fewer than two scans) returns the points unchanged.
pub fn register(
    scans: &[ScanGeometry<'_>],
    mode: RegistrationMode,
    opts: &RegistrationOptions,
) -> (Vec<Vec<[f64; 3]>>, RegistrationReport) {
    let n_scans = scans.len();
    let mut cur: Vec<Vec<[f64; 3]>> = scans.iter().map(|s| s.points.to_vec()).collect();
    let mut report = RegistrationReport {
        mode,
        residual_before: None,
        residual_after: None,
        applied: false,
        tried: Vec::new(),
        scans: vec![
            ScanCorrection {
                rms_move: 0.0,
                max_move: 0.0,
                rotation_deg: 0.0,
                translation: [0.0; 3],
                rigid: RigidMotion::IDENTITY,
                warp_rms: 0.0,
                parameters: [0.0; TERMS],
                observations: 0,
            };
            n_scans
        ],
        options: *opts,
    };
    if mode == RegistrationMode::Off || n_scans < 2 {
        return (cur, report);
    }
    if mode == RegistrationMode::Auto {
        let (rigid_points, rigid_report) = register(scans, RegistrationMode::Rigid, opts);
        let (warp_points, warp_report) = register(scans, RegistrationMode::Warp, opts);
        let tried = [&rigid_report, &warp_report]
            .iter()
            .map(|r| Candidate {
                mode: r.mode,
                residual_after: r.residual_after,
                applied: r.applied,
            })
            .collect();
        let score = |r: &RegistrationReport| {
            if r.applied {
                r.residual_after.unwrap_or(f64::INFINITY)
            } else {
                f64::INFINITY
            }
        };
        // Ties and no winner: the warp report (its moves are what it would have done).
        let (points, mut chosen) = if score(&rigid_report) < score(&warp_report) {
            (rigid_points, rigid_report)
        } else {
            (warp_points, warp_report)
        };
        chosen.tried = tried;
        return (points, chosen);
    }
    let models: Vec<Model> = scans.par_iter().map(|s| Model::new(s, mode)).collect();
    // Per scan: the mean over its points of J_iᵀ J_i (the move penalty's matrix).
    let moves: Vec<[[f64; TERMS]; TERMS]> = scans
        .par_iter()
        .zip(&models)
        .map(|(s, m)| move_gram(s.points, m, mode, opts.samples))
        .collect();
    let mut total = vec![[0.0; TERMS]; n_scans];
    let mut rigid_total = vec![RigidMotion::IDENTITY; n_scans];
    for round in 0..=opts.rounds {
        let obs = observations(&cur, &models, mode, opts);
        let med = median_abs(obs.iter().map(|o| o.r));
        if round == 0 {
            report.residual_before = med;
        }
        if round == opts.rounds {
            report.residual_after = med;
            for (c, sc) in report.scans.iter_mut().enumerate() {
                sc.observations = obs
                    .iter()
                    .filter(|o| o.a as usize == c || o.b as usize == c)
                    .count();
            }
            break;
        }
        let Some(x) = solve(&obs, n_scans, opts, &total, &moves, round == 0) else {
            break;
        };
        // Apply the increment: the rigid part as an exact rotation about the centroid and a
        // translation (the linearised J_i x_c to first order), then the warp's displacement.
        let steps: Vec<RigidMotion> = models
            .iter()
            .enumerate()
            .map(|(c, m)| m.rigid_step(mode, &x[c * TERMS..(c + 1) * TERMS]))
            .collect();
        cur.par_iter_mut().enumerate().for_each(|(c, pts)| {
            let xc = &x[c * TERMS..(c + 1) * TERMS];
            let (r, t) = (steps[c].matrix(), Vector3::from(steps[c].translation));
            for (i, p) in pts.iter_mut().enumerate() {
                let q = r * Vector3::from(*p) + t - models[c].warp_displacement(mode, i, xc);
                *p = [q.x, q.y, q.z];
            }
        });
        for c in 0..n_scans {
            for k in 0..TERMS {
                total[c][k] += x[c * TERMS + k];
            }
            rigid_total[c] = steps[c].after(&rigid_total[c]);
        }
    }
    for (c, sc) in report.scans.iter_mut().enumerate() {
        let (mut sum, mut max) = (0.0, 0.0f64);
        for (p, q) in scans[c].points.iter().zip(&cur[c]) {
            let d = (Vector3::from(*p) - Vector3::from(*q)).norm();
            sum += d * d;
            max = max.max(d);
        }
        sc.rms_move = (sum / scans[c].points.len().max(1) as f64).sqrt();
        sc.max_move = max;
        sc.parameters = total[c];
        if rigid(mode) {
            sc.rigid = rigid_total[c];
            sc.rotation_deg = rigid_total[c].angle_deg();
            sc.translation = [total[c][3], total[c][4], total[c][5]];
        }
        if warp(mode) {
            let sum: f64 = scans[c]
                .points
                .iter()
                .zip(&cur[c])
                .map(|(p, q)| (Vector3::from(sc.rigid.apply(p)) - Vector3::from(*q)).norm_squared())
                .sum();
            sc.warp_rms = (sum / scans[c].points.len().max(1) as f64).sqrt();
        }
    }
    report.applied = match (report.residual_before, report.residual_after) {
        (Some(b), Some(a)) => a <= opts.accept_ratio * b,
        _ => false,
    };
    if !report.applied {
        cur = scans.iter().map(|s| s.points.to_vec()).collect();
    }
    (cur, report)
}

/// The overlap observations at the current positions, in a fixed order.
fn observations(
    cur: &[Vec<[f64; 3]>],
    models: &[Model],
    mode: RegistrationMode,
    opts: &RegistrationOptions,
) -> Vec<Observation> {
    let indexes: Vec<Option<ScanIndex>> =
        cur.par_iter().map(|p| ScanIndex::build(p).ok()).collect();
    let spacing: Vec<f64> = cur
        .par_iter()
        .zip(&indexes)
        .map(|(pts, idx)| {
            let Some(idx) = idx else { return 0.0 };
            let step = (pts.len() / 2000).max(1);
            let (mut sum, mut n) = (0.0, 0usize);
            for p in pts.iter().step_by(step) {
                sum += idx.kth_distance(p, 2);
                n += 1;
            }
            sum / n.max(1) as f64
        })
        .collect();
    let pairs: Vec<(usize, usize)> = (0..cur.len())
        .flat_map(|a| (0..cur.len()).filter(move |&b| b != a).map(move |b| (a, b)))
        .collect();
    pairs
        .par_iter()
        .map(|&(a, b)| {
            let mut out = Vec::new();
            let Some(idx) = &indexes[b] else { return out };
            let reach = opts.coverage_spacings * spacing[b];
            let pts = &cur[a];
            let step = pts.len().div_ceil(opts.samples.max(1)).max(1);
            let mut near = Vec::new();
            for i in (0..pts.len()).step_by(step) {
                let p = Vector3::from(pts[i]);
                near.clear();
                idx.nearest(&pts[i], opts.neighbours, &mut near);
                let Some(&(j, d0)) = near.first() else {
                    continue;
                };
                if d0.sqrt() > reach || near.len() < 3 {
                    continue;
                }
                let q0 = Vector3::from(cur[b][j as usize]);
                let mut acc = CovarianceAccumulator::new(q0);
                for &(k, _) in &near {
                    acc.add(&Vector3::from(cur[b][k as usize]));
                }
                let Some(est) = acc.pca_normal(&Vector3::z()) else {
                    continue;
                };
                let n = est.normal;
                let r = n.dot(&(p - acc.centroid()));
                out.push(Observation {
                    a: a as u32,
                    b: b as u32,
                    ra: models[a].row(mode, i, &p, &n),
                    rb: models[b].row(mode, j as usize, &q0, &n),
                    r,
                });
            }
            out
        })
        .collect::<Vec<_>>()
        .into_iter()
        .flatten()
        .collect()
}

/// The mean over (up to `samples` strided) points of `J_iᵀ J_i`, the Gram matrix of the
/// displacements the parameters cause, for the move penalty.
fn move_gram(
    points: &[[f64; 3]],
    model: &Model,
    mode: RegistrationMode,
    samples: usize,
) -> [[f64; TERMS]; TERMS] {
    let mut g = [[0.0; TERMS]; TERMS];
    let step = points.len().div_ceil(samples.max(1)).max(1);
    let mut n = 0usize;
    let mut unit = [0.0; TERMS];
    for i in (0..points.len()).step_by(step) {
        let p = Vector3::from(points[i]);
        let mut d = [Vector3::zeros(); TERMS];
        for (k, dk) in d.iter_mut().enumerate() {
            unit[k] = 1.0;
            *dk = model.displacement(mode, i, &p, &unit);
            unit[k] = 0.0;
        }
        for k in 0..TERMS {
            for l in 0..TERMS {
                g[k][l] += d[k].dot(&d[l]);
            }
        }
        n += 1;
    }
    for row in &mut g {
        for v in row.iter_mut() {
            *v /= n.max(1) as f64;
        }
    }
    g
}

fn median_abs(values: impl Iterator<Item = f64>) -> Option<f64> {
    let mut v: Vec<f64> = values.map(f64::abs).collect();
    (!v.is_empty()).then(|| crate::interscan::median(&mut v))
}

/// Robust weighted least squares for all scans' parameters with the zero-sum gauge.
///
/// The gauge: only differences between scans are observed, so a motion common to all scans
/// is free. The first pass of the first round pins it by `Σ_c x_c = 0` (a stiff penalty);
/// every later pass replaces that by a small L1 penalty on each scan's accumulated
/// parameters (iteratively reweighted), which moves the free part to the median over the
/// scans: one scan far off the others is moved onto them instead of dragging them by
/// 1/n of its offset. `total` holds the parameters accumulated in earlier rounds.
fn solve(
    obs: &[Observation],
    n_scans: usize,
    opts: &RegistrationOptions,
    total: &[[f64; TERMS]],
    moves: &[[[f64; TERMS]; TERMS]],
    first_round: bool,
) -> Option<Vec<f64>> {
    let dim = n_scans * TERMS;
    if obs.is_empty() {
        return None;
    }
    let mut x = DVector::<f64>::zeros(dim);
    let residual = |o: &Observation, x: &DVector<f64>| {
        let (a, b) = (o.a as usize * TERMS, o.b as usize * TERMS);
        let mut pred = 0.0;
        for k in 0..TERMS {
            pred += o.ra[k] * x[a + k] - o.rb[k] * x[b + k];
        }
        o.r - pred
    };
    for pass in 0..=opts.reweightings {
        let res: Vec<f64> = obs.iter().map(|o| residual(o, &x)).collect();
        let scale = 1.4826 * median_abs(res.iter().copied())?;
        let reach = opts.cutoff * scale;
        let mut normal = DMatrix::<f64>::zeros(dim, dim);
        let mut rhs = DVector::<f64>::zeros(dim);
        let mut used = 0usize;
        for (o, &e) in obs.iter().zip(&res) {
            let w = if reach > 0.0 {
                let u = e / reach;
                if u.abs() >= 1.0 {
                    continue;
                }
                (1.0 - u * u).powi(2)
            } else {
                1.0
            };
            used += 1;
            let (a, b) = (o.a as usize * TERMS, o.b as usize * TERMS);
            let mut idx = [0usize; 2 * TERMS];
            let mut val = [0.0; 2 * TERMS];
            for k in 0..TERMS {
                idx[k] = a + k;
                val[k] = o.ra[k];
                idx[TERMS + k] = b + k;
                val[TERMS + k] = -o.rb[k];
            }
            for p in 0..2 * TERMS {
                rhs[idx[p]] += w * val[p] * o.r;
                for q in 0..2 * TERMS {
                    normal[(idx[p], idx[q])] += w * val[p] * val[q];
                }
            }
        }
        if used < dim {
            return None;
        }
        let trace = normal.trace() / dim as f64;
        if !(trace > 0.0 && trace.is_finite()) {
            return None;
        }
        // A light ridge for terms no overlap sees; the gauge (see above).
        let ridge = 1e-6 * trace;
        for i in 0..dim {
            normal[(i, i)] += ridge;
        }
        // The move penalty μ · n_c · |J (total + x)|² per scan, n_c its weighted observations.
        let mut seen = vec![0.0; n_scans];
        for (o, &e) in obs.iter().zip(&res) {
            let u = if reach > 0.0 { e / reach } else { 0.0 };
            if u.abs() < 1.0 {
                let w = (1.0 - u * u).powi(2);
                seen[o.a as usize] += w;
                seen[o.b as usize] += w;
            }
        }
        for c in 0..n_scans {
            let mu = opts.move_penalty * seen[c];
            for k in 0..TERMS {
                for l in 0..TERMS {
                    let m = mu * moves[c][k][l];
                    normal[(c * TERMS + k, c * TERMS + l)] += m;
                    rhs[c * TERMS + k] -= m * total[c][l];
                }
            }
        }
        if first_round && pass == 0 {
            let gauge = 1e3 * trace;
            for k in 0..TERMS {
                for c in 0..n_scans {
                    for d in 0..n_scans {
                        normal[(c * TERMS + k, d * TERMS + k)] += gauge;
                    }
                }
            }
        } else {
            // λ |x| as w x² with w = λ / (|x| + ε), about the accumulated parameters.
            let lambda = 1e-5 * trace * scale.max(f64::MIN_POSITIVE);
            let eps = 1e-3 * scale.max(f64::MIN_POSITIVE);
            for (c, tc) in total.iter().enumerate() {
                for (k, &t) in tc.iter().enumerate() {
                    let i = c * TERMS + k;
                    let w = lambda / ((t + x[i]).abs() + eps);
                    normal[(i, i)] += w;
                    rhs[i] -= w * t;
                }
            }
        }
        let next = match normal.clone().cholesky() {
            Some(ch) => ch.solve(&rhs),
            None => normal.lu().solve(&rhs)?,
        };
        if next.iter().any(|v| !v.is_finite()) {
            return None;
        }
        x = next;
    }
    Some(x.iter().copied().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::Rng;

    const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    /// A noisy grid on the paraboloid z = 0.2 (x² + y²) over [−1, 1]², seen along z.
    fn surface(seed: u64, sigma: f64, n: usize) -> Vec<[f64; 3]> {
        let mut rng = Rng::new(seed);
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let x = -1.0 + 2.0 * (i as f64 + rng.uniform() * 0.5) / n as f64;
                let y = -1.0 + 2.0 * (j as f64 + rng.uniform() * 0.5) / n as f64;
                v.push([x, y, 0.2 * (x * x + y * y) + sigma * rng.normal()]);
            }
        }
        v
    }

    fn geometry(points: &[[f64; 3]]) -> ScanGeometry<'_> {
        ScanGeometry {
            points,
            sensor: [0.0; 3],
            rotation: IDENTITY,
            perspective: false,
        }
    }

    /// Scans of one surface, each with its own smooth depth bias along z, come back with the
    /// bias removed up to the part common to all (the gauge).
    #[test]
    fn warp_removes_each_scans_smooth_bias() {
        let sigma = 0.002;
        let biases: [[f64; WARP_TERMS]; 4] = [
            [0.02, 0.01, -0.005, 0.004, 0.0, -0.006],
            [-0.01, -0.008, 0.006, -0.002, 0.005, 0.003],
            [0.0, 0.004, 0.01, 0.0, -0.004, 0.002],
            [-0.01, -0.006, -0.011, -0.002, -0.001, 0.001],
        ];
        let mut mean = [0.0; WARP_TERMS];
        for b in &biases {
            for k in 0..WARP_TERMS {
                mean[k] += b[k] / biases.len() as f64;
            }
        }
        let clean: Vec<Vec<[f64; 3]>> = (0..4).map(|s| surface(s, 0.0, 60)).collect();
        let noisy: Vec<Vec<[f64; 3]>> = (0..4)
            .map(|s| {
                let mut rng = Rng::new(100 + s as u64);
                clean[s]
                    .iter()
                    .map(|p| {
                        let f: f64 = legendre(p[0], p[1])
                            .iter()
                            .zip(&biases[s])
                            .map(|(a, b)| a * b)
                            .sum();
                        [p[0], p[1], p[2] + f + sigma * rng.normal()]
                    })
                    .collect()
            })
            .collect();
        let geo: Vec<ScanGeometry> = noisy.iter().map(|p| geometry(p)).collect();
        let (out, rep) = register(
            &geo,
            RegistrationMode::Warp,
            &RegistrationOptions::default(),
        );
        // What stays free is a part common to all scans (the gauge); remove the common part
        // of the error (its mean over the scans at each grid point: the grids match up to
        // jitter and the fields are smooth) and compare what is left, scan by scan.
        let error = |pts: &[Vec<[f64; 3]>]| -> Vec<Vec<f64>> {
            (0..4)
                .map(|s| {
                    pts[s]
                        .iter()
                        .zip(&clean[s])
                        .map(|(p, c)| p[2] - c[2])
                        .collect()
                })
                .collect()
        };
        let spread = |e: &[Vec<f64>], s: usize| -> f64 {
            let n = e[s].len();
            let sum: f64 = (0..n)
                .map(|i| {
                    let common = (0..4).map(|t| e[t][i]).sum::<f64>() / 4.0;
                    (e[s][i] - common).powi(2)
                })
                .sum();
            (sum / n as f64).sqrt()
        };
        let (e_before, e_after) = (error(&noisy), error(&out));
        for s in 0..4 {
            let (before, after) = (spread(&e_before, s), spread(&e_after, s));
            assert!(
                after < 0.15 * before + 1.2 * sigma,
                "scan {s}: {before} → {after}"
            );
            assert!(after < 1.3 * sigma, "scan {s}: {after} vs σ {sigma}");
        }
        let _ = mean;
        assert!(
            rep.residual_after.unwrap() < 0.3 * rep.residual_before.unwrap(),
            "{rep:?}"
        );
        assert!(rep.applied);
    }

    /// Scans that disagree only by their noise are left as they are: the fit of the noise
    /// does not lower the overlap distance enough to be applied.
    #[test]
    fn noise_alone_is_not_corrected() {
        let scans: Vec<Vec<[f64; 3]>> = (0..4).map(|s| surface(s, 0.002, 40)).collect();
        let geo: Vec<ScanGeometry> = scans.iter().map(|p| geometry(p)).collect();
        let (out, rep) = register(
            &geo,
            RegistrationMode::Warp,
            &RegistrationOptions::default(),
        );
        assert!(!rep.applied, "{rep:?}");
        assert_eq!(out, scans);
        assert!(rep.residual_after.unwrap() > 0.8 * rep.residual_before.unwrap());
    }

    /// A scan moved rigidly against three others is moved back (up to the common part).
    #[test]
    fn rigid_moves_a_displaced_scan_back() {
        let sigma = 0.001;
        let mut scans: Vec<Vec<[f64; 3]>> = (0..4).map(|s| surface(s, sigma, 50)).collect();
        // Scan 0: translated by 0.02 along z and turned by 0.5° about x.
        let (c, s) = (0.5f64.to_radians().cos(), 0.5f64.to_radians().sin());
        for p in &mut scans[0] {
            let (y, z) = (p[1], p[2]);
            *p = [p[0], c * y - s * z, s * y + c * z + 0.02];
        }
        let clean: Vec<Vec<[f64; 3]>> = (0..4).map(|s| surface(s, 0.0, 50)).collect();
        let geo: Vec<ScanGeometry> = scans.iter().map(|p| geometry(p)).collect();
        let (out, rep) = register(
            &geo,
            RegistrationMode::Rigid,
            &RegistrationOptions::default(),
        );
        // Distances to the true surface along z, after removing what all scans share.
        let dz = |pts: &[[f64; 3]]| -> f64 {
            let v: Vec<f64> = pts
                .iter()
                .map(|p| p[2] - 0.2 * (p[0] * p[0] + p[1] * p[1]))
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let before = dz(&scans[0]) - dz(&scans[1]);
        let after = dz(&out[0]) - dz(&out[1]);
        assert!(before > 0.015, "{before}");
        assert!(
            after.abs() < 0.1 * before,
            "offset {before} → {after}; {rep:?}"
        );
        let _ = clean;
        assert!(rep.scans[0].rms_move > 0.01 && rep.applied, "{rep:?}");
        // The composed rigid motion maps every input point to its corrected position, and
        // it is a rotation.
        for (c, sc) in rep.scans.iter().enumerate() {
            let r = sc.rigid.matrix();
            assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-14);
            assert!((r.determinant() - 1.0).abs() < 1e-14);
            for (p, q) in scans[c].iter().zip(&out[c]) {
                let d = (Vector3::from(sc.rigid.apply(p)) - Vector3::from(*q)).norm();
                assert!(d < 1e-14, "scan {c}: {d:e}");
            }
            assert_eq!(sc.warp_rms, 0.0);
            assert!((sc.rotation_deg - sc.rigid.angle_deg()).abs() < 1e-12);
        }
        let rel: Vec<f64> = (1..4)
            .map(|c| {
                let r = rep.scans[0].rigid.matrix() * rep.scans[c].rigid.matrix().transpose();
                (0.5 * (r.trace() - 1.0))
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees()
            })
            .collect();
        // Relative to each other scan, scan 0 is turned back by its 0.5° (what all scans
        // share is the gauge's).
        assert!(rel.iter().all(|a| (a - 0.5).abs() < 0.02), "{rel:?}");
        // rigid_warp: the rigid part and the warp together make the correction.
        let (out, rep) = register(
            &geo,
            RegistrationMode::RigidWarp,
            &RegistrationOptions::default(),
        );
        for (c, sc) in rep.scans.iter().enumerate() {
            let sum: f64 = scans[c]
                .iter()
                .zip(&out[c])
                .map(|(p, q)| (Vector3::from(sc.rigid.apply(p)) - Vector3::from(*q)).norm_squared())
                .sum();
            let rms = (sum / scans[c].len() as f64).sqrt();
            assert!(
                (rms - sc.warp_rms).abs() <= 1e-12 * rms.max(1e-3),
                "scan {c}"
            );
        }
    }

    /// `auto` takes the model that explains the overlaps better: rigid for a rigidly moved scan.
    #[test]
    fn auto_picks_the_model_that_explains_the_overlaps() {
        // A wavy surface, so that a sideways shift is no smooth depth bias.
        let wavy = |seed: u64| -> Vec<[f64; 3]> {
            let mut rng = Rng::new(seed);
            surface(seed, 0.0, 50)
                .into_iter()
                .map(|p| {
                    let z = 0.1 * (3.0 * p[0]).sin() + 0.1 * (2.0 * p[1]).cos();
                    [p[0], p[1], z + 0.001 * rng.normal()]
                })
                .collect()
        };
        let mut scans: Vec<Vec<[f64; 3]>> = (0..4).map(wavy).collect();
        for p in &mut scans[0] {
            *p = [p[0] + 0.03, p[1], p[2]];
        }
        let geo: Vec<ScanGeometry> = scans.iter().map(|p| geometry(p)).collect();
        let (out, rep) = register(
            &geo,
            RegistrationMode::Auto,
            &RegistrationOptions::default(),
        );
        assert_eq!(rep.mode, RegistrationMode::Rigid, "{rep:?}");
        assert!(rep.applied && rep.tried.len() == 2, "{rep:?}");
        let (rigid, _) = register(
            &geo,
            RegistrationMode::Rigid,
            &RegistrationOptions::default(),
        );
        assert_eq!(out, rigid);
        // Noise alone: neither is applied and the points stay.
        let quiet: Vec<Vec<[f64; 3]>> = (0..3).map(|s| surface(s, 0.002, 40)).collect();
        let geo: Vec<ScanGeometry> = quiet.iter().map(|p| geometry(p)).collect();
        let (out, rep) = register(
            &geo,
            RegistrationMode::Auto,
            &RegistrationOptions::default(),
        );
        assert!(
            !rep.applied && rep.tried.iter().all(|c| !c.applied),
            "{rep:?}"
        );
        assert_eq!(out, quiet);
    }

    #[test]
    fn off_and_one_scan_change_nothing() {
        let a = surface(1, 0.01, 20);
        let geo = [geometry(&a)];
        let (out, rep) = register(
            &geo,
            RegistrationMode::Warp,
            &RegistrationOptions::default(),
        );
        assert_eq!(out[0], a);
        assert_eq!(rep.residual_before, None);
        let b = surface(2, 0.01, 20);
        let geo = [geometry(&a), geometry(&b)];
        let (out, _) = register(&geo, RegistrationMode::Off, &RegistrationOptions::default());
        assert_eq!(out, vec![a.clone(), b.clone()]);
    }

    #[test]
    fn same_result_for_any_thread_count() {
        let scans: Vec<Vec<[f64; 3]>> = (0..3).map(|s| surface(s, 0.003, 30)).collect();
        let geo: Vec<ScanGeometry> = scans.iter().map(|p| geometry(p)).collect();
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    register(
                        &geo,
                        RegistrationMode::Warp,
                        &RegistrationOptions::default(),
                    )
                    .0
                })
        };
        assert_eq!(run(1), run(2));
    }
}
