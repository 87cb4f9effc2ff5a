//! Built-in meshes with thin parts: a thin-walled tube, a chair with thin legs, a plate.
//!
//! Each is a closed, consistently oriented triangle mesh (every edge shared by exactly two
//! triangles, once in each direction; counter-clockwise seen from outside, positive signed
//! volume), centred at the origin (the centre of its bounding box) with a bounding-sphere
//! radius of 1 ([`Mesh::bounding_sphere`]), so every length below is also a fraction of
//! that radius. They are the exact ground truth of what the lab samples from them; the
//! registry [`Mesh::builtin`] knows them as `"tube"`, `"chair"` and `"plate"`.
//!
//! - [`thin_tube`]: an open-ended cylindrical tube along y: outer radius 0.6, wall
//!   thickness [`THIN_WALL`] (inner radius 0.56), height 1.6; the outer and inner walls and
//!   the two annular end rims. The walls are 96-sided prisms, so the distance between the
//!   flat faces of the two walls is `0.04 · cos(π/96)` = 0.03998.
//! - [`chair`]: four square legs of side [`CHAIR_LEG`], a seat plate and a back plate,
//!   the union of axis-aligned boxes ([`box_union`]); seat thickness 0.05, back thickness
//!   0.04 (design units scaled by 1/1.0003 to radius 1).
//! - [`plate`]: a rectangular plate 1.6 × 1.2 (x, z) of thickness [`THIN_WALL`] along y
//!   (scaled by 1/1.0002 to radius 1).
//!
//! The flat shapes come from [`box_union`]: the boundary of a union of axis-aligned boxes
//! on the rectilinear grid through all box faces, refined so that no cell edge exceeds a
//! given length; every boundary face of the grid is a quad split into two triangles, so
//! the mesh has no T-junctions and is closed whenever no two boxes meet only along an edge.

use std::collections::HashMap;

use crate::mesh::Mesh;

/// Wall thickness of [`thin_tube`] and thickness of [`plate`], fraction of the bounding
/// radius (nominal; see the module docs for the exact values).
pub const THIN_WALL: f64 = 0.04;

/// Side of [`chair`]'s square legs, fraction of the bounding radius (nominal: 0.05 before
/// the scaling by 1/1.0003).
pub const CHAIR_LEG: f64 = 0.05;

/// Names of the thin shapes, as [`Mesh::builtin`] knows them.
pub const THIN_NAMES: [&str; 3] = ["tube", "chair", "plate"];

/// A thin shape by name (`tube`, `chair`, `plate`); `None` for other names.
pub fn thin_shape(name: &str) -> Option<Mesh> {
    match name {
        "tube" => Some(thin_tube()),
        "chair" => Some(chair()),
        "plate" => Some(plate()),
        _ => None,
    }
}

fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Pushes triangle `(a, b, c)` of `vertices`, flipped when needed so that its normal points
/// along `outward`.
fn push_oriented(
    triangles: &mut Vec<[u32; 3]>,
    vertices: &[[f64; 3]],
    t: [u32; 3],
    outward: [f64; 3],
) {
    let [a, b, c] = t.map(|i| vertices[i as usize]);
    let n = cross(&sub(&b, &a), &sub(&c, &a));
    if dot(&n, &outward) >= 0.0 {
        triangles.push(t);
    } else {
        triangles.push([t[0], t[2], t[1]]);
    }
}

/// Pushes the planar quad `q` (in boundary order) as two triangles facing `outward`.
fn push_quad(triangles: &mut Vec<[u32; 3]>, vertices: &[[f64; 3]], q: [u32; 4], outward: [f64; 3]) {
    push_oriented(triangles, vertices, [q[0], q[1], q[2]], outward);
    push_oriented(triangles, vertices, [q[0], q[2], q[3]], outward);
}

