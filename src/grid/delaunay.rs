//! Delaunay-linear interpolation of scattered local heights onto a regular node block.
//!
//! Patch-space Beltrami denoising (Wetzler, Rosman & Kimmel, 2012) expresses, for every
//! point and every iteration, the neighbours of one scan in a local frame — heights `h`
//! over tangent-plane positions `(x, y)` — and resamples them on a small regular grid
//! (the patch). The design takes the piecewise-linear interpolant on the 2D Delaunay
//! triangulation of the `(x, y)` (what Matlab's `griddata(.., 'linear')` computes) as the
//! reference resampling; the Gaussian splat in [`super::splat`] is an admissible
//! alternative. Node `(a, b)`, `a, b ∈ 0..nb`, sits at `x = (a − c)·s`, `y = (b − c)·s`
//! with `c = (nb − 1)/2` and spacing `s`; nodes outside the samples' convex hull are
//! reported missing.
//!
//! This runs ~10^8 times per job, so [`LinearInterpolator`] keeps all its scratch between
//! calls and allocates nothing once its buffers have grown to the largest input seen.
//!
//! # Algorithm
//! Incremental insertion with *ghost triangles*: every hull edge carries a triangle whose
//! third vertex is a vertex at infinity, so there is no bounding super-triangle and the
//! result is exactly the Delaunay triangulation of the samples, with exactly their convex
//! hull. A ghost triangle's "circumdisk" is the open outer half-plane of its hull edge plus
//! the edge's open segment. Points are inserted in a spatially coherent order, located by
//! a visibility walk from the previous insertion, and inserted Lawson's way (split the
//! containing triangle, or the two sharing the edge the point lies on, then flip the
//! edges opposite the point while the far triangle's circumdisk strictly contains it —
//! the triangles a Bowyer–Watson cavity would remove, at about half the bookkeeping). All
//! decisions use Shewchuk's exact predicates (`robust::orient2d`, `robust::incircle`),
//! behind inlined floating-point filters with Shewchuk's error bounds; coordinates are first
//! multiplied by a power of two (exact, so results are unchanged) to keep the predicates
//! clear of overflow and, for sane inputs, underflow. Nodes are then visited in serpentine order and
//! located by a walk from the previous node's triangle; the walk's exact orientations
//! decide inside/outside and double as barycentric weights.
//!
//! # Determinism, ties and duplicates
//! * Samples with a non-finite `x`, `y` or `h` are skipped (exactly as if absent).
//! * Duplicate `(x, y)`: the first occurrence (in input order) is kept with its `h`; later
//!   ones are ignored.
//! * Insertion order: the seed triangle is the first sample, the first sample distinct
//!   from it and the first sample not collinear with those two. The others follow sorted by
//!   cell of a `g × g` grid over the samples' bounding box (`g = ⌊√(n/2)⌋` clamped to
//!   `1..=32`, `n` finite samples, cells row by row in serpentine order), input order within
//!   a cell — a pure function of the input.
//! * Tie rule: an insertion destroys a triangle only when the new point lies *strictly*
//!   inside its circumcircle (`incircle > 0`, exact); on `incircle == 0` the existing
//!   triangle is kept. For cocircular sets (lattices, points on a circle) the result is the
//!   Delaunay triangulation this insertion order produces — always the same one for the
//!   same input.
//! * A node on an edge shared by two triangles takes its value from the triangle where the
//!   (deterministic) location walk stops; both agree up to rounding. A node coinciding
//!   with a sample gets exactly that sample's `h`.
//! * Fewer than three distinct samples, or all collinear: no triangle, every node missing.
//! * No panic for any finite (or non-finite) sample values; present values are always
//!   finite. Only mismatched slice lengths panic.
//!
//! # Performance
//! Measured 2026-12-13 with `cargo test --release -- --ignored --nocapture timing` on the
//! 2-core shared development VM (Intel Xeon, baseline x86-64 target): best of 20 rounds over
//! 256 sets of uniform samples in `[-0.55, 0.55]²`, `nb = 11`, `s = 0.1` — n = 16: 4.3 µs,
//! n = 40: 10.5 µs, n = 100: 25.7 µs per call (Bowyer–Watson insertion, same run: 4.6,
//! 11.1, 26.9 µs). In the pipeline (≈ 12 samples and ≈ 100 wanted nodes per channel on
//! the bunny) a call costs ≈ 33 k instructions, about 40 % triangulating and 60 % locating
//! and evaluating nodes (docs/performance.md, "Session 4").

use robust::{incircle, orient2d, Coord};

/// Vertex id of the vertex at infinity (third vertex of every ghost triangle).
const GHOST: u32 = u32::MAX;

/// A triangle as the node walk reads it: vertices (scaled), heights, neighbours.
#[derive(Clone, Copy, Debug)]
struct WalkTri {
    p: [Coord<f64>; 3],
    h: [f64; 3],
    n: [u32; 3],
    ghost: bool,
}

/// Reusable scratch for triangulating small 2D sample sets and evaluating their linear
/// interpolant on a node block.
///
/// See the [module docs](self) for the algorithm, tie rule and duplicate rule.
#[derive(Clone, Debug, Default)]
pub struct LinearInterpolator {
    /// Accepted (finite) samples, coordinates scaled by `scale`.
    pts: Vec<Coord<f64>>,
    hts: Vec<f64>,
    /// Input index of each accepted sample.
    src: Vec<u32>,
    /// Triangle vertices (counter-clockwise; `GHOST` for the vertex at infinity).
    tv: Vec<[u32; 3]>,
    /// `tn[t][i]`: triangle across the edge opposite vertex `i` of `t`.
    tn: Vec<[u32; 3]>,
    /// Triangles whose edge opposite the new vertex awaits its Delaunay test.
    stack: Vec<u32>,
    /// Insertion order: grid cell per vertex, cell offsets, vertex order.
    cells: Vec<u32>,
    counts: Vec<u32>,
    order: Vec<u32>,
    /// The triangles in the node walk's layout (filled by `rasterise`).
    walk: Vec<WalkTri>,
    /// Scaled node coordinates along one axis (identical for x and y).
    grid: Vec<f64>,
    /// Bounding box `[x0, x1, y0, y1]` of the scaled samples.
    bbox: [f64; 4],
    /// A triangle of the last insertion (node walks start there).
    last: u32,
    real_triangles: usize,
    /// Triangle slots in use while triangulating (`tv`, `tn` are pre-sized).
    used: usize,
}

/// Shewchuk's error-bound constants (`ε = 2^-53`) for the first, floating-point stage.
const EPS: f64 = 1.0 / 9_007_199_254_740_992.0;
const CCW_BOUND: f64 = (3.0 + 16.0 * EPS) * EPS;
const ICC_BOUND: f64 = (10.0 + 96.0 * EPS) * EPS;
/// Static versions of those bounds, valid because every predicate input has coordinates of
/// magnitude below 4 (samples are scaled into that range by `load`, and nodes are only
/// tested inside the samples' bounding box): then `|l| + |r| ≤ 128` in [`orient`] and the
/// permanent of [`in_circle`] is at most `3 · 128 · 128`; both doubled for rounding slack.
const CCW_STATIC: f64 = CCW_BOUND * 256.0;
const ICC_STATIC: f64 = ICC_BOUND * 98_304.0;

