//! Nearest-neighbour search (kiddo), the neighbourhood scales of Eqs. 8–9,
//! and the fixed per-point, per-scan neighbour lists.
//!
//! This is the only module that names kiddo. kiddo's squared-Euclidean metric
//! takes and returns *squared* distances; the functions here take and return
//! plain distances (`radius`, `dist`) and square internally (`*_sq`).

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// A k-d tree over one scan's world-frame points. Points must be finite
/// (kiddo accepts NaN silently and then answers wrongly); scans are filtered
/// when loaded.
pub struct ScanIndex {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl std::fmt::Debug for ScanIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScanIndex").field("len", &self.len).finish()
    }
}

/// Why an index could not be built.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    /// The scan has no points.
    #[error("cannot index an empty scan")]
    Empty,
    /// A point is NaN or infinite.
    #[error("point {0} is not finite")]
    NonFinite(usize),
    /// kiddo refused the construction.
    #[error("k-d tree construction failed: {0}")]
    Construction(String),
}

impl ScanIndex {
    /// Builds the tree. Every point must be finite.
    pub fn build(points: &[[f64; 3]]) -> Result<Self, IndexError> {
        if points.is_empty() {
            return Err(IndexError::Empty);
        }
        if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(IndexError::NonFinite(i));
        }
        if points.len() > u32::MAX as usize {
            return Err(IndexError::Construction("more than 2^32 points".into()));
        }
        let tree = ImmutableKdTree::new_from_slice(points)
            .map_err(|e| IndexError::Construction(format!("{e:?}")))?;
        Ok(ScanIndex {
            tree,
            len: points.len(),
        })
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when the index holds no points (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Distance to the `k`-th nearest point (the query point itself counts
    /// when it is in the scan), or the farthest one when the scan is smaller.
    pub fn kth_distance(&self, q: &[f64; 3], k: usize) -> f64 {
        let k = NonZeroUsize::new(k.min(self.len)).unwrap_or(NonZeroUsize::MIN);
        let found = self
            .tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute();
        found.last().map_or(0.0, |r| r.distance.sqrt())
    }

    /// Appends to `out` the scan-local indices of the `k` nearest points
    /// within `radius` (inclusive), nearest first; ties keep kiddo's order,
    /// which is deterministic for a given tree.
    pub fn nearest_within(&self, q: &[f64; 3], k: usize, radius: f64, out: &mut Vec<u32>) {
        let Some(k) = NonZeroUsize::new(k) else {
            return;
        };
        let radius_sq = radius * radius;
        let found = self
            .tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .within(radius_sq)
            .execute();
        out.extend(found.iter().map(|r| r.item));
    }

    /// Appends to `out` the indices of every point within `radius` (inclusive), in no
    /// particular order.
    pub fn within(&self, q: &[f64; 3], radius: f64, out: &mut Vec<u32>) {
        let found = self
            .tree
            .query(q)
            .within::<SquaredEuclidean<f64>>(radius * radius)
            .unsorted()
            .execute();
        out.extend(found.iter().map(|r| r.item));
    }

    /// The `k` nearest points (indices and squared distances), nearest first.
    pub fn nearest(&self, q: &[f64; 3], k: usize, out: &mut Vec<(u32, f64)>) {
        let Some(k) = NonZeroUsize::new(k.min(self.len)) else {
            return;
        };
        let found = self
            .tree
            .query(q)
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute();
        out.extend(found.iter().map(|r| (r.item, r.distance)));
    }
}

/// The derived neighbourhood scales of one job (Eqs. 8–9).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scales {
    /// Mean distance to the `k_min`-th nearest neighbour within the same scan, over all points.
    pub r_kmin: f64,
    /// The same mean per scan.
    pub r_kmin_per_scan: Vec<f64>,
    /// `R = max(radius_sigmas · σ, r_kmin)` (Eq. 8), world units.
    pub radius: f64,
    /// `k_c = ceil(k_min · R² / r_kmin(c)²)` clamped to `[k_min, k_max]` (Eq. 9).
    pub k_per_scan: Vec<usize>,
}

impl Scales {
    /// Eqs. 8–9 from per-scan sums of `k_min`-th neighbour distances.
    /// `sums[c]` and `counts[c]` are the sum and count of those distances in scan c.
    pub fn from_kth_distances(
        sums: &[f64],
        counts: &[usize],
        sigma: f64,
        k_min: usize,
        k_max: usize,
        radius_sigmas: f64,
    ) -> Scales {
        let total: f64 = sums.iter().sum();
        let n: usize = counts.iter().sum();
        let r_kmin = total / n.max(1) as f64;
        let r_kmin_per_scan: Vec<f64> = sums
            .iter()
            .zip(counts)
            .map(|(s, &c)| s / c.max(1) as f64)
            .collect();
        let radius = (radius_sigmas * sigma).max(r_kmin);
        let k_per_scan = r_kmin_per_scan
            .iter()
            .map(|&r| {
                if r > 0.0 {
                    let k = (k_min as f64 * radius * radius / (r * r)).ceil();
                    (k.min(k_max as f64) as usize).clamp(k_min, k_max)
                } else {
                    k_max
                }
            })
            .collect();
        Scales {
            r_kmin,
            r_kmin_per_scan,
            radius,
            k_per_scan,
        }
    }
}

/// Fixed neighbour lists: for target point `t` and scan `c`, the global
/// indices of `N_t^c`, stored compactly: all indices in one array, point by point and scan
/// by scan within a point, with one `u64` start per point and one `u16` count per point
/// and scan (a list holds at most `k_max` ≤ 4096 entries). That is `8 + 2·scans` bytes of
/// bookkeeping per point instead of `8·scans` for one offset per list.
#[derive(Debug, Clone)]
pub struct NeighborLists {
    scans: usize,
    /// Per target point, the position of its first entry; one more at the end.
    starts: Vec<u64>,
    /// Per target point and scan, the list's length.
    counts: Vec<u16>,
    indices: Vec<u32>,
}

impl NeighborLists {
    /// Empty lists for `scans` channels.
    pub fn new(scans: usize) -> Self {
        NeighborLists {
            scans,
            starts: vec![0],
            counts: Vec::new(),
            indices: Vec::new(),
        }
    }

