//! `cargo +nightly fuzz run las_reader fuzz/corpus/las_reader`
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    hybridpf_pointcloud::format_fuzzing::check_las(data);
});