/// `orient2d` with its floating-point filter inlined (one predictable branch); the
/// uncertain cases go to `robust::orient2d`. Positive when `a, b, c` are counter-clockwise.
#[inline(always)]
fn orient(a: Coord<f64>, b: Coord<f64>, c: Coord<f64>) -> f64 {
    let l = (a.x - c.x) * (b.y - c.y);
    let r = (a.y - c.y) * (b.x - c.x);
    let det = l - r;
    if det.abs() >= CCW_STATIC || det.abs() >= CCW_BOUND * (l.abs() + r.abs()) {
        det
    } else {
        orient2d(a, b, c)
    }
}

/// `incircle` with its floating-point filter inlined; uncertain cases go to
/// `robust::incircle`. Positive when `d` is inside the circle through CCW `a, b, c`.
#[inline(always)]
fn in_circle(a: Coord<f64>, b: Coord<f64>, c: Coord<f64>, d: Coord<f64>) -> f64 {
    let (adx, ady) = (a.x - d.x, a.y - d.y);
    let (bdx, bdy) = (b.x - d.x, b.y - d.y);
    let (cdx, cdy) = (c.x - d.x, c.y - d.y);
    let (bc, cb) = (bdx * cdy, cdx * bdy);
    let (ca, ac) = (cdx * ady, adx * cdy);
    let (ab, ba) = (adx * bdy, bdx * ady);
    let alift = adx * adx + ady * ady;
    let blift = bdx * bdx + bdy * bdy;
    let clift = cdx * cdx + cdy * cdy;
    let det = alift * (bc - cb) + blift * (ca - ac) + clift * (ab - ba);
    if det.abs() > ICC_STATIC {
        return det;
    }
    let permanent = (bc.abs() + cb.abs()) * alift
        + (ca.abs() + ac.abs()) * blift
        + (ab.abs() + ba.abs()) * clift;
    if det.abs() > ICC_BOUND * permanent {
        det
    } else {
        incircle(a, b, c, d)
    }
}

/// Whether `p` lies strictly inside the circumdisk of triangle `v` (ghost `(a, b, ∞)`:
/// the open half-plane left of `a → b`, or the open segment `ab`).
#[inline(always)]
fn in_disk(pts: &[Coord<f64>], v: [u32; 3], p: Coord<f64>) -> bool {
    let a = pts[v[0] as usize];
    let b = pts[v[1] as usize];
    if v[2] == GHOST {
        let o = orient(a, b, p);
        o > 0.0 || (o == 0.0 && strictly_between(a, b, p))
    } else {
        in_circle(a, b, pts[v[2] as usize], p) > 0.0
    }
}

/// `p` strictly between `a` and `b`, given that the three are collinear.
#[inline]
fn strictly_between(a: Coord<f64>, b: Coord<f64>, p: Coord<f64>) -> bool {
    if a.x != b.x {
        (a.x < p.x && p.x < b.x) || (b.x < p.x && p.x < a.x)
    } else {
        (a.y < p.y && p.y < b.y) || (b.y < p.y && p.y < a.y)
    }
}

/// `2^k` for `k ∈ [-1022, 1023]`.
#[inline]
fn pow2(k: i32) -> f64 {
    f64::from_bits(((k + 1023) as u64) << 52)
}

impl LinearInterpolator {
    /// Empty interpolator; buffers grow on first use and are then reused.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of (finite) triangles of the last triangulation (for tests/diagnostics).
    pub fn triangle_count(&self) -> usize {
        self.real_triangles
    }

    /// Triangulates `(xs[i], ys[i])` (Delaunay) and writes, for node `(a, b)` at
    /// `((a − c)s, (b − c)s)`, `c = (nb − 1)/2`, `values[a * nb + b]` = interpolated `h` and
    /// `present[a * nb + b] = true` when the node lies in (or on the boundary of) the hull;
    /// otherwise `present = false` and `values = 0.0`. A non-finite `spacing` makes every
    /// node missing.
    ///
    /// # Panics
    /// If `xs`, `ys`, `hs` differ in length or `values`, `present` are not `nb * nb` long.
    #[allow(clippy::too_many_arguments)]
    pub fn interpolate_block(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        spacing: f64,
        nb: usize,
        values: &mut [f64],
        present: &mut [bool],
    ) {
        self.interpolate(xs, ys, hs, spacing, nb, None, values, present);
    }

    /// [`Self::interpolate_block`] restricted to the nodes with `wanted[a * nb + b]`; the
    /// others are left missing. (Triangulating only the samples near the block, with an
    /// exactness check and a fallback, was measured: 2 % more instructions on a dense
    /// 4-scan job, because the check fails too often; see docs/performance.md.)
    ///
    /// # Panics
    /// As [`Self::interpolate_block`], and if `wanted` is not `nb * nb` long.
    #[allow(clippy::too_many_arguments)]
    pub fn interpolate_nodes(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        spacing: f64,
        nb: usize,
        wanted: &[bool],
        values: &mut [f64],
        present: &mut [bool],
    ) {
        self.interpolate(xs, ys, hs, spacing, nb, Some(wanted), values, present);
    }

    #[allow(clippy::too_many_arguments)]
    fn interpolate(
        &mut self,
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        spacing: f64,
        nb: usize,
        wanted: Option<&[bool]>,
        values: &mut [f64],
        present: &mut [bool],
    ) {
        assert!(
            xs.len() == ys.len() && xs.len() == hs.len(),
            "xs, ys, hs must have the same length"
        );
        let nn = nb.checked_mul(nb).expect("nb * nb overflows");
        assert!(
            values.len() == nn && present.len() == nn,
            "values and present must have nb * nb entries"
        );
        assert!(
            wanted.is_none_or(|w| w.len() == nn),
            "wanted must have nb * nb entries"
        );
        values.fill(0.0);
        present.fill(false);
        let scale = self.load(xs, ys, hs);
        self.triangulate();
        if self.real_triangles == 0 || nb == 0 || !spacing.is_finite() {
            return;
        }
        self.rasterise(spacing, scale, nb, wanted, values, present);
    }

    /// Copies the finite samples into `pts`/`hts`, scaled by a power of two so that the
    /// largest coordinate magnitude lies in `[1, 4)` (below 1 only if it is subnormal);
    /// returns that factor.
    fn load(&mut self, xs: &[f64], ys: &[f64], hs: &[f64]) -> f64 {
        self.pts.clear();
        self.hts.clear();
        self.src.clear();
        let mut max = 0.0f64;
        for (i, ((&x, &y), &h)) in xs.iter().zip(ys).zip(hs).enumerate() {
            if x.is_finite() && y.is_finite() && h.is_finite() {
                self.pts.push(Coord { x, y });
                self.hts.push(h);
                self.src.push(i as u32);
                max = max.max(x.abs()).max(y.abs());
            }
        }
        if max == 0.0 {
            return 1.0;
        }
        // Exponent of `max` (subnormals count as 2^-1022); scale by 2^-e, exact.
        let e = (((max.to_bits() >> 52) & 0x7ff) as i32 - 1023).clamp(-1022, 1022);
        let scale = pow2(-e);
        if scale != 1.0 {
            for p in &mut self.pts {
                p.x *= scale;
                p.y *= scale;
            }
        }
        scale
    }

