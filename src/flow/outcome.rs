//! What the driver takes and gives back: the scans ([`ScanInput`]), the progress hooks
//! ([`Observer`]), the errors ([`PipelineError`]), and the denoised scans with what was
//! measured ([`Outcome`], [`DenoiseReport`], per iteration [`IterationStats`]).

use serde::Serialize;

use crate::flow::registration::RegistrationReport;
use crate::interscan::InterScan;
use crate::neighborhood::{IndexError, Scales};
use crate::noise;

/// The identity rotation, for scans given in the world frame.
pub const IDENTITY_ROTATION: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// One scan as the algorithm sees it.
#[derive(Debug, Clone, Copy)]
pub struct ScanInput<'a> {
    /// Name, for messages.
    pub name: &'a str,
    /// World-frame points, all finite.
    pub points: &'a [[f64; 3]],
    /// Sensor position in the world frame (the pose's translation).
    pub sensor: [f64; 3],
    /// The pose's rotation (scan frame → world), row-major: its third column is the scan's
    /// depth axis. Only `registration: warp` reads it.
    pub rotation: [[f64; 3]; 3],
    /// Channel weight `ω_c` in `consensus` (> 0); `None`: `1 / σ_c²`.
    pub weight: Option<f64>,
    /// This scan's noise level σ_c, if known; otherwise its `auto` estimate, or the job's σ.
    pub sigma: Option<f64>,
}

/// Progress hooks. Methods may be called from worker threads.
pub trait Observer: Sync {
    /// A named phase begins.
    fn phase(&self, _name: &str) {}
    /// `done` of `total` point updates of the whole run are finished.
    fn progress(&self, _done: u64, _total: u64) {}
    /// An iteration finished.
    fn iteration(&self, _stats: &IterationStats) {}
    /// Whether to stop: polled between phases and per work unit of the iterations;
    /// `denoise` then returns [`PipelineError::Cancelled`].
    fn cancelled(&self) -> bool {
        false
    }
}

/// An observer that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct Silent;
impl Observer for Silent {}

/// Why a job could not be denoised.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// `targets` is empty or names a scan that does not exist.
    #[error("no valid target scans")]
    NoTargets,
    /// A scan has fewer points than `k_min`.
    #[error("scan '{scan}' has {points} points, fewer than neighbors.k_min = {k_min}")]
    ScanTooSmall {
        /// Scan name.
        scan: String,
        /// Its point count.
        points: usize,
        /// The configured minimum.
        k_min: usize,
    },
    /// A scan could not be indexed.
    #[error("scan '{scan}': {source}")]
    Index {
        /// Scan name.
        scan: String,
        /// The cause.
        source: IndexError,
    },
    /// The observer asked to stop ([`Observer::cancelled`]).
    #[error("cancelled")]
    Cancelled,
    /// `noise_sigma: auto` found no neighbourhood to estimate from.
    #[error("could not estimate noise_sigma: no neighbourhood admitted a fit; give noise_sigma explicitly")]
    SigmaEstimate,
    /// A tiled job's tiles did not fit together (a bug, not an input problem).
    #[error("tiles: {0}")]
    Tiles(String),
}

/// The sums behind an iteration's means, over the rows it counted: `mean_abs_delta` is
/// `delta / moved`, `mean_channels` is `channels / rows`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct StatSums {
    /// Σ |δ| over the points that moved.
    pub delta: f64,
    /// Σ channels taking part.
    pub channels: usize,
    /// Points counted.
    pub rows: usize,
}

/// What happened in one iteration.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct IterationStats {
    /// 1-based iteration number.
    pub iteration: usize,
    /// Mean `|δ|` over the points that moved, world units.
    pub mean_abs_delta: f64,
    /// Largest `|δ|`, world units.
    pub max_abs_delta: f64,
    /// Points that moved.
    pub moved: usize,
    /// Points held in place because no channel covered their centre.
    pub held_no_coverage: usize,
    /// Points held because their neighbourhood has no defined normal.
    pub degenerate_normal: usize,
    /// Points whose update was not finite (kept at their last position).
    pub non_finite: usize,
    /// Points with at least two channels taking part.
    pub multi_channel: usize,
    /// Mean number of channels taking part per point.
    pub mean_channels: f64,
    /// Points whose fits left out the far side of a thin part (`neighbors.thin_parts`).
    pub thin_part: usize,
    /// Points whose fits used a radius below R (`neighbors.adaptive_radius`).
    pub smaller_radius: usize,
    /// Channels resampled from their scan's own triangles (`grid.triangulation: scan`).
    pub scan_triangulated: u64,
    /// Channels resampled on a triangulation of the point's neighbours (`point`, or the
    /// fallback of `scan` where the scan's triangles miss the centre stencil).
    pub point_triangulated: u64,
}

/// Wall-clock seconds per phase.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PhaseTimings {
    /// k-d trees.
    pub trees_s: f64,
    /// Noise estimate (0 when σ is given).
    pub sigma_s: f64,
    /// Registration of the scans against each other (0 with `registration: off`).
    pub registration_s: f64,
    /// `r_kmin` and the scales.
    pub scales_s: f64,
    /// Neighbour lists.
    pub neighbors_s: f64,
    /// The scans' own triangulations (`grid.triangulation: scan`; 0 without).
    pub meshes_s: f64,
    /// All iterations.
    pub iterations_s: f64,
    /// `flow.twicing` (0 where it is off).
    pub twicing_s: f64,
}

