//! A scan's own triangulation, made once per job: the 2D Delaunay triangulation of its
//! points in its sensor's image plane (`spade`). A range scan is a graph over that plane,
//! so the triangles a point's neighbours span there are the surface's, and the flow
//! resamples each channel from them (projected into the point's tangent frame,
//! [`rasterise`]) instead of triangulating the neighbours afresh at every point and
//! iteration (`docs/performance.md`, session 11). The points move during the flow; the
//! connectivity stays that of the input.

use nalgebra::Vector3;
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

/// How a scan's points are placed in its image plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Rays from a sensor position (world frame): gnomonic coordinates about the points'
    /// mean direction. Points behind that plane through the sensor are left out.
    Perspective { sensor: [f64; 3] },
    /// Parallel rays along a unit axis (world frame): a scanner whose frame's z axis is its
    /// depth (the Stanford range images).
    Parallel { axis: [f64; 3] },
}

/// The triangles of one scan over global point indices `base..base + len`, with the
/// triangles at each point.
#[derive(Debug, Clone)]
pub struct ScanMesh {
    base: u32,
    /// Per point (minus `base`): the first of the points at its exact position (itself
    /// for most), global index. Coincident copies share its triangles.
    rep: Vec<u32>,
    triangles: Vec<[u32; 3]>,
    /// Per point (minus `base`): its range in `incident`.
    start: Vec<u32>,
    incident: Vec<u32>,
}

struct Vertex {
    at: Point2<f64>,
    index: u32,
}

impl HasPosition for Vertex {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.at
    }
}

/// Two unit vectors at right angles to `axis` and to each other.
fn plane_axes(axis: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if axis.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = axis.cross(&helper).normalize();
    (e1, axis.cross(&e1))
}

