//! The gRPC contract, `hybridpf.v1` (proto/hybridpf/v1/denoise.proto): the
//! generated messages and services that the server, the load test and the
//! tests share, and [`cloud`], where a message's bytes become positions
//! (the one decoder of client bytes on the gRPC side, fuzzed in `fuzz/`).

pub mod cloud;
pub mod fuzzing;

#[allow(clippy::all)]
pub mod pb {
    tonic::include_proto!("hybridpf.v1");
    /// For gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("hybridpf_descriptor");
}
