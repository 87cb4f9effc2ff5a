//! Tiled jobs (`tiles: { size: LENGTH }`): the job's target points cut into cubes of edge
//! `size` on a grid from the job's local origin, each cube run as its own flow over its
//! **interior** (the target points whose position as given falls in the cube) and a
//! **halo** (the other target points whose flow start position lies within the halo
//! width of the cube, [`crate::pipeline::Halo`]), with every global quantity taken from
//! one planning pass over the whole job ([`crate::pipeline::plan`]). Only the interior's
//! results are kept, so the outputs are the untiled job's, byte for byte
//! (`docs/algorithm.md`, "Tiles").
//!
//! This module holds the geometry: which tile a point belongs to ([`layout`]) and which
//! points a tile's halo takes ([`StartBuckets::tile_rows`]).

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;

use crate::pipeline::Halo;

/// A tile's place on the grid: `floor(p / size)` per axis.
pub type Cell = [i64; 3];

/// The cell of the position `p` (the job's local frame).
pub fn cell_of(p: &[f64; 3], size: f64) -> Cell {
    p.map(|v| (v / size).floor() as i64)
}

/// Euclidean distance from `p` to the cube of `cell` (0 inside).
pub fn box_distance(p: &[f64; 3], cell: Cell, size: f64) -> f64 {
    let mut d2 = 0.0;
    for k in 0..3 {
        let lo = cell[k] as f64 * size;
        let hi = (cell[k] + 1) as f64 * size;
        let gap = (lo - p[k]).max(p[k] - hi).max(0.0);
        d2 += gap * gap;
    }
    d2.sqrt()
}

/// The tiles of a job: per occupied cell (ascending), its interior rows (ascending).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Layout {
    /// Occupied cells, ascending.
    pub cells: Vec<Cell>,
    /// Per cell, the target rows whose position as given falls in it, ascending.
    pub interior: Vec<Vec<u32>>,
}

impl Layout {
    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }
}

/// Cuts the target rows at `input` (their positions as given, local frame) into tiles.
pub fn layout(input: &[[f64; 3]], size: f64) -> Layout {
    let mut map: BTreeMap<Cell, Vec<u32>> = BTreeMap::new();
    for (t, p) in input.iter().enumerate() {
        map.entry(cell_of(p, size)).or_default().push(t as u32);
    }
    let (cells, interior) = map.into_iter().unzip();
    Layout { cells, interior }
}

/// The target rows bucketed by the cell of their flow start position, to find halos
/// without visiting every point per tile.
#[derive(Debug, Clone)]
pub struct StartBuckets {
    size: f64,
    buckets: HashMap<Cell, Vec<u32>>,
}

impl StartBuckets {
    /// Buckets rows `0..rows` by `start(row)` on the grid of `size`.
    pub fn new(rows: usize, size: f64, start: impl Fn(usize) -> [f64; 3]) -> Self {
        let mut buckets: HashMap<Cell, Vec<u32>> = HashMap::new();
        for t in 0..rows {
            buckets
                .entry(cell_of(&start(t), size))
                .or_default()
                .push(t as u32);
        }
        StartBuckets { size, buckets }
    }

    /// The rows a tile runs: its `interior` and every other row whose start position lies
    /// within `width` of the tile's cube, ascending, each with whether it is interior.
    pub fn tile_rows(
        &self,
        cell: Cell,
        interior: &[u32],
        width: f64,
        start: impl Fn(usize) -> [f64; 3],
    ) -> (Vec<u32>, Vec<bool>) {
        let mut rows: Vec<u32> = interior.to_vec();
        // A bucket's points may sit a rounding outside its cube: a cell's margin more.
        let reach = width + self.size;
        for (b, members) in &self.buckets {
            let gap2: f64 = (0..3)
                .map(|k| {
                    let cells = (b[k] - cell[k]).abs() - 1;
                    let g = (cells.max(0) as f64) * self.size;
                    g * g
                })
                .sum();
            if gap2.sqrt() > reach {
                continue;
            }
            rows.extend(
                members
                    .iter()
                    .filter(|&&t| box_distance(&start(t as usize), cell, self.size) <= width),
            );
        }
        rows.sort_unstable();
        rows.dedup();
        let mut mask = vec![false; rows.len()];
        let mut k = 0;
        for (i, &t) in rows.iter().enumerate() {
            if k < interior.len() && interior[k] == t {
                mask[i] = true;
                k += 1;
            }
        }
        (rows, mask)
    }
}