    /// Appends the lists of the next target point, one per scan, in scan order.
    ///
    /// # Panics
    /// If the number of lists is not the number of scans, or a list has more than 65,535
    /// entries (the pipeline's lists hold at most `k_max` ≤ 4096).
    pub fn push_point<'a>(&mut self, per_scan: impl IntoIterator<Item = &'a [u32]>) {
        let before = self.counts.len();
        for list in per_scan {
            self.indices.extend_from_slice(list);
            self.counts
                .push(u16::try_from(list.len()).expect("a neighbour list of at most 65,535"));
        }
        assert_eq!(self.counts.len() - before, self.scans, "one list per scan");
        self.starts.push(self.indices.len() as u64);
    }

    /// Appends another set of lists (for concatenating per-chunk results in order).
    pub fn append(&mut self, other: &NeighborLists) {
        let base = *self.starts.last().unwrap_or(&0);
        self.indices.extend_from_slice(&other.indices);
        self.counts.extend_from_slice(&other.counts);
        self.starts
            .extend(other.starts.iter().skip(1).map(|o| o + base));
    }

    /// `N_t^c` as global point indices.
    #[inline]
    pub fn get(&self, t: usize, c: usize) -> &[u32] {
        let k = t * self.scans;
        let skip: usize = self.counts[k..k + c].iter().map(|&n| n as usize).sum();
        let from = self.starts[t] as usize + skip;
        &self.indices[from..from + self.counts[k + c] as usize]
    }

    /// `N_t^c` for every scan `c` in order.
    #[inline]
    pub fn per_scan(&self, t: usize) -> impl Iterator<Item = &[u32]> {
        let mut rest = self.union(t);
        self.counts[t * self.scans..(t + 1) * self.scans]
            .iter()
            .map(move |&n| {
                let (list, tail) = rest.split_at(n as usize);
                rest = tail;
                list
            })
    }

    /// All of `t`'s lists concatenated in scan order.
    #[inline]
    pub fn union(&self, t: usize) -> &[u32] {
        &self.indices[self.starts[t] as usize..self.starts[t + 1] as usize]
    }

    /// Number of target points stored.
    pub fn points(&self) -> usize {
        self.starts.len() - 1
    }

    /// Total number of stored neighbour entries.
    pub fn entries(&self) -> usize {
        self.indices.len()
    }