/// How `noise_sigma: auto` measured a scan's noise (`docs/sigma.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SigmaMethod {
    /// Depth residuals along the rays from the scan's sensor position.
    Rays,
    /// Residuals along local PCA normals in 3D neighbourhoods (no usable sensor).
    Normals,
}

/// Everything the driver measured.
#[derive(Debug, Clone, Serialize)]
pub struct DenoiseReport {
    /// σ used, world units.
    pub sigma: f64,
    /// Whether σ was estimated (`auto`).
    pub sigma_estimated: bool,
    /// `auto` measured no noise (σ below a millionth of the job's extent): the points were
    /// passed through unchanged, only the normals estimated.
    pub noiseless: bool,
    /// The scans' disagreement (`fusion.scale`; measured with `auto`), world units; 0 with
    /// `guarded` fusion or a single scan.
    pub disagreement: f64,
    /// The robust fusion's scale `max(σ, disagreement)`; 0 with `guarded` fusion.
    pub fusion_scale: f64,
    /// What `registration` did (absent with `off`).
    pub registration: Option<RegistrationReport>,
    /// The inter-scan residual of the input scans, when the disagreement was measured on
    /// them (no registration applied), so a caller need not measure it again.
    #[serde(skip)]
    pub input_inter_scan: Option<InterScan>,
    /// The job is one unstructured cloud (one scan, no plausible sensor position): σ
    /// `auto` came from 3D neighbourhoods and the points move along their normals.
    pub unstructured: bool,
    /// An unstructured cloud's σ `auto`: the factor the simulation found the estimator
    /// low by (`noise::cloud_calibration`, at most 1); σ is the raw estimate divided by it.
    pub sigma_calibration: Option<f64>,
    /// An unstructured cloud's pooled moments of its mid-surface residuals solved for two
    /// sheets (`noise::cloud_slab_sigma`; with σ `auto`, or with the slab step on). Where
    /// they say the thin parts are slabs too thin to split (`SlabSigma::applies`), σ
    /// `auto` is theirs (the calibration is not applied) and the slab step runs.
    pub sigma_slab: Option<noise::SlabSigma>,
    /// Points of an unstructured cloud's slabs (`sigma_slab` applies) moved onto the face
    /// on their side before the flow and held there (`flow::slab`).
    pub slab_points: usize,
    /// Whether the flow left out the far side of thin parts (`neighbors.thin_parts`
    /// resolved; `IterationStats::thin_part` counts the points).
    pub thin_parts: bool,
    /// Per scan, how σ `auto` was estimated: `rays` (depth residuals in the sensor's ray
    /// space) or `normals` (residuals along local PCA normals: unstructured or merged
    /// clouds, scans that fail the single-view test). Empty with σ given.
    pub sigma_method: Vec<SigmaMethod>,
    /// Per-scan σ estimates (only with `auto`).
    pub sigma_per_scan: Vec<Option<f64>>,
    /// Channel weights `ω_c` used in `consensus`.
    pub weights: Vec<f64>,
    /// Per scan: whether its points move along their line of sight (`flow.direction`).
    pub line_of_sight: Vec<bool>,
    /// `r_kmin`, `R`, `k_c`.
    pub scales: Scales,
    /// Neighbour-list entries and their memory.
    pub neighbor_entries: usize,
    /// Bytes of the neighbour lists.
    pub neighbor_bytes: usize,
    /// Per-iteration statistics.
    pub iterations: Vec<IterationStats>,
    /// Whether `tol` stopped the flow before `iterations`.
    pub stopped_early: bool,
    /// What each stage of `flow.twicing` did; empty where it is off.
    pub twicing: Vec<crate::flow::twicing::StageReport>,
    /// Target points whose final normal is unstable (planarity above
    /// [`UNSTABLE_PLANARITY`](crate::normals::UNSTABLE_PLANARITY)).
    pub unstable_normals: usize,
    /// Phase timings.
    pub timings: PhaseTimings,
}

/// The denoised target scans.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Per target scan (in `targets` order): world-frame positions.
    pub positions: Vec<Vec<[f64; 3]>>,
    /// Per target scan: unit normals, oriented towards the side the sensor saw.
    pub normals: Vec<Vec<[f64; 3]>>,
    /// Per target scan: whether the final normal was flagged unstable.
    pub unstable: Vec<Vec<bool>>,
    /// Per target scan, per point: what the last iteration did there (for the visual
    /// report's histograms; not written to any output).
    pub last: Vec<Vec<PointState>>,
    /// What was measured.
    pub report: DenoiseReport,
}

/// One point's outcome in the last iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointState {
    /// Channels that took part.
    pub channels: u16,
    /// Moved or held, and why.
    pub status: Status,
}

/// What happened to one point in one iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// It moved.
    Moved,
    /// Held: no channel covered its centre.
    HeldNoCoverage,
    /// Held: its neighbourhood has no defined normal.
    Degenerate,
    /// Held: its update was not finite.
    NonFinite,
}

/// `Err(Cancelled)` once the observer asks to stop.
pub(super) fn go_on(observer: &dyn Observer) -> Result<(), PipelineError> {
    if observer.cancelled() {
        Err(PipelineError::Cancelled)
    } else {
        Ok(())
    }
}