    /// Delaunay triangulation of `pts` into `tv`/`tn` (ghost triangles included).
    fn triangulate(&mut self) {
        self.tv.clear();
        self.tn.clear();
        self.real_triangles = 0;
        let m = self.pts.len();
        if m < 3 {
            return;
        }
        // Seed: first point, first point distinct from it, first point off their line.
        let p0 = self.pts[0];
        let Some(i1) = (1..m).find(|&j| self.pts[j] != p0) else {
            return;
        };
        let p1 = self.pts[i1];
        let Some((i2, o)) = (i1 + 1..m)
            .map(|j| (j, orient(p0, p1, self.pts[j])))
            .find(|&(_, o)| o != 0.0)
        else {
            return;
        };
        let (a, b, c) = if o > 0.0 {
            (0, i1 as u32, i2 as u32)
        } else {
            (0, i2 as u32, i1 as u32)
        };
        // Seed triangle (slot 0) and the ghosts across its edges (vertex at infinity last).
        self.tv
            .extend_from_slice(&[[a, b, c], [c, b, GHOST], [a, c, GHOST], [b, a, GHOST]]);
        self.tn
            .extend_from_slice(&[[1, 2, 3], [3, 2, 0], [1, 3, 0], [2, 1, 0]]);
        // Every insertion adds exactly two triangles: at most 4 + 2(m − 3) slots.
        self.tv.resize(2 * m, [0; 3]);
        self.tn.resize(2 * m, [0; 3]);
        self.used = 4;

        // Insertion order: cells of a coarse grid over the bounding box in serpentine
        // order, input order within a cell (a stable counting sort), so that each walk
        // starts next to its target.
        let (mut x0, mut x1, mut y0, mut y1) = (p0.x, p0.x, p0.y, p0.y);
        for p in &self.pts {
            x0 = x0.min(p.x);
            x1 = x1.max(p.x);
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
        }
        let g = ((m as f64 / POINTS_PER_CELL).sqrt() as usize).clamp(1, 32);
        let (sx, sy) = (g as f64 / (x1 - x0), g as f64 / (y1 - y0));
        self.cells.clear();
        self.cells.extend(self.pts.iter().map(|p| {
            let cx = (((p.x - x0) * sx) as usize).min(g - 1);
            let cy = (((p.y - y0) * sy) as usize).min(g - 1);
            (cy * g + if cy.is_multiple_of(2) { cx } else { g - 1 - cx }) as u32
        }));
        self.counts.clear();
        self.counts.resize(g * g + 1, 0);
        for &k in &self.cells {
            self.counts[k as usize + 1] += 1;
        }
        for k in 1..self.counts.len() {
            self.counts[k] += self.counts[k - 1];
        }
        self.order.clear();
        self.order.resize(m, 0);
        for (j, &k) in self.cells.iter().enumerate() {
            let at = &mut self.counts[k as usize];
            self.order[*at as usize] = j as u32;
            *at += 1;
        }
        let mut last = 0u32;
        for k in 0..m {
            let j = self.order[k];
            if j == 0 || j as usize == i1 || j as usize == i2 {
                continue;
            }
            if let Some(t) = self.insert(j, last) {
                last = t;
            }
        }
        self.tv.truncate(self.used);
        self.tn.truncate(self.used);
        self.real_triangles = self.tv.iter().filter(|v| v[2] != GHOST).count();
        self.bbox = [x0, x1, y0, y1];
        self.last = last;
    }

    /// Visibility walk from `start` to a triangle whose closure contains `p`, or to a ghost
    /// triangle whose hull edge has `p` strictly outside. Bounded; falls back to a scan.
    #[inline]
    fn locate(&self, p: Coord<f64>, start: u32) -> Option<u32> {
        let pts = &self.pts[..];
        let mut t = start as usize;
        let mut from = u32::MAX;
        let limit = 4 * self.tv.len() + 16;
        for _ in 0..limit {
            let v = self.tv[t];
            let n = self.tn[t];
            let a = pts[v[0] as usize];
            let b = pts[v[1] as usize];
            if v[2] == GHOST {
                if orient(a, b, p) > 0.0 {
                    return Some(t as u32);
                }
                from = t as u32;
                t = n[2] as usize;
                continue;
            }
            let c = pts[v[2] as usize];
            let next = if n[0] != from && orient(b, c, p) < 0.0 {
                n[0]
            } else if n[1] != from && orient(c, a, p) < 0.0 {
                n[1]
            } else if n[2] != from && orient(a, b, p) < 0.0 {
                n[2]
            } else {
                return Some(t as u32);
            };
            from = t as u32;
            t = next as usize;
        }
        self.locate_scan(p)
    }

    /// Exhaustive fallback of [`Self::locate`] (only reachable if the walk cycles, which
    /// exact predicates on a Delaunay triangulation rule out).
    #[cold]
    fn locate_scan(&self, p: Coord<f64>) -> Option<u32> {
        let pt = |v: u32| self.pts[v as usize];
        let real = self.tv[..self.used].iter().position(|&v| {
            v[2] != GHOST
                && (0..3).all(|i| orient(pt(v[(i + 1) % 3]), pt(v[(i + 2) % 3]), p) >= 0.0)
        });
        let ghost = || {
            self.tv[..self.used]
                .iter()
                .position(|&v| v[2] == GHOST && orient(pt(v[0]), pt(v[1]), p) > 0.0)
        };
        real.or_else(ghost).map(|t| t as u32)
    }

    /// Inserts vertex `vi` starting the walk at `start`; returns a triangle incident to it,
    /// or `None` for a duplicate, leaving the mesh unchanged.
    ///
    /// Lawson insertion: split the triangle that contains the point (or, on an edge, the
    /// two that share it; outside the hull, the ghost triangle whose edge it sees), then
    /// flip every edge opposite the point whose far triangle has the point strictly inside
    /// its circumdisk. That removes exactly the triangles Bowyer–Watson's cavity would (the
    /// same tie rule), and each new triangle is stored with the new vertex last, as
    /// Bowyer–Watson's fan stores it, so the triangulation is the same array for array.
    fn insert(&mut self, vi: u32, start: u32) -> Option<u32> {
        let p = self.pts[vi as usize];
        let t0 = self.locate(p, start)?;
        let v0 = self.tv[t0 as usize];
        let t = t0 as usize;
        self.stack.clear();
        if v0[2] == GHOST {
            self.split_in_three(t, vi);
        } else {
            let [a, b, c] = v0.map(|v| self.pts[v as usize]);
            if (a == p) | (b == p) | (c == p) {
                return None;
            }
            // The walk stopped with p in the closure: a zero orientation means an edge.
            let o = [orient(b, c, p), orient(c, a, p), orient(a, b, p)];
            match o.iter().position(|&x| x == 0.0) {
                Some(e) => self.split_edge(t, e, vi),
                None => self.split_in_three(t, vi),
            }
        }
        while let Some(t) = self.stack.pop() {
            let t = t as usize;
            let v = self.tv[t];
            let ip = v.iter().position(|&x| x == vi).unwrap_or(0);
            let nb = self.tn[t][ip] as usize;
            if in_disk(&self.pts, self.tv[nb], p) {
                self.flip(t, ip, nb, vi);
            }
        }
        Some(t0)
    }

