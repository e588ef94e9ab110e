//! Point-cloud core for hybridpf: the cloud type, the PLY codec, neighbour
//! queries, farthest-point sampling, meshes and surface sampling, noise models
//! and the field's evaluation metrics. No network, no protocol.

pub mod cloud;
pub mod ply;

pub use cloud::{Encoding, PointCloud, UnitSphere};
