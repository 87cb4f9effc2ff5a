//! Triangle meshes: built-in shapes with sharp features, PLY conversion, and exact distance / ray queries through a BVH (parry3d-f64).
//!
//! [`Mesh`] is a plain indexed triangle list. The built-in shapes ([`Mesh::sphere`],
//! [`Mesh::torus`], [`Mesh::cube`], [`Mesh::cad_part`], the thin shapes of
//! [`crate::lab::shapes`], by name [`Mesh::builtin`]) are
//! closed (every edge is shared by exactly two triangles) and consistently oriented with
//! counter-clockwise triangles seen from outside, so their signed volume is positive.
//!
//! [`MeshIndex`] answers closest-point and ray queries through parry3d-f64's BVH over the
//! triangles, in f64; [`SegmentIndex`] answers exact point-to-segment-set distances (for
//! "near a sharp edge" selections) through parry's BVH over a polyline; [`PointIndex`]
//! finds the point of a set nearest to a triangle (parry's BVH over the points).

use std::collections::HashMap;

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::{Real, Vector};
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry3d_f64::query::Ray;
use parry3d_f64::shape::{CompositeShapeRef, Polyline, TriMesh};

use crate::io::ply::{PlyCloud, ScalarType};
use crate::synthetic::Rng;

/// An indexed triangle mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as indices into `vertices`, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Why a mesh could not be built or indexed.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The PLY file has no `face` element (or it was not read).
    #[error("the PLY data has no faces (a mesh needs a `face` element)")]
    NoFaces,
    /// The mesh has no triangles.
    #[error("the mesh has no triangles")]
    Empty,
    /// A triangle refers to a vertex that does not exist.
    #[error(
        "triangle {triangle} refers to vertex {index}, but there are only {vertices} vertices"
    )]
    IndexOutOfRange {
        /// Index of the offending triangle.
        triangle: usize,
        /// The out-of-range vertex index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    #[error("vertex {0} is not finite")]
    NonFinite(usize),
    /// Every triangle has zero area.
    #[error("every triangle of the mesh is degenerate (zero total area)")]
    Degenerate,
    /// parry refused to build the BVH.
    #[error("BVH construction failed: {0}")]
    Bvh(String),
}

// ---------------------------------------------------------------------------------------
// Small vector helpers on [f64; 3]
// ---------------------------------------------------------------------------------------

