//! `cargo +nightly fuzz run grpc_cloud fuzz/corpus/grpc_cloud`
//! A gRPC request's bytes (Filter / StreamFrames, or FilterChunked's header
//! and data) into a cloud: see `hybridpf_proto::fuzzing`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    hybridpf_proto::fuzzing::check_message(data);
});
