//! HybridPF in burn: configs and presets, EdgeConv, the Long and Short modules,
//! the inference step and the StraightPCF weight importer. No I/O beyond
//! reading and writing model files, no protocol; one model code for every
//! backend (burn picks the backend through the `Device`).

pub mod config;
pub mod cpu;
pub mod cpu_forward;
pub mod decoder;
pub mod edge_autodiff;
pub mod edge_train;
pub mod edgeconv;
pub mod encoder;
pub mod factor;
pub mod import;
pub mod inference;
pub mod knn;
pub mod network;
pub mod noise_head;
pub mod simd;
pub mod weights;

pub use config::{CheapConv, HybridPfConfig, NoiseInput, ParameterCounts, ShortDecoder};
pub use inference::{
    AlphaRow, LowNoiseSteps, MAX_ITERATIONS, NoiseScale, PatchStep, QuietGain, ScheduleTable,
    StepSchedule, VELOCITY_STEP, denoise, denoise_patches, schedule_for,
};
pub use network::HybridPf;
pub use weights::ModelMeta;
