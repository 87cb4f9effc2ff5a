//! Typed, validated algorithm parameters.
//!
//! These structs are what the algorithm code receives. They are built once,
//! from the YAML config (`io::config`) or from CLI flags, and checked there
//! with [`Params::problems`]; code after that trusts them. Units and defaults
//! are documented per field; `docs/config.md` is the user-facing glossary.

use serde::Serialize;

/// Noise level σ of the input, in world units (Eq. 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseSigma {
    /// Given by the user, in world units (> 0).
    Given(f64),
    /// Estimated per job from residuals to local PCA planes (`noise` module).
    Auto,
}

/// Neighbourhood sizes (paper §III-A, Eqs. 8–9).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NeighborParams {
    /// Minimum neighbours per neighbourhood; `r_kmin` is the mean distance to
    /// the `k_min`-th nearest neighbour (the point itself counted). ≥ 3. Default 16.
    pub k_min: usize,
    /// Upper bound on the neighbours taken from one scan (Eq. 9 clamp). ≥ k_min. Default 96.
    pub k_max: usize,
    /// `R = max(radius_sigmas · σ, r_kmin)` (Eq. 8). > 0. Default 5.
    pub radius_sigmas: f64,
    /// Whether a point's fits and resampling leave out the far side of a thin part
    /// (`flow::sheet`). Default `auto`.
    pub thin_parts: ThinParts,
    /// With thin parts separated, whether a single unstructured cloud's slabs too thin to
    /// split (2–3.5 σ thick) go onto their faces before the flow (`flow::slab`). Default
    /// `false`: on the built-in thin shapes at 2 % it is the difference between worse and
    /// better than the noisy input, but on independently made CAD parts it cost P2M more
    /// often than it gained (`docs/algorithm.md`, "Slabs too thin to split").
    pub slabs: bool,
    /// A smaller radius per point where the surface has relief finer than R
    /// (`flow::scale`). Default `auto`.
    pub adaptive_radius: AdaptiveRadius,
    /// Where the adaptive radius shrinks a point's fits, each sample's weight in every
    /// channel's quadric fit is `exp(−(ρ / (relief_kernel · R))²)`, ρ its distance from the
    /// point in the tangent plane (`quadric::centre_height_weighted`). In [0, 1]; 0 leaves
    /// the fits unweighted. Default 0.6.
    pub relief_kernel: f64,
}

/// A per-point radius (`neighbors.adaptive_radius`, `flow::scale`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AdaptiveRadius {
    /// Where the neighbours' normals spread by more than 15°, each iteration a point's fits
    /// use the largest of 0.5 R … R at which a quadric agrees with the smaller radii's.
    On,
    /// Every point's fits use R.
    Off,
    /// `on` for registered scan sets, `off` for a single unstructured cloud.
    Auto,
}

/// Neighbours on the far side of a thin part (a wall, a plate thinner than 2R).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ThinParts {
    /// Split each point's neighbours into its own sheet and a far one where they form two
    /// parallel sheets along the plane of a neighbourhood of radius 2R (found by a
    /// two-component fit of width σ), and leave the far one out.
    Separate,
    /// Every neighbour within R takes part (the paper's method).
    Off,
    /// `separate` for a single unstructured cloud (one scan without a plausible sensor
    /// position, `DenoiseReport::unstructured`), `off` for registered scan sets, whose
    /// other scans already reach both sides.
    Auto,
}

/// The crease snap (`normals.crease_snap`, `flow::crease`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CreaseSnap {
    /// A point moved past a crease goes to the nearest point of its two faces' planes.
    On,
    /// No snap.
    Off,
    /// `on` for registered scan sets, `off` for a single unstructured cloud: there, at 2–3 %
    /// noise, stray normals make false faces (P2M 5–10 % worse on the bunny, CAD part and
    /// chair rows of `docs/results.md`).
    Auto,
}

/// The sharpened normals of the crease test (`normals.crease_sharpen`,
/// `flow::face_normals`): a normals-only pass on the input before the first iteration, and
/// the compared normals filtered after each pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CreaseSharpen {
    /// Both, wherever the crease test is on.
    On,
    /// Neither: the first iteration runs without the test, and it compares the robust
    /// normals as they are (the method before session 12).
    Off,
    /// `on` for registered scan sets, `off` for a single unstructured cloud: there it cost
    /// the torus at 2 % 12 % and the plate at 1 % 13 % in P2M (`docs/results.md`).
    Auto,
}

