//! The protocol-free engine: patching a cloud, running patches through a
//! denoiser, stitching the results back. Knows neither formats nor sockets
//! (a scene larger than memory is spilled to scratch files, `scene`).

pub mod admission;
pub mod allocator;
pub mod ensemble;
pub mod executor;
pub mod metrics;
pub mod patching;
pub mod pipeline;
pub mod queue;
pub mod scene;
pub mod tiles;

pub use ensemble::RotationEnsemble;
pub use executor::{BackendKind, LearnedLevels, ModelDenoiser};
pub use patching::{DEFAULT_COVERAGE, PatchConfig, PatchPlan};
pub use pipeline::{
    DenoiseError, Identity, PatchDenoiser, PatchLevels, PlannedSteps, StepRule, filter_positions,
    learned_levels, plan_steps, plan_steps_with,
};
pub use queue::{Engine, EngineError, QueueConfig, Timings};
pub use tiles::{TileConfig, filter_positions_tiled};
