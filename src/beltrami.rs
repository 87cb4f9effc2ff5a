//! The patch-space Beltrami operator at the centre of a point's local grid
//! (paper Eqs. 3–7) and the per-point update (Eq. 11), for n channels.
//!
//! Every channel is one registered scan resampled onto the same block of grid
//! nodes around the point. The metric `G` pools the gradients of all channels
//! that take part (the *mean* over the gradient terms that exist, design
//! step 7), and every channel then evolves under that one metric. This module
//! is the only place where `G` is formed: see [`Metric::at_centre_stencil`].
//!
//! Heights are in world units; derivatives are taken in grid units (central
//! differences), so `β_eff = β / s` with `s` the node spacing makes `β`
//! dimensionless (`β_eff · I_x` is the surface slope).

/// The block of grid nodes the centre update reads: `(2w + 5)²` nodes with the
/// point at the centre node. Node `(a, b)` is stored at `a * nb + b`, `a`
/// along the frame's `u` axis and `b` along `v`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block {
    /// Half window `w` (window `W = 2w + 1`).
    pub w: usize,
    /// Nodes per side, `2w + 5`.
    pub nb: usize,
    /// Index of the centre node along each axis, `w + 2`.
    pub c: usize,
}

impl Block {
    /// The block for half window `w`.
    pub fn new(w: usize) -> Self {
        Block {
            w,
            nb: 2 * w + 5,
            c: w + 2,
        }
    }

    /// Number of nodes in the block.
    pub fn len(&self) -> usize {
        self.nb * self.nb
    }

    /// Always false: a block has at least 25 nodes.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Storage index of node `(a, b)`.
    #[inline]
    pub fn idx(&self, a: usize, b: usize) -> usize {
        a * self.nb + b
    }

    /// Storage index of the centre node.
    #[inline]
    pub fn centre(&self) -> usize {
        self.idx(self.c, self.c)
    }

    /// Whether the centre update reads node `(a, b)`: the plus-neighbours of the
    /// windows around the five stencil nodes (all but the block's corners).
    pub fn is_read(&self, a: usize, b: usize) -> bool {
        let (da, db) = (a.abs_diff(self.c), b.abs_diff(self.c));
        let w = self.w;
        (da <= w + 2 && db <= w) || (da <= w + 1 && db <= w + 1) || (da <= w && db <= w + 2)
    }

    /// [`Self::is_read`] for every node, in storage order.
    pub fn read_mask(&self) -> Vec<bool> {
        (0..self.nb)
            .flat_map(|a| (0..self.nb).map(move |b| (a, b)))
            .map(|(a, b)| self.is_read(a, b))
            .collect()
    }
}

/// One channel's heights on a [`Block`], with an explicit presence mask
/// (nodes outside the channel's samples are missing, never NaN).
#[derive(Debug, Clone, Copy)]
pub struct Channel<'a> {
    /// Heights, world units, indexed by [`Block::idx`].
    pub values: &'a [f64],
    /// Whether each node has a value.
    pub present: &'a [bool],
}

impl Channel<'_> {
    /// A channel takes part for this point when its 3×3 centre nodes are
    /// present (design step 5); the centre flux reads exactly those.
    pub fn takes_part(&self, block: &Block) -> bool {
        let c = block.c;
        (c - 1..=c + 1).all(|a| (c - 1..=c + 1).all(|b| self.present[block.idx(a, b)]))
    }

    #[inline]
    fn at(&self, block: &Block, a: usize, b: usize) -> f64 {
        self.values[block.idx(a, b)]
    }

    /// Central-difference gradient `(I_x, I_y)` at node `(a, b)`, grid units,
    /// when both neighbours along each axis are present.
    #[inline]
    fn gradient(&self, block: &Block, a: usize, b: usize) -> Option<(f64, f64)> {
        let p = |a: usize, b: usize| self.present[block.idx(a, b)];
        if p(a + 1, b) && p(a - 1, b) && p(a, b + 1) && p(a, b - 1) {
            let gx = 0.5 * (self.at(block, a + 1, b) - self.at(block, a - 1, b));
            let gy = 0.5 * (self.at(block, a, b + 1) - self.at(block, a, b - 1));
            Some((gx, gy))
        } else {
            None
        }
    }
}

/// The five nodes of the centre stencil, as offsets from the centre:
/// centre, +u, −u, +v, −v.
const STENCIL: [(isize, isize); 5] = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)];