#[inline]
fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn norm(a: &[f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[inline]
fn axpy(p: &[f64; 3], t: f64, d: &[f64; 3]) -> [f64; 3] {
    [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]]
}

#[inline]
fn to_vec(p: &[f64; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

#[inline]
fn from_vec(v: Vector) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// The point of triangle `(a, b, c)` closest to `p` (exact up to rounding; Voronoi-region
/// method of Ericson, *Real-Time Collision Detection*, 5.1.5). Works for degenerate
/// triangles too (then the closest point of the segment or vertex).
pub fn closest_point_on_triangle(
    p: &[f64; 3],
    a: &[f64; 3],
    b: &[f64; 3],
    c: &[f64; 3],
) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(&ab, &ap);
    let d2 = dot(&ac, &ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = sub(p, b);
    let d3 = dot(&ab, &bp);
    let d4 = dot(&ac, &bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return axpy(a, v, &ab);
    }
    let cp = sub(p, c);
    let d5 = dot(&ab, &cp);
    let d6 = dot(&ac, &cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return axpy(a, w, &ac);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return axpy(b, w, &sub(c, b));
    }
    let denom = va + vb + vc;
    if denom == 0.0 || !denom.is_finite() {
        // Degenerate (collinear) triangle reaching this branch: the closest of the edges.
        let cands = [
            closest_point_on_segment(p, a, b),
            closest_point_on_segment(p, b, c),
            closest_point_on_segment(p, c, a),
        ];
        let mut best = cands[0];
        for q in &cands[1..] {
            if norm(&sub(q, p)) < norm(&sub(&best, p)) {
                best = *q;
            }
        }
        return best;
    }
    let v = vb / denom;
    let w = vc / denom;
    [
        a[0] + ab[0] * v + ac[0] * w,
        a[1] + ab[1] * v + ac[1] * w,
        a[2] + ab[2] * v + ac[2] * w,
    ]
}

/// The point of segment `[a, b]` closest to `p`.
pub fn closest_point_on_segment(p: &[f64; 3], a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let len2 = dot(&ab, &ab);
    if len2 == 0.0 {
        return *a;
    }
    let t = (dot(&sub(p, a), &ab) / len2).clamp(0.0, 1.0);
    axpy(a, t, &ab)
}

/// Exact (up to rounding) distance from `p` to triangle `(a, b, c)`.
pub fn point_triangle_distance(p: &[f64; 3], a: &[f64; 3], b: &[f64; 3], c: &[f64; 3]) -> f64 {
    norm(&sub(&closest_point_on_triangle(p, a, b, c), p))
}

// ---------------------------------------------------------------------------------------
// Construction helpers
// ---------------------------------------------------------------------------------------

/// Accumulates vertices (deduplicated by exact coordinates) and outward-oriented triangles.
#[derive(Default)]
struct Builder {
    vertices: Vec<[f64; 3]>,
    lookup: HashMap<[u64; 3], u32>,
    triangles: Vec<[u32; 3]>,
}

impl Builder {
    /// Index of the vertex at `p`, adding it when new (-0.0 and 0.0 are the same vertex).
    fn vertex(&mut self, p: [f64; 3]) -> u32 {
        let p = p.map(|v| if v == 0.0 { 0.0 } else { v });
        let key = p.map(f64::to_bits);
        if let Some(&i) = self.lookup.get(&key) {
            return i;
        }
        let i = self.vertices.len() as u32;
        self.vertices.push(p);
        self.lookup.insert(key, i);
        i
    }

    /// Adds triangle `(a, b, c)`, flipped when needed so that its normal points along `outward`.
    fn tri(&mut self, a: [f64; 3], b: [f64; 3], c: [f64; 3], outward: [f64; 3]) {
        let n = cross(&sub(&b, &a), &sub(&c, &a));
        let (ia, ib, ic) = (self.vertex(a), self.vertex(b), self.vertex(c));
        if dot(&n, &outward) >= 0.0 {
            self.triangles.push([ia, ib, ic]);
        } else {
            self.triangles.push([ia, ic, ib]);
        }
    }

    /// Adds the planar quad `p0 p1 p2 p3` (in boundary order) as two triangles.
    fn quad(&mut self, p: [[f64; 3]; 4], outward: [f64; 3]) {
        self.tri(p[0], p[1], p[2], outward);
        self.tri(p[0], p[2], p[3], outward);
    }

    fn finish(self) -> Mesh {
        Mesh {
            vertices: self.vertices,
            triangles: self.triangles,
        }
    }
}

impl Mesh {
    /// The mesh of a PLY cloud read with [`ReadOptions::want_faces`](crate::io::ply::ReadOptions):
    /// its positions and triangles.
    ///
    /// # Errors
    ///
    /// [`MeshError::NoFaces`] when `cloud.faces` is `None`, [`MeshError::Empty`] when it is
    /// empty, [`MeshError::IndexOutOfRange`] when a triangle names a missing vertex.
    pub fn from_ply(cloud: &PlyCloud) -> Result<Mesh, MeshError> {
        let faces = cloud.faces.as_ref().ok_or(MeshError::NoFaces)?;
        if faces.is_empty() {
            return Err(MeshError::Empty);
        }
        let n = cloud.positions.len();
        for (t, f) in faces.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange {
                    triangle: t,
                    index,
                    vertices: n,
                });
            }
        }
        Ok(Mesh {
            vertices: cloud.positions.clone(),
            triangles: faces.clone(),
        })
    }

    /// A PLY cloud with the vertices as `double` positions and the triangles as faces.
    pub fn to_ply(&self) -> PlyCloud {
        let mut cloud = PlyCloud::new(self.vertices.clone(), ScalarType::F64);
        cloud.faces = Some(self.triangles.clone());
        cloud
    }

    /// An icosphere: the regular icosahedron with every triangle split into four
    /// `subdivisions` times, vertices projected onto the sphere (20·4^s triangles).
    pub fn sphere(radius: f64, subdivisions: u32) -> Mesh {
        let phi = (1.0 + 5f64.sqrt()) / 2.0;
        let raw = [
            [-1.0, phi, 0.0],
            [1.0, phi, 0.0],
            [-1.0, -phi, 0.0],
            [1.0, -phi, 0.0],
            [0.0, -1.0, phi],
            [0.0, 1.0, phi],
            [0.0, -1.0, -phi],
            [0.0, 1.0, -phi],
            [phi, 0.0, -1.0],
            [phi, 0.0, 1.0],
            [-phi, 0.0, -1.0],
            [-phi, 0.0, 1.0],
        ];
        let unit = |p: [f64; 3]| {
            let n = norm(&p);
            [p[0] / n, p[1] / n, p[2] / n]
        };
        let mut vertices: Vec<[f64; 3]> = raw.iter().map(|&p| unit(p)).collect();
        let mut triangles: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        // Orient every face outward (the icosahedron is convex and centred at the origin).
        for t in &mut triangles {
            let [a, b, c] = t.map(|i| vertices[i as usize]);
            let n = cross(&sub(&b, &a), &sub(&c, &a));
            if dot(&n, &a) < 0.0 {
                t.swap(1, 2);
            }
        }
        for _ in 0..subdivisions {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut next = Vec::with_capacity(triangles.len() * 4);
            let mut midpoint = |i: u32, j: u32, vertices: &mut Vec<[f64; 3]>| -> u32 {
                let key = (i.min(j), i.max(j));
                *mid.entry(key).or_insert_with(|| {
                    let (a, b) = (vertices[i as usize], vertices[j as usize]);
                    vertices.push(unit([a[0] + b[0], a[1] + b[1], a[2] + b[2]]));
                    (vertices.len() - 1) as u32
                })
            };
            for &[a, b, c] in &triangles {
                let ab = midpoint(a, b, &mut vertices);
                let bc = midpoint(b, c, &mut vertices);
                let ca = midpoint(c, a, &mut vertices);
                next.push([a, ab, ca]);
                next.push([b, bc, ab]);
                next.push([c, ca, bc]);
                next.push([ab, bc, ca]);
            }
            triangles = next;
        }
        for v in &mut vertices {
            *v = v.map(|x| x * radius);
        }
        Mesh {
            vertices,
            triangles,
        }
    }

    /// A torus around the z axis: tube centre circle of radius `major`, tube radius `minor`,
    /// `segments_major × segments_minor` quads (each at least 3), two triangles each.
    pub fn torus(major: f64, minor: f64, segments_major: u32, segments_minor: u32) -> Mesh {
        let nu = segments_major.max(3);
        let nv = segments_minor.max(3);
        let mut vertices = Vec::with_capacity((nu * nv) as usize);
        for i in 0..nu {
            let u = std::f64::consts::TAU * i as f64 / nu as f64;
            for j in 0..nv {
                let v = std::f64::consts::TAU * j as f64 / nv as f64;
                let r = major + minor * v.cos();
                vertices.push([r * u.cos(), r * u.sin(), minor * v.sin()]);
            }
        }
        let id = |i: u32, j: u32| (i % nu) * nv + (j % nv);
        let mut triangles = Vec::with_capacity((2 * nu * nv) as usize);
        for i in 0..nu {
            for j in 0..nv {
                let q = [id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)];
                for t in [[q[0], q[1], q[2]], [q[0], q[2], q[3]]] {
                    let [a, b, c] = t.map(|k| vertices[k as usize]);
                    let n = cross(&sub(&b, &a), &sub(&c, &a));
                    let g = [
                        (a[0] + b[0] + c[0]) / 3.0,
                        (a[1] + b[1] + c[1]) / 3.0,
                        (a[2] + b[2] + c[2]) / 3.0,
                    ];
                    let rho = (g[0] * g[0] + g[1] * g[1]).sqrt();
                    let ring = [major * g[0] / rho, major * g[1] / rho, 0.0];
                    if dot(&n, &sub(&g, &ring)) >= 0.0 {
                        triangles.push(t);
                    } else {
                        triangles.push([t[0], t[2], t[1]]);
                    }
                }
            }
        }
        Mesh {
            vertices,
            triangles,
        }
    }

    /// The axis-aligned cube `[-half, half]³`, each face split into a
    /// `subdivisions × subdivisions` grid of quads (at least 1), two triangles each.
    pub fn cube(half: f64, subdivisions: u32) -> Mesh {
        let n = subdivisions.max(1);
        let coord = |i: u32| -half + 2.0 * half * i as f64 / n as f64;
        let mut b = Builder::default();
        for axis in 0..3 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0, n] {
                let mut outward = [0.0; 3];
                outward[axis] = if side == 0 { -1.0 } else { 1.0 };
                for i in 0..n {
                    for j in 0..n {
                        let corner = |di: u32, dj: u32| {
                            let mut p = [0.0; 3];
                            p[axis] = coord(side);
                            p[u] = coord(i + di);
                            p[v] = coord(j + dj);
                            p
                        };
                        b.quad(
                            [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)],
                            outward,
                        );
                    }
                }
            }
        }
        b.finish()
    }

    /// A CAD-like part with sharp edges and corners: the box
    /// `[-0.5, 0.5]·size × [-0.35, 0.35]·size × [-0.2, 0.2]·size` with a cylindrical
    /// through-hole along z (radius 0.18·size, 64 segments, centred) and a 45° chamfer of
    /// width 0.1·size on the edge `x = +0.5·size, z = +0.2·size`. Closed, watertight,
    /// outward-oriented. Planar faces are triangulated with few (some long, thin) triangles.
    ///
    /// Volume: `0.056·size³ − 0.1²·0.7/2·size³ − 0.4·size·(32·(0.18·size)²·sin(2π/64))`.
    pub fn cad_part(size: f64) -> Mesh {
        const N: usize = 64;
        let a = 0.5 * size;
        let bh = 0.35 * size;
        let c = 0.2 * size;
        let e = 0.1 * size;
        let rho = 0.18 * size;
        let circle: Vec<[f64; 2]> = (0..N)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / N as f64;
                [rho * t.cos(), rho * t.sin()]
            })
            .collect();
        let ring = |k: usize, z: f64| [circle[k % N][0], circle[k % N][1], z];
        let mut b = Builder::default();

        // Top (z = c, x up to a - e) and bottom (z = -c, x up to a) faces: annuli between a
        // rectangle and the hole. Edge j of the rectangle (corners j -> j+1, counter-clockwise)
        // has its perpendicular foot from the axis at ring index perp[j]; triangle
        // (corner j, corner j+1, ring perp[j]) covers the edge, and corner j+1 fans over
        // the ring from perp[j] to perp[j+1].
        let perp = [0, N / 4, N / 2, 3 * N / 4];
        for (z, x_max, up) in [(c, a - e, 1.0), (-c, a, -1.0)] {
            let corners = [[x_max, -bh], [x_max, bh], [-a, bh], [-a, -bh]];
            let corner = |j: usize| [corners[j % 4][0], corners[j % 4][1], z];
            let outward = [0.0, 0.0, up];
            for j in 0..4 {
                b.tri(corner(j), corner(j + 1), ring(perp[j], z), outward);
                let k0 = perp[j];
                let k1 = if j == 3 { N } else { perp[j + 1] };
                for k in k0..k1 {
                    b.tri(corner(j + 1), ring(k, z), ring(k + 1, z), outward);
                }
            }
        }
        // Hole wall, facing the axis.
        for k in 0..N {
            let mid = std::f64::consts::TAU * (k as f64 + 0.5) / N as f64;
            b.quad(
                [ring(k, c), ring(k + 1, c), ring(k + 1, -c), ring(k, -c)],
                [-mid.cos(), -mid.sin(), 0.0],
            );
        }
        // Sides y = ±b: pentagons (the chamfer cuts one corner), fanned from the first corner.
        for y in [-bh, bh] {
            let outward = [0.0, y.signum(), 0.0];
            let p = [
                [-a, y, -c],
                [a, y, -c],
                [a, y, c - e],
                [a - e, y, c],
                [-a, y, c],
            ];
            for k in 1..4 {
                b.tri(p[0], p[k], p[k + 1], outward);
            }
        }
        // x = -a, x = +a (shortened by the chamfer), and the chamfer.
        b.quad(
            [[-a, -bh, -c], [-a, bh, -c], [-a, bh, c], [-a, -bh, c]],
            [-1.0, 0.0, 0.0],
        );
        b.quad(
            [[a, -bh, -c], [a, bh, -c], [a, bh, c - e], [a, -bh, c - e]],
            [1.0, 0.0, 0.0],
        );
        b.quad(
            [
                [a - e, -bh, c],
                [a, -bh, c - e],
                [a, bh, c - e],
                [a - e, bh, c],
            ],
            [1.0, 0.0, 1.0],
        );
        b.finish()
    }

    /// A built-in shape by name, centred at the origin: `"sphere"` (radius 1, 5120
    /// triangles), `"torus"` (radii 1 and 0.35, 4096 triangles), `"cube"` (half-size 0.6,
    /// 3072 triangles), `"cad"` ([`Mesh::cad_part`] of size 2), and the shapes with thin
    /// parts of [`crate::lab::shapes`] (bounding radius 1): `"tube"` (wall 4 % of the
    /// radius), `"chair"` (legs 5 %), `"plate"` (4 % thick). `None` for other names.
    pub fn builtin(name: &str) -> Option<Mesh> {
        match name {
            "sphere" => Some(Mesh::sphere(1.0, 4)),
            "torus" => Some(Mesh::torus(1.0, 0.35, 64, 32)),
            "cube" => Some(Mesh::cube(0.6, 16)),
            "cad" => Some(Mesh::cad_part(2.0)),
            _ => crate::lab::shapes::thin_shape(name),
        }
    }

    /// Names accepted by [`Mesh::builtin`].
    pub const BUILTIN_NAMES: [&'static str; 7] =
        ["sphere", "torus", "cube", "cad", "tube", "chair", "plate"];

    /// Axis-aligned bounding box `(min, max)` of the vertices (infinite values when empty).
    pub fn bounding_box(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &self.vertices {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        (lo, hi)
    }

    /// The bounding sphere `(centre, radius)` of the evaluation protocol of the
    /// learning-based denoising literature (`normalize_sphere` in Luo & Hu 2021,
    /// ScoreDenoise, and its successors): the centre is the centre of the axis-aligned
    /// bounding box of the vertices (not the centroid), the radius the largest distance of
    /// a vertex from that centre. It contains the whole surface (distance to a point is
    /// convex, so its maximum over a triangle is at a vertex) but is not the smallest
    /// enclosing sphere. Every vertex counts, used by a triangle or not (as in
    /// `normalize_sphere(verts)`).
    pub fn bounding_sphere(&self) -> ([f64; 3], f64) {
        let (lo, hi) = self.bounding_box();
        let centre = [
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        ];
        let radius = self
            .vertices
            .iter()
            .map(|v| norm(&sub(v, &centre)))
            .fold(0.0, f64::max);
        (centre, radius)
    }

    /// The three corners of triangle `t`.
    pub fn triangle_corners(&self, t: usize) -> [[f64; 3]; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Area of triangle `t`.
    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.triangle_corners(t);
        0.5 * norm(&cross(&sub(&b, &a), &sub(&c, &a)))
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| self.triangle_area(t))
            .sum()
    }

    /// Signed enclosed volume (divergence theorem); positive for a closed, outward-oriented
    /// mesh, meaningless for an open one.
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.triangle_corners(t);
                dot(&a, &cross(&b, &c)) / 6.0
            })
            .sum()
    }

    /// `true` when every edge is used by exactly two triangles, once in each direction
    /// (closed, manifold along edges, consistently oriented).
    pub fn is_closed_and_oriented(&self) -> bool {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        directed
            .iter()
            .all(|(&(i, j), &n)| n == 1 && directed.get(&(j, i)) == Some(&1))
    }

    /// Unit normal of triangle `t` (right-hand rule over its corners), zero when degenerate.
    pub fn triangle_normal(&self, t: usize) -> [f64; 3] {
        let [a, b, c] = self.triangle_corners(t);
        let n = cross(&sub(&b, &a), &sub(&c, &a));
        let len = norm(&n);
        if len > 0.0 && len.is_finite() {
            n.map(|x| x / len)
        } else {
            [0.0; 3]
        }
    }

    /// Sharp edges as segments: edges shared by two triangles whose normals differ by more
    /// than `min_dihedral_deg` degrees, plus boundary edges (used by one triangle only) and
    /// non-manifold edges (used by three or more). An edge next to a degenerate triangle
    /// (zero normal) is not sharp. Sorted by vertex indices (deterministic).
    pub fn sharp_edges(&self, min_dihedral_deg: f64) -> Vec<[[f64; 3]; 2]> {
        let mut edges: Vec<(u32, u32, u32)> = Vec::with_capacity(self.triangles.len() * 3);
        for (t, tri) in self.triangles.iter().enumerate() {
            for k in 0..3 {
                let (i, j) = (tri[k], tri[(k + 1) % 3]);
                if i != j {
                    edges.push((i.min(j), i.max(j), t as u32));
                }
            }
        }
        edges.sort_unstable();
        let cos_limit = min_dihedral_deg.to_radians().cos();
        let mut out = Vec::new();
        let mut s = 0;
        while s < edges.len() {
            let mut e = s + 1;
            while e < edges.len() && edges[e].0 == edges[s].0 && edges[e].1 == edges[s].1 {
                e += 1;
            }
            let sharp = match e - s {
                2 => {
                    let n1 = self.triangle_normal(edges[s].2 as usize);
                    let n2 = self.triangle_normal(edges[s + 1].2 as usize);
                    n1 != [0.0; 3] && n2 != [0.0; 3] && dot(&n1, &n2) < cos_limit
                }
                _ => true,
            };
            if sharp {
                out.push([
                    self.vertices[edges[s].0 as usize],
                    self.vertices[edges[s].1 as usize],
                ]);
            }
            s = e;
        }
        out
    }

    /// `n` points uniformly distributed over the surface (a triangle chosen with
    /// probability proportional to its area, then a uniform point in it). Empty when the
    /// mesh has no area.
    pub fn sample_surface(&self, n: usize, rng: &mut Rng) -> Vec<[f64; 3]> {
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            total += self.triangle_area(t);
            cumulative.push(total);
        }
        if total.is_nan() || total <= 0.0 {
            return Vec::new();
        }
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let target = rng.uniform() * total;
            let t = cumulative
                .partition_point(|&c| c <= target)
                .min(cumulative.len() - 1);
            let [a, b, c] = self.triangle_corners(t);
            let r1 = rng.uniform().sqrt();
            let r2 = rng.uniform();
            let (wa, wb, wc) = (1.0 - r1, r1 * (1.0 - r2), r1 * r2);
            out.push([
                wa * a[0] + wb * b[0] + wc * c[0],
                wa * a[1] + wb * b[1] + wc * c[1],
                wa * a[2] + wb * b[2] + wc * c[2],
            ]);
        }
        out
    }
}