impl ScanMesh {
    /// Triangulates the scan's `points` (global indices from `base`) in the image plane of
    /// `projection`. Coincident image positions keep the first point (the others get no
    /// triangles). `None` when fewer than three points have an image position or the
    /// points are all on one line.
    pub fn build(points: &[[f64; 3]], base: u32, projection: Projection) -> Option<ScanMesh> {
        let n = points.len();
        if n < 3 || n.checked_add(base as usize)? > u32::MAX as usize {
            return None;
        }
        let image: Vec<Option<(f64, f64)>> = match projection {
            Projection::Perspective { sensor } => {
                let s = Vector3::from(sensor);
                let mean: Vector3<f64> = points
                    .iter()
                    .filter_map(|p| (Vector3::from(*p) - s).try_normalize(0.0))
                    .sum();
                let axis = mean.try_normalize(0.0)?;
                let (e1, e2) = plane_axes(&axis);
                points
                    .iter()
                    .map(|p| {
                        let d = Vector3::from(*p) - s;
                        let z = d.dot(&axis);
                        (z > 1e-9 * d.norm()).then(|| (d.dot(&e1) / z, d.dot(&e2) / z))
                    })
                    .collect()
            }
            Projection::Parallel { axis } => {
                let axis = Vector3::from(axis).try_normalize(0.0)?;
                let (e1, e2) = plane_axes(&axis);
                let c = Vector3::from(points[0]);
                points
                    .iter()
                    .map(|p| {
                        let d = Vector3::from(*p) - c;
                        Some((d.dot(&e1), d.dot(&e2)))
                    })
                    .collect()
            }
        };
        let vertices: Vec<Vertex> = image
            .iter()
            .enumerate()
            .filter_map(|(i, xy)| {
                let (x, y) = (*xy)?;
                let ok =
                    spade::validate_coordinate(x).is_ok() && spade::validate_coordinate(y).is_ok();
                ok.then(|| Vertex {
                    at: Point2::new(x, y),
                    index: i as u32,
                })
            })
            .collect();
        if vertices.len() < 3 {
            return None;
        }
        // Coincident points: the first of each group stands for all (spade keeps one).
        let mut order: Vec<u32> = (0..n as u32).collect();
        let key = |i: u32| points[i as usize].map(f64::to_bits);
        order.sort_unstable_by_key(|&i| (key(i), i));
        let mut rep: Vec<u32> = (0..n as u32).collect();
        for w in 1..n {
            let (a, b) = (order[w - 1], order[w]);
            if key(a) == key(b) {
                rep[b as usize] = rep[a as usize];
            }
        }
        let dt = DelaunayTriangulation::<Vertex>::bulk_load(vertices).ok()?;
        let mut triangles: Vec<[u32; 3]> = dt
            .inner_faces()
            .map(|f| f.vertices().map(|v| rep[v.data().index as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        if triangles.is_empty() {
            return None;
        }
        // Independent of spade's face order: each triangle from its smallest vertex, sorted.
        for t in &mut triangles {
            let m = (0..3).min_by_key(|&k| t[k]).unwrap_or(0);
            t.rotate_left(m);
        }
        triangles.sort_unstable();
        let mut count = vec![0u32; n + 1];
        for t in &triangles {
            for &v in t {
                count[v as usize + 1] += 1;
            }
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut incident = vec![0u32; count[n] as usize];
        for (k, t) in triangles.iter().enumerate() {
            for &v in t {
                incident[fill[v as usize] as usize] = k as u32;
                fill[v as usize] += 1;
            }
        }
        for t in &mut triangles {
            for v in t.iter_mut() {
                *v += base;
            }
        }
        for r in &mut rep {
            *r += base;
        }
        Some(ScanMesh {
            base,
            rep,
            triangles,
            start: count,
            incident,
        })
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether it has no triangles (never, for a built mesh).
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The point that stands for global point `j` among its coincident copies (the
    /// first), as [`Self::triangles_among`] wants its keys; `j` itself outside this scan.
    pub fn canonical(&self, j: u32) -> u32 {
        j.checked_sub(self.base)
            .and_then(|k| self.rep.get(k as usize))
            .copied()
            .unwrap_or(j)
    }

    /// The triangles of the mesh whose three vertices are all among `kept` (the
    /// [`Self::canonical`] global point index, position in the caller's sample arrays;
    /// sorted by index, one entry per index), as triples of those positions, in a fixed
    /// order, appended to `out`.
    pub fn triangles_among(&self, kept: &[(u32, u32)], out: &mut Vec<[u32; 3]>) {
        // Lists up to half the table's slots look their corners up in it (hashed, open
        // addressing); longer ones search `kept`.
        let mut table = [EMPTY; SLOTS];
        let bits = (2 * kept.len())
            .next_power_of_two()
            .max(16)
            .trailing_zeros();
        let hashed = 2 * kept.len() <= SLOTS;
        let slot = |j: u32| (j.wrapping_mul(0x9e37_79b1) >> (32 - bits)) as usize;
        let mask = (1usize << bits) - 1;
        if hashed {
            for &(j, pos) in kept {
                let mut i = slot(j);
                while table[i] != EMPTY {
                    i = (i + 1) & mask;
                }
                table[i] = u64::from(j) << 32 | u64::from(pos);
            }
        }
        let find = |j: u32| {
            if hashed {
                let mut i = slot(j);
                loop {
                    let e = table[i];
                    if e == EMPTY {
                        return None;
                    }
                    if (e >> 32) as u32 == j {
                        return Some(e as u32);
                    }
                    i = (i + 1) & mask;
                }
            }
            kept.binary_search_by_key(&j, |&(g, _)| g)
                .ok()
                .map(|k| kept[k].1)
        };
        for &(j, pos) in kept {
            let Some(local) = j.checked_sub(self.base) else {
                continue;
            };
            let Some(range) = self
                .start
                .get(local as usize)
                .zip(self.start.get(local as usize + 1))
            else {
                continue;
            };
            for &k in &self.incident[*range.0 as usize..*range.1 as usize] {
                let t = self.triangles[k as usize];
                // Each triangle once: from its smallest vertex (first after the rotation).
                if t[0] != j {
                    continue;
                }
                if let (Some(b), Some(c)) = (find(t[1]), find(t[2])) {
                    out.push([pos, b, c]);
                }
            }
        }
    }
}

/// Slots of [`ScanMesh::triangles_among`]'s lookup table (on the stack).
const SLOTS: usize = 256;

/// An empty slot: no point has the global index `u32::MAX` (indices are below it).
const EMPTY: u64 = u64::MAX;

/// Twice the signed area of `(a, b, c)`.
#[inline]
fn orient(ax: f64, ay: f64, bx: f64, by: f64, cx: f64, cy: f64) -> f64 {
    (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
}

/// Piecewise-linear heights on `triangles` (positions into `xs`, `ys`, `hs`) at the nodes
/// `(a, b)` at `((a − c)s, (b − c)s)`, `c = (nb − 1)/2`, with `wanted[a * nb + b]`: a node
/// inside (or on the edge of) a triangle gets `values` = the interpolated height and
/// `present = true` (the first such triangle in order); every other node is missing.
/// Triangles turned over against the majority's orientation are left out.
#[allow(clippy::too_many_arguments)]
pub fn rasterise(
    xs: &[f64],
    ys: &[f64],
    hs: &[f64],
    triangles: &[[u32; 3]],
    spacing: f64,
    nb: usize,
    wanted: &[bool],
    values: &mut [f64],
    present: &mut [bool],
) {
    values.fill(0.0);
    present.fill(false);
    if nb == 0 || !(spacing.is_finite() && spacing > 0.0) {
        return;
    }
    // Node units: node (a, b) sits at (a, b).
    let c = (nb as f64 - 1.0) * 0.5;
    let inv = 1.0 / spacing;
    let last = (nb - 1) as f64;
    // The smallest and largest node index in [lo, hi] ⊂ [0, last] (no libm call).
    let ceil = |v: f64| {
        let t = v as usize;
        if (t as f64) < v {
            t + 1
        } else {
            t
        }
    };
    // The scan's triangles keep one orientation in its image plane; seen in the point's
    // tangent plane, a triangle whose samples the noise (or a fold of the surface) carried
    // across one another turns over and would overlap its neighbours: it is left out.
    let signed = |t: &[u32; 3]| {
        let [i0, i1, i2] = t.map(|k| k as usize);
        orient(xs[i0], ys[i0], xs[i1], ys[i1], xs[i2], ys[i2])
    };
    let positive = triangles.iter().filter(|t| signed(t) > 0.0).count();
    let majority = if 2 * positive >= triangles.len() {
        1.0
    } else {
        -1.0
    };
    for t in triangles {
        if signed(t) * majority <= 0.0 {
            continue;
        }
        let [i0, i1, i2] = t.map(|k| k as usize);
        let (u0, u1, u2) = (xs[i0] * inv + c, xs[i1] * inv + c, xs[i2] * inv + c);
        let (v0, v1, v2) = (ys[i0] * inv + c, ys[i1] * inv + c, ys[i2] * inv + c);
        let (u_min, u_max) = (u0.min(u1).min(u2), u0.max(u1).max(u2));
        let (v_min, v_max) = (v0.min(v1).min(v2), v0.max(v1).max(v2));
        // Outside the block (or not finite: every comparison fails).
        if !(u_max >= 0.0 && u_min <= last && v_max >= 0.0 && v_min <= last) {
            continue;
        }
        let area = orient(u0, v0, u1, v1, u2, v2);
        if !(area.is_finite() && area != 0.0) {
            continue;
        }
        // The plane through the three samples: h = h0 + gu (u − u0) + gv (v − v0).
        let (h0, h1, h2) = (hs[i0], hs[i1], hs[i2]);
        let gu = ((h1 - h0) * (v2 - v0) - (h2 - h0) * (v1 - v0)) / area;
        let gv = ((h2 - h0) * (u1 - u0) - (h1 - h0) * (u2 - u0)) / area;
        // Each edge as (u range, v at both ends, slope); a vertical edge spans its v range.
        let edge = |pu: f64, pv: f64, qu: f64, qv: f64| {
            let (au, av, bu, bv) = if pu <= qu {
                (pu, pv, qu, qv)
            } else {
                (qu, qv, pu, pv)
            };
            let slope = if bu > au { (bv - av) / (bu - au) } else { 0.0 };
            (au, bu, av, bv, slope)
        };
        let edges = [
            edge(u0, v0, u1, v1),
            edge(u1, v1, u2, v2),
            edge(u2, v2, u0, v0),
        ];
        for a in ceil(u_min.max(0.0))..=u_max.min(last) as usize {
            let u = a as f64;
            // The triangle's extent along this column: where its edges cross it.
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for &(au, bu, av, bv, slope) in &edges {
                if au <= u && u <= bu {
                    if bu > au {
                        let v = av + (u - au) * slope;
                        lo = lo.min(v);
                        hi = hi.max(v);
                    } else {
                        lo = lo.min(av.min(bv));
                        hi = hi.max(av.max(bv));
                    }
                }
            }
            if !(hi >= 0.0 && lo <= last && lo <= hi) {
                continue;
            }
            let row = h0 + gu * (u - u0);
            for b in ceil(lo.max(0.0))..=hi.min(last) as usize {
                let node = a * nb + b;
                if present[node] || !wanted[node] {
                    continue;
                }
                let h = row + gv * (b as f64 - v0);
                if h.is_finite() {
                    values[node] = h;
                    present[node] = true;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A range image of the plane z = 0.3 x − 0.2 y + 5 seen from the origin along +z.
    fn tilted_plane(n: usize) -> Vec<[f64; 3]> {
        let mut pts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (u, v) = (i as f64 / n as f64 - 0.5, j as f64 / n as f64 - 0.5);
                // Along the ray (u, v, 1) to the plane.
                let t = 5.0 / (1.0 - 0.3 * u + 0.2 * v);
                pts.push([u * t, v * t, t]);
            }
        }
        pts
    }

    #[test]
    fn a_grid_scan_gets_two_triangles_per_cell_and_each_triangle_once() {
        // A square grid in its own plane: every triangulation has 2 triangles per cell.
        let pts: Vec<[f64; 3]> = (0..400)
            .map(|k| [(k / 20) as f64, (k % 20) as f64, 5.0])
            .collect();
        let mesh = ScanMesh::build(
            &pts,
            7,
            Projection::Parallel {
                axis: [0.0, 0.0, 1.0],
            },
        )
        .unwrap();
        assert_eq!(mesh.len(), 2 * 19 * 19);
        // Seen in perspective the boundary rows are straight only to rounding: a few
        // slivers along the hull at most.
        let seen = ScanMesh::build(
            &tilted_plane(20),
            0,
            Projection::Perspective { sensor: [0.0; 3] },
        )
        .unwrap();
        assert!((722..800).contains(&seen.len()), "{}", seen.len());
        let kept: Vec<(u32, u32)> = (0..pts.len() as u32).map(|i| (i + 7, i)).collect();
        let mut out = Vec::new();
        mesh.triangles_among(&kept, &mut out);
        assert_eq!(out.len(), mesh.len());
        // Leaving a point out drops exactly its triangles (6 for an inner grid point).
        let mut some: Vec<(u32, u32)> = kept.clone();
        some.remove(5 * 20 + 5);
        out.clear();
        mesh.triangles_among(&some, &mut out);
        assert_eq!(out.len(), mesh.len() - 6);
        // A short list (looked up in the hash table) gives what the whole one (searched)
        // gives among the same points: a 10 × 10 corner, every seventh point left out.
        let corner: Vec<(u32, u32)> = kept
            .iter()
            .copied()
            .filter(|&(g, p)| (p / 20) < 10 && (p % 20) < 10 && g % 7 != 0)
            .collect();
        assert!(2 * corner.len() <= SLOTS && 2 * kept.len() > SLOTS);
        let mut short = Vec::new();
        mesh.triangles_among(&corner, &mut short);
        let in_corner = |p: u32| corner.iter().any(|&(_, q)| q == p);
        let expected: Vec<[u32; 3]> = out_all(&mesh, &kept)
            .into_iter()
            .filter(|t| t.iter().all(|&p| in_corner(p)))
            .collect();
        assert!(!short.is_empty());
        assert_eq!(short, expected);
    }

    /// Every triangle among `kept`, as positions.
    fn out_all(mesh: &ScanMesh, kept: &[(u32, u32)]) -> Vec<[u32; 3]> {
        let mut out = Vec::new();
        mesh.triangles_among(kept, &mut out);
        out
    }

    #[test]
    fn rasterised_plane_is_exact_and_gaps_stay_missing() {
        // Heights of a plane are reproduced exactly by any triangulation of its samples.
        let pts = tilted_plane(12);
        let mesh = ScanMesh::build(
            &pts,
            0,
            Projection::Parallel {
                axis: [0.0, 0.0, 1.0],
            },
        )
        .unwrap();
        let centre = Vector3::new(0.0, 0.0, 5.0);
        let (xs, ys): (Vec<f64>, Vec<f64>) = pts
            .iter()
            .map(|p| (p[0] - centre.x, p[1] - centre.y))
            .unzip();
        let hs: Vec<f64> = pts.iter().map(|p| p[2] - centre.z).collect();
        let kept: Vec<(u32, u32)> = (0..pts.len() as u32).map(|i| (i, i)).collect();
        let mut tris = Vec::new();
        mesh.triangles_among(&kept, &mut tris);
        let nb = 11;
        let spacing = 0.15;
        let wanted = vec![true; nb * nb];
        let (mut values, mut present) = (vec![0.0; nb * nb], vec![false; nb * nb]);
        rasterise(
            &xs,
            &ys,
            &hs,
            &tris,
            spacing,
            nb,
            &wanted,
            &mut values,
            &mut present,
        );
        let mut seen = 0;
        for a in 0..nb {
            for b in 0..nb {
                let (x, y) = ((a as f64 - 5.0) * spacing, (b as f64 - 5.0) * spacing);
                if present[a * nb + b] {
                    seen += 1;
                    // The plane in the (x, y, z − 5) coordinates: z = 0.3 x − 0.2 y + 5.
                    let h = 0.3 * x - 0.2 * y;
                    assert!((values[a * nb + b] - h).abs() < 1e-12, "{a} {b}");
                }
            }
        }
        assert!(seen > 100, "{seen} of 121 nodes covered");
        // Without the triangles at one point the nodes near it are missing.
        let mid = (6 * 12 + 6) as u32;
        let some: Vec<(u32, u32)> = kept.iter().copied().filter(|&(g, _)| g != mid).collect();
        tris.clear();
        mesh.triangles_among(&some, &mut tris);
        rasterise(
            &xs,
            &ys,
            &hs,
            &tris,
            spacing,
            nb,
            &wanted,
            &mut values,
            &mut present,
        );
        let near = (0..nb * nb)
            .filter(|&k| {
                let (x, y) = (
                    (k / nb) as f64 * spacing - 0.75,
                    (k % nb) as f64 * spacing - 0.75,
                );
                (x - xs[mid as usize]).hypot(y - ys[mid as usize]) < 0.1
            })
            .collect::<Vec<_>>();
        assert!(!near.is_empty() && near.iter().all(|&k| !present[k]));
    }
}