/// The metric's `D = √g · G⁻¹` (entries 11, 12, 22) at the five stencil nodes,
/// and `√g` at the centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metric {
    /// `[D11, D12, D22]` at centre, +u, −u, +v, −v.
    pub d: [[f64; 3]; 5],
    /// `√g = √det G` at the centre node.
    pub sqrt_g: f64,
    /// Number of gradient terms the centre node's mean was taken over.
    pub terms_at_centre: usize,
}

impl Metric {
    /// Eqs. 3–4 with the mean over channels (design step 7): at each stencil
    /// node, `S_pq = (1/N) Σ_c Σ_window I_p^c I_q^c` over the `N` gradient
    /// terms that exist (both components defined) in the `W × W` window of the
    /// taking-part channels, and `G = I + β_eff² S`. A node with no gradient
    /// term gets the Euclidean metric `G = I`.
    ///
    /// Each node's gradient products are formed once and summed over the
    /// channels; the five windows then add up those sums. `scratch` is reused
    /// between calls (no allocation once grown).
    pub fn at_centre_stencil<'a, I>(
        channels: I,
        block: &Block,
        beta_eff: f64,
        scratch: &mut Vec<[f64; 4]>,
    ) -> Metric
    where
        I: IntoIterator<Item = Channel<'a>>,
    {
        let w = block.w;
        // Gradient nodes: offsets −(w+1)..=w+1 from the centre on both axes.
        let side = 2 * w + 3;
        scratch.clear();
        scratch.resize(side * side, [0.0; 4]);
        let base = block.c - (w + 1);
        for ch in channels {
            for i in 0..side {
                let a = base + i;
                // The windows cover |da| ≤ w + 1 with |db| ≤ w, or |da| ≤ w with |db| ≤ w + 1.
                let (j0, j1) = if i == 0 || i == side - 1 {
                    (1, side - 1)
                } else {
                    (0, side)
                };
                for j in j0..j1 {
                    if let Some((gx, gy)) = ch.gradient(block, a, base + j) {
                        let s = &mut scratch[i * side + j];
                        s[0] += gx * gx;
                        s[1] += gx * gy;
                        s[2] += gy * gy;
                        s[3] += 1.0;
                    }
                }
            }
        }
        let b2 = beta_eff * beta_eff;
        let mut d = [[1.0, 0.0, 1.0]; 5];
        let mut sqrt_g = 1.0;
        let mut terms_at_centre = 0;
        for (k, &(du, dv)) in STENCIL.iter().enumerate() {
            let mut sum = [0.0; 4];
            // Window rows and columns in gradient-node coordinates.
            let i0 = (1 + du) as usize;
            let j0 = (1 + dv) as usize;
            for i in i0..i0 + 2 * w + 1 {
                for s in &scratch[i * side + j0..i * side + j0 + 2 * w + 1] {
                    sum[0] += s[0];
                    sum[1] += s[1];
                    sum[2] += s[2];
                    sum[3] += s[3];
                }
            }
            let n = sum[3];
            let (g11, g12, g22) = if n > 0.0 {
                let inv = 1.0 / n;
                (
                    1.0 + b2 * sum[0] * inv,
                    b2 * sum[1] * inv,
                    1.0 + b2 * sum[2] * inv,
                )
            } else {
                (1.0, 0.0, 1.0)
            };
            let g = g11 * g22 - g12 * g12;
            let sg = g.sqrt();
            // D = √g G⁻¹ = (1/√g) [[G22, −G12], [−G12, G11]].
            d[k] = [g22 / sg, -g12 / sg, g11 / sg];
            if k == 0 {
                sqrt_g = sg;
                terms_at_centre = n as usize;
            }
        }
        Metric {
            d,
            sqrt_g,
            terms_at_centre,
        }
    }

    /// Laplace–Beltrami of one taking-part channel at the centre node
    /// (Eqs. 6–7), in flux form with `D` averaged onto half nodes:
    /// `Δ_g I = [F_u(+½) − F_u(−½) + F_v(+½) − F_v(−½)] / √g`.
    /// With `β = 0` this is the 5-point Laplacian. World units.
    pub fn laplace_beltrami(&self, ch: &Channel<'_>, block: &Block) -> f64 {
        let c = block.c;
        let i = |a: usize, b: usize| ch.at(block, a, b);
        // Gradient components on the 3×3 centre nodes.
        let iy = |a: usize| 0.5 * (i(a, c + 1) - i(a, c - 1));
        let ix = |b: usize| 0.5 * (i(c + 1, b) - i(c - 1, b));
        let avg = |k: usize, e: usize| 0.5 * (self.d[0][e] + self.d[k][e]);
        let f_up = avg(1, 0) * (i(c + 1, c) - i(c, c)) + avg(1, 1) * 0.5 * (iy(c) + iy(c + 1));
        let f_um = avg(2, 0) * (i(c, c) - i(c - 1, c)) + avg(2, 1) * 0.5 * (iy(c - 1) + iy(c));
        let f_vp = avg(3, 1) * 0.5 * (ix(c) + ix(c + 1)) + avg(3, 2) * (i(c, c + 1) - i(c, c));
        let f_vm = avg(4, 1) * 0.5 * (ix(c - 1) + ix(c)) + avg(4, 2) * (i(c, c) - i(c, c - 1));
        (f_up - f_um + f_vp - f_vm) / self.sqrt_g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(block: &Block, f: impl Fn(f64, f64) -> f64) -> (Vec<f64>, Vec<bool>) {
        let mut v = vec![0.0; block.len()];
        for a in 0..block.nb {
            for b in 0..block.nb {
                v[block.idx(a, b)] = f(a as f64 - block.c as f64, b as f64 - block.c as f64);
            }
        }
        (v, vec![true; block.len()])
    }

    #[test]
    fn beta_zero_is_five_point_laplacian() {
        let block = Block::new(3);
        let (v, p) = fill(&block, |x, y| (0.3 * x).sin() + 0.1 * y * y + 0.05 * x * y);
        let ch = Channel {
            values: &v,
            present: &p,
        };
        let m = Metric::at_centre_stencil([ch], &block, 0.0, &mut Vec::new());
        let c = block.c;
        let lap = v[block.idx(c + 1, c)]
            + v[block.idx(c - 1, c)]
            + v[block.idx(c, c + 1)]
            + v[block.idx(c, c - 1)]
            - 4.0 * v[block.centre()];
        assert!((m.laplace_beltrami(&ch, &block) - lap).abs() < 1e-14);
    }

    #[test]
    fn plane_has_zero_flow_for_any_beta() {
        let block = Block::new(3);
        let (v, p) = fill(&block, |x, y| 0.7 * x - 0.2 * y + 0.1);
        let ch = Channel {
            values: &v,
            present: &p,
        };
        for beta in [0.0, 1.0, 10.0] {
            let m = Metric::at_centre_stencil([ch], &block, beta, &mut Vec::new());
            assert!(m.laplace_beltrami(&ch, &block).abs() < 1e-13);
        }
    }

    #[test]
    fn identical_channels_give_the_metric_of_one() {
        let block = Block::new(3);
        let (v, p) = fill(&block, |x, y| (0.4 * x).cos() * (0.2 * y).sin());
        let ch = Channel {
            values: &v,
            present: &p,
        };
        let one = Metric::at_centre_stencil([ch], &block, 3.0, &mut Vec::new());
        let four = Metric::at_centre_stencil([ch, ch, ch, ch], &block, 3.0, &mut Vec::new());
        for k in 0..5 {
            for e in 0..3 {
                assert!((one.d[k][e] - four.d[k][e]).abs() < 1e-14);
            }
        }
        assert!((one.sqrt_g - four.sqrt_g).abs() < 1e-14);
        assert_eq!(four.terms_at_centre, 4 * one.terms_at_centre);
    }

    #[test]
    fn metric_is_the_papers_with_one_channel() {
        // One channel, full coverage: G = I + β_eff² · mean of gradient products.
        let block = Block::new(1);
        let (v, p) = fill(&block, |x, y| 0.5 * x + 0.25 * y);
        let ch = Channel {
            values: &v,
            present: &p,
        };
        let m = Metric::at_centre_stencil([ch], &block, 2.0, &mut Vec::new());
        let (g11, g12, g22) = (1.0 + 4.0 * 0.25, 4.0 * 0.125, 1.0 + 4.0 * 0.0625);
        let g: f64 = g11 * g22 - g12 * g12;
        assert!((m.sqrt_g - g.sqrt()).abs() < 1e-14);
        assert!((m.d[0][0] - g22 / g.sqrt()).abs() < 1e-14);
        assert!((m.d[0][1] + g12 / g.sqrt()).abs() < 1e-14);
        assert_eq!(m.terms_at_centre, 9);
    }

    #[test]
    fn missing_nodes_are_left_out_of_the_mean() {
        let block = Block::new(3);
        let (v, mut p) = fill(&block, |x, _| 0.5 * x);
        // Remove everything left of the centre column −1: gradients still exist
        // at the centre stencil, fewer terms.
        for a in 0..block.c - 1 {
            for b in 0..block.nb {
                p[block.idx(a, b)] = false;
            }
        }
        let ch = Channel {
            values: &v,
            present: &p,
        };
        assert!(ch.takes_part(&block));
        let m = Metric::at_centre_stencil([ch], &block, 2.0, &mut Vec::new());
        // A constant slope: the mean is the same whatever the count.
        let g: f64 = 1.0 + 4.0 * 0.25;
        assert!((m.sqrt_g - g.sqrt()).abs() < 1e-14);
        assert!(m.terms_at_centre < 49);
        p[block.idx(block.c - 1, block.c)] = false;
        let ch = Channel {
            values: &v,
            present: &p,
        };
        assert!(!ch.takes_part(&block));
    }

    #[test]
    fn large_beta_slows_the_flow_across_a_step() {
        // A smoothed step across u: the edge indicator 1/√g slows diffusion.
        let block = Block::new(3);
        let (v, p) = fill(&block, |x, _| 0.5 * (1.0 + (2.0 * (x + 0.5)).tanh()));
        let ch = Channel {
            values: &v,
            present: &p,
        };
        let lap0 = Metric::at_centre_stencil([ch], &block, 0.0, &mut Vec::new())
            .laplace_beltrami(&ch, &block);
        let lap10 = Metric::at_centre_stencil([ch], &block, 10.0, &mut Vec::new())
            .laplace_beltrami(&ch, &block);
        assert!(lap0.abs() > 1e-3);
        assert!(lap10.abs() < 0.25 * lap0.abs(), "{lap10} vs {lap0}");
    }

    /// The definition, term by term: 5 stencil nodes × channels × window.
    fn reference(channels: &[Channel<'_>], block: &Block, beta_eff: f64) -> Metric {
        let w = block.w as isize;
        let c = block.c as isize;
        let b2 = beta_eff * beta_eff;
        let mut d = [[1.0, 0.0, 1.0]; 5];
        let (mut sqrt_g, mut terms_at_centre) = (1.0, 0);
        for (k, &(du, dv)) in STENCIL.iter().enumerate() {
            let (mut sxx, mut sxy, mut syy, mut n) = (0.0, 0.0, 0.0, 0usize);
            for ch in channels {
                for i in -w..=w {
                    for j in -w..=w {
                        let (a, b) = ((c + du + i) as usize, (c + dv + j) as usize);
                        if let Some((gx, gy)) = ch.gradient(block, a, b) {
                            sxx += gx * gx;
                            sxy += gx * gy;
                            syy += gy * gy;
                            n += 1;
                        }
                    }
                }
            }
            let (g11, g12, g22) = if n > 0 {
                let inv = 1.0 / n as f64;
                (1.0 + b2 * sxx * inv, b2 * sxy * inv, 1.0 + b2 * syy * inv)
            } else {
                (1.0, 0.0, 1.0)
            };
            let sg = (g11 * g22 - g12 * g12).sqrt();
            d[k] = [g22 / sg, -g12 / sg, g11 / sg];
            if k == 0 {
                sqrt_g = sg;
                terms_at_centre = n;
            }
        }
        Metric {
            d,
            sqrt_g,
            terms_at_centre,
        }
    }

    #[test]
    fn box_sums_match_the_definition() {
        let mut rng = crate::synthetic::Rng::new(9);
        let mut scratch = Vec::new();
        for w in [0, 1, 3, 5] {
            let block = Block::new(w);
            for _ in 0..50 {
                let grids: Vec<(Vec<f64>, Vec<bool>)> = (0..1 + (rng.next_u64() % 5) as usize)
                    .map(|_| {
                        let v = (0..block.len()).map(|_| 0.1 * rng.normal()).collect();
                        let p = (0..block.len()).map(|_| rng.uniform() < 0.85).collect();
                        (v, p)
                    })
                    .collect();
                let chans: Vec<Channel> = grids
                    .iter()
                    .map(|(v, p)| Channel {
                        values: v,
                        present: p,
                    })
                    .collect();
                let beta = 4.0 * rng.uniform();
                let fast =
                    Metric::at_centre_stencil(chans.iter().copied(), &block, beta, &mut scratch);
                let slow = reference(&chans, &block, beta);
                assert_eq!(fast.terms_at_centre, slow.terms_at_centre);
                assert!((fast.sqrt_g - slow.sqrt_g).abs() < 1e-13 * slow.sqrt_g);
                for k in 0..5 {
                    for e in 0..3 {
                        assert!(
                            (fast.d[k][e] - slow.d[k][e]).abs() < 1e-13,
                            "w {w} k {k} e {e}"
                        );
                    }
                }
            }
        }
    }
}