/// Closest-point and ray queries on a mesh through a BVH (parry3d-f64 `TriMesh`).
pub struct MeshIndex {
    trimesh: TriMesh,
    mesh: Mesh,
}

impl std::fmt::Debug for MeshIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshIndex")
            .field("vertices", &self.mesh.vertices.len())
            .field("triangles", &self.mesh.triangles.len())
            .finish()
    }
}

impl MeshIndex {
    /// Builds the BVH.
    ///
    /// # Errors
    ///
    /// [`MeshError::Empty`] without triangles, [`MeshError::IndexOutOfRange`],
    /// [`MeshError::NonFinite`] for a NaN or infinite vertex, [`MeshError::Degenerate`] when
    /// the total area is zero, [`MeshError::Bvh`] if parry refuses the mesh.
    pub fn new(mesh: &Mesh) -> Result<MeshIndex, MeshError> {
        if mesh.triangles.is_empty() {
            return Err(MeshError::Empty);
        }
        let n = mesh.vertices.len();
        for (t, f) in mesh.triangles.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange {
                    triangle: t,
                    index,
                    vertices: n,
                });
            }
        }
        if let Some(i) = mesh
            .vertices
            .iter()
            .position(|v| v.iter().any(|x| !x.is_finite()))
        {
            return Err(MeshError::NonFinite(i));
        }
        if !mesh.area().is_normal() {
            return Err(MeshError::Degenerate);
        }
        let vertices: Vec<Vector> = mesh.vertices.iter().map(to_vec).collect();
        let trimesh = TriMesh::new(vertices, mesh.triangles.clone())
            .map_err(|e| MeshError::Bvh(e.to_string()))?;
        Ok(MeshIndex {
            trimesh,
            mesh: mesh.clone(),
        })
    }

    /// The closest surface point to `p`, its (unsigned, exact up to rounding) distance and
    /// the index of the triangle it lies on (one of them when it is on a shared edge or
    /// vertex). For a non-finite `p`: `([NaN; 3], NaN, u32::MAX)`.
    pub fn closest(&self, p: &[f64; 3]) -> ([f64; 3], f64, u32) {
        let q = to_vec(p);
        match CompositeShapeRef(&self.trimesh).project_local_point(q, Real::MAX, false) {
            Some((t, proj)) => {
                let c = from_vec(proj.point);
                (c, norm(&sub(&c, p)), t)
            }
            None => ([f64::NAN; 3], f64::NAN, u32::MAX),
        }
    }

    /// Unsigned distance from `p` to the surface.
    pub fn distance(&self, p: &[f64; 3]) -> f64 {
        self.closest(p).1
    }

    /// The first hit of the ray `origin + t·dir` with `0 ≤ t < max_t`: `t` and the triangle.
    /// Both sides of triangles are hit. `dir` is normalised here, so `t` is a distance.
    /// `None` without a hit or for a zero direction.
    pub fn ray(&self, origin: &[f64; 3], dir: &[f64; 3], max_t: f64) -> Option<(f64, u32)> {
        let len = norm(dir);
        if !len.is_normal() {
            return None;
        }
        let ray = Ray::new(to_vec(origin), to_vec(&dir.map(|x| x / len)));
        CompositeShapeRef(&self.trimesh)
            .cast_local_ray(&ray, max_t, true)
            .map(|(t, toi)| (toi, t))
    }

    /// The indexed mesh.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }
}

