//! Run-time CPU feature dispatch for the hand-written hot loops (kNN
//! selection, the fused EdgeConv kernel's gathers and maxima).
//!
//! The crate is compiled for the baseline x86-64 (SSE2), so that one binary
//! runs everywhere; loops written for the vectoriser then run four lanes
//! wide, and SSE2 has no packed 32-bit integer minimum. [`multiversioned!`]
//! compiles such a loop twice, once with AVX2 enabled, and the caller picks
//! one per call from [`level`]. Both variants do the same operations in the
//! same order (Rust never contracts a multiply and an add into an FMA), so
//! their results are identical, bit for bit. The GEMMs dispatch on their
//! own (the `gemm` crate, AVX2/FMA or AVX-512).

use std::cell::Cell;
use std::sync::OnceLock;

/// Which variant of a [`multiversioned!`] loop runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// Compiled for the baseline target only.
    Portable,
    /// Compiled with AVX2 (x86-64 CPUs that report it).
    Avx2,
}

thread_local! {
    static OVERRIDE: Cell<Option<Level>> = const { Cell::new(None) };
}

/// The variant this thread's calls take: the best the CPU has, unless the
/// environment variable `HYBRIDPF_SIMD=portable` forces the portable one
/// (to test the fallback on a machine that has AVX2), or [`with_level`]
/// overrides it. Read it on the calling thread and pass it into parallel
/// work: an override does not reach rayon's threads.
pub fn level() -> Level {
    OVERRIDE.with(Cell::get).unwrap_or_else(detected)
}

/// Runs `f` with [`level`] returning `level` on this thread (tests compare the variants).
pub fn with_level<T>(level: Level, f: impl FnOnce() -> T) -> T {
    let before = OVERRIDE.with(|c| c.replace(Some(level)));
    let out = f();
    OVERRIDE.with(|c| c.set(before));
    out
}

fn detected() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(|| {
        let forced = std::env::var("HYBRIDPF_SIMD").is_ok_and(|v| v == "portable");
        if !forced && has_avx2() {
            Level::Avx2
        } else {
            Level::Portable
        }
    })
}

/// Whether the CPU reports AVX2 (std caches the detection). Checked again
/// at every dispatch: [`with_level`] may ask for `Avx2` on any machine, and
/// the AVX2 variant must then not run.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

#[cfg(not(target_arch = "x86_64"))]
pub(crate) fn has_avx2() -> bool {
    false
}

/// `fn name(level: Level, args…) body`: the body compiled as it stands and
/// with AVX2 enabled; `level` picks one. Helpers the body calls should be
/// `#[inline(always)]`, so that they are compiled into each variant.
macro_rules! multiversioned {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($level:ident: Level, $($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($level: $crate::simd::Level, $($arg: $ty),*) {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn portable($($arg: $ty),*) $body

            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx2($($arg: $ty),*) {
                portable($($arg),*)
            }

            match $level {
                // SAFETY: the guard checks at run time that the CPU reports AVX2.
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Level::Avx2 if $crate::simd::has_avx2() => unsafe { avx2($($arg),*) },
                _ => portable($($arg),*),
            }
        }
    };
}
pub(crate) use multiversioned;

#[cfg(test)]
mod tests {
    use super::*;

    multiversioned! {
        fn squares(_level: Level, values: &mut [f32]) {
            for v in values.iter_mut() {
                *v *= *v;
            }
        }
    }

    #[test]
    fn both_variants_give_the_same_values_and_the_override_is_scoped() {
        let mut a: Vec<f32> = (0..37).map(|i| i as f32 * 0.37 - 3.0).collect();
        let mut b = a.clone();
        squares(Level::Portable, &mut a);
        squares(Level::Avx2, &mut b);
        assert_eq!(a, b);
        let outer = level();
        assert_eq!(with_level(Level::Portable, level), Level::Portable);
        assert_eq!(level(), outer);
    }
}