    /// Takes a fresh triangle slot.
    #[inline]
    fn slot(&mut self) -> usize {
        self.used += 1;
        self.used - 1
    }

    /// Stores triangle `t` with the vertex at infinity last (ghost) or `p` last (real), its
    /// neighbours rotated alike, and queues it for the Delaunay test of its edge opposite p.
    #[inline]
    fn store(&mut self, t: usize, v: [u32; 3], n: [u32; 3], p: u32) {
        let k = if v.contains(&GHOST) {
            v.iter().position(|&x| x == GHOST).unwrap_or(2)
        } else {
            v.iter().position(|&x| x == p).unwrap_or(2)
        };
        let (v, n) = match k {
            0 => ([v[1], v[2], v[0]], [n[1], n[2], n[0]]),
            1 => ([v[2], v[0], v[1]], [n[2], n[0], n[1]]),
            _ => (v, n),
        };
        self.tv[t] = v;
        self.tn[t] = n;
        self.stack.push(t as u32);
    }

    /// In triangle `nb`, the neighbour entry that points at `from` now points at `to`.
    #[inline]
    fn relink(&mut self, nb: usize, from: usize, to: usize) {
        let n = &mut self.tn[nb];
        for x in n.iter_mut() {
            if *x as usize == from {
                *x = to as u32;
                return;
            }
        }
    }

    /// Replaces `t = (a, b, c)` by `(a, b, p)`, `(b, c, p)`, `(c, a, p)`.
    fn split_in_three(&mut self, t: usize, p: u32) {
        let [a, b, c] = self.tv[t];
        let [n0, n1, n2] = self.tn[t];
        let (t1, t2) = (self.slot(), self.slot());
        self.relink(n0 as usize, t, t1);
        self.relink(n1 as usize, t, t2);
        let (t, t1u, t2u) = (t as u32, t1 as u32, t2 as u32);
        self.store(t as usize, [a, b, p], [t1u, t2u, n2], p);
        self.store(t1, [b, c, p], [t2u, t, n0], p);
        self.store(t2, [c, a, p], [t, t1u, n1], p);
    }

    /// Splits edge `e` of `t` (opposite vertex `e`) and the triangle across it at `p`.
    fn split_edge(&mut self, t: usize, e: usize, p: u32) {
        let v = self.tv[t];
        let n = self.tn[t];
        // t = (a, b, c) with p on edge (b, c); u = (d, c, b) across it.
        let (a, b, c) = (v[e], v[(e + 1) % 3], v[(e + 2) % 3]);
        let (tb, tc) = (n[(e + 1) % 3], n[(e + 2) % 3]);
        let u = n[e] as usize;
        let j = self.tn[u]
            .iter()
            .position(|&x| x as usize == t)
            .unwrap_or(0);
        let (vu, nu) = (self.tv[u], self.tn[u]);
        let d = vu[j];
        // In u = (d, c, b): across (b, d) is the entry opposite c, across (d, c) opposite b.
        let (nc, nbb) = (nu[(j + 1) % 3], nu[(j + 2) % 3]);
        let (t2, u2) = (self.slot(), self.slot());
        self.relink(tb as usize, t, t2);
        self.relink(nc as usize, u, u2);
        let (tt, uu, t2u, u2u) = (t as u32, u as u32, t2 as u32, u2 as u32);
        self.store(t, [a, b, p], [u2u, t2u, tc], p);
        self.store(t2, [a, p, c], [uu, tb, tt], p);
        self.store(u, [d, c, p], [t2u, u2u, nbb], p);
        self.store(u2, [d, p, b], [tt, nc, uu], p);
    }

    /// Flips the edge opposite `p` (index `ip` of `t`) shared with `nb`.
    fn flip(&mut self, t: usize, ip: usize, nb: usize, p: u32) {
        let v = self.tv[t];
        let n = self.tn[t];
        // t = (p, x, y); nb = (d, y, x).
        let (x, y) = (v[(ip + 1) % 3], v[(ip + 2) % 3]);
        let (na, nbb) = (n[(ip + 1) % 3], n[(ip + 2) % 3]);
        let j = self.tn[nb]
            .iter()
            .position(|&q| q as usize == t)
            .unwrap_or(0);
        let (vn, nn) = (self.tv[nb], self.tn[nb]);
        let d = vn[j];
        let (nc, nd) = (nn[(j + 1) % 3], nn[(j + 2) % 3]);
        self.relink(nc as usize, nb, t);
        self.relink(na as usize, t, nb);
        let (tt, nu) = (t as u32, nb as u32);
        // (p, x, d): across (x, d) is nc, across (d, p) nb, across (p, x) nbb.
        self.store(t, [p, x, d], [nc, nu, nbb], p);
        // (p, d, y): across (d, y) is nd, across (y, p) na, across (p, d) t.
        self.store(nb, [p, d, y], [nd, na, tt], p);
    }

    /// Evaluates the interpolant at every (wanted) node inside the hull.
    ///
    /// Nodes are visited in serpentine order and located by a visibility walk from the
    /// previous node's triangle (usually zero or one step). The walk's exact orientations
    /// decide inside/outside and double as barycentric weights. (A triangle-by-triangle
    /// scan conversion was measured slower: 11 % more instructions on a 4-scan job.)
    fn rasterise(
        &mut self,
        spacing: f64,
        scale: f64,
        nb: usize,
        wanted: Option<&[bool]>,
        values: &mut [f64],
        present: &mut [bool],
    ) {
        let c = (nb as f64 - 1.0) * 0.5;
        self.grid.clear();
        self.grid
            .extend((0..nb).map(|a| ((a as f64 - c) * spacing) * scale));
        // The walk reads one compact record per step (vertices, heights, neighbours).
        let (pts, hts) = (&self.pts, &self.hts);
        self.walk.clear();
        self.walk
            .extend(self.tv.iter().zip(&self.tn).map(|(&v, &n)| {
                let ghost = v[2] == GHOST;
                let at = |k: usize| {
                    if ghost && k == 2 {
                        (Coord { x: 0.0, y: 0.0 }, 0.0)
                    } else {
                        (pts[v[k] as usize], hts[v[k] as usize])
                    }
                };
                let [(p0, h0), (p1, h1), (p2, h2)] = [at(0), at(1), at(2)];
                WalkTri {
                    p: [p0, p1, p2],
                    h: [h0, h1, h2],
                    n,
                    ghost,
                }
            }));
        let [x0, x1, y0, y1] = self.bbox;
        // Nodes outside the samples' bounding box (or non-finite) are outside the hull.
        let inside = |lo: f64, hi: f64| {
            let first = self.grid.iter().position(|&g| g >= lo && g <= hi);
            let last = self.grid.iter().rposition(|&g| g >= lo && g <= hi);
            first.zip(last).map(|(f, l)| (f, l + 1))
        };
        let (Some((ax0, ax1)), Some((by0, by1))) = (inside(x0, x1), inside(y0, y1)) else {
            return;
        };
        let mut t = self.last;
        for a in ax0..ax1 {
            let x = self.grid[a];
            if !(x >= x0 && x <= x1) {
                continue;
            }
            // This row's wanted nodes inside the box: their span, and whether it has gaps.
            let row = wanted.map(|w| &w[a * nb..(a + 1) * nb]);
            let (mut lo, mut hi) = (by0, by1);
            if let Some(r) = row {
                while lo < hi && !r[lo] {
                    lo += 1;
                }
                while hi > lo && !r[hi - 1] {
                    hi -= 1;
                }
            }
            let gaps = row.is_some_and(|r| r[lo..hi].contains(&false));
            for i in 0..hi - lo {
                let b = if a % 2 == 0 { lo + i } else { hi - 1 - i };
                // by0..by1 holds exactly the nodes inside the box (the grid is monotone).
                let y = self.grid[b];
                if gaps && row.is_some_and(|r| !r[b]) {
                    continue;
                }
                let (tri, w) = self.locate_node(Coord { x, y }, t);
                t = tri;
                let Some([w0, w1, w2]) = w else {
                    continue;
                };
                let h = self.walk[t as usize].h;
                if let Some(val) = barycentric(w0, w1, w2, h[0], h[1], h[2]) {
                    values[a * nb + b] = val;
                    present[a * nb + b] = true;
                }
            }
        }
    }

