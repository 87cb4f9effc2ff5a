//! The tapered halo of a tile (`docs/algorithm.md`, "Tiles"): a halo row only has to be
//! right for as many steps of the computation as its state needs to reach the interior,
//! so each step computes only the rows still needed.
//!
//! Steps are numbered 1..=S as [`Flow::halo`](super::iterate::Flow) counts them (the slab
//! step, each pass's update, each filter step). A row's **hop depth** `d` is 0 in the
//! interior and otherwise its breadth-first distance from it along the lists a step reads
//! (the union lists and the thin-parts list together). Step `s` computes the rows with
//! `d ≤ S − s`; a row so computed reads only rows with `d ≤ S − s + 1`, which step `s − 1`
//! computed, and points outside the tile, which hold their input in the tapered and in the
//! untapered run alike. So every row computed at step `s` gets the untapered tile's value,
//! and the interior (`d = 0`, computed at every step) the untapered tile's results.

use std::collections::VecDeque;

use crate::neighborhood::NeighborLists;

/// A row no step needs.
const UNREACHED: u32 = u32::MAX;

/// Which rows each step of a tile's computation computes.
#[derive(Debug, Clone)]
pub(crate) struct Taper {
    /// Per row, its hop depth (at most `steps − 1`, else [`UNREACHED`]).
    depth: Vec<u32>,
    /// S, the steps of the computation.
    steps: usize,
}

impl Taper {
    /// The depths of the tile rows `rows` (global index, scan) from the rows marked in
    /// `interior`, along `lists` and `wide` (by row; entries are global indices, those of
    /// no row are fixed input), for a computation of `steps` steps. `points`: the job's
    /// points (one more than the largest global index).
    pub(crate) fn new(
        rows: &[(u32, u16)],
        points: usize,
        lists: &NeighborLists,
        wide: Option<&NeighborLists>,
        interior: &[bool],
        steps: usize,
    ) -> Taper {
        let mut row_of = vec![UNREACHED; points];
        for (t, &(g, _)) in rows.iter().enumerate() {
            row_of[g as usize] = t as u32;
        }
        let mut depth = vec![UNREACHED; rows.len()];
        let mut queue = VecDeque::new();
        for (t, _) in interior.iter().enumerate().filter(|(_, &i)| i) {
            depth[t] = 0;
            queue.push_back(t);
        }
        // A row at depth S − 1 is computed at the first step only, which reads the input.
        let deepest = steps.saturating_sub(1) as u32;
        while let Some(t) = queue.pop_front() {
            let d = depth[t];
            if d >= deepest {
                continue;
            }
            let near = lists.union(t).iter();
            for &j in near.chain(wide.map_or(&[][..], |w| w.union(t))) {
                let r = row_of[j as usize];
                if r != UNREACHED && depth[r as usize] == UNREACHED {
                    depth[r as usize] = d + 1;
                    queue.push_back(r as usize);
                }
            }
        }
        Taper { depth, steps }
    }

    /// The rows step `step` (1-based) computes, ascending.
    pub(crate) fn rows(&self, step: usize) -> Vec<u32> {
        let left = self.steps.saturating_sub(step) as u32;
        (0..self.depth.len() as u32)
            .filter(|&t| self.depth[t as usize] <= left)
            .collect()
    }

    /// The steps it was made for.
    pub(crate) fn steps(&self) -> usize {
        self.steps
    }
}

/// Per tile, the rows the steps computed (`done`) and would have computed untapered
/// (`full`), for the passes' updates (with the slab step) and the face-normal filter.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Updates {
    /// Rows updated by the passes and the slab step.
    pub points: u64,
    /// The same without the taper: every row at each of those steps.
    pub points_full: u64,
    /// Rows the face-normal filter's steps computed.
    pub filter: u64,
    /// The same without the taper.
    pub filter_full: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A path 0 – 1 – … – 9 (each point lists itself and its two neighbours), rows the
    /// points 2..=9, interior the row of point 5.
    #[test]
    fn depths_are_hops_from_the_interior_and_steps_keep_the_needed_rows() {
        let mut lists = NeighborLists::new(1);
        let rows: Vec<(u32, u16)> = (2..10).map(|g| (g, 0)).collect();
        for &(g, _) in &rows {
            let near: Vec<u32> = (g.saturating_sub(1)..=(g + 1).min(9)).collect();
            lists.push_point([&near[..]]);
        }
        let interior: Vec<bool> = rows.iter().map(|&(g, _)| g == 5).collect();
        let taper = Taper::new(&rows, 10, &lists, None, &interior, 4);
        // Points 2..=9 are 3 2 1 0 1 2 3 4 hops away; 4 is beyond S − 1 = 3.
        assert_eq!(taper.depth, [3, 2, 1, 0, 1, 2, 3, UNREACHED]);
        assert_eq!(taper.rows(1), [0, 1, 2, 3, 4, 5, 6]);
        assert_eq!(taper.rows(3), [2, 3, 4]);
        assert_eq!(taper.rows(4), [3]);
        // The thin-parts list reaches further: point 9 from point 7.
        let mut wide = NeighborLists::new(1);
        for &(g, _) in &rows {
            let near: Vec<u32> = (g.saturating_sub(2)..=(g + 2).min(9)).collect();
            wide.push_point([&near[..]]);
        }
        let taper = Taper::new(&rows, 10, &lists, Some(&wide), &interior, 4);
        assert_eq!(taper.depth, [2, 1, 1, 0, 1, 1, 2, 2]);
    }
}