/// What the run report says about one tile.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TileReport {
    /// Its index among the job's tiles (ascending cells).
    pub index: usize,
    /// Its cell.
    pub cell: Cell,
    /// Interior target points (its results).
    pub interior: usize,
    /// Halo target points (run, results dropped).
    pub halo: usize,
    /// Seconds: its neighbour lists and flow.
    pub seconds: f64,
    /// Its memory estimated before it started, on top of the planning pass's
    /// ([`crate::resources::tile_bytes`]).
    pub estimated_bytes: u64,
    /// The process's peak resident memory when it had finished (Linux; monotone over a
    /// run, so a tile's own peak where a process runs one tile).
    pub peak_rss_bytes: Option<u64>,
}

/// What the run report says about a tiled job.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TilesReport {
    /// The cube edge, world units.
    pub size: f64,
    /// The halo every tile took.
    pub halo: Halo,
    /// Seconds of the planning pass (reading excluded).
    pub plan_s: f64,
    /// The tiles run, ascending.
    pub tiles: Vec<TileReport>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_floors_from_the_origin() {
        assert_eq!(cell_of(&[0.0, 0.49, -0.01], 0.5), [0, 0, -1]);
        assert_eq!(cell_of(&[1.0, -1.0, 2.3], 0.5), [2, -2, 4]);
        assert_eq!(box_distance(&[0.25, 0.25, 0.25], [0, 0, 0], 0.5), 0.0);
        assert!((box_distance(&[-0.3, 0.25, 0.9], [0, 0, 0], 0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn every_row_is_in_exactly_one_interior() {
        let input: Vec<[f64; 3]> = (0..1000)
            .map(|i| {
                let x = i as f64 * 0.013;
                [x.sin() * 2.0, (x * 1.7).cos() * 1.5, x % 1.1 - 0.5]
            })
            .collect();
        let l = layout(&input, 0.4);
        let mut seen = vec![0; input.len()];
        for (cell, rows) in l.cells.iter().zip(&l.interior) {
            assert!(rows.windows(2).all(|w| w[0] < w[1]));
            for &t in rows {
                assert_eq!(cell_of(&input[t as usize], 0.4), *cell);
                seen[t as usize] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n == 1));
        assert!(l.cells.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn halos_take_exactly_the_rows_within_the_width() {
        // A line of points 1/64 apart on x (exact in binary); tile [0, 1) with a 1/4 halo.
        let pts: Vec<[f64; 3]> = (-64..128).map(|i| [i as f64 / 64.0, 0.0, 0.0]).collect();
        let l = layout(&pts, 1.0);
        let buckets = StartBuckets::new(pts.len(), 1.0, |t| pts[t]);
        let k = l.cells.iter().position(|c| *c == [0, 0, 0]).unwrap();
        let (rows, mask) = buckets.tile_rows(l.cells[k], &l.interior[k], 0.25, |t| pts[t]);
        let xs: Vec<f64> = rows.iter().map(|&t| pts[t as usize][0]).collect();
        assert!(xs.iter().all(|&x| (-0.25..=1.25).contains(&x)));
        assert_eq!(rows.len(), 16 + 64 + 17);
        assert_eq!(mask.iter().filter(|&&m| m).count(), 64);
        for (&t, &m) in rows.iter().zip(&mask) {
            let x = pts[t as usize][0];
            assert_eq!(m, cell_of(&pts[t as usize], 1.0) == [0, 0, 0], "x = {x}");
        }
        // A halo wider than the line takes all of it.
        let (all, _) = buckets.tile_rows(l.cells[k], &l.interior[k], 10.0, |t| pts[t]);
        assert_eq!(all.len(), pts.len());
    }
}