/// Distance from points to a set of segments (for "near sharp edges" selections): exact
/// up to rounding, through parry's BVH over the segments (a `Polyline` with explicit
/// segment indices), so a query costs about O(log E).
pub struct SegmentIndex {
    polyline: Option<Polyline>,
    len: usize,
}

impl std::fmt::Debug for SegmentIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SegmentIndex")
            .field("segments", &self.len)
            .finish()
    }
}

impl SegmentIndex {
    /// Indexes the segments. Segments with a non-finite end are dropped.
    pub fn new(segments: &[[[f64; 3]; 2]]) -> Self {
        let kept: Vec<&[[f64; 3]; 2]> = segments
            .iter()
            .filter(|s| s.iter().flatten().all(|x| x.is_finite()))
            .collect();
        let mut vertices = Vec::with_capacity(kept.len() * 2);
        let mut indices = Vec::with_capacity(kept.len());
        for (i, s) in kept.iter().enumerate() {
            vertices.push(to_vec(&s[0]));
            vertices.push(to_vec(&s[1]));
            indices.push([2 * i as u32, 2 * i as u32 + 1]);
        }
        let polyline = (!indices.is_empty()).then(|| Polyline::new(vertices, Some(indices)));
        SegmentIndex {
            polyline,
            len: kept.len(),
        }
    }

