//! The `k` nearest of many points at once, for twicing's wide neighbourhoods (`k` up to
//! 576), by a uniform grid of cells.
//!
//! A k-d tree's `k`-nearest query keeps its candidates in a binary heap, and at `k` in the
//! hundreds the heap is most of the cost (kiddo 6.3, the CAD set's 51 k results, k = 576:
//! 3.5 s against 1.7 s here, one thread, `docs/performance.md` "Session 21"). Here each
//! query gathers the points of the cells around its own, ring by ring, until the ring's
//! guaranteed radius holds `k` of them, then selects and sorts: exact, and in one fixed
//! order — by squared distance, then index — whatever the thread count or the tree.
//! A query that would need more than [`MAX_RINGS`] rings (an isolated point) asks the tree.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use crate::neighborhood::ScanIndex;

/// Rings of cells a query gathers before it asks the tree instead: `(2m + 1)³` cells at
/// ring `m`, so an isolated point far from the rest would otherwise visit many empty ones.
pub const MAX_RINGS: i64 = 3;

/// The cell size as a share of the sampled median `k`-th neighbour distance: two rings
/// then usually hold the `k` nearest (ring `m` guarantees every point within `m` cells).
const CELL_SHARE: f64 = 0.5;

/// Points sampled for the median `k`-th neighbour distance that sizes the cells.
const SAMPLES: usize = 256;

/// A multiplicative hash of the cell keys (the standard library's SipHash costs more than
/// the distances a cell's lookup saves).
#[derive(Default)]
struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    // A key's length prefix (`Hash` for arrays hashes them as slices).
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }

    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }

    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

type CellMap = HashMap<[i64; 3], (u32, u32), BuildHasherDefault<CellHasher>>;

/// The points of a set bucketed into cubes of one size, with the tree to fall back on.
pub struct Nearest<'a> {
    points: &'a [[f64; 3]],
    index: &'a ScanIndex,
    origin: [f64; 3],
    size: f64,
    cells: CellMap,
    /// Point indices, cell by cell; `cells` gives each cell's range.
    items: Vec<u32>,
}

impl<'a> Nearest<'a> {
    /// Buckets `points` (all finite; `index` is a tree over the same points) for queries
    /// of about `k` neighbours.
    pub fn new(points: &'a [[f64; 3]], index: &'a ScanIndex, k: usize) -> Self {
        let mut origin = [f64::INFINITY; 3];
        for p in points {
            for a in 0..3 {
                origin[a] = origin[a].min(p[a]);
            }
        }
        let step = (points.len() / SAMPLES).max(1);
        let mut reach: Vec<f64> = (0..points.len())
            .step_by(step)
            .map(|i| index.kth_distance(&points[i], k))
            .collect();
        reach.sort_unstable_by(f64::total_cmp);
        let median = reach.get(reach.len() / 2).copied().unwrap_or(0.0);
        // Any positive size gives the same answers; a set of coincident points has none.
        let size = if median > 0.0 && median.is_finite() {
            CELL_SHARE * median
        } else {
            1.0
        };
        let mut keyed: Vec<([i64; 3], u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (cell_of(&origin, size, p), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cells = CellMap::default();
        let mut start = 0;
        while start < keyed.len() {
            let key = keyed[start].0;
            let end = start + keyed[start..].iter().take_while(|e| e.0 == key).count();
            cells.insert(key, (start as u32, end as u32));
            start = end;
        }
        Nearest {
            points,
            index,
            origin,
            size,
            cells,
            items: keyed.into_iter().map(|(_, i)| i).collect(),
        }
    }

    /// The `k` nearest points of `q` (fewer when the set is smaller), as (index, squared
    /// distance) appended to `out`, ordered by squared distance and then index; `scratch`
    /// is reused between calls.
    pub fn nearest(
        &self,
        q: &[f64; 3],
        k: usize,
        scratch: &mut Vec<(u64, u32)>,
        out: &mut Vec<(u32, f64)>,
    ) {
        let k = k.min(self.points.len());
        if k == 0 {
            return;
        }
        scratch.clear();
        if !self.gather(q, k, scratch) {
            // The tree's `k`-th distance, then every point as near (the tree's order of
            // equally near points is its own).
            let reach = self.index.kth_distance(q, k) * (1.0 + 1e-9);
            let mut found = Vec::new();
            self.index.within(q, reach, &mut found);
            scratch.clear();
            scratch.extend(
                found
                    .iter()
                    .map(|&j| (distance2(q, &self.points[j as usize]).to_bits(), j)),
            );
        }
        // Squared distances are never negative, so their bits order as the values do.
        let k = k.min(scratch.len());
        if k < scratch.len() {
            scratch.select_nth_unstable(k - 1);
            scratch.truncate(k);
        }
        scratch.sort_unstable();
        out.extend(scratch.iter().map(|&(d, j)| (j, f64::from_bits(d))));
    }

    /// Every point in the rings of cells around `q` up to the first ring whose guaranteed
    /// radius holds `k` of them, less those beyond that radius; false where that takes
    /// more than [`MAX_RINGS`] rings.
    fn gather(&self, q: &[f64; 3], k: usize, scratch: &mut Vec<(u64, u32)>) -> bool {
        let centre = cell_of(&self.origin, self.size, q);
        // Ring m covers every point within m cells plus q's distance to its cell's faces
        // (less a millionth of a cell for the rounding of the cell keys).
        let mut face = f64::INFINITY;
        for a in 0..3 {
            let lo = self.origin[a] + centre[a] as f64 * self.size;
            face = face.min(q[a] - lo).min(lo + self.size - q[a]);
        }
        let face = face.max(0.0);
        for m in 0..=MAX_RINGS {
            for dx in -m..=m {
                for dy in -m..=m {
                    let on_ring = dx.abs() == m || dy.abs() == m;
                    let mut dz = -m;
                    while dz <= m {
                        let cell = [centre[0] + dx, centre[1] + dy, centre[2] + dz];
                        if let Some(&(s, e)) = self.cells.get(&cell) {
                            for &j in &self.items[s as usize..e as usize] {
                                let d = distance2(q, &self.points[j as usize]);
                                scratch.push((d.to_bits(), j));
                            }
                        }
                        // Inside the ring only its two z faces are new.
                        dz += if on_ring || dz == m { 1 } else { 2 * m };
                    }
                }
            }
            let reach = (m as f64 * self.size + face - 1e-6 * self.size).max(0.0);
            let limit = (reach * reach).to_bits();
            let inside = scratch.iter().filter(|e| e.0 <= limit).count();
            if inside >= k || scratch.len() == self.points.len() {
                if inside >= k {
                    scratch.retain(|e| e.0 <= limit);
                }
                return true;
            }
        }
        false
    }
}

fn cell_of(origin: &[f64; 3], size: f64, p: &[f64; 3]) -> [i64; 3] {
    [0, 1, 2].map(|a| ((p[a] - origin[a]) / size).floor() as i64)
}

/// The squared distance twicing's tie rule uses too.
pub fn distance2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: every point by squared distance, then index.
    fn brute(points: &[[f64; 3]], q: &[f64; 3], k: usize) -> Vec<(u32, f64)> {
        let mut all: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(j, p)| (distance2(q, p).to_bits(), j as u32))
            .collect();
        all.sort_unstable();
        all.truncate(k);
        all.into_iter()
            .map(|(d, j)| (j, f64::from_bits(d)))
            .collect()
    }