/// How scattered heights are resampled onto the local grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Piecewise-linear on the 2D Delaunay triangulation (Matlab `griddata`); the reference.
    Linear,
    /// Normalised Gaussian splat with a bandwidth tied to the sample spacing.
    Splat,
}

/// Which triangulation the `linear` resampling interpolates on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Triangulation {
    /// Each scan's own: the 2D Delaunay triangulation of its points in its sensor's image
    /// plane, made once per job (`grid::scan_mesh`); a point's channel falls back to
    /// `point` where those triangles do not cover its centre stencil.
    Scan,
    /// A fresh 2D Delaunay triangulation of each channel's neighbours in the point's
    /// tangent frame, at every point and iteration (the reference).
    Point,
    /// `scan` for registered scan sets, `point` for a single unstructured cloud (it has no
    /// image plane).
    Auto,
}

/// The local height-map grid (paper §III-B, design step 3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GridParams {
    /// Nodes per side `M` over `[−R, R]`. Odd, ≥ window + 4. Default 21.
    pub size: usize,
    /// Patch window `W = 2w + 1` of Eq. 1. Odd, ≥ 1, ≤ size − 4. Default 7.
    pub window: usize,
    /// Resampling method. Default `linear`.
    pub interpolation: Interpolation,
    /// The triangulation of `linear`. Default `auto`.
    pub triangulation: Triangulation,
}

impl GridParams {
    /// Half window `w`.
    pub fn half_window(&self) -> usize {
        self.window / 2
    }
    /// Index of the centre node, `m = (M − 1) / 2`.
    pub fn centre(&self) -> usize {
        (self.size - 1) / 2
    }
    /// Half width, in nodes, of the block the centre update reads: `w + 2`.
    pub fn block_half(&self) -> usize {
        self.half_window() + 2
    }
}

/// How a point's displacement is formed from the channels (design step 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateMode {
    /// The paper's: only the own scan's height evolves; other scans act through the metric.
    Own,
    /// Weighted mean over the taking-part channels of (centre height + dt·Δ_g I).
    Consensus,
}

/// Where the other scans' centre heights come from in `consensus` mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ConsensusHeights {
    /// A guarded local quadric least-squares fit of the scan's samples within R.
    Quadric,
    /// The resampled (interpolated) grid value at the centre node.
    Interpolated,
}

/// The own scan's centre height `H_own` in `consensus` mode with quadric heights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OwnHeight {
    /// The point itself (`H_own = 0`): only the other scans' fits pull it.
    Point,
    /// The same guarded quadric fit as the other scans, of the own scan's samples (the
    /// point among them); the point itself when the fit is refused.
    Quadric,
}

/// The direction a point moves in (Eq. 11 moves along the normal).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MoveDirection {
    /// Along the frame normal, as in the paper.
    Normal,
    /// Along the line of sight from the point's sensor (the pose's translation), by the
    /// amount that changes its height by δ: range scanners err in depth, so the true
    /// sample lies on that line. Falls back to the normal at grazing angles
    /// (|cos| < 0.3 between the line of sight and the normal).
    LineOfSight,
    /// `line_of_sight` for each scan that looks like one view from its pose's translation
    /// (that point lies outside the scan's bounding box and the scan passes the noise
    /// estimator's single-view test, `noise::single_view`), `normal` for the others (merged
    /// clouds, scans in an object frame such as the Stanford bunny's).
    Auto,
}

/// The flow itself (Eqs. 3–7, 11).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FlowParams {
    /// Dimensionless edge weight β of Eq. 3 (`β_eff = β / s`). ≥ 0. Default 6.
    pub beta: f64,
    /// Time step in grid units. In (0, 0.25]. Default 0.25.
    pub dt: f64,
    /// Number of Jacobi iterations (the smoothing strength). Default 10.
    pub iterations: usize,
    /// Update mode. Default `consensus`.
    pub update: UpdateMode,
    /// Other scans' centre heights in `consensus`. Default `quadric`.
    pub consensus_heights: ConsensusHeights,
    /// The own scan's centre height with quadric heights. Default `quadric`.
    pub own_height: OwnHeight,
    /// Fidelity weight λ ≥ 0 of the data term `−λ(I − I⁰)`. Default 0.3.
    pub fidelity: f64,
    /// Stop early when `max |δ| < tol · σ`. ≥ 0; 0 never stops early. Default 0.
    pub tol: f64,
    /// The share of its update each point makes in the last of two or more iterations.
    /// Default `auto`.
    pub last_step: LastStep,
    /// Direction of each point's move. Default `auto`.
    pub direction: MoveDirection,
    /// Relief given back after the last iteration ([`crate::flow::twicing`]). Default `auto`.
    pub twicing: Twicing,
}