/// An open-ended tube along y, centred at the origin: outer radius `outer`, wall thickness
/// `wall` (inner radius `outer − wall`), height `height`; `segments` around (at least 3),
/// `rows` along the height (at least 1). The walls are regular prisms with their vertices on
/// the circles; the end rims are rings of `segments` quads. `2·segments·(2·rows + 2)`
/// triangles.
///
/// # Panics
///
/// If `wall` is not in `(0, outer)`.
pub fn tube(outer: f64, wall: f64, height: f64, segments: u32, rows: u32) -> Mesh {
    assert!(
        wall > 0.0 && wall < outer,
        "wall {wall} not in (0, {outer})"
    );
    let n = segments.max(3);
    let m = rows.max(1);
    let inner = outer - wall;
    let y = |j: u32| -0.5 * height + height * j as f64 / m as f64;
    let angle = |k: u32| std::f64::consts::TAU * (k % n) as f64 / n as f64;
    let mut vertices = Vec::with_capacity((2 * n * (m + 1)) as usize);
    // Vertex (wall w: 0 outer, 1 inner; ring j; angle k) at index (w·(m+1) + j)·n + k.
    for r in [outer, inner] {
        for j in 0..=m {
            for k in 0..n {
                let (s, c) = angle(k).sin_cos();
                vertices.push([r * c, y(j), r * s]);
            }
        }
    }
    let id = |w: u32, j: u32, k: u32| (w * (m + 1) + j) * n + k % n;
    let mut triangles = Vec::with_capacity((4 * n * (m + 1)) as usize);
    for k in 0..n {
        let mid = angle(k) + std::f64::consts::PI / n as f64;
        let radial = [mid.cos(), 0.0, mid.sin()];
        let inward = radial.map(|v| -v);
        for j in 0..m {
            for (w, out) in [(0, radial), (1, inward)] {
                let q = [
                    id(w, j, k),
                    id(w, j, k + 1),
                    id(w, j + 1, k + 1),
                    id(w, j + 1, k),
                ];
                push_quad(&mut triangles, &vertices, q, out);
            }
        }
        for (j, up) in [(0, -1.0), (m, 1.0)] {
            let q = [id(0, j, k), id(0, j, k + 1), id(1, j, k + 1), id(1, j, k)];
            push_quad(&mut triangles, &vertices, q, [0.0, up, 0.0]);
        }
    }
    Mesh {
        vertices,
        triangles,
    }
}

/// The built-in thin-walled tube (`"tube"`): [`tube`]`(0.6, 0.04, 1.6, 96, 16)`, bounding
/// radius `√(0.6² + 0.8²)` = 1, 6 528 triangles.
pub fn thin_tube() -> Mesh {
    tube(0.6, THIN_WALL, 1.6, 96, 16)
}

/// The boundary of the union of axis-aligned boxes `[min, max]`, on the rectilinear grid
/// through every box face with each interval split into equal cells no longer than
/// `max_edge`. A grid cell is solid when its centre is inside a box; every face between a
/// solid cell and an empty one (or the outside) becomes a quad (two triangles) facing the
/// empty side. Closed and oriented unless two boxes touch only along an edge or at a corner
/// (then that edge is shared by four triangles). Empty boxes are ignored.
///
/// # Panics
///
/// If `max_edge` is not positive and finite, or a box corner is not finite.
pub fn box_union(boxes: &[[[f64; 3]; 2]], max_edge: f64) -> Mesh {
    assert!(
        max_edge > 0.0 && max_edge.is_finite(),
        "max_edge {max_edge}"
    );
    let boxes: Vec<&[[f64; 3]; 2]> = boxes
        .iter()
        .filter(|b| (0..3).all(|a| b[0][a] < b[1][a]))
        .collect();
    assert!(
        boxes
            .iter()
            .all(|b| b.iter().flatten().all(|v| v.is_finite())),
        "box corners must be finite"
    );
    let grid: Vec<Vec<f64>> = (0..3)
        .map(|a| {
            let mut breaks: Vec<f64> = boxes.iter().flat_map(|b| [b[0][a], b[1][a]]).collect();
            breaks.sort_by(f64::total_cmp);
            breaks.dedup();
            let mut coords = Vec::new();
            for w in breaks.windows(2) {
                let pieces = ((w[1] - w[0]) / max_edge).ceil().max(1.0) as usize;
                for i in 0..pieces {
                    coords.push(w[0] + (w[1] - w[0]) * i as f64 / pieces as f64);
                }
            }
            if let Some(&last) = breaks.last() {
                coords.push(last);
            }
            coords
        })
        .collect();
    let cells = [0, 1, 2].map(|a| grid[a].len().saturating_sub(1));
    let solid = |c: [isize; 3]| -> bool {
        if (0..3).any(|a| c[a] < 0 || c[a] as usize >= cells[a]) {
            return false;
        }
        let centre: [f64; 3] = [0, 1, 2].map(|a| {
            let i = c[a] as usize;
            0.5 * (grid[a][i] + grid[a][i + 1])
        });
        boxes
            .iter()
            .any(|b| (0..3).all(|a| b[0][a] < centre[a] && centre[a] < b[1][a]))
    };
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut lookup: HashMap<[usize; 3], u32> = HashMap::new();
    let mut vertex = |g: [usize; 3], vertices: &mut Vec<[f64; 3]>| -> u32 {
        *lookup.entry(g).or_insert_with(|| {
            vertices.push([grid[0][g[0]], grid[1][g[1]], grid[2][g[2]]]);
            (vertices.len() - 1) as u32
        })
    };
    let mut triangles = Vec::new();
    for i in 0..cells[0] {
        for j in 0..cells[1] {
            for k in 0..cells[2] {
                let c = [i as isize, j as isize, k as isize];
                if !solid(c) {
                    continue;
                }
                for axis in 0..3 {
                    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                    for side in [0usize, 1] {
                        let mut nb = c;
                        nb[axis] += if side == 0 { -1 } else { 1 };
                        if solid(nb) {
                            continue;
                        }
                        let corner = |du: usize, dv: usize| {
                            let mut g = [i, j, k];
                            g[axis] += side;
                            g[u] += du;
                            g[v] += dv;
                            g
                        };
                        let q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
                            .map(|g| vertex(g, &mut vertices));
                        let mut outward = [0.0; 3];
                        outward[axis] = if side == 0 { -1.0 } else { 1.0 };
                        push_quad(&mut triangles, &vertices, q, outward);
                    }
                }
            }
        }
    }
    Mesh {
        vertices,
        triangles,
    }
}

