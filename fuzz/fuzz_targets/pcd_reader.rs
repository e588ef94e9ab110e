//! `cargo +nightly fuzz run pcd_reader fuzz/corpus/pcd_reader`
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    hybridpf_pointcloud::format_fuzzing::check_pcd(data);
});