/// Whether the relief the flow smoothed away is given back after the last iteration
/// (`flow.twicing`, `docs/algorithm.md` "Twicing").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Twicing {
    /// The stages of [`crate::flow::twicing::STAGES`].
    On,
    /// The flow's result as it is.
    Off,
    /// `on` where every scan is denoised and the scans agree within twice their noise (the
    /// measured disagreement ≤ 2 σ). `off` where they disagree more, whose residuals hold
    /// each scan's own error (the real bunny: 3 σ; a first version took its mean distance
    /// to the mesh from 0.359 to 0.436 of the noisy input's); where only some scans are
    /// denoised, whose residuals hold the pull towards the others that twicing would undo;
    /// and for a single unstructured cloud (not measured).
    Auto,
}

impl Twicing {
    /// Whether a job twices, given whether its input is a single unstructured cloud,
    /// whether every scan is a target, and its disagreement ÷ σ.
    pub fn resolve(self, unstructured: bool, every_scan: bool, disagreement_sigmas: f64) -> bool {
        match self {
            Twicing::On => true,
            Twicing::Off => false,
            Twicing::Auto => !unstructured && every_scan && disagreement_sigmas <= 2.0,
        }
    }
}

/// The share of its update each point makes in the last of two or more iterations
/// (`flow.last_step`, `docs/algorithm.md` "The last step").
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LastStep {
    /// Given, in (0, 1].
    Given(f64),
    /// 0.5 for scans (registered sets, and single range scans whose pose places a sensor):
    /// the synchronous updates end in a two-pass oscillation whose midpoint lies nearer the
    /// surface. 1 for a single unstructured cloud, where halving the last step leaves noise
    /// (P2M 1–4 % worse at 0.5–1 %, `docs/results.md` "Session 19").
    Auto,
}

impl LastStep {
    /// The share for a job, given whether its input is a single unstructured cloud.
    pub fn resolve(self, unstructured: bool) -> f64 {
        match self {
            LastStep::Given(s) => s,
            LastStep::Auto if unstructured => 1.0,
            LastStep::Auto => 0.5,
        }
    }
}

/// Normal estimation (paper §III-B, §III-D).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalMethod {
    /// Eigenvector of the smallest eigenvalue of the neighbourhood covariance.
    Pca,
    /// Fleishman et al. 2005 forward search (seeded per point).
    Robust,
}

/// Normal estimation parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NormalParams {
    /// Estimator. Default `robust` (measured: docs/results.md, "Normals: PCA vs robust").
    pub method: NormalMethod,
    /// Job seed for randomised estimators; each point derives its own from it. Default 0.
    pub seed: u64,
    /// `robust`: random candidate planes per point. 1 to 1000. Default 8.
    pub subsets: usize,
    /// `robust`: points per candidate plane, the point itself included (3 = exact plane). 3 to 32. Default 3.
    pub subset_size: usize,
    /// `robust`: inlier threshold in robust standard deviations (1.4826 · median residual),
    /// never below σ. In [1, 10]. Default 2.5.
    pub threshold: f64,
    /// `robust`: resample only the robust plane's inliers onto the grid (edge-aware:
    /// samples across a crease do not pull the point over it). Default true.
    pub inliers_only: bool,
    /// Degrees: a neighbour whose normal (the last iteration's) is more than this from the
    /// point's lies on another face of a crease and is left out of every channel's fit and
    /// resampling (a bilateral weight on normals, 0 or 1). In (0, 90]; 90 leaves none out.
    /// Default 40 (`docs/algorithm.md`, "Near sharp edges").
    pub crease_angle: f64,
    /// With the crease test on: where the neighbours it leaves out form a second face, a
    /// moved point that lands nearer the other face or past the edge line goes to the
    /// nearest point of the two faces' planes (`flow::crease`). Default `auto`.
    pub crease_snap: CreaseSnap,
    /// Whether the crease test gets a normals pass before the first iteration and
    /// sharpened normals ([`CreaseSharpen`]). Default `auto`.
    pub crease_sharpen: CreaseSharpen,
    /// Steps of each point's mode seeking over its neighbours' robust normals, the first
    /// stage of the filter that sharpens the normals the crease test compares
    /// (`flow::face_normals`): a rounded corner's normals go back to their faces. 0 to
    /// 100; 0 skips it. Default 20.
    pub crease_filter_rounds: usize,
    /// Rounds of the same filter over the whole cloud after the mode seeking. 0 to 100;
    /// 0 skips them (with `crease_filter_rounds: 0`, the crease test compares the robust
    /// normals as they are). Default 5: more round off curved surfaces.
    pub crease_filter_smooth: usize,
    /// Degrees: the filter's scale; a neighbour's normal this far from the point's weighs
    /// e⁻¹ (CGAL's `sharpness_angle`). In (0, 90). Default 20.
    pub crease_filter_angle: f64,
}