/// `mesh` scaled about the origin so that its bounding-sphere radius is 1.
fn unit_radius(mut mesh: Mesh) -> Mesh {
    let (_, r) = mesh.bounding_sphere();
    for v in &mut mesh.vertices {
        *v = v.map(|x| x / r);
    }
    mesh
}

/// The chair's boxes in design units (before the scaling to radius 1): half-width 0.4
/// (x), half-depth 0.4 (z), legs of side 0.05 and height 0.8 flush with the seat's corners,
/// seat 0.05 thick, back plate 0.04 thick and 0.8 high along the rear edge (z = −0.4),
/// overall height 1.65 (y), centred at the origin.
pub fn chair_boxes() -> Vec<[[f64; 3]; 2]> {
    let (w, d, leg, legs_h, seat, back, back_h) = (0.4, 0.4, CHAIR_LEG, 0.8, 0.05, 0.04, 0.8);
    let bottom = -0.5 * (legs_h + seat + back_h);
    let seat_lo = bottom + legs_h;
    let seat_hi = seat_lo + seat;
    let top = seat_hi + back_h;
    let mut boxes = Vec::new();
    for x in [-w, w - leg] {
        for z in [-d, d - leg] {
            boxes.push([[x, bottom, z], [x + leg, seat_lo, z + leg]]);
        }
    }
    boxes.push([[-w, seat_lo, -d], [w, seat_hi, d]]);
    boxes.push([[-w, seat_hi, -d], [w, top, -d + back]]);
    boxes
}

/// The built-in chair (`"chair"`): [`box_union`] of [`chair_boxes`] with cells of at most
/// 0.05, scaled to bounding radius 1 (by 1/√(0.4² + 0.4² + 0.825²) = 1/1.0003).
pub fn chair() -> Mesh {
    unit_radius(box_union(&chair_boxes(), 0.05))
}