    /// A wavy sheet with a denser patch, a far cluster and an isolated point.
    fn cloud() -> Vec<[f64; 3]> {
        let mut pts = Vec::new();
        let mut s = 12345u64;
        let mut rand = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..3000 {
            let (x, y) = (rand(), rand());
            pts.push([x, y, 0.1 * (6.0 * x).sin()]);
        }
        for _ in 0..1000 {
            let (x, y) = (0.2 * rand(), 0.2 * rand());
            pts.push([x, y, 0.1 * (6.0 * x).sin()]);
        }
        for _ in 0..50 {
            pts.push([5.0 + 0.01 * rand(), 5.0, 5.0 + 0.01 * rand()]);
        }
        pts.push([-40.0, 3.0, 7.0]);
        // Exact ties: a grid's points at equal distances.
        for i in 0..10 {
            for j in 0..10 {
                pts.push([2.0 + 0.1 * i as f64, 2.0 + 0.1 * j as f64, 0.0]);
            }
        }
        pts
    }

    #[test]
    fn every_query_gives_the_brute_force_answer() {
        let pts = cloud();
        let index = ScanIndex::build(&pts).unwrap();
        for k in [1, 7, 64, 300] {
            let near = Nearest::new(&pts, &index, k);
            let (mut scratch, mut out) = (Vec::new(), Vec::new());
            for (i, q) in pts.iter().enumerate() {
                out.clear();
                near.nearest(q, k, &mut scratch, &mut out);
                assert_eq!(out, brute(&pts, q, k), "point {i}, k {k}");
            }
        }
    }

    #[test]
    fn more_than_the_set_gives_the_whole_set_and_coincident_points_work() {
        let pts = vec![[1.0, 2.0, 3.0]; 20];
        let index = ScanIndex::build(&pts).unwrap();
        let near = Nearest::new(&pts, &index, 50);
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        near.nearest(&pts[3], 50, &mut scratch, &mut out);
        let order: Vec<u32> = out.iter().map(|e| e.0).collect();
        assert_eq!(order, (0..20).collect::<Vec<u32>>());
        assert!(out.iter().all(|e| e.1 == 0.0));
    }
}