impl NormalParams {
    /// The crease test's normal filter.
    pub fn face_filter(&self) -> crate::flow::face_normals::FaceFilter {
        crate::flow::face_normals::FaceFilter {
            rounds: self.crease_filter_rounds,
            smooth: self.crease_filter_smooth,
            angle: self.crease_filter_angle,
        }
    }

    /// The robust estimator's parameters.
    pub fn robust(&self) -> crate::normals::RobustParams {
        crate::normals::RobustParams {
            subsets: self.subsets,
            subset_size: self.subset_size,
            threshold: self.threshold,
        }
    }
}

/// How the scans' centre heights are averaged in `consensus` mode with quadric heights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionMode {
    /// Each height is refused beyond 3σ of the point, the rest averaged (the first
    /// discretisation): scans that disagree by more than their noise stay apart.
    Guarded,
    /// A weighted M-estimate (Tukey's biweight from the weighted median) of all scans'
    /// heights, on the scale `max(σ, disagreement)`: scans that disagree as much as scans
    /// of this set usually do are averaged, a scan far off the others is refused.
    Robust,
}

/// The scale of the disagreement between scans (world units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DisagreementScale {
    /// Measured once per job before the flow: the median over ordered scan pairs of the
    /// median distance from one scan's points to the other's local plane, where they overlap.
    Auto,
    /// Given, world units (≥ 0).
    Given(f64),
}

/// Fusion of the scans' heights (`consensus` with quadric heights).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FusionParams {
    /// Default `robust`.
    pub mode: FusionMode,
    /// Default `auto`.
    pub scale: DisagreementScale,
    /// `robust`: Tukey cutoff in units of the scale; a height further than this from the
    /// estimate gets weight 0. In [1, 20]. Default 4.685 (95 % efficiency at a normal law).
    pub cutoff: f64,
    /// Weigh each scan's height by the cosine between its viewing direction and the
    /// point's normal (VRIP's incidence weight). Default `false`.
    pub incidence: bool,
}

/// Refinement of the scans against each other before the flow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RegistrationMode {
    /// The poses as given.
    Off,
    /// A small rigid motion per scan (rotation and translation), estimated from all
    /// overlaps at once by robust point-to-plane least squares, averaging to zero.
    Rigid,
    /// A smooth depth-bias field per scan (Legendre polynomials of degree ≤ 2 in the
    /// scan's image coordinates, along its viewing direction), estimated the same way.
    Warp,
    /// Both at once.
    RigidWarp,
    /// `rigid` and `warp` both, and the one that lowers the median overlap distance more
    /// (of those applied); neither when neither is applied.
    Auto,
}

/// What to do with points whose coordinates are NaN or infinite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NonFinitePolicy {
    /// Refuse the scan with an error that gives the count (default).
    Fail,
    /// Drop them with a warning in the report; they are absent from the outputs.
    Drop,
}

