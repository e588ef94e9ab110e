//! Point-cloud core for hybridpf: the cloud type, the PLY codec, neighbour
//! queries, farthest-point sampling, meshes and surface sampling, noise models
//! and the field's evaluation metrics. No network, no protocol.

#[doc(hidden)]
pub mod alloc_stats;
pub mod cloud;
pub mod ply;

pub use cloud::{Encoding, PointCloud, UnitSphere};
pub mod format;
#[doc(hidden)]
pub mod format_fuzzing;
pub mod fps;
pub mod las;
pub mod mesh;
pub mod metrics;
pub mod neighbours;
pub mod noise;
pub mod noise_level;
pub mod outliers;
pub mod pcd;
pub mod sampling;

pub use format::{CloudFile, FilterReport, Format, FormatError, Selection, Written};
pub use mesh::TriangleMesh;
pub use neighbours::KdIndex;
