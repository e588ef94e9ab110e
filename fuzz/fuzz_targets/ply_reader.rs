//! `cargo +nightly fuzz run ply_reader fuzz/corpus/ply_reader`
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    hybridpf_pointcloud::ply::fuzzing::check_reader(data);
});