/// Every parameter of one job.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Params {
    /// Noise level σ. Default `auto`.
    pub noise_sigma: NoiseSigma,
    /// Neighbourhood sizes.
    pub neighbors: NeighborParams,
    /// Local grid.
    pub grid: GridParams,
    /// Flow.
    pub flow: FlowParams,
    /// Normals.
    pub normals: NormalParams,
    /// Non-finite input coordinates. Default `fail`.
    pub non_finite: NonFinitePolicy,
    /// Fusion of the scans' heights.
    pub fusion: FusionParams,
    /// Refinement of the scans against each other. Default `auto`.
    pub registration: RegistrationMode,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            noise_sigma: NoiseSigma::Auto,
            neighbors: NeighborParams {
                k_min: 16,
                k_max: 96,
                radius_sigmas: 5.0,
                thin_parts: ThinParts::Auto,
                slabs: false,
                adaptive_radius: AdaptiveRadius::Auto,
                relief_kernel: 0.6,
            },
            grid: GridParams {
                size: 21,
                window: 7,
                interpolation: Interpolation::Linear,
                triangulation: Triangulation::Auto,
            },
            flow: FlowParams {
                beta: 6.0,
                dt: 0.25,
                iterations: 10,
                update: UpdateMode::Consensus,
                consensus_heights: ConsensusHeights::Quadric,
                own_height: OwnHeight::Quadric,
                fidelity: 0.3,
                tol: 0.0,
                last_step: LastStep::Auto,
                twicing: Twicing::Auto,
                direction: MoveDirection::Auto,
            },
            normals: NormalParams {
                method: NormalMethod::Robust,
                seed: 0,
                subsets: 8,
                subset_size: 3,
                threshold: 2.5,
                inliers_only: true,
                crease_angle: 40.0,
                crease_snap: CreaseSnap::Auto,
                crease_sharpen: CreaseSharpen::Auto,
                crease_filter_rounds: 20,
                crease_filter_smooth: 5,
                crease_filter_angle: 20.0,
            },
            non_finite: NonFinitePolicy::Fail,
            fusion: FusionParams {
                mode: FusionMode::Robust,
                scale: DisagreementScale::Auto,
                cutoff: 4.685,
                incidence: false,
            },
            registration: RegistrationMode::Auto,
        }
    }
}

/// One rule a parameter value breaks: the dotted field path and what was expected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamProblem {
    /// Dotted path such as `grid.window`.
    pub field: &'static str,
    /// What the value must be.
    pub expected: String,
}