    /// Number of indexed segments.
    pub fn len(&self) -> usize {
        self.len
    }

    /// `true` without segments.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Distance from `p` to the nearest segment; infinite without segments, NaN for a
    /// non-finite `p`.
    pub fn distance(&self, p: &[f64; 3]) -> f64 {
        let Some(poly) = &self.polyline else {
            return f64::INFINITY;
        };
        match CompositeShapeRef(poly).project_local_point(to_vec(p), Real::MAX, false) {
            Some((_, proj)) => norm(&sub(&from_vec(proj.point), p)),
            None => f64::NAN,
        }
    }
}

/// Nearest point of a point set to a triangle, exact, through parry's BVH over the points
/// (for the face-to-point direction of the point-to-mesh metric).
///
/// The traversal is best-first with two lower bounds of a box's distance to the
/// triangle: the distance between the box and the triangle's bounding box, and the
/// distance from the box to the triangle's plane; leaves are scored with the exact
/// point–triangle distance.
pub struct PointIndex {
    bvh: Bvh,
    points: Vec<[f64; 3]>,
}

impl std::fmt::Debug for PointIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointIndex")
            .field("points", &self.points.len())
            .finish()
    }
}

impl PointIndex {
    /// Indexes the points (they should be finite; a non-finite point is never found).
    pub fn new(points: &[[f64; 3]]) -> PointIndex {
        let leaves = points.iter().enumerate().map(|(i, p)| {
            let v = to_vec(p);
            (i, Aabb::new(v, v))
        });
        PointIndex {
            bvh: Bvh::from_iter(BvhBuildStrategy::Binned, leaves),
            points: points.to_vec(),
        }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// `true` without points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The point nearest to triangle `(a, b, c)`: its index and exact distance; `None`
    /// without points.
    pub fn nearest_to_triangle(
        &self,
        a: &[f64; 3],
        b: &[f64; 3],
        c: &[f64; 3],
    ) -> Option<(u32, f64)> {
        if self.points.is_empty() {
            return None;
        }
        let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
        let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
        let n = cross(&sub(b, a), &sub(c, a));
        let len = norm(&n);
        let unit = (len > 0.0 && len.is_finite()).then(|| n.map(|x| x / len));
        let offset = unit.map_or(0.0, |u| dot(&u, a));
        let lower_bound = |mins: Vector, maxs: Vector| -> Real {
            let (mins, maxs) = (from_vec(mins), from_vec(maxs));
            let mut gap_sq = 0.0;
            for k in 0..3 {
                let g = (mins[k] - hi[k]).max(lo[k] - maxs[k]).max(0.0);
                gap_sq += g * g;
            }
            let mut bound = gap_sq.sqrt();
            if let Some(u) = unit {
                let centre = [0, 1, 2].map(|k| 0.5 * (mins[k] + maxs[k]));
                let spread: f64 = (0..3).map(|k| u[k].abs() * 0.5 * (maxs[k] - mins[k])).sum();
                bound = bound.max((dot(&u, &centre) - offset).abs() - spread);
            }
            bound
        };
        self.bvh.find_best(
            Real::MAX,
            |node, _| lower_bound(node.mins(), node.maxs()),
            |i, _| Some(point_triangle_distance(&self.points[i as usize], a, b, c)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn brute_closest(mesh: &Mesh, p: &[f64; 3]) -> f64 {
        (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.triangle_corners(t);
                point_triangle_distance(p, &a, &b, &c)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Möller–Trumbore, both sides.
    fn moller_trumbore(o: &[f64; 3], d: &[f64; 3], tri: [[f64; 3]; 3]) -> Option<f64> {
        let [a, b, c] = tri;
        let e1 = sub(&b, &a);
        let e2 = sub(&c, &a);
        let pv = cross(d, &e2);
        let det = dot(&e1, &pv);
        if det.abs() < 1e-300 {
            return None;
        }
        let inv = 1.0 / det;
        let tv = sub(o, &a);
        let u = dot(&tv, &pv) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let qv = cross(&tv, &e1);
        let v = dot(d, &qv) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let t = dot(&e2, &qv) * inv;
        (t >= 0.0).then_some(t)
    }

    fn all_builtins() -> Vec<(&'static str, Mesh)> {
        Mesh::BUILTIN_NAMES
            .iter()
            .map(|&n| (n, Mesh::builtin(n).unwrap()))
            .collect()
    }

    #[test]
    fn builtins_are_closed_and_oriented() {
        for (name, m) in all_builtins() {
            assert!(m.is_closed_and_oriented(), "{name} is not closed/oriented");
            assert!(m.signed_volume() > 0.0, "{name} has negative volume");
            assert!(
                (1000..=10_000).contains(&m.triangles.len()) || name == "cad",
                "{name}: {} triangles",
                m.triangles.len()
            );
            let (c, r) = m.bounding_sphere();
            assert!(norm(&c) < 1e-12, "{name} not centred: {c:?}");
            assert!(r > 0.5 && r < 1.5, "{name} radius {r}");
        }
        assert!(Mesh::builtin("teapot").is_none());
    }

    #[test]
    fn volumes_match_analytic() {
        let r = 1.3;
        let s = Mesh::sphere(r, 4);
        let v = 4.0 / 3.0 * PI * r.powi(3);
        assert!((s.signed_volume() / v - 1.0).abs() < 0.02);
        let t = Mesh::torus(1.0, 0.35, 64, 32);
        let v = 2.0 * PI * PI * 1.0 * 0.35f64.powi(2);
        assert!((t.signed_volume() / v - 1.0).abs() < 0.02);
        let c = Mesh::cube(0.6, 7);
        assert!((c.signed_volume() - 1.2f64.powi(3)).abs() < 1e-12);
        assert!(c.is_closed_and_oriented());
        assert!((c.area() - 6.0 * 1.44).abs() < 1e-12);
        let size = 2.0;
        let cad = Mesh::cad_part(size);
        let hole = 32.0 * (0.18 * size).powi(2) * (std::f64::consts::TAU / 64.0).sin();
        let v = (size * 0.7 * size * 0.4 * size)
            - 0.5 * (0.1 * size).powi(2) * 0.7 * size
            - hole * 0.4 * size;
        assert!((cad.signed_volume() - v).abs() < 1e-12 * v);
        for t in 0..cad.triangles.len() {
            assert!(cad.triangle_area(t) > 1e-6, "degenerate cad triangle {t}");
        }
    }

    #[test]
    fn cad_part_has_sharp_edges() {
        let cad = Mesh::cad_part(2.0);
        let sharp = cad.sharp_edges(30.0);
        // 12 box edges + chamfer (2 long edges + 2 short pieces of its ends) lie on more
        // triangle edges; the two hole rims contribute 64 each.
        assert!(sharp.len() >= 128 + 12, "{} sharp edges", sharp.len());
        // The hole wall is smooth at 30° (5.6° between neighbouring facets).
        for s in &sharp {
            let on_rim = s.iter().all(|p| (p[2].abs() - 0.4).abs() < 1e-12);
            let r = |p: &[f64; 3]| (p[0] * p[0] + p[1] * p[1]).sqrt();
            if !on_rim {
                assert!(r(&s[0]) > 0.36 + 1e-9 || r(&s[1]) > 0.36 + 1e-9);
            }
        }
        // A sphere has none; an open mesh's boundary counts.
        assert!(Mesh::sphere(1.0, 3).sharp_edges(30.0).is_empty());
        let open = Mesh {
            vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert_eq!(open.sharp_edges(30.0).len(), 3);
        // The cube's 12 edges, each split into `n` pieces.
        assert_eq!(Mesh::cube(0.6, 4).sharp_edges(30.0).len(), 12 * 4);
    }

    #[test]
    fn closest_matches_brute_force() {
        let mut rng = Rng::new(11);
        for (name, m) in all_builtins() {
            let index = MeshIndex::new(&m).unwrap();
            for _ in 0..200 {
                let p = [0.0; 3].map(|_: f64| 3.0 * (rng.uniform() - 0.5));
                let (q, d, t) = index.closest(&p);
                let bf = brute_closest(&m, &p);
                assert!(
                    (d - bf).abs() <= 1e-12 * bf.max(1e-3),
                    "{name}: {d} vs {bf}"
                );
                // The point lies on the reported triangle, at the reported distance.
                let [a, b, c] = m.triangle_corners(t as usize);
                assert!(point_triangle_distance(&q, &a, &b, &c) < 1e-12);
                assert!((norm(&sub(&q, &p)) - d).abs() < 1e-15);
                assert_eq!(index.distance(&p), d);
            }
        }
    }

    #[test]
    fn rays_match_brute_force() {
        let mut rng = Rng::new(5);
        for (name, m) in all_builtins() {
            let index = MeshIndex::new(&m).unwrap();
            let mut hits = 0;
            for i in 0..200 {
                let o = [0.0; 3].map(|_: f64| 4.0 * (rng.uniform() - 0.5));
                // Aim roughly at the object half the time, from inside the other half.
                let o = if i % 2 == 0 { o } else { o.map(|x| 0.1 * x) };
                let target = [0.0; 3].map(|_: f64| 0.8 * (rng.uniform() - 0.5));
                let d = sub(&target, &o);
                let d = d.map(|x| x / norm(&d));
                let bf = (0..m.triangles.len())
                    .filter_map(|t| moller_trumbore(&o, &d, m.triangle_corners(t)))
                    .fold(f64::INFINITY, f64::min);
                match index.ray(&o, &d, 100.0) {
                    Some((t, tri)) => {
                        hits += 1;
                        assert!((t - bf).abs() < 1e-9, "{name}: {t} vs {bf}");
                        let hit = axpy(&o, t, &d);
                        let [a, b, c] = m.triangle_corners(tri as usize);
                        assert!(point_triangle_distance(&hit, &a, &b, &c) < 1e-9);
                    }
                    None => assert!(bf.is_infinite(), "{name}: missed a hit at {bf}"),
                }
            }
            assert!(hits > 50, "{name}: only {hits} hits");
        }
        let index = MeshIndex::new(&Mesh::sphere(1.0, 2)).unwrap();
        assert!(index
            .ray(&[0.0, 0.0, 5.0], &[0.0, 0.0, 1.0], 100.0)
            .is_none());
        assert!(index
            .ray(&[0.0, 0.0, 5.0], &[0.0, 0.0, -1.0], 3.0)
            .is_none());
        let (t, _) = index
            .ray(&[0.0, 0.0, 5.0], &[0.0, 0.0, -2.0], 10.0)
            .unwrap();
        assert!((t - 4.0).abs() < 1e-12);
        // From inside, the far wall (back faces) is hit.
        let (t, _) = index.ray(&[0.0; 3], &[1.0, 0.0, 0.0], 10.0).unwrap();
        assert!((t - 1.0).abs() < 1e-12);
    }

    #[test]
    fn ply_round_trip() {
        let m = Mesh::builtin("cad").unwrap();
        let cloud = m.to_ply();
        assert_eq!(cloud.position_type, ScalarType::F64);
        assert_eq!(Mesh::from_ply(&cloud).unwrap(), m);
        // Through a file.
        let dir = std::env::temp_dir().join(format!("beltrami-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cad.ply");
        crate::io::ply::write_ply(&path, &cloud, crate::io::ply::Encoding::BinaryLittleEndian)
            .unwrap();
        let opts = crate::io::ply::ReadOptions { want_faces: true };
        let back = crate::io::ply::read_ply(&path, &opts).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(Mesh::from_ply(&back).unwrap(), m);

        let mut bad = cloud.clone();
        bad.faces = None;
        assert!(matches!(Mesh::from_ply(&bad), Err(MeshError::NoFaces)));
        bad.faces = Some(vec![[0, 1, 99_999]]);
        let err = Mesh::from_ply(&bad).unwrap_err();
        assert!(matches!(
            err,
            MeshError::IndexOutOfRange { index: 99_999, .. }
        ));
        assert!(err.to_string().contains("99999"));
        bad.faces = Some(vec![]);
        assert!(matches!(Mesh::from_ply(&bad), Err(MeshError::Empty)));
    }

    #[test]
    fn samples_lie_on_the_surface() {
        for (name, m) in all_builtins() {
            let index = MeshIndex::new(&m).unwrap();
            let mut rng = Rng::new(3);
            let pts = m.sample_surface(2000, &mut rng);
            assert_eq!(pts.len(), 2000);
            let size = m.bounding_sphere().1;
            for p in &pts {
                assert!(index.distance(p) < 1e-12 * size, "{name}");
            }
            // Same seed, same points.
            assert_eq!(m.sample_surface(2000, &mut Rng::new(3)), pts);
        }
        // Area-uniform: on the cube each face gets about a sixth.
        let cube = Mesh::cube(1.0, 3);
        let pts = cube.sample_surface(60_000, &mut Rng::new(9));
        let top = pts.iter().filter(|p| (p[2] - 1.0).abs() < 1e-12).count();
        assert!((top as f64 / 10_000.0 - 1.0).abs() < 0.05, "{top}");
    }

    #[test]
    fn segment_distance_matches_brute_force() {
        let cad = Mesh::cad_part(2.0);
        let segs = cad.sharp_edges(30.0);
        let index = SegmentIndex::new(&segs);
        assert_eq!(index.len(), segs.len());
        let mut rng = Rng::new(1);
        for _ in 0..500 {
            let p = [0.0; 3].map(|_: f64| 2.4 * (rng.uniform() - 0.5));
            let bf = segs
                .iter()
                .map(|s| norm(&sub(&closest_point_on_segment(&p, &s[0], &s[1]), &p)))
                .fold(f64::INFINITY, f64::min);
            let d = index.distance(&p);
            assert!((d - bf).abs() <= 1e-12 * bf.max(1e-3), "{d} vs {bf}");
        }
        assert!(SegmentIndex::new(&[]).distance(&[0.0; 3]).is_infinite());
    }

    #[test]
    fn nearest_to_triangle_matches_brute_force() {
        let cad = Mesh::cad_part(2.0);
        let mut rng = Rng::new(17);
        let pts: Vec<[f64; 3]> = cad
            .sample_surface(3000, &mut rng)
            .into_iter()
            .filter(|p| p[0] < 0.3)
            .map(|p| p.map(|x| x + 0.02 * rng.normal()))
            .collect();
        let index = PointIndex::new(&pts);
        assert_eq!(index.len(), pts.len());
        for t in 0..cad.triangles.len() {
            let [a, b, c] = cad.triangle_corners(t);
            let bf = pts
                .iter()
                .map(|p| point_triangle_distance(p, &a, &b, &c))
                .fold(f64::INFINITY, f64::min);
            let (i, d) = index.nearest_to_triangle(&a, &b, &c).unwrap();
            assert_eq!(d, bf, "triangle {t}");
            assert_eq!(point_triangle_distance(&pts[i as usize], &a, &b, &c), d);
        }
        assert!(PointIndex::new(&[])
            .nearest_to_triangle(&[0.0; 3], &[1.0, 0.0, 0.0], &[0.0, 1.0, 0.0])
            .is_none());
    }

    #[test]
    fn index_errors() {
        let empty = Mesh {
            vertices: vec![],
            triangles: vec![],
        };
        assert!(matches!(MeshIndex::new(&empty), Err(MeshError::Empty)));
        let flat = Mesh {
            vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(matches!(MeshIndex::new(&flat), Err(MeshError::Degenerate)));
        assert_eq!(flat.triangle_normal(0), [0.0; 3]);
        let nan = Mesh {
            vertices: vec![[0.0; 3], [f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(matches!(MeshIndex::new(&nan), Err(MeshError::NonFinite(1))));
    }
}