    /// Walks from `start` to the triangle whose closure contains `q` and returns it with the
    /// barycentric weights `(orient(b, c, q), orient(c, a, q), orient(a, b, q))`, or to a
    /// ghost triangle (`None`: `q` is outside the hull).
    #[inline]
    fn locate_node(&self, q: Coord<f64>, start: u32) -> (u32, Option<[f64; 3]>) {
        let walk = &self.walk[..];
        let mut t = start as usize;
        let limit = 4 * walk.len() + 16;
        for _ in 0..limit {
            let tri = &walk[t];
            let [a, b, c] = tri.p;
            let n = tri.n;
            if tri.ghost {
                if orient(a, b, q) > 0.0 {
                    return (t as u32, None);
                }
                t = n[2] as usize;
                continue;
            }
            let w0 = orient(b, c, q);
            if w0 < 0.0 {
                t = n[0] as usize;
                continue;
            }
            let w1 = orient(c, a, q);
            if w1 < 0.0 {
                t = n[1] as usize;
                continue;
            }
            let w2 = orient(a, b, q);
            if w2 < 0.0 {
                t = n[2] as usize;
                continue;
            }
            return (t as u32, Some([w0, w1, w2]));
        }
        self.locate_node_scan(q, start)
    }

    /// Exhaustive fallback of [`Self::locate_node`] (unreachable with exact predicates).
    #[cold]
    fn locate_node_scan(&self, q: Coord<f64>, start: u32) -> (u32, Option<[f64; 3]>) {
        for (t, &v) in self.tv.iter().enumerate() {
            if v[2] == GHOST {
                continue;
            }
            let [a, b, c] = v.map(|i| self.pts[i as usize]);
            let w = [orient(b, c, q), orient(c, a, q), orient(a, b, q)];
            if w.iter().all(|&w| w >= 0.0) {
                return (t as u32, Some(w));
            }
        }
        (start, None)
    }

    /// The triangles of the last triangulation as input indices (tests only).
    #[cfg(test)]
    fn triangles(&self) -> Vec<[usize; 3]> {
        self.tv
            .iter()
            .filter(|v| v[2] != GHOST)
            .map(|v| v.map(|i| self.src[i as usize] as usize))
            .collect()
    }
}

/// Target number of samples per cell of the insertion-order grid.
const POINTS_PER_CELL: f64 = 2.0;