impl Params {
    /// All rules the values break (empty when valid). The config loader maps
    /// each field path to its line and column.
    pub fn problems(&self) -> Vec<ParamProblem> {
        let mut out = Vec::new();
        let mut bad =
            |field: &'static str, expected: String| out.push(ParamProblem { field, expected });
        if let NoiseSigma::Given(s) = self.noise_sigma {
            if !(s.is_finite() && s > 0.0) {
                bad(
                    "noise_sigma",
                    format!("a positive number of world units or `auto`, got {s}"),
                );
            }
        }
        let n = &self.neighbors;
        if n.k_min < 3 {
            bad("neighbors.k_min", format!("at least 3, got {}", n.k_min));
        }
        if n.k_max < n.k_min {
            bad(
                "neighbors.k_max",
                format!("at least k_min ({}), got {}", n.k_min, n.k_max),
            );
        }
        if n.k_max > 4096 {
            bad("neighbors.k_max", format!("at most 4096, got {}", n.k_max));
        }
        if !(n.relief_kernel.is_finite() && (0.0..=1.0).contains(&n.relief_kernel)) {
            bad(
                "neighbors.relief_kernel",
                format!("in [0, 1] (0: unweighted fits), got {}", n.relief_kernel),
            );
        }
        if !(n.radius_sigmas.is_finite() && n.radius_sigmas > 0.0) {
            bad(
                "neighbors.radius_sigmas",
                format!("a positive number, got {}", n.radius_sigmas),
            );
        }
        let g = &self.grid;
        if g.size.is_multiple_of(2) || g.size < 5 || g.size > 201 {
            bad(
                "grid.size",
                format!("an odd number from 5 to 201, got {}", g.size),
            );
        }
        if g.window.is_multiple_of(2) || g.window == 0 {
            bad(
                "grid.window",
                format!("an odd number ≥ 1, got {}", g.window),
            );
        } else if g.window + 4 > g.size {
            bad(
                "grid.window",
                format!(
                    "at most grid.size − 4 = {} (the update reads w + 2 nodes around the centre), got {}",
                    g.size.saturating_sub(4),
                    g.window
                ),
            );
        }
        let nm = &self.normals;
        if nm.subsets == 0 || nm.subsets > 1000 {
            bad(
                "normals.subsets",
                format!("from 1 to 1000, got {}", nm.subsets),
            );
        }
        if nm.subset_size < 3 || nm.subset_size > 32 {
            bad(
                "normals.subset_size",
                format!("from 3 to 32, got {}", nm.subset_size),
            );
        }
        if !(nm.threshold.is_finite() && (1.0..=10.0).contains(&nm.threshold)) {
            bad(
                "normals.threshold",
                format!("in [1, 10], got {}", nm.threshold),
            );
        }
        if !(nm.crease_angle > 0.0 && nm.crease_angle <= 90.0) {
            bad(
                "normals.crease_angle",
                format!("degrees in (0, 90], got {}", nm.crease_angle),
            );
        }
        if nm.crease_filter_rounds > 100 {
            bad(
                "normals.crease_filter_rounds",
                format!("0 to 100, got {}", nm.crease_filter_rounds),
            );
        }
        if nm.crease_filter_smooth > 100 {
            bad(
                "normals.crease_filter_smooth",
                format!("0 to 100, got {}", nm.crease_filter_smooth),
            );
        }
        if !(nm.crease_filter_angle > 0.0 && nm.crease_filter_angle < 90.0) {
            bad(
                "normals.crease_filter_angle",
                format!("degrees in (0, 90), got {}", nm.crease_filter_angle),
            );
        }
        if let DisagreementScale::Given(d) = self.fusion.scale {
            if !(d.is_finite() && d >= 0.0) {
                bad(
                    "fusion.scale",
                    format!("a number ≥ 0 of world units or `auto`, got {d}"),
                );
            }
        }
        let c = self.fusion.cutoff;
        if !(c.is_finite() && (1.0..=20.0).contains(&c)) {
            bad("fusion.cutoff", format!("in [1, 20], got {c}"));
        }
        let f = &self.flow;
        if !(f.beta.is_finite() && f.beta >= 0.0) {
            bad("flow.beta", format!("a number ≥ 0, got {}", f.beta));
        }
        if !(f.dt.is_finite() && f.dt > 0.0 && f.dt <= 0.25) {
            bad(
                "flow.dt",
                format!(
                    "in (0, 0.25] (the explicit scheme's stability bound), got {}",
                    f.dt
                ),
            );
        }
        if f.iterations > 100_000 {
            bad(
                "flow.iterations",
                format!("at most 100000, got {}", f.iterations),
            );
        }
        if !(f.fidelity.is_finite() && f.fidelity >= 0.0) {
            bad("flow.fidelity", format!("a number ≥ 0, got {}", f.fidelity));
        }
        if f.fidelity.is_finite() && f.dt.is_finite() && f.fidelity * f.dt > 1.0 {
            bad(
                "flow.fidelity",
                format!(
                    "at most 1 / dt = {} (the data term overshoots beyond it), got {}",
                    1.0 / f.dt,
                    f.fidelity
                ),
            );
        }
        if !(f.tol.is_finite() && f.tol >= 0.0) {
            bad("flow.tol", format!("a number ≥ 0, got {}", f.tol));
        }
        if let LastStep::Given(s) = f.last_step {
            if !(s.is_finite() && s > 0.0 && s <= 1.0) {
                bad(
                    "flow.last_step",
                    format!("a number in (0, 1] or `auto`, got {s}"),
                );
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn twicing_auto_needs_every_scan_agreeing_scans_and_no_unstructured_cloud() {
        assert!(Twicing::Auto.resolve(false, true, 0.4));
        assert!(Twicing::Auto.resolve(false, true, 2.0));
        assert!(
            !Twicing::Auto.resolve(false, true, 2.1),
            "the real bunny's 3 σ"
        );
        assert!(
            !Twicing::Auto.resolve(false, false, 0.4),
            "a subset of the scans"
        );
        assert!(
            !Twicing::Auto.resolve(true, true, 0.0),
            "one unstructured cloud"
        );
        assert!(Twicing::On.resolve(true, false, 9.0));
        assert!(!Twicing::Off.resolve(false, true, 0.0));
    }

    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert!(Params::default().problems().is_empty());
    }

    #[test]
    fn each_rule_fires() {
        let mut p = Params::default();
        p.grid.size = 20;
        p.grid.window = 21;
        p.flow.dt = 0.3;
        p.neighbors.k_min = 2;
        p.noise_sigma = NoiseSigma::Given(-1.0);
        p.flow.fidelity = -0.1;
        p.flow.last_step = LastStep::Given(0.0);
        let fields: Vec<_> = p.problems().iter().map(|p| p.field).collect();
        for f in [
            "grid.size",
            "grid.window",
            "flow.dt",
            "neighbors.k_min",
            "noise_sigma",
            "flow.fidelity",
            "flow.last_step",
        ] {
            assert!(fields.contains(&f), "{f} not reported: {fields:?}");
        }
        for bad in [-0.5, 1.5, f64::NAN] {
            let mut p = Params::default();
            p.flow.last_step = LastStep::Given(bad);
            let fields: Vec<_> = p.problems().iter().map(|p| p.field).collect();
            assert_eq!(fields, ["flow.last_step"], "last_step {bad}");
        }
    }
}