/// The built-in plate (`"plate"`): the box 1.6 × 0.04 × 1.2 (x, y, z) centred at the
/// origin, cells of at most 0.04, scaled to bounding radius 1 (by 1/1.0002).
pub fn plate() -> Mesh {
    let h = 0.5 * THIN_WALL;
    unit_radius(box_union(&[[[-0.8, -h, -0.6], [0.8, h, 0.6]]], 0.04))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::MeshIndex;
    use crate::synthetic::Rng;

    /// The sub-mesh of the triangles `keep` accepts (by centroid and unit normal).
    fn part(mesh: &Mesh, keep: impl Fn([f64; 3], [f64; 3]) -> bool) -> Mesh {
        let triangles = (0..mesh.triangles.len())
            .filter(|&t| {
                let [a, b, c] = mesh.triangle_corners(t);
                let g = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0);
                keep(g, mesh.triangle_normal(t))
            })
            .map(|t| mesh.triangles[t])
            .collect();
        Mesh {
            vertices: mesh.vertices.clone(),
            triangles,
        }
    }

    /// Distances from `n` surface samples of `from` to the mesh `to`: (min, max).
    fn distances(from: &Mesh, to: &Mesh, n: usize) -> (f64, f64) {
        assert!(!from.triangles.is_empty() && !to.triangles.is_empty());
        let index = MeshIndex::new(to).unwrap();
        let samples = from.sample_surface(n, &mut Rng::new(5));
        samples
            .iter()
            .map(|p| index.distance(p))
            .fold((f64::INFINITY, 0.0), |(lo, hi), d| (lo.min(d), hi.max(d)))
    }

    /// Every directed edge once, its reverse once: closed and consistently oriented (the
    /// check spelled out, not only `Mesh::is_closed_and_oriented`).
    fn assert_closed(name: &str, mesh: &Mesh) {
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for t in &mesh.triangles {
            assert!(
                t[0] != t[1] && t[1] != t[2] && t[0] != t[2],
                "{name}: {t:?}"
            );
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(i, j), &n) in &directed {
            assert_eq!(n, 1, "{name}: edge {i}->{j} used {n} times");
            assert_eq!(directed.get(&(j, i)), Some(&1), "{name}: edge {i}-{j} open");
        }
        assert!(mesh.is_closed_and_oriented(), "{name}");
        assert!(
            mesh.signed_volume() > 0.0,
            "{name}: volume {}",
            mesh.signed_volume()
        );
        let (c, r) = mesh.bounding_sphere();
        assert!(c.iter().all(|v| v.abs() < 1e-12), "{name}: centre {c:?}");
        assert!((r - 1.0).abs() < 1e-12, "{name}: radius {r}");
        for t in 0..mesh.triangles.len() {
            assert!(
                mesh.triangle_area(t) > 1e-6,
                "{name}: triangle {t} degenerate"
            );
        }
    }

    #[test]
    fn thin_shapes_are_closed_oriented_and_unit_radius() {
        for name in THIN_NAMES {
            let mesh = thin_shape(name).unwrap();
            assert_closed(name, &mesh);
            assert_eq!(Mesh::builtin(name), Some(mesh.clone()), "{name}");
            assert!(
                (1000..=10_000).contains(&mesh.triangles.len()),
                "{name}: {} triangles",
                mesh.triangles.len()
            );
        }
        assert_eq!(thin_tube().triangles.len(), 6528);
        assert!(thin_shape("teapot").is_none());
    }

    #[test]
    fn tube_volume_and_wall_thickness() {
        let mesh = thin_tube();
        // Annular prism: (outer² − inner²) · n/2 · sin(2π/n) · height.
        let n = 96.0;
        let area = 0.5 * n * (std::f64::consts::TAU / n).sin() * (0.6f64.powi(2) - 0.56f64.powi(2));
        assert!((mesh.signed_volume() - area * 1.6).abs() < 1e-12);
        let radial = |g: [f64; 3]| g[0].hypot(g[2]);
        let wall = |lo: f64, hi: f64| {
            part(&mesh, move |g, nrm| {
                nrm[1].abs() < 0.5 && (lo..hi).contains(&radial(g))
            })
        };
        let outer = wall(0.58, 1.0);
        let inner = wall(0.0, 0.58);
        assert_eq!(outer.triangles.len(), 96 * 16 * 2);
        assert_eq!(inner.triangles.len(), 96 * 16 * 2);
        let expected = THIN_WALL * (std::f64::consts::PI / 96.0).cos();
        for (from, to) in [(&inner, &outer), (&outer, &inner)] {
            let (lo, hi) = distances(from, to, 2000);
            assert!(lo >= expected - 1e-9, "thinnest {lo}");
            // A point of a flat face is at least 0.04·cos(π/96) from the other wall and at
            // most its distance to the other wall's nearest edge.
            assert!(hi <= THIN_WALL + 1e-9, "thickest {hi}");
            assert!((0.5 * (lo + hi) - THIN_WALL).abs() < 0.01 * THIN_WALL);
        }
        // The rims span the wall: 0.04 wide at both ends.
        let rims = part(&mesh, |_, nrm| nrm[1].abs() > 0.5);
        assert_eq!(rims.triangles.len(), 2 * 96 * 2);
        let rim_area: f64 = (0..rims.triangles.len())
            .map(|t| rims.triangle_area(t))
            .sum();
        assert!((rim_area - 2.0 * area).abs() < 1e-12);
    }

    #[test]
    fn plate_thickness() {
        let mesh = plate();
        let top = part(&mesh, |_, n| n[1] > 0.5);
        let bottom = part(&mesh, |_, n| n[1] < -0.5);
        let (lo, hi) = distances(&top, &bottom, 2000);
        let r = (0.8f64.powi(2) + 0.6f64.powi(2) + 0.02f64.powi(2)).sqrt();
        let t = THIN_WALL / r;
        assert!(
            (lo - t).abs() < 1e-12 && (hi - t).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert!((t - THIN_WALL).abs() < 0.001 * THIN_WALL);
        assert!((mesh.signed_volume() - 1.6 * 1.2 * THIN_WALL / r.powi(3)).abs() < 1e-12);
    }

    #[test]
    fn chair_legs_seat_and_back_thickness() {
        let mesh = chair();
        let r = (0.4f64.powi(2) + 0.4f64.powi(2) + 0.825f64.powi(2)).sqrt();
        let leg = CHAIR_LEG / r;
        assert!((leg - CHAIR_LEG).abs() < 0.001 * CHAIR_LEG);
        let (w, bottom) = (0.4 / r, -0.825 / r);
        let seat_lo = bottom + 0.8 / r;
        // The front-left leg (x, z near −w... +w): its two faces facing ∓x.
        let in_leg = move |g: [f64; 3]| g[1] < seat_lo - 1e-9 && g[0] < 0.0 && g[2] > 0.0;
        let left = part(&mesh, move |g, n| in_leg(g) && n[0] < -0.5);
        let right = part(&mesh, move |g, n| in_leg(g) && n[0] > 0.5);
        let (lo, hi) = distances(&left, &right, 500);
        assert!(
            (lo - leg).abs() < 1e-12 && (hi - leg).abs() < 1e-12,
            "{lo} {hi}"
        );
        // Seat: from its underside (between the legs, in front of the back) to its top.
        let d = 0.4 / r;
        let under = part(&mesh, move |g, n| {
            n[1] < -0.5 && g[1] > bottom + 1e-9 && g[2] > -d + 0.1
        });
        let top = part(&mesh, |g, n| n[1] > 0.5 && g[1] < 0.5);
        let (lo, hi) = distances(&under, &top, 1000);
        assert!(
            (lo - 0.05 / r).abs() < 1e-12 && (hi - 0.05 / r).abs() < 1e-12,
            "{lo} {hi}"
        );
        // Back: the faces facing ±z above the seat.
        let above = 0.1;
        let front = part(&mesh, move |g, n| n[2] > 0.5 && g[1] > above);
        let rear = part(&mesh, move |g, n| n[2] < -0.5 && g[1] > above);
        let (lo, hi) = distances(&front, &rear, 1000);
        assert!((lo - 0.04 / r).abs() < 1e-12 && (hi - 0.04 / r).abs() < 1e-12);
        // Four legs: the floor contact is four squares of side `leg`.
        let floor = part(&mesh, move |g, n| {
            n[1] < -0.5 && (g[1] - bottom).abs() < 1e-12
        });
        let area: f64 = (0..floor.triangles.len())
            .map(|t| floor.triangle_area(t))
            .sum();
        assert!((area - 4.0 * leg * leg).abs() < 1e-12, "floor {area}");
        assert!(w > 0.39);
    }

    #[test]
    fn box_union_of_touching_boxes_is_closed() {
        // Two boxes sharing a face merge into one closed surface without the shared face.
        let m = box_union(
            &[
                [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
                [[1.0, 0.0, 0.0], [2.0, 1.0, 1.0]],
            ],
            0.5,
        );
        assert!(m.is_closed_and_oriented());
        assert!((m.signed_volume() - 2.0).abs() < 1e-12);
        assert!((m.area() - 10.0).abs() < 1e-12);
        // An empty box is ignored.
        let e = box_union(&[[[0.0; 3], [1.0; 3]], [[2.0; 3], [2.0; 3]]], 1.0);
        assert_eq!(e.triangles.len(), 12);
    }
}