/// Linear interpolant from non-negative barycentric weights; exact at the vertices and
/// always finite. `None` for a degenerate (zero-weight) configuration.
#[inline]
fn barycentric(w0: f64, w1: f64, w2: f64, h0: f64, h1: f64, h2: f64) -> Option<f64> {
    if w0 != 0.0 && w1 != 0.0 && w2 != 0.0 {
        let inv = 1.0 / (w0 + w1 + w2);
        let val = (w0 * inv) * h0 + (w1 * inv) * h1 + (w2 * inv) * h2;
        if inv.is_finite() && val.is_finite() {
            return Some(val);
        }
    }
    // On a vertex the two other weights are exactly zero: return its height exactly.
    if w1 == 0.0 && w2 == 0.0 {
        return (w0 > 0.0).then_some(h0);
    }
    if w0 == 0.0 && w2 == 0.0 {
        return Some(h1);
    }
    if w0 == 0.0 && w1 == 0.0 {
        return Some(h2);
    }
    let sum = w0 + w1 + w2;
    let inv = 1.0 / sum;
    let (l0, l1, l2) = if inv.is_finite() {
        (w0 * inv, w1 * inv, w2 * inv)
    } else {
        // Subnormal weights (extreme inputs only): divisions keep each weight in [0, 1].
        (w0 / sum, w1 / sum, w2 / sum)
    };
    let val = l0 * h0 + l1 * h1 + l2 * h2;
    if val.is_finite() {
        return Some(val);
    }
    // Only for |h| near f64::MAX: evaluate on quartered heights (exact) and clamp.
    let val = (l0 * (h0 * 0.25) + l1 * (h1 * 0.25) + l2 * (h2 * 0.25)) * 4.0;
    Some(val.clamp(f64::MIN, f64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn c(x: f64, y: f64) -> Coord<f64> {
        Coord { x, y }
    }

    /// SplitMix64, for reproducible test inputs without extra dependencies.
    struct Rng(u64);
    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    impl LinearInterpolator {
        /// Adjacency is symmetric and neighbours share the edge (reversed).
        fn check_mesh(&self) {
            for (t, (&v, &n)) in self.tv.iter().zip(&self.tn).enumerate() {
                for i in 0..3 {
                    let nb = n[i] as usize;
                    let j = self.tn[nb].iter().position(|&x| x as usize == t).unwrap();
                    let w = self.tv[nb];
                    let (nx, pv) = (|i: usize| (i + 1) % 3, |i: usize| (i + 2) % 3);
                    assert_eq!((v[nx(i)], v[pv(i)]), (w[pv(j)], w[nx(j)]));
                }
                if v.contains(&GHOST) {
                    assert_eq!(v[2], GHOST, "vertex at infinity last");
                }
            }
        }
    }

    /// Distinct finite points in first-occurrence order, with their input index.
    fn distinct(xs: &[f64], ys: &[f64], hs: &[f64]) -> Vec<(usize, Coord<f64>)> {
        let mut out: Vec<(usize, Coord<f64>)> = Vec::new();
        for i in 0..xs.len() {
            let p = c(xs[i], ys[i]);
            if p.x.is_finite()
                && p.y.is_finite()
                && hs[i].is_finite()
                && !out.iter().any(|q| q.1 == p)
            {
                out.push((i, p));
            }
        }
        out
    }

    /// Convex hull corners, counter-clockwise (Andrew's monotone chain, collinear dropped).
    fn hull(pts: &[Coord<f64>]) -> Vec<Coord<f64>> {
        let mut p = pts.to_vec();
        p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        p.dedup();
        if p.len() < 3 {
            return p;
        }
        let mut h: Vec<Coord<f64>> = Vec::new();
        for pass in 0..2 {
            let base = h.len();
            let iter: Box<dyn Iterator<Item = &Coord<f64>>> = if pass == 0 {
                Box::new(p.iter())
            } else {
                Box::new(p.iter().rev())
            };
            for &q in iter {
                while h.len() >= base + 2 && orient2d(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
                    h.pop();
                }
                h.push(q);
            }
            h.pop();
        }
        h
    }

    /// Brute force: `q` in the closed hull given its CCW corners.
    fn in_hull(h: &[Coord<f64>], q: Coord<f64>) -> bool {
        h.len() >= 3 && (0..h.len()).all(|i| orient2d(h[i], h[(i + 1) % h.len()], q) >= 0.0)
    }

    /// Points on the hull boundary (corners and points on hull edges).
    fn boundary_count(h: &[Coord<f64>], pts: &[Coord<f64>]) -> usize {
        pts.iter()
            .filter(|&&q| (0..h.len()).any(|i| orient2d(h[i], h[(i + 1) % h.len()], q) == 0.0))
            .count()
    }

    fn area2(a: Coord<f64>, b: Coord<f64>, cc: Coord<f64>) -> f64 {
        (b.x - a.x) * (cc.y - a.y) - (b.y - a.y) * (cc.x - a.x)
    }

    /// Full oracle: CCW non-degenerate triangles, empty circumcircles, Euler count, area
    /// equals hull area, every distinct point used, consistent adjacency.
    fn check_delaunay(li: &LinearInterpolator, xs: &[f64], ys: &[f64], hs: &[f64]) {
        li.check_mesh();
        let d = distinct(xs, ys, hs);
        let pts: Vec<Coord<f64>> = d.iter().map(|q| q.1).collect();
        let h = hull(&pts);
        let tris = li.triangles();
        assert_eq!(tris.len(), li.triangle_count());
        if h.len() < 3 {
            assert_eq!(tris.len(), 0, "collinear or < 3 distinct points");
            return;
        }
        let p = |i: usize| c(xs[i], ys[i]);
        for t in &tris {
            let (a, b, cc) = (p(t[0]), p(t[1]), p(t[2]));
            assert!(orient2d(a, b, cc) > 0.0, "triangle not CCW / degenerate");
            for &q in &pts {
                assert!(
                    incircle(a, b, cc, q) <= 0.0,
                    "point strictly inside a circumcircle"
                );
            }
        }
        let nbound = boundary_count(&h, &pts);
        assert_eq!(
            tris.len(),
            2 * pts.len() - 2 - nbound,
            "Euler triangle count"
        );
        let mut used: Vec<usize> = tris.iter().flatten().copied().collect();
        used.sort_unstable();
        used.dedup();
        let mut want: Vec<usize> = d.iter().map(|q| q.0).collect();
        want.sort_unstable();
        assert_eq!(used, want, "every first occurrence is a vertex");
        let area: f64 = tris.iter().map(|t| area2(p(t[0]), p(t[1]), p(t[2]))).sum();
        let harea: f64 = (1..h.len() - 1).map(|i| area2(h[0], h[i], h[i + 1])).sum();
        assert!(
            (area - harea).abs() <= 1e-12 * harea.abs().max(1e-300),
            "{area} vs {harea}"
        );
    }

    struct Out {
        values: Vec<f64>,
        present: Vec<bool>,
        tris: usize,
    }

    fn run(
        li: &mut LinearInterpolator,
        xs: &[f64],
        ys: &[f64],
        hs: &[f64],
        s: f64,
        nb: usize,
    ) -> Out {
        let mut values = vec![f64::NAN; nb * nb];
        let mut present = vec![true; nb * nb];
        li.interpolate_block(xs, ys, hs, s, nb, &mut values, &mut present);
        for (v, p) in values.iter().zip(&present) {
            assert!(v.is_finite());
            if !p {
                assert_eq!(v.to_bits(), 0.0f64.to_bits());
            }
        }
        Out {
            values,
            present,
            tris: li.triangle_count(),
        }
    }

    fn node(a: usize, nb: usize, s: f64) -> f64 {
        (a as f64 - (nb as f64 - 1.0) / 2.0) * s
    }

    /// Runs twice (fresh and reused scratch) and checks bit-identical results.
    fn run_det(xs: &[f64], ys: &[f64], hs: &[f64], s: f64, nb: usize) -> Out {
        let mut li = LinearInterpolator::new();
        let a = run(&mut li, xs, ys, hs, s, nb);
        // Pollute the scratch with another input first.
        let mut r = Rng(7);
        let zx: Vec<f64> = (0..57).map(|_| r.uniform(-3.0, 3.0)).collect();
        let zy: Vec<f64> = (0..57).map(|_| r.uniform(-3.0, 3.0)).collect();
        run(&mut li, &zx, &zy, &zx, 0.5, 7);
        let b = run(&mut li, xs, ys, hs, s, nb);
        assert_eq!(a.tris, b.tris);
        assert_eq!(a.present, b.present);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.values), bits(&b.values));
        a
    }

    /// Presence must equal brute-force hull membership (when there is a 2D hull).
    fn check_presence(out: &Out, xs: &[f64], ys: &[f64], hs: &[f64], s: f64, nb: usize) {
        let pts: Vec<Coord<f64>> = distinct(xs, ys, hs).iter().map(|q| q.1).collect();
        let h = hull(&pts);
        for a in 0..nb {
            for b in 0..nb {
                let q = c(node(a, nb, s), node(b, nb, s));
                assert_eq!(out.present[a * nb + b], in_hull(&h, q), "node ({a}, {b})");
            }
        }
    }

    fn plane_case(pts: &[(f64, f64)], al: f64, be: f64, ga: f64, s: f64, nb: usize) {
        let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
        let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let hs: Vec<f64> = pts.iter().map(|p| al * p.0 + be * p.1 + ga).collect();
        let mut li = LinearInterpolator::new();
        let out = run(&mut li, &xs, &ys, &hs, s, nb);
        check_delaunay(&li, &xs, &ys, &hs);
        check_presence(&out, &xs, &ys, &hs, s, nb);
        for a in 0..nb {
            for b in 0..nb {
                if out.present[a * nb + b] {
                    let want = al * node(a, nb, s) + be * node(b, nb, s) + ga;
                    let got = out.values[a * nb + b];
                    assert!(
                        (got - want).abs() <= 1e-12,
                        "node ({a},{b}): {got} vs {want}"
                    );
                }
            }
        }
    }

    proptest! {
        #[test]
        fn plane_is_reproduced(
            pts in prop::collection::vec((-1.2f64..1.2, -1.2f64..1.2), 3..=100),
            al in -2.0f64..2.0, be in -2.0f64..2.0, ga in -2.0f64..2.0,
        ) {
            plane_case(&pts, al, be, ga, 0.2, 11);
        }

        /// The wanted nodes get the full block's values; the others stay missing.
        #[test]
        fn wanted_nodes_match_full_block(
            pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -0.1f64..0.1), 3..=150),
            holes in prop::collection::vec(0usize..121, 0..30),
        ) {
            let (xs, ys, hs): (Vec<f64>, Vec<f64>, Vec<f64>) = (
                pts.iter().map(|p| p.0).collect(),
                pts.iter().map(|p| p.1).collect(),
                pts.iter().map(|p| p.2).collect(),
            );
            let (nb, s) = (11, 0.1);
            let mut wanted = vec![true; nb * nb];
            for h in holes {
                wanted[h] = false;
            }
            let mut li = LinearInterpolator::new();
            let (mut v0, mut p0) = (vec![0.0; nb * nb], vec![false; nb * nb]);
            li.interpolate_block(&xs, &ys, &hs, s, nb, &mut v0, &mut p0);
            let (mut v1, mut p1) = (vec![0.0; nb * nb], vec![false; nb * nb]);
            li.interpolate_nodes(&xs, &ys, &hs, s, nb, &wanted, &mut v1, &mut p1);
            for k in 0..nb * nb {
                if wanted[k] {
                    prop_assert_eq!(p0[k], p1[k], "node {}", k);
                    prop_assert_eq!(v0[k].to_bits(), v1[k].to_bits(), "node {}", k);
                } else {
                    prop_assert!(!p1[k]);
                }
            }
        }

        #[test]
        fn delaunay_random(pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 3..=100)) {
            let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let out = run_det(&xs, &ys, &xs, 0.17, 11);
            let mut li = LinearInterpolator::new();
            run(&mut li, &xs, &ys, &xs, 0.17, 11);
            check_delaunay(&li, &xs, &ys, &xs);
            check_presence(&out, &xs, &ys, &xs, 0.17, 11);
        }

        /// Small integer lattice: heavy cocircularity, collinearity and duplicates.
        #[test]
        fn delaunay_lattice(pts in prop::collection::vec((0i32..7, 0i32..7), 0..80)) {
            let xs: Vec<f64> = pts.iter().map(|p| p.0 as f64 * 0.25 - 0.75).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1 as f64 * 0.25 - 0.75).collect();
            let hs: Vec<f64> = (0..pts.len()).map(|i| i as f64).collect();
            let out = run_det(&xs, &ys, &hs, 0.125, 13);
            let mut li = LinearInterpolator::new();
            run(&mut li, &xs, &ys, &hs, 0.125, 13);
            check_delaunay(&li, &xs, &ys, &hs);
            check_presence(&out, &xs, &ys, &hs, 0.125, 13);
            // Nodes on samples take exactly the first occurrence's height.
            for (i, p) in distinct(&xs, &ys, &hs) {
                for a in 0..13 {
                    for b in 0..13 {
                        if node(a, 13, 0.125) == p.x && node(b, 13, 0.125) == p.y && out.tris > 0 {
                            prop_assert_eq!(out.values[a * 13 + b], hs[i]);
                        }
                    }
                }
            }
        }

        /// Arbitrary bit patterns (NaN, inf, subnormal, huge): no panic, finite, deterministic.
        #[test]
        fn arbitrary_floats_never_panic(
            raw in prop::collection::vec((any::<f64>(), any::<f64>(), any::<f64>()), 0..40),
            s in any::<f64>(),
        ) {
            let xs: Vec<f64> = raw.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = raw.iter().map(|p| p.1).collect();
            let hs: Vec<f64> = raw.iter().map(|p| p.2).collect();
            run_det(&xs, &ys, &hs, s, 5);
        }

        /// Mixed magnitudes: the exact-scaling keeps the triangulation Delaunay.
        #[test]
        fn extreme_scales(
            pts in prop::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 3..40),
            e in -1000i32..1000,
        ) {
            let k = 2f64.powi(e);
            let xs: Vec<f64> = pts.iter().map(|p| p.0 * k).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1 * k).collect();
            let hs: Vec<f64> = pts.iter().map(|p| p.0 + p.1).collect();
            let mut li = LinearInterpolator::new();
            let out = run(&mut li, &xs, &ys, &hs, 0.2 * k, 11);
            // Identical to the unscaled problem (power-of-two scaling is exact).
            let xs1: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys1: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let out1 = run(&mut li, &xs1, &ys1, &hs, 0.2, 11);
            if (-900..900).contains(&e) {
                prop_assert_eq!(out.tris, out1.tris);
                prop_assert_eq!(&out.present, &out1.present);
                prop_assert_eq!(&out.values, &out1.values);
            }
        }
    }

    /// Former failures: huge, mixed magnitudes (subnormal weights, index overflow).
    #[test]
    fn extreme_magnitude_regressions() {
        let cases: [(&[(f64, f64)], f64); 2] = [
            (
                &[
                    (0.0, -5.252026010874648e122),
                    (-1.8445503755666372e99, 0.0),
                    (-1.7930840470535926e270, 0.0),
                    (0.0, 0.0),
                    (0.0, 0.0),
                    (-0.0, 0.0),
                ],
                -1.0820401025132575e99,
            ),
            (
                &[
                    (-5.622708397122608e281, -5.567015180110177e212),
                    (0.0, -1.8304027287326696e303),
                    (0.0, -8.788042780908548e261),
                ],
                -1.6919910395964597e87,
            ),
        ];
        for (pts, s) in cases {
            let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
            let hs = vec![0.0; pts.len()];
            run_det(&xs, &ys, &hs, s, 5);
        }
    }

    #[test]
    fn exact_at_samples() {
        let nb = 11;
        let s = 0.1;
        let mut r = Rng(42);
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for _ in 0..30 {
            xs.push(r.uniform(-0.6, 0.6));
            ys.push(r.uniform(-0.6, 0.6));
        }
        let on = [
            (0usize, 0usize),
            (10, 10),
            (0, 10),
            (10, 0),
            (5, 5),
            (3, 7),
            (6, 2),
        ];
        for &(a, b) in &on {
            xs.push(node(a, nb, s));
            ys.push(node(b, nb, s));
        }
        let hs: Vec<f64> = (0..xs.len()).map(|_| r.uniform(-1.0, 1.0)).collect();
        let out = run_det(&xs, &ys, &hs, s, nb);
        for (k, &(a, b)) in on.iter().enumerate() {
            assert!(out.present[a * nb + b]);
            assert_eq!(out.values[a * nb + b], hs[30 + k]);
        }
    }

    #[test]
    fn degenerate_inputs() {
        let nb = 5;
        let none = |xs: &[f64], ys: &[f64]| {
            let hs = vec![1.0; xs.len()];
            let out = run_det(xs, ys, &hs, 0.5, nb);
            assert_eq!(out.tris, 0);
            assert!(out.present.iter().all(|&p| !p));
        };
        none(&[], &[]);
        none(&[0.0], &[0.0]);
        none(&[0.0, 1.0], &[0.0, 1.0]);
        none(&[0.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 0.0]);
        none(&[-1.0, 0.0, 1.0, 2.0, 0.5], &[-1.0, 0.0, 1.0, 2.0, 0.5]); // collinear
        none(&[0.0, 1.0, 0.0, 1.0], &[0.0, 1.0, 0.0, 1.0]); // 2 distinct
        none(&[f64::NAN, 0.0, 1.0, f64::INFINITY], &[0.0, 1.0, 0.0, 2.0]); // 2 finite
                                                                           // Non-finite spacing: triangulated, but no node.
        let out = run_det(
            &[-1.0, 1.0, 0.0],
            &[-1.0, -1.0, 1.0],
            &[1.0; 3],
            f64::NAN,
            nb,
        );
        assert_eq!(out.tris, 1);
        assert!(out.present.iter().all(|&p| !p));
        // Zero spacing: all nodes at the origin.
        let out = run_det(&[-1.0, 1.0, 0.0], &[-1.0, -1.0, 1.0], &[2.0; 3], 0.0, nb);
        assert!(out.present.iter().all(|&p| p));
        assert!(out.values.iter().all(|&v| (v - 2.0).abs() < 1e-15));
        // nb = 0.
        run_det(&[-1.0, 1.0, 0.0], &[-1.0, -1.0, 1.0], &[2.0; 3], 0.1, 0);
    }

    #[test]
    fn duplicates_keep_first() {
        let xs = [0.0, 1.0, 0.0, 1.0, 0.0, 0.3];
        let ys = [0.0, 0.0, 1.0, 0.0, 0.0, 0.3];
        let hs = [1.0, 2.0, 3.0, 99.0, -50.0, 7.0];
        let out = run_det(&xs, &ys, &hs, 0.5, 5);
        let mut li = LinearInterpolator::new();
        run(&mut li, &xs, &ys, &hs, 0.5, 5);
        check_delaunay(&li, &xs, &ys, &hs);
        assert_eq!(out.tris, 3);
        // Node (2, 2) is the origin = first sample; (4, 2) is (1, 0) = second sample.
        assert_eq!(out.values[2 * 5 + 2], 1.0);
        assert_eq!(out.values[4 * 5 + 2], 2.0);
        // Same as without the duplicates.
        let ref_out = run_det(
            &[0.0, 1.0, 0.0, 0.3],
            &[0.0, 0.0, 1.0, 0.3],
            &[1.0, 2.0, 3.0, 7.0],
            0.5,
            5,
        );
        assert_eq!(out.present, ref_out.present);
        assert_eq!(out.values, ref_out.values);
    }

    #[test]
    fn nan_samples_are_skipped() {
        let mut r = Rng(3);
        let n = 40;
        let mut xs: Vec<f64> = (0..n).map(|_| r.uniform(-1.0, 1.0)).collect();
        let mut ys: Vec<f64> = (0..n).map(|_| r.uniform(-1.0, 1.0)).collect();
        let mut hs: Vec<f64> = (0..n).map(|_| r.uniform(-1.0, 1.0)).collect();
        let clean = run_det(&xs, &ys, &hs, 0.2, 11);
        for (i, bad) in [(0usize, 0u8), (5, 1), (17, 2), (39, 0)] {
            let v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
            let at = i.min(xs.len());
            match bad {
                0 => {
                    xs.insert(at, v);
                    ys.insert(at, 0.0);
                    hs.insert(at, 0.0);
                }
                1 => {
                    xs.insert(at, 0.1);
                    ys.insert(at, v);
                    hs.insert(at, 0.0);
                }
                _ => {
                    xs.insert(at, 0.1);
                    ys.insert(at, 0.2);
                    hs.insert(at, v);
                }
            }
        }
        let dirty = run_det(&xs, &ys, &hs, 0.2, 11);
        assert_eq!(clean.tris, dirty.tris);
        assert_eq!(clean.present, dirty.present);
        assert_eq!(clean.values, dirty.values);
    }

    #[test]
    fn cocircular_sets() {
        // 12 lattice points exactly on the circle of radius 5, plus the centre, in
        // several orders.
        let mut ring = vec![(5.0, 0.0), (0.0, 5.0), (-5.0, 0.0), (0.0, -5.0)];
        for (a, b) in [(3.0, 4.0), (4.0, 3.0)] {
            for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
                ring.push((sx * a, sy * b));
            }
        }
        for with_centre in [false, true] {
            for rot in 0..ring.len() {
                let mut pts: Vec<(f64, f64)> =
                    ring[rot..].iter().chain(&ring[..rot]).copied().collect();
                if with_centre {
                    pts.insert(rot % 5, (0.0, 0.0));
                }
                let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
                let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
                let hs: Vec<f64> = pts.iter().map(|p| 0.5 * p.0 - 0.25 * p.1 + 1.0).collect();
                let out = run_det(&xs, &ys, &hs, 1.0, 11);
                let mut li = LinearInterpolator::new();
                run(&mut li, &xs, &ys, &hs, 1.0, 11);
                check_delaunay(&li, &xs, &ys, &hs);
                check_presence(&out, &xs, &ys, &hs, 1.0, 11);
                assert_eq!(out.tris, if with_centre { 12 } else { 10 });
                for a in 0..11 {
                    for b in 0..11 {
                        if out.present[a * 11 + b] {
                            let want = 0.5 * node(a, 11, 1.0) - 0.25 * node(b, 11, 1.0) + 1.0;
                            assert!((out.values[a * 11 + b] - want).abs() < 1e-13);
                        }
                    }
                }
            }
        }
        // Regular grid samples on the nodes themselves: exact everywhere in the hull.
        let nb = 9;
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for a in 1..8 {
            for b in 1..8 {
                xs.push(node(a, nb, 0.3));
                ys.push(node(b, nb, 0.3));
            }
        }
        let hs: Vec<f64> = (0..xs.len()).map(|i| (i * i % 17) as f64).collect();
        let out = run_det(&xs, &ys, &hs, 0.3, nb);
        let mut li = LinearInterpolator::new();
        run(&mut li, &xs, &ys, &hs, 0.3, nb);
        check_delaunay(&li, &xs, &ys, &hs);
        assert_eq!(out.tris, 2 * 49 - 2 - 24);
        for a in 0..nb {
            for b in 0..nb {
                let inside = (1..8).contains(&a) && (1..8).contains(&b);
                assert_eq!(out.present[a * nb + b], inside);
                if inside {
                    assert_eq!(out.values[a * nb + b], hs[(a - 1) * 7 + (b - 1)]);
                }
            }
        }
    }

    #[test]
    fn hull_boundary_nodes_are_present() {
        // Square hull whose edges pass through nodes; collinear samples on the edges.
        let xs = [-1.0, 1.0, 1.0, -1.0, 0.0, 1.0, 0.3];
        let ys = [-1.0, -1.0, 1.0, 1.0, -1.0, 0.2, 0.1];
        let hs = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let out = run_det(&xs, &ys, &hs, 0.5, 5);
        assert!(out.present.iter().all(|&p| p));
        let mut li = LinearInterpolator::new();
        run(&mut li, &xs, &ys, &hs, 0.5, 5);
        check_delaunay(&li, &xs, &ys, &hs);
    }

    /// `cargo test --release -- --ignored --nocapture timing`: best-of-rounds ns per call.
    #[test]
    #[ignore]
    fn timing() {
        let (nb, s, sets, rounds, reps) = (11, 0.1, 256, 20, 20);
        for n in [16, 40, 100] {
            let mut r = Rng(1);
            let mut f = || (0..n).map(|_| r.uniform(-0.55, 0.55)).collect::<Vec<_>>();
            let data: Vec<_> = (0..sets).map(|_| (f(), f(), f())).collect();
            let mut li = LinearInterpolator::new();
            let mut values = vec![0.0; nb * nb];
            let mut present = vec![false; nb * nb];
            let mut acc = 0.0;
            let mut best = f64::INFINITY;
            for _ in 0..rounds {
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    for (xs, ys, hs) in &data {
                        li.interpolate_block(xs, ys, hs, s, nb, &mut values, &mut present);
                        acc += values[60];
                    }
                }
                best = best.min(t.elapsed().as_nanos() as f64 / (reps * sets) as f64);
            }
            println!("interpolate_block n = {n:3}, nb = {nb}: {best:6.0} ns/call [{acc:.3}]");
        }
    }
}
