//! The library's entry point, kept for existing users: the denoising driver and its types
//! under their first paths. They live in [`crate::flow`]: [`denoise`], [`plan`] and their
//! tile types in [`crate::flow::driver`], the scans, progress hooks, errors and reports in
//! [`crate::flow::outcome`], [`KernelBench`] in [`crate::flow::kernel_bench`].

pub use crate::flow::driver::{denoise, plan, Halo, Plan, TileError, TileResult, Updates};
pub use crate::flow::kernel_bench::KernelBench;
pub use crate::flow::outcome::{
    DenoiseReport, IterationStats, Observer, Outcome, PhaseTimings, PipelineError, PointState,
    ScanInput, SigmaMethod, Silent, StatSums, Status, IDENTITY_ROTATION,
};
