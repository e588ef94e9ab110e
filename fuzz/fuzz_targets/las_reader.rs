//! `cargo +nightly fuzz run las_reader fuzz/corpus/las_reader`
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(
    init: {
        // libfuzzer-sys aborts on every panic. The reader runs laz-rs inside
        // `catch_unwind` and turns its panics on corrupt streams (overflow
        // checks in this build) into errors, so those may unwind; any other
        // panic is a finding.
        std::panic::set_hook(Box::new(|info| {
            // Inlined library code (an overflowing `sum`) reports core's
            // location; the backtrace still names laz-rs's source.
            let in_laz = info.location().is_some_and(|l| l.file().contains("/laz-"))
                || std::backtrace::Backtrace::force_capture()
                    .to_string()
                    .contains("/laz-0.");
            if !in_laz {
                eprintln!("{info}");
                std::process::abort();
            }
        }));
    },
    |data: &[u8]| {
        hybridpf_pointcloud::format_fuzzing::check_las(data);
    }
);