    /// Bytes held by the lists.
    pub fn bytes(&self) -> usize {
        self.starts.len() * 8 + self.counts.len() * 2 + self.indices.len() * 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n).map(|_| [next(), next(), next()]).collect()
    }

    #[test]
    fn nearest_within_matches_brute_force() {
        let pts = cloud(500, 7);
        let index = ScanIndex::build(&pts).unwrap();
        let q = [0.4, 0.5, 0.6];
        let (k, r) = (12, 0.2);
        let mut got = Vec::new();
        index.nearest_within(&q, k, r, &mut got);
        let d2 = |p: &[f64; 3]| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>();
        let mut brute: Vec<(f64, u32)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| (d2(p), i as u32))
            .filter(|(d, _)| *d <= r * r)
            .collect();
        brute.sort_by(|a, b| a.0.total_cmp(&b.0));
        brute.truncate(k);
        assert_eq!(got, brute.iter().map(|b| b.1).collect::<Vec<_>>());
        let kth = index.kth_distance(&q, 5);
        let mut all: Vec<f64> = pts.iter().map(d2).collect();
        all.sort_by(f64::total_cmp);
        assert!((kth - all[4].sqrt()).abs() < 1e-12);
    }

    #[test]
    fn nan_and_empty_are_refused() {
        assert!(matches!(ScanIndex::build(&[]), Err(IndexError::Empty)));
        assert!(matches!(
            ScanIndex::build(&[[0.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0]]),
            Err(IndexError::NonFinite(1))
        ));
    }

    #[test]
    fn scales_follow_eqs_8_and_9() {
        let s = Scales::from_kth_distances(&[10.0, 40.0], &[10, 20], 0.5, 16, 96, 5.0);
        assert!((s.r_kmin - 50.0 / 30.0).abs() < 1e-12);
        assert_eq!(s.radius, 2.5);
        // scan 0: r = 1 -> ceil(16 * 6.25) = 100 -> clamped 96; scan 1: r = 2 -> ceil(25) = 25.
        assert_eq!(s.k_per_scan, vec![96, 25]);
        let s = Scales::from_kth_distances(&[10.0], &[10], 0.01, 16, 96, 5.0);
        assert_eq!(s.radius, 1.0);
        assert_eq!(s.k_per_scan, vec![16]);
    }

    #[test]
    fn lists_round_trip() {
        let mut a = NeighborLists::new(2);
        a.push_point([&[1u32, 2][..], &[3][..]]);
        let mut b = NeighborLists::new(2);
        b.push_point([&[][..], &[4u32, 5, 6][..]]);
        a.append(&b);
        assert_eq!(a.points(), 2);
        assert_eq!(a.get(0, 0), &[1, 2]);
        assert_eq!(a.get(0, 1), &[3]);
        assert_eq!(a.get(1, 0), &[] as &[u32]);
        assert_eq!(a.get(1, 1), &[4, 5, 6]);
        assert_eq!(a.union(1), &[4, 5, 6]);
        assert_eq!(a.entries(), 6);
        assert_eq!(a.bytes(), 3 * 8 + 4 * 2 + 6 * 4);
    }

    #[test]
    fn per_scan_union_and_get_agree() {
        // Three scans, lists of varied lengths (empty ones included), in two chunks.
        let mut chunks = [NeighborLists::new(3), NeighborLists::new(3)];
        let mut expect: Vec<[Vec<u32>; 3]> = Vec::new();
        let mut next = 0u32;
        for t in 0..7usize {
            let lens = [(t * 5) % 4, (t * 3) % 5, (t + 2) % 3];
            let lists: [Vec<u32>; 3] = lens.map(|n| {
                let v: Vec<u32> = (next..next + n as u32).collect();
                next += n as u32;
                v
            });
            chunks[t / 4].push_point(lists.iter().map(|v| v.as_slice()));
            expect.push(lists);
        }
        let [mut all, rest] = chunks;
        all.append(&rest);
        assert_eq!(all.points(), 7);
        for (t, lists) in expect.iter().enumerate() {
            let per: Vec<&[u32]> = all.per_scan(t).collect();
            assert_eq!(per.len(), 3);
            let mut union = Vec::new();
            for c in 0..3 {
                assert_eq!(all.get(t, c), lists[c].as_slice());
                assert_eq!(per[c], lists[c].as_slice());
                union.extend_from_slice(&lists[c]);
            }
            assert_eq!(all.union(t), union.as_slice());
        }
    }
}
