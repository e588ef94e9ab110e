//! Tuning for binaries whose global allocator is mimalloc (`hybridpf` and
//! `hybridpf-train` both are).

/// `mi_option_purge_delay` in mimalloc.h (the same in mimalloc 2 and 3; the
/// Rust bindings have no constant for it).
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// How long freed memory stays with the process before it goes back to
/// the kernel, in milliseconds.
pub const KEEP_FREED_MS: i64 = 10_000;

/// Keeps freed memory for [`KEEP_FREED_MS`] before mimalloc returns it to
/// the kernel, unless `MIMALLOC_PURGE_DELAY` is set. Inference frees and
/// reallocates buffers of megabytes in every layer; with mimalloc's default
/// delay they went back to the kernel and were faulted in and cleared again
/// (16–21K page faults in a 50K filter run, about 3 % of its time; 1.1K with
/// this). A service that goes idle still returns its memory, 10 s later.
pub fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: sets one integer option, which mimalloc reads whenever it
        // schedules a purge; any value is valid (-1 means never).
        unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, KEEP_FREED_MS as _) }
    }
}
